"""Motion correction by frequency band: polecal against every baseline in the same run (issue 15; DESIGN.md §5.10).

Scenarios (fusion.sim ``dive``, 180° turns peaking at 4.8 °/s, reference noise levels, the
alignment = the simulator's answer key): a Std Bin PHINS (20 Hz, its own rates and specific
force) and an NMEA-only one (5 Hz, rates and specific force derived, noise widened), with the
pole rigid or flexing 0.1–0.5° at 1–5 Hz, and one with a near-perfect PHINS velocity (a
DVL-aided PHINS can be far better than the configured 3 mm/s).

Methods, all on the same inputs: ``polecal`` — the ``full`` filter and RTS smoother with the
complementary strapdown velocity (:func:`fusion.filters.run_offline` with ``strapdown``);
``full`` — the same without the strapdown stage; baselines: ``rigid`` (PHINS velocity +
R·(ω × l), Δv = 0), ``mhkit`` (the real ``mhkit.dolfyn.adv.motion.CalcMotion``: the GX3's
high-passed accelerometer integral plus its rotation term, no INS — skipped, with a line
saying so, when mhkit is not installed: ``pip install '.[bench]'``), ``dolfyn+PHINS``
(dolfyn's filters on the GX3 acceleration relative to the PHINS, :func:`fusion.compare.baselines.dolfyn_delta_v`,
composed with the rigid-body formula), ``seed`` (the report's model, smoothed), ``gyro``
(:func:`fusion.compare.baselines.gyro_only`, composed). Error of ``v_mu_ned_mps`` and ``v_adv_ned_mps``
against the truth by band (:mod:`fusion.compare.bands`, after a 60 s start-up), mm/s. Target per band:
polecal ≤ 1.25 × the best baseline + 0.25 mm/s; total ≤ 0.6 × the best baseline's total.
Honesty: polecal's RMS z (error / reported 1σ, per axis) in total and per band. ``oracle``: the total
of the best blend of every method above, weights of their own in each of 40 frequency bands fitted to
the truth itself (:func:`fusion.compare.bands.oracle_error`) — no method a user has, but a bound on
what blending these estimates by frequency reaches: a total target below it is out of reach of any such blend.

``python -m bench motion`` prints the tables; bench.common writes them into the ``motion`` section
of bench/RESULTS.md (``--quick``: the first two scenarios, 300 s).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from bench.common import Report, Result
from fusion.compare import baselines
from fusion.compare.bands import BAND_NAMES, band_errors, band_z, oracle_error
from fusion.filters import StrapdownOptions, run_offline
from fusion.model.deltas import head_delta_v
from fusion.model.inputs import FusionInputs, Geometry, align_inputs
from fusion.model.nav_derived import derived_noise
from fusion.model.noise import ImuNoise
from fusion.rowwise import cross, matvec, quat_matrix
from fusion.sim import FLEX_WORLDS
from tests.fusion.filters.test_fusion_cases import make_case

TURN = {"turn_s": 82.0, "leg_s": 60.0}
"""180° turns of 82 s: peak yaw rate 180°·35/16/82 = 4.8 °/s (fusion.sim.profiles)."""
SCENARIOS = {
    "stdbin flex 0.2° 3 Hz": {"nmea": False, "flex_rms_deg": 0.2, "flex_hz": 3.0},
    "nmea flex 0.2° 3 Hz": {"nmea": True, "flex_rms_deg": 0.2, "flex_hz": 3.0},
    "stdbin rigid": {"nmea": False, "rigid": True},
    "nmea rigid": {"nmea": True, "rigid": True},
    "nmea flex 0.5° 1 Hz": {"nmea": True, "flex_rms_deg": 0.5, "flex_hz": 1.0},
    "stdbin flex 0.1° 5 Hz": {"nmea": False, "flex_rms_deg": 0.1, "flex_hz": 5.0},
    "nmea rigid, clean PHINS velocity": {"nmea": True, "rigid": True, "clean": True},
    "stdbin flex 0.2° 3 Hz, clean PHINS velocity": {"nmea": False, "flex_rms_deg": 0.2, "flex_hz": 3.0, "clean": True},
    "nmea broadband flex": {"nmea": True, "world": "broadband"},
    "nmea narrowband flex": {"nmea": True, "world": "narrowband"},
    "stdbin two-mode flex": {"nmea": False, "world": "two-mode"},
    "nmea torsion": {"nmea": True, "world": "torsion"},
    "stdbin GX3 noise ×2 (filter told ×1)": {"nmea": False, "flex_rms_deg": 0.3, "flex_hz": 2.0,
                                             "sim": {"gyro_white_radps_rthz": 2 * 5.235988e-4,
                                                     "accel_white_mps2_rthz": 2 * 7.84532e-4}},
    "nmea bias τ 10 s (filter told 100 s)": {"nmea": True, "flex_rms_deg": 0.3, "flex_hz": 2.0,
                                             "sim": {"bias_instability_tau_s": 10.0},
                                             "filter_noise": {"bias_instability_tau_s": 100.0}},
}
"""Worlds: flex 0.1–0.5° at 1–5 Hz, rigid, fusion.sim.FLEX_WORLDS (issue 14: broadband, narrowband,
second mode, torsion) and misconfigured noise — none of the last four the filter assumes."""
BASELINES = ("rigid", "mhkit", "dolfyn+PHINS", "seed", "gyro")
METHODS = ("polecal", "full") + BASELINES
KEYS = ("v_mu_ned_mps", "v_adv_ned_mps")
MM = 1e3


def _strip(nav):
    nan = np.full_like(nav.rates_b_radps, np.nan)
    return dataclasses.replace(nav, rates_b_radps=nan, accel_b_mps2=nan)


def compose(inputs: FusionInputs, geometry: Geometry, dv: np.ndarray) -> dict[str, np.ndarray]:
    """Microstrain and head NED velocities (report eq. 2.4) of a rigid-pole motion delta ``dv`` (N, 3)."""
    R = quat_matrix(inputs.q_b_to_w)
    w = inputs.omega_b_radps
    dv_adv, _ = head_delta_v(dv, w, geometry.pole_m, geometry.adv_pole_m)
    return {"v_mu_ned_mps": inputs.vel_ned_mps + matvec(R, cross(w, geometry.lever_arm_m) + dv),
            "v_adv_ned_mps": inputs.vel_ned_mps + matvec(R, cross(w, geometry.adv_lever_arm_m) + dv_adv)}


def mhkit_velocities(inputs: FusionInputs, geometry: Geometry) -> dict[str, np.ndarray] | None:
    """The head motion ``mhkit.dolfyn`` computes (``CalcMotion.calc_velacc`` + ``calc_velrot``, its
    defaults) from the GX3 alone, in NED; None when mhkit is not installed."""
    try:
        import xarray as xr
        from mhkit.dolfyn.adv.motion import CalcMotion
    except ImportError:
        return None
    R_mu_w = quat_matrix(inputs.q_b_to_w) @ geometry.R_mu_b  # μ → NED (the IMU's orientation)
    n = len(inputs)
    fs = 1.0 / float(np.median(np.diff(inputs.t_s)))
    # dolfyn: accel_earth = orientmatᵀ accel_inst (einsum "ij...,i...->j..."), so orientmat[:, :, n] = R_μw,nᵀ.
    ds = xr.Dataset({"orientmat": (("earth", "inst", "time"), np.transpose(R_mu_w, (2, 1, 0))),
                     "accel": (("dirIMU", "time"), inputs.f_mu_mps2.T),
                     "angrt": (("dirIMU", "time"), (inputs.omega_mu_radps - geometry.gyro_bias_radps).T)},
                    coords={"time": np.arange(n)},
                    attrs={"fs": fs, "coord_sys": "inst", "inst_make": "Nortek", "inst_model": "Vector"})
    calc = CalcMotion(ds)
    velacc = calc.calc_velacc().T
    body2imu = np.array([0.00635, 0.00635, 0.14986])  # dolfyn's Vector IMU offset, subtracted inside calc_velrot
    head_mu = geometry.R_mu_b.T @ (geometry.adv_lever_arm_m - geometry.lever_arm_m)
    velrot = calc.calc_velrot(head_mu + body2imu, to_earth=False).T
    return {"v_mu_ned_mps": velacc, "v_adv_ned_mps": velacc + matvec(R_mu_w, velrot)}


def run_scenario(name: str, duration_s: float, seed: int = 1) -> dict:
    """Band errors (m/s) of every method, polecal's band z, on one scenario of :data:`SCENARIOS`."""
    spec = SCENARIOS[name]
    kw = dict(TURN)
    kw["phins_rate_hz"] = 5.0 if spec["nmea"] else 20.0
    if spec.get("rigid"):
        kw.update(flex_random_rms_rad=1e-7, flex_vehicle_gain=0.0)
    elif "world" in spec:
        kw.update(FLEX_WORLDS[spec["world"]])
    else:
        kw.update(flex_rms_deg=spec["flex_rms_deg"], flex_hz=spec["flex_hz"])
    if spec.get("clean"):
        kw.update(phins_velocity_noise_mps=1e-4)
    kw.update(spec.get("sim", {}))
    case = make_case("dive", duration_s, seed, **kw)
    geo, sim = case.geometry, case.sim
    told = ImuNoise.from_config(**spec.get("filter_noise",
                                           {"bias_instability_tau_s": sim.params.bias_instability_tau_s}))
    if spec["nmea"]:
        inputs = align_inputs(sim.gx3, _strip(sim.phins))
        noise = derived_noise(told, kw["phins_rate_hz"], lever_arm_m=geo.lever_arm_m)
    else:
        inputs, noise = case.inputs, told
    started = time.perf_counter()
    polecal = run_offline(inputs, "full", geo, noise, strapdown=StrapdownOptions(phins_rate_hz=kw["phins_rate_hz"]))
    wall = time.perf_counter() - started
    full = run_offline(inputs, "full", geo, noise)
    seed_res = run_offline(inputs, "seed", geo, noise)
    est = {"polecal": {k: getattr(polecal, k) for k in KEYS}, "full": {k: getattr(full, k) for k in KEYS},
           "rigid": compose(inputs, geo, np.zeros((len(inputs), 3))),
           "mhkit": mhkit_velocities(inputs, geo),
           "dolfyn+PHINS": compose(inputs, geo, baselines.dolfyn_delta_v(inputs, geo)),
           "seed": {k: getattr(seed_res, k) for k in KEYS},
           "gyro": compose(inputs, geo, baselines.gyro_only(inputs, geo))}
    keep, t = case.keep, inputs.t_s[case.keep]
    bands = {key: {m: (None if est[m] is None else band_errors(t, (est[m][key] - case.truth[key])[keep]))
                   for m in METHODS} for key in KEYS}
    z = {key: band_z(t, (getattr(polecal, key) - case.truth[key])[keep], getattr(polecal, "sigma_" + key)[keep])
         for key in KEYS}
    oracle = {key: oracle_error(t, [(est[m][key] - case.truth[key])[keep] for m in METHODS if est[m] is not None])
              for key in KEYS}
    err = (polecal.dv_b_mps - case.dv_true)[keep]
    nees = float(np.mean(np.einsum("ni,nij,nj->n", err, np.linalg.inv(polecal.cov_dv_b[keep]), err)))
    nis = polecal.nis[keep]
    nis = nis[np.isfinite(nis)]
    honesty = {"nees": nees, "nis mean": float(np.mean(nis)), "nis median": float(np.median(nis)),
               "alpha": float(np.median(polecal.alpha[keep])), "beta": float(np.median(polecal.beta[keep]))}
    return {"bands": bands, "z": z, "oracle": oracle, "wall": wall, "honesty": honesty}


