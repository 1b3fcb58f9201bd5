"""MIP emulator: answers every command as the device does, streams samples at their times,
and serves a real pyserial client over a pseudo-terminal."""

import time

import numpy as np
import pytest
import serial
from scipy.spatial.transform import Rotation

from acq.errors import DeviceError
from acq.link.pty_device import PtyDevice
from acq.mip import codec
from acq.mip.emulator import MipEmulator
from acq.mip.framer import MipFramer
from acq.samples import ImuSamples

PING = bytes.fromhex("75 65 01 02 02 01 E0 C6")
PING_ACK = bytes.fromhex("75 65 01 04 04 F1 01 00 D5 6A")         # gx3.md §2.1
STREAM_ON = bytes.fromhex("75 65 0C 05 05 11 01 01 01 04 1A")      # readGyroStream.py, gx3.md §2.1
STREAM_OFF = bytes.fromhex("75 65 0C 05 05 11 01 01 00 03 19")
STREAM_ACK = bytes.fromhex("75 65 0C 04 04 F1 11 00 F0 CC")        # as in the real capture
IDLE = bytes.fromhex("75 65 01 02 02 02 E1 C7")
DEVICE_INFO = bytes.fromhex("75 65 01 02 02 03 E2 C8")


def command(mtype: str, **fields) -> bytes:
    return codec.encode(codec.build(mtype, **fields))


def frames_of(data: bytes) -> list:
    return [f.message for f in MipFramer().feed(data)]


def talk(emu: MipEmulator, data: bytes, now: float) -> list:
    """Send ``data`` at ``now``; the non-IMU messages that come back."""
    emu.receive(data, now)
    return [m for m in frames_of(emu.poll(now)) if m.type != "imu"]


GYRO = np.array([0.1, -0.2, 0.3])
YAW0, YAW_RATE = 0.3, 0.1


def truth_samples(n: int = 3000, rate: float = 1000.0, tick0: int = 2 ** 32 - 20_000) -> ImuSamples:
    """Known truth: constant rate, yaw growing linearly, a clock 20 ppm fast that wraps."""
    t = 10.0 + np.arange(n) / rate
    ticks = (tick0 + np.round((t - t[0]) * 62_500 * (1 + 20e-6))).astype(np.int64) % 2 ** 32
    accel = np.tile([0.01, -0.02, -9.80665], (n, 1)) + np.sin(t)[:, None] * 0.1
    q = Rotation.from_rotvec(np.outer(YAW0 + YAW_RATE * (t - t[0]), [0, 0, 1])).as_quat(scalar_first=True)
    return ImuSamples(t, ticks.astype(np.uint32), np.tile(GYRO, (n, 1)), accel, None, q)


# -- commands ------------------------------------------------------------------------------------------
def test_ping_and_stream_enable_answer_with_the_reference_bytes():
    emu = MipEmulator(stream_enabled=False)
    emu.receive(PING, 0.0)
    assert emu.poll(0.0) == PING_ACK
    emu.receive(STREAM_ON, 0.0)
    assert emu.poll(0.0) == STREAM_ACK


def test_device_info():
    emu = MipEmulator(stream_enabled=False, model_name="3DM-GX3-25", firmware="2.0.06",
                      serial_number="6223.38168")
    (reply,) = talk(emu, DEVICE_INFO, 1.0)
    assert reply.type == "device_info" and (reply.command, reply.error_code) == (0x03, 0)
    assert (reply.model_name, reply.firmware_version) == ("3DM-GX3-25", "2.0.06")
    assert reply.serial_number == "6223.38168"
    assert reply.raw["firmware_number"] == 2006


def test_idle_stops_and_resume_restarts_the_stream():
    emu = MipEmulator()
    assert sum(m.type == "imu" for m in frames_of(emu.poll(0.995))) == 100   # 100 Hz from t = 0
    (ack,) = talk(emu, IDLE, 1.0)
    assert (ack.type, ack.command, ack.error_code) == ("ack", 0x02, 0)   # the t = 1.0 sample left before
    assert emu.poll(2.0) == b""
    (ack,) = talk(emu, command("resume"), 2.0)
    assert (ack.command, ack.error_code) == (0x06, 0)
    imu = [m for m in frames_of(emu.poll(3.0)) if m.type == "imu"]
    assert len(imu) == 100 and imu[0].ticks == 125_625   # 2.01 s × 62 500


