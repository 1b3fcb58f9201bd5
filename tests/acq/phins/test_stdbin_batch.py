"""Vectorised capture decoding: identical frames, values and statistics to the streaming framer."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acq.phins.stdbin_batch import decode_capture
from acq.phins.stdbin_framer import StdbinFramer
from tests.acq.phins.test_stdbin_framer import damaged_streams, random_frame, stream_of
from tests.paths import TEST_DATA

DATA = TEST_DATA / "stdbin"
V3 = (DATA / "log_STDBIN_V3.log").read_bytes()
V5 = (DATA / "log_STDBIN_V5.log").read_bytes()
EVERY_BLOCK_V5 = ["attitude_heading", "smart_heave", "position", "system_date", "ins_algorithm_status",
                  "ins_system_status", "ins_user_status", "ahrs_system_status", "attitude_quaternion",
                  "vehicle_position", "utc", "gnss_manual", "usbl3", "dvl_water_speed2", "dmi", "lbl4",
                  "event_marker_c", "turret_angles", "vtg2", "logbook"]


def assert_same_as_framer(data):
    framer = StdbinFramer()
    frames = framer.feed(data)
    capture = decode_capture(data)
    assert capture.stats == framer.stats and capture.buffered == framer.buffered
    assert capture.offset.tolist() == [f.offset for f in frames]
    assert capture.length.tolist() == [len(f.raw) for f in frames]
    assert len(capture) == len(frames)
    for i, frame in enumerate(frames):
        for name, value in frame.message.fields.items():
            column = capture.flags[name] if name.endswith("_flags") else capture.fields[name]
            assert_equal(column[i], value, name)
        for name, value in frame.message.raw.items():
            assert_equal(capture.raw[name][i], value, name)
    names = set(capture.fields.dtype.names) | set(capture.flags)
    assert names == {k for f in frames for k in f.message.fields}
    assert capture.fields.dtype.hasobject is False
    return capture, frames


def assert_equal(column_value, value, name):
    """Bit-identical: same type family, same value, NaN where NaN, ±0 kept."""
    if isinstance(value, bytes):
        assert bytes(column_value) == value, name
    elif isinstance(value, tuple) and value and isinstance(value[0], str):
        assert column_value == value, name
    elif isinstance(value, tuple):
        got = np.asarray(column_value, dtype=np.float64)
        want = np.array(value, dtype=np.float64)
        assert got.tobytes() == want.tobytes(), name
    elif isinstance(value, float):
        got = float(column_value)
        same_sign = math.copysign(1, got) == math.copysign(1, value)
        assert (got == value and same_sign) or (got != got and value != value), name
    else:
        assert int(column_value) == value, name


def test_real_logs_and_their_concatenation():
    for data in (V3, V5, V3 + V5 + V3[:100]):
        assert_same_as_framer(data)


def test_mixed_layouts_and_versions_fill_absent_blocks():
    rng = np.random.default_rng(0)
    frames = [random_frame(rng, version=5, blocks=EVERY_BLOCK_V5), random_frame(rng, version=2),
              random_frame(rng, version=3, blocks=["attitude_heading"])] * 3
    capture, _ = assert_same_as_framer(b"".join(frames))
    assert capture.has("logbook").tolist() == [True, False, False] * 3
    assert capture.has("attitude_heading").all()
    assert np.isnan(capture.fields["lat_deg"][2]) and capture.fields["ins_user_status"][2] == -1
    assert capture.flags["ins_user_flags"][2] is None
    assert not capture.fields["usbl3_beacon_id"][1].any()
    assert capture.fields["vel_ned_mps"].shape == (9, 3) and capture.fields["q_b_to_w"].shape == (9, 4)
    columns = capture.columns()
    assert columns["offset_B"].tolist() == capture.offset.tolist()
    assert {"roll_rad", "pitch_rad", "heading_rad", "vel_ned_mps", "lat_deg", "lon_deg"} <= set(columns)


def test_corrupted_streams():
    rng = np.random.default_rng(1)
    stream = np.frombuffer(b"".join(stream_of(rng, 800)) + V3, np.uint8).copy()
    hit = rng.random(len(stream)) < 0.01
    stream[hit] = rng.integers(0, 256, int(hit.sum()))
    capture, frames = assert_same_as_framer(stream.tobytes())
    assert capture.stats.bad_checksums > 100 and len(frames) > 100


def test_a_valid_frame_inside_another_valid_frame():
    """Float fields are free bytes: a whole frame can sit inside another; stream order decides."""
    rng = np.random.default_rng(2)
    inner = random_frame(rng, version=2, blocks=["ins_user_status"])
    outer = bytearray(random_frame(rng, version=3, blocks=["attitude_heading", "attitude_heading_deviation",
                                                            "realtime_heave_surge_sway"]))
    outer[25:25 + len(inner)] = inner
    outer[-4:] = (sum(outer[:-4]) & 0xFFFFFFFF).to_bytes(4, "big")
    outer = bytes(outer)
    _, frames = assert_same_as_framer(outer + inner)
    assert [f.raw for f in frames] == [outer, inner]
    broken = outer[:-1] + bytes([outer[-1] ^ 1])  # outer fails: the inner frame is found
    _, frames = assert_same_as_framer(broken + inner)
    assert [f.raw for f in frames] == [inner, inner]


def test_empty_and_tiny_inputs():
    for data in (b"", b"I", b"IX", b"IX\x03", bytes(100)):
        capture, frames = assert_same_as_framer(data)
        assert len(capture) == 0


@settings(max_examples=80, deadline=None)
@given(stream=damaged_streams(), garbage=st.binary(max_size=64))
def test_random_damage_identical_to_framer(stream, garbage):
    assert_same_as_framer(garbage + stream)


def test_large_capture_is_fast_enough():
    rng = np.random.default_rng(3)
    data = b"".join(stream_of(rng, 200)) * 100  # 20 000 frames
    import time
    t0 = time.perf_counter()
    capture = decode_capture(data)
    assert len(capture) == 20_000
    assert time.perf_counter() - t0 < 10.0
    np.testing.assert_array_equal(capture.fields["counter"][:200], np.arange(200))


def test_has_unknown_block_raises():
    capture = decode_capture(V5)
    with pytest.raises(KeyError):
        capture.has("no_such_block")
