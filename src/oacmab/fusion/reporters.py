r"""Reporters: who sent a report, and how reliable they are (docs/math.md, 'Reporters').

A reporter is a frozen component that says which FP rate :math:`p(\zeta = 0)` PSDA assumes
for that reporter's next report, and how it changes after a report:

* :class:`GivenFP` (``"given"``): a known FP rate that never changes;
* :class:`LearnedFP` (``"learned"``): a Beta distribution on the reporter's FP, learned online
  from PSDA's association probabilities;
* :class:`EMFP` (``"em"``): the FP refitted by EM over all the reporter's reports so far, with
  the site beliefs held fixed at their current values.

The approximation of :class:`LearnedFP`: the exact joint posterior of the beliefs and the FP
after n reports is a mixture over the :math:`2^n` correct/wrong assignments; instead, after
each report fused with the current FP estimate, the expected counts are added,
:math:`a \mathrel{+}= \gamma_1`, :math:`b \mathrel{+}= \gamma_0` (the Beta posterior of the FP
if :math:`\zeta` had been seen with probability :math:`\gamma_1`; an online EM step). The FP
the next PSDA uses is the posterior mean :math:`b / (a + b)`, or, with ``quantile`` set, that
quantile of :math:`\mathrm{Beta}(b, a)` (a quantile above 0.5 is conservative: assuming too
high an FP is the safe side).

Why that rule stays near its prior: PSDA's :math:`\gamma_1 = (1-\hat\epsilon)\Lambda /
((1-\hat\epsilon)\Lambda + \hat\epsilon/F)`, :math:`\Lambda` the belief's predictive
probability of the reported label. While the beliefs know little, :math:`\Lambda \approx 1/F`,
so :math:`\gamma_1 \approx 1 - \hat\epsilon`: each report adds :math:`1-\hat\epsilon` to a and
:math:`\hat\epsilon` to b, and :math:`b/(a+b)` does not move whatever the truth. Each
:math:`\gamma_1` is computed once, from the belief at the time, and never revisited.

:class:`EMFP` revisits them. It keeps the reporter's positive reports (site, label, context);
after each one it recomputes every :math:`\Lambda_i` from the current beliefs and finds the
fixed point of :math:`\hat\epsilon \leftarrow (b + \sum_i \gamma_{0,i}(\hat\epsilon)) /
(a + b + n)` (the expected-count rule's formula, every :math:`\gamma` recomputed): EM for
the MAP of the FP under a Beta(b + 1, a + 1) prior, with the site beliefs (which PSDA fused
the reports into) held fixed. The fixed point is where the reports' labels
are explained, given what the robot now knows of the sites; it moves when the beliefs predict
the labels better or worse than 1/F.

The state lives in the component's parameters (``a`` and ``b`` after the reports so far), so
a reporter is saved and loaded exactly as any component (:meth:`~oacmab.component.Component.
to_dict`); :meth:`Reporter.learn` returns the new value.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .._validate import FloatArray
from ..component import Component, Registry, param

__all__ = ["EMFP", "REPORTERS", "GivenFP", "LearnedFP", "Reporter"]

#: Reporter models by short name: given, learned.
REPORTERS: Registry[type[Reporter]] = Registry("reporter")


class Reporter(Component):
    """Base of the reporter models."""

    #: Whether the reporter refits its FP from the current beliefs after each report
    #: (:meth:`EMFP.refit`, called by the batch steps).
    refits: ClassVar[bool] = False

    def fp_rate_estimate(self) -> float:
        """The FP rate PSDA assumes for this reporter's next report."""
        raise NotImplementedError

    def learn(self, gamma1: float | None) -> Reporter:
        """This reporter after a report that PSDA found correct with probability ``gamma1``
        (None: a rule without association probabilities; nothing is learned)."""
        return self


def _fp_param(doc: str) -> Any:
    """An optional FP rate in [0, 1], unset by default."""
    return param(None, doc, ge=0.0, le=1.0, optional=True)


@REPORTERS.register("given")
@dataclass(frozen=True)
class GivenFP(Reporter):
    """A reporter whose FP rate is known and fixed."""

    fp_rate: float | None = _fp_param(
        "The reporter's FP rate p(zeta=0); unset in a simulation: the reporter's true FP."
    )

    def fp_rate_estimate(self) -> float:
        if self.fp_rate is None:
            raise ValueError("fp_rate must be set (unset means the true FP, simulations only)")
        return self.fp_rate


