"""A log's raw channels → disciplined samples, a few minutes at a time (bounded memory).

The windowed counterpart of :func:`acq.log.arrays.load_log_arrays` for logs of many hours:
one pass over ``/gx3/raw``, ``/phins/raw`` and ``/adv/raw`` in file order, and consecutive
windows ``[start, start + window_s)`` of disciplined time handed out as :class:`LogWindow` —
each sample in exactly one window, in order.

Decoding: each device's reads are kept end to end with the offset where each read ends and its
host time, and decoded a window at a time by the vectorised decoders — :class:`Gx3BatchDecoder`
(:mod:`acq.gx3.batch`, :mod:`acq.mip.batch`), :class:`PhinsBatchDecoder` (:mod:`acq.phins.stdbin_batch`;
NMEA through its streaming framer), :mod:`acq.nortek.adv_decode` for the ADV. They give exactly the
samples of the live streams of :mod:`acq.device.streams` fed read by read (``batch=False``, the
reference; tests/acq/log/test_log_windows.py compares them on clean and damaged logs): the same frames
(the batch decoders apply the framers' own rules), the same device times (one tick unwrapper in
arrival order) and the same host stamp — the read after which the streaming framer returns the
frame. That is the read holding the frame's last byte, or a later one when a candidate header
before the frame was still undecided (:func:`_release`: a false MIP header in garbage claims up
to 261 bytes), or, for the first GX3 frames, the read that decided the protocol. Bytes not
decided at the end of a window wait for the next one; at the end of the log they are dropped,
as the live stream (never flushed) drops them.

Clock discipline without seams: a window's samples are disciplined
(:class:`acq.clock.discipline.OfflineDiscipline`, the two-sided offline discipline) together with
``margin_s`` of samples before and after them, read ahead. The segmentation pass (the online
discipline that finds resets, steps and glitches) is one pass over the whole log, carried from
window to window and fed each sample once, so the segments are the whole record's. The offline
fit of a sample uses only the samples within about ±45 s of it (60 s LP windows, knots every
15 s), so with the default 60 s margins each window's stamps are those of a whole-record fit up
to the fit's own noise (tens of µs); the window boundary is decided once, by sample index, so no
sample is lost or repeated, and stamps stay increasing across it. Memory: one window plus two margins of
decoded samples per device (180 + 120 s by default).

A window is handed out once the reads have passed its end by ``margin_s + slack_s`` (reads
of different devices interleave in the file by host time, within seconds). With ``span``
(host times, s), reading starts ``margin_s`` before it — from the chunk index when the log
has one, so a window late in a long log is reached without decoding what precedes it — and
only samples within it are handed out.

PHINS ports carrying both NMEA and Std Bin: once a Std Bin epoch has been seen, NMEA epochs
are dropped (Std Bin has more); the whole-log reader :func:`read_channels` (behind
:func:`~acq.log.arrays.load_log_arrays`), which sees the whole port first, keeps Std Bin alone.

With ``background`` the reading and decoding run in a child process that sends each window
through a pipe as soon as it is ready (at most :data:`READ_AHEAD` windows wait), so a consumer such as
``polecal fuse`` works on one window while the next is decoded on another core.
"""

from __future__ import annotations

import bisect
import math
import queue
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import numpy as np
from mcap.reader import SeekingReader

from acq.clock.discipline import OfflineDiscipline
from acq.clock.tick_unwrap import TickUnwrapper
from acq.device.streams import SECONDS_PER_DAY, make_stream
from acq.errors import LogFileError
from acq.gx3.batch import decode_capture as gx3_decode_capture
from acq.gx3.framer import _accept_set, _Grammar, _ScanState
from acq.gx3.framer import scan as gx3_scan
from acq.gx3.table import FLAG_LITTLE_ENDIAN
from acq.helper_process import READER_NICENESS, start_helper
from acq.log.arrays import (
    PHINS_KEYS,
    adv_samples,
    gx3_from_table,
    gx3_table,
    is_gx3_sample,
    is_phins_sample,
    phins_from_table,
    phins_table,
)
from acq.log.reader import DECODE_ERRORS, LogInfo, iter_message_columns, open_log
from acq.message import FramerStats
from acq.mip.batch import _IMU_SPECS as _MIP_SPECS
from acq.mip.batch import decode_capture as mip_decode_capture
from acq.mip.batch import locate as mip_locate
from acq.mip.table import CHECKSUM_LEN as MIP_CHECKSUM_LEN
from acq.mip.table import HEADER_LEN as MIP_HEADER_LEN
from acq.nortek.adv_decode import AdvDecoder, AdvRows
from acq.phins.nmea_epoch import EpochAssembler, epoch_fields
from acq.phins.nmea_framer import NmeaFramer
from acq.phins.stdbin_batch import _INCOMPLETE as _STDBIN_INCOMPLETE
from acq.phins.stdbin_batch import _INVALID as _STDBIN_INVALID
from acq.phins.stdbin_batch import _candidates as stdbin_candidates
from acq.phins.stdbin_batch import decode_capture as stdbin_decode_capture
from acq.phins.stdbin_table import HEADERS as STDBIN_HEADERS
from acq.samples import AdvSamples, ImuSamples, NavSamples

__all__ = ["LogWindow", "iter_log_windows", "read_channels"]

WINDOW_S = 180.0
"""Default window length, s."""
MARGIN_S = 60.0
"""Default clock-discipline context on each side of a window, s."""
SLACK_S = 5.0
"""How far the reads must pass a window's margin before it is handed out (device interleave), s."""
DECODE_EVERY = 16_384
"""Reads between two decodes of the whole-log reader :func:`read_channels` (bounds its byte buffers)."""


@dataclass(frozen=True)
class LogWindow:
    """The samples of one window: disciplined times in ``[start_s, end_s)`` (s since the Unix
    epoch, host clock). A device absent from the log, or without samples here, is None.
    ``phins_has_rates``: every PHINS epoch carries body rates (and, Std Bin, specific force).
    ``read_s``: host time of the last read consumed (progress). The last window of a log holds
    every sample left, up to its end."""

    index: int
    start_s: float
    end_s: float
    gx3: ImuSamples | None
    phins: NavSamples | None
    adv: AdvSamples | None
    phins_has_rates: bool
    read_s: float


