"""``oacmab run`` and ``oacmab summary``."""

from __future__ import annotations

import argparse
import math
import sys
import textwrap
from collections.abc import Sequence
from typing import Any

from .common import PROGRESS, add_execution_arguments, fail, guarded


def add_run(sub: Any) -> None:
    from oacmab.config import fields_help

    parser = sub.add_parser(
        "run",
        help="run (or resume) the Monte Carlo sweep of a TOML config",
        description=textwrap.fill(
            "Run every scenario x run of CONFIG into DIR: one Parquet file pair per finished run "
            "(DIR/runs/sNNN_rNNNNN/{steps,reports}.parquet) and DIR/manifest.json. Running the "
            "same command again resumes, skipping finished runs; a DIR holding results of a "
            "different config is refused.",
            width=88,
        ),
        epilog=fields_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("config", metavar="CONFIG.toml", help="experiment config (TOML)")
    parser.add_argument("--out", "-o", metavar="DIR", required=True, help="results directory")
    add_execution_arguments(parser)
    parser.set_defaults(handler=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    from oacmab.config import ConfigError, load_config
    from oacmab.runner import make_executor, run_sweep

    try:
        config = load_config(args.config)
    except ConfigError as exc:
        return fail(str(exc))

    def body() -> int:
        executor = None
        if args.executor == "dask":
            executor = make_executor("dask", workers=args.workers, scheduler=args.scheduler)
        report = run_sweep(
            config, args.out, executor, workers=args.workers, progress=PROGRESS[args.progress]
        )
        sys.stderr.write(f"oacmab: {report.line()}\n")
        return 0

    return guarded(args, body)


# ---- oacmab summary --------------------------------------------------------------------------


def add_summary(sub: Any) -> None:
    parser = sub.add_parser(
        "summary",
        help="final cumulative regret (mean and standard error) per scenario and agent",
        description="Print the cumulative pseudo-regret at t = T, mean and standard error over "
        "the finished runs, for every scenario and agent of a results directory.",
    )
    parser.add_argument("directory", metavar="DIR", help="results directory of 'oacmab run'")
    parser.set_defaults(handler=_cmd_summary)


def summary_table(directory: str) -> tuple[list[str], list[list[str]]]:
    """Header and rows of ``oacmab summary``: scenario, agent, runs, regret mean, s.e."""
    from oacmab.storage import load_final_regret, read_manifest

    manifest = read_manifest(directory)
    final = load_final_regret(directory)
    runs = manifest["config"]["runs"]
    header = ["scenario", "agent", "runs", "regret(T) mean", "s.e."]
    rows: list[list[str]] = []
    groups = final.groupby(["scenario", "agent"], sort=False)["regret"]
    for (scenario, agent), values in groups:
        n = int(values.size)
        mean = float(values.mean())
        se = float(values.std(ddof=1)) / math.sqrt(n) if n > 1 else math.nan
        rows.append(
            [
                str(scenario),
                str(agent),
                f"{n}" if n == runs else f"{n}/{runs}",
                f"{mean:.3f}",
                "-" if math.isnan(se) else f"{se:.3f}",
            ]
        )
    return header, rows


def format_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A plain aligned table: text columns left-aligned, numeric ones right-aligned."""
    widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(header)]
    numeric = [all(_is_number(r[i]) for r in rows) and bool(rows) for i in range(len(header))]

    def line(cells: Sequence[str]) -> str:
        parts = [
            c.rjust(w) if num else c.ljust(w)
            for c, w, num in zip(cells, widths, numeric, strict=True)
        ]
        return "  ".join(parts).rstrip()

    rule = "  ".join("-" * w for w in widths)
    return "\n".join([line(header), rule, *(line(r) for r in rows)])


def _is_number(text: str) -> bool:
    if text == "-":
        return True
    try:
        float(text.split("/")[0])
    except ValueError:
        return False
    return True


def _cmd_summary(args: argparse.Namespace) -> int:
    from oacmab.storage import ResultsError, finished_runs, read_manifest

    try:
        manifest = read_manifest(args.directory)
        header, rows = summary_table(args.directory)
    except ResultsError as exc:
        return fail(str(exc))
    if not rows:
        return fail(f"{args.directory}: no finished runs yet")
    config = manifest["config"]
    n_done = len(finished_runs(args.directory))
    n_total = len(config["scenarios"]) * config["runs"]
    print(
        f"{args.directory}: {n_done}/{n_total} runs finished, T = {config['horizon']}, "
        f"root seed {config['root_seed']}, oacmab {manifest.get('oacmab_version', '?')}"
    )
    print("cumulative pseudo-regret at t = T: mean and standard error over runs")
    print(format_table(header, rows))
    return 0


