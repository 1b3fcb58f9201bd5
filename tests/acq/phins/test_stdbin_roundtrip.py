"""encode → decode round trips for every block of every Std Bin version (hypothesis), and codec errors."""

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acq.errors import ProtocolError
from acq.phins.stdbin_codec import checksum, decode, encode, encode_message, encode_raw
from acq.phins.stdbin_table import BLOCKS_BY_NAME, HEADERS, VERSIONS, field_docs, layout, layout_for_blocks

ALL_BLOCKS = sorted(BLOCKS_BY_NAME)
LON_FIELDS = {f"{b.name}.{s.sources[0]}" for b in BLOCKS_BY_NAME.values() for s in b.si if s.kind == "lon"}


def native(field, full_range: bool):
    """Values a field can carry. ``full_range`` False keeps longitudes in PHINS' 0–360° range."""
    if field.kind == "bytes":
        return st.binary(min_size=field.size, max_size=field.size)
    if field.code == "F4":
        return st.floats(width=32, allow_nan=False)
    if field.code == "F8":
        return st.floats(allow_nan=False)
    if field.code == "I4":
        return st.integers(-(2 ** 31), 2 ** 31 - 1)
    return st.integers(0, 2 ** (8 * field.size) - 1)


@st.composite
def raw_frames(draw, blocks=None, version=None, full_range=True):
    """A raw dict (keys as Message.raw) for a random layout, or for ``blocks``/``version``."""
    if blocks is None:
        blocks = draw(st.sets(st.sampled_from(ALL_BLOCKS), min_size=1, max_size=8))
    low = max(BLOCKS_BY_NAME[b].min_version for b in blocks)
    version = version or draw(st.sampled_from([v for v in VERSIONS if v >= low]))
    lay = layout_for_blocks(version, blocks)
    raw = {"header.protocol_version": version, "header.navigation_bitmask": lay.nav_mask,
           "header.external_data_bitmask": lay.external_mask,
           "header.validity_time_100us": draw(st.integers(0, 2 ** 32 - 1)),
           "header.counter": draw(st.integers(0, 2 ** 32 - 1))}
    if version >= 3:
        raw["header.extended_navigation_bitmask"] = lay.ext_mask
    for name, field, _ in lay.raw_fields:
        if name.startswith("header."):
            continue
        if name in LON_FIELDS and not full_range:
            raw[name] = draw(st.floats(0.0, 360.0, exclude_max=True))
        else:
            raw[name] = draw(native(field, full_range))
    return raw


