"""Allan deviation of a static GX3 log → angle and velocity random walk, bias instability, rate random walk.

Log the sensor at rest (hours for the bias terms), then: polecal allan static.mcap --plot allan.png.
The fitted densities are printed in the config's units; --write-config puts the worst axis of each
term into [microstrain.noise] of --config, where the fusion filters read their Q and R (report
eq. 3.21–3.29).
"""

from __future__ import annotations

import dataclasses
import math

from polecal.commands.logwindow import add_log_arguments
from polecal.outputs import StagedOutputs, check_output, write_json

HELP = "noise densities of a static GX3 log by Allan deviation"
GX3_NOISE_KEYS = ("gyro_white_radps_rthz", "gyro_bias_instability_radps", "gyro_bias_walk_radps2_rthz",
                  "accel_white_mps2_rthz", "accel_bias_instability_mps2", "accel_bias_walk_mps3_rthz")


def add_arguments(parser) -> None:
    add_log_arguments(parser)
    parser.add_argument("--plot", metavar="PNG", help="write the log-log Allan plot")
    parser.add_argument("--json", metavar="OUT", help="write the fitted terms as JSON")
    parser.add_argument("--config", metavar="CFG", help="config to update with --write-config")
    parser.add_argument("--write-config", action="store_true", help="write the fitted GX3 noise into --config")


def run(args) -> int:
    from acq.errors import PolecalError

    if args.write_config and not args.config:
        raise PolecalError("--write-config needs --config FILE (the file to update)")
    outputs = StagedOutputs(inputs=[args.log, args.config])
    plot_path = outputs.add(args.plot, "--plot", plot=True)
    json_path = outputs.add(args.json, "--json")
    if args.write_config:
        check_output(args.config, "--config")

    from calib.config import load_config, update_config_file

    config = load_config(args.config) if args.config else None

    import numpy as np

    from fusion.model.allan import allan_from_static, plot_allan
    from polecal.commands.logwindow import absolute, log_start
    from polecal.progress import read_log, working

    arrays = read_log(args.log)
    if arrays.gx3 is None:
        raise PolecalError(f"{args.log}: no GX3 samples in /gx3/raw")
    imu = arrays.gx3
    keep = np.ones(len(imu.t_s), bool)
    span = absolute(arrays, args.window)
    if span is not None:
        keep = (imu.t_s >= span[0]) & (imu.t_s <= span[1])
    t = imu.t_s[keep]
    if len(t) < 1000:
        raise PolecalError(f"{args.log}: {len(t)} GX3 samples in the window; an Allan analysis needs minutes")
    rate = 1.0 / float(np.median(np.diff(t)))
    with working("allan: Allan deviations and noise fits"):
        result = allan_from_static(imu.gyro_radps[keep], imu.accel_mps2[keep], rate,
                                   start_s=float(t[0]) - log_start(arrays), origin="the log start")
    print(result.summary())
    noise = dataclasses.asdict(result.to_noise())
    gx3_terms = {k: v for k, v in noise.items() if k in GX3_NOISE_KEYS and math.isfinite(v) and v > 0}
    updated = config.replace("microstrain", noise=gx3_terms) if args.write_config else None
    with outputs:
        if plot_path:
            outputs.write(plot_path, lambda p: plot_allan(result, p))
        if json_path:
            outputs.write(json_path, write_json, {"rate_hz": rate, "samples": int(len(t)), "noise": gx3_terms})
        changed = update_config_file(args.config, updated) if updated is not None else None
    if args.plot:
        print(f"figure: {args.plot}")
    if changed is not None:
        print(f"written into {args.config}: {', '.join(changed) or 'no key changed'}")
    return 0
