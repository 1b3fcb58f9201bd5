"""Std Bin decoders against the real PHINS frames of tests/data/stdbin (iXblue's own test logs).

Truth: ``*.expected.json`` (values decoded from checksum-verified bytes, and the values that
iXblue's gtest asserts), plus the conventions of reference/phins.md §1.4/§2 and DESIGN.md §3
restated here independently of the codec table.
"""

import calendar
import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from acq.phins.stdbin_batch import decode_capture
from acq.phins.stdbin_codec import decode, encode_message, encode_raw
from acq.phins.stdbin_framer import StdbinFramer
from tests.paths import TEST_DATA

DATA = TEST_DATA / "stdbin"
LOGS = ["log_STDBIN_V3", "log_STDBIN_V5"]
GROUPS = ("navigation", "extended_navigation", "external")


def load(name):
    data = (DATA / f"{name}.log").read_bytes()
    expected = json.loads((DATA / f"{name}.expected.json").read_text())
    assert len(data) == expected["file_size_bytes"]
    return data, expected


def expected_raw(frame):
    """Expected values keyed like Message.raw: "<block>.<field>", header as "header.<field>"."""
    d = frame["decoded_and_checksum_verified"]
    out = {f"header.{k}": v for k, v in d["header"].items()}
    for group in GROUPS:
        for block, values in d[group].items():
            out.update({f"{block}.{k}": v for k, v in values.items()})
    return out


def as_json(value):
    return list(value) if isinstance(value, bytes) else value


@pytest.fixture(scope="module", params=LOGS)
def log(request):
    return load(request.param)


def test_framer_finds_every_frame_with_offsets_and_bytes(log):
    data, expected = log
    framer = StdbinFramer()
    frames = framer.feed(data)
    assert [f.offset for f in frames] == [f["offset"] for f in expected["frames"]]
    assert [len(f.raw) for f in frames] == [f["length"] for f in expected["frames"]]
    assert all(f.raw == data[f.offset:f.offset + len(f.raw)] for f in frames)
    received = [f["checksum"]["received"] for f in expected["frames"]]
    assert [f.message.raw["checksum"] for f in frames] == received
    assert framer.stats.frame_count == expected["frame_count"]
    assert framer.stats.skipped_bytes == framer.stats.bad_checksums == framer.buffered == 0


def test_every_raw_value_of_every_frame_exact(log):
    """float32/float64 values in the JSON are the exact decimal of the sent float: equality holds."""
    data, expected = log
    frames = StdbinFramer().feed(data)
    for frame, exp in zip(frames, expected["frames"], strict=True):
        want = expected_raw(exp)
        got = {k: as_json(v) for k, v in frame.message.raw.items() if k not in ("header.magic", "checksum")}
        assert got == want, exp["index"]


def test_one_byte_feeds_give_the_same_messages(log):
    data, _ = log
    whole = StdbinFramer().feed(data)
    framer = StdbinFramer()
    pieces = [f for i in range(len(data)) for f in framer.feed(data[i:i + 1])]
    assert pieces == whole


def _ordered(x, float_type, int_type, magnitude):
    """Float bits as integers that count ULPs across zero, like gtest's AlmostEquals (±0 equal)."""
    i = int(np.array(x, float_type).view(int_type))
    return i if i >= 0 else -(i & magnitude)


def _ulps32(a, b):
    return abs(_ordered(a, np.float32, np.int32, 0x7FFFFFFF) - _ordered(b, np.float32, np.int32, 0x7FFFFFFF))


def _ulps64(a, b):
    m = 0x7FFFFFFFFFFFFFFF
    return abs(_ordered(a, np.float64, np.int64, m) - _ordered(b, np.float64, np.int64, m))


def test_values_asserted_by_ixblue_gtest(log):
    """First frame vs the literals of stdbin_decoder.test.cc under the test's own comparison."""
    data, expected = log
    message = decode(data[:expected["frames"][0]["length"]])
    asserted = expected["frames"][0]["asserted_by_upstream_test"]
    checked = 0
    for group in GROUPS:
        for block, values in asserted.get(group, {}).items():
            for name, spec in values.items():
                got = as_json(message.raw[f"{block}.{name}"])
                if spec["check"] == "EXPECT_FLOAT_EQ":
                    assert _ulps32(got, spec["value"]) <= 4, (block, name)
                elif spec["check"] == "EXPECT_DOUBLE_EQ":
                    assert _ulps64(got, spec["value"]) <= 4, (block, name)
                else:
                    assert got == spec["value"], (block, name)
                checked += 1
    assert checked > 60
    absent = {b.split(".", 1)[1] for b in asserted["absent_blocks"]}
    present = {k.split(".", 1)[0] for k in message.raw}
    assert not absent & present


