"""Tables of the AIF-gap study (the output of run.py), as markdown on stdout.

    python docs/results/investigation/aif_gap/analyse.py out/aif_gap > results.md

Per case: every agent's mean final regret (± 1 s.e., n), its paired difference from the
library's AIF (one-sided paired t and Wilcoxon tests that the variant is lower, Holm over the
variants of the case), the quantiles of its final regret, the fraction of steps on the best
site, the share of runs that end on a wrong site (the site chosen most in the last quarter of
the run is not the best) and the share "locked" onto a wrong site (that site, not the best,
was chosen in at least 80 % of the last quarter; an epsilon-greedy agent with epsilon = 0.25
can hardly reach 80 %, so compare the "ends on" column across policies).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from oacmab.analysis import (
    bimodality_coefficient,
    dip_test,
    gaussian_mixture_bic,
    holm_family,
    paired_comparison,
)

BASE = "aif/psda"
LOCK_SHARE = 0.8


def lock_table(steps: pd.DataFrame, sites: pd.DataFrame) -> pd.DataFrame:
    """Per (case, agent, run): fraction on best site, locked onto a wrong site, psi gap."""
    horizon = int(steps.t.max())
    best = sites.loc[sites.groupby(["case", "run"]).psi.idxmax(), ["case", "run", "site", "psi"]]
    best = best.rename(columns={"site": "best", "psi": "psi_best"})
    s = steps.merge(best, on=["case", "run"])
    s["on_best"] = s.arm == s.best
    tail = s[s.t > horizon - horizon // 4]
    mode = tail.groupby(["case", "agent", "run"]).arm.agg(lambda a: a.value_counts().index[0])
    share = tail.groupby(["case", "agent", "run"]).arm.agg(
        lambda a: a.value_counts().iloc[0] / len(a)
    )
    out = pd.DataFrame({"mode": mode, "share": share}).reset_index()
    out = out.merge(best, on=["case", "run"])
    frac = s.groupby(["case", "agent", "run"]).on_best.mean().rename("on_best").reset_index()
    out = out.merge(frac, on=["case", "agent", "run"])
    psi = sites.set_index(["case", "run", "site"]).psi
    out["psi_mode"] = [
        psi[(c, r, m)] for c, r, m in zip(out.case, out.run, out["mode"], strict=True)
    ]
    out["ends_wrong"] = out["mode"] != out.best
    out["locked_wrong"] = (out.share >= LOCK_SHARE) & out.ends_wrong
    out["gap"] = out.psi_best - out.psi_mode
    return out


def main(directory: str) -> None:
    d = Path(directory)
    steps = pd.read_parquet(d / "steps.parquet")
    sites = pd.read_parquet(d / "sites.parquet")
    final = steps[steps.t == steps.t.max()]
    locks = lock_table(steps, sites)
    agents = list(dict.fromkeys(steps.agent))
    print(f"# AIF gap study: `{directory}` (T = {int(steps.t.max())})\n")
    for case in dict.fromkeys(final.case):
        wide = final[final.case == case].pivot(index="run", columns="agent", values="regret")
        n = len(wide)
        print(f"## {case} ({n} runs, FP = 0, with the reports)\n")
        tests = holm_family(
            [
                paired_comparison(wide[a].to_numpy(), wide[BASE].to_numpy(), "less", label=a)
                for a in agents
                if a != BASE
            ]
        )
        by = {t.label: t for t in tests}
        lk = locks[locks.case == case].set_index(["agent", "run"])
        print(
            "| agent | final regret | diff vs AIF | p t (lower) | p Wilcoxon (lower) | "
            "Holm p (t / W) | median | q90 | max | on best site | ends on a wrong site | "
            "locked on a wrong site |"
        )
        print(
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
        )
        for a in sorted(agents, key=lambda x: wide[x].mean()):
            x = wide[a].to_numpy()
            se = x.std(ddof=1) / np.sqrt(x.size)
            la = lk.loc[a]
            if a == BASE:
                cmp = "(baseline) | | | "
            else:
                t = by[a]
                cmp = (
                    f"{t.diff_mean:+.2f} ± {t.diff_se:.2f} | {t.p_t:.2g} | {t.p_rank:.2g} | "
                    f"{t.p_t_holm:.2g} / {t.p_rank_holm:.2g}"
                )
            print(
                f"| {a} | {x.mean():.2f} ± {se:.2f} | {cmp} | {np.median(x):.2f} | "
                f"{np.quantile(x, 0.9):.2f} | {x.max():.2f} | {la.on_best.mean():.3f} | "
                f"{la.ends_wrong.mean():.2f} | {la.locked_wrong.mean():.2f} |"
            )
        print()
        # distribution of AIF's regret: does a share of locked runs drive the mean?
        x = wide[BASE]
        la = lk.loc[BASE]
        locked = la.locked_wrong.reindex(x.index)
        dip, p = dip_test(x.to_numpy())
        fit = gaussian_mixture_bic(x.to_numpy())
        print(
            f"AIF's final regret: Sarle {bimodality_coefficient(x.to_numpy()):.3f}, dip "
            f"{dip:.4f} (p = {p:.2g}), ΔBIC(1 - 2 comp.) = {fit.delta:.1f}. "
            f"Runs locked on a wrong site: {int(locked.sum())} of {len(x)}, mean final regret "
            f"{x[locked].mean():.2f} (psi gap of the locked site "
            f"{la.gap[la.locked_wrong].mean():.3f}); the other runs {x[~locked].mean():.2f}. "
            f"Share of AIF's total regret from the locked runs: "
            f"{x[locked].sum() / x.sum():.2f}.\n"
        )
        if "aif-prior1/psda" in wide:
            for b in ("egreedy/psda", "softmax/psda", "greedy-bayes/psda"):
                t = paired_comparison(wide["aif-prior1/psda"], wide[b], "less")
                print(
                    f"- aif-prior1/psda minus {b}: {t.diff_mean:+.2f} ± {t.diff_se:.2f} "
                    f"(one-sided p: t {t.p_t:.2g}, Wilcoxon {t.p_rank:.2g})"
                )
        for other in ("egreedy/psda", "egreedy-bayes/psda", "ts/psda"):
            if other not in wide:
                continue
            y = wide[other]
            lo = lk.loc[other].ends_wrong.reindex(y.index)
            print(
                f"- {other}: ends on a wrong site in {int(lo.sum())} runs; AIF minus {other} "
                f"over the runs where AIF is not locked: "
                f"{(x[~locked] - y[~locked]).mean():+.2f}; where AIF is locked: "
                f"{(x[locked] - y[locked]).mean():+.2f}."
            )
        print()


if __name__ == "__main__":
    main(sys.argv[1])
