"""One PHINS port that mixes NMEA sentences and Std Bin telegrams: both framers, one stream.

The PHINS can send its NMEA "standard" output and Std Bin on the same serial line. Each
framer skips the other's bytes as garbage, so :class:`PhinsPortFramer` feeds every chunk to
both and merges their frames in stream order. Its statistics are those of the port: a byte
is *skipped* only when it lies in neither protocol's frames; checksum failures and frame
counts add up (``nmea.*`` and ``stdbin.*`` types stay apart).

Binary telegrams can, rarely, hold a printable ``$…*hh`` whose XOR checksum happens to agree.
A real PHINS sends only sentences of known types, so on a mixed port an NMEA frame of unknown
or malformed type is dropped (its bytes count as skipped).
"""

from __future__ import annotations

from acq.message import Frame, FramerStats
from acq.phins.nmea_framer import NmeaFramer
from acq.phins.stdbin_framer import StdbinFramer

__all__ = ["PhinsPortFramer"]


def _doubtful_nmea(frame: Frame) -> bool:
    return frame.message.protocol == "nmea" and frame.message.type.startswith(("unknown", "malformed"))


class PhinsPortFramer:
    """Frames of a PHINS port carrying NMEA, Std Bin or both (``protocol``: nmea|stdbin|both)."""

    def __init__(self, protocol: str = "both"):
        if protocol not in ("nmea", "stdbin", "both"):
            raise ValueError(f"PHINS protocol must be nmea, stdbin or both, got {protocol!r}")
        self.protocol = protocol
        self._framers = {}
        if protocol in ("nmea", "both"):
            self._framers["nmea"] = NmeaFramer()
        if protocol in ("stdbin", "both"):
            self._framers["stdbin"] = StdbinFramer()
        self._frame_bytes = 0

    def feed(self, data: bytes) -> list[Frame]:
        frames: list[Frame] = []
        for framer in self._framers.values():
            frames.extend(framer.feed(data))
        if len(self._framers) > 1:
            frames = [f for f in frames if not _doubtful_nmea(f)]
            frames.sort(key=lambda f: f.offset)
        self._frame_bytes += sum(len(f.raw) for f in frames)
        return frames

    @property
    def buffered(self) -> int:
        """Bytes held for a frame that may still complete (the larger of the two framers')."""
        return max(f.buffered for f in self._framers.values())

    @property
    def stats(self) -> FramerStats:
        framers = list(self._framers.values())
        if len(framers) == 1:
            return framers[0].stats
        bytes_in = framers[0].stats.bytes_in
        out = FramerStats(bytes_in=bytes_in,
                          skipped_bytes=max(0, bytes_in - self._frame_bytes - self.buffered),
                          bad_checksums=sum(f.stats.bad_checksums for f in framers))
        for name, framer in self._framers.items():
            for kind, n in framer.stats.frames.items():
                out.frames[kind if "." in kind else f"{name}.{kind}"] += n
        return out
