"""Fusion from an NMEA-only PHINS: derived body rates and specific force against the Std Bin ones (issue 6).

Simulated ``dive`` runs (fusion.sim, reference noise levels, seeds 1–3, 600 s; the alignment is
the simulator's answer key, as in bench/bench_fusion.py). The ``full`` model (fusion.filters.run_offline)
runs twice on the same GX3 samples:

* baseline — Std Bin inputs: the PHINS' own ω_b and f_b (``SimResult.phins``), the packaged noise;
* derived — the same PHINS epochs with rates and specific force removed (NaN, what an NMEA PHINS
  gives), so :func:`fusion.model.inputs.align_inputs` derives them (:mod:`fusion.model.nav_derived`), and the
  noise widened by :func:`fusion.model.nav_derived.derived_noise`; also with the noise *not* widened, to
  show what the widening is for (the NEES).

Errors: 3-D RMS of the Δv_b error after a 60 s start-up (forward filter and RTS-smoothed) and its
NEES (3 when consistent); the 1-minute mean current error (method of bench/bench_current.py);
the RMS errors of the derived ω_b, α_b, f_b against the truth. With the full run, also the whole
raw-channel path: the same run written as a log (``polecal.sim_log.write_sim_log``, NMEA and Std
Bin), read back by :func:`acq.log.arrays.load_log_arrays` (disciplined times, NMEA print
precision), aligned and fused. ``--quick``: seed 1, 300 s. Baseline of each result line: the
Std Bin inputs on the same run.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from acq.log.arrays import load_log_arrays
from bench.bench_current import errors as current_errors
from bench.bench_fusion import _nees
from bench.common import Report, Result
from fusion.filters import run_offline
from fusion.model.deltas import truth_delta_v
from fusion.model.inputs import align_inputs
from fusion.model.nav_derived import derived_noise
from fusion.product.current import current_ned
from fusion.sim.world import World, chunked
from polecal.sim_log import write_sim_log
from tests.fusion.filters.test_fusion_cases import BURN_IN_S, make_case

SEEDS = (1, 2, 3)


def _rms3(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.einsum("ij,ij->i", e, e))))


def strip_rates(nav):
    """``nav`` without body rates and specific force (NaN), as an NMEA PHINS gives it."""
    nan = np.full_like(nav.rates_b_radps, np.nan)
    return dataclasses.replace(nav, rates_b_radps=nan, accel_b_mps2=nan)


def _fused(case, inputs, noise) -> dict[str, float]:
    """Δv errors, NEES and the 1-minute current error of ``full`` on ``inputs`` (same rows as the case's)."""
    res = run_offline(inputs, "full", case.geometry, noise)
    cur = current_ned(res, inputs.q_b_to_w, case.sim.adv, case.geometry.q_b_to_adv,
                      adv_noise_mps=case.sim.params.adv_noise_mps)
    minute = current_errors(dataclasses.replace(case, inputs=inputs), cur).minute
    return {"fwd": case.rms(res.dv_b_forward_mps), "smooth": case.rms(res.dv_b_mps),
            "nees": _nees(case, res.dv_b_mps, res.cov_dv_b)[0],
            "cur": float(np.sqrt(np.mean(minute**2))), "cur max": float(np.max(minute))}


def evaluate(duration_s: float, seed: int) -> dict[str, dict[str, float]]:
    """Std Bin, derived (widened noise) and derived (packaged noise) on one simulated dive."""
    case = make_case("dive", duration_s, seed)
    sim, geo = case.sim, case.geometry
    start = time.perf_counter()
    derived = align_inputs(sim.gx3, strip_rates(sim.phins))
    align_s = time.perf_counter() - start
    if not np.array_equal(derived.t_s, case.inputs.t_s):
        raise AssertionError("derived inputs are not on the Std Bin inputs' GX3 rows")
    wide = derived_noise(case.noise, sim.params.phins_rate_hz, lever_arm_m=geo.lever_arm_m)
    k, tr = case.keep, case.truth
    rows = {"stdbin": _fused(case, case.inputs, case.noise), "derived": _fused(case, derived, wide),
            "derived, packaged noise": _fused(case, derived, case.noise)}
    rows["inputs"] = {"omega": _rms3((derived.omega_b_radps - tr["omega_b_radps"])[k]),
                      "alpha": _rms3((derived.alpha_b_radps2 - tr["alpha_b_radps2"])[k]),
                      "f": _rms3((derived.f_b_mps2 - tr["f_b_mps2"])[k]),
                      "omega stdbin": _rms3((case.inputs.omega_b_radps - tr["omega_b_radps"])[k]),
                      "alpha stdbin": _rms3((case.inputs.alpha_b_radps2 - tr["alpha_b_radps2"])[k]),
                      "f stdbin": _rms3((case.inputs.f_b_mps2 - tr["f_b_mps2"])[k]), "align s": align_s,
                      "gyro N": wide.phins_gyro_white_radps_rthz, "accel N": wide.phins_accel_white_mps2_rthz}
    rows["log"] = log_path(case)
    return rows


def log_path(case) -> dict[str, float]:
    """Smoothed Δv RMS error (m/s) of ``full`` through the raw-channel log, per PHINS protocol."""
    sim, p = case.sim, case.sim.params
    epoch = float(sim.phins.utc_s[0] - sim.phins.t_s[0]) + p.host_base_latency_s  # log time − true time
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for protocol in ("nmea", "stdbin"):
            arrays = load_log_arrays(write_sim_log(sim, Path(tmp) / f"{protocol}.mcap", phins_protocol=protocol,
                                                   adv=False))
            inputs = align_inputs(arrays.gx3, arrays.phins)
            noise = case.noise if arrays.phins_has_rates else derived_noise(
                case.noise, p.phins_rate_hz, lever_arm_m=case.geometry.lever_arm_m)
            res = run_offline(inputs, "full", case.geometry, noise)
            truth = chunked(World(p).truth, inputs.t_s - epoch)
            dv = truth_delta_v(truth["q_b_to_w"], truth["vel_ned_mps"], truth["v_mu_ned_mps"],
                               truth["omega_b_radps"], np.array(p.lever_arm_m))
            keep = inputs.t_s >= inputs.t_s[0] + BURN_IN_S
            out[protocol] = _rms3((res.dv_b_mps - dv)[keep])
    return out


def table(quick: bool) -> list[tuple[int, dict]]:
    seeds = SEEDS[:1] if quick else SEEDS
    return [(seed, evaluate(300.0 if quick else 600.0, seed)) for seed in seeds]


def markdown(rows, wall: float, duration_s: float) -> str:
    methods = ("stdbin", "derived", "derived, packaged noise")
    out = ["### Δv_b and current errors", "",
           f"`full` model on simulated `dive` runs ({duration_s:.0f} s, reference noise levels, alignment = "
           "answer key). Std Bin: the PHINS' own rates and specific force; derived: the same epochs with "
           "them removed (an NMEA PHINS), derived by `fusion.model.nav_derived` inside `align_inputs`, noise "
           "widened by `derived_noise` (or not: last column group). Δv_b error 3-D RMS after a 60 s "
           "start-up (mm/s), NEES of the smoothed Δv (3 = consistent), 1-minute mean current error "
           "3-D RMS / max (mm/s, method of bench/bench_current.py).", "",
           "| seed | " + " | ".join(f"{m}: Δv fwd | Δv smooth | NEES | current 1-min RMS / max" for m in methods)
           + " |", "|---|" + "---|---|---|---|" * len(methods)]
    for seed, r in rows:
        cells = " | ".join(f"{1e3 * r[m]['fwd']:.2f} | {1e3 * r[m]['smooth']:.2f} | {r[m]['nees']:.2f} | "
                           f"{1e3 * r[m]['cur']:.2f} / {1e3 * r[m]['cur max']:.2f}" for m in methods)
        out.append(f"| {seed} | {cells} |")
    out += ["", "### Derived inputs and the log path", "",
            "Input errors against the truth at the GX3 times (3-D RMS after the start-up), the derived-noise "
                "densities, and the raw-channel log path (write_sim_log → load_log_arrays → align_inputs → full, "
                "Δv smoothed, mm/s):", "",
            "| seed | ω_b derived / Std Bin (rad/s) | α_b derived / Std Bin (rad/s²) | f_b derived / Std Bin (m/s²) "
            "| N_ω, N_f widened to | log NMEA Δv | log Std Bin Δv | align s (derived) |",
            "|---|---|---|---|---|---|---|---|"]
    for seed, r in rows:
        i, lg = r["inputs"], r["log"]
        out.append(f"| {seed} | {i['omega']:.2e} / {i['omega stdbin']:.2e} | {i['alpha']:.2e} / "
                   f"{i['alpha stdbin']:.2e} | {i['f']:.2e} / {i['f stdbin']:.2e} | {i['gyro N']:.2e} rad/s/√Hz, "
                   f"{i['accel N']:.2e} m/s²/√Hz | {1e3 * lg['nmea']:.2f} | {1e3 * lg['stdbin']:.2f} | "
                   f"{i['align s']:.2f} |")
    out += ["", f"Wall time {wall:.0f} s.", ""]
    return "\n".join(out)


def run(quick: bool = False) -> Report:
    began = time.perf_counter()
    rows = table(quick)
    results = []
    for seed, r in rows:
        d, s = r["derived"], r["stdbin"]
        results.append(Result(f"nmea-derived Δv err full smooth, seed {seed}", 1e3 * d["smooth"], "mm/s RMS",
                              baseline=1e3 * s["smooth"], target="≤ 2 × Std Bin",
                              note=f"fwd {1e3 * d['fwd']:.2f} vs {1e3 * s['fwd']:.2f}; NEES {d['nees']:.2f}; "
                                   "baseline = Std Bin inputs"))
        results.append(Result(f"nmea-derived 1-min current err, seed {seed}", 1e3 * d["cur"], "mm/s RMS",
                              baseline=1e3 * s["cur"], target="max ≤ 5 mm/s",
                              note=f"max {1e3 * d['cur max']:.2f} vs {1e3 * s['cur max']:.2f}; baseline = Std Bin"))
    return Report(results, markdown(rows, time.perf_counter() - began, 300.0 if quick else 600.0))
