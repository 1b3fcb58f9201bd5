"""Continuous → discrete time for linear models (report 3.1.4; DESIGN.md §5, Van Loan 1978).

For ``ẋ = F x + G w + u(t)`` with white ``w`` of spectral density ``Q_c`` (``E[w(t) w(s)ᵀ] =
Q_c δ(t − s)``), over a step ``Δt``:

    x_{k+1} = Φ x_k + ∫₀^Δt e^{F(Δt−τ)} u(t_k + τ) dτ + w_k,   E[w_k w_kᵀ] = Q_d

with ``Φ = e^{FΔt}`` and ``Q_d = ∫₀^Δt e^{Fs} G Q_c Gᵀ e^{Fᵀs} ds``. Van Loan's construction
gets both from one matrix exponential: ``A = [[−F, G Q_c Gᵀ], [0, Fᵀ]]·Δt``, ``B = expm(A)``,
``Φ = B₂₂ᵀ``, ``Q_d = Φ B₁₂``. :func:`input_integral` gives ``Γ = ∫₀^Δt e^{Fσ} dσ``, the
discrete input matrix for an input held at its step average.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from fusion.errors import FusionError

__all__ = ["input_integral", "van_loan"]


def _square(F, name: str = "F") -> np.ndarray:
    F = np.asarray(F, dtype=float)
    if F.ndim != 2 or F.shape[0] != F.shape[1] or not np.all(np.isfinite(F)):
        raise FusionError(f"{name} must be a finite square matrix, got shape {F.shape}")
    return F


def _step(dt) -> float:
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0.0:
        raise FusionError(f"time step must be a positive number of seconds, got {dt!r}")
    return dt


def van_loan(F, G, Qc, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition ``Φ`` (n, n) and process-noise covariance ``Q_d`` (n, n) over ``dt`` s.

    F : (n, n) 1/s. G : (n, p) noise input matrix. Qc : (p, p) spectral density of ``w``
    (unit² · s for a noise in unit). ``Q_d`` is returned exactly symmetric.
    """
    F = _square(F)
    n = F.shape[0]
    G = np.asarray(G, dtype=float)
    Qc = _square(Qc, "Qc")
    if G.shape != (n, Qc.shape[0]):
        raise FusionError(f"G must have shape ({n}, {Qc.shape[0]}), got {G.shape}")
    dt = _step(dt)
    A = np.zeros((2 * n, 2 * n))
    A[:n, :n] = -F
    A[:n, n:] = G @ Qc @ G.T
    A[n:, n:] = F.T
    B = expm(A * dt)
    Phi = B[n:, n:].T
    Qd = Phi @ B[:n, n:]
    return Phi, 0.5 * (Qd + Qd.T)


def input_integral(F, dt: float) -> np.ndarray:
    """``Γ = ∫₀^dt e^{Fσ} dσ`` (n, n), s: the effect on ``x_{k+1}`` of an input held constant over the step."""
    F = _square(F)
    n = F.shape[0]
    dt = _step(dt)
    A = np.zeros((2 * n, 2 * n))
    A[:n, :n] = F
    A[:n, n:] = np.eye(n)
    return expm(A * dt)[:n, n:]
