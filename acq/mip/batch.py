"""Vectorised MIP: find and check every packet of a byte block with numpy, decode IMU data
into structured arrays, encode IMU packets in bulk.

:func:`locate` is the framing rule of :class:`acq.mip.framer.MipFramer` applied to a whole
block at once: candidates are every ``75 65``; a candidate is a frame when its Fletcher
checksum agrees (computed for all candidates from running sums mod 256), its descriptor set
is valid and its fields tile the payload; frames are taken greedily from the start, a failed
candidate costs one byte. :func:`decode_capture` runs it over a raw capture (in blocks, with
the framer's carry-over) and returns IMU tables whose values are bit-identical to the
framer's messages.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from acq.errors import ProtocolError
from acq.message import Frame, FramerStats
from acq.mip.codec import decode_payload, split_fields
from acq.mip.table import CHECKSUM_LEN, FIELDS, HEADER_LEN, IMU_SET, FieldSpec, Member, read_only

__all__ = ["Located", "MipCapture", "Skeleton", "decode_capture", "decode_group", "encode_imu", "locate"]

INCOMPLETE, OK, BAD_CHECKSUM, MALFORMED = 0, 1, 2, 3
MAX_SKELETONS = 32        # distinct field layouts matched vectorised per block; the rest one by one
BLOCK_BYTES = 1 << 23     # decode_capture works through captures in blocks of this size
_RAMP = np.arange(256, dtype=np.uint8)   # i mod 256


@dataclass(frozen=True)
class Skeleton:
    """Layout of a packet: descriptor set, packet length, (descriptor, data offset, data length)
    of each field (offsets from the packet start)."""

    descriptor_set: int
    length: int
    fields: tuple[tuple[int, int, int], ...]

    @property
    def regular_imu(self) -> bool:
        """An IMU packet whose fields are all in the table, once each, with their table size."""
        if self.descriptor_set != IMU_SET:
            return False
        descs = [d for d, _, _ in self.fields]
        if len(set(descs)) != len(descs):
            return False
        return all((IMU_SET, d) in FIELDS and FIELDS[(IMU_SET, d)].data_size == n for d, _, n in self.fields)


@dataclass
class Located:
    """Frames found in a block and what was decided about the rest.

    starts, lengths : (K,) int64 frame offsets and lengths in the block. groups : (K,) index
    into ``skeletons`` of each frame's layout, −1 when its layout was not grouped.
    consumed : bytes decided (in frames or skipped); the block from there on is pending.
    need : pending length at which a scan can decide more (0: any new byte).
    truncated : offsets of candidates cut off by the end of the block (final scans only).
    """

    starts: np.ndarray
    lengths: np.ndarray
    groups: np.ndarray
    skeletons: list[Skeleton]
    skipped: int
    bad_checksums: int
    malformed: int
    consumed: int
    need: int
    truncated: list[int] = field(default_factory=list)


def locate(data, final: bool = False) -> Located:
    """Apply the framing rule to ``data`` (bytes-like); ``final``: no more bytes will come, so
    candidates running past the end are dropped (one byte each) instead of awaited."""
    view = memoryview(data).cast("B")
    arr = np.frombuffer(view, dtype=np.uint8)
    n = arr.size
    cand = np.flatnonzero((arr[:-1] == 0x75) & (arr[1:] == 0x65)) if n >= 2 else np.empty(0, np.int64)
    has_len = cand + HEADER_LEN <= n
    length = np.zeros(cand.size, np.int64)
    length[has_len] = arr[cand[has_len] + 3].astype(np.int64) + HEADER_LEN + CHECKSUM_LEN
    complete = has_len & (cand + length <= n)
    status = np.full(cand.size, INCOMPLETE, np.int8)
    status[complete] = _checksum_status(arr, cand[complete], length[complete])
    groups = np.full(cand.size, -1, np.int64)
    skeletons = _check_fields(view, arr, cand, length, status, groups)
    starts, lengths, kept = _greedy(cand, length, status)

    ends = starts + lengths
    j = np.searchsorted(starts, cand, side="right") - 1
    inside = (j >= 0) & (cand < ends[np.maximum(j, 0)]) if starts.size else np.zeros(cand.size, bool)
    free = ~inside
    stop = None
    need = 0
    truncated: list[int] = []
    if not final:
        waiting = np.flatnonzero(free & (status == INCOMPLETE))
        if waiting.size:
            q = int(waiting[0])
            stop = int(cand[q])
            need = int(length[q]) if has_len[q] else HEADER_LEN
            before = starts < stop
            starts, lengths, kept = starts[before], lengths[before], kept[before]
    else:
        truncated = cand[free & (status == INCOMPLETE)].tolist()
    counted = free if stop is None else free & (cand < stop)
    bad = int(np.count_nonzero(counted & (status == BAD_CHECKSUM)))
    malformed = int(np.count_nonzero(counted & (status == MALFORMED)))
    in_frames = int(lengths.sum())
    if stop is not None:
        consumed = stop
    elif final:
        consumed = n
    else:
        last_end = int(starts[-1] + lengths[-1]) if starts.size else 0
        keep = 1 if n > last_end and arr[n - 1] == 0x75 else 0
        consumed = n - keep
        need = 2 if keep else 0
    return Located(starts, lengths, groups[kept], skeletons, consumed - in_frames, bad, malformed, consumed,
                   need, truncated)


def _checksum_status(arr: np.ndarray, c: np.ndarray, length: np.ndarray) -> np.ndarray:
    """OK or BAD_CHECKSUM for complete candidates at ``c``, all at once.

    With S_k = Σ_{i<k} x_i and T_k = Σ_{i<k} i·x_i (mod 256), the packet [c, e) (e = c + len − 2)
    has a = S_e − S_c and b = Σ_{i=c}^{e−1} (e − i) x_i = e·a − (T_e − T_c) (mod 256).
    """
    if c.size == 0:
        return np.empty(0, np.int8)
    n = arr.size
    s = np.zeros(n + 1, np.uint8)
    np.cumsum(arr, dtype=np.uint8, out=s[1:])
    t = np.zeros(n + 1, np.uint8)
    np.cumsum(arr * np.resize(_RAMP, n), dtype=np.uint8, out=t[1:])
    e = c + length - CHECKSUM_LEN
    a = s[e] - s[c]
    b = e.astype(np.uint8) * a - (t[e] - t[c])
    good = (a == arr[e]) & (b == arr[e + 1])
    return np.where(good, OK, BAD_CHECKSUM).astype(np.int8)


def _check_fields(view, arr, cand, length, status, groups) -> list[Skeleton]:
    """Turn OK candidates whose descriptor set is invalid or whose fields do not tile the
    payload into MALFORMED; record each OK candidate's layout in ``groups``.

    Candidates sharing the first remaining candidate's header bytes (set, length, every
    field's length and descriptor) share its layout and are matched in one vector step.
    """
    todo = np.flatnonzero(status == OK)
    sets = arr[cand[todo] + 2]
    bad_set = (sets == 0) | (sets >= 0xF0)   # as mip_codec.valid_descriptor_set
    status[todo[bad_set]] = MALFORMED
    todo = todo[~bad_set]
    skeletons: list[Skeleton] = []
    while todo.size:
        i0 = int(todo[0])
        p0, n0 = int(cand[i0]), int(length[i0])
        located = split_fields(view, p0 + HEADER_LEN, p0 + n0 - CHECKSUM_LEN)
        if located is None:
            status[i0] = MALFORMED
            todo = todo[1:]
            continue
        if len(skeletons) >= MAX_SKELETONS:  # a pathological block: check the rest one by one
            for i in todo[1:].tolist():
                p, m = int(cand[i]), int(length[i])
                if split_fields(view, p + HEADER_LEN, p + m - CHECKSUM_LEN) is None:
                    status[i] = MALFORMED
            return skeletons
        p = cand[todo]
        same = (length[todo] == n0) & (arr[p + 2] == arr[p0 + 2])
        sub = np.flatnonzero(same)
        ps = p[sub]
        match = np.ones(sub.size, bool)
        for _, a, _ in located:
            match &= (arr[ps + (a - 2 - p0)] == arr[a - 2]) & (arr[ps + (a - 1 - p0)] == arr[a - 1])
        same[sub] = match
        groups[todo[same]] = len(skeletons)
        skeletons.append(Skeleton(view[p0 + 2], n0, tuple((int(d), a - p0, b - a) for d, a, b in located)))
        todo = todo[~same]
    return skeletons


def _greedy(cand, length, status):
    """Frames taken from the start: an OK candidate is a frame unless it lies inside the
    previous frame. Returns starts, lengths and the candidate index of each frame."""
    ok = np.flatnonzero(status == OK)
    starts, lengths = cand[ok], length[ok]
    if starts.size > 1 and np.any(starts[1:] < starts[:-1] + lengths[:-1]):
        keep = []
        end = 0
        for k, (p, m) in enumerate(zip(starts.tolist(), lengths.tolist(), strict=True)):
            if p >= end:
                keep.append(k)
                end = p + m
        ok = ok[keep]
        starts, lengths = cand[ok], length[ok]
    return starts.astype(np.int64), lengths.astype(np.int64), ok


# -- decoding ------------------------------------------------------------------------------
def _layout(skeleton: Skeleton):
    """(spec, member, offset in packet) of every member of a regular IMU skeleton."""
    out = []
    for desc, offset, _ in skeleton.fields:
        spec = FIELDS[(IMU_SET, desc)]
        for m in spec.members:
            out.append((spec, m, offset))
            offset += m.size
    return out


def _packet_dtype(layout, length: int) -> np.dtype:
    """Structured big-endian dtype of a whole packet: one entry per member, at its offset."""
    formats = [(m.numpy_dtype, m.shape) if m.shape else m.numpy_dtype for _, m, _ in layout]
    return np.dtype({"names": [m.raw for _, m, _ in layout], "formats": formats,
                     "offsets": [off for _, _, off in layout], "itemsize": length})


def decode_group(arr: np.ndarray, starts: np.ndarray, skeleton: Skeleton) -> tuple[dict, dict]:
    """Raw and SI columns of packets at ``starts`` that share a regular IMU ``skeleton``.

    Returns (raw, si): dicts in packet order, name → (N, …) array (read-only); raw arrays
    have the wire types in native byte order, SI arrays are float64 (integers stay integers).
    """
    layout = _layout(skeleton)
    dtype = _packet_dtype(layout, skeleton.length)
    rows = sliding_window_view(arr, skeleton.length)[starts]   # (N, length) copy of the packets
    rec = rows.view(dtype).reshape(len(starts))
    raw: dict = {}
    si: dict = {}
    for _, m, _ in layout:
        column = rec[m.raw].astype(m.native_dtype)
        raw[m.raw] = read_only(column)
        for name, conv in m.si:
            si[name] = read_only(conv.to_si_array(column))
    return raw, si


@dataclass
class MipCapture:
    """A decoded raw capture.

    imu : structured (N,) — one row per IMU packet (set 0x80) in stream order: ``offset``,
    then every SI field seen in the capture (names of :mod:`acq.mip.table`; NaN or 0 where
    a packet lacks the field) and ``has_<field name>`` flags (e.g. ``has_scaled_accel``).
    imu_raw : structured (N,) — ``offset`` and the vendor values, same rows. frames :
    structured (K,) — ``offset``, ``length``, ``descriptor_set``, ``type`` of every frame.
    messages : Frames of every packet that is not a plain IMU packet (ACKs, replies, commands,
    IMU packets carrying unknown fields). truncated : offsets of packets cut off by the end of
    the capture (their bytes are counted as skipped).
    """

    imu: np.ndarray
    imu_raw: np.ndarray
    frames: np.ndarray
    messages: list[Frame]
    stats: FramerStats
    malformed: int
    unknown_fields: Counter
    truncated: list[int]


def decode_capture(data) -> MipCapture:
    """Decode a whole raw capture (bytes-like) with the framing rule of ``MipFramer`` followed
    by ``flush()``; IMU values are identical to the framer's messages."""
    data = bytes(data)
    stats = FramerStats(bytes_in=len(data))
    malformed = 0
    unknown: Counter = Counter()
    truncated: list[int] = []
    frame_parts: list[tuple] = []   # (offsets, lengths, descriptor sets, types) arrays
    pieces: list[tuple] = []   # (offsets, raw columns, si columns, has-spec names)
    messages: list[Frame] = []
    base = 0
    while True:
        block = data[base:base + BLOCK_BYTES]
        final = base + len(block) >= len(data)
        found = locate(block, final=final)
        arr = np.frombuffer(block, dtype=np.uint8)
        stats.skipped_bytes += found.skipped
        stats.bad_checksums += found.bad_checksums
        malformed += found.malformed
        truncated.extend(base + t for t in found.truncated)
        _decode_block(arr, found, base, block, pieces, messages, frame_parts, stats, unknown)
        if final:
            break
        base += found.consumed
    imu, imu_raw = _imu_tables(pieces)
    frames = np.zeros(sum(len(p[0]) for p in frame_parts),
                      [("offset", "i8"), ("length", "i2"), ("descriptor_set", "u1"), ("type", "U32")])
    if frame_parts:
        for i, name in enumerate(frames.dtype.names):
            frames[name] = np.concatenate([p[i] for p in frame_parts])
        frames = frames[np.argsort(frames["offset"], kind="stable")]
    return MipCapture(imu, imu_raw, frames, messages, stats, malformed, unknown, truncated)


