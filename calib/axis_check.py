"""Axis check from hand rotations (report 1.4.4): which way each gyro axis really reads.

Protocol: the technician turns the sensor about its mechanical +X, −X, +Y, −Y, +Z, −Z axes
(any order; typically ~90° out and back), "+X" meaning a positive, right-hand rotation about
the instrument's own +X axis. A correct sensor measures a rotation about +X as a positive
rate on its X gyro. For the PHINS the same is done with the whole vehicle (crane swings about
body ±X, ±Y, ±Z) on its body-frame rates.

Detection (:func:`detect_rotations`): the rates are smoothed (moving mean over ``smooth_s``),
the bias and noise floor are measured in the quietest blocks, and a rotation is a run where
the bias-free rate norm exceeds a low threshold and, somewhere, a high one (hysteresis; both
relative to the noise floor with absolute minima). Runs a short gap apart that turn the same
way are merged; a reversal (out, then back) always splits. Per rotation: the rotation vector
``φ = ∫ω dt`` (rad, sensor frame), its dominant axis and sign, the *purity*
``|φ_k| / ∫‖ω‖ dt`` (the fraction of the turning done about the dominant axis; cos of the
tilt of a steady off-axis rotation), the peak rate and the times.

Modes of :func:`axis_check`:

* **guided** (``expected`` = labels in the order the UI prompted them, e.g.
  ``["+X", "-X", "+Y", "-Y", "+Z", "-Z"]``, or ``(label, t_start, t_end)`` windows): each
  prompt's intended mechanical axis is known. In order, the measured sequence is aligned
  with the prompts by dynamic programming under each of the 48 signed axis permutations
  (a data-path fault — negated or swapped channels — is one of them); a prompt is met by one
  rotation, or by one and its return. The permutation that explains most prompts wins
  (ties: the one nearest the identity). This diagnoses "Y reads negated", "X and Z swapped".
* **reference** (``reference=(t_ref, omega_ref)``, rates of a second sensor turning with
  this one, already in this sensor's nominal axes — e.g. the PHINS rates through the coarse
  mount, ``frames.rotate(q_b_to_mu, omega_b)``): rotations are detected on the reference,
  whose dominant axis gives the intended mechanical axis, and this sensor's rates are
  integrated over the same intervals. Diagnoses like guided mode, plus a dead channel.
* **unguided** (neither): checks only that both senses of rotation about each measured axis
  were found, pure enough. Signs and axis order cannot be judged without knowing what was
  done, and the result says so (``sign_checked = False``).

Verdict per axis X, Y, Z (mechanical axes in guided/reference mode): ``ok``, ``negated``,
``swapped-with-<axis>``, ``missing``, ``incomplete`` (one sense only), ``impure``,
``inconsistent`` (the two senses disagree), ``no-response`` (reference mode: the reference
turned, this sensor did not). Labels are ASCII: ``"+X"``, ``"-Z"``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.ndimage import uniform_filter1d

from calib.errors import CalibrationError

__all__ = [
    "AxisCheckOptions",
    "AxisCheckResult",
    "AxisVerdict",
    "RotationSegment",
    "Trial",
    "axis_check",
    "axis_label",
    "detect_rotations",
    "is_return",
    "parse_axis_label",
]

AXES = "XYZ"
USER_SIDE = ("missing", "incomplete", "impure", "inconsistent")
"""Verdicts that say the rotations were not (all) made as asked, not that the sensor is wrong."""
RETURN_SCORE = 1
MATCH_SCORE = 10


@dataclass(frozen=True)
class AxisCheckOptions:
    """Tuning of the detection and the verdicts.

    smooth_s : s, moving-mean window applied to the rates before detection.
    block_s : s, block length for the bias and noise-floor estimate (quietest quarter).
    high_factor, low_factor : hysteresis thresholds in units of the smoothed noise floor.
    min_peak_rate_radps : absolute floor of the high threshold (rad/s).
    edge_fraction : the low threshold is at least this fraction of the high one.
    merge_gap_s : runs closer than this (s) and turning the same way are merged.
    merge_cos : "the same way": cosine of the angle between their rotation vectors.
    min_angle_deg, min_duration_s : smaller or shorter runs are not rotations.
    return_ratio : a rotation right after another, about the same axis the other way, with
        an angle ratio within [1/r, r], is its return.
    max_return_gap_s : s, longest pause between a rotation and its return.
    purity_min : least purity of a clean rotation.
    response_min : reference mode — least ratio of measured to reference angle.
    reference_margin_s : s, reference intervals are widened by this on both sides.
    """

    smooth_s: float = 0.2
    block_s: float = 1.0
    high_factor: float = 8.0
    low_factor: float = 3.0
    min_peak_rate_radps: float = 0.05
    edge_fraction: float = 0.2
    merge_gap_s: float = 0.5
    merge_cos: float = 0.7
    min_angle_deg: float = 10.0
    min_duration_s: float = 0.3
    return_ratio: float = 2.0
    max_return_gap_s: float = 15.0
    purity_min: float = 0.9
    response_min: float = 0.5
    reference_margin_s: float = 0.5

    def __post_init__(self):
        for name in ("smooth_s", "block_s", "high_factor", "low_factor", "min_peak_rate_radps",
                     "min_duration_s", "max_return_gap_s", "min_angle_deg"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise CalibrationError(f"axis-check option {name} must be a positive number, got {value!r}")
        for name in ("edge_fraction", "merge_cos", "purity_min", "response_min"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0.0 < value <= 1.0):
                raise CalibrationError(f"axis-check option {name} must be in (0, 1], got {value!r}")
        if not (np.isfinite(self.return_ratio) and self.return_ratio >= 1.0):
            raise CalibrationError(f"axis-check option return_ratio must be ≥ 1, got {self.return_ratio!r}")
        for name in ("merge_gap_s", "reference_margin_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise CalibrationError(f"axis-check option {name} must be ≥ 0, got {value!r}")


def axis_label(axis: int, sign: int) -> str:
    """``"+X"`` … ``"-Z"`` of axis 0..2 and sign ±1."""
    return ("+" if sign > 0 else "-") + AXES[axis]


def parse_axis_label(label) -> tuple[int, int]:
    """Axis 0..2 and sign ±1 of a label ``"+X"``, ``"-y"``, ``"−Z"`` (Unicode minus) or ``"X"`` (= +X)."""
    if not isinstance(label, str):
        raise CalibrationError(f"axis label {label!r} is not a string like '+X' or '-Z'")
    text = label.strip().upper().replace("\u2212", "-")
    sign = -1 if text.startswith("-") else 1
    text = text[1:] if text[:1] in "+-" else text
    if len(text) != 1 or text not in AXES:
        raise CalibrationError(f"axis label {label!r} is not one of +X, -X, +Y, -Y, +Z, -Z")
    return AXES.index(text), sign


@dataclass(frozen=True)
class RotationSegment:
    """One detected rotation, in the frame of the rates it was found in.

    start_s, end_s : s. rotvec_rad : (3,) rad, ``∫ω dt`` (bias removed). path_rad : rad,
    ``∫‖ω‖ dt``. axis : 0..2 dominant axis; sign : ±1 about it. purity : ``|φ_axis| / path``.
    peak_rate_radps : rad/s, largest smoothed rate norm.
    """

    start_s: float
    end_s: float
    rotvec_rad: np.ndarray
    path_rad: float
    axis: int
    sign: int
    purity: float
    peak_rate_radps: float

    @property
    def label(self) -> str:
        """Signed dominant axis, e.g. ``"-Y"``."""
        return axis_label(self.axis, self.sign)

    @property
    def angle_rad(self) -> float:
        """``‖φ‖`` (rad)."""
        return float(np.linalg.norm(self.rotvec_rad))

    def to_dict(self) -> dict:
        return {"start_s": float(self.start_s), "end_s": float(self.end_s), "label": self.label,
                "angle_deg": float(np.degrees(self.angle_rad)),
                "rotvec_rad": [float(v) for v in self.rotvec_rad], "purity": float(self.purity),
                "peak_rate_radps": float(self.peak_rate_radps)}


@dataclass(frozen=True)
class Trial:
    """One intended rotation and what the sensor measured for it.

    intended : label of the rotation made (mechanical axes). start_s, end_s : s, or None when
    no rotation was found for it. segment : index into :attr:`AxisCheckResult.segments` of the
    sensor rotation used, or None; return_segment : that of its way back, if seen.
    measured : the sensor's signed dominant axis, or None.
    purity : of the sensor's rotation. angle_deg : measured angle. reference_angle_deg :
    reference mode only. status : ``ok`` | ``wrong`` (another axis or sign) | ``impure`` |
    ``not-found`` | ``no-response``.
    """

    intended: str
    status: str
    start_s: float | None = None
    end_s: float | None = None
    segment: int | None = None
    measured: str | None = None
    purity: float | None = None
    angle_deg: float | None = None
    reference_angle_deg: float | None = None
    return_segment: int | None = None

    def to_dict(self) -> dict:
        return {"intended": self.intended, "status": self.status, "start_s": self.start_s,
                "end_s": self.end_s, "segment": self.segment, "return_segment": self.return_segment,
                "measured": self.measured,
                "purity": self.purity, "angle_deg": self.angle_deg,
                "reference_angle_deg": self.reference_angle_deg}


@dataclass(frozen=True)
class AxisVerdict:
    """Verdict about one axis: ``verdict`` (module notes), a technician ``message``,
    ``reads_as`` (what a rotation about +axis was measured as, e.g. ``"-Y"``; None when
    unknown), median ``purity`` of the rotations used, indices of the ``trials`` about it."""

    axis: str
    verdict: str
    message: str
    reads_as: str | None = None
    purity: float | None = None
    trials: tuple[int, ...] = ()

    @property
    def ok(self) -> bool:
        return self.verdict == "ok"

    def to_dict(self) -> dict:
        return {"axis": self.axis, "verdict": self.verdict, "message": self.message,
                "reads_as": self.reads_as, "purity": self.purity, "trials": list(self.trials)}


@dataclass(frozen=True)
class AxisCheckResult:
    """Outcome of :func:`axis_check`.

    passed : every axis ``ok``. mode : guided | reference | unguided. sign_checked : whether
    signs and axis order were judged (not in unguided mode). axes : verdict per ``"X"``,
    ``"Y"``, ``"Z"``. segments : rotations detected in the sensor's rates. trials : intended
    rotations and what was measured (empty in unguided mode). extra_segments : indices of
    detected rotations not used by any trial. bias_radps : (3,) rad/s, rate bias removed
    (sensor frame). noise_floor_radps : smoothed rate-norm noise. thresholds_radps : (low,
    high). purity_min : least purity of a clean rotation. notes : further remarks for the
    technician.
    """

    passed: bool
    mode: str
    sensor: str
    sign_checked: bool
    axes: dict[str, AxisVerdict]
    segments: list[RotationSegment]
    trials: list[Trial]
    extra_segments: list[int]
    bias_radps: np.ndarray
    noise_floor_radps: float
    thresholds_radps: tuple[float, float]
    purity_min: float
    notes: list[str] = field(default_factory=list)

    @property
    def fault_found(self) -> bool:
        """Whether an axis reads wrong (negated, swapped, no response), not only not shown by the rotations."""
        return any(v.verdict not in ("ok", *USER_SIDE) for v in self.axes.values())

    @property
    def verdict_word(self) -> str:
        """``PASS``, ``FAIL`` (a fault found) or ``INCOMPLETE`` (repeat the rotations named)."""
        return "PASS" if self.passed else "FAIL" if self.fault_found else "INCOMPLETE"

    @property
    def messages(self) -> list[str]:
        """The per-axis messages, X, Y, Z, then the notes."""
        return [self.axes[a].message for a in AXES] + list(self.notes)

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {"passed": bool(self.passed), "mode": self.mode, "sensor": self.sensor,
                "sign_checked": bool(self.sign_checked),
                "axes": {a: v.to_dict() for a, v in self.axes.items()},
                "segments": [s.to_dict() for s in self.segments],
                "trials": [t.to_dict() for t in self.trials],
                "extra_segments": list(self.extra_segments),
                "bias_radps": [float(v) for v in self.bias_radps],
                "noise_floor_radps": float(self.noise_floor_radps),
                "thresholds_radps": [float(v) for v in self.thresholds_radps],
                "purity_min": float(self.purity_min),
                "notes": list(self.notes)}

    def summary_text(self) -> str:
        """A few lines for the terminal."""
        head = (f"{self.sensor} axis check ({self.mode} mode): {self.verdict_word} — "
                f"{len(self.segments)} rotation(s) detected, noise floor {self.noise_floor_radps:.4f} rad/s")
        lines = [head]
        lines += [f"  {a}: {self.axes[a].verdict:<15} {self.axes[a].message}" for a in AXES]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Detection


@dataclass(frozen=True)
class _Rates:
    """Validated rates, smoothed and bias-free, with their running integrals and noise statistics."""

    t: np.ndarray
    smooth: np.ndarray  # (N, 3) rad/s, smoothed, bias removed
    norm: np.ndarray  # (N,) rad/s
    cumulative: np.ndarray  # (N, 4): ∫ω dt (rad, 3 columns), then ∫‖ω‖ dt (rad)
    bias: np.ndarray  # (3,) rad/s
    floor: float  # rad/s
    low: float
    high: float

    def integral(self, t0: float, t1: float) -> tuple[np.ndarray, float, float]:
        """Rotation vector (3,), path (rad) and peak rate over ``[t0, t1]`` (clipped to the span)."""
        t0, t1 = max(t0, self.t[0]), min(t1, self.t[-1])
        ends = np.array([[np.interp(x, self.t, self.cumulative[:, k]) for k in range(4)] for x in (t0, t1)])
        change = ends[1] - ends[0]
        inside = (self.t >= t0) & (self.t <= t1)
        peak = float(self.norm[inside].max()) if inside.any() else 0.0
        return change[:3], float(change[3]), peak


def _validated(t_s, omega, name: str) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t_s, dtype=float)
    w = np.asarray(omega, dtype=float)
    if t.ndim != 1 or t.size < 10:
        raise CalibrationError(f"{name} times must be a 1-D array of at least 10 samples, "
                               f"got shape {t.shape}")
    if w.shape != (t.size, 3):
        raise CalibrationError(f"{name} rates must have shape ({t.size}, 3) like their times, got {w.shape}")
    for values, what in ((t, "times"), (w, "rates")):
        if not np.isfinite(values).all():
            bad = int(np.flatnonzero(~np.isfinite(values.reshape(t.size, -1)).all(axis=1))[0])
            raise CalibrationError(f"{name} {what}[{bad}] is not finite")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        bad = int(np.flatnonzero(steps <= 0.0)[0])
        raise CalibrationError(f"{name} times must increase strictly: [{bad + 1}] = {t[bad + 1]!r} "
                               f"follows {t[bad]!r}")
    return t, w


def _prepared(t_s, omega, options: AxisCheckOptions, name: str) -> _Rates:
    """Smooth, estimate bias and noise floor from the quietest quarter of the blocks, set thresholds."""
    t, w = _validated(t_s, omega, name)
    dt = float(np.median(np.diff(t)))
    smooth = uniform_filter1d(w, size=max(1, int(round(options.smooth_s / dt))), axis=0, mode="nearest")
    n = max(5, int(round(options.block_s / dt)))
    blocks = max(1, t.size // n)
    n = min(n, t.size)
    raw = w[: blocks * n].reshape(blocks, n, 3)
    activity = np.linalg.norm(raw.std(axis=1), axis=1)
    quiet = activity <= np.quantile(activity, 0.25)
    bias = np.median(raw.mean(axis=1)[quiet], axis=0)
    smooth = smooth - bias
    smooth_std = smooth[: blocks * n].reshape(blocks, n, 3).std(axis=1)[quiet]
    floor = float(np.linalg.norm(np.median(smooth_std, axis=0)))
    high = max(options.high_factor * floor, options.min_peak_rate_radps)
    low = max(options.low_factor * floor, options.edge_fraction * high)
    norm = np.linalg.norm(smooth, axis=1)
    cumulative = cumulative_trapezoid(np.column_stack([smooth, norm]), t, axis=0, initial=0.0)
    return _Rates(t, smooth, norm, cumulative, bias, floor, low, high)


def _segment(rates: _Rates, t0: float, t1: float) -> RotationSegment:
    rotvec, path, peak = rates.integral(t0, t1)
    axis = int(np.argmax(np.abs(rotvec)))
    sign = 1 if rotvec[axis] >= 0.0 else -1
    purity = float(abs(rotvec[axis]) / path) if path > 0.0 else 0.0
    return RotationSegment(float(t0), float(t1), rotvec, path, axis, sign, min(purity, 1.0), peak)


def _cosine(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    return float(a @ b / (na * nb)) if na > 0.0 and nb > 0.0 else 0.0


def _detect(rates: _Rates, options: AxisCheckOptions) -> list[RotationSegment]:
    above = rates.norm > rates.low
    edges = np.diff(np.concatenate([[0], above.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    runs = [(s, e) for s, e in zip(starts, ends, strict=True) if rates.norm[s:e + 1].max() > rates.high]
    merged: list[tuple[int, int]] = []
    for s, e in runs:
        if merged:
            ps, pe = merged[-1]
            close = rates.t[s] - rates.t[pe] < options.merge_gap_s
            if close and _cosine(_segment(rates, rates.t[ps], rates.t[pe]).rotvec_rad,
                                 _segment(rates, rates.t[s], rates.t[e]).rotvec_rad) > options.merge_cos:
                merged[-1] = (ps, e)
                continue
        merged.append((s, e))
    segments = [_segment(rates, rates.t[s], rates.t[e]) for s, e in merged]
    return [seg for seg in segments if seg.angle_rad >= np.radians(options.min_angle_deg)
            and seg.end_s - seg.start_s >= options.min_duration_s]


def detect_rotations(t_s, omega, options: AxisCheckOptions | None = None) -> list[RotationSegment]:
    """Rotations in a rate record (module notes).

    Parameters
    ----------
    t_s : (N,) s, strictly increasing, near-uniform. omega : (N, 3) rad/s, any frame.
    options : :class:`AxisCheckOptions`.
    """
    options = options or AxisCheckOptions()
    return _detect(_prepared(t_s, omega, options, "sensor"), options)


# --------------------------------------------------------------------------------------------
# Trials: what was intended, what was measured


def _status(intended: tuple[int, int], seg_label: str | None, purity: float | None,
            options: AxisCheckOptions) -> str:
    if seg_label is None:
        return "not-found"
    if seg_label != axis_label(*intended):
        return "wrong"
    return "ok" if purity is not None and purity >= options.purity_min else "impure"


def _trial(intended: tuple[int, int], segments: list[RotationSegment], index: int | None,
           back: int | None, options: AxisCheckOptions) -> Trial:
    if index is None:
        return Trial(axis_label(*intended), "not-found")
    seg = segments[index]
    return Trial(axis_label(*intended), _status(intended, seg.label, seg.purity, options), seg.start_s,
                 seg.end_s, index, seg.label, seg.purity, float(np.degrees(seg.angle_rad)),
                 return_segment=back)


def _signed_permutations():
    """The 48 signed axis permutations (mechanical axis i → measured ``perm[i]`` with ``signs[i]``),
    identity first."""
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            yield perm, signs


def is_return(a: RotationSegment, b: RotationSegment, options: AxisCheckOptions | None = None) -> bool:
    """Whether ``b`` is the way back of ``a``: about the same axis the other way, an angle within
    ``return_ratio`` of it, no more than ``max_return_gap_s`` later."""
    options = options or AxisCheckOptions()
    ratio = b.angle_rad / a.angle_rad
    return (a.axis == b.axis and a.sign != b.sign and b.start_s - a.end_s <= options.max_return_gap_s
            and 1.0 / options.return_ratio <= ratio <= options.return_ratio)


def _align(labels: list[tuple[int, int]], segments: list[RotationSegment], returns: list[bool],
           perm, signs) -> tuple[int, list[int | None], list[int | None]]:
    """Best in-order assignment of prompts to rotations under one axis mapping (DP).

    A prompt is met by one rotation reading as the mapped label (score 10), or by that and
    its return (11); prompts and rotations may also be skipped (0); among equal scores a prompt
    takes its earliest match. Returns the score and, per prompt, the index of its rotation and
    of its return (None: not found).
    """
    L, M = len(labels), len(segments)
    score = np.full((L + 1, M + 1), -1, dtype=np.int64)
    back: dict[tuple[int, int], tuple[int, int]] = {}
    score[0, 0] = 0

    def push(a, b, value, origin, on_tie=False):
        if value > score[a, b] or (on_tie and value == score[a, b]):
            score[a, b] = value
            back[(a, b)] = origin

    for a in range(L + 1):
        for b in range(M + 1):
            here = score[a, b]
            if here < 0:
                continue
            if b < M:  # on a tie, skipping later rotations wins: prompts take the earliest match
                push(a, b + 1, here, (a, b), on_tie=True)
            if a < L:
                push(a + 1, b, here, (a, b))
            if a < L and b < M:
                axis, sign = labels[a]
                seg = segments[b]
                if (seg.axis, seg.sign) == (perm[axis], sign * signs[axis]):
                    push(a + 1, b + 1, here + MATCH_SCORE, (a, b))
                    if returns[b]:
                        push(a + 1, b + 2, here + MATCH_SCORE + RETURN_SCORE, (a, b))
    assigned: list[int | None] = [None] * L
    returned: list[int | None] = [None] * L
    a, b = L, M
    while (a, b) != (0, 0):
        pa, pb = back[(a, b)]
        if pa == a - 1 and pb < b:  # prompt pa met by rotation pb (and pb + 1, its return)
            assigned[pa] = pb
            if b == pb + 2:
                returned[pa] = pb + 1
        a, b = pa, pb
    return int(score[L, M]), assigned, returned


def _ordered_trials(labels, segments, options) -> tuple[list[Trial], set[int]]:
    returns = [i + 1 < len(segments) and is_return(segments[i], segments[i + 1], options)
               for i in range(len(segments))]
    best = None
    for perm, signs in _signed_permutations():
        score, assigned, returned = _align(labels, segments, returns, perm, signs)
        faults = sum(perm[i] != i or signs[i] < 0 for i in range(3))
        if best is None or (score, -faults) > (best[0], -best[1]):
            best = (score, faults, assigned, returned)
    _, _, assigned, returned = best
    used = {i for i in assigned + returned if i is not None}
    trials = [_trial(lab, segments, idx, back, options)
              for lab, idx, back in zip(labels, assigned, returned, strict=True)]
    return trials, used


def _window_trials(windows, segments, options) -> tuple[list[Trial], set[int]]:
    trials, used = [], set()
    for (axis, sign), t0, t1 in windows:
        inside = [i for i, s in enumerate(segments) if t0 <= 0.5 * (s.start_s + s.end_s) <= t1]
        back = None
        if len(inside) > 1 and is_return(segments[inside[0]], segments[inside[1]], options):
            back = inside[1]
        trials.append(_trial((axis, sign), segments, inside[0] if inside else None, back, options))
        used.update(inside)
    return trials, used


def _when(t_s: float, origin: tuple[float, str] | None) -> str:
    """A time for a note: ``12.3 s from the log start`` against ``origin`` (time s, its name), else ``t s``."""
    return f"{t_s:.1f} s" if origin is None else f"{t_s - origin[0]:.1f} s from {origin[1]}"


def _reference_trials(sensor: _Rates, segments, t_ref, omega_ref, options, notes,
                      origin) -> tuple[list[Trial], set[int]]:
    ref = _prepared(t_ref, omega_ref, options, "reference")
    trials, used = [], set()
    impure = 0
    for rseg in _detect(ref, options):
        if rseg.purity < options.purity_min:
            impure += 1
            continue
        t0, t1 = rseg.start_s - options.reference_margin_s, rseg.end_s + options.reference_margin_s
        if t0 < sensor.t[0] or t1 > sensor.t[-1]:
            notes.append(f"a reference rotation {rseg.label} at {_when(rseg.start_s, origin)} "
                         f"({rseg.end_s - rseg.start_s:.1f} s long) lies outside the sensor record")
            continue
        seg = _segment(sensor, t0, t1)
        overlaps = [max(0.0, min(t1, s.end_s) - max(t0, s.start_s)) for s in segments]
        index = int(np.argmax(overlaps)) if overlaps and max(overlaps) > 0.0 else None
        if index is not None:
            used.add(index)
        intended = (rseg.axis, rseg.sign)
        ref_deg = float(np.degrees(rseg.angle_rad))
        if seg.angle_rad < options.response_min * rseg.angle_rad:
            trials.append(Trial(rseg.label, "no-response", rseg.start_s, rseg.end_s, index, None, None,
                                float(np.degrees(seg.angle_rad)), ref_deg))
            continue
        trials.append(Trial(rseg.label, _status(intended, seg.label, seg.purity, options), rseg.start_s,
                            rseg.end_s, index, seg.label, seg.purity, float(np.degrees(seg.angle_rad)),
                            ref_deg))
    if impure:
        notes.append(f"{impure} reference rotation(s) about no single axis were not used")
    return trials, used


# --------------------------------------------------------------------------------------------
# Verdicts


def _reads_as(trial: Trial) -> tuple[int, int]:
    """What a rotation about +axis reads as, from one trial (its sign folded out)."""
    _, sign = parse_axis_label(trial.intended)
    axis, measured_sign = parse_axis_label(trial.measured)
    return axis, measured_sign * sign


def _guided_verdicts(trials: list[Trial], sensor: str, options: AxisCheckOptions) -> dict[str, AxisVerdict]:
    partial: dict[int, dict] = {}
    for i in range(3):
        mine = [k for k, t in enumerate(trials) if parse_axis_label(t.intended)[0] == i]
        found = [k for k in mine if trials[k].measured is not None]
        pure = [k for k in found if trials[k].purity >= options.purity_min]
        purity = float(np.median([trials[k].purity for k in found])) if found else None
        readings = {_reads_as(trials[k]) for k in pure}
        senses = {parse_axis_label(trials[k].intended)[1] for k in found}
        partial[i] = {"mine": tuple(mine), "found": found, "pure": pure, "purity": purity,
                      "readings": readings, "senses": senses}
    verdicts = {}
    for i, p in partial.items():
        name = AXES[i]
        reading = next(iter(p["readings"])) if len(p["readings"]) == 1 else None
        verdict, message = _guided_message(i, p, reading, partial, trials, sensor, options)
        verdicts[name] = AxisVerdict(name, verdict, message, axis_label(*reading) if reading else None,
                                     p["purity"], p["mine"])
    return verdicts


def _missing(name: str) -> str:
    return f"no rotation about {name} found: do the +{name} and -{name} rotations."


def _impure(name: str, purity: float, options: AxisCheckOptions) -> str:
    return (f"{name}: the rotations about {name} were not clean (purity {purity:.2f}, need "
            f"{options.purity_min:.2f}): turn about {name} only and repeat them.")


def _guided_message(i, p, reading, partial, trials, sensor, options) -> tuple[str, str]:
    name = AXES[i]
    if not p["found"]:
        if any(trials[k].status == "no-response" for k in p["mine"]):
            return "no-response", (f"{name} gyro shows no response: the reference turned about {name} but "
                                   f"the {sensor} measured (almost) nothing. Check the {name} gyro channel.")
        return "missing", _missing(name)
    if not p["pure"]:
        return "impure", _impure(name, p["purity"], options)
    if reading is None:
        seen = ", ".join(f"{trials[k].intended} measured as {trials[k].measured}" for k in p["pure"])
        return "inconsistent", f"{name} gave inconsistent readings ({seen}): repeat the {name} rotations."
    axis, sign = reading
    if axis == i and sign > 0:
        if p["senses"] != {1, -1}:
            have = next(iter(p["senses"]))
            return "incomplete", (f"{name}: only the {axis_label(i, have)} rotation was found; do the "
                                  f"{axis_label(i, -have)} rotation too.")
        return "ok", (f"{name} ok: rotations about +{name} and -{name} read as +{name} and -{name} "
                      f"(purity {p['purity']:.2f}).")
    other = AXES[axis]
    back = partial[axis]["readings"]
    measured = axis_label(axis, sign)
    sharing = [AXES[j] for j, q in partial.items() if j != i and len(q["readings"]) == 1
               and next(iter(q["readings"]))[0] == axis]
    if sharing:  # a swap or sign fault maps each axis to its own channel: this was a rotation not as prompted
        return "inconsistent", (f"rotations about {name} and {sharing[0]} both read as {other}: no wiring fault "
                                f"does that, so the rotations did not follow the prompts; repeat the {name} "
                                f"rotations.")
    shared = _shared_channel(partial)
    if shared is not None:  # the readings together are no wiring fault, so this one proves none either
        a, b, channel = shared
        return "inconsistent", (f"{name} read as {measured}, but the rotations about {a} and {b} both read as "
                                f"{channel}: no wiring fault does that, so the rotations did not follow the "
                                f"prompts; repeat the rotations.")
    if axis == i:
        return "negated", (f"{name} reads negated: a rotation about +{name} was measured as -{name}. "
                           f"Check the {sensor} driver's sign convention for the {name} gyro.")
    if len(back) == 1 and next(iter(back))[0] == i:
        first, second = sorted((name, other))
        return f"swapped-with-{other}", (
            f"{first} and {second} swapped: a rotation about +{name} was measured as {measured}, and one "
            f"about +{other} as {axis_label(*next(iter(back)))}. Check the {sensor} driver's axis order.")
    return f"swapped-with-{other}", (f"{name} reads as {measured}: a rotation about +{name} was measured as "
                                     f"{measured}. Check the {sensor} driver's axis order.")


def _shared_channel(partial) -> tuple[str, str, str] | None:
    """Two axes whose rotations read as one channel (axis, axis, channel), or None. A wiring fault
    (swap, sign) maps each axis to a channel of its own, so such readings show no fault."""
    seen: dict[int, int] = {}
    for j, q in partial.items():
        if len(q["readings"]) == 1:
            channel = next(iter(q["readings"]))[0]
            if channel in seen:
                return AXES[seen[channel]], AXES[j], AXES[channel]
            seen[channel] = j
    return None


def _unguided_verdicts(segments: list[RotationSegment], options: AxisCheckOptions) -> dict[str, AxisVerdict]:
    verdicts = {}
    for i, name in enumerate(AXES):
        mine = [s for s in segments if s.axis == i]
        pure = [s for s in mine if s.purity >= options.purity_min]
        senses = {s.sign for s in pure}
        purity = float(np.median([s.purity for s in mine])) if mine else None
        if not mine:
            verdict, message = "missing", _missing(name)
        elif not pure:
            verdict, message = "impure", _impure(name, purity, options)
        elif senses != {1, -1}:
            have = next(iter(senses))
            verdict = "incomplete"
            message = (f"{name}: only {axis_label(i, have)} rotations were found; do the "
                       f"{axis_label(i, -have)} rotation too.")
        else:
            verdict, message = "ok", (f"{name}: rotations about +{name} and -{name} found (purity "
                                      f"{purity:.2f}); sign and axis order not checked without a guided "
                                      f"sequence or a reference.")
        verdicts[name] = AxisVerdict(name, verdict, message, None, purity, ())
    return verdicts


# --------------------------------------------------------------------------------------------
# Entry point


def _parse_expected(expected) -> tuple[list, bool]:
    """Prompts as ``[(axis, sign)]`` (ordered) or ``[((axis, sign), t0, t1)]`` (windows)."""
    if isinstance(expected, str):
        raise CalibrationError(f"expected must be a list of labels like ['+X', '-X', ...], got the string "
                               f"{expected!r}")
    items = list(expected)
    if not items:
        raise CalibrationError("expected is empty: give the prompted rotations, e.g. ['+X', '-X', ...]")
    if all(isinstance(item, str) for item in items):
        return [parse_axis_label(item) for item in items], False
    windows = []
    for item in items:
        try:
            label, t0, t1 = item
            t0, t1 = float(t0), float(t1)
        except (TypeError, ValueError):
            raise CalibrationError(f"expected item {item!r} must be a label, or (label, t_start_s, t_end_s); "
                                   f"use one form for all items") from None
        if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
            raise CalibrationError(f"expected window {item!r} needs finite times with t_end > t_start")
        windows.append((parse_axis_label(label), t0, t1))
    return windows, True


def axis_check(t_s, omega, *, expected=None, reference=None, sensor: str = "sensor",
               options: AxisCheckOptions | None = None,
               time_origin: tuple[float, str] | None = None) -> AxisCheckResult:
    """Check the axes and signs of a gyro from a record of rotations about its axes (module notes).

    Parameters
    ----------
    t_s : (N,) s, strictly increasing, near-uniform sample times.
    omega : (N, 3) rad/s, the rates as the sensor reports them, in its own frame (GX3: μ;
        PHINS: body FSD as decoded).
    expected : guided mode — the prompted rotations in order (``["+X", "-X", …]``), or
        ``(label, t_start_s, t_end_s)`` windows, one per prompt.
    reference : reference mode — ``(t_ref (M,) s, omega_ref (M, 3) rad/s)``: rates of a
        sensor turning together with this one, expressed in this sensor's nominal axes.
    sensor : name used in the messages ("GX3", "PHINS").
    options : :class:`AxisCheckOptions`.
    time_origin : ``(t_s, name)``, e.g. ``(log start, "the log start")``: times in the notes are
        given as seconds from it (the result's fields keep the times of ``t_s``).

    Returns
    -------
    :class:`AxisCheckResult`. Raises :class:`CalibrationError` for malformed input.
    """
    options = options or AxisCheckOptions()
    if expected is not None and reference is not None:
        raise CalibrationError("give either expected (guided mode) or reference (reference mode), not both")
    rates = _prepared(t_s, omega, options, sensor)
    segments = _detect(rates, options)
    notes: list[str] = []
    trials: list[Trial] = []
    used: set[int] = set()
    if reference is not None:
        mode = "reference"
        try:
            t_ref, omega_ref = reference
        except (TypeError, ValueError):
            raise CalibrationError("reference must be a pair (t_ref_s, omega_ref_radps)") from None
        trials, used = _reference_trials(rates, segments, t_ref, omega_ref, options, notes, time_origin)
    elif expected is not None:
        mode = "guided"
        prompts, windowed = _parse_expected(expected)
        trials, used = (_window_trials if windowed else _ordered_trials)(prompts, segments, options)
    else:
        mode = "unguided"
    if mode == "unguided":
        axes = _unguided_verdicts(segments, options)
        used = set(range(len(segments)))
    else:
        axes = _guided_verdicts(trials, sensor, options)
    if not segments and mode != "reference":
        notes.insert(0, f"no rotation found: the rate never exceeded {rates.high:.3f} rad/s "
                        f"(noise floor {rates.floor:.4f} rad/s)")
    if mode == "reference" and not trials:
        notes.insert(0, f"no usable reference rotation found (reference rates never exceeded the threshold "
                        f"for a clean rotation of at least {options.min_angle_deg:g}°)")
    extra = [i for i in range(len(segments)) if i not in used]
    if extra and mode != "unguided":
        t0, origin = (0.0, None) if time_origin is None else time_origin
        notes.append(f"{len(extra)} detected rotation(s) matched no intended rotation"
                     + ("" if origin is None else f" (times in s from {origin})") + ": "
                     + ", ".join(f"{segments[i].label} at {segments[i].start_s - t0:.1f}" for i in extra)
                     + ("" if origin is not None else " s"))
    passed = all(v.ok for v in axes.values())
    return AxisCheckResult(passed, mode, sensor, mode != "unguided", axes, segments, trials, extra,
                           rates.bias, rates.floor, (rates.low, rates.high), options.purity_min, notes)
