"""Truth simulator consistency against independent computation (DESIGN.md §6).

Every check rebuilds a quantity from stored truth with :mod:`calib.frames` (scipy) and
finite differences — never with the simulator's own kinematics — and compares it with what
the simulator emitted. Tolerances are derived from the finite-difference truncation error
at the step used (stated in each test).
"""

import math

import numpy as np
import pytest

from calib import frames as F
from fusion.sim import simulate

G_NED = np.array([0.0, 0.0, 9.80665])


def _aligned(sc: str, duration: float, truth_rate: float, gx3_offset: float = 0.0, **kw):
    """A run whose GX3 validity times fall on the truth grid (no drift, clock offset 0)."""
    return simulate(sc, duration, seed=3, truth_rate_hz=truth_rate, gx3_clock_offset_s=0.0,
                    gx3_time_offset_s=gx3_offset, gx3_drift_ppm=0.0, **kw)


def _grid_index(t: np.ndarray, rate: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Truth-grid indices k of sample times t (exactly on the grid), and which samples have k±1."""
    k = np.rint(t * rate).astype(np.int64)
    assert np.allclose(k / rate, t, atol=1e-9, rtol=0.0)
    ok = (k > 0) & (k < n - 1)
    return k[ok], ok


def _body_rate_fd(q: np.ndarray, k: np.ndarray, h: float) -> np.ndarray:
    """Central-difference body rate: q_{k+1} = q_{k-1} ⊗ Exp(2hω) (rates in the rotating frame)."""
    return F.log_map(F.compose(F.conjugate(q[k - 1]), q[k + 1])) / (2.0 * h)


@pytest.fixture(scope="module")
def deck():
    # Hand rotations (1 rad/s peak) and crane swings: truth at 1 kHz, h = 1 ms; GX3 samples
    # 2 ms off the 5 ms kinks of the flex forcing (see ``flex``).
    return _aligned("deck", 240.0, 1000.0, gx3_offset=0.002)


@pytest.fixture(scope="module")
def flex():
    # Strong flex (2 Hz, ~0.3° RMS). The flex forcing is piecewise linear on the 200 Hz grid,
    # so the tip acceleration has kinks every 5 ms; the GX3 samples are put 2.5 ms off them
    # (time offset) so that the central differences (h = 0.5 ms) never straddle a kink.
    return _aligned("flex", 60.0, 2000.0, gx3_offset=0.0025)


def test_vehicle_rates_and_accelerations_match_differentiated_attitude_and_velocity(deck):
    t = deck.truth
    h = 1e-3
    k = np.arange(1, len(t["t_s"]) - 1)
    # Central differences: error h²/6·|third derivative| ≲ 1e-6 for these C3 motions.
    def close(a, b):
        np.testing.assert_allclose(a[k], b[k], atol=2e-6, rtol=0)

    close(np.concatenate([[[0, 0, 0]], _body_rate_fd(t["q_b_to_w"], k, h), [[0, 0, 0]]]), t["omega_b_radps"])
    close(np.gradient(t["omega_b_radps"], h, axis=0), t["alpha_b_radps2"])
    close(np.gradient(t["pos_ned_m"], h, axis=0), t["vel_ned_mps"])
    close(np.gradient(t["vel_ned_mps"], h, axis=0), t["accel_ned_mps2"])
    assert np.abs(t["omega_b_radps"]).max() > 0.1  # the swings really happened


def test_phins_rates_and_specific_force_match_differentiated_truth(deck):
    t, nav = deck.truth, deck.phins_clean
    h = 1e-3
    k, ok = _grid_index(nav.t_s, 1000.0, len(t["t_s"]))
    np.testing.assert_allclose(nav.rates_b_radps[ok], _body_rate_fd(t["q_b_to_w"], k, h), atol=2e-6, rtol=0)
    accel = (t["pos_ned_m"][k + 1] - 2.0 * t["pos_ned_m"][k] + t["pos_ned_m"][k - 1]) / h**2
    f_b = F.rotate(F.conjugate(t["q_b_to_w"][k]), accel - G_NED)
    np.testing.assert_allclose(nav.accel_b_mps2[ok], f_b, atol=2e-5, rtol=0)  # roundoff 1e-13 m / h²
    roll, pitch, heading = F.rph_from_quat(t["q_b_to_w"][k])
    np.testing.assert_allclose(nav.roll_rad[ok], roll, atol=1e-12)
    np.testing.assert_allclose(nav.pitch_rad[ok], pitch, atol=1e-12)
    assert np.all(F.angle_between(F.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad)[ok],
                                  t["q_b_to_w"][k]) < 1e-9)


@pytest.mark.parametrize("run", ["deck", "flex"])
def test_gx3_clean_rates_match_differentiated_microstrain_attitude(run, request):
    res = request.getfixturevalue(run)
    rate = res.params.truth_rate_hz
    t, g = res.truth, res.gx3_clean
    k, ok = _grid_index(g.t_s, rate, len(t["t_s"]))
    omega = _body_rate_fd(t["q_mu_to_w"], k, 1.0 / rate)
    # deck: h²/6·|ω̈| with |ω̈| ≲ 5 rad/s³ at h = 1 ms; flex: |ω̈| ≈ 0.27·(4π)² rad/s³ at h = 0.5 ms.
    np.testing.assert_allclose(g.gyro_radps[ok], omega, atol=5e-6, rtol=0)
    assert F.angle_between(g.q_mu_to_w[ok], t["q_mu_to_w"][k]).max() < 1e-12


@pytest.mark.parametrize("run", ["deck", "flex"])
def test_gx3_clean_specific_force_matches_differentiated_microstrain_position(run, request):
    res = request.getfixturevalue(run)
    rate = res.params.truth_rate_hz
    t, g = res.truth, res.gx3_clean
    k, ok = _grid_index(g.t_s, rate, len(t["t_s"]))
    h = 1.0 / rate
    p = t["p_mu_ned_m"]
    accel = (p[k + 1] - 2.0 * p[k] + p[k - 1]) / h**2
    f_mu = F.rotate(F.conjugate(t["q_mu_to_w"][k]), accel - G_NED)
    # Truncation h²/12·|p⁗| of the flex vibration: ≈ 2.4e-5 m/s² for deck (h = 1 ms) and
    # 1.3e-5 m/s² for flex (h = 0.5 ms), scaling as h² (checked); roundoff ~1e-13 m/h² ≤ 4e-7.
    # Both are far below the accelerometer noise per sample (7.8e-3 m/s²).
    tolerance = {"deck": 1e-4, "flex": 5e-5}[run]
    np.testing.assert_allclose(g.accel_mps2[ok], f_mu, atol=tolerance, rtol=0)
    assert np.abs(g.accel_mps2 - g.accel_mps2.mean(axis=0)).max() > 0.1  # non-trivial motion


def test_microstrain_velocity_is_report_eq_2_4_on_the_truth(flex):
    t, p = flex.truth, flex.params
    h = 1.0 / p.truth_rate_hz
    lever, pivot = np.array(p.lever_arm_m), np.array(p.pivot_m)
    # Eq. 2.4: v_μ = v_b + R_bw(ω_b × l + Δv), with l the pole tip's current position in b,
    # p + Exp(δθ)(l − p) (DESIGN.md §5.6), and Δv its velocity relative to b (differenced).
    r = pivot + F.rotate(F.exp_map(t["flex_tilt_rad"]), lever - pivot)
    delta_v = np.gradient(r, h, axis=0)
    v_mu = t["vel_ned_mps"] + F.rotate(t["q_b_to_w"], np.cross(t["omega_b_radps"], r) + delta_v)
    k = slice(1, -1)
    # h²/6·|r'''| with |r'''| ≈ 2.1 m·0.0075 rad·(4π)³ ≈ 30 m/s³ at h = 0.5 ms.
    np.testing.assert_allclose(t["v_mu_ned_mps"][k], v_mu[k], atol=5e-6, rtol=0)
    v_fd = np.gradient(t["p_mu_ned_m"], h, axis=0)
    np.testing.assert_allclose(v_fd[k], t["v_mu_ned_mps"][k], atol=5e-6, rtol=0)
    assert np.abs(delta_v).max() > 0.01  # the flex term matters here


def test_rigid_pole_microstrain_and_adv_velocity_are_eq_2_4_exactly():
    res = simulate("dive", 60.0, seed=5, flex_random_rms_rad=0.0, flex_vehicle_gain=0.0)
    t, p = res.truth, res.params
    assert np.all(t["flex_tilt_rad"] == 0.0)
    for lever, key in ((p.lever_arm_m, "v_mu_ned_mps"), (p.adv_lever_arm_m, "v_adv_ned_mps")):
        expect = t["vel_ned_mps"] + F.rotate(t["q_b_to_w"], np.cross(t["omega_b_radps"], np.array(lever)))
        np.testing.assert_allclose(t[key], expect, atol=1e-12, rtol=0)
    q_mu_b = F.conjugate(np.array(res.derived["q_b_to_mu_true"]))
    assert F.angle_between(t["q_mu_to_b"], q_mu_b).max() < 1e-9


def _cumulative(dq: np.ndarray) -> np.ndarray:
    """Prefix products d₀ ⊗ d₁ ⊗ … ⊗ dᵢ (Hillis–Steele scan with calib.frames.compose)."""
    out = dq.copy()
    step = 1
    while step < len(out):
        out[step:] = F.compose(out[:-step], out[step:])
        step *= 2
    return out


def _integrate(t: np.ndarray, omega: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """Attitude from body rates: 4th-order step integral plus the Magnus commutator h²/12 ω₀×ω₁."""
    h = np.diff(t)[:, None]
    w = np.concatenate([2 * omega[:1] - omega[1:2], omega, 2 * omega[-1:] - omega[-2:-1]])
    integral = h / 24.0 * (-w[:-3] + 13.0 * w[1:-2] + 13.0 * w[2:-1] - w[3:])
    increments = integral + h**2 / 12.0 * np.cross(omega[:-1], omega[1:])
    steps = np.concatenate([q0[None], F.exp_map(increments)])
    return _cumulative(steps)


@pytest.mark.parametrize("scenario", ["deck", "flex"])
def test_integrating_clean_gx3_rates_reproduces_microstrain_attitude(scenario):
    res = simulate(scenario, 240.0, seed=4)  # default, random clock offsets and drift
    g = res.gx3_clean
    q = _integrate(g.t_s, g.gyro_radps, g.q_mu_to_w[0])
    # Local error ~h⁵·|ω⁽⁴⁾| per 10 ms step; over 24 000 steps it stays < 1e-5 rad (0.0006°).
    assert F.angle_between(q, g.q_mu_to_w).max() < 1e-5
    # (gx3_clean.q_mu_to_w is the stored truth at the GX3 times: see the differentiation test.)
    assert F.angle_between(g.q_mu_to_w[0], g.q_mu_to_w).max() > 0.1  # it really turned


def test_earth_rate_is_in_the_gx3_gyros_when_the_latitude_is_set():
    lat = 47.9
    plain = simulate("dive", 120.0, seed=6)
    earth = simulate("dive", 120.0, seed=6, latitude_deg=lat)
    omega_ie = 7.292115e-5 * np.array([math.cos(math.radians(lat)), 0.0, -math.sin(math.radians(lat))])
    g = earth.gx3_clean
    expected = F.rotate(F.conjugate(g.q_mu_to_w), omega_ie)
    np.testing.assert_allclose(g.gyro_radps - plain.gx3_clean.gyro_radps, expected, atol=1e-15, rtol=0)
    np.testing.assert_allclose(np.linalg.norm(expected, axis=1), 7.292115e-5, rtol=1e-12)
    # Earth rate removed, the rates again integrate to the attitude.
    q = _integrate(g.t_s, g.gyro_radps - expected, g.q_mu_to_w[0])
    assert F.angle_between(q, g.q_mu_to_w).max() < 1e-5
    np.testing.assert_array_equal(earth.phins_clean.rates_b_radps, plain.phins_clean.rates_b_radps)


def test_adv_measures_current_minus_head_velocity_in_its_flexed_frame():
    res = simulate("flex", 30.0, seed=7, truth_rate_hz=1600.0)
    t, p, adv = res.truth, res.params, res.adv_clean
    k, ok = _grid_index(adv.t_s, 1600.0, len(t["t_s"]) + 1)
    q_adv_b = F.conjugate(np.array(p.q_b_to_adv))
    q_adv_b = np.broadcast_to(q_adv_b, (len(k), 4))
    q_adv_w = F.compose(t["q_b_to_w"][k], F.compose(F.exp_map(t["flex_tilt_rad"][k]), q_adv_b))
    expected = F.rotate(F.conjugate(q_adv_w), t["current_ned_mps"][k] - t["v_adv_ned_mps"][k])
    np.testing.assert_allclose(adv.vel_xyz_mps[ok], expected, atol=1e-12, rtol=0)
    assert F.angle_between(t["q_adv_to_w"][k], q_adv_w).max() < 1e-12
    # The head position: p_b + R_bw(p + Exp(δθ)(l_adv − p)); its derivative is v_adv (h = 0.625 ms,
    # truncation h²/6·|p‴| ≈ 4e-6 m/s).
    pivot, lever = np.array(p.pivot_m), np.array(p.adv_lever_arm_m)
    head = pivot + F.rotate(F.exp_map(t["flex_tilt_rad"]), lever - pivot)
    np.testing.assert_allclose(t["p_adv_ned_m"], t["pos_ned_m"] + F.rotate(t["q_b_to_w"], head), atol=1e-9)
    v_fd = np.gradient(t["p_adv_ned_m"], 1.0 / 1600.0, axis=0)[1:-1]
    np.testing.assert_allclose(v_fd, t["v_adv_ned_mps"][1:-1], atol=2e-5, rtol=0)
    noise = res.adv.vel_xyz_mps - adv.vel_xyz_mps
    assert abs(noise.std() / p.adv_noise_mps - 1.0) < 0.1
