"""`polecal fuse`: throughput and peak memory against the log's duration (issue 6 §4).

Input: simulated ``dive`` runs (seed 7, 100 Hz GX3, 20 Hz Std Bin PHINS, 16 Hz ADV) written as
raw-channel logs by :func:`polecal.sim_log.write_sim_log`, of 20 min, 1 h (issue 17's target) and 2 h
(``--quick``: 10 min). Each measurement runs in a fresh child process, so its peak RSS (``ru_maxrss``,
interpreter and imports included) is its own:

* ``polecal fuse LOG --out FUSED.mcap`` — windowed reading with the batch decoders, full
  model, fixed-lag smoother, current, MCAP output; reading and writing in two child processes
  (:mod:`fusion.offline.fuse_log`);
* throughput baseline, timed in the same benchmark run: the previous pipeline of the same
  command — the live stream decoders fed read by read (``iter_log_windows(batch=False)``),
  ``json.dumps`` per message, read and written in the fusing process;
* I/O floor (issue 17): reading every message of LOG with the plain ``mcap`` reader plus writing
  every message of FUSED.mcap (held in memory first) with the plain ``mcap`` Writer (zstd, its
  default chunks), timed in a child; the issue's target is ``polecal fuse`` ≤ 0.75 × this floor
  (a ratio ≥ 1.33 below, as throughputs);
* the same comparison in CPU seconds (``time.process_time``, the fuse's child processes
  included through ``RUSAGE_CHILDREN``), which the load of a shared machine distorts far less
  than wall time;
* memory baseline: the in-memory path on the same log — :func:`acq.log.arrays.load_log_arrays`,
  :func:`fusion.model.inputs.align_inputs`, :func:`fusion.filters.run_offline` (exact RTS) and
  :func:`fusion.product.current.current_ned`, without writing anything.

Throughput is GX3 samples per wall-clock second of the whole command (start-up included).
Each command runs :data:`TRIES` times, interleaved with the others, and its best try is kept
(polecal and the baselines alike).
Bounded memory shows as a peak RSS that stays flat from 20 min to 2 h, where the in-memory
path grows with the duration; the child processes' largest peak RSS is reported beside it
(``RUSAGE_CHILDREN``: forked, it counts the pages shared with the parent again).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.common import Result

_FUSE = """
import json, resource, sys, time
t, cpu = time.perf_counter(), time.process_time()
if sys.argv[3] == "previous":  # the pipeline before the batch decoders (see the module docstring)
    import acq.log.writer, fusion.offline.fuse_log, fusion.offline.fused_log
    from acq.log.windows import iter_log_windows
    fusion.offline.fuse_log.iter_log_windows = lambda *a, **k: iter_log_windows(*a, **{**k, "batch": False,
                                                                              "background": False})
    fusion.offline.fuse_log.FusedLogWriter = lambda out, background, **kw: fusion.offline.fused_log.FusedLogWriter(
        out, background=False, **kw)
    fusion.offline.fused_log.json_rows = lambda names, columns: [
        acq.log.writer._json_bytes(dict(zip(names, row, strict=True)))
        for row in zip(*[c.tolist() for c in columns], strict=True)]
