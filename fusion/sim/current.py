"""Ocean current field (NED, m/s), uniform in space: steady + tidal ellipse + turbulence.

``c(t) = c_steady + A[cos(Ωt + φ) ê + ½ sin(Ωt + φ) ê⊥] + c_turb(t)``: a tidal ellipse of
major amplitude ``A`` along a seeded horizontal direction ê, and turbulence as a first-order
Gauss–Markov (Ornstein–Uhlenbeck) process per axis (RMS σ horizontal, σ/2 vertical,
correlation time τ) sampled on a 10 Hz grid and linearly interpolated between.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

from fusion.sim.params import SimParams

__all__ = ["CurrentField"]

TURBULENCE_GRID_HZ = 10.0


class CurrentField:
    """Current ``c(t)`` (N, 3) m/s NED for times over ``[0, p.duration_s]``."""

    def __init__(self, p: SimParams, rng: np.random.Generator):
        self.steady = np.asarray(p.current_steady_ned_mps, dtype=float)
        self.amp, self.omega = p.current_tidal_amp_mps, 2.0 * math.pi / p.current_tidal_period_s
        self.phase = rng.uniform(0.0, 2.0 * math.pi)
        beta = rng.uniform(0.0, 2.0 * math.pi)
        self.major = np.array([math.cos(beta), math.sin(beta), 0.0])
        self.minor = np.array([-math.sin(beta), math.cos(beta), 0.0])
        self.h = 1.0 / TURBULENCE_GRID_HZ
        n = int(math.ceil(p.duration_s / self.h)) + 2
        sigma = p.current_turbulence_rms_mps * np.array([1.0, 1.0, 0.5])
        phi = math.exp(-self.h / p.current_turbulence_tau_s)
        e = rng.standard_normal((n, 3)) * sigma
        e[1:] *= math.sqrt(1.0 - phi * phi)  # e[0]: a stationary start
        self.turbulence = lfilter([1.0], [1.0, -phi], e, axis=0)

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        x = t / self.h
        k = np.clip(x.astype(np.int64), 0, len(self.turbulence) - 2)
        s = (x - k)[:, None]
        turb = (1.0 - s) * self.turbulence[k] + s * self.turbulence[k + 1]
        arg = self.omega * t + self.phase
        tide = self.amp * (np.cos(arg)[:, None] * self.major + 0.5 * np.sin(arg)[:, None] * self.minor)
        return self.steady + tide + turb
