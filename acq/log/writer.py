"""MCAP log writer: raw device bytes plus decoded JSON channels (DESIGN.md §7).

Topics (the log contract):

- ``/<device>/raw`` (``gx3``, ``phins``, ``adv``): one message per serial read, holding the
  bytes exactly as the read returned them; ``log_time`` = host receive time (ns since the
  Unix epoch). Schemaless (schema id 0), message encoding ``application/octet-stream``: MCAP
  tools read it, Foxglove lists it but cannot plot it. An empty read carries no bytes and is
  not logged. Every offline command re-derives everything else from these channels alone.
- decoded channels (``/gx3/imu``, ``/phins/nav``, ``/adv/velocity``, ``/fusion/motion``, …),
  ``/<device>/clock``, ``/<device>/events`` and ``/polecal/config``: JSON (message encoding
  ``json``) with the JSON Schema of :mod:`acq.log.schemas` (schema encoding ``jsonschema``);
  ``log_time`` = disciplined sample time (ns since the Unix epoch). A value that is not a
  number (NaN, ±inf, None) is left out: its key is missing from that message (JSON has no NaN,
  and a Foxglove schema has one type per field), a vector or matrix with such a component too.
- ``/<device>/log`` beside each ``/<device>/events``: the same event as a ``foxglove.Log``
  (:func:`acq.log.schemas.foxglove_log`), so Foxglove's and Lichtblick's Log panel lists it;
  ``/<device>/tf`` beside ``/<device>/nav`` and ``/<device>/imu``: the PHINS attitude and the
  GX3's own AHRS orientation as ``foxglove.FrameTransforms`` at 10 Hz, for the 3D panel
  (:mod:`acq.log.attitude_frames`).

Each message's ``sequence`` counts the messages of its topic (from 0, across split parts).

Durability: zstd chunks (level :data:`ZSTD_LEVEL`) with every index — chunk, message (per channel, per chunk: 9–14 % of
the file, what the TypeScript reader of Foxglove and Lichtblick, ``@mcap/core``, needs to
read a chunk at all), attachment, metadata — and a full summary; profile ``polecal``.
The directory is fsync'ed when a part is created (unless ``fsync=False``), so the new file's
name survives a power loss as its data does. The open chunk is written out
(and fsync'ed unless ``fsync=False``) at least every ``flush_interval_s`` — on every write,
and from :meth:`LogWriter.maybe_flush`, which the logger calls from a timer so that an idle
stream still flushes. A kill or power loss therefore costs at most the last interval:
``polecal recover`` (:mod:`acq.log.recover`) rewrites the cut file into a valid one.

Bytes reach the file only at a flush, and only whole chunks: if a write fails (disk full,
I/O error) the file is truncated back to the end of the last good flush, closed with a
DataEnd and Footer without summary (still a valid MCAP), and :class:`acq.errors.LogFileError`
names the file and the OS error. Later writes raise the same error; :meth:`LogWriter.close`
does not.

Split: with ``split_bytes`` or ``split_seconds`` the log rolls, at the first flush after the
part reaches the size (so it may pass it by one flush interval of data) or age, to
``<stem>-0001.mcap``, ``<stem>-0002.mcap``, …; the configuration last written is written
again at the start of each part.
"""

from __future__ import annotations

import io
import json
import operator
import os
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import mcap.writer
import numpy as np
import orjson
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import DataEnd, Footer
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer

from acq.atomic_file import fsync_dir
from acq.errors import LogFileError
from acq.log.attitude_frames import AttitudeFrames
from acq.log.foxglove_messages import foxglove_log
from acq.log.mcap_batch import add_messages
from acq.log.schemas import SCHEMAS, schema_bytes, schema_name_for_topic

__all__ = ["LogStats", "LogWriter", "MAGIC", "PROFILE", "RAW_ENCODING", "new_mcap_writer",
           "part_path"]

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "polecal"
RAW_ENCODING = "application/octet-stream"
CHUNK_SIZE = 1 << 20  # bytes of uncompressed records before a chunk closes on its own

try:
    _LIBRARY = f"polecal/{version('polecal')} {LIBRARY_IDENTIFIER}"
except PackageNotFoundError:  # pragma: no cover - running from a bare checkout
    _LIBRARY = f"polecal {LIBRARY_IDENTIFIER}"

