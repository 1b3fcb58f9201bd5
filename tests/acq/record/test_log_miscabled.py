"""A mis-cabled `polecal log` says what is on each port and exits non-zero (issue 13).

Emulated devices on pseudo-terminals (polecal.mock_devices, fed by the truth simulator) are
cabled wrongly and the real command runs in child processes, all at once, for 10 s. A pty
ignores the baud, so acq.link.pty_device garbles both directions whenever the host's speed differs
from the emulator's, as a UART at the wrong speed does. The console must name what is on the
port before the 10 s are over (so within 10 s of start), give the fix, keep every raw byte, and
exit 3 when a device never gave a valid frame.
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys

import pytest

from acq.device.port_probe import identify
from acq.link.pty_device import PtyDevice
from acq.log.reader import iter_raw, read_json
from polecal.commands.log import fixed_command
from polecal.mock_devices import MockDevices

pytestmark = pytest.mark.timeout(120)

LOG_S = "10"


class _Mute:
    """A GX3 that is not powered: hears nothing, says nothing."""

    baud = 115200

    def receive(self, data, now_s):
        pass

    def poll(self, now_s):
        return b""


def polecal_log(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "polecal", "log", *args, "--duration", LOG_S],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Every case at once: name → (exit status, stdout + stderr, log path, mock)."""
    from fusion.sim import simulate

    tmp = tmp_path_factory.mktemp("miscabled")
    sim = simulate("deck", 60, 4)
    mocks = {
        "swapped": MockDevices(sim, link_dir=tmp / "swapped"),
        "adv_as_gx3": MockDevices(sim, with_adv=True, link_dir=tmp / "adv"),
        "wrong_baud": MockDevices(sim, phins_protocol="stdbin", link_dir=tmp / "baud"),
        "no_baud_fits": MockDevices(sim, with_adv=True, adv_baud=76800, link_dir=tmp / "odd"),
    }
    mute = PtyDevice(_Mute(), "mute", link_dir=tmp / "mute")
    mute.start()
    for mock in mocks.values():
        mock.start()
    try:
        p = {name: mock.paths for name, mock in mocks.items()}
        os.symlink(p["swapped"]["gx3"], tmp / "alias")
        args = {
            "swapped": ["--gx3", p["swapped"]["phins"], "--phins", p["swapped"]["gx3"]],
            "adv_as_gx3": ["--gx3", p["adv_as_gx3"]["adv"], "--phins", p["adv_as_gx3"]["phins"]],
            # The printed command of `polecal mock --phins-protocol stdbin` without its speed, and a GX3
            # given at the wrong speed: both are found at their own.
            "wrong_baud": ["--gx3", p["wrong_baud"]["gx3"], "--gx3-baud", "460800", "--phins",
                           p["wrong_baud"]["phins"]],
            "no_baud_fits": ["--adv", p["no_baud_fits"]["adv"]],
            "same_port": ["--gx3", str(tmp / "alias"), "--phins", p["swapped"]["gx3"]],
            "silent_gx3": ["--gx3", mute.path],
        }
        procs = {name: polecal_log(*a, "--out", str(tmp / f"{name}.mcap")) for name, a in args.items()}
        out = {}
        for name, proc in procs.items():
            stdout, stderr = proc.communicate(timeout=60)
            out[name] = (proc.returncode, stdout + stderr, tmp / f"{name}.mcap", mocks.get(name), p.get(name))
    finally:
        mute.stop()
        for mock in mocks.values():
            mock.stop()
    return out


def test_swapped_ports_are_named_with_the_fix(runs):
    status, text, path, _, ports = runs["swapped"]
    assert status == 3, text
    assert f"--gx3 {ports['phins']}: PHINS NMEA ($HEHDT" in text
    assert "are --gx3 and --phins swapped?" in text
    assert f"try: polecal log --gx3 {ports['gx3']} --phins {ports['phins']}" in text
    assert f"--phins {ports['gx3']}: no byte has come — the PHINS is on --gx3 {ports['phins']}" in text
    assert "gx3: NO VALID FRAME" in text and "phins: NO VALID FRAME" in text
    # Nothing lost: the PHINS bytes that came on the GX3's port are on /gx3/raw, the finding on /gx3/events.
    raw = b"".join(data for _, data in iter_raw(path, "gx3"))
    assert identify(raw).protocol.name == "nmea"
    checks = [d for _, d in read_json(path, "/gx3/events") if d["kind"] == "port_check"]
    assert checks and checks[0]["found"] == "nmea" and checks[0]["ok"] is False
    # The GX3 session sent the PHINS nothing and gave up at once, instead of reconfiguring every few seconds.
    configurations = [d for _, d in read_json(path, "/gx3/events") if d["kind"] == "configuration"]
    assert len(configurations) == 1 and "PHINS NMEA" in configurations[0]["found"]


