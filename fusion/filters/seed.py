"""The report's 9-state linear time-invariant filter (report 3.1, eq. 3.3–3.18) with the measurement fixed.

States (eq. 3.3): ``x = [Δv_b (3, m/s, b), δb_g (3, rad/s, μ), δb_a (3, m/s², μ)]`` — the biases as
deviations from the alignment prior ``b_g0``, ``b_a0`` (:class:`fusion.model.inputs.Geometry`).

Propagation (eq. 3.14–3.18, as the report has it: no lever-arm, transport or flex terms, the
pole pivoting about the PHINS centre, no earth rate — DESIGN.md §5.5–5.7 list what it misses):

    d/dt Δv_b = R_μb (f̃_μ − b_a0 − δb_a) + g_b − d/dt(ᵇv),   ᵇv = R_bwᵀ v_b,w

The report's acceleration ``ã_μ`` is gravity-free; the GX3 measures specific force, so gravity
``g_b = R_bwᵀ [0, 0, g]`` from the PHINS attitude is added back. ``d/dt ᵇv`` enters as the report's
difference ``(ᵇv_k − ᵇv_{k−1})/Δt`` (eq. 3.18).

Measurement (DESIGN.md §5.4 — the report's ``H = [0, L R, 0]`` cannot correct Δv):

    y_k = (R_μb (ω̃_μ − b_g0) − ω_b) × l = Δv_b − [l×] R_μb δb_g + ν,   H = [I, −[l×] R_μb, 0]

Noise (eq. 3.21–3.29 made dimensionally consistent): ``Q_c,Δv = N_a² + 2σ_v²/Δt`` (accelerometer
VRW plus the differenced PHINS velocity, per-step variance ``2σ_v²``), bias blocks the bias
random-walk intensities (:class:`fusion.model.noise.ImuNoise`); ``R = (N_g²/Δt + B_g² + N_ph²/Δt)
[l×][l×]ᵀ + σ_floor² I`` — eq. 3.27's ``diag[L σ²]`` taken literally is zero (``L`` is skew), the
covariance of ``ν = −l × n`` is this congruence. The biases revert to their prior over
``τ = 2σ_prior²/q`` (an addition: without it the split between a constant Δv and a gyro bias
is unobservable and the covariance grows without bound).
"""

from __future__ import annotations

import numpy as np

from calib.frames import skew
from fusion.filters.model import LinearModel, across
from fusion.model.inputs import FusionInputs, Geometry
from fusion.model.noise import ImuNoise, report_p0
from fusion.rowwise import cross, matvec_t, quat_matrix

__all__ = ["GRAVITY_MPS2", "SeedModel"]

GRAVITY_MPS2 = 9.80665

SLICES = {"dv": slice(0, 3), "bg": slice(3, 6), "ba": slice(6, 9)}


def bias_time_constant(sigma: np.ndarray, intensity: float) -> np.ndarray:
    """Mean-reversion time (3,) s of a bias deviation with stationary 1σ ``sigma`` and intensity ``q``."""
    return np.clip(2.0 * np.square(sigma) / max(intensity, 1e-30), 100.0, 1e7)


class SeedModel:
    """Report model (module docstring) for ``geometry``, ``noise`` and the nominal GX3 step ``dt`` s.

    p0 : "prior" — eq. 3.32 for Δv, the geometry's bias priors for the biases (default);
    "report" — eq. 3.32 as printed. floor_mps : measurement-noise floor σ_floor, m/s.
    """

    name = "seed"

    def __init__(self, geometry: Geometry, noise: ImuNoise, dt: float, *, p0: str = "prior",
                 floor_mps: float = 3e-4):
        # The report's pole pivots about the PHINS centre and ignores the earth rate.
        self.geometry = geometry.replace(pivot_m=np.zeros(3), latitude_deg=None)
        self.noise = noise
        g, R = self.geometry, self.geometry.R_mu_b
        self.R_mu_b = R
        self.lever = g.lever_arm_m
        L = skew(self.lever)
        tau_g = bias_time_constant(g.gyro_bias_sigma_radps, noise.gyro_bias_intensity)
        tau_a = bias_time_constant(g.accel_bias_sigma_mps2, noise.accel_bias_intensity)
        F = np.zeros((9, 9))
        F[0:3, 6:9] = -R
        F[3:6, 3:6] = -np.diag(1.0 / tau_g)
        F[6:9, 6:9] = -np.diag(1.0 / tau_a)
        q_dv = noise.accel_white_mps2_rthz**2 + 2.0 * noise.phins_velocity_mps**2 / dt
        Qc = np.diag(np.concatenate([np.full(3, q_dv), np.full(3, noise.gyro_bias_intensity),
                                     np.full(3, noise.accel_bias_intensity)]))
        H = np.hstack([np.eye(3), -L @ R, np.zeros((3, 3))])
        var = (noise.gyro_white_radps_rthz**2 + noise.phins_gyro_white_radps_rthz**2) / dt \
            + noise.gyro_bias_instability_radps**2
        Rm = var * (L @ L.T) + floor_mps**2 * np.eye(3)
        if p0 == "report":
            P0 = report_p0()
        elif p0 == "prior":
            P0 = np.diag(np.concatenate([np.full(3, 100.0), g.gyro_bias_sigma_radps**2, g.accel_bias_sigma_mps2**2]))
        else:
            raise ValueError(f"p0 must be 'prior' or 'report', got {p0!r}")
        self.linear = LinearModel("seed", F, Qc, H, Rm, P0, dt, across(self.lever, 3), SLICES, 3, 3)

    def prepare(self, chunk: FusionInputs) -> None:
        """Nothing to precompute (the model is linear)."""
        return None

    def inputs(self, chunk: FusionInputs, x_lin: np.ndarray | None = None, prepared=None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Input rates ``u`` (N, 9), levels (N, 9) (−ᵇv, differenced by the quadrature) and
        measurements ``y`` (N, 3); the model is linear, ``x_lin`` and ``prepared`` are not used."""
        g, R = self.geometry, self.R_mu_b
        n = len(chunk)
        R_bw = quat_matrix(chunk.q_b_to_w)
        u = np.zeros((n, 9))
        u[:, 0:3] = (chunk.f_mu_mps2 - g.accel_bias_mps2) @ R.T + R_bw[:, 2, :] * GRAVITY_MPS2
        level = np.zeros((n, 9))
        level[:, 0:3] = -matvec_t(R_bw, chunk.vel_ned_mps)
        y = cross((chunk.omega_mu_radps - g.gyro_bias_radps) @ R.T - chunk.omega_b_radps, self.lever)
        return u, level, y

    def state_parts(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Physical quantities of states ``x`` (N, 9): Δv, absolute biases, zero flex."""
        g = self.geometry
        n = len(x)
        return {"dv": x[:, 0:3], "gyro_bias": g.gyro_bias_radps + x[:, 3:6],
                "accel_bias": g.accel_bias_mps2 + x[:, 6:9], "displacement": None, "tilt": np.zeros((n, 3))}
