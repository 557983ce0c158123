"""MuJoCo check of the propellers' full gyroscopic reaction (issue "physics fidelity", item 8).

The same SMC flies maneuver 3 on

(a) MuJoCo with spinning propellers (inertia J_r about their axes) and moving servo hinges,
    the joints following the actuator lag exactly (``mujoco_model.SpinningRotorPlant``):
    MuJoCo's multibody dynamics produces the reaction of the rotors on the body;
(b) omnijax's plant, ``plant.accelerations(cfg, p, x, u, u_dot=u_dot)``, with the lag's exact
    solution u(s), u'(s) evaluated at the RK4 stage times s = 0, h/2, h/2, h.

Both: the controller every ``dt`` = 1 ms, command u_c held over the period, a first-order lag
of time constant ``tau`` (default 20 ms) on every channel (BLDC speeds and servo angles), the
actuator output starting at the first command, the body on the reference of t = 0 (pose and velocity),
RK4 with ``substeps`` steps per control period, float64. ``gyro`` selects omnijax's term:
'full' = -(omega_B x h + dh/dt), 'no_dh' = -omega_B x h only (u_dot = 0), 'off' = none.

    python -m omnijax.verify.compare --gyroscopic --config all --duration 10
"""
from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import compiled, configs, precision
from ..params import Params, default_params
from . import mujoco_model, scenario

TAU = 0.02  # s, lag of the servos and of the BLDCs in this check
GYRO_MODES = ("full", "no_dh", "off")
# Tolerance of the comparison (``tolerance_study``; 10 s of maneuver 3, robust SMC, 20 ms lags):
# at the 1 ms step each engine differs from its own 0.25 ms run by <= 3.4e-11 m and 9.7e-9 deg
# (MuJoCo) and 9.8e-12 m and 3.1e-9 deg (omnijax); their difference at 1 ms (<= 2.9e-11 m,
# 1.3e-8 deg) drops to <= 6e-12 m, 1.6e-10 deg at 0.25 ms, so it is integration error. Tolerance:
# 10x the sum of both engines' step errors, worst configuration, rounded up to a power of ten.
# Leaving dh/dt out gives >= 5.4e-6 m and 0.057 deg (Tilt), 1.1e-4 m and 0.43 deg (Hedral).
POS_TOL = 1e-9  # m
ATT_TOL = 1e-6  # deg
ROBUST = True  # SMC with its robust term k = k_base; with k = 0 Hedral's attitude drifts by 40 deg in 10 s


class GyroRun(NamedTuple):
    t: np.ndarray  # (N+1,) s, control instants
    x: np.ndarray  # (N+1, 12)
    u_cmd: np.ndarray  # (N+1, nu) command over [t_k, t_k+1) (last row repeated)
    y: np.ndarray  # (N+1, nu) actuator output at t_k


class GyroComparison(NamedTuple):
    config: str
    gyro: str
    max_pos_m: float
    max_att_deg: float
    seconds: dict


def _initial(cfg, params, robust):
    """(x0, y0): on the reference (pose and velocity) of t = 0, as omnijax's rollout; the
    actuator outputs at the first command (so their rates start at zero)."""
    ref_fn = scenario.reference_fn()
    x0 = scenario.initial_state(ref_fn)
    ctrl = scenario.controller(cfg, params, robust)
    _, u0 = ctrl.step(ctrl.init(), jnp.asarray(x0), ref_fn(0.0))
    return x0, np.asarray(u0, dtype=np.float64)


@precision.float64
def run_mujoco(cfg_name, params=None, duration=10.0, dt=1e-3, tau=TAU, substeps=1, robust=ROBUST,
               spin="absolute", transverse_inertia=1e-14) -> GyroRun:
    """(a): the SMC on ``SpinningRotorPlant`` (MuJoCo timestep dt / substeps)."""
    params = default_params(jnp.float64) if params is None else params
    cfg = configs.get_config(cfg_name)
    ref_fn = scenario.reference_fn()
    ctrl = scenario.controller(cfg, params, robust)
    mp = mujoco_model.SpinningRotorPlant.create(cfg.name, params, timestep=dt / substeps, spin=spin,
                                                transverse_inertia=transverse_inertia)
    policy = jax.jit(lambda c, x, t: ctrl.step(c, x, ref_fn(t)))
    n = int(round(duration / dt))
    x0, y0 = _initial(cfg, params, robust)
    mp.set_state(x0, y0)
    cstate = ctrl.init()
    xs, us, ys = np.empty((n + 1, 12)), np.empty((n + 1, cfg.nu)), np.empty((n + 1, cfg.nu))
    x = x0
    for k in range(n):
        xs[k], ys[k] = x, mp.y
        cstate, u = policy(cstate, jnp.asarray(x), k * dt)
        u = np.asarray(u, dtype=np.float64)
        if not np.all(np.isfinite(u)):
            raise FloatingPointError(f"non-finite control at t = {k * dt:.3f} s on the MuJoCo model")
        us[k] = u
        mp.step(u, tau, substeps)
        x = mp.get_state(near=x)
    xs[n], ys[n], us[n] = x, mp.y, us[n - 1]
    return GyroRun(np.arange(n + 1) * dt, xs, us, ys)


