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
