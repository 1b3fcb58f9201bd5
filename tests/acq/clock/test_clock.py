"""Clock discipline against an independent generator of device/host time (DESIGN.md §4).

The generator knows the true sample times. Device time = offset + ∫(1 + δ)·dt (δ the device
clock's rate error, constant or drifting linearly, optionally quantised). Host arrival = true
+ base latency + uniform(0, 10 ms) jitter, with stalls: each sample starts a 100 ms stall with
probability 1 %, every sample taken during the stall is delivered when it ends, and arrivals
are FIFO (no sample overtakes the one before, each takes ``tx_s`` on the link). The
disciplined time estimates the *earliest possible arrival*, true time + base latency (the
constant latency floor cannot be seen in the data), so that is the reference; the expected
skew is ε = 1/(1 + δ) − 1 (δ at the end of the stream).
"""

from __future__ import annotations

import json
import math
from typing import NamedTuple

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acq.clock.discipline import (
    ClockDiscipline,
    ClockModel,
    HostClock,
    OfflineDiscipline,
    arrival_bounds,
    discipline_offline,
    host_clock,
)
from acq.clock.tick_unwrap import TickUnwrapper

TARGET_RMS_S = 0.2e-3
BASE_S = 3e-3


class Stream(NamedTuple):
    t: np.ndarray          # true time (s)
    d: np.ndarray          # device time (s)
    h: np.ndarray          # host arrival (s)
    ref: np.ndarray        # earliest possible arrival = t + BASE_S (s)
    eps_ppm: float         # true ε of t_host ≈ t0 + (1 + ε)·t_dev at the end

    def since(self, t_s: float) -> np.ndarray:
        return self.t - self.t[0] >= t_s


def make_stream(duration_s: float, rate_hz: float, dev_skew_ppm: float, seed: int, *,
                jitter_s: float = 10e-3, stall_p: float = 0.01, stall_s: float = 0.1,
                tx_s: float = 0.4e-3, dev0_s: float = 1234.5, quant_s: float | None = None,
                t0_s: float = 50_000.0, skew_drift_ppm_per_min: float = 0.0) -> Stream:
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * rate_hz))
    t = t0_s + np.arange(n) / rate_hz
    rate = skew_drift_ppm_per_min * 1e-6 / 60
    d = dev0_s + (t - t0_s) * (1 + dev_skew_ppm * 1e-6) + 0.5 * rate * (t - t0_s) ** 2
    if quant_s:
        d = np.floor(d / quant_s) * quant_s
    arrival = t + BASE_S + rng.uniform(0.0, jitter_s, n)
    for i in np.flatnonzero(rng.random(n) < stall_p):
        j = np.searchsorted(t, t[i] + stall_s)
        arrival[i:j] = np.maximum(arrival[i:j], t[i] + BASE_S + stall_s)
    k = np.arange(n) * tx_s
    h = np.maximum.accumulate(arrival - k) + k
    delta_end = dev_skew_ppm * 1e-6 + rate * (t[-1] - t0_s)
    return Stream(t, d, h, t + BASE_S, (1 / (1 + delta_end) - 1) * 1e6)


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e ** 2)))


def run(cd: ClockDiscipline, d: np.ndarray, h: np.ndarray, vectorised: bool = False) -> np.ndarray:
    if vectorised:
        return cd.update_many(d, h)
    return np.array([cd.update(a, b) for a, b in zip(d, h, strict=True)])


both_paths = pytest.mark.parametrize("vectorised", [False, True], ids=["update", "update_many"])


# -- host clock --------------------------------------------------------------------------------


