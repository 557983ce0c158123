"""One flight with its time series (``omnijax simulate``), or the replay of one row of a sweep.

    omnijax simulate --config tilt --controller pid --maneuver m4 --perturbation mass=0.1
    omnijax simulate --from results/quick --cell c0002 --draw 7      # re-fly that row

A flight is described like one cell of a sweep (``config``, ``controller``, ``maneuver``,
``params``, ``gains``, ``perturbations``, ``kappa``, ``seed``, ``sim``, ``limits``,
``criteria``), checked by the sweep schema, and ``--set key=value`` changes any of them
(``--set sim.duration=5 --set params.e=0.1``).

Replay (``--from DIR --cell ID --draw N``): the row's part recorded the cell, its draws, its
batch and the number of devices it was sharded over; the replay runs that device's share of
the part again, with the time series recorded, so the draw's metrics are the row's own (the
same compiled arithmetic per lane; the check is 1e-6 relative, the report gives the
difference). Writes ``timeseries.parquet``, ``tracking.png``, ``inputs.png`` and
``metrics.json`` (the replayed metrics, the row and their agreement).
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from . import compiled, defaults as D

RECORD_BUDGET = 1 << 30  # bytes of time series a replay may record for the lanes of one device
COMPARED = ("status", "rms_pos", "max_pos", "rms_att_deg", "max_att_deg", "settling_time", "pcf", "npcf",
            "chatter_omega", "chatter_beta", "chatter_gamma", "sat_omega_frac", "sat_angle_frac", "fail_time",
            "flown_time", "rms_pos_flown", "rms_att_deg_flown", "npcf_flown")


class Result(NamedTuple):
    t: np.ndarray  # (N,) s, start of each control step
    x: np.ndarray  # (N, 12) state at t; (N, 13) [p, q, p', omega_B] with attitude 'so3'
    x_ref: np.ndarray  # (N, 6) reference pose at t
    u: np.ndarray  # (N, nu) command computed at t
    u_applied: np.ndarray  # (N, nu) actuator output at the end of the step
    metrics: dict
    sampled: dict
    input_names: tuple
    attitude: str = D.ATTITUDE  # the state's representation (``omnijax.attitude``)

    def euler(self):
        """(N, 3) Z-Y-X angles of the flown attitude and (N, 3) of the reference. From a quaternion,
        of the two Z-Y-X triples of an attitude, (phi, theta, psi) and (phi + pi, pi - theta,
        psi + pi), each shifted by whole turns, the one nearest the reference (so a flip plots as
        the ramp it is)."""
        if self.attitude == "euler":
            return self.x[:, 3:6], self.x_ref[:, 3:6]
        import jax

        from . import precision, quaternion

        with precision.scope(np.dtype(self.x.dtype).name):
            o, ref = np.asarray(jax.vmap(quaternion.to_euler)(self.x[:, 3:7])), self.x_ref[:, 3:6]
        near = [c + 2 * np.pi * np.round((ref - c) / (2 * np.pi))
                for c in (o, o * [1, -1, 1] + [np.pi, np.pi, np.pi])]
        pick = np.abs(near[0] - ref).sum(axis=1) <= np.abs(near[1] - ref).sum(axis=1)
        return np.where(pick[:, None], near[0], near[1]), ref


def cell_view(config=D.CONFIG, controller=D.CONTROLLER, maneuver=D.MANEUVER, duration=D.DURATION, dt=D.DT,
              control_dt=D.CONTROL_DT, eval_start=D.EVAL_START, params=None, gains=None, perturbations_spec=None,
              kappa=D.KAPPA, seed=D.SEED, omega_max=D.OMEGA_MAX, angle_max_deg=D.ANGLE_MAX_DEG, dtype=D.DTYPE) -> dict:
    """The settings of one flight, in the shape of a sweep cell (``--set`` keys address it); the
    evaluation window opens at ``min(eval_start, duration / 2)`` (s)."""
    sim = dict(duration=duration, dt=dt, eval_start=min(eval_start, duration / 2), dtype=dtype)
    if control_dt is not None:
        sim["control_dt"] = control_dt
    return dict(config=config, controller=controller, maneuver=maneuver, params=dict(params or {}),
                gains=dict(gains or {}), perturbations=list(perturbations_spec or []), kappa=kappa, seed=seed,
                sim=sim, limits=dict(omega_max=omega_max, angle_max_deg=angle_max_deg))


AXES = ("config", "controller", "maneuver", "params", "perturbations", "gains", "kappa")


def check_view(view: dict, source: str = "omnijax simulate") -> dict:
    """The engine cell of a flight's settings, validated exactly like a one-cell sweep file."""
    from .sweep import expand, schema

    raw = {"name": "simulate", "seed": view.get("seed", D.SEED), "draws": 1,
           "grid": {a: [view[a]] for a in AXES if a in view and view[a] is not None}}
    for key in ("sim", "limits", "criteria"):
        if view.get(key):
            raw[key] = view[key]
    extra = set(view) - set(AXES) - {"seed", "sim", "limits", "criteria", "mode", "labels", "cell_id", "bisect",
                                     "pass", "draw"}
    if extra:
        schema._fail(source, sorted(extra)[0], f"unknown key; expected one of {[*AXES, 'seed', 'sim', 'limits']}")
    sw = schema.check(raw, source)
    (cell,) = expand.cells(sw)
    expand.check_cells(sw, source, [cell])
    return cell


