"""Simulated sensor noise against its configured levels (issue 2 §4; report eq. 3.22–3.29).

The noise is the difference between the measured and the noise-free samples; its overlapping
Allan deviation at τ = 1 s equals the white-noise density N (σ(τ) = N/√τ) — the bias
instability and random walk add < 1 % there — and must be within 10 %.
"""

import allantools
import numpy as np
import pytest

from calib.config import load_config
from fusion.sim import simulate


def _adev_1s(x: np.ndarray, rate: float) -> float:
    taus, dev, _, _ = allantools.oadev(x, rate=rate, data_type="freq", taus=[1.0])
    assert np.isclose(taus[0], 1.0)
    return float(dev[0])


@pytest.fixture(scope="module")
def dive():
    return simulate("dive", 900.0, seed=11)


@pytest.mark.parametrize("sensor", ["gyro", "accel"])
def test_gx3_white_noise_allan_deviation_at_1s_matches_the_reference_density(dive, sensor):
    noise_cfg = load_config().microstrain.noise
    density = {"gyro": noise_cfg.gyro_white_radps_rthz, "accel": noise_cfg.accel_white_mps2_rthz}[sensor]
    # Reference levels of the issue: 0.03 °/s/√Hz and 80 µg/√Hz.
    assert density == pytest.approx({"gyro": np.radians(0.03), "accel": 80e-6 * 9.80665}[sensor], rel=1e-3)
    field = {"gyro": "gyro_radps", "accel": "accel_mps2"}[sensor]
    noise = getattr(dive.gx3, field) - getattr(dive.gx3_clean, field)
    for axis in range(3):
        assert _adev_1s(noise[:, axis], dive.params.gx3_rate_hz) == pytest.approx(density, rel=0.10)


def test_configured_density_is_followed_at_another_level_and_rate():
    res = simulate("dive", 600.0, seed=12, gyro_white_radps_rthz=2e-3, accel_white_mps2_rthz=3e-3,
                   gx3_rate_hz=50.0)
    for field, density in (("gyro_radps", 2e-3), ("accel_mps2", 3e-3)):
        noise = getattr(res.gx3, field) - getattr(res.gx3_clean, field)
        for axis in range(3):
            assert _adev_1s(noise[:, axis], 50.0) == pytest.approx(density, rel=0.10)


def test_bias_random_walk_follows_its_density():
    k = 2e-3  # rad/s²/√Hz: σ(τ) = K·√(τ/3) for a rate random walk
    res = simulate("dive", 1200.0, seed=13, gyro_white_radps_rthz=0.0, gyro_bias_instability_radps=0.0,
                   gyro_bias_walk_radps2_rthz=k)
    noise = res.gx3.gyro_radps - res.gx3_clean.gyro_radps
    for axis in range(3):
        taus, dev, _, _ = allantools.oadev(noise[:, axis], rate=100.0, data_type="freq", taus=[3.0])
        assert dev[0] == pytest.approx(k * np.sqrt(3.0 / 3.0), rel=0.15)


def test_constant_biases_are_the_answer_key(dive):
    p = dive.params
    gyro_err = (dive.gx3.gyro_radps - dive.gx3_clean.gyro_radps).mean(axis=0)
    accel_err = (dive.gx3.accel_mps2 - dive.gx3_clean.accel_mps2).mean(axis=0)
    # Mean of white + instability + walk over 900 s is ≲ 3e-4 rad/s and 3e-3 m/s².
    np.testing.assert_allclose(gyro_err, p.gyro_bias_radps, atol=5e-4, rtol=0)
    np.testing.assert_allclose(accel_err, p.accel_bias_mps2, atol=5e-3, rtol=0)
    assert np.linalg.norm(p.gyro_bias_radps) > 1e-3  # the default bias is ~3e-3 rad/s per axis


def test_scale_misalignment_is_applied_to_the_true_rates_and_forces():
    m = ((0.01, 0.002, 0.0), (-0.001, -0.005, 0.003), (0.0, 0.001, 0.002))
    quiet = dict(gyro_white_radps_rthz=0.0, gyro_bias_instability_radps=0.0, gyro_bias_walk_radps2_rthz=0.0,
                 accel_white_mps2_rthz=0.0, accel_bias_instability_mps2=0.0, accel_bias_walk_mps3_rthz=0.0,
                 gyro_bias_radps=(0.0, 0.0, 0.0), accel_bias_mps2=(0.0, 0.0, 0.0))
    res = simulate("deck", 60.0, seed=14, gyro_scale_misalignment=m, accel_scale_misalignment=m, **quiet)
    gain = np.eye(3) + np.array(m)
    np.testing.assert_allclose(res.gx3.gyro_radps, res.gx3_clean.gyro_radps @ gain.T, atol=1e-15)
    np.testing.assert_allclose(res.gx3.accel_mps2, res.gx3_clean.accel_mps2 @ gain.T, atol=1e-13)
    plain = simulate("deck", 60.0, seed=14, **quiet)
    np.testing.assert_array_equal(plain.gx3.gyro_radps, plain.gx3_clean.gyro_radps)  # off by default
    drawn = simulate("deck", 10.0, seed=14, random_scale_misalignment=True).params.gyro_scale_misalignment
    assert 0.0 < np.abs(np.array(drawn)).max() < 0.05


def test_phins_noise_levels_and_attitude_quantisation(dive):
    nav, clean, p = dive.phins, dive.phins_clean, dive.params
    quantum = np.radians(0.001)
    for angle in (nav.roll_rad, nav.pitch_rad, nav.heading_rad):
        steps = angle / quantum
        np.testing.assert_allclose(steps, np.rint(steps), atol=1e-6, rtol=0)
    assert np.all((nav.heading_rad >= 0.0) & (nav.heading_rad < 2.0 * np.pi))
    # Reference levels: 0.002° RMS attitude (plus the quantisation's q/√12 in quadrature), 3 mm/s RMS.
    expected = np.hypot(np.radians(0.002), quantum / np.sqrt(12.0))
    for noisy, true in ((nav.roll_rad, clean.roll_rad), (nav.pitch_rad, clean.pitch_rad)):
        assert np.std(noisy - true) == pytest.approx(expected, rel=0.10)
    dh = np.angle(np.exp(1j * (nav.heading_rad - clean.heading_rad)))
    assert np.std(dh) == pytest.approx(expected, rel=0.10)
    assert p.phins_velocity_noise_mps == pytest.approx(0.003)
    np.testing.assert_allclose(np.std(nav.vel_ned_mps - clean.vel_ned_mps, axis=0), 0.003, rtol=0.10)
    rate_sigma = p.phins_gyro_white_radps_rthz * np.sqrt(p.phins_rate_hz)
    np.testing.assert_allclose(np.std(nav.rates_b_radps - clean.rates_b_radps, axis=0), rate_sigma, rtol=0.10)