def test_stream_enable_off_read_and_on():
    emu = MipEmulator()
    emu.receive(STREAM_OFF, 0.5)
    emu.poll(0.5)
    assert emu.poll(1.5) == b""
    (reply,) = talk(emu, command("stream_enable", function=2, device=1), 1.5)
    assert (reply.type, reply.device, reply.enable) == ("stream_enable_reply", 1, 0)
    assert talk(emu, STREAM_ON, 1.5)[0].error_code == 0
    assert len(frames_of(emu.poll(2.0))) == 50


def test_message_format_apply_read_save_load_default():
    emu = MipEmulator(stream_enabled=False)
    fmt = ((0x0C, 5), (0x04, 1), (0x0E, 1))
    (ack,) = talk(emu, command("imu_message_format", function=1, descriptors=fmt), 0.0)
    assert (ack.command, ack.error_code) == (0x08, 0)
    (reply,) = talk(emu, command("imu_message_format", function=2), 0.0)
    assert reply.type == "imu_message_format_reply" and reply.descriptors == fmt
    assert talk(emu, command("imu_message_format", function=3), 0.0)[0].error_code == 0     # save
    talk(emu, command("imu_message_format", function=5), 0.0)                             # defaults
    assert emu.imu_format == ((0x04, 10), (0x05, 10), (0x0E, 10))
    talk(emu, command("imu_message_format", function=4), 0.0)                             # load saved
    assert emu.imu_format == fmt
    emu.reset()
    assert emu.imu_format == fmt


@pytest.mark.parametrize("packet, code, echoed", [
    (command("imu_message_format", function=1, descriptors=((0x12, 1),)), 3, 0x08),   # no GPS on a GX3-25
    (command("imu_message_format", function=1, descriptors=((0x04, 0),)), 3, 0x08),   # decimation 0
    (command("imu_message_format", function=1, descriptors=((0x09, 1),)), 0, 0x08),   # still device: has q
    (command("imu_message_format", function=9), 3, 0x08),
    (command("stream_enable", function=1, device=2, enable=1), 3, 0x11),              # GPS stream
    (command("stream_enable", function=1, device=1, enable=7), 3, 0x11),
    (codec.packet(0x01, bytes((2, 0x55))), 1, 0x55),                                  # unknown base command
    (codec.packet(0x0D, bytes((2, 0x01))), 1, 0x01),                                  # filter set: absent
    (codec.packet(0x01, bytes((3, 0x01, 0x00))), 3, 0x01),                            # ping with a parameter
])
def test_nack_codes(packet, code, echoed):
    emu = MipEmulator(stream_enabled=False)
    (reply,) = talk(emu, packet, 0.0)
    assert (reply.type, reply.command, reply.error_code) == ("ack", echoed, code)
    assert reply.descriptor_set == packet[2]


def test_base_rate_and_bad_checksum_is_ignored():
    emu = MipEmulator(stream_enabled=False, base_rate_hz=500)
    (reply,) = talk(emu, command("get_imu_base_rate"), 0.0)
    assert (reply.type, reply.imu_base_rate_hz) == ("imu_base_rate", 500)
    assert talk(emu, PING[:-1] + b"\x00", 0.0) == []
    assert emu.commands == {"get_imu_base_rate": 1}


def test_two_commands_in_one_packet_get_one_reply_with_two_acks():
    emu = MipEmulator(stream_enabled=False)
    emu.receive(codec.packet(0x01, bytes((2, 0x01, 2, 0x03))), 0.0)
    (frame,) = MipFramer().feed(emu.poll(0.0))
    assert frame.message.type == "device_info" and frame.raw[4:8] == bytes((4, 0xF1, 0x01, 0))
    assert frame.raw[8:12] == bytes((4, 0xF1, 0x03, 0))


