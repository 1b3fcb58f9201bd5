"""The one table of the iXblue PHINS Std Bin protocol (versions 2–5), for decode and encode.

Facts: ``reference/phins.md`` §2 (framing, blocks, time, quaternion convention) and the Std Bin
test-vector README. Every multi-byte field is big-endian.

A frame is a header (:data:`HEADERS`, one layout per version), then the navigation blocks in
ascending bit order of the navigation bitmask, then (version ≥ 3) the extended-navigation
blocks, then the external-data blocks, then a uint32 checksum = byte sum of everything before
it, modulo 2**32. Blocks have a fixed size and no tag, so a frame's layout follows from its
version and its three bitmasks (:class:`Layout`, :func:`layout`).

Each :class:`Block` lists its fields as sent (``Field``: raw name, type code, unit) and how
they become polecal fields (``Si``: SI units, polecal frames, DESIGN.md §3):

* body frame ``b`` is forward–starboard–down; the PHINS vessel frame XV1/XV2/XV3 is
  forward–port–up, so vectors map as ``b = (XV1, −XV2, −XV3)``;
* roll + starboard-down (PHINS: + port-up, the same rotation: sign kept), pitch + bow-up
  (PHINS: + bow-down: negated), heading clockwise from north (kept); rates likewise;
* geographic vectors north/east/up become NED ``(n, e, −up)``; longitudes 0–360° become
  signed (−180, 180]; heave/surge/sway (+up, +forward, +port) become (surge, sway, heave)
  forward/starboard/down;
* the PHINS quaternion is ``q_NWU→XV`` (phins.md §2.4); with ``b = D·XV``, ``NED = D·NWU``,
  ``D = diag(1, −1, −1)``: ``R_bw = D R(q)ᵀ D``, i.e. ``q_b_to_w = (q0, −q1, q2, q3)``;
* validity times (100 µs ticks) become seconds (``*_validity_time_s``); ``utc_s`` is the system
  date (bit 13) at 00:00 UTC plus the frame validity time (phins.md §2.3);
* status words stay unsigned integers; INS algorithm/system/user words also get the tuple of
  their flag names (``ins_algorithm_flags`` …, from :mod:`acq.phins.status`).

Type codes: ``U1 U2 U4`` unsigned, ``I4`` signed, ``F4 F8`` IEEE floats, ``B2 B4 B8`` raw
bytes. Raw names are ``"<block>.<field>"`` (header: ``"header.<field>"``), following the
upstream iXblue parser (and the expected-values JSON of the test vectors).

:func:`field_docs` lists every polecal field name with unit, block and meaning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = [
    "BLOCKS",
    "BLOCKS_BY_NAME",
    "GROUPS",
    "HEADERS",
    "HEADER_SI",
    "MAGIC",
    "MASK_TABLES",
    "MAX_TELEGRAM_SIZE",
    "VERSIONS",
    "Block",
    "Field",
    "Header",
    "Layout",
    "Si",
    "field_docs",
    "layout",
    "layout_for_blocks",
    "telegram_size",
]

MAGIC = b"IX"
VERSIONS = (2, 3, 4, 5)
DEG = math.pi / 180.0
TICKS_PER_S = 10000.0  # validity times count 100 µs steps (phins.md §2.1)

_STRUCT = {"U1": "B", "U2": "H", "U4": "I", "I4": "i", "F4": "f", "F8": "d", "B2": "2s", "B4": "4s",
           "B8": "8s"}
_NUMPY = {"U1": ">u1", "U2": ">u2", "U4": ">u4", "I4": ">i4", "F4": ">f4", "F8": ">f8", "B2": ("u1", (2,)),
          "B4": ("u1", (4,)), "B8": ("u1", (8,))}
_SIZE = {"U1": 1, "U2": 2, "U4": 4, "I4": 4, "F4": 4, "F8": 8, "B2": 2, "B4": 4, "B8": 8}
_UNIT_SUFFIX = (("_100us", "100 µs"), ("_deg_s2", "deg/s²"), ("_deg_s", "deg/s"), ("_deg", "deg"),
                ("_m_s2", "m/s²"), ("_m_s", "m/s"), ("_m2", "m²"), ("_m", "m"), ("_c", "°C"))


@dataclass(frozen=True)
class Field:
    """One field as sent: raw name, type code (``F4``…), native unit."""

    name: str
    code: str
    unit: str

    @property
    def size(self) -> int:
        return _SIZE[self.code]

    @property
    def struct(self) -> str:
        """Big-endian struct format of this field alone."""
        return ">" + _STRUCT[self.code]

    @property
    def kind(self) -> str:
        """``float``, ``int`` or ``bytes``."""
        return "float" if self.code[0] == "F" else "bytes" if self.code[0] == "B" else "int"


@dataclass(frozen=True)
class Si:
    """One polecal field computed from raw fields of the same block.

    kind ``linear``: ``value = raw * factor`` (``factor`` None: as sent), one source → scalar,
    several → tuple (a vector, in the order of ``sources``); ``ticks``: 100 µs counts → s;
    ``lon``: 0–360° → signed degrees; derived (not encoded back): ``depth`` (``−altitude`` when
    the altitude reference is the geoid, else NaN), ``utc`` (date + validity time, NaN for
    an impossible date) and ``algo_flags``/``system_flags``/``user_flags`` (tuple of the names
    of the set bits, :mod:`acq.phins.status`).
    """

    name: str
    unit: str
    sources: tuple[str, ...]
    factors: tuple[float | None, ...]
    kind: str = "linear"
    doc: str = ""

    @property
    def derived(self) -> bool:
        return self.kind in DERIVED_KINDS

    @property
    def width(self) -> int:
        """Vector length, or 0 for a scalar."""
        return len(self.sources) if self.kind == "linear" and len(self.sources) > 1 else 0


@dataclass(frozen=True)
class Block:
    """A fixed-size data block: ``group`` (nav, ext, external), bit in that group's mask."""

    group: str
    bit: int
    name: str
    fields: tuple[Field, ...]
    si: tuple[Si, ...]
    doc: str
    min_version: int = 2

    @property
    def size(self) -> int:
        return sum(f.size for f in self.fields)

    def field(self, name: str) -> Field:
        return next(f for f in self.fields if f.name == name)


