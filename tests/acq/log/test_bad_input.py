"""Bad input, run as a user runs it: `python -m polecal …` in a folder, one row per mistake.

Each row gives the command line, what the folder holds beforehand, and the phrase the error must
contain. Every row must end with exactly one line on stderr, ``polecal COMMAND: …``, naming the
problem; a non-zero exit status (2 for a usage error, 1 otherwise); no traceback; and the folder
holding exactly what it held before (names, sizes and modification times: nothing half-written,
no temporary file left).

Read-only folders: the tests run as root, for whom permission bits do not stop a write, so a
truly read-only folder is a folder bound read-only onto itself in a private user and mount
namespace (``unshare --user --map-root-user --mount``); a full disk is a 64 kB tmpfs. Those rows are
skipped where unshare cannot mount.

Inputs, made once for the module: a 20 s simulated dive log (GX3, Std Bin PHINS, ADV), the
same without its ADV, a log holding only a config message, a truncated log, random bytes, an
empty file and a binary (non-UTF-8) file.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from functools import cache
from pathlib import Path

import pytest

from acq.log.writer import LogWriter

T0_NS = 1_720_000_000_000_000_000


def polecal(*args: str, cwd: Path, timeout: float = 60) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "POLECAL_DEBUG"}
    return subprocess.run([sys.executable, "-m", "polecal", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("inputs")
    dive = folder / "dive.mcap"
    result = polecal("simulate", "--scenario", "dive", "--duration", "20", "--seed", "3", "--phins-protocol",
                     "stdbin", "--out", str(dive), cwd=folder)
    assert result.returncode == 0, result.stderr
    from mcap.reader import make_reader

    noadv = folder / "noadv.mcap"
    with open(dive, "rb") as f, LogWriter(noadv, fsync=False) as log:
        for _, channel, message in make_reader(f).iter_messages(topics=["/gx3/raw", "/phins/raw"]):
            log.write_raw(channel.topic.split("/")[1], message.data, message.log_time)
    cfgonly = folder / "cfgonly.mcap"
    with LogWriter(cfgonly, fsync=False) as log:
        log.write_config({"note": "no device channel"}, T0_NS)
    data = dive.read_bytes()
    (folder / "trunc.mcap").write_bytes(data[: len(data) // 3])
    (folder / "garbage.mcap").write_bytes(bytes(range(256)) * 20)
    (folder / "empty.mcap").write_bytes(b"")
    (folder / "binary.toml").write_bytes(b"\xff\xfe\x00[microstrain]\x9c\x80")
    (folder / "unknown.toml").write_text("[microstrain]\nbaudrate = 115200\n")
    (folder / "wrongtype.toml").write_text('[phins]\nrate_hz = "fast"\n')
    (folder / "lever.toml").write_text("[microstrain]\nlever_arm_m = [1958, 408, 731]\n")
    (folder / "notjson.json").write_text("{ not json")
    (folder / "nokey.json").write_text(json.dumps({"q_b_to_mu": [1, 0, 0, 0]}))
    return {p.stem: p for p in folder.iterdir()}


@cache
def can_mount() -> bool:
    """Whether this machine lets a user namespace mount a tmpfs (unshare(1) present and allowed)."""
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
                            "d=$(mktemp -d) && mount --bind $d $d && mount -o remount,bind,ro $d && "
                            "mount -t tmpfs -o size=16k polecal-probe $d; s=$?; rmdir $d; exit $s"],
                           capture_output=True, timeout=30)
    return probe.returncode == 0


def polecal_with_mounts(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """Run polecal with ``ro/`` bound read-only onto itself and ``small/`` a 64 kB tmpfs, in private
    namespaces."""
    env = {k: v for k, v in os.environ.items() if k != "POLECAL_DEBUG"}
    shell = ("mount --bind ro ro && mount -o remount,bind,ro ro && "
             "mount -t tmpfs -o size=64k polecal-small small && "
             + shlex.join(["exec", sys.executable, "-m", "polecal", *args]))
    return subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c", shell], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def snapshot(folder: Path) -> dict[str, tuple]:
    return {str(p.relative_to(folder)): (p.is_dir(), p.stat().st_size if p.is_file() else 0, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*"))}


# (id, command line: {name} is an input file, relative paths are in the test's folder, the phrase)
# The folder holds: adir/ (a folder), afile (a file), ro/ (read-only, holding polecal.toml) and
# small/ (a 64 kB file system), the last two read-only or small only inside the namespace.
CASES = [
    # a binary (non-UTF-8) config file, for every command that reads one
    ("config-binary-align-coarse", "align coarse {dive} --config {binary}", "not a text config file"),
    ("config-binary-align-fine", "align fine {dive} --config {binary} --json out.json", "not a text config file"),
    ("config-binary-axis-check", "axis-check {dive} --reference phins --config {binary}", "not a text config file"),
    ("config-binary-allan", "allan {dive} --config {binary} --write-config", "not a text config file"),
    ("config-binary-fuse", "fuse {dive} --config {binary} --out F.mcap", "not a text config file"),
    ("config-binary-simulate", "simulate --config {binary} --duration 1 --out s.npz", "not a text config file"),
    ("config-binary-mock", "mock --config {binary} --duration 1", "not a text config file"),
    ("config-binary-log", "log --config {binary} --gx3 /dev/null --phins /dev/null --out l.mcap",
     "not a text config file"),
    ("config-binary-deck", "deck --config {binary} --mock --out d.mcap", "not a text config file"),
    ("config-unknown-key", "align coarse {dive} --config {unknown}", "unknown key microstrain.baudrate"),
    ("config-wrong-type", "fuse {dive} --config {wrongtype} --out F.mcap", "phins.rate_hz must be a number"),
    ("config-millimetres", "align coarse {dive} --config {lever}", "metres, not millimetres"),
    ("config-missing", "align coarse {dive} --config nothere.toml", "config file not found"),
    ("config-folder", "align coarse {dive} --config adir", "is a directory"),
    # --json / --plot into a folder, a missing folder, a read-only folder, a bad name
    ("axis-check-json-folder", "axis-check {dive} --json adir", "--json adir: is a folder"),
    ("axis-check-plot-folder", "axis-check {dive} --plot adir", "--plot adir: is a folder"),
    ("axis-check-json-missing", "axis-check {dive} --json nodir/a.json", "folder nodir does not exist"),
    ("axis-check-plot-missing", "axis-check {dive} --plot nodir/a.png", "folder nodir does not exist"),
    ("axis-check-json-ro", "axis-check {dive} --json ro/a.json", "Read-only file system"),
    ("axis-check-plot-ro", "axis-check {dive} --json a.json --plot ro/a.png", "Read-only file system"),
    ("axis-check-plot-format", "axis-check {dive} --plot a.txt", "must end in an image format"),
    ("axis-check-same-file", "axis-check {dive} --json a.png --plot a.png", "the same file as --json"),
    ("align-coarse-json-folder", "align coarse {dive} --json adir", "--json adir: is a folder"),
    ("align-coarse-json-missing", "align coarse {dive} --json nodir/c.json", "folder nodir does not exist"),
    ("align-coarse-json-ro", "align coarse {dive} --json ro/c.json", "Read-only file system"),
    ("align-coarse-json-is-log", "align coarse {dive} --json {dive}", "is the input"),
    ("align-fine-json-folder", "align fine {dive} --json adir", "--json adir: is a folder"),
    ("align-fine-plot-folder", "align fine {dive} --json f.json --plot adir", "--plot adir: is a folder"),
    ("align-fine-json-missing", "align fine {dive} --json nodir/f.json", "folder nodir does not exist"),
    ("align-fine-plot-missing", "align fine {dive} --json f.json --plot nodir/f.png", "folder nodir does not exist"),
    ("align-fine-json-ro", "align fine {dive} --json ro/f.json", "Read-only file system"),
    ("align-fine-plot-ro", "align fine {dive} --json f.json --plot ro/f.png", "Read-only file system"),
    ("align-fine-config-ro", "align fine {dive} --json f.json --config ro/polecal.toml --write-config",
     "--config ro/polecal.toml: cannot write in folder ro (Read-only file system)"),
    ("allan-config-ro", "allan {dive} --config ro/polecal.toml --write-config",
     "--config ro/polecal.toml: cannot write in folder ro (Read-only file system)"),
    ("align-fine-write-config-alone", "align fine {dive} --json f.json --write-config",
     "--write-config needs --config"),
    ("allan-plot-folder", "allan {dive} --plot adir", "--plot adir: is a folder"),
    ("allan-json-folder", "allan {dive} --json adir", "--json adir: is a folder"),
    ("allan-plot-missing", "allan {dive} --plot nodir/a.png", "folder nodir does not exist"),
    ("allan-json-ro", "allan {dive} --json ro/a.json", "Read-only file system"),
    ("allan-plot-ro", "allan {dive} --json a.json --plot ro/a.png", "Read-only file system"),
    ("allan-plot-no-suffix", "allan {dive} --plot allanplot", "must end in an image format"),
    # recover
    ("recover-ro", "recover {trunc} -o ro/r.mcap", "Read-only file system"),
    ("recover-folder", "recover {trunc} -o adir", "-o adir: is a folder"),
    ("recover-missing-folder", "recover {trunc} -o nodir/r.mcap", "folder nodir does not exist"),
    ("recover-garbage", "recover {garbage} -o r.mcap", "not an MCAP file"),
    # --link-dir
    ("mock-link-dir-file", "mock --duration 1 --link-dir afile", "--link-dir afile: is a file, not a folder"),
    ("mock-link-dir-ro", "mock --duration 1 --link-dir ro", "--link-dir ro: cannot write in this folder"),
    ("mock-link-dir-in-ro", "mock --duration 1 --link-dir ro/links", "--link-dir ro/links: cannot create the folder"),
    ("replay-link-dir-file", "replay {dive} --link-dir afile", "--link-dir afile: is a file, not a folder"),
    ("replay-link-dir-ro", "replay {dive} --link-dir ro/links", "--link-dir ro/links: cannot create the folder"),
    ("replay-no-raw", "replay {cfgonly}", "no recorded bytes to replay"),
    ("replay-start-delay-nan", "replay {dive} --start-delay nan", "must be a finite number ≥ 0"),
    ("replay-no-such-device", "replay {dive} --devices dvl", "has no topic /dvl/raw"),
    # udev
    ("udev-check-binary", "udev check {binary}", "not a udev rules file"),
    ("udev-template-binary", "udev install --gx3-serial G1 --phins-serial P2 --template {binary} --dry-run",
     "not a udev rules file"),
    ("udev-same-serial", "udev install --gx3-serial A1 --phins-serial A1 --dry-run", "are both 'A1'"),
    ("udev-check-missing", "udev check nothere.rules", "cannot read rules file"),
    # fuse: outputs checked before the work, a window outside the log, a full disk mid-way
    ("fuse-out-folder", "fuse {dive} --out adir", "--out adir: is a folder"),
    ("fuse-out-is-log", "fuse {dive} --out {dive}", "is the input"),
    ("fuse-current-csv-ro", "fuse {dive} --out F.mcap --current-csv ro/c.csv", "Read-only file system"),
    ("fuse-netcdf-ro", "fuse {dive} --out F.mcap --netcdf ro/c.nc", "Read-only file system"),
    ("fuse-netcdf-missing", "fuse {dive} --out F.mcap --netcdf nodir/c.nc", "folder nodir does not exist"),
    ("fuse-netcdf-folder", "fuse {dive} --out F.mcap --netcdf adir", "must end in .nc"),
    ("fuse-netcdf-suffix", "fuse {dive} --out F.mcap --netcdf c.txt", "must end in .nc"),
    ("fuse-csv-same-as-out", "fuse {dive} --out F.mcap --csv F.mcap", "the same file as --out"),
    ("fuse-window-after-end", "fuse {dive} --out F.mcap --window 100:200", "starts after the end"),
    ("fuse-window-nothing-fused", "fuse {dive} --out F.mcap --csv m.csv --window 19.99:30", "nothing fused"),
    ("fuse-keeps-the-old-output", "fuse {dive} --out afile --window 19.99:30", "nothing fused"),
    ("align-coarse-keeps-the-old-json", "align coarse {dive} --json afile --window 25:", "starts after the end"),
    ("fuse-netcdf-without-adv", "fuse {noadv} --out F.mcap --netcdf c.nc", "no /adv/raw channel"),
    # the tmpfs fills on a timed flush or at the close, whichever comes first on a loaded machine
    ("fuse-disk-full", "fuse {dive} --out small/F.mcap",
     re.compile(r"cannot write log file small/F\.mcap while (flushing|closing): No space left on device")),
    ("fuse-calib-binary", "fuse {dive} --out F.mcap --calib {binary}", "not a text (JSON) file"),
    ("fuse-calib-not-json", "fuse {dive} --out F.mcap --calib {notjson}", "is not valid JSON"),
    ("fuse-calib-missing-key", "fuse {dive} --out F.mcap --calib {nokey}", "'gyro_bias_radps' is missing"),
    ("fuse-calib-folder", "fuse {dive} --out F.mcap --calib adir", "Is a directory"),
    # simulate
    ("simulate-out-folder", "simulate --duration 1 --out adir", "--out adir: is a folder"),
    ("simulate-out-existing-log", "simulate --duration 1 --out {dive}", "a log is never overwritten"),
    ("simulate-out-ro", "simulate --duration 1 --out ro/s.npz", "Read-only file system"),
    # --window: usage errors (exit 2) and windows outside the log
    ("window-nan", "axis-check {dive} --window nan:5", "window must be T0:T1"),
    ("window-negative", "allan {dive} --window=-5:3", "must be a finite number of seconds ≥ 0"),
    ("window-reversed", "align coarse {dive} --window 5:2", "T1 > T0"),
    ("window-no-colon", "align coarse {dive} --window 10", "a colon between them"),
    ("campaign-workers-negative", "fuse {dive} {dive} --out-dir d --workers -1", "--workers: must be ≥ 1"),
    ("decode-unknown-device", "decode {dive} --device foo", "no raw channel /foo/raw (it has: /"),
    ("window-after-end-axis-check", "axis-check {dive} --window 100:200", "starts after the end"),
    ("window-after-end-align-coarse", "align coarse {dive} --window 100:", "starts after the end"),
    ("window-after-end-align-fine", "align fine {dive} --json f.json --window 30:60", "starts after the end"),
    ("window-after-end-allan", "allan {dive} --window 25:30", "starts after the end"),
    # logs that are not logs
    ("log-missing", "axis-check nothere.mcap", "does not exist"),
    ("log-folder", "fuse adir --out F.mcap", "is a directory"),
    ("log-empty", "align coarse {empty}", "not an MCAP file"),
    ("log-garbage", "fuse {garbage} --out F.mcap", "not an MCAP file"),
    ("log-truncated", "allan {trunc}", "truncated"),
    ("log-truncated-replay", "replay {trunc}", "truncated"),
    ("log-no-devices", "axis-check {cfgonly}", "neither /gx3/raw nor /phins/raw"),
    ("log-no-phins", "fuse {cfgonly} --out F.mcap", "fusion needs the GX3 and the PHINS"),
]
USAGE = {"window-nan", "window-negative", "window-reversed", "window-no-colon", "campaign-workers-negative",
         "replay-start-delay-nan"}


TABLE_TEST = "test_bad_input_gives_one_line_and_writes_nothing"


def run_case(inputs: dict[str, Path], folder: Path, argv: str):
    """Set up ``folder``, run one row there; (result, listing before, listing after), or None when
    the row needs mounts this machine cannot make."""
    (folder / "adir").mkdir()
    (folder / "afile").write_text("a file, not a folder\n")
    (folder / "ro").mkdir()
    (folder / "ro" / "polecal.toml").write_text("# the user's settings\n[site]\nlatitude_deg = 47.9\n")
    (folder / "small").mkdir()
    args = [a.format(**{k: str(v) for k, v in inputs.items()}) for a in shlex.split(argv)]
    before = snapshot(folder)
    if "ro/" in argv or argv.endswith(" ro") or "small/" in argv:
        if not can_mount():
            return None
        result = polecal_with_mounts(args, folder)
    else:
        result = polecal(*args, cwd=folder)
    return result, before, snapshot(folder)


@pytest.fixture(scope="module")
def outcomes(inputs, tmp_path_factory, request) -> dict:
    """Every selected row run once, side by side (the rows are independent processes in their own folders)."""
    wanted = {item.callspec.id for item in request.session.items
              if getattr(item, "originalname", None) == TABLE_TEST and hasattr(item, "callspec")}
    cases = [c for c in CASES if c[0] in wanted]
    with ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2)) as pool:
        results = pool.map(lambda c: run_case(inputs, tmp_path_factory.mktemp(c[0]), c[1]), cases)
        return {c[0]: r for c, r in zip(cases, results, strict=True)}


@pytest.mark.parametrize(("argv", "phrase"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_gives_one_line_and_writes_nothing(outcomes, request, argv, phrase):
    case = request.node.callspec.id
    if outcomes[case] is None:
        pytest.skip("cannot mount a tmpfs or a read-only bind in a user namespace here")
    result, before, after = outcomes[case]
    err = result.stderr
    assert "Traceback" not in err and "Traceback" not in result.stdout, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err}"
    assert lines[0].startswith("polecal "), lines[0]
    assert (phrase.search(lines[0]) if isinstance(phrase, re.Pattern) else phrase in lines[0]), lines[0]
    assert result.returncode == (2 if case in USAGE else 1), (result.returncode, err)
    assert after == before, "the folder changed"


def test_every_table_row_has_its_own_id():
    ids = [c[0] for c in CASES]
    assert len(ids) == len(set(ids))


def test_replay_leaves_no_temporary_folder(inputs, tmp_path):
    """`polecal replay` without --link-dir makes its device links in a temporary folder, and removes it."""
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    result = subprocess.run([sys.executable, "-m", "polecal", "replay", str(inputs["dive"]), "--speed", "50",
                             "--start-delay", "0"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "gx3: " in result.stdout and "replaying" in result.stdout
    assert list(tmp_path.iterdir()) == []