def _result(out, sampled, series, names, lane=None, attitude=D.ATTITUDE) -> Result:
    pick = (lambda a: np.asarray(a)) if lane is None else (lambda a: np.asarray(a)[lane])
    t, x, xr, u, ua = (pick(a) for a in series)  # ua: the applied command at each control step's end
    conv = lambda d: {k: pick(v).item() for k, v in d.items()}  # noqa: E731
    return Result(t, x, xr, u, ua, conv(out), conv(sampled), names, attitude)


RECORD_BLOCKS = 4  # blocks of the time loop per call of a recorded flight (``record``)


@compiled.cached
def _flight(sim):
    """The two compiled programs of an unbatched, recorded flight of one structure
    (``rollout.recording``) on jit's default device (bounded cache: omnijax.compiled), their
    executables kept on disk (``runner.kept``): its start and a piece of ``RECORD_BLOCKS`` blocks."""
    import jax

    from . import rollout, runner

    devices = (jax.devices()[0],)
    start = runner.kept(lambda inputs, kappa, key: rollout.record_start(sim, inputs, kappa, key), sim, devices,
                        "flight-start")
    piece = runner.kept(lambda inputs, lane, carry, b0, kappa: rollout.record_blocks(
        sim, inputs, lane, carry, b0, RECORD_BLOCKS, kappa), sim, devices, "flight-blocks")
    return start, piece


def record(sim, inputs, kappa, key):
    """One draw of ``sim`` recorded: (metrics, sampled values, series (t, x, x_ref, u, u_applied)),
    the values ``rollout.rollout`` gives, flown in pieces of ``RECORD_BLOCKS`` blocks, so that a
    recorded flight of another duration or step size compiles nothing (the series' length is the
    host's)."""
    from . import rollout, runner

    start, piece = _flight(rollout.recording(sim))
    inputs = runner.with_span(sim, inputs)
    lane, carry, sampled = start(inputs, kappa, key)
    parts = []
    for b0 in range(0, rollout.blocks(sim, sim.n_steps)[1], RECORD_BLOCKS):
        carry, series, out = piece(inputs, lane, carry, np.int32(b0), kappa)
        parts.append(series)
    series = tuple(np.concatenate([np.asarray(p[i]) for p in parts])[:sim.n_steps] for i in range(len(parts[0])))
    return out, sampled, series


def _scope(cell: dict):
    """jax's x64 mode for the cell's dtype (``omnijax.precision``)."""
    from . import precision
    from .cell import Cell

    return precision.scope(Cell.from_dict(cell).sim.dtype)


