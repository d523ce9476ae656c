"""First-order Markov processes (lunarnav.models.markov, paper eqs. 12-17)."""

import math

import numpy as np
import pytest
from scipy import integrate, stats

from lunarnav.models.markov import (
    distance_rate,
    markov_phi_q,
    markov_psd,
    markov_step,
    reciprocal_rates,
)

CONF = 0.999  # two-sided confidence of every statistical band below (seeded, no retries)


def distance_tau(d, speed):
    """Reference: the time constant ``tau = d / |v|`` of a distance-correlated process
    (eq. 13), ``inf`` at rest or for ``d = inf``."""
    d = np.asarray(d, dtype=float)
    v = abs(speed)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where((v == 0.0) | np.isinf(d), np.inf, d / v)


def _simulate(sigma, tau, dt, n, rng):
    """One long process started in steady state, shape (n,)."""
    phi, qd = markov_phi_q(np.array([sigma]), np.array([tau]), dt)
    z = rng.standard_normal(n)
    out = np.empty(n)
    p = np.array([sigma * z[0]])
    out[0] = p[0]
    for k in range(1, n):
        p = markov_step(p, phi, qd, z[k:k + 1])
        out[k] = p[0]
    return out, phi[0]


def _variance_band(n_samples, sigma):
    """Band for the variance about the known zero mean, n dof: chi2(n) sigma^2 / n."""
    lo, hi = stats.chi2.ppf([(1 - CONF) / 2, (1 + CONF) / 2], n_samples)
    return sigma**2 * lo / n_samples, sigma**2 * hi / n_samples


def test_steady_state_variance_chi2_band():
    """Step dt = tau/10 (phi = 0.905), 200 000 steps; sampled every 100 steps = 10 tau apart
    (correlation exp(-10) = 4.5e-5, negligible), i.e. 2000 independent samples."""
    sigma, tau, dt = 2.5, 30.0, 3.0
    x, _ = _simulate(sigma, tau, dt, 200_000, np.random.default_rng(12345))
    s = x[::100]
    lo, hi = _variance_band(s.size, sigma)
    var = np.mean(s**2)
    assert lo <= var <= hi, (lo, var, hi)
    # the mean is zero within its band
    assert abs(s.mean()) <= stats.norm.ppf((1 + CONF) / 2) * sigma / math.sqrt(s.size)


@pytest.mark.parametrize("seed", (7, 8))
def test_lag_autocorrelation_is_phi_power(seed):
    """Sample autocorrelation at lag k vs phi^k, with Bartlett's variance for an AR(1):
    var(r_k) ~ [(1 + phi^2)(1 - phi^(2k)) / (1 - phi^2) - 2 k phi^(2k)] / N.
    Four lags tested: Bonferroni-corrected band."""
    sigma, tau, dt, n = 1.0, 20.0, 2.0, 100_000
    x, phi = _simulate(sigma, tau, dt, n, np.random.default_rng(seed))
    assert phi == pytest.approx(math.exp(-0.1), rel=1e-15)
    lags = (1, 3, 10, 30)
    zc = stats.norm.ppf(1 - (1 - CONF) / (2 * len(lags)))
    c0 = np.mean(x * x)
    for k in lags:
        rk = np.mean(x[:-k] * x[k:]) / c0
        var = ((1 + phi**2) * (1 - phi ** (2 * k)) / (1 - phi**2) - 2 * k * phi ** (2 * k)) / n
        assert abs(rk - phi**k) <= zc * math.sqrt(var), (k, rk, phi**k)


