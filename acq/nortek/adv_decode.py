"""A Nortek Vector's raw channel (``/adv/raw`` reads) → velocity samples with host and device times.

Offline counterpart of the live stream (DESIGN.md §7): the reads are batch-decoded by
:func:`acq.nortek.batch.decode_capture` (the streaming framer's own rules), a window of reads
at a time — bytes of a record cut by the window edge wait for the next window, so windows
decode to the same records as the whole capture.

Each velocity record (0xA5 0x10) is stamped with the host time of the read holding its last
byte, and with a device time ``n / fs`` (DESIGN.md §4): ``fs = 512 / AvgInterval`` of the last
user configuration, ``n`` the 8-bit ensemble count unwrapped. The count wraps every
``256 / fs`` s (16 s at 16 Hz), so the unwrap is host-assisted: since latency ≥ 0, the device
time of a record is at most ``t_host − floor``, with ``floor`` the running lower envelope of
``t_host − t_dev`` (allowed to rise by :data:`MAX_SKEW` per second, the clock rate difference
bound, plus half a sample). ``n`` is the largest value ≡ count (mod 256) after the previous
``n`` within that bound — right across data loss of any length, and across host stalls
shorter than a wrap period. A power-up record (hardware/head/user configuration, velocity
header) after velocity data starts a new epoch: the count restarts, the device time with it,
so the clock discipline re-anchors. Until a user configuration is seen, ``fs`` and the
coordinates are the caller's (from the config), or unknown: device time NaN (host time only).

Velocities are returned in probe XYZ: as sent when the instrument reports ``xyz``, ``T·v``
with the head configuration's beam-to-XYZ matrix for ``beam``; ENU (which needs the
instrument's attitude) and records before any configuration give NaN rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from acq.message import FramerStats
from acq.nortek.batch import decode_capture
from acq.nortek.codec import VelocityContext
from acq.nortek.framer import scan

__all__ = ["MAX_SKEW", "AdvDecoder", "AdvRows"]

MAX_SKEW = 5e-4
"""Largest rate difference of the ADV clock against the host clock (500 ppm), s/s."""
COUNT_MODULUS = 256
_POWER_UP = ("hardware_config", "head_config", "user_config", "velocity_header")


@dataclass(frozen=True)
class AdvRows:
    """Decoded velocity records: ``host_s`` (M,) s, ``t_dev_s`` (M,) s (NaN: unknown),
    ``vel_xyz_mps`` (M, 3) m/s probe XYZ (NaN: not convertible), ``corr_pct`` (M, 3) %,
    ``pressure_dbar`` (M,)."""

    host_s: np.ndarray
    t_dev_s: np.ndarray
    vel_xyz_mps: np.ndarray
    corr_pct: np.ndarray
    pressure_dbar: np.ndarray

    def __len__(self) -> int:
        return len(self.host_s)

    def select(self, rows) -> AdvRows:
        """The rows ``rows`` (mask, indices or slice)."""
        return AdvRows(*(getattr(self, n)[rows] for n in _ROW_FIELDS))

    @property
    def usable(self) -> np.ndarray:
        """(M,) bool: rows with a probe-XYZ velocity."""
        return np.isfinite(self.vel_xyz_mps).all(axis=1)

    @classmethod
    def concatenate(cls, parts: list[AdvRows]) -> AdvRows:
        """Rows of ``parts`` in order."""
        if not parts:
            return cls(np.empty(0), np.empty(0), np.empty((0, 3)), np.empty((0, 3)), np.empty(0))
        return cls(*(np.concatenate([getattr(p, n) for p in parts]) for n in _ROW_FIELDS))


_ROW_FIELDS = ("host_s", "t_dev_s", "vel_xyz_mps", "corr_pct", "pressure_dbar")


class AdvDecoder:
    """Feed reads (:meth:`feed`), take the records decoded so far (:meth:`decode`); module docstring.

    fs_hz, coord_system : the sampling rate (Hz) and velocity coordinates ("xyz", "beam", "enu")
    the instrument was set to, used until its own user configuration is seen in the stream (a
    log started after the Vector's power-up holds none); None: unknown.
    """

    def __init__(self, fs_hz: float | None = None, coord_system: str | None = None):
        self._buf = bytearray()
        self._ends: list[int] = []    # end offset (exclusive) in _buf of each buffered read
        self._hosts: list[float] = []
        self.context = VelocityContext(coord_system=coord_system or "unknown")
        self.fs_hz = math.nan if fs_hz is None else float(fs_hz)
        self.beam_to_xyz: np.ndarray | None = None
        self.stats = FramerStats()
        self.epochs = 0
        self._n: int | None = None      # unwrapped count of the epoch's last record
        self._count = 0
        self._host = 0.0
        self._floor = 0.0

    @property
    def buffered(self) -> int:
        """Bytes fed and not yet decoded."""
        return len(self._buf)

    def feed(self, host_s: float, data: bytes) -> None:
        """One read of the port: ``data`` as read, received at ``host_s`` (s)."""
        if data:
            self._buf += data
            self._ends.append(len(self._buf))
            self._hosts.append(float(host_s))

    def decode(self, final: bool = False) -> AdvRows:
        """Records complete in the reads fed so far (``final``: also decide the trailing bytes)."""
        buf = bytes(self._buf)
        _, cut = scan(buf, 0, FramerStats(), final=final)
        cap = decode_capture(buf[:cut], self.context)
        self.stats.bytes_in += cut
        self.stats.skipped_bytes += cap.stats.skipped_bytes
        self.stats.bad_checksums += cap.stats.bad_checksums
        self.stats.frames.update(cap.stats.frames)
        self.context = cap.context
        ends = np.asarray(self._ends, dtype=np.int64)
        vel = cap.velocity
        host = np.asarray(self._hosts)[np.searchsorted(ends, vel["offset"] + 23, side="right")] \
            if len(vel) else np.empty(0)
        frames = sorted(cap.frames, key=lambda f: f.offset)
        t_dev = np.full(len(vel), np.nan)
        xyz = np.full((len(vel), 3), np.nan)
        k = 0
        for i in range(len(vel)):
            while k < len(frames) and frames[k].offset < vel["offset"][i]:
                self._power_up(frames[k].message)
                k += 1
            t_dev[i] = self._unwrap(int(vel["count"][i]), float(host[i]))
            system = vel["coord_system"][i]
            if system == "xyz":
                xyz[i] = vel["vel_mps"][i]
            elif system == "beam" and self.beam_to_xyz is not None:
                xyz[i] = self.beam_to_xyz @ vel["vel_mps"][i]
        for frame in frames[k:]:
            self._power_up(frame.message)
        keep = len(self._ends) - int(np.searchsorted(ends, cut, side="right"))
        self._buf = self._buf[cut:]
        self._ends = [e - cut for e in self._ends[len(self._ends) - keep:]]
        self._hosts = self._hosts[len(self._hosts) - keep:]
        return AdvRows(host, t_dev, xyz, vel["corr_pct"].astype(float), vel["pressure_dbar"].astype(float))

    def _power_up(self, message) -> None:
        if message.type not in _POWER_UP:
            return
        self._n = None  # the instrument (re)started: a new epoch
        if message.type == "head_config":
            self.beam_to_xyz = np.asarray(message.fields["beam2inst_matrix"], dtype=float)
        elif message.type == "user_config":
            fs = message.fields.get("fs_hz")
            if fs is not None and math.isfinite(fs) and fs > 0:
                self.fs_hz = float(fs)

    def _unwrap(self, count: int, host: float) -> float:
        """Device time (s) of a record with ``count`` received at ``host`` (module docstring)."""
        fs = self.fs_hz
        if not math.isfinite(fs):
            return math.nan
        if self._n is None:
            self._n = count
            self.epochs += 1
            self._floor = host - count / fs
        else:
            rise = MAX_SKEW * max(host - self._host, 0.0)
            base = self._n + ((count - self._count) % COUNT_MODULUS or COUNT_MODULUS)
            bound = (host - self._floor + rise + 0.5 / fs) * fs
            self._n = base + COUNT_MODULUS * max(0, math.floor((bound - base) / COUNT_MODULUS))
            self._floor = min(self._floor + rise, host - self._n / fs)
        self._count, self._host = count, host
        return self._n / fs
