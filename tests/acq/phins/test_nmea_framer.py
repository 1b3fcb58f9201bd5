"""Streaming NMEA framer: real vectors, resynchronisation, fuzzing, corruption, batch = streaming."""


import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acq.message import FramerStats, Message
from acq.phins.nmea_codec import decode_sentence, frame_body
from acq.phins.nmea_epoch import EpochAssembler
from acq.phins.nmea_framer import MAX_SENTENCE_BYTES, NmeaFramer, decode_capture
from acq.phins.nmea_table import SENTENCES
from tests.paths import TEST_DATA

DATA = TEST_DATA / "nmea"
LINES = (DATA / "phins_samples.txt").read_text().splitlines()
BAD_LINES = (DATA / "bad_checksum_samples.txt").read_text().splitlines()
GOOD = [(line + "\r\n").encode() for line in LINES]
ROCK_BURST = b"".join(GOOD[21:34])  # one "PHINS standard" burst (vector lines 22-34)


def xor_ok(raw: bytes) -> bool:
    """Independent check of phins.md §1.1 on a returned frame."""
    text = raw.rstrip(b"\r\n")
    value = 0
    for b in text[1:-3]:
        value ^= b
    return text[:1] == b"$" and text[-3:-2] == b"*" and value == int(text[-2:], 16)


def feed_all(data: bytes, chunks=(65536,)):
    """Frames of ``data`` fed in chunks cycling through ``chunks`` sizes, plus flush; checks the invariant."""
    framer, frames, i, k = NmeaFramer(), [], 0, 0
    while i < len(data):
        n = chunks[k % len(chunks)]
        frames += framer.feed(data[i:i + n])
        i, k = i + n, k + 1
        s = framer.stats
        assert s.bytes_in == sum(len(f.raw) for f in frames) + s.skipped_bytes + framer.buffered
        assert framer.buffered <= MAX_SENTENCE_BYTES + 1
    frames += framer.flush()
    s = framer.stats
    assert framer.buffered == 0
    assert s.bytes_in == len(data) == sum(len(f.raw) for f in frames) + s.skipped_bytes
    return frames, framer.stats


def frames_key(frames):
    return [(f.offset, f.raw, f.message.type) for f in frames]


# --------------------------------------------------------------------------------------------
# real sentences


def test_all_vector_sentences_come_out_with_their_bytes_and_offsets():
    data = b"".join(GOOD)
    frames, stats = feed_all(data)
    assert [f.raw for f in frames] == GOOD
    assert [f.offset for f in frames] == list(np.cumsum([0] + [len(g) for g in GOOD[:-1]]))
    assert [f.message for f in frames] == [decode_sentence(g) for g in GOOD]
    assert stats.skipped_bytes == stats.bad_checksums == 0 and stats.frame_count == 61
    assert stats.frames["HEHDT"] == 5 and stats.frames["PIXSE,ATITUD"] == 4


def test_long_buffers_of_every_vector_decode_as_the_codec_does():
    """The batch path (a long buffer, each sentence type decoded by its row decoder) gives, for
    every vector line, the Message the codec gives: same class of object, values, key order,
    Python/numpy types, repr and JSON; and it stays immutable."""
    rng = np.random.default_rng(7)
    lines = [GOOD[i] for i in rng.permutation(np.repeat(np.arange(len(GOOD)), 30))]
    frames, _ = feed_all(b"".join(lines))  # one 64 KiB read after another: the batch path
    short, _ = feed_all(b"".join(lines), chunks=(100,))  # short reads: sentence by sentence
    assert [f.raw for f in frames] == [f.raw for f in short] == lines
    for frame, other in zip(frames, short, strict=True):
        message, want = frame.message, decode_sentence(frame.raw)
        assert isinstance(message, Message) and _same_message(message, want)
        assert _same_message(other.message, want) and message.raw is message.raw  # made once
        assert repr(message) == repr(want) and message.to_dict() == want.to_dict()
    message = frames[0].message
    with pytest.raises(AttributeError, match="immutable"):
        message.type = "HEHDT"
    with pytest.raises(TypeError):
        message.fields["x"] = 1.0  # type: ignore[index]
    with pytest.raises(TypeError):
        message.raw["x"] = 1.0  # type: ignore[index]


