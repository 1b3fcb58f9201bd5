"""The deck session: one :func:`acq.record.logger.run_logger` run and a live window of what it decoded.

The UI owns one :class:`DeckSession`. :meth:`DeckSession.run` blocks (the app calls it from a
thread worker) while the logger writes every device into the session's MCAP log; the
recorders' live tap fills bounded buffers that the screens read with :meth:`gx3_rates`,
:meth:`gx3_orientation` and :meth:`phins_attitude`. Times are the recorders' disciplined
sample times (s, host monotonic clock).

With a :class:`fusion.live.feed.LiveFeed` attached (:attr:`DeckSession.feed`), the tap also
queues every GX3 and PHINS sample into it, and a fusion thread of the session (started and
joined by :meth:`DeckSession.run`, never the UI thread) filters them as they become
processable. :meth:`snapshot_log` gives a complete copy of the log being written, for the
offline solvers.

A mis-cabled port is named as ``polecal log`` names it: the logger's port check
(:mod:`acq.device.port_probe`) gives one :class:`PortNotice` per finding (what is on the port, the
options that would cure it), kept in :attr:`DeckSession.notices`; :meth:`port_findings` gives
what each port without valid frames carries.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acq.device.port_probe import Finding
from acq.record.logger import OPTION, DeviceSpec, run_logger
from acq.record.recorder import RecorderStatus

__all__ = ["DeckSession", "PortNotice", "next_log_path"]

BUFFER_S = 600.0  # seconds of decoded samples kept for the wizards


def next_log_path(out: Path) -> Path:
    """``out`` if free, else the first free ``<stem>-0001<suffix>``, ``-0002`` …: each logging run gets
    its own file, named as ``polecal log`` names the parts of a split log (:func:`acq.log.writer.part_path`)."""
    from acq.log.writer import part_path

    n = 0
    while (candidate := part_path(out, n)).exists():
        n += 1
    return candidate


@dataclass(frozen=True)
class PortNotice:
    """One port-check line of the logger (:func:`acq.record.logger.port_notice`).

    device : the device name (``gx3``, ``phins``, …) it is about, None if no device's port
    matches. text : the whole line: the option and port, what is on the port and the likely
    cause. fix : device option → the value that would cure it (None: leave the option out), or
    None when there is no fix to give.
    """

    device: str | None
    text: str
    fix: dict | None = None

    @property
    def good(self) -> bool:
        """True for the line of a port that gives valid frames now (after a failed check)."""
        return self.text.endswith("frames now")

    @property
    def detail(self) -> str:
        """The line without its leading ``--option PORT:`` (what is on the port, the likely cause)."""
        head, sep, rest = self.text.partition(": ")
        return rest if sep and head.startswith("--") else self.text

    def fix_text(self) -> str:
        """The fix as deck options to restart with (``""`` when none), e.g. ``--gx3 B --phins A``."""
        if not self.fix:
            return ""
        given = " ".join(f"{option} {value}" for option, value in self.fix.items() if value is not None)
        dropped = " ".join(option for option, value in self.fix.items() if value is None)
        return "restart with " + " and ".join(
            part for part in (given, f"without {dropped}" if dropped else "") if part)


class DeckSession:
    """Devices, log and live buffers of one deck session.

    Parameters
    ----------
    specs : devices to record (:func:`acq.record.device_setup.device_specs`).
    out : the MCAP log of the first logging run; later runs get ``-2``, ``-3`` … suffixes.
    config : the configuration in force, as a dict (written into each log).
    max_rate_hz : the highest sample rate expected, to size the buffers (BUFFER_S of it).
    """

    def __init__(self, specs: list[DeviceSpec], out: str | Path, *, config: dict | None = None,
                 max_rate_hz: float = 1000.0):
        self.specs = specs
        self.out = Path(out)
        self.config = config
        self.recorders: list = []
        self.paths: list[Path] = []
        self.error: str | None = None
        self.summaries: list = []  # acq.record.logger.LogSummary of each finished logging run
        self._stop = threading.Event()
        self._running = threading.Event()
        self._lock = threading.Lock()
        n = int(BUFFER_S * max_rate_hz)
        self._gx3: deque = deque(maxlen=n)    # (t_s, gyro (3,), orientation matrix (3, 3) or None)
        self._phins: deque = deque(maxlen=n)  # (t_s, roll, pitch, heading)
        self.feed = None  # a fusion.live.feed.LiveFeed, fed by the tap while attached
        self.live = None  # an acq.record.foxglove_live.LiveServer: what the log gets is also served live
        self.fusion_error: str | None = None
        self.adv_note: str | None = None  # why the ADV velocity cannot give a current, if it cannot
        self.notices: list[PortNotice] = []  # every port-check line of the session, in order
        self._run_notices = 0  # index in notices where the current logging run's begin

    # -- logging ---------------------------------------------------------------------------
    @property
    def logging(self) -> bool:
        """True while a logging run is recording."""
        return self._running.is_set()

    def run(self) -> None:
        """Record into a new log until :meth:`stop`; blocks. A failure is kept in :attr:`error`."""
        from acq.errors import PolecalError

        self._stop.clear()
        self.recorders = []
        path = next_log_path(self.out)
        self.paths.append(path)
        with self._lock:
            self._run_notices = len(self.notices)
        self._running.set()
        fusion = threading.Thread(target=self._fuse, name="deck-fusion", daemon=True)
        fusion.start()
        try:
            self.summaries.append(run_logger(self.specs, path, config=self.config, stop=self._stop,
                                             on_samples=self._on_samples, on_start=self._on_start,
                                             on_notice=self._on_notice))
            self.error = None
        except PolecalError as exc:
            self.error = str(exc)
        finally:
            self._stop.set()
            fusion.join()
            self._running.clear()

    def written(self) -> list[str]:
        """What the session's logging runs wrote, for the console: each finished log (its parts, size,
        samples per device), a log an error cut short, or that no log was written."""
        lines = []
        finished = {Path(p) for summary in self.summaries for p in summary.paths}
        for summary in self.summaries:
            lines += summary.lines()
        for path in self.paths:
            if path not in finished and path.exists():
                lines.append(f"log: {path} (stopped by the error below)")
        return lines or ["no log written"]

    def _fuse(self) -> None:
        """The fusion thread: process the attached feed's queue as samples arrive, until :meth:`stop`."""
        from fusion.errors import FusionError

        while not self._stop.is_set():
            feed = self.feed
            if feed is None:
                self._stop.wait(0.1)
                continue
            feed.wait(0.1)
            try:
                self._log_fusion(feed, feed.process())
            except (FusionError, ValueError, np.linalg.LinAlgError) as exc:
                self.fusion_error = f"live fusion stopped: {exc}"
                self.feed = None

    def stop(self) -> None:
        """Ask the running :meth:`run` to finalise its log and return."""
        self._stop.set()

    def statuses(self) -> list[RecorderStatus]:
        """Live status of each device (empty until the recorders run)."""
        return [r.status for r in self.recorders]

    def reconnect(self, name: str) -> bool:
        """Close and reopen device ``name``'s link now (:meth:`acq.record.recorder.DeviceRecorder.reconnect`:
        no back-off wait, the device is re-configured); False when it is not being recorded."""
        for r in self.recorders:
            if r.name == name and self.logging:
                r.reconnect()
                return True
        return False

    def port_notes(self) -> dict[str, PortNotice]:
        """Device name → the latest port-check line of the current logging run about it."""
        with self._lock:
            return {n.device: n for n in self.notices[self._run_notices:] if n.device is not None}

    def port_findings(self) -> dict[str, Finding]:
        """Device name → what the port check found on its port, for each device that gave no
        valid frame since (empty when not logging)."""
        if not self.logging:
            return {}
        return {r.name: r.finding for r in self.recorders if r.finding is not None}

    def why_no_samples(self, kind: str = "gx3") -> str:
        """Why no sample of the ``kind`` device (gx3, phins, adv) has come, for a screen waiting for one."""
        from acq.device.port_probe import DEVICE_NAMES

        names = [s.name for s in self.specs if s.kind == kind]
        if not names:
            return f"no {DEVICE_NAMES[kind]} among the devices"
        if not self.logging:
            return "logging is off: press l"
        found = self.port_findings()
        if names[0] in found:
            return f"its port carries {found[names[0]].describe()}, not the {DEVICE_NAMES[kind]}: see Devices (d)"
        return f"no valid {DEVICE_NAMES[kind]} frame yet: see Devices (d)"

    @property
    def has_adv(self) -> bool:
        """True when an ADV is among the devices."""
        return any(s.kind == "adv" for s in self.specs)

    def snapshot_log(self, dest: str | Path) -> Path:
        """A complete MCAP copy of the current log at ``dest`` (the last log as-is when not logging).

        While logging, the writer is flushed and the file rewritten by :func:`acq.log.recover.recover`
        (every record up to the flush), exactly what ``polecal recover`` would give.
        """
        from acq.errors import LogFileError
        from acq.log.recover import recover

        if not self.paths:
            raise LogFileError("no log yet: start logging (l) first")
        if not self.logging or not self.recorders:
            return self.paths[-1]
        self.recorders[0].writer.flush()
        recover(self.paths[-1], dest, overwrite=True)
        return Path(dest)

    def to_log_time(self, t_s: float) -> float | None:
        """Session time ``t_s`` (s, host monotonic) as log time (s since the Unix epoch), None before logging."""
        if not self.recorders:
            return None
        host = self.recorders[0].host
        return host.to_utc_ns(t_s) * 1e-9

    def write_json(self, topic: str, obj: dict, schema_name: str | None = None) -> bool:
        """Log ``obj`` on ``topic`` now (host clock); False when no log is being written."""
        if not self.recorders or not self.logging:
            return False
        r = self.recorders[0]
        r.writer.write_json(topic, obj, r.host.to_utc_ns(r.host.now_s()), schema_name)
        return True

    def _log_fusion(self, feed, estimates) -> None:
        """Log the live estimates (/fusion/motion, the pole's frames on /tf), so the live view shows them."""
        from acq.errors import LogFileError
        from fusion.offline.fused_log import live_messages

        if not estimates or not self.recorders or not self.logging:
            return
        r = self.recorders[0]
        try:
            for topic, obj, t_s in live_messages(estimates, feed.filter.model.geometry):
                r.writer.write_json(topic, obj, r.host.to_utc_ns(t_s))
        except LogFileError:
            if r.writer.closed:  # the logging run ended (its log is final): estimates after it are not logged
                return
            raise

    def _on_start(self, recorders) -> None:
        self.recorders = list(recorders)
        if self.live is not None and self.recorders:
            self.recorders[0].writer.set_mirror(self.live)

    def _on_notice(self, text: str, fix: dict | None) -> None:
        """The logger's port-check line: each begins with the device's option and port (``--gx3 URL:``)."""
        device = next((s.name for s in self.specs if text.startswith(f"{OPTION[s.kind]} {s.url}:")), None)
        with self._lock:
            self.notices.append(PortNotice(device, text, fix))

    def _on_samples(self, name: str, samples, times) -> None:
        kind = next((s.kind for s in self.specs if s.name == name), None)
        with self._lock:
            for sample, t in zip(samples, times, strict=True):
                p = sample.payload
                if kind == "gx3" and "gyro_radps" in p:
                    self._gx3.append((t, p["gyro_radps"], p.get("orientation_matrix")))
                    if self.feed is not None and p.get("accel_mps2") is not None:
                        self.feed.add_gx3(t, p["gyro_radps"], p["accel_mps2"])
                elif name == "phins" and "roll_rad" in p and p.get("heading_rad") is not None:
                    self._phins.append((t, p["roll_rad"], p["pitch_rad"], p["heading_rad"]))
                    if self.feed is not None:
                        self.feed.add_phins(t, p["roll_rad"], p["pitch_rad"], p["heading_rad"], p.get("rates_b_radps"),
                                            p.get("accel_b_mps2"), p.get("vel_ned_mps"))
                elif kind == "adv" and "vel_mps" in p:
                    if p.get("vel_xyz_mps") is None:
                        self.adv_note = f"ADV velocity in {p.get('coord_system', '?')} coordinates, not XYZ"
                    elif self.feed is not None:
                        self.adv_note = None
                        self.feed.add_adv(t, p["vel_xyz_mps"])

    # -- live buffers ----------------------------------------------------------------------
    def now_s(self) -> float | None:
        """The latest GX3 sample time (s), or None before the first."""
        with self._lock:
            return self._gx3[-1][0] if self._gx3 else None

    def gx3_rates(self, since_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(t (N,) s, ω (N, 3) rad/s in μ) of the GX3 since ``since_s`` (all kept if None)."""
        with self._lock:
            rows = [(t, g) for t, g, _ in self._gx3 if since_s is None or t >= since_s]
        if not rows:
            return np.empty(0), np.empty((0, 3))
        return np.array([r[0] for r in rows]), np.array([r[1] for r in rows], dtype=float)

    def gx3_orientation(self, since_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(t (N,) s, M (N, 3, 3)) GX3 orientation matrices M = R_wμ since ``since_s``."""
        with self._lock:
            rows = [(t, m) for t, _, m in self._gx3 if m is not None and (since_s is None or t >= since_s)]
        if not rows:
            return np.empty(0), np.empty((0, 3, 3))
        return np.array([r[0] for r in rows]), np.array([r[1] for r in rows], dtype=float).reshape(-1, 3, 3)

    def phins_attitude(self, since_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(t (N,) s, roll/pitch/heading (N, 3) rad) of the first PHINS since ``since_s``."""
        with self._lock:
            rows = [r for r in self._phins if since_s is None or r[0] >= since_s]
        if not rows:
            return np.empty(0), np.empty((0, 3))
        arr = np.array(rows, dtype=float)
        return arr[:, 0], arr[:, 1:]
