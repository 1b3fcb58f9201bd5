"""Quality flags of the current product: each flag on a constructed case with a known answer, and
none on clean data."""

import dataclasses

import numpy as np
import pytest

from acq.samples import AdvSamples
from fusion.errors import FusionError
from fusion.filters.result import FusionEvent, FusionResult
from fusion.product.current import CurrentResult, bin_average
from fusion.product.quality import (
    FLAG_MASKS,
    FLAG_MEANINGS,
    FUSION_INTERPOLATED,
    FUSION_MISSING,
    FUSION_UNSETTLED,
    HEAD_MOTION_DOMINATES,
    LOW_CORRELATION,
    QualityOptions,
    fill_missing,
    quality_flags,
    screen_spectra,
    unsettled_periods,
)

FS = 16.0
SIGMA = 0.01  # white "turbulence + noise" of the corrected current, m/s per axis


def make_current(t, c, head):
    sig = np.full_like(c, SIGMA)
    return CurrentResult(t, c, sig, head, bin_average(t, c, sig, 0.0, 1.0), bin_average(t, c, sig, 0.0, 60.0))


def make_fusion(t, nis=None, events=()):
    n = len(t)
    arrays = {}
    for f in dataclasses.fields(FusionResult):
        if f.name in ("model", "smoothed", "events", "t_s") or f.name.endswith("forward_mps") or \
                f.name == "cov_dv_b_forward":
            continue
        shape = (n, 3, 3) if f.name == "cov_dv_b" else (n,) if f.name in ("nis", "alpha", "beta") else (n, 3)
        arrays[f.name] = np.zeros(shape)
    arrays["nis"] = np.full(n, 2.0) if nis is None else nis
    return FusionResult(model="full", smoothed=True, t_s=t, events=list(events), **arrays)


@pytest.fixture
def clean():
    """120 s of ADV at 16 Hz: white corrected current, a head moving at a constant 1 m/s north."""
    rng = np.random.default_rng(7)
    t = np.arange(int(120 * FS)) / FS
    c = np.array([0.2, -0.1, 0.0]) + SIGMA * rng.standard_normal((len(t), 3))
    head = np.tile([1.0, 0.0, 0.0], (len(t), 1))
    adv = AdvSamples(t, np.zeros((len(t), 3)), np.full((len(t), 3), 90.0), np.zeros(len(t)))
    fusion = make_fusion(np.arange(0.0, 120.001, 0.01), events=[FusionEvent(-50.0, "start", ""),
                                                                FusionEvent(-40.0, "converged", "")])
    return t, c, head, adv, fusion


def test_masks_and_meanings_are_distinct_bits():
    assert len(FLAG_MASKS) == len(FLAG_MEANINGS) == len(set(FLAG_MASKS))
    assert all(m & (m - 1) == 0 for m in FLAG_MASKS)
    assert all(" " not in name for name in FLAG_MEANINGS)


def test_clean_data_has_no_flag(clean):
    t, c, head, adv, fusion = clean
    assert not np.any(quality_flags(make_current(t, c, head), adv, fusion))


def test_low_correlation_below_the_nortek_70_percent_on_any_beam(clean):
    t, c, head, adv, fusion = clean
    corr = adv.correlation_pct.copy()
    corr[100, 2] = 69.9   # one beam just below 70 %
    corr[200, :] = 70.0   # at the threshold: good
    corr[300, 0] = np.nan  # unknown: suspect
    adv = dataclasses.replace(adv, correlation_pct=corr)
    flags = quality_flags(make_current(t, c, head), adv, fusion)
    assert np.flatnonzero(flags & LOW_CORRELATION).tolist() == [100, 300]
    loose = quality_flags(make_current(t, c, head), adv, fusion, options=QualityOptions(min_correlation_pct=50.0))
    assert np.flatnonzero(loose & LOW_CORRELATION).tolist() == [300]


