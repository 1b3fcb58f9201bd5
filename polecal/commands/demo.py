"""Run polecal end to end with no hardware: emulated devices → logger → alignment → fusion → current.

1. The truth simulator drives the GX3, PHINS and Nortek Vector emulators on pseudo-terminals.
2. The same logger as `polecal log` records them (configuring the GX3 over its pty,
   disciplining every clock) into an MCAP log; the summary compares it with what was sent.
3. Fine alignment needs minutes of motion (a 10-minute dive pins the mount to ≈ 0.03°), so
   unless the live log is that long the demo writes a 10-minute dive of the same simulated
   instruments as a raw-channel log (`polecal simulate --out`: the bytes the devices would have
   sent, at their arrival times) and runs `polecal align fine` on it.
4. `polecal fuse` with that alignment gives the pole motion and the ocean current; the demo
   prints the 1-minute mean current against the simulator's known current field, and fuses
   the live log with the same alignment.

Every file goes into one output folder (default demo-out/, printed), never beside the user's
own files.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from polecal.commands.options import non_negative_int, positive_float

HELP = "emulated devices → logger → alignment → fusion → current, end to end without hardware"

IN_FLIGHT_S = 0.1
"""Bytes released this long before the logger stopped may still be on the line: not counted as sent (s)."""
ALIGN_LOG_S = 600.0
"""Length of the dive the alignment and the current table use when the live log is shorter (s)."""
CURRENT_TARGET_MPS = 5e-3
"""The accuracy polecal is built to: each 1-minute mean current within 5 mm/s of the truth (m/s)."""
OUT_DIR = "demo-out"


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", choices=("deck", "dive", "flex"), default="dive")
    parser.add_argument("--duration", type=positive_float, default=20.0, metavar="S", help="seconds to log")
    parser.add_argument("--seed", type=non_negative_int, default=1)
    parser.add_argument("--out-dir", metavar="DIR", default=OUT_DIR,
                        help=f"folder for every file the demo writes (made if missing; default {OUT_DIR})")
    parser.add_argument("--out", metavar="PATH", default="demo.mcap",
                        help="the live log to write (replaced), inside --out-dir unless absolute; the other "
                        "files are named after it")
    parser.add_argument("--gx3-protocol", choices=("gx3", "mip"), default="gx3")
    parser.add_argument("--phins-protocol", choices=("nmea", "stdbin", "both"), default="stdbin",
                        help="what the PHINS port carries (fusion needs Std Bin's rates and specific force)")
    parser.add_argument("--deck", action="store_true",
                        help="open the deck terminal UI on simulated devices instead (polecal deck --mock)")


def _files(out: Path) -> dict[str, Path]:
    stem = out.with_suffix("")
    return {"dive": Path(f"{stem}-dive.mcap"), "align": Path(f"{stem}-align.json"),
            "fused": Path(f"{stem}-fused.mcap"), "netcdf": Path(f"{stem}-current.nc"),
            "live_fused": Path(f"{stem}-live-fused.mcap")}


def _output_path(folder: Path, out: Path) -> Path:
    """``out`` inside ``folder`` (made if missing) unless absolute."""
    from acq.errors import PolecalError

    path = folder / out
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise PolecalError(f"--out-dir {path.parent}: is a file, not a folder") from None
    except OSError as exc:
        raise PolecalError(f"--out-dir {path.parent}: cannot make the folder ({exc.strerror})") from None
    return path


def _command(argv: list[str]) -> None:
    """Run one polecal command as a user would type it; a failure ends the demo with its error."""
    from acq.errors import PolecalError
    from polecal.cli import main

    print(f"   $ polecal {' '.join(argv)}", flush=True)
    if main(argv) != 0:
        raise PolecalError(f"the demo step 'polecal {argv[0]}' failed (its error is above)")


def run(args) -> int:
    out = _output_path(Path(args.out_dir), Path(args.out))
    if args.deck:
        from polecal.cli import main

        return main(["deck", "--mock", "--out", str(out)])
    print(f"the demo writes into {out.parent}/", flush=True)
    live, failed = _log_live(args, out)
    files = _files(out)
    if args.duration >= ALIGN_LOG_S and args.phins_protocol != "nmea":
        print(f"4. the live log is {args.duration:g} s long: aligning and fusing it", flush=True)
        log, sim = out, live
    else:
        log, sim = files["dive"], _write_dive(args, files["dive"])
    _align(args, sim, log, files["align"])
    if not _fuse_and_compare(sim, log, files):
        failed.append("current accuracy")
    if log != out and args.phins_protocol != "nmea":
        print("6. fusing the live log with the same alignment", flush=True)
        _command(["fuse", str(out), "--calib", str(files["align"]), "--out", str(files["live_fused"])])
    print(f"   next: polecal deck --mock;  polecal replay {out};  xarray.open_dataset('{files['netcdf']}')")
    if failed:
        print(f"demo: NOT OK ({', '.join(failed)}: see above)", flush=True)
        return 1
    print(f"demo: OK; its files are in {out.parent}/")
    return 0


def _log_live(args, out: Path):
    """Steps 1–2: emulated devices on ptys → the logger → the summary; returns the simulation and
    the devices whose log does not hold what their emulator sent."""
    from acq.device.streams import make_stream
    from acq.log.reader import topics
    from acq.record.logger import DeviceSpec, run_logger
    from calib.config import load_config, to_dict
    from polecal.commands.log import StatusPrinter
    from polecal.mock_devices import MockDevices
    from polecal.stop import install_stop_signals

    config = load_config()
    if out.exists():
        out.unlink()
    print(f"1. simulating {args.duration + 10:g} s of '{args.scenario}' (seed {args.seed}) and starting "
          f"emulated GX3, PHINS and Nortek Vector on pseudo-terminals", flush=True)
    mock = MockDevices.from_scenario(args.scenario, args.duration + 10.0, args.seed, config=config,
                                     gx3_protocol=args.gx3_protocol, phins_protocol=args.phins_protocol,
                                     with_adv=True, adv_coord_system=config.adv.coord_system, record=True)
    stop = threading.Event()
    restore_signals = install_stop_signals(stop)
    with mock:
        for name, path in mock.paths.items():
            print(f"   {name}: {path}", flush=True)
        print(f"2. logging for {args.duration:g} s into {out} (the GX3 is configured over its port)", flush=True)
        stopped_at: list[float] = []
        timer = threading.Timer(args.duration, lambda: (stopped_at.append(time.monotonic()), stop.set()))
        timer.daemon = True
        timer.start()
        options = {"gx3": {"protocol": "auto"}, "phins": {"protocol": args.phins_protocol},
                   "adv": {"fs_hz": config.adv.sample_rate_hz, "coord_system": config.adv.coord_system}}
        specs = [DeviceSpec(name, name, dev.path, getattr(dev.emulator, "baud", None) or 115200, options=options[name])
                 for name, dev in mock.devices.items()]
        status = StatusPrinter(period_s=5.0)
        summary = run_logger(specs, out, config={**to_dict(config), "source": config.source}, stop=stop,
                             on_status=status)
        status.done()
    restore_signals()  # Ctrl-C interrupts the offline steps as it does the commands
    t_stop = stopped_at[0] if stopped_at else time.monotonic()  # SIGINT: the logger stopped just now
    print("3. summary")
    for line in summary.lines():
        print("   " + line)
    counts = topics(out)
    print("   channels: " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))
    topic_of = {"gx3": "/gx3/imu", "phins": "/phins/nav", "adv": "/adv/velocity"}
    failed = []
    for name, dev in mock.devices.items():
        before_stop = next((offset for offset, t in dev.sent_times if dev.host_time_of(t) > t_stop - IN_FLIGHT_S),
                           len(dev.sent))
        topic = topic_of[name]
        n_sent = _samples(make_stream(name, name, **options[name]), bytes(dev.sent[:before_stop]), topic)
        n_all = _samples(make_stream(name, name, **options[name]), bytes(dev.sent), topic)
        verdict = sent_verdict(n_sent, n_all, counts.get(topic, 0), topic)
        print(f"   {name}: {verdict}")
        if verdict.startswith("NOT OK"):
            failed.append(f"{name} log")
    return mock.sim, failed


def _samples(stream, data: bytes, topic: str) -> int:
    return sum(1 for s in stream.feed(data) if s.topic == topic)


def sent_verdict(n_sent: int, n_all: int, n_logged: int, topic: str) -> str:
    """Whether the log holds what the emulator sent: every sample sent until
    :data:`IN_FLIGHT_S` before the stop (``n_sent``), and no more than it sent in all (``n_all``,
    the rest while the logger was stopping)."""
    if n_logged < n_sent:
        return (f"NOT OK: the log holds {n_logged} samples on {topic}, {n_sent - n_logged} fewer than the "
                f"{n_sent} the emulator sent until {IN_FLIGHT_S:g} s before the stop")
    if n_logged > n_all:
        return (f"NOT OK: the log holds {n_logged} samples on {topic}, {n_logged - n_all} more than the "
                f"{n_all} the emulator sent in all")
    return (f"OK: the log holds {n_logged} samples on {topic}: all {n_sent} the emulator sent until "
            f"{IN_FLIGHT_S:g} s before the stop, and {n_logged - n_sent} of the {n_all - n_sent} it sent "
            f"while the logger was stopping")


def _write_dive(args, path: Path):
    """Step 3a: a 10-minute dive of the same simulated instruments, as a raw-channel log."""
    from calib.config import load_config, to_dict
    from fusion.sim import simulate
    from polecal.sim_log import write_sim_log

    print(f"4. alignment needs minutes of motion: writing a {ALIGN_LOG_S / 60:g}-minute dive of the same "
          f"instruments (seed {args.seed}) as a raw-channel log, as `polecal simulate --out` does", flush=True)
    config = load_config()
    sim = simulate("dive", ALIGN_LOG_S, args.seed, config=config)
    write_sim_log(sim, path, phins_protocol="stdbin" if args.phins_protocol == "nmea" else args.phins_protocol,
                  config={**to_dict(config), "source": config.source}, overwrite=True)
    print(f"   {path}: {len(sim.gx3)} GX3, {len(sim.phins)} PHINS, {len(sim.adv)} ADV samples")
    return sim


def _align(args, sim, log: Path, out: Path) -> None:
    """Step 4: `polecal align fine`, and its mount against the simulator's true one."""
    import json

    from calib.frames import angle_between

    _command(["align", "fine", str(log), "--json", str(out)])
    result = json.loads(out.read_text())
    true_q = np.asarray(sim.params.q_b_to_mu_true)
    error_deg = np.degrees(angle_between(np.asarray(result["q_b_to_mu"]), true_q))
    true_bias = (sim.gx3.gyro_radps - sim.gx3_clean.gyro_radps).mean(axis=0)  # the wandering bias, averaged
    bias_error = np.asarray(result["gyro_bias_radps"]) - true_bias
    print(f"   against the simulator's truth: mount error {float(error_deg):.4f}° "
          f"(1σ {np.degrees(1e-3 * max(result['sigma']['rotation_mrad'])):.4f}° about the worst axis), "
          f"gyro bias error {np.array2string(bias_error, precision=1)} rad/s "
          f"(1σ {np.array2string(np.asarray(result['sigma']['gyro_bias_radps']), precision=1)})")