def test_host_clock_with_fake_sources():
    mono = iter([1_000, 1_010, 5_000_000_000, 5_000_000_000, 7_000, 7_004])
    wall = iter([1_700_000_000_000_000_000, 1_700_000_000_000_500_000])
    clock = HostClock(monotonic_ns=lambda: next(mono), time_ns=lambda: next(wall))
    assert clock.utc_minus_mono_ns == 1_700_000_000_000_000_000 - 1_005
    assert clock.mapping_uncertainty_ns == 5
    assert clock.now_s() == 5.0
    assert clock.now_ns() == 5_000_000_000
    assert clock.to_utc_ns(5.0) == 1_700_000_000_000_000_000 - 1_005 + 5_000_000_000
    utc = clock.to_utc_ns(np.array([0.0, 2.5]))
    np.testing.assert_array_equal(utc, np.array([0, 2_500_000_000]) + clock.utc_minus_mono_ns)
    m = clock.mapping()
    assert m["clock"] == "monotonic" and m["mono_at_start_ns"] == 1_005
    assert m["utc_at_start_ns"] == 1_700_000_000_000_000_000
    # The second reading: the wall clock has moved 500 µs against the monotonic clock.
    assert m["utc_minus_mono_now_ns"] == 1_700_000_000_000_500_000 - 7_002
    json.dumps(m)


def test_process_host_clock_is_monotonic_and_maps_to_utc():
    import time

    clock = host_clock()
    assert clock is host_clock()
    a, b = clock.now_s(), clock.now_s()
    assert b >= a
    assert abs(clock.to_utc_ns(clock.now_s()) - time.time_ns()) < 50_000_000


# -- accuracy ----------------------------------------------------------------------------------


@pytest.mark.parametrize(("dev_skew_ppm", "seed"), [(50.0, 1), (-100.0, 2)])
def test_100hz_meets_targets(dev_skew_ppm, seed):
    s = make_stream(600, 100, dev_skew_ppm, seed)
    cd = ClockDiscipline()
    y = run(cd, s.d, s.h)
    e = y - s.ref
    late = s.since(60)
    assert rms(e[late]) < TARGET_RMS_S
    assert np.max(np.abs(e[late])) < 0.1e-3                 # bounded: no sawtooth excursions
    assert np.all(np.diff(y) > 0)
    m = cd.model()
    assert m.state == "locked" and m.segment == 0 and not cd.events
    assert abs(m.skew_ppm - s.eps_ppm) < 1.0                 # drift within 1 ppm after 10 min
    assert abs(m.host_time(s.d[-1]) - s.ref[-1]) < 0.1e-3
    # The raw stream is far off: the latency (mean ≈ 8 ms here) is what was removed.
    assert np.mean(s.h - s.ref) > 5e-3


def test_converged_by_60s():
    s = make_stream(70, 100, 80.0, 3)
    y = run(ClockDiscipline(), s.d, s.h)
    assert rms((y - s.ref)[s.since(60)]) < TARGET_RMS_S


def test_no_sawtooth_and_error_independent_of_jitter():
    s = make_stream(300, 100, 50.0, 4)
    cd = ClockDiscipline()
    y = run(cd, s.d, s.h)
    late = s.since(60)
    e = (y - s.ref)[late]
    latency = (s.h - s.ref)[late]
    assert abs(np.corrcoef(e, latency)[0, 1]) < 0.05
    # Sample intervals follow the device intervals: within the slew bound of (1 + ε)·Δt_dev.
    ratio = np.diff(y[late]) / (np.diff(s.d[late]) * (1 + s.eps_ppm * 1e-6))
    assert np.max(np.abs(ratio - 1)) <= cd.slew + 1e-9
    # No structure at the sample scale (a sawtooth, or jitter leaking through): the error
    # minus its 1 s running mean is below 5 µs RMS (the jitter itself is 2.9 ms RMS).
    smooth = np.convolve(e, np.ones(101) / 101, mode="valid")
    assert rms(e[50:-50] - smooth) < 5e-6


