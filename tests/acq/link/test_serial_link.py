"""Serial links over real pseudo-terminals: clear open errors, unplug → reconnect, reconnect on request,
baud detection."""

import os
import threading
import time

import pytest

from acq.errors import DeviceError
from acq.link.pty_device import PtyDevice
from acq.link.serial_link import SerialLink, autodetect_baud
from tests.acq.link.test_pty_device import EchoEmulator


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


def test_reconnect_closes_and_reopens_now_with_the_usual_events():
    events, connects = [], []
    with PtyDevice(EchoEmulator(), "echo") as dev:
        link = SerialLink(dev.path, on_event=events.append, on_connect=lambda lk: connects.append(lk.is_open))
        link.open()
        assert b"\x55" in read_for(link, 0.1)
        assert link.reconnect() is True
        assert link.is_open and link.connects == 2 and link.disconnects == 1
        assert b"\x55" in read_for(link, 0.1)
        link.close()
    assert [e.kind for e in events] == ["connect", "disconnect", "connect"]
    assert events[1].detail == "reconnect requested"
    assert connects == [True, True]  # on_connect ran after each open, with the port open


def test_reconnect_ignores_the_back_off_and_reports_a_missing_device():
    events = []
    with PtyDevice(EchoEmulator(), "echo") as dev:
        link = SerialLink(dev.path, backoff_s=(30.0, 30.0), on_event=events.append)
        link.open()
        dev.unplug()
        read_for(link, 0.2)
        assert not link.is_open and not link.ensure_open()  # the back-off holds it for 30 s
        assert link.reconnect() is False  # tried at once, and still gone
        assert events[-1].kind == "open_failed" and "no such device" in events[-1].detail
        dev.replug()
        assert not link.ensure_open()  # the failed attempt restarted the 30 s back-off
        assert link.reconnect() is True and link.is_open
        assert b"\x55" in read_for(link, 0.1)
        link.close()


def test_reconnect_from_another_thread_while_the_owner_reads():
    events, errors, got = [], [], bytearray()
    with PtyDevice(EchoEmulator(), "echo") as dev:
        link = SerialLink(dev.path, quiet_s=0.0025, on_event=events.append)
        link.open()
        stop = threading.Event()

        def reader():
            try:
                while not stop.is_set():
                    link.ensure_open()
                    got.extend(link.read())
            except Exception as exc:  # noqa: BLE001 — any exception here is the failure under test
                errors.append(exc)

        thread = threading.Thread(target=reader)
        thread.start()
        try:
            for _ in range(5):
                time.sleep(0.05)
                assert link.reconnect() is True
            n_before = len(got)
            time.sleep(0.1)
        finally:
            stop.set()
            thread.join(2.0)
            link.close()
    assert not errors
    assert len(got) > n_before  # still reading after the last reconnect
    assert [e.kind for e in events] == ["connect"] + ["disconnect", "connect"] * 5
    assert all(e.detail == "reconnect requested" for e in events if e.kind == "disconnect")
