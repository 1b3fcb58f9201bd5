"""Fine alignment (calib.fine_align) on generated dives with known truth (tests/calib/test_fine_align_sim.py)."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib import frames
from calib.errors import CalibrationError
from calib.fine_align import FineAlignOptions, fine_align
from calib.fine_align_init import closed_form_alignment, kabsch
from tests.calib.test_fine_align_sim import (
    GYRO_WHITE,
    Q_COARSE,
    AxisMotion,
    EulerMotion,
    Sway,
    Truth,
    deck_motion,
    dive_motion,
    random_truth,
    simulate,
    yaw_only_motion,
)
from tests.parallel import map_in_processes

Q_FINE_REPORT = np.array([0.005587299201945, -0.701485175726093, -0.002606518723649, 0.712657376573276])


def align(data, **kwargs):
    return fine_align(data.t_gx3, data.gyro, data.t_phins, data.q_b_to_w, **kwargs)


def errors(result, truth):
    """Errors of the 8 estimates: rotation e (rad, b; R_true = R_est Exp(e)), bias, τ, ε."""
    e = frames.log_map(frames.compose(frames.conjugate(result.q_b_to_mu), truth.q_b_to_mu))
    return np.concatenate([e, result.gyro_bias_radps - truth.bias,
                           [result.time_offset_s - truth.tau_at(result.reference_epoch_s),
                            result.clock_skew_ppm - truth.skew_ppm]])


def z_scores(result, truth):
    return errors(result, truth) / np.sqrt(np.diag(result.covariance))[:8]


def rotation_error_deg(result, truth):
    return float(np.degrees(frames.angle_between(result.q_b_to_mu, truth.q_b_to_mu)))


# ---- closed form ------------------------------------------------------------------------


def test_kabsch_exact_and_equal_to_scipy():
    rng = np.random.default_rng(0)
    R = Rotation.random(random_state=rng).as_matrix()
    b = rng.normal(size=(50, 3))
    np.testing.assert_allclose(kabsch(b @ R.T, b), R, atol=1e-12)
    a = b @ R.T + rng.normal(0, 0.1, b.shape)
    scipy_rot, _ = Rotation.align_vectors(a, b)
    np.testing.assert_allclose(kabsch(a, b), scipy_rot.as_matrix(), atol=1e-10)


def test_closed_form_recovers_rotation_and_bias():
    rng = np.random.default_rng(1)
    R = Rotation.random(random_state=rng).as_matrix()
    omega_b = rng.normal(0.0, 0.3, (200, 3)) + [0.1, -0.2, 0.05]
    bias = np.array([3e-3, -1e-3, 2e-5])
    R_est, b_est = closed_form_alignment(omega_b, omega_b @ R.T + bias)
    np.testing.assert_allclose(R_est, R, atol=1e-12)
    np.testing.assert_allclose(b_est, bias, atol=1e-14)


# ---- recovery ---------------------------------------------------------------------------


def test_exact_recovery_without_noise():
    """The rate model is exact. With white weights: the spectral weights (calib/fine_align_spectrum.py)
    are measured from the noise, and without noise there is none to measure."""
    rng = np.random.default_rng(2)
    truth = random_truth(rng)
    data = simulate(deck_motion(rng), truth, 300.0, rng, gyro_noise=False, attitude_noise=False)
    result = align(data, options=FineAlignOptions(spectral_whitening=False))
    assert result.success
    assert rotation_error_deg(result, truth) < 2e-4
    np.testing.assert_allclose(result.gyro_bias_radps, truth.bias, atol=2e-7)
    assert result.time_offset_s == pytest.approx(truth.tau_at(result.reference_epoch_s), abs=1e-6)
    assert result.clock_skew_ppm == pytest.approx(truth.skew_ppm, abs=1e-3)


def test_signs_of_time_offset_and_skew():
    """GX3 stamps 40 ms late and a GX3 clock 80 ppm fast → τ = +40 ms, ε = +80 ppm; the map inverts."""
    rng = np.random.default_rng(3)
    truth = Truth(frames.compose(Q_COARSE, frames.exp_map([0.02, -0.01, 0.03])), np.zeros(3), 0.040, 80.0, 250.0)
    motion = deck_motion(rng)
    data = simulate(motion, truth, 300.0, rng)
    result = align(data)
    assert result.time_offset_s == pytest.approx(truth.tau_at(result.reference_epoch_s), abs=1e-4)
    assert result.time_offset_s == pytest.approx(0.040, abs=2e-4)  # the epoch is near the clock epoch
    assert result.clock_skew_ppm == pytest.approx(80.0, abs=1.0)
    t_true = truth.clock_epoch + (data.t_gx3 - truth.clock_epoch + truth.tau) / (1 + truth.skew_ppm * 1e-6)
    np.testing.assert_allclose(result.gx3_to_phins_time(data.t_gx3), t_true, atol=2e-4)


@pytest.mark.parametrize("seed", [10, 11, 12])
def test_deck_preset_accuracy(seed):
    """Deck: 5 min of rocking, mount ≤ 3° off coarse, bias 3e-3 rad/s, τ 0–50 ms, ±100 ppm → < 0.02°."""
    rng = np.random.default_rng(seed)
    truth = random_truth(rng)
    result = align(simulate(deck_motion(rng), truth, 300.0, rng), q_b_to_mu_coarse=Q_COARSE)
    assert result.success, result.message
    assert rotation_error_deg(result, truth) < 0.02
    assert np.all(np.abs(z_scores(result, truth)) < 3.5)


@pytest.mark.parametrize("seed", [20, 21, 22])
def test_dive_preset_accuracy(seed):
    """Dive, 30 min: rotation < 0.1°; bias, τ and skew within their honest 3σ.

    The issue's 2e-5 rad/s bias, 0.5 ms τ and 2 ppm skew limits sit at 1–2σ of what this
    motion can give at the reference noise (bias 1σ ≥ 0.03°/s/√Hz / √1800 s = 1.2e-5 rad/s
    per axis whatever the estimator), so they are checked against the reported σ, and the
    bias σ against that bound (bench/RESULTS.md, section `align sweep`, has the sweep).
    """
    rng = np.random.default_rng(seed)
    truth = random_truth(rng)
    result = align(simulate(dive_motion(rng, 1800.0), truth, 1800.0, rng))
    assert result.success, result.message
    assert rotation_error_deg(result, truth) < 0.1
    assert np.all(np.abs(z_scores(result, truth)) < 3.5)
    sigma_bias = np.array(result.sigma["gyro_bias_radps"])
    bound = GYRO_WHITE / np.sqrt(1800.0)
    assert np.all(sigma_bias > 0.9 * bound) and np.all(sigma_bias < 1.5 * bound)


def seeded_z_scores(seed: int) -> np.ndarray:
    """Normalised errors of one seeded run of :func:`test_reported_sigma_is_honest`."""
    rng = np.random.default_rng(100 + seed)
    truth = random_truth(rng)
    motion, duration = (deck_motion(rng), 300.0) if seed % 2 else (dive_motion(rng, 600.0), 600.0)
    return z_scores(align(simulate(motion, truth, duration, rng)), truth)


def test_reported_sigma_is_honest():
    """24 seeded runs (deck 5 min, dive 10 min): |error| < 3σ in ≥ 95 % per estimate; RMS z ≈ 1."""
    z = np.array(map_in_processes(seeded_z_scores, range(24)))
    assert np.all(np.mean(np.abs(z) < 3.0, axis=0) >= 0.95)
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((rms > 0.6) & (rms < 1.4)), rms


def test_time_offset_referred_to_the_angular_acceleration_centroid():
    """τ is reported where the motion fixes it (τ and ε then nearly uncorrelated): at
    Σ|α_c|² t / Σ|α_c|², here from the generator's analytic rates; rocking that starts late
    in the window pulls it late."""
    rng = np.random.default_rng(8)
    truth = random_truth(rng)
    calm = EulerMotion(np.radians(np.full((3, 1), 2.0)), np.full((3, 1), 0.05), rng.uniform(0, 6, (3, 1)))
    lively = deck_motion(rng)

    def angles(t):  # calm, then rocking from t = 300 s (smooth 20 s blend of the Euler angles)
        x = np.clip((t - 300.0) / 20.0, 0.0, 1.0)[:, None]
        return (1 - x) * calm(t)[2] + x * lively(t)[2]

    def motion(t):  # attitude and body rates by the Euler kinematics of the generator
        rph, h = angles(t), 1e-4
        d = (angles(t + h) - angles(t - h)) / (2 * h)
        r, p = rph[:, 0], rph[:, 1]
        w = np.stack([d[:, 0] - d[:, 2] * np.sin(p), d[:, 1] * np.cos(r) + d[:, 2] * np.sin(r) * np.cos(p),
                      -d[:, 1] * np.sin(r) + d[:, 2] * np.cos(r) * np.cos(p)], 1)
        return Rotation.from_euler("ZYX", rph[:, ::-1]).as_quat(scalar_first=True), w, rph

    data = simulate(motion, truth, 300.0, rng, start=100.0)
    result = align(data)
    t, h = np.arange(100.0, 400.0, 0.05) + 0.025, 1e-3
    alpha = (motion(t + h)[1] - motion(t - h)[1]) / (2 * h)
    weight = np.sum((alpha - alpha.mean(axis=0)) ** 2, axis=1)
    assert result.reference_epoch_s == pytest.approx(np.sum(weight * t) / weight.sum(), abs=1.0)
    assert result.reference_epoch_s > 330.0
    assert abs(z_scores(result, truth)[6]) < 3.5


def test_robust_to_one_percent_outliers():
    """1 % of GX3 samples hit by ±0.3 rad/s spikes: Huber keeps the deck accuracy, least squares does not."""
    rng = np.random.default_rng(4)
    truth = random_truth(rng)
    data = simulate(deck_motion(rng), truth, 300.0, rng)
    hit = rng.random(data.t_gx3.size) < 0.01
    data.gyro[hit] += rng.choice([-0.3, 0.3], size=(hit.sum(), 3))
    result = align(data)
    assert rotation_error_deg(result, truth) < 0.02
    assert np.all(np.abs(z_scores(result, truth)) < 3.5)
    assert result.samples_used > 0.95 * (data.t_phins.size - 1)  # spikes are not "disagreement"
    plain = align(data, options=FineAlignOptions(huber_scale=1e9))  # plain least squares
    assert rotation_error_deg(plain, truth) > 2 * rotation_error_deg(result, truth)
    assert np.linalg.norm(plain.sigma["rotation_mrad"]) > 2 * np.linalg.norm(result.sigma["rotation_mrad"])


def test_hand_rotations_on_deck_are_dropped():
    """The sensor turned by hand (90° about μ x and μ z, PHINS still) is no mount: those seconds go."""
    rng = np.random.default_rng(23)
    truth = random_truth(rng)
    hand = [(120.0, 124.0, 0, np.pi / 2), (130.0, 134.0, 2, -np.pi / 2)]
    data = simulate(deck_motion(rng), truth, 300.0, rng, hand=hand)
    result = align(data)
    assert "disagree" in " ".join(result.notes)
    assert 8 * 20 <= (data.t_phins.size - 1) - result.samples_used <= 20 * 20
    assert rotation_error_deg(result, truth) < 0.02
    assert np.all(np.abs(z_scores(result, truth)) < 3.5)


def test_pole_flex_modelled():
    """A 2.2 m pole at 3 Hz (c = −1/(L ω_n²)) bends under gravity and angular acceleration; with
    the pole given the mount is right and c is found, without it a roll looks like a mount error."""
    rng = np.random.default_rng(30)
    truth = random_truth(rng)
    pole = np.array([1.958, 0.408, 0.731])
    compliance = -1.0 / (np.linalg.norm(pole) * (2 * np.pi * 3.0) ** 2)
    data = simulate(deck_motion(rng), truth, 300.0, rng, pole_b=pole, compliance=compliance)
    result = align(data, pole_b=pole)
    assert rotation_error_deg(result, truth) < 0.02
    assert np.all(np.abs(z_scores(result, truth)) < 3.5)
    assert result.flex_compliance_rad_per_mps2 == pytest.approx(compliance, rel=0.05)
    assert result.to_json_dict()["flex"]["compliance_rad_per_mps2"] == result.flex_compliance_rad_per_mps2
    assert rotation_error_deg(align(data), truth) > 0.1


def test_pole_flex_under_linear_acceleration_needs_the_velocity():
    """A vehicle swaying on a crane (0.2–0.3 m/s at 0.1–0.3 Hz) bends the pole as gravity does
    (tests/calib/test_fine_align_sim.py, ``sway``). Noise-free, so only the model is tested: with the
    PHINS velocity the flex term holds it; with gravity alone it shows as a mount error."""
    rng = np.random.default_rng(42)
    truth = random_truth(rng)
    motion = EulerMotion(np.radians(rng.uniform(5, 10, (3, 2))), rng.uniform(0.1, 0.25, (3, 2)),
                         rng.uniform(0, 2 * np.pi, (3, 2)))
    sway = Sway(rng.uniform(0.2, 0.3, (3, 2)), rng.uniform(0.1, 0.3, (3, 2)), rng.uniform(0, 2 * np.pi, (3, 2)))
    pole = np.array([1.958, 0.408, 0.731])
    compliance = -1.0 / (np.linalg.norm(pole) * (2 * np.pi * 3.0) ** 2)
    data = simulate(motion, truth, 300.0, rng, pole_b=pole, compliance=compliance, sway=sway,
                    gyro_noise=False, attitude_noise=False)
    result = align(data, pole_b=pole, velocity_ned=data.vel_ned)
    assert rotation_error_deg(result, truth) < 0.002
    assert result.flex_compliance_rad_per_mps2 == pytest.approx(compliance, rel=0.01)
    assert rotation_error_deg(align(data, pole_b=pole), truth) > 0.01
    with pytest.raises(CalibrationError, match="PHINS velocity"):
        align(data, pole_b=pole, velocity_ned=data.vel_ned[:-1])


def test_earth_rate_modelled_with_latitude():
    """Turning at 47.9° N: with the latitude the bias is right; without, earth rate leaks into it."""
    rng = np.random.default_rng(5)
    truth = random_truth(rng)
    data = simulate(dive_motion(rng, 900.0), truth, 900.0, rng, latitude_deg=47.9)
    with_lat = align(data, latitude_deg=47.9)
    without = align(data)
    assert with_lat.earth_rate_modelled and not without.earth_rate_modelled
    assert np.all(np.abs(z_scores(with_lat, truth)[3:6]) < 3.5)
    leak = np.abs(without.gyro_bias_radps - truth.bias).max()
    assert leak > 2e-5  # ≈ Ω sin φ projected through the mount
    assert leak > 3 * np.abs(with_lat.gyro_bias_radps - truth.bias).max()


def test_phins_body_rates_used_directly():
    """Std Bin / HSATIT rates (point samples, b) instead of attitude."""
    rng = np.random.default_rng(6)
    truth = random_truth(rng)
    data = simulate(deck_motion(rng), truth, 300.0, rng)
    rates = data.rates_b + rng.normal(0.0, np.radians(0.001), data.rates_b.shape)
    result = fine_align(data.t_gx3, data.gyro, data.t_phins, rates_b=rates)
    assert rotation_error_deg(result, truth) < 0.02
    assert np.all(np.abs(z_scores(result, truth)) < 3.5)


def test_fixed_time_model():
    rng = np.random.default_rng(7)
    truth = random_truth(rng)
    truth.clock_epoch = 250.0
    data = simulate(deck_motion(rng), truth, 300.0, rng)
    options = FineAlignOptions(estimate_time=False, time_offset_guess_s=truth.tau, clock_skew_guess_ppm=truth.skew_ppm)
    result = align(data, options=options)
    assert not result.time_estimated
    assert result.time_offset_s == truth.tau
    assert result.sigma["time_offset_s"] == 0.0
    assert rotation_error_deg(result, truth) < 0.02


# ---- the report's own numbers -------------------------------------------------------------


def test_report_coarse_and_fine_quaternions():
    """Truth = the report's fine_bQu: fine alignment finds it, 1.15° from eq. 1.1; q ≡ −q."""
    rng = np.random.default_rng(8)
    truth = random_truth(rng, max_mount_deg=0.0, q_nominal=Q_FINE_REPORT)
    data = simulate(deck_motion(rng), truth, 300.0, rng)
    result = align(data, q_b_to_mu_coarse=Q_COARSE)
    assert result.angle_from_coarse_deg == pytest.approx(1.15, abs=0.01)
    assert rotation_error_deg(result, truth) < 0.02
    flipped = align(data, q_b_to_mu_coarse=-Q_COARSE)
    assert flipped.angle_from_coarse_deg == pytest.approx(result.angle_from_coarse_deg, abs=1e-12)
    assert result.q_b_to_mu[0] >= 0.0
    signs = np.where(rng.random(data.t_phins.size) < 0.5, -1.0, 1.0)[:, None]
    same = fine_align(data.t_gx3, data.gyro, data.t_phins, data.q_b_to_w * signs)
    np.testing.assert_allclose(same.q_b_to_mu, result.q_b_to_mu, atol=1e-12)


