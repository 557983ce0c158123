"""Dryden turbulence (omnijax.turbulence): MIL-F-8785C scales, exact discretization against Van Loan
(scipy expm), stationary variance and PSD of long runs against theory, determinism and batching.

Statistical tolerances are 5 standard deviations of the estimator, computed from the analytic
correlation functions; the keys are fixed, so the tests are deterministic. Each statistical check
is paired with a wrong model (wrong sigma or L) that must fall outside the same tolerance."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl
from scipy import integrate, signal

from omnijax import turbulence as T

DT = 0.01  # s, the default disturbance rate of 100 Hz
CASE = dict(w20=T.INTENSITY_W20["moderate"], altitude=5.0, airspeed=20.0, dt=DT)  # tau_u 0.0055, tau_w 0.04
B, N = 512, 2**14  # independent stationary runs x samples each (8.4 M samples per component)
COMP = ("u", "v", "w")


def _R(comp, sigma, L, V, t):
    """MIL-HDBK-1797 Dryden correlation functions: R_u = s^2 e^{-x}, R_{v,w} = s^2 e^{-x} (1 - x/2), x = V t / L."""
    x = V * np.asarray(t) / L
    return sigma**2 * np.exp(-x) * (1.0 if comp == "u" else 1.0 - 0.5 * x)


def _van_loan(A, BBt, dt):
    """Reference (Phi, Q_d) of x' = A x + noise with intensity B B^T: expm of the Van Loan block matrix."""
    n = A.shape[0]
    F = sl.expm(np.block([[-A, BBt], [np.zeros((n, n)), A.T]]) * dt)
    Phi = F[n:, n:].T
    return Phi, Phi @ F[:n, n:]


# ---------------------------------------------------------------- scales

def test_scales_hand_computed():
    # h = 10 m = 32.8084 ft, d = 0.177 + 0.000823 h = 0.204001, W20 = 15 kt = 7.71667 m/s:
    # sigma_w = 0.771667, sigma_u = sigma_w / d^0.4 = 1.45739, L_u = h / d^1.2 = 221.02 ft = 67.366 m, L_w = 10 m
    got = T.scales(T.INTENSITY_W20["light"], 10.0)
    ref = (1.45739, 1.45739, 0.771667, 67.366, 67.366, 10.0)
    for name, g, r in zip(("sigma_u", "sigma_v", "sigma_w", "L_u", "L_v", "L_w"), got, ref):
        assert float(g) == pytest.approx(r, rel=2e-5), name
    # 1000 ft: d = 1 exactly, so sigma_u = sigma_w and L_u = L_w = 304.8 m; clamped above and below
    s_u, _, s_w, L_u, _, L_w = T.scales(10.0, np.array([304.8, 2000.0, 0.0, -5.0]))
    np.testing.assert_allclose(s_u[:2], s_w[:2], rtol=1e-12, err_msg="sigma_u at >= 1000 ft")
    np.testing.assert_allclose(L_u[:2], 304.8, rtol=1e-12, err_msg="L_u at >= 1000 ft")
    np.testing.assert_allclose(L_w, [304.8, 304.8, 3.048, 3.048], rtol=1e-12, err_msg="L_w clamp [10, 1000] ft")
    assert T.INTENSITY_W20["severe"] == pytest.approx(45 * 0.514444, rel=1e-6)


def test_scales_traced():
    alt = jnp.array([3.0, 10.0, 100.0, 290.0])
    w20 = jnp.array([5.0, 7.0, 9.0, 11.0])
    got = jax.jit(jax.vmap(T.scales))(w20, alt)
    for i in range(4):
        eager = T.scales(float(w20[i]), float(alt[i]))
        for g, e in zip(got, eager):
            assert float(g[i]) == pytest.approx(float(e), rel=1e-12)


# ---------------------------------------------------------------- exact discretization

TAUS = (1e-4, 1e-3, 1e-2, 0.1, 0.4999, 0.5001, 1.0, 2.0)


