"""DeviceRecorder over a real pseudo-terminal: per-read stamps, batched processing, live-tap latency,
reconnect on request. (Gathered reads: tests/acq/record/test_log_e2e.py, through `polecal log`.)

The device sends a counter byte every 10 ms; the pty's own record of what it sent and when is the
truth the log is compared against.
"""

import threading
import time

import numpy as np

from acq.clock.discipline import HostClock
from acq.device.streams import Sample
from acq.gx3.framer import Gx3Framer
from acq.link.pty_device import PtyDevice
from acq.link.serial_link import SerialLink
from acq.log.reader import iter_raw, read_json
from acq.log.writer import LogWriter
from acq.message import FramerStats
from acq.record.recorder import BATCH_S, DeviceRecorder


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
    rate_topic = "/echo/imu"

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



# -- ports that streamed before the logger opened them ------------------------------------------


PRE_OPEN_S = 20.0


def _stamps_and_arrivals(path, device: str, topic: str, utc_minus_mono_ns: int):
    """Per sample of ``topic``: (stamp ns, its read's arrival ns, payload), and the /raw stamps (ns)."""
    raw_ns = {t - utc_minus_mono_ns for t, _ in iter_raw(path, device)}
    rows = [(t - utc_minus_mono_ns, round(d["t_host_s"] * 1e9), d) for t, d in read_json(path, topic)]
    return rows, raw_ns


def test_ports_streaming_20s_before_the_logger_opens_them(tmp_path):
    """A GX3 and a PHINS stream 20 s before the logger opens them, behind a USB-bridge FIFO
    (4 KiB, acq.link.pty_device) and — a serial device server's socket buffer — 256 KiB. No sample
    is stamped after the read that brought it; samples the buffers held are flagged backlog,
    stamped by their device clock: within 20 ms of when they were sent, although they arrived up to
    17 s later. (Through the 4 KiB FIFO little or nothing is held by the time the recorder reads:
    the logger's first opening and pyserial's flush at the second discard it, as a bridge's reset
    does; what the FIFO and the pty refilled with in between is at most their sizes' worth, ≈ 1.5 s.)"""
    from acq.gx3.emulator import Gx3Emulator
    from acq.phins.nmea_emulator import PhinsNmeaEmulator
    from acq.record.logger import DeviceSpec, run_logger
    from fusion.sim import simulate

    sim = simulate("deck", PRE_OPEN_S + 15, 2)
    t0 = float(min(sim.gx3.t_s[0], sim.phins.t_s[0]))
    fifos = {"gx3": 4096, "phins": 4096, "gx3big": 256 * 1024}
    emulators = {"gx3": Gx3Emulator(sim.gx3, streaming=True), "phins": PhinsNmeaEmulator(sim.phins, 20.0),
                 "gx3big": Gx3Emulator(sim.gx3, streaming=True)}
    devs = {name: PtyDevice(emu, name, record=True, time_offset_s=t0, link_dir=tmp_path / "links",
                            fifo_bytes=fifos[name]) for name, emu in emulators.items()}
    for dev in devs.values():
        dev.start()
    try:
        time.sleep(PRE_OPEN_S)
        stop = threading.Event()
        threading.Timer(4.0, stop.set).start()
        host = HostClock()
        t_open = host.now_s()
        specs = [DeviceSpec("gx3", "gx3", devs["gx3"].path, configure=False),
                 DeviceSpec("phins", "phins", devs["phins"].path, options={"protocol": "nmea"}),
                 DeviceSpec("gx3", "gx3big", devs["gx3big"].path, configure=False)]
        summary = run_logger(specs, tmp_path / "late.mcap", stop=stop, host=host)
    finally:
        for dev in devs.values():
            dev.stop()
    path = summary.paths[0]
    held = {}
    for name, topic in (("gx3", "/gx3/imu"), ("phins", "/phins/nav"), ("gx3big", "/gx3big/imu")):
        rows, raw_ns = _stamps_and_arrivals(path, name, topic, host.utc_minus_mono_ns)
        assert len(rows) > 50, name
        assert all(arrival in raw_ns for _, arrival, _ in rows), name       # t_host_s is a read's stamp
        late = [(s - a) * 1e-9 for s, a, _ in rows if s > a]
        assert not late, f"{name}: {len(late)} samples stamped after their read, up to {max(late):.3f} s"
        stamps = np.array([s for s, _, _ in rows])
        assert np.all(np.diff(stamps) >= 0), name
        held[name] = [(s * 1e-9, a * 1e-9, d) for s, a, d in rows if d.get("backlog")]
    # What the buffers held at open: ≤ 4 KiB (≈ 0.5 s of GX3, ≈ 0.3 s of PHINS), ≈ 17 s behind 256 KiB.
    assert len(held["gx3big"]) > 10 * 100
    held_for = {}  # s, the longest a held frame waited in its buffer
    for name in ("gx3", "gx3big"):
        dev = devs[name]
        offsets = np.array([o for o, _ in dev.sent_times])
        sent_at = np.array([dev.host_time_of(t) for _, t in dev.sent_times])
        assert all(stamp < arrival for stamp, arrival, _ in held[name]), name
        # Truth: when the emulator sent each held frame (its ticks at 62 500 /s from the first frame's).
        frames = [f for f in Gx3Framer().feed(bytes(dev.sent)) if "gyro_radps" in f.message.fields]
        sent_of_ticks = {f.message.ticks: sent_at[np.searchsorted(offsets, f.offset, side="right") - 1]
                         for f in frames}
        sent = np.array([sent_of_ticks[p["ticks"]] for _, _, p in held[name]])
        stamps = np.array([s for s, _, _ in held[name]])
        arrivals = np.array([a for _, a, _ in held[name]])
        assert np.all(sent < t_open), name                                   # held indeed
        # By the device clock (skew still unknown: ε·15 s, and the anchor's own error), not by arrival:
        assert np.all(np.abs(stamps - sent) < 0.02), name
        # A FIFO keeps its newest bytes: what it held is at most its size's worth of stream old, and
        # the pty's own buffer's (≈ 20 KiB on Linux, raw mode).
        bytes_per_s = len(dev.sent) / (sent_at[-1] - sent_at[0])
        held_for[name] = np.max(arrivals - sent) if len(held[name]) else 0.0
        assert held_for[name] < 2.0 * (fifos[name] + 32 * 1024) / bytes_per_s + 0.5, (name, held_for[name])
    assert held_for["gx3big"] > 10.0  # the 256 KiB one held the stream's first seconds
