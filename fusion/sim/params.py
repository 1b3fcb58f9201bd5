"""Simulation parameters: one dataclass, every field overridable from Python.

A field left ``None`` is filled by :func:`resolve` from, in turn, the scenario preset
(:data:`PRESETS`), the geometry/sensor configuration (:func:`calib.config.load_config`), or a
seeded random draw. The resolved parameters (no ``None`` left, except an unset latitude) are
the simulation's answer key; they are stored with the result (:mod:`fusion.sim.result`).

Frames and units: DESIGN.md §3 — body ``b`` forward–starboard–down, world ``w`` NED,
Microstrain ``μ``; scalar-first quaternions ``q_a_to_b``; SI units (rad, s, m).

Sign conventions worth stating once:

* True mount: ``q_b_to_mu_true = q_b_to_mu_nominal ⊗ Exp(mount_error_rad)`` — the error is a
  rotation vector in ``b``, applied before the nominal mount: ``R_bμ,true = R_bμ,nom · Exp(e)``.
* GX3 clock: sample ``k`` is read when the timer shows ``gx3_initial_ticks + k·62 500/rate``
  (unwrapped); that reading happens at true (PHINS) time
  ``t_clock = gx3_clock_offset_s + (ticks_unwrapped − gx3_initial_ticks) / 62 500 / (1 + gx3_drift_ppm·1e-6)``
  and the sample is valid ``gx3_time_offset_s`` later: ``t_s = t_clock + gx3_time_offset_s``.
  So ``gx3_time_offset_s`` is what must be added to GX3 (clock) times to align them with PHINS
  times; the GX3 timer runs fast when ``gx3_drift_ppm > 0``.
* Host arrival: ``t_host = t_s + [phins_latency_s] + latency`` with ``latency ≥ 0``
  (:mod:`fusion.sim.host`); host clock = true time.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from calib import frames
from calib.config import Config, load_config
from fusion.sim.errors import SimulationError
from fusion.sim.flex import SPECTRA

__all__ = ["EARTH_RATE_RADPS", "FLEX_WORLDS", "PRESETS", "SCENARIOS", "SimParams", "resolve", "rng_streams"]

DEG = math.pi / 180.0
EARTH_RATE_RADPS = 7.292115e-5

SCENARIOS = ("deck", "dive", "flex", "lawnmower")
"""``deck``: hand rotations then crane swings; ``dive``: descent, lawn-mower legs, oscillations;
``flex``: ``dive`` with strong pole vibration; ``lawnmower``: ``dive`` with yaw-only attitude."""

PRESETS: dict[str, dict[str, object]] = {
    "deck": {"yaw_only": False, "flex_freq_hz": 3.0, "flex_damping": 0.05, "flex_random_rms_rad": 0.02 * DEG},
    "dive": {"yaw_only": False, "flex_freq_hz": 3.0, "flex_damping": 0.05, "flex_random_rms_rad": 0.02 * DEG},
    "flex": {"yaw_only": False, "flex_freq_hz": 2.0, "flex_damping": 0.03, "flex_random_rms_rad": 0.3 * DEG},
    "lawnmower": {"yaw_only": True, "flex_freq_hz": 3.0, "flex_damping": 0.05,
                  "flex_random_rms_rad": 0.02 * DEG},
}
"""Scenario defaults for the preset-dependent fields (those left ``None``)."""

FLEX_WORLDS: dict[str, dict[str, object]] = {
    "resonant": {"flex_spectrum": "resonant", "flex_freq_hz": 3.0, "flex_random_rms_rad": 0.2 * DEG},
    "broadband": {"flex_spectrum": "broadband", "flex_freq_hz": 2.0, "flex_random_rms_rad": 0.3 * DEG},
    "narrowband": {"flex_spectrum": "narrowband", "flex_freq_hz": 4.0, "flex_random_rms_rad": 0.25 * DEG},
    "two-mode": {"flex_spectrum": "resonant", "flex_freq_hz": 1.5, "flex_random_rms_rad": 0.2 * DEG,
                 "flex_mode2_freq_hz": 5.0, "flex_mode2_rms_rad": 0.1 * DEG},
    "torsion": {"flex_spectrum": "resonant", "flex_freq_hz": 2.5, "flex_random_rms_rad": 0.3 * DEG,
                "flex_torsion_ratio": 0.1},
}
"""Flexing-pole worlds (overrides for any scenario, e.g. ``simulate("dive", 1800, 1, **FLEX_WORLDS["torsion"])``):
the pole's random vibration 0.2–0.3° RMS at 1.5–5 Hz with another forcing spectrum, a second
bending mode or 10 % torsion (:mod:`fusion.sim.flex`)."""

STREAMS = ("params", "motion", "flex", "gx3", "phins", "adv", "current", "host")
"""Independent random streams, one per part: changing one part's settings leaves the others' draws."""


@dataclass(frozen=True)
class SimParams:
    """Everything the simulator needs; ``None`` = preset, config or seeded draw (see :func:`resolve`)."""

    # --- run ---
    scenario: str = "dive"
    duration_s: float = 600.0
    seed: int = 0
    yaw_only: bool | None = None                 # preset; True: no roll/pitch motion at all
    truth_rate_hz: float | None = None           # rate of SimResult.truth; default gx3_rate_hz
    internal_rate_hz: float = 200.0              # grid of the flex resonator (exact discretisation)
    utc_start_s: float = 1_720_000_000.0         # UTC (Unix s) of t = 0
    latitude_deg: float | None = None            # config [site]; set → earth rate in the GX3 gyros
    start_lat_deg: float | None = None           # start position; default latitude_deg or 0
    start_lon_deg: float = 0.0

    # --- geometry (None: config) ---
    lever_arm_m: tuple | None = None             # l, PHINS centre → Microstrain, b
    pivot_m: tuple | None = None                 # p, pole root, b
    q_b_to_mu_nominal: tuple | None = None       # nominal mount
    mount_error_rad: tuple | None = None         # rotation vector in b; seeded N(0, σ) per axis
    mount_error_sigma_rad: float = 1.0 * DEG
    adv_lever_arm_m: tuple | None = None         # PHINS centre → ADV sample volume, b (same pole)
    q_b_to_adv: tuple | None = None

    # --- vehicle motion ---
    heading0_rad: float | None = None            # seeded uniform [0, 2π)
    survey_speed_mps: float = 1.0
    descent_rate_mps: float = 0.5
    descent_s: float | None = None               # default clip(0.2·duration, 60, 1800)
    leg_s: float = 90.0                          # straight leg between 180° turns
    turn_s: float = 30.0                         # duration of one 180° turn
    roll_amp_rad: float = 2.0 * DEG              # dive roll oscillation (largest component)
    pitch_amp_rad: float = 2.0 * DEG
    yaw_amp_rad: float = 0.5 * DEG
    heave_amp_mps: float = 0.05                  # vertical velocity oscillation
    wave_amp_mps: float = 0.03                   # horizontal wave-orbital velocity
    osc_freq_min_hz: float = 0.05
    osc_freq_max_hz: float = 0.3
    hand_angle_rad: float = 90.0 * DEG           # deck hand rotations, each way
    hand_peak_rate_radps: float = 1.0
    swing_angle_rad: float = 20.0 * DEG          # deck crane swings about body axes
    swing_peak_rate_radps: float = 0.2
    mixed_amp_rad: float = 10.0 * DEG            # deck mixed swings (all axes)

    # --- pole flex (None: preset) ---
    flex_freq_hz: float | None = None            # natural frequency
    flex_damping: float | None = None            # damping ratio ζ (0 < ζ < 1)
    flex_random_rms_rad: float | None = None     # RMS |δθ| due to the random forcing
    flex_vehicle_gain: float = 1.0               # scale of the vehicle-motion forcing (0: off)
    flex_spectrum: str = "resonant"              # random forcing: resonant | broadband | narrowband (flex.SPECTRA)
    flex_mode2_freq_hz: float = 0.0              # second bending mode's frequency (0: none)
    flex_mode2_rms_rad: float = 0.0              # its RMS |δθ| (random forcing only)
    flex_torsion_ratio: float = 0.0              # torsion about the pole axis, RMS / flex_random_rms_rad
    flex_torsion_freq_hz: float | None = None    # its frequency; default 1.5 × flex_freq_hz

    # --- GX3 (None: config [microstrain]) ---
    gx3_rate_hz: float | None = None
    gyro_white_radps_rthz: float | None = None
    gyro_bias_instability_radps: float | None = None
    gyro_bias_walk_radps2_rthz: float | None = None
    accel_white_mps2_rthz: float | None = None
    accel_bias_instability_mps2: float | None = None
    accel_bias_walk_mps3_rthz: float | None = None
    bias_instability_tau_s: float = 100.0        # Gauss–Markov correlation time of the instability
    gyro_bias_radps: tuple | None = None         # constant bias, μ; seeded N(0, σ) per axis
    gyro_bias_sigma_radps: float = 3e-3
    accel_bias_mps2: tuple | None = None
    accel_bias_sigma_mps2: float = 0.02
    gyro_scale_misalignment: tuple | None = None  # 3×3 M, measured = (I + M)·true; default 0
    accel_scale_misalignment: tuple | None = None
    random_scale_misalignment: bool = False      # draw M: scale σ 0.5 %, misalignment σ 0.2°
    gx3_clock_offset_s: float | None = None      # true time of the first timer reading; U(0, 0.5)
    gx3_drift_ppm: float | None = None           # timer rate error; U(−100, 100)
    gx3_initial_ticks: int = 0                   # 2**32 − 62500·T wraps T s into the run
    gx3_time_offset_s: float | None = None       # validity delay after the clock time; U(0, 0.05)
    mag_field_ned_gauss: tuple = (0.20, 0.0, 0.45)
    mag_noise_gauss: float = 0.002

    # --- PHINS (None: config [phins]) ---
    phins_rate_hz: float | None = None
    phins_latency_s: float | None = None         # output latency (sample valid → sent)
    phins_attitude_noise_rad: float | None = None
    phins_velocity_noise_mps: float | None = None
    phins_gyro_white_radps_rthz: float | None = None
    phins_accel_white_mps2_rthz: float | None = None
    phins_attitude_quantum_rad: float = 0.001 * DEG

    # --- ADV ---
    adv_rate_hz: float = 16.0
    adv_noise_mps: float = 0.01

    # --- current field (uniform in space) ---
    current_steady_ned_mps: tuple | None = None  # seeded: 0.05–0.3 m/s, random direction, horizontal
    current_tidal_amp_mps: float = 0.05
    current_tidal_period_s: float = 44_714.0     # M2
    current_turbulence_rms_mps: float = 0.01
    current_turbulence_tau_s: float = 5.0

    # --- host arrival times ---
    host_base_latency_s: float = 0.002
    host_jitter_s: float = 0.010                 # uniform 0..jitter
    host_stall_rate_hz: float = 1.0 / 600.0      # Poisson rate of stalls (shared by all streams)
    host_stall_s: float = 0.1

    @property
    def q_b_to_mu_true(self) -> np.ndarray:
        """True mount ``q_b_to_mu_nominal ⊗ Exp(mount_error_rad)`` (4,) of resolved parameters."""
        error = frames.exp_map(np.array(self.mount_error_rad))
        return frames.compose(np.array(self.q_b_to_mu_nominal), error)

    @property
    def earth_rate_ned_radps(self) -> np.ndarray:
        """Earth rotation Ω[cos φ, 0, −sin φ] (3,) rad/s in NED; zero without a latitude."""
        if self.latitude_deg is None:
            return np.zeros(3)
        lat = math.radians(self.latitude_deg)
        return EARTH_RATE_RADPS * np.array([math.cos(lat), 0.0, -math.sin(lat)])

    def replace(self, **changes) -> SimParams:
        """A copy with fields changed; an unknown field name raises :class:`SimulationError`."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise SimulationError(f"unknown simulation parameter {unknown[0]!r}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """JSON-ready dict (tuples become lists)."""
        return json_ready(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: dict) -> SimParams:
        """Inverse of :meth:`to_dict` (lists become tuples)."""
        return cls().replace(**{k: _tuples(v) for k, v in data.items()})


