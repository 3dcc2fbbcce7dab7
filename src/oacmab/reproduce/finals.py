"""The final-regret rows of one stored sweep, with the seed of every run."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..config import parse_config
from ..storage import load_final_regret, read_manifest


def sweep_final_regrets(directory: Path, experiment: str) -> pd.DataFrame:
    """One row per (scenario, agent, run) of the sweep stored in ``directory``: its final
    cumulative regret and ``experiment``, ``horizon``, ``root_seed``, ``seed_index`` and
    ``fp_rate``, so that the run's seed ``SeedSequence(root_seed, spawn_key=(seed_index, run))``
    can be rebuilt (a scenario's ``seed_group`` is its seed index when set)."""
    manifest = read_manifest(directory)
    config = parse_config(manifest["config"], source=str(directory / "manifest.json"))
    seed_index: dict[str, int] = {}
    fp_rate: dict[str, float] = {}
    for i, scenario in enumerate(config.scenarios):
        group = getattr(scenario, "seed_group", None)
        seed_index[config.scenario_name(i)] = i if group is None else int(group)
        fp_rate[config.scenario_name(i)] = float(config.fp_rate(i))
    final = load_final_regret(directory)
    return final.assign(
        experiment=experiment,
        horizon=int(config.horizon),
        root_seed=int(config.root_seed),
        seed_index=final.scenario.map(seed_index).astype("int64"),
        fp_rate=final.scenario.map(fp_rate).astype("float64"),
    )
