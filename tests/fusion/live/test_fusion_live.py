"""The live filter's lean per-sample path against the offline engine and the shared model code.

Independent references: the offline forward filter (:class:`fusion.filters.engine.ForwardFilter`,
exact mode held throughout, linearised at the live filter's own previous estimates — the same
filter, computed by other code), the models' vectorised ``inputs``, :func:`compute_outputs`,
:class:`InputQuadrature` and :class:`InnovationMonitor`. "Identical" is 1e-12 relative to each
quantity's scale.
"""

from __future__ import annotations

import numpy as np
import pytest

from fusion.errors import FusionError
from fusion.filters import RECORD_KEYS, EngineOptions, build_model, make_filter
from fusion.filters.engine import ForwardFilter, make_result
from fusion.filters.full import FullModel
from fusion.filters.live import LiveFilter, StepQuadrature, _FloatOutputs, _observe, _row_inputs
from fusion.filters.model import InputQuadrature
from fusion.filters.monitor import InnovationMonitor, MonitorOptions
from fusion.filters.result import compute_outputs
from fusion.filters.seed import SeedModel
from fusion.model.inputs import FIELDS, FusionInputs
from tests.fusion.filters.test_fusion_cases import make_case

NEVER_STEADY = EngineOptions(converge_tol=0.0)
"""The offline engine stays in its exact (textbook) mode, as the live filter always is."""


def assert_same(actual, expected, rtol=1e-12):
    """Equal within ``rtol`` of the scale of each column (rows: samples) of ``expected``."""
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    assert actual.shape == expected.shape
    scale = np.max(np.abs(expected), axis=0, keepdims=True) if expected.ndim > 1 else np.max(np.abs(expected))
    err = np.abs(actual - expected) / np.maximum(scale, 1e-300)
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert np.all(err <= rtol), f"worst relative difference {np.max(err):.3g} at {worst}"


@pytest.fixture(scope="module")
def case():
    """A 60 s dive with 1.5 s of GX3 samples missing after 30 s (an irregular step)."""
    c = make_case("dive", 60.0, 11, flex_rms_deg=0.3, flex_hz=3.0)
    t = c.inputs.t_s
    keep = ~((t > t[0] + 30.0) & (t < t[0] + 31.5))
    return c, FusionInputs(**{name: getattr(c.inputs, name)[keep] for name in FIELDS})


def _samples(inputs: FusionInputs, lo: int = 0, hi: int | None = None) -> list[dict]:
    return [{name: getattr(inputs, name)[k] for name in FIELDS} for k in range(lo, len(inputs) if hi is None else hi)]


@pytest.mark.parametrize("model", ["full", "seed"])
def test_live_filter_is_the_offline_forward_filter(case, model):
    c, inputs = case
    live = make_filter(model, c.geometry, c.noise, dt=0.01, options=NEVER_STEADY)
    states, nis, sigmas = [], [], []
    for sample in _samples(inputs):
        live.step(sample)
        states.append(live.x.copy())
        nis.append(float(live.last["nis"]))
        sigmas.append(live.last["sigma_dv_b_mps"])
    states = np.array(states)
    x_lin = np.vstack([np.zeros((1, states.shape[1])), states[:-1]])  # the live filter's linearisation points
    model_obj = build_model(model, c.geometry, c.noise, 0.01)
    block = ForwardFilter(model_obj, NEVER_STEADY).process(inputs, x_lin)
    assert_same(states, block.x_f)
    assert_same(nis, block.nis)
    restarts = np.isin(inputs.t_s, [e.t_s for e in block.events if e.kind == "divergence"])
    offline_sigma = make_result(model_obj, inputs, block).sigma_dv_b_mps  # the linearisation error included
    # at a divergence the live record shows the re-initialised covariance, the offline one the filter's before it
    assert_same(np.asarray(sigmas)[~restarts], offline_sigma[~restarts])
    assert [e[:2] for e in live.events] == [e[:2] for e in block.events]
    assert {"start", "gap"} <= {e.kind for e in live.events}


@pytest.mark.parametrize("model", ["full", "seed"])
def test_step_many_gives_the_records_of_sequential_steps(case, model):
    c, inputs = case
    samples = _samples(inputs, 0, 2500)
    one, many = (make_filter(model, c.geometry, c.noise, dt=0.01) for _ in range(2))
    records = [one.step(s) for s in samples]
    rng = np.random.default_rng(3)
    cuts = np.cumsum(rng.integers(1, 8, size=len(samples)))
    bursts = np.split(np.arange(len(samples)), cuts[cuts < len(samples)])
    got = []
    for k, idx in enumerate(bursts):  # alternate the two input forms
        burst = [samples[i] for i in idx]
        got += many.step_many(burst if k % 2 else FusionInputs(**{n: np.array([s[n] for s in burst]) for n in FIELDS}))
    assert all(tuple(r) == RECORD_KEYS for r in got)
    for key in RECORD_KEYS:
        assert_same([r[key] for r in got], [r[key] for r in records])
    assert_same(many.P, one.P)
    assert many.events == one.events and many.converged == one.converged and many.count == one.count
    assert set(many.last) == set(one.last) >= {"sigma_dv_b_mps", "flex_tilt_rad", "nis", "alpha", "beta"}
    for key, value in one.last.items():
        assert_same(many.last[key], value)
    cols = many.columns
    assert len(cols["dv_b_mps"]) == len(bursts[-1]) and cols["converged"].dtype == bool
    assert_same(cols["v_adv_ned_mps"][-1], one.last["v_adv_ned_mps"])


