"""Outputs of ``polecal fuse``, written as results come: the fused MCAP log, the motion CSV, and
the current resolved and averaged chunk by chunk without seams, and its CSV / NetCDF product.

Fused log (:class:`FusedLogWriter`, an :class:`acq.log.writer.LogWriter`; JSON with JSON Schema,
``log_time`` = the sample's time on the PHINS clock, ns since the Unix epoch; numbers of the
per-sample topics written at 9 significant digits by :func:`~fusion.offline.json_rows.json_rows`, a
NaN left out; by ``polecal fuse``
from a child process, so that formatting and compression overlap with the fusion):

=======================  =========================  ==================================================
topic                    one message per            keys
=======================  =========================  ==================================================
``/fusion/motion``       GX3 sample                 :data:`~fusion.filters.RECORD_KEYS` (``dv_b_mps``,
                                                    ``v_mu_ned_mps``, ``v_adv_ned_mps``,
                                                    ``sigma_dv_b_mps``, ``gyro_bias_radps``,
                                                    ``accel_bias_mps2``, each [3]) + :data:`MOTION_EXTRA`
``/fusion/current``      ADV sample                 ``current_ned_mps`` [3], ``sigma_current_ned_mps``
                                                    [3], ``v_adv_ned_mps`` [3] (head velocity used)
``/fusion/current_1s``   1 s bin ``[k, k+1)`` s     ``current_ned_mps`` (mean), ``sigma_current_ned_mps``
``/fusion/current_1min`` 60 s bin                   (uncertainty of the mean), ``std_current_ned_mps``
                                                    (spread), ``count``, ``width_s``, ``start_s``;
                                                    ``log_time`` = the later of the bin start and its
                                                    first sample (:mod:`fusion.product.current`)
``/fusion/events``       filter event               ``device`` "fusion", ``kind``, ``message``, ``t_s``
``/fusion/log``          filter event               the same as a ``foxglove.Log`` (Foxglove's Log panel)
``/tf``                  0.1 s (:data:`TF_RATE_HZ`)  ``foxglove.FrameTransforms`` world → body → gx3 → adv
                                                    with the flex tilt (:func:`pole_transforms`)
``/polecal/config``      once                       configuration, alignment and options used
=======================  =========================  ==================================================

The bins are aligned to multiples of their width in absolute time, so they do not depend on
where the input was cut into chunks (:class:`CurrentStream`).
"""

from __future__ import annotations

import queue
import threading
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np
from scipy.spatial.transform import Rotation

from acq.errors import LogFileError
from acq.helper_process import WRITER_NICENESS, start_helper
from acq.log.foxglove_messages import foxglove_log, frame_transforms, frame_transforms_json
from acq.log.writer import LogWriter, _json_bytes
from acq.samples import AdvSamples
from calib import frames
from fusion.errors import FusionError
from fusion.filters.result import RECORD_KEYS, FusionEvent, FusionResult
from fusion.model.inputs import Geometry
from fusion.offline.json_rows import json_rows
from fusion.product.current import CurrentResult, current_ned
from fusion.rowwise import quat_product, rotate_by, rotvec_quat

__all__ = ["AVERAGE_TOPICS", "MOTION_EXTRA", "SPAN_S", "TF_RATE_HZ", "AttitudeQueue", "CurrentBatch",
           "CurrentExport", "CurrentStream", "FusedLogWriter", "MotionCsv", "json_rows", "live_messages",
           "pole_transforms", "pole_transforms_json"]

MOTION_EXTRA = ("sigma_v_adv_ned_mps", "flex_tilt_rad", "nis", "alpha")
"""Motion keys beyond the contract: ADV head velocity 1σ [3], flex tilt [3] rad (b), the gyro
measurement's normalised innovation squared (≈ 3 when healthy) and the process-noise scale α."""
TF_RATE_HZ = 10.0
"""Rate (Hz) of the pole's frames on ``/tf`` (the 3D panel needs no more; 100 Hz would double the log)."""
AVERAGE_TOPICS = {1.0: "/fusion/current_1s", 60.0: "/fusion/current_1min"}
"""Bin width (s) → topic of the current averages."""
SPAN_S = 60.0
"""The current is resolved in spans cut at multiples of this (s): a multiple of both bin widths
and the quality screen's window."""
_CURRENT_SCHEMA = "polecal.fusion.Current"
_VECTORS = RECORD_KEYS + ("sigma_v_adv_ned_mps", "flex_tilt_rad")


