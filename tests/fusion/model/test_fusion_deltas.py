"""Motion deltas (report eq. 2.1–2.10 completed, DESIGN.md §5.5–5.7) against the simulator's kinematics.

The simulator (fusion.sim) builds its GX3 outputs from its own pole kinematics; these tests feed
its *noise-free* GX3 samples to the deltas and compare with the true Δv_b, evaluated exactly at
the sample times (fusion.sim.world.World), and with finite differences of it.
"""

import math

import numpy as np
import pytest

from calib import frames
from fusion.model import deltas
from fusion.model.inputs import Geometry
from fusion.rowwise import (
    cross_matrix_t,
    diag_congruence,
    quat_matrix,
    rotate_by,
    rotvec_matrix,
    tilt_from_displacement,
)
from fusion.sim import simulate
from fusion.sim.world import World

DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def run():
    """Strong flex about an off-origin pivot, earth rate on: every term of the model matters."""
    sim = simulate("dive", 40.0, seed=9, flex_random_rms_rad=0.5 * DEG, flex_freq_hz=4.0, pivot_m=(0.3, 0.1, 0.2),
                   latitude_deg=41.5)
    p = sim.params
    world = World(p)
    t = sim.gx3.t_s[200:2200]
    truth = world.truth(t)
    geo = Geometry(lever_arm_m=p.lever_arm_m, pivot_m=p.pivot_m, adv_lever_arm_m=p.adv_lever_arm_m,
                   q_b_to_mu=p.q_b_to_mu_true, latitude_deg=p.latitude_deg)
    gx3 = world.gx3(t)
    return sim, world, t, truth, geo, gx3


def _dv(truth, lever):
    return deltas.truth_delta_v(truth["q_b_to_w"], truth["vel_ned_mps"], truth["v_mu_ned_mps"],
                                truth["omega_b_radps"], np.asarray(lever))


def test_gyro_delta_with_the_flex_tilt_is_exact(run):
    sim, _, _, truth, geo, gx3 = run
    R_bw = quat_matrix(truth["q_b_to_w"])
    got = deltas.gyro_delta_v(gx3["gyro"], truth["omega_b_radps"], geo, gyro_bias=np.zeros(3), R_bw=R_bw,
                              tilt=truth["flex_tilt_rad"])
    np.testing.assert_allclose(got, _dv(truth, sim.params.lever_arm_m), atol=1e-9, rtol=0)


def test_rigid_gyro_delta_is_the_report_cross_product_and_only_second_order_off(run):
    sim, _, _, truth, geo, gx3 = run
    R_bw = quat_matrix(truth["q_b_to_w"])
    rigid = deltas.gyro_delta_v(gx3["gyro"], truth["omega_b_radps"], geo, gyro_bias=np.zeros(3), R_bw=R_bw)
    # Report eq. 2.1–2.3 with r = l − p, by hand: (R_μb ω̃ − ω_b − ω_ie,b) × r.
    w_ie = R_bw.transpose(0, 2, 1) @ geo.earth_rate_ned_radps
    manual = np.cross(gx3["gyro"] @ geo.R_mu_b.T - truth["omega_b_radps"] - w_ie, geo.pole_m)
    np.testing.assert_allclose(rigid, manual, atol=1e-12)
    dv = _dv(truth, sim.params.lever_arm_m)
    # Off by second-order flex terms only: ≪ the delta itself (0.5° at 4 Hz).
    assert np.sqrt(np.mean((rigid - dv) ** 2)) < 0.02 * np.sqrt(np.mean(dv**2))


def test_earth_rate_is_removed_only_with_a_latitude(run):
    sim, _, _, truth, geo, gx3 = run
    R_bw = quat_matrix(truth["q_b_to_w"])
    kw = {"gyro_bias": np.zeros(3), "R_bw": R_bw, "tilt": truth["flex_tilt_rad"]}
    without = deltas.gyro_delta_v(gx3["gyro"], truth["omega_b_radps"], geo.replace(latitude_deg=None), **kw)
    diff = without - _dv(truth, sim.params.lever_arm_m)
    # Unmodelled, the earth rate leaks in as |Ω_ie × r| ≈ 7e-5 rad/s · 2 m.
    assert 5e-5 < np.max(np.linalg.norm(diff, axis=1)) < 7.3e-5 * np.linalg.norm(geo.pole_m) * 1.01
    with pytest.raises(ValueError, match="R_bw"):
        deltas.gyro_delta_v(gx3["gyro"], truth["omega_b_radps"], geo)


