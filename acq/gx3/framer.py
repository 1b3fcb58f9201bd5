"""Streaming framer for the GX3 single-byte protocol: bytes in any chunks → checksum-valid frames.

The protocol has no sync word and no length field (§1.1): a header byte implies a fixed
length. The framer therefore never trusts a header until the checksum agrees:

* at a position whose byte is an accepted header and whose full frame is buffered, the
  frame is accepted if its 16-bit sum matches and :func:`~acq.gx3.codec.plausible` passes;
* otherwise exactly one byte is skipped and the search goes on from the next byte, so a
  frame that starts inside a corrupted or truncated one is still found (nothing valid is
  lost to a false header);
* a candidate whose frame is not complete yet stays buffered until more bytes arrive
  (:meth:`Gx3Framer.flush` ends the stream: such candidates are then skipped).

Command replies share the byte space with data replies and with bytes inside floats; a
false frame is rejected by the checksum (a random match is 1 in 65 536) and, for the short
control replies, by the plausibility check of their integer fields. Accepting fewer headers
(``accept``) makes false matches rarer still.

Accounting: every byte fed is inside a returned frame, counted in ``stats.skipped_bytes``,
or still buffered (:attr:`Gx3Framer.buffered`). ``stats.bad_checksums`` counts complete
candidates that failed where a frame was expected — at the start of the stream or right
after an accepted frame — i.e. damaged frames, not the header-valued bytes met while
hunting. ``stats.frames`` counts accepted frames per type name.

Speed: when the buffer holds back-to-back frames of one data type, their headers and
checksums are verified with numpy on a (k, length) view and they are decoded from a
structured dtype (:func:`~acq.gx3.codec.decode_records`); the byte-by-byte path takes over
at the first frame that does not fit. Both paths give equal messages; on the fast path the
arrays of a message are read-only views of the decoded block (keeping one message keeps its
block's columns alive).

With ``follow_settings`` a decoded 0xDB sampling-settings reply switches float decoding to
the byte order its flags announce (flag 0x0010), as the device itself does. After a device
reset the device returns to its saved byte order, which the framer cannot see: read the
settings (0xDB function 0) again after a reset.

Limits of the protocol: a 16-bit sum cannot see two errors in one frame that cancel (about
1 in 256 pairs of random byte errors, 1 in 16 pairs of single-bit flips), so on a noisy
line a few damaged data frames pass; range and continuity checks belong to the consumers
(e.g. timer continuity in the clock model).
"""

from __future__ import annotations

import gc
import re
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from functools import cache
from types import MappingProxyType

import numpy as np

from acq.errors import ProtocolError
from acq.gx3.codec import _decode_unchecked, decode_records, plausible, record_dtype
from acq.gx3.table import DATA_HEADERS, FLAG_LITTLE_ENDIAN, REPLIES
from acq.message import BufferedFramer, Frame, FramerStats, Message

__all__ = ["Gx3Framer", "frames_from_columns", "scan"]

FAST_MIN_FRAMES = 8
"""Runs at least this long are decoded vectorised; shorter ones frame by frame."""
STREAM_MAX_RUN = 4096
"""Longest run the streaming framer verifies in one numpy call (bounds temporary memory)."""


class _ScanState:
    """What :func:`scan` carries between calls: the resync flag."""

    __slots__ = ("at_boundary",)

    def __init__(self) -> None:
        self.at_boundary = True


def _accept_set(accept: Iterable[int] | None) -> frozenset[int]:
    if accept is None:
        return frozenset(REPLIES)
    headers = frozenset(int(h) for h in accept)
    unknown = headers - set(REPLIES)
    if unknown:
        listed = ", ".join(f"0x{h:02X}" for h in sorted(unknown))
        raise ProtocolError(f"GX3 framer: unknown reply header(s) {listed}")
    if not headers:
        raise ProtocolError("GX3 framer: accept is empty")
    return headers


class _Grammar:
    """Length table and header regex of an ``accept`` set."""

    def __init__(self, accept: frozenset[int]):
        self.accept = accept
        self.lengths = [REPLIES[b].length if b in accept else 0 for b in range(256)]
        self.fast = [b in accept and b in DATA_HEADERS for b in range(256)]
        self.header_re = re.compile(b"[" + b"".join(re.escape(bytes((h,))) for h in sorted(accept)) + b"]")


