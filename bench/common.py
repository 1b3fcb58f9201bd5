"""Timing, memory and reporting helpers shared by the benchmarks.

Fair timing (:func:`best_times`): polecal and every baseline of a measurement are timed with
the same number of tries, interleaved (A, B, C, A, B, C, …) so that a burst of load from other
jobs hits them alike, and the best try of each is kept. :class:`Result` says how many tries.

Reporting (:func:`write_section`): each benchmark's section of bench/RESULTS.md is written by
the benchmark itself — date, machine, the exact command, the benchmark's docstring (workload
and baselines) and its results — between ``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->``;
the summary table at the top of the file is rebuilt from the results of every written section.
A benchmark whose results need tables returns a :class:`Report` (its results and the markdown of
the tables), which goes into its section too. Nothing in a written section is edited by hand: run
the benchmark again.
"""

from __future__ import annotations

import datetime
import inspect
import json
import os
import platform
import re
import resource
import sys
import time
import tracemalloc
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

RESULTS = Path(__file__).with_name("RESULTS.md")
"""The results file the benchmarks write."""


@dataclass
class Result:
    """One benchmark line: a throughput (or time) of polecal and of a baseline, and the number of
    tries each was timed with (the best kept)."""

    name: str
    value: float
    unit: str
    baseline: float | None = None
    target: str = ""
    note: str = ""
    tries: int | None = None

    def ratio(self) -> str:
        return f"×{self.value / self.baseline:,.2f}" if self.baseline else ""

    def line(self) -> str:
        ratio = f"  {self.ratio()} vs baseline ({_number(self.baseline, self.unit)})" if self.baseline else ""
        target = f"  [target {self.target}]" if self.target else ""
        tries = f"  best of {self.tries}" if self.tries else ""
        note = f"  ({self.note})" if self.note else ""
        return f"{self.name:<48} {self.value:>14,.1f} {self.unit}{ratio}{target}{tries}{note}"


@dataclass
class Report:
    """What a benchmark's ``run`` may return instead of its bare results: the results and the
    markdown of the tables that give them in full (headings ``###``), put into its section."""

    results: list[Result]
    markdown: str = ""


def unpack(out: Report | list[Result]) -> tuple[list[Result], str]:
    """(results, tables markdown) of what a benchmark's ``run`` returned."""
    return (out.results, out.markdown) if isinstance(out, Report) else (list(out), "")


def best_times(fns: Mapping[str, Callable[[], object]], tries: int = 3,
               clock: Callable[[], float] = time.perf_counter) -> dict[str, float]:
    """Shortest time (s, by ``clock``) of each of ``fns`` over ``tries`` tries, the tries of all
    of them interleaved: every callable — polecal's and the baselines' — gets the same number."""
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(tries):
        for name, fn in fns.items():
            t0 = clock()
            fn()
            best[name] = min(best[name], clock() - t0)
    return best


def best_cpu_times(fns: Mapping[str, Callable[[], object]], tries: int = 3) -> dict[str, float]:
    """:func:`best_times` in CPU seconds of this process (one core's work on a shared machine)."""
    return best_times(fns, tries, time.process_time)


def best_time(fn: Callable[[], object], repeat: int = 3, clock: Callable[[], float] = time.perf_counter) -> float:
    """Shortest time of ``repeat`` calls of ``fn`` (s). Time polecal and its baselines together
    with :func:`best_times` instead, so that they get the same tries."""
    return best_times({"fn": fn}, repeat, clock)["fn"]


def best_cpu_time(fn: Callable[[], object], repeat: int = 3) -> float:
    """Fewest CPU seconds of this process over ``repeat`` calls of ``fn`` (see :func:`best_time`)."""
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


PACKAGES = ("acq", "calib", "fusion", "polecal")


def byte_compile_sources() -> None:
    """Byte-compile polecal's packages in this checkout (``__pycache__``, ignored by git), as
    ``pip install`` does for a user's copy, so that the commands the benchmarks run start as an
    installed polecal does: a machine with ``PYTHONDONTWRITEBYTECODE`` set (this one) compiled
    every module from source at each start instead — 0.25–0.35 s of a ``polecal fuse`` — while the
    baselines (mcap, pynmea2, filterpy, dolfyn) start from the bytecode of their installation."""
    import compileall

    root = Path(__file__).resolve().parent.parent
    for package in PACKAGES:
        compileall.compile_dir(root / package, quiet=1)


def report(results: list[Result]) -> None:
    for r in results:
        print(r.line(), flush=True)


def machine() -> str:
    """CPU model and count, memory, Python and numpy versions, load average now."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        memory = f", {os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.0f} GiB"
    except (ValueError, OSError):
        memory = ""
    import numpy

    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return (f"{os.cpu_count()} × {cpu}{memory}; Python {platform.python_version()}, numpy {numpy.__version__}; "
            f"load average {load} (1, 5, 15 min) when the results were written")


def _description(module) -> str:
    doc = inspect.getdoc(module) or ""
    return doc.strip()


HEADER = """# polecal benchmark results

