"""A log's raw channels → disciplined samples, a few minutes at a time (bounded memory).

The windowed counterpart of :func:`acq.log_arrays.load_log_arrays` for logs of many hours:
one pass over ``/gx3/raw``, ``/phins/raw`` and ``/adv/raw`` in file order, each device's reads
fed to the same decoders (:mod:`acq.streams` for the GX3 and PHINS, :mod:`acq.adv_decode` for
the ADV), and consecutive windows ``[start, start + window_s)`` of disciplined time handed out
as :class:`LogWindow` — each sample in exactly one window, in order.

Clock discipline without seams: a window's samples are disciplined
(:func:`acq.log_arrays.disciplined`, the two-sided offline discipline) together with
``margin_s`` of samples before and after them, read ahead. The offline fit of a sample uses
only the samples within about ±45 s of it (60 s LP windows, knots every 15 s), so with the
default 60 s margins each window's stamps are those of a whole-record fit up to the fit's own
noise (tens of µs); the window boundary is decided once, by sample index, so no sample is
lost or repeated, and stamps stay increasing across it. Memory: one window plus two margins of
decoded samples per device (180 + 120 s by default).

A window is handed out once the reads have passed its end by ``margin_s + slack_s`` (reads
of different devices interleave in the file by host time, within seconds). With ``span``
(host times, s), reading starts ``margin_s`` before it — from the chunk index when the log
has one, so a window late in a long log is reached without decoding what precedes it — and
only samples within it are handed out.

PHINS ports carrying both NMEA and Std Bin: once a Std Bin epoch has been seen, NMEA epochs
are dropped (Std Bin has more), as :func:`~acq.log_arrays.load_log_arrays` does for a whole log.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import SeekingReader

from acq.adv_decode import AdvDecoder, AdvRows
from acq.errors import LogFileError
from acq.log_arrays import adv_samples, disciplined, gx3_samples, is_gx3_sample, is_phins_sample, phins_samples
from acq.mcap_read import LogInfo, iter_messages, open_log
from acq.samples import AdvSamples, ImuSamples, NavSamples
from acq.streams import make_stream

__all__ = ["LogWindow", "iter_log_windows"]

WINDOW_S = 180.0
"""Default window length, s."""
MARGIN_S = 60.0
"""Default clock-discipline context on each side of a window, s."""
SLACK_S = 5.0
"""How far the reads must pass a window's margin before it is handed out (device interleave), s."""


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
    """One device's decoded samples awaiting their window: host and device times (s) and items."""

    def __init__(self):
        self.host: list[float] = []
        self.dev: list[float] = []
        self.items: list = []
        self.emitted = 0          # leading entries already handed out (kept as left context)
        self.last_t = -math.inf

    def add(self, host: float, dev: float | None, item) -> None:
        self.host.append(host)
        self.dev.append(math.nan if dev is None else dev)
        self.items.append(item)

    def take(self, end_s: float, margin_s: float, final: bool) -> tuple[np.ndarray, list]:
        """Disciplined times and items of the samples before ``end_s`` not handed out yet."""
        n = len(self.host)
        if n <= self.emitted:
            return np.empty(0), []
        host = np.maximum.accumulate(np.asarray(self.host))
        m = n if final else int(np.searchsorted(host, end_s + margin_s, side="right"))
        if m <= self.emitted:
            return np.empty(0), []
        t = disciplined(np.asarray(self.host[:m]), np.asarray(self.dev[:m]))
        a = self.emitted
        j = m if final else a + int(np.searchsorted(t[a:m], end_s, side="left"))
        first = a + int(np.searchsorted(t[a:j], self.last_t, side="right"))  # a seam never steps back
        times, items = t[first:j], self.items[first:j]
        if len(times):
            self.last_t = float(times[-1])
        keep_from = min(j, int(np.searchsorted(host[:j], end_s - margin_s, side="left")))
        del self.host[:keep_from], self.dev[:keep_from], self.items[:keep_from]
        self.emitted = j - keep_from
        return times, items


