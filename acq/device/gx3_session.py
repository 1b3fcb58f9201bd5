"""Configure a GX3 when it connects: stop, identify, set the rate, start streaming, verify.

Single-byte (reference/gx3.md §1.3): ``FA 75 B4`` stop (twice, as the WG driver does), the
0xEA ID strings and 0xE9 firmware, 0xDB sampling settings with decimation = 1000/rate, then
``C4 C1 29 cmd`` continuous mode, whose 8-byte echo must name ``cmd``.
MIP (§2): idle, device info, IMU base rate, IMU message format (accel, gyro, internal
timestamp at base/rate decimation), IMU stream enable, resume — each ACKed.

Every byte read while configuring goes through ``log_read`` — into the raw log and the
stream's framer, exactly like streamed bytes; replies come back through the stream's
``replies`` queue. A device found streaming (left so by the last session) makes that framer
unreliable for a while: the port opens in the middle of a frame, and the single-byte protocol
has no sync word, so a header-valued byte inside the truncated frame's floats is a candidate
whose fixed length (up to 79 bytes) the stopped device never completes — the stream's framer
holds every later reply behind it until enough bytes have come. Each attempt of a query
therefore also frames the bytes read since its command was sent with a fresh framer of the
same protocol, flushed at the attempt's deadline, and takes the reply from whichever framer
finds it first. A fresh framer starts at a frame boundary: in single-byte mode the stream was
stopped and drained (until the line was quiet) before the first query; MIP's idle goes out
while the device streams, but MIP packets start with a sync word and carry their length.

Another device on the port (a mis-cabled PHINS or ADV) is not sent a byte: the session first
listens ``LISTEN_S``, and if what it hears is another protocol (:func:`acq.device.port_probe.identify`)
it raises :class:`WrongDeviceError` at once, naming it. Should the queries go unanswered while
bytes arrive that decode as nothing (the wrong baud) or as another device, it raises the same,
so the caller records what comes without configuring again and again. When nothing answers
and nothing recognisable came, the GX3 may be at another speed: the session asks at its other
usual speeds (:data:`acq.device.port_probe.DEVICE_BAUDS`) and configures it at the first that answers
(``baud_found`` in what it returns).
"""

from __future__ import annotations

import time
from collections import deque

from acq.device.port_probe import DEVICE_BAUDS, DEVICE_NAMES, Finding, identify
from acq.errors import DeviceError
from acq.gx3 import codec as gx3_codec
from acq.gx3.framer import Gx3Framer
from acq.message import Message
from acq.mip import codec as mip_codec
from acq.mip.framer import MipFramer

__all__ = ["WrongDeviceError", "configure_gx3"]

REPLY_TIMEOUT_S = 0.5
ATTEMPTS = 3
STOP_DRAIN_S = 0.1  # after a stop: read (and log) at least this long, until a read finds the line quiet
LISTEN_S = 0.3  # before sending anything: listen this long (s) for another device streaming on the port
_FRAMERS = {"gx3": Gx3Framer, "mip": MipFramer}
MIP_FIELDS = (0x04, 0x05, 0x0E)  # scaled accel, scaled gyro, internal timestamp


class WrongDeviceError(DeviceError):
    """The port carries something else than a GX3 (``finding`` says what): do not configure it again."""

    def __init__(self, message: str, finding: Finding):
        super().__init__(message)
        self.finding = finding


def _wrong_device(name: str, finding: Finding, baud: int, asked: bool = True) -> WrongDeviceError | None:
    """The error for what was heard on a GX3 port, or None if it may still be a GX3 (or silence).

    asked : queries were sent before (False: the port was only listened to)."""
    if finding.device is not None and finding.device != "gx3":
        sent = "nothing more is sent to it" if asked else "nothing was sent to it"
        return WrongDeviceError(f"{name}: {finding.describe()} is on this port, not a GX3 "
                                f"(it is the {DEVICE_NAMES[finding.device]}'s output); {sent}", finding)
    if finding.garbage:
        return WrongDeviceError(f"{name}: no reply, and {finding.describe()} at {baud} baud — the wrong baud?",
                                finding)
    return None