@pytest.mark.parametrize("seed", [5, 6])
def test_20hz_phins_like_stream(seed):
    # PHINS: 20 Hz, validity time in 100 µs steps (truncated). The truncation stays in the
    # stamps (up to one step, mean half a step); the target is met anyway.
    s = make_stream(600, 20, 20.0, seed, quant_s=1e-4)
    cd = ClockDiscipline(resolution_s=1e-4)
    y = run(cd, s.d, s.h)
    e = (y - s.ref)[s.since(60)]
    assert rms(e) < TARGET_RMS_S
    assert np.max(np.abs(e)) < 0.5e-3
    assert np.all(np.diff(y) > 0)
    m = cd.model()
    assert abs(m.skew_ppm - s.eps_ppm) < 1.0
    assert abs(m.skew_ppm - s.eps_ppm) < 4 * m.skew_sigma_ppm


def test_drifting_skew_is_followed():
    # Temperature: the device rate drifts 0.5 ppm/min for 20 min (50 → 60 ppm).
    s = make_stream(1200, 100, 50.0, 22, skew_drift_ppm_per_min=0.5)
    cd = ClockDiscipline()
    y = cd.update_many(s.d, s.h)
    late = s.since(60)
    assert rms((y - s.ref)[late]) < TARGET_RMS_S
    assert abs(cd.model().skew_ppm - s.eps_ppm) < 1.0            # lags by ≈ window/3
    t_off = discipline_offline(s.d, s.h).t_s
    assert rms(t_off - s.ref) < 20e-6
    assert rms((t_off - s.ref)[late]) < rms((y - s.ref)[late])


def test_utc_device_time_keeps_precision():
    # PHINS UTC device time (~1.7e9 s): the fit works in segment coordinates.
    s = make_stream(120, 20, 0.0, 7, dev0_s=1.7e9)
    cd = ClockDiscipline()
    y = run(cd, s.d, s.h)
    assert rms((y - s.ref)[s.since(60)]) < TARGET_RMS_S
    m = cd.model()
    assert abs(m.host_time(s.d[-1]) - s.ref[-1]) < 0.3e-3


def test_update_many_matches_update():
    s = make_stream(300, 100, 50.0, 8)
    y1 = run(ClockDiscipline(), s.d, s.h)
    cd = ClockDiscipline()
    y2 = np.concatenate([cd.update_many(s.d[:7000], s.h[:7000]), cd.update_many(s.d[7000:], s.h[7000:])])
    late = s.since(60)
    assert np.all(np.diff(y2) > 0)
    assert rms((y2 - s.ref)[late]) < TARGET_RMS_S
    assert np.max(np.abs(y2 - y1)[late]) < 50e-6
    assert rms((y2 - y1)[late]) < 10e-6


@both_paths
def test_stalled_burst_is_stamped_from_device_time(vectorised):
    # One 0.6 s stall: its samples arrive together, up to 0.6 s late (beyond late_s), but
    # their device times are right: they keep their true times and cause no event.
    s = make_stream(120, 100, 30.0, 9, stall_p=0.0)
    h = s.h.copy()
    burst = (s.t - s.t[0] >= 90) & (s.t - s.t[0] < 90.6)
    h[burst] = s.t[burst][-1] + BASE_S + 1e-3
    h = np.maximum.accumulate(h)
    cd = ClockDiscipline()
    y = run(cd, s.d, h, vectorised)
    assert not cd.events and cd.n_late > 0
    assert np.max(np.abs(y - s.ref)[burst]) < 0.1e-3
    assert np.all(np.diff(y) > 0)


@both_paths
def test_startup_burst_of_stale_samples(vectorised):
    # The port buffer held 1.5 s of samples when the logger opened it.
    s = make_stream(90, 100, -40.0, 10)
    h = s.h.copy()
    h[s.t - s.t[0] < 1.5] = s.t[0] + 1.5 + BASE_S
    h = np.maximum.accumulate(h + np.arange(len(h)) * 1e-9)
    cd = ClockDiscipline()
    y = run(cd, s.d, h, vectorised)
    assert not cd.events
    assert rms((y - s.ref)[s.since(60)]) < TARGET_RMS_S
    assert np.all(np.diff(y) > 0)


# -- counters, resets, steps -------------------------------------------------------------------


