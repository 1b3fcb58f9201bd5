"""GX3 single-byte codec: the real 0xCC frame, command bytes from public drivers, round trips."""

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acq.errors import ProtocolError
from acq.gx3 import codec
from acq.gx3.table import COMMAND_BY_NAME, COMMANDS, REPLIES, REPLY_BY_NAME

# A 0xCC frame read from a 3DM-GX3-25 on Linux: LORD-MicroStrain/MSCL issue #84, comment by
# vibhoraggarwal, 2019-07-22 (decimal bytes; hex and decoded values in reference/gx3.md §5.1).
REAL_CC = bytes.fromhex(
    "cc3bb2a2813bf2fa6a3f7fc55a3b6e9118baca5ab73b745d543ea40610bf0b15"
    "6fbea364ac3efbee50bf5edbe4bbce316fbf5ed66cbefbd5f7bc9d0ff03c5ebf"
    "c23c744ea0bf7ff2a8014c2e6d2879")


def ck(body: bytes) -> bytes:
    """The checksum rule of gx3.md §1.1, written out independently: 16-bit sum, MSB first."""
    return struct.pack(">H", sum(body) % 65536)


# --------------------------------------------------------------------------------------------
# The real frame (gx3.md §5.1) at the printed precision
def test_real_cc_frame_decodes_to_published_values():
    assert len(REAL_CC) == 79 and sum(REAL_CC[:77]) % 65536 == 0x2879
    m = codec.decode(REAL_CC)
    assert (m.protocol, m.type, m.raw["header"]) == ("gx3", "accel_rate_mag_orient", 0xCC)
    np.testing.assert_allclose(m.raw["accel"], [0.00545, 0.00742, 0.99911], atol=5e-6)
    np.testing.assert_allclose(m.raw["gyro"], [0.00364, -0.00154, 0.00373], atol=5e-6)
    np.testing.assert_allclose(m.raw["mag"], [0.3204, -0.5433, -0.3191], atol=5e-5)
    np.testing.assert_allclose(m.raw["M"], [[0.4921, -0.8705, -0.0063],
                                            [-0.8705, -0.4919, -0.0192],
                                            [0.0136, 0.0149, -0.9998]], atol=5e-5)
    assert m.raw["timer"] == m.ticks == 21_769_837
    assert m.device_time_s == pytest.approx(348.317, abs=5e-4)
    np.testing.assert_allclose(m.accel_mps2, np.array([0.00545, 0.00742, 0.99911]) * 9.80665, atol=5e-5)
    np.testing.assert_array_equal(m.gyro_radps, m.raw["gyro"])
    np.testing.assert_array_equal(m.mag_gauss, m.raw["mag"])
    assert m.orientation_matrix.shape == (3, 3)


def test_real_frame_matrix_maps_ned_to_instrument():
    """At rest the accelerometer measures −g: v_μ = M·v_NED with v_NED = (0, 0, −1) g (§1.2)."""
    m = codec.decode(REAL_CC)
    M = m.orientation_matrix
    np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-4)
    np.testing.assert_allclose(M @ [0.0, 0.0, -1.0], m.raw["accel"], atol=0.02)
    assert np.linalg.norm(M.T @ [0.0, 0.0, -1.0] - m.raw["accel"]) > 0.02  # the transpose does not


def test_real_frame_reencodes_exactly():
    assert codec.encode(codec.decode(REAL_CC)) == REAL_CC


def test_little_endian_floats_decode_to_the_same_values():
    """Flag 0x0010: every float's 4 bytes reversed; header, timer and checksum unchanged."""
    le = bytearray(REAL_CC)
    for off in range(1, 73, 4):
        le[off:off + 4] = REAL_CC[off:off + 4][::-1]
    le[77:79] = ck(bytes(le[:77]))
    big, little = codec.decode(REAL_CC), codec.decode(bytes(le), little_endian=True)
    assert little.fields.keys() == big.fields.keys()
    for key in big.fields:
        np.testing.assert_array_equal(little.fields[key], big.fields[key])
    assert codec.encode(little, little_endian=True) == bytes(le)


def test_messages_are_immutable():
    m = codec.decode(REAL_CC)
    with pytest.raises(AttributeError):
        m.type = "x"
    with pytest.raises(ValueError):
        m.accel_mps2[0] = 1.0