def _decode_block(arr, found: Located, base, block, pieces, messages, frame_parts, stats, unknown) -> None:
    regular = {g for g, sk in enumerate(found.skeletons) if sk.regular_imu}
    for g in regular:
        sel = found.groups == g
        starts = found.starts[sel]
        raw, si = decode_group(arr, starts, found.skeletons[g])
        specs = [FIELDS[(IMU_SET, d)].name for d, _, _ in found.skeletons[g].fields]
        pieces.append((starts + base, raw, si, specs))
        k = starts.size
        frame_parts.append((starts + base, np.full(k, found.skeletons[g].length), np.full(k, IMU_SET),
                            np.full(k, "imu")))
        stats.frames["imu"] += int(k)
    others = ~np.isin(found.groups, list(regular))
    rows = []
    for p, m in zip(found.starts[others].tolist(), found.lengths[others].tolist(), strict=True):
        msg = decode_payload(block[p + 2], block, p + HEADER_LEN, p + m - CHECKSUM_LEN)
        stats.frames[msg.type] += 1
        for desc, _ in msg.raw.get("unknown_fields", ()):
            unknown[(block[p + 2], desc)] += 1
        rows.append((base + p, m, block[p + 2], msg.type))
        messages.append(Frame(block[p:p + m], msg, base + p))
        if msg.type == "imu":
            pieces.append(_message_piece(base + p, msg))
    if rows:
        frame_parts.append(tuple(np.array(column) for column in zip(*rows, strict=True)))