def test_accelerometer_delta_rate_equals_the_derivative_of_the_true_delta(run):
    sim, world, t, truth, geo, gx3 = run
    h = 1e-4
    lever = sim.params.lever_arm_m
    fd = (_dv(world.truth(t + h), lever) - _dv(world.truth(t - h), lever)) / (2.0 * h)
    rate = deltas.accel_delta_v_rate(gx3["accel"], truth["f_b_mps2"], truth["omega_b_radps"], truth["alpha_b_radps2"],
                                     geo, accel_bias=np.zeros(3), tilt=truth["flex_tilt_rad"],
                                     dv_b=_dv(truth, lever))
    # Central-difference error h²/6 |d³Δv/dt³| ≲ 1e-4 m/s² here, against a rate of ~10 m/s².
    np.testing.assert_allclose(rate, fd, atol=2e-4, rtol=0)
    # Without the flex tilt the gravity through the tilt is missing: g·δθ, here ~0.1 m/s².
    flat = deltas.accel_delta_v_rate(gx3["accel"], truth["f_b_mps2"], truth["omega_b_radps"], truth["alpha_b_radps2"],
                                     geo, accel_bias=np.zeros(3), dv_b=_dv(truth, lever))
    assert np.sqrt(np.mean((flat - fd) ** 2)) > 0.03


def test_accelerometer_delta_integrates_to_the_truth_from_its_start(run):
    from fusion.model.inputs import FusionInputs

    sim, _, t, truth, geo, gx3 = run
    inputs = FusionInputs(t_s=t, omega_mu_radps=gx3["gyro"], f_mu_mps2=gx3["accel"], q_b_to_w=truth["q_b_to_w"],
                          omega_b_radps=truth["omega_b_radps"], alpha_b_radps2=truth["alpha_b_radps2"],
                          f_b_mps2=truth["f_b_mps2"], vel_ned_mps=truth["vel_ned_mps"])
    dv = _dv(truth, sim.params.lever_arm_m)
    got = deltas.accel_delta_v(inputs, geo, accel_bias=np.zeros(3), tilt=truth["flex_tilt_rad"], dv0_b=dv[0])
    # Trapezoidal integration of a 4 Hz flex at 100 Hz drifts by (ωh)²/12 of the swing per cycle
    # plus the unresolved motion: stays within a few cm/s over 20 s of a 0.5 m/s swing.
    assert np.max(np.abs(got - dv)) < 0.05
    assert np.sqrt(np.mean((got - dv) ** 2)) < 0.03 * np.sqrt(np.mean(dv**2))


def test_world_velocity_eq_2_4_and_the_adv_head_delta(run):
    sim, _, _, truth, geo, _ = run
    p = sim.params
    R_bw = quat_matrix(truth["q_b_to_w"])
    dv = _dv(truth, p.lever_arm_m)
    v_mu = deltas.mu_world_velocity(R_bw, truth["vel_ned_mps"], truth["omega_b_radps"], dv, np.array(p.lever_arm_m))
    np.testing.assert_allclose(v_mu, truth["v_mu_ned_mps"], atol=1e-12)
    tilt = truth["flex_tilt_rad"]
    s = rotate_by(tilt, geo.pole_m)[0] - geo.pole_m
    head, M = deltas.head_delta_v(dv, truth["omega_b_radps"], geo.pole_m, geo.adv_pole_m, s, tilt)
    np.testing.assert_allclose(head, _dv({**truth, "v_mu_ned_mps": truth["v_adv_ned_mps"]}, p.adv_lever_arm_m),
                               atol=1e-7)
    # M is the first-order Jacobian (the torsion-free twist term, O(δθ), left out): perturb Δv.
    delta = np.array([1e-4, -2e-4, 1.5e-4])
    moved, _ = deltas.head_delta_v(dv + delta, truth["omega_b_radps"], geo.pole_m, geo.adv_pole_m, s, tilt)
    change = moved - head
    assert np.max(np.linalg.norm(change - M @ delta, axis=1) / np.linalg.norm(change, axis=1)) < 0.01


