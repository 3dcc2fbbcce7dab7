"""The online agent in a mission loop, with nothing but the core installed.

    python examples/online_agent.py [beliefs.npz]

A lander picks sites by expected free energy, reads a label at each, fuses the scientists'
(possibly wrong) reports by PSDA, and saves its beliefs after every step, as a mission
computer would. The "world" here is a fixed Theta drawn once; a real mission replaces
``read_label`` and ``scientists`` with its instruments and its downlink.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.special import softmax

from oacmab import PSDA, Agent, Runnalls
from oacmab.policy import ActiveInference

K, C, F, F_P = 5, 3, 4, 0  # sites, context length, labels, preferred label


def main(path: Path) -> int:
    world = np.random.default_rng(2024)  # the true sites (unknown to the agent)
    theta = world.uniform(0.0, 1.0, size=(K, C, F))
    contexts = (world.random((K, C)) < 0.5).astype(float) + (world.random(C) < 0.5)
    true_probs = softmax(np.einsum("kcf,kc->kf", theta, contexts), axis=1)

    def read_label(site: int) -> int:
        return int(world.choice(F, p=true_probs[site]))

    agent = Agent(
        contexts,
        n_labels=F,
        preferred_label=F_P,
        policy=ActiveInference(),
        fusion=PSDA(fp_rate=0.2),  # the FP rate assumed for the scientists' reports
        reducer=Runnalls(max_components=10),
    )
    rng = np.random.default_rng(7)  # the agent's own randomness
    visits = []
    for step in range(1, 21):
        decision = agent.decide(rng)
        agent.observe(decision.site, read_label(decision.site))
        visits.append(decision.site)
        if step % 4 == 0:  # a downlink: one report per visit, 20 % of them wrong
            for site in visits[-4:]:
                wrong = world.random() < 0.2
                label = int(world.integers(F)) if wrong else read_label(site)
                info = agent.report(site, label)
                print(f"  step {step:2d}: site {site} label {label}: gamma1 = {info.gamma1:.3f}")
        agent.save(path)  # atomic and durable: a reboot resumes from here
    resumed = Agent.load(path, n_sites=K, n_context=C, n_labels=F)
    assert all(a == b for a, b in zip(agent.beliefs, resumed.beliefs, strict=True))
    final = resumed.decide(rng)
    best = int(np.argmax(true_probs[:, F_P]))
    print(f"EFE per site: {np.array2string(final.scores, precision=3)}")
    print(
        f"next site {final.site}; true best site {best}; visits {np.bincount(visits, minlength=K)}"
    )
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1:
        sys.exit(main(Path(sys.argv[1])))
    with tempfile.TemporaryDirectory() as tmp:
        sys.exit(main(Path(tmp) / "beliefs.npz"))
