"""``oacmab reproduce`` and ``oacmab plot`` subcommands (registered by :mod:`oacmab.cli`)."""

from __future__ import annotations

import argparse
import sys
import textwrap
import traceback
from typing import Any

from .experiments import EXPERIMENTS

EXIT_USAGE = 2
EXIT_FAILURE = 1
EXIT_INTERRUPTED = 130


def _fail(message: str, status: int = EXIT_USAGE) -> int:
    sys.stderr.write(f"oacmab: error: {message}\n")
    return status


def _int_at_least_one(flag: str) -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be an integer, got {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{flag} must be >= 1, got {value}")
        return value

    return parse


def add_reproduce(sub: Any) -> None:
    lines = [
        f"  {e.name:<22} Fig. {e.figure}: {e.description} (default {e.runs} runs, T = {e.horizon})"
        for e in EXPERIMENTS.values()
    ]
    lines.append(f"  {'all':<22} every experiment above")
    parser = sub.add_parser(
        "reproduce",
        help="run an experiment of the paper's Sec. IV, draw its figures and check its claims",
        description=textwrap.fill(
            "Run EXPERIMENT into DIR (DIR/<experiment>/: the runner's results), draw the "
            "paper's figures (DIR/figures/*.png and .pdf) and write DIR/report.md, which "
            "checks each claim of Sec. IV-C against the measured numbers. Running it again "
            "resumes: finished runs are kept, never recomputed or duplicated.",
            width=88,
        )
        + "\n\nexperiments:\n"
        + "\n".join(lines),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("experiment", metavar="EXPERIMENT", help="an experiment name, or all")
    parser.add_argument("--out", "-o", metavar="DIR", required=True, help="output directory")
    parser.add_argument(
        "--runs",
        type=_int_at_least_one("--runs"),
        default=None,
        metavar="N",
        help="Monte Carlo runs (default: the paper's)",
    )
    parser.add_argument(
        "--horizon",
        type=_int_at_least_one("--horizon"),
        default=None,
        metavar="T",
        help="steps per run (default: the paper's)",
    )
    parser.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="local worker processes (default) or a Dask cluster",
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDR",
        default=None,
        help="Dask scheduler address; without it --executor dask starts a LocalCluster",
    )
    parser.add_argument(
        "--workers",
        "-j",
        type=_int_at_least_one("--workers"),
        default=None,
        metavar="N",
        help="worker processes; default: the core count",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="S",
        help="root seed (default 2024; each experiment offsets it)",
    )
    parser.add_argument(
        "--progress",
        choices=("auto", "always", "never"),
        default="auto",
        help="progress bar on stderr: auto (only on a terminal), always, never",
    )
    parser.set_defaults(handler=cmd_reproduce)


def cmd_reproduce(args: argparse.Namespace) -> int:
    from ..config import ConfigError
    from ..runner import ExecutorError, SweepError, TaskError
    from ..storage import ResultsError
    from .driver import DEFAULT_ROOT_SEED, ExecutorChoice, ReproduceError, reproduce

    if args.scheduler is not None and args.executor != "dask":
        return _fail("--scheduler ADDR needs --executor dask")
    if args.seed is not None and args.seed < 0:
        return _fail(f"--seed must be >= 0, got {args.seed}")
    progress = {"auto": None, "always": True, "never": False}[args.progress]
    try:
        summary = reproduce(
            args.experiment,
            args.out,
            runs=args.runs,
            horizon=args.horizon,
            executor=ExecutorChoice(args.executor, args.workers, args.scheduler),
            root_seed=DEFAULT_ROOT_SEED if args.seed is None else args.seed,
            progress=progress,
        )
    except (ReproduceError, ConfigError, SweepError, ExecutorError, ResultsError) as exc:
        return _fail(str(exc))
    except TaskError as exc:
        traceback.print_exception(exc.error, file=sys.stderr)
        return _fail(f"a run failed: {exc}; finished runs are kept, rerun to resume", EXIT_FAILURE)
    except KeyboardInterrupt:
        return _fail(
            f"interrupted; finished runs are kept in {args.out}: run the same command to resume",
            EXIT_INTERRUPTED,
        )
    total = sum(summary.seconds.values())
    sys.stderr.write(
        f"oacmab: {len(summary.figures)} figure files in {args.out}/figures, report "
        f"{summary.report}; wall time {total:.1f} s\n"
    )
    return 0


def add_plot(sub: Any) -> None:
    parser = sub.add_parser(
        "plot",
        help="redraw every figure and report.md from stored results (no simulation)",
        description="Redraw DIR/figures/*.png|pdf and DIR/report.md from the results that "
        "'oacmab reproduce' stored in DIR.",
    )
    parser.add_argument("directory", metavar="DIR", help="a directory written by reproduce")
    parser.set_defaults(handler=cmd_plot)


def cmd_plot(args: argparse.Namespace) -> int:
    from ..storage import ResultsError
    from .driver import ReproduceError, redraw

    try:
        figures, report = redraw(args.directory)
    except (ReproduceError, ResultsError) as exc:
        return _fail(str(exc))
    sys.stderr.write(f"oacmab: redrew {len(figures)} figure files and {report}\n")
    return 0
