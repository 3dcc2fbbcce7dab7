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
