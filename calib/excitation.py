"""How well the motion determines the mount rotation: per-axis excitation and refusal.

Fitting ``ω̃_μ = R_bμ ω_b + b_g`` (DESIGN.md §5.2) with the bias free, a right perturbation
``R_bμ Exp(φ)`` (φ in the body frame b) changes the residual by ``−R_bμ [ω_b,c×] φ`` with
``ω_b,c`` the centred body rates. The information about ``φ`` is therefore

    I = Σ_k [ω_c,k×]ᵀ[ω_c,k×] / σ² = K (tr(S) 1 − S) / σ²,   S = (1/K) Σ ω_c ω_cᵀ,

whose eigenvectors are those of ``S``: with ``S = Σ λ_i e_i e_iᵀ`` the rotation about ``e_i``
has information ``K (λ_j + λ_k)/σ²`` — it is fixed only by motion about the *other* two axes.
Motion about a single axis (yaw-only lawn-mower legs) leaves the rotation about that very
axis undetermined.

``S`` is measured from the *cross*-covariance of the two sensors, ``sym(R_bμᵀ C)`` with
``C = (1/K) Σ ω̃_μ,c ω_b,cᵀ``: the GX3 and PHINS noises are independent, so neither counts as
excitation (the PHINS rate noise alone would otherwise look like roll/pitch motion).

Refusal (:func:`check_rotation_observable`): one-axis motion, too little motion, too short a
record and rates that do not match are told apart, so the message says which it is, names the
axis and what would help. The noise it weighs the motion against is the residual noise *in the
motion's band* (:func:`calib.fine_align_spectrum.band_noise`): the pole's vibration at its
modes does not count against slow vehicle motion (DESIGN.md §5.9).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.errors import CalibrationError

__all__ = ["MISMATCH_FRACTION", "MISMATCH_RATIO", "ONE_AXIS_RATIO", "WEAK_MOTION_RADPS", "Excitation", "axis_name",
           "check_rotation_observable", "measure_excitation"]

_BODY_AXES = ("body X (roll)", "body Y (pitch)", "body Z (yaw)")
_AXIS_MATCH_COS = np.cos(np.radians(25.0))
ONE_AXIS_RATIO = 0.2
"""Motion perpendicular to the main axis below this fraction of it counts as one-axis motion."""
WEAK_MOTION_RADPS = np.radians(0.1)
"""Motion about the two axes that fix a rotation, together below this RMS (rad/s): no excitation."""
MISMATCH_RATIO = 5.0
"""Residual noise in the motion's band above this × the GX3's own: the two sensors' rates do not match."""
MISMATCH_FRACTION = 0.5
"""… or above this fraction of the largest body-rate RMS (no GX3 density given): they do not match."""
_REMEDY = {
    "body X (roll)": "Add pitch or yaw motion",
    "body Y (pitch)": "Add roll or yaw motion",
    "body Z (yaw)": "Add roll or pitch motion (turns alone, e.g. lawn-mower legs, do not fix it)",
}


def axis_name(axis_b) -> str:
    """Human name of a body-frame direction (3,): the body axis within 25°, else the vector."""
    axis_b = np.asarray(axis_b, dtype=float)
    axis_b = axis_b / np.linalg.norm(axis_b)
    i = int(np.argmax(np.abs(axis_b)))
    if abs(axis_b[i]) >= _AXIS_MATCH_COS:
        return _BODY_AXES[i]
    sign = 1.0 if axis_b[i] >= 0 else -1.0
    x, y, z = sign * axis_b
    return f"the body axis [{x:.2f}, {y:.2f}, {z:.2f}] (FSD)"


