"""Plain NumPy reference of the closed loop: Hedral + SMC, maneuver 3, RK4, one draw.

Written "as a user would first write it": one drone, a Python loop over time steps,
small matrices through ``np.linalg``. It is an independent implementation from the
paper (``shared/paper/omniorientational-drones.tex``) and ``shared/NOTES.md``; it
imports nothing from ``omnijax``, so it can serve as a cross-check and a baseline.

Equation names below refer to the paper's labels:
  (R0)             R_O = Rx(phi) Ry(theta) Rz(psi), inertial -> body (passive)
  (positioneq)     p_ddot = R_O^T sum R_n^T [0,0,f_n]/m + [0,0,-g]
  (omegaxyz)       omega_B = W(o) o_dot
  (orient dyn)     o_ddot = W^-1 ( J^-1 (M_B - omega x J omega) - W_dot o_dot )
  (moment tot), (tau tot)  M_B = sum r_n x f_n + sum -/+ tau_n axis_n (R_n^T, NOTES point 1)
  (affinev)        v = [w_i^2 sin b_i, w_i^2 cos b_i]
  (affine)         x_ddot = b(x) + G(x) v,  G = T G_b,  T = blkdiag(R_O^T/m, W^-1 J^-1)
  (main-control-eq) w = xdd_d + lambda (xd_d - xd) - b - k tanh(sigma s)
  (psudo1)         v = G^T (G G^T)^-1 w
  (ucomp)          beta_i = atan2(v_i, v_{i+4}),  omega_i = (v_i^2 + v_{i+4}^2)^(1/4)

Run ``python benchmarks/numpy_reference.py`` to time steps/s (one core).
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

# Parameters ("Parameter values for simulations").
G_ACC, MASS, L_ARM, ECC = 9.81, 1.0, 0.3, 0.05
J_DIAG = (10e-3, 10e-3, 17e-3)
K_F, K_M = 6e-6, 4e-7
OMEGA_MAX = 1500.0  # rad/s, rotor speed clamp
# SMC gains, order (X, Y, Z, phi, theta, psi).
LAMBDA = (2.0, 2.0, 2.0, 4.0, 4.0, 4.0)
K_GAIN = (1.0, 1.0, 1.0, 2.0, 2.0, 2.0)
SIGMA = (10.0,) * 6

ARMS = np.array([[L_ARM, 0, ECC], [-L_ARM, 0, ECC], [0, -L_ARM, ECC], [0, L_ARM, ECC]])
DRAG_SIGN = np.array([-1.0, 1.0, -1.0, 1.0])  # (tau tot): -tau1, +tau2, -tau3, +tau4


def _mat(rows, like):
    """Small matrix in the dtype of ``like`` (keeps float32 runs in float32)."""
    return np.array(rows, dtype=np.result_type(like))


def rx(a):
    c, s = np.cos(a), np.sin(a)
    return _mat([[1, 0, 0], [0, c, s], [0, -s, c]], a)


def ry(a):
    c, s = np.cos(a), np.sin(a)
    return _mat([[c, 0, -s], [0, 1, 0], [s, 0, c]], a)


def rz(a):
    c, s = np.cos(a), np.sin(a)
    return _mat([[c, s, 0], [-s, c, 0], [0, 0, 1]], a)


def rotor_axes(beta):
    """Hedral thrust axes in body coordinates, R_n^T e_z with R_1=R_2=Ry, R_3=R_4=Rx."""
    rots = (ry, ry, rx, rx)
    return np.stack([rots[n](beta[n]).T[:, 2] for n in range(4)])


def body_wrench(omega, beta):
    """Body force and moment from rotor speeds and hedral angles ((f tot), (moment tot), (tau tot))."""
    dt = np.result_type(omega)
    axes = rotor_axes(beta)
    w2 = omega**2
    forces = (K_F * w2)[:, None] * axes
    torques = (DRAG_SIGN.astype(dt) * K_M * w2)[:, None] * axes
    return forces.sum(0), np.cross(ARMS.astype(dt), forces).sum(0) + torques.sum(0)


def hedral_gb():
    """Constant G_b (6x8) with wrench_B = G_b v, derived from the wrench.

    axis_n(beta) = sin(beta) axis_n(90 deg) + cos(beta) axis_n(0), so the column for
    v_n = w^2 sin b_n is the wrench per unit w^2 of axis_n(90 deg), and the column for
    v_{n+4} = w^2 cos b_n that of axis_n(0). Equals the paper's printed Hedral G_b.
    """
    gb = np.zeros((6, 8))
    for col, beta in ((0, np.pi / 2), (4, 0.0)):
        axes = rotor_axes(np.full(4, beta))
        for n in range(4):
            f = K_F * axes[n]
            gb[:3, col + n] = f
            gb[3:, col + n] = np.cross(ARMS[n], f) + DRAG_SIGN[n] * K_M * axes[n]
    return np.round(gb, 15)  # drop cos(pi/2) residue ~1e-22


def euler_w(o):
    """W(o) with omega_B = W o_dot, (omegaxyz)."""
    ph, th = o[0], o[1]
    return _mat([[1, 0, -np.sin(th)],
                     [0, np.cos(ph), np.sin(ph) * np.cos(th)],
                     [0, -np.sin(ph), np.cos(ph) * np.cos(th)]], o)


def euler_w_dot(o, od):
    """dW/dt for (orient dyn)."""
    ph, th = o[0], o[1]
    phd, thd = od[0], od[1]
    sph, cph, sth, cth = np.sin(ph), np.cos(ph), np.sin(th), np.cos(th)
    return _mat([[0, 0, -cth * thd],
                     [0, -sph * phd, cph * cth * phd - sph * sth * thd],
                     [0, -cph * phd, -sph * cth * phd - cph * sth * thd]], o)


def rot_o(o):
    """R_O = Rx(phi) Ry(theta) Rz(psi), (R0)."""
    return rx(o[0]) @ ry(o[1]) @ rz(o[2])


def plant_rhs(x, u, J):
    """x_dot for x = [p, o, p_dot, o_dot], u = [omega_1..4, beta_1..4]; (positioneq), (orient dyn)."""
    o, pd, od = x[3:6], x[6:9], x[9:12]
    f_b, m_b = body_wrench(u[:4], u[4:])
    W = euler_w(o)
    om = W @ od
    p_dd = rot_o(o).T @ f_b / MASS + np.array([0, 0, -G_ACC], dtype=x.dtype)
    o_dd = np.linalg.solve(W, (m_b - np.cross(om, J * om)) / J - euler_w_dot(o, od) @ od)
    return np.concatenate([pd, od, p_dd, o_dd])


def affine_terms(x, gb, J):
    """b(x) (6) and G(x) = T G_b (6x8) of (affine), T = blkdiag(R_O^T/m, W^-1 J^-1)."""
    o, od = x[3:6], x[9:12]
    W = euler_w(o)
    om = W @ od
    Winv = np.linalg.inv(W)
    b = np.concatenate([np.array([0, 0, -G_ACC], dtype=x.dtype),
                        Winv @ (-np.cross(om, J * om) / J - euler_w_dot(o, od) @ od)])
    T = np.zeros((6, 6), dtype=x.dtype)
    T[:3, :3] = rot_o(o).T / MASS
    T[3:, 3:] = Winv / J  # W^-1 J^-1 for diagonal J (column scaling)
    return b, T @ gb


def maneuver3(t):
    """Maneuver 3: X=Y=Z=sin(0.4t), phi=theta=psi=20 deg sin(0.3t); (xd, xd_dot, xd_ddot)."""
    a = np.deg2rad(20.0)
    s4, c4, s3, c3 = np.sin(0.4 * t), np.cos(0.4 * t), np.sin(0.3 * t), np.cos(0.3 * t)
    xd = np.array([s4] * 3 + [a * s3] * 3)
    xdd = np.array([0.4 * c4] * 3 + [0.3 * a * c3] * 3)
    xddd = np.array([-0.16 * s4] * 3 + [-0.09 * a * s3] * 3)
    return xd, xdd, xddd


def smc(t, x, gb, J, gains):
    """Sliding mode controller + min-norm allocation; (main-control-eq), (psudo1), (ucomp)."""
    lam, k, sig = gains
    ref, ref_d, ref_dd = (r.astype(x.dtype) for r in maneuver3(t))
    e, e_d = x[:6] - ref, x[6:] - ref_d
    s = e_d + lam * e
    b, G = affine_terms(x, gb, J)
    w = ref_dd + lam * (ref_d - x[6:]) - b - k * np.tanh(sig * s)
    v = G.T @ np.linalg.solve(G @ G.T, w)
    beta = np.arctan2(v[:4], v[4:])
    omega = np.clip((v[:4] ** 2 + v[4:] ** 2) ** 0.25, 0.0, OMEGA_MAX)
    return np.concatenate([omega, beta])


def rk4_step(x, u, dt, J):
    """Classic RK4 over one step with u held (zero-order hold)."""
    k1 = plant_rhs(x, u, J)
    k2 = plant_rhs(x + 0.5 * dt * k1, u, J)
    k3 = plant_rhs(x + 0.5 * dt * k2, u, J)
    k4 = plant_rhs(x + dt * k3, u, J)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def simulate(duration, dt=1e-3, dtype=np.float64):
    """Closed loop Hedral/SMC/maneuver 3 from the reference pose at t=0, at rest.

    Returns dict(t: (N+1,), x: (N+1, 12), u: (N, 8)); u[k] = [omega_1..4, beta_1..4] applied
    over [t_k, t_k+dt), computed from x[k] and the reference at t_k.
    """
    n = int(round(duration / dt))
    J = np.array(J_DIAG, dtype=dtype)
    gb = hedral_gb().astype(dtype)
    gains = tuple(np.array(g, dtype=dtype) for g in (LAMBDA, K_GAIN, SIGMA))
    dt_ = dtype(dt)
    xs = np.zeros((n + 1, 12), dtype=dtype)
    us = np.zeros((n, 8), dtype=dtype)
    xs[0, :6] = maneuver3(0.0)[0]
    for i in range(n):
        us[i] = smc(dtype(i * dt), xs[i], gb, J, gains)
        xs[i + 1] = rk4_step(xs[i], us[i], dt_, J)
    return dict(t=np.arange(n + 1, dtype=dtype) * dt_, x=xs, u=us)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    ap.add_argument("--json", help="write a result record to this file")
    a = ap.parse_args()
    simulate(0.01, dtype=np.dtype(a.dtype).type)  # warm-up
    t0 = time.perf_counter()
    out = simulate(a.duration, dtype=np.dtype(a.dtype).type)
    wall = time.perf_counter() - t0
    steps = len(out["u"])
    ref = np.stack([maneuver3(t)[0] for t in out["t"].astype(float)])
    rec = dict(impl="numpy_reference", dtype=a.dtype, duration_s=a.duration, steps=steps,
               wall_s=wall, steps_per_s=steps / wall, batch=1,
               final_pos_err_m=float(np.linalg.norm(out["x"][-1, :3] - ref[-1, :3])),
               max_pos_err_m=float(np.abs(out["x"][:, :3] - ref[:, :3]).max()),
               note="1 step = SMC + min-norm allocation + RK4 (4 plant evals), dt=1 ms")
    print(json.dumps(rec, indent=1))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rec, f, indent=1)


if __name__ == "__main__":
    main()
