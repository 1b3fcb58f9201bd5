"""Fine alignment: `polecal align fine` of a 30-minute dive against reading the log, and the solver itself.

All timings in one process, polecal and its baselines with the same number of tries, interleaved
(:func:`bench.common.best_times`, best of 3; the first try of each warms it up like the others).

1. End to end (issue 17): ``polecal align fine LOG --json OUT`` run in-process
   (:func:`polecal.cli.main`) on a simulated 30-minute ``dive`` (:func:`fusion.sim.simulate`, seed 1,
   written by :func:`polecal.sim_log.write_sim_log`, as ``polecal simulate --scenario dive --duration
   1800 --out X.mcap`` does; ``--quick``: 5 minutes), once with a Std Bin PHINS and once with an NMEA one.
   Baseline: the plain ``mcap`` reader reading every message of the same file
   (``make_reader(f).iter_messages()``). Target: ≤ 1.5 × the reader. The ratio is polecal's time
   over the reader's (unit s: lower is better). Beside it, in the same tries, the two halves of
   the command: the log's arrays as it reads them (:func:`acq.log.arrays.load_log_arrays` of the
   GX3 and PHINS channels: one pass, batch decoders, clock discipline) and the solve
   (:func:`polecal.fine_run.solve_fine_arrays`); and the Std Bin command against the reader in CPU
   seconds of this process (:func:`bench.common.best_cpu_times`), which the machine's load distorts less.
2. The report's 5-hour batch: 90 409 PHINS attitude intervals (5 h at 5 Hz, as the report's
   BATCH_SIZE = 90409) and GX3 rates at 100 Hz from the independent test generator
   (tests/calib/test_fine_align_sim.py): AUV survey motion, mount 3° off the coarse quaternion of
   eq. 1.1, the report's gyro bias, GX3 time offset 30 ms (at mid-window) and clock skew +50 ppm,
   reference noise levels. polecal: :func:`calib.fine_align.fine_align` end to end (rates from
   attitude, data selection, coarse time offset, closed form, robust least squares with analytic
   Jacobian, covariance with the configured bias wander, observability checks). Baseline: the
   report's own formulation (1.4.1), as its lsqnonlin would solve it — rates from attitude by
   eq. 1.5 (first order, end-stamped), GX3 sampled at the PHINS stamps (sample pairs), parameters
   Θ = [ΔΨ (Euler ZYX on top of the coarse quaternion), Δω (bias)], residual eq. 1.4, no time
   offset or skew, :func:`scipy.optimize.least_squares` (trust-region reflective, like lsqnonlin's
   default) with a finite-difference Jacobian, ``max_nfev`` = 600 (lsqnonlin's MaxFunEvals
   default). Both are scored against the truth: rotation error (mdeg) and gyro bias error (rad/s).
3. The analytic Jacobian alone: polecal's own 8-parameter rate model
   (:class:`calib.fine_align_model.RateMatchModel`, Huber loss) solved by least_squares from the
   closed-form start, once with the analytic Jacobian and once with a 2-point finite-difference one,
   same tolerances.
4. Two 30-minute flexing dives (0.2° RMS at 3 Hz, issue 14): polecal's rotation error against the
   closed-form delta-angle aligner's (:func:`closed_form_baseline`) on the same run, with the
   Whittle Cramér–Rao floor of each run.

The accuracy studies run separately and each writes its own section of bench/RESULTS.md:
``python -m bench.bench_align --sweep`` (the test generator), ``--honesty`` (the truth simulator
through the log path), ``--deck`` and ``--flex`` (issue 14's pole worlds); run them niced
(``nice -n 10``).
"""

from __future__ import annotations

import contextlib
import io
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from bench.common import RESULTS, Result, best_cpu_times, best_times, write_section
from calib import frames
from calib.config import load_config
from calib.errors import CalibrationError
from calib.fine_align import fine_align
from calib.fine_align_data import gyro_run, phins_intervals, select_intervals
from calib.fine_align_init import coarse_time_offset, robust_closed_form, robust_sigma
from calib.fine_align_model import RateMatchModel
from calib.rates import rates_from_attitude_first_order
from tests.calib.test_fine_align_sim import Q_COARSE, REPORT_BIAS, Truth, dive_motion, simulate

INTERVALS = 90_409
PHINS_HZ = 5.0
GX3_HZ = 100.0
BASELINE_MAX_NFEV = 600
TRIES = 3
DIVE_S = 1800.0
"""The end-to-end dive's duration, s (issue 17: a 30-minute dive)."""


def read_every_message(path) -> int:
    """The baseline of the end-to-end line: every message of the log through the plain ``mcap`` reader."""
    from mcap.reader import make_reader

    count = 0
    with open(path, "rb") as f:
        for _ in make_reader(f).iter_messages():
            count += 1
    return count


def align_fine_command(log, out_json) -> None:
    """``polecal align fine LOG --json OUT`` in this process, its printout discarded."""
    from polecal.cli import main

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        status = main(["align", "fine", str(log), "--json", str(out_json)])
    if status != 0:
        raise RuntimeError(f"polecal align fine {log} exited with {status}")


def end_to_end(quick: bool = False, protocols=("stdbin", "nmea")) -> list[Result]:
    """`polecal align fine` of a simulated dive against the plain mcap reader (item 1 of the module notes)."""
    from fusion.sim import simulate as simulate_world
    from polecal.sim_log import write_sim_log

    duration = 300.0 if quick else DIVE_S
    sim = simulate_world("dive", duration, 1)
    out = []
    with tempfile.TemporaryDirectory() as folder:
        for protocol in protocols:
            log = write_sim_log(sim, Path(folder) / f"dive_{protocol}.mcap", phins_protocol=protocol)
            what = f"{duration / 60:.0f} min {'Std Bin' if protocol == 'stdbin' else 'NMEA'} dive"
            out += _end_to_end_log(log, Path(folder) / "fine.json", what, cpu=protocol == "stdbin")
    return out


