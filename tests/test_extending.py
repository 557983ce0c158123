"""docs/EXTENDING.md's four examples, run as written (every ```python block, in order, in one
namespace). The registries they add to are restored afterwards, so other tests see the
shipped airframes, controllers, kinds and metrics only."""
import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "EXTENDING.md"


@pytest.fixture
def restored_registries():
    from omnijax import compiled, configs, control, metrics, perturbations

    saved = (dict(configs.CONFIGS), dict(control.CONTROLLERS), dict(control.ALIASES), dict(perturbations.KINDS),
             perturbations.NAMES, dict(perturbations.INDEX), dict(metrics.EXTRA))
    yield
    for reg, old in zip((configs.CONFIGS, control.CONTROLLERS, control.ALIASES, perturbations.KINDS), saved):
        reg.clear()
        reg.update(old)
    perturbations.NAMES = saved[4]
    perturbations.INDEX.clear()
    perturbations.INDEX.update(saved[5])
    metrics.EXTRA.clear()
    metrics.EXTRA.update(saved[6])
    compiled.clear()


def test_extending_examples_run(restored_registries):
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) == 4, "one example per interface: airframe, controller, perturbation kind, metric"
    namespace = {}
    for i, code in enumerate(blocks):
        exec(compile(code, f"{DOC.name}[block {i + 1}]", "exec"), namespace)
    assert {"octo_tilt", "pd", "arm_length", "max_alt_err"} <= set(namespace["configs"].CONFIGS) | set(
        namespace["control"].CONTROLLERS) | set(namespace["perturbations"].KINDS) | set(namespace["metrics"].EXTRA)
