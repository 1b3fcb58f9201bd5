"""Motion correction by frequency band (issue 15; DESIGN.md §5.10): fusion.compare.bands against closed
forms, and polecal's head velocity against the baselines on a short simulated NMEA dive with a
4.8 °/s turn, judged against the simulator's truth (the heavy study is bench/bench_motion.py)."""

from __future__ import annotations

import numpy as np
import pytest

from bench.bench_motion import BASELINES, TURN, compose, verdict
from fusion.compare import baselines
from fusion.compare.bands import BAND_NAMES, band_errors, band_z, oracle_error
from fusion.filters import StrapdownOptions, run_offline
from fusion.model.inputs import align_inputs
from fusion.model.nav_derived import derived_noise
from tests.fusion.filters.test_fusion_cases import make_case

KEYS = ("v_mu_ned_mps", "v_adv_ned_mps")


def test_a_sine_lands_in_its_band_with_its_rms():
    t = np.arange(0.0, 120.0, 0.01)
    amp = {0.05: 3e-3, 0.5: 2e-3, 3.0: 1e-3, 20.0: 0.5e-3}
    e = np.zeros((len(t), 3))
    for f, a in amp.items():
        e[:, 0] += a * np.sin(2 * np.pi * f * t)
    b = band_errors(t, e)
    for a, name in zip(amp.values(), BAND_NAMES[:4], strict=True):
        assert b[name] == pytest.approx(a / np.sqrt(2.0), rel=1e-3)
    assert b["total"] ** 2 == pytest.approx(sum(b[n] ** 2 for n in BAND_NAMES[:4]), rel=1e-9)  # Parseval
    const = band_errors(t, np.tile([1e-3, 0.0, 0.0], (len(t), 1)))
    assert const["1-min"] == pytest.approx(1e-3) and const["<0.1 Hz"] == pytest.approx(1e-3)


def test_band_z_of_white_noise_at_its_sigma_is_one_in_total_and_split_by_bandwidth():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 600.0, 0.01)
    sigma = np.full((len(t), 3), 2e-3)
    z = band_z(t, rng.standard_normal((len(t), 3)) * sigma, sigma)
    assert z["total"] == pytest.approx(1.0, abs=0.01)
    assert z["10-50 Hz"] == pytest.approx(np.sqrt(40.0 / 50.0), abs=0.01)


def test_the_oracle_blend_is_the_total_alone_and_the_inverse_variance_blend_of_two():
    """fusion.compare.bands.oracle_error: one estimate's is its total RMS (Parseval); two with
    independent white errors reach the inverse-variance blend, √(1/(1/σ₁² + 1/σ₂²)) per axis; two whose errors
    lie in different bands reach almost nothing."""
    rng = np.random.default_rng(11)
    t = np.arange(0.0, 300.0, 0.01)
    a, b = 2e-3 * rng.standard_normal((len(t), 3)), 1e-3 * rng.standard_normal((len(t), 3))
    assert oracle_error(t, [a]) == pytest.approx(band_errors(t, a)["total"], rel=1e-12)
    assert oracle_error(t, [a, b]) == pytest.approx(np.sqrt(3.0 / (1 / 2e-3**2 + 1 / 1e-3**2)), rel=0.03)
    phase = rng.uniform(0.0, 2.0 * np.pi, 3)
    low, high = (1e-3 * np.sin(2.0 * np.pi * f * t[:, None] + phase) for f in (0.02, 7.0))  # whole periods
    assert oracle_error(t, [low, high]) < 1e-6 * band_errors(t, low)["total"]