@dataclass(frozen=True)
class Excitation:
    """Per-axis excitation of a rate-matching data set.

    rate_rms_radps : (3,) rad/s, RMS of the centred body rates about body X, Y, Z, from the
        two sensors' cross-covariance (noise-free).
    phins_rate_rms_radps : (3,) rad/s, the same from the PHINS rates alone (signal + noise).
    accel_rms_radps2 : (3,) rad/s², RMS angular acceleration about body X, Y, Z (it makes the
        time offset observable).
    principal_axes_b : (3, 3) columns: unit motion axes in b, largest variance first.
    principal_variances : (3,) (rad/s)², variance of the motion about each principal axis.
    rotation_sigma_rad : (3,) rad, 1σ of the rotation about each principal axis predicted
        from the excitation and white noise of ``noise_radps`` (∞ without excitation).
    noise_radps : (3,) rad/s, residual noise per μ axis (in the motion's band, from fine alignment).
    samples : number of intervals K.
    """

    rate_rms_radps: np.ndarray
    phins_rate_rms_radps: np.ndarray
    accel_rms_radps2: np.ndarray
    principal_axes_b: np.ndarray
    principal_variances: np.ndarray
    rotation_sigma_rad: np.ndarray
    noise_radps: np.ndarray
    samples: int

    @property
    def weakest(self) -> int:
        """Index of the principal axis about which the rotation is least determined."""
        return int(np.argmax(self.rotation_sigma_rad))

    @property
    def condition(self) -> float:
        """Ratio of the largest to the smallest rotation information (∞ if one is zero)."""
        info = self.principal_variances.sum() - self.principal_variances
        return float(info.max() / info.min()) if info.min() > 0 else float("inf")

    def to_dict(self) -> dict:
        """JSON-ready summary: per-axis values as {"x", "y", "z"} in degrees (body axes; noise: μ axes)."""
        def per_axis(v):
            return dict(zip("xyz", (float(np.degrees(x)) for x in v), strict=True))

        def finite(v):
            return [float(np.degrees(x)) if np.isfinite(x) else None for x in v]
        return {
            "rate_rms_dps": per_axis(self.rate_rms_radps),
            "phins_rate_rms_dps": per_axis(self.phins_rate_rms_radps),
            "accel_rms_dps2": per_axis(self.accel_rms_radps2),
            "noise_rms_dps": per_axis(self.noise_radps),
            "principal_axes_b": [[float(v) for v in self.principal_axes_b[:, i]] for i in range(3)],
            "principal_rate_rms_dps": finite(np.sqrt(self.principal_variances)),
            "principal_rotation_sigma_deg": finite(self.rotation_sigma_rad),
            "weakest_axis": axis_name(self.principal_axes_b[:, self.weakest]),
            "condition": self.condition if np.isfinite(self.condition) else None,
            "samples": self.samples,
        }


def measure_excitation(omega_b, omega_mu, R_b_to_mu, alpha_b, noise_radps) -> Excitation:
    """Excitation of paired interval-mean rates (see module notes).

    Parameters
    ----------
    omega_b : (K, 3) rad/s, b, PHINS body rates. omega_mu : (K, 3) rad/s, μ, GX3 rates over
        the same intervals. R_b_to_mu : (3, 3) estimated ``R_bμ``. alpha_b : (K, 3) rad/s², b,
        angular acceleration. noise_radps : (3,) rad/s, residual noise per μ axis.
    """
    omega_b, omega_mu = np.asarray(omega_b, dtype=float), np.asarray(omega_mu, dtype=float)
    K = omega_b.shape[0]
    wb = omega_b - omega_b.mean(axis=0)
    wm = omega_mu - omega_mu.mean(axis=0)
    C = np.asarray(R_b_to_mu).T @ (wm.T @ wb) / K  # in b: R_bμᵀ (GX3) against PHINS
    S = 0.5 * (C + C.T)
    lam, vec = np.linalg.eigh(S)
    order = np.argsort(lam)[::-1]
    lam, vec = np.maximum(lam[order], 0.0), vec[:, order]
    vec = vec * np.where(vec[np.argmax(np.abs(vec), axis=0), range(3)] < 0, -1.0, 1.0)  # largest part > 0
    info = (lam.sum() - lam) * K
    sigma2 = float(np.mean(np.asarray(noise_radps, dtype=float) ** 2))
    rot_sigma = np.full(3, np.inf)
    rot_sigma[info > 0] = np.sqrt(sigma2 / info[info > 0])
    alpha = np.asarray(alpha_b, dtype=float)
    return Excitation(
        rate_rms_radps=np.sqrt(np.maximum(np.diag(S), 0.0)),
        phins_rate_rms_radps=np.sqrt(np.mean(wb**2, axis=0)),
        accel_rms_radps2=np.sqrt(np.mean((alpha - alpha.mean(axis=0)) ** 2, axis=0)),
        principal_axes_b=vec,
        principal_variances=lam,
        rotation_sigma_rad=rot_sigma,
        noise_radps=np.asarray(noise_radps, dtype=float),
        samples=K,
    )


