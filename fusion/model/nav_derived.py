"""Body rate, angular acceleration and specific force derived from an NMEA-only PHINS, with their noise.

An NMEA PHINS (the ``PHINS Standard`` burst, reference/phins.md §1.2–1.3; only ``HSATIT`` and
``AIPOV`` would carry rates, §1.6) sends roll, pitch, heading and the NED velocity but no body
rates and no accelerations; the fusion needs ω_b, α_b and f_b (DESIGN.md §5.5). They are
derived here, per run of epochs without a gap, at the PHINS epochs, so that
:func:`fusion.model.inputs.align_inputs` interpolates them to the GX3 times as it does reported ones:

* ω_b, α_b — :func:`calib.rates.rates_from_attitude` (rotation log map of consecutive attitudes,
  ``Log(R_bw,k-1ᵀ R_bw,k)/Δt`` stamped at the interval midpoints, DESIGN.md §5.3), then a
  centred Savitzky–Golay fit of degree :data:`RATE_POLYORDER` over ``rate_window_s``: its value
  is ω_b, its slope α_b, both taken from the midpoints to the epochs by a cubic spline.
* f_b = R_bwᵀ (dv_ned/dt − g_ned) with ``g_ned = [0, 0, +g]`` (NED is down-positive, so at rest
  f_b = R_bwᵀ [0, 0, −g]: "up" in FSD, DESIGN.md §3); dv_ned/dt is the slope of a centred
  Savitzky–Golay fit of degree :data:`ACCEL_POLYORDER` over ``accel_window_s``. Flat,
  non-rotating NED, as in the simulator: the Coriolis term 2Ω×v (≈ 2e-4 m/s² at 1.5 m/s) that a
  PHINS' own f_b would hold is left out.

Delay: both fits are centred (symmetric FIR filters): no delay, but each output needs half its
window of later epochs; within ``window/2`` of a span's ends the fit is one-sided
(``mode="interp"``) and noisier. A live use would lag by ``max(rate_window_s, accel_window_s)/2``
(1.25 s by default). The epochs are first resampled by a cubic spline onto a uniform grid at
their median step, so a dropped epoch does not bend the fit.

Noise (:func:`derived_noise`): white attitude and velocity errors of RMS σ_θ, σ_v per epoch
(``[phins.noise]``, plus the NMEA print quantum — 0.001° and 1 mm/s, variance q²/12) pass
through these linear filters (FIR gains √Σh²). The result is coloured (it vanishes at DC: an
attitude error does not drift), but the filters take PHINS input noise as white densities
(``phins_gyro_white_radps_rthz`` in the gyro measurement's R, ``phins_accel_white_mps2_rthz``
in Δv's Q, :mod:`fusion.filters.full`), so it is given as the white density with the same
per-epoch variance, ``N² = σ² Δt`` (report eq. 3.29 read backwards), added in quadrature to the
PHINS' own. The α_b error enters Δv through ``α_b × l`` (DESIGN.md §5.5) and the attitude error
through the rotation of gravity (``g σ_θ``): both are added to the specific-force density.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from acq.samples import NavSamples
from calib import frames
from calib.errors import CalibrationError
from calib.rates import GRAVITY_MPS2, rates_from_attitude, smoothed_rate_derivative
from fusion.errors import FusionError
from fusion.model.noise import ImuNoise

__all__ = ["ACCEL_POLYORDER", "ACCEL_WINDOW_S", "ATTITUDE_QUANTUM_RAD", "RATE_POLYORDER", "RATE_WINDOW_S",
           "VELOCITY_QUANTUM_MPS", "DerivedNavSamples", "derive_body_kinematics", "derived_noise", "needs_derivation",
           "phins_spans"]

RATE_WINDOW_S = 1.25
"""Default Savitzky–Golay window of the attitude-derived rates, s."""
ACCEL_WINDOW_S = 2.5
"""Default Savitzky–Golay window of the velocity derivative, s."""
RATE_POLYORDER = 4
"""Degree of the local polynomial fitted to the rates: value and slope exact on rates up to degree 4
(a quadratic's slope is a straight line's, biased by the rate's third derivative: 2e-3 rad/s² on
the simulated dive against 4e-4 with the quartic, bench/RESULTS.md ``nmea fusion``)."""
ACCEL_POLYORDER = 3
"""Degree of the local polynomial whose slope is dv_ned/dt: exact on velocities up to degree 4 (a
quadratic's slope is biased by the velocity's third derivative: 2.6e-3 m/s² on the dive over 1 s)."""
ATTITUDE_QUANTUM_RAD = math.radians(1e-3)
"""NMEA ``ATITUD`` / ``HEHDT`` print 3 decimals of a degree (reference/phins.md §1.3)."""
VELOCITY_QUANTUM_MPS = 1e-3
"""NMEA ``SPEED_`` prints 3 decimals of m/s (reference/phins.md §1.3)."""


@dataclass(frozen=True)
class DerivedNavSamples(NavSamples):
    """:class:`acq.samples.NavSamples` whose ``rates_b_radps`` and/or ``accel_b_mps2`` were derived here.

    alpha_b_radps2 : (N, 3) rad/s², b — with derived rates, α_b = the slope of the same local fit,
        which :func:`fusion.model.inputs.align_inputs` interpolates instead of differentiating the rate
        spline (that derivative passes the fitted rates' residual noise: 3.6× the error on the dive); else None.
    derived : names of the derived columns (``"rates_b_radps"``, ``"accel_b_mps2"``).
    rate_window_s, accel_window_s : the smoothing windows used, s.
    """

    alpha_b_radps2: np.ndarray | None = None
    derived: tuple[str, ...] = ()
    rate_window_s: float = RATE_WINDOW_S
    accel_window_s: float = ACCEL_WINDOW_S


def phins_spans(t: np.ndarray, max_gap_s: float) -> list[tuple[int, int]]:
    """Index ranges [i, j] (inclusive, j > i) of the PHINS times ``t`` (N,) s without a step longer than
    ``max_gap_s``."""
    breaks = np.flatnonzero(np.diff(t) > max_gap_s)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [len(t) - 1]])
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True) if b > a]


def needs_derivation(nav: NavSamples) -> bool:
    """Whether some epoch of ``nav`` lacks a body rate or a specific force (NaN: an NMEA PHINS)."""
    return not (np.isfinite(nav.rates_b_radps).all() and np.isfinite(nav.accel_b_mps2).all())


def _window(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0.0:
        raise FusionError(f"{name} must be a positive number of seconds, got {value!r}")
    return float(value)


def _uniform(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``x`` (N, 3) at times ``t`` (N,) resampled by a cubic spline onto a grid at the median step."""
    step = float(np.median(np.diff(t)))
    grid = t[0] + step * np.arange(int(math.floor((t[-1] - t[0]) / step + 1e-9)) + 1)
    return grid, CubicSpline(t, x, axis=0)(grid)


def _fits(t: np.ndarray, x: np.ndarray, window_s: float, polyorder: int, derivs: tuple[int, ...],
          at: np.ndarray) -> list[np.ndarray]:
    """Savitzky–Golay fits of ``x`` (N, 3) at times ``t`` (N ≥ 2,), one per derivative order in ``derivs``
    (0: smoothed values), each evaluated at times ``at`` (M,) by a cubic spline: (M, 3) each."""
    grid, values = _uniform(t, x)
    return [CubicSpline(grid, smoothed_rate_derivative(grid, values, window_s, deriv=deriv, polyorder=polyorder),
                        axis=0)(at) for deriv in derivs]


def _span_rates(t: np.ndarray, q: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """ω_b and α_b (N, 3) at the epochs ``t`` (N,) of one span of attitudes ``q`` (N, 4)."""
    try:
        t_mid, omega = rates_from_attitude(t, q)
    except CalibrationError as exc:
        raise FusionError(f"PHINS attitude cannot give body rates: {exc}") from exc
    if t_mid.size < 2:  # two epochs: one constant rate
        return np.repeat(omega, t.size, axis=0), np.zeros((t.size, 3))
    rates, alpha = _fits(t_mid, omega, window_s, RATE_POLYORDER, (0, 1), t)
    return rates, alpha


def _span_force(t: np.ndarray, q: np.ndarray, vel: np.ndarray, window_s: float) -> np.ndarray:
    """f_b = R_bwᵀ (dv_ned/dt − g_ned) (N, 3) at the epochs ``t`` (N,) of one span."""
    (accel_ned,) = _fits(t, vel, window_s, ACCEL_POLYORDER, (1,), t)
    g_ned = np.array([0.0, 0.0, GRAVITY_MPS2])
    return frames.rotate(frames.conjugate(q), accel_ned - g_ned)  # R_bwᵀ: NED → b


def derive_body_kinematics(nav: NavSamples, *, rate_window_s: float = RATE_WINDOW_S,
                           accel_window_s: float = ACCEL_WINDOW_S, max_gap_s: float = 1.0) -> DerivedNavSamples:
    """``nav`` with body rates (from attitude) and specific force (from velocity) filled in (module docstring).

    Only columns holding a NaN are derived (an ``HSATIT`` PHINS reports rates but no specific
    force: its rates are kept). Runs of epochs are split at steps longer than ``max_gap_s`` s, as
    in :func:`fusion.model.inputs.align_inputs`; a lone epoch gets NaN.

    Returns
    -------
    DerivedNavSamples : same epochs; ``rates_b_radps`` (N, 3) rad/s, b, relative to NED;
    ``accel_b_mps2`` (N, 3) m/s², specific force at the PHINS centre, b; ``derived`` names them.
    Raises :class:`FusionError` on non-increasing times or non-finite attitude or velocity.
    """
    rate_window_s = _window(rate_window_s, "rate_window_s")
    accel_window_s = _window(accel_window_s, "accel_window_s")
    t = np.asarray(nav.t_s, dtype=float)
    if t.ndim != 1 or t.size < 2 or not np.isfinite(t).all() or np.any(np.diff(t) <= 0.0):
        raise FusionError(f"PHINS times must be finite, increasing and hold ≥ 2 epochs (got {t.size})")
    do_rates = not np.isfinite(nav.rates_b_radps).all()
    do_force = not np.isfinite(nav.accel_b_mps2).all()
    euler = np.stack([nav.roll_rad, nav.pitch_rad, nav.heading_rad], axis=1)
    vel = np.asarray(nav.vel_ned_mps, dtype=float)
    for name, values, wanted in (("attitude", euler, do_rates or do_force), ("vel_ned_mps", vel, do_force)):
        if wanted and not np.isfinite(values).all():
            row = int(np.flatnonzero(~np.isfinite(values).all(axis=1))[0])
            raise FusionError(f"PHINS {name} is not finite at epoch {row} (t = {t[row]!r} s): "
                              "cannot derive body rates / specific force from it")
    rates = np.array(nav.rates_b_radps, dtype=float, copy=True) if not do_rates else np.full((t.size, 3), np.nan)
    alpha = np.full((t.size, 3), np.nan) if do_rates else None
    force = np.array(nav.accel_b_mps2, dtype=float, copy=True) if not do_force else np.full((t.size, 3), np.nan)
    if do_rates or do_force:
        q = frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad)
        for i, j in phins_spans(t, max_gap_s):
            span = slice(i, j + 1)
            if do_rates:
                rates[span], alpha[span] = _span_rates(t[span], q[span], rate_window_s)
            if do_force:
                force[span] = _span_force(t[span], q[span], vel[span], accel_window_s)
    fields = {f.name: getattr(nav, f.name) for f in dataclasses.fields(NavSamples)}
    fields.update(rates_b_radps=rates, accel_b_mps2=force)
    derived = tuple(name for name, done in (("rates_b_radps", do_rates), ("accel_b_mps2", do_force)) if done)
    return DerivedNavSamples(**fields, alpha_b_radps2=alpha, derived=derived, rate_window_s=rate_window_s,
                             accel_window_s=accel_window_s)


def _gain(coeffs: np.ndarray) -> float:
    """RMS gain √Σh² of an FIR filter on white noise."""
    return float(np.sqrt(np.sum(np.square(coeffs))))


def _sg(window_s: float, step_s: float, polyorder: int, deriv: int) -> np.ndarray:
    """Coefficients of :func:`calib.rates.smoothed_rate_derivative`'s centred fit (same length rule)."""
    length = max(polyorder + 3 | 1, int(round(window_s / step_s)) | 1)
    from scipy.signal import savgol_coeffs  # at first use (fusion.filters.kalman: start-up)

    return savgol_coeffs(length, polyorder, deriv=deriv, delta=step_s, use="dot")


def derived_noise(noise: ImuNoise, rate_hz: float, *, lever_arm_m, rates: bool = True, force: bool = True,
                  rate_window_s: float = RATE_WINDOW_S, accel_window_s: float = ACCEL_WINDOW_S) -> ImuNoise:
    """``noise`` with the PHINS rate and specific-force densities widened for derived inputs (module docstring).

    Parameters
    ----------
    noise : levels with ``phins_attitude_rad`` and ``phins_velocity_mps`` (RMS per epoch).
    rate_hz : PHINS output rate, Hz. lever_arm_m : (3,) m, b, PHINS → Microstrain (gain of α_b).
    rates, force : whether ω_b (and so α_b) / f_b are derived (``DerivedNavSamples.derived``).

    Per epoch (Δt = 1/rate_hz, attitude variance ``σ_θ² + q_θ²/12``, velocity ``σ_v² + q_v²/12``):
    ω error = attitude error through ``[1, −1]/Δt`` then the rate fit; α error the same through
    the fit's slope; f_b error = velocity error through the derivative fit, plus ``g σ_θ`` from
    rotating gravity with a noisy attitude. Densities ``N = σ √Δt``. The half-step interpolation
    from the midpoints to the epochs is left out: it lowers the ω and α noise by 10–20 %, so
    these two are slight overestimates (tests/fusion/model/test_nav_derived.py, Monte Carlo).

    Returns
    -------
    ImuNoise : ``noise`` with ``phins_gyro_white_radps_rthz`` (rad/s/√Hz) and
    ``phins_accel_white_mps2_rthz`` (m/s²/√Hz) widened; the rest unchanged.
    """
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0.0):
        raise FusionError(f"PHINS rate must be a positive number of Hz, got {rate_hz!r}")
    rate_window_s = _window(rate_window_s, "rate_window_s")
    accel_window_s = _window(accel_window_s, "accel_window_s")
    dt = 1.0 / float(rate_hz)
    lever = float(np.linalg.norm(np.asarray(lever_arm_m, dtype=float)))
    var_att = noise.phins_attitude_rad**2 + ATTITUDE_QUANTUM_RAD**2 / 12.0
    var_vel = noise.phins_velocity_mps**2 + VELOCITY_QUANTUM_MPS**2 / 12.0
    diff = np.array([1.0, -1.0]) / dt
    gyro2, accel2 = noise.phins_gyro_white_radps_rthz**2, noise.phins_accel_white_mps2_rthz**2
    if rates:
        sigma_w = math.sqrt(var_att) * _gain(np.convolve(_sg(rate_window_s, dt, RATE_POLYORDER, 0), diff))
        sigma_a = math.sqrt(var_att) * _gain(np.convolve(_sg(rate_window_s, dt, RATE_POLYORDER, 1), diff))
        gyro2 += sigma_w**2 * dt
        accel2 += (lever * sigma_a) ** 2 * dt
    if force:
        sigma_f = math.sqrt(var_vel) * _gain(_sg(accel_window_s, dt, ACCEL_POLYORDER, 1))
        accel2 += (sigma_f**2 + GRAVITY_MPS2**2 * var_att) * dt
    return noise.replace(phins_gyro_white_radps_rthz=math.sqrt(gyro2), phins_accel_white_mps2_rthz=math.sqrt(accel2))
