"""Independent seeded runs of a test spread over the machine's cores.

A study of many seeded simulator runs (the honesty tests) is pure computation, one run not
depending on another; in fresh interpreter processes (``spawn``: nothing of the test process,
its threads or its event loops is inherited) they take a fraction of the wall time. The results
come back in the order of the arguments, as :func:`map` would give them.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor


def map_in_processes(fn: Callable, items: Iterable) -> list:
    """``[fn(item) for item in items]``, computed in up to one process per core. ``fn`` must be a
    module-level function of an importable module (tests.…), ``items`` and results picklable."""
    items = list(items)
    workers = min(len(items), os.cpu_count() or 1)
    if workers <= 1:
        return [fn(item) for item in items]
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(pool.map(fn, items))
