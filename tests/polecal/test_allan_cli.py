"""`polecal allan` on a static GX3 log with known white-noise densities (written byte for byte)."""

import json

import numpy as np
import pytest

from acq.gx3.batch import encode_frames
from acq.log.writer import LogWriter
from calib.config import load_config
from polecal.cli import main

RATE_HZ = 100.0
GYRO_WHITE = np.radians(0.03)      # rad/s/√Hz (the GX3 reference level)
ACCEL_WHITE = 80e-6 * 9.80665      # m/s²/√Hz


def static_log(path, seconds: float = 600.0, seed: int = 4):
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE_HZ)
    gyro = GYRO_WHITE * np.sqrt(RATE_HZ) * rng.standard_normal((n, 3)) + [1e-3, -2e-3, 5e-4]
    accel = ACCEL_WHITE * np.sqrt(RATE_HZ) * rng.standard_normal((n, 3)) + [0.0, 0.0, -9.80665]
    data = encode_frames("accel_rate_mag_orient", accel_mps2=accel, gyro_radps=gyro,
                         orientation_matrix=np.tile(np.eye(3), (n, 1, 1)),
                         ticks=(np.arange(n) * 625).astype(np.uint32))
    size = len(data) // n
    t0 = 1.7e9
    with LogWriter(path, fsync=False) as writer:
        for k in range(n):  # one read per frame, 1.5 ms after the sample
            writer.write_raw("gx3", data[k * size:(k + 1) * size], int((t0 + k / RATE_HZ + 0.0015) * 1e9))
    return path


def test_allan_recovers_the_white_noise_densities(tmp_path, capsys):
    log = static_log(tmp_path / "static.mcap")
    cfg = tmp_path / "polecal.toml"
    user_text = "# our vehicle\n[site]\nlatitude_deg = 47.9  # Brest\n"
    cfg.write_text(user_text)
    code = main(["allan", str(log), "--json", str(tmp_path / "a.json"), "--plot", str(tmp_path / "a.png"),
                 "--config", str(cfg), "--write-config"])
    out = capsys.readouterr().out
    assert code == 0 and "gyro x" in out
    noise = json.loads((tmp_path / "a.json").read_text())["noise"]
    assert noise["gyro_white_radps_rthz"] == pytest.approx(GYRO_WHITE, rel=0.1)
    assert noise["accel_white_mps2_rthz"] == pytest.approx(ACCEL_WHITE, rel=0.1)
    assert load_config(cfg).microstrain.noise.gyro_white_radps_rthz == pytest.approx(noise["gyro_white_radps_rthz"])
    assert (tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"
    text = cfg.read_text()
    assert text.startswith(user_text)  # the user's lines and comments kept, the noise added after them
    assert "[microstrain.noise]" in text and "lever_arm_m" not in text and "[phins]" not in text
    assert "written into" in out and "microstrain.noise.gyro_white_radps_rthz" in out


def test_allan_refuses_a_short_log(tmp_path, capsys):
    log = static_log(tmp_path / "short.mcap", seconds=5.0)
    assert main(["allan", str(log)]) == 1
    assert "needs minutes" in capsys.readouterr().err


def test_allan_refuses_a_moving_log_with_the_reason(tmp_path, capsys):
    """A deck log (hand rotations from 10 s): no numbers, no figure, the config untouched."""
    from fusion.sim import simulate
    from polecal.sim_log import write_sim_log

    log = write_sim_log(simulate("deck", 90.0, 1), tmp_path / "deck.mcap", adv=False)
    cfg = tmp_path / "polecal.toml"
    cfg.write_text("# mine\n")
    code = main(["allan", str(log), "--plot", str(tmp_path / "a.png"), "--config", str(cfg), "--write-config"])
    captured = capsys.readouterr()
    assert code == 1 and "gyro x" not in captured.out
    err = captured.err
    assert "not a static record: the 1-s mean gyro rate about its median reached" in err
    assert "rad/s (limit for a sensor at rest 0.01 rad/s)" in err and "from the log start" in err
    assert "Traceback" not in err and "nan" not in err
    start = float(err.split(" between ")[1].split(" s ")[0])
    assert 9.0 < start < 12.0  # the first hand rotation, 10 s into the simulated session
    assert not (tmp_path / "a.png").exists() and cfg.read_text() == "# mine\n"
