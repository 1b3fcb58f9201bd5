"""One device, one thread: read its link, stamp each read, then log, decode and discipline in batches.

A :class:`DeviceRecorder` owns a :class:`acq.link.serial_link.SerialLink` and a device stream
(:mod:`acq.device.streams`) and writes into a shared :class:`acq.log.writer.LogWriter`:

* every read, exactly as received, on ``/<name>/raw`` at its host receive time (the contract
  of DESIGN.md §7: everything else can be re-derived from these);
* every decoded sample on its topic (``/gx3/imu``, ``/phins/nav``) at its disciplined time
  (DESIGN.md §4: ``t_host ≈ t0 + (1+ε)·t_dev`` fitted from the lower envelope);
* the clock model on ``/<name>/clock`` once a second, link and device events and framer
  error counts on ``/<name>/events``.

Each recorder runs in its own thread, so one device's trouble (unplugged, stalled,
reconnecting) never stalls another's logging.

How a read ends (:meth:`acq.link.serial_link.SerialLink.read`): on a quiet line, so the last frame of
every read is stamped promptly — the floor the lower envelope is fitted to. With a live tap, or
until the link proves tight, that is all: about one read per frame. Without a tap, once the
clock is locked and at least ``GATHER_ON`` of the last ``FLOOR_READS`` reads ended within
``FLOOR_BAND_S`` of the envelope (a tight link: a pty, a USB bridge that forwards bytes within a
millisecond or so), a read first gathers for ``LOG_GATHER_S`` — about ten GX3 frames for a
handful of wake-ups instead of about five per frame, most of a logger's CPU. That leaves one
floor candidate per read instead of one per frame, which a tight link can spare and a jittery
one cannot: when the fraction falls below ``GATHER_OFF`` (delivery jitter of milliseconds, where
floor samples are rare) reads stop gathering, so the envelope keeps every candidate; nor do they
gather while the clock re-anchors after a device reset or a step. Each change is logged as a
``read_mode`` event.

The thread's loop only reads and stamps: each read is queued with its host receive time
(monotonic ns, taken as the read returns). In batches the queued reads are processed in
order, each with its own stamp — raw message, decoding, clock discipline, JSON, live tap — so
the stamps and everything derived from them are nearly the same as if each read were processed
at once (a later read of the batch may only tighten an earlier one's arrival bound), while the
decoding runs on warm caches many reads at a time instead of cold after every wake-up (a cold
frame costs about four warm ones). A batch is processed at most ``BATCH_S`` after its first read
returned when a live tap is attached (the latency it adds), otherwise
after ``LOG_BATCH_S``; and always before anything else touches the stream (a reconnection,
bytes read while configuring the device, the end of the run).

No sample is stamped after the read that brought it. A port that streamed before it was opened
delivers a backlog (a bridge FIFO, a device server's buffer): samples provably sent at least
``BACKLOG_S`` before the read before theirs are flagged ``"backlog": true`` in their payload,
stamped back by the device clock from the next fresh sample, kept out of the clock fit, and
reported by a ``backlog`` event.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from acq.clock.discipline import ClockDiscipline, HostClock, arrival_bounds
from acq.device.port_probe import DEVICE_BAUDS, PROTOCOLS, Finding, identify
from acq.errors import DeviceError, PolecalError
from acq.link.serial_link import LinkEvent, SerialLink

__all__ = ["DeviceRecorder", "PortCheck", "RecorderStatus"]

CLOCK_PUBLISH_S = 1.0
BATCH_MIN = 16  # a read with this many samples goes through the vectorised clock update
BATCH_S = 0.04  # with a live tap: queued reads are processed at most this long (s) after the first was read
LOG_BATCH_S = 0.25  # without one (nothing waits for the samples but the file): longer batches, warmer caches
LOG_GATHER_S = 0.1  # without one, on a tight link: a read gathers this long (s) before it watches for quiet
FLOOR_READS = 128  # reads whose last-sample latency decides whether the link is tight
FLOOR_BAND_S = 0.5e-3  # a read's last sample within this of the envelope (s) is a floor candidate
GATHER_ON = 0.10  # gather once this fraction of the recent reads are floor candidates ...
GATHER_OFF = 0.05  # ... and stop below this one (hysteresis)
IDLE_WAIT_S = 0.02
BACKLOG_S = 0.25  # a sample whose bytes provably waited this long (s) in a buffer is flagged as backlog
PROBE_S = 2.0  # a port without a valid frame this long (s) after connecting is checked: what is on it?
PROBE_LATEST_S = 5.0  # ... at the latest (with few bytes) ...
PROBE_MIN_BYTES = 1024  # ... or as soon as this many bytes came
PROBE_MAX_BYTES = 1 << 16  # bytes kept for the check
HUNT_S = 0.6  # listening at each other baud while hunting a listen-only device's speed (s)


@dataclass(frozen=True)
class PortCheck:
    """What the port check of a port without valid frames found and did.

    finding : what is on the port. baud : the speed it was opened at (bit/s). baud_found : the
    speed at which the device's protocol decodes, now in use (None: not hunted, or not found).
    bauds_tried : the speeds hunted in vain. protocol_found : a protocol of the device that the
    stream was not decoding (e.g. Std Bin on a port given as NMEA), now decoded too.
    """

    finding: Finding
    baud: int
    baud_found: int | None = None
    bauds_tried: tuple[int, ...] = ()
    protocol_found: str | None = None

    def to_dict(self) -> dict:
        f = self.finding
        return {"found": f.protocol.name if f.protocol else None, "detail": f.describe(), "n_bytes": f.n_bytes,
                "coverage": f.coverage, "baud": self.baud, "baud_found": self.baud_found,
                "bauds_tried": list(self.bauds_tried), "protocol_found": self.protocol_found}


@dataclass
class RecorderStatus:
    """What the live status line shows for one device."""

    name: str
    connected: bool = False
    samples: int = 0
    raw_bytes: int = 0
    rate_hz: float = 0.0  # Hz, of the device's main samples (GX3 imu, PHINS nav, ADV velocity)
    bad_checksums: int = 0
    skipped_bytes: int = 0
    clock_state: str = "none"
    skew_ppm: float = 0.0
    reconnects: int = 0
    connects: int = 0
    info: dict = field(default_factory=dict)
    valid_frames: int = 0
    finding: str = ""  # what a port check found on a port without valid frames ("" if none was needed)


class DeviceRecorder:
    """Record one device into ``writer`` until :meth:`stop`.

    Parameters
    ----------
    stream : device stream (``name``, ``feed(data) -> list[Sample]``, ``on_connect(link,
        log_read)``, ``stats``).
    link : the device's serial link (not yet open).
    writer : shared log writer (thread-safe).
    host : the process host clock.
    fatal : event set when the log cannot be written; every recorder then stops.
    on_samples : called (in the recorder's thread) with the device name, the decoded samples of
        a batch of reads (in order) and their disciplined times (s, host monotonic), at most
        ``BATCH_S`` (40 ms) after the first of them was read — the live tap for the deck UI and live
        fusion; it must return quickly.
    kind : the device kind (gx3, phins, adv) the port should carry, for the port check.
    on_port_check : called (in the recorder's thread) with the recorder and a :class:`PortCheck`
        when a port has given no valid frame ``PROBE_S`` after connecting (what is on it, what
        was done), and with ``None`` when valid frames come after a failed check.
    hunt_baud : a listen-only device whose bytes decode as nothing is looked for at its other
        usual speeds (:data:`acq.device.port_probe.DEVICE_BAUDS`) on the open port.

    The port check: a device configured over its port (the GX3) is not sent a byte when another
    device is found on it (:mod:`acq.device.gx3_session`); every byte keeps being recorded on
    ``/<name>/raw`` and the finding goes to ``/<name>/events`` (``port_check``).
    """

    def __init__(self, stream, link: SerialLink, writer, host: HostClock, fatal: threading.Event,
                 on_samples: Callable[[str, list, list[float]], None] | None = None, *, kind: str | None = None,
                 on_port_check: Callable[[DeviceRecorder, PortCheck | None], None] | None = None,
                 hunt_baud: bool = False):
        self.stream = stream
        self.link = link
        self.writer = writer
        self.host = host
        self.fatal = fatal
        self.on_samples = on_samples
        self.name = stream.name
        self.discipline = ClockDiscipline()
        self.status = RecorderStatus(self.name)
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._reconnect = threading.Event()
        self._queue: list[tuple[bytes, int]] = []  # reads not yet processed: (bytes, host receive time ns)
        self._thread = threading.Thread(target=self._run, name=f"record-{self.name}", daemon=True)
        self._last_clock_publish = 0.0
        self._last_counts = (0, 0)
        self._rate_window: list[tuple[float, int]] = []
        self._rate_samples = 0  # samples of the stream's rate_topic: the rate shown is the device's output rate
        self._clock_events_logged = 0
        self._last_open_failure = ""
        self._floor_hits: deque[bool] = deque(maxlen=FLOOR_READS)  # recent reads: last sample near the floor?
        self._gathering = False
        self._prev_read_s = -float("inf")  # host time of the previous read, or of the port opening
        self.kind = kind
        self.on_port_check = on_port_check
        self.hunt_baud = hunt_baud
        self.finding: Finding | None = None  # the last port check's, while no valid frame came
        self._probe = bytearray()
        self._connected_at: float | None = None
        self._checked = False
        self._last_check: tuple | None = None
        link.on_event = self._on_link_event
        link.on_connect = self._on_connect

    # -- control ----------------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def reconnect(self) -> None:
        """Ask the recorder to close and reopen its link now (it re-configures the device).

        Safe from any thread; the recorder's own thread does it within one read timeout, with the
        usual ``disconnect``, ``connect`` and ``configuration`` events.
        """
        self._reconnect.set()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)
        self.link.close()

    # -- the loop ---------------------------------------------------------------------------
    def _run(self) -> None:
        link, queue, now_ns = self.link, self._queue, self.host.now_ns
        batch_ns = round((BATCH_S if self.on_samples is not None else LOG_BATCH_S) * 1e9)
        try:
            while not (self._stop.is_set() or self.fatal.is_set()):
                if self._reconnect.is_set():
                    self._reconnect.clear()
                    self._process()
                    link.reconnect()
                if not link.ensure_open():
                    self.status.connected = False
                    self._process()
                    self._stop.wait(IDLE_WAIT_S)
                    self._periodic()
                    continue
                gather_s = LOG_GATHER_S if self._gathering and self.discipline.state == "locked" else 0.0
                if queue:
                    wait_ns = queue[0][1] + batch_ns - now_ns()
                    data = link.read(timeout_s=wait_ns * 1e-9, gather_s=gather_s) if wait_ns > 0 else b""
                else:
                    data = link.read(gather_s=gather_s)
                if data:
                    queue.append((data, now_ns()))
                    if queue[0][1] + batch_ns > queue[-1][1]:
                        continue
                self._process()
                self._periodic()
            self._process()
        except PolecalError as exc:  # the log cannot be written (disk full, …)
            self.error = exc
            self.fatal.set()

    def log_read(self, data: bytes, t_host_s: float | None = None) -> None:
        """Log and decode bytes read outside the loop (e.g. replies during configuration) now.

        Once the recorder is told to stop, this raises :class:`DeviceError` after logging, so a
        device session in progress (a GX3 configuration, a speed hunt) ends at its next read.
        """
        self._log_now(data, t_host_s)
        if self._stop.is_set() or self.fatal.is_set():
            raise DeviceError(f"{self.name}: the logger is stopping")

    def _log_now(self, data: bytes, t_host_s: float | None = None) -> None:
        if data:
            self._queue.append((data, self.host.now_ns() if t_host_s is None else round(t_host_s * 1e9)))
        self._process()

    def _process(self) -> None:
        """Log and decode the queued reads in order, each at its own receive time; one live tap call.

        The samples of the batch are then stamped together: each at most at its arrival bound
        (:func:`acq.clock.discipline.arrival_bounds`, which a later, fresher read tightens), samples the bound
        proves were held in a buffer (backlog) from the device clock, the others by the discipline.
        """
        queue = self._queue
        if not queue:
            return
        reads = queue[:]
        queue.clear()
        utc_minus_mono_ns = self.host.utc_minus_mono_ns
        samples: list = []
        hosts: list[float] = []
        prevs: list[float] = []
        read_ends: list[int] = []
        for data, t_ns in reads:
            self.writer.write_raw(self.name, data, t_ns + utc_minus_mono_ns)
            self.status.raw_bytes += len(data)
            if not self._checked and len(self._probe) < PROBE_MAX_BYTES:
                self._probe += data[:PROBE_MAX_BYTES - len(self._probe)]
            got = self.stream.feed(data)
            t_host = t_ns * 1e-9
            if got:
                samples.extend(got)
                hosts.extend([t_host] * len(got))
                prevs.extend([self._prev_read_s] * len(got))
                read_ends.append(len(samples) - 1)
            self._prev_read_s = t_host
        if not samples:
            return
        times, backlog = self._stamp(samples, hosts, prevs)
        if self.discipline.state == "locked":
            self._floor_hits.extend(hosts[i] - times[i] < FLOOR_BAND_S for i in read_ends
                                    if samples[i].t_dev_s is not None)
        write_json = self.writer.write_json
        for sample, t, t_host, held in zip(samples, times, hosts, backlog, strict=True):
            payload = dict(sample.payload)
            payload["t_host_s"] = t_host
            if held:
                payload["backlog"] = True
            write_json(sample.topic, payload, round(min(t, t_host) * 1e9) + utc_minus_mono_ns, sample.schema)
        self.status.samples += len(samples)
        self._rate_samples += sum(1 for s in samples if s.topic == self.stream.rate_topic)
        if self.on_samples is not None:
            self.on_samples(self.name, samples, times)

    def _stamp(self, samples: list, hosts: list[float], prevs: list[float]) -> tuple[list[float], list[bool]]:
        """Host times (s) of successive samples received at ``hosts`` (the read before each: ``prevs``),
        and which of them are backlog: sent at least ``BACKLOG_S`` before the read before theirs
        (or the port opening), i.e. held in a buffer — a port FIFO, a bridge, a device server.

        Backlog never enters the clock fit (its arrival says nothing of the latency floor): it is
        stamped back from the next sample of its run by the device clock (the discipline's skew once
        locked), never after its arrival bound.
        """
        bounds = arrival_bounds([s.t_dev_s for s in samples], hosts, [s.reset for s in samples],
                                self.discipline.max_skew_ppm)
        backlog = [s.t_dev_s is not None and b < p - BACKLOG_S for s, b, p in zip(samples, bounds, prevs, strict=True)]
        kept = [i for i, held in enumerate(backlog) if not held]
        times = [0.0] * len(samples)
        for i, t in zip(kept, self._disciplined([samples[i] for i in kept], [bounds[i] for i in kept]),
                        strict=True):
            times[i] = t
        if any(backlog):
            self._stamp_backlog(samples, bounds, backlog, times)
            self._log_backlog(sum(backlog), max(p - b for b, p, held in zip(bounds, prevs, backlog, strict=True)
                                               if held), hosts[-1])
        return times, backlog

    def _stamp_backlog(self, samples: list, bounds: list[float], backlog: list[bool], times: list[float]) -> None:
        """Backlog times: back from the next stamped sample of the same run, ``Δt_dev·(1 + ε)``."""
        model = self.discipline.model() if self.discipline.n_updates else None
        rate = 1.0 + (model.skew_ppm * 1e-6 if model is not None and model.state == "locked" else 0.0)
        anchor_d = anchor_t = None
        for i in range(len(samples) - 1, -1, -1):
            d = samples[i].t_dev_s
            if d is None:
                continue
            if anchor_d is not None and d > anchor_d:
                anchor_d = None
            if backlog[i]:
                times[i] = bounds[i] if anchor_d is None else min(anchor_t - (anchor_d - d) * rate, bounds[i])
            else:
                anchor_d, anchor_t = d, times[i]
            if samples[i].reset:
                anchor_d = None

    def _log_backlog(self, n: int, held_s: float, t_host: float) -> None:
        """One ``backlog`` event for a batch of reads that brought samples held in a buffer."""
        self.writer.write_event(self.name, "backlog", log_time_ns=self.host.to_utc_ns(t_host), n_samples=n,
                                oldest_held_at_least_s=held_s,
                                detail=f"{n} samples were sent before the read before theirs (or the port "
                                       "opening) and held in a buffer: stamped back from the next fresh "
                                       "sample by the device clock and flagged backlog")

    def _disciplined(self, samples: list, bounds: list[float]) -> list[float]:
        """Disciplined host times of successive samples, each at most its arrival bound."""
        if len(samples) >= BATCH_MIN and all(s.t_dev_s is not None and not s.reset for s in samples):
            return self.discipline.update_many([s.t_dev_s for s in samples], bounds).tolist()
        return [b if s.t_dev_s is None  # no device clock in this frame: host time is all we have
                else self.discipline.update(s.t_dev_s, b, reset=s.reset) for s, b in zip(samples, bounds, strict=True)]

    def _periodic(self) -> None:
        now = self.host.now_s()
        self.writer.maybe_flush()
        self._check_port(now)
        if now - self._last_clock_publish < CLOCK_PUBLISH_S:
            return
        self._last_clock_publish = now
        self._choose_read_mode(now)
        self._rate_window.append((now, self._rate_samples))
        self._rate_window = self._rate_window[-6:]
        (t0, n0), (t1, n1) = self._rate_window[0], self._rate_window[-1]
        self.status.rate_hz = (n1 - n0) / (t1 - t0) if t1 > t0 else 0.0
        if self.discipline.n_updates:
            model = self.discipline.model()
            self.status.clock_state, self.status.skew_ppm = model.state, model.skew_ppm
            self.writer.write_clock(self.name, model.to_dict(), self.host.to_utc_ns(now))
            for event in self.discipline.events[self._clock_events_logged:]:
                details = {k: v for k, v in event.to_dict().items() if k != "kind"}
                self.writer.write_event(self.name, f"clock_{event.kind}", log_time_ns=self.host.to_utc_ns(now),
                                        **details)
            self._clock_events_logged = len(self.discipline.events)
        stats = self.stream.stats
        counts = (stats.bad_checksums, stats.skipped_bytes)
        self.status.bad_checksums, self.status.skipped_bytes = counts
        if counts != self._last_counts:
            self._last_counts = counts
            self.writer.write_event(self.name, "framer_errors", log_time_ns=self.host.to_utc_ns(now),
                                    **stats.as_dict())

    # -- the port check -------------------------------------------------------------------
    def _check_port(self, now: float) -> None:
        """No valid frame ``PROBE_S`` after connecting: say what is on the port (class docstring)."""
        frames = self.stream.stats.frame_count
        self.status.valid_frames = max(self.status.valid_frames, frames)
        if self.finding is not None and frames:  # it came good (re-cabled, powered)
            self.finding, self.status.finding = None, ""
            self.writer.write_event(self.name, "port_check", log_time_ns=self.host.to_utc_ns(now), ok=True,
                                    detail="valid frames now")
            if self.on_port_check is not None:
                self.on_port_check(self, None)
        if self._checked or self._connected_at is None:
            return
        age = now - self._connected_at
        if frames:
            self._checked = True
            return
        if not (age >= PROBE_LATEST_S or (age >= PROBE_S and len(self._probe) >= PROBE_MIN_BYTES)):
            return
        self._checked = True
        check = PortCheck(identify(bytes(self._probe)), self.link.baud)
        if check.finding.garbage and self.hunt_baud and self.kind in DEVICE_BAUDS:
            check = self._hunt_baud(check)
        if check.finding.device == self.kind and check.finding.protocol is not None:
            decode_also = getattr(self.stream, "decode_also", None)
            if decode_also is not None and decode_also(check.finding.protocol.name):
                check = replace(check, protocol_found=check.finding.protocol.name)
        good = check.finding.device == self.kind
        if not good:
            self.finding, self.status.finding = check.finding, check.finding.describe()
        f = check.finding
        key = (f.protocol.name if f.protocol else None, f.garbage, f.n_bytes == 0, check.baud_found,
               check.protocol_found)
        if key == self._last_check:  # the same again after a reconnection (a silent GX3 retried): said already
            return
        self._last_check = key
        self.writer.write_event(self.name, "port_check", log_time_ns=self.host.to_utc_ns(now), ok=good,
                                url=self.link.url, expected=self.kind, **check.to_dict())
        if self.on_port_check is not None:
            self.on_port_check(self, check)

    def _hunt_baud(self, check: PortCheck) -> PortCheck:
        """Listen at the device's other usual speeds; keep the first at which one of its protocols decodes."""
        for baud in DEVICE_BAUDS[self.kind]:
            if baud == check.baud:
                continue
            self.link.set_baud(baud)
            got = bytearray()
            end = self.host.now_s() + HUNT_S
            while self.host.now_s() < end and not self._stop.is_set():
                data = self.link.read()
                got += data
                self._log_now(data)
            finding = identify(bytes(got))
            if finding.device == self.kind:
                return replace(check, finding=finding, baud_found=baud)
        self.link.set_baud(check.baud)
        return replace(check, bauds_tried=tuple(b for b in DEVICE_BAUDS[self.kind] if b != check.baud))

    def _choose_read_mode(self, now: float) -> None:
        """Gather reads on a tight link, not on a jittery one (module docstring); log each change."""
        if self.on_samples is not None or len(self._floor_hits) < FLOOR_READS:
            return
        fraction = sum(self._floor_hits) / FLOOR_READS
        gathering = fraction >= (GATHER_OFF if self._gathering else GATHER_ON)
        if gathering != self._gathering:
            self._gathering = gathering
            self._floor_hits.clear()  # judge the new mode on its own reads
            self.writer.write_event(self.name, "read_mode", log_time_ns=self.host.to_utc_ns(now),
                                    gather_s=LOG_GATHER_S if gathering else 0.0, floor_fraction=fraction)

    # -- link callbacks ---------------------------------------------------------------------
    def _on_link_event(self, event: LinkEvent) -> None:
        if event.kind == "open_failed":  # retried every back-off period: log each new reason once
            if event.detail == self._last_open_failure:
                return
            self._last_open_failure = event.detail
        else:
            self._last_open_failure = ""
        self.status.connected = event.kind == "connect"
        if event.kind == "disconnect":
            self.status.reconnects += 1
        elif event.kind == "connect":
            self.status.connects += 1
        self.writer.write_event(self.name, event.kind, log_time_ns=self.host.to_utc_ns(event.host_time_s),
                                url=event.url, detail=event.detail)

    def _on_connect(self, link: SerialLink) -> None:
        self._process()  # reads of the previous connection first: what follows came after the opening
        self._prev_read_s = self._connected_at = self.host.now_s()
        self._probe.clear()
        self._checked = False
        info = self.stream.on_connect(link, self.log_read) or {}
        self.status.info = info
        self.writer.write_event(self.name, "configuration", log_time_ns=self.host.to_utc_ns(self.host.now_s()),
                                **info)
        if info.get("baud_found") is not None:  # the session found the device at another speed
            protocol = next(p for p in PROTOCOLS if p.name == info.get("protocol"))
            check = PortCheck(Finding(protocol, 1, 1.0, 0), info["baud_configured"],
                              baud_found=info["baud_found"])
            self.writer.write_event(self.name, "port_check", log_time_ns=self.host.to_utc_ns(self.host.now_s()),
                                    ok=True, url=link.url, expected=self.kind, **check.to_dict())
            if self.on_port_check is not None:
                self.on_port_check(self, check)

