"""Replay a log's raw channels: each device's recorded reads, served at their recorded pacing.

A :class:`ReplayEmulator` has the byte-level emulator interface (``receive``/``poll``), so a
:class:`acq.link.pty_device.PtyDevice` serves it on a pseudo-terminal and ``polecal log`` — or the
deck UI, or any serial program — reads it like the live device (follow python-can's player:
the timestamps, scaled by the speed, pace the bytes). A replayed device answers nothing: log it
with ``--no-configure``. Reads are kept in memory as one buffer per device.
"""

from __future__ import annotations

import numpy as np

from acq.errors import LogFileError
from acq.log.reader import iter_messages, topics

__all__ = ["ReplayEmulator", "load_raw_reads", "raw_devices"]


def raw_devices(path) -> list[str]:
    """Devices with a ``/<device>/raw`` channel in the log."""
    return [t.split("/")[1] for t in topics(path) if t.endswith("/raw") and t.count("/") == 2]


def load_raw_reads(path, devices: list[str]) -> dict[str, tuple[np.ndarray, bytes, np.ndarray]]:
    """Per device: (receive times in s since the Unix epoch (N,), all bytes, read end offsets (N,))."""
    wanted = {f"/{d}/raw": d for d in devices}
    times: dict[str, list[int]] = {d: [] for d in devices}
    chunks: dict[str, list[bytes]] = {d: [] for d in devices}
    for message in iter_messages(path, topics=list(wanted)):
        device = wanted[message.channel.topic]
        times[device].append(message.log_time)
        chunks[device].append(message.data)
    out = {}
    for device in devices:
        if not times[device]:
            raise LogFileError(f"{path}: no /{device}/raw messages to replay")
        ends = np.cumsum([len(c) for c in chunks[device]])
        out[device] = (np.asarray(times[device], dtype=np.int64) * 1e-9, b"".join(chunks[device]), ends)
    return out


class ReplayEmulator:
    """Serves recorded reads: ``poll(now_s)`` returns every read whose time has come.

    times_s : (N,) receive time of each read (s, any epoch; ``now_s`` uses the same one).
    data : the bytes of all reads, concatenated. ends : (N,) end offset of each read in ``data``.
    """

    baud = None  # a replay has no UART: any host speed reads it

    def __init__(self, times_s: np.ndarray, data: bytes, ends: np.ndarray):
        self.times_s, self.data, self.ends = np.asarray(times_s, dtype=float), data, np.asarray(ends)
        self._next = 0
        self._sent = 0

    @property
    def done(self) -> bool:
        return self._next >= len(self.times_s)

    def receive(self, data: bytes, now_s: float) -> None:
        """A recording cannot answer: host bytes are ignored."""

    def poll(self, now_s: float) -> bytes:
        last = int(np.searchsorted(self.times_s, now_s, side="right"))
        if last <= self._next:
            return b""
        end = int(self.ends[last - 1])
        out = self.data[self._sent:end]
        self._next, self._sent = last, end
        return out
