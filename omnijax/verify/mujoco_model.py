"""The tilt-rotor airframes as MuJoCo multibody models, built from bodies and joints only.

Nothing of omnijax's derived equations enters the model: MuJoCo gets the masses, the
joint tree, the actuator geometry and gravity, and computes the dynamics itself. Only
the *definitions* of the paper are used (section "Coordinate Systems and Rotation
Matrices"): the arm vectors r_n, the rotor frames R_n, f_n = k_f omega_n^2 along z_n and
the drag torques -tau_1, +tau_2, -tau_3, +tau_4 along z_n.

Model
-----
* ``body`` on a free joint. Its frame origin is the CoG (``inertial pos="0 0 0"``), mass m,
  diagonal inertia J. Frame axes = the paper's body axes xyz.
* One rotor body per arm at r_n = [l arms_n, e] (the thrust point; the paper's four:
  r_1=[l,0,e], r_2=[-l,0,e], r_3=[0,-l,e], r_4=[0,l,e]), on one hinge (Hedral, Tilt) or two
  nested hinges (Tilt-Hedral), or rotated by constant angles without a hinge (a fixed-tilt
  airframe), with negligible mass and inertia. The chain is read from the airframe's
  definition of R_n (``Configuration.rotations``, its arms and spins): nothing else of it.
* Hinge axes. The paper's rotations are passive: Rx(a) = [[1,0,0],[0,c,s],[0,-s,c]] is the
  transpose of the active rotation about x by a, so the rotor frame's orientation in body
  coordinates is R_n^T, and its z axis R_n^T e_z. A MuJoCo hinge rotates its child actively,
  so R_n = Ry(beta) gives a hinge about +y with angle +beta; R_n = Ry(beta) Rx(gamma) gives
  R_n^T = Rx(gamma)^T Ry(beta)^T: an outer hinge about +x (gamma) carrying an inner hinge
  about its own +y (beta). ``rotor_axes_world`` / the tests check this numerically against
  R_n^T e_z for random angles.
* Thrust and drag: one ``motor`` actuator per rotor on a site at the rotor origin, with
  gear = [0, 0, 1, 0, 0, s_n k_m / k_f] in the *site* frame and ctrl = k_f omega_n^2. The
  wrench is thus re-evaluated in the rotor frame at every RK4 stage (an ``xfrc_applied``
  would be frozen in world coordinates over a step, an O(omega dt) error in direction).
* Servo drive (kinematic): before every step the hinge qpos is set to the commanded angle
  and its qvel to zero (zero-order hold, as in omnijax, where the angles jump at the
  control instants). To keep the hinge at that angle *during* the step, each hinge has a
  large ``armature`` (default 1e4 kg m^2): the hinge row of the mass matrix is then
  dominated by it, so qacc_hinge = (tau_hinge - M_hb qacc_b) / (M_hh) is ~1e-5 rad/s^2 for
  the ~0.1 N m drag torque component about a Tilt-Hedral outer hinge, i.e. ~1e-11 rad over a
  1 ms step, and the main body sees the full rotor wrench (a locked hinge transmits it
  all): an ideal, non-backdrivable servo. A stiff position actuator on a 1e-6 kg m^2 rotor
  would need kp*dt^2/I << 1 to be stable at dt = 1 ms, i.e. kp << 1 N m/rad, and would then
  let the 0.1 N m drag torque deflect the hinge by ~0.1 rad, so it was rejected. A soft
  equality constraint would transmit only a fraction d < 0.9999 of the hinge torque.
* Gravity [0, 0, -g]; timestep 1 ms; RK4; no contacts, no damping, no friction.

Spinning rotors (``build_mjcf(..., spinning_rotors=True)``, ``SpinningRotorPlant``): each
servo carrier gets a propeller body of inertia J_r about its axis on a spin hinge, the servo
hinges move, and the joint trajectories follow the actuator lag exactly (joint torques from a
KKT solve at every RK4 stage; see ``SpinningRotorPlant``), so MuJoCo's own multibody dynamics
produces the propellers' whole reaction on the body. Used by ``omnijax.verify.gyroscopic``.

State conversion. x12 = [X, Y, Z, phi, theta, psi, rates]; R_O = Rx(phi) Ry(theta) Rz(psi)
maps inertial -> body and MuJoCo's xmat maps body -> world, so xmat = R_O^T and the body
quaternion is q_z(psi) q_y(theta) q_x(phi) (active, w-first). The free joint's qvel[0:3]
is the world velocity of the body origin (the CoG) and qvel[3:6] the body-frame angular
velocity omega_B = W(o) o_dot, W = [[1,0,-s_th],[0,c_ph,s_ph c_th],[0,-s_ph,c_ph c_th]].
These are written here in numpy, independently of ``omnijax.frames``.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

try:  # MuJoCo is optional for omnijax as a whole
    import mujoco
except ImportError:  # pragma: no cover
    mujoco = None

_AXIS = {"x": "1 0 0", "y": "0 1 0", "z": "0 0 1"}


def airframe(cfg):
    """The registered airframe ``cfg`` (a name or a Configuration), fully actuated."""
    from .. import configs

    c = configs.get_config(getattr(cfg, "name", cfg))
    if _rank(c) < 6:
        full = sorted(n for n, k in configs.CONFIGS.items() if configs.rank(k) == 6)
        raise ValueError(f"no MuJoCo model for configuration {c.name!r} (under-actuated); fully-actuated ones: {full}")
    return c


@functools.cache
def _rank(cfg) -> int:
    from .. import configs

    return configs.rank(cfg)


def config_name(cfg) -> str:
    return airframe(cfg).name


def hinges(cfg) -> tuple:
    """Per rotor, its chain outermost first: (axis, angle name or constant angle). From the
    paper's R_n: R_n = R_a1(q1) R_a2(q2)  =>  R_n^T = Act_a2(q2) Act_a1(q1): outer a2, inner a1."""
    return tuple(tuple(reversed(seq)) for seq in airframe(cfg).rotations)


