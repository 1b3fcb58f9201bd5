"""Is the reported 1σ of `polecal align fine` honest? Seeded simulator runs through the log path.

Issue 5: "normalised errors within 3σ in ≥ 95 % of seeded runs". Each run is a truth-simulator
dive (fusion/sim, its own physics: pole resonator, wandering bias, drifting GX3 clock, PHINS
quantisation) written byte for byte as a raw-only log (polecal.sim_log.write_sim_log), decoded
and clock-disciplined as `polecal align fine LOG` does it, and aligned by that very command.
Every estimate is then compared with the simulator's answer key:

* rotation: ``e = Log(q_est* ⊗ q_true)`` (b, the frame of ``sigma.rotation_mrad``);
* gyro bias: the mean over the window used of the simulator's bias *process* (constant +
  Gauss–Markov instability + random walk), without its white noise — the white noise is what
  the estimator's σ is about, so it must not be in the truth;
* time offset and skew: the straight line, over the window, of (PHINS log time at the true time
  of each GX3 sample) − (GX3 log time) = τ − ε (t_gx3 − t_ref), i.e. the model of
  :meth:`calib.fine_align.FineAlignResult.gx3_to_phins_time` fitted to the truth.

Flexing dives (issue 14) in worlds the residual model does not assume — broadband and narrowband
flex, a second bending mode, 10 % torsion — go through `polecal simulate --flex-world NAME --out
run.mcap` then `polecal align fine`. The bigger runs (more seeds, 30-minute dives) are
``python bench/bench_align.py --honesty`` and ``--flex``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from acq.log import arrays as log_arrays
from calib import frames
from fusion.sim import FLEX_WORLDS, simulate
from fusion.sim.gx3 import inertial_errors
from fusion.sim.params import rng_streams
from polecal.cli import main
from polecal.sim_log import write_sim_log
from tests.parallel import map_in_processes

RUNS = ([("deck", 300.0, seed, None) for seed in range(1, 6)] + [("dive", 600.0, 1, None)]
        + [("dive", 360.0, seed, world) for seed, world in enumerate(("broadband", "narrowband", "two-mode",
                                                                        "torsion"), start=1)])
"""(scenario, duration s, seed, flex world or None): deck and stiff-pole dive as before, and flexing dives in
the worlds the residual model does not assume (issue 14: fusion.sim.FLEX_WORLDS), written by
`polecal simulate --flex-world NAME --out run.mcap` itself."""
ESTIMATES = ("rot_x", "rot_y", "rot_z", "bias_x", "bias_y", "bias_z", "time_offset", "clock_skew")


def bias_process(sim) -> np.ndarray:
    """The simulator's GX3 gyro bias process (M, 3) rad/s without white noise (same random draws)."""
    p = sim.params
    slow, _ = inertial_errors(p.replace(gyro_white_radps_rthz=0.0), rng_streams(p.seed)["gx3"], len(sim.gx3.t_s))
    white = sim.gx3.gyro_radps - sim.gx3_clean.gyro_radps - slow
    expected = p.gyro_white_radps_rthz * np.sqrt(p.gx3_rate_hz)
    assert white.std(axis=0) == pytest.approx(np.full(3, expected), rel=0.03), "bias truth not reproduced"
    return slow


def truth_errors(sim, arrays, result: dict) -> tuple[np.ndarray, np.ndarray]:
    """Errors (8,) of the JSON ``result`` against the simulator truth, and their reported 1σ (8,)."""
    g_log, p_log = arrays.gx3.t_s, arrays.phins.t_s
    assert g_log.size == sim.gx3.t_s.size and p_log.size == sim.phins.t_s.size
    e = frames.log_map(frames.compose(frames.conjugate(result["q_b_to_mu"]), sim.params.q_b_to_mu_true))
    w0, w1 = np.interp(result["window_s"], p_log, sim.phins.t_s)  # the window in true time
    inside = (sim.gx3.t_s >= w0) & (sim.gx3.t_s <= w1)
    bias = np.asarray(result["gyro_bias_radps"]) - bias_process(sim)[inside].mean(axis=0)
    lag = np.interp(sim.gx3.t_s[inside], sim.phins.t_s, p_log) - g_log[inside]
    A = np.stack([np.ones(lag.size), g_log[inside] - result["reference_epoch_s"]], axis=1)
    tau, slope = np.linalg.lstsq(A, lag, rcond=None)[0]
    errors = np.concatenate([e, bias, [result["time_offset_s"] - tau, result["clock_skew_ppm"] + slope * 1e6]])
    s = result["sigma"]
    sigma = np.concatenate([np.asarray(s["rotation_mrad"]) * 1e-3, s["gyro_bias_radps"],
                            [s["time_offset_s"], s["clock_skew_ppm"]]])
    return errors, sigma


