"""CPU and disk cost of `polecal log` at 100 Hz GX3 + 20 Hz PHINS, against a plain byte logger.

Both run as child processes reading the same emulated devices (pseudo-terminals fed by the truth
simulator) for the same time; their CPU time comes from the kernel's accounting (user + system
time of the child), so other processes on the machine do not count. The baseline reads both
ports with pyserial and appends the bytes to a file: the least any logger can do (it runs last,
so the GX3 is still streaming as polecal configured it). Bytes per hour are scaled from the log
written.

Three figures for polecal: the whole run (start-up — imports, opening and configuring the
devices — included); the cost while logging: the CPU of the full run minus that of a short run
(same start-up), over the difference of their wall times; and the steady state of a long dive:
the same difference between the full run and one twice as long. The first ≈ 12 s of a log read
one frame at a time until the clock is locked and the link has shown it is tight
(:mod:`acq.record.recorder`); the steady state is what the rest of a dive costs.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from acq.log.reader import iter_raw, topics
from bench.common import Result
from polecal.mock_devices import MockDevices

BASELINE = """
import sys, time, serial
ports = [serial.Serial(p, 115200, timeout=0.01) for p in sys.argv[2:-1]]
end = time.monotonic() + float(sys.argv[1])
with open(sys.argv[-1] + '.bin', 'wb') as out:
    while time.monotonic() < end:
        for port in ports:
            data = port.read(max(port.in_waiting, 1))
            if data:
                out.write(data)
"""


def _child_cpu(args: list[str]) -> float:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(args, check=True, capture_output=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _timed_log(mock: MockDevices, out: Path, seconds: float) -> tuple[float, float]:
    """(CPU s, wall s) of `polecal log` recording the mock devices into ``out`` for ``seconds``."""
    t0 = time.monotonic()
    cpu = _child_cpu([sys.executable, "-m", "polecal", "log", "--gx3", mock.paths["gx3"], "--phins",
                      mock.paths["phins"], "--out", str(out), "--duration", str(seconds)])
    return cpu, time.monotonic() - t0


def _rate_of_second_half(t_ns: np.ndarray) -> float:
    """Events per second over the second half of the span of ``t_ns`` (ns)."""
    mid = 0.5 * (t_ns[0] + t_ns[-1])
    return float(np.sum(t_ns > mid) / ((t_ns[-1] - mid) * 1e-9))


def run(quick: bool = False) -> list[Result]:
    seconds = 15.0 if quick else 60.0
    short, long = 3.0, 2 * seconds
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.mcap"
        # one set of devices for both logs: the second re-configures a GX3 that the first left streaming,
        # as a user attaching to a device left so by the last session does; a log without the GX3 at
        # 100 Hz would be a cheap, wrong number and is refused below
        with MockDevices.from_scenario("dive", short + seconds + long + seconds + 40, 1) as mock:
            cpu_short, wall_short = _timed_log(mock, Path(tmp) / "short.mcap", short)
            cpu_log, wall_log = _timed_log(mock, out, seconds)
            cpu_long, wall_long = _timed_log(mock, Path(tmp) / "long.mcap", long)
            size = os.path.getsize(out)
            t0 = time.monotonic()
            cpu_base = _child_cpu([sys.executable, "-c", BASELINE, str(seconds), mock.paths["gx3"],
                                   mock.paths["phins"], str(Path(tmp) / "plain")])
            wall_base = time.monotonic() - t0
        read_ns = np.array([t for t, _ in iter_raw(Path(tmp) / "long.mcap", "gx3")])
        counts = {name: topics(path).get("/gx3/imu", 0) for name, path in
                  (("short", Path(tmp) / "short.mcap"), ("full", out), ("long", Path(tmp) / "long.mcap"))}
    if counts["full"] < 0.9 * 100 * seconds or counts["short"] < 0.5 * 100 * short or counts["long"] < 0.9 * 100 * long:
        raise RuntimeError(f"the GX3 was not logged at 100 Hz ({counts} /gx3/imu samples): no measurement")
    per_hour = size / seconds * 3600.0
    base = 100.0 * cpu_base / wall_base
    total = 100.0 * cpu_log / wall_log
    logging = 100.0 * (cpu_log - cpu_short) / (wall_log - wall_short)
    steady = 100.0 * (cpu_long - cpu_log) / (wall_long - wall_log)
    return [
        Result("polecal log CPU in a long dive (steady state), % of one core", steady, "%", base, target="< 3 %",
               note=f"({cpu_long:.2f} − {cpu_log:.2f}) s CPU over ({wall_long:.1f} − {wall_log:.1f}) s; "
                    f"×{steady / base:.1f} the baseline"),
        Result("polecal log CPU while logging, first minute, % of one core", logging, "%", base,
               note=f"({cpu_log:.2f} − {cpu_short:.2f}) s CPU over ({wall_log:.1f} − {wall_short:.1f}) s; "
                    f"×{logging / base:.1f} the baseline"),
        Result("polecal log CPU incl. start-up, % of one core", total, "%", base,
               note=f"{cpu_log:.2f} s CPU over {wall_log:.1f} s, start-up ≈ {cpu_short - short * logging / 100:.2f} s; "
                    f"×{total / base:.1f} the baseline"),
        Result("plain pyserial → file CPU, % of one core", base, "%",
               note="baseline: the least a logger can do"),
        Result("polecal log bytes per hour", per_hour / 1e6, "MB/h", note="raw + decoded + clock + events"),
        Result("GX3 reads per second, second half of the long log", _rate_of_second_half(read_ns), "reads/s",
               note="≈ 80/s frame by frame; ≈ 10/s once reads gather (acq/record/recorder.py)"),
    ]


if __name__ == "__main__":
    from bench.common import report

    report(run(quick="--quick" in sys.argv))
