"""Vectorised MIP decoding and encoding: the real capture, identity with the streaming framer."""

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from acq.errors import ProtocolError
from acq.link.faults import FaultInjector, FaultPlan
from acq.mip import batch as mip_batch
from acq.mip import codec
from acq.mip.framer import MipFramer
from tests.acq.mip.test_mip_framer import P, checksum_ok, good_packets
from tests.paths import TEST_DATA

DATA = TEST_DATA / "mip"
CAPTURE = (DATA / "mip_static.bin").read_bytes()
EXPECTED = json.loads((DATA / "mip_static.json").read_text())


def test_static_capture_tables():
    cap = mip_batch.decode_capture(CAPTURE)
    assert len(cap.frames) == EXPECTED["packet_count"] and len(cap.imu) == 286
    assert cap.stats.frames == {"imu": 286, "ack": 2} and cap.stats.bad_checksums == 0
    not_imu = cap.frames[cap.frames["type"] != "imu"]
    assert not_imu["offset"].tolist() == [a["offset"] for a in EXPECTED["ack_packets"]]
    assert set(not_imu["type"]) == {"ack"}
    assert [f.offset for f in cap.messages] == [528, 538]
    assert cap.truncated == [EXPECTED["trailing_incomplete_packet"]["offset"]]
    assert cap.stats.skipped_bytes == 11 and cap.stats.bytes_in == len(CAPTURE)
    for e in EXPECTED["first_5_packets"]:
        row, raw = cap.imu[e["index"]], cap.imu_raw[e["index"]]
        assert row["offset"] == raw["offset"] == e["offset"]
        assert [row["roll_rad"], row["pitch_rad"], row["yaw_rad"]] == list(e["euler_angles"].values())
        assert raw["accel_g"].tolist() == list(e["scaled_accel"].values())
        np.testing.assert_array_equal(row["accel_mps2"], np.array(list(e["scaled_accel"].values())) * 9.80665)
        assert row["gyro_radps"].tolist() == list(e["scaled_gyro"].values())
    assert cap.imu["has_scaled_accel"].all() and "has_internal_timestamp" not in cap.imu.dtype.names


def assert_identical_to_framer(data: bytes) -> mip_batch.MipCapture:
    framer = MipFramer()
    frames = framer.feed(data) + framer.flush()
    cap = mip_batch.decode_capture(data)
    assert cap.stats == framer.stats and cap.malformed == framer.malformed
    assert cap.unknown_fields == framer.unknown_fields
    assert cap.frames["offset"].tolist() == [f.offset for f in frames]
    assert cap.frames["type"].tolist() == [f.message.type for f in frames]
    imu = [f for f in frames if f.message.type == "imu"]
    assert cap.imu["offset"].tolist() == [f.offset for f in imu]
    for row, raw, f in zip(cap.imu, cap.imu_raw, imu, strict=True):
        for name, value in f.message.fields.items():
            np.testing.assert_array_equal(row[name], value, err_msg=name)   # bit-identical, NaN = NaN
        for name, value in f.message.raw.items():
            if name != "unknown_fields":
                np.testing.assert_array_equal(raw[name], value, err_msg=name)
        columns = {n for n in cap.imu.dtype.names if not n.startswith("has_")}
        missing = columns - set(f.message.fields) - {"offset"}
        for name in missing:
            assert np.all(np.isnan(row[name])) if row[name].dtype.kind == "f" else np.all(row[name] == 0)
    others = [f for f in frames if f.message.type != "imu" or "unknown_fields" in f.message.raw]
    assert cap.messages == others
    return cap


def test_identical_to_framer_on_a_clean_mixed_stream():
    unknown = codec.packet(0x80, P[0][4:-2] + bytes((6, 0x20, 1, 2, 3, 4)))     # unknown field 0x20
    twice = codec.packet(0x80, P[0][18:32] * 2 + bytes.fromhex("06 0E 00 00 01 00"))   # accel twice + ticks
    cap = assert_identical_to_framer(b"".join(good_packets(500, seed=1)) + unknown + twice + P[2])
    assert cap.stats.skipped_bytes == 0 and cap.imu["has_quaternion"].sum() == 100
    assert cap.unknown_fields == {(0x80, 0x20): 1, (0x80, 0x04): 1}
    assert cap.imu["ticks"][-2] == 256 and cap.imu["has_internal_timestamp"].sum() == 101