@dataclass(frozen=True)
class Header:
    """Header layout of one protocol version (phins.md §2.1)."""

    version: int
    fields: tuple[Field, ...]

    @property
    def size(self) -> int:
        return sum(f.size for f in self.fields)

    @property
    def format(self) -> str:
        return ">" + "".join(_STRUCT[f.code] for f in self.fields)

    def offset(self, name: str) -> int:
        off = 0
        for f in self.fields:
            if f.name == name:
                return off
            off += f.size
        raise KeyError(name)


def _fields(spec: str) -> tuple[Field, ...]:
    """``"heading_deg roll_deg:F4 id:U1"`` → Fields (default type F4; unit from the suffix)."""
    out = []
    for item in spec.split():
        name, _, code = item.partition(":")
        unit = next((u for suffix, u in _UNIT_SUFFIX if name.endswith(suffix)), "")
        out.append(Field(name, code or "F4", unit))
    return tuple(out)


def _s(name: str, unit: str, source: str, factor: float | None = None, doc: str = "") -> Si:
    return Si(name, unit, (source,), (factor,), "linear", doc)


def _v(name: str, unit: str, sources: str, factors: tuple[float | None, ...] | None = None,
       doc: str = "") -> Si:
    src = tuple(sources.split())
    return Si(name, unit, src, factors or (None,) * len(src), "linear", doc)


def _t(name: str, source: str = "validity_time_100us", doc: str = "validity time") -> Si:
    return Si(name, "s", (source,), (None,), "ticks", doc)


def _lon(name: str, source: str, doc: str = "longitude, signed (+ east)") -> Si:
    return Si(name, "deg", (source,), (None,), "lon", doc)


DERIVED_KINDS = ("depth", "utc", "algo_flags", "system_flags", "user_flags")
XV_TO_B = (1.0, -1.0, -1.0)  # forward-port-up → forward-starboard-down
XV_TO_B_DEG = (DEG, -DEG, -DEG)
UP_TO_DOWN = (1.0, 1.0, -1.0)  # north-east-up → north-east-down
_XV = "xv1_{0} xv2_{0} xv3_{0}"


def _b(group, bit, name, fields, *si, doc="", min_version=None) -> Block:
    return Block(group, bit, name, _fields(fields), tuple(si), doc,
                 min_version or (3 if group == "ext" else 2))


def _attitude(prefix: str) -> tuple[Si, ...]:
    return (_s(f"{prefix}heading_rad", "rad", "heading_deg", DEG, "heading, clockwise from true north"),
            _s(f"{prefix}roll_rad", "rad", "roll_deg", DEG, "roll, + starboard down (PHINS + port up)"),
            _s(f"{prefix}pitch_rad", "rad", "pitch_deg", -DEG, "pitch, + bow up (PHINS + bow down)"))


def _attitude_std(prefix: str) -> tuple[Si, ...]:
    return tuple(_s(f"{prefix}{a}_std_rad", "rad", f"{a}_stddev_deg", DEG, f"{a} standard deviation")
                 for a in ("heading", "roll", "pitch"))


def _position(prefix: str) -> tuple[Si, ...]:
    return (_s(f"{prefix}lat_deg", "deg", "latitude_deg", None, "latitude, + north"),
            _lon(f"{prefix}lon_deg", "longitude_deg"),
            _s(f"{prefix}altitude_ref", "", "altitude_ref", None,
               "altitude reference: 0 geoid (MSL), 1 ellipsoid"),
            _s(f"{prefix}altitude_m", "m", "altitude_m", None, "altitude, + up"))


