"""Test settings: two host devices (sharding tests), float64 available, and strict rank
promotion (``jax_numpy_rank_promotion = "raise"``): an operation that would silently broadcast
arrays of different ranks fails the test instead.

Each test module releases its compiled code when it ends (``omnijax.compiled.clear``): an
XLA:CPU rollout holds ~1400 memory maps, and a process is capped at vm.max_map_count (65530),
so the ~300 tests' executables held at once would abort the run inside LLVM.

Compiled programs are kept on disk for the run (jax's persistent compilation cache): a program
that another module, another pytest-xdist worker, a subprocess (the CLI, a benchmark script) or a
released cache compiled before is loaded instead of compiled again. The folder is a fresh
temporary one, removed at the end, so every run starts cold, as CI does; set
``JAX_COMPILATION_CACHE_DIR`` to keep one across runs."""
import os
import shutil
import tempfile

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
_OWN_CACHE = None  # the folder this process made (the workers inherit it through the environment)
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _OWN_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="omnijax-test-jax-cache-")

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


def pytest_unconfigure(config):
    if _OWN_CACHE:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


@pytest.fixture
def max_traces(monkeypatch):
    """``max_traces(n)``: from here on the test fails if the runner traces its rollout more than n
    times (chex.assert_max_traces around ``runner.rollout_batch``; compiled chunk functions dropped first)."""
    import chex

    from omnijax import compiled, runner

    def limit(n):
        compiled.clear()
        chex.clear_trace_counter()
        monkeypatch.setattr(runner, "rollout_batch", chex.assert_max_traces(runner.rollout_batch, n=n))

    yield limit
    compiled.clear()  # no executable built around the counting wrapper outlives the test


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_code():
    yield
    from omnijax import compiled

    compiled.clear()