def _message_piece(offset: int, msg) -> tuple:
    """A one-row piece from an IMU Message (packets that carry unknown fields)."""
    raw = {k: np.asarray(v)[None] for k, v in msg.raw.items() if k != "unknown_fields"}
    si = {k: np.asarray(v)[None] for k, v in msg.fields.items()}
    specs = []
    for spec in _IMU_SPECS:
        if spec.si_names[0] in msg.fields:
            specs.append(spec.name)
    return np.array([offset]), raw, si, specs


_IMU_SPECS: tuple[FieldSpec, ...] = tuple(s for (dset, _), s in FIELDS.items() if dset == IMU_SET)


def _imu_tables(pieces) -> tuple[np.ndarray, np.ndarray]:
    """Stack pieces into the SI and raw tables, rows in stream order."""
    si_cols, raw_cols, has = [], [], []
    for spec in _IMU_SPECS:
        if any(spec.name in p[3] for p in pieces):
            has.append(spec.name)
            for m in spec.members:
                raw_cols.append((m.raw, m.native_dtype, m.shape))
                for name, conv in m.si:
                    kind = conv.to_si_array(np.zeros(1, m.native_dtype)).dtype
                    si_cols.append((name, kind, m.shape))
    total = sum(len(p[0]) for p in pieces)
    si_dtype = [("offset", "i8")] + [(n, d, s) for n, d, s in si_cols] + [(f"has_{h}", "?") for h in has]
    raw_dtype = [("offset", "i8")] + [(n, d, s) for n, d, s in raw_cols]
    imu = np.zeros(total, si_dtype)
    imu_raw = np.zeros(total, raw_dtype)
    for name, d, _ in si_cols:
        if d.kind == "f":
            imu[name] = np.nan
    for name, d, _ in raw_cols:
        if d.kind == "f":
            imu_raw[name] = np.nan
    row = 0
    for offsets, raw, si, specs in pieces:
        k = len(offsets)
        rows = slice(row, row + k)
        imu["offset"][rows] = offsets
        imu_raw["offset"][rows] = offsets
        for name, column in si.items():
            imu[name][rows] = column
        for name, column in raw.items():
            imu_raw[name][rows] = column
        for h in specs:
            imu[f"has_{h}"][rows] = True
        row += k
    if np.all(np.diff(imu["offset"]) > 0):
        return imu, imu_raw
    order = np.argsort(imu["offset"], kind="stable")
    return imu[order], imu_raw[order]


