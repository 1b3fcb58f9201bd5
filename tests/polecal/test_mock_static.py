"""`polecal mock --scenario static` serves devices at rest: what its printed `polecal log` line records
is a static record, with the configured GX3 noise (issue 13: a log for the tour's Allan step).

The mock and the logger run as a user runs them (child processes, pseudo-terminals). Truth: the
configured angle random walk N (calib/default_config.toml), which for white rate noise sampled at
f_s gives a per-sample standard deviation N·√f_s; and fusion.model.allan's static test, which the
moving scenarios fail.
"""

from __future__ import annotations

import math
import shlex
import signal
import subprocess
import sys

import numpy as np
import pytest

from acq.log.reader import read_json
from calib.config import load_config
from fusion.model.allan import static_motion

pytestmark = pytest.mark.timeout(90)

LOG_S = "6"


def test_mock_serves_the_static_scenario_at_rest(tmp_path):
    mock = subprocess.Popen([sys.executable, "-m", "polecal", "mock", "--scenario", "static", "--no-adv",
                             "--duration", "60", "--link-dir", str(tmp_path / "links")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = mock.stdout.readline()
        line = next(line for line in mock.stdout if line.startswith("e.g."))
        words = shlex.split(line.removeprefix("e.g."))
        log = subprocess.run([sys.executable, "-m", *words, "--duration", LOG_S], cwd=tmp_path,
                             capture_output=True, text=True, timeout=60)
    finally:
        mock.send_signal(signal.SIGINT)
        mock.communicate(timeout=20)
    assert "of 'static'" in first
    assert log.returncode == 0, log.stdout + log.stderr
    imu = [d for _, d in read_json(tmp_path / "dive.mcap", "/gx3/imu")]
    nav = [d for _, d in read_json(tmp_path / "dive.mcap", "/phins/nav")]
    gyro = np.array([d["gyro_radps"] for d in imu])
    accel = np.array([d["accel_mps2"] for d in imu])
    rate_hz = load_config().microstrain.sample_rate_hz
    assert len(gyro) > 0.8 * float(LOG_S) * rate_hz
    assert static_motion(gyro, accel, rate_hz) is None
    expected = load_config().microstrain.noise.gyro_white_radps_rthz * math.sqrt(rate_hz)
    np.testing.assert_allclose(gyro.std(axis=0), expected, rtol=0.15)
    heading = np.unwrap([d["heading_rad"] for d in nav])
    assert len(nav) > 20 and np.ptp(heading) < math.radians(0.1)
    assert np.abs([[d["roll_rad"], d["pitch_rad"]] for d in nav]).max() < math.radians(0.1)
