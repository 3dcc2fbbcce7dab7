"""The info record of a Laplace solve: named status codes and the result of a batch of solves.

Modeled on SciPy's ``OptimizeResult`` and ``_status_message``: every solve reports how it
ended as a code of :class:`LaplaceStatus` (never as a magic value in another field), with a
message, and :class:`LaplaceResult` carries the posterior with its diagnostics.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from .._validate import FloatArray, IntArray


class LaplaceStatus(enum.IntEnum):
    """How the damped-Newton solve of one Laplace problem ended (``docs/math.md``,
    'The Newton kernel').

    Results returned by :func:`~oacmab.update.laplace_update` and
    :func:`~oacmab.update.laplace_batch` hold only the first four codes; the last two are
    raised as errors before a result is returned.
    """

    #: A stopping rule was met: a full Newton step below the tolerance, two contracting full
    #: steps whose remaining error is below it, or decrements at the objective's rounding level.
    CONVERGED = 0
    #: No stopping rule was met within the iteration cap (the problem is at the limit of double
    #: precision), but the optimality condition holds to its rounding level, so it is accepted.
    PRECISION_LIMITED = 1
    #: ``x = 0``: the likelihood is the constant ``1/F``; the prior is returned, evidence ``1/F``.
    DEGENERATE = 2
    #: Newton stopped (iteration cap or a lost factorisation) and the optimality condition does
    #: not hold: the result is not converged (a ``ConvergenceWarning`` is issued).
    MAX_ITER = 3
    #: The logit prior covariance ``A Sigma A'`` is not positive definite (raised as ValueError).
    PRIOR_NOT_PD = 4
    #: The Hessian at the mode is not positive definite in double precision (raised as
    #: FloatingPointError: the logit prior is too ill-conditioned).
    HESSIAN_NOT_PD = 5

    @property
    def message(self) -> str:
        """One sentence saying what the code means."""
        return _MESSAGES[self]


_MESSAGES = {
    LaplaceStatus.CONVERGED: "Newton iterations converged.",
    LaplaceStatus.PRECISION_LIMITED: (
        "Iteration cap reached; accepted because the optimality condition holds to rounding "
        "level (precision-limited problem)."
    ),
    LaplaceStatus.DEGENERATE: "Context x = 0: the prior is returned with evidence 1/F.",
    LaplaceStatus.MAX_ITER: "Newton did not converge within the iteration cap.",
    LaplaceStatus.PRIOR_NOT_PD: "The logit prior covariance is not positive definite.",
    LaplaceStatus.HESSIAN_NOT_PD: "The Hessian at the mode is not positive definite.",
}


@dataclass(frozen=True)
class LaplaceResult:
    r"""Laplace posteriors of a batch of problems, with their diagnostics.

    Attributes
    ----------
    mean : (..., d)
        Posterior means :math:`\mu'`.
    cov : (..., d, d)
        Posterior covariances :math:`\Sigma'`.
    log_evidence : (...)
        :math:`\log \mathcal{C}`, the Laplace approximation of the log marginal likelihood of
        the observed label (``log(1/F)`` for ``x = 0``).
    iterations : (...) int
        Newton iterations used (0 for ``x = 0``).
    status : (...) int8
        Codes of :class:`LaplaceStatus`.
    """

    mean: FloatArray
    cov: FloatArray
    log_evidence: FloatArray
    iterations: IntArray
    status: np.ndarray

    @property
    def success(self) -> np.ndarray:
        """Bool array (...): True where the solve can be trusted (status is not MAX_ITER)."""
        return np.asarray(self.status != LaplaceStatus.MAX_ITER)

    @property
    def message(self) -> str | np.ndarray:
        """The status message: a str for one problem, an array of str (...) for a batch."""
        codes = np.asarray(self.status)
        if codes.ndim == 0:
            return LaplaceStatus(int(codes)).message
        table = np.array([_MESSAGES[s] for s in LaplaceStatus], dtype=object)
        return np.asarray(table[codes.astype(np.intp)])
