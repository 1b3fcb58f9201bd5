"""Whether the processes a test's command started have ended, for tests that kill the command."""

import time

import psutil


def still_running(procs: list[psutil.Process]) -> list[psutil.Process]:
    """Those of ``procs`` that run: a zombie (ended, but not yet reaped by an init that is slow to
    reap adopted orphans) has ended."""
    running = []
    for proc in procs:
        try:
            if proc.status() != psutil.STATUS_ZOMBIE:
                running.append(proc)
        except psutil.NoSuchProcess:
            pass
    return running


def wait_ended(procs: list[psutil.Process], timeout_s: float) -> list[psutil.Process]:
    """Wait up to ``timeout_s`` for ``procs`` to end; returns those still running then."""
    deadline = time.monotonic() + timeout_s
    while (running := still_running(procs)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return running