# ---- observability ------------------------------------------------------------------------


def test_yaw_only_motion_refused_naming_the_axis():
    rng = np.random.default_rng(9)
    data = simulate(yaw_only_motion(rng, 1800.0), random_truth(rng), 1800.0, rng)
    with pytest.raises(CalibrationError) as info:
        align(data)
    message = str(info.value)
    assert "rotation about body Z (yaw) is unobservable" in message
    assert "roll or pitch" in message


def test_single_oblique_axis_refused_naming_it():
    rng = np.random.default_rng(10)
    n = np.array([0.6, 0.8, 0.0])
    motion = AxisMotion(n, np.radians([20.0, 10.0]), np.array([0.2, 0.45]), np.array([0.0, 1.0]),
                        frames.quat_from_rph(0.05, -0.02, 1.0))
    with pytest.raises(CalibrationError, match=r"rotation about the body axis \[0\.60, 0\.80, 0\.00\]"):
        align(simulate(motion, random_truth(rng), 300.0, rng))


def test_two_axis_motion_is_enough():
    """Roll and yaw only: the rotation about every axis is fixed by motion about the other two."""
    rng = np.random.default_rng(11)
    amps = np.radians([[10.0, 5.0], [0.0, 0.0], [15.0, 5.0]])
    motion = EulerMotion(amps, np.array([[0.2, 0.35], [0.1, 0.1], [0.15, 0.3]]), rng.uniform(0, 6, (3, 2)))
    truth = random_truth(rng)
    result = align(simulate(motion, truth, 300.0, rng))
    assert rotation_error_deg(result, truth) < 0.05
    assert np.all(np.abs(z_scores(result, truth)) < 3.5)