# --------------------------------------------------------------------------------------------
# Table against gx3.md §1.2/§1.3
EXPECTED_REPLY_LENGTHS = {0xC1: 31, 0xC2: 31, 0xC3: 31, 0xC5: 43, 0xC6: 43, 0xC7: 19, 0xC8: 67, 0xCB: 43,
                          0xCC: 79, 0xCD: 19, 0xCE: 19, 0xCF: 31, 0xD1: 15, 0xD2: 43, 0xD3: 43, 0xDF: 23,
                          0xC4: 8, 0xD4: 4, 0xD5: 4, 0xD6: 4, 0xD7: 7, 0xD9: 10, 0xDB: 19, 0xE9: 7, 0xEA: 20}
TIMER_OFFSETS = {0xC1: 25, 0xC2: 25, 0xC3: 25, 0xC5: 37, 0xC6: 37, 0xC7: 13, 0xC8: 61, 0xCB: 37, 0xCC: 73,
                 0xCD: 13, 0xCE: 13, 0xCF: 25, 0xD1: 9, 0xD2: 37, 0xD3: 37, 0xDF: 17}


def test_reply_lengths_and_timer_offsets_match_reference():
    assert {h: r.length for h, r in REPLIES.items()} == EXPECTED_REPLY_LENGTHS
    for h, off in TIMER_OFFSETS.items():
        frame = codec.encode(REPLIES[h].name, timer=0x01020304)
        assert frame[off:off + 4] == b"\x01\x02\x03\x04", hex(h)


def test_command_bytes_match_public_drivers():
    assert codec.stop() == bytes.fromhex("FA75B4")
    assert codec.set_continuous(0xCC) == bytes.fromhex("C4C129CC")
    assert codec.set_continuous(0) == bytes.fromhex("C4C12900")
    assert codec.set_mode(2) == bytes.fromhex("D4A34702")
    assert codec.set_mode_preset(2) == bytes.fromhex("D5BA8902")
    assert codec.set_continuous_preset(0xCC) == bytes.fromhex("D6C66BCC")
    assert codec.set_timer(0) == bytes.fromhex("D7C12901" "00000000")  # NM: restart at 0
    assert codec.sampling_settings() == bytes.fromhex("DBA8B900") + bytes(16)  # MS-C ReadDataRate
    assert codec.capture_gyro_bias(10_000) == bytes.fromhex("CDC1292710")  # WG, PPZ
    assert codec.firmware() == b"\xe9"
    assert codec.device_id(2) == b"\xea\x02"
    assert codec.reset() == bytes.fromhex("FE9E3A")
    assert codec.poll(0xC2) == b"\xc2"
    assert codec.set_comm(460800) == bytes.fromhex("D9C35501" "01" "00070800" "02" "00")


def test_sampling_settings_change_layout():
    """PPZ start-up: decimation 2 (500 Hz), flags 0x0003, filter windows 2/30, save to NV."""
    cmd = codec.sampling_settings(2, decimation=2, flags=0x0003, filter_window=2, mag_window=30,
                                  up_comp_s=10, north_comp_s=10)
    assert len(cmd) == 20
    assert cmd[:14] == bytes.fromhex("DBA8B902" "0002" "0003" "02" "1E" "000A" "000A")
    assert cmd[14:] == bytes(6)


# --------------------------------------------------------------------------------------------
# Control replies from hand-built bytes
def test_continuous_echo():
    body = bytes.fromhex("C4CC") + struct.pack(">I", 12_500)
    m = codec.decode(body + ck(body))
    assert (m.type, m.data_command, m.ticks, m.device_time_s) == ("continuous_mode", 0xCC, 12_500, 0.2)


def test_timer_reply():
    body = b"\xd7" + struct.pack(">I", 62_500 * 3)
    m = codec.decode(body + ck(body))
    assert (m.type, m.ticks, m.device_time_s) == ("timer", 187_500, 3.0)


def test_firmware_reply():
    body = b"\xe9" + struct.pack(">I", 1127)
    m = codec.decode(body + ck(body))
    assert (m.version, m.firmware) == (1127, "1.1.27")


