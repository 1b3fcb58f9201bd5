"""The console's numbers say what they are, in one unit and time origin per quantity across commands.

`polecal simulate --out LOG.mcap` prints the truth of the quantities `polecal align fine LOG`
estimates, with the same definitions and units (mount angle from the configured mount in °,
gyro bias in rad/s, the time offset τ between the log's GX3 and PHINS clocks in ms at align's
reference epoch); the estimates must then lie within their printed 3σ of the printed truth.
"""

from __future__ import annotations

import re

import numpy as np

from polecal.cli import main


def _number(pattern: str, text: str) -> float:
    match = re.search(pattern, text)
    assert match, (pattern, text)
    return float(match.group(1))


def test_simulate_prints_the_truth_align_fine_estimates_in_its_units(tmp_path, capsys):
    log = tmp_path / "dive.mcap"
    assert main(["simulate", "--scenario", "dive", "--duration", "240", "--seed", "2", "--phins-protocol", "stdbin",
                 "--out", str(log)]) == 0
    truth = capsys.readouterr().out
    assert "deg/h" not in truth and "rad/s" in truth
    assert "absorbs" in truth  # the GX3's internal timer offset is named as such, not as align's τ
    assert main(["align", "fine", str(log), "--json", str(tmp_path / "a.json")]) == 0
    est = capsys.readouterr().out
    mount_true = _number(r"truth: mount ([\d.]+)° from the configured mount", truth)
    mount_est = _number(r"([\d.]+)° from the configured mount", est)
    sigma_mrad = max(float(x) for x in re.search(r"1σ \[([^\]]+)\] mrad about b", est).group(1).split(","))
    assert abs(mount_est - mount_true) < 3 * np.degrees(sigma_mrad * 1e-3) * np.sqrt(3)
    tau_true = _number(r"truth for align fine on this log: time offset τ = (-?[\d.]+) ms", truth)
    tau_est = _number(r"time offset τ = (-?[\d.]+) ms \(1σ", est)
    tau_sigma = _number(r"time offset τ = -?[\d.]+ ms \(1σ ([\d.]+) ms\)", est)
    assert abs(tau_est - tau_true) < 3 * tau_sigma + 0.5  # + the clock discipline's own error (< 1 ms)
    assert "from the log start" in est and "rad/s (1σ" in est