def test_tick_wrap_mid_stream():
    s = make_stream(150, 100, 50.0, 11, dev0_s=0.0)
    wrap_at = 100.0
    ticks_true = np.round((s.d - s.d[0]) * 62_500).astype(np.int64) + (1 << 32) - int(wrap_at * 62_500)
    ticks = ticks_true % (1 << 32)
    unwrap = TickUnwrapper()
    d = unwrap.update_many(ticks)
    assert [e.kind for e in unwrap.events] == ["wrap"]
    np.testing.assert_allclose(np.diff(d), np.diff(ticks_true) / 62_500, rtol=0, atol=1e-9)
    cd = ClockDiscipline()
    y = cd.update_many(d, s.h)
    assert not cd.events
    assert rms((y - s.ref)[s.since(60)]) < TARGET_RMS_S
    assert np.all(np.diff(y) > 0)


def _reset_stream(seed: int):
    """GX3 at 100 Hz; at 70 s it power-cycles: 0.5 s without samples, then ticks from 0."""
    s = make_stream(160, 100, 50.0, seed, dev0_s=500.0)
    rel = s.t - s.t[0]
    keep = (rel < 70) | (rel >= 70.5)
    d = s.d.copy()
    after = rel >= 70.5
    d[after] = (s.t[after] - s.t[after][0]) * (1 + 50e-6)
    first = int(np.count_nonzero(rel < 70))
    return s, d[keep], keep, first


@both_paths
def test_device_reset_reanchors_within_a_few_samples(vectorised):
    s, d, keep, first = _reset_stream(12)
    h, ref = s.h[keep], s.ref[keep]
    ticks = np.round(d * 62_500).astype(np.int64) % (1 << 32)
    unwrap = TickUnwrapper()
    d_s = unwrap.update_many(ticks)
    assert [(e.kind, e.index) for e in unwrap.events] == [("reset", first)]
    cd = ClockDiscipline()
    y = run(cd, d_s, h, vectorised)
    kinds = [(e.kind, e.index, e.segment) for e in cd.events]
    assert kinds == [("reset", first, 1)]
    assert cd.events[0].n_samples <= 3
    assert np.all(np.diff(y) > 0)
    rel = (s.t - s.t[0])[keep]
    assert rms((y - ref)[rel >= 110]) < TARGET_RMS_S              # 40 s after the reset
    # Meanwhile never lost: from 1 s after the reset, within the jitter of the truth.
    assert np.max(np.abs(y - ref)[(rel > 71.5) & (rel < 110)]) < 12e-3
    assert cd.model().state == "locked" and cd.model().segment == 1


def test_reset_flag_reanchors_at_once():
    s, d, keep, first = _reset_stream(13)
    h = s.h[keep]
    cd = ClockDiscipline()
    y = np.array([cd.update(a, b, reset=(i == first)) for i, (a, b) in enumerate(zip(d, h, strict=True))])
    assert [(e.kind, e.index, e.n_samples) for e in cd.events] == [("reset", first, 1)]
    assert cd.model().state == "locked"
    assert np.all(np.diff(y) > 0)


@both_paths
def test_phins_time_jump_forward_is_a_step(vectorised):
    # The INS synchronises to UTC at 40 s: validity time jumps forward by an hour.
    s = make_stream(120, 20, 0.0, 14, quant_s=1e-4)
    jump_i = int(np.count_nonzero(s.t - s.t[0] < 40))
    d = s.d.copy()
    d[jump_i:] += 3600.0
    cd = ClockDiscipline(resolution_s=1e-4)
    y = run(cd, d, s.h, vectorised)
    assert [(e.kind, e.index) for e in cd.events] == [("step", jump_i)]
    assert cd.events[0].offset_jump_s == pytest.approx(-3600.0, abs=0.12)
    assert np.all(np.diff(y) > 0)
    assert np.max(y - s.ref) < 12e-3                        # never ahead of the truth by the jump
    assert rms((y - s.ref)[s.since(100)]) < TARGET_RMS_S


