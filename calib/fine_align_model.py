"""Rate-matching residuals and their analytic Jacobian for fine alignment (DESIGN.md §5.2).

Model, per PHINS interval ``k = [t_s,k, t_e,k]`` (PHINS time):

    ω̄_μ,k(τ, ε) = R_bμ · ω_b,k + b_g + noise

* ``ω_b,k`` (3,) rad/s, b: mean body rate over the interval from PHINS attitude
  (:func:`calib.rates.rates_from_attitude`), plus the earth rate ``R_bwᵀ ω_ie`` when the
  latitude is known (DESIGN.md §5.7);
* ``ω̄_μ,k`` (3,) rad/s, μ: mean GX3 rate over the same interval mapped into GX3 time,
  ``[a_k, b_k] = t_gx3(t_s,k), t_gx3(t_e,k)`` (:class:`calib.rates.RateIntegral`);
* time model ``t_gx3 = t_ref − τ + (1 + ε)(t_phins − t_ref)``: at the reference epoch
  ``t_ref`` (PHINS time) adding ``τ`` to a GX3 time gives the PHINS time; ``ε`` > 0 when the
  GX3 clock runs fast (it counts ``1 + ε`` GX3 seconds per PHINS second);
* rotation ``R_bμ = R_anchor · Exp(φ)``: ``φ`` (3,) rad is a right perturbation, a rotation
  vector in the body frame b.

The time enters linearised about a point ``(τ₀, ε₀)``, where the GX3 means are integrated
exactly (delta-angle matching):

    ω̄_μ,k(τ, ε) ≈ ω̄_μ,k(τ₀, ε₀) − ᾱ_k (τ − τ₀) + ᾱ_k (t_mid,k − t_ref)(ε − ε₀),

with ``ᾱ_k = R_anchor α_b,k`` the angular acceleration predicted from the *smoothed* PHINS
rates. The exact shift derivative ``∂ω̄/∂τ = −(ω(b) − ω(a))/(b − a)`` differences two single
gyro samples: at 100 Hz against 20 Hz intervals its noise is several times its signal, and
with it both the Gauss–Newton curvature and the cost itself (through the edge phase against
the sample grid, which changes the noise variance of each mean) pull τ and ε off the truth;
a derivative smoothed from the GX3 itself still shares noise with the means and makes the
re-linearisation converge slowly. The PHINS-based one is independent of the GX3 noise. The
caller re-linearises at the new ``(τ, ε)`` until the step vanishes, which solves
``Jᵀ ψ(r) = 0`` at the exactly integrated means.

Optionally the quasi-static pole flex (:func:`flex_term`) adds ``c u_k`` to ``ω_b,k``, with
``c`` the pole's compliance (rad per m/s²).

Parameters ``x = [φ_x, φ_y, φ_z, b_x, b_y, b_z, τ, ε_ppm, c]`` (rad, rad/s, s, 1e-6, rad per
m/s²), without τ, ε when the time is fixed and without c when flex is left out. Residuals
``r_k = W (R_bμ (ω_b,k + c u_k) + b_g − ω̄_μ,k)``, whitened by ``W = diag(1/σ_μ)``, flattened
to (3K,) interval by interval — or, with a ``whitener`` (:mod:`calib.fine_align_spectrum`,
DESIGN.md §5.9), by the spectral whitening of the residual's measured spectrum: the residual
vector is then ``W(f) r`` on the regular PHINS grid, (3n,) slot by slot, and the Jacobian the
same filter applied to each column (generalised least squares).
"""

from __future__ import annotations

import copy

import numpy as np

from calib.frames import skew
from calib.rates import RateIntegral, smoothed_rate_derivative

__all__ = ["FLEX", "PARAMETER_NAMES", "TIME", "RateMatchModel", "exp_so3", "flex_term", "right_jacobian_so3"]

PARAMETER_NAMES = ("rot_x_rad", "rot_y_rad", "rot_z_rad", "bias_x_radps", "bias_y_radps", "bias_z_radps",
                   "time_offset_s", "clock_skew_ppm", "flex_compliance_rad_per_mps2")
TIME, FLEX = 6, 8
"""Indices of τ (then ε) and of the flex compliance in :data:`PARAMETER_NAMES`."""
PPM = 1e-6


def exp_so3(phi) -> np.ndarray:
    """Rotation matrix ``Exp(φ)`` (3, 3) of rotation vector ``φ`` (3,) rad (Rodrigues)."""
    phi = np.asarray(phi, dtype=float)
    theta = float(np.linalg.norm(phi))
    K = skew(phi)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(theta) / theta * K + (1.0 - np.cos(theta)) / theta**2 * K @ K