def _ns(t_s: np.ndarray) -> list[int]:
    return np.round(np.asarray(t_s) * 1e9).astype(np.int64).tolist()


class FusedLogWriter:
    """The fused MCAP log at ``path`` (module docstring); overwrites it. Close it (or use ``with``):
    whatever was written until then is a valid log, also after Ctrl-C.

    background : format and write the messages in a child process (:class:`_ProcessSink`), so
    that they overlap with the fusion on a second core; the messages are the same either way.
    """

    def __init__(self, path: str | Path, *, background: bool = False, geometry: Geometry | None = None):
        self.path = Path(path)
        self.geometry = geometry
        self._sink = _ProcessSink(self.path) if background else _LocalSink(self.path)

    def write_config(self, config: dict, t_s: float) -> None:
        self._sink.write([("config", config, int(round(t_s * 1e9)))])

    def write_motion(self, result: FusionResult, q_b_to_w: np.ndarray | None = None) -> None:
        """One ``/fusion/motion`` message per sample of ``result``; with the vehicle attitude
        ``q_b_to_w`` (N, 4) at its samples (and the writer's ``geometry``), the pole's frames on
        ``/tf`` at :data:`TF_RATE_HZ` (:func:`pole_transforms`)."""
        names = _VECTORS + ("nis", "alpha")
        rows = ("rows", "/fusion/motion", None, names, [np.asarray(getattr(result, k)) for k in names],
                np.asarray(result.t_s))
        ops = [rows] + _event_ops(result.events)
        if q_b_to_w is not None and self.geometry is not None and len(result):
            pick = _tf_rows(np.asarray(result.t_s, dtype=float))  # the writer makes the frames of these rows
            ops.append(("tf", np.asarray(result.t_s)[pick], np.asarray(q_b_to_w)[pick],
                        np.asarray(result.flex_tilt_rad)[pick], self.geometry))
        self._sink.write(ops)

    def write_events(self, events: list[FusionEvent]) -> None:
        self._sink.write(_event_ops(events))

    def write_current(self, current: CurrentResult) -> None:
        """Per-sample current and the 1 s and 1 min averages of ``current``."""
        names = ("current_ned_mps", "sigma_current_ned_mps", "v_adv_ned_mps")
        ops: list[tuple] = [("rows", "/fusion/current", None, names, [np.asarray(getattr(current, k)) for k in names],
                             np.asarray(current.t_s))]
        for avg in (current.avg_1s, current.avg_1min):
            topic = AVERAGE_TOPICS[avg.width_s]
            stamps = avg.t_s if avg.stamp_s is None else avg.stamp_s
            for t, stamp, mean, sigma, std, n in zip(avg.t_s.tolist(), stamps.tolist(), avg.mean_mps.tolist(),
                                                     avg.sigma_mps.tolist(), avg.std_mps.tolist(), avg.count.tolist(),
                                                     strict=True):
                ops.append(("json", topic, {"current_ned_mps": mean, "sigma_current_ned_mps": sigma,
                                            "std_current_ned_mps": std, "count": n, "width_s": avg.width_s,
                                            "start_s": t - 0.5 * avg.width_s}, _ns_of(stamp), _CURRENT_SCHEMA))
        self._sink.write(ops)

    def finishing(self) -> None:
        """Say that the input has ended: what the fusion still holds (the smoother's lag, the last
        window) comes at once now, and a child writer would format it after the fusion is done.
        From here on a batch is formatted in this process whenever the child has one waiting
        (:class:`_ProcessSink`); the messages are the same."""
        self._sink.finishing()

    def close(self) -> None:
        self._sink.close()

    def __enter__(self) -> FusedLogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _tf_rows(t_s: np.ndarray, rate_hz: float = TF_RATE_HZ) -> np.ndarray:
    """Indices of the first sample of each ``1/rate_hz`` interval of ``t_s`` (N,) s (rows of those alone
    give themselves back)."""
    slot = np.floor(t_s * rate_hz)
    return np.flatnonzero(np.concatenate([[len(slot) > 0], np.diff(slot) > 0]))


