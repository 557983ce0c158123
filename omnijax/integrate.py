"""Fixed-step integration: classical RK4 for the rigid body, with inputs evaluated at the
stage times. A state may be an array or a tuple of components (any pytree of arrays)."""
import jax


def rk4_step(f, x, dt):
    """One classical Runge-Kutta step of x' = f(x), error O(dt^5) per step."""
    return rk4_step_inputs(lambda y, _: f(y), x, dt, None, None, None)


def rk4_step_inputs(f, x, dt, u0, u_half, u1, k1=None):
    """One RK4 step of x' = f(x, u(t)) with u known at the stage times t0, t0 + dt/2, t0 + dt:
    fourth order when u(t) is smooth over the step. ``k1``: f(x, u0), when the caller has it
    (computed with what it already knows of x)."""
    def along(k, h):  # x + h k, leaf by leaf
        return jax.tree.map(lambda a, b: a + h * b, x, k)

    k1 = f(x, u0) if k1 is None else k1
    k2 = f(along(k1, 0.5 * dt), u_half)
    k3 = f(along(k2, 0.5 * dt), u_half)
    k4 = f(along(k3, dt), u1)
    return jax.tree.map(lambda x, k1, k2, k3, k4: x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4), x, k1, k2, k3, k4)


def simpson(f0, f_half, f1, dt):
    """Integral over one step from the values at t0, t0 + dt/2, t0 + dt (the RK4 quadrature)."""
    return (dt / 6.0) * (f0 + 4.0 * f_half + f1)