def _end_to_end_log(log: Path, answer: Path, what: str, cpu: bool) -> list[Result]:
    from acq.log.arrays import load_log_arrays
    from polecal.fine_run import solve_fine_arrays

    config = load_config()
    arrays = load_log_arrays(log, adv=None, orientation=False)
    fns = {"command": lambda: align_fine_command(log, answer),
           "reader": lambda: read_every_message(log),
           "arrays": lambda: load_log_arrays(log, adv=None, orientation=False),
           "solve": lambda: solve_fine_arrays(arrays, config, None)}
    t = best_times(fns, TRIES)
    messages = read_every_message(log)
    out = [
        Result(f"align fine, {what}, end to end", t["command"], "s", baseline=t["reader"],
               target="≤ 1.5 × the mcap reader", tries=TRIES,
               note=f"baseline: mcap make_reader().iter_messages(), {messages:,} messages, "
                    f"{log.stat().st_size / 1e6:.1f} MB; arrays {t['arrays']:.2f} s + solve {t['solve']:.2f} s"),
        Result("  its log arrays (GX3 + PHINS: read, decode, discipline)", t["arrays"], "s", baseline=t["reader"],
               tries=TRIES, note="baseline: the mcap reader, same tries"),
        Result("  its solve", t["solve"], "s", baseline=t["reader"], tries=TRIES,
               note=f"{len(arrays.phins):,} PHINS epochs, {len(arrays.gx3):,} GX3 samples; "
                    "baseline: the mcap reader, same tries")]
    if cpu:
        c = best_cpu_times({"command": fns["command"], "reader": fns["reader"]}, TRIES)
        out.append(Result(f"align fine, {what}, end to end, CPU", c["command"], "CPU s", baseline=c["reader"],
                          target="≤ 1.5 × the mcap reader", tries=TRIES,
                          note="CPU seconds of this process (time.process_time), baseline: the mcap reader"))
    return out


def make_data(intervals: int, seed: int = 275):
    rng = np.random.default_rng(seed)
    duration = intervals / PHINS_HZ
    axis = rng.normal(size=3)
    off = Rotation.from_rotvec(np.radians(3.0) * axis / np.linalg.norm(axis))
    q_true = (Rotation.from_quat(Q_COARSE, scalar_first=True) * off).as_quat(scalar_first=True)
    start = 1000.0
    truth = Truth(q_true, REPORT_BIAS, 0.030, 50.0, start + duration / 2)
    data = simulate(dive_motion(rng, duration), truth, duration, rng, start=start, gx3_hz=GX3_HZ,
                    phins_hz=PHINS_HZ)
    return data, truth


def baseline_report(data):
    """The report's eq. 1.3–1.5 pipeline; returns (q_b_to_mu, bias, least_squares result)."""
    t_end, omega_b = rates_from_attitude_first_order(data.t_phins, data.q_b_to_w)
    nearest = np.clip(np.searchsorted(data.t_gx3, t_end), 1, data.t_gx3.size - 1)
    nearest -= (t_end - data.t_gx3[nearest - 1]) < (data.t_gx3[nearest] - t_end)
    omega_mu = data.gyro[nearest]
    R_coarse = frames.quat_to_matrix(Q_COARSE)
    v = omega_b @ R_coarse.T

    def residual(theta):
        R = Rotation.from_euler("ZYX", theta[2::-1]).as_matrix()
        return (v @ R.T - (omega_mu - theta[3:])).ravel()

    fit = least_squares(residual, np.zeros(6), jac="2-point", method="trf", max_nfev=BASELINE_MAX_NFEV)
    R = Rotation.from_euler("ZYX", fit.x[2::-1]).as_matrix() @ R_coarse
    return frames.matrix_to_quat(R), fit.x[3:], fit


def model_solves(data) -> tuple[dict[str, float], dict[str, int]]:
    """Time robust least-squares solves of polecal's rate model, analytic against finite-difference J
    (same tries): ({"analytic", "2-point"}: best time s, {…}: nfev)."""
    phins, gyro = phins_intervals(data.t_phins, data.q_b_to_w), gyro_run(data.t_gx3, data.gyro)
    keep = select_intervals(phins, gyro, window=None, time_offset_s=0.0, margin_s=0.6)
    t_s, t_e, w_b, a_b = phins.t_start[keep], phins.t_end[keep], phins.omega_b[keep], phins.alpha_b[keep]
    tau, _ = coarse_time_offset(gyro.integral, t_s, t_e, w_b)
    t_ref = 0.5 * (t_s[0] + t_e[-1])
    probe = RateMatchModel(gyro.integral, t_s, t_e, w_b, a_b, np.eye(3), t_ref, np.ones(3), (tau, 0.0))
    R, bias, res = robust_closed_form(w_b, probe.gyro_means, 2.5)
    model = probe.with_anchor(R, robust_sigma(res))
    x0 = np.concatenate([np.zeros(3), bias, [tau, 0.0]])
    nfev = {}

    def solve(name, jac):
        fit = least_squares(model.residuals, x0, jac=jac, method="trf", loss="huber", f_scale=2.5,
                            x_scale="jac", ftol=1e-10, xtol=1e-10, gtol=1e-10, tr_solver="lsmr", max_nfev=50)
        nfev[name] = fit.nfev

    times = best_times({"analytic": lambda: solve("analytic", model.jacobian),
                        "2-point": lambda: solve("2-point", "2-point")}, TRIES)
    return times, nfev


def _errors(q, bias, truth):
    rot = np.degrees(frames.angle_between(q, truth.q_b_to_mu))
    return float(rot), float(np.abs(np.asarray(bias) - truth.bias).max())


def run(quick: bool = False) -> list[Result]:
    return [*end_to_end(quick), *report_batch(quick), *flexing_dives(seeds=(1,) if quick else (1, 2))]


