"""The full-orientation attitude option (``sim.attitude: so3``, issue 16): the quaternion's
algebra against the paper's rotation matrices and finite differences, the quaternion plant
against the Euler plant, maneuvers 1-4 against the Euler formulation, and the flights the
Euler angles cannot fly (the 360 deg pitch flip, the theta = 90 deg hover), with the
feasibility map saying which airframe and servo range can."""
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import attitude, configs, control, feasibility, frames, metrics, plant, quaternion, simulate, trajectories
from omnijax.control import pid, smc
from omnijax.integrate import rk4_step_inputs
from omnijax.params import default_params

RNG = np.random.default_rng(7)
ANGLES = RNG.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], size=(50, 3))


def _fly(config, controller, maneuver, att, **sim):
    cell = {"config": config, "controller": controller, "maneuver": maneuver,
            "sim": {"attitude": att, "dtype": "float64", "duration": 20.0, **sim.pop("sim", {})}, **sim}
    return simulate.fly(cell)


def test_quaternion_is_the_paper_rotation_and_its_kinematics():
    for o in ANGLES:
        q = quaternion.from_euler(jnp.asarray(o))
        np.testing.assert_allclose(quaternion.R_O(q), frames.R_O(jnp.asarray(o)), atol=1e-14)
        np.testing.assert_allclose(quaternion.to_euler(q), o, atol=1e-12)
        assert abs(float(jnp.sum(q * q)) - 1) < 1e-14
    # q' = q (x) [0, W(o) o'] / 2 against a central difference of q(o(t)) on a path through theta = 90 deg.
    o0, od = np.array([0.3, 1.2, -0.7]), np.array([0.4, 0.9, -1.1])
    h = 1e-6
    for t in (0.0, 0.4, 0.7):
        fd = (quaternion.from_euler(jnp.asarray(o0 + od * (t + h))) -
              quaternion.from_euler(jnp.asarray(o0 + od * (t - h)))) / (2 * h)
        o = jnp.asarray(o0 + od * t)
        np.testing.assert_allclose(quaternion.rate(quaternion.from_euler(o), frames.W(o) @ od), fd, atol=1e-9)


def test_rotation_error_and_its_rate_against_finite_differences():
    """e_R' = C e_w and d/dt (E omega_d) = w_r' (quaternion.RotationError), along an attitude
    path q(t) with body rate omega(t) and a reference path o_d(t) through theta = 90 deg."""
    def path(t):
        o = jnp.array([0.2 + 0.5 * t, 0.4 - 0.8 * t, 1.0 + 0.3 * t * t])
        od = jnp.array([0.5, -0.8, 0.6 * t])
        o_d = jnp.array([0.1 * t, 1.3 + 0.6 * t, -0.2 + 0.4 * t])
        return quaternion.from_euler(o), frames.W(o) @ od, o_d, jnp.array([0.1, 0.6, 0.4]), jnp.zeros(3)

    def err(t):
        return quaternion.rotation_error(*path(t))

    h = 1e-6
    for t in (0.0, 0.5):
        r = err(t)
        d_eR = (err(t + h).e_R - err(t - h).e_R) / (2 * h)
        d_wr = (err(t + h).w_r - err(t - h).w_r) / (2 * h)
        np.testing.assert_allclose(r.C @ r.e_w, d_eR, atol=1e-8)
        np.testing.assert_allclose(r.w_r_dot, d_wr, atol=1e-8)
        q, _, o_d, _, _ = path(t)
        angle = float(quaternion.angle(q, quaternion.from_euler(o_d)))
        assert abs(np.cos(angle) - (float(jnp.trace(r.E)) - 1) / 2) < 1e-12