def test_si_fields_follow_polecal_conventions(log):
    """DESIGN.md §3 / phins.md §1.4: roll kept (port-up = starboard-down), pitch and XV2/XV3/up negated."""
    data, expected = log
    rad = math.radians
    for frame, exp in zip(StdbinFramer().feed(data), expected["frames"], strict=True):
        f, d = frame.message.fields, exp["decoded_and_checksum_verified"]
        nav = d["navigation"]
        att = nav["attitude_heading"]
        assert f["heading_rad"] == pytest.approx(rad(att["heading_deg"]), rel=1e-15)
        assert f["roll_rad"] == pytest.approx(rad(att["roll_deg"]), rel=1e-15)
        assert f["pitch_rad"] == pytest.approx(-rad(att["pitch_deg"]), rel=1e-15)
        rate = nav["heading_roll_pitch_rate"]
        assert f["pitch_rate_radps"] == pytest.approx(-rad(rate["pitch_rate_deg_s"]), rel=1e-15, abs=0)
        xv = nav["rotation_rate_vessel_frame"]
        np.testing.assert_allclose(f["rates_b_radps"], [rad(xv["xv1_deg_s"]), -rad(xv["xv2_deg_s"]),
                                                        -rad(xv["xv3_deg_s"])], rtol=1e-15)
        acc = nav["raw_acceleration_vessel_frame"]
        np.testing.assert_allclose(f["accel_b_mps2"], [acc["xv1_m_s2"], -acc["xv2_m_s2"], -acc["xv3_m_s2"]])
        spd = nav["speed_geographic_frame"]
        np.testing.assert_allclose(f["vel_ned_mps"], [spd["north_m_s"], spd["east_m_s"], -spd["up_m_s"]])
        sv = nav["speed_vessel_frame"]
        np.testing.assert_allclose(f["vel_b_mps"], [sv["xv1_m_s"], -sv["xv2_m_s"], -sv["xv3_m_s"]])
        pos = nav["position"]
        assert f["lat_deg"] == pos["latitude_deg"]
        lon = pos["longitude_deg"]
        assert f["lon_deg"] == pytest.approx(lon - 360.0 if lon > 180.0 else lon, abs=1e-12)
        assert f["altitude_m"] == pos["altitude_m"] and pos["altitude_ref"] == 0
        assert f["depth_m"] == -pos["altitude_m"]
        vt = d["header"]["validity_time_100us"]
        assert f["validity_time_s"] == pytest.approx(vt * 1e-4, rel=1e-15)
        date = nav["system_date"]
        midnight = calendar.timegm((date["year"], date["month"], date["day"], 0, 0, 0))
        assert f["utc_s"] == pytest.approx(midnight + vt * 1e-4, abs=1e-6)
        assert f["ins_user_status"] == nav["ins_user_status"]["status"]
        assert f["ins_system_status_2"] == nav["ins_system_status"]["status2"]


def test_v3_time_is_utc_of_the_recording_day():
    """phins.md §2.3: 566 983 535 × 100 µs on 2019-03-14 ≈ 15:44:58 UTC."""
    data, _ = load("log_STDBIN_V3")
    f = decode(data[:729]).fields
    assert f["utc_s"] == pytest.approx(calendar.timegm((2019, 3, 14, 15, 44, 58)) + 0.3535, abs=1e-6)


def test_v3_external_blocks_in_polecal_form():
    data, expected = load("log_STDBIN_V3")
    f = decode(data[:729]).fields
    ext = expected["frames"][0]["decoded_and_checksum_verified"]["external"]
    assert f["usbl2_lon_deg"] == pytest.approx(289.5933 - 360.0, abs=1e-9)
    assert f["gnss1_lat_deg"] == ext["gnss1"]["latitude_deg"]
    assert f["gnss1_validity_time_s"] == pytest.approx(56698.113, abs=1e-9)
    assert f["usbl1_beacon_id"] == b"ABC" + bytes(5)
    assert f["depth_in_m"] == -102.0
    assert f["dvl_ground_speed1_vel_b_mps"] == (39.0, -39.0, -39.0)
    assert f["lbl1_range_m"] == 238.0
    assert f["sound_velocity_mps"] == 1300.0


def test_quaternion_matches_roll_pitch_heading_of_the_same_frame(log):
    """phins.md §2.4, converted to q_bw (FSD → NED): agrees with R_bw = Rz(h) Ry(p) Rx(r) to the
    0.001° quantisation of the angles; the PHINS quaternion as sent does not."""
    data, _ = log
    for frame in StdbinFramer().feed(data):
        f, raw = frame.message.fields, frame.message.raw
        truth = Rotation.from_euler("ZYX", [f["heading_rad"], f["pitch_rad"], f["roll_rad"]])
        q = Rotation.from_quat(f["q_b_to_w"], scalar_first=True)
        assert (q.inv() * truth).magnitude() < 5e-5
        sent = Rotation.from_quat([raw[f"attitude_quaternion.q{i}"] for i in range(4)], scalar_first=True)
        assert (sent.inv() * truth).magnitude() > 1e-3  # the conversion is needed


def test_codec_decode_encode_round_trip(log):
    data, expected = log
    for exp in expected["frames"]:
        frame = data[exp["offset"]:exp["offset"] + exp["length"]]
        message = decode(frame)
        assert encode_message(message) == frame
        assert encode_raw(message.raw) == frame


def test_batch_reproduces_the_framer_on_real_frames(log):
    data, expected = log
    capture = decode_capture(data)
    frames = StdbinFramer().feed(data)
    assert capture.offset.tolist() == [f["offset"] for f in expected["frames"]]
    for i, frame in enumerate(frames):
        for name, value in frame.message.raw.items():
            got = capture.raw[name][i]
            assert (bytes(got) if isinstance(value, bytes) else got.item()) == value, name
        np.testing.assert_array_equal(capture.fields["vel_ned_mps"][i], frame.message.vel_ned_mps)
        assert capture.fields["roll_rad"][i] == frame.message.roll_rad
