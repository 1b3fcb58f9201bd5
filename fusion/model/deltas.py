"""Motion deltas: the Microstrain's velocity relative to the rigid-body prediction (report ch. 2).

Definition (report eq. 2.4, DESIGN.md §3): the Microstrain's NED velocity is

    v_μ,w = v_b,w + R_bw (ω_b × l + Δv_b)

so ``Δv_b = R_bwᵀ (v_μ,w − v_b,w) − ω_b × l`` (m/s, b) is what the pole's flex adds to the
motion of a rigidly mounted point at ``l`` (:func:`truth_delta_v` computes it from the
simulator's truth). With the pole pivoting about ``p`` (DESIGN.md §5.6), tip position
``p + e``, ``e = Exp(δθ) r``, ``r = l − p``:

    Δv_b = w × e − ω_b × r,    w = Exp(δθ) R_μb (ω̃_μ − b_g) − R_bwᵀ ω_ie

(``w`` the pole's own angular rate in b; ``ω_ie`` the earth rate, DESIGN.md §5.7). Rigid
(δθ = 0) this is the report's gyro delta, eq. 2.1–2.3 with ``r`` for ``l``
(:func:`gyro_delta_v`). Differentiating eq. 2.4 gives the accelerometer delta (eq. 2.7–2.10
completed, DESIGN.md §5.5; :func:`accel_delta_v_rate`):

    d/dt Δv_b = Exp(δθ) R_μb (f̃_μ − b_a) − f_b − α_b × l − ω_b × (ω_b × l) − ω_b × Δv_b

In NED the transport term disappears — ``d/dt (R_bw Δv_b) = R_bw (…)`` with the last term
dropped — which :func:`accel_delta_v` uses to integrate exactly.
"""

from __future__ import annotations

import numpy as np

from fusion.model.inputs import FusionInputs, Geometry
from fusion.rowwise import cross, matvec, matvec_t, quat_matrix, rotate_by, rotvec_matrix

__all__ = ["accel_delta_v", "accel_delta_v_rate", "earth_rate_body", "gyro_delta_v", "head_delta_v",
           "mu_world_velocity", "truth_delta_v"]


def earth_rate_body(R_bw: np.ndarray, geometry: Geometry) -> np.ndarray | None:
    """Earth rate ``R_bwᵀ ω_ie`` (N, 3) rad/s in b, or None when the geometry has no latitude."""
    w = geometry.earth_rate_ned_radps
    return None if w is None else matvec_t(R_bw, w)


def gyro_delta_v(omega_mu: np.ndarray, omega_b: np.ndarray, geometry: Geometry, *,
                 gyro_bias: np.ndarray | None = None, R_bw: np.ndarray | None = None,
                 tilt: np.ndarray | None = None) -> np.ndarray:
    """Gyro motion delta Δv_b (N, 3) m/s, b (module docstring; report eq. 2.1–2.3, DESIGN.md §5.6–5.7).

    omega_mu : (N, 3) rad/s, μ. omega_b : (N, 3) rad/s, b. gyro_bias : (3,) or (N, 3) rad/s, μ
    (default: the geometry's prior). R_bw : (N, 3, 3) attitude, needed for the earth rate when
    the geometry has a latitude. tilt : (N, 3) rad, b — flex tilt δθ (default 0: rigid pole).
    """
    bias = geometry.gyro_bias_radps if gyro_bias is None else gyro_bias
    w = (omega_mu - bias) @ geometry.R_mu_b.T
    r = geometry.pole_m
    e = np.broadcast_to(r, w.shape)
    if tilt is not None:
        flex = rotvec_matrix(tilt)
        w = matvec(flex, w)
        e = matvec(flex, r)
    if geometry.latitude_deg is not None:
        if R_bw is None:
            raise ValueError("gyro_delta_v needs R_bw when the geometry has a latitude (earth rate)")
        w = w - earth_rate_body(R_bw, geometry)
    return cross(w, e) - cross(omega_b, r)


def accel_delta_v_rate(f_mu: np.ndarray, f_b: np.ndarray, omega_b: np.ndarray, alpha_b: np.ndarray,
                       geometry: Geometry, *, accel_bias: np.ndarray | None = None,
                       tilt: np.ndarray | None = None, dv_b: np.ndarray | None = None) -> np.ndarray:
    """d/dt Δv_b (N, 3) m/s², b (DESIGN.md §5.5; report eq. 2.7–2.10 with every term).

    f_mu : (N, 3) m/s², μ. f_b : (N, 3) m/s², b (PHINS specific force). omega_b, alpha_b :
    (N, 3) rad/s, rad/s², b. accel_bias : (3,) or (N, 3) m/s², μ (default: the geometry's prior).
    tilt : (N, 3) rad flex tilt (default 0). dv_b : (N, 3) m/s for the transport term
    ``ω_b × Δv_b`` (default: left out).
    """
    bias = geometry.accel_bias_mps2 if accel_bias is None else accel_bias
    f_tip = (f_mu - bias) @ geometry.R_mu_b.T
    if tilt is not None:
        f_tip = matvec(rotvec_matrix(tilt), f_tip)
    lever = geometry.lever_arm_m
    out = f_tip - f_b - cross(alpha_b, lever) - cross(omega_b, cross(omega_b, lever))
    if dv_b is not None:
        out -= cross(omega_b, dv_b)
    return out