def _pole_frames(t_s: np.ndarray, q_b_to_w: np.ndarray, flex_tilt_rad: np.ndarray, geometry: Geometry,
                 rate_hz: float) -> tuple:
    """(log times ns, q_b_to_w (K, 4), gx3 origin in b (K, 3), q_mu_to_b (K, 4), adv origin in μ (3,),
    q_adv_to_mu (4,)) of the pole's frames at the first sample of each ``1/rate_hz`` interval
    (:func:`pole_transforms`)."""
    t_s = np.asarray(t_s, dtype=float)
    pick = _tf_rows(t_s, rate_hz)
    tilt = np.asarray(flex_tilt_rad, dtype=float)[pick]
    q_b_mu = np.asarray(geometry.q_b_to_mu, dtype=float)
    p, lever = geometry.pivot_m, geometry.lever_arm_m
    with np.errstate(invalid="ignore"):  # a tilt that is not a number gives a frame without those keys
        q_mu_b = quat_product(rotvec_quat(tilt), frames.conjugate(q_b_mu)[None])  # Exp(δθ) R_μb
        (gx3_b,) = rotate_by(tilt, lever - p)
    r_b_mu = Rotation.from_quat(q_b_mu, scalar_first=True)
    adv_mu = r_b_mu.apply(geometry.adv_lever_arm_m - lever)
    q_adv_mu = (r_b_mu * Rotation.from_quat(geometry.q_b_to_adv, scalar_first=True).inv()).as_quat(scalar_first=True)
    return _ns(t_s[pick]), np.asarray(q_b_to_w, dtype=float)[pick], p + gx3_b, q_mu_b, adv_mu, q_adv_mu


def pole_transforms(t_s: np.ndarray, q_b_to_w: np.ndarray, flex_tilt_rad: np.ndarray, geometry: Geometry,
                    rate_hz: float = TF_RATE_HZ) -> list[tuple[int, dict]]:
    """``(log time ns, foxglove.FrameTransforms)`` of the pole at the first sample of each
    ``1/rate_hz`` interval of ``t_s`` (N,) s: world → body (``q_b_to_w`` (N, 4)), body → gx3 (the
    mount with the fused flex tilt δθ (N, 3) rad, b: R_μb(t) = Exp(δθ) R_μb, DESIGN.md §5.5; the
    GX3 swung about the pivot, ``p + Exp(δθ)(l − p)``), gx3 → adv (rigid on the same pole)."""
    t_ns, q_bw, gx3_b, q_mu_b, adv_mu, q_adv_mu = _pole_frames(t_s, q_b_to_w, flex_tilt_rad, geometry, rate_hz)
    q_bw, gx3_b, q_mu_b = q_bw.tolist(), gx3_b.tolist(), q_mu_b.tolist()
    adv_mu, q_adv_mu = adv_mu.tolist(), q_adv_mu.tolist()
    return [(t, frame_transforms(t, q_bw[k], gx3_b[k], q_mu_b[k], adv_mu, q_adv_mu)) for k, t in enumerate(t_ns)]


def pole_transforms_json(t_s: np.ndarray, q_b_to_w: np.ndarray, flex_tilt_rad: np.ndarray, geometry: Geometry,
                         rate_hz: float = TF_RATE_HZ) -> tuple[list[int], list[bytes]]:
    """The log times (ns) and messages of :func:`pole_transforms` as the fused log holds them (compact
    JSON, :func:`acq.log.foxglove_messages.frame_transforms_json`): the same bytes, made at once."""
    t_ns, *frames = _pole_frames(t_s, q_b_to_w, flex_tilt_rad, geometry, rate_hz)
    return t_ns, frame_transforms_json(t_ns, *frames, encode=_json_bytes)


def live_messages(estimates, geometry: Geometry) -> list[tuple[str, dict, float]]:
    """``(topic, message, t_s)`` of live fusion estimates (:class:`fusion.live.feed.Estimate`, in
    time order): one ``/fusion/motion`` per estimate (the keys of the fused log's it has) and the
    pole's frames on ``/tf`` (:func:`pole_transforms`, at most :data:`TF_RATE_HZ`)."""
    if not estimates:
        return []
    out = [("/fusion/motion", {k: getattr(e, k) for k in _LIVE_MOTION}, e.t_s) for e in estimates]
    t = np.array([e.t_s for e in estimates])
    frames = pole_transforms(t, np.array([e.q_b_to_w for e in estimates]),
                             np.array([e.flex_tilt_rad for e in estimates]), geometry)
    out += [("/tf", tf, t_ns * 1e-9) for t_ns, tf in frames]
    return out