def report_batch(quick: bool = False) -> list[Result]:
    """The report's 5-hour batch, polecal against the report's formulation (items 2 and 3 of the module notes)."""
    intervals = 9_000 if quick else INTERVALS
    data, truth = make_data(intervals)
    samples = data.t_phins.size - 1
    noise = load_config().microstrain.noise  # as `polecal align fine` passes it
    answers = {}

    def polecal():
        answers["polecal"] = fine_align(data.t_gx3, data.gyro, data.t_phins, data.q_b_to_w,
                                        q_b_to_mu_coarse=Q_COARSE, noise=noise)

    def baseline():
        answers["baseline"] = baseline_report(data)

    t = best_times({"polecal": polecal, "baseline": baseline}, TRIES)
    result, (q_base, b_base, fit) = answers["polecal"], answers["baseline"]
    solves, nfev = model_solves(data)

    rot_p, bias_p = _errors(result.q_b_to_mu, result.gyro_bias_radps, truth)
    rot_b, bias_b = _errors(q_base, b_base, truth)
    tau_err = abs(result.time_offset_s - truth.tau_at(result.reference_epoch_s))
    skew_err = abs(result.clock_skew_ppm - truth.skew_ppm)
    converged = "converged" if fit.status > 0 else "NOT converged (max_nfev)"
    return [
        Result(f"fine align {samples} intervals, end to end", samples / t["polecal"], "intervals/s",
               baseline=samples / t["baseline"], target="< 1 s", tries=TRIES,
               note=f"polecal {t['polecal']:.3f} s, baseline (report eq. 1.3-1.5) {t['baseline']:.3f} s, "
                    f"baseline nfev {fit.nfev}, {converged}"),
        Result("  polecal rotation error", rot_p * 1e3, "mdeg",
               note=f"1σ {np.linalg.norm(result.sigma['rotation_mrad']) * 0.0573:.4f}°, "
                    f"bias err {bias_p:.2e} rad/s, τ err {tau_err * 1e3:.3f} ms, skew err {skew_err:.2f} ppm"),
        Result("  baseline (report eq. 1.3-1.5) rotation error", rot_b * 1e3, "mdeg",
               note=f"bias err {bias_b:.2e} rad/s; no time offset/skew"),
        Result("rate-model solve, analytic vs finite-diff. J", 1.0 / solves["analytic"], "solves/s",
               baseline=1.0 / solves["2-point"], tries=TRIES,
               note=f"analytic {solves['analytic']:.3f} s ({nfev['analytic']} nfev), "
                    f"2-point {solves['2-point']:.3f} s ({nfev['2-point']} nfev)"),
    ]


def flexing_dives(seeds=(1, 2), world: str = "resonant", duration_s: float = 1800.0) -> list[Result]:
    """30-minute dives on a pole vibrating 0.2° RMS at 3 Hz: polecal and the closed-form baseline, same run."""
    out = []
    for seed in seeds:
        t0 = time.perf_counter()
        run = flex_run(world, duration_s, seed)
        elapsed = time.perf_counter() - t0
        rot = float(np.degrees(np.linalg.norm(run["err"][:3])))
        floor = float(np.degrees(np.linalg.norm(run["floor"][:3])))
        sigma = float(np.degrees(np.linalg.norm(run["sigma"][:3])))
        out.append(Result(f"flexing dive {world} seed {seed}: rotation error", rot * 1e3, "mdeg",
                          baseline=run["base_rot_deg"] * 1e3, target="< 50 mdeg",
                          note=f"closed-form baseline {run['base_rot_deg'] * 1e3:.1f} mdeg (the ratio: polecal's "
                               f"error over the baseline's); 1σ {sigma * 1e3:.1f} mdeg, Whittle floor "
                               f"{floor * 1e3:.1f} mdeg; "
                               f"bias err {np.abs(run['err'][3:6]).max():.1e} (baseline {run['base_bias']:.1e}) rad/s; "
                               f"τ err {abs(run['err'][6]) * 1e3:.3f} ms; {elapsed:.1f} s incl. simulation"))
    return out


def sweep(seeds: int = 10, write: bool = True) -> str:
    """Accuracy against the issue's limits on the independent test generator (tests/calib/test_fine_align_sim.py):
    seeded deck runs (5 min of 5–15° rocking at 0.1–0.5 Hz about every axis) and dive runs (30 min, roll/pitch
    1–3° at 5–30 s periods, 180° turns every 5 min); mount ≤ 3° off coarse, bias 3e-3 rad/s, τ 0–50 ms, skew
    ±100 ppm. Markdown; written into bench/RESULTS.md with ``write``.
    """
    from tests.calib.test_fine_align_sim import deck_motion, random_truth

    started = time.time()
    rows, results = [], []
    for kind in ("deck", "dive"):
        err = []
        for seed in range(seeds):
            rng = np.random.default_rng(500 + seed)
            truth = random_truth(rng)
            duration = 300.0 if kind == "deck" else 1800.0
            motion = deck_motion(rng) if kind == "deck" else dive_motion(rng, duration)
            d = simulate(motion, truth, duration, rng)
            r = fine_align(d.t_gx3, d.gyro, d.t_phins, d.q_b_to_w)
            s = r.sigma
            err.append([_errors(r.q_b_to_mu, r.gyro_bias_radps, truth)[0],
                        _errors(r.q_b_to_mu, r.gyro_bias_radps, truth)[1],
                        abs(r.time_offset_s - truth.tau_at(r.reference_epoch_s)) * 1e3,
                        abs(r.clock_skew_ppm - truth.skew_ppm),
                        np.linalg.norm(s["rotation_mrad"]) * 0.0573, max(s["gyro_bias_radps"]),
                        s["time_offset_s"] * 1e3, s["clock_skew_ppm"]])
        e = np.array(err)
        med = np.median(e[:, 4:], axis=0)
        rows.append(f"| {kind} | {seeds} | {e[:, 0].max():.4f} ({med[0]:.4f}) | {e[:, 1].max():.2e} ({med[1]:.1e}) | "
                    f"{e[:, 2].max():.3f} ({med[2]:.3f}) | {e[:, 3].max():.2f} ({med[3]:.2f}) |")
        results.append(Result(f"{kind}, {seeds} runs: max rotation error", e[:, 0].max() * 1e3, "mdeg",
                              target="< 20 mdeg" if kind == "deck" else "< 100 mdeg",
                              note=f"median 1σ {med[0] * 1e3:.1f} mdeg"))
    head = ("| preset | runs | max rotation error ° (median 1σ) | max bias error rad/s (median 1σ) | "
            "max τ error ms (median 1σ) | max skew error ppm (median 1σ) |\n|---|---|---|---|---|---|")
    text = "\n".join([head, *rows])
    if write:
        write_study("sweep", sweep, text, results, started)
    return text