def accel_delta_v(inputs: FusionInputs, geometry: Geometry, *, accel_bias: np.ndarray | None = None,
                  tilt: np.ndarray | None = None, dv0_b: np.ndarray | None = None) -> np.ndarray:
    """Accelerometer-only Δv_b (N, 3) m/s, b: :func:`accel_delta_v_rate` integrated from ``dv0_b``
    (default 0) at the first sample, in NED (so the transport term is exact), trapezoidal rule."""
    R_bw = quat_matrix(inputs.q_b_to_w)
    rate = accel_delta_v_rate(inputs.f_mu_mps2, inputs.f_b_mps2, inputs.omega_b_radps, inputs.alpha_b_radps2,
                              geometry, accel_bias=accel_bias, tilt=tilt)
    from scipy.integrate import cumulative_trapezoid  # here: the fusion never calls it (0.3 s of import)

    dv_w = cumulative_trapezoid(matvec(R_bw, rate), inputs.t_s, axis=0, initial=0.0)
    if dv0_b is not None:
        dv_w += R_bw[0] @ np.asarray(dv0_b, dtype=float)
    return matvec_t(R_bw, dv_w)


def truth_delta_v(q_b_to_w: np.ndarray, vel_ned: np.ndarray, v_mu_ned: np.ndarray, omega_b: np.ndarray,
                  lever_arm: np.ndarray) -> np.ndarray:
    """``Δv_b = R_bwᵀ (v_μ,w − v_b,w) − ω_b × l`` (N, 3) m/s, b, from true attitude (N, 4), PHINS-centre
    and Microstrain NED velocities (N, 3) m/s, body rate (N, 3) rad/s and lever arm (3,) m."""
    return matvec_t(quat_matrix(q_b_to_w), v_mu_ned - vel_ned) - cross(omega_b, lever_arm)


def mu_world_velocity(R_bw: np.ndarray, vel_ned: np.ndarray, omega_b: np.ndarray, dv_b: np.ndarray,
                      lever_arm: np.ndarray) -> np.ndarray:
    """Report eq. 2.4: ``v_b,w + R_bw (ω_b × l + Δv_b)`` (N, 3) m/s, NED."""
    return vel_ned + matvec(R_bw, cross(omega_b, lever_arm) + dv_b)


def head_delta_v(dv_b: np.ndarray, omega_b: np.ndarray, pole: np.ndarray, head_pole: np.ndarray,
                 displacement: np.ndarray | None = None, tilt: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Motion delta of another point on the pole (the ADV head) from the Microstrain's.

    The pole is rigid and bends about the pivot without torsion (δθ ⟂ r): with ``e = Exp(δθ) r``
    the Microstrain's and ``e_a = Exp(δθ) r_a`` the head's position from the pivot, the flex rate
    across the pole is ``ω_⊥ = e × (Δv_b − ω_b × (e − r)) / |e|²``; along it, a torsion-free
    tilt still turns at ``−½ ((δθ × ω_⊥)·ê) ê`` (second order, from ``ω_f = J_l(δθ) δθ̇``), and
    ``Δv_a = ω_b × (e_a − r_a) + ω_f × e_a``.

    dv_b : (N, 3) m/s. omega_b : (N, 3) rad/s. pole ``r``, head_pole ``r_a`` : (3,) m, b, from the
    pivot. displacement : (N, 3) m, ``e − r`` (default 0); tilt : (N, 3) rad, δθ (needed with it).
    Returns Δv_a (N, 3) m/s and ``M = ∂Δv_a/∂Δv_b`` (N, 3, 3) (first order) for the covariance.
    """
    n = len(dv_b)
    if displacement is None:
        e = np.broadcast_to(pole, (n, 3))
        e_a = np.broadcast_to(head_pole, (n, 3))
        c = dv_b
    else:
        e, e_a = rotate_by(tilt, pole, head_pole)
        c = dv_b - cross(omega_b, e - pole)
    e2 = np.einsum("ij,ij->i", e, e)[:, None]
    omega_f = cross(e, c) / e2
    if displacement is not None:
        e_hat = e / np.sqrt(e2)
        omega_f = omega_f - 0.5 * np.einsum("ij,ij->i", cross(tilt, omega_f), e_hat)[:, None] * e_hat
    out = cross(omega_f, e_a)
    if displacement is not None:
        out += cross(omega_b, e_a - head_pole)
    # ω_f × e_a = −[e_a×][e×] c / |e|²  ⇒  M = −[e_a×][e×] / |e|² (a×(b×c) = b(a·c) − c(a·b)).
    ea_e = np.einsum("ij,ij->i", e_a, e)
    m = e[:, :, None] * e_a[:, None, :]
    m[:, 0, 0] -= ea_e
    m[:, 1, 1] -= ea_e
    m[:, 2, 2] -= ea_e
    return out, -m / e2[:, :, None]
