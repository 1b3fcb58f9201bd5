"""Decode a raw capture (or the raw channels of a polecal log) frame by frame.

A capture is the bytes of one serial port as a file (what a terminal program or ``cat``
records). Its protocol is detected from its first bytes unless given: the framer that
finds the most frame bytes there wins (GX3, MIP, NMEA, Std Bin, Nortek Vector); a PHINS port
that carries both NMEA and Std Bin is decoded with both. An MCAP log is recognised by its
magic and decoded from its ``/<device>/raw`` channel(s), exactly as logged.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from acq.errors import LogFileError
from acq.gx3.framer import Gx3Framer
from acq.message import Frame, FramerStats
from acq.mip.framer import MipFramer
from acq.nortek.framer import NortekFramer
from acq.phins.nmea_framer import NmeaFramer
from acq.phins.port_framer import PhinsPortFramer
from acq.phins.stdbin_framer import StdbinFramer

__all__ = ["PROTOCOLS", "Capture", "detect_protocol", "make_framer"]

PROTOCOLS = ("auto", "gx3", "mip", "nmea", "stdbin", "phins", "nortek")
SNIFF_BYTES = 1 << 16
CHUNK_BYTES = 1 << 20
MCAP_MAGIC = b"\x89MCAP0\r\n"


def make_framer(protocol: str):
    """A streaming framer for ``protocol`` (gx3 single-byte, mip, nmea, stdbin, phins = both, nortek)."""
    return {"gx3": Gx3Framer, "mip": MipFramer, "nmea": NmeaFramer, "stdbin": StdbinFramer,
            "phins": lambda: PhinsPortFramer("both"), "nortek": NortekFramer}[protocol]()


def detect_protocol(head: bytes) -> str | None:
    """The protocol whose frames cover most of ``head``, or None if no framer finds a frame."""
    covered = {}
    for name in ("gx3", "mip", "nmea", "stdbin", "nortek"):
        framer = make_framer(name)
        covered[name] = sum(len(f.raw) for f in framer.feed(head))
    if covered["nmea"] and covered["stdbin"]:
        return "phins"
    best = max(covered, key=covered.get)
    return best if covered[best] else None


class Capture:
    """The frames of a capture file (raw bytes or a polecal MCAP log).

    path : the file. protocol : one of :data:`PROTOCOLS`. device : for a log, the raw channel
    to decode (``gx3``, ``phins``, …; default: every raw channel, in log order).
    """

    def __init__(self, path: str | Path, protocol: str = "auto", device: str | None = None):
        self.path = Path(path)
        if protocol not in PROTOCOLS:
            raise ValueError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
        try:
            with open(self.path, "rb") as fh:
                head = fh.read(SNIFF_BYTES)
        except FileNotFoundError:
            raise LogFileError(f"{self.path}: no such file") from None
        except IsADirectoryError:
            raise LogFileError(f"{self.path}: is a directory, not a capture") from None
        except OSError as exc:
            raise LogFileError(f"{self.path}: cannot read ({exc.strerror})") from None
        self.is_log = head.startswith(MCAP_MAGIC)
        self.device = device
        self.requested = protocol
        if not self.is_log:
            self.protocol = detect_protocol(head) if protocol == "auto" else protocol
            if self.protocol is None:
                raise LogFileError(f"{self.path}: no GX3, MIP, NMEA, Std Bin or Nortek frame in its first "
                                   f"{len(head)} bytes — not a raw capture of a polecal device")
        self.stats: dict[str, FramerStats] = {}
        self.fraction = 0.0  # of the file's bytes (raw capture) or raw messages (log) read so far

    def frames(self) -> Iterator[tuple[str, Frame]]:
        """``(source, frame)`` in file order; ``source`` is the protocol or the log's device."""
        if self.is_log:
            yield from self._log_frames()
            return
        framer = make_framer(self.protocol)
        self.stats = {self.protocol: framer.stats}
        size = max(self.path.stat().st_size, 1)
        with open(self.path, "rb") as fh:
            while chunk := fh.read(CHUNK_BYTES):
                self.fraction = fh.tell() / size
                for frame in framer.feed(chunk):
                    yield self.protocol, frame
        for frame in _flush(framer):
            yield self.protocol, frame
        self.stats = {self.protocol: framer.stats}

    def _log_frames(self) -> Iterator[tuple[str, Frame]]:
        from acq.log.reader import iter_messages, topics

        counts = topics(self.path)
        every_raw = [t for t in counts if t.endswith("/raw")]
        raw_topics = every_raw if self.device is None else [t for t in every_raw if t == f"/{self.device}/raw"]
        if not raw_topics:
            raise LogFileError(f"{self.path}: no raw channel" + (f" /{self.device}/raw" if self.device else "")
                               + f" (it has: {', '.join(every_raw) or 'none'})")
        framers: dict[str, object] = {}
        pending: dict[str, bytes] = {}
        total = max(sum(counts[t] for t in raw_topics), 1)
        for done, message in enumerate(iter_messages(self.path, topics=raw_topics), 1):
            self.fraction = done / total
            device = message.channel.topic.split("/")[1]
            data = message.data
            framer = framers.get(device)
            if framer is None:  # detect from what the device has sent so far
                data = pending.get(device, b"") + data
                protocol = self.requested if self.requested != "auto" else detect_protocol(data)
                if protocol is None:
                    pending[device] = data
                    continue
                framer = framers[device] = make_framer(protocol)
                pending.pop(device, None)
            for frame in framer.feed(data):
                yield device, frame
        for device, framer in framers.items():
            for frame in _flush(framer):
                yield device, frame
        self.stats = {device: framer.stats for device, framer in framers.items()}


def _flush(framer) -> list[Frame]:
    flush = getattr(framer, "flush", None)
    return flush() if flush is not None else []

