"""Campaigns (`polecal fuse LOG … --out-dir`, `polecal align fine LOG … --json-dir`) on Dask
distributed: each output equals the one-by-one run's (every message's topic, times and payload
bytes, read back with the mcap library; the CSV and JSON files byte for byte), on an embedded
LocalCluster and on a `dask scheduler` + `dask worker` started here on loopback; a log that
cannot be fused is reported with its reason while the others complete.
"""

import contextlib
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader

from fusion.sim import simulate
from polecal.campaign import usable_cpus
from polecal.cli import main
from polecal.sim_log import write_sim_log


def messages(path):
    """Every message of an MCAP file: (topic, schema name, log time, publish time, payload bytes)."""
    with open(path, "rb") as f:
        return [(channel.topic, schema.name if schema else None, m.log_time, m.publish_time, m.data)
                for schema, channel, m in make_reader(f).iter_messages(log_time_order=True)]


def table(path):
    with open(path, newline="") as fh:
        return {row["log"]: row for row in csv.DictReader(fh)}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Two short dives (NMEA and Std Bin PHINS), a truncated log, and one-by-one fusions of the two."""
    tmp = tmp_path_factory.mktemp("campaign")
    a = write_sim_log(simulate("dive", 40.0, 1), tmp / "dive_a.mcap", phins_protocol="nmea")
    b = write_sim_log(simulate("dive", 40.0, 2), tmp / "dive_b.mcap", phins_protocol="stdbin")
    bad = tmp / "cut.mcap"
    bad.write_bytes(b.read_bytes()[: 30_000])  # the writer killed mid-file: no footer
    ref = tmp / "one_by_one"
    ref.mkdir()
    for log in (a, b):
        stem = log.name[:-5]
        code = main(["fuse", str(log), "--out", str(ref / f"{stem}.mcap"), "--csv", str(ref / f"{stem}.csv"),
                     "--current-csv", str(ref / f"{stem}.current.csv")])
        assert code == 0
    return tmp, [a, b], bad, ref


def assert_same_as_one_by_one(ref, out_dir, logs, exports=(".csv", ".current.csv")):
    for log in logs:
        stem = log.name[:-5]
        expected, got = messages(ref / f"{stem}.mcap"), messages(out_dir / f"{stem}.mcap")
        assert len(got) == len(expected) > 4000
        assert got == expected, f"{stem}: the campaign's fused log differs from the one-by-one run's"
        for suffix in exports:
            assert (out_dir / f"{stem}{suffix}").read_bytes() == (ref / f"{stem}{suffix}").read_bytes()


def test_local_cluster_campaign_equals_one_by_one_and_reports_the_bad_log(logs, capsys):
    tmp, good, bad, ref = logs
    out = tmp / "local"
    code = main(["fuse", str(good[0]), str(bad), str(good[1]), "--out-dir", str(out), "--workers", "2",
                 "--csv", "--current-csv"])
    err = capsys.readouterr().err
    assert code == 1  # one log failed, reported at the end
    assert_same_as_one_by_one(ref, out, good)
    rows = table(out / "campaign.csv")
    assert list(rows) == [str(good[0]), str(bad), str(good[1])]  # the order given
    failed = rows[str(bad)]
    assert failed["status"] == "failed" and "truncated" in failed["reason"] and "cut.mcap" in failed["reason"]
    assert not (out / "cut.mcap").exists()
    assert f"FAILED  {bad}" in err and "2 of 3 logs done, 1 failed" in err
    for log in good:
        row = rows[str(log)]
        assert row["status"] == "ok" and row["output"] == str(out / log.name)
        fused = [m for m in messages(out / log.name) if m[0] == "/fusion/motion"]
        assert int(row["samples"]) == len(fused)
        assert 39.0 < float(row["span_s"]) < 40.0
        assert int(row["current_valid"]) > 600  # 16 Hz ADV
        assert 0.0 < abs(float(row["current_e_mps"])) < 1.0 and float(row["wall_s"]) > 0
        assert "start 1" in row["flags"] and row["alignment"] == "config <defaults>"


needs_two_cpus = pytest.mark.skipif(usable_cpus() < 2,
                                    reason="a worker has a core to spare only with 2 CPUs")
BESIDE = "read and written in child processes"
"""What the line of a log fused with its reader and writer beside the worker says."""


@needs_two_cpus
def test_a_worker_with_a_core_to_spare_reads_and_writes_beside_it_and_writes_the_same(logs, tmp_path, capsys):
    _, good, _, ref = logs
    cpus = usable_cpus()
    for workers, beside in ((1, True), (cpus, False)):  # 2 CPUs per task, or 1 (the cores already full)
        out = tmp_path / f"workers_{workers}"
        code = main(["fuse", *map(str, good), "--out-dir", str(out), "--workers", str(workers),
                     "--csv", "--current-csv"])
        err = capsys.readouterr().err
        assert code == 0, err
        assert_same_as_one_by_one(ref, out, good)
        assert err.count(BESIDE) == (2 if beside else 0), err


def test_usage_errors_name_the_options(logs, capsys):
    tmp, good, _, _ = logs
    cases = [
        (["fuse", str(good[0]), str(good[1]), "--out", str(tmp / "x.mcap")], "--out names one output"),
        (["fuse", str(good[0]), str(good[1])], "several logs need --out-dir"),
        (["fuse", str(good[0]), str(good[1]), "--out-dir", str(tmp / "o"), "--csv", "m.csv"],
         "--csv takes no file name in a campaign"),
        (["fuse", str(good[0]), str(tmp / "other" / good[0].name), "--out-dir", str(tmp / "o")],
         "would overwrite that of"),
        (["fuse", str(good[0]), "--out-dir", str(good[0].parent)], "is the input log itself"),
        (["fuse", str(good[0])], "required: --out"),
        (["fuse", str(good[0]), "--out", str(tmp / "x.mcap"), "--workers", "2"], "--workers goes with --out-dir"),
        (["fuse", str(good[0]), "--out", str(tmp / "x.mcap"), "--csv"], "--csv needs a file name"),
        (["align", "fine", str(good[0]), str(good[1]), "--json-dir", str(tmp / "j"), "--write-config"],
         "--write-config takes one log"),
        (["align", "fine", str(good[0])], "required: --json"),
    ]
    for argv, message in cases:
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2 and message in err, (argv, err)


def _dask(*args, cwd, env=None):
    exe = shutil.which("dask", path=os.path.dirname(sys.executable)) or shutil.which("dask")
    cmd = [exe] if exe else [sys.executable, "-m", "dask"]
    return subprocess.Popen([*cmd, *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), **(env or {})})


@pytest.fixture
def loopback_cluster(tmp_path, request):
    """A `dask scheduler` and a `dask worker` (2 processes of 1 thread; or ``request.param``'s
    ``workers`` processes, with ``env`` added to the worker's environment) on 127.0.0.1, free ports."""
    spec = {"workers": 2, "env": {}, **getattr(request, "param", {})}
    workers = spec["workers"]
    scheduler_file = tmp_path / "scheduler.json"
    procs = [_dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                   "--scheduler-file", str(scheduler_file), cwd=tmp_path)]
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.exists() or not scheduler_file.read_text().strip():
            assert procs[0].poll() is None, procs[0].stderr.read().decode()
            assert time.monotonic() < deadline, "the dask scheduler did not start"
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(_dask("worker", "--scheduler-file", str(scheduler_file), "--host", "127.0.0.1",
                           "--nworkers", str(workers), "--nthreads", "1", "--no-dashboard", cwd=tmp_path,
                           env=spec["env"]))
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(workers, timeout=60)
        yield address
        with Client(address, timeout="30s") as client:  # the campaign left the cluster running
            assert len(client.scheduler_info()["workers"]) == workers
    finally:
        for proc in reversed(procs):  # worker first, then the scheduler
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            proc.stderr.close()
    assert all(proc.returncode is not None for proc in procs)


