"""The axis-check wizard's state: one prompted hand rotation per step, detected live.

A step about ``+X`` is done when :func:`calib.axis_check.detect_rotations`, run on the GX3
rates since the wizard started, shows two rotations (out and back) that began after the
step's prompt and the rate has been quiet for ``settle_s`` after the second. Its window
``(label, t_start, t_end)`` then goes to :func:`calib.axis_check.axis_check` in guided
windowed mode, which gives the verdict per axis and the technician's message.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.axis_check import AxisCheckResult, axis_check, detect_rotations
from calib.errors import CalibrationError

__all__ = ["AxisWizard", "STEPS", "prompt"]

STEPS = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")


def prompt(label: str) -> str:
    """What the technician is asked to do for step ``label``."""
    return f"rotate the sensor about {label.replace('-', '−')} by about 90°, hold 2 s, turn it back"


@dataclass
class Step:
    """One prompt: its label, when it was prompted (s) and, once done, when it ended (s)."""

    label: str
    start_s: float | None = None
    end_s: float | None = None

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
    def current(self) -> int | None:
        """Index of the step being prompted, None when all are done."""
        return next((i for i, s in enumerate(self.steps) if not s.done), None)

    def begin(self, t_s: float) -> None:
        """Start the wizard at time ``t_s`` (s): the first step is prompted."""
        self.t0_s = t_s
        self.steps[0].start_s = t_s

    def retry(self, index: int, t_s: float) -> None:
        """Prompt step ``index`` again from ``t_s``; its earlier attempt is forgotten."""
        self.steps[index].start_s, self.steps[index].end_s = t_s, None
        self.result = None

    def update(self, t_s: np.ndarray, omega: np.ndarray) -> bool:
        """Check the record since :meth:`begin` (t (N,) s, ω (N, 3) rad/s); True when a step finished."""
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
        after = [s for s in segments if s.start_s >= step.start_s]
        if len(after) < 2 or t_s[-1] - after[1].end_s < self.settle_s:
            return False
        step.end_s = after[1].end_s + 0.5 * self.settle_s
        nxt = self.current
        if nxt is not None and self.steps[nxt].start_s is not None and self.steps[nxt].start_s < step.end_s:
            self.steps[nxt].start_s = step.end_s
        if nxt is None:
            self.result = axis_check(t_s, omega, expected=[(s.label, s.start_s, s.end_s) for s in self.steps],
                                     sensor=self.sensor)
        return True

    def to_dict(self) -> dict:
        """Steps and, when finished, the verdicts (JSON-ready)."""
        return {"steps": [{"label": s.label, "start_s": _num(s.start_s), "end_s": _num(s.end_s)} for s in self.steps],
                "result": None if self.result is None else self.result.to_dict()}


def _num(x) -> float | None:
    return None if x is None else float(x)