@both_paths
def test_host_suspend_is_a_step(vectorised):
    # Host suspended 10 s: monotonic time stood still, the device kept counting; samples taken
    # during the suspend were lost.
    s = make_stream(150, 100, 50.0, 15)
    rel = s.t - s.t[0]
    keep = (rel < 60) | (rel >= 70)
    h = np.where(rel >= 70, s.h - 10.0, s.h)[keep]
    ref = np.where(rel >= 70, s.ref - 10.0, s.ref)[keep]
    cd = ClockDiscipline()
    y = run(cd, s.d[keep], h, vectorised)
    first = int(np.count_nonzero(rel < 60))
    assert [(e.kind, e.index) for e in cd.events] == [("step", first)]
    assert cd.events[0].offset_jump_s == pytest.approx(-10.0, abs=0.12)
    assert np.all(np.diff(y) > 0)
    assert rms((y - ref)[rel[keep] >= 110]) < TARGET_RMS_S


@both_paths
def test_device_clock_pause_is_a_late_step(vectorised):
    # The device clock stops for 3 s and resumes from where it stopped (no samples meanwhile):
    # offsets rise by 3 s and stay there — confirmed after persist_s of host time.
    s = make_stream(120, 100, 0.0, 16)
    rel = s.t - s.t[0]
    keep = (rel < 50) | (rel >= 53)
    d = np.where(rel >= 53, s.d - 3.0, s.d)[keep]
    cd = ClockDiscipline()
    y = run(cd, d, s.h[keep], vectorised)
    first = int(np.count_nonzero(rel < 50))
    assert [(e.kind, e.index) for e in cd.events] == [("step", first)]
    assert cd.events[0].offset_jump_s == pytest.approx(3.0, abs=0.12)
    assert np.all(np.diff(y) > 0)
    relk = rel[keep]
    assert rms((y - s.ref[keep])[relk >= 90]) < TARGET_RMS_S


@both_paths
@pytest.mark.parametrize("bad_dev_s", [+5.0, -5.0, -2000.0])
def test_single_corrupt_timestamp_is_a_glitch(bad_dev_s, vectorised):
    s = make_stream(90, 100, 50.0, 17)
    d = s.d.copy()
    g = 6500
    d[g] += bad_dev_s
    cd = ClockDiscipline()
    y = run(cd, d, s.h, vectorised)
    assert [(e.kind, e.index, e.n_samples) for e in cd.events] == [("glitch", g, 1)]
    assert cd.events[0].to_dict()["offset_jump_s"] is None
    assert cd.model().segment == 0
    assert np.all(np.diff(y) > 0)
    ok = np.ones(len(y), bool)
    ok[g] = False
    assert rms((y - s.ref)[s.since(60) & ok]) < TARGET_RMS_S
    assert y[g - 1] < y[g] < y[g + 1]
    # Stamped one sample interval after the previous one; the following samples are untouched
    # even when the corrupt sample arrives in a stall.
    assert abs(y[g] - s.ref[g]) < 1e-3
    assert np.max(np.abs(y - s.ref)[g + 1:g + 1000]) < 0.1e-3


def test_duplicate_device_time_still_increases():
    cd = ClockDiscipline()
    y = [cd.update(10.0, 100.0), cd.update(10.01, 100.011), cd.update(10.01, 100.012)]
    assert y[2] == pytest.approx(y[1] + cd.min_step_s)


# -- property ----------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(1e-4, 2.0), st.floats(0.0, 5.0),
                          st.sampled_from([0, 0, 0, 0, 1, 2, 3, 4])), min_size=1, max_size=150),
       st.booleans(), st.floats(-1e9, 2e9))
