#!/usr/bin/env bash
# A second, core-only environment: `pip install .` with no extras, the online-agent example in
# it, and a check that `import oacmab` imports none of the extras' packages.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=$(mktemp -d)/core
python3.11 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet -c .ci/constraints.txt pip
"$venv/bin/python" -m pip install --quiet -c .ci/constraints.txt \
    --build-constraint .ci/build-constraints.txt .
"$venv/bin/python" examples/online_agent.py
"$venv/bin/python" - <<'PY'
import importlib.util
import sys

import oacmab  # noqa: F401

extras = ["pandas", "pyarrow", "pydantic", "matplotlib", "dask", "distributed", "tqdm"]
installed = [m for m in extras if importlib.util.find_spec(m) is not None]
loaded = [m for m in extras if m in sys.modules]
assert not installed, f"the core-only environment has extras installed: {installed}"
assert not loaded, f"import oacmab imported {loaded}"
print("core-only environment: oacmab", oacmab.__version__, "imports none of", ", ".join(extras))
PY
# The command line works, and a command whose extra is missing says in one line what to install.
"$venv/bin/oacmab" --help > /dev/null
set +e
"$venv/bin/oacmab" run examples/quickstart.toml --out "$(dirname "$venv")/out" 2> "$venv/err"
code=$?
set -e
cat "$venv/err"
test "$code" -eq 2 && test "$(wc -l < "$venv/err")" -eq 1 && grep -q "oacmab\[study\]" "$venv/err"
rm -rf "$(dirname "$venv")"