_LIVE_MOTION = ("dv_b_mps", "sigma_dv_b_mps", "v_adv_ned_mps", "sigma_v_adv_ned_mps", "gyro_bias_radps",
                "accel_bias_mps2", "flex_tilt_rad", "nis", "alpha")


def _ns_of(t_s: float) -> int:
    return int(round(t_s * 1e9))


def _event_ops(events: list[FusionEvent]) -> list[tuple]:
    """Each event on ``/fusion/events`` and, as a ``foxglove.Log``, on ``/fusion/log``."""
    ops = []
    for e in events:
        event = {"device": "fusion", "kind": e.kind, "message": e.message, "t_s": e.t_s}
        ops.append(("json", "/fusion/events", event, _ns_of(e.t_s), None))
        ops.append(("json", "/fusion/log", foxglove_log({"device": "fusion", "kind": e.kind, "message": e.message},
                                                         _ns_of(e.t_s), "/fusion/events"), _ns_of(e.t_s), None))
    return ops


def _encoded(ops: list[tuple]) -> list[tuple]:
    """``ops`` with each "rows" and "tf" op formatted: ("encoded", topic, schema, messages, t_ns)."""
    out = []
    for op in ops:
        if op[0] == "rows":
            _, topic, schema, names, columns, t_s = op
            out.append(("encoded", topic, schema, json_rows(names, columns), _ns(t_s)))
        elif op[0] == "tf":
            t_ns, messages = pole_transforms_json(*op[1:])
            out.append(("encoded", "/tf", None, messages, t_ns))
        else:
            out.append(op)
    return out


def _apply(log: LogWriter, ops: list[tuple]) -> None:
    """Write ``ops`` to ``log``: ("config", obj, t_ns), ("json", topic, obj, t_ns, schema),
    ("rows", topic, schema, names, columns, t_s) — one message per row, :func:`json_rows` — or
    ("tf", t_s, q_b_to_w, flex_tilt_rad, geometry) — ``/tf`` of those rows, :func:`pole_transforms` —
    or either formatted already (:func:`_encoded`)."""
    for op in _encoded(ops):
        if op[0] == "encoded":
            _, topic, schema, messages, t_ns = op
            log.write_encoded_many(topic, messages, t_ns, schema)
        elif op[0] == "json":
            _, topic, obj, t_ns, schema = op
            log.write_json(topic, obj, t_ns, schema_name=schema)
        else:
            log.write_config(op[1], op[2])


class _LocalSink:
    """Writes in this process."""

    def __init__(self, path: Path):
        self._log = LogWriter(path, overwrite=True, fsync=False, flush_interval_s=2.0)

    def write(self, ops: list[tuple]) -> None:
        _apply(self._log, ops)

    def finishing(self) -> None:
        pass

    def close(self) -> None:
        self._log.close()


def _serve(conn, path: str) -> None:
    """The child of :class:`_ProcessSink`: open the log, write what comes, close it at the end of
    the input (or when the parent is gone), report the first error. A helper
    (:mod:`acq.helper_process`: Ctrl-C and SIGTERM are the parent's, its priority below the parent's)."""
    try:
        log = LogWriter(path, overwrite=True, fsync=False, flush_interval_s=2.0)
    except Exception as exc:
        conn.send(exc)
        return
    conn.send(None)
    error = None
    try:
        while True:
            try:
                ops = conn.recv()
            except Exception:  # the parent died or was interrupted mid-message: keep what was written
                break
            if ops is None:
                break
            try:
                _apply(log, ops)
            except Exception as exc:
                error = exc
                break
    finally:
        try:
            log.close()
        except Exception as exc:
            error = error or exc
        try:
            conn.send(error)
        except OSError:
            pass


SINK_DEPTH = 12
"""Batches a :class:`_ProcessSink` holds for its child (the fusion runs on while the writer formats and
compresses: with one batch in flight the fusing process waited 6 of the 25 s of a 1-hour dive on it;
with four, 1.0 of 8.7 s, in the bursts where a window's blended chunks come at once; with twelve it
does not wait, and the peak RSS of ``polecal fuse`` on that dive stays 370 MiB)."""


