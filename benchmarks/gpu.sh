#!/usr/bin/env bash
# The GPU benchmark in one prepared run (benchmarks/gpu.py): fits one 8-minute job on a single-GPU
# node without network access. omnijax runs from this working tree (PYTHONPATH); nothing is built.
#
#   bash benchmarks/gpu.sh OUTDIR [--smoke] [--budget-s S] [--wheels DIR]
#   [PYVER=312] bash benchmarks/gpu.sh --fetch-wheels DIR   (where pip reaches an index: the wheels to
#                                                           bring, for the node's Python, default this one's)
#
# Needs python3 with jax (with CUDA), numpy, pandas, pyarrow, scipy, pyyaml, matplotlib, tqdm and
# chex; SALib (with multiprocess and dill) and argcomplete are installed from --wheels DIR
# (default: benchmarks/wheels) into OUTDIR/site when python3 lacks them (pip --no-index).
# --smoke: tiny stages on the default backend, end to end on a CPU in a minute or two.
# Results: OUTDIR/gpu.json (the summary), one JSON and one log per stage.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/.." && pwd)"
py="${PYTHON:-python3}"
WHEELS=(SALib==1.6.0 multiprocess==0.70.19 dill==0.4.1 argcomplete==3.9.1)  # the versions tested here

if [ "${1:-}" = "--fetch-wheels" ]; then
  dir="${2:?--fetch-wheels DIR}"
  pyver="${PYVER:-$("$py" -c 'import sys; print(f"{sys.version_info[0]}{sys.version_info[1]}")')}"
  "$py" -m pip download --no-deps --only-binary=:all: --python-version "$pyver" -d "$dir" "${WHEELS[@]}"
  exit 0
fi

out="${1:?usage: bash benchmarks/gpu.sh OUTDIR [--smoke] [--budget-s S] [--wheels DIR]}"
shift
wheels="$here/wheels"
args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --wheels) wheels="${2:?--wheels DIR}"; shift 2 ;;
    *) args+=("$1"); shift ;;
  esac
done
mkdir -p "$out"
out="$(cd "$out" && pwd)"

# What python3 lacks, by import name.
missing() { "$py" - "$@" <<'PY'
import importlib.util, sys
print(" ".join(m for m in sys.argv[1:] if importlib.util.find_spec(m) is None))
PY
}
need="$(missing jax numpy pandas pyarrow scipy yaml matplotlib tqdm chex)"
if [ -n "$need" ]; then
  echo "gpu.sh: $py lacks $need (needed: jax with CUDA, numpy, pandas, pyarrow, scipy, pyyaml, matplotlib, tqdm, chex)" >&2
  exit 2
fi
if [ -n "$(missing SALib argcomplete multiprocess dill)" ]; then
  if ! ls "$wheels"/*.whl >/dev/null 2>&1; then
    echo "gpu.sh: $py lacks $(missing SALib argcomplete multiprocess dill), and $wheels holds no wheels" \
         "(bring them: bash benchmarks/gpu.sh --fetch-wheels $wheels, where pip reaches an index)" >&2
    exit 2
  fi
  "$py" -m pip install -q --no-index --no-deps --no-compile --target "$out/site" "$wheels"/*.whl
  export PYTHONPATH="$out/site${PYTHONPATH:+:$PYTHONPATH}"
  left="$(missing SALib argcomplete multiprocess dill)"
  if [ -n "$left" ]; then
    echo "gpu.sh: still missing after installing $wheels: $left" >&2
    exit 2
  fi
fi
export PYTHONPATH="$root${PYTHONPATH:+:$PYTHONPATH}"
cd "$root"
exec "$py" "$here/gpu.py" "$out" "${args[@]}"
