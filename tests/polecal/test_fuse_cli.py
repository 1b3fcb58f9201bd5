"""`polecal fuse` on simulated dives written byte for byte (raw channels only), read back with the
mcap library and checked against the simulator's truth and against the in-memory fusion.

Truth: the simulator's motion delta and current at each output time. The output times are
disciplined host times (true time + the 2 ms base latency of the simulated host, DESIGN.md §4),
so the truth is evaluated at ``t − epoch − 2 ms``. The calibration given is the simulator's
answer key (true mount and gyro bias; time offset 0: both clocks are disciplined to the host).
"""

import contextlib
import io
import json
import os
import re
import signal
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from acq.errors import LogFileError
from acq.log.arrays import load_log_arrays
from acq.log.reader import iter_raw, open_log
from acq.log.writer import LogWriter
from calib.config import load_config
from fusion.filters import RECORD_KEYS, StrapdownOptions, run_offline
from fusion.model.deltas import truth_delta_v
from fusion.model.inputs import Geometry, align_inputs
from fusion.model.noise import ImuNoise
from fusion.offline.fuse_log import Alignment, fuse_log
from fusion.offline.fused_log import CurrentStream, FusedLogWriter, json_rows
from fusion.product.current import current_ned
from fusion.sim import simulate
from fusion.sim.world import World, chunked
from polecal.cli import main
from polecal.sim_log import write_sim_log

BURN_IN_S = 60.0


def truth_calib(path, params, **extra):
    """The simulator's answer key as an alignment JSON at ``path`` (``extra`` keys replace or add)."""
    doc = {"q_b_to_mu": list(params.q_b_to_mu_true), "gyro_bias_radps": list(params.gyro_bias_radps),
           "time_offset_s": 0.0, "clock_skew_ppm": 0.0, **extra}
    path.write_text(json.dumps(doc))
    return path


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuse")
    sim = simulate("dive", 120.0, 3)
    log = write_sim_log(sim, tmp / "dive.mcap", phins_protocol="stdbin")
    p = sim.params
    calib = truth_calib(tmp / "align.json", p)
    out = tmp / "fused.mcap"
    with contextlib.redirect_stderr(io.StringIO()) as err:
        code = main([str(a) for a in ("fuse", log, "--calib", calib, "--out", out, "--csv", tmp / "motion.csv",
                                      "--current-csv", tmp / "current.csv", "--netcdf", tmp / "current.nc")])
    (tmp / "fuse.stderr").write_text(err.getvalue())
    assert code == 0
    return sim, log, calib, out, tmp


def read_topic(path, topic):
    """(log_time ns (N,), decoded dicts) of a JSON topic, with the mcap library."""
    times, rows = [], []
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=[topic]):
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            times.append(message.log_time)
            rows.append(json.loads(message.data))
    return np.array(times, dtype=np.int64), rows


def stack(rows, key):
    return np.array([r[key] for r in rows], dtype=float)


def true_time(sim, t_ns):
    return t_ns * 1e-9 - float(sim.phins.utc_s[0] - sim.phins.t_s[0]) - sim.params.host_base_latency_s


@pytest.fixture(scope="module")
def in_memory(dive):
    """The same log through load_log_arrays → align_inputs → run_offline (exact RTS) → current_ned."""
    sim, log, _, _, _ = dive
    p = sim.params
    arrays = load_log_arrays(log)
    config = load_config()
    alignment = Alignment(np.array(p.q_b_to_mu_true), np.array(p.gyro_bias_radps), 0.0, 0.0, None, "truth")
    geometry = Geometry.from_config(config, q_b_to_mu=alignment.q_b_to_mu, gyro_bias_radps=alignment.gyro_bias_radps)
    inputs = align_inputs(arrays.gx3, arrays.phins, time_map=alignment.time_map(arrays.phins.t_s[0]))
    # as fuse (fusion.filters.strapdown)
    result = run_offline(inputs, "full", geometry, ImuNoise.from_config(config),
                         strapdown=StrapdownOptions(phins_rate_hz=p.phins_rate_hz))
    current = current_ned(result, inputs.q_b_to_w, arrays.adv, geometry.q_b_to_adv)
    return arrays, alignment, geometry, inputs, result, current


def test_motion_channel_has_the_contract_keys_one_message_per_gx3_sample(dive, in_memory):
    _, _, _, out, _ = dive
    t, rows = read_topic(out, "/fusion/motion")
    assert len(rows) == len(in_memory[3])  # every aligned GX3 sample
    assert np.all(np.diff(t) > 0)
    for key in RECORD_KEYS:
        assert stack(rows, key).shape == (len(rows), 3)
    assert np.isfinite(stack(rows, "nis")).all()
    _, config = read_topic(out, "/polecal/config")
    assert config[0]["fusion"]["model"] == "full" and config[0]["alignment"]["source"].endswith("align.json")
    kinds = {e["kind"] for e in read_topic(out, "/fusion/events")[1]}
    assert "start" in kinds


