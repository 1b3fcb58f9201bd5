"""Host clock and per-device clock discipline (DESIGN.md §4).

Model
-----
A sample stamped ``t_dev`` by the device (s, unwrapped: :mod:`acq.clock.tick_unwrap`) is received by
the host at ``t_host`` (s, :class:`HostClock`)::

    t_host = t0 + (1 + ε)·t_dev + L_min + λ,        λ ≥ 0                       (1)

``ε`` is the rate difference of the two clocks (``skew_ppm = ε·1e6``), ``L_min`` the smallest
latency the link ever has (USB polling floor, transmission time) and ``λ`` the jitter above it
(milliseconds of USB/scheduler jitter, 100 ms stalls after which samples come in a burst).
``t0`` and ``L_min`` cannot be told apart from the data, so the disciplined time estimates the
*earliest possible arrival*, true time + ``L_min``; ``t0`` as published includes ``L_min``.

Estimator: lower envelope by linear programming
-----------------------------------------------
Because ``λ ≥ 0``, every offset ``o = t_host − t_dev`` lies on or above the line
``t0 + ε·t_dev``. The estimate is the line that lies below all offsets and is as high as
possible on average: minimise ``Σ (o_i − a − b·t_dev,i)`` subject to ``o_i ≥ a + b·t_dev,i``
(the linear-programming skew estimator of Moon, Skelly & Towsley, INFOCOM 1999). Its optimum
is the edge of the lower convex hull of the points ``(t_dev, o)`` that spans the centroid
``mean(t_dev)``; with the skew bounded to ±``max_skew_ppm`` it is the supporting line of the
bounding slope when that edge is steeper. Why this: a least-squares fit of the offsets
follows the *mean* latency (biased by the jitter and every stall, ms here); a Kalman or
line fit of windowed minima is biased upward by a window minimum's ``J/(n+1)`` (0.5 ms for
20 samples of ``J`` = 10 ms jitter) which no filter removes. The hull only touches the lowest
samples, so jitter and stalls (which only ever add latency) cannot bias it, and its gap
above the floor shrinks like ``J/N`` with ``N`` samples, not ``J/√N``. A sawtooth like the
seed report's is what re-anchoring to single host times gives (libbot-style, reference/gx3.md
§3.3); here no ordinary sample is ever stamped with its host time.

Online (:class:`ClockDiscipline`): samples arrive in device-time order, so the hull is kept by
Andrew's monotone chain in amortised O(1) per sample. To follow a skew that wanders
(temperature), two hulls run staggered by ``window_s/2`` and the fit uses the older one, so
the fit always spans between ``window_s/2`` and ``window_s`` of the most recent data (a skew
drifting by ``r`` ppm/min is followed with a lag of ``window_s/4`` to ``window_s/2``, i.e. an
error of ``r·window_s/240`` to ``r·window_s/120`` ppm).

Offline (:func:`discipline_offline`): the whole record is used — segments come from an online
pass; in each segment, knots every ``window_s/4`` get the LP line of the samples within
``±window_s/2`` (two-sided, 60 s by default), and the line is blended linearly between knots.

Output: slewed, monotonic
-------------------------
The output for a sample is ``t_dev + (model offset at t_dev) + c``. When the model changes,
the correction ``c`` first absorbs the change (the output stays continuous), then is slewed
to zero by at most ``slew`` seconds per second of device time once locked (default 1 %, i.e.
≤ 100 µs per 10 ms sample; ``acquire_slew`` = 25 % before lock, when the first samples may be
seconds late). Between ordinary samples the output therefore advances by at least
``(1 + ε − slew)·Δt_dev > 0``: it never steps back and never jumps. Only at a re-anchor may it
jump — forward, to the new segment's model, never backward (if the new model would be earlier
than the last output, the output continues ``min_step_s`` after it and slews down).

Never after arrival
-------------------
No output is later than the host time passed with its sample: a model that would put a sample
after it (a fit still anchored on a stale backlog, a slew not yet done) gives way to the host
time — unless that would step back, which only a sample the host time already proves
impossible can ask for (then the output continues ``min_step_s`` after the last). The caller
(:mod:`acq.record.recorder`) passes for each sample not its read's return time but its
:func:`arrival_bounds`: the return time of a later read minus the device time between, where
that is earlier — so the frames of a backlog read put themselves before their arrival by the
device clock, and the freshest frame, not the stalest, anchors the fit.

Resets and steps
----------------
A sample is *inconsistent* with the current segment if its device time goes backwards, or if
its offset is below the fitted line by more than ``early_s`` (impossible, as latency ≥ 0; a
looser ``acquire_early_s`` while acquiring, when the line may still sit on late samples), or
above it by more than ``late_s``. Late samples keep being stamped from their device time (a
sample delivered after a stall is late but its device time is right). Early and backward
samples, whose device time is not trusted, are stamped one typical sample interval after the
previous output, but not before host time − ``late_s`` nor after host time (an upper bound
of their true time) — so a corrupt sample that arrives in a stall cannot push the following
samples' stamps ahead. Inconsistent samples that agree with each other are held as a pending
run; a run of ``confirm_n`` samples (late runs must also last ``persist_s`` of host time, so a
stall burst never qualifies) starts a new segment with an event ``"reset"`` (device time
went back) or ``"step"`` (offset jumped).
A run broken by an ordinary sample is dropped: early/backward samples are reported as a
``"glitch"`` and never enter the fit. ``update(..., reset=True)`` re-anchors at once (the
caller saw the counter restart, or sent the GX3 0xD7 timer command).

Nothing here is GX3-specific: the PHINS stream is disciplined the same way with
``t_dev`` = validity time (s of day unwrapped at midnight, or UTC s). Device-time
quantisation passes into the stamps (PHINS: 100 µs steps, so up to 100 µs).
"""

from __future__ import annotations

