"""MIP streaming framer: the real capture, splits, one capture per fault, fuzzing, 1 % corruption."""

import json
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from acq.link.faults import FaultInjector, FaultPlan
from acq.mip import codec
from acq.mip.framer import VECTOR_SCAN_BYTES, MipFramer
from acq.mip.table import IMU_SET
from tests.paths import TEST_DATA

DATA = TEST_DATA / "mip"
CAPTURE = (DATA / "mip_static.bin").read_bytes()
EXPECTED = json.loads((DATA / "mip_static.json").read_text())
PACKET_LEN = 48
PING = bytes.fromhex("75 65 01 02 02 01 E0 C6")
ACK = bytes.fromhex("75 65 0C 04 04 F1 11 00 F0 CC")


def checksum_ok(raw: bytes) -> bool:
    """Independent Fletcher check (gx3.md §2.1)."""
    a = b = 0
    for byte in raw[:-2]:
        a = (a + byte) % 256
        b = (b + a) % 256
    return raw[:2] == b"\x75\x65" and len(raw) == raw[3] + 6 and raw[-2:] == bytes((a, b))


def feed(framer: MipFramer, data: bytes, chunk: int | None = None, flush: bool = False) -> list:
    if chunk is None:
        frames = framer.feed(data)
    else:
        frames = [f for i in range(0, len(data), chunk) for f in framer.feed(data[i:i + chunk])]
    return frames + framer.flush() if flush else frames


def assert_accounted(framer: MipFramer, frames) -> None:
    s = framer.stats
    assert s.bytes_in == sum(len(f.raw) for f in frames) + s.skipped_bytes + framer.buffered
    assert s.frame_count == len(frames)