def test_motion_delta_against_the_simulator_truth(dive):
    sim, _, _, out, _ = dive
    t, rows = read_topic(out, "/fusion/motion")
    truth = chunked(World(sim.params).truth, true_time(sim, t))
    dv_true = truth_delta_v(truth["q_b_to_w"], truth["vel_ned_mps"], truth["v_mu_ned_mps"], truth["omega_b_radps"],
                            np.array(sim.params.lever_arm_m))
    keep = t * 1e-9 > t[0] * 1e-9 + BURN_IN_S
    err = (stack(rows, "dv_b_mps") - dv_true)[keep]
    rms = np.sqrt(np.mean(np.sum(err**2, axis=1)))
    truth_rms = np.sqrt(np.mean(np.sum(dv_true[keep] ** 2, axis=1)))
    assert rms < 2e-3 and rms < 0.15 * truth_rms  # the fusion resolves the pole motion
    z = err / stack(rows, "sigma_dv_b_mps")[keep]
    assert np.all(np.sqrt(np.mean(z**2, axis=0)) < 1.5)  # its 1σ is not optimistic


def test_streamed_equals_in_memory(dive, in_memory):
    _, _, _, out, _ = dive
    _, _, _, inputs, result, current = in_memory
    t, rows = read_topic(out, "/fusion/motion")
    np.testing.assert_allclose(t * 1e-9, result.t_s, atol=1e-6, rtol=0)
    np.testing.assert_allclose(stack(rows, "dv_b_mps"), result.dv_b_mps, atol=1e-7, rtol=0)
    np.testing.assert_allclose(stack(rows, "v_adv_ned_mps"), result.v_adv_ned_mps, atol=1e-7, rtol=0)
    tc, crow = read_topic(out, "/fusion/current")
    np.testing.assert_allclose(stack(crow, "current_ned_mps"), current.current_ned_mps, atol=1e-7, rtol=0)
    _, bins = read_topic(out, "/fusion/current_1min")
    np.testing.assert_array_equal(stack(bins, "count"), current.avg_1min.count)
    # rtol 1e-7: the head velocity's σ comes from the strapdown blend, fixed-lag in fuse, exact here
    np.testing.assert_allclose(stack(bins, "sigma_current_ned_mps"), current.avg_1min.sigma_mps, rtol=1e-7)


def test_short_windows_leave_no_seams(dive, in_memory, tmp_path):
    """Windows of 20 s (seams every 20 s, each disciplined on its own): the result is the
    in-memory one to well below its noise, at the seams as elsewhere."""
    sim, log, _, _, _ = dive
    _, alignment, _, _, result, current = in_memory
    out = tmp_path / "short.mcap"
    summary = fuse_log(log, out, config=load_config(), alignment=alignment, window_s=20.0)
    assert summary.windows >= 3 and summary.skipped_windows == 0
    t, rows = read_topic(out, "/fusion/motion")
    assert len(t) == len(result)
    diff = np.abs(stack(rows, "dv_b_mps") - result.dv_b_mps).max(axis=1)
    assert diff.max() < 1e-6  # vs σ(Δv) ≈ 1 mm/s
    _, crow = read_topic(out, "/fusion/current")
    np.testing.assert_allclose(stack(crow, "current_ned_mps"), current.current_ned_mps, atol=1e-6, rtol=0)


def test_current_stream_does_not_depend_on_how_results_are_cut(in_memory):
    _, _, geometry, inputs, result, current = in_memory
    stream = CurrentStream(geometry.q_b_to_adv)
    arrays = in_memory[0]
    stream.add_adv(arrays.adv)
    batches = []
    for start in range(0, len(result), 3001):
        stop = min(start + 3001, len(result))
        stream.add_attitude(inputs.t_s[start:stop], inputs.q_b_to_w[start:stop])
        batches.append(stream.push(result.slice(start, stop)))
    batches.append(stream.flush())
    parts = [b.current for b in batches if b is not None and b.current is not None]
    assert len(parts) >= 2
    np.testing.assert_array_equal(np.concatenate([p.t_s for p in parts]), current.t_s)
    np.testing.assert_allclose(np.concatenate([p.current_ned_mps for p in parts]), current.current_ned_mps,
                               atol=1e-12, rtol=0)
    for name in ("avg_1s", "avg_1min"):
        counts = np.concatenate([getattr(p, name).count for p in parts])
        np.testing.assert_array_equal(counts, getattr(current, name).count)  # no bin cut in two


def test_current_against_the_simulator_current(dive):
    sim, _, _, out, _ = dive
    t, rows = read_topic(out, "/fusion/current")
    world = World(sim.params)
    tt = true_time(sim, t)
    keep = tt > BURN_IN_S
    z = (stack(rows, "current_ned_mps") - world.current(tt))[keep] / stack(rows, "sigma_current_ned_mps")[keep]
    assert np.all(np.abs(np.sqrt(np.mean(z**2, axis=0)) - 1.0) < 0.2)
    tb, bins = read_topic(out, "/fusion/current_1s")
    width = stack(bins, "width_s")
    start = stack(bins, "start_s")
    # logged at the later of the bin start (a whole second) and its first sample: never before its data
    assert np.all(width == 1.0) and np.all(start == np.round(start))
    assert np.all((tb * 1e-9 >= start - 1e-6) & (tb * 1e-9 < start + 1.0))
    centre = true_time(sim, np.round((start + 0.5) * 1e9))
    inner = (centre > BURN_IN_S) & (stack(bins, "count") == 16)
    zb = (stack(bins, "current_ned_mps") - world.current(centre))[inner] / stack(bins, "sigma_current_ned_mps")[inner]
    assert np.sqrt(np.mean(zb**2)) < 1.5  # the truth's own turbulence within a second is small