def verdict(bands: dict[str, dict | None]) -> tuple[bool, list[str]]:
    """Whether polecal meets the targets against the baselines present, and the bands where it does not."""
    present = [m for m in BASELINES if bands[m] is not None]
    misses = []
    for band in BAND_NAMES:
        best = min(bands[m][band] for m in present)
        limit = 0.6 * best if band == "total" else 1.25 * best + 0.25e-3
        if bands["polecal"][band] > limit:
            misses.append(f"{band} {MM * bands['polecal'][band]:.2f} > {MM * limit:.2f}")
    return not misses, misses


def markdown(rows: dict[str, dict], duration_s: float, wall: float, mhkit_missing: bool) -> str:
    out = [f"Simulated `dive` runs of {duration_s:.0f} s (seed 1), 180° turns peaking at 4.8 °/s, reference noise "
           "levels, alignment = answer key. Error 3-D RMS after a 60 s start-up by band (FFT split, "
           "`fusion.compare.bands`), 1-minute means and total, mm/s. `polecal` = `full` + RTS smoother + "
           "complementary strapdown velocity (`fusion.filters.strapdown`); `full` = without that stage. Target: per "
           "band ≤ 1.25 × best baseline + 0.25 mm/s, total ≤ 0.6 × best baseline total. z = polecal's error / "
           "reported 1σ, RMS per band (total: 1 when honest).", ""]
    if mhkit_missing:
        out += ["mhkit is not installed: the `mhkit` baseline is skipped (`pip install '.[bench]'`).", ""]
    for name, r in rows.items():
        for key in KEYS:
            b = r["bands"][key]
            ok, misses = verdict(b)
            out += [f"### {name}: `{key}`", "", "| method | " + " | ".join(BAND_NAMES) + " |",
                    "|---|" + "---|" * len(BAND_NAMES)]
            for m in METHODS:
                cells = " | ".join("skipped" if b[m] is None else f"{MM * b[m][n]:.3f}" for n in BAND_NAMES)
                out.append(f"| {m} | {cells} |")
            z = r["z"][key]
            out.append("| polecal z | " + " | ".join("—" if n not in z else f"{z[n]:.2f}" for n in BAND_NAMES) + " |")
            out += ["", f"oracle blend of every method: total {MM * r['oracle'][key]:.3f}", "",
                    "targets met" if ok else "targets missed: " + "; ".join(misses), ""]
        h = r["honesty"]
        out += [f"Δv_b (smoothed): NEES {h['nees']:.2f} (3 when consistent); forward NIS of the 2 monitored gyro "
                f"components mean {h['nis mean']:.2f} / median {h['nis median']:.2f} (χ²₂: 2 / 1.39); "
                f"α {h['alpha']:.2f}, β {h['beta']:.2f} (median).", ""]
    out += [f"Wall time {wall:.0f} s.", ""]
    return "\n".join(out)


def table(quick: bool) -> tuple[dict[str, dict], float]:
    duration = 300.0 if quick else 600.0
    names = list(SCENARIOS)[:2] if quick else list(SCENARIOS)
    return {name: run_scenario(name, duration) for name in names}, duration


def run(quick: bool = False) -> Report:
    began = time.perf_counter()
    rows, duration = table(quick)
    mhkit_missing = any(r["bands"][KEYS[0]]["mhkit"] is None for r in rows.values())
    text = markdown(rows, duration, time.perf_counter() - began, mhkit_missing)
    print(text)
    results = []
    for name, r in rows.items():
        for key in KEYS:
            b = r["bands"][key]
            best = min(b[m]["total"] for m in BASELINES if b[m] is not None)
            ok, misses = verdict(b)
            results.append(Result(f"{name}: {key} total", MM * b["polecal"]["total"], "mm/s RMS", baseline=MM * best,
                                  target="≤ 0.6 × best baseline; bands ≤ 1.25 × best + 0.25",
                                  note=("met" if ok else "missed: " + "; ".join(misses))
                                  + f"; z {r['z'][key]['total']:.2f}; oracle {MM * r['oracle'][key]:.2f}"))
    return Report(results, text)


if __name__ == "__main__":
    run()
