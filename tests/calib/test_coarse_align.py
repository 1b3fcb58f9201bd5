"""Coarse alignment (issue 5 §3, report 1.3.1): eq. 1.1 from the config, eq. 1.2 from both AHRS.

Truth: the report's own numbers (eq. 1.1 and its axis mapping, the q ≡ −q remark of 1.4.3),
closed forms built with scipy directly, and the deck simulation, whose ``gx3_clean.q_mu_to_w``
is the true Microstrain attitude and ``params.q_b_to_mu_true`` the true mount.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib import frames
from calib.coarse_align import (
    angle_between_deg,
    coarse_from_ahrs,
    coarse_from_config,
    q_mu_to_w_from_matrix,
    resample_attitude,
)
from calib.config import load_config
from calib.errors import CalibrationError
from fusion.sim import simulate

S = 1.0 / np.sqrt(2.0)
EQ_1_1 = np.array([0.0, -S, 0.0, S])  # report eq. 1.1, ^μ_b q
REPORT_FINE = np.array([0.005587299201945, -0.701485175726093,  # fine_bQu, report 1.4.3
                        -0.002606518723649, 0.712657376573276])


def _heading_error(q_mu_to_w, deg):
    """A magnetometer heading error: the GX3's NED frame turned by ``deg`` about down."""
    err = Rotation.from_rotvec([0.0, 0.0, np.radians(deg)])
    return (err * Rotation.from_quat(q_mu_to_w, scalar_first=True)).as_quat(scalar_first=True)


@pytest.fixture(scope="module")
def deck():
    """Deck run: GX3 true attitude, PHINS attitude at GX3 times; mounted (after the hand part) and still."""
    sim = simulate("deck", 240.0, 1)
    g, p = sim.gx3_clean, sim.phins
    q_b = frames.quat_from_rph(p.roll_rad, p.pitch_rad, p.heading_rad)
    hand_end = sim.truth["segment_t_s"][sim.truth["segment_kind"] == "hand"][-1, 1]
    parts = {}
    for name, sel in (("mounted", (g.t_s > hand_end + 3.0) & (g.t_s < p.t_s[-1])),
                      ("still", (g.t_s > p.t_s[0]) & (g.t_s < 9.0))):
        parts[name] = (g.q_mu_to_w[sel], resample_attitude(p.t_s, q_b, g.t_s[sel]))
    return sim, parts


# --------------------------------------------------------------------------------------------
# Eq. 1.1 and the report's numbers


def test_config_mount_is_eq_1_1_and_maps_the_axes_as_the_report_says():
    q = coarse_from_config(load_config())
    np.testing.assert_allclose(q, EQ_1_1, atol=1e-8)
    v_b = np.random.default_rng(1).normal(size=(20, 3))
    # μx = −bz, μy = −by, μz = −bx
    np.testing.assert_allclose(frames.rotate(q, v_b), -v_b[:, ::-1], atol=1e-7)
    np.testing.assert_allclose(frames.quat_to_matrix(q), [[0, 0, -1], [0, -1, 0], [-1, 0, 0]], atol=1e-7)


def test_q_equals_minus_q_as_the_report_notes():
    # "q2R([0;-7071;0;7071]) == q2R([0;0.7071;0;-0.7071])" (end of 1.4.3)
    np.testing.assert_allclose(frames.quat_to_matrix(EQ_1_1), frames.quat_to_matrix(-EQ_1_1), atol=1e-12)
    assert angle_between_deg(EQ_1_1, -EQ_1_1) == pytest.approx(0.0, abs=1e-6)
    # a 180° rotation: its own inverse, R symmetric
    R = frames.quat_to_matrix(EQ_1_1)
    np.testing.assert_allclose(R, R.T, atol=1e-12)


def test_angle_between_the_reports_fine_and_coarse_mounts():
    expected = np.degrees(2.0 * np.arccos(abs(REPORT_FINE @ EQ_1_1) / np.linalg.norm(REPORT_FINE)))
    fine = REPORT_FINE / np.linalg.norm(REPORT_FINE)
    assert angle_between_deg(fine, EQ_1_1) == pytest.approx(expected, abs=1e-6)
    assert 0.5 < expected < 2.0  # the report's fine alignment is ~1° from eq. 1.1


# --------------------------------------------------------------------------------------------
# Eq. 1.2, closed form


