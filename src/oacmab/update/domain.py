r"""The numerical domain in which the Laplace kernel is accurate, and its check.

For a prior :math:`\mathcal{N}(\mu, \Sigma)` and a context x the logits have prior covariance
:math:`S_0 = A\Sigma A^T`, whose diagonal is at most :math:`\lambda_{max}(\Sigma)\,|x|^2`. That
one number sets how hard the solve is: the softmax saturates and the Hessian's condition number
grows with it. Measured against the theta-space reference (``benchmarks/laplace_domain.py``,
docs/math.md 'The numerical domain'), the log evidence and the posterior mean agree to better
than 1e-7 up to :math:`s|x|^2 = 10^{10}` and fail beyond :math:`10^{11}` (without the kernel
noticing); the domain keeps a factor 100 of margin.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["LOGIT_VARIANCE_MAX", "check_domain", "logit_variance_bound"]

#: The largest logit prior variance :math:`\lambda_{max}(\Sigma)\,|x|^2` the library accepts.
LOGIT_VARIANCE_MAX = 1e8


def logit_variance_bound(covs: Any, contexts: Any) -> float:
    r""":math:`\max_u \lambda_{max}(\Sigma_u) \cdot \max_k |x_k|^2`: a bound on every logit prior
    variance. covs (M, d, d) or (d, d); contexts (K, C) or (C,)."""
    c = np.asarray(covs, dtype=np.float64)
    x = np.atleast_2d(np.asarray(contexts, dtype=np.float64))
    lam = float(np.max(np.linalg.eigvalsh(c.reshape(-1, c.shape[-1], c.shape[-1]))))
    return lam * float(np.max(np.einsum("kc,kc->k", x, x)))


def check_domain(covs: Any, contexts: Any, name: str = "prior") -> None:
    """Raise ``ValueError`` naming ``name`` when the logit prior variance bound exceeds
    :data:`LOGIT_VARIANCE_MAX` (the kernel would be inaccurate there)."""
    bound = logit_variance_bound(covs, contexts)
    if not bound <= LOGIT_VARIANCE_MAX:
        raise ValueError(
            f"{name} and contexts give a logit prior variance lambda_max(Sigma) |x|^2 = "
            f"{bound:.3g}, beyond the numerical domain of the Laplace kernel "
            f"(<= {LOGIT_VARIANCE_MAX:.0e}; docs/math.md 'The numerical domain'): use a "
            "smaller prior covariance or rescale the contexts"
        )