def test_device_id_reply_strips_left_padding():
    body = b"\xea\x02" + b"      3DM-GX3-25"
    m = codec.decode(body + ck(body))
    assert (m.selector, m.kind, m.text) == (2, "model_name", "3DM-GX3-25")
    assert m.raw["text"] == "      3DM-GX3-25"


def test_sampling_settings_reply_gives_rate():
    body = bytes.fromhex("DB" "000A" "0013" "0F" "11" "000A" "000A" "01") + bytes(5)
    m = codec.decode(body + ck(body))
    assert (m.decimation, m.rate_hz, m.flags, m.filter_window, m.mag_window) == (10, 100.0, 0x13, 15, 17)
    assert m.little_endian is True and m.mag_power == 1


def test_mode_replies():
    m = codec.decode(b"\xd4\x02" + ck(b"\xd4\x02"))
    assert (m.type, m.mode, m.mode_name) == ("mode", 2, "continuous")
    p = codec.decode(b"\xd6\xcc" + ck(b"\xd6\xcc"))
    assert (p.type, p.data_command) == ("continuous_preset", 0xCC)


# --------------------------------------------------------------------------------------------
# Errors name the problem
def test_decode_errors():
    with pytest.raises(ProtocolError, match="checksum 0x2878 sent, 0x2879 computed"):
        codec.decode(REAL_CC[:-1] + b"\x78")
    with pytest.raises(ProtocolError, match="78 bytes, expected 79"):
        codec.decode(REAL_CC[:-1])
    with pytest.raises(ProtocolError, match="unknown reply header 0x00"):
        codec.decode(b"\x00\x01\x02")
    with pytest.raises(ProtocolError, match="empty"):
        codec.decode(b"")


def test_encode_errors():
    with pytest.raises(ProtocolError, match="unknown field.*speed"):
        codec.encode("accel_rate", speed=1)
    with pytest.raises(ProtocolError, match="accel needs shape"):
        codec.encode("accel_rate", accel=[1.0, 2.0])
    with pytest.raises(ProtocolError, match="not a u8"):
        codec.encode("set_mode", mode=300)
    with pytest.raises(ProtocolError, match="does not fit a float32"):
        codec.encode("mag", mag=[1e39, 0, 0])
    with pytest.raises(ProtocolError, match="longer than 16"):
        codec.encode("device_id", text="x" * 17)
    with pytest.raises(ProtocolError, match="give ticks instead"):
        codec.encode("accel_rate", device_time_s=1.0)
    with pytest.raises(ProtocolError, match="unknown message type"):
        codec.encode("warp_drive")
    with pytest.raises(ProtocolError, match="not a data command"):
        codec.set_continuous(0x42)
    with pytest.raises(ProtocolError, match="filter_window must be 1–32"):
        codec.sampling_settings(1, filter_window=0)
    with pytest.raises(ProtocolError, match="mode must be"):
        codec.set_mode(9)


def test_decode_command_checks_confirm_bytes():
    assert codec.decode_command(codec.set_continuous(0xC2)).data_command == 0xC2
    with pytest.raises(ProtocolError, match="confirm bytes c1 28"):
        codec.decode_command(bytes.fromhex("C4C128CC"))
    with pytest.raises(ProtocolError, match="unknown command byte 0x01"):
        codec.decode_command(b"\x01")


def test_plausibility_rejects_impossible_control_replies():
    for body in (b"\xd4\x09", b"\xc4\x42" + bytes(4), b"\xea\x02" + b"\x00" * 16, b"\xea\x07" + b" " * 16):
        assert not codec.plausible(body + ck(body)), body
    assert codec.plausible(REAL_CC)


# --------------------------------------------------------------------------------------------
# Property tests: build → encode → decode → equal, for every message type
F32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
F32_ANY = st.floats(width=32)


def value_strategy(field, floats=F32):
    if field.code == "str16":
        return st.text(alphabet=st.characters(min_codepoint=0x21, max_codepoint=0x7E), max_size=16)
    if field.code == "pad":
        return st.binary(min_size=field.size, max_size=field.size)
    if field.code == "f32":
        elem = floats
    else:
        elem = st.integers(0, {"u8": 0xFF, "u16": 0xFFFF, "u32": 0xFFFFFFFF}[field.code])
    if not field.shape:
        return elem
    return st.lists(elem, min_size=field.count, max_size=field.count).map(
        lambda v, shape=field.shape: np.array(v, dtype=np.float64 if field.code == "f32" else np.int64)
        .reshape(shape))