def test_external_scheduler_campaigns_equal_one_by_one(logs, loopback_cluster, tmp_path, capsys):
    _, good, _, ref = logs
    out = tmp_path / "fused"
    code = main(["fuse", *map(str, good), "--out-dir", str(out), "--scheduler", loopback_cluster,
                 "--csv", "--current-csv", "--summary", str(tmp_path / "fuse.csv")])
    err = capsys.readouterr().err
    assert code == 0, err
    assert_same_as_one_by_one(ref, out, good)
    assert err.count("ok      ") == 2 and BESIDE not in err  # `dask worker` starts daemonic workers: no children
    assert {r["status"] for r in table(tmp_path / "fuse.csv").values()} == {"ok"}

    deck = write_sim_log(simulate("deck", 200.0, 1), tmp_path / "deck.mcap")
    # The alignment's large least-squares products are summed by BLAS in an order that depends on
    # its thread count, and Dask's workers run BLAS on one thread: so does the one-by-one run here.
    one_thread = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path),
                  **{k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}}
    subprocess.run([sys.executable, "-m", "polecal", "align", "fine", str(deck), "--json",
                    str(tmp_path / "deck_one.json")], env=one_thread, check=True, capture_output=True)
    code = main(["align", "fine", str(deck), str(good[0]), "--json-dir", str(tmp_path / "cal"),
                 "--scheduler", loopback_cluster])
    err = capsys.readouterr().err
    assert code == 1  # the 40 s dive's motion cannot fix the mount: refused, named, the deck log aligned
    assert (tmp_path / "cal" / "deck.json").read_bytes() == (tmp_path / "deck_one.json").read_bytes()
    rows = table(tmp_path / "cal" / "campaign.csv")
    assert rows[str(deck)]["status"] == "ok" and int(rows[str(deck)]["samples"]) > 1000
    doc = json.loads((tmp_path / "deck_one.json").read_text())
    assert float(rows[str(deck)]["time_offset_ms"]) == pytest.approx(doc["time_offset_s"] * 1e3, rel=1e-8)
    assert rows[str(good[0])]["status"] == "failed" and "refused" in rows[str(good[0])]["reason"]
    refused = tmp_path / "cal" / f"{good[0].name[:-5]}.json"
    assert not refused.exists() and rows[str(good[0])]["output"] == ""  # the table names no file not written
    assert "1 of 2 logs done, 1 failed" in err


