"""Independent check of omnijax's dynamics in a multibody engine (MuJoCo).

The MuJoCo model is built from bodies, hinges and site actuators only
(``omnijax.verify.mujoco_model``); MuJoCo computes the dynamics itself.
"""
import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

from omnijax import configs, integrate, plant  # noqa: E402
from omnijax.params import default_params  # noqa: E402
from omnijax.verify import mujoco_model  # noqa: E402
from omnijax.verify.mujoco_model import MujocoPlant  # noqa: E402

FULL = ("hedral", "tilt", "tilt_hedral")


@pytest.fixture(scope="module")
def params():
    return default_params(jnp.float64)


def _random_case(rng, nu, att=1.2):
    x = np.concatenate([rng.normal(size=3), rng.uniform(-att, att, 3), rng.normal(size=3), 2 * rng.normal(size=3)])
    u = np.concatenate([rng.uniform(200.0, 900.0, 4), rng.uniform(-1.2, 1.2, nu - 4)])
    return x, u


@pytest.mark.parametrize("name", FULL)
def test_rotor_frames_follow_the_paper(name, params):
    """Rotor z axes of the MuJoCo bodies = R_n^T e_z (paper's passive R_n), sites at r_n."""
    cfg = configs.get_config(name)
    mp = MujocoPlant.create(name, params)
    rng = np.random.default_rng(1)
    r = np.array([[0.3, 0, 0.05], [-0.3, 0, 0.05], [0, -0.3, 0.05], [0, 0.3, 0.05]])
    for _ in range(20):
        x, u = _random_case(rng, cfg.nu)
        mp.set_state(x)
        mp.apply_input(u)
        mujoco.mj_kinematics(mp.model, mp.data)
        Rn = np.asarray(configs.rotor_frames(cfg, jnp.asarray(u)))
        expected = np.einsum("nji,j->ni", Rn, np.array([0.0, 0.0, 1.0]))  # R_n^T e_z
        np.testing.assert_allclose(mp.rotor_axes_body(), expected, atol=1e-12)
        np.testing.assert_allclose(mp.rotor_positions_body(), r, atol=1e-12)
        # body orientation: xmat = R_O^T
        from omnijax import frames

        np.testing.assert_allclose(mp.data.body("body").xmat.reshape(3, 3),
                                   np.asarray(frames.R_O(jnp.asarray(x[3:6]))).T, atol=1e-12)


@pytest.mark.parametrize("name", FULL)
def test_state_conversion_roundtrip(name, params):
    mp = MujocoPlant.create(name, params)
    rng = np.random.default_rng(2)
    for _ in range(50):
        x, _ = _random_case(rng, 8, att=1.5)
        mp.set_state(x)
        np.testing.assert_allclose(mp.get_state(near=x), x, atol=1e-12)


@pytest.mark.parametrize("name", FULL)
def test_open_loop_accelerations_match(name, params):
    """mj_forward's qacc, converted to Euler second derivatives, = omnijax.plant.accelerations."""
    cfg = configs.get_config(name)
    mp = MujocoPlant.create(name, params)
    acc = jax.jit(lambda x, u: plant.accelerations(cfg, params, x, u))
    rng = np.random.default_rng(3)
    for _ in range(100):
        x, u = _random_case(rng, cfg.nu)
        a_mj = mp.accelerations(x, u)
        a_oj = np.asarray(acc(jnp.asarray(x), jnp.asarray(u)))
        np.testing.assert_allclose(a_mj, a_oj, rtol=1e-8, atol=1e-8)
        # the servo drive holds the hinges: < 1e-10 rad of drift over a 1 ms step
        assert np.all(0.5 * np.abs(mp.hinge_qacc()) * 1e-3**2 < 1e-10)


def test_open_loop_check_has_power(params):
    """The same check fails on a MuJoCo model with a wrong geometry or a wrong hinge sign."""
    name = "tilt_hedral"
    cfg = configs.get_config(name)
    rng = np.random.default_rng(4)
    x, u = _random_case(rng, cfg.nu)
    a_oj = np.asarray(plant.accelerations(cfg, params, jnp.asarray(x), jnp.asarray(u)))
    wrong_e = MujocoPlant.create(name, params._replace(e=jnp.asarray(0.051)))
    assert np.abs(wrong_e.accelerations(x, u) - a_oj).max() > 1e-3
    xml = mujoco_model.build_mjcf(name, params).replace('name="beta1" type="hinge" axis="0 1 0"',
                                                         'name="beta1" type="hinge" axis="0 -1 0"')
    m = mujoco.MjModel.from_xml_string(xml)
    flipped = MujocoPlant(name, m, mujoco.MjData(m), float(params.k_f))
    assert np.abs(flipped.accelerations(x, u) - a_oj).max() > 1e-2


