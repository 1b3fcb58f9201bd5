"""Usable data for fine alignment: monotonic time, no gaps, both streams present (issue 5 §4).

* GX3: rows with non-finite values are dropped; the stream is split where its time goes
  backwards (a reset or the report's sawtooth, 1.4) and the longest monotonic run is used,
  because one time model cannot span a clock step. Steps longer than ``gap_factor`` × the
  median step are gaps: no interval may touch one.
* PHINS: samples that do not advance the time are dropped; an interval joins two consecutive
  kept samples and is dropped when it is longer than ``gap_factor`` × the median interval or
  spans a dropped sample. Rates come from attitude (:func:`calib.rates.rates_from_attitude`,
  per contiguous run so the coning term never looks across a gap) or from PHINS body rates
  (:func:`calib.rates.interval_means_from_rates`). With the PHINS velocity, the specific-force
  change used by the pole-flex term includes the linear acceleration (:func:`phins_intervals`).
* Selection: an interval is used when it lies in the user window (if any) and its image in
  GX3 time, widened by a margin that covers the time-offset search, lies inside the GX3 run
  and away from its gaps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from calib.errors import CalibrationError
from calib.rates import (
    GRAVITY_MPS2,
    RateIntegral,
    gravity_body,
    interval_means_from_rates,
    mid_attitudes,
    rates_from_attitude,
    smoothed_rate_derivative,
)

__all__ = ["GyroRun", "PhinsIntervals", "covered", "gyro_run", "phins_intervals", "select_intervals"]


@dataclass(frozen=True)
class GyroRun:
    """The GX3 run used: rates against GX3 time and the gaps inside it.

    gap_start, gap_end : (G,) s, GX3 time of the samples either side of each gap.
    """

    integral: RateIntegral
    gap_start: np.ndarray
    gap_end: np.ndarray
    dropped_samples: int
    backward_steps: int


@dataclass(frozen=True)
class PhinsIntervals:
    """PHINS intervals: edges (K,) s, mean body rates (K, 3) rad/s b, their smoothed derivative
    ``alpha_b`` (K, 3) rad/s² b; from the attitude (else None): mid attitude ``q_mid`` (K, 4),
    the specific force ``gravity_b`` (K, 3) m/s² in b minus its level value ``[0, 0, −g]``
    (mean of the edges) — gravity alone, or ``R_bwᵀ(a − g)`` with the linear acceleration ``a``
    when the velocity was given; ``run`` (K,) the index of the gap-free run of each."""

    t_start: np.ndarray
    t_end: np.ndarray
    omega_b: np.ndarray
    alpha_b: np.ndarray
    q_mid: np.ndarray | None
    gravity_b: np.ndarray | None
    run: np.ndarray
    dropped_samples: int


def _as_series(t_s, values, name: str, width: int) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(values, dtype=float)
    if t.ndim != 1 or v.shape != (t.size, width):
        raise CalibrationError(f"{name}: times must be (N,) and values ({t.size}, {width}), got {t.shape}, {v.shape}")
    return t, v


def _finite_rows(*arrays) -> np.ndarray | None:
    """Mask of rows finite in every array, or None when all are (the common, fast case)."""
    if all(np.isfinite(a).all() for a in arrays):
        return None
    mask = np.ones(arrays[0].shape[0], dtype=bool)
    for a in arrays:
        mask &= np.isfinite(a).reshape(a.shape[0], -1).all(axis=1)
    return mask


def _runs(breaks: np.ndarray, n: int) -> list[tuple[int, int]]:
    """Index runs [i0, i1) of n samples split before each index in ``breaks``."""
    edges = np.concatenate([[0], breaks, [n]]).astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def gyro_run(t_gx3, gyro_mu, gap_factor: float = 2.5) -> GyroRun:
    """Clean GX3 rates (s, rad/s μ): finite rows, longest monotonic run, gaps marked."""
    t, w = _as_series(t_gx3, gyro_mu, "GX3 rates", 3)
    finite = _finite_rows(t, w)
    if finite is not None:
        t, w = t[finite], w[finite]
    if t.size < 3:
        raise CalibrationError(f"GX3 rates: only {t.size} finite samples")
    backward = np.flatnonzero(np.diff(t) <= 0.0) + 1
    i0, i1 = max(_runs(backward, t.size), key=lambda r: t[r[1] - 1] - t[r[0]])
    tr, wr = t[i0:i1], w[i0:i1]
    if tr.size < 3:
        raise CalibrationError("GX3 rates: no monotonic run of at least 3 samples")
    step = np.diff(tr)
    gaps = np.flatnonzero(step > gap_factor * np.median(step[:: max(1, step.size // 100_000)]))
    return GyroRun(RateIntegral(tr, wr), tr[gaps], tr[gaps + 1], int(np.size(t_gx3) - tr.size),
                   int(backward.size))


def phins_intervals(t_phins, q_b_to_w=None, rates_b=None, *, velocity_ned=None, gap_factor: float = 1.5,
                    coning: bool = True, accel_window_s: float = 0.5,
                    velocity_window_s: float = 1.5) -> PhinsIntervals:
    """PHINS intervals from attitude ``q_b_to_w`` (N, 4) or body rates ``rates_b`` (N, 3) rad/s.

    With both given, the rates are used and the attitude only for the mid-interval attitude.
    ``alpha_b`` is :func:`calib.rates.smoothed_rate_derivative` over ``accel_window_s`` per run.
    ``velocity_ned`` (N, 3) m/s, NED, of the PHINS centre (with the attitude): its local
    quadratic-fit derivative over ``velocity_window_s`` is the linear acceleration ``a``, and
    ``gravity_b`` becomes the full specific-force change ``R_bwᵀ(a − g) − [0, 0, −g]``; a crane
    lift or the sway of a vehicle hanging on deck bends the pole as gravity does
    (:func:`calib.fine_align_model.flex_term`). Epochs with a non-finite velocity are dropped.
    """
    if q_b_to_w is None and rates_b is None:
        raise CalibrationError("PHINS data: give attitude (q_b_to_w) or body rates (rates_b)")
    t = np.asarray(t_phins, dtype=float)
    q = None if q_b_to_w is None else _as_series(t, q_b_to_w, "PHINS attitude", 4)[1]
    r = None if rates_b is None else _as_series(t, rates_b, "PHINS rates", 3)[1]
    v = None if velocity_ned is None or q is None else _as_series(t, velocity_ned, "PHINS velocity", 3)[1]
    finite = _finite_rows(t, *(x for x in (q, r, v) if x is not None))
    finite = np.ones(t.size, dtype=bool) if finite is None else finite
    running_max = np.maximum.accumulate(np.where(finite, t, -np.inf))
    keep = finite & np.concatenate([[True], t[1:] > running_max[:-1]])
    idx = np.flatnonzero(keep)
    if idx.size < 3:
        raise CalibrationError(f"PHINS data: only {idx.size} usable samples")
    tk = t[idx]
    step = np.diff(tk)
    contiguous = (np.diff(idx) == 1) & (step <= gap_factor * np.median(step))
    breaks = np.flatnonzero(~contiguous) + 1
    starts, ends, rates, accels, mids, grav, runs = [], [], [], [], [], [], []
    for a, b in _runs(breaks, idx.size):
        if b - a < 2:
            continue
        ts = tk[a:b]
        if r is not None:
            t0, t1, w = interval_means_from_rates(ts, r[idx[a:b]])
        else:
            _, w = rates_from_attitude(ts, q[idx[a:b]], interval_mean=coning)
            t0, t1 = ts[:-1], ts[1:]
        starts.append(t0)
        ends.append(t1)
        rates.append(w)
        runs.append(np.full(t0.size, len(runs)))
        accels.append(smoothed_rate_derivative(0.5 * (t0 + t1), w, accel_window_s))
        if q is not None:
            mids.append(mid_attitudes(q[idx[a:b]]))
            f = gravity_body(q[idx[a:b]])
            if v is not None:
                accel = smoothed_rate_derivative(ts, v[idx[a:b]], velocity_window_s, polyorder=4)
                f += Rotation.from_quat(q[idx[a:b]], scalar_first=True).inv().apply(accel)
            grav.append(0.5 * (f[1:] + f[:-1]) - [0.0, 0.0, -GRAVITY_MPS2])
    if not starts:
        raise CalibrationError("PHINS data: no two consecutive samples without a gap")

    def joined(parts):
        return np.concatenate(parts) if parts else None
    return PhinsIntervals(np.concatenate(starts), np.concatenate(ends), np.concatenate(rates),
                          np.concatenate(accels), joined(mids), joined(grav), np.concatenate(runs),
                          int(t.size - idx.size))


def select_intervals(phins: PhinsIntervals, gyro: GyroRun, *, window: tuple[float, float] | None,
                     time_offset_s: float, margin_s: float) -> np.ndarray:
    """Boolean mask (K,) of usable intervals (see module notes); ``window`` is PHINS time (s)."""
    keep = np.ones(phins.t_start.size, dtype=bool)
    if window is not None:
        w0, w1 = (float(v) for v in window)
        if not w1 > w0:
            raise CalibrationError(f"window ({w0}, {w1}): the end must be after the start")
        keep &= (phins.t_start >= w0) & (phins.t_end <= w1)
        if not keep.any():
            raise CalibrationError(
                f"window ({w0}, {w1}) holds no PHINS interval; the PHINS data span "
                f"[{phins.t_start[0]}, {phins.t_end[-1]}] s"
            )
    return keep & covered(gyro, phins.t_start - time_offset_s - margin_s, phins.t_end - time_offset_s + margin_s)


def covered(gyro: GyroRun, a, b) -> np.ndarray:
    """Mask (K,) of GX3-time intervals ``[a, b]`` (K,) s inside the GX3 run and clear of its gaps."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    low, high = gyro.integral.span
    ok = (a >= low) & (b <= high)
    if gyro.gap_start.size:
        first = np.searchsorted(gyro.gap_end, a, side="right")
        hit = first < gyro.gap_start.size
        hit[hit] = gyro.gap_start[first[hit]] < b[hit]
        ok &= ~hit
    return ok
