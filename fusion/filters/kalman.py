"""Kalman filter algebra shared by the models: predict, Joseph update, NIS, steady state, fast recursion.

Model (report eq. 3.19–3.20): ``x_k = Φ x_{k−1} + b_k + w_k``, ``y_k = H x_k + v_k``, with
``E[w wᵀ] = Q``, ``E[v vᵀ] = R`` and ``b_k`` a known input increment. Shapes: ``x`` (n,),
``P`` (n, n), ``y`` (m,), ``H`` (m, n), ``R`` (m, m).

:func:`steady_state` solves the discrete algebraic Riccati equation (scipy) for the
time-invariant case; with its constant gain the filter is the linear recursion
``x_k = A x_{k−1} + c_k`` (``A = (I − KH)Φ``), which :class:`LinearRecursion` runs over
whole arrays at C speed: in the eigenbasis of ``A`` every mode is a first-order recursion
(:func:`scipy.signal.lfilter`); when ``A``'s eigenvectors are ill-conditioned it falls back
to a log-depth doubling scan.

Start-up: :mod:`scipy.signal` — with the :mod:`scipy.stats` it imports, 0.7–1 s, most of what
``polecal fuse`` takes before it reads — is imported where it is first called, here and in the
other fusion modules, so that a command that has no use for it does not pay for it, and
:func:`fusion.offline.fuse_log.fuse_log` imports it while its log reader (a child process) decodes
the first window.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.linalg import solve_discrete_are

from fusion.errors import FusionError

__all__ = ["LinearRecursion", "SteadyState", "Update", "joseph_update", "nis", "predict", "steady_state",
           "update"]

EIGEN_CONDITION_LIMIT = 1e7
"""Largest condition number of A's eigenvector matrix for the eigenbasis path."""