class _Clocked:
    """One device's decoded samples awaiting their window: host and device times (s) and a
    table of columns (name → (N, …) array), added a decoded block at a time."""

    def __init__(self):
        self.host = np.empty(0)
        self.dev = np.empty(0)
        self.table: dict[str, np.ndarray] | None = None
        self._parts: list[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]] = []
        self.emitted = 0          # leading entries already handed out (kept as left context)
        self.last_t = -math.inf
        self.dropped = 0          # samples of the device before the first entry (handed out, no longer context)
        self.clock: OfflineDiscipline | None = None  # one segmentation pass over the whole log (module docstring)

    def add(self, host: np.ndarray, dev: np.ndarray, table: dict[str, np.ndarray]) -> None:
        """Samples (N,) received at ``host`` with device times ``dev`` (NaN: none) and their columns."""
        if len(host):
            self._parts.append((np.asarray(host, dtype=float), np.asarray(dev, dtype=float), table))

    def _gather(self) -> None:
        if not self._parts:
            return
        parts = ([(self.host, self.dev, self.table)] if self.table is not None else []) + self._parts
        self._parts = []
        self.host = np.concatenate([p[0] for p in parts])
        self.dev = np.concatenate([p[1] for p in parts])
        self.table = {k: np.concatenate([p[2][k] for p in parts]) for k in parts[0][2]}

    def take(self, end_s: float, margin_s: float, final: bool) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Disciplined times and columns of the samples before ``end_s`` not handed out yet."""
        self._gather()
        n = len(self.host)
        if n <= self.emitted:
            return np.empty(0), {}
        host = np.maximum.accumulate(self.host)
        m = n if final else int(np.searchsorted(host, end_s + margin_s, side="right"))
        if m <= self.emitted:
            return np.empty(0), {}
        t = self._disciplined(m)
        a = self.emitted
        j = m if final else a + int(np.searchsorted(t[a:m], end_s, side="left"))
        first = a + int(np.searchsorted(t[a:j], self.last_t, side="right"))  # a seam never steps back
        times, rows = t[first:j], {k: v[first:j] for k, v in self.table.items()}
        if len(times):
            self.last_t = float(times[-1])
        keep_from = min(j, int(np.searchsorted(host[:j], end_s - margin_s, side="left")))
        self.dropped += keep_from
        self.host, self.dev = self.host[keep_from:], self.dev[keep_from:]
        self.table = {k: v[keep_from:] for k, v in self.table.items()}
        self.emitted = j - keep_from
        return times, rows

    def _disciplined(self, m: int) -> np.ndarray:
        """Disciplined times of the first ``m`` entries (:func:`acq.log.arrays.disciplined`, with the
        segmentation pass carried from window to window); host times where a sample has no device time."""
        host, dev = self.host[:m], self.dev[:m]
        if np.isnan(dev).any():
            self.clock = None  # a pass afresh from the first window without such a sample
            return host
        if self.clock is None:
            self.clock = OfflineDiscipline(start=self.dropped)
        return self.clock.fit(dev, host, self.dropped).t_s


class _Reader:
    """The decoders and buffers of one pass over a log."""

    def __init__(self, info: LogInfo, names: dict[str, str | None], batch: bool = True,
                 adv_settings: dict | None = None, keep_nmea: bool = False):
        present = set(info.topics)
        self.topic = {kind: f"/{name}/raw" for kind, name in names.items() if name and f"/{name}/raw" in present}
        self.decoders: dict[str, object] = {}
        if "gx3" in self.topic:
            self.decoders["gx3"] = Gx3BatchDecoder() if batch else _Gx3StreamDecoder(names["gx3"])
        if "phins" in self.topic:
            self.decoders["phins"] = PhinsBatchDecoder(keep_nmea) if batch \
                else _PhinsStreamDecoder(names["phins"], keep_nmea)
        if "adv" in self.topic:
            self.decoders["adv"] = _AdvBlocks(adv_settings)
        self.buffers = {kind: _Clocked() for kind in self.topic}
        self.held: dict[str, tuple[list[float], list[bytes]]] = {kind: ([], []) for kind in self.decoders}

    def hold_many(self, kind: str, hosts_s: list[float], datas: list[bytes]) -> None:
        """Keep reads (host times s, bytes) of the ``kind`` device for the next :meth:`feed_held`."""
        hosts, held = self.held[kind]
        hosts.extend(hosts_s)
        held.extend(datas)

    def feed_held(self) -> None:
        """The reads held since the last call to their decoders, a device at a time (its order kept)."""
        for kind, (hosts, datas) in self.held.items():
            if hosts:
                self.feed_many(kind, hosts, datas)
                hosts.clear()
                datas.clear()

    def feed_many(self, kind: str, hosts: list[float], datas: list[bytes]) -> None:
        """The reads (host times ``hosts`` s, bytes ``datas``) to the ``kind`` decoder, in turn (in one
        call where the decoder takes them so)."""
        decoder = self.decoders[kind]
        if hasattr(decoder, "feed_many"):
            decoder.feed_many(hosts, datas)
        else:
            for host_s, data in zip(hosts, datas, strict=True):
                decoder.feed(host_s, data)

    def window(self, index: int, start: float, end: float, margin: float, final: bool, read_s: float,
               span: tuple[float, float] | None, orientation: bool = True) -> LogWindow | None:
        for kind, decoder in self.decoders.items():
            self.buffers[kind].add(*decoder.decode(final))
        out: dict[str, object] = {"gx3": None, "phins": None, "adv": None}
        has_rates = True
        for kind, buf in self.buffers.items():
            t, table = buf.take(end, margin, final)
            if span is not None and len(t):
                inside = np.flatnonzero((t >= span[0]) & (t <= span[1]))
                t, table = t[inside], {k: v[inside] for k, v in table.items()}
            if not len(t):
                continue
            if kind == "gx3":
                out["gx3"] = gx3_from_table(t, table, orientation)
            elif kind == "phins":
                out["phins"], has_rates = phins_from_table(t, table)
            else:
                out["adv"] = adv_samples(t, AdvRows(**table))
        if all(v is None for v in out.values()):
            return None
        return LogWindow(index, start, end, out["gx3"], out["phins"], out["adv"], has_rates, read_s)


class _AdvBlocks:
    """The ADV's reads → usable velocity rows, a window at a time (:class:`acq.nortek.adv_decode.AdvDecoder`)."""

    def __init__(self, adv_settings: dict | None = None):
        self.decoder = AdvDecoder(**(adv_settings or {}))

    def feed(self, host_s: float, data: bytes) -> None:
        self.decoder.feed(host_s, data)

    def decode(self, final: bool = False) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        rows = self.decoder.decode(final)
        rows = rows.select(rows.usable)
        return rows.host_s, rows.t_dev_s, {n: getattr(rows, n) for n in _ADV_FIELDS}