def _position_std(prefix: str) -> tuple[Si, ...]:
    return (_v(f"{prefix}pos_std_ned_m", "m", "north_stddev_m east_stddev_m altitude_stddev_m",
               doc="north, east, altitude standard deviations"),
            _s(f"{prefix}pos_north_east_corr", "", "north_east_corr", None, "north/east correlation"))


def _status(block: str, count: int) -> tuple[str, tuple[Si, ...]]:
    if count == 1:
        return "status:U4", (_s(block, "", "status", None, "status word"),)
    names = " ".join(f"status{i}:U4" for i in range(1, count + 1))
    return names, tuple(_s(f"{block}_{i}", "", f"status{i}", None, f"status word {i}")
                        for i in range(1, count + 1))


_FLAGS = {"ins_algorithm_status": ("ins_algorithm_flags", "algo_flags", "words 1–2"),
          "ins_system_status": ("ins_system_flags", "system_flags", "words 1–2"),
          "ins_user_status": ("ins_user_flags", "user_flags", "word")}


def _status_block(bit: int, name: str, count: int, doc: str) -> Block:
    spec, si = _status(name, count)
    if name in _FLAGS:  # named flags from acq.phins.status (derived, not encoded)
        flags, kind, words = _FLAGS[name]
        sources = ("status",) if count == 1 else ("status1", "status2")
        si += (Si(flags, "", sources, (None,) * len(sources), kind,
                  f"names of the bits set in status {words} (acq.phins.status)"),)
    return _b("nav", bit, name, spec, *si, doc=doc)


