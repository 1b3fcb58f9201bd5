"""ADV model: water velocity relative to the probe, in the probe's XYZ frame.

The probe sits on the same pole as the Microstrain: its sample volume is at
``p + Exp(δθ)(l_adv − p)`` in b and its frame turns with the flex,
``R_adv→b(t) = Exp(δθ) R_adv→b`` (the deck hand rotations move only the Microstrain). It
measures ``R_w→adv (c − v_adv)`` — current at the head minus the head's NED velocity — plus
white noise of ``adv_noise_mps`` RMS per axis, at ``k / adv_rate_hz`` (its clock = true time).
Beam correlations are 90 % ± 2 % (clipped to 0–100); pressure is depth × 1.0055 dbar/m
(sea water, gauge).
"""

from __future__ import annotations

import math

import numpy as np

from acq.samples import AdvSamples
from fusion.sim.params import SimParams

__all__ = ["DBAR_PER_M", "adv_times", "measured"]

DBAR_PER_M = 1.0055


def adv_times(p: SimParams) -> np.ndarray:
    """Sample times (N,) s within ``[0, duration_s]``."""
    n = int(math.floor(p.duration_s * p.adv_rate_hz + 1e-9)) + 1
    return np.arange(n) / p.adv_rate_hz


def measured(p: SimParams, rng: np.random.Generator, t: np.ndarray, vel_xyz_clean: np.ndarray,
             depth_m: np.ndarray) -> tuple[AdvSamples, AdvSamples]:
    """Noise-free and measured samples from the true relative velocity (N, 3) m/s, ADV XYZ."""
    n = len(t)
    noisy = vel_xyz_clean + rng.standard_normal((n, 3)) * p.adv_noise_mps
    corr = np.clip(90.0 + 2.0 * rng.standard_normal((n, 3)), 0.0, 100.0)
    pressure = depth_m * DBAR_PER_M
    clean = AdvSamples(t_s=t, vel_xyz_mps=vel_xyz_clean, correlation_pct=np.full((n, 3), 90.0),
                       pressure_dbar=pressure)
    return clean, AdvSamples(t_s=t, vel_xyz_mps=noisy, correlation_pct=corr, pressure_dbar=pressure.copy())
