"""The ``oacmab`` command line: ``run``, ``summary``, ``reproduce`` and ``plot``.

User mistakes (missing file, bad TOML, a field out of range, an output directory of another
config) exit with status 2 and one line ``oacmab: error: ...``, without a traceback. A failing
run (a bug) exits with status 1 and shows its traceback; finished runs are kept.

Subcommands are registered in :data:`COMMANDS`: each is a function adding its parser to the
subparsers and setting ``handler`` (a function ``args -> exit status``).
"""

from __future__ import annotations

import argparse
import math
import sys
import textwrap
import traceback
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

EXIT_USAGE = 2
EXIT_FAILURE = 1
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line ``oacmab: error: ...`` (exit status 2)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"oacmab: error: {message} (see '{self.prog} --help')\n")


def fail(message: str, status: int = EXIT_USAGE) -> int:
    sys.stderr.write(f"oacmab: error: {message}\n")
    return status


# ---- oacmab run ------------------------------------------------------------------------------


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def add_execution_arguments(parser: argparse.ArgumentParser) -> None:
    """``--workers``, ``--executor``, ``--scheduler`` and ``--progress`` (run, reproduce)."""
    parser.add_argument(
        "--workers",
        "-j",
        type=positive_int,
        metavar="N",
        default=None,
        help="worker processes (local) or LocalCluster workers (dask); default: the core count",
    )
    parser.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="local worker processes (default) or a Dask distributed cluster",
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDR",
        default=None,
        help="Dask scheduler address (e.g. tcp://host:8786); without it --executor dask "
        "starts a LocalCluster",
    )
    parser.add_argument(
        "--progress",
        choices=("auto", "always", "never"),
        default="auto",
        help="progress bar on stderr: auto (only on a terminal), always, never",
    )


PROGRESS = {"auto": None, "always": True, "never": False}


def guarded(args: argparse.Namespace, body: Callable[[], int]) -> int:
    """Run ``body`` (a sweep into ``args.out``), turning its failures into exit statuses:
    a user mistake -> 2 and one line; a failing run (a bug) -> 1 with its traceback;
    Ctrl-C -> 130. Finished runs are always kept."""
    from oacmab.config import ConfigError
    from oacmab.runner import ExecutorError, SweepError, TaskError
    from oacmab.storage import ResultsError

    if args.scheduler is not None and args.executor != "dask":
        return fail("--scheduler ADDR needs --executor dask")
    try:
        return body()
    except (ConfigError, SweepError, ExecutorError, ResultsError) as exc:
        return fail(str(exc))
    except TaskError as exc:
        traceback.print_exception(exc.error, file=sys.stderr)
        key = getattr(exc.item, "key", None)
        return fail(
            f"run {key} failed: {exc}; finished runs are kept, rerun to resume", EXIT_FAILURE
        )
    except KeyboardInterrupt:
        return fail(
            f"interrupted; finished runs are kept in {args.out}: run the same command to resume",
            EXIT_INTERRUPTED,
        )


def _add_run(sub: Any) -> None:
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


def _add_summary(sub: Any) -> None:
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


# ---- entry point -----------------------------------------------------------------------------


def _add_reproduce(sub: Any) -> None:
    from oacmab.reproduce.cli import add_reproduce

    add_reproduce(sub)


def _add_plot(sub: Any) -> None:
    from oacmab.reproduce.cli import add_plot

    add_plot(sub)


#: Subcommands in the order ``--help`` lists them.
COMMANDS: list[Callable[[Any], None]] = [_add_run, _add_summary, _add_reproduce, _add_plot]


def build_parser() -> argparse.ArgumentParser:
    """The ``oacmab`` argument parser with every registered subcommand."""
    from oacmab import __version__

    parser = _Parser(
        prog="oacmab",
        description="Observation-augmented contextual bandits: Monte Carlo sweeps of the "
        "lander site-selection study (Wakayama & Ahmed, RA-L 2024).",
    )
    parser.add_argument("--version", action="version", version=f"oacmab {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        return handler(args)
    except KeyboardInterrupt:
        return fail("interrupted", EXIT_INTERRUPTED)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