@pytest.fixture(scope="module")
def nmea_turn():
    """A 300 s NMEA-only (5 Hz) dive whose first 180° turn (4.8 °/s peak) is inside the run, pole
    flexing 0.2° at 3 Hz: polecal (full + strapdown blend) and the baselines a user could apply."""
    case = make_case("dive", 300.0, 2, flex_rms_deg=0.2, flex_hz=3.0, phins_rate_hz=5.0, **TURN)
    nan = np.full_like(case.sim.phins.rates_b_radps, np.nan)
    import dataclasses
    nav = dataclasses.replace(case.sim.phins, rates_b_radps=nan, accel_b_mps2=nan)
    inputs = align_inputs(case.sim.gx3, nav)
    geo = case.geometry
    noise = derived_noise(case.noise, 5.0, lever_arm_m=geo.lever_arm_m)
    polecal = run_offline(inputs, "full", geo, noise, strapdown=StrapdownOptions(phins_rate_hz=5.0))
    seed = run_offline(inputs, "seed", geo, noise)
    est = {"polecal": {k: getattr(polecal, k) for k in KEYS},
           "rigid": compose(inputs, geo, np.zeros((len(inputs), 3))),
           "mhkit": None,
           "dolfyn+PHINS": compose(inputs, geo, baselines.dolfyn_delta_v(inputs, geo)),
           "seed": {k: getattr(seed, k) for k in KEYS},
           "gyro": compose(inputs, geo, baselines.gyro_only(inputs, geo))}
    return case, inputs, polecal, est


@pytest.mark.parametrize("key", KEYS)
def test_polecal_beats_every_baseline_in_every_band(nmea_turn, key):
    """Issue 15 targets: per band ≤ 1.25 × the best baseline + 0.25 mm/s, total ≤ 0.6 × the best
    baseline's (mhkit, an optional extra, is in the bench only)."""
    case, inputs, _, est = nmea_turn
    k = case.keep
    bands = {m: None if est[m] is None else band_errors(inputs.t_s[k], (est[m][key] - case.truth[key])[k])
             for m in ("polecal",) + BASELINES}
    ok, misses = verdict(bands)
    assert ok, misses


def test_the_world_velocity_follows_the_truth_through_the_turn(nmea_turn):
    """The turn of issue 15 (5-s means of v_mu reached 12 mm/s at 4.8 °/s elsewhere): here every
    5-s mean inside the turn stays within 2.5 mm/s of the simulator's truth, and the turn's are no
    worse than the straight legs' (what is left is the PHINS velocity noise below the crossover)."""
    case, inputs, polecal, _ = nmea_turn
    yaw = np.degrees(np.abs(case.truth["omega_b_radps"][:, 2]))
    assert yaw.max() > 4.5
    err = polecal.v_mu_ned_mps - case.truth["v_mu_ned_mps"]
    n = 500
    starts = [i for i in range(0, len(err) - n, n) if case.keep[i]]
    turning = [i for i in starts if yaw[i:i + n].mean() > 2.0]
    straight = [i for i in starts if yaw[i:i + n].max() < 0.5]
    assert len(turning) >= 4 and len(straight) >= 4

    def means(rows):
        return np.array([np.linalg.norm(err[i:i + n].mean(axis=0)) for i in rows])

    assert means(turning).max() < 2.5e-3, means(turning)
    assert np.sqrt(np.mean(means(turning) ** 2)) < 1.5 * np.sqrt(np.mean(means(straight) ** 2)) + 0.5e-3


def test_the_reported_sigma_covers_the_blended_velocity_error(nmea_turn):
    """Issue 15 "1σ honest" on the NMEA turn: RMS z of polecal's v_mu and v_adv (error over the
    reported 1σ) over the axes within 0.7–1.3, and each NED axis within 0.7–1.4 (measured: 1.27 /
    1.34 / 1.09 for v_mu; the horizontal axes were 1.4–1.7 before the blend's model took the
    flex-tilt drift, fusion.filters.strapdown)."""
    case, inputs, polecal, _ = nmea_turn
    k = case.keep
    for key in KEYS:
        z = (getattr(polecal, key) - case.truth[key])[k] / getattr(polecal, "sigma_" + key)[k]
        rms = np.sqrt(np.mean(z**2, axis=0))
        assert 0.7 < np.sqrt(np.mean(rms**2)) < 1.3, (key, rms)
        assert np.all((rms > 0.7) & (rms < 1.4)), (key, rms)