def test_eq_1_2_recovers_a_known_mount_exactly_and_ignores_quaternion_signs():
    rng = np.random.default_rng(5)
    mount = Rotation.random(random_state=11)  # R_bμ
    body = Rotation.random(200, random_state=12)  # R_bw
    mu = body * mount.inv()  # R_μw = R_bw R_μb
    q_mu, q_b = mu.as_quat(scalar_first=True), body.as_quat(scalar_first=True)
    flip = np.where(rng.random((200, 1)) < 0.5, -1.0, 1.0)
    result = coarse_from_ahrs(q_mu * flip, q_b * flip[::-1])
    assert angle_between_deg(result.q_b_to_mu, mount.as_quat(scalar_first=True)) < 1e-6
    assert result.method == "ahrs" and result.samples_used == 200 and result.scatter_rms_deg < 1e-6
    assert result.q_b_to_mu[0] >= 0.0
    tilt = coarse_from_ahrs(q_mu, q_b, heading_trusted=False)
    assert tilt.method == "tilt-wahba"
    assert angle_between_deg(tilt.q_b_to_mu, mount.as_quat(scalar_first=True)) < 1e-6


def test_outliers_are_rejected():
    mount = Rotation.from_quat(EQ_1_1, scalar_first=True) * Rotation.from_rotvec(np.radians([1.0, -2.0, 0.5]))
    k = np.arange(500)
    body = Rotation.from_euler("ZYX", np.column_stack([np.linspace(0, 6, 500), 0.1 * np.sin(k / 7),
                                                       0.1 * np.cos(k / 5)]))
    noise = Rotation.from_rotvec(np.random.default_rng(3).normal(0.0, np.radians(0.05), (500, 3)))
    mu = body * mount.inv() * noise
    glitch = Rotation.from_rotvec([np.radians(30.0), 0.0, 0.0])
    q_mu = mu.as_quat(scalar_first=True)
    q_mu[::20] = (glitch * mu[::20]).as_quat(scalar_first=True)  # 5 % AHRS glitches
    result = coarse_from_ahrs(q_mu, body.as_quat(scalar_first=True), q_b_to_mu_nominal=EQ_1_1)
    assert result.samples_rejected >= 25
    assert angle_between_deg(result.q_b_to_mu, mount.as_quat(scalar_first=True)) < 0.02
    assert result.scatter_rms_deg == pytest.approx(0.05 * np.sqrt(3.0), rel=0.2)
    error_deg = np.degrees(np.linalg.norm(np.radians([1.0, -2.0, 0.5])))
    assert result.angle_from_nominal_deg == pytest.approx(error_deg, abs=0.05)
    json.dumps(result.to_dict())


# --------------------------------------------------------------------------------------------
# The simulated deck


def test_ahrs_mount_matches_the_simulated_truth(deck):
    sim, parts = deck
    q_mu, q_b = parts["mounted"]
    truth = np.array(sim.params.q_b_to_mu_true)
    result = coarse_from_ahrs(q_mu, q_b, q_b_to_mu_nominal=coarse_from_config(load_config()))
    assert angle_between_deg(result.q_b_to_mu, truth) < 0.05
    assert result.angle_from_nominal_deg == pytest.approx(sim.derived["mount_error_deg"], abs=0.05)
    assert result.scatter_rms_deg < 0.2


def test_a_magnetometer_heading_error_spoils_eq_1_2_but_not_the_roll_pitch_variant(deck):
    sim, parts = deck
    q_mu, q_b = parts["mounted"]
    truth = np.array(sim.params.q_b_to_mu_true)
    noise = Rotation.from_rotvec(np.random.default_rng(9).normal(0.0, np.radians(0.05), (len(q_mu), 3)))
    noisy = (Rotation.from_quat(q_mu, scalar_first=True) * noise).as_quat(scalar_first=True)
    bad = _heading_error(noisy, 20.0)
    nominal = coarse_from_config(load_config())
    trusted = coarse_from_ahrs(bad, q_b, q_b_to_mu_nominal=nominal)
    assert angle_between_deg(trusted.q_b_to_mu, truth) > 15.0
    tilt = coarse_from_ahrs(bad, q_b, heading_trusted=False, q_b_to_mu_nominal=nominal)
    assert tilt.method == "tilt-wahba" and tilt.tilt_spread_deg > 3.0
    assert angle_between_deg(tilt.q_b_to_mu, truth) < 0.1


