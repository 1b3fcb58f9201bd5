"""GX3 emulator: answers every command like the device; streams simulator samples; pyserial over a pty."""

import time

import numpy as np
import pytest
import serial
from scipy.spatial.transform import Rotation

from acq.errors import ProtocolError
from acq.gx3 import codec
from acq.gx3.emulator import Gx3Emulator
from acq.gx3.framer import Gx3Framer
from acq.link.faults import FaultPlan
from acq.link.pty_device import PtyDevice
from acq.samples import ImuSamples

G = 9.80665


def talk(emu: Gx3Emulator, command: bytes, t: float, wait: float = 0.05):
    """Send ``command`` at ``t``; return the messages the device sent by ``t + wait``."""
    emu.receive(command, t)
    return [f.message for f in Gx3Framer().feed(emu.poll(t + wait))]


def stream(emu: Gx3Emulator, t0: float, t1: float, step: float = 0.01, framer=None):
    framer = framer or Gx3Framer()
    out = []
    for t in np.arange(t0, t1, step):
        out += framer.feed(emu.poll(float(t)))
    return [f.message for f in out]


def imu_samples(n=400, rate=100.0, t0=5.0, tick0=2**32 - 20_000, yaw=np.pi / 2) -> ImuSamples:
    t = t0 + np.arange(n) / rate
    ticks = ((tick0 + np.round((t - t0) * 62_500)) % 2**32).astype(np.uint32)
    rng = np.random.default_rng(1)
    q = Rotation.from_euler("ZYX", [yaw, 0.0, 0.0]).as_quat(scalar_first=True)
    return ImuSamples(t_s=t, ticks=ticks, gyro_radps=rng.normal(0, 0.01, (n, 3)),
                      accel_mps2=np.tile([0.0, 0.0, -G], (n, 1)) + rng.normal(0, 0.01, (n, 3)),
                      mag_gauss=np.tile([0.2, 0.0, 0.45], (n, 1)), q_mu_to_w=np.tile(q, (n, 1)))


# --------------------------------------------------------------------------------------------
def test_identity_and_firmware():
    emu = Gx3Emulator(model="3DM-GX3-15", serial="6227.12345", firmware=1130)
    (name,) = talk(emu, codec.device_id(2), 0.1)
    (serial_no,) = talk(emu, codec.device_id(1), 0.2)
    (fw,) = talk(emu, codec.firmware(), 0.3)
    assert (name.type, name.text, name.raw["text"]) == ("device_id", "3DM-GX3-15", "      3DM-GX3-15")
    assert serial_no.text == "6227.12345" and fw.firmware == "1.1.30"


def test_silent_until_continuous_mode_then_stream_and_stop():
    emu = Gx3Emulator()
    assert emu.poll(1.0) == b""
    framer = Gx3Framer()
    emu.receive(codec.set_continuous(0xCC), 1.0)
    msgs = stream(emu, 1.0, 2.0, framer=framer)
    assert msgs[0].type == "continuous_mode" and msgs[0].data_command == 0xCC
    assert msgs[0].ticks == 62_500  # ideal clock started at 0
    data = msgs[1:]
    assert 98 <= len(data) <= 100 and {m.type for m in data} == {"accel_rate_mag_orient"}
    assert set(np.diff([m.ticks for m in data]).tolist()) == {625}
    np.testing.assert_allclose(data[0].accel_mps2, [0, 0, -G], rtol=1e-7)
    emu.receive(codec.stop(), 2.0)
    tail = stream(emu, 2.0, 2.5, framer=framer)
    assert len(tail) <= 1 and not emu.streaming  # at most the frame already on the line
    assert framer.stats.skipped_bytes == 0 and framer.stats.bad_checksums == 0


def test_streaming_at_power_up():
    emu = Gx3Emulator(streaming=True, data_command=0xC2)
    msgs = stream(emu, 0.0, 0.5)
    assert len(msgs) >= 45 and {m.type for m in msgs} == {"accel_rate"}


