"""`polecal log` with the ADV end to end: emulated GX3, PHINS and Nortek Vector on ptys → MCAP.

The truth simulator's ADV samples feed the Vector emulator; the real command logs all three
devices in a child process. Independent truth: what the emulator sent (record=True), the
simulator's ADV samples (velocity before the instrument's 1 mm/s quantisation) and the emulator
time each record was released at.
"""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader

from acq.log.capture import Capture
from acq.log.reader import iter_raw, read_json
from acq.nortek.framer import NortekFramer
from polecal.mock_devices import MockDevices
from tests.acq.record.test_log_e2e import mono_times

pytestmark = pytest.mark.timeout(120)

LOG_S = 24.0


@pytest.fixture(scope="module")
def adv_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("adv") / "dive.mcap"
    mock = MockDevices.from_scenario("dive", LOG_S + 20, 11, record=True, with_adv=True)
    with mock:
        proc = subprocess.run([sys.executable, "-m", "polecal", "log", "--gx3", mock.paths["gx3"],
                               "--phins", mock.paths["phins"], "--adv", mock.paths["adv"], "--adv-coord", "xyz",
                               "--out", str(out), "--duration", str(LOG_S)],
                              capture_output=True, text=True, timeout=LOG_S + 60)
    assert proc.returncode == 0, proc.stderr
    return out, mock, proc.stdout, proc.stderr


def _sent_velocity(mock):
    """(offset, length, index in the simulation's ADV samples) of every velocity record the emulator sent."""
    frames = [f for f in NortekFramer().feed(bytes(mock.devices["adv"].sent)) if f.message.type == "velocity"]
    assert [f.message.count for f in frames] == [i % 256 for i in range(len(frames))]  # no reset, no decimation
    return [(f.offset, len(f.raw), i) for i, f in enumerate(frames)]


def _logged_slice(out, mock) -> tuple[int, bytes]:
    logged = b"".join(data for _, data in iter_raw(out, "adv"))
    sent = bytes(mock.devices["adv"].sent)
    start = sent.find(logged[:200])
    assert start >= 0 and sent[start:start + len(logged)] == logged
    return start, logged


def test_the_log_has_the_adv_channels(adv_log):
    out, mock, stdout, _ = adv_log
    with open(out, "rb") as fh:
        summary = make_reader(fh).get_summary()
    topics = {c.topic: c for c in summary.channels.values()}
    assert {"/adv/raw", "/adv/velocity", "/adv/system", "/adv/clock", "/adv/events", "/gx3/imu",
            "/phins/nav"} <= set(topics)
    assert summary.schemas[topics["/adv/velocity"].schema_id].name == "polecal.nortek.Velocity"
    assert "adv:" in stdout
    assert mock.paths["adv"].endswith("/adv")


def test_the_status_line_gives_the_vector_sampling_rate(adv_log):
    """The rate shown is the velocity records' (16 Hz here), not all records' (the 1 Hz system ones too)."""
    *_, stderr = adv_log
    rates = [float(m) for m in re.findall(r"adv +([0-9.]+) Hz", stderr)]
    assert rates and rates[-1] == pytest.approx(16.0, abs=0.5), stderr


def test_raw_channel_is_exactly_what_the_vector_sent(adv_log):
    out, mock, _, _ = adv_log
    start, logged = _logged_slice(out, mock)
    assert len(logged) > 0.9 * LOG_S * 16 * 24  # ≥ 90 % of 16 Hz × 24-byte records


def test_every_velocity_record_is_decoded_within_the_quantisation(adv_log):
    out, mock, _, _ = adv_log
    start, logged = _logged_slice(out, mock)
    expected = [i for off, n, i in _sent_velocity(mock) if off >= start and off + n <= start + len(logged)]
    _, rows = mono_times(out, "/adv/velocity")
    assert [d["count"] for d in rows] == [i % 256 for i in expected]
    assert len(rows) > 0.9 * LOG_S * 16
    truth = mock.sim.adv.vel_xyz_mps[expected]
    got = np.array([d["vel_xyz_mps"] for d in rows])
    assert np.abs(got - truth).max() <= 0.5e-3 + 1e-9  # 1 mm/s counts, rounded
    np.testing.assert_allclose([d["vel_mps"] for d in rows], got)
    assert {d["coord_system"] for d in rows} == {"xyz"}
    np.testing.assert_allclose([d["pressure_dbar"] for d in rows], mock.sim.adv.pressure_dbar[expected], atol=5e-4)


def test_disciplined_adv_times_are_within_a_few_ms_of_truth(adv_log):
    out, mock, _, _ = adv_log
    start, logged = _logged_slice(out, mock)
    expected = [i for off, n, i in _sent_velocity(mock) if off >= start and off + n <= start + len(logged)]
    t_log, rows = mono_times(out, "/adv/velocity")
    dev = mock.devices["adv"]
    true = np.array([dev.host_time_of(t) for t in mock.sim.adv.t_s[expected]])
    err = t_log - true
    assert np.all(np.diff(t_log) > 0)
    settled = true > true[0] + 5.0
    assert settled.sum() > 200
    # the floor is the unobservable minimum latency: 24 bytes at 115 200 baud (2.1 ms) + the pty pump
    assert 0.0 <= np.median(err[settled]) < 6e-3
    residual = err[settled] - np.median(err[settled])
    assert np.sqrt(np.mean(residual ** 2)) < 0.5e-3
    # the count wrapped (every 16 s at 16 Hz) without a reset
    kinds = [d["kind"] for _, d in read_json(out, "/adv/events")]
    assert "clock_reset" not in kinds


def test_decode_recognises_the_adv_raw_channel(adv_log):
    out, _, _, _ = adv_log
    _, rows = mono_times(out, "/adv/velocity")
    capture = Capture(out, device="adv")
    frames = [f for source, f in capture.frames() if source == "adv" and f.message.type == "velocity"]
    assert [f.message.count for f in frames] == [d["count"] for d in rows]


def test_mock_command_serves_the_adv_unless_told_not_to():
    def mock_paths(*extra):
        result = subprocess.run([sys.executable, "-m", "polecal", "mock", "--scenario", "deck", "--duration", "1",
                                 "--speed", "10", *extra], capture_output=True, text=True, timeout=60)
        assert result.returncode == 0, result.stderr
        return result.stdout

    with_adv = mock_paths()
    assert "adv: " in with_adv and "--adv " in with_adv
    assert "adv: " not in mock_paths("--no-adv")
