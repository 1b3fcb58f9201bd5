"""The live fusion pipeline: GX3 and PHINS samples as they arrive → :class:`~fusion.filters.live.LiveFilter`.

:class:`LiveFeed` takes decoded samples from the recorders' live tap (any thread:
:meth:`LiveFeed.add_gx3`, :meth:`LiveFeed.add_phins`, :meth:`LiveFeed.add_adv` only append to a
queue) and, in its own worker (:meth:`LiveFeed.process`, called by the deck session's fusion
thread), builds the per-GX3-sample fusion inputs the way :func:`fusion.model.inputs.align_inputs` does —
SLERP attitude, not-a-knot cubic splines of ω_b, f_b and v, α_b = dω_b/dt from the ω_b spline —
over a short window of the latest PHINS epochs (``WINDOW_EPOCHS``; the interpolants are built
once per window, then evaluated for all the samples it releases at once), and filters those
samples in one :meth:`~fusion.filters.live.LiveFilter.step_many` call, in time order (the same
estimates as one ``step`` per sample).

Latency. A GX3 sample at time ``t`` is *processable* once ``lookahead`` PHINS epochs
after the one following ``t`` have arrived, so that the splines are evaluated away from their
free end (``lookahead = 0``: interpolation up to the newest epoch, with the spline's end
effects). The filter thus lags the newest PHINS epoch by between ``lookahead`` and
``lookahead + 1`` PHINS intervals (at 20 Hz with the default ``lookahead = 1``: 50–100 ms),
plus the PHINS' own delivery latency. One PHINS epoch releases the GX3 samples of one interval
(five at 100 Hz) together; each costs its share of one interpolant build, one evaluation and one
``step_many`` call, and all are emitted when the call returns. :attr:`LiveFeed.stats` keeps that
per-sample processing cost and the delay from processable to emitted (perf counter): the 5 ms
budget.

Needs PHINS body rates and specific force (Std Bin); an NMEA-only PHINS cannot feed the
filter and :attr:`LiveFeed.unavailable` says so.

ADV (:meth:`LiveFeed.add_adv`, probe-XYZ water velocity): once the estimates cover an ADV
sample, the current at it is :func:`fusion.product.current.current_ned` over the latest
``CURRENT_WINDOW`` estimates (the offline formula and interpolation), kept in :attr:`LiveFeed.currents`.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp

from calib import frames
from fusion.errors import FusionError
from fusion.filters.live import LiveFilter
from fusion.model.inputs import FIELDS, FusionInputs

__all__ = ["CURRENT_WINDOW", "Current", "Estimate", "FeedStats", "LiveFeed"]

WINDOW_EPOCHS = 8
"""PHINS epochs kept behind the oldest pending GX3 sample for the interpolating splines (≥ 4)."""
CURRENT_WINDOW = 64
"""Latest estimates the current of new ADV samples is interpolated from (≥ 4)."""


@dataclass(frozen=True)
class Estimate:
    """The filter's output for one GX3 sample (GX3 host time ``t_s``, s); vectors (3,), frames as
    :mod:`fusion.filters.result`: Δv in b, velocities NED, biases μ. ``nis``: normalised
    innovation squared (≈ its degrees of freedom, 3, when healthy); ``alpha``: process-noise scale."""

    t_s: float
    dv_b_mps: np.ndarray
    sigma_dv_b_mps: np.ndarray
    v_adv_ned_mps: np.ndarray
    gyro_bias_radps: np.ndarray
    accel_bias_mps2: np.ndarray
    nis: float
    alpha: float
    converged: bool
    sigma_v_adv_ned_mps: np.ndarray
    flex_tilt_rad: np.ndarray
    q_b_to_w: np.ndarray


@dataclass(frozen=True)
class Current:
    """Ocean current at one ADV sample (host time ``t_s``, s): ``current_ned_mps`` (3,) and its
    1σ (3,), m/s, NED (:func:`fusion.product.current.current_ned`)."""

    t_s: float
    current_ned_mps: np.ndarray
    sigma_mps: np.ndarray


@dataclass
class FeedStats:
    """Counters and timing of a :class:`LiveFeed` (perf-counter seconds).

    cost_s : per-sample processing cost of each batch (batch wall time / samples), recent batches.
    delay_s : per sample, processable (its PHINS epoch queued) → estimate emitted, recent samples.
    dropped : GX3 samples that could not be interpolated (before the PHINS data or in a gap).
    """

    processed: int = 0
    dropped: int = 0
    batches: int = 0
    cost_s: deque = field(default_factory=lambda: deque(maxlen=2000))
    delay_s: deque = field(default_factory=lambda: deque(maxlen=20000))

    def summary(self) -> dict:
        """Medians, 99th percentiles and maxima (ms) of cost and delay; counts."""
        def ms(values, q):
            return float(np.percentile(np.asarray(values), q) * 1e3) if values else float("nan")
        return {"processed": self.processed, "dropped": self.dropped, "batches": self.batches,
                "cost_ms_median": ms(self.cost_s, 50), "cost_ms_p99": ms(self.cost_s, 99),
                "cost_ms_max": ms(self.cost_s, 100), "delay_ms_median": ms(self.delay_s, 50),
                "delay_ms_p99": ms(self.delay_s, 99), "delay_ms_max": ms(self.delay_s, 100)}


class LiveFeed:
    """Live samples in, one :class:`Estimate` per GX3 sample out (module notes).

    Parameters
    ----------
    live_filter : from :func:`fusion.filters.make_filter`.
    time_map : GX3 time → PHINS time (s), e.g. ``lambda t: t + τ`` with the fine alignment's
        offset (affine); None: the two clocks agree (both disciplined to the host clock). The
        PHINS epochs are moved onto the GX3 timeline by its inverse, so estimates and currents
        are stamped on the host timeline the GX3 and the ADV share, when their samples were
        measured — as :mod:`fusion.offline.fuse_log` does (the PHINS clock lags by its output latency).
    lookahead : PHINS epochs required after the interval holding a GX3 sample (module notes).
    max_gap_s : a PHINS step longer than this is a gap (GX3 samples inside it are dropped).
    history : estimates kept in :attr:`estimates` for display.
    on_estimate : called (in the processing thread) with each batch of new estimates.
    """

    def __init__(self, live_filter: LiveFilter, *, time_map: Callable[[np.ndarray], np.ndarray] | None = None,
                 lookahead: int = 1, max_gap_s: float = 1.0, history: int = 6000,
                 on_estimate: Callable[[list[Estimate]], None] | None = None):
        if lookahead < 0:
            raise FusionError(f"lookahead must be ≥ 0 PHINS epochs, got {lookahead}")
        self.filter = live_filter
        self.time_map = time_map
        self.lookahead = lookahead
        self.max_gap_s = max_gap_s
        self.on_estimate = on_estimate
        self.estimates: deque[Estimate] = deque(maxlen=history)
        self.currents: deque[Current] = deque(maxlen=history)
        self.adv_seen = False
        self._adv: list[tuple[float, np.ndarray]] = []  # ADV samples waiting for estimates around them
        self.stats = FeedStats()
        self.unavailable: str | None = None
        self._queue: deque = deque()  # ("g"|"p", row, perf time queued), appended by any thread
        self._wake = threading.Event()
        self._lock = threading.Lock()  # guards estimates, currents and stats against readers in other threads
        self._gx3: list[tuple] = []    # pending (t_phins, gyro, accel, perf queued), time order
        self._phins: list[tuple] = []  # window (t, roll, pitch, heading, rates, accel, vel, perf queued)
        self._last_t = -np.inf         # time of the last sample filtered
        self._interp: _PhinsInterpolant | None = None
        self._inverse: tuple[float, float, float] | None = None  # (t, time_map(t), slope) of the inverse

    # -- any thread ------------------------------------------------------------------------
    def add_gx3(self, t_s: float, gyro_radps, accel_mps2) -> None:
        """Queue one GX3 sample: time (s, GX3 clock), rates (3,) rad/s μ, specific force (3,) m/s² μ."""
        self._queue.append(("g", (t_s, gyro_radps, accel_mps2), time.perf_counter()))
        self._wake.set()

    def add_phins(self, t_s: float, roll_rad: float, pitch_rad: float, heading_rad: float, rates_b_radps,
                  accel_b_mps2, vel_ned_mps) -> None:
        """Queue one PHINS epoch (s; rad; ω_b (3,) rad/s b; f_b (3,) m/s² b; v (3,) m/s NED).
        Rates or specific force None (an NMEA PHINS) mark the feed :attr:`unavailable`."""
        if rates_b_radps is None or accel_b_mps2 is None or vel_ned_mps is None:
            self.unavailable = ("the PHINS sends no body rates / specific force (NMEA): live fusion needs "
                                "its Std Bin output")
            return
        self._queue.append(("p", (t_s, roll_rad, pitch_rad, heading_rad, rates_b_radps, accel_b_mps2,
                                  vel_ned_mps), time.perf_counter()))
        self._wake.set()

    def add_adv(self, t_s: float, vel_xyz_mps) -> None:
        """Queue one ADV sample: time (s, host-disciplined) and probe-XYZ water velocity (3,) m/s."""
        self._queue.append(("a", (t_s, vel_xyz_mps), time.perf_counter()))
        self._wake.set()

    def snapshot(self) -> tuple[list[Estimate], list[Current], dict]:
        """Copies of :attr:`estimates` and :attr:`currents` and :meth:`FeedStats.summary`, safe from any thread."""
        with self._lock:
            estimates, currents = list(self.estimates), list(self.currents)
            cost, delay = list(self.stats.cost_s), list(self.stats.delay_s)
            counts = (self.stats.processed, self.stats.dropped, self.stats.batches)
        stats = FeedStats(*counts, cost_s=deque(cost), delay_s=deque(delay))
        return estimates, currents, stats.summary()

    def wait(self, timeout_s: float) -> bool:
        """Block until something was queued (True) or ``timeout_s`` passed (False)."""
        woke = self._wake.wait(timeout_s)
        self._wake.clear()
        return woke

    # -- the processing thread -------------------------------------------------------------
    def process(self) -> list[Estimate]:
        """Take what was queued, filter every GX3 sample that became processable; return the new estimates."""
        self._drain()
        out: list[Estimate] = []
        while True:
            batch = self._processable()
            if batch is None:
                break
            out.extend(self._filter(*batch))
        if out and self._adv:
            self._currents()
        if out and self.on_estimate is not None:
            self.on_estimate(out)
        return out

    def _drain(self) -> None:  # the processing thread only
        while self._queue:
            kind, row, queued = self._queue.popleft()
            if kind == "g":
                self._gx3.append((float(row[0]), row[1], row[2], queued))
            elif kind == "a":
                self.adv_seen = True
                self._adv.append((float(row[0]), np.asarray(row[1], dtype=float)))
            else:
                row = (self._to_gx3_time(float(row[0])), *row[1:])
                if not self._phins or row[0] > self._phins[-1][0]:
                    self._phins.append((*row, queued))
        self._gx3.sort(key=lambda r: r[0])  # two recorder threads: arrival order is nearly, not exactly, time order

    def _to_gx3_time(self, t_phins: float) -> float:
        """PHINS time → GX3 time: the inverse of the affine ``time_map``, from two of its values."""
        if self.time_map is None:
            return t_phins
        if self._inverse is None:
            lo, hi = (float(v) for v in self.time_map(np.array([t_phins, t_phins + 1.0])))
            self._inverse = (t_phins, lo, hi - lo)
        t_ref, f_ref, slope = self._inverse
        return t_ref + (t_phins - f_ref) / slope

    def _processable(self):
        """(GX3 rows, PHINS window, perf time processable) of the next batch, or None."""
        if self._gx3 and self._gx3[0][0] <= self._last_t:
            self.stats.dropped += sum(1 for r in self._gx3 if r[0] <= self._last_t)
            self._gx3 = [r for r in self._gx3 if r[0] > self._last_t]
        if len(self._phins) < 2 + self.lookahead or not self._gx3:
            return None
        t_p = np.array([r[0] for r in self._phins])
        limit_index = len(t_p) - 1 - self.lookahead  # GX3 samples up to this epoch are processable
        if self._gx3[0][0] < t_p[0]:  # before the PHINS window: never interpolable
            self.stats.dropped += sum(1 for r in self._gx3 if r[0] < t_p[0])
            self._gx3 = [r for r in self._gx3 if r[0] >= t_p[0]]
            if not self._gx3:
                return None
        n = 0
        while n < len(self._gx3) and self._gx3[n][0] <= t_p[limit_index]:
            n += 1
        if n == 0:
            self._trim(t_p)
            return None
        rows, self._gx3 = self._gx3[:n], self._gx3[n:]
        last = int(np.searchsorted(t_p, rows[-1][0], side="left"))  # epoch at or after the last sample
        ready = self._phins[min(last + self.lookahead, len(t_p) - 1)][-1]
        first = max(0, int(np.searchsorted(t_p, rows[0][0], side="right")) - WINDOW_EPOCHS // 2)
        window = self._phins[first:]
        self._trim(t_p, rows[-1][0])
        return rows, window, ready

    def _trim(self, t_p: np.ndarray, t_done: float | None = None) -> None:
        """Forget PHINS epochs no longer needed (keep WINDOW_EPOCHS before the next sample)."""
        t_next = self._gx3[0][0] if self._gx3 else (t_done if t_done is not None else t_p[-1])
        keep_from = max(0, int(np.searchsorted(t_p, t_next, side="right")) - WINDOW_EPOCHS)
        if keep_from:
            del self._phins[:keep_from]

    def _filter(self, rows, window, ready: float) -> list[Estimate]:
        start = time.perf_counter()
        n = len(rows)
        key = (window[0][0], window[-1][0])
        if self._interp is None or self._interp.key != key:
            self._interp = _PhinsInterpolant(window, self.max_gap_s)
        inputs, used = self._interp.samples(np.array([r[0] for r in rows], dtype=float),
                                            np.array([r[1] for r in rows], dtype=float),
                                            np.array([r[2] for r in rows], dtype=float))
        out = [] if inputs is None else self._step(inputs)
        done = time.perf_counter()
        if out:
            self._last_t = out[-1].t_s
        with self._lock:
            self.stats.dropped += n - len(out)
            self.stats.processed += len(out)
            self.stats.batches += 1
            self.stats.cost_s.append((done - start) / n)
            self.stats.delay_s.extend(done - max(ready, r[3]) for r, u in zip(rows, used, strict=True) if u)
            self.estimates.extend(out)
        return out

    def _step(self, inputs: FusionInputs) -> list[Estimate]:
        """Filter a burst of samples in one :meth:`LiveFilter.step_many` call; their estimates."""
        f = self.filter
        f.step_many(inputs)
        c = f.columns
        return [Estimate(t, c["dv_b_mps"][i], c["sigma_dv_b_mps"][i], c["v_adv_ned_mps"][i], c["gyro_bias_radps"][i],
                         c["accel_bias_mps2"][i], float(c["nis"][i]), float(c["alpha"][i]), bool(c["converged"][i]),
                         c["sigma_v_adv_ned_mps"][i], c["flex_tilt_rad"][i], inputs.q_b_to_w[i])
                for i, t in enumerate(inputs.t_s.tolist())]

    def _currents(self) -> None:
        """Currents of the queued ADV samples the latest estimates cover (older ones are dropped)."""
        from acq.samples import AdvSamples
        from fusion.filters.result import FusionResult
        from fusion.product.current import current_ned

        window = list(self.estimates)[-CURRENT_WINDOW:]
        t0, t1 = window[0].t_s, window[-1].t_s
        self._adv = [a for a in self._adv if a[0] >= t0]
        ready = [a for a in self._adv if a[0] <= t1]
        if len(window) < 4 or not ready:
            return
        self._adv = [a for a in self._adv if a[0] > t1]
        n = len(window)
        stack = lambda name: np.array([getattr(e, name) for e in window], dtype=float)  # noqa: E731
        zeros3, zeros1 = np.zeros((n, 3)), np.zeros(n)
        head = FusionResult(  # only the head velocity, its 1σ and the flex tilt enter current_ned
            model="live", smoothed=False, t_s=stack("t_s"), dv_b_mps=stack("dv_b_mps"),
            sigma_dv_b_mps=stack("sigma_dv_b_mps"), cov_dv_b=np.zeros((n, 3, 3)), v_mu_ned_mps=zeros3,
            sigma_v_mu_ned_mps=zeros3, v_adv_ned_mps=stack("v_adv_ned_mps"),
            sigma_v_adv_ned_mps=stack("sigma_v_adv_ned_mps"), gyro_bias_radps=stack("gyro_bias_radps"),
            sigma_gyro_bias_radps=zeros3, accel_bias_mps2=stack("accel_bias_mps2"), sigma_accel_bias_mps2=zeros3,
            flex_tilt_rad=stack("flex_tilt_rad"), nis=zeros1, alpha=zeros1, beta=zeros1)
        m = len(ready)
        adv = AdvSamples(t_s=np.array([a[0] for a in ready]), vel_xyz_mps=np.array([a[1] for a in ready]),
                         correlation_pct=np.full((m, 3), np.nan), pressure_dbar=np.full(m, np.nan))
        try:
            result = current_ned(head, stack("q_b_to_w"), adv, self.filter.model.geometry.q_b_to_adv)
        except FusionError:
            return
        with self._lock:
            self.currents.extend(Current(float(t), c, s) for t, c, s in zip(
                result.t_s, result.current_ned_mps, result.sigma_current_ned_mps, strict=True))


class _PhinsInterpolant:
    """The PHINS quantities of a window of epochs at any time inside it, as :func:`fusion.model.inputs.align_inputs`
    computes them (SLERP attitude; not-a-knot cubic splines of ω_b, f_b and v; α_b the derivative
    of the ω_b spline; stretches split at steps longer than ``max_gap_s``, those of fewer than 4
    epochs unused) — built once per window, evaluated for the GX3 samples of each batch.

    window : rows (t_s, roll, pitch, heading, ω_b (3,), f_b (3,), v (3,), …) in time order.
    """

    def __init__(self, window, max_gap_s: float):
        self.key = (window[0][0], window[-1][0])
        t = np.array([r[0] for r in window], dtype=float)
        breaks = np.flatnonzero(np.diff(t) > max_gap_s)
        starts = np.concatenate([[0], breaks + 1])
        ends = np.concatenate([breaks, [len(t) - 1]])
        self.spans = []
        for i, j in zip(starts, ends, strict=True):
            if j - i < 3:
                continue
            rows = window[i:j + 1]
            tp = t[i:j + 1]
            col = lambda k, rows=rows: np.array([r[k] for r in rows], dtype=float)  # noqa: E731
            q = frames.quat_from_rph(col(1), col(2), col(3))
            # ω_b, f_b and v in one spline of 9 columns (each column's spline is the one it would have alone)
            spline = CubicSpline(tp, np.hstack([col(4), col(5), col(6)]), axis=0)
            self.spans.append((tp[0], tp[-1], Slerp(tp, Rotation.from_quat(q, scalar_first=True)), spline,
                               spline.derivative()))

    def samples(self, t_s: np.ndarray, gyro_radps: np.ndarray, accel_mps2: np.ndarray
                ) -> tuple[FusionInputs | None, np.ndarray]:
        """The fusion inputs of GX3 samples at times ``t_s`` (L,) (increasing) with rates and
        specific force (L, 3), for those inside the spans (None if none), and which those are (L,) bool."""
        used = np.zeros(len(t_s), dtype=bool)
        parts: dict[str, list[np.ndarray]] = {name: [] for name in FIELDS}
        for lo, hi, slerp, spline, rate in self.spans:
            inside = (t_s >= lo) & (t_s <= hi)
            if not np.any(inside):
                continue
            used |= inside
            tk = t_s[inside]
            values = spline(tk)
            for name, value in (("t_s", tk), ("omega_mu_radps", gyro_radps[inside]), ("f_mu_mps2", accel_mps2[inside]),
                                ("q_b_to_w", frames.canonical(slerp(tk).as_quat(scalar_first=True))),
                                ("omega_b_radps", values[:, 0:3]), ("alpha_b_radps2", rate(tk)[:, 0:3]),
                                ("f_b_mps2", values[:, 3:6]), ("vel_ned_mps", values[:, 6:9])):
                parts[name].append(value)
        if not np.any(used):
            return None, used
        return FusionInputs(**{name: np.concatenate(value) for name, value in parts.items()}), used
