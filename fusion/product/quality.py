"""Quality flags of the current product, per ADV sample (issue 8 §1).

API (for ``polecal fuse``, called once per window of a few minutes)::

    cur = fill_missing(current_ned(fusion, q_b_to_w, adv, q_b_to_adv), adv.t_s)
    flags = quality_flags(cur, adv, fusion, events=all_events_so_far, options=QualityOptions())
    screen = screen_spectra(cur.t_s, cur.v_adv_ned_mps, cur.current_ned_mps)   # optional, per window

``flags`` (M,) int8 is aligned with ``cur.t_s``; a bit set means "suspect for that reason" (CF
``flag_masks`` / ``flag_meanings``: :data:`FLAG_MASKS`, :data:`FLAG_MEANINGS`):

=====  ==============================  ===================================================================
bit    meaning                         set when
=====  ==============================  ===================================================================
1      low_beam_correlation            any beam's correlation < ``min_correlation_pct`` (default 70 %, the
                                       Nortek Comprehensive Manual's rule of thumb, checked beam by beam)
2      fusion_filter_unsettled         within a filter start or divergence/recovery period — from
                                       ``divergence_lead_s`` before a ``start``/``divergence`` event to
                                       ``settle_s`` after the next ``converged`` event (at most
                                       ``recovery_max_s`` after the event) — or where the running mean NIS
                                       over ``nis_window_s`` exceeds its χ² bound (``nis_probability``)
4      head_motion_dominates           in the ``screen_window_s`` window holding the sample, some band in
                                       ``screen_band_hz`` has S(head velocity) > ``screen_ratio`` ·
                                       S(corrected current) on some axis — the screening rule of Kilcher
                                       et al. 2017 (reference/anchors.md §1.4, ratio 3). It concerns the
                                       *fluctuations* (spectra, turbulence) in that window, not the mean
8      fusion_missing                  no fused head motion at the sample (current NaN, see fill_missing)
16     fusion_interpolated_across_gap  the fusion grid has a gap (step > ``gap_factor`` × nominal) around
                                       the sample, so the head motion there is interpolated, not measured
=====  ==============================  ===================================================================

Chunk by chunk: windows of the spectral screen are cut at multiples of ``screen_window_s`` in
``t_s``, so windows whose boundaries are such multiples give the same flags as the whole log
(a window cut elsewhere is screened on the part it holds; a part shorter than
``screen_min_s`` is not screened). The NIS mean needs ``nis_window_s / 2`` of fusion samples
beyond each end of the ADV window (pass a fusion slice that overlaps by that much); ``events``
must hold the events so far, not only this window's (they are few: keep a running list). No
other state is carried between windows.

On an AUV the vehicle's own oscillations (0.1–0.4 Hz) and the pole's flex resonance dwarf the
turbulence, so bit 4 is set in most windows of a dive (bench/RESULTS.md, ``current``): it tells
turbulence users to drop the bands in :func:`screen_spectra`'s ``contaminated`` mask; it says
nothing against the mean current. Narrow ``screen_band_hz`` to screen only a band of interest.

The screen assumes uniformly sampled ADV data within a window (missing rows are dropped before
the spectra, which is exact only for gaps at the window's ends).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import welch
from scipy.stats import chi2

from acq.samples import AdvSamples
from fusion.errors import FusionError
from fusion.filters.result import FusionEvent, FusionResult
from fusion.product.current import CurrentResult

__all__ = ["AGAINST_THE_CURRENT", "FLAG_MASKS", "FLAG_MEANINGS", "FUSION_INTERPOLATED", "FUSION_MISSING",
           "FUSION_UNSETTLED", "HEAD_MOTION_DOMINATES", "LOW_CORRELATION", "QualityOptions", "SpectralScreen",
           "fill_missing", "quality_flags", "screen_spectra", "unsettled_periods"]

LOW_CORRELATION = 1
FUSION_UNSETTLED = 2
HEAD_MOTION_DOMINATES = 4
FUSION_MISSING = 8
FUSION_INTERPOLATED = 16
FLAG_MASKS = (LOW_CORRELATION, FUSION_UNSETTLED, HEAD_MOTION_DOMINATES, FUSION_MISSING, FUSION_INTERPOLATED)
AGAINST_THE_CURRENT = LOW_CORRELATION | FUSION_UNSETTLED | FUSION_MISSING | FUSION_INTERPOLATED
"""The flags that speak against a sample's current itself; ``head_motion_dominates`` screens the
turbulence spectra of its window and says nothing against the mean current (module notes)."""
FLAG_MEANINGS = ("low_beam_correlation", "fusion_filter_unsettled", "head_motion_dominates", "fusion_missing",
                 "fusion_interpolated_across_gap")
"""CF ``flag_masks`` and ``flag_meanings`` (module docstring), in the same order."""

NIS_DOF = 2
"""Components of the gyro innovation the monitor tests (fusion.filters.monitor: m = 2)."""


@dataclass(frozen=True)
class QualityOptions:
    """Thresholds of :func:`quality_flags` (module docstring); times in s, frequencies in Hz."""

    min_correlation_pct: float = 70.0
    divergence_lead_s: float = 2.0
    settle_s: float = 10.0
    recovery_max_s: float = 120.0
    nis_window_s: float = 5.0
    nis_probability: float = 1e-6
    screen_window_s: float = 60.0
    screen_segment_s: float = 8.0
    screen_min_s: float = 8.0
    screen_ratio: float = 3.0
    screen_band_hz: tuple[float, float] = (0.1, math.inf)
    gap_factor: float = 2.5

    def __post_init__(self):
        for name in ("nis_window_s", "screen_window_s", "screen_segment_s", "screen_min_s", "screen_ratio",
                     "gap_factor", "recovery_max_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise FusionError(f"quality option {name} must be a positive number, got {value!r}")
        for name in ("divergence_lead_s", "settle_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise FusionError(f"quality option {name} must be ≥ 0, got {value!r}")
        if not 0.0 <= self.min_correlation_pct <= 100.0:
            raise FusionError(f"quality option min_correlation_pct must be in 0–100 %, "
                              f"got {self.min_correlation_pct!r}")
        if not 0.0 < self.nis_probability < 1.0:
            raise FusionError(f"quality option nis_probability must be in (0, 1), got {self.nis_probability!r}")
        lo, hi = self.screen_band_hz
        if not 0.0 <= lo < hi:
            raise FusionError(f"quality option screen_band_hz must be (low, high) with 0 ≤ low < high, "
                              f"got {self.screen_band_hz!r}")


@dataclass(frozen=True)
class SpectralScreen:
    """Spectral screen per window: window start ``t0_s`` (W,), frequencies ``f_hz`` (F,),
    ``ratio`` (W, F, 3) = S(head) / S(corrected) per NED axis, ``contaminated`` (W, F) bands
    where some axis exceeds the ratio within the band, and ``screened`` (W,) whether the window
    held enough data (unscreened windows have NaN ratios and no contaminated band)."""

    t0_s: np.ndarray
    f_hz: np.ndarray
    ratio: np.ndarray
    contaminated: np.ndarray
    screened: np.ndarray


def fill_missing(current: CurrentResult, adv_t_s: np.ndarray) -> CurrentResult:
    """``current`` with a NaN row at every ADV time in ``adv_t_s`` (M',) it lacks (no fusion
    there); the averages are kept as they are (they hold the valid samples only)."""
    t_all = np.asarray(adv_t_s, dtype=float)
    idx = _match(t_all, current.t_s, "current sample")
    if len(idx) == len(t_all):
        return current

    def spread(values: np.ndarray) -> np.ndarray:
        out = np.full((len(t_all),) + values.shape[1:], np.nan)
        out[idx] = values
        return out

    return replace(current, t_s=t_all, current_ned_mps=spread(current.current_ned_mps),
                   sigma_current_ned_mps=spread(current.sigma_current_ned_mps),
                   v_adv_ned_mps=spread(current.v_adv_ned_mps))


def _match(t_all: np.ndarray, t_sub: np.ndarray, what: str) -> np.ndarray:
    """Indices into ``t_all`` (sorted) of the times ``t_sub``, which must all be among them."""
    if len(t_all) and np.any(np.diff(t_all) <= 0.0):
        raise FusionError("ADV times t_s must increase strictly")
    if len(t_sub) and not len(t_all):
        raise FusionError(f"{what}s given but no ADV samples")
    idx = np.clip(np.searchsorted(t_all, t_sub), 0, max(len(t_all) - 1, 0))
    off = np.flatnonzero(t_all[idx] != t_sub) if len(t_sub) else idx[:0]
    if len(off):
        raise FusionError(f"{what} at t_s = {t_sub[off[0]]:.6f} s is not one of the ADV samples given")
    return idx


def unsettled_periods(events: Iterable[FusionEvent],
                      options: QualityOptions | None = None) -> list[tuple[float, float]]:
    """Time spans (start, end) s of filter start-up and divergence recovery (module docstring, bit 2)."""
    opt = options or QualityOptions()
    ordered = sorted(events, key=lambda e: e.t_s)
    spans = []
    for k, e in enumerate(ordered):
        if e.kind not in ("start", "divergence"):
            continue
        end = e.t_s + opt.recovery_max_s
        for later in ordered[k + 1:]:
            if later.kind in ("start", "divergence"):
                end = min(end, later.t_s)
                break
            if later.kind == "converged":
                end = min(end, later.t_s + opt.settle_s)
                break
        spans.append((e.t_s - opt.divergence_lead_s, end))
    return spans


def _running_nis(fusion: FusionResult, t: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean NIS and sample count over ``[t − w/2, t + w/2]`` of the fusion samples, at times ``t``."""
    nis = np.where(np.isfinite(fusion.nis), fusion.nis, 0.0)
    ok = np.isfinite(fusion.nis).astype(float)
    csum, cnt = np.concatenate([[0.0], np.cumsum(nis)]), np.concatenate([[0.0], np.cumsum(ok)])
    lo = np.searchsorted(fusion.t_s, t - 0.5 * window_s, side="left")
    hi = np.searchsorted(fusion.t_s, t + 0.5 * window_s, side="right")
    n = cnt[hi] - cnt[lo]
    return (csum[hi] - csum[lo]) / np.maximum(n, 1.0), n