def test_quaternion_plant_is_the_euler_plant():
    """The same smooth actuator history (rotors and servos oscillating, the full gyroscopic
    reaction) through both state derivatives for 2 s, RK4 at 2, 1 and 0.5 ms: the body turns by
    more than 1 rad and the two trajectories converge to each other at fourth order (each is
    RK4 on other coordinates, so they differ by truncation error only)."""
    cfg = configs.get_config("tilt_hedral")
    p = default_params(jnp.float64)
    Gb = configs.G_b(cfg, p)
    u_h = configs.hover_command(cfg, p)
    n, ns = cfg.n_rotors, cfg.n_servos

    def u_at(t):
        ph_r, ph_s = 3.0 * t + jnp.arange(n), 2.0 * t + jnp.arange(ns)
        return (u_h + jnp.concatenate([20.0 * jnp.sin(ph_r), 0.05 * jnp.sin(ph_s)]),
                jnp.concatenate([60.0 * jnp.cos(ph_r), 0.1 * jnp.cos(ph_s)]))

    z3, z6 = jnp.zeros(3), jnp.zeros(6)
    o0 = jnp.array([0.3, 0.2, -0.4])
    xe0 = jnp.concatenate([jnp.array([0.0, 0.0, 2.0]), o0, jnp.array([0.1, 0.0, 0.0]), jnp.array([0.5, -0.3, 0.2])])

    def fly(dt):
        def step(carry, k):
            xe, xq = carry
            acts = [plant.actuation(cfg, p, Gb, *u_at(k * dt + s)) for s in (0.0, 0.5 * dt, dt)]
            xe = rk4_step_inputs(lambda x, a: plant.state_derivative_actuated(p, x, a, z6, z3), xe, dt, *acts)
            xq = attitude.project("so3", rk4_step_inputs(lambda x, a: plant.state_derivative_so3(p, x, a, z6, z3),
                                                         xq, dt, *acts))
            return (xe, xq), None

        x0 = (xe0, attitude.initial_state("so3", xe0[0:6], xe0[6:12]))
        (xe, xq), _ = jax.lax.scan(step, x0, jnp.arange(round(2.0 / dt)))
        return xe, np.array([float(jnp.abs(xq[0:3] - xe[0:3]).max()),
                             float(quaternion.angle(xq[3:7], quaternion.from_euler(xe[3:6]))),
                             float(jnp.abs(xq[10:13] - frames.W(xe[3:6]) @ xe[9:12]).max())])

    runs = [fly(dt) for dt in (2e-3, 1e-3, 5e-4)]
    assert float(jnp.linalg.norm(runs[-1][0][3:6] - o0)) > 1.0  # it did turn
    d = np.array([r[1] for r in runs])
    assert np.all(d[:-1] / d[1:] > 12), d  # 16 for fourth order
    assert np.all(d[-1] < [1e-7, 1e-7, 2e-7]), d


def _euler_view(x, o_ref):
    """The Euler state of a quaternion state, angles taken nearest the reference (for the shim)."""
    o = quaternion.to_euler(x[3:7])
    o = o_ref + jnp.mod(o - o_ref + jnp.pi, 2 * jnp.pi) - jnp.pi
    return jnp.concatenate([x[0:3], o, x[7:10], frames.W_inv(o) @ x[10:13]])


def _euler_law(monkeypatch, mod, name):
    """Register controller ``name``: module ``mod``'s paper law fed the Euler angles of the quaternion state."""
    shim = types.SimpleNamespace(**{k: getattr(mod, k) for k in control.INTERFACE + ("POSITIVE", "SWITCHES")
                                    if hasattr(mod, k)})
    shim.wrench_so3 = lambda model, cs, x, ref, dt_c, sat=False: mod.wrench(model, cs, _euler_view(x, ref[0][3:6]),
                                                                              ref, dt_c, sat)
    monkeypatch.setitem(control.CONTROLLERS, name, shim)
    return name


def test_geometric_smc_law_holds_its_sliding_dynamics():
    """``smc.wrench_so3`` on the nominal model (no rotor momentum) makes s' = -k tanh(sigma s) for
    both surfaces, s_p = e_p' + lambda e_p and s_R = e_w + lambda e_R: the plant's derivative under
    that wrench, advanced by a central difference of the state and the reference, at random states
    with rotation errors up to 60 deg and rates up to 2 rad/s."""
    p = default_params(jnp.float64)
    g = control.make_gains("smc", {"lam": [1.5, 2, 2.5, 3, 4, 5], "k": [1, 2, 3, 4, 5, 6], "sigma": 3.0},
                           dtype=jnp.float64)
    model = control.ControlModel(p, None, g)
    traj = trajectories.Trajectory(*(jnp.asarray(a) for a in trajectories.get_maneuver("m4")))
    z3, z6 = jnp.zeros(3), jnp.zeros(6)

    def surfaces(x, t):
        xd, xd_dot, xd_ddot = trajectories.reference(traj, t)
        r = quaternion.rotation_error(x[3:7], x[10:13], xd[3:6], xd_dot[3:6], xd_ddot[3:6])
        return jnp.concatenate([(x[7:10] - xd_dot[0:3]) + g.lam[0:3] * (x[0:3] - xd[0:3]), r.e_w + g.lam[3:6] * r.e_R])

    h = 1e-5
    for _ in range(20):
        t = float(RNG.uniform(0, 30))
        xd = trajectories.reference(traj, t)[0]
        q = quaternion.multiply(quaternion.from_euler(xd[3:6]),
                                quaternion.from_euler(jnp.asarray(RNG.uniform(-0.6, 0.6, 3))))
        x = jnp.concatenate([xd[0:3] + RNG.normal(size=3) * 0.3, q, RNG.normal(size=3), RNG.normal(size=3) * 2])
        _, w = smc.wrench_so3(model, None, x, trajectories.reference(traj, t), 1e-3)
        xdot = plant.state_derivative_so3(p, x, (w, z3, z3), z6, z3)
        ds = (surfaces(x + h * xdot, t + h) - surfaces(x - h * xdot, t - h)) / (2 * h)
        np.testing.assert_allclose(ds, -g.k * jnp.tanh(g.sigma * surfaces(x, t)), atol=1e-6)


