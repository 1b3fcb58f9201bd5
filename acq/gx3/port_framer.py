"""A GX3 port in either protocol: detect single-byte or MIP from the bytes themselves.

3DM-GX3-15/-25 units with firmware 1.x speak the single-byte protocol; GX3-35/-45 and
GX3-25 units with firmware 2.x speak MIP (reference/gx3.md §1.7). :class:`ImuPortFramer`
feeds both framers until one of them has found ``confirm`` frames whose checksums agree,
then keeps only that one (it has seen every byte, so its statistics are the port's). The
protocol may also be fixed from the start, or later with :meth:`use` (the device session
knows it once the device has answered a query); statistics then carry on across the switch.
"""

from __future__ import annotations

from acq.gx3.framer import Gx3Framer
from acq.message import Frame, FramerStats
from acq.mip.framer import MipFramer

__all__ = ["ImuPortFramer"]

PROTOCOLS = ("auto", "gx3", "mip")
_FRAMERS = {"gx3": Gx3Framer, "mip": MipFramer}


class ImuPortFramer:
    """Frames of a GX3 port; :attr:`protocol` is ``gx3``/``mip`` once known, else ``auto``."""

    def __init__(self, protocol: str = "auto", confirm: int = 3):
        if protocol not in PROTOCOLS:
            raise ValueError(f"GX3 protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
        self.confirm = confirm
        self.protocol = protocol
        self._framers = {name: cls() for name, cls in _FRAMERS.items() if protocol in ("auto", name)}
        self._held: dict[str, list[Frame]] = {name: [] for name in self._framers}
        self._retired = FramerStats()

    def feed(self, data: bytes) -> list[Frame]:
        if self.protocol != "auto":
            return self._framers[self.protocol].feed(data)
        for name, framer in self._framers.items():
            self._held[name].extend(framer.feed(data))
        winner = next((name for name, frames in self._held.items() if len(frames) >= self.confirm), None)
        if winner is None:
            return []
        frames = self._held[winner]
        self.protocol, self._framers, self._held = winner, {winner: self._framers[winner]}, {}
        return frames

    def use(self, protocol: str) -> list[Frame]:
        """Parse ``protocol`` from now on; returns frames held while detecting, if any."""
        if protocol not in _FRAMERS:
            raise ValueError(f"GX3 protocol must be gx3 or mip, got {protocol!r}")
        if protocol == self.protocol:
            return []
        if protocol in self._framers:  # still detecting: that framer has seen every byte
            held = self._held.get(protocol, [])
            self.protocol, self._framers, self._held = protocol, {protocol: self._framers[protocol]}, {}
            return held
        old = self.stats
        self._retired = FramerStats(old.bytes_in, old.skipped_bytes + self._buffered(), old.bad_checksums,
                                    old.frames.copy())
        self.protocol, self._framers, self._held = protocol, {protocol: _FRAMERS[protocol]()}, {}
        return []

    def _buffered(self) -> int:
        return sum(f.buffered for f in self._framers.values()) if self.protocol != "auto" else 0

    @property
    def stats(self) -> FramerStats:
        if self.protocol == "auto":  # nothing decided yet: every byte so far is held, none skipped
            return FramerStats(bytes_in=self._framers["gx3"].stats.bytes_in)
        current = self._framers[self.protocol].stats
        return FramerStats(self._retired.bytes_in + current.bytes_in,
                           self._retired.skipped_bytes + current.skipped_bytes,
                           self._retired.bad_checksums + current.bad_checksums,
                           self._retired.frames + current.frames)
