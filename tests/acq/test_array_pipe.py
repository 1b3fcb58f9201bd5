"""Objects through :class:`acq.array_pipe.ArrayConnection` come out as they went in.

Each test sends through a real pipe (or socket pair) to or from a forked child, as the offline
commands' helpers do, and compares with the object sent: numpy arrays of several dtypes and
layouts (out of band), bytes and other Python objects (in the pickle), messages far larger than
the pipe holds, more buffers than one ``writev`` takes, and an end mid-message.
"""

from __future__ import annotations

import multiprocessing
import os
import struct

import numpy as np
import pytest

from acq import array_pipe
from acq.array_pipe import ArrayConnection, array_connection

FORK = multiprocessing.get_context("fork")


def _echo(conn) -> None:
    """A child that sends back every object it receives, until None."""
    conn = ArrayConnection(conn)
    while (obj := conn.recv()) is not None:
        conn.send(obj)
    conn.close()


@pytest.fixture
def echo():
    """``round_trip(obj)``: ``obj`` sent to a forked child and back, each way through a socket pair."""
    parent, child = FORK.Pipe()
    process = FORK.Process(target=_echo, args=(child,), daemon=True)
    process.start()
    child.close()
    conn = ArrayConnection(parent)

    def round_trip(obj):
        conn.send(obj)
        return conn.recv()

    yield round_trip
    conn.send(None)
    process.join(10)
    conn.close()
    assert process.exitcode == 0


def _assert_same(got, sent) -> None:
    assert type(got) is type(sent)
    if isinstance(sent, np.ndarray):
        assert got.dtype == sent.dtype and got.shape == sent.shape
        np.testing.assert_array_equal(got, sent)
    elif isinstance(sent, dict):
        assert list(got) == list(sent)
        for key in sent:
            _assert_same(got[key], sent[key])
    elif isinstance(sent, (list, tuple)):
        assert len(got) == len(sent)
        for g, s in zip(got, sent, strict=True):
            _assert_same(g, s)
    else:
        assert got == sent


def test_arrays_and_objects_come_back_equal(echo):
    rng = np.random.default_rng(17)
    big = rng.normal(size=(1000, 9))
    window = {
        "t_s": np.linspace(0.0, 180.0, 18_001),
        "gyro": rng.normal(size=(18_001, 3)).astype(np.float32),
        "counts": np.arange(-5, 5, dtype=np.int64),
        "flags": rng.random(100) > 0.5,
        "every_other_row": big[::2],  # not contiguous: pickled in band
        "fortran": np.asfortranarray(big[:10]),
        "columns_view": big[:, 3:6],
        "empty": np.zeros((0, 3)),
        "scalar": np.float64(2.5),
        "record": np.array([(1, 2.0)], dtype=[("a", "<i4"), ("b", "<f8")]),
        "big_endian": np.arange(7, dtype=">f8"),
        "text": "PHINS · GX3",
        "raw": b"\x00\xff" * 1000,
        "rows": [b'{"a":1}', b'{"a":2}'],
        "none": None,
        "nested": ("window", [np.arange(3), {"x": np.ones(2)}]),
    }
    _assert_same(echo(window), window)


def test_received_arrays_are_writable_and_their_own(echo):
    sent = np.arange(10.0)
    got = echo({"x": sent})["x"]
    got[0] = 99.0  # the consumer may work in place
    assert sent[0] == 0.0 and got.flags.writeable and got.flags.aligned


def test_a_message_many_times_the_pipe_s_size(echo):
    sent = np.random.default_rng(3).normal(size=(4_000_000,))  # 32 MB, the pipe holds 64 kB–1 MB
    np.testing.assert_array_equal(echo(("window", sent))[1], sent)


def test_more_buffers_than_one_writev_takes(echo, monkeypatch):
    monkeypatch.setattr(array_pipe, "_IOV_MAX", 7)  # this process's writev calls: a few buffers each
    sent = [np.full(i % 5, i, dtype=np.int16) for i in range(300)]
    _assert_same(echo(sent), sent)


def test_exceptions_come_back(echo):
    got = echo(ValueError("window 3: PHINS clock jumped"))
    assert isinstance(got, ValueError) and str(got) == "window 3: PHINS clock jumped"


def _send_then_exit(conn, obj) -> None:
    ArrayConnection(conn).send(obj)


def test_from_a_child_through_a_one_way_pipe():
    """The reader's link: a one-way pipe, the child sending."""
    receive, send = FORK.Pipe(duplex=False)
    sent = {"adv": np.arange(12, dtype=np.uint16).reshape(4, 3), "n": 4}
    process = FORK.Process(target=_send_then_exit, args=(send, sent))
    process.start()
    send.close()
    conn = ArrayConnection(receive)
    _assert_same(conn.recv(), sent)
    process.join(10)
    with pytest.raises(EOFError):  # the child has gone: the end of the stream
        conn.recv()
    conn.close()


def _cut_short(conn) -> None:
    """Write the head of a message of 2 buffers and the first bytes of the pickle, then exit."""
    os.write(conn.fileno(), struct.pack("<QI", 100, 2) + struct.pack("<2Q", 8, 8) + b"\x80\x05")


def test_an_end_mid_message_is_eof():
    receive, send = FORK.Pipe(duplex=False)
    process = FORK.Process(target=_cut_short, args=(send,))
    process.start()
    send.close()
    conn = ArrayConnection(receive)
    with pytest.raises(EOFError):
        conn.recv()
    process.join(10)
    conn.close()


def test_without_readv_the_connection_is_the_plain_one(monkeypatch):
    """Windows has no os.readv: both ends then use multiprocessing's own framing."""
    a, b = FORK.Pipe()
    assert isinstance(array_connection(a), ArrayConnection)
    monkeypatch.delattr(os, "readv")
    assert array_connection(b) is b
    a.close()
    b.close()
