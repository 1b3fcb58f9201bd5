"""Log the GX3, PHINS and ADV into one timestamp-disciplined MCAP file until Ctrl-C / SIGTERM.

Every serial read is kept exactly as received on /<device>/raw at its host receive time;
decoded samples (/gx3/imu, /phins/nav, /adv/velocity, …) carry disciplined device times; clock models,
device events and the configuration in force are logged beside them. Unplugged devices are
reconnected (and re-configured) as soon as they return; the file is flushed every second,
so a power loss costs at most the last second (polecal recover mends the file). With
--foxglove [HOST:]PORT the JSON channels are also served live to Foxglove or Lichtblick
(:mod:`acq.record.foxglove_live`): the same messages as in the log.

A port that gives no valid frame is checked within seconds and the console says what is on it
and how to fix the command (ports swapped, another device, the wrong baud — a listen-only
device is looked for at its other usual speeds). Exit status 3 when a device never gave a
valid frame (the log, with every raw byte, is still written).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import threading
import time

from polecal.commands.options import add_device_arguments, positive_float
from polecal.stop import install_stop_signals

HELP = "record the devices into an MCAP log (runs until Ctrl-C)"
EXIT_NO_VALID_FRAME = 3


def add_arguments(parser) -> None:
    add_device_arguments(parser)
    parser.add_argument("--config", metavar="FILE", help="geometry/sensor config (default: the built-in one)")
    parser.add_argument("--out", metavar="PATH", required=True, help="the MCAP log to write (must not exist)")
    parser.add_argument("--rate", type=positive_float, default=None, metavar="HZ",
                        help="GX3 output rate (default: the config's microstrain.sample_rate_hz)")
    parser.add_argument("--split-size", type=positive_float, default=None, metavar="MB",
                        help="start a new file after this many megabytes")
    parser.add_argument("--split-duration", type=positive_float, default=None, metavar="S",
                        help="start a new file after this many seconds")
    parser.add_argument("--duration", type=positive_float, default=None, metavar="S",
                        help="stop by itself after this many seconds")
    add_foxglove_argument(parser)
    parser.set_defaults(_log_defaults={a.dest: a.default for a in parser._actions})


def add_foxglove_argument(parser) -> None:
    """``--foxglove [HOST:]PORT``: serve the live view (off unless given; loopback unless a host is)."""
    parser.add_argument("--foxglove", type=foxglove_address, default=None, metavar="[HOST:]PORT",
                        help="serve the decoded channels, clocks, events (and live fusion) live to Foxglove or "
                             "Lichtblick over the Foxglove WebSocket protocol at ws://HOST:PORT (HOST: 127.0.0.1 "
                             "unless given; 0.0.0.0 serves every network)")


def foxglove_address(text: str) -> tuple[str, int]:
    from acq.record.foxglove_live import parse_address

    try:
        return parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def start_live_view(address: tuple[str, int] | None, specs=(), *, fusion: bool = False):
    """The :class:`acq.record.foxglove_live.LiveServer` at ``address`` (None: no live view) with the channels of
    the devices ``specs`` (and of live fusion) advertised, announced on stderr."""
    if address is None:
        return None
    from acq.record.foxglove_live import LiveServer, device_topics

    server = LiveServer(*address)
    server.advertise(device_topics([(s.kind, s.name) for s in specs], fusion=fusion))
    print(f"Foxglove live view: {server.url} (Foxglove or Lichtblick: Open connection → Foxglove WebSocket)",
          file=sys.stderr, flush=True)
    return server


class StatusPrinter:
    """Live status on stderr: rewritten in place on a terminal, a line every 10 s otherwise."""

    def __init__(self, stream=None, period_s: float = 10.0):
        self.stream, self.period_s, self._last = stream or sys.stderr, period_s, 0.0
        self.tty = self.stream.isatty()

    def __call__(self, line: str) -> None:
        if self.tty:
            self.stream.write("\r\033[K" + line)
            self.stream.flush()
        elif time.monotonic() - self._last >= self.period_s:
            self._last = time.monotonic()
            print(line, file=self.stream, flush=True)

    def notice(self, line: str) -> None:
        """A line of its own (a port check), above the live status on a terminal."""
        print(("\r\033[K" if self.tty else "") + line, file=self.stream, flush=True)

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")


def fixed_command(args, fix: dict[str, str | None]) -> str:
    """The ``polecal log`` command of ``args`` with each option of ``fix`` set to its value (None: left out).

    Only options given (not their defaults) are written, in the order of the parser.
    """
    defaults = getattr(args, "_log_defaults", {})
    pairs: list[tuple[str, str | None]] = []
    for dest, value in vars(args).items():
        if dest.startswith("_") or dest == "command" or value in (None, False, []) or value == defaults.get(dest):
            continue
        option = "--" + dest.replace("_", "-")
        for one in value if isinstance(value, list) else [value]:
            if isinstance(one, tuple):  # --foxglove (host, port)
                text = ":".join(map(str, one))
            else:  # a float as typed: --duration 7, not 7.0
                text = str(int(one)) if isinstance(one, float) and one.is_integer() else str(one)
            pairs.append((option, None if one is True else text))
    out: list[str] = []
    todo = dict(fix)
    for option, value in pairs:
        if option in todo:  # a repeated option (--phins) takes the fix at its first occurrence
            new = todo.pop(option)
            if new is not None:
                out += [option, new]
            continue
        out += [option] if value is None else [option, value]
    for option, value in todo.items():
        if value is not None:
            out += [option, value]
    return "polecal log " + shlex.join(out)


def run(args) -> int:
    from acq.record.device_setup import device_specs
    from acq.record.logger import run_logger
    from calib.config import load_config, to_dict

    config = load_config(args.config)
    specs = device_specs(
        gx3=args.gx3, phins=args.phins,
        gx3_baud=args.gx3_baud or config.microstrain.baud, phins_baud=args.phins_baud or config.phins.baud,
        gx3_protocol=args.gx3_protocol, phins_protocol=args.phins_protocol or config.phins.protocol,
        configure=not args.no_configure, gx3_rate_hz=args.rate or config.microstrain.sample_rate_hz,
        adv=args.adv, adv_baud=args.adv_baud or config.adv.baud, adv_rate_hz=args.adv_rate or config.adv.sample_rate_hz,
        adv_coord=args.adv_coord or config.adv.coord_system)
    stop = threading.Event()
    install_stop_signals(stop)
    if args.duration:
        timer = threading.Timer(args.duration, stop.set)
        timer.daemon = True
        timer.start()
    status = StatusPrinter()

    def notice(text: str, fix: dict | None) -> None:
        status.notice(text + (f"\n  try: {fixed_command(args, fix)}" if fix else ""))

    live = start_live_view(args.foxglove, specs)
    try:
        summary = run_logger(specs, args.out, config={**to_dict(config), "source": config.source}, stop=stop,
                             on_status=status, on_notice=notice,
                             split_bytes=int(args.split_size * 1e6) if args.split_size else None,
                             split_seconds=args.split_duration,
                             on_start=None if live is None else lambda recorders: recorders[0].writer.set_mirror(live))
    finally:
        if live is not None:
            live.close()
    status.done()
    print("\n".join(summary.lines()))
    return EXIT_NO_VALID_FRAME if summary.silent_devices else 0
