"""Vectorised GX3 decoding of a whole raw capture, and vectorised encoding of many frames.

:func:`decode_capture` frames a capture with the same rules and the same code as the
streaming framer (:func:`acq.gx3.framer.scan` over the whole capture, as
``Gx3Framer.feed(data) + flush()``), so it finds exactly the same frames, counts the same
skipped bytes and bad checksums, and gives the same values: runs of back-to-back frames are
verified with numpy row sums, and every data reply type is decoded at once from a numpy
structured dtype (zero-copy when the capture is one clean run). Control replies (rare) are
decoded one by one and returned as frames.

:func:`encode_frames` builds N data frames of one type from columns (the emulator and the
benchmarks use it); it is the vectorised inverse of :func:`decode_capture`.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from acq.errors import ProtocolError
from acq.gx3.codec import _decode_unchecked, decode_records, record_dtype
from acq.gx3.framer import _accept_set, _Grammar, _ScanState, scan
from acq.gx3.table import DATA_HEADERS, FLAG_LITTLE_ENDIAN, REPLIES, REPLY_BY_NAME
from acq.message import Frame, FramerStats

__all__ = ["Gx3Capture", "Gx3Table", "decode_capture", "encode_frames"]


@dataclass(frozen=True)
class Gx3Table:
    """All frames of one data reply type in a capture, as columns.

    offset : (N,) int64 stream offset of each frame. fields : SI columns, e.g.
    ``accel_mps2`` (N, 3) m/s², μ; ``gyro_radps`` (N, 3) rad/s, μ; ``orientation_matrix``
    (N, 3, 3); ``ticks`` (N,) int64; ``device_time_s`` (N,) s. raw : as-sent columns
    (``accel`` (N, 3) g, ``timer`` …). records : (N,) structured array of the frames as sent
    (a view of the capture when it is one clean run; byte order of the first run).
    """

    type: str
    header: int
    offset: np.ndarray
    fields: dict[str, np.ndarray]
    raw: dict[str, np.ndarray]
    records: np.ndarray

    def __len__(self) -> int:
        return len(self.offset)


@dataclass(frozen=True)
class Gx3Capture:
    """Result of :func:`decode_capture`: data tables by type name, control replies, statistics."""

    tables: dict[str, Gx3Table]
    replies: list[Frame] = field(default_factory=list)
    stats: FramerStats = field(default_factory=FramerStats)


def decode_capture(data: bytes | bytearray | memoryview, header: int | str | Iterable[int] = "auto", *,
                   little_endian: bool = False, follow_settings: bool = True) -> Gx3Capture:
    """Decode a raw GX3 capture.

    Parameters
    ----------
    data : the bytes as read from the port.
    header : "auto" (every reply in the table), one header byte (e.g. 0xCC: other frames
        count as skipped bytes), or several.
    little_endian, follow_settings : as for :class:`acq.gx3.framer.Gx3Framer`.
    """
    accept = None if (isinstance(header, str) and header == "auto") else (
        [header] if isinstance(header, int) else header)
    if isinstance(accept, str):
        raise ProtocolError(f"GX3 decode_capture: header must be 'auto' or header bytes, got {header!r}")
    grammar = _Grammar(_accept_set(accept))
    buf = bytes(data) if not isinstance(data, bytes) else data
    stats = FramerStats(bytes_in=len(buf))
    runs, _ = scan(buf, 0, grammar, _ScanState(), stats, final=True, max_run=len(buf))

    replies: list[Frame] = []
    groups: dict[tuple[int, bool], list[tuple[int, int]]] = defaultdict(list)
    le = bool(little_endian)
    for start, h, k in runs:
        if h in DATA_HEADERS:
            groups[(h, le)].append((start, k))
            continue
        spec = REPLIES[h]
        raw = buf[start:start + spec.length]
        msg = _decode_unchecked(spec, raw, le)
        if h == 0xDB and follow_settings:
            le = bool(msg.raw["flags"] & FLAG_LITTLE_ENDIAN)
        replies.append(Frame(raw, msg, start))

    parts: dict[int, list[tuple[np.ndarray, dict, dict, np.ndarray]]] = defaultdict(list)
    for (h, order), group in groups.items():
        offsets, records = _gather(buf, h, order, group)
        fields, raw = decode_records(records, h)
        parts[h].append((offsets, fields, raw, records))
    tables = {REPLIES[h].name: _merge(h, p) for h, p in sorted(parts.items())}
    return Gx3Capture(tables, replies, stats)


def _gather(buf: bytes, h: int, little_endian: bool, group: list[tuple[int, int]]):
    """Offsets and structured records of the runs ``[(start, count)]`` of header ``h``."""
    dtype = record_dtype(h, little_endian)
    length = dtype.itemsize
    if len(group) == 1:
        start, k = group[0]
        records = np.frombuffer(buf, dtype=dtype, count=k, offset=start)
        return start + length * np.arange(k, dtype=np.int64), records
    starts = np.array([s for s, _ in group], dtype=np.int64)
    counts = np.array([k for _, k in group], dtype=np.int64)
    first = np.repeat(starts - length * np.concatenate(([0], np.cumsum(counts)[:-1])), counts)
    offsets = first + length * np.arange(counts.sum(), dtype=np.int64)
    overlapping = np.ndarray(shape=(len(buf) - length + 1,), dtype=dtype, buffer=buf, strides=(1,))
    return offsets, overlapping[offsets]


def _merge(h: int, parts: list) -> Gx3Table:
    name = REPLIES[h].name
    if len(parts) == 1:
        offsets, fields, raw, records = parts[0]
        return Gx3Table(name, h, offsets, fields, raw, records)
    offsets = np.concatenate([p[0] for p in parts])
    order = np.argsort(offsets, kind="stable")

    def cat(key: str, which: int) -> np.ndarray:
        col = np.concatenate([p[which][key] for p in parts])[order]
        col.flags.writeable = False
        return col

    fields = {k: cat(k, 1) for k in parts[0][1]}
    raw = {k: cat(k, 2) for k in parts[0][2]}
    return Gx3Table(name, h, offsets[order], fields, raw, parts[0][3])


def encode_frames(name: str | int, n: int | None = None, *, little_endian: bool = False, **columns) -> bytes:
    """N back-to-back data frames of one type from columns (raw names in vendor units or SI names).

    Columns have N rows and the field's shape per row (``accel_mps2`` (N, 3) m/s², ``ticks``
    (N,)); a missing field is zero. ``n`` is needed only when no column is given.
    """
    spec = REPLY_BY_NAME.get(name) if isinstance(name, str) else REPLIES.get(name)
    if spec is None:
        raise ProtocolError(f"GX3 encode_frames: unknown reply {name!r}")
    if not spec.is_data:
        raise ProtocolError(f"GX3 encode_frames: {spec.name} is not a data reply")
    known = {f.name: f for f in spec.fields} | {f.si_name: f for f in spec.fields if f.si_name}
    if "device_time_s" in columns:
        raise ProtocolError(f"GX3 encode_frames {spec.name}: device_time_s is derived from the timer; "
                            f"give ticks instead")
    unknown = set(columns) - set(known)
    if unknown:
        raise ProtocolError(f"GX3 encode_frames {spec.name}: unknown column(s) {', '.join(sorted(unknown))}")
    lengths = {len(np.asarray(v)) for v in columns.values()}
    if n is not None:
        lengths.add(n)
    if len(lengths) != 1:
        raise ProtocolError(f"GX3 encode_frames {spec.name}: columns of unequal length {sorted(lengths)}")
    count = lengths.pop()
    records = np.zeros(count, dtype=record_dtype(spec.header, little_endian))
    records["header"] = spec.header
    for f in spec.fields:
        if f.name in columns:
            value = np.asarray(columns[f.name])
        elif f.si_name in columns:
            value = np.asarray(columns[f.si_name])
            if f.scale is not None:
                value = value / f.scale
        else:
            continue
        if value.shape != (count, *f.shape):
            raise ProtocolError(f"GX3 encode_frames {spec.name}: {f.name} needs shape {(count, *f.shape)}, "
                                f"got {value.shape}")
        top = None if f.code == "f32" else np.iinfo(records[f.name].dtype).max
        if top is not None and value.size and (value.min() < 0 or value.max() > top):
            raise ProtocolError(f"GX3 encode_frames {spec.name}: {f.name} out of range for {f.code}")
        with np.errstate(over="raise", invalid="ignore"):
            try:
                records[f.name] = value
            except FloatingPointError:
                raise ProtocolError(f"GX3 encode_frames {spec.name}: {f.name} does not fit float32") from None
    rows = records.view(np.uint8).reshape(count, spec.length)
    records["checksum"] = rows[:, :-2].sum(axis=1, dtype=np.uint16)
    return records.tobytes()
