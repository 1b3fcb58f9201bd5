"""``polecal simulate``: writes the .npz, honours its options, fails with one-line errors."""

import numpy as np

from fusion.sim import load_npz
from polecal.cli import main


def test_simulate_writes_a_loadable_file(tmp_path, capsys):
    out = tmp_path / "sim.npz"
    assert main(["simulate", "--scenario", "dive", "--duration", "30", "--seed", "1", "--out", str(out)]) == 0
    assert out.exists()
    res = load_npz(out)
    assert res.params.scenario == "dive" and res.params.duration_s == 30.0 and res.params.seed == 1
    assert len(res.gx3) > 2900 and res.truth["t_s"][-1] == 30.0
    text = capsys.readouterr().out
    assert "dive: 30 s, seed 1" in text and str(out) in text and "gx3 " in text


def test_rates_config_and_scenario_options(tmp_path):
    cfg = tmp_path / "site.toml"
    cfg.write_text("[site]\nlatitude_deg = 41.5\n")
    out = tmp_path / "deck"
    argv = ["simulate", "--scenario", "deck", "--duration", "20", "--seed", "2", "--out", str(out),
            "--config", str(cfg), "--gx3-rate", "50", "--phins-rate", "10"]
    assert main(argv) == 0
    res = load_npz(tmp_path / "deck.npz")  # the suffix is added
    assert res.params.gx3_rate_hz == 50.0 and res.params.phins_rate_hz == 10.0
    assert res.params.latitude_deg == 41.5
    assert np.allclose(np.diff(res.phins.t_s), 0.1)
    assert np.linalg.norm(res.derived["earth_rate_ned_radps"]) > 7e-5


def test_same_seed_writes_the_same_data(tmp_path):
    paths = [tmp_path / f"{i}.npz" for i in range(2)]
    for path in paths:
        argv = ["simulate", "--scenario", "flex", "--duration", "5", "--seed", "9", "--out", str(path)]
        assert main(argv) == 0
    a, b = (load_npz(p) for p in paths)
    np.testing.assert_array_equal(a.gx3.gyro_radps, b.gx3.gyro_radps)


def test_unwritable_output_and_bad_config_fail_with_one_line(tmp_path, capsys):
    assert main(["simulate", "--duration", "5", "--out", str(tmp_path / "no" / "such" / "dir.npz")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("polecal simulate: error:") and "does not exist" in err and err.count("\n") == 1
    assert main(["simulate", "--duration", "5", "--out", str(tmp_path / "x.npz"),
                 "--config", str(tmp_path / "missing.toml")]) == 1
    assert "config file not found" in capsys.readouterr().err


def test_usage_errors_exit_2(tmp_path, capsys):
    assert main(["simulate", "--scenario", "orbit", "--out", str(tmp_path / "x.npz")]) == 2
    assert main(["simulate", "--duration", "-3", "--out", str(tmp_path / "x.npz")]) == 2
    assert main(["simulate", "--duration", "5"]) == 2  # --out is required
