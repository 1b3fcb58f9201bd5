"""Rauch–Tung–Striebel smoother (DESIGN.md §5.8: offline, forward filter then backward smoother).

For a forward pass that stored posteriors ``x_f,k``, ``P_f,k`` and priors ``x_p,k``, ``P_p,k``
(``x_p,k+1 = Φ x_f,k + b_{k+1}``), the smoothed estimates run backward from the last sample:

    C_k = P_f,k Φᵀ P_p,k+1⁻¹
    x_s,k = x_f,k + C_k (x_s,k+1 − x_p,k+1)
    P_s,k = P_f,k + C_k (P_s,k+1 − P_p,k+1) C_kᵀ

:func:`rts_smoother` is the textbook time-varying form; :class:`SteadySmoother` the
steady-state one (constant ``C``; the backward pass is a :class:`LinearRecursion` and the
smoothed covariance the solution of a discrete Lyapunov equation).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_lyapunov

from fusion.filters.kalman import LinearRecursion, SteadyState

__all__ = ["SteadySmoother", "decay_grid", "grid_parts", "interpolate_rows", "rts_smoother", "rts_step"]


def rts_step(x_f: np.ndarray, P_f: np.ndarray, x_p_next: np.ndarray, P_p_next: np.ndarray,
             x_s_next: np.ndarray, P_s_next: np.ndarray, Phi: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """One backward step (module docstring): smoothed ``x_s,k`` (n,), ``P_s,k`` (n, n)."""
    C = np.linalg.solve(P_p_next, Phi @ P_f).T
    P = P_f + C @ (P_s_next - P_p_next) @ C.T
    return x_f + C @ (x_s_next - x_p_next), 0.5 * (P + P.T)


def rts_smoother(x_f: np.ndarray, P_f: np.ndarray, x_p: np.ndarray, P_p: np.ndarray, Phi: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed states (N, n) and covariances (N, n, n) from a forward pass's posteriors
    ``x_f`` (N, n), ``P_f`` (N, n, n) and priors ``x_p``, ``P_p`` (same shapes; row 0 unused)."""
    x_s, P_s = x_f.copy(), P_f.copy()
    for k in range(len(x_f) - 2, -1, -1):
        x_s[k], P_s[k] = rts_step(x_f[k], P_f[k], x_p[k + 1], P_p[k + 1], x_s[k + 1], P_s[k + 1], Phi)
    return x_s, P_s


class SteadySmoother:
    """Backward pass with the steady-state gain ``C = P_post Φᵀ P_pred⁻¹`` of ``steady`` (module docstring)."""

    def __init__(self, steady: SteadyState, Phi: np.ndarray):
        self.steady = steady
        self.C = np.linalg.solve(steady.P_pred, Phi @ steady.P_post).T
        rhs = steady.P_post - self.C @ steady.P_pred @ self.C.T
        P = solve_discrete_lyapunov(self.C, 0.5 * (rhs + rhs.T))
        self.P_smooth = 0.5 * (P + P.T)
        self.recursion = LinearRecursion(self.C)

    def backward(self, x_f: np.ndarray, x_p_next: np.ndarray, x_s_end: np.ndarray) -> np.ndarray:
        """Smoothed states (L, n) of a block with posteriors ``x_f`` (L, n) and next priors
        ``x_p_next[k] = x_p,k+1`` (L, n), given the smoothed state ``x_s_end`` (n,) just after it."""
        d = x_f - x_p_next @ self.C.T
        return self.recursion.run(d[::-1], x_s_end)[::-1]

    def deviation_grid(self, P_next: np.ndarray, L: int) -> tuple[np.ndarray, np.ndarray]:
        """Smoothed covariance above ``P_smooth`` of the ``L`` samples before one whose smoothed
        covariance is ``P_next`` (row 0 is the sample just before it): ``C^{j+1} D C^{j+1}ᵀ`` with
        ``D = P_next − P_smooth`` (the exact steady-state backward recursion), on :func:`decay_grid`."""
        return decay_grid(self.C, self.C @ (P_next - self.P_smooth) @ self.C.T, L, self.P_smooth)


def decay_grid(A: np.ndarray, E0: np.ndarray, L: int, reference: np.ndarray, fine: int = 8, coarse: int = 256,
               tol: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """``E_j = A^j E0 A^jᵀ`` (J, n, n) on the rows ``j`` (J,) = 0, 8, 16 … 256, 512 … and L − 1.

    Fine steps first (fast modes decay there), coarse later (what is left decays slowly); once
    every diagonal element is below ``tol`` times that of ``reference`` the rest is zero.
    """
    rows = np.unique(np.concatenate([np.arange(0, min(coarse, L), fine), np.arange(coarse, L, coarse), [L - 1]]))
    limit = tol * np.abs(np.diag(reference))
    mats = np.zeros((len(rows),) + E0.shape)
    mats[0] = E = E0
    powers: dict[int, np.ndarray] = {}
    for g in range(1, len(rows)):
        step = int(rows[g] - rows[g - 1])
        if step not in powers:
            powers[step] = np.linalg.matrix_power(A, step)
        B = powers[step]
        E = B @ E @ B.T
        if np.all(np.abs(np.diag(E)) < limit):
            break
        mats[g] = E
    return rows, mats


def interpolate_rows(rows: np.ndarray, values: np.ndarray, L: int) -> np.ndarray:
    """Piecewise-linear interpolation of ``values`` (J, k) given at ``rows`` (J,) to rows 0 … L−1 (L, k)."""
    k = np.arange(L)
    hi = np.clip(np.searchsorted(rows, k, side="right"), 1, len(rows) - 1)
    lo = hi - 1
    span = np.maximum(rows[hi] - rows[lo], 1)
    frac = ((k - rows[lo]) / span)[:, None]
    return values[lo] * (1.0 - frac) + values[hi] * frac


def grid_parts(rows: np.ndarray, mats: np.ndarray, L: int, dv: slice) -> tuple[np.ndarray, np.ndarray]:
    """The Δv block (L, 3, 3) and the diagonal (L, n) of matrices given on a grid, interpolated."""
    parts = np.concatenate([mats[:, dv, dv].reshape(len(rows), -1), np.diagonal(mats, axis1=1, axis2=2)], axis=1)
    values = interpolate_rows(rows, parts, L)
    return values[:, :9].reshape(L, 3, 3), values[:, 9:]
