#!/usr/bin/env bash
# Build the C++ probe (needs: pip install nanobind cmeel-eigen) and time it against the same
# Pinocchio calls through the Python bindings (tools/cpp_probe/timing.py).
#   bash tools/cpp_probe/run.sh [LINK_PIN=ON|OFF]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
py="${PYTHON:-python}"
prefix() { "$py" -c "import $1, pathlib; p = pathlib.Path($1.__file__).resolve(); print(next(x for x in p.parents if x.name == 'cmeel.prefix'))"; }
pin="$(prefix pinocchio)"
eigen="$("$py" -c "import importlib.metadata as m, pathlib; f = [x for x in m.files('cmeel-eigen') if str(x).endswith('Eigen/Core')][0]; print(pathlib.Path(f.locate()).resolve().parents[2])")"
build="${BUILD:-/tmp/cpp_probe_build}"
cmake -S "$here" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DPython_EXECUTABLE="$(command -v "$py")" \
      -DPIN_PREFIX="$pin" -DEIGEN_PREFIX="$eigen" -D${1:-LINK_PIN=ON} >/dev/null
/usr/bin/time -f "build: %e s wall, %U s user, max RSS %M KB" cmake --build "$build"
"$py" "$here/timing.py" "$build"
