"""Streaming framer for the Nortek Vector binary protocol: byte chunks of any size in, records out.

Resynchronisation (STYLE.md "what polecal takes" 6). A candidate is a 0xA5 sync byte followed
by a known record id (:data:`acq.nortek.table.RECORDS`) and a possible size: 24 bytes for
velocity data (no size field), the table's length for the fixed records (system 28, header
42, hardware 48, head 224, user configuration 512), a size within the record's bounds for the
variable ones (probe check, whose sample count must also agree with the size; IMU). The size
is trusted only once the checksum (0xB58C + Σ LE 16-bit words, mod 2¹⁶) agrees. Any failure
drops the candidate's first byte and the scan goes on from the next one, so a record that
starts inside a corrupted, cut-short or truncated one is still found. A candidate whose
record is not complete yet stays buffered until more bytes arrive (at most
:data:`~acq.nortek.table.MAX_RECORD_BYTES`); :meth:`NortekFramer.flush` ends the stream.

Context (§4.1): a user-configuration record sets the velocity scale (Mode bit 4: 1 or
0.1 mm/s per count) and the coordinate system for the velocity records after it
(:class:`acq.nortek.codec.VelocityContext`); before one is seen the framer uses the context it
was given (default 1 mm/s, "unknown").

Accounting: ``stats.bytes_in == Σ frame lengths + stats.skipped_bytes + buffered``;
``stats.bad_checksums`` counts complete, well-formed candidates (known id, possible size)
whose checksum failed; ``stats.frames`` counts frames per message type. No input makes
:meth:`~NortekFramer.feed` raise.

Speed: the velocity, system and IMU records of one feed are decoded column-wise from numpy
structured dtypes (:func:`acq.nortek.codec.decode_records`) when there are enough of them;
their messages equal those of :func:`acq.nortek.codec.decode` (arrays are read-only row views
of the decoded block).

Limits: the 16-bit word sum misses some multi-byte errors (two errors that cancel), so on a
noisy line a rare damaged record passes; range and continuity checks (the velocity count)
belong to the consumers.
"""

from __future__ import annotations

import struct
from collections import defaultdict
from functools import cache

import numpy as np

from acq.message import BufferedFramer, Frame, FramerStats, Message
from acq.nortek.codec import (
    PROTOCOL,
    VelocityContext,
    decode_imu_records,
    decode_records,
    decode_unchecked,
    imu_record_dtype,
    record_dtype,
)
from acq.nortek.table import CHECKSUM_SEED, IMU_VARIANTS, RECORD_BY_NAME, RECORDS, SYNC, VELOCITY_ID

__all__ = ["FAST_MIN_RECORDS", "NortekFramer", "gather", "scan"]

FAST_MIN_RECORDS = 8
"""Groups of at least this many velocity, system or IMU records in one feed are decoded column-wise."""
_SYSTEM, _IMU = RECORD_BY_NAME["system"].id, RECORD_BY_NAME["imu"].id

_SYNC_BYTE = bytes((SYNC,))
_FIXED = [0] * 256
_BOUNDS = [(0, 0)] * 256
for _r in RECORDS.values():
    if _r.length is not None:
        _FIXED[_r.id] = _r.length
    else:
        _BOUNDS[_r.id] = (_r.min_length, _r.max_length)
_PROBE_CHECK = 0x07


@cache
def _words(n: int) -> struct.Struct:
    return struct.Struct(f"<{n}H")


def _candidate_length(buf, pos: int, n: int) -> int:
    """Length of the candidate record at ``pos`` (a 0xA5): > 0 possible, 0 impossible, −1 need more bytes."""
    if pos + 2 > n:
        return -1
    rid = buf[pos + 1]
    if rid == VELOCITY_ID:
        return 24
    fixed = _FIXED[rid]
    lo, hi = _BOUNDS[rid]
    if not fixed and not hi:
        return 0
    if pos + 4 > n:
        return -1
    length = 2 * (buf[pos + 2] | buf[pos + 3] << 8)
    if fixed:
        return length if length == fixed else 0
    if not lo <= length <= hi:
        return 0
    if rid == _PROBE_CHECK:
        if pos + 6 > n:
            return -1
        extra = length - 10 - 3 * (buf[pos + 4] | buf[pos + 5] << 8)
        if not 0 <= extra <= 1:
            return 0
    return length


