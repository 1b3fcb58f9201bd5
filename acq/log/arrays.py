"""A log's raw channels → sample arrays on one disciplined time base, for offline commands.

This is the raw-channel contract of DESIGN.md §7 at work: only ``/<device>/raw`` is read, in one
pass over the file; the GX3 and PHINS reads are decoded by the vectorised batch decoders of
:mod:`acq.log.windows`, which give exactly the samples, values and device times of the device
streams of :mod:`acq.device.streams` fed read by read as the live logger did
(``load_log_arrays(..., batch=False)`` runs those streams), the ADV's reads are batch-decoded
(:mod:`acq.nortek.adv_decode`, device time = unwrapped ensemble count / sampling rate), and the
whole record's clock is disciplined offline (:func:`acq.clock.discipline.discipline_offline`,
two-sided lower envelope) so every sample gets the best estimate of its host time. Times are
seconds since the Unix epoch on the host's clock (the log's time base), so GX3, PHINS and ADV
samples are comparable.

The table → sample conversions (:func:`gx3_from_table`, :func:`phins_from_table`,
:func:`adv_samples`, :func:`disciplined`) are shared with the windowed reader
:mod:`acq.log.windows`, which gives the same samples a few minutes at a time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from acq.clock.discipline import discipline_offline
from acq.errors import LogFileError
from acq.log.reader import open_log
from acq.nortek.adv_decode import AdvRows
from acq.samples import AdvSamples, ImuSamples, NavSamples

__all__ = ["GX3_KEYS", "PHINS_KEYS", "LogArrays", "adv_samples", "disciplined", "gx3_from_table", "gx3_table",
           "is_gx3_sample", "is_phins_sample", "load_log_arrays", "phins_from_table", "phins_table"]


@dataclass(frozen=True)
class LogArrays:
    """Samples of a log. ``gx3`` / ``phins`` / ``adv`` are None when the log has no such channel.

    ``phins_has_rates`` says whether the PHINS sent body rates (Std Bin or HSATIT); if not,
    ``phins.rates_b_radps`` is NaN and rates must come from attitude (report eq. 1.5).
    ``adv`` holds the velocity records whose velocity is in probe XYZ (:mod:`acq.nortek.adv_decode`:
    ENU records, and beam ones before a head configuration, are left out; None if none is).
    """

    path: str
    gx3: ImuSamples | None
    phins: NavSamples | None
    phins_has_rates: bool
    adv: AdvSamples | None = None


def disciplined(host: np.ndarray, dev: np.ndarray) -> np.ndarray:
    """Disciplined times (N,) s of samples with host times ``host`` and device times ``dev`` (N,) s;
    host times when some sample has no device time (NaN)."""
    if host.size == 0 or np.isnan(dev).any():
        return host  # no device clock on some samples: host time is all there is
    return discipline_offline(dev, host).t_s


def _column(payloads: list[dict], key: str, width: int | None = None) -> np.ndarray:
    fill = np.full(width, np.nan) if width else np.nan
    return np.array([fill if p.get(key) is None else p[key] for p in payloads], dtype=float)


def is_gx3_sample(payload: dict) -> bool:
    """Whether a GX3 stream payload is an inertial sample (not a reply)."""
    return "gyro_radps" in payload


def is_phins_sample(payload: dict) -> bool:
    """Whether a PHINS stream payload is a navigation epoch with attitude."""
    return "roll_rad" in payload and "heading_rad" in payload


GX3_KEYS = ("ticks", "gyro_radps", "accel_mps2", "mag_gauss", "has_mag", "orientation_matrix", "has_matrix")
"""Columns of a GX3 sample table (:func:`gx3_table`, :func:`gx3_from_table`)."""
PHINS_KEYS = ("utc_s", "has_utc", "roll_rad", "pitch_rad", "heading_rad", "rates_b_radps", "vel_ned_mps",
              "accel_b_mps2", "lat_deg", "lon_deg", "depth_m", "stdbin")
"""Columns of a PHINS epoch table (:func:`phins_table`, :func:`phins_from_table`)."""


def _present(payloads: list[dict], key: str) -> np.ndarray:
    return np.array([key in p for p in payloads], dtype=bool)


def gx3_table(payloads: list[dict]) -> dict[str, np.ndarray]:
    """The columns :data:`GX3_KEYS` of GX3 stream payloads (inertial samples only): ``ticks`` (N,)
    (0 if absent), ``gyro_radps``, ``accel_mps2``, ``mag_gauss`` (N, 3) (NaN if absent),
    ``orientation_matrix`` (N, 3, 3) (NaN if absent), ``has_mag``, ``has_matrix`` (N,) bool."""
    n = len(payloads)
    return {"ticks": np.array([p.get("ticks", 0) for p in payloads], dtype=np.int64),
            "gyro_radps": _column(payloads, "gyro_radps", 3).reshape(n, 3),
            "accel_mps2": _column(payloads, "accel_mps2", 3).reshape(n, 3),
            "mag_gauss": _column(payloads, "mag_gauss", 3).reshape(n, 3), "has_mag": _present(payloads, "mag_gauss"),
            "orientation_matrix": np.array([np.full((3, 3), np.nan) if p.get("orientation_matrix") is None
                                            else p["orientation_matrix"] for p in payloads],
                                           dtype=float).reshape(n, 3, 3),
            "has_matrix": _present(payloads, "orientation_matrix")}


def gx3_from_table(t: np.ndarray, table: dict[str, np.ndarray], orientation: bool = True) -> ImuSamples:
    """GX3 samples at times ``t`` (N,) s from a :func:`gx3_table` (or the batch decoders' equal one):
    ``mag_gauss`` if the first sample has one, ``q_mu_to_w`` if every sample has a matrix (and
    ``orientation``)."""
    n = len(t)
    q = None
    if orientation and n and table["has_matrix"].all():
        from scipy.spatial.transform import Rotation

        M = table["orientation_matrix"]  # v_μ = M·v_NED: M = R_w→μ
        q = Rotation.from_matrix(np.transpose(M, (0, 2, 1))).as_quat(scalar_first=True)
    mag = table["mag_gauss"] if n and table["has_mag"][0] else None
    return ImuSamples(t_s=t, ticks=table["ticks"], gyro_radps=table["gyro_radps"], accel_mps2=table["accel_mps2"],
                      mag_gauss=mag, q_mu_to_w=q)


def phins_table(payloads: list[dict]) -> dict[str, np.ndarray]:
    """The columns :data:`PHINS_KEYS` of PHINS epoch payloads: vectors (N, 3), scalars (N,), NaN
    where a payload lacks the key; ``has_utc`` and ``stdbin`` (a Std Bin epoch, not NMEA) (N,) bool."""
    n = len(payloads)
    out = {k: _column(payloads, k) for k in ("utc_s", "roll_rad", "pitch_rad", "heading_rad", "lat_deg",
                                               "lon_deg", "depth_m")}
    out.update((k, _column(payloads, k, 3).reshape(n, 3)) for k in ("rates_b_radps", "vel_ned_mps", "accel_b_mps2"))
    out["has_utc"] = _present(payloads, "utc_s")
    out["stdbin"] = np.array([p.get("source") == "stdbin" for p in payloads], dtype=bool)
    return out


def phins_from_table(t: np.ndarray, table: dict[str, np.ndarray]) -> tuple[NavSamples, bool]:
    """PHINS epochs at times ``t`` (N,) s from a :func:`phins_table`, and whether all carry body rates
    (``utc_s`` is ``t`` when the first epoch has no UTC)."""
    utc = table["utc_s"] if len(t) and table["has_utc"][0] else t
    rates = table["rates_b_radps"]
    nav = NavSamples(t_s=t, utc_s=utc, roll_rad=table["roll_rad"], pitch_rad=table["pitch_rad"],
                     heading_rad=table["heading_rad"], rates_b_radps=rates, vel_ned_mps=table["vel_ned_mps"],
                     accel_b_mps2=table["accel_b_mps2"], lat_deg=table["lat_deg"], lon_deg=table["lon_deg"],
                     depth_m=table["depth_m"])
    return nav, bool(np.isfinite(rates).all()) and len(t) > 0


def adv_samples(t: np.ndarray, rows: AdvRows) -> AdvSamples:
    """ADV samples at times ``t`` (M,) s from decoded rows (rows without a probe-XYZ velocity
    must have been dropped by the caller)."""
    return AdvSamples(t_s=t, vel_xyz_mps=rows.vel_xyz_mps, correlation_pct=rows.corr_pct,
                      pressure_dbar=rows.pressure_dbar)


def load_log_arrays(path, *, gx3: str | None = "gx3", phins: str | None = "phins", adv: str | None = "adv",
                    adv_settings: dict | None = None, progress: Callable[[float], None] | None = None,
                    orientation: bool = True, batch: bool = True) -> LogArrays:
    """Decode and discipline the GX3, PHINS and ADV raw channels of the log at ``path``, in one pass.

    gx3, phins, adv : device names (topics ``/<name>/raw``); None leaves that channel unread (its
    field None). adv_settings : the Vector's ``fs_hz`` and ``coord_system`` until its own
    configuration is seen (:class:`acq.nortek.adv_decode.AdvDecoder`). progress : called now and then
    with the fraction (0–1) of the raw messages read. orientation : convert the GX3 orientation
    matrices to ``q_mu_to_w`` (the costliest column; alignment by rates does not need it). batch :
    the vectorised decoders (default) or the live streams read by read — the same samples
    (:func:`acq.log.windows.read_channels`).
    """
    from acq.log.windows import read_channels  # windows builds on this module's conversions

    info = open_log(path)  # a clear error for a missing, foreign or truncated file
    if not any(f"/{d}/raw" in info.topics for d in (gx3, phins) if d):
        raise LogFileError(f"{path}: neither /{gx3}/raw nor /{phins}/raw is in this log")
    channels = read_channels(path, info, {"gx3": gx3, "phins": phins, "adv": adv}, batch=batch,
                             adv_settings=adv_settings, progress=progress)
    samples = {kind: (disciplined(host, dev), table) for kind, (host, dev, table) in channels.items() if len(host)}
    imu = gx3_from_table(*samples["gx3"], orientation) if "gx3" in samples else None
    nav, has_rates = phins_from_table(*samples["phins"]) if "phins" in samples else (None, False)
    vel = adv_samples(samples["adv"][0], AdvRows(**samples["adv"][1])) if "adv" in samples else None
    return LogArrays(str(path), imu, nav, has_rates, vel)
