"""GX3 streaming framer: resync after garbage, bad checksums, truncation and false headers; fuzzing."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from acq.errors import ProtocolError
from acq.gx3 import codec
from acq.gx3.framer import Gx3Framer
from acq.gx3.table import REPLIES
from acq.link.faults import FaultInjector, FaultPlan
from tests.acq.device.test_gx3_streams import cc_stream, checksum_ok, control_replies, frames_of, point_one_frame
from tests.acq.gx3.test_gx3_codec import REAL_CC


def feed_all(framer: Gx3Framer, data: bytes, chunk: int | None = None, flush: bool = False):
    if chunk is None:
        frames = framer.feed(data)
    else:
        frames = [f for i in range(0, len(data), chunk) for f in framer.feed(data[i:i + chunk])]
    if flush:
        frames += framer.flush()
    return frames


def assert_accounted(framer: Gx3Framer, frames) -> None:
    s = framer.stats
    assert s.bytes_in == sum(len(f.raw) for f in frames) + s.skipped_bytes + framer.buffered
    assert s.frame_count == len(frames)


def mixed_stream() -> bytes:
    parts = [REAL_CC, *control_replies(), point_one_frame(5), *frames_of(cc_stream(3, seed=4)), REAL_CC]
    return b"".join(parts)


# --------------------------------------------------------------------------------------------
def test_real_frame_through_framer():
    framer = Gx3Framer()
    (frame,) = framer.feed(REAL_CC)
    assert frame.raw == REAL_CC and frame.offset == 0
    assert frame.message == codec.decode(REAL_CC)
    assert framer.stats.frames["accel_rate_mag_orient"] == 1


def test_frame_split_at_every_position():
    stream = mixed_stream()
    reference = Gx3Framer().feed(stream)
    assert len(reference) == 15
    for cut in range(len(stream) + 1):
        framer = Gx3Framer()
        got = framer.feed(stream[:cut]) + framer.feed(stream[cut:])
        assert got == reference, cut
        assert framer.buffered == 0 and framer.stats.skipped_bytes == 0


def test_one_byte_feeds_equal_one_big_feed():
    stream = b"\x00\xcc\x17" + mixed_stream() + b"\xc4\xc4"
    whole = Gx3Framer()
    a = feed_all(whole, stream)
    bytewise = Gx3Framer()
    b = feed_all(bytewise, stream, chunk=1)
    assert a == b and whole.stats == bytewise.stats and whole.buffered == bytewise.buffered == 2


def test_types_are_counted():
    framer = Gx3Framer()
    frames = framer.feed(mixed_stream())
    assert framer.stats.frames == {
        "accel_rate_mag_orient": 5, "accel_rate": 1, "continuous_mode": 1, "mode": 1, "mode_preset": 1,
        "continuous_preset": 1, "timer": 1, "comm_settings": 1, "sampling_settings": 1, "firmware_version": 1,
        "device_id": 1}
    assert [f.message.type for f in frames][1:3] == ["continuous_mode", "mode"]
    assert frames[8].message.firmware == "1.1.27" and frames[9].message.text == "3DM-GX3-25"


def test_garbage_between_frames_is_skipped_and_counted():
    frames = frames_of(cc_stream(6, seed=1))
    garbage = bytes([0xCC, 0x00, 0xC4, 0xC1, 0x29, 0xDB, 0xEA, 0x02, 0xFF, 0xC2])
    stream = frames[0] + garbage + frames[1] + garbage * 3 + b"".join(frames[2:])
    framer = Gx3Framer()
    got = framer.feed(stream)
    assert [f.raw for f in got] == frames
    assert framer.stats.skipped_bytes == 4 * len(garbage)
    assert framer.stats.bad_checksums == 2  # the two garbage runs start with a header byte
    assert_accounted(framer, got)


def test_bad_checksum_loses_only_that_frame():
    frames = frames_of(cc_stream(5, seed=2))
    bad = bytearray(frames[2])
    bad[30] ^= 0x40
    stream = b"".join(frames[:2]) + bytes(bad) + b"".join(frames[3:])
    framer = Gx3Framer()
    got = framer.feed(stream)
    assert [f.raw for f in got] == frames[:2] + frames[3:]
    assert [f.offset for f in got] == [0, 79, 237, 316]
    assert framer.stats.bad_checksums == 1 and framer.stats.skipped_bytes == 79


def test_truncated_frame_does_not_swallow_the_next():
    frames = frames_of(cc_stream(4, seed=3))
    stream = frames[0] + frames[1][:40] + frames[2] + frames[3]
    framer = Gx3Framer()
    got = framer.feed(stream)
    assert [f.raw for f in got] == [frames[0], frames[2], frames[3]]
    assert framer.stats.skipped_bytes == 40 and framer.stats.bad_checksums == 1


def test_false_headers_inside_float_data():
    """Start mid-frame in frames whose floats are full of 0xCC bytes: lock onto the real frames."""
    frames = [point_one_frame(t) for t in range(6)]
    assert frames[0][1:].count(0xCC) >= 10
    stream = frames[0][5:] + b"".join(frames[1:])
    framer = Gx3Framer()
    got = framer.feed(stream)
    assert [f.raw for f in got] == frames[1:]
    assert got[0].offset == len(frames[0]) - 5
    assert framer.stats.skipped_bytes == len(frames[0]) - 5 and framer.stats.bad_checksums == 0


def test_truncated_tail_stays_buffered_until_flush():
    framer = Gx3Framer()
    frames = framer.feed(REAL_CC + REAL_CC[:50])
    assert len(frames) == 1 and framer.buffered == 50
    assert framer.flush() == [] and framer.buffered == 0 and framer.stats.skipped_bytes == 50
    assert_accounted(framer, frames)


def test_flush_finds_short_frames_behind_an_incomplete_candidate():
    echo = codec.encode("mode", mode=2)
    framer = Gx3Framer()
    assert framer.feed(REAL_CC[:20] + echo) == []  # waits: the 0xCC frame might still complete
    (frame,) = framer.flush()
    assert frame.raw == echo and frame.offset == 20


def test_accept_restricts_headers():
    stream = mixed_stream()
    framer = Gx3Framer(accept={0xCC})
    got = framer.feed(stream)
    assert {f.message.type for f in got} == {"accel_rate_mag_orient"} and len(got) == 5
    assert_accounted(framer, got)
    with pytest.raises(ProtocolError, match="unknown reply header"):
        Gx3Framer(accept={0x00})
    with pytest.raises(ProtocolError, match="empty"):
        Gx3Framer(accept=set())


def test_little_endian_setting_is_followed():
    settings_reply = codec.encode("sampling_settings", decimation=10, flags=0x0013, filter_window=15,
                                  mag_window=15)
    le_frame = codec.encode("accel_rate", little_endian=True, accel=[0.0, 0.0, -1.0], gyro=[0.1, 0, 0],
                            timer=7)
    stream = settings_reply + le_frame
    follow = Gx3Framer().feed(stream)
    assert follow[1].message.raw["accel"].tolist() == [0.0, 0.0, -1.0]
    fixed = Gx3Framer(follow_settings=False).feed(stream)
    assert fixed[1].message.raw["accel"].tolist() != [0.0, 0.0, -1.0]


def test_fast_path_equals_codec_on_a_long_stream():
    stream = cc_stream(3000, seed=5)
    framer = Gx3Framer()
    got = feed_all(framer, stream, chunk=65536)
    assert len(got) == 3000 and framer.buffered == 0
    for i in (0, 1, 7, 8, 1500, 2999):
        f = got[i]
        assert f.offset == 79 * i and f.raw == stream[79 * i:79 * (i + 1)]
        assert f.message == codec.decode(f.raw)
        assert list(f.message.fields) == list(codec.decode(f.raw).fields)
    with pytest.raises(AttributeError):
        got[10].message.type = "x"
    with pytest.raises(ValueError):
        got[10].message.accel_mps2[0] = 0.0


# --------------------------------------------------------------------------------------------
# Corruption: 1 % of bytes
def recovered_fraction(stream_frames: list[bytes], corrupted: bytes, intact: list[bytes],
                       max_undetected: float) -> float:
    """Share of the intact frames the framer returns; also checks what it returns.

    Every returned frame passes its checksum. A 16-bit sum cannot see two errors in one frame
    that cancel — about 1 in 256 pairs of random byte changes, 1 in 16 pairs of single-bit
    flips (same bit, opposite directions) — so a damaged frame passes now and then; their
    share of the returned frames must stay within ``max_undetected`` (about twice the
    expected rate for the corruption used).
    """
    framer = Gx3Framer()
    got = feed_all(framer, corrupted, chunk=4096, flush=True)
    assert all(checksum_ok(f.raw) for f in got)
    originals = set(stream_frames)
    not_sent = sum(f.raw not in originals for f in got)
    assert not_sent <= max_undetected * len(got)
    found = {f.raw for f in got}
    assert_accounted(framer, got)
    return sum(f in found for f in intact) / len(intact)


def test_one_percent_byte_corruption_keeps_98_percent_of_intact_frames():
    stream = cc_stream(5000, seed=6)
    frames = frames_of(stream)
    rng = np.random.default_rng(7)
    data = np.frombuffer(stream, np.uint8).copy()
    hit = np.flatnonzero(rng.random(len(data)) < 0.01)
    data[hit] = (data[hit] + rng.integers(1, 256, len(hit))).astype(np.uint8)
    bad_frames = set((hit // 79).tolist())
    intact = [f for i, f in enumerate(frames) if i not in bad_frames]
    assert 0.3 < len(intact) / len(frames) < 0.6  # 0.99**79 ≈ 0.45
    # undetected: P(2 changes in a frame) · 1/256 ≈ 0.14 / 256 per frame, ≈ 0.12 % of those returned
    assert recovered_fraction(frames, data.tobytes(), intact, max_undetected=0.003) >= 0.98


def test_drops_and_bit_flips_from_the_fault_injector():
    stream = cc_stream(4000, seed=8)
    frames = frames_of(stream)
    injector = FaultInjector(FaultPlan(drop=0.005, flip=0.005, seed=3))
    corrupted = b"".join(injector.apply(stream[i:i + 1000], i / 1000) for i in range(0, len(stream), 1000))
    damaged = set((np.array(injector.damaged) // 79).tolist())
    intact = [f for i, f in enumerate(frames) if i not in damaged]
    # undetected flips: P(2 flips in a frame) · 1/16 ≈ 0.05 / 16 per frame, ≈ 0.7 % of those returned
    assert recovered_fraction(frames, corrupted, intact, max_undetected=0.015) >= 0.98


# --------------------------------------------------------------------------------------------
# Fuzzing: no exception escapes, every byte is accounted for, chunking does not matter
def pieces():
    frame = st.sampled_from([REAL_CC, point_one_frame(3), *control_replies(),
                             *frames_of(cc_stream(4, seed=9))])
    damaged = st.tuples(frame, st.integers(0, 200), st.integers(0, 255)).map(
        lambda t: t[0][:t[1] % len(t[0])] + bytes([t[2]]) + t[0][t[1] % len(t[0]) + 1:])
    truncated = st.tuples(frame, st.integers(1, 78)).map(lambda t: t[0][:t[1] % len(t[0])])
    headers = st.lists(st.sampled_from(sorted(REPLIES)), max_size=4).map(bytes)
    return st.one_of(frame, damaged, truncated, st.binary(max_size=40), headers)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(parts=st.lists(pieces(), max_size=25), cuts=st.lists(st.integers(0, 3000), max_size=8))
def test_fuzz_accounting_and_chunking(parts, cuts):
    data = b"".join(parts)
    framer = Gx3Framer()
    frames = []
    bounds = sorted({0, len(data), *(c for c in cuts if c < len(data))})
    for a, b in zip(bounds, bounds[1:], strict=False):
        frames += framer.feed(data[a:b])
        assert_accounted(framer, frames)
    frames += framer.flush()
    assert framer.buffered == 0
    assert_accounted(framer, frames)
    for f in frames:
        assert data[f.offset:f.offset + len(f.raw)] == f.raw
        assert f.message == codec.decode(f.raw)
    whole = Gx3Framer()
    assert feed_all(whole, data, flush=True) == frames and whole.stats == framer.stats


@settings(max_examples=100, deadline=None)
@given(data=st.binary(max_size=2000), chunk=st.integers(1, 300))
def test_fuzz_random_bytes_never_raise(data, chunk):
    framer = Gx3Framer()
    frames = feed_all(framer, data, chunk=chunk, flush=True)
    assert_accounted(framer, frames)
    assert all(checksum_ok(f.raw) for f in frames)


def test_garbage_collector_state_is_restored():
    import gc

    stream = cc_stream(50, seed=1)
    assert gc.isenabled()
    assert len(Gx3Framer().feed(stream)) == 50
    assert gc.isenabled()
    gc.disable()
    try:
        assert len(Gx3Framer().feed(stream)) == 50
        assert not gc.isenabled()
    finally:
        gc.enable()
