"""The fused outputs' time base (issue 15): `polecal fuse` on a simulated NMEA-only PHINS (5 Hz)
whose epochs arrive 100 ms after their validity, the calibration being the simulator's answer
key (true mount and gyro bias, time offset = the PHINS latency). Truth: the simulator's
Microstrain velocity at each output's true time (output log time − the UTC epoch − the host's
2 ms base latency, as in tests/polecal/test_fuse_cli.py). Stamped on the PHINS clock, the outputs were
late by the latency: 11 mm/s RMS of v_μ,w, 5-s means up to 9 mm/s in the 4.8 °/s turns."""

from __future__ import annotations

import numpy as np

from fusion.sim import simulate
from fusion.sim.world import World, chunked
from polecal.cli import main
from polecal.sim_log import write_sim_log
from tests.polecal.test_fuse_cli import read_topic, stack, true_time, truth_calib

LATENCY_S = 0.1


def test_outputs_are_stamped_when_measured_not_when_the_phins_delivered(tmp_path):
    sim = simulate("dive", 300.0, 1, phins_rate_hz=5.0, phins_latency_s=LATENCY_S, phins_velocity_noise_mps=1e-4,
                   flex_random_rms_rad=1e-6, flex_vehicle_gain=0.0, turn_s=82.0, leg_s=60.0)
    log = write_sim_log(sim, tmp_path / "nmea.mcap", phins_protocol="nmea", adv=False)
    calib = truth_calib(tmp_path / "align.json", sim.params, time_offset_s=LATENCY_S)
    assert main([str(a) for a in ("fuse", log, "--calib", calib, "--out", tmp_path / "o.mcap")]) == 0
    t, rows = read_topic(tmp_path / "o.mcap", "/fusion/motion")
    tt = true_time(sim, t)
    truth = chunked(World(sim.params).truth, tt)
    err = stack(rows, "v_mu_ned_mps") - truth["v_mu_ned_mps"]
    keep = tt > tt[0] + 60.0
    assert np.sqrt(np.mean(np.sum(err[keep] ** 2, axis=1))) < 1.5e-3
    yaw = np.degrees(np.abs(truth["omega_b_radps"][:, 2]))
    n = 500
    turning = [i for i in range(0, len(err) - n, n) if keep[i] and yaw[i:i + n].mean() > 2.0]
    assert len(turning) >= 4
    assert max(np.linalg.norm(err[i:i + n].mean(axis=0)) for i in turning) < 1.5e-3