import math
import time
from bisect import bisect_left, bisect_right
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["ClockDiscipline", "ClockEvent", "ClockModel", "HostClock", "OfflineResult",
           "OfflineDiscipline", "OfflineSegment", "arrival_bounds", "discipline_offline", "host_clock"]


# ---------------------------------------------------------------------------------------------
# Host clock


class HostClock:
    """The one host time base: a monotonic clock (s) and its mapping to UTC.

    ``monotonic_ns`` and ``time_ns`` default to :func:`time.monotonic_ns` and
    :func:`time.time_ns`; tests inject fakes. The UTC mapping is taken once, at construction,
    as ``utc − monotonic`` read between two monotonic reads (the half-gap is its
    uncertainty); :meth:`mapping` also reports the mapping now, so a log shows how far the
    wall clock moved against the monotonic one (NTP slew, steps, suspend).
    """

    def __init__(self, monotonic_ns: Callable[[], int] = time.monotonic_ns,
                 time_ns: Callable[[], int] = time.time_ns) -> None:
        self._mono = monotonic_ns
        self._wall = time_ns
        self.mono_at_start_ns, self.utc_minus_mono_ns, self.mapping_uncertainty_ns = self._measure()

    def _measure(self) -> tuple[int, int, int]:
        m1 = int(self._mono())
        w = int(self._wall())
        m2 = int(self._mono())
        mid = (m1 + m2) // 2
        return mid, w - mid, (m2 - m1 + 1) // 2

    def now_ns(self) -> int:
        """Monotonic time now (ns)."""
        return int(self._mono())

    def now_s(self) -> float:
        """Monotonic time now (s) — the host time every sample is stamped with."""
        return self._mono() * 1e-9

    def to_utc_ns(self, t_mono_s: float | np.ndarray) -> int | np.ndarray:
        """UTC (ns since the Unix epoch) of monotonic time(s) ``t_mono_s`` (s), by the start mapping."""
        if isinstance(t_mono_s, np.ndarray):
            return np.round(t_mono_s * 1e9).astype(np.int64) + self.utc_minus_mono_ns
        return round(t_mono_s * 1e9) + self.utc_minus_mono_ns

    def mapping(self) -> dict:
        """The mapping for the log: clock name, start mapping, its uncertainty and the mapping now."""
        _, now_offset, _ = self._measure()
        return {"clock": "monotonic", "mono_at_start_ns": self.mono_at_start_ns,
                "utc_at_start_ns": self.mono_at_start_ns + self.utc_minus_mono_ns,
                "utc_minus_mono_ns": self.utc_minus_mono_ns,
                "uncertainty_ns": self.mapping_uncertainty_ns,
                "utc_minus_mono_now_ns": now_offset}


_HOST_CLOCK: HostClock | None = None


def host_clock() -> HostClock:
    """The process-wide :class:`HostClock` (created on first use)."""
    global _HOST_CLOCK
    if _HOST_CLOCK is None:
        _HOST_CLOCK = HostClock()
    return _HOST_CLOCK


# ---------------------------------------------------------------------------------------------
# Model and events


@dataclass(frozen=True)
class ClockModel:
    """Current clock model of one device stream, ``t_host ≈ t0 + (1 + ε)·t_dev`` (eq. 1).

    t0_s : s, host time at device time 0 (includes ``L_min``). skew_ppm : ε·1e6.
    t0_sigma_s, skew_sigma_ppm : 1-σ scale of the envelope error (see
    :meth:`ClockDiscipline.model`). state : ``"acquiring"`` (first segment, not yet locked),
    ``"reanchored"`` (after a reset/step, not yet locked) or ``"locked"``. n_samples : samples
    in the fit; span_s : device-time span of the fit. segment : 0-based segment index.
    t_dev_ref_s, t_host_ref_s : a point of the line inside the fit (precise where ``t0_s`` is
    not, e.g. with UTC device times). jitter_s : mean latency above the envelope.
    """

    t0_s: float
    skew_ppm: float
    t0_sigma_s: float
    skew_sigma_ppm: float
    state: str
    n_samples: int
    span_s: float
    segment: int
    t_dev_ref_s: float
    t_host_ref_s: float
    jitter_s: float

    def host_time(self, t_dev_s: float | np.ndarray) -> float | np.ndarray:
        """Model host time (earliest arrival) of device time(s) ``t_dev_s`` (s)."""
        return self.t_host_ref_s + (1.0 + self.skew_ppm * 1e-6) * (t_dev_s - self.t_dev_ref_s)

    def to_dict(self) -> dict:
        """Plain dict for a JSON channel; NaN/inf (no fit yet) become ``None``."""
        return _json_safe(asdict(self))


@dataclass(frozen=True)
class ClockEvent:
    """A discontinuity of a device clock.

    kind : ``"reset"`` (device time went back, or the caller said so), ``"step"`` (offset
    jumped, persistently) or ``"glitch"`` (isolated inconsistent samples, left out of the fit).
    index : 0-based update count of the first sample concerned; n_samples : how many.
    t_host_s : host time of that sample. offset_jump_s : new − old host−device offset (s), NaN
    if unknown. segment : segment index after the event.
    """

    kind: str
    index: int
    n_samples: int
    t_host_s: float
    offset_jump_s: float
    segment: int

    def to_dict(self) -> dict:
        """Plain dict for a JSON channel; a NaN ``offset_jump_s`` becomes ``None``."""
        return _json_safe(asdict(self))


def _json_safe(d: dict) -> dict:
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in d.items()}


# ---------------------------------------------------------------------------------------------
# Lower hull and the LP line


