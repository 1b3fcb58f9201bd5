"""Rates from attitude and rate integrals (calib.rates) against closed forms and analytic truth."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from calib import frames, rates
from calib.errors import CalibrationError
from tests.calib.test_fine_align_sim import EulerMotion, deck_motion

OMEGA_E = 7.292115e-5


def _interval_means(motion, t, points=201):
    """Exact interval means of the analytic body rate (Simpson-grade quadrature)."""
    sub = np.linspace(0.0, 1.0, points)
    tt = t[:-1, None] + sub[None, :] * np.diff(t)[:, None]
    _, w, _ = motion(tt.ravel())
    return np.trapezoid(w.reshape(t.size - 1, points, 3), sub, axis=1)


def test_constant_rate_recovered_exactly_by_log_map():
    """A constant body rate of 1 rad/s: Log(ΔR)/Δt is exact, eq. 1.5 is off at first order."""
    omega = np.array([0.6, -0.5, 0.62])
    t = np.arange(0.0, 2.0, 0.05)
    q = frames.compose(frames.quat_from_rph(0.1, 0.2, 0.3), frames.exp_map(t[:, None] * omega))
    t_mid, w = rates.rates_from_attitude(t, q)
    np.testing.assert_allclose(t_mid, t[:-1] + 0.025)
    np.testing.assert_allclose(w, np.broadcast_to(omega, w.shape), atol=1e-12)
    _, w1 = rates.rates_from_attitude_first_order(t, q)
    assert np.abs(w1 - omega).max() > 1e-4  # sin θ / θ and symmetric terms of ΔR − I


def test_signs_follow_body_axes():
    """Roll increasing (starboard down) → +ω_x; heading increasing when level → +ω_z (FSD)."""
    t = np.linspace(0.0, 1.0, 21)
    _, w = rates.rates_from_attitude(t, frames.quat_from_rph(0.2 * t, 0.0, 0.0))
    np.testing.assert_allclose(w, [[0.2, 0.0, 0.0]] * 20, atol=1e-12)
    _, w = rates.rates_from_attitude(t, frames.quat_from_rph(0.0, 0.0, -0.3 * t))
    np.testing.assert_allclose(w, [[0.0, 0.0, -0.3]] * 20, atol=1e-12)
    _, w = rates.rates_from_attitude_first_order(t, frames.quat_from_rph(0.0, 0.1 * t, 0.0))
    np.testing.assert_allclose(w, [[0.0, 0.1, 0.0]] * 20, atol=1e-5)


def test_midpoint_log_map_beats_report_eq_1_5():
    """Against the true interval mean of a vigorous motion (up to ~1 rad/s), 20 Hz attitude."""
    motion = deck_motion(np.random.default_rng(5))
    t = np.arange(0.0, 60.0, 0.05)
    q, _, _ = motion(t)
    truth = _interval_means(motion, t)
    _, w_log = rates.rates_from_attitude(t, q)
    _, w_first = rates.rates_from_attitude_first_order(t, q)
    err_log = np.sqrt(np.mean((w_log - truth) ** 2))
    err_first = np.sqrt(np.mean((w_first - truth) ** 2))
    assert err_log < err_first / 50.0
    assert err_log < 1e-4  # rad/s
    # eq. 1.5's stamp is half an interval late: its error is mostly lag, ω̇·Δt/2
    _, w_true_end, _ = motion(t[1:])
    _, w_true_mid, _ = motion(t[:-1] + 0.025)
    assert np.sqrt(np.mean((w_first - w_true_end) ** 2)) > 10 * np.sqrt(np.mean((w_log - w_true_mid) ** 2))


def test_coning_term_makes_interval_means():
    """Rates whose axis moves: Log(ΔR)/Δt differs from ∫ω dt/Δt by (ω×α)Δt²/12; the correction removes it."""
    amps = np.radians([[30.0], [30.0], [0.0]])
    motion = EulerMotion(amps, np.array([[0.5], [0.5], [0.1]]), np.array([[0.0], [np.pi / 2], [0.0]]))
    t = np.arange(0.0, 20.0, 0.05)
    q, _, _ = motion(t)
    truth = _interval_means(motion, t)
    _, raw = rates.rates_from_attitude(t, q, interval_mean=False)
    _, mean = rates.rates_from_attitude(t, q, interval_mean=True)
    err_raw = np.abs(raw - truth)[5:-5].max()
    err_mean = np.abs(mean - truth)[5:-5].max()
    assert err_raw > 1e-3
    assert err_mean < err_raw / 20.0


def test_either_quaternion_sign():
    """q ≡ −q (report 1.4.3): flipping the sign of any attitude sample changes nothing."""
    motion = deck_motion(np.random.default_rng(8))
    t = np.arange(0.0, 10.0, 0.05)
    q, _, _ = motion(t)
    flips = np.where(np.random.default_rng(9).random(t.size) < 0.5, -1.0, 1.0)[:, None]
    np.testing.assert_allclose(rates.rates_from_attitude(t, q * flips)[1], rates.rates_from_attitude(t, q)[1],
                               atol=1e-12)


def test_increments_and_midpoints_match_scipy():
    rng = np.random.default_rng(4)
    q = Rotation.random(50, random_state=rng).as_quat(scalar_first=True)
    q[1:] = frames.compose(q[:-1], frames.exp_map(rng.normal(0, 0.3, (49, 3))))
    expected = frames.log_map(frames.compose(frames.conjugate(q[:-1]), q[1:]))
    np.testing.assert_allclose(rates.attitude_increments(q), expected, atol=1e-12)
    rot = Rotation.from_quat(q, scalar_first=True)
    mids = [Slerp([0, 1], rot[k:k + 2])([0.5]).as_quat(scalar_first=True)[0] for k in range(49)]
    assert np.all(frames.angle_between(rates.mid_attitudes(q), np.array(mids)) < 1e-9)


def test_interval_integral_exact_for_linear_rates():
    """Trapezoid with linear interpolation at the edges is exact for rates linear in time."""
    t = np.sort(np.random.default_rng(1).uniform(0.0, 10.0, 400))
    a, b = np.array([0.1, -0.2, 0.3]), np.array([0.01, 0.02, -0.05])
    omega = a + t[:, None] * b
    edges = np.linspace(0.5, 9.5, 37)
    mean = rates.integrate_rates_over_intervals(t, omega, edges)
    np.testing.assert_allclose(mean, a + 0.5 * (edges[:-1] + edges[1:])[:, None] * b, atol=1e-13)


def test_interval_integral_of_sinusoid():
    """Error of the 100 Hz trapezoid against the exact mean of sin: below h²ω²/12 of the amplitude."""
    f = 0.8
    t = np.arange(0.0, 20.0, 0.01)
    omega = np.sin(2 * np.pi * f * t)[:, None] * np.ones(3)
    edges = np.arange(1.013, 19.0, 0.05)
    exact = -(np.cos(2 * np.pi * f * edges[1:]) - np.cos(2 * np.pi * f * edges[:-1])) / (2 * np.pi * f * 0.05)
    mean = rates.integrate_rates_over_intervals(t, omega, edges)
    assert np.abs(mean[:, 0] - exact).max() < (0.01 * 2 * np.pi * f) ** 2 / 12 * 1.1


def test_shift_derivative_of_interval_mean():
    """∂/∂s of the mean over [a+s, b+s] is (ω(b) − ω(a))/(b − a) for the piecewise-linear rate."""
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.008, 0.012, 3000))
    integral = rates.RateIntegral(t, rng.normal(size=(3000, 3)))
    a = np.sort(rng.uniform(t[10], t[-100], 200))
    b = a + 0.05
    h = 1e-7
    fd = (integral.mean(a + h, b + h) - integral.mean(a - h, b - h)) / (2 * h)
    analytic = (integral.rate(b) - integral.rate(a)) / 0.05
    np.testing.assert_allclose(fd, analytic, atol=1e-5)


def test_rate_integral_with_unix_epoch_times():
    """Times near 1.4e9 s (the report's segment start) lose no precision."""
    t = 1405990800.108002 + np.arange(0.0, 100.0, 0.01)
    integral = rates.RateIntegral(t, np.tile([1.0, 2.0, 3.0], (t.size, 1)))
    np.testing.assert_allclose(integral.mean(t[5:-5:7], t[5:-5:7] + 0.05), [[1.0, 2.0, 3.0]] * len(t[5:-5:7]),
                               rtol=1e-9)


def test_smoothed_derivative():
    t = np.arange(0.0, 30.0, 0.05)
    w = np.stack([0.1 * t**2, np.sin(0.5 * t), -0.2 * t], axis=1)
    d = rates.smoothed_rate_derivative(t, w, 0.5)
    np.testing.assert_allclose(d[:, 0], 0.2 * t, atol=1e-9)
    np.testing.assert_allclose(d[:, 2], -0.2, atol=1e-12)
    np.testing.assert_allclose(d[20:-20, 1], 0.5 * np.cos(0.5 * t[20:-20]), atol=1e-3)


def test_earth_rate_in_body_frame():
    """ω_ie,NED = Ω[cos φ, 0, −sin φ]; facing east, north is body −y (FSD)."""
    lat = np.radians(47.9)
    level_north = frames.quat_from_rph(0.0, 0.0, 0.0)
    facing_east = frames.quat_from_rph(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(rates.earth_rate_body(level_north, lat)[0],
                               OMEGA_E * np.array([np.cos(lat), 0.0, -np.sin(lat)]), atol=1e-18)
    np.testing.assert_allclose(rates.earth_rate_body(facing_east, lat)[0],
                               OMEGA_E * np.array([0.0, -np.cos(lat), -np.sin(lat)]), atol=1e-18)


def test_interval_means_from_point_rates():
    t0, t1, m = rates.interval_means_from_rates([0.0, 1.0, 3.0], [[0, 0, 0], [2, 4, 6], [0, 0, 0]])
    np.testing.assert_allclose(t0, [0.0, 1.0])
    np.testing.assert_allclose(t1, [1.0, 3.0])
    np.testing.assert_allclose(m, [[1, 2, 3], [1, 2, 3]])


@pytest.mark.parametrize(
    "t, q, fragments",
    [
        ([0.0, 0.1, 0.1], [[1, 0, 0, 0]] * 3, ["increase strictly", "0.1"]),
        ([0.0, np.nan, 0.2], [[1, 0, 0, 0]] * 3, ["not finite", "[1]"]),
        ([0.0, 0.1, 0.2], [[1, 0, 0, 0]] * 2, ["shape (3, 4)"]),
        ([0.0, 0.1, 0.2], [[1, 0, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0]], ["q_b_to_w[1]", "unit quaternion"]),
        ([0.0], [[1, 0, 0, 0]], ["at least 2"]),
    ],
)
def test_bad_attitude_input_names_the_problem(t, q, fragments):
    with pytest.raises(CalibrationError) as info:
        rates.rates_from_attitude(t, q)
    for fragment in fragments:
        assert fragment in str(info.value)


def test_edges_outside_samples_refused():
    with pytest.raises(CalibrationError, match="outside the gyro samples"):
        rates.integrate_rates_over_intervals([0.0, 1.0, 2.0], np.zeros((3, 3)), [0.5, 2.5])