def _f(x) -> str:
    return repr(float(np.asarray(x, dtype=np.float64)))


def _pvals(params) -> dict:
    d = params._asdict() if hasattr(params, "_asdict") else dict(params)
    out = {k: np.asarray(d[k], dtype=np.float64) for k in ("g", "m", "l", "e", "J", "k_f", "k_m")}
    if out["J"].shape != (3,):
        raise ValueError(f"J must have shape (3,), got {out['J'].shape}")
    return out


def build_mjcf(cfg, params, *, timestep: float = 1e-3, rotor_mass: float = 1e-12,
               rotor_inertia: float = 1e-14, armature: float = 1e4, spinning_rotors: bool = False,
               spin_inertia: float | None = None, spin_armature: float = 0.0) -> str:
    """MJCF text of configuration ``cfg`` ('hedral', 'tilt', 'tilt_hedral', 'hexarotor' or a Configuration).

    ``spinning_rotors``: below each servo carrier ``rotor{n}`` a propeller body ``prop{n}`` on a
    hinge ``spin{n}`` about the rotor axis (local z), inertia ``spin_inertia`` (default
    params.J_r) about it, holding the thrust site (see ``SpinningRotorPlant``). MJCF requires
    A + B >= C, so the file gives the thin-disc inertia (J_r/2, J_r/2, J_r);
    ``SpinningRotorPlant`` then sets the transverse entries in the compiled model."""
    frame = airframe(cfg)
    name = frame.name
    arms = np.asarray(frame.arms, dtype=np.float64)
    p = _pvals(params)
    if spinning_rotors:
        j_spin = float(np.asarray(params.J_r if spin_inertia is None else spin_inertia, dtype=np.float64))
        if not j_spin > 0:
            raise ValueError(f"spinning rotors need a positive spin inertia, got {j_spin!r}")
        prop_inertial = (f'<inertial pos="0 0 0" mass="{_f(rotor_mass)}" '
                         f'diaginertia="{_f(j_spin / 2)} {_f(j_spin / 2)} {_f(j_spin)}"/>')
    l, e = float(p["l"]), float(p["e"])
    if float(p["k_f"]) == 0.0 and float(p["k_m"]) != 0.0:
        raise ValueError("k_f = 0 with k_m != 0 cannot be modelled (the drag torque is k_m/k_f times the thrust ctrl)")
    ratio = float(p["k_m"] / p["k_f"]) if float(p["k_f"]) != 0.0 else 0.0
    J = p["J"]
    rotor_inertial = (f'<inertial pos="0 0 0" mass="{_f(rotor_mass)}" '
                      f'diaginertia="{_f(rotor_inertia)} {_f(rotor_inertia)} {_f(rotor_inertia)}"/>')
    bodies = []
    for n, chain in enumerate(hinges(frame)):
        pos = np.array([l * arms[n, 0], l * arms[n, 1], e])
        open_tags, close_tags = [], []
        for k, (axis, ang) in enumerate(chain):
            bpos = " ".join(_f(c) for c in pos) if k == 0 else "0 0 0"
            last = k == len(chain) - 1
            servo = isinstance(ang, str)
            bname = f"rotor{n + 1}" if last else f"rotor{n + 1}_{ang if servo else k}"
            if servo:
                joint = (f'<joint name="{ang}{n + 1}" type="hinge" axis="{_AXIS[axis]}" armature="{_f(armature)}" '
                         f'damping="0" frictionloss="0" limited="false"/>')
                quat = ""
            else:  # a constant rotation: the active rotation about the axis, as a quaternion
                joint = ""
                q = np.zeros(4)
                q[0], q["xyz".index(axis) + 1] = np.cos(float(ang) / 2), np.sin(float(ang) / 2)
                quat = f' quat="{" ".join(_f(c) for c in q)}"'
            open_tags.append(
                f'<body name="{bname}" pos="{bpos}"{quat}>{joint}{rotor_inertial}'
                + (f'<site name="thrust{n + 1}" pos="0 0 0"/>' if last and not spinning_rotors else "")
            )
            close_tags.append("</body>")
        if spinning_rotors:
            open_tags.append(
                f'<body name="prop{n + 1}" pos="0 0 0">'
                f'<joint name="spin{n + 1}" type="hinge" axis="0 0 1" armature="{_f(spin_armature)}" '
                f'damping="0" frictionloss="0" limited="false"/>{prop_inertial}'
                f'<site name="thrust{n + 1}" pos="0 0 0"/>'
            )
            close_tags.append("</body>")
        bodies.append("".join(open_tags) + "".join(close_tags))
    actuators = "\n    ".join(
        f'<motor name="prop{n + 1}" site="thrust{n + 1}" ctrllimited="false" forcelimited="false" '
        f'gear="0 0 1 0 0 {_f(-frame.spin[n] * ratio)}"/>'  # drag opposes the spin (eq. tau tot)
        for n in range(frame.n_rotors)
    )
    body_sep = "\n      "
    return f"""<mujoco model="omnijax_{name}">
  <compiler angle="radian" autolimits="false"/>
  <option timestep="{_f(timestep)}" integrator="RK4" gravity="0 0 {_f(-p['g'])}">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="body" pos="0 0 0">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="{_f(p['m'])}" diaginertia="{_f(J[0])} {_f(J[1])} {_f(J[2])}"/>
      {body_sep.join(bodies)}
    </body>
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
</mujoco>
"""