def test_sampling_settings_read_change_and_rate():
    emu = Gx3Emulator()
    (read,) = talk(emu, codec.sampling_settings(), 0.1)
    assert (read.decimation, read.rate_hz, read.filter_window) == (10, 100.0, 15)
    (changed,) = talk(emu, codec.sampling_settings(1, decimation=4, flags=0x0003), 0.2)
    assert (changed.decimation, changed.rate_hz) == (4, 250.0)
    emu.receive(codec.set_continuous(0xC2), 1.0)
    data = stream(emu, 1.0, 2.0)[1:]
    assert 245 <= len(data) <= 250  # samples from 1.004 s; the last ones still on the line at 1.99 s
    assert set(np.diff([m.ticks for m in data]).tolist()) == {250}
    assert talk(emu, codec.sampling_settings(3, decimation=5), 3.0)[-1].type != "sampling_settings"
    assert emu.sampling["decimation"] == 5


def test_invalid_settings_are_refused():
    emu = Gx3Emulator()
    bad = codec.encode("set_sampling", function=1, decimation=0, filter_window=15, mag_window=15)
    (reply,) = talk(emu, bad, 0.1)
    assert reply.decimation == 10


def test_little_endian_flag_changes_float_order():
    emu = Gx3Emulator()
    framer = Gx3Framer(follow_settings=False)
    emu.receive(codec.sampling_settings(1, flags=0x0013) + codec.poll(0xC2), 0.1)
    frames = framer.feed(emu.poll(0.2))
    assert frames[0].message.little_endian is True
    msg = codec.decode(frames[1].raw, little_endian=True)
    np.testing.assert_allclose(msg.accel_mps2, [0, 0, -G], rtol=1e-7)
    assert frames[1].raw[1:13] != codec.encode("accel_rate", accel_mps2=[0, 0, -G])[1:13]


def test_modes_and_presets():
    emu = Gx3Emulator()
    assert talk(emu, codec.set_mode(0), 0.1)[0].mode_name == "active"
    assert talk(emu, codec.set_continuous_preset(0xCB), 0.2)[0].data_command == 0xCB
    msgs = talk(emu, codec.set_mode(2), 0.3, wait=0.5)
    assert msgs[0].mode_name == "continuous" and {m.type for m in msgs[1:]} == {"accel_rate_mag"}
    assert talk(emu, codec.set_mode(3), 1.0)[-1].mode_name == "idle" and not emu.streaming
    assert talk(emu, codec.set_mode_preset(0), 1.2)[0].mode_name == "active"


def test_timer_set_and_read():
    emu = Gx3Emulator()
    (reply,) = talk(emu, codec.set_timer(1_000_000), 2.0)
    assert reply.ticks == 1_000_000
    (later,) = talk(emu, codec.set_timer(function=0), 3.0)
    assert later.ticks == 1_000_000 + 62_500
    emu.receive(codec.set_continuous(0xC2), 3.0)
    data = stream(emu, 3.0, 3.2)[1:]
    assert data[0].ticks == pytest.approx(1_062_500 + 625, abs=1)


def test_reset_restarts_timer_and_restores_defaults():
    emu = Gx3Emulator()
    talk(emu, codec.sampling_settings(1, decimation=2), 0.1)
    emu.receive(codec.set_continuous(0xC2), 0.2)
    stream(emu, 0.2, 1.0)
    emu.receive(codec.reset(), 1.0)
    assert not emu.streaming and emu.sampling["decimation"] == 10 and emu.resets == 1
    (timer,) = talk(emu, codec.set_timer(function=0), 1.5)
    assert timer.ticks == 31_250  # 0.5 s after the reset


