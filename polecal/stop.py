"""SIGINT (Ctrl-C) and SIGTERM as a request to stop at a clean point, not an exception wherever the
command happens to be: a logger finalises its file, ``polecal fuse`` ends its input there and closes
every output at the same fused sample (issue 9's standard: nothing already written is lost)."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable

__all__ = ["install_stop_signals"]


def install_stop_signals(stop: threading.Event, *, again_interrupts: bool = False) -> Callable[[], None]:
    """SIGINT and SIGTERM set ``stop``; with ``again_interrupts``, a second Ctrl-C once ``stop`` is set
    raises :class:`KeyboardInterrupt` (the user does not want to wait for the clean stop). A signal
    the process inherited as ignored (``command &`` in a script) stays ignored, as Python leaves it.
    Returns a function that puts the previous handlers back. Call from the main thread."""

    def handler(signum, _frame) -> None:
        if again_interrupts and signum == signal.SIGINT and stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)
                if signal.getsignal(sig) is not signal.SIG_IGN}

    def restore() -> None:
        for sig, old in previous.items():
            signal.signal(sig, old)

    return restore
