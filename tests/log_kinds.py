"""One log of every kind polecal writes, for the tests that check them all (schemas, @mcap/core).

``polecal log`` on emulated devices (single-byte GX3 + NMEA PHINS + ADV, and MIP GX3 + Std Bin
PHINS, split in parts), ``polecal simulate``'s raw log, ``polecal fuse``'s fused log (with
``/tf``), and ``polecal recover`` of a logger log cut mid-chunk. Built once per test session
(:func:`every_log`) in the folder the tests give (under pytest's temporary folder).
"""

from __future__ import annotations

import json
import threading
from functools import cache
from pathlib import Path

from acq.log.reader import log_parts
from acq.log.recover import recover
from acq.record.device_setup import device_specs
from acq.record.logger import run_logger
from calib.config import load_config, to_dict
from fusion.sim import simulate
from polecal.cli import main
from polecal.mock_devices import MockDevices
from polecal.sim_log import write_sim_log

LOG_S = 4.0


def _logger_log(out: Path, gx3_protocol: str, phins_protocol: str, **split) -> list[Path]:
    config = load_config(None)
    baud = 460800 if phins_protocol != "nmea" else 115200
    with MockDevices.from_scenario("deck", LOG_S + 20, 11, gx3_protocol=gx3_protocol,
                                   phins_protocol=phins_protocol, with_adv=True) as mock:
        specs = device_specs(gx3=mock.paths["gx3"], phins=[mock.paths["phins"]], gx3_baud=115200, phins_baud=baud,
                             gx3_protocol="auto", phins_protocol=phins_protocol, configure=True, gx3_rate_hz=100.0,
                             adv=mock.paths["adv"], adv_coord="xyz")
        stop = threading.Event()
        timer = threading.Timer(LOG_S, stop.set)
        timer.start()
        summary = run_logger(specs, out, config={**to_dict(config), "source": config.source}, stop=stop, **split)
        timer.cancel()
    return summary.paths


@cache
def every_log(root: Path) -> dict[str, list[Path]]:
    """Kind of log → its files, written under ``root``: ``logger`` (gx3 + NMEA + ADV), ``logger_split``
    (MIP + Std Bin, in parts), ``simulate``, ``fuse``, ``recover``."""
    root.mkdir(parents=True, exist_ok=True)
    logs = {"logger": _logger_log(root / "log.mcap", "gx3", "nmea"),
            "logger_split": _logger_log(root / "split.mcap", "mip", "stdbin", split_seconds=1.5)}
    assert len(logs["logger_split"]) > 1 and logs["logger_split"] == log_parts(root / "split.mcap")
    sim = simulate("dive", 90.0, 3)
    logs["simulate"] = [write_sim_log(sim, root / "sim.mcap", phins_protocol="stdbin")]
    p = sim.params
    calib = root / "align.json"
    calib.write_text(json.dumps({"q_b_to_mu": list(p.q_b_to_mu_true), "gyro_bias_radps": list(p.gyro_bias_radps),
                                 "time_offset_s": 0.0, "clock_skew_ppm": 0.0}))
    assert main(["fuse", str(logs["simulate"][0]), "--calib", str(calib), "--out", str(root / "fused.mcap")]) == 0
    logs["fuse"] = [root / "fused.mcap"]
    cut = root / "cut.mcap"
    data = logs["logger"][0].read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3] + bytes(4096))  # cut mid-log, then a zero-filled tail
    recover(cut, root / "recovered.mcap")
    logs["recover"] = [root / "recovered.mcap"]
    return logs


def log_kinds_root(tmp_path_factory) -> Path:
    """The one folder of the session's logs (so that every test module shares them)."""
    return tmp_path_factory.getbasetemp() / "log-kinds"