@pytest.mark.parametrize("tau", TAUS)
def test_double_pole_closed_form_vs_van_loan(tau):
    # unit-covariance coordinates, a = 1/s, dt = tau: A = a [[0, 1], [-1, -2]], intensity 4 a e2 e2^T
    A = tau * np.array([[0.0, 1.0], [-1.0, -2.0]])
    Phi, Q = _van_loan(A, np.diag([0.0, 4.0 * tau]), 1.0)
    A_d, G = (np.asarray(m) for m in T._double_pole(jnp.float64(tau)))
    np.testing.assert_allclose(A_d, Phi, rtol=1e-12, atol=1e-15, err_msg="A_d")
    assert G[0, 1] == 0.0, "G_d lower triangular"
    np.testing.assert_allclose(G @ G.T, Q, rtol=1e-9, atol=1e-15 * np.abs(Q).max(), err_msg="Q_d")
    # a 1e-6 error in tau would be seen: the tolerance is meaningful
    A_bad, G_bad = (np.asarray(m) for m in T._double_pole(jnp.float64(tau * (1 + 1e-6))))
    assert not np.allclose(G_bad @ G_bad.T, Q, rtol=1e-9, atol=1e-15 * np.abs(Q).max())


@pytest.mark.parametrize("tau", (1e-7, 1e-5, 1e-3, 0.05, 0.3, 0.5, 0.7, 3.0))
def test_closed_form_float32(tau):
    """float32 closed forms keep ~1e-7 relative accuracy on every entry (no cancellation)."""
    for f32, f64 in zip(T._double_pole(jnp.float32(tau)), T._double_pole(jnp.float64(tau))):
        f32, f64 = np.asarray(f32, np.float64), np.asarray(f64)
        nz = f64 != 0
        assert np.max(np.abs(f32 - f64)[nz] / np.abs(f64[nz])) < 1e-6
    g32, g64 = (float(g) for g in (T._first_order(jnp.float32(tau))[1], T._first_order(jnp.float64(tau))[1]))
    assert g32 == pytest.approx(g64, rel=1e-6)
    # the naive Q_d = I - A_d A_d^T in float32 fails the same test at small tau
    if tau <= 1e-3:
        A32 = np.asarray(T._double_pole(jnp.float32(tau))[0])
        q11_naive = float(1.0 - (A32 @ A32.T)[0, 0])
        q11 = float((lambda G: (G @ G.T)[0, 0])(np.asarray(T._double_pole(jnp.float64(tau))[1])))
        assert abs(q11_naive - q11) / q11 > 1e-6


def test_make_filter_realizes_the_transfer_functions():
    """Each component of make_filter reproduces, at lags k dt, the autocovariance of the continuous
    output of H(s) (scipy tf2ss realization, one-sided unit white noise = intensity pi, Van Loan)
    and the MIL-HDBK-1797 correlation functions; components are uncorrelated."""
    f = T.make_filter(**CASE, dtype=jnp.float64)
    A_d, G_d, C = (np.asarray(m) for m in (f.A_d, f.G_d, f.C))
    np.testing.assert_allclose(A_d @ A_d.T + G_d @ G_d.T, np.eye(5), atol=1e-14, err_msg="stationary cov = I")
    V, lags = float(f.V), np.arange(0, 400, 7)
    cov = np.stack([C @ np.linalg.matrix_power(A_d, k) @ C.T for k in lags])  # (K, 3, 3), P_stationary = I
    for i, c in enumerate(COMP):
        s, L = float(f.sigma[i]), float(f.L[i])
        if c == "u":
            num, den = [s * math.sqrt(2 * L / (math.pi * V))], [L / V, 1.0]
        else:
            k = s * math.sqrt(L / (math.pi * V))
            num, den = [k * math.sqrt(3) * L / V, k], [(L / V) ** 2, 2 * L / V, 1.0]
        Ac, Bc, Cc, _ = signal.tf2ss(num, den)
        Qc = math.pi * Bc @ Bc.T
        Phi, _ = _van_loan(Ac, Qc, DT)
        P = sl.solve_continuous_lyapunov(Ac, -Qc)
        ref = np.array([(Cc @ np.linalg.matrix_power(Phi, k) @ P @ Cc.T).item() for k in lags])
        np.testing.assert_allclose(cov[:, i, i], ref, rtol=1e-9, atol=1e-12, err_msg=f"R_{c} vs H_{c}(s)")
        np.testing.assert_allclose(cov[:, i, i], _R(c, s, L, V, lags * DT), rtol=1e-9, atol=1e-12,
                                   err_msg=f"R_{c} vs MIL-HDBK-1797")
    off = cov - np.einsum("kii,ij->kij", cov, np.eye(3))
    assert np.abs(off).max() == 0.0, "components independent"