def test_head_motion_at_1hz_above_the_current_spectrum_is_flagged_in_its_window_only(clean):
    t, c, head, adv, fusion = clean
    amp = 0.02  # m/s at 1 Hz in the second minute only
    moving = head.copy()
    moving[t >= 60.0, 1] += amp * np.sin(2 * np.pi * 1.0 * t[t >= 60.0])
    cur = make_current(t, c, moving)
    flags = quality_flags(cur, adv, fusion)
    assert np.all((flags & HEAD_MOTION_DOMINATES)[t >= 60.0]) and not np.any(flags[t < 60.0])
    # The ratio at 1 Hz against its closed form: a sinusoid on a Welch bin puts (A²/2) / ENBW with
    # ENBW = 1.5 fs / nperseg (Hann), the white current σ² / (fs / 2).
    screen = screen_spectra(t, moving, c)
    k = int(np.argmin(np.abs(screen.f_hz - 1.0)))
    expected = (amp**2 / 2 / (1.5 * FS / (8 * FS))) / (SIGMA**2 / (FS / 2))
    assert screen.ratio[1, k, 1] == pytest.approx(expected, rel=0.3)
    assert np.flatnonzero(screen.contaminated[1]).tolist() == [k - 1, k, k + 1]  # Hann: the line and its two sidelobes
    assert not np.any(screen.contaminated[0])
    # A tenth of the amplitude is a hundredth of the power: ratio ≈ 0.85 < 3, not flagged.
    weak = head.copy()
    weak[:, 1] += 0.1 * amp * np.sin(2 * np.pi * 1.0 * t)
    assert not np.any(quality_flags(make_current(t, c, weak), adv, fusion) & HEAD_MOTION_DOMINATES)


def test_head_motion_screen_gives_the_same_flags_chunk_by_chunk(clean):
    t, c, head, adv, fusion = clean
    moving = head.copy()
    moving[t >= 60.0, 1] += 0.02 * np.sin(2 * np.pi * t[t >= 60.0])
    whole = quality_flags(make_current(t, c, moving), adv, fusion)
    parts = [quality_flags(make_current(t[s], c[s], moving[s]), adv, fusion)
             for s in (slice(0, 960), slice(960, None))]  # cut at 60 s, a multiple of screen_window_s
    np.testing.assert_array_equal(np.concatenate(parts), whole)


def test_filter_start_and_divergence_recovery_periods():
    events = [FusionEvent(0.0, "start", ""), FusionEvent(5.0, "converged", ""), FusionEvent(60.0, "adapt", ""),
              FusionEvent(70.0, "divergence", ""), FusionEvent(200.0, "divergence", ""),
              FusionEvent(210.0, "converged", "")]
    assert unsettled_periods(events) == [(-2.0, 15.0), (68.0, 190.0), (198.0, 220.0)]
    assert unsettled_periods(events, QualityOptions(recovery_max_s=50.0))[1] == (68.0, 120.0)


def test_unsettled_flag_from_events_and_from_a_high_nis(clean):
    t, c, head, adv, fusion = clean
    fusion = make_fusion(fusion.t_s, events=[FusionEvent(70.0, "divergence", ""), FusionEvent(80.0, "converged", "")])
    flags = quality_flags(make_current(t, c, head), adv, fusion)
    on = (flags & FUSION_UNSETTLED) != 0
    np.testing.assert_array_equal(on, (t >= 68.0) & (t <= 90.0))
    nis = np.full(len(fusion.t_s), 2.0)
    nis[(fusion.t_s >= 30.0) & (fusion.t_s < 40.0)] = 20.0  # ten times the mean of a consistent filter
    flags = quality_flags(make_current(t, c, head), adv, make_fusion(fusion.t_s, nis))
    on = (flags & FUSION_UNSETTLED) != 0
    assert np.all(on[(t >= 29.0) & (t <= 41.0)])
    assert not np.any(on[(t < 27.0) | (t > 43.0)])


def test_missing_and_interpolated_fusion(clean):
    t, c, head, adv, fusion = clean
    covered = (t >= 10.0) & (t <= 110.0)
    cur = fill_missing(make_current(t[covered], c[covered], head[covered]), adv.t_s)
    assert len(cur.t_s) == len(t) and np.all(np.isnan(cur.current_ned_mps[~covered]))
    gappy = make_fusion(fusion.t_s[(fusion.t_s <= 50.0) | (fusion.t_s >= 52.0)])
    flags = quality_flags(cur, adv, gappy)
    np.testing.assert_array_equal((flags & FUSION_MISSING) != 0, ~covered)
    assert np.all(flags[~covered] == FUSION_MISSING)  # nothing else is claimed about a missing sample
    np.testing.assert_array_equal((flags & FUSION_INTERPOLATED) != 0, (t > 50.0) & (t < 52.0))


def test_bad_input_is_refused(clean):
    t, c, head, adv, fusion = clean
    cur = make_current(t + 0.01, c, head)
    with pytest.raises(FusionError, match="not one of the ADV samples"):
        quality_flags(cur, adv, fusion)
    with pytest.raises(FusionError, match="screen_ratio"):
        QualityOptions(screen_ratio=0.0)
    with pytest.raises(FusionError, match="min_correlation_pct"):
        QualityOptions(min_correlation_pct=170.0)
