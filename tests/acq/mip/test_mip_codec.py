"""MIP codec: the real static capture, reference command bytes, encode→decode round trips."""

import json
import struct

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from acq.errors import ProtocolError
from acq.message import Message
from acq.mip import codec
from acq.mip.table import FIELDS, G_MPS2, IMU_SET, MESSAGES
from tests.paths import TEST_DATA

DATA = TEST_DATA / "mip"
CAPTURE = (DATA / "mip_static.bin").read_bytes()
EXPECTED = json.loads((DATA / "mip_static.json").read_text())


def reference_fletcher(data: bytes) -> int:
    """gx3.md §2.1, written out independently of the codec."""
    a = b = 0
    for byte in data:
        a = (a + byte) % 256
        b = (b + a) % 256
    return a << 8 | b


# -- the real capture (tests/data/mip/README.md) -----------------------------------------------
@pytest.mark.parametrize("expected", EXPECTED["first_5_packets"], ids=lambda e: f"packet{e['index']}")
def test_first_packets_decode_to_the_published_values(expected):
    raw = CAPTURE[expected["offset"]:expected["offset"] + expected["length"]]
    assert int.from_bytes(raw[-2:], "big") == expected["checksum"] == reference_fletcher(raw[:-2])
    msg = codec.decode(raw)
    assert (msg.protocol, msg.type) == ("mip", "imu")
    e, a, g = expected["euler_angles"], expected["scaled_accel"], expected["scaled_gyro"]
    # floats in the JSON are the exact decimal values of the float32s: compare exactly
    assert (msg.roll_rad, msg.pitch_rad, msg.yaw_rad) == (e["roll_rad"], e["pitch_rad"], e["yaw_rad"])
    assert msg.raw["accel_g"].tolist() == [a["x_g"], a["y_g"], a["z_g"]]
    assert msg.gyro_radps.tolist() == [g["x_rad_s"], g["y_rad_s"], g["z_rad_s"]]
    # SI at the decoder boundary: g × 9.80665
    np.testing.assert_array_equal(msg.accel_mps2, np.array([a["x_g"], a["y_g"], a["z_g"]]) * 9.80665)
    assert list(msg.fields) == ["roll_rad", "pitch_rad", "yaw_rad", "accel_mps2", "gyro_radps"]
    assert codec.encode(msg) == raw


def test_static_accel_is_about_minus_one_g_on_z():
    msg = codec.decode(CAPTURE[:48])
    np.testing.assert_allclose(msg.accel_mps2, [-0.010 * G_MPS2, -0.001 * G_MPS2, -0.998 * G_MPS2], atol=0.01)


@pytest.mark.parametrize("ack", EXPECTED["ack_packets"], ids=lambda a: f"ack@{a['offset']}")
def test_ack_packets(ack):
    raw = CAPTURE[ack["offset"]:ack["offset"] + 10]
    assert raw.hex() == ack["bytes_hex"]
    msg = codec.decode(raw)
    assert msg == Message("mip", "ack", {"descriptor_set": 0x0C, "command": 0x11, "error_code": 0},
                          {"command": 0x11, "error_code": 0})
    assert codec.encode(msg) == raw


# -- reference bytes (gx3.md §1.7, §2.1) -------------------------------------------------------------
@pytest.mark.parametrize("hexbytes, mtype, fields", [
    ("75 65 01 02 02 01 E0 C6", "ping", {}),
    ("75 65 01 02 02 02 E1 C7", "idle", {}),
    ("75 65 01 02 02 03 E2 C8", "get_device_info", {}),
    ("75 65 0C 05 05 11 01 01 01 04 1A", "stream_enable", {"function": 1, "device": 1, "enable": 1}),
    ("75 65 0C 05 05 11 01 01 00 03 19", "stream_enable", {"function": 1, "device": 1, "enable": 0}),
    ("75 65 01 04 04 F1 01 00 D5 6A", "ack", {"descriptor_set": 1, "command": 1, "error_code": 0}),
    ("75 65 0C 04 04 F1 11 00 F0 CC", "ack", {"descriptor_set": 0x0C, "command": 0x11, "error_code": 0}),
])
def test_reference_packets_both_ways(hexbytes, mtype, fields):
    raw = bytes.fromhex(hexbytes)
    assert codec.encode(Message("mip", mtype, fields)) == raw
    msg = codec.decode(raw)
    assert msg.type == mtype and dict(msg.fields) == fields


def test_fletcher_matches_reference_examples():
    for hexbytes in ("75 65 7F 04 04 10 01 02 74 BD", "75 65 0C 07 07 40 01 00 01 C2 00 F8 DA"):
        raw = bytes.fromhex(hexbytes)
        sent = int.from_bytes(raw[-2:], "big")
        assert codec.fletcher(raw, 0, len(raw) - 2) == sent == reference_fletcher(raw[:-2])


