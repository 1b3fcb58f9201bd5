"""PHINS model: navigation epochs from the truth, then noise, then output quantisation.

At each epoch ``t_k = k / phins_rate_hz`` (PHINS clock = true time; ``utc_s = utc_start_s + t``):
roll, pitch, heading of ``q_bw``; body rates ``ω_b`` (relative to NED — the PHINS reports
rates compensated for earth rotation, reference/phins.md §2); NED velocity of its centre;
specific force ``f_b = R_wb (a − g)``; latitude/longitude from the NED position on a flat
world around the start point (WGS-84 equatorial radius); depth = NED down position.

Errors: white attitude noise (``phins_attitude_noise_rad`` RMS per angle), velocity noise
(``phins_velocity_noise_mps`` RMS per axis), rate and specific-force noise of the configured
densities (σ = density·√rate). Order: the noise is the INS's own estimation error, so it is
added first; then each angle is quantised to ``phins_attitude_quantum_rad`` (0.001°) as
printed in its output (heading wrapped to [0, 2π)). Position is not perturbed. The output
latency (``phins_latency_s``) delays only the host arrival (:mod:`fusion.sim.host`).
"""

from __future__ import annotations

import math

import numpy as np

from acq.samples import NavSamples
from fusion.sim.params import SimParams

__all__ = ["EARTH_RADIUS_M", "measured", "navigation", "phins_times"]

EARTH_RADIUS_M = 6_378_137.0


def phins_times(p: SimParams) -> np.ndarray:
    """Validity times (N,) s of every PHINS epoch within ``[0, duration_s]``."""
    n = int(math.floor(p.duration_s * p.phins_rate_hz + 1e-9)) + 1
    return np.arange(n) / p.phins_rate_hz


def navigation(p: SimParams, t: np.ndarray, euler_rad: np.ndarray, omega_b: np.ndarray, vel_ned: np.ndarray,
               f_b: np.ndarray, pos_ned: np.ndarray) -> NavSamples:
    """Noise-free epochs (roll, pitch, heading ``euler_rad`` (N, 3); heading any branch)."""
    lat = p.start_lat_deg + np.degrees(pos_ned[:, 0] / EARTH_RADIUS_M)
    east_radius = EARTH_RADIUS_M * math.cos(math.radians(p.start_lat_deg))
    lon = p.start_lon_deg + np.degrees(pos_ned[:, 1] / east_radius)
    return NavSamples(t_s=t, utc_s=p.utc_start_s + t, roll_rad=euler_rad[:, 0].copy(),
                      pitch_rad=euler_rad[:, 1].copy(), heading_rad=np.mod(euler_rad[:, 2], 2.0 * math.pi),
                      rates_b_radps=omega_b, vel_ned_mps=vel_ned, accel_b_mps2=f_b, lat_deg=lat, lon_deg=lon,
                      depth_m=pos_ned[:, 2].copy())


def _quantised(angle: np.ndarray, quantum: float) -> np.ndarray:
    return np.rint(angle / quantum) * quantum if quantum > 0.0 else angle


def measured(p: SimParams, rng: np.random.Generator, clean: NavSamples) -> NavSamples:
    """``clean`` with the PHINS errors (module docstring)."""
    n, q = len(clean), p.phins_attitude_quantum_rad
    att = rng.standard_normal((n, 3)) * p.phins_attitude_noise_rad
    rates = clean.rates_b_radps + rng.standard_normal((n, 3)) * (p.phins_gyro_white_radps_rthz
                                                                 * math.sqrt(p.phins_rate_hz))
    vel = clean.vel_ned_mps + rng.standard_normal((n, 3)) * p.phins_velocity_noise_mps
    acc = clean.accel_b_mps2 + rng.standard_normal((n, 3)) * (p.phins_accel_white_mps2_rthz
                                                              * math.sqrt(p.phins_rate_hz))
    heading = np.mod(_quantised(clean.heading_rad + att[:, 2], q), 2.0 * math.pi)
    if q > 0.0:  # 360° itself prints as 0
        heading[np.isclose(heading, 2.0 * math.pi, rtol=0.0, atol=0.5 * q)] = 0.0
    return NavSamples(t_s=clean.t_s, utc_s=clean.utc_s, roll_rad=_quantised(clean.roll_rad + att[:, 0], q),
                      pitch_rad=_quantised(clean.pitch_rad + att[:, 1], q), heading_rad=heading,
                      rates_b_radps=rates, vel_ned_mps=vel, accel_b_mps2=acc, lat_deg=clean.lat_deg,
                      lon_deg=clean.lon_deg, depth_m=clean.depth_m)