def build_model(cfg, params, **kw):
    """``mujoco.MjModel`` of ``build_mjcf(cfg, params, **kw)``."""
    if mujoco is None:  # pragma: no cover
        raise ImportError("mujoco is not installed")
    return mujoco.MjModel.from_xml_string(build_mjcf(cfg, params, **kw))


# ---------------------------------------------------------------------------------------
# Euler kinematics (numpy, independent of omnijax.frames)

def _act(axis: str, a: float) -> np.ndarray:
    """Active rotation matrix about a coordinate axis."""
    c, s = np.cos(a), np.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def body_to_world(o) -> np.ndarray:
    """R_O^T = Act_z(psi) Act_y(theta) Act_x(phi): the body -> world matrix (MuJoCo xmat)."""
    return _act("z", o[2]) @ _act("y", o[1]) @ _act("x", o[0])


def euler_to_quat(o) -> np.ndarray:
    """MuJoCo quaternion (w, x, y, z) of body_to_world(o)."""
    def q(axis, a):
        v = np.zeros(4)
        v[0] = np.cos(a / 2)
        v[{"x": 1, "y": 2, "z": 3}[axis]] = np.sin(a / 2)
        return v

    def mul(a, b):
        w1, x1, y1, z1 = a
        w2, x2, y2, z2 = b
        return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                         w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])

    return mul(mul(q("z", o[2]), q("y", o[1])), q("x", o[0]))


