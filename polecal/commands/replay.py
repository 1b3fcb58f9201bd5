"""Serve a log's recorded raw bytes on pseudo-terminals at their recorded pacing.

Each device with a /<device>/raw channel gets a pty (paths printed, like polecal mock);
replaying into `polecal log --no-configure` reproduces the original decoded channels, so a
better decoder or clock model can be checked on old dives through the live code path. The
printed `polecal log` line names each port's protocol as found in the log's own bytes (a PHINS
that sent Std Bin needs --phins-protocol stdbin); a replayed pty reads at any baud.
"""

from __future__ import annotations

import re
import shlex
import threading

from polecal.commands.options import non_negative_float, positive_float

HELP = "replay a log's raw device bytes on pseudo-terminals"


def add_arguments(parser) -> None:
    parser.add_argument("log", metavar="LOG", help="a polecal MCAP log")
    parser.add_argument("--speed", type=positive_float, default=1.0, metavar="X",
                        help="replay X times faster than recorded (default 1)")
    parser.add_argument("--devices", nargs="+", metavar="NAME", help="devices to replay (default: all raw channels)")
    parser.add_argument("--start-delay", type=non_negative_float, default=2.0, metavar="S",
                        help="seconds between printing the paths and the first byte (time to start a logger)")
    parser.add_argument("--link-dir", metavar="DIR", help="folder for the device links (default: a temporary one)")


def run(args) -> int:
    import shutil
    import tempfile

    from acq.link.pty_device import PtyDevice
    from acq.log.reader import open_log
    from acq.log.replay import ReplayEmulator, load_raw_reads, raw_devices
    from polecal.outputs import check_folder
    from polecal.stop import install_stop_signals

    if args.link_dir is not None:
        check_folder(args.link_dir, "--link-dir")
    open_log(args.log)  # a clear error for a missing, foreign or truncated file
    devices = args.devices or raw_devices(args.log)
    if not devices:
        from acq.errors import LogFileError

        raise LogFileError(f"{args.log}: no /<device>/raw channel, so no recorded bytes to replay")
    reads = load_raw_reads(args.log, devices)
    t0 = min(times[0] for times, _, _ in reads.values()) - args.start_delay * args.speed
    link_dir = args.link_dir or tempfile.mkdtemp(prefix="polecal-replay-")
    ptys = {}
    try:
        for d in devices:
            # a recording waits for a late reader: up to 1 MiB unread is kept (a device's FIFO holds 4 KiB)
            ptys[d] = PtyDevice(ReplayEmulator(*reads[d]), d, time_offset_s=t0, speed=args.speed, link_dir=link_dir,
                                fifo_bytes=1 << 20)
        duration = (max(times[-1] for times, _, _ in reads.values()) - t0) / args.speed
        stop = threading.Event()
        install_stop_signals(stop)
        for pty in ptys.values():
            pty.start()
        for name, pty in ptys.items():
            print(f"{name}: {pty.path}", flush=True)
        print(f"log it:  {log_command(args.log, {d: pty.path for d, pty in ptys.items()}, reads)}", flush=True)
        print(f"replaying {duration:.1f} s at ×{args.speed:g}", flush=True)
        stop.wait(duration + 0.5)
    finally:
        for pty in ptys.values():
            pty.stop()
        if args.link_dir is None:
            shutil.rmtree(link_dir, ignore_errors=True)
    return 0


KINDS = ("gx3", "phins", "adv")
"""Device kinds `polecal log` takes a port for (--gx3, --phins, --adv), in its order."""
LOG_PROTOCOL_OPTION = {"gx3": ("--gx3-protocol", {"gx3": "gx3", "mip": "mip"}),
                       "phins": ("--phins-protocol", {"nmea": "nmea", "stdbin": "stdbin", "phins": "both"})}
"""Per device kind: the `polecal log` option for its protocol, and detected protocol → option value."""


def log_command(log: str, paths: dict[str, str], reads: dict) -> str:
    """The `polecal log --no-configure` line that records the replayed ports, with the protocols
    detected from the recorded bytes of each device (its first 64 KiB)."""
    from pathlib import Path

    from acq.log.capture import SNIFF_BYTES, detect_protocol

    words, protocols = ["polecal", "log", "--no-configure"], {}
    kinds = {device: "phins" if re.fullmatch(r"phins\d*", device) else device for device in paths}
    known = sorted((d for d in paths if kinds[d] in KINDS), key=lambda d: KINDS.index(kinds[d]))  # stable: phins order
    for device in known:
        kind, path = kinds[device], paths[device]
        words += [f"--{kind}", path]
        if kind in LOG_PROTOCOL_OPTION:
            option, values = LOG_PROTOCOL_OPTION[kind]
            found = values.get(detect_protocol(reads[device][1][:SNIFF_BYTES]))
            if found is not None:
                protocols.setdefault(option, set()).add(found)
    for option, found in protocols.items():
        words += [option, found.pop() if len(found) == 1 else "both"]
    stem = Path(log).with_suffix("")
    return shlex.join(words + ["--out", f"{stem}-replayed.mcap"])
