"""Run emulated devices on pseudo-terminals, fed by the truth simulator, and print their paths.

polecal log — or any serial program — can then open the paths as if they were the real GX3,
PHINS and Nortek Vector ADV (leave the ADV out with --no-adv). Faults can be injected into a device's byte stream, e.g.
--faults gx3:flip=1e-4,jitter=0.01 --faults phins:stall=0.05 (see acq/link/faults.py for every key).
Runs until Ctrl-C or the end of the simulated duration.
"""

from __future__ import annotations

import shlex
import threading

from polecal.commands.options import non_negative_int, positive_float
from polecal.commands.simulate import SCENARIO_CHOICES

HELP = "emulated GX3, PHINS and ADV on pseudo-terminals (no hardware needed)"


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", choices=SCENARIO_CHOICES, default="dive",
                        help="motion preset (default dive; static: everything at rest, a log for polecal allan)")
    parser.add_argument("--duration", type=positive_float, default=3600.0, metavar="S",
                        help="simulated seconds to serve (default 3600)")
    parser.add_argument("--seed", type=non_negative_int, default=1)
    parser.add_argument("--config", metavar="FILE", help="geometry/sensor config for the simulation")
    parser.add_argument("--gx3-protocol", choices=("gx3", "mip"), default="gx3",
                        help="single-byte (3DM-GX3-25 firmware 1.x) or MIP")
    parser.add_argument("--phins-protocol", choices=("nmea", "stdbin", "both"), default="nmea")
    parser.add_argument("--no-adv", action="store_true", help="leave out the emulated Nortek Vector ADV")
    parser.add_argument("--adv-coord", choices=("xyz", "beam"), default="xyz",
                        help="coordinate system the emulated ADV reports velocity in (default xyz)")
    parser.add_argument("--faults", action="append", default=[], metavar="DEVICE:PLAN",
                        help="faults for one device, e.g. gx3:drop=1e-4,flip=1e-4,jitter=0.01,reset=60")
    parser.add_argument("--speed", type=positive_float, default=1.0, help="simulated seconds per second")
    parser.add_argument("--link-dir", metavar="DIR", help="folder for the device links (default: a temporary one)")


def parse_faults(items: list[str]) -> dict:
    """``DEVICE:PLAN`` items → device name → FaultPlan."""
    from acq.errors import PolecalError
    from acq.link.faults import FaultPlan

    plans = {}
    for item in items:
        device, sep, plan = item.partition(":")
        if not sep or device not in ("gx3", "phins", "adv"):
            raise PolecalError(f"--faults {item!r}: expected gx3:PLAN, phins:PLAN or adv:PLAN")
        plans[device] = FaultPlan.parse(plan)
    return plans


def log_command(paths: dict[str, str], bauds: dict[str, int], phins_protocol: str) -> str:
    """The ``polecal log`` line that records the mock's devices as served (ports, speeds, PHINS protocol)."""
    words = ["polecal", "log"]
    for name in ("gx3", "phins", "adv"):
        if name in paths:
            words += [f"--{name}", paths[name]]
            if bauds[name] != 115200:  # the built-in config's speed
                words += [f"--{name}-baud", str(bauds[name])]
    if phins_protocol != "nmea":  # the built-in config's protocol
        words += ["--phins-protocol", phins_protocol]
    return shlex.join([*words, "--out", "dive.mcap"])


def run(args) -> int:
    from calib.config import load_config
    from polecal.mock_devices import MockDevices
    from polecal.outputs import check_folder
    from polecal.stop import install_stop_signals

    faults = parse_faults(args.faults)
    config = load_config(args.config)
    if args.link_dir is not None:
        check_folder(args.link_dir, "--link-dir")
    print(f"simulating {args.duration:g} s of '{args.scenario}' (seed {args.seed}) …", flush=True)
    mock = MockDevices.from_scenario(args.scenario, args.duration, args.seed, config=config,
                                     gx3_protocol=args.gx3_protocol, phins_protocol=args.phins_protocol,
                                     faults=faults, speed=args.speed, link_dir=args.link_dir,
                                     with_adv=not args.no_adv, adv_coord_system=args.adv_coord)
    stop = threading.Event()
    install_stop_signals(stop)
    with mock:
        for name, path in mock.paths.items():
            print(f"{name}: {path}", flush=True)
        print(f"e.g.  {log_command(mock.paths, mock.bauds, args.phins_protocol)}", flush=True)
        stop.wait(args.duration / args.speed)
    return 0
