"""Streaming MIP framer: byte chunks of any size in, :class:`acq.message.Frame` objects out.

Framing rule (gx3.md §2.1, §2.3; STYLE.md item 6). A candidate is every ``75 65``. Its length
byte is trusted only once its Fletcher checksum agrees, its descriptor set is valid (0x01–0xEF)
and its fields tile the payload exactly; then it is a frame and scanning resumes after it.
Any other candidate costs one byte (its 0x75): the scan resumes at the next ``75 65``, so a
good packet right after garbage, after a packet with a bad checksum, after a truncated packet
or after a false ``75 65`` inside float data is never lost. A candidate whose claimed length
runs past the buffered bytes is awaited (at most 261 bytes), so a frame behind a false header
is delivered once those bytes have come; :meth:`MipFramer.flush` ends the stream and
recovers such frames at the end of a capture.

Accounting: every byte fed is in a returned frame, counted in ``stats.skipped_bytes`` or still
buffered (:attr:`MipFramer.buffered`). ``stats.bad_checksums`` counts candidates whose checksum
failed, :attr:`MipFramer.malformed` those whose checksum agreed but whose descriptor set or
fields did not, ``stats.frames`` the frames per Message type, :attr:`MipFramer.unknown_fields`
the fields kept undecoded per (descriptor set, descriptor).

Buffers of at least :data:`VECTOR_SCAN_BYTES` go through :func:`acq.mip.batch.locate` and the
vectorised IMU decoder; shorter ones through a plain Python scan. Both apply the same rule and
give identical frames (tested).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from itertools import repeat
from types import MappingProxyType

import numpy as np

from acq.message import Frame, FramerStats, Message
from acq.mip.batch import decode_group, locate
from acq.mip.codec import decode_payload, fletcher, split_fields, valid_descriptor_set
from acq.mip.table import CHECKSUM_LEN, HEADER_LEN, SYNC

__all__ = ["VECTOR_SCAN_BYTES", "MipFramer"]

VECTOR_SCAN_BYTES = 768   # crossover measured: the numpy scan wins above ~600 bytes


class MipFramer:
    """Feed bytes with :meth:`feed`; get the complete, checked frames they finish."""

    def __init__(self):
        self.stats = FramerStats()
        self.malformed = 0
        self.unknown_fields: Counter = Counter()
        self._buf = b""
        self._base = 0      # stream offset of _buf[0]
        self._need = 0      # nothing can be decided before the buffer holds this many bytes

    @property
    def buffered(self) -> int:
        """Bytes buffered, not yet in a frame nor skipped."""
        return len(self._buf)

    def feed(self, data) -> list[Frame]:
        """Frames completed by ``data`` (bytes-like, any length), in stream order."""
        if not data:
            return []
        self.stats.bytes_in += len(data)
        self._buf += bytes(data)
        if len(self._buf) < self._need:
            return []
        return self._scan(final=False)

    def flush(self) -> list[Frame]:
        """End of stream: frames still held behind a header whose length ran past the end; the
        remaining bytes are counted as skipped."""
        return self._scan(final=True)

    def _scan(self, final: bool) -> list[Frame]:
        buf = self._buf
        scan = _scan_vectorised if len(buf) >= VECTOR_SCAN_BYTES else _scan_python
        frames, res = scan(buf, final, self._base)
        stats = self.stats
        stats.skipped_bytes += res.skipped
        stats.bad_checksums += res.bad_checksums
        stats.frames.update(res.types)
        self.malformed += res.malformed
        self.unknown_fields.update(res.unknown)
        self._buf = buf[res.consumed:]
        self._base += res.consumed
        self._need = res.need
        return frames


@dataclass
class _Scanned:
    """What a scan decided besides its frames (see :class:`acq.mip.batch.Located`)."""

    skipped: int
    bad_checksums: int
    malformed: int
    consumed: int
    need: int
    types: Counter
    unknown: Counter


def _tally(buf: bytes, starts, messages) -> tuple[Counter, Counter]:
    """Frames per type and unknown fields per (set, descriptor) of decoded messages."""
    types: Counter = Counter(m.type for m in messages)
    unknown: Counter = Counter()
    for p, m in zip(starts, messages, strict=True):
        for desc, _ in m.raw.get("unknown_fields", ()):
            unknown[(buf[p + 2], desc)] += 1
    return types, unknown


def _frames(buf: bytes, base: int, starts: list[int], lengths: list[int],
            messages: list[Message]) -> list[Frame]:
    raws = [buf[p:p + n] for p, n in zip(starts, lengths, strict=True)]
    offsets = [base + p for p in starts]
    # Frame is a NamedTuple: tuple.__new__ builds it without the Python-level __new__ (speed).
    return list(map(tuple.__new__, repeat(Frame), zip(raws, messages, offsets, strict=True)))


def _scan_python(buf: bytes, final: bool, base: int):
    """The framing rule, one candidate at a time (small buffers)."""
    n = len(buf)
    starts: list[int] = []
    lengths: list[int] = []
    messages: list[Message] = []
    bad = malformed = need = 0
    pos = 0
    stop = None
    p = buf.find(SYNC)
    while p != -1:
        length = buf[p + 3] + HEADER_LEN + CHECKSUM_LEN if p + HEADER_LEN <= n else None
        if length is None or p + length > n:
            if not final:
                stop, need = p, (HEADER_LEN if length is None else length)
                break
            p = buf.find(SYNC, p + 1)
            continue
        e = p + length - CHECKSUM_LEN
        if fletcher(buf, p, e) == (buf[e] << 8 | buf[e + 1]):
            if valid_descriptor_set(buf[p + 2]) and split_fields(buf, p + HEADER_LEN, e) is not None:
                starts.append(p)
                lengths.append(length)
                messages.append(decode_payload(buf[p + 2], buf, p + HEADER_LEN, e))
                pos = p + length
                p = buf.find(SYNC, pos)
                continue
            malformed += 1
        else:
            bad += 1
        p = buf.find(SYNC, p + 1)
    if stop is not None:
        consumed = stop
    elif final:
        consumed = n
    else:
        keep = 1 if n > pos and buf[-1] == 0x75 else 0
        consumed, need = n - keep, (2 if keep else 0)
    types, unknown = _tally(buf, starts, messages)
    return (_frames(buf, base, starts, lengths, messages),
            _Scanned(consumed - sum(lengths), bad, malformed, consumed, need, types, unknown))


def _scan_vectorised(buf: bytes, final: bool, base: int):
    """The framing rule with :func:`acq.mip.batch.locate`; IMU packets decoded by layout."""
    loc = locate(buf, final=final)
    arr = np.frombuffer(buf, dtype=np.uint8)
    starts, lengths = loc.starts.tolist(), loc.lengths.tolist()
    messages: list = [None] * len(starts)
    types: Counter = Counter()
    for g, skeleton in enumerate(loc.skeletons):
        if not skeleton.regular_imu:
            continue
        index = np.flatnonzero(loc.groups == g)
        if index.size == 0:
            continue
        raw, si = decode_group(arr, loc.starts[index], skeleton)
        for i, msg in zip(index.tolist(), _imu_messages(raw, si), strict=True):
            messages[i] = msg
        types["imu"] += index.size
    others = [i for i, m in enumerate(messages) if m is None]
    for i in others:
        p, n = starts[i], lengths[i]
        messages[i] = decode_payload(buf[p + 2], buf, p + HEADER_LEN, p + n - CHECKSUM_LEN)
    other_types, unknown = _tally(buf, [starts[i] for i in others], [messages[i] for i in others])
    types.update(other_types)
    return (_frames(buf, base, starts, lengths, messages),
            _Scanned(loc.skipped, loc.bad_checksums, loc.malformed, loc.consumed, loc.need, types, unknown))


_new = object.__new__
_set_protocol, _set_type = Message.protocol.__set__, Message.type.__set__
_set_fields, _set_raw = Message.fields.__set__, Message.raw.__set__


def _imu_messages(raw: dict, si: dict) -> list[Message]:
    """One ``imu`` Message per row of the column dicts of :func:`acq.mip.batch.decode_group`.

    Equal to ``Message("mip", "imu", fields, raw)``; the slots are filled directly because the
    dicts are fresh, so the copies ``Message.__init__`` makes are not needed (a third of the
    cost per packet at 200 000 packets/s).
    """
    si_names, raw_names = list(si), list(raw)
    si_rows = zip(*(list(c) if c.ndim > 1 else c.tolist() for c in si.values()), strict=True)
    raw_rows = zip(*(list(c) if c.ndim > 1 else c.tolist() for c in raw.values()), strict=True)
    out = []
    for s, r in zip(si_rows, raw_rows, strict=True):
        m = _new(Message)
        _set_protocol(m, "mip")
        _set_type(m, "imu")
        _set_fields(m, MappingProxyType(dict(zip(si_names, s, strict=False))))
        _set_raw(m, MappingProxyType(dict(zip(raw_names, r, strict=False))))
        out.append(m)
    return out
