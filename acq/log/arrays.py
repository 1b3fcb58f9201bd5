"""A log's raw channels → sample arrays on one disciplined time base, for offline commands.

This is the raw-channel contract of DESIGN.md §7 at work: only ``/<device>/raw`` is read; the
device streams of :mod:`acq.device.streams` decode the GX3 and PHINS exactly as the live logger did,
the ADV's reads are batch-decoded (:mod:`acq.nortek.adv_decode`, device time = unwrapped ensemble
count / sampling rate), and the whole record's clock is disciplined offline
(:func:`acq.clock.discipline.discipline_offline`, two-sided lower envelope) so every sample gets the best
estimate of its host time. Times are seconds since the Unix epoch on the host's clock (the
log's time base), so GX3, PHINS and ADV samples are comparable.

The payload → sample conversions (:func:`gx3_samples`, :func:`phins_samples`,
:func:`adv_samples`, :func:`disciplined`) are shared with the windowed reader
:mod:`acq.log.windows`, which gives the same samples a few minutes at a time.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from acq.clock.discipline import discipline_offline
from acq.device.streams import make_stream
from acq.errors import LogFileError
from acq.log.reader import iter_messages, open_log, topics
from acq.nortek.adv_decode import AdvDecoder, AdvRows
from acq.samples import AdvSamples, ImuSamples, NavSamples

__all__ = ["GX3_KEYS", "PHINS_KEYS", "LogArrays", "adv_samples", "disciplined", "gx3_from_table", "gx3_samples",
           "gx3_table", "is_gx3_sample", "is_phins_sample", "load_log_arrays", "phins_from_table", "phins_samples",
           "phins_table"]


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


class _Reads:
    """Counts the raw messages read, reporting the fraction of ``total`` to ``progress`` (or nothing)."""

    def __init__(self, total: int, progress: Callable[[float], None] | None):
        self.total, self.progress, self.done = max(total, 1), progress, 0

    def __call__(self, messages: Iterator) -> Iterator:
        for message in messages:
            yield message
            self.done += 1
            if self.progress is not None and self.done % 256 == 0:
                self.progress(self.done / self.total)


def _device_samples(path, device: str, kind: str, reads: _Reads | None = None,
                    **options) -> tuple[np.ndarray, list[dict], np.ndarray]:
    """(host times (N,) s, payloads, device times (N,) s or NaN) of one device's raw channel."""
    stream = make_stream(kind, device, configure=False, **options)
    host, payloads, dev = [], [], []
    messages = iter_messages(path, topics=[f"/{device}/raw"])
    for message in messages if reads is None else reads(messages):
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


GX3_KEYS = ("ticks", "gyro_radps", "accel_mps2", "mag_gauss", "has_mag", "orientation_matrix", "has_matrix")
"""Columns of a GX3 sample table (:func:`gx3_table`, :func:`gx3_from_table`)."""
PHINS_KEYS = ("utc_s", "has_utc", "roll_rad", "pitch_rad", "heading_rad", "rates_b_radps", "vel_ned_mps",
              "accel_b_mps2", "lat_deg", "lon_deg", "depth_m")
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


def gx3_from_table(t: np.ndarray, table: dict[str, np.ndarray]) -> ImuSamples:
    """GX3 samples at times ``t`` (N,) s from a :func:`gx3_table` (or the batch decoders' equal one):
    ``mag_gauss`` if the first sample has one, ``q_mu_to_w`` if every sample has a matrix."""
    n = len(t)
    q = None
    if n and table["has_matrix"].all():
        from scipy.spatial.transform import Rotation

        M = table["orientation_matrix"]  # v_μ = M·v_NED: M = R_w→μ
        q = Rotation.from_matrix(np.transpose(M, (0, 2, 1))).as_quat(scalar_first=True)
    mag = table["mag_gauss"] if n and table["has_mag"][0] else None
    return ImuSamples(t_s=t, ticks=table["ticks"], gyro_radps=table["gyro_radps"], accel_mps2=table["accel_mps2"],
                      mag_gauss=mag, q_mu_to_w=q)


def gx3_samples(t: np.ndarray, payloads: list[dict]) -> ImuSamples:
    """GX3 samples at times ``t`` (N,) s from their stream payloads (inertial samples only)."""
    return gx3_from_table(t, gx3_table(payloads))