@REPORTERS.register("learned")
@dataclass(frozen=True)
class LearnedFP(Reporter):
    r"""A reporter whose FP rate is learned: :math:`FP \sim \mathrm{Beta}(b, a)`.

    ``a`` and ``b`` are the prior pseudo-counts of correct and wrong reports plus the expected
    counts :math:`\sum\gamma_1`, :math:`\sum\gamma_0` of the reports fused so far.
    """

    a: float = param(
        1.0, "Beta pseudo-count of correct reports (prior plus sum of gamma1 so far).", gt=0.0
    )
    b: float = param(
        1.0, "Beta pseudo-count of wrong reports (prior plus sum of gamma0 so far).", gt=0.0
    )
    quantile: float | None = param(
        None,
        "The FP PSDA uses: unset, the posterior mean b/(a+b); else this quantile of "
        "Beta(b, a) (above 0.5 is conservative).",
        gt=0.0,
        lt=1.0,
        optional=True,
    )

    def fp_rate_estimate(self) -> float:
        if self.quantile is None:
            return self.b / (self.a + self.b)
        from scipy.special import betaincinv

        return float(betaincinv(self.b, self.a, self.quantile))

    def fp_rate_sd(self) -> float:
        """The standard deviation of :math:`\\mathrm{Beta}(b, a)`."""
        n = self.a + self.b
        return float((self.a * self.b / (n * n * (n + 1.0))) ** 0.5)

    def learn(self, gamma1: float | None) -> LearnedFP:
        if gamma1 is None:
            return self
        g1 = min(max(float(gamma1), 0.0), 1.0)
        return dataclasses.replace(self, a=self.a + g1, b=self.b + (1.0 - g1))


#: The tolerance on the FP of :meth:`EMFP.refit`, and how close to 0 or 1 it may get.
EM_TOL = 1e-12
EM_EDGE = 1e-9


@REPORTERS.register("em")
@dataclass(frozen=True)
class EMFP(Reporter):
    r"""A reporter whose FP is refitted by EM over all its reports, the beliefs held fixed.

    ``a``, ``b``: prior pseudo-counts of correct and wrong reports (as :class:`LearnedFP`'s);
    ``fp_rate``: the current estimate (unset: the prior's :math:`b/(a+b)`). ``reports`` holds
    the reporter's positive reports so far, (site, label, context) each; negative reports are
    fused but not refitted on.
    """

    refits: ClassVar[bool] = True

    a: float = param(1.0, "Prior pseudo-count of correct reports.", gt=0.0)
    b: float = param(1.0, "Prior pseudo-count of wrong reports.", gt=0.0)
    fp_rate: float | None = _fp_param("The current FP estimate; unset: the prior's b/(a+b).")
    #: (site, label, context) of each positive report so far (the EM's data; not a parameter).
    reports: tuple[tuple[int, int, tuple[float, ...]], ...] = ()

    def fp_rate_estimate(self) -> float:
        return self.b / (self.a + self.b) if self.fp_rate is None else self.fp_rate

    def to_dict(self) -> dict[str, Any]:
        """The parameters and, beside them, the remembered reports (``[[site, label,
        context], ...]``), so a saved agent or a mission snapshot refits on all of them."""
        reports = [[k, f, list(x)] for k, f, x in self.reports]
        return {**super().to_dict(), "reports": reports}

    def restored(self, data: dict[str, Any]) -> EMFP:
        """This reporter with the reports stored by :meth:`to_dict` (none stored: none)."""
        raw = data.get("reports", [])
        entries = []
        ok = isinstance(raw, list)
        for entry in raw if ok else ():
            ok = (
                isinstance(entry, list)
                and len(entry) == 3
                and all(isinstance(v, int) and not isinstance(v, bool) for v in entry[:2])
                and isinstance(entry[2], list)
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in entry[2])
            )
            if not ok:
                break
            entries.append((int(entry[0]), int(entry[1]), tuple(float(v) for v in entry[2])))
        if not ok:
            raise ValueError("em reporter: reports must be [[site, label, [context...]], ...]")
        return dataclasses.replace(self, reports=tuple(entries))

    def remember(self, site: int, label: int, context: FloatArray) -> EMFP:
        """This reporter with one more positive report of ``label`` at ``site`` (context (C,))."""
        entry = (int(site), int(label), tuple(float(v) for v in context))
        return dataclasses.replace(self, reports=(*self.reports, entry))

    def refit(
        self, log_lambda: FloatArray, n_labels: int, counts: FloatArray | None = None
    ) -> EMFP:
        r"""The FP at the EM fixed point given :math:`\log\Lambda_i` (n,), each report's
        predictive log probability under the current belief of its site; ``counts`` (n,): how
        many reports each entry stands for (default one each).

        The fixed point maximises :math:`\ell(\epsilon) = \sum_i c_i \log((1-\epsilon)
        \Lambda_i + \epsilon/F) + b\log\epsilon + a\log(1-\epsilon)`, which is concave, so it
        is found directly as the root of :math:`\ell'` (Brent's method) rather than by the
        slow EM iteration itself.
        """
        from scipy.optimize import brentq

        lam = np.exp(np.asarray(log_lambda, dtype=np.float64))
        weight = np.ones(lam.shape[0]) if counts is None else np.asarray(counts, dtype=np.float64)
        gap = 1.0 / n_labels - lam

        def slope(eps: float) -> float:
            return float(weight @ (gap / (lam + eps * gap)) + self.b / eps - self.a / (1.0 - eps))

        lo, hi = EM_EDGE, 1.0 - EM_EDGE
        fp = (
            float(brentq(slope, lo, hi, xtol=EM_TOL))
            if slope(lo) > 0 > slope(hi)
            else (lo if slope(lo) <= 0 else hi)
        )
        return dataclasses.replace(self, fp_rate=fp)
