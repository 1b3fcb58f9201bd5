"""Baseline motion-delta estimators to compare the filters against (issue 6 §2 "Must show").

* :func:`no_correction` — Δv_b = 0 (the rigid-body prediction of report eq. 2.4 alone);
* :func:`gyro_only` — the gyro motion delta, report eq. 2.1–2.3 with the pivot lever arm and
  the alignment's gyro bias (:func:`fusion.model.deltas.gyro_delta_v`);
* :func:`accel_only` — the accelerometer motion delta integrated from zero with the prior
  accelerometer bias (:func:`fusion.model.deltas.accel_delta_v`) — it drifts without bound;
* :func:`dolfyn_delta_v` — dolfyn's ``correct_motion`` (lkilcher/dolfyn ``dolfyn/adv/motion.py``,
  reference/anchors.md §1.2) applied to the pole: the translational head velocity from the
  accelerometer high-passed, integrated and high-passed again (:func:`dolfyn_velacc`), plus
  the rotational part ω × (vector from the IMU to the point) (:func:`dolfyn_velrot`).

dolfyn assumes no low-frequency motion (a mooring) and says that on a moving base the
low-frequency part must come from another source and be removed separately; here that source
is the PHINS: the accelerometer signal is the Microstrain's earth-frame acceleration *minus*
the rigid-body acceleration the PHINS predicts at ``l``, which is exactly d/dt (R_bw Δv_b)
(:mod:`fusion.model.deltas`). The IMU orientation dolfyn takes from the instrument's own AHRS is here
the PHINS attitude with the alignment mount.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.signal import butter, filtfilt

from fusion.errors import FusionError
from fusion.model.deltas import accel_delta_v, accel_delta_v_rate, gyro_delta_v
from fusion.model.inputs import FusionInputs, Geometry
from fusion.rowwise import cross, matvec, matvec_t, quat_matrix

__all__ = ["DOLFYN_ACCEL_FILTFREQ_HZ", "accel_only", "dolfyn_delta_v", "dolfyn_velacc", "dolfyn_velrot",
           "gyro_only", "no_correction"]

DOLFYN_ACCEL_FILTFREQ_HZ = 0.03
"""dolfyn's default ``accel_filtfreq`` (its velocity filter defaults to a third of it)."""


def no_correction(inputs: FusionInputs) -> np.ndarray:
    """Δv_b = 0 (N, 3) m/s."""
    return np.zeros((len(inputs), 3))


def gyro_only(inputs: FusionInputs, geometry: Geometry) -> np.ndarray:
    """Gyro motion delta (N, 3) m/s, b, with the geometry's bias prior and pivot (and earth rate
    when it has a latitude)."""
    return gyro_delta_v(inputs.omega_mu_radps, inputs.omega_b_radps, geometry, R_bw=quat_matrix(inputs.q_b_to_w))


def accel_only(inputs: FusionInputs, geometry: Geometry) -> np.ndarray:
    """Accelerometer motion delta (N, 3) m/s, b, integrated from Δv = 0 with the bias prior, no flex tilt."""
    return accel_delta_v(inputs, geometry)


def _sample_rate(t_s: np.ndarray) -> float:
    dt = np.diff(t_s)
    if len(dt) < 10:
        raise FusionError(f"dolfyn-style filtering needs at least 11 samples, got {len(t_s)}")
    step = float(np.median(dt))
    if np.max(np.abs(dt - step)) > 0.25 * step:
        raise FusionError("dolfyn-style filtering needs uniformly sampled data (a gap or jump in t_s)")
    return 1.0 / step


def dolfyn_velacc(accel_earth: np.ndarray, fs_hz: float, accel_filtfreq: float = DOLFYN_ACCEL_FILTFREQ_HZ,
                  vel_filtfreq: float | None = None) -> np.ndarray:
    """dolfyn's translational velocity ``velacc`` (N, 3) m/s from earth-frame acceleration (N, 3) m/s².

    As ``CalcMotion.calc_velacc``: subtract a first-order Butterworth low-pass run forward and
    backward (``filtfilt``) at ``accel_filtfreq`` — or the mean when it is 0 — integrate with the
    cumulative trapezoid from zero, then subtract a second-order Butterworth ``filtfilt``
    low-pass at ``vel_filtfreq`` (default ``accel_filtfreq / 3``; none when 0).
    """
    acc = np.asarray(accel_earth, dtype=float)
    if acc.ndim != 2 or acc.shape[1] != 3 or len(acc) < 10:
        raise FusionError(f"accel_earth must have shape (N ≥ 10, 3), got {acc.shape}")
    if vel_filtfreq is None:
        vel_filtfreq = accel_filtfreq / 3.0
    nyquist = fs_hz / 2.0
    if not (0.0 <= accel_filtfreq < nyquist and 0.0 <= vel_filtfreq < nyquist):
        raise FusionError(f"dolfyn filter frequencies must be in [0, {nyquist} Hz), got {accel_filtfreq}, "
                          f"{vel_filtfreq}")
    if accel_filtfreq == 0.0:
        low = np.broadcast_to(acc.mean(axis=0), acc.shape)
    else:
        b, a = butter(1, accel_filtfreq / nyquist)
        low = filtfilt(b, a, acc, axis=0)
    vel = cumulative_trapezoid(acc - low, dx=1.0 / fs_hz, axis=0, initial=0.0)
    if vel_filtfreq > 0.0:
        b, a = butter(2, vel_filtfreq / nyquist)
        vel = vel - filtfilt(b, a, vel, axis=0)
    return vel


def dolfyn_velrot(angrt: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """dolfyn's rotational velocity ``velrot = ω × vec`` (N, 3) of a point at ``vec`` (3,) m from the IMU,
    both in the instrument's frame (``CalcMotion.calc_velrot``)."""
    return cross(np.asarray(angrt, dtype=float), np.asarray(vec, dtype=float))


def dolfyn_delta_v(inputs: FusionInputs, geometry: Geometry, point_b: np.ndarray | None = None, *,
                   accel_filtfreq: float = DOLFYN_ACCEL_FILTFREQ_HZ, vel_filtfreq: float | None = None) -> np.ndarray:
    """dolfyn-style motion delta (N, 3) m/s, b, of the pole point ``point_b`` (default: the Microstrain, ``l``).

    Translational part: :func:`dolfyn_velacc` of ``R_bw (R_μb (f̃_μ − b_a) − f_b − α_b × l −
    ω_b × (ω_b × l))`` (the Microstrain's earth-frame acceleration relative to the PHINS
    rigid-body prediction), back in b. Rotational part (dolfyn's ``velrot``): the pole's angular
    rate relative to the vehicle, ``R_μb ω̃_μ − ω_b`` (bias removed), crossed with the vector from
    the Microstrain to the point.
    """
    fs = _sample_rate(inputs.t_s)
    R_bw = quat_matrix(inputs.q_b_to_w)
    rate = accel_delta_v_rate(inputs.f_mu_mps2, inputs.f_b_mps2, inputs.omega_b_radps, inputs.alpha_b_radps2,
                              geometry)
    dv = matvec_t(R_bw, dolfyn_velacc(matvec(R_bw, rate), fs, accel_filtfreq, vel_filtfreq))
    if point_b is not None:
        rel = (inputs.omega_mu_radps - geometry.gyro_bias_radps) @ geometry.R_mu_b.T - inputs.omega_b_radps
        dv = dv + dolfyn_velrot(rel, np.asarray(point_b, dtype=float) - geometry.lever_arm_m)
    return dv
