"""The live fusion feed against the batch interpolation and the truth simulator.

Samples of a simulated dive are pushed in their simulated host-arrival order (GX3 and PHINS
interleaved, as the recorders deliver them); the feed must give the estimates of the same
filter stepped on :func:`fusion.model.inputs.align_inputs` of the whole record, the ADV-head
velocity of the truth, and a per-sample processing cost within the 5 ms budget.
"""

from __future__ import annotations

import numpy as np
import pytest

from fusion.filters import build_model, make_filter
from fusion.filters.live import LiveFilter
from fusion.live.feed import LiveFeed
from fusion.model.inputs import FIELDS, FusionInputs, Geometry, align_inputs
from fusion.model.noise import ImuNoise
from fusion.sim import simulate
from fusion.sim.world import World, chunked


class RecordingFilter(LiveFilter):
    """The live filter, keeping the inputs of every :meth:`step_many` call."""

    def __init__(self, model):
        super().__init__(model)
        self.bursts: list[FusionInputs] = []

    def step_many(self, samples):
        self.bursts.append(samples)
        return super().step_many(samples)


@pytest.fixture(scope="module")
def dive():
    sim = simulate("dive", 30.0, 3)
    geometry = Geometry.from_config(None, q_b_to_mu=sim.params.q_b_to_mu_true)
    feed = LiveFeed(RecordingFilter(build_model("full", geometry, ImuNoise.from_config(), 0.01)))
    g, p, a = sim.gx3, sim.phins, sim.adv
    events = sorted([(h, 0, i) for i, h in enumerate(sim.host_time_s["gx3"])]
                    + [(h, 1, i) for i, h in enumerate(sim.host_time_s["phins"])]
                    + [(h, 2, i) for i, h in enumerate(sim.host_time_s["adv"])])
    pending_at_epoch = []
    for _, kind, i in events:
        if kind == 0:
            feed.add_gx3(g.t_s[i], g.gyro_radps[i], g.accel_mps2[i])
        elif kind == 2:
            feed.add_adv(a.t_s[i], a.vel_xyz_mps[i])
        else:
            feed.add_phins(p.t_s[i], p.roll_rad[i], p.pitch_rad[i], p.heading_rad[i], p.rates_b_radps[i],
                           p.accel_b_mps2[i], p.vel_ned_mps[i])
        feed.process()
        if kind == 1 and feed.estimates:
            pending_at_epoch.append((p.t_s[i], feed.estimates[-1].t_s))
    return sim, geometry, feed, pending_at_epoch


def test_live_equals_filter_on_batch_inputs(dive):
    sim, geometry, feed, _ = dive
    inputs = align_inputs(sim.gx3, sim.phins)
    reference = make_filter("full", geometry, dt=0.01)
    ref = np.array([reference.step({n: getattr(inputs, n)[k] for n in FIELDS})["dv_b_mps"] for k in range(len(inputs))])
    t_live = np.array([e.t_s for e in feed.estimates])
    idx = np.searchsorted(inputs.t_s, t_live)
    assert np.array_equal(inputs.t_s[idx], t_live)  # every sample once, in order, none skipped inside
    assert len(t_live) >= len(inputs) - 2 * 5  # only the last PHINS intervals are still pending
    dv_live = np.array([e.dv_b_mps for e in feed.estimates])
    assert np.abs(dv_live - ref[idx]).max() < 1e-4  # m/s: window splines vs whole-record splines


def test_one_filter_call_per_phins_epoch_with_the_results_of_one_step_per_sample(dive):
    sim, geometry, feed, _ = dive
    bursts = feed.filter.bursts
    sizes = np.array([len(b) for b in bursts])
    assert np.median(sizes) == 5 and sizes.max() <= 7  # 100 Hz GX3 samples of one 20 Hz PHINS interval
    reference = make_filter("full", geometry, dt=0.01)
    records = [reference.step({n: getattr(b, n)[k] for n in FIELDS}) for b in bursts for k in range(len(b))]
    estimates = list(feed.estimates)
    assert len(estimates) == len(records)
    for key in ("dv_b_mps", "v_adv_ned_mps", "gyro_bias_radps", "accel_bias_mps2", "sigma_dv_b_mps"):
        want = np.array([r[key] for r in records])
        got = np.array([getattr(e, key) for e in estimates])
        assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max(), key
    assert reference.converged == estimates[-1].converged


