"""`polecal replay`: its printed `polecal log` line records the replayed ports as printed.

A simulated log of a Std Bin PHINS (what `polecal demo` records) is replayed on pseudo-terminals
by the real command; the `polecal log` line it prints is run as printed (plus --duration). The
truth is the log's own raw bytes: the samples the framers find in them must reach the new log.
Without the protocol taken from the bytes, the logger reads the Std Bin port as NMEA and records
nothing from it.
"""

from __future__ import annotations

import shlex
import subprocess
import sys

from acq.log.capture import Capture
from acq.log.reader import topics
from polecal.cli import main
from polecal.commands.replay import log_command

SIM_S = 8.0
START_DELAY_S = 6.0  # time for the logger to start before the first replayed byte, on a loaded machine too


def test_the_printed_log_line_records_a_stdbin_phins_as_printed(tmp_path, capsys):
    log = tmp_path / "dive.mcap"
    assert main(["simulate", "--scenario", "deck", "--duration", str(SIM_S), "--seed", "3",
                 "--phins-protocol", "stdbin", "--out", str(log)]) == 0
    capsys.readouterr()
    sent_phins = sum(1 for _ in Capture(log, device="phins").frames())
    replay = subprocess.Popen([sys.executable, "-m", "polecal", "replay", str(log), "--speed", "4",
                               "--start-delay", str(START_DELAY_S)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        while not line.startswith("log it:"):
            line = replay.stdout.readline()
            assert line, replay.stderr.read()
        words = shlex.split(line.removeprefix("log it:"))
        assert words[:3] == ["polecal", "log", "--no-configure"]
        assert words[words.index("--phins-protocol") + 1] == "stdbin"
        out = words[words.index("--out") + 1]
        assert out == str(tmp_path / "dive-replayed.mcap")
        logged = subprocess.run([sys.executable, "-m", *words, "--duration", str(START_DELAY_S + SIM_S / 4 + 1)],
                                capture_output=True, text=True, timeout=60)
        assert logged.returncode == 0, logged.stderr
    finally:
        replay.terminate()
        replay.communicate(timeout=30)
    counts = topics(out)
    assert sent_phins > 0.9 * SIM_S * 20
    assert counts.get("/phins/nav", 0) >= 0.8 * sent_phins, (counts, sent_phins)
    assert counts.get("/gx3/imu", 0) >= 0.8 * SIM_S * 100


def test_the_protocols_come_from_each_devices_bytes():
    body = b"HEHDT,123.4,T"
    checksum = 0
    for byte in body:
        checksum ^= byte
    nmea = b"$%s*%02X\r\n" % (body, checksum) * 50
    line = log_command("a/b.mcap", {"phins": "/p1", "phins2": "/p2"}, {"phins": (None, nmea, None),
                                                                       "phins2": (None, nmea, None)})
    assert line == "polecal log --no-configure --phins /p1 --phins /p2 --phins-protocol nmea --out a/b-replayed.mcap"
