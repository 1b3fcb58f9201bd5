"""Fine alignment of the GX3 to the PHINS from rates (DESIGN.md §5.2, §5.3, §5.7; report 1.4).

Model (:mod:`calib.fine_align_model`): over each PHINS attitude interval the mean GX3 rate is
``ω̄_μ = R_bμ ω_b + b_g`` (``+ R_bμ R_bwᵀ ω_ie`` with a latitude, ``+ c R_bμ u`` for the
quasi-static flex of a pole given by ``pole_b``, bent by gravity and, with the PHINS
``velocity_ned``, by the linear acceleration), the GX3 interval being the PHINS one mapped
through ``t_gx3 = t_ref − τ + (1 + ε)(t_phins − t_ref)``.

Steps:

1. usable data (:mod:`calib.fine_align_data`): monotonic times, no gaps, both streams;
2. coarse time offset: the lag (within ± ``time_search_s``) that best correlates the norms of
   the centred rates of both sensors (rotation- and bias-invariant);
3. closed-form global optimum (:mod:`calib.fine_align_init`): centre both rate sets, solve
   Wahba/Kabsch for ``R_bμ`` (SVD), ``b_g = mean(ω̄_μ) − R_bμ mean(ω_b)``, re-weighted (Huber)
   against outliers; an early, lenient observability check;
4. re-weighted Gauss–Newton steps on the normal equations, re-linearising the time model,
   until the steps are below 0.05σ; stretches where the two sensors disagree for seconds
   (the sensor turned by hand on deck) are then dropped; then robust nonlinear least squares
   (:func:`scipy.optimize.least_squares`, Huber loss, analytic Jacobian) for rotation, bias,
   time offset and clock skew on residuals whitened by their own measured spectrum — the
   residual model that knows the pole (:mod:`calib.fine_align_spectrum`, DESIGN.md §5.9): the
   pole's tilt telescopes into the delta angles, so its share of the residual vanishes at the
   low frequencies of the vehicle's motion and peaks at the pole's modes; generalised least
   squares on that spectrum reaches the Whittle Cramér–Rao bound where a white model would
   spread the vibration over every frequency — repeated at a new linearisation point (and a
   re-measured spectrum) until the solution stays within 0.05σ of it;
5. covariance: Huber sandwich ``A⁻¹ B A⁻ᵀ`` of the whitened scores with a Newey–West
   (Bartlett) ``B`` over neighbouring grid slots (what the spectrum estimate missed); with the
   GX3 noise densities (``noise=``), plus the share of the bias wander (bias instability, rate
   random walk) over the window (:mod:`calib.fine_align_wander`), which is
   too slow for the Newey–West lags and leaks into the rotation at the period of turns; with the
   spectral whitening also the share of the pole's slow tilt turning the vehicle's rates (a mount
   that wanders with the tilt, :mod:`calib.fine_align_tilt`), its power read from the residual
   spectrum's rise;
6. refusal (:class:`calib.errors.CalibrationError`) when the motion cannot fix the rotation
   about some axis (:mod:`calib.excitation`: one-axis motion, too little motion, too short a
   record — each named, with the axis), when the two streams do not match, or, with the time
   estimated, when the time offset is too uncertain.

Conventions of the result:

* ``q_b_to_mu``: scalar first, ``w ≥ 0``; maps body coordinates to μ ones;
* rotation covariance and ``sigma.rotation_mrad``: of the error ``e`` (rad) in the body frame b,
  ``R_bμ,true = R_bμ,est Exp(e)``;
* ``gyro_bias_radps``: in μ, the time mean of the GX3 bias over ``window`` (the PHINS time
  spanned by the intervals used; a wandering bias is averaged, not modelled); its 1σ is that
  of the error against this mean — with ``noise``, the wander's share included, stretches
  dropped inside the window too;
* ``time_offset_s`` = τ: add it to GX3 times to get PHINS times *at the reference epoch*
  ``reference_epoch_s`` (PHINS time: the centroid of the window weighted by the squared
  angular acceleration, :func:`_reference_epoch`, where τ is best determined and uncorrelated
  with ε); elsewhere
  ``t_phins = t_ref + (t_gx3 − t_ref + τ)/(1 + ε)`` (:meth:`FineAlignResult.gx3_to_phins_time`);
* ``clock_skew_ppm`` = ε·1e6: positive when the GX3 clock runs fast against the PHINS clock.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import median_filter
from scipy.optimize import least_squares

from calib import frames
from calib.errors import CalibrationError
from calib.excitation import Excitation, check_rotation_observable, measure_excitation
from calib.fine_align_data import (
    GyroRun,
    PhinsIntervals,
    covered,
    gyro_run,
    phins_intervals,
    select_intervals,
)
from calib.fine_align_init import coarse_time_offset, gauss_newton_steps, robust_closed_form, robust_sigma
from calib.fine_align_model import FLEX, PARAMETER_NAMES, PPM, TIME, RateMatchModel, flex_term
from calib.fine_align_spectrum import (
    BANDWIDTH_HZ,
    ResidualWhitener,
    band_noise,
    clipped,
    flex_band,
    gx3_white_floor,
    motion_band_hz,
)
from calib.fine_align_tilt import tilt_covariance
from calib.fine_align_wander import BiasWander, wander_covariance
from calib.rates import earth_rate_body

__all__ = ["FineAlignOptions", "FineAlignResult", "fine_align"]

STEP_TOL_SIGMAS = 0.05
TIME_STEP_FLOOR = (1e-9, 1e-5)  # s, ppm


@dataclass(frozen=True)
class FineAlignOptions:
    """Tuning of :func:`fine_align`; the defaults suit the GX3/PHINS reference noise levels.

    estimate_time : estimate time offset and clock skew (else they stay at the guesses).
    time_offset_guess_s, clock_skew_guess_ppm : starting (or fixed) time model.
    time_search_s : half-width of the coarse time-offset search around the guess (0: none).
    max_rotation_sigma_deg : refuse when the rotation 1σ about some axis exceeds this.
    max_time_offset_sigma_s : refuse when the time-offset 1σ exceeds this.
    huber_scale : Huber threshold, in units of the whitened noise.
    hac_span_s : span of the Newey–West covariance's lags (at least 10 intervals) over the
        whitened scores: long enough to see, at the periods of the vehicle's motion, what the
        measured residual spectrum missed there (its estimate is lowest where the fit absorbed
        the noise along the regressors).
    coning : remove the coning term from attitude-derived rates (interval means).
    phins_gap_factor, gx3_gap_factor : a step longer than this × the median is a gap.
    min_intervals : fewest usable intervals to attempt a fit.
    max_nfev : evaluation limit of each least-squares pass.
    max_relinearisations : least-squares passes re-linearising the time model (and
        re-estimating the noise) until it stops moving.
    gauss_newton_steps : most cheap re-weighted Gauss–Newton steps before the first pass.
    accel_window_s : span of the local fit to the PHINS rates that gives the angular
        acceleration in the time columns of the Jacobian (:mod:`calib.fine_align_model`).
    tr_solver : trust-region solver of :func:`scipy.optimize.least_squares` ("lsmr", "exact").
    disagreement_window_s, disagreement_level : stretches this long whose whitened residual
        power stays above this many times the noise's are dropped (hand rotations on deck).
    flex_window_s : span of the local fits for the angular acceleration and its rate in the
        pole-flex term (:func:`calib.fine_align_model.flex_term`).
    spectral_whitening : weight the fit by the measured residual spectrum (generalised least
        squares, :mod:`calib.fine_align_spectrum`, DESIGN.md §5.9): the pole's vibration, the
        PHINS attitude noise and the GX3 noise each where they are; False: per-axis white weights.
    spectrum_bandwidth_hz : width (Hz) of the kernel smoothing the residual cross-periodogram.
    """

    estimate_time: bool = True
    time_offset_guess_s: float = 0.0
    clock_skew_guess_ppm: float = 0.0
    time_search_s: float = 0.5
    max_rotation_sigma_deg: float = 0.1
    max_time_offset_sigma_s: float = 0.005
    huber_scale: float = 2.5
    hac_span_s: float = 2.0
    coning: bool = True
    phins_gap_factor: float = 1.5
    gx3_gap_factor: float = 2.5
    min_intervals: int = 30
    max_nfev: int = 50
    max_relinearisations: int = 10
    gauss_newton_steps: int = 10
    accel_window_s: float = 0.5
    tr_solver: str = "lsmr"
    disagreement_window_s: float = 1.0
    disagreement_level: float = 4.0
    flex_window_s: float = 1.5
    spectral_whitening: bool = True
    spectrum_bandwidth_hz: float = BANDWIDTH_HZ

    def __post_init__(self):
        if self.tr_solver not in ("lsmr", "exact"):
            raise CalibrationError(f"fine-alignment option tr_solver must be 'lsmr' or 'exact', got {self.tr_solver!r}")
        for name in ("time_search_s", "max_rotation_sigma_deg", "max_time_offset_sigma_s", "huber_scale", "hac_span_s",
                     "phins_gap_factor", "gx3_gap_factor", "accel_window_s", "disagreement_window_s",
                     "disagreement_level", "flex_window_s", "spectrum_bandwidth_hz"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise CalibrationError(f"fine-alignment option {name} must be a finite number ≥ 0, got {value!r}")


@dataclass
class FineAlignResult:
    """Outcome of :func:`fine_align` (conventions in the module notes).

    covariance : (9, 9) over :data:`calib.fine_align_model.PARAMETER_NAMES` (rad, rad/s, s,
        ppm, rad per m/s²); rows/columns of what was not estimated (time, flex) are zero.
    flex_compliance_rad_per_mps2 : pole tilt per m/s² of specific-force change, or None.
    window : (t_first, t_last) s, PHINS time spanned by the intervals used.
    """

    success: bool
    status: int
    message: str
    q_b_to_mu: np.ndarray
    gyro_bias_radps: np.ndarray
    time_offset_s: float
    clock_skew_ppm: float
    reference_epoch_s: float
    covariance: np.ndarray
    excitation: Excitation
    residual_rms_radps: float
    samples_used: int
    window: tuple[float, float]
    time_estimated: bool
    earth_rate_modelled: bool
    flex_compliance_rad_per_mps2: float | None = None
    angle_from_coarse_deg: float | None = None
    nfev: int = 0
    notes: list[str] = field(default_factory=list)
    residual_model: ResidualWhitener | None = None

    @property
    def flex(self) -> dict | None:
        """The pole's vibration as the residual spectrum shows it (:func:`calib.fine_align_spectrum.flex_band`)."""
        return None if self.residual_model is None else flex_band(self.residual_model)

    @property
    def sigma(self) -> dict:
        """1σ of every estimate: rotation (mrad, body axes), bias (rad/s, μ), τ (s), ε (ppm)."""
        s = np.sqrt(np.maximum(np.diag(self.covariance), 0.0))
        return {"rotation_mrad": [float(v) * 1e3 for v in s[:3]],
                "gyro_bias_radps": [float(v) for v in s[3:6]],
                "time_offset_s": float(s[6]), "clock_skew_ppm": float(s[7])}

    def gx3_to_phins_time(self, t_gx3) -> np.ndarray:
        """PHINS time (s) of GX3 times ``t_gx3`` (s) under the fitted time model."""
        t_ref = self.reference_epoch_s
        return t_ref + (np.asarray(t_gx3, dtype=float) - t_ref + self.time_offset_s) / (
            1.0 + self.clock_skew_ppm * PPM)

    def to_json_dict(self) -> dict:
        """The ``polecal align fine --json`` document: the issue's keys, then extras."""
        return {
            "q_b_to_mu": [float(v) for v in self.q_b_to_mu],
            "gyro_bias_radps": [float(v) for v in self.gyro_bias_radps],
            "time_offset_s": float(self.time_offset_s),
            "clock_skew_ppm": float(self.clock_skew_ppm),
            "sigma": self.sigma,
            "excitation": self.excitation.to_dict(),
            "residual_rms_radps": float(self.residual_rms_radps),
            "samples_used": int(self.samples_used),
            "success": bool(self.success),
            "status": int(self.status),
            "message": self.message,
            "reference_epoch_s": float(self.reference_epoch_s),
            "time_model": "t_phins = t_ref + (t_gx3 - t_ref + time_offset_s) / (1 + clock_skew_ppm*1e-6)",
            "rotation_sigma_frame": "b (error e with R_true = R_est Exp(e))",
            "time_estimated": self.time_estimated,
            "earth_rate_modelled": self.earth_rate_modelled,
            "window_s": [float(self.window[0]), float(self.window[1])],
            "angle_from_coarse_deg": None if self.angle_from_coarse_deg is None
            else float(self.angle_from_coarse_deg),
            "flex": None if self.flex_compliance_rad_per_mps2 is None else {
                "compliance_rad_per_mps2": float(self.flex_compliance_rad_per_mps2),
                "sigma_rad_per_mps2": float(np.sqrt(max(self.covariance[-1, -1], 0.0)))},
            "covariance": {"parameters": list(PARAMETER_NAMES),
                           "matrix": [[float(v) for v in row] for row in self.covariance]},
            "nfev": int(self.nfev),
            "notes": list(self.notes),
            "residual_model": self._residual_model_dict(),
        }

    def _residual_model_dict(self) -> dict:
        if self.residual_model is None:
            return {"kind": "white per μ axis"}
        band = self.flex
        return {"kind": "spectral (generalised least squares on the measured residual spectrum)",
                "bandwidth_hz": float(self.residual_model.bandwidth_hz),
                "flex_band": None if band is None else {
                    "low_hz": band["low_hz"], "high_hz": band["high_hz"], "peak_hz": band["peak_hz"],
                    "tilt_rms_deg": float(np.degrees(band["tilt_rms_rad"]))}}


