"""Streaming NMEA framer for the PHINS, and batch decoding of a whole capture.

Frame rule: a sentence starts at ``$`` and runs over printable ASCII other than ``$`` and ``*``
(at most :data:`MAX_SENTENCE_BYTES` bytes from ``$`` through the checksum) to ``*HH``, then an
optional ``\\r\\n``, ``\\n`` or ``\\r``. Because the body cannot contain ``$``, a sentence cut by
corruption ends at the next ``$`` and never swallows the sentence that follows; binary bytes (Std
Bin on the same port) end a candidate and are skipped. A candidate with a wrong checksum is
skipped whole and counted in ``bad_checksums``. Every input byte ends up in exactly one returned
frame, in ``skipped_bytes``, or in the internal buffer (at most :data:`MAX_SENTENCE_BYTES` + 1):
``bytes_in == Σ len(frame.raw) + skipped_bytes + buffered``.

A sentence that ends the buffer (``*HH`` or ``*HH\\r``) is held until the next byte shows whether
its line end follows; :meth:`NmeaFramer.flush` releases it at the end of a stream. With that rule
the frames do not depend on how the stream is chunked, and :func:`decode_capture` (one pass over a
whole capture, vectorised per sentence type) gives the same values as the streaming path.

Frame types counted in ``stats.frames``: the message type for known sentences, ``"unknown:<type>"``
for well-formed sentences of an unknown type (message type ``"unknown"``) and
``"malformed:<type>"`` for known types whose fields do not parse (message type ``"malformed"``,
fields ``sentence``, ``error``, ``tokens``).
"""

from __future__ import annotations

import gc
import re
from collections.abc import Callable
from functools import partial
from operator import itemgetter

import numpy as np

from acq.errors import ProtocolError
from acq.message import Frame, FramerStats, Message
from acq.phins.nmea_codec import (
    PIXSE_DECODERS,
    ROW_DECODERS,
    TOKEN_DECODERS,
    decode_columns,
    decode_fields,
    split_body,
    unknown_message,
)
from acq.phins.nmea_epoch import epoch_columns
from acq.phins.nmea_table import SENTENCES

__all__ = ["MAX_SENTENCE_BYTES", "NmeaFramer", "decode_capture", "malformed_message"]

#: Longest sentence accepted, from ``$`` through the two checksum digits (PHOCT is ~130).
MAX_SENTENCE_BYTES = 200

_BODY = r"[\x20-\x23\x25-\x29\x2b-\x7e]"
_MAX_BODY = MAX_SENTENCE_BYTES - 4
_SENTENCE = re.compile(rf"\$({_BODY}{{1,{_MAX_BODY}}})\*([0-9A-Fa-f]{{2}})(\r\n|\n|\r)?")
_PARTIAL = re.compile(rf"\${_BODY}{{0,{_MAX_BODY}}}(?:\*[0-9A-Fa-f]?)?\Z")
_HEX2 = {a + b: int(a + b, 16) for a in "0123456789ABCDEFabcdef" for b in "0123456789ABCDEFabcdef"}


def _scan(text: str, final: bool) -> tuple[list[re.Match], int]:
    """Candidates in ``text`` (the buffer decoded as latin-1, so offsets are byte offsets) and
    where to keep buffering from (``len(text)`` if nothing is kept).

    Not ``final``: a candidate that may still grow a line end, or a ``$`` that may still become a
    sentence, is kept for the next call.
    """
    matches = []
    end = len(text)
    for m in _SENTENCE.finditer(text):
        if not final and m.end() == end and m.group(3) in (None, "\r"):
            return matches, m.start()
        matches.append(m)
    if not final:
        dollar = text.rfind("$", matches[-1].end() if matches else 0)
        if dollar >= 0 and _PARTIAL.match(text, dollar):
            return matches, dollar
    return matches, end


def _xor_prefix(buf: bytes) -> bytes:
    """``p[i]`` = XOR of ``buf[0..i]``: the XOR of ``buf[a:b]`` is ``p[b-1] ^ p[a-1]`` (a ≥ 1)."""
    return np.bitwise_xor.accumulate(np.frombuffer(buf, dtype=np.uint8)).tobytes() if buf else b""


def malformed_message(name: str, tokens: list[str], error: str) -> Message:
    """The ``type="malformed"`` message of a checksum-valid sentence whose fields do not parse."""
    return Message("nmea", "malformed", {"sentence": name, "error": error, "tokens": tuple(tokens)},
                   {"sentence": name, "tokens": tuple(tokens)})


