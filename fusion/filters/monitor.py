"""Innovation monitoring: NIS, adaptation of the noise scales, divergence detection (report 3.2.1).

For a consistent filter the innovations ``ν_k`` of the gyro measurement are white with
covariance ``S``; the monitor watches their m = 2 components across the pole (``ω × r`` has
none along it). Two statistics:

* ``nis_k = ν_kᵀ S⁻¹ ν_k`` (mean m). At the GX3 rate ``S`` is almost all measurement noise,
  so the mean NIS measures the measurement-noise scale: ``β ← β · mean(nis)/m``.
* the low-passed innovation ``ν̄_k = a ν̄_{k−1} + (1 − a) ν_k`` (time constant ``lowpass_s``,
  longer than the filter's), normalised by its white-noise covariance ``S (1 − a)/(1 + a)``:
  ``T_k = ν̄ᵀ [S (1−a)/(1+a)]⁻¹ ν̄`` (mean m when white). Its low-frequency power grows when
  the filter follows the process more sluggishly than it should: ``mean(T)/m`` is 1 at the
  right α, above 1 when α is too small, below when too large — for the full model at the
  reference noise roughly as ``α^{−1/3}`` (slower than the scalar theory's ``1/α``: the
  measurement noise still fills the low-pass band), so ``α ← α · (mean(T)/m)^κ`` with
  ``κ = alpha_gain`` (2: converges from α = 10 in a few periods without overshoot).

Unresolved motion (:class:`fusion.filters.model.InputQuadrature`): the period's mean jitter
variance per axis is added to the reported Δv covariance, and its axis mean — on a ×2 ladder
above ``jitter_floor_mps`` — to the gyro measurement noise (the gyro sees the motion at the
samples, the accelerometer integral does not).

Adaptation runs every ``adapt_period_s`` on exponentially weighted period means, moves α and β
on a geometric ladder (at most ``max_steps`` rungs at a time; up only when the estimate is more
than ``deadband`` rungs higher, down — toward the specified noise — when it is half a rung
lower), within bounds; it starts from the report's safety factors
(``α = 10``, ``R × 1.5``, eq. 3.30–3.31). Divergence: ``T`` above the χ²_m quantile of
``alarm_probability`` for ``alarm_hold_s`` without a break — a bias step, a model far off —
is reported so the filter can re-initialise its covariance; then ``holdoff_s`` passes before
the next alarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import chdtri

from fusion.errors import FusionError
from fusion.filters.kalman import nis as nis_of
from fusion.model.noise import ALPHA_START, R_SAFETY

__all__ = ["InnovationMonitor", "MonitorOptions", "Observation"]


@dataclass(frozen=True)
class MonitorOptions:
    """Settings of :class:`InnovationMonitor` (module docstring)."""

    adapt: bool = True
    alpha_start: float = ALPHA_START
    beta_start: float = R_SAFETY
    alpha_min: float = 1.0
    alpha_max: float = 1e5
    beta_min: float = 1.0
    beta_max: float = 16.0
    ladder_ratio: float = 2.0 ** 0.25
    adapt_period_s: float = 60.0
    adapt_weight: float = 0.5
    alpha_gain: float = 2.0
    deadband: float = 1.5
    max_steps: int = 8
    lowpass_s: float = 5.0
    alarm_probability: float = 1e-7
    alarm_hold_s: float = 2.0
    holdoff_s: float = 30.0
    jitter: bool = True
    jitter_floor_mps: float = 2e-4

    def __post_init__(self):
        positive = ("alpha_start", "beta_start", "alpha_min", "alpha_max", "beta_min", "beta_max",
                    "adapt_period_s", "lowpass_s", "alarm_hold_s", "alpha_gain")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise FusionError(f"monitor option {name} must be positive, got {value!r}")
        if not self.alpha_min <= self.alpha_start <= self.alpha_max:
            raise FusionError(f"monitor alpha_start {self.alpha_start} outside [{self.alpha_min}, {self.alpha_max}]")
        if not self.beta_min <= self.beta_start <= self.beta_max:
            raise FusionError(f"monitor beta_start {self.beta_start} outside [{self.beta_min}, {self.beta_max}]")
        if not self.ladder_ratio > 1.0 or not 0.0 < self.alarm_probability < 1.0 or not 0.0 < self.adapt_weight <= 1.0:
            raise FusionError("monitor ladder_ratio must be > 1, alarm_probability and adapt_weight in (0, 1]")

    def rung(self, value: float, low: float) -> int:
        """Ladder index of ``value`` above ``low``."""
        return int(round(math.log(value / low) / math.log(self.ladder_ratio)))


@dataclass(frozen=True)
class Observation:
    """What :meth:`InnovationMonitor.observe` saw: ``nis`` (L,), ``T`` (L,), and the index of a
    divergence alarm within the block (None if none)."""

    nis: np.ndarray
    T: np.ndarray
    alarm: int | None


class InnovationMonitor:
    """Statistics and decisions over a stream of innovations of ``m`` components every ``dt`` s."""

    def __init__(self, options: MonitorOptions, m: int, dt: float):
        self.options, self.m, self.dt = options, m, dt
        self.a = math.exp(-dt / options.lowpass_s)
        self.c = (1.0 - self.a) / (1.0 + self.a)
        self.threshold = float(chdtri(m, options.alarm_probability))  # χ²_m's upper quantile
        self.hold = max(1, int(round(options.alarm_hold_s / dt)))
        self.holdoff_n = int(round(options.holdoff_s / dt))
        self.ia_max = options.rung(options.alpha_max, options.alpha_min)
        self.ib_max = options.rung(options.beta_max, options.beta_min)
        self.ia = min(options.rung(options.alpha_start, options.alpha_min), self.ia_max)
        self.ib = min(options.rung(options.beta_start, options.beta_min), self.ib_max)
        self.lp = np.zeros(m)
        self.above = 0
        self.holdoff = 0
        self.ij = 0
        self.jitter_var = np.zeros(3)
        self.jit_sum = np.zeros(3)
        self.jit_count = 0
        self._clear()

    def _clear(self) -> None:
        self.sum_nis = self.sum_T = 0.0
        self.count = 0
        self.ew_nis = self.ew_T = None

    @property
    def alpha(self) -> float:
        """Current process-noise scale α."""
        return self.options.alpha_min * self.options.ladder_ratio ** self.ia

    @property
    def beta(self) -> float:
        """Current measurement-noise scale β."""
        return self.options.beta_min * self.options.ladder_ratio ** self.ib

    @property
    def jitter_level(self) -> float:
        """Jitter variance (m²/s²) added to the gyro measurement noise: its rung on the ×2 ladder, or 0."""
        return 0.0 if self.ij == 0 else self.options.jitter_floor_mps**2 * 2.0 ** (self.ij - 1)

    def observe_jitter(self, eps2: np.ndarray) -> None:
        """Take unresolved-motion estimates ``ε̂²`` (L, 3) (NaN rows are skipped)."""
        ok = ~np.isnan(eps2[:, 0])
        if np.any(ok):
            self.jit_sum += eps2[ok].sum(axis=0)
            self.jit_count += int(np.count_nonzero(ok))

    def _end_jitter(self) -> bool:
        if not self.options.jitter or self.jit_count == 0:
            return False
        self.jitter_var = self.jit_sum / self.jit_count
        self.jit_sum, self.jit_count = np.zeros(3), 0
        floor2 = self.options.jitter_floor_mps**2
        mean = float(np.mean(self.jitter_var))
        ij = 0 if mean < floor2 else 1 + int(round(math.log2(mean / floor2)))
        changed, self.ij = ij != self.ij, ij
        return changed

    def observe(self, nu: np.ndarray, S_inv: np.ndarray, *, use: bool = True) -> Observation:
        """Take innovations ``nu`` (L, m) with inverse covariances ``S_inv`` (m, m) or (L, m, m).

        ``use``: count them toward the adaptation (False while the filter is still converging).
        Statistics after an alarm are not accumulated; the caller re-initialises and calls
        :meth:`diverged`.
        """
        if S_inv.ndim == 2:
            nis = nis_of(nu, S_inv)
        else:
            nis = np.einsum("ij,ijk,ik->i", nu, S_inv, nu)
        from scipy.signal import lfilter  # at first use (fusion.filters.kalman: start-up)

        lp, _ = lfilter([1.0 - self.a], [1.0, -self.a], nu, axis=0, zi=(self.a * self.lp)[None, :])
        T = (nis_of(lp, S_inv) if S_inv.ndim == 2 else np.einsum("ij,ijk,ik->i", lp, S_inv, lp)) / self.c
        alarm = self._alarm(T)
        stop = len(nu) if alarm is None else alarm + 1
        if use and self.options.adapt:
            self.sum_nis += float(np.sum(nis[:stop]))
            self.sum_T += float(np.sum(T[:stop]))
            self.count += stop
        self.lp = lp[stop - 1] if stop else self.lp
        return Observation(nis, T, alarm)

    def _alarm(self, T: np.ndarray) -> int | None:
        high = T > self.threshold
        n = len(T)
        start = min(self.holdoff, n)
        self.holdoff -= start
        high[:start] = False
        if not np.any(high):
            self.above = 0 if n > start else self.above
            return None
        # Length of the run of consecutive "high" samples ending at each index (carrying the run).
        idx = np.arange(n)
        last_low = np.maximum.accumulate(np.where(high, -1, idx))
        run = idx - last_low
        run = np.where(last_low < 0, run + self.above, run)
        hits = np.flatnonzero(high & (run >= self.hold))
        if len(hits):
            self.above = 0
            return int(hits[0])
        self.above = int(run[-1]) if high[-1] else 0
        return None

    def diverged(self) -> None:
        """After the filter re-initialised its covariance: restart the statistics, hold off alarms."""
        self.lp = np.zeros(self.m)
        self.above = 0
        self.holdoff = self.holdoff_n
        self._clear()

    def end_period(self) -> bool:
        """Adapt α, β and the jitter level from the statistics of the period just ended; True if
        any of them changed."""
        opt = self.options
        jitter_changed = self._end_jitter()
        if not opt.adapt or self.count < max(10, int(0.2 * opt.adapt_period_s / self.dt)):
            self.sum_nis = self.sum_T = 0.0
            self.count = 0
            return jitter_changed
        mean_nis, mean_T = self.sum_nis / self.count / self.m, self.sum_T / self.count / self.m
        w = opt.adapt_weight
        self.ew_nis = mean_nis if self.ew_nis is None else (1.0 - w) * self.ew_nis + w * mean_nis
        self.ew_T = mean_T if self.ew_T is None else (1.0 - w) * self.ew_T + w * mean_T
        self.sum_nis = self.sum_T = 0.0
        self.count = 0
        log_r = math.log(opt.ladder_ratio)
        changed = False
        for name, ratio, top, gain in (("ib", self.ew_nis, self.ib_max, 1.0),
                                       ("ia", self.ew_T, self.ia_max, opt.alpha_gain)):
            steps = gain * math.log(max(ratio, 1e-12)) / log_r
            # Toward the specified noise (rung 0) on any evidence, away from it only on clear evidence.
            if steps > opt.deadband or steps <= -0.5:
                step = int(np.clip(round(steps), -opt.max_steps, opt.max_steps))
                new = int(np.clip(getattr(self, name) + step, 0, top))
                if new != getattr(self, name):
                    setattr(self, name, new)
                    changed = True
        if changed:
            self.ew_nis = self.ew_T = None
        return changed or jitter_changed