NAV_BLOCKS = (
    _b("nav", 0, "attitude_heading", "heading_deg roll_deg pitch_deg", *_attitude(""),
       doc="attitude and heading"),
    _b("nav", 1, "attitude_heading_deviation", "heading_stddev_deg roll_stddev_deg pitch_stddev_deg",
       *_attitude_std(""), doc="attitude and heading standard deviations"),
    _b("nav", 2, "realtime_heave_surge_sway",
       "rt_heave_without_lever_arm_m rt_heave_at_lever_arm_m rt_surge_at_lever_arm_m rt_sway_at_lever_arm_m",
       _s("rt_heave_down_m", "m", "rt_heave_without_lever_arm_m", -1.0,
          "real-time heave without lever arm, + down"),
       _v("rt_surge_sway_heave_m", "m",
          "rt_surge_at_lever_arm_m rt_sway_at_lever_arm_m rt_heave_at_lever_arm_m", XV_TO_B,
          "real-time surge, sway, heave at the lever arm: horizontal frame forward/starboard/down"),
       doc="real-time heave, surge, sway (PHINS: + up, + forward, + port)"),
    _b("nav", 3, "smart_heave", "validity_time_100us:U4 smart_heave_m",
       _t("smart_heave_validity_time_s"),
       _s("smart_heave_down_m", "m", "smart_heave_m", -1.0, "smart heave, + down"),
       doc="smart (delayed) heave"),
    _b("nav", 4, "heading_roll_pitch_rate", "heading_rate_deg_s roll_rate_deg_s pitch_rate_deg_s",
       _s("heading_rate_radps", "rad/s", "heading_rate_deg_s", DEG, "heading rate, + when heading increases"),
       _s("roll_rate_radps", "rad/s", "roll_rate_deg_s", DEG, "roll rate, + starboard going down"),
       _s("pitch_rate_radps", "rad/s", "pitch_rate_deg_s", -DEG, "pitch rate, + bow going up"),
       doc="Euler angle rates"),
    _b("nav", 5, "rotation_rate_vessel_frame", _XV.format("deg_s"),
       _v("rates_b_radps", "rad/s", _XV.format("deg_s"), XV_TO_B_DEG,
          "body rotation rate in b, compensated for Earth rotation"), doc="rotation rate, vessel frame"),
    _b("nav", 6, "acceleration_vessel_frame", _XV.format("m_s2"),
       _v("accel_lin_b_mps2", "m/s²", _XV.format("m_s2"), XV_TO_B,
          "acceleration in b, compensated for gravity (not specific force)"),
       doc="acceleration, vessel frame"),
    _b("nav", 7, "position", "latitude_deg:F8 longitude_deg:F8 altitude_ref:U1 altitude_m", *_position(""),
       Si("depth_m", "m", ("altitude_ref", "altitude_m"), (None, None), "depth",
          "depth, + down: −altitude when the reference is the geoid, else NaN"), doc="position (WGS84)"),
    _b("nav", 8, "position_deviation", "north_stddev_m east_stddev_m north_east_corr altitude_stddev_m",
       *_position_std(""), doc="position standard deviations"),
    _b("nav", 9, "speed_geographic_frame", "north_m_s east_m_s up_m_s",
       _v("vel_ned_mps", "m/s", "north_m_s east_m_s up_m_s", UP_TO_DOWN, "velocity north, east, down"),
       doc="velocity, geographic frame, at the primary lever arm"),
    _b("nav", 10, "speed_geographic_frame_deviation", "north_stddev_m_s east_stddev_m_s up_stddev_m_s",
       _v("vel_std_ned_mps", "m/s", "north_stddev_m_s east_stddev_m_s up_stddev_m_s",
          doc="velocity standard deviations north, east, down"), doc="velocity standard deviations"),
    _b("nav", 11, "current_geographic_frame", "north_m_s east_m_s",
       _v("current_ne_mps", "m/s", "north_m_s east_m_s", doc="water current north, east"), doc="current"),
    _b("nav", 12, "current_geographic_frame_deviation", "north_stddev_m_s east_stddev_m_s",
       _v("current_std_ne_mps", "m/s", "north_stddev_m_s east_stddev_m_s", doc="current standard deviations"),
       doc="current standard deviations"),
    _b("nav", 13, "system_date", "day:U1 month:U1 year:U2",
       _s("date_day", "", "day"), _s("date_month", "", "month"), _s("date_year", "", "year"),
       Si("utc_s", "s", ("year", "month", "day", "header.validity_time_100us"), (None,) * 4, "utc",
          "seconds since 1970-01-01 UTC: date at 00:00 + validity time (NaN: impossible date)"),
       doc="system date"),
    _status_block(14, "sensor_status", 2, "sensor status"),
    _status_block(15, "ins_algorithm_status", 4, "INS algorithm status"),
    _status_block(16, "ins_system_status", 3, "INS system status"),
    _status_block(17, "ins_user_status", 1, "INS user status"),
    _status_block(18, "ahrs_algorithm_status", 1, "AHRS algorithm status"),
    _status_block(19, "ahrs_system_status", 3, "AHRS system status"),
    _status_block(20, "ahrs_user_status", 1, "AHRS user status"),
    _b("nav", 21, "heave_surge_sway_speed", "rt_heave_speed_m_s surge_speed_m_s sway_speed_m_s",
       _v("rt_surge_sway_heave_speed_mps", "m/s", "surge_speed_m_s sway_speed_m_s rt_heave_speed_m_s",
          XV_TO_B, "surge, sway, heave speeds: horizontal frame forward/starboard/down"),
       doc="heave, surge, sway speeds (PHINS: + up, + forward, + port)"),
    _b("nav", 22, "speed_vessel_frame", _XV.format("m_s"),
       _v("vel_b_mps", "m/s", _XV.format("m_s"), XV_TO_B, "velocity in b at the primary lever arm"),
       doc="velocity, vessel frame"),
    _b("nav", 23, "acceleration_geographic_frame", "north_m_s2 east_m_s2 up_m_s2",
       _v("accel_ned_mps2", "m/s²", "north_m_s2 east_m_s2 up_m_s2", UP_TO_DOWN,
          "specific force north, east, down (not gravity compensated: ≈ −9.81 down at rest)"),
       doc="acceleration, geographic frame"),
    _b("nav", 24, "course_speed_over_ground", "course_over_ground_deg speed_over_ground_m_s",
       _s("cog_rad", "rad", "course_over_ground_deg", DEG, "course over ground, clockwise from north"),
       _s("sog_mps", "m/s", "speed_over_ground_m_s", None, "speed over ground"),
       doc="course and speed over ground"),
    _b("nav", 25, "temperatures", "mean_fog_temp_c mean_acc_temp_c board_temp_c",
       _s("temp_fog_c", "°C", "mean_fog_temp_c", None, "mean FOG temperature"),
       _s("temp_acc_c", "°C", "mean_acc_temp_c", None, "mean accelerometer temperature"),
       _s("temp_board_c", "°C", "board_temp_c", None, "board temperature"), doc="temperatures"),
    _b("nav", 26, "attitude_quaternion", "q0 q1 q2 q3",
       _v("q_b_to_w", "", "q0 q1 q2 q3", (1.0, -1.0, 1.0, 1.0),
          "attitude quaternion q_bw [w, x, y, z] (body FSD → NED); PHINS q is q_NWU→XV (phins.md §2.4)"),
       doc="attitude quaternion"),
    _b("nav", 27, "attitude_quaternion_deviation", "xi1 xi2 xi3",
       _v("q_std_rad", "rad", "xi1 xi2 xi3", doc="attitude quaternion standard deviations ξ1..ξ3 as sent"),
       doc="attitude quaternion standard deviations"),
    _b("nav", 28, "raw_acceleration_vessel_frame", _XV.format("m_s2"),
       _v("accel_b_mps2", "m/s²", _XV.format("m_s2"), XV_TO_B,
          "specific force in b (not gravity compensated)"),
       doc="raw acceleration, vessel frame"),
    _b("nav", 29, "acceleration_vessel_frame_deviation", _XV.format("stddev_m_s2"),
       _v("accel_std_b_mps2", "m/s²", _XV.format("stddev_m_s2"),
          doc="acceleration standard deviations, b axes"),
       doc="acceleration standard deviations"),
    _b("nav", 30, "rotation_rate_vessel_frame_deviation", _XV.format("stddev_deg_s"),
       _v("rates_std_b_radps", "rad/s", _XV.format("stddev_deg_s"), (DEG, DEG, DEG),
          "rotation rate standard deviations, b axes"), doc="rotation rate standard deviations"),
)

