"""The README's outputs are produced here: a test fails when one drifts from the code."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from oacmab.cli import main
from sweep_helpers import REPO, child_env

README = REPO / "README.md"


def _section(title: str, after: str | None = None) -> str:
    text = README.read_text(encoding="utf-8")
    start = text.index(after) if after else 0
    begin = text.index(title, start)
    end = text.find("\n## ", begin + len(title))
    return text[begin : end if end >= 0 else len(text)]


def _blocks(section: str, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", section, flags=re.S)


def test_quick_start_summary_matches_the_readme(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    section = _section("### Quick start", after="## Monte Carlo sweeps")
    block = _blocks(section, "console")[0]
    lines = block.splitlines()
    command = next(i for i, line in enumerate(lines) if line.startswith("$ oacmab summary"))
    assert lines[command] == "$ oacmab summary out/quickstart"
    expected = "\n".join(lines[command + 1 :]).rstrip()
    assert lines[0].startswith("$ oacmab run examples/quickstart.toml --out out/quickstart")

    monkeypatch.chdir(tmp_path)
    config = str(REPO / "examples" / "quickstart.toml")
    assert main(["run", config, "--out", "out/quickstart", "-j", "1", "--progress", "never"]) == 0
    capsys.readouterr()
    assert main(["summary", "out/quickstart"]) == 0
    assert capsys.readouterr().out.rstrip() == expected


def test_the_run_sweep_script_of_the_readme_runs_as_a_script(tmp_path: Path) -> None:
    section = _section("### Python API", after="## Monte Carlo sweeps")
    script = _blocks(section, "python")[0]
    assert 'if __name__ == "__main__":' in script
    (tmp_path / "examples").mkdir()
    shutil.copy(REPO / "examples" / "quickstart.toml", tmp_path / "examples")
    (tmp_path / "sweep.py").write_text(script)
    done = subprocess.run(
        [sys.executable, "sweep.py"],
        cwd=tmp_path,
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert "10/10 runs finished" in done.stdout and "(10 new, 0 already there)" in done.stdout
    assert "aif/psda" in done.stdout and "sem" in done.stdout
