"""What Foxglove's panels are given: the pole's frames on /tf, events as foxglove.Log, bin stamps.

Truth for /tf: the lever arms and mount of the default configuration (report table 1.1, eq. 1.1)
and a flex tilt whose rotation is written out by hand (about body y, Rodrigues), composed here
with plain matrices — not with the code under test's scipy calls.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from acq.log.foxglove_messages import foxglove_log
from acq.log.schemas import SCHEMAS
from acq.log.writer import _json_bytes
from calib.config import load_config
from fusion.model.inputs import Geometry
from fusion.offline.fused_log import pole_transforms, pole_transforms_json
from fusion.product.current import bin_average

jsonschema = pytest.importorskip("jsonschema")


def matrix(q) -> np.ndarray:
    """R of a unit quaternion given as Foxglove's {x, y, z, w} (v_parent = R v_child)."""
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def vector(t) -> np.ndarray:
    return np.array([t["x"], t["y"], t["z"]])


@pytest.fixture
def geometry():
    return Geometry.from_config(load_config(None))


def test_the_pole_frames_put_the_gx3_and_the_adv_where_the_lever_arms_say(geometry):
    heading = 0.3
    q_bw = np.array([math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2)])  # yaw about down
    tilt = 0.02  # rad about body y: the pole swings forward-aft about its pivot
    t = 1.72e9 + np.arange(0, 1.0, 0.01)
    frames = pole_transforms(t, np.tile(q_bw, (len(t), 1)), np.tile([0.0, tilt, 0.0], (len(t), 1)), geometry)
    assert len(frames) == 10 and [ns for ns, _ in frames] == [round(x * 1e9) for x in t[::10]]  # 10 Hz
    validator = jsonschema.Draft202012Validator(SCHEMAS["foxglove.FrameTransforms"])
    _, tf = frames[3]
    assert not list(validator.iter_errors(tf))
    world_body, body_gx3, gx3_adv = tf["transforms"]
    assert [(f["parent_frame_id"], f["child_frame_id"]) for f in tf["transforms"]] == [
        ("world", "body"), ("body", "gx3"), ("gx3", "adv")]
    R_bw = np.array([[math.cos(heading), -math.sin(heading), 0], [math.sin(heading), math.cos(heading), 0],
                     [0, 0, 1]])
    np.testing.assert_allclose(matrix(world_body["rotation"]), R_bw, atol=1e-12)
    flex = np.array([[math.cos(tilt), 0, math.sin(tilt)], [0, 1, 0], [-math.sin(tilt), 0, math.cos(tilt)]])
    mount_mu_to_b = np.array([[0, 0, -1], [0, -1, 0], [-1, 0, 0]])  # eq. 1.1: μx = −bz, μy = −by, μz = −bx
    lever, adv, pivot = geometry.lever_arm_m, geometry.adv_lever_arm_m, geometry.pivot_m
    np.testing.assert_allclose(matrix(body_gx3["rotation"]), flex @ mount_mu_to_b, atol=1e-7)
    np.testing.assert_allclose(vector(body_gx3["translation"]), pivot + flex @ (lever - pivot), atol=1e-12)
    # the ADV head, through the chain, sits at its lever arm swung with the pole
    R_b_gx3, R_gx3_adv = matrix(body_gx3["rotation"]), matrix(gx3_adv["rotation"])
    head_b = vector(body_gx3["translation"]) + R_b_gx3 @ vector(gx3_adv["translation"])
    np.testing.assert_allclose(head_b, pivot + flex @ (adv - pivot), atol=1e-7)
    np.testing.assert_allclose(R_b_gx3 @ R_gx3_adv, flex, atol=1e-7)  # probe mount: identity (default)


