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
* bias instability: a flicker noise ``S(f) = h/|f|`` whose Allan deviation is flat at ``B``
  (the Allan floor, as :mod:`fusion.model.noise` reads the configured value), ``h = B²/(4 ln 2)``.
  No correlation time is configured, and none is needed: a first-order Gauss–Markov process
  of Allan peak ``B`` (σ = B/0.6174), whatever its correlation time ``τ_c``, has at every
  frequency at most 1.16 × this flicker's power (equality near ``1/(2πτ_c)``), and much less
  away from its corner.

Neither process is stationary, but both have a stationary *variogram*
``γ(Δ) = E[(b(t + Δ) − b(t))²] = ∫ S(f) 2(1 − cos 2πfΔ) df``:

    γ_K(Δ) = K² |Δ|,        γ_B(Δ) = 4h ln|Δ| + const = (B²/ln 2) ln|Δ| + const,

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

__all__ = ["BiasWander", "wander_covariance"]


@dataclass(frozen=True)
class BiasWander:
    """GX3 gyro bias wander per μ axis: bias instability ``B`` (rad/s, Allan floor), rate random
    walk ``K`` (rad/s²/√Hz)."""

    instability_radps: float
    walk_radps2_rthz: float

    def __post_init__(self):
        for name in ("instability_radps", "walk_radps2_rthz"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0.0:
                raise CalibrationError(f"gyro noise {name} must be a finite number ≥ 0, got {value!r}")

    @classmethod
    def from_noise(cls, noise) -> BiasWander:
        """From the configured densities (``calib.config.MicrostrainNoise`` or any object with
        ``gyro_bias_instability_radps`` and ``gyro_bias_walk_radps2_rthz``)."""
        try:
            return cls(noise.gyro_bias_instability_radps, noise.gyro_bias_walk_radps2_rthz)
        except AttributeError as exc:
            raise CalibrationError(
                f"fine alignment noise= needs gyro_bias_instability_radps and gyro_bias_walk_radps2_rthz, "
                f"got {noise!r}") from exc

    def variogram(self, lag_s, cutoff_s: float) -> np.ndarray:
        """``γ(Δ)`` (rad/s)² of lags ``lag_s`` (any shape, s); flicker cut off below ``cutoff_s``."""
        lag = np.abs(np.asarray(lag_s, dtype=float))
        return (self.walk_radps2_rthz**2 * lag
                + self.instability_radps**2 / math.log(2.0) * np.log1p(lag / cutoff_s))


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