def test_tau_much_smaller_than_step_is_white():
    """tau = 1e-3 s with dt = 2 s: phi = 0, qd = sigma^2 exactly; the sequence is white with
    variance sigma^2 (chi2 band) and no lag-1 correlation (band 1/sqrt(N))."""
    sigma = 33.0
    for tau in (1e-3, 1e-12, 1e-300, 0.0):
        phi, qd = markov_phi_q(np.array([sigma]), np.array([tau]), 2.0)
        assert phi[0] == 0.0 and qd[0] == sigma**2
    x, _ = _simulate(sigma, 1e-3, 2.0, 20_000, np.random.default_rng(99))
    lo, hi = _variance_band(x.size, sigma)
    assert lo <= np.mean(x**2) <= hi
    r1 = np.mean(x[:-1] * x[1:]) / np.mean(x * x)
    assert abs(r1) <= stats.norm.ppf((1 + CONF) / 2) / math.sqrt(x.size)


def test_tau_infinite_is_random_constant():
    phi, qd = markov_phi_q(np.array([0.7, 0.0]), np.array([np.inf, np.inf]), 5.0)
    np.testing.assert_array_equal(phi, [1.0, 1.0])
    np.testing.assert_array_equal(qd, [0.0, 0.0])
    p = np.array([0.123, -4.5])
    z = np.random.default_rng(3).standard_normal(2)
    np.testing.assert_array_equal(markov_step(p, phi, qd, z), p)
    np.testing.assert_array_equal(markov_psd(np.array([0.7]), np.array([np.inf])), [0.0])
    np.testing.assert_array_equal(reciprocal_rates(np.array([np.inf])), [0.0])


def test_discretization_is_exact():
    """qd equals int_0^dt exp(-2s/tau) * psd ds (psd = 2 sigma^2 / tau); steps compose:
    two steps of dt equal one of 2 dt in mean and variance; dt << tau keeps accuracy."""
    sigma = np.array([1.3, 0.02, 5.0])
    tau = np.array([10.0, 1e6, 0.5])
    dt = 0.8
    phi, qd = markov_phi_q(sigma, tau, dt)
    psd = markov_psd(sigma, tau)
    np.testing.assert_allclose(psd, 2 * sigma**2 / tau, rtol=1e-15)
    for k in range(3):
        ref, _ = integrate.quad(lambda s: math.exp(-2 * s / tau[k]) * psd[k], 0.0, dt,
                                epsabs=0, epsrel=1e-13)
        assert qd[k] == pytest.approx(ref, rel=1e-12)
        assert phi[k] == pytest.approx(math.exp(-dt / tau[k]), rel=1e-15)
    phi2, qd2 = markov_phi_q(sigma, tau, 2 * dt)
    np.testing.assert_allclose(phi * phi, phi2, rtol=1e-14)
    np.testing.assert_allclose(phi**2 * qd + qd, qd2, rtol=1e-13)
    # dt/tau = 1e-12: qd = sigma^2 * 2e-12 to full precision (no 1 - phi^2 cancellation)
    _, q_small = markov_phi_q(np.array([1.0]), np.array([1.0]), 1e-12)
    assert q_small[0] == pytest.approx(2e-12, rel=1e-11)
    np.testing.assert_array_equal(reciprocal_rates(tau), 1.0 / tau)


def test_terrain_state_at_half_hertz():
    # tau = 10 m / 50 m/s = 0.2 s over 2 s: phi = exp(-10)
    phi, qd = markov_phi_q(np.array([33.0]), distance_tau(np.array([10.0]), 50.0), 2.0)
    assert phi[0] == pytest.approx(math.exp(-10.0), rel=1e-14)
    assert qd[0] == pytest.approx(33.0**2 * (1 - math.exp(-20.0)), rel=1e-14)


def test_distance_rate_is_speed_over_distance():
    """Eq. 13 as a rate: ``|v| / d`` = 1 / distance_tau, 0 at rest and for d = inf."""
    assert distance_rate(10.0, 50.0) == 5.0
    assert distance_rate(np.inf, 50.0) == 0.0 and distance_rate(10.0, 0.0) == 0.0
    assert distance_rate(400e3, 1600.0) == pytest.approx(1.0 / distance_tau(np.array([400e3]),
                                                                            1600.0)[0], rel=1e-15)


