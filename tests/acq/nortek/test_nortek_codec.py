"""Nortek codec: checksum closed form, encode ↔ decode round trips for every record type, errors."""

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acq.errors import ProtocolError
from acq.gx3 import codec as gx3_codec
from acq.nortek.codec import VelocityContext, bcd_clock, checksum, clock_bcd, decode, encode, gx3_to_wire
from acq.nortek.table import IMU_VARIANTS, RECORDS

G = 9.80665
FIXED = {r.id: r.length for r in RECORDS.values() if r.length is not None}
PROPERTY = settings(max_examples=60, deadline=None)


def seal(body: bytes) -> bytes:
    """Append the checksum computed here from phins.md §4.1 (independent of the codec)."""
    words = struct.unpack(f"<{len(body) // 2}H", body)
    return body + ((0xB58C + sum(words)) % 65536).to_bytes(2, "little")


def test_checksum_closed_form():
    assert checksum(b"\xa5\x10" + bytes(20)) == (0xB58C + 0x10A5) & 0xFFFF == 0xC631
    assert checksum(b"\xff\xff" * 3) == (0xB58C + 3 * 0xFFFF) % 65536
    with pytest.raises(ProtocolError, match="even"):
        checksum(b"\xa5")


# ------------------------------------------------------------------------------------------
# Any valid record of a fixed-length type decodes and re-encodes to its own bytes
@PROPERTY
@given(rid=st.sampled_from(sorted(FIXED)), data=st.data())
def test_any_fixed_record_bytes_round_trip(rid, data):
    length = FIXED[rid]
    body = data.draw(st.binary(min_size=length - 2, max_size=length - 2))
    head = bytes((0xA5, rid))
    if rid != 0x10:
        head += (length // 2).to_bytes(2, "little")
        body = body[2:]
    record = seal(head + body[:length - 2 - len(head)])
    scale = data.draw(st.sampled_from([1.0, 0.1]))
    msg = decode(record, VelocityContext(scale, "beam"))
    assert encode(msg) == record
    assert decode(encode(msg), VelocityContext(scale, "beam")) == msg
    if rid == 0x10:  # closed forms of §4.1
        vel = struct.unpack_from("<3h", record, 10)
        assert np.allclose(msg.vel_mps, np.array(vel) * scale * 1e-3, rtol=0, atol=1e-12)
        assert msg.pressure_dbar == pytest.approx((record[4] * 65536 + record[6] + 256 * record[7]) * 0.001)
        assert msg.coord_system == "beam" and msg.count == record[3]


# ------------------------------------------------------------------------------------------
# Building from SI values
@PROPERTY
@given(vel=st.lists(st.integers(-32768, 32767), min_size=3, max_size=3), scale=st.sampled_from([1.0, 0.1]),
       pressure=st.integers(0, (1 << 24) - 1), ana2=st.integers(0, 0xFFFF), count=st.integers(0, 255))
def test_velocity_from_si(vel, scale, pressure, ana2, count):
    vel_mps = np.array(vel) * scale * 1e-3
    record = encode("velocity", vel_mps=vel_mps, vel_scale_mm=scale, pressure_dbar=pressure * 0.001,
                    ana_in2=ana2, count=count)
    assert struct.unpack_from("<3h", record, 10) == tuple(vel)
    assert record[4] * 65536 + struct.unpack_from("<H", record, 6)[0] == pressure
    assert record[5] * 256 + record[2] == ana2 and record[3] == count
    msg = decode(record, VelocityContext(scale, "xyz"))
    assert np.allclose(msg.vel_mps, vel_mps, rtol=0, atol=1e-12) and msg.ana_in2 == ana2


@PROPERTY
@given(t=st.integers(946_684_800, 4_102_444_799), heading=st.integers(0, 3599), pitch=st.integers(-900, 900),
       temp=st.integers(-500, 4000), batt=st.integers(0, 300))
def test_system_from_si(t, heading, pitch, temp, batt):
    record = encode("system", clock_s=t + 0.7, heading_rad=math.radians(heading / 10),
                    pitch_rad=math.radians(pitch / 10), temperature_c=temp / 100, battery_v=batt / 10)
    assert len(record) == 28 and record[2:4] == b"\x0e\x00"
    assert struct.unpack_from("<H3hh", record, 10)[0] == batt
    assert struct.unpack_from("<hh", record, 14) == (heading, pitch)
    assert struct.unpack_from("<h", record, 20)[0] == temp
    msg = decode(record)
    assert msg.clock_s == t  # whole seconds
    assert msg.heading_rad == pytest.approx(math.radians(heading / 10))
    assert msg.temperature_c == pytest.approx(temp / 100)


def test_clock_bcd_layout_and_invalid_clocks():
    t = 1_439_271_001  # 2015-08-11T05:30:01Z
    assert clock_bcd(t) == bytes.fromhex("300111051508")  # minute, second, day, hour, year, month
    assert bcd_clock(bytes.fromhex("300111051508")) == (t, "2015-08-11T05:30:01")
    for bad in ("3a0111051508", "300111051513", "300100051508", "300111251508", "306011051508"):
        value, iso = bcd_clock(bytes.fromhex(bad))
        assert math.isnan(value) and iso == ""
    with pytest.raises(ProtocolError, match="2000–2099"):
        clock_bcd(0.0)


@PROPERTY
@given(coord=st.sampled_from(["enu", "xyz", "beam"]), scale=st.sampled_from([1.0, 0.1]),
       avg=st.integers(1, 512), mode=st.integers(0, 0xFFFF), name=st.text("ABCxyz019 ", max_size=6),
       comments=st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=180))
