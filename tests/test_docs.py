"""The documentation: the site builds with ``mkdocs build --strict`` (every page, every relative
link, the API reference from the docstrings), and the tutorial runs as a script."""
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MISSING = [m for m in ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python", "jupytext")
           if importlib.util.find_spec(m.split(".")[0]) is None or importlib.util.find_spec(m) is None]
needs_docs = pytest.mark.skipif(bool(MISSING), reason=f"the docs extra is not installed (missing {MISSING}): "
                                                      "pip install -e '.[docs]'")

API = ["omnijax.run", "omnijax.load", "omnijax.validate", "omnijax.labels",  # the Python API
       "omnijax.configs.Configuration", "omnijax.configs.register",  # an airframe
       "omnijax.control.INTERFACE", "omnijax.control.register",  # a controller
       "omnijax.perturbations.Kind", "omnijax.perturbations.register_kind",  # a perturbation kind
       "omnijax.metrics.Metric", "omnijax.metrics.register"]  # a metric


@needs_docs
def test_site_builds_strict_with_the_api_reference(tmp_path):
    site = tmp_path / "site"
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(site)], cwd=ROOT,
                         capture_output=True, text=True, timeout=600, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert res.returncode == 0, res.stderr[-3000:]
    api = (site / "docs" / "api" / "index.html").read_text()
    missing = [name for name in API if f'id="{name}"' not in api]
    assert not missing, f"the API reference lacks {missing}"
    for page in ("index.html", "sweeps/index.html", "docs/tutorial/index.html", "docs/uif/index.html"):
        assert (site / page).stat().st_size > 5000, page
    tutorial = (site / "docs" / "tutorial" / "index.html").read_text()
    assert "Tutorial: a robustness study from Python" in tutorial and "Replay the worst draw" in tutorial


def test_tutorial_runs_as_a_script(tmp_path):
    """docs/tutorial.py end to end at its small size (one airframe, 8 draws of 1 s): the sweep, the
    grouped table, the plot written into the folder it is given, the replay of the worst draw."""
    res = subprocess.run([sys.executable, str(ROOT / "docs" / "tutorial.py")], cwd=tmp_path, capture_output=True,
                         text=True, timeout=600, env={**os.environ, "OMNIJAX_TUTORIAL_SMALL": "1",
                                                      "OMNIJAX_TUTORIAL_OUT": str(tmp_path / "out")})
    assert res.returncode == 0, res.stderr[-3000:]
    out = res.stdout
    assert "32 rows;" in out and "c0003" in out, out
    diff = float(re.search(r"replay relative difference (\S+)", out).group(1))
    assert diff <= 1e-6, out  # a row re-flies to 1e-6 relative (omnijax.simulate.replay)
    assert (tmp_path / "out" / "rms_pos_ecdf.png").stat().st_size > 5000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # nothing written elsewhere


@pytest.mark.skipif(importlib.util.find_spec("jupytext") is None, reason="jupytext (the docs extra) is missing")
def test_tutorial_is_a_notebook():
    import jupytext

    nb = jupytext.read(ROOT / "docs" / "tutorial.py")
    kinds = [c.cell_type for c in nb.cells]
    assert kinds.count("markdown") >= 5 and kinds.count("code") >= 5 and kinds[0] == "markdown"
