"""``oacmab verify DIR [--adopt CONFIG]``: check every run of a results directory."""

from __future__ import annotations

import argparse
import textwrap
from typing import Any

from .common import fail

#: Exit status of ``verify`` when it found damaged or stray runs (like ``cmp`` and ``diff``).
EXIT_DAMAGED = 1


def add_verify(sub: Any) -> None:
    parser = sub.add_parser(
        "verify",
        help="check every run of a results directory (checksums, schemas, row counts)",
        description=textwrap.fill(
            "Check every run directory of DIR against its integrity record (SHA-256, size and "
            "row count of each file), its Parquet schema and the config's row count, decoding "
            "every page. Prints one line per damaged or stray run (--verbose: per run) and a "
            "total; exit status 0 when all are sound, 1 when some are not (`oacmab run CONFIG "
            "--out DIR` moves them to DIR/quarantine and recomputes them). With --adopt "
            "CONFIG, re-create a lost manifest.json after checking every run against CONFIG.",
            width=88,
        ),
    )
    parser.add_argument("directory", metavar="DIR", help="results directory of 'oacmab run'")
    parser.add_argument(
        "--adopt",
        metavar="CONFIG.toml",
        default=None,
        help="DIR lost its manifest: check its runs against CONFIG and write one",
    )
    parser.add_argument("--verbose", "-v", action="store_true", help="also list every sound run")
    parser.set_defaults(handler=_cmd_verify)


def _cmd_verify(args: argparse.Namespace) -> int:
    from oacmab.config import load_config
    from oacmab.runner.sweep import adopt
    from oacmab.storage import read_manifest, required_files, scan_runs

    directory = args.directory
    if args.adopt is not None:
        config = load_config(args.adopt)
        _, problems = adopt(directory, config)
        print(f"{directory}: adopted for {args.adopt}: wrote manifest.json")
        for line in problems:
            print(f"  {line}")
        if problems:
            print(
                f"{len(problems)} damaged or stray run(s): `oacmab run {args.adopt} --out "
                f"{directory}` moves them to quarantine and recomputes them"
            )
        return EXIT_DAMAGED if problems else 0
    manifest = read_manifest(directory)
    config = manifest["config"]
    n_scenarios, runs = len(config["scenarios"]), int(config["runs"])
    scan = scan_runs(
        directory,
        checksum=True,
        deep=True,
        expected_steps_rows=int(config["horizon"]) * len(manifest["agents"]),
        shape=(n_scenarios, runs),
        required=required_files(config),
    )
    if args.verbose:
        for path in scan.ok.values():
            print(f"{path.name}: ok")
    for path, why in scan.damaged:
        print(f"{path.name}: damaged: {why}")
    for path, why in scan.stray:
        print(f"{path.name}: stray: {why}")
    missing = n_scenarios * runs - len(scan.ok) - len(scan.damaged)
    bad = len(scan.damaged) + len(scan.stray)
    print(
        f"{directory}: {len(scan.ok)} runs sound, {len(scan.damaged)} damaged, "
        f"{len(scan.stray)} stray, {missing} not computed yet "
        f"(of {n_scenarios} scenarios x {runs} runs)"
    )
    if bad:
        return fail(
            f"{directory}: {bad} damaged or stray run(s): run `oacmab run CONFIG --out "
            f"{directory}` to move them to {directory}/quarantine and recompute them",
            EXIT_DAMAGED,
        )
    return 0