# -- encoding ------------------------------------------------------------------------------
def encode_imu(descriptors: Sequence[int], fields: Mapping[str, np.ndarray]) -> np.ndarray:
    """N IMU packets (N, L) uint8 with the 0x80 fields ``descriptors`` in that order, from SI
    columns ``fields`` (name → (N, …) arrays, names of :mod:`acq.mip.table`); byte-identical
    to encoding each row with :func:`acq.mip.codec.encode`."""
    specs = []
    for d in descriptors:
        spec = FIELDS.get((IMU_SET, d))
        if spec is None:
            raise ProtocolError(f"MIP IMU field 0x{d:02X} is not in the table")
        specs.append(spec)
    layout, offset, headers = [], HEADER_LEN, []
    for spec in specs:
        headers.append((offset, spec.data_size + 2, spec.descriptor))
        offset += 2
        for m in spec.members:
            layout.append((spec, m, offset))
            offset += m.size
    length = offset + CHECKSUM_LEN
    if length - HEADER_LEN - CHECKSUM_LEN > 255:
        raise ProtocolError(f"MIP IMU packet with fields {list(descriptors)} exceeds 255 payload bytes")
    n = _row_count(fields, layout)
    out = np.zeros((n, length), np.uint8)
    out[:, :4] = (0x75, 0x65, IMU_SET, length - HEADER_LEN - CHECKSUM_LEN)
    for off, flen, desc in headers:
        out[:, off] = flen
        out[:, off + 1] = desc
    rec = out.view(_packet_dtype(layout, length)).reshape(n)
    for spec, m, _ in layout:
        rec[m.raw] = _raw_column(spec, m, fields, n)
    body = out[:, :length - CHECKSUM_LEN].astype(np.int64)
    out[:, -2] = body.sum(axis=1) & 0xFF
    out[:, -1] = (body @ np.arange(length - CHECKSUM_LEN, 0, -1)) & 0xFF
    return out


