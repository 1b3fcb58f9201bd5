"""configure_gx3 on a GX3 that is already streaming: the stop/idle reply among stream frames in flight.

A host that attaches to a device left streaming opens its port in the middle of a frame. The
single-byte protocol has no sync word (reference/gx3.md §1.1), so a header-valued byte inside
the truncated frame is a frame candidate that the stopped device never completes; the session
must still find the replies to its queries (issue 4: "no reply to idle after 3 attempts").
"""

from __future__ import annotations

import time

import pytest

from acq.device.gx3_session import WrongDeviceError, configure_gx3
from acq.device.streams import Gx3Stream
from acq.errors import DeviceError
from acq.gx3.emulator import Gx3Emulator
from acq.gx3.table import REPLIES
from acq.link.faults import uart_misread
from acq.link.pty_device import PtyDevice
from acq.link.serial_link import SerialLink
from acq.mip.emulator import MipEmulator

RUNS = 20


def _configure(stream: Gx3Stream, link) -> dict:
    return stream.on_connect(link, stream.feed)


def _reconfigure_many(emulator, protocol: str, runs: int = RUNS) -> list[dict]:
    """Open, configure and close the emulator ``runs`` times while it streams, at varied frame phases."""
    infos = []
    with PtyDevice(emulator, "gx3") as device:
        time.sleep(0.1)
        assert emulator.streaming
        for i in range(runs):
            time.sleep(0.0037 * (i % 7))  # each open lands at another phase of the 10 ms frame period
            stream = Gx3Stream(protocol=protocol, rate_hz=100.0)
            link = SerialLink(device.path, 115200, read_timeout_s=0.01, quiet_s=0.0025)
            link.open()
            try:
                infos.append(_configure(stream, link))
            finally:
                link.close()
            assert emulator.streaming
    return infos


def test_reconfigure_single_byte_device_left_streaming():
    emulator = Gx3Emulator(streaming=True, decimation=10, firmware=1127)
    infos = _reconfigure_many(emulator, "auto")
    assert len(infos) == RUNS
    assert all(info["protocol"] == "gx3" and info["rate_hz"] == pytest.approx(100.0) for info in infos)
    assert all(info["firmware"] == "1.1.27" for info in infos)  # firmware=1127 (gx3.md §1.3: 0xE9)


def test_reconfigure_mip_device_left_streaming():
    emulator = MipEmulator(stream_enabled=True)  # 1000 Hz base rate, streaming at 100 Hz
    infos = _reconfigure_many(emulator, "mip")
    assert len(infos) == RUNS
    assert all(info["protocol"] == "mip" and info["rate_hz"] == pytest.approx(100.0) for info in infos)


def test_mip_device_left_streaming_is_detected():
    infos = _reconfigure_many(MipEmulator(stream_enabled=True), "auto", runs=3)
    assert [info["protocol"] for info in infos] == ["mip"] * 3


class _TruncatedStartLink:
    """A link to an emulator (no pty) whose first read starts inside a streamed 0xCC frame.

    The tail begins at a byte 0xCC inside the frame's floats: a false header whose 79-byte frame
    is never completed once the device has stopped — the deterministic form of the failure.
    """

    def __init__(self, emulator: Gx3Emulator, tail: bytes):
        self.emulator, self.tail = emulator, tail
        self.t0 = time.monotonic()

    def _now(self) -> float:
        return time.monotonic() - self.t0

    def write(self, data: bytes) -> None:
        self.emulator.receive(data, self._now())

    def read(self) -> bytes:
        time.sleep(0.002)
        data, self.tail = self.tail + self.emulator.poll(self._now()), b""
        return data


def test_reply_found_behind_a_truncated_frame_with_a_false_header():
    source = Gx3Emulator(streaming=True, line_rate=False)
    frame = source.poll(0.0105)[:REPLIES[0xCC].length]
    assert frame[0] == 0xCC
    inside = frame.index(0xCC, 1)  # the float 0.2 (static magnetometer) holds 0xCC bytes
    emulator = Gx3Emulator(streaming=True)
    stream = Gx3Stream(protocol="auto", rate_hz=100.0)
    info = _configure(stream, _TruncatedStartLink(emulator, frame[inside:]))
    assert info["protocol"] == "gx3" and info["rate_hz"] == pytest.approx(100.0)
    assert emulator.streaming


def test_silent_device_still_fails_with_a_clear_error():
    emulator = Gx3Emulator(streaming=False)
    emulator.receive(b"", 0.0)

    class _Deaf(_TruncatedStartLink):
        def write(self, data: bytes) -> None:  # the device hears nothing
            pass

    with pytest.raises(DeviceError, match="no reply to idle after 3 attempts"):
        configure_gx3(_Deaf(emulator, b""), lambda data: None, Gx3Stream().replies, lambda p: None,
                      name="gx3", protocol="auto", rate_hz=100.0, data_command=0xCC)


class _UartLink:
    """A link to an emulator through a UART model: at another speed than the emulator's, both
    directions are what a receiver at the wrong speed makes of them (acq.link.faults.uart_misread)."""

    def __init__(self, emulator, baud: int):
        self.emulator, self.baud, self.writes = emulator, baud, []
        self.t0 = time.monotonic()

    def _now(self) -> float:
        return time.monotonic() - self.t0

    def write(self, data: bytes) -> None:
        self.writes.append(data)
        self.emulator.receive(uart_misread(data, self.baud, self.emulator.baud), self._now())

    def read(self) -> bytes:
        time.sleep(0.005)
        return uart_misread(self.emulator.poll(self._now()), self.emulator.baud, self.baud)

    def set_baud(self, baud: int) -> None:
        self.baud = baud


def test_another_device_on_the_port_is_named_and_sent_nothing():
    from acq.phins.nmea_emulator import PhinsNmeaEmulator
    from fusion.sim import simulate

    emulator = PhinsNmeaEmulator(simulate("deck", 5, 1).phins, 20.0)
    emulator.baud = 115200
    link = _UartLink(emulator, 115200)
    with pytest.raises(WrongDeviceError, match=r"PHINS NMEA \(\$HEHDT.* is on this port, not a GX3"):
        configure_gx3(link, lambda data: None, Gx3Stream().replies, lambda p: None,
                      name="gx3", protocol="auto", rate_hz=100.0, data_command=0xCC)
    assert link.writes == []
    info = Gx3Stream().on_connect(_UartLink(emulator, 115200), lambda data: None)  # the stream records on
    assert info["configured"] is False and info["found"].startswith("PHINS NMEA")


def test_a_gx3_at_another_speed_is_found_and_configured():
    emulator = Gx3Emulator(baud=460800)
    link = _UartLink(emulator, 115200)
    stream = Gx3Stream(protocol="auto", rate_hz=100.0)
    info = stream.on_connect(link, stream.feed)
    assert info["configured"] and info["baud_found"] == 460800 and info["baud_configured"] == 115200
    assert info["protocol"] == "gx3" and info["rate_hz"] == pytest.approx(100.0)
    assert link.baud == 460800 and emulator.streaming
