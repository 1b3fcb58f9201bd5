"""The seed and full filters on simulated dives with known truth (issue 6 §2–3, "Must show").

Truth: fusion.sim at the reference noise levels, Δv_b evaluated exactly at the GX3 times
(tests/fusion/filters/test_fusion_cases.py). Error statistics leave out the first 60 s (start-up), the
consistency ones the first 120 s (the report's α = 10 start is deliberately pessimistic).
"""

import dataclasses

import numpy as np
import pytest
from scipy.stats import chi2

from fusion.compare import baselines
from fusion.errors import FusionError
from fusion.filters import (
    RECORD_KEYS,
    EngineOptions,
    FullOptions,
    MonitorOptions,
    iter_offline,
    make_filter,
    run_offline,
)
from fusion.filters.seed import SeedModel
from fusion.model.inputs import FIELDS, FusionInputs
from tests.fusion.filters.test_fusion_cases import make_case

LO, HI = chi2.ppf([0.025, 0.975], 3)


@pytest.fixture(scope="module")
def dive():
    case = make_case("dive", 600.0, 2)
    return case, run_offline(case.inputs, "full", case.geometry, case.noise)


@pytest.fixture(scope="module")
def flexed():
    case = make_case("dive", 600.0, 1, flex_rms_deg=0.3, flex_hz=3.0)
    return case, run_offline(case.inputs, "full", case.geometry, case.noise)


def _nees(case, dv, cov, start_s=120.0):
    keep = case.keep & (case.inputs.t_s > case.inputs.t_s[0] + start_s)
    e = dv[keep] - case.dv_true[keep]
    return np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov[keep]), e)


def test_full_forward_is_within_3_mm_s_on_the_dive_preset(dive):
    case, res = dive
    assert case.rms(res.dv_b_forward_mps) <= 3e-3
    assert case.rms(res.dv_b_mps) < case.rms(res.dv_b_forward_mps)  # the smoother helps
    assert case.rms(res.dv_b_mps) < 0.1 * case.rms(baselines.no_correction(case.inputs))


def test_full_smoothed_beats_every_baseline_under_pole_flex(flexed):
    case, res = flexed
    inp, geo = case.inputs, case.geometry
    seed = run_offline(inp, "seed", geo, case.noise)
    none = case.rms(baselines.no_correction(inp))
    best = min(case.rms(baselines.gyro_only(inp, geo)), case.rms(baselines.dolfyn_delta_v(inp, geo)),
               case.rms(seed.dv_b_forward_mps), case.rms(seed.dv_b_mps))
    full = case.rms(res.dv_b_mps)
    assert full <= 0.05 * none
    assert full <= 0.5 * best
    # The accelerometer alone drifts away (no bias correction, no gyro).
    assert case.rms(baselines.accel_only(inp, geo)) > 10 * none


@pytest.mark.parametrize("which", ["dive", "flexed"])
def test_one_sigma_is_honest(which, request):
    """Per-sample NEES of Δv_b inside its 95 % χ²₃ interval for about 95 % of the samples (90–99 %),
    and its mean near 3 (a consistent filter) — forward and smoothed."""
    case, res = request.getfixturevalue(which)
    for dv, cov in ((res.dv_b_forward_mps, res.cov_dv_b_forward), (res.dv_b_mps, res.cov_dv_b)):
        nees = _nees(case, dv, cov)
        inside = np.mean((nees >= LO) & (nees <= HI))
        assert 0.90 <= inside <= 0.99
        assert 1.8 <= nees.mean() <= 4.2


def test_noise_scales_start_at_the_report_safety_factors_and_adapt(dive):
    case, res = dive
    assert res.alpha[0] == pytest.approx(10.0, rel=0.1) and res.beta[0] == pytest.approx(1.5, rel=0.1)
    late = case.inputs.t_s > case.inputs.t_s[0] + 300.0
    assert np.all(res.alpha[late] <= 2.5) and np.all(res.beta[late] == pytest.approx(1.0))
    assert any(e.kind == "adapt" for e in res.events)
    # 2 degrees of freedom across the pole: the mean NIS of a consistent filter is 2.
    assert np.mean(res.nis[late]) == pytest.approx(2.0, rel=0.1)


