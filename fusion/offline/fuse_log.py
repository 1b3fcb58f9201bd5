"""Fuse a recorded log, window by window, with bounded memory (issue 6 §3–4; DESIGN.md §5.8, §7).

Pipeline: :func:`acq.log.windows.iter_log_windows` (raw channels → disciplined GX3, PHINS and
ADV samples, a few minutes at a time) → :func:`fusion.model.inputs.align_inputs` per window, the
PHINS times mapped onto the GX3 timeline by the alignment (time base below), with the PHINS epochs of ``pad_s``
either side of the window so that the interpolating splines never end inside it →
:func:`fusion.filters.iter_offline` (forward filter and fixed-lag RTS smoother, lag 300 s; smoothed,
the Microstrain and head velocities blended with the GX3's strapdown velocity, :mod:`fusion.filters.strapdown`) →
:class:`fusion.offline.fused_log.CurrentStream` and the writers of :mod:`fusion.offline.fused_log`, as results
come. By default the reading with the alignment (:class:`_Aligner`) and the writing run in child
processes, overlapping the fusion on a second core. Memory: a window of samples and the smoother's
lag, whatever the log's length (per process).

Alignment (:class:`Alignment`): the fine alignment's JSON (``polecal align fine --json``) —
``q_b_to_mu``, ``gyro_bias_radps``, ``time_offset_s``, ``clock_skew_ppm`` and, if present,
``reference_epoch_s`` — or the configuration's mount and ``[calibration]`` section. GX3 times
``t`` become PHINS times ``t_ref + (t − t_ref + τ)/(1 + ε)`` (:mod:`calib.fine_align`); without
a reference epoch, ``t_ref`` is the log's first PHINS epoch. The mount and the gyro bias go
into the :class:`~fusion.model.inputs.Geometry` (the bias as the filter's prior).

Time base of the outputs (issue 15): the host timeline of the GX3 and the ADV, not the PHINS
clock. Both are disciplined host times (DESIGN.md §4), the GX3 and the ADV stamping their own
samples; the PHINS epochs' disciplined times lag their validity by the PHINS output latency —
exactly the alignment's time offset τ (GX3 time + τ = PHINS time; 100 ms measured by
``polecal align fine`` on a simulated NMEA PHINS with a 100 ms latency). The PHINS epochs are
therefore moved onto the GX3 timeline by the inverse of the alignment's time map, the GX3 and ADV
samples keep their times, and every output is stamped when its sample was measured. (Stamped on
the PHINS clock instead, the world velocity ``v_μ,w`` of a correct fusion was late by τ: 11 mm/s
RMS, 5-s means up to 9 mm/s in 4.8 °/s turns, while the relative Δv_b was unaffected.) Without a
measured time offset, the configured ``phins.latency_s`` is τ (:meth:`Alignment.from_config`).

A PHINS that sends no body rates or specific force (NMEA only) has them derived from its
attitude and velocity (:mod:`fusion.model.nav_derived`, in :func:`~fusion.model.inputs.align_inputs`), with
the filter's PHINS noise widened by what the derivation implies.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from acq.errors import LogFileError
from acq.log.reader import iter_messages, open_log
from acq.log.windows import LogWindow, iter_log_windows
from acq.samples import NavSamples
from calib.config import CalibrationConfig, Config, to_dict
from calib.errors import ConfigError
from fusion.errors import FusionError
from fusion.filters import StrapdownOptions, iter_offline
from fusion.model.inputs import FusionInputs, Geometry, align_inputs
from fusion.model.nav_derived import derived_noise, needs_derivation
from fusion.model.noise import ImuNoise
from fusion.offline.fused_log import AttitudeQueue, CurrentExport, CurrentStream, FusedLogWriter, MotionCsv

__all__ = ["LAG_S", "PAD_S", "Alignment", "FuseSummary", "fuse_log", "load_alignment"]

LAG_S = 300.0
"""Fixed-lag smoother lag, s."""
PAD_S = 5.0
"""PHINS epochs kept either side of a window for the interpolation, s."""
OTHER_LOG_MARGIN_S = 60.0
"""An alignment whose reference epoch is further than this outside the log came from another log, s."""
_PPM = 1e-6


@dataclass(frozen=True)
class Alignment:
    """GX3 mount, gyro bias and time model (module docstring). ``source`` says where it came from."""

    q_b_to_mu: np.ndarray
    gyro_bias_radps: np.ndarray | None
    time_offset_s: float
    clock_skew_ppm: float
    reference_epoch_s: float | None
    source: str

    def time_map(self, t_ref_default: float) -> Callable[[np.ndarray], np.ndarray]:
        """GX3 time → PHINS time (s)."""
        t_ref = self.reference_epoch_s if self.reference_epoch_s is not None else t_ref_default
        tau, scale = self.time_offset_s, 1.0 / (1.0 + self.clock_skew_ppm * _PPM)
        return lambda t: t_ref + (np.asarray(t, dtype=float) - t_ref + tau) * scale

    def inverse_time_map(self, t_ref_default: float) -> Callable[[np.ndarray], np.ndarray]:
        """PHINS time → GX3 time (s): the inverse of :meth:`time_map` with the same reference."""
        t_ref = self.reference_epoch_s if self.reference_epoch_s is not None else t_ref_default
        tau, skew = self.time_offset_s, 1.0 + self.clock_skew_ppm * _PPM
        return lambda t: t_ref + (np.asarray(t, dtype=float) - t_ref) * skew - tau

    def elsewhere(self) -> Alignment:
        """This alignment applied to a log other than the one it was computed on: its mount, gyro
        bias and time offset (the two devices' fixed latencies, which carry over), not its clock
        skew (a property of that log's clock discipline) nor its reference epoch."""
        return dataclasses.replace(self, clock_skew_ppm=0.0, reference_epoch_s=None,
                                   source=f"{self.source} (computed on another log; skew not applied)")

    def to_dict(self) -> dict:
        return {"q_b_to_mu": self.q_b_to_mu.tolist(),
                "gyro_bias_radps": None if self.gyro_bias_radps is None else self.gyro_bias_radps.tolist(),
                "time_offset_s": self.time_offset_s, "clock_skew_ppm": self.clock_skew_ppm,
                "reference_epoch_s": self.reference_epoch_s, "source": self.source}

    @classmethod
    def from_config(cls, config: Config) -> Alignment:
        """The configuration's mount and ``[calibration]``; without a calibrated time offset, the
        known PHINS output latency ``phins.latency_s`` is the offset (module docstring)."""
        cal = config.calibration
        bias = None if cal.gyro_bias_radps is None else np.asarray(cal.gyro_bias_radps, dtype=float)
        tau = cal.time_offset_s if cal.time_offset_s is not None else config.phins.latency_s
        return cls(np.asarray(config.microstrain.q_b_to_mu, dtype=float), bias, float(tau or 0.0),
                   float(cal.clock_skew_ppm or 0.0), None, f"config {config.source}")


def _numbers(doc: dict, key: str, n: int | None, path) -> np.ndarray | float:
    if key not in doc:
        raise ConfigError(f"{path}: alignment key {key!r} is missing")
    value = doc[key]
    ok = isinstance(value, list) and len(value) == n if n else isinstance(value, (int, float))
    arr = np.asarray(value, dtype=float) if ok and not isinstance(value, bool) else None
    if arr is None or not np.all(np.isfinite(arr)) or (n and any(isinstance(v, bool) for v in value)):
        want = f"{n} numbers" if n else "a number"
        raise ConfigError(f"{path}: alignment key {key!r} must be {want}, got {value!r}")
    return arr if n else float(arr)


def load_alignment(path: str | Path) -> Alignment:
    """The fine-alignment result in the JSON file ``path`` (module docstring); errors name the key."""
    try:
        with open(path) as fh:
            doc = json.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"alignment file {path} does not exist") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"alignment file {path} is not a text (JSON) file: byte 0x{exc.object[exc.start]:02x} at "
                          f"offset {exc.start} is not UTF-8") from None
    except OSError as exc:
        raise ConfigError(f"cannot read alignment file {path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise ConfigError(f"alignment file {path} is not valid JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"alignment file {path} must hold a JSON object")
    q = _numbers(doc, "q_b_to_mu", 4, path)
    if abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise ConfigError(f"{path}: alignment key 'q_b_to_mu' = {q.tolist()} is not a unit quaternion")
    ref = doc.get("reference_epoch_s")
    return Alignment(q / np.linalg.norm(q), _numbers(doc, "gyro_bias_radps", 3, path),
                     _in_range(_numbers(doc, "time_offset_s", None, path), "time_offset_s", path),
                     _in_range(_numbers(doc, "clock_skew_ppm", None, path), "clock_skew_ppm", path),
                     _numbers(doc, "reference_epoch_s", None, path) if ref is not None else None, str(path))