def white_noise_floor(sim, window_true: tuple[float, float], t_ref: float, white_radps_rthz: float):
    """Lower bounds on the 1σ of any unbiased estimator: rotation (3,) rad per body axis, τ (s), skew (ppm).

    Cramér–Rao with the GX3 white noise alone (density ``white_radps_rthz``), from the true
    body rates and angular accelerations of the PHINS epochs in the window (true time), the
    bias free and everything else (PHINS noise, flex, wander) known. Rotation alone:
    ``I = ∫ [ω_c×]ᵀ[ω_c×] dt / N²`` (calib/excitation.py). Time offset at ``t_ref`` and skew
    together: a shift τ changes the rate by ``α τ``, a skew by ``α (t − t_ref) ε``, so
    ``I = ∫ α_cᵀα_c [1, t − t_ref; t − t_ref, (t − t_ref)²] dt / N²``.
    """
    t, w = sim.phins_clean.t_s, sim.phins_clean.rates_b_radps
    inside = (t >= window_true[0]) & (t <= window_true[1])
    dt = float(np.median(np.diff(t)))
    wc = w[inside] - w[inside].mean(axis=0)
    S = wc.T @ wc * dt
    info = (np.trace(S) * np.eye(3) - S) / white_radps_rthz**2
    t_truth = sim.truth["t_s"]
    alpha = np.stack([np.interp(t[inside], t_truth, sim.truth["alpha_b_radps2"][:, i]) for i in range(3)], axis=1)
    a2 = np.sum((alpha - alpha.mean(axis=0)) ** 2, axis=1)
    lever = t[inside] - t_ref
    time_info = np.array([[a2.sum(), (a2 * lever).sum()], [(a2 * lever).sum(), (a2 * lever**2).sum()]])
    time_cov = np.linalg.inv(time_info * dt / white_radps_rthz**2)
    return np.sqrt(np.diag(np.linalg.inv(info))), float(np.sqrt(time_cov[0, 0])), float(np.sqrt(time_cov[1, 1]) * 1e6)


def _pass_probability(sigma_axes: np.ndarray, limit_rad: float, draws: int = 20_000) -> float:
    """P(|e| < limit) for e ~ N(0, diag(σ²)) (3-D), by Monte Carlo with a fixed seed."""
    e = np.random.default_rng(0).normal(size=(draws, 3)) * sigma_axes
    return float(np.mean(np.linalg.norm(e, axis=1) < limit_rad))


def honesty(deck_seeds=range(1, 21), dive_seeds=range(1, 13), deck_s: float = 600.0,
            dive_s: float = 1800.0, write: bool = True) -> str:
    """The issue's limits and the 1σ's honesty on the truth simulator, through the log path (markdown).

    Each run: fusion/sim → raw-only log (polecal.sim_log) → decode and clock discipline →
    `polecal align fine` (variant "cli") and the same arrays with the PHINS velocity
    ("velocity"); the truth of tests/calib/test_fine_align_honesty.py. Also the white-noise
    Cramér–Rao floors (:func:`white_noise_floor`; bias: N/√T), and the
    probability that an ideal estimator at that floor meets the rotation limit. Truth: rotation
    ``Log(q_est* ⊗ q_true)`` in b; bias = mean over the window of the simulator's bias process (its
    white noise excluded); τ, ε = the straight line of (PHINS log time at each GX3 sample's true time −
    GX3 log time) over the window. Written into bench/RESULTS.md with ``write``.
    """
    import tempfile
    from pathlib import Path

    from calib.config import load_config
    from tests.calib.test_fine_align_honesty import through_log

    started = time.time()
    white = load_config().microstrain.noise.gyro_white_radps_rthz
    limits = {"deck": {"rot": 0.02}, "dive": {"rot": 0.1, "bias": 2e-5, "tau": 0.5e-3, "skew": 2.0}}
    rows, summary, results = [], [], []
    head = ("| preset | seed | variant | rotation error mdeg | 1σ per axis mdeg | floor per axis mdeg | "
            "bias error (max axis) rad/s | 1σ | τ error ms | 1σ (floor) | skew error ppm | 1σ (floor) | max abs z |\n"
            + "|---" * 13 + "|")
    with tempfile.TemporaryDirectory() as folder:
        for scenario, seeds, duration in (("deck", deck_seeds, deck_s), ("dive", dive_seeds, dive_s)):
            z = {"cli": [], "velocity": []}
            meets = {"cli": [], "velocity": []}
            ideal = []
            for seed in seeds:
                run_folder = Path(folder) / f"{scenario}{seed}"
                run_folder.mkdir()
                sim, runs = through_log(scenario, duration, seed, run_folder, variants=("cli", "velocity"))
                cli = runs["cli"][2]
                t_ref = float(np.interp(cli["reference_epoch_s"], cli["window_s"], cli["window_true_s"]))
                floor, tau_floor, skew_floor = white_noise_floor(sim, cli["window_true_s"], t_ref, white)
                ideal.append(_pass_probability(floor, np.radians(limits[scenario]["rot"])))
                for variant, (err, sig, _) in runs.items():
                    zz = err / sig
                    z[variant].append(zz)
                    rot = np.degrees(np.linalg.norm(err[:3]))
                    ok = [rot < limits[scenario]["rot"]]
                    if scenario == "dive":
                        ok += [np.abs(err[3:6]).max() < limits["dive"]["bias"], abs(err[6]) < limits["dive"]["tau"],
                               abs(err[7]) < limits["dive"]["skew"]]
                    meets[variant].append(ok)
                    rows.append(
                        f"| {scenario} | {seed} | {variant} | {rot * 1e3:.1f} | "
                        f"{'/'.join(f'{np.degrees(v) * 1e3:.1f}' for v in sig[:3])} | "
                        f"{'/'.join(f'{np.degrees(v) * 1e3:.1f}' for v in floor)} | "
                        f"{np.abs(err[3:6]).max():.2e} | {sig[3:6].max():.1e} | {abs(err[6]) * 1e3:.3f} | "
                        f"{sig[6] * 1e3:.3f} ({tau_floor * 1e3:.3f}) | {abs(err[7]):.2f} | "
                        f"{sig[7]:.2f} ({skew_floor:.2f}) | "
                        f"{np.abs(zz).max():.1f} |")
            for variant in ("cli", "velocity"):
                zz, ok = np.array(z[variant]), np.array(meets[variant])
                names = ["rotation"] + (["bias", "τ", "skew"] if scenario == "dive" else [])
                counts = ", ".join(f"{name} {int(ok[:, i].sum())}/{len(ok)}" for i, name in enumerate(names))
                rms = "/".join(f"{v:.2f}" for v in np.sqrt(np.mean(zz**2, axis=0)))
                summary.append(f"| {scenario} | {variant} | {len(ok)} | {counts} | {np.mean(np.abs(zz) <= 3):.1%} | "
                               f"{rms} | {sum(ideal):.1f} |")
                results.append(Result(f"{scenario} {variant}, {len(ok)} runs: normalised errors within 3σ",
                                      100.0 * np.mean(np.abs(zz) <= 3), "%", target="≥ 95 %",
                                      note=f"meet the limit: {counts}; RMS z {rms}"))
    bias_floor = {name: white / np.sqrt(t) for name, t in (("deck", deck_s), ("dive", dive_s))}
    summary_head = ("| preset | variant | runs | meet the issue's limit | normalised errors within 3σ | RMS z "
                    "(rot x/y/z, bias x/y/z, τ, skew) | expected rotation passes of an ideal estimator at the "
                    "floor |\n|---|---|---|---|---|---|---|")
    floor_text = (f"White-noise floor of the bias per axis, N/√T: deck {bias_floor['deck']:.2e} rad/s, "
                  f"dive {bias_floor['dive']:.2e} rad/s (N = {white:.3e} rad/s/√Hz).")
    text = "\n".join([summary_head, *summary, "", floor_text, "", head, *rows])
    if write:
        write_study("honesty", honesty, text, results, started)
    return text


