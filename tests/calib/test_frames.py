"""Frames and rotations (calib.frames) against closed forms and the report's numbers."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from calib import frames

Q_COARSE = np.array([0.0, -1 / np.sqrt(2), 0.0, 1 / np.sqrt(2)])  # report eq. 1.1, q_b_to_mu

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
quats = arrays(float, 4, elements=finite).filter(lambda q: np.linalg.norm(q) > 1e-3)
rotvecs = arrays(float, 3, elements=st.floats(-3.0, 3.0, allow_nan=False))
vectors = arrays(float, 3, elements=finite)


def test_report_coarse_quaternion_axis_mapping():
    """Eq. 1.1 maps μx = −bz, μy = −by, μz = −bx (DESIGN.md §3)."""
    R = frames.quat_to_matrix(Q_COARSE)
    for b, mu in [((1, 0, 0), (0, 0, -1)), ((0, 1, 0), (0, -1, 0)), ((0, 0, 1), (-1, 0, 0))]:
        np.testing.assert_allclose(R @ np.array(b, float), mu, atol=1e-15)
    np.testing.assert_allclose(frames.rotate(Q_COARSE, [1.0, 2.0, 3.0]), [-3.0, -2.0, -1.0], atol=1e-15)


def test_q_and_minus_q_same_matrix_report_note():
    """Report 1.4.3: q2R([0;-.7071;0;.7071]) == q2R([0;.7071;0;-.7071])."""
    np.testing.assert_allclose(frames.quat_to_matrix(Q_COARSE), frames.quat_to_matrix(-Q_COARSE), atol=1e-15)
    assert frames.angle_between(Q_COARSE, -Q_COARSE) == pytest.approx(0.0, abs=1e-12)


def test_report_coarse_to_fine_angle_is_1_15_deg():
    """The report's fine quaternion (1.4.3 output) is 1.15° from its coarse one."""
    q_fine = [0.005587299201945, -0.701485175726093, -0.002606518723649, 0.712657376573276]
    assert np.degrees(frames.angle_between(Q_COARSE, q_fine)) == pytest.approx(1.15, abs=0.005)


def test_rph_closed_form():
    """Heading 90° turns north into east; roll 90° (starboard down) turns body-down into world-west."""
    q = frames.quat_from_rph(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(frames.rotate(q, [1.0, 0, 0]), [0, 1.0, 0], atol=1e-15)
    q = frames.quat_from_rph(np.pi / 2, 0.0, 0.0)
    np.testing.assert_allclose(frames.rotate(q, [0, 0, 1.0]), [0, -1.0, 0], atol=1e-15)
    q = frames.quat_from_rph(0.0, np.radians(30), 0.0)  # bow up: the body x axis points up (−z NED)
    np.testing.assert_allclose(frames.rotate(q, [1.0, 0, 0]), [np.cos(np.radians(30)), 0, -0.5], atol=1e-15)


def test_skew_is_cross_product():
    rng = np.random.default_rng(1)
    v, u = rng.normal(size=(2, 10, 3))
    np.testing.assert_allclose(frames.skew(v) @ u[..., None], np.cross(v, u)[..., None], atol=1e-14)


def test_vectorised_shapes():
    q = frames.exp_map(np.random.default_rng(2).normal(size=(4, 5, 3)))
    assert q.shape == (4, 5, 4)
    assert frames.quat_to_matrix(q).shape == (4, 5, 3, 3)
    assert frames.log_map(q).shape == (4, 5, 3)
    assert frames.compose(q, Q_COARSE).shape == (4, 5, 4)
    r, p, h = frames.rph_from_quat(q)
    assert r.shape == p.shape == h.shape == (4, 5)


def test_bad_quaternion_shape_is_a_clear_error():
    with pytest.raises(ValueError, match="4 components"):
        frames.quat_to_matrix([1.0, 0.0, 0.0])


@given(quats)
def test_matrix_round_trip(q):
    q2 = frames.matrix_to_quat(frames.quat_to_matrix(q))
    assert frames.angle_between(q, q2) < 1e-7
    assert q2[0] >= 0.0


@given(rotvecs)
def test_exp_log_round_trip(v):
    if np.linalg.norm(v) >= np.pi - 1e-6:
        return
    np.testing.assert_allclose(frames.log_map(frames.exp_map(v)), v, atol=1e-9)


@given(quats, quats, vectors)
def test_composition_is_sequential_rotation(q_ab, q_bc, v):
    q_ac = frames.compose(q_bc, q_ab)
    np.testing.assert_allclose(frames.rotate(q_ac, v), frames.rotate(q_bc, frames.rotate(q_ab, v)), atol=1e-9)


@given(quats, vectors)
def test_conjugate_inverts(q, v):
    qn = frames.canonical(q)
    np.testing.assert_allclose(frames.rotate(frames.conjugate(qn), frames.rotate(qn, v)), v, atol=1e-9)


@settings(max_examples=200)
@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(0.0, 6.28))
def test_rph_round_trip(roll, pitch, heading):
    r, p, h = frames.rph_from_quat(frames.quat_from_rph(roll, pitch, heading))
    q1, q2 = frames.quat_from_rph(roll, pitch, heading), frames.quat_from_rph(r, p, h)
    assert frames.angle_between(q1, q2) < 1e-9
    assert abs(p - pitch) < 1e-7 and 0.0 <= h < 2 * np.pi


@given(rotvecs)
def test_angle_between_equals_rotation_angle(v):
    angle = frames.angle_between(np.array([1.0, 0, 0, 0]), frames.exp_map(v))
    expected = np.linalg.norm(v) if np.linalg.norm(v) <= np.pi else 2 * np.pi - np.linalg.norm(v)
    assert angle == pytest.approx(expected, abs=1e-7)
