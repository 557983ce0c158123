"""Time to first answer: one compiled program per structure (``rollout.structure``), the flight's
numbers traced (``rollout.Span``), programs compiled ahead on spare threads, and jax's persistent
compilation cache on by default (``omnijax.cache``)."""
import os
import stat
import types
import warnings

import jax
import numpy as np
import pytest

import omnijax
from omnijax import cache, perturbations, rollout, setup

SWEEP = dict(name="latency", seed=3, draws=4, chunk=4,
             sim=dict(duration=0.3, dt=2e-3, control_dt=2e-3, eval_start=0.0),
             grid=dict(config=["hedral"], controller=["smc"], maneuver=["m3"], kappa=[5.0],
                       perturbations=[[], ["mass", "inertia"]]))


def test_another_duration_window_and_draws_compile_nothing(max_traces):
    """The second run changes sim.duration, sim.eval_start, the step sizes and draws: it traces (so
    compiles) neither the prelude nor the flight again, and its rows are those of the new numbers."""
    max_traces(1)  # one trace of each program, in the first run's compile-ahead thread
    first = omnijax.run(SWEEP, progress=False)
    second = omnijax.run(SWEEP, progress=False, **{"sim.duration": 0.5, "sim.eval_start": 0.1, "sim.dt": 1e-3,
                                                   "sim.control_dt": 1e-3, "draws": 8})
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
    # The step sizes are numbers too, and so are the plant steps per control step where there are
    # several (a loop of traced length); one plant step per control step is a structure of its own.
    coarse = setup.make_sim("hedral", "smc", duration=0.3, dt=2e-3, control_dt=2e-3, eval_start=0.0, sequences=False)
    assert rollout.structure(coarse) == rollout.structure(short) and rollout.span(coarse) != rollout.span(short)
    sub = [setup.make_sim("hedral", "smc", duration=0.3, dt=dt, control_dt=2e-3, eval_start=0.0, sequences=False)
           for dt in (1e-3, 2.5e-4)]
    assert rollout.structure(sub[0]) == rollout.structure(sub[1]) != rollout.structure(short)
    assert rollout.span(sub[0]).n_sub == 2 and rollout.span(sub[1]).n_sub == 8
    # With a disturbance sequence its capacity is static: flights within one power of two share it.
    windy = [setup.make_sim("hedral", "smc", duration=d, eval_start=0.0, sequences=True) for d in (0.3, 0.6, 9.0)]
    assert rollout.structure(windy[0]) == rollout.structure(windy[1]) != rollout.structure(windy[2])
    assert rollout.structure(short) != rollout.structure(setup.make_sim("tilt", "smc", duration=0.3,
                                                                        eval_start=0.0))
    assert rollout.structure(short) != rollout.structure(short._replace(attitude="so3"))
    recorded = short._replace(record=True)  # a recorded chunk's length is a shape: its numbers stay static
    assert rollout.structure(recorded) == recorded
    # A recorded flight flown in pieces (``simulate.record``) has a piece's length, not the flight's.
    assert rollout.recording(recorded) == rollout.recording(long._replace(record=True)) != rollout.structure(short)


def test_a_cells_structure_is_its_sims_and_builds_no_inputs(monkeypatch):
    """The sweep keys each part's programs by ``cell.structure``: the Sim that ``engine.build``
    makes, zeroed numbers, without building the cell's arrays (``engine.build_sim``)."""
    from omnijax import engine
    from omnijax.cell import structure

    cell = {"config": "tilt_hedral", "controller": "smc", "sim": {"duration": 0.5, "eval_start": 0.0, "dt": 0.002},
            "perturbations": [{"kind": "servo_delay", "magnitude": 0.02, "reading": "lag"}, "mass"]}
    sim, _ = engine.build(cell)
    assert sim.actuator_dynamics and not sim.sequences  # what the kinds decide is in the Sim

    def no_inputs(*a, **k):
        raise AssertionError("cell.structure built the cell's inputs")

    monkeypatch.setattr(setup, "make_inputs", no_inputs)
    assert structure(cell) == rollout.structure(sim)
    with pytest.raises(ValueError, match="configuration"):
        structure({**cell, "config": "octahedral"})