def test_invalid_inputs_give_nan_not_exceptions():
    phi, qd = markov_phi_q(np.array([-1.0, 1.0, np.nan]), np.array([1.0, -1.0, 1.0]), 1.0)
    assert np.all(np.isnan(phi)) and np.all(np.isnan(qd))
    phi, qd = markov_phi_q(np.array([1.0]), np.array([1.0]), -1.0)
    assert np.isnan(phi[0]) and np.isnan(qd[0])
    phi, qd = markov_phi_q(np.array([1.0]), np.array([0.0]), 0.0)  # no time elapsed
    assert phi[0] == 1.0 and qd[0] == 0.0
    assert np.isnan(markov_psd(np.array([1.0]), np.array([-2.0]))[0])
    assert markov_psd(np.array([1.0]), np.array([0.0]))[0] == np.inf
    for bad in (-2.0, 0.0, np.nan):
        with pytest.raises(ValueError, match="tau must be positive"):
            reciprocal_rates([100.0, bad])


def test_kernels_equal_py_func():
    rng = np.random.default_rng(5)
    sigma = rng.uniform(0.1, 3.0, 6)
    tau = np.array([0.0, 1e-3, 1.0, 50.0, 1e8, np.inf])
    p, z = rng.normal(size=6), rng.normal(size=6)
    for args in ((sigma, tau, 0.5), (sigma, tau, 0.0)):
        for a, b in zip(markov_phi_q(*args), markov_phi_q.py_func(*args)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    phi, qd = markov_phi_q(sigma, tau, 0.5)
    np.testing.assert_allclose(markov_step(p, phi, qd, z), markov_step.py_func(p, phi, qd, z),
                               rtol=0, atol=1e-12)
    np.testing.assert_array_equal(markov_psd(sigma, tau), markov_psd.py_func(sigma, tau))


def test_distance_step_is_the_markov_step_of_tau_d_over_speed():
    from lunarnav.models.markov import markov_distance_step, markov_step_into

    rng = np.random.default_rng(5)
    for _ in range(50):
        sigma, d = 10.0 ** rng.uniform(-3, 2, 1), 10.0 ** rng.uniform(0, 6, 1)
        speed, dt = 10.0 ** rng.uniform(-2, 3), rng.uniform(0.01, 1.0)
        p, z = rng.standard_normal(1), rng.standard_normal(1)
        phi, qd = markov_phi_q(sigma, distance_tau(d, speed), dt)
        ref = markov_step(p, phi, qd, z)[0]
        got = markov_distance_step(p[0], sigma[0], d[0], speed * dt, z[0])
        assert got == pytest.approx(ref, rel=1e-13, abs=1e-15 * sigma[0])
        out = np.empty(1)
        assert markov_step_into(p, phi, np.sqrt(qd), z, out) is out and out[0] == ref
    # a vehicle at rest keeps its state; a path of many correlation lengths forgets it
    assert markov_distance_step(0.7, 2.0, 100.0, 0.0, 1.3) == 0.7
    assert markov_distance_step(0.7, 2.0, 1.0, 1e3, 1.3) == pytest.approx(2.6, rel=1e-12)


def test_relative_speed_is_the_speed_over_the_rotating_moon():
    from lunarnav.constants import OMEGA_MOON
    from lunarnav.frames import relative_speed

    rng = np.random.default_rng(8)
    for _ in range(20):
        r, v = 1.7e6 * rng.standard_normal(3), 1.7e3 * rng.standard_normal(3)
        ref = np.linalg.norm(v - np.cross([0.0, 0.0, OMEGA_MOON], r))
        assert relative_speed(r, v, OMEGA_MOON) == pytest.approx(ref, rel=1e-14)
    r = np.array([1.738e6, 0.0, 0.0])  # at rest on the equator
    assert relative_speed(r, np.array([0.0, OMEGA_MOON * 1.738e6, 0.0]), OMEGA_MOON) == 0.0
