"""Fusion: motion-delta accuracy against the baselines, offline throughput and memory, live latency (issue 6).

1. Error table — simulated dives (fusion.sim, reference noise levels, true mount and the true
   constant gyro bias as the alignment prior) with pole flex 0.1–0.5° RMS at 1–5 Hz and the
   ``dive`` preset, several seeds: 3-D RMS of the Δv_b error (m/s) after a 60 s start-up, for
   no correction, gyro-only, accelerometer-only, dolfyn-style, ``seed`` (forward and smoothed)
   and ``full`` (forward and smoothed); the NEES of ``full``. Targets: ``full`` smoothed ≤ 5 % of
   the uncorrected error and ≤ half the best of gyro-only, dolfyn-style and ``seed``; ``full``
   forward ≤ 3 mm/s on ``dive``.
2. Offline throughput and peak memory: 12 hours at 100 Hz streamed through
   :func:`fusion.filters.iter_offline` (three forward passes and the fixed-lag RTS smoother) in
   chunks from a generator — a simulated 1-hour dive played 12 times back to back (each join
   is a jump in every signal: the monitor catches it and the filter restarts its covariance).
   Baseline in the same process, the same number of tries (``TRIES``, interleaved, best kept):
   filterpy's ``KalmanFilter`` — the textbook filter a user would pick — with the ``full`` model's
   dimensions and matrices (12 states, 6 measurements; F = expm(F_c dt), Q = Q_c dt, H, R, P0 of
   :attr:`linear`), ``predict`` + ``update`` per sample on ``FILTERPY_SAMPLES`` samples (its rate
   does not depend on the values; it keeps no smoother, no flex terms, no monitor).
3. Live latency: :class:`fusion.filters.live.LiveFilter` per GX3 sample, ``step`` and ``step_many``
   on bursts of 5 (one PHINS epoch's worth). Baselines in the same process, on as many samples:
   filterpy's ``KalmanFilter`` as above (``predict`` + ``update``), and the offline forward filter
   fed one sample at a time (the per-sample path polecal's live filter took before).

Full: 600 s error runs on the whole grid, seeds 1–3, a 12-hour stream, 10 000 live samples;
``--quick``: 300 s runs on 3 grid points and the dive preset, seed 1, 6 × 10 min, 2000 samples.
"""

from __future__ import annotations

import os
import time
import tracemalloc

import numpy as np
from scipy.linalg import expm
from scipy.stats import chi2

from bench.common import Report, Result, best_times, max_rss_bytes
from fusion.compare import baselines
from fusion.filters import EngineOptions, build_model, iter_offline, make_filter, run_offline
from fusion.filters.engine import ForwardFilter, make_result
from fusion.model.inputs import FIELDS, FusionInputs
from tests.fusion.filters.test_fusion_cases import make_case

TRIES = 3
"""Tries of the throughput measurement, polecal's and filterpy's alike."""
FILTERPY_SAMPLES = 20_000
FLEX_GRID = [(0.1, 1.0), (0.1, 3.0), (0.1, 5.0), (0.3, 1.0), (0.3, 3.0), (0.3, 5.0), (0.5, 1.0), (0.5, 3.0),
             (0.5, 5.0)]
SEEDS = (1, 2, 3)
METHODS = ("none", "gyro", "accel", "dolfyn", "seed fwd", "seed smooth", "full fwd", "full smooth")


def _nees(case, dv: np.ndarray, cov: np.ndarray) -> tuple[float, float]:
    """Time-averaged NEES of Δv and the fraction of samples inside the per-sample 95 % χ²₃ interval."""
    keep = case.keep
    e = dv[keep] - case.dv_true[keep]
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov[keep]), e)
    lo, hi = chi2.ppf([0.025, 0.975], 3)
    return float(nees.mean()), float(np.mean((nees >= lo) & (nees <= hi)))


def evaluate(case) -> dict[str, float]:
    """Error of every method on one case (and the full model's NEES)."""
    inp, geo = case.inputs, case.geometry
    seed = run_offline(inp, "seed", geo, case.noise)
    full = run_offline(inp, "full", geo, case.noise)
    row = {
        "none": case.rms(baselines.no_correction(inp)),
        "gyro": case.rms(baselines.gyro_only(inp, geo)),
        "accel": case.rms(baselines.accel_only(inp, geo)),
        "dolfyn": case.rms(baselines.dolfyn_delta_v(inp, geo)),
        "seed fwd": case.rms(seed.dv_b_forward_mps),
        "seed smooth": case.rms(seed.dv_b_mps),
        "full fwd": case.rms(full.dv_b_forward_mps),
        "full smooth": case.rms(full.dv_b_mps),
    }
    row["nees fwd"], row["in95 fwd"] = _nees(case, full.dv_b_forward_mps, full.cov_dv_b_forward)
    row["nees smooth"], row["in95 smooth"] = _nees(case, full.dv_b_mps, full.cov_dv_b)
    return row