EXT_BLOCKS = (
    _b("ext", 0, "rotation_acceleration_vessel_frame", _XV.format("deg_s2"),
       _v("ang_accel_b_radps2", "rad/s²", _XV.format("deg_s2"), XV_TO_B_DEG, "angular acceleration in b"),
       doc="rotation acceleration, vessel frame"),
    _b("ext", 1, "rotation_acceleration_vessel_frame_deviation", _XV.format("stddev_deg_s2"),
       _v("ang_accel_std_b_radps2", "rad/s²", _XV.format("stddev_deg_s2"), (DEG, DEG, DEG),
          "angular acceleration standard deviations, b axes"),
       doc="rotation acceleration standard deviations"),
    _b("ext", 2, "raw_rotation_rate_vessel_frame", _XV.format("deg_s"),
       _v("rates_raw_b_radps", "rad/s", _XV.format("deg_s"), XV_TO_B_DEG,
          "body rotation rate in b, not compensated for Earth rotation"),
       doc="raw rotation rate, vessel frame"),
    _b("ext", 3, "vehicle_attitude_heading", "heading_deg roll_deg pitch_deg", *_attitude("vehicle_"),
       doc="vehicle attitude and heading (turret option)"),
    _b("ext", 4, "vehicle_attitude_heading_deviation", "heading_stddev_deg roll_stddev_deg pitch_stddev_deg",
       *_attitude_std("vehicle_"), doc="vehicle attitude standard deviations (turret option)"),
    _b("ext", 5, "vehicle_position", "latitude_deg:F8 longitude_deg:F8 altitude_ref:U1 altitude_m",
       *_position("vehicle_"), doc="vehicle position (turret option)"),
    _b("ext", 6, "vehicle_position_deviation",
       "north_stddev_m east_stddev_m north_east_corr altitude_stddev_m",
       *_position_std("vehicle_"), doc="vehicle position standard deviations (turret option)"),
)


def _gnss(bit: int, name: str) -> Block:
    p = name
    return _b("external", bit, name,
              "validity_time_100us:I4 gnss_id:U1 gnss_quality:U1 latitude_deg:F8 longitude_deg:F8 altitude_m "
              "latitude_stddev_m longitude_stddev_m altitude_stddev_m lat_lon_covariance_m2 "
              "geoidal_separation_m",
              _t(f"{p}_validity_time_s"), _s(f"{p}_id", "", "gnss_id"),
              _s(f"{p}_quality", "", "gnss_quality"),
              _s(f"{p}_lat_deg", "deg", "latitude_deg"), _lon(f"{p}_lon_deg", "longitude_deg"),
              _s(f"{p}_altitude_m", "m", "altitude_m", None, "altitude, + up"),
              _s(f"{p}_lat_std_m", "m", "latitude_stddev_m"), _s(f"{p}_lon_std_m", "m", "longitude_stddev_m"),
              _s(f"{p}_altitude_std_m", "m", "altitude_stddev_m"),
              _s(f"{p}_lat_lon_cov_m2", "m²", "lat_lon_covariance_m2"),
              _s(f"{p}_geoid_separation_m", "m", "geoidal_separation_m"), doc="GNSS input")


def _emlog(bit: int, name: str) -> Block:
    return _b("external", bit, name,
              "validity_time_100us:I4 emlog_id:U1 xv1_water_speed_m_s xv1_speed_stddev_m_s",
              _t(f"{name}_validity_time_s"), _s(f"{name}_id", "", "emlog_id"),
              _s(f"{name}_water_speed_fwd_mps", "m/s", "xv1_water_speed_m_s", None, "forward water speed"),
              _s(f"{name}_water_speed_std_mps", "m/s", "xv1_speed_stddev_m_s"), doc="EM log input")