@needs_two_cpus
@pytest.mark.parametrize("loopback_cluster", [{"workers": 1, "env": {"DASK_DISTRIBUTED__WORKER__DAEMON": "False"}}],
                         indirect=True)
def test_an_external_worker_that_may_start_processes_reads_and_writes_beside_itself(logs, loopback_cluster,
                                                                                   tmp_path, capsys):
    """README: `DASK_DISTRIBUTED__WORKER__DAEMON=False` lets a `dask worker`'s tasks start the reader and
    writer — here one worker of one thread on a machine of at least 2 CPUs."""
    _, good, _, ref = logs
    out = tmp_path / "fused"
    code = main(["fuse", *map(str, good), "--out-dir", str(out), "--scheduler", loopback_cluster,
                 "--csv", "--current-csv"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert_same_as_one_by_one(ref, out, good)
    assert err.count(BESIDE) == 2, err


def test_a_log_without_its_calibration_fails_named_and_nothing_runs(logs, tmp_path, capsys):
    _, good, _, _ = logs
    (tmp_path / "cal").mkdir()
    code = main(["fuse", *map(str, good), "--calib-dir", str(tmp_path / "cal"), "--out-dir", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 1 and "0 of 2 logs done, 2 failed" in err
    rows = table(tmp_path / "out" / "campaign.csv")
    for log in good:
        assert rows[str(log)]["status"] == "failed" and f"{log.name[:-5]}.json" in rows[str(log)]["reason"]
    assert not (tmp_path / "out" / good[0].name).exists()


def test_progress_on_a_terminal_shows_each_running_log_and_the_whole():
    import io

    from polecal.campaign import CampaignProgress, Outcome

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    out = Terminal()
    progress = CampaignProgress("fuse", ["a/d1.mcap", "a/d2.mcap"], stream=out)
    progress.event((0.0, {"index": 0, "fraction": 0.5}))
    progress.event((0.0, {"index": 1, "fraction": 0.25}))
    assert "37.5 %" in out.getvalue() and "d1 50 %" in out.getvalue() and "d2 25 %" in out.getvalue()
    progress.finished(0, Outcome("a/d1.mcap", output="o/d1.mcap", wall_s=1.0))
    line = out.getvalue().rsplit("\r", 1)[-1]
    assert "1/2 logs" in line and "d2 25 %" in line and "d1 " not in line.split("running:")[-1]
    assert progress.done([Outcome("a/d1.mcap"), Outcome("a/d2.mcap", "failed", "bad")], "t.csv") == 1
    assert "failed: a/d2.mcap: bad" in out.getvalue()


PAGE_FAULTS_OF_ARRAYS = """
import resource, sys
import numpy as np
from polecal.campaign import allocate_as_one_run

def faults():  # 200 arrays of 1 MiB made and dropped, as a window's arrays are
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(200):
        a = np.ones(1 << 17)
        del a
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

print(faults(), allocate_as_one_run(), faults())
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator")
def test_a_dask_worker_environment_gets_the_allocator_of_a_one_log_run():
    """Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536, which freezes glibc's mmap threshold: each
    large array is then mapped and faulted in afresh (a fuse task ran at half speed). The task's
    allocate_as_one_run puts the arrays back on the heap; without the variable it changes nothing."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MALLOC_", "GLIBC_TUNABLES", "DASK_"))}
    env["PYTHONPATH"] = os.pathsep.join(sys.path)

    def run(**variables):
        out = subprocess.run([sys.executable, "-c", PAGE_FAULTS_OF_ARRAYS], check=True, capture_output=True,
                             text=True, env={**env, **variables}).stdout.split()
        return int(out[0]), out[1], int(out[2])

    frozen, changed, after = run(MALLOC_TRIM_THRESHOLD_="65536")  # Dask's default pre-spawn environment
    assert frozen > 200 * 256 // 2  # about a fault per 4 kB page of every array
    assert changed == "True" and after < frozen / 20
    plain, changed, _ = run()
    assert plain < frozen / 20 and changed == "False"
    _, changed, _ = run(MALLOC_TRIM_THRESHOLD_="1048576")  # the user's own value stays theirs
    assert changed == "False"


def test_the_embedded_cluster_leaves_the_trim_threshold_out_of_its_workers():
    from polecal.campaign import _client

    with _client(None, 1) as client:
        assert set(client.run(os.environ.get, "MALLOC_TRIM_THRESHOLD_").values()) == {None}
        assert set(client.run(os.environ.get, "OMP_NUM_THREADS").values()) == {"1"}  # Dask's other defaults stay


@needs_two_cpus
def test_a_worker_killed_while_fusing_leaves_no_helper_and_its_log_is_fused_again_whole(tmp_path):
    """kill -9 of a worker (as the OOM killer does) in the middle of a log that it reads and writes in
    child processes: those end with it (acq.helper_process), the nanny starts a new worker, Dask runs
    the log again, and the campaign ends with the same output as a one-log run and no partial file."""
    import psutil

    from tests.processes import wait_ended

    log = write_sim_log(simulate("dive", 240.0, 4), tmp_path / "dive_k.mcap", phins_protocol="stdbin")
    assert main(["fuse", str(log), "--out", str(tmp_path / "one.mcap")]) == 0
    out = tmp_path / "fused"
    proc = subprocess.Popen([sys.executable, "-m", "polecal", "fuse", str(log), "--out-dir", str(out),
                             "--workers", "1"], stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    command, helpers = psutil.Process(proc.pid), []
    deadline = time.monotonic() + 120
    while not helpers and proc.poll() is None and time.monotonic() < deadline:
        for worker in command.children():
            with contextlib.suppress(psutil.Error):
                if kids := worker.children():  # its reader (or by now only its writer) runs: kill it
                    helpers = kids
                    worker.kill()
                    break
        time.sleep(0.02)
    err = proc.communicate(timeout=180)[1]
    assert helpers, f"no worker was seen with a child process: {err}"
    assert proc.returncode == 0, err
    assert not wait_ended(helpers, 10.0)
    assert messages(out / log.name) == messages(tmp_path / "one.mcap")
    assert sorted(p.name for p in out.iterdir()) == ["campaign.csv", log.name]  # no temporary file of the first try
    assert f"{BESIDE})" in err  # the new worker, too, reads and writes beside itself


def test_ctrl_c_keeps_the_logs_done_writes_the_table_and_shows_no_traceback(logs, tmp_path):
    """A terminal's Ctrl-C reaches the whole foreground process group — the command and the Dask
    workers it started — when the first log is done: that log is kept, as the one-by-one run's; the
    rest stop at their next window and leave no file; the table says which is which; exit 130."""
    _, (a, b), _, ref = logs
    extra = [tmp_path / f"dive_{c}.mcap" for c in "cd"]  # more logs than can finish after the Ctrl-C
    for log in extra:
        log.write_bytes(b.read_bytes())
    out = tmp_path / "fused"
    proc = subprocess.Popen([sys.executable, "-m", "polecal", "fuse", str(a), str(b), *map(str, extra),
                             "--out-dir", str(out), "--csv", "--workers", "1"], stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}, start_new_session=True)
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if line.startswith("ok "):
            os.killpg(proc.pid, signal.SIGINT)
            break
    err = "".join(lines) + proc.stderr.read()
    assert proc.wait(timeout=120) == 130, err
    assert "Traceback" not in err and "interrupted;" in err
    rows = table(out / "campaign.csv")
    assert rows[str(a)]["status"] == "ok"
    assert_same_as_one_by_one(ref, out, [a], exports=(".csv",))
    stopped = [log for log in (b, *extra) if rows[str(log)]["status"] == "interrupted"]
    assert stopped and {rows[str(log)]["status"] for log in (b, *extra)} <= {"ok", "interrupted"}
    for log in stopped:
        assert rows[str(log)]["output"] == "" and not list(out.glob(f"*{log.name[:-5]}*"))
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary file left


def test_a_table_or_calibration_folder_that_cannot_be_used_is_refused_before_any_work(logs, tmp_path, capsys):
    _, good, _, _ = logs
    for extra, message in ((["--summary", str(tmp_path / "nodir" / "t.csv")], "folder"),
                           (["--calib-dir", str(tmp_path / "nocal")], "--calib-dir")):
        out = tmp_path / "out"
        code = main(["fuse", *map(str, good), "--out-dir", str(out), "--workers", "1", *extra])
        err = capsys.readouterr().err
        assert code != 0 and message in err and str(tmp_path) in err, err
        assert not out.exists() or not list(out.iterdir())  # nothing fused, no table
