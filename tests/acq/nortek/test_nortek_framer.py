"""Nortek framer: splits at every position, fuzz, corruption, context learnt from the user configuration."""


import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from acq.nortek.batch import decode_capture
from acq.nortek.codec import VelocityContext, checksum, decode, encode
from acq.nortek.framer import NortekFramer
from tests.paths import TEST_DATA

DATA = TEST_DATA / "nortek"
WHOI = (DATA / "whoi_vector_records.bin").read_bytes()
OOI = (DATA / "ooi_vector_records.bin").read_bytes()
IMU = (DATA / "vector_data_imu01_slice.bin").read_bytes()
BURST = (DATA / "vector_burst_mode01.VEC").read_bytes()


def run(chunks, framer=None):
    framer = framer or NortekFramer()
    frames = []
    for c in chunks:
        frames += framer.feed(c)
    frames += framer.flush()
    return frames, framer


def accounted(framer, frames):
    s = framer.stats
    return s.bytes_in == sum(len(f.raw) for f in frames) + s.skipped_bytes + framer.buffered


def test_splits_at_every_position_give_the_same_frames():
    stream = WHOI + OOI + IMU[:700] + b"\x00\xa5\x10garbage" + WHOI[:24]
    whole, _ = run([stream])
    assert len(whole) == 3 + 6 + (1 + 2 * 6) + 1  # IMU[:700]: system, 6 velocity/IMU pairs
    for cut in range(1, len(stream)):
        frames, framer = run([stream[:cut], stream[cut:]])
        assert [(f.offset, f.raw) for f in frames] == [(f.offset, f.raw) for f in whole], cut
        assert accounted(framer, frames) and framer.buffered == 0


def test_byte_by_byte_feed_of_the_burst_file():
    frames, framer = run([BURST[i:i + 1] for i in range(len(BURST))])
    reference, ref_framer = run([BURST])
    assert [f.offset for f in frames] == [f.offset for f in reference] and len(frames) == 129
    assert framer.stats == ref_framer.stats and accounted(framer, frames)


def test_column_decoding_equals_record_decoding():
    """Runs are decoded column-wise; every message must equal the codec's own decode of its bytes."""
    scaled = b"".join(encode("velocity", vel=[i, -i, 3 * i], count=i) for i in range(12))
    user = encode("user_config", coord_system="beam", vel_scale_mm=0.1)
    bad_imu = bytearray(IMU[52:138])
    bad_imu[-3] ^= 0x40  # the GX3 checksum fails, the Nortek one is resealed
    bad_imu[-2:] = checksum(bad_imu[:-2]).to_bytes(2, "little")
    stream = IMU + BURST + scaled + user + scaled + IMU[:400] + bytes(bad_imu) + IMU[28:1000]
    fast, _ = run([stream])
    slow, _ = run([stream[i:i + 5] for i in range(0, len(stream), 5)])  # too few per feed for columns
    assert [f.offset for f in fast] == [f.offset for f in slow]
    for a, b in zip(fast, slow, strict=True):
        m = a.message
        ctx = VelocityContext(m.vel_scale_mm, m.coord_system) if m.type == "velocity" else None
        reference = decode(a.raw, ctx)
        assert m == reference == b.message
        assert list(m.fields) == list(reference.fields) and list(m.raw) == list(reference.raw)
    imu = [f.message for f in fast if f.message.type == "imu"]
    assert [m.ahrs_checksum_ok for m in imu].count(False) == 1
    systems = {f.message.coord_system for f in fast if f.message.type == "velocity"}
    assert systems == {"unknown", "xyz", "beam"}


def test_incomplete_record_waits_then_flush_skips_it():
    framer = NortekFramer()
    frames = framer.feed(OOI[:300])
    assert [f.message.type for f in frames] == ["hardware_config", "head_config"]
    assert framer.buffered == 300 - 272  # the user configuration has begun
    assert framer.flush() == [] and framer.buffered == 0
    assert framer.stats.skipped_bytes == 28 and accounted(framer, frames)