def json_ready(value):
    """``value`` with tuples and numpy values turned into JSON types."""
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _tuples(value):
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def rng_streams(seed: int) -> dict[str, np.random.Generator]:
    """One independent generator per part (:data:`STREAMS`) from one seed."""
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: np.random.default_rng(child) for name, child in zip(STREAMS, children, strict=True)}


def _vec(value, n: int, name: str) -> tuple:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise SimulationError(f"simulation parameter {name} must be {n} finite numbers, got {value!r}")
    return tuple(float(v) for v in arr)


def _matrix(value, name: str) -> tuple:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise SimulationError(f"simulation parameter {name} must be a 3×3 matrix, got {value!r}")
    return tuple(tuple(float(v) for v in row) for row in arr)


def _check(ok: bool, name: str, value, what: str) -> None:
    if not ok:
        raise SimulationError(f"simulation parameter {name} = {value!r} {what}")


def resolve(params: SimParams, config: Config | None = None) -> SimParams:
    """Fill every ``None`` field and validate; the result is the simulation's answer key.

    Raises :class:`SimulationError` naming the parameter and value for an unknown scenario,
    a non-positive duration or rate, an overdamped or too fast pole, negative offsets, etc.
    """
    if params.scenario not in SCENARIOS:
        raise SimulationError(f"unknown scenario {params.scenario!r} (known: {', '.join(SCENARIOS)})")
    seed = params.seed
    _check(isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0, "seed", seed,
           "must be an integer ≥ 0")
    config = config or load_config()
    ms, ph = config.microstrain, config.phins
    rng = rng_streams(params.seed)["params"]
    fill: dict[str, object] = {}

    def default(name: str, value) -> None:
        if getattr(params, name) is None:
            fill[name] = value

    for name, value in PRESETS[params.scenario].items():
        default(name, value)
    default("latitude_deg", config.site.latitude_deg)
    default("lever_arm_m", tuple(ms.lever_arm_m))
    default("pivot_m", tuple(ms.pivot_m))
    default("q_b_to_mu_nominal", tuple(float(v) for v in ms.q_b_to_mu))
    default("adv_lever_arm_m", tuple(config.adv.lever_arm_m))
    default("q_b_to_adv", tuple(float(v) for v in config.adv.q_b_to_adv))
    default("gx3_rate_hz", ms.sample_rate_hz)
    for name in ("gyro_white_radps_rthz", "gyro_bias_instability_radps", "gyro_bias_walk_radps2_rthz",
                 "accel_white_mps2_rthz", "accel_bias_instability_mps2", "accel_bias_walk_mps3_rthz"):
        default(name, getattr(ms.noise, name))
    default("phins_rate_hz", ph.rate_hz)
    default("phins_latency_s", ph.latency_s)
    default("phins_attitude_noise_rad", ph.noise.attitude_rad)
    default("phins_velocity_noise_mps", ph.noise.velocity_mps)
    default("phins_gyro_white_radps_rthz", ph.noise.gyro_white_radps_rthz)
    default("phins_accel_white_mps2_rthz", ph.noise.accel_white_mps2_rthz)
    duration = params.duration_s
    _check(isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0.0,
           "duration_s", duration, "must be a positive number of seconds")
    default("descent_s", float(np.clip(0.2 * duration, 60.0, 1800.0)))

    # Seeded draws, in a fixed order (each drawn whether or not it is used, so that setting
    # one of them leaves the others unchanged).
    draws = {
        "mount_error_rad": tuple(rng.normal(0.0, params.mount_error_sigma_rad, 3)),
        "heading0_rad": float(rng.uniform(0.0, 2.0 * math.pi)),
        "gyro_bias_radps": tuple(rng.normal(0.0, params.gyro_bias_sigma_radps, 3)),
        "accel_bias_mps2": tuple(rng.normal(0.0, params.accel_bias_sigma_mps2, 3)),
        "gx3_clock_offset_s": float(rng.uniform(0.0, 0.5)),
        "gx3_drift_ppm": float(rng.uniform(-100.0, 100.0)),
        "gx3_time_offset_s": float(rng.uniform(0.0, 0.05)),
        "current_steady_ned_mps": _steady_current(rng),
    }
    scale_misalignment = {name: _scale_misalignment(rng) for name in
                          ("gyro_scale_misalignment", "accel_scale_misalignment")}
    for name, value in draws.items():
        default(name, value)
    for name, value in scale_misalignment.items():
        default(name, value if params.random_scale_misalignment else _matrix(np.zeros((3, 3)), name))
    out = dataclasses.replace(params, **fill)
    if out.flex_torsion_freq_hz is None:
        out = dataclasses.replace(out, flex_torsion_freq_hz=1.5 * out.flex_freq_hz)
    if out.truth_rate_hz is None:
        out = dataclasses.replace(out, truth_rate_hz=out.gx3_rate_hz)
    if out.start_lat_deg is None:
        out = dataclasses.replace(out, start_lat_deg=out.latitude_deg or 0.0)
    return _validated(out)


