"""Run a simulation: resolve the parameters, build the world, sample every sensor (DESIGN.md §6).

Rates: the truth is stored at ``truth_rate_hz`` (default: the GX3 rate); the pole flex is
integrated on an ``internal_rate_hz`` grid (default 200 Hz) by exact discretisation and
evaluated exactly at every sample time; everything else is analytic. Work runs in chunks of
:data:`fusion.sim.world.CHUNK` samples on two threads, so memory is the outputs, the flex
grid (72 B per internal step) and some 100 MB of chunk temporaries (5-hour dive at 100 Hz:
≈ 1.6 GB peak, see bench/results_sim.md).
"""

from __future__ import annotations

import math

import numpy as np

from acq.samples import ImuSamples
from calib.config import Config
from fusion.sim import adv as adv_model
from fusion.sim import phins as phins_model
from fusion.sim.errors import SimulationError
from fusion.sim.gx3 import TICKS_PER_S, gx3_clock, inertial_errors
from fusion.sim.host import HostLatency
from fusion.sim.params import SimParams, resolve
from fusion.sim.result import SimResult
from fusion.sim.world import World, chunked

__all__ = ["simulate"]


def _truth_times(p: SimParams) -> np.ndarray:
    n = int(math.floor(p.duration_s * p.truth_rate_hz + 1e-9)) + 1
    return np.arange(n) / p.truth_rate_hz


def _segments(world: World) -> dict[str, np.ndarray]:
    rows = world.scenario.segments
    return {
        "segment_kind": np.array([s.kind for s in rows], dtype="<U8"),
        "segment_frame": np.array([s.frame for s in rows], dtype="<U2"),
        "segment_axis": np.array([s.axis for s in rows], dtype=np.int64),
        "segment_sign": np.array([s.sign for s in rows], dtype=np.int64),
        "segment_t_s": np.array([(s.start_s, s.end_s) for s in rows], dtype=float).reshape(-1, 2),
        "segment_angle_rad": np.array([s.angle_rad for s in rows], dtype=float),
    }


def _scaled(values: np.ndarray, scale_misalignment: tuple) -> np.ndarray:
    """``(I + M) v`` row-wise (N, 3); a copy of ``values`` when M = 0."""
    m = np.array(scale_misalignment)
    return values + values @ m.T if np.any(m) else values.copy()


def _derived(p: SimParams, world: World, truth: dict[str, np.ndarray]) -> dict:
    scale = 1.0 + p.gx3_drift_ppm * 1e-6
    tilt = truth["flex_tilt_rad"]
    return {
        "q_b_to_mu_true": world.q_b_to_mu_true.tolist(),
        "mount_error_deg": math.degrees(float(np.linalg.norm(p.mount_error_rad))),
        "earth_rate_ned_radps": world.earth_rate.tolist(),
        "gx3_clock_zero_s": p.gx3_clock_offset_s - p.gx3_initial_ticks / TICKS_PER_S / scale,
        "flex_tilt_rms_rad": float(np.sqrt(np.mean(np.einsum("ij,ij->i", tilt, tilt)))),
    }


def simulate(scenario: str | None = None, duration_s: float | None = None, seed: int | None = None, *,
             config: Config | None = None, params: SimParams | None = None, **overrides) -> SimResult:
    """Simulate one run; any :class:`SimParams` field can be given as a keyword.

    ``scenario``, ``duration_s``, ``seed`` and ``overrides`` replace fields of ``params``
    (default :class:`SimParams`); ``None`` fields are resolved from the scenario preset,
    ``config`` (default :func:`calib.config.load_config`) and seeded draws
    (:func:`fusion.sim.params.resolve`). Raises :class:`~fusion.sim.errors.SimulationError`
    for a bad parameter.
    """
    base = params or SimParams()
    named = {k: v for k, v in (("scenario", scenario), ("duration_s", duration_s), ("seed", seed))
             if v is not None}
    p = resolve(base.replace(**named, **overrides), config)
    world = World(p)

    truth = chunked(world.truth, _truth_times(p))
    truth.update(_segments(world))

    clock = gx3_clock(p)
    if len(clock.t_s) == 0:
        raise SimulationError(f"no GX3 sample is valid within duration_s = {p.duration_s} s (clock offset "
                              f"{p.gx3_clock_offset_s} s + time offset {p.gx3_time_offset_s} s)")
    clean = chunked(world.gx3, clock.t_s)
    t_nav = phins_model.phins_times(p)
    nav = chunked(world.phins, t_nav)
    t_adv = adv_model.adv_times(p)
    water = chunked(world.adv, t_adv)
    derived = _derived(p, world, truth)
    rngs = world.rngs
    del world  # the flex grid is no longer needed: free it before the noise is drawn

    gyro_err, accel_err = inertial_errors(p, rngs["gx3"], len(clock.t_s))
    gyro = _scaled(clean["gyro"], p.gyro_scale_misalignment) + gyro_err
    del gyro_err
    accel = _scaled(clean["accel"], p.accel_scale_misalignment) + accel_err
    del accel_err
    mag = clean["mag"] + rngs["gx3"].standard_normal(clean["mag"].shape) * p.mag_noise_gauss
    gx3_clean = ImuSamples(t_s=clock.t_s, ticks=clock.ticks, gyro_radps=clean["gyro"],
                           accel_mps2=clean["accel"], mag_gauss=clean["mag"], q_mu_to_w=clean["q_mu_to_w"])
    gx3 = ImuSamples(t_s=clock.t_s, ticks=clock.ticks, gyro_radps=gyro, accel_mps2=accel, mag_gauss=mag)

    phins_clean = phins_model.navigation(p, t_nav, nav["euler_rad"], nav["omega_b"], nav["vel_ned"],
                                         nav["f_b"], nav["pos_ned"])
    phins = phins_model.measured(p, rngs["phins"], phins_clean)
    adv_clean, adv = adv_model.measured(p, rngs["adv"], t_adv, water["vel_xyz"], water["depth"])

    host = HostLatency(p, rngs["host"])
    host_time_s = {"gx3": host.arrivals(gx3.t_s), "phins": host.arrivals(t_nav + p.phins_latency_s),
                   "adv": host.arrivals(t_adv)}
    return SimResult(truth=truth, gx3=gx3, gx3_clean=gx3_clean, phins=phins, phins_clean=phins_clean, adv=adv,
                     adv_clean=adv_clean, host_time_s=host_time_s, params=p, derived=derived)