def test_user_config_sets_scale_and_coordinates_of_later_velocity():
    vel = encode("velocity", vel=[1000, -2000, 30], count=5)
    user = encode("user_config", coord_system="beam", vel_scale_mm=0.1, avg_interval=16)
    frames, framer = run([vel + user + vel])
    first, second = frames[0].message, frames[2].message
    assert (first.coord_system, first.vel_scale_mm) == ("unknown", 1.0)
    assert np.allclose(first.vel_mps, [1.0, -2.0, 0.03], rtol=0, atol=1e-12)
    assert (second.coord_system, second.vel_scale_mm) == ("beam", 0.1)
    assert np.allclose(second.vel_mps, [0.1, -0.2, 0.003], rtol=0, atol=1e-12)
    assert framer.context == VelocityContext(0.1, "beam")
    given_ctx, _ = run([vel], NortekFramer(VelocityContext(0.1, "enu")))
    assert given_ctx[0].message.coord_system == "enu"


def test_garbage_and_false_syncs_between_records():
    junk = bytes([0xA5, 0x10, 0xA5, 0x11, 0x0E, 0x00, 0xA5, 0x07, 0xFF, 0x07, 0xA5, 0x99, 0x12])
    frames, framer = run([junk + WHOI + junk + IMU[:200] + junk])
    assert len(frames) == 3 + 4
    assert framer.stats.skipped_bytes == 3 * len(junk) + (200 - 28 - 110 - 24)
    assert accounted(framer, frames)


# ------------------------------------------------------------------------------------------
# Fuzz: no exception escapes, every byte is accounted for, every frame verifies
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=600), cuts=st.lists(st.integers(0, 600), max_size=6),
       seed=st.sampled_from([b"", b"\xa5", b"\xa5\x07", b"\xa5\x71", b"\xa5\x00\x00\x01"]))
def test_fuzz(data, cuts, seed):
    stream = seed + data
    points = sorted({min(c, len(stream)) for c in cuts} | {0, len(stream)})
    frames, framer = run([stream[a:b] for a, b in zip(points, points[1:], strict=False)])
    assert accounted(framer, frames) and framer.buffered == 0
    for f in frames:
        assert stream[f.offset:f.offset + len(f.raw)] == f.raw
        assert checksum(f.raw[:-2]) == int.from_bytes(f.raw[-2:], "little")
        decode(f.raw)


@settings(max_examples=60, deadline=None)
@given(data=st.binary(min_size=1, max_size=300), at=st.integers(0, 2000))
def test_fuzz_inside_a_real_stream(data, at):
    at = min(at, len(IMU))
    stream = IMU[:at] + data + IMU[at:]
    frames, framer = run([stream])
    assert accounted(framer, frames)
    cap = decode_capture(stream)
    assert cap.stats == framer.stats
    assert cap.velocity["offset"].tolist() == [f.offset for f in frames if f.message.type == "velocity"]


# ------------------------------------------------------------------------------------------
# 1 % byte corruption
def records_of(stream):
    frames, _ = run([stream])
    return [(f.offset, f.raw) for f in frames]


def test_one_percent_corruption_keeps_intact_records():
    clean = IMU + BURST[784:] + IMU
    original = records_of(clean)
    rng = np.random.default_rng(26)
    data = np.frombuffer(clean, np.uint8).copy()
    hit = rng.random(len(data)) < 0.01
    data[hit] = (data[hit] + rng.integers(1, 256, hit.sum())) % 256
    stream = data.tobytes()
    intact = {(o, r) for o, r in original if stream[o:o + len(r)] == r}
    assert len(intact) > 0.6 * len(original)
    frames, framer = run([stream[i:i + 97] for i in range(0, len(stream), 97)])
    got = {(f.offset, f.raw) for f in frames}
    assert len(got & intact) >= 0.98 * len(intact)
    for f in frames:
        assert checksum(f.raw[:-2]) == int.from_bytes(f.raw[-2:], "little")
    assert len(got - intact) <= 2  # a damaged record passes only if its errors cancel in the sum
    assert accounted(framer, frames) and framer.stats.bad_checksums > 0
    assert decode_capture(stream).stats == framer.stats


def test_cut_short_probe_check_does_not_hide_what_follows():
    """The burst file's first probe check says 910 bytes but is cut after 726 (README gap 1)."""
    frames, framer = run([BURST[:4000]])
    offsets = [f.offset for f in frames]
    assert 826 not in offsets and 1552 in offsets
    assert framer.stats.bad_checksums >= 1


@pytest.mark.parametrize("n", [1, 2, 3, 23, 24, 25, 47])
def test_truncated_velocity_records(n):
    frames, framer = run([WHOI[:n]])
    assert [f.offset for f in frames] == ([0] if n >= 24 else [])
    assert framer.stats.skipped_bytes == n - 24 * len(frames) and accounted(framer, frames)