def predict(x: np.ndarray, P: np.ndarray, Phi: np.ndarray, Q: np.ndarray,
            b: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Prediction ``x⁻ = Φ x + b``, ``P⁻ = Φ P Φᵀ + Q`` (report eq. 3.20)."""
    x_pred = Phi @ x if b is None else Phi @ x + b
    P_pred = Phi @ P @ Phi.T + Q
    return x_pred, 0.5 * (P_pred + P_pred.T)


class Update(NamedTuple):
    """Result of :func:`update`: posterior ``x`` (n,), ``P`` (n, n); innovation ``nu`` (m,), its
    covariance ``S`` (m, m), gain ``K`` (n, m), and ``nis = νᵀ S⁻¹ ν``."""

    x: np.ndarray
    P: np.ndarray
    nu: np.ndarray
    S: np.ndarray
    K: np.ndarray
    nis: float


def update(x_pred: np.ndarray, P_pred: np.ndarray, y: np.ndarray, H: np.ndarray, R: np.ndarray) -> Update:
    """Measurement update in Joseph form ``P = (I − KH) P⁻ (I − KH)ᵀ + K R Kᵀ`` (stays symmetric
    positive definite for any gain)."""
    x, P, nu, S, K = joseph_update(x_pred, P_pred, y, H, R)
    return Update(x, P, nu, S, K, float(nu @ np.linalg.solve(S, nu)))


def joseph_update(x_pred: np.ndarray, P_pred: np.ndarray, y: np.ndarray, H: np.ndarray, R: np.ndarray,
                  eye: np.ndarray | None = None, solve=np.linalg.solve
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`update` without the NIS: posterior ``x`` (n,), ``P`` (n, n), innovation ``nu`` (m,), its
    covariance ``S`` (m, m) and the gain ``K`` (n, m). ``eye``: the (n, n) identity, if the caller
    keeps one; ``solve(S, B)``: ``S⁻¹ B`` (LU with partial pivoting, as :func:`numpy.linalg.solve`)."""
    nu = y - H @ x_pred
    PHt = P_pred @ H.T
    S = H @ PHt + R
    S = 0.5 * (S + S.T)
    K = solve(S, PHt.T).T
    I_KH = (np.eye(len(x_pred)) if eye is None else eye) - K @ H
    P = I_KH @ P_pred @ I_KH.T + K @ R @ K.T
    return x_pred + K @ nu, 0.5 * (P + P.T), nu, S, K


def nis(nu: np.ndarray, S_inv: np.ndarray) -> np.ndarray:
    """Normalised innovation squared ``νᵀ S⁻¹ ν`` (N,) of innovations ``nu`` (N, m)."""
    return np.sum((nu @ S_inv) * nu, axis=1)


class SteadyState(NamedTuple):
    """Steady-state filter of a time-invariant model: prior and posterior covariances (n, n),
    gain ``K`` (n, m), innovation covariance ``S`` (m, m), closed-loop ``A = (I − KH)Φ`` (n, n)."""

    P_pred: np.ndarray
    P_post: np.ndarray
    K: np.ndarray
    S: np.ndarray
    A: np.ndarray


def steady_state(Phi: np.ndarray, Q: np.ndarray, H: np.ndarray, R: np.ndarray) -> SteadyState:
    """Solve ``P = Φ P Φᵀ − Φ P Hᵀ (H P Hᵀ + R)⁻¹ H P Φᵀ + Q`` (scipy's DARE, dual form) for the
    prior ``P``; raise :class:`FusionError` when there is no stabilising solution."""
    try:
        P = solve_discrete_are(Phi.T, H.T, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise FusionError(f"no steady-state Kalman filter for this model ({exc}); is every state "
                          "observable or stable?") from None
    P = 0.5 * (P + P.T)
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    I_KH = np.eye(len(P)) - K @ H
    P_post = I_KH @ P @ I_KH.T + K @ R @ K.T
    A = I_KH @ Phi
    if np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        raise FusionError("the steady-state Kalman filter is not stable (an unobservable, undamped state?)")
    return SteadyState(P, 0.5 * (P_post + P_post.T), K, 0.5 * (S + S.T), A)


class LinearRecursion:
    """``x_k = A x_{k−1} + c_k`` over arrays, for a constant stable ``A`` (n, n) (module docstring).

    In the eigenbasis ``A = V Λ V⁻¹`` each mode is ``z_k = λ z_{k−1} + (V⁻¹ c_k)``; a complex-conjugate
    pair needs only one of its modes (``x = Σ v z + 2 Re(v z)``), real modes run in real arithmetic.
    """

    def __init__(self, A: np.ndarray):
        self.A = np.asarray(A, dtype=float)
        lam, V = np.linalg.eig(self.A)
        self.eigen = bool(np.all(np.isfinite(lam))) and np.linalg.cond(V) < EIGEN_CONDITION_LIMIT
        if self.eigen:
            self.eigen = self._modes(lam, V)

    def _modes(self, lam: np.ndarray, V: np.ndarray) -> bool:
        n = len(lam)
        tol = 1e-12 * max(1.0, float(np.max(np.abs(lam))))
        real = np.abs(lam.imag) <= tol
        V = V.astype(complex)
        V[:, real] = V[:, real].real  # real eigenvalue of a real matrix: a real eigenvector
        keep, used = [], np.zeros(n, dtype=bool)
        for i in range(n):
            if used[i]:
                continue
            used[i] = True
            if real[i]:
                keep.append(i)
                continue
            match = [j for j in range(n) if not used[j] and abs(lam[j] - np.conj(lam[i])) <= 1e-9 * abs(lam[i])]
            if not match:
                return False
            j = max(match, key=lambda m: abs(np.vdot(V[:, m], np.conj(V[:, i]))))
            used[j] = True
            V[:, j] = np.conj(V[:, i])  # make the pair exactly conjugate
            keep.append(i)
        try:
            W = np.linalg.inv(V)
        except np.linalg.LinAlgError:
            return False
        if not np.allclose(V @ np.diag(lam) @ W, self.A, atol=1e-10 * max(1.0, np.abs(self.A).max())):
            return False
        keep = np.array(keep)
        real_keep = keep[real[keep]]
        pair_keep = keep[~real[keep]]
        self.lam_real = lam[real_keep].real
        self.lam_pair = lam[pair_keep]
        # Mode coordinates, n of them: the real modes, then the pairs' real parts, then their imaginary parts.
        self.W2 = np.vstack([W[real_keep].real, W[pair_keep].real, W[pair_keep].imag])                  # (n, n)
        self.V2 = np.hstack([V[:, real_keep].real, 2.0 * V[:, pair_keep].real, -2.0 * V[:, pair_keep].imag])  # (n, n)
        return True

    def run(self, c: np.ndarray, x0: np.ndarray, block: int = 16384) -> np.ndarray:
        """States (N, n) for increments ``c`` (N, n), starting from ``x0`` (n,) (the state before ``c[0]``).

        Works through ``block`` samples at a time, so that the modal arrays stay in cache."""
        if len(c) == 0:
            return np.empty((0, self.A.shape[0]))
        if not self.eigen:
            return self._doubling(c, x0)
        out = np.empty((len(c), self.A.shape[0]))
        z = self.W2 @ x0
        for lo in range(0, len(c), block):
            hi = min(lo + block, len(c))
            out[lo:hi], z = self._run_block(c[lo:hi], z)
        return out

    def _run_block(self, c: np.ndarray, z0: np.ndarray):
        from scipy.signal import lfilter  # at first use (module docstring: start-up)

        r, p = len(self.lam_real), len(self.lam_pair)
        g = self.W2 @ c.T  # (n, L) in mode coordinates (_modes); BLAS reads c transposed, no copy
        for i, lam in enumerate(self.lam_real):
            g[i] = lfilter([1.0], [1.0, -lam], g[i], zi=[lam * z0[i]])[0]
        for i, lam in enumerate(self.lam_pair):
            re, im = r + i, r + p + i
            zc = lfilter([1.0], [1.0, -lam], g[re] + 1j * g[im], zi=[lam * (z0[re] + 1j * z0[im])])[0]
            g[re], g[im] = zc.real, zc.imag
        return g.T @ self.V2.T, g[:, -1].copy()  # (L, n) C-ordered: a transposed copy costs more than the product

    def _doubling(self, c: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """Hillis–Steele scan: after pass j, row k holds Σ_{i=k−2^j+1..k} A^{k−i} c_i."""
        x = c.astype(float, copy=True)
        x[0] += self.A @ x0
        power = self.A.copy()
        shift = 1
        while shift < len(x):
            x[shift:] += x[:-shift] @ power.T
            power = power @ power
            shift *= 2
        return x
