"""Ocean current from the ADV and the fused head motion (issue 6 §3).

The ADV measures the water velocity relative to its sample volume in its own XYZ frame, so in
NED (DESIGN.md §3)

    c = v_adv,w + R_adv→w u_measured,   R_adv→w = R_bw Exp(δθ) R_adv→b

with ``v_adv,w`` and the flex tilt ``δθ`` from the fusion result (the head sits on the same
pole as the Microstrain). The fusion outputs are on the GX3 grid; they are interpolated to
the ADV times with cubic splines (the head moves at the flex frequency; linear interpolation
of a 5 Hz motion sampled at 100 Hz would be 1 % off).

Uncertainty per axis: ``σ² = σ_head² + σ_adv²`` (σ_head from the fusion, σ_adv the ADV's own
noise, white). Averages over consecutive bins of 1 s and 60 s (:func:`bin_average`): the mean,
its uncertainty ``sqrt(σ_adv²/n + mean(σ_head²)/n_eff)`` — the ADV noise averages down over the
``n`` samples, the head-velocity error (the filter's, correlated over about
``head_correlation_s``) only over ``n_eff = clip(T_bin/head_correlation_s, 1, n)`` — the sample
standard deviation (turbulence and noise) and the count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from acq.samples import AdvSamples
from fusion.errors import FusionError
from fusion.filters.result import FusionResult
from fusion.rowwise import matvec, quat_matrix, rotvec_matrix, slerp

__all__ = ["BinAverage", "CurrentResult", "bin_average", "current_ned"]


@dataclass(frozen=True)
class BinAverage:
    """Averages over consecutive bins of ``width_s``: bin centre ``t_s`` (B,), ``mean_mps`` (B, 3),
    ``sigma_mps`` (B, 3) uncertainty of the mean, ``std_mps`` (B, 3) spread, ``count`` (B,), and
    ``stamp_s`` (B,), the time a bin is logged at: the later of its start and its first sample
    (s) — on the whole second or minute for a full bin, never before the data it holds (None
    when not known: the bin centre is used)."""

    width_s: float
    t_s: np.ndarray
    mean_mps: np.ndarray
    sigma_mps: np.ndarray
    std_mps: np.ndarray
    count: np.ndarray
    stamp_s: np.ndarray | None = None


@dataclass(frozen=True)
class CurrentResult:
    """Current per ADV sample — ``t_s`` (M,), ``current_ned_mps`` (M, 3), ``sigma_current_ned_mps``
    (M, 3), the head velocity used ``v_adv_ned_mps`` (M, 3) — and the 1 s and 1 min averages."""

    t_s: np.ndarray
    current_ned_mps: np.ndarray
    sigma_current_ned_mps: np.ndarray
    v_adv_ned_mps: np.ndarray
    avg_1s: BinAverage
    avg_1min: BinAverage


def bin_average(t_s: np.ndarray, values: np.ndarray, sigma_head: np.ndarray, sigma_adv: float,
                width_s: float, head_correlation_s: float = 2.0) -> BinAverage:
    """Bin averages (module docstring) of ``values`` (M, 3) at ``t_s`` (M,) over bins ``[k w, (k+1) w)``."""
    if not width_s > 0.0:
        raise FusionError(f"averaging width must be positive, got {width_s!r}")
    k = np.floor(t_s / width_s).astype(np.int64)
    keys, start, count = np.unique(k, return_index=True, return_counts=True)
    mean = np.add.reduceat(values, start, axis=0) / count[:, None]
    sq = np.add.reduceat(values**2, start, axis=0) / count[:, None]
    spread = np.sqrt(np.maximum(sq - mean**2, 0.0) * (count / np.maximum(count - 1, 1))[:, None])
    head2 = np.add.reduceat(sigma_head**2, start, axis=0) / count[:, None]
    n_eff = np.clip(width_s / head_correlation_s, 1.0, count)[:, None]
    sigma = np.sqrt(sigma_adv**2 / count[:, None] + head2 / n_eff)
    stamp = np.maximum(keys * width_s, t_s[start])
    return BinAverage(width_s, (keys + 0.5) * width_s, mean, sigma, spread, count, stamp)


def current_ned(fusion: FusionResult, q_b_to_w: np.ndarray, adv: AdvSamples, q_b_to_adv: np.ndarray, *,
                adv_noise_mps: float = 0.01, head_correlation_s: float = 2.0) -> CurrentResult:
    """Current (module docstring) at the ADV samples within the fusion result's time span.

    fusion : fusion result on the GX3 grid (v_adv_ned_mps, its 1σ, flex_tilt_rad).
    q_b_to_w : (N, 4) vehicle attitude at the fusion samples (``FusionInputs.q_b_to_w``).
    adv : ADV samples, ``t_s`` on the same (PHINS) clock. q_b_to_adv : (4,) probe mount.
    adv_noise_mps : ADV velocity noise, RMS per axis. head_correlation_s : correlation time of the
    head-velocity error (averaging, module docstring).
    """
    t_f = fusion.t_s
    if len(t_f) < 4 or len(q_b_to_w) != len(t_f):
        raise FusionError(f"need ≥ 4 fusion samples with one attitude each (got {len(t_f)} and {len(q_b_to_w)})")
    t_a = np.asarray(adv.t_s, dtype=float)
    keep = (t_a >= t_f[0]) & (t_a <= t_f[-1])
    if not np.any(keep):
        raise FusionError(f"no ADV sample within the fusion time span {t_f[0]:.3f}…{t_f[-1]:.3f} s")
    t = t_a[keep]
    v_head = CubicSpline(t_f, fusion.v_adv_ned_mps, axis=0)(t)
    sig_head = np.sqrt(np.maximum(CubicSpline(t_f, fusion.sigma_v_adv_ned_mps**2, axis=0)(t), 0.0))
    tilt = CubicSpline(t_f, fusion.flex_tilt_rad, axis=0)(t)
    attitude = slerp(t_f, q_b_to_w, t)
    R_adv_b = quat_matrix(np.asarray(q_b_to_adv, dtype=float)[None])[0].T
    R_adv_w = quat_matrix(attitude) @ rotvec_matrix(tilt) @ R_adv_b
    c = v_head + matvec(R_adv_w, np.asarray(adv.vel_xyz_mps, dtype=float)[keep])
    sigma = np.sqrt(sig_head**2 + adv_noise_mps**2)
    return CurrentResult(t, c, sigma, v_head,
                         bin_average(t, c, sig_head, adv_noise_mps, 1.0, head_correlation_s),
                         bin_average(t, c, sig_head, adv_noise_mps, 60.0, head_correlation_s))
