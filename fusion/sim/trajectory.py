"""Vehicle trajectory: attitude, body rates and angular acceleration, NED velocity and position.

Attitude is roll φ, pitch θ, heading ψ (DESIGN.md §3: ``R_bw = Rz(ψ) Ry(θ) Rx(φ)``), each a
:class:`~fusion.sim.profiles.Profile`; the body rates (rad/s, b) follow exactly from the
Euler-angle rates (ZYX kinematics)::

    ω_b = [φ̇ − ψ̇ sθ,  θ̇ cφ + ψ̇ cθ sφ,  −θ̇ sφ + ψ̇ cθ cφ]

and ``α_b = dω_b/dt`` is its exact derivative. NED velocity (m/s, of the PHINS centre) is a
horizontal speed ``U`` along the heading plus extra north/east/down components::

    v = [U cos ψ + v_n,  U sin ψ + v_e,  v_d]

with its exact derivative as acceleration. Position (m, NED from the start point) is the
integral of ``v``: :class:`Positions` integrates the cubic Hermite interpolant of (v, a) on a
20 Hz knot grid (exact for cubic velocity; |ṗ − v| ≲ 1e-7 m/s for these motions).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from fusion.sim import quat
from fusion.sim.profiles import Constant, Profile

__all__ = ["Positions", "VehicleMotion", "VehicleState", "vehicle_state"]

POSITION_KNOT_RATE_HZ = 20.0


@dataclass(frozen=True)
class VehicleMotion:
    """The vehicle's motion as profiles: angles in rad, velocities in m/s."""

    roll: Profile
    pitch: Profile
    heading: Profile
    speed: Profile = Constant(0.0)
    vel_n: Profile = Constant(0.0)
    vel_e: Profile = Constant(0.0)
    vel_d: Profile = Constant(0.0)

    def velocity(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """NED velocity (N, 3) m/s and acceleration (N, 3) m/s² at times ``t`` (N,) s."""
        psi, psi1, _ = self.heading(t)
        u, u1, _ = self.speed(t)
        vn, an, _ = self.vel_n(t)
        ve, ae, _ = self.vel_e(t)
        vd, ad, _ = self.vel_d(t)
        c, s = np.cos(psi), np.sin(psi)
        vel = np.stack([u * c + vn, u * s + ve, vd], axis=-1)
        acc = np.stack([u1 * c - u * psi1 * s + an, u1 * s + u * psi1 * c + ae, ad], axis=-1)
        return vel, acc


class VehicleState(NamedTuple):
    """Vehicle kinematics at N times (PHINS centre = origin of b)."""

    q_bw: np.ndarray        # (N, 4) attitude, body → NED, scalar first
    euler_rad: np.ndarray   # (N, 3) roll, pitch, heading (heading unwrapped), rad
    omega_b: np.ndarray     # (N, 3) rad/s, b, relative to NED
    alpha_b: np.ndarray     # (N, 3) rad/s², b
    vel_ned: np.ndarray     # (N, 3) m/s
    accel_ned: np.ndarray   # (N, 3) m/s²


def vehicle_state(motion: VehicleMotion, t: np.ndarray) -> VehicleState:
    """Exact kinematics of ``motion`` at times ``t`` (N,) s."""
    phi, phi1, phi2 = motion.roll(t)
    th, th1, th2 = motion.pitch(t)
    psi, psi1, psi2 = motion.heading(t)
    sf, cf, st, ct = np.sin(phi), np.cos(phi), np.sin(th), np.cos(th)
    p = phi1 - psi1 * st
    q = th1 * cf + psi1 * ct * sf
    r = -th1 * sf + psi1 * ct * cf
    p1 = phi2 - psi2 * st - psi1 * th1 * ct
    q1 = th2 * cf - th1 * phi1 * sf + psi2 * ct * sf - psi1 * th1 * st * sf + psi1 * phi1 * ct * cf
    r1 = -th2 * sf - th1 * phi1 * cf + psi2 * ct * cf - psi1 * th1 * st * cf - psi1 * phi1 * ct * sf
    vel, acc = motion.velocity(t)
    return VehicleState(quat.from_euler(phi, th, psi), np.stack([phi, th, psi], axis=-1),
                        np.stack([p, q, r], axis=-1), np.stack([p1, q1, r1], axis=-1), vel, acc)


class Positions:
    """NED position (m, from the start point) of ``motion`` over ``[0, duration_s]``.

    Knots every 1/20 s hold position, velocity and acceleration; between knots the position
    is the integral of the cubic Hermite velocity interpolant.
    """

    def __init__(self, motion: VehicleMotion, duration_s: float, rate_hz: float = POSITION_KNOT_RATE_HZ):
        n = int(np.ceil(duration_s * rate_hz)) + 2
        self.h = 1.0 / rate_hz
        t = np.arange(n) * self.h
        self.vel, self.acc = motion.velocity(t)
        v, a, h = self.vel, self.acc, self.h
        steps = h * (0.5 * (v[:-1] + v[1:]) + h / 12.0 * (a[:-1] - a[1:]))
        self.pos = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """Positions (N, 3) m, NED, at times ``t`` (N,) s within the integrated span."""
        t = np.asarray(t, dtype=float)
        k = np.clip((t / self.h).astype(np.int64), 0, len(self.pos) - 2)
        s = (t / self.h - k)[:, None]
        s2, s3, s4 = s * s, s**3, s**4
        w00 = s - s3 + 0.5 * s4
        w10 = 0.5 * s2 - 2.0 / 3.0 * s3 + 0.25 * s4
        w01 = s3 - 0.5 * s4
        w11 = -s3 / 3.0 + 0.25 * s4
        h = self.h
        return self.pos[k] + h * (w00 * self.vel[k] + h * w10 * self.acc[k] + w01 * self.vel[k + 1]
                                  + h * w11 * self.acc[k + 1])
