"""`polecal demo` end to end: emulated devices → logger → alignment → fusion → current (issues 4, 6, 8).

The demo is the README's main job. Here it runs with a short live log; the test then checks
its products against the truth simulator itself: every device's samples reached the log, the
alignment's mount is within 0.2° of the simulated one, and the 1-minute mean current in the
NetCDF export is within the accuracy target, 5 mm/s, of the simulator's current field. Every
file lands in the output folder (demo-out/ by default), none beside it.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from acq.log.reader import topics
from calib.frames import angle_between
from fusion.sim import simulate
from fusion.sim.world import World
from polecal.cli import main
from polecal.commands.demo import ALIGN_LOG_S, sent_verdict

xarray = pytest.importorskip("xarray")

SEED = 2


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("demo")
    return cwd, cwd / "demo-out"


def test_demo_runs_end_to_end_into_its_output_folder(demo, capsys, monkeypatch):
    cwd, folder = demo
    monkeypatch.chdir(cwd)
    assert main(["demo", "--duration", "8", "--seed", str(SEED)]) == 0
    text = capsys.readouterr().out
    for name, topic in (("gx3", "/gx3/imu"), ("phins", "/phins/nav"), ("adv", "/adv/velocity")):
        logged, sent, late, late_sent = map(int, re.search(
            rf"{name}: OK: the log holds (\d+) samples on {topic}: all (\d+) the emulator sent until 0.1 s before "
            rf"the stop, and (\d+) of the (\d+) it sent while the logger was stopping", text).groups())
        assert sent > 0 and late <= late_sent, f"{name}: {logged} logged of {sent} sent"
    assert "accuracy target 5 mm/s: met" in text and text.rstrip().endswith("demo: OK; its files are in demo-out/")
    assert [p.name for p in cwd.iterdir()] == ["demo-out"]
    out = folder / "demo.mcap"
    counts = topics(out)
    assert counts["/gx3/imu"] > 700 and counts["/adv/velocity"] > 100
    assert topics(folder / "demo-live-fused.mcap")["/fusion/motion"] > 500


def test_demo_alignment_matches_the_simulated_mount(demo):
    _, folder = demo
    result = json.loads((folder / "demo-align.json").read_text())
    sim = simulate("dive", ALIGN_LOG_S, SEED)
    error = np.degrees(angle_between(np.asarray(result["q_b_to_mu"]), sim.params.q_b_to_mu_true))
    assert float(error) < 0.2


def test_demo_current_within_5_mm_per_s_of_the_simulated_field(demo):
    _, folder = demo
    sim = simulate("dive", ALIGN_LOG_S, SEED)
    epoch_s = float(sim.phins.utc_s[0] - sim.phins.t_s[0])
    field = World(sim.params).current
    ds = xarray.open_dataset(folder / "demo-current.nc")
    samples = ds  # one NetCDF file holds the samples and the averages
    assert samples["eastward_sea_water_velocity"].attrs["standard_name"] == "eastward_sea_water_velocity"
    start = ds["time_1min_bnds"].values[:, 0].astype("datetime64[ns]").astype(np.int64) * 1e-9 - epoch_s
    errors = []
    for k, t0 in enumerate(start):
        if ds["count_1min"].values[k] < 0.9 * 60 * sim.params.adv_rate_hz:
            continue  # a partial minute at either end
        truth = field(np.linspace(t0, t0 + 60.0, 600, endpoint=False)).mean(axis=0)
        enu = np.array([truth[1], truth[0], -truth[2]])
        errors.append(np.linalg.norm(ds["vel_1min"].values[:, k] - enu))
    assert len(errors) >= 8
    assert max(errors) < 5e-3


def test_the_sent_and_logged_counts_get_a_verdict():
    assert sent_verdict(100, 110, 104, "/gx3/imu").startswith("OK: the log holds 104 samples on /gx3/imu: all 100")
    assert sent_verdict(100, 110, 97, "/gx3/imu").startswith("NOT OK: the log holds 97 samples on /gx3/imu, 3 fewer")
    assert sent_verdict(100, 110, 111, "/gx3/imu").startswith("NOT OK: the log holds 111 samples on /gx3/imu, 1 more")


def test_an_output_folder_that_is_a_file_is_refused_in_one_line(tmp_path, capsys):
    (tmp_path / "taken").write_text("")
    assert main(["demo", "--out-dir", str(tmp_path / "taken")]) == 1
    err = capsys.readouterr().err
    assert "--out-dir" in err and "taken" in err and len(err.splitlines()) == 1