def _usbl(bit: int, name: str) -> Block:
    p = name
    return _b("external", bit, name,
              "validity_time_100us:I4 usbl_id:U1 beacon_id:B8 latitude_deg:F8 longitude_deg:F8 altitude_m "
              "north_stddev_m east_stddev_m lat_lon_covariance_m2 altitude_stddev_m",
              _t(f"{p}_validity_time_s"), _s(f"{p}_id", "", "usbl_id"),
              _s(f"{p}_beacon_id", "", "beacon_id", None, "beacon id, 8 raw bytes"),
              _s(f"{p}_lat_deg", "deg", "latitude_deg"), _lon(f"{p}_lon_deg", "longitude_deg"),
              _s(f"{p}_altitude_m", "m", "altitude_m", None, "altitude, + up"),
              _s(f"{p}_north_std_m", "m", "north_stddev_m"), _s(f"{p}_east_std_m", "m", "east_stddev_m"),
              _s(f"{p}_lat_lon_cov_m2", "m²", "lat_lon_covariance_m2"),
              _s(f"{p}_altitude_std_m", "m", "altitude_stddev_m"), doc="USBL input")


def _dvl(bit: int, name: str, what: str) -> Block:
    p = name
    alt = " altitude_m" if what == "ground" else ""
    si = [_t(f"{p}_validity_time_s"), _s(f"{p}_id", "", "dvl_id"),
          _v(f"{p}_vel_b_mps", "m/s", _XV.format(f"{what}_speed_m_s"), XV_TO_B, f"DVL {what} velocity in b"),
          _s(f"{p}_sound_speed_mps", "m/s", "speed_of_sound_m_s")]
    if alt:
        si.append(_s(f"{p}_altitude_m", "m", "altitude_m", None, "DVL altitude above the bottom"))
    si.append(_v(f"{p}_vel_std_b_mps", "m/s", _XV.format("stddev_m_s"), doc="standard deviations, b axes"))
    return _b("external", bit, name,
              f"validity_time_100us:I4 dvl_id:U1 {_XV.format(what + '_speed_m_s')} speed_of_sound_m_s{alt} "
              + _XV.format("stddev_m_s"), *si, doc=f"DVL {what} speed input")


def _lbl(bit: int, name: str) -> Block:
    p = name
    return _b("external", bit, name,
              "validity_time_100us:I4 rfu:U1 beacon_id:B8 beacon_latitude_deg:F8 beacon_longitude_deg:F8 "
              "beacon_altitude_m range_m range_stddev_m",
              _t(f"{p}_validity_time_s"), _s(f"{p}_rfu", "", "rfu", None, "reserved"),
              _s(f"{p}_beacon_id", "", "beacon_id", None, "beacon id, 8 raw bytes"),
              _s(f"{p}_beacon_lat_deg", "deg", "beacon_latitude_deg"),
              _lon(f"{p}_beacon_lon_deg", "beacon_longitude_deg"),
              _s(f"{p}_beacon_altitude_m", "m", "beacon_altitude_m", None, "beacon altitude, + up"),
              _s(f"{p}_range_m", "m", "range_m"), _s(f"{p}_range_std_m", "m", "range_stddev_m"),
              doc="LBL input")


def _event(bit: int, name: str) -> Block:
    return _b("external", bit, name, "validity_time_100us:I4 event_id:U1 event_count:U4",
              _t(f"{name}_validity_time_s"), _s(f"{name}_id", "", "event_id", None, "0 A, 1 B, 2 C"),
              _s(f"{name}_count", "", "event_count", None, "events since the last output"),
              doc="event marker")


def _vtg(bit: int, name: str) -> Block:
    return _b("external", bit, name,
              "validity_time_100us:I4 vtg_id:U1 true_course_deg magnetic_course_deg speed_over_ground_m_s",
              _t(f"{name}_validity_time_s"), _s(f"{name}_id", "", "vtg_id"),
              _s(f"{name}_true_course_rad", "rad", "true_course_deg", DEG),
              _s(f"{name}_magnetic_course_rad", "rad", "magnetic_course_deg", DEG),
              _s(f"{name}_sog_mps", "m/s", "speed_over_ground_m_s"), doc="VTG input")