def _in_range(value: float, key: str, path) -> float:
    """``value`` of alignment key ``key``, within the range the config's ``[calibration]`` section
    allows for the same key (:class:`calib.config.CalibrationConfig`)."""
    meta = {f.name: f.metadata for f in dataclasses.fields(CalibrationConfig)}[key]
    if not meta["low"] <= value <= meta["high"]:
        raise ConfigError(f"{path}: alignment key {key!r} = {value:g} is outside [{meta['low']:g}, {meta['high']:g}] "
                          "(the range the config's [calibration] allows; was the file edited by hand?)")
    return value


@dataclass
class FuseSummary:
    """What a run did: GX3 samples read and fused, ADV samples resolved, windows read (and
    skipped: GX3 without PHINS), events by kind, seconds of log time fused, wall time, and
    whether it was interrupted; ``notes`` say how it was done, ``warnings`` why its result may
    be unusable although it was written (e.g. a filter that never converged)."""

    gx3_read: int = 0
    gx3_samples: int = 0
    adv_samples: int = 0
    windows: int = 0
    skipped_windows: int = 0
    events: dict[str, int] = field(default_factory=dict)
    log_span_s: float = 0.0
    wall_s: float = 0.0
    interrupted: bool = False
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def _first_sample_s(log, default_s: float) -> float:
    """Host time (s) of the log's first GX3 or PHINS read: the origin of ``--window``, as the other
    commands' first sample (:func:`polecal.commands.logwindow.log_start`; a sample's disciplined
    time precedes its read by the serial latency, milliseconds), not the first message of any kind
    (a logger writes its configuration first)."""
    first = next(iter_messages(log, ["/gx3/raw", "/phins/raw"]), None)
    return default_s if first is None else first.log_time * 1e-9