def _decode_slow(name: str, tokens: list[str]) -> tuple[str, Message]:
    """(frame-count key, message) of a sentence the compiled decoder did not take."""
    sentence = SENTENCES.get(name)
    if sentence is None:
        return "unknown:" + name, unknown_message(name, tokens)
    try:
        return name, decode_fields(sentence, tokens)
    except ProtocolError as exc:
        return "malformed:" + name, malformed_message(name, tokens, str(exc))


_new_frame = tuple.__new__  # Frame(raw, message, offset) without the NamedTuple __new__ call
_frame_of = partial(_new_frame, Frame)  # Frame of a (raw, message, offset) tuple
#: A buffer at least this long (bytes) is decoded a sentence type at a time (:meth:`NmeaFramer._batch`);
#: shorter ones (a live read of a burst or two) sentence by sentence.
_BATCH_BYTES = 2048
#: Decoded sentences remembered per framer. Status words, std devs and heave repeat from burst to
#: burst, and a Message is immutable, so a repeat costs one dict look-up instead of a decode.
_CACHE_SIZE = 512


class NmeaFramer:
    """Feed bytes in chunks of any size, get :class:`~acq.message.Frame` objects.

    ``frame.raw`` is the sentence as it sat in the stream (with its line end if one was there),
    ``frame.offset`` the stream offset of its ``$``. ``on_error(kind, raw, offset)`` is called for
    each ``"bad_checksum"`` candidate and each ``"malformed"`` sentence (default: count only).
    Whatever the bytes, no exception escapes :meth:`feed` (other than one raised by ``on_error``).
    """

    def __init__(self, on_error: Callable[[str, bytes, int], None] | None = None):
        self.stats = FramerStats()
        self.on_error = on_error
        self._buf = b""
        self._offset = 0  # stream offset of self._buf[0]
        self._cache: dict[str, tuple[str, Message]] = {}  # body → decoded (messages are immutable)

    @property
    def buffered(self) -> int:
        """Bytes held for the next :meth:`feed` (bounded by MAX_SENTENCE_BYTES + 1)."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Frame]:
        """Frames completed by ``data`` (bytes-like), in stream order."""
        data = bytes(memoryview(data))
        self.stats.bytes_in += len(data)
        return self._run(self._buf + data if self._buf else data, final=False)

    def flush(self) -> list[Frame]:
        """End of stream: release a held sentence and count the other buffered bytes as skipped."""
        return self._run(self._buf, final=True)

    def _run(self, buf: bytes, final: bool) -> list[Frame]:
        if len(buf) >= _BATCH_BYTES:
            split = len(buf) if final else buf.rfind(b"$")  # every sentence before the last '$' is complete
            if split > 0:
                # The frames and messages hold no reference cycles: the cyclic collector would only
                # traverse them (and the heap) again and again while they pile up (cf. acq.gx3.framer).
                # It stays off until the list is made: a caller that drops the frames before it
                # allocates again then has no collection traverse them at all.
                enabled = gc.isenabled()
                gc.disable()
                try:
                    return self._batch(buf[:split]) + self._scalar(buf[split:], final)
                finally:
                    if enabled:
                        gc.enable()
        return self._scalar(buf, final)

    def _batch(self, head: bytes) -> list[Frame]:
        """Frames of ``head``, a buffer whose sentences are all complete (it ends before a ``$``
        or at the end of the stream): found with numpy (the frame rule, as in
        :func:`decode_capture`), each known type's well-formed sentences decoded together
        (:data:`acq.phins.nmea_codec.ROW_DECODERS`; a sentence equal to the one before it of its type
        shares its message, as the cache does), the rest one by one as in :meth:`_scalar`; the
        same frames, messages, statistics and ``on_error`` calls, in stream order."""
        base, stats = self._offset, self.stats
        arr = np.frombuffer(head + bytes(_PAD), dtype=np.uint8)
        start, star, end, good = _find_sentences(arr, len(head))
        rows = np.flatnonzero(good)
        decoded: list = [None] * len(start)
        left = len(rows)  # good sentences not decoded by type
        if len(rows):
            g_start, g_star = start[rows], star[rows]
            key_end, names, inverse = _table_keys(arr, g_start, g_star)
            n_fields = np.array([len(SENTENCES[n].fields) if n in ROW_DECODERS else -1 for n in names])
            commas = np.flatnonzero(arr == 0x2C)
            fit = np.flatnonzero(n_fields[inverse] == np.where(key_end < g_star, _count(commas, key_end, g_star), 0))
            order = fit[np.argsort(inverse[fit], kind="stable")]  # by type, in stream order within a type
            group = inverse[order]
            first = _first_of_runs(arr, g_start[order], g_star[order], group)
            unique = order[first]
            tokens = _token_columns(arr, key_end[unique] + 1, g_star[unique], 1)[0]  # all fields, row by row
            messages: list = []
            done = np.zeros(len(names), dtype=bool)
            pos = 0
            for g, count in enumerate(np.bincount(group[first], minlength=len(names)).tolist()):
                if not count:
                    continue
                n = int(n_fields[g])
                flat = tokens[pos:pos + count * n]
                pos += count * n
                try:
                    messages += ROW_DECODERS[names[g]]([flat[j::n] for j in range(n)])
                    done[g] = True
                except (ValueError, ArithmeticError):  # a token that does not parse: one by one below
                    messages += [None] * count
            which = np.full(len(start), len(messages), dtype=np.intp)  # → None: not decoded by type
            which[rows[order]] = np.cumsum(first) - 1
            messages.append(None)
            decoded = list(itemgetter(*which.tolist())(messages)) if len(start) > 1 else [messages[which[0]]]
            for g, count in enumerate(np.bincount(group, minlength=len(names)).tolist()):
                if count and done[g]:
                    stats.frames[names[g]] += count
                    left -= count
        offsets = (start + base).tolist()
        if left == 0 and len(rows) == len(start):  # every candidate a good, decoded sentence
            frames = list(map(_frame_of, zip([head[s:e] for s, e in zip(start.tolist(), end.tolist(),
                                                                          strict=True)],
                                              decoded, offsets, strict=True)))
        else:
            frames = self._ordered(head, start.tolist(), star.tolist(), end.tolist(), good.tolist(), decoded,
                                   offsets)
        stats.skipped_bytes += len(head) - int(np.sum(end[rows] - start[rows]))
        self._offset = base + len(head)
        return frames

    def _ordered(self, head, starts, stars, ends, goods, decoded, offsets) -> list[Frame]:
        """Frames of :meth:`_batch` in stream order when some candidates are bad or not decoded yet."""
        on_error, cache, frames, names = self.on_error, self._cache, [], []
        for s, h, e, ok, message, offset in zip(starts, stars, ends, goods, decoded, offsets, strict=True):
            if not ok:
                self.stats.bad_checksums += 1
                if on_error is not None:
                    on_error("bad_checksum", head[s:e], offset)
                continue
            raw = head[s:e]
            if message is None:
                body = head[s + 1:h].decode("ascii")
                name, message = cache.get(body) or self._decode(body, raw, offset)
                names.append(name)
            frames.append(_new_frame(Frame, (raw, message, offset)))
        self.stats.frames.update(names)
        return frames

    def _scalar(self, buf: bytes, final: bool) -> list[Frame]:
        # The hot loop (checksum test, decoder look-up and cache inlined): about 3 µs per sentence.
        matches, keep = _scan(buf.decode("latin-1"), final)
        frames, names, base, pos, skipped = [], [], self._offset, 0, 0
        prefix = _xor_prefix(buf) if matches else b""
        on_error, cache = self.on_error, self._cache
        for m in matches:
            start, end = m.span()
            skipped += start - pos
            pos = end
            if prefix[m.end(1) - 1] ^ prefix[start] != _HEX2[m.group(2)]:
                self.stats.bad_checksums += 1
                skipped += end - start
                if on_error is not None:
                    on_error("bad_checksum", buf[start:end], base + start)
                continue
            body = m.group(1)
            hit = cache.get(body)
            if hit is not None:
                name, message = hit
            else:
                name, message = self._decode(body, buf[start:end], base + start)
            names.append(name)
            frames.append(_new_frame(Frame, (buf[start:end], message, base + start)))
        self.stats.frames.update(names)
        self.stats.skipped_bytes += skipped + keep - pos
        self._buf = buf[keep:]
        self._offset = base + keep
        return frames

    def _decode(self, body: str, raw: bytes, offset: int) -> tuple[str, Message]:
        """(count key, message) of a checksum-valid body; known good ones enter the cache."""
        tokens = body.split(",")
        head = tokens[0]
        if head == "PIXSE":
            decoder = PIXSE_DECODERS.get(tokens[1]) if len(tokens) > 1 else None
            name = "PIXSE," + tokens[1] if decoder is not None else head
        else:
            decoder, name = TOKEN_DECODERS.get(head), head
        try:
            if decoder is None:
                raise ValueError
            message = decoder(tokens)
        except (ValueError, ArithmeticError):
            name, message = _decode_slow(*split_body(body))
            if self.on_error is not None and message.type == "malformed":
                self.on_error("malformed", raw, offset)
            return name, message
        if len(self._cache) >= _CACHE_SIZE:
            self._cache.clear()
        self._cache[body] = (name, message)
        return name, message


def decode_capture(data: bytes, stats: FramerStats | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Decode a whole raw capture at once: numpy columns per sentence type, plus epochs.

    Returns ``{type: {"offset": (N,), <SI name>: (N,) or (N, 3), "raw.<name>": (N,)}}`` for every
    known type present; ``"epoch"`` (see :func:`acq.phins.nmea_epoch.epoch_columns`); ``"unknown"`` and
    ``"malformed"`` (``offset``, ``sentence``, ``tokens`` object arrays). Flag-name fields are not
    columns (decode the status words with :mod:`acq.phins.status`). Frames, values and ``stats``
    (filled in if given) equal those of :class:`NmeaFramer` fed the same bytes and flushed.

    The frame rule is evaluated for every ``$`` at once with numpy (next ``*``, printable body,
    hex digits, line end, XOR prefix), and each sentence type's fields are parsed as columns.
    """
    data = bytes(memoryview(data))
    stats = stats if stats is not None else FramerStats()
    stats.bytes_in += len(data)
    arr = np.frombuffer(data + bytes(_PAD), dtype=np.uint8)  # lookups past the end read NUL
    start, star, end, good = _find_sentences(arr, len(data))
    stats.bad_checksums += int(np.count_nonzero(~good))
    start, star, end = start[good], star[good], end[good]
    stats.skipped_bytes += len(data) - int(np.sum(end - start))
    commas = np.flatnonzero(arr == 0x2C)
    key_end = _key_end(arr, start, star, commas)
    out: dict[str, dict[str, np.ndarray]] = {}
    odd: dict[str, list[tuple[int, str, tuple[str, ...]]]] = {"unknown": [], "malformed": []}
    keys, inverse = _group_keys(arr, start + 1, key_end)
    for g, key in enumerate(keys):
        rows = np.flatnonzero(inverse == g)
        name = key.decode("ascii") if key is not None else None
        sentence = SENTENCES.get(name) if name is not None else None
        if sentence is None:  # unknown (or a key too long to be known): one by one, rare
            for r in rows:
                name_r, tokens = split_body(data[start[r] + 1:star[r]].decode("ascii"))
                odd["unknown"].append((int(start[r]), name_r, tuple(tokens)))
                stats.frames["unknown:" + name_r] += 1
            continue
        n_tokens = np.where(key_end[rows] < star[rows], _count(commas, key_end[rows], star[rows]), 0)
        fit = n_tokens == len(sentence.fields)
        for r in rows[~fit]:
            _, tokens = split_body(data[start[r] + 1:star[r]].decode("ascii"))
            odd["malformed"].append((int(start[r]), name, tuple(tokens)))
            stats.frames["malformed:" + name] += 1
        rows = rows[fit]
        if len(rows):
            columns = _token_columns(arr, key_end[rows] + 1, star[rows], len(sentence.fields))
            rows, raw, si = _decode_group(sentence, rows, columns, start, odd["malformed"], stats)
            if len(rows):
                out[name] = {"offset": start[rows].astype(np.int64), **si,
                             **{f"raw.{k}": v for k, v in raw.items()}}
    for name in ("unknown", "malformed"):
        items = sorted(odd[name])
        out[name] = {"offset": np.array([i[0] for i in items], dtype=np.int64),
                     "sentence": np.array([i[1] for i in items], dtype=str),
                     "tokens": _object_array([i[2] for i in items])}
    out["epoch"] = epoch_columns(out)
    return out