from polecal.cli import main
code = main(["fuse", sys.argv[1], "--out", sys.argv[2]])
wall = time.perf_counter() - t
children = resource.getrusage(resource.RUSAGE_CHILDREN)
cpu = time.process_time() - cpu + children.ru_utime + children.ru_stime
print(json.dumps({"code": code, "wall_s": wall, "cpu_s": cpu,
                  "rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                  "child_rss": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024}))
"""

_MEMORY = """
import json, resource, sys, time
t = time.perf_counter()
from acq.log.arrays import load_log_arrays
from calib.config import load_config
from fusion.product.current import current_ned
from fusion.filters import run_offline
from fusion.model.inputs import Geometry, align_inputs
from fusion.model.noise import ImuNoise
a = load_log_arrays(sys.argv[1])
config = load_config()
geometry = Geometry.from_config(config)
inputs = align_inputs(a.gx3, a.phins)
result = run_offline(inputs, "full", geometry, ImuNoise.from_config(config))
current_ned(result, inputs.q_b_to_w, a.adv, geometry.q_b_to_adv)
wall = time.perf_counter() - t
print(json.dumps({"code": 0, "wall_s": wall, "rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                  "samples": len(result)}))
"""

_FLOOR = """
import json, sys, time
from mcap.reader import make_reader
from mcap.writer import Writer
log, fused, out = sys.argv[1:4]
t, cpu = time.perf_counter(), time.process_time()
with open(log, "rb") as f:
    n_in = sum(1 for _ in make_reader(f).iter_messages())
read_s, read_cpu = time.perf_counter() - t, time.process_time() - cpu
with open(fused, "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    messages = [(m.channel_id, m.log_time, m.publish_time, m.data) for _, _, m in reader.iter_messages()]
t, cpu = time.perf_counter(), time.process_time()
with open(out, "wb") as f:
    writer = Writer(f)
    writer.start()
    schemas = {i: writer.register_schema(s.name, s.encoding, s.data) for i, s in summary.schemas.items()}
    channels = {i: writer.register_channel(c.topic, c.message_encoding, schemas.get(c.schema_id, 0))
                for i, c in summary.channels.items()}
    for channel, log_time, publish_time, data in messages:
        writer.add_message(channels[channel], log_time, data, publish_time)
    writer.finish()
write_s, write_cpu = time.perf_counter() - t, time.process_time() - cpu
print(json.dumps({"read_s": read_s, "write_s": write_s, "read_cpu_s": read_cpu, "write_cpu_s": write_cpu,
                  "wall_s": read_s + write_s, "cpu_s": read_cpu + write_cpu, "n_in": n_in, "n_out": len(messages)}))
"""

_MAKE = """
import sys
from fusion.sim import simulate
from polecal.sim_log import write_sim_log
write_sim_log(simulate("dive", float(sys.argv[1]), 7), sys.argv[2], phins_protocol="stdbin", overwrite=True)
"""


def _child(script: str, *args) -> dict:
    out = subprocess.run([sys.executable, "-c", script, *map(str, args)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


TRIES = 3
"""Tries of every command, interleaved (memory path, previous pipeline, fuse, floor; then again), so that
the machine's load drifting over minutes hits them alike; the best wall and the best CPU time of each are
kept, and the largest peak RSS."""


def _tries(log: Path, tmp: str, tries: int) -> dict[str, dict]:
    """Each command's runs on ``log``, interleaved: name → {"wall_s", "cpu_s", …: best of ``tries``}."""
    runs: dict[str, list[dict]] = {"base": [], "previous": [], "fused": [], "floor": []}
    for _ in range(tries):
        runs["base"].append(_child(_MEMORY, log))
        runs["previous"].append(_child(_FUSE, log, Path(tmp) / "fused.mcap", "previous"))
        runs["fused"].append(_child(_FUSE, log, Path(tmp) / "fused.mcap", "batch"))
        runs["floor"].append(_child(_FLOOR, log, Path(tmp) / "fused.mcap", Path(tmp) / "plain.mcap"))
    return {name: _best(tried) for name, tried in runs.items()}


def _best(tried: list[dict]) -> dict:
    """The fastest try's figures, with the least CPU time and the largest peak RSS of all tries."""
    best = dict(min(tried, key=lambda r: r["wall_s"]))
    for key, pick in (("cpu_s", min), ("rss", max), ("child_rss", max)):
        if key in best:
            best[key] = pick(r[key] for r in tried)
    return best


def run(quick: bool = False) -> list[Result]:
    durations = (600.0,) if quick else (1200.0, 3600.0, 7200.0)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for duration in durations:
            log = Path(tmp) / f"dive{duration:.0f}.mcap"
            subprocess.run([sys.executable, "-c", _MAKE, str(duration), str(log)], check=True)
            best = _tries(log, tmp, TRIES)
            base, previous, fused, floor = best["base"], best["previous"], best["fused"], best["floor"]
            n = base["samples"]
            label = f"{duration / 60:.0f} min"
            results.append(Result(f"fuse {label} log: throughput", n / fused["wall_s"], "samples/s",
                                  baseline=n / previous["wall_s"], target="≥ 4× (35 000 samples/s)",
                                  note="baseline: previous pipeline (stream decoders, json.dumps, one process)",
                                  tries=TRIES))
            results.append(Result(f"fuse {label} log: against the mcap read + write floor", n / fused["wall_s"],
                                  "samples/s", baseline=n / floor["wall_s"], target="≥ 1.33 (fuse ≤ 0.75 × the floor)",
                                  note=f"floor: mcap reader {floor['read_s']:.1f} s for {floor['n_in']:,} messages"
                                       f" + Writer {floor['write_s']:.1f} s for {floor['n_out']:,}; fuse "
                                       f"{fused['wall_s']:.1f} s incl. start-up", tries=TRIES))
            results.append(Result(f"fuse {label} log: CPU time against the mcap read + write floor",
                                  n / fused["cpu_s"], "samples/CPU s", baseline=n / floor["cpu_s"],
                                  target="≥ 1.33 (fuse ≤ 0.75 × the floor)",
                                  note=f"CPU seconds (process_time, child processes included), robust to the "
                                       f"machine's load: fuse {fused['cpu_s']:.1f} s (its floor ratio "
                                       f"{fused['cpu_s'] / floor['cpu_s']:.2f} × the floor), floor: reader "
                                       f"{floor['read_cpu_s']:.1f} s + Writer {floor['write_cpu_s']:.1f} s",
                                  tries=TRIES))
            results.append(Result(f"fuse {label} log: in-memory path", n / base["wall_s"], "samples/s",
                                  note="load_log_arrays + run_offline, no output", tries=TRIES))
            results.append(Result(f"fuse {label} log: peak RSS", fused["rss"] / 2**20, "MiB",
                                  baseline=base["rss"] / 2**20,
                                  note=f"baseline: in-memory; largest child {fused['child_rss'] / 2**20:.0f} MiB, "
                                       f"previous pipeline {previous['rss'] / 2**20:.0f} MiB; the largest of "
                                       f"{TRIES} tries each", tries=TRIES))
            log.unlink()
    return results


if __name__ == "__main__":  # pragma: no cover
    from bench.common import report

    report(run("--quick" in sys.argv))