def test_csv_outputs_parse(dive):
    _, _, _, out, tmp = dive
    table = np.genfromtxt(tmp / "motion.csv", delimiter=",", names=True)
    t, rows = read_topic(out, "/fusion/motion")
    assert len(table) == len(rows)
    assert {"t_s", "dv_b_x_mps", "v_adv_ned_d_mps", "gyro_bias_z_radps", "accel_bias_y_mps2"} <= set(table.dtype.names)
    np.testing.assert_allclose(table["dv_b_y_mps"], stack(rows, "dv_b_mps")[:, 1], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(table["t_s"], t * 1e-9, atol=2e-6, rtol=0)
    current = np.genfromtxt(tmp / "current.csv", delimiter=",", comments="#", skip_header=3)
    _, crow = read_topic(out, "/fusion/current")
    valid = np.isfinite(current[:, 2])
    assert valid.sum() == len(crow)
    np.testing.assert_allclose(current[valid, 3], stack(crow, "current_ned_mps")[:, 0], atol=1e-5)  # north


def test_netcdf_product(dive):
    xr = pytest.importorskip("xarray")
    _, _, _, out, tmp = dive
    with xr.open_dataset(tmp / "current.nc") as ds:  # one file: the samples and the averages
        assert int(ds["count_1min"].sum()) > 0
        assert ds.encoding["unlimited_dims"] == {"time"}
        with open(tmp / "current.csv") as f:
            rows = sum(1 for line in f if line[0].isdigit())
        assert ds.sizes["time"] == rows > 0  # every sample of the CSV, appended window by window
        assert set(ds["qc_flag"].values.tolist()) <= {0, 1, 2, 4, 8, 16, 3, 5, 6, 9, 10, 12, 17, 18, 24}
    assert [p.name for p in tmp.iterdir() if p.suffix == ".nc"] == ["current.nc"]
    assert not [p for p in tmp.iterdir() if p.name.startswith(".")]  # no temporary file left


def interrupt_on_second_block(monkeypatch) -> None:
    """Ctrl-C while the fusion's second block of 4096 samples is being written."""
    monkeypatch.setattr("fusion.filters.BLOCK", 4096)  # results come in blocks of 4096 samples
    write = FusedLogWriter.write_motion
    calls = []

    def write_then_interrupt(self, result, *attitude):
        calls.append(len(result))
        if len(calls) == 2:
            raise KeyboardInterrupt
        write(self, result, *attitude)

    monkeypatch.setattr(FusedLogWriter, "write_motion", write_then_interrupt)


def test_ctrl_c_leaves_a_valid_partial_log(dive, tmp_path, monkeypatch):
    sim, log, _, _, _ = dive
    interrupt_on_second_block(monkeypatch)
    out = tmp_path / "partial.mcap"
    with pytest.raises(KeyboardInterrupt):
        fuse_log(log, out, config=load_config(), smooth=False)
    info = open_log(out)  # a complete MCAP with its summary
    assert info.topics["/fusion/motion"].message_count == 4096 and "/polecal/config" in info.topics


@pytest.fixture(scope="module")
def long_dive(tmp_path_factory):
    """A 600-s dive: four windows of the reader (180 s each), so a Ctrl-C can come in the middle."""
    tmp = tmp_path_factory.mktemp("long")
    return write_sim_log(simulate("dive", 600.0, 4), tmp / "long.mcap", phins_protocol="stdbin")


def ctrl_c_at_progress(monkeypatch, *calls: int) -> None:
    """A real SIGINT to this process at the given calls of the fuse command's progress line (one
    after each window read, then one per fused block), as a user's Ctrl-C at that point."""
    from polecal.commands import fuse as fuse_command

    update = fuse_command.Progress.__call__
    seen = []

    def update_then_interrupt(self, fraction, summary):
        seen.append(fraction)
        if len(seen) in calls:
            os.kill(os.getpid(), signal.SIGINT)  # the handler runs at once, in this thread
        update(self, fraction, summary)

    monkeypatch.setattr(fuse_command.Progress, "__call__", update_then_interrupt)


def fused_rows(path) -> dict:
    """Rows of the fuse outputs in ``path``'s folder: MCAP topics, motion CSV, current CSV, NetCDF."""
    import xarray as xr

    info = open_log(path)
    folder = path.parent
    with open(folder / "current.csv") as f:
        current_rows = sum(1 for line in f if line[0].isdigit())
    with xr.open_dataset(folder / "current.nc") as ds:
        nc_rows = ds.sizes["time"]
    motion = np.loadtxt(folder / "motion.csv", delimiter=",", skiprows=1, usecols=0, ndmin=1)
    return {"motion": info.topics["/fusion/motion"].message_count, "motion_csv": len(motion),
            "current": info.topics["/fusion/current"].message_count, "current_csv": current_rows,
            "current_nc": nc_rows, "span_s": float(motion[-1] - motion[0])}


def fuse_args(log, folder):
    return [str(a) for a in ("fuse", log, "--out", folder / "fused.mcap", "--csv", folder / "motion.csv",
                             "--current-csv", folder / "current.csv", "--netcdf", folder / "current.nc")]


def test_ctrl_c_ends_the_input_there_and_every_file_holds_the_same_samples(long_dive, tmp_path, monkeypatch,
                                                                           capsys):
    whole = tmp_path / "whole"
    whole.mkdir()
    assert main(fuse_args(long_dive, whole)) == 0
    capsys.readouterr()
    ctrl_c_at_progress(monkeypatch, 2)  # after the second window is read
    cut = tmp_path / "cut"
    cut.mkdir()
    code = main(fuse_args(long_dive, cut))
    err = capsys.readouterr().err
    assert code == 130, err
    assert "interrupted; every file holds the same" in err and "current.nc" in err and "motion.csv" in err
    got, full = fused_rows(cut / "fused.mcap"), fused_rows(whole / "fused.mcap")
    assert got["motion"] == got["motion_csv"] > 0  # the motion, and its CSV, end at the same sample
    assert got["current_csv"] == got["current_nc"] >= got["current"] > 0  # (ADV samples without fusion: NaN)
    assert full["current_csv"] == full["current_nc"] >= full["current"]
    assert 2 * 180.0 - 10.0 < got["span_s"] < 3 * 180.0 + 10.0 < full["span_s"]  # the input ended at a window
    assert not [p for p in cut.iterdir() if p.name.startswith(".")]  # no temporary file left


def test_the_command_puts_the_ctrl_c_handler_back(dive, tmp_path):
    _, log, calib, _, _ = dive
    before = signal.getsignal(signal.SIGINT)
    assert main([str(a) for a in ("fuse", log, "--calib", calib, "--out", tmp_path / "f.mcap")]) == 0
    assert signal.getsignal(signal.SIGINT) is before


def test_a_second_ctrl_c_stops_at_once_and_leaves_the_files_as_they_were(long_dive, tmp_path, monkeypatch,
                                                                         capsys):
    earlier = tmp_path / "fused.mcap"
    earlier.write_bytes(b"an earlier run's file")
    ctrl_c_at_progress(monkeypatch, 1, 2)
    code = main(fuse_args(long_dive, tmp_path))
    err = capsys.readouterr().err
    assert code == 130 and "interrupted again; no file written, existing ones left as they were" in err
    assert earlier.read_bytes() == b"an earlier run's file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fused.mcap"]  # nothing else, no temporary file


