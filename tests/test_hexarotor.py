"""The fully-actuated fixed-tilt hexarotor (omnijax/airframes/hexarotor.py): six rotors, no
servos, defined in one file. Its G_b against the design written out independently, its hover,
maneuvers 1-4 with the SMC, the power table and a UIF sweep, and the MuJoCo multibody model."""
import math

import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import configs
from omnijax.params import default_params

HEX = "hexarotor"
ALPHA = math.radians(55.0)  # the design's tilt (its docstring says why)


@pytest.fixture(scope="module")
def p64():
    return default_params(jnp.float64)


def _design_Gb(p):
    """G_b from the design alone: arm n along psi_n = 60 n deg, its thrust axis the body z axis
    turned by (-1)^n ALPHA about the arm, a_n = cos(ALPHA) e_z - (-1)^n sin(ALPHA) t_n (t_n the arm's
    normal in the x-y plane); rotor n spins with sign (-1)^n and its drag torque opposes the spin."""
    l, e, k_f, k_m = (float(v) for v in (p.l, p.e, p.k_f, p.k_m))
    cols = []
    for n in range(6):
        psi = math.radians(60.0 * n)
        d, t = np.array([math.cos(psi), math.sin(psi), 0.0]), np.array([-math.sin(psi), math.cos(psi), 0.0])
        a = math.cos(ALPHA) * np.array([0.0, 0.0, 1.0]) - (-1) ** n * math.sin(ALPHA) * t
        r = l * d + np.array([0.0, 0.0, e])
        cols.append(np.concatenate([k_f * a, np.cross(r, k_f * a) - (-1) ** n * k_m * a]))
    return np.stack(cols, axis=1)


def test_wrench_map_is_the_design(p64):
    cfg = configs.get_config(HEX)
    assert (cfg.n_rotors, cfg.nu, cfg.n_servos, cfg.input_names[-1]) == (6, 6, 0, "omega_6")
    np.testing.assert_allclose(np.asarray(configs.G_b(cfg, p64)), _design_Gb(p64), rtol=0, atol=1e-18)
    assert configs.rank(cfg) == 6
    u = np.asarray(configs.hover_command(cfg, p64))  # level hover: six equal speeds
    np.testing.assert_allclose(u, math.sqrt(float(p64.m * p64.g) / (6 * float(p64.k_f) * math.cos(ALPHA))), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(configs.wrench(cfg, p64, jnp.asarray(u))),
                               [0, 0, float(p64.m * p64.g), 0, 0, 0], atol=1e-12)
    # v = omega^2 and back; a fixed rotor cannot thrust backwards
    v = jnp.asarray([4e5, 1e5, 0.0, -3e4, 9e4, 2.5e5])
    np.testing.assert_allclose(np.asarray(configs.inverse(cfg, v)), np.sqrt(np.maximum(np.asarray(v), 0)))


@pytest.fixture(scope="module")
def flights():
    """Maneuvers 1-4, SMC, 20 s (float32, the engine's default): one compiled rollout (the
    maneuver is a traced input)."""
    from omnijax.simulate import simulate

    return {m: simulate(config=HEX, maneuver=m, duration=20.0).metrics for m in ("m1", "m2", "m3", "m4")}


def test_flies_maneuvers_1_to_4(flights):
    for m, out in flights.items():
        assert int(out["status"]) == 0, (m, out)
        assert float(out["sat_omega_frac"]) == 0.0, (m, out)  # never at a speed limit (omega >= 0 kept)
        assert "chatter_beta" not in out and float(out["sat_angle_frac"]) == 0.0  # no servos
    assert float(flights["m3"]["rms_pos"]) < 1e-3, flights["m3"]
    assert float(flights["m3"]["rms_att_deg"]) < 0.05, flights["m3"]
    # NPCF of the power table: 2/(sqrt(6) cos ALPHA) = 1.42 for a level hover; m1 translates level
    assert abs(float(flights["m1"]["npcf"]) / (2 / (math.sqrt(6) * math.cos(ALPHA))) - 1) < 0.01, flights["m1"]


def test_needs_its_tilt():
    """The same airframe tilted by 30 deg cannot hold maneuver 2's 31.6 deg off-level hover:
    some omega_n^2 of G_b^-1 w would be negative, so the clamp at 0 loses the wrench."""
    import dataclasses

    from omnijax.airframes import hexarotor

    p = default_params(jnp.float64)
    low = dataclasses.replace(hexarotor.HEXAROTOR, name="hex30", rotations=tuple(
        (("x", (-1) ** n * math.radians(30.0)), ("z", hexarotor.PSI[n])) for n in range(6)))
    g_body = float(p.m * p.g) * np.array([0.0, 0.0, 1.0])
    tilt = math.acos(math.cos(math.radians(20)) * math.cos(math.radians(25)))
    for cfg, feasible in ((hexarotor.HEXAROTOR, True), (low, False)):
        Gi = np.linalg.inv(np.asarray(configs.G_b(cfg, p)))
        worst = min((Gi @ np.concatenate([np.array([math.sin(tilt) * math.cos(a), math.sin(tilt) * math.sin(a),
                                                    math.cos(tilt)]) * g_body[2], np.zeros(3)])).min()
                    for a in np.radians(np.arange(0.0, 360.0, 5.0)))
        assert (worst > 0) == feasible, (cfg.name, worst)


