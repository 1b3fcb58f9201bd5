"""Starting point of fine alignment: closed form, coarse time offset, Gauss–Newton steps.

* :func:`closed_form_alignment`: the global least-squares optimum of ``ω_μ = R_bμ ω_b + b_g``
  (DESIGN.md §5.2) — centre both rate sets, Wahba/Kabsch by SVD, then the bias;
* :func:`coarse_time_offset`: the lag that best correlates the rate norms (Kalibr's idea,
  anchors.md §2.1), to start inside the basin of the time model;
* :func:`gauss_newton_steps`: a few re-weighted Gauss–Newton steps on the normal equations
  of :class:`calib.fine_align_model.RateMatchModel`, re-linearising the time model and
  re-estimating the noise each time — cheap (at most 9 × 9 systems), so that the robust
  :func:`scipy.optimize.least_squares` refinement starts next to its solution.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from calib.fine_align_model import FLEX, TIME, RateMatchModel
from calib.rates import RateIntegral

__all__ = [
    "closed_form_alignment",
    "coarse_time_offset",
    "gauss_newton_steps",
    "huber_weights",
    "kabsch",
    "robust_closed_form",
    "robust_sigma",
]

MAD_TO_SIGMA = 1.4826
NOISE_FLOOR_RADPS = 1e-12


def kabsch(a, b, weights=None) -> np.ndarray:
    """Rotation ``R`` (3, 3) minimising ``Σ w_k ‖a_k − R b_k‖²`` (Wahba's problem, SVD).

    Parameters
    ----------
    a, b : (K, 3) vectors (not centred here). weights : (K,) ≥ 0 or None.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    w = np.ones(a.shape[0]) if weights is None else np.asarray(weights, dtype=float)
    M = (a * w[:, None]).T @ b
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def closed_form_alignment(omega_b, omega_mu, weights=None) -> tuple[np.ndarray, np.ndarray]:
    """Global least-squares ``R_bμ`` (3, 3) and ``b_g`` (3,) rad/s of ``ω_μ = R_bμ ω_b + b_g`` (§5.2).

    Centre both rate sets (weighted means), Kabsch on the centred sets, then
    ``b_g = mean(ω_μ) − R_bμ mean(ω_b)``.

    Parameters
    ----------
    omega_b : (K, 3) rad/s, b. omega_mu : (K, 3) rad/s, μ. weights : (K,) or None.
    """
    omega_b, omega_mu = np.asarray(omega_b, dtype=float), np.asarray(omega_mu, dtype=float)
    w = np.ones(omega_b.shape[0]) if weights is None else np.asarray(weights, dtype=float)
    mean_b = (omega_b * w[:, None]).sum(axis=0) / w.sum()
    mean_mu = (omega_mu * w[:, None]).sum(axis=0) / w.sum()
    R = kabsch(omega_mu - mean_mu, omega_b - mean_b, w)
    return R, mean_mu - R @ mean_b


def robust_sigma(residuals: np.ndarray) -> np.ndarray:
    """Per-column robust standard deviation of zero-centred residuals (K, 3): median |r| × 1.4826, floored."""
    return np.maximum(MAD_TO_SIGMA * np.median(np.abs(residuals), axis=0), NOISE_FLOOR_RADPS)


def robust_closed_form(omega_b, omega_mu, huber: float, passes: int = 2):
    """Closed form re-weighted with Huber weights on the residual norm."""
    weights = np.ones(omega_b.shape[0])
    for _ in range(passes):
        R, bias = closed_form_alignment(omega_b, omega_mu, weights)
        res = omega_b @ R.T + bias - omega_mu
        sigma = robust_sigma(res)
        norm = np.linalg.norm(res / sigma, axis=1)
        weights = np.minimum(1.0, huber * np.sqrt(3.0) / np.maximum(norm, 1e-300))
    return R, bias, res


def coarse_time_offset(gyro: RateIntegral, t_start, t_end, omega_b, *, guess_s: float = 0.0,
                       search_s: float = 0.5, max_intervals: int = 2000) -> tuple[float, float]:
    """Lag τ (s) maximising the correlation of the centred rate norms of both sensors.

    ``|ω_b − mean|`` (PHINS intervals) against ``|ω̄_μ(τ) − mean|`` (GX3 over the intervals
    shifted by τ): a 25 ms grid over ``guess ± search_s``, then a 5 ms grid around the best,
    refined by a parabola through the best three. Norms of centred rates do not depend on
    the mount rotation or the bias. At most ``max_intervals`` (evenly strided) are used.

    Returns
    -------
    tau_s : best lag (the guess if no clear peak). peak : its correlation coefficient.
    """
    t_start, t_end = np.asarray(t_start, dtype=float), np.asarray(t_end, dtype=float)
    stride = max(1, -(-t_start.size // max_intervals))
    ts, te, wb = t_start[::stride], t_end[::stride], np.asarray(omega_b)[::stride]
    nb = np.linalg.norm(wb - wb.mean(axis=0), axis=1)
    nb = nb - nb.mean()

    def correlation(lag):
        wm = gyro.mean(ts - lag, te - lag)
        nm = np.linalg.norm(wm - wm.mean(axis=0), axis=1)
        nm = nm - nm.mean()
        return nb @ nm / max(np.sqrt((nb @ nb) * (nm @ nm)), 1e-300)

    def best_of(lags):
        corr = np.array([correlation(lag) for lag in lags])
        return int(np.argmax(corr)), corr

    lags = guess_s + np.linspace(-search_s, search_s, 2 * int(np.ceil(search_s / 0.025)) + 1)
    i, corr = best_of(lags)
    if corr[i] < 0.2:
        return guess_s, float(corr[i])
    step = 0.005
    lags = lags[i] + step * np.arange(-5, 6)
    i, corr = best_of(lags)
    tau = lags[i]
    if 0 < i < lags.size - 1:
        c0, c1, c2 = corr[i - 1: i + 2]
        curvature = c0 - 2.0 * c1 + c2
        if curvature < 0:
            tau += 0.5 * step * (c0 - c2) / curvature
    return float(tau), float(corr[i])


def huber_weights(r: np.ndarray, c: float) -> np.ndarray:
    """IRLS weights ``ψ(r)/r`` of the Huber loss with threshold ``c`` (same shape as ``r``)."""
    a = np.abs(r)
    return np.where(a <= c, 1.0, c / np.maximum(a, 1e-300))


def gauss_newton_steps(model_at: Callable[[np.ndarray, np.ndarray, tuple], RateMatchModel],
                       model: RateMatchModel, full: np.ndarray, huber: float, max_steps: int,
                       tol_sigmas: float = 0.05) -> tuple[RateMatchModel, np.ndarray, int]:
    """Re-weighted Gauss–Newton steps from ``model`` until every step is below ``tol_sigmas`` of its 1σ.

    ``full`` : all parameters (:data:`calib.fine_align_model.PARAMETER_NAMES`) at the anchor
    (rotation part 0). ``model_at(R, sigma_mu, time0)`` builds a model; each step re-linearises
    the time and re-estimates the noise. Returns the last model, re-anchored at the result,
    the parameters there and the number of steps taken.
    """
    step = 0
    for step in range(1, max_steps + 1):
        if step > 1:
            model = model_at(model.R_anchor, 1.0 / model.weights, (full[TIME], full[TIME + 1]))
        x = model.pack(full[3:6], full[TIME:TIME + 2], full[FLEX])
        r, J = model.residuals(x), model.jacobian(x)
        Jw = J * huber_weights(r, huber)[:, None]
        try:
            normal_inv = np.linalg.inv(Jw.T @ J)
        except np.linalg.LinAlgError:
            break
        dx = -normal_inv @ (Jw.T @ r)
        x = x + dx
        full = model.unpack(x)
        full[:3] = 0.0
        model = model.with_anchor(model.rotation(x), robust_sigma(model.raw_residuals(x)))
        if np.all(np.abs(dx) <= tol_sigmas * np.sqrt(np.abs(np.diag(normal_inv)))):
            break
    return model, full, step