def _nav_cat(parts: list[NavSamples]) -> NavSamples:
    if len(parts) == 1:
        return parts[0]
    names = [f for f in NavSamples.__dataclass_fields__]
    return NavSamples(**{n: np.concatenate([getattr(p, n) for p in parts]) for n in names})


def _nav_rows(nav: NavSamples, rows: np.ndarray) -> NavSamples:
    return NavSamples(**{n: getattr(nav, n)[rows] for n in NavSamples.__dataclass_fields__})


@dataclass
class _Aligned:
    """One window as the fusing process takes it (:class:`_Aligner`): the window, its GX3 samples
    dropped (``gx3_read`` says how many it had); the fusion inputs of the window before it (None:
    none, or ``skipped``: its GX3 samples had no PHINS); the UTC offset of the output timeline
    once a PHINS window has set it (``fusion.product.export.utc_offset``). The last item of a log
    has no window: it carries the last window's inputs."""

    window: LogWindow | None
    gx3_read: int
    chunk: FusionInputs | None
    skipped: bool
    utc_offset_s: float | None


class _Aligner:
    """Windows → :class:`_Aligned` items, one window behind (a window's inputs take the PHINS epochs
    of the next one): :func:`fusion.model.inputs.align_inputs` per window, the PHINS times moved
    onto the GX3 timeline (module docstring). Run where the log is read — in the reading child by
    default (:func:`acq.log.windows.iter_log_windows`, ``then``), off the fusing process's path."""

    def __init__(self, alignment: Alignment):
        self.alignment = alignment

    def __call__(self, windows: Iterator[LogWindow]) -> Iterator[_Aligned]:
        to_gx3_time, utc_offset_s = None, None
        prev_tail: NavSamples | None = None
        held: LogWindow | None = None
        for window in windows:
            if window.phins is not None and to_gx3_time is None:
                to_gx3_time = self.alignment.inverse_time_map(float(window.phins.t_s[0]))
                utc_offset_s = float(np.median(window.phins.utc_s - to_gx3_time(window.phins.t_s)))
            chunk, skipped = (None, False) if held is None else self._align(held, prev_tail, window.phins, to_gx3_time)
            if held is not None:
                prev_tail = self._tail(held.phins)
            yield _Aligned(dataclasses.replace(window, gx3=None), 0 if window.gx3 is None else len(window.gx3),
                           chunk, skipped, utc_offset_s)
            held = window
        if held is not None:
            chunk, skipped = self._align(held, prev_tail, None, to_gx3_time)
            yield _Aligned(None, 0, chunk, skipped, utc_offset_s)

    @staticmethod
    def _tail(phins: NavSamples | None) -> NavSamples | None:
        if phins is None:
            return None
        return _nav_rows(phins, phins.t_s >= phins.t_s[-1] - PAD_S)

    @staticmethod
    def _align(window: LogWindow, before: NavSamples | None, after: NavSamples | None,
               to_gx3_time) -> tuple[FusionInputs | None, bool]:
        """The fusion inputs of ``window`` and whether its GX3 samples were skipped (no PHINS)."""
        if window.gx3 is None:
            return None, False
        if window.phins is None or to_gx3_time is None:  # GX3 samples without PHINS: a gap
            return None, True
        parts = [p for p in (before, window.phins) if p is not None]
        if after is not None:
            parts.append(_nav_rows(after, after.t_s <= after.t_s[0] + PAD_S))
        nav = _nav_cat(parts)
        keep = np.concatenate([[True], np.diff(nav.t_s) > 0])
        nav = _nav_rows(nav, keep)
        nav = dataclasses.replace(nav, t_s=to_gx3_time(nav.t_s))
        try:
            return align_inputs(window.gx3, nav), False
        except FusionError:
            return None, True


