"""A log's raw channels → sample arrays on one disciplined time base, for offline commands.

This is the raw-channel contract of DESIGN.md §7 at work: only ``/<device>/raw`` is read; the
device streams of :mod:`acq.streams` decode the GX3 and PHINS exactly as the live logger did,
the ADV's reads are batch-decoded (:mod:`acq.adv_decode`, device time = unwrapped ensemble
count / sampling rate), and the whole record's clock is disciplined offline
(:func:`acq.clock.discipline_offline`, two-sided lower envelope) so every sample gets the best
estimate of its host time. Times are seconds since the Unix epoch on the host's clock (the
log's time base), so GX3, PHINS and ADV samples are comparable.

The payload → sample conversions (:func:`gx3_samples`, :func:`phins_samples`,
:func:`adv_samples`, :func:`disciplined`) are shared with the windowed reader
:mod:`acq.log_windows`, which gives the same samples a few minutes at a time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from acq.adv_decode import AdvDecoder, AdvRows
from acq.clock import discipline_offline
from acq.errors import LogFileError
from acq.mcap_read import iter_messages, open_log, topics
from acq.samples import AdvSamples, ImuSamples, NavSamples
from acq.streams import make_stream

__all__ = ["LogArrays", "adv_samples", "disciplined", "gx3_samples", "is_gx3_sample", "is_phins_sample",
           "load_log_arrays", "phins_samples"]


@dataclass(frozen=True)
class LogArrays:
    """Samples of a log. ``gx3`` / ``phins`` / ``adv`` are None when the log has no such channel.

    ``phins_has_rates`` says whether the PHINS sent body rates (Std Bin or HSATIT); if not,
    ``phins.rates_b_radps`` is NaN and rates must come from attitude (report eq. 1.5).
    ``adv`` holds the velocity records whose velocity is in probe XYZ (:mod:`acq.adv_decode`:
    ENU records, and beam ones before a head configuration, are left out; None if none is).
    """

    path: str
    gx3: ImuSamples | None
    phins: NavSamples | None
    phins_has_rates: bool
    adv: AdvSamples | None = None


def _device_samples(path, device: str, kind: str, **options) -> tuple[np.ndarray, list[dict], np.ndarray]:
    """(host times (N,) s, payloads, device times (N,) s or NaN) of one device's raw channel."""
    stream = make_stream(kind, device, configure=False, **options)
    host, payloads, dev = [], [], []
    for message in iter_messages(path, topics=[f"/{device}/raw"]):
        t_host = message.log_time * 1e-9
        for sample in stream.feed(message.data):
            host.append(t_host)
            payloads.append(sample.payload)
            dev.append(np.nan if sample.t_dev_s is None else sample.t_dev_s)
    return np.asarray(host), payloads, np.asarray(dev, dtype=float)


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


def gx3_samples(t: np.ndarray, payloads: list[dict]) -> ImuSamples:
    """GX3 samples at times ``t`` (N,) s from their stream payloads (inertial samples only)."""
    q = None
    if payloads and all("orientation_matrix" in p for p in payloads):
        from scipy.spatial.transform import Rotation

        M = np.array([p["orientation_matrix"] for p in payloads], dtype=float)  # v_μ = M·v_NED: M = R_w→μ
        q = Rotation.from_matrix(np.transpose(M, (0, 2, 1))).as_quat(scalar_first=True)
    mag = payloads and "mag_gauss" in payloads[0]
    return ImuSamples(t_s=t, ticks=np.array([p.get("ticks", 0) for p in payloads], dtype=np.int64),
                      gyro_radps=_column(payloads, "gyro_radps", 3).reshape(-1, 3),
                      accel_mps2=_column(payloads, "accel_mps2", 3).reshape(-1, 3),
                      mag_gauss=_column(payloads, "mag_gauss", 3) if mag else None, q_mu_to_w=q)