def test_soft_reset_acks_then_restarts_timestamp_and_settings():
    emu = MipEmulator()
    talk(emu, command("imu_message_format", function=1, descriptors=((0x0E, 100),)), 0.0)
    (ack,) = talk(emu, command("device_reset"), 5.0)
    assert (ack.command, ack.error_code) == (0x7E, 0)
    imu = frames_of(emu.poll(5.1))   # samples at 5.001 + 0.01 k s: (t − 5 s) × 62 500 ticks
    np.testing.assert_allclose([m.ticks for m in imu], 62.5 + 625 * np.arange(10), atol=0.5)
    assert set(imu[0].fields) == {"accel_mps2", "gyro_radps", "ticks", "device_time_s"}


# -- streaming -------------------------------------------------------------------------------------------
def test_streams_samples_at_their_times_with_their_ticks():
    s = truth_samples()
    emu = MipEmulator(s, imu_format=((0x04, 1), (0x05, 1), (0x0E, 1)))
    assert emu.poll(9.0) == b""
    imu = frames_of(emu.poll(10.0995))
    assert len(imu) == 100
    for k, m in enumerate(imu):
        assert m.ticks == s.ticks[k]
        np.testing.assert_allclose(m.accel_mps2, s.accel_mps2[k], rtol=1e-7)
        np.testing.assert_allclose(m.gyro_radps, GYRO, rtol=1e-7)
    ticks = [m.ticks for m in frames_of(emu.poll(13.0))]
    assert len(ticks) == 2900 and min(ticks) < 40_000 < 4e9 < max(ticks)   # the device clock wrapped


def test_decimation_and_shared_packets():
    s = truth_samples()
    emu = MipEmulator(s, imu_format=((0x0C, 10), (0x07, 10), (0x08, 10), (0x0E, 5), (0x0A, 20), (0x09, 20)))
    imu = frames_of(emu.poll(10.999))
    assert len(imu) == 200                                    # every 5th sample, 1 s at 1000 Hz
    full = [m for m in imu if "q" in m.fields]
    euler = [m for m in imu if "yaw_rad" in m.fields]
    assert len(full) == 50 and len(euler) == 100
    assert list(full[0].fields)[:3] == ["roll_rad", "pitch_rad", "yaw_rad"]    # format order
    for m in euler[1:]:
        np.testing.assert_allclose(m.delta_theta_rad, GYRO * 10 / 1000, rtol=1e-6)   # ∫ω dt, closed form
    k = np.flatnonzero(s.ticks == full[7].ticks)[0]
    t = s.t_s[k] - s.t_s[0]
    assert full[7].yaw_rad == pytest.approx(YAW0 + YAW_RATE * t, abs=1e-6)
    np.testing.assert_allclose(full[7].q, s.q_mu_to_w[k], atol=1e-7)
    rz = Rotation.from_euler("z", YAW0 + YAW_RATE * t).as_matrix()
    np.testing.assert_allclose(full[7].orientation_matrix, rz.T, atol=1e-7)     # v_μ = M v_w
    for m in euler[1:]:   # Σ f dt over the 10 base samples ending at this one
        k = np.flatnonzero(s.ticks == m.ticks)[0]
        expected = s.accel_mps2[k - 9:k + 1].sum(axis=0) / 1000
        np.testing.assert_allclose(m.delta_velocity_mps, expected, rtol=1e-6)


def test_reset_restarts_the_timestamp_at_zero():
    emu = MipEmulator(truth_samples(), imu_format=((0x0E, 1),))
    emu.poll(10.5)
    emu.reset(10.5)
    ticks = [m.ticks for m in frames_of(emu.poll(10.51))]
    assert ticks[0] == pytest.approx(62.5, abs=1) and np.all(np.diff(ticks) >= 62)


def test_polling_in_pieces_gives_the_same_bytes_deterministically():
    a, b = MipEmulator(truth_samples()), MipEmulator(truth_samples())
    whole = a.poll(12.0)
    pieces = b"".join(b.poll(t) for t in np.arange(9.0, 12.0, 0.0137)) + b.poll(12.0)
    assert whole == pieces and len(frames_of(whole)) == 201   # 10.00 … 12.00 s at 100 Hz


