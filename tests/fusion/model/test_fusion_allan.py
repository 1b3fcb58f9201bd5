"""Allan deviation and noise fitting; noise parameters (report eq. 3.29–3.32)."""

import math

import numpy as np
import pytest

from calib.config import load_config
from fusion.errors import FusionError
from fusion.model.allan import (
    NotStaticError,
    allan_deviation,
    allan_from_static,
    fit_noise,
    gauss_markov_avar,
    plot_allan,
    static_motion,
)
from fusion.model.noise import GM_ALLAN_PEAK, ImuNoise, report_p0, white_variance
from fusion.sim.gx3 import inertial_errors
from fusion.sim.params import SimParams, resolve


def test_white_noise_allan_deviation_is_n_over_root_tau():
    rng = np.random.default_rng(1)
    N, rate = 2e-3, 100.0
    y = rng.normal(size=200_000) * N * math.sqrt(rate)
    taus, adev, counts = allan_deviation(y, rate, m=np.array([1, 10, 100, 1000]))
    np.testing.assert_allclose(taus, [0.01, 0.1, 1.0, 10.0])
    np.testing.assert_allclose(adev, N / np.sqrt(taus), rtol=0.05)
    assert counts[0] == len(y) - 1


def test_allan_deviation_equals_allantools():
    allantools = pytest.importorskip("allantools")
    rng = np.random.default_rng(2)
    y = rng.normal(size=20_000).cumsum() * 1e-3 + rng.normal(size=20_000)
    taus, adev, _ = allan_deviation(y, 50.0)
    ref_taus, ref, _, _ = allantools.oadev(y, rate=50.0, data_type="freq", taus=taus)
    np.testing.assert_allclose(ref_taus, taus)
    np.testing.assert_allclose(adev, ref, rtol=1e-10)


def test_gauss_markov_allan_variance_peaks_at_0_6174_sigma():
    taus = np.logspace(-1, 4, 4000)
    peak = np.sqrt(gauss_markov_avar(taus, 100.0).max())
    assert peak == pytest.approx(GM_ALLAN_PEAK, abs=1e-3)
    assert taus[np.argmax(gauss_markov_avar(taus, 100.0))] == pytest.approx(189.0, rel=0.02)


@pytest.fixture(scope="module")
def static():
    """Three hours of static GX3 errors drawn by the simulator's own model at the reference levels."""
    p = resolve(SimParams(scenario="deck", duration_s=10800.0, seed=5))
    gyro, accel = inertial_errors(p, np.random.default_rng(3), 3 * 3600 * 100)
    return p, allan_from_static(gyro, accel, 100.0)


def test_static_log_recovers_the_configured_noise(static):
    p, res = static
    cfg = load_config().microstrain.noise
    assert p.gyro_white_radps_rthz == cfg.gyro_white_radps_rthz
    for fits, white, instability, walk in (
            (res.gyro_fits, p.gyro_white_radps_rthz, p.gyro_bias_instability_radps, p.gyro_bias_walk_radps2_rthz),
            (res.accel_fits, p.accel_white_mps2_rthz, p.accel_bias_instability_mps2, p.accel_bias_walk_mps3_rthz)):
        q_true = walk**2 + 2.0 * (instability / GM_ALLAN_PEAK) ** 2 / p.bias_instability_tau_s
        for f in fits:
            assert f.white == pytest.approx(white, rel=0.03)
            # What the filter uses from the bias terms: the random-walk intensity K² + 2σ²/T.
            q_fit = f.walk**2 + 2.0 * (f.instability / GM_ALLAN_PEAK) ** 2 / f.tau_s
            assert q_fit == pytest.approx(q_true, rel=0.5)
            assert 0.5 * instability < f.instability < 2.0 * instability
    noise = res.to_noise()
    assert noise.gyro_white_radps_rthz == max(f.white for f in res.gyro_fits)
    assert 20.0 < noise.bias_instability_tau_s < 2000.0
    assert "gyro x: white" in res.summary()


