"""The dive logger: every device's recorder into one MCAP log, until told to stop.

:func:`run_logger` is the library behind ``polecal log`` (and the deck UI's logging): it
opens each device (a clear :class:`acq.errors.DeviceError` if a port is missing, busy or not
permitted, or given for two devices), writes the configuration in force and the host-clock
mapping, starts one :class:`acq.record.recorder.DeviceRecorder` per device, calls ``on_status`` about
twice a second, and on ``stop`` (SIGINT/SIGTERM in the command) finalises the file and returns a
summary.

A mis-cabled device is named within seconds: a port that gives no valid frame is checked
(:mod:`acq.device.port_probe`), and ``on_notice(text, fix)`` gets one line saying what is on it and
what to do — ``fix`` maps device options (``--gx3``, ``--phins``, ``--adv``, ``--phins-baud``, …)
to the values that would cure it (None: leave the option out), for the caller to show as a
command. The summary names every device that never gave a valid frame.
"""

from __future__ import annotations

import gc
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from acq.clock.discipline import HostClock, host_clock
from acq.device.port_probe import DEVICE_BAUDS, DEVICE_NAMES
from acq.device.streams import make_stream
from acq.errors import DeviceError, LogFileError
from acq.link.serial_link import SerialLink
from acq.log.writer import LogWriter
from acq.record.recorder import DeviceRecorder, PortCheck, RecorderStatus

__all__ = ["OPTION", "DeviceSpec", "LogSummary", "port_notice", "run_logger", "status_line"]

STATUS_PERIOD_S = 0.5
READ_QUIET_S = 0.0025  # a read ends when the line has been quiet this long: ~1 read per frame or burst
READ_TIMEOUT_S = 0.05  # an idle read returns after this long (status and flushes keep their pace)
FLUSH_S = 0.5  # flush period; with the recorders' batches (≤ 0.25 s, flushed at the next batch) a kill costs ≤ 1 s
OPTION = {"gx3": "--gx3", "phins": "--phins", "adv": "--adv"}  # the command-line option of each device kind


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

    @property
    def silent_devices(self) -> list[RecorderStatus]:
        """Devices that never gave a valid frame (nothing of theirs was decoded)."""
        return [d for d in self.devices if d.valid_frames == 0]

    def lines(self) -> list[str]:
        out = [f"log: {', '.join(str(p) for p in self.paths)} ({self.bytes_written / 1e6:.2f} MB, "
               f"{self.duration_s:.1f} s)"]
        for d in self.devices:
            out.append(f"  {d.name}: {d.samples} samples, {d.raw_bytes} raw bytes, {d.bad_checksums} bad checksums, "
                       f"{d.skipped_bytes} skipped bytes, {d.reconnects} reconnects, clock {d.clock_state} "
                       f"({d.skew_ppm:+.1f} ppm)")
        for d in self.silent_devices:
            found = f" — its port gave {d.finding}" if d.finding else ""
            out.append(f"  {d.name}: NO VALID FRAME in {self.duration_s:.0f} s{found} "
                       f"(raw bytes kept on /{d.name}/raw, the checks on /{d.name}/events)")
        return out


def status_line(statuses: list[RecorderStatus], file_bytes: int) -> str:
    """One-line live status in whole words: rate (or why none), errors and clock state per stream, file size."""
    parts = []
    for s in statuses:
        if not s.connected:
            state = "disconnected" if s.connects else "connecting"
        elif s.samples == 0 and s.valid_frames == 0:
            state = "connected, no valid frame"
        else:
            state = f"{s.rate_hz:5.1f} Hz"
        parts.append(f"{s.name} {state}, {s.bad_checksums} bad checksums, clock {s.clock_state} {s.skew_ppm:+.0f} ppm")
    return " | ".join(parts) + f" | {file_bytes / 1e6:.1f} MB"


def _same_port(devices: list[DeviceSpec]) -> None:
    """Refuse one port given for two devices (the second would find it busy, or read half its bytes)."""
    seen: dict[str, DeviceSpec] = {}
    for spec in devices:
        key = os.path.realpath(spec.url) if "://" not in spec.url else spec.url
        first = seen.setdefault(key, spec)
        if first is not spec:
            where = spec.url if spec.url == first.url else f"{first.url} and {spec.url} ({key})"
            raise DeviceError(f"{OPTION[first.kind]} and {OPTION[spec.kind]} name the same port {where}: "
                              "each device needs its own port")