def raw_values(fields, floats=F32):
    return st.fixed_dictionaries({f.name: value_strategy(f, floats) for f in fields})


@pytest.mark.parametrize("name", sorted(REPLY_BY_NAME))
@settings(max_examples=25, deadline=None)
@given(data=st.data(), little_endian=st.booleans())
def test_reply_round_trip(name, data, little_endian):
    spec = REPLY_BY_NAME[name]
    raw = data.draw(raw_values(spec.fields, F32_ANY))
    frame = codec.encode(name, little_endian=little_endian, **raw)
    assert len(frame) == spec.length and frame[0] == spec.header
    assert int.from_bytes(frame[-2:], "big") == sum(frame[:-2]) % 65536
    m = codec.decode(frame, little_endian=little_endian)
    assert m.type == name
    for key, value in raw.items():
        expected = value.rjust(16) if isinstance(value, str) else value
        np.testing.assert_array_equal(m.raw[key], expected)
    assert codec.encode(m, little_endian=little_endian) == frame


@pytest.mark.parametrize("name", sorted(n for n, r in REPLY_BY_NAME.items() if r.is_data))
@settings(max_examples=20, deadline=None)
@given(data=st.data())
def test_data_reply_si_round_trip(name, data):
    """Encoding SI values (m/s², …) and decoding gives them back to float32 precision."""
    spec = REPLY_BY_NAME[name]
    si = {}
    for f in spec.fields:
        if f.si_name is None:
            continue
        if f.code == "f32":
            si[f.si_name] = np.array(data.draw(st.lists(st.floats(-1e3, 1e3), min_size=f.count,
                                                        max_size=f.count))).reshape(f.shape)
        else:
            si[f.si_name] = data.draw(value_strategy(f))
    m = codec.decode(codec.encode(name, **si))
    for key, value in si.items():
        np.testing.assert_allclose(m.fields[key], value, rtol=1e-6, atol=1e-4)
    if "ticks" in si:
        assert m.device_time_s == si["ticks"] / 62_500


@pytest.mark.parametrize("name", sorted(COMMAND_BY_NAME))
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_command_round_trip(name, data):
    cmd = COMMAND_BY_NAME[name]
    raw = data.draw(raw_values(cmd.params))
    wire = codec.encode(name, **raw)
    assert len(wire) == cmd.length and wire[:1 + len(cmd.confirm)] == bytes((cmd.byte,)) + cmd.confirm
    m = codec.decode_command(wire)
    assert (m.type, m.raw["command"]) == (name, cmd.byte)
    for key, value in raw.items():
        np.testing.assert_array_equal(m.raw[key], value)
    assert codec.encode(m) == wire


@pytest.mark.parametrize("header", sorted(h for h, r in REPLIES.items() if r.is_data))
@settings(max_examples=10, deadline=None)
@given(data=st.data(), little_endian=st.booleans())
def test_vectorised_decode_equals_single_decode(header, data, little_endian):
    spec = REPLIES[header]
    rows = data.draw(st.lists(raw_values(spec.fields, F32_ANY), min_size=1, max_size=5))
    frames = [codec.encode(spec.name, little_endian=little_endian, **r) for r in rows]
    records = np.frombuffer(b"".join(frames), dtype=codec.record_dtype(header, little_endian))
    fields, raw = codec.decode_records(records, header)
    for i, frame in enumerate(frames):
        m = codec.decode(frame, little_endian=little_endian)
        for key, col in fields.items():
            np.testing.assert_array_equal(col[i], m.fields[key])
        for key, col in raw.items():
            np.testing.assert_array_equal(col[i], m.raw[key])


def test_every_table_command_has_a_builder_or_is_a_poll():
    builders = {"set_continuous", "stop_continuous", "set_mode", "set_mode_preset", "set_continuous_preset",
                "set_timer", "set_comm", "set_sampling", "capture_gyro_bias", "get_firmware", "get_device_id",
                "reset"}
    names = {c.name for c in COMMANDS.values()}
    assert builders <= names
    assert all(n.startswith("poll_") for n in names - builders)
    assert math.isnan(REPLY_BY_NAME["sampling_settings"].derive({"decimation": 0, "flags": 0})["rate_hz"])