def test_in_phase_motion_is_one_axis():
    """Roll, pitch and yaw swinging in phase turn the body about one fixed axis: refused."""
    rng = np.random.default_rng(12)
    motion = EulerMotion(np.radians([[8.0], [2.0], [0.5]]), np.full((3, 1), 0.2), np.zeros((3, 1)))
    with pytest.raises(CalibrationError, match="rotation about body X"):
        align(simulate(motion, random_truth(rng), 300.0, rng))


def test_excitation_report_per_axis():
    rng = np.random.default_rng(12)
    freqs = np.array([0.2, 0.27, 0.33])
    motion = EulerMotion(np.radians([[8.0], [4.0], [2.0]]), freqs[:, None], np.zeros((3, 1)), heading0=0.0)
    truth = random_truth(rng)
    result = align(simulate(motion, truth, 300.0, rng))
    ex = result.excitation
    expected = np.radians([8.0, 4.0, 2.0]) * 2 * np.pi * freqs / np.sqrt(2)  # RMS of A·2πf·cos
    np.testing.assert_allclose(ex.rate_rms_radps, expected, rtol=0.05)
    assert ex.weakest == 0 and "body X (roll)" in ex.to_dict()["weakest_axis"]
    # the weakest rotation is about the most excited axis, and its σ matches the reported one
    assert ex.rotation_sigma_rad[0] == pytest.approx(result.sigma["rotation_mrad"][0] * 1e-3, rel=0.3)