_DEVICE = re.compile(r"^[a-z][a-z0-9_]*$")
_TOPIC = re.compile(r"^(/[A-Za-z0-9_]+)+$")
_U64 = 1 << 64
_RAW_METADATA = {"content": "serial bytes exactly as read",
                 "log_time": "host receive time, ns since the Unix epoch"}
_JSON_METADATA = {"log_time": "disciplined sample time, ns since the Unix epoch"}


ZSTD_LEVEL = 1
"""zstd level of the chunks. On a fused log's JSON, level 1 compresses twice as fast as the
``zstandard.compress`` default (3) that the mcap Writer calls, and 10 % smaller (225 MB of an hour's
chunks: 0.69 s and 55.7 MB against 1.41 s and 61.8 MB); any level reads back the same."""


class _ChunkCompressor:
    """What :mod:`mcap.writer` calls as its ``zstandard`` module to compress a chunk: ``compress`` at
    :data:`ZSTD_LEVEL`, a compressor per chunk (one is not safe to share between threads)."""

    @staticmethod
    def compress(data: bytes) -> bytes:
        return zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(data)


def new_mcap_writer(stream) -> Writer:
    """An mcap Writer with polecal's options over ``stream``: zstd chunks at :data:`ZSTD_LEVEL`,
    every index (chunk, message, attachment, metadata) and a summary with statistics, schemas and
    channels.

    The Writer takes no level: it calls its module's ``zstandard.compress`` (mcap 1.x), which is
    pointed at :class:`_ChunkCompressor` here — for every mcap Writer of the process, which only
    makes their chunks compress faster; a release without that name is left alone (level 3)."""
    if getattr(mcap.writer, "zstandard", None) is zstandard:
        mcap.writer.zstandard = _ChunkCompressor
    return Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD, index_types=IndexType.ALL,
                  repeat_channels=True, repeat_schemas=True, use_statistics=True, use_summary_offsets=True)


def part_path(path: str | os.PathLike, index: int) -> Path:
    """Path of split part ``index``: the log itself for 0, then ``<stem>-0001<suffix>``, …"""
    path = Path(path)
    return path if index == 0 else path.with_name(f"{path.stem}-{index:04d}{path.suffix}")


def _open_output(path: Path, overwrite: bool) -> io.FileIO:
    """Open the file a part is written to (unbuffered: the sink writes whole flushes)."""
    return open(path, "wb" if overwrite else "xb", buffering=0)


class _Sink:
    """The stream the mcap Writer writes into; bytes reach the file only at :meth:`commit`.

    The Writer hands over whole records, so at every commit the file ends on a record boundary;
    a failed commit truncates the file back to the previous one.
    """

    def __init__(self, path: Path, file: io.FileIO, fsync: bool):
        self.path = path
        self._file = file
        self._fsync = fsync
        self._pending = bytearray()
        self.committed = 0  # bytes on disk, ending on a record boundary

    def write(self, data) -> int:
        self._pending += data
        return len(data)

    def tell(self) -> int:
        return self.committed + len(self._pending)

    def flush(self) -> None:
        """Called by ``Writer.flush()`` once it has written the open chunk."""
        self.commit()

    def commit(self) -> None:
        if not self._pending:
            return
        data = memoryview(bytes(self._pending))
        self._pending.clear()
        done = 0
        try:
            while done < len(data):
                done += self._file.write(data[done:])
            if self._fsync:
                os.fsync(self._file.fileno())
        except OSError:
            self.rollback()
            raise
        self.committed += done

    def rollback(self) -> None:
        """Drop what is not committed, on disk too (best effort: the disk may be failing)."""
        self._pending.clear()
        try:
            self._file.truncate(self.committed)
            self._file.seek(self.committed)
        except OSError:
            pass

    def end_without_summary(self) -> bool:
        """After a failure: close the data section with DataEnd, Footer (no summary), magic."""
        builder = RecordBuilder()
        DataEnd(data_section_crc=0).write(builder)
        Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(builder)
        self._pending += builder.end() + MAGIC
        try:
            self.commit()
        except OSError:
            return False
        return True

    def close(self) -> None:
        try:
            self._file.close()
        except OSError:
            pass