# --- flexing dives (issue 14) -------------------------------------------------------------------------------

FLEX_RUN_WORLDS = ("rigid", "resonant", "broadband", "narrowband", "two-mode", "torsion")
"""The pole worlds of the flexing-dive study: today's stiff pole (``rigid``: the dive preset), the issue's
0.2° at 3 Hz (``resonant``) and the four worlds the residual model does not assume (fusion.sim.FLEX_WORLDS)."""
ESTIMATE_NAMES = ("rot x", "rot y", "rot z", "bias x", "bias y", "bias z", "τ", "skew")


def closed_form_baseline(t_gx3, gyro_mu, t_phins, q_b_to_w, interval_s: float = 0.2):
    """The 30-line closed-form delta-angle aligner a user would write: (q_b_to_mu (4,), bias (3,) rad/s, μ).

    PHINS attitude every ``interval_s`` → body delta angles ``Log(q_k⁻¹ q_k+1)``; the GX3 rates integrated
    (trapezoid) over the same intervals in the GX3's own times → μ delta angles; Kabsch
    (:meth:`scipy.spatial.transform.Rotation.align_vectors`) on the centred pairs; the gyro bias is the
    mean residual rate. No time offset, skew, flex or robust loss.
    """
    t_phins = np.asarray(t_phins, dtype=float)
    step = max(1, int(round(interval_s / float(np.median(np.diff(t_phins))))))
    idx = np.arange(0, t_phins.size, step)
    t, att = t_phins[idx], Rotation.from_quat(np.asarray(q_b_to_w)[idx], scalar_first=True)
    inside = (t[:-1] >= t_gx3[0]) & (t[1:] <= t_gx3[-1])
    d_body = (att[:-1].inv() * att[1:]).as_rotvec()[inside]
    cumulative = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (gyro_mu[1:] + gyro_mu[:-1])
                                                             * np.diff(t_gx3)[:, None], axis=0)])
    angle = np.stack([np.interp(t, t_gx3, cumulative[:, i]) for i in range(3)], axis=1)
    d_mu = (angle[1:] - angle[:-1])[inside]
    rot, _ = Rotation.align_vectors(d_mu - d_mu.mean(axis=0), d_body - d_body.mean(axis=0))
    dt = (t[1:] - t[:-1])[inside]
    bias = (d_mu - rot.apply(d_body)).sum(axis=0) / dt.sum()
    return frames.matrix_to_quat(rot.as_matrix()), bias


def flex_run(world: str, duration_s: float, seed: int, scenario: str = "dive", **options) -> dict:
    """:func:`flex_runs` of polecal with ``options`` alone."""
    return flex_runs(world, duration_s, seed, scenario, {"polecal": options})["polecal"]


def flex_runs(world: str, duration_s: float, seed: int, scenario: str = "dive", variants=None) -> dict:
    """One simulated run, polecal and the closed-form baseline on the same arrays, and the floor.

    The GX3 rates at the true times of their timer readings (a perfect clock discipline; the GX3's
    validity delay of 0–50 ms left for τ), the PHINS attitude and velocity at its validity times —
    the arrays `polecal align fine` sees after decoding, without the byte round trip and the
    discipline's own errors (that path is tests/calib/test_fine_align_honesty.py's). Truth as there: the
    mount, the window mean of the bias process, and the straight line of (true time − GX3 time)
    over the window for τ and ε.
    ``variants``: {name: FineAlignOptions keywords}, each fitted to the same simulation. Returns
    {name: errors (8,), 1σ (8,), the Whittle floor (8,), the baseline's rotation (deg) and bias
    (rad/s, max axis) errors, and the result} — or {name: {"refused": message}}.
    """
    from calib.fine_align import FineAlignOptions
    from fusion.sim import FLEX_WORLDS, simulate
    from tests.calib.test_fine_align_honesty import bias_process

    overrides = {} if world == "rigid" else dict(FLEX_WORLDS[world])
    sim = simulate(scenario, duration_s, seed, **overrides)
    ms, nav = load_config().microstrain, sim.phins
    q_b_to_w = frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad)
    t_dev = sim.gx3.t_s - sim.params.gx3_time_offset_s  # perfectly disciplined clock times, validity delay left
    q_base, b_base = closed_form_baseline(t_dev, sim.gx3.gyro_radps, nav.t_s, q_b_to_w)
    slow = bias_process(sim)
    out = {}
    for name, options in (variants or {"polecal": {}}).items():
        try:
            result = fine_align(t_dev, sim.gx3.gyro_radps, nav.t_s, q_b_to_w, pole_b=ms.lever_arm - ms.pivot,
                                velocity_ned=nav.vel_ned_mps, q_b_to_mu_coarse=ms.q_b_to_mu, noise=ms.noise,
                                options=FineAlignOptions(**options))
        except CalibrationError as refusal:
            out[name] = {"refused": str(refusal)}
            continue
        out[name] = _scored(sim, t_dev, slow, nav, q_b_to_w, result, q_base, b_base)
    return out


