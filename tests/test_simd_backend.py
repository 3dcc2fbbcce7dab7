"""The opt-in explicit-SIMD kernel (``OACMAB_KERNEL=simd``) against the plain default kernel.

The kernel is chosen once, when :mod:`oacmab.update.laplace` is imported, so each backend
runs in its own subprocess on the same seeded problems: random logit-space Laplace problems
(``solve_logits``: F = 2, 5, 12, narrow to broad priors, degenerate ones, warm chains) and
those of ``test_compiled_layer.cpu_problems`` (24 theta-space updates, three EFE decisions
at K = 4, 1-4 mixands). The two must agree to rounding: log evidences, KLs and EFEs within
``RTOL = 1e-12`` relative (to ``max(1, |plain|)``), modes and posterior moments within 1e-9,
the same statuses, iteration counts and chosen arms. Also: an unknown value is a ValueError
naming the variable and the allowed values; ``simd`` under ``NUMBA_DISABLE_JIT=1`` or when
the backend fails to build falls back to the plain kernel with a RuntimeWarning.
"""

from __future__ import annotations

import os
import subprocess
import sys
import types
import warnings
from pathlib import Path

import numpy as np
import pytest

from helpers import random_spd
from oacmab.update import _kernel, laplace
from test_compiled_layer import cpu_problems

TESTS = Path(__file__).resolve().parent
SRC = TESTS.parent / "src"

#: Relative tolerance (to max(1, |plain|)) on log evidences, KLs and EFEs.
RTOL = 1e-12
#: Tolerance (to max(1, |plain|)) on modes and posterior means and covariances.
MODE_TOL = 1e-9


def backend_results() -> dict[str, np.ndarray]:
    """The kernel's results on the seeded problems of the module docstring, as flat arrays;
    ``kernel`` holds the name of the kernel in use."""
    from oacmab.update import solve_logits

    rng = np.random.default_rng(31)
    out: dict[str, np.ndarray] = {"kernel": np.array(laplace.KERNEL)}
    for n_labels, scale in ((2, 0.3), (5, 2.0), (12, 0.5), (12, 40.0)):
        n_prior, n_prob = 12, 60
        m0 = rng.normal(0.0, 1.5, size=(n_prior, n_labels))
        s0 = np.array([random_spd(rng, n_labels, scale) for _ in range(n_prior)])
        degenerate = np.zeros(n_prior, dtype=bool)
        degenerate[0] = True
        prior_index = np.sort(rng.integers(0, n_prior, n_prob))
        labels = rng.integers(0, n_labels, n_prob)
        warm = np.r_[False, prior_index[1:] == prior_index[:-1]]
        sol = solve_logits(m0, s0, degenerate, prior_index, labels, warm=warm)
        key = f"F{n_labels}s{scale}"
        out.update({f"{key}_z": sol.z, f"{key}_sz": sol.sz, f"{key}_status": sol.status})
        out.update({f"{key}_log_ev": sol.log_evidence, f"{key}_kl": sol.kl})
    out.update(cpu_problems())  # EFE decisions, Laplace updates (and reductions)
    return out


def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ, **extra)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), str(TESTS)])
    return env


def _run_backend(kernel: str, path: Path) -> dict[str, np.ndarray]:
    code = (
        "import sys, numpy as np, test_simd_backend as t; "
        "np.savez(sys.argv[1], **t.backend_results())"
    )
    out = subprocess.run(
        [sys.executable, "-W", "error::RuntimeWarning", "-c", code, str(path)],
        env=_env(OACMAB_KERNEL=kernel),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    with np.load(path) as data:
        return dict(data)


def test_simd_backend_agrees_with_the_plain_kernel(tmp_path: Path) -> None:
    plain = _run_backend("plain", tmp_path / "plain.npz")
    simd = _run_backend("simd", tmp_path / "simd.npz")
    assert str(plain.pop("kernel")) == "plain" and str(simd.pop("kernel")) == "simd"
    assert plain.keys() == simd.keys()
    for key, ref in plain.items():
        got = simd[key]
        assert got.shape == ref.shape, key
        if key.endswith("_status") or key == "iters":
            np.testing.assert_array_equal(got, ref, err_msg=key)
            continue
        tol = RTOL if key.startswith("efe") or key.endswith(("log_ev", "_kl")) else MODE_TOL
        err = np.abs(got - ref) / np.maximum(1.0, np.abs(ref))
        assert np.all(err <= tol), f"{key}: largest error {err.max():.2e} > {tol:.0e}"
        if key.startswith("efe"):
            assert np.argmin(got) == np.argmin(ref), key


def test_an_unknown_kernel_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match=r"OACMAB_KERNEL='avx'.*plain, simd"):
        laplace._select_kernel("avx")
    assert laplace._select_kernel(None)[0] == laplace._select_kernel("plain")[0] == "plain"


def test_simd_without_the_compiler_falls_back_with_a_warning(tmp_path: Path) -> None:
    code = "import oacmab.update.laplace as l; print(l.KERNEL)"
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=_env(OACMAB_KERNEL="simd", NUMBA_DISABLE_JIT="1", NUMBA_CACHE_DIR=str(tmp_path)),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split() == ["plain"]
    assert "RuntimeWarning" in out.stderr and "NUMBA_DISABLE_JIT=1" in out.stderr


def test_simd_that_fails_to_build_falls_back_with_a_warning(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def broken(*args: object) -> None:
        raise RuntimeError("no such intrinsic")

    fake = types.ModuleType("oacmab.update.simd")
    fake.LANES = 16  # type: ignore[attr-defined]
    fake.laplace_logits_kernel = broken  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "oacmab.update.simd", fake)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        name, kernel, lanes = laplace._select_kernel("simd")
    assert (name, kernel, lanes) == ("plain", _kernel.laplace_logits_kernel, _kernel.LANES)
    [warning] = caught
    assert warning.category is RuntimeWarning
    assert "failed to compile (RuntimeError: no such intrinsic)" in str(warning.message)
