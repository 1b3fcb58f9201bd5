"""Byte-level emulator of a Nortek Vector ADV (optionally with its IMU) streaming binary records.

The emulator has the byte interface every polecal emulator has (:mod:`acq.link.pty_device`):
``receive(data, now_s)`` takes the bytes the host wrote, ``poll(now_s)`` returns the bytes the
instrument has sent by ``now_s``; ``baud`` is the UART rate and ``reset()`` a power cycle. It
is deterministic: the same calls give the same bytes.

What it sends (§4.1), all encoded by :mod:`acq.nortek.codec`: at power-up the hardware, head
and user configuration records (0x05, 0x04, 0x00, in the order of a Vector file) and a
velocity data header (0x12); then, for every sample of the truth simulator's
:class:`acq.samples.AdvSamples` (decimated to the configured rate), a velocity data record
(0x10) at the sample's time ``t_s``, preceded by a system data record (0x11) once a second and
followed, with the IMU option, by an IMU record (0x71) with the same ensemble count holding a
GX3 0xCC reply (accel, rate, mag, orientation matrix, timer; §4.2) from the IMU sample at or
just before ``t_s`` (the first IMU sample when ``t_s`` precedes them all).

Contents. Velocities are the samples' probe-XYZ velocities in the configured coordinate
system: ``xyz`` as they are, ``beam`` as ``T⁻¹ · v_xyz`` with T the beam-to-XYZ matrix the head
configuration carries; ENU needs the instrument's attitude, which AdvSamples do not carry, so
it is refused. Counts are rounded to the velocity scale (1 or 0.1 mm/s) and clipped to int16
(``clipped_samples`` counts the samples that were). Correlations are the samples' (rounded,
0–100 %), amplitudes a constant, pressure the samples' (0.001 dbar). The instrument clock
(BCD, whole seconds) reads ``clock_epoch_s + t``. The system record carries constant battery,
sound speed and temperature, and heading/pitch/roll 0 (a Vector with the IMU option has no
compass, §4.2). Without ``imu_samples`` the IMU is level and still (instrument axes along NED,
specific force −g along z, :data:`acq.gx3.emulator.STATIC_MAG_GAUSS`) with an ideal clock.

Input: the reference material documents no Vector command set (only the ``06 06``
acknowledgement that follows a command reply), so the emulator answers nothing and ignores
every byte it receives (``ignored_bytes`` counts them).
"""

from __future__ import annotations

from collections import deque

import numpy as np
from scipy.spatial.transform import Rotation

from acq.errors import ProtocolError
from acq.gx3.emulator import STATIC_MAG_GAUSS
from acq.gx3.table import TICKS_PER_S, G
from acq.nortek.codec import clock_bcd, encode
from acq.samples import AdvSamples, ImuSamples

__all__ = ["DEFAULT_BEAM2INST", "VectorEmulator"]

DEFAULT_BEAM2INST = ((10905, -5437, -5461), (14, 9497, -9509), (1400, 1411, 1417))
"""Beam-to-XYZ matrix of the emulated head, int16 counts of 1/4096 (a real Vector head's,
VEC 4943, from the OOI sample in ``tests/data/nortek``)."""
AMP_COUNTS = 120
"""Constant beam amplitude sent (counts)."""
_WRAP = 1 << 32
_I16 = 0x7FFF