def fly(cell: dict, draw: int = 0, robust: bool = True, kappa=None) -> Result:
    """One draw of a cell, unbatched, with its time series; ``kappa``: [kappa_t, kappa_r] (None: the
    cell's kappa)."""
    import jax.numpy as jnp

    from . import control, engine, perturbations

    with _scope(cell):
        sim, inputs = engine.build(cell)
        sim = sim._replace(record=True)
        rg = control.robust_gain(sim.controller)
        if not robust and rg is not None:
            inputs = inputs._replace(gains=inputs.gains._replace(**{rg: jnp.zeros_like(getattr(inputs.gains, rg))}))
        f = inputs.nominal.m.dtype
        kap = float(cell.get("kappa", D.KAPPA)) if kappa is None else np.asarray(kappa, float)
        out, sampled, series = record(sim, inputs, jnp.asarray(kap, f),
                                      perturbations.draw_key(int(cell.get("seed", D.SEED)), int(draw)))
        return _result(out, sampled, series, sim.cfg.input_names, attitude=sim.attitude)


def simulate(config=D.CONFIG, controller=D.CONTROLLER, maneuver=D.MANEUVER, duration=D.DURATION, dt=D.DT,
             control_dt=D.CONTROL_DT, eval_start=D.EVAL_START, params=None, gains=None, perturbations_spec=None,
             robust=True, kappa=D.KAPPA, seed=D.SEED, draw=0, omega_max=D.OMEGA_MAX, angle_max_deg=D.ANGLE_MAX_DEG,
             dtype=D.DTYPE) -> Result:
    """Run one draw and return its time series and metrics (``dtype``: 'float32', 'float64'
    or the jnp dtype)."""
    dtype = dtype if isinstance(dtype, str) else np.dtype(dtype).name
    if hasattr(params, "_asdict"):  # a Params pytree: its values as overrides
        params = {k: np.asarray(v, dtype=float).tolist() for k, v in params._asdict().items()}
    view = cell_view(config, controller, maneuver, duration, dt, control_dt, eval_start, params, gains,
                     perturbations_spec, kappa, seed, omega_max, angle_max_deg, dtype)
    return fly(check_view(view), draw, robust)


# --- replay of a row -----------------------------------------------------------------------------

class Replay(NamedTuple):
    result: Result
    row: dict  # the row in the results folder
    cell: dict
    exact: bool  # flown in the part's own compiled shape (per-device batch and device count)
    max_rel_diff: float  # over COMPARED columns present in both (NaN == NaN, inf == inf)
    note: str


def find_part(folder: Path, cell_id: str, draw: int):
    """(part path, its metadata) of the part holding ``draw`` of ``cell_id``."""
    from .sweep import io
    from .sweep.schema import SweepError

    files = [f for f in io.part_files(folder) if f.name.startswith(f"{cell_id}-")]
    if not files:
        cells = sorted({f.name.split("-")[0] for f in io.part_files(folder)})
        raise SweepError(f"{folder}: no parts of cell {cell_id!r}; cells here: {', '.join(cells[:20]) or 'none'}")
    for f in files:
        meta = io.part_metadata(f)
        start, stop = meta["draws"]
        if start <= draw < stop:
            return f, meta
    last = max(io.part_metadata(f)["draws"][1] for f in files)
    raise SweepError(f"{folder}: cell {cell_id} has draws 0..{last - 1}, not draw {draw}")


def rel_diff(a: dict, b: dict, keys=COMPARED) -> float:
    """Largest |a - b| / |b| over ``keys`` in both; NaN and inf count as equal to themselves."""
    worst = 0.0
    for k in keys:
        if k not in a or k not in b:
            continue
        x, y = float(a[k]), float(b[k])
        if math.isnan(x) and math.isnan(y) or x == y:
            continue
        if not (math.isfinite(x) and math.isfinite(y)):
            return math.inf
        worst = max(worst, abs(x - y) / max(abs(y), 1e-30))
    return worst


