r"""The scientists' channel: delayed, possibly wrong semantic reports (Sec. IV-B, Fig. comm).

After every :math:`\Delta`-th step t the lander downlinks its visits of steps
:math:`t-\Delta+1..t`; :math:`\delta` steps later (at the end of step :math:`t+\delta`, so
before the decision of step :math:`t+\delta+1`) one report per downlinked visit arrives. A
report is correct (:math:`\zeta = 1`) with probability :math:`1 - FP`, its label then drawn
from the site's true label distribution; otherwise (:math:`\zeta = 0`) its label is uniform
over the F labels, which may by chance equal a likely true label. Reports due after the
horizon never arrive.

The randomness of a report is a function of (step referred to, site, report index) only, drawn
once per run, so every agent of a run sees the same report for the same visit (common random
numbers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import FloatArray
from .scenario import Scenario
from .specs import ChannelSpec


@dataclass(frozen=True)
class Report:
    """One scientist's report: ``site`` showed ``label`` at step ``step_ref``; it arrives at the
    end of step ``step_arrive``. ``correct`` (:math:`\\zeta = 1`) is for analysis only."""

    site: int
    step_ref: int
    step_arrive: int
    label: int
    correct: bool


@dataclass(frozen=True)
class ChannelNoise:
    """Pre-drawn uniforms of one run, each of shape (T + 1, K, R) (index 0 unused)."""

    u_wrong: FloatArray
    u_true_label: FloatArray
    u_uniform_label: FloatArray

    @classmethod
    def draw(
        cls, rng: np.random.Generator, horizon: int, n_sites: int, reports_per_visit: int
    ) -> ChannelNoise:
        shape = (horizon + 1, n_sites, reports_per_visit)
        return cls(rng.random(shape), rng.random(shape), rng.random(shape))


def draw_label(probs: FloatArray, u: float) -> int:
    """Inverse-CDF draw of a label from ``probs`` (F,) with the uniform ``u``."""
    cdf = np.cumsum(probs)
    return int(min(np.searchsorted(cdf, u * cdf[-1], side="right"), probs.shape[0] - 1))


def downlink_steps(channel: ChannelSpec, horizon: int) -> list[int]:
    """Steps after which the lander downlinks: :math:`\\Delta, 2\\Delta, ...`."""
    if not channel.enabled:
        return []
    return list(range(channel.downlink_interval, horizon + 1, channel.downlink_interval))


def make_reports(
    channel: ChannelSpec,
    scenario: Scenario,
    noise: ChannelNoise,
    visits: dict[int, int],
    downlink_step: int,
) -> list[Report]:
    """Reports produced by the downlink after ``downlink_step``.

    visits : {step: site} of the agent so far. With ``report_on = "visited"`` there is one
    report (``reports_per_visit`` of them) per visit in the window; with ``"all"`` one per site.
    """
    start = downlink_step - channel.downlink_interval + 1
    arrive = downlink_step + channel.report_delay
    probs = scenario.label_probs
    n_labels = scenario.n_labels
    if channel.report_on == "visited":
        targets = [(s, visits[s]) for s in range(start, downlink_step + 1) if s in visits]
    else:
        targets = [(downlink_step, k) for k in range(scenario.n_sites)]
    out = []
    for step, site in targets:
        for j in range(channel.reports_per_visit):
            correct = bool(noise.u_wrong[step, site, j] >= channel.fp_rate)
            if correct:
                label = draw_label(probs[site], noise.u_true_label[step, site, j])
            else:
                label = min(int(noise.u_uniform_label[step, site, j] * n_labels), n_labels - 1)
            out.append(Report(site, step, arrive, label, correct))
    return out
