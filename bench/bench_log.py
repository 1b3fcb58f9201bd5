"""CPU and disk cost of `polecal log` at 100 Hz GX3 + 20 Hz PHINS, against a plain byte logger.

Both run as child processes reading the same emulated devices (pseudo-terminals fed by the truth
simulator) for the same time; their CPU time comes from the kernel's accounting (user + system
time of the child). The baseline reads both ports with pyserial and appends the bytes to a file:
the least any logger can do (it runs second, so the GX3 is still streaming as polecal configured
it). Bytes per hour are scaled from the log written.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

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


def run(quick: bool = False) -> list[Result]:
    seconds = 15.0 if quick else 60.0
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.mcap"
        with MockDevices.from_scenario("dive", 2 * seconds + 30, 1) as mock:
            t0 = time.monotonic()
            cpu_log = _child_cpu([sys.executable, "-m", "polecal", "log", "--gx3", mock.paths["gx3"],
                                  "--phins", mock.paths["phins"], "--out", str(out), "--duration", str(seconds)])
            wall_log = time.monotonic() - t0
            size = os.path.getsize(out)
            t0 = time.monotonic()
            cpu_base = _child_cpu([sys.executable, "-c", BASELINE, str(seconds), mock.paths["gx3"],
                                   mock.paths["phins"], str(Path(tmp) / "plain")])
            wall_base = time.monotonic() - t0
    per_hour = size / seconds * 3600.0
    return [
        Result("polecal log CPU, % of one core", 100.0 * cpu_log / wall_log, "%", target="< 3 %",
               note=f"{cpu_log:.2f} s CPU over {wall_log:.1f} s, incl. start-up"),
        Result("plain pyserial → file CPU, % of one core", 100.0 * cpu_base / wall_base, "%",
               note="baseline: the least a logger can do"),
        Result("polecal log bytes per hour", per_hour / 1e6, "MB/h", note="raw + decoded + clock + events"),
    ]


if __name__ == "__main__":
    from bench.common import report

    report(run(quick="--quick" in sys.argv))