def test_mismatched_streams_are_not_blamed_on_the_motion():
    """A time offset far outside the search: the refusal says the streams do not match."""
    rng = np.random.default_rng(21)
    truth = random_truth(rng, tau_range=(2.0, 2.0))
    with pytest.raises(CalibrationError, match="do not match.*time offset"):
        align(simulate(deck_motion(rng), truth, 300.0, rng))


def test_time_offset_refused_when_too_uncertain():
    rng = np.random.default_rng(13)
    data = simulate(deck_motion(rng), random_truth(rng), 300.0, rng)
    with pytest.raises(CalibrationError, match="time offset is unobservable.*angular acceleration"):
        align(data, options=FineAlignOptions(max_time_offset_sigma_s=1e-7))


# ---- data selection -----------------------------------------------------------------------


def test_user_window():
    rng = np.random.default_rng(14)
    truth = random_truth(rng)
    data = simulate(deck_motion(rng), truth, 300.0, rng)
    result = align(data, window=(150.0, 250.0))
    assert 150.0 <= result.window[0] < result.window[1] <= 250.0
    assert result.samples_used == pytest.approx(100 * 20, abs=2)
    assert result.reference_epoch_s == pytest.approx(200.0, abs=0.1)
    with pytest.raises(CalibrationError, match=r"window \(500.0, 600.0\) holds no PHINS interval"):
        align(data, window=(500.0, 600.0))


