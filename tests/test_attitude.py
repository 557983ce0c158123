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

from omnijax import attitude, configs, control, feasibility, frames, metrics, plant, quaternion, simulate
from omnijax.control import smc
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


@pytest.fixture
def euler_law_on_so3(monkeypatch):
    """A controller 'smc_euler_view': the paper's SMC fed the Euler angles of the quaternion state."""
    shim = types.SimpleNamespace(**{k: getattr(smc, k) for k in control.INTERFACE + ("POSITIVE",)})
    shim.wrench_so3 = lambda model, cs, x, ref, dt_c, sat=False: smc.wrench(model, cs, _euler_view(x, ref[0][3:6]),
                                                                              ref, dt_c, sat)
    monkeypatch.setitem(control.CONTROLLERS, "smc_euler_view", shim)
    return "smc_euler_view"


def test_so3_maneuvers_match_the_euler_formulation(euler_law_on_so3):
    """Maneuvers 1-4, Hedral, float64, 20 s. (a) The paper's SMC flying the quaternion plant (on
    the Euler angles of its state) is the Euler formulation to 1e-9: the two plants are one
    physics. (b) The geometric SMC (``smc.wrench_so3``) is another law: its rotational surface is
    on the body-axis rotation error, which differs from the Euler-angle error at first order
    in that error (by W(o)), so its attitude errors agree with the paper's in size, not value
    (within 10 %); everything the reference drives agrees to round-off: positions to 1e-6 of
    the position error, NPCF to 1e-9."""
    for m in ("m1", "m2", "m3", "m4"):
        e = _fly("hedral", "smc", m, "euler")
        shim = _fly("hedral", euler_law_on_so3, m, "so3")
        geo = _fly("hedral", "smc", m, "so3")
        assert e.metrics["status"] == shim.metrics["status"] == geo.metrics["status"] == 0, m
        o_shim, _ = shim.euler()
        np.testing.assert_allclose(shim.x[:, 0:3], e.x[:, 0:3], atol=1e-9, err_msg=m)
        np.testing.assert_allclose(o_shim, e.x[:, 3:6], atol=1e-9, err_msg=m)
        me, mg = e.metrics, geo.metrics
        assert np.abs(geo.x[:, 0:3] - e.x[:, 0:3]).max() <= 1e-6 * me["max_pos"] + 1e-12, m
        assert abs(mg["rms_pos"] - me["rms_pos"]) <= 1e-6 * me["rms_pos"] + 1e-14, m
        assert abs(mg["npcf"] - me["npcf"]) < 1e-9, m
        if me["rms_att_deg"] > 1e-9:  # m2 and m1 hold their attitude exactly
            assert abs(mg["rms_att_deg"] / me["rms_att_deg"] - 1) < 0.1, (m, mg["rms_att_deg"], me["rms_att_deg"])


def test_pid_so3_law_tracks_like_the_paper_one():
    """The PID-based controller's SO(3) law on Tilt-Hedral, maneuvers 3 and 4: the same position
    errors (the translational law is the paper's) and attitude errors within 10 %."""
    for m in ("m3", "m4"):
        me, mg = (_fly("tilt_hedral", "pid", m, a).metrics for a in ("euler", "so3"))
        assert me["status"] == mg["status"] == 0
        assert abs(mg["rms_pos"] / me["rms_pos"] - 1) < 1e-6
        assert abs(mg["rms_att_deg"] / me["rms_att_deg"] - 1) < 0.1, (m, mg["rms_att_deg"], me["rms_att_deg"])


def test_a_controller_without_an_so3_law_is_refused(monkeypatch):
    shim = types.SimpleNamespace(**{k: getattr(smc, k) for k in control.INTERFACE})
    monkeypatch.setitem(control.CONTROLLERS, "plain", shim)
    from omnijax.setup import make_sim

    with pytest.raises(ValueError, match="'plain' has no SO\\(3\\) law"):
        make_sim("hedral", "plain", attitude="so3")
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
    holds the theta = 90 deg hover, at the map's minimum power. The Euler formulation stops
    both as singular."""
    ok180, _ = _flip_path_feasible("tilt_hedral", 180.0)
    ok90, m90 = _flip_path_feasible("tilt_hedral", 90.0)
    assert ok180 and not ok90
    bounded = {"allocation": "bounded"}
    flip = _fly("tilt_hedral", "smc", "flip", "so3", sim=bounded, limits={"angle_max_deg": 180.0})
    o, o_ref = flip.euler()
    assert flip.metrics["status"] == 0 and flip.metrics["rms_pos"] < 0.01
    assert o[-1, 1] > np.radians(359) and np.abs(o - o_ref).max() < np.radians(0.1)
    assert np.abs(flip.u_applied[:, configs.get_config("tilt_hedral").servos]).max() <= np.pi + 1e-9
    short = _fly("tilt_hedral", "smc", "flip", "so3", sim=bounded, limits={"angle_max_deg": 90.0})
    assert short.metrics["status"] != 0
    hover = _fly("tilt_hedral", "smc", "hover_90", "so3", sim=bounded)
    assert hover.metrics["status"] == 0 and hover.metrics["rms_pos"] < 0.01
    np.testing.assert_allclose(hover.metrics["npcf"], m90["npcf"][-1, 0], rtol=1e-6)  # the map at theta = 90
    euler = _fly("tilt_hedral", "smc", "flip", "euler", sim=bounded, limits={"angle_max_deg": 180.0})
    assert metrics.STATUS_NAMES[euler.metrics["status"]] == "singular_attitude"
