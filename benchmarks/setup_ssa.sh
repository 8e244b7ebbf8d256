#!/usr/bin/env bash
# Separate environment for benchmarks/ssa_bench.py: the other SSA tools (GillesPy2 with its
# compiled SSACSolver, bioscrape, StochPy). Each is installed on its own; one that fails to
# install is reported as missing in the benchmark table instead of stopping the set-up.
set -uo pipefail
cd "$(dirname "$0")/.."
ENV=benchmarks/.bench-env-ssa
python3 -m venv --system-site-packages "$ENV"
"$ENV/bin/pip" install -q -e . || exit 1
# scons: GillesPy2 builds its C++ SSACSolver with it.
for pkg in gillespy2 scons bioscrape; do
  if "$ENV/bin/pip" install -q "$pkg"; then echo "setup_ssa: installed $pkg"; else echo "setup_ssa: could not install $pkg" >&2; fi
done
# StochPy's sdist needs setuptools' bdist_wheel at build time, which an isolated build lacks.
"$ENV/bin/pip" install -q wheel setuptools
if "$ENV/bin/pip" install -q --no-build-isolation stochpy; then echo "setup_ssa: installed stochpy"; else echo "setup_ssa: could not install stochpy" >&2; fi