@precision.float64
def omnijax_period(cfg, params, dt=1e-3, tau=TAU, substeps=1, gyro="full"):
    """(x, u_c, y0) -> (x1, y1): one control period on ``plant.accelerations``, command u_c held,
    the lag's exact output u(s) and rate u'(s) at the RK4 stage times of ``substeps`` steps."""
    from .. import plant

    if gyro not in GYRO_MODES:
        raise ValueError(f"gyro must be one of {GYRO_MODES}, got {gyro!r}")
    h = dt / substeps
    tau_v = jnp.broadcast_to(jnp.asarray(tau, dtype=jnp.float64), (cfg.nu,))

    def lag(uc, y0, s):
        ex = jnp.exp(-s / tau_v)
        return uc + (y0 - uc) * ex, (uc - y0) / tau_v * ex

    def f(x, uc, y0, s, w):
        y, yd = lag(uc, y0, s)
        ud = None if gyro == "off" else w * yd  # w = 1 (full) or 0 (no_dh: u_dot = 0 exactly)
        return jnp.concatenate([x[6:12], plant.accelerations(cfg, params, x, y, u_dot=ud)])

    def period(x, uc, y0, w=None):
        w = jnp.asarray(0.0 if gyro == "no_dh" else 1.0) if w is None else w

        def sub(x, j):
            s = j * h
            k1 = f(x, uc, y0, s, w)
            k2 = f(x + 0.5 * h * k1, uc, y0, s + 0.5 * h, w)
            k3 = f(x + 0.5 * h * k2, uc, y0, s + 0.5 * h, w)
            k4 = f(x + h * k3, uc, y0, s + h, w)
            return x + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4), None

        x1, _ = jax.lax.scan(sub, x, jnp.arange(substeps, dtype=jnp.float64))
        return x1, lag(uc, y0, dt)[0]

    return period


def _build_runner(cfg_name, n, dt, tau, substeps, robust, with_gyro, params=None):
    """Jitted closed loop of n control periods; the gyroscopic weight w is an argument, so
    'full' (w = 1) and 'no_dh' (w = 0, u_dot = 0 exactly) share one compilation."""
    params = default_params(jnp.float64) if params is None else params
    cfg = configs.get_config(cfg_name)
    ref_fn = scenario.reference_fn()
    ctrl = scenario.controller(cfg, params, robust)
    period = omnijax_period(cfg, params, dt, jnp.asarray(tau), substeps, "full" if with_gyro else "off")

    def body(carry, k):
        cstate, x, y0, w = carry
        cstate, uc = ctrl.step(cstate, x, ref_fn(k * dt))
        x1, y1 = period(x, uc, y0, w)
        return (cstate, x1, y1, w), (x, uc, y0)

    x0, y0 = _initial(cfg, params, robust)
    run = jax.jit(lambda c, x, y, w: jax.lax.scan(body, (c, x, y, w), jnp.arange(n)))
    return run, ctrl, x0, y0


_cached_runner = compiled.cached(_build_runner)  # default parameters only


@precision.float64
def run_omnijax(cfg_name, params=None, duration=10.0, dt=1e-3, tau=TAU, substeps=1, robust=ROBUST,
                gyro="full") -> GyroRun:
    """(b): the SMC on ``plant.accelerations`` with the lag solved exactly at the RK4 stages."""
    if gyro not in GYRO_MODES:
        raise ValueError(f"gyro must be one of {GYRO_MODES}, got {gyro!r}")
    cfg = configs.get_config(cfg_name)
    n = int(round(duration / dt))
    tau_key = tuple(np.broadcast_to(np.asarray(tau, dtype=np.float64), (cfg.nu,)).tolist())
    key = (cfg.name, n, float(dt), tau_key, int(substeps), bool(robust), gyro != "off")
    run, ctrl, x0, y0 = _cached_runner(*key) if params is None else _build_runner(*key, params)
    w = jnp.asarray(0.0 if gyro == "no_dh" else 1.0)
    (_, xn, yn, _), (xs, us, ys) = run(ctrl.init(), jnp.asarray(x0), jnp.asarray(y0), w)
    def cat(a, b):
        return np.concatenate([np.asarray(a), np.asarray(b)[None]])

    return GyroRun(np.arange(n + 1) * dt, cat(xs, xn), cat(us, np.asarray(us)[-1]), cat(ys, yn))


