"""Byte-level PHINS emulator streaming Std Bin navigation frames from :class:`acq.samples.NavSamples`.

Listen-only, like a PHINS output port configured for Std Bin: :meth:`PhinsStdbinEmulator.receive`
ignores what the host writes and :meth:`~PhinsStdbinEmulator.poll` returns the frames due by
``now_s``. Frame ``k`` describes the latest sample at or before ``t_s[0] + k / rate_hz`` and is
sent ``latency_s`` later. Values go back from polecal conventions to the PHINS ones through the
codec's table (:func:`acq.phins.stdbin_codec.encode`), so emulator → framer → fields is a round trip.

What each block carries (NavSamples is in b = forward/starboard/down and NED, DESIGN.md §3):

* attitude, heading/roll/pitch rates (ZYX Euler-angle kinematics of ``rates_b_radps``), body
  rates, raw body rates (+ Earth rate ``R_bwᵀ [Ω cos φ, 0, −Ω sin φ]``), specific force (raw
  acceleration, and in NED), gravity-compensated acceleration (``f_b + R_bwᵀ [0, 0, g]``),
  position (altitude = −depth, geoid reference), NED and body velocity, course/speed over
  ground, quaternion ``q_bw``, system date and validity time from ``utc_s``;
* ``ins_user_status`` is ``user_status`` (default fine alignment + navigation, phins.md §1.7);
* every other field (standard deviations, other status words, external sensors) is zero, and
  block validity times are the frame's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from acq.errors import DeviceError
from acq.phins.stdbin_codec import encode
from acq.phins.stdbin_table import Block, Si, layout_for_blocks
from acq.samples import NavSamples

__all__ = ["DEFAULT_BLOCKS", "EARTH_RATE_RADPS", "PhinsStdbinEmulator"]

DEFAULT_BLOCKS = ("attitude_heading", "rotation_rate_vessel_frame", "position", "speed_geographic_frame",
                  "system_date", "ins_user_status", "attitude_quaternion", "raw_acceleration_vessel_frame")
EARTH_RATE_RADPS = 7.292115e-5  # WGS84
USER_STATUS_NAVIGATING = (1 << 28) | (1 << 29)  # FINE_ALIGNMENT | NAVIGATION (phins.md §1.7)
_TIME_EPS_S = 1e-9


def _dcm_bw(roll, pitch, heading) -> np.ndarray:
    """R_bw (N, 3, 3) = Rz(heading) Ry(pitch) Rx(roll) (DESIGN.md §3)."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    ch, sh = np.cos(heading), np.sin(heading)
    return np.stack([
        np.stack([ch * cp, ch * sp * sr - sh * cr, ch * sp * cr + sh * sr], axis=-1),
        np.stack([sh * cp, sh * sp * sr + ch * cr, sh * sp * cr - ch * sr], axis=-1),
        np.stack([-sp, cp * sr, cp * cr], axis=-1)], axis=-2)