class _Inputs:
    """:class:`_Aligned` items → fusion input chunks, with the run's bookkeeping: the summary's
    counts, progress, the ADV samples and attitudes for the current and ``/tf``, Ctrl-C."""

    def __init__(self, items: Iterator[_Aligned], current: CurrentStream | None, summary: FuseSummary,
                 on_window: Callable[[float], None], stop=None):
        self.items = items
        self.stop = stop
        self.on_window = on_window
        self.current = current
        self.summary = summary
        self.utc_offset_s = 0.0
        self.attitude = AttitudeQueue()

    def __iter__(self) -> Iterator[FusionInputs]:
        for item in self.items:
            stopping = item.window is not None and self.stop is not None and self.stop.is_set()
            if stopping:  # the input ends with the window before this one, as a log would
                self.summary.interrupted = True
            elif item.window is not None:
                self._check(item)
            if item.utc_offset_s is not None:
                self.utc_offset_s = item.utc_offset_s
            self.summary.skipped_windows += item.skipped
            if item.chunk is not None:
                if self.current is not None:
                    self.current.add_attitude(item.chunk.t_s, item.chunk.q_b_to_w)
                self.attitude.add(item.chunk.t_s, item.chunk.q_b_to_w)  # for the pole's frames on /tf
                yield item.chunk
            if stopping:
                break

    def _check(self, item: _Aligned) -> None:
        window = item.window
        self.summary.windows += 1
        self.summary.gx3_read += item.gx3_read
        self.on_window(window.read_s)
        if window.adv is not None and self.current is not None:
            self.current.add_adv(window.adv)  # host timeline, as the GX3 (module docstring)


BLAS_THREADS = 1
"""BLAS threads while fusing: the filter's matrices are tens of states wide, too small for a
second thread to help, and idle OpenBLAS threads spin — on a loaded machine they took 3 of the
4.7 CPU seconds of the forward filter (20-min dive, bench/bench_fuse.py)."""


