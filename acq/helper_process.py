"""The start of an offline command's helper processes — the log reader (:mod:`acq.log.windows`) and
the fused-log writer (:mod:`fusion.offline.fused_log`), forked children that overlap their work with
the command's on a second core.

A helper leaves Ctrl-C and SIGTERM to the command: a terminal, ``timeout`` or systemd signals the
whole process group, and the command decides what is kept (:mod:`polecal.stop`). And it yields the
CPU to the command, whose process is the run's critical path: with the reader, the writer and the
command busy on two cores the command lost 0.35 s of a 1-hour ``polecal fuse`` waiting for a core,
0.2 s at :data:`HELPER_NICENESS` (mean of 6 runs each, interleaved). A helper the command waits for
gets the CPU anyway: the waiting command does not ask for it.
"""

from __future__ import annotations

import os
import signal

__all__ = ["HELPER_NICENESS", "become_helper"]

HELPER_NICENESS = 10
"""Niceness a helper adds to its own (``os.nice``): below the command when both want a core."""


def become_helper() -> None:
    """Ignore SIGINT and SIGTERM, and lower this process's priority by :data:`HELPER_NICENESS`."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        os.nice(HELPER_NICENESS)
    except OSError:  # not allowed here: the helper runs at the command's priority
        pass
