"""Messages of Foxglove's well-known schemas, built from polecal's (:mod:`acq.log.schemas` holds the schemas).

``foxglove.Log`` of a device or fusion event (:func:`foxglove_log`, for the Log panel) and
``foxglove.FrameTransform(s)`` (:func:`frame_transform`, :func:`frame_transforms`, for the 3D
panel), field for field as foxglove-sdk's ``schemas/jsonschema`` define them; times are
``{sec, nsec}`` since the Unix epoch. :func:`frame_transforms_json` writes many pole frames at
once, the bytes the log writer makes of :func:`frame_transforms`' dicts.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import orjson

from acq.log.schemas import LOG_LEVELS

__all__ = ["foxglove_log", "frame_transform", "frame_transforms", "frame_transforms_json"]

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


def _transform_template(parent: str, child: str, translation: bytes, rotation: bytes) -> bytes:
    """One FrameTransform of :func:`_transform` as a bytes %-template: its time ``%s`` twice (sec, nsec),
    then the given translation and rotation texts (their own %s or numbers)."""
    names = orjson.dumps({"parent_frame_id": parent, "child_frame_id": child})[1:-1]
    return (b'{"timestamp":{"sec":%s,"nsec":%s},' + names + b',"translation":' + translation
            + b',"rotation":' + rotation + b"}")


def frame_transforms_json(t_ns: list[int], q_b_to_w: np.ndarray, lever_mu_b_m: np.ndarray, q_mu_to_b: np.ndarray,
                          lever_adv_mu_mu, q_adv_to_mu, encode: Callable[[dict], bytes]) -> list[bytes]:
    """Compact JSON of :func:`frame_transforms` at each of the times ``t_ns`` (N ints, ns), with
    ``q_b_to_w`` (N, 4), ``lever_mu_b_m`` (N, 3), ``q_mu_to_b`` (N, 4) per frame and the gx3 → adv
    transform constant — byte for byte what ``encode`` (the log writer's compact JSON) makes of
    those dicts, from one orjson call for the numbers and one template. A frame with a value that
    is not a number is its dict through ``encode`` (whose rule for such values holds)."""
    xyzw = b'{"x":%s,"y":%s,"z":%s,"w":%s}'
    const = orjson.dumps({"x": 0.0, "y": 0.0, "z": 0.0})
    adv = tuple(float(v) for v in lever_adv_mu_mu)
    w, x, y, z = (float(v) for v in q_adv_to_mu)
    template = b'{"transforms":[' + b",".join([
        _transform_template("world", "body", const, xyzw),
        _transform_template("body", "gx3", b'{"x":%s,"y":%s,"z":%s}', xyzw),
        _transform_template("gx3", "adv", orjson.dumps(dict(zip("xyz", adv, strict=True))),
                            orjson.dumps({"x": x, "y": y, "z": z, "w": w}))]) + b"]}"
    n = len(t_ns)
    if n == 0:
        return []
    q_bw, gx3, q_mb = (np.asarray(a, dtype=float).reshape(n, -1) for a in (q_b_to_w, lever_mu_b_m, q_mu_to_b))
    floats = np.concatenate([q_bw[:, [1, 2, 3, 0]], gx3, q_mb[:, [1, 2, 3, 0]]], axis=1)  # (N, 11)
    good = np.isfinite(floats).all(axis=1)
    numbers = orjson.dumps(np.where(good[:, None], floats, 0.0), option=orjson.OPT_SERIALIZE_NUMPY)[2:-2]
    rows = [row.split(b",") for row in numbers.split(b"],[")]
    times = [tuple(str(v).encode() for v in divmod(int(t), 1_000_000_000)) for t in t_ns]
    out = [template % (sec, nsec, *r[:4], sec, nsec, *r[4:], sec, nsec) for (sec, nsec), r in zip(times, rows,
                                                                                                  strict=True)]
    for i in np.flatnonzero(~good).tolist():
        out[i] = encode(frame_transforms(t_ns[i], q_bw[i], gx3[i], q_mb[i], adv, (w, x, y, z)))
    return out
