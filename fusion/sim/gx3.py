"""GX3 model: its drifting, wrapping clock and its inertial errors (DESIGN.md §4, §6).

Clock (see :mod:`fusion.sim.params` for the sign conventions): sample ``k`` carries the
unwrapped timer value ``T_k = gx3_initial_ticks + round(k·62 500/rate)``, reported as the u32
``T_k mod 2³²``; the timer reading happens at true time
``t_clock = gx3_clock_offset_s + (T_k − T_0)/62 500/(1 + drift_ppm·1e-6)`` (for rates that
divide 62 500 exactly; otherwise the reported tick is rounded) and the sample is valid at
``t_s = t_clock + gx3_time_offset_s``.

Errors, per axis of μ (the outputs are instantaneous values at ``t_s``)::

    ω̃ = (I + M_g) ω + b_g + b_g,GM(t) + b_g,RW(t) + n_g
    f̃ = (I + M_a) f + b_a + b_a,GM(t) + b_a,RW(t) + n_a

``b`` constant (seeded); ``b_GM`` first-order Gauss–Markov with correlation time
``bias_instability_tau_s`` and σ = instability / 0.6174 (the peak of a Gauss–Markov Allan
deviation is 0.6174 σ at τ ≈ 1.89 T, so the Allan floor equals the configured bias
instability); ``b_RW`` a random walk of density K (σ per step K·√Δt), zero at the first sample;
``n`` white of density N (σ = N·√rate, so the Allan deviation at τ = 1 s is N). ``M`` is the
scale/misalignment matrix (zero by default).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.signal import lfilter

from fusion.sim.params import SimParams

__all__ = ["GM_ALLAN_PEAK", "TICKS_PER_S", "GX3Clock", "gx3_clock", "inertial_errors"]

TICKS_PER_S = 62_500
"""GX3 timer rate (ticks/s, u32; reference/gx3.md §1.4)."""

GM_ALLAN_PEAK = 0.6174
"""Peak Allan deviation of a first-order Gauss–Markov process, in units of its σ."""


class GX3Clock(NamedTuple):
    """Sample times of the GX3: validity ``t_s`` (N,) s, clock time ``t_clock`` (N,) s (true
    time of the timer reading), reported ``ticks`` (N,) uint32, ``ticks_unwrapped`` (N,) int64."""

    t_s: np.ndarray
    t_clock: np.ndarray
    ticks: np.ndarray
    ticks_unwrapped: np.ndarray


def gx3_clock(p: SimParams) -> GX3Clock:
    """Every GX3 sample valid within ``[0, duration_s]``."""
    scale = 1.0 + p.gx3_drift_ppm * 1e-6
    first = p.gx3_clock_offset_s + p.gx3_time_offset_s
    n = max(int(math.floor((p.duration_s - first) * p.gx3_rate_hz * scale)) + 1, 0)
    k = np.arange(n, dtype=np.int64)
    t_clock = p.gx3_clock_offset_s + k / (p.gx3_rate_hz * scale)
    t_s = t_clock + p.gx3_time_offset_s
    keep = t_s <= p.duration_s
    k, t_clock, t_s = k[keep], t_clock[keep], t_s[keep]
    unwrapped = int(p.gx3_initial_ticks) + np.rint(k * (TICKS_PER_S / p.gx3_rate_hz)).astype(np.int64)
    ticks = (unwrapped % 2**32).astype(np.uint32)
    return GX3Clock(t_s, t_clock, ticks, unwrapped)


def _gauss_markov(rng: np.random.Generator, n: int, sigma: float, tau_s: float, dt: float) -> np.ndarray:
    phi = math.exp(-dt / tau_s)
    e = rng.standard_normal((n, 3)) * sigma
    e[1:] *= math.sqrt(1.0 - phi * phi)  # stationary from the first sample
    return lfilter([1.0], [1.0, -phi], e, axis=0)


def _random_walk(rng: np.random.Generator, n: int, density: float, dt: float) -> np.ndarray:
    steps = rng.standard_normal((n, 3)) * (density * math.sqrt(dt))
    steps[0] = 0.0
    return np.cumsum(steps, axis=0)


def inertial_errors(p: SimParams, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Additive gyro (n, 3) rad/s and accelerometer (n, 3) m/s² errors (bias + instability +
    walk + white) for ``n`` samples at ``gx3_rate_hz``."""
    dt = 1.0 / p.gx3_rate_hz
    out = []
    for bias, instability, walk, white in (
            (p.gyro_bias_radps, p.gyro_bias_instability_radps, p.gyro_bias_walk_radps2_rthz,
             p.gyro_white_radps_rthz),
            (p.accel_bias_mps2, p.accel_bias_instability_mps2, p.accel_bias_walk_mps3_rthz,
             p.accel_white_mps2_rthz)):
        err = rng.standard_normal((n, 3))
        err *= white * math.sqrt(p.gx3_rate_hz)
        err += np.asarray(bias)
        err += _gauss_markov(rng, n, instability / GM_ALLAN_PEAK, p.bias_instability_tau_s, dt)
        err += _random_walk(rng, n, walk, dt)
        out.append(err)
    return out[0], out[1]
