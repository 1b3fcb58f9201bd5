"""Byte-level PHINS emulator for the NMEA "PHINS standard" output (listen-only device).

:func:`nmea_burst` turns one navigation epoch in polecal conventions (DESIGN.md §3) into the bytes
of one burst; the conversion back to iXblue conventions is the table's own ``put`` (the inverse of
decoding, :mod:`acq.phins.nmea_table`), so emulator and decoder share one definition of every sign.
:class:`PhinsNmeaEmulator` replays :class:`~acq.samples.NavSamples` at the PHINS output rate
through the byte interface ``receive(data, now_s)`` / ``poll(now_s)``.

Values a NavSamples table does not carry are filled from :data:`DEFAULTS` (std devs, heave,
status words of a navigating unit with a depth sensor); ``PIXSE,UTMWGS`` is computed from the
position (:func:`utm_from_latlon`); ``PIXSE,HSATIT``, if requested, gets course, speed and body
velocity from the attitude and NED velocity.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from acq.phins import status as st
from acq.phins.nmea_codec import encode_si
from acq.phins.nmea_table import STANDARD_BURST
from acq.samples import NavSamples

__all__ = ["DEFAULTS", "PhinsNmeaEmulator", "nmea_burst", "utm_from_latlon"]

_DEG = math.pi / 180.0

#: SI values used when an epoch does not give them: a unit in navigation with depth aiding.
DEFAULTS: Mapping[str, Any] = {
    "heading_std_rad": 0.02 * _DEG, "roll_std_rad": 0.01 * _DEG, "pitch_std_rad": 0.01 * _DEG,
    "pos_std_m": (2.0, 2.0, 0.1), "vel_std_ned_mps": (0.02, 0.02, 0.01),
    "surge_m": 0.0, "sway_m": 0.0, "heave_m": 0.0,
    "algo_status": st.encode_bits(("NAVIGATION", "DEPTH_SENSOR_ALTITUDE", "DEPTH_RECEIVED", "DEPTH_VALID"),
                                  st.ALGO_WORD1),
    "system_status": st.encode_bits(("DEPTH_DETECTED",), st.SYSTEM_WORD2) << 32,
    "ht_status": st.encode_bits(
        ["SYSTEM_OK"] + [f"{u}_OK" for u in ("SERIAL_INPUT", "SERIAL_OUTPUT", "ELECTRONICS", "FOG", "ACCEL",
                                             "CPU", "TEMPERATURE")]
        + [f"NO_{s}_DETECTED" for s in ("GPS1", "GPS2", "MANUAL_GPS", "DVL_BOTTOM_TRACK", "DVL_WATER_TRACK",
                                        "EMLOG", "USBL", "LBL", "ALTITUDE", "UTC_SYNC", "PPS_SYNC", "CTD")],
        st.HIGH_LEVEL),
}

# WGS84 and the UTM projection (Karney 2011, "Transverse Mercator with an accuracy of a few
# nanometres", eqs. 7, 9, 11a, 35; Krüger series to n^6).
_A, _F = 6378137.0, 1.0 / 298.257223563
_N = _F / (2.0 - _F)
_E = math.sqrt(_F * (2.0 - _F))
_RECT = _A / (1.0 + _N) * (1.0 + _N**2 / 4.0 + _N**4 / 64.0 + _N**6 / 256.0)
_ALPHA = (
    _N / 2 - 2 * _N**2 / 3 + 5 * _N**3 / 16 + 41 * _N**4 / 180 - 127 * _N**5 / 288 + 7891 * _N**6 / 37800,
    13 * _N**2 / 48 - 3 * _N**3 / 5 + 557 * _N**4 / 1440 + 281 * _N**5 / 630 - 1983433 * _N**6 / 1935360,
    61 * _N**3 / 240 - 103 * _N**4 / 140 + 15061 * _N**5 / 26880 + 167603 * _N**6 / 181440,
    49561 * _N**4 / 161280 - 179 * _N**5 / 168 + 6601661 * _N**6 / 7257600,
    34729 * _N**5 / 80640 - 3418889 * _N**6 / 1995840,
    212378941 * _N**6 / 319334400,
)
_K0, _FALSE_EASTING, _FALSE_NORTHING_SOUTH = 0.9996, 500000.0, 10000000.0
_BANDS = "CDEFGHJKLMNPQRSTUVWX"


def utm_from_latlon(lat_deg: float, lon_deg: float) -> tuple[str, int, float, float]:
    """UTM (zone letter, zone number, easting m, northing m) of a WGS84 position.

    Standard 6° zones (no Norway/Svalbard exceptions); latitude band letters C–X by 8° from
    −80° (X up to 84°).
    """
    if not -80.0 <= lat_deg <= 84.0:
        raise ValueError(f"latitude {lat_deg}° is outside the UTM range −80..84°")
    lon = (lon_deg + 180.0) % 360.0 - 180.0
    zone = min(int((lon + 180.0) // 6.0) + 1, 60)
    dlon = (lon - (6.0 * zone - 183.0)) * _DEG
    phi = lat_deg * _DEG
    t = math.sinh(math.atanh(math.sin(phi)) - _E * math.atanh(_E * math.sin(phi)))
    xi_p = math.atan2(t, math.cos(dlon))
    eta_p = math.asinh(math.sin(dlon) / math.hypot(t, math.cos(dlon)))
    xi = xi_p + sum(a * math.sin(2 * j * xi_p) * math.cosh(2 * j * eta_p) for j, a in enumerate(_ALPHA, 1))
    eta = eta_p + sum(a * math.cos(2 * j * xi_p) * math.sinh(2 * j * eta_p) for j, a in enumerate(_ALPHA, 1))
    easting = _FALSE_EASTING + _K0 * _RECT * eta
    northing = _K0 * _RECT * xi + (_FALSE_NORTHING_SOUTH if lat_deg < 0 else 0.0)
    letter = _BANDS[min(int((lat_deg + 80.0) // 8.0), len(_BANDS) - 1)]
    return letter, zone, easting, northing


def _ned_to_body(v_ned, roll: float, pitch: float, heading: float) -> np.ndarray:
    """``v_b = R_bwᵀ v_w`` with ``R_bw = Rz(heading) Ry(pitch) Rx(roll)`` (DESIGN.md §3)."""
    cr, sr, cp, sp, ch, sh = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(heading), math.sin(heading))
    r_bw = np.array([[ch * cp, ch * sp * sr - sh * cr, ch * sp * cr + sh * sr],
                     [sh * cp, sh * sp * sr + ch * cr, sh * sp * cr - ch * sr],
                     [-sp, cp * sr, cp * cr]])
    return r_bw.T @ np.asarray(v_ned, dtype=float)


def _completed(values: Mapping[str, Any], sentences: Iterable[str]) -> dict[str, Any]:
    """``values`` with :data:`DEFAULTS` and derived values added (missing inputs stay missing)."""
    out = {**DEFAULTS, **values}
    if "PIXSE,UTMWGS" in sentences and "utm_easting_m" not in out and {"lat_deg", "lon_deg"} <= out.keys():
        out["utm_zone_letter"], out["utm_zone"], out["utm_easting_m"], out["utm_northing_m"] = \
            utm_from_latlon(out["lat_deg"], out["lon_deg"])
    if "PIXSE,HSATIT" in sentences and {"vel_ned_mps", "roll_rad", "pitch_rad", "heading_rad"} <= out.keys():
        v = np.asarray(out["vel_ned_mps"], dtype=float)
        out.setdefault("course_rad", math.atan2(v[1], v[0]) % (2 * math.pi))
        out.setdefault("horizontal_speed_mps", math.hypot(v[0], v[1]))
        out.setdefault("vel_b_mps", _ned_to_body(v, out["roll_rad"], out["pitch_rad"], out["heading_rad"]))
    return out


def nmea_burst(values: Mapping[str, Any], sentences: Iterable[str] = STANDARD_BURST) -> bytes:
    """Bytes of one burst: each of ``sentences`` encoded from the SI ``values`` of one epoch.

    ``values`` uses the decoded names (``roll_rad``, ``pitch_rad``, ``heading_rad``,
    ``vel_ned_mps``, ``lat_deg``, ``lon_deg``, ``altitude_m`` or ``depth_m``, ``time_utc_s``, and for
    HSATIT ``rates_b_radps``); missing ones come from :data:`DEFAULTS`. ValueError names a value
    that is still missing.
    """
    sentences = tuple(sentences)
    full = _completed(values, sentences)
    return b"".join(encode_si(s, full) for s in sentences)


class PhinsNmeaEmulator:
    """A PHINS that streams NMEA bursts of ``samples`` at ``rate_hz``.

    Epoch ``k`` uses the first sample at or after ``t_s[0] + k / rate_hz`` (samples are not
    interpolated; repeated picks are dropped, so the rate never exceeds the sample rate) and is
    output at its validity time plus ``latency_s``, on the time axis of ``samples.t_s``. TIME__ is
    ``samples.utc_s`` modulo one day; altitude is ``−depth_m``. Sentences go out in the order of
    ``sentences``; :class:`~acq.phins.nmea_epoch.EpochAssembler` closes a burst at ``PIXSE,HT_STS``, so
    put extra sentences (e.g. ``PIXSE,HSATIT`` for body rates) before it.
    """

    def __init__(self, samples: NavSamples, rate_hz: float, latency_s: float = 0.0,
                 sentences: Iterable[str] = STANDARD_BURST, values: Mapping[str, Any] | None = None):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        if latency_s < 0:
            raise ValueError(f"latency_s must be >= 0, got {latency_s}")
        t = np.asarray(samples.t_s, dtype=float)
        self.samples = samples
        self.sentences = tuple(sentences)
        self.values = dict(values or {})
        if len(t):
            grid = t[0] + np.arange(int(np.floor((t[-1] - t[0]) * rate_hz + 1e-9)) + 1) / rate_hz
            self.indices = np.unique(np.minimum(np.searchsorted(t, grid - 1e-9), len(t) - 1))
        else:
            self.indices = np.zeros(0, dtype=np.intp)
        self.output_times_s = t[self.indices] + latency_s
        self._next = 0

    def __len__(self) -> int:
        return len(self.indices)

    def epoch_values(self, k: int) -> dict[str, Any]:
        """SI values of epoch ``k`` (what :func:`nmea_burst` encodes)."""
        s, i = self.samples, int(self.indices[k])
        return {**self.values, "roll_rad": float(s.roll_rad[i]), "pitch_rad": float(s.pitch_rad[i]),
                "heading_rad": float(s.heading_rad[i]), "vel_ned_mps": np.asarray(s.vel_ned_mps[i], float),
                "lat_deg": float(s.lat_deg[i]), "lon_deg": float(s.lon_deg[i]),
                "altitude_m": -float(s.depth_m[i]), "time_utc_s": float(s.utc_s[i]) % 86400.0,
                "rates_b_radps": np.asarray(s.rates_b_radps[i], float)}

    def receive(self, data: bytes, now_s: float) -> None:
        """Bytes sent to the PHINS: ignored (the NMEA output is listen-only)."""

    def poll(self, now_s: float) -> bytes:
        """Bursts of every epoch whose output time is ≤ ``now_s`` and that was not sent yet."""
        stop = int(np.searchsorted(self.output_times_s, now_s, side="right"))
        out = b"".join(nmea_burst(self.epoch_values(k), self.sentences) for k in range(self._next, stop))
        self._next = max(self._next, stop)
        return out