@pytest.mark.parametrize("name", ["tilt_hedral"])
def test_open_loop_integration_matches(name, params):
    """Constant input for 0.5 s: mj_step (RK4, quaternion) vs omnijax RK4 (Euler angles)."""
    cfg = configs.get_config(name)
    mp = MujocoPlant.create(name, params)
    rng = np.random.default_rng(5)
    x0, _ = _random_case(rng, cfg.nu, att=0.5)
    x0[9:12] *= 0.2
    u = np.concatenate([rng.uniform(600.0, 680.0, 4), rng.uniform(-0.3, 0.3, cfg.nu - 4)])  # near hover
    f = jax.jit(lambda y: integrate.rk4_step(
        lambda z: jnp.concatenate([z[6:12], plant.accelerations(cfg, params, z, jnp.asarray(u))]), y, 1e-3))
    mp.set_state(x0)
    x_mj, x_oj = x0, jnp.asarray(x0)
    for _ in range(500):
        mp.step(u)
        x_mj = mp.get_state(near=x_mj)
        x_oj = f(x_oj)
    np.testing.assert_allclose(x_mj, np.asarray(x_oj), atol=1e-8)


@pytest.mark.parametrize("name", FULL)
def test_closed_loop_maneuver3_short(name):
    """The SMC (k = 0) on both plants for 3 s of maneuver 3 (omnijax side: ``simulate``):
    within 1 cm and 0.5 deg, and in fact to ~1e-9 (same sampling, same RK4 step)."""
    from omnijax.verify import compare

    c = compare.compare(name, duration=3.0, omnijax_side="auto")
    info = (c.max_pos_m, c.max_att_deg, c.omnijax_source)
    assert len(c.mujoco.t) >= 2999, len(c.mujoco.t)
    assert c.max_pos_m < 0.01 and c.max_att_deg < 0.5, info
    assert c.max_pos_m < 1e-7 and c.max_att_deg < 1e-6 and c.max_input_rel < 1e-7, info


@pytest.mark.slow
@pytest.mark.parametrize("name", FULL)
def test_closed_loop_maneuver3_30s(name):
    """The issue's full check: 30 s of maneuver 3, within 1 cm and 0.5 deg (about 15 s each)."""
    from omnijax.verify import compare

    c = compare.compare(name, duration=30.0, omnijax_side="auto")
    assert len(c.mujoco.t) >= 29999
    assert c.max_pos_m < 0.01 and c.max_att_deg < 0.5, (c.max_pos_m, c.max_att_deg)


def test_cli_writes_figure(tmp_path, capsys):
    from omnijax.verify import compare

    rc = compare.main(["--config", "hedral", "--duration", "0.2", "--out", str(tmp_path), "--omnijax-side", "rollout"])
    assert rc == 0
    assert (tmp_path / "hedral_m3.png").stat().st_size > 1000
    assert "max position difference" in capsys.readouterr().out


# ---------------------------------------------------------------------------------------
# Spinning rotors and moving servos: MuJoCo's multibody dynamics vs plant.gyroscopic_moment

def _random_rates(rng, nu):
    return np.concatenate([rng.normal(0.0, 2000.0, 4), rng.normal(0.0, 5.0, nu - 4)])