def _lanes(cell: dict, draw: int, start: int, stop: int, batch: int, n_dev: int):
    """The draws one device flew in the part, and the lane of ``draw`` among them: the
    padding of ``executors.run_part``, the device split of ``runner.run_draws`` and its padding to
    the whole part (a deterministic cell flies its one draw in the part's shape)."""
    from . import perturbations

    padded = np.concatenate([np.arange(start, stop), np.repeat(stop - 1, max(batch - (stop - start), 0))])
    same = perturbations.is_deterministic(cell.get("perturbations") or [])
    todo = padded[:1] if same else padded
    size = -(-len(padded) // n_dev) * n_dev
    lanes = np.concatenate([todo, np.repeat(todo[-1:], size - len(todo))])
    b = size // n_dev
    d, lane = divmod(0 if same else draw - start, b)
    return lanes[d * b:(d + 1) * b], lane


def _batched(cell: dict, lanes, lane: int, record: bool, n_dev: int, quantiles=None, kappa=None):
    """Fly ``lanes`` as one device's share of a part, in the sweep's compiled shape: the same
    lanes on each of ``n_dev`` devices (XLA compiles a sharded program differently from a
    one-device one, so the device count matters too); ``quantiles`` (K,) fix every lane's
    magnitudes (a falsify row; None: random); ``kappa`` [kappa_t, kappa_r] every lane's gain
    scales (a tune row; None: the cell's kappa). Returns Result, or (metrics, sampled)."""
    import jax

    from . import engine, metrics, perturbations, runner

    with _scope(cell):
        sim, inputs = engine.build(cell)
        sim = sim._replace(record=record)
        f = np.dtype(inputs.nominal.m.dtype)  # host arrays, as runner.run_draws passes them
        idx = np.tile(np.asarray(lanes), n_dev)
        n = len(idx)
        fn = runner._chunk_fn(sim, tuple(jax.local_devices()[:n_dev]))
        quantiles = np.broadcast_to(np.full(len(perturbations.NAMES), np.nan) if quantiles is None else quantiles,
                                    (n, len(perturbations.NAMES))).astype(f)
        kap = (np.full((n,), float(cell.get("kappa", D.KAPPA)), f) if kappa is None
               else np.broadcast_to(np.asarray(kappa, float), (n, 2)).astype(f))
        res = fn(inputs, kap, np.asarray(idx, np.uint32), np.uint32(int(cell.get("seed", D.SEED))), quantiles,
                 np.full((n, len(metrics.DECIDABLE)), np.inf, f))
    if record:
        return _result(*res, sim.cfg.input_names, lane=lane, attitude=sim.attitude)
    conv = lambda d: {k: np.asarray(v)[lane].item() for k, v in d.items()}  # noqa: E731
    return conv(res[0]), conv(res[1])


def replay(folder, cell_id: str, draw: int, overrides: dict | None = None) -> Replay:
    """Re-fly row (cell_id, draw) of a results folder (module docstring); ``overrides``
    ({dotted key: value}) change the flight, which is then no longer compared exactly."""
    import jax
    import pandas as pd

    from .api import apply_overrides
    from .sweep.schema import SweepError

    folder = Path(folder)
    path, meta = find_part(folder, cell_id, draw)
    df = pd.read_parquet(path)
    row = df[df["draw"] == draw]
    if len(row) != 1:
        raise SweepError(f"{path}: holds no row of draw {draw}")
    row = row.iloc[0].to_dict()
    cell = dict(meta["cell"])
    mode = cell.get("mode", D.MODE)
    notes = []
    quantiles = kappa = None
    if mode == "falsify":  # its key and quantiles, at the cell's kappa, in the shape of one generation's call
        from .perturbations import INDEX, NAMES

        quantiles = np.full(len(NAMES), np.nan)
        for k, v in row.items():
            if k.startswith("q_") and k[2:] in INDEX and v is not None and np.isfinite(v):
                quantiles[INDEX[k[2:]]] = v
        call = int(cell["falsify"]["population"])  # draws per runner call of the search
        cell = {k2: v for k2, v in cell.items() if k2 not in ("falsify", "pass")}
        cell["mode"] = "simulate"
    elif mode == "tune":  # its key at its [kappa_t, kappa_r], in the shape of the tune's calls
        kappa = (float(row["kappa_t"]), float(row["kappa_r"]))
        call = int(cell["tune"]["population"]) * int(cell["tune"]["train"])
        cell = {k2: v for k2, v in cell.items() if k2 not in ("tune", "pass")}
        cell["mode"] = "simulate"
    elif mode != "simulate":  # a search row: fly it at its kappa*
        k = row.get("kappa_star", math.nan)
        cell = {k2: v for k2, v in cell.items() if k2 not in ("bisect", "pass")}
        cell.update(mode="simulate", kappa=float(k) if np.isfinite(k) else 1.0)
        notes.append(f"a {mode} row, flown at kappa = {cell['kappa']:.6g} (its kappa*); its own metrics come from "
                     "the search")
    if overrides:
        view = {k: v for k, v in cell.items() if k not in ("labels", "cell_id", "mode")}
        cell = {**check_view(apply_overrides(view, overrides), f"{folder} {cell_id} draw {draw} with --set"),
                "labels": cell.get("labels"), "cell_id": cell_id}
        notes.append("changed by --set: not compared with the row")
    sweep = meta.get("sweep") or {}
    start, stop = meta["draws"]
    batch = min(sweep.get("chunk", stop - start), sweep.get("draws", stop - start))
    n_dev = meta.get("devices")
    if not n_dev:
        n_dev = jax.local_device_count()
        notes.append(f"the part does not record its device count; assumed {n_dev}")
    if quantiles is not None or kappa is not None:  # every lane of one device flies the row's draw
        lanes, lane = np.full(-(-call // n_dev), int(row["key_draw"])), 0
    else:
        lanes, lane = _lanes(cell, draw, start, stop, batch, n_dev)
    have = jax.local_device_count()
    exact = have >= n_dev
    if not exact:
        notes.append(f"the part ran on {n_dev} devices, this process has {have}: flown on {have}, so the metrics "
                     "may differ in the last float32 digits")
        n_dev = have
    if _series_bytes(cell, len(lanes) * n_dev) <= RECORD_BUDGET:
        res = _batched(cell, lanes, lane, True, n_dev, quantiles, kappa)
    else:  # too many lanes to record: the row's metrics from the batch, the series from one draw
        metrics_, sampled = _batched(cell, lanes, lane, False, n_dev, quantiles, kappa)
        one = fly(cell, int(lanes[lane]), kappa=kappa)
        notes.append(f"time series from a single-draw flight (its metrics differ from the row by "
                     f"{rel_diff(one.metrics, row):.2g} relative); metrics from the part's batch")
        res = one._replace(metrics=metrics_, sampled=sampled)
    diff = rel_diff(res.metrics, row) if not overrides else math.nan
    return Replay(res, row, cell, exact and not overrides, diff, "; ".join(notes))


def _series_bytes(cell: dict, lanes: int) -> int:
    from . import attitude, engine

    with _scope(cell):
        sim, inputs = engine.build(cell)
    per_step = 1 + attitude.state_size(sim.attitude) + 6 + sim.cfg.nv * (1 + sim.n_sub)
    return lanes * sim.n_steps * per_step * np.dtype(inputs.nominal.m.dtype).itemsize


# --- output ----------------------------------------------------------------------------------------

def to_frame(res: Result):
    import pandas as pd

    names = ["X", "Y", "Z", "phi", "theta", "psi"]
    cols = {"t": res.t}
    if res.attitude == "euler":
        cols.update({n: res.x[:, i] for i, n in enumerate(names)})
        cols.update({f"{n}_dot": res.x[:, 6 + i] for i, n in enumerate(names)})
    else:  # [p, q, p', omega_B], with the Z-Y-X angles of q beside it
        cols.update({n: res.x[:, i] for i, n in enumerate(names[:3])})
        cols.update({n: a for n, a in zip(names[3:], res.euler()[0].T)})
        cols.update({n: res.x[:, 3 + i] for i, n in enumerate(("q_w", "q_x", "q_y", "q_z"))})
        cols.update({f"{n}_dot": res.x[:, 7 + i] for i, n in enumerate(names[:3])})
        cols.update({n: res.x[:, 10 + i] for i, n in enumerate(("omega_Bx", "omega_By", "omega_Bz"))})
    cols.update({f"{n}_ref": res.x_ref[:, i] for i, n in enumerate(names)})
    cols.update({n: res.u[:, i] for i, n in enumerate(res.input_names)})
    cols.update({f"{n}_applied": res.u_applied[:, i] for i, n in enumerate(res.input_names)})
    return pd.DataFrame(cols)


TIMESERIES_UNITS = dict(t="s", X="m", Y="m", Z="m", phi="rad", theta="rad", psi="rad", q_w="1", q_x="1", q_y="1",
                        q_z="1", omega_Bx="rad/s", omega_By="rad/s", omega_Bz="rad/s")


def write_timeseries(res: Result, path: Path) -> None:
    """The time series as parquet (atomically), units in the field metadata."""
    import pyarrow as pa

    from .sweep import io

    table = pa.Table.from_pandas(to_frame(res), preserve_index=False)

    def unit(name):
        base = name.removesuffix("_ref").removesuffix("_applied")
        dot = base.endswith("_dot")
        base = base.removesuffix("_dot")
        u = TIMESERIES_UNITS.get(base) or ("rad/s" if base.startswith("omega") else "rad" if base[:4] in (
            "beta", "gamm") else None)
        return None if u is None else (f"{u}/s" if dot else u)

    fields = [f.with_metadata({"unit": unit(f.name)}) if unit(f.name) else f for f in table.schema]
    io.write_table(path, table.cast(pa.schema(fields, metadata=table.schema.metadata)))


def figures(res: Result, out: Path, title: str) -> list:
    """PNG figures in the manner of the paper's: tracking (position, orientation) and inputs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import metrics as metrics_

    fail = res.metrics.get("fail_time", math.nan)
    fail = fail if fail is not None and math.isfinite(fail) else None
    status = metrics_.STATUS_NAMES.get(int(res.metrics.get("status", 0)), "failed")

    def mark(ax):
        if fail is not None:
            ax.axvline(fail, color="tab:red", ls=":", lw=1, label=f"{status} (t = {fail:.3g} s)")

    paths = []
    fig, axes = plt.subplots(2, 3, figsize=(12, 6), sharex=True)
    names = ["X (m)", "Y (m)", "Z (m)", "phi (deg)", "theta (deg)", "psi (deg)"]
    o, o_ref = res.euler()
    actual, desired = np.hstack([res.x[:, 0:3], o]), np.hstack([res.x_ref[:, 0:3], o_ref])
    for i, ax in enumerate(axes.flat):
        s = 1.0 if i < 3 else 180 / math.pi
        ax.plot(res.t, desired[:, i] * s, "k--", lw=1, label="desired")
        ax.plot(res.t, actual[:, i] * s, lw=1.2, label="actual")
        mark(ax)
        ax.set_ylabel(names[i])
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{title}: position and orientation tracking")
    fig.tight_layout()
    paths.append(out / "tracking.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    groups = [("omega", "rad/s", 1.0), ("beta", "deg", 180 / math.pi), ("gamma", "deg", 180 / math.pi)]
    groups = [g for g in groups if any(n.startswith(g[0]) for n in res.input_names)]
    fig, axes = plt.subplots(len(groups), 1, figsize=(10, 2.6 * len(groups)), sharex=True)
    for ax, (g, unit, s) in zip(np.atleast_1d(axes), groups):
        for i, n in enumerate(res.input_names):
            if n.startswith(g):
                ax.plot(res.t, res.u_applied[:, i] * s, lw=1, label=n)
        mark(ax)
        ax.set_ylabel(f"{g} ({unit})")
        ax.legend(fontsize=7, ncol=4)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[-1].set_xlabel("t (s)")
    fig.suptitle(f"{title}: control inputs")
    fig.tight_layout()
    paths.append(out / "inputs.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def _fmt(v, scale=1.0, spec=".4f"):
    return "-" if v is None or not math.isfinite(v) else format(v * scale, spec)


def summary(m: dict) -> str:
    from . import metrics

    g = lambda k: m.get(k, math.nan)  # noqa: E731
    lines = [
        f"status          {metrics.STATUS_NAMES[int(m['status'])]}"
        + ("" if not math.isfinite(g("fail_time")) else f" at t = {g('fail_time'):.3f} s"),
        f"RMS position    {_fmt(g('rms_pos'), 1e3)} mm   (max {_fmt(g('max_pos'), 1e3)} mm)",
        f"RMS attitude    {_fmt(g('rms_att_deg'), spec='.5f')} deg  (max {_fmt(g('max_att_deg'), spec='.5f')} deg)",
        f"settling time   {_fmt(g('settling_time'), spec='.3f')} s",
        f"PCF             {_fmt(g('pcf'), spec='.1f')} rad^2/s^2",
        f"NPCF            {_fmt(g('npcf'), spec='.5f')}",
        f"chattering      omega {_fmt(g('chatter_omega'), spec='.3f')} rad/s^2, "
        f"beta {_fmt(g('chatter_beta'), spec='.4f')} deg/s",
        f"saturation      omega {_fmt(g('sat_omega_frac'), 100, '.3f')} %, "
        f"angle {_fmt(g('sat_angle_frac'), 100, '.3f')} %",
    ]
    if "rms_pos_flown" in m and not math.isfinite(g("rms_pos")):
        lines.append(f"as flown        RMS position {_fmt(g('rms_pos_flown'), 1e3)} mm over "
                     f"{_fmt(g('flown_time'), spec='.3f')} s")
    return "\n".join(lines)


# --- command line ------------------------------------------------------------------------------------

def _key_value(text: str, what: str):
    import yaml

    from .sweep.schema import SweepError

    key, eq, val = text.partition("=")
    if not eq or not key.strip():
        raise SweepError(f"{what} {text!r}: expected NAME=VALUE")
    try:
        return key.strip(), yaml.safe_load(val)
    except yaml.YAMLError as err:
        raise SweepError(f"{what} {text!r}: the value is not valid YAML ({err})") from None


def perturbation_arg(text: str):
    """'mass', 'mass=0.1', 'bldc_error={uniform: [0.04, 0.1]}' or a YAML mapping with 'kind'."""
    import yaml

    from .sweep.schema import SweepError

    text = text.strip()
    if text.startswith("{"):
        try:
            spec = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise SweepError(f"--perturbation {text!r}: not valid YAML ({err})") from None
        return spec
    if "=" in text:
        kind, mag = _key_value(text, "--perturbation")
        return {"kind": kind, "magnitude": mag}
    return text


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The options of ``omnijax simulate`` (no jax imported here)."""
    ap.add_argument("--config", default=None, help="airframe: hedral, tilt, tilt_hedral, hexarotor or one added "
                                                   f"in omnijax/airframes (default {D.CONFIG})")
    ap.add_argument("--controller", default=None, help=f"smc or pid (default {D.CONTROLLER})")
    ap.add_argument("--maneuver", default=None,
                    help=f"m1..m4, flip or hover_90 (these two with --set sim.attitude=so3; default {D.MANEUVER})")
    ap.add_argument("--duration", type=float, default=None, help=f"s (default {D.DURATION:g})")
    ap.add_argument("--dt", type=float, default=None, help=f"plant (RK4) step, s (default {D.DT:g})")
    ap.add_argument("--control-dt", type=float, default=None, help="control period, s (multiple of dt)")
    ap.add_argument("--eval-start", type=float, default=None,
                    help=f"start of the evaluation window, s (default {D.EVAL_START:g})")
    ap.add_argument("--perturbation", action="append", default=[], metavar="SPEC",
                    help="a kind, KIND=MAGNITUDE (e.g. mass=0.1, bldc_error='{uniform: [0.04, 0.1]}') or a YAML "
                         "mapping with kind, magnitude and options (repeatable)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="physical parameter override, e.g. e=0.1 (repeatable)")
    ap.add_argument("--gain", action="append", default=[], metavar="NAME=VALUE",
                    help="controller gain override (repeatable)")
    ap.add_argument("--kappa", type=float, default=None, help=f"SMC robust-gain scale (default {D.KAPPA:g})")
    ap.add_argument("--no-robust", action="store_true", help="SMC without its switching term (k = 0)")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--draw", type=int, default=None, help="draw index (with --from: the row to replay)")
    ap.add_argument("--float64", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="change any setting of the flight (YAML value), e.g. --set sim.duration=5")
    ap.add_argument("--from", dest="from_dir", metavar="DIR", help="replay a row of this results folder")
    ap.add_argument("--cell", help="with --from: the row's cell_id")
    ap.add_argument("--out", default=None, help="output folder (default results/simulate/...)")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--json", action="store_true", help="print a JSON summary instead of text")


class UsageError(ValueError):
    """A wrong combination of options (exit status 2)."""


def run_args(a, set_pairs: dict | None = None) -> dict:
    """Run ``omnijax simulate`` for parsed options; returns the JSON summary (printed by the CLI)."""
    replay_opts = [o for o, v in (("--config", a.config), ("--controller", a.controller), ("--maneuver", a.maneuver),
                                  ("--duration", a.duration), ("--dt", a.dt), ("--control-dt", a.control_dt),
                                  ("--eval-start", a.eval_start), ("--perturbation", a.perturbation),
                                  ("--param", a.param), ("--gain", a.gain), ("--kappa", a.kappa),
                                  ("--seed", a.seed), ("--float64", a.float64), ("--no-robust", a.no_robust)) if v]
    if a.from_dir:
        if a.cell is None or a.draw is None:
            raise UsageError("--from needs --cell ID and --draw N (the row to replay)")
        if replay_opts:
            raise UsageError(f"{', '.join(replay_opts)}: not with --from (the row fixes the flight); use --set to "
                             "change it")
        rep = replay(a.from_dir, a.cell, a.draw, set_pairs)
        res, cell = rep.result, rep.cell
        shown = [str(v) for k, v in (cell.get("labels") or {}).items() if k != "cell_id"]
        title = f"{a.cell} draw {a.draw}: {', '.join(shown)}"
        out = Path(a.out or Path(a.from_dir) / "_replay" / f"{a.cell}-{a.draw:05d}")
    else:
        if a.cell is not None:
            raise UsageError("--cell is for --from DIR (a replay)")
        given = dict(config=a.config, controller=a.controller, maneuver=a.maneuver, duration=a.duration, dt=a.dt,
                     control_dt=a.control_dt, eval_start=a.eval_start, kappa=a.kappa, seed=a.seed)
        view = cell_view(**{k: v for k, v in given.items() if v is not None},
                         params=dict(_key_value(p, "--param") for p in a.param),
                         gains=dict(_key_value(g, "--gain") for g in a.gain),
                         perturbations_spec=[perturbation_arg(p) for p in a.perturbation],
                         dtype="float64" if a.float64 else D.DTYPE)
        from .api import apply_overrides

        cell = check_view(apply_overrides(view, set_pairs or {}))
        res = fly(cell, a.draw or 0, robust=not a.no_robust)
        rep = None
        title = f"{cell['config']}, {cell['controller']}, {cell['labels']['maneuver']}"
        out = Path(a.out or f"results/simulate/{cell['config']}-{cell['controller']}-{cell['labels']['maneuver']}")
    out = out.resolve()
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    write_timeseries(res, out / "timeseries.parquet")
    paths = [] if a.no_figures else figures(res, out, title)
    info = {"ok": True, "command": "simulate", "folder": str(out), "timeseries": str(out / "timeseries.parquet"),
            "figures": [str(p) for p in paths], "metrics": res.metrics, "sampled": res.sampled,
            "cell": {k: v for k, v in cell.items() if k != "labels"}, "labels": cell.get("labels")}
    if rep is not None:
        info.update(replay={"from": str(Path(a.from_dir).resolve()), "cell_id": a.cell, "draw": a.draw,
                            "max_rel_diff": rep.max_rel_diff, "exact_shape": rep.exact, "note": rep.note,
                            "row": {k: _jsonable(v) for k, v in rep.row.items()}})
    from .sweep import io

    io.write_json(out / "metrics.json", _clean(info))
    info["text"] = _text(info, res, title)
    return info


def _jsonable(v):
    if isinstance(v, (np.generic,)):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v if isinstance(v, (int, float, str, bool, type(None))) else str(v)


def _clean(obj):
    """NaN and inf as null, numpy scalars as Python numbers (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return _jsonable(obj)


def _text(info, res, title) -> str:
    lines = [title, summary(res.metrics)]
    rep = info.get("replay")
    if rep:
        d = rep["max_rel_diff"]
        lines.append(f"replay of {rep['cell_id']} draw {rep['draw']}: largest relative difference from the row "
                     + ("-" if d is None or math.isnan(d) else f"{d:.2g}")
                     + (f" ({rep['note']})" if rep["note"] else ""))
    lines.append(f"wrote {info['timeseries']}" + "".join(f", {p}" for p in info["figures"]))
    return "\n".join(lines)
