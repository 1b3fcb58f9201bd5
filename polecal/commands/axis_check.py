"""Check a gyro's axes and signs from hand rotations about +X, −X, +Y, −Y, +Z, −Z (report 1.4.4).

Guided (default): the rotations were done in the order of --expected, each about the sensor's
mechanical axis; the check finds them in the log and names any fault a technician can fix
("Y reads negated", "X and Z swapped", "no rotation about Z found"). --unguided accepts any
order but cannot see swaps or sign errors; --reference phins compares the GX3 with the PHINS
rates mapped through the configured mount (for swings of the whole vehicle). Works for the GX3
and for the PHINS (--sensor phins). Exit status 1 when an axis fails.
"""

from __future__ import annotations

from polecal.commands.logwindow import add_log_arguments
from polecal.outputs import StagedOutputs, write_json

HELP = "check gyro axes and signs from hand rotations (GX3 or PHINS)"
REPORT_ORDER = "+X,-X,+Y,-Y,+Z,-Z"


def add_arguments(parser) -> None:
    add_log_arguments(parser)
    parser.add_argument("--sensor", choices=("gx3", "phins"), default="gx3")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--expected", default=REPORT_ORDER, metavar="LIST",
                       help=f"the rotations in the order they were done (default {REPORT_ORDER})")
    group.add_argument("--unguided", action="store_true", help="rotations in any order (no swap/sign check)")
    group.add_argument("--reference", choices=("phins",), help="compare the GX3 with the PHINS through the mount")
    parser.add_argument("--config", metavar="FILE", help="config with the mount (for --reference)")
    parser.add_argument("--plot", metavar="PNG", help="write the axis-check figure (report Fig. 1.2)")
    parser.add_argument("--json", metavar="OUT", help="write the verdicts as JSON")


def sensor_rates(arrays, sensor: str):
    """(t (N,) s, ω (N, 3) rad/s) of the sensor in its own frame; PHINS rates from attitude if needed."""
    from acq.errors import LogFileError
    from calib import frames
    from calib.rates import rates_from_attitude

    if sensor == "gx3":
        if arrays.gx3 is None:
            raise LogFileError(f"{arrays.path}: no GX3 samples in /gx3/raw")
        return arrays.gx3.t_s, arrays.gx3.gyro_radps
    if arrays.phins is None:
        raise LogFileError(f"{arrays.path}: no PHINS attitude in /phins/raw")
    nav = arrays.phins
    if arrays.phins_has_rates:
        return nav.t_s, nav.rates_b_radps
    return rates_from_attitude(nav.t_s, frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad))


def _in_window(t, omega, span):
    if span is None:
        return t, omega
    keep = (t >= span[0]) & (t <= span[1])
    return t[keep], omega[keep]


def run(args) -> int:
    outputs = StagedOutputs(inputs=[args.log, args.config])
    json_path = outputs.add(args.json, "--json")
    plot_path = outputs.add(args.plot, "--plot", plot=True)

    from calib.config import load_config

    config = load_config(args.config) if args.reference else None

    from calib import frames
    from calib.axis_check import axis_check
    from polecal.commands.logwindow import absolute, log_start
    from polecal.progress import read_log

    arrays = read_log(args.log)
    span = absolute(arrays, args.window)
    t, omega = _in_window(*sensor_rates(arrays, args.sensor), span)
    expected, reference = None, None
    if args.reference:
        t_ref, omega_b = _in_window(*sensor_rates(arrays, "phins"), span)
        reference = (t_ref, frames.rotate(config.microstrain.q_b_to_mu, omega_b))
    elif not args.unguided:
        expected = [label.strip() for label in args.expected.split(",") if label.strip()]
    origin = (log_start(arrays), "the log start")
    result = axis_check(t, omega, expected=expected, reference=reference, sensor=args.sensor, time_origin=origin)
    with outputs:
        if json_path:
            outputs.write(json_path, write_json, result.to_dict())
        if plot_path:
            from calib.report_plots import plot_axis_check

            outputs.write(plot_path, lambda p: plot_axis_check(result, t, omega, p, time_origin=origin))
    print(result.summary_text())
    if args.plot:
        print(f"figure: {args.plot}")
    return 0 if result.passed else 1
