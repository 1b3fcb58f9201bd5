"""GX3 batch decoder: identical to the streaming framer on clean, corrupted and mixed captures."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acq.errors import ProtocolError
from acq.gx3 import codec
from acq.gx3.batch import decode_capture, encode_frames
from acq.gx3.framer import Gx3Framer
from acq.gx3.table import REPLIES
from tests.acq.device.test_gx3_streams import cc_stream, control_replies, frames_of, point_one_frame
from tests.acq.gx3.test_gx3_codec import REAL_CC, raw_values


def stream_frames(data: bytes, chunk: int = 1000, **kw):
    framer = Gx3Framer(**kw)
    frames = [f for i in range(0, len(data), chunk) for f in framer.feed(data[i:i + chunk])]
    return frames + framer.flush(), framer.stats


def assert_same_as_framer(data: bytes, header="auto", **kw) -> None:
    accept = None if header == "auto" else ({header} if isinstance(header, int) else set(header))
    frames, stats = stream_frames(data, accept=accept, **kw)
    capture = decode_capture(data, header, **kw)
    assert capture.stats == stats
    data_frames = [f for f in frames if REPLIES[f.raw[0]].is_data]
    assert capture.replies == [f for f in frames if not REPLIES[f.raw[0]].is_data]
    assert sum(len(t) for t in capture.tables.values()) == len(data_frames)
    seen = {name: 0 for name in capture.tables}
    for f in data_frames:
        table = capture.tables[f.message.type]
        i = seen[f.message.type]
        seen[f.message.type] += 1
        assert table.offset[i] == f.offset
        assert table.fields.keys() == f.message.fields.keys() and table.raw.keys() == f.message.raw.keys() - {
            "header"}
        for key, col in table.fields.items():
            np.testing.assert_array_equal(col[i], f.message.fields[key], err_msg=key)
        for key, col in table.raw.items():
            np.testing.assert_array_equal(col[i], f.message.raw[key], err_msg=key)


def test_clean_capture_is_one_zero_copy_run():
    data = cc_stream(2000, seed=1)
    capture = decode_capture(data)
    table = capture.tables["accel_rate_mag_orient"]
    assert len(table) == 2000 and capture.stats.skipped_bytes == 0 and capture.stats.bad_checksums == 0
    assert np.shares_memory(table.records, np.frombuffer(data, np.uint8))
    assert table.fields["accel_mps2"].shape == (2000, 3)
    assert table.fields["orientation_matrix"].shape == (2000, 3, 3)
    np.testing.assert_array_equal(table.fields["accel_mps2"], table.raw["accel"] * 9.80665)
    np.testing.assert_array_equal(np.diff(table.fields["ticks"]), 625)
    assert_same_as_framer(data)


def test_real_frame_values():
    capture = decode_capture(REAL_CC * 3)
    table = capture.tables["accel_rate_mag_orient"]
    m = codec.decode(REAL_CC)
    np.testing.assert_array_equal(table.fields["accel_mps2"][2], m.accel_mps2)
    assert table.fields["ticks"].tolist() == [21_769_837] * 3
    np.testing.assert_allclose(table.fields["device_time_s"], 348.317392, atol=1e-6)


def test_mixed_capture_equals_framer():
    parts = [REAL_CC, *control_replies(), point_one_frame(5), *frames_of(cc_stream(30, seed=4)), REAL_CC[:33],
             b"\xcc\xc4\x00", *control_replies()[::-1], point_one_frame(6)]
    data = b"".join(parts)
    assert_same_as_framer(data)
    assert_same_as_framer(data, header=0xCC)
    assert_same_as_framer(data, header=[0xC2, 0xDB])
    capture = decode_capture(data)
    assert len(capture.tables["accel_rate"]) == 2 and len(capture.replies) == 18


def test_corrupted_capture_equals_framer():
    data = np.frombuffer(cc_stream(3000, seed=2), np.uint8).copy()
    rng = np.random.default_rng(3)
    hit = np.flatnonzero(rng.random(len(data)) < 0.01)
    data[hit] = rng.integers(0, 256, len(hit))
    garbage = rng.integers(0, 256, 500, dtype=np.uint8).tobytes()
    capture = data.tobytes()[:100_000] + garbage + data.tobytes()[100_000:]
    assert_same_as_framer(capture)


def test_byte_order_switch_mid_capture():
    switch = codec.encode("sampling_settings", decimation=10, flags=0x0013, filter_window=15, mag_window=15)
    back = codec.encode("sampling_settings", decimation=10, flags=0x0003, filter_window=15, mag_window=15)
    le = encode_frames(0xCC, little_endian=True, accel=np.tile([0.0, 0.0, 1.0], (20, 1)), timer=np.arange(20))
    data = cc_stream(20, seed=1) + switch + le + back + cc_stream(20, seed=2)
    assert_same_as_framer(data)
    table = decode_capture(data).tables["accel_rate_mag_orient"]
    assert len(table) == 60
    np.testing.assert_array_equal(table.raw["accel"][20:40], np.tile([0.0, 0.0, 1.0], (20, 1)))
    assert np.all(np.diff(table.offset) > 0)


@settings(max_examples=60, deadline=None)
@given(parts=st.lists(st.one_of(
    st.sampled_from([REAL_CC, point_one_frame(2), *control_replies(), *frames_of(cc_stream(5, seed=7))]),
    st.binary(max_size=30),
    st.sampled_from(frames_of(cc_stream(5, seed=8))).map(lambda f: f[:41])), max_size=30))
def test_fuzz_batch_equals_framer(parts):
    assert_same_as_framer(b"".join(parts))


@pytest.mark.parametrize("header", sorted(h for h, r in REPLIES.items() if r.is_data))
@settings(max_examples=10, deadline=None)
@given(data=st.data(), little_endian=st.booleans())
def test_encode_frames_equals_codec_encode(header, data, little_endian):
    spec = REPLIES[header]
    rows = data.draw(st.lists(raw_values(spec.fields), min_size=1, max_size=4))
    columns = {f.name: np.array([r[f.name] for r in rows]) for f in spec.fields}
    batch = encode_frames(spec.name, little_endian=little_endian, **columns)
    assert batch == b"".join(codec.encode(spec.name, little_endian=little_endian, **r) for r in rows)


def test_encode_frames_from_si_columns():
    accel = np.array([[0.0, 0.0, -9.80665], [1.0, 2.0, 3.0]])
    data = encode_frames("accel_rate", accel_mps2=accel, ticks=[0, 625])
    table = decode_capture(data).tables["accel_rate"]
    np.testing.assert_allclose(table.fields["accel_mps2"], accel, rtol=1e-7)
    np.testing.assert_array_equal(table.raw["accel"][0], [0.0, 0.0, -1.0])


def test_errors_name_the_problem():
    with pytest.raises(ProtocolError, match="unknown reply"):
        encode_frames("nope", 3)
    with pytest.raises(ProtocolError, match="not a data reply"):
        encode_frames("timer", 3)
    with pytest.raises(ProtocolError, match="unequal length"):
        encode_frames("accel_rate", accel=np.zeros((3, 3)), timer=[1, 2])
    with pytest.raises(ProtocolError, match="accel needs shape"):
        encode_frames("accel_rate", accel=np.zeros((3, 2)))
    with pytest.raises(ProtocolError, match="timer out of range"):
        encode_frames("accel_rate", timer=[-1])
    with pytest.raises(ProtocolError, match="does not fit float32"):
        encode_frames("accel_rate", accel=np.full((1, 3), 1e39))
    with pytest.raises(ProtocolError, match="give ticks instead"):
        encode_frames("accel_rate", device_time_s=[1.0])
    with pytest.raises(ProtocolError, match="unknown column"):
        encode_frames("accel_rate", speed=[1])
    with pytest.raises(ProtocolError, match="unknown reply header"):
        decode_capture(b"", header=0x01)
    with pytest.raises(ProtocolError, match="'auto' or header bytes"):
        decode_capture(b"", header="cc")


def test_empty_capture():
    capture = decode_capture(b"")
    assert capture.tables == {} and capture.replies == [] and capture.stats.bytes_in == 0