def test_bad_checksum_samples_are_counted_and_skipped_between_good_ones():
    data = b"".join(g + (b + "\r\n").encode() for g, b in zip(GOOD, BAD_LINES * 20, strict=False))
    frames, stats = feed_all(data, chunks=(7, 1, 300))
    assert [f.raw for f in frames] == GOOD
    assert stats.bad_checksums == len(GOOD)
    assert stats.skipped_bytes == sum(len(b) + 2 for b in (BAD_LINES * 20)[:len(GOOD)])


def test_lf_only_cr_only_and_no_line_end_are_all_accepted():
    bodies = [ln.encode() for ln in LINES[21:34]]
    for sep in (b"\n", b"\r", b""):
        frames, stats = feed_all(b"".join(b + sep for b in bodies), chunks=(5,))
        assert [f.raw for f in frames] == [b + sep for b in bodies] and stats.skipped_bytes == 0


@pytest.mark.parametrize("cut", [1, 6, 15, -4, -3, -2])
def test_a_truncated_sentence_never_swallows_the_next(cut):
    # cut the ATITUD sentence: inside the address, inside the body, just after '*', after '*h'
    atitud = GOOD[22].rstrip(b"\r\n")
    stream = GOOD[21] + atitud[:cut] + GOOD[23] + GOOD[24]
    frames, stats = feed_all(stream, chunks=(3,))
    assert [f.raw for f in frames] == [GOOD[21], GOOD[23], GOOD[24]]
    assert stats.skipped_bytes == len(atitud[:cut])


def test_garbage_binary_and_max_length_guard():
    rng = np.random.default_rng(7)
    binary = rng.integers(0, 256, 5000, dtype=np.uint8).tobytes() + b"IX\x03\x00$*\x00\xff"
    long_junk = b"$" + b"A" * 10_000  # printable, no '*': must not grow the buffer
    stream = binary + ROCK_BURST + long_junk + ROCK_BURST + b"$PIXSE,ATI"
    frames, stats = feed_all(stream, chunks=(1000, 1, 64))
    good = [f for f in frames if f.message.type != "unknown"]
    assert [f.raw for f in good] == 2 * GOOD[21:34]
    assert all(xor_ok(f.raw) for f in frames)


def test_unknown_and_malformed_sentences_are_frames_counted_per_type():
    events = []
    framer = NmeaFramer(on_error=lambda kind, raw, offset: events.append((kind, offset)))
    unknown = frame_body("GPGGA,1,2,3")
    malformed = frame_body("PIXSE,ATITUD,1.000,x")
    bad = BAD_LINES[0].encode() + b"\r\n"
    frames = framer.feed(unknown + malformed + bad + GOOD[0]) + framer.flush()
    assert [f.message.type for f in frames] == ["unknown", "malformed", "HEHDT"]
    assert frames[1].message.fields["sentence"] == "PIXSE,ATITUD"
    assert "field 2 'pitch'" in frames[1].message.fields["error"]
    assert framer.stats.frames == {"unknown:GPGGA": 1, "malformed:PIXSE,ATITUD": 1, "HEHDT": 1}
    assert events == [("malformed", len(unknown)), ("bad_checksum", len(unknown) + len(malformed))]


def test_a_sentence_at_the_end_of_a_chunk_waits_for_its_line_end():
    framer = NmeaFramer()
    line = GOOD[0]
    assert framer.feed(line[:-2]) == []  # "*29": a CR LF may still follow
    assert framer.feed(line[-2:-1]) == []  # "\r": the LF may still follow
    frames = framer.feed(line[-1:])
    assert [f.raw for f in frames] == [line] and framer.buffered == 0
    assert framer.feed(line[:-2]) == [] and [f.raw for f in framer.flush()] == [line[:-2]]


