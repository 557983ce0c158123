"""omnijax.elementary against float64 NumPy: the float32 polynomials' error, their special values,
and that float64 is jnp's own."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from omnijax import elementary, precision

ULP1 = float(np.spacing(np.float32(1.0)))  # 1.19e-7


def test_sincos_float32_within_one_ulp_of_one():
    x = np.concatenate([np.linspace(-8192.0, 8192.0, 1_000_001), np.linspace(-7.0, 7.0, 1_000_001),
                        np.arange(-64, 65) * np.pi / 4]).astype(np.float32)
    s, c = jax.jit(elementary.sincos)(x)
    xd = x.astype(np.float64)
    assert np.asarray(s).dtype == np.float32
    err_s = np.max(np.abs(np.asarray(s, np.float64) - np.sin(xd)))
    err_c = np.max(np.abs(np.asarray(c, np.float64) - np.cos(xd)))
    assert err_s < ULP1 and err_c < ULP1, (err_s, err_c)
    # small angles keep their relative accuracy (sin x ~ x)
    tiny = np.float32(10.0) ** np.arange(-30, -2, dtype=np.float32)
    st, ct = elementary.sincos(jnp.asarray(tiny))
    np.testing.assert_allclose(np.asarray(st), np.sin(tiny.astype(np.float64)), rtol=2 * ULP1)
    assert np.all(np.asarray(ct) <= 1.0)


def test_atan2_float32_within_three_ulp():
    rng = np.random.default_rng(7)
    n = 500_000
    y = (rng.standard_normal(n) * 10.0 ** rng.uniform(-6, 4, n)).astype(np.float32)
    x = (rng.standard_normal(n) * 10.0 ** rng.uniform(-6, 4, n)).astype(np.float32)
    a = np.asarray(jax.jit(elementary.atan2)(y, x), np.float64)
    ref = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    ulp = np.spacing(np.abs(ref).astype(np.float32)).astype(np.float64)
    assert np.max(np.abs(a - ref) / ulp) <= 3.0


@pytest.mark.parametrize("y", [0.0, -0.0, 1.0, -1.0])
@pytest.mark.parametrize("x", [0.0, -0.0, 1.0, -1.0])
def test_atan2_signed_zeros_and_axes_as_numpy(y, x):
    """Signed zeros, the axes and the diagonals: the float64 result rounded to float32 (correctly
    rounded here; numpy 2.4's float32 arctan2 gives pi/4 one ulp low)."""
    got = float(elementary.atan2(jnp.float32(y), jnp.float32(x)))
    want = float(np.float32(np.arctan2(np.float64(y), np.float64(x))))
    assert got == want and np.signbit(got) == np.signbit(want)


def test_non_finite_inputs_give_nan():
    s, c = elementary.sincos(jnp.array([np.inf, -np.inf, np.nan], jnp.float32))
    assert np.all(np.isnan(np.asarray(s))) and np.all(np.isnan(np.asarray(c)))
    assert np.isnan(float(elementary.atan2(jnp.float32(np.nan), jnp.float32(1.0))))
    assert np.isnan(float(elementary.atan2(jnp.float32(1.0), jnp.float32(np.nan))))


def test_float64_is_jnp():
    with precision.x64():
        x = jnp.linspace(-20.0, 20.0, 10_001, dtype=jnp.float64)
        s, c = elementary.sincos(x)
        assert s.dtype == jnp.float64
        np.testing.assert_array_equal(np.asarray(s), np.asarray(jnp.sin(x)))
        np.testing.assert_array_equal(np.asarray(c), np.asarray(jnp.cos(x)))
        np.testing.assert_array_equal(np.asarray(elementary.atan2(x, 1.5 - x)), np.asarray(jnp.arctan2(x, 1.5 - x)))