class _ProcessSink:
    """Writes in a child process fed through a pipe by a sender thread, at most :data:`SINK_DEPTH` batches
    waiting (memory stays bounded). An error there is raised here at the next write or at :meth:`close`."""

    def __init__(self, path: Path):
        self._process, self._conn = start_helper(_serve, (str(path),), name="polecal-fused-writer",
                                                 niceness=WRITER_NICENESS, duplex=True, daemon=False)
        self._closed = False
        self._failed = False
        self._finishing = False
        error = self._receive()
        if error is not None:
            self._closed = True
            self._process.join()
            raise error
        self._queue: queue.Queue = queue.Queue(maxsize=SINK_DEPTH)
        self._sender = threading.Thread(target=self._send_all, name="polecal-fused-sender", daemon=True)
        self._sender.start()

    def _receive(self):
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            return LogFileError("the fused-log writer process ended unexpectedly")

    def _send_all(self) -> None:
        """The sender thread: pass each batch on, then the end (None), unless the child has spoken — it
        does before the end only when it failed — or is gone: then the rest is dropped."""
        while True:
            ops = self._queue.get()
            if self._failed and ops is not None:
                continue
            try:
                if ops is not None and self._conn.poll():
                    self._failed = True
                    continue
                if not self._failed:
                    self._conn.send(ops)
            except OSError:
                self._failed = True
            if ops is None:
                return

    def write(self, ops: list[tuple]) -> None:
        if self._closed:
            raise LogFileError("the fused log is closed")
        if self._failed:
            self.close()
            raise LogFileError("the fused-log writer process ended unexpectedly")
        if self._finishing and self._queue.qsize():
            ops = _encoded(ops)  # the child is behind, and this process would soon wait for it
        self._queue.put(ops)

    def finishing(self) -> None:
        """From now on, format a batch here whenever one is still waiting for the child
        (:meth:`FusedLogWriter.finishing`): at the end of the input the fusion's last results come at
        once, and the child would format them alone while this process waits (0.45 s of a 1-hour
        dive's 6.7 s)."""
        self._finishing = True

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._sender.join()
        error = self._receive()  # the child's last word: its first error, or None
        self._conn.close()
        self._process.join()
        if error is not None:
            raise error


def _columns(key: str) -> list[str]:
    """CSV column names of a vector key: the axis before the unit (``dv_b_mps`` → ``dv_b_x_mps``)."""
    stem, _, unit = key.rpartition("_")
    axes = ("n", "e", "d") if "_ned" in key else ("x", "y", "z")
    return [f"{stem}_{a}_{unit}" for a in axes]


def _open_text(path: str | Path) -> IO[str]:
    try:
        return open(path, "w", newline="")
    except OSError as exc:
        raise LogFileError(f"cannot write {path}: {exc.strerror or exc}") from None


