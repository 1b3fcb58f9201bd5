"""Vectorised decoding of a whole raw Nortek Vector capture into numpy structured arrays.

:func:`decode_capture` frames a capture with the streaming framer's own rules and code
(:func:`acq.nortek.framer.scan` over the whole capture, as ``NortekFramer.feed(data) +
flush()``): the same records, skipped bytes and bad checksums. The frequent records —
velocity data, system data, IMU data — are then decoded column-wise from numpy structured
dtypes built from :mod:`acq.nortek.table`; the rare ones (configurations, velocity headers,
probe checks) are decoded one by one by :mod:`acq.nortek.codec` and returned as frames. Values
are those of the framer's messages, element for element:

* ``velocity`` columns equal the message fields (``vel_mps`` (N, 3) m/s with the scale and
  ``coord_system`` of the user configuration in force at each record), plus ``vel_counts``
  (N, 3), the raw counts;
* ``system`` columns equal the message fields (``clock_s`` NaN and ``clock_iso`` "" for an
  invalid clock);
* ``imu`` has the union of the SI fields of every IMU variant (μ frame); a field the
  record's variant lacks is NaN (``ticks`` −1), and ``ahrs_checksum_ok`` is 1 / 0 / −1 for
  True / False / None.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from acq.message import Frame, FramerStats
from acq.nortek.codec import (
    VelocityContext,
    decode_imu_records,
    decode_records,
    decode_unchecked,
    imu_record_dtype,
    record_dtype,
)
from acq.nortek.framer import gather, scan
from acq.nortek.table import IMU_VARIANTS, RECORD_BY_NAME

__all__ = ["NortekCapture", "decode_capture"]

_VELOCITY, _SYSTEM, _IMU = (RECORD_BY_NAME[n].id for n in ("velocity", "system", "imu"))


@dataclass(frozen=True)
class NortekCapture:
    """Result of :func:`decode_capture`.

    velocity, system, imu : structured (N,) arrays, one row per record, with an ``offset``
    (stream offset of the record) column and the columns named in the module docstring.
    frames : the other records (configurations, headers, probe checks), decoded. stats : what
    a :class:`~acq.nortek.framer.NortekFramer` fed the whole capture and flushed reports.
    context : the velocity context in force at the end of the capture.
    """

    velocity: np.ndarray
    system: np.ndarray
    imu: np.ndarray
    frames: list[Frame] = field(default_factory=list)
    stats: FramerStats = field(default_factory=FramerStats)
    context: VelocityContext = field(default_factory=VelocityContext)


def _imu_si_fields() -> dict[str, tuple[str, tuple[int, ...]]]:
    """SI name → (numpy type, shape) over every IMU variant."""
    out: dict[str, tuple[str, tuple[int, ...]]] = {}
    for v in IMU_VARIANTS.values():
        for f in v.fields:
            out[f.si_name] = ("i8", ()) if f.si_name == "ticks" else ("f8", f.shape)
        if any(f.si_name == "ticks" for f in v.fields):
            out["device_time_s"] = ("f8", ())
    return out


_IMU_SI = _imu_si_fields()
_VELOCITY_OUT = np.dtype([
    ("offset", "i8"), ("count", "i8"), ("vel_counts", "i8", (3,)), ("vel_mps", "f8", (3,)),
    ("vel_scale_mm", "f8"), ("coord_system", "U7"), ("amp_counts", "i8", (3,)), ("corr_pct", "i8", (3,)),
    ("pressure_dbar", "f8"), ("ana_in1", "i8"), ("ana_in2", "i8")])
_IMU_OUT = np.dtype([("offset", "i8"), ("ensemble_count", "i8"), ("ahrs_id", "i8"), ("ahrs_type", "U32"),
                     ("ahrs_checksum_ok", "i1")]
                    + [(k, t, s) if s else (k, t) for k, (t, s) in _IMU_SI.items()])


def _system_out() -> np.dtype:
    parts: list[tuple] = [("offset", "i8")]
    for f in RECORD_BY_NAME["system"].fields:
        if f.code == "bcd":
            parts += [(f"{f.si_name}_s", "f8"), (f"{f.si_name}_iso", "U19")]
        elif f.si_name is not None:
            parts.append((f.si_name, "f8" if f.scale is not None else "i8"))
    return np.dtype(parts)


_SYSTEM_OUT = _system_out()


def decode_capture(data: bytes | bytearray | memoryview,
                   context: VelocityContext | None = None) -> NortekCapture:
    """Decode a raw Vector capture (a ``.VEC`` file or the bytes read from the port).

    context : the velocity context before the first user-configuration record, as for
    :class:`acq.nortek.framer.NortekFramer`.
    """
    buf = bytes(data)
    stats = FramerStats(bytes_in=len(buf))
    found, _ = scan(buf, 0, stats, final=True)
    ctx = context or VelocityContext()
    vel_at, vel_ctx, sys_at, imu_at, frames = [], [], [], [], []
    for start, length in found:
        rid = buf[start + 1]
        if rid == _VELOCITY:
            vel_at.append(start)
            vel_ctx.append(ctx)
        elif rid == _SYSTEM:
            sys_at.append(start)
        elif rid == _IMU:
            imu_at.append((start, length))
        else:
            msg = decode_unchecked(buf[start:start + length], ctx)
            if msg.type == "user_config":
                ctx = VelocityContext.from_user_config(msg)
            stats.frames[msg.type] += 1
            frames.append(Frame(buf[start:start + length], msg, start))
    for name, rows in (("velocity", vel_at), ("system", sys_at), ("imu", imu_at)):
        if rows:
            stats.frames[name] += len(rows)
    return NortekCapture(_velocity(buf, vel_at, vel_ctx), _system(buf, sys_at), _imu(buf, imu_at),
                         frames, stats, ctx)


def _table(dtype: np.dtype, offsets, fields: dict, extra: dict | None = None) -> np.ndarray:
    out = np.zeros(len(offsets), dtype=dtype)
    out["offset"] = offsets
    for name, col in {**fields, **(extra or {})}.items():
        if name in dtype.names:
            out[name] = col
    return out


def _velocity(buf: bytes, at: list[int], contexts: list[VelocityContext]) -> np.ndarray:
    rec = gather(buf, np.asarray(at, dtype=np.int64), record_dtype(_VELOCITY))
    fields, raw = decode_records(rec, _VELOCITY, contexts)
    return _table(_VELOCITY_OUT, at, fields, {"vel_counts": raw["vel"]})


def _system(buf: bytes, at: list[int]) -> np.ndarray:
    rec = gather(buf, np.asarray(at, dtype=np.int64), record_dtype(_SYSTEM))
    return _table(_SYSTEM_OUT, at, decode_records(rec, _SYSTEM)[0])


def _imu(buf: bytes, at: list[tuple[int, int]]) -> np.ndarray:
    out = np.zeros(len(at), dtype=_IMU_OUT)
    for name, (kind, _) in _IMU_SI.items():
        out[name] = -1 if kind == "i8" else np.nan
    out["ahrs_checksum_ok"] = -1
    out["ahrs_type"] = "unknown"
    if not at:
        return out
    starts = np.array([s for s, _ in at], dtype=np.int64)
    lengths = np.array([n for _, n in at], dtype=np.int64)
    out["offset"] = starts
    out["ensemble_count"] = np.frombuffer(buf, np.uint8)[starts + 4]
    ahrs = np.frombuffer(buf, np.uint8)[starts + 5].astype(np.int64)
    out["ahrs_id"] = ahrs
    for variant in IMU_VARIANTS.values():
        sel = np.flatnonzero((ahrs == variant.ahrs_id) & (lengths == variant.length))
        if not len(sel):
            continue
        fields, _, ok = decode_imu_records(gather(buf, starts[sel], imu_record_dtype(variant.ahrs_id)),
                                           variant.ahrs_id)
        out["ahrs_type"][sel] = variant.name
        checked = fields.pop("ahrs_checksum_ok")
        out["ahrs_checksum_ok"][sel] = [-1 if c is None else int(c) for c in checked]
        keep = sel[ok]
        for name, col in fields.items():
            if name in _IMU_SI:
                out[name][keep] = np.asarray(col)[ok]
    return out
