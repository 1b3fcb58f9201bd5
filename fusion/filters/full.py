"""The full fusion model (default): flex, gravity, lever-arm, transport, pivot and earth-rate terms.

States (12): ``x = [Δv_b (m/s, b), s (m, b), δb_g (rad/s, μ), δb_a (m/s², μ)]`` where
``s = Exp(δθ) r − r`` is the pole tip's displacement from its unflexed position (``r = l − p``,
DESIGN.md §5.6): the flex tilt is the smallest rotation taking ``r`` to ``r + s``
(:func:`fusion.rowwise.tilt_from_displacement`; to first order ``δθ = r × s / |r|²``, no torsion).
Carrying the tilt as the displacement keeps the gyro out of the propagation: it enters once,
as the measurement, so process and measurement noise stay independent.

Dynamics (DESIGN.md §5.5, exact kinematics of :mod:`fusion.model.deltas`):

    d/dt Δv_b = Exp(δθ) R_μb (f̃_μ − b_a) − f_b − α_b × l − ω_b × (ω_b × l) − ω_b × Δv_b
    d/dt s    = Δv_b − ω_b × s

Measurements per GX3 sample: the gyro motion delta, exact with the flex (module
:mod:`fusion.model.deltas`),

    0 = Δv_b − (w × e − ω_b × r) + ν,   w = Exp(δθ) R_μb (ω̃_μ − b_g) − R_bwᵀ ω_ie,   e = Exp(δθ) r

and the spring-like prior that the pole's displacement is zero-mean: a pseudo-measurement
``0 = s + ν_s`` of variance ``σ_s² T_c/Δt`` at every sample — a stationary displacement of RMS
``σ_s`` and correlation time ``T_c/2`` carries that much information about its mean per sample
(spectral density ``σ_s² T_c`` at low frequency). ``T_c`` from the pole's physics: a damped
resonator's own flex has almost no low-frequency power (``S(0) = 4ζσ²/ω_n``, under 0.03 s × σ²
for 1–5 Hz and ζ ≥ 0.03), so what the prior must leave room for is the quasi-static sag the
vehicle's slow motion forces (gravity through its pitch and roll, centripetal force in turns,
``u/ω_n²``: ~0.07° at 1 Hz in the truth simulator, following 0.05–0.3 Hz oscillations and 30 s
turns). With ``T_c`` = 1 s the displacement's error is 1.3 times its σ at 1 Hz, where that sag
is largest, and below its σ at 3–5 Hz; the earlier 10 s made the mean displacement — the tilt
against accelerometer bias — several times less certain than it is (and the Δv less accurate,
by up to 11 % on 0.5° at 3 Hz). Frozen Jacobians (at zero flex, level trim
and rest): ``∂Δv̇/∂s = −[f̄×][r×]/|r|²`` (gravity through the tilt, ``f̄ = [0, 0, −g]``),
``∂Δv̇/∂δb_a = −R_μb``, ``∂ṡ/∂Δv = I``, gyro row ``H = [I, 0, −[r×] R_μb, 0]``; the rest of each
term is evaluated at the linearisation point (:mod:`fusion.filters.model`). Noise: accelerometer
and PHINS specific-force white noise into Δv, bias intensities (:class:`fusion.model.noise.ImuNoise`)
with reversion to the prior over ``2σ_prior²/q``, ``R_g = (N_g² + N_ph²)/Δt · [r×][r×]ᵀ + σ_floor² I`` (plus
the unresolved-motion jitter the monitor estimates, :mod:`fusion.filters.model`).

Linearisation error in the reported covariance: the gyro delta's along-pole component,
``(w × e)·r̂ = (w × s)·r̂ ≈ −|r| w·δθ``, is second order in the flex and is taken whole at the
linearisation point (the frozen ``H`` has no ``s`` column); an error ``δs`` of that point leaves
``δs·(r̂ × w)`` in it — with 0.5° of flex at 1 Hz (``|w| ≈ 0.06 rad/s``) and the slowly resolved
tilt against accelerometer bias (``δs`` of mm), a few tenths of mm/s, time-correlated (the
flex frequency, modulating an almost constant ``δs``), which no white floor covers and the
along-pole Δv passes straight on. :meth:`FullModel.linearisation_cov` adds its variance
``(r̂ × w)ᵀ P_s (r̂ × w) r̂ r̂ᵀ`` (``P_s`` the linearisation point's covariance: the forward
estimate's, or the prior's at zero) to the reported Δv covariance, forward and smoothed
(the cross-pole components carry the same error under a gyro noise some 40 × larger, which
the filter averages; the estimate itself is unchanged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calib.frames import skew
from fusion.errors import FusionError
from fusion.filters.model import LinearModel, across
from fusion.filters.seed import GRAVITY_MPS2, bias_time_constant
from fusion.model.inputs import FusionInputs, Geometry
from fusion.model.noise import ImuNoise
from fusion.rowwise import cross, cross_matrix_t, matvec_t, quat_matrix, rotate_by, tilt_from_displacement

__all__ = ["FLEX_PRIOR_FLOOR_RAD", "FLEX_PRIOR_MARGIN", "FullModel", "FullOptions", "identify_flex_tilt_rms",
           "rigid_specific_force"]

FLEX_PRIOR_MARGIN = 1.5
"""Identified prior: this many times the flex tilt RMS the gyros show (:func:`identify_flex_tilt_rms`)."""
FLEX_PRIOR_FLOOR_RAD = math.radians(0.005)
"""…and at least this: a sag the regression of :func:`_sag_variance` cannot tell from its noise (0.002–0.003°
on the simulated rigid dives of bench/RESULTS.md ``motion``)."""
HIGHPASS_HZ = 0.2
"""Corner of the high-pass that takes the gyro-integrated tilt's drift away, Hz."""

