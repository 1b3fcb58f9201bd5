"""Timing, memory and reporting helpers shared by the benchmarks."""

from __future__ import annotations

import resource
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class Result:
    """One benchmark line: a throughput (or time) of polecal and of a baseline."""

    name: str
    value: float
    unit: str
    baseline: float | None = None
    target: str = ""
    note: str = ""

    def line(self) -> str:
        ratio = f"  ×{self.value / self.baseline:,.1f} vs baseline ({self.baseline:,.0f} {self.unit})" \
            if self.baseline else ""
        target = f"  [target {self.target}]" if self.target else ""
        note = f"  ({self.note})" if self.note else ""
        return f"{self.name:<48} {self.value:>14,.1f} {self.unit}{ratio}{target}{note}"


def best_time(fn: Callable[[], object], repeat: int = 3, clock: Callable[[], float] = time.perf_counter) -> float:
    """Shortest time of ``repeat`` calls of ``fn`` (s) by ``clock`` (default: wall time)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return best


def best_cpu_time(fn: Callable[[], object], repeat: int = 3) -> float:
    """Fewest CPU seconds of this process over ``repeat`` calls of ``fn`` (robust on a shared machine)."""
    return best_time(fn, repeat, time.process_time)


def peak_python_memory(fn: Callable[[], object]) -> tuple[object, float]:
    """Result of ``fn`` and the peak memory it allocated through Python/numpy (bytes)."""
    tracemalloc.start()
    try:
        out = fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return out, float(peak)


def max_rss_bytes() -> float:
    """Peak resident set size of this process so far (bytes, Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0


def report(results: list[Result]) -> None:
    for r in results:
        print(r.line(), flush=True)
