"""DeviceRecorder over a real pseudo-terminal: per-read stamps, batched processing, live-tap latency,
reconnect on request. (Gathered reads: tests/test_log_e2e.py, through `polecal log`.)

The device sends a counter byte every 10 ms; the pty's own record of what it sent and when is the
truth the log is compared against.
"""

import threading
import time

import numpy as np

from acq.clock import HostClock
from acq.mcap_log import LogWriter
from acq.mcap_read import iter_raw, read_json
from acq.message import FramerStats
from acq.pty_device import PtyDevice
from acq.recorder import BATCH_S, DeviceRecorder
from acq.serial_link import SerialLink
from acq.streams import Sample


class CounterEmulator:
    """Sends byte ``k mod 251`` at device time ``k × 10 ms`` (distinct for 2.5 s, so a log aligns)."""

    baud = 115200

    def __init__(self):
        self.k = 0

    def receive(self, data, now_s):
        pass

    def poll(self, now_s):
        out = bytearray()
        while self.k * 0.01 <= now_s:
            out.append(self.k % 251)
            self.k += 1
        return bytes(out)


class TickStream:
    """Each byte is one sample; its device time is its count × 10 ms (the emulator's tick)."""

    name = "echo"

    def __init__(self):
        self.stats = FramerStats()
        self.n = 0
        self.connect_threads: list[str] = []

    def feed(self, data: bytes) -> list[Sample]:
        out = []
        for _ in data:
            out.append(Sample("/echo/imu", self.n * 0.01, {"ticks": self.n}, schema="polecal.gx3.Imu"))
            self.n += 1
        return out

    def on_connect(self, link, log_read) -> dict:
        self.connect_threads.append(threading.current_thread().name)
        return {"configured": False}


def record(tmp_path, seconds, during=None):
    """Record the ticker for ``seconds``; return (log path, device, host clock, tap calls, stream)."""
    host, calls, stream = HostClock(), [], TickStream()

    def tap(name, samples, times):
        calls.append((time.monotonic(), name, threading.current_thread().name, list(samples), list(times)))

    path = tmp_path / "rec.mcap"
    with PtyDevice(CounterEmulator(), "echo", record=True) as dev:
        link = SerialLink(dev.path, read_timeout_s=0.05, quiet_s=0.0025)
        with LogWriter(path) as writer:
            rec = DeviceRecorder(stream, link, writer, host, threading.Event(), tap)
            rec.start()
            if during is not None:
                during(rec)
            time.sleep(seconds)
            rec.stop()
            rec.join(5.0)
    assert rec.error is None
    return path, dev, host, calls, stream


def read_latencies(path, dev, utc_minus_mono_ns: int, device: str = "echo"):
    """(raw reads of ``device``, their stamps (s, host monotonic), latency of each read's last byte (s)),
    from what the pty ``dev`` recorded it sent; ``utc_minus_mono_ns`` maps the log times to monotonic."""
    raw = list(iter_raw(path, device))
    stamps = (np.array([t for t, _ in raw]) - utc_minus_mono_ns) * 1e-9
    logged = b"".join(d for _, d in raw)
    start = bytes(dev.sent).find(logged[:20])
    assert start >= 0 and bytes(dev.sent)[start:start + len(logged)] == logged  # every byte, in order
    offsets = np.array([o for o, _ in dev.sent_times])
    sent_at = np.array([dev.host_time_of(t) for _, t in dev.sent_times])
    ends = start + np.cumsum([len(d) for _, d in raw]) - 1
    return raw, stamps, stamps - sent_at[np.searchsorted(offsets, ends, side="right") - 1]


def test_each_read_is_stamped_as_it_returns_and_processed_in_batches(tmp_path):
    path, dev, host, calls, _ = record(tmp_path, 1.8)
    assert len(dev.sent) < 251  # so the counter bytes are distinct and the log aligns with what was sent
    raw, stamps, latency = read_latencies(path, dev, host.utc_minus_mono_ns)
    logged = b"".join(d for _, d in raw)
    assert np.all(np.diff(stamps) > 0)
    # one read per 10 ms tick, but far fewer batches: the reads are queued, not processed one by one
    assert len(raw) > 140 and len(raw) > 3 * len(calls)
    # stamped when the read returned, never before the byte was sent, and not when the batch ran
    assert latency.min() >= 0.0025  # a read ends once the line has been quiet for 2.5 ms
    assert np.median(latency) < 0.0025 + 0.004  # and is stamped then, not when its batch is processed
    # every sample carries the stamp of its own read
    per_byte = np.repeat(stamps, [len(d) for _, d in raw])
    rows = read_json(path, "/echo/imu")
    assert len(rows) == len(logged)
    assert np.array_equal([d["t_host_s"] for _, d in rows], per_byte)


def test_live_tap_latency_is_at_most_one_batch(tmp_path):
    _, _, _, calls, _ = record(tmp_path, 1.5)
    assert {(name, thread) for _, name, thread, _, _ in calls} == {("echo", "record-echo")}
    # disciplined times are at or before the read's stamp, so this over-states the delay if anything
    delay = np.array([t_call - min(times) for t_call, _, _, _, times in calls])
    assert delay.min() >= 0.0
    assert np.percentile(delay, 90) < 0.05 and BATCH_S <= 0.05


def test_reconnect_on_request_reconfigures_in_the_recorder_thread(tmp_path):
    def reconnect_later(rec):
        time.sleep(0.5)
        threading.Thread(target=rec.reconnect).start()  # asked from another thread, e.g. the UI

    path, _, host, _, stream = record(tmp_path, 1.0, during=reconnect_later)
    events = read_json(path, "/echo/events")
    kinds = [d["kind"] for _, d in events]
    assert kinds.count("connect") == 2 and kinds.count("configuration") == 2
    (t_disc, disc), = [(t, d) for t, d in events if d["kind"] == "disconnect"]
    assert disc["detail"] == "reconnect requested"
    assert stream.connect_threads == ["record-echo", "record-echo"]
    raw_t = np.array([t for t, _ in iter_raw(path, "echo")])
    assert np.sum(raw_t > t_disc) > 20  # logging goes on after the reconnection

