"""Current product: 1-minute mean current error against the simulator's known field (issue 8 "Must show").

Simulated ``dive`` and ``flex`` runs (fusion.sim: steady + M2 tidal ellipse + Gauss–Markov
turbulence, ADV noise 1 cm/s at 16 Hz), several seeds, the alignment taken as perfect
(tests/test_fusion_cases.make_case). The current is resolved (fusion.product.current.current_ned) with
the head motion of each method, in the same run:

* ``raw`` — no motion correction (dolfyn's ``vel_raw`` rotated to earth with the vehicle attitude);
* ``rigid`` — the rigid-body head motion from the PHINS and the lever arm (Δv = 0, no flex tilt);
* ``dolfyn`` — rigid body plus dolfyn's ``correct_motion`` pole term (fusion.compare.baselines.dolfyn_delta_v
  at the ADV head), no flex tilt;
* ``seed`` / ``full`` — the fusion models (smoothed), with their flex tilt (zero for ``seed``);
* ``polecal`` — ``full`` with the complementary strapdown velocity (:mod:`fusion.filters.strapdown`),
  what ``polecal fuse`` gives (issue 15).

Error of a 1-minute mean: the 3-D norm of (mean of the estimate − mean of the true current at
the same ADV samples), over the complete bins that start after a 60 s start-up. Target: ``full``
≤ 5 mm/s. Also the per-sample current error (3-D RMS). Full: 900 s runs, seeds 1–3; ``--quick``:
300 s, seed 1. Baseline of each result line: ``rigid``, the strongest simple method.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from bench.common import Report, Result
from fusion.compare.baselines import dolfyn_delta_v
from fusion.filters import StrapdownOptions, run_offline
from fusion.product.current import current_ned
from fusion.rowwise import cross, matvec, quat_matrix
from fusion.sim.world import World
from tests.fusion.filters.test_fusion_cases import BURN_IN_S, make_case

METHODS = ("raw", "rigid", "dolfyn", "seed", "full", "polecal")
SCENARIOS = ("dive", "flex")
SEEDS = (1, 2, 3)
TARGET_MPS = 5e-3


def _head(case, dv_head_b: np.ndarray | None) -> np.ndarray:
    """Head (ADV sample volume) velocity (N, 3) m/s NED: rigid body plus ``dv_head_b`` (N, 3) in b."""
    inp, l_adv = case.inputs, np.asarray(case.geometry.adv_lever_arm_m, dtype=float)
    rel = cross(inp.omega_b_radps, l_adv) + (0.0 if dv_head_b is None else dv_head_b)
    return inp.vel_ned_mps + matvec(quat_matrix(inp.q_b_to_w), rel)


@dataclass(frozen=True)
class Errors:
    """Errors of one method: ``minute`` (B,) m/s, 3-D norm of each 1-minute mean's error (complete
    bins after the start-up); ``sample_rms`` m/s, 3-D RMS of the per-sample current after the start-up."""

    minute: np.ndarray
    sample_rms: float


def errors(case, cur) -> Errors:
    """:class:`Errors` of the current ``cur`` against the simulator's field."""
    truth = World(case.sim.params).current(cur.t_s)
    late = cur.t_s >= case.inputs.t_s[0] + BURN_IN_S
    sample_rms = float(np.sqrt(np.mean(np.sum((cur.current_ned_mps - truth)[late] ** 2, axis=1))))
    avg = cur.avg_1min
    k = np.floor(cur.t_s / avg.width_s)
    keys = np.round(avg.t_s / avg.width_s - 0.5)
    full = avg.count == round(avg.width_s * case.sim.params.adv_rate_hz)
    use = full & (keys * avg.width_s >= case.inputs.t_s[0] + BURN_IN_S)
    err = [avg.mean_mps[b] - truth[k == keys[b]].mean(axis=0) for b in np.flatnonzero(use)]
    return Errors(np.linalg.norm(np.array(err), axis=1), sample_rms)


def evaluate(scenario: str, duration_s: float, seed: int, methods: tuple[str, ...] = METHODS) -> dict[str, Errors]:
    """:class:`Errors` of each method on one simulated run."""
    case = make_case(scenario, duration_s, seed)
    inp, geo = case.inputs, case.geometry
    full = run_offline(inp, "full", geo, case.noise)
    zero_tilt = np.zeros_like(full.flex_tilt_rad)
    heads = {}
    if "raw" in methods:
        heads["raw"] = np.zeros_like(full.v_adv_ned_mps)
    if "rigid" in methods:
        heads["rigid"] = _head(case, None)
    if "dolfyn" in methods:
        heads["dolfyn"] = _head(case, dolfyn_delta_v(inp, geo, np.asarray(geo.adv_lever_arm_m, dtype=float)))
    results = {m: dataclasses.replace(full, v_adv_ned_mps=v, flex_tilt_rad=zero_tilt) for m, v in heads.items()}
    if "seed" in methods:
        results["seed"] = run_offline(inp, "seed", geo, case.noise)
    results["full"] = full
    if "polecal" in methods:
        results["polecal"] = run_offline(inp, "full", geo, case.noise,
                                         strapdown=StrapdownOptions(phins_rate_hz=case.sim.params.phins_rate_hz))
    adv_noise = case.sim.params.adv_noise_mps
    return {m: errors(case, current_ned(results[m], inp.q_b_to_w, case.sim.adv, geo.q_b_to_adv,
                                               adv_noise_mps=adv_noise))
            for m in methods}


