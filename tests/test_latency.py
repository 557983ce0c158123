"""Time to first answer: one compiled program per structure (``rollout.structure``), the flight's
numbers traced (``rollout.Span``), programs compiled ahead on spare threads, and jax's persistent
compilation cache on by default (``omnijax.cache``)."""
import os
import stat

import jax
import numpy as np
import pytest

import omnijax
from omnijax import cache, rollout, setup

SWEEP = dict(name="latency", seed=3, draws=4, chunk=4,
             sim=dict(duration=0.3, dt=2e-3, control_dt=2e-3, eval_start=0.0),
             grid=dict(config=["hedral"], controller=["smc"], maneuver=["m3"], kappa=[5.0],
                       perturbations=[[], ["mass", "inertia"]]))


def test_another_duration_window_and_draws_compile_nothing(max_traces):
    """The second run changes sim.duration, sim.eval_start and draws: it traces (so compiles)
    neither the prelude nor the flight again, and its rows are those of the new numbers."""
    max_traces(1)  # one trace of each program, in the first run's compile-ahead thread
    first = omnijax.run(SWEEP, progress=False)
    second = omnijax.run(SWEEP, progress=False, **{"sim.duration": 0.5, "sim.eval_start": 0.1, "draws": 8})
    assert len(first) == 2 * 4 and len(second) == 2 * 8
    for df, duration in ((first, 0.3), (second, 0.5)):
        ok = df[df.status_name == "ok"]
        assert len(ok) > 0
        np.testing.assert_allclose(ok.flown_time, duration, rtol=1e-6)  # the traced duration took effect
    # The same draws, flown longer, are other flights: the window and the duration changed the rows.
    a, b = (df[df.perturbation != "none"].sort_values("draw").rms_pos.to_numpy()[:4] for df in (first, second))
    assert not np.allclose(a, b)


def test_the_structure_ignores_the_numbers_and_keeps_what_shapes_the_program():
    short = setup.make_sim("hedral", "smc", duration=0.3, eval_start=0.0, sequences=False)
    long = setup.make_sim("hedral", "smc", duration=9.0, eval_start=2.0, disturbance_rate_hz=50.0, sequences=False)
    assert rollout.structure(short) == rollout.structure(long)
    assert rollout.span(short) != rollout.span(long)
    # With a disturbance sequence its capacity is static: flights within one power of two share it.
    windy = [setup.make_sim("hedral", "smc", duration=d, eval_start=0.0) for d in (0.3, 0.6, 9.0)]
    assert rollout.structure(windy[0]) == rollout.structure(windy[1]) != rollout.structure(windy[2])
    assert rollout.structure(short) != rollout.structure(setup.make_sim("tilt", "smc", duration=0.3,
                                                                        eval_start=0.0))
    assert rollout.structure(short) != rollout.structure(short._replace(attitude="so3"))
    recorded = short._replace(record=True)  # a recording's length is a shape: its numbers stay static
    assert rollout.structure(recorded) == recorded


def test_capacities_are_powers_of_two_that_cover_the_flight():
    assert [setup.capacity(n) for n in (0, 1, 2, 3, 250, 256, 257)] == [1, 1, 2, 4, 256, 256, 512]
    sim = setup.make_sim("hedral", "smc", duration=10.0, dt=1e-3, eval_start=0.0, max_delay=5)
    assert sim.n_dist == 1000 and sim.n_dist_max == 1024  # 100 Hz for 10 s
    assert sim.max_delay == 7 and sim.block_steps == rollout.BLOCK_STEPS
    assert setup.make_sim("hedral", "smc", duration=0.05, dt=1e-3, eval_start=0.0).block_steps == 64
    assert setup.make_sim("hedral", "smc", duration=1.0, eval_start=0.0, sequences=False).n_dist_max == 1


@pytest.fixture
def fresh_cache(monkeypatch, tmp_path):
    """``omnijax.cache`` as in a new process with jax's own cache setting cleared; restored after."""
    names = ("jax_compilation_cache_dir", "jax_compilation_cache_max_size",
             "jax_persistent_cache_min_compile_time_secs")
    before = {k: getattr(jax.config, k) for k in names}
    monkeypatch.setattr(cache, "_state", {"decided": False, "folder": None})
    jax.config.update("jax_compilation_cache_dir", None)
    monkeypatch.delenv(cache.ENV_DIR, raising=False)
    monkeypatch.delenv(cache.ENV_OFF, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    yield tmp_path
    for k, v in before.items():
        jax.config.update(k, v)
    from jax._src import compilation_cache

    compilation_cache.reset_cache()


def test_the_cache_is_on_by_default_in_the_users_cache_folder(fresh_cache):
    path = cache.ensure()
    assert path == fresh_cache / "xdg" / "omnijax"
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o700  # readable by its user only
    assert jax.config.jax_compilation_cache_dir == str(path)
    assert cache.ensure() == path  # decided once


def test_the_cache_turns_off_by_environment_and_leaves_a_users_own_setting(fresh_cache, monkeypatch):
    monkeypatch.setenv(cache.ENV_OFF, "0")
    assert cache.ensure() is None and jax.config.jax_compilation_cache_dir is None
    monkeypatch.setattr(cache, "_state", {"decided": False, "folder": None})
    monkeypatch.delenv(cache.ENV_OFF)
    jax.config.update("jax_compilation_cache_dir", str(fresh_cache / "mine"))
    assert cache.ensure() is None and jax.config.jax_compilation_cache_dir == str(fresh_cache / "mine")
    monkeypatch.setattr(cache, "_state", {"decided": False, "folder": None})
    jax.config.update("jax_compilation_cache_dir", None)
    monkeypatch.setenv(cache.ENV_DIR, str(fresh_cache / "here"))
    assert cache.ensure() == fresh_cache / "here"