_PAD = 16  # zero bytes after the capture: every fixed-width look-ahead below stays inside
_HEX_VALUE = np.full(256, 255, dtype=np.uint8)
_HEX_VALUE[np.frombuffer(b"0123456789ABCDEFabcdef", dtype=np.uint8)] = [*range(16), *range(10, 16)]


def _find_sentences(arr: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every candidate of the frame rule in ``arr[:n]``: ``$`` offset, ``*`` offset, end, checksum good.

    Same candidates as the regular expression of :func:`_scan` with ``final=True``: from each ``$``,
    the first ``*`` with no ``$`` before it, 1..MAX body bytes all printable, two hex digits, then
    an optional CR LF / LF / CR.
    """
    data = arr[:n]
    dollars = np.flatnonzero(data == 0x24)
    stars = np.flatnonzero(data == 0x2A)
    j = np.searchsorted(stars, dollars, side="right")
    star = np.append(stars, n)[j]  # n: no '*' after this '$'
    next_dollar = np.append(dollars[1:], n)
    ok = (star < next_dollar) & (star - dollars > 1) & (star - dollars - 1 <= _MAX_BODY) & (star + 2 < n)
    ok &= _count(np.flatnonzero((data < 0x20) | (data > 0x7E)), dollars + 1, star) == 0
    start, star = dollars[ok], star[ok]
    h1, h2 = _HEX_VALUE[arr[star + 1]], _HEX_VALUE[arr[star + 2]]
    hex_ok = (h1 < 16) & (h2 < 16)
    start, star, h1, h2 = start[hex_ok], star[hex_ok], h1[hex_ok], h2[hex_ok]
    good = _body_xor(data, start, star) == (h1 << 4 | h2)
    cr, lf = arr[star + 3] == 0x0D, arr[star + 3] == 0x0A
    end = star + 3 + np.where(cr & (arr[star + 4] == 0x0A), 2, cr | lf)
    return start, star, end, good


def _body_xor(data: np.ndarray, start: np.ndarray, star: np.ndarray) -> np.ndarray:
    """XOR of the bytes strictly between each ``$`` (``start``) and its ``*`` (``star``), the
    checksum of phins.md §1.1: one pass over the bodies (the ranges are disjoint and in order)."""
    if not len(start):
        return np.zeros(0, dtype=np.uint8)
    bounds = np.empty(2 * len(start), dtype=np.intp)
    bounds[0::2], bounds[1::2] = start + 1, star  # body, then the gap up to the next body
    return np.bitwise_xor.reduceat(data, bounds)[0::2]


def _first_of_runs(arr: np.ndarray, start: np.ndarray, star: np.ndarray, group: np.ndarray) -> np.ndarray:
    """For sentences ``[start, star)`` in ``group`` order: True where a body differs from the one
    before it in the same group (the first of each group is True). Only neighbours of equal
    length and checksum digits are compared byte by byte."""
    first = np.ones(len(start), dtype=bool)
    length = star - start
    digits = arr[star + 1].astype(np.int32) << 8 | arr[star + 2]
    maybe = np.flatnonzero((group[1:] == group[:-1]) & (length[1:] == length[:-1]) & (digits[1:] == digits[:-1])) + 1
    if len(maybe):
        span = np.arange(int(length[maybe].max()))
        inside = span < length[maybe][:, None]
        idx = np.where(inside, start[maybe][:, None] + span, 0)
        prev = np.where(inside, start[maybe - 1][:, None] + span, 0)
        first[maybe] = np.any(arr[idx] != arr[prev], axis=1)
    return first


_PIXSE = np.frombuffer(b"PIXSE,", dtype=np.uint8)
_LOW40, _LOW32, _PIXSE_BIT = np.uint64(2**40 - 1), np.uint64(2**32 - 1), np.uint64(2**63)


def _is_delimiter(column: np.ndarray) -> np.ndarray:
    return (column == 0x2C) | (column == 0x2A)  # ',' '*'


def _table_keys(arr: np.ndarray, start: np.ndarray, star: np.ndarray) -> tuple[np.ndarray, list[str], np.ndarray]:
    """Type names of the sentences ``[start, star)`` as :data:`~acq.phins.nmea_table.SENTENCES` spells
    them — five letters, or ``PIXSE,`` and six — where they end (``key_end``), the distinct names
    and each sentence's index among them. A sentence named otherwise gets the name ``""``, which
    no table entry has (it is decoded one by one).

    Each name is packed into one integer (the five letters; or a flag bit and the six letters
    after ``PIXSE,``), so that finding the distinct names sorts integers, not strings.
    """
    head = np.ascontiguousarray(arr[(start + 1)[:, None] + np.arange(_PAD)])  # arr is padded past the end
    pixse = np.all(head[:, :6] == _PIXSE, axis=1) & _is_delimiter(head[:, 12]) & (start + 13 <= star)
    five = ~pixse & _is_delimiter(head[:, 5]) & (start + 6 <= star)
    words = head.view("<u8")  # bytes 0-7 and 8-15 of each name, little end first
    after_pixse = words[:, 0] >> np.uint64(48) | (words[:, 1] & _LOW32) << np.uint64(16) | _PIXSE_BIT
    packed = np.where(pixse, after_pixse, np.where(five, words[:, 0] & _LOW40, np.uint64(0)))
    keys, inverse = np.unique(packed, return_inverse=True)
    return start + 1 + np.where(pixse, 12, 5), [_unpack_name(int(k)) for k in keys], inverse.ravel()


def _unpack_name(key: int) -> str:
    """The type name packed by :func:`_table_keys` (``""``: not a table spelling)."""
    if key >> 63:
        return "PIXSE," + (key & (2**48 - 1)).to_bytes(6, "little").decode("latin-1")
    return key.to_bytes(5, "little").decode("latin-1") if key else ""


def _count(positions: np.ndarray, begin, stop) -> np.ndarray:
    """How many of the sorted ``positions`` lie in each ``[begin, stop)``."""
    return np.searchsorted(positions, stop) - np.searchsorted(positions, begin)


def _key_end(arr: np.ndarray, start, star, commas) -> np.ndarray:
    """Offset where each sentence's type name ends: its first comma, the second after ``PIXSE``
    (as :func:`acq.phins.nmea_codec.split_body`), or the ``*`` if there is none. ``commas``: positions."""
    padded = np.append(commas, len(arr))
    first = np.where(_count(commas, start, star) > 0, padded[np.searchsorted(commas, start)], star)
    word = arr[(start + 1)[:, None] + np.arange(5)]
    pixse = (first - start == 6) & (first < star) & np.all(word == np.frombuffer(b"PIXSE", np.uint8), axis=1)
    after = np.minimum(first + 1, star)
    second = np.where(_count(commas, after, star) > 0, padded[np.searchsorted(commas, after)], star)
    return np.where(pixse, second, first)


_KEY_WIDTH = 16  # every known type name is shorter


def _group_keys(arr: np.ndarray, begin, stop) -> tuple[list[bytes | None], np.ndarray]:
    """Distinct type names of the byte ranges ``[begin, stop)`` and each range's group index;
    ``None`` stands for every name too long to be a known one."""
    idx = begin[:, None] + np.arange(_KEY_WIDTH)
    block = np.where(idx < stop[:, None], arr[idx], 0).astype(np.uint8)
    block[stop - begin > _KEY_WIDTH] = 0xFF
    keys, inverse = np.unique(np.ascontiguousarray(block).view(f"S{_KEY_WIDTH}").ravel(), return_inverse=True)
    return [None if k[:1] == b"\xff" else bytes(k) for k in keys], inverse.ravel()


def _token_columns(arr: np.ndarray, begin, star, count: int) -> list[list[str]]:
    """Field tokens of sentences with ``count`` fields in ``[begin, star)``, one list per field.

    The bytes ``[begin, star]`` of all rows are gathered at once; each ``*`` becomes the comma that
    separates a row from the next, so one split gives every token in row order.
    """
    lengths = star - begin + 1
    first = np.cumsum(lengths) - lengths
    idx = np.arange(int(lengths.sum())) + np.repeat(begin - first, lengths)
    flat = arr[idx].tobytes().replace(b"*", b",").decode("ascii").split(",")[:-1]
    return [flat[j::count] for j in range(count)]  # one list per field


def _decode_group(sentence, rows, columns, start, malformed, stats):
    """Decode one type's columns; rows whose tokens do not parse become malformed, as when streaming."""
    try:
        raw, si = decode_columns(sentence, columns)
    except ValueError:
        keep = []
        for i, tokens in enumerate(zip(*columns, strict=True)):
            try:
                decode_fields(sentence, tokens)
                keep.append(i)
            except ProtocolError:
                malformed.append((int(start[rows[i]]), sentence.type, tokens))
                stats.frames["malformed:" + sentence.type] += 1
        rows = rows[keep]
        raw, si = decode_columns(sentence, [[col[i] for i in keep] for col in columns])
    stats.frames[sentence.type] += len(rows)
    return rows, raw, si


def _object_array(items: list) -> np.ndarray:
    arr = np.empty(len(items), dtype=object)
    arr[:] = items
    return arr