def _row_count(fields: Mapping, layout) -> int:
    counts = {len(np.asarray(fields[m.si[0][0]])) for _, m, _ in layout if m.si[0][0] in fields}
    if len(counts) != 1:
        raise ProtocolError(f"MIP IMU columns must have one common length, got {sorted(counts)}")
    return counts.pop()


def _raw_column(spec: FieldSpec, m: Member, fields: Mapping, n: int) -> np.ndarray:
    name, conv = m.si[0]
    if name not in fields:
        return np.zeros((n,) + m.shape)
    value = np.asarray(fields[name])
    if value.shape != (n,) + m.shape:
        raise ProtocolError(f"MIP {spec.name}: {name} must have shape {(n,) + m.shape}, got {value.shape}")
    raw = np.asarray(conv.from_si(value))
    if m.numpy_dtype.kind == "f":
        with np.errstate(over="ignore"):
            cast = raw.astype(m.numpy_dtype)
        if np.any(np.isfinite(raw) & ~np.isfinite(cast)):
            raise ProtocolError(f"MIP {spec.name}: {name} has values beyond float32 range")
        return cast
    info = np.iinfo(m.numpy_dtype)
    if np.any((raw < info.min) | (raw > info.max)) or not np.all(raw == np.round(raw)):
        raise ProtocolError(f"MIP {spec.name}: {name} must be integers in {info.min}–{info.max}")
    return raw

