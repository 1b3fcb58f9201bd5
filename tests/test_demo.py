"""`polecal demo` end to end: emulated devices → logger → alignment → fusion → current (issues 4, 6, 8).

The demo is the README's main job. Here it runs with a short live log; the test then checks
its products against the truth simulator itself: every device's samples reached the log, the
alignment's mount is within 0.2° of the simulated one, and the 1-minute mean current in the
NetCDF export is within the issue's 5 mm/s of the simulator's current field.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from acq.mcap_read import topics
from calib.frames import angle_between
from fusion.sim import simulate
from fusion.sim.world import World
from polecal.cli import main
from polecal.commands.demo import ALIGN_LOG_S

xarray = pytest.importorskip("xarray")

SEED = 2


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demo")
    out = folder / "demo.mcap"
    return folder, out


def test_demo_runs_end_to_end(demo, capsys):
    folder, out = demo
    assert main(["demo", "--duration", "8", "--seed", str(SEED), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for name, topic in (("gx3", "/gx3/imu"), ("phins", "/phins/nav"), ("adv", "/adv/velocity")):
        sent, logged = map(int, re.search(rf"{name}: the emulator sent (\d+) samples until 0.1 s before the stop; "
                                          rf"the log holds (\d+) on {topic}", text).groups())
        assert sent > 0 and logged >= sent, f"{name}: {logged} logged of {sent} sent"
    counts = topics(out)
    assert counts["/gx3/imu"] > 700 and counts["/adv/velocity"] > 100
    assert topics(folder / "demo-live-fused.mcap")["/fusion/motion"] > 500


def test_demo_alignment_matches_the_simulated_mount(demo):
    folder, _ = demo
    result = json.loads((folder / "demo-align.json").read_text())
    sim = simulate("dive", ALIGN_LOG_S, SEED)
    error = np.degrees(angle_between(np.asarray(result["q_b_to_mu"]), sim.params.q_b_to_mu_true))
    assert float(error) < 0.2


def test_demo_current_within_5_mm_per_s_of_the_simulated_field(demo):
    folder, _ = demo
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