def _scored(sim, t_dev, slow, nav, q_b_to_w, result, q_base, b_base) -> dict:
    e = frames.log_map(frames.compose(frames.conjugate(result.q_b_to_mu), sim.params.q_b_to_mu_true))
    w0, w1 = result.window
    inside = (sim.gx3.t_s >= w0) & (sim.gx3.t_s <= w1)
    bias_true = slow[inside].mean(axis=0)
    lag = sim.gx3.t_s[inside] - t_dev[inside]
    A = np.stack([np.ones(lag.size), t_dev[inside] - result.reference_epoch_s], axis=1)
    tau, slope = np.linalg.lstsq(A, lag, rcond=None)[0]
    err = np.concatenate([e, result.gyro_bias_radps - bias_true,
                          [result.time_offset_s - tau, result.clock_skew_ppm + slope * 1e6]])
    s = result.sigma
    sigma = np.concatenate([np.asarray(s["rotation_mrad"]) * 1e-3, s["gyro_bias_radps"],
                            [s["time_offset_s"], s["clock_skew_ppm"]]])
    floor = whittle_floor(t_dev, sim.gx3.gyro_radps, nav, q_b_to_w, result, err)
    base_rot = float(np.degrees(frames.angle_between(q_base, sim.params.q_b_to_mu_true)))
    base_bias = float(np.abs(b_base - bias_true).max())
    return {"err": err, "sigma": sigma, "floor": floor, "base_rot_deg": base_rot, "base_bias": base_bias,
            "result": result, "flex_rms_deg": float(np.degrees(sim.derived["flex_tilt_rms_rad"]))}


def whittle_floor(t_gx3, gyro_mu, nav, q_b_to_w, result, err) -> np.ndarray:
    """Cramér–Rao floor (8,) — rotation (rad, b), bias (rad/s), τ (s), skew (ppm) — of the run.

    The Whittle bound ``(Σ_f J̃ᴴ S⁻¹ J̃)⁻¹`` (calib/fine_align_spectrum.py) with ``S`` the spectrum of the
    *true* residual: polecal's rate model evaluated at the true mount, bias and time model (from the
    errors ``err`` of ``result``), i.e. the realised pole flex, GX3 and PHINS noise and bias wander of the
    run — what an estimator that knew the noise's spectrum exactly could reach (the slow bias wander is left
    out: below 0.05 Hz the spectrum is the white floor plus its rise, as in the estimator; the wander's share
    of the 1σ is the configured one).
    """
    from calib.fine_align_data import gyro_run, phins_intervals, select_intervals
    from calib.fine_align_model import FLEX, TIME, flex_term
    from calib.fine_align_spectrum import ResidualWhitener, gx3_white_floor

    ms = load_config().microstrain
    phins = phins_intervals(nav.t_s, q_b_to_w, velocity_ned=nav.vel_ned_mps)
    gyro = gyro_run(t_gx3, gyro_mu)
    keep = select_intervals(phins, gyro, window=result.window, time_offset_s=result.time_offset_s, margin_s=0.0)
    t_mid = 0.5 * (phins.t_start + phins.t_end)
    flex_u_all = flex_term(ms.lever_arm - ms.pivot, t_mid, phins.gravity_b, phins.omega_b, phins.run, 1.5)
    R_true = frames.quat_to_matrix(result.q_b_to_mu) @ frames.quat_to_matrix(frames.exp_map(err[:3]))
    time_true = (result.time_offset_s - err[6], result.clock_skew_ppm - err[7])
    full = np.zeros(9)
    full[3:6], full[TIME:TIME + 2] = result.gyro_bias_radps - err[3:6], time_true
    full[FLEX] = result.flex_compliance_rad_per_mps2 or 0.0
    for _ in range(3):  # later passes without the stretches no mount explains (hand rotations on deck)
        model = RateMatchModel(gyro.integral, phins.t_start[keep], phins.t_end[keep], phins.omega_b[keep],
                               phins.alpha_b[keep], R_true, result.reference_epoch_s, np.ones(3), time_true, True,
                               flex_u_all[keep])
        x = model.pack(full[3:6], full[TIME:TIME + 2], full[FLEX])
        r = model.raw_residuals(x)
        wild = np.any(np.abs(r) > 8.0 * 1.4826 * np.median(np.abs(r), axis=0), axis=1)
        if not wild.any():
            break
        keep[np.flatnonzero(keep)[wild]] = False
    model.whitener = ResidualWhitener.fit(model.rel_start, model.rel_end, model.raw_residuals(x),
                                          floor=gx3_white_floor(gyro.integral, *model.edges))
    J = model.jacobian(x)
    cov = np.linalg.inv(J.T @ J)
    return np.sqrt(np.diag(cov))[:8]


def _z_table(rows: list[dict]) -> tuple[str, str]:
    z = np.array([r["err"] / r["sigma"] for r in rows])
    within = float(np.mean(np.abs(z) <= 3.0))
    per = np.mean(np.abs(z) <= 3.0, axis=0)
    rms = np.sqrt(np.mean(z**2, axis=0))
    return "/".join(f"{v:.2f}" for v in rms), f"{within:.1%} (worst estimate {per.min():.0%})"