def test_the_fused_logs_frames_are_the_bytes_of_the_frame_dicts(geometry):
    """The batch path the fused log uses writes what the writer's JSON of each dict is, byte for byte:
    random attitudes and tilts, irregular times, and frames holding a NaN (whose keys drop out)."""
    rng = np.random.default_rng(4)
    t = 1.72e9 + np.cumsum(rng.uniform(0.001, 0.03, 3000))
    q = rng.normal(size=(len(t), 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    tilt = rng.normal(size=(len(t), 3)) * 10.0 ** rng.integers(-9, 0, (len(t), 1))
    q[60:80, 2] = np.nan        # spans of 0.2–0.6 s: frames among them
    tilt[300:320, 0] = np.inf
    t_ns, messages = pole_transforms_json(t, q, tilt, geometry)
    frames = pole_transforms(t, q, tilt, geometry)
    assert t_ns == [ns for ns, _ in frames] and len(frames) > 400
    assert messages == [_json_bytes(tf) for _, tf in frames]
    dropped = sum(m.count(b'"x"') + m.count(b'"y"') < 12 for m in messages)  # a NaN's key is left out
    assert 2 <= dropped < 20
    assert pole_transforms_json(t[:0], q[:0], tilt[:0], geometry) == ([], [])


def test_events_as_foxglove_log():
    log = foxglove_log({"device": "gx3", "kind": "disconnect", "url": "/dev/ttyUSB0", "detail": "unplugged",
                        "offset_jump_s": float("nan")}, 1_760_000_000_123_456_789, "/gx3/events", 4)
    assert log == {"timestamp": {"sec": 1_760_000_000, "nsec": 123_456_789}, "level": 3,
                   "message": "disconnect: url=/dev/ttyUSB0, detail=unplugged", "name": "gx3",
                   "file": "/gx3/events", "line": 4}
    assert foxglove_log({"device": "fusion", "kind": "divergence", "message": "NIS 40 over 5 s"}, 0)["level"] == 4
    assert foxglove_log({"device": "phins", "kind": "connect"}, 0)["level"] == 2


def test_bins_are_stamped_never_before_the_first_sample_they_hold():
    """A 30 s record starting 45.3 s into a minute, 16 Hz on whole seconds: its first 1 min bin is
    logged at its first sample, not at the minute's centre (before the data), the next at the
    minute; 1 s bins on their whole second, but the first, partial one at its first sample."""
    t = 1_720_000_020.0 + 45.3125 + np.arange(0, 30.0, 1 / 16)
    values = np.zeros((len(t), 3))
    minute = bin_average(t, values, np.zeros((len(t), 3)), 0.01, 60.0)
    second = bin_average(t, values, np.zeros((len(t), 3)), 0.01, 1.0)
    assert minute.stamp_s.tolist() == [t[0], 1_720_000_080.0] and minute.t_s[0] < t[0]  # centre: before the data
    starts = np.unique(np.floor(t))
    assert second.stamp_s[0] == t[0] and second.stamp_s[1:].tolist() == starts[1:].tolist()
    firsts = np.array([t[np.floor(t) == s][0] for s in starts])
    assert np.all(second.stamp_s >= firsts)


def test_device_attitudes_as_frames_for_the_3d_panel(tmp_path):
    """/phins/tf: world → body from roll, pitch, heading (Rz Ry Rx, written out here); /gx3/tf:
    world → gx3_ahrs from the orientation matrix M (v_μ = M v_NED, so the frame's rotation is Mᵀ)."""
    from acq.log.reader import read_json
    from acq.log.writer import LogWriter

    roll, pitch, heading = 0.1, -0.2, 2.5
    c, s = math.cos, math.sin
    Rx = np.array([[1, 0, 0], [0, c(roll), -s(roll)], [0, s(roll), c(roll)]])
    Ry = np.array([[c(pitch), 0, s(pitch)], [0, 1, 0], [-s(pitch), 0, c(pitch)]])
    Rz = np.array([[c(heading), -s(heading), 0], [s(heading), c(heading), 0], [0, 0, 1]])
    M = (Rz @ Ry @ Rx).T  # the GX3 reporting the same attitude: NED → μ
    path = tmp_path / "dive.mcap"
    t0 = 1_760_000_000_000_000_000
    with LogWriter(path) as log:
        for k in range(100):  # 1 s at 100 Hz
            t = t0 + k * 10_000_000
            log.write_json("/gx3/imu", {"type": "accel_rate_mag_orient", "protocol": "gx3", "t_host_s": 1.0,
                                        "orientation_matrix": M.astype(np.float32)}, t)
            if k % 5 == 0:
                log.write_json("/phins/nav", {"type": "epoch", "source": "nmea", "t_host_s": 1.0, "roll_rad": roll,
                                              "pitch_rad": pitch, "heading_rad": heading}, t)
        no_heading = {"type": "epoch", "source": "nmea", "t_host_s": 1.0, "roll_rad": roll}
        log.write_json("/phins/nav", no_heading, t0 + 2 * 10**9)
    validator = jsonschema.Draft202012Validator(SCHEMAS["foxglove.FrameTransforms"])
    for topic, child in (("/phins/tf", "body"), ("/gx3/tf", "gx3_ahrs")):
        frames = read_json(path, topic)
        assert [t for t, _ in frames] == [t0 + k * 100_000_000 for k in range(10)]  # 10 Hz; none without attitude
        (transform,) = frames[3][1]["transforms"]
        assert not list(validator.iter_errors(frames[3][1]))
        assert (transform["parent_frame_id"], transform["child_frame_id"]) == ("world", child)
        np.testing.assert_allclose(matrix(transform["rotation"]), Rz @ Ry @ Rx, atol=1e-6)


def test_attitude_quaternions_agree_with_scipy_for_any_rotation():
    """The closed forms of acq.log.attitude_frames against scipy's Rotation (an independent implementation)."""
    from scipy.spatial.transform import Rotation

    from acq.log.attitude_frames import _gx3, _phins

    rng = np.random.default_rng(3)
    for r in Rotation.random(500, random_state=rng):
        truth = r.as_quat(scalar_first=True)
        q = np.array(_gx3({"orientation_matrix": r.as_matrix().T}))  # the GX3 sends M = R_wμ = Rᵀ
        assert min(np.abs(q - truth).max(), np.abs(q + truth).max()) < 1e-9
        heading, pitch, roll = r.as_euler("ZYX")
        q = np.array(_phins({"heading_rad": heading, "pitch_rad": pitch, "roll_rad": roll}))
        assert min(np.abs(q - truth).max(), np.abs(q + truth).max()) < 1e-9
    assert _gx3({"orientation_matrix": np.zeros((3, 3))}) is None and _phins({"roll_rad": 0.1}) is None
