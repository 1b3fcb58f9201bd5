"""Scenario presets: the vehicle motion, the hand motion of the sensor cluster, and the schedule.

``deck`` (vehicle on deck, ``b`` level, heading ``heading0_rad``):

1. 10 s still; then hand rotations of the Microstrain about its own axes, in turn +X, −X,
   +Y, −Y, +Z, −Z: each turns by ``hand_angle_rad`` (peak rate ``hand_peak_rate_radps``),
   pauses 2 s, turns back, pauses 3 s. The vehicle is static. During a hand rotation
   ``R_μb(t) = Exp(δθ) R_μb,true Exp(θ(t) e_k)`` — a rotation about the Microstrain's own
   axis ``e_k``, starting and ending at the mount; the sensor turns about its own centre.
2. a 2 m crane lift (8 s), then swings of the vehicle about its body +X, −X, +Y, −Y, +Z, −Z
   (``swing_angle_rad`` out, 2 s pause, back, 3 s pause; one Euler angle at a time from level,
   so each is a pure body-axis rotation), then mixed swings of roll, pitch and heading (two
   sines each, ``mixed_amp_rad``) with pendulum-like sway and heave, faded in and out over
   10 s; the vehicle is lowered again at the end when time allows.

``dive``: from the surface, descent at ``descent_rate_mps`` for ``descent_s`` with 5° bow-down
pitch and slow speed; then lawn-mower legs at ``survey_speed_mps`` (``leg_s`` straight, 180°
turns of ``turn_s`` alternately to starboard and port); throughout, roll and pitch oscillations
(``roll_amp_rad``, ``pitch_amp_rad``; two sines each) and small yaw, heave and horizontal
wave-orbital oscillations, frequencies seeded in ``[osc_freq_min_hz, osc_freq_max_hz]``.
``static``: the vehicle level and still at heading ``heading0_rad``, no hand motion, no pole
flex: only the sensors' noise, biases and the Earth's rotation — the record an Allan analysis
needs. ``flex`` = ``dive`` with the strong-flex preset. ``lawnmower`` (or ``yaw_only=True``): roll
and pitch identically zero.

Every phase that does not fit in ``duration_s`` is left out (hand and swing rotations always
come with their return). The schedule is returned as :class:`Segment` rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from fusion.sim.params import DEG, SimParams
from fusion.sim.profiles import PEAK_SLOPE, Constant, Profile, Sines, Steps, product, total
from fusion.sim.trajectory import VehicleMotion

__all__ = ["Scenario", "Segment", "build_scenario"]

AXES = "XYZ"
LIFT_M = 2.0
LIFT_S = 8.0
FADE_S = 10.0


class Segment(NamedTuple):
    """One scheduled motion: ``kind`` hand|swing|mixed|descent|leg|turn|still, ``frame`` mu|b|-,
    ``axis`` 0..2 (−1: none), ``sign`` of the rotation about that axis (0: none), times (s),
    signed rotation angle (rad)."""

    kind: str
    frame: str
    axis: int
    sign: int
    start_s: float
    end_s: float
    angle_rad: float


@dataclass
class Scenario:
    """Vehicle motion, hand rotation angles about μ x, y, z (rad; ``None``: no hand motion), schedule."""

    motion: VehicleMotion
    hand: tuple[Profile, Profile, Profile] | None
    segments: list[Segment] = field(default_factory=list)


def _sines(rng: np.random.Generator, p: SimParams, amplitudes: list[float]) -> Sines:
    n = len(amplitudes)
    freqs = rng.uniform(p.osc_freq_min_hz, p.osc_freq_max_hz, n)
    phases = rng.uniform(0.0, 2.0 * math.pi, n)
    return Sines(amplitudes, freqs, phases)


class _Rotations:
    """Out-and-back rotations of ``angle`` about each axis, both signs, scheduled from ``t``."""

    def __init__(self, kind: str, frame: str, angle: float, peak_rate: float):
        self.kind, self.frame, self.angle = kind, frame, angle
        self.move_s = PEAK_SLOPE * angle / peak_rate
        self.steps: list[list[tuple[float, float, float]]] = [[], [], []]
        self.segments: list[Segment] = []

    def schedule(self, t: float, end: float) -> float:
        for axis in range(3):
            for sign in (1, -1):
                if self.angle <= 0.0 or t + 2.0 * self.move_s + 5.0 > end:
                    return t
                for s, pause in ((sign, 2.0), (-sign, 3.0)):
                    self.steps[axis].append((t, self.move_s, s * self.angle))
                    self.segments.append(Segment(self.kind, self.frame, axis, s, t, t + self.move_s,
                                                 s * self.angle))
                    t += self.move_s + pause
        return t

    def profile(self, axis: int, initial: float = 0.0) -> Steps:
        rows = self.steps[axis]
        return Steps(initial, [r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows])


def _deck(p: SimParams, rng: np.random.Generator) -> Scenario:
    end = p.duration_s
    hand = _Rotations("hand", "mu", p.hand_angle_rad, p.hand_peak_rate_radps)
    t = hand.schedule(10.0, end) + 5.0
    swings = _Rotations("swing", "b", p.swing_angle_rad, p.swing_peak_rate_radps)
    lift: list[tuple[float, float, float]] = []
    if t + LIFT_S + 3.0 < end:
        lift.append((t, LIFT_S, -LIFT_M))
        t = swings.schedule(t + LIFT_S + 3.0, end)
    segments = hand.segments + swings.segments
    roll, pitch, heading = swings.profile(0), swings.profile(1), swings.profile(2, p.heading0_rad)
    vel_n: Profile = Constant(0.0)
    vel_e: Profile = Constant(0.0)
    vel_d: Profile = Constant(0.0)
    mixed_end = end - LIFT_S - 5.0
    a = p.mixed_amp_rad
    draws = [_sines(rng, p, amps) for amps in ([a, a / 2], [0.8 * a, 0.4 * a], [1.5 * a, 0.5 * a],
                                              [0.1], [0.1], [0.05])]
    if lift and mixed_end - t >= 4.0 * FADE_S:
        window = Steps(0.0, [t, mixed_end - FADE_S], [FADE_S, FADE_S], [1.0, -1.0])
        roll, pitch, heading = (total(base, product(osc, window))
                                for base, osc in zip((roll, pitch, heading), draws[:3], strict=True))
        vel_n, vel_e, vel_d = (product(osc, window) for osc in draws[3:])
        segments.append(Segment("mixed", "b", -1, 0, t, mixed_end, 0.0))
        t = mixed_end
    if lift and t + LIFT_S < end:
        lift.append((t + 1.0, LIFT_S, LIFT_M))
    if lift:
        bumps = Steps(0.0, [r[0] for r in lift], [r[1] for r in lift], [r[2] for r in lift], derivative=1)
        vel_d = total(vel_d, bumps)
    motion = VehicleMotion(roll=roll, pitch=pitch, heading=heading, vel_n=vel_n, vel_e=vel_e, vel_d=vel_d)
    return Scenario(motion, (hand.profile(0), hand.profile(1), hand.profile(2)), segments)


def _dive(p: SimParams, rng: np.random.Generator) -> Scenario:
    end, td = p.duration_s, p.descent_s
    ramp = min(20.0, td / 3.0)
    start = min(5.0, td / 6.0)
    vel_d = Steps(0.0, [start, td - ramp], [ramp, ramp], [p.descent_rate_mps, -p.descent_rate_mps])
    speed = Steps(0.0, [start, td], [ramp, ramp], [0.3 * p.survey_speed_mps, 0.7 * p.survey_speed_mps])
    segments = [Segment("descent", "-", -1, 0, 0.0, min(td, end), 0.0)]
    turns: list[tuple[float, float, float]] = []
    t, sign = td + ramp, 1
    while t < end:
        leg_end = min(t + p.leg_s, end)
        segments.append(Segment("leg", "-", -1, 0, t, leg_end, 0.0))
        t = leg_end
        if t + p.turn_s > end:
            break
        turns.append((t, p.turn_s, sign * math.pi))
        segments.append(Segment("turn", "b", 2, sign, t, t + p.turn_s, sign * math.pi))
        t, sign = t + p.turn_s, -sign
    osc = {name: _sines(rng, p, amps) for name, amps in (
        ("roll", [p.roll_amp_rad, 0.5 * p.roll_amp_rad]), ("pitch", [p.pitch_amp_rad, 0.5 * p.pitch_amp_rad]),
        ("yaw", [p.yaw_amp_rad]), ("heave", [p.heave_amp_mps]), ("north", [p.wave_amp_mps]),
        ("east", [p.wave_amp_mps]))}
    turning = Steps(p.heading0_rad, [r[0] for r in turns], [r[1] for r in turns], [r[2] for r in turns])
    heading = total(turning, osc["yaw"])
    if p.yaw_only:
        roll: Profile = Constant(0.0)
        pitch: Profile = Constant(0.0)
    else:
        roll = osc["roll"]
        pitch = total(Steps(0.0, [start, td - ramp], [ramp, ramp], [-5.0 * DEG, 5.0 * DEG]), osc["pitch"])
    motion = VehicleMotion(roll=roll, pitch=pitch, heading=heading, speed=speed, vel_n=osc["north"],
                           vel_e=osc["east"], vel_d=total(vel_d, osc["heave"]))
    return Scenario(motion, None, segments)


def _static(p: SimParams) -> Scenario:
    motion = VehicleMotion(roll=Constant(0.0), pitch=Constant(0.0), heading=Constant(p.heading0_rad))
    return Scenario(motion, None, [Segment("still", "-", -1, 0, 0.0, p.duration_s, 0.0)])


def build_scenario(p: SimParams, rng: np.random.Generator) -> Scenario:
    """The motion of resolved parameters ``p``'s scenario, oscillations drawn from ``rng``."""
    if p.scenario == "static":
        return _static(p)
    return _deck(p, rng) if p.scenario == "deck" else _dive(p, rng)
