"""The full model's flex prior identified from the data (fusion.filters.full.identify_flex_tilt_rms; issue 15):
the slow sag gravity shows against the simulator's truth, a rigid pole's prior well below the fixed
0.05° floor it had, and what that buys on the NMEA dive with a clean PHINS velocity, judged against
the rigid-body formula on the same run."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import butter, filtfilt

from bench.bench_motion import run_scenario, verdict
from fusion.filters.full import HIGHPASS_HZ, _sag_variance, identify_flex_tilt_rms
from tests.fusion.filters.test_fusion_cases import make_case

SPAN_S = 120.0  # what fusion.filters.IDENTIFY_S gives the identification
TURN = {"turn_s": 82.0, "leg_s": 60.0}
WORLDS = {  # name: simulator overrides: poles whose only flex is the sag the vehicle's motion forces; a rigid one
    "1 Hz pole, sag only": {"flex_rms_deg": 1e-5, "flex_hz": 1.0},
    "2 Hz pole, sag only": {"flex_rms_deg": 1e-5, "flex_hz": 2.0},
    "rigid": {"flex_random_rms_rad": 1e-7, "flex_vehicle_gain": 0.0},
}


@pytest.fixture(scope="module")
def worlds():
    return {name: make_case("dive", SPAN_S, 2, **TURN, **kw) for name, kw in WORLDS.items()}


def _true_slow_tilt_rms(case) -> float:
    """RMS |δθ| of the simulator's flex tilt below HIGHPASS_HZ, rad (its mean taken out)."""
    b, a = butter(2, HIGHPASS_HZ * 2.0 * 0.01)
    slow = filtfilt(b, a, case.truth["flex_tilt_rad"], axis=0)
    return float(np.sqrt(np.sum(np.mean((slow - slow.mean(axis=0)) ** 2, axis=0))))


@pytest.mark.parametrize("name", ["1 Hz pole, sag only", "2 Hz pole, sag only"])
def test_the_sag_gravity_shows_is_the_simulators_slow_tilt(worlds, name):
    case = worlds[name]
    axis = case.geometry.pole_m / np.linalg.norm(case.geometry.pole_m)
    seen = math.sqrt(_sag_variance(case.inputs, case.geometry, axis, 0.01))
    truth = _true_slow_tilt_rms(case)
    assert truth > math.radians(0.02)  # the world has a sag worth seeing
    assert seen == pytest.approx(truth, rel=0.3)


@pytest.mark.parametrize("name", ["1 Hz pole, sag only", "2 Hz pole, sag only"])
def test_the_prior_covers_a_sag_the_gyros_cannot_see(worlds, name):
    """The prior's RMS is about the true flex tilt's (its mean taken out: the sag is below the gyros'
    high-pass). 0.83–1.29 × over seeds 1–3 and both poles; the fixed 0.05° floor it replaces gave a
    1 Hz pole's 0.21° as little as 0.05° (seed 3)."""
    case = worlds[name]
    prior = identify_flex_tilt_rms(case.inputs, case.geometry, case.noise)
    true_rms = float(np.sqrt(np.sum(np.var(case.truth["flex_tilt_rad"], axis=0))))
    assert prior >= 0.75 * true_rms


def test_a_rigid_pole_gets_a_prior_well_below_the_old_fixed_floor(worlds):
    case = worlds["rigid"]
    assert identify_flex_tilt_rms(case.inputs, case.geometry, case.noise) < math.radians(0.025)


@pytest.fixture(scope="module")
def clean_velocity_dive():
    """bench.bench_motion's rigid NMEA dive with a near-perfect PHINS velocity (the issue's own rigid
    dive, where the rigid-body formula is at 0.22 mm/s), 300 s: every method's band errors."""
    return run_scenario("nmea rigid, clean PHINS velocity", 300.0)["bands"]


@pytest.mark.parametrize("key", ["v_mu_ned_mps", "v_adv_ned_mps"])
def test_on_a_rigid_pole_with_a_clean_phins_velocity_every_band_is_within_target(clean_velocity_dive, key):
    """Per band ≤ 1.25 × the best baseline + 0.25 mm/s (the 0.1–1 Hz band was 0.73 against 0.63 with
    the fixed floor: the Δv filter's tilt error through gravity)."""
    _, misses = verdict(clean_velocity_dive[key])
    assert [m for m in misses if not m.startswith("total")] == []


@pytest.mark.xfail(strict=True, reason="total 0.54 mm/s (600 s) against 0.6 × 0.44 of the rigid-body formula, which "
                                       "a clean PHINS velocity on a rigid pole makes nearly exact: the target is what "
                                       "a blend of every method with weights fitted to the truth reaches (0.23; "
                                       "bench/RESULTS.md motion, oracle)")
def test_on_a_rigid_pole_with_a_clean_phins_velocity_the_total_is_within_target(clean_velocity_dive):
    ok, misses = verdict(clean_velocity_dive["v_mu_ned_mps"])
    assert ok, misses