def test_user_config_from_values(coord, scale, avg, mode, name, comments):
    record = encode("user_config", coord_system=coord, vel_scale_mm=scale, avg_interval=avg, mode=mode,
                    deployment_name=name, comments=comments, clock_deploy_s=1_400_000_000)
    assert len(record) == 512 and record[2:4] == (256).to_bytes(2, "little")
    assert struct.unpack_from("<H", record, 32)[0] == {"enu": 0, "xyz": 1, "beam": 2}[coord]
    assert struct.unpack_from("<H", record, 58)[0] >> 4 & 1 == (scale == 0.1)
    msg = decode(record)
    assert (msg.coord_system, msg.vel_scale_mm, msg.fs_hz) == (coord, scale, 512 / avg)
    assert msg.deployment_name == name and msg.comments == comments
    assert msg.clock_deploy_iso == "2014-05-13T16:53:20"
    assert VelocityContext.from_user_config(msg) == VelocityContext(scale, coord)
    assert encode(msg) == record


def test_head_config_matrix_and_bits():
    raw = [[10905, -5437, -5461], [14, 9497, -9509], [1400, 1411, 1417]]
    record = encode("head_config", head_config=0b1011, beam2inst=raw, head_serial="VCH 1", n_beams=3)
    assert struct.unpack_from("<9h", record, 4 + 6 + 12 + 8) == tuple(np.array(raw).ravel())
    msg = decode(record)
    assert np.array_equal(msg.beam2inst_matrix, np.array(raw) / 4096)
    bits = (msg.pressure_sensor, msg.compass, msg.tilt_sensor, msg.tilt_sensor_mount)
    assert bits == (True, True, False, 1)
    assert msg.head_serial == "VCH 1" and msg.raw["head_serial"] == "VCH 1" + "\0" * 7


# ------------------------------------------------------------------------------------------
# IMU records: every AHRS variant
F32 = st.floats(-1e6, 1e6, allow_nan=False, width=32)


def vec(n):
    return st.lists(F32, min_size=n, max_size=n)


@PROPERTY
@given(ahrs=st.sampled_from(sorted(IMU_VARIANTS)), count=st.integers(0, 255), ticks=st.integers(0, 2**32 - 1),
       a=vec(3), b=vec(3), c=vec(3), m=vec(9))
def test_imu_variants_round_trip(ahrs, count, ticks, a, b, c, m):
    variant = IMU_VARIANTS[ahrs]
    pools = {3: [a, b, c], 9: [m]}
    values = {}
    for f in variant.fields:
        if f.code == "u32":
            values[f.name] = ticks
        else:
            values[f.name] = np.array(pools[f.count].pop(0)).reshape(f.shape)
    record = encode("imu", ensemble_count=count, ahrs_id=ahrs, **values)
    assert len(record) == variant.length and record[:2] == b"\xa5\x71" and record[4:6] == bytes((count, ahrs))
    assert int.from_bytes(record[2:4], "little") * 2 == len(record)
    msg = decode(record)
    assert (msg.ahrs_id, msg.ensemble_count, msg.ahrs_type) == (ahrs, count, variant.name)
    for f in variant.fields:
        expected = np.asarray(values[f.name], dtype=np.float64)
        assert np.array_equal(np.asarray(msg.raw[f.name], dtype=np.float64), expected)
        si = expected if f.scale is None else expected * f.scale
        assert np.array_equal(msg.fields[f.si_name], si)
    if variant.gx3_header is not None:
        assert msg.ahrs_checksum_ok is True and msg.device_time_s == ticks / 62_500
        # stored little-endian: the first float and the timer read LE give the values back
        first = float(np.ravel(values[variant.fields[0].name])[0])
        assert struct.unpack_from("<f", record, 6)[0] == pytest.approx(first)
        assert struct.unpack_from("<I", record, variant.length - 8)[0] == ticks
    else:
        assert msg.ahrs_checksum_ok is None and len(msg.raw["trailer"]) == 4
    assert encode(msg) == record