EXTERNAL_BLOCKS = (
    _b("external", 0, "utc", "validity_time_100us:U4 source:U1",
       _t("utc_validity_time_s"), _s("utc_source", "", "source"), doc="UTC input"),
    _gnss(1, "gnss1"), _gnss(2, "gnss2"), _gnss(3, "gnss_manual"),
    _emlog(4, "emlog1"), _emlog(5, "emlog2"),
    _usbl(6, "usbl1"), _usbl(7, "usbl2"), _usbl(8, "usbl3"),
    _b("external", 9, "depth", "validity_time_100us:I4 depth_m depth_stddev_m",
       _t("depth_in_validity_time_s"), _s("depth_in_m", "m", "depth_m", None, "depth sensor input, as sent"),
       _s("depth_in_std_m", "m", "depth_stddev_m"), doc="depth input"),
    _dvl(10, "dvl_ground_speed1", "ground"), _dvl(11, "dvl_water_speed1", "water"),
    _b("external", 12, "sound_velocity", "validity_time_100us:I4 speed_of_sound_m_s",
       _t("sound_velocity_validity_time_s"), _s("sound_velocity_mps", "m/s", "speed_of_sound_m_s"),
       doc="sound velocity input"),
    _b("external", 13, "dmi", "validity_time_100us:I4 pulse_count:I4",
       _t("dmi_validity_time_s"),
       _s("dmi_pulse_count", "", "pulse_count", None, "pulses since the last DMI event"),
       doc="distance measuring instrument input"),
    _lbl(14, "lbl1"), _lbl(15, "lbl2"), _lbl(16, "lbl3"), _lbl(17, "lbl4"),
    _event(18, "event_marker_a"), _event(19, "event_marker_b"), _event(20, "event_marker_c"),
    _dvl(21, "dvl_ground_speed2", "ground"), _dvl(22, "dvl_water_speed2", "water"),
    _b("external", 24, "turret_angles",
       "validity_time_100us:I4 headingbearingdrift_angle_deg roll_deg elevationpitch_deg",
       _t("turret_angles_validity_time_s"),
       _s("turret_angles_heading_rad", "rad", "headingbearingdrift_angle_deg", DEG,
          "turret heading/bearing, + clockwise"),
       _s("turret_angles_roll_rad", "rad", "roll_deg", DEG, "turret roll, sign as sent"),
       _s("turret_angles_elevation_rad", "rad", "elevationpitch_deg", DEG, "turret elevation, + up"),
       doc="turret angles input"),
    _vtg(25, "vtg1"), _vtg(26, "vtg2"),
    # Size 12 (phins.md §2.2): validity time, log id, then 4 bytes kept raw (the upstream data model's
    # 32-byte text does not fit the 12-byte block).
    _b("external", 27, "logbook", "validity_time_100us:I4 log_id:U4 custom_text:B4",
       _t("logbook_validity_time_s"), _s("logbook_id", "", "log_id"),
       _s("logbook_text", "", "custom_text", None, "4 raw bytes"), doc="logbook entry"),
)

GROUPS = ("nav", "ext", "external")
BLOCKS = {"nav": NAV_BLOCKS, "ext": EXT_BLOCKS, "external": EXTERNAL_BLOCKS}
BLOCKS_BY_NAME = {b.name: b for group in GROUPS for b in BLOCKS[group]}
_BY_BIT = {g: {b.bit: b for b in BLOCKS[g]} for g in GROUPS}


def _header(version: int) -> Header:
    spec = "magic:B2 protocol_version:U1 navigation_bitmask:U4"
    if version >= 3:
        spec += " extended_navigation_bitmask:U4"
    spec += " external_data_bitmask:U4"
    if version >= 4:
        spec += " navigation_size:U2"
    spec += " telegram_size:U2 validity_time_100us:U4 counter:U4"
    return Header(version, _fields(spec))


HEADERS = {v: _header(v) for v in VERSIONS}

# header raw name → polecal field (all as sent, but the validity time in s)
HEADER_SI = (
    _s("version", "", "protocol_version", None, "protocol version (2–5)"),
    _s("nav_mask", "", "navigation_bitmask", None, "navigation data bitmask"),
    _s("ext_nav_mask", "", "extended_navigation_bitmask", None, "extended navigation bitmask (v ≥ 3)"),
    _s("external_mask", "", "external_data_bitmask", None, "external data bitmask"),
    _s("navigation_size", "B", "navigation_size", None, "navigation size field (v ≥ 4)"),
    _s("telegram_size", "B", "telegram_size", None, "whole frame size"),
    _t("validity_time_s", doc="navigation data validity time (time of day when UTC-synchronised)"),
    _s("counter", "", "counter", None, "frame counter"),
)


def _mask_tables(group: str) -> tuple[np.ndarray, np.ndarray]:
    """Per mask byte k and value v: total size of its blocks and whether it has unknown bits."""
    bit_set = (np.arange(256)[:, None] >> np.arange(8) & 1).astype(bool)  # (value, bit of the byte)
    size = np.zeros((4, 256), dtype=np.int64)
    unknown = np.zeros((4, 256), dtype=bool)
    for k in range(4):
        blocks = [_BY_BIT[group].get(8 * k + i) for i in range(8)]
        size[k] = bit_set @ np.array([0 if b is None else b.size for b in blocks], dtype=np.int64)
        unknown[k] = bit_set[:, [b is None for b in blocks]].any(axis=1)
    return size, unknown


MASK_TABLES = {g: _mask_tables(g) for g in GROUPS}
#: the largest frame any masks can describe (every block present): the framer's length guard
MAX_TELEGRAM_SIZE = max(h.size for h in HEADERS.values()) + sum(b.size for b in BLOCKS_BY_NAME.values()) + 4
_SIZE_LISTS = {g: (MASK_TABLES[g][0].tolist(), MASK_TABLES[g][1].tolist()) for g in GROUPS}