def test_adv_given_as_gx3_is_named_and_the_phins_still_logged(runs):
    status, text, path, _, ports = runs["adv_as_gx3"]
    assert status == 3, text
    assert f"--gx3 {ports['adv']}: Nortek Vector" in text and "is on this port, not the GX3" in text
    assert f"give it as --adv {ports['adv']}" in text
    assert "gx3: NO VALID FRAME" in text and "phins: NO VALID FRAME" not in text
    assert len(read_json(path, "/phins/nav")) > 100


def test_wrong_bauds_are_found_and_the_devices_logged(runs):
    status, text, path, _, ports = runs["wrong_baud"]
    assert status == 0, text
    assert f"--phins {ports['phins']}: PHINS Std Bin" in text and "at 460800 baud, not 115200" in text
    assert "--phins-protocol was nmea" in text and "--phins-baud 460800 --phins-protocol stdbin" in text
    assert f"--gx3 {ports['gx3']}: GX3 single-byte" in text and "at 115200 baud, not 460800" in text
    assert len(read_json(path, "/phins/nav")) > 50 and len(read_json(path, "/gx3/imu")) > 300
    found = [d for _, d in read_json(path, "/phins/events") if d["kind"] == "port_check"]
    assert found[0]["baud_found"] == 460800 and found[0]["protocol_found"] == "stdbin"


def test_bytes_that_decode_at_no_usual_baud_are_called_a_wrong_baud(runs):
    status, text, path, _, ports = runs["no_baud_fits"]
    assert status == 3, text
    assert f"--adv {ports['adv']}:" in text and "decode as no known protocol at 115200 baud — the wrong baud?" in text
    assert "none decodes" in text
    assert "adv: NO VALID FRAME" in text
    assert sum(len(d) for _, d in iter_raw(path, "adv")) > 1000  # kept, all the same


def test_the_same_port_twice_is_refused_at_start(runs):
    status, text, path, _, _ = runs["same_port"]
    assert status == 1
    assert "--gx3 and --phins name the same port" in text and "each device needs its own port" in text
    assert "Traceback" not in text and len(text.strip().splitlines()) == 1
    assert not path.exists()


def test_the_log_command_printed_by_mock_works_as_printed(tmp_path):
    """`polecal mock --phins-protocol stdbin` serves Std Bin at 460 800 baud: its printed command says so."""
    mock = subprocess.Popen([sys.executable, "-m", "polecal", "mock", "--phins-protocol", "stdbin", "--no-adv",
                             "--duration", "60", "--link-dir", str(tmp_path / "links")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = next(line for line in mock.stdout if line.startswith("e.g."))
        words = shlex.split(line.removeprefix("e.g."))
        assert words[:2] == ["polecal", "log"] and "--phins-baud" in words
        log = subprocess.Popen([sys.executable, "-m", *words], cwd=tmp_path, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
        try:
            stdout, stderr = log.communicate(timeout=8)
        except subprocess.TimeoutExpired:
            log.send_signal(signal.SIGINT)
            stdout, stderr = log.communicate(timeout=20)
    finally:
        mock.send_signal(signal.SIGINT)
        mock.communicate(timeout=20)
    assert log.returncode == 0, stderr
    assert "speaks at" not in stderr and "NO VALID FRAME" not in stdout   # right as printed, nothing to find
    path = tmp_path / "dive.mcap"
    assert len(read_json(path, "/phins/nav")) > 20 and len(read_json(path, "/gx3/imu")) > 100
    assert all(d["source"] == "stdbin" for _, d in read_json(path, "/phins/nav"))


def test_a_silent_gx3_is_named_once_and_the_run_ends_on_time(runs):
    status, text, path, _, _ = runs["silent_gx3"]
    assert status == 3, text
    assert text.count("no byte has come — is the GX3 powered and cabled to this port?") == 1  # not every retry
    retries = [d for _, d in read_json(path, "/gx3/events") if d["kind"] == "disconnect"]
    assert len(retries) >= 1                                   # it kept asking, for a GX3 powered later
    assert "NO VALID FRAME in 10 s" in text                           # a stop ends a configuration in progress


def test_fixed_command_sets_removes_and_adds_options():
    from polecal.cli import build_parser

    args = build_parser().parse_args(["log", "--gx3", "A", "--phins", "B", "--phins", "C", "--out", "x.mcap",
                                      "--phins-baud", "9600"])
    assert fixed_command(args, {"--gx3": "B", "--phins": "A"}) == \
        "polecal log --gx3 B --phins A --phins C --phins-baud 9600 --out x.mcap"
    assert fixed_command(args, {"--gx3": None, "--adv": "A"}) == \
        "polecal log --phins B --phins C --phins-baud 9600 --out x.mcap --adv A"
    assert fixed_command(args, {"--phins-baud": "460800"}) == \
        "polecal log --gx3 A --phins B --phins C --phins-baud 460800 --out x.mcap"
