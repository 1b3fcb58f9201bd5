"""The dive logger: every device's recorder into one MCAP log, until told to stop.

:func:`run_logger` is the library behind ``polecal log`` (and the deck UI's logging): it
opens each device (a clear :class:`acq.errors.DeviceError` if a port is missing, busy or not
permitted), writes the configuration in force and the host-clock mapping, starts one
:class:`acq.recorder.DeviceRecorder` per device, calls ``on_status`` about twice a second,
and on ``stop`` (SIGINT/SIGTERM in the command) finalises the file and returns a summary.
"""

from __future__ import annotations

import gc
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from acq.clock import HostClock, host_clock
from acq.errors import LogFileError
from acq.mcap_log import LogWriter
from acq.recorder import DeviceRecorder, RecorderStatus
from acq.serial_link import SerialLink
from acq.streams import make_stream

__all__ = ["DeviceSpec", "LogSummary", "run_logger", "status_line"]

STATUS_PERIOD_S = 0.5
READ_QUIET_S = 0.0025  # a read ends when the line has been quiet this long: ~1 read per frame or burst
READ_TIMEOUT_S = 0.05  # an idle read returns after this long (status and flushes keep their pace)
FLUSH_S = 0.5  # flush period; with the recorders' batches (≤ 0.25 s, flushed at the next batch) a kill costs ≤ 1 s


@dataclass(frozen=True)
class DeviceSpec:
    """One device to log: ``kind`` (gx3, phins, adv), ``name`` (topic prefix), port URL, options."""

    kind: str
    name: str
    url: str
    baud: int = 115200
    configure: bool = True
    options: dict = field(default_factory=dict)


@dataclass
class LogSummary:
    """What a finished log holds."""

    paths: list[Path]
    duration_s: float
    devices: list[RecorderStatus]
    bytes_written: int

    def lines(self) -> list[str]:
        out = [f"log: {', '.join(str(p) for p in self.paths)} ({self.bytes_written / 1e6:.2f} MB, "
               f"{self.duration_s:.1f} s)"]
        for d in self.devices:
            out.append(f"  {d.name}: {d.samples} samples, {d.raw_bytes} raw bytes, {d.bad_checksums} bad checksums, "
                       f"{d.skipped_bytes} skipped bytes, {d.reconnects} reconnects, clock {d.clock_state} "
                       f"({d.skew_ppm:+.1f} ppm)")
        return out


def status_line(statuses: list[RecorderStatus], file_bytes: int) -> str:
    """One-line live status: rate, errors and clock state per stream, file size."""
    parts = []
    for s in statuses:
        state = f"{s.rate_hz:5.1f} Hz" if s.connected else "DISCONNECTED"
        parts.append(f"{s.name} {state} err {s.bad_checksums} clk {s.clock_state[:4]} {s.skew_ppm:+.0f}ppm")
    return " | ".join(parts) + f" | {file_bytes / 1e6:.1f} MB"


def run_logger(devices: list[DeviceSpec], out: str | Path, *, config: dict | None = None,
               stop: threading.Event, on_status: Callable[[str], None] | None = None,
               split_bytes: int | None = None, split_seconds: float | None = None,
               host: HostClock | None = None, on_samples=None,
               on_start: Callable[[list[DeviceRecorder]], None] | None = None) -> LogSummary:
    """Log ``devices`` into ``out`` until ``stop`` is set; return the summary.

    ``on_samples(name, samples, times)`` taps every device's decoded samples live (see
    :class:`acq.recorder.DeviceRecorder`); ``on_start(recorders)`` is called once they run,
    e.g. for a UI that shows their status and links.

    Every port is opened before the log file is created, so a bad port leaves no empty log.
    """
    host = host or host_clock()
    links = []
    for spec in devices:
        link = SerialLink(spec.url, spec.baud, read_timeout_s=READ_TIMEOUT_S, quiet_s=READ_QUIET_S)
        link.open()   # DeviceError with a clear message if missing / busy / not permitted
        link.close()  # the recorder opens it again and configures it on connect
        links.append(link)
    fatal = threading.Event()
    t_start = host.now_s()
    writer = LogWriter(out, split_bytes=split_bytes, split_seconds=split_seconds, flush_interval_s=FLUSH_S)
    recorders: list[DeviceRecorder] = []
    try:
        writer.write_json("/polecal/host_clock", host.mapping(), host.to_utc_ns(t_start))
        if config is not None:
            writer.write_config(config, host.to_utc_ns(t_start))
        for spec, link in zip(devices, links, strict=True):
            stream = make_stream(spec.kind, spec.name, configure=spec.configure, **spec.options)
            recorders.append(DeviceRecorder(stream, link, writer, host, fatal, on_samples))
        gc.freeze()  # what start-up built lives for the whole run: keep it out of every collection
        for r in recorders:
            r.start()
        if on_start is not None:
            on_start(recorders)
        while not stop.is_set() and not fatal.is_set():
            if on_status is not None:
                on_status(status_line([r.status for r in recorders], writer.stats.bytes_flushed))
            stop.wait(STATUS_PERIOD_S)
    finally:
        for r in recorders:
            r.stop()
        for r in recorders:
            r.join(timeout=5.0)
        writer.close()
    failed = next((r.error for r in recorders if r.error is not None), None) or writer.error
    if failed is not None:
        raise LogFileError(f"{failed} — the log up to the last flush is valid") from None
    return LogSummary(writer.paths, host.now_s() - t_start, [r.status for r in recorders],
                      writer.stats.bytes_flushed)
