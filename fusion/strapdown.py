"""Complementary strapdown velocity: the PHINS at low frequency, the GX3 accelerometers above (DESIGN.md §5.10).

The fused Microstrain velocity of report eq. 2.4, ``v_c = v_b,w + R_bw (ω_b × l + Δv_b)``,
carries the PHINS velocity's own error whole: white per epoch (3 mm/s RMS, reference levels),
cubic-spline interpolated to the GX3 samples, it is most of the error of ``v_c`` above 0.1 Hz
(4.8 mm/s total on a simulated NMEA dive against 1.4 mm/s of Δv error), and the Δv filter
cannot see it (it estimates a *difference* from the PHINS). The GX3's own accelerometers
measure the same velocity's derivative with a noise that falls as 1/f once integrated:

    v_s(t) = ∫ a_μ,w dt,   a_μ,w = R_bw Exp(δθ) R_μb (f̃_μ − b_a) + g_ned        (strapdown, NED)

with the PHINS attitude, the filter's flex tilt δθ and accelerometer bias b_a (no PHINS
specific force, no α_b — nothing derived from an NMEA PHINS). The difference ``d = v_c − v_s``
holds no motion at all, only the PHINS and Δv errors (wide-band) minus the strapdown's drift
(integrated accelerometer noise, and a slowly varying acceleration error: bias left over,
gravity through tilt and mount errors). Modelling the drift per NED axis as

    d/dt e = a + w_a (intensity N_a² + g² σ_θ² Δt_p),   d/dt a = w_b (intensity q_b)

and ``d`` as ``e`` plus white noise of variance ``σ_v² + σ_Δv²`` per PHINS epoch (``σ_v`` measured
from ``d`` itself, :func:`measured_velocity_variance`: the configured 3 mm/s is a bound, a
DVL-aided PHINS is often far better, and the crossover should follow what the data hold), a Kalman
filter and RTS smoother over ``d`` (sampled once per PHINS epoch, DESIGN.md §5.8) estimate
``e``; the output ``v_s + ê`` is the complementary filter of the two: PHINS below the
crossover ``f_c ≈ (N_a² f_p / σ_v²)^{1/2} / 2π`` (≈ 0.1 Hz at 5 Hz NMEA, 0.2 Hz at 20 Hz Std
Bin), the GX3 above, with the weights the noise levels set. The ADV head's velocity gets the
same translational correction ``v_s + ê − v_c`` (the PHINS error is common to every point of
the rigid vehicle; the pole's rotation part is Δv's). 1σ: the smoother's ``e`` variance (and,
for the head, what its rotation part adds, from the Δv covariance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from fusion.errors import FusionError
from fusion.filters.seed import GRAVITY_MPS2
from fusion.inputs import FusionInputs, Geometry
from fusion.noise import ImuNoise
from fusion.rowwise import matvec, quat_matrix, rotate_by

__all__ = ["StrapdownOptions", "blend_velocity", "measured_velocity_variance", "strapdown_velocity"]


@dataclass(frozen=True)
class StrapdownOptions:
    """Tuning of the complementary stage (module docstring).

    phins_rate_hz : the PHINS epoch rate, Hz (sets how many independent velocity errors ``d``
        holds per second). accel_error_walk_mps3_rthz : ``√q_b``, how fast the strapdown's
        acceleration error may wander (left-over bias, gravity through tilt error), m/s³/√Hz.
    """

    phins_rate_hz: float = 20.0
    accel_error_walk_mps3_rthz: float = 2e-4

    def __post_init__(self):
        for name in ("phins_rate_hz", "accel_error_walk_mps3_rthz"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise FusionError(f"strapdown option {name} must be positive, got {value!r}")


def strapdown_velocity(inputs: FusionInputs, geometry: Geometry, tilt: np.ndarray, accel_bias: np.ndarray
                       ) -> np.ndarray:
    """``v_s`` (N, 3) m/s, NED, from 0 at the first sample: the GX3 specific force (bias ``accel_bias``
    (N, 3) m/s², μ, removed) turned into NED through the flex tilt ``tilt`` (N, 3) rad, b, the mount
    and the PHINS attitude, gravity added, integrated exactly through a cubic spline (fourth order: the trapezoid's
    ``(ωΔt)²/12`` would cost 0.4 mm/s on 0.2° of flex at 3 Hz)."""
    f_b = (inputs.f_mu_mps2 - accel_bias) @ geometry.R_mu_b.T
    (f_tip,) = rotate_by(tilt, f_b)
    a = matvec(quat_matrix(inputs.q_b_to_w), f_tip)
    a[:, 2] += GRAVITY_MPS2
    return CubicSpline(inputs.t_s, a, axis=0).antiderivative()(inputs.t_s)


def _smooth(t: np.ndarray, d: np.ndarray, r: np.ndarray, q_v: float, q_a: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """RTS-smoothed drift ``e`` (M, 3) and its variance (M,) from ``d`` (M, 3) at times ``t`` (M,)
    with measurement variances ``r`` (M,) (the same model on every axis)."""
    m = len(t)
    x = np.zeros((m, 3, 2))
    P = np.zeros((m, 2, 2))
    xp = np.zeros((m, 3, 2))
    Pp = np.zeros((m, 2, 2))
    Phis = np.zeros((m, 2, 2))
    xk = np.zeros((3, 2))
    xk[:, 0] = d[0]
    Pk = np.diag([r[0], 1e-4])
    for k in range(m):
        if k:
            h = t[k] - t[k - 1]
            Phi = np.array([[1.0, h], [0.0, 1.0]])
            Q = np.array([[q_v * h + q_a * h**3 / 3.0, q_a * h * h / 2.0], [q_a * h * h / 2.0, q_a * h]])
            xk = xk @ Phi.T
            Pk = Phi @ Pk @ Phi.T + Q
            Phis[k] = Phi
        xp[k], Pp[k] = xk, Pk
        s = Pk[0, 0] + r[k]
        gain = Pk[:, 0] / s
        xk = xk + (d[k] - xk[:, 0])[:, None] * gain[None, :]
        Pk = Pk - np.outer(gain, Pk[0, :])
        x[k], P[k] = xk, Pk
    xs, Ps = x.copy(), P.copy()
    for k in range(m - 2, -1, -1):
        C = P[k] @ Phis[k + 1].T @ np.linalg.inv(Pp[k + 1])
        xs[k] = x[k] + (xs[k + 1] - xp[k + 1]) @ C.T
        Ps[k] = P[k] + C @ (Ps[k + 1] - Pp[k + 1]) @ C.T
    return xs[:, :, 0], Ps[:, 0, 0]


def measured_velocity_variance(d: np.ndarray) -> float:
    """Variance (m²/s²) of the white part of ``d`` (M, 3) m/s sampled once per PHINS epoch: consecutive
    differences hold it twice (plus the strapdown's own increments, N_a² Δt_p ≈ (0.35 mm/s)² at
    5 Hz — a floor), read robustly (median absolute deviation of the differences, all axes)."""
    diffs = np.diff(d, axis=0).ravel()
    if diffs.size < 8:
        raise FusionError(f"the velocity blend needs at least 4 PHINS epochs, got {len(d)}")
    mad = float(np.median(np.abs(diffs - np.median(diffs))))
    return (1.4826 * mad) ** 2 / 2.0


def blend_velocity(inputs: FusionInputs, geometry: Geometry, noise: ImuNoise, outputs: dict[str, np.ndarray],
                   options: StrapdownOptions | None = None) -> dict[str, np.ndarray]:
    """``outputs`` (of :func:`fusion.filters.result.compute_outputs`, the Δv filter's) with
    ``v_mu_ned_mps``, ``v_adv_ned_mps`` and their 1σ replaced by the complementary blend (module
    docstring); the other columns are returned unchanged."""
    options = options or StrapdownOptions()
    t = inputs.t_s
    if len(t) < 3:
        return outputs
    v_c = outputs["v_mu_ned_mps"]
    v_s = strapdown_velocity(inputs, geometry, outputs["flex_tilt_rad"], outputs["accel_bias_mps2"])
    step = float(np.median(np.diff(t)))
    stride = max(1, int(round(1.0 / (options.phins_rate_hz * step))))
    rows = np.arange(0, len(t), stride)
    d = (v_c - v_s)[rows]
    var_dv = np.mean(outputs["sigma_dv_b_mps"][rows] ** 2, axis=1)
    r = measured_velocity_variance(d) + var_dv
    q_v = noise.accel_white_mps2_rthz**2 + (GRAVITY_MPS2 * noise.phins_attitude_rad) ** 2 / options.phins_rate_hz
    e, var_e = _smooth(t[rows], d, r, q_v, options.accel_error_walk_mps3_rthz**2)
    e_all = np.stack([np.interp(t, t[rows], e[:, i]) for i in range(3)], axis=1)
    var_all = np.interp(t, t[rows], var_e)
    v = v_s + e_all
    shift = v - v_c
    out = dict(outputs)
    out["v_mu_ned_mps"] = v
    out["v_adv_ned_mps"] = outputs["v_adv_ned_mps"] + shift
    sig_rot2 = np.maximum(outputs["sigma_v_adv_ned_mps"] ** 2 - outputs["sigma_v_mu_ned_mps"] ** 2, 0.0)
    out["sigma_v_mu_ned_mps"] = np.repeat(np.sqrt(var_all)[:, None], 3, axis=1)
    out["sigma_v_adv_ned_mps"] = np.sqrt(var_all[:, None] + sig_rot2)
    return out