def test_repeated_sentences_decode_alike_and_vectors_are_read_only():
    frames, _ = feed_all(ROCK_BURST * 3, chunks=(100,))
    speeds = [f.message for f in frames if f.message.type == "PIXSE,SPEED_"]
    assert len(speeds) == 3 and speeds[0] == speeds[2] == decode_sentence(GOOD[24])
    with pytest.raises(ValueError, match="read-only"):
        speeds[0].fields["vel_ned_mps"][0] = 1.0
    assert [f.offset for f in frames[13:15]] == [len(ROCK_BURST), len(ROCK_BURST) + len(GOOD[21])]


def test_bytearray_and_memoryview_input():
    framer = NmeaFramer()
    frames = framer.feed(bytearray(GOOD[0])) + framer.feed(memoryview(GOOD[1])) + framer.flush()
    assert [f.raw for f in frames] == GOOD[:2]


# --------------------------------------------------------------------------------------------
# chunking, fuzzing


def _mixed_stream(seed: int, n: int = 40) -> bytes:
    rng = np.random.default_rng(seed)
    parts = []
    for _ in range(n):
        g = GOOD[int(rng.integers(len(GOOD)))]
        kind = rng.integers(6)
        if kind == 0:
            g = g[:int(rng.integers(1, len(g)))]
        elif kind == 1:
            g = rng.integers(0, 256, int(rng.integers(1, 30)), dtype=np.uint8).tobytes()
        elif kind == 2:
            g = (BAD_LINES[int(rng.integers(len(BAD_LINES)))] + "\r\n").encode()
        parts.append(g)
    return b"".join(parts)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), chunks=st.lists(st.integers(1, 400), min_size=1, max_size=8))
def test_frames_do_not_depend_on_chunking(seed, chunks):
    data = _mixed_stream(seed)
    one, stats_one = feed_all(data)
    many, stats_many = feed_all(data, chunks=tuple(chunks))
    assert frames_key(many) == frames_key(one)
    assert stats_many == stats_one


_pieces = st.one_of(
    st.binary(max_size=40),
    st.sampled_from(GOOD + [(b + "\r\n").encode() for b in BAD_LINES]),
    st.sampled_from(GOOD).flatmap(lambda g: st.integers(1, len(g)).map(lambda k: g[:k])),
    st.sampled_from([b"$", b"*", b"\r", b"\n", b"*00", b"$$", b"IX\x03"]),
)


@settings(max_examples=300, deadline=None)
@given(pieces=st.lists(_pieces, max_size=30), chunks=st.lists(st.integers(1, 64), min_size=1, max_size=5))
def test_fuzz_no_exception_every_byte_accounted_every_frame_valid(pieces, chunks):
    data = b"".join(pieces)
    frames, _ = feed_all(data, chunks=tuple(chunks))  # asserts the byte invariant at every step
    for f in frames:
        assert data[f.offset:f.offset + len(f.raw)] == f.raw and xor_ok(f.raw)
    offsets = [f.offset for f in frames]
    assert offsets == sorted(offsets)
    assert all(a.offset + len(a.raw) <= b.offset for a, b in zip(frames, frames[1:], strict=False))


def test_one_megabyte_feed_and_one_byte_feeds_agree():
    data = ROCK_BURST * 2500  # ~1.1 MB
    big, _ = feed_all(data, chunks=(len(data),))
    assert len(big) == 13 * 2500
    small, _ = feed_all(data[:20_000], chunks=(1,))
    assert frames_key(small) == frames_key([f for f in big if f.offset + len(f.raw) <= 20_000])


# --------------------------------------------------------------------------------------------
# 1 % random byte corruption


def _burst_stream(n_bursts: int) -> tuple[bytes, list[tuple[int, bytes]]]:
    """A stream of n bursts with varying values, and (offset, sentence without line end) of each."""
    rng = np.random.default_rng(3)
    out, sentences, offset = [], [], 0
    for k in range(n_bursts):
        for line in LINES[21:34]:
            if line.startswith("$PIXSE,ATITUD"):
                line = frame_body(f"PIXSE,ATITUD,{rng.normal(0, 5):.3f},{rng.normal(0, 5):.3f}").decode()[:-2]
            elif line.startswith("$PIXSE,TIME__"):
                line = frame_body(f"PIXSE,TIME__,{k % 24:02d}0000.{k:06d}").decode()[:-2]
            raw = line.encode()
            sentences.append((offset, raw))
            out.append(raw + b"\r\n")
            offset += len(raw) + 2
    return b"".join(out), sentences


