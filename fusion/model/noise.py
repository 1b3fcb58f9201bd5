"""Noise parameters of the fusion: spectral densities → Q and R, safety factors, P0 (report 3.2).

Conventions (report eq. 3.29, IEEE 952): a white noise of spectral density ``N`` (unit/√Hz)
sampled every ``Δt`` has variance ``σ² = N²/Δt``; as a continuous-time process noise its
intensity is ``N²``. A bias is a random walk of density ``K`` (rate random walk, from the
Allan +½ slope) plus a bias instability ``B`` (the Allan floor) modelled, like the simulator
does, as a first-order Gauss–Markov process of correlation time ``τ`` whose Allan peak equals
``B`` (σ_GM = B/0.6174); over times short against the bias estimation horizon both act as a
random walk of intensity ``K² + 2 σ_GM²/τ`` (:meth:`ImuNoise.gyro_bias_intensity`).

Safety factors (report eq. 3.30–3.31) ``R ← 1.5 R`` and ``Q_c ← α Q_c`` with ``α = 10`` to
start: :data:`R_SAFETY`, :data:`ALPHA_START`; the innovation monitor
(:mod:`fusion.filters.monitor`) moves both from there, down to the specified noise (α = β = 1)
when the innovations say so (DESIGN.md §5: "adapt α from innovation statistics"). Why not the
report's fixed "2 once trusted" (:data:`ALPHA_TRUSTED`, with R × 1.5): on simulated dives
(400 s, tests/fusion/filters/test_fusion_nees.py ``test_adaptive_scales_stay_honest_where_fixed_ones_do_not``)
the Δv error is the same within 1–3 %, but the fixed factors are honest only where the noise
is as configured — there they overstate σ (smoothed NEES 1.2–1.7 against 3; adaptive
1.6–2.5, NIS mean 2.0 = χ²₂) — and with the GX3 noise twice the configured density they
understate it (NEES 4.9, NIS 5.6), where the adaptive scales rise (α 9.5, β 4) and stay
honest (NEES 1.6, NIS 2.0). ``P0`` of eq. 3.32: :func:`report_p0`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from calib.config import Config, load_config
from calib.errors import ConfigError
from calib.fine_align_wander import GM_ALLAN_PEAK
from fusion.errors import FusionError

__all__ = ["ALPHA_START", "ALPHA_TRUSTED", "GM_ALLAN_PEAK", "R_SAFETY", "ImuNoise", "report_p0",
           "white_variance"]

R_SAFETY = 1.5
"""Measurement-noise safety factor, report eq. 3.30."""

ALPHA_START = 10.0
"""Initial process-noise safety factor α, report eq. 3.31 ("start with α much larger, e.g. 10")."""

ALPHA_TRUSTED = 2.0
"""The report's α "once confidence has been established" (eq. 3.31): kept to compare the fixed
scheme with the adaptive one (module docstring)."""

def white_variance(density, dt: float):
    """Per-sample variance ``σ² = N²/Δt`` of a white noise of density ``N`` (report eq. 3.29)."""
    if not dt > 0.0:
        raise FusionError(f"sample interval must be positive, got {dt!r}")
    return np.square(density) / dt


_POSITIVE = frozenset(("gyro_white_radps_rthz", "accel_white_mps2_rthz", "bias_instability_tau_s"))
"""Noise fields that must be above zero (the filter divides by them); the others may be 0."""
_CONFIG_KEYS = {
    "gyro_white_radps_rthz": ("microstrain", "gyro_white_radps_rthz"),
    "gyro_bias_instability_radps": ("microstrain", "gyro_bias_instability_radps"),
    "gyro_bias_walk_radps2_rthz": ("microstrain", "gyro_bias_walk_radps2_rthz"),
    "accel_white_mps2_rthz": ("microstrain", "accel_white_mps2_rthz"),
    "accel_bias_instability_mps2": ("microstrain", "accel_bias_instability_mps2"),
    "accel_bias_walk_mps3_rthz": ("microstrain", "accel_bias_walk_mps3_rthz"),
    "bias_instability_tau_s": ("microstrain", "gyro_bias_instability_tau_s"),
    "phins_gyro_white_radps_rthz": ("phins", "gyro_white_radps_rthz"),
    "phins_accel_white_mps2_rthz": ("phins", "accel_white_mps2_rthz"),
    "phins_velocity_mps": ("phins", "velocity_mps"),
    "phins_attitude_rad": ("phins", "attitude_rad"),
}
"""Field → (config section, key of its ``[SECTION.noise]`` table) of the levels read from the config."""


@dataclass(frozen=True)
class ImuNoise:
    """GX3 and PHINS noise levels (spectral densities unless stated).

    gyro_white_radps_rthz : N_g, angle random walk. gyro_bias_instability_radps : B_g (Allan floor).
    gyro_bias_walk_radps2_rthz : K_g, rate random walk. accel_white_mps2_rthz : N_a, velocity random
    walk. accel_bias_instability_mps2 : B_a. accel_bias_walk_mps3_rthz : K_a.
    bias_instability_tau_s : correlation time of the bias instability.
    phins_gyro_white_radps_rthz, phins_accel_white_mps2_rthz : PHINS rate and specific-force densities.
    phins_velocity_mps : PHINS velocity noise, RMS per sample.
    phins_attitude_rad : PHINS attitude noise, RMS per angle and sample (sets the noise of body rates and
        specific force derived from an NMEA PHINS, :func:`fusion.model.nav_derived.derived_noise`).
    """

    gyro_white_radps_rthz: float
    gyro_bias_instability_radps: float
    gyro_bias_walk_radps2_rthz: float
    accel_white_mps2_rthz: float
    accel_bias_instability_mps2: float
    accel_bias_walk_mps3_rthz: float
    bias_instability_tau_s: float = 100.0
    phins_gyro_white_radps_rthz: float = 0.0
    phins_accel_white_mps2_rthz: float = 0.0
    phins_velocity_mps: float = 0.0
    phins_attitude_rad: float = 0.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            problem = self._problem(f.name, getattr(self, f.name))
            if problem:
                raise FusionError(f"noise parameter {f.name} {problem}")

    @staticmethod
    def _problem(name: str, value) -> str | None:
        """What is wrong with ``value`` for field ``name`` (None: nothing)."""
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0.0:
            return f"must be a number ≥ 0, got {value!r}"
        if name in _POSITIVE and value <= 0.0:
            return f"must be positive, got {value!r}"
        return None

    @classmethod
    def from_config(cls, config: Config | None = None, **overrides) -> ImuNoise:
        """Levels of ``[microstrain.noise]`` and ``[phins.noise]`` (default: the packaged config)."""
        config = config or load_config()
        base = {name: getattr(getattr(config, section).noise, key) for name, (section, key) in _CONFIG_KEYS.items()}
        if not base["bias_instability_tau_s"] > 0.0:  # 0: not configured, the filter keeps its default
            del base["bias_instability_tau_s"]
        unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise FusionError(f"unknown noise parameter {unknown[0]!r}")
        for name, value in base.items():  # a config value its own range lets through (e.g. a white noise of 0)
            problem = None if name in overrides else cls._problem(name, value)
            if problem:
                section, key = _CONFIG_KEYS[name]
                raise ConfigError(f"{config.source}: [{section}.noise] {key} = {value!r}: noise parameter {name} "
                                  f"{problem}")
        return cls(**{**base, **overrides})

    def replace(self, **changes) -> ImuNoise:
        """A copy with fields changed."""
        return dataclasses.replace(self, **changes)

    def _bias_intensity(self, instability: float, walk: float) -> float:
        sigma_gm = instability / GM_ALLAN_PEAK
        return walk**2 + 2.0 * sigma_gm**2 / self.bias_instability_tau_s

    @property
    def gyro_bias_intensity(self) -> float:
        """Random-walk intensity of the gyro bias, (rad/s)²/s (module docstring)."""
        return self._bias_intensity(self.gyro_bias_instability_radps, self.gyro_bias_walk_radps2_rthz)

    @property
    def accel_bias_intensity(self) -> float:
        """Random-walk intensity of the accelerometer bias, (m/s²)²/s."""
        return self._bias_intensity(self.accel_bias_instability_mps2, self.accel_bias_walk_mps3_rthz)


def report_p0() -> np.ndarray:
    """Initial covariance of report eq. 3.32 (9, 9): 100·I (Δv, m²/s²), 5·I (gyro bias, rad²/s²),
    10·I (accelerometer bias, m²/s⁴)."""
    return np.diag(np.repeat([100.0, 5.0, 10.0], 3))
