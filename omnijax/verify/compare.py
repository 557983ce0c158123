"""Closed-loop comparison: the same SMC (robust term off, k = 0, as the paper's Simscape
check) flies maneuver 3 on the MuJoCo multibody model and on omnijax's own plant.

Both runs: initial state = reference pose and velocity at t = 0 (``scenario.INITIAL``, as omnijax's
rollout; 'rest' starts with zero velocity), the controller at
every 1 ms step, its output held over the step (zero-order hold), RK4 at 1 ms, float64.

    python -m omnijax.verify.compare --config hedral --duration 30 --out results/mujoco
    python -m omnijax.verify.compare --gyroscopic --config all      # spinning rotors, 10 s (omnijax.verify.gyroscopic)
"""
from __future__ import annotations

import argparse
import os
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import configs, precision
from ..params import default_params
from . import mujoco_model, scenario


class Run(NamedTuple):
    t: np.ndarray  # (N+1,) s
    x: np.ndarray  # (N+1, 12) states at t
    u: np.ndarray  # (N+1, nu) input applied over [t_k, t_k+1) (last row repeated)


class Comparison(NamedTuple):
    config: str
    mujoco: Run
    omnijax: Run
    ref: np.ndarray  # (N+1, 6) x_d(t)
    max_pos_m: float  # max_t |p_mj - p_oj|
    max_att_deg: float  # max_t max_i |o_mj,i - o_oj,i|, deg
    max_input_rel: float  # max_t max_i |u_mj - u_oj| / max|u_oj| per channel
    omnijax_source: str
    seconds: dict  # wall times


@precision.float64
def run_mujoco(cfg_name, params=None, duration=30.0, dt=1e-3, plant_params=None, **model_kw) -> Run:
    """The SMC (k = 0) flying maneuver 3 on the MuJoCo model. ``plant_params`` (default:
    ``params``) builds the MuJoCo model, so a deliberate model mismatch can be injected."""
    params = default_params(jnp.float64) if params is None else params
    plant_params = params if plant_params is None else plant_params
    cfg = configs.get_config(cfg_name)
    ref_fn = scenario.reference_fn()
    ctrl = scenario.controller(cfg, params, robust=False)
    plant = mujoco_model.MujocoPlant.create(cfg.name, plant_params, timestep=dt, **model_kw)

    @jax.jit
    def policy(cstate, x, t):
        return ctrl.step(cstate, x, ref_fn(t))

    n = int(round(duration / dt))
    x0 = scenario.initial_state(ref_fn)
    plant.set_state(x0)
    cstate = ctrl.init()
    xs = np.empty((n + 1, 12))
    us = np.empty((n + 1, cfg.nu))
    x = x0
    for k in range(n):
        xs[k] = x
        cstate, u = policy(cstate, jnp.asarray(x), k * dt)
        u = np.asarray(u, dtype=np.float64)
        if not np.all(np.isfinite(u)):
            raise FloatingPointError(f"non-finite control at t = {k * dt:.3f} s on the MuJoCo model")
        us[k] = u
        plant.step(u)
        x = plant.get_state(near=x)
    xs[n] = x
    us[n] = us[n - 1]
    return Run(np.arange(n + 1) * dt, xs, us)


