"""Tick counter unwrapping (GX3 u32 at 62 500 Hz, reference/gx3.md §1.4; PHINS 100 µs time of day)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from acq.clock.tick_unwrap import TickUnwrapper
from acq.errors import ProtocolError

M = 1 << 32
TPS = 62_500


def test_wrap_period_is_19_09_hours():
    assert M / TPS == pytest.approx(68_719.476736)
    assert M / TPS / 3600 == pytest.approx(19.09, abs=0.005)


def test_wrap_is_continuous():
    ticks = [M - 62_500, M - 1, 0, 62_500]
    u = TickUnwrapper()
    t = u.update_many(ticks)
    np.testing.assert_array_equal(t, np.array([M - 62_500, M - 1, M, M + 62_500]) / TPS)
    assert [(e.kind, e.index, e.ticks_before, e.ticks_after) for e in u.events] == [("wrap", 2, M - 1, 0)]
    assert u.n_wraps == 1 and u.epoch == 0


def test_scalar_and_chunked_equal_one_call():
    rng = np.random.default_rng(1)
    true = np.cumsum(rng.integers(20_000_000, 30_000_000, 600)) + 123   # 320–480 s steps: ~3 days, 3 wraps
    raw = true % M
    whole = TickUnwrapper(wrap_window_s=600.0, gap_s=1e4).update_many(raw)
    np.testing.assert_array_equal(whole, (true - true[0] + raw[0]) / TPS)
    u = TickUnwrapper(wrap_window_s=600.0, gap_s=1e4)
    chunked = np.concatenate([u.update_many(raw[:7]), u.update_many(raw[7:300]), u.update_many(raw[300:])])
    np.testing.assert_array_equal(chunked, whole)
    u2 = TickUnwrapper(wrap_window_s=600.0, gap_s=1e4)
    np.testing.assert_array_equal([u2.update(int(v)) for v in raw], whole)
    assert u.n_wraps == u2.n_wraps == int((true[-1] - true[0] + raw[0]) // M)
    assert [e.kind for e in u.events] == ["wrap"] * u.n_wraps


def test_reset_far_from_wrap_starts_a_new_epoch():
    u = TickUnwrapper()
    t = u.update_many([1_000_000_000, 1_000_000_625, 100, 725])
    np.testing.assert_array_equal(t, np.array([1_000_000_000, 1_000_000_625, 100, 725]) / TPS)
    assert [(e.kind, e.index) for e in u.events] == [("reset", 2)]
    assert u.epoch == 1


def test_reset_after_wraps_restarts_the_wrap_count():
    u = TickUnwrapper()
    u.update_many([M - 625, 0, 625])                      # one wrap
    t = u.update_many([1250, 50_000_000, 7])              # … then a reset to 7 far from the top
    np.testing.assert_array_equal(t, np.array([M + 1250, M + 50_000_000, 7]) / TPS)
    assert [(e.kind, e.index) for e in u.events] == [("wrap", 1), ("gap", 4), ("reset", 5)]
    assert u.update(632) == 632 / TPS


def test_gap_and_wrap_with_gap():
    u = TickUnwrapper(gap_s=1.0)
    t = u.update_many([0, 625, 625 + 10 * TPS, M - 625, 30 * TPS])
    assert t[2] - t[1] == 10.0
    assert t[4] == pytest.approx((M + 30 * TPS) / TPS)
    assert [e.kind for e in u.events] == ["gap", "gap", "wrap", "gap"]


def test_phins_validity_time_of_day_wraps_at_midnight():
    day = 864_000_000                                      # 100 µs steps
    u = TickUnwrapper(10_000, modulus=day, wrap_window_s=60.0)
    raw = np.array([day - 10_000, day - 5_000, 0, 5_000])   # 23:59:59.0 … 00:00:00.5
    np.testing.assert_allclose(u.update_many(raw), np.array([86_399.0, 86_399.5, 86_400.0, 86_400.5]))
    assert [e.kind for e in u.events] == ["wrap"]


def test_event_dict_and_reset_method():
    u = TickUnwrapper()
    u.update_many([5, 3])
    assert u.events[0].to_dict() == {"kind": "reset", "index": 1, "ticks_before": 5, "ticks_after": 3}
    u.reset()
    assert u.update(2) == 2 / TPS and len(u.events) == 1


@pytest.mark.parametrize(("ticks", "match"), [([-1], "-1 outside"), ([M], f"{M} outside"),
                                               ([1.5], "1.5 is not an integer"),
                                               ([float("nan")], "nan is not an integer")])
def test_corrupt_tick_values_are_protocol_errors(ticks, match):
    with pytest.raises(ProtocolError, match=match):
        TickUnwrapper().update_many(ticks)


@pytest.mark.parametrize(("ticks", "match"), [([[1, 2]], "1-D"), (["a"], "integers")])
def test_bad_tick_arrays_are_named(ticks, match):
    with pytest.raises(ValueError, match=match):
        TickUnwrapper().update_many(ticks)


def test_bad_parameters_are_named():
    with pytest.raises(ValueError, match="ticks_per_s"):
        TickUnwrapper(0)
    with pytest.raises(ValueError, match="wrap_window_s"):
        TickUnwrapper(wrap_window_s=1e6)
    with pytest.raises(ValueError, match="gap_s"):
        TickUnwrapper(gap_s=-1)


@given(st.lists(st.integers(0, 2**32 - 1), min_size=1, max_size=60), st.integers(0, 2**32 - 1))
def test_scalar_update_equals_update_many(values, start):
    seq = [start] + values
    one, many = TickUnwrapper(62_500), TickUnwrapper(62_500)
    scalar = [one.update(v) for v in seq]
    np.testing.assert_array_equal(scalar, many.update_many(np.array(seq)))
    assert one.events == many.events and (one.epoch, one.n_wraps) == (many.epoch, many.n_wraps)