def test_reset_keeps_saved_settings_and_resumes_preset_stream():
    emu = Gx3Emulator()
    talk(emu, codec.sampling_settings(2, decimation=20), 0.1)  # change and save
    talk(emu, codec.set_mode_preset(2), 0.2)
    emu.reset(0.5)
    msgs = stream(emu, 0.5, 1.5)
    assert 48 <= len(msgs) <= 50 and emu.sampling["decimation"] == 20
    assert msgs[0].ticks == 1250  # first sample one period after the reset


def test_baud_change_after_echo():
    emu = Gx3Emulator()
    emu.receive(codec.set_comm(460_800), 0.1)
    assert emu.baud == 115_200
    (echo,) = [f.message for f in Gx3Framer().feed(emu.poll(0.2))]
    assert (echo.type, echo.baud) == ("comm_settings", 460_800) and emu.baud == 460_800
    emu.receive(codec.set_comm(1234), 0.3)
    assert codec.decode(emu.poll(0.4)).baud == 460_800


def test_gyro_bias_capture():
    samples = imu_samples(n=300, t0=0.0)
    emu = Gx3Emulator(samples)
    emu.receive(codec.capture_gyro_bias(1000), 0.5)
    assert emu.poll(1.4) == b""
    (bias,) = [f.message for f in Gx3Framer().feed(emu.poll(1.6))]
    inside = (samples.t_s >= 0.5) & (samples.t_s <= 1.5)
    np.testing.assert_allclose(bias.gyro_bias_radps, samples.gyro_radps[inside].mean(axis=0), atol=1e-7)


def test_ignores_junk_and_bad_confirm_bytes():
    emu = Gx3Emulator()
    msgs = talk(emu, b"\x00\x01" + bytes.fromhex("C4123456") + codec.firmware(), 0.1)
    assert [m.type for m in msgs] == ["firmware_version"] and not emu.streaming
    # a wrong confirm byte drops only the command byte: what follows is parsed again (0xC2 polls)
    assert [m.type for m in talk(emu, bytes.fromhex("C412C200"), 0.2)] == ["accel_rate"]
    emu.receive(b"\xdb\xa8", 0.2)  # a command that never completes
    emu.poll(0.5)
    assert talk(emu, codec.firmware(), 0.6)[0].version == 1127


def test_streams_simulator_samples_at_their_times_with_their_ticks():
    samples = imu_samples()
    emu = Gx3Emulator(samples)
    emu.receive(codec.set_continuous(0xCC), 4.0)
    assert emu.poll(5.0) and len(Gx3Framer().feed(emu.poll(5.0))) == 0
    framer = Gx3Framer()
    frames = []
    for t in np.arange(5.0, 9.5, 0.01):
        frames += framer.feed(emu.poll(float(t)))
    data = [f.message for f in frames if f.message.type == "accel_rate_mag_orient"]
    assert len(data) == 400
    np.testing.assert_array_equal([m.ticks for m in data], samples.ticks)  # wraps through 2**32
    np.testing.assert_allclose([m.accel_mps2 for m in data], samples.accel_mps2, rtol=1e-6)
    np.testing.assert_allclose([m.gyro_radps for m in data], samples.gyro_radps, rtol=1e-6, atol=1e-9)
    # yaw 90°: the instrument x axis points east, so north is −y in instrument coordinates
    np.testing.assert_allclose(data[0].orientation_matrix @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], atol=1e-7)


def test_euler_and_quaternion_replies_from_orientation():
    samples = imu_samples(yaw=0.3)
    emu = Gx3Emulator(samples)
    (euler,) = talk(emu, codec.poll(0xCE), 6.0)
    (quat,) = talk(emu, codec.poll(0xDF), 6.1)
    assert euler.yaw_rad == pytest.approx(0.3, abs=1e-6) and abs(euler.roll_rad) < 1e-6
    np.testing.assert_allclose(quat.q, [np.cos(0.15), 0, 0, -np.sin(0.15)], atol=1e-6)  # q_wμ