def test_gx3_reply_order_is_its_own_inverse_and_decodes_with_gx3_codec():
    record = encode("imu", ensemble_count=7, ahrs_id=0xCC, accel_mps2=[0.1, -0.2, -G],
                    gyro_radps=[0.01, 0.02, 0.03], ticks=123456)
    embedded = record[5:-2]
    wire = gx3_to_wire(embedded)
    assert gx3_to_wire(wire) == embedded
    reply = gx3_codec.decode(wire)
    assert reply.type == "accel_rate_mag_orient" and reply.ticks == 123456
    assert np.allclose(reply.accel_mps2, [0.1, -0.2, -G], rtol=1e-7)
    assert wire[1:5] == embedded[4:0:-1]  # first float reversed


def test_imu_with_bad_ahrs_checksum_or_unknown_id_keeps_bytes_not_values():
    good = bytearray(encode("imu", ensemble_count=3, ahrs_id=0xD3, ticks=99, mag_gauss=[0.2, 0.0, 0.4]))
    good[-4] ^= 0x01  # the GX3 checksum, then reseal the Nortek one
    bad = seal(bytes(good[:-2]))
    msg = decode(bad)
    assert msg.ahrs_checksum_ok is False and "mag_gauss" not in msg.fields and "ticks" not in msg.fields
    assert encode(msg) == bad
    odd = encode("imu", ensemble_count=1, ahrs_id=0xC2, payload=bytes(range(30)))
    msg = decode(odd)
    assert (msg.ahrs_type, msg.ahrs_checksum_ok, msg.raw["payload"]) == ("unknown", None, bytes(range(30)))
    assert encode(msg) == odd


@PROPERTY
@given(amp=st.lists(st.lists(st.integers(0, 255), min_size=3, max_size=3), max_size=60),
       first=st.integers(0, 65535))
def test_probe_check_round_trip(amp, first):
    amp = np.array(amp, dtype=np.int64).reshape(-1, 3).T
    record = encode("probe_check", amp=amp, first_sample=first)
    n = amp.shape[1]
    assert len(record) == 10 + 3 * n + (3 * n) % 2
    msg = decode(record)
    assert (msg.samples, msg.first_sample) == (n, first) and np.array_equal(msg.amp_counts, amp)
    assert encode(msg) == record


# ------------------------------------------------------------------------------------------
# Errors name the problem
@pytest.mark.parametrize("frame, match", [
    (b"", "cannot hold"), (b"\xa5", "cannot hold"), (b"\xa6\x10" + bytes(22), "0xA5"),
    (b"\xa5\x99" + bytes(22), "unknown record id 0x99"),
    (b"\xa5\x11\x0f\x00" + bytes(26), "size field says 30"),
    (b"\xa5\x10" + bytes(20), "22 bytes, expected 24"),
    (b"\xa5\x10" + bytes(22), "checksum 0x0000 sent, 0xC631"),
    (seal(b"\xa5\x07\x06\x00\x05\x00\x00\x00\x00\x00"), "5 samples need 15"),
    (b"\xa5\x71\x00\x10" + bytes(10), "outside 8–256"),
])
def test_decode_errors(frame, match):
    with pytest.raises(ProtocolError, match=match):
        decode(frame)


@pytest.mark.parametrize("args, values, match", [
    (("nothing",), {}, "unknown record type"),
    (("velocity",), {"speed": 1}, "unknown field"),
    (("velocity",), {"vel": [40000, 0, 0]}, "does not fit a i16"),
    (("velocity",), {"vel_mps": [40.0, 0, 0]}, "does not fit a i16"),
    (("velocity",), {"vel_mps": [0.0, 0, 0], "vel_scale_mm": 0.5}, "1.0 or 0.1"),
    (("velocity",), {"pressure_dbar": -1.0}, "outside"),
    (("system",), {"clock_iso": "2020"}, "derived"),
    (("user_config",), {"fs_hz": 16.0}, "derived"),
    (("user_config",), {"coord_system": "ned"}, "coord_system must be"),
    (("hardware_config",), {"serial_number": "VEC 123456"}, "longer than 8"),
    (("head_config",), {"beam2inst": [1, 2, 3]}, r"shape \(3, 3\)"),
    (("system",), {"size_words": 3}, "set by the encoder"),
    (("imu",), {"ahrs_id": 0xC2}, "give payload"),
    (("imu",), {"ahrs_id": 0xCC, "speed": 1}, "unknown field"),
    (("imu",), {"ahrs_id": 0xCC, "device_time_s": 1.0}, "derived"),
    (("imu",), {"payload": b"\x00" * 3}, "whole words"),
    (("probe_check",), {"amp": np.zeros((2, 4))}, r"shape \(3, samples\)"),
])
def test_encode_errors(args, values, match):
    with pytest.raises(ProtocolError, match=match):
        encode(*args, **values)
