"""The bias wander's share of the fine-alignment covariance (calib.fine_align_wander).

Checked against closed forms of the noise model (IEEE 952 / Allan variance), against a Monte
Carlo of random walks drawn here, and end to end on generated dives (tests/calib/test_fine_align_sim.py)
whose GX3 bias wanders as a rate random walk drawn here.
"""

import dataclasses
import math

import numpy as np
import pytest

from calib import frames
from calib.config import load_config
from calib.errors import CalibrationError
from calib.fine_align import fine_align
from calib.fine_align_wander import BiasWander, wander_covariance
from tests.calib.test_fine_align_sim import dive_motion, random_truth, simulate


def allan_variance(tau_s: float, wander: BiasWander) -> float:
    """Allan variance ``½ E[(ȳ₂ − ȳ₁)²]`` of adjacent τ-averages of the rate on μ x, 200 samples per τ."""
    n = 200
    dt = tau_s / n
    t = dt * (np.arange(2 * n) + 0.5)
    v = np.zeros((2 * n, 3, 1))
    v[:n, 0, 0], v[n:, 0, 0] = -1.0 / n, 1.0 / n
    return wander_covariance(v / math.sqrt(2.0), t, wander, window=(0.0, 2 * tau_s), max_blocks=2 * n)[0, 0]


@pytest.mark.parametrize("tau_s", [10.0, 100.0])
def test_rate_random_walk_allan_variance(tau_s):
    """IEEE 952: a rate random walk of density K has Allan variance K² τ / 3."""
    K = 1e-5
    assert allan_variance(tau_s, BiasWander(0.0, K)) == pytest.approx(K**2 * tau_s / 3.0, rel=1e-3)


@pytest.mark.parametrize("tau_s", [50.0, 500.0])
def test_bias_instability_is_the_allan_floor(tau_s):
    """Flicker FM (one-sided S = h₋₁/f) has the flat Allan variance 2 ln 2 h₋₁: B is that floor."""
    B = 8.7e-5
    assert math.sqrt(allan_variance(tau_s, BiasWander(B, 0.0))) == pytest.approx(B, rel=0.03)


@pytest.mark.parametrize("tau_c", [20.0, 100.0])
def test_gauss_markov_instability_peaks_at_the_allan_floor(tau_c):
    """A first-order Gauss–Markov process of σ = B/0.6174 has its Allan deviation's peak, B, at τ ≈ 1.89 τ_c."""
    B = 8.7e-5
    assert math.sqrt(allan_variance(1.89 * tau_c, BiasWander(B, 0.0, tau_c))) == pytest.approx(B, rel=0.02)


def test_gauss_markov_power_integrates_to_its_variance():
    B, tau_c = 8.7e-5, 100.0
    f = np.linspace(1e-6, 50.0, 2_000_001)
    two_sided = 2.0 * np.trapezoid(BiasWander(B, 0.0, tau_c).power(f), f)
    assert two_sided == pytest.approx((B / 0.6174) ** 2, rel=1e-3)


def test_matches_monte_carlo_of_gauss_markov_processes():
    """The blocked formula against 3000 Gauss–Markov processes drawn here (exact AR(1) steps, τ_c = 60 s):
    a turn-like square wave on μ y, and the mean over the data, which miss 100 s, against the mean over the window."""
    rng = np.random.default_rng(11)
    dt, n, B, tau_c = 0.5, 1200, 8.7e-5, 60.0
    t = dt * (np.arange(n) + 0.5)
    kept = (t < 200.0) | (t > 300.0)
    square = np.sign(np.sin(2 * np.pi * t[kept] / 150.0))
    v = np.zeros((kept.sum(), 3, 2))
    v[:, 1, 0] = (square - square.mean()) / kept.sum()
    v[:, 0, 1] = 1.0 / kept.sum()
    mean_of = np.zeros((3, 2))
    mean_of[0, 1] = 1.0
    cov = wander_covariance(v, t[kept], BiasWander(B, 0.0, tau_c), mean_of=mean_of, window=(0.0, n * dt),
                            max_blocks=n)
    sigma, rho = B / 0.6174, math.exp(-dt / tau_c)
    x = np.zeros((3000, n, 3))
    x[:, 0] = rng.normal(0.0, sigma, (3000, 3))
    kicks = rng.normal(0.0, sigma * math.sqrt(1.0 - rho**2), (3000, n, 3))
    for k in range(1, n):
        x[:, k] = rho * x[:, k - 1] + kicks[:, k]
    e = np.einsum("sna,naj->sj", x[:, kept], v)
    e[:, 1] -= x[:, :, 0].mean(axis=1)
    np.testing.assert_allclose(np.diag(cov), np.var(e, axis=0), rtol=0.1)


