"""Fixed-step integration: classical RK4 for the rigid body, exact steps for first-order lags."""
import jax.numpy as jnp


def rk4_step(f, x, dt):
    """One classical Runge-Kutta step of x' = f(x), error O(dt^5) per step."""
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def lag_gain(dt, tau):
    """1 - exp(-dt/tau): the exact zero-order-hold step of y' = (u - y)/tau (NOTES point 4).
    tau = 0 gives 1 (no lag)."""
    tau = jnp.asarray(tau)
    safe = jnp.where(tau > 0, tau, 1.0)
    return jnp.where(tau > 0, -jnp.expm1(-dt / safe), 1.0)


def lag_step(y, u, gain):
    """y += (1 - exp(-dt/tau)) (u - y), exact for u held over the step."""
    return y + gain * (u - y)
