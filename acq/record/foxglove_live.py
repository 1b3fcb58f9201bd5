"""A live view in Foxglove or Lichtblick: the JSON channels of a log being written, served over the
Foxglove WebSocket protocol (subprotocol ``foxglove.websocket.v1``) by the ``foxglove-sdk`` server.

:class:`LiveServer` is a mirror of an :class:`acq.log.writer.LogWriter`
(:meth:`~acq.log.writer.LogWriter.set_mirror`): every JSON message the log gets — decoded samples
(``/gx3/imu``, ``/phins/nav``, ``/adv/velocity``, …), clock models, device events and their
``foxglove.Log``, the configuration, and live fusion (``/fusion/motion``, ``/tf``) where the deck
runs it — is published on a channel of the same topic and schema, with the same bytes and log
time, so the live view and the log cannot differ. Raw channels are not served (Foxglove cannot
show bytes). The channels of the devices being logged are advertised up front (:meth:`LiveServer.advertise`,
:func:`device_topics`) — foxglove-sdk 0.30 can refuse a client's subscription to a channel
advertised while that client is connected ("Unknown channel ID", a race in the SDK), so the
contract topics exist before a client comes; any other channel is advertised with its first
message. A client that subscribes gets the messages from then on (the server keeps no history).
Publishing only queues the message for the server's own threads: the logger never waits for a
client.

Loopback by default (``127.0.0.1``): give a host (``0.0.0.0`` for every interface) to serve a
network, which anyone on it can then watch.
"""

from __future__ import annotations

import threading

from acq.errors import PolecalError
from acq.log.schemas import schema_bytes

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "LiveServer", "device_topics", "parse_address"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765  # Foxglove's default for a WebSocket connection


_TF = ("tf", "foxglove.FrameTransforms")
_KIND_TOPICS = {
    "gx3": (("imu", "polecal.gx3.Imu"), _TF),
    "phins": (("nav", "polecal.phins.Nav"), _TF),
    "adv": (("velocity", "polecal.nortek.Velocity"), ("system", "polecal.nortek.System"),
            ("imu", "polecal.nortek.Imu"), ("config", "polecal.nortek.Config"), _TF),
}
_EVERY_DEVICE = (("clock", "polecal.ClockModel"), ("events", "polecal.DeviceEvent"), ("log", "foxglove.Log"))


def device_topics(devices, *, fusion: bool = False) -> list[tuple[str, str]]:
    """``(topic, schema name)`` of the JSON channels a log of ``devices`` ((kind, name) pairs: gx3,
    phins, adv) has — its samples, clock, events and their log — plus the configuration and host
    clock, and with ``fusion`` the live fusion's (/fusion/motion, /tf)."""
    out = [("/polecal/config", "polecal.Config"), ("/polecal/host_clock", "polecal.HostClock")]
    for kind, name in devices:
        out += [(f"/{name}/{suffix}", schema) for suffix, schema in _KIND_TOPICS.get(kind, ()) + _EVERY_DEVICE]
    if fusion:
        out += [("/fusion/motion", "polecal.fusion.Motion"), ("/tf", "foxglove.FrameTransforms")]
    return out


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` → (host, port); the host is loopback when not given, port 0 picks a free one."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]") if sep else DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"--foxglove {text!r}: expected [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765") from None
    if not 0 <= number <= 65535:
        raise ValueError(f"--foxglove {text!r}: port {number} is outside 0–65535")
    return host or DEFAULT_HOST, number


class LiveServer:
    """A Foxglove WebSocket server publishing what a log writer logs (module docstring).

    host, port : where to listen (port 0: a free one, see :attr:`port`). name : the server name
    clients show.
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *, name: str = "polecal"):
        import foxglove

        self._foxglove = foxglove
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context)
        except Exception as exc:  # the SDK raises its own error for a busy or forbidden address
            raise PolecalError(f"cannot serve the Foxglove live view on {host}:{port}: {exc}") from None
        self.host = host
        self._channels: dict[str, object] = {}
        self._lock = threading.Lock()

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return self._server.port

    @property
    def url(self) -> str:
        """``ws://host:port``, what to open in Foxglove (Open connection → Foxglove WebSocket)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def advertise(self, topics) -> None:
        """Advertise channels ``(topic, schema name)`` now, before their first message (module docstring)."""
        for topic, schema_name in topics:
            self._channel(topic, schema_name)

    def __call__(self, topic: str, schema_name: str, data: bytes, log_time_ns: int) -> None:
        """Publish one JSON message (the :meth:`acq.log.writer.LogWriter.set_mirror` signature)."""
        channel = self._channels.get(topic) or self._channel(topic, schema_name)
        channel.log(data, log_time=log_time_ns)

    def _channel(self, topic: str, schema_name: str):
        with self._lock:
            channel = self._channels.get(topic)
            if channel is None:
                schema = self._foxglove.Schema(name=schema_name, encoding="jsonschema", data=schema_bytes(schema_name))
                channel = self._foxglove.Channel(topic, schema=schema, message_encoding="json", context=self._context)
                self._channels[topic] = channel
            return channel

    def close(self) -> None:
        """Stop serving (clients are disconnected)."""
        for channel in list(self._channels.values()):
            channel.close()
        self._server.stop()

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