def test_sigterm_to_the_process_group_stops_as_ctrl_c_does(long_dive, tmp_path):
    """timeout, systemd and `kill -- -PGID` signal the command and its reader and writer children
    at once: the children leave it to the command, which stops cleanly (they used to die with it:
    'the fused-log writer process ended unexpectedly', exit 1, nothing written)."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "polecal", *fuse_args(long_dive, tmp_path)],
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    time.sleep(3.0)  # (wherever it is then: before anything is fused, in the middle, or done)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    err = proc.communicate(timeout=120)[1]  # (and closes the pipe)
    code = proc.returncode
    assert code in (0, 130) and "unexpectedly" not in err and "Traceback" not in err, (code, err)
    if (tmp_path / "fused.mcap").exists():
        got = fused_rows(tmp_path / "fused.mcap")
        assert got["motion"] == got["motion_csv"] > 0 and got["current_csv"] == got["current_nc"]
    else:
        assert code == 130 and "before anything was fused" in err
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_ctrl_c_before_anything_is_fused_writes_nothing(long_dive, tmp_path, monkeypatch, capsys):
    import fusion.offline.fuse_log as fuse_module

    open_windows = fuse_module.iter_log_windows

    def interrupted_while_opening(*args, **kwargs):
        windows = open_windows(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGINT)
        return windows

    monkeypatch.setattr(fuse_module, "iter_log_windows", interrupted_while_opening)
    code = main(fuse_args(long_dive, tmp_path))
    err = capsys.readouterr().err
    assert code == 130 and "interrupted before anything was fused; no file written" in err
    assert list(tmp_path.iterdir()) == []


def test_the_turbulence_screen_alone_raises_no_unusable_warning(dive):
    """On a dive the vehicle's and the pole's motion dominate the turbulence bands, so most samples
    carry head_motion_dominates (bit 4): a screen of the spectra, nothing against the mean current,
    which is within its accuracy (test_current_against_the_simulator_current) — no warning calls the
    samples unusable for it."""
    *_, tmp = dive
    flags = np.loadtxt(tmp / "current.csv", delimiter=",", comments="#", skiprows=3, usecols=8).astype(int)
    assert np.mean(flags & 4 != 0) > 0.5
    assert "carry a quality flag" not in (tmp / "fuse.stderr").read_text()


def test_a_log_too_short_to_converge_is_fused_with_a_warning(tmp_path, capsys):
    log = write_sim_log(simulate("dive", 2.0, 5), tmp_path / "short.mcap", phins_protocol="stdbin")
    out = tmp_path / "f.mcap"
    code = main([str(a) for a in ("fuse", log, "--out", out, "--current-csv", tmp_path / "c.csv")])
    err = capsys.readouterr().err
    assert code == 0 and out.exists()  # the files are complete, and each sample carries its flag
    assert "2 WARNING(S) below" in err
    assert "WARNING: the filter never converged" in err
    assert "WARNING: all" in err and "carry a quality flag" in err
    flags = np.loadtxt(tmp_path / "c.csv", delimiter=",", comments="#", skiprows=3, usecols=8)
    assert len(flags) > 0 and np.all(flags != 0)


def test_json_rows_hold_the_values_to_nine_significant_digits():
    """Truth: Python's own ``%.9g`` (C's correctly rounded conversion) and json.loads."""
    rng = np.random.default_rng(11)
    vec = rng.normal(size=(500, 3)) * 10.0 ** rng.integers(-15, 15, (500, 3))
    vec[:4] = [[np.nan, np.inf, -np.inf], [0.0, -0.0, 1.0], [1e-300, 5e-324, 1.7e308], [0.1, 2.0 / 3.0, 1e9]]
    nis = rng.normal(size=500)
    rows = json_rows(("v_ned_mps", "nis"), [vec, nis])
    back = [json.loads(r) for r in rows]
    assert back[1] == {"v_ned_mps": [0.0, -0.0, 1.0], "nis": float(f"{nis[1]:.9g}")}
    assert back[0] == {"nis": float(f"{nis[0]:.9g}")}  # a vector that is not all numbers is left out
    assert [list(b) for b in back] == [["nis"]] + [["v_ned_mps", "nis"]] * 499
    got = np.array([b.get("v_ned_mps", [np.nan] * 3) for b in back], dtype=float)
    finite = np.isfinite(vec)
    assert np.isnan(got[~finite]).all()
    expected = np.array([float(f"{v:.9g}") for v in vec[finite]])
    np.testing.assert_array_equal(got[finite], expected)
    assert np.all(np.abs(got[finite] - vec[finite]) <= 5e-9 * np.abs(vec[finite]))
    np.testing.assert_array_equal([b["nis"] for b in back], [float(f"{v:.9g}") for v in nis])


def _messages(path):
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]


def test_the_background_writer_writes_the_same_log(in_memory, tmp_path):
    result, current = in_memory[4], in_memory[5]
    for background in (False, True):
        with FusedLogWriter(tmp_path / f"{background}.mcap", background=background) as writer:
            writer.write_config({"x": 1}, 1.0)
            writer.write_motion(result.slice(0, 3000))
            writer.write_current(current)
            writer.write_motion(result.slice(3000, len(result)))
    fg, bg = _messages(tmp_path / "False.mcap"), _messages(tmp_path / "True.mcap")
    assert fg == bg and len(fg) > len(result) + len(current.t_s)


def test_the_background_writer_writes_the_same_log_when_the_fusing_process_helps(in_memory, tmp_path, monkeypatch):
    """After finishing() (the input has ended), a batch written while the child is behind is formatted
    in the fusing process (fused_log._ProcessSink.write): the log holds the same messages, /tf too."""
    import fusion.offline.fused_log as fused_log

    _, _, geometry, inputs, result, current = in_memory
    formatted_here = []
    encoded = fused_log._encoded
    monkeypatch.setattr(fused_log, "_encoded", lambda ops: formatted_here.append(len(ops)) or encoded(ops))
    cuts = np.linspace(0, len(result), 41).astype(int)
    for background in (False, True):
        with FusedLogWriter(tmp_path / f"{background}.mcap", background=background, geometry=geometry) as writer:
            writer.write_config({"x": 1}, 1.0)
            writer.write_motion(result.slice(0, cuts[1]), inputs.q_b_to_w[:cuts[1]])
            writer.finishing()
            writer.write_current(current)
            for a, b in zip(cuts[1:-1], cuts[2:], strict=True):  # far faster than the child formats them
                writer.write_motion(result.slice(a, b), inputs.q_b_to_w[a:b])
        if not background:
            formatted_here.clear()  # the local writer formats everything itself, through _apply
    fg, bg = _messages(tmp_path / "False.mcap"), _messages(tmp_path / "True.mcap")
    assert formatted_here  # some batches were formatted by the fusing process
    assert fg == bg and {topic for topic, _, _ in fg} >= {"/fusion/motion", "/tf", "/fusion/current"}


def test_the_helper_processes_leave_the_cpu_to_the_command(dive, tmp_path):
    """The writer and reader children run below the command's priority (acq.helper_process): the
    command's process is the run's critical path."""
    from acq.helper_process import READER_NICENESS, WRITER_NICENESS
    from acq.log.windows import iter_log_windows

    own = os.getpriority(os.PRIO_PROCESS, 0)
    with FusedLogWriter(tmp_path / "fused.mcap", background=True) as writer:  # the child has started: it said so
        assert os.getpriority(os.PRIO_PROCESS, writer._sink._process.pid) == min(own + WRITER_NICENESS, 19)
    windows = iter_log_windows(dive[1], background=True)
    reader = windows.process
    deadline = time.monotonic() + 10.0
    while os.getpriority(os.PRIO_PROCESS, reader.pid) == own and time.monotonic() < deadline:
        time.sleep(0.01)
    assert os.getpriority(os.PRIO_PROCESS, reader.pid) == min(own + READER_NICENESS, 19)
    windows.close()


_HELPERS_THEN_WAIT = """
import sys, time
from acq.log.windows import iter_log_windows
from fusion.offline.fused_log import FusedLogWriter
windows = iter_log_windows(sys.argv[1], window_s=1.0, background=True)  # more windows than the pipe holds
writer = FusedLogWriter(sys.argv[2], background=True)  # forked after the reader, as in fuse_log
print(windows.process.pid, writer._sink._process.pid, flush=True)
time.sleep(120)
"""


def test_the_helper_processes_end_when_the_command_is_killed(dive, tmp_path):
    """A command killed outright (kill -9, the OOM killer) leaves no helper behind (acq.helper_process):
    the reader blocked on its full pipe, whose receiving end the writer holds, and the writer waiting
    for a batch both exit — they ignore SIGTERM, so nothing else would end them."""
    import signal
    import subprocess
    import sys

    import psutil

    from acq.helper_process import PARENT_POLL_S
    from tests.processes import wait_ended

    command = subprocess.Popen([sys.executable, "-c", _HELPERS_THEN_WAIT, str(dive[1]), str(tmp_path / "fused.mcap")],
                               stdout=subprocess.PIPE, text=True)
    helpers = [psutil.Process(int(pid)) for pid in command.stdout.readline().split()]
    time.sleep(1.0)  # the reader has filled the pipe
    assert len(helpers) == 2 and all(h.is_running() for h in helpers)
    command.send_signal(signal.SIGKILL)
    command.wait()
    command.stdout.close()
    left = wait_ended(helpers, 20 * PARENT_POLL_S)
    for helper in left:
        helper.kill()
    assert not left, "a helper outlived its command"


_BLAS_LIMITS = """
import json, sys
from threadpoolctl import threadpool_info
from calib.config import load_config
from fusion.offline.fuse_log import BLAS_THREADS, fuse_log
blas = lambda: [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
seen = {"before": blas(), "BLAS_THREADS": BLAS_THREADS}
fuse_log(sys.argv[1], sys.argv[2], config=load_config(), progress=lambda f, s: seen.setdefault("fusing", blas()))
seen["after"] = blas()
print(json.dumps(seen))
"""


def test_every_blas_library_runs_one_thread_while_fusing(dive, tmp_path):
    """fuse_log limits BLAS (fusion.offline.fuse_log.BLAS_THREADS) in numpy's OpenBLAS and scipy's alike — two
    libraries, and idle OpenBLAS threads spin — while it fuses, and lifts the limit after."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _BLAS_LIMITS, str(dive[1]), str(tmp_path / "fused.mcap")],
                         capture_output=True, text=True, check=True)
    seen = json.loads(out.stdout.strip().splitlines()[-1])
    assert len(seen["fusing"]) == len(seen["before"]) >= 1
    assert set(seen["fusing"]) == {seen["BLAS_THREADS"]} and seen["after"] == seen["before"]