def same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (a == b and math.copysign(1, a) == math.copysign(1, b)) or (a != a and b != b)
    if isinstance(a, tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return a == b and type(a) is type(b)


@pytest.mark.parametrize("version, block", [(v, b) for v in VERSIONS for b in ALL_BLOCKS
                                            if BLOCKS_BY_NAME[b].min_version <= v])
@settings(max_examples=6, deadline=None)
@given(data=st.data())
def test_every_block_of_every_version_round_trips_raw_and_si(version, block, data):
    """raw → bytes → Message: raw identical; Message (SI fields) → the same bytes."""
    raw = data.draw(raw_frames(blocks=[block], version=version, full_range=False))
    frame = encode_raw(raw)
    message = decode(frame)
    lay = layout_for_blocks(raw["header.protocol_version"], [block])
    assert len(frame) == message.telegram_size == lay.size
    for name, value in raw.items():
        assert same(message.raw[name], value), name
    assert encode_message(message) == frame
    assert encode(message.fields, [block], version=message.version) == frame


@pytest.mark.parametrize("version", VERSIONS)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_random_layouts_round_trip_bit_exact(version, data):
    """Any mix of blocks, any raw values (longitudes too: the raw path keeps them)."""
    usable = [b for b in ALL_BLOCKS if BLOCKS_BY_NAME[b].min_version <= version]
    blocks = data.draw(st.sets(st.sampled_from(usable), min_size=1, max_size=10))
    raw = data.draw(raw_frames(blocks=blocks, version=version))
    frame = encode_raw(raw)
    message = decode(frame)
    assert encode_raw(message.raw) == frame
    assert all(same(message.raw[k], v) for k, v in raw.items())
    assert message.raw["checksum"] == checksum(frame[:-4]) == int.from_bytes(frame[-4:], "big")
    assert frame[:3] == b"IX" + bytes([version])


@settings(max_examples=60, deadline=None)
@given(frame=raw_frames(full_range=False).map(encode_raw))
def test_si_conversions_invert_exactly(frame):
    assert encode_message(decode(frame)) == frame


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_si_fields_survive_float32_quantisation(data):
    """Arbitrary SI values → frame → decode: equal to float32 precision, then stable."""
    blocks = ["attitude_heading", "rotation_rate_vessel_frame", "speed_geographic_frame", "position",
              "attitude_quaternion", "raw_acceleration_vessel_frame", "system_date", "ins_user_status"]
    f = st.floats(-100.0, 100.0, allow_nan=False)
    vec = st.tuples(f, f, f)
    fields = {"validity_time_s": data.draw(st.floats(0, 86399.9999)), "counter": data.draw(st.integers(0, 9)),
              "heading_rad": data.draw(st.floats(0, 6.28)), "roll_rad": data.draw(st.floats(-3.1, 3.1)),
              "pitch_rad": data.draw(st.floats(-1.5, 1.5)), "rates_b_radps": data.draw(vec),
              "vel_ned_mps": data.draw(vec), "lat_deg": data.draw(st.floats(-90, 90)),
              "lon_deg": data.draw(st.floats(-179.9, 180)), "altitude_ref": 0, "altitude_m": data.draw(f),
              "q_b_to_w": data.draw(st.tuples(f, f, f, f)), "accel_b_mps2": data.draw(vec),
              "date_day": 28, "date_month": 2, "date_year": 2024, "ins_user_status": 1 << 29}
    version = data.draw(st.sampled_from(VERSIONS))
    message = decode(encode(fields, blocks, version=version))
    for name, value in fields.items():
        got = message.fields[name]
        if name == "validity_time_s":
            assert got == pytest.approx(value, abs=5.1e-5)
        elif name == "lon_deg":  # sent as 0–360° east: −1e-33° wraps to 360° − 1e-33° = 360.0 → 0°
            assert got == pytest.approx(value, rel=1e-7, abs=1e-12)
        elif isinstance(value, tuple):
            assert got == pytest.approx(value, rel=1e-7, abs=1e-37)
        else:
            assert got == pytest.approx(value, rel=1e-7, abs=1e-37)
    assert message.ins_user_flags == ("NAVIGATION",)
    assert message.depth_m == -message.altitude_m
    assert encode_message(message) == encode(message.fields, blocks, version=version)


def test_headers_and_sizes_follow_phins_md():
    assert {v: h.size for v, h in HEADERS.items()} == {2: 21, 3: 25, 4: 27, 5: 27}
    sizes = [12, 12, 16, 8, 12, 12, 12, 21, 16, 12, 12, 8, 8, 4, 8, 16, 12, 4, 4, 12, 4, 12, 12, 12, 8, 12,
             16, 12, 12, 12, 12]
    assert [BLOCKS_BY_NAME[b].size for b in sorted(ALL_BLOCKS, key=lambda n: (BLOCKS_BY_NAME[n].group,
                                                                              BLOCKS_BY_NAME[n].bit))
            if BLOCKS_BY_NAME[b].group == "nav"] == sizes
    external = {0: 5, 1: 46, 2: 46, 3: 46, 4: 13, 5: 13, 6: 49, 7: 49, 8: 49, 9: 12, 10: 37, 11: 33, 12: 8,
                13: 8, 14: 41, 15: 41, 16: 41, 17: 41, 18: 9, 19: 9, 20: 9, 21: 37, 22: 33, 24: 16, 25: 17,
                26: 17, 27: 12}
    assert {b.bit: b.size for b in BLOCKS_BY_NAME.values() if b.group == "external"} == external
    assert [b.size for b in sorted((b for b in BLOCKS_BY_NAME.values() if b.group == "ext"),
                                   key=lambda b: b.bit)] == [12, 12, 12, 12, 12, 21, 16]
    assert layout(3, 0x7FE3FFFF, 7, 0x5ED7).size == 729  # the V3 log (phins.md §2.5)
    assert layout(5, 0x7FE3FFFF, 7, 0).navigation_size == 361


def test_every_raw_field_feeds_exactly_one_si_field_and_names_are_unique():
    for block in BLOCKS_BY_NAME.values():
        used = [src for s in block.si if not s.derived for src in s.sources]
        assert sorted(used) == sorted(f.name for f in block.fields), block.name
    names = [row[0].split(" ")[0] for row in field_docs()]
    assert len(names) == len(set(names))


def test_minimal_frame_layout_by_hand():
    """A v2 frame with only attitude, built with struct from phins.md §2.1, decodes as expected."""
    body = struct.pack(">2sBIIHII", b"IX", 2, 1, 0, 21 + 12 + 4, 1234, 7)
    body += struct.pack(">fff", 90.0, 10.0, -5.0)
    frame = body + struct.pack(">I", sum(body))
    m = decode(frame)
    assert m.version == 2 and m.counter == 7 and m.validity_time_s == pytest.approx(0.1234)
    assert m.heading_rad == pytest.approx(math.pi / 2) and m.roll_rad == pytest.approx(math.radians(10))
    assert m.pitch_rad == pytest.approx(math.radians(5))  # bow-down 5° sent as −5 → bow-up +5°
    assert "ext_nav_mask" not in m.fields


@pytest.mark.parametrize("mutate, message", [
    (lambda f: b"XI" + f[2:], "must start with 'IX'"),
    (lambda f: f[:2] + b"\x07" + f[3:], "unknown protocol version 7"),
    (lambda f: f[:10], "truncated v2 header"),
    (lambda f: f[:-1], "frame is 36 bytes"),
    (lambda f: f[:-1] + bytes([f[-1] ^ 1]), "bad checksum"),
    (lambda f: f + b"\0", "frame is 38 bytes"),
])
def test_decode_names_the_fault(mutate, message):
    body = struct.pack(">2sBIIHII", b"IX", 2, 1, 0, 37, 0, 0) + bytes(12)
    frame = body + struct.pack(">I", sum(body))
    decode(frame)
    with pytest.raises(ProtocolError, match=message):
        decode(mutate(frame))


def test_decode_rejects_unknown_mask_bits_and_size_mismatch():
    body = struct.pack(">2sBIIHII", b"IX", 2, 1 << 31, 0, 25, 0, 0)
    with pytest.raises(ProtocolError, match="unknown bits 0x80000000"):
        decode(body + struct.pack(">I", sum(body)))
    body = struct.pack(">2sBIIHII", b"IX", 2, 1, 0, 40, 0, 0) + bytes(15)
    with pytest.raises(ProtocolError, match="telegram size field says 40 bytes, the bitmasks imply 37"):
        decode(body + struct.pack(">I", sum(body)))


def test_encode_names_missing_and_bad_fields():
    fields = {"validity_time_s": 1.0, "counter": 1, "heading_rad": 0.0, "roll_rad": 0.0}
    with pytest.raises(ProtocolError, match="attitude_heading needs field 'pitch_rad'"):
        encode(fields, ["attitude_heading"])
    with pytest.raises(ProtocolError, match="unknown Std Bin block 'nope'"):
        encode(fields, ["nope"])
    with pytest.raises(ProtocolError, match="needs protocol version ≥ 3"):
        encode(fields, ["raw_rotation_rate_vessel_frame"], version=2)
    with pytest.raises(ProtocolError, match=r"'ins_user_status.status' \(U4\) out of range"):
        encode({"validity_time_s": 0.0, "counter": 0, "ins_user_status": 2 ** 32}, ["ins_user_status"])
    with pytest.raises(ProtocolError, match="'header.counter'.*out of range"):
        encode({"validity_time_s": 0.0, "counter": -1, "ins_user_status": 0}, ["ins_user_status"])
    with pytest.raises(ProtocolError, match="'rates_b_radps' needs 3 components"):
        encode({"validity_time_s": 0.0, "counter": 0, "rates_b_radps": (1.0, 2.0)},
               ["rotation_rate_vessel_frame"])
    with pytest.raises(ProtocolError, match="cannot take 'x'"):
        encode({"validity_time_s": 0.0, "counter": 0, "ins_user_status": "x"}, ["ins_user_status"])
