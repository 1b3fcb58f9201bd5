"""acq.log.mcap_batch: a batch of pre-encoded messages gives the file add_message gives, byte for byte."""

import io
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from acq.log.mcap_batch import _internals, add_messages


def _file(batches, *, batched: bool | str, chunk_size: int, chunked: bool = True) -> bytes:
    """An MCAP file of ``batches`` [(channel, [(t_ns, data), …], first_sequence)], written with
    add_messages (``batched``), add_message per message, or ("alternate") the two in turn."""
    out = io.BytesIO()
    writer = Writer(out, chunk_size=chunk_size, compression=CompressionType.ZSTD, index_types=IndexType.ALL,
                    use_chunking=chunked)
    writer.start("test", "polecal")
    schema = writer.register_schema("s", "jsonschema", b"{}")
    ids = [writer.register_channel(f"/t{i}", "json", schema) for i in range(3)]
    for k, (channel, messages, sequence) in enumerate(batches):
        times, payloads = [t for t, _ in messages], [d for _, d in messages]
        if batched is True or (batched == "alternate" and k % 2):
            add_messages(writer, ids[channel], times, payloads, sequence)
        else:
            for i, (t, d) in enumerate(messages):
                writer.add_message(ids[channel], t, d, t, (sequence + i) & 0xFFFFFFFF)
    writer.finish()
    return out.getvalue()


def _batches(rng: random.Random, count: int):
    t = 1_700_000_000_000_000_000
    batches = []
    for _ in range(count):
        messages = []
        for _ in range(rng.randrange(0, 400)):
            t += rng.randrange(0, 20_000_000)
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 90)))
            messages.append((t - rng.randrange(0, 5_000_000), data))
        batches.append((rng.randrange(3), messages, rng.randrange(2**32)))
    return batches


@pytest.mark.parametrize("chunk_size", [64, 4096, 1 << 20])
def test_a_batch_writes_the_bytes_add_message_writes(chunk_size):
    """Chunks closing inside a batch (64 B: after every record; 4 kB: every few dozen), out-of-order
    times, empty payloads and empty batches, sequences wrapping past 2³²."""
    batches = _batches(random.Random(chunk_size), 12)
    plain = _file(batches, batched=False, chunk_size=chunk_size)
    assert _file(batches, batched=True, chunk_size=chunk_size) == plain
    reader = make_reader(io.BytesIO(plain))
    assert sum(1 for _ in reader.iter_messages()) == sum(len(m) for _, m, _ in batches)


def test_single_messages_and_batches_on_one_channel_share_its_index():
    """A channel whose chunk index was begun by add_message and continued by a batch (and back):
    one MessageIndex record per channel and chunk, entries in order, the bytes add_message writes."""
    rng = random.Random(3)
    batches = [(0, messages, sequence) for _, messages, sequence in _batches(rng, 8)]
    plain = _file(batches, batched=False, chunk_size=1 << 20)
    assert _file(batches, batched="alternate", chunk_size=1 << 20) == plain
    assert _file(batches, batched="alternate", chunk_size=2048) == _file(batches, batched=False, chunk_size=2048)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), chunk_size=st.integers(1, 20_000))
def test_any_batches_and_chunk_size_give_the_same_bytes(seed, chunk_size):
    batches = _batches(random.Random(seed), 4)
    assert _file(batches, batched=True, chunk_size=chunk_size) == _file(batches, batched=False, chunk_size=chunk_size)


def test_a_writer_without_the_internals_gets_add_message_per_message():
    """An unchunked Writer has no open chunk: the fallback (as for an mcap release without these
    internals) writes the same file."""
    batches = _batches(random.Random(7), 5)
    assert _internals(Writer(io.BytesIO(), use_chunking=False)) is None
    assert _internals(Writer(io.BytesIO())) is not None
    plain = _file(batches, batched=False, chunk_size=4096, chunked=False)
    assert _file(batches, batched=True, chunk_size=4096, chunked=False) == plain
