"""Baseline estimators: dolfyn's recipe on closed forms, and each baseline's behaviour on a simulated dive."""

import numpy as np
import pytest
from scipy.signal import butter, filtfilt

from fusion.compare import baselines
from fusion.errors import FusionError
from tests.fusion.filters.test_fusion_cases import make_case

FS = 50.0


def _t(duration_s):
    return np.arange(int(duration_s * FS)) / FS


def test_dolfyn_velacc_integrates_motion_above_the_filter_band():
    t = _t(600.0)
    f, amp = 0.5, 0.2  # m/s² at 0.5 Hz ≫ 0.03 Hz
    acc = np.zeros((len(t), 3))
    acc[:, 0] = amp * np.cos(2 * np.pi * f * t)
    acc[:, 2] = 9.81  # gravity (and any constant) leaves with the low-pass
    vel = baselines.dolfyn_velacc(acc, FS)
    mid = slice(len(t) // 4, 3 * len(t) // 4)
    expected = amp / (2 * np.pi * f) * np.sin(2 * np.pi * f * t)
    # The first-order high-pass keeps (f/f_a)²/(1 + (f/f_a)²) = 99.6 % at 0.5 Hz; edge effects of the
    # slow velocity filter reach into the middle at the 1 % level.
    np.testing.assert_allclose(vel[mid, 0], expected[mid], atol=0.02 * amp / (2 * np.pi * f))
    assert np.max(np.abs(vel[mid, 2])) < 1e-6


def test_dolfyn_velacc_removes_motion_below_the_filter_band():
    t = _t(3000.0)
    acc = np.zeros((len(t), 3))
    acc[:, 1] = 0.01 * np.cos(2 * np.pi * 0.002 * t)  # 0.002 Hz ≪ 0.03 Hz
    vel = baselines.dolfyn_velacc(acc, FS)
    true_vel = 0.01 / (2 * np.pi * 0.002)
    mid = slice(len(t) // 4, 3 * len(t) // 4)
    assert np.max(np.abs(vel[mid, 1])) < 0.01 * true_vel


def test_dolfyn_velacc_is_the_filter_composition_dolfyn_documents():
    """First-order Butterworth filtfilt low-pass subtracted, cumulative trapezoid, second-order low-pass of
    the velocity at a third of the frequency subtracted (reference/anchors.md §1.2) — built here from
    scipy's filters step by step; and accel_filtfreq = 0 subtracts the mean."""
    rng = np.random.default_rng(3)
    acc = rng.normal(size=(4000, 3)).cumsum(axis=0) * 1e-3
    b1, a1 = butter(1, 0.03 / (FS / 2))
    b2, a2 = butter(2, 0.01 / (FS / 2))
    hp = acc - filtfilt(b1, a1, acc, axis=0)
    v = np.concatenate([np.zeros((1, 3)), np.cumsum((hp[1:] + hp[:-1]) / 2 / FS, axis=0)])
    v = v - filtfilt(b2, a2, v, axis=0)
    np.testing.assert_allclose(baselines.dolfyn_velacc(acc, FS), v, atol=1e-12)
    mean_removed = baselines.dolfyn_velacc(acc, FS, accel_filtfreq=0.0, vel_filtfreq=0.0)
    centred = acc - acc.mean(axis=0)
    ref = np.concatenate([np.zeros((1, 3)), np.cumsum((centred[1:] + centred[:-1]) / 2 / FS, axis=0)])
    np.testing.assert_allclose(mean_removed, ref, atol=1e-12)


def test_dolfyn_velrot_is_omega_cross_vector():
    omega = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(baselines.dolfyn_velrot(omega, [0.3, 0.0, 0.0]), [[0.0, 0.3, 0.0], [0.0, 0.0, 0.0]])
    with pytest.raises(FusionError, match="shape"):
        baselines.dolfyn_velacc(np.zeros((5, 2)), FS)
    with pytest.raises(FusionError, match="filter frequencies"):
        baselines.dolfyn_velacc(np.zeros((50, 3)), FS, accel_filtfreq=30.0)


@pytest.fixture(scope="module")
def case():
    return make_case("dive", 300.0, 4, flex_rms_deg=0.2, flex_hz=2.0)


def test_baseline_behaviour_on_a_dive(case):
    inp, geo = case.inputs, case.geometry
    none = case.rms(baselines.no_correction(inp))
    assert none == pytest.approx(np.sqrt(np.mean(np.sum(case.dv_true[case.keep] ** 2, axis=1))))
    # Gyro-only: white gyro noise across the pole, N_g √fs |r| per axis on two axes (bias known).
    gyro = case.rms(baselines.gyro_only(inp, geo))
    expected = case.noise.gyro_white_radps_rthz * np.sqrt(100.0) * np.linalg.norm(geo.pole_m) * np.sqrt(2.0)
    assert gyro == pytest.approx(expected, rel=0.1)
    # Accelerometer-only drifts with the uncorrected bias: |b_a| t on the first straight leg.
    acc = baselines.accel_only(inp, geo)
    err = np.linalg.norm(acc - case.dv_true, axis=1)
    t = inp.t_s - inp.t_s[0]
    leg = (t > 5.0) & (t < 20.0)
    bias = np.linalg.norm(case.sim.params.accel_bias_mps2)
    assert np.median(err[leg] / t[leg]) == pytest.approx(bias, rel=0.3)
    assert case.rms(acc) > 10 * none
    # dolfyn-style: follows the flex (the motion is above its 0.03 Hz band) but not the bias rotating
    # with the vehicle — better than nothing here, worse than the filters.
    dolfyn = case.rms(baselines.dolfyn_delta_v(inp, geo))
    assert dolfyn < none
    rot = baselines.dolfyn_delta_v(inp, geo, point_b=geo.adv_lever_arm_m) - baselines.dolfyn_delta_v(inp, geo)
    rel = (inp.omega_mu_radps - geo.gyro_bias_radps) @ geo.R_mu_b.T - inp.omega_b_radps
    np.testing.assert_allclose(rot, np.cross(rel, geo.adv_lever_arm_m - geo.lever_arm_m), atol=1e-15)