def test_orientation_needs_attitude_in_the_samples():
    s = truth_samples(100)
    no_q = ImuSamples(s.t_s, s.ticks, s.gyro_radps, s.accel_mps2)
    emu = MipEmulator(no_q, stream_enabled=False)
    (ack,) = talk(emu, command("imu_message_format", function=1, descriptors=((0x0A, 1),)), 0.0)
    assert ack.error_code == 3


@pytest.mark.parametrize("kwargs, words", [
    ({"samples": "rate"}, "base_rate_hz=100"),
    ({"samples": "shape"}, "gyro_radps"),
    ({"imu_format": ((0x12, 1),)}, "0x12"),
    ({"firmware": "two"}, "firmware_version"),
    ({"model_name": "3DM-GX3-25 with a long name"}, "16 characters"),
    ({"base_rate_hz": 0}, "base_rate_hz"),
])
def test_bad_configuration_is_a_clear_error(kwargs, words):
    s = truth_samples(50)
    if kwargs.get("samples") == "rate":
        kwargs["samples"] = ImuSamples(s.t_s * 10, s.ticks, s.gyro_radps, s.accel_mps2)
    elif kwargs.get("samples") == "shape":
        kwargs["samples"] = ImuSamples(s.t_s, s.ticks, s.gyro_radps[:, :2], s.accel_mps2)
    with pytest.raises(DeviceError, match=words):
        MipEmulator(**kwargs)


# -- a real pyserial client over a pseudo-terminal ---------------------------------------------------------
def read_frames(port, framer: MipFramer, seconds: float) -> list:
    end, got = time.monotonic() + seconds, []
    while time.monotonic() < end:
        got += [f.message for f in framer.feed(port.read(4096))]
    return got


def exchange(port, framer, packet: bytes, want: str, seconds: float = 2.0):
    """Send ``packet``; the first reply of type ``want`` that echoes its command."""
    port.write(packet)
    end, got = time.monotonic() + seconds, []
    while time.monotonic() < end:
        got += [f.message for f in framer.feed(port.read(256))]
        replies = [m for m in got if m.type == want and m.command == packet[5]]
        if replies:
            return replies[0]
    raise AssertionError(f"no {want} reply within {seconds} s; got {[m.type for m in got]}")


def test_pyserial_client_over_a_pty():
    with PtyDevice(MipEmulator(), "gx3") as dev, serial.Serial(dev.path, 115200, timeout=0.02) as port:
        framer = MipFramer()
        assert any(m.type == "imu" for m in read_frames(port, framer, 0.2))    # streams from power-up
        ack = exchange(port, framer, PING, "ack")
        assert (ack.command, ack.error_code) == (0x01, 0)
        ack = exchange(port, framer, IDLE, "ack")
        assert (ack.command, ack.error_code) == (0x02, 0)
        assert [m.type for m in read_frames(port, framer, 0.15)] == []        # idle: silence
        info = exchange(port, framer, DEVICE_INFO, "device_info")
        assert info.model_name == "3DM-GX3-25" and info.firmware_version == "2.0.06"
        fmt = ((0x04, 10), (0x0C, 10), (0x0E, 10))
        ack = exchange(port, framer, command("imu_message_format", function=1, descriptors=fmt), "ack")
        assert (ack.command, ack.error_code) == (0x08, 0)
        ack = exchange(port, framer, STREAM_ON, "ack")
        assert (ack.command, ack.error_code) == (0x11, 0)
        exchange(port, framer, command("resume"), "ack")
        imu = [m for m in read_frames(port, framer, 0.5) if m.type == "imu"]
    assert 25 <= len(imu) <= 75                                               # 100 Hz for 0.5 s
    assert all(set(m.fields) == {"accel_mps2", "roll_rad", "pitch_rad", "yaw_rad", "ticks", "device_time_s"}
               for m in imu)
    assert set(np.diff([m.ticks for m in imu])) == {625}                      # 10 ms at 62 500 Hz
    np.testing.assert_allclose(imu[0].accel_mps2, [0, 0, -9.80665])
    assert framer.stats.bad_checksums == 0 and framer.stats.skipped_bytes == 0