@precision.float64
def run_omnijax_rollout(cfg_name, params=None, duration=30.0, dt=1e-3) -> Run:
    """Fallback omnijax side: the same controller on ``omnijax.plant`` with ``integrate.rk4_step``
    (u held over each step), in one lax.scan."""
    from .. import integrate, plant

    params = default_params(jnp.float64) if params is None else params
    cfg = configs.get_config(cfg_name)
    ref_fn = scenario.reference_fn()
    ctrl = scenario.controller(cfg, params, robust=False)
    n = int(round(duration / dt))

    def body(carry, k):
        cstate, x = carry
        cstate, u = ctrl.step(cstate, x, ref_fn(k * dt))
        x1 = integrate.rk4_step(lambda y: jnp.concatenate([y[6:12], plant.accelerations(cfg, params, y, u)]), x, dt)
        return (cstate, x1), (x, u)

    x0 = jnp.asarray(scenario.initial_state(ref_fn))
    (_, xn), (xs, us) = jax.jit(lambda c, x: jax.lax.scan(body, (c, x), jnp.arange(n)))(ctrl.init(), x0)
    xs = np.concatenate([np.asarray(xs), np.asarray(xn)[None]])
    us = np.asarray(us)
    us = np.concatenate([us, us[-1:]])
    return Run(np.arange(n + 1) * dt, xs, us)


@precision.float64
def run_omnijax(cfg_name, params=None, duration=30.0, dt=1e-3):
    """omnijax's own simulator (``omnijax.simulate.simulate``); falls back to
    ``run_omnijax_rollout`` when that module is not available. Returns (Run, source)."""
    try:
        from ..simulate import simulate
    except ImportError:
        return run_omnijax_rollout(cfg_name, params, duration, dt), "omnijax.plant + integrate.rk4_step (fallback)"
    kw = {} if params is None else {"params": params}
    res = simulate(cfg_name, "smc", "m3", duration=duration, dt=dt, control_dt=dt, robust=False,
                   dtype=jnp.float64, **kw)
    t, x, u = (np.asarray(a, dtype=np.float64) for a in (res.t, res.x, res.u))
    if len(u) == len(x) - 1:
        u = np.concatenate([u, u[-1:]])
    return Run(t, x, u), "omnijax.simulate.simulate"


def _align(a: Run, b: Run, dt):
    """Rows of a and b at common time instants (by k = round(t / dt))."""
    ka = np.rint(a.t / dt).astype(int)
    kb = np.rint(b.t / dt).astype(int)
    common, ia, ib = np.intersect1d(ka, kb, return_indices=True)
    if len(common) < 2:
        raise ValueError("the two runs share no time instants")
    return (Run(a.t[ia], a.x[ia], a.u[ia]), Run(b.t[ib], b.x[ib], b.u[ib]))