def duration_s(quick: bool) -> float:
    """Length of each simulated run (s)."""
    return 300.0 if quick else 900.0


def table(quick: bool) -> list[tuple[str, int, dict[str, Errors]]]:
    seeds = SEEDS[:1] if quick else SEEDS
    return [(scenario, seed, evaluate(scenario, duration_s(quick), seed)) for scenario in SCENARIOS for seed in seeds]


def _rms(e: Errors) -> float:
    return float(np.sqrt(np.mean(e.minute**2)))


def markdown(rows, wall: float, duration: float) -> str:
    head = " | ".join(f"{m} RMS | {m} max" for m in METHODS)
    out = ["### 1-minute mean current error", "",
           f"3-D norm (mm/s), complete bins after a 60 s start-up; {duration:.0f} s runs.", "",
           f"| run | bins | {head} |", "|---|---|" + "---|---|" * len(METHODS)]
    ok = True
    for scenario, seed, errs in rows:
        ok &= bool(np.max(errs["full"].minute) <= TARGET_MPS)
        cells = " | ".join(f"{1e3 * _rms(errs[m]):.2f} | {1e3 * np.max(errs[m].minute):.2f}" for m in METHODS)
        out.append(f"| {scenario}, seed {seed} | {len(errs['full'].minute)} | {cells} |")
    out += ["", "### Per-sample current error", "", "3-D RMS (mm/s) after the start-up (ADV noise alone: 17.3):", "",
            "| run | " + " | ".join(METHODS) + " |", "|---|" + "---|" * len(METHODS)]
    for scenario, seed, errs in rows:
        out.append(f"| {scenario}, seed {seed} | " + " | ".join(f"{1e3 * errs[m].sample_rms:.2f}" for m in METHODS)
                   + " |")
    out += ["", f"Target (full: every 1-minute mean within 5 mm/s): {'met' if ok else 'NOT met'}. "
                f"Wall time {wall:.0f} s.", ""]
    versus = [(f"{scenario}, seed {seed}", _rms(errs["polecal"]) / _rms(errs["rigid"]),
               _rms(errs["full"]) / _rms(errs["rigid"])) for scenario, seed, errs in rows]
    out += [f"`polecal` / `rigid` 1-minute RMS: {', '.join(f'{n} {p:.2f}' for n, p, _ in versus)} "
            f"(`full` / `rigid`: {min(f for *_, f in versus):.2f}–{max(f for *_, f in versus):.2f}); "
            f"`polecal` ≤ `rigid` on {sum(p <= 1.0 for _, p, _ in versus)} of {len(versus)} runs.", "",
            "Methods, all in the same run with the same ADV samples and fusion.product.current: `raw` — no motion "
            "correction (dolfyn's `vel_raw` in earth axes: still holds the vehicle's ~1 m/s); `rigid` — PHINS "
            "velocity + ω × lever arm, no pole term, no flex tilt; `dolfyn` — rigid plus dolfyn's "
            "`correct_motion` pole term (fusion.compare.baselines.dolfyn_delta_v at the head, 0.03 Hz filters); "
            "`seed`, `full` — the fusion models, RTS-smoothed (`full` with its flex prior identified from the data); "
            "`polecal` — `full` with the strapdown blend (fusion.filters.strapdown), what `polecal fuse` writes. The "
            "simulator's field: seeded steady 0.05–0.3 m/s, M2 tidal ellipse 5 cm/s, Gauss–Markov turbulence "
            "1 cm/s RMS, τ 5 s; ADV noise 1 cm/s per axis at 16 Hz, ≈ 0.45 mm/s in a 1-minute mean — the floor "
            "every method shares.", ""]
    return "\n".join(out)


def run(quick: bool = False) -> Report:
    began = time.perf_counter()
    rows = table(quick)
    results = []
    for scenario, seed, errs in rows:
        results.append(Result(f"1-min current err full, {scenario} seed {seed}", 1e3 * _rms(errs["full"]),
                              "mm/s RMS", baseline=1e3 * _rms(errs["rigid"]), target="max ≤ 5 mm/s",
                              note=f"max {1e3 * np.max(errs['full'].minute):.2f}; " +
                                   ", ".join(f"{m} {1e3 * _rms(errs[m]):.1f}" for m in METHODS[:-1]) +
                                   "; baseline = rigid"))
        results.append(Result(f"1-min current err polecal, {scenario} seed {seed}", 1e3 * _rms(errs["polecal"]),
                              "mm/s RMS", baseline=1e3 * _rms(errs["rigid"]), target="max ≤ 5 mm/s",
                              note=f"max {1e3 * np.max(errs['polecal'].minute):.2f}; baseline = rigid"))
    return Report(results, markdown(rows, time.perf_counter() - began, duration_s(quick)))
