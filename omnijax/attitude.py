"""The attitude representation of the plant state, a static option of a cell (``sim.attitude``).

- ``euler`` (default, the paper's): x = [p, o, p', o'] (12,), o the Z-Y-X angles; the Euler
  kinematics are singular at theta = +-90 deg, where a draw stops as 'singular_attitude'.
- ``so3``: x = [p, q, p', omega_B] (13,), q the unit quaternion (``omnijax.quaternion``); every
  attitude is reachable, the quaternion is renormalised after each plant step, and the
  controllers use their SO(3) laws (``wrench_so3``: a sliding surface on the rotation error
  vector, docs/SO3.md). The attitude error is the rotation angle between R and R_d.

The reference stays the paper's family of Z-Y-X angles o_d(t): on SO(3) it is read as
R_d = R_O(o_d)^T with omega_d = W(o_d) o_d' (``quaternion.desired``), smooth at every angle.
"""
import jax.numpy as jnp

from . import elementary, frames, plant, quaternion

ATTITUDES = ("euler", "so3")


def state_size(attitude: str) -> int:
    return 12 if attitude == "euler" else 13


def initial_state(attitude: str, pose, pose_dot):
    """x(0) on the reference pose and its rate."""
    if attitude == "euler":
        return jnp.concatenate([pose, pose_dot])
    o, o_dot = pose[3:6], pose_dot[3:6]
    return jnp.concatenate([pose[0:3], quaternion.from_euler(o), pose_dot[0:3], frames.W(o) @ o_dot])


def errors(attitude: str, x, pose):
    """(|p - p_d|, attitude error): |o - o_d| (Euler), or the rotation angle from R_d to R (so3)."""
    e_p = jnp.linalg.norm(x[0:3] - pose[0:3])
    if attitude == "euler":
        return e_p, jnp.linalg.norm(x[3:6] - pose[3:6])
    return e_p, quaternion.angle(x[3:7], quaternion.from_euler(pose[3:6]))


def singular(attitude: str, min_cos_theta, x):
    """Whether the attitude kinematics are singular at x (never on SO(3))."""
    if attitude == "euler":
        return jnp.abs(elementary.cos(x[4])) < min_cos_theta
    return jnp.zeros((), bool)


def derivative(attitude: str):
    """The plant's x' = f(p, x, act, a_d, M_d) in this representation."""
    return plant.state_derivative_actuated if attitude == "euler" else plant.state_derivative_so3


def exchange(attitude: str):
    """The body's share of a jump dh of the rotors' momentum, (p, x, dh) -> x."""
    return plant.momentum_exchange if attitude == "euler" else plant.momentum_exchange_so3


def project(attitude: str, x):
    """Back onto the state manifold after a step: |q| = 1 (so3); Euler states are unchanged."""
    if attitude == "euler":
        return x
    return jnp.concatenate([x[0:3], quaternion.normalize(x[3:7]), x[7:13]])


def euler_angles(attitude: str, x):
    """(phi, theta, psi) of a state, for output."""
    return x[3:6] if attitude == "euler" else quaternion.to_euler(x[3:7])