def _fuse_and_compare(sim, log: Path, files: dict[str, Path]) -> bool:
    """Step 5: `polecal fuse`, then the 1-minute mean current against the simulator's current field;
    whether every full minute is within :data:`CURRENT_TARGET_MPS`."""
    from acq.log.reader import iter_json
    from fusion.sim.world import World

    print("5. fusion: pole motion and the ocean current at the ADV", flush=True)
    _command(["fuse", str(log), "--calib", str(files["align"]), "--out", str(files["fused"]),
              "--netcdf", str(files["netcdf"])])
    epoch_s = float(sim.phins.utc_s[0] - sim.phins.t_s[0])  # the log's clock: simulated time + epoch_s
    field = World(sim.params).current
    head = np.array([d["v_adv_ned_mps"] for _, d in iter_json(files["fused"], "/fusion/current")])
    print(f"   the ADV head moves at {1e3 * float(np.sqrt(np.mean(np.sum(head ** 2, axis=1)))):.0f} mm/s RMS "
          f"(vehicle and pole); the fused current removes it")
    print("   1-minute mean current, NED mm/s:   fused ± 1σ              truth                   error")
    errors = []
    for _, avg in iter_json(files["fused"], "/fusion/current_1min"):
        if avg["count"] < 0.9 * avg["width_s"] * sim.params.adv_rate_hz:
            continue  # a partial minute at either end
        t0 = avg["start_s"] - epoch_s
        truth = field(np.linspace(t0, t0 + avg["width_s"], 600, endpoint=False)).mean(axis=0)
        fused, sigma = np.asarray(avg["current_ned_mps"]), np.asarray(avg["sigma_current_ned_mps"])
        errors.append(float(np.linalg.norm(fused - truth)))
        print(f"   t = {t0:5.0f} s  {_mm(fused)} ± {float(np.max(sigma)) * 1e3:.1f}  {_mm(truth)}  "
              f"{errors[-1] * 1e3:5.2f}")
    if errors:
        verdict = "met" if max(errors) <= CURRENT_TARGET_MPS else "NOT met"
        print(f"   1-minute mean current error: RMS {1e3 * float(np.sqrt(np.mean(np.square(errors)))):.2f} mm/s, "
              f"max {1e3 * max(errors):.2f} mm/s (accuracy target {1e3 * CURRENT_TARGET_MPS:g} mm/s: {verdict})")
        return max(errors) <= CURRENT_TARGET_MPS
    print("   no full minute of current to compare with the truth: accuracy NOT checked")
    return False


def _mm(v: np.ndarray) -> str:
    return "[" + " ".join(f"{1e3 * x:6.1f}" for x in v) + "]"
