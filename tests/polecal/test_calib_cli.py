"""`polecal axis-check` and `polecal align` on simulated logs written byte for byte (polecal.sim_log).

The logs hold only raw channels, so these run the whole offline path: decode, offline clock
discipline, then the calibration; the simulator's answer key is the truth.
"""

import dataclasses
import json
import os
import shlex
import shutil
import subprocess
import sys

import numpy as np
import pytest

from calib import frames
from fusion.sim import simulate
from polecal.cli import main
from polecal.sim_log import write_sim_log


@pytest.fixture(scope="module")
def deck(tmp_path_factory):
    sim = simulate("deck", 300, 1)
    path = write_sim_log(sim, tmp_path_factory.mktemp("deck") / "deck.mcap")
    return sim, path


def run(capsys, *args):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_axis_check_passes_a_correct_gx3_and_draws_the_figure(deck, capsys, tmp_path):
    _, path = deck
    code, out, _ = run(capsys, "axis-check", path, "--plot", tmp_path / "ax.png", "--json", tmp_path / "ax.json")
    assert code == 0 and "PASS" in out
    assert (tmp_path / "ax.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    verdicts = json.loads((tmp_path / "ax.json").read_text())
    assert verdicts["passed"] is True


def test_axis_check_names_a_negated_y_axis(deck, capsys, tmp_path):
    sim, _ = deck
    gyro = sim.gx3.gyro_radps * np.array([1.0, -1.0, 1.0])  # a driver that negates Y
    bad = dataclasses.replace(sim, gx3=dataclasses.replace(sim.gx3, gyro_radps=gyro))
    path = write_sim_log(bad, tmp_path / "negated.mcap")
    code, out, _ = run(capsys, "axis-check", path)
    assert code == 1 and "FAIL" in out
    assert "Y reads negated" in out


def test_axis_check_of_the_phins_on_the_crane_swings(deck, capsys):
    _, path = deck
    code, out, _ = run(capsys, "axis-check", path, "--sensor", "phins", "--unguided", "--window", "95:175")
    assert code == 0, out


def test_coarse_alignment_recovers_the_true_mount(deck, capsys, tmp_path):
    sim, path = deck
    code, out, _ = run(capsys, "align", "coarse", path, "--window", "90:300", "--json", tmp_path / "c.json")
    assert code == 0 and "angle between them" in out
    result = json.loads((tmp_path / "c.json").read_text())
    assert np.degrees(frames.angle_between(result["q_b_to_mu"], sim.params.q_b_to_mu_true)) < 0.1
    assert result["angle_deg"] == pytest.approx(sim.derived["mount_error_deg"], abs=0.1)


def test_fine_alignment_json_contract_and_accuracy(deck, capsys, tmp_path):
    sim, path = deck
    out_json = tmp_path / "fine.json"
    code, out, err = run(capsys, "align", "fine", path, "--json", out_json, "--plot", tmp_path / "fine.png")
    assert code == 0, err
    result = json.loads(out_json.read_text())
    for key in ("q_b_to_mu", "gyro_bias_radps", "time_offset_s", "clock_skew_ppm", "sigma", "excitation",
                "residual_rms_radps", "samples_used"):
        assert key in result
    for key in ("rotation_mrad", "gyro_bias_radps", "time_offset_s", "clock_skew_ppm"):
        assert key in result["sigma"]
    error_deg = np.degrees(frames.angle_between(result["q_b_to_mu"], sim.params.q_b_to_mu_true))
    sigma_deg = np.degrees(np.linalg.norm(result["sigma"]["rotation_mrad"]) * 1e-3)
    assert error_deg < 0.1 and error_deg < 3 * sigma_deg  # honest 1σ; DESIGN.md §5.2
    bias_error = np.abs(np.subtract(result["gyro_bias_radps"], sim.params.gyro_bias_radps))
    assert np.all(bias_error < 4 * np.asarray(result["sigma"]["gyro_bias_radps"]) + 2e-5)
    assert (tmp_path / "fine.png").stat().st_size > 10_000


def test_fine_alignment_writes_the_config(deck, capsys, tmp_path):
    from calib.config import load_config

    _, path = deck
    cfg = tmp_path / "polecal.toml"
    user_text = "# deck trial, R/V Thalassa\n[site]\nlatitude_deg = 47.9   # Brest\n"
    cfg.write_text(user_text)
    code, out, err = run(capsys, "align", "fine", path, "--config", cfg, "--json", tmp_path / "f.json",
                         "--write-config")
    assert code == 0, err
    text = cfg.read_text()
    assert text.startswith(user_text)  # the user's lines and comments are kept as they were
    for key in ("mount_q_b_to_mu", "gyro_bias_radps", "time_offset_s", "clock_skew_ppm", "produced_by"):
        assert key in text and key in out
    assert "lever_arm_m" not in text and "[phins]" not in text  # only the changed keys are written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.json", "polecal.toml"]  # no temporary file
    result = json.loads((tmp_path / "f.json").read_text())
    written = load_config(cfg)
    assert frames.angle_between(written.microstrain.q_b_to_mu, result["q_b_to_mu"]) < 1e-7
    assert written.calibration.time_offset_s == pytest.approx(result["time_offset_s"])
    assert written.site.latitude_deg == 47.9


@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare(1) to mount a small tmpfs")
def test_a_figure_that_fills_the_disk_leaves_no_json_behind(deck, tmp_path):
    """The JSON fits on a 64 kB file system, the figure does not: neither is left (issue 13)."""
    _, path = deck
    small = tmp_path / "small"
    small.mkdir()
    argv = ["align", "fine", str(path), "--json", "small/fine.json", "--plot", "small/fine.png"]
    shell = ("mount -t tmpfs -o size=64k polecal-small small || exit 99; "
             + shlex.join([sys.executable, "-m", "polecal", *argv]) + "; s=$?; echo left:; ls -A small; exit $s")
    env = {k: v for k, v in os.environ.items() if k != "POLECAL_DEBUG"}
    result = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c", shell], cwd=tmp_path,
                            env=env, capture_output=True, text=True, timeout=240)
    if result.returncode == 99 or "unshare" in result.stderr:
        pytest.skip(f"cannot mount a tmpfs in a user namespace here: {result.stderr.strip()}")
    assert result.returncode == 1, result.stderr
    assert "--plot small/fine.png: cannot write it (No space left on device)" in result.stderr
    assert "partial small/fine.json removed" in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert result.stdout.strip().splitlines()[-1] == "left:"  # `ls -A small` inside the namespace: nothing


def test_yaw_only_motion_is_refused_naming_the_axis(capsys, tmp_path):
    path = write_sim_log(simulate("lawnmower", 300, 2), tmp_path / "lawnmower.mcap")
    code, _, err = run(capsys, "align", "fine", path, "--json", tmp_path / "f.json")
    assert code == 1 and "Traceback" not in err
    assert "unobservable" in err and "yaw" in err.lower()
    assert not (tmp_path / "f.json").exists()


def test_bad_window_and_bad_log_are_clear_errors(deck, capsys, tmp_path):
    _, path = deck
    code, _, err = run(capsys, "align", "fine", path, "--json", tmp_path / "f.json", "--window", "50:10")
    assert code == 2 and "T1 > T0" in err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    code, _, err = run(capsys, "axis-check", junk)
    assert code == 1 and str(junk) in err and "Traceback" not in err