class VectorEmulator:
    """A Nortek Vector streaming binary data, at byte level.

    Parameters
    ----------
    samples : ADV samples from the truth simulator (probe XYZ, SI).
    rate_hz : output rate; it must be 512 / n Hz (user configuration AvgInterval n, §4.1).
        None: the samples' median spacing (16 Hz for a single sample).
    coord_system : "xyz" or "beam" (see the module docstring; "enu" is refused).
    vel_scale_mm : 1.0 or 0.1 mm/s per count (user configuration Mode bit 4).
    with_imu : send an IMU record after each velocity record.
    imu_samples : GX3 samples for the IMU records (μ frame), or None for a level, still IMU.
    clock_epoch_s : instrument clock (s since the Unix epoch, UTC) at t = 0.
    serial_number, head_serial : identity in the hardware / head configuration (≤ 8 / 12 chars).
    baud : UART rate reported to :class:`acq.link.pty_device.PtyDevice`.
    battery_v, sound_speed_mps, temperature_c : constant system-data values.
    """

    def __init__(self, samples: AdvSamples, *, rate_hz: float | None = None, coord_system: str = "xyz",
                 vel_scale_mm: float = 1.0, with_imu: bool = False, imu_samples: ImuSamples | None = None,
                 clock_epoch_s: float = 1_700_000_000.0, serial_number: str = "VEC 9999",
                 head_serial: str = "VCH 9999", baud: int = 115200, battery_v: float = 13.0,
                 sound_speed_mps: float = 1500.0, temperature_c: float = 10.0):
        t = np.asarray(samples.t_s, dtype=np.float64)
        if t.ndim != 1 or len(t) == 0 or np.any(np.diff(t) <= 0):
            raise ProtocolError("Vector emulator: samples.t_s must be a non-empty increasing (N,) array")
        n = len(t)
        for name, value, shape in (("vel_xyz_mps", samples.vel_xyz_mps, (n, 3)),
                                   ("correlation_pct", samples.correlation_pct, (n, 3)),
                                   ("pressure_dbar", samples.pressure_dbar, (n,))):
            if np.shape(value) != shape:
                raise ProtocolError(f"Vector emulator: samples.{name} must have shape {shape}, "
                                    f"got {np.shape(value)}")
        if coord_system not in ("xyz", "beam"):
            raise ProtocolError(f"Vector emulator: coord_system must be 'xyz' or 'beam' (ENU needs the "
                                f"instrument attitude, which AdvSamples lack), got {coord_system!r}")
        if vel_scale_mm not in (1.0, 0.1):
            raise ProtocolError(f"Vector emulator: vel_scale_mm must be 1.0 or 0.1, got {vel_scale_mm!r}")
        if rate_hz is None:
            rate_hz = 512.0 / round(512.0 * float(np.median(np.diff(t)))) if len(t) > 1 else 16.0
        avg_interval = round(512.0 / rate_hz) if rate_hz > 0 else 0
        if not 1 <= avg_interval <= 0xFFFF or abs(512.0 / avg_interval - rate_hz) > 1e-9 * rate_hz:
            raise ProtocolError(f"Vector emulator: rate_hz {rate_hz!r} is not 512 / n Hz for an integer n")
        self.samples = samples
        self.rate_hz = 512.0 / avg_interval
        self.coord_system = coord_system
        self.vel_scale_mm = float(vel_scale_mm)
        self.with_imu = with_imu
        self.clock_epoch_s = float(clock_epoch_s)
        self.baud = baud
        self._t = t
        self._tolerance_s = 0.5 * float(np.median(np.diff(t))) if len(t) > 1 else 0.0
        for end in (t[0], t[-1]):
            clock_bcd(clock_epoch_s + end)  # the BCD clock must hold the whole run (years 2000–2099)
        self._vel = self._instrument_velocity(np.asarray(samples.vel_xyz_mps, dtype=np.float64))
        corr = np.asarray(samples.correlation_pct, dtype=np.float64)
        self._corr = np.clip(np.rint(corr), 0, 100).astype(np.int64)
        self._pressure = np.clip(np.rint(np.asarray(samples.pressure_dbar, dtype=np.float64) / 0.001),
                                 0, (1 << 24) - 1).astype(np.int64)
        self._imu = _ImuSource(imu_samples) if with_imu else None
        self._system = {"battery_v": battery_v, "sound_speed_mps": sound_speed_mps,
                        "temperature_c": temperature_c}
        self._config = (
            encode("hardware_config", serial_number=serial_number, board_config=4, board_freq=65535,
                   hardware_rev=4, recorder_size=0, status=0, firmware_version="3.36", prolog_fw="    ",
                   prolog_id=32)
            + encode("head_config", head_config=0b111, frequency=6000, head_type=1, head_serial=head_serial,
                     beam2inst=DEFAULT_BEAM2INST, n_beams=3)
            + encode("user_config", t1_transmit_pulse=2, t2_blank=16, t3_receive=7, t4_time_between_pings=44,
                     t5_time_between_bursts=512, n_pings=1, avg_interval=avg_interval, n_beams=3,
                     timing_ctrl_reg=0b110, coord_system=coord_system, n_bins=1, bin_length=7,
                     measurement_interval=1, deployment_name="pole", vel_scale_mm=vel_scale_mm,
                     mode=0b100000, software_version_number=13904, salinity=350, n_burst_samples=0,
                     clock_deploy_s=self.clock_epoch_s + float(t[0])))
        self.clipped_samples = 0
        self.ignored_bytes = 0
        self.resets = 0
        self._tx: deque[tuple[float, bytes]] = deque()
        self._now = -np.inf
        self._power_up(float(t[0]))

    # -- byte interface -----------------------------------------------------------------------
    def receive(self, data: bytes, now_s: float) -> None:
        """Bytes the host wrote: ignored (no command set is documented, module docstring)."""
        self._advance(now_s)
        self.ignored_bytes += len(data)

    def poll(self, now_s: float) -> bytes:
        """Bytes the instrument has sent by ``now_s``."""
        self._advance(now_s)
        out = bytearray()
        while self._tx and self._tx[0][0] <= self._now:
            out += self._tx.popleft()[1]
        return bytes(out)

    def reset(self, now_s: float | None = None) -> None:
        """Power cycle: unsent bytes are lost, the configuration is sent again, the count restarts at 0."""
        now = self._now if now_s is None else max(now_s, self._now)
        self._advance(now)
        self.resets += 1
        self._tx.clear()
        self._power_up(now)

    # -- internals ------------------------------------------------------------------------------
    def _instrument_velocity(self, vel_xyz: np.ndarray) -> np.ndarray:
        """Velocity counts (N, 3) in the configured coordinate system (clipping counted when sent)."""
        if self.coord_system == "beam":
            t_beam_to_xyz = np.asarray(DEFAULT_BEAM2INST, dtype=np.float64) / 4096.0
            vel_xyz = np.linalg.solve(t_beam_to_xyz, vel_xyz.T).T
        return np.rint(vel_xyz / (self.vel_scale_mm * 1e-3))

    def _power_up(self, now: float) -> None:
        self._count = 0
        self._cursor = int(np.searchsorted(self._t, now, side="left"))
        self._next_due = -np.inf
        self._last_system = -np.inf
        header = encode("velocity_header", clock_s=self._clock(now), n_records=0)
        self._tx.append((now, self._config + header))

    def _clock(self, t: float) -> float:
        return self.clock_epoch_s + t

    def _advance(self, now: float) -> None:
        """Queue the records of every sample that has come by ``now``."""
        if now <= self._now:
            return
        self._now = now
        t, period = self._t, 1.0 / self.rate_hz
        end = int(np.searchsorted(t, now, side="right"))
        for i in range(self._cursor, end):
            ti = float(t[i])
            if ti < self._next_due - self._tolerance_s:
                continue  # the instrument decimates to its own rate
            self._next_due = ti + period
            self._tx.append((ti, self._records(i, ti)))
        self._cursor = max(self._cursor, end)

    def _records(self, i: int, ti: float) -> bytes:
        out = b""
        if ti - self._last_system >= 1.0 - 1e-9:
            self._last_system = ti
            out += encode("system", clock_s=self._clock(ti), heading=0, pitch=0, roll=0, error=0, status=0,
                          **self._system)
        counts = self._vel[i]
        clipped = np.clip(counts, -_I16, _I16)
        if np.any(clipped != counts):
            self.clipped_samples += 1
        count = self._count
        self._count = (count + 1) % 256
        out += encode("velocity", count=count, vel=clipped.astype(np.int64), amp=(AMP_COUNTS,) * 3,
                      corr=self._corr[i], pressure_msb=int(self._pressure[i] >> 16),
                      pressure_lsw=int(self._pressure[i] & 0xFFFF))
        if self._imu is not None:
            out += encode("imu", ensemble_count=count, ahrs_id=0xCC, **self._imu.at(ti))
        return out


