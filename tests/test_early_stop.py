"""Issue 15, item 2: decided draws stop computing, and nothing reported changes.

References, in float64:
- the search with ``early_stop=False`` (every draw flies every probe whole) on the same compiled
  program, bounds at inf: a draw then stops only once it has failed (its carry is frozen from
  then on anyway). The draws still flying run the same arithmetic, so the rows of a bisection
  must agree to round-off, including chaotic ones (a high-gain SMC that chatters amplifies a
  last-bit difference to percents within seconds);
- ``Sim.early_stop=False`` (every draw flies the whole flight: a scan over the blocks, another
  compiled loop): non-chaotic draws agree to round-off (observed ~1e-14 relative), pass flags
  exactly, and without bounds every column of every draw.
"""
import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from omnijax import bisect, engine, metrics, perturbations, rollout, runner

# bldc_error draws differ (random signs and sizes); at kappa = 1 most diverge, at 30 some pass.
CELL = dict(config="hedral", controller="smc", maneuver="m3", params={}, gains={}, seed=0,
            perturbations=[{"kind": "bldc_error"}], labels=dict(config="hedral"), mode="bisect",
            sim=dict(duration=8.0, dt=2e-3, control_dt=2e-3, eval_start=3.0, dtype="float64"),
            bisect=dict(kappa_hi=100.0, scan_points=5, iterations=3, criterion_draws=2, holdout=True))
N = 4
RTOL, ATOL = 1e-10, 1e-12


def full_search(monkeypatch):
    """bisect.search and certify with early_stop=False: every draw flies every probe whole."""
    for name in ("search", "certify"):
        real = getattr(bisect, name)
        monkeypatch.setattr(bisect, name, lambda *a, _real=real, **k: _real(*a, **{**k, "early_stop": False}))


def assert_same(a: dict, b: dict, cols=None, where=None):
    for k in cols or a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        if where is not None:
            x, y = x[where], y[where]
        if x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=RTOL, atol=ATOL, err_msg=k)
        else:
            np.testing.assert_array_equal(x, y, err_msg=k)


def test_decided_draws_stop_and_pass_flags_do_not_change():
    sim, inputs = engine.build(CELL)
    assert sim.early_stop and sim.n_steps % sim.block_steps == 0
    crit = bisect.PassCriterion()
    base = bisect.baseline(sim, inputs, 0, 1.0, chunk=2)
    bounds = crit.bounds(base)
    assert bounds[metrics.DECIDABLE.index("rms_pos")] == pytest.approx(base["rms_pos"][0] + 0.01)
    assert np.isinf(bounds[metrics.DECIDABLE.index("chatter_omega")])  # not checked by default
    stopped = 0
    for kappa in (1.0, 5.0, 30.0):
        ref = runner.run_draws(sim._replace(early_stop=False), inputs, 0, np.arange(N), kappa=kappa, chunk=N)
        # Without bounds a draw stops only once it has failed, and is frozen from then on anyway.
        assert_same(runner.run_draws(sim, inputs, 0, np.arange(N), kappa=kappa, chunk=N), ref)
        es = runner.run_draws(sim, inputs, 0, np.arange(N), kappa=kappa, chunk=N, bounds=bounds)
        ok = crit.passes(ref, base)
        np.testing.assert_array_equal(crit.passes(es, base), ok, err_msg=f"pass flags at kappa {kappa}")
        assert_same(es, ref, where=ok)  # a passing draw is never stopped: every column is the full run's
        stopped += int(np.sum(es["status"] != ref["status"]))  # stopped on the criterion before failing
    assert stopped > 0, "no draw was stopped on the criterion: the test does not exercise early stopping"