class _DeviceIO:
    """Send commands and wait for the matching reply, logging every byte read."""

    SEEN_MAX = 1 << 16

    def __init__(self, link, log_read, replies: deque, use_protocol, name: str):
        self.link, self.replies, self.name = link, replies, name
        self._log_read = log_read
        self._use_protocol = use_protocol
        self.protocol = "gx3"
        self.seen = bytearray()  # what the port sent during the session (the first 64 KiB)

    def log_read(self, data: bytes) -> None:
        if len(self.seen) < self.SEEN_MAX:
            self.seen += data[:self.SEEN_MAX - len(self.seen)]
        self._log_read(data)

    def listen(self, seconds: float) -> Finding:
        """Read (and log) without sending anything, for ``seconds`` or until the bytes are recognised."""
        end = time.monotonic() + seconds
        heard = identify(b"")
        while time.monotonic() < end:
            data = self.link.read()
            self.log_read(data)
            if data:
                heard = identify(bytes(self.seen))
                if heard.protocol is not None:
                    break
        return heard

    def use(self, protocol: str) -> None:
        """Parse ``protocol`` from now on, in the stream and in the replies' own framing."""
        self.protocol = protocol
        self._use_protocol(protocol)

    def send(self, data: bytes) -> None:
        self.link.write(data)

    def drain(self, seconds: float) -> None:
        """Read (and log) for at least ``seconds`` and until a read finds the line quiet, at most 3 × ``seconds``.

        A stream being stopped finishes the frame in flight, which at a low baud outlasts a fixed wait.
        """
        start = time.monotonic()
        while True:
            data = self.link.read()
            self.log_read(data)
            elapsed = time.monotonic() - start
            if elapsed >= 3.0 * seconds or (elapsed >= seconds and not data):
                break
        self.replies.clear()

    def ask(self, data: bytes, reply_type: str, what: str, match=lambda m: True,
            attempts: int = ATTEMPTS) -> Message:
        for _ in range(attempts):
            self.replies.clear()
            own = _FRAMERS[self.protocol]()  # frames only what came after the command (module docstring)
            self.send(data)
            end = time.monotonic() + REPLY_TIMEOUT_S
            while True:
                final = time.monotonic() >= end
                if final:
                    frames = own.flush()
                else:
                    got = self.link.read()
                    self.log_read(got)
                    frames = own.feed(got) if got else []
                candidates = [*self.replies, *(frame.message for frame in frames)]
                self.replies.clear()
                for message in candidates:
                    if message.type == reply_type and match(message):
                        return message
                if final:
                    break
        raise DeviceError(f"{self.name}: no reply to {what} after {attempts} attempts "
                          "(wrong baud, wrong device, or the device is not powered?)")

    def try_ask(self, data: bytes, reply_type: str, what: str) -> Message | None:
        try:
            return self.ask(data, reply_type, what, attempts=1)
        except DeviceError:
            return None


def configure_gx3(link, log_read, replies: deque, use_protocol, *, name: str, protocol: str,
                  rate_hz: float, data_command: int) -> dict:
    """Configure the GX3 on ``link``; returns what it learned (protocol, ID, firmware, rate).

    ``protocol`` is ``gx3``, ``mip`` or ``auto`` (try single-byte first: a MIP device ignores
    its bytes, while MIP bytes are no single-byte command that changes anything).
    ``use_protocol(name)`` makes the stream parse that protocol from now on.
    """
    io = _DeviceIO(link, log_read, replies, use_protocol, name)
    heard = io.listen(LISTEN_S)
    baud = getattr(link, "baud", 0)
    if heard.device is not None and heard.device != "gx3":
        raise _wrong_device(name, heard, baud, asked=False)
    try:
        return _configure_at(io, protocol, rate_hz, data_command)
    except DeviceError as exc:
        seen = identify(bytes(io.seen))
        if seen.device is not None:  # a GX3 that failed a query, or another device: no speed to look for
            raise (_wrong_device(name, seen, baud) or exc) from None
        found = _hunt_baud(io, protocol, baud) if hasattr(link, "set_baud") else None
        if found is None:
            raise (_wrong_device(name, seen, baud) or exc) from None
    info = _configure_at(io, protocol, rate_hz, data_command)
    return {**info, "baud_found": found, "baud_configured": baud}


