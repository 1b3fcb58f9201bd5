"""The rate-matching model (calib.fine_align_model): analytic Jacobians against finite differences."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.fine_align_data import gyro_run, phins_intervals
from calib.fine_align_model import RateMatchModel, exp_so3, flex_term, right_jacobian_so3
from tests.calib.test_fine_align_sim import deck_motion, random_truth, simulate

POLE = np.array([1.958, 0.408, 0.731])


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(11)
    truth = random_truth(rng)
    data = simulate(deck_motion(rng), truth, 120.0, rng)
    gyro = gyro_run(data.t_gx3, data.gyro)
    phins = phins_intervals(data.t_phins, data.q_b_to_w)
    keep = slice(40, -40)
    return gyro, phins, keep, truth


def _flex(phins, window_s=1.5):
    t_mid = 0.5 * (phins.t_start + phins.t_end)
    return flex_term(POLE, t_mid, phins.gravity_b, phins.omega_b, phins.run, window_s)


def _model(problem, estimate_time=True, time0=(0.02, 40.0), flex=False):
    gyro, phins, keep, truth = problem
    R = Rotation.from_quat(truth.q_b_to_mu, scalar_first=True).as_matrix()
    return RateMatchModel(gyro.integral, phins.t_start[keep], phins.t_end[keep], phins.omega_b[keep],
                          phins.alpha_b[keep], R, 160.0, np.array([2e-3, 3e-3, 2.5e-3]), time0, estimate_time,
                          _flex(phins)[keep] if flex else None)


def _finite_difference(fun, x, steps):
    cols = []
    for i, h in enumerate(steps):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((fun(x + e) - fun(x - e)) / (2 * h))
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("estimate_time, flex", [(True, False), (False, False), (True, True), (False, True)])
def test_analytic_jacobian_matches_finite_differences(problem, estimate_time, flex):
    model = _model(problem, estimate_time, flex=flex)
    full = np.array([0.3, -0.2, 0.1, 3e-3, -1e-3, 2e-4, 0.021, 47.0, -1.3e-3])  # φ far from 0
    steps = np.array([1e-6] * 3 + [1e-7] * 3 + [1e-5, 1e-2, 1e-6])
    x = full[model.free]
    J = model.jacobian(x)
    fd = _finite_difference(model.residuals, x, steps[model.free])
    np.testing.assert_allclose(J, fd, rtol=1e-6, atol=1e-6 * np.abs(J).max())


def test_pack_and_unpack(problem):
    fixed = _model(problem, estimate_time=False, time0=(0.03, 12.0))
    x = fixed.pack([1e-3, 2e-3, 3e-3])
    np.testing.assert_allclose(x, [0, 0, 0, 1e-3, 2e-3, 3e-3])
    np.testing.assert_allclose(fixed.unpack(x), [0, 0, 0, 1e-3, 2e-3, 3e-3, 0.03, 12.0, 0.0])
    flexed = _model(problem, flex=True)
    assert flexed.n_params == 9
    np.testing.assert_allclose(flexed.unpack(flexed.pack([0, 0, 0], (0.01, 5.0), -1e-3))[6:], [0.01, 5.0, -1e-3])


def test_exact_time_columns_are_derivatives_of_the_integrated_means(problem):
    """jacobian_exact_time: ∂/∂τ, ∂/∂ε of the exactly integrated GX3 means at time0."""
    model = _model(problem)
    x = np.array([0.0, 0.0, 0.0, 3e-3, -1e-3, 2e-4, 0.02, 40.0])
    J = model.jacobian_exact_time(x)

    def exact_residuals(time):
        other = _model(problem, time0=tuple(time))
        return other.residuals(np.concatenate([x[:6], time]))

    fd = _finite_difference(exact_residuals, np.array([0.02, 40.0]), [1e-7, 1e-4])
    np.testing.assert_allclose(J[:, 6:], fd, rtol=1e-4, atol=1e-4 * np.abs(J[:, 6:]).max())


def test_smoothed_time_columns_follow_the_exact_ones_on_average(problem):
    """Jacobian time columns from PHINS accelerations agree with the exact, noisy ones in regression.

    The 0.5 s local fit attenuates a 0.5 Hz motion by ≤ 6 %; the noise averages out.
    """
    model = _model(problem)
    x = np.array([0.0, 0.0, 0.0, 3e-3, -1e-3, 2e-4, 0.02, 40.0])
    smooth, exact = model.jacobian(x)[:, 6], model.jacobian_exact_time(x)[:, 6]
    assert 0.97 < smooth @ exact / (smooth @ smooth) < 1.1


@pytest.mark.parametrize("compliance", [0.0, -1.3e-3])
def test_residuals_vanish_at_the_truth_without_noise(compliance):
    """Noise-free data: at the true parameters only the trapezoid and coning remainders are left;
    a bending pole (5–15° swings at up to 0.5 Hz) adds the lag of the 1.5 s fits for α̇, a
    fifth of the flex effect the term removes."""
    rng = np.random.default_rng(12)
    truth = random_truth(rng)
    truth.clock_epoch = 160.0
    data = simulate(deck_motion(rng), truth, 120.0, rng, gyro_noise=False, attitude_noise=False, pole_b=POLE,
                    compliance=compliance)
    gyro, phins = gyro_run(data.t_gx3, data.gyro), phins_intervals(data.t_phins, data.q_b_to_w)
    R = Rotation.from_quat(truth.q_b_to_mu, scalar_first=True).as_matrix()
    keep = slice(40, -40)
    model = RateMatchModel(gyro.integral, phins.t_start[keep], phins.t_end[keep], phins.omega_b[keep],
                           phins.alpha_b[keep], R, 160.0, np.ones(3), (truth.tau, truth.skew_ppm),
                           flex_u=_flex(phins)[keep])
    rms = np.sqrt(np.mean(model.raw_residuals(model.pack(truth.bias, flex=compliance)) ** 2))
    assert np.sqrt(np.mean(model.gyro_means**2)) > 0.1  # against rates of this size
    if compliance:
        without = np.sqrt(np.mean(model.raw_residuals(model.pack(truth.bias)) ** 2))
        assert without > 5e-3 and rms < 0.2 * without
    else:
        assert rms < 1e-4  # rad/s


def test_so3_helpers():
    phi = np.array([0.4, -1.1, 0.7])
    np.testing.assert_allclose(exp_so3(phi), Rotation.from_rotvec(phi).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(exp_so3(1e-10 * phi), Rotation.from_rotvec(1e-10 * phi).as_matrix(), atol=1e-15)
    delta = 1e-6 * np.array([0.3, 0.2, -0.5])
    lhs = exp_so3(phi + delta)
    rhs = exp_so3(phi) @ exp_so3(right_jacobian_so3(phi) @ delta)
    np.testing.assert_allclose(lhs, rhs, atol=1e-11)