def right_jacobian_so3(phi) -> np.ndarray:
    """Right Jacobian ``J_r(φ)`` (3, 3): ``Exp(φ + δ) ≈ Exp(φ) Exp(J_r(φ) δ)``."""
    phi = np.asarray(phi, dtype=float)
    theta = float(np.linalg.norm(phi))
    K = skew(phi)
    if theta < 1e-5:
        return np.eye(3) - 0.5 * K + K @ K / 6.0
    return (np.eye(3) - (1.0 - np.cos(theta)) / theta**2 * K
            + (theta - np.sin(theta)) / theta**3 * K @ K)


class RateMatchModel:
    """Residuals and Jacobian of the rate model above, for :func:`scipy.optimize.least_squares`.

    Parameters
    ----------
    gyro : GX3 rates (rad/s, μ) against GX3 time.
    t_start, t_end : (K,) s, PHINS time of each interval's edges.
    omega_b : (K, 3) rad/s, b, interval-mean PHINS body rates (earth rate included if used).
    alpha_b : (K, 3) rad/s², b, smoothed angular acceleration from the PHINS rates.
    R_anchor : (3, 3) rotation ``R_bμ`` that ``φ`` perturbs.
    t_ref : s, PHINS-time reference epoch of the time model.
    sigma_mu : (3,) rad/s, noise of the residual per μ axis (whitening).
    time0 : ``(τ₀ s, ε₀ ppm)``, the linearisation point (or the fixed time model).
    estimate_time : estimate ``τ, ε`` or keep ``time0``.
    flex_u : (K, 3) rad/s per (rad per m/s²), b, the pole-flex term per unit compliance
        (:func:`flex_term`), or None to leave flex out.
    whitener : :class:`calib.fine_align_spectrum.ResidualWhitener` of these intervals, or None
        for the per-axis weights alone.

    The free parameters are those of :data:`PARAMETER_NAMES` in use, in that order.
    """

    def __init__(self, gyro: RateIntegral, t_start, t_end, omega_b, alpha_b, R_anchor,
                 t_ref: float, sigma_mu, time0: tuple[float, float], estimate_time: bool = True,
                 flex_u=None, whitener=None):
        self.gyro = gyro
        self.t_ref = float(t_ref)
        self.rel_start = np.asarray(t_start, dtype=float) - self.t_ref
        self.rel_end = np.asarray(t_end, dtype=float) - self.t_ref
        self.rel_mid = 0.5 * (self.rel_start + self.rel_end)
        self.omega_b = np.asarray(omega_b, dtype=float)
        self.flex_u = None if flex_u is None else np.asarray(flex_u, dtype=float)
        self.R_anchor = np.asarray(R_anchor, dtype=float)
        self.weights = 1.0 / np.asarray(sigma_mu, dtype=float)
        self.time0 = (float(time0[0]), float(time0[1]))
        self.estimate_time = estimate_time
        self.free = np.array([*range(6), *((TIME, TIME + 1) if estimate_time else ()),
                              *((FLEX,) if flex_u is not None else ())])
        self.n_params = self.free.size
        self.edges = self.gx3_edges(*self.time0)
        self.gyro_means = gyro.mean(*self.edges)
        self.alpha_b = np.asarray(alpha_b, dtype=float)
        self.alpha = self.alpha_b @ self.R_anchor.T
        self.whitener = whitener

    def with_anchor(self, R_anchor, sigma_mu) -> RateMatchModel:
        """The same linearisation (GX3 means at ``time0``) with a new anchor rotation and noise."""
        other = copy.copy(self)
        other.R_anchor = np.asarray(R_anchor, dtype=float)
        other.weights = 1.0 / np.asarray(sigma_mu, dtype=float)
        other.alpha = self.alpha_b @ other.R_anchor.T
        return other

    def pack(self, bias, time=None, flex: float = 0.0) -> np.ndarray:
        """Free-parameter vector with ``φ = 0`` (at the anchor), bias (3,), ``(τ, ε)`` (default time0), flex."""
        full = np.zeros(len(PARAMETER_NAMES))
        full[3:6] = bias
        full[TIME:TIME + 2] = self.time0 if time is None else time
        full[FLEX] = flex
        return full[self.free]

    def unpack(self, x) -> np.ndarray:
        """All parameters (len(PARAMETER_NAMES),): fixed time at ``time0``, flex 0 if not modelled."""
        full = np.zeros(len(PARAMETER_NAMES))
        full[TIME:TIME + 2] = self.time0
        full[self.free] = x
        return full

    def time_parameters(self, x) -> tuple[float, float]:
        """``(τ s, ε ppm)`` of parameter vector ``x``."""
        full = self.unpack(x)
        return float(full[TIME]), float(full[TIME + 1])

    def rotation(self, x) -> np.ndarray:
        """``R_bμ = R_anchor Exp(φ)`` (3, 3)."""
        return self.R_anchor @ exp_so3(np.asarray(x[:3], dtype=float))

    def gx3_edges(self, tau: float, skew_ppm: float) -> tuple[np.ndarray, np.ndarray]:
        """Interval edges in GX3 time (K,), (K,) s for offset ``τ`` (s) and skew (ppm)."""
        scale = 1.0 + skew_ppm * PPM
        origin = self.t_ref - tau
        return origin + scale * self.rel_start, origin + scale * self.rel_end

    def _body_rates(self, full) -> np.ndarray:
        """``ω_b + c u`` (K, 3) rad/s, b: what the GX3 turns at, in body axes."""
        return self.omega_b if self.flex_u is None else self.omega_b + full[FLEX] * self.flex_u

    def _rates_in_mu(self, full, R) -> np.ndarray:
        """``R (ω_b + c u)`` (K, 3) rad/s, μ, of all parameters ``full`` and their rotation ``R``."""
        return self._body_rates(full) @ R.T

    def rates_mu(self, x) -> np.ndarray:
        """``R_bμ (ω_b + c u)`` (K, 3) rad/s, μ: the vehicle's rates as the GX3 turns with them."""
        full = self.unpack(x)
        return self._rates_in_mu(full, self.rotation(full))

    def raw_residuals(self, x) -> np.ndarray:
        """Unwhitened residuals ``R_bμ (ω_b + c u) + b_g − ω̄_μ(τ, ε)`` (K, 3) rad/s, μ."""
        full = self.unpack(x)
        r = self._rates_in_mu(full, self.rotation(full)) + full[3:6] - self.gyro_means
        if self.estimate_time:
            tau, skew = full[TIME] - self.time0[0], (full[TIME + 1] - self.time0[1]) * PPM
            r += self.alpha * (tau - skew * self.rel_mid)[:, None]
        return r

    def residuals(self, x) -> np.ndarray:
        """Whitened residuals (3K,), or (3n,) with the spectral whitener."""
        if self.whitener is not None:
            return self.whitener.apply(self.raw_residuals(x)).ravel()
        return (self.raw_residuals(x) * self.weights).ravel()

    def raw_influence(self, J: np.ndarray) -> np.ndarray:
        """``(∂ whitened residual / ∂ raw residual)ᵀ J``: (K, 3, P) of a whitened Jacobian J (rows, P).

        The change of the normal equations' right side per unit raw-residual change on interval
        k and μ axis a — the influence of a disturbance there (the bias wander) on the estimate.
        """
        P = J.shape[1]
        if self.whitener is None:
            return J.reshape(-1, 3, P) * self.weights[None, :, None]
        columns = J.T.reshape(P, self.whitener.n, 3)
        return np.moveaxis(self.whitener.adjoint(columns), 0, -1)

    def _jacobian(self, x, time_columns) -> np.ndarray:
        """Whitened Jacobian (3K, n_params), built parameter-major (one contiguous row each)."""
        full = self.unpack(x)
        R = self.rotation(full)
        M = R @ right_jacobian_so3(full[:3])
        u = self._rates_in_mu(full, R).T.copy()  # R v, (3, K)
        J = np.zeros((len(PARAMETER_NAMES), u.shape[1], 3))
        for j in range(3):  # −R [v×] J_r e_j = −(R v) × (R J_r e_j) = m × (R v)
            m = M[:, j]
            J[j, :, 0] = m[1] * u[2] - m[2] * u[1]
            J[j, :, 1] = m[2] * u[0] - m[0] * u[2]
            J[j, :, 2] = m[0] * u[1] - m[1] * u[0]
        for j in range(3):
            J[3 + j, :, j] = 1.0
        if self.estimate_time:
            J[TIME], J[TIME + 1] = time_columns
        if self.flex_u is not None:
            J[FLEX] = self.flex_u @ R.T
        J = J[self.free]
        if self.whitener is not None:
            return self.whitener.apply(J).reshape(self.n_params, -1).T
        J *= self.weights
        return J.reshape(self.n_params, -1).T

    def jacobian(self, x) -> np.ndarray:
        """Analytic Jacobian (3K, n_params) of :meth:`residuals`.

        ``∂r/∂φ = −R_bμ [(ω_b + c u)×] J_r(φ)``, ``∂r/∂b_g = I``, ``∂r/∂τ = ᾱ``,
        ``∂r/∂ε = −ᾱ (t_mid − t_ref)`` (per ppm), ``∂r/∂c = R_bμ u``, all whitened.
        """
        return self._jacobian(x, (self.alpha, -PPM * self.alpha * self.rel_mid[:, None]))

    def jacobian_exact_time(self, x) -> np.ndarray:
        """Jacobian with the exact shift derivatives of the integrated means at ``time0``.

        ``∂r/∂τ = (ω(b) − ω(a))/(b − a)``, ``∂r/∂ε = −[(ω(b) − ω̄)(t_e − t_ref) +
        (ω̄ − ω(a))(t_s − t_ref)]/(b − a)`` (per ppm): noisy, but unbiased for the signal's, so
        ``Jᵀ J_exact`` is the curvature of the estimating equation in the covariance.
        """
        if not self.estimate_time:
            return self.jacobian(x)
        a, b = self.edges
        duration = (b - a)[:, None]
        w_a, w_b = self.gyro.rate(a), self.gyro.rate(b)
        mean = self.gyro_means
        columns = ((w_b - w_a) / duration,
                   -PPM * ((w_b - mean) * self.rel_end[:, None] + (mean - w_a) * self.rel_start[:, None]) / duration)
        return self._jacobian(x, columns)