FLEX_SEEDS = 40
"""10-minute dives per world in the flexing-dive study. The simulator draws the GX3's noise from the seed alone,
so the same realisations sit under every world, and a single one of them can carry an estimate 3.5σ off (on 30
minutes seeds 5 and 13 do, about body X, whatever the pole — the GX3's noise alone, redrawn, gives RMS z 1.04
on seed 5's motion): 40 runs set an RMS z to ±11 %, 20 to ±16 %."""

FLEX_LONG_SEEDS = 20
"""30-minute dives per world in the flexing-dive study: the honesty target's ≥ 20 seeded runs per estimate
(issue 14; 8 were too few to tell an RMS z of 0.6 from 0.8)."""


def flex_study(seeds: int = FLEX_SEEDS, long_seeds: int = FLEX_LONG_SEEDS, worlds=FLEX_RUN_WORLDS,
               write: bool = True) -> str:
    """The flexing-dive study (markdown; written into bench/RESULTS.md with ``write``).

    Per world: ``seeds`` 10-minute dives and ``long_seeds`` 30-minute ones (seeds 1…): polecal with its
    spectral residual model; on the stiff pole and the issue's pole also the white per-axis model of
    before, fitted to the same runs; the closed-form baseline on every run. Errors against the truth,
    the RMS of the normalised errors, the share within 3σ, the Whittle floor. Run it niced:
    ``nice -n 10 python -m bench.bench_align --flex``.
    """
    head = _study_head("dive")
    started = time.time()
    lines, detail, results = [head], [], []
    for world in worlds:
        variants = {"spectral": {}}
        if world in ("rigid", "resonant"):
            variants["white (before)"] = {"spectral_whitening": False}
        for duration, n in ((600.0, seeds), (1800.0, long_seeds)):
            rows = {name: [] for name in variants}
            refused = {name: 0 for name in variants}
            for seed in range(1, n + 1):
                for name, run in flex_runs(world, duration, seed, variants=variants).items():
                    if "refused" in run:
                        refused[name] += 1
                        detail.append(f"- {world}, {duration / 60:.0f} min, seed {seed}, {name}: {run['refused']}")
                    else:
                        rows[name].append(run)
            for name, runs in rows.items():
                lines.append(_study_row(world, duration, name, runs, refused[name], n))
                results += _study_result(world, duration, name, runs, refused[name])
                print(lines[-1], flush=True)
    text = "\n".join([STUDY_NOTES.format(seeds=seeds, long_seeds=long_seeds), "", *lines]
                     + (["", "Refusals:", *detail] if detail else []))
    if write:
        write_study("flexing dives", flex_study, text, results, started)
    return text


STUDY_NOTES = """Truth-simulator dives (fusion/sim) at the reference noise levels, {seeds} seeds of 10 minutes
and {long_seeds} of 30 minutes per pole world: `rigid` (the dive preset, 0.02° at 3 Hz), `resonant` (the issue's
0.2° RMS at 3 Hz) and four worlds the residual model does not assume — `broadband` (0.3°, a pole damped to ζ =
0.5 at 2 Hz), `narrowband` (0.25°, a nearly sinusoidal 4 Hz), `two-mode` (0.2° at 1.5 Hz + 0.1° at 5 Hz),
`torsion` (0.3° at 2.5 Hz + 10 % torsion about the pole axis); the vehicle's own forcing of the pole on top.
Arrays as `polecal align fine` sees them (GX3 at its timer readings' true times, its 0–50 ms validity delay left
for τ; PHINS at validity; no byte round trip — that path is tests/calib/test_fine_align_honesty.py's).
`spectral`: polecal (generalised least squares on the measured residual spectrum, calib/fine_align_spectrum.py:
below the pole's modes the white floor plus its sin²(πfT) rise, with the configured bias wander added);
`white (before)`: the same code with the per-axis white weights of before, on the same runs. Closed-form
baseline: Kabsch on 0.2 s delta angles, bias from the mean residual (`closed_form_baseline`), on the same
arrays. Floor: the Whittle Cramér–Rao bound with the spectrum of the run's *true* residual (`whittle_floor`; the
slow bias wander, whose share of the 1σ comes from the configured densities, left out of it); "expected within
it at the Whittle floor": the share of runs an estimator at that bound would bring within the rotation target
(the mean over the runs of P(|e| < target), e ~ N(0, floor²)) — the targets bound a random error, and this is
about the most any estimator of these data can pass. z = error / reported 1σ."""


def _study_head(run: str) -> str:
    """The header of a study table; ``run``: what its second column names (the dive, the deck run)."""
    columns = ["world", run, "model", "runs (refused)", "max rotation error ° (median)",
               "closed-form baseline ° max (median)", "RMS rotation error °", "runs within the target",
               "expected within it at the Whittle floor",
               "max bias error rad/s", "baseline bias max", "max τ error ms", "max skew error ppm",
               "within 3σ (worst estimate)", "RMS z (rot x/y/z, bias x/y/z, τ, skew)",
               "1σ / Whittle floor, rotation (median)", "1σ / floor, τ (median)"]
    return "| " + " | ".join(columns) + " |\n" + "|---" * len(columns) + "|"


def _share_at_floor(runs: list[dict], target_deg: float) -> float:
    """The share of runs an efficient estimator would bring within ``target_deg``: the mean over the runs of
    P(|e| < target) for e ~ N(0, diag(floor²)), each run's Whittle floor of the rotation (its Cramér–Rao
    bound; the slow bias wander left out, so a share no estimator of these data exceeds)."""
    return float(np.mean([_pass_probability(r["floor"][:3], np.radians(target_deg)) for r in runs]))


ROTATION_TARGET_DEG = {False: 0.1, True: 0.05}
"""Issue 14's rotation targets, degrees: 10-minute dives (False), 30-minute ones (True)."""
DECK_TARGET_DEG = 0.02
"""The deck calibration's rotation target, degrees (issue 5)."""