def telegram_size(version: int, nav_mask: int, ext_mask: int, external_mask: int) -> int:
    """Frame size implied by the masks, or −1 if a mask has a bit this table does not know."""
    total = HEADERS[version].size + 4
    for group, mask in (("nav", nav_mask), ("ext", ext_mask), ("external", external_mask)):
        sizes, unknown = _SIZE_LISTS[group]
        for k in range(4):
            byte = mask >> (8 * k) & 0xFF
            if unknown[k][byte]:
                return -1
            total += sizes[k][byte]
    return total


@dataclass(frozen=True)
class Layout:
    """Layout of one kind of frame: version, masks → header, blocks in order, offsets, size.

    ``raw_fields`` are ``(raw name, Field, offset)`` for the header and every block field
    (not the magic, not the checksum); ``si`` are ``(Si, qualified source names)``.
    """

    version: int
    nav_mask: int
    ext_mask: int
    external_mask: int
    header: Header
    blocks: tuple[Block, ...]

    @property
    def size(self) -> int:
        return self.header.size + sum(b.size for b in self.blocks) + 4

    @property
    def navigation_size(self) -> int:
        """Bytes of navigation + extended navigation blocks (the v4/v5 "navigation size")."""
        return sum(b.size for b in self.blocks if b.group != "external")

    @property
    def format(self) -> str:
        """struct format of the whole frame (magic … checksum)."""
        return self.header.format + "".join(_STRUCT[f.code] for b in self.blocks for f in b.fields) + "I"

    @property
    def raw_fields(self) -> tuple[tuple[str, Field, int], ...]:
        out, off = [], 0
        for f in self.header.fields:
            if f.name != "magic":
                out.append((f"header.{f.name}", f, off))
            off += f.size
        for b in self.blocks:
            for f in b.fields:
                out.append((f"{b.name}.{f.name}", f, off))
                off += f.size
        return tuple(out)

    @property
    def si(self) -> tuple[tuple[Si, tuple[str, ...]], ...]:
        names = {f.name for f in self.header.fields}
        out = [(s, (f"header.{s.sources[0]}",)) for s in HEADER_SI if s.sources[0] in names]
        for b in self.blocks:
            out.extend((s, tuple(q if q.startswith("header.") else f"{b.name}.{q}" for q in s.sources))
                       for s in b.si)
        return tuple(out)

    def numpy_dtype(self) -> np.dtype:
        """Structured big-endian dtype of one frame (raw names; the checksum as ``checksum``)."""
        fields = self.raw_fields
        names = [n for n, _, _ in fields] + ["checksum"]
        formats = [_NUMPY[f.code] for _, f, _ in fields] + [">u4"]
        offsets = [o for _, _, o in fields] + [self.size - 4]
        return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": self.size})


@lru_cache(maxsize=512)
def layout(version: int, nav_mask: int, ext_mask: int, external_mask: int) -> Layout | None:
    """The layout for a version and masks, or None if the version or a mask bit is unknown.

    A version 2 frame has no extended-navigation mask: pass 0.
    """
    if version not in HEADERS or (version < 3 and ext_mask):
        return None
    blocks = []
    for group, mask in (("nav", nav_mask), ("ext", ext_mask), ("external", external_mask)):
        if mask < 0 or mask >> 32:
            return None
        for bit in range(32):
            if mask >> bit & 1:
                block = _BY_BIT[group].get(bit)
                if block is None:
                    return None
                blocks.append(block)
    return Layout(version, nav_mask, ext_mask, external_mask, HEADERS[version], tuple(blocks))


def layout_for_blocks(version: int, names) -> Layout:
    """The layout of a frame carrying the named blocks (any order, any group)."""
    masks = {g: 0 for g in GROUPS}
    for name in names:
        block = BLOCKS_BY_NAME.get(name)
        if block is None:
            raise KeyError(f"unknown Std Bin block {name!r}")
        if version < block.min_version:
            raise KeyError(f"Std Bin block {name!r} needs protocol version ≥ {block.min_version}, "
                           f"not {version}")
        masks[block.group] |= 1 << block.bit
    out = layout(version, masks["nav"], masks["ext"], masks["external"])
    if out is None:
        raise KeyError(f"unknown Std Bin protocol version {version}")
    return out


def field_docs() -> list[tuple[str, str, str, str]]:
    """Every polecal field: ``(name, unit, block, meaning)``, header first, then blocks in table order."""
    rows = [(s.name, s.unit, "header", s.doc) for s in HEADER_SI]
    for group in GROUPS:
        for b in BLOCKS[group]:
            for s in b.si:
                shape = f" ({s.width},)" if s.width else ""
                rows.append((s.name + shape, s.unit, f"{group} bit {b.bit} {b.name}", s.doc or b.doc))
    return rows
