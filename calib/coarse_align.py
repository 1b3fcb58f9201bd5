"""Coarse alignment of the GX3 to the PHINS: from the config (eq. 1.1) or the two AHRS (eq. 1.2).

Conventions (DESIGN.md §3): ``q_b_to_mu`` maps body (FSD) coordinates to Microstrain ones,
``v_μ = R(q_b_to_mu) v_b``; attitudes ``q_b_to_w`` (PHINS, body → NED) and ``q_mu_to_w``
(GX3, μ → NED); scalar first, ``q ≡ −q``.

* Direct (report eq. 1.1): the mount in the config, ``q_b_to_mu = [0, −1/√2, 0, 1/√2]`` by
  default — the matrix mapping μx = −bz, μy = −by, μz = −bx. A 180° rotation: it is its own
  inverse, and the report's remark ``q2R([0;−.7071;0;.7071]) == q2R([0;.7071;0;−.7071])`` is
  ``q ≡ −q``.
* AHRS (report eq. 1.2): ``^μ_b q = ^w_μ q* ⊕ ^w_b q``, in polecal notation
  ``q_b_to_mu = q_w_to_mu ⊗ q_b_to_w`` (``R_bμ = R_μwᵀ R_bw``), per sample, averaged with
  scipy's ``Rotation.mean`` after rejecting outliers; the spread of the samples about the mean
  is reported as the uncertainty (one sample's; AHRS errors are correlated in time, so it is
  not divided by √N).
* Roll/pitch only (``heading_trusted=False``, a steel vehicle spoils the GX3 magnetometer):
  only the gravity direction is used, ``d_μ = R_wμ e_down`` and ``d_b = R_wb e_down`` with
  ``d_μ = R_bμ d_b``; it does not depend on either AHRS' heading. One gravity direction fixes
  two of the three mount angles; the rotation about the vertical is observable only when the
  vehicle attitude varies. When the spread of ``d_b`` (RMS angle about its mean) reaches
  ``min_tilt_spread_deg`` the mount is the Wahba solution over all pairs
  (``Rotation.align_vectors``); otherwise it is the nominal mount corrected by the shortest
  rotation that brings the nominal ``R_bμ d̄_b`` onto ``d̄_μ`` — the rotation about the vertical
  (``unobserved_axis_mu``) stays that of the nominal mount.

The GX3 orientation matrix (0xC5/0xC8/0xCC, MIP 0x09) is ``M = R_wμ``, ``v_μ = M v_NED``
(reference/gx3.md §1.2, checked on a real frame): :func:`q_mu_to_w_from_matrix` turns it into
``q_mu_to_w``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from calib import frames
from calib.config import Config
from calib.errors import CalibrationError

__all__ = [
    "CoarseOptions",
    "CoarseResult",
    "angle_between_deg",
    "coarse_from_ahrs",
    "coarse_from_config",
    "q_mu_to_w_from_matrix",
    "resample_attitude",
]

DOWN = np.array([0.0, 0.0, 1.0])
MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class CoarseOptions:
    """Tuning of :func:`coarse_from_ahrs`.

    reject_sigmas : samples further from the mean than this many robust σ (MAD) are dropped.
    reject_floor_deg : ... but never those within this angle (deg) of the mean.
    min_tilt_spread_deg : roll/pitch only — least RMS spread of the body gravity directions
        (deg) for the rotation about the vertical to be solved from the data.
    """

    reject_sigmas: float = 5.0
    reject_floor_deg: float = 0.05
    min_tilt_spread_deg: float = 3.0

    def __post_init__(self):
        for name in ("reject_sigmas", "reject_floor_deg", "min_tilt_spread_deg"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise CalibrationError(f"coarse-alignment option {name} must be a positive number, "
                                       f"got {value!r}")


@dataclass(frozen=True)
class CoarseResult:
    """AHRS-based coarse mount.

    q_b_to_mu : (4,) scalar first, ``w ≥ 0``. method : ``ahrs`` (eq. 1.2), ``tilt-wahba``
    (gravity directions over varied attitudes) or ``tilt+nominal-heading``. heading_trusted :
    as requested. samples_used, samples_rejected : counts. scatter_deg : (3,) deg, per body
    axis spread of the per-sample mounts ``e_k = Log(R_estᵀ R_k)`` (``ahrs`` only, else None).
    scatter_rms_deg : deg, RMS angle of the samples about the estimate (for the tilt methods:
    of ``R d_b`` from ``d_μ``). tilt_spread_deg : deg, RMS angle of the body gravity directions
    about their mean. unobserved_axis_mu : (3,) unit vector in μ about which the rotation was
    taken from the nominal mount (``tilt+nominal-heading``), else None. angle_from_nominal_deg :
    deg, to the nominal mount when one was given. message : one line for the user.
    """

    q_b_to_mu: np.ndarray
    method: str
    heading_trusted: bool
    samples_used: int
    samples_rejected: int
    scatter_deg: np.ndarray | None
    scatter_rms_deg: float
    tilt_spread_deg: float
    unobserved_axis_mu: np.ndarray | None
    angle_from_nominal_deg: float | None
    message: str

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        def vec(v):
            return None if v is None else [float(x) for x in v]

        return {"q_b_to_mu": vec(self.q_b_to_mu), "method": self.method,
                "heading_trusted": bool(self.heading_trusted), "samples_used": int(self.samples_used),
                "samples_rejected": int(self.samples_rejected), "scatter_deg": vec(self.scatter_deg),
                "scatter_rms_deg": float(self.scatter_rms_deg),
                "tilt_spread_deg": float(self.tilt_spread_deg),
                "unobserved_axis_mu": vec(self.unobserved_axis_mu),
                "angle_from_nominal_deg": None if self.angle_from_nominal_deg is None
                else float(self.angle_from_nominal_deg),
                "message": self.message}


def coarse_from_config(config: Config) -> np.ndarray:
    """Direct coarse mount ``q_b_to_mu`` (4,) from the config (report eq. 1.1), ``w ≥ 0``."""
    return frames.canonical(config.microstrain.q_b_to_mu)


def angle_between_deg(q1, q2) -> float:
    """Angle (deg, [0, 180]) of the rotation between two quaternions (4,); ``q ≡ −q``."""
    return float(np.degrees(frames.angle_between(_unit_quats(q1, "q1", 1)[0], _unit_quats(q2, "q2", 1)[0])))


def q_mu_to_w_from_matrix(M) -> np.ndarray:
    """``q_mu_to_w`` (N, 4) of GX3 orientation matrices ``M`` (N, 3, 3) or (3, 3), ``v_μ = M v_NED``.

    ``M = R_wμ``, so ``q_mu_to_w`` is the quaternion of ``Mᵀ``. Matrices printed to a few
    digits are re-orthonormalised; one further than 0.01 from orthonormal (or with
    determinant −1) raises :class:`CalibrationError`.
    """
    M = np.asarray(M, dtype=float)
    if M.shape[-2:] != (3, 3) or M.ndim not in (2, 3):
        raise CalibrationError(f"orientation matrices must have shape (N, 3, 3) or (3, 3), got {M.shape}")
    M = M.reshape(-1, 3, 3)
    if not np.isfinite(M).all():
        bad = int(np.flatnonzero(~np.isfinite(M).all(axis=(1, 2)))[0])
        raise CalibrationError(f"orientation matrix {bad} is not finite")
    error = np.abs(np.einsum("nji,njk->nik", M, M) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(M)
    bad = np.flatnonzero((error > 0.01) | (det < 0.0))
    if bad.size:
        raise CalibrationError(f"orientation matrix {int(bad[0])} is not a rotation (|MᵀM − I| = "
                               f"{error[bad[0]]:.3g}, det = {det[bad[0]]:.3g})")
    return frames.matrix_to_quat(np.transpose(M, (0, 2, 1)))


def resample_attitude(t_s, q_a_to_b, t_new) -> np.ndarray:
    """Attitudes (K, 4) at times ``t_new`` (K,) s by slerp between samples ``t_s`` (N,), ``q_a_to_b`` (N, 4).

    ``t_new`` must lie within ``[t_s[0], t_s[-1]]``.
    """
    t = np.asarray(t_s, dtype=float)
    t_new = np.asarray(t_new, dtype=float)
    if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0.0) or not np.isfinite(t).all():
        raise CalibrationError("attitude times must be a finite, strictly increasing 1-D array "
                               "of ≥ 2 samples")
    q = _unit_quats(q_a_to_b, "attitudes", t.size)
    if t_new.ndim != 1 or not np.isfinite(t_new).all():
        raise CalibrationError("resampling times must be a finite 1-D array")
    if t_new.size and (t_new.min() < t[0] or t_new.max() > t[-1]):
        raise CalibrationError(f"resampling times [{t_new.min():.3f}, {t_new.max():.3f}] s reach outside the "
                               f"attitude samples [{t[0]:.3f}, {t[-1]:.3f}] s")
    slerp = Slerp(t, Rotation.from_quat(q, scalar_first=True))
    return frames.canonical(slerp(t_new).as_quat(scalar_first=True))


def _unit_quats(q, name: str, n: int | None) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    q = q.reshape(1, 4) if q.shape == (4,) else q
    if q.ndim != 2 or q.shape[1] != 4 or (n is not None and q.shape[0] != n):
        want = f"({n}, 4)" if n is not None else "(N, 4)"
        raise CalibrationError(f"{name} must have shape {want}, got {np.shape(q)}")
    if q.shape[0] == 0:
        raise CalibrationError(f"{name} is empty")
    if not np.isfinite(q).all():
        raise CalibrationError(f"{name}[{int(np.flatnonzero(~np.isfinite(q).all(axis=1))[0])}] is not finite")
    norms = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > 0.01)
    if bad.size:
        raise CalibrationError(f"{name}[{int(bad[0])}] = {q[bad[0]].tolist()} is not a unit quaternion")
    return q / norms[:, None]


def _inliers(angles_rad: np.ndarray, options: CoarseOptions) -> np.ndarray:
    sigma = MAD_TO_SIGMA * np.median(np.abs(angles_rad))
    return angles_rad <= max(options.reject_sigmas * sigma, np.radians(options.reject_floor_deg))


def _shortest_arc(u: np.ndarray, v: np.ndarray) -> Rotation:
    """Smallest rotation taking unit vector ``u`` to unit vector ``v``."""
    axis = np.cross(u, v)
    angle = np.arctan2(np.linalg.norm(axis), u @ v)
    if angle > np.pi - 1e-6:
        raise CalibrationError("the nominal mount puts gravity upside down in μ compared with the GX3 AHRS: "
                               "check the config mount_q_b_to_mu")
    n = np.linalg.norm(axis)
    return Rotation.from_rotvec(axis / n * angle if n > 0.0 else np.zeros(3))


def coarse_from_ahrs(q_mu_to_w, q_b_to_w, *, heading_trusted: bool = True, q_b_to_mu_nominal=None,
                     options: CoarseOptions | None = None) -> CoarseResult:
    """AHRS-based coarse mount (report eq. 1.2 and its roll/pitch-only variant; module notes).

    Parameters
    ----------
    q_mu_to_w : (N, 4) GX3 attitude μ → NED, scalar first (from the orientation matrix via
        :func:`q_mu_to_w_from_matrix`).
    q_b_to_w : (N, 4) PHINS attitude body → NED at the same times (:func:`resample_attitude`).
        Only samples where the GX3 sits in its mount belong here (no hand rotations).
    heading_trusted : use the GX3 heading (False: gravity direction only).
    q_b_to_mu_nominal : (4,) nominal mount (:func:`coarse_from_config`); needed by the
        roll/pitch-only variant when the attitude does not vary enough; gives
        ``angle_from_nominal_deg``.
    options : :class:`CoarseOptions`.
    """
    options = options or CoarseOptions()
    q_mu = _unit_quats(q_mu_to_w, "q_mu_to_w", None)
    q_b = _unit_quats(q_b_to_w, "q_b_to_w", q_mu.shape[0])
    nominal = None if q_b_to_mu_nominal is None else Rotation.from_quat(
        _unit_quats(q_b_to_mu_nominal, "q_b_to_mu_nominal", 1)[0], scalar_first=True)
    rot_mu = Rotation.from_quat(q_mu, scalar_first=True)
    rot_b = Rotation.from_quat(q_b, scalar_first=True)
    d_b = rot_b.inv().apply(DOWN)  # gravity direction in b: R_wb e_down
    d_mu = rot_mu.inv().apply(DOWN)  # in μ: R_wμ e_down
    mean_b = d_b.mean(axis=0)
    mean_b /= np.linalg.norm(mean_b)
    spread = float(np.degrees(np.sqrt(np.mean(np.arccos(np.clip(d_b @ mean_b, -1.0, 1.0)) ** 2))))
    if heading_trusted:
        return _full(rot_mu, rot_b, nominal, spread, options)
    return _tilt(d_mu, d_b, nominal, spread, options)


def _full(rot_mu, rot_b, nominal, spread, options) -> CoarseResult:
    samples = rot_mu.inv() * rot_b  # R_bμ,k = R_wμ,k R_bw,k  (eq. 1.2)
    keep = np.ones(len(samples), dtype=bool)
    for _ in range(2):
        mean = samples[keep].mean()
        keep = _inliers((mean.inv() * samples).magnitude(), options)
    mean = samples[keep].mean()
    e = (mean.inv() * samples[keep]).as_rotvec()  # body frame: R_k = R_est Exp(e_k)
    q = frames.canonical(mean.as_quat(scalar_first=True))
    angle = None if nominal is None else float(np.degrees((nominal.inv() * mean).magnitude()))
    rms = float(np.degrees(np.sqrt(np.mean(np.sum(e**2, axis=1)))))
    message = (f"AHRS coarse mount from {int(keep.sum())} samples (scatter {rms:.3f}° RMS)"
               + ("" if angle is None else f", {angle:.2f}° from the nominal mount"))
    return CoarseResult(q, "ahrs", True, int(keep.sum()), int((~keep).sum()), np.degrees(e.std(axis=0)), rms,
                        spread, None, angle, message)


def _tilt(d_mu, d_b, nominal, spread, options) -> CoarseResult:
    keep = np.ones(d_b.shape[0], dtype=bool)
    wahba = spread >= options.min_tilt_spread_deg
    if not wahba and nominal is None:
        raise CalibrationError(
            f"roll/pitch-only coarse alignment: the vehicle attitude varied by only {spread:.2f}° RMS (need "
            f"{options.min_tilt_spread_deg:g}°) so the rotation about the vertical is unobservable; give the "
            f"nominal mount (q_b_to_mu_nominal) to take it from there")
    for _ in range(3):
        if wahba:
            rot, _ = Rotation.align_vectors(d_mu[keep], d_b[keep])
        else:
            mean_mu = d_mu[keep].mean(axis=0)
            mean_nom = nominal.apply(d_b[keep].mean(axis=0))
            arc = _shortest_arc(mean_nom / np.linalg.norm(mean_nom), mean_mu / np.linalg.norm(mean_mu))
            rot = arc * nominal
        residual = np.arccos(np.clip(np.sum(rot.apply(d_b) * d_mu, axis=1), -1.0, 1.0))
        keep = _inliers(residual, options)
    rms = float(np.degrees(np.sqrt(np.mean(residual[keep] ** 2))))
    q = frames.canonical(rot.as_quat(scalar_first=True))
    angle = None if nominal is None else float(np.degrees((nominal.inv() * rot).magnitude()))
    vertical = None
    if wahba:
        method = "tilt-wahba"
        how = f"gravity directions over {spread:.1f}° RMS of attitude change"
    else:
        method = "tilt+nominal-heading"
        vertical = d_mu[keep].mean(axis=0)
        vertical /= np.linalg.norm(vertical)
        how = "gravity direction; rotation about the vertical from the nominal mount (vehicle not tilted)"
    message = (f"roll/pitch-only coarse mount from {int(keep.sum())} samples ({how}; scatter {rms:.3f}° RMS)"
               + ("" if angle is None else f", {angle:.2f}° from the nominal mount"))
    return CoarseResult(q, method, False, int(keep.sum()), int((~keep).sum()), None, rms, spread, vertical,
                        angle, message)
