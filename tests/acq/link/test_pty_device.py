"""The pty runner: a real pyserial client talks to an emulator; unplug/replug; baud mismatch."""

import time

import pytest
import serial

from acq.link.faults import FaultInjector, FaultPlan
from acq.link.pty_device import PtyDevice


class EchoEmulator:
    """Replies to every byte with byte + 1 and sends a 0x55 every 10 ms of device time."""

    baud = 115200

    def __init__(self):
        self.reply = bytearray()
        self.next_tick = 0.0
        self.resets = 0

    def receive(self, data, now_s):
        self.reply += bytes((b + 1) % 256 for b in data)

    def poll(self, now_s):
        out = bytes(self.reply)
        self.reply.clear()
        while self.next_tick <= now_s:
            out += b"\x55"
            self.next_tick += 0.01
        return out

    def reset(self):
        self.resets += 1


def read_for(port, seconds):
    end, got = time.monotonic() + seconds, bytearray()
    while time.monotonic() < end:
        got += port.read(4096)
    return bytes(got)


def test_pyserial_client_round_trip():
    with PtyDevice(EchoEmulator(), "echo") as dev:
        with serial.Serial(dev.path, 115200, timeout=0.05) as port:
            port.write(b"\x01\x02\x03")
            got = read_for(port, 0.3)
    assert b"\x02\x03\x04" in got
    assert 15 <= got.count(b"\x55") <= 40


def test_unplug_makes_reads_fail_and_replug_restores():
    with PtyDevice(EchoEmulator(), "echo") as dev:
        port = serial.Serial(dev.path, 115200, timeout=0.05)
        assert read_for(port, 0.1)
        dev.unplug()
        with pytest.raises((serial.SerialException, OSError)):
            for _ in range(20):
                port.read(100)
                time.sleep(0.01)
        port.close()
        with pytest.raises(serial.SerialException):
            serial.Serial(dev.path, 115200)
        dev.replug()
        with serial.Serial(dev.path, 115200, timeout=0.05) as port:
            assert b"\x55" in read_for(port, 0.2)


def test_baud_mismatch_garbles():
    with PtyDevice(EchoEmulator(), "echo") as dev:
        with serial.Serial(dev.path, 9600, timeout=0.05) as port:
            got = read_for(port, 0.3)
    assert got and got.count(b"\x55") < len(got) * 0.5


def test_fault_injector_records_damage_and_resets():
    plan = FaultPlan.parse("drop=0.01,flip=0.01,reset=0.5,seed=3")
    inj = FaultInjector(plan)
    data = bytes(range(256)) * 40
    out = inj.apply(data, 0.0)
    assert len(out) == len(data) - inj.counts["dropped"]
    assert inj.counts["flipped"] > 0 and inj.counts["dropped"] > 0
    damaged = set(inj.damaged)
    # every undamaged byte survives in order
    kept = bytes(b for i, b in enumerate(data) if i not in damaged)
    assert _is_subsequence(kept, out)
    assert inj.due_resets(0.4) == 0 and inj.due_resets(0.6) == 1 and inj.due_resets(9) == 0


def _is_subsequence(small, big):
    it = iter(big)
    return all(b in it for b in small)


def test_fault_plan_errors_name_the_item():
    with pytest.raises(Exception, match="bogus"):
        FaultPlan.parse("bogus=1")
    with pytest.raises(Exception, match="probability"):
        FaultPlan.parse("drop=2")