def error_table(quick: bool) -> list[tuple[str, dict[str, float]]]:
    grid = FLEX_GRID[::4] if quick else FLEX_GRID
    seeds = SEEDS[:1] if quick else SEEDS
    duration = 300.0 if quick else 600.0
    rows = []
    for rms_deg, hz in grid:
        for seed in seeds:
            rows.append((f"flex {rms_deg}° @ {hz:g} Hz, seed {seed}",
                         evaluate(make_case("dive", duration, seed, flex_rms_deg=rms_deg, flex_hz=hz))))
    for seed in seeds:
        rows.append((f"dive preset, seed {seed}", evaluate(make_case("dive", duration, seed))))
    return rows


def _tiles(tile: FusionInputs, repeats: int, chunk: int):
    """``repeats`` copies of ``tile`` back to back in time, in chunks (views plus a shifted clock)."""
    span = tile.t_s[-1] - tile.t_s[0] + float(np.median(np.diff(tile.t_s)))
    for k in range(repeats):
        for start in range(0, len(tile), chunk):
            part = tile.slice(start, min(start + chunk, len(tile)))
            yield FusionInputs(**{name: (getattr(part, name) + k * span if name == "t_s" else getattr(part, name))
                                  for name in FIELDS})


def textbook_filter(case):
    """filterpy's ``KalmanFilter`` with the ``full`` model's dimensions and matrices (module docstring)."""
    from filterpy.kalman import KalmanFilter

    lin = build_model("full", case.geometry, case.noise, 0.01).linear
    n, m = lin.F.shape[0], lin.H.shape[0]
    kf = KalmanFilter(dim_x=n, dim_z=m)
    kf.F, kf.Q, kf.H, kf.R, kf.P = expm(lin.F * lin.dt), lin.Qc * lin.dt, lin.H, lin.R, lin.P0.copy()
    z = np.random.default_rng(0).multivariate_normal(np.zeros(m), lin.R, FILTERPY_SAMPLES)
    return kf, z


def throughput(quick: bool) -> tuple[float, float, tuple[float, float], int, list]:
    """(samples/s of polecal, samples/s of filterpy's KalmanFilter, peak traced bytes of a 1-tile and
    of the full stream, samples, divergence events) of the 12-hour stream (1 hour when quick).
    Timed as is, then run again under tracemalloc for the peak memory (tracing slows the
    allocations down, so it is kept out of the timing)."""
    case = make_case("dive", 600.0 if quick else 3600.0, 1)
    repeats = 6 if quick else 12
    tile, geo, noise = case.inputs, case.geometry, case.noise
    kf, z = textbook_filter(case)
    del case
    counted: list = []

    def stream(n: int) -> None:
        count, events = 0, []
        for part in iter_offline(_tiles(tile, n, 131_072), "full", geo, noise, lag_s=300.0):
            count += len(part)
            events.extend(e for e in part.events if e.kind == "divergence")
        counted[:] = [count, events]

    def textbook() -> None:
        for row in z:
            kf.predict()
            kf.update(row)

    best = best_times({"polecal": lambda: stream(repeats), "filterpy": textbook}, TRIES)
    count, events = counted
    peaks = []
    for n in (1, repeats):  # the peak should not grow with the length of the log
        tracemalloc.start()
        stream(n)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    return count / best["polecal"], len(z) / best["filterpy"], (float(peaks[0]), float(peaks[1])), count, events


def _samples(inputs: FusionInputs, n: int):
    for k in range(n):
        yield {name: getattr(inputs, name)[k] for name in FIELDS}


def _stats(values: np.ndarray) -> tuple[float, float, float]:
    """Median, 99th percentile and maximum."""
    return float(np.median(values)), float(np.percentile(values, 99)), float(values.max())


def _offline_per_sample(case, n: int) -> np.ndarray:
    """Baseline: the offline forward filter fed one sample at a time — a validated one-row
    :class:`FusionInputs`, :meth:`ForwardFilter.process` (exact mode, linearised at the previous
    estimate: the live filter's arithmetic) and :func:`make_result` — the per-sample path the live
    filter took before it was made lean. Wall time (s) per sample."""
    model = build_model("full", case.geometry, case.noise, 0.01)
    forward = ForwardFilter(model, EngineOptions(converge_tol=0.0))
    inp = case.inputs
    times = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        chunk = FusionInputs(**{name: getattr(inp, name)[k:k + 1] for name in FIELDS})
        make_result(model, chunk, forward.process(chunk, None if forward.x is None else forward.x[None]))
        times[k] = time.perf_counter() - t0
    return times