def through_log(scenario: str, duration_s: float, seed: int, folder, variants=("cli",), flex_world=None,
                **overrides):
    """One simulator run through the log path: the SimResult and {variant: (errors (8,), 1σ (8,), JSON)}.

    Variants: ``"cli"`` — `polecal align fine LOG --json`; ``"velocity"`` —
    :func:`calib.fine_align.fine_align` called directly on the same log arrays: rates from the
    PHINS attitude, its velocity (the flex term's linear acceleration), the configured GX3 noise
    densities, no latitude and no window. ``overrides``: simulation parameters. ``flex_world``: the log
    is written by `polecal simulate --flex-world NAME --out run.mcap` (the same simulation is rerun
    here for its truth).
    """
    if flex_world is not None:
        overrides = {**FLEX_WORLDS[flex_world], **overrides}
    sim = simulate(scenario, duration_s, seed, **overrides)
    if flex_world is not None and set(overrides) == set(FLEX_WORLDS[flex_world]):
        path = folder / "run.mcap"
        argv = ["simulate", "--scenario", scenario, "--duration", repr(duration_s), "--seed", str(seed),
                "--flex-world", flex_world, "--out", str(path)]
        assert main(argv) == 0
    else:
        path = write_sim_log(sim, folder / "run.mcap")
    arrays = log_arrays.load_log_arrays(path)
    out = {}
    if "cli" in variants:
        original = log_arrays.load_log_arrays
        log_arrays.load_log_arrays = lambda *_a, **_k: arrays  # the command reads the log already read
        try:
            code = main(["align", "fine", str(path), "--json", str(folder / "fine.json")])
        finally:
            log_arrays.load_log_arrays = original
        assert code == 0, f"{scenario} seed {seed}: polecal align fine failed"
        out["cli"] = json.loads((folder / "fine.json").read_text())
    if "velocity" in variants:
        out["velocity"] = _with_velocity(arrays)
    for result in out.values():  # the window in true time, for the caller's own truth
        result["window_true_s"] = np.interp(result["window_s"], arrays.phins.t_s, sim.phins.t_s).tolist()
    return sim, {name: (*truth_errors(sim, arrays, result), result) for name, result in out.items()}


def _with_velocity(arrays) -> dict:
    from calib.config import load_config
    from calib.fine_align import fine_align

    ms, nav = load_config().microstrain, arrays.phins
    q_b_to_w = frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad)
    return fine_align(arrays.gx3.t_s, arrays.gx3.gyro_radps, nav.t_s, q_b_to_w, pole_b=ms.lever_arm - ms.pivot,
                      velocity_ned=nav.vel_ned_mps, q_b_to_mu_coarse=ms.q_b_to_mu, noise=ms.noise).to_json_dict()


def normalised_run(run_in_folder: tuple) -> np.ndarray:
    """Normalised errors (8,) of one row of :data:`RUNS`, run through the log path in ``folder``."""
    (scenario, duration, seed, world), folder = run_in_folder
    _, runs = through_log(scenario, duration, seed, folder, flex_world=world)
    errors, sigma, _ = runs["cli"]
    return errors / sigma


@pytest.fixture(scope="module")
def normalised_errors(tmp_path_factory):
    folders = [tmp_path_factory.mktemp(f"{scenario}{seed}") for scenario, _, seed, _ in RUNS]
    return np.array(map_in_processes(normalised_run, zip(RUNS, folders, strict=True)))


def test_normalised_errors_within_3_sigma_in_95_percent(normalised_errors):
    z = np.abs(normalised_errors)
    inside = float((z <= 3.0).mean())
    worst = [f"{RUNS[i][0]} {RUNS[i][3] or ''} seed {RUNS[i][2]} {ESTIMATES[j]}: z = {normalised_errors[i, j]:.2f}"
             for i, j in zip(*np.nonzero(z > 3.0), strict=True)]
    assert inside >= 0.95, f"only {inside:.1%} of {z.size} normalised errors within 3σ: {worst}"


def test_sigma_is_not_inflated(normalised_errors):
    """An honest σ is not a padded one: the RMS normalised error over all runs is near 1, not ≪ 1 — within the
    issue's 0.7–1.3, over all runs and over the flexing dives alone (80 and 32 normalised errors: an RMS z
    of 1 is measured within ±0.08 and ±0.13)."""
    rms = np.sqrt(np.mean(normalised_errors**2))
    assert 0.7 < rms < 1.3, f"RMS normalised error {rms:.2f}"
    flexing = np.array([world is not None for *_, world in RUNS])
    rms_flex = np.sqrt(np.mean(normalised_errors[flexing] ** 2))
    assert 0.7 < rms_flex < 1.3, f"RMS normalised error on the flexing dives {rms_flex:.2f}"