def test_airspeed_floor():
    lo = T.make_filter(10.0, 20.0, 0.0, DT)
    ref = T.make_filter(10.0, 20.0, T.V_MIN, DT)
    assert float(lo.V) == T.V_MIN
    np.testing.assert_array_equal(np.asarray(lo.A_d), np.asarray(ref.A_d))
    assert bool(jnp.all(jnp.isfinite(lo.G_d)))


# ---------------------------------------------------------------- long runs: variance and PSD

@pytest.fixture(scope="module")
def runs():
    """(B, N, 3) float32 gusts of B independent runs, each started in the stationary distribution."""
    f = T.make_filter(**CASE)  # float32, the production dtype
    keys = jax.random.split(jax.random.PRNGKey(20240611), B)
    g = jax.jit(jax.vmap(T.gust_sequence, (None, 0, None)), static_argnums=2)(f, keys, N)
    return f, np.asarray(g, np.float64)


def _sum_rho2(comp, tau, n):
    """sum_{|l| < n} (1 - |l|/n) rho(l)^2: Var(mean of y^2) = 2 sigma^4 / (n_runs n) * this (Gaussian)."""
    x = tau * np.arange(n)
    rho = np.exp(-x) * (1.0 if comp == "u" else 1.0 - 0.5 * x)
    w = (1.0 - np.arange(n) / n) * rho**2
    return 2.0 * w.sum() - w[0]


def test_stationary_variance(runs):
    f, g = runs
    for i, c in enumerate(COMP):
        s, tau = float(f.sigma[i]), float(f.V * f.dt / f.L[i])
        ratio = np.mean(g[:, :, i] ** 2) / s**2
        sd = math.sqrt(2.0 * _sum_rho2(c, tau, N) / (B * N))  # n_eff = B N / sum rho^2 (~ 46 k for u)
        assert abs(ratio - 1.0) < 5 * sd, f"var_{c}/sigma^2 = {ratio:.4f}, 5 sd = {5 * sd:.4f}"
        assert abs(ratio / 1.05**2 - 1.0) > 5 * sd, f"a 5 % error in sigma_{c} would pass"
    corr = np.mean(g[:, :, 0] * g[:, :, 2]) / float(f.sigma[0] * f.sigma[2])
    assert abs(corr) < 5 * math.sqrt(_sum_rho2("u", float(f.V * f.dt / f.L[0]), N) / (B * N)), "u, w independent"


def test_no_start_up_transient(runs):
    """The first sample, over the B runs, already has variance sigma^2 (stationary initial state;
    a zero initial state would give 0, and sigma^2 (1 - e^{-2 tau k}) after k steps)."""
    f, g = runs
    ratio = np.mean(g[:, 0] ** 2, axis=0) / np.asarray(f.sigma, np.float64) ** 2
    assert np.all(np.abs(ratio - 1) < 5 * math.sqrt(2 / B)), ratio


def _psd_aliased(omega, comp, sigma, L, V, dt, M=200):
    """PSD of the samples: sum_m psd(|omega + m omega_s|), |m| <= M, plus the 1/omega^2 tail beyond."""
    ws = 2 * math.pi / dt
    m = np.arange(-M, M + 1)[None, :]
    s = np.asarray(T.psd(np.abs(omega[:, None] + m * ws), sigma, L, V, comp)).sum(axis=1)
    c_inf = sigma**2 * (2.0 if comp == "u" else 3.0) * V / (math.pi * L)  # psd ~ c_inf / omega^2
    x = omega / ws
    return s + c_inf / ws**2 * (1 / (M + 0.5 + x) + 1 / (M + 0.5 - x))


def _band_ratios(P, ref, k_lo, k_hi, n_bands=30):
    """Mean of P/ref over log-spaced bands of >= 8 bins, and the sd of each mean for B averaged
    Hann periodograms: bins k, k+1, k+2 have correlation 4/9, 1/36, so Var = (M + 8/9 (M-1) + (M-2)/18) / (M^2 B)."""
    growth, out, a = (k_hi / k_lo) ** (1 / n_bands), [], k_lo
    while a + 8 <= k_hi:
        b = min(max(a + 8, int(a * growth)), k_hi)
        M = b - a
        sd = math.sqrt((M + 8 / 9 * (M - 1) + (M - 2) / 18) / (M * M * B))
        out.append((a, b, np.mean(P[a:b] / ref[a:b]), sd))
        a = b
    return out