def phins_samples(t: np.ndarray, payloads: list[dict]) -> tuple[NavSamples, bool]:
    """PHINS epochs at times ``t`` (N,) s from their payloads, and whether all carry body rates."""
    rates = _column(payloads, "rates_b_radps", 3).reshape(-1, 3)
    vec = lambda key: _column(payloads, key, 3).reshape(-1, 3)  # noqa: E731
    nav = NavSamples(t_s=t, utc_s=_column(payloads, "utc_s") if payloads and "utc_s" in payloads[0] else t,
                     roll_rad=_column(payloads, "roll_rad"), pitch_rad=_column(payloads, "pitch_rad"),
                     heading_rad=_column(payloads, "heading_rad"), rates_b_radps=rates,
                     vel_ned_mps=vec("vel_ned_mps"), accel_b_mps2=vec("accel_b_mps2"),
                     lat_deg=_column(payloads, "lat_deg"), lon_deg=_column(payloads, "lon_deg"),
                     depth_m=_column(payloads, "depth_m"))
    return nav, bool(np.isfinite(rates).all()) and len(payloads) > 0


def adv_samples(t: np.ndarray, rows: AdvRows) -> AdvSamples:
    """ADV samples at times ``t`` (M,) s from decoded rows (rows without a probe-XYZ velocity
    must have been dropped by the caller)."""
    return AdvSamples(t_s=t, vel_xyz_mps=rows.vel_xyz_mps, correlation_pct=rows.corr_pct,
                      pressure_dbar=rows.pressure_dbar)


def _device_samples(path, device: str, kind: str, **options) -> tuple[np.ndarray, list[dict], np.ndarray]:
    """(host times (N,) s, payloads, device times (N,) s or NaN) of one device's raw channel."""
    stream = make_stream(kind, device, configure=False, **options)
    host, payloads, dev = [], [], []
    for message in iter_messages(path, topics=[f"/{device}/raw"]):
        t_host = message.log_time * 1e-9
        for sample in stream.feed(message.data):
            host.append(t_host)
            payloads.append(sample.payload)
            dev.append(np.nan if sample.t_dev_s is None else sample.t_dev_s)
    return np.asarray(host), payloads, np.asarray(dev, dtype=float)


def _gx3(path, device: str) -> ImuSamples | None:
    host, payloads, dev = _device_samples(path, device, "gx3")
    keep = [i for i, p in enumerate(payloads) if is_gx3_sample(p)]
    if not keep:
        return None
    return gx3_samples(disciplined(host[keep], dev[keep]), [payloads[i] for i in keep])


def _phins(path, device: str) -> tuple[NavSamples | None, bool]:
    host, payloads, dev = _device_samples(path, device, "phins", protocol="both")
    keep = [i for i, p in enumerate(payloads) if is_phins_sample(p)]
    if len({payloads[i]["source"] for i in keep}) > 1:  # a port with both: Std Bin has more, keep it
        keep = [i for i in keep if payloads[i]["source"] == "stdbin"]
    if not keep:
        return None, False
    return phins_samples(disciplined(host[keep], dev[keep]), [payloads[i] for i in keep])


def _adv(path, device: str) -> AdvSamples | None:
    decoder = AdvDecoder()
    parts = []
    for message in iter_messages(path, topics=[f"/{device}/raw"]):
        decoder.feed(message.log_time * 1e-9, message.data)
        if decoder.buffered >= 1 << 16:
            parts.append(decoder.decode())
    parts.append(decoder.decode(final=True))
    rows = AdvRows.concatenate(parts)
    rows = rows.select(rows.usable)
    if not len(rows):
        return None
    return adv_samples(disciplined(rows.host_s, rows.t_dev_s), rows)


def load_log_arrays(path, *, gx3: str = "gx3", phins: str = "phins", adv: str = "adv") -> LogArrays:
    """Decode and discipline the GX3, PHINS and ADV raw channels of the log at ``path``."""
    open_log(path)  # a clear error for a missing, foreign or truncated file
    present = topics(path)
    if f"/{gx3}/raw" not in present and f"/{phins}/raw" not in present:
        raise LogFileError(f"{path}: neither /{gx3}/raw nor /{phins}/raw is in this log")
    imu = _gx3(path, gx3) if f"/{gx3}/raw" in present else None
    nav, has_rates = _phins(path, phins) if f"/{phins}/raw" in present else (None, False)
    vel = _adv(path, adv) if f"/{adv}/raw" in present else None
    return LogArrays(str(path), imu, nav, has_rates, vel)