class _Part:
    """One file of the log: its sink, its mcap Writer and the ids registered in it."""

    def __init__(self, path: Path, index: int, overwrite: bool, fsync: bool, opened_at: float):
        try:
            file = _open_output(path, overwrite)
        except FileExistsError:
            raise LogFileError(f"log file {path} already exists (not overwriting a log)") from None
        except OSError as exc:
            raise LogFileError(f"cannot create log file {path}: {exc.strerror or exc}") from None
        self.path = path
        self.index = index
        self.opened_at = opened_at
        self.sink = _Sink(path, file, fsync)
        self.writer = new_mcap_writer(self.sink)
        self.channels: dict[str, int] = {}
        self.schemas: dict[str, int] = {}
        try:
            self.writer.start(profile=PROFILE, library=_LIBRARY)
            self.sink.commit()
            if fsync:
                fsync_dir(path.parent)  # the new part's entry survives a power loss
        except OSError as exc:
            self.sink.close()
            path.unlink(missing_ok=True)
            raise LogFileError(f"cannot write log file {path}: {exc.strerror or exc}") from None

    def channel(self, topic: str, encoding: str, schema_name: str | None, metadata: dict[str, str]) -> int:
        channel_id = self.channels.get(topic)
        if channel_id is None:
            schema_id = 0
            if schema_name is not None:
                schema_id = self.schemas.get(schema_name, 0)
                if not schema_id:
                    schema_id = self.writer.register_schema(schema_name, SchemaEncoding.JSONSchema,
                                                            schema_bytes(schema_name))
                    self.schemas[schema_name] = schema_id
            channel_id = self.writer.register_channel(topic, encoding, schema_id, metadata)
            self.channels[topic] = channel_id
        return channel_id


@dataclass(frozen=True)
class LogStats:
    """Counts so far: messages accepted, messages and bytes on disk (at the last flush), parts."""

    messages_written: int
    messages_flushed: int
    bytes_flushed: int
    parts: int


