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

And a helper ends with the command. A command killed outright (``kill -9``, the kernel's OOM
killer, a Dask nanny restarting its worker) closes its ends of the pipes, but a forked helper holds
copies of pipe ends too — the writer, forked after the reader, holds the reader's receiving end —
so the reader blocked on a full pipe would wait forever, and the writer for a batch, both ignoring
SIGTERM. Each helper watches its parent instead (:func:`become_helper`) and exits once it is gone.

:func:`start_helper` starts one: a forked child (spawned where the system cannot fork) that
becomes a helper and talks with the command through a pipe whose ends carry arrays out of band
(:mod:`acq.array_pipe`).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable

from acq.array_pipe import array_connection

__all__ = ["PARENT_POLL_S", "READER_NICENESS", "WRITER_NICENESS", "become_helper", "start_helper"]

READER_NICENESS = 10
"""Niceness the log reader adds to its own (``os.nice``)."""
WRITER_NICENESS = 5
"""Niceness the fused-log writer adds to its own."""


PARENT_POLL_S = 0.5
"""How often a helper looks whether its command is still there, s."""


def start_helper(target: Callable, args: tuple, *, name: str, niceness: int, duplex: bool, daemon: bool):
    """Start process ``name`` running ``target(connection, *args)`` as a helper (:func:`become_helper`
    with ``niceness``), ``connection`` its end of a new pipe — one way, from the helper, unless
    ``duplex`` — and return ``(process, this process's end)``, both ends wrapped by
    :func:`~acq.array_pipe.array_connection`. A ``daemon`` helper is terminated when the command
    exits (:class:`multiprocessing.Process`)."""
    context = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
    mine, theirs = context.Pipe(duplex=duplex)  # one way: (receiving end, sending end)
    process = context.Process(target=_run_helper, args=(target, theirs, niceness, *args), name=name, daemon=daemon)
    process.start()
    theirs.close()
    return process, array_connection(mine)


def _run_helper(target: Callable, connection, niceness: int, *args) -> None:
    become_helper(niceness)
    target(array_connection(connection), *args)


def become_helper(niceness: int) -> None:
    """Ignore SIGINT and SIGTERM, lower this process's priority by ``niceness``, and exit (status 1)
    once the parent process is gone (module docstring): a daemon thread polls :func:`os.getppid`,
    which changes when the orphan is adopted (by init or a subreaper). The parent is the process that
    started this one (:func:`multiprocessing.parent_process`), so one gone before this call counts too."""
    parent = multiprocessing.parent_process()
    watch = threading.Thread(target=_exit_when_orphaned, args=(parent.pid if parent else os.getppid(),),
                             name="polecal-helper-watch", daemon=True)
    watch.start()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        os.nice(niceness)
    except OSError:  # not allowed here: the helper runs at the command's priority
        pass


def _exit_when_orphaned(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    os._exit(1)  # no one is left to read what it would send, or to wait for the file it writes