def _study_result(world: str, duration: float, name: str, runs: list[dict], refused: int,
                  target: float | None = None) -> list[Result]:
    """The study's result line of one world, dive length and residual model: the max rotation error of
    polecal against the closed-form baseline's on the same runs (issue 14's targets)."""
    if not runs:
        return []
    errors = np.array([np.degrees(np.linalg.norm(r["err"][:3])) for r in runs])
    base = max(r["base_rot_deg"] for r in runs)
    target = ROTATION_TARGET_DEG[duration >= 1800.0] if target is None else target
    return [Result(f"{world}, {duration / 60:.0f} min, {name}: max rotation error", errors.max() * 1e3, "mdeg",
                   baseline=base * 1e3, target=f"< {target * 1e3:g} mdeg",
                   note=f"{len(runs)} runs ({refused} refused), {np.mean(errors < target):.0%} within the target "
                        f"({_share_at_floor(runs, target):.0%} expected at the Whittle floor), "
                        f"RMS {np.sqrt(np.mean(errors**2)) * 1e3:.1f} mdeg; baseline: the closed-form aligner's max")]


def _study_row(world: str, duration: float, name: str, runs: list[dict], refused: int, n: int,
               target: float | None = None) -> str:
    if not runs:
        return f"| {world} | {duration / 60:.0f} min | {name} | 0 ({refused}) |" + " |" * 13
    rot = np.array([np.degrees(np.linalg.norm(r["err"][:3])) for r in runs])
    base = np.array([r["base_rot_deg"] for r in runs])
    bias = np.array([np.abs(r["err"][3:6]).max() for r in runs])
    base_bias = np.array([r["base_bias"] for r in runs])
    tau = np.array([abs(r["err"][6]) * 1e3 for r in runs])
    skew = np.array([abs(r["err"][7]) for r in runs])
    ratio_rot = np.median([np.linalg.norm(r["sigma"][:3]) / np.linalg.norm(r["floor"][:3]) for r in runs])
    ratio_tau = np.median([r["sigma"][6] / r["floor"][6] for r in runs])
    rms, within = _z_table(runs)
    target = ROTATION_TARGET_DEG[duration >= 1800.0] if target is None else target
    return (f"| {world} | {duration / 60:.0f} min | {name} | {len(runs)} ({refused}) | "
            f"{rot.max():.4f} ({np.median(rot):.4f}) | {base.max():.4f} ({np.median(base):.4f}) | "
            f"{np.sqrt(np.mean(rot**2)):.4f} | {np.mean(rot < target):.0%} (< {target:g}°) | "
            f"{_share_at_floor(runs, target):.0%} | "
            f"{bias.max():.1e} | {base_bias.max():.1e} | {tau.max():.3f} | {skew.max():.2f} | {within} | {rms} | "
            f"{ratio_rot:.2f} | {ratio_tau:.2f} |")


def deck_study(seeds: int = 10, duration_s: float = 600.0, write: bool = True) -> str:
    """Deck runs (the `deck` preset: hand rotations found and dropped, crane swings) with the spectral and the
    white residual model on the same arrays: no loss on rigid data (markdown; written into bench/RESULTS.md)."""
    started = time.time()
    variants = {"spectral": {}, "white (before)": {"spectral_whitening": False}}
    rows = {name: [] for name in variants}
    refused = {name: 0 for name in variants}
    for seed in range(1, seeds + 1):
        for name, run in flex_runs("rigid", duration_s, seed, scenario="deck", variants=variants).items():
            if "refused" in run:
                refused[name] += 1
            else:
                rows[name].append(run)
    head = _study_head("run")
    lines = [f"{seeds} seeds of {duration_s / 60:.0f} minutes; the baseline does not drop the hand rotations.",
             "", head]
    results = []
    for name in variants:
        lines.append(_study_row("deck", duration_s, name, rows[name], refused[name], seeds, DECK_TARGET_DEG))
        results += _study_result("deck", duration_s, name, rows[name], refused[name], DECK_TARGET_DEG)
        print(lines[-1], flush=True)
    text = "\n".join(lines)
    if write:
        write_study("deck", deck_study, text, results, started)
    return text


def write_study(name: str, study, text: str, results: list[Result], started: float, path: Path = RESULTS) -> None:
    """Write an accuracy study's section ``align NAME`` of bench/RESULTS.md (:func:`bench.common.write_section`:
    date, machine, the command, the ``study`` function's docstring, ``results``, the markdown ``text``), in
    the place of its block of before (``<!-- bench align: NAME -->`` … ``<!-- end bench align: NAME -->``), or
    the first time after the ``align`` section."""
    begin, end = f"<!-- bench align: {name} -->", f"<!-- end bench align: {name} -->"
    marked = f"<!-- bench:align {name} -->\n<!-- /bench:align {name} -->"
    doc = path.read_text() if path.exists() else ""
    if begin in doc and end in doc:
        path.write_text(doc[:doc.index(begin)] + marked + doc[doc.index(end) + len(end):])
    elif marked.splitlines()[0] not in doc and "<!-- /bench:align -->\n" in doc:  # first time: after `align`
        at = doc.index("<!-- /bench:align -->\n") + len("<!-- /bench:align -->\n")
        path.write_text(doc[:at] + "\n" + marked + "\n" + doc[at:])
    flag = {"sweep": "--sweep", "honesty": "--honesty", "deck": "--deck", "flexing dives": "--flex"}[name]
    write_section(f"align {name}", study, results, f"nice -n 10 python -m bench.bench_align {flag}", started,
                  path=path, tables=text)


if __name__ == "__main__":
    import sys

    from bench.common import report

    if "--sweep" in sys.argv:
        print(sweep())
    elif "--flex" in sys.argv:  # [--worlds a,b] [--seeds N] [--long-seeds M]: a part, not written
        def _arg(name, default):
            return sys.argv[sys.argv.index(name) + 1] if name in sys.argv else default
        part = any(name in sys.argv for name in ("--worlds", "--seeds", "--long-seeds"))
        print(flex_study(int(_arg("--seeds", FLEX_SEEDS)), int(_arg("--long-seeds", FLEX_LONG_SEEDS)),
                         tuple(_arg("--worlds", ",".join(FLEX_RUN_WORLDS)).split(",")), write=not part))
    elif "--deck" in sys.argv:
        print(deck_study())
    elif "--honesty" in sys.argv:
        print(honesty())
    else:
        report(run())