class LogWriter:
    """Thread-safe writer of one polecal log (one file, or parts when split).

    Parameters
    ----------
    path : the log file (first part); refused if it exists unless ``overwrite``.
    split_bytes, split_seconds : roll to a new part after this many bytes / seconds (None: never).
    flush_interval_s : longest time (s, by ``clock``) between flushes.
    fsync : fsync each flush, so that power loss too costs at most one interval.
    clock : monotonic clock (s) that drives flushes and ``split_seconds``.
    now_ns : wall clock (ns since the Unix epoch) stamping events and config given no time.
    """

    def __init__(self, path: str | os.PathLike, *, split_bytes: int | None = None,
                 split_seconds: float | None = None, flush_interval_s: float = 1.0, fsync: bool = True,
                 overwrite: bool = False, clock: Callable[[], float] = time.monotonic,
                 now_ns: Callable[[], int] = time.time_ns):
        if split_bytes is not None and split_bytes <= 0:
            raise ValueError(f"split_bytes must be > 0, got {split_bytes}")
        if split_seconds is not None and split_seconds <= 0:
            raise ValueError(f"split_seconds must be > 0, got {split_seconds}")
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        self._base = Path(path)
        self._split_bytes = split_bytes
        self._split_seconds = split_seconds
        self._flush_interval = flush_interval_s
        self._fsync = fsync
        self._overwrite = overwrite
        self._clock = clock
        self._now_ns = now_ns
        self._lock = threading.Lock()
        self._sequence: dict[str, int] = {}
        self._raw_topics: dict[str, str] = {}
        self._config: bytes | None = None
        self._written = 0
        self._flushed = 0
        self._bytes_flushed = 0  # of the closed parts
        self._paths: list[Path] = []
        self._error: LogFileError | None = None
        self._mirror: Callable[[str, str, bytes, int], None] | None = None
        self._attitudes = AttitudeFrames()
        self._closed = False
        self._last_flush = clock()
        self._part: _Part | None = self._open_part(0)

    # -- public API -------------------------------------------------------------------------

    def write_raw(self, device: str, data: bytes, host_time_ns: int) -> None:
        """Log one read of ``device``: ``data`` exactly as read, at host receive time (ns, Unix epoch)."""
        if not data:
            return
        topic = self._raw_topics.get(device)
        if topic is None:
            topic = self._raw_topics.setdefault(device, f"/{_check_device(device)}/raw")
        with self._lock:
            part = self._writable()
            channel_id = part.channels.get(topic) or part.channel(topic, RAW_ENCODING, None,
                                                                  {"device": device, **_RAW_METADATA})
            self._add(part, topic, channel_id, _time(host_time_ns), data)

    def write_json(self, topic: str, obj: dict[str, Any], log_time_ns: int,
                   schema_name: str | None = None) -> None:
        """Log ``obj`` as JSON on ``topic`` at ``log_time_ns`` (disciplined sample time, ns, Unix epoch).

        ``schema_name`` is a key of :data:`acq.log.schemas.SCHEMAS`; by default the topic's own. A
        PHINS or GX3 attitude also goes on ``/<device>/tf`` (:mod:`acq.log.attitude_frames`).
        """
        self._write_json(topic, _json_bytes(obj), log_time_ns, schema_name)
        frame = self._attitudes(topic, obj, log_time_ns)
        if frame is not None:
            self._write_json(frame[0], _json_bytes(frame[1]), log_time_ns, "foxglove.FrameTransforms")

    def write_encoded(self, topic: str, data: bytes, log_time_ns: int, schema_name: str | None = None) -> None:
        """Log ``data``, one JSON object already encoded (UTF-8, no NaN / ±inf: ``null``), as
        :meth:`write_json` would log it — for writers that format many rows at once."""
        self._write_json(topic, data, log_time_ns, schema_name)

    def write_encoded_many(self, topic: str, payloads: list[bytes], log_times_ns: list[int],
                           schema_name: str | None = None) -> None:
        """:meth:`write_encoded` of each of ``payloads`` at the matching ``log_times_ns`` (ns), in
        one call: the schema and channel are looked up and the lock taken once for the batch, the
        records written at once (:func:`acq.log.mcap_batch.add_messages`; the flush interval is checked
        after it)."""
        if len(payloads) != len(log_times_ns):
            raise ValueError(f"{len(payloads)} payloads for {len(log_times_ns)} log times on {topic}")
        if not payloads:
            return
        schema_name = _schema_for(topic, schema_name)
        times = list(map(operator.index, log_times_ns))  # ints and numpy integers; floats would lose nanoseconds
        if min(times) < 0 or max(times) >= _U64:
            bad = next(t for t in times if not 0 <= t < _U64)
            raise ValueError(f"log time {bad} ns is outside 0 … 2**64 − 1")
        with self._lock:
            part = self._writable()
            channel_id = self._json_channel(part, topic, schema_name)
            sequence = self._sequence.get(topic, 0)
            add_messages(part.writer, channel_id, times, payloads, sequence)
            if self._mirror is not None:
                for log_time, data in zip(times, payloads, strict=True):
                    self._mirror(topic, schema_name, data, log_time)
            self._sequence[topic] = sequence + len(times)
            self._written += len(times)
            now = self._clock()
            if now - self._last_flush >= self._flush_interval:
                self._flush_part(now, part)

    def write_event(self, device: str, kind: str, *, log_time_ns: int | None = None, **details: Any) -> None:
        """Log a device event (connect, disconnect, reset, configuration, checksum_errors, …) on
        ``/<device>/events``, and the same event as a ``foxglove.Log`` on ``/<device>/log``."""
        obj = {"device": _check_device(device), "kind": kind, **details}
        t_ns = self._now_ns() if log_time_ns is None else log_time_ns
        topic = f"/{device}/events"
        sequence = self._sequence.get(topic, 0)
        self.write_json(topic, obj, t_ns)
        self.write_json(f"/{device}/log", foxglove_log(obj, t_ns, topic, sequence), t_ns)

    def set_mirror(self, mirror: Callable[[str, str, bytes, int], None] | None) -> None:
        """Hand every JSON message logged from now on also to ``mirror(topic, schema_name, data,
        log_time_ns)`` (e.g. :class:`acq.record.foxglove_live.LiveServer`), with the bytes written to the
        file; the configuration in force is handed over at once. It is called with the writer's
        lock held and must return quickly; None detaches it."""
        with self._lock:
            self._mirror = mirror
            if mirror is not None and self._config is not None:
                mirror("/polecal/config", "polecal.Config", self._config, self._now_ns())

    def write_clock(self, device: str, model: dict[str, Any], log_time_ns: int) -> None:
        """Log a clock-model update of ``device`` (t0_s, skew, …; :data:`acq.log.schemas.SCHEMAS`)."""
        self.write_json(f"/{_check_device(device)}/clock", {"device": device, **model}, log_time_ns)

    def write_config(self, config: dict[str, Any], log_time_ns: int | None = None) -> None:
        """Log the geometry and calibration in force on ``/polecal/config``; repeated in each part.
        Nested lists (e.g. ``lever_arm_tolerance_m``) are written flat, row-major, as numpy
        arrays of two or more dimensions are in every message."""
        if not isinstance(config, dict):
            raise TypeError(f"a configuration must be a dict, got {type(config).__name__}")
        payload = _PLAIN_ENCODER.encode(_clean(_flat_lists(config))).encode()
        with self._lock:
            self._config = payload
        self._write_json("/polecal/config", payload, self._now_ns() if log_time_ns is None else log_time_ns)

    def maybe_flush(self) -> bool:
        """Flush if ``flush_interval_s`` has passed since the last flush; True if it flushed."""
        with self._lock:
            if self._part is None:
                return False
            now = self._clock()
            if now - self._last_flush < self._flush_interval:
                return False
            self._flush_part(now)
            return True

    def flush(self) -> None:
        """Write the open chunk to disk now."""
        with self._lock:
            self._flush_part(self._clock(), self._writable())

    def close(self) -> None:
        """Finish the log (summary, footer). Idempotent; silent after an earlier write error."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._part is not None:
                self._finish_part()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    @property
    def path(self) -> Path:
        """The current part's path (the log's path until it splits)."""
        return self._paths[-1]

    @property
    def paths(self) -> list[Path]:
        """Every part written so far, in order."""
        return list(self._paths)

    @property
    def error(self) -> LogFileError | None:
        """The write error that stopped the log, if any."""
        return self._error

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run: the log is final."""
        return self._closed

    @property
    def stats(self) -> LogStats:
        with self._lock:
            current = self._part.sink.committed if self._part is not None else 0
            return LogStats(self._written, self._flushed, self._bytes_flushed + current, len(self._paths))

    # -- internals (called with the lock held) ----------------------------------------------

    def _writable(self) -> _Part:
        if self._part is None:
            if self._error is not None:
                raise LogFileError(f"log {self.path} stopped after an earlier error: {self._error}")
            raise LogFileError(f"log {self.path} is closed")
        return self._part

    def _write_json(self, topic: str, payload: bytes, log_time_ns: int,
                    schema_name: str | None = None) -> None:
        schema_name = _schema_for(topic, schema_name)
        log_time = _time(log_time_ns)
        with self._lock:
            part = self._writable()
            channel_id = self._json_channel(part, topic, schema_name)
            self._add(part, topic, channel_id, log_time, payload)
            if self._mirror is not None:
                self._mirror(topic, schema_name, payload, log_time)

    def _json_channel(self, part: _Part, topic: str, schema_name: str) -> int:
        channel_id = part.channels.get(topic)
        if channel_id is None:
            if not _TOPIC.match(topic):
                raise ValueError(f"bad topic {topic!r}: expected /name[/name…] of letters, digits, _")
            channel_id = part.channel(topic, MessageEncoding.JSON, schema_name, _JSON_METADATA)
        return channel_id

    def _add(self, part: _Part, topic: str, channel_id: int, log_time: int, data: bytes) -> None:
        sequence = self._sequence.get(topic, 0)
        self._sequence[topic] = sequence + 1
        part.writer.add_message(channel_id, log_time, data, log_time, sequence & 0xFFFFFFFF)
        self._written += 1
        now = self._clock()
        if now - self._last_flush >= self._flush_interval:
            self._flush_part(now, part)

    def _flush_part(self, now: float, part: _Part | None = None) -> None:
        part = part or self._part
        try:
            part.writer.flush()
        except OSError as exc:
            self._fail(part, exc, "flushing")
        self._last_flush = now
        self._flushed = self._written
        if (self._split_bytes is not None and part.sink.committed >= self._split_bytes) or (
                self._split_seconds is not None and now - part.opened_at >= self._split_seconds):
            self._finish_part()
            try:
                self._part = self._open_part(part.index + 1)
            except LogFileError as exc:
                self._error = exc
                raise

    def _open_part(self, index: int) -> _Part:
        path = part_path(self._base, index)
        part = _Part(path, index, self._overwrite, self._fsync, self._clock())
        self._paths.append(path)
        if self._config is not None:
            channel_id = part.channel("/polecal/config", MessageEncoding.JSON, "polecal.Config",
                                      _JSON_METADATA)
            self._add(part, "/polecal/config", channel_id, self._now_ns(), self._config)
        return part

    def _finish_part(self) -> None:
        part, self._part = self._part, None
        try:
            part.writer.finish()
            part.sink.commit()
        except OSError as exc:
            self._fail(part, exc, "closing")
        part.sink.close()
        self._bytes_flushed += part.sink.committed
        self._flushed = self._written

    def _fail(self, part: _Part, exc: OSError, doing: str):
        kept = part.sink.committed
        ended = part.sink.end_without_summary()
        part.sink.close()
        self._part = None
        self._bytes_flushed += part.sink.committed
        state = ("it was closed without a summary index and stays valid up to the last flush"
                 if ended else "it ends at the last flush: run `polecal recover` on it")
        self._error = LogFileError(f"cannot write log file {part.path} while {doing}: "
                                   f"{exc.strerror or exc}; {state} ({kept} bytes)")
        raise self._error from None


