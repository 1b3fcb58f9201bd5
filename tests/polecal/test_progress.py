"""Progress lines (polecal.progress): drawn on a terminal only, following the real work.

`fuse` advances with the fused samples (not with the reading, which runs ahead in its own
process); `decode` and `simulate` draw their line on a pseudo-terminal and nothing into a pipe.
"""

from __future__ import annotations

import io
import os
import pty
import subprocess
import sys

from calib.config import load_config
from fusion.offline.fuse_log import fuse_log
from fusion.sim import simulate
from polecal.progress import CLEAR, Progress
from polecal.sim_log import write_sim_log


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_nothing_is_written_when_the_stream_is_not_a_terminal():
    out = io.StringIO()
    with Progress("work", stream=out) as bar:
        bar.update(0.5, "half", force=True)
        bar.phase("next stage")
    assert out.getvalue() == ""


def test_a_terminal_gets_one_redrawn_line_erased_at_the_end():
    out = _Terminal()
    with Progress("work", stream=out, min_interval_s=3600.0) as bar:
        bar.update(0.25, "25 frames")
        bar.update(0.5, "50 frames")  # within the interval: not drawn
        bar.update(1.0, "100 frames", force=True)
    text = out.getvalue()
    assert text.count(CLEAR) == 3 and text.endswith(CLEAR)
    assert "work [######" in text and " 25.0 %  25 frames" in text and "100.0 %  100 frames" in text
    assert "50 frames" not in text and "\n" not in text


def test_fuse_progress_follows_the_fused_samples(tmp_path):
    sim = simulate("dive", 90.0, 3)
    log = write_sim_log(sim, tmp_path / "dive.mcap", phins_protocol="stdbin", adv=False)
    calls = []
    summary = fuse_log(log, tmp_path / "fused.mcap", config=load_config(), window_s=15.0, background=False,
                       progress=lambda fraction, s: calls.append((fraction, s.gx3_samples)))
    total = summary.gx3_samples
    fractions = [f for f, _ in calls]
    assert len(calls) >= 5 and fractions == sorted(fractions) and fractions[-1] == 1.0
    for fraction, fused in calls[:-1]:
        # the fraction of the log time fused: within one window (15 s of 90 s) of the fused share
        assert abs(fraction - fused / total) < 0.2, (fraction, fused, total)
    assert all(f < 0.5 for f, fused in calls if fused < 0.3 * total)  # never "100 %, 0 fused"


def _run_on_pty(args: list[str]) -> tuple[int, str]:
    """Run ``python -m polecal ARGS`` with stderr on a pseudo-terminal; (exit code, what the terminal got)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "polecal", *args], stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # the child closed its end
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    return proc.wait(), b"".join(chunks).decode(errors="replace")


def test_simulate_and_decode_draw_progress_on_a_terminal_and_nothing_into_a_pipe(tmp_path):
    log = tmp_path / "deck.mcap"
    code, terminal = _run_on_pty(["simulate", "--scenario", "deck", "--duration", "40", "--seed", "1",
                                  "--out", str(log)])
    assert code == 0 and "simulate deck: writing" in terminal and "%" in terminal
    code, terminal = _run_on_pty(["decode", str(log), "--device", "gx3"])
    assert code == 0 and "decode [" in terminal and " frames" in terminal
    shown = [float(x.split("]")[1].split("%")[0]) for x in terminal.split(CLEAR) if x.startswith("decode [")]
    assert len(set(shown)) >= 2 and shown == sorted(shown), shown  # it moves, forward
    piped = subprocess.run([sys.executable, "-m", "polecal", "decode", str(log), "--device", "gx3"],
                           capture_output=True, text=True)
    assert piped.returncode == 0 and CLEAR not in piped.stderr and "%" not in piped.stderr