def test_decimation_of_simulator_samples():
    emu = Gx3Emulator(imu_samples())
    talk(emu, codec.sampling_settings(1, decimation=20), 4.0)
    emu.receive(codec.set_continuous(0xC2), 4.5)
    data = stream(emu, 4.5, 9.5)[1:]
    assert len(data) == 200 and set(np.diff([m.ticks for m in data]) % 2**32) == {1250}


def test_link_budget_drops_samples():
    """0xCC (79 B) at 250 Hz needs 197 500 baud; at 115 200 the device must skip samples (§1.6)."""
    emu = Gx3Emulator()
    talk(emu, codec.sampling_settings(1, decimation=4), 0.1)
    emu.receive(codec.set_continuous(0xCC), 0.2)
    data = stream(emu, 0.2, 2.2)[1:]
    assert 2 * 140 <= len(data) <= 2 * 146 and emu.dropped_samples > 150


def test_deterministic():
    def run():
        emu = Gx3Emulator(imu_samples())
        out = b""
        for i, t in enumerate(np.arange(4.0, 7.0, 0.013)):
            if i == 5:
                emu.receive(codec.set_continuous(0xCC), float(t))
            out += emu.poll(float(t))
        return out
    assert run() == run()


def test_constructor_checks():
    with pytest.raises(ProtocolError, match="not a data reply"):
        Gx3Emulator(data_command=0xD4)
    with pytest.raises(ProtocolError, match="baud"):
        Gx3Emulator(baud=1234)
    with pytest.raises(ProtocolError, match="longer than 16"):
        Gx3Emulator(model="x" * 20)


# --------------------------------------------------------------------------------------------
# A real pyserial client over a pseudo-terminal
def exchange(port: serial.Serial, command: bytes, seconds: float) -> bytes:
    port.write(command)
    end, got = time.monotonic() + seconds, bytearray()
    while time.monotonic() < end:
        got += port.read(4096)
    return bytes(got)


def test_pyserial_client_over_pty():
    with PtyDevice(Gx3Emulator(streaming=True), "gx3") as dev:
        with serial.Serial(dev.path, 115200, timeout=0.02) as port:
            exchange(port, codec.stop(), 0.2)
            port.reset_input_buffer()
            framer = Gx3Framer()
            ident = framer.feed(exchange(port, codec.device_id(2), 0.15))
            fw = framer.feed(exchange(port, codec.firmware(), 0.15))
            rate = framer.feed(exchange(port, codec.sampling_settings(), 0.15))
            live = framer.feed(exchange(port, codec.set_continuous(0xCC), 0.6))
            exchange(port, codec.stop(), 0.1)
    assert [f.message.text for f in ident] == ["3DM-GX3-25"]
    assert [f.message.firmware for f in fw] == ["1.1.27"]
    assert [f.message.rate_hz for f in rate] == [100.0]
    assert live[0].message.type == "continuous_mode"
    data = [f.message for f in live[1:]]
    assert len(data) >= 40 and {m.type for m in data} == {"accel_rate_mag_orient"}
    assert set(np.diff([m.ticks for m in data]).tolist()) == {625}
    assert framer.stats.bad_checksums == 0 and framer.stats.skipped_bytes == 0


def test_device_reset_fault_over_pty_restarts_the_timer():
    """A reset injected by the pty runner: the stream resumes (mode preset continuous) from tick 0."""
    with PtyDevice(Gx3Emulator(streaming=True), "gx3", faults=FaultPlan(reset=(0.4,))) as dev:
        with serial.Serial(dev.path, 115200, timeout=0.02) as port:
            got = exchange(port, b"", 0.8)
    ticks = [f.message.ticks for f in Gx3Framer().feed(got)]
    drops = [i for i in range(1, len(ticks)) if ticks[i] < ticks[i - 1]]
    assert len(drops) == 1 and ticks[drops[0] - 1] > 20_000 and ticks[drops[0]] <= 1_250
    assert set(np.diff(ticks[drops[0]:]).tolist()) == {625}
