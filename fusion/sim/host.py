"""Host arrival times: when each sample reaches the host's (monotonic) clock.

Host clock = true time. A sample sent at ``t_send`` arrives at
``t_send + base + U(0, jitter)``; the host stalls now and then (a Poisson process of rate
``host_stall_rate_hz``, each stall ``host_stall_s`` long, shared by every stream), and a sample
that would arrive during a stall arrives at its end, in one burst with the others held. Per
stream the arrival times are then made non-decreasing (a later sample cannot overtake an
earlier one in the same byte stream), so ``t_host − t_send ≥ base ≥ 0`` always.
"""

from __future__ import annotations

import numpy as np

from fusion.sim.params import SimParams

__all__ = ["HostLatency"]


class HostLatency:
    """The host-side latency model shared by the streams of one simulation."""

    def __init__(self, p: SimParams, rng: np.random.Generator):
        self.rng = rng
        self.base, self.jitter, self.stall = p.host_base_latency_s, p.host_jitter_s, p.host_stall_s
        horizon = p.duration_s + 2.0
        count = rng.poisson(p.host_stall_rate_hz * horizon) if p.host_stall_s > 0.0 else 0
        self.stall_starts = np.sort(rng.uniform(0.0, horizon, count))

    def arrivals(self, t_send: np.ndarray) -> np.ndarray:
        """Host arrival times (N,) s of samples sent at ``t_send`` (N,) s (non-decreasing)."""
        t_send = np.asarray(t_send, dtype=float)
        jitter = self.rng.uniform(0.0, self.jitter, t_send.shape)
        arrive = t_send + self.base + jitter
        while self.stall_starts.size:  # repeats only where stalls overlap
            j = np.searchsorted(self.stall_starts, arrive, side="right") - 1
            end = self.stall_starts[np.maximum(j, 0)] + self.stall
            stalled = (j >= 0) & (arrive < end)
            if not stalled.any():
                break
            arrive = np.where(stalled, end, arrive)
        return np.maximum.accumulate(arrive)