def _configure_at(io: _DeviceIO, protocol: str, rate_hz: float, data_command: int) -> dict:
    if protocol in ("gx3", "auto"):
        io.use("gx3")
        io.send(gx3_codec.stop())
        io.send(gx3_codec.stop())
        io.drain(STOP_DRAIN_S)
        if protocol == "gx3" or io.try_ask(gx3_codec.firmware(), "firmware_version", "firmware query"):
            return _configure_single_byte(io, rate_hz, data_command)
    io.use("mip")
    return _configure_mip(io, rate_hz)


def _hunt_baud(io: _DeviceIO, protocol: str, configured: int) -> int | None:
    """No answer and nothing recognisable at ``configured`` baud: ask at the GX3's other usual speeds.

    At each, a single-byte firmware query (after a stop) and a MIP ping; the first speed that
    answers stays set on the link (and for its reconnections). None if none answers (the speed
    configured is put back).
    """
    for baud in DEVICE_BAUDS["gx3"]:
        if baud == configured:
            continue
        io.link.set_baud(baud)
        if protocol in ("gx3", "auto"):
            io.use("gx3")
            io.send(gx3_codec.stop())
            io.drain(STOP_DRAIN_S)
            if io.try_ask(gx3_codec.firmware(), "firmware_version", "firmware query"):
                return baud
        if protocol in ("mip", "auto"):
            io.use("mip")
            if io.try_ask(_mip("ping"), "ack", "ping"):
                return baud
    io.link.set_baud(configured)
    return None


def _configure_single_byte(io: _DeviceIO, rate_hz: float, data_command: int) -> dict:
    ids = {}
    for selector in range(4):
        reply = io.ask(gx3_codec.device_id(selector), "device_id", f"device ID query {selector}",
                       match=lambda m, s=selector: m.raw["selector"] == s)
        ids[reply.kind] = reply.text
    firmware = io.ask(gx3_codec.firmware(), "firmware_version", "firmware query").firmware
    decimation = max(1, round(1000.0 / rate_hz))
    settings = io.ask(gx3_codec.sampling_settings(1, decimation=decimation), "sampling_settings",
                      "sampling settings")
    if settings.raw["decimation"] != decimation:
        raise DeviceError(f"{io.name}: asked for decimation {decimation}, device answered "
                          f"{settings.raw['decimation']}")
    io.ask(gx3_codec.set_continuous(data_command), "continuous_mode", "continuous mode",
           match=lambda m: m.raw["data_command"] == data_command)
    return {"protocol": "gx3", "firmware": firmware, **{f"id_{k}": v for k, v in ids.items()},
            "rate_hz": settings.rate_hz, "data_command": f"0x{data_command:02X}"}


def _mip(type: str, **fields) -> bytes:
    return mip_codec.encode(mip_codec.build(type, **fields))


def _acks(command: int):
    """Matcher of the ACK/NACK that echoes MIP ``command``."""
    return lambda m: m.command == command


def _configure_mip(io: _DeviceIO, rate_hz: float) -> dict:
    ack = _acks
    io.ask(_mip("idle"), "ack", "idle", match=ack(0x02))
    io.drain(0.05)
    info = io.ask(_mip("get_device_info"), "device_info", "device info")
    base = io.ask(_mip("get_imu_base_rate"), "imu_base_rate", "IMU base rate").imu_base_rate_hz
    decimation = max(1, round(base / rate_hz))
    fmt = tuple((d, decimation) for d in MIP_FIELDS)
    reply = io.ask(_mip("imu_message_format", function=1, descriptors=fmt), "ack", "IMU message format",
                   match=ack(0x08))
    if reply.error_code:
        raise DeviceError(f"{io.name}: device refused the IMU message format (error {reply.error_code})")
    io.ask(_mip("stream_enable", function=1, device=1, enable=1), "ack", "stream enable", match=ack(0x11))
    io.ask(_mip("resume"), "ack", "resume", match=ack(0x06))
    return {"protocol": "mip", "firmware": info.firmware_version, "id_model": info.model_name.strip(),
            "id_serial": info.serial_number.strip(), "rate_hz": base / decimation}