def test_the_background_writer_names_a_file_it_cannot_write(tmp_path):
    with pytest.raises(LogFileError, match="missing"):
        FusedLogWriter(tmp_path / "missing" / "fused.mcap", background=True)


def test_the_background_writer_raises_the_error_its_child_met(tmp_path):
    """A batch the child cannot write (here a config JSON cannot hold) ends the child with that error; the
    fusing process, which queues batches without waiting, raises it at its next write or at close, not
    later, and never hangs; what was written before stays a valid log."""
    path = tmp_path / "fused.mcap"
    writer = FusedLogWriter(path, background=True)
    writer.write_config({"run": 1}, 1.0)
    writer.write_config({"not json": {1, 2}}, 2.0)
    with pytest.raises(TypeError, match="set"):
        for _ in range(200):  # the child's error arrives while the queue is fed
            writer.write_config({"run": 2}, 3.0)
            time.sleep(0.01)
        writer.close()
    _, configs = read_topic(path, "/polecal/config")
    assert configs == [{"run": 1}]


def test_the_background_writer_names_a_child_that_died(tmp_path):
    writer = FusedLogWriter(tmp_path / "fused.mcap", background=True)
    writer.write_config({"run": 1}, 1.0)
    os.kill(writer._sink._process.pid, signal.SIGKILL)
    writer._sink._process.join()
    with pytest.raises(LogFileError, match="writer process ended unexpectedly"):
        for _ in range(200):
            writer.write_config({"run": 2}, 2.0)
            time.sleep(0.01)
        writer.close()


