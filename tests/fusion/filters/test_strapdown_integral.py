"""fusion.filters.strapdown: the strapdown velocity with its band-limited correction is the integral of the
sampled acceleration, against closed forms (sines well below and near the Nyquist frequency, a constant,
a ramp), and the blend takes the pole's high-frequency motion from it on a simulated 5 Hz pole."""

from __future__ import annotations

import numpy as np
import pytest

from bench.bench_motion import TURN
from fusion.compare.bands import band_errors
from fusion.filters import StrapdownOptions, run_offline
from fusion.filters.strapdown import BANDLIMITED_HALF_WIDTH, bandlimited_correction, strapdown_velocity
from tests.fusion.filters.test_fusion_cases import make_case

H = 0.01  # the GX3's 100 Hz step, s


def _velocity(t, a):
    v, _ = strapdown_velocity(t, a)
    return v + bandlimited_correction(t, a)


def _interior(x):
    return x[2 * BANDLIMITED_HALF_WIDTH:-2 * BANDLIMITED_HALF_WIDTH]


@pytest.mark.parametrize("freq_hz", [0.2, 5.0, 20.0, 30.0, 40.0])
def test_a_sampled_sine_integrates_to_its_closed_form(freq_hz):
    """a = A sin(ωt) per axis: v = A (1 − cos ωt)/ω (v(0) = 0), within 0.5 % of its amplitude up to
    0.8 × Nyquist; the Adams–Moulton rule alone is off by 4 % at 20 Hz and 26 % at 30 Hz."""
    t = np.arange(0.0, 20.0, H)
    w = 2 * np.pi * freq_hz
    a = np.stack([np.sin(w * t + phase) for phase in (0.0, 1.0, 2.0)], axis=1)
    exact = np.stack([(np.cos(phase) - np.cos(w * t + phase)) / w for phase in (0.0, 1.0, 2.0)], axis=1)
    amp = 1.0 / w
    got = _velocity(t, a)
    offset = np.mean(_interior(got - exact), axis=0)  # the first samples' start (v(0) = 0) differs by a constant
    assert np.abs(_interior(got - exact - offset)).max() < 5e-3 * amp
    if freq_hz >= 20.0:
        am3, _ = strapdown_velocity(t, a)
        am3_err = _interior(am3 - exact)
        assert np.abs(am3_err - am3_err.mean(axis=0)).max() > 0.03 * amp


def test_a_constant_and_a_ramp_get_no_correction():
    """Both rules are exact on a linear acceleration: the correction has no gain there (10 nm/s: rounding
    of the kernel's weights)."""
    t = np.arange(0.0, 5.0, H)
    a = np.stack([np.full_like(t, 9.81), 0.3 * t, 1.0 - 0.05 * t], axis=1)
    assert np.abs(bandlimited_correction(t, a)).max() < 1e-8


def test_the_correction_stays_out_of_a_gap_and_the_ends():
    t = np.arange(0.0, 10.0, H)
    t = np.concatenate([t[:500], t[520:]])  # a 0.2 s dropout
    a = np.stack([np.sin(2 * np.pi * 25.0 * t)] * 3, axis=1)
    delta = bandlimited_correction(t, a)
    m = BANDLIMITED_HALF_WIDTH
    assert np.all(delta[:m] == 0.0) and np.all(delta[-m:] == 0.0)
    assert np.all(delta[500 - m + 1:500 + m - 1] == 0.0)
    assert np.abs(delta[200:300]).max() > 1e-4  # and is there elsewhere


def test_the_blend_takes_the_tip_motion_of_a_5_hz_pole_above_10_hz():
    """0.1° at 5 Hz, Std Bin PHINS (bench/RESULTS.md motion: 18.6 mm/s of 10–50 Hz motion at the GX3):
    the blended velocity's 10–50 Hz error was 0.77 mm/s with the Adams–Moulton rule alone."""
    case = make_case("dive", 180.0, 3, flex_rms_deg=0.1, flex_hz=5.0, phins_rate_hz=20.0, **TURN)
    res = run_offline(case.inputs, "full", case.geometry, case.noise, strapdown=StrapdownOptions(phins_rate_hz=20.0))
    k = case.keep
    err = band_errors(case.inputs.t_s[k], (res.v_mu_ned_mps - case.truth["v_mu_ned_mps"])[k])
    motion = band_errors(case.inputs.t_s[k], case.truth["v_mu_ned_mps"][k] - case.truth["v_mu_ned_mps"][k].mean(0))
    assert motion["10-50 Hz"] > 10e-3
    assert err["10-50 Hz"] < 0.5e-3


def _pushed(blend, inputs, result, cuts) -> tuple[np.ndarray, np.ndarray]:
    """Blended v_mu and its σ (N, 3) with the rows pushed in the pieces between ``cuts``."""
    from fusion.filters.result import FusionResult

    edges = [0, *cuts, len(result)]
    out = [part for lo, hi in zip(edges[:-1], edges[1:], strict=True)
           for part in blend.push(inputs.slice(lo, hi), result.slice(lo, hi))]
    both = FusionResult.concatenate(out + blend.flush())
    return both.v_mu_ned_mps, both.sigma_v_mu_ned_mps


def test_the_blend_does_not_depend_on_how_its_rows_are_cut():
    """One push against pushes of one row, of three (most with no PHINS row in them), of random sizes, and
    cuts on the rows where the noise is fitted (the first, then every FIT_EVERY rows): in exact mode the
    same velocity and σ to rounding; with the fixed lag a chunk is smoothed once at least ``lag_s`` of
    later rows are in, so where the cuts fall moves it by what lies beyond the lag (< 1e-9 m/s)."""
    from fusion.filters.strapdown import FIT_AT, FIT_EVERY, VelocityBlend

    case = make_case("dive", 150.0, 4, flex_rms_deg=0.2, flex_hz=3.0, phins_rate_hz=20.0, **TURN)
    inputs, geo, noise = case.inputs, case.geometry, case.noise
    result = run_offline(inputs, "full", geo, noise)
    options = StrapdownOptions(phins_rate_hz=20.0)
    probe = VelocityBlend(geo, noise, options, exact=True)
    probe.push(inputs, result)
    rows_t = np.asarray(probe.drift.t)  # the blend's rows, one per PHINS period
    fit_rows = [n - 1 for n in sorted(FIT_AT) + [FIT_EVERY] if n <= len(rows_t)]
    at_fits = np.searchsorted(inputs.t_s, rows_t[fit_rows]).tolist()
    rng = np.random.default_rng(2)
    n = len(result)
    cuttings = {
        "ones": list(range(1, 400)) + [2000, 2001, 2002],
        "threes": list(range(3, 1500, 3)),
        "random": np.unique(np.cumsum(rng.integers(1, 400, 200))).tolist(),
        "at the fits": sorted(set(at_fits + [c + 1 for c in at_fits])),
    }
    for exact in (True, False):
        whole = _pushed(VelocityBlend(geo, noise, options, exact=exact), inputs, result, [])
        for name, cuts in cuttings.items():
            cuts = [c for c in cuts if 0 < c < n]
            got = _pushed(VelocityBlend(geo, noise, options, exact=exact), inputs, result, cuts)
            for a, b in zip(got, whole, strict=True):
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 if exact else 1e-9,
                                           err_msg=f"{name}, exact={exact}")