def _sandwich_covariance(J_fit: np.ndarray, J: np.ndarray, r: np.ndarray, c: float, lags: int,
                         influence_of, t_mid: np.ndarray, window: tuple[float, float],
                         wander: BiasWander | None, tilt: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Covariance ``A⁻¹ B A⁻ᵀ`` of the Huber estimating equation ``J_fitᵀ ψ(r) = 0``, plus the bias wander's
    and the pole's slow tilt's.

    ``A = Σ_inliers J_fitᵀ J`` (``J`` exact, ``J_fit`` the one fitted with), ``B`` the Newey–West
    (Bartlett, ``lags``) long-run covariance of the per-interval scores ``J_fitᵀ ψ(r)``. A disturbance
    ``δr_k`` (μ) of the raw residual of interval k moves the solution by ``A⁻¹ J_fit,kᵀ W δr_k`` (inlier
    rows). With ``wander``, a bias change over the intervals, the bias error taken against the time mean
    of the bias over ``window`` (dropped stretches included):
    :func:`calib.fine_align_wander.wander_covariance` of those influences is added. With ``tilt`` =
    (rates (K, 3) rad/s μ, ``S_φ(0)`` (3, 3) rad² per interval), the pole's tilt turning the vehicle's
    rates: :func:`calib.fine_align_tilt.tilt_covariance`.
    J_fit, J : (3K, P) whitened Jacobians; r : (3K,) whitened residuals at the solution;
    influence_of : maps the inlier-masked ``J_fit`` to its (K, 3, P) influence rows on the raw
    residuals (:meth:`calib.fine_align_model.RateMatchModel.raw_influence`); t_mid : (K,) s, interval mid
    times; window : (t0, t1) s, PHINS time spanned by the intervals.
    """
    n, P = J.shape
    inlier = np.abs(r) <= c
    A = J_fit[inlier].T @ J[inlier]
    scores = (J_fit * np.clip(r, -c, c)[:, None]).reshape(-1, 3, P).sum(axis=1)
    B = _bartlett_long_run(scores, lags)
    try:
        A_inv = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        return np.full((P, P), np.inf)
    cov = A_inv @ B @ A_inv.T * n / max(n - P, 1)
    if wander is not None or tilt is not None:
        influence = influence_of(J_fit * inlier[:, None]) @ A_inv.T
        if wander is not None:
            mean_of = np.zeros((3, P))
            mean_of[range(3), range(3, 6)] = 1.0  # the bias error is against the window's mean bias
            cov += wander_covariance(influence, t_mid, wander, mean_of=mean_of, window=window)
        if tilt is not None:
            cov += tilt_covariance(influence, *tilt)
    return 0.5 * (cov + cov.T)


def _bartlett_long_run(scores: np.ndarray, lags: int) -> np.ndarray:
    """Newey–West long-run covariance (P, P) of scores (n, P): ``Σ_|l|≤L (1 − |l|/(L+1)) Γ_l``.

    The autocovariances come from the scores' cross-periodogram (FFT, zero-padded: no wrap), so a
    span of many seconds costs what a few lags do.
    """
    from scipy import fft as sfft

    n, P = scores.shape
    lags = int(min(lags, n - 1))
    size = sfft.next_fast_len(n + lags + 1, real=True)
    spec = sfft.rfft(scores, n=size, axis=0)
    gamma = sfft.irfft(np.conj(spec)[:, :, None] * spec[:, None, :], n=size, axis=0)[:lags + 1]
    weights = 1.0 - np.arange(lags + 1) / (lags + 1.0)  # gamma[l][i, j] = Σ_k s_k,i s_k+l,j
    G = np.tensordot(weights[1:], gamma[1:], axes=1)
    return gamma[0] + G + G.T


def _solve(model: RateMatchModel, x0: np.ndarray, options: FineAlignOptions):
    """One robust least-squares pass; also the approximate 1σ of (τ, ε) for the outer loop.

    With the spectral whitener the Jacobian is held at the pass's start (the anchor, φ = 0): the bias and
    time columns are constant, the rotation's moves by O(φ) ≈ σ within a pass, and the next pass
    re-anchors — at convergence it is the exact one; each whitened Jacobian costs P × 3 FFTs.
    """
    J0 = model.jacobian(x0)
    scale = 1.0 / np.maximum(np.linalg.norm(J0, axis=0), 1e-300)
    jac = (lambda x: J0) if model.whitener is not None else model.jacobian
    fit = least_squares(model.residuals, x0, jac=jac, method="trf", loss="huber",
                        f_scale=options.huber_scale, x_scale=scale, max_nfev=options.max_nfev,
                        ftol=1e-10, xtol=1e-10, gtol=1e-10, tr_solver=options.tr_solver)
    if not model.estimate_time:
        return fit, (np.inf, np.inf)
    try:
        cov = np.linalg.inv(fit.jac.T @ fit.jac)
    except np.linalg.LinAlgError:
        return fit, (0.0, 0.0)
    return fit, (float(np.sqrt(max(cov[6, 6], 0.0))), float(np.sqrt(max(cov[7, 7], 0.0))))


def _phins(t_phins, q_b_to_w, rates_b, rates_inertial, latitude_deg, velocity_ned,
           options) -> tuple[PhinsIntervals, bool]:
    """PHINS intervals, with the earth rate added to their body rates when it is modelled."""
    phins = phins_intervals(t_phins, q_b_to_w, rates_b, velocity_ned=velocity_ned,
                            gap_factor=options.phins_gap_factor, coning=options.coning,
                            accel_window_s=options.accel_window_s, velocity_window_s=options.flex_window_s)
    earth = latitude_deg is not None and not (rates_b is not None and rates_inertial)
    if earth:
        if phins.q_mid is None:
            raise CalibrationError("earth-rate modelling needs the PHINS attitude (q_b_to_w) with its rates")
        phins = dataclasses.replace(
            phins, omega_b=phins.omega_b + earth_rate_body(phins.q_mid, np.radians(latitude_deg)))
    return phins, earth


def _usable(phins: PhinsIntervals, gyro: GyroRun, window, tau: float, margin: float, pole_b,
            options: FineAlignOptions) -> _Intervals:
    """The intervals to fit (see :func:`calib.fine_align_data.select_intervals`), with their flex terms."""
    mask = select_intervals(phins, gyro, window=window, time_offset_s=tau, margin_s=margin)
    flex_u = None
    if pole_b is not None:
        pole = np.asarray(pole_b, dtype=float)
        if pole.shape != (3,) or not np.all(np.isfinite(pole)) or np.linalg.norm(pole) < 0.01:
            raise CalibrationError(f"pole_b must be a finite 3-vector pivot → Microstrain (m), got {pole_b!r}")
        if phins.gravity_b is None:
            raise CalibrationError("pole-flex modelling needs the PHINS attitude (q_b_to_w)")
        t_mid = 0.5 * (phins.t_start + phins.t_end)
        flex_u = flex_term(pole, t_mid, phins.gravity_b, phins.omega_b, phins.run, options.flex_window_s)[mask]
    data = _Intervals(phins.t_start[mask], phins.t_end[mask], phins.omega_b[mask], phins.alpha_b[mask], flex_u)
    low, high = gyro.integral.span
    t0 = float(phins.t_start[0])  # times in the message: s from the PHINS data's start, not epoch seconds
    context = (f": too little data where the PHINS and GX3 overlap (PHINS data 0–{phins.t_end[-1] - t0:.3f} s, "
               f"GX3 run {low - t0:.3f}–{high - t0:.3f} s"
               + (f", window {float(window[0]) - t0:.3f}–{float(window[1]) - t0:.3f} s" if window is not None else "")
               + ", from the PHINS data's start)")
    _usable_count(data, options, context)
    return data


def _reference_epoch(data: _Intervals) -> float:
    """PHINS time (s) at which the time offset is referred: ``Σ|α_c,k|² t_k / Σ|α_c,k|²``.

    A shift τ changes interval k's rate by ``α_k τ`` and a skew ε by ``α_k (t_k − t_ref) ε``
    (:mod:`calib.fine_align_model`); their information matrix is diagonal when ``t_ref`` is
    the centroid of the squared (centred) angular acceleration ``α_c``. Anywhere else τ is an
    extrapolation of the line — on deck, where the lively swings come late, the middle of the
    window would give τ twice the 1σ. The middle of the window when there is no acceleration.
    """
    t_mid = 0.5 * (data.t_start + data.t_end)
    weight = np.sum((data.alpha_b - data.alpha_b.mean(axis=0)) ** 2, axis=1)
    if not np.isfinite(weight).all() or weight.sum() <= 0.0:
        return float(0.5 * (data.t_start[0] + data.t_end[-1]))
    return float(t_mid[0] + np.sum(weight * (t_mid - t_mid[0])) / weight.sum())


def _usable_count(data: _Intervals, options: FineAlignOptions, context: str = "") -> None:
    if data.t_start.size < options.min_intervals:
        raise CalibrationError(
            f"only {data.t_start.size} usable PHINS intervals (need {options.min_intervals}){context}")


@dataclass
class _Intervals:
    """The PHINS intervals in use: edges (K,) s, rates (K, 3) rad/s b, accelerations (K, 3)
    rad/s² b, flex terms (K, 3) or None (:func:`calib.fine_align_model.flex_term`)."""

    t_start: np.ndarray
    t_end: np.ndarray
    omega_b: np.ndarray
    alpha_b: np.ndarray
    flex_u: np.ndarray | None

    def subset(self, keep: np.ndarray) -> _Intervals:
        return _Intervals(self.t_start[keep], self.t_end[keep], self.omega_b[keep], self.alpha_b[keep],
                          None if self.flex_u is None else self.flex_u[keep])


def fine_align(t_gx3, gyro_mu, t_phins, q_b_to_w=None, *, rates_b=None, rates_inertial: bool = False,
               latitude_deg: float | None = None, pole_b=None, velocity_ned=None, q_b_to_mu_coarse=None,
               window: tuple[float, float] | None = None, noise=None,
               options: FineAlignOptions | None = None) -> FineAlignResult:
    """Fine alignment of GX3 rates against PHINS attitude (or rates); see the module notes.

    Parameters
    ----------
    t_gx3 : (M,) s, GX3 (disciplined) sample times. gyro_mu : (M, 3) rad/s, μ, GX3 rates.
    t_phins : (N,) s, PHINS validity times. q_b_to_w : (N, 4) PHINS attitude body → NED.
    rates_b : (N, 3) rad/s, b, PHINS body rates (Std Bin / vessel-frame rates), used instead
        of rates from attitude when given. rates_inertial : the rates include earth rotation
        (PHINS "raw" rates); then no earth-rate term is added.
    latitude_deg : site latitude (deg) to model the earth rate; None leaves it in the bias.
    pole_b : (3,) m, b, pole pivot → Microstrain (config lever arm − pivot) to model the
        quasi-static pole flex under gravity (:func:`calib.fine_align_model.flex_term`, needs
        the attitude); None leaves it out — on a flexible pole a roll then looks like a mount
        rotation.
    velocity_ned : (N, 3) m/s, NED, PHINS velocity, with ``pole_b``: the pole-flex term then
        feels the linear acceleration as well as gravity (a crane lift, a vehicle swaying on
        deck, heave); None: gravity only. Taken at the PHINS centre, i.e. the pivot there
        (the configured default).
    q_b_to_mu_coarse : (4,) coarse mount (report eq. 1.1), only to report the angle to it.
    window : (t0, t1) PHINS time to use; default: all usable data.
    noise : the GX3 noise densities, e.g. ``config.microstrain.noise``
        (:class:`calib.config.MicrostrainNoise`: ``gyro_white_radps_rthz``,
        ``gyro_bias_instability_radps``, ``gyro_bias_walk_radps2_rthz``): the covariance then
        includes the bias wander (:mod:`calib.fine_align_wander`), and the fit's weights its
        spectrum (:func:`calib.fine_align_spectrum.wander_power`: the slowest turns, where the wander
        outweighs the white noise, count less; the white noise is measured
        from the residuals, which also carry the PHINS noise and the pole vibration). None: a
        constant bias is assumed in the covariance too (it is then low on long windows).
    options : :class:`FineAlignOptions`.

    Returns
    -------
    :class:`FineAlignResult` (``success`` False, with the reason in ``message``, when the
    solver stopped before converging).

    Raises
    ------
    CalibrationError : unusable data; motion that cannot determine the rotation about an axis
        (named) or the time offset; residuals too large for the motion.
    """
    options = options or FineAlignOptions()
    wander = None if noise is None else BiasWander.from_noise(noise)
    phins, earth = _phins(t_phins, q_b_to_w, rates_b, rates_inertial, latitude_deg,
                          None if pole_b is None else velocity_ned, options)
    gyro = gyro_run(t_gx3, gyro_mu, options.gx3_gap_factor)
    time0 = (options.time_offset_guess_s, options.clock_skew_guess_ppm)
    search = options.time_search_s if options.estimate_time else 0.0
    data = _usable(phins, gyro, window, time0[0], search + 0.1, pole_b, options)
    t_ref = _reference_epoch(data)
    notes = [f"GX3 time went backwards {gyro.backward_steps} times; used its longest monotonic run"] \
        if gyro.backward_steps else []
    if search > 0:
        tau, peak = coarse_time_offset(gyro.integral, data.t_start, data.t_end, data.omega_b,
                                       guess_s=time0[0], search_s=search)
        time0 = (tau, time0[1])
        notes.append(f"coarse time offset {tau * 1e3:.1f} ms (rate-norm correlation {peak:.2f})")

    def model_at(R, sigma_mu, time):  # the white per-axis model; whitened() adds the residual spectrum
        return RateMatchModel(gyro.integral, data.t_start, data.t_end, data.omega_b, data.alpha_b, R, t_ref,
                              sigma_mu, time, options.estimate_time, data.flex_u)

    def whitened(model, full, whitener):
        """``model`` with the spectral whitening (DESIGN.md §5.9) ``whitener``, or, if None, of its residuals
        at ``full``; and that whitener."""
        if options.spectral_whitening:
            if whitener is None:
                x = model.pack(full[3:6], full[TIME:TIME + 2], full[FLEX])
                whitener = ResidualWhitener.fit(data.t_start, data.t_end,
                                                clipped(model.raw_residuals(x), 2.0 * options.huber_scale),
                                                options.spectrum_bandwidth_hz,
                                                motion_band_hz(data.t_start, data.t_end, data.omega_b), wander,
                                                gx3_white_floor(gyro.integral, *model.edges))
            model.whitener = whitener
        return model, whitener

    probe = model_at(np.eye(3), np.ones(3), time0)
    R, bias, res = robust_closed_form(data.omega_b, probe.gyro_means, options.huber_scale)
    sigma_mu = robust_sigma(res)
    max_sigma = np.radians(options.max_rotation_sigma_deg)
    expected = None if noise is None else _interval_noise(noise, data)
    check_rotation_observable(measure_excitation(data.omega_b, probe.gyro_means, R, data.alpha_b,
                                                 band_noise(data.t_start, data.t_end,
                                                            clipped(res, options.huber_scale), data.omega_b)),
                              max_sigma, factor=10.0, duration_s=_duration(data), expected_noise_radps=expected)
    full = np.zeros(len(PARAMETER_NAMES))
    full[3:6], full[TIME:TIME + 2] = bias, time0
    model, full, gn_steps = gauss_newton_steps(model_at, probe.with_anchor(R, sigma_mu), full,
                                               options.huber_scale, options.gauss_newton_steps, STEP_TOL_SIGMAS)
    disagree = _disagreeing(model, full, options)
    if disagree.any():
        data = data.subset(~disagree)
        notes.append(f"{int(disagree.sum())} intervals dropped where the GX3 and PHINS rates disagree for "
                     f"seconds (e.g. the sensor turned by hand, or a knock)")
        _usable_count(data, options)
        restart = model_at(model.R_anchor, 1.0 / model.weights, (full[TIME], full[TIME + 1]))
        model, full, more = gauss_newton_steps(model_at, restart, full, options.huber_scale,
                                               options.gauss_newton_steps, STEP_TOL_SIGMAS)
        gn_steps += more

    nfev, converged, fit, whitener = 0, False, None, None
    for _ in range(options.max_relinearisations):
        model, whitener = whitened(model, full, whitener)
        fit, sigma_time = _solve(model, model.pack(full[3:6], full[TIME:TIME + 2], full[FLEX]), options)
        nfev += fit.nfev
        full = model.unpack(fit.x)
        near = all(abs(full[TIME + i] - model.time0[i]) <= max(STEP_TOL_SIGMAS * sigma_time[i], TIME_STEP_FLOOR[i])
                   for i in range(2))  # the linearisation still holds
        model = model.with_anchor(model.rotation(fit.x), robust_sigma(model.raw_residuals(fit.x)))
        full[:3] = 0.0
        keep = covered(gyro, *model.gx3_edges(full[TIME], full[TIME + 1]))
        if not keep.all():
            data, whitener = data.subset(keep), None
            notes.append(f"{int((~keep).sum())} intervals dropped: their GX3 image touched a gap")
        elif near:
            converged = fit.status > 0
            break
        model = model_at(model.R_anchor, 1.0 / model.weights, (full[TIME], full[TIME + 1]))
    model, whitener = whitened(model, full, whitener)

    R, x = model.R_anchor, model.pack(full[3:6], full[TIME:TIME + 2], full[FLEX])
    cov = np.zeros((len(PARAMETER_NAMES), len(PARAMETER_NAMES)))
    cov[np.ix_(model.free, model.free)] = _sandwich_covariance(
        model.jacobian(x), model.jacobian_exact_time(x), model.residuals(x), options.huber_scale,
        max(10, int(round(options.hac_span_s / float(np.median(data.t_end - data.t_start))))),
        model.raw_influence, 0.5 * (data.t_start + data.t_end), (float(data.t_start[0]), float(data.t_end[-1])),
        wander, None if model.whitener is None else (model.rates_mu(x), model.whitener.tilt_power))
    excitation = measure_excitation(data.omega_b, model.gyro_means, R, data.alpha_b,
                                    band_noise(data.t_start, data.t_end, model.raw_residuals(x), data.omega_b))
    _check(excitation, cov, max_sigma, options, _duration(data), expected)

    q = frames.matrix_to_quat(R)
    if converged:
        message = (f"converged: {gn_steps} Gauss–Newton steps, then {nfev} least-squares evaluations; "
                   f"{_stopping_words(fit.status, options)}")
    elif fit.status <= 0:
        message = f"did not converge: {_stopping_words(fit.status, options)}"
    else:
        message = f"did not converge: the time model still moved after {options.max_relinearisations} passes"
    return FineAlignResult(
        success=converged, status=int(fit.status), message=message, q_b_to_mu=q,
        gyro_bias_radps=full[3:6].copy(), time_offset_s=float(full[TIME]), clock_skew_ppm=float(full[TIME + 1]),
        reference_epoch_s=float(t_ref), covariance=cov, excitation=excitation,
        residual_rms_radps=float(np.sqrt(np.mean(model.raw_residuals(x) ** 2))),
        samples_used=int(data.t_start.size), window=(float(data.t_start[0]), float(data.t_end[-1])),
        time_estimated=options.estimate_time, earth_rate_modelled=earth,
        flex_compliance_rad_per_mps2=None if pole_b is None else float(full[FLEX]),
        angle_from_coarse_deg=None if q_b_to_mu_coarse is None
        else float(np.degrees(frames.angle_between(q_b_to_mu_coarse, q))),
        nfev=nfev, notes=notes, residual_model=model.whitener,
    )


def _disagreeing(model: RateMatchModel, full: np.ndarray, options: FineAlignOptions) -> np.ndarray:
    """Intervals (K,) in stretches where the residuals stay far above the noise for seconds.

    The running median over ``disagreement_window_s`` (at least 11 intervals) of the whitened squared residual norm
    (≈ 2.4 for noise) above ``disagreement_level`` × 3, widened by that window: the GX3 then
    turned relative to the PHINS (a hand rotation of the sensor cluster on deck), which no
    mount rotation explains. Isolated outliers do not move a median; the Huber loss takes them.
    """
    x = model.pack(full[3:6], full[TIME:TIME + 2], full[FLEX])
    r2 = np.sum((model.raw_residuals(x) * model.weights) ** 2, axis=1)
    step = float(np.median(model.rel_end - model.rel_start))
    width = max(11, int(round(options.disagreement_window_s / step)))
    bad = median_filter(r2, size=width, mode="nearest") > 3.0 * options.disagreement_level
    return np.convolve(bad.astype(float), np.ones(2 * width + 1), mode="same") > 0


def _stopping_words(status: int, options: FineAlignOptions) -> str:
    """Why :func:`scipy.optimize.least_squares` stopped (its ``status``), in a user's words."""
    if status == 0:
        return (f"the solver reached its limit of {options.max_nfev} evaluations per pass while the fit still "
                f"improved")
    if status in (2, 4):
        return "the fit stopped improving (the cost changed by less than 1e-10 of itself)"
    if status == 3:
        return "the last step changed the solution by less than 1e-10 of itself"
    if status == 1:
        return "the fit is at a minimum (gradient below 1e-10)"
    return f"the solver stopped on bad input (status {status})"


def _duration(data: _Intervals) -> float:
    """PHINS time (s) covered by the intervals in use."""
    return float(np.sum(data.t_end - data.t_start))


def _interval_noise(noise, data: _Intervals) -> float | None:
    """The GX3 white noise of one interval mean (rad/s), ``N/√T``, from the configured density."""
    density = getattr(noise, "gyro_white_radps_rthz", None)
    if density is None or not np.isfinite(density) or density <= 0.0:
        return None
    return float(density / np.sqrt(np.median(data.t_end - data.t_start)))


def _check(excitation: Excitation, cov: np.ndarray, max_sigma: float, options: FineAlignOptions,
           duration_s: float, expected_noise_radps: float | None) -> None:
    """Refuse an unobservable or too uncertain rotation, or time offset."""
    check_rotation_observable(excitation, max_sigma, covariance_b=cov[:3, :3], duration_s=duration_s,
                              expected_noise_radps=expected_noise_radps)
    if options.estimate_time:
        sigma_tau = np.sqrt(cov[TIME, TIME])
        if not np.isfinite(sigma_tau) or sigma_tau > options.max_time_offset_sigma_s:
            acc = np.degrees(excitation.accel_rms_radps2)
            raise CalibrationError(
                f"fine alignment refused: the time offset is unobservable — its 1σ would be "
                f"{sigma_tau * 1e3:.3g} ms (limit {options.max_time_offset_sigma_s * 1e3:.3g} ms); the motion has "
                f"too little angular acceleration (RMS x/y/z = {acc[0]:.3g}/{acc[1]:.3g}/{acc[2]:.3g} °/s²). "
                f"Fix the time model (estimate_time=False with a known offset) or choose a livelier window."
            )
