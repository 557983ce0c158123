"""Test settings: two host devices (sharding tests), float64 available, strict rank promotion
is not forced globally because the batched code relies on explicit shapes.

Each test module releases its compiled code when it ends (``omnijax.compiled.clear``): an
XLA:CPU rollout holds ~1400 memory maps, and a process is capped at vm.max_map_count (65530),
so the ~300 tests' executables held at once would abort the run inside LLVM."""
import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_code():
    yield
    from omnijax import compiled

    compiled.clear()