def test_output_strictly_increasing_for_any_latency(samples, vectorised, dev0_s):
    """Any latencies (even non-FIFO), with device resets (1), jumps forward (2), repeated
    device times (3) and small steps back (4); online and offline."""
    t, d, dev, h = 0.0, dev0_s, [], []
    for dt, latency, what in samples:
        t += dt
        d = 0.0 if what == 1 else d + dt + 7.0 if what == 2 else d if what == 3 else \
            d - 3e-3 if what == 4 else d + dt
        dev.append(d)
        h.append(t + latency)
    cd = ClockDiscipline(lock_s=1.0)
    y = run(cd, np.array(dev), np.array(h), vectorised)
    assert np.all(np.isfinite(y))
    assert np.all(np.diff(y) > 0)
    t_off = discipline_offline(dev, h, lock_s=1.0).t_s
    assert np.all(np.isfinite(t_off))
    assert np.all(np.diff(t_off) > 0)


def _anomalous_streams():
    """(name, device times, host times, options) of the anomalies above: a reset, a step forward, a host
    suspend, a device-clock pause, a corrupt timestamp, a stall, a stale start-up burst, a wandering skew."""
    s, d, keep, _ = _reset_stream(12)
    yield "reset", d, s.h[keep], {}
    s = make_stream(120, 20, 0.0, 14, quant_s=1e-4)
    d = s.d.copy()
    d[int(np.count_nonzero(s.t - s.t[0] < 40)):] += 3600.0
    yield "step", d, s.h, {"resolution_s": 1e-4}
    s = make_stream(150, 100, 50.0, 15)
    rel = s.t - s.t[0]
    keep = (rel < 60) | (rel >= 70)
    yield "suspend", s.d[keep], np.where(rel >= 70, s.h - 10.0, s.h)[keep], {}
    s = make_stream(120, 100, 0.0, 16)
    rel = s.t - s.t[0]
    keep = (rel < 50) | (rel >= 53)
    yield "pause", np.where(rel >= 53, s.d - 3.0, s.d)[keep], s.h[keep], {}
    for bad in (+5.0, -5.0, -2000.0, 0.02, -0.02):
        s = make_stream(90, 100, 50.0, 17)
        d = s.d.copy()
        d[6500] += bad
        yield f"glitch {bad}", d, s.h, {}
    s = make_stream(120, 100, 30.0, 9, stall_p=0.0)
    h = s.h.copy()
    burst = (s.t - s.t[0] >= 90) & (s.t - s.t[0] < 90.6)
    h[burst] = s.t[burst][-1] + BASE_S + 1e-3
    yield "stall", s.d, np.maximum.accumulate(h), {}
    s = make_stream(90, 100, -40.0, 10)
    h = s.h.copy()
    h[s.t - s.t[0] < 1.5] = s.t[0] + 1.5 + BASE_S
    yield "stale start", s.d, np.maximum.accumulate(h + np.arange(len(h)) * 1e-9), {}
    s = make_stream(900, 100, 80.0, 22, skew_drift_ppm_per_min=2.0, stall_p=0.05, stall_s=0.3)
    yield "wandering skew, stalls", s.d, s.h, {}


def test_the_events_only_pass_finds_the_events_the_full_pass_finds():
    """discipline_offline's segmentation pass (``events_only``: longer frozen-model blocks, outputs not
    wanted) finds the same events, at the same samples, as the pass whose outputs are kept."""
    for name, d, h, options in _anomalous_streams():
        full, fast = ClockDiscipline(**options), ClockDiscipline(**options, events_only=True)
        full.update_many(d, h)
        fast.update_many(d, h)
        events = [[(e.kind, e.index, e.n_samples, e.segment) for e in cd.events] for cd in (full, fast)]
        assert events[1] == events[0], name
        counts = [(cd.n_late, cd.n_glitch, cd._pending.kind) for cd in (full, fast)]
        assert counts[1] == counts[0], name


# -- offline -----------------------------------------------------------------------------------