def test_level_vehicle_takes_the_rotation_about_the_vertical_from_the_nominal_mount(deck):
    sim, parts = deck
    q_mu, q_b = parts["still"]
    truth = Rotation.from_quat(sim.params.q_b_to_mu_true, scalar_first=True)
    nominal = coarse_from_config(load_config())
    result = coarse_from_ahrs(_heading_error(q_mu, 20.0), q_b, heading_trusted=False,
                              q_b_to_mu_nominal=nominal)
    assert result.method == "tilt+nominal-heading" and result.tilt_spread_deg < 1.0
    est = Rotation.from_quat(result.q_b_to_mu, scalar_first=True)
    # gravity is matched: R_est d_b = d_μ
    d_b = Rotation.from_quat(q_b, scalar_first=True).inv().apply([0.0, 0.0, 1.0]).mean(axis=0)
    d_mu = Rotation.from_quat(q_mu, scalar_first=True).inv().apply([0.0, 0.0, 1.0]).mean(axis=0)
    assert np.degrees(np.arccos(np.clip(est.apply(d_b / np.linalg.norm(d_b)) @ (d_mu / np.linalg.norm(d_mu)),
                                        -1, 1))) < 0.01
    # what is left of the true mount error is a rotation about the vertical (in μ)
    left = (truth * est.inv()).as_rotvec()
    assert abs(left @ result.unobserved_axis_mu) / np.linalg.norm(left) > 0.99
    left_deg = angle_between_deg(result.q_b_to_mu, truth.as_quat(scalar_first=True))
    assert left_deg < sim.derived["mount_error_deg"]
    with pytest.raises(CalibrationError, match="unobservable"):
        coarse_from_ahrs(q_mu, q_b, heading_trusted=False)


# --------------------------------------------------------------------------------------------
# The GX3 orientation matrix and helpers


def test_orientation_matrix_of_the_real_gx3_frame_maps_ned_to_instrument():
    """gx3.md §5.1: the matrix and accelerometer of a real 0xCC frame (device upside down)."""
    M = np.array([[0.4921, -0.8705, -0.0063], [-0.8705, -0.4919, -0.0192], [0.0136, 0.0149, -0.9998]])
    accel_g = np.array([0.00545, 0.00742, 0.99911])
    q = q_mu_to_w_from_matrix(M)[0]
    # at rest the specific force is "up", (0, 0, −g) in NED; in μ it must read as the accelerometer
    f_mu = frames.rotate(frames.conjugate(q), [0.0, 0.0, -1.0])
    assert np.degrees(np.arccos(f_mu @ accel_g / np.linalg.norm(accel_g))) < 1.5
    wrong = frames.rotate(q, [0.0, 0.0, -1.0])  # the transposed reading fails the same check
    assert np.degrees(np.arccos(wrong @ accel_g / np.linalg.norm(accel_g))) > 1.5


def test_orientation_matrix_round_trip_and_refusals():
    rot = Rotation.random(5, random_state=3)
    M = np.transpose(rot.as_matrix(), (0, 2, 1))  # R_wμ of q_mu_to_w
    q = q_mu_to_w_from_matrix(M)
    assert max(angle_between_deg(a, b) for a, b in zip(q, rot.as_quat(scalar_first=True), strict=True)) < 1e-9
    with pytest.raises(CalibrationError, match="not a rotation"):
        q_mu_to_w_from_matrix(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(CalibrationError, match="not a rotation"):
        q_mu_to_w_from_matrix(2.0 * np.eye(3))
    with pytest.raises(CalibrationError, match="shape"):
        q_mu_to_w_from_matrix(np.eye(4))


def test_resample_attitude_slerps_and_refuses_extrapolation():
    q = Rotation.from_rotvec([[0.0, 0.0, 0.0], [0.0, 0.0, np.radians(10.0)]]).as_quat(scalar_first=True)
    mid = resample_attitude([0.0, 1.0], q, [0.5])[0]
    rotvec = Rotation.from_quat(mid, scalar_first=True).as_rotvec()
    np.testing.assert_allclose(rotvec, [0.0, 0.0, np.radians(5.0)], atol=1e-12)
    with pytest.raises(CalibrationError, match="outside"):
        resample_attitude([0.0, 1.0], q, [1.5])


def test_bad_input_is_refused():
    q = np.tile([1.0, 0.0, 0.0, 0.0], (4, 1))
    with pytest.raises(CalibrationError, match=r"q_b_to_w must have shape \(4, 4\)"):
        coarse_from_ahrs(q, q[:3])
    bad = q.copy()
    bad[2] = [2.0, 0.0, 0.0, 0.0]
    with pytest.raises(CalibrationError, match=r"q_mu_to_w\[2\].*not a unit quaternion"):
        coarse_from_ahrs(bad, q)
    bad[2] = [np.nan, 0.0, 0.0, 1.0]
    with pytest.raises(CalibrationError, match="not finite"):
        coarse_from_ahrs(q, bad)