class _Reader:
    """The decoders and buffers of one pass over a log."""

    def __init__(self, info: LogInfo, names: dict[str, str]):
        present = set(info.topics)
        self.topic = {kind: f"/{name}/raw" for kind, name in names.items() if f"/{name}/raw" in present}
        self.gx3 = make_stream("gx3", names["gx3"], configure=False) if "gx3" in self.topic else None
        self.phins = make_stream("phins", names["phins"], configure=False, protocol="both") \
            if "phins" in self.topic else None
        self.adv = AdvDecoder() if "adv" in self.topic else None
        self.buffers = {kind: _Clocked() for kind in self.topic}
        self.stdbin_seen = False
        self.phins_rates = True

    def feed(self, kind: str, host_s: float, data: bytes) -> None:
        if kind == "gx3":
            buf = self.buffers["gx3"]
            for sample in self.gx3.feed(data):
                if is_gx3_sample(sample.payload):
                    buf.add(host_s, sample.t_dev_s, sample.payload)
        elif kind == "phins":
            buf = self.buffers["phins"]
            for sample in self.phins.feed(data):
                payload = sample.payload
                if not is_phins_sample(payload):
                    continue
                if payload.get("source") == "stdbin":
                    self.stdbin_seen = True
                elif self.stdbin_seen:
                    continue
                buf.add(host_s, sample.t_dev_s, payload)
        else:
            self.adv.feed(host_s, data)

    def _decode_adv(self, final: bool) -> None:
        rows = self.adv.decode(final)
        rows = rows.select(rows.usable)
        buf = self.buffers["adv"]
        for i in range(len(rows)):
            buf.add(float(rows.host_s[i]), float(rows.t_dev_s[i]), rows.select(slice(i, i + 1)))

    def window(self, index: int, start: float, end: float, margin: float, final: bool, read_s: float,
               span: tuple[float, float] | None) -> LogWindow | None:
        if self.adv is not None:
            self._decode_adv(final)
        out: dict[str, object] = {"gx3": None, "phins": None, "adv": None}
        has_rates = True
        for kind, buf in self.buffers.items():
            t, items = buf.take(end, margin, final)
            if span is not None and len(t):
                inside = np.flatnonzero((t >= span[0]) & (t <= span[1]))
                t, items = t[inside], [items[i] for i in inside]
            if not len(t):
                continue
            if kind == "gx3":
                out["gx3"] = gx3_samples(t, items)
            elif kind == "phins":
                out["phins"], has_rates = phins_samples(t, items)
            else:
                out["adv"] = adv_samples(t, AdvRows.concatenate(items))
        if all(v is None for v in out.values()):
            return None
        return LogWindow(index, start, end, out["gx3"], out["phins"], out["adv"], has_rates, read_s)


def _messages(info: LogInfo, topics: dict[str, str], lo_ns: int | None, hi_ns: int | None):
    """(kind, log_time_ns, data) of the raw reads in file order, within [lo_ns, hi_ns) if given."""
    kind_of = {topic: kind for kind, topic in topics.items()}
    if lo_ns is None or not info.indexed:
        for message in iter_messages(info.path, topics=list(kind_of)):
            if (lo_ns is None or message.log_time >= lo_ns) and (hi_ns is None or message.log_time < hi_ns):
                yield kind_of[message.channel.topic], message.log_time, message.data
        return
    with open(info.path, "rb") as f:
        try:
            for _, channel, message in SeekingReader(f).iter_messages(list(kind_of), log_time_order=False,
                                                                      starting_at=lo_ns, ending_before=hi_ns):
                yield kind_of[channel.topic], message.log_time, message.data
        except (McapError, ValueError, EOFError) as exc:
            raise LogFileError(f"log file {info.path} is damaged: {exc}; `polecal recover {info.path}` "
                               "rewrites it into a valid file") from None


def iter_log_windows(path, *, window_s: float = WINDOW_S, margin_s: float = MARGIN_S, slack_s: float = SLACK_S,
                     span: tuple[float, float] | None = None, gx3: str = "gx3", phins: str = "phins",
                     adv: str = "adv", info: LogInfo | None = None) -> Iterator[LogWindow]:
    """Windows of the log at ``path`` (module docstring).

    window_s, margin_s, slack_s : s. span : (t0, t1) host times (s since the Unix epoch) to
    keep, or None. gx3, phins, adv : device names (topics ``/<name>/raw``). info : the log's
    :func:`acq.mcap_read.open_log` description, if already read.
    """
    if not (window_s > 0 and margin_s > 0 and slack_s >= 0):
        raise ValueError(f"need window_s > 0, margin_s > 0, slack_s ≥ 0, got {window_s}, {margin_s}, {slack_s}")
    info = info or open_log(path)
    reader = _Reader(info, {"gx3": gx3, "phins": phins, "adv": adv})
    if not reader.topic:
        raise LogFileError(f"{path}: none of /{gx3}/raw, /{phins}/raw, /{adv}/raw is in this log")
    lo_ns = hi_ns = None
    if span is not None:
        lo_ns = max(0, int((span[0] - margin_s) * 1e9))
        hi_ns = int(min(span[1] + margin_s, 1e10) * 1e9)
    index, end, read_s = 0, None, math.nan
    for kind, log_time, data in _messages(info, reader.topic, lo_ns, hi_ns):
        read_s = log_time * 1e-9
        if end is None:
            end = read_s + window_s
        while read_s > end + margin_s + slack_s:
            window = reader.window(index, end - window_s, end, margin_s, False, read_s, span)
            if window is not None:
                yield window
                index += 1
            end += window_s
        reader.feed(kind, read_s, data)
    if end is not None:
        window = reader.window(index, end - window_s, end, margin_s, True, read_s, span)
        if window is not None:
            yield window