def live(quick: bool) -> dict[str, tuple[float, float, float]]:
    """Live filter (``full``, 100 Hz dive) per GX3 sample: ``step`` one at a time, and ``step_many``
    on bursts of 5 (what one 20 Hz PHINS epoch releases) — per-sample cost (burst / 5) and the
    burst (the wait of its last sample); wall and thread-CPU seconds, (median, p99, max) each; the
    baselines (filterpy, offline per sample) on as many samples; the load average meanwhile. The
    first 200 samples are left out."""
    case = make_case("dive", 120.0, 2)
    n = min(2000 if quick else 10_000, len(case.inputs))
    samples = list(_samples(case.inputs, n))
    load = [os.getloadavg()[0]]
    out: dict[str, tuple[float, float, float]] = {}
    filt = make_filter("full", case.geometry, case.noise, dt=0.01)
    wall, cpu = np.empty(n), np.empty(n)
    for k, sample in enumerate(samples):
        t0, c0 = time.perf_counter(), time.thread_time()
        filt.step(sample)
        wall[k], cpu[k] = time.perf_counter() - t0, time.thread_time() - c0
    out["step"], out["step cpu"] = _stats(wall[200:]), _stats(cpu[200:])
    load.append(os.getloadavg()[0])
    filt = make_filter("full", case.geometry, case.noise, dt=0.01)
    bursts = range(0, n - 4, 5)
    wall, cpu = np.empty(len(bursts)), np.empty(len(bursts))
    for j, k in enumerate(bursts):
        t0, c0 = time.perf_counter(), time.thread_time()
        filt.step_many(samples[k:k + 5])
        wall[j], cpu[j] = time.perf_counter() - t0, time.thread_time() - c0
    out["burst"], out["burst cpu"] = _stats(wall[40:]), _stats(cpu[40:])
    out["burst per sample"], out["burst per sample cpu"] = _stats(wall[40:] / 5), _stats(cpu[40:] / 5)
    load.append(os.getloadavg()[0])
    out["offline per sample"] = _stats(_offline_per_sample(case, n)[200:])
    load.append(os.getloadavg()[0])
    kf, z = textbook_filter(case)
    wall = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        kf.predict()
        kf.update(z[k % len(z)])
        wall[k] = time.perf_counter() - t0
    out["filterpy per sample"] = _stats(wall[200:])
    load.append(os.getloadavg()[0])
    out["load"] = (min(load), float(np.mean(load)), max(load))
    return out


def live_markdown(lat: dict[str, tuple[float, float, float]]) -> list[str]:
    """The "Live latency" part of the results (ms)."""
    def row(name: str, key: str) -> str:
        med, p99, worst = (1e3 * v for v in lat[key])
        cpu = lat.get(key + " cpu")
        cpu_cell = "" if cpu is None else f"{1e3 * cpu[0]:.3f} / {1e3 * cpu[1]:.3f}"
        return f"| {name} | {med:.3f} | {p99:.3f} | {worst:.2f} | {cpu_cell} |"

    fast = lat["burst per sample"][0]
    lo, mean, hi = lat["load"]
    return ["### Live latency (full, per GX3 sample)", "",
            "Wall time (perf counter) and the calling thread's CPU time, the first 200 samples left out; "
            f"load average {lo:.1f}–{hi:.1f} (mean {mean:.1f}) during the run.", "",
            "| path | median ms | p99 ms | max ms | CPU median / p99 ms |",
            "|---|---|---|---|---|",
            row("`step_many`, bursts of 5: per sample", "burst per sample"),
            row("`step_many`, bursts of 5: whole burst", "burst"),
            row("`step`, one sample", "step"),
            row("baseline: filterpy `KalmanFilter` predict + update", "filterpy per sample"),
            row("baseline: offline forward filter per sample", "offline per sample"),
            "",
            f"Per sample in bursts of 5: ×{lat['filterpy per sample'][0] / fast:.2f} filterpy's rate, "
            f"×{lat['offline per sample'][0] / fast:.1f} the offline per-sample path (target: median ≤ 0.15 ms, "
            "p99 ≤ 1 ms; a burst of 5 well within 5 ms).", ""]