@pytest.mark.parametrize("comp", COMP)
def test_psd_matches_mil_spectrum(runs, comp):
    """Averaged Hann periodogram of B stationary runs vs the analytic MIL-F-8785C PSD, aliased at
    the 100 Hz sampling (aliasing is 3.4 % at 1/5 Nyquist, 75 % at 0.8 Nyquist), from 0.04 rad/s
    (below the u corner V/L_u = 0.55 rad/s) to 0.8 Nyquist. Hann leakage bias < 1.5e-3 there (exact
    windowed expectation), allowed 2e-3."""
    f, g = runs
    i = COMP.index(comp)
    s, L, V = float(f.sigma[i]), float(f.L[i]), float(f.V)
    w = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(N) / N)
    X = np.fft.rfft(g[:, :, i] * w, axis=1)
    P = np.mean(np.abs(X) ** 2, axis=0) * 2 * DT / np.sum(w**2) / (2 * math.pi)  # one-sided, per rad/s
    omega = 2 * math.pi * np.fft.rfftfreq(N, DT)
    k_lo, k_hi = 2, int(0.8 * (N // 2))
    ref = np.zeros_like(omega)
    ref[k_lo:k_hi] = _psd_aliased(omega[k_lo:k_hi], comp, s, L, V, DT)
    bands = _band_ratios(P, ref, k_lo, k_hi)
    worst = max(abs(r - 1) / (5 * sd + 2e-3) for _, _, r, sd in bands)
    assert worst < 1, [(round(omega[a], 3), round(r, 4), round(5 * sd, 4)) for a, _, r, sd in bands]
    # the same test rejects a 30 % error in L
    ref_bad = np.zeros_like(omega)
    ref_bad[k_lo:k_hi] = _psd_aliased(omega[k_lo:k_hi], comp, s, 1.3 * L, V, DT)
    assert max(abs(r - 1) / (5 * sd + 2e-3) for _, _, r, sd in _band_ratios(P, ref_bad, k_lo, k_hi)) > 1


@pytest.mark.parametrize("comp", COMP)
def test_psd_function(comp):
    """psd integrates to sigma^2 over [0, inf) (one-sided) and equals |H(j omega)|^2."""
    s, L, V = 1.3, 40.0, 7.0
    integral, _ = integrate.quad(lambda om: float(T.psd(om, s, L, V, comp)), 0.0, np.inf, epsabs=0, epsrel=1e-10)
    assert integral == pytest.approx(s**2, rel=1e-8), "one-sided: a two-sided PSD would give sigma^2 / 2"
    jw = 1j * np.geomspace(1e-3, 1e3, 50)
    H = (s * np.sqrt(2 * L / (np.pi * V)) / (1 + L / V * jw) if comp == "u"
         else s * np.sqrt(L / (np.pi * V)) * (1 + np.sqrt(3) * L / V * jw) / (1 + L / V * jw) ** 2)
    np.testing.assert_allclose(np.asarray(T.psd(jw.imag, s, L, V, comp)), np.abs(H) ** 2, rtol=1e-12)
    with pytest.raises(ValueError, match="component"):
        T.psd(1.0, s, L, V, "x")


# ---------------------------------------------------------------- determinism and batching

def test_determinism_vmap_and_no_retrace():
    traces = []

    def draw(w20, alt, V, key):
        traces.append(1)
        return T.gust_sequence(T.make_filter(w20, alt, V, DT), key, 64)

    run = jax.jit(jax.vmap(draw))
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    w20, alt, V = jnp.full(4, 7.7), jnp.array([3.0, 10.0, 50.0, 200.0]), jnp.array([0.0, 1.0, 5.0, 15.0])
    a = np.asarray(run(w20, alt, V, keys))
    assert a.shape == (4, 64, 3) and a.dtype == np.float32 and np.all(np.isfinite(a))
    np.testing.assert_array_equal(a, np.asarray(run(w20, alt, V, keys)), err_msg="same key, same sequence")
    n_traces = len(traces)
    # a draw does not depend on its place in the batch; new traced values do not retrace
    rev = np.asarray(run(w20[::-1], alt[::-1], V[::-1], keys[::-1]))
    np.testing.assert_allclose(rev[::-1], a, rtol=1e-6, atol=1e-6, err_msg="batch order")
    other = np.asarray(run(w20 * 2, alt + 1, V + 1, jax.random.split(jax.random.PRNGKey(5), 4)))
    assert len(traces) == n_traces, "new values of traced leaves must not retrace"
    assert not np.allclose(other, a), "other keys, other sequences"
