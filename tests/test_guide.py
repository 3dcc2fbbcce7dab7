"""guide.md's rows of the structure study's families on a small synthetic results set, against
a hand computation: the best agent and its interval, the runner-up, both Holm-adjusted
p-values (a paired t test by its formula, the exact Wilcoxon signed-rank test by enumerating
the 2^n sign patterns) and the verdicts; structure.md's summary is the same table."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from oacmab.reproduce import structure
from oacmab.reproduce.decision import decision_table
from oacmab.reproduce.guide import guide_lines
from oacmab.reproduce.markdown import p_value

N = 10
BASE = 3.0 + 0.1 * np.arange(N)  # the best agent's final regrets, mean 3.45
#: TS's differences from the best: distinct magnitudes, mixed signs (no detectable difference)
TS_DIFF = np.array([0.9, -0.35, 0.6, -0.15, 0.45, -0.7, 0.25, -0.05, 0.8, -0.55])
AIF_DIFF = 2.0 + 0.1 * np.arange(N)  # AIF's: all positive (significantly worse)


def _finals() -> pd.DataFrame:
    """Final regrets of the ``shared`` family (best ts[shared]/psda, runner-up egreedy/psda,
    the paper's aif/psda worse, ts/psda alike) and the ``vbis`` family (the paper's aif/psda
    best)."""
    rows = []
    shared = {
        "ts[shared]/psda": BASE,
        "egreedy/psda": BASE + 0.1,
        "ts/psda": BASE + TS_DIFF,
        "aif/psda": BASE + AIF_DIFF,
    }
    vbis = {"aif/psda": BASE, "ts[vbis]/psda": BASE + 1.0}
    for fam, agents in (("shared", shared), ("vbis", vbis)):
        for agent, regret in agents.items():
            variant = agent[agent.index("[") + 1 : agent.index("]")] if "[" in agent else "per-site"
            rows += [
                {"family": fam, "variant": variant, "agent": agent, "run": r, "regret": x}
                for r, x in enumerate(regret)
            ]
    return pd.DataFrame(rows)


def _data() -> dict[str, object]:
    meta = {"runs": N, "horizon": 100, "root_seed": 1, "seconds": {}}
    return {"meta": meta, "finals": _finals(), "learned_fp": pd.DataFrame()}


def _t_two_sided(d: np.ndarray) -> float:
    t = d.mean() / (d.std(ddof=1) / np.sqrt(d.size))
    return float(2.0 * stats.t.sf(abs(t), d.size - 1))


def _wilcoxon_exact_two_sided(d: np.ndarray) -> float:
    """Every one of the 2^n sign patterns of the ranks is equally likely under the null."""
    ranks = stats.rankdata(np.abs(d))
    w = ranks[d > 0].sum()
    null = np.array([sum(s) for s in itertools.product(*[(0.0, r) for r in ranks])])
    centre = ranks.sum() / 2.0
    return float(np.mean(np.abs(null - centre) >= abs(w - centre) - 1e-9))


def _holm(ps: list[float]) -> list[float]:
    order = np.argsort(ps)
    out, running = [0.0] * len(ps), 0.0
    for i, k in enumerate(order):
        running = max(running, min(1.0, (len(ps) - i) * ps[k]))
        out[k] = running
    return out


def _rows(lines: list[str]) -> dict[str, str]:
    return {ln.split(" | ")[0][2:]: ln for ln in lines if ln.startswith("| ") and " | K = " in ln}


def test_structure_family_rows_as_a_hand_computation_says() -> None:
    lines, size = decision_table(structure.GUIDE_FAMILIES, {structure.NAME: _data()})
    rows = _rows(lines)
    assert set(rows) == {"shared", "vbis"}  # families without stored runs give no row
    assert size == 2  # shared: aif/psda and ts/psda against the best; vbis: none (best)

    cells = rows["shared"].split(" | ")
    assert cells[1] == "K = 20" and cells[2] == "10"
    half = stats.t.ppf(0.975, N - 1) * BASE.std(ddof=1) / np.sqrt(N)
    assert cells[3] == f"ts[shared]/psda: 3.45 [{3.45 - half:.2f}, {3.45 + half:.2f}]"
    assert cells[4] == "egreedy/psda: 3.55"

    p_t = _holm([_t_two_sided(AIF_DIFF), _t_two_sided(TS_DIFF)])
    p_w = _holm([_wilcoxon_exact_two_sided(d) for d in (AIF_DIFF, TS_DIFF)])
    assert p_w[0] == 2 * 2.0 / 2**N  # every difference positive: 2 / 2^n, Holm x 2
    verdicts = cells[5].removesuffix(" |")
    assert f"aif/psda: +{AIF_DIFF.mean():.2f}; p {p_value(p_t[0])}, {p_value(p_w[0])}; " in verdicts
    assert f"ts/psda: +{TS_DIFF.mean():.2f}; p {p_value(p_t[1])}, {p_value(p_w[1])}; " in verdicts
    assert p_t[1] > 0.05 and p_w[1] > 0.05 and max(p_t[0], p_w[0]) < 0.05
    aif_part, ts_part = verdicts.split("; ts/psda")
    assert aif_part.endswith(": contradicted") and ts_part.endswith(": not detectable")

    vbis = rows["vbis"].split(" | ")
    assert vbis[3].startswith("aif/psda: 3.45 [") and vbis[4] == "ts[vbis]/psda: 4.45"
    assert vbis[5] == "aif/psda: is the best |"  # ts/psda is not in the vbis data: no test


def test_reliability_rows_compare_the_papers_known_fp() -> None:
    fam = structure.family("reliability")
    assert structure.paper_agents(fam) == ("aif[true]/psda", "ts[true]/psda")
    assert structure.paper_agents(structure.family("K1000")) == ("aif/psda", "ts/psda")


def test_structure_md_summary_is_the_guides_rows(tmp_path: Path) -> None:
    data = _data()
    text = structure.write(tmp_path, data).read_text()
    guide = guide_lines({structure.NAME: data})
    ours = _rows(guide)
    assert ours and all(f"\n{row}\n" in text for row in ours.values())
    header = " ".join(guide[:4])
    assert "both Holm-adjusted p-values" in header and "below 0.05" in header
    assert "both Holm-adjusted p-values" in text
