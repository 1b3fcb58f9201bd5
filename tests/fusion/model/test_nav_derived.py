"""Body rates, angular acceleration and specific force derived from an NMEA-only PHINS (fusion.model.nav_derived).

Closed forms: attitudes built with scipy (``R_bw(t) = R_0 Exp(ω t)``, DESIGN.md §3: ``R_bw = Rz(h) Ry(p)
Rx(r)``, so ``d/dt R_bw = R_bw [ω×]`` with the constant body rate ω) and polynomial velocities, whose
specific force is ``f_b = R_bwᵀ (dv/dt − [0, 0, g])`` exactly. Noise: Monte-Carlo white attitude and
velocity errors through the derivation against :func:`derived_noise`. Simulator: a short ``dive`` with
the PHINS rates and specific force removed, fused by ``full``, against the truth and the Std Bin run.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from acq.log.arrays import load_log_arrays
from acq.samples import NavSamples
from fusion.errors import FusionError
from fusion.filters import run_offline
from fusion.model.inputs import align_inputs
from fusion.model.nav_derived import (
    DerivedNavSamples,
    derive_body_kinematics,
    derived_noise,
    needs_derivation,
)
from fusion.model.noise import ImuNoise
from polecal.sim_log import write_sim_log
from tests.fusion.filters.test_fusion_cases import make_case

G = 9.80665
RATE_HZ = 20.0


def nav_from(t, rotations: Rotation, vel_ned, rates=None, accel=None) -> NavSamples:
    """NavSamples of attitudes (scipy, body → NED) and velocities; rates / specific force NaN unless given."""
    heading, pitch, roll = rotations.as_euler("ZYX").T
    n = len(t)
    nan = np.full((n, 3), np.nan)
    return NavSamples(t_s=np.asarray(t, float), utc_s=np.asarray(t, float), roll_rad=roll, pitch_rad=pitch,
                      heading_rad=np.mod(heading, 2 * math.pi), rates_b_radps=nan if rates is None else rates,
                      vel_ned_mps=np.asarray(vel_ned, float), accel_b_mps2=nan if accel is None else accel,
                      lat_deg=np.zeros(n), lon_deg=np.zeros(n), depth_m=np.zeros(n))


R0 = Rotation.from_euler("ZYX", [2.1, -0.05, 0.08])  # heading 120°, pitch −3°, roll 5°
OMEGA = np.array([0.02, -0.015, 0.2])  # rad/s, b: mostly yaw, so pitch and roll stay small


def spinning(t):
    return R0 * Rotation.from_rotvec(np.outer(t, OMEGA))


def test_constant_rate_about_a_fixed_axis_gives_that_rate_and_no_acceleration():
    t = np.arange(0.0, 30.0, 1.0 / RATE_HZ)
    nav = derive_body_kinematics(nav_from(t, spinning(t), np.zeros((t.size, 3))))
    assert isinstance(nav, DerivedNavSamples) and set(nav.derived) == {"rates_b_radps", "accel_b_mps2"}
    np.testing.assert_allclose(nav.rates_b_radps, np.broadcast_to(OMEGA, (t.size, 3)), atol=1e-9)
    np.testing.assert_allclose(nav.alpha_b_radps2, 0.0, atol=1e-8)


def test_a_dropped_epoch_does_not_bend_the_rates():
    t = np.delete(np.arange(0.0, 20.0, 1.0 / RATE_HZ), [57, 200, 201])
    nav = derive_body_kinematics(nav_from(t, spinning(t), np.zeros((t.size, 3))))
    np.testing.assert_allclose(nav.rates_b_radps, np.broadcast_to(OMEGA, (t.size, 3)), atol=1e-7)


@pytest.mark.parametrize("spin", [False, True])
def test_constant_acceleration_gives_the_specific_force(spin):
    t = np.arange(0.0, 20.0, 1.0 / RATE_HZ)
    a = np.array([0.1, -0.05, 0.02])
    rot = spinning(t) if spin else Rotation.concatenate([R0] * t.size)
    nav = derive_body_kinematics(nav_from(t, rot, np.array([1.2, 0.3, -0.1]) + np.outer(t, a)))
    expected = rot.inv().apply(a - [0.0, 0.0, G])
    np.testing.assert_allclose(nav.accel_b_mps2, expected, atol=1e-9)


def test_constant_jerk_is_followed_without_lag_and_rest_reads_minus_g_up():
    """A cubic fit's slope is exact on a quadratic velocity (no curvature bias, no delay); at rest
    and level f_b = [0, 0, −g] (FSD: up is −z)."""
    t = np.arange(0.0, 20.0, 1.0 / RATE_HZ)
    a0, jerk = np.array([0.05, 0.0, -0.02]), np.array([-0.01, 0.004, 0.002])
    level = Rotation.identity(t.size)
    nav = derive_body_kinematics(nav_from(t, level, np.outer(t, a0) + 0.5 * np.outer(t**2, jerk)))
    np.testing.assert_allclose(nav.accel_b_mps2, a0 + np.outer(t, jerk) - [0.0, 0.0, G], atol=1e-9)
    rest = derive_body_kinematics(nav_from(t, level, np.zeros((t.size, 3))))
    np.testing.assert_allclose(rest.accel_b_mps2, np.broadcast_to([0.0, 0.0, -G], (t.size, 3)), atol=1e-12)


def test_gaps_split_the_derivation():
    """Two runs with different constant rates across a 3 s gap: each keeps its own rate up to its ends."""
    t1 = np.arange(0.0, 10.0, 1.0 / RATE_HZ)
    t2 = np.arange(13.0, 23.0, 1.0 / RATE_HZ)
    w2 = np.array([-0.1, 0.03, 0.05])
    rot2 = spinning(np.array([10.0]))[0] * Rotation.from_rotvec(np.outer(t2 - 13.0, w2))
    t = np.concatenate([t1, t2])
    nav = nav_from(t, Rotation.concatenate([spinning(t1), rot2]), np.zeros((t.size, 3)))
    out = derive_body_kinematics(nav, max_gap_s=1.0)
    np.testing.assert_allclose(out.rates_b_radps[: t1.size], np.broadcast_to(OMEGA, (t1.size, 3)), atol=1e-9)
    np.testing.assert_allclose(out.rates_b_radps[t1.size:], np.broadcast_to(w2, (t2.size, 3)), atol=1e-9)


def test_reported_columns_are_kept_and_only_missing_ones_derived():
    t = np.arange(0.0, 10.0, 1.0 / RATE_HZ)
    reported = np.tile([0.3, 0.2, 0.1], (t.size, 1))  # HSATIT: rates, no specific force
    nav = nav_from(t, spinning(t), np.zeros((t.size, 3)), rates=reported)
    assert needs_derivation(nav)
    out = derive_body_kinematics(nav)
    assert out.derived == ("accel_b_mps2",) and out.alpha_b_radps2 is None
    np.testing.assert_array_equal(out.rates_b_radps, reported)
    full = nav_from(t, spinning(t), np.zeros((t.size, 3)), rates=reported, accel=np.zeros((t.size, 3)))
    assert not needs_derivation(full)


def test_bad_input_is_named():
    t = np.arange(0.0, 5.0, 1.0 / RATE_HZ)
    nav = nav_from(t, spinning(t), np.zeros((t.size, 3)))
    bad = nav.vel_ned_mps.copy()
    bad[17, 1] = np.nan
    with pytest.raises(FusionError, match=r"vel_ned_mps is not finite at epoch 17"):
        derive_body_kinematics(dataclasses.replace(nav, vel_ned_mps=bad))
    with pytest.raises(FusionError, match="rate_window_s must be a positive"):
        derive_body_kinematics(nav, rate_window_s=0.0)
    with pytest.raises(FusionError, match="increasing"):
        derive_body_kinematics(dataclasses.replace(nav, t_s=t[::-1].copy()))
    with pytest.raises(FusionError, match="PHINS rate"):
        derived_noise(ImuNoise.from_config(), 0.0, lever_arm_m=[1.0, 0.0, 0.0])


def test_derived_noise_matches_monte_carlo_errors():
    """White attitude and velocity errors through the derivation: per-epoch RMS of ω_b and f_b against
    the densities derived_noise adds (σ² = N²·rate)."""
    rng = np.random.default_rng(5)
    n = 40_000
    t = np.arange(n) / RATE_HZ
    sig_att, sig_vel = 3.5e-5, 3e-3
    rot = Rotation.from_rotvec(rng.standard_normal((n, 3)) * sig_att)  # level, noisy
    nav = derive_body_kinematics(nav_from(t, rot, rng.standard_normal((n, 3)) * sig_vel))
    mid = slice(200, -200)  # away from the one-sided fits at the ends
    base = ImuNoise.from_config(phins_gyro_white_radps_rthz=0.0, phins_accel_white_mps2_rthz=0.0,
                                phins_attitude_rad=sig_att, phins_velocity_mps=sig_vel)
    only_rates = derived_noise(base, RATE_HZ, lever_arm_m=[0.0, 0.0, 0.0], force=False)
    only_force = derived_noise(base, RATE_HZ, lever_arm_m=[0.0, 0.0, 0.0], rates=False)
    sigma_w = only_rates.phins_gyro_white_radps_rthz * math.sqrt(RATE_HZ)
    sigma_f = only_force.phins_accel_white_mps2_rthz * math.sqrt(RATE_HZ)
    lever = derived_noise(base, RATE_HZ, lever_arm_m=[2.0, 0.0, 0.0], force=False).phins_accel_white_mps2_rthz
    sigma_alpha = lever * math.sqrt(RATE_HZ) / 2.0
    assert np.std(nav.accel_b_mps2[mid] - [0.0, 0.0, -G], axis=0) == pytest.approx(np.full(3, sigma_f), rel=0.08)
    # Rates are fitted at the interval midpoints and interpolated half a step to the epochs, which
    # derived_noise leaves out: it overestimates their noise by 10–20 %, never underestimates it.
    for measured, predicted in ((nav.rates_b_radps, sigma_w), (nav.alpha_b_radps2, sigma_alpha)):
        ratio = np.std(measured[mid], axis=0) / predicted
        assert np.all((ratio > 0.78) & (ratio < 1.0)), ratio


@pytest.fixture(scope="module")
def dive():
    return make_case("dive", 180.0, 1)


def stripped(nav: NavSamples) -> NavSamples:
    nan = np.full_like(nav.rates_b_radps, np.nan)
    return dataclasses.replace(nav, rates_b_radps=nan, accel_b_mps2=nan)


def test_simulated_dive_fused_from_nmea_only_inputs(dive):
    """Measured here (180 s, seed 1): ω_b, α_b, f_b errors 1.6e-4 rad/s, 8.9e-4 rad/s², 2.9e-3 m/s²; smoothed
    Δv error 1.04 mm/s against 0.72 with Std Bin (1.45×), forward 1.62 mm/s, NEES 2.95 (bench/RESULTS.md
    `nmea fusion`, 600 s, seeds 1–3: 1.08–1.16 against 0.77–0.81 mm/s, NEES 3.1–4.6). Bounds with margin."""
    c = dive
    inputs = align_inputs(c.sim.gx3, stripped(c.sim.phins))
    np.testing.assert_array_equal(inputs.t_s, c.inputs.t_s)  # same rows: FusionInputs unchanged in shape
    k, tr = c.keep, c.truth

    def rms(e):
        return float(np.sqrt(np.mean(np.sum(e[k] ** 2, axis=1))))

    assert rms(inputs.omega_b_radps - tr["omega_b_radps"]) < 3e-4
    assert rms(inputs.alpha_b_radps2 - tr["alpha_b_radps2"]) < 2e-3
    assert rms(inputs.f_b_mps2 - tr["f_b_mps2"]) < 5e-3
    noise = derived_noise(c.noise, c.sim.params.phins_rate_hz, lever_arm_m=c.geometry.lever_arm_m)
    derived = run_offline(inputs, "full", c.geometry, noise)
    stdbin = run_offline(c.inputs, "full", c.geometry, c.noise)
    err_d, err_s = c.rms(derived.dv_b_mps), c.rms(stdbin.dv_b_mps)
    assert err_d < 1.8e-3 and err_d < 2.0 * err_s
    assert c.rms(derived.dv_b_forward_mps) < 3e-3  # the dive target of the fusion bench holds
    e = derived.dv_b_mps[k] - c.dv_true[k]
    nees = float(np.mean(np.einsum("ni,nij,nj->n", e, np.linalg.inv(derived.cov_dv_b[k]), e)))
    assert 1.0 < nees < 6.0


def test_nmea_log_aligns_like_the_std_bin_log(tmp_path):
    """The raw-channel path: an NMEA log (no rates, 3-decimal print) read back and aligned gives inputs
    close to those of the Std Bin log of the same run."""
    from fusion.sim import simulate

    sim = simulate("dive", 60.0, 2)
    inputs = {}
    for protocol in ("nmea", "stdbin"):
        arrays = load_log_arrays(write_sim_log(sim, tmp_path / f"{protocol}.mcap", phins_protocol=protocol, adv=False))
        assert arrays.phins_has_rates == (protocol == "stdbin")
        inputs[protocol] = align_inputs(arrays.gx3, arrays.phins)
    a, b = inputs["nmea"], inputs["stdbin"]
    np.testing.assert_array_equal(a.t_s, b.t_s)
    inner = (a.t_s > a.t_s[0] + 5.0) & (a.t_s < a.t_s[-1] - 5.0)
    assert np.sqrt(np.mean((a.omega_b_radps - b.omega_b_radps)[inner] ** 2)) < 3e-4
    assert np.sqrt(np.mean((a.f_b_mps2 - b.f_b_mps2)[inner] ** 2)) < 5e-3
