#!/usr/bin/env bash
# Creates benchmarks/.bench-env-dde: a venv with jitcdde (and symengine, its symbolic back end)
# for benchmarks/dde_bench.py. jitcdde compiles generated C code, so a C compiler (gcc) is
# needed. The venv inherits nothing from the project's venv: the benchmark runs jitcdde in a
# subprocess with this interpreter, and jaxtissue in the caller's interpreter.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
env="$here/.bench-env-dde"
python="${PYTHON:-python3}"
if [ ! -x "$env/bin/python" ]; then
    "$python" -m venv "$env"
fi
"$env/bin/python" -m pip install --quiet --upgrade pip
"$env/bin/python" -m pip install --quiet "jitcdde>=1.8" "symengine" "numpy" "setuptools"
"$env/bin/python" -c "import jitcdde, symengine; print('jitcdde', jitcdde.__version__ if hasattr(jitcdde, '__version__') else 'ok')"