def test_offline_accuracy_and_agreement_with_online():
    s = make_stream(600, 100, -100.0, 18)
    y_on = ClockDiscipline().update_many(s.d, s.h)
    res = discipline_offline(s.d, s.h)
    late = s.since(60)
    # Two-sided: the start of the record is as good as the rest (online needs seconds to lock).
    first = ~s.since(10)
    assert rms(res.t_s - s.ref) < 10e-6
    assert rms((res.t_s - s.ref)[first]) < min(50e-6, 0.25 * rms((y_on - s.ref)[first]))
    assert rms((res.t_s - y_on)[late]) < TARGET_RMS_S
    assert np.all(np.diff(res.t_s) > 0)
    (seg,) = res.segments
    assert (seg.start, seg.stop, seg.reason) == (0, len(s.d), "start")
    assert abs(seg.model.skew_ppm - s.eps_ppm) < 0.2
    np.testing.assert_allclose(seg.knot_skew_ppm, s.eps_ppm, atol=2.5)       # 60 s windows
    assert np.all(np.diff(seg.knot_dev_s) > 0)


def test_offline_20hz_phins_like():
    s = make_stream(300, 20, 20.0, 19, quant_s=1e-4)
    res = discipline_offline(s.d, s.h, resolution_s=1e-4)
    assert rms(res.t_s - s.ref) < TARGET_RMS_S


def test_offline_segments_and_glitch():
    s, d, keep, first = _reset_stream(20)
    h, ref = s.h[keep], s.ref[keep]
    d = d.copy()
    d[3000] += 4.0
    res = discipline_offline(d, h)
    assert [(g.start, g.stop, g.reason) for g in res.segments] == [(0, first, "start"),
                                                                   (first, len(d), "reset")]
    assert res.segments[0].n_glitch == 1 and [g.model.segment for g in res.segments] == [0, 1]
    assert np.all(np.diff(res.t_s) > 0)
    assert rms(res.t_s - ref) < TARGET_RMS_S
    assert abs(res.t_s[3000] - ref[3000]) < 1e-3             # interpolated between neighbours


def test_a_record_disciplined_in_overlapping_pieces_is_segmented_as_a_whole():
    """acq.log.windows disciplines a long log a window at a time, with margins either side
    (OfflineDiscipline): the segmentation pass sees each sample once, and every piece's segments
    and stamps are the whole record's — on every anomaly of _anomalous_streams."""
    for name, d, h, options in _anomalous_streams():
        whole = discipline_offline(d, h, **options)
        pieces = OfflineDiscipline(**options)
        n, step, margin = len(d), 3000, 2000  # 30 s pieces with 20 s margins at 100 Hz
        worst = 0.0
        for start in range(0, n, step):
            first, stop = max(0, start - margin), min(n, start + step + margin)
            res = pieces.fit(d[first:stop], h[first:stop], first)
            inner = slice(start - first, min(step, n - start) + start - first)
            assert [(s.start + first, s.reason) for s in res.segments][1:] == \
                [(s.start, s.reason) for s in whole.segments if first < s.start < stop], name
            worst = max(worst, float(np.max(np.abs(res.t_s[inner] - whole.t_s[start:start + step]))))
        assert pieces.segmenter.n_updates == n, name  # each sample through the pass once
        assert worst < 100e-6, (name, worst)  # the fit's own noise: tens of µs
    with pytest.raises(ValueError, match="left out"):
        OfflineDiscipline().fit([1.0, 2.0], [1.0, 2.0], first=5)
    _, d, h, _ = next(_anomalous_streams())  # a pass started part way (after samples without device time)
    tail = discipline_offline(d[1000:], h[1000:])
    late = OfflineDiscipline(start=1000).fit(d[1000:], h[1000:], 1000)
    np.testing.assert_array_equal(late.t_s, tail.t_s)
    assert [(g.start, g.reason) for g in late.segments] == [(g.start, g.reason) for g in tail.segments]
    assert len(tail.segments) == 2  # the reset is found, at the same sample


# -- model and bad input -----------------------------------------------------------------------