def _check_device(device: str) -> str:
    if not isinstance(device, str) or not _DEVICE.match(device):
        raise ValueError(f"bad device name {device!r}: expected lower-case letters, digits, _")
    return device


def _schema_for(topic: str, schema_name: str | None) -> str:
    """``schema_name`` checked against :data:`acq.log.schemas.SCHEMAS`; by default the topic's own."""
    if schema_name is None:
        schema_name = schema_name_for_topic(topic)
        if schema_name is None:
            raise ValueError(f"topic {topic!r} has no default schema: pass schema_name")
    elif schema_name not in SCHEMAS:
        raise ValueError(f"unknown schema {schema_name!r} (known: {', '.join(sorted(SCHEMAS))})")
    return schema_name


def _time(t_ns) -> int:
    t = operator.index(t_ns)  # ints and numpy integers; floats would lose nanoseconds
    if not 0 <= t < _U64:
        raise ValueError(f"log time {t} ns is outside 0 … 2**64 − 1")
    return t


def _json_bytes(obj: dict[str, Any]) -> bytes:
    """Compact JSON of ``obj``; a key whose value is not a number (NaN, ±inf) or None, or holds
    one, is left out (module docstring); numpy arrays of two or more dimensions are written
    flat, row-major."""
    if not isinstance(obj, dict):
        raise TypeError(f"a decoded message must be a dict, got {type(obj).__name__}")
    try:  # fast path: orjson (NaN, ±inf and None come out as null), numpy values through the default hook
        data = orjson.dumps(obj, default=_json_default)
        if b"null" not in data:  # no missing value anywhere (a string holding "null" just takes the slow path)
            return data
    except orjson.JSONEncodeError as exc:  # non-string keys, huge ints, or a value the hook refused
        if isinstance(exc.__cause__, TypeError):
            raise exc.__cause__ from None
    return _PLAIN_ENCODER.encode(_clean(obj)).encode()


