"""A campaign of 4 logs on a local Dask cluster of 2 workers against the same 4 logs fused one by one.

Input: 4 simulated ``dive`` logs (seeds 1–4, 100 Hz GX3, 20 Hz Std Bin PHINS, 16 Hz ADV; 1 hour
each, ``--quick``: 5 min) written by :func:`polecal.sim_log.write_sim_log`. (A cruise's dives are
10–20 hours; with 20-minute logs the cluster's start, its workers' imports and its shutdown — 4.5 s
here — were a quarter of the campaign.) Measured, wall
clock from the command's start to its end (cluster start-up and shutdown included):
``polecal fuse LOG1 … LOG4 --out-dir DIR --workers 2`` (:mod:`polecal.campaign`: one task per
log, each the streaming fusion on one worker — with its reader and writer in child processes
beside it when the machine has 2 CPUs per worker, :func:`polecal.campaign.reads_and_writes_beside`,
else in the worker's process alone; the note says which). Baselines, in the same process: the 4
logs fused one after the other

* with ``polecal fuse LOG --out OUT.mcap``, as a user does today: each run reads and writes in
  two child processes (:mod:`fusion.offline.fuse_log`), so it already keeps part of a second core busy;
* with the same work as a campaign task (:func:`fusion.offline.fuse_log.fuse_log` in one process,
  ``background=False``): the ratio a second worker buys.

All get the same number of tries (1), interleaved. Target (issue 17): the campaign ≥ 1.7 ×
faster than one by one. On a machine whose cores are shared with other jobs the campaign cannot
have its two cores to itself, and the scheduler gives the three processes of a one-by-one run a
larger share than two workers: read the ratios with the load average printed beside them. On
this machine's two cores two fusions at once each take 1.0–1.6 × as long as one alone (two plain
``fuse_log`` processes, no Dask), which bounds any campaign here. The last line prints that bound:
with the cores the workers can keep busy (2 a worker when its tasks read and write beside it, else
1; at most the machine's) busy at the CPU a worker spends on a log (the in-process run's CPU
seconds), a campaign fuses ``busy cores / CPU per log`` logs a second, against one by one's
``1 / wall per log``. Two workers can beat one by one by 1.7 × only where they have 4 cores.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
import time
from pathlib import Path

from bench.common import Result, best_times
from polecal.campaign import core_to_spare, usable_cpus

LOGS = 4
WORKERS = 2


def _make_logs(tmp: Path, duration_s: float) -> list[str]:
    from fusion.sim import simulate
    from polecal.sim_log import write_sim_log

    return [str(write_sim_log(simulate("dive", duration_s, seed), tmp / f"dive{seed}.mcap", phins_protocol="stdbin"))
            for seed in range(1, LOGS + 1)]


def _quiet(argv: list[str]) -> int:
    from polecal.cli import main

    with contextlib.redirect_stderr(io.StringIO()):
        return main(argv)


def run(quick: bool = False) -> list[Result]:
    duration = 300.0 if quick else 3600.0
    tries = 1
    with tempfile.TemporaryDirectory() as tmp:
        logs = _make_logs(Path(tmp), duration)

        def one_by_one() -> None:
            for log in logs:
                if _quiet(["fuse", log, "--out", str(Path(tmp) / "single.mcap")]) != 0:
                    raise RuntimeError(f"polecal fuse {log} failed")

        single_cpu = []

        def single_process() -> None:
            from calib.config import load_config
            from fusion.offline.fuse_log import fuse_log

            cpu = time.process_time()
            for log in logs:
                fuse_log(log, Path(tmp) / "single.mcap", config=load_config(), background=False)
            single_cpu.append(time.process_time() - cpu)

        def campaign() -> None:
            if _quiet(["fuse", *logs, "--out-dir", str(Path(tmp) / "campaign"), "--workers", str(WORKERS)]) != 0:
                raise RuntimeError("the campaign failed")

        t = best_times({"one_by_one": one_by_one, "single_process": single_process, "campaign": campaign}, tries)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    cores = usable_cpus()
    beside = core_to_spare(cores, WORKERS)  # as reads_and_writes_beside decides for WORKERS one-thread workers
    busy = min(cores, 2 * WORKERS if beside else WORKERS)
    tasks = ("each task read and wrote in child processes beside its worker" if beside
             else "each task ran in its worker's process alone (fewer than 2 CPUs a worker)")
    note = f"{LOGS} logs of {duration / 60:g} min; {cores} CPUs, {tasks}; load average {load} at the end"
    rate = LOGS * duration
    return [
        Result(f"campaign, {LOGS} logs on a local cluster of {WORKERS} workers", rate / t["campaign"],
               "s of log per s", baseline=rate / t["one_by_one"], target="≥ 1.7 × one by one",
               note=f"{t['campaign']:.1f} s against {t['one_by_one']:.1f} s one by one; {note}", tries=tries),
        Result(f"campaign, {LOGS} logs, {WORKERS} workers, vs one by one in one process", rate / t["campaign"],
               "s of log per s", baseline=rate / t["single_process"], target="",
               note=f"baseline: one by one in one process, {t['single_process']:.1f} s; {note}", tries=tries),
        Result(f"campaign bound: {busy} cores busy, a worker's CPU per log", busy * rate / min(single_cpu),
               "s of log per s", baseline=rate / t["one_by_one"], target="",
               note=f"no campaign here can beat one by one by more than this ratio: {busy} cores × "
                    f"{t['one_by_one'] / LOGS:.2f} s a log one by one (its reader and writer children already use "
                    f"a second core) / {min(single_cpu) / LOGS:.2f} CPU s a log in one process (a worker's task; "
                    f"cluster start and shutdown not counted); {note}", tries=tries),
    ]