@precision.float64
def open_loop(cfg_name, params, x0, y0, commands, dt=1e-3, tau=TAU, substeps=1, gyro="full", engine="omnijax"):
    """States (N+1, 12) under a given command sequence (N, nu), each held for dt, from actuator
    output y0: on omnijax's plant, or on MuJoCo (``engine='mujoco'``, spinning rotors)."""
    cfg = configs.get_config(cfg_name)
    commands = np.asarray(commands, dtype=np.float64)
    if engine == "mujoco":
        mp = mujoco_model.SpinningRotorPlant.create(cfg.name, params, timestep=dt / substeps)
        mp.set_state(x0, y0)
        xs = [np.asarray(x0, dtype=np.float64)]
        for uc in commands:
            mp.step(uc, tau, substeps)
            xs.append(mp.get_state(near=xs[-1]))
        return np.stack(xs)
    if gyro not in GYRO_MODES:
        raise ValueError(f"gyro must be one of {GYRO_MODES}, got {gyro!r}")
    pkey = tuple((k, tuple(np.ravel(np.asarray(v)).tolist())) for k, v in params._asdict().items())
    key = (cfg.name, pkey, float(dt), float(tau), int(substeps), gyro != "off")
    run = _open_loop_runner(*key)
    xs = run(jnp.asarray(x0), jnp.asarray(y0), jnp.asarray(commands), jnp.asarray(0.0 if gyro == "no_dh" else 1.0))
    return np.concatenate([np.asarray(x0, dtype=np.float64)[None], np.asarray(xs)])


@compiled.cached
def _open_loop_runner(cfg_name, pkey, dt, tau, substeps, with_gyro):
    """Compiled open-loop run, by (config, parameter values, dt, tau, substeps, gyro)."""
    params = Params(**{k: jnp.asarray(v[0] if len(v) == 1 else v, jnp.float64) for k, v in pkey})  # as given
    period = omnijax_period(configs.get_config(cfg_name), params, dt, tau, substeps, "full" if with_gyro else "off")

    def run(x0, y0, commands, w):
        def body(carry, uc):
            x1, y1 = period(carry[0], uc, carry[1], w)
            return (x1, y1), x1

        return jax.lax.scan(body, (x0, y0), commands)[1]

    return jax.jit(run)


def differences(a: GyroRun, b: GyroRun):
    """(max position difference (m), max attitude difference (deg)) over the run."""
    dp = np.linalg.norm(a.x[:, 0:3] - b.x[:, 0:3], axis=1).max()
    do = np.degrees(np.abs(a.x[:, 3:6] - b.x[:, 3:6])).max()
    return float(dp), float(do)


@precision.float64
def compare(cfg_name="hedral", duration=10.0, dt=1e-3, tau=TAU, robust=ROBUST, gyros=("full", "no_dh"),
            substeps=1, mujoco_run=None, **mj_kw):
    """MuJoCo (spinning rotors) vs omnijax for each ``gyros`` mode: {mode: GyroComparison}."""
    cfg = configs.get_config(cfg_name)
    t0 = time.perf_counter()
    mj = run_mujoco(cfg.name, None, duration, dt, tau, substeps, robust, **mj_kw) if mujoco_run is None else mujoco_run
    t_mj = time.perf_counter() - t0
    out = {}
    for g in gyros:
        t1 = time.perf_counter()
        oj = run_omnijax(cfg.name, None, duration, dt, tau, substeps, robust, g)
        dp, do = differences(mj, oj)
        out[g] = GyroComparison(cfg.name, g, dp, do, {"mujoco": t_mj, "omnijax": time.perf_counter() - t1})
    return out


@precision.float64
def tolerance_study(cfg_name="hedral", duration=10.0, dt=1e-3, tau=TAU, robust=ROBUST, fine=4):
    """Discretisation error of each engine at the check's step (1 ms against dt / fine), and the
    engines' difference at both steps: a physics mismatch would not shrink with the step."""
    runs = {}
    for s in (1, fine):
        runs[("mujoco", s)] = run_mujoco(cfg_name, None, duration, dt, tau, s, robust)
        runs[("omnijax", s)] = run_omnijax(cfg_name, None, duration, dt, tau, s, robust, "full")
    return {
        "mujoco_step_error": differences(runs[("mujoco", 1)], runs[("mujoco", fine)]),
        "omnijax_step_error": differences(runs[("omnijax", 1)], runs[("omnijax", fine)]),
        "engines_at_dt": differences(runs[("mujoco", 1)], runs[("omnijax", 1)]),
        "engines_at_dt_fine": differences(runs[("mujoco", fine)], runs[("omnijax", fine)]),
    }


def print_table(rows, pos_tol=POS_TOL, att_tol=ATT_TOL, file=None):
    """rows: {config: {mode: GyroComparison}}; returns True if every 'full' row passes."""
    ok = True
    head = ("| config | omnijax gyroscopic term | max position difference (m) | max attitude difference (deg) | "
            f"within {pos_tol:g} m / {att_tol:g} deg |")
    lines = [head, "|---|---|---|---|---|"]
    label = {"full": "-(w x h + dh/dt)", "no_dh": "-w x h only", "off": "none"}
    for name, res in rows.items():
        for g, c in res.items():
            within = c.max_pos_m <= pos_tol and c.max_att_deg <= att_tol
            if g == "full":
                ok &= within
            verdict = "yes" if within else "no"
            lines.append(f"| {name} | {label[g]} | {c.max_pos_m:.3e} | {c.max_att_deg:.3e} | {verdict} |")
    print("\n".join(lines), file=file)
    return ok