def test_an_injected_gyro_bias_step_is_detected_and_the_filter_recovers():
    case = make_case("dive", 420.0, 3)
    step_t, step = case.inputs.t_s[0] + 240.0, np.array([0.0, 4e-3, 0.0])  # rad/s on μ y
    gyro = case.inputs.omega_mu_radps.copy()
    gyro[case.inputs.t_s >= step_t] += step
    inputs = dataclasses.replace(case.inputs, omega_mu_radps=gyro)
    res = run_offline(inputs, "full", case.geometry, case.noise, smooth=False)
    alarms = [e for e in res.events if e.kind == "divergence"]
    assert alarms and step_t < alarms[0].t_s < step_t + 5.0
    t = inputs.t_s
    before = (t > step_t - 120.0) & (t < step_t)
    after = t > step_t + 60.0
    err = np.linalg.norm(res.dv_b_mps - case.dv_true, axis=1)
    assert np.sqrt(np.mean(err[after] ** 2)) < 2.0 * np.sqrt(np.mean(err[before] ** 2))
    # The new bias is learnt: its observable part (across the pole, in μ) within 3σ + the drift prior.
    truth = np.array(case.sim.params.gyro_bias_radps) + step
    across = np.linalg.svd(np.cross(case.geometry.pole_m, np.eye(3)) @ case.geometry.R_mu_b)[2][:2]
    miss = (res.gyro_bias_radps[-1] - truth) @ across.T
    assert np.all(np.abs(miss) < 3.0 * res.sigma_gyro_bias_radps[-1].max() + 2e-4)


def test_seed_model_is_the_report_filter_with_the_measurement_fixed():
    case = make_case("dive", 30.0, 5)
    model = SeedModel(case.geometry, case.noise, 0.01, p0="report")
    lin, R, L = model.linear, case.geometry.R_mu_b, np.cross(case.geometry.lever_arm_m, np.eye(3)).T
    # DESIGN.md §5.4: H = [I, −[l×] R_μb, 0] (the report's H has no block on Δv).
    np.testing.assert_allclose(lin.H, np.hstack([np.eye(3), -L @ R, np.zeros((3, 3))]), atol=1e-15)
    # Eq. 3.17: Δv driven by −R_μb b_a only; biases random walks (with the slow reversion added).
    np.testing.assert_allclose(lin.F[:3], np.hstack([np.zeros((3, 6)), -R]), atol=1e-15)
    assert np.all(np.diag(lin.F)[3:] < 0.0) and np.all(np.diag(lin.F)[3:] > -1e-2)
    # Eq. 3.22 (per-step variance of the differenced velocity 2σ_v²) and 3.32.
    noise = case.noise
    assert lin.Qc[0, 0] == pytest.approx(noise.accel_white_mps2_rthz**2 + 2 * noise.phins_velocity_mps**2 / 0.01)
    np.testing.assert_allclose(np.diag(lin.P0), np.repeat([100.0, 5.0, 10.0], 3))
    # Its measurement is the report's eq. 3.5 with the alignment bias: (R_μb ω̃ − ω_b) × l.
    _, _, y = model.inputs(case.inputs)
    manual = np.cross((case.inputs.omega_mu_radps - case.geometry.gyro_bias_radps) @ R.T - case.inputs.omega_b_radps,
                      case.geometry.lever_arm_m)
    np.testing.assert_allclose(y, manual, atol=1e-15)


def test_fixed_lag_smoother_equals_the_exact_one_away_from_the_end(dive):
    case, exact = dive
    parts = list(iter_offline(case.inputs.chunks(20_000), "full", case.geometry, case.noise, lag_s=120.0))
    assert sum(len(p) for p in parts) == len(case.inputs) and len(parts) > 2
    dv = np.concatenate([p.dv_b_mps for p in parts])
    diff = np.linalg.norm(dv - exact.dv_b_mps, axis=1)
    assert np.sqrt(np.mean(diff**2)) < 0.05 * case.rms(exact.dv_b_mps)


def test_records_carry_exactly_the_contract_keys(dive):
    _, res = dive
    records = list(res.slice(100, 105).records())
    assert len(records) == 5
    for k, rec in enumerate(records):
        assert tuple(rec) == RECORD_KEYS
        for key in RECORD_KEYS:
            assert rec[key] == pytest.approx(getattr(res, key)[100 + k].tolist())
    assert sum(len(c) for c in res.chunks(7000)) == len(res)
    np.testing.assert_allclose(res.sigma_dv_b_mps, np.sqrt(np.diagonal(res.cov_dv_b, axis1=1, axis2=2)))


def test_world_velocities_of_the_microstrain_and_the_adv_head(dive):
    case, res = dive
    keep = case.keep
    for column, truth in (("v_mu_ned_mps", "v_mu_ned_mps"), ("v_adv_ned_mps", "v_adv_ned_mps")):
        z = (getattr(res, column) - case.truth[truth])[keep] / getattr(res, "sigma_" + column)[keep]
        # Dominated by the PHINS velocity noise (3 mm/s): normalised errors of about unit RMS.
        assert 0.7 < np.sqrt(np.mean(z**2)) < 1.3