def test_model_dict_and_states():
    cd = ClockDiscipline()
    assert cd.model().state == "acquiring" and cd.model().n_samples == 0
    assert cd.model().to_dict()["t0_s"] is None
    json.dumps(cd.model().to_dict(), allow_nan=False)
    s = make_stream(20, 100, 50.0, 21)
    cd.update_many(s.d[:500], s.h[:500])
    assert cd.state == "acquiring"
    cd.update_many(s.d[500:], s.h[500:])
    m = cd.model()
    assert m.state == "locked"
    d = m.to_dict()
    assert set(d) == {f.name for f in ClockModel.__dataclass_fields__.values()}
    json.loads(json.dumps(d, allow_nan=False))
    assert m.host_time(0.0) == pytest.approx(m.t0_s, abs=1e-6)
    assert math.isfinite(m.t0_sigma_s) and m.skew_sigma_ppm > 0


def test_bad_input_is_named():
    cd = ClockDiscipline()
    with pytest.raises(ValueError, match="non-finite.*t_dev_s=nan"):
        cd.update(float("nan"), 1.0)
    with pytest.raises(ValueError, match="equal length"):
        cd.update_many([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="sample 1 has non-finite"):
        cd.update_many([1.0, 2.0], [1.0, float("inf")])
    with pytest.raises(ValueError, match="non-empty"):
        discipline_offline([], [])
    with pytest.raises(ValueError, match="window_s"):
        ClockDiscipline(window_s=0)
    with pytest.raises(ValueError, match="slew"):
        ClockDiscipline(slew=0.7)


# -- reads: never after arrival ----------------------------------------------------------------


def test_arrival_bounds_run_back_by_device_time_and_break_at_resets():
    b = arrival_bounds([1.0, 1.5, None, 2.0, 3.0, 0.1, 0.2], [100.0] * 7,
                       [False, False, False, False, False, True, False], 500.0)
    r = 1 - 500e-6
    assert b == pytest.approx([100.0 - 2.0 * r, 100.0 - 1.5 * r, 100.0, 100.0 - 1.0 * r, 100.0,
                               100.0 - 0.1 * r, 100.0])
    # A later, fresher read tightens an earlier one's bounds; a later, staler one does not.
    assert arrival_bounds([1.0, 2.0], [100.0, 100.5], [False, False], 0.0) == pytest.approx([99.5, 100.5])
    assert arrival_bounds([1.0, 2.0], [100.0, 101.5], [False, False], 0.0) == pytest.approx([100.0, 101.5])


@both_paths
def test_backlog_read_at_open_is_stamped_before_its_arrival(vectorised):
    # 1.5 s of samples held in a buffer come in one read when the port opens, then live reads
    # follow: with each sample's arrival bound, no output is after its read, and the held samples
    # run back from the read's (fresh) last sample by device time. (Longer backlogs never reach
    # the discipline: acq.record.recorder stamps them from the device clock itself.)
    s = make_stream(90, 100, 30.0, 11, stall_p=0.0)
    backlog = s.t - s.t[0] < 1.5
    h = s.h.copy()
    h[backlog] = h[backlog][-1]
    cd = ClockDiscipline()
    bounds = np.array(arrival_bounds(list(s.d), list(h), [False] * len(h), cd.max_skew_ppm))
    y = run(cd, s.d, bounds, vectorised)
    assert np.all(y <= h)
    assert np.all(np.diff(y) > 0)
    assert np.max(np.abs(y - s.ref)[backlog]) < 2e-3          # the device clock, not the arrival
    assert rms((y - s.ref)[s.since(60)]) < TARGET_RMS_S
    assert not cd.events


def test_no_output_after_its_host_time_even_while_acquiring():
    # The fit anchored on a stale sample would put the next ones seconds late: they give way to
    # their host time.
    cd = ClockDiscipline()
    y = [cd.update(0.0, 10.0), cd.update(0.01, 9.0 + 0.011), cd.update(0.02, 9.0 + 0.021)]
    assert y[1] <= 9.011 or y[1] == y[0] + cd.min_step_s
    assert y[2] <= 9.021 or y[2] == y[1] + cd.min_step_s
