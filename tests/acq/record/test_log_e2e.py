"""`polecal log` end to end on pseudo-terminals, read back with the mcap library.

Emulated GX3 (50 ppm clock drift, 0–10 ms delivery jitter, 100 ms stalls, flipped and dropped
bytes) and PHINS, fed by the truth simulator, are logged by the real command in a child
process. The emulators' own record of what they sent (before faults) and the fault
injector's record of what it damaged are the independent truth.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from acq.gx3.framer import Gx3Framer
from acq.link.faults import FaultPlan
from acq.log.reader import iter_raw, read_json, topics
from acq.phins.nmea_epoch import EpochAssembler
from acq.phins.nmea_framer import NmeaFramer
from acq.record.recorder import LOG_GATHER_S
from polecal.mock_devices import MockDevices
from tests.acq.record.test_recorder import read_latencies

pytestmark = pytest.mark.timeout(400)

LOG_S = 75.0
GX3_FAULTS = FaultPlan(flip=1e-4, drop=5e-5, jitter=0.010, stall=0.1, stall_s=0.1, seed=7)  # 1 % of time stalled


def polecal(*args, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "polecal", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def mono_times(path, topic) -> tuple[np.ndarray, list[dict]]:
    """Disciplined times of ``topic`` as host monotonic seconds, with the payloads."""
    (_, mapping), = read_json(path, "/polecal/host_clock")
    rows = read_json(path, topic)
    t = (np.array([lt for lt, _ in rows], dtype=np.int64) - mapping["utc_minus_mono_ns"]) * 1e-9
    return t, [d for _, d in rows]


@pytest.fixture(scope="module")
def dive_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e") / "dive.mcap"
    mock = MockDevices.from_scenario("dive", LOG_S + 40, 3, faults={"gx3": GX3_FAULTS}, record=True,
                                     sim_overrides={"gx3_drift_ppm": 50.0})
    with mock:
        proc = polecal("log", "--gx3", mock.paths["gx3"], "--phins", mock.paths["phins"], "--out", str(out),
                       "--duration", str(LOG_S))
        stdout, stderr = proc.communicate(timeout=LOG_S + 60)
    assert proc.returncode == 0, stderr
    return out, mock, stdout


def test_log_is_valid_mcap_with_the_contract_channels(dive_log):
    out, _, stdout = dive_log
    with open(out, "rb") as fh:
        summary = make_reader(fh).get_summary()
    topics_in_file = {c.topic for c in summary.channels.values()}
    assert {"/gx3/raw", "/phins/raw", "/gx3/imu", "/phins/nav", "/gx3/clock", "/phins/clock", "/gx3/events",
            "/phins/events", "/polecal/config"} <= topics_in_file
    assert "gx3:" in stdout and "phins:" in stdout


def test_raw_channel_holds_exactly_the_bytes_received(dive_log):
    out, mock, _ = dive_log
    logged = b"".join(data for _, data in iter_raw(out, "phins"))
    sent = bytes(mock.devices["phins"].sent)
    start = sent.find(logged[:200])
    assert start >= 0 and sent[start:start + len(logged)] == logged  # PHINS had no faults: a contiguous slice


def test_every_intact_gx3_frame_is_logged_and_damaged_ones_are_not(dive_log):
    out, mock, _ = dive_log
    dev = mock.devices["gx3"]
    damaged = np.array(sorted(dev.injector.damaged))
    frames = [f for f in Gx3Framer().feed(bytes(dev.sent)) if "ticks" in f.message.fields
              and "gyro_radps" in f.message.fields]
    _, logged = mono_times(out, "/gx3/imu")
    logged_ticks = {d["ticks"] for d in logged}
    lo, hi = min(logged_ticks), max(logged_ticks)
    window = [f for f in frames if lo <= f.message.ticks <= hi]
    hit = np.searchsorted(damaged, [f.offset for f in window], side="left")
    is_damaged = np.array([h < len(damaged) and damaged[h] < f.offset + len(f.raw)
                           for f, h in zip(window, hit, strict=True)])
    intact = {f.message.ticks for f, d in zip(window, is_damaged, strict=True) if not d}
    assert len(window) > 0.95 * LOG_S * 100
    assert intact <= logged_ticks
    missing = {f.message.ticks for f in window} - logged_ticks
    assert is_damaged.sum() > 20  # the injection did something
    assert abs(len(missing) - int(is_damaged.sum())) <= 2


def test_every_phins_epoch_is_logged(dive_log):
    out, mock, _ = dive_log
    assembler = EpochAssembler()
    sent = [e for f in NmeaFramer().feed(bytes(mock.devices["phins"].sent)) for e in assembler.push(f.message)]
    _, logged = mono_times(out, "/phins/nav")
    sent_times = [round(e.time_utc_s, 3) for e in sent]
    logged_times = [round(d["time_utc_s"], 3) for d in logged]
    first = sent_times.index(logged_times[0])
    assert logged_times[:-1] == sent_times[first:first + len(logged_times) - 1]


def test_disciplined_gx3_time_error_and_drift(dive_log):
    out, mock, _ = dive_log
    dev = mock.devices["gx3"]
    t_log, logged = mono_times(out, "/gx3/imu")
    index = {int(t): i for i, t in enumerate(mock.sim.gx3.ticks)}
    true = np.array([dev.host_time_of(mock.sim.gx3.t_s[index[d["ticks"]]]) for d in logged])
    err = t_log - true
    assert np.all(np.diff(t_log) > 0)  # no backwards step
    late = true > true[0] + 60.0
    assert late.sum() > 500
    residual = err[late] - np.median(err[late])
    assert np.sqrt(np.mean(residual ** 2)) < 0.2e-3  # DESIGN.md §4 target: < 0.2 ms RMS after 60 s
    # the constant left is the unobservable minimum latency: 79 bytes at 115 200 baud (6.9 ms) + the pty pump
    # (a 2 ms period) + the reader's wake-up; 11.5–12.1 ms seen on a 2-core host with a second test worker busy
    assert 0.0 <= np.median(err[late]) < 15e-3
    _, clock = mono_times(out, "/gx3/clock")
    # GX3 timer fast by 50 ppm → host ≈ (1 − 50 ppm) · device: skew −50 ppm. After 75 s the fit pins the
    # sign and size; the 1 ppm-after-10-minutes target is tests/acq/clock/test_clock.py's. On a loaded host the
    # smallest latency itself wanders by tenths of a millisecond within a minute, and the slope of a
    # 75 s envelope error is that wander over the span (5.4 ppm seen in CI): what must hold is that the
    # skew error, accumulated over the fit's span, stays inside the 1 ms time-offset budget.
    last = clock[-1]
    assert last["skew_ppm"] == pytest.approx(-50.0, abs=10.0)
    assert abs(last["skew_ppm"] + 50.0) * 1e-6 * last["span_s"] < 1e-3


def test_reads_gather_on_the_clean_phins_link_and_not_on_the_jittery_gx3(dive_log):
    """Once a clock is locked, `polecal log` lets reads gather on a link whose reads keep ending near
    the clock envelope — this PHINS has no faults — and keeps them one frame long on a jittery one
    (this GX3: 0–10 ms delivery jitter), where the envelope needs every frame (acq/record/recorder.py)."""
    out, mock, _ = dive_log
    modes = {dev: [(t, d) for t, d in read_json(out, f"/{dev}/events") if d["kind"] == "read_mode"]
             for dev in ("gx3", "phins")}
    assert modes["gx3"] == []
    assert np.median([len(d) for _, d in iter_raw(out, "gx3")]) <= 3 * 79  # 79-byte 0xCC frames
    (t_switch, switch), *later = modes["phins"]
    assert switch["gather_s"] == LOG_GATHER_S and switch["floor_fraction"] >= 0.10
    # a loaded machine's pty pump can make the link jittery for a while: the recorder then stops
    # gathering (a later read_mode event), as it must; the reads judged are those it gathered
    t_end = later[0][0] if later else np.inf
    (_, mapping), = read_json(out, "/polecal/host_clock")
    raw, stamps, latency = read_latencies(out, mock.devices["phins"], mapping["utc_minus_mono_ns"], "phins")
    t_log = np.array([t for t, _ in raw])
    sizes = np.array([len(d) for _, d in raw])
    after = (t_log > t_switch + 500_000_000) & (t_log < t_end)
    before = ~after & (t_log > t_log[0] + 2_000_000_000)
    assert after.sum() > 100 and np.median(sizes[after]) >= 1.8 * np.median(sizes[before])  # ≥ 2 bursts a read
    # a read still ends when the line has been quiet 2.5 ms after bytes it saw arrive: the latency of its
    # last byte is what it was before the switch (SerialLink.max_read_s cuts a read on a line that never
    # goes quiet, which a loaded machine's pty pump can cause now and then)
    assert np.mean(latency[after] >= 0.0025) >= 0.9
    assert np.median(latency[after]) < np.median(latency[before]) + 0.002


def test_unplug_and_replug_one_device(tmp_path):
    out = tmp_path / "unplug.mcap"
    mock = MockDevices.from_scenario("dive", 60, 4, record=True)
    with mock:
        proc = polecal("log", "--gx3", mock.paths["gx3"], "--phins", mock.paths["phins"], "--out", str(out),
                       "--duration", "14")
        time.sleep(5.0)
        mock.devices["gx3"].unplug()
        time.sleep(3.0)
        t_replug = time.monotonic()
        mock.devices["gx3"].replug()
        _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    t_gx3, _ = mono_times(out, "/gx3/imu")
    after = t_gx3[t_gx3 > t_replug]
    assert after.size > 300 and after[0] - t_replug < 2.0  # logging resumes within 2 s
    kinds = [d["kind"] for _, d in read_json(out, "/gx3/events")]
    assert "disconnect" in kinds and kinds.count("connect") >= 2 and kinds.count("configuration") >= 2
    # the PHINS lost nothing: consecutive epochs 50 ms apart all the way through the outage
    _, nav = mono_times(out, "/phins/nav")
    steps = np.diff([d["time_utc_s"] for d in nav])
    assert np.allclose(steps, 0.05, atol=1e-3)


def test_sigkill_then_recover_keeps_everything_up_to_the_last_flush(tmp_path):
    out = tmp_path / "killed.mcap"
    mock = MockDevices.from_scenario("dive", 60, 5, record=True)
    with mock:
        proc = polecal("log", "--gx3", mock.paths["gx3"], "--phins", mock.paths["phins"], "--out", str(out))
        time.sleep(7.0)
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        sent_before = bytes(mock.devices["phins"].sent[:_sent_by(mock.devices["phins"], t_kill - 1.5)])
    fixed = tmp_path / "fixed.mcap"
    result = subprocess.run([sys.executable, "-m", "polecal", "recover", str(out), "-o", str(fixed)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    with open(fixed, "rb") as fh:
        assert make_reader(fh).get_summary() is not None  # a valid, indexed file
    logged = b"".join(data for _, data in iter_raw(fixed, "phins"))
    assert len(logged) > 0.5 * len(sent_before)
    tail = sent_before[-2000:]
    assert tail in logged  # bytes sent more than 1.5 s before the kill were flushed and recovered
    assert topics(fixed)["/gx3/imu"] > 300


def _sent_by(dev, t_mono: float) -> int:
    """Bytes the emulator had sent by host time ``t_mono``."""
    offsets = [off for off, t_emu in dev.sent_times if dev.host_time_of(t_emu) <= t_mono]
    return offsets[-1] if offsets else 0


def test_bad_ports_and_paths_give_one_line_errors(tmp_path):
    mock = MockDevices.from_scenario("dive", 30, 6)
    with mock:
        cases = [
            (["--gx3", str(tmp_path / "ttyNONE"), "--out", str(tmp_path / "a.mcap")], "no such device"),
            (["--gx3", mock.paths["gx3"], "--out", str(tmp_path / "missing" / "dir" / "a.mcap")], "a.mcap"),
            (["--phins", mock.paths["phins"], "--out", str(tmp_path)], str(tmp_path)),
        ]
        for args, fragment in cases:
            _fails_with(args, fragment)
        from serial import Serial

        with Serial(mock.paths["phins"], exclusive=True):  # another program holds the port
            _fails_with(["--phins", mock.paths["phins"], "--out", str(tmp_path / "b.mcap")], "busy")
    assert not (tmp_path / "b.mcap").exists()  # a bad port leaves no empty log behind


def _fails_with(args: list[str], fragment: str) -> None:
    result = subprocess.run([sys.executable, "-m", "polecal", "log", *args, "--duration", "1"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 1, (args, result.stderr)
    assert "Traceback" not in result.stderr
    assert fragment in result.stderr and len(result.stderr.strip().splitlines()) == 1, result.stderr
