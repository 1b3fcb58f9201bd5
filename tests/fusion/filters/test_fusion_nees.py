"""1σ honesty of the full model's Δv under large pole flex (issue 6: "NEES within its 95 % bounds").

Truth: the simulator (fusion.sim, via :func:`tests.fusion.filters.test_fusion_cases.make_case`) — the motion
delta evaluated from the simulated trajectory and pole flex, not from the filter.

The case is the one that exposed the along-pole linearisation error (fusion.filters.full,
module docstring): 0.5° RMS flex at 1 Hz, seed 3, where the tilt estimate sits a few mm off
in the weakly observable tilt–accelerometer-bias direction. Before the linearisation
covariance (and with the displacement prior's earlier ``T_c`` = 10 s) the NEES averaged 5.0
forward and 7.0 smoothed (84 % and 74 % of samples inside the per-sample χ²₃ 95 % interval),
the along-pole component alone 3.0; the bounds below fail that and pass the corrected model.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from fusion.filters import run_offline
from fusion.filters.full import FullModel
from fusion.model.inputs import FIELDS, FusionInputs
from tests.fusion.filters.test_fusion_cases import make_case

DURATION_S = 240.0
NEES_MAX = 3.5
"""Largest time-averaged NEES accepted (3 for a consistent 3-D estimate; the samples are
strongly correlated, so the average of one run scatters well beyond the χ² bound of independent
samples)."""
COVERAGE_MIN = 0.90
"""Fewest samples inside the per-sample 95 % χ²₃ interval."""


@pytest.fixture(scope="module")
def large_flex():
    case = make_case("dive", DURATION_S, 3, flex_rms_deg=0.5, flex_hz=1.0)
    return case, run_offline(case.inputs, "full", case.geometry, case.noise)


def _nees(case, dv: np.ndarray, cov: np.ndarray) -> np.ndarray:
    e = dv[case.keep] - case.dv_true[case.keep]
    return np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov[case.keep]), e)


@pytest.mark.parametrize("which", ["forward", "smoothed"])
def test_nees_is_consistent_under_large_flex(large_flex, which):
    case, res = large_flex
    dv, cov = (res.dv_b_forward_mps, res.cov_dv_b_forward) if which == "forward" else (res.dv_b_mps, res.cov_dv_b)
    nees = _nees(case, dv, cov)
    lo, hi = chi2.ppf([0.025, 0.975], 3)
    coverage = float(np.mean((nees >= lo) & (nees <= hi)))
    assert 1.0 <= nees.mean() <= NEES_MAX, f"{which} NEES mean {nees.mean():.2f}"
    assert coverage >= COVERAGE_MIN, f"{which}: {100 * coverage:.0f} % inside the 95 % interval"


def test_along_pole_error_is_covered(large_flex):
    """The along-pole component — the one the linearisation error lands in — on its own:
    normalised error squared about 1 (it was 3.3 forward, 6 smoothed)."""
    case, res = large_flex
    axis = case.geometry.pole_m / np.linalg.norm(case.geometry.pole_m)
    for dv, cov in ((res.dv_b_forward_mps, res.cov_dv_b_forward), (res.dv_b_mps, res.cov_dv_b)):
        e = (dv - case.dv_true)[case.keep] @ axis
        var = np.einsum("i,nij,j->n", axis, cov[case.keep], axis)
        assert np.mean(e * e / var) <= 1.5


def test_accuracy_is_kept(large_flex):
    """Accuracy kept: 0.81 mm/s smoothed, 1.25 forward on this case before the change (the
    uncorrected error is 118 mm/s)."""
    case, res = large_flex
    assert case.rms(res.dv_b_mps) < 1.0e-3
    assert case.rms(res.dv_b_forward_mps) < 1.5e-3


def test_linearisation_cov_is_the_variance_of_the_along_pole_delta_change():
    """Closed form against sampling: displace the tip ``e = r + s`` by δs ~ N(0, P_s) and take
    the change of the along-pole gyro motion delta ``(w × e)·r̂`` (numpy cross products)."""
    case = make_case("dive", 5.0, 1)
    model = FullModel(case.geometry, case.noise, 0.01)
    chunk = case.inputs.slice(0, 50)
    rng = np.random.default_rng(7)
    A = rng.standard_normal((3, 3)) * 2e-3
    P_s = A @ A.T
    r = model.pole
    axis = r / np.linalg.norm(r)
    w = (chunk.omega_mu_radps - case.geometry.gyro_bias_radps) @ model.R_mu_b.T
    w = w + np.array([0.05, -0.03, 0.02])  # a flex rate on top of the vehicle's
    fields = {name: getattr(chunk, name) for name in FIELDS}
    fields["omega_mu_radps"] = w @ model.R_mu_b + case.geometry.gyro_bias_radps  # R_μb⁻¹ = R_μbᵀ
    got = model.linearisation_cov(FusionInputs(**fields), P_s)
    ds = rng.multivariate_normal(np.zeros(3), P_s, size=20000)
    for k in (0, 17, 49):
        s = np.array([0.0, 4e-3, -3e-3])
        change = (np.cross(w[k], r + s + ds) - np.cross(w[k], r + s)) @ axis
        np.testing.assert_allclose(got[k], np.var(change) * np.outer(axis, axis), rtol=0.05, atol=1e-14)
    assert math.isclose(float(np.trace(got[0])), float(got[0] @ axis @ axis), rel_tol=1e-12)


def _nees_nis(case, options=None):
    from fusion.model.noise import ImuNoise

    noise = ImuNoise.from_config(bias_instability_tau_s=case.sim.params.bias_instability_tau_s)  # told: ×1
    res = run_offline(case.inputs, "full", case.geometry, noise, options=options)
    k = case.keep
    e = (res.dv_b_mps - case.dv_true)[k]
    nees = float(np.mean(np.einsum("ni,nij,nj->n", e, np.linalg.inv(res.cov_dv_b[k]), e)))
    nis = res.nis[k]
    return nees, float(np.mean(nis[np.isfinite(nis)])), case.rms(res.dv_b_mps)


def test_adaptive_scales_stay_honest_where_fixed_ones_do_not():
    """The GX3 noise twice the configured density (a world the filter is not told of): the report's
    fixed factors (α = ALPHA_TRUSTED = 2, R × R_SAFETY) leave the smoothed Δv NEES well above 3
    and the NIS above its χ²₂ mean of 2; the adaptive α, β (DESIGN.md §5) bring both back, at
    the same error (fusion.model.noise module docstring)."""
    from fusion.filters import EngineOptions, MonitorOptions
    from fusion.model.noise import ALPHA_TRUSTED, R_SAFETY

    case = make_case("dive", 240.0, 2, flex_rms_deg=0.3, flex_hz=2.0, gyro_white_radps_rthz=2 * 5.235988e-4,
                     accel_white_mps2_rthz=2 * 7.84532e-4)
    fixed = EngineOptions(monitor=MonitorOptions(adapt=False, alpha_start=ALPHA_TRUSTED, beta_start=R_SAFETY))
    nees_f, nis_f, err_f = _nees_nis(case, fixed)
    nees_a, nis_a, err_a = _nees_nis(case)
    assert nees_f > 4.0 and nis_f > 4.0
    assert 1.0 < nees_a < 4.0 and 1.7 < nis_a < 2.3
    assert err_a < 1.1 * err_f
