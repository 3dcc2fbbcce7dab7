"""Your own sites: simulate the study on a Theta and contexts you supply.

    python examples/own_sites.py

The paper draws Theta_k ~ U(0, 1) and binary contexts; any other generator plugs in through
``Scenario.from_arrays``. All agents face these sites with common random numbers.
"""

from __future__ import annotations

import numpy as np

from oacmab.agent import IsotropicPrior
from oacmab.sim import AgentSpec, ChannelSpec, Scenario, simulate


def main() -> None:
    rng = np.random.default_rng(42)
    n_sites, n_context, n_labels = 4, 2, 3
    theta = rng.normal(0.0, 1.0, size=(n_sites, n_context, n_labels))  # Theta_k, (K, C, F)
    theta[2, :, 0] += 1.5  # raise the logit of the preferred label f_p = 0 at site 2
    x_common = np.array([1.0, 0.5])  # e.g. sun direction, shared by all sites
    x_site = rng.uniform(0.0, 1.0, size=(n_sites, n_context))  # e.g. albedo per site
    sites = Scenario.from_arrays(theta, x_common, x_site, preferred_label=0)
    print("true psi per site:", np.round(sites.psi, 3), "best:", sites.best_site)

    prior = IsotropicPrior(mean=0.0, cov_scale=2.0)  # N(0, 2 I) for every site
    agents = [AgentSpec.parse(a, prior=prior, assumed_fp_rate=0.3) for a in ("aif/psda", "ts/psda")]
    channel = ChannelSpec(fp_rate=0.2, downlink_interval=4, report_delay=2)
    finals = {a.name: [] for a in agents}
    for run in range(5):
        res = simulate(sites, channel, agents, 60, np.random.SeedSequence(7, spawn_key=(run,)))
        for name, grp in res.steps.groupby("agent"):
            finals[str(name)].append(grp.regret.iloc[-1])
    for name, vals in finals.items():
        print(f"{name:<9} mean final regret over 5 runs: {np.mean(vals):.2f}")


if __name__ == "__main__":
    main()