def _quat_bw(roll, pitch, heading) -> np.ndarray:
    """q_bw (N, 4) [w, x, y, z] = qz(heading) ⊗ qy(pitch) ⊗ qx(roll), with w ≥ 0."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    ch, sh = np.cos(heading / 2), np.sin(heading / 2)
    q = np.stack([ch * cp * cr + sh * sp * sr, ch * cp * sr - sh * sp * cr,
                  ch * sp * cr + sh * cp * sr, sh * cp * cr - ch * sp * sr], axis=-1)
    return np.where(q[:, :1] < 0, -q, q)


def _civil_from_days(days: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(year, month, day) of days since 1970-01-01 (H. Hinnant's ``civil_from_days``)."""
    z = days + 719468
    era = z // 146097
    doe = z - era * 146097
    yoe = (doe - doe // 1460 + doe // 36524 - doe // 146096) // 365
    doy = doe - (365 * yoe + yoe // 4 - yoe // 100)
    mp = (5 * doy + 2) // 153
    day = doy - (153 * mp + 2) // 5 + 1
    month = np.where(mp < 10, mp + 3, mp - 9)
    return yoe + era * 400 + (month <= 2), month, day


class PhinsStdbinEmulator:
    """A PHINS sending Std Bin frames of ``blocks`` at ``rate_hz``, protocol ``version`` 2–5.

    Parameters
    ----------
    samples : the navigation truth, polecal conventions.
    rate_hz : output rate (Hz).
    version : Std Bin protocol version.
    blocks : block names (:mod:`acq.phins.stdbin_table`), any group; extended blocks need v ≥ 3.
    baud : line rate the output must fit in (10 bits per byte); ``DeviceError`` otherwise.
    latency_s : delay between a frame's validity time and its transmission (s).
    user_status : INS user status word sent in ``ins_user_status``.
    gravity_mps2 : gravity used for the gravity-compensated acceleration blocks.
    """

    def __init__(self, samples: NavSamples, rate_hz: float, version: int = 3,
                 blocks: Sequence[str] = DEFAULT_BLOCKS, *, baud: int = 115200, latency_s: float = 0.0,
                 user_status: int = USER_STATUS_NAVIGATING, gravity_mps2: float = 9.80665):
        if not rate_hz > 0:
            raise DeviceError(f"PHINS Std Bin emulator: rate_hz must be > 0, got {rate_hz!r}")
        if len(samples) == 0:
            raise DeviceError("PHINS Std Bin emulator: NavSamples is empty")
        try:
            self.layout = layout_for_blocks(version, blocks)
        except KeyError as exc:
            raise DeviceError(f"PHINS Std Bin emulator: {exc.args[0]}") from None
        if rate_hz * self.layout.size * 10 > baud:
            raise DeviceError(f"PHINS Std Bin emulator: {self.layout.size}-byte frames at {rate_hz:g} Hz "
                              f"need {rate_hz * self.layout.size * 10:,.0f} baud, more than {baud}")
        self.samples = samples
        self.rate_hz = float(rate_hz)
        self.version = version
        self.blocks = tuple(b.name for b in self.layout.blocks)
        self.baud = baud
        self.latency_s = float(latency_s)
        self.user_status = int(user_status)
        self.counter = 0
        self._next = 0  # index of the next frame to send
        self._t0 = float(samples.t_s[0])
        self._columns = self._si_columns(samples, gravity_mps2)

    # -- byte interface ---------------------------------------------------------------------
    def receive(self, data: bytes, now_s: float) -> None:
        """Bytes written by the host: ignored (the Std Bin output port only talks)."""

    def poll(self, now_s: float) -> bytes:
        """Every frame due by ``now_s`` (s, the samples' time base) not sent yet."""
        out = bytearray()
        t_s = self.samples.t_s
        while True:
            t_frame = self._t0 + self._next / self.rate_hz
            if t_frame + self.latency_s > now_s or t_frame > t_s[-1] + _TIME_EPS_S:
                return bytes(out)
            i = int(np.searchsorted(t_s, t_frame + _TIME_EPS_S, side="right")) - 1
            out += self.frame(i)
            self._next += 1

    def reset(self) -> None:
        """A device reset: the frame counter starts again from 0."""
        self.counter = 0

    @property
    def done(self) -> bool:
        """Whether every sample time has been sent."""
        return self._t0 + self._next / self.rate_hz > self.samples.t_s[-1] + _TIME_EPS_S

    # -- frames -----------------------------------------------------------------------------
    def fields(self, i: int) -> dict:
        """polecal fields (SI) of the frame describing sample ``i``, as the decoder will return them."""
        out = {"validity_time_s": self._columns["validity_time_s"][i], "counter": self.counter}
        for block in self.layout.blocks:
            for s in block.si:
                if not s.derived:
                    out[s.name] = self._value(block, s, i, out["validity_time_s"])
        return out

    def frame(self, i: int) -> bytes:
        """One Std Bin frame describing sample ``i`` (advances the counter)."""
        data = encode(self.fields(i), self.blocks, version=self.version)
        self.counter = (self.counter + 1) & 0xFFFFFFFF
        return data

    def _value(self, block: Block, s: Si, i: int, validity_time_s: float):
        column = self._columns.get(s.name)
        if column is not None:
            value = column[i]
            return tuple(float(x) for x in value) if np.ndim(value) else value.item()
        if s.kind == "ticks":
            return validity_time_s
        if s.name == "ins_user_status":
            return self.user_status
        first = block.field(s.sources[0])
        if first.kind == "bytes":
            return bytes(first.size)
        zero = 0 if first.kind == "int" and s.factors[0] is None else 0.0
        return (zero,) * len(s.sources) if s.width else zero

    def _si_columns(self, s: NavSamples, g: float) -> dict[str, np.ndarray]:
        """Every field the samples can fill, for all samples at once (SI, polecal conventions)."""
        roll, pitch = np.asarray(s.roll_rad, float), np.asarray(s.pitch_rad, float)
        heading = np.mod(np.asarray(s.heading_rad, float), 2 * math.pi)
        rates = np.asarray(s.rates_b_radps, float)
        f_b = np.asarray(s.accel_b_mps2, float)
        vel = np.asarray(s.vel_ned_mps, float)
        lat = np.asarray(s.lat_deg, float)
        R = _dcm_bw(roll, pitch, heading)
        to_b = np.swapaxes(R, -1, -2)  # R_wb
        p, q, r = rates[:, 0], rates[:, 1], rates[:, 2]
        earth_w = EARTH_RATE_RADPS * np.stack([np.cos(np.radians(lat)), np.zeros_like(lat),
                                               -np.sin(np.radians(lat))], axis=-1)
        utc = np.asarray(s.utc_s, float)
        days = np.floor(utc / 86400.0).astype(np.int64)
        year, month, day = _civil_from_days(days)
        return {
            "validity_time_s": np.round((utc - days * 86400.0) * 1e4) / 1e4,
            "heading_rad": heading, "roll_rad": roll, "pitch_rad": pitch,
            "roll_rate_radps": p + (q * np.sin(roll) + r * np.cos(roll)) * np.tan(pitch),
            "pitch_rate_radps": q * np.cos(roll) - r * np.sin(roll),
            "heading_rate_radps": (q * np.sin(roll) + r * np.cos(roll)) / np.cos(pitch),
            "rates_b_radps": rates,
            "rates_raw_b_radps": rates + np.einsum("nij,nj->ni", to_b, earth_w),
            "accel_b_mps2": f_b,
            "accel_ned_mps2": np.einsum("nij,nj->ni", R, f_b),
            "accel_lin_b_mps2": f_b + to_b[:, :, 2] * g,
            "lat_deg": lat, "lon_deg": np.asarray(s.lon_deg, float),
            "altitude_ref": np.zeros(len(lat), dtype=np.int64), "altitude_m": -np.asarray(s.depth_m, float),
            "vel_ned_mps": vel, "vel_b_mps": np.einsum("nij,nj->ni", to_b, vel),
            "cog_rad": np.mod(np.arctan2(vel[:, 1], vel[:, 0]), 2 * math.pi),
            "sog_mps": np.hypot(vel[:, 0], vel[:, 1]),
            "q_b_to_w": _quat_bw(roll, pitch, heading),
            "date_day": day, "date_month": month, "date_year": year,
        }
