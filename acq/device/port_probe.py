"""What is on a serial port: each protocol's own framer says whether the bytes are its frames.

A mis-cabled logger (GX3 and PHINS swapped, the ADV given as the GX3, the wrong baud) must say
what it sees, not only "0 samples". :func:`identify` feeds the bytes seen on a port to the
framer of every protocol polecal speaks (:data:`PROTOCOLS`, one table, as pyubx2 and friends
recognise their protocols) and reports the one whose checksum-valid frames cover most of them:
single-byte GX3 replies, MIP packets, PHINS NMEA sentences, PHINS Std Bin telegrams, Nortek
Vector records. Bytes that arrive but that no protocol decodes are what a UART at the wrong
speed delivers (every character re-sampled into others, with framing errors): the finding then
names the device's usual speeds (:attr:`Protocol.bauds`) to try.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from acq.gx3.framer import Gx3Framer
from acq.mip.framer import MipFramer
from acq.nortek.framer import NortekFramer
from acq.phins.nmea_framer import NmeaFramer
from acq.phins.stdbin_framer import StdbinFramer

__all__ = ["DEVICE_BAUDS", "DEVICE_NAMES", "PROTOCOLS", "Finding", "Protocol", "identify"]

MIN_FRAMES = 2
MIN_COVERAGE = 0.3  # a protocol must explain this fraction of the bytes (false frames in noise explain ~0)
MIN_GARBAGE_BYTES = 64  # fewer unexplained bytes than this is "too little to tell", not "wrong baud"


@dataclass(frozen=True)
class Protocol:
    """One protocol polecal speaks: its framer, the device that speaks it, the speeds it runs at."""

    name: str
    device: str  # device kind (acq.device.streams.STREAMS): gx3, phins, adv
    label: str
    framer: Callable[[], object]


DEVICE_NAMES = {"gx3": "GX3", "phins": "PHINS", "adv": "Nortek Vector ADV"}
DEVICE_BAUDS: dict[str, tuple[int, ...]] = {
    # most likely first. GX3: 115200 factory default; 230400/460800/921600 for 250–1000 Hz (reference/gx3.md §1.4).
    "gx3": (115200, 460800, 230400, 921600),
    # PHINS: 115200 on its serial outputs in most installations; Std Bin at 460800 (polecal's mock).
    "phins": (115200, 460800, 230400, 57600, 38400, 19200, 9600),
    # Nortek Vector: 19200 and 115200 (polecal's emulator), others selectable.
    "adv": (115200, 19200, 9600, 38400, 57600, 230400),
}

PROTOCOLS: tuple[Protocol, ...] = (
    Protocol("gx3", "gx3", "GX3 single-byte", Gx3Framer),
    Protocol("mip", "gx3", "GX3 MIP", MipFramer),
    Protocol("nmea", "phins", "PHINS NMEA", NmeaFramer),
    Protocol("stdbin", "phins", "PHINS Std Bin", StdbinFramer),
    Protocol("nortek", "adv", "Nortek Vector", NortekFramer),
)


@dataclass(frozen=True)
class Finding:
    """What :func:`identify` saw. protocol : the recognised one, or None. frames : its valid
    frames. coverage : fraction of the bytes inside them. n_bytes : bytes looked at. example :
    a few frame types, e.g. ``$HEHDT, $PIXSE,ATITUD``."""

    protocol: Protocol | None
    frames: int
    coverage: float
    n_bytes: int
    example: str = ""

    @property
    def device(self) -> str | None:
        return self.protocol.device if self.protocol is not None else None

    @property
    def garbage(self) -> bool:
        """Bytes arrive, none decodes: the wrong baud (or a device polecal does not speak)."""
        return self.protocol is None and self.n_bytes >= MIN_GARBAGE_BYTES

    def describe(self) -> str:
        if self.protocol is not None:
            example = f" ({self.example}…)" if self.example else ""
            return f"{self.protocol.label}{example}"
        if self.n_bytes == 0:
            return "no byte"
        if not self.garbage:
            return f"too little to tell ({self.n_bytes} bytes)"
        return f"{self.n_bytes} bytes that decode as no known protocol"


def _example(protocol: str, frames: list) -> str:
    types: list[str] = []
    for frame in frames:
        name = frame.message.type
        if protocol == "nmea":
            name = "$" + frame.raw[1:].split(b"*")[0].decode("ascii", "replace").split(",")[0]
            if name == "$PIXSE":
                name += "," + frame.raw.split(b",")[1].decode("ascii", "replace")
        if name not in types:
            types.append(name)
        if len(types) == 2:
            break
    return ", ".join(types)


def identify(data: bytes, protocols: tuple[Protocol, ...] = PROTOCOLS) -> Finding:
    """The protocol of ``data`` (bytes seen on one port), or a finding with ``protocol`` None."""
    best = Finding(None, 0, 0.0, len(data))
    if not data:
        return best
    for protocol in protocols:
        framer = protocol.framer()
        frames = list(framer.feed(data))
        if hasattr(framer, "flush"):
            frames += framer.flush()
        if protocol.name == "nmea":
            frames = [f for f in frames if not f.message.type.startswith(("unknown", "malformed"))] or frames
        covered = sum(len(f.raw) for f in frames) / len(data)
        if len(frames) >= MIN_FRAMES and covered >= MIN_COVERAGE and covered > best.coverage:
            best = Finding(protocol, len(frames), covered, len(data), _example(protocol.name, frames))
    return best
