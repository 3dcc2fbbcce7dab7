"""The compiled layer without the compiler, and compiled for another CPU.

1. With ``NUMBA_DISABLE_JIT=1`` every ``@njit`` function runs as the Python it is written in:
   the tests of ``tests/test_kernel.py`` marked ``pure_python`` (small sizes, checked against
   NumPy/SciPy and the slow references) run that way in a subprocess.
2. Compiled for a CPU without AVX or FMA (``NUMBA_CPU_NAME=generic``, a fresh cache), a fixed
   set of EFE decisions, Laplace updates and Runnalls reductions must give bitwise the results
   of the host build: no fastmath, no sum whose order depends on the vector width, no BLAS.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import random_spd

TESTS = Path(__file__).resolve().parent
SRC = TESTS.parent / "src"


def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ, **extra)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), str(TESTS)])
    return env


def test_kernel_tests_pass_without_the_compiler(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-m", "pure_python", "-p", "no:cacheprovider",
         "-W", "ignore::RuntimeWarning", str(TESTS / "test_kernel.py")],
        env=_env(NUMBA_DISABLE_JIT="1", NUMBA_CACHE_DIR=str(tmp_path)),
        capture_output=True,
        text=True,
        timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert " passed" in out.stdout and "deselected" in out.stdout


def cpu_problems() -> dict[str, np.ndarray]:
    """EFEs of three decisions (K = 4 arms, C = 3, F = 12, 1-4 mixands), 24 Laplace updates
    and 3 Runnalls reductions (8 mixands of d = 6 to 3), as flat arrays."""
    from oacmab import GaussianMixture, expected_free_energy, laplace_update, preference_vector
    from oacmab.reduction import runnalls_reduce

    rng = np.random.default_rng(2026)
    n_ctx, n_labels = 3, 12
    d = n_ctx * n_labels
    out: dict[str, np.ndarray] = {}
    for t in range(3):
        beliefs = []
        for m in (1, 2, 3, 4):
            means = rng.normal(0.5, 0.5, size=(m, d))
            covs = np.array([random_spd(rng, d, 0.5) for _ in range(m)])
            beliefs.append(GaussianMixture(rng.dirichlet(np.ones(m)), means, covs))
        xs = rng.integers(0, 3, size=(4, n_ctx)).astype(float)
        xs[~xs.any(axis=1), 0] = 1.0
        out[f"efe{t}"] = np.asarray(expected_free_energy(beliefs, xs, preference_vector(12, t)))
    means = rng.normal(size=(24, d))
    covs = np.array([random_spd(rng, d, 0.5) for _ in range(24)])
    res = laplace_update(means, covs, rng.normal(size=(24, n_ctx)), rng.integers(0, 12, 24))
    out.update(mean=res.mean, cov=res.cov, log_ev=res.log_evidence, iters=res.iterations)
    for t in range(3):
        m, dim = 8, 6
        mix = GaussianMixture(
            rng.dirichlet(np.ones(m)),
            rng.normal(size=(m, dim)),
            np.array([random_spd(rng, dim, 0.5) for _ in range(m)]),
        )
        red = runnalls_reduce(mix, 3)
        out.update({f"w{t}": red.weights, f"m{t}": red.means, f"p{t}": red.covs})
    return out


@pytest.mark.slow
def test_results_do_not_depend_on_the_cpu(tmp_path: Path) -> None:
    """Bitwise equal on this machine: the generic build and the host build run the same IEEE
    operations and call the same C library ``exp``/``log`` (whose last bit may differ on
    another machine's libm)."""
    script = (
        "import numpy as np, sys\n"
        "from test_compiled_layer import cpu_problems\n"
        "np.savez(sys.argv[1], **cpu_problems())\n"
    )
    path = tmp_path / "generic.npz"
    run = subprocess.run(
        [sys.executable, "-c", script, str(path)],
        env=_env(NUMBA_CPU_NAME="generic", NUMBA_CACHE_DIR=str(tmp_path / "cache")),
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    generic = np.load(path)
    host = cpu_problems()
    assert sorted(generic.files) == sorted(host)
    for name, value in host.items():
        np.testing.assert_array_equal(generic[name], value, err_msg=name)
