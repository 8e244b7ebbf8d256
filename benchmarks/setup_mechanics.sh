#!/usr/bin/env bash
# Set-up of the mechanics benchmark (benchmarks/mechanics_bench.py): a venv of its own,
# benchmarks/.bench-env-mech (gitignored), with tyssue 1.1.0 next to jaxtissue.
#
# tyssue 1.1.0 ships only as an sdist whose C++ extensions (_mesh_generation, _collisions) need
# CGAL; without CGAL its CMake build skips them and the package installs without them. Then
# ``import tyssue`` fails, because tyssue.generation.shapes imports ``make_spherical`` from
# ``tyssue._mesh_generation`` at import time (it is only used to seed spherical sheets, which the
# benchmark never builds). We therefore drop a stub module in, which raises if called.
# tyssue declares no run-time dependencies; it uses pandas' API from before pandas 3.
#
# Usage: bash benchmarks/setup_mechanics.sh     (idempotent; PYTHON=python3.11 to choose)
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
env="$root/benchmarks/.bench-env-mech"
python="${PYTHON:-python3}"

if [ ! -x "$env/bin/python" ]; then
    "$python" -m venv "$env"
fi
pip=("$env/bin/python" -m pip install -q --disable-pip-version-check)
"${pip[@]}" --upgrade pip
# Imported by tyssue at import time: skimage (geometry.planar_geometry), quantities (dynamics.units).
"${pip[@]}" "numpy<2.4" "scipy" "pandas<3" "matplotlib" "networkx" "scikit-image" "quantities"
"${pip[@]}" "tyssue==1.1.0"
# jaxtissue itself (and so jax, equinox, ...), editable, so the benchmark times this checkout.
"${pip[@]}" -e "$root"

site="$("$env/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
if ! "$env/bin/python" -c 'import tyssue._mesh_generation' 2>/dev/null; then
    cat > "$site/tyssue/_mesh_generation.py" <<'EOF'
"""Stand-in for tyssue's CGAL extension, written by jaxtissue's benchmarks/setup_mechanics.sh.

tyssue imports make_spherical at import time; it only seeds spherical meshes, never used here.
"""


def make_spherical(num_points):
    raise NotImplementedError("tyssue was built without CGAL: make_spherical is unavailable")
EOF
fi
"$env/bin/python" -c 'import sys, jaxtissue, tyssue.dynamics; from importlib.metadata import version as v; print("tyssue", v("tyssue"), "and jaxtissue", v("jaxtissue"), "ready in", sys.argv[1])' "$env"
