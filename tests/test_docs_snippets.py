"""The Python snippets and commands of the README and the docs pages run as they are written
(they would drift silently otherwise)."""

from __future__ import annotations

from pathlib import Path

import pytest

from docs_helpers import DOCS, README, blocks, oacmab_commands, page, run_script, section


@pytest.mark.parametrize(
    ("where", "heading"),
    [
        ("README.md", "## The library in five calls"),
        ("howto/online-agent.md", "# Drive the agent from your own loop"),
        ("howto/own-sites.md", "# Simulate your own sites"),
    ],
)
def test_snippet_runs(
    where: str, heading: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # the agent snippet writes beliefs.npz
    code = blocks(section(page(where), heading), "python")[0]
    namespace: dict[str, object] = {}
    exec(compile(code, where, "exec"), namespace)
    if "agent" in namespace:
        assert (tmp_path / "beliefs.npz").is_file()
    if "result" in namespace:
        assert len(namespace["result"].steps) == 60  # type: ignore[attr-defined]


def test_the_policy_tutorial_runs_as_one_script(tmp_path: Path) -> None:
    """Its blocks, in order: the policy, the agent, the sweep. In a new process, since
    registering a policy changes the registry and the config schema of the process."""
    text = page("tutorials/writing-a-policy.md")
    code = blocks(text, "python")
    assert len(code) == 4
    with pytest.raises(ValueError, match=r"^c = -1.0: must be >= 0$"):
        exec(compile(code[0], "writing-a-policy.md", "exec"), {})
    assert "`GreedyMean(explore=2)` raises `ParamError: explore = 2.0: must be in [0, 1]`" in text
    script = "\n".join(code[1:]) + "\nGreedyMean(explore=2)\n"
    done = run_script(tmp_path, script)
    # the last line of the script is the tutorial's example of a refused parameter
    assert done.stderr.rstrip().endswith("ParamError: explore = 2.0: must be in [0, 1]")
    assert "2/2 runs finished" in done.stdout and "greedy-mean/psda" in done.stdout


def test_the_config_error_examples_are_what_oacmab_prints(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The two one-line errors of the config reference are produced, to the letter, from the
    quick-start config with one mistake each (bad.toml: a site count of 1; typo.toml: a
    misspelt channel field)."""
    from oacmab.cli import main

    block = blocks(section(page("reference/config.md"), "## Errors"), "console")[0]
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


def _pages() -> list[str]:
    found = ["README.md"]
    for path in sorted(DOCS.rglob("*.md")):
        rel = path.relative_to(DOCS).as_posix()
        if not rel.startswith(("_build/", "results/", "reference/_generated/")):
            found.append(rel)
    return found


@pytest.mark.parametrize("where", _pages())
def test_every_command_shown_parses(where: str) -> None:
    """Every ``oacmab ...`` line of a shell or console block is accepted by the parser (a
    renamed command or option would fail here)."""
    from oacmab.cli import build_parser

    parser = build_parser()
    text = page(where)
    for block in blocks(text, "bash") + blocks(text, "console"):
        for argv in oacmab_commands(block):
            if argv in (["--help"], ["--version"]):
                continue
            try:
                parser.parse_args(argv)
            except SystemExit as exc:  # argparse's way of refusing
                raise AssertionError(f"{where}: oacmab {' '.join(argv)} does not parse") from exc


def test_readme_links_point_at_files() -> None:
    import re

    text = page("README.md")
    targets = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text)
    local = [t for t in targets if "://" not in t]
    assert len(local) > 15
    for target in local:
        assert (README.parent / target).exists(), target