class MotionCsv:
    """Motion per GX3 sample as CSV: ``t_s`` (s since the Unix epoch, PHINS clock), then the
    vectors of :data:`~fusion.filters.RECORD_KEYS` and :data:`MOTION_EXTRA` per axis (units in
    the column names: ``_mps`` m/s, ``_radps`` rad/s, ``_mps2`` m/s², ``_rad`` rad; axes x y z
    in b or μ as the key says, n e d in NED), ``nis``, ``alpha``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._fh = _open_text(path)
        header = ["t_s"] + [c for k in _VECTORS for c in _columns(k)] + ["nis", "alpha"]
        self._fh.write(",".join(header) + "\n")

    def write(self, result: FusionResult) -> None:
        block = np.column_stack([result.t_s] + [getattr(result, k) for k in _VECTORS] + [result.nis, result.alpha])
        np.savetxt(self._fh, block, fmt=["%.6f"] + ["%.9g"] * (block.shape[1] - 1), delimiter=",")

    def close(self) -> None:
        self._fh.close()


@dataclass(frozen=True)
class CurrentBatch:
    """The ADV samples ``adv`` of one span ``[start_s, stop_s)`` (multiples of 60 s, PHINS clock),
    their current ``current`` (None when no fusion covers them; samples outside the fusion
    span are left out of it, its 1 s and 1 min averages are complete bins) and the fusion
    result around them ``fusion`` (≥ ``margin_s`` beyond each end, for quality flags)."""

    start_s: float
    stop_s: float
    adv: AdvSamples
    current: CurrentResult | None
    fusion: FusionResult


class AttitudeQueue:
    """Vehicle attitude q_b→w (scalar first) at the fusion input times, handed out again at the times
    of the fusion results, which come later and in order (a fixed-lag smoother holds samples back)."""

    def __init__(self):
        self._att: deque[tuple[np.ndarray, np.ndarray]] = deque()

    def add(self, t_s: np.ndarray, q_b_to_w: np.ndarray) -> None:
        """Attitude (N, 4) at the fusion input times ``t_s`` (N,)."""
        self._att.append((np.asarray(t_s), np.asarray(q_b_to_w)))

    def take(self, t: np.ndarray) -> np.ndarray:
        """The attitudes (len(t), 4) at result times ``t``, dropping them and everything before."""
        out = np.empty((len(t), 4))
        done = 0
        while done < len(t):
            if not self._att:
                raise FusionError("fusion result times do not match the input times")
            ta, qa = self._att[0]
            i = int(np.searchsorted(ta, t[done]))
            n = min(len(ta) - i, len(t) - done)
            if n <= 0 or ta[i] != t[done]:
                raise FusionError("fusion result times do not match the input times")
            out[done:done + n] = qa[i:i + n]
            done += n
            if i + n == len(ta):
                self._att.popleft()
            else:
                self._att[0] = (ta[i + n:], qa[i + n:])
        return out


class CurrentStream:
    """The current (:func:`fusion.product.current.current_ned`) of ADV samples as fusion results arrive.

    Feed the attitude of each fusion input chunk (:meth:`add_attitude`), the ADV samples
    (:meth:`add_adv`, times on the PHINS clock) and then each fusion result (:meth:`push`);
    :meth:`flush` at the end. ADV samples are resolved in spans cut at multiples of
    :data:`SPAN_S` (60 s) once ``margin_s`` of fusion results follow the span, with
    ``margin_s`` before it: the interpolating splines never see a chunk edge, the 1 s and
    1 min bins are never cut, and the quality flags' windows (:mod:`fusion.product.quality`: NIS over
    5 s, spectral screen over 60 s) see what they would see over the whole log.
    """

    def __init__(self, q_b_to_adv: np.ndarray, *, adv_noise_mps: float = 0.01, head_correlation_s: float = 2.0,
                 margin_s: float = 3.0):
        self.q_b_to_adv = np.asarray(q_b_to_adv, dtype=float)
        self.adv_noise_mps = adv_noise_mps
        self.head_correlation_s = head_correlation_s
        self.margin_s = margin_s
        self._att = AttitudeQueue()
        self._adv: list[AdvSamples] = []
        self._tail: tuple[FusionResult, np.ndarray] | None = None
        self._done = -np.inf

    def add_attitude(self, t_s: np.ndarray, q_b_to_w: np.ndarray) -> None:
        """Attitude (N, 4) at the fusion input times ``t_s`` (N,)."""
        self._att.add(t_s, q_b_to_w)

    def add_adv(self, adv: AdvSamples) -> None:
        if len(adv):
            self._adv.append(adv)

    def _attitude(self, t: np.ndarray) -> np.ndarray:
        return self._att.take(t)

    def push(self, result: FusionResult | None, final: bool = False) -> CurrentBatch | None:
        """The batch of ADV samples this result (with the ones before) makes resolvable, if any."""
        if result is not None and len(result):
            q = self._attitude(result.t_s)
            if self._tail is not None:
                result = FusionResult.concatenate([self._tail[0], result])
                q = np.concatenate([self._tail[1], q])
            self._tail = (result, q)
        if self._tail is None:
            return None
        fused, q = self._tail
        stop = np.inf if final else np.floor((fused.t_s[-1] - self.margin_s) / SPAN_S) * SPAN_S
        if stop <= self._done:
            return None
        adv = _adv_concat(self._adv)
        self._adv = []
        if adv is None:
            adv = AdvSamples(np.empty(0), np.empty((0, 3)), np.empty((0, 3)), np.empty(0))
        later = adv.t_s >= stop
        if later.any():
            self._adv = [_adv_rows(adv, later)]
        adv = _adv_rows(adv, (~later) & (adv.t_s >= self._done))
        start, self._done = self._done, stop
        covered = (adv.t_s >= fused.t_s[0]) & (adv.t_s <= fused.t_s[-1])
        current = None
        if covered.any() and len(fused) >= 4:
            current = current_ned(fused, q, _adv_rows(adv, covered), self.q_b_to_adv,
                                  adv_noise_mps=self.adv_noise_mps, head_correlation_s=self.head_correlation_s)
        batch = CurrentBatch(start, stop, adv, current, fused)
        keep = int(np.searchsorted(fused.t_s, stop - self.margin_s)) if np.isfinite(stop) else len(fused)
        self._tail = (fused.slice(keep, len(fused)), q[keep:])
        return batch if len(adv) else None

    def flush(self) -> CurrentBatch | None:
        """The end of the data: every ADV sample left."""
        return self.push(None, final=True)


class CurrentExport:
    """The current product files of :mod:`fusion.product.export` — CSV (``csv_path``) and/or NetCDF
    (``netcdf_path``: one file, the samples and the averages) — with the quality flags of
    :mod:`fusion.product.quality`, a :class:`CurrentBatch` at a time. ADV samples without fused head
    motion are kept, NaN and flagged ``fusion_missing``; a batch with no fused sample at all is
    skipped. ``samples`` and ``flagged`` count the samples written and those with a flag against the current
    itself (:data:`fusion.product.quality.AGAINST_THE_CURRENT`)."""

    def __init__(self, csv_path: str | Path | None = None, netcdf_path: str | Path | None = None,
                 attrs: dict | None = None):
        if netcdf_path is not None and Path(netcdf_path).suffix != ".nc":
            raise LogFileError(f"--netcdf {netcdf_path}: the file name must end in .nc")
        self.csv_path, self.netcdf_path, self.attrs = csv_path, netcdf_path, attrs or {}
        self._csv = self._nc = None
        self.samples = self.flagged = 0

    def _open(self, utc_offset_s: float) -> None:
        from fusion.product.export import CurrentCsvWriter, NetcdfWindowWriter

        if self.csv_path is not None:
            try:
                self._csv = CurrentCsvWriter(self.csv_path, utc_offset_s=utc_offset_s)
            except FusionError as exc:
                raise LogFileError(str(exc)) from None
        if self.netcdf_path is not None:
            self._nc = NetcdfWindowWriter(Path(self.netcdf_path).with_suffix(""), self.attrs,
                                          utc_offset_s=utc_offset_s)

    def __call__(self, batch: CurrentBatch, events: list[FusionEvent], utc_offset_s: float) -> None:
        """Flag and write one batch (``events``: all fusion events so far; UTC = t + ``utc_offset_s``)."""
        from fusion.product.quality import AGAINST_THE_CURRENT, fill_missing, quality_flags

        if batch.current is None:
            return
        if self._csv is None and self._nc is None:
            self._open(utc_offset_s)
        current = fill_missing(batch.current, batch.adv.t_s)
        flags = quality_flags(current, batch.adv, batch.fusion, events=events)
        if self._csv is not None:
            self._csv.append(current, flags)
        if self._nc is not None:
            self._nc.append(current, flags)
        self.samples += len(current.t_s)
        self.flagged += int(np.count_nonzero(flags & AGAINST_THE_CURRENT))

    def close(self) -> None:
        """Close the CSV and write the NetCDF averages file (if anything was written)."""
        if self._csv is not None:
            self._csv.close()
        if self._nc is not None:
            self._nc.close()
        self._csv = self._nc = None


def _adv_rows(adv: AdvSamples, rows: np.ndarray) -> AdvSamples:
    return AdvSamples(adv.t_s[rows], adv.vel_xyz_mps[rows], adv.correlation_pct[rows], adv.pressure_dbar[rows])


def _adv_concat(parts: list[AdvSamples]) -> AdvSamples | None:
    if not parts:
        return None
    if len(parts) == 1:
        return parts[0]
    return AdvSamples(*(np.concatenate([getattr(p, n) for p in parts])
                        for n in ("t_s", "vel_xyz_mps", "correlation_pct", "pressure_dbar")))
