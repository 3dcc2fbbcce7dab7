"""What every subcommand shares: exit statuses, one-line errors, execution arguments."""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Callable
from typing import NoReturn

EXIT_USAGE = 2
EXIT_FAILURE = 1
EXIT_INTERRUPTED = 130


class Parser(argparse.ArgumentParser):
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


def batch_size(text: str) -> int | str:
    """``--batch-size``: ``auto`` or an integer >= 1."""
    if text == "auto":
        return text
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be 'auto' or an integer >= 1, got {text!r}")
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
        "--batch-size",
        type=batch_size,
        metavar="N",
        default="auto",
        help="runs of one scenario per task, simulated in lockstep (results do not depend on "
        "it); default auto: single runs for small sweeps, else batches sized from the sweep "
        "and the workers (oacmab.runner.batch.resolve_batch_size)",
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
    from oacmab.errors import UserError
    from oacmab.runner import TaskError

    if args.scheduler is not None and args.executor != "dask":
        return fail("--scheduler ADDR needs --executor dask")
    try:
        return body()
    except UserError as exc:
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


#: The extra that provides each optional top-level module, for the one-line install hint.
EXTRAS: dict[str, str] = {
    "pandas": "study",
    "pyarrow": "study",
    "pydantic": "study",
    "tqdm": "study",
    "filelock": "study",
    "matplotlib": "plot",
    "distributed": "dask",
    "dask": "dask",
    "sqlalchemy": "serve",
    "alembic": "serve",
    "fastapi": "serve",
    "uvicorn": "serve",
}


def missing_extra(exc: ModuleNotFoundError) -> str | None:
    """The one-line message for a missing optional dependency, or None if it is not one."""
    top = (exc.name or "").split(".")[0]
    extra = EXTRAS.get(top)
    if extra is None:
        return None
    return (
        f"this command needs the optional dependency {top!r}: "
        f"pip install 'oacmab[{extra}]' (or 'oacmab[all]')"
    )
