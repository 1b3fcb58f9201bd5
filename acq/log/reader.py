"""Reading polecal MCAP logs, with bounded memory, and fast conversion to numpy (DESIGN.md §7).

Functions take a path, check that it is a complete MCAP file (a missing, foreign or cut file
raises :class:`acq.errors.LogFileError`; a cut one names ``polecal recover``), then walk the
data section chunk by chunk: memory stays at one chunk (≤ one flush interval of data, see
:mod:`acq.log.writer`) plus what the caller keeps. Messages come in log order, i.e. the order
they were written — for a raw channel, the order the bytes arrived, even if the host clock
stepped — not sorted by ``log_time``.

The record walk (:class:`McapScanner`) follows the MCAP specification (https://mcap.dev/spec):
record = opcode u8, length u64, body; a Chunk holds zstd/lz4/uncompressed records checked by
their CRC-32; a Message body is channel id u16, sequence u32, log time u64, publish time u64,
data. It stops at the first record it cannot decode, at an opcode the specification neither
defines (0x01–0x0F) nor reserves (0x80–0xFF), and at a zero-filled tail (what a power loss can
leave where the last blocks were never written), and says where, which is what
:mod:`acq.log.recover` needs.
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Header, Metadata, Schema
from mcap.well_known import MessageEncoding

from acq.errors import LogFileError
from acq.log.writer import MAGIC, part_path

__all__ = ["DECODE_ERRORS", "LogInfo", "McapScanner", "MessageColumns", "ScannedMessage", "TopicInfo", "iter_json",
           "iter_message_batches", "iter_message_columns", "iter_messages", "iter_raw", "json_to_arrays",
           "log_parts", "open_log", "read_json", "topics"]

_HEAD = struct.Struct("<BQ")  # record opcode, body length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK = struct.Struct("<QQQII")  # start, end time, uncompressed size, crc, compression name length
_RECORD_LIMIT = 1 << 32  # the mcap library's own limit on one record (4 GiB)
_RECOVER_HINT = "`polecal recover {path}` rewrites it into a valid file"


class ScannedMessage(NamedTuple):
    """A message as stored: its channel, sequence, log and publish time (ns), and data."""

    channel: Channel
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


class MessageColumns(NamedTuple):
    """Messages as columns, in file order: channel id, log time (ns) and data of each, and the
    topic of each channel id among them (:meth:`McapScanner.batches` with ``columns``): no object
    per message. The raw channels of a 20-minute log (163 000 messages) so take 0.21 s to read,
    against 0.35 s as :class:`ScannedMessage` objects."""

    topics: dict[int, str]
    channel_ids: list[int]
    log_times: list[int]
    datas: list[bytes]


class _Undecodable(ValueError):
    """A record that breaks the MCAP format (internal: the scanner turns it into ``problem``)."""


# What decoding a damaged record can raise (here or in the mcap library's readers): struct (short
# bodies), ValueError (bad UTF-8, our own checks), McapError (mcap's record readers), RuntimeError
# (lz4), zstandard.ZstdError.
DECODE_ERRORS: tuple[type[BaseException], ...] = (struct.error, ValueError, McapError, RuntimeError)
try:
    import zstandard

    DECODE_ERRORS += (zstandard.ZstdError,)
except ImportError:  # pragma: no cover - mcap depends on zstandard
    zstandard = None


class McapScanner:
    """Walks the data section of an open MCAP file, record by record, a whole chunk at a time.

    :meth:`items` yields :class:`ScannedMessage` (and Metadata/Attachment records) in file
    order. It ends at the DataEnd record (``data_end`` True) or at the first record that is
    cut or undecodable (``problem`` says which and where). ``good_offset`` is the end of the
    last record whose contents were yielded in full. ``header``, ``schemas`` (id → Schema) and
    ``channels`` (id → Channel) hold what has been seen so far.
    """

    def __init__(self, stream: IO[bytes]):
        self._f = stream
        self.header: Header | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.good_offset = 0
        self.data_end = False
        self.problem: str | None = None
        self._wanted: set[int] | None = None
        self._topics: frozenset[str] | None = None
        self._columns = False

    def items(self, topics: Iterable[str] | None = None) -> Iterator[ScannedMessage | Metadata | Attachment]:
        """Messages of ``topics`` (all if None), Metadata and Attachment records, in file order."""
        for batch in self.batches(topics):
            yield from batch

    def batches(self, topics: Iterable[str] | None = None, *,
                columns: bool = False) -> Iterator[list[ScannedMessage | MessageColumns | Metadata | Attachment]]:
        """The :meth:`items`, a record at a time: a chunk's messages come in one list — with
        ``columns``, as one :class:`MessageColumns` instead of a :class:`ScannedMessage` each."""
        self._columns = columns
        self._topics = None if topics is None else frozenset(topics)
        self._wanted = None if topics is None else set()
        f = self._f
        f.seek(0)
        if f.read(len(MAGIC)) != MAGIC:
            self.problem = "it does not start with the MCAP magic"
            return
        offset = self.good_offset = len(MAGIC)
        while True:
            head = f.read(_HEAD.size)
            if len(head) < _HEAD.size:
                where = "inside a record header" if head else "without a DataEnd record"
                self.problem = f"it ends at byte {offset} {where}"
                return
            opcode, length = _HEAD.unpack(head)
            if not _valid_opcode(opcode):
                self.problem = _bad_record(f, offset, opcode)
                return
            name = _opcode_name(opcode)
            if length > _RECORD_LIMIT:
                self.problem = f"the {name} record at byte {offset} claims {length} bytes"
                return
            body = f.read(length)
            if len(body) < length:
                self.problem = (f"it ends inside the {name} record at byte {offset} "
                                f"({len(body)} of {length} bytes)")
                return
            try:
                batch = self._record(opcode, body)
            except DECODE_ERRORS as exc:
                self.problem = f"the {name} record at byte {offset} is undecodable: {exc}"
                return
            offset += _HEAD.size + length
            self.good_offset = offset
            if opcode == Opcode.DATA_END:
                self.data_end = True
                return
            if batch:
                yield batch

    # -- records ------------------------------------------------------------------------------

    def _record(self, opcode: int, body: bytes) -> list:
        if opcode == Opcode.CHUNK:
            return self._walk(_chunk_records(body))
        if opcode in (Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL):
            return self._walk(_HEAD.pack(opcode, len(body)) + body)
        if opcode == Opcode.HEADER:
            self.header = Header.read(_stream(body))
        elif opcode == Opcode.METADATA:
            return [Metadata.read(_stream(body))]
        elif opcode == Opcode.ATTACHMENT:
            return [Attachment.read(_stream(body))]
        return []  # DataEnd, MessageIndex, unknown opcodes: nothing to hand out

    def _walk(self, records: bytes) -> list:
        """Schemas, channels and (wanted) messages of a run of records (a chunk's content)."""
        out = []
        pos, end = 0, len(records)
        channels, wanted = self.channels, self._wanted
        ids, times, datas = [], [], []  # columns: the wanted messages' channel ids, log times, data
        columns = self._columns
        while pos < end:
            opcode, length = _HEAD.unpack_from(records, pos)
            body, pos = pos + _HEAD.size, pos + _HEAD.size + length
            if pos > end:
                raise _Undecodable(f"a record of {length} bytes overruns its chunk")
            if opcode == Opcode.MESSAGE:
                if length < _MESSAGE.size:
                    raise _Undecodable(f"a message record of {length} bytes is too short")
                channel_id, sequence, log_time, publish_time = _MESSAGE.unpack_from(records, body)
                if channel_id not in channels:
                    raise _Undecodable(f"a message is on channel {channel_id}, never defined")
                if wanted is not None and channel_id not in wanted:
                    continue
                if columns:
                    ids.append(channel_id)
                    times.append(log_time)
                    datas.append(records[body + _MESSAGE.size:pos])
                else:
                    out.append(ScannedMessage(channels[channel_id], sequence, log_time, publish_time,
                                              records[body + _MESSAGE.size:pos]))
            elif opcode == Opcode.CHANNEL:
                channel = Channel.read(_stream(records[body:pos]))
                if channel.schema_id != 0 and channel.schema_id not in self.schemas:
                    raise _Undecodable(f"channel {channel.topic!r} refers to schema {channel.schema_id}, "
                                       "never defined")
                channels.setdefault(channel.id, channel)
                if wanted is not None and channel.topic in self._topics:
                    wanted.add(channel.id)
            elif opcode == Opcode.SCHEMA:
                schema = Schema.read(_stream(records[body:pos]))
                self.schemas.setdefault(schema.id, schema)
        if ids:
            out.append(MessageColumns({i: channels[i].topic for i in set(ids)}, ids, times, datas))
        return out


def _chunk_records(body: bytes) -> bytes:
    """The records inside a Chunk body: decompressed, length and CRC-32 checked."""
    _, _, size, crc, name_length = _CHUNK.unpack_from(body, 0)
    pos = _CHUNK.size + name_length
    compression = body[_CHUNK.size:pos].decode()
    (length,) = struct.unpack_from("<Q", body, pos)
    data = body[pos + 8:pos + 8 + length]
    if len(data) < length:
        raise _Undecodable(f"its records ({length} bytes) overrun the chunk")
    if compression == "zstd":
        records = zstandard.decompress(data, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame

        records = lz4.frame.decompress(data)
    elif compression == "":
        records = data
    else:
        raise _Undecodable(f"unknown compression {compression!r}")
    if len(records) != size:
        raise _Undecodable(f"it decompresses to {len(records)} bytes, not {size}")
    if crc and zlib.crc32(records) != crc:
        raise _Undecodable("CRC-32 mismatch")
    return records


_OPCODES = frozenset(int(op) for op in Opcode)


def _valid_opcode(opcode: int) -> bool:
    """An opcode the specification defines (0x01–0x0F) or reserves for private records (0x80–0xFF)."""
    return opcode in _OPCODES or opcode >= 0x80


def _bad_record(f: IO[bytes], offset: int, opcode: int) -> str:
    """Why the data section ends at ``offset``: a zero-filled tail (a file system that kept the file's
    length but not its last blocks after a power loss) or an invalid opcode."""
    f.seek(offset)
    zeros = 0
    while block := f.read(1 << 20):
        if block.strip(b"\0"):
            return f"the record at byte {offset} has an invalid opcode {opcode:#04x}"
        zeros += len(block)
    return f"it ends at byte {offset} in {zeros} zero bytes (a zero-filled tail, no record)"


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f"unknown (opcode {opcode:#04x})"


# -- checked access to complete logs -------------------------------------------------------------


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a log: its encodings and message count."""

    topic: str
    message_encoding: str
    schema_name: str | None
    message_count: int


@dataclass(frozen=True)
class LogInfo:
    """What a log holds. ``indexed`` is False for a valid file without summary (read by a scan)."""

    path: Path
    profile: str
    library: str
    topics: dict[str, TopicInfo]
    message_count: int
    start_ns: int | None
    end_ns: int | None
    indexed: bool


def _check_complete(path: str | Path) -> Path:
    """``path`` as a Path once it is an existing file with MCAP magic at both ends."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
            size = f.seek(0, io.SEEK_END)
            f.seek(max(size - len(MAGIC), 0))
            tail = f.read(len(MAGIC))
    except FileNotFoundError:
        raise LogFileError(f"log file {path} does not exist") from None
    except IsADirectoryError:
        raise LogFileError(f"log file {path} is a directory") from None
    except OSError as exc:
        raise LogFileError(f"cannot read log file {path}: {exc.strerror or exc}") from None
    if head != MAGIC:
        raise LogFileError(f"{path} is not an MCAP file (it does not start with the MCAP magic)")
    if size < 2 * len(MAGIC) or tail != MAGIC:
        raise LogFileError(f"log file {path} is truncated (no MCAP footer: the writer was killed or lost "
                           f"power before closing it); {_RECOVER_HINT.format(path=path)}")
    return path


def open_log(path: str | Path) -> LogInfo:
    """Check ``path`` is a complete MCAP log and describe it (from its summary, else by a scan)."""
    path = _check_complete(path)
    with open(path, "rb") as f:
        try:
            reader = SeekingReader(f)
            header = reader.get_header()
            summary = reader.get_summary()
        except (McapError, struct.error, ValueError, StopIteration) as exc:
            raise LogFileError(f"log file {path} has a corrupt header or summary ({exc}); "
                               f"{_RECOVER_HINT.format(path=path)}") from None
        if summary is not None and summary.statistics is not None:
            counts: dict[int, int] = dict(summary.statistics.channel_message_counts)
            channels, schemas = summary.channels, summary.schemas
            stats = summary.statistics
            start, end = None, None
            if stats.message_count:
                start, end = stats.message_start_time, stats.message_end_time
            indexed = True
        else:
            scanner = McapScanner(f)
            counts, start, end = {}, None, None
            for item in scanner.items():
                if isinstance(item, ScannedMessage):
                    counts[item.channel.id] = counts.get(item.channel.id, 0) + 1
                    start = item.log_time if start is None else min(start, item.log_time)
                    end = item.log_time if end is None else max(end, item.log_time)
            _raise_problem(path, scanner)
            channels, schemas = scanner.channels, scanner.schemas
            indexed = False
    infos: dict[str, TopicInfo] = {}
    for channel in channels.values():
        schema = schemas.get(channel.schema_id)
        previous = infos.get(channel.topic)
        count = counts.get(channel.id, 0) + (previous.message_count if previous else 0)
        infos[channel.topic] = TopicInfo(channel.topic, channel.message_encoding,
                                         schema.name if schema else None, count)
    return LogInfo(path, header.profile, header.library, infos, sum(counts.values()), start, end, indexed)


def topics(path: str | Path) -> dict[str, int]:
    """Message count of each topic of the log."""
    return {name: info.message_count for name, info in open_log(path).topics.items()}


def iter_messages(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[ScannedMessage]:
    """Messages of ``topics`` (all if None) in log order; a corrupt record raises LogFileError."""
    for batch in iter_message_batches(path, topics):
        yield from batch


def iter_message_batches(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[list[ScannedMessage]]:
    """:func:`iter_messages` a chunk at a time (lists of its messages, in log order)."""
    for batch in _message_batches(path, topics, columns=False):
        yield [item for item in batch if isinstance(item, ScannedMessage)]


def iter_message_columns(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[MessageColumns]:
    """:func:`iter_message_batches` as :class:`MessageColumns`, a chunk at a time."""
    for batch in _message_batches(path, topics, columns=True):
        yield from (item for item in batch if isinstance(item, MessageColumns))


def _message_batches(path: str | Path, topics: Iterable[str] | None, columns: bool) -> Iterator[list]:
    """The scanner's batches that hold messages; a corrupt record or a missing topic raises LogFileError."""
    path = _check_complete(path)
    wanted = None if topics is None else frozenset(topics)
    with open(path, "rb") as f:
        scanner = McapScanner(f)
        for batch in scanner.batches(wanted, columns=columns):
            if any(isinstance(item, (ScannedMessage, MessageColumns)) for item in batch):
                yield batch
        _raise_problem(path, scanner)
        if wanted is not None:
            present = {c.topic for c in scanner.channels.values()}
            missing = sorted(wanted - present)
            if missing:
                raise LogFileError(f"log file {path} has no topic {', '.join(missing)} "
                                   f"(it has: {', '.join(sorted(present)) or 'none'})")


def iter_raw(path: str | Path, device: str) -> Iterator[tuple[int, bytes]]:
    """``(host_time_ns, bytes)`` of each read of ``device`` (topic ``/<device>/raw``), as received."""
    for message in iter_messages(path, [f"/{device}/raw"]):
        yield message.log_time, message.data


def iter_json(path: str | Path, topic: str) -> Iterator[tuple[int, dict[str, Any]]]:
    """``(log_time_ns, dict)`` of each JSON message of ``topic``."""
    for message in iter_messages(path, [topic]):
        if message.channel.message_encoding != MessageEncoding.JSON:
            raise LogFileError(f"topic {topic} of {path} is {message.channel.message_encoding!r}, not JSON")
        try:
            obj = json.loads(message.data)
        except ValueError as exc:
            raise LogFileError(f"message {message.sequence} of {topic} in {path} is not valid JSON: "
                               f"{exc}") from None
        if not isinstance(obj, dict):
            raise LogFileError(f"message {message.sequence} of {topic} in {path} is not a JSON object")
        yield message.log_time, obj


def read_json(path: str | Path, topic: str) -> list[tuple[int, dict[str, Any]]]:
    """Every ``(log_time_ns, dict)`` of ``topic``, as a list."""
    return list(iter_json(path, topic))


def json_to_arrays(path: str | Path, topic: str, keys: Sequence[str]) -> dict[str, np.ndarray]:
    """Columns of a JSON topic as numpy arrays, plus ``log_time_ns`` (N,) int64.

    A key names a field (``gyro_radps``) or a nested one (``raw.ticks``). A scalar field gives
    an (N,) array, a vector of length k an (N, k) one; ``null`` and a field missing from a
    message give NaN (promoting the column to float). Inconsistent shapes raise LogFileError.
    """
    paths = [(key, key.split(".")) for key in keys]
    times: list[int] = []
    columns: dict[str, list] = {key: [] for key in keys}
    for log_time, obj in iter_json(path, topic):
        times.append(log_time)
        for key, parts in paths:
            value = obj
            for part in parts:
                value = value.get(part) if isinstance(value, dict) else None
            columns[key].append(value)
    out = {"log_time_ns": np.array(times, dtype=np.int64)}
    for key, values in columns.items():
        out[key] = _column(values, f"key {key!r} of topic {topic} in {path}")
    return out


def _column(values: list, what: str) -> np.ndarray:
    first = next((v for v in values if v is not None), None)
    if first is None:
        return np.full(len(values), np.nan)
    if isinstance(first, list):
        blank = np.full(np.shape(first), np.nan).tolist()
        values = [blank if v is None else v for v in values]
    try:
        array = np.array(values)
        if array.dtype == object:
            array = np.array(values, dtype=float)
    except (ValueError, TypeError):
        raise LogFileError(f"{what} has values of inconsistent shape or type (first: {first!r})") from None
    return array


def log_parts(path: str | Path) -> list[Path]:
    """The parts of a split log, in order: ``path``, then ``<stem>-0001…`` while they exist."""
    parts = [Path(path)]
    while part_path(path, len(parts)).exists():
        parts.append(part_path(path, len(parts)))
    return parts


def _raise_problem(path: Path, scanner: McapScanner) -> None:
    if scanner.problem is not None or not scanner.data_end:
        problem = scanner.problem or "its data section does not end"
        raise LogFileError(f"log file {path} is damaged: {problem}; "
                           f"{_RECOVER_HINT.format(path=path)} holding everything before byte "
                           f"{scanner.good_offset}")
