"""``oacmab reproduce`` and ``oacmab plot``."""

from __future__ import annotations

import argparse
import sys
import textwrap
from typing import Any

from .common import PROGRESS, add_execution_arguments, fail, guarded, positive_int


def _at_least_one(flag: str) -> Any:
    """``positive_int`` whose message names ``flag``."""

    def parse(text: str) -> int:
        try:
            return positive_int(text)
        except argparse.ArgumentTypeError as exc:
            raise argparse.ArgumentTypeError(f"{flag} {exc}") from None

    return parse


def add_reproduce(sub: Any) -> None:
    from oacmab.reproduce.experiments import DEFAULT_ROOT_SEED, EXPERIMENTS

    lines = [
        f"  {e.name:<22} Fig. {e.figure}: {e.description} "
        f"(default {e.runs} run{'s' if e.runs > 1 else ''}, T = {e.horizon})"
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
        type=_at_least_one("--runs"),
        default=None,
        metavar="N",
        help="Monte Carlo runs (default: the paper's)",
    )
    parser.add_argument(
        "--horizon",
        type=_at_least_one("--horizon"),
        default=None,
        metavar="T",
        help="steps per run (default: the paper's)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="S",
        help=f"root seed (default {DEFAULT_ROOT_SEED}; each experiment offsets it)",
    )
    add_execution_arguments(parser)
    parser.set_defaults(handler=cmd_reproduce)


def cmd_reproduce(args: argparse.Namespace) -> int:
    from oacmab.reproduce.driver import ExecutorChoice, ReproduceError, reproduce
    from oacmab.reproduce.experiments import DEFAULT_ROOT_SEED

    if args.seed is not None and args.seed < 0:
        return fail(f"--seed must be >= 0, got {args.seed}")

    def body() -> int:
        try:
            summary = reproduce(
                args.experiment,
                args.out,
                runs=args.runs,
                horizon=args.horizon,
                executor=ExecutorChoice(
                    args.executor, args.workers, args.scheduler, args.batch_size
                ),
                root_seed=DEFAULT_ROOT_SEED if args.seed is None else args.seed,
                progress=PROGRESS[args.progress],
            )
        except ReproduceError as exc:
            return fail(str(exc))
        total = sum(summary.seconds.values())
        sys.stderr.write(
            f"oacmab: {len(summary.figures)} figure files in {args.out}/figures, report "
            f"{summary.report}; wall time {total:.1f} s\n"
        )
        return 0

    return guarded(args, body)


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
    from oacmab.reproduce.driver import ReproduceError, redraw
    from oacmab.storage import ResultsError

    try:
        figures, report = redraw(args.directory)
    except (ReproduceError, ResultsError) as exc:
        return fail(str(exc))
    sys.stderr.write(f"oacmab: redrew {len(figures)} figure files and {report}\n")
    return 0
