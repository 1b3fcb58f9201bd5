"""Serial links over real pseudo-terminals: clear open errors, unplug → reconnect, baud detection."""

import os
import time

import pytest

from acq.errors import DeviceError
from acq.pty_device import PtyDevice
from acq.serial_link import SerialLink, autodetect_baud
from tests.test_pty_device import EchoEmulator


def read_for(link, seconds):
    end, got = time.monotonic() + seconds, bytearray()
    while time.monotonic() < end:
        link.ensure_open()
        got += link.read()
    return bytes(got)


def test_missing_port_names_it(tmp_path):
    path = str(tmp_path / "ttyNOPE")
    with pytest.raises(DeviceError, match="ttyNOPE: no such device"):
        SerialLink(path).open()


def test_busy_port_is_reported():
    with PtyDevice(EchoEmulator(), "echo") as dev:
        first = SerialLink(dev.path)
        first.open()
        try:
            with pytest.raises(DeviceError, match="busy"):
                SerialLink(dev.path).open()
        finally:
            first.close()


@pytest.mark.skipif(os.geteuid() == 0, reason="root can open any file")
def test_permission_denied_is_reported(tmp_path):
    path = tmp_path / "locked"
    path.write_bytes(b"")
    path.chmod(0)
    with pytest.raises(DeviceError, match="permission denied"):
        SerialLink(str(path)).open()


def test_unplug_then_replug_reconnects_within_two_seconds():
    events, connects = [], []
    with PtyDevice(EchoEmulator(), "echo") as dev:
        link = SerialLink(dev.path, on_event=events.append, on_connect=lambda lk: connects.append(time.monotonic()))
        link.open()
        assert b"\x55" in read_for(link, 0.2)
        dev.unplug()
        read_for(link, 0.3)
        assert not link.is_open and link.disconnects == 1
        t_back = time.monotonic()
        dev.replug()
        got = read_for(link, 2.0)
        assert link.is_open and b"\x55" in got
        assert connects[-1] - t_back < 2.0
        link.close()
    kinds = [e.kind for e in events]
    assert kinds[0] == "connect" and "disconnect" in kinds and kinds.count("connect") == 2


def test_loop_url_round_trip():
    link = SerialLink("loop://")
    link.open()
    link.write(b"hello")
    assert read_for(link, 0.1) == b"hello"
    link.close()


def test_autodetect_baud_finds_the_device_speed():
    emulator = EchoEmulator()
    emulator.baud = 230400
    with PtyDevice(emulator, "echo") as dev:
        baud = autodetect_baud(dev.path, lambda data: data.count(b"\x55") >= 5, listen_s=0.3)
    assert baud == 230400