class _LowerHull:
    """Lower convex hull of points ``(x, y)`` added with increasing ``x`` (monotone chain).

    Also keeps the number of samples and the sum of their ``x`` (samples may be represented
    by fewer hull candidates, see :meth:`add_stats`), for the LP balance point.
    """

    __slots__ = ("xs", "ys", "n", "sum_x", "x_first", "x_last")

    def __init__(self) -> None:
        self.xs: list[float] = []
        self.ys: list[float] = []
        self.n = 0
        self.sum_x = 0.0
        self.x_first = math.nan
        self.x_last = math.nan

    def add_point(self, x: float, y: float) -> None:
        self.add_points((x,), (y,))

    def add_points(self, new_x, new_y) -> None:
        """Add points with increasing ``x`` (sequences of floats), one after the other (monotone chain)."""
        xs, ys = self.xs, self.ys
        pop_x, pop_y, push_x, push_y = xs.pop, ys.pop, xs.append, ys.append
        for x, y in zip(new_x, new_y, strict=True):
            while len(xs) >= 2:
                x0, y0, x1, y1 = xs[-2], ys[-2], xs[-1], ys[-1]
                if (x1 - x0) * (y - y0) - (y1 - y0) * (x - x0) > 0.0:
                    break
                pop_x()
                pop_y()
            push_x(x)
            push_y(y)
        if xs and math.isnan(self.x_first):
            self.x_first = new_x[0]
        if len(new_x):
            self.x_last = new_x[-1]

    def add_stats(self, n: int, sum_x: float) -> None:
        """Count ``n`` samples with ``Σx = sum_x`` (their hull candidates added separately)."""
        self.n += n
        self.sum_x += sum_x

    def add(self, x: float, y: float) -> None:
        self.add_point(x, y)
        self.add_stats(1, x)

    def fit(self, lo: float, hi: float, prior: float) -> tuple[float, float, float]:
        """LP line of the samples: :meth:`fit_at` their centroid."""
        return self.fit_at(self.sum_x / self.n, lo, hi, prior)

    def fit_at(self, x_bal: float, lo: float, hi: float, prior: float) -> tuple[float, float, float]:
        """Line ``(x_p, y_p, slope)`` below every point, highest at ``x_bal``, slope in [lo, hi]."""
        xs, ys = self.xs, self.ys
        k = len(xs)
        if k == 1:
            return xs[0], ys[0], min(max(prior, lo), hi)
        j = min(max(bisect_right(xs, x_bal) - 1, 0), k - 2)
        s = (ys[j + 1] - ys[j]) / (xs[j + 1] - xs[j])
        if s < lo:                      # supporting line of slope lo touches further right
            j += 1
            while j < k - 1 and (ys[j + 1] - ys[j]) < lo * (xs[j + 1] - xs[j]):
                j += 1
            return xs[j], ys[j], lo
        if s > hi:                      # ... of slope hi touches further left
            while j > 0 and (ys[j] - ys[j - 1]) > hi * (xs[j] - xs[j - 1]):
                j -= 1
            return xs[j], ys[j], hi
        return xs[j], ys[j], s


class _BlockHulls:
    """Lower hulls of consecutive blocks of points sorted by x (``px``, ``py`` lists; block ``b`` is
    points ``edges[b]`` … ``edges[b+1] − 1``), each built once: the hull of a run of points is then
    built from the hull vertices of the blocks it covers whole (the lower hull of a union is that of
    its parts' hulls) and the points of the blocks it covers in part — the offline fit's knots,
    each ``window_s`` wide every ``window_s/4``, take four blocks' vertices (a few each) instead of
    four blocks' points (:func:`_fit_segment`)."""

    def __init__(self, px: list[float], py: list[float], edges: list[int]) -> None:
        self.px, self.py, self.edges = px, py, edges
        self.vertices = []
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            block = _LowerHull()
            block.add_points(px[a:b], py[a:b])
            self.vertices.append((block.xs, block.ys))

    def hull(self, i0: int, i1: int) -> _LowerHull:
        """The lower hull of points ``i0`` … ``i1 − 1``."""
        edges, px, py = self.edges, self.px, self.py
        b0, b1 = bisect_left(edges, i0), bisect_right(edges, i1) - 1  # the blocks b0 … b1 − 1 lie inside
        out = _LowerHull()
        if b1 <= b0:
            out.add_points(px[i0:i1], py[i0:i1])
            return out
        out.add_points(px[i0:edges[b0]], py[i0:edges[b0]])
        for xs, ys in self.vertices[b0:b1]:
            out.add_points(xs, ys)
        out.add_points(px[edges[b1]:i1], py[edges[b1]:i1])
        return out


def _lp_line(x: np.ndarray, y: np.ndarray, x_bal: float, lo: float, hi: float,
             prior: float) -> tuple[float, float, float]:
    """LP line of points sorted by ``x`` with balance point ``x_bal``; see :meth:`_LowerHull.fit_at`."""
    hull = _LowerHull()
    hull.add_points(x.tolist(), y.tolist())
    return hull.fit_at(x_bal, lo, hi, prior)


def arrival_bounds(t_dev_s: list[float | None], t_host_s: list[float], resets: list[bool],
                   max_skew_ppm: float) -> list[float]:
    """Latest earliest-arrival host time (s) of each of successive samples, in stream order.

    t_dev_s : device times (s; None: the sample has none). t_host_s : host time (s) of the read
    that brought each sample. resets : the device clock restarted at that sample.

    A sample arrived by its read's host time; one ``Δ`` device seconds before a later sample was
    sent ``Δ·(1 + ε)`` before it, so its earliest possible arrival — what the disciplined time
    estimates (eq. 1) — is also at most the later sample's bound minus ``Δ·(1 − max_skew)``. The
    bound runs back along each run of increasing device times (a reset or a step back starts a
    new run; a sample without device time keeps its read's time and does not break the run), so
    a backlog delivered at open is bounded by the device clock from the freshest sample after it.
    """
    bounds = list(t_host_s)
    rate = 1.0 - max_skew_ppm * 1e-6
    later_d = later_b = None
    for i in range(len(t_dev_s) - 1, -1, -1):
        d = t_dev_s[i]
        if d is None:
            continue
        if later_d is not None and d <= later_d:
            bounds[i] = min(bounds[i], later_b - (later_d - d) * rate)
        later_d, later_b = (None, None) if resets[i] else (d, bounds[i])
    return bounds