def test_power_table_and_uif_sweep(tmp_path):
    """The hexarotor in the power table (its own column) and in a bisect (UIF) sweep."""
    import omnijax
    from omnijax import metrics, power

    base = dict(name="hex", seed=0, draws=2, sim=dict(duration=4.0, eval_start=1.0))
    npcf = omnijax.run(dict(base, mode="simulate", grid=dict(config=["hedral", HEX], controller=["smc"],
                                                             maneuver=["m3"], params=[{"e": 0.05}])), progress=False)
    flat, text = power.npcf_table(npcf)
    assert set(flat["config"]) == {"hedral", HEX} and "hexarotor" in text.splitlines()[1]
    hex_npcf = float(flat.loc[flat["config"] == HEX, "npcf"].iloc[0])
    assert hex_npcf > 1.3 * float(flat.loc[flat["config"] == "hedral", "npcf"].iloc[0])  # thrust spent sideways
    uif = omnijax.run(dict(base, mode="bisect", bisect=dict(scan_points=3, iterations=2),
                           grid=dict(config=[HEX], controller=["smc"], maneuver=["m3"],
                                     perturbations=[["mass"]])), progress=False)
    assert set(uif["config"]) == {HEX} and (uif["status"] == metrics.OK).all()
    assert np.all(np.isfinite(uif["uif"])) and np.all(uif["uif"] >= 1.0)


def test_mujoco_model_and_closed_loop(p64):
    """The MuJoCo multibody model (fixed rotor bodies, no hinges): rotor axes and positions are
    the design's; open-loop accelerations agree with omnijax's plant; the SMC (k = 0) flies 3 s of
    maneuver 3 on both plants to ~1e-9."""
    pytest.importorskip("mujoco")
    import jax

    from omnijax import plant
    from omnijax.verify import compare
    from omnijax.verify.mujoco_model import MujocoPlant, SpinningRotorPlant

    cfg = configs.get_config(HEX)
    mp = MujocoPlant.create(HEX, p64)
    assert "hinge" not in compare.mujoco_model.build_mjcf(HEX, p64)
    rng = np.random.default_rng(0)
    G = _design_Gb(p64)
    acc = jax.jit(lambda x, u: plant.accelerations(cfg, p64, x, u))
    for _ in range(20):
        x = np.concatenate([rng.normal(size=3), rng.uniform(-1.2, 1.2, 3), rng.normal(size=3), rng.normal(size=3)])
        u = rng.uniform(200.0, 900.0, 6)
        a_mj = mp.accelerations(x, u)
        np.testing.assert_allclose(mp.rotor_axes_body(), (G[0:3] / float(p64.k_f)).T, atol=1e-12)
        psi = np.radians(60.0 * np.arange(6))
        np.testing.assert_allclose(mp.rotor_positions_body(),
                                   np.stack([0.3 * np.cos(psi), 0.3 * np.sin(psi), np.full(6, 0.05)], 1), atol=1e-12)
        np.testing.assert_allclose(a_mj, np.asarray(acc(jnp.asarray(x), jnp.asarray(u))), rtol=1e-8, atol=1e-8)
    # spinning propellers: the rotor accelerations' reaction (no servo rates here) as in omnijax
    sp = SpinningRotorPlant.create(HEX, p64)
    full = jax.jit(lambda x, u, ud: plant.accelerations(cfg, p64, x, u, u_dot=ud))
    x, u, ud = np.concatenate([np.zeros(3), [0.3, -0.2, 0.5], np.zeros(3), [1.0, -2.0, 0.5]]), \
        rng.uniform(300.0, 900.0, 6), rng.normal(0.0, 2000.0, 6)
    np.testing.assert_allclose(sp.accelerations(x, u, ud), np.asarray(full(*(jnp.asarray(a) for a in (x, u, ud)))),
                               rtol=1e-8, atol=1e-8)
    c = compare.compare(HEX, duration=3.0, omnijax_side="auto")
    assert c.max_pos_m < 1e-7 and c.max_att_deg < 1e-6 and c.max_input_rel < 1e-7, (c.max_pos_m, c.max_att_deg)


def test_bounded_allocation_keeps_the_moment(p64):
    """Hovering 40 deg off level needs negative thrust from two rotors: min-norm's clamp at 0 loses
    moment and force alike, the bounded allocation meets the moment exactly (attitude before
    position) and flags the range as active; at 10 deg both are the exact min-norm command."""
    from omnijax.control import allocation, bounded
    from omnijax.setup import default_limits

    cfg = configs.get_config(HEX)
    lim = default_limits(cfg, dtype=jnp.float64)
    Gb = configs.G_b(cfg, p64)
    pinv = allocation.pinv_rows(Gb, scale=p64.k_f)
    bm = bounded.make_model(Gb, pinv, p64.k_f, lim)
    for tilt, feasible in ((10.0, True), (40.0, False)):
        t = math.radians(tilt)
        w = jnp.asarray([0.0, math.sin(t), math.cos(t), 0.0, 0.0, 0.0]) * float(p64.m * p64.g)
        v_star = pinv @ w
        u_mn = configs.inverse(cfg, v_star)
        u, act = bounded.allocate(cfg, bm, v_star, w / p64.k_f, u_mn, False)
        err, err_mn = (np.asarray(configs.wrench(cfg, p64, uu) - w) for uu in (u, u_mn))
        assert bool(act.range) != feasible and np.all((np.asarray(u) >= 0) & (np.asarray(u) <= 1500.0))
        if feasible:
            np.testing.assert_allclose(np.asarray(u), np.asarray(u_mn), rtol=1e-12)
        else:
            assert np.abs(err[3:]).max() < 1e-6 < np.abs(err_mn[3:]).max()  # the moment kept
            assert 0.1 < np.linalg.norm(err[:3]) < np.linalg.norm(err_mn[:3]) + 1.0  # force given up instead
