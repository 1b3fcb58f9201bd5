"""Write a simulation straight into a polecal log: the bytes the devices would send, stamped with
the simulated host arrival times — no pseudo-terminals, no waiting in real time.

The log holds what ``polecal log`` would have recorded of the same world (``/gx3/raw`` with
0xCC frames, ``/phins/raw`` with NMEA bursts and/or Std Bin telegrams, ``/adv/raw`` with the
Nortek Vector's binary records from :class:`acq.nortek.emulator.VectorEmulator` — its
power-up configuration, then a velocity record per sample and a system record each second —
read at the simulated ADV arrival times, ``/polecal/config``),
so every offline command can be run on hours of simulated dive in seconds. A stall in the
simulated delivery makes several frames arrive together: they become one read, as on a port.
Log times are the simulated host times shifted onto the PHINS UTC epoch.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from acq.gx3.batch import encode_frames
from acq.log.writer import LogWriter
from acq.nortek.emulator import VectorEmulator
from acq.phins.nmea_emulator import PhinsNmeaEmulator, nmea_burst
from acq.phins.stdbin_emulator import PhinsStdbinEmulator
from calib import frames

__all__ = ["write_sim_log"]

GX3_FRAME = "accel_rate_mag_orient"  # 0xCC, what polecal asks a single-byte GX3 to stream


def _reads(host_s: np.ndarray, chunks: list[bytes]):
    """Group chunks that arrive at the same host time into one read each: (time, bytes)."""
    start = 0
    for end in [*np.flatnonzero(np.diff(host_s) > 0) + 1, len(host_s)]:
        yield float(host_s[start]), b"".join(chunks[start:end])
        start = end


def _gx3_chunks(sim) -> list[bytes]:
    g = sim.gx3
    q = g.q_mu_to_w if g.q_mu_to_w is not None else sim.gx3_clean.q_mu_to_w
    M = np.transpose(frames.quat_to_matrix(q), (0, 2, 1))  # v_μ = M·v_NED (reference/gx3.md §1.2)
    mag = g.mag_gauss if g.mag_gauss is not None else np.zeros_like(g.gyro_radps)
    data = encode_frames(GX3_FRAME, accel_mps2=g.accel_mps2, gyro_radps=g.gyro_radps, mag_gauss=mag,
                         orientation_matrix=M, ticks=g.ticks.astype(np.uint32))
    size = len(data) // len(g.t_s)
    return [data[i:i + size] for i in range(0, len(data), size)]


def _phins_chunks(sim, protocol: str) -> list[bytes]:
    rate = sim.params.phins_rate_hz
    nmea = PhinsNmeaEmulator(sim.phins, rate) if protocol in ("nmea", "both") else None
    stdbin = PhinsStdbinEmulator(sim.phins, rate, version=3, baud=460800) if protocol in ("stdbin", "both") else None
    chunks = []
    for k in range(len(sim.phins.t_s)):
        chunk = b""
        if nmea is not None:
            chunk += nmea_burst(nmea.epoch_values(k), nmea.sentences)
        if stdbin is not None:
            chunk += stdbin.frame(k)
        chunks.append(chunk)
    return chunks


def _adv_reads(sim, epoch_s: float):
    """(host time, bytes) of each read of the Vector's port: the emulator polled at every arrival
    time of an ADV sample (several samples held by a stall come out in one read)."""
    emulator = VectorEmulator(sim.adv, rate_hz=sim.params.adv_rate_hz, clock_epoch_s=epoch_s)
    for t in np.unique(sim.host_time_s["adv"]):
        data = emulator.poll(float(t))
        if data:
            yield float(t), data


def write_sim_log(sim, path: str | Path, *, phins_protocol: str = "nmea", config: dict | None = None,
                  overwrite: bool = False, adv: bool = True, progress: Callable[[float], None] | None = None) -> Path:
    """Write ``sim`` (a :class:`fusion.sim.SimResult`) as a raw-channel polecal log at ``path``
    (``adv``: with the ADV's ``/adv/raw``; its rate must be 512 / n Hz, as a Vector's is);
    ``progress`` is called now and then with the fraction of the reads written."""
    epoch_s = float(sim.phins.utc_s[0] - sim.phins.t_s[0])
    to_ns = lambda t: int(round((t + epoch_s) * 1e9))  # noqa: E731
    streams = [("gx3", sim.host_time_s["gx3"], _gx3_chunks(sim)),
               ("phins", sim.host_time_s["phins"], _phins_chunks(sim, phins_protocol))]
    reads = [(t, device, data) for device, host, chunks in streams for t, data in _reads(host, chunks)]
    if adv and len(sim.adv):
        reads += [(t, "adv", data) for t, data in _adv_reads(sim, epoch_s)]
    reads.sort()
    with LogWriter(path, overwrite=overwrite, fsync=False) as writer:
        if config is not None:
            writer.write_config(config, to_ns(reads[0][0]))
        for k, (t, device, data) in enumerate(reads):
            writer.write_raw(device, data, to_ns(t))
            if progress is not None and k % 4096 == 0:
                progress(k / len(reads))
    return Path(path)
