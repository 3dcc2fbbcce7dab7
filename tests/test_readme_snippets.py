"""The README's Python snippets run as they are written (they would drift silently otherwise)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _snippet(heading: str) -> str:
    text = README.read_text()
    section = text[text.index(heading) :]
    match = re.search(r"```python\n(.*?)```", section, flags=re.S)
    assert match is not None, f"no python block under {heading!r}"
    return match.group(1)


@pytest.mark.parametrize(
    "heading", ["## The library in five calls", "## The online agent (for a mission loop)"]
)
def test_readme_snippet_runs(heading: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # the agent snippet writes beliefs.npz
    namespace: dict[str, object] = {}
    exec(compile(_snippet(heading), str(README), "exec"), namespace)
    if "agent" in namespace:
        assert (tmp_path / "beliefs.npz").is_file()


def test_the_readme_config_error_examples_are_what_oacmab_prints(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The two one-line errors shown in 'The config file' are produced, to the letter, from the
    quick-start config with one mistake each (bad.toml: a site count of 1; typo.toml: a
    misspelt channel field)."""
    from oacmab.cli import main

    text = README.read_text()
    block = text[text.index("$ oacmab run bad.toml") :]
    block = block[: block.index("```")]
    expected = [line for line in block.splitlines() if line.startswith("oacmab: error:")]
    assert len(expected) == 2
    base = (README.parent / "examples" / "quickstart.toml").read_text()
    assert base.count("n_sites = 5") == 1 and base.count("\nfp_rate = 0.2") == 1
    bad = base.replace("n_sites = 5", "n_sites = 1")
    typo = base.replace("\nfp_rate = 0.2", "\nfp_rat = 0.2")
    monkeypatch.chdir(tmp_path)
    for name, data, line in (("bad.toml", bad, expected[0]), ("typo.toml", typo, expected[1])):
        Path(name).write_text(data)
        assert main(["run", name, "--out", "out/x"]) == 2
        assert capsys.readouterr().err.strip() == line