_ADV_FIELDS = ("host_s", "t_dev_s", "vel_xyz_mps", "corr_pct", "pressure_dbar")


class _Gx3StreamDecoder:
    """The GX3 through the live stream (:class:`acq.device.streams.Gx3Stream`), one read at a time: the
    reference the batch path (:class:`Gx3BatchDecoder`) must equal."""

    def __init__(self, name: str):
        self.stream = make_stream("gx3", name, configure=False)
        self._host: list[float] = []
        self._dev: list[float] = []
        self._payloads: list[dict] = []

    def feed(self, host_s: float, data: bytes) -> None:
        for sample in self.stream.feed(data):
            if is_gx3_sample(sample.payload):
                self._host.append(host_s)
                self._dev.append(math.nan if sample.t_dev_s is None else sample.t_dev_s)
                self._payloads.append(sample.payload)

    def decode(self, final: bool = False) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        out = np.asarray(self._host, dtype=float), np.asarray(self._dev, dtype=float), gx3_table(self._payloads)
        self._host, self._dev, self._payloads = [], [], []
        return out


class _PhinsStreamDecoder:
    """The PHINS through the live stream (:class:`acq.device.streams.PhinsStream`, NMEA and Std Bin), one
    read at a time; once a Std Bin epoch has been seen, NMEA epochs are dropped (unless ``keep_nmea``)."""

    def __init__(self, name: str, keep_nmea: bool = False):
        self.stream = make_stream("phins", name, configure=False, protocol="both")
        self.keep_nmea = keep_nmea
        self.stdbin_seen = False
        self._host: list[float] = []
        self._dev: list[float] = []
        self._payloads: list[dict] = []

    def feed(self, host_s: float, data: bytes) -> None:
        for sample in self.stream.feed(data):
            payload = sample.payload
            if not is_phins_sample(payload):
                continue
            if payload.get("source") == "stdbin":
                self.stdbin_seen = True
            elif self.stdbin_seen and not self.keep_nmea:
                continue
            self._host.append(host_s)
            self._dev.append(math.nan if sample.t_dev_s is None else sample.t_dev_s)
            self._payloads.append(payload)

    def decode(self, final: bool = False) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        out = np.asarray(self._host, dtype=float), np.asarray(self._dev, dtype=float), phins_table(self._payloads)
        self._host, self._dev, self._payloads = [], [], []
        return out


class _Reads:
    """One device's reads not decoded yet: their bytes end to end, the end offset (exclusive) and
    host time (s) of each read."""

    def __init__(self):
        self.buf = bytearray()
        self.ends: list[int] = []
        self.hosts: list[float] = []

    def feed(self, host_s: float, data: bytes) -> None:
        if data:
            self.buf += data
            self.ends.append(len(self.buf))
            self.hosts.append(float(host_s))

    def feed_many(self, hosts: list[float], datas: list[bytes]) -> None:
        """:meth:`feed` of each read in turn (host times ``hosts`` s, bytes ``datas``)."""
        lengths = np.fromiter(map(len, datas), dtype=np.int64, count=len(datas))
        ends = np.cumsum(lengths) + len(self.buf)
        filled = lengths > 0
        self.buf += b"".join(datas)
        self.ends.extend(ends[filled].tolist())
        self.hosts.extend(np.asarray(hosts, dtype=float)[filled].tolist())

    def read_index(self, release: np.ndarray) -> np.ndarray:
        """Index of the read after which ``release`` (N,) bytes had arrived (the read completing them)."""
        return np.searchsorted(np.asarray(self.ends, dtype=np.int64), release, side="left")

    def host(self, release: np.ndarray) -> np.ndarray:
        """(N,) s: host time of the read completing each ``release`` byte count."""
        return np.asarray(self.hosts, dtype=float)[self.read_index(release)] if len(release) else np.empty(0)

    def consume(self, cut: int) -> int:
        """Drop the first ``cut`` bytes (decided) and the reads wholly inside them; how many reads."""
        k = bisect.bisect_right(self.ends, cut)
        del self.buf[:cut]
        self.ends = [e - cut for e in self.ends[k:]]
        self.hosts = self.hosts[k:]
        return k