SLICES = {"dv": slice(0, 3), "s": slice(3, 6), "bg": slice(6, 9), "ba": slice(9, 12)}


@dataclass(frozen=True)
class FullOptions:
    """Tuning of the full model.

    flex_tilt_rms_rad : expected RMS flex tilt |δθ| of the pole (prior; generous by default — offline,
        :func:`fusion.filters.iter_offline` identifies it from the data instead when no options are
        given, :func:`identify_flex_tilt_rms`).
    flex_correlation_s : ``T_c`` of the displacement prior, s (its low-frequency spectral density over
        ``σ_s²``; module docstring).
    floor_mps : measurement-noise floor σ_floor per sample, m/s: the along-pole component of the
        gyro delta is second order (``(w × s)·r̂``) and known only to ~0.1 mm/s, an error
        correlated over seconds; as white noise at the GX3 rate that is ~0.3 mm/s per sample (the
        part from the linearisation point's error is carried apart, :meth:`FullModel.linearisation_cov`).
    earth_rate : model the earth rate when the geometry has a latitude (DESIGN.md §5.7).
    """

    flex_tilt_rms_rad: float = math.radians(0.5)
    flex_correlation_s: float = 1.0
    floor_mps: float = 3e-4
    earth_rate: bool = True

    def __post_init__(self):
        for name in ("flex_tilt_rms_rad", "flex_correlation_s", "floor_mps"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise FusionError(f"full-model option {name} must be positive, got {value!r}")


def identify_flex_tilt_rms(inputs: FusionInputs, geometry: Geometry, noise: ImuNoise) -> float:
    """The pole's flex tilt RMS |δθ| (rad) as the gyros and gravity show it, for the displacement prior.

    Above :data:`HIGHPASS_HZ` (the pole's modes): the relative rate ``R_μb (ω̃_μ − b_g) − ω_b``
    across the pole (b) is the flex rate (DESIGN.md §5.6); integrated and high-passed there (a
    second-order Butterworth run forward and back) it is the flex tilt above that frequency, whose
    variance, less what the gyro and PHINS rate noise put there (``N²/(4 f_hp)`` per axis for the
    integral of white noise of density N through that high-pass), is the flex's. Below it (the
    quasi-static sag the vehicle's slow motion forces, ``u/ω_n²``): :func:`_sag_variance`, from
    gravity. Returns ``max(FLEX_PRIOR_MARGIN × √(sum), FLEX_PRIOR_FLOOR_RAD)``.

    With the configured 0.5° a stiff pole's displacement prior is ten times too wide, and the
    1-minute mean tilt — traded against the accelerometer bias, which has the same signature —
    is known only to ~0.02°. A fixed floor of 0.05° for the sag the gyros cannot see (issue 15)
    still left the Δv filter a tilt error of 1e-4 rad on a rigid pole: through gravity 0.7 mm/s
    of Δv error at 0.1–1 Hz on the NMEA dive with a clean PHINS velocity, where the rigid-body
    formula has 0.31 (bench/RESULTS.md ``motion``). With the sag measured instead (the prior then
    at the floor) it is 0.33 (polecal's blended velocity 0.40–0.44), and the rigid Std Bin and
    NMEA dives' total error falls from 1.04 to 0.90 and from 1.89 to 1.60 mm/s; the flexing worlds'
    priors are set by their modes and do not move.
    """
    from scipy.signal import butter, filtfilt

    t = inputs.t_s
    if len(t) < 64:
        return FullOptions().flex_tilt_rms_rad
    dt = float(np.median(np.diff(t)))
    rel = (inputs.omega_mu_radps - geometry.gyro_bias_radps) @ geometry.R_mu_b.T - inputs.omega_b_radps
    axis = geometry.pole_m / np.linalg.norm(geometry.pole_m)
    rel = _across(rel, axis)
    tilt = np.cumsum(rel, axis=0) * dt
    b, a = butter(2, HIGHPASS_HZ * 2.0 * dt, btype="highpass")
    tilt = filtfilt(b, a, tilt, axis=0)
    var = _mean_square(tilt, dt)
    n2 = noise.gyro_white_radps_rthz**2 + noise.phins_gyro_white_radps_rthz**2
    var_noise = 2.0 * n2 / (4.0 * HIGHPASS_HZ)  # two axes across the pole
    var_sag = _sag_variance(inputs, geometry, axis, dt)
    return max(FLEX_PRIOR_MARGIN * math.sqrt(max(var - var_noise, 0.0) + var_sag), FLEX_PRIOR_FLOOR_RAD)


def _across(x: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """The part of the rows of ``x`` (N, 3) across the unit vector ``axis`` (3,)."""
    return x - (x @ axis)[:, None] * axis


def _tip_specific_force(chunk: FusionInputs, geometry: Geometry) -> np.ndarray:
    """The GX3's specific force (N, 3) m/s² in b through the unflexed mount, its configured bias removed."""
    return (chunk.f_mu_mps2 - geometry.accel_bias_mps2) @ geometry.R_mu_b.T


def rigid_specific_force(chunk: FusionInputs, lever_arm_m: np.ndarray) -> np.ndarray:
    """``f_b + α_b × l + ω_b × (ω_b × l)`` (N, 3) m/s², b: the specific force at the lever arm ``l``
    (3,) m of a rigid vehicle (DESIGN.md §5.5), written ``α × l + ω (ω·l) − l |ω|²``."""
    w_b, lever = chunk.omega_b_radps, lever_arm_m
    return chunk.f_b_mps2 + chunk.alpha_b_radps2 @ cross_matrix_t(lever) + w_b * (w_b @ lever)[:, None] \
        - np.einsum("ij,ij->i", w_b, w_b)[:, None] * lever


def _sag_variance(inputs: FusionInputs, geometry: Geometry, axis: np.ndarray, dt: float) -> float:
    """Variance, rad² (sum of the axes across the pole ``axis``), of the pole's tilt below
    :data:`HIGHPASS_HZ`: the quasi-static sag ``δθ = u/ω_n²`` under the angular load ``u`` the
    vehicle's slow motion puts on the pole (:func:`_pole_load`), with ``1/ω_n²`` measured from gravity.

    Gravity shows the tilt: the GX3's specific force in b, ``f`` (its configured bias removed),
    against a rigid vehicle's, ``f_r`` (:func:`rigid_specific_force`), both low-passed there
    (second-order Butterworth, forward and back, before any product: the modes' tip acceleration
    would rectify), is ``−δθ × f ≈ f − f_r`` (DESIGN.md §5.5: the GX3 sees ``Exp(−δθ) f``), so
    ``δθ ≈ (f − f_r) × f/|f|²`` across ``f`` — only that part: the tilt about gravity is unseen
    (of a level pole's two axes, one).
    ``1/ω_n²`` is the least-squares gain of that seen tilt on the same part of ``u`` (clipped at
    ≥ 0); the sag is that gain times all of ``u``, both axes. A regression, not a mean square: the
    accelerometer's and the PHINS' noise, uncorrelated with the load, leave the gain unbiased (a
    rigid pole's is ~0), and the axis gravity cannot see gets the sag its load gives it (the
    vehicle's turns bend a level pole about the vertical). A straight line in time is taken out of
    both: the accelerometer bias's error and its drift have the tilt's signature."""
    from scipy.signal import butter, filtfilt

    b, a = butter(2, HIGHPASS_HZ * 2.0 * dt)
    t = inputs.t_s - inputs.t_s[0]

    def slow(x: np.ndarray) -> np.ndarray:
        x = filtfilt(b, a, x, axis=0)
        return x - np.polynomial.polynomial.polyval(t, np.polynomial.polynomial.polyfit(t, x, 1)).T

    f_tip = _tip_specific_force(inputs, geometry)
    f_slow = filtfilt(b, a, f_tip, axis=0)
    f2 = np.einsum("ij,ij->i", f_slow, f_slow)[:, None]
    residual = slow(f_tip - rigid_specific_force(inputs, geometry.lever_arm_m))
    tilt = _across(cross(residual, f_slow) / f2, axis)
    load = slow(_pole_load(inputs, geometry))
    load_seen = _across(load - f_slow * np.einsum("ij,ij->i", f_slow, load)[:, None] / f2, axis)  # ⟂ f, ⟂ pole
    den = float(np.sum(load_seen * load_seen))
    gain = max(float(np.sum(tilt * load_seen)) / den, 0.0) if den > 0.0 else 0.0
    return gain**2 * _mean_square(load, dt)


def _pole_load(inputs: FusionInputs, geometry: Geometry) -> np.ndarray:
    """Angular load (N, 3), rad/s², b, across the pole ``r = l − p`` hinged at the pivot ``p``
    (DESIGN.md §5.6): ``u = −r × f_p/|r|² − α_⊥ − (ω·r)(r × ω)/|r|²``, with ``f_p = f_b + α × p +
    ω × (ω × p)`` the specific force at the pivot, from the PHINS (ω_b, α_b, f_b). The pole's
    deflection ``θ̈ + 2ζω_n θ̇ + ω_n² θ = u`` is ``u/ω_n²`` well below its mode."""
    r = geometry.pole_m
    r2 = float(r @ r)
    along = r / math.sqrt(r2)
    w, alpha = inputs.omega_b_radps, inputs.alpha_b_radps2
    f_p = rigid_specific_force(inputs, geometry.pivot_m)
    r_rows = np.broadcast_to(r, w.shape)
    return -cross(r_rows, f_p) / r2 - _across(alpha, along) - (w @ r)[:, None] * cross(r_rows, w) / r2


def _mean_square(tilt: np.ndarray, dt: float) -> float:
    """Σ over axes of the mean square of ``tilt`` (N, 3), rad², without the start and end transients
    of a filter at :data:`HIGHPASS_HZ`."""
    edge = min(len(tilt) // 4, int(round(1.0 / (HIGHPASS_HZ * dt))))
    return float(np.sum(np.mean(tilt[edge:len(tilt) - edge] ** 2, axis=0)))


class FullModel:
    """The full model (module docstring) for ``geometry``, ``noise`` and the nominal GX3 step ``dt`` s."""

    name = "full"
    linearisation_states = "s"
    """The states whose linearisation-point error :meth:`linearisation_cov` carries."""

    def __init__(self, geometry: Geometry, noise: ImuNoise, dt: float, options: FullOptions | None = None):
        self.options = options = options or FullOptions()
        self.geometry = g = geometry if options.earth_rate else geometry.replace(latitude_deg=None)
        self.noise = noise
        self.R_mu_b = R = g.R_mu_b
        self.pole = r = g.pole_m
        self.lever = g.lever_arm_m
        r2 = float(r @ r)
        Lr = skew(r)
        f_bar = np.array([0.0, 0.0, -GRAVITY_MPS2])
        self.C_s = -skew(f_bar) @ Lr / r2
        tau_g = bias_time_constant(g.gyro_bias_sigma_radps, noise.gyro_bias_intensity)
        tau_a = bias_time_constant(g.accel_bias_sigma_mps2, noise.accel_bias_intensity)
        F = np.zeros((12, 12))
        F[0:3, 3:6] = self.C_s
        F[0:3, 9:12] = -R
        F[3:6, 0:3] = np.eye(3)
        F[6:9, 6:9] = -np.diag(1.0 / tau_g)
        F[9:12, 9:12] = -np.diag(1.0 / tau_a)
        q_dv = noise.accel_white_mps2_rthz**2 + noise.phins_accel_white_mps2_rthz**2
        Qc = np.diag(np.concatenate([np.full(3, q_dv), np.full(3, 1e-14), np.full(3, noise.gyro_bias_intensity),
                                     np.full(3, noise.accel_bias_intensity)]))
        H = np.zeros((6, 12))
        H[0:3, 0:3] = np.eye(3)
        H[0:3, 6:9] = -Lr @ R
        H[3:6, 3:6] = np.eye(3)
        var_g = (noise.gyro_white_radps_rthz**2 + noise.phins_gyro_white_radps_rthz**2) / dt
        self.sigma_s = options.flex_tilt_rms_rad * math.sqrt(r2) / math.sqrt(2.0)  # per axis
        Rm = np.zeros((6, 6))
        Rm[0:3, 0:3] = var_g * (Lr @ Lr.T) + options.floor_mps**2 * np.eye(3)
        Rm[3:6, 3:6] = self.sigma_s**2 * options.flex_correlation_s / dt * np.eye(3)
        P0 = np.diag(np.concatenate([np.full(3, 100.0), np.full(3, self.sigma_s**2), g.gyro_bias_sigma_radps**2,
                                     g.accel_bias_sigma_mps2**2]))
        self.linear = LinearModel("full", F, Qc, H, Rm, P0, dt, across(r, 6), SLICES, 6, 3)

    def prepare(self, chunk: FusionInputs) -> dict[str, np.ndarray]:
        """The parts of :meth:`inputs` that do not depend on the linearisation point (reused by
        every pass over the chunk)."""
        g, R, r, lever = self.geometry, self.R_mu_b, self.pole, self.lever
        w_b = chunk.omega_b_radps
        w = (chunk.omega_mu_radps - g.gyro_bias_radps) @ R.T
        if g.latitude_deg is not None:
            w = w - matvec_t(quat_matrix(chunk.q_b_to_w), g.earth_rate_ned_radps)
        return {"w": w, "f_tip": _tip_specific_force(chunk, g), "rigid": rigid_specific_force(chunk, lever),
                "wb_r": w_b @ cross_matrix_t(r)}

    def inputs(self, chunk: FusionInputs, x_lin: np.ndarray | None = None,
               prepared: dict[str, np.ndarray] | None = None) -> tuple[np.ndarray, None, np.ndarray]:
        """Input rates ``u`` (N, 12) and measurements ``y`` (N, 6) at the linearisation point
        ``x_lin`` (N, 12) (default: zero — no flex, prior biases, Δv = 0); ``prepared``: the
        output of :meth:`prepare` for the chunk."""
        R, r = self.R_mu_b, self.pole
        pre = prepared if prepared is not None else self.prepare(chunk)
        n = len(chunk)
        w_b = chunk.omega_b_radps
        f_tip, w = pre["f_tip"], pre["w"]
        u = np.zeros((n, 12))
        y = np.zeros((n, 6))
        if x_lin is None:
            e = r
        else:
            dv, s, dbg, dba = x_lin[:, 0:3], x_lin[:, 3:6], x_lin[:, 6:9], x_lin[:, 9:12]
            f_tip, w, e = rotate_by(tilt_from_displacement(s, r), f_tip - dba @ R.T, w - dbg @ R.T, r)
            u[:, 0:3] = -cross(w_b, dv) - s @ self.C_s.T + dba @ R.T
            u[:, 3:6] = -cross(w_b, s)
            y[:, 0:3] = dbg @ (R.T @ cross_matrix_t(r))  # (R δb_g) × r = −r × (R δb_g)
        u[:, 0:3] += f_tip - pre["rigid"]
        y[:, 0:3] += cross(w, e) - pre["wb_r"]
        return u, None, y

    def linearisation_rows(self, chunk: FusionInputs) -> tuple[np.ndarray, np.ndarray]:
        """The pole axis ``r̂`` (3,) and ``r̂ × w`` (N, 3), rad/s, b, of :meth:`linearisation_cov`
        (``w`` the GX3 rate in b; the earth rate, 7e-5 rad/s, left out)."""
        axis = self.pole / np.linalg.norm(self.pole)
        w = (chunk.omega_mu_radps - self.geometry.gyro_bias_radps) @ self.R_mu_b.T
        return axis, cross(np.broadcast_to(axis, w.shape), w)

    def linearisation_cov(self, chunk: FusionInputs, cov_s: np.ndarray) -> np.ndarray:
        """Δv covariance (N, 3, 3), m²/s², b, that an error of covariance ``cov_s`` ((N, 3, 3) or
        (3, 3), m², b) in the linearisation point's displacement leaves in the along-pole gyro
        motion delta (module docstring): ``(r̂ × w)ᵀ P_s (r̂ × w) r̂ r̂ᵀ``."""
        axis, c = self.linearisation_rows(chunk)
        if cov_s.ndim == 2:
            var = np.einsum("ni,ij,nj->n", c, cov_s, c)
        else:
            var = np.einsum("ni,nij,nj->n", c, cov_s, c)
        return var[:, None, None] * np.outer(axis, axis)

    def state_parts(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Physical quantities of states ``x`` (N, 12): Δv, displacement, tilt, absolute biases."""
        g = self.geometry
        s = x[:, 3:6]
        return {"dv": x[:, 0:3], "gyro_bias": g.gyro_bias_radps + x[:, 6:9],
                "accel_bias": g.accel_bias_mps2 + x[:, 9:12], "displacement": s,
                "tilt": tilt_from_displacement(s, self.pole)}