def _json_default(value):
    if type(value) is np.ndarray:
        # non-finite floats raise in the encoder and take the slow path
        return value.tolist() if value.ndim < 2 else value.ravel().tolist()
    if isinstance(value, (np.ndarray, np.generic, bytes, bytearray)):
        cleaned = _clean(value)
        if cleaned is _MISSING:  # not a number: the slow path leaves the key out
            raise ValueError(f"{value!r} is not a number")
        return cleaned
    raise TypeError(f"cannot log a {type(value).__name__} as JSON: {value!r}")


_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_json_default)
_PLAIN_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def _flat_lists(value):
    """``value`` with every list of lists made flat (row-major), at any depth of dicts."""
    if isinstance(value, dict):
        return {k: _flat_lists(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)) and any(isinstance(v, (list, tuple, np.ndarray)) for v in value):
        try:
            return np.asarray(value, dtype=float).ravel()
        except (TypeError, ValueError):  # ragged or not numbers: as it is
            return value
    return value


_MISSING = object()


def _clean(value):
    """``value`` in plain JSON types, in one pass: numpy values converted (arrays of two or more
    dimensions flat, row-major), bytes as hex, and a dict's keys whose value is missing (None, a
    non-finite float, or a list holding one) left out; :data:`_MISSING` if ``value`` itself is."""
    kind = type(value)
    if kind is float:
        return value if value - value == 0.0 else _MISSING
    if kind is dict:
        out = {}
        for k, v in value.items():
            v = _clean(v)
            if v is not _MISSING:
                out[str(k)] = v
        return out
    if kind is list or kind is tuple:
        items = [_clean(v) for v in value]
        return _MISSING if any(v is _MISSING for v in items) else items
    if kind is np.ndarray:
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            return _MISSING
        flat = value.ravel() if value.ndim > 1 else value
        return flat.tolist() if value.dtype.kind in "iubf" else _clean(flat.tolist())
    if value is None:
        return _MISSING
    if isinstance(value, np.generic):
        return _clean(value.item())
    if isinstance(value, (bytes, bytearray)):
        return bytes(value).hex()
    return value