def screen_spectra(t_s: np.ndarray, head_ned_mps: np.ndarray, corrected_ned_mps: np.ndarray,
                   options: QualityOptions | None = None) -> SpectralScreen:
    """Kilcher et al.'s screen (module docstring, bit 4) per window of ``screen_window_s``.

    t_s : (M,) s. head_ned_mps : (M, 3) m/s, NED, head (sample-volume) velocity.
    corrected_ned_mps : (M, 3) m/s, NED, corrected current. Welch spectra (Hann segments of
    ``screen_segment_s``, half overlap, linear detrend) of both within each window.
    """
    opt = options or QualityOptions()
    t = np.asarray(t_s, dtype=float)
    head, corr = np.asarray(head_ned_mps, dtype=float), np.asarray(corrected_ned_mps, dtype=float)
    if head.shape != (len(t), 3) or corr.shape != (len(t), 3):
        raise FusionError(f"head and corrected velocities must have shape ({len(t)}, 3), got {head.shape} "
                          f"and {corr.shape}")
    good = np.isfinite(t) & np.all(np.isfinite(head), axis=1) & np.all(np.isfinite(corr), axis=1)
    t, head, corr = t[good], head[good], corr[good]
    if len(t) < 2:
        empty = np.zeros((0,))
        return SpectralScreen(empty, empty, np.zeros((0, 0, 3)), np.zeros((0, 0), bool), np.zeros((0,), bool))
    fs = 1.0 / float(np.median(np.diff(t)))
    nperseg = max(4, int(round(opt.screen_segment_s * fs)))
    f_hz = np.fft.rfftfreq(nperseg, 1.0 / fs)
    keys, start = np.unique(np.floor(t / opt.screen_window_s).astype(np.int64), return_index=True)
    stops = np.append(start[1:], len(t))
    ratio = np.full((len(keys), len(f_hz), 3), np.nan)
    screened = np.zeros(len(keys), bool)
    for w, (i, j) in enumerate(zip(start, stops, strict=True)):
        if t[j - 1] - t[i] + 1.0 / fs < opt.screen_min_s - 1e-9 or j - i < nperseg:
            continue
        _, s_head = welch(head[i:j], fs, nperseg=nperseg, detrend="linear", axis=0)
        _, s_corr = welch(corr[i:j], fs, nperseg=nperseg, detrend="linear", axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio[w] = np.where(s_corr > 0.0, s_head / s_corr, np.where(s_head > 0.0, np.inf, 0.0))
        screened[w] = True
    lo, hi = opt.screen_band_hz
    band = (f_hz > 0.0) & (f_hz >= lo) & (f_hz <= hi)
    contaminated = np.any(np.nan_to_num(ratio, nan=0.0) > opt.screen_ratio, axis=2) & band[None, :]
    return SpectralScreen(keys * opt.screen_window_s, f_hz, ratio, contaminated, screened)


def quality_flags(current: CurrentResult, adv: AdvSamples, fusion: FusionResult, *,
                  events: Iterable[FusionEvent] | None = None, options: QualityOptions | None = None) -> np.ndarray:
    """Quality flags (M,) int8 of the current samples ``current.t_s`` (module docstring).

    current : one window's current, typically :func:`fill_missing` of :func:`fusion.product.current.current_ned`.
    adv : the ADV samples it came from (``current.t_s`` must be among ``adv.t_s``).
    fusion : the fusion result used (NIS, grid gaps), overlapping the window by ``nis_window_s / 2``.
    events : all fusion events so far (default: ``fusion.events``).
    """
    opt = options or QualityOptions()
    t = np.asarray(current.t_s, dtype=float)
    flags = np.zeros(len(t), np.int8)
    if len(t) == 0:
        return flags
    corr = np.asarray(adv.correlation_pct, dtype=float)
    if corr.shape != (len(adv.t_s), 3):
        raise FusionError(f"ADV correlation_pct must have shape ({len(adv.t_s)}, 3), got {corr.shape}")
    idx = _match(np.asarray(adv.t_s, dtype=float), t, "current sample")
    low = np.any(~(corr[idx] >= opt.min_correlation_pct), axis=1)  # NaN correlation counts as low
    flags[low] |= LOW_CORRELATION

    missing = ~np.all(np.isfinite(current.current_ned_mps), axis=1)
    flags[missing] |= FUSION_MISSING

    t_f = np.asarray(fusion.t_s, dtype=float)
    unsettled = np.zeros(len(t), bool)
    for lo, hi in unsettled_periods(fusion.events if events is None else events, opt):
        unsettled |= (t >= lo) & (t <= hi)
    if len(t_f) >= 2:
        mean_nis, n = _running_nis(fusion, t, opt.nis_window_s)
        bound = chi2.isf(opt.nis_probability, NIS_DOF * np.maximum(n, 1.0)) / np.maximum(n, 1.0)
        unsettled |= (n > 0) & (mean_nis > bound)
        steps = np.diff(t_f)
        gap = steps > opt.gap_factor * float(np.median(steps))
        k = np.searchsorted(t_f, t, side="right") - 1
        inside = (k >= 0) & (k < len(steps))
        interp = np.zeros(len(t), bool)
        interp[inside] = gap[k[inside]] & (t[inside] != t_f[k[inside]])
        flags[interp & ~missing] |= FUSION_INTERPOLATED
    flags[unsettled & ~missing] |= FUSION_UNSETTLED

    screen = screen_spectra(t, current.v_adv_ned_mps, current.current_ned_mps, opt)
    bad_windows = np.round(screen.t0_s[np.any(screen.contaminated, axis=1)] / opt.screen_window_s)
    window_of = np.floor(t / opt.screen_window_s)
    flags[np.isin(window_of, bad_windows) & ~missing] |= HEAD_MOTION_DOMINATES
    return flags
