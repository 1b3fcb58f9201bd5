"""Covariance of fine alignment from the pole's slow tilt seen through the vehicle's turns (DESIGN.md §5.9).

The pole's tilt ``φ(t)`` (b) enters the GX3 rates twice (:mod:`calib.fine_align_spectrum`): as its rate
``R_bμ φ̇``, which telescopes over the intervals and which the spectral whitening weights, and as a
rotation of the sensor, ``R_bμ Exp(φ) ω_b``, i.e. a mount that wanders with the tilt:

    ν_k = R_bμ (φ_k × ω_b,k) = −[w_k×] φ_k^μ,        w_k = R_bμ ω_b,k,  φ^μ = R_bμ φ   (μ).

``ν`` is the rotation regressor times the tilt: the estimate of the mount takes up the tilt's mean over
the stretches whose rates tell it (the turns), which no weighting can avoid — a tilt held through a
turn *is* a different mount for that turn. Its low-frequency part therefore stays in the estimate and
averages down only as turns accumulate; the Newey–West term of the sandwich (seconds of lags) misses
it, because the whitening leaves this product noise slow. On a broadly damped pole (ζ = 0.5, 0.3° RMS)
it is as large as the GX3 white noise's share of the mount's 1σ; on a lightly damped one it is about
ten times smaller in variance (``S_φ(0) ∝ ζ σ_φ²/f_n``).

Model. ``φ`` is a stationary process whose correlation time (the pole's, ≲ 1/(ζ 2π f_n)) is short against
the influence rows, which vary with the vehicle's motion; so for the errors of interest,
``e = Σ_k M_k φ_k``, ``M_k = −V_kᵀ [w_k×]`` (``V_k`` the estimate's influence per raw residual of
interval k),

    Cov(e) ≈ Σ_k M_k S_φ(0) M_kᵀ,

with ``S_φ(0) = Σ_j Cov(φ_k, φ_k+j)`` (rad² per interval), the tilt's power below the pole's modes —
measured, from the rise of the residual's low-frequency spectrum
(:func:`calib.fine_align_spectrum.tilt_power_from_rise`), not assumed.
"""

from __future__ import annotations

import numpy as np

from calib import frames

__all__ = ["tilt_covariance"]


def tilt_covariance(influence: np.ndarray, rates_mu: np.ndarray, tilt_power: np.ndarray) -> np.ndarray:
    """Covariance (P, P) of P estimates under the pole's slow tilt (module notes).

    influence : (K, 3, P) ``V_k``: the change of the P estimates per unit raw residual on interval k, μ axis a.
    rates_mu : (K, 3) rad/s, ``w_k = R_bμ ω_b,k``: the vehicle's rates in μ axes.
    tilt_power : (3, 3) rad² per interval, μ, ``S_φ(0)``.
    """
    V = np.asarray(influence, dtype=float)
    M = -np.einsum("kap,kaj->kpj", V, frames.skew(rates_mu))  # M_k = −V_kᵀ [w_k×]
    cov = np.tensordot(M @ np.asarray(tilt_power, dtype=float), M, axes=([0, 2], [0, 2]))
    return 0.5 * (cov + cov.T)