def good_packets(n: int, seed: int = 0) -> list[bytes]:
    """IMU packets of three layouts plus pings and ACKs, values random (incl. 0x75 0x65 bytes)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        kind = i % 5
        if kind == 3:
            out.append(PING if i % 2 else ACK)
            continue
        fields = {"accel_mps2": rng.normal(0, 10, 3), "gyro_radps": rng.normal(0, 1, 3)}
        if kind == 1:
            fields = {"ticks": int(rng.integers(0, 2 ** 32)), **fields,
                      "q": rng.normal(size=4), "orientation_matrix": rng.normal(size=(3, 3))}
        if kind == 4:
            fields = {"roll_rad": 0.1, "pitch_rad": float(np.frombuffer(b"\x75\x65\x75\x65", ">f4")[0]),
                      "yaw_rad": -1.0}
        out.append(codec.encode(codec.build("imu", **fields)))
    return out


# -- the real capture ------------------------------------------------------------------------------------
def test_static_capture_counts_acks_and_tail():
    framer = MipFramer()
    frames = framer.feed(CAPTURE)
    assert len(frames) == EXPECTED["packet_count"] == 288
    assert all(checksum_ok(f.raw) for f in frames) and len(frames) == EXPECTED["checksum_pass_count"]
    assert framer.stats.bad_checksums == EXPECTED["checksum_fail_count"] == 0
    assert framer.stats.frames == {"imu": 286, "ack": 2}
    acks = [(i, f.offset, f.raw.hex()) for i, f in enumerate(frames) if f.message.type == "ack"]
    assert acks == [(a["index"], a["offset"], a["bytes_hex"]) for a in EXPECTED["ack_packets"]]
    offsets = [f.offset for f in frames]
    assert offsets == sorted(offsets) and offsets[0] == 0
    assert all(b.offset == a.offset + len(a.raw) for a, b in zip(frames, frames[1:], strict=False))
    tail = EXPECTED["trailing_incomplete_packet"]
    assert framer.buffered == tail["bytes_present"] == 11 and framer.stats.skipped_bytes == 0
    assert frames[-1].offset + len(frames[-1].raw) == tail["offset"]
    assert framer.flush() == [] and framer.stats.skipped_bytes == 11 and framer.buffered == 0
    assert_accounted(framer, frames)


def test_every_packet_of_the_capture_against_its_bytes():
    """Layout of tests/data/mip/README.md: fields 0x0C, 0x04, 0x05 of 3 big-endian float32 each."""
    frames = [f for f in MipFramer().feed(CAPTURE) if f.message.type == "imu"]
    assert len(frames) == 286
    for f in frames:
        assert f.raw[4:6] == b"\x0e\x0c" and f.raw[18:20] == b"\x0e\x04" and f.raw[32:34] == b"\x0e\x05"
        euler, accel, gyro = (struct.unpack(">3f", f.raw[k:k + 12]) for k in (6, 20, 34))
        m = f.message
        assert (m.roll_rad, m.pitch_rad, m.yaw_rad) == euler
        assert m.raw["accel_g"].tolist() == list(accel) and m.gyro_radps.tolist() == list(gyro)
        np.testing.assert_array_equal(m.accel_mps2, np.array(accel) * 9.80665)
        assert -1.01 < accel[2] < -0.99 and abs(accel[0]) < 0.02    # the sensor was at rest


def test_framer_messages_equal_codec_decode():
    frames = MipFramer().feed(CAPTURE)
    for f in frames[:20] + frames[-5:]:
        assert f.message == codec.decode(f.raw)
        assert f.raw == CAPTURE[f.offset:f.offset + len(f.raw)]
    for e in EXPECTED["first_5_packets"]:
        msg = frames[e["index"]].message
        assert msg.yaw_rad == e["euler_angles"]["yaw_rad"]
        assert msg.accel_mps2[2] == e["scaled_accel"]["z_g"] * 9.80665


def test_split_at_every_position():
    stream = CAPTURE[:600]   # 11 IMU packets, both ACKs, 1 IMU packet, 4 bytes of the next one
    reference = MipFramer().feed(stream)
    assert len(reference) == 14
    for cut in range(len(stream) + 1):
        framer = MipFramer()
        got = framer.feed(stream[:cut]) + framer.feed(stream[cut:])
        assert got == reference, cut
        assert framer.stats.skipped_bytes == 0 and framer.buffered == 600 - 596


@pytest.mark.parametrize("chunk", [1, 7, 48, 1000, VECTOR_SCAN_BYTES, 4096, 1 << 20])
def test_any_chunk_size_gives_the_same_frames(chunk):
    whole = MipFramer()
    reference = feed(whole, CAPTURE, flush=True)
    framer = MipFramer()
    assert feed(framer, CAPTURE, chunk, flush=True) == reference
    assert framer.stats == whole.stats


def test_one_megabyte_feed():
    data = CAPTURE[:13748] * 80
    framer = MipFramer()
    frames = framer.feed(data)
    assert len(frames) == 288 * 80 and framer.stats.skipped_bytes == 0 and framer.buffered == 0
    assert frames[-1].offset == len(data) - PACKET_LEN


# -- one capture per fault ------------------------------------------------------------------------------
P = [CAPTURE[i * PACKET_LEN:(i + 1) * PACKET_LEN] for i in range(6)]


def test_garbage_before_a_good_packet():
    garbage = bytes([0x75, 0x75, 0x65, 0x00, 0x13, 0x75, 0x65, 0x80, 0x2A, 0x11])
    framer = MipFramer()
    frames = feed(framer, garbage + P[0] + P[1], flush=True)
    assert [f.raw for f in frames] == [P[0], P[1]] and frames[0].offset == len(garbage)
    assert framer.stats.skipped_bytes == len(garbage)
    assert_accounted(framer, frames)


def test_bad_checksum_costs_that_packet_only():
    bad = P[1][:-1] + bytes([P[1][-1] ^ 0x01])
    framer = MipFramer()
    frames = feed(framer, P[0] + bad + P[2])
    assert [f.raw for f in frames] == [P[0], P[2]]
    assert framer.stats.bad_checksums == 1 and framer.stats.skipped_bytes == PACKET_LEN


def test_truncated_packet_then_good_packets():
    """A packet cut after 20 bytes: its length byte claims bytes of the next packets."""
    stream = P[0] + P[1][:20] + P[2] + P[3]
    framer = MipFramer()
    frames = feed(framer, stream, chunk=5)
    assert [f.raw for f in frames] == [P[0], P[2], P[3]]
    assert framer.stats.bad_checksums == 1 and framer.stats.skipped_bytes == 20
    assert_accounted(framer, frames)


def test_corrupt_length_byte_does_not_swallow_good_packets():
    big = P[1][:3] + bytes([0xFF]) + P[1][4:]
    framer = MipFramer()
    frames = feed(framer, P[0] + big + P[2] + P[3] + P[4] + P[5] + P[0])
    assert [f.raw for f in frames] == [P[0], P[2], P[3], P[4], P[5], P[0]]
    assert framer.stats.bad_checksums == 1


def test_false_header_inside_float_data():
    """75 65 inside an Euler angle: one valid packet, no bad checksum counted inside it."""
    pitch = float(np.frombuffer(b"\x75\x65\x80\x2A", ">f4")[0])
    fake = codec.encode(codec.build("imu", roll_rad=0.0, pitch_rad=pitch, yaw_rad=0.0))
    assert b"\x75\x65\x80\x2A" in fake[4:]
    framer = MipFramer()
    frames = feed(framer, fake + P[0], chunk=3)
    assert [f.raw for f in frames] == [fake, P[0]] and framer.stats.bad_checksums == 0


def test_false_header_in_garbage_waits_then_recovers_at_end_of_stream():
    """Garbage ending in 75 65 80 FF claims 261 bytes; the packets behind it come on flush."""
    stream = b"\x75\x65\x80\xFF" + P[0] + P[1]
    framer = MipFramer()
    assert framer.feed(stream) == [] and framer.buffered == len(stream)
    frames = framer.flush()
    assert [f.raw for f in frames] == [P[0], P[1]] and framer.stats.skipped_bytes == 4
    assert_accounted(framer, frames)


def test_valid_checksum_but_fields_do_not_tile_is_malformed():
    body = b"\x75\x65\x80\x03\x05\x04\x00"
    bogus = body + codec.fletcher(body).to_bytes(2, "big")
    framer = MipFramer()
    frames = feed(framer, bogus + P[0])
    assert [f.raw for f in frames] == [P[0]] and framer.malformed == 1 and framer.stats.bad_checksums == 0


def test_unknown_fields_are_counted():
    extra = codec.packet(IMU_SET, P[0][4:-2] + bytes((6, 0x20, 1, 2, 3, 4)))
    framer = MipFramer()
    (frame,) = framer.feed(extra)
    assert frame.message.raw["unknown_fields"] == ((0x20, b"\x01\x02\x03\x04"),)
    assert framer.unknown_fields == {(0x80, 0x20): 1}
    big = MipFramer()
    big.feed(extra * 40)
    assert big.unknown_fields == {(0x80, 0x20): 40}


# -- fuzzing --------------------------------------------------------------------------------------------
pieces = st.lists(st.one_of(st.sampled_from(P + [PING, ACK]), st.binary(max_size=40),
                            st.sampled_from([b"\x75", b"\x75\x65", b"\x75\x65\x80", b"\x75\x65\x80\xff"])),
                  max_size=40)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(parts=pieces, cuts=st.lists(st.integers(0, 3000), max_size=12), final=st.booleans())
def test_fuzz_no_exception_and_every_byte_accounted(parts, cuts, final):
    data = b"".join(parts)
    framer = MipFramer()
    frames = []
    start = 0
    for cut in sorted(set(c for c in cuts if c < len(data))) + [len(data)]:
        frames += framer.feed(data[start:cut])
        start = cut
        assert_accounted(framer, frames)
    if final:
        frames += framer.flush()
        assert framer.buffered == 0
    assert_accounted(framer, frames)
    assert all(checksum_ok(f.raw) and data[f.offset:f.offset + len(f.raw)] == f.raw for f in frames)
    if final:  # a good packet at the end, after any junk, is found once the stream has ended
        assert all(any(f.raw == p for f in frames) for p in parts if p in P and data.endswith(p))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(parts=pieces, chunk=st.integers(1, 600))
def test_python_and_vectorised_scans_agree(parts, chunk):
    """Small feeds use the Python scan, one big feed the vectorised one: same result."""
    data = b"".join(parts) * 8
    assert len(data) == 0 or len(data) >= 8
    big, small = MipFramer(), MipFramer()
    padded = data + bytes(VECTOR_SCAN_BYTES)   # make sure the big feed takes the vectorised path
    assert feed(big, padded, flush=True) == feed(small, padded, chunk=chunk, flush=True)
    assert big.stats == small.stats and big.malformed == small.malformed


def test_random_bytes_never_raise():
    rng = np.random.default_rng(7)
    for size in (1, 2, 3, 5, 100, 5000, 200_000):
        framer = MipFramer()
        data = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
        frames = feed(framer, data, chunk=max(1, size // 3), flush=True)
        assert_accounted(framer, frames)
        assert all(checksum_ok(f.raw) for f in frames)


def substitute(stream: bytes, fraction: float, seed: int) -> tuple[bytes, np.ndarray]:
    """Replace a random ``fraction`` of the bytes by other random values."""
    rng = np.random.default_rng(seed)
    buf = np.frombuffer(stream, np.uint8).copy()
    hit = rng.random(buf.size) < fraction
    buf[hit] ^= rng.integers(1, 256, int(hit.sum()), dtype=np.uint8)
    return buf.tobytes(), hit


@pytest.mark.parametrize("plan", ["substitute", "flip=0.01,seed=1", "drop=0.005,flip=0.005,seed=2"])
def test_one_percent_corruption_keeps_intact_frames(plan):
    packets = good_packets(3000, seed=3)
    stream = b"".join(packets)
    if plan == "substitute":
        damaged_stream, damaged = substitute(stream, 0.01, seed=4)
    else:
        injector = FaultInjector(FaultPlan.parse(plan))
        damaged_stream = b"".join(injector.apply(stream[i:i + 4096], 0.0)
                                  for i in range(0, len(stream), 4096))
        damaged = np.zeros(len(stream), bool)
        damaged[injector.damaged] = True
    ends = np.cumsum([len(p) for p in packets])
    intact = [p for p, e in zip(packets, ends, strict=True) if not damaged[e - len(p):e].any()]
    assert 0.3 * len(packets) < len(intact) < 0.9 * len(packets)
    framer = MipFramer()
    frames = feed(framer, damaged_stream, chunk=333, flush=True)
    assert all(checksum_ok(f.raw) for f in frames)
    got = [f.raw for f in frames]
    found = _count_in_order(intact, got)
    assert found >= 0.98 * len(intact), (found, len(intact))
    assert_accounted(framer, frames)


def _count_in_order(wanted: list[bytes], got: list[bytes]) -> int:
    """How many of ``wanted`` appear in ``got`` in the same order (greedy)."""
    i = found = 0
    for w in wanted:
        j = i
        while j < len(got) and got[j] != w:
            j += 1
        if j < len(got):
            found += 1
            i = j + 1
    return found


def test_gps_timestamp_and_every_imu_field_through_the_framer():
    msg = codec.build("imu", accel_mps2=[1.0, 2.0, 3.0], gyro_radps=[0.1, 0.2, 0.3],
                      mag_gauss=[0.2, 0.0, 0.4], delta_theta_rad=[1e-3, 0, 0],
                      delta_velocity_mps=[0, 0, -0.098], orientation_matrix=np.eye(3), q=[1.0, 0, 0, 0],
                      roll_rad=0.1, pitch_rad=0.2, yaw_rad=0.3, ticks=2 ** 32 - 1,
                      gps_tow_s=345600.125, gps_week=2300, gps_time_flags=0x1F)
    raw = codec.encode(msg)
    assert len(raw) == 6 + 14 * 5 + 38 + 18 + 14 + 6 + 14
    assert raw[-16:-14] == bytes((14, 0x12))
    assert struct.unpack(">dHH", raw[-14:-2]) == (345600.125, 2300, 0x1F)
    for framer_input in (raw, raw * 30):
        frames = MipFramer().feed(framer_input)
        assert all(f.message == msg for f in frames)
    assert msg.device_time_s == (2 ** 32 - 1) / 62500