@pytest.mark.parametrize("model", ["full", "seed"])
def test_per_sample_model_inputs_and_outputs_are_the_vectorised_ones(case, model):
    c, inputs = case
    m = build_model(model, c.geometry, c.noise, 0.01)
    chunk = inputs.slice(1000, 1040)
    rng = np.random.default_rng(5)
    n = m.linear.n
    x = rng.normal(size=(len(chunk), n)) * np.sqrt(np.diag(m.linear.P0)) * 0.5
    x[:, 0:3] *= 1e-3                         # Δv of mm/s…
    if model == "full":
        x[::2, 3:6] *= 1e-4                   # …and tilts on both sides of rotate_by's 1e-4 rad series switch
    u, level, y = m.inputs(chunk, x)
    rows = _row_inputs(m).begin(chunk)
    got = [rows(k, x[k]) for k in range(len(chunk))]
    rows_in = m.linear.input_rows
    assert_same([g[0] for g in got], u[:, :rows_in])
    assert_same([g[2] for g in got], y)
    if level is not None:
        assert_same([g[1] for g in got], level)
    u0, _, y0 = m.inputs(chunk.slice(0, 1))
    assert_same(rows(0, None)[0], u0[0, :rows_in]) and assert_same(rows(0, None)[2], y0[0])
    A = rng.normal(size=(len(chunk), 3, 3)) * 1e-3
    cov = A @ np.transpose(A, (0, 2, 1))
    var = rng.uniform(1e-8, 1e-4, size=(len(chunk), n))
    sl = m.linear.slices
    ref = compute_outputs(m, chunk, x, cov, var[:, sl["bg"]], var[:, sl["ba"]])
    out = _FloatOutputs(m)
    got = [out(chunk.q_b_to_w[k].tolist(), chunk.omega_b_radps[k].tolist(), chunk.vel_ned_mps[k].tolist(),
               x[k].tolist(), cov[k].tolist(), var[k].tolist()) for k in range(len(chunk))]
    assert set(got[0]) == set(ref)
    for key, value in ref.items():
        assert_same([g[key] for g in got], value)


def test_step_quadrature_is_the_input_quadrature():
    rng = np.random.default_rng(7)
    G = rng.normal(size=(12, 12))
    t = np.cumsum(np.where(rng.random(400) < 0.03, 0.05, 0.01) + rng.normal(0.0, 5e-4, 400))
    u = rng.normal(size=(400, 12))
    level = rng.normal(size=(400, 12))
    for lev in (None, level):
        ref = InputQuadrature(G, 0.01, 6)
        one = StepQuadrature(G, 0.01, 6)
        for lo, hi in ((0, 1), (1, 3), (3, 170), (170, 400)):  # the reference in chunks, carrying across them
            b, h, irregular = ref(t[lo:hi], u[lo:hi], None if lev is None else lev[lo:hi])
            for k in range(lo, hi):
                bk, hk, irr, eps2 = one(float(t[k]), u[k, :6].tolist(), None if lev is None else lev[k])
                assert_same(bk, b[k - lo]) and assert_same(hk, h[k - lo])
                assert irr == irregular[k - lo]
                jitter = ref.jitter[k - lo]
                assert (eps2 is None) == bool(np.isnan(jitter[0]))
                if eps2 is not None:
                    assert_same(eps2, jitter)
        assert np.count_nonzero(irregular) > 0


def test_one_sample_monitor_is_the_innovation_monitor():
    opts = MonitorOptions(alarm_hold_s=0.05, holdoff_s=0.2)
    ref, one = InnovationMonitor(opts, 2, 0.01), InnovationMonitor(opts, 2, 0.01)
    rng = np.random.default_rng(9)
    nu = rng.normal(size=(3000, 2))
    nu[1000:1010] *= 40.0                     # large innovations: an alarm, the hold-off…
    nu[1040:1100] += 3.0                      # …a bias step: another alarm, …
    nu[1500:1504] += 30.0                     # …and a run too short for one
    A = rng.normal(size=(2, 2))
    S = A @ A.T + np.eye(2)
    alarms_ref, alarms_one = [], []
    for lo in range(0, 3000, 100):
        use = lo >= 300
        k = lo
        while k < lo + 100:
            obs = ref.observe(nu[k:lo + 100], np.linalg.inv(S), use=use)
            if obs.alarm is None:
                break
            alarms_ref.append(k + obs.alarm)
            ref.diverged()
            k += obs.alarm + 1
        for j in range(lo, lo + 100):
            alarm, T, nis = _observe(one, nu[j], S, use)
            assert_same(nis, float(nu[j] @ np.linalg.solve(S, nu[j])))
            if alarm:
                alarms_one.append(j)
                one.diverged()
        assert_same([one.sum_nis, one.sum_T, one.count], [ref.sum_nis, ref.sum_T, ref.count])
        assert_same(one.lp, ref.lp)
        assert (one.above, one.holdoff) == (ref.above, ref.holdoff)
    assert alarms_one == alarms_ref and len(alarms_ref) >= 2