def test_spinning_rotor_model(params):
    """Propeller bodies: inertia (~0, ~0, J_r) about their spin hinge, which is the rotor axis;
    spin signs = omnijax's; the thin-disc option; the kinematic model is unchanged."""
    from omnijax.verify.mujoco_model import SpinningRotorPlant

    assert "spin1" not in mujoco_model.build_mjcf("tilt", params)
    for name in FULL:
        sp = SpinningRotorPlant.create(name, params)
        disc = SpinningRotorPlant.create(name, params, transverse_inertia="disc")
        assert tuple(sp._s) == (1.0, -1.0, 1.0, -1.0)  # eq. (tau tot): drag -tau_1, +tau_2, -tau_3, +tau_4
        for n in range(4):
            b = sp.model.body(f"prop{n + 1}").id
            np.testing.assert_allclose(sp.model.body_inertia[b], [1e-14, 1e-14, 3e-5])
            np.testing.assert_allclose(disc.model.body_inertia[b], [1.5e-5, 1.5e-5, 3e-5])
            assert sp.model.site_bodyid[sp.model.site(f"thrust{n + 1}").id] == b  # thrust and drag on the propeller
        rng = np.random.default_rng(11)
        cfg = configs.get_config(name)
        x, u = _random_case(rng, cfg.nu)
        sp.set_state(x, u)
        mujoco.mj_kinematics(sp.model, sp.data)
        expected = np.einsum("nji,j->ni", np.asarray(configs.rotor_frames(cfg, jnp.asarray(u))), [0.0, 0.0, 1.0])
        np.testing.assert_allclose(sp.rotor_axes_body(), expected, atol=1e-12)


@pytest.mark.parametrize("name", FULL)
def test_spinning_rotors_open_loop_full_gyroscopic(name, params):
    """mj_forward with spinning propellers and moving servos = plant.accelerations(..., u_dot)
    (relative 1e-8); without dh/dt omnijax is off by far more. The joints follow the prescription
    exactly, and the motor torque is s_n (J_r omega_n' + k_m omega_n^2): the drag counted once."""
    from omnijax.verify.mujoco_model import SpinningRotorPlant

    cfg = configs.get_config(name)
    sp = SpinningRotorPlant.create(name, params)
    full = jax.jit(lambda x, u, ud: plant.accelerations(cfg, params, x, u, u_dot=ud))
    rng = np.random.default_rng(12)
    s = sp._s
    worst, worst_no_dh = 0.0, np.inf
    for _ in range(25):
        x, u = _random_case(rng, cfg.nu)
        ud, udd = _random_rates(rng, cfg.nu), rng.normal(0.0, 100.0, cfg.nu)
        a_mj = sp.accelerations(x, u, ud, udd)
        a_oj = np.asarray(full(jnp.asarray(x), jnp.asarray(u), jnp.asarray(ud)))
        a_no = np.asarray(full(jnp.asarray(x), jnp.asarray(u), jnp.zeros(cfg.nu)))
        scale = np.abs(a_oj).max()
        worst = max(worst, np.abs(a_mj - a_oj).max() / scale)
        worst_no_dh = min(worst_no_dh, np.abs(a_mj - a_no).max() / scale)
        np.testing.assert_allclose(sp.last_lambda[-4:], s * (params.J_r * ud[:4] + params.k_m * u[:4] ** 2),
                                   rtol=1e-9, atol=1e-12)
        mujoco.mj_rnePostConstraint(sp.model, sp.data)  # MuJoCo's own body accelerations
        for _, da, idx in sp.servos:
            assert abs(sp.data.qacc[da] - udd[idx]) < 1e-9
        for _, _, n, b in sp.spins:
            assert abs(sp.data.xmat[b].reshape(3, 3)[:, 2] @ sp.data.cacc[b][:3] - s[n] * ud[n]) < 1e-8
    assert worst < 1e-8, worst
    assert worst_no_dh > 1e-4, worst_no_dh


