"""The architecture's contracts: layers (core -> study -> edges), a lean core, no import circles
within a package, no private imports across packages. The layer, core and acyclicity contracts
are import-linter's (``[tool.importlinter]`` in pyproject.toml); these tests run them, and show
that they fail on an upward import, on an import between independent siblings and on a circle
of modules within a package.
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src" / "oacmab"
LINT = Path(sys.executable).with_name("lint-imports")


def _lint(pythonpath: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    return subprocess.run(
        [str(LINT), "--config", str(REPO / "pyproject.toml"), "--no-cache"],
        cwd=pythonpath or REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def _copy_with(tmp_path: Path, edits: dict[str, str]) -> Path:
    """A copy of the package with ``line`` appended to each ``relative path``."""
    root = tmp_path / "tree"
    shutil.copytree(SRC, root / "oacmab", ignore=shutil.ignore_patterns("__pycache__"))
    for rel, line in edits.items():
        path = root / "oacmab" / rel
        path.write_text(path.read_text() + f"\n{line}\n")
    return root


def test_the_layer_contracts_hold() -> None:
    result = _lint()
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


def test_upward_imports_cycles_and_heavy_core_imports_break_the_contracts(
    tmp_path: Path,
) -> None:
    """A copy of the package with three deliberate violations: each is reported."""
    root = _copy_with(
        tmp_path,
        {
            "mixture.py": "import oacmab.runner  # deliberately upward",
            "policy/base.py": "import oacmab.fusion  # deliberately a cycle ...",
            "fusion/rules.py": "import oacmab.policy  # ... between independent siblings",
            "agent/agent.py": "import pandas  # deliberately heavy",
        },
    )
    result = _lint(root)
    assert result.returncode != 0
    assert "3 broken" in result.stdout  # layers, lean core, and the circle policy <-> fusion
    assert "No cycles are allowed in oacmab." in result.stdout
    assert "oacmab.mixture -> oacmab.runner" in result.stdout
    assert "oacmab.policy.base -> oacmab.fusion" in result.stdout
    assert "oacmab.fusion.rules -> oacmab.policy" in result.stdout
    assert "oacmab.agent.agent -> pandas" in result.stdout


def test_an_import_circle_inside_a_package_breaks_the_contract(tmp_path: Path) -> None:
    """A copy of the package with two circles among sibling modules: one hidden in a function
    (the spec checking its dynamics through the module that uses the spec, as it once did),
    one round three modules at module level. The acyclicity contract names both packages."""
    root = _copy_with(
        tmp_path,
        {
            "sim/specs.py": "def _circle():\n"
            "    from .dynamics import Timeline  # deliberately a circle, inside a function\n"
            "\n"
            "    return Timeline",
            "storage/layout.py": "import oacmab.storage.results  # deliberately a circle of three",
        },
    )
    result = _lint(root)
    assert result.returncode != 0
    assert "no import circles among the modules of a package BROKEN" in result.stdout
    assert "No cycles are allowed in oacmab.sim." in result.stdout
    assert "No cycles are allowed in oacmab.storage." in result.stdout
    assert "layers: edges -> study -> core KEPT" in result.stdout  # nothing else broken


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _private_imports() -> list[str]:
    """``importer: target`` for every private module or name imported from another package."""
    found = []
    for path in SRC.rglob("*.py"):
        importer = _module_name(path)
        package = importer if path.name == "__init__.py" else importer.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom) or (node.module is None and node.level == 0):
                continue
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            if not module.startswith("oacmab"):
                continue
            for alias in node.names:
                target = f"{module}.{alias.name}"
                parts = target.split(".")
                private = [i for i, p in enumerate(parts) if p.startswith("_")]
                if not private:
                    continue
                owner = ".".join(parts[: private[0]])  # the package or module holding it
                if not (SRC.parent / owner.replace(".", "/")).is_dir():
                    owner = owner.rpartition(".")[0]  # a module: its package owns its names
                if not (package == owner or package.startswith(owner + ".")):
                    found.append(f"{importer}: {target}")
    return found


def test_no_private_module_or_name_is_imported_from_another_package() -> None:
    assert _private_imports() == []


def test_import_oacmab_loads_only_the_numerical_core() -> None:
    """``import oacmab`` and an Agent step import none of the extras' packages."""
    code = (
        "import sys, json, numpy as np, oacmab\n"
        "agent = oacmab.Agent(np.ones((3, 2)), 3, 0)\n"
        "agent.observe(agent.select(np.random.default_rng(0)), 1)\n"
        "agent.report(0, 2)\n"
        "print(json.dumps(sorted(m.split('.')[0] for m in sys.modules)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300
    )
    loaded = set(json.loads(out.stdout))
    heavy = {"pandas", "pyarrow", "pydantic", "matplotlib", "dask", "distributed", "tqdm"}
    assert loaded & heavy == set()
    assert {"numpy", "scipy", "numba"} <= loaded


@pytest.mark.parametrize("name", ["load_results", "load_reports"])
def test_the_results_loaders_are_reexported_lazily(name: str) -> None:
    import oacmab

    assert callable(getattr(oacmab, name))


def test_the_online_agent_example_runs_and_resumes(tmp_path: Path) -> None:
    """examples/online_agent.py (CI also runs it in a core-only environment)."""
    out = subprocess.run(
        [sys.executable, str(REPO / "examples" / "online_agent.py"), str(tmp_path / "b.npz")],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    ).stdout
    assert out.count("gamma1 = ") == 20  # 5 downlinks x 4 visits
    assert "next site" in out and (tmp_path / "b.npz").is_file()


def test_a_command_whose_extra_is_missing_says_what_to_install(tmp_path: Path) -> None:
    """With the study extra's packages made unimportable, ``oacmab --help`` still works and
    ``oacmab run`` exits 2 with one line naming the extra (CI checks the same in a real
    core-only environment)."""
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in {'pandas', 'pyarrow', 'pydantic', 'tqdm', 'filelock'}:\n"
        "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "from oacmab.cli import main\n"
        "try:\n"
        "    main(['--help'])\n"
        "except SystemExit as exc:\n"
        "    assert exc.code == 0\n"
        f"sys.exit(main(['run', {str(REPO / 'examples' / 'quickstart.toml')!r}, '--out', "
        f"{str(tmp_path / 'out')!r}]))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'oacmab[study]'" in lines[0]
    assert not (tmp_path / "out").exists()