@threadpool_limits.wrap(limits=BLAS_THREADS, user_api="blas")
def fuse_log(log, out, *, config: Config, alignment: Alignment | None = None, model: str = "full",
             smooth: bool = True, span: tuple[float, float] | None = None, csv=None,
             export: CurrentExport | None = None, progress: Callable[[float, FuseSummary], None] | None = None,
             window_s: float = 180.0, lag_s: float = LAG_S, run_config: dict | None = None,
             background: bool = True, stop=None) -> FuseSummary:
    """Fuse the log at ``log`` into the MCAP log ``out`` (module docstring); returns a summary.

    span : (t0, t1) s from the log's first GX3 or PHINS read (:func:`_first_sample_s`), or None.
    csv : motion CSV path or None.
    export : the current's CSV / NetCDF product (:class:`~fusion.offline.fused_log.CurrentExport`),
    closed here. progress : called with (fraction of the log time fused, summary) after each
    window read and each batch of fused samples. run_config : extra entries for
    ``/polecal/config`` (e.g. the command line).
    background : read and decode the log, and write ``out``, in two child processes
    (:func:`~acq.log.windows.iter_log_windows`, :class:`~fusion.offline.fused_log.FusedLogWriter`),
    overlapping the fusion on a second core; the outputs are the same.
    stop : a :class:`threading.Event` (or anything with ``is_set()``), e.g. set by Ctrl-C
    (:mod:`polecal.stop`): once it is set, the input ends at the next window, as if the log ended
    there — the filter and smoother give out what they hold, and every output closes at the same
    fused sample (the motion, its CSV, the current and its exports alike); ``summary.interrupted``
    says so (with ``gx3_samples`` 0 when it came before anything was fused: ``out`` holds no fusion).
    A KeyboardInterrupt raised inside (no ``stop``) closes the outputs where each was and propagates.
    """
    started = time.perf_counter()
    info = open_log(log)
    for device in ("gx3", "phins"):
        if f"/{device}/raw" not in info.topics:
            raise LogFileError(f"{log}: no /{device}/raw channel (it has: {', '.join(sorted(info.topics)) or 'none'});"
                               " fusion needs the GX3 and the PHINS")
    if Path(out).resolve() == Path(log).resolve():
        raise LogFileError(f"--out {out} is the input log itself")
    alignment = alignment or Alignment.from_config(config)
    geometry = Geometry.from_config(config, q_b_to_mu=alignment.q_b_to_mu,
                                    **({} if alignment.gyro_bias_radps is None
                                       else {"gyro_bias_radps": alignment.gyro_bias_radps}))
    noise = ImuNoise.from_config(config)
    start_s = info.start_ns * 1e-9 if info.start_ns is not None else 0.0
    end_s = info.end_ns * 1e-9 if info.end_ns is not None else start_s
    origin_s = _first_sample_s(log, start_s)
    if span is not None and origin_s + span[0] >= end_s:
        raise LogFileError(f"--window {span[0]:g}:{span[1]:g} starts after the end of {log}, which is "
                           f"{end_s - origin_s:.1f} s long (the window is in seconds from its first GX3 or PHINS "
                           "sample, as in every command)")
    if export is not None and "/adv/raw" not in info.topics:
        raise LogFileError(f"{log}: no /adv/raw channel, so no current to write "
                           "(--current-csv/--netcdf need the ADV)")
    summary = FuseSummary()
    absolute = None if span is None else (origin_s + span[0], origin_s + min(span[1], 1e10))
    if absolute is not None and absolute[1] > end_s and math.isfinite(span[1]):
        summary.notes.append(f"--window {span[0]:g}:{span[1]:g} ends after the log, which holds "
                             f"{end_s - origin_s:.1f} s: fused up to its end")
    lo, hi = absolute or (origin_s, end_s)
    hi = min(hi, end_s)  # an open or too long --window: the log's end
    ref = alignment.reference_epoch_s
    if ref is not None and not start_s - OTHER_LOG_MARGIN_S <= ref <= end_s + OTHER_LOG_MARGIN_S:
        alignment = alignment.elsewhere()
        summary.notes.append(f"the alignment's reference epoch {ref:.1f} s lies outside this log "
                             f"({start_s:.1f}–{end_s:.1f} s): computed on another log, so its mount, gyro bias "
                             "and time offset are used but not its clock skew")
    has_adv = "/adv/raw" in info.topics
    current = CurrentStream(geometry.q_b_to_adv) if has_adv else None
    adv_settings = {"fs_hz": config.adv.sample_rate_hz, "coord_system": config.adv.coord_system}
    reader = items = iter_log_windows(log, window_s=window_s, span=absolute, info=info, background=background,
                                      adv_settings=adv_settings, orientation=False,  # the fusion does not use it
                                      then=_Aligner(alignment))
    if background:
        import scipy.signal  # noqa: F401 — the fusion's first block needs it (fusion.filters.kalman: start-up);
        # imported while the reader's child decodes the first window, which would otherwise be waited for
    first_item = next(items, None)
    first = None if first_item is None else first_item.window
    strapdown = None
    if first is not None and first.phins is not None and len(first.phins) > 1 and smooth:
        strapdown = StrapdownOptions(phins_rate_hz=1.0 / float(np.median(np.diff(first.phins.t_s))))
    if first is not None and first.phins is not None and needs_derivation(first.phins):
        ph = first.phins
        noise = derived_noise(noise, 1.0 / float(np.median(np.diff(ph.t_s))), lever_arm_m=geometry.lever_arm_m,
                              rates=not np.isfinite(ph.rates_b_radps).all(),
                              force=not np.isfinite(ph.accel_b_mps2).all())
        summary.notes.append("the PHINS sends no body rates / specific force (NMEA): derived from its attitude "
                             "and velocity (fusion.model.nav_derived), with the noise that implies")
    items = chain([] if first_item is None else [first_item], items)
    first_t = last_t = None

    def report() -> None:  # progress follows the fused samples, not the (earlier) reading
        if progress is not None:
            progress(0.0 if last_t is None else _fraction(last_t, lo, hi), summary)

    def on_window(read_s: float) -> None:
        report()

    inputs = _Inputs(items, current, summary, on_window, stop)
    motion_csv = MotionCsv(csv) if csv is not None else None
    try:
        with FusedLogWriter(out, background=background, geometry=geometry) as writer:
            writer.write_config({**to_dict(config), "source": config.source, "alignment": alignment.to_dict(),
                                 "fusion": {"model": model, "smooth": smooth, "lag_s": lag_s if smooth else None,
                                            "window_s": window_s}, **(run_config or {})}, start_s)

            events: list = []

            def emit_current(batch):
                if batch is None or batch.current is None:
                    return
                writer.write_current(batch.current)
                summary.adv_samples += len(batch.current.t_s)
                if export is not None:
                    export(batch, events, inputs.utc_offset_s)

            def fed():
                yield from inputs
                writer.finishing()  # the fusion's last results come at once now

            for result in iter_offline(fed(), model, geometry, noise, smooth=smooth, lag_s=lag_s,
                                       strapdown=strapdown):
                writer.write_motion(result, inputs.attitude.take(result.t_s))
                if motion_csv is not None:
                    motion_csv.write(result)
                events.extend(result.events)
                for e in result.events:
                    summary.events[e.kind] = summary.events.get(e.kind, 0) + 1
                summary.gx3_samples += len(result)
                if len(result):
                    first_t = result.t_s[0] if first_t is None else first_t
                    last_t = result.t_s[-1]
                    report()
                if current is not None:
                    emit_current(current.push(result))
            if current is not None:
                emit_current(current.flush())
    except KeyboardInterrupt:
        summary.interrupted = True
        raise
    except FusionError as exc:
        if span is None:
            raise
        raise FusionError(f"{log}, --window {span[0]:g}:{span[1]:g}: {exc}") from None
    finally:
        reader.close()  # the reading child, if the input ended early
        if motion_csv is not None:
            motion_csv.close()
        if export is not None:
            export.close()
        summary.wall_s = time.perf_counter() - started
        summary.log_span_s = 0.0 if first_t is None else float(last_t - first_t)
    if summary.gx3_samples == 0 and not summary.interrupted:
        raise FusionError(f"{log}: no GX3 sample overlaps the PHINS data"
                          + (" in the window" if span is not None else "") + ": nothing fused")
    if has_adv and summary.adv_samples == 0:
        summary.notes.append("the log has /adv/raw but no ADV sample in probe XYZ overlaps the fusion: no current")
    _warn_unusable(summary, export, hi - lo)
    if progress is not None:
        progress(1.0, summary)
    return summary