def test_one_percent_corruption_keeps_intact_sentences_and_passes_no_bad_one():
    data, sentences = _burst_stream(600)  # 7800 sentences, ~270 kB
    rng = np.random.default_rng(11)
    arr = np.frombuffer(data, dtype=np.uint8).copy()
    hit = rng.random(len(arr)) < 0.01
    arr[hit] = (arr[hit] + rng.integers(1, 256, int(hit.sum()))) % 256  # every hit changes its byte
    corrupted = arr.tobytes()
    frames, _ = feed_all(corrupted, chunks=(4096, 17))
    assert all(xor_ok(f.raw) for f in frames)  # nothing that fails its checksum
    got = {(f.offset, f.raw.rstrip(b"\r\n")) for f in frames}
    intact = [(o, s) for o, s in sentences if not hit[o:o + len(s)].any()]
    recovered = sum((o, s) in got for o, s in intact)
    assert len(intact) > 0.5 * len(sentences)
    assert recovered >= 0.98 * len(intact)
    spurious = len(got) - recovered  # corrupted but checksum-consistent candidates
    assert spurious <= 0.01 * len(frames)


# --------------------------------------------------------------------------------------------
# batch decoding = streaming


def _stream_columns(frames):
    by_type = {}
    for f in frames:
        by_type.setdefault(f.message.type, []).append(f)
    return by_type


def test_decode_capture_equals_the_streaming_framer():
    data = _mixed_stream(5, 400) + ROCK_BURST * 3 + frame_body("PIXSE,ATITUD,,1.000") \
        + frame_body("PIXSE,ATITUD,1.000,bad") + frame_body("HEHDT,1.0,T,extra")
    frames, stats = feed_all(data, chunks=(333,))
    cap_stats = FramerStats()
    cap = decode_capture(data, cap_stats)
    assert cap_stats == stats
    by_type = _stream_columns(frames)
    for name, sentence in SENTENCES.items():
        msgs = [f.message for f in by_type.get(name, [])]
        if not msgs:
            assert name not in cap
            continue
        cols = cap[name]
        np.testing.assert_array_equal(cols["offset"], [f.offset for f in by_type[name]])
        for s in sentence.si:
            if s.columnar:
                want = np.array([m.fields[s.name] for m in msgs])
                assert np.array_equal(cols[s.name], want, equal_nan=want.dtype.kind == "f"), (name, s.name)
        for f in sentence.fields:
            want = np.array([m.raw[f.name] for m in msgs], dtype=f.kind.dtype)
            equal_nan = want.dtype.kind == "f"
            assert np.array_equal(cols[f"raw.{f.name}"], want, equal_nan=equal_nan), (name, f.name)
    for odd in ("unknown", "malformed"):
        np.testing.assert_array_equal(cap[odd]["offset"], [f.offset for f in by_type.get(odd, [])])
    assert len(cap["malformed"]["offset"]) >= 2


@settings(max_examples=200, deadline=None)
@given(pieces=st.lists(_pieces, max_size=40))
def test_fuzz_decode_capture_finds_the_same_frames_as_the_streaming_framer(pieces):
    data = b"".join(pieces)
    frames, stats = feed_all(data, chunks=(17,))
    cap_stats = FramerStats()
    cap = decode_capture(data, cap_stats)
    assert cap_stats == stats
    got = sorted((int(o), t) for t, cols in cap.items() if t != "epoch" for o in cols["offset"])
    assert got == sorted((f.offset, f.message.type) for f in frames)


