"""Geometry, fusion inputs and the GX3/PHINS alignment helper."""

import dataclasses

import numpy as np
import pytest

from fusion.errors import FusionError
from fusion.model.inputs import FusionInputs, Geometry, align_inputs
from fusion.sim import simulate
from fusion.sim.world import World, chunked


@pytest.fixture(scope="module")
def sim():
    return simulate("dive", 60.0, seed=2)


def test_time_map_is_applied_before_interpolating(sim):
    """Shift the GX3 clock by 0.2 s and give align_inputs the inverse map: the interpolated PHINS
    quantities must be those at the true times."""
    shifted = dataclasses.replace(sim.gx3, t_s=sim.gx3.t_s - 0.2)
    inp = align_inputs(shifted, sim.phins, time_map=lambda t: t + 0.2)
    truth = chunked(World(sim.params).truth, inp.t_s)
    np.testing.assert_allclose(inp.omega_b_radps, truth["omega_b_radps"], atol=2e-5)
    # The mapped times are the true ones (those within the PHINS span).
    idx = np.searchsorted(sim.gx3.t_s, inp.t_s - 1e-9)
    np.testing.assert_allclose(inp.t_s, sim.gx3.t_s[idx], atol=1e-9)
    unmapped = align_inputs(shifted, sim.phins)
    assert np.max(np.abs(unmapped.omega_b_radps - chunked(World(sim.params).truth, unmapped.t_s + 0.2)
                         ["omega_b_radps"][:len(unmapped)])) > 1e-4


def test_phins_gaps_drop_the_gx3_samples_inside_them(sim):
    ph = sim.phins
    keep = (ph.t_s < 20.0) | (ph.t_s > 23.0)
    gappy = type(ph)(**{f.name: getattr(ph, f.name)[keep] for f in dataclasses.fields(ph)})
    inp = align_inputs(sim.gx3, gappy, max_gap_s=1.0)
    assert not np.any((inp.t_s > 20.0) & (inp.t_s < 23.0))
    assert np.all((inp.t_s >= ph.t_s[0]) & (inp.t_s <= ph.t_s[-1]))


def test_alpha_smoothing_keeps_the_slow_motion(sim):
    inp = align_inputs(sim.gx3, sim.phins, alpha_smoothing_s=0.2)
    truth = chunked(World(sim.params).truth, inp.t_s)
    assert np.sqrt(np.mean((inp.alpha_b_radps2 - truth["alpha_b_radps2"]) ** 2)) < 2e-3


def test_geometry_from_config_and_validation():
    geo = Geometry.from_config(gyro_bias_radps=[1e-3, 0.0, 0.0])
    np.testing.assert_allclose(geo.lever_arm_m, [1.958, 0.408, 0.731])
    np.testing.assert_allclose(geo.pole_m, geo.lever_arm_m - geo.pivot_m)
    np.testing.assert_allclose(geo.R_mu_b @ geo.R_mu_b.T, np.eye(3), atol=1e-12)
    assert geo.earth_rate_ned_radps is None
    assert geo.replace(latitude_deg=90.0).earth_rate_ned_radps[2] == pytest.approx(-7.292115e-5)
    with pytest.raises(FusionError, match="q_b_to_mu .* not a unit quaternion"):
        geo.replace(q_b_to_mu=[1.0, 1.0, 0.0, 0.0])
    with pytest.raises(FusionError, match="pole needs a length"):
        geo.replace(pivot_m=geo.lever_arm_m)
    with pytest.raises(FusionError, match="unknown geometry field 'mount'"):
        Geometry.from_config(mount=[1, 0, 0, 0])
    with pytest.raises(FusionError, match="latitude_deg"):
        geo.replace(latitude_deg=95.0)


def test_fusion_inputs_validation_names_the_field(sim):
    inp = align_inputs(sim.gx3, sim.phins)
    with pytest.raises(FusionError, match=r"q_b_to_w must have shape \(N, 4\)"):
        dataclasses.replace(inp, q_b_to_w=inp.q_b_to_w[:, :3])
    with pytest.raises(FusionError, match="vel_ned_mps has 10 rows"):
        dataclasses.replace(inp, vel_ned_mps=inp.vel_ned_mps[:10])
    parts = list(inp.chunks(1000))
    assert sum(len(p) for p in parts) == len(inp)
    np.testing.assert_array_equal(FusionInputs.concatenate(parts).f_mu_mps2, inp.f_mu_mps2)
    with pytest.raises(FusionError, match="overlap"):
        align_inputs(dataclasses.replace(sim.gx3, t_s=sim.gx3.t_s + 1e3), sim.phins)
