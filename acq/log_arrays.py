"""A log's raw channels → sample arrays on one disciplined time base, for offline commands.

This is the raw-channel contract of DESIGN.md §7 at work: only ``/<device>/raw`` is read; the
device streams of :mod:`acq.streams` decode it exactly as the live logger did, and the whole
record's clock is disciplined offline (:func:`acq.clock.discipline_offline`, two-sided lower
envelope) so every sample gets the best estimate of its host time. Times are seconds since the
Unix epoch on the host's clock (the log's time base), so GX3 and PHINS samples are comparable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from acq.clock import discipline_offline
from acq.errors import LogFileError
from acq.mcap_read import iter_messages, open_log, topics
from acq.samples import ImuSamples, NavSamples
from acq.streams import make_stream

__all__ = ["LogArrays", "load_log_arrays"]


@dataclass(frozen=True)
class LogArrays:
    """Samples of a log. ``gx3`` / ``phins`` are None when the log has no such channel.

    ``phins_has_rates`` says whether the PHINS sent body rates (Std Bin or HSATIT); if not,
    ``phins.rates_b_radps`` is NaN and rates must come from attitude (report eq. 1.5).
    """

    path: str
    gx3: ImuSamples | None
    phins: NavSamples | None
    phins_has_rates: bool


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


def _disciplined(host: np.ndarray, dev: np.ndarray) -> np.ndarray:
    if host.size == 0 or np.isnan(dev).any():
        return host  # no device clock on some samples: host time is all there is
    return discipline_offline(dev, host).t_s


def _column(payloads: list[dict], key: str, width: int | None = None) -> np.ndarray:
    fill = np.full(width, np.nan) if width else np.nan
    return np.array([fill if p.get(key) is None else p[key] for p in payloads], dtype=float)


def _gx3(path, device: str) -> ImuSamples | None:
    host, payloads, dev = _device_samples(path, device, "gx3")
    keep = [i for i, p in enumerate(payloads) if "gyro_radps" in p]
    if not keep:
        return None
    payloads = [payloads[i] for i in keep]
    t = _disciplined(host[keep], dev[keep])
    q = None
    if all("orientation_matrix" in p for p in payloads):
        from scipy.spatial.transform import Rotation

        M = np.array([p["orientation_matrix"] for p in payloads], dtype=float)  # v_μ = M·v_NED: M = R_w→μ
        q = Rotation.from_matrix(np.transpose(M, (0, 2, 1))).as_quat(scalar_first=True)
    return ImuSamples(t_s=t, ticks=np.array([p.get("ticks", 0) for p in payloads], dtype=np.int64),
                      gyro_radps=_column(payloads, "gyro_radps", 3), accel_mps2=_column(payloads, "accel_mps2", 3),
                      mag_gauss=_column(payloads, "mag_gauss", 3) if "mag_gauss" in payloads[0] else None,
                      q_mu_to_w=q)


def _phins(path, device: str) -> tuple[NavSamples | None, bool]:
    host, payloads, dev = _device_samples(path, device, "phins", protocol="both")
    keep = [i for i, p in enumerate(payloads) if "roll_rad" in p and "heading_rad" in p]
    if len({payloads[i]["source"] for i in keep}) > 1:  # a port with both: Std Bin has more, keep it
        keep = [i for i in keep if payloads[i]["source"] == "stdbin"]
    if not keep:
        return None, False
    payloads = [payloads[i] for i in keep]
    t = _disciplined(host[keep], dev[keep])
    rates = _column(payloads, "rates_b_radps", 3)
    return NavSamples(t_s=t, utc_s=_column(payloads, "utc_s") if "utc_s" in payloads[0] else t,
                      roll_rad=_column(payloads, "roll_rad"), pitch_rad=_column(payloads, "pitch_rad"),
                      heading_rad=_column(payloads, "heading_rad"), rates_b_radps=rates,
                      vel_ned_mps=_column(payloads, "vel_ned_mps", 3),
                      accel_b_mps2=_column(payloads, "accel_b_mps2", 3),
                      lat_deg=_column(payloads, "lat_deg"), lon_deg=_column(payloads, "lon_deg"),
                      depth_m=_column(payloads, "depth_m")), bool(np.isfinite(rates).all())


def load_log_arrays(path, *, gx3: str = "gx3", phins: str = "phins") -> LogArrays:
    """Decode and discipline the GX3 and PHINS raw channels of the log at ``path``."""
    open_log(path)  # a clear error for a missing, foreign or truncated file
    present = topics(path)
    if f"/{gx3}/raw" not in present and f"/{phins}/raw" not in present:
        raise LogFileError(f"{path}: neither /{gx3}/raw nor /{phins}/raw is in this log")
    imu = _gx3(path, gx3) if f"/{gx3}/raw" in present else None
    nav, has_rates = _phins(path, phins) if f"/{phins}/raw" in present else (None, False)
    return LogArrays(str(path), imu, nav, has_rates)