def scan(buf, pos: int, stats: FramerStats, *, final: bool) -> tuple[list[tuple[int, int]], int]:
    """Find checksum-valid records in ``buf[pos:]``: ``(records, new_pos)``.

    records : ``(start, length)`` in stream order. new_pos : first byte not yet decided (an
    incomplete candidate when not ``final``; ``len(buf)`` when ``final``). Skipped bytes and
    bad checksums go into ``stats`` (frame counts are the caller's: it knows the types).
    ``buf`` is any bytes-like object with ``find``; it is only read.
    """
    n = len(buf)
    found: list[tuple[int, int]] = []
    skipped = bad = 0
    while pos < n:
        if buf[pos] != SYNC:
            nxt = buf.find(_SYNC_BYTE, pos + 1)
            nxt = n if nxt < 0 else nxt
            skipped += nxt - pos
            pos = nxt
            continue
        length = _candidate_length(buf, pos, n)
        end = pos + length
        if length < 0 or end > n:
            if not final:
                break
            skipped += 1
            pos += 1
            continue
        if length == 0:
            skipped += 1
            pos += 1
            continue
        total = CHECKSUM_SEED + sum(_words(length // 2 - 1).unpack_from(buf, pos))
        if total & 0xFFFF == buf[end - 2] | buf[end - 1] << 8:
            found.append((pos, length))
            pos = end
        else:
            bad += 1
            skipped += 1
            pos += 1
    stats.skipped_bytes += skipped
    stats.bad_checksums += bad
    return found, pos


def gather(buf: bytes, offsets, dtype: np.dtype) -> np.ndarray:
    """The records of ``dtype`` starting at ``offsets`` in ``buf``, copied into a structured array."""
    offsets = np.asarray(offsets, dtype=np.int64)
    if len(offsets) == 0 or len(buf) < dtype.itemsize:
        return np.zeros(0, dtype=dtype)
    overlapping = np.ndarray(shape=(len(buf) - dtype.itemsize + 1,), dtype=dtype, buffer=buf, strides=(1,))
    return overlapping[offsets]


def _rows(column) -> list:
    if isinstance(column, np.ndarray):
        return column.tolist() if column.ndim == 1 else list(column)
    return column


def _messages(kind: str, fields: dict, raw: dict) -> list[Message]:
    """One Message per row of decoded columns (arrays become read-only row views)."""
    f_names, r_names = tuple(fields), tuple(raw)
    f_rows = zip(*(_rows(c) for c in fields.values()), strict=True)
    r_rows = zip(*(_rows(c) for c in raw.values()), strict=True)
    return [Message(PROTOCOL, kind, dict(zip(f_names, f, strict=True)), dict(zip(r_names, r, strict=True)))
            for f, r in zip(f_rows, r_rows, strict=True)]


def _decode_found(buf: bytes, found: list[tuple[int, int]],
                  ctx: VelocityContext) -> tuple[list[Message], VelocityContext]:
    """Messages of the records ``found`` in ``buf``, in order, and the context after them.

    Velocity, system and IMU records of one kind are decoded together when there are at least
    :data:`FAST_MIN_RECORDS` of them (their values equal :func:`~acq.nortek.codec.decode`'s);
    the others one by one, in stream order, so that a user configuration sets the context of
    the velocity records after it.
    """
    messages: list = [None] * len(found)
    velocity: list[int] = []
    contexts: list[VelocityContext] = []
    system: list[int] = []
    imu: dict[int, list[int]] = defaultdict(list)
    for k, (start, length) in enumerate(found):
        rid = buf[start + 1]
        if rid == VELOCITY_ID:
            velocity.append(k)
            contexts.append(ctx)
            continue
        if rid == _SYSTEM:
            system.append(k)
            continue
        variant = IMU_VARIANTS.get(buf[start + 5]) if rid == _IMU else None
        if variant is not None and length == variant.length:
            imu[variant.ahrs_id].append(k)
            continue
        messages[k] = msg = decode_unchecked(buf[start:start + length], ctx)
        if msg.type == "user_config":
            ctx = VelocityContext.from_user_config(msg)
    for rid, index, kind in ((VELOCITY_ID, velocity, "velocity"), (_SYSTEM, system, "system")):
        if len(index) >= FAST_MIN_RECORDS:
            records = gather(buf, [found[k][0] for k in index], record_dtype(rid))
            fields, raw = decode_records(records, rid, contexts if rid == VELOCITY_ID else None)
            for k, msg in zip(index, _messages(kind, fields, raw), strict=True):
                messages[k] = msg
        else:
            for i, k in enumerate(index):
                start, length = found[k]
                context = contexts[i] if rid == VELOCITY_ID else ctx
                messages[k] = decode_unchecked(buf[start:start + length], context)
    for ahrs_id, index in imu.items():
        if len(index) >= FAST_MIN_RECORDS:
            records = gather(buf, [found[k][0] for k in index], imu_record_dtype(ahrs_id))
            fields, raw, ok = decode_imu_records(records, ahrs_id)
            for k, msg, good in zip(index, _messages("imu", fields, raw), ok.tolist(), strict=True):
                messages[k] = msg if good else None
        for k in index:
            if messages[k] is None:  # few records, or a damaged GX3 reply: keep its payload
                start, length = found[k]
                messages[k] = decode_unchecked(buf[start:start + length])
    return messages, ctx


class NortekFramer(BufferedFramer):
    """Feed Vector bytes with :meth:`feed`; get :class:`acq.message.Frame` objects (protocol nortek).

    Parameters
    ----------
    context : velocity scale and coordinate system to use until a user-configuration record
        is seen (default 1 mm/s per count, "unknown"), e.g. when attaching to a running
        instrument whose configuration is known.

    ``stats`` is an :class:`acq.message.FramerStats`; :attr:`buffered` bytes await more data;
    :attr:`context` is the context in force. Frame offsets count from the first byte fed.
    """

    def __init__(self, context: VelocityContext | None = None):
        super().__init__()
        self.context = context or VelocityContext()

    def _process(self, final: bool) -> list[Frame]:
        found, pos = scan(self._buf, 0, self.stats, final=final)
        block = bytes(self._buf[:pos])
        messages, self.context = _decode_found(block, found, self.context)
        counts = self.stats.frames
        frames = []
        for (start, length), msg in zip(found, messages, strict=True):
            counts[msg.type] += 1
            frames.append(Frame(block[start:start + length], msg, self._base + start))
        self._consume(pos)
        return frames