def test_gx3_time_going_backwards_uses_longest_monotonic_run():
    """A sawtooth (report 1.4): the clock jumps back 0.3 s once; the longer side is used."""
    rng = np.random.default_rng(15)
    truth = random_truth(rng)
    data = simulate(deck_motion(rng), truth, 300.0, rng)
    cut = int(0.3 * data.t_gx3.size)
    data.t_gx3[cut:] -= 0.3
    result = align(data)
    assert "went backwards 1 times" in " ".join(result.notes)
    assert result.window[0] > data.t_phins[0] + 0.25 * 300.0
    assert rotation_error_deg(result, truth) < 0.02
    assert result.time_offset_s == pytest.approx(truth.tau_at(result.reference_epoch_s) + 0.3, abs=1e-3)


def test_gaps_and_bad_samples_are_skipped():
    rng = np.random.default_rng(16)
    truth = random_truth(rng)
    data = simulate(deck_motion(rng), truth, 300.0, rng)
    full = align(data)
    gap = (data.t_gx3 > 200.0) & (data.t_gx3 < 203.0)
    data.gyro[rng.integers(0, data.t_gx3.size, 20)] = np.nan
    phins_gap = (data.t_phins > 120.0) & (data.t_phins < 121.0)
    data.t_phins[phins_gap] = np.nan
    result = fine_align(data.t_gx3[~gap], data.gyro[~gap], data.t_phins, data.q_b_to_w)
    assert result.samples_used < full.samples_used - 3 * 20 - 20
    assert rotation_error_deg(result, truth) < 0.02


