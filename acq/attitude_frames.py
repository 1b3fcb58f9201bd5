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
from scipy.spatial.transform import Rotation

from acq.schemas import frame_transform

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


def _phins(obj: dict) -> np.ndarray | None:
    try:
        angles = [float(obj["heading_rad"]), float(obj["pitch_rad"]), float(obj["roll_rad"])]
    except (KeyError, TypeError, ValueError):
        return None
    if not all(math.isfinite(a) for a in angles):
        return None
    return Rotation.from_euler("ZYX", angles).as_quat(scalar_first=True)


def _gx3(obj: dict) -> np.ndarray | None:
    m = obj.get("orientation_matrix")
    if m is None:
        return None
    m = np.asarray(m, dtype=float).reshape(3, 3)
    if not np.isfinite(m).all() or abs(np.linalg.det(m)) < 0.5:
        return None
    return Rotation.from_matrix(m.T).as_quat(scalar_first=True)
