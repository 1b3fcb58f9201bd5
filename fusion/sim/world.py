"""The simulated world: one consistent trajectory of the vehicle, the pole and its sensors.

Built once from resolved parameters; then any quantity can be evaluated *exactly* at any
times within ``[0, duration_s]`` — the GX3 samples at its own drifting times, the PHINS
epochs, the ADV samples and the stored truth all come from the same functions:

* vehicle: :mod:`fusion.sim.trajectory` (analytic attitude, rates, velocity, acceleration);
* pole flex: :mod:`fusion.sim.flex` on a grid of ``internal_rate_hz`` (exact discretisation;
  random forcing drawn on that grid, vehicle-motion forcing computed at 25 Hz — it is smooth —
  and linearly interpolated onto it); optionally another forcing spectrum, a second bending
  mode and torsion about the pole axis (``flex_spectrum``, ``flex_mode2_*``, ``flex_torsion_*``);
* Microstrain (DESIGN.md §5.5): ``R_μb(t) = Exp(δθ) R_μb,true H(t)`` (``H`` the deck hand
  rotation, identity otherwise), position ``p + Exp(δθ)(l − p)`` in b;
* GX3 truth: ``ω_μ = R_bμ(t)(ω_b + ω_f) + ω_hand + R_wμ ω_ie`` (earth rate
  ``ω_ie = Ω[cos φ, 0, −sin φ]`` NED when ``latitude_deg`` is set), specific force
  ``f_μ = R_bμ(t) R_wb (a_μ − g)`` with the full rigid-body acceleration of the tip
  (:mod:`fusion.sim.kinematics`), g = 9.80665 m/s² down; flat, non-rotating NED otherwise
  (no transport rate, no Coriolis of earth rotation).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from fusion.sim import quat
from fusion.sim.current import CurrentField
from fusion.sim.flex import FlexModes, FlexResonator, G, flex_rates, mode_damping, random_forcing, vehicle_forcing
from fusion.sim.kinematics import point_motion, pole_point
from fusion.sim.params import SimParams, rng_streams
from fusion.sim.scenarios import build_scenario
from fusion.sim.trajectory import Positions, vehicle_state

__all__ = ["CHUNK", "VEHICLE_FORCING_RATE_HZ", "WORKERS", "World", "chunked"]

VEHICLE_FORCING_RATE_HZ = 25.0
CHUNK = 1 << 16
WORKERS = min(2, os.cpu_count() or 1)
G_NED = np.array([0.0, 0.0, G])


def chunked(fn, t: np.ndarray, chunk: int = CHUNK, workers: int = WORKERS) -> dict[str, np.ndarray]:
    """``fn(t_part) -> dict of (n, ...) arrays`` evaluated over ``t`` in chunks, concatenated.

    Chunks run on ``workers`` threads (numpy releases the GIL inside its array loops);
    ``fn`` must be a pure function of its times.
    """
    bounds = [(i, min(i + chunk, len(t))) for i in range(0, len(t), chunk)]
    if not bounds:
        return {}
    first = fn(t[:bounds[0][1]])
    out = {key: np.empty((len(t),) + value.shape[1:], dtype=value.dtype) for key, value in first.items()}

    def store(lo: int, hi: int, part: dict[str, np.ndarray]) -> None:
        for key, value in part.items():
            out[key][lo:hi] = value

    store(*bounds[0], first)
    rest = bounds[1:]
    if workers > 1 and len(rest) > 1:
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(lambda b: store(*b, fn(t[b[0]:b[1]])), rest))
    else:
        for lo, hi in rest:
            store(lo, hi, fn(t[lo:hi]))
    return out


class World:
    """Vehicle, pole, sensors and current of resolved parameters ``p``."""

    def __init__(self, p: SimParams):
        self.p = p
        self.rngs = rng_streams(p.seed)
        self.scenario = build_scenario(p, self.rngs["motion"])
        self.motion = self.scenario.motion
        self.positions = Positions(self.motion, p.duration_s)
        self.lever, self.pivot = np.array(p.lever_arm_m), np.array(p.pivot_m)
        self.adv_lever = np.array(p.adv_lever_arm_m)
        self.q_b_to_mu_true = p.q_b_to_mu_true
        self.q_mu_b_true = quat.conj(self.q_b_to_mu_true)
        self.q_adv_b = quat.conj(np.array(p.q_b_to_adv))
        self.earth_rate = p.earth_rate_ned_radps
        self.mag_ned = np.asarray(p.mag_field_ned_gauss, dtype=float)
        self.current = CurrentField(p, self.rngs["current"])
        self.flex = self._flex()

    def _flex(self) -> FlexModes:
        p = self.p
        n = int(math.ceil(p.duration_s * p.internal_rate_hz)) + 2
        pole = self.lever - self.pivot
        damping = mode_damping(p.flex_spectrum, p.flex_damping)
        u = np.zeros((n, 3))
        if p.flex_random_rms_rad > 0.0:
            u = random_forcing(self.rngs["flex"], n, pole, p.flex_freq_hz, damping, p.internal_rate_hz,
                               p.flex_random_rms_rad, p.flex_spectrum)
        if p.flex_vehicle_gain > 0.0:
            span = (n - 1) / p.internal_rate_hz
            t_coarse = np.arange(int(math.ceil(span * VEHICLE_FORCING_RATE_HZ)) + 1) / VEHICLE_FORCING_RATE_HZ
            coarse = chunked(lambda tt: {"u": vehicle_forcing(vehicle_state(self.motion, tt), self.pivot,
                                                              pole)}, t_coarse)["u"]
            t = np.arange(n) / p.internal_rate_hz
            for axis in range(3):
                u[:, axis] += p.flex_vehicle_gain * np.interp(t, t_coarse, coarse[:, axis])
        modes = [FlexResonator(p.flex_freq_hz, damping, p.internal_rate_hz, u, check=False)]
        # Further modes draw from the flex stream after the first: the first mode's draws stay as they were.
        extra = ((p.flex_mode2_freq_hz, p.flex_mode2_rms_rad, False),
                 (p.flex_torsion_freq_hz, p.flex_torsion_ratio * p.flex_random_rms_rad, True))
        for freq, rms, torsion in extra:
            if rms > 0.0:
                forcing = random_forcing(self.rngs["flex"], n, pole, freq, damping, p.internal_rate_hz, rms,
                                         p.flex_spectrum, torsion=torsion)
                modes.append(FlexResonator(freq, damping, p.internal_rate_hz, forcing, check=False))
        return FlexModes(modes)

    def _hand(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        parts = [profile(t) for profile in self.scenario.hand]
        return np.stack([a for a, _, _ in parts], axis=-1), np.stack([r for _, r, _ in parts], axis=-1)

    def _state(self, t: np.ndarray):
        st = vehicle_state(self.motion, t)
        tilt, rate, accel = self.flex(t)
        omega_f, alpha_f = flex_rates(tilt, rate, accel)
        q_flex = quat.from_rotvec(tilt)
        q_mu_b = quat.mul(q_flex, self.q_mu_b_true)
        hand_rates = None
        if self.scenario.hand is not None:
            hand_angles, hand_rates = self._hand(t)
            q_mu_b = quat.mul(q_mu_b, quat.from_rotvec(hand_angles))
        tip = pole_point(quat.matrix(q_flex), omega_f, alpha_f, self.pivot, self.lever)
        return st, quat.matrix(st.q_bw), (tilt, rate, omega_f, alpha_f, q_flex), hand_rates, q_mu_b, tip

    def gx3(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Noise-free GX3 outputs at validity times ``t`` (N,) s: gyro (N, 3) rad/s, accel
        (N, 3) m/s² (specific force), mag (N, 3) gauss, q_mu_to_w (N, 4) — all in μ."""
        st, r_bw, (_, _, omega_f, _, _), hand_rates, q_mu_b, tip = self._state(t)
        _, acc_mu = point_motion(r_bw, st.omega_b, st.alpha_b, st.vel_ned, st.accel_ned, tip)
        q_mu_w = quat.mul(st.q_bw, q_mu_b)
        r_mu_w = quat.matrix(q_mu_w)
        # R_bμ(t)(ω_b + ω_f) = R_wμ R_bw (ω_b + ω_f); the earth rate joins in NED.
        gyro = quat.apply_t(r_mu_w, quat.apply(r_bw, st.omega_b + omega_f) + self.earth_rate)
        if hand_rates is not None:
            gyro += hand_rates
        return {"gyro": gyro, "accel": quat.apply_t(r_mu_w, acc_mu - G_NED),
                "mag": quat.apply_t(r_mu_w, self.mag_ned), "q_mu_to_w": quat.canonical(q_mu_w)}

    def truth(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Truth columns at ``t`` (N,) s (names and units: :mod:`fusion.sim.result`)."""
        st, r_bw, (tilt, rate, omega_f, alpha_f, q_flex), _, q_mu_b, tip = self._state(t)
        v_mu, _ = point_motion(r_bw, st.omega_b, st.alpha_b, st.vel_ned, st.accel_ned, tip)
        head = pole_point(quat.matrix(q_flex), omega_f, alpha_f, self.pivot, self.adv_lever)
        v_adv, _ = point_motion(r_bw, st.omega_b, st.alpha_b, st.vel_ned, st.accel_ned, head)
        pos = self.positions(t)
        q_adv_w = quat.mul(quat.mul(st.q_bw, q_flex), self.q_adv_b)
        return {
            "t_s": t, "q_b_to_w": quat.canonical(st.q_bw), "euler_rad": st.euler_rad, "pos_ned_m": pos,
            "vel_ned_mps": st.vel_ned, "accel_ned_mps2": st.accel_ned, "omega_b_radps": st.omega_b,
            "alpha_b_radps2": st.alpha_b, "f_b_mps2": quat.apply_t(r_bw, st.accel_ned - G_NED),
            "flex_tilt_rad": tilt, "flex_rate_radps": rate, "q_mu_to_b": quat.canonical(q_mu_b),
            "q_mu_to_w": quat.canonical(quat.mul(st.q_bw, q_mu_b)),
            "p_mu_ned_m": pos + quat.apply(r_bw, tip.r),
            "v_mu_ned_mps": v_mu, "q_adv_to_w": quat.canonical(q_adv_w),
            "p_adv_ned_m": pos + quat.apply(r_bw, head.r), "v_adv_ned_mps": v_adv,
            "current_ned_mps": self.current(t),
        }

    def phins(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Vehicle quantities the PHINS reports, at ``t`` (N,) s."""
        st = vehicle_state(self.motion, t)
        return {"euler_rad": st.euler_rad, "omega_b": st.omega_b, "vel_ned": st.vel_ned,
                "f_b": quat.rotate_inv(st.q_bw, st.accel_ned - G_NED), "pos_ned": self.positions(t)}

    def adv(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """True water velocity relative to the ADV head (N, 3) m/s, ADV XYZ, and its depth (N,) m."""
        st = vehicle_state(self.motion, t)
        r_bw = quat.matrix(st.q_bw)
        tilt, rate, accel = self.flex(t)
        omega_f, alpha_f = flex_rates(tilt, rate, accel)
        q_flex = quat.from_rotvec(tilt)
        head = pole_point(quat.matrix(q_flex), omega_f, alpha_f, self.pivot, self.adv_lever)
        v_adv, _ = point_motion(r_bw, st.omega_b, st.alpha_b, st.vel_ned, st.accel_ned, head)
        q_adv_w = quat.mul(quat.mul(st.q_bw, q_flex), self.q_adv_b)
        rel = quat.rotate_inv(q_adv_w, self.current(t) - v_adv)
        depth = self.positions(t)[:, 2] + quat.apply(r_bw, head.r)[:, 2]
        return {"vel_xyz": rel, "depth": depth}
