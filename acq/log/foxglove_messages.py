"""Messages of Foxglove's well-known schemas, built from polecal's (:mod:`acq.log.schemas` holds the schemas).

``foxglove.Log`` of a device or fusion event (:func:`foxglove_log`, for the Log panel) and
``foxglove.FrameTransform(s)`` (:func:`frame_transform`, :func:`frame_transforms`, for the 3D
panel), field for field as foxglove-sdk's ``schemas/jsonschema`` define them; times are
``{sec, nsec}`` since the Unix epoch.
"""

from __future__ import annotations

from typing import Any

from acq.log.schemas import LOG_LEVELS

__all__ = ["foxglove_log", "frame_transform", "frame_transforms"]

_WARNING_KINDS = frozenset({"disconnect", "open_failed", "framer_errors", "clock_reset", "clock_step",
                            "clock_glitch", "gap", "adapt"})
_ERROR_KINDS = frozenset({"divergence", "error", "fatal"})


def _time(t_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def foxglove_log(event: dict[str, Any], t_ns: int, topic: str | None = None, sequence: int = 0) -> dict[str, Any]:
    """The ``foxglove.Log`` of a device or fusion event (``device``, ``kind``, details) at ``t_ns``
    (ns since the Unix epoch): level warning for a disconnect, open failure, framer errors, clock
    discontinuity, fusion gap or adaptation, error for a divergence, info otherwise; the message is
    the kind, then the event's own ``message`` and every other detail (``key=value``); ``file`` and
    ``line`` say where the full event is: its ``topic`` and ``sequence`` there."""
    kind = str(event.get("kind", ""))
    name = str(event.get("device", ""))
    level = LOG_LEVELS["ERROR" if kind in _ERROR_KINDS else "WARNING" if kind in _WARNING_KINDS else "INFO"]
    details = [f"{k}={_text(v)}" for k, v in event.items()
               if k not in ("device", "kind", "message") and v is not None and not _nan(v)]
    if event.get("message"):
        details.insert(0, str(event["message"]))
    text = f"{kind}: {', '.join(details)}" if details else kind
    return {"timestamp": _time(t_ns), "level": level, "message": text,
            "name": name, "file": topic or f"/{name}/events", "line": int(sequence)}


def _nan(value) -> bool:
    return isinstance(value, float) and value != value


def _text(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_text(v)}" for k, v in value.items()) + "}"
    return str(value)


def frame_transform(t_ns: int, parent: str, child: str, xyz, q_wxyz) -> dict[str, Any]:
    """One ``foxglove.FrameTransform`` at ``t_ns``: the child frame's origin ``xyz`` (3,) m and
    orientation ``q_wxyz`` (scalar first, child → parent) in the parent frame."""
    return _transform(_time(t_ns), parent, child, xyz, q_wxyz)


def _transform(t: dict[str, int], parent: str, child: str, xyz, q_wxyz) -> dict[str, Any]:
    x, y, z = (float(v) for v in xyz)
    w, qx, qy, qz = (float(v) for v in q_wxyz)
    return {"timestamp": t, "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": x, "y": y, "z": z}, "rotation": {"x": qx, "y": qy, "z": qz, "w": w}}


def frame_transforms(t_ns: int, q_b_to_w, lever_mu_b_m, q_mu_to_b, lever_adv_mu_mu, q_adv_to_mu) -> dict[str, Any]:
    """The ``foxglove.FrameTransforms`` of the pole at ``t_ns``: world → body (the vehicle attitude
    ``q_b_to_w``, v_w = R v_b), body → gx3 (origin at ``lever_mu_b_m`` in b, orientation
    ``q_mu_to_b`` — the mount with the flex tilt), gx3 → adv (origin at ``lever_adv_mu_mu`` in μ,
    orientation ``q_adv_to_mu``). Quaternions scalar first, (4,); lever arms (3,) m. Foxglove's
    ``rotation`` is the child's orientation in the parent (v_parent = R v_child): ``q_child_to_parent``."""
    t = _time(t_ns)
    return {"transforms": [_transform(t, "world", "body", (0.0, 0.0, 0.0), q_b_to_w),
                           _transform(t, "body", "gx3", lever_mu_b_m, q_mu_to_b),
                           _transform(t, "gx3", "adv", lever_adv_mu_mu, q_adv_to_mu)]}
