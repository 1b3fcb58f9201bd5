"""The start of an offline command's helper processes — the log reader (:mod:`acq.log.windows`) and
the fused-log writer (:mod:`fusion.offline.fused_log`), forked children that overlap their work with
the command's on a second core.

A helper leaves Ctrl-C and SIGTERM to the command: a terminal, ``timeout`` or systemd signals the
whole process group, and the command decides what is kept (:mod:`polecal.stop`). And it yields the
CPU to the command, whose process is the run's critical path: with the reader, the writer and the
command busy on two cores, the command waits for a core. The reader, a few windows ahead of the
command, can wait most (:data:`READER_NICENESS`); the writer less (:data:`WRITER_NICENESS`): what it
has not written when the fusion ends, the command waits for. On a 1-hour ``polecal fuse`` (6
interleaved runs each) the command's wall beyond its CPU fell by 0.20 s with these two values, by
0.12 s with 10 for both. A helper the command waits for gets the CPU anyway: the waiting command
does not ask for it.
"""

from __future__ import annotations

import os
import signal

__all__ = ["READER_NICENESS", "WRITER_NICENESS", "become_helper"]

READER_NICENESS = 10
"""Niceness the log reader adds to its own (``os.nice``)."""
WRITER_NICENESS = 5
"""Niceness the fused-log writer adds to its own."""


def become_helper(niceness: int) -> None:
    """Ignore SIGINT and SIGTERM, and lower this process's priority by ``niceness``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        os.nice(niceness)
    except OSError:  # not allowed here: the helper runs at the command's priority
        pass