def test_rowwise_helpers_match_scipy():
    rng = np.random.default_rng(2)
    q = frames.canonical(rng.normal(size=(50, 4)))
    np.testing.assert_allclose(quat_matrix(q), frames.quat_to_matrix(q), atol=1e-14)
    v = rng.normal(size=(50, 3)) * np.repeat([1e-7, 0.01, 0.3, 2.0, 3.1], 10)[:, None]
    np.testing.assert_allclose(rotvec_matrix(v), frames.quat_to_matrix(frames.exp_map(v)), atol=1e-14)
    x = rng.normal(size=(50, 3))
    np.testing.assert_allclose(rotate_by(v, x)[0], frames.rotate(frames.exp_map(v), x), atol=1e-13)
    a = rng.normal(size=3)
    np.testing.assert_allclose(x @ cross_matrix_t(a), np.cross(x, a), atol=1e-14)
    pole = np.array([1.9, 0.4, 0.7])
    s = rng.normal(size=(50, 3)) * 0.01
    tilt = tilt_from_displacement(s, pole)
    e = rotate_by(tilt, pole)[0]
    np.testing.assert_allclose(np.cross(e, pole + s), 0.0, atol=1e-15)  # along pole + s …
    assert np.allclose(tilt @ pole, 0.0, atol=1e-15)                     # … without torsion
    M = rng.normal(size=(50, 3, 3))
    P = M @ np.transpose(M, (0, 2, 1))  # covariances, one per row
    R = quat_matrix(q)
    explicit = np.array([np.diag(r @ p @ r.T) for r, p in zip(R, P, strict=True)])
    np.testing.assert_allclose(diag_congruence(R, P), explicit, atol=1e-13)


def test_rowwise_slerp_and_product_match_scipy():
    """Knots at uneven times, steps from 1e-9 rad to nearly π, quaternions of either sign, the
    interpolation times at the knots themselves and between them: what scipy's Slerp gives."""
    from scipy.spatial.transform import Rotation, Slerp

    from fusion.rowwise import quat_product, rotvec_quat, slerp

    rng = np.random.default_rng(9)
    m = 400
    t_knots = np.cumsum(rng.uniform(0.01, 0.2, m))
    steps = rng.normal(size=(m, 3))
    steps *= (np.repeat([1e-9, 1e-4, 0.1, 1.0, 3.1], m // 5) / np.linalg.norm(steps, axis=1))[:, None]
    r = Rotation.from_rotvec(steps[0]) * Rotation.identity()
    knots = [r]
    for v in steps[1:]:
        r = r * Rotation.from_rotvec(v)
        knots.append(r)
    q = np.array([k.as_quat(scalar_first=True) for k in knots]) * rng.choice([-1.0, 1.0], (m, 1))
    t = np.concatenate([t_knots, rng.uniform(t_knots[0], t_knots[-1], 3000)])
    expected = Slerp(t_knots, Rotation.from_quat(q, scalar_first=True))(t).as_quat(scalar_first=True)
    got = slerp(t_knots, q, t)
    np.testing.assert_allclose(frames.canonical(got), frames.canonical(expected), atol=1e-12)
    a, b = frames.canonical(rng.normal(size=(50, 4))), frames.canonical(rng.normal(size=(50, 4)))
    product = (Rotation.from_quat(a, scalar_first=True) * Rotation.from_quat(b, scalar_first=True))
    expected = frames.canonical(product.as_quat(scalar_first=True))
    np.testing.assert_allclose(frames.canonical(quat_product(a, b)), expected, atol=1e-14)
    v = rng.normal(size=(50, 3)) * np.repeat([1e-9, 1e-5, 0.01, 1.0, 3.1], 10)[:, None]
    np.testing.assert_allclose(frames.canonical(rotvec_quat(v)), frames.exp_map(v), atol=1e-15)
