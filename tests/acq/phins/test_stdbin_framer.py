"""Streaming Std Bin framer: any chunking, resynchronisation after every kind of damage, accounting."""

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acq.phins.stdbin_codec import checksum, decode, encode_raw
from acq.phins.stdbin_emulator import DEFAULT_BLOCKS
from acq.phins.stdbin_framer import StdbinFramer, byte_sum
from acq.phins.stdbin_table import layout_for_blocks
from tests.paths import TEST_DATA

DATA = TEST_DATA / "stdbin"
V3 = (DATA / "log_STDBIN_V3.log").read_bytes()
V5 = (DATA / "log_STDBIN_V5.log").read_bytes()
TYPICAL = DEFAULT_BLOCKS


def random_frame(rng, version=3, blocks=TYPICAL, counter=0):
    """A frame with random native values (floats drawn as float32 bit patterns of normal numbers)."""
    lay = layout_for_blocks(version, blocks)
    raw = {"header.protocol_version": version, "header.navigation_bitmask": lay.nav_mask,
           "header.extended_navigation_bitmask": lay.ext_mask,
           "header.external_data_bitmask": lay.external_mask,
           "header.validity_time_100us": int(rng.integers(0, 864_000_000)), "header.counter": counter}
    for name, field, _ in lay.raw_fields:
        if name.startswith("header."):
            continue
        if field.kind == "float":
            raw[name] = float(rng.normal(0.0, 100.0))
        elif field.kind == "int":
            raw[name] = int(rng.integers(0, 256))
        else:
            raw[name] = rng.bytes(field.size)
    return encode_raw(raw)


def stream_of(rng, n, versions=(2, 3, 4, 5)):
    return [random_frame(rng, version=int(rng.choice(versions)), counter=i) for i in range(n)]


def feed_all(framer, data, sizes):
    out, pos = [], 0
    for size in sizes:
        out += framer.feed(data[pos:pos + size])
        pos += size
    out += framer.feed(data[pos:])
    return out


def accounted(framer, frames):
    s = framer.stats
    return s.bytes_in == sum(len(f.raw) for f in frames) + s.skipped_bytes + framer.buffered


def test_checksum_helper_is_the_plain_byte_sum():
    rng = np.random.default_rng(0)
    data = bytearray(rng.bytes(5000))
    for start, end in [(0, 0), (0, 1), (3, 259), (0, 5000), (17, 4001)]:
        assert byte_sum(data, start, end) == sum(data[start:end])
    assert checksum(b"\xff" * 20_000_000 + b"\x01") == (255 * 20_000_000 + 1) & 0xFFFFFFFF


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_any_chunking_gives_the_same_frames(data):
    rng = np.random.default_rng(data.draw(st.integers(0, 2 ** 32 - 1)))
    frames = stream_of(rng, 12)
    stream = b"".join(frames)
    sizes = data.draw(st.lists(st.integers(1, 700), max_size=40))
    framer = StdbinFramer()
    got = feed_all(framer, stream, sizes)
    assert [f.raw for f in got] == frames
    assert [f.offset for f in got] == list(np.cumsum([0] + [len(f) for f in frames[:-1]]))
    assert [f.message.counter for f in got] == list(range(12))
    assert framer.stats.skipped_bytes == framer.stats.bad_checksums == framer.buffered == 0
    assert framer.stats.frames["nav"] == 12