def test_structure_fit_recovers_white_noise_on_a_random_walk():
    """d = white (σ = 3 mm/s) + random walk (√q = 2e-3 m/s/√s), one row per 0.2 s: the fit's σ²
    and q within 10 % (robust variance of lagged differences is 2σ² + q m Δt)."""
    from fusion.filters.strapdown import structure_fit

    rng = np.random.default_rng(7)
    n, dt, sigma, q = 20000, 0.2, 3e-3, (2e-3) ** 2
    d = sigma * rng.standard_normal((n, 3)) + np.cumsum(np.sqrt(q * dt) * rng.standard_normal((n, 3)), axis=0)
    s2, qv = structure_fit(d, dt)
    np.testing.assert_allclose(s2, sigma**2, rtol=0.1)
    np.testing.assert_allclose(qv, q, rtol=0.1)


def test_the_blend_does_not_depend_on_how_the_run_is_cut(nmea_turn):
    """Fed in chunks of 3 000 or 17 000 samples, the blend is the one of the whole run to within
    what the Δv filter's own result changes with the cut (its re-linearised passes work per
    block: ~1e-5 m/s); the blend adds no cut dependence of its own."""
    from fusion.filters import iter_offline, nominal_step
    from fusion.filters.result import FusionResult

    case, inputs, polecal, _ = nmea_turn
    noise = derived_noise(case.noise, 5.0, lever_arm_m=case.geometry.lever_arm_m)
    for size in (3000, 17000):
        parts = list(iter_offline(inputs.chunks(size), "full", case.geometry, noise, lag_s=None,
                                  dt=nominal_step(inputs.t_s), strapdown=StrapdownOptions(phins_rate_hz=5.0)))
        cut = FusionResult.concatenate(parts)
        dv = np.abs(cut.dv_b_mps - polecal.dv_b_mps).max()
        assert dv < 1e-4
        assert np.abs(cut.v_mu_ned_mps - polecal.v_mu_ned_mps).max() < 2.0 * dv + 1e-8


FLEX_CASES = {
    # world: (NMEA-only PHINS, simulator overrides, seed) — none of these the filter assumes
    "nmea torsion": (True, {"world": "torsion"}, 3),
    "nmea broadband": (True, {"world": "broadband"}, 4),
    "nmea narrowband": (True, {"world": "narrowband"}, 5),
    "stdbin two-mode": (False, {"world": "two-mode"}, 6),
    "stdbin GX3 noise ×2": (False, {"flex_rms_deg": 0.3, "flex_hz": 2.0, "gyro_white_radps_rthz": 2 * 5.235988e-4,
                                    "accel_white_mps2_rthz": 2 * 7.84532e-4}, 7),
    "stdbin clean PHINS velocity": (False, {"flex_rms_deg": 0.2, "flex_hz": 3.0, "phins_velocity_noise_mps": 1e-4}, 8),
}


class _FitOnlyBlend:
    """The blend as it was before the noise-model terms (fusion.filters.strapdown docstring, "What d cannot
    show"): q_v from the fit and the configured floor only, no torsion variance — the accuracy
    reference the honest model must not fall behind."""

    @staticmethod
    def make(geo, noise, options):
        from fusion.filters.strapdown import VelocityBlend

        class FitOnly(VelocityBlend):
            def _intensity(self, beta):
                return np.broadcast_to(np.maximum(self.q_fit, self.q_accel + self.q_attitude), (len(beta), 3))

            def _torsion(self, inputs, result, R_bw):
                return np.zeros((len(result), 3))

        return FitOnly(geo, noise, options, exact=True)


def _blend(blend, inputs, result):
    from fusion.filters.result import FusionResult

    return FusionResult.concatenate(blend.push(inputs, result) + blend.flush())