def xmat_to_euler(xmat, near=None) -> np.ndarray:
    """(phi, theta, psi) with R_O = xmat^T = Rx(phi) Ry(theta) Rz(psi).

    R_O[0] = [c_th c_ps, c_th s_ps, -s_th], R_O[1,2] = s_ph c_th, R_O[2,2] = c_ph c_th.
    ``near``: phi and psi are shifted by multiples of 2 pi to lie closest to it (unwrapping)."""
    R = np.asarray(xmat, dtype=np.float64).reshape(3, 3).T
    theta = -np.arcsin(np.clip(R[0, 2], -1.0, 1.0))
    psi = np.arctan2(R[0, 1], R[0, 0])
    phi = np.arctan2(R[1, 2], R[2, 2])
    o = np.array([phi, theta, psi])
    if near is not None:
        near = np.asarray(near, dtype=np.float64)
        o[[0, 2]] += 2 * np.pi * np.round((near[[0, 2]] - o[[0, 2]]) / (2 * np.pi))
    return o


def W(o) -> np.ndarray:
    sf, cf, st, ct = np.sin(o[0]), np.cos(o[0]), np.sin(o[1]), np.cos(o[1])
    return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])


def W_dot(o, od) -> np.ndarray:
    """dW/dt = dW/dphi phi' + dW/dtheta theta'."""
    sf, cf, st, ct = np.sin(o[0]), np.cos(o[0]), np.sin(o[1]), np.cos(o[1])
    dphi = np.array([[0.0, 0.0, 0.0], [0.0, -sf, cf * ct], [0.0, -cf, -sf * ct]])
    dth = np.array([[0.0, 0.0, -ct], [0.0, 0.0, -sf * st], [0.0, 0.0, -cf * st]])
    return dphi * od[0] + dth * od[1]


def check_W(o) -> None:
    if abs(np.cos(o[1])) < 1e-9:
        raise ValueError(f"Euler kinematics singular at theta = {np.degrees(o[1]):.6f} deg")


# ---------------------------------------------------------------------------------------

