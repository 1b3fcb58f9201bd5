"""Run polecal end to end with no hardware: simulated devices on pseudo-terminals → the logger.

The truth simulator drives the GX3 and PHINS emulators on ptys; the same logger as
`polecal log` records them (configuring the GX3 over its pty, disciplining both clocks) into
an MCAP file; the summary then compares what was logged with what the emulators sent.
"""

from __future__ import annotations

import threading
from pathlib import Path

from polecal.commands.options import non_negative_int, positive_float

HELP = "simulated devices → logger → summary, end to end without hardware"


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", choices=("deck", "dive", "flex"), default="dive")
    parser.add_argument("--duration", type=positive_float, default=20.0, metavar="S", help="seconds to log")
    parser.add_argument("--seed", type=non_negative_int, default=1)
    parser.add_argument("--out", metavar="PATH", default="demo.mcap", help="the log to write (replaced)")
    parser.add_argument("--gx3-protocol", choices=("gx3", "mip"), default="gx3")
    parser.add_argument("--phins-protocol", choices=("nmea", "stdbin", "both"), default="nmea")
    parser.add_argument("--deck", action="store_true",
                        help="open the deck terminal UI on simulated devices instead (polecal deck --mock)")


def run(args) -> int:
    if args.deck:
        from polecal.cli import main

        return main(["deck", "--mock", "--out", str(args.out)])
    from acq.logger import DeviceSpec, run_logger
    from acq.mcap_read import topics
    from acq.streams import make_stream
    from calib.config import load_config, to_dict
    from polecal.commands.log import StatusPrinter, install_stop_signals
    from polecal.mock_devices import MockDevices

    config = load_config()
    out = Path(args.out)
    if out.exists():
        out.unlink()
    print(f"1. simulating {args.duration + 10:g} s of '{args.scenario}' (seed {args.seed}) and starting "
          f"emulated devices on pseudo-terminals", flush=True)
    mock = MockDevices.from_scenario(args.scenario, args.duration + 10.0, args.seed, config=config,
                                     gx3_protocol=args.gx3_protocol, phins_protocol=args.phins_protocol,
                                     record=True)
    stop = threading.Event()
    install_stop_signals(stop)
    with mock:
        for name, path in mock.paths.items():
            print(f"   {name}: {path}", flush=True)
        print(f"2. logging for {args.duration:g} s into {out} (the GX3 is configured over its port)", flush=True)
        timer = threading.Timer(args.duration, stop.set)
        timer.daemon = True
        timer.start()
        specs = [DeviceSpec("gx3", "gx3", mock.paths["gx3"], options={"protocol": "auto"}),
                 DeviceSpec("phins", "phins", mock.paths["phins"], options={"protocol": args.phins_protocol})]
        status = StatusPrinter(period_s=5.0)
        summary = run_logger(specs, out, config={**to_dict(config), "source": config.source}, stop=stop,
                             on_status=status)
        status.done()
    print("3. summary")
    for line in summary.lines():
        print("   " + line)
    counts = topics(out)
    print("   channels: " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))
    for name, dev in mock.devices.items():
        sent = make_stream(name, name, protocol="auto" if name == "gx3" else args.phins_protocol).feed(bytes(dev.sent))
        topic = f"/{name}/{'imu' if name == 'gx3' else 'nav'}"
        print(f"   {name}: the emulator sent {len(sent)} samples, the log holds {counts.get(topic, 0)} on {topic}")
    print(f"   next: polecal decode {out} --device gx3 | head;  polecal replay {out}")
    return 0