def test_so3_maneuvers_match_the_euler_formulation(monkeypatch):
    """Maneuvers 1-4, Hedral, float64, 20 s. (a) The paper's SMC flying the quaternion plant (on
    the Euler angles of its state) is the Euler formulation to 1e-9: the two plants are one
    physics. (b) The geometric SMC (``smc.wrench_so3``) against that same flight, both measured
    by the so3 attitude error (the rotation angle; the Euler runs measure |o - o_d|, which on
    the same trajectory of maneuver 3 reads 5 % lower): the rotation error vector is W(o)(o - o_d)
    to first order, so the two laws differ only by the rate at which W turns along the flight
    against the surface's slope, |o_d'| / lambda ~ 0.1 / 4: RMS attitude errors within 3 %;
    everything the reference drives agrees to round-off: positions to 1e-6 of the position
    error, NPCF to 1e-9."""
    paper_law = _euler_law(monkeypatch, smc, "smc_euler_view")
    for m in ("m1", "m2", "m3", "m4"):
        e = _fly("hedral", "smc", m, "euler")
        shim = _fly("hedral", paper_law, m, "so3")
        geo = _fly("hedral", "smc", m, "so3")
        assert e.metrics["status"] == shim.metrics["status"] == geo.metrics["status"] == 0, m
        o_shim, _ = shim.euler()
        np.testing.assert_allclose(shim.x[:, 0:3], e.x[:, 0:3], atol=1e-9, err_msg=m)
        np.testing.assert_allclose(o_shim, e.x[:, 3:6], atol=1e-9, err_msg=m)
        ms, mg = shim.metrics, geo.metrics
        assert np.abs(geo.x[:, 0:3] - e.x[:, 0:3]).max() <= 1e-6 * e.metrics["max_pos"] + 1e-12, m
        assert abs(mg["rms_pos"] - ms["rms_pos"]) <= 1e-6 * ms["rms_pos"] + 1e-14, m
        assert abs(mg["npcf"] - ms["npcf"]) < 1e-9, m
        if ms["rms_att_deg"] > 1e-9:  # m2 and m1 hold their attitude exactly
            assert abs(mg["rms_att_deg"] / ms["rms_att_deg"] - 1) < 0.03, (m, mg["rms_att_deg"], ms["rms_att_deg"])


def test_pid_so3_law_tracks_like_the_paper_one(monkeypatch):
    """The PID-based controller's SO(3) law on Tilt-Hedral, maneuvers 3 and 4, against the paper's
    law flying the same quaternion plant (same attitude metric): the same position errors (the
    translational law is the paper's) and RMS attitude errors within 3 % (as for the SMC)."""
    paper_law = _euler_law(monkeypatch, pid, "pid_euler_view")
    for m in ("m3", "m4"):
        ms, mg = (_fly("tilt_hedral", c, m, "so3").metrics for c in (paper_law, "pid"))
        assert ms["status"] == mg["status"] == 0
        assert abs(mg["rms_pos"] / ms["rms_pos"] - 1) < 1e-6
        assert abs(mg["rms_att_deg"] / ms["rms_att_deg"] - 1) < 0.03, (m, mg["rms_att_deg"], ms["rms_att_deg"])


