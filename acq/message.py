"""Decoded messages and framer statistics shared by every protocol.

A framer turns bytes into :class:`Frame` objects: the exact bytes of one frame as they sat in
the stream, plus the decoded :class:`Message`. Messages are immutable; their ``fields`` are
SI values in polecal frames (DESIGN.md §3) under documented names, and ``raw`` keeps the
values as the device sent them (vendor units and signs). A framer's hot path may build them as
a :func:`message_class` (fewer objects per message, the same Message to its readers).
"""

from __future__ import annotations

import builtins
from collections import Counter
from dataclasses import dataclass, field
from functools import cache
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np

__all__ = ["Frame", "FramerStats", "Message", "jsonable", "message_class"]


class Message:
    """One decoded frame: ``protocol`` (gx3, mip, nmea, stdbin, …), ``type`` and fields.

    Fields are read as attributes (``msg.gyro_radps``) or with :meth:`to_dict`. Equality
    compares protocol, type, fields and raw values.
    """

    __slots__ = ("protocol", "type", "fields", "raw")

    def __init__(self, protocol: str, type: str, fields: dict[str, Any], raw: dict[str, Any] | None = None):
        object.__setattr__(self, "protocol", protocol)
        object.__setattr__(self, "type", type)
        object.__setattr__(self, "fields", MappingProxyType(dict(fields)))
        object.__setattr__(self, "raw", MappingProxyType(dict(raw or {})))

    def __setattr__(self, name, value):
        raise AttributeError(f"{type(self).__name__} is immutable")

    def __getattr__(self, name: str):
        try:
            return object.__getattribute__(self, "fields")[name]
        except KeyError:
            raise AttributeError(f"{self.protocol} {self.type} message has no field {name!r}") from None

    def __eq__(self, other) -> bool:
        if not isinstance(other, Message):
            return NotImplemented
        return (self.protocol, self.type) == (other.protocol, other.type) and _equal(
            dict(self.fields), dict(other.fields)) and _equal(dict(self.raw), dict(other.raw))

    __hash__ = None  # fields may hold arrays

    def __repr__(self) -> str:
        body = ", ".join(f"{k}={_short(v)}" for k, v in self.fields.items())
        return f"<{self.protocol} {self.type} {body}>"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: ``type`` (``protocol.type``), the SI fields, then ``raw``."""
        out = {"type": f"{self.protocol}.{self.type}"}
        out.update(jsonable(dict(self.fields)))
        if self.raw:
            out["raw"] = jsonable(dict(self.raw))
        return out


_get_fields, _get_raw, _set_raw = Message.fields.__get__, Message.raw.__get__, Message.raw.__set__


class _Compact(Message):
    """A Message that keeps its fields as a plain dict (handed out as a fresh read-only view on
    each read of ``fields``) and its raw values as a tuple (``raw_values``, in the order of the
    class's ``raw_names``; the ``raw`` view is made on the first read, then kept). A decoder fills
    the ``fields`` slot with a dict it hands over and ``raw_values``: per message a tuple instead of
    a dict and two views, and only the message and its frame for the cyclic collector to visit."""

    __slots__ = ("raw_values",)
    raw_names: tuple[str, ...] = ()

    @property
    def fields(self) -> MappingProxyType:
        return MappingProxyType(_get_fields(self))

    @property
    def raw(self) -> MappingProxyType:
        try:
            return _get_raw(self)
        except AttributeError:  # first read
            raw = MappingProxyType(dict(zip(self.raw_names, self.raw_values, strict=True)))
            _set_raw(self, raw)
            return raw


@cache
def message_class(protocol: str, type: str, raw_names: tuple[str, ...]) -> type[Message]:
    """The :class:`Message` subclass of one ``protocol`` and ``type``, for a framer's hot path.

    Its ``protocol`` and ``type`` are class attributes. A decoder makes an instance with
    ``object.__new__`` and fills two slots: ``Message.fields.__set__`` with a fresh dict it hands
    over (shown only through read-only views) and ``raw_values`` with the tuple of raw values in
    ``raw_names`` order. Its instances are Messages in every other way: same attributes, equality,
    repr and ``to_dict``.
    """
    return builtins.type("Message", (_Compact,), {
        "__slots__": (), "__module__": __name__, "__qualname__": f"message_class({protocol!r}, {type!r})",
        "__doc__": f"A {protocol} {type} :class:`Message`.", "protocol": protocol, "type": type,
        "raw_names": tuple(raw_names)})


class Frame(NamedTuple):
    """A frame as found in the stream: its exact bytes, its message, its stream offset."""

    raw: bytes
    message: Message
    offset: int


@dataclass
class FramerStats:
    """What a framer has seen: every input byte is in a frame or counted as skipped."""

    bytes_in: int = 0
    skipped_bytes: int = 0
    bad_checksums: int = 0
    frames: Counter = field(default_factory=Counter)

    @property
    def frame_count(self) -> int:
        return sum(self.frames.values())

    def as_dict(self) -> dict[str, Any]:
        return {"bytes_in": self.bytes_in, "skipped_bytes": self.skipped_bytes,
                "bad_checksums": self.bad_checksums, "frames": dict(self.frames)}


class BufferedFramer:
    """What a framer that holds back the start of an incomplete frame shares: ``stats``, the buffer
    and its stream offset, :meth:`feed` and :meth:`flush` around the subclass's ``_process(final)``
    (→ frames), which hands the bytes it has decided to :meth:`_consume`.

    The buffer is replaced, never resized in place: a thread that holds a decoder's frame (Dask's
    statistical profiler does) keeps numpy views of the old buffer alive, and resizing a viewed
    bytearray raises ``BufferError`` (tests/acq/test_framer_buffers.py).
    """

    def __init__(self):
        self.stats = FramerStats()
        self._buf = bytearray()
        self._base = 0  # stream offset of self._buf[0]

    @property
    def buffered(self) -> int:
        """Bytes held back: the start of a frame that is not complete yet."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Add bytes; return the frames completed by them, in stream order."""
        self.stats.bytes_in += len(data)
        self._buf = self._buf + data
        return self._process(final=False)

    def flush(self) -> list[Frame]:
        """End of stream: return the frames still findable in the buffer and skip the rest."""
        return self._process(final=True)

    def _consume(self, pos: int) -> None:
        """Drop the first ``pos`` buffered bytes (framed or skipped)."""
        self._buf = self._buf[pos:]
        self._base += pos

    def _process(self, final: bool) -> list[Frame]:
        raise NotImplementedError


def _equal(a, b) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (np.ndarray, list, tuple)) or isinstance(b, (np.ndarray, list, tuple)):
        try:
            return bool(np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True))
        except TypeError:
            return bool(np.array_equal(np.asarray(a, dtype=object), np.asarray(b, dtype=object)))
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    return a == b


def _short(value) -> str:
    if isinstance(value, np.ndarray):
        return np.array2string(value, precision=6, separator=",")
    return repr(value)


def jsonable(value):
    """Convert numpy values, tuples and bytes inside ``value`` to JSON types."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "iub" or value.dtype.kind == "f" and np.isfinite(value).all():
            return value.tolist()  # plain numbers already: no walk needed
        return jsonable(value.tolist())
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, (bytes, bytearray)):
        return bytes(value).hex()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value
