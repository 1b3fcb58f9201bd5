"""Row-wise vector and rotation algebra on (N, 3) / (N, 3, 3) arrays for the estimators' hot paths.

Conventions as :mod:`calib.frames` (scalar-first ``q_ab`` maps a coordinates to b ones); plain
numpy, several times faster than building scipy ``Rotation`` objects for every chunk. The
tests check these against :mod:`calib.frames`.
"""

from __future__ import annotations

import numpy as np

from calib import frames

__all__ = ["cross", "cross_matrix_t", "diag_congruence", "matvec", "matvec_t", "quat_matrix", "quat_product",
           "rotate_by", "rotvec_matrix", "rotvec_quat", "slerp", "tilt_from_displacement"]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` row-wise, (N, 3) (either may be (3,))."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(np.shape(a), np.shape(b)))
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


def cross_matrix_t(a: np.ndarray) -> np.ndarray:
    """``M`` (3, 3) with ``v @ M = v × a`` for row vectors ``v`` (N, 3) and a constant ``a`` (3,)."""
    x, y, z = a
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotate_by(v: np.ndarray, *xs: np.ndarray) -> list[np.ndarray]:
    """``Exp(v) x`` (N, 3) for each ``x`` (N, 3) or (3,), rotation vectors ``v`` (N, 3) rad (Rodrigues,
    without building matrices: ``x + a v×x + b v×(v×x)``)."""
    theta2 = np.einsum("ij,ij->i", v, v)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)[:, None]
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / safe**2)[:, None]
    out = []
    for x in xs:
        vx = v @ cross_matrix_t(x) if np.ndim(x) == 1 else cross(v, x)
        out.append(x + a * vx + b * cross(v, vx))
    return out


def matvec(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R v`` (N, 3) for ``r`` (N, 3, 3) and ``v`` (N, 3) or (3,)."""
    return np.einsum("nij,nj->ni", r, np.broadcast_to(v, (len(r), 3)))


def matvec_t(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``Rᵀ v`` (N, 3)."""
    return np.einsum("nji,nj->ni", r, np.broadcast_to(v, (len(r), 3)))


def diag_congruence(A: np.ndarray, P: np.ndarray) -> np.ndarray:
    """diag(A P Aᵀ) (L, 3) for A (L, 3, 3) and P (3, 3) or (L, 3, 3): a covariance's variances in
    another frame."""
    return np.sum(np.matmul(A, P) * A, axis=2)


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of quaternions ``q`` (N, 4) (normalised here)."""
    q = q / np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[:, 0, 1] = 2.0 * (x * y - w * z)
    r[:, 0, 2] = 2.0 * (x * z + w * y)
    r[:, 1, 0] = 2.0 * (x * y + w * z)
    r[:, 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[:, 1, 2] = 2.0 * (y * z - w * x)
    r[:, 2, 0] = 2.0 * (x * z - w * y)
    r[:, 2, 1] = 2.0 * (y * z + w * x)
    r[:, 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return r


def rotvec_matrix(v: np.ndarray) -> np.ndarray:
    """``Exp(v)`` (N, 3, 3) of rotation vectors ``v`` (N, 3) rad (Rodrigues; exact, any angle)."""
    theta2 = np.einsum("ij,ij->i", v, v)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)            # sin θ / θ
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / safe**2)  # (1 − cos θ) / θ²
    # Exp(v) = I + a [v×] + b [v×]²,  [v×]² = v vᵀ − θ² I
    out = b[:, None, None] * (v[:, :, None] * v[:, None, :])
    diag = 1.0 - b * theta2
    out[:, 0, 0] += diag
    out[:, 1, 1] += diag
    out[:, 2, 2] += diag
    av = a[:, None] * v
    out[:, 0, 1] -= av[:, 2]
    out[:, 1, 0] += av[:, 2]
    out[:, 0, 2] += av[:, 1]
    out[:, 2, 0] -= av[:, 1]
    out[:, 1, 2] -= av[:, 0]
    out[:, 2, 1] += av[:, 0]
    return out


def tilt_from_displacement(s: np.ndarray, pole: np.ndarray) -> np.ndarray:
    """Flex tilt δθ (N, 3) rad, b: the smallest rotation taking the pole ``pole`` (3,) m to ``pole + s``.

    ``s`` (N, 3) m is the tip displacement; no torsion (δθ ⟂ pole); to first order
    δθ = pole × s / |pole|².
    """
    e = pole + s
    axis = -(e @ cross_matrix_t(pole))  # pole × e
    sin_angle = np.sqrt(np.einsum("ij,ij->i", axis, axis))
    cos_angle = e @ pole
    angle = np.arctan2(sin_angle, cos_angle)
    scale = np.where(sin_angle > 0.0, angle / np.where(sin_angle > 0.0, sin_angle, 1.0), 1.0 / float(pole @ pole))
    return axis * scale[:, None]


def rotvec_quat(v: np.ndarray) -> np.ndarray:
    """Quaternions (N, 4), scalar first, of rotation vectors ``v`` (N, 3) rad: ``(cos θ/2, sin(θ/2) v/θ)``
    (a value that is not a number gives NaN, not an error)."""
    theta = np.sqrt(np.einsum("ij,ij->i", v, v))
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    half_sinc = np.where(small, 0.5 - theta**2 / 48.0, np.sin(0.5 * safe) / safe)  # sin(θ/2)/θ
    return np.concatenate([np.cos(0.5 * theta)[:, None], half_sinc[:, None] * v], axis=1)


def quat_product(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton products ``p ⊗ q`` (N, 4) of scalar-first quaternions ``p``, ``q`` (N, 4)."""
    pw, pv = p[:, :1], p[:, 1:]
    qw, qv = q[:, :1], q[:, 1:]
    out = np.empty(np.broadcast_shapes(p.shape, q.shape))
    out[:, :1] = pw * qw - np.einsum("ij,ij->i", pv, qv)[:, None]
    out[:, 1:] = pw * qv + qw * pv + cross(pv, qv)
    return out


def slerp(t_knots: np.ndarray, q_knots: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Attitudes (N, 4), scalar first, at times ``t`` (N,) interpolated along the shortest rotation between
    the knots ``q_knots`` (M, 4) at increasing times ``t_knots`` (M,), M ≥ 2: ``q_k ⊗ Exp(u Log(q_k⁻¹ ⊗ q_{k+1}))``
    with ``u`` the fraction of the interval — what scipy's ``Slerp`` gives, without its Rotation
    objects (≈ 10× faster per window). ``t`` must lie within the knots' span."""
    t_knots = np.asarray(t_knots, dtype=float)
    q = np.asarray(q_knots, dtype=float)
    q = q / np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    t = np.asarray(t, dtype=float)
    k = np.clip(np.searchsorted(t_knots, t, side="right") - 1, 0, len(t_knots) - 2)
    u = (t - t_knots[k]) / (t_knots[k + 1] - t_knots[k])
    q0 = q[k]
    step = quat_product(frames.conjugate(q0), q[k + 1])
    step[step[:, 0] < 0.0] *= -1.0                       # the shortest way round: angle ≤ π
    sin_half = np.sqrt(np.einsum("ij,ij->i", step[:, 1:], step[:, 1:]))
    half = np.arctan2(sin_half, step[:, 0])
    ratio = np.where(sin_half > 1e-12, np.sin(u * half) / np.where(sin_half > 1e-12, sin_half, 1.0), u)
    part = np.empty_like(step)
    part[:, 0] = np.cos(u * half)
    part[:, 1:] = ratio[:, None] * step[:, 1:]
    return quat_product(q0, part)
