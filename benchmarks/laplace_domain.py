"""The numerical domain of the Laplace kernel: its error against the theta-space reference as
the logit prior variance ``s |x|^2`` grows.

    python benchmarks/laplace_domain.py [--trials 20]

For a prior ``N(m 1, s I)`` over theta (d = C F) and a context x, the logits have prior
variance ``s |x|^2`` on every label: that one number sets how hard the solve is (the softmax
saturates, the Hessian's condition number grows like it). For each value on a grid, random
priors means, directions of x and labels are drawn (seeded); the logit-space kernel
(``oacmab.laplace_update``) is compared with the theta-space trust-region Newton of
``oacmab.reference.laplace_theta``:

- ``log C``: absolute error of the log evidence (what PSDA's gamma depends on);
- ``mean``: error of the posterior mean in prior-whitened units, ``|mu' - mu'_ref| / sqrt(s)``;
- ``status``: how many solves the kernel reports as not converged.

The domain stated in docs/math.md and enforced by ``oacmab.update.check_domain`` is where both
errors stay below 1e-6.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from oacmab import laplace_update
from oacmab.reference import laplace_theta

C, F = 3, 4


def measure(variance: float, trials: int, rng: np.random.Generator) -> tuple[float, float, int]:
    d = C * F
    worst_log_c = worst_mean = 0.0
    failed = 0
    for _ in range(trials):
        scale = 10.0 ** rng.uniform(-1.0, 1.0)  # the prior scale s; |x|^2 = variance / s
        direction = rng.uniform(0.0, 1.0, C) + 1e-3
        x = direction / np.linalg.norm(direction) * np.sqrt(variance / scale)
        mean = np.full(d, rng.uniform(-1.0, 1.0))
        cov = scale * np.eye(d)
        label = int(rng.integers(F))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = laplace_update(mean, cov, x, label)
            ref_mean, _, ref_log_c = laplace_theta(mean, cov, x, label)
        success = bool(np.all(getattr(result, "success", True)))
        failed += not success
        worst_log_c = max(worst_log_c, abs(float(result.log_evidence) - ref_log_c))
        worst_mean = max(worst_mean, float(np.max(np.abs(result.mean - ref_mean))) / np.sqrt(scale))
    return worst_log_c, worst_mean, failed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    print(f"C = {C}, F = {F}, {args.trials} random problems per row (seed {args.seed})")
    print(f"{'s |x|^2':>10}  {'max |log C err|':>16}  {'max mean err':>13}  not converged")
    for exponent in range(-2, 13):
        variance = 10.0**exponent
        log_c, mean, failed = measure(variance, args.trials, rng)
        print(f"{variance:10.0e}  {log_c:16.2e}  {mean:13.2e}  {failed:4d}/{args.trials}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