def test_the_last_blocks_tail_changes_nothing():
    """A flight that is not a whole number of blocks: the steps past its end (the last block's
    tail) keep every draw's carry as it was (``rollout.control_step``: no draw is alive in them).
    Reference: the same flight in blocks that divide it (no tail), with early stopping and
    without; draws that fly to the end (kappa 5) and draws that fail (kappa 1: the bldc_error
    draws diverge) both checked."""
    sim, inputs = engine.build({**CELL, "sim": {**CELL["sim"], "duration": 1.2, "eval_start": 0.2}})
    # blocks of 250 steps (every flight's, so the test above's programs): three, the last with a tail
    # of 150 steps past the flight; of 200: no tail
    assert sim.n_steps == 600 and sim.block_steps == rollout.BLOCK_STEPS == 250
    statuses, blocks, tails = set(), (250, 200), {}
    for kappa in (1.0, 5.0):
        rows = {}
        for block in blocks:
            blocked = sim._replace(block_steps=block)  # a static length: its own program
            steps, n_blocks = rollout.blocks(blocked, blocked.n_steps)
            tails[block] = steps * n_blocks - sim.n_steps
            for early in (True, False):
                rows[block, early] = runner.run_draws(blocked._replace(early_stop=early), inputs, 0, np.arange(N),
                                                      kappa=kappa, chunk=N)
        ref = rows[200, False]
        statuses |= set(ref["status"].tolist())
        for r in rows.values():
            assert_same(r, ref)
    assert tails == {250: 150, 200: 0}
    assert metrics.OK in statuses and len(statuses) > 1, "the tail of a flying and of a failed draw both checked"