def test_seed_model_forward_only_in_a_window(dive, tmp_path, capsys):
    _, log, calib, _, _ = dive
    out = tmp_path / "seed.mcap"
    assert main(["fuse", str(log), "--calib", str(calib), "--model", "seed", "--no-smooth", "--window", "10:50",
                 "--out", str(out)]) == 0
    assert "fused" in capsys.readouterr().err  # the one-line summary (stderr is not a terminal)
    t, rows = read_topic(out, "/fusion/motion")
    from polecal.commands.logwindow import log_start

    start = log_start(load_log_arrays(log, adv=None))  # the first GX3 or PHINS sample: every command's origin
    assert 9.9 < t[0] * 1e-9 - start and t[-1] * 1e-9 - start < 50.1
    _, config = read_topic(out, "/polecal/config")
    assert config[0]["fusion"] == {"model": "seed", "smooth": False, "window_s": 180.0}  # lag_s: none (missing)


def rewritten(log, out, *, keep=lambda topic, t_ns: True, before=None):
    """``log`` copied to ``out`` with the plain mcap Writer: the messages ``keep(topic, log_time_ns)``
    accepts, after what ``before(writer, summary)`` writes."""
    from mcap.writer import Writer

    with open(log, "rb") as src, open(out, "wb") as dst:
        reader, writer = make_reader(src), Writer(dst)
        writer.start()
        summary = reader.get_summary()
        ids = {s.id: writer.register_schema(s.name, s.encoding, s.data) for s in summary.schemas.values()}
        channels = {c.id: writer.register_channel(c.topic, c.message_encoding, ids.get(c.schema_id, 0), c.metadata)
                    for c in summary.channels.values()}
        if before is not None:
            before(writer, summary)
        for _, channel, m in reader.iter_messages(log_time_order=True):
            if keep(channel.topic, m.log_time):
                writer.add_message(channels[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
        writer.finish()
    return out


def test_the_window_counts_from_the_first_sample_as_in_every_command(dive, tmp_path, capsys):
    """A log whose first message (a note) is 30 s before the devices' first reads: --window 0:20
    is the first 20 s of samples, as for align fine, not 20 s from that message."""
    _, log, calib, _, _ = dive

    def note_first(writer, summary):
        note, first = writer.register_channel("/operator/note", "json", 0), summary.statistics.message_start_time
        writer.add_message(note, first - 30_000_000_000, b'{"text": "logger started"}', first - 30_000_000_000)

    early = rewritten(log, tmp_path / "early.mcap", before=note_first)
    out = tmp_path / "w.mcap"
    code = main([str(a) for a in ("fuse", early, "--calib", calib, "--no-smooth", "--window", "0:20", "--out", out)])
    assert code == 0
    capsys.readouterr()
    t, _ = read_topic(out, "/fusion/motion")
    from polecal.commands.logwindow import log_start

    start = log_start(load_log_arrays(early, adv=None))
    assert open_log(early).start_ns * 1e-9 < start - 29.0  # the note, 30 s before
    assert t[0] * 1e-9 - start < 1.0 and 19.9 < t[-1] * 1e-9 - start < 20.1  # the first 20 s of samples


def test_a_gx3_that_stops_early_is_fused_with_a_coverage_warning(dive, tmp_path, capsys):
    _, log, calib, _, tmp = dive
    assert "the fusion covers" not in (tmp / "fuse.stderr").read_text()  # the whole dive: no such warning
    start = open_log(log).start_ns
    cut = rewritten(log, tmp_path / "gx3_stops.mcap",  # the GX3's cable pulled at 40 s
                    keep=lambda topic, t_ns: topic != "/gx3/raw" or t_ns < start + 40_000_000_000)
    code, err = _run(capsys, "fuse", cut, "--calib", calib, "--out", tmp_path / "f.mcap")
    assert code == 0 and re.search(r"WARNING: the fusion covers 39\.\d s of the 1[12]\d\.\d s asked for", err), err


def _run(capsys, *args):
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


def test_errors_name_the_problem(dive, tmp_path, capsys):
    sim, log, calib, _, _ = dive
    out = tmp_path / "o.mcap"
    code, err = _run(capsys, "fuse", tmp_path / "missing.mcap", "--out", out)
    assert code == 1 and "missing.mcap does not exist" in err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"q_b_to_mu": [1, 0, 0, 0], "gyro_bias_radps": [0, 0], "time_offset_s": 0,
                               "clock_skew_ppm": 0}))
    code, err = _run(capsys, "fuse", log, "--calib", bad, "--out", out)
    assert code == 1 and "'gyro_bias_radps' must be 3 numbers" in err and "bad.json" in err
    bad.write_text(json.dumps({"q_b_to_mu": [1, 0, 0, 0], "gyro_bias_radps": [0, 0, 0], "clock_skew_ppm": 0}))
    code, err = _run(capsys, "fuse", log, "--calib", bad, "--out", out)
    assert code == 1 and "'time_offset_s' is missing" in err
    for key, value, limits in (("time_offset_s", 1e9, "[-10, 10]"), ("clock_skew_ppm", 1e6, "[-1000, 1000]")):
        bad.write_text(json.dumps({"q_b_to_mu": [1, 0, 0, 0], "gyro_bias_radps": [0, 0, 0], "time_offset_s": 0,
                                   "clock_skew_ppm": 0, key: value}))
        code, err = _run(capsys, "fuse", log, "--calib", bad, "--out", out)
        assert code == 1 and f"'{key}' = {value:g} is outside {limits}" in err and "bad.json" in err, err
    code, err = _run(capsys, "fuse", log, "--out", tmp_path / "no" / "such" / "dir.mcap")
    assert code == 1 and "does not exist" in err and "dir.mcap" in err
    code, err = _run(capsys, "fuse", log, "--out", log)
    assert code == 1 and "is the input" in err and "itself" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json"]  # no output, no temporary file