def test_live_filter_runs_the_same_model_sample_by_sample():
    case = make_case("dive", 40.0, 6)
    same = FullOptions()  # the live filter's prior; offline would identify its own from the data
    offline = run_offline(case.inputs, "full", case.geometry, case.noise, smooth=False, full_options=same)
    live = make_filter("full", case.geometry, case.noise, dt=0.01, full_options=same)
    out, times = [], []
    import time

    for k in range(len(case.inputs)):
        sample = {name: getattr(case.inputs, name)[k] for name in FIELDS}
        t0 = time.perf_counter()
        rec = live.step(sample)
        times.append(time.perf_counter() - t0)
        out.append(rec["dv_b_mps"])
        assert tuple(rec) == RECORD_KEYS
    out = np.array(out)
    keep = case.inputs.t_s > case.inputs.t_s[0] + 10.0
    assert np.sqrt(np.mean((out - offline.dv_b_mps)[keep] ** 2)) < 2e-4
    assert np.median(times) < 5e-3
    assert set(live.last) >= {"sigma_dv_b_mps", "flex_tilt_rad", "nis", "alpha"}


def test_a_gap_is_propagated_exactly_and_reported():
    case = make_case("dive", 200.0, 7)
    t = case.inputs.t_s
    hole = (t > t[0] + 100.0) & (t < t[0] + 101.5)
    kept = FusionInputs(**{name: getattr(case.inputs, name)[~hole] for name in FIELDS})
    res = run_offline(kept, "full", case.geometry, case.noise)
    assert any(e.kind == "gap" for e in res.events)
    tk = kept.t_s
    dv_true = case.dv_true[~hole]
    err = np.linalg.norm(res.dv_b_mps - dv_true, axis=1)
    before, after = (tk > tk[0] + 60) & (tk < tk[0] + 100), tk > tk[0] + 110
    assert np.sqrt(np.mean(err[after] ** 2)) < 2.0 * np.sqrt(np.mean(err[before] ** 2))


def test_earth_rate_modelled_with_a_latitude():
    """With a latitude the gyros see the earth rate (7.3e-5 rad/s); the full model removes it, else it
    leaks into the gyro bias estimate (DESIGN.md §5.7). Noise-free sensors, so that the leak shows."""
    quiet = {name: 0.0 for name in (
        "gyro_white_radps_rthz", "accel_white_mps2_rthz", "gyro_bias_instability_radps", "gyro_bias_walk_radps2_rthz",
        "accel_bias_instability_mps2", "accel_bias_walk_mps3_rthz", "phins_velocity_noise_mps",
        "phins_attitude_noise_rad", "phins_gyro_white_radps_rthz", "phins_accel_white_mps2_rthz",
        "phins_attitude_quantum_rad")}
    case = make_case("dive", 200.0, 8, latitude_deg=60.0, **quiet)
    truth = np.array(case.sim.params.gyro_bias_radps)
    across = np.linalg.svd(np.cross(case.geometry.pole_m, np.eye(3)) @ case.geometry.R_mu_b)[2][:2]
    late = case.inputs.t_s > case.inputs.t_s[0] + 100
    misses = []
    for earth in (True, False):
        res = run_offline(case.inputs, "full", case.geometry, case.noise, full_options=FullOptions(earth_rate=earth))
        misses.append(np.sqrt(np.mean(((res.gyro_bias_radps[late] - truth) @ across.T) ** 2)))
    assert misses[0] < 1e-5 and misses[1] > 2e-5


def test_bad_arguments_are_refused():
    case = make_case("dive", 20.0, 9)
    with pytest.raises(FusionError, match="unknown fusion model"):
        run_offline(case.inputs, "kalman")
    with pytest.raises(FusionError, match="at least 3 samples"):
        run_offline(case.inputs.slice(0, 2))
    bad = case.inputs.f_mu_mps2.copy()
    bad[10, 1] = np.nan
    with pytest.raises(FusionError, match="f_mu_mps2 is not finite at row 10"):
        dataclasses.replace(case.inputs, f_mu_mps2=bad)
    t = case.inputs.t_s.copy()
    t[50] = t[49]
    with pytest.raises(FusionError, match="t_s must increase"):
        dataclasses.replace(case.inputs, t_s=t)
    with pytest.raises(FusionError, match="monitor option"):
        EngineOptions(monitor=MonitorOptions(lowpass_s=0.0))