def test_a_compacted_batch_gives_every_draw_the_rows_it_has_alone():
    """rollout_batch: once at most w of its draws are undecided (``compaction_windows``: half,
    then a quarter of the batch), those are gathered into a batch of w and only it flies on; the
    carries are scattered back at the end. Every row must be vmap(rollout)'s, in float64."""
    sim, inputs = engine.build({**CELL, "sim": {**CELL["sim"], "duration": 3.0, "eval_start": 0.0}})
    B = rollout.COMPACT_MIN_BATCH
    assert rollout.compaction_windows(B) == (B // 2, B // 4)
    keys = jax.vmap(lambda i: perturbations.draw_key(0, i))(jnp.arange(B, dtype=jnp.uint32))
    kappas, q = jnp.full(B, 30.0), jnp.full((B, len(perturbations.NAMES)), jnp.nan)
    # Three draws in four must keep their peak position error at 0: they stop after the first
    # block, leaving a quarter of the batch, which is compacted twice and flies the whole flight.
    tight = np.arange(B) % 4 != 1
    bounds = np.full((B, len(metrics.DECIDABLE)), np.inf)
    bounds[tight, metrics.DECIDABLE.index("max_pos")] = 0.0
    alone = jax.jit(lambda b: jax.vmap(lambda k, key, qq, bb: rollout.rollout(sim, inputs, k, key, qq, bb))(
        kappas, keys, q, b))
    batch = jax.jit(lambda b: rollout.rollout_batch(sim, inputs, kappas, keys, q, b))
    for got, ref in zip(batch(bounds), alone(bounds)):
        assert_same(got, ref)
    whole = alone(np.full_like(bounds, np.inf))[0]
    assert_same(batch(bounds)[0], whole, where=~tight)  # the quarter flew the whole flight
    assert np.all(np.asarray(batch(bounds)[0]["rms_pos"])[tight] != np.asarray(whole["rms_pos"])[tight]), \
        "the tight draws did not stop early: the test does not exercise compaction"


def test_bisect_rows_do_not_change_and_nothing_recompiles(monkeypatch, max_traces):
    draws = np.arange(N)
    seen = []  # per runner call: the draws that may stop on the criterion
    real = runner.run_draws
    # rows that may stop on a criterion (padding rows, bound runner.STOP, stop before flying)
    monkeypatch.setattr(runner, "run_draws", lambda *a, **k: seen.append(
        (np.isfinite(k["bounds"]) & (k["bounds"] != runner.STOP)).any(axis=1) if k.get("bounds") is not None
        else None) or real(*a, **k))
    max_traces(2)  # one per batch shape (the baseline's and the probes'), never per probe or bound
    es = engine.run_chunk(CELL, draws, chunk=N)
    calls = len(seen)
    assert seen[0] is None and any(s is not None and s.any() for s in seen)  # baseline whole; probes may stop
    engine.run_chunk(CELL, draws, chunk=N)  # a second search: no new trace
    # The certificate's batch may stop on the criterion; the held-out one (status reported) may not.
    # (In this cell some draw is unreachable, so no certificate is flown above: fly one here.)
    sim, inputs = engine.build(CELL)
    base = bisect.baseline(sim, inputs, 0, 1.0, chunk=2)
    seen.clear()
    bisect.certify(sim, inputs, 0, draws, bisect.PassCriterion(), base, np.full(N, 30.0), np.zeros(N, bool), chunk=N)
    assert len(seen) == 1 and len(seen[0]) == 2 * N and seen[0][:N].all() and not seen[0][N:].any()
    assert es["status"].dtype.kind == "i"
    full_search(monkeypatch)
    seen.clear()
    ref = engine.run_chunk(CELL, draws, chunk=N)
    assert all(s is None or not s.any() for s in seen) and len(seen) >= calls
    assert list(es.columns) == list(ref.columns)
    assert (~es["unreachable"]).any() and (es["uif"] > 1).any()  # the search did find thresholds
    for col in ref.columns:
        a, b = es[col], ref[col]
        if pd.api.types.is_float_dtype(b):
            np.testing.assert_allclose(a.to_numpy(float), b.to_numpy(float), rtol=RTOL, atol=ATOL, err_msg=col)
        else:
            assert a.tolist() == b.tolist(), col


def test_a_probe_shared_by_two_searches_is_flown_once_with_the_loosest_bound(monkeypatch):
    """bisect.run_packed: the criterion-sensitivity searches ask for the main search's (draw, kappa)
    pairs while their brackets agree. Each pair is flown once, with the loosest of its bounds, and
    every batch reads the pass flags (and, where a draw passes, the rows) of flying it alone."""
    sim, inputs = engine.build(CELL)
    base = bisect.baseline(sim, inputs, 0, 1.0, chunk=2)
    tight, loose = bisect.PassCriterion().scaled(0.5), bisect.PassCriterion().scaled(2.0)
    draws, kap = np.arange(N), np.array([50.0, 50.0, 30.0, 12.0])
    entries = [(draws, kap, tight.bounds(base)), (draws[:2], kap[:2], loose.bounds(base)), (draws[2:], kap[2:], None)]
    alone = [bisect.run_packed(sim, inputs, 0, [e], chunk=N)[0] for e in entries]
    flown = []
    real = runner.run_draws
    monkeypatch.setattr(runner, "run_draws", lambda *a, **k: flown.append(len(a[3])) or real(*a, **k))
    packed = bisect.run_packed(sim, inputs, 0, entries, chunk=N)
    assert flown == [N]  # 8 rows asked for, 4 distinct pairs: one chunk of 4 (not 8)
    for (d, _, _), crit, p, a in zip(entries, (tight, loose, tight), packed, alone):
        np.testing.assert_array_equal(p["draw"], d)
        ok = crit.passes(a, base)
        np.testing.assert_array_equal(crit.passes(p, base), ok)
        assert_same(p, a, where=ok)
    assert_same(packed[2], alone[2])  # flown without a bound: the whole flight, every column
    # Draws 0 and 1 at kappa 50 pass the loose criterion and fail the tight one: flown once, they
    # must fly on the loose bound (on the tight one they would stop, unfinished, and fail both).
    assert loose.passes(alone[1], base).all() and not tight.passes(alone[0], base)[:2].any()


TINY_UIF = """\
name: tiny_uif
draws: 2
chunk: 2
mode: bisect
sim: {duration: 1.0, dt: 2.0e-3, control_dt: 2.0e-3, eval_start: 0.5}
bisect: {scan_points: 2, iterations: 1, criterion_draws: 0, holdout: false}
grid:
  config: [hedral]
  controller: [smc]
  perturbations: [[bldc_error]]
"""


def test_uif_early_stop_benchmark_tiny(tmp_path):
    """benchmarks/lab/uif_early_stop.py end to end on a one-cell, two-draw, 1 s search."""
    sweep = tmp_path / "uif.yaml"
    sweep.write_text(TINY_UIF)
    out = tmp_path / "uif.json"
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "lab" / "uif_early_stop.py"
    subprocess.run([sys.executable, str(script), "--sweep", str(sweep), "--draws", "2", "--cells", "1",
                    "--json", str(out)], check=True, cwd=tmp_path, timeout=900, capture_output=True)
    rec = json.loads(out.read_text())
    assert rec["cells"] == ["c0000"] and rec["draws"] == 2 and rec["before"] == "early_stop=False"
    assert rec["kappa_star_rows_differ"] == 0 and rec["factor_warm"] > 0
    assert sorted(r["side"] for r in rec["runs"]) == ["after", "before"]
