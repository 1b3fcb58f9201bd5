"""Ocean current from the ADV and the fused head motion, against the simulator's current field."""

import numpy as np
import pytest

from fusion.errors import FusionError
from fusion.filters import run_offline
from fusion.product.current import bin_average, current_ned
from fusion.sim.world import World
from tests.fusion.filters.test_fusion_cases import make_case


@pytest.fixture(scope="module")
def run():
    # A tilted probe mount, so that the rotation R_adv→w is exercised.
    q = (np.cos(0.2), 0.0, np.sin(0.2), 0.0)
    case = make_case("dive", 300.0, 3, flex_rms_deg=0.3, flex_hz=3.0, q_b_to_adv=q)
    res = run_offline(case.inputs, "full", case.geometry, case.noise)
    cur = current_ned(res, case.inputs.q_b_to_w, case.sim.adv, case.geometry.q_b_to_adv,
                      adv_noise_mps=case.sim.params.adv_noise_mps)
    return case, cur


def test_current_per_sample_and_its_uncertainty(run):
    case, cur = run
    truth = World(case.sim.params).current(cur.t_s)
    keep = cur.t_s > case.inputs.t_s[0] + 60
    z = (cur.current_ned_mps - truth)[keep] / cur.sigma_current_ned_mps[keep]
    assert np.sqrt(np.mean(z**2)) == pytest.approx(1.0, abs=0.1)


def test_one_second_and_one_minute_averages_cover_the_truth(run):
    case, cur = run
    world = World(case.sim.params)
    for avg in (cur.avg_1s, cur.avg_1min):
        bins = np.floor(cur.t_s / avg.width_s)
        truth = np.array([world.current(cur.t_s[bins == b]).mean(axis=0) for b in np.floor(avg.t_s / avg.width_s)])
        inner = slice(1, -1)  # the first and last bins are partial
        z = (avg.mean_mps - truth)[inner] / avg.sigma_mps[inner]
        assert np.all(np.abs(z) < 4.0)
        assert np.sqrt(np.mean(z**2)) < 1.2
    assert np.all(cur.avg_1min.count[1:-1] == 60 * 16)
    # Averaging helps: the 1-min uncertainty is a few times smaller than the 1-s one.
    assert cur.avg_1min.sigma_mps.mean() < 0.3 * cur.avg_1s.sigma_mps.mean()


def test_bin_average_closed_form():
    t = np.arange(0.0, 4.0, 0.25)  # 4 bins of 1 s, 4 samples each
    v = np.stack([t, 2 * t, np.ones_like(t)], axis=1)
    avg = bin_average(t, v, np.full((16, 3), 0.02), 0.01, 1.0, head_correlation_s=2.0)
    np.testing.assert_allclose(avg.t_s, [0.5, 1.5, 2.5, 3.5])
    np.testing.assert_allclose(avg.mean_mps[:, 0], [0.375, 1.375, 2.375, 3.375])
    np.testing.assert_allclose(avg.std_mps[:, 0], np.std([0, 0.25, 0.5, 0.75], ddof=1))
    np.testing.assert_allclose(avg.sigma_mps, np.sqrt(0.01**2 / 4 + 0.02**2))
    with pytest.raises(FusionError, match="width"):
        bin_average(t, v, v, 0.01, 0.0)


def test_current_refuses_disjoint_times(run):
    case, _ = run
    res = run_offline(case.inputs.slice(0, 1000), "full", case.geometry, case.noise, smooth=False)
    late = type(case.sim.adv)(t_s=case.sim.adv.t_s + 1e4, vel_xyz_mps=case.sim.adv.vel_xyz_mps,
                              correlation_pct=case.sim.adv.correlation_pct, pressure_dbar=case.sim.adv.pressure_dbar)
    with pytest.raises(FusionError, match="no ADV sample"):
        current_ned(res, case.inputs.q_b_to_w[:1000], late, case.geometry.q_b_to_adv)
