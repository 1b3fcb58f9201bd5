"""Fast row-wise quaternion algebra for the simulator's hot loops.

Same conventions as :mod:`calib.frames` (scalar-first ``[w, x, y, z]``, ``q_ab`` maps
coordinates in a to b, ``q_ac = q_bc ⊗ q_ab``); plain numpy on (N, 4) arrays, a few times
faster than building scipy ``Rotation`` objects for millions of rows. The tests check these
against :mod:`calib.frames`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["apply", "apply_t", "canonical", "conj", "from_euler", "from_rotvec", "matrix", "mul", "rotate",
           "rotate_inv"]


def from_euler(roll: np.ndarray, pitch: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """``q_bw`` (N, 4) with ``R_bw = Rz(heading) Ry(pitch) Rx(roll)`` (rad)."""
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    ch, sh = np.cos(0.5 * heading), np.sin(0.5 * heading)
    cpch, spsh, spch, cpsh = cp * ch, sp * sh, sp * ch, cp * sh
    return np.stack([cr * cpch + sr * spsh, sr * cpch - cr * spsh,
                     cr * spch + sr * cpsh, cr * cpsh - sr * spch], axis=-1)


def from_rotvec(v: np.ndarray) -> np.ndarray:
    """Quaternion (N, 4) of rotation vectors ``v`` (N, 3) rad (SO(3) Exp)."""
    angle = np.sqrt(np.einsum("ij,ij->i", v, v))
    half_sinc = 0.5 * np.sinc(angle / (2.0 * np.pi))  # sin(θ/2)/θ, finite at θ = 0
    return np.concatenate([np.cos(0.5 * angle)[:, None], v * half_sinc[:, None]], axis=-1)


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` (N, 4): rotation ``R(a) R(b)`` (``b`` first); (4,) broadcasts."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def conj(q: np.ndarray) -> np.ndarray:
    """Inverse rotation of unit quaternions ``q`` (..., 4)."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q) v`` (N, 3) for unit ``q`` (N, 4) or (4,) and ``v`` (N, 3) or (3,)."""
    w = q[..., :1]
    u = q[..., 1:]
    u0, u1, u2 = u[..., 0], u[..., 1], u[..., 2]
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    t = 2.0 * np.stack([u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0], axis=-1)
    t0, t1, t2 = t[..., 0], t[..., 1], t[..., 2]
    return v + w * t + np.stack([u1 * t2 - u2 * t1, u2 * t0 - u0 * t2, u0 * t1 - u1 * t0], axis=-1)


def rotate_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q)ᵀ v`` (N, 3)."""
    return rotate(conj(q), v)


def canonical(q: np.ndarray) -> np.ndarray:
    """``q`` normalised, with non-negative scalar part (N, 4)."""
    q = q / np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    return np.where(q[:, :1] < 0.0, -q, q)


def matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of unit quaternions ``q`` (N, 4): apply one many times."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 0, 2] = 1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)
    r[:, 1, 0], r[:, 1, 1], r[:, 1, 2] = 2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)
    r[:, 2, 0], r[:, 2, 1], r[:, 2, 2] = 2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)
    return r


def apply(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R v`` (N, 3) for matrices ``r`` (N, 3, 3) and vectors ``v`` (N, 3) or (3,)."""
    return np.einsum("nij,nj->ni", r, np.broadcast_to(v, (len(r), 3)))


def apply_t(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``Rᵀ v`` (N, 3)."""
    return np.einsum("nji,nj->ni", r, np.broadcast_to(v, (len(r), 3)))
