"""Body rates from attitude, and rate integrals over intervals (DESIGN.md §5.3, report eq. 1.5).

Fine alignment compares like with like: the PHINS gives attitude at 5–20 Hz, the GX3 gives
rates at 25–100 Hz. Both are turned into the *mean body rate over the same interval*
``[t_{k-1}, t_k]`` of the PHINS attitude stream ("delta-angle matching"):

* PHINS side, :func:`rates_from_attitude`: the rotation increment
  ``ΔR_k = R_bwᵀ(t_{k-1}) R_bw(t_k)`` and ``ω_b = Log(ΔR_k)/Δt`` stamped at the midpoint,
  optionally minus the second-order coning term so that it is the interval mean
  ``∫ω_b dt / Δt`` rather than the constant rate that takes attitude k-1 to k;
* GX3 side, :class:`RateIntegral` / :func:`integrate_rates_over_intervals`: the exact
  integral of the piecewise-linear interpolant of the samples between arbitrary edges.

Attitudes are ``q_b_to_w`` (body FSD → NED, scalar first, DESIGN.md §3): ``R_bw`` maps body
coordinates to world ones, so ``d/dt R_bw = R_bw [ω_b×]`` with ``ω_b`` the body rate relative
to ``w`` in body coordinates.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from calib.errors import CalibrationError

__all__ = [
    "EARTH_RATE_RADPS",
    "GRAVITY_MPS2",
    "RateIntegral",
    "attitude_increments",
    "earth_rate_body",
    "gravity_body",
    "integrate_rates_over_intervals",
    "interval_means_from_rates",
    "mid_attitudes",
    "rates_from_attitude",
    "rates_from_attitude_first_order",
    "smoothed_rate_derivative",
]

EARTH_RATE_RADPS = 7.292115e-5
"""Earth rotation rate Ω (rad/s, WGS-84)."""

GRAVITY_MPS2 = 9.80665
"""Standard gravity (m/s²), the GX3's g."""


def _times(t_s, name: str, min_len: int = 2) -> np.ndarray:
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or t.size < min_len:
        raise CalibrationError(f"{name} must be a 1-D array of at least {min_len} times, got shape {t.shape}")
    if not np.isfinite(t).all():
        bad = int(np.flatnonzero(~np.isfinite(t))[0])
        raise CalibrationError(f"{name}[{bad}] is not finite ({t[bad]})")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        bad = int(np.flatnonzero(steps <= 0.0)[0])
        raise CalibrationError(
            f"{name} must increase strictly: {name}[{bad + 1}] = {t[bad + 1]!r} follows {t[bad]!r}"
        )
    return t


def _vectors(values, name: str, n: int, width: int) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    if v.shape != (n, width):
        raise CalibrationError(f"{name} must have shape ({n}, {width}), got {v.shape}")
    if not np.isfinite(v).all():
        bad = int(np.flatnonzero(~np.isfinite(v).all(axis=1))[0])
        raise CalibrationError(f"{name}[{bad}] is not finite ({v[bad].tolist()})")
    return v


def _attitudes(t_s, q_b_to_w) -> tuple[np.ndarray, np.ndarray]:
    t = _times(t_s, "attitude times")
    q = _vectors(q_b_to_w, "q_b_to_w", t.size, 4)
    norms = np.linalg.norm(q, axis=1)
    if np.any(norms < 0.5) or np.any(norms > 1.5):
        bad = int(np.flatnonzero((norms < 0.5) | (norms > 1.5))[0])
        raise CalibrationError(f"q_b_to_w[{bad}] = {q[bad].tolist()} is not a unit quaternion")
    return t, q / norms[:, None]