def flex_term(pole_b, t_mid, gravity_b, omega_b, run, window_s: float) -> np.ndarray:
    """Rate of the quasi-static pole flex per unit compliance (K, 3), b (DESIGN.md §5.5–5.6, §6).

    A pole of length ``L`` along ``d̂`` (``pole_b``, pivot → Microstrain, m) with a tip mass
    and a bending spring of natural frequency ``ω_n`` tilts, well below resonance, by
    ``δθ = c T`` with ``c = −1/(L ω_n²)`` (rad per m/s²) and

        T = d̂ × Δf + L (α − (α·d̂) d̂) + L (ω·d̂)(d̂ × ω),

    the torque of the change ``Δf`` (gravity_b, (K, 3) m/s²) of the specific force at the pivot
    from its level value (the level sag belongs to the mount) — gravity, plus the linear
    acceleration when the PHINS velocity is given (:func:`calib.fine_align_data.phins_intervals`)
    —, of the angular acceleration α across
    the pole and of the centripetal term (ω = omega_b, rad/s). The GX3 then turns at
    ``ω_b + δθ̇`` in a frame tilted by ``δθ``: ``R_bμ Exp(−δθ)(ω_b + δθ̇) ≈
    R_bμ (ω_b + δθ̇ − δθ × ω_b)``. Returns ``u = Ṫ − T × ω_b`` (so that term is ``c u``), with

        Ṫ = d̂ × ḟ + L (α̇ − (α̇·d̂) d̂) + L [(α·d̂)(d̂ × ω) + (ω·d̂)(d̂ × α)].

    ``ḟ``, α and α̇ come from local quartic fits (:func:`calib.rates.smoothed_rate_derivative`,
    ``window_s``) within each gap-free ``run`` (K,) at the interval midpoints ``t_mid`` (K,) s.
    Their weight on the interval itself is (nearly) zero, so ``u`` does not share the noise
    of ``ω_b`` over that interval (an exact ``(f_k − f_k-1)/Δt`` would, through the same
    attitude samples, and bias ``c``). On a 2 m pole at 3 Hz a vehicle roll shows as a yaw
    rate of ~1 % of the roll rate — a 0.1° mount error if left out.
    """
    d = np.asarray(pole_b, dtype=float)
    length = float(np.linalg.norm(d))
    d = d / length
    omega_b = np.asarray(omega_b, dtype=float)
    gravity_rate, alpha, jerk = (np.empty_like(omega_b) for _ in range(3))
    run, t_mid = np.asarray(run), np.asarray(t_mid, dtype=float)
    for label in np.unique(run):
        sel = run == label
        t = t_mid[sel]
        gravity_rate[sel] = smoothed_rate_derivative(t, np.asarray(gravity_b)[sel], window_s, polyorder=4)
        alpha[sel] = smoothed_rate_derivative(t, omega_b[sel], window_s, polyorder=4)
        jerk[sel] = smoothed_rate_derivative(t, omega_b[sel], window_s, deriv=2, polyorder=4)

    def across(v):
        return v - np.outer(v @ d, d)

    spin = omega_b @ d
    torque = np.cross(d, gravity_b) + length * (across(alpha) + spin[:, None] * np.cross(d, omega_b))
    rate = np.cross(d, gravity_rate) + length * (
        across(jerk) + (alpha @ d)[:, None] * np.cross(d, omega_b) + spin[:, None] * np.cross(d, alpha))
    return rate - np.cross(torque, omega_b)
