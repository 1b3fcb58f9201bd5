"""Rigid-body kinematics of points on the vehicle and on its pole (DESIGN.md §5.5–5.6).

A point at ``r(t)`` in b (m) — fixed, or moving with the pole flex — has NED velocity and
acceleration (``ω``, ``α`` the body rate and angular acceleration in b)::

    v = v_b + R_bw (ω×r + ṙ)
    a = a_b + R_bw (α×r + ω×(ω×r) + 2ω×ṙ + r̈)

A point on the pole: ``r = p + Exp(δθ)(r₀ − p)`` for its unflexed position ``r₀``, so with the
flex rates ``ω_f``, ``α_f`` (:func:`fusion.sim.flex.flex_rates`) and ``e = Exp(δθ)(r₀ − p)``:
``ṙ = ω_f×e``, ``r̈ = α_f×e + ω_f×(ω_f×e)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from fusion.sim import quat

__all__ = ["PolePoint", "cross", "dot", "point_motion", "pole_point"]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) (or broadcastable (3,)) arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product (N,) of (N, 3) arrays."""
    return np.einsum("ij,ij->i", a, b)


class PolePoint(NamedTuple):
    """A point on the pole in b: position (N, 3) m, velocity (N, 3) m/s, acceleration (N, 3) m/s²."""

    r: np.ndarray
    r_dot: np.ndarray
    r_ddot: np.ndarray


def pole_point(r_flex: np.ndarray, omega_f: np.ndarray, alpha_f: np.ndarray, pivot: np.ndarray,
               r0: np.ndarray) -> PolePoint:
    """Position and motion in b of the pole point whose unflexed position is ``r0`` (3,) m, b;
    ``r_flex`` (N, 3, 3) = Exp(δθ) as matrices."""
    e = quat.apply(r_flex, np.asarray(r0, dtype=float) - pivot)
    w_e = cross(omega_f, e)
    return PolePoint(pivot + e, w_e, cross(alpha_f, e) + cross(omega_f, w_e))


def point_motion(r_bw: np.ndarray, omega_b: np.ndarray, alpha_b: np.ndarray, vel_b_ned: np.ndarray,
                 accel_b_ned: np.ndarray, point: PolePoint) -> tuple[np.ndarray, np.ndarray]:
    """NED velocity (N, 3) m/s and acceleration (N, 3) m/s² of ``point`` (module docstring);
    ``r_bw`` (N, 3, 3) the attitude matrices."""
    r, rd, rdd = point
    w_r = cross(omega_b, r)
    vel = vel_b_ned + quat.apply(r_bw, w_r + rd)
    acc_b = cross(alpha_b, r) + cross(omega_b, w_r) + 2.0 * cross(omega_b, rd) + rdd
    return vel, accel_b_ned + quat.apply(r_bw, acc_b)