@precision.float64
def compare(cfg_name="hedral", duration=30.0, dt=1e-3, params=None, omnijax_side="auto", **model_kw) -> Comparison:
    cfg = configs.get_config(cfg_name)
    t0 = time.perf_counter()
    if omnijax_side == "rollout":
        oj, src = run_omnijax_rollout(cfg.name, params, duration, dt), "omnijax.plant + integrate.rk4_step"
    else:
        oj, src = run_omnijax(cfg.name, params, duration, dt)
    t1 = time.perf_counter()
    mj = run_mujoco(cfg.name, params, duration, dt, **model_kw)
    t2 = time.perf_counter()
    mj, oj = _align(mj, oj, dt)
    ref_fn = scenario.reference_fn()
    ref = np.stack([np.asarray(ref_fn(t)[0]) for t in mj.t[:: max(1, len(mj.t) // 3000)]])
    dpos = np.linalg.norm(mj.x[:, 0:3] - oj.x[:, 0:3], axis=1)
    datt = np.degrees(np.abs(mj.x[:, 3:6] - oj.x[:, 3:6])).max(axis=1)
    scale = np.maximum(np.abs(oj.u).max(axis=0), 1e-12)
    du = (np.abs(mj.u - oj.u) / scale).max()
    return Comparison(cfg.name, mj, oj, ref, float(dpos.max()), float(datt.max()), float(du), src,
                      {"omnijax": t1 - t0, "mujoco": t2 - t1})


def plot(c: Comparison, path: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mj, oj = c.mujoco, c.omnijax
    nu = mj.u.shape[1]
    n_r = mujoco_model.airframe(c.config).n_rotors
    fig, ax = plt.subplots(4, 3, figsize=(15, 13), constrained_layout=True)
    names = ["X (m)", "Y (m)", "Z (m)", "phi (deg)", "theta (deg)", "psi (deg)"]
    tref = mj.t[:: max(1, len(mj.t) // 3000)][: len(c.ref)]
    for i in range(6):
        a = ax[i // 3, i % 3]
        s = 1.0 if i < 3 else 180 / np.pi
        a.plot(tref, c.ref[:, i] * s, "k:", lw=1, label="reference")
        a.plot(oj.t, oj.x[:, i] * s, "C0", lw=2, label="omnijax plant")
        a.plot(mj.t, mj.x[:, i] * s, "C3--", lw=1.2, label="MuJoCo multibody")
        a.set_ylabel(names[i])
        a.grid(alpha=0.3)
    ax[0, 0].legend(fontsize=8)
    a = ax[2, 0]
    for n in range(n_r):
        a.plot(oj.t, oj.u[:, n], f"C{n}", lw=2, alpha=0.6)
        a.plot(mj.t, mj.u[:, n], f"C{n}--", lw=1)
    a.set_ylabel("omega_n (rad/s)  solid: omnijax, dashed: MuJoCo")
    for a, lo, angle in ((ax[2, 1], n_r, "beta_n"), (ax[2, 2], 2 * n_r, "gamma_n")):
        if lo >= nu:
            a.axis("off")
            continue
        for n in range(n_r):
            a.plot(oj.t, np.degrees(oj.u[:, lo + n]), f"C{n}", lw=2, alpha=0.6)
            a.plot(mj.t, np.degrees(mj.u[:, lo + n]), f"C{n}--", lw=1)
        a.set_ylabel(f"{angle} (deg)")
    for a in ax[2]:
        a.grid(alpha=0.3)
    ax[3, 0].semilogy(mj.t, np.linalg.norm(mj.x[:, 0:3] - oj.x[:, 0:3], axis=1) + 1e-16)
    ax[3, 0].axhline(0.01, color="r", ls=":", label="1 cm")
    ax[3, 0].set_ylabel("|p_MuJoCo - p_omnijax| (m)")
    ax[3, 0].legend(fontsize=8)
    ax[3, 1].semilogy(mj.t, np.degrees(np.abs(mj.x[:, 3:6] - oj.x[:, 3:6])) + 1e-16)
    ax[3, 1].axhline(0.5, color="r", ls=":")
    ax[3, 1].legend(["phi", "theta", "psi", "0.5 deg"], fontsize=8)
    ax[3, 1].set_ylabel("attitude difference (deg)")
    scale = np.maximum(np.abs(oj.u).max(axis=0), 1e-12)
    ax[3, 2].semilogy(mj.t, (np.abs(mj.u - oj.u) / scale).max(axis=1) + 1e-16)
    ax[3, 2].set_ylabel("max relative input difference")
    for a in ax[3]:
        a.set_xlabel("t (s)")
        a.grid(alpha=0.3, which="both")
    fig.suptitle(f"{c.config}: SMC (k = 0), maneuver 3, MuJoCo multibody vs omnijax plant — "
                 f"max |dp| = {c.max_pos_m:.2e} m, max |do| = {c.max_att_deg:.2e} deg")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


@precision.float64
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="hedral", help="hedral, tilt, tilt_hedral, hexarotor or all")
    ap.add_argument("--duration", type=float, default=None, help="s (default 30; --gyroscopic: 10)")
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--out", default="results/mujoco")
    ap.add_argument("--omnijax-side", default="auto", choices=("auto", "rollout"),
                    help="auto: omnijax.simulate (fallback: own rollout on omnijax.plant)")
    ap.add_argument("--pos-tol", type=float, default=None, help="m (default 0.01; --gyroscopic: 1e-9)")
    ap.add_argument("--att-tol", type=float, default=None, help="deg (default 0.5; --gyroscopic: 1e-6)")
    g = ap.add_argument_group("gyroscopic check (spinning rotors, moving servos, actuator lag)")
    g.add_argument("--gyroscopic", action="store_true",
                   help="MuJoCo with spinning propellers and moving servo hinges vs omnijax's plant with "
                        "-(omega x h + dh/dt), and with -omega x h only; prints a table (default duration 10 s)")
    g.add_argument("--tau", type=float, default=None, help="lag of servos and BLDCs, s (default 0.02)")
    g.add_argument("--k0", action="store_true", help="SMC with k = 0 instead of its robust gain")
    g.add_argument("--refine", action="store_true",
                   help="also the tolerance study: both engines at dt and dt/4 (about 5x longer)")
    a = ap.parse_args(argv)
    names = [n for n in configs.CONFIGS if configs.rank(configs.CONFIGS[n]) == 6] if a.config == "all" else [a.config]
    if a.gyroscopic:
        return _main_gyroscopic(a, names)
    a.duration = 30.0 if a.duration is None else a.duration
    a.pos_tol = 0.01 if a.pos_tol is None else a.pos_tol
    a.att_tol = 0.5 if a.att_tol is None else a.att_tol
    ok = True
    for name in names:
        c = compare(name, a.duration, a.dt, omnijax_side=a.omnijax_side)
        png = plot(c, os.path.join(a.out, f"{c.config}_m3.png"))
        np.savez_compressed(os.path.join(a.out, f"{c.config}_m3.npz"), t=c.mujoco.t, x_mujoco=c.mujoco.x,
                            u_mujoco=c.mujoco.u, x_omnijax=c.omnijax.x, u_omnijax=c.omnijax.u)
        passed = c.max_pos_m <= a.pos_tol and c.max_att_deg <= a.att_tol
        ok &= passed
        print(f"{c.config}: max position difference {c.max_pos_m:.3e} m, max attitude difference "
              f"{c.max_att_deg:.3e} deg, max relative input difference {c.max_input_rel:.3e} over "
              f"{a.duration:g} s [{'PASS' if passed else 'FAIL'}]; omnijax side: {c.omnijax_source} "
              f"({c.seconds['omnijax']:.1f} s), MuJoCo ({c.seconds['mujoco']:.1f} s); figure {png}")
    return 0 if ok else 1


def _main_gyroscopic(a, names) -> int:
    from . import gyroscopic

    duration = 10.0 if a.duration is None else a.duration
    pos_tol = gyroscopic.POS_TOL if a.pos_tol is None else a.pos_tol
    att_tol = gyroscopic.ATT_TOL if a.att_tol is None else a.att_tol
    tau = gyroscopic.TAU if a.tau is None else a.tau
    robust = not a.k0
    rows = {}
    for name in names:
        res = gyroscopic.compare(name, duration, a.dt, tau, robust, gyros=("full", "no_dh"))
        rows[res["full"].config] = res
        if a.refine:
            st = gyroscopic.tolerance_study(name, duration, a.dt, tau, robust)
            print(f"{name}: step error at dt = {a.dt:g} s vs dt/4: MuJoCo {st['mujoco_step_error'][0]:.2e} m "
                  f"{st['mujoco_step_error'][1]:.2e} deg, omnijax {st['omnijax_step_error'][0]:.2e} m "
                  f"{st['omnijax_step_error'][1]:.2e} deg; engines at dt/4: {st['engines_at_dt_fine'][0]:.2e} m "
                  f"{st['engines_at_dt_fine'][1]:.2e} deg")
    print(f"{duration:g} s of maneuver 3, SMC ({'robust gain' if robust else 'k = 0'}), lag tau = {tau * 1e3:g} ms "
          f"on servos and BLDCs, RK4 at {a.dt * 1e3:g} ms; MuJoCo: spinning rotors (J_r) and moving servos")
    ok = gyroscopic.print_table(rows, pos_tol, att_tol)
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
