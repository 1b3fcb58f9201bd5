"""Simulated devices on pseudo-terminals: the truth simulator behind the byte-level emulators.

:class:`MockDevices` runs one simulated world (:func:`fusion.sim.simulate`) and serves it
through the GX3 (single-byte or MIP) and PHINS (NMEA, Std Bin or both) emulators on ptys, and
optionally the Nortek Vector ADV emulator (fed by the simulation's ADV samples), with optional
fault injection per device. ``polecal mock``, ``polecal demo``, ``polecal deck
--mock`` and the end-to-end tests all use it, so every one of them exercises the live code
path unchanged. The simulation's answer key stays available as :attr:`MockDevices.sim`.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from acq.gx3.emulator import Gx3Emulator
from acq.link.faults import FaultPlan
from acq.link.pty_device import PtyDevice
from acq.mip.emulator import MipEmulator
from acq.nortek.emulator import VectorEmulator
from acq.phins.nmea_emulator import PhinsNmeaEmulator
from acq.phins.stdbin_emulator import PhinsStdbinEmulator
from acq.samples import ImuSamples

__all__ = ["MockDevices"]


def _gx3_emulator(sim, protocol: str, baud: int):
    samples: ImuSamples = sim.gx3
    if samples.q_mu_to_w is None and sim.gx3_clean.q_mu_to_w is not None:  # the device's own AHRS output
        samples = replace(samples, q_mu_to_w=sim.gx3_clean.q_mu_to_w)
    if protocol == "mip":
        rate = 1.0 / float(np.median(np.diff(samples.t_s)))
        return MipEmulator(samples, base_rate_hz=round(rate), baud=baud)
    return Gx3Emulator(samples, baud=baud, decimation=max(1, round(1000.0 / sim.params.gx3_rate_hz)))


class _Tee:
    """One PHINS port carrying both NMEA bursts and Std Bin telegrams."""

    def __init__(self, *emulators):
        self.emulators = emulators
        self.baud = getattr(emulators[0], "baud", 115200)  # the NMEA emulator has no UART model

    def receive(self, data: bytes, now_s: float) -> None:
        for e in self.emulators:
            e.receive(data, now_s)

    def poll(self, now_s: float) -> bytes:
        return b"".join(e.poll(now_s) for e in self.emulators)


def _phins_emulator(sim, protocol: str):
    rate = sim.params.phins_rate_hz
    nmea = lambda: PhinsNmeaEmulator(sim.phins, rate)  # noqa: E731
    stdbin = lambda: PhinsStdbinEmulator(sim.phins, rate, version=3, baud=460800)  # noqa: E731
    return {"nmea": nmea, "stdbin": stdbin, "both": lambda: _Tee(nmea(), stdbin())}[protocol]()


def _adv_emulator(sim, coord_system: str, baud: int) -> VectorEmulator:
    """The Vector streaming the simulation's ADV samples at the simulated rate (probe XYZ truth)."""
    return VectorEmulator(sim.adv, rate_hz=sim.params.adv_rate_hz, coord_system=coord_system, baud=baud)


class MockDevices:
    """Emulated GX3, PHINS and (with ``with_adv``) ADV on ptys, serving one simulation in real time (× ``speed``).

    Parameters
    ----------
    sim : a :class:`fusion.sim.SimResult` (or build one with :meth:`from_scenario`).
    gx3_protocol : ``gx3`` (single-byte) or ``mip``. phins_protocol : nmea, stdbin or both.
    faults : device name (``gx3``, ``phins``, ``adv``) → :class:`acq.link.faults.FaultPlan`.
    speed : simulated seconds per wall second. link_dir : folder of the stable device links.
    record : keep what each emulator sent (:attr:`acq.link.pty_device.PtyDevice.sent`), for tests.
    with_adv : also serve a Nortek Vector (:class:`acq.nortek.emulator.VectorEmulator`) at
        ``paths["adv"]``, at ``adv_baud``, reporting velocity in ``adv_coord_system`` (xyz or beam).
    """

    def __init__(self, sim, *, gx3_protocol: str = "gx3", phins_protocol: str = "nmea",
                 faults: dict[str, FaultPlan] | None = None, speed: float = 1.0, link_dir=None,
                 gx3_baud: int = 115200, record: bool = False, with_adv: bool = False, adv_baud: int = 115200,
                 adv_coord_system: str = "xyz"):
        self.sim = sim
        faults = faults or {}
        starts = [sim.gx3.t_s[0], sim.phins.t_s[0]] + ([sim.adv.t_s[0]] if with_adv else [])
        t0 = float(min(starts))
        self._own_dir = link_dir is None
        self.link_dir = Path(tempfile.mkdtemp(prefix="polecal-mock-") if link_dir is None else link_dir)
        link_dir = self.link_dir
        self.devices = {
            "gx3": PtyDevice(_gx3_emulator(sim, gx3_protocol, gx3_baud), "gx3", faults=faults.get("gx3"),
                             time_offset_s=t0, speed=speed, link_dir=link_dir, record=record),
            "phins": PtyDevice(_phins_emulator(sim, phins_protocol), "phins", faults=faults.get("phins"),
                               time_offset_s=t0, speed=speed, link_dir=link_dir, record=record),
        }
        if with_adv:
            self.devices["adv"] = PtyDevice(_adv_emulator(sim, adv_coord_system, adv_baud), "adv",
                                            faults=faults.get("adv"), time_offset_s=t0, speed=speed,
                                            link_dir=link_dir, record=record)

    @classmethod
    def from_scenario(cls, scenario: str, duration_s: float, seed: int, *, config=None, sim_overrides=None,
                      **options) -> MockDevices:
        from fusion.sim import simulate

        sim = simulate(scenario, duration_s, seed, config=config, **(sim_overrides or {}))
        return cls(sim, **options)

    @property
    def paths(self) -> dict[str, str]:
        """Device name → stable path of its pty link."""
        return {name: dev.path for name, dev in self.devices.items()}

    @property
    def bauds(self) -> dict[str, int]:
        """Device name → the speed (bit/s) its port must be opened at (other speeds garble the bytes)."""
        return {name: getattr(dev.emulator, "baud", None) or 115200 for name, dev in self.devices.items()}

    def start(self) -> MockDevices:
        for dev in self.devices.values():
            dev.start()
        return self

    def stop(self) -> None:
        for dev in self.devices.values():
            dev.stop()
        if self._own_dir:
            shutil.rmtree(self.link_dir, ignore_errors=True)

    def __enter__(self) -> MockDevices:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
