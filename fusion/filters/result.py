"""Fusion results: per-GX3-sample outputs with their 1σ, records in the contract keys, events.

Output columns (N samples; frames DESIGN.md §3):

=========================  ==========  ===================================================
column                     shape       meaning
=========================  ==========  ===================================================
t_s                        (N,)        GX3 sample time on the PHINS clock, s
dv_b_mps                   (N, 3)      Microstrain motion delta Δv_b, m/s, b
sigma_dv_b_mps             (N, 3)      its 1σ
cov_dv_b                   (N, 3, 3)   its covariance, m²/s²
v_mu_ned_mps               (N, 3)      Microstrain velocity (report eq. 2.4), m/s, NED
sigma_v_mu_ned_mps         (N, 3)      its 1σ (Δv and PHINS velocity)
v_adv_ned_mps              (N, 3)      ADV sample-volume velocity, m/s, NED
sigma_v_adv_ned_mps        (N, 3)      its 1σ
gyro_bias_radps            (N, 3)      gyro bias estimate, rad/s, μ (and sigma_…)
accel_bias_mps2            (N, 3)      accelerometer bias estimate, m/s², μ (and sigma_…)
flex_tilt_rad              (N, 3)      pole flex tilt δθ, rad, b (zero for ``seed``)
nis                        (N,)        normalised innovation squared of the gyro measurement
alpha, beta                (N,)        process / measurement noise scales in force
dv_b_forward_mps, …        (N, 3)      the forward filter's Δv and 1σ when smoothed
=========================  ==========  ===================================================

:meth:`FusionResult.records` yields one dict per sample with exactly :data:`RECORD_KEYS`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field, fields
from typing import NamedTuple

import numpy as np

from fusion.model.deltas import head_delta_v, mu_world_velocity
from fusion.model.inputs import FusionInputs
from fusion.rowwise import cross, diag_congruence, matvec, quat_matrix

__all__ = ["RECORD_KEYS", "FusionEvent", "FusionResult", "compute_outputs"]

RECORD_KEYS = ("dv_b_mps", "v_mu_ned_mps", "v_adv_ned_mps", "sigma_dv_b_mps", "gyro_bias_radps",
               "accel_bias_mps2")
"""Keys of one output record (the contract of issue 6 §3)."""


class FusionEvent(NamedTuple):
    """Something the filter did: ``kind`` is ``start``, ``adapt``, ``divergence``, ``gap`` or
    ``converged``; ``t_s`` when; ``message`` what."""

    t_s: float
    kind: str
    message: str


@dataclass
class FusionResult:
    """Outputs of a fusion run (module docstring); ``model`` names the model, ``smoothed`` says
    whether the main columns are the RTS smoother's."""

    model: str
    smoothed: bool
    t_s: np.ndarray
    dv_b_mps: np.ndarray
    sigma_dv_b_mps: np.ndarray
    cov_dv_b: np.ndarray
    v_mu_ned_mps: np.ndarray
    sigma_v_mu_ned_mps: np.ndarray
    v_adv_ned_mps: np.ndarray
    sigma_v_adv_ned_mps: np.ndarray
    gyro_bias_radps: np.ndarray
    sigma_gyro_bias_radps: np.ndarray
    accel_bias_mps2: np.ndarray
    sigma_accel_bias_mps2: np.ndarray
    flex_tilt_rad: np.ndarray
    nis: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    dv_b_forward_mps: np.ndarray | None = None
    sigma_dv_b_forward_mps: np.ndarray | None = None
    cov_dv_b_forward: np.ndarray | None = None
    events: list[FusionEvent] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t_s)

    def records(self) -> Iterator[dict[str, list[float]]]:
        """One dict per sample with exactly :data:`RECORD_KEYS` (lists of 3 floats); pair with ``t_s``."""
        columns = [getattr(self, key).tolist() for key in RECORD_KEYS]
        for row in zip(*columns, strict=True):
            yield dict(zip(RECORD_KEYS, row, strict=True))

    def slice(self, start: int, stop: int) -> FusionResult:
        """Rows ``start:stop`` (views), with the events in that time span."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = value[start:stop] if isinstance(value, np.ndarray) else value
        if len(self):
            lo = self.t_s[start] if start < len(self) else np.inf
            hi = self.t_s[stop - 1] if stop > start else -np.inf
            out["events"] = [e for e in self.events if lo <= e.t_s <= hi]
        return FusionResult(**out)

    def chunks(self, size: int) -> Iterator[FusionResult]:
        """Consecutive slices of ``size`` samples."""
        for start in range(0, len(self), size):
            yield self.slice(start, min(start + size, len(self)))

    @classmethod
    def concatenate(cls, parts: list[FusionResult]) -> FusionResult:
        """Samples of ``parts`` in order (events joined)."""
        first = parts[0]
        out = {}
        for f in fields(cls):
            values = [getattr(p, f.name) for p in parts]
            if isinstance(values[0], np.ndarray):
                out[f.name] = np.concatenate(values)
            elif f.name == "events":
                out[f.name] = [e for p in parts for e in p.events]
            else:
                out[f.name] = getattr(first, f.name)
        return cls(**out)


def compute_outputs(model, chunk: FusionInputs, x: np.ndarray, cov_dv: np.ndarray, var_bg: np.ndarray,
                    var_ba: np.ndarray) -> dict[str, np.ndarray]:
    """Output columns (module docstring) of states ``x`` (L, n) of ``model`` at the samples ``chunk``.

    cov_dv : Δv covariance (3, 3) or (L, 3, 3). var_bg, var_ba : bias variances (3,) or (L, 3).
    """
    g = model.geometry
    parts = model.state_parts(x)
    dv = parts["dv"]
    L = len(x)
    R_bw = quat_matrix(chunk.q_b_to_w)
    w_b, vel = chunk.omega_b_radps, chunk.vel_ned_mps
    var_v = model.noise.phins_velocity_mps**2
    v_mu = mu_world_velocity(R_bw, vel, w_b, dv, g.lever_arm_m)
    dv_adv, M = head_delta_v(dv, w_b, g.lever_arm_m - g.pivot_m, g.adv_lever_arm_m - g.pivot_m,
                             parts["displacement"], parts["tilt"] if parts["displacement"] is not None else None)
    v_adv = vel + matvec(R_bw, cross(w_b, g.adv_lever_arm_m) + dv_adv)
    cov = np.broadcast_to(cov_dv, (L, 3, 3)) if cov_dv.ndim == 3 else cov_dv
    sig_dv = np.sqrt(np.broadcast_to(np.diagonal(cov, axis1=-2, axis2=-1), (L, 3)))
    return {
        "dv_b_mps": dv, "sigma_dv_b_mps": np.array(sig_dv), "cov_dv_b": np.array(np.broadcast_to(cov, (L, 3, 3))),
        "v_mu_ned_mps": v_mu, "sigma_v_mu_ned_mps": np.sqrt(diag_congruence(R_bw, cov) + var_v),
        "v_adv_ned_mps": v_adv,
        "sigma_v_adv_ned_mps": np.sqrt(diag_congruence(R_bw @ M, cov) + var_v),
        "gyro_bias_radps": parts["gyro_bias"], "sigma_gyro_bias_radps": np.sqrt(np.broadcast_to(var_bg, (L, 3))),
        "accel_bias_mps2": parts["accel_bias"],
        "sigma_accel_bias_mps2": np.sqrt(np.broadcast_to(var_ba, (L, 3))),
        "flex_tilt_rad": parts["tilt"],
    }