@pytest.fixture(scope="module")
def flex_worlds():
    """240 s dives (the first turn inside) in the flex worlds of fusion.sim.FLEX_WORLDS and a GX3 twice
    as noisy as configured, Std Bin (20 Hz) or NMEA-only (5 Hz) PHINS: the Δv filter run once, then
    blended with the honest model and with the fit-only one."""
    from fusion.filters.strapdown import VelocityBlend
    from fusion.sim import FLEX_WORLDS

    out = {}
    for name, (nmea, spec, seed) in FLEX_CASES.items():
        kw = dict(TURN, phins_rate_hz=5.0 if nmea else 20.0)
        spec = dict(spec)
        kw.update(FLEX_WORLDS[spec.pop("world")] if "world" in spec else {})
        kw.update(spec)
        case = make_case("dive", 240.0, seed, **kw)
        geo = case.geometry
        if nmea:
            import dataclasses
            nan = np.full_like(case.sim.phins.rates_b_radps, np.nan)
            inputs = align_inputs(case.sim.gx3, dataclasses.replace(case.sim.phins, rates_b_radps=nan,
                                                                    accel_b_mps2=nan))
            noise = derived_noise(case.noise, 5.0, lever_arm_m=geo.lever_arm_m)
        else:
            inputs, noise = case.inputs, case.noise
        options = StrapdownOptions(phins_rate_hz=kw["phins_rate_hz"])
        full = run_offline(inputs, "full", geo, noise)
        honest = _blend(VelocityBlend(geo, noise, options, exact=True), inputs, full)
        fit_only = _blend(_FitOnlyBlend.make(geo, noise, options), inputs, full)
        out[name] = (case, inputs, honest, fit_only)
    return out


@pytest.mark.parametrize("world", list(FLEX_CASES))
def test_the_blended_sigma_is_honest_in_worlds_the_filter_does_not_assume(flex_worlds, world):
    """Issue 15 "1σ honest": RMS z of v_mu and v_adv (error against the simulator's truth over the
    reported 1σ) within 0.7–1.3 in total, no band and no NED axis over-confident beyond 1.3. Per axis,
    because the Δv filter's covariance is in the body frame and the blend's in NED: taken axis for
    axis (before), a vehicle heading east gave N the pole's along-axis Δv variance and E its
    cross-axis one — z 2.0 on N, 1.1 on E with a clean PHINS velocity (1.38 over the three)."""
    case, inputs, honest, _ = flex_worlds[world]
    k = case.keep
    for key in KEYS:
        err, sigma = (getattr(honest, key) - case.truth[key])[k], getattr(honest, "sigma_" + key)[k]
        z = band_z(inputs.t_s[k], err, sigma)
        assert 0.7 <= z["total"] <= 1.3, (key, z)
        assert max(z[b] for b in BAND_NAMES[:4]) <= 1.3, (key, z)
        for axis in range(3):
            z_axis = band_z(inputs.t_s[k], err[:, axis:axis + 1], sigma[:, axis:axis + 1])["total"]
            assert z_axis <= 1.3, (key, "NED"[axis], z_axis)


@pytest.mark.parametrize("world", list(FLEX_CASES))
def test_the_honest_noise_model_costs_no_accuracy_in_any_band(flex_worlds, world):
    """The terms that make the σ honest change the blend's gains too: per band (and 1-minute means,
    total) the error is no worse than the fit-only blend's (5 % + 0.05 mm/s)."""
    case, inputs, honest, fit_only = flex_worlds[world]
    k = case.keep
    for key in KEYS:
        new = band_errors(inputs.t_s[k], (getattr(honest, key) - case.truth[key])[k])
        old = band_errors(inputs.t_s[k], (getattr(fit_only, key) - case.truth[key])[k])
        worse = {b: (1e3 * new[b], 1e3 * old[b]) for b in BAND_NAMES if new[b] > 1.05 * old[b] + 0.05e-3}
        assert not worse, (key, worse)