def _outside(points: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Whether each point lies outside every one of the sorted, disjoint spans [start, end)."""
    if not len(starts):
        return np.ones(len(points), dtype=bool)
    i = np.searchsorted(starts, points, side="right") - 1
    return ~((i >= 0) & (points < ends[np.maximum(i, 0)]))


def _release(starts: np.ndarray, ends: np.ndarray, waits: np.ndarray, needs: np.ndarray) -> np.ndarray:
    """(N,) byte count after which a streaming framer returns each frame [start, end).

    A streaming framer decides positions in order and stops at the first one it cannot decide
    yet: a candidate header at ``waits`` (K,) outside every frame holds every later frame until
    ``needs`` (K,) bytes have arrived (its implied end), whether it then proves a frame or not.
    """
    if not len(waits):
        return ends
    held = np.maximum.accumulate(needs)
    k = np.searchsorted(waits, starts, side="left")
    return np.maximum(ends, np.where(k > 0, held[np.maximum(k - 1, 0)], 0))


def _sample_table(n: int, columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A :data:`acq.log.arrays.GX3_KEYS` table of ``n`` rows from decoded columns (NaN / False where absent)."""
    nan3 = np.full((n, 3), np.nan)
    table = {"ticks": columns.get("ticks", np.zeros(n, dtype=np.int64)).astype(np.int64),
             "gyro_radps": columns.get("gyro_radps", nan3), "accel_mps2": columns.get("accel_mps2", nan3),
             "mag_gauss": columns.get("mag_gauss", nan3), "has_mag": columns.get("has_mag", np.zeros(n, bool)),
             "orientation_matrix": columns.get("orientation_matrix", np.full((n, 3, 3), np.nan)),
             "has_matrix": columns.get("has_matrix", np.zeros(n, bool))}
    return {k: np.asarray(v, dtype=float) if k in ("gyro_radps", "accel_mps2", "mag_gauss", "orientation_matrix")
            else v for k, v in table.items()}


_INERTIAL = ("gyro_radps", "accel_mps2", "delta_theta_rad")  # a frame with one of these is a sample (Gx3Stream)
_GX3_GRAMMAR = _Grammar(_accept_set(None))
_GX3_LENGTHS = np.asarray(_GX3_GRAMMAR.lengths, dtype=np.int64)
_MIP_HAS = {name: f"has_{spec.name}" for spec in _MIP_SPECS for name in spec.si_names}


class Gx3BatchDecoder:
    """A GX3 port's reads (single-byte or MIP, detected as :class:`acq.gx3.port_framer.ImuPortFramer`
    does) decoded a window at a time by :mod:`acq.gx3.batch` / :mod:`acq.mip.batch`.

    The reads of a window are decoded end to end; bytes not decided yet (a frame cut by the
    window edge, a candidate header awaiting its length) wait for the next window. Each sample
    gets the host time of the read after which the streaming framer would have returned it
    (:func:`_release`) and its device time from the timer, unwrapped in arrival order by one
    :class:`acq.clock.tick_unwrap.TickUnwrapper` (62 500 ticks/s) as :class:`acq.device.streams.Gx3Stream`
    does — the same samples, stamps and device times as the stream fed read by read.
    """

    CONFIRM = 3  # frames a protocol must find first to be chosen (ImuPortFramer's default)

    def __init__(self):
        self.reads = _Reads()
        self.protocol = "auto"
        self.little_endian = False
        self.unwrapper = TickUnwrapper(62_500)

    def feed(self, host_s: float, data: bytes) -> None:
        self.reads.feed(host_s, data)

    def feed_many(self, hosts: list[float], datas: list[bytes]) -> None:
        """:meth:`feed` of each read in turn (host times ``hosts`` s, bytes ``datas``)."""
        self.reads.feed_many(hosts, datas)

    def decode(self, final: bool = False) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """(host (N,) s, device time (N,) s or NaN, :data:`~acq.log.arrays.GX3_KEYS` table) of the
        inertial samples returned by the reads fed so far (``final`` changes nothing: the live
        stream is never flushed)."""
        buf = bytes(self.reads.buf)
        detecting = self.protocol == "auto"
        if detecting:
            found = {"gx3": self._gx3_frames(buf), "mip": self._mip_frames(buf)}
            first = {}
            for name, (_, starts, ends, waits, needs) in found.items():
                release = _release(starts, ends, waits, needs)
                if len(release) >= self.CONFIRM:
                    first[name] = int(self.reads.read_index(release[self.CONFIRM - 1:self.CONFIRM])[0])
            if not first:
                return np.empty(0), np.empty(0), _sample_table(0, {})
            self.protocol = min(first, key=lambda k: (first[k], k != "gx3"))
            frames = found[self.protocol]
        else:
            frames = self._gx3_frames(buf) if self.protocol == "gx3" else self._mip_frames(buf)
        cut, starts, ends, waits, needs = frames
        release = _release(starts, ends, waits, needs)
        if detecting:  # frames found while detecting are held until the read that decided
            release = np.maximum(release, release[self.CONFIRM - 1])
        offsets, has_ticks, table = self._gx3_samples(buf[:cut]) if self.protocol == "gx3" \
            else self._mip_samples(buf[:cut])
        host = self.reads.host(release[np.searchsorted(starts, offsets)])
        dev = np.full(len(offsets), np.nan)
        if has_ticks.any():
            dev[has_ticks] = self.unwrapper.update_many(table["ticks"][has_ticks])
        self.reads.consume(cut)
        keep = table.pop("_output")
        return host[keep], dev[keep], {k: v[keep] for k, v in table.items()}

    @staticmethod
    def _gx3_frames(buf: bytes):
        """Single-byte framing of ``buf``: (decided bytes, frame starts and ends, waiting headers and their needs)."""
        runs, cut = gx3_scan(buf, 0, _GX3_GRAMMAR, _ScanState(), FramerStats(), final=False, max_run=len(buf) + 1)
        lengths = [_GX3_LENGTHS[h] for _, h, _ in runs]
        starts = np.concatenate([s + n * np.arange(k, dtype=np.int64) for (s, _, k), n in zip(runs, lengths,
                                                                                            strict=True)]) \
            if runs else np.empty(0, dtype=np.int64)
        ends = starts + np.repeat(np.asarray(lengths, dtype=np.int64), [k for _, _, k in runs])
        arr = np.frombuffer(buf, dtype=np.uint8, count=cut)
        heads = np.flatnonzero(_GX3_LENGTHS[arr] > 0)
        heads = heads[_outside(heads, starts, ends)]
        return cut, starts, ends, heads, heads + _GX3_LENGTHS[arr[heads]]

    @staticmethod
    def _mip_frames(buf: bytes):
        """MIP framing of ``buf`` (:func:`acq.mip.batch.locate`, not final), as :meth:`_gx3_frames`."""
        found = mip_locate(buf, final=False)
        cut = found.consumed
        starts, ends = found.starts, found.starts + found.lengths
        arr = np.frombuffer(buf, dtype=np.uint8)
        cand = np.flatnonzero((arr[:-1] == 0x75) & (arr[1:] == 0x65)) if len(arr) >= 2 else np.empty(0, np.int64)
        cand = cand[(cand < cut) & (cand + MIP_HEADER_LEN <= len(arr))]
        cand = cand[_outside(cand, starts, ends)]
        needs = cand + arr[cand + 3].astype(np.int64) + MIP_HEADER_LEN + MIP_CHECKSUM_LEN
        return cut, starts, ends, cand, needs

    def _gx3_samples(self, buf: bytes):
        """(offsets, has-ticks, table + ``_output`` mask) of the single-byte samples in ``buf``."""
        cap = gx3_decode_capture(buf, little_endian=self.little_endian)
        for frame in cap.replies:
            if frame.raw[0] == 0xDB:  # the framer follows the announced byte order
                self.little_endian = bool(frame.message.raw["flags"] & FLAG_LITTLE_ENDIAN)
        tables = [t for t in cap.tables.values() if any(k in t.fields for k in _INERTIAL)]
        parts = []
        for t in tables:
            n = len(t)
            cols = dict(t.fields)
            cols["has_mag"] = np.full(n, "mag_gauss" in t.fields)
            cols["has_matrix"] = np.full(n, "orientation_matrix" in t.fields)
            table = _sample_table(n, cols)
            table["_output"] = np.full(n, "gyro_radps" in t.fields)
            parts.append((t.offset, np.full(n, "ticks" in t.fields), table))
        return _merge_by_offset(parts)

    @staticmethod
    def _mip_samples(buf: bytes):
        """As :meth:`_gx3_samples`, for MIP IMU packets."""
        imu = mip_decode_capture(buf).imu
        names = imu.dtype.names
        has = {k: imu[_MIP_HAS[k]] if _MIP_HAS[k] in names else np.zeros(len(imu), bool) for k in
               ("gyro_radps", "accel_mps2", "delta_theta_rad", "mag_gauss", "orientation_matrix", "ticks")}
        sample = has["gyro_radps"] | has["accel_mps2"] | has["delta_theta_rad"]
        cols = {k: imu[k] for k in ("ticks", "gyro_radps", "accel_mps2", "mag_gauss", "orientation_matrix")
                if k in names}
        for k in ("gyro_radps", "accel_mps2", "mag_gauss", "orientation_matrix"):
            if k in cols:  # a packet without the field has NaN there already, as the stream's payload has no key
                cols[k] = np.where(has[k].reshape((-1,) + (1,) * (cols[k].ndim - 1)), cols[k], np.nan)
        if "ticks" in cols:
            cols["ticks"] = np.where(has["ticks"], cols["ticks"], 0)
        cols["has_mag"], cols["has_matrix"] = has["mag_gauss"], has["orientation_matrix"]
        table = {k: v[sample] for k, v in _sample_table(len(imu), cols).items()}
        table["_output"] = has["gyro_radps"][sample]
        return imu["offset"][sample], has["ticks"][sample], table


def _merge_by_offset(parts: list[tuple[np.ndarray, np.ndarray, dict]]):
    """(offsets, flags, table) of several (offsets, flags, table) parts, rows in stream order."""
    if not parts:
        return np.empty(0, dtype=np.int64), np.zeros(0, bool), {**_sample_table(0, {}), "_output": np.zeros(0, bool)}
    if len(parts) == 1:
        return parts[0]
    offsets = np.concatenate([p[0] for p in parts])
    order = np.argsort(offsets, kind="stable")
    flags = np.concatenate([p[1] for p in parts])[order]
    table = {k: np.concatenate([p[2][k] for p in parts])[order] for k in parts[0][2]}
    return offsets[order], flags, table


_STDBIN_HEAD = np.zeros(256, dtype=np.int64)  # version byte → header size (0: not a version)
for _v, _h in STDBIN_HEADERS.items():
    _STDBIN_HEAD[_v] = _h.size
_PHINS_FLOATS = ("utc_s", "roll_rad", "pitch_rad", "heading_rad", "rates_b_radps", "vel_ned_mps", "accel_b_mps2",
                 "lat_deg", "lon_deg", "depth_m")


_NMEA_EPOCH_KEYS = ("time_utc_s", *PHINS_KEYS)
"""The NMEA epoch fields the batch decoder keeps: its time of day and the table's (:func:`phins_table`)."""


class PhinsBatchDecoder:
    """A PHINS port's reads (Std Bin, NMEA or both) decoded as :class:`acq.device.streams.PhinsStream`
    decodes them, with Std Bin a window at a time by :mod:`acq.phins.stdbin_batch`.

    Std Bin telegrams are stamped as :class:`Gx3BatchDecoder` stamps frames and their 100 µs
    validity time unwrapped across midnight (:class:`acq.clock.tick_unwrap.TickUnwrapper`). NMEA: the
    reads since the last :meth:`decode` go through the streaming framer in one call (its vectorised
    path) and the epoch assembler frame by frame; an epoch is stamped with the read in which the
    frame closing it became complete — its line end, or the byte after it when it has none (the
    framer holds a sentence that may still grow one) — the read the live stream decodes it in.
    Epochs are kept in stream order (read, then offset); once a Std Bin epoch has
    been seen, NMEA epochs are dropped — unless ``keep_nmea`` (the whole-log reader
    :func:`read_channels` decides once it has seen the whole port). The table's ``stdbin`` column
    says which epochs are Std Bin.
    """

    def __init__(self, keep_nmea: bool = False):
        self.reads = _Reads()
        self.keep_nmea = keep_nmea
        self.nmea = NmeaFramer()
        self.epochs = EpochAssembler(merge=partial(epoch_fields, keys=_NMEA_EPOCH_KEYS))
        self.nmea_time = TickUnwrapper(1_000_000, modulus=SECONDS_PER_DAY * 1_000_000)
        self.stdbin_time = TickUnwrapper(10_000, modulus=SECONDS_PER_DAY * 10_000)
        self.stdbin_seen = False
        self._first_read = 0    # stream index of the first read in self.reads
        self.nmea_reads = _Reads()  # the reads from the first byte the NMEA framer still holds (those end it)
        self._nmea_first_read = 0   # stream index of the first read in self.nmea_reads
        self._nmea_base = 0         # stream offset of self.nmea_reads.buf[0]
        self._nmea_rows: list[tuple[int, int, float, float, dict]] = []  # read, offset, host, dev, payload

    def feed(self, host_s: float, data: bytes) -> None:
        self.reads.feed(host_s, data)
        self.nmea_reads.feed(host_s, data)

    def feed_many(self, hosts: list[float], datas: list[bytes]) -> None:
        """:meth:`feed` of each read in turn (host times ``hosts`` s, bytes ``datas``)."""
        self.reads.feed_many(hosts, datas)
        self.nmea_reads.feed_many(hosts, datas)

    def _frame_nmea(self) -> None:
        """The NMEA epochs of the reads fed since the last call (class docstring)."""
        reads = self.nmea_reads
        base = self._nmea_base
        for frame in self.nmea.feed(bytes(reads.buf[self.nmea.buffered:])):  # the framer holds the rest
            if frame.message.type.startswith(("unknown", "malformed")):
                continue  # on a mixed port (PhinsPortFramer)
            epochs = self.epochs.push(frame.message)
            if not epochs:
                continue
            raw = frame.raw
            complete = frame.offset - base + len(raw) + (0 if raw.endswith(b"\n") else 1)  # bytes it needed
            k = bisect.bisect_left(reads.ends, complete)
            for epoch in epochs:
                self._nmea_epoch(epoch, frame.offset, reads.hosts[k], self._nmea_first_read + k)
        cut = len(reads.buf) - self.nmea.buffered
        self._nmea_first_read += reads.consume(cut)
        self._nmea_base += cut

    def _nmea_epoch(self, fields: dict, offset: int, host_s: float, read: int) -> None:
        payload = {"type": "epoch", **fields}
        if not is_phins_sample(payload):
            return
        t_day = fields.get("time_utc_s")
        dev = math.nan
        if t_day is not None and t_day == t_day:
            dev = self.nmea_time.update(int(round(t_day * 1e6)) % (SECONDS_PER_DAY * 1_000_000))
        self._nmea_rows.append((read, offset, host_s, dev, payload))

    def decode(self, final: bool = False) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """(host (N,) s, device time (N,) s or NaN, :data:`~acq.log.arrays.PHINS_KEYS` table) of the
        navigation epochs returned by the reads fed so far."""
        self._frame_nmea()
        buf = bytes(self.reads.buf)
        cap = stdbin_decode_capture(buf)
        cut = len(buf) - cap.buffered
        starts, ends = cap.offset, cap.offset + cap.length
        cand, status, _, size = stdbin_candidates(np.frombuffer(buf, dtype=np.uint8))
        free = (cand < cut) & (status != _STDBIN_INCOMPLETE)
        cand, status, size = cand[free], status[free], size[free]
        free = _outside(cand, starts, ends)
        cand, status, size = cand[free], status[free], size[free]
        # the framer waits for the version byte, then the header, then (consistent header) the telegram
        head = _STDBIN_HEAD[np.frombuffer(buf, dtype=np.uint8)[cand + 2]]
        needs = np.where(status != _STDBIN_INVALID, cand + size, np.where(head > 0, cand + head, cand + 3))
        release = _release(starts, ends, cand, needs)
        read = self._first_read + self.reads.read_index(release)
        host = self.reads.host(release)
        dev = self.stdbin_time.update_many(cap.raw["header.validity_time_100us"]) if len(cap) \
            else np.empty(0)
        keep = cap.has("attitude_heading")
        names = cap.fields.dtype.names or ()
        n = len(cap)
        table = {k: cap.fields[k].astype(float) if k in names else np.full((n, 3) if k in _VECTORS else n, np.nan)
                 for k in _PHINS_FLOATS}
        table["has_utc"] = cap.has("system_date")
        table["stdbin"] = np.ones(n, dtype=bool)
        table = {k: v[keep] for k, v in table.items()}
        read, offsets, host, dev = read[keep], starts[keep], host[keep], dev[keep]
        self._first_read += self.reads.consume(cut)
        return self._merged(read, offsets, host, dev, table)

    def _merged(self, read, offsets, host, dev, table):
        """Std Bin and NMEA epochs in stream order; NMEA ones after the first Std Bin one dropped
        (unless ``keep_nmea``)."""
        rows, self._nmea_rows = self._nmea_rows, []
        if rows:
            nmea = phins_table([r[4] for r in rows])
            read = np.concatenate([read, [r[0] for r in rows]])
            offsets = np.concatenate([offsets, [r[1] for r in rows]])
            host = np.concatenate([host, [r[2] for r in rows]])
            dev = np.concatenate([dev, [r[3] for r in rows]])
            table = {k: np.concatenate([table[k], nmea[k]]) for k in table}
            order = np.lexsort((offsets, read))
            host, dev = host[order], dev[order]
            table = {k: v[order] for k, v in table.items()}
            stdbin = table["stdbin"]
            seen = np.maximum.accumulate(stdbin) | self.stdbin_seen
            keep = stdbin | ~seen | self.keep_nmea
            host, dev, table = host[keep], dev[keep], {k: v[keep] for k, v in table.items()}
            self.stdbin_seen = bool(seen[-1]) if len(seen) else self.stdbin_seen
        elif len(host):
            self.stdbin_seen = True
        return host, dev, table


_VECTORS = ("rates_b_radps", "vel_ned_mps", "accel_b_mps2")


class _ReadBatch(NamedTuple):
    """A batch of raw reads in file order: each one's channel id (N,), host time ``t_s`` (N,) s and
    bytes, and the channel ids of each device kind among them."""

    channel_ids: np.ndarray
    t_s: np.ndarray
    datas: list[bytes]
    kinds: dict[str, list[int]]

    def hold(self, reader: _Reader, i: int, j: int) -> None:
        """Reads ``i`` … ``j − 1`` into ``reader``'s held reads, a device at a time, in file order."""
        ids, t_s = self.channel_ids[i:j], self.t_s[i:j]
        if len(self.kinds) == 1:
            reader.hold_many(next(iter(self.kinds)), t_s.tolist(), self.datas[i:j])
            return
        for kind, channel_ids in self.kinds.items():
            rows = np.flatnonzero(np.isin(ids, channel_ids))
            if rows.size:
                datas = self.datas
                reader.hold_many(kind, t_s[rows].tolist(), [datas[k] for k in (rows + i).tolist()])


SEEK_BATCH = 4096
"""Messages a batch of :func:`_messages` holds when a span is read through the mcap index."""


def _messages(info: LogInfo, topics: dict[str, str], lo_ns: int | None, hi_ns: int | None) -> Iterator[_ReadBatch]:
    """Batches of the raw reads in file order, within [lo_ns, hi_ns) if given: a chunk at a time from
    the whole file (:func:`acq.log.reader.iter_message_columns`), :data:`SEEK_BATCH` at a time from
    the index."""
    kind_of = {topic: kind for kind, topic in topics.items()}
    if lo_ns is None or not info.indexed:
        for columns in iter_message_columns(info.path, topics=list(kind_of)):
            ids = np.array(columns.channel_ids)
            t_ns = np.array(columns.log_times, dtype=np.uint64)  # MCAP's uint64, whatever a log holds
            datas = columns.datas
            if lo_ns is not None or hi_ns is not None:
                inside = np.ones(len(t_ns), dtype=bool)
                if lo_ns is not None:
                    inside &= t_ns >= lo_ns
                if hi_ns is not None:
                    inside &= t_ns < hi_ns
                rows = np.flatnonzero(inside)
                ids, t_ns, datas = ids[rows], t_ns[rows], [datas[k] for k in rows.tolist()]
            if len(ids):
                yield _ReadBatch(ids, t_ns * 1e-9, datas, _by_kind(columns.topics, kind_of))
        return
    with open(info.path, "rb") as f:
        try:
            batch: list = []
            topics_of: dict[int, str] = {}
            for _, channel, message in SeekingReader(f).iter_messages(list(kind_of), log_time_order=False,
                                                                      starting_at=lo_ns, ending_before=hi_ns):
                topics_of[channel.id] = channel.topic
                batch.append((channel.id, message.log_time, message.data))
                if len(batch) == SEEK_BATCH:
                    yield _seek_reads(batch, _by_kind(topics_of, kind_of))
                    batch = []
            if batch:
                yield _seek_reads(batch, _by_kind(topics_of, kind_of))
        except (*DECODE_ERRORS, EOFError) as exc:
            raise LogFileError(f"log file {info.path} is damaged: {exc}; `polecal recover {info.path}` "
                               "rewrites it into a valid file") from None


def _by_kind(topics_of: dict[int, str], kind_of: dict[str, str]) -> dict[str, list[int]]:
    """Device kind → its channel ids, from channel id → topic and topic → kind."""
    kinds: dict[str, list[int]] = {}
    for channel_id, topic in topics_of.items():
        kinds.setdefault(kind_of[topic], []).append(channel_id)
    return kinds


def _seek_reads(batch: list[tuple[int, int, bytes]], kinds: dict[str, list[int]]) -> _ReadBatch:
    ids, t_ns, datas = zip(*batch, strict=True)
    return _ReadBatch(np.array(ids), np.array(t_ns, dtype=np.uint64) * 1e-9, list(datas), kinds)


def iter_log_windows(path, *, window_s: float = WINDOW_S, margin_s: float = MARGIN_S, slack_s: float = SLACK_S,
                     span: tuple[float, float] | None = None, gx3: str = "gx3", phins: str = "phins",
                     adv: str = "adv", info: LogInfo | None = None, batch: bool = True,
                     background: bool = False, adv_settings: dict | None = None,
                     orientation: bool = True, then: Callable[[Iterator[LogWindow]], Iterator] | None = None
                     ) -> Iterator:
    """Windows of the log at ``path`` (module docstring).

    window_s, margin_s, slack_s : s. span : (t0, t1) host times (s since the Unix epoch) to
    keep, or None. gx3, phins, adv : device names (topics ``/<name>/raw``). info : the log's
    :func:`acq.log.reader.open_log` description, if already read. batch : decode the GX3 and
    PHINS reads a window at a time with the vectorised decoders (:class:`Gx3BatchDecoder`,
    :class:`PhinsBatchDecoder`: the same samples and stamps) instead of one read at a time
    through the live streams. background : read and decode in a child process, started at once
    (before the first window is asked for) and a window ahead of the consumer (the same windows;
    an error there is raised here). adv_settings : the
    Vector's ``fs_hz`` and ``coord_system`` until its own configuration is seen
    (:class:`acq.nortek.adv_decode.AdvDecoder`). orientation : give the GX3's own orientation
    (``q_mu_to_w``, from its matrices) when it sends one; False: leave it out (the fusion does not
    use it, and turning a window's matrices into quaternions costs more than decoding them).
    then : a function of the windows' iterator whose items are given instead of the windows, run
    where the windows are made — in the child with ``background``, so that the consumer's first
    step on each window overlaps with its own work too (with ``spawn``, it must pickle).
    """
    if not (window_s > 0 and margin_s > 0 and slack_s >= 0):
        raise ValueError(f"need window_s > 0, margin_s > 0, slack_s ≥ 0, got {window_s}, {margin_s}, {slack_s}")
    info = info or open_log(path)
    names = {"gx3": gx3, "phins": phins, "adv": adv}
    if not any(f"/{name}/raw" in info.topics for name in names.values()):
        raise LogFileError(f"{path}: none of /{gx3}/raw, /{phins}/raw, /{adv}/raw is in this log")
    options = {"window_s": window_s, "margin_s": margin_s, "slack_s": slack_s, "span": span, "names": names,
               "batch": batch, "adv_settings": adv_settings, "orientation": orientation}
    return _windows_from_child(path, info, options, then) if background else _items(path, info, options, then)


def _items(path, info: LogInfo, options: dict, then=None) -> Iterator:
    """The windows of :func:`_windows`, or the items of ``then`` of them (:func:`iter_log_windows`)."""
    windows = _windows(path, info, **options)
    return windows if then is None else then(windows)


def _windows(path, info: LogInfo, *, window_s: float, margin_s: float, slack_s: float,
             span: tuple[float, float] | None, names: dict[str, str], batch: bool,
             adv_settings: dict | None, orientation: bool = True) -> Iterator[LogWindow]:
    reader = _Reader(info, names, batch, adv_settings)
    lo_ns = hi_ns = None
    if span is not None:
        lo_ns = max(0, int((span[0] - margin_s) * 1e9))
        hi_ns = int(min(span[1] + margin_s, 1e10) * 1e9)
    index, end, read_s = 0, None, math.nan
    close = math.inf  # read time past which the window ending at ``end`` is complete
    for reads in _messages(info, reader.topic, lo_ns, hi_ns):
        t, n, i = reads.t_s, len(reads.t_s), 0
        if end is None:
            end = float(t[0]) + window_s
            close = end + margin_s + slack_s
        while i < n:  # hold the reads up to the first one past ``close``; it closes the window(s) first
            past = np.flatnonzero(t[i:] > close)
            j = i + int(past[0]) if past.size else n
            reads.hold(reader, i, j)
            if j == n:
                break
            read_s = float(t[j])
            reader.feed_held()
            while read_s > close:
                window = reader.window(index, end - window_s, end, margin_s, False, read_s, span, orientation)
                if window is not None:
                    yield window
                    index += 1
                end += window_s
                close = end + margin_s + slack_s
            i = j
        read_s = float(t[-1])
    if end is not None:
        reader.feed_held()
        window = reader.window(index, end - window_s, end, margin_s, True, read_s, span, orientation)
        if window is not None:
            yield window


def read_channels(path, info: LogInfo, names: dict[str, str | None], *, batch: bool = True,
                  adv_settings: dict | None = None, progress=None,
                  decode_every: int = DECODE_EVERY) -> dict[str, tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]]:
    """Every sample of the raw channels of the log at ``path``, in one pass, not yet disciplined.

    names : device kind (``gx3``, ``phins``, ``adv``) → device name (topic ``/<name>/raw``); None
    leaves a channel unread. Returns {kind: (host (N,) s, device time (N,) s or NaN, table)} for each
    channel present: the :data:`~acq.log.arrays.GX3_KEYS` / :data:`~acq.log.arrays.PHINS_KEYS` tables,
    the ADV's usable :class:`~acq.nortek.adv_decode.AdvRows` fields. The reads are decoded every
    ``decode_every`` reads by the decoders of :func:`iter_log_windows` (``batch``: the vectorised ones,
    else the live streams read by read — the same samples). A PHINS port that carried Std Bin gives its
    Std Bin epochs alone (more fields than NMEA), judged on the whole port. ``progress`` is called now
    and then with the fraction (0–1) of the reads done.
    """
    reader = _Reader(info, names, batch, adv_settings, keep_nmea=True)
    parts: dict[str, list] = {kind: [] for kind in reader.decoders}

    def decode(final: bool = False) -> None:
        reader.feed_held()
        for kind, decoder in reader.decoders.items():
            parts[kind].append(decoder.decode(final))

    total = max(1, sum(info.topics[topic].message_count for topic in reader.topic.values()))
    done = 0
    for reads in _messages(info, reader.topic, None, None):
        n, i = len(reads.t_s), 0
        while i < n:  # up to the next multiple of decode_every (and of 256, with progress) reads
            j = min(n, i + decode_every - done % decode_every)
            if progress is not None:
                j = min(j, i + 256 - done % 256)
            reads.hold(reader, i, j)
            done += j - i
            if done % decode_every == 0:
                decode()
            if progress is not None and done % 256 == 0:
                progress(done / total)
            i = j
    decode(final=True)
    out = {}
    for kind in reader.decoders:
        host, dev = (np.concatenate([p[i] for p in parts[kind]]) for i in (0, 1))
        table = {k: np.concatenate([p[2][k] for p in parts[kind]]) for k in parts[kind][0][2]}
        if kind == "phins" and table["stdbin"].any() and not table["stdbin"].all():
            keep = table["stdbin"]
            host, dev, table = host[keep], dev[keep], {k: v[keep] for k, v in table.items()}
        out[kind] = (host, dev, table)
    return out