def test_one_byte_and_one_megabyte_feeds():
    rng = np.random.default_rng(1)
    frames = stream_of(rng, 40) + [V3[:729], V5]
    stream = b"".join(frames) * 30  # ~ 200 kB
    big = StdbinFramer().feed(stream + bytes(1 << 20))
    assert len(big) == 42 * 30
    framer = StdbinFramer()
    small = [f for i in range(len(stream) // 10) for f in framer.feed(stream[i:i + 1])]
    assert [f.raw for f in small] == [f.raw for f in big[:len(small)]]


@pytest.mark.parametrize("damage", ["garbage", "bad_checksum", "truncated", "false_header", "nmea", "zeros"])
def test_resynchronises_at_the_next_frame_without_losing_it(damage):
    rng = np.random.default_rng(2)
    a, b, c = stream_of(rng, 3, versions=(3,))
    if damage == "garbage":
        middle = a + rng.bytes(97) + b
    elif damage == "bad_checksum":
        middle = a + b[:40] + bytes([b[40] ^ 0x10]) + b[41:]
    elif damage == "truncated":
        middle = a + b[:len(b) // 2]
    elif damage == "false_header":  # a plausible header of b's layout in the middle of a float field
        fake = b[:60] + b"IX" + b[2:40] + b[60:]
        middle = a + fake[:len(b)] + b
    elif damage == "nmea":
        middle = a + b"$PIXSE,ATITUD,-1.641,-0.490*6D\r\n$HEHDT,116.581,T*2B\r\n" + b
    else:
        middle = a + bytes(500) + b
    stream = middle + c
    for sizes in ([len(stream)], [1] * len(stream), list(rng.integers(1, 50, 200))):
        framer = StdbinFramer()
        got = feed_all(framer, stream, sizes)
        raws = [f.raw for f in got]
        assert raws[0] == a and raws[-1] == c
        if damage in ("garbage", "false_header", "nmea", "zeros"):
            assert raws == [a, b, c]
        else:
            assert raws == [a, c]
        bad = {"bad_checksum": 1, "truncated": 1, "false_header": 2}.get(damage, 0)  # fake + the b it hides
        assert framer.stats.bad_checksums == bad
        assert accounted(framer, got) and framer.buffered == 0


def test_false_header_claiming_a_huge_frame_does_not_stall():
    """'IX' + v2 + masks of every block in garbage: the size field must agree with the masks."""
    rng = np.random.default_rng(3)
    a, b = stream_of(rng, 2)
    fake = struct.pack(">2sBIIH", b"IX", 2, 0x7FFFFFFF, 0x0EFFFFFF, 65535)
    framer = StdbinFramer()
    assert [f.raw for f in framer.feed(a + fake + b)] == [a, b]


def test_unknown_mask_bits_are_skipped_not_decoded():
    body = struct.pack(">2sBIIHII", b"IX", 2, 1 << 31, 0, 25, 0, 0)
    bogus = body + struct.pack(">I", sum(body))
    good = random_frame(np.random.default_rng(4), version=2)
    framer = StdbinFramer()
    got = framer.feed(bogus + good)
    assert [f.raw for f in got] == [good]
    assert framer.stats.skipped_bytes == len(bogus)


def test_trailing_partial_frame_waits_and_completes():
    frame = random_frame(np.random.default_rng(5))
    framer = StdbinFramer()
    assert framer.feed(frame[:-1]) == [] and framer.buffered == len(frame) - 1
    (got,) = framer.feed(frame[-1:])
    assert got.raw == frame and framer.buffered == 0
    assert framer.feed(b"xxI") == [] and framer.buffered == 1  # a lone 'I' may start a magic
    assert framer.stats.skipped_bytes == 2


@settings(max_examples=150, deadline=None)
@given(chunks=st.lists(st.binary(max_size=300), max_size=30))
def test_fuzz_random_bytes_never_raise_and_every_byte_is_accounted(chunks):
    framer = StdbinFramer()
    frames = [f for chunk in chunks for f in framer.feed(chunk)]
    assert accounted(framer, frames)
    for f in frames:
        decode(f.raw)


@st.composite
def damaged_streams(draw):
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    pieces = []
    for frame in stream_of(rng, draw(st.integers(1, 8))):
        op = draw(st.sampled_from(["keep", "keep", "flip", "cut", "garbage", "magic"]))
        if op == "flip":
            i = draw(st.integers(0, len(frame) - 1))
            frame = frame[:i] + bytes([frame[i] ^ draw(st.integers(1, 255))]) + frame[i + 1:]
        elif op == "cut":
            frame = frame[:draw(st.integers(0, len(frame) - 1))]
        elif op == "garbage":
            frame = draw(st.binary(max_size=40)) + frame
        elif op == "magic":
            frame = b"IX" + bytes([draw(st.integers(2, 5))]) + frame
        pieces.append(frame)
    return b"".join(pieces)


@settings(max_examples=150, deadline=None)
@given(stream=damaged_streams(), sizes=st.lists(st.integers(1, 400), max_size=20))
def test_fuzz_damaged_frame_streams(stream, sizes):
    whole = StdbinFramer()
    expected = whole.feed(stream)
    framer = StdbinFramer()
    got = feed_all(framer, stream, sizes)
    assert got == expected and framer.stats == whole.stats
    assert accounted(framer, got)
    for f in got:
        assert checksum(f.raw[:-4]) == int.from_bytes(f.raw[-4:], "big")
        assert stream[f.offset:f.offset + len(f.raw)] == f.raw


def test_one_percent_byte_corruption_keeps_98_percent_of_intact_frames():
    rng = np.random.default_rng(6)
    frames = stream_of(rng, 4000)
    stream = np.frombuffer(b"".join(frames), np.uint8).copy()
    hit = rng.random(len(stream)) < 0.01
    stream[hit] = rng.integers(0, 256, int(hit.sum()))
    damaged = stream.tobytes()
    starts = np.cumsum([0] + [len(f) for f in frames])
    intact = {int(s) for s, f in zip(starts[:-1], frames, strict=True) if damaged[s:s + len(f)] == f}
    framer = StdbinFramer()
    got = feed_all(framer, damaged, [65536] * (len(damaged) // 65536))
    offsets = {f.offset for f in got}
    assert len(intact) > 1000  # ~ 0.99 ** 120 of the frames
    assert len(offsets & intact) >= 0.98 * len(intact)
    for f in got:  # none that fails its checksum
        assert checksum(f.raw[:-4]) == int.from_bytes(f.raw[-4:], "big")
    # a damaged frame whose byte sum survives passes: the byte sum is a weak check (rare, not zero)
    assert len(offsets - intact) <= 0.01 * len(got)
    assert accounted(framer, got)