@dataclass
class MujocoPlant:
    """A MuJoCo model of one airframe with x12 <-> (qpos, qvel) conversion and a servo drive."""

    cfg_name: str
    model: object
    data: object
    k_f: float

    @classmethod
    def create(cls, cfg, params, **kw) -> MujocoPlant:
        name = config_name(cfg)
        model = build_model(name, params, **kw)
        return cls(name, model, mujoco.MjData(model), float(np.asarray(params.k_f)))

    # -- indices
    @functools.cached_property
    def frame(self):
        return airframe(self.cfg_name)

    @property
    def nu(self) -> int:
        return self.frame.nv

    @property
    def n_rotors(self) -> int:
        return self.frame.n_rotors

    def hinge_addr(self):
        """[(qpos adr, dof adr, index into u)] for every hinge (u = [omega, beta(, gamma)])."""
        out, n_r = [], self.n_rotors
        for n, chain in enumerate(hinges(self.frame)):
            for _, ang in chain:
                if isinstance(ang, str):
                    j = self.model.joint(f"{ang}{n + 1}")
                    idx = n_r * (1 + ("beta", "gamma").index(ang)) + n
                    out.append((int(j.qposadr[0]), int(j.dofadr[0]), idx))
        return out

    # -- state
    def set_state(self, x) -> None:
        x = np.asarray(x, dtype=np.float64)
        check_W(x[3:6])
        d = self.data
        d.qpos[0:3] = x[0:3]
        d.qpos[3:7] = euler_to_quat(x[3:6])
        d.qvel[0:3] = x[6:9]
        d.qvel[3:6] = W(x[3:6]) @ x[9:12]

    def get_state(self, near=None) -> np.ndarray:
        """x12 from the free joint; ``near`` (x12 or its attitude) unwraps phi and psi."""
        d = self.data
        xmat = np.empty(9)
        mujoco.mju_quat2Mat(xmat, d.qpos[3:7] / np.linalg.norm(d.qpos[3:7]))
        o_near = None if near is None else np.asarray(near)[3:6] if np.size(near) == 12 else near
        o = xmat_to_euler(xmat, o_near)
        check_W(o)
        od = np.linalg.solve(W(o), d.qvel[3:6])
        return np.concatenate([d.qpos[0:3], o, d.qvel[0:3], od])

    # -- inputs
    def apply_input(self, u) -> None:
        """Servo angles (kinematic: qpos set, qvel zero) and propeller thrust ctrl = k_f omega^2."""
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (self.nu,):
            raise ValueError(f"u must have shape ({self.nu},) for {self.cfg_name}, got {u.shape}")
        for qadr, dadr, idx in self.hinge_addr():
            self.data.qpos[qadr] = u[idx]
            self.data.qvel[dadr] = 0.0
        self.data.ctrl[:] = self.k_f * u[0:self.n_rotors] ** 2

    def accelerations(self, x, u) -> np.ndarray:
        """x_ddot (6,) = [X'', Y'', Z'', phi'', theta'', psi''] from mj_forward at (x, u)."""
        self.set_state(x)
        self.apply_input(u)
        mujoco.mj_forward(self.model, self.data)
        return self.euler_accelerations(x)

    def euler_accelerations(self, x) -> np.ndarray:
        o, od = np.asarray(x[3:6]), np.asarray(x[9:12])
        alpha_B = self.data.qacc[3:6]
        o_dd = np.linalg.solve(W(o), alpha_B - W_dot(o, od) @ od)
        return np.concatenate([self.data.qacc[0:3], o_dd])

    def hinge_qacc(self) -> np.ndarray:
        return np.array([self.data.qacc[dadr] for _, dadr, _ in self.hinge_addr()])

    def step(self, u) -> None:
        """One timestep with u held (zero-order hold)."""
        self.apply_input(u)
        mujoco.mj_step(self.model, self.data)

    def rotor_axes_world(self) -> np.ndarray:
        """(N, 3) z axes of the rotor frames in world coordinates (after mj_kinematics)."""
        return np.stack([self.data.site(f"thrust{n + 1}").xmat.reshape(3, 3)[:, 2] for n in range(self.n_rotors)])

    def rotor_axes_body(self) -> np.ndarray:
        """(N, 3) z axes of the rotor frames in body coordinates: should equal R_n^T e_z."""
        Rb = self.data.body("body").xmat.reshape(3, 3)
        return self.rotor_axes_world() @ Rb  # rows: Rb^T a

    def rotor_positions_body(self) -> np.ndarray:
        Rb = self.data.body("body").xmat.reshape(3, 3)
        x0 = self.data.body("body").xpos
        return np.stack([(self.data.site(f"thrust{n + 1}").xpos - x0) @ Rb for n in range(self.n_rotors)])


# ---------------------------------------------------------------------------------------
# Spinning rotors and moving servos (the gyroscopic reaction computed by MuJoCo)

class LagSegment:
    """The exact first-order lag over one control period: command ``u_c`` held from ``t0``,
    output y(t) = u_c + (y0 - u_c) exp(-(t - t0)/tau), per channel."""

    def __init__(self, t0, u_c, y0, tau):
        self.t0 = float(t0)
        self.u_c = np.asarray(u_c, dtype=np.float64)
        self.dy = np.asarray(y0, dtype=np.float64) - self.u_c
        self.tau = np.broadcast_to(np.asarray(tau, dtype=np.float64), self.u_c.shape)
        if not np.all(self.tau > 0):
            raise ValueError(f"the lag time constants must be positive (finite rates), got {self.tau.tolist()}")

    def at(self, t):
        """(y, y', y'') at time t."""
        ex = np.exp(-(t - self.t0) / self.tau)
        y = self.u_c + self.dy * ex
        return y, -self.dy / self.tau * ex, self.dy / self.tau**2 * ex