Written by the benchmarks, not by hand: `python -m bench NAME` runs `bench/bench_NAME.py` and
replaces its section below (between `<!-- bench:NAME -->` markers) with the date, the machine,
the exact command, the benchmark's description (its docstring: workload, baselines, targets) and
its results; the summary is rebuilt from every such section. polecal and each baseline run in
the same process with the same number of tries. A section without markers was written before
the benchmarks wrote this file; the next run of its benchmark replaces it in place.

"""

_SECTION = re.compile(r"<!-- bench:(?P<name>[\w ]+) -->\n.*?<!-- /bench:(?P=name) -->\n", re.S)
_DATA = re.compile(r"<!-- results (?P<json>\[.*?\]) -->")
_SUMMARY_START, _SUMMARY_END = "<!-- bench summary -->\n", "<!-- /bench summary -->\n"


def _number(value: float, unit: str) -> str:
    text = f"{value:,.0f}" if abs(value) >= 1000 else f"{value:.4g}"
    return f"{text} {unit}"


def section_markdown(name: str, module, results: list[Result], command: str, started: float,
                     tables: str = "") -> str:
    """The section of benchmark ``name``: header, docstring, results table, ``tables`` (markdown), raw output."""
    when = datetime.datetime.fromtimestamp(started, datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    rows = ["| measurement | polecal | baseline | ratio | target | tries | note |", "|---|---:|---:|---:|---|---:|---|"]
    for r in results:
        base = _number(r.baseline, r.unit) if r.baseline else ""
        rows.append(f"| {r.name} | {_number(r.value, r.unit)} | {base} | {r.ratio()} | {r.target} | "
                    f"{r.tries or ''} | {r.note.replace('|', '/')} |")
    data = json.dumps([asdict(r) for r in results], ensure_ascii=False)
    return "\n".join([
        f"<!-- bench:{name} -->", f"## `{name}`", "",
        f"Written by `{command}` on {when}, {time.time() - started:.0f} s. Machine: {machine()}.", "",
        _description(module), "", *rows, "", *([tables.strip("\n"), ""] if tables else []),
        "Output:", "", "```", *(r.line() for r in results), "```",
        f"<!-- results {data} -->", f"<!-- /bench:{name} -->", ""])


def _summary(text: str) -> str:
    rows = ["| benchmark | measurement | polecal | baseline (same run) | ratio | target |",
            "|---|---|---:|---:|---:|---|"]
    for m in _SECTION.finditer(text):
        data = _DATA.search(m.group(0))
        for r in (Result(**d) for d in json.loads(data.group("json"))) if data else ():
            if r.baseline or r.target:
                base = _number(r.baseline, r.unit) if r.baseline else ""
                rows.append(f"| `{m.group('name')}` | {r.name} | {_number(r.value, r.unit)} | {base} | {r.ratio()} | "
                            f"{r.target} |")
    return _SUMMARY_START + "\n".join(["## Summary", "", "Rebuilt from the sections below by each benchmark run "
                                       "(bench/common.py); each section gives its date, machine and command.", "",
                                       *rows, ""]) + "\n" + _SUMMARY_END


def _unmarked(name: str) -> re.Pattern:
    """A section of benchmark ``name`` in the format before the markers: from its heading
    (``## `name```, or with spaces for underscores) to the next such heading, marker or the end."""
    heads = "|".join(re.escape(n) for n in dict.fromkeys((name, name.replace("_", " "))))
    return re.compile(rf"^## `(?:{heads})`\n.*?(?=^## `|^<!-- bench|\Z)", re.S | re.M)


def write_section(name: str, module, results: list[Result], command: str, started: float,
                  path: Path = RESULTS, tables: str = "") -> None:
    """Put benchmark ``name``'s section into ``path`` (replacing its last one or its section in the
    format before the markers, else appended after the written sections) and rebuild the header
    and the summary."""
    text = path.read_text() if path.exists() else ""
    at = text.find(_SUMMARY_END)
    body = text[at + len(_SUMMARY_END):] if at >= 0 else text[len(HEADER):] if text.startswith(HEADER) else text
    section = section_markdown(name, module, results, command, started, tables)
    pattern = re.compile(rf"<!-- bench:{re.escape(name)} -->\n.*?<!-- /bench:{re.escape(name)} -->\n", re.S)
    if pattern.search(body):
        body = pattern.sub(lambda _: section, body, count=1)
    elif _unmarked(name).search(body):
        body = _unmarked(name).sub(lambda _: section + "\n", body, count=1)
    else:
        written = list(_SECTION.finditer(body))
        end = written[-1].end() if written else 0
        rest = body[end:].lstrip("\n")
        body = body[:end] + "\n" + section + ("\n" + rest if rest else "")
    body = "\n" + body.lstrip("\n")
    path.write_text(HEADER + _summary(body) + body)


def command_line() -> str:
    """The command as typed: ``python -m bench NAME …``."""
    prog = "python -m bench" if sys.argv and sys.argv[0].endswith("__main__.py") else f"python {sys.argv[0]}"
    return " ".join([prog, *sys.argv[1:]])