def test_a_cells_inputs_are_converted_on_the_host_and_compile_nothing():
    """``engine.build`` makes a cell's arrays with ``precision.array``: the same bits, dtype and weak type as
    ``jnp.asarray``, and no conversion program compiled (``jnp.asarray`` of a Python number compiles one per
    shape and dtype, in every process)."""
    import jax.numpy as jnp

    from omnijax import engine, precision

    floats = (0.1, 1 / 3, 1e-39, -0.0, float("inf"), float("nan"), [0.3, -2.5e-8, 4e38], 7, [2, 5])
    for v, dtype in [(v, d) for v in floats for d in (jnp.float32, jnp.float64)] + [
            (7, jnp.int32), ([250, 0, 3], jnp.int32), (True, bool), (0, bool)]:
        with np.errstate(over="ignore"):  # 4e38 is inf in float32, as XLA converts it too
            a, b = precision.array(v, dtype), jnp.asarray(v, dtype)
        assert (a.dtype, a.weak_type, a.shape) == (b.dtype, b.weak_type, b.shape), (v, dtype)
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes(), (v, dtype)

    compiles = []

    def heard(event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(duration)

    cell = {"config": "tilt_hedral", "controller": "pid", "sim": {"duration": 0.5, "eval_start": 0.0, "dt": 0.002},
            "perturbations": [{"kind": "servo_delay", "magnitude": 0.02, "reading": "lag"}, "mass", "bldc_error"]}
    jax.clear_caches()  # what an earlier test converted is compiled again
    jax.monitoring.register_event_duration_secs_listener(heard)
    try:
        engine.build(cell)
    finally:
        jax.monitoring.unregister_event_duration_listener(heard)
    assert compiles == []


def test_a_cell_without_sequences_compiles_none_and_flies_the_same_rows():
    """``sim.sequences`` False (the engine's choice for a cell whose kinds draw no disturbance
    sequence): the program holds no code for the two sequences (fewer threefry hashes in its
    lowered module, the Dryden filter's scan gone), and its rows are bit for bit those of the program
    that builds them and finds them off. A sequence kind in such a cell is refused, saying why."""
    from omnijax import runner

    specs = ["mass", "bldc_error", "constant_disturbance"]
    rows, hashes = [], []
    for seq in (True, False):
        sim = setup.make_sim("hedral", "smc", duration=0.2, eval_start=0.0, sequences=seq)
        cell = setup.make_inputs(sim, perturbations_spec=specs)
        rows.append(runner.run_draws(sim, cell, 5, np.arange(4), chunk=4))
        text = runner._chunk_fn(sim, runner.local_devices()).lower(
            runner.with_span(sim, cell), np.ones(4), np.arange(4), 5, np.full((4, len(perturbations.NAMES)), np.nan),
            np.full((4, len(rollout.metrics.DECIDABLE)), np.inf)).as_text()
        hashes.append(text.count("threefry2x32"))
    assert set(rows[0]) == set(rows[1])
    for k in rows[0]:
        np.testing.assert_array_equal(rows[0][k], rows[1][k], err_msg=k)
    assert 0 < hashes[1] < hashes[0], hashes
    sim = setup.make_sim("hedral", "smc", duration=0.2, eval_start=0.0, sequences=False)
    with pytest.raises(ValueError, match="sequences=True"):
        setup.make_inputs(sim, perturbations_spec=["mass", "random_disturbance"])


def test_capacities_are_powers_of_two_that_cover_the_flight():
    assert [setup.capacity(n) for n in (0, 1, 2, 3, 250, 256, 257)] == [1, 1, 2, 4, 256, 256, 512]
    sim = setup.make_sim("hedral", "smc", duration=10.0, dt=1e-3, eval_start=0.0, max_delay=5, sequences=True)
    assert sim.n_dist == 1000 and sim.n_dist_max == 1024  # 100 Hz for 10 s
    assert sim.max_delay == 7 and sim.block_steps == rollout.BLOCK_STEPS
    short = setup.make_sim("hedral", "smc", duration=0.05, dt=1e-3, eval_start=0.0)  # 50 steps: one block
    assert short.block_steps == rollout.BLOCK_STEPS and rollout.blocks(short, short.n_steps) == (rollout.BLOCK_STEPS, 1)
    assert setup.make_sim("hedral", "smc", duration=1.0, eval_start=0.0).n_dist_max == 1  # no sequences: the default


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


def test_a_later_process_loads_the_compiled_program_instead_of_tracing_it(fresh_cache, monkeypatch):
    """With omnijax's cache folder in use, a program XLA has just compiled is also stored as an
    executable (``omnijax.executables``): a later process (here: the programs in memory dropped)
    loads it without tracing and flies the same rows. A damaged file is removed and the program
    compiled again by XLA (jax's own cache holds no copy) and stored; after an edit of omnijax
    (another source digest) that leaves the program as it was, the program is traced once and its
    stored executable loaded, not compiled, and the next process loads it without tracing; a rollout
    that runs code from outside omnijax never uses the store."""
    from omnijax import compiled, control, executables, metrics, precision, runner

    monkeypatch.setattr(cache, "MIN_COMPILE_S", 0.0)  # jax keeps every program, however fast this host compiles
    sim = setup.make_sim("hedral", "smc", duration=0.2, eval_start=0.0)
    cell = setup.make_inputs(sim, perturbations_spec=["mass"])

    def fly():
        return runner.run_draws(sim, cell, 5, np.arange(4), chunk=4)

    def same(a, b):
        assert set(a) == set(b)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)

    def stored():
        return sorted(cache.folder().glob("*" + executables.SUFFIX))

    traces = []
    trace = runner.rollout_batch
    monkeypatch.setattr(runner, "rollout_batch", lambda *a: traces.append(1) or trace(*a))

    def anew():  # the traces of a flight in a new process (no program in memory)
        compiled.clear()
        n = len(traces)
        rows = fly()
        return rows, len(traces) - n

    first, n = anew()
    (exe,) = stored()
    assert n == 1 and stat.S_IMODE(os.stat(exe).st_mode) == 0o600
    rows, n = anew()
    assert n == 0  # loaded, not traced
    same(first, rows)
    exe.write_bytes(b"not an executable")
    rows, n = anew()
    assert n == 1 and stored() == [exe]  # removed, compiled again by XLA (not loaded from jax's cache) and stored
    same(first, rows)
    compiles, compile_ = [], jax.stages.Lowered.compile
    with monkeypatch.context() as m:
        m.setattr(jax.stages.Lowered, "compile", lambda self, *a, **k: compiles.append(1) or compile_(self, *a, **k))
        m.setattr(executables, "source_digest", lambda: "an edited omnijax")
        rows, n = anew()
        assert n == 1 and compiles == [] and stored() == [exe]  # traced; the same program: its executable loaded
        same(first, rows)
        rows, n = anew()
        assert n == 0 and compiles == []  # the edited version's own reference to it: not traced again
    same(first, rows)
    assert runner.own_code()
    with monkeypatch.context() as m:
        m.setitem(metrics.EXTRA, "mine", object())
        assert not runner.own_code()
    with monkeypatch.context() as m:
        m.setitem(control.CONTROLLERS, "smc", control.CONTROLLERS["pid"])  # a controller replaced
        assert not runner.own_code()
    with monkeypatch.context() as m:
        m.setitem(control.CONTROLLERS, "pd", types.SimpleNamespace())  # docs/EXTENDING.md's kind of module
        assert not runner.own_code()
    assert runner.own_code()
    on = jax.config.jax_enable_x64
    with precision.x64(not on):  # the same arguments traced under other settings: another key
        other = executables.key("sim", "args")
    assert other != executables.key("sim", "args")
    compiled.clear()


