"""The devices' own attitudes as ``foxglove.FrameTransforms``, so Foxglove's 3D panel shows them.

A log (and the live view) carries, beside ``/<device>/nav`` and ``/<device>/imu``, a
``/<device>/tf`` at :data:`RATE_HZ`: the PHINS attitude as world → ``body`` (v_w = R_bw v_b,
R_bw = Rz(heading) Ry(pitch) Rx(roll), DESIGN.md §3 — the same frame the fused log's ``/tf``
roots the pole in; another PHINS-like device ``<device>_body``) and a GX3's own AHRS orientation
as world → ``<device>_ahrs`` (its orientation matrix M maps NED to μ, v_μ = M v_w, so the
frame's rotation is Mᵀ): ``gx3_ahrs``, and ``adv_ahrs`` for the Vector's IMU option. World is
NED. A sample without a complete attitude gives none.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from acq.log.foxglove_messages import frame_transform

__all__ = ["RATE_HZ", "AttitudeFrames"]

RATE_HZ = 10.0
"""At most this many attitude transforms per device and second (the 3D panel needs no more)."""
_PERIOD_NS = round(1e9 / RATE_HZ)


class AttitudeFrames:
    """Turns decoded samples into ``(topic, foxglove.FrameTransforms)`` at :data:`RATE_HZ` per topic."""

    def __init__(self):
        self._next_ns: dict[str, int] = {}

    def __call__(self, topic: str, obj: dict[str, Any], t_ns: int) -> tuple[str, dict] | None:
        """The transform message for sample ``obj`` of ``topic`` at ``t_ns``, or None (not an
        attitude topic, no attitude in it, or one was given less than 1/RATE_HZ ago)."""
        device, _, kind = topic[1:].partition("/")
        if kind not in ("nav", "imu") or t_ns < self._next_ns.get(topic, 0):
            return None
        q_wxyz = _phins(obj) if kind == "nav" else _gx3(obj)
        if q_wxyz is None:
            return None
        self._next_ns[topic] = t_ns + _PERIOD_NS
        child = ("body" if device == "phins" else f"{device}_body") if kind == "nav" else f"{device}_ahrs"
        return f"/{device}/tf", {"transforms": [frame_transform(t_ns, "world", child, (0.0, 0.0, 0.0), q_wxyz)]}


def _phins(obj: dict) -> tuple[float, float, float, float] | None:
    """q_b→w of R_bw = Rz(ψ) Ry(θ) Rx(φ), i.e. q = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ), scalar first (closed form:
    scipy's Rotation costs ~100 µs a call, more than the rest of logging a sample)."""
    try:
        psi, theta, phi = float(obj["heading_rad"]), float(obj["pitch_rad"]), float(obj["roll_rad"])
    except (KeyError, TypeError, ValueError):
        return None
    if not all(math.isfinite(a) for a in (psi, theta, phi)):
        return None
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def _gx3(obj: dict) -> tuple[float, float, float, float] | None:
    """The quaternion of R = Mᵀ (Shepperd's method: the largest of w, x, y, z first), normalised."""
    m = obj.get("orientation_matrix")
    if m is None:
        return None
    (a, b, c), (d, e, f), (g, h, i) = np.asarray(m, dtype=float).reshape(3, 3).tolist()
    # R = Mᵀ: R00 = a, R01 = d, R02 = g, R10 = b, R11 = e, R12 = h, R20 = c, R21 = f, R22 = i
    trace = a + e + i
    if not math.isfinite(trace):
        return None
    if trace > 0.0:
        k = 2.0 * math.sqrt(trace + 1.0)
        q = (k / 4, (f - h) / k, (g - c) / k, (b - d) / k)
    elif a > e and a > i:
        k = 2.0 * math.sqrt(max(1.0 + a - e - i, 1e-12))
        q = ((f - h) / k, k / 4, (d + b) / k, (g + c) / k)
    elif e > i:
        k = 2.0 * math.sqrt(max(1.0 + e - a - i, 1e-12))
        q = ((g - c) / k, (d + b) / k, k / 4, (h + f) / k)
    else:
        k = 2.0 * math.sqrt(max(1.0 + i - a - e, 1e-12))
        q = ((b - d) / k, (g + c) / k, (h + f) / k, k / 4)
    norm = math.sqrt(sum(v * v for v in q))
    if not 0.5 < norm < 2.0:  # not a rotation matrix (e.g. all zeros)
        return None
    return tuple(v / norm for v in q)
