"""Encode and decode Nortek Vector records by walking :mod:`acq.nortek.table` (no I/O).

:func:`decode` checks sync, id, size and checksum and returns a :class:`~acq.message.Message`
(``protocol`` "nortek", ``type`` velocity / system / velocity_header / hardware_config /
head_config / user_config / probe_check / imu) whose ``fields`` are SI and whose ``raw``
keeps the values as sent. :func:`encode` is its inverse: it takes a message, or a type name and
values (raw names in vendor units, or SI names), missing values being zero; a decoded record
re-encodes to the same bytes. :func:`decode_records` and :func:`decode_imu_records` decode many
records of one type at once from numpy structured arrays (:func:`record_dtype`,
:func:`imu_record_dtype`), with values equal to :func:`decode`'s.

SI at the boundary: velocities ``vel_mps`` (3,) m/s in the instrument's coordinate system
(``coord_system``), amplitudes ``amp_counts`` (counts), correlations ``corr_pct`` (%), pressure
``pressure_dbar``, heading/pitch/roll ``*_rad`` (system data, Nortek conventions), temperature
``temperature_c`` (°C), battery ``battery_v`` (V), sound speed ``sound_speed_mps`` (m/s),
clocks ``clock_s`` (s since the Unix epoch, the instrument clock read as UTC) and
``clock_iso``. The IMU record's GX3 reply is decoded by :mod:`acq.gx3.codec` (``accel_mps2``
m/s², ``gyro_radps`` rad/s, ``mag_gauss``, ``orientation_matrix``, ``ticks``,
``device_time_s``; μ frame), after its elements are put back in the GX3's big-endian order.

Velocity counts need the user configuration's scale (1 or 0.1 mm/s) and say nothing of the
coordinate system: both come from a :class:`VelocityContext` (default 1 mm/s, "unknown"),
which :class:`acq.nortek.framer.NortekFramer` learns from user-configuration records.

An IMU record whose Nortek checksum is good but whose embedded GX3 checksum fails, or whose
AHRS id or size is not in :data:`~acq.nortek.table.IMU_VARIANTS`, is returned with its bytes in
``raw["payload"]`` and no sensor values (``ahrs_checksum_ok`` False, or None when no GX3
checksum applies) — never with values that could be wrong.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import cache
from operator import itemgetter
from typing import Any

import numpy as np

from acq.errors import ProtocolError
from acq.gx3 import codec as gx3_codec
from acq.gx3.table import CODE_SIZE as GX3_CODE_SIZE
from acq.gx3.table import REPLIES as GX3_REPLIES
from acq.gx3.table import TICKS_PER_S
from acq.gx3.table import Field as Gx3Field
from acq.message import Message
from acq.nortek.table import (
    CHECKSUM_SEED,
    COORD_SYSTEMS,
    IMU_VARIANTS,
    INT_RANGE,
    INTEGER_CODES,
    RECORD_BY_NAME,
    RECORDS,
    STRUCT_CODE,
    SYNC,
    Field,
    ImuVariant,
    Record,
    fs_hz,
    software_version,
)

__all__ = [
    "COLUMN_RECORDS", "PROTOCOL", "VelocityContext", "bcd_clock", "checksum", "clock_bcd", "decode",
    "decode_imu_records", "decode_records", "decode_unchecked", "encode", "gx3_to_wire", "imu_record_dtype",
    "record_dtype", "record_length", "record_spec",
]

PROTOCOL = "nortek"
_CODE_OF_SYSTEM = {name: code for code, name in COORD_SYSTEMS.items()}


@dataclass(frozen=True)
class VelocityContext:
    """What a velocity record needs from the user configuration.

    vel_scale_mm : mm/s per velocity count (1.0, or 0.1 with Mode bit 4).
    coord_system : "enu", "xyz", "beam", or "unknown" before a user configuration is seen.
    """

    vel_scale_mm: float = 1.0
    coord_system: str = "unknown"

    @classmethod
    def from_user_config(cls, message: Message) -> VelocityContext:
        """The context a decoded user-configuration message sets."""
        return cls(message.fields["vel_scale_mm"], message.fields["coord_system"])


def checksum(data: bytes | bytearray | memoryview) -> int:
    """Nortek checksum of a record without its last two bytes (§4.1): 0xB58C + Σ LE u16 words, mod 2¹⁶."""
    if len(data) % 2:
        raise ProtocolError(f"Nortek: checksum needs an even number of bytes, got {len(data)}")
    return (CHECKSUM_SEED + sum(_words(len(data) // 2).unpack_from(data))) & 0xFFFF


@cache
def _words(n: int) -> struct.Struct:
    return struct.Struct(f"<{n}H")


def record_spec(record_id: int) -> Record:
    """The table entry of a record id, or ProtocolError naming the byte."""
    try:
        return RECORDS[record_id]
    except KeyError:
        raise ProtocolError(f"Nortek: unknown record id 0x{record_id:02X}") from None


def record_length(head: bytes | bytearray | memoryview) -> int:
    """Length in bytes of the record starting with ``head`` (≥ 4 bytes; 2 for velocity data).

    Raises ProtocolError when the sync, the id or the size field is impossible for the table.
    """
    if len(head) < 2:
        raise ProtocolError(f"Nortek: {len(head)} byte(s) cannot hold a record (sync and id at least)")
    if head[0] != SYNC:
        raise ProtocolError(f"Nortek: record must start with 0xA5, got 0x{head[0]:02X}")
    spec = record_spec(head[1])
    if not spec.has_size:
        return spec.length
    if len(head) < 4:
        raise ProtocolError(f"Nortek 0x{spec.id:02X} {spec.name}: record shorter than its size field")
    length = 2 * (head[2] | head[3] << 8)
    if spec.length is not None and length != spec.length:
        raise ProtocolError(f"Nortek 0x{spec.id:02X} {spec.name}: size field says {length} bytes, "
                            f"the record has {spec.length}")
    if spec.length is None and not spec.min_length <= length <= spec.max_length:
        raise ProtocolError(f"Nortek 0x{spec.id:02X} {spec.name}: size field says {length} bytes, "
                            f"outside {spec.min_length}–{spec.max_length}")
    return length


# ------------------------------------------------------------------------------------------
# BCD clock (minute, second, day, hour, year − 2000, month)
def bcd_clock(data: bytes) -> tuple[float, str]:
    """6 BCD bytes → (s since the Unix epoch read as UTC, ISO text); (NaN, "") if not a valid date."""
    digits = []
    for b in data:
        hi, lo = b >> 4, b & 0x0F
        if hi > 9 or lo > 9:
            return math.nan, ""
        digits.append(10 * hi + lo)
    minute, second, day, hour, year, month = digits
    try:
        t = datetime(2000 + year, month, day, hour, minute, second, tzinfo=UTC)
    except ValueError:
        return math.nan, ""
    return t.timestamp(), t.strftime("%Y-%m-%dT%H:%M:%S")


def clock_bcd(t_s: float) -> bytes:
    """Inverse of :func:`bcd_clock`: s since the Unix epoch (whole seconds kept) → 6 BCD bytes."""
    try:
        t = datetime.fromtimestamp(math.floor(float(t_s)), tz=UTC)
    except (ValueError, OverflowError, OSError, TypeError):
        raise ProtocolError(f"Nortek: clock {t_s!r} is not a time") from None
    if not 2000 <= t.year <= 2099:
        raise ProtocolError(f"Nortek: clock {t.isoformat()} outside the BCD years 2000–2099")
    values = (t.minute, t.second, t.day, t.hour, t.year - 2000, t.month)
    return bytes((v // 10) << 4 | v % 10 for v in values)


# ------------------------------------------------------------------------------------------
# Layouts compiled from the table
class _Layout:
    """One little-endian struct for a field list from byte 2, and how many values each field takes."""

    def __init__(self, fields: tuple[Field, ...]):
        parts = []
        for f in fields:
            if f.code in INTEGER_CODES:
                parts.append(f"{f.n}{STRUCT_CODE[f.code]}")
            else:
                parts.append(f"{f.size}s")
        self.struct = struct.Struct("<" + "".join(parts))
        self.fields = fields

    def split(self, values: tuple) -> dict[str, Any]:
        """Struct values → raw value per field (read-only int64 arrays for vectors, str, bytes)."""
        raw: dict[str, Any] = {}
        i = 0
        for f in self.fields:
            if f.code in INTEGER_CODES and f.n > 1:
                raw[f.name] = _readonly(np.array(values[i:i + f.n], dtype=np.int64).reshape(f.array_shape))
                i += f.n
            else:
                v = values[i]
                raw[f.name] = v.decode("latin-1") if f.code == "str" else v
                i += 1
        return raw


@cache
def _layout(record_id: int) -> _Layout:
    return _Layout(RECORDS[record_id].fields)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _si(fields: tuple[Field, ...], raw: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields:
        if f.si_name is None:
            continue
        v = raw[f.name]
        if f.code == "bcd":
            out[f"{f.si_name}_s"], out[f"{f.si_name}_iso"] = bcd_clock(v)
        elif f.code == "str":
            out[f.si_name] = v.partition("\0")[0]
        elif f.scale is not None:
            out[f.si_name] = _readonly(v * f.scale) if isinstance(v, np.ndarray) else v * f.scale
        else:
            out[f.si_name] = v
    return out


# ------------------------------------------------------------------------------------------
# Derived values (decode) and their inverses (encode)
def _bit(value: int, n: int) -> bool:
    return bool(value >> n & 1)


def _derive_velocity(raw: dict[str, Any], ctx: VelocityContext) -> dict[str, Any]:
    return {"vel_mps": _readonly(raw["vel"] * (ctx.vel_scale_mm * 1e-3)), "vel_scale_mm": ctx.vel_scale_mm,
            "coord_system": ctx.coord_system,
            "pressure_dbar": (raw["pressure_msb"] * 65536 + raw["pressure_lsw"]) * 0.001,
            "ana_in2": raw["ana_in2_msb"] * 256 + raw["ana_in2_lsb"]}


def _derive_hardware(raw: dict[str, Any], ctx: VelocityContext) -> dict[str, Any]:
    return {"vel_range": "high" if _bit(raw["status"], 0) else "normal"}


def _derive_head(raw: dict[str, Any], ctx: VelocityContext) -> dict[str, Any]:
    c = raw["head_config"]
    return {"pressure_sensor": _bit(c, 0), "compass": _bit(c, 1), "tilt_sensor": _bit(c, 2),
            "tilt_sensor_mount": int(_bit(c, 3))}


def _derive_user(raw: dict[str, Any], ctx: VelocityContext) -> dict[str, Any]:
    t, m = raw["timing_ctrl_reg"], raw["mode"]
    return {
        "fs_hz": fs_hz(raw["avg_interval"]),
        "coord_system": COORD_SYSTEMS.get(raw["coord_system"], "unknown"),
        "software_version": software_version(raw["software_version_number"]),
        "profile_mode": "continuous" if _bit(t, 1) else "single",
        "sampling_mode": "continuous" if _bit(t, 2) else "burst",
        "power_level": t >> 5 & 3,
        "sync_out": "end" if _bit(t, 7) else "middle",
        "sample_on_sync": _bit(t, 8), "start_on_sync": _bit(t, 9),
        "user_sound_speed": _bit(m, 0), "diag_wave_mode": _bit(m, 1), "analog_output": _bit(m, 2),
        "output_format": "adv" if _bit(m, 3) else "vector",
        "vel_scale_mm": 0.1 if _bit(m, 4) else 1.0,
        "serial_output": _bit(m, 5), "stage": _bit(m, 7), "analog_power_output": _bit(m, 8),
    }


_DERIVE = {"velocity": _derive_velocity, "hardware_config": _derive_hardware, "head_config": _derive_head,
           "user_config": _derive_user}
_DERIVED_ONLY = {
    "velocity": {"vel_mps", "vel_scale_mm", "coord_system", "pressure_dbar", "ana_in2"},
    "hardware_config": {"vel_range"},
    "head_config": {"pressure_sensor", "compass", "tilt_sensor", "tilt_sensor_mount"},
    "user_config": set(_derive_user({"timing_ctrl_reg": 0, "mode": 0, "avg_interval": 1, "coord_system": 0,
                                     "software_version_number": 0}, VelocityContext())),
}
"""SI names that are not one table field: the inverses below turn the encodable ones into raw values."""


def _check_derived_names() -> None:
    for name, derived in _DERIVED_ONLY.items():
        clash = derived & {f.si_name for f in RECORD_BY_NAME[name].fields}
        if clash:
            raise AssertionError(f"Nortek {name}: derived field(s) {sorted(clash)} shadow table fields")


_check_derived_names()


def _inverse(spec: Record, values: dict[str, Any], msg: Message | None, where: str) -> dict[str, Any]:
    """Explicit SI values of derived fields → raw values (encode side of :data:`_DERIVE`)."""
    out: dict[str, Any] = {}
    if spec.name == "velocity":
        scale = _number(values.get("vel_scale_mm", 1.0), "vel_scale_mm", where)
        if scale not in (1.0, 0.1):
            raise ProtocolError(f"{where}: vel_scale_mm must be 1.0 or 0.1 (mm/s per count), got {scale!r}")
        if "vel_mps" in values:
            counts = np.asarray(values["vel_mps"], dtype=np.float64) / (scale * 1e-3)
            out["vel"] = _rounded(counts, "vel_mps", where)
        if "pressure_dbar" in values:
            p = int(_rounded(_number(values["pressure_dbar"], "pressure_dbar", where) / 0.001,
                             "pressure_dbar", where))
            if not 0 <= p < 1 << 24:
                raise ProtocolError(f"{where}: pressure_dbar {values['pressure_dbar']!r} outside 0–16777.215")
            out["pressure_msb"], out["pressure_lsw"] = p >> 16, p & 0xFFFF
        if "ana_in2" in values:
            a = _number(values["ana_in2"], "ana_in2", where)
            if a != int(a) or not 0 <= a <= 0xFFFF:
                raise ProtocolError(f"{where}: ana_in2 {a!r} is not a u16")
            out["ana_in2_msb"], out["ana_in2_lsb"] = int(a) >> 8, int(a) & 0xFF
    elif spec.name == "user_config":
        if "coord_system" in values:
            try:
                out["coord_system"] = _CODE_OF_SYSTEM[values["coord_system"]]
            except (KeyError, TypeError):
                raise ProtocolError(f"{where}: coord_system must be one of {sorted(_CODE_OF_SYSTEM)}, "
                                    f"got {values['coord_system']!r}") from None
        if "vel_scale_mm" in values:
            scale = _number(values["vel_scale_mm"], "vel_scale_mm", where)
            if scale not in (1.0, 0.1):
                raise ProtocolError(f"{where}: vel_scale_mm must be 1.0 or 0.1, got {scale!r}")
            mode = int(_number(_pick("mode", values, msg, 0), "mode", where))
            out["mode"] = mode | 0x10 if scale == 0.1 else mode & ~0x10
    return out


_ENCODABLE_DERIVED = {"velocity": {"vel_mps", "vel_scale_mm", "pressure_dbar", "ana_in2", "coord_system"},
                      "user_config": {"coord_system", "vel_scale_mm"}}
"""Derived SI names :func:`encode` accepts as values (velocity's coord_system is a label, not sent)."""


def _number(value, name: str, where: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ProtocolError(f"{where}: {name} must be a number, got {value!r}") from None


def _rounded(value, name: str, where: str):
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > 2.0**62):
        raise ProtocolError(f"{where}: {name} {value!r} is not a finite number in range")
    return np.rint(arr).astype(np.int64) if arr.ndim else int(np.rint(arr))


# ------------------------------------------------------------------------------------------
# Decoding
def decode(frame: bytes | bytearray | memoryview, context: VelocityContext | None = None) -> Message:
    """One complete record → Message (SI ``fields``, as-sent ``raw``).

    context : velocity scale and coordinate system for velocity records (default 1 mm/s,
    "unknown"). Raises ProtocolError for a wrong sync, an unknown id, a size that does not
    match, or a bad checksum.
    """
    frame = bytes(frame)
    length = record_length(frame[:4])
    spec = RECORDS[frame[1]]
    if len(frame) != length:
        raise ProtocolError(f"Nortek 0x{spec.id:02X} {spec.name}: record has {len(frame)} bytes, "
                            f"expected {length}")
    sent = frame[-2] | frame[-1] << 8
    computed = checksum(frame[:-2])
    if sent != computed:
        raise ProtocolError(f"Nortek 0x{spec.id:02X} {spec.name}: checksum 0x{sent:04X} sent, "
                            f"0x{computed:04X} computed")
    return decode_unchecked(frame, context)


def decode_unchecked(frame: bytes, context: VelocityContext | None = None) -> Message:
    """:func:`decode` of a record whose length and checksum are already verified (the framers' path)."""
    spec = RECORDS[frame[1]]
    if spec.length is None:
        return _decode_variable(spec, frame)
    layout = _layout(spec.id)
    raw = layout.split(layout.struct.unpack_from(frame, 2))
    fields = _si(spec.fields, raw)
    derive = _DERIVE.get(spec.name)
    if derive is not None:
        fields.update(derive(raw, context or _DEFAULT_CONTEXT))
    return Message(PROTOCOL, spec.name, fields, raw)


_DEFAULT_CONTEXT = VelocityContext()
_PREFIX = {0x07: struct.Struct("<3H"), 0x71: struct.Struct("<HB")}


def _decode_variable(spec: Record, frame: bytes) -> Message:
    values = _PREFIX[spec.id].unpack_from(frame, 2)
    raw = dict(zip((f.name for f in spec.fields), values, strict=True))
    fields = _si(spec.fields, raw)
    if spec.id == 0x07:
        return _decode_probe_check(frame, raw, fields)
    return _decode_imu(frame, raw, fields)


def _decode_probe_check(frame: bytes, raw: dict, fields: dict) -> Message:
    n = raw["samples"]
    body = frame[8:-2]
    if not 0 <= len(body) - 3 * n <= 1:
        raise ProtocolError(f"Nortek 0x07 probe_check: {n} samples need {3 * n} amplitude bytes, "
                            f"the record holds {len(body)}")
    amp = _readonly(np.frombuffer(body, np.uint8, 3 * n).astype(np.int64).reshape(3, n))
    raw.update(amp=amp, fill=body[3 * n:])
    fields["amp_counts"] = amp
    return Message(PROTOCOL, "probe_check", fields, raw)


def _decode_imu(frame: bytes, raw: dict, fields: dict) -> Message:
    embedded = frame[5:-2]
    ahrs_id = embedded[0]
    variant = IMU_VARIANTS.get(ahrs_id)
    fields["ahrs_id"] = raw["ahrs_id"] = ahrs_id
    if variant is None or len(frame) != variant.length:
        fields.update(ahrs_type="unknown", ahrs_checksum_ok=None)
        raw["payload"] = embedded[1:]
        return Message(PROTOCOL, "imu", fields, raw)
    fields["ahrs_type"] = variant.name
    if variant.gx3_header is None:
        values = _gx3_le_struct(variant.ahrs_id).unpack_from(embedded, 1)
        gx3_raw = _gx3_split(variant.fields, values)
        fields["ahrs_checksum_ok"] = None
        fields.update(_gx3_si(variant.fields, gx3_raw))
        raw.update(gx3_raw, trailer=embedded[1 + 4 * sum(f.count for f in variant.fields):])
        return Message(PROTOCOL, "imu", fields, raw)
    try:
        reply = gx3_codec.decode(gx3_to_wire(embedded))
    except ProtocolError:
        fields["ahrs_checksum_ok"] = False
        raw["payload"] = embedded[1:]
        return Message(PROTOCOL, "imu", fields, raw)
    fields["ahrs_checksum_ok"] = True
    fields.update(reply.fields)
    raw.update((k, v) for k, v in reply.raw.items() if k != "header")
    return Message(PROTOCOL, "imu", fields, raw)


@cache
def _swap_getter(header: int):
    """itemgetter that reverses the byte order of every multi-byte element of GX3 reply ``header``."""
    order, pos = [0], 1
    for f in GX3_REPLIES[header].fields:
        size = GX3_CODE_SIZE[f.code]
        if f.code in ("str16", "pad") or size == 1:
            order.extend(range(pos, pos + f.size))
        else:
            for start in range(pos, pos + f.size, size):
                order.extend(range(start + size - 1, start - 1, -1))
        pos += f.size
    order.extend((pos + 1, pos))  # the GX3 checksum
    return itemgetter(*order)


def gx3_to_wire(embedded: bytes | bytearray) -> bytes:
    """An IMU record's GX3 reply (Vector order: elements little-endian) ↔ the GX3's own big-endian bytes.

    The swap is its own inverse. ``embedded`` starts with the AHRS id (the GX3 header byte).
    """
    header = embedded[0]
    reply = GX3_REPLIES.get(header)
    if reply is None or len(embedded) != reply.length:
        raise ProtocolError(f"Nortek IMU: 0x{header:02X} with {len(embedded)} bytes is not a GX3 reply")
    return bytes(_swap_getter(header)(embedded))


@cache
def _gx3_le_struct(ahrs_id: int) -> struct.Struct:
    variant = IMU_VARIANTS[ahrs_id]
    return struct.Struct("<" + "".join(f"{f.count}{'f' if f.code == 'f32' else 'I'}" for f in variant.fields))


def _gx3_split(fields: tuple[Gx3Field, ...], values: tuple) -> dict[str, Any]:
    raw, i = {}, 0
    for f in fields:
        if f.shape:
            raw[f.name] = _readonly(np.array(values[i:i + f.count], dtype=np.float64).reshape(f.shape))
        else:
            raw[f.name] = values[i]
        i += f.count
    return raw


def _gx3_si(fields: tuple[Gx3Field, ...], raw: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for f in fields:
        v = raw[f.name]
        out[f.si_name] = v if f.scale is None else _readonly(v * f.scale)
        if f.si_name == "ticks":
            out["device_time_s"] = v / TICKS_PER_S
    return out


# ------------------------------------------------------------------------------------------
# Vectorised decoding (the batch decoder and the framer's runs)
_NP_CODE = {"u8": "u1", "u16": "<u2", "i16": "<i2", "u32": "<u4"}
COLUMN_RECORDS = frozenset({0x10, 0x11, 0x12})
"""Fixed records :func:`decode_records` decodes column-wise (velocity, system, velocity header)."""


@cache
def record_dtype(record_id: int) -> np.dtype:
    """numpy structured dtype of one fixed-length record as sent (sync, id, fields, checksum)."""
    spec = record_spec(record_id)
    if spec.length is None:
        raise ProtocolError(f"Nortek 0x{record_id:02X} {spec.name} has a variable length")
    parts: list[tuple] = [("sync", "u1"), ("id", "u1")]
    for f in spec.fields:
        if f.code in _NP_CODE:
            code = _NP_CODE[f.code]
            parts.append((f.name, code, f.array_shape) if f.array_shape else (f.name, code))
        else:
            parts.append((f.name, f"V{f.size}"))
    parts.append(("checksum", "<u2"))
    return np.dtype(parts)


@cache
def imu_record_dtype(ahrs_id: int) -> np.dtype:
    """numpy structured dtype of one IMU record of a known AHRS id (:data:`IMU_VARIANTS`), as sent."""
    variant = IMU_VARIANTS[ahrs_id]
    parts: list[tuple] = [("sync", "u1"), ("id", "u1"), ("size_words", "<u2"), ("ensemble_count", "u1"),
                          ("ahrs_id", "u1")]
    for f in variant.fields:
        code = "<f4" if f.code == "f32" else "<u4"
        parts.append((f.name, code, f.shape) if f.shape else (f.name, code))
    if variant.gx3_header is not None:
        parts.append(("ahrs_checksum", "<u2"))
    else:
        parts.append(("trailer", f"V{variant.trailer}"))
    parts.append(("checksum", "<u2"))
    return np.dtype(parts)


def decode_records(records: np.ndarray, record_id: int,
                   contexts: list[VelocityContext] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """N verified records of one type in :data:`COLUMN_RECORDS` → ``(fields, raw)`` columns.

    records : (N,) array of :func:`record_dtype`. contexts : the velocity context of each
    record (velocity data; default 1 mm/s, "unknown"). Columns: scalars (N,) int64 or
    float64, vectors (N, n) read-only, text and bytes as lists; row i equals the values
    :func:`decode` gives for record i (same keys, same order).
    """
    if record_id not in COLUMN_RECORDS:
        raise ProtocolError(f"Nortek: record 0x{record_id:02X} is not decoded column-wise")
    spec = RECORDS[record_id]
    raw: dict[str, Any] = {}
    for f in spec.fields:
        col = records[f.name]
        if f.code in INTEGER_CODES:
            raw[f.name] = _readonly(col.astype(np.int64))
        else:
            raw[f.name] = [v.tobytes() for v in col]
    fields: dict[str, Any] = {}
    for f in spec.fields:
        if f.si_name is None:
            continue
        v = raw[f.name]
        if f.code == "bcd":
            clocks = [bcd_clock(b) for b in v]
            fields[f"{f.si_name}_s"] = np.array([c[0] for c in clocks], dtype=np.float64)
            fields[f"{f.si_name}_iso"] = [c[1] for c in clocks]
        else:
            fields[f.si_name] = v if f.scale is None else _readonly(v * f.scale)
    if spec.name == "velocity":
        ctx = contexts if contexts is not None else [_DEFAULT_CONTEXT] * len(records)
        scale = np.array([c.vel_scale_mm for c in ctx], dtype=np.float64)
        fields["vel_mps"] = _readonly(raw["vel"] * (scale * 1e-3)[:, None])
        fields["vel_scale_mm"] = scale
        fields["coord_system"] = [c.coord_system for c in ctx]
        fields["pressure_dbar"] = (raw["pressure_msb"] * 65536 + raw["pressure_lsw"]) * 0.001
        fields["ana_in2"] = raw["ana_in2_msb"] * 256 + raw["ana_in2_lsb"]
    return fields, raw


def decode_imu_records(records: np.ndarray,
                       ahrs_id: int) -> tuple[dict[str, Any], dict[str, Any], np.ndarray]:
    """N verified IMU records of one known AHRS id → ``(fields, raw, ok)`` columns.

    records : (N,) array of :func:`imu_record_dtype`. ok : (N,) bool, the embedded GX3
    checksum agrees (all True for a variant without one). Rows that are ok equal the values
    :func:`decode` gives; the others hold whatever the damaged bytes say (``decode`` keeps
    their payload instead).
    """
    variant = IMU_VARIANTS[ahrs_id]
    n = len(records)
    if variant.gx3_header is not None:
        body = GX3_REPLIES[ahrs_id].length - 2  # GX3 header and fields
        rows = np.ascontiguousarray(records).view(np.uint8).reshape(n, variant.length)[:, 5:5 + body]
        ok = rows.sum(axis=1, dtype=np.uint16) == records["ahrs_checksum"]
        checked: list = ok.tolist()
    else:
        ok, checked = np.ones(n, dtype=bool), [None] * n
    raw: dict[str, Any] = {"size_words": records["size_words"].astype(np.int64),
                           "ensemble_count": records["ensemble_count"].astype(np.int64),
                           "ahrs_id": np.full(n, ahrs_id, dtype=np.int64)}
    fields: dict[str, Any] = {"ensemble_count": raw["ensemble_count"], "ahrs_id": raw["ahrs_id"],
                              "ahrs_type": [variant.name] * n, "ahrs_checksum_ok": checked}
    for f in variant.fields:
        if f.code == "f32":
            v = _readonly(records[f.name].astype(np.float64))
            raw[f.name] = v
            fields[f.si_name] = v if f.scale is None else _readonly(v * f.scale)
        else:
            ticks = records[f.name].astype(np.int64)
            raw[f.name] = fields[f.si_name] = ticks
            fields["device_time_s"] = ticks / TICKS_PER_S
    if variant.gx3_header is None:
        raw["trailer"] = [v.tobytes() for v in records["trailer"]]
    return fields, raw, ok


# ------------------------------------------------------------------------------------------
# Encoding
def _wire_value(f: Field, value, where: str) -> list:
    """A raw value → what struct packs for field ``f`` (flat list)."""
    if f.code == "str":
        try:
            data = str(value).encode("latin-1")
        except UnicodeEncodeError:
            raise ProtocolError(f"{where}: {f.name} {value!r} is not latin-1 text") from None
        if len(data) > f.n:
            raise ProtocolError(f"{where}: {f.name} {value!r} is longer than {f.n} bytes")
        return [data.ljust(f.n, b"\0")]
    if f.code in ("pad", "bcd"):
        try:
            data = bytes(value)
        except (TypeError, ValueError):
            raise ProtocolError(f"{where}: {f.name} needs bytes, got {value!r}") from None
        if len(data) != f.size:
            raise ProtocolError(f"{where}: {f.name} needs {f.size} bytes, got {len(data)}")
        return [data]
    try:
        arr = np.asarray(value, dtype=object)
    except (TypeError, ValueError):
        raise ProtocolError(f"{where}: bad value for {f.name}: {value!r}") from None
    if arr.shape != f.array_shape:
        raise ProtocolError(f"{where}: {f.name} needs shape {f.array_shape}, got {arr.shape}")
    lo, hi = INT_RANGE[f.code]
    out = []
    for v in arr.reshape(-1).tolist():
        try:
            iv = int(v)
        except (TypeError, ValueError, OverflowError):
            raise ProtocolError(f"{where}: {f.name} value {v!r} is not an integer") from None
        if iv != v or not lo <= iv <= hi:
            raise ProtocolError(f"{where}: {f.name} value {v!r} does not fit a {f.code} ({lo}–{hi})")
        out.append(iv)
    return out


def _from_si(f: Field, value, where: str):
    if f.code == "bcd":
        return clock_bcd(value)
    if f.scale is None:
        return value
    try:
        return _rounded(np.asarray(value, dtype=np.float64) / f.scale, f.si_name, where)
    except (TypeError, ValueError):
        raise ProtocolError(f"{where}: bad SI value for {f.si_name}: {value!r}") from None


def _default(f: Field):
    if f.code == "str":
        return ""
    if f.code in ("pad", "bcd"):
        return bytes(f.size)
    return np.zeros(f.array_shape, dtype=np.int64) if f.array_shape else 0


def _si_key(f: Field) -> str | None:
    return f"{f.si_name}_s" if f.code == "bcd" and f.si_name else f.si_name


def _collect(spec: Record, fields: tuple[Field, ...], message: Message | None, values: dict[str, Any],
             where: str) -> list:
    """Wire values for ``fields``: explicit values (raw or SI name), then the message's raw, then SI."""
    for f in fields:
        if f.code == "bcd" and f.si_name and f"{f.si_name}_iso" in values:
            raise ProtocolError(f"{where}: {f.si_name}_iso is derived; give {f.si_name}_s or {f.name}")
    wire: list = []
    for f in fields:
        si = _si_key(f)
        if f.name in values:
            raw = values[f.name]
        elif si in values:
            raw = _from_si(f, values[si], where)
        elif message is not None and f.name in message.raw:
            raw = message.raw[f.name]
        elif message is not None and si in message.fields:
            raw = _from_si(f, message.fields[si], where)
        else:
            raw = _default(f)
        wire.extend(_wire_value(f, raw, where))
    return wire


def encode(message: Message | str, **values) -> bytes:
    """Bytes of a record (size field and checksum set) from a Message or a type name.

    ``values`` override fields by raw name (vendor units: ``vel`` in counts, ``heading`` in
    0.1°) or SI name (``vel_mps`` with ``vel_scale_mm``, ``heading_rad``, ``clock_s``); a
    message supplies the rest (its raw values first, so a decoded record re-encodes to the same
    bytes); anything still missing is zero. IMU records take ``ahrs_id`` (default 0xCC),
    ``ensemble_count`` and the GX3 reply's fields (raw or SI names of :mod:`acq.gx3.table`), or
    ``payload`` (the bytes after the AHRS id, sent as given).
    """
    msg = message if isinstance(message, Message) else None
    name = msg.type if msg is not None else message
    if msg is not None and msg.protocol != PROTOCOL:
        raise ProtocolError(f"Nortek: cannot encode a {msg.protocol} message")
    spec = RECORD_BY_NAME.get(name) if isinstance(name, str) else None
    if spec is None:
        raise ProtocolError(f"Nortek: unknown record type {name!r} (known: {', '.join(RECORD_BY_NAME)})")
    where = f"Nortek 0x{spec.id:02X} {spec.name}"
    if spec.name == "imu":
        return _encode_imu(spec, msg, values, where)
    if spec.name == "probe_check":
        return _encode_probe_check(spec, msg, values, where)
    _check_names(spec, values, where)
    if "size_words" in values:
        raise ProtocolError(f"{where}: size_words is set by the encoder")
    values = {**values, **_inverse(spec, values, msg, where)}
    wire = _collect(spec, spec.fields, msg, values, where)
    if spec.has_size:
        wire[0] = spec.length // 2
    body = bytes((SYNC, spec.id)) + _layout(spec.id).struct.pack(*wire)
    return body + checksum(body).to_bytes(2, "little")


def _check_names(spec: Record, values: dict[str, Any], where: str) -> None:
    known = {f.name for f in spec.fields} | {_si_key(f) for f in spec.fields if f.si_name}
    known |= _ENCODABLE_DERIVED.get(spec.name, set())
    extra = set(values) - known
    if extra:
        derived = extra & (_DERIVED_ONLY.get(spec.name, set()) | {"clock_iso", "clock_deploy_iso"})
        if derived:
            raise ProtocolError(f"{where}: {', '.join(sorted(derived))} derived from other fields; "
                                f"give the raw fields instead")
        raise ProtocolError(f"{where}: unknown field(s) {', '.join(sorted(extra))}; "
                            f"known: {', '.join(sorted(k for k in known if k))}")


def _frame(record_id: int, body: bytes) -> bytes:
    """A variable record around ``body`` (bytes after the size field): sync, id, size, body, checksum."""
    length = 4 + len(body) + 2
    if length % 2:
        raise ProtocolError(f"Nortek 0x{record_id:02X}: record of {length} bytes is not whole words")
    top = RECORDS[record_id].max_length
    if length > top:
        raise ProtocolError(f"Nortek 0x{record_id:02X}: record of {length} bytes exceeds {top}")
    head = bytes((SYNC, record_id)) + (length // 2).to_bytes(2, "little") + body
    return head + checksum(head).to_bytes(2, "little")


def _pick(name: str, values: dict, msg: Message | None, default):
    if name in values:
        return values[name]
    if msg is not None and name in msg.raw:
        return msg.raw[name]
    if msg is not None and name in msg.fields:
        return msg.fields[name]
    return default


def _encode_probe_check(spec: Record, msg: Message | None, values: dict, where: str) -> bytes:
    extra = set(values) - {"first_sample", "amp", "amp_counts", "fill"}
    if extra:
        raise ProtocolError(f"{where}: unknown or derived field(s) {', '.join(sorted(extra))}")
    amp = values.get("amp", values.get("amp_counts", _pick("amp", {}, msg, np.zeros((3, 0), dtype=np.int64))))
    amp = np.asarray(amp)
    if amp.ndim != 2 or amp.shape[0] != 3 or (amp.size and (amp.min() < 0 or amp.max() > 255)):
        raise ProtocolError(f"{where}: amp needs shape (3, samples) of counts 0–255, got shape {amp.shape}")
    n = amp.shape[1]
    fill = bytes(_pick("fill", values, msg, b"\0" if n % 2 else b""))
    if len(fill) != (3 * n) % 2:
        raise ProtocolError(f"{where}: {n} samples need {(3 * n) % 2} fill byte(s), got {len(fill)}")
    first = _wire_value(spec.fields[2], _pick("first_sample", values, msg, 0), where)[0]
    body = struct.pack("<HH", n, first) + amp.astype(np.uint8).tobytes() + fill
    return _frame(0x07, body)


def _encode_imu(spec: Record, msg: Message | None, values: dict, where: str) -> bytes:
    count = _wire_value(spec.fields[1], _pick("ensemble_count", values, msg, 0), where)[0]
    ahrs_id = int(_pick("ahrs_id", values, msg, 0xCC))
    if not 0 <= ahrs_id <= 0xFF:
        raise ProtocolError(f"{where}: ahrs_id {ahrs_id!r} is not a byte")
    rest = {k: v for k, v in values.items() if k not in ("ensemble_count", "ahrs_id")}
    payload = rest.pop("payload", None)
    if payload is None and msg is not None and "payload" in msg.raw and not rest:
        payload = msg.raw["payload"]
    if payload is not None:
        if rest:
            raise ProtocolError(f"{where}: payload excludes field values ({', '.join(sorted(rest))})")
        return _frame(0x71, bytes((count, ahrs_id)) + bytes(payload))
    variant = IMU_VARIANTS.get(ahrs_id)
    if variant is None:
        known = ", ".join(f"0x{a:02X}" for a in sorted(IMU_VARIANTS))
        raise ProtocolError(f"{where}: AHRS id 0x{ahrs_id:02X} not in {known}; give payload bytes instead")
    gx3_values = _gx3_values(variant, msg, rest, where)
    if variant.gx3_header is None:
        trailer = bytes(rest.pop("trailer", _pick("trailer", {}, msg, bytes(variant.trailer))))
        if len(trailer) != variant.trailer:
            raise ProtocolError(f"{where}: trailer needs {variant.trailer} bytes, got {len(trailer)}")
        flat = []
        for f in variant.fields:
            v = gx3_values[f.name]
            flat.extend(np.asarray(v, dtype=np.float64).reshape(-1).tolist() if f.shape else [v])
        try:
            packed = _gx3_le_struct(ahrs_id).pack(*flat)
        except (struct.error, OverflowError) as exc:
            raise ProtocolError(f"{where}: {exc}") from None
        return _frame(0x71, bytes((count, ahrs_id)) + packed + trailer)
    wire = gx3_codec.encode(GX3_REPLIES[ahrs_id].name, **gx3_values)
    return _frame(0x71, bytes((count,)) + gx3_to_wire(wire))


def _gx3_values(variant: ImuVariant, msg: Message | None, values: dict, where: str) -> dict[str, Any]:
    """The GX3 fields of ``variant`` by raw name: explicit values (raw or SI), then the message's."""
    by_si = {f.si_name: f for f in variant.fields if f.si_name}
    by_raw = {f.name: f for f in variant.fields}
    derived = {"device_time_s", "ahrs_type", "ahrs_checksum_ok"} & set(values)
    if derived:
        raise ProtocolError(f"{where}: {', '.join(sorted(derived))} derived; "
                            f"give ticks and the sensor values")
    extra = set(values) - set(by_si) - set(by_raw) - ({"trailer"} if variant.gx3_header is None else set())
    if extra:
        raise ProtocolError(f"{where}: unknown field(s) {', '.join(sorted(extra))} for AHRS id "
                            f"0x{variant.ahrs_id:02X}; known: {', '.join(sorted(set(by_si) | set(by_raw)))}")
    out: dict[str, Any] = {}
    for f in variant.fields:
        if f.name in values:
            out[f.name] = values[f.name]
        elif f.si_name in values:
            out[f.name] = _gx3_raw_from_si(f, values[f.si_name], where)
        elif msg is not None and f.name in msg.raw:
            out[f.name] = msg.raw[f.name]
        elif msg is not None and f.si_name in msg.fields:
            out[f.name] = _gx3_raw_from_si(f, msg.fields[f.si_name], where)
        else:
            out[f.name] = np.zeros(f.shape) if f.shape else 0
    return out


def _gx3_raw_from_si(f: Gx3Field, value, where: str):
    if f.scale is None:
        return value
    try:
        return np.asarray(value, dtype=np.float64) / f.scale
    except (TypeError, ValueError):
        raise ProtocolError(f"{where}: bad SI value for {f.si_name}: {value!r}") from None
