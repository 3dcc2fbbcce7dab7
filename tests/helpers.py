"""Shared builders for the tests: random SPD matrices, mixtures and decision problems."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from oacmab import GaussianMixture

#: ``shared/`` sits beside the repository (CI clones the repo with ``shared/`` next to it).
SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def random_spd(rng: np.random.Generator, d: int, scale: float = 1.0) -> np.ndarray:
    """A random SPD ``(d, d)`` matrix with eigenvalues roughly in ``scale * [0.2, 4.2]``."""
    a = rng.normal(size=(d, d))
    return scale * (a @ a.T / d + 0.2 * np.eye(d))


def random_mixture(
    rng: np.random.Generator,
    n_components: int,
    d: int,
    scale: float | tuple[float, float] = 1.0,
    mean_spread: float = 0.5,
) -> GaussianMixture:
    """``n_components`` mixands in ``d`` dims, means ``0.5 + N(0, mean_spread^2)``.

    ``scale`` is a covariance scale, or a ``(low, high)`` range sampled log-uniformly per mixand.
    """
    weights = rng.dirichlet(np.ones(n_components))
    means = 0.5 + mean_spread * rng.normal(size=(n_components, d))
    covs = []
    for _ in range(n_components):
        s = (
            float(np.exp(rng.uniform(np.log(scale[0]), np.log(scale[1]))))
            if isinstance(scale, tuple)
            else scale
        )
        covs.append(random_spd(rng, d, s))
    return GaussianMixture(weights, means, np.array(covs))


def random_context(rng: np.random.Generator, n_context: int, kind: str = "binary") -> np.ndarray:
    """A non-zero context ``x`` of shape ``(C,)``: ``x_c + x_k`` of binary vectors, or real."""
    while True:
        if kind == "binary":
            x = (rng.integers(0, 2, n_context) + rng.integers(0, 2, n_context)).astype(float)
        else:
            x = rng.normal(0.0, 1.0, n_context)
        if np.any(x):
            return x


def preference(n_labels: int, preferred: int = 0, epsilon: float = 0.01) -> np.ndarray:
    """``p_ev(o)`` built by hand: ``epsilon`` off the preferred label, the rest on it."""
    p = np.full(n_labels, epsilon)
    p[preferred] = 1.0 - epsilon * (n_labels - 1)
    return p