def check_rotation_observable(excitation: Excitation, max_sigma_rad: float, *, factor: float = 1.0,
                              covariance_b=None, duration_s: float | None = None,
                              expected_noise_radps: float | None = None) -> None:
    """Raise :class:`CalibrationError` when the motion or the data cannot fix the mount rotation.

    The message says which of these it is (and names the axis):

    * one-axis motion (the excitation perpendicular to the main axis below
      :data:`ONE_AXIS_RATIO` of it) whose predicted 1σ about that axis exceeds
      ``factor × max_sigma_rad``: the rotation about it is unobservable; the motion that would
      fix it is named;
    * otherwise a rotation 1σ above the limit — from ``covariance_b`` (3, 3) rad², body frame,
      when given (the fitted, honest one), else predicted from the excitation and its noise (an
      early, lenient check with ``factor`` > 1):

      - the rates do not match: the residual noise in the motion's band is above
        :data:`MISMATCH_RATIO` × the GX3's own (``expected_noise_radps``, rad/s per interval
        mean, from the configured density) or above :data:`MISMATCH_FRACTION` × the motion — a
        time offset beyond the search, a wrong window or units;
      - too little excitation about the axes that fix the weakest one (below
        :data:`WEAK_MOTION_RADPS` RMS), or too short: the data (``duration_s``, s) at this
        motion would need about (σ/limit)² as long.
    """
    i = excitation.weakest
    name = axis_name(excitation.principal_axes_b[:, i])
    rms = np.degrees(excitation.rate_rms_radps)
    rates = f"body rate RMS x/y/z = {rms[0]:.3g}/{rms[1]:.3g}/{rms[2]:.3g} °/s over {excitation.samples} intervals"
    limit = f"limit {np.degrees(max_sigma_rad):.3g}°"
    predicted = excitation.rotation_sigma_rad[i]
    along = float(np.degrees(np.sqrt(excitation.principal_variances[i])))
    perpendicular = float(np.degrees(np.sqrt(np.sum(np.delete(excitation.principal_variances, i)))))
    if perpendicular <= ONE_AXIS_RATIO * along or along == 0.0:
        if predicted <= factor * max_sigma_rad:
            return
        sigma_text = "unbounded" if not np.isfinite(predicted) else f"{np.degrees(predicted):.3g}°"
        cause = ("the data show no rotation at all" if along == 0.0 else
                 f"the motion excited essentially only {name} ({along:.3g}°/s RMS) and hardly the axes "
                 f"perpendicular to it ({perpendicular:.3g}°/s RMS), which alone fix a rotation about it")
        raise CalibrationError(
            f"fine alignment refused: the rotation about {name} is unobservable — {cause}; its 1σ would be "
            f"{sigma_text} ({limit}); {rates}. "
            f"{_REMEDY.get(name, 'Add motion about axes perpendicular to it')}, or choose a window that has it."
        )
    if covariance_b is not None:
        lam, vec = np.linalg.eigh(np.asarray(covariance_b, dtype=float))
        sigma, weak = float(np.sqrt(max(lam[-1], 0.0))), vec[:, -1]
        if np.all(np.isfinite(lam)) and sigma <= max_sigma_rad:
            return
        bound = max_sigma_rad
    else:
        sigma, weak = predicted, excitation.principal_axes_b[:, i]
        bound = factor * max_sigma_rad
        if sigma <= bound:
            return
    name = axis_name(weak)
    noise = np.degrees(excitation.noise_radps)
    noise_text = f"{noise[0]:.3g}/{noise[1]:.3g}/{noise[2]:.3g} °/s"
    head = f"fine alignment refused: the rotation about {name} has 1σ {np.degrees(sigma):.3g}° ({limit})"
    worst = float(np.max(excitation.noise_radps))
    if expected_noise_radps is not None:
        mismatch = worst > MISMATCH_RATIO * expected_noise_radps
        own = (f", {worst / expected_noise_radps:.0f}× the GX3's own noise ({np.degrees(expected_noise_radps):.3g} "
               f"°/s per interval)")
    else:
        mismatch = worst > MISMATCH_FRACTION * float(np.max(excitation.rate_rms_radps))
        own = ", as large as the motion itself"
    # Information about the weak axis comes from motion about the two axes perpendicular to it.
    S = excitation.principal_axes_b @ np.diag(excitation.principal_variances) @ excitation.principal_axes_b.T
    weak = np.asarray(weak, dtype=float) / np.linalg.norm(weak)
    across = float(np.sqrt(max(np.trace(S) - weak @ S @ weak, 0.0)))
    if mismatch and (expected_noise_radps is not None or across >= WEAK_MOTION_RADPS):
        raise CalibrationError(
            f"{head} because the GX3 and PHINS rates do not match: the residuals in the motion's band are "
            f"{noise_text} (μ x/y/z){own}; {rates}. Likely causes: a time offset beyond the search "
            f"(guess ± time_search_s), a wrong window, wrong units, or a sensor that moved.")
    if across < WEAK_MOTION_RADPS:
        raise CalibrationError(
            f"{head}: too little motion about the axes perpendicular to it ({np.degrees(across):.3g}°/s RMS "
            f"together; {rates}; residuals {noise_text}). Move the vehicle about those axes "
            f"(≳ {np.degrees(WEAK_MOTION_RADPS):.2g}°/s RMS), or choose a window that has such motion.")
    span = "" if duration_s is None else f"{duration_s:.0f} s of "
    needed = "" if duration_s is None or not np.isfinite(sigma) else \
        f"; this motion would need about {duration_s * (sigma / (0.9 * bound)) ** 2:.0f} s"
    raise CalibrationError(
        f"{head}: the record is too short — {span}this motion ({rates}, residuals {noise_text} in the motion's "
        f"band) is not enough{needed}. Record longer, or move more about the axes perpendicular to it.")