def test_too_little_data():
    rng = np.random.default_rng(17)
    data = simulate(deck_motion(rng), random_truth(rng), 1.0, rng)
    with pytest.raises(CalibrationError, match="only .* usable PHINS intervals"):
        align(data)


def test_not_converged_is_reported():
    rng = np.random.default_rng(18)
    data = simulate(deck_motion(rng), random_truth(rng), 120.0, rng)
    result = align(data, options=FineAlignOptions(gauss_newton_steps=0, max_nfev=1, max_relinearisations=1))
    assert not result.success
    assert result.message.startswith("did not converge")
    assert result.to_json_dict()["success"] is False


# ---- output -------------------------------------------------------------------------------


def test_json_document():
    rng = np.random.default_rng(19)
    result = align(simulate(deck_motion(rng), random_truth(rng), 120.0, rng), q_b_to_mu_coarse=Q_COARSE)
    doc = json.loads(json.dumps(result.to_json_dict()))
    for key in ["q_b_to_mu", "gyro_bias_radps", "time_offset_s", "clock_skew_ppm", "sigma", "excitation",
                "residual_rms_radps", "samples_used"]:
        assert key in doc
    assert len(doc["q_b_to_mu"]) == 4 and len(doc["gyro_bias_radps"]) == 3
    assert set(doc["sigma"]) == {"rotation_mrad", "gyro_bias_radps", "time_offset_s", "clock_skew_ppm"}
    assert len(doc["sigma"]["rotation_mrad"]) == 3 and len(doc["sigma"]["gyro_bias_radps"]) == 3
    assert isinstance(doc["samples_used"], int) and doc["samples_used"] == result.samples_used
    assert doc["sigma"]["rotation_mrad"][0] == pytest.approx(np.sqrt(result.covariance[0, 0]) * 1e3)
    assert doc["covariance"]["parameters"][6] == "time_offset_s"
    assert {"x", "y", "z"} <= set(doc["excitation"]["rate_rms_dps"])