def scan(buf, pos: int, grammar: _Grammar, state: _ScanState, stats: FramerStats, *, final: bool,
         max_run: int) -> tuple[list[tuple[int, int, int]], int]:
    """Find valid frames in ``buf[pos:]``: ``(runs, new_pos)``.

    runs : ``(start, header, count)`` in stream order. new_pos : first byte not yet decided
    (an incomplete candidate when not ``final``; ``len(buf)`` when ``final``). Skipped bytes,
    bad checksums and frame counts go into ``stats``. ``buf`` is any bytes-like object; it is
    only read.
    """
    lengths, fast, header_re = grammar.lengths, grammar.fast, grammar.header_re
    n = len(buf)
    runs: list[tuple[int, int, int]] = []
    skipped = bad = 0
    at_boundary = state.at_boundary
    while pos < n:
        h = buf[pos]
        length = lengths[h]
        if not length:
            m = header_re.search(buf, pos + 1)
            nxt = m.start() if m else n
            skipped += nxt - pos
            pos = nxt
            at_boundary = False
            continue
        end = pos + length
        if end > n:
            if not final:
                break
            skipped += 1
            pos += 1
            at_boundary = False
            continue
        if fast[h] and end + length <= n and buf[end] == h:
            k = _valid_run(buf, pos, h, length, min((n - pos) // length, max_run))
            if k:
                runs.append((pos, h, k))
                pos += k * length
                at_boundary = True
                continue
            good = False
        else:
            good = (sum(buf[pos:end - 2]) & 0xFFFF) == (buf[end - 2] << 8 | buf[end - 1])
            if good and not plausible(buf[pos:end]):
                skipped += 1
                pos += 1
                at_boundary = False
                continue
        if good:
            runs.append((pos, h, 1))
            pos = end
            at_boundary = True
        else:
            if at_boundary:
                bad += 1
            skipped += 1
            pos += 1
            at_boundary = False
    state.at_boundary = at_boundary
    stats.skipped_bytes += skipped
    stats.bad_checksums += bad
    for _, h, k in runs:
        stats.frames[REPLIES[h].name] += k
    return runs, pos


def _valid_run(buf, pos: int, h: int, length: int, k: int) -> int:
    """How many of the ``k`` back-to-back frames at ``pos`` have header ``h`` and a valid checksum."""
    rows = np.frombuffer(buf, np.uint8, count=k * length, offset=pos).reshape(k, length)
    same = rows[:, 0] == h
    if not same.all():
        k = int(np.argmin(same))
        rows = rows[:k]
    sums = rows[:, :length - 2].sum(axis=1, dtype=np.uint16)
    sent = rows[:, length - 2].astype(np.uint16) << 8 | rows[:, length - 1]
    ok = sums == sent
    return k if ok.all() else int(np.argmin(ok))


# ------------------------------------------------------------------------------------------
_new = object.__new__
_set_protocol = Message.protocol.__set__
_set_type = Message.type.__set__
_set_fields = Message.fields.__set__
_set_raw = Message.raw.__set__
_tuple_new = tuple.__new__


def _row_lists(columns: dict[str, np.ndarray], cache: dict[int, list]) -> list[list]:
    """Per-row Python values of each column (row views for arrays), shared between equal columns."""
    out = []
    for col in columns.values():
        key = id(col)
        if key not in cache:
            cache[key] = col.tolist() if col.ndim == 1 else list(col)
        out.append(cache[key])
    return out


_BUILDER_SOURCE = """
def build(block, length, offset, header, name, si_rows, raw_rows):
    out = []
    append = out.append
    start = 0
    for ({si_vars},), ({raw_vars},) in zip(si_rows, raw_rows, strict=True):
        m = _new(Message)
        _set_protocol(m, "gx3")
        _set_type(m, name)
        _set_fields(m, MappingProxyType({{{si_items}}}))
        _set_raw(m, MappingProxyType({{"header": header, {raw_items}}}))
        append(_tuple_new(Frame, (block[start:start + length], m, offset + start)))
        start += length
    return out
"""


@cache
def _frame_builder(si_names: tuple[str, ...], raw_names: tuple[str, ...]):
    """A loop that turns decoded rows into Frames, with the field names written as dict literals.

    Generated once per reply type (as :mod:`dataclasses` generates ``__init__``): a literal
    ``{"accel_mps2": v0, …}`` costs a third of ``dict(zip(names, row))``, which matters at
    hundreds of thousands of frames per second. Messages are filled slot by slot; their
    dicts are fresh, so the copy ``Message.__init__`` makes is not needed.
    """
    si_vars = [f"s{i}" for i in range(len(si_names))]
    raw_vars = [f"r{i}" for i in range(len(raw_names))]
    source = _BUILDER_SOURCE.format(
        si_vars=", ".join(si_vars), raw_vars=", ".join(raw_vars),
        si_items=", ".join(f"{k!r}: {v}" for k, v in zip(si_names, si_vars, strict=True)),
        raw_items=", ".join(f"{k!r}: {v}" for k, v in zip(raw_names, raw_vars, strict=True)))
    namespace = {"_new": _new, "Message": Message, "_set_protocol": _set_protocol, "_set_type": _set_type,
                 "_set_fields": _set_fields, "_set_raw": _set_raw, "MappingProxyType": MappingProxyType,
                 "_tuple_new": _tuple_new, "Frame": Frame}
    exec(compile(source, f"<gx3 frame builder {si_names}>", "exec"), namespace)
    return namespace["build"]


@contextmanager
def _cyclic_gc_paused() -> Iterator[None]:
    """Pause the cyclic garbage collector while a block of frames is built.

    The frames, messages and mappings built hold no reference cycles, so the collector has
    nothing to find in them; left running it would traverse them (and, as they pile up, the
    whole heap) several times per block — measured at 40 % of the framer's time. Reference
    counting still frees everything as usual. The previous state is restored, so a program
    that disabled the collector keeps it disabled.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def frames_from_columns(block: bytes, offset: int, header: int, fields: dict[str, np.ndarray],
                        raw: dict[str, np.ndarray]) -> list[Frame]:
    """Frames of ``block`` (back-to-back frames of ``header`` at stream ``offset``) from decoded columns.

    fields, raw : the columns :func:`~acq.gx3.codec.decode_records` returns for the block.
    Each message equals :func:`acq.gx3.codec.decode` of its frame.
    """
    spec = REPLIES[header]
    cache: dict[int, list] = {}
    build = _frame_builder(tuple(fields), tuple(raw))
    with _cyclic_gc_paused():
        return build(block, spec.length, offset, header, spec.name,
                     zip(*_row_lists(fields, cache), strict=True), zip(*_row_lists(raw, cache), strict=True))


class Gx3Framer(BufferedFramer):
    """Feed GX3 bytes in chunks of any size; get :class:`~acq.message.Frame` objects.

    Parameters
    ----------
    little_endian : floats little-endian (0xDB flag 0x0010) from the start.
    accept : reply header bytes to frame (default: every reply in :mod:`acq.gx3.table`);
        other bytes are skipped.
    follow_settings : switch the float byte order when a 0xDB reply announces it.
    """

    def __init__(self, little_endian: bool = False, accept: Iterable[int] | None = None,
                 follow_settings: bool = True):
        self.little_endian = bool(little_endian)
        self.follow_settings = follow_settings
        self._grammar = _Grammar(_accept_set(accept))
        self._state = _ScanState()
        super().__init__()

    @property
    def accept(self) -> frozenset[int]:
        return self._grammar.accept

    def flush(self) -> list[Frame]:
        """End of stream: return the frames still findable in the buffer and skip the rest."""
        frames = super().flush()
        self._state.at_boundary = True
        return frames

    def _process(self, final: bool) -> list[Frame]:
        buf = self._buf
        runs, pos = scan(buf, 0, self._grammar, self._state, self.stats, final=final, max_run=STREAM_MAX_RUN)
        frames: list[Frame] = []
        for start, h, k in runs:
            frames.extend(self._frames(buf, start, h, k))
        self._consume(pos)
        return frames

    def _frames(self, buf: bytearray, start: int, h: int, k: int) -> list[Frame]:
        spec = REPLIES[h]
        length = spec.length
        offset = self._base + start
        if k < FAST_MIN_FRAMES:
            out = []
            for i in range(k):
                raw = bytes(buf[start + i * length:start + (i + 1) * length])
                msg = _decode_unchecked(spec, raw, self.little_endian)
                if h == 0xDB and self.follow_settings:
                    self.little_endian = bool(msg.raw["flags"] & FLAG_LITTLE_ENDIAN)
                out.append(Frame(raw, msg, offset + i * length))
            return out
        block = bytes(buf[start:start + k * length])
        fields, raw = decode_records(np.frombuffer(block, dtype=record_dtype(h, self.little_endian)), h)
        return frames_from_columns(block, offset, h, fields, raw)
