r"""Reporters: who sent a report, and how reliable they are (docs/math.md, 'Reporters').

A reporter is a frozen component that says which FP rate :math:`p(\zeta = 0)` PSDA assumes
for that reporter's next report, and how it changes after a report:

* :class:`GivenFP` (``"given"``): a known FP rate that never changes;
* :class:`LearnedFP` (``"learned"``): a Beta distribution on the reporter's FP, learned online
  from PSDA's association probabilities.

The approximation of :class:`LearnedFP`: the exact joint posterior of the beliefs and the FP
after n reports is a mixture over the :math:`2^n` correct/wrong assignments; instead, after
each report fused with the current FP estimate, the expected counts are added,
:math:`a \mathrel{+}= \gamma_1`, :math:`b \mathrel{+}= \gamma_0` (the Beta posterior of the FP
if :math:`\zeta` had been seen with probability :math:`\gamma_1`; an online EM step). The FP
the next PSDA uses is the posterior mean :math:`b / (a + b)`, or, with ``quantile`` set, that
quantile of :math:`\mathrm{Beta}(b, a)` (a quantile above 0.5 is conservative: assuming too
high an FP is the safe side).

The state lives in the component's parameters (``a`` and ``b`` after the reports so far), so
a reporter is saved and loaded exactly as any component (:meth:`~oacmab.component.Component.
to_dict`); :meth:`Reporter.learn` returns the new value.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..component import Component, Registry, param

__all__ = ["REPORTERS", "GivenFP", "LearnedFP", "Reporter"]

#: Reporter models by short name: given, learned.
REPORTERS: Registry[type[Reporter]] = Registry("reporter")


class Reporter(Component):
    """Base of the reporter models."""

    def fp_rate_estimate(self) -> float:
        """The FP rate PSDA assumes for this reporter's next report."""
        raise NotImplementedError

    def learn(self, gamma1: float | None) -> Reporter:
        """This reporter after a report that PSDA found correct with probability ``gamma1``
        (None: a rule without association probabilities; nothing is learned)."""
        return self


@REPORTERS.register("given")
@dataclass(frozen=True)
class GivenFP(Reporter):
    """A reporter whose FP rate is known and fixed."""

    fp_rate: float | None = param(
        None,
        "The reporter's FP rate p(zeta=0); unset in a simulation: the reporter's true FP.",
        ge=0.0,
        le=1.0,
        optional=True,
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
