"""Calibration report figures (PNG, matplotlib's Agg canvas; no pyplot, no global backend).

:func:`plot_axis_check` draws the axis-check figure after the report's Fig. 1.2: the rates of
each axis against time, one panel per axis, with every detected rotation shaded on the panel
of the axis it was measured on and labelled with what was intended and how it read.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from calib.axis_check import AXES, AxisCheckResult, parse_axis_label
from calib.errors import CalibrationError

__all__ = ["plot_axis_check"]

COLOURS = {"ok": "tab:green", "wrong": "tab:red", "impure": "tab:orange", "not-found": "tab:gray",
           "no-response": "tab:red", "extra": "lightgray"}


def _shade(ax, t0: float, t1: float, colour: str, text: str, y: float, alpha: float = 0.25) -> None:
    ax.axvspan(t0, t1, color=colour, alpha=alpha, lw=0)
    ax.text(0.5 * (t0 + t1), y, text, ha="center", va="top", fontsize=7, clip_on=True)


def plot_axis_check(result: AxisCheckResult, t_s, omega, path) -> Path:
    """Write the axis-check figure of ``result`` to ``path`` (PNG); returns the path.

    Parameters
    ----------
    result : of :func:`calib.axis_check.axis_check` on these rates.
    t_s : (N,) s. omega : (N, 3) rad/s, sensor frame (plotted in deg/s).
    path : output file. Raises :class:`calib.errors.CalibrationError` when it cannot be written.
    """
    t = np.asarray(t_s, dtype=float)
    w = np.degrees(np.asarray(omega, dtype=float))
    if t.ndim != 1 or w.shape != (t.size, 3):
        raise CalibrationError(f"plot_axis_check needs t_s (N,) and omega (N, 3), "
                               f"got {t.shape} and {w.shape}")
    fig = Figure(figsize=(11, 7), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 1, sharex=True)
    top = max(float(np.abs(w).max()) if w.size else 1.0, 1.0) * 1.45  # room for the labels
    for i, ax in enumerate(axes):
        ax.plot(t, w[:, i], lw=0.8, color="black")
        ax.set_ylim(-top, top)
        verdict = result.axes[AXES[i]].verdict
        ax.set_ylabel(f"{AXES[i]} rate (deg/s)\n{verdict}",
                      color="tab:green" if verdict == "ok" else "tab:red", fontsize=9)
        ax.axhline(0.0, color="gray", lw=0.5)
        ax.grid(True, alpha=0.3)
    y = 0.97 * top
    if result.mode == "unguided":
        for seg in result.segments:
            status = "ok" if seg.purity >= result.purity_min else "impure"
            text = f"{seg.label}\n{seg.purity:.2f}"
            _shade(axes[seg.axis], seg.start_s, seg.end_s, COLOURS[status], text, y)
    else:
        for trial in result.trials:
            if trial.start_s is None:
                continue
            row = parse_axis_label(trial.measured or trial.intended)[0]
            reading = trial.measured or "none"
            _shade(axes[row], trial.start_s, trial.end_s, COLOURS[trial.status],
                   f"{trial.intended}→{reading}\n{trial.status}", y)
            if trial.return_segment is not None:
                seg = result.segments[trial.return_segment]
                _shade(axes[seg.axis], seg.start_s, seg.end_s, COLOURS[trial.status], "return", y, alpha=0.1)
        for index in result.extra_segments:
            seg = result.segments[index]
            _shade(axes[seg.axis], seg.start_s, seg.end_s, COLOURS["extra"], f"{seg.label}\n(extra)", y)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"{result.sensor} axis check ({result.mode}): {'PASS' if result.passed else 'FAIL'}")
    problems = [v.message for v in result.axes.values() if not v.ok]
    fig.tight_layout(rect=(0.0, 0.03 * len(problems), 1.0, 1.0))
    for k, message in enumerate(problems):
        fig.text(0.01, 0.03 * (len(problems) - k - 1) + 0.005, message, fontsize=8, color="tab:red")
    path = Path(path)
    try:
        fig.savefig(path, format="png")
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot write the axis-check figure ({exc.strerror})") from None
    return path
