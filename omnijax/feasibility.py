"""Where each airframe can hover: maps over attitude of hover feasibility within the actuator
bounds, the minimum power and the allocation's smallest singular value (issue 16, item 3).

    python -m omnijax.feasibility [--out results/reference] [--step 5] [--omega-max RAD_S] [--angle-max DEG]

A hover at attitude o = (phi, theta, psi) needs the body wrench w = [m g R_O e_z; 0] (eq.
positioneq with x'' = 0; R_O e_z does not depend on psi, so yaw 0 loses nothing, and (phi,
theta) over [-180, 180] x [-90, 90] deg covers every direction of gravity in body axes once,
with area element cos(theta)). At each attitude:
- the bound-aware allocation (``control.bounded.solve_newton``, float64, 30 steps) gives the
  v of least norm with G_b v = w inside the bounds, or, when there is none, the nearest one;
  **feasible** means the wrench it produces is within 1e-6 m g (force) and 1e-6 m g l (moment);
- **minimum power**: NPCF = 2 k_f |v| / (m g) of that v (eq. NPCF of a hover: |v| =
  sqrt(sum omega_n^4), the PCF integrand), 1 for a level hover with vertical rotors;
- **smallest singular value** of the allocation at that solution: of the 6 x nu Jacobian
  d wrench / d u = G_b dv/du, made dimensionless (rows by 1/(m g) for forces and 1/(m g l) for
  moments; columns by the level-hover speeds omega_h for the speeds and 1 rad for the angles).
  It is the wrench a unit actuator move can produce in the weakest direction: small values mean
  a wrench change needs a large actuator move (a rotor near zero speed loses the authority of
  its servo, two rotors near parallel lose a moment). Half-Tilt's G_b has rank 5, so its
  value is 0 everywhere and no hover is "feasible" in all six axes only where its residual
  happens to vanish.
The maps are an offline analysis: numpy's SVD and jax autodiff for dv/du are fine here.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from . import compiled, defaults as D

TOL = 1e-6  # feasibility: residual below TOL m g (force) and TOL m g l (moment)


@compiled.cached
def _map_fn(config, omega_max, angle_max_deg, steps):
    """jit(vmap) of one attitude -> (u, wrench residual, dimensionless Jacobian), float64."""
    import jax
    import jax.numpy as jnp

    from . import configs, frames, setup
    from .control import allocation, bounded
    from .params import default_params

    f = jnp.float64
    cfg = configs.get_config(config)
    p = default_params(f)
    lim = setup.default_limits(cfg, omega_max, angle_max_deg, f)
    Gb = configs.G_b(cfg, p)
    bm = bounded.make_model(Gb, allocation.pinv_rows(Gb, scale=p.k_f), p.k_f, lim)
    mg, mgl = p.m * p.g, p.m * p.g * p.l
    omega_h = configs.hover_command(cfg, p)[cfg.omega]  # the level-hover speeds

    def one(phi, theta):
        o = jnp.stack([phi, theta, jnp.zeros((), f)])
        w = jnp.concatenate([mg * (frames.R_O(o) @ jnp.array([0.0, 0.0, 1.0], f)), jnp.zeros(3, f)])
        v = bounded.solve_newton(cfg, bm, w / p.k_f, lim[0], lim[1], steps)
        u = jnp.clip(configs.inverse(cfg, v), lim[0], lim[1])
        r = configs.wrench(cfg, p, u) - w
        J = Gb @ jax.jacfwd(lambda uu: configs.forward(cfg, uu))(u)
        col = jnp.concatenate([omega_h, jnp.ones(cfg.n_servos, f)])
        row = jnp.concatenate([jnp.full(3, 1 / mg), jnp.full(3, 1 / mgl)])
        return u, r, row[:, None] * J * col[None, :], jnp.linalg.norm(configs.forward(cfg, u))

    return jax.jit(jax.vmap(one)), float(mg), float(mgl), float(p.k_f), configs.rank(cfg)


def hover_map(config, roll_deg, pitch_deg, omega_max=D.OMEGA_MAX, angle_max_deg=D.ANGLE_MAX_DEG, steps=30) -> dict:
    """Arrays (len(pitch_deg), len(roll_deg)): feasible, npcf, sigma_min, force_res (N),
    moment_res (N m), and u (..., nu) the allocated actuator values (float64, in ``precision.x64``)."""
    from . import precision

    P, R = np.meshgrid(np.radians(pitch_deg), np.radians(roll_deg), indexing="ij")
    with precision.x64():
        fn, mg, mgl, k_f, rank = _map_fn(str(config), float(omega_max), float(angle_max_deg), int(steps))
        u, r, J, vnorm = (np.asarray(a) for a in fn(R.ravel(), P.ravel()))
    fr, mr = np.linalg.norm(r[:, :3], axis=1), np.linalg.norm(r[:, 3:], axis=1)
    feasible = (fr < TOL * mg) & (mr < TOL * mgl)
    sig = np.linalg.svd(J, compute_uv=False)[:, 5] if rank == 6 else np.zeros(len(fr))
    npcf = 2.0 * k_f * vnorm / mg
    shape = P.shape
    return dict(feasible=feasible.reshape(shape), npcf=np.where(feasible, npcf, np.nan).reshape(shape),
                sigma_min=np.where(feasible, sig, np.nan).reshape(shape), force_res=fr.reshape(shape),
                moment_res=mr.reshape(shape), u=u.reshape(shape + (u.shape[-1],)))


def all_maps(step=5.0, omega_max=D.OMEGA_MAX, angle_max_deg=D.ANGLE_MAX_DEG, configs_=None) -> tuple:
    """(roll_deg, pitch_deg, {config: hover_map}); ``configs_`` None: every registered airframe,
    in registration order (the paper's four first)."""
    from . import configs

    roll = np.arange(-180.0, 180.0 + 1e-9, step)
    pitch = np.arange(-90.0, 90.0 + 1e-9, step)
    return roll, pitch, {c: hover_map(c, roll, pitch, omega_max, angle_max_deg)
                         for c in (configs.CONFIGS if configs_ is None else configs_)}


def pitch_flip_feasible(roll, feasible) -> bool:
    """Whether a 360 deg pitch flip at roll 0, yaw 0 stays feasible: theta in [-90, 90] deg at roll
    0 and, for the other half of the circle, at roll 180 deg (pitch 180 - theta at roll 0 is the
    attitude (180, theta, 180), whose hover wrench is that of roll 180, pitch theta)."""
    j0, j180 = int(np.argmin(np.abs(roll))), int(np.argmin(np.abs(np.abs(roll) - 180.0)))
    return bool(feasible[:, j0].all() and feasible[:, j180].all())


def feasible_area(pitch_deg, feasible) -> float:
    """Fraction of the sphere of gravity directions where hover is feasible (weights cos(theta);
    roll = +-180 deg is one column counted once)."""
    w = np.cos(np.radians(pitch_deg))[:, None] * np.ones(feasible.shape[1])
    w[:, -1] = 0.0 if feasible.shape[1] > 1 else w[:, -1]
    return float((w * feasible).sum() / w.sum())


def _table(cols, rows) -> list:
    """Lines of a GitHub-flavoured markdown table of strings."""
    return ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"] + \
        ["| " + " | ".join(r) + " |" for r in rows]


def markdown(roll, pitch, maps, omega_max, angle_max_deg, coarse=30.0) -> str:
    """A summary table per configuration and, per configuration, NPCF on a coarse grid."""
    lines = [(f"# Hover feasibility over attitude (yaw 0), omega <= {omega_max:g} rad/s, servo angles within "
              f"+-{angle_max_deg:g} deg"), "",
             ("Generated by `python -m omnijax.feasibility` (omnijax/feasibility.py: definitions). Feasible: the "
             "bound-aware allocation meets the hover wrench to 1e-6 m g. NPCF: minimum normalised power of the "
             "hover (1 = level hover, vertical rotors). sigma_min: smallest singular value of the dimensionless "
             "allocation Jacobian d wrench / d u at that solution. 360 deg pitch flip: every attitude of a "
             "flip about the pitch axis (roll 0 and roll 180 columns) is feasible; it needs `sim.attitude: so3` "
             "(docs/SO3.md)."), ""]
    rows = []
    for c, m in maps.items():
        ok = m["feasible"]
        npcf, sig = m["npcf"][ok], m["sigma_min"][ok]
        j0, i0 = int(np.argmin(np.abs(roll))), int(np.argmin(np.abs(pitch)))
        rows.append([c, f"{100 * feasible_area(pitch, ok):.1f} %",
                     f"{np.nanmin(npcf):.3f}" if npcf.size else "-", f"{np.nanmedian(npcf):.3f}" if npcf.size else "-",
                     f"{np.nanmax(npcf):.3f}" if npcf.size else "-",
                     f"{np.nanmedian(sig):.3g}" if sig.size else "-", f"{np.nanmin(sig):.3g}" if sig.size else "-",
                     "yes" if ok[i0, j0] else "no",
                     f"yes ({m['npcf'][-1, j0]:.3f})" if ok[-1, j0] else "no",
                     "yes" if pitch_flip_feasible(roll, ok) else "no"])
    lines += _table(["configuration", "feasible (of the sphere)", "NPCF min", "NPCF median", "NPCF max",
                     "sigma_min median", "sigma_min min", "level hover", "theta = 90 deg hover (NPCF)",
                     "360 deg pitch flip"], rows)
    r_c = np.arange(-180.0, 180.0 + 1e-9, coarse)
    p_c = np.arange(-90.0, 90.0 + 1e-9, coarse)
    for c, m in maps.items():
        lines += ["", f"## {c}: NPCF (- : not feasible), rows pitch (deg), columns roll (deg)", ""]
        body = []
        for pc in p_c:
            i = int(np.argmin(np.abs(pitch - pc)))
            cells = []
            for rc in r_c:
                j = int(np.argmin(np.abs(roll - rc)))
                cells.append(f"{m['npcf'][i, j]:.2f}" if m["feasible"][i, j] else "-")
            body.append([f"{pc:g}"] + cells)
        lines += _table(["pitch \\ roll"] + [f"{rc:g}" for rc in r_c], body)
    return "\n".join(lines) + "\n"


def figure(roll, pitch, maps, path, omega_max, angle_max_deg):
    """NPCF (top) and sigma_min (bottom) per configuration; grey: not feasible."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(maps)
    fig, ax = plt.subplots(2, n, figsize=(3.2 * n, 5.6), sharex=True, sharey=True, constrained_layout=True)
    ax = np.asarray(ax).reshape(2, n)
    ext = (roll[0], roll[-1], pitch[0], pitch[-1])
    cmap_p = plt.get_cmap("viridis").with_extremes(bad="0.8")
    cmap_s = plt.get_cmap("magma").with_extremes(bad="0.8")
    vmax = max(np.nanmax(m["npcf"]) if np.any(m["feasible"]) else 1.0 for m in maps.values())
    smax = max(np.nanmax(m["sigma_min"]) if np.any(m["feasible"]) else 1.0 for m in maps.values())
    for k, (c, m) in enumerate(maps.items()):
        im0 = ax[0, k].imshow(m["npcf"], origin="lower", extent=ext, aspect="auto", cmap=cmap_p, vmin=1.0,
                              vmax=min(vmax, 3.0))
        im1 = ax[1, k].imshow(m["sigma_min"], origin="lower", extent=ext, aspect="auto", cmap=cmap_s, vmin=0.0,
                              vmax=smax)
        ax[0, k].set_title(f"{c}: {100 * feasible_area(pitch, m['feasible']):.0f} % feasible", fontsize=9)
        for a in ax[:, k]:
            a.plot([10.0], [85.0], "r+", ms=8)
        ax[1, k].set_xlabel("roll (deg)")
    ax[0, 0].set_ylabel("pitch (deg)\nNPCF (min power)")
    ax[1, 0].set_ylabel("pitch (deg)\nsigma_min")
    fig.colorbar(im0, ax=ax[0, :], shrink=0.8, label="NPCF")
    fig.colorbar(im1, ax=ax[1, :], shrink=0.8, label="sigma_min")
    fig.suptitle(f"Hover within omega <= {omega_max:g} rad/s, angles +-{angle_max_deg:g} deg (yaw 0; grey: infeasible; "
                 f"+: (10, 85) deg)", fontsize=9)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m omnijax.feasibility", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/reference", help="folder for feasibility.png and feasibility.md")
    ap.add_argument("--step", type=float, default=5.0, help="grid step in roll and pitch, deg (default 5)")
    ap.add_argument("--omega-max", type=float, default=D.OMEGA_MAX,
                    help=f"rotor speed bound, rad/s (default {D.OMEGA_MAX:g})")
    ap.add_argument("--angle-max", type=float, default=D.ANGLE_MAX_DEG,
                    help=f"servo range +-, deg (default {D.ANGLE_MAX_DEG:g})")
    ap.add_argument("--name", default="feasibility", help="file stem (default feasibility)")
    a = ap.parse_args(argv)
    if not (0 < a.step <= 90 and math.isfinite(a.step)):
        ap.error(f"--step must lie in (0, 90] deg, got {a.step}")
    if not (a.omega_max > 0 and a.angle_max > 0):
        ap.error("--omega-max and --angle-max must be positive")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    roll, pitch, maps = all_maps(a.step, a.omega_max, a.angle_max)
    (out / f"{a.name}.md").write_text(markdown(roll, pitch, maps, a.omega_max, a.angle_max))
    figure(roll, pitch, maps, out / f"{a.name}.png", a.omega_max, a.angle_max)
    print(f"wrote {out / (a.name + '.md')} and {out / (a.name + '.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
