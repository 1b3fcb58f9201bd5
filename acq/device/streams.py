"""Device streams: bytes of one device → decoded samples with their device times.

The same stream objects serve the live logger (:mod:`acq.record.recorder`) and offline commands
that re-derive everything from a log's raw channels (DESIGN.md §7), so live and offline
decoding cannot differ. A stream has a ``name`` (topic prefix), ``feed(data) ->
list[Sample]``, ``stats`` (framer statistics) and ``on_connect(link, log_read) -> dict``,
which configures the device when its link (re)connects.

Device times (DESIGN.md §4): the GX3 u32 timer unwrapped (62 500 ticks/s); the PHINS
validity time of day — Std Bin's 100 µs count, NMEA ``TIME__`` — unwrapped across midnight.
A sample without a device clock has ``t_dev_s`` None and is stamped with host time.

Streams are found by kind in :data:`STREAMS` (name → (module, class), imported lazily) so
another device type can be added without touching the logger.
"""

from __future__ import annotations

import importlib
from collections import deque
from dataclasses import dataclass, field

from acq.clock.tick_unwrap import TickUnwrapper
from acq.device.gx3_session import WrongDeviceError, configure_gx3
from acq.gx3.port_framer import ImuPortFramer
from acq.message import Message
from acq.phins.nmea_epoch import EpochAssembler
from acq.phins.port_framer import PhinsPortFramer

__all__ = ["STREAMS", "Gx3Stream", "PhinsStream", "Sample", "make_stream"]

STREAMS: dict[str, tuple[str, str]] = {
    "gx3": ("acq.device.streams", "Gx3Stream"),
    "phins": ("acq.device.streams", "PhinsStream"),
    "adv": ("acq.device.adv_stream", "AdvStream"),
}

SECONDS_PER_DAY = 86_400


@dataclass(frozen=True)
class Sample:
    """One decoded sample: topic, device time (s, unwrapped, or None), JSON payload."""

    topic: str
    t_dev_s: float | None
    payload: dict
    reset: bool = False
    schema: str | None = None


def make_stream(kind: str, name: str, **options):
    """The stream of device ``kind`` (a key of :data:`STREAMS`) named ``name``."""
    try:
        module, cls = STREAMS[kind]
    except KeyError:
        raise ValueError(f"unknown device kind {kind!r} (known: {', '.join(STREAMS)})") from None
    return getattr(importlib.import_module(module), cls)(name=name, **options)


def _payload(message: Message, drop: tuple[str, ...] = ()) -> dict:
    """The message's SI fields as a dict (the log writer turns arrays into JSON)."""
    out = {"type": message.type}
    out.update((k, v) for k, v in message.fields.items() if k not in drop)
    return out


class _UnwrapOnce:
    """A tick unwrapper that also tells whether the last value began a new epoch (reset)."""

    def __init__(self, unwrapper: TickUnwrapper):
        self.unwrapper = unwrapper

    def __call__(self, ticks: int) -> tuple[float, bool]:
        n_events = len(self.unwrapper.events)
        t = self.unwrapper.update(ticks)
        reset = any(e.kind == "reset" for e in self.unwrapper.events[n_events:])
        return t, reset


