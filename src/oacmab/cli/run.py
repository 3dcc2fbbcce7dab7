"""``oacmab run`` and ``oacmab summary``."""

from __future__ import annotations

import argparse
import sys
import textwrap
from typing import TYPE_CHECKING, Any

from .common import PROGRESS, add_execution_arguments, fail, guarded, missing_extra

if TYPE_CHECKING:  # pragma: no cover - typing only
    import pandas as pd


def _fields_help() -> str:
    """The config fields for ``run --help`` (a hint where the ``study`` extra is missing)."""
    try:
        from oacmab.config import fields_help
    except ModuleNotFoundError as exc:
        return f"(the config fields need the study extra: {missing_extra(exc)})"
    return fields_help()


def add_run(sub: Any) -> None:
    parser = sub.add_parser(
        "run",
        help="run (or resume) the Monte Carlo sweep of a TOML config",
        description=textwrap.fill(
            "Run every scenario x run of CONFIG into DIR: one Parquet file pair per finished run "
            "(DIR/runs/sNNN_rNNNNN/{steps,reports}.parquet, with integrity.json) and "
            "DIR/manifest.json. Running the same command again resumes: finished runs are "
            "checked and skipped, damaged ones moved to DIR/quarantine and recomputed. More runs "
            "or scenarios appended at the end extend DIR; any other change of the config is "
            "refused.",
            width=88,
        ),
        epilog=_fields_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("config", metavar="CONFIG.toml", help="experiment config (TOML)")
    parser.add_argument("--out", "-o", metavar="DIR", required=True, help="results directory")
    add_execution_arguments(parser)
    parser.add_argument(
        "--max-memory",
        metavar="SIZE",
        type=_memory,
        default=argparse.SUPPRESS,  # unset: the runner's default limit
        help="refuse a sweep whose estimated peak memory is above SIZE (e.g. 8G, 500M, 40%%, "
        "or none); default: the runner's limit, a share of the machine's memory "
        "(oacmab.runner.resources.DEFAULT_MEMORY_FRACTION)",
    )
    parser.set_defaults(handler=_cmd_run)


def _memory(text: str) -> int | None:
    from oacmab.runner.resources import parse_memory

    try:
        return parse_memory(text)
    except ValueError as exc:
        message = str(exc).removeprefix(f"--max-memory {text!r}: ")
        raise argparse.ArgumentTypeError(message) from None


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
            config,
            args.out,
            executor,
            workers=args.workers,
            progress=PROGRESS[args.progress],
            max_memory=getattr(args, "max_memory", "default"),
            batch_size=args.batch_size,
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


def summary_table(directory: str) -> pd.DataFrame:
    """``oacmab summary``'s table: scenario, agent, runs, regret(T) mean, s.e. (pandas
    ``mean`` and ``sem``, the sample standard deviation over sqrt(n); NaN for one run)."""
    from oacmab.storage import load_final_regret

    final = load_final_regret(directory)
    return (
        final.groupby(["scenario", "agent"], sort=False)["regret"]
        .agg(runs="size", mean="mean", se="sem")
        .reset_index()
    )


def format_summary(table: pd.DataFrame, runs: int) -> str:
    """``table`` as aligned text (``DataFrame.to_string``): text columns left, numbers right;
    an incomplete scenario shows ``n/runs``, a missing standard error ``-``."""
    import pandas as pd

    text = {c: table[c].astype(str) for c in ("scenario", "agent")}
    widths = {c: max(len(c), int(v.str.len().max())) for c, v in text.items()}
    shown = pd.DataFrame(
        {
            **{c: v.str.ljust(widths[c]) for c, v in text.items()},
            "runs": [f"{n}" if n == runs else f"{n}/{runs}" for n in table["runs"]],
            "regret(T) mean": table["mean"].map("{:.3f}".format),
            "s.e.": table["se"].map(lambda v: "-" if pd.isna(v) else f"{v:.3f}"),
        }
    )
    header = {c: c.ljust(widths[c]) for c in widths}
    return shown.rename(columns=header).to_string(index=False)


def _cmd_summary(args: argparse.Namespace) -> int:
    from oacmab.storage import finished_runs, read_manifest

    manifest = read_manifest(args.directory)
    table = summary_table(args.directory)
    if table.empty:
        return fail(f"{args.directory}: no finished runs yet")
    config = manifest["config"]
    n_done = len(finished_runs(args.directory))
    n_total = len(config["scenarios"]) * config["runs"]
    print(
        f"{args.directory}: {n_done}/{n_total} runs finished, T = {config['horizon']}, "
        f"root seed {config['root_seed']}, oacmab {manifest.get('oacmab_version', '?')}"
    )
    print("cumulative pseudo-regret at t = T: mean and standard error over runs")
    print(format_summary(table, int(config["runs"])))
    return 0
