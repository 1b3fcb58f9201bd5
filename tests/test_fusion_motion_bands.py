"""Motion correction by frequency band (issue 15; DESIGN.md §5.10): fusion.bands against closed
forms, and polecal's head velocity against the baselines on a short simulated NMEA dive with a
4.8 °/s turn, judged against the simulator's truth (the heavy study is bench/bench_motion.py)."""

from __future__ import annotations

import numpy as np
import pytest

from bench.bench_motion import BASELINES, TURN, compose, verdict
from fusion import baselines
from fusion.bands import BAND_NAMES, band_errors, band_z
from fusion.filters import StrapdownOptions, run_offline
from fusion.inputs import align_inputs
from fusion.nav_derived import derived_noise
from tests.test_fusion_cases import make_case

KEYS = ("v_mu_ned_mps", "v_adv_ned_mps")


def test_a_sine_lands_in_its_band_with_its_rms():
    t = np.arange(0.0, 120.0, 0.01)
    amp = {0.05: 3e-3, 0.5: 2e-3, 3.0: 1e-3, 20.0: 0.5e-3}
    e = np.zeros((len(t), 3))
    for f, a in amp.items():
        e[:, 0] += a * np.sin(2 * np.pi * f * t)
    b = band_errors(t, e)
    for a, name in zip(amp.values(), BAND_NAMES[:4], strict=True):
        assert b[name] == pytest.approx(a / np.sqrt(2.0), rel=1e-3)
    assert b["total"] ** 2 == pytest.approx(sum(b[n] ** 2 for n in BAND_NAMES[:4]), rel=1e-9)  # Parseval
    const = band_errors(t, np.tile([1e-3, 0.0, 0.0], (len(t), 1)))
    assert const["1-min"] == pytest.approx(1e-3) and const["<0.1 Hz"] == pytest.approx(1e-3)


def test_band_z_of_white_noise_at_its_sigma_is_one_in_total_and_split_by_bandwidth():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 600.0, 0.01)
    sigma = np.full((len(t), 3), 2e-3)
    z = band_z(t, rng.standard_normal((len(t), 3)) * sigma, sigma)
    assert z["total"] == pytest.approx(1.0, abs=0.01)
    assert z["10-50 Hz"] == pytest.approx(np.sqrt(40.0 / 50.0), abs=0.01)


@pytest.fixture(scope="module")
def nmea_turn():
    """A 300 s NMEA-only (5 Hz) dive whose first 180° turn (4.8 °/s peak) is inside the run, pole
    flexing 0.2° at 3 Hz: polecal (full + strapdown blend) and the baselines a user could apply."""
    case = make_case("dive", 300.0, 2, flex_rms_deg=0.2, flex_hz=3.0, phins_rate_hz=5.0, **TURN)
    nan = np.full_like(case.sim.phins.rates_b_radps, np.nan)
    import dataclasses
    nav = dataclasses.replace(case.sim.phins, rates_b_radps=nan, accel_b_mps2=nan)
    inputs = align_inputs(case.sim.gx3, nav)
    geo = case.geometry
    noise = derived_noise(case.noise, 5.0, lever_arm_m=geo.lever_arm_m)
    polecal = run_offline(inputs, "full", geo, noise, strapdown=StrapdownOptions(phins_rate_hz=5.0))
    seed = run_offline(inputs, "seed", geo, noise)
    est = {"polecal": {k: getattr(polecal, k) for k in KEYS},
           "rigid": compose(inputs, geo, np.zeros((len(inputs), 3))),
           "mhkit": None,
           "dolfyn+PHINS": compose(inputs, geo, baselines.dolfyn_delta_v(inputs, geo)),
           "seed": {k: getattr(seed, k) for k in KEYS},
           "gyro": compose(inputs, geo, baselines.gyro_only(inputs, geo))}
    return case, inputs, polecal, est


@pytest.mark.parametrize("key", KEYS)
def test_polecal_beats_every_baseline_in_every_band(nmea_turn, key):
    """Issue 15 targets: per band ≤ 1.25 × the best baseline + 0.25 mm/s, total ≤ 0.6 × the best
    baseline's (mhkit, an optional extra, is in the bench only)."""
    case, inputs, _, est = nmea_turn
    k = case.keep
    bands = {m: None if est[m] is None else band_errors(inputs.t_s[k], (est[m][key] - case.truth[key])[k])
             for m in ("polecal",) + BASELINES}
    ok, misses = verdict(bands)
    assert ok, misses