@pytest.mark.parametrize("plan", ["flip=0.01,seed=4", "drop=0.003,flip=0.003,garbage=0,seed=5"])
def test_identical_to_framer_on_corrupted_streams(plan):
    stream = b"".join(good_packets(2000, seed=2)) + P[0][:30]
    injector = FaultInjector(FaultPlan.parse(plan))
    cap = assert_identical_to_framer(injector.apply(stream, 0.0))
    assert cap.stats.bad_checksums > 10


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(parts=st.lists(st.one_of(st.sampled_from(P + good_packets(10, seed=9)), st.binary(max_size=30)),
                      max_size=30))
def test_identical_to_framer_on_random_streams(parts):
    assert_identical_to_framer(b"".join(parts))


def test_block_boundaries_do_not_matter(monkeypatch):
    stream = b"".join(good_packets(300, seed=3)) + b"\x75\x65\x80\xff" + P[1]
    reference = mip_batch.decode_capture(stream)
    monkeypatch.setattr(mip_batch, "BLOCK_BYTES", 333)
    small = mip_batch.decode_capture(stream)
    assert small.stats == reference.stats and small.frames.tolist() == reference.frames.tolist()
    assert small.imu.tobytes() == reference.imu.tobytes()


def test_locate_streaming_and_final_semantics():
    loc = mip_batch.locate(P[0] + P[1][:10])
    assert loc.starts.tolist() == [0] and loc.consumed == 48 and loc.need == 48
    loc = mip_batch.locate(P[0] + P[1][:10], final=True)
    assert loc.consumed == 58 and loc.skipped == 10 and loc.truncated == [48]
    loc = mip_batch.locate(P[0] + b"\x00\x75")
    assert loc.consumed == 49 and loc.skipped == 1 and loc.need == 2


# -- encoding ----------------------------------------------------------------------------------------
def test_encode_imu_equals_codec_row_by_row():
    rng = np.random.default_rng(5)
    n = 50
    cols = {"ticks": rng.integers(0, 2 ** 32, n), "accel_mps2": rng.normal(0, 9.8, (n, 3)),
            "orientation_matrix": rng.normal(size=(n, 3, 3)), "roll_rad": rng.normal(size=n),
            "pitch_rad": rng.normal(size=n), "yaw_rad": rng.normal(size=n),
            "delta_velocity_mps": rng.normal(size=(n, 3)),
            "gps_tow_s": rng.uniform(0, 604800, n), "gps_week": rng.integers(0, 4000, n),
            "gps_time_flags": rng.integers(0, 32, n)}
    descs = [0x0E, 0x04, 0x09, 0x0C, 0x08, 0x12]
    packets = mip_batch.encode_imu(descs, cols)
    for i in range(n):
        fields = {k: v[i] for k, v in cols.items()}
        fields["ticks"] = int(fields["ticks"])
        fields["gps_week"], fields["gps_time_flags"] = int(fields["gps_week"]), int(fields["gps_time_flags"])
        assert packets[i].tobytes() == codec.encode(codec.build("imu", **fields)), i
        assert checksum_ok(packets[i].tobytes())


def test_encode_imu_errors():
    with pytest.raises(ProtocolError, match="0x33"):
        mip_batch.encode_imu([0x33], {})
    with pytest.raises(ProtocolError, match="shape"):
        mip_batch.encode_imu([0x04], {"accel_mps2": np.zeros((4, 2))})
    with pytest.raises(ProtocolError, match="float32"):
        mip_batch.encode_imu([0x05], {"gyro_radps": np.full((2, 3), 1e300)})
    with pytest.raises(ProtocolError, match="integers"):
        mip_batch.encode_imu([0x0E], {"ticks": np.array([-1, 5])})