def port_notice(rec: DeviceRecorder, check: PortCheck | None, recorders: list[DeviceRecorder],
                specs: list[DeviceSpec]) -> tuple[str, dict | None]:
    """The console line for a port check of ``rec`` (``check`` None: it came good), and the fix."""
    spec = next(s for s, r in zip(specs, recorders, strict=True) if r is rec)
    option, url, device = OPTION[spec.kind], spec.url, DEVICE_NAMES[spec.kind]
    if check is None:
        return f"{option} {url}: valid {device} frames now", None
    finding = check.finding
    if finding.device == spec.kind:  # its own device after all: at another speed, or in a protocol not decoded
        done, fix = [], {}
        if check.baud_found is not None:
            done.append(f"it speaks at {check.baud_found} baud, not {check.baud}")
            fix[f"{option}-baud"] = str(check.baud_found)
        if check.protocol_found is not None:
            done.append(f"{option}-protocol was {spec.options.get('protocol')}")
            fix[f"{option}-protocol"] = check.protocol_found
        if not done:
            return f"{option} {url}: {finding.describe()} is on this port but not decoded yet", None
        return f"{option} {url}: {finding.describe()} — {'; '.join(done)}: logging it so now", fix
    if finding.device is not None:
        text = f"{option} {url}: {finding.describe()} is on this port, not the {device}"
        others = [(s, r) for s, r in zip(specs, recorders, strict=True) if s.kind == finding.device]
        if others and others[0][1].status.valid_frames == 0:
            other, _ = others[0]
            return (f"{text} — are {option} and {OPTION[other.kind]} swapped?",
                    {option: other.url, OPTION[other.kind]: url})
        if others:
            return f"{text} — the {DEVICE_NAMES[finding.device]} is already logged from {others[0][0].url}", None
        return (f"{text} — give it as {OPTION[finding.device]} {url}",
                {option: None, OPTION[finding.device]: url})
    if finding.garbage:
        usual = ", ".join(str(b) for b in DEVICE_BAUDS[spec.kind] if b != check.baud)
        tried = f" (tried {', '.join(map(str, check.bauds_tried))}: none decodes)" if check.bauds_tried else ""
        return (f"{option} {url}: {finding.describe()} at {check.baud} baud — the wrong baud? the {device} "
                f"usually runs at {usual}{tried}", None if check.bauds_tried else {f"{option}-baud": "auto"})
    if finding.n_bytes == 0:
        elsewhere = next((s for s, r in zip(specs, recorders, strict=True)
                          if r.finding is not None and r.finding.device == spec.kind), None)
        if elsewhere is not None:
            return (f"{option} {url}: no byte has come — the {device} is on {OPTION[elsewhere.kind]} "
                    f"{elsewhere.url} (see above)", None)
        return f"{option} {url}: no byte has come — is the {device} powered and cabled to this port?", None
    return f"{option} {url}: no valid {device} frame yet, {finding.describe()}", None


def run_logger(devices: list[DeviceSpec], out: str | Path, *, config: dict | None = None,
               stop: threading.Event, on_status: Callable[[str], None] | None = None,
               split_bytes: int | None = None, split_seconds: float | None = None,
               host: HostClock | None = None, on_samples=None,
               on_start: Callable[[list[DeviceRecorder]], None] | None = None,
               on_notice: Callable[[str, dict | None], None] | None = None) -> LogSummary:
    """Log ``devices`` into ``out`` until ``stop`` is set; return the summary.

    ``on_samples(name, samples, times)`` taps every device's decoded samples live (see
    :class:`acq.record.recorder.DeviceRecorder`); ``on_start(recorders)`` is called once they run,
    e.g. for a UI that shows their status and links.

    Every port is opened before the log file is created, so a bad port leaves no empty log.
    """
    host = host or host_clock()
    _same_port(devices)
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
    notices = threading.Lock()

    def on_port_check(rec: DeviceRecorder, check: PortCheck | None) -> None:
        if on_notice is not None:
            with notices:
                on_notice(*port_notice(rec, check, recorders, devices))

    try:
        writer.write_json("/polecal/host_clock", host.mapping(), host.to_utc_ns(t_start))
        if config is not None:
            writer.write_config(config, host.to_utc_ns(t_start))
        for spec, link in zip(devices, links, strict=True):
            stream = make_stream(spec.kind, spec.name, configure=spec.configure, **spec.options)
            recorders.append(DeviceRecorder(stream, link, writer, host, fatal, on_samples, kind=spec.kind,
                                            on_port_check=on_port_check,
                                            hunt_baud=spec.kind != "gx3" or not spec.configure))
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