# ---------------------------------------------------------------------------------------------
# Online discipline


@dataclass
class _Pending:
    kind: str = ""                                  # "late" | "early" | "backwards"
    idx: list[int] = field(default_factory=list)
    d: list[float] = field(default_factory=list)
    h: list[float] = field(default_factory=list)


BLOCK_SPAN = 0.01
"""Share of the fit's span a block of :meth:`ClockDiscipline.update_many` may cover with its model
frozen (its outputs then agree with :meth:`ClockDiscipline.update` to tens of µs)."""
EVENTS_ONLY_BLOCK_SPAN = 0.1
"""The same when only the events are wanted (``events_only``)."""


class ClockDiscipline:
    """Online discipline of one device clock to host time (module docstring: model, LP, slew).

    Parameters (s unless noted; default after the semicolon)
    ----------------------------------------------------------
    window_s : span of data the fit follows (between ``window_s/2`` and ``window_s``); 300.
    max_skew_ppm : bound on |ε| (ppm); 500. skew_prior_ppm : ε while the fit has one point; 0.
    lock_s : fit span after which the state is ``"locked"``; 10.
    early_s : offset below the line that marks an inconsistent sample once locked; 0.01.
    acquire_early_s : the same before lock (the line may still sit on late samples); 1.0.
    late_s : offset above the line that marks a late outlier (kept out of the fit); 0.25.
    persist_s : host time a late run must last to be a step; 2.0.
    confirm_n : samples of a consistent run that confirm a reset/step; 3.
    slew : largest correction rate once locked (s/s); 0.01.
    acquire_slew : the same before lock (the first samples may be seconds late, e.g. a stale
        port buffer); 0.25.
    min_step_s : output advance where no device-time interval applies (anomalies, repeated
        device times); 1e-6.
    resolution_s : device time resolution (PHINS validity time 1e-4); floors ``t0_sigma_s``; 1e-6.
    block_n : largest block :meth:`update_many` processes with a frozen model; 256.
    events_only : only the events and segments are wanted, not the outputs (the segmentation pass of
        :func:`discipline_offline`): a block may then cover :data:`EVENTS_ONLY_BLOCK_SPAN` of the
        fit's span instead of :data:`BLOCK_SPAN`, and run past a sample its model would put after
        its host time (the classification of residuals, early below ``early_s`` or late above
        ``late_s``, moves by the frozen model's change over the block: µs against ms); False.
    """

    def __init__(self, *, window_s: float = 300.0, max_skew_ppm: float = 500.0,
                 skew_prior_ppm: float = 0.0, lock_s: float = 10.0, early_s: float = 0.01,
                 acquire_early_s: float = 1.0, late_s: float = 0.25, persist_s: float = 2.0,
                 confirm_n: int = 3, slew: float = 0.01, acquire_slew: float = 0.25,
                 min_step_s: float = 1e-6,
                 resolution_s: float = 1e-6, block_n: int = 256, events_only: bool = False) -> None:
        positive = {"window_s": window_s, "max_skew_ppm": max_skew_ppm, "lock_s": lock_s,
                    "early_s": early_s, "acquire_early_s": acquire_early_s, "late_s": late_s,
                    "persist_s": persist_s, "min_step_s": min_step_s, "resolution_s": resolution_s}
        for name, value in positive.items():
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"ClockDiscipline: {name} must be a finite number > 0, got {value!r}")
        if not 0 < slew <= acquire_slew <= 0.5:
            raise ValueError(f"ClockDiscipline: need 0 < slew <= acquire_slew <= 0.5, got slew={slew!r}, "
                             f"acquire_slew={acquire_slew!r}")
        if max_skew_ppm > 1e4:
            raise ValueError(f"ClockDiscipline: max_skew_ppm must be <= 1e4 (1 %), got {max_skew_ppm!r}")
        if abs(skew_prior_ppm) > max_skew_ppm:
            raise ValueError(f"ClockDiscipline: |skew_prior_ppm|={abs(skew_prior_ppm)!r} exceeds "
                             f"max_skew_ppm={max_skew_ppm!r}")
        if int(confirm_n) < 1 or int(block_n) < 1:
            raise ValueError(f"ClockDiscipline: confirm_n and block_n must be ≥ 1, got {confirm_n!r}, "
                             f"{block_n!r}")
        self.window_s = float(window_s)
        self.max_skew_ppm = float(max_skew_ppm)
        self._lo = -max_skew_ppm * 1e-6
        self._hi = max_skew_ppm * 1e-6
        self._prior = skew_prior_ppm * 1e-6
        self.lock_s = float(lock_s)
        self.early_s = float(early_s)
        self.acquire_early_s = float(acquire_early_s)
        self.late_s = float(late_s)
        self.persist_s = float(persist_s)
        self.confirm_n = int(confirm_n)
        self.slew = float(slew)
        self.acquire_slew = float(acquire_slew)
        self.min_step_s = float(min_step_s)
        self.resolution_s = float(resolution_s)
        self.block_n = int(block_n)
        self.events_only = bool(events_only)
        self._block_span = EVENTS_ONLY_BLOCK_SPAN if events_only else BLOCK_SPAN
        self.events: list[ClockEvent] = []
        self.n_updates = 0
        self.n_late = 0
        self.n_glitch = 0
        self.segment = -1
        self._y_last = -math.inf
        self._pending = _Pending()
        self._seg_started = False
        self._c = 0.0

    # -- segment --------------------------------------------------------------------------

    def _start_segment(self, d: list[float], h: list[float]) -> None:
        """New segment anchored at the first of the samples ``(d, h)`` (all fed to the fit)."""
        self.segment += 1
        self._seg_started = True
        self._d_a, self._h_a = d[0], h[0]
        self._primary = _LowerHull()
        self._secondary: _LowerHull | None = None
        self._jitter = 0.0
        self._interval = 0.0                            # typical Δt_dev between samples
        self._state = "acquiring" if self.segment == 0 else "reanchored"
        self._pending = _Pending()
        for di, hi in zip(d, h, strict=True):
            x = di - self._d_a
            self._feed(x, (hi - self._h_a) - x)
        self._x_last = d[-1] - self._d_a
        self._line_used = self._line

    def _feed(self, x: float, y: float) -> None:
        """Add one accepted sample (segment coordinates) to the hulls, then refit."""
        self._primary.add(x, y)
        if self._secondary is not None:
            self._secondary.add(x, y)
        self._rotate(x, y)
        self._refit()

    def _rotate(self, x: float, y: float) -> None:
        """Staggered hulls: the primary spans [window/2, window] once running."""
        age = x - self._primary.x_first
        if self._secondary is not None and age >= self.window_s:
            self._primary, self._secondary = self._secondary, None
            age = x - self._primary.x_first
        if self._secondary is None and age >= 0.5 * self.window_s:
            self._secondary = _LowerHull()
            self._secondary.add(x, y)

    def _refit(self) -> None:
        self._line = self._primary.fit(self._lo, self._hi, self._prior)
        if self._state != "locked" and self._primary.x_last - self._primary.x_first >= self.lock_s:
            self._state = "locked"

    def _offset(self, x: float | np.ndarray, line: tuple[float, float, float] | None = None):
        """Model offset (segment coordinates) at ``x``."""
        xp, yp, s = self._line if line is None else line
        return yp + s * (x - xp)

    # -- public ---------------------------------------------------------------------------

    @property
    def state(self) -> str:
        return self._state if self._seg_started else "acquiring"

    def model(self) -> ClockModel:
        """The current model. Uncertainty scale: with ``J`` = 2·(mean latency above the line)
        (the spread of a uniform jitter), ``N`` samples over span ``T`` in the fit, the
        envelope height error is ``σ0 ≈ J/N`` and the slope error ``≈ √12·σ0/T`` — the size
        of the sample-free gap under a lower envelope of ``N`` points; ``σ0`` is floored by the
        quantisation noise ``resolution_s/√12``. A scale for plots and gating, not a
        calibrated interval."""
        if not self._seg_started:
            return ClockModel(math.nan, math.nan, math.inf, math.inf, "acquiring", 0, 0.0, -1,
                              math.nan, math.nan, math.nan)
        xp, yp, s = self._line
        p = self._primary
        span = p.x_last - p.x_first
        jit = 2.0 * self._jitter
        sig0 = max(jit / p.n, self.resolution_s / math.sqrt(12.0))
        sig_s = math.sqrt(12.0) * sig0 / span if span > 0 else math.inf
        d_ref = self._d_a + xp
        h_ref = self._h_a + xp + yp
        return ClockModel(t0_s=h_ref - (1.0 + s) * d_ref, skew_ppm=s * 1e6, t0_sigma_s=sig0,
                          skew_sigma_ppm=sig_s * 1e6, state=self._state, n_samples=p.n, span_s=span,
                          segment=self.segment, t_dev_ref_s=d_ref, t_host_ref_s=h_ref,
                          jitter_s=self._jitter)

    def update(self, t_dev_s: float, t_host_s: float, reset: bool = False) -> float:
        """Disciplined host time (s) of one sample.

        t_dev_s : device time (s, unwrapped). t_host_s : host receive time (s, monotonic).
        reset : the caller knows the device clock restarted — re-anchor now.
        """
        d = float(t_dev_s)
        h = float(t_host_s)
        if not (math.isfinite(d) and math.isfinite(h)):
            raise ValueError(f"ClockDiscipline.update: sample {self.n_updates} has non-finite time "
                             f"(t_dev_s={t_dev_s!r}, t_host_s={t_host_s!r})")
        idx = self.n_updates
        self.n_updates += 1
        if not self._seg_started or reset:
            self._drop_pending()
            if self._seg_started:
                self._event("reset", idx, 1, h, self._jump(d, h))
            self._start_segment([d], [h])
            return self._emit_anchor(d, h)

        x = d - self._d_a
        if x == self._x_last:                 # same device time again: nothing new to fit
            self._y_last += self.min_step_s
            return self._y_last
        y = (h - self._h_a) - x
        if x < self._x_last:
            kind = "backwards"
        else:
            r = y - self._offset(x)
            early = self.early_s if self._state == "locked" else self.acquire_early_s
            kind = "early" if r < -early else "late" if r > self.late_s else ""
        if not kind:
            if self._pending.kind:
                self._drop_pending()
            self._jitter += 0.01 * (min(r, 4.0 * self._jitter + 1e-3) - self._jitter)
            self._feed(x, y)
            return self._emit_tracked(x, h)
        if not self._hold(kind, idx, d, h):   # run not confirmed yet
            if kind == "late":
                self.n_late += 1
                return self._emit_tracked(x, h)
            return self._emit_untrusted(h)
        return self._emit_anchor(d, h)

    def update_many(self, t_dev_s: ArrayLike, t_host_s: ArrayLike) -> np.ndarray:
        """Disciplined host times (s) of samples in arrival order.

        t_dev_s, t_host_s : (N,) s. Same as calling :meth:`update` per sample, except that once
        locked, runs of ordinary samples are processed in blocks of up to ``block_n`` with the
        model frozen over the block; each block enters the hull as the lowest sample of every 8
        (in de-skewed coordinates, so the hull is the same to ``ε_residual × 8 samples``). Once
        converged the outputs agree with :meth:`update` to tens of microseconds (the model is
        updated a block later), and have the same accuracy.
        """
        d = np.asarray(t_dev_s, dtype=float)
        h = np.asarray(t_host_s, dtype=float)
        if d.ndim != 1 or d.shape != h.shape:
            raise ValueError(f"ClockDiscipline.update_many: t_dev_s and t_host_s must be 1-D of equal "
                             f"length, got shapes {d.shape} and {h.shape}")
        bad = ~(np.isfinite(d) & np.isfinite(h))
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"ClockDiscipline.update_many: sample {self.n_updates + i} has non-finite "
                             f"time (t_dev_s={d[i]!r}, t_host_s={h[i]!r})")
        n = len(d)
        out = np.empty(n)
        i = 0
        while i < n:
            k, block = self._fast_len(d, h, i) if self._seg_started and self._state == "locked" \
                and not self._pending.kind else (0, None)
            if k == 0:
                out[i] = self.update(d[i], h[i])
                i += 1
            else:
                out[i:i + k] = self._fast_block(*(v[:k] for v in block))
                i += k
        return out

    # -- block path -----------------------------------------------------------------------

    def _fast_len(self, d: np.ndarray, h: np.ndarray, i: int) -> tuple[int, tuple[np.ndarray, ...]]:
        """Length of the run of ordinary samples from ``i`` that stays within one hull period
        and whose outputs stay at or before their host times, and the block quantities of the
        samples looked at (:meth:`_fast_block` takes them for the run)."""
        j = min(len(d), i + self.block_n)
        x = d[i:j] - self._d_a
        y = (h[i:j] - self._h_a) - x
        off = self._offset(x)
        r = y - off
        dx = np.empty_like(x)
        dx[0] = x[0] - self._x_last
        np.subtract(x[1:], x[:-1], out=dx[1:])
        p = self._primary
        limit = min(p.x_first + (self.window_s if self._secondary is not None else 0.5 * self.window_s),
                    self._x_last + self._block_span * (p.x_last - p.x_first))
        c, out = self._block_outputs(x, off)
        ok = (dx > 0) & (r >= -self.early_s) & (r <= self.late_s) & (x < limit)
        if not self.events_only:
            ok &= out <= h[i:j]
        k = int(np.argmin(ok)) if not ok.all() else len(ok)
        return k, (x, y, off, r, c, out)

    def _block_outputs(self, x: np.ndarray, off: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Corrections and outputs of a block with the model frozen: continuity, then the slew
        limit in closed form (|c| falls by slew·Δx per sample)."""
        c0 = self._c + (self._offset(x[0], self._line_used) - off[0])
        c = np.sign(c0) * np.maximum(abs(c0) - self.slew * (x - self._x_last), 0.0)
        return c, self._h_a + x + off + c

    def _fast_block(self, x: np.ndarray, y: np.ndarray, off: np.ndarray, r: np.ndarray, c: np.ndarray,
                    out: np.ndarray) -> np.ndarray:
        """Take a run of ordinary samples (segment coordinates ``x``, ``y``; model offset ``off``,
        residual ``r = y − off``, correction ``c``, output ``out``, from :meth:`_fast_len`)."""
        # Hull candidates: the lowest de-skewed sample of every 8 (the first one if tied).
        n = len(x)
        groups = -(-n // 8)
        padded = np.full(groups * 8, np.inf)
        padded[:n] = r
        pick = np.argmin(padded.reshape(groups, 8), axis=1) + 8 * np.arange(groups)
        px, py = x[pick].tolist(), y[pick].tolist()
        for hull in (self._primary, self._secondary):
            if hull is not None:
                hull.add_points(px, py)
        sx, xl = float(x.sum()), float(x[-1])
        for hull in (self._primary, self._secondary):
            if hull is not None:
                hull.add_stats(n, sx)
                hull.x_last = xl
        rc = np.minimum(r, 4.0 * self._jitter + 1e-3)
        w = 0.99 ** n
        self._jitter = w * self._jitter + (1.0 - w) * float(rc.mean())
        self._line_used = self._line
        self._refit()
        self.n_updates += n
        self._interval += (1.0 - 0.9 ** n) * ((xl - self._x_last) / n - self._interval)
        self._c = float(c[-1])
        self._x_last = xl
        self._y_last = float(out[-1])
        return out

    # -- outputs --------------------------------------------------------------------------

    def _emit_tracked(self, x: float, h: float) -> float:
        """Output from the model at device time ``x``, slewed (module docstring), at most ``h``."""
        off = self._offset(x)
        c = self._c + (self._offset(x, self._line_used) - off)
        dx = x - self._x_last
        self._interval += 0.1 * (dx - self._interval)
        lim = (self.slew if self._state == "locked" else self.acquire_slew) * dx
        c -= min(max(c, -lim), lim)
        y = min(self._h_a + x + off + c, h)   # never after the sample's host time
        if y <= self._y_last:                 # only after host-stamped anomalies
            y = self._y_last + self.min_step_s
        c = y - (self._h_a + x + off)
        self._c, self._line_used, self._x_last, self._y_last = c, self._line, x, y
        return y

    def _emit_anchor(self, d: float, h: float) -> float:
        """First output of a new segment: the new model, at most ``h``, but never before the last output."""
        x = d - self._d_a
        target = self._h_a + x + self._offset(x)
        y = max(min(target, h), self._y_last + self.min_step_s)
        self._c, self._line_used, self._x_last, self._y_last = y - target, self._line, x, y
        return y

    def _emit_untrusted(self, h: float) -> float:
        """Output of a sample whose device time is not trusted (module docstring)."""
        guess = max(self._y_last + self._interval, h - self.late_s)
        self._y_last = max(min(guess, h), self._y_last + self.min_step_s)
        return self._y_last

    # -- anomalies ------------------------------------------------------------------------

    def _hold(self, kind: str, idx: int, d: float, h: float) -> bool:
        """Add an inconsistent sample to the pending run; True if that confirmed a new segment."""
        p = self._pending
        s = self._line[2]
        consistent = (p.kind == kind or (p.kind != "late" and kind != "late")) and p.d and d > p.d[-1] \
            and abs((h - d) - (p.h[-1] - p.d[-1]) - s * (d - p.d[-1])) <= self.late_s
        if not consistent:
            self._drop_pending()
            p = self._pending = _Pending(kind)
        p.idx.append(idx)
        p.d.append(d)
        p.h.append(h)
        if len(p.idx) < self.confirm_n or (p.kind == "late" and p.h[-1] - p.h[0] < self.persist_s):
            return False
        self._event("reset" if p.kind == "backwards" else "step", p.idx[0], len(p.idx), p.h[0],
                    self._jump(p.d[0], p.h[0]))
        self._start_segment(p.d, p.h)
        return True

    def _jump(self, d: float, h: float) -> float:
        """Offset of a sample minus the current model's offset at its device time (s)."""
        x = d - self._d_a
        return (h - self._h_a) - x - self._offset(x)

    def _drop_pending(self) -> None:
        p = self._pending
        if p.kind in ("early", "backwards"):
            self.n_glitch += len(p.idx)
            self._event("glitch", p.idx[0], len(p.idx), p.h[0], math.nan)
        self._pending = _Pending()

    def _event(self, kind: str, idx: int, n: int, h: float, jump: float) -> None:
        seg = self.segment + (kind != "glitch")
        self.events.append(ClockEvent(kind, idx, n, h, float(jump), seg))


# ---------------------------------------------------------------------------------------------
# Offline discipline


@dataclass(frozen=True)
class OfflineSegment:
    """One clock segment of a record, fitted with the whole record.

    start, stop : sample index range [start, stop). reason : ``"start"``, ``"reset"`` or
    ``"step"``. model : LP fit of the whole segment. knot_dev_s, knot_t0_s, knot_skew_ppm :
    (K,) the windowed fits the output blends between (device time of each knot, s; t0, s;
    skew, ppm). n_glitch : samples left out as glitches.
    """

    start: int
    stop: int
    reason: str
    model: ClockModel
    knot_dev_s: np.ndarray
    knot_t0_s: np.ndarray
    knot_skew_ppm: np.ndarray
    n_glitch: int


class OfflineResult(NamedTuple):
    """t_s : (N,) s, disciplined host time of every sample. segments : the clock segments."""

    t_s: np.ndarray
    segments: list[OfflineSegment]


def discipline_offline(t_dev_s: ArrayLike, t_host_s: ArrayLike, *, window_s: float = 60.0,
                       bin_s: float = 0.25, **online: float) -> OfflineResult:
    """Discipline a whole record, using samples before and after each one (module docstring).

    t_dev_s, t_host_s : (N,) s, device and host times in arrival order. window_s : span of
    each windowed LP fit (s); shorter than online because the fit is used at the window's
    centre, where a skew that drifts at rate ``dε/dt`` puts the chord below the curve by
    ``(dε/dt)·window²/8`` (1 ppm/min: 8 µs at 60 s, 190 µs at 300 s). bin_s : de-skewed bins
    whose lowest sample stands for the bin in the hull (s). ``online`` : further
    :class:`ClockDiscipline` parameters for the segmentation pass.

    Glitch samples (and early/backward samples still unresolved at the end) are stamped by
    interpolating their neighbours' times in sample order; the output is strictly increasing
    (by ≥ ``min_step_s``). Returns :class:`OfflineResult` ``(t_s, segments)``.
    """
    return OfflineDiscipline(window_s=window_s, bin_s=bin_s, **online).fit(t_dev_s, t_host_s)


class OfflineDiscipline:
    """:func:`discipline_offline` of a record read a piece at a time (a long log's windows).

    :meth:`fit` disciplines the samples held now — indices ``first`` … ``first + N − 1`` of the
    record, each call's ``first`` no smaller than the last's, and no sample between two calls left
    out — with the segmentation pass (the online :class:`ClockDiscipline`) fed only the samples it
    has not seen yet and kept from call to call. So overlapping pieces (a window and its margins)
    are segmented as one pass over the whole record segments them, the pass acquires once, at the
    record's start, and each sample goes through it once; the LP fits then use the samples held
    (module docstring: ±``window_s/2`` about each knot). ``start``: the record's first sample the
    pass is to see (a pass started afresh part way through a record). A piece's segments are the
    record's as far as the pass has confirmed them, so the pieces' right margins must outlast the
    confirmation of a step (``persist_s``, 2 s by default; acq.log.windows uses 60 s); their
    numbering and ``state`` count from the piece's start.
    """

    def __init__(self, *, window_s: float = 60.0, bin_s: float = 0.25, start: int = 0, **online: float) -> None:
        if not 0 < bin_s < window_s:
            raise ValueError(f"discipline_offline: need 0 < bin_s < window_s, got {bin_s!r}, {window_s!r}")
        self.window_s, self.bin_s = window_s, bin_s
        self.segmenter = ClockDiscipline(**online, events_only=True)
        self.start = start  # the record's index of the pass's first sample (its events count from it)
        self.fed = start  # the record's samples before this one the pass has seen (or skipped)

    def fit(self, t_dev_s: ArrayLike, t_host_s: ArrayLike, first: int = 0) -> OfflineResult:
        """Disciplined times of samples ``first`` … ``first + N − 1`` of the record (class docstring);
        the segments' sample indices count from ``first``."""
        d = np.asarray(t_dev_s, dtype=float)
        h = np.asarray(t_host_s, dtype=float)
        if d.ndim != 1 or d.shape != h.shape or len(d) == 0:
            raise ValueError(f"discipline_offline: t_dev_s and t_host_s must be 1-D, equal length and "
                             f"non-empty, got shapes {d.shape} and {h.shape}")
        if not self.start <= first <= self.fed:
            raise ValueError(f"OfflineDiscipline.fit: the samples start at {first}, outside the {self.start} … "
                             f"{self.fed} the segmentation pass has seen (a piece of the record was left out)")
        cd = self.segmenter
        n = len(d)
        if first + n > self.fed:
            cd.update_many(d[self.fed - first:], h[self.fed - first:])
            self.fed = first + n
        good = np.ones(n, bool)
        if cd._pending.kind in ("early", "backwards"):           # unresolved at the end: untrusted
            pending = np.asarray(cd._pending.idx, dtype=np.int64) + (self.start - first)
            good[pending[(pending >= 0) & (pending < n)]] = False
        bounds, reasons = [0], ["start"]
        for e in cd.events:
            i = e.index + self.start - first
            if e.kind == "glitch":
                good[max(i, 0):max(i + e.n_samples, 0)] = False
            elif i <= 0:
                reasons[0] = e.kind                              # the held samples' segment began there
            elif i < n:
                bounds.append(i)
                reasons.append(e.kind)
        bounds.append(n)
        t = np.full(n, np.nan)
        segments = []
        for a, b, why in zip(bounds[:-1], bounds[1:], reasons, strict=True):
            sel = np.flatnonzero(good[a:b]) + a
            ds = d[sel]
            sel = sel[ds > np.maximum.accumulate(np.concatenate(([-np.inf], ds[:-1])))]  # increasing only
            if not len(sel):  # a piece of a segment whose held samples are all glitches
                continue
            seg, t[sel] = _fit_segment(d[sel], h[sel], self.window_s, self.bin_s, cd._lo, cd._hi, cd._prior,
                                       cd.resolution_s)
            k = len(segments)
            state = "locked" if seg[0].span_s >= cd.lock_s else "acquiring" if k == 0 else "reanchored"
            segments.append(OfflineSegment(a, b, why, replace(seg[0], segment=k, state=state), *seg[1:],
                                           n_glitch=int(np.count_nonzero(~good[a:b]))))
        known = np.flatnonzero(np.isfinite(t))
        if not len(known):
            t = h.copy()  # no sample to fit: host time is all there is
        missing = np.flatnonzero(~np.isfinite(t))
        t[missing] = np.interp(missing, known, t[known])
        idx = np.arange(n) * cd.min_step_s
        t = np.maximum.accumulate(t - idx) + idx
        return OfflineResult(t, segments)


def _fit_segment(d: np.ndarray, h: np.ndarray, window_s: float, bin_s: float, lo: float, hi: float,
                 prior: float, resolution_s: float):
    """Windowed two-sided LP fits of one segment; returns ((model, knots...), t)."""
    x = d - d[0]
    y = (h - h[0]) - x
    bins = np.floor(x / bin_s).astype(np.int64)
    starts = np.flatnonzero(np.concatenate(([True], np.diff(bins) > 0)))
    counts = np.diff(np.append(starts, len(x)))
    sum_x = np.add.reduceat(x, starts)

    def candidates(skew: float) -> np.ndarray:
        r = y - skew * x
        rmin = np.minimum.reduceat(r, starts)
        first = np.flatnonzero(np.repeat(rmin, counts) == r)
        return first[np.searchsorted(first, starts)]

    def balance(i0: int, i1: int) -> float:
        """Mean x of the samples of bins [i0, i1)."""
        return float(sum_x[i0:i1].sum() / counts[i0:i1].sum())

    nb = len(starts)
    rough = candidates(prior)                        # bins' lowest samples, de-skewed by the prior
    line = _lp_line(x[rough], y[rough], balance(0, nb), lo, hi, prior)
    pick = candidates(line[2])                       # de-skewed by the first pass
    span = float(x[-1])
    step = 0.25 * window_s
    bx = x[starts]
    edges = np.unique(np.append(np.searchsorted(bx, step * np.arange(math.ceil(span / step) + 1)), nb))
    hulls = _BlockHulls(x[pick].tolist(), y[pick].tolist(), edges.tolist())
    line = hulls.hull(0, nb).fit_at(balance(0, nb), lo, hi, prior)
    if span <= window_s:
        knots_x = np.array([0.5 * span])
        lines = [line]
    else:
        knots_x = np.arange(0.5 * window_s, span - 0.5 * window_s + step, step)
        knots_x = np.unique(np.minimum(knots_x, span - 0.5 * window_s))
        lines = []
        for i0, i1 in np.searchsorted(bx, np.stack([knots_x - 0.5 * window_s, knots_x + 0.5 * window_s], 1)).tolist():
            lines.append(hulls.hull(i0, i1).fit_at(balance(i0, i1), lo, hi, prior) if i1 - i0 >= 2
                         else line)   # gap: whole segment
    xp, yp, sk = (np.array(v) for v in zip(*lines, strict=True))
    # Offset of every knot line at every sample, blended linearly between knots.
    pos = np.clip(np.interp(x, knots_x, np.arange(len(knots_x))), 0, len(knots_x) - 1)
    k0 = np.minimum(pos.astype(np.int64), len(knots_x) - 1)
    k1 = np.minimum(k0 + 1, len(knots_x) - 1)
    w = pos - k0
    off = (1 - w) * (yp[k0] + sk[k0] * (x - xp[k0])) + w * (yp[k1] + sk[k1] * (x - xp[k1]))
    t = h[0] + x + off
    # Whole-segment model, with the uncertainty scale of ClockDiscipline.model().
    gx, gy, gs = line
    jitter = float(np.mean(y - (gy + gs * (x - gx))))
    sig0 = max(2.0 * jitter / len(x), resolution_s / math.sqrt(12.0))
    d_ref, h_ref = d[0] + gx, h[0] + gx + gy
    model = ClockModel(t0_s=h_ref - (1 + gs) * d_ref, skew_ppm=gs * 1e6, t0_sigma_s=sig0,
                       skew_sigma_ppm=math.sqrt(12) * sig0 / span * 1e6 if span > 0 else math.inf,
                       state="locked", n_samples=len(x), span_s=span, segment=0, t_dev_ref_s=d_ref,
                       t_host_ref_s=h_ref, jitter_s=jitter)
    knot_d = d[0] + knots_x
    knot_t0 = h[0] + xp + yp - (1 + sk) * (d[0] + xp)
    return (model, knot_d, knot_t0, sk * 1e6), t