def test_free_floating_momentum_both_engines():
    """g = k_f = k_m = 0, servos and rotors driven through lagged random commands: MuJoCo's
    total momentum (body + propellers) and omnijax's J omega_B + h (world frame) are conserved,
    the two trajectories agree and converge together with the step; without dh/dt omnijax's is not."""
    from omnijax import frames
    from omnijax.verify import gyroscopic
    from omnijax.verify.mujoco_model import SpinningRotorPlant

    p0 = default_params(jnp.float64)._replace(g=jnp.asarray(0.0), k_f=jnp.asarray(0.0), k_m=jnp.asarray(0.0))
    name = "tilt_hedral"
    cfg = configs.get_config(name)
    rng = np.random.default_rng(13)
    x0 = np.concatenate([np.zeros(3), rng.uniform(-0.5, 0.5, 3), 0.1 * rng.normal(size=3), rng.normal(size=3)])
    y0 = np.concatenate([rng.uniform(400, 800, 4), rng.uniform(-0.8, 0.8, cfg.nu - 4)])
    cmds = np.repeat(np.concatenate([rng.uniform(300, 900, (5, 4)), rng.uniform(-1, 1, (5, cfg.nu - 4))], 1), 30, 0)
    tau = 0.02

    mp = SpinningRotorPlant.create(name, p0)
    mp.set_state(x0, y0)
    L, mj1 = [mp.total_momentum()[1]], [x0]
    for uc in cmds:
        mp.step(uc, tau)
        L.append(mp.total_momentum()[1])
        mj1.append(mp.get_state(near=mj1[-1]))
    L = np.array(L)
    assert np.abs(L - L[0]).max() < 1e-6 * np.linalg.norm(L[0]), np.abs(L - L[0]).max()

    ys = [y0]
    for uc in cmds:
        ys.append(uc + (ys[-1] - uc) * np.exp(-1e-3 / tau))

    def omnijax_momentum(xs):
        return np.array([np.asarray(frames.R_O(jnp.asarray(x[3:6]))).T
                         @ (np.asarray(p0.J) * np.asarray(plant.body_rate(jnp.asarray(x)))
                            + np.asarray(plant.rotor_momentum(cfg, p0, jnp.asarray(y)))) for x, y in zip(xs, ys)])

    xs = {s: gyroscopic.open_loop(name, p0, x0, y0, cmds, tau=tau, substeps=s) for s in (1, 2)}
    Lo = omnijax_momentum(xs[1])
    np.testing.assert_allclose(Lo[0], L[0], rtol=1e-9)  # same momentum: same physics at t = 0
    assert np.abs(Lo - Lo[0]).max() < 1e-6 * np.linalg.norm(L[0])
    Ln = omnijax_momentum(gyroscopic.open_loop(name, p0, x0, y0, cmds, tau=tau, gyro="no_dh"))
    assert np.abs(Ln - Ln[0]).max() > 0.1 * np.linalg.norm(L[0])

    mj2 = gyroscopic.open_loop(name, p0, x0, y0, cmds, tau=tau, substeps=2, engine="mujoco")
    d1, d2 = np.abs(np.stack(mj1) - xs[1]).max(), np.abs(mj2 - xs[2]).max()
    assert d1 < 1e-5 and d2 < d1 / 8, (d1, d2)  # RK4: 16x per halving


def test_gyroscopic_closed_loop_short():
    """CI version of the gyroscopic check: 2 s of maneuver 3 on Hedral, robust SMC, 20 ms lags:
    MuJoCo (spinning rotors, moving servos) = omnijax with -(w x h + dh/dt) within the tolerance;
    with -w x h only, 1e4 times outside it."""
    from omnijax.verify import gyroscopic

    res = gyroscopic.compare("hedral", duration=2.0, gyros=("full", "no_dh"))
    full, no_dh = res["full"], res["no_dh"]
    assert full.max_pos_m < gyroscopic.POS_TOL and full.max_att_deg < gyroscopic.ATT_TOL, full
    assert no_dh.max_pos_m > 1e4 * gyroscopic.POS_TOL and no_dh.max_att_deg > 1e4 * gyroscopic.ATT_TOL, no_dh


@pytest.mark.slow
@pytest.mark.parametrize("name", FULL)
def test_gyroscopic_closed_loop_10s(name):
    """The issue's check: 10 s of maneuver 3 (about 30 s each), within the tolerance with dh/dt,
    far outside it without."""
    from omnijax.verify import gyroscopic

    res = gyroscopic.compare(name, duration=10.0, gyros=("full", "no_dh"))
    full, no_dh = res["full"], res["no_dh"]
    assert full.max_pos_m < gyroscopic.POS_TOL and full.max_att_deg < gyroscopic.ATT_TOL, full
    assert no_dh.max_pos_m > 1e3 * gyroscopic.POS_TOL and no_dh.max_att_deg > 1e4 * gyroscopic.ATT_TOL, no_dh


def test_cli_gyroscopic_table(capsys):
    from omnijax.verify import compare

    rc = compare.main(["--gyroscopic", "--config", "tilt", "--duration", "0.1"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "| tilt | -(w x h + dh/dt) |" in out and "| tilt | -w x h only |" in out and "PASS" in out