def test_a_program_being_compiled_elsewhere_is_waited_for_and_loaded(fresh_cache, monkeypatch):
    """Two callers of one program at once (here: two Program objects in two threads, as two
    processes would be): the second waits on the first's lock (``executables.LOCK``) and loads the
    executable it stored, so XLA compiles it once; both get the same values."""
    import threading
    import time

    import jax.numpy as jnp

    from omnijax import executables

    monkeypatch.setattr(cache, "MIN_COMPILE_S", 0.0)
    compiles = []
    compile_ = executables.Program._compile

    def slow(self, path, args):  # long enough for the other thread to find the lock taken
        compiles.append(path.name)
        time.sleep(0.5)
        return compile_(self, path, args)

    monkeypatch.setattr(executables.Program, "_compile", slow)
    device = (jax.devices()[0],)
    progs = [executables.Program(jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.0), "lock-test", device, lambda: True)
             for _ in range(2)]
    out = [None, None]

    def call(i):
        out[i] = np.asarray(progs[i](np.arange(5.0, dtype=np.float32)))

    threads = [threading.Thread(target=call, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
        time.sleep(0.1)
    for t in threads:
        t.join()
    assert len(compiles) == 1 and len(list(cache.folder().glob("*" + executables.SUFFIX))) == 1
    np.testing.assert_array_equal(out[0], out[1])
    np.testing.assert_allclose(out[0], np.sin(np.arange(5.0)) * 3 + 1, rtol=1e-6)


def test_omnijax_simulate_loads_its_recorded_flight_too(fresh_cache, monkeypatch):
    """``omnijax simulate``'s unbatched, recording programs (``simulate._flight``: the flight's start
    and a piece of its blocks) are kept as the chunk programs are: a later process loads them
    without tracing and records the same flight. Another duration and step size record with the
    same programs: nothing is traced again, and the series has the new flight's length."""
    from omnijax import compiled, executables, simulate

    monkeypatch.setattr(cache, "MIN_COMPILE_S", 0.0)
    cell = simulate.cell_view(duration=0.1, perturbations_spec=["mass"], seed=2)
    traces = []
    def counted(fn):
        return lambda *a: traces.append(1) or fn(*a)

    for name in ("record_start", "record_blocks"):
        monkeypatch.setattr(rollout, name, counted(getattr(rollout, name)))

    def anew(cell, clear=True):
        if clear:
            compiled.clear()
        n = len(traces)
        return simulate.fly(cell, draw=1), len(traces) - n

    first, n = anew(cell)
    assert n == 2 and len(list(cache.folder().glob("*" + executables.SUFFIX))) == 2
    again, n = anew(cell)
    assert n == 0  # loaded, not traced
    np.testing.assert_array_equal(first.x, again.x)
    np.testing.assert_equal((first.metrics, first.sampled), (again.metrics, again.sampled))
    longer = {**cell, "sim": {**cell["sim"], "duration": 1.3, "dt": 2e-3, "control_dt": 2e-3}}
    other, n = anew(longer, clear=False)
    assert n == 0 and other.x.shape == (650, 12) and other.t[-1] == pytest.approx(1.298)
    assert other.metrics["flown_time"] == pytest.approx(1.3) and other.metrics["status"] == 0
    compiled.clear()


def test_an_entry_left_without_its_access_time_does_not_stop_the_cache(fresh_cache, monkeypatch):
    """jax 0.10's size-capped cache reads every entry's ``-atime`` before it writes one, so one entry left
    without it (a process killed between jax's two writes) made every later write fail (checked: with
    such a file and no repair, jax stored nothing and warned). ``cache.ensure`` gives it the oldest access
    time, and the next program is stored, without a warning."""
    folder = fresh_cache / "xdg" / "omnijax"
    folder.mkdir(parents=True)
    (folder / "jit_killed-0123-cache").write_bytes(b"half an entry")
    monkeypatch.setattr(cache, "MIN_COMPILE_S", 0.0)
    assert cache.ensure() == folder
    assert (folder / "jit_killed-0123-atime").read_bytes() == bytes(8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # jax's "Error writing persistent compilation cache entry"
        jax.jit(lambda x: x * 1.2345 + 6.789)(np.ones(3, np.float32)).block_until_ready()
    stored = {p.name for p in folder.glob("*-cache")} - {"jit_killed-0123-cache"}
    assert stored and all((folder / (n.removesuffix("-cache") + "-atime")).exists() for n in stored)
    assert cache.repair(folder) == 0  # nothing left to repair
