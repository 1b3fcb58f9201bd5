"""The deck terminal UI: devices, axis-check wizard, coarse and fine alignment, live fusion.

Everything the session sees goes into its MCAP log (``--out``; each restart of logging with
``l`` writes a new file ``<out>-0001.mcap`` …, named as the parts of a split log). Accepted
calibrations are written to the ``--config`` file, changed keys only (or ``polecal-deck.toml``
beside the log when none was given). ``--adv PORT`` adds the Nortek Vector (its water velocity
gives the live current). ``--mock`` runs against the GX3, PHINS (Std Bin unless
``--phins-protocol`` says otherwise: live fusion needs its body rates and specific force) and ADV
emulators on pseudo-terminals (the ``deck`` scenario). ``--foxglove [HOST:]PORT`` serves what the
session logs — decoded samples, clocks, events, live fusion and the pole's frames — live to
Foxglove or Lichtblick (:mod:`acq.record.foxglove_live`). Exit status 3, as ``polecal log``, when a
device never gave a valid frame.
"""

from __future__ import annotations

import time
from pathlib import Path

from polecal.commands.log import EXIT_NO_VALID_FRAME, add_foxglove_argument, start_live_view
from polecal.commands.options import add_device_arguments, positive_float

HELP = "terminal UI for deck checks: devices, axis check, coarse and fine alignment, live fusion"


def add_arguments(parser) -> None:
    add_device_arguments(parser)
    parser.add_argument("--config", metavar="FILE", help="geometry/sensor config (accepted results go here)")
    parser.add_argument("--out", metavar="PATH", help="the MCAP log (default: deck-<UTC time>.mcap)")
    parser.add_argument("--mock", action="store_true", help="use emulated devices on pseudo-terminals")
    parser.add_argument("--mock-duration", type=positive_float, default=600.0, metavar="S",
                        help="length of the simulated deck session for --mock (default 600 s)")
    add_foxglove_argument(parser)


def build_app(args, *, gx3: str | None, phins: list[str], adv: str | None = None):
    """The :class:`polecal.deck.app.DeckApp` for parsed ``args`` and device ports."""
    from acq.record.device_setup import device_specs
    from calib.config import load_config, to_dict
    from polecal.deck.app import DeckApp
    from polecal.deck.session import DeckSession

    config = load_config(args.config)
    specs = device_specs(
        gx3=gx3, phins=phins,
        gx3_baud=args.gx3_baud or config.microstrain.baud, phins_baud=args.phins_baud or config.phins.baud,
        gx3_protocol=args.gx3_protocol, phins_protocol=args.phins_protocol or config.phins.protocol,
        configure=not args.no_configure, gx3_rate_hz=config.microstrain.sample_rate_hz, adv=adv,
        **({} if args.adv_baud is None else {"adv_baud": args.adv_baud}), adv_rate_hz=args.adv_rate,
        adv_coord=args.adv_coord)
    out = Path(args.out or time.strftime("deck-%Y%m%dT%H%M%SZ.mcap", time.gmtime()))
    session = DeckSession(specs, out, config={**to_dict(config), "source": config.source})
    config_out = args.config or out.with_name("polecal-deck.toml")
    return DeckApp(session, config, config_out)


def run(args) -> int:
    if args.mock:
        from polecal.mock_devices import MockDevices

        args.phins_protocol = args.phins_protocol or "stdbin"
        if args.phins_protocol == "stdbin" and args.phins_baud is None:
            args.phins_baud = 460800  # the Std Bin emulator's UART
        args.adv_coord = args.adv_coord or "xyz"  # what the emulated Vector reports
        with MockDevices.from_scenario("deck", args.mock_duration, 1, phins_protocol=args.phins_protocol,
                                       with_adv=True) as mock:
            app = build_app(args, gx3=mock.paths["gx3"], phins=[mock.paths["phins"]], adv=mock.paths["adv"])
            _run_app(app, args)
    else:
        app = build_app(args, gx3=args.gx3, phins=args.phins, adv=args.adv)
        _run_app(app, args)
    for line in app.session.written():
        print(line)
    if app.session.error:
        print(f"error: {app.session.error}")
        return 1
    silent = any(summary.silent_devices for summary in app.session.summaries)
    return EXIT_NO_VALID_FRAME if silent else 0  # as polecal log: a device never gave a valid frame


def _run_app(app, args) -> None:
    """Run the deck, serving its log live with ``--foxglove`` (:mod:`acq.record.foxglove_live`)."""
    live = start_live_view(getattr(args, "foxglove", None), app.session.specs, fusion=True)
    app.session.live = live
    try:
        app.run()
    finally:
        if live is not None:
            live.close()