def _markdown(rows, thr, lat, quick: bool) -> str:
    rate, textbook, peak, count, events = thr
    repeats = 6 if quick else 12
    out = ["### Δv_b error, 3-D RMS after a 60 s start-up (mm/s)", "",
           "`seed` and `full` with their defaults (α from 10, R × 1.5, adapted); smoothed = RTS.", "",
           "| case | " + " | ".join(METHODS) + " | full/none | full/best | NEES fwd (in 95 %) "
           "| NEES smooth (in 95 %) |",
           "|---|" + "---|" * (len(METHODS) + 4)]
    ok = True
    for name, r in rows:
        best = min(r["gyro"], r["dolfyn"], r["seed fwd"], r["seed smooth"])
        ratio_none, ratio_best = r["full smooth"] / r["none"], r["full smooth"] / best
        flex = name.startswith("flex")
        ok &= (not flex) or (ratio_none <= 0.05 and ratio_best <= 0.5)
        ok &= flex or r["full fwd"] <= 3e-3
        cells = " | ".join(f"{1e3 * r[m]:.2f}" for m in METHODS)
        out.append(f"| {name} | {cells} | {100 * ratio_none:.1f} % | {100 * ratio_best:.0f} % | "
                   f"{r['nees fwd']:.2f} ({100 * r['in95 fwd']:.0f} %) | "
                   f"{r['nees smooth']:.2f} ({100 * r['in95 smooth']:.0f} %) |")
    hours = "6 × 10 min" if quick else "12 h"
    out += ["", f"Targets (flex rows: full smoothed ≤ 5 % of none and ≤ 50 % of the best of gyro, dolfyn, "
                 f"seed; dive rows: full forward ≤ 3 mm/s): {'all met' if ok else 'NOT all met'}. "
                 "NEES of a consistent 3-D estimate averages 3; 95 % of samples fall inside the per-sample "
                 "χ²₃ interval.", "",
            f"### Offline throughput, {hours} at 100 Hz (full, 3 passes + fixed-lag RTS smoother, lag 300 s)", "",
            f"- {count:,} samples: {rate:,.0f} samples/s, best of {TRIES} (target ≥ 200 000); filterpy "
            f"`KalmanFilter` (predict + update, same dimensions) {textbook:,.0f} samples/s, best of {TRIES}",
            f"- peak traced memory of the fusion (tracemalloc): {peak[1] / 2**20:.0f} MB for the whole stream, "
            f"{peak[0] / 2**20:.0f} MB for one tile (×{peak[1] / peak[0]:.1f} for ×{repeats} the samples); "
            f"process peak RSS {max_rss_bytes() / 2**20:.0f} MB "
            "(includes the simulated tile and the error-table runs)",
            f"- divergence restarts at the tile joins (each a jump in every signal): {len(events)}",
            "",
            *live_markdown(lat)]
    return "\n".join(out)


def run(quick: bool = False) -> Report:
    rows = error_table(quick)
    thr = throughput(quick)
    lat = live(quick)
    rate, textbook, peak, count, _ = thr
    results = []
    for name, r in rows:
        best = min(r["gyro"], r["dolfyn"], r["seed fwd"], r["seed smooth"])
        results.append(Result(f"Δv err full smoothed, {name}", 1e3 * r["full smooth"], "mm/s", baseline=1e3 * best,
                              target="≤ 5 % of none, ≤ 50 % of best" if name.startswith("flex")
                              else "full fwd ≤ 3 mm/s",
                              note=f"baseline: best of gyro, dolfyn, seed; none {1e3 * r['none']:.1f}, "
                                   f"gyro {1e3 * r['gyro']:.1f}, dolfyn {1e3 * r['dolfyn']:.1f}, "
                                   f"seed {1e3 * r['seed smooth']:.1f}, full fwd {1e3 * r['full fwd']:.2f}"))
    results.append(Result("offline fusion (12 h stream)" if not quick else "offline fusion (6 × 10 min)", rate,
                          "samples/s", baseline=textbook, target="≥ 200 000 samples/s", tries=TRIES,
                          note=f"baseline: filterpy KalmanFilter predict + update; {count} samples, peak "
                               f"{peak[1] / 2**20:.0f} MB traced ({peak[0] / 2**20:.0f} MB for one tile)"))
    per, burst = lat["burst per sample"], lat["burst"]
    for key, label in (("filterpy per sample", "filterpy KalmanFilter predict + update"),
                       ("offline per sample", "offline forward filter per sample")):
        base = lat[key]
        results.append(Result(f"live per sample, step_many bursts of 5 vs {key.split()[0]}", 1.0 / per[0],
                              "samples/s", baseline=1.0 / base[0], target="median ≤ 0.15 ms, p99 ≤ 1 ms",
                              note=f"median {1e3 * per[0]:.3f} ms, p99 {1e3 * per[1]:.3f} ms; baseline: {label}, "
                                   f"median {1e3 * base[0]:.3f} ms (median of each sample's time)"))
    results.append(Result("live burst of 5 (last sample's wait)", 1e3 * burst[0], "ms", target="≤ 5 ms",
                          note=f"p99 {1e3 * burst[1]:.2f} ms, max {1e3 * burst[2]:.2f} ms; load {lat['load'][1]:.1f}"))
    return Report(results, _markdown(rows, thr, lat, quick))