class _ImuSource:
    """GX3 0xCC values (SI, μ) at a time: the last IMU sample at or before it, or a level, still IMU."""

    def __init__(self, samples: ImuSamples | None):
        self.samples = samples
        if samples is not None:
            self.t = np.asarray(samples.t_s, dtype=np.float64)
            if self.t.ndim != 1 or len(self.t) == 0:
                raise ProtocolError("Vector emulator: imu_samples.t_s must be a non-empty (N,) array")

    def at(self, t: float) -> dict:
        s = self.samples
        if s is None:
            return {"accel_mps2": (0.0, 0.0, -G), "gyro_radps": (0.0, 0.0, 0.0),
                    "mag_gauss": STATIC_MAG_GAUSS, "orientation_matrix": np.eye(3),
                    "ticks": int(np.floor(t * TICKS_PER_S)) % _WRAP}
        i = max(0, int(np.searchsorted(self.t, t, side="right")) - 1)
        matrix = np.eye(3)
        if s.q_mu_to_w is not None:  # M = R_wμ maps NED to μ (acq.gx3.table): the transpose of R(q_μw)
            q = np.asarray(s.q_mu_to_w[i], dtype=np.float64)
            matrix = Rotation.from_quat(q, scalar_first=True).as_matrix().T
        mag = STATIC_MAG_GAUSS if s.mag_gauss is None else np.asarray(s.mag_gauss[i], dtype=np.float64)
        return {"accel_mps2": np.asarray(s.accel_mps2[i], dtype=np.float64),
                "gyro_radps": np.asarray(s.gyro_radps[i], dtype=np.float64), "mag_gauss": mag,
                "orientation_matrix": matrix, "ticks": int(s.ticks[i]) % _WRAP}