def test_an_nmea_only_phins_is_fused_from_derived_rates(tmp_path, capsys):
    sim = simulate("dive", 120.0, 3)
    nmea = write_sim_log(sim, tmp_path / "nmea.mcap", phins_protocol="nmea")
    p = sim.params
    calib = truth_calib(tmp_path / "align.json", p)
    code, err = _run(capsys, "fuse", nmea, "--calib", calib, "--out", tmp_path / "o.mcap")
    assert code == 0 and "derived from its attitude" in err
    t, rows = read_topic(tmp_path / "o.mcap", "/fusion/motion")
    truth = chunked(World(p).truth, true_time(sim, t))
    dv_true = truth_delta_v(truth["q_b_to_w"], truth["vel_ned_mps"], truth["v_mu_ned_mps"], truth["omega_b_radps"],
                            np.array(p.lever_arm_m))
    keep = t * 1e-9 > t[0] * 1e-9 + BURN_IN_S
    err_v = (stack(rows, "dv_b_mps") - dv_true)[keep]
    rms = np.sqrt(np.mean(np.sum(err_v**2, axis=1)))
    assert rms < 3e-3 and rms < 0.25 * np.sqrt(np.mean(np.sum(dv_true[keep] ** 2, axis=1)))
    z = err_v / stack(rows, "sigma_dv_b_mps")[keep]
    assert np.all(np.sqrt(np.mean(z**2, axis=0)) < 2.0)