def test_bad_samples_are_refused_and_leave_the_filter_untouched(case):
    c, inputs = case
    f = make_filter("seed", c.geometry, c.noise, dt=0.01)
    good = _samples(inputs, 0, 20)
    f.step_many(good[:10])
    x, count = f.x.copy(), f.count
    missing = dict(good[10])
    del missing["vel_ned_mps"]
    short = {**good[10], "q_b_to_w": good[10]["q_b_to_w"][:3]}
    nan = {**good[10], "f_mu_mps2": np.array([0.0, np.nan, 9.8])}
    text = {**good[10], "omega_b_radps": ["a", "b", "c"]}
    for bad, match in (([good[10], missing], "sample 1 has no field 'vel_ned_mps'"),
                       ([short], "q_b_to_w must hold 4 numbers, got 3"),
                       ([good[10], nan], "f_mu_mps2 is not finite at row 1"),
                       ([text], "field omega_b_radps = .* is not numbers"),
                       ([good[11], good[10]], "t_s must increase"),
                       ([good[5]], "t_s must increase")):
        with pytest.raises(FusionError, match=match):
            f.step_many(bad)
        assert np.array_equal(f.x, x) and f.count == count
    assert f.step_many([]) == []
    f.step_many(good[10:])
    assert f.count == 20


@pytest.mark.parametrize("base", [FullModel, SeedModel])
def test_other_models_take_the_generic_path_with_the_same_results(case, base):
    """A model type the lean path does not know is filtered through ``model.inputs`` and
    ``compute_outputs`` per sample — the shared vectorised code — with the same results."""
    c, inputs = case
    custom = type("Custom", (base,), {})(c.geometry, c.noise, 0.01)
    generic = LiveFilter(custom)
    lean = make_filter(base.name, c.geometry, c.noise, dt=0.01)
    samples = _samples(inputs, 0, 600)
    got = [r for k in range(0, 600, 5) for r in generic.step_many(samples[k:k + 5])]
    want = [lean.step(s) for s in samples]
    for key in RECORD_KEYS:
        assert_same([r[key] for r in got], [r[key] for r in want])
    for key, value in lean.last.items():
        assert_same(generic.last[key], value)


def test_live_filter_recovers_from_a_divergence_as_the_offline_one_does():
    """Deck run: hand rotations of the Microstrain (0–80 s, no fusion model holds: the sensor
    turns on its mount) raise divergence alarms; then crane swings, which the model does hold.
    The live filter re-initialises its estimate with its covariance (it is its own linearisation
    point: kept, a diverged estimate fed the nonlinear flex terms and the NIS grew to 1e27) and,
    like the offline forward filter, is healthy again once its noise scales have re-adapted: the
    NIS of the 2 monitored components near χ²₂ (median 1.39) over the last 20 s. Both test for
    convergence after a reset on the same samples (every ``converge_check``-th of the run: the
    offline one counted from the reset, converged 0.4 s later and adapted β differently, 0.41
    against 1.34 seen), so their noise scales and NIS follow each other through the alarms."""
    from fusion.filters import run_offline

    case = make_case("deck", 200.0, 3)
    live = make_filter("full", case.geometry, case.noise, dt=0.01)
    nis = []
    for k in range(0, len(case.inputs), 5):
        live.step_many(case.inputs.slice(k, min(k + 5, len(case.inputs))))
        nis.append(live.columns["nis"].copy())
    nis = np.concatenate(nis)
    offline = run_offline(case.inputs, "full", case.geometry, case.noise, smooth=False)
    assert any(e.kind == "divergence" for e in live.events)
    early = [(e.t_s, e.kind) for e in live.events if e.t_s < 100.0]  # three alarms and an adaptation
    assert [k for _, k in early].count("divergence") == 3 and "adapt" in [k for _, k in early]
    assert early == [(e.t_s, e.kind) for e in offline.events if e.t_s < 100.0]
    late = case.inputs.t_s > 180.0
    live_median, offline_median = np.median(nis[late]), np.median(offline.nis[late])
    assert 0.7 < live_median < 2.0 and 0.7 < offline_median < 2.0
    assert abs(live_median - offline_median) < 0.3 * offline_median