def test_live_adv_velocity_follows_the_truth(dive):
    sim, _, feed, _ = dive
    t = np.array([e.t_s for e in feed.estimates])
    v = np.array([e.v_adv_ned_mps for e in feed.estimates])
    truth = np.column_stack([np.interp(t, sim.truth["t_s"], sim.truth["v_adv_ned_mps"][:, i]) for i in range(3)])
    settled = t > t[0] + 10.0
    err = np.abs(v - truth)[settled]
    assert np.median(err) < 0.005 and err.max() < 0.03  # m/s
    nis = np.array([e.nis for e in feed.estimates])[settled]
    assert 0.5 < np.median(nis) < 5.0  # a healthy filter: NIS near its 3 degrees of freedom (median ≈ 2.4)


def test_live_current_follows_the_truth(dive):
    sim, _, feed, _ = dive
    t = np.array([c.t_s for c in feed.currents])
    assert len(t) > 0.9 * np.sum(sim.adv.t_s > feed.estimates[0].t_s + 1.0)  # nearly every ADV sample
    c = np.array([c.current_ned_mps for c in feed.currents])
    truth = np.column_stack([np.interp(t, sim.truth["t_s"], sim.truth["current_ned_mps"][:, i]) for i in range(3)])
    settled = t > t[0] + 10.0
    err = np.abs(c - truth)[settled]
    assert np.median(err) < 0.01, np.median(err, axis=0)  # m/s: the ADV noise is ~1 cm/s


def test_lag_behind_the_newest_phins_epoch_is_at_most_two_intervals(dive):
    _, _, feed, pending = dive
    lag = np.array([t_phins - t_est for t_phins, t_est in pending])
    dt_phins = 0.05
    assert lag.min() >= feed.lookahead * dt_phins - 0.011  # never interpolated past the lookahead
    assert lag.max() <= (feed.lookahead + 1) * dt_phins + 0.011


def test_per_sample_processing_cost_within_budget(dive):
    _, _, feed, _ = dive
    stats = feed.stats.summary()
    assert stats["dropped"] == 0 and stats["processed"] == len(feed.estimates)
    assert stats["cost_ms_p99"] < 5.0, stats


def test_nmea_phins_marks_the_feed_unavailable():
    feed = LiveFeed(make_filter("seed", Geometry.from_config(), dt=0.01))
    feed.add_phins(0.0, 0.0, 0.0, 0.0, None, None, np.zeros(3))
    assert feed.process() == [] and "Std Bin" in feed.unavailable


def test_negative_lookahead_is_refused():
    from fusion.errors import FusionError

    with pytest.raises(FusionError, match="lookahead"):
        LiveFeed(make_filter("seed", Geometry.from_config(), dt=0.01), lookahead=-1)


def test_a_late_phins_clock_leaves_the_estimates_on_the_gx3_timeline():
    """A PHINS whose epochs are stamped τ = 0.1 s late (its output latency), the alignment's
    ``time_map`` t → t + τ: the feed moves the PHINS epochs back onto the GX3 timeline, so the
    estimates carry the GX3 sample times and equal the filter on the unshifted record (and the
    ADV head velocity follows the truth at those times) — the offline path of fusion.offline.fuse_log."""
    tau = 0.1
    sim = simulate("dive", 20.0, 5)
    geometry = Geometry.from_config(None, q_b_to_mu=sim.params.q_b_to_mu_true)
    feed = LiveFeed(make_filter("full", geometry, dt=0.01), time_map=lambda t: np.asarray(t) + tau)
    g, p = sim.gx3, sim.phins
    for i in range(len(p)):
        feed.add_phins(p.t_s[i] + tau, p.roll_rad[i], p.pitch_rad[i], p.heading_rad[i], p.rates_b_radps[i],
                       p.accel_b_mps2[i], p.vel_ned_mps[i])
    for k in range(len(g)):
        feed.add_gx3(g.t_s[k], g.gyro_radps[k], g.accel_mps2[k])
    feed.process()
    t_live = np.array([e.t_s for e in feed.estimates])
    inputs = align_inputs(sim.gx3, sim.phins)
    idx = np.searchsorted(inputs.t_s, t_live)
    assert len(t_live) > 1500 and np.allclose(inputs.t_s[idx], t_live, atol=1e-9, rtol=0.0)
    truth = chunked(World(sim.params).truth, t_live)
    v_adv = np.array([e.v_adv_ned_mps for e in feed.estimates])
    late = t_live > t_live[0] + 10.0
    assert np.sqrt(np.mean((v_adv - truth["v_adv_ned_mps"])[late] ** 2)) < 0.01
