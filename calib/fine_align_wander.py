"""Covariance of fine alignment from the GX3 bias wander (bias instability, rate random walk).

The rate model (:mod:`calib.fine_align_model`) holds the gyro bias constant over the window.
The GX3 bias is not constant: besides the white noise (angle random walk, measured from the
residuals) it wanders with a bias instability ``B`` and a rate random walk ``K``
(report eq. 3.22–3.29, ``[microstrain.noise]``). The wander is slow, so the Newey–West term of
the sandwich (a few seconds of lags) does not see it; at the periods of a dive's turns
(minutes) it has more power than the white noise and leaks into the rotation (a bias wander on
μ y correlated with the yaw rate of the turns looks like a rotation about body X). Its share of
the covariance is computed here from the configured densities, not from the residuals.

Noise model (IEEE 952 conventions, two-sided power spectral densities of the rate):

* rate random walk, ``db = K dW``: ``S(f) = K²/(2πf)²``, Allan variance ``K² τ/3``;
* bias instability ``B`` (the Allan floor, as :mod:`fusion.model.noise` reads the configured value):
  with its configured correlation time ``τ_c`` (``gyro_bias_instability_tau_s``, the one the fusion
  filter's Gauss–Markov states use, DESIGN.md §5), a first-order Gauss–Markov process of Allan peak
  ``B``: σ = B/:data:`GM_ALLAN_PEAK`, ``S(f) = 2σ²τ_c/(1 + (2πfτ_c)²)``. Without one (``τ_c = 0``), the
  flicker noise ``S(f) = h/|f|`` whose Allan deviation is flat at ``B``, ``h = B²/(4 ln 2)``: a bound on
  every such process, whatever its ``τ_c`` — at every frequency at most 1.16 × this flicker's power
  (equality near ``1/(2πτ_c)``), and much less away from its corner. The bound costs: on the truth
  simulator's dives (τ_c = 100 s) it counted about three times the wander's real share of the mount's
  variance on 10 minutes (RMS z 0.65–0.8 for roll and pitch, bench/RESULTS.md, flexing dives); with the
  configured τ_c the wander's share is the process's own. A τ_c ten times shorter or longer than configured
  (the simulator's at 10 s or 1000 s, 100 s configured) left the 10-minute rotation RMS z within 0.74–1.17
  (resonant and broadband poles, 20 dives each).

Neither process is stationary, but both have a stationary *variogram*
``γ(Δ) = E[(b(t + Δ) − b(t))²] = ∫ S(f) 2(1 − cos 2πfΔ) df``:

    γ_K(Δ) = K² |Δ|,   γ_GM(Δ) = 2σ² (1 − e^{−|Δ|/τ_c}),   γ_B(Δ) = 4h ln|Δ| + const = (B²/ln 2) ln|Δ| + const,

and every error of interest is a zero-sum combination ``e = Σ_k v_k δb_k`` of the bias wander
over the intervals (the estimated constant bias absorbs its mean; the bias is reported as the
mean over the window, so its error is the estimate minus that mean), for which

    Cov(e) = −½ Σ_k Σ_l v_k v_lᵀ γ(t_k − t_l)

— the constant of ``γ_B`` drops out. ``γ_B`` is cut off below the block width ``w``
(``ln(1 + |Δ|/w)``): the faster part of the flicker is far below the white noise and already in
the residuals. The window is cut into at most ``max_blocks`` equal blocks in time (no shorter
than an interval), inside which the wander is taken as constant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calib.errors import CalibrationError

__all__ = ["GM_ALLAN_PEAK", "BiasWander", "wander_covariance"]

GM_ALLAN_PEAK = 0.6174
"""Peak Allan deviation of a first-order Gauss–Markov process, in units of its σ (at τ ≈ 1.89 τ_c)."""


@dataclass(frozen=True)
class BiasWander:
    """GX3 gyro bias wander per μ axis: bias instability ``B`` (rad/s, Allan floor), rate random
    walk ``K`` (rad/s²/√Hz), the instability's correlation time ``τ_c`` (s; 0: unknown, the flicker
    bound — module notes)."""

    instability_radps: float
    walk_radps2_rthz: float
    instability_tau_s: float = 0.0

    def __post_init__(self):
        for name in ("instability_radps", "walk_radps2_rthz", "instability_tau_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0.0:
                raise CalibrationError(f"gyro noise {name} must be a finite number ≥ 0, got {value!r}")

    @classmethod
    def from_noise(cls, noise) -> BiasWander:
        """From the configured densities (``calib.config.MicrostrainNoise`` or any object with
        ``gyro_bias_instability_radps`` and ``gyro_bias_walk_radps2_rthz``; its
        ``gyro_bias_instability_tau_s`` if it has one, else the flicker bound)."""
        try:
            return cls(noise.gyro_bias_instability_radps, noise.gyro_bias_walk_radps2_rthz,
                       getattr(noise, "gyro_bias_instability_tau_s", 0.0))
        except AttributeError as exc:
            raise CalibrationError(
                f"fine alignment noise= needs gyro_bias_instability_radps and gyro_bias_walk_radps2_rthz, "
                f"got {noise!r}") from exc

    def variogram(self, lag_s, cutoff_s: float) -> np.ndarray:
        """``γ(Δ)`` (rad/s)² of lags ``lag_s`` (any shape, s); flicker cut off below ``cutoff_s``."""
        lag = np.abs(np.asarray(lag_s, dtype=float))
        walk = self.walk_radps2_rthz**2 * lag
        if self.instability_tau_s > 0.0:
            sigma = self.instability_radps / GM_ALLAN_PEAK
            return walk + 2.0 * sigma**2 * -np.expm1(-lag / self.instability_tau_s)
        return walk + self.instability_radps**2 / math.log(2.0) * np.log1p(lag / cutoff_s)

    def power(self, f_hz) -> np.ndarray:
        """Two-sided power spectral density ((rad/s)²/Hz) at frequencies ``f_hz`` > 0 (module notes)."""
        f = np.asarray(f_hz, dtype=float)
        walk = self.walk_radps2_rthz**2 / (2.0 * np.pi * f) ** 2
        if self.instability_tau_s > 0.0:
            tau = self.instability_tau_s
            sigma = self.instability_radps / GM_ALLAN_PEAK
            return walk + 2.0 * sigma**2 * tau / (1.0 + (2.0 * np.pi * f * tau) ** 2)
        return walk + self.instability_radps**2 / (4.0 * np.log(2.0)) / f


def wander_covariance(influence: np.ndarray, t_s: np.ndarray, wander: BiasWander, *, mean_of=None,
                      window: tuple[float, float] | None = None, max_blocks: int = 1500) -> np.ndarray:
    """Covariance (P, P) of P errors ``e = Σ_k Σ_a v_k,a δb_a(t_k) − Σ_a m_a b̄_a`` under the wander (module notes).

    Parameters
    ----------
    influence : (K, 3, P) ``v_k,a``: the change of the P estimates per unit bias change on μ
        axis ``a`` over interval ``k``. t_s : (K,) s, interval mid times (increasing).
    mean_of : (3, P) ``m_a``, or None (zeros): the part of each error that is the time mean
        ``b̄_a`` of the bias over ``window`` (the bias is reported as that mean, so its error is
        the estimate minus it — stretches without data inside the window count). The errors
        must not see a constant bias: ``Σ_k v_k,a = m_a``.
    window : (t0, t1) s, default the span of ``t_s``.
    """
    v = np.asarray(influence, dtype=float)
    t = np.asarray(t_s, dtype=float)
    t0, t1 = (float(t[0]), float(t[-1])) if window is None else (float(window[0]), float(window[1]))
    step = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    n = int(min(max_blocks, max(1, np.ceil((t1 - t0) / max(step, 1e-9) - 1e-9))))
    width = max((t1 - t0) / n, 1e-9)
    block = np.clip(((t - t0) / width).astype(int), 0, n - 1)
    centre = t0 + width * (np.arange(n) + 0.5)
    gamma = wander.variogram(centre[:, None] - centre[None, :], width)
    P = v.shape[2]
    cov = np.zeros((P, P))
    for axis in range(3):
        V = np.stack([np.bincount(block, weights=v[:, axis, j], minlength=n) for j in range(P)], axis=1)
        if mean_of is not None:
            V -= np.outer(np.full(n, 1.0 / n), np.asarray(mean_of, dtype=float)[axis])
        cov -= 0.5 * V.T @ gamma @ V
    return 0.5 * (cov + cov.T)
