"""Frames and rotations: scalar-first quaternions on top of scipy's ``Rotation``.

Conventions (DESIGN.md §3):

* quaternions are scalar first, ``q = [w, x, y, z]``, arrays of shape ``(..., 4)``;
* ``q_ab`` maps a vector's coordinates in frame ``a`` to coordinates in frame ``b``:
  ``v_b = R(q_ab) @ v_a``; ``R_ab = R(q_ab)``;
* composition ``q_ac = q_bc ⊗ q_ab`` (:func:`compose`);
* attitude ``q_bw`` of the body ``b`` (forward–starboard–down) in the local-level world
  ``w`` (north–east–down) is built from roll, pitch, heading as ``R_bw = Rz(h) Ry(p) Rx(r)``
  (intrinsic ZYX), roll positive starboard-down, pitch positive bow-up, heading clockwise
  from north (all in rad);
* ``q`` and ``-q`` are the same rotation (report, end of 1.4.3); functions that return a
  quaternion return the one with ``w >= 0``.

Every function is vectorised: leading dimensions broadcast as scipy allows.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "angle_between",
    "canonical",
    "compose",
    "conjugate",
    "exp_map",
    "log_map",
    "matrix_to_quat",
    "quat_from_rph",
    "quat_to_matrix",
    "rotate",
    "rotation",
    "rph_from_quat",
    "skew",
]


def _as_quat_array(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape[-1] != 4:
        raise ValueError(f"a quaternion needs 4 components [w, x, y, z], got shape {q.shape}")
    return q


def rotation(q) -> Rotation:
    """scipy ``Rotation`` of scalar-first quaternion(s) ``q`` (4,) or (..., 4), flattened to (N,).

    scipy normalises the quaternions.
    """
    q = _as_quat_array(q)
    return Rotation.from_quat(q if q.ndim == 1 else q.reshape(-1, 4), scalar_first=True)


def _shape_back(values: np.ndarray, lead: tuple[int, ...], tail: tuple[int, ...]) -> np.ndarray:
    return values.reshape(lead + tail)


def canonical(q) -> np.ndarray:
    """Unit quaternion(s) equal to ``q`` as a rotation, with non-negative scalar part (..., 4)."""
    q = _as_quat_array(q)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix ``R_ab`` (..., 3, 3) of quaternion ``q_ab`` (..., 4)."""
    q = _as_quat_array(q)
    return _shape_back(rotation(q).as_matrix(), q.shape[:-1], (3, 3))


def matrix_to_quat(R) -> np.ndarray:
    """Canonical scalar-first quaternion (..., 4) of rotation matrix ``R`` (..., 3, 3)."""
    R = np.asarray(R, dtype=float)
    lead = R.shape[:-2]
    rot = Rotation.from_matrix(R.reshape(-1, 3, 3) if R.ndim > 3 else R)
    return canonical(_shape_back(rot.as_quat(scalar_first=True), lead, (4,)))


def compose(q_bc, q_ab) -> np.ndarray:
    """``q_ac = q_bc ⊗ q_ab``: first ``a → b``, then ``b → c`` (..., 4)."""
    q_bc, q_ab = np.broadcast_arrays(_as_quat_array(q_bc), _as_quat_array(q_ab))
    out = (rotation(q_bc) * rotation(q_ab)).as_quat(scalar_first=True)
    return canonical(_shape_back(out, q_bc.shape[:-1], (4,)))


def conjugate(q) -> np.ndarray:
    """Conjugate (inverse rotation) ``q_ba`` of unit quaternion ``q_ab`` (..., 4)."""
    q = _as_quat_array(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def rotate(q_ab, v_a) -> np.ndarray:
    """Coordinates ``v_b = R(q_ab) v_a`` (..., 3) of vectors ``v_a`` (..., 3)."""
    q_ab, v_a = np.asarray(q_ab, dtype=float), np.asarray(v_a, dtype=float)
    R = quat_to_matrix(q_ab)
    return np.einsum("...ij,...j->...i", R, v_a)


def exp_map(rotvec) -> np.ndarray:
    """Quaternion (..., 4) of rotation vector(s) ``rotvec`` (..., 3) in rad (SO(3) Exp)."""
    rotvec = np.asarray(rotvec, dtype=float)
    out = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat(scalar_first=True)
    return canonical(_shape_back(out, rotvec.shape[:-1], (4,)))


def log_map(q) -> np.ndarray:
    """Rotation vector(s) (..., 3) in rad, norm ≤ π, of quaternion(s) ``q`` (SO(3) Log)."""
    q = _as_quat_array(q)
    out = rotation(q).as_rotvec()
    return _shape_back(out, q.shape[:-1], (3,))


def angle_between(q1, q2) -> np.ndarray:
    """Angle (rad, in [0, π]) of the rotation that takes ``q1`` to ``q2``; ``q ≡ -q``."""
    q1, q2 = np.broadcast_arrays(_as_quat_array(q1), _as_quat_array(q2))
    n1 = q1 / np.linalg.norm(q1, axis=-1, keepdims=True)
    n2 = q2 / np.linalg.norm(q2, axis=-1, keepdims=True)
    dot = np.clip(np.abs(np.sum(n1 * n2, axis=-1)), 0.0, 1.0)
    # 2·atan2(|vector part|, |scalar part|) of q1* ⊗ q2 is accurate also for tiny angles.
    sin_half = np.linalg.norm(log_map(compose(conjugate(n1), n2)), axis=-1) / 2.0
    return np.where(dot > 0.9999, 2.0 * sin_half, 2.0 * np.arccos(dot))


def quat_from_rph(roll, pitch, heading) -> np.ndarray:
    """Attitude ``q_bw`` (..., 4) from roll, pitch, heading (rad, DESIGN.md §3 signs).

    ``R_bw = Rz(heading) · Ry(pitch) · Rx(roll)`` maps body FSD coordinates to NED.
    """
    roll, pitch, heading = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (roll, pitch, heading)))
    angles = np.stack([heading, pitch, roll], axis=-1)
    out = Rotation.from_euler("ZYX", angles.reshape(-1, 3)).as_quat(scalar_first=True)
    return canonical(_shape_back(out, roll.shape, (4,)))


def rph_from_quat(q_bw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch, heading (rad) of attitude ``q_bw``; heading in [0, 2π), pitch in [-π/2, π/2]."""
    q_bw = _as_quat_array(q_bw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock: scipy still returns a valid triple
        hpr = rotation(q_bw).as_euler("ZYX")
    hpr = _shape_back(hpr, q_bw.shape[:-1], (3,))
    heading = np.mod(hpr[..., 0], 2.0 * np.pi)
    heading = np.where(heading >= 2.0 * np.pi, 0.0, heading)  # mod of −0.0…1 rounds up to 2π
    return hpr[..., 2], hpr[..., 1], heading


def skew(v) -> np.ndarray:
    """Cross-product matrix ``[v×]`` (..., 3, 3) with ``[v×] u = v × u`` (report eq. 3.10)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], axis=-2
    )