def test_an_alignment_from_another_log_keeps_mount_bias_offset_not_skew(dive, tmp_path, capsys):
    sim, log, _, _, _ = dive
    p = sim.params
    calib = truth_calib(tmp_path / "other.json", p, clock_skew_ppm=50.0, reference_epoch_s=1.0e9)
    code, err = _run(capsys, "fuse", log, "--calib", calib, "--out", tmp_path / "o.mcap")
    assert code == 0 and "computed on another log" in err
    (_, config), = [(t, r) for t, r in zip(*read_topic(tmp_path / "o.mcap", "/polecal/config"), strict=True)]
    assert config["alignment"]["clock_skew_ppm"] == 0.0 and "reference_epoch_s" not in config["alignment"]


def test_the_vector_settings_come_from_the_config_when_the_log_holds_none(tmp_path, capsys):
    """A log started after the Vector's power-up has no user configuration: the config's
    adv.coord_system and adv.sample_rate_hz decode it (the simulated Vector reports XYZ at 16 Hz)."""
    sim = simulate("dive", 90.0, 2)
    full = write_sim_log(sim, tmp_path / "full.mcap", phins_protocol="stdbin")
    late = tmp_path / "late.mcap"
    first_adv = next(t for t, _ in iter_raw(full, "adv"))
    with LogWriter(late, fsync=False) as writer:
        for device in ("gx3", "phins", "adv"):
            for t, data in iter_raw(full, device):
                if device != "adv" or t > first_adv + 2_000_000_000:  # the power-up records left out
                    writer.write_raw(device, data, t)
    assert load_log_arrays(late).adv is None  # nothing says what the velocities are
    assert len(load_log_arrays(late, adv_settings={"fs_hz": 16.0, "coord_system": "xyz"}).adv) > 1000
    code, err = _run(capsys, "fuse", late, "--out", tmp_path / "o.mcap")
    assert code == 0
    _, rows = read_topic(tmp_path / "o.mcap", "/fusion/current")
    truth = World(sim.params).current(np.array([45.0]))[0]
    assert np.abs(np.median(stack(rows, "current_ned_mps"), axis=0) - truth).max() < 0.05


def test_logs_the_fusion_cannot_use(tmp_path, capsys):
    sim = simulate("dive", 20.0, 1)
    nmea = write_sim_log(sim, tmp_path / "nmea.mcap", phins_protocol="nmea")
    no_phins = tmp_path / "gx3only.mcap"
    with LogWriter(no_phins, fsync=False) as writer:
        for t, data in iter_raw(nmea, "gx3"):
            writer.write_raw("gx3", data, t)
    code, err = _run(capsys, "fuse", no_phins, "--out", tmp_path / "o.mcap")
    assert code == 1 and "no /phins/raw" in err
    no_gx3 = tmp_path / "phinsonly.mcap"
    with LogWriter(no_gx3, fsync=False) as writer:
        for t, data in iter_raw(nmea, "phins"):
            writer.write_raw("phins", data, t)
    code, err = _run(capsys, "fuse", no_gx3, "--out", tmp_path / "o.mcap")
    assert code == 1 and "no /gx3/raw" in err


def test_the_fuse_command_starts_without_scipy_signal(tmp_path):
    """scipy.signal and the scipy.stats it imports (0.7–1 s) load where the fusion first calls them,
    while the log reader decodes its first window (fusion.filters.kalman), not with the command;
    scipy.integrate (0.3 s), which the fusion never calls, not at all."""
    import subprocess
    import sys

    code = ("import sys; import polecal.cli, polecal.commands.fuse, calib.config, fusion.offline.fuse_log, "
            "fusion.offline.fused_log, fusion.filters; "
            "print(sorted(m for m in ('scipy.signal', 'scipy.stats', 'scipy.integrate') if m in sys.modules))")
    run = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    assert run.stdout.strip() == "[]"