def test_unknown_fields_are_kept_raw_and_written_back():
    """An unknown 0x80 field (0x20), a second accel field and a UART-baud command stay raw."""
    accel = struct.pack(">BB3f", 14, 0x04, 0.0, 0.0, -1.0)
    extra = bytes((6, 0x20, 1, 2, 3, 4))
    raw = codec.packet(IMU_SET, accel + extra + accel)
    msg = codec.decode(raw)
    assert msg.type == "imu" and list(msg.fields) == ["accel_mps2"]
    assert msg.raw["unknown_fields"] == ((0x20, bytes((1, 2, 3, 4))), (0x04, accel[2:]))
    assert codec.decode(codec.encode(msg)) == msg
    baud = bytes.fromhex("75 65 0C 07 07 40 01 00 01 C2 00 F8 DA")
    msg = codec.decode(baud)
    assert msg.type == "unknown" and msg.raw["unknown_fields"] == ((0x40, bytes.fromhex("01 00 01 C2 00")),)
    assert codec.encode(msg) == baud


def test_wrong_length_known_field_is_unknown_not_an_error():
    short_accel = bytes((10, 0x04)) + bytes(8)
    msg = codec.decode(codec.packet(IMU_SET, short_accel))
    assert dict(msg.fields) == {} and msg.raw["unknown_fields"] == ((0x04, bytes(8)),)


def test_reply_with_device_info():
    info = codec.build("device_info", command=3, firmware_version="2.0.06", model_name="3DM-GX3-25",
                       model_number="6223", serial_number="6223.38168", lot_number="x", device_options="5g")
    raw = codec.encode(info)
    assert raw[2] == 0x01 and raw[4:8] == bytes((4, 0xF1, 3, 0)) and raw[8:10] == bytes((84, 0x81))
    assert raw[10:12] == (2006).to_bytes(2, "big")
    assert raw[12:28] == b"      3DM-GX3-25"
    assert info.model_name == "3DM-GX3-25" and info.firmware_version == "2.0.06"


def test_decoded_arrays_are_read_only():
    msg = codec.decode(CAPTURE[:48])
    with pytest.raises(ValueError):
        msg.accel_mps2[0] = 1.0
    with pytest.raises(ValueError):
        msg.raw["accel_g"][0] = 1.0


@pytest.mark.parametrize("raw, words", [
    (b"\x75\x65\x80", "shorter"),
    (b"\x75\x66\x80\x00\x00\x00", "not 75 65"),
    (b"\x75\x65\x80\x04\x00\x00", "length byte"),
    (b"\x75\x65\x80\x00\x12\x34", "checksum"),
    (codec.packet(0x80, b"\x03\x04\x00")[:-2] + b"\x00\x00", "checksum"),
])
def test_decode_errors_name_the_problem(raw, words):
    with pytest.raises(ProtocolError, match=words):
        codec.decode(raw)


def test_fields_that_do_not_tile_are_an_error():
    body = b"\x75\x65\x80\x03\x05\x04\x00"
    with pytest.raises(ProtocolError, match="tile"):
        codec.decode(body + codec.fletcher(body).to_bytes(2, "big"))


def test_encode_errors_name_the_field():
    with pytest.raises(ProtocolError, match="error_code"):
        codec.encode(Message("mip", "ack", {"descriptor_set": 1, "command": 1, "error_code": 300}))
    with pytest.raises(ProtocolError, match="accel_mps2"):
        codec.encode(Message("mip", "imu", {"accel_mps2": [1.0, 2.0]}))
    with pytest.raises(ProtocolError, match="no field 'speed'"):
        codec.encode(Message("mip", "imu", {"speed": 1.0}))
    with pytest.raises(ProtocolError, match="unknown MIP message type"):
        codec.encode(Message("mip", "bogus", {}))
    with pytest.raises(ProtocolError, match="16 characters"):
        codec.build("device_info", model_name="x" * 17)


# -- round trips for every message type ---------------------------------------------------------------
f32 = st.floats(width=32, allow_nan=False)
u8, u16, u32 = (st.integers(0, 2 ** b - 1) for b in (8, 16, 32))
text = st.text(st.characters(min_codepoint=0x21, max_codepoint=0x7E), max_size=16)
rates = st.lists(st.tuples(u8, u16), max_size=80).map(tuple)


def vector(n, scale=1.0):
    return st.lists(f32, min_size=n, max_size=n).map(lambda v: np.array(v, dtype=np.float64) * scale)