def _quat_product(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` (N, 4), scalar first (``R(p ⊗ q) = R(p) R(q)``)."""
    pw, px, py, pz = p.T
    qw, qx, qy, qz = q.T
    return np.stack([pw * qw - px * qx - py * qy - pz * qz,
                     pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw], axis=1)


def _quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (N, 3), norm ≤ π, of unit quaternions (N, 4) of either sign."""
    q = np.where(q[:, :1] < 0.0, -q, q)
    n = np.linalg.norm(q[:, 1:], axis=1)
    angle = 2.0 * np.arctan2(n, q[:, 0])
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(n > 1e-12, angle / n, 2.0 / q[:, 0])
    return q[:, 1:] * scale[:, None]


def _quat_exp(v: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) of rotation vectors (N, 3)."""
    half = 0.5 * np.linalg.norm(v, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(half > 1e-12, np.sin(half) / (2.0 * half), 0.5)
    return np.concatenate([np.cos(half)[:, None], v * scale[:, None]], axis=1)


def attitude_increments(q_b_to_w) -> np.ndarray:
    """Rotation vectors ``φ_k = Log(R_bw,k-1ᵀ R_bw,k)`` (N-1, 3) rad, body frame of step k-1.

    ``q_b_to_w`` : (N, 4) scalar first, either sign, normalised here.
    """
    q = np.asarray(q_b_to_w, dtype=float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return _quat_log(_quat_product(q[:-1] * np.array([1.0, -1.0, -1.0, -1.0]), q[1:]))


def mid_attitudes(q_b_to_w) -> np.ndarray:
    """Attitudes halfway along each step, ``q_k-1 ⊗ Exp(φ_k / 2)`` (N-1, 4) scalar first."""
    q = np.asarray(q_b_to_w, dtype=float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return _quat_product(q[:-1], _quat_exp(0.5 * attitude_increments(q)))


def rates_from_attitude(t_s, q_b_to_w, *, interval_mean: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Body rates from consecutive attitudes with the rotation log map (DESIGN.md §5.3).

    ``ΔR_k = R_bw,k-1ᵀ R_bw,k = Exp(φ_k)`` and ``ω_k = φ_k / Δt_k``, stamped at the midpoint
    ``(t_{k-1} + t_k)/2``. This is exact for a constant body rate. With ``interval_mean``
    (default) the second-order coning term is removed,
    ``ω̄_k = ω_k − (ω_k × α_k) Δt_k² / 12`` with ``α`` the rate derivative (central
    differences of ``ω`` over the midpoints), so that ``ω̄_k`` is the interval mean
    ``∫ω_b dt / Δt_k`` that a gyro integrated over the same interval measures.

    Parameters
    ----------
    t_s : (N,) s, strictly increasing attitude validity times.
    q_b_to_w : (N, 4) attitude body → NED, scalar first (either sign).
    interval_mean : remove the coning term (True) or return ``Log(ΔR)/Δt`` (False).

    Returns
    -------
    t_mid : (N-1,) s, interval midpoints.
    omega_b : (N-1, 3) rad/s, body frame b, rate of b relative to w.
    """
    t, q = _attitudes(t_s, q_b_to_w)
    dt = np.diff(t)
    omega = attitude_increments(q) / dt[:, None]
    t_mid = 0.5 * (t[1:] + t[:-1])
    if interval_mean and omega.shape[0] >= 2:
        alpha = np.gradient(omega, t_mid, axis=0)
        omega = omega - np.cross(omega, alpha) * (dt**2 / 12.0)[:, None]
    return t_mid, omega


def rates_from_attitude_first_order(t_s, q_b_to_w) -> tuple[np.ndarray, np.ndarray]:
    """Report eq. 1.5: first-order rates ``S = (ΔR − I)/Δt``, ``ω ≈ [S₃₂, S₁₃, S₂₁]``, end-stamped.

    Kept for comparison with :func:`rates_from_attitude`: it is first order in the rotation
    increment and stamped at ``t_k``, half an interval late. ``ΔR = R_bw,k-1ᵀ R_bw,k`` is the
    sign-consistent reading of eq. 1.5 in DESIGN.md §3 conventions (the product as printed,
    ``R(q_w→b,k) R(q_b,k-1→w)``, is its transpose and would give ``−ω_b``).

    Returns
    -------
    t_end : (N-1,) s, the later time of each pair.
    omega_b : (N-1, 3) rad/s, b.
    """
    t, q = _attitudes(t_s, q_b_to_w)
    rot = Rotation.from_quat(q, scalar_first=True)
    dR = (rot[:-1].inv() * rot[1:]).as_matrix()
    S = (dR - np.eye(3)) / np.diff(t)[:, None, None]
    return t[1:], np.stack([S[:, 2, 1], S[:, 0, 2], S[:, 1, 0]], axis=1)


def interval_means_from_rates(t_s, omega) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interval means of point rate samples (trapezoid), for PHINS rates output directly.

    Parameters
    ----------
    t_s : (N,) s, strictly increasing. omega : (N, 3) rad/s, any frame.

    Returns
    -------
    t_start, t_end : (N-1,) s, interval edges. mean : (N-1, 3) rad/s, ``(ω_{k-1} + ω_k)/2``.
    """
    t = _times(t_s, "rate times")
    w = _vectors(omega, "rates", t.size, 3)
    return t[:-1], t[1:], 0.5 * (w[1:] + w[:-1])


def earth_rate_body(q_b_to_w, latitude_rad: float) -> np.ndarray:
    """Earth rotation in body coordinates, ``R_bwᵀ ω_ie,NED`` (DESIGN.md §5.7).

    ``ω_ie,NED = Ω [cos φ, 0, −sin φ]`` at latitude φ (rad, north positive).

    Parameters
    ----------
    q_b_to_w : (N, 4) attitude body → NED. latitude_rad : rad.

    Returns
    -------
    (N, 3) rad/s, b.
    """
    q = np.asarray(q_b_to_w, dtype=float).reshape(-1, 4)
    w_ie = EARTH_RATE_RADPS * np.array([np.cos(latitude_rad), 0.0, -np.sin(latitude_rad)])
    return Rotation.from_quat(q, scalar_first=True).inv().apply(w_ie)


def gravity_body(q_b_to_w) -> np.ndarray:
    """Specific force of gravity at rest in body coordinates, ``R_bwᵀ [0, 0, −g]`` (N, 3) m/s².

    ``q_b_to_w`` : (N, 4) attitude body → NED; level gives ``[0, 0, −g]`` (FSD, up is −z).
    """
    q = np.asarray(q_b_to_w, dtype=float).reshape(-1, 4)
    return Rotation.from_quat(q, scalar_first=True).inv().apply([0.0, 0.0, -GRAVITY_MPS2])


class RateIntegral:
    """Piecewise-linear rate ``ω(t)`` through samples and its exact running integral.

    ``F(t) = ∫_{t_0}^{t} ω dt`` is the trapezoid sum up to the sample before ``t`` plus the
    exact integral of the linear piece up to ``t``, so ``dF/dt = ω(t)`` everywhere and a mean
    ``(F(b) − F(a))/(b − a)`` is smooth in the edges: ``∂/∂b = (ω(b) − mean)/(b − a)``,
    ``∂/∂a = (mean − ω(a))/(b − a)``. Times outside the samples are clamped to the first or
    last piece (linear extrapolation); callers keep their edges inside :attr:`span`.

    Parameters
    ----------
    t_s : (M,) s, strictly increasing sample times. omega : (M, 3) rad/s, any frame.
    """

    def __init__(self, t_s, omega):
        t = _times(t_s, "gyro times")
        self.omega = _vectors(omega, "gyro rates", t.size, 3)
        self.origin = float(t[0])
        self.t = t - self.origin  # relative times keep full precision with Unix epochs
        half_dt = 0.5 * np.diff(self.t)
        self.cumulative = np.empty_like(self.omega)
        self.cumulative[0] = 0.0
        steps = self.omega[1:] + self.omega[:-1]
        steps *= half_dt[:, None]
        np.cumsum(steps, axis=0, out=self.cumulative[1:])

    @property
    def span(self) -> tuple[float, float]:
        """First and last sample time (s)."""
        return self.origin + float(self.t[0]), self.origin + float(self.t[-1])

    def _locate(self, t_s):
        """Piece index i, offset h (K, 1) into it, rate ω_i and slope (K, 3) for times (K,)."""
        x = np.asarray(t_s, dtype=float) - self.origin
        i = np.clip(np.searchsorted(self.t, x, side="right") - 1, 0, self.t.size - 2)
        t0 = self.t[i]
        w0 = self.omega[i]
        slope = (self.omega[i + 1] - w0) / (self.t[i + 1] - t0)[:, None]
        return i, (x - t0)[:, None], w0, slope

    def rate(self, t_s) -> np.ndarray:
        """Interpolated rate ``ω(t)`` (K, 3) at times ``t_s`` (K,)."""
        _, h, w0, slope = self._locate(t_s)
        return w0 + slope * h

    def integral(self, t_s) -> np.ndarray:
        """``F(t)`` (K, 3), rad, at times ``t_s`` (K,)."""
        i, h, w0, slope = self._locate(t_s)
        return self.cumulative[i] + (w0 + 0.5 * slope * h) * h

    def mean(self, t_start, t_end) -> np.ndarray:
        """Mean rate ``(F(t_end) − F(t_start)) / (t_end − t_start)`` (K, 3); edges (K,) s.

        Where an interval ends exactly where the next starts, ``F`` is looked up once.
        """
        t_start, t_end = np.asarray(t_start, dtype=float), np.asarray(t_end, dtype=float)
        F_start = self.integral(t_start)
        shared = np.zeros(t_start.size, dtype=bool)
        shared[:-1] = t_end[:-1] == t_start[1:]
        F_end = np.empty_like(F_start)
        F_end[shared] = F_start[1:][shared[:-1]]
        F_end[~shared] = self.integral(t_end[~shared])
        return (F_end - F_start) / (t_end - t_start)[:, None]


def integrate_rates_over_intervals(t_s, omega, t_edges) -> np.ndarray:
    """Mean rate over each interval ``[t_edges[k], t_edges[k+1]]`` (delta-angle matching).

    The exact integral of the piecewise-linear interpolant of the samples (trapezoid between
    samples, linear interpolation at the edges), vectorised with cumulative sums.

    Parameters
    ----------
    t_s : (M,) s, strictly increasing. omega : (M, 3) rad/s.
    t_edges : (K+1,) s, strictly increasing, inside ``[t_s[0], t_s[-1]]``.

    Returns
    -------
    (K, 3) rad/s, same frame as ``omega``.
    """
    edges = _times(t_edges, "interval edges")
    integral = RateIntegral(t_s, omega)
    low, high = integral.span
    if edges[0] < low or edges[-1] > high:
        raise CalibrationError(
            f"interval edges [{edges[0]!r}, {edges[-1]!r}] s reach outside the gyro samples [{low!r}, {high!r}] s"
        )
    return integral.mean(edges[:-1], edges[1:])


def smoothed_rate_derivative(t_s, omega, window_s: float, *, deriv: int = 1, polyorder: int = 2) -> np.ndarray:
    """Time derivative (M, 3) of rate samples by a local polynomial fit (Savitzky–Golay).

    ``deriv`` = 1 gives the angular acceleration (rad/s²), 2 its rate (rad/s³). The fit of
    degree ``polyorder`` spans ``window_s`` (at least ``polyorder + 3`` samples, at most all)
    around each sample, assuming the median sample step; runs too short for it fall back to
    central differences. It stands in for the noise-free signal derivative where a
    sample-to-sample slope would be dominated by noise.

    Parameters
    ----------
    t_s : (M,) s, increasing. omega : (M, 3) rad/s. window_s : s.
    """
    t = np.asarray(t_s, dtype=float)
    w = np.asarray(omega, dtype=float)
    shortest = polyorder + 3 | 1
    if t.size < shortest:
        out = w
        for _ in range(deriv):
            out = np.gradient(out, t, axis=0) if t.size > 1 else np.zeros_like(w)
        return out
    step = float(np.median(np.diff(t)))
    length = min(max(shortest, int(round(window_s / step)) | 1), t.size if t.size % 2 else t.size - 1)
    from scipy.signal import savgol_filter  # at first use (fusion.filters.kalman: start-up)

    return savgol_filter(w, length, polyorder=polyorder, deriv=deriv, delta=step, axis=0, mode="interp")