def _steady_current(rng: np.random.Generator) -> tuple:
    speed, direction = rng.uniform(0.05, 0.3), rng.uniform(0.0, 2.0 * math.pi)
    return (float(speed * math.cos(direction)), float(speed * math.sin(direction)), 0.0)


def _scale_misalignment(rng: np.random.Generator) -> tuple:
    m = rng.normal(0.0, 0.2 * DEG, (3, 3))
    np.fill_diagonal(m, rng.normal(0.0, 0.005, 3))
    return _matrix(m, "scale_misalignment")


def _validated(p: SimParams) -> SimParams:
    changes = {}
    for name in ("lever_arm_m", "pivot_m", "mount_error_rad", "adv_lever_arm_m", "gyro_bias_radps",
                 "accel_bias_mps2", "mag_field_ned_gauss", "current_steady_ned_mps"):
        changes[name] = _vec(getattr(p, name), 3, name)
    for name in ("q_b_to_mu_nominal", "q_b_to_adv"):
        q = np.asarray(_vec(getattr(p, name), 4, name))
        _check(abs(np.linalg.norm(q) - 1.0) < 1e-6, name, getattr(p, name), "is not a unit quaternion")
        changes[name] = tuple(float(v) for v in q / np.linalg.norm(q))
    for name in ("gyro_scale_misalignment", "accel_scale_misalignment"):
        changes[name] = _matrix(getattr(p, name), name)
    positive = ("gx3_rate_hz", "truth_rate_hz", "internal_rate_hz", "phins_rate_hz", "adv_rate_hz",
                "survey_speed_mps", "leg_s", "turn_s", "descent_s", "hand_peak_rate_radps",
                "swing_peak_rate_radps", "flex_freq_hz", "flex_torsion_freq_hz", "bias_instability_tau_s",
                "current_tidal_period_s", "current_turbulence_tau_s", "osc_freq_min_hz", "osc_freq_max_hz")
    for name in positive:
        value = getattr(p, name)
        _check(isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0, name, value,
               "must be a positive number")
    non_negative = ("gyro_white_radps_rthz", "gyro_bias_instability_radps", "gyro_bias_walk_radps2_rthz",
                    "accel_white_mps2_rthz", "accel_bias_instability_mps2", "accel_bias_walk_mps3_rthz",
                    "phins_latency_s", "phins_attitude_noise_rad", "phins_velocity_noise_mps",
                    "phins_gyro_white_radps_rthz", "phins_accel_white_mps2_rthz",
                    "phins_attitude_quantum_rad",
                    "adv_noise_mps", "mag_noise_gauss", "flex_random_rms_rad", "flex_vehicle_gain",
                    "flex_mode2_freq_hz", "flex_mode2_rms_rad", "flex_torsion_ratio",
                    "gx3_clock_offset_s", "descent_rate_mps", "roll_amp_rad", "pitch_amp_rad", "yaw_amp_rad",
                    "heave_amp_mps", "wave_amp_mps", "hand_angle_rad", "swing_angle_rad", "mixed_amp_rad",
                    "current_tidal_amp_mps", "current_turbulence_rms_mps", "host_base_latency_s",
                    "host_jitter_s", "host_stall_rate_hz", "host_stall_s", "mount_error_sigma_rad")
    for name in non_negative:
        value = getattr(p, name)
        _check(isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0, name, value,
               "must be a number ≥ 0")
    _check(0.0 < p.flex_damping < 1.0, "flex_damping", p.flex_damping,
           "must be in (0, 1) (an underdamped pole)")
    _check(p.flex_spectrum in SPECTRA, "flex_spectrum", p.flex_spectrum, f"must be one of {', '.join(SPECTRA)}")
    for name in ("flex_freq_hz", "flex_mode2_freq_hz", "flex_torsion_freq_hz"):
        _check(p.internal_rate_hz >= 10.0 * getattr(p, name), "internal_rate_hz", p.internal_rate_hz,
               f"must be ≥ 10× {name} ({getattr(p, name)} Hz)")
    _check(p.flex_mode2_rms_rad == 0.0 or p.flex_mode2_freq_hz > 0.0, "flex_mode2_freq_hz", p.flex_mode2_freq_hz,
           f"must be > 0 for a second mode of flex_mode2_rms_rad = {p.flex_mode2_rms_rad}")
    _check(p.gx3_rate_hz <= 1000.0, "gx3_rate_hz", p.gx3_rate_hz, "must be ≤ 1000 Hz")
    _check(p.osc_freq_min_hz <= p.osc_freq_max_hz, "osc_freq_min_hz", p.osc_freq_min_hz,
           f"must be ≤ osc_freq_max_hz ({p.osc_freq_max_hz})")
    _check(abs(p.gx3_drift_ppm) <= 1000.0, "gx3_drift_ppm", p.gx3_drift_ppm, "must be within ±1000 ppm")
    _check(p.gx3_clock_offset_s + p.gx3_time_offset_s >= 0.0, "gx3_time_offset_s", p.gx3_time_offset_s,
           f"makes the first GX3 sample valid before t = 0 (gx3_clock_offset_s = {p.gx3_clock_offset_s})")
    _check(isinstance(p.gx3_initial_ticks, (int, np.integer)) and 0 <= p.gx3_initial_ticks < 2**32,
           "gx3_initial_ticks", p.gx3_initial_ticks, "must be an integer in [0, 2**32)")
    if p.latitude_deg is not None:
        _check(-90.0 <= p.latitude_deg <= 90.0, "latitude_deg", p.latitude_deg, "must be in [-90, 90]")
    _check(np.linalg.norm(np.subtract(p.lever_arm_m, p.pivot_m)) > 0.0, "pivot_m", p.pivot_m,
           "must differ from lever_arm_m (the pole needs a length)")
    return dataclasses.replace(p, **changes)
