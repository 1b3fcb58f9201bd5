"""acq.device.port_probe recognises each protocol in real device captures (tests/data, with their READMEs),
and nothing in what a UART at the wrong speed makes of them (acq.link.faults.uart_misread)."""

from __future__ import annotations

import numpy as np
import pytest

from acq.device.port_probe import DEVICE_BAUDS, identify
from acq.link.faults import uart_misread
from tests.paths import TEST_DATA

DATA = TEST_DATA


def _nmea() -> bytes:  # the vectors keep LF only; the wire has CR LF
    return b"".join(line.rstrip() + b"\r\n" for line in (DATA / "nmea" / "phins_samples.txt").read_bytes().splitlines())


def _gx3() -> bytes:
    """Single-byte GX3 0xCC replies from polecal's emulator (no public capture of that protocol is kept)."""
    from acq.gx3.emulator import Gx3Emulator
    from fusion.sim import simulate

    emulator = Gx3Emulator(simulate("deck", 2, 1).gx3, streaming=True)
    return b"".join(emulator.poll(t) for t in np.arange(0.0, 1.5, 0.01))


CAPTURES = {
    "mip": lambda: (DATA / "mip" / "mip_static.bin").read_bytes(),
    "nmea": _nmea,
    "stdbin": lambda: (DATA / "stdbin" / "log_STDBIN_V3.log").read_bytes(),
    "nortek": lambda: (DATA / "nortek" / "vector_data_imu01_slice.bin").read_bytes(),
    "gx3": _gx3,
}
DEVICE = {"mip": "gx3", "gx3": "gx3", "nmea": "phins", "stdbin": "phins", "nortek": "adv"}


@pytest.mark.parametrize("protocol", sorted(CAPTURES))
def test_each_capture_is_recognised(protocol):
    finding = identify(CAPTURES[protocol]())
    assert finding.protocol is not None and finding.protocol.name == protocol
    assert finding.device == DEVICE[protocol] and finding.coverage > 0.9 and not finding.garbage


@pytest.mark.parametrize("protocol", sorted(CAPTURES))
def test_a_capture_read_at_a_wrong_speed_is_garbage(protocol):
    data = CAPTURES[protocol]()[:4096]
    line = DEVICE_BAUDS[DEVICE[protocol]][0]
    for read in (baud for baud in (9600, 19200, 57600, 115200, 230400, 460800, 921600) if baud != line):
        misread = uart_misread(data, line, read)
        finding = identify(misread)
        assert finding.protocol is None, (protocol, read, finding.describe())
        assert finding.garbage or len(misread) < 64


def test_nmea_finding_names_the_sentences():
    assert identify(_nmea()).describe().startswith("PHINS NMEA ($")


def test_silence_and_noise():
    assert identify(b"").describe() == "no byte" and not identify(b"").garbage
    noise = np.random.default_rng(3).integers(0, 256, 20_000, dtype=np.uint8).tobytes()
    finding = identify(noise)
    assert finding.protocol is None and finding.garbage


def test_uart_misread_closed_forms():
    data = bytes(range(256))
    assert uart_misread(data, 115200, 115200) == data
    # At half the speed a receiver takes line bits 3, 5, …, 17 as data and 19 — the next byte's
    # stop bit — as its stop: one 0xFF for every two 0xFF sent.
    assert uart_misread(b"\xff" * 10, 230400, 115200) == b"\xff" * 5
    # At twice the speed a 0x00 byte's nine low bits hold the receiver's stop sample: a framing
    # error (NUL), and the receiver waits for the stop bit: one NUL per byte.
    assert uart_misread(b"\x00" * 10, 115200, 230400) == b"\x00" * 10