def test_the_configured_correlation_time_is_the_fusion_filters():
    from fusion.model.noise import ImuNoise

    noise = load_config().microstrain.noise
    assert BiasWander.from_noise(noise).instability_tau_s == noise.gyro_bias_instability_tau_s > 0.0
    assert ImuNoise.from_config().bias_instability_tau_s == noise.gyro_bias_instability_tau_s


def test_matches_monte_carlo_of_random_walks():
    """Blocked formula against 4000 random walks drawn here: a turn-like square wave on μ y, a ramp
    on μ x and z, and a mean over the data with a 100 s gap taken against the mean over the window."""
    rng = np.random.default_rng(7)
    dt, n, K = 0.5, 1200, 2e-5
    t = 3.0 + dt * (np.arange(n) + 0.5)
    kept = (t < 200.0) | (t > 300.0)
    square = np.sign(np.sin(2 * np.pi * t[kept] / 200.0))
    ramp = (t[kept] - t[kept].mean()) / kept.sum() / 100.0
    v = np.zeros((kept.sum(), 3, 3))
    v[:, 1, 0] = (square - square.mean()) / kept.sum()
    v[:, 2, 1], v[:, 0, 1] = ramp, -ramp
    v[:, 0, 2] = 1.0 / kept.sum()
    mean_of = np.zeros((3, 3))
    mean_of[0, 2] = 1.0
    cov = wander_covariance(v, t[kept], BiasWander(0.0, K), mean_of=mean_of, window=(3.0, 3.0 + n * dt),
                            max_blocks=300)
    walks = np.cumsum(rng.normal(0.0, K * math.sqrt(dt), (4000, n, 3)), axis=1) + rng.normal(0, 1e-3, (4000, 1, 3))
    e = np.einsum("sna,naj->sj", walks[:, kept], v)
    e[:, 2] -= walks[:, :, 0].mean(axis=1)
    scale = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    assert np.all(np.abs(cov - np.cov(e.T)) < 0.1 * scale)


def test_bad_noise_is_refused():
    with pytest.raises(CalibrationError, match="gyro_bias_walk_radps2_rthz"):
        BiasWander.from_noise(object())
    with pytest.raises(CalibrationError, match="instability_radps"):
        BiasWander(-1.0, 0.0)


def _dive_with_walk(seed: int, walk: float):
    rng = np.random.default_rng(seed)
    truth = random_truth(rng)
    data = simulate(dive_motion(rng, 1200.0), truth, 1200.0, rng)
    dt = float(np.median(np.diff(data.t_gx3)))
    data.gyro = data.gyro + np.cumsum(rng.normal(0.0, walk * math.sqrt(dt), data.gyro.shape), axis=0)
    return data, truth


def _rotation_z(result, truth) -> np.ndarray:
    e = frames.log_map(frames.compose(frames.conjugate(result.q_b_to_mu), truth.q_b_to_mu))
    return e / np.sqrt(np.diag(result.covariance)[:3])


def test_dive_with_rate_random_walk_is_honest_with_the_noise():
    """20-min dives, a GX3 bias walking at 1.5e-5 rad/s²/√Hz (the wander then dominates the
    rotation about X and Y through the turns): with ``noise=`` the RMS normalised error of the
    rotation about X and Y is ≈ 1; without, the σ is too low."""
    noise = dataclasses.replace(load_config().microstrain.noise, gyro_bias_instability_radps=0.0,
                                gyro_bias_walk_radps2_rthz=1.5e-5)
    with_noise, without = [], []
    for seed in range(6):
        data, truth = _dive_with_walk(600 + seed, 1.5e-5)
        args = (data.t_gx3, data.gyro, data.t_phins, data.q_b_to_w)
        with_noise.append(_rotation_z(fine_align(*args, noise=noise), truth))
        without.append(_rotation_z(fine_align(*args), truth))
    rms_with = np.sqrt(np.mean(np.square(with_noise)[:, :2]))
    rms_without = np.sqrt(np.mean(np.square(without)[:, :2]))
    assert 0.6 < rms_with < 1.4, (rms_with, rms_without)
    assert rms_without > 1.3 * rms_with
