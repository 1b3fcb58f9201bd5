"""A small truth generator for the fine-alignment tests, independent of polecal's estimators.

The attitude is analytic: roll, pitch and heading are sums of sinusoids (heading also has
smooth turns), ``R_bw = Rz(h) Ry(p) Rx(r)``, and the body rates follow exactly from the
Euler-angle kinematics, ``ω_b = [ṙ − ḣ sin p, ṗ cos r + ḣ sin r cos p, −ṗ sin r + ḣ cos r cos p]``
— no numerical integration, so hour-long data sets are cheap and exact. A second motion kind
turns the body about one fixed body axis, ``R_bw(t) = R_0 Exp(n θ(t))``, ``ω_b = n θ̇``.

Sensors (reference noise levels of calib/default_config.toml):

* GX3 at ``gx3_hz`` in GX3 time ``t_g = t_c − τ + (1 + ε)(t − t_c)`` with clock epoch ``t_c``
  (τ > 0: GX3 times lag PHINS times; ε > 0: the GX3 clock runs fast), measuring
  ``R_bμ (ω_b + R_bwᵀ ω_ie) + b_g + white noise`` (0.03 °/s/√Hz) at true time ``t``;
* PHINS at ``phins_hz`` in true time: roll, pitch, heading + 0.002° noise, quantised to
  0.001°; its body rates too (exact, for the direct-rate mode); with ``sway`` its NED
  velocity + 3 mm/s noise;
* optionally hand rotations of the GX3 about its own axis ``e`` (there and back,
  ``θ = A sin²(π (t − t0)/(t1 − t0))``), ``R_μb(t) = R_μb Exp(θ e)`` as on deck;
* optionally a quasi-static pole flex: the pole (pivot → GX3 along ``pole_b``, length L)
  tilts by ``δθ = c [d̂ × Δf + L α⊥ + L (ω·d̂)(d̂ × ω)]`` (specific-force change — gravity,
  and with ``sway`` the linear acceleration ``R_bwᵀ a`` of a vehicle swaying on a crane —,
  angular acceleration across the pole, centripetal), so the GX3 measures ``R_bμ Exp(−δθ)(ω_b + ω_f)`` with the
  flex rate ``ω_f`` from ``Exp(δθ(t+h)) Exp(δθ(t−h))ᵀ`` — every derivative by central
  differences of the analytic motion.

The tests in this module check the generator itself against closed forms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

GYRO_WHITE = np.radians(0.03)  # rad/s/√Hz
ATT_NOISE = np.radians(0.002)  # rad RMS
ATT_QUANTUM = np.radians(0.001)  # rad
VEL_NOISE = 0.003  # m/s RMS, PHINS velocity
EARTH_RATE = 7.292115e-5
GRAVITY = 9.80665
REPORT_BIAS = np.array([0.002988978228068, -0.001049076133330, 0.000014999841264])  # report 1.4.3
Q_COARSE = np.array([0.0, -1.0 / np.sqrt(2.0), 0.0, 1.0 / np.sqrt(2.0)])  # report eq. 1.1


def _sines(t, amps, freqs, phases):
    arg = 2 * np.pi * freqs[:, None] * t[None, :] + phases[:, None]
    w = 2 * np.pi * freqs[:, None]
    return ((amps[:, None] * np.sin(arg)).sum(0), (amps[:, None] * w * np.cos(arg)).sum(0))


def _turns(t, starts, durations, deltas):
    """Smooth heading steps (quintic smoothstep): value and derivative."""
    value, rate = np.zeros_like(t), np.zeros_like(t)
    for t0, T, d in zip(starts, durations, deltas, strict=True):
        x = np.clip((t - t0) / T, 0.0, 1.0)
        value += d * x**3 * (10 - 15 * x + 6 * x**2)
        rate += d * 30 * x**2 * (1 - x) ** 2 / T
    return value, rate


@dataclass
class EulerMotion:
    """Roll, pitch, heading (rad) as sinusoid sums (+ turns); arrays (3, n) per axis."""

    amps: np.ndarray
    freqs: np.ndarray
    phases: np.ndarray
    turns: tuple = ((), (), ())
    heading0: float = 0.3

    def __call__(self, t):
        (r, rd), (p, pd), (h, hd) = (_sines(t, self.amps[i], self.freqs[i], self.phases[i]) for i in range(3))
        tv, tr = _turns(t, *self.turns)
        h, hd = h + tv + self.heading0, hd + tr
        q = Rotation.from_euler("ZYX", np.stack([h, p, r], 1)).as_quat(scalar_first=True)
        w = np.stack([rd - hd * np.sin(p), pd * np.cos(r) + hd * np.sin(r) * np.cos(p),
                      -pd * np.sin(r) + hd * np.cos(r) * np.cos(p)], 1)
        return q, w, np.stack([r, p, h], 1)


@dataclass
class AxisMotion:
    """Rotation about one fixed body axis ``n``: ``R_bw = R_0 Exp(n θ(t))``."""

    axis: np.ndarray
    amps: np.ndarray
    freqs: np.ndarray
    phases: np.ndarray
    q0: np.ndarray

    def __call__(self, t):
        n = self.axis / np.linalg.norm(self.axis)
        theta, rate = _sines(t, self.amps, self.freqs, self.phases)
        rot = Rotation.from_quat(self.q0, scalar_first=True) * Rotation.from_rotvec(theta[:, None] * n)
        r = rot.as_euler("ZYX")[:, ::-1]
        return rot.as_quat(scalar_first=True), rate[:, None] * n, r


def deck_motion(rng) -> EulerMotion:
    """Vigorous rocking on deck: 5–15° at 0.1–0.5 Hz about every axis."""
    amps = np.radians(rng.uniform(5, 15, (3, 3)))
    return EulerMotion(amps, rng.uniform(0.1, 0.5, (3, 3)), rng.uniform(0, 2 * np.pi, (3, 3)))


def dive_motion(rng, duration) -> EulerMotion:
    """AUV survey: roll/pitch 1–3° at 5–30 s periods, small yaw wander, 180° turns every 5 min."""
    amps = np.radians(np.stack([rng.uniform(1, 3, 3), rng.uniform(1, 3, 3), rng.uniform(0.5, 1.5, 3)]))
    freqs = 1.0 / np.stack([rng.uniform(5, 15, 3), rng.uniform(8, 30, 3), rng.uniform(20, 60, 3)])
    starts = np.arange(150.0, duration, 300.0)
    turns = (starts, np.full(starts.size, 60.0), np.radians(180.0) * (-1.0) ** np.arange(starts.size))
    return EulerMotion(amps, freqs, rng.uniform(0, 2 * np.pi, (3, 3)), turns)


def yaw_only_motion(rng, duration) -> EulerMotion:
    """Lawn-mower legs: heading turns and wander only, roll = pitch = 0."""
    amps = np.zeros((3, 3))
    amps[2] = np.radians(rng.uniform(1, 3, 3))
    starts = np.arange(60.0, duration, 120.0)
    turns = (starts, np.full(starts.size, 40.0), np.radians(180.0) * (-1.0) ** np.arange(starts.size))
    return EulerMotion(amps, 1.0 / rng.uniform(20, 60, (3, 3)), rng.uniform(0, 2 * np.pi, (3, 3)), turns)


@dataclass
class Truth:
    q_b_to_mu: np.ndarray
    bias: np.ndarray
    tau: float  # at clock epoch t_c
    skew_ppm: float
    clock_epoch: float

    def tau_at(self, t_ref: float) -> float:
        """τ at another PHINS-time epoch: ``t_ref − t_g(t_ref)``."""
        return self.tau - self.skew_ppm * 1e-6 * (t_ref - self.clock_epoch)


@dataclass
class Dataset:
    t_gx3: np.ndarray
    gyro: np.ndarray
    t_phins: np.ndarray
    q_b_to_w: np.ndarray
    rates_b: np.ndarray
    truth: Truth
    vel_ned: np.ndarray | None = None


@dataclass
class Sway:
    """NED velocity of the PHINS centre as sinusoid sums (arrays (3, n) per axis): (v, a) of t."""

    amps: np.ndarray
    freqs: np.ndarray
    phases: np.ndarray

    def __call__(self, t):
        parts = [_sines(t, self.amps[i], self.freqs[i], self.phases[i]) for i in range(3)]
        v = np.stack([p[0] for p in parts], 1)
        w = 2 * np.pi * self.freqs
        a = np.stack([(self.amps[i][:, None] * w[i][:, None]
                       * np.cos(w[i][:, None] * t[None, :] + self.phases[i][:, None])).sum(0) for i in range(3)], 1)
        return v, a


def crane_sway(rng) -> Sway:
    """A vehicle hanging on a crane: 0.05–0.1 m/s sway at 0.05–0.3 Hz per NED axis."""
    return Sway(rng.uniform(0.05, 0.1, (3, 2)), rng.uniform(0.05, 0.3, (3, 2)), rng.uniform(0, 2 * np.pi, (3, 2)))


def random_truth(rng, max_mount_deg=3.0, bias=REPORT_BIAS, tau_range=(0.0, 0.05), skew_ppm=100.0,
                 q_nominal=Q_COARSE) -> Truth:
    axis = rng.normal(size=3)
    angle = np.radians(rng.uniform(0.0, max_mount_deg))
    off = Rotation.from_rotvec(angle * axis / np.linalg.norm(axis))
    q = (Rotation.from_quat(q_nominal, scalar_first=True) * off).as_quat(scalar_first=True)
    return Truth(q, np.asarray(bias, float), float(rng.uniform(*tau_range)),
                 float(rng.uniform(-skew_ppm, skew_ppm)), 0.0)


def flex_tilt(motion, t, pole_b, compliance, h=1e-4, sway=None):
    """Quasi-static pole tilt δθ(t) (N, 3) rad, b (module notes)."""
    q, w, _ = motion(t)
    alpha = (motion(t + h)[1] - motion(t - h)[1]) / (2 * h)
    accel = np.zeros((t.size, 3)) if sway is None else sway(t)[1]
    df = Rotation.from_quat(q, scalar_first=True).inv().apply(accel + [0.0, 0.0, -GRAVITY]) - [0.0, 0.0, -GRAVITY]
    length = np.linalg.norm(pole_b)
    d = np.asarray(pole_b) / length
    across = alpha - np.outer(alpha @ d, d)
    return compliance * (np.cross(d, df) + length * (across + (w @ d)[:, None] * np.cross(d, w)))


def simulate(motion, truth: Truth, duration: float, rng, *, start=100.0, gx3_hz=100.0, phins_hz=20.0,
             gyro_noise=True, attitude_noise=True, latitude_deg=None, pole_b=None, compliance=0.0,
             hand=(), sway=None) -> Dataset:
    """PHINS epochs over ``[start, start + duration]`` (true time) and GX3 samples 1 s beyond.

    ``hand`` : (t0, t1, axis, angle) hand rotations of the GX3; ``pole_b``, ``compliance``: the
    pole flex (module notes); ``sway`` (:class:`Sway`): linear motion of the vehicle, felt by
    the pole and given as the PHINS velocity; ``latitude_deg``: earth rate in the GX3 rates.
    """
    t_phins = start + np.arange(0.0, duration + 1e-9, 1.0 / phins_hz)
    q_true, w_phins, rph = motion(t_phins)
    if attitude_noise:
        rph = np.round((rph + rng.normal(0.0, ATT_NOISE, rph.shape)) / ATT_QUANTUM) * ATT_QUANTUM
        q_phins = Rotation.from_euler("ZYX", rph[:, ::-1]).as_quat(scalar_first=True)
    else:
        q_phins = q_true
    s, tc = truth.skew_ppm * 1e-6, truth.clock_epoch
    g0 = tc - truth.tau + (1 + s) * (start - 1.0 - tc)
    g1 = tc - truth.tau + (1 + s) * (start + duration + 1.0 - tc)
    t_gx3 = g0 + np.arange(0.0, g1 - g0, 1.0 / gx3_hz)
    t_true = tc + (t_gx3 - tc + truth.tau) / (1 + s)
    q_b, w_b, _ = motion(t_true)
    if latitude_deg is not None:
        lat = np.radians(latitude_deg)
        w_ie = EARTH_RATE * np.array([np.cos(lat), 0.0, -np.sin(lat)])
        w_b = w_b + Rotation.from_quat(q_b, scalar_first=True).inv().apply(w_ie)
    if compliance:
        h = 1e-3
        tilt = Rotation.from_rotvec(flex_tilt(motion, t_true, pole_b, compliance, sway=sway))
        step = Rotation.from_rotvec(flex_tilt(motion, t_true + h, pole_b, compliance, sway=sway)) * \
            Rotation.from_rotvec(flex_tilt(motion, t_true - h, pole_b, compliance, sway=sway)).inv()
        w_b = tilt.inv().apply(w_b + step.as_rotvec() / (2 * h))
    gyro = Rotation.from_quat(truth.q_b_to_mu, scalar_first=True).apply(w_b) + truth.bias
    for t0, t1, axis, angle in hand:  # R_μb(t) = R_μb H(t), H = Exp(θ e) there and back: ω_μ = Hᵀ R_bμ ω_b + θ̇ e
        x = np.clip((t_true - t0) / (t1 - t0), 0.0, 1.0)
        e = np.eye(3)[axis]
        theta, theta_dot = angle * np.sin(np.pi * x) ** 2, angle * np.pi * np.sin(2 * np.pi * x) / (t1 - t0)
        gyro = Rotation.from_rotvec(theta[:, None] * e).inv().apply(gyro - truth.bias) + truth.bias \
            + theta_dot[:, None] * e
    if gyro_noise:
        gyro = gyro + rng.normal(0.0, GYRO_WHITE * np.sqrt(gx3_hz), gyro.shape)
    vel = None if sway is None else sway(t_phins)[0] + (rng.normal(0.0, VEL_NOISE, (t_phins.size, 3))
                                                         if attitude_noise else 0.0)
    return Dataset(t_gx3, gyro, t_phins, q_phins, w_phins, truth, vel)


# ---- the generator checked against closed forms ------------------------------------------


def test_euler_rates_match_attitude_increments():
    """R_bw(t+h) = R_bw(t) Exp(ω_b h) to second order: the kinematics are right."""
    rng = np.random.default_rng(3)
    motion = deck_motion(rng)
    t = np.linspace(0, 30, 200)
    h = 1e-5
    q0, w0, _ = motion(t)
    q1, _, _ = motion(t + h)
    qm, wm, _ = motion(t + h / 2)
    rot = Rotation.from_quat(q0, scalar_first=True).inv() * Rotation.from_quat(q1, scalar_first=True)
    np.testing.assert_allclose(rot.as_rotvec() / h, wm, atol=1e-8)
    assert np.abs(w0).max() > 0.1


def test_axis_motion_rates():
    n = np.array([0.3, -0.5, 0.8])
    motion = AxisMotion(n, np.array([0.4]), np.array([0.2]), np.array([0.0]), np.array([1.0, 0, 0, 0]))
    q, w, _ = motion(np.array([0.0, 1.25]))
    np.testing.assert_allclose(w[0], 0.4 * 2 * np.pi * 0.2 * n / np.linalg.norm(n))
    rotvec = Rotation.from_quat(q[1], scalar_first=True).as_rotvec()
    np.testing.assert_allclose(rotvec, 0.4 * n / np.linalg.norm(n), atol=1e-12)


def test_clock_signs():
    """τ > 0 means GX3 times lag PHINS times; ε > 0 means more GX3 seconds per PHINS second."""
    rng = np.random.default_rng(1)
    truth = Truth(np.array([1.0, 0, 0, 0]), np.zeros(3), 0.04, 100.0, 0.0)
    data = simulate(deck_motion(rng), truth, 10.0, rng, start=0.0, gyro_noise=False, attitude_noise=False)
    t_true = (data.t_gx3 + truth.tau) / (1 + 1e-4)
    assert data.t_gx3[0] == pytest.approx(-1.0 - 0.04 - 1e-4, abs=1e-12)  # reads early at true −1 s
    np.testing.assert_allclose(np.diff(data.t_gx3).mean() / np.diff(t_true).mean(), 1 + 1e-4, rtol=1e-12)
    assert truth.tau_at(1000.0) == pytest.approx(0.04 - 0.1)


def test_flex_tilt_closed_form():
    """Held at roll φ (starboard down), a pole along x sags to starboard: δθ = c g (0, cos φ − 1, −sin φ)."""
    roll = np.radians(10.0)
    held = EulerMotion(np.array([[roll], [0.0], [0.0]]), np.array([[1e-9], [0.1], [0.1]]),
                       np.array([[np.pi / 2], [0.0], [0.0]]), heading0=0.0)  # roll = φ, rates ≈ 0
    c = -1e-3
    tilt = flex_tilt(held, np.array([0.0]), [2.0, 0.0, 0.0], c)[0]
    np.testing.assert_allclose(tilt, c * GRAVITY * np.array([0.0, np.cos(roll) - 1.0, -np.sin(roll)]), atol=1e-9)
    assert tilt[2] > 0.0  # +z turns the tip from x towards +y, the low side


def test_sway_acceleration_is_the_velocity_derivative():
    sway = crane_sway(np.random.default_rng(4))
    t, h = np.linspace(0.0, 60.0, 50), 1e-5
    np.testing.assert_allclose((sway(t + h)[0] - sway(t - h)[0]) / (2 * h), sway(t)[1], atol=1e-8)


def test_flex_tilt_under_lateral_acceleration():
    """Level, accelerating to starboard at a: a pole along x lags to port, δθ = c (0, 0, a) (here c < 0)."""
    still = EulerMotion(np.zeros((3, 1)), np.full((3, 1), 0.1), np.zeros((3, 1)), heading0=0.0)
    push = Sway(np.array([[0.0], [1.0], [0.0]]), np.array([[0.5 / np.pi], [0.5 / np.pi], [0.5 / np.pi]]),
                np.zeros((3, 1)))  # v_e = sin(t): a_e = 1 m/s² at t = 0
    tilt = flex_tilt(still, np.array([0.0]), [2.0, 0.0, 0.0], -1e-3, sway=push)[0]
    np.testing.assert_allclose(tilt, -1e-3 * np.array([0.0, 0.0, 1.0]), atol=1e-12)


def test_phins_quantised():
    rng = np.random.default_rng(2)
    data = simulate(deck_motion(rng), random_truth(rng), 5.0, rng)
    rph = Rotation.from_quat(data.q_b_to_w, scalar_first=True).as_euler("ZYX")
    steps = np.degrees(rph) / 0.001
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