@dataclass
class Gx3Stream:
    """A MicroStrain GX3 (single-byte or MIP) → ``/<name>/imu`` samples.

    protocol : auto, gx3 or mip. configure : configure the device on connect (False:
    attach to a device already streaming without sending a byte). rate_hz : requested
    output rate. data_command : single-byte reply to stream (0xCC: accel, rate, mag, matrix).
    """

    name: str = "gx3"
    protocol: str = "auto"
    configure: bool = True
    rate_hz: float = 100.0
    data_command: int = 0xCC
    replies: deque = field(default_factory=lambda: deque(maxlen=64))  # control replies, newest kept

    def __post_init__(self):
        self.framer = ImuPortFramer(self.protocol)
        self._held: list = []  # frames found while the protocol was being detected
        self._unwrap = _UnwrapOnce(TickUnwrapper(62_500))
        self.topic = f"/{self.name}/imu"
        self.rate_topic = self.topic  # the samples whose rate is the device's output rate

    @property
    def stats(self):
        return self.framer.stats

    def feed(self, data: bytes) -> list[Sample]:
        samples = []
        frames, self._held = self._held + self.framer.feed(data), []
        for frame in frames:
            message = frame.message
            if "gyro_radps" not in message.fields and "accel_mps2" not in message.fields \
                    and "delta_theta_rad" not in message.fields:
                self.replies.append(message)
                continue
            ticks = message.fields.get("ticks")
            t_dev, reset = self._unwrap(int(ticks)) if ticks is not None else (None, False)
            payload = _payload(message, drop=("device_time_s",))
            payload["protocol"] = message.protocol
            samples.append(Sample(self.topic, t_dev, payload, reset, "polecal.gx3.Imu"))
        return samples

    def on_connect(self, link, log_read) -> dict:
        if not self.configure:
            return {"configured": False}
        known = self.framer.protocol if self.framer.protocol != "auto" else self.protocol
        try:
            info = configure_gx3(link, log_read, self.replies, self._use_protocol, name=self.name,
                                 protocol=known, rate_hz=self.rate_hz, data_command=self.data_command)
        except WrongDeviceError as exc:  # keep recording what comes; configure again only on a new connection
            self.framer = ImuPortFramer(self.protocol)  # judge the port afresh (the session switched framers)
            return {"configured": False, "error": str(exc), "found": exc.finding.describe()}
        return {"configured": True, **info}

    def _use_protocol(self, protocol: str) -> None:
        self._held.extend(self.framer.use(protocol))


@dataclass
class PhinsStream:
    """An iXblue PHINS port (NMEA, Std Bin or both) → ``/<name>/nav`` epochs. Listen only.

    NMEA sentences are grouped into one epoch per burst (:mod:`acq.phins.nmea_epoch`); each Std Bin
    telegram is an epoch of its own. ``source`` in the payload says which.
    """

    name: str = "phins"
    protocol: str = "both"
    configure: bool = True  # nothing to configure: the PHINS is listen-only

    def __post_init__(self):
        self.framer = PhinsPortFramer(self.protocol)
        self.epochs = EpochAssembler()
        self._nmea_time = _UnwrapOnce(TickUnwrapper(1_000_000, modulus=SECONDS_PER_DAY * 1_000_000))
        self._stdbin_time = _UnwrapOnce(TickUnwrapper(10_000, modulus=SECONDS_PER_DAY * 10_000))
        self.topic = f"/{self.name}/nav"
        self.rate_topic = self.topic  # the samples whose rate is the device's output rate

    @property
    def stats(self):
        return self.framer.stats

    def decode_also(self, protocol: str) -> bool:
        """Decode ``protocol`` (nmea or stdbin) too from now on, if not yet; True if that changed anything."""
        if protocol not in ("nmea", "stdbin") or self.protocol in (protocol, "both"):
            return False
        self.protocol = "both"
        self.framer = PhinsPortFramer("both")
        return True

    def feed(self, data: bytes) -> list[Sample]:
        samples = []
        for frame in self.framer.feed(data):
            message = frame.message
            if message.protocol == "stdbin":
                samples.append(self._stdbin_sample(message))
            else:
                samples.extend(self._nmea_sample(epoch) for epoch in self.epochs.push(message))
        return samples

    def _stdbin_sample(self, message: Message) -> Sample:
        ticks = message.raw.get("header.validity_time_100us")
        t_dev, reset = self._stdbin_time(int(ticks)) if ticks is not None else (None, False)
        payload = _payload(message)
        payload["source"] = "stdbin"
        return Sample(self.topic, t_dev, payload, reset, "polecal.phins.Nav")

    def _nmea_sample(self, epoch: Message) -> Sample:
        t_day = epoch.fields.get("time_utc_s")
        if t_day is None or t_day != t_day:
            t_dev, reset = None, False
        else:
            t_dev, reset = self._nmea_time(int(round(t_day * 1e6)) % (SECONDS_PER_DAY * 1_000_000))
        payload = _payload(epoch)
        payload["source"] = "nmea"
        return Sample(self.topic, t_dev, payload, reset, "polecal.phins.Nav")

    def on_connect(self, link, log_read) -> dict:
        return {"configured": False, "listen_only": True, "protocol": self.protocol}
