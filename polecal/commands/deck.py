"""The deck terminal UI: devices, axis-check wizard and coarse alignment, keyboard first.

Everything the session sees goes into its MCAP log (``--out``; each restart of logging with
``l`` writes a new file ``<out>-2.mcap`` …). Accepted calibrations are written to the
``--config`` file (or ``polecal-deck.toml`` beside the log when none was given). ``--mock``
runs against the GX3 and PHINS emulators on pseudo-terminals (the ``deck`` scenario).
"""

from __future__ import annotations

import time
from pathlib import Path

from polecal.commands.options import add_device_arguments, positive_float

HELP = "terminal UI for deck checks: devices, axis check, coarse alignment"


def add_arguments(parser) -> None:
    add_device_arguments(parser)
    parser.add_argument("--config", metavar="FILE", help="geometry/sensor config (accepted results go here)")
    parser.add_argument("--out", metavar="PATH", help="the MCAP log (default: deck-<UTC time>.mcap)")
    parser.add_argument("--mock", action="store_true", help="use emulated devices on pseudo-terminals")
    parser.add_argument("--mock-duration", type=positive_float, default=600.0, metavar="S",
                        help="length of the simulated deck session for --mock (default 600 s)")


def build_app(args, *, gx3: str | None, phins: list[str]):
    """The :class:`polecal.deck.app.DeckApp` for parsed ``args`` and device ports."""
    from acq.device_setup import device_specs
    from calib.config import load_config, to_dict
    from polecal.deck.app import DeckApp
    from polecal.deck.session import DeckSession

    config = load_config(args.config)
    specs = device_specs(
        gx3=gx3, phins=phins,
        gx3_baud=args.gx3_baud or config.microstrain.baud, phins_baud=args.phins_baud or config.phins.baud,
        gx3_protocol=args.gx3_protocol, phins_protocol=args.phins_protocol or config.phins.protocol,
        configure=not args.no_configure, gx3_rate_hz=config.microstrain.sample_rate_hz)
    out = Path(args.out or time.strftime("deck-%Y%m%dT%H%M%SZ.mcap", time.gmtime()))
    session = DeckSession(specs, out, config={**to_dict(config), "source": config.source})
    config_out = args.config or out.with_name("polecal-deck.toml")
    return DeckApp(session, config, config_out)


def run(args) -> int:
    if args.mock:
        from polecal.mock_devices import MockDevices

        with MockDevices.from_scenario("deck", args.mock_duration, 1) as mock:
            app = build_app(args, gx3=mock.paths["gx3"], phins=[mock.paths["phins"]])
            app.run()
    else:
        app = build_app(args, gx3=args.gx3, phins=args.phins)
        app.run()
    for path in app.session.paths:
        print(f"log: {path}")
    if app.session.error:
        print(f"error: {app.session.error}")
        return 1
    return 0