COVERAGE_MIN = 0.9
"""Least fraction of the span asked for (the log, or its --window) that a run fuses without a warning."""


def _warn_unusable(summary: FuseSummary, export: CurrentExport | None, wanted_s: float) -> None:
    """Warnings for a run whose outputs are complete but unusable, or partly: a filter that never
    converged (every sample is its start-up), a fusion that covers less than :data:`COVERAGE_MIN` of
    the ``wanted_s`` s asked for (a device that stopped early or started late: the rest has no
    motion, and its ADV samples no current), a current product whose every sample carries a flag
    against the current itself."""
    if not summary.interrupted and summary.log_span_s < COVERAGE_MIN * wanted_s - 10.0:
        summary.warnings.append(f"the fusion covers {summary.log_span_s:.1f} s of the {wanted_s:.1f} s asked for: "
                                "the GX3 and the PHINS overlap only there (one stopped early, started late or has "
                                "gaps); the rest has no motion, and its ADV samples no current (flag "
                                "fusion_missing)")
    if not summary.events.get("converged"):
        summary.warnings.append(f"the filter never converged over the {summary.log_span_s:.1f} s fused: the motion "
                                "is its start-up transient and the current is flagged fusion_filter_unsettled; "
                                "fuse a longer log (minutes)")
    if export is not None and export.samples and export.flagged == export.samples:
        summary.warnings.append(f"all {export.samples:,} current samples written carry a quality flag against the "
                                "current itself (qc_flag bit 1, 2, 8 or 16): none is usable as it stands")


def _fraction(read_s: float, lo: float, hi: float) -> float:
    if not math.isfinite(read_s) or hi <= lo:
        return 0.0
    return float(min(max((read_s - lo) / (hi - lo), 0.0), 1.0))
