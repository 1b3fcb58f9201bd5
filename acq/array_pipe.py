"""A :mod:`multiprocessing` connection that carries numpy arrays out of band — how the offline
commands' helpers (:mod:`acq.helper_process`) pass windows and batches to and from the command.

:meth:`multiprocessing.connection.Connection.send` pickles an object whole: a window's arrays are
copied into the pickle, written, read back in pieces into a growing buffer, joined, and copied
out again when unpickled. :class:`ArrayConnection` pickles with protocol 5 and a buffer callback
(PEP 574) instead: the arrays' memory goes to the pipe as it lies (:func:`os.writev`) and comes
back straight into the buffers the unpickled arrays then use (:func:`os.readv`), one copy each
way. A 1-hour ``polecal fuse`` sends 80 MB in 22 windows from the reader and 121 MB in 63 batches
to the writer; replayed through each kind of connection (5 interleaved tries, the least CPU of
each), sending and receiving took 0.11 CPU s instead of 0.18 on the reader's link, 0.21 instead
of 0.26 on the writer's — whose last batches come formatted already, as bytes, which pickle copies.

A message is: a header (:data:`_HEADER`: the pickle's length and the number of out-of-band
buffers), the buffers' lengths (8 bytes each), the pickle, the buffers.
"""

from __future__ import annotations

import os
import pickle
import struct
from collections import deque
from multiprocessing.connection import Connection

__all__ = ["ArrayConnection", "array_connection"]

_HEADER = struct.Struct("<QI")
"""A message's head: the pickle's length in bytes, the number of out-of-band buffers."""
_IOV_MAX = os.sysconf("SC_IOV_MAX") if hasattr(os, "sysconf") else 16
"""Most buffers one :func:`os.writev` takes."""


def array_connection(connection: Connection):
    """``connection`` as an :class:`ArrayConnection` where the system has :func:`os.readv` and
    :func:`os.writev` (POSIX: Linux, macOS), else ``connection`` itself (Windows, whose pipes are
    handles, not file descriptors); both ends must be wrapped alike."""
    if hasattr(os, "readv") and hasattr(os, "writev"):
        return ArrayConnection(connection)
    return connection


class ArrayConnection:
    """``send``, ``recv``, ``poll`` and ``close`` of a :class:`~multiprocessing.connection.Connection`
    (one end of ``Pipe()``), its messages framed as the module docstring says; both ends must use
    this class. ``recv`` raises :class:`EOFError` when the other end has closed, even mid-message."""

    def __init__(self, connection: Connection):
        self._connection = connection
        self._fd = connection.fileno()

    def send(self, obj) -> None:
        buffers: list[pickle.PickleBuffer] = []
        data = pickle.dumps(obj, protocol=5, buffer_callback=buffers.append)
        views = [buffer.raw() for buffer in buffers]
        head = _HEADER.pack(len(data), len(views)) + struct.pack(f"<{len(views)}Q", *(v.nbytes for v in views))
        _write_all(self._fd, [head, data, *views])

    def recv(self):
        length, count = _HEADER.unpack(self._read(_HEADER.size))
        sizes = struct.unpack(f"<{count}Q", self._read(8 * count))
        data = self._read(length)
        return pickle.loads(data, buffers=[self._read(size) for size in sizes])

    def poll(self, timeout: float = 0.0) -> bool:
        return self._connection.poll(timeout)

    def close(self) -> None:
        self._connection.close()

    def _read(self, size: int) -> bytearray:
        buffer = bytearray(size)
        view = memoryview(buffer)
        while view.nbytes:
            got = os.readv(self._fd, [view])
            if not got:
                raise EOFError
            view = view[got:]
        return buffer


def _write_all(fd: int, parts: list) -> None:
    """Write ``parts`` (bytes-like, contiguous) in order, whatever :func:`os.writev` leaves short."""
    pending = deque(memoryview(part).cast("B") for part in parts if len(part))
    while pending:
        written = os.writev(fd, list(pending)[:_IOV_MAX])
        while written:
            first = pending[0]
            if written >= first.nbytes:
                written -= first.nbytes
                pending.popleft()
            else:
                pending[0] = first[written:]
                written = 0