def test_the_world_velocity_follows_the_truth_through_the_turn(nmea_turn):
    """The turn of issue 15 (5-s means of v_mu reached 12 mm/s at 4.8 °/s elsewhere): here every
    5-s mean inside the turn stays within 2.5 mm/s of the simulator's truth, and the turn's are no
    worse than the straight legs' (what is left is the PHINS velocity noise below the crossover)."""
    case, inputs, polecal, _ = nmea_turn
    yaw = np.degrees(np.abs(case.truth["omega_b_radps"][:, 2]))
    assert yaw.max() > 4.5
    err = polecal.v_mu_ned_mps - case.truth["v_mu_ned_mps"]
    n = 500
    starts = [i for i in range(0, len(err) - n, n) if case.keep[i]]
    turning = [i for i in starts if yaw[i:i + n].mean() > 2.0]
    straight = [i for i in starts if yaw[i:i + n].max() < 0.5]
    assert len(turning) >= 4 and len(straight) >= 4

    def means(rows):
        return np.array([np.linalg.norm(err[i:i + n].mean(axis=0)) for i in rows])

    assert means(turning).max() < 2.5e-3, means(turning)
    assert np.sqrt(np.mean(means(turning) ** 2)) < 1.5 * np.sqrt(np.mean(means(straight) ** 2)) + 0.5e-3


def test_the_reported_sigma_covers_the_blended_velocity_error(nmea_turn):
    """RMS z of polecal's v_mu per axis within 0.6–2.5. Not yet the issue's 0.7–1.3: the blend's σ
    is too small by up to ~2× on the horizontal axes (bench/RESULTS.md `motion`: 1.3–1.7 in total,
    1.1–1.4 in 0.1–1 Hz), the strapdown's acceleration error from the flex-tilt error being
    larger than its drift model allows; this bound guards against it growing."""
    case, inputs, polecal, _ = nmea_turn
    k = case.keep
    z = (polecal.v_mu_ned_mps - case.truth["v_mu_ned_mps"])[k] / polecal.sigma_v_mu_ned_mps[k]
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((rms > 0.6) & (rms < 2.5)), rms


def test_structure_fit_recovers_white_noise_on_a_random_walk():
    """d = white (σ = 3 mm/s) + random walk (√q = 2e-3 m/s/√s), one row per 0.2 s: the fit's σ²
    and q within 10 % (robust variance of lagged differences is 2σ² + q m Δt)."""
    from fusion.strapdown import structure_fit

    rng = np.random.default_rng(7)
    n, dt, sigma, q = 20000, 0.2, 3e-3, (2e-3) ** 2
    d = sigma * rng.standard_normal((n, 3)) + np.cumsum(np.sqrt(q * dt) * rng.standard_normal((n, 3)), axis=0)
    s2, qv = structure_fit(d, dt)
    np.testing.assert_allclose(s2, sigma**2, rtol=0.1)
    np.testing.assert_allclose(qv, q, rtol=0.1)


def test_the_blend_does_not_depend_on_how_the_run_is_cut(nmea_turn):
    """Fed in chunks of 3 000 or 17 000 samples, the blend is the one of the whole run to within
    what the Δv filter's own result changes with the cut (its re-linearised passes work per
    block: ~1e-5 m/s); the blend adds no cut dependence of its own."""
    from fusion.filters import iter_offline, nominal_step
    from fusion.filters.result import FusionResult

    case, inputs, polecal, _ = nmea_turn
    noise = derived_noise(case.noise, 5.0, lever_arm_m=case.geometry.lever_arm_m)
    for size in (3000, 17000):
        parts = list(iter_offline(inputs.chunks(size), "full", case.geometry, noise, lag_s=None,
                                  dt=nominal_step(inputs.t_s), strapdown=StrapdownOptions(phins_rate_hz=5.0)))
        cut = FusionResult.concatenate(parts)
        dv = np.abs(cut.dv_b_mps - polecal.dv_b_mps).max()
        assert dv < 1e-4
        assert np.abs(cut.v_mu_ned_mps - polecal.v_mu_ned_mps).max() < 2.0 * dv + 1e-8