class FrozenInput:
    """A prescription with given (y, y', y'') at every time (open-loop checks at one instant)."""

    def __init__(self, y, yd, ydd=None):
        self.y, self.yd = np.asarray(y, dtype=np.float64), np.asarray(yd, dtype=np.float64)
        self.ydd = np.zeros_like(self.y) if ydd is None else np.asarray(ydd, dtype=np.float64)

    def at(self, t):
        return self.y, self.yd, self.ydd


def _full_inertia_into(m, d, M) -> np.ndarray:
    """Dense mass matrix into M (nv, nv)."""
    try:
        mujoco.mj_fullM(m, d, M)  # MuJoCo >= 3.3: (m, d, dst)
    except TypeError:  # pragma: no cover - older bindings: (m, dst, qM)
        mujoco.mj_fullM(m, M, d.qM)
    return M


@dataclass
class SpinningRotorPlant(MujocoPlant):
    """The airframe with propeller bodies of inertia J_r spinning on hinges and servo hinges
    that move, their joint trajectories prescribed: MuJoCo's multibody dynamics then produces the
    propellers' whole reaction on the body (gyroscopic moment, spin-up reaction, servo-tilt terms).

    Prescribed motion. At every RK4 stage (``mjcb_control``, which MuJoCo calls inside each
    stage's forward pass, with the stage time in ``d.time``) the joint torques lambda of the
    servo and spin hinges are solved from the KKT system

        [ M   -S^T ] [qacc  ]   [f]      f = qfrc_passive + qfrc_actuator - qfrc_bias
        [ C    0   ] [lambda] = [r]      (MuJoCo's own mass matrix, bias and actuator forces)

    so that the accelerations MuJoCo then computes, qacc = M^-1 (f + S^T lambda), satisfy the
    prescription C qacc = r exactly (to round-off): servo hinges qacc = y''(t) of the lag;
    spin hinges (``spin='absolute'``, the default) d/dt (z_n . omega_prop,n) = s_n omega_n'(t),
    i.e. the propeller's absolute angular velocity about its axis is s_n omega_n(t), which is
    the propeller momentum J_r s_n omega_n a_n that omnijax's h describes; with
    ``spin='relative'`` the hinge rate itself is s_n omega_n (what an ESC regulates), and MuJoCo
    then also carries J_r (a_n . omega_B) a_n, a 4 J_r / J = 0.7 % extra inertia about the rotor
    axes that omnijax neglects. lambda is an internal torque pair (hinge child/parent): it
    cannot change the total momentum. At the start of every step the joint positions and rates
    are reset to the exact y(t_k), y'(t_k) (the integrated ones differ by RK4's O(h^5)), so the
    only error of the prescription is RK4's own stage error, the same order as the body's.

    Motor torque and drag. Thrust k_f omega^2 and the aerodynamic drag torque -s_n k_m omega^2
    along z_n act on the *propeller* (site actuator on ``prop{n}``); the spin hinge's lambda
    is the motor torque, s_n (k_m omega^2 + J_r omega') plus small coupling terms, and its
    reaction on the body is the drag torque of omnijax plus the spin-up reaction
    -J_r s_n omega_n' a_n, each counted once. (A motor torque s_n (k_m omega^2 + J_r omega') on top
    of a drag torque applied to the body would count the drag twice.)

    Armature of the servo hinges (default 1e-3 kg m^2; the carriers are near-massless) only
    conditions M: with the hinge accelerations prescribed it enters lambda (armature * qacc, which
    ``last_lambda`` removes again) and nothing else; the spin hinges have none (their inertia is J_r).
    ``transverse_inertia``: the propellers' inertia about their transverse axes (default 1e-14,
    omnijax neglects it; 'disc' gives the physical thin disc J_r/2); it is written into the
    compiled model since MJCF refuses A + B < C.
    """

    spin: str = "absolute"
    servos: tuple = ()  # ((qpos adr, dof adr, index into u), ...)
    spins: tuple = ()  # ((qpos adr, dof adr, rotor n, prop body id), ...)
    y: np.ndarray | None = None  # actuator output at data.time
    prescription: object = None
    last_lambda: np.ndarray | None = None  # servo torques then motor torques at the last stage

    @classmethod
    def create(cls, cfg, params, *, spin: str = "absolute", transverse_inertia=1e-14, armature: float = 1e-3,
               **kw) -> SpinningRotorPlant:
        if spin not in ("absolute", "relative"):
            raise ValueError(f"spin must be 'absolute' or 'relative', got {spin!r}")
        name = config_name(cfg)
        j_spin = float(np.asarray(params.J_r, dtype=np.float64))
        model = build_model(name, params, spinning_rotors=True, armature=armature, **kw)
        t_in = j_spin / 2 if transverse_inertia == "disc" else float(transverse_inertia)
        n_r = airframe(name).n_rotors
        for n in range(n_r):
            b = model.body(f"prop{n + 1}")
            if not np.allclose(model.body_iquat[b.id], [1, 0, 0, 0]):
                raise RuntimeError("propeller inertia frame is not the body frame")
            model.body_inertia[b.id] = [t_in, t_in, j_spin]
        out = cls(name, model, mujoco.MjData(model), float(np.asarray(params.k_f)), spin=spin)
        out.servos = tuple(out.hinge_addr())
        spins = []
        for n in range(n_r):
            j = model.joint(f"spin{n + 1}")
            spins.append((int(j.qposadr[0]), int(j.dofadr[0]), n, int(model.body(f"prop{n + 1}").id)))
        out.spins = tuple(spins)
        out._prepare()
        return out

    # -- joint prescription
    def _prepare(self) -> None:
        """Index arrays and the constant parts of the KKT matrix (once per model)."""
        self._servo_dof = np.array([da for _, da, _ in self.servos], dtype=int)
        self._servo_u = np.array([idx for _, _, idx in self.servos], dtype=int)
        self._spin_dof = np.array([da for _, da, _, _ in self.spins], dtype=int)
        self._spin_body = [bid for _, _, _, bid in self.spins]
        self._s = np.asarray(self.frame.spin, dtype=np.float64)  # rotor n spins about +s_n z_n
        self._A = np.concatenate([self._servo_dof, self._spin_dof])
        nv, na = self.model.nv, len(self._A)
        K = np.zeros((nv + na, nv + na))
        K[self._A, nv + np.arange(na)] = -1.0
        K[nv + np.arange(na), self._A] = 1.0  # servo rows, and spin rows in 'relative' mode
        self._K, self._rhs = K, np.zeros(nv + na)
        self._M = np.zeros((nv, nv))
        self._jac = np.zeros((3, nv))
        chains = []  # dofs from each spin hinge to the root (MuJoCo's cacc = sum cdof qacc + cdof_dot qvel)
        for da in self._spin_dof:
            chain, j = [], int(da)
            while j >= 0:
                chain.append(j)
                j = int(self.model.dof_parentid[j])
            chains.append(np.array(chain))
        self._chains = chains

    @property
    def prescribed_dofs(self) -> np.ndarray:
        return self._A

    def _axis_rate_row(self, bid):
        """(a, jacr) of propeller body ``bid``: a its world spin axis, omega_prop = jacr qvel."""
        mujoco.mj_jacBody(self.model, self.data, None, self._jac, bid)
        return self.data.xmat[bid].reshape(3, 3)[:, 2].copy(), self._jac

    def reset_joints(self, y, yd) -> None:
        """Servo hinges at y, y'; spin hinges so that the spin rate is s_n y_n (see ``spin``)."""
        m, d = self.model, self.data
        for qa, da, idx in self.servos:
            d.qpos[qa] = y[idx]
            d.qvel[da] = yd[idx]
        for qa, da, n, _ in self.spins:
            d.qpos[qa] = np.mod(d.qpos[qa], 2 * np.pi)
            d.qvel[da] = self._s[n] * y[n]
        if self.spin == "absolute":
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            for _, da, n, bid in self.spins:
                a, jacr = self._axis_rate_row(bid)
                d.qvel[da] = 0.0
                d.qvel[da] = self._s[n] * y[n] - a @ (jacr @ d.qvel)  # a . (spin hinge axis) = 1

    def _callback(self, m, d) -> None:
        y, yd, ydd = self.prescription.at(d.time)
        d.ctrl[:] = self.k_f * y[0:self.n_rotors] ** 2
        d.qfrc_applied[:] = 0.0
        mujoco.mj_fwdActuation(m, d)  # qfrc_actuator of this ctrl (MuJoCo recomputes the same next)
        nv, ns = m.nv, len(self._servo_dof)
        K, rhs = self._K, self._rhs
        rhs[:nv] = d.qfrc_passive + d.qfrc_actuator - d.qfrc_bias
        rhs[nv:nv + ns] = ydd[self._servo_u]  # servo hinges: qacc = y''
        rhs[nv + ns:] = self._s * yd[0:self.n_rotors]  # spin: (hinge, or absolute axial) acceleration = s_n omega_n'
        if self.spin == "absolute":  # a . alpha_prop = a . (jacr qacc + sum_chain cdof_dot qvel) = s_n omega_n'
            for i, (bid, chain) in enumerate(zip(self._spin_body, self._chains)):
                a, jacr = self._axis_rate_row(bid)
                K[nv + ns + i, :nv] = a @ jacr
                rhs[nv + ns + i] -= a @ (d.cdof_dot[chain, 0:3].T @ d.qvel[chain])
        _full_inertia_into(m, d, self._M)
        K[:nv, :nv] = self._M
        z = np.linalg.solve(K, rhs)
        A = self._A
        d.qfrc_applied[A] = z[nv:]
        # joint torques of the servos and motors (the armature's share, armature * qacc, removed)
        self.last_lambda = z[nv:] - m.dof_armature[A] * z[:nv][A]

    def _with_callback(self, fn):
        mujoco.set_mjcb_control(self._callback)
        try:
            return fn()
        finally:
            mujoco.set_mjcb_control(None)

    # -- state and inputs
    def set_state(self, x, y=None, yd=None) -> None:
        """Body state x12, actuator output y (nu,) and its rate yd (default 0)."""
        super().set_state(x)
        if y is not None:
            self.y = np.asarray(y, dtype=np.float64).copy()
        if self.y is None:
            raise ValueError("the actuator output y must be given once")
        yd = np.zeros_like(self.y) if yd is None else np.asarray(yd, dtype=np.float64)
        self.reset_joints(self.y, yd)

    def accelerations(self, x, u, u_dot=None, u_ddot=None) -> np.ndarray:
        """x_ddot (6,) from mj_forward at body state x, actuator output u and rates u_dot."""
        u = np.asarray(u, dtype=np.float64)
        u_dot = np.zeros_like(u) if u_dot is None else np.asarray(u_dot, dtype=np.float64)
        self.set_state(x, u, u_dot)
        self.prescription = FrozenInput(u, u_dot, u_ddot)
        self._with_callback(lambda: mujoco.mj_forward(self.model, self.data))
        return self.euler_accelerations(x)

    def step(self, u_c, tau=0.02, substeps: int = 1) -> None:
        """One control period of ``substeps`` MuJoCo steps with command u_c held and the
        actuators following the exact lag from the current output y."""
        u_c = np.asarray(u_c, dtype=np.float64)
        if u_c.shape != (self.nu,):
            raise ValueError(f"u must have shape ({self.nu},) for {self.cfg_name}, got {u_c.shape}")
        seg = LagSegment(self.data.time, u_c, self.y, tau)
        self.prescription = seg

        def run():
            for _ in range(int(substeps)):
                y, yd, _ = seg.at(self.data.time)
                self.reset_joints(y, yd)
                mujoco.mj_step(self.model, self.data)

        self._with_callback(run)
        self.y = seg.at(self.data.time)[0]

    # -- diagnostics
    def joint_rates(self):
        """(servo hinge qvel, spin rates z_n . omega_prop,n) after a forward pass."""
        servo = np.array([self.data.qvel[da] for _, da, _ in self.servos])
        spin = []
        for _, _, _, bid in self.spins:
            a, jacr = self._axis_rate_row(bid)
            spin.append(a @ (jacr @ self.data.qvel))
        return servo, np.array(spin)

    def total_momentum(self):
        """(linear, angular about the system CoM) momentum of body + rotors, world frame, at the
        current qpos, qvel (mj_step leaves the kinematics of its last RK4 stage: recomputed)."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        mujoco.mj_subtreeVel(m, d)
        b = self.model.body("body").id
        return d.subtree_linvel[b] * m.body_subtreemass[b], d.subtree_angmom[b].copy()