IMU_VALUES = {
    0x04: st.fixed_dictionaries({"accel_mps2": vector(3, G_MPS2)}),
    0x05: st.fixed_dictionaries({"gyro_radps": vector(3)}),
    0x06: st.fixed_dictionaries({"mag_gauss": vector(3)}),
    0x07: st.fixed_dictionaries({"delta_theta_rad": vector(3)}),
    0x08: st.fixed_dictionaries({"delta_velocity_mps": vector(3, G_MPS2)}),
    0x09: st.fixed_dictionaries({"orientation_matrix": vector(9).map(lambda v: v.reshape(3, 3))}),
    0x0A: st.fixed_dictionaries({"q": vector(4)}),
    0x0C: st.fixed_dictionaries({"roll_rad": f32, "pitch_rad": f32, "yaw_rad": f32}),
    0x0E: st.fixed_dictionaries({"ticks": u32}),
    0x12: st.fixed_dictionaries({"gps_tow_s": st.floats(allow_nan=False), "gps_week": u16,
                                 "gps_time_flags": u16}),
}
assert set(IMU_VALUES) == {d for s, d in FIELDS if s == IMU_SET}


@st.composite
def imu_fields(draw):
    descs = draw(st.permutations(sorted(IMU_VALUES)))[:draw(st.integers(1, len(IMU_VALUES)))]
    fields = {}
    for d in descs:
        fields.update(draw(IMU_VALUES[d]))
    return fields


ACKED = {"command": u8, "error_code": u8}
STRATEGIES = {
    "imu": imu_fields(),
    "ping": st.just({}), "idle": st.just({}), "resume": st.just({}), "get_device_info": st.just({}),
    "device_reset": st.just({}), "get_imu_base_rate": st.just({}),
    "imu_message_format": st.one_of(
        st.fixed_dictionaries({"function": st.just(1), "descriptors": rates}),
        st.fixed_dictionaries({"function": st.integers(2, 255)})),
    "stream_enable": st.one_of(
        st.fixed_dictionaries({"function": st.just(1), "device": u8, "enable": u8}),
        st.fixed_dictionaries({"function": st.integers(2, 255), "device": u8})),
    "ack": st.fixed_dictionaries({"descriptor_set": st.integers(1, 0x7F), "command": u8, "error_code": u8}),
    "device_info": st.fixed_dictionaries({
        "command": u8, "error_code": u8,
        "firmware_version": u16.map(lambda n: f"{n // 1000}.{n // 100 % 10}.{n % 100:02d}"),
        "model_name": text, "model_number": text, "serial_number": text, "lot_number": text,
        "device_options": text}),
    "imu_base_rate": st.fixed_dictionaries({**ACKED, "imu_base_rate_hz": u16}),
    "imu_message_format_reply": st.fixed_dictionaries({**ACKED, "descriptors": rates}),
    "stream_enable_reply": st.fixed_dictionaries({**ACKED, "device": u8, "enable": u8}),
}


def test_every_message_type_has_a_round_trip_strategy():
    assert set(STRATEGIES) | {"unknown"} == set(MESSAGES)


def assert_same_fields(decoded: dict, given_fields: dict) -> None:
    for name, value in given_fields.items():
        np.testing.assert_array_equal(decoded[name], value, err_msg=name)


@pytest.mark.parametrize("mtype", sorted(STRATEGIES))
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_encode_decode_round_trip(mtype, data):
    fields = data.draw(STRATEGIES[mtype])
    raw = codec.encode(Message("mip", mtype, fields))
    assert raw[:2] == b"\x75\x65" and len(raw) == raw[3] + 6
    assert int.from_bytes(raw[-2:], "big") == reference_fletcher(raw[:-2])
    msg = codec.decode(raw)
    assert msg.type == mtype
    assert_same_fields(dict(msg.fields), fields)
    assert codec.encode(msg) == raw
    assert codec.decode(codec.encode(msg)) == msg


@settings(max_examples=60, deadline=None)
@given(descriptor_set=st.integers(1, 0xEF), fields=st.lists(
    st.tuples(st.integers(0, 255), st.binary(max_size=20)), max_size=8))
def test_any_tiling_packet_round_trips(descriptor_set, fields):
    """Random fields in any set: known ones decode, the rest stay raw; nothing is lost."""
    payload = b"".join(bytes((len(d) + 2, desc)) + d for desc, d in fields)
    assume(len(payload) <= 255)
    msg = codec.decode(codec.packet(descriptor_set, payload))
    assert codec.decode(codec.encode(msg)) == msg
    assert len(codec.encode(msg)) == len(payload) + 6


def test_nan_survives_as_nan():
    raw = codec.packet(IMU_SET, struct.pack(">BB3f", 14, 0x05, float("nan"), 1.0, float("-inf")))
    msg = codec.decode(raw)
    assert np.isnan(msg.gyro_radps[0]) and msg.gyro_radps[2] == -np.inf
    assert codec.decode(codec.encode(msg)) == msg
