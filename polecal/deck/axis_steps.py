"""The axis-check wizard's state: one prompted hand rotation per step, detected live.

A step about ``+X`` is done when :func:`calib.axis_check.detect_rotations`, run on the GX3
rates since the wizard started, shows a rotation and its way back
(:func:`calib.axis_check.is_return`) made after the step's prompt, and the rate has been quiet
for ``settle_s`` after the return. Only the rotation the technician made for the step counts: a
rotation made or under way before the step was prompted (the record starts ``LOOK_BACK_S``
before the wizard opened, so a turn held when it opened is seen), and that rotation's way back,
are passed over, and so is a lone rotation without its return, and a rotation the vehicle made
(the PHINS turned at least ``VEHICLE_FRACTION`` of the GX3's rate meanwhile: a crane swing turns
the GX3 in its mount, no hand does). The window
``(label, start of that rotation, t_end)`` of each step then goes to
:func:`calib.axis_check.axis_check` in guided windowed mode, which gives the verdict per axis
and the technician's message.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.axis_check import AxisCheckOptions, AxisCheckResult, axis_check, detect_rotations, is_return
from calib.errors import CalibrationError

__all__ = ["AxisWizard", "STEPS", "prompt"]

STEPS = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
MARGIN_S = 0.1
"""s: a step's window for the verdict opens this long before its rotation starts."""
VEHICLE_FRACTION = 0.5
"""A rotation during which the vehicle's mean rate (PHINS) was at least this fraction of the GX3's is the
vehicle's, not a hand turn."""
LOOK_BACK_S = 10.0
"""s of record before the wizard opened that it looks at, only to pass over the way back of a turn
made before it opened (the sensor held turned when the wizard opened)."""


def prompt(label: str) -> str:
    """What the technician is asked to do for step ``label``."""
    return f"rotate the sensor about {label.replace('-', '−')} by about 90°, hold 2 s, turn it back"


@dataclass
class Step:
    """One prompt: its label, when it was prompted (s) and, once done, when its rotation began and
    when the step ended (s)."""

    label: str
    start_s: float | None = None
    end_s: float | None = None
    rotation_s: float | None = None

    @property
    def done(self) -> bool:
        return self.end_s is not None


class AxisWizard:
    """Steps of the axis check (:data:`STEPS`) and their automatic completion.

    Parameters
    ----------
    sensor : name used in the verdict messages. settle_s : s of rest after the return
        rotation before a step counts as done.
    """

    def __init__(self, sensor: str = "GX3", settle_s: float = 0.5, steps=STEPS):
        self.sensor, self.settle_s = sensor, settle_s
        self.steps = [Step(label) for label in steps]
        self.t0_s: float | None = None
        self.result: AxisCheckResult | None = None

    @property
    def since_s(self) -> float | None:
        """Start of the record :meth:`update` wants (s): ``LOOK_BACK_S`` before :meth:`begin`."""
        return None if self.t0_s is None else self.t0_s - LOOK_BACK_S

    @property
    def current(self) -> int | None:
        """Index of the step being prompted, None when all are done."""
        return next((i for i, s in enumerate(self.steps) if not s.done), None)

    def begin(self, t_s: float) -> None:
        """Start the wizard at time ``t_s`` (s): the first step is prompted."""
        self.t0_s = t_s
        self.steps[0].start_s = t_s

    def retry(self, index: int, t_s: float) -> None:
        """Prompt step ``index`` again from ``t_s``; its earlier attempt is forgotten."""
        self.steps[index].start_s, self.steps[index].end_s, self.steps[index].rotation_s = t_s, None, None
        self.result = None

    def update(self, t_s: np.ndarray, omega: np.ndarray, vehicle: tuple[np.ndarray, np.ndarray] | None = None
               ) -> bool:
        """Check the record since :attr:`since_s` (t (N,) s, ω (N, 3) rad/s); True when a step finished.

        vehicle : (t (M,) s, ‖ω_b‖ (M,) rad/s) the vehicle's rate over the same time (PHINS), to pass
        over the rotations it made; None when there is no PHINS.
        """
        i = self.current
        if i is None or self.t0_s is None or len(t_s) < 50:
            return False
        step = self.steps[i]
        if step.start_s is None:
            step.start_s = max((s.end_s for s in self.steps if s.done), default=self.t0_s)
        try:
            segments = detect_rotations(t_s, omega)
        except CalibrationError:
            return False
        under_way = t_s[0] + AxisCheckOptions().smooth_s  # a rotation starting here began before the record
        begun = [k for k, s in enumerate(segments) if s.start_s < step.start_s or s.start_s <= under_way]
        skip = set(begun) | {k + 1 for k in begun if k + 1 < len(segments) and _way_back(segments[k], segments[k + 1])}
        skip |= {k for k, s in enumerate(segments) if _vehicle_turned(s, vehicle)}
        after = [s for k, s in enumerate(segments) if k not in skip]
        pair = next((k for k in range(len(after) - 1) if is_return(after[k], after[k + 1])), None)
        if pair is None or t_s[-1] - after[pair + 1].end_s < self.settle_s:
            return False
        step.rotation_s = after[pair].start_s
        step.end_s = after[pair + 1].end_s + 0.5 * self.settle_s
        nxt = self.current
        if nxt is not None and self.steps[nxt].start_s is not None and self.steps[nxt].start_s < step.end_s:
            self.steps[nxt].start_s = step.end_s
        if nxt is None:
            self.result = axis_check(t_s, omega, expected=[(s.label, s.rotation_s - MARGIN_S, s.end_s)
                                                           for s in self.steps],
                                     sensor=self.sensor, time_origin=(self.t0_s, "the wizard's start"))
        return True

    def to_dict(self) -> dict:
        """Steps and, when finished, the verdicts (JSON-ready)."""
        return {"steps": [{"label": s.label, "start_s": _num(s.start_s), "end_s": _num(s.end_s),
                           "rotation_s": _num(s.rotation_s)} for s in self.steps],
                "result": None if self.result is None else self.result.to_dict()}


def _way_back(a, b) -> bool:
    """Whether ``b`` turns back about ``a``'s axis soon after it (of ``a`` only a part may be seen)."""
    return a.axis == b.axis and a.sign != b.sign and b.start_s - a.end_s <= AxisCheckOptions().max_return_gap_s


def _vehicle_turned(segment, vehicle: tuple[np.ndarray, np.ndarray] | None) -> bool:
    """Whether the vehicle turned with ``segment`` (its mean rate ≥ VEHICLE_FRACTION of the GX3's)."""
    if vehicle is None or len(vehicle[0]) < 2:
        return False
    t_v, rate_v = vehicle
    span = segment.end_s - segment.start_s
    inside = (t_v >= segment.start_s) & (t_v <= segment.end_s)
    if span <= 0.0 or not inside.any():
        return False
    return float(rate_v[inside].mean()) >= VEHICLE_FRACTION * segment.path_rad / span


def _num(x) -> float | None:
    return None if x is None else float(x)
