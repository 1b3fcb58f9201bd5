"""Many pre-encoded messages of one channel into an ``mcap`` Writer at once (issue 17: batches).

:meth:`mcap.writer.Writer.add_message` builds one Message record at a time — a dataclass, six
``struct.pack`` calls and as many buffer writes, the statistics and the chunk's message index
updated — about 10 µs a message, most of what writing a fused log costs. :func:`add_messages`
writes the same records for a whole batch: the 31-byte headers (opcode, record length, channel,
sequence, log and publish time; MCAP spec, "Message") laid out by one numpy structured array, the
payloads joined behind them, the index entries and statistics updated once, the chunk's message
index of the channel written from one array at the chunk's end. Chunks close where
``add_message`` would close them (after the record that takes the chunk past the Writer's
``chunk_size``), so the file is byte for byte the one ``add_message`` writes
(tests/acq/log/test_mcap_batch.py).

The Writer has no public batch call, so this uses its open chunk (``ChunkBuilder``), statistics and
chunk-size check, which are private: when a Writer does not have them as ``mcap`` 1.x does (an
unchunked Writer, another release), :func:`add_messages` falls back to ``add_message`` per message.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

__all__ = ["add_messages"]

HEADER = np.dtype([("opcode", "u1"), ("length", "<u8"), ("channel_id", "<u2"), ("sequence", "<u4"),
                   ("log_time", "<u8"), ("publish_time", "<u8")])
"""A Message record before its data: opcode, record length (the bytes after it), then the message's fields."""


class _PackedIndex(MessageIndex):
    """A chunk's MessageIndex record of one channel written from one numpy array (MCAP spec, "Message
    Index": channel id, byte length, then (log time, offset) pairs as uint64) instead of two
    ``write8`` calls per entry — the same bytes. ``records`` stays the list of (log time, offset)
    tuples that ``Writer.add_message`` appends to."""

    def write(self, stream) -> None:
        entries = np.array(self.records, dtype="<u8").reshape(-1, 2)
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(entries.nbytes)
        stream.write(entries.tobytes())
        stream.finish_record()


def _internals(writer: Writer):
    """(chunk builder, statistics, chunk size, chunk-size check) of ``writer``, or None."""
    names = ("_Writer__chunk_builder", "_Writer__statistics", "_Writer__chunk_size", "_Writer__maybe_finalize_chunk")
    parts = [getattr(writer, name, None) for name in names]
    builder = parts[0]
    if any(p is None for p in parts) or not all(
            hasattr(builder, a) for a in ("record_writer", "message_indices", "num_messages",
                                          "message_start_time", "message_end_time")):
        return None
    return parts


def add_messages(writer: Writer, channel_id: int, log_times_ns: Sequence[int], payloads: Sequence[bytes],
                 first_sequence: int = 0) -> None:
    """Add ``payloads`` on ``channel_id`` at ``log_times_ns`` (ns; also their publish times), with
    sequences ``first_sequence + i`` (mod 2³²): what ``writer.add_message`` would write for each, in turn."""
    n = len(payloads)
    if n == 0:
        return
    internals = _internals(writer)
    if internals is None:
        for i, (t, data) in enumerate(zip(log_times_ns, payloads, strict=True)):
            writer.add_message(channel_id, t, data, t, (first_sequence + i) & 0xFFFFFFFF)
        return
    builder, statistics, chunk_size, finalize_if_full = internals
    times = np.asarray(log_times_ns, dtype=np.uint64)
    sizes = np.fromiter(map(len, payloads), dtype=np.int64, count=n) + HEADER.itemsize
    head = np.zeros(n, dtype=HEADER)
    head["opcode"] = Opcode.MESSAGE
    head["length"] = sizes - 9
    head["channel_id"] = channel_id
    head["sequence"] = (first_sequence + np.arange(n, dtype=np.int64)) & 0xFFFFFFFF
    head["log_time"] = head["publish_time"] = times
    headers = memoryview(head.tobytes())
    width = HEADER.itemsize
    start = 0
    while start < n:
        offset = builder.record_writer.count
        ends = offset + np.cumsum(sizes[start:])
        over = np.flatnonzero(ends > chunk_size)
        stop = start + (int(over[0]) + 1 if over.size else n - start)
        _append(builder, statistics, channel_id, times[start:stop], payloads[start:stop],
                headers[start * width:stop * width], offset + np.concatenate([[0], np.cumsum(sizes[start:stop - 1])]))
        finalize_if_full()
        start = stop


def _append(builder, statistics, channel_id: int, times: np.ndarray, payloads, headers: memoryview,
            offsets: np.ndarray) -> None:
    """One run of records into the open chunk, with its index entries and the statistics."""
    width = HEADER.itemsize
    pieces: list = [b""] * (2 * len(payloads))
    pieces[0::2] = [headers[i:i + width] for i in range(0, len(headers), width)]
    pieces[1::2] = payloads
    builder.record_writer.write(b"".join(pieces))
    t_lo, t_hi = int(times.min()), int(times.max())
    if builder.num_messages == 0:
        builder.message_start_time = t_lo
    else:
        builder.message_start_time = min(builder.message_start_time, t_lo)
    builder.message_end_time = max(builder.message_end_time, t_hi)
    index = builder.message_indices.get(channel_id)
    if not isinstance(index, _PackedIndex):
        records = index.records if index else []
        index = builder.message_indices[channel_id] = _PackedIndex(channel_id=channel_id, records=records)
    index.records.extend(zip(times.tolist(), offsets.tolist(), strict=True))
    builder.num_messages += len(times)
    statistics.message_start_time = t_lo if statistics.message_count == 0 else min(statistics.message_start_time, t_lo)
    statistics.message_end_time = max(statistics.message_end_time, t_hi)
    statistics.channel_message_counts[channel_id] += len(times)
    statistics.message_count += len(times)