def test_allan_plot_is_written(static, tmp_path):
    _, res = static
    path = plot_allan(res, tmp_path / "allan.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fit_on_a_pure_white_plus_walk_curve():
    taus = np.logspace(-2, 3, 60)
    N, K = 3e-4, 2e-6
    adev = np.sqrt(N**2 / taus + K**2 * taus / 3.0)
    fit = fit_noise(taus, adev, 1e4)
    assert fit.white == pytest.approx(N, rel=1e-3) and fit.walk == pytest.approx(K, rel=1e-2)
    assert fit.instability < 0.05 * N / math.sqrt(1000.0)


def test_allan_refuses_bad_input():
    with pytest.raises(FusionError, match="≥ 8 finite samples"):
        allan_deviation(np.array([1.0, np.nan] * 10), 10.0)
    with pytest.raises(FusionError, match="must both be"):
        allan_from_static(np.zeros((100, 3)), np.zeros((100, 2)), 10.0)


def test_noise_conversions_of_the_report():
    assert white_variance(5e-4, 0.01) == pytest.approx(2.5e-5)  # eq. 3.29: σ² = Ω/Δt
    np.testing.assert_allclose(np.diag(report_p0()), np.repeat([100.0, 5.0, 10.0], 3))  # eq. 3.32
    noise = ImuNoise.from_config()
    cfg = load_config()
    assert noise.accel_white_mps2_rthz == cfg.microstrain.noise.accel_white_mps2_rthz
    assert noise.phins_velocity_mps == cfg.phins.noise.velocity_mps
    expected = cfg.microstrain.noise.gyro_bias_walk_radps2_rthz**2 + 2.0 * (
        cfg.microstrain.noise.gyro_bias_instability_radps / GM_ALLAN_PEAK) ** 2 / 100.0
    assert noise.gyro_bias_intensity == pytest.approx(expected)
    with pytest.raises(FusionError, match="gyro_white_radps_rthz"):
        noise.replace(gyro_white_radps_rthz=-1.0)
    with pytest.raises(FusionError, match="unknown noise parameter"):
        ImuNoise.from_config(gyro_noise=1.0)


# --------------------------------------------------------------------------------------------
# Static records only: the simulator's `static` scenario passes, moving ones are refused


@pytest.fixture(scope="module")
def still():
    from fusion.sim import simulate

    return simulate("static", 600.0, 2)


def test_the_static_scenario_recovers_the_simulated_noise_densities(still):
    p = still.params
    assert static_motion(still.gx3.gyro_radps, still.gx3.accel_mps2, p.gx3_rate_hz) is None
    res = allan_from_static(still.gx3.gyro_radps, still.gx3.accel_mps2, p.gx3_rate_hz)
    # 600 s at 100 Hz: the white term is fixed by ~60 000 samples (statistical error < 1 %)
    for f in res.gyro_fits:
        assert f.white == pytest.approx(p.gyro_white_radps_rthz, rel=0.03)
    for f in res.accel_fits:
        assert f.white == pytest.approx(p.accel_white_mps2_rthz, rel=0.03)
    assert "nan" not in res.summary()


@pytest.mark.parametrize("scenario, moves_from_s", [("deck", 10.0), ("dive", 0.0)])
def test_a_moving_record_is_refused_naming_what_moved_and_when(scenario, moves_from_s):
    from fusion.sim import simulate

    sim = simulate(scenario, 120.0, 1)
    motion = static_motion(sim.gx3.gyro_radps, sim.gx3.accel_mps2, 100.0)
    assert motion is not None and "gyro rate" in motion.quantity and motion.value > 3 * motion.limit
    assert motion.start_s == pytest.approx(moves_from_s, abs=1.5)
    with pytest.raises(NotStaticError, match=r"not a static record: the 1-s mean gyro rate .* rad/s \(limit .*\) "
                                             r"between .* s and .* s from the log start"):
        allan_from_static(sim.gx3.gyro_radps, sim.gx3.accel_mps2, 100.0, start_s=0.0, origin="the log start")


def test_heave_alone_is_seen_in_the_specific_force_magnitude(still):
    t = np.arange(len(still.gx3.t_s)) / 100.0
    accel = still.gx3.accel_mps2.copy()
    down = np.median(accel, axis=0) / np.linalg.norm(np.median(accel, axis=0))
    accel += 0.3 * np.sin(2 * np.pi * t / 8.0)[:, None] * down  # 0.3 m/s² heave, an 8 s swell
    motion = static_motion(still.gx3.gyro_radps, accel, 100.0)
    assert motion is not None and "magnitude" in motion.quantity and motion.unit == "m/s²"