def _serve_windows(conn, path, info: LogInfo, options: dict, then=None) -> None:
    """The child of :func:`_windows_from_child`: send ("window", w) for each window (or each item of
    ``then`` of them), then ("end", None) or ("error", exception). A helper (:mod:`acq.helper_process`:
    Ctrl-C and SIGTERM are the parent's, its priority below the parent's); a gone parent ends it,
    and the parent's close() kills it."""
    try:
        for item in _items(path, info, options, then):
            conn.send(("window", item))
        conn.send(("end", None))
    except OSError:
        pass
    except Exception as exc:
        try:
            conn.send(("error", exc))
        except OSError:
            pass
    finally:
        conn.close()


READ_AHEAD = 6
"""Windows the background reader may have decoded before the consumer takes them (memory: this many
windows and the one in use, ~2.3 MB each for 180 s of a 100 Hz GX3, a 20 Hz PHINS and a 16 Hz ADV).
Six let it decode on through the consumer's start-up — the fusion's first blocks import scipy.signal,
0.7–1 s — where two had it wait after 0.5 s."""


def _windows_from_child(path, info: LogInfo, options: dict, then=None) -> Iterator:
    """The windows of :func:`_windows` (or the items of ``then`` of them), computed by a child process
    that starts now (before the first window is asked for: the consumer may prepare meanwhile); a
    receiving thread holds up to :data:`READ_AHEAD` of them, so the child decodes on while the
    consumer works."""
    process, receive = start_helper(_serve_windows, (path, info, options, then), name="polecal-log-reader",
                                    niceness=READER_NICENESS, duplex=False, daemon=True)
    ready: queue.Queue = queue.Queue(maxsize=READ_AHEAD)
    stop = threading.Event()

    def pull() -> None:
        while not stop.is_set():
            try:
                item = receive.recv()
            except (EOFError, OSError):
                item = ("lost", None)
            while not stop.is_set():
                try:
                    ready.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if item[0] != "window":
                return

    puller = threading.Thread(target=pull, name="polecal-log-receiver", daemon=True)
    puller.start()
    return _ChildWindows(path, process, ready, stop, lambda: (puller.join(), receive.close()))


class _ChildWindows:
    """The windows (or ``then``'s items) the receiving thread of :func:`_windows_from_child` puts in
    ``ready``, as an iterator; :meth:`close` — at the end, on the child's error, or when the consumer closes or drops
    it, even before its first window — stops the child and calls ``release()``."""

    def __init__(self, path, process, ready: queue.Queue, stop: threading.Event, release) -> None:
        self.path, self.process, self.ready, self.stop, self.release = path, process, ready, stop, release
        self.closed = False

    def __iter__(self) -> _ChildWindows:
        return self

    def __next__(self):
        if self.closed:
            raise StopIteration
        kind, value = self.ready.get()
        if kind == "window":
            return value
        self.close()
        if kind == "error":
            raise value
        if kind == "lost":
            raise LogFileError(f"{self.path}: the log reader process ended unexpectedly")
        raise StopIteration

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.stop.set()
        if self.process.is_alive():
            self.process.kill()  # it ignores SIGTERM (_serve_windows)
        self.process.join()
        self.release()

    def __del__(self) -> None:
        self.close()
