"""Print pip constraints that pin every lower bound of pyproject.toml (dependencies and the
extras named on the command line) to exactly that version: `name>=X` -> `name==X`.

    python3 .ci/min_versions.py test mujoco > /tmp/min.txt
    pip install -c /tmp/min.txt -e '.[test]'

jaxlib follows jax. The README's minimum-versions job uses it to check that the stated minimums work."""
import re
import sys
import tomllib
from pathlib import Path

project = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]
reqs = list(project["dependencies"])
for extra in sys.argv[1:]:
    reqs += project["optional-dependencies"][extra]
pins = {}
for req in reqs:
    m = re.fullmatch(r"\s*([A-Za-z0-9_.-]+)(\[[^\]]*\])?\s*>=\s*([0-9][0-9A-Za-z.]*)\s*(;.*)?", req)
    if m:
        name = m.group(1).lower()
        if name == "dask" and "distributed" in (m.group(2) or ""):
            pins["distributed"] = m.group(3)
        pins[name] = m.group(3)
if "jax" in pins:
    pins["jaxlib"] = pins["jax"]
print("\n".join(f"{k}=={v}" for k, v in sorted(pins.items())))
