"""Reading the README and the docs pages: their sections and fenced code blocks."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = REPO / "docs"


def page(relative: str) -> str:
    """The text of ``README.md`` (``"README.md"``) or of a docs page (``"howto/dask.md"``)."""
    path = README if relative == "README.md" else DOCS / relative
    return path.read_text(encoding="utf-8")


def section(text: str, title: str) -> str:
    """From the heading line ``title`` to the next heading of the same or a higher level
    (lines inside fenced code blocks are not headings)."""
    level = len(title) - len(title.lstrip("#"))
    lines = text.splitlines(keepends=True)
    start = next(i for i, line in enumerate(lines) if line.rstrip("\n") == title)
    fenced = False
    for end in range(start + 1, len(lines)):
        line = lines[end]
        if line.startswith("```"):
            fenced = not fenced
        heading = re.match(r"(#+) ", line)
        if not fenced and heading and len(heading[1]) <= level:
            return "".join(lines[start:end])
    return "".join(lines[start:])


def blocks(text: str, lang: str) -> list[str]:
    """The fenced code blocks of language ``lang``, in order."""
    return re.findall(rf"^```{lang}\n(.*?)^```", text, flags=re.S | re.M)


def oacmab_commands(block: str) -> list[list[str]]:
    """The ``oacmab ...`` command lines of a shell or console block as argument lists (without
    ``oacmab``): continuation lines joined, ``$`` prompts and ``#`` comments dropped."""
    joined = re.sub(r"\\\n\s*", " ", block)
    out = []
    for line in joined.splitlines():
        line = line.removeprefix("$ ").strip()
        if line.startswith("oacmab "):
            out.append(shlex.split(line, comments=True)[1:])
    return out


def reference_extension() -> ModuleType:
    """``docs/_ext/oacmab_reference.py``, the generator of the reference pages."""
    ext = str(DOCS / "_ext")
    if ext not in sys.path:
        sys.path.insert(0, ext)
    import oacmab_reference

    return oacmab_reference


def run_script(directory: Path, script: str) -> subprocess.CompletedProcess[str]:
    """Write ``script`` to ``directory/script.py`` and run it there in a new interpreter that
    imports this checkout's oacmab."""
    from sweep_helpers import child_env

    (directory / "script.py").write_text(script, encoding="utf-8")
    return subprocess.run(
        [sys.executable, "script.py"],
        cwd=directory,
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
