"""Fine alignment on a flexing pole (issue 14, DESIGN.md §5.9): the residual model, its bound, the targets.

* The spectral whitener (calib/fine_align_spectrum.py) against closed forms: a white sequence
  whitens to a scale; the adjoint is the adjoint; the flex band recovers a known tilt.
* Generalised least squares on telescoping flex noise (the difference of a stationary tilt) reaches
  the Whittle Cramér–Rao bound, computed here from the *true* spectrum, and its σ is honest by
  Monte Carlo, where the white model's is several times too large.
* The truth simulator's flexing dives (fusion.sim.FLEX_WORLDS): the issue's accuracy targets, and a
  σ several times smaller than the white model's on the same data.
* Refusals say which it is: one-axis motion, too little motion, too short a record, mismatch.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from calib import frames
from calib.config import load_config
from calib.errors import CalibrationError
from calib.fine_align import FineAlignOptions, fine_align
from calib.fine_align_spectrum import ResidualWhitener, flex_band
from fusion.sim import FLEX_WORLDS, simulate
from tests.calib.test_fine_align_honesty import bias_process
from tests.calib.test_fine_align_sim import EulerMotion, random_truth
from tests.calib.test_fine_align_sim import simulate as generate

DEG = math.pi / 180.0
STEP = 0.05  # s, a 20 Hz PHINS


def _grid(k: int):
    t = np.arange(k) * STEP
    return t, t + STEP


def _resonant_tilt(rng, k: int, freq_hz: float, damping: float, rms: float, axes: int = 3) -> np.ndarray:
    """A stationary tilt (k + 1, axes) rad: white noise through a resonant AR(2) at ``freq_hz``."""
    r, w = math.exp(-damping * 2 * math.pi * freq_hz * STEP), 2 * math.pi * freq_hz * STEP
    a = [1.0, -2.0 * r * math.cos(w), r * r]
    x = lfilter([1.0], a, rng.standard_normal((k + 1 + 2000, axes)), axis=0)[2000:]
    return x * rms / np.sqrt(np.mean(np.sum(x**2, axis=1)))


def test_a_record_too_short_for_the_low_band_keeps_a_finite_spectrum():
    """A deck record of 9 s (bins 0.11 Hz apart: none between the 0.05 Hz cutoff and twice it) holds
    S below the cutoff at its first bin above it: finite, positive, near the white level."""
    rng = np.random.default_rng(3)
    sigma = np.array([1.0, 2.0, 0.5]) * 1e-3
    k = 180
    w = ResidualWhitener.fit(*_grid(k), rng.standard_normal((k, 3)) * sigma)
    assert np.all(np.isfinite(w.S)) and np.all(np.isfinite(w.W))
    diag = np.sqrt(np.diagonal(w.S, axis1=1, axis2=2).real)
    np.testing.assert_allclose(np.median(diag, axis=0), sigma, rtol=0.3)


def test_white_noise_whitens_to_its_scale_and_the_adjoint_is_exact():
    rng = np.random.default_rng(1)
    sigma = np.array([1.0, 2.0, 0.5]) * 1e-3
    k = 12_000
    r = rng.standard_normal((k, 3)) * sigma
    w = ResidualWhitener.fit(*_grid(k), r)
    diag = np.sqrt(np.diagonal(w.S, axis1=1, axis2=2).real)
    np.testing.assert_allclose(np.median(diag, axis=0), sigma, rtol=0.05)
    white = w.apply(r)
    assert np.std(white[w.slots], axis=0) == pytest.approx(np.ones(3), rel=0.1)
    x, y = rng.standard_normal((k, 3)), rng.standard_normal((w.n, 3))
    assert np.sum(w.apply(x) * y) == pytest.approx(np.sum(x * w.adjoint(y)), rel=1e-10)


def test_flex_band_recovers_a_known_tilt():
    rng = np.random.default_rng(2)
    k = 36_000
    tilt = _resonant_tilt(rng, k, 3.0, 0.05, 0.2 * DEG)
    residual = np.diff(tilt, axis=0) / STEP + rng.standard_normal((k, 3)) * 2.3e-3
    band = flex_band(ResidualWhitener.fit(*_grid(k), residual))
    assert band is not None and band["low_hz"] < 3.0 < band["high_hz"]
    assert band["peak_hz"] == pytest.approx(3.0, rel=0.05)
    assert band["tilt_rms_rad"] == pytest.approx(0.2 * DEG, rel=0.1)
    quiet = flex_band(ResidualWhitener.fit(*_grid(k), rng.standard_normal((k, 3)) * 2.3e-3))
    assert quiet is None


def test_gls_on_telescoping_flex_reaches_the_whittle_bound_with_an_honest_sigma():
    """y_k = a u_k + b + (φ_k+1 − φ_k)/T + white: u a slow vehicle rate, φ a 3 Hz pole tilt of 0.3°."""
    rng = np.random.default_rng(3)
    k, runs = 6_000, 60
    t = np.arange(k) * STEP
    u = 0.02 * np.sin(2 * np.pi * 0.07 * t) + 0.015 * np.sin(2 * np.pi * 0.19 * t + 1.0)
    J = np.zeros((6, k, 3))  # a per axis, b per axis
    for i in range(3):
        J[i, :, i], J[3 + i, :, i] = u, 1.0
    true_spectrum_noise = []
    est, sig_gls, sig_white = [], [], []
    for _ in range(runs):
        noise = np.diff(_resonant_tilt(rng, k, 3.0, 0.05, 0.3 * DEG), axis=0) / STEP
        noise += rng.standard_normal((k, 3)) * 2.3e-3
        true_spectrum_noise.append(noise)
        y = noise  # true a = b = 0
        X = J.reshape(6, -1).T
        ols = np.linalg.lstsq(X, y.ravel(), rcond=None)[0]
        res = y - (X @ ols).reshape(k, 3)
        w = ResidualWhitener.fit(t, t + STEP, res)
        Xw = w.apply(J).reshape(6, -1).T
        coef = np.linalg.lstsq(Xw, w.apply(y).ravel(), rcond=None)[0]
        est.append(coef[:3])
        sig_gls.append(np.sqrt(np.diag(np.linalg.inv(Xw.T @ Xw)))[:3])
        sig_white.append(np.sqrt(np.mean(res**2, axis=0) / np.sum(u**2)))
    est, sig_gls, sig_white = np.array(est), np.array(sig_gls), np.array(sig_white)
    # Whittle bound from the true noise's spectrum (all runs pooled: a near-exact S).
    pooled = ResidualWhitener.fit(np.arange(k * runs) * STEP, np.arange(k * runs) * STEP + STEP,
                                  np.concatenate(true_spectrum_noise))
    true_w = ResidualWhitener(w.slots, w.n, _resample(pooled, w), STEP)
    Xt = true_w.apply(J).reshape(6, -1).T
    bound = np.sqrt(np.diag(np.linalg.inv(Xt.T @ Xt)))[:3]
    spread = est.std(axis=0)
    assert np.all(spread < 1.25 * bound), (spread, bound)           # efficient (60 runs: ±10 % on a std)
    assert np.all(np.abs(np.median(sig_gls, axis=0) / spread - 1.0) < 0.25)  # honest
    assert np.all(np.median(sig_white, axis=0) > 3.0 * spread)       # the white model: several-fold too big


def test_the_white_floor_under_a_broadband_pole_sets_an_honest_bias_sigma():
    """A broadly damped pole (ζ = 0.5 at 2 Hz, 0.3°) still telescopes: its rate has no power at DC, where the
    spectrum is the GX3 white floor — not the flex of the vehicle's band (5 × the floor at 0.3 Hz). The bias
    1σ ``√(S(0)/K)`` against the Monte Carlo spread of the mean residual (40 runs: ±11 % on a std)."""
    rng = np.random.default_rng(4)
    k, runs, white = 12_000, 40, 2.3e-3
    means, sigmas, floors = [], [], []
    for _ in range(runs):
        noise = np.diff(_resonant_tilt(rng, k, 2.0, 0.5, 0.3 * DEG), axis=0) / STEP
        noise += rng.standard_normal((k, 3)) * white
        w = ResidualWhitener.fit(*_grid(k), noise - noise.mean(axis=0), hold_below_hz=0.2)
        floors.append(np.sqrt(np.diagonal(w.S[0]).real))
        sigmas.append(np.sqrt(np.diagonal(w.S[0]).real / k))
        means.append(noise.mean(axis=0))
    assert np.all(np.abs(np.median(floors, axis=0) / white - 1.0) < 0.2), np.median(floors, axis=0)
    spread = np.sqrt(np.mean(np.square(means), axis=0))
    assert np.all(np.abs(np.median(sigmas, axis=0) / spread - 1.0) < 0.3), (np.median(sigmas, axis=0), spread)


def test_the_gx3_white_floor_is_read_above_the_motion_and_the_pole():
    """100 Hz GX3 rates: a vehicle's slow swing, a 0.3° pole mode at 4 Hz and white noise; the floor is the
    variance of the interval means (20 Hz) of the white noise alone, whatever rides on it."""
    from calib.fine_align_spectrum import gx3_white_floor
    from calib.rates import RateIntegral

    rng = np.random.default_rng(5)
    t = np.arange(60_000) * 0.01
    white = rng.standard_normal((t.size, 3)) * np.array([5.2e-3, 4.0e-3, 6.0e-3])
    motion = 0.05 * np.sin(2 * np.pi * 0.1 * t)[:, None] + 2 * np.pi * 4.0 * 0.3 * DEG * np.cos(
        2 * np.pi * 4.0 * t)[:, None] * np.array([1.0, 0.7, 0.2])
    edges = np.arange(1.0, 590.0, STEP)
    a, b = edges[:-1], edges[1:]
    truth = np.var(RateIntegral(t, white).mean(a, b), axis=0)
    floor = gx3_white_floor(RateIntegral(t, motion + white), a, b)
    np.testing.assert_allclose(floor, truth, rtol=0.05)


def _resample(long: ResidualWhitener, like: ResidualWhitener) -> np.ndarray:
    """``long``'s spectral matrices at ``like``'s frequencies."""
    idx = np.clip(np.searchsorted(long.frequencies_hz, like.frequencies_hz), 0, long.S.shape[0] - 1)
    return long.S[idx]


# ---- the truth simulator's flexing dives ---------------------------------------------------


def direct_run(world: str, duration_s: float, seed: int, **options):
    """A simulated flexing dive aligned on its arrays (GX3 at its timer readings' true times, PHINS at
    validity): errors (8,) against the truth and the reported 1σ (8,), and the result."""
    sim = simulate("dive", duration_s, seed, **FLEX_WORLDS[world])
    ms, nav = load_config().microstrain, sim.phins
    t_gx3 = sim.gx3.t_s - sim.params.gx3_time_offset_s
    q_b_to_w = frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad)
    result = fine_align(t_gx3, sim.gx3.gyro_radps, nav.t_s, q_b_to_w, pole_b=ms.lever_arm - ms.pivot,
                        velocity_ned=nav.vel_ned_mps, q_b_to_mu_coarse=ms.q_b_to_mu, noise=ms.noise,
                        options=FineAlignOptions(**options))
    e = frames.log_map(frames.compose(frames.conjugate(result.q_b_to_mu), sim.params.q_b_to_mu_true))
    inside = (sim.gx3.t_s >= result.window[0]) & (sim.gx3.t_s <= result.window[1])
    bias = result.gyro_bias_radps - bias_process(sim)[inside].mean(axis=0)
    err = np.concatenate([e, bias, [result.time_offset_s - sim.params.gx3_time_offset_s, result.clock_skew_ppm]])
    s = result.sigma
    sigma = np.concatenate([np.asarray(s["rotation_mrad"]) * 1e-3, s["gyro_bias_radps"],
                            [s["time_offset_s"], s["clock_skew_ppm"]]])
    return err, sigma, result


@pytest.mark.parametrize("rms_deg, freq_hz, seed", [(0.2, 3.0, 1), (0.4, 1.0, 2)])
def test_30_minute_flexing_dive_meets_the_targets(rms_deg, freq_hz, seed):
    """Issue 14: flex 0.1–0.4° RMS at 1–5 Hz on 30 minutes: rotation < 0.05°, bias < 4e-5 rad/s, τ < 1 ms."""
    FLEX_WORLDS["test"] = {"flex_spectrum": "resonant", "flex_freq_hz": freq_hz, "flex_random_rms_rad": rms_deg * DEG}
    try:
        err, sigma, result = direct_run("test", 1800.0, seed)
        try:
            white_sigma = direct_run("test", 1800.0, seed, spectral_whitening=False)[1]
        except CalibrationError as refusal:  # the complaint at its worst: a good dive refused
            assert "rotation about" in str(refusal)
            white_sigma = np.full(8, np.inf)
    finally:
        del FLEX_WORLDS["test"]
    assert np.degrees(np.linalg.norm(err[:3])) < 0.05
    assert np.abs(err[3:6]).max() < 4e-5 and abs(err[6]) < 1e-3
    assert np.all(np.abs(err / sigma) < 3.0), err / sigma
    assert result.flex is not None and result.flex["tilt_rms_rad"] > 0.5 * rms_deg * DEG
    assert "ftol" not in result.message and "converged" in result.message
    # the white model's σ of the same data, the complaint: several times too large
    assert np.linalg.norm(white_sigma[:3]) > 1.5 * np.linalg.norm(sigma[:3])


def test_10_minute_flexing_dive_meets_its_target():
    err, sigma, _ = direct_run("resonant", 600.0, 4)
    assert np.degrees(np.linalg.norm(err[:3])) < 0.1
    assert np.all(np.abs(err / sigma) < 3.0)


# ---- refusals say which it is ---------------------------------------------------------------


def _refusal(motion, duration: float, seed: int) -> str:
    rng = np.random.default_rng(seed)
    data = generate(motion, random_truth(rng), duration, rng)
    with pytest.raises(CalibrationError) as info:
        fine_align(data.t_gx3, data.gyro, data.t_phins, data.q_b_to_w, noise=load_config().microstrain.noise)
    return str(info.value)


def test_too_short_a_record_is_called_too_short():
    motion = EulerMotion(np.radians([[1.0], [0.8], [0.6]]), np.array([[0.3], [0.4], [0.5]]),
                         np.array([[0.0], [1.0], [2.0]]))
    message = _refusal(motion, 20.0, 30)
    assert "too short" in message and "the rotation about" in message and "ample" not in message


def test_too_little_motion_is_called_so():
    motion = EulerMotion(np.radians([[0.02], [0.015], [0.01]]), np.array([[0.3], [0.4], [0.5]]),
                         np.array([[0.0], [1.0], [2.0]]))
    message = _refusal(motion, 300.0, 31)
    assert "too little motion" in message and "the rotation about" in message and "ample" not in message


def test_align_fine_on_a_flexing_log_says_how_it_weighted_and_plots_the_flex_band(tmp_path, capsys):
    """`polecal simulate --flex-world resonant --out x.mcap`, then `polecal align fine --plot`: plain words
    (no solver jargon), the pole's band in the JSON and the figure."""
    from polecal.cli import main

    log = tmp_path / "dive.mcap"
    assert main(["simulate", "--scenario", "dive", "--duration", "360", "--seed", "5", "--flex-world", "resonant",
                 "--out", str(log)]) == 0
    capsys.readouterr()
    out_json, png = tmp_path / "align.json", tmp_path / "fit.png"
    assert main(["align", "fine", str(log), "--json", str(out_json), "--plot", str(png)]) == 0
    text = capsys.readouterr().out
    assert "converged" in text and "ftol" not in text and "termination" not in text
    assert "weighted by their measured spectrum: pole flex" in text
    import json

    band = json.loads(out_json.read_text())["residual_model"]["flex_band"]
    assert band["low_hz"] < 3.0 < band["high_hz"] and band["peak_hz"] == pytest.approx(3.0, rel=0.1)
    assert band["tilt_rms_deg"] == pytest.approx(0.2, rel=0.3)
    assert png.stat().st_size > 50_000