def test_decode_capture_epochs_equal_the_streaming_epochs():
    data = ROCK_BURST * 3 + b"".join(GOOD[:6]) + _mixed_stream(9, 200)
    frames, _ = feed_all(data)
    assembler, epochs = EpochAssembler(), []
    for f in frames:
        epochs += assembler.push(f.message)
    epochs += assembler.flush()
    cols = decode_capture(data)["epoch"]
    assert len(cols["offset"]) == len(epochs) > 3
    assert [tuple(s) for s in cols["sentences"]] == [e.fields["sentences"] for e in epochs]
    for name, col in cols.items():
        if name in ("offset", "sentences") or name.startswith("has."):
            continue
        for k, e in enumerate(epochs):
            if name in e.fields:
                assert np.array_equal(col[k], e.fields[name], equal_nan=col.dtype.kind == "f"), (name, k)
            else:
                assert _missing(col[k]), (name, k)


def _missing(value) -> bool:
    """The fill value of decode_capture epoch columns: NaN (float, vectors), 0 (integer), ''."""
    if isinstance(value, (np.ndarray, float)):
        return bool(np.all(np.isnan(value)))
    return value in (0, "")


# --------------------------------------------------------------------------------------------
# long buffers (decoded a sentence type at a time) = short reads (sentence by sentence)


def _same_value(a, b) -> bool:
    if type(a) is not type(b):
        return False
    if isinstance(a, np.ndarray):
        return (a.dtype == b.dtype and a.shape == b.shape and a.flags.writeable == b.flags.writeable
                and np.array_equal(a, b, equal_nan=True))
    if isinstance(a, float):
        return a == b or (a != a and b != b)
    return a == b


def _same_message(a, b) -> bool:
    """Equal type, fields and raw values, key order and Python/numpy types included."""
    return (a.protocol, a.type) == (b.protocol, b.type) and all(
        list(x) == list(y) and all(_same_value(x[k], y[k]) for k in x)
        for x, y in ((a.fields, b.fields), (a.raw, b.raw)))


def _framed(data: bytes, chunk: int):
    errors = []
    framer = NmeaFramer(on_error=lambda kind, raw, offset: errors.append((kind, raw, offset)))
    frames = [f for i in range(0, len(data), chunk) for f in framer.feed(data[i:i + chunk])] + framer.flush()
    return frames, framer.stats, errors


def _assert_batch_equals_scalar(data: bytes) -> None:
    long_frames, long_stats, long_errors = _framed(data, 1 << 20)  # one buffer: decoded by type
    short_frames, short_stats, short_errors = _framed(data, 1000)  # every buffer < 2 kB: one by one
    assert frames_key(long_frames) == frames_key(short_frames)
    assert all(_same_message(a.message, b.message) for a, b in zip(long_frames, short_frames, strict=True))
    assert long_stats == short_stats and long_errors == short_errors


def test_long_buffers_decode_like_short_reads():
    odd = [frame_body(b) for b in ("PIXSE,ATITUD,,1.000", "PIXSE,ATITUD,1.000,bad", "HEHDT,1.0,T,extra",
                                   "PIXSE,ALGSTS,0000abcd,00000001", "PIXSE,ALGSTS,0000ABCG,00000001",
                                   "PIXSE,NOSUCH,1,2", "PIXSE,SPEED_,1,2", "PIXSE", "HEHDT", "XXHDT,1.0,T",
                                   "PIXSE,TIME__,256000.000", "PIXSE,TIME__,125960.5")]
    rng = np.random.default_rng(4)
    parts = [ROCK_BURST] * 30 + [_mixed_stream(s, 60) for s in range(8)] + odd * 3 + [
        bytes(rng.integers(0, 256, 300, dtype=np.uint8))]
    data = b"".join(parts[i] for i in rng.permutation(len(parts)))
    assert len(data) > 30_000
    _assert_batch_equals_scalar(data)
    _, sentences = _burst_stream(300)  # every sentence of the burst changes from burst to burst
    _assert_batch_equals_scalar(b"".join(s + b"\r\n" for _, s in sentences))


@settings(max_examples=40, deadline=None)
@given(pieces=st.lists(_pieces, min_size=100, max_size=300))
def test_fuzz_long_buffers_decode_like_short_reads(pieces):
    _assert_batch_equals_scalar(b"".join(pieces))
