"""Streaming framer for PHINS Std Bin navigation frames: byte chunks of any size in, frames out.

Resynchronisation (STYLE.md "what polecal takes" 6): scan for the magic ``IX``; a candidate
needs a known version, bitmasks whose bits this table knows, and a telegram-size field equal
to the size those masks imply (so a false ``IX`` inside float data almost never makes the
framer wait, and never for more than ``MAX_TELEGRAM_SIZE`` = 1210 bytes, the frame with every
block); the size is trusted only once the byte-sum checksum agrees. Any failure drops
just the candidate's first byte and rescans, so a good frame behind garbage, a truncated
frame or a corrupt one is never lost. ASCII (NMEA) bytes on the same port are skipped as
garbage (``$PIXSE`` holds ``IX`` followed by ``S``, not a version).

Accounting: ``stats.bytes_in == sum of frame lengths + stats.skipped_bytes + buffered``;
``stats.bad_checksums`` counts complete, well-formed candidates whose checksum failed;
``stats.frames`` counts frames per message type (``nav``).
"""

from __future__ import annotations

import struct
import zlib

from acq.message import Frame, FramerStats
from acq.phins.stdbin_codec import MESSAGE_TYPE, decoder
from acq.phins.stdbin_table import HEADERS, MAGIC, layout, telegram_size

__all__ = ["StdbinFramer"]

_I = MAGIC[0]
_CHUNK = 256  # 256 bytes sum to at most 65 280 < 65 521, so Adler-32's A part is their exact sum


def byte_sum(buf, start: int, end: int) -> int:
    """Sum of ``buf[start:end]`` (the Std Bin checksum before the modulo), via zlib at C speed."""
    if end - start <= _CHUNK:
        return zlib.adler32(buf[start:end], 0) & 0xFFFF
    view = memoryview(buf)
    try:
        return sum(zlib.adler32(view[a:min(a + _CHUNK, end)], 0) & 0xFFFF for a in range(start, end, _CHUNK))
    finally:
        view.release()


def _header_reader(version: int):
    """``(buf, pos) -> ((version, nav, ext, external), telegram size)`` for one header layout."""
    fmt = {2: ">IIH", 3: ">IIIH", 4: ">III2xH", 5: ">III2xH"}[version]
    unpack = struct.Struct(fmt).unpack_from

    if version == 2:
        def read(buf, pos):
            nav, external, size = unpack(buf, pos + 3)
            return (2, nav, 0, external), size
    else:
        def read(buf, pos):
            nav, ext, external, size = unpack(buf, pos + 3)
            return (version, nav, ext, external), size
    return read


_HEADER = {v: (h.size, _header_reader(v)) for v, h in HEADERS.items()}


class StdbinFramer:
    """Feed bytes with :meth:`feed`; get :class:`acq.message.Frame` objects (message: stdbin nav).

    ``stats`` is an :class:`acq.message.FramerStats`; :attr:`buffered` bytes await more data.
    Frame offsets count from the first byte ever fed. No input makes :meth:`feed` raise.
    """

    def __init__(self):
        self.stats = FramerStats()
        self._buf = bytearray()
        self._base = 0  # stream offset of self._buf[0]
        self._sizes: dict[tuple[int, int, int, int], int] = {}  # masks → implied size (−1: unknown bit)
        self._decoders: dict[tuple[int, int, int, int], object] = {}

    @property
    def buffered(self) -> int:
        """Bytes held back: a possible frame start whose frame is not complete yet."""
        return len(self._buf)

    def feed(self, data) -> list[Frame]:
        """Add a chunk (bytes-like, any size); return the frames it completed, in stream order."""
        buf = self._buf = self._buf + data  # never resized in place: a view of it may still be alive
        self.stats.bytes_in += len(data)
        frames: list[Frame] = []
        n = len(buf)
        sizes = self._sizes
        pos = 0
        skipped = 0
        bad = 0
        while True:
            c = buf.find(MAGIC, pos)
            if c < 0:  # keep a trailing 'I': it may be the first half of the magic
                end = n - 1 if n > pos and buf[n - 1] == _I else n
                skipped += end - pos
                pos = end
                break
            skipped += c - pos
            pos = c
            if n - c < 3:
                break
            head = _HEADER.get(buf[c + 2])
            if head is None:
                skipped += 1
                pos = c + 1
                continue
            if n - c < head[0]:
                break
            key, size = head[1](buf, c)
            known = sizes.get(key)
            if known is None:
                known = self._size(key)
            if known != size:
                skipped += 1
                pos = c + 1
                continue
            if n - c < size:
                break
            end = c + size - 4
            if byte_sum(buf, c, end) & 0xFFFFFFFF != int.from_bytes(buf[end:end + 4], "big"):
                bad += 1
                skipped += 1
                pos = c + 1
                continue
            message = self._decoders.get(key)
            if message is None:
                message = self._decoder(key)
            frames.append(Frame(bytes(buf[c:c + size]), message(buf, c), self._base + c))
            pos = c + size
        self._buf = buf[pos:]  # a new buffer: a view of the old one may still be alive
        self._base += pos
        stats = self.stats
        stats.skipped_bytes += skipped
        stats.bad_checksums += bad
        if frames:
            stats.frames[MESSAGE_TYPE] += len(frames)
        return frames

    def _size(self, key) -> int:
        if len(self._sizes) >= 4096:  # false headers in garbage must not grow it without bound
            self._sizes.clear()
        size = self._sizes[key] = telegram_size(*key)
        return size

    def _decoder(self, key):
        if len(self._decoders) >= 64:
            self._decoders.clear()
        message = self._decoders[key] = decoder(layout(*key)).message
        return message
