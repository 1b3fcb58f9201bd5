"""Fusion inputs: instrument geometry, and the per-GX3-sample arrays every estimator works on.

Frames and units (DESIGN.md §3): ``b`` body FSD at the PHINS centre, ``w`` NED, ``μ`` the
Microstrain frame; scalar-first quaternions ``q_a_to_b``; SI units.

:class:`FusionInputs` holds, for each GX3 sample ``k``, the GX3 measurements and the PHINS
quantities interpolated to the GX3 time ``t_s`` (already on the PHINS clock):

==================  ========  ========================================================
field               shape     meaning
==================  ========  ========================================================
t_s                 (N,)      GX3 sample times on the PHINS clock, s (increasing)
omega_mu_radps      (N, 3)    GX3 rates ω̃_μ, rad/s, μ
f_mu_mps2           (N, 3)    GX3 specific force f̃_μ, m/s², μ
q_b_to_w            (N, 4)    PHINS attitude q_bw (SLERP-interpolated)
omega_b_radps       (N, 3)    PHINS body rate ω_b (relative to NED), rad/s, b
alpha_b_radps2      (N, 3)    body angular acceleration α_b = dω_b/dt, rad/s², b
f_b_mps2            (N, 3)    PHINS specific force f_b, m/s², b
vel_ned_mps         (N, 3)    PHINS-centre velocity v_b, m/s, NED
==================  ========  ========================================================

:func:`align_inputs` builds them from decoded samples (:class:`acq.samples.ImuSamples`,
:class:`acq.samples.NavSamples`) given the GX3 → PHINS time mapping of the fine alignment. For a
PHINS that sends no rates or specific force (NMEA only), ω_b, α_b and f_b are derived from its
attitude and velocity (:mod:`fusion.model.nav_derived`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import uniform_filter1d

from acq.samples import ImuSamples, NavSamples
from calib import frames
from calib.config import Config, load_config
from fusion.errors import FusionError
from fusion.model.nav_derived import DerivedNavSamples, derive_body_kinematics, needs_derivation, phins_spans
from fusion.rowwise import slerp

__all__ = ["EARTH_RATE_RADPS", "FIELDS", "FusionInputs", "Geometry", "align_inputs"]

EARTH_RATE_RADPS = 7.292115e-5
"""Earth rotation rate Ω, rad/s (WGS-84)."""

FIELDS = {"t_s": 1, "omega_mu_radps": 3, "f_mu_mps2": 3, "q_b_to_w": 4, "omega_b_radps": 3,
          "alpha_b_radps2": 3, "f_b_mps2": 3, "vel_ned_mps": 3}
"""Field name → row width of :class:`FusionInputs`."""


def _vector(value, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise FusionError(f"geometry {name} must be {n} finite numbers, got {value!r}")
    return arr


def _unit_quaternion(value, name: str) -> np.ndarray:
    q = _vector(value, 4, name)
    if abs(np.linalg.norm(q) - 1.0) > 1e-6:
        raise FusionError(f"geometry {name} = {value!r} is not a unit quaternion")
    return q / np.linalg.norm(q)


def _sigma(value, name: str) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
        raise FusionError(f"geometry {name} must be positive (one or three values), got {value!r}")
    return arr


@dataclass(frozen=True)
class Geometry:
    """Where the sensors are and how the Microstrain is mounted (from the config and the alignment).

    lever_arm_m : (3,) m, b — PHINS centre → Microstrain ``l`` (unflexed).
    pivot_m : (3,) m, b — the pole's root ``p``; the pole lever arm is ``r = l − p`` (DESIGN.md §5.6).
    adv_lever_arm_m : (3,) m, b — PHINS centre → ADV sample volume (unflexed, same pole).
    q_b_to_mu : (4,) mount rotation (alignment result), maps b coordinates to μ ones.
    q_b_to_adv : (4,) ADV probe mount, maps b coordinates to ADV XYZ ones.
    gyro_bias_radps, gyro_bias_sigma_radps : (3,) rad/s, μ — alignment bias and its 1σ (prior).
    accel_bias_mps2, accel_bias_sigma_mps2 : (3,) m/s², μ — accelerometer bias prior and 1σ.
    latitude_deg : site latitude (enables earth rate, DESIGN.md §5.7), or None.
    """

    lever_arm_m: np.ndarray
    pivot_m: np.ndarray
    adv_lever_arm_m: np.ndarray
    q_b_to_mu: np.ndarray
    q_b_to_adv: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    gyro_bias_radps: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    gyro_bias_sigma_radps: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, 5e-3))
    accel_bias_mps2: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    accel_bias_sigma_mps2: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, 0.1))
    latitude_deg: float | None = None

    def __post_init__(self):
        put = object.__setattr__
        for name in ("lever_arm_m", "pivot_m", "adv_lever_arm_m", "gyro_bias_radps", "accel_bias_mps2"):
            put(self, name, _vector(getattr(self, name), 3, name))
        for name in ("q_b_to_mu", "q_b_to_adv"):
            put(self, name, _unit_quaternion(getattr(self, name), name))
        for name in ("gyro_bias_sigma_radps", "accel_bias_sigma_mps2"):
            put(self, name, _sigma(getattr(self, name), name))
        if self.latitude_deg is not None and not (math.isfinite(self.latitude_deg)
                                                  and -90.0 <= self.latitude_deg <= 90.0):
            raise FusionError(f"geometry latitude_deg = {self.latitude_deg!r} must be in [-90, 90]")
        if np.linalg.norm(self.pole_m) < 0.05:
            raise FusionError(f"geometry pivot_m {self.pivot_m.tolist()} is within 5 cm of the Microstrain "
                              f"lever arm {self.lever_arm_m.tolist()}: the pole needs a length")

    @classmethod
    def from_config(cls, config: Config | None = None, **overrides) -> Geometry:
        """Geometry from a :class:`calib.config.Config` (default: the packaged one); keywords
        (e.g. the alignment's ``q_b_to_mu`` and ``gyro_bias_radps``) replace fields."""
        config = config or load_config()
        base = {"lever_arm_m": config.microstrain.lever_arm, "pivot_m": config.microstrain.pivot,
                "adv_lever_arm_m": config.adv.lever_arm, "q_b_to_mu": config.microstrain.q_b_to_mu,
                "q_b_to_adv": config.adv.q_b_to_adv, "latitude_deg": config.site.latitude_deg}
        unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise FusionError(f"unknown geometry field {unknown[0]!r}")
        return cls(**{**base, **overrides})

    def replace(self, **changes) -> Geometry:
        """A copy with fields changed."""
        return dataclasses.replace(self, **changes)

    @property
    def pole_m(self) -> np.ndarray:
        """Pole lever arm ``r = l − p`` (3,), m, b."""
        return self.lever_arm_m - self.pivot_m

    @property
    def adv_pole_m(self) -> np.ndarray:
        """ADV head relative to the pivot ``l_adv − p`` (3,), m, b."""
        return self.adv_lever_arm_m - self.pivot_m

    @property
    def R_mu_b(self) -> np.ndarray:
        """``R_μb`` (3, 3): μ coordinates → b coordinates."""
        return frames.quat_to_matrix(self.q_b_to_mu).T

    @property
    def earth_rate_ned_radps(self) -> np.ndarray | None:
        """Earth rotation Ω[cos φ, 0, −sin φ] (3,) rad/s, NED; None without a latitude."""
        if self.latitude_deg is None:
            return None
        lat = math.radians(self.latitude_deg)
        return EARTH_RATE_RADPS * np.array([math.cos(lat), 0.0, -math.sin(lat)])


@dataclass(frozen=True)
class FusionInputs:
    """Per-GX3-sample inputs of the estimators (table in the module docstring)."""

    t_s: np.ndarray
    omega_mu_radps: np.ndarray
    f_mu_mps2: np.ndarray
    q_b_to_w: np.ndarray
    omega_b_radps: np.ndarray
    alpha_b_radps2: np.ndarray
    f_b_mps2: np.ndarray
    vel_ned_mps: np.ndarray

    def __post_init__(self):
        n = None
        for name, width in FIELDS.items():
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.ndim != (1 if width == 1 else 2) or (width > 1 and arr.shape[1] != width):
                raise FusionError(f"fusion input {name} must have shape (N,{'' if width == 1 else f' {width}'}), "
                                  f"got {arr.shape}")
            if n is None:
                n = arr.shape[0]
            elif arr.shape[0] != n:
                raise FusionError(f"fusion input {name} has {arr.shape[0]} rows, t_s has {n}")
            bad = ~np.isfinite(arr)
            if np.any(bad):
                row = int(np.argwhere(bad)[0][0])
                raise FusionError(f"fusion input {name} is not finite at row {row} (t = {self.t_s[row]!r})")
            object.__setattr__(self, name, arr)
        if n and n > 1:
            dt = np.diff(self.t_s)
            if np.any(dt <= 0.0):
                row = int(np.argmax(dt <= 0.0))
                raise FusionError(f"fusion input t_s must increase: t_s[{row + 1}] = {self.t_s[row + 1]!r} "
                                  f"after {self.t_s[row]!r}")

    def __len__(self) -> int:
        return len(self.t_s)

    def slice(self, start: int, stop: int) -> FusionInputs:
        """Rows ``start:stop`` (views of already validated arrays)."""
        out = object.__new__(FusionInputs)
        for name in FIELDS:
            object.__setattr__(out, name, getattr(self, name)[start:stop])
        return out

    def chunks(self, size: int) -> Iterator[FusionInputs]:
        """Consecutive slices of ``size`` rows (the last may be shorter)."""
        if size < 1:
            raise FusionError(f"chunk size must be ≥ 1, got {size}")
        for start in range(0, len(self), size):
            yield self.slice(start, min(start + size, len(self)))

    @classmethod
    def concatenate(cls, parts: list[FusionInputs]) -> FusionInputs:
        """Rows of ``parts`` in order."""
        return cls(**{name: np.concatenate([getattr(p, name) for p in parts]) for name in FIELDS})


def align_inputs(gx3: ImuSamples, phins: NavSamples, *, time_map: Callable[[np.ndarray], np.ndarray] | None = None,
                 alpha_smoothing_s: float = 0.0, max_gap_s: float = 1.0) -> FusionInputs:
    """Interpolate the PHINS quantities to the GX3 sample times.

    Parameters
    ----------
    gx3 : GX3 samples (``t_s`` on its own disciplined clock).
    phins : PHINS epochs (``t_s`` validity times).
    time_map : GX3 time → PHINS time (e.g. ``FineAlignResult.gx3_to_phins_time``); None: identity.
    alpha_smoothing_s : width of a centred moving average applied to α_b at the PHINS epochs
        (0: none — right for PHINS-reported rates; use ~0.2 s for rates differenced from attitude).
    max_gap_s : PHINS steps longer than this are gaps: GX3 samples inside them are dropped.

    Attitude is SLERP-interpolated; ω_b, f_b and v_b by cubic splines; α_b is the derivative
    of the ω_b spline (error O(h³) for smooth motion). GX3 samples outside the PHINS coverage
    are dropped. Raises :class:`FusionError` when fewer than two samples overlap.

    A PHINS without body rates or specific force (NaN: NMEA only) gets them derived from its
    attitude and velocity first (:func:`fusion.model.nav_derived.derive_body_kinematics`, default
    windows); α_b is then the derived one, interpolated. Their noise is larger than the PHINS'
    own: widen the filter's noise with :func:`fusion.model.nav_derived.derived_noise`.
    """
    t_g = np.asarray(gx3.t_s, dtype=float)
    if time_map is not None:
        t_g = np.asarray(time_map(t_g), dtype=float)
    t_p = np.asarray(phins.t_s, dtype=float)
    if len(t_p) < 4 or np.any(np.diff(t_p) <= 0.0):
        raise FusionError(f"PHINS times must increase and hold ≥ 4 epochs (got {len(t_p)})")
    if alpha_smoothing_s < 0.0 or not math.isfinite(alpha_smoothing_s):
        raise FusionError(f"alpha_smoothing_s must be ≥ 0, got {alpha_smoothing_s!r}")
    if needs_derivation(phins):
        phins = derive_body_kinematics(phins, max_gap_s=max_gap_s)
    derived_alpha = phins.alpha_b_radps2 if isinstance(phins, DerivedNavSamples) else None
    q_p = frames.quat_from_rph(phins.roll_rad, phins.pitch_rad, phins.heading_rad)
    parts: dict[str, list[np.ndarray]] = {name: [] for name in FIELDS}
    for i, j in phins_spans(t_p, max_gap_s):
        if j - i < 3:
            continue
        tp = t_p[i:j + 1]
        keep = (t_g >= tp[0]) & (t_g <= tp[-1])
        if not np.any(keep):
            continue
        tk = t_g[keep]
        rates = CubicSpline(tp, phins.rates_b_radps[i:j + 1], axis=0)
        alpha_p = None if derived_alpha is None else derived_alpha[i:j + 1]
        if alpha_smoothing_s > 0.0:
            width = 2 * int(round(0.5 * alpha_smoothing_s / float(np.median(np.diff(tp))))) + 1  # odd: centred
            alpha_p = uniform_filter1d(rates.derivative()(tp) if alpha_p is None else alpha_p, size=width, axis=0,
                                       mode="nearest")
        alpha = rates.derivative()(tk) if alpha_p is None else CubicSpline(tp, alpha_p, axis=0)(tk)
        parts["t_s"].append(tk)
        parts["omega_mu_radps"].append(np.asarray(gx3.gyro_radps, dtype=float)[keep])
        parts["f_mu_mps2"].append(np.asarray(gx3.accel_mps2, dtype=float)[keep])
        parts["q_b_to_w"].append(frames.canonical(slerp(tp, q_p[i:j + 1], tk)))
        parts["omega_b_radps"].append(rates(tk))
        parts["alpha_b_radps2"].append(alpha)
        parts["f_b_mps2"].append(CubicSpline(tp, phins.accel_b_mps2[i:j + 1], axis=0)(tk))
        parts["vel_ned_mps"].append(CubicSpline(tp, phins.vel_ned_mps[i:j + 1], axis=0)(tk))
    if sum(len(p) for p in parts["t_s"]) < 2:
        raise FusionError(f"GX3 times ({t_g[0]:.3f}…{t_g[-1]:.3f} s after mapping) and PHINS times "
                          f"({t_p[0]:.3f}…{t_p[-1]:.3f} s) overlap in fewer than two samples")
    return FusionInputs(**{name: np.concatenate(v) for name, v in parts.items()})