def test_momentum_exchange_is_the_euler_one():
    """``plant.rotor_exchange_so3`` changes omega_B by what ``rotor_exchange`` does to W(o) o'."""
    cfg = configs.get_config("tilt_hedral")
    p = default_params(jnp.float64)
    u0 = configs.hover_command(cfg, p)
    u1 = u0 + jnp.zeros(cfg.nv).at[0].set(80.0).at[cfg.n_rotors].set(0.3)  # one rotor and one servo jump
    xe = jnp.concatenate([jnp.zeros(3), jnp.array([0.3, 1.1, -0.5]), jnp.zeros(3), jnp.array([0.2, -0.1, 0.4])])
    xq = attitude.initial_state("so3", xe[0:6], xe[6:12])
    ye, yq = plant.rotor_exchange(cfg, p, xe, u0, u1), plant.rotor_exchange_so3(cfg, p, xq, u0, u1)
    assert float(jnp.abs(yq[10:13] - xq[10:13]).max()) > 1e-3  # it did exchange
    np.testing.assert_allclose(yq[10:13], frames.W(ye[3:6]) @ ye[9:12], atol=1e-13)
    np.testing.assert_array_equal(yq[0:10], xq[0:10])


def test_a_controller_without_an_so3_law_is_refused(monkeypatch):
    shim = types.SimpleNamespace(**{k: getattr(smc, k) for k in control.INTERFACE})
    monkeypatch.setitem(control.CONTROLLERS, "plain", shim)
    from omnijax.setup import make_sim

    with pytest.raises(ValueError, match="'plain' has no SO\\(3\\) law"):
        make_sim("hedral", "plain", attitude="so3")
    with pytest.raises(ValueError, match="'plain' has no SO\\(3\\) law"):
        control.make_controller("plain", "hedral", attitude="so3")
    with pytest.raises(ValueError, match="attitude = 'quat'"):
        make_sim("hedral", "smc", attitude="quat")


def _flip_path_feasible(config, angle_max_deg):
    """``feasibility.pitch_flip_feasible`` on a 15 deg grid, and the map."""
    roll = np.array([0.0, 180.0])
    m = feasibility.hover_map(config, roll, np.arange(-90.0, 90.1, 15.0), angle_max_deg=angle_max_deg)
    return feasibility.pitch_flip_feasible(roll, m["feasible"]), m


def test_pitch_flip_and_nose_up_hover_where_the_map_says_they_can():
    """Tilt-Hedral with the bound-aware allocation: the map marks the whole flip feasible with
    servo ranges of +-180 deg and not with +-90 deg. With +-180 deg it flips (status ok,
    position RMS below 1 cm); with +-90 deg it does not complete it. With the default +-90 deg it
    holds the theta = 90 deg hover, at the map's minimum power. The Euler formulation stops the
    flip as singular."""
    ok180, _ = _flip_path_feasible("tilt_hedral", 180.0)
    ok90, m90 = _flip_path_feasible("tilt_hedral", 90.0)
    assert ok180 and not ok90
    bounded = {"allocation": "bounded"}
    flip = _fly("tilt_hedral", "smc", "flip", "so3", sim=bounded, limits={"angle_max_deg": 180.0})
    o, _ = flip.euler()
    assert flip.metrics["status"] == 0 and flip.metrics["rms_pos"] < 0.01
    assert flip.metrics["max_att_deg"] < 0.1 and o[-1, 1] > np.radians(359)  # the whole turn, on the reference
    short = _fly("tilt_hedral", "smc", "flip", "so3", sim=bounded, limits={"angle_max_deg": 90.0})
    t_90 = short.t[np.argmax(short.x_ref[:, 4] > np.pi / 2)]  # theta_d passes 90 deg (7.3 s)
    assert metrics.STATUS_NAMES[short.metrics["status"]] == "diverged" and short.metrics["fail_time"] > t_90
    hover = _fly("tilt_hedral", "smc", "hover_90", "so3", sim=bounded)
    assert hover.metrics["status"] == 0 and hover.metrics["rms_pos"] < 0.01
    np.testing.assert_allclose(hover.metrics["npcf"], m90["npcf"][-1, 0], rtol=1e-6)  # the map at theta = 90
    euler = _fly("tilt_hedral", "smc", "flip", "euler", sim=bounded, limits={"angle_max_deg": 180.0})
    assert metrics.STATUS_NAMES[euler.metrics["status"]] == "singular_attitude"
