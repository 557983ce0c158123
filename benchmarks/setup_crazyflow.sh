#!/usr/bin/env bash
# Create benchmarks/.venv-crazyflow with crazyflow (the peer simulator) in it. Idempotent. Opt-in:
# neither the README's test command nor CI runs it (the venv is about 1.3 GB); with the venv in
# place, tests/test_benchmarks_smoke.py also runs the crazyflow smoke test. crazyflow lives only
# in this venv: it is never a dependency of omnijax. crazyflow 0.4.0
# requires jax!=0.10.2 (the system jax), so pip puts jax/jaxlib 0.10.1 in the venv.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv-crazyflow"
version="${CRAZYFLOW_VERSION:-0.4.0}"
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c "import crazyflow.sim" 2>/dev/null \
   && [ "$("$venv/bin/python" -c 'from importlib.metadata import version; print(version("crazyflow"))')" = "$version" ]; then
  echo "crazyflow $version already in $venv"; exit 0
fi
python3 -m venv "$venv"
"$venv/bin/python" -m pip install -q --disable-pip-version-check "crazyflow==$version"
"$venv/bin/python" -c "import crazyflow.sim, jax; print('crazyflow ok, jax', jax.__version__)"
