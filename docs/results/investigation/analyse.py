"""Paired PSDA / naive / none and AIF / TS comparisons of a results directory.

    python docs/results/investigation/analyse.py out/assumed_fp > assumed_fp.md

Uses the same code as ``report.md`` (claims 2 and 3) on any sweep whose agents are AIF and TS
with fusion none, naive and PSDA.
"""

from __future__ import annotations

import sys

from oacmab import load_results
from oacmab.reproduce.report import s_aif_beats_ts, s_psda


def main(directory: str) -> None:
    data = {"varying-fp": {"steps": load_results(directory)}}
    print(f"# Paired comparisons in `{directory}`\n")
    print("\n".join(s_psda(data, 5) + s_aif_beats_ts(data, 7)))


if __name__ == "__main__":
    main(sys.argv[1])