def phins_table(payloads: list[dict]) -> dict[str, np.ndarray]:
    """The columns :data:`PHINS_KEYS` of PHINS epoch payloads: vectors (N, 3), scalars (N,), NaN
    where a payload lacks the key; ``has_utc`` (N,) bool."""
    n = len(payloads)
    out = {k: _column(payloads, k) for k in ("utc_s", "roll_rad", "pitch_rad", "heading_rad", "lat_deg",
                                               "lon_deg", "depth_m")}
    out.update((k, _column(payloads, k, 3).reshape(n, 3)) for k in ("rates_b_radps", "vel_ned_mps", "accel_b_mps2"))
    out["has_utc"] = _present(payloads, "utc_s")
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


def phins_samples(t: np.ndarray, payloads: list[dict]) -> tuple[NavSamples, bool]:
    """PHINS epochs at times ``t`` (N,) s from their payloads, and whether all carry body rates."""
    return phins_from_table(t, phins_table(payloads))


def adv_samples(t: np.ndarray, rows: AdvRows) -> AdvSamples:
    """ADV samples at times ``t`` (M,) s from decoded rows (rows without a probe-XYZ velocity
    must have been dropped by the caller)."""
    return AdvSamples(t_s=t, vel_xyz_mps=rows.vel_xyz_mps, correlation_pct=rows.corr_pct,
                      pressure_dbar=rows.pressure_dbar)


def _gx3(path, device: str, reads: _Reads | None = None) -> ImuSamples | None:
    host, payloads, dev = _device_samples(path, device, "gx3", reads)
    keep = [i for i, p in enumerate(payloads) if is_gx3_sample(p)]
    if not keep:
        return None
    return gx3_samples(disciplined(host[keep], dev[keep]), [payloads[i] for i in keep])


def _phins(path, device: str, reads: _Reads | None = None) -> tuple[NavSamples | None, bool]:
    host, payloads, dev = _device_samples(path, device, "phins", reads, protocol="both")
    keep = [i for i, p in enumerate(payloads) if is_phins_sample(p)]
    if len({payloads[i]["source"] for i in keep}) > 1:  # a port with both: Std Bin has more, keep it
        keep = [i for i in keep if payloads[i]["source"] == "stdbin"]
    if not keep:
        return None, False
    return phins_samples(disciplined(host[keep], dev[keep]), [payloads[i] for i in keep])


def _adv(path, device: str, adv_settings: dict | None, reads: _Reads | None = None) -> AdvSamples | None:
    decoder = AdvDecoder(**(adv_settings or {}))
    parts = []
    messages = iter_messages(path, topics=[f"/{device}/raw"])
    for message in messages if reads is None else reads(messages):
        decoder.feed(message.log_time * 1e-9, message.data)
        if decoder.buffered >= 1 << 16:
            parts.append(decoder.decode())
    parts.append(decoder.decode(final=True))
    rows = AdvRows.concatenate(parts)
    rows = rows.select(rows.usable)
    if not len(rows):
        return None
    return adv_samples(disciplined(rows.host_s, rows.t_dev_s), rows)


def load_log_arrays(path, *, gx3: str = "gx3", phins: str = "phins", adv: str = "adv",
                    adv_settings: dict | None = None, progress: Callable[[float], None] | None = None) -> LogArrays:
    """Decode and discipline the GX3, PHINS and ADV raw channels of the log at ``path``
    (``adv_settings``: the Vector's ``fs_hz`` and ``coord_system`` until its own configuration
    is seen, :class:`acq.nortek.adv_decode.AdvDecoder`). ``progress`` is called now and then with the
    fraction (0–1) of the raw messages read."""
    open_log(path)  # a clear error for a missing, foreign or truncated file
    present = topics(path)
    if f"/{gx3}/raw" not in present and f"/{phins}/raw" not in present:
        raise LogFileError(f"{path}: neither /{gx3}/raw nor /{phins}/raw is in this log")
    reads = _Reads(sum(present.get(f"/{d}/raw", 0) for d in (gx3, phins, adv)), progress)
    imu = _gx3(path, gx3, reads) if f"/{gx3}/raw" in present else None
    nav, has_rates = _phins(path, phins, reads) if f"/{phins}/raw" in present else (None, False)
    vel = _adv(path, adv, adv_settings, reads) if f"/{adv}/raw" in present else None
    return LogArrays(str(path), imu, nav, has_rates, vel)
