"""Align the GX3 to the PHINS: coarse (config or AHRS attitudes) or fine (rates, with time).

polecal align coarse LOG — the configured mount (report eq. 1.1), the AHRS-based mount from
the GX3's orientation output and the PHINS attitude (eq. 1.2; --no-heading for a steel vehicle
whose magnetometer heading cannot be trusted) and the angle between them.

polecal align fine LOG --config CFG --json OUT.json — mount rotation, GX3 gyro bias, time
offset (what must be added to GX3 times to align them with PHINS times) and clock skew, each
with its 1σ, from the rates of both sensors (closed form, then robust least squares). It
refuses, naming the axis, when the motion cannot determine the rotation. --write-config puts
the result into CFG.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime

from polecal.commands.logwindow import add_log_arguments
from polecal.outputs import StagedOutputs, check_output, write_json
from polecal.progress import read_log, working

HELP = "coarse and fine alignment of the GX3 to the PHINS"


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="align_command", metavar="{coarse,fine}", required=True)
    coarse = sub.add_parser("coarse", help="mount from the config and from both AHRS attitudes")
    add_log_arguments(coarse)
    coarse.add_argument("--config", metavar="FILE", help="geometry config (default: the built-in one)")
    coarse.add_argument("--no-heading", action="store_true",
                        help="use roll and pitch only (magnetometer heading not trusted)")
    coarse.add_argument("--json", metavar="OUT", help="write the result as JSON")
    fine = sub.add_parser("fine", help="mount, gyro bias, time offset and skew from the rates")
    add_log_arguments(fine)
    fine.add_argument("--config", metavar="CFG", help="geometry config (default: the built-in one)")
    fine.add_argument("--json", metavar="OUT", required=True, help="write the result as JSON")
    fine.add_argument("--plot", metavar="PNG", help="write the residual figure (report Fig. 1.1)")
    fine.add_argument("--write-config", action="store_true", help="write the result into --config")
    fine.add_argument("--no-time", action="store_true", help="do not estimate time offset and skew")
    from polecal.campaign import extend_parser  # several logs at once (polecal.campaign)

    extend_parser(fine, "align fine")


def run(args) -> int:
    return {"coarse": run_coarse, "fine": run_fine}[args.align_command](args)


def _gx3_phins(arrays):
    from acq.errors import LogFileError

    if arrays.gx3 is None or arrays.phins is None:
        raise LogFileError(f"{arrays.path}: alignment needs both /gx3/raw and /phins/raw")
    return arrays.gx3, arrays.phins


def run_coarse(args) -> int:
    outputs = StagedOutputs(inputs=[args.log, args.config])
    json_path = outputs.add(args.json, "--json")

    from calib.config import load_config

    config = load_config(args.config)

    import numpy as np

    from acq.errors import PolecalError
    from calib import frames
    from calib.coarse_align import angle_between_deg, coarse_from_ahrs, coarse_from_config, resample_attitude
    from polecal.commands.logwindow import absolute

    arrays = read_log(args.log, adv=None)
    imu, nav = _gx3_phins(arrays)
    if imu.q_mu_to_w is None:
        raise PolecalError(f"{args.log}: the GX3 frames carry no orientation (stream 0xCC or 0xC8 for eq. 1.2)")
    span = absolute(arrays, args.window)
    keep = (imu.t_s >= nav.t_s[0]) & (imu.t_s <= nav.t_s[-1])
    if span is not None:
        keep &= (imu.t_s >= span[0]) & (imu.t_s <= span[1])
    if keep.sum() < 10:
        raise PolecalError(f"{args.log}: fewer than 10 GX3 samples overlap the PHINS attitude in the window")
    q_b_to_w = resample_attitude(nav.t_s, frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad),
                                 imu.t_s[keep])
    q_config = coarse_from_config(config)
    result = coarse_from_ahrs(imu.q_mu_to_w[keep], q_b_to_w, heading_trusted=not args.no_heading,
                              q_b_to_mu_nominal=q_config)
    angle = angle_between_deg(q_config, result.q_b_to_mu)
    print(f"config mount (eq. 1.1):   q_b_to_mu = {np.round(q_config, 6).tolist()}")
    print(f"AHRS mount ({result.method}): q_b_to_mu = {np.round(result.q_b_to_mu, 6).tolist()}")
    print(f"angle between them: {angle:.3f}°   {result.message}")
    with outputs:
        if json_path:
            outputs.write(json_path, write_json,
                          {"q_b_to_mu_config": q_config.tolist(), "angle_deg": angle, **result.to_dict()})
    return 0


def _residual_model_words(result) -> str:
    """One line on how the fit weighted the residuals and what the pole's vibration was (DESIGN.md §5.9)."""
    if result.residual_model is None:
        return "residuals weighted as white noise per axis"
    band = result.flex
    if band is None:
        return "residuals weighted by their measured spectrum; no pole vibration above the noise"
    return (f"residuals weighted by their measured spectrum: pole flex {band['low_hz']:.2f}–{band['high_hz']:.2f} Hz "
            f"(peak {band['peak_hz']:.2f} Hz as seen through the PHINS intervals), ≈ "
            f"{math.degrees(band['tilt_rms_rad']):.3f}° RMS tilt, weighted down where it lies")


def run_fine(args) -> int:
    from polecal.campaign import route

    if (status := route(args, "align fine")) is not None:  # a campaign, or a usage error
        return status
    if args.write_config and not args.config:
        from acq.errors import PolecalError

        raise PolecalError("--write-config needs --config FILE (the file to update)")
    outputs = StagedOutputs(inputs=[args.log, args.config])
    json_path = outputs.add(args.json, "--json")
    plot_path = outputs.add(args.plot, "--plot", plot=True)
    if args.write_config:
        check_output(args.config, "--config")

    from calib.config import load_config, update_config_file

    config = load_config(args.config)

    import numpy as np

    from calib import frames
    from polecal.commands.logwindow import log_start
    from polecal.fine_run import accepted_config, solve_fine_arrays

    arrays = read_log(args.log, adv=None, orientation=False)  # the rates and attitudes are all it uses
    imu, nav = _gx3_phins(arrays)
    with working("align fine: solving for mount, gyro bias, time offset and skew"):
        result = solve_fine_arrays(arrays, config, args.window, estimate_time=not args.no_time)
    out = result.to_json_dict()
    updated = None
    if args.write_config:
        when = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
        updated = accepted_config(config, result, f"polecal align fine {args.log} on {when}")
    sigma = out["sigma"]
    print(f"fine alignment: {result.message}")
    print(f"  q_b_to_mu = {np.round(result.q_b_to_mu, 8).tolist()}  "
          f"(1σ {np.round(sigma['rotation_mrad'], 3).tolist()} mrad about b x, y, z; "
          f"{result.angle_from_coarse_deg:.3f}° from the configured mount)")
    print(f"  gyro bias = {np.array2string(result.gyro_bias_radps, precision=6)} rad/s "
          f"(1σ {np.array2string(np.asarray(sigma['gyro_bias_radps']), precision=2)} rad/s)")
    print(f"  time offset τ = {result.time_offset_s * 1e3:.3f} ms (1σ {sigma['time_offset_s'] * 1e3:.3f} ms): "
          f"add it to GX3 log times to get PHINS log times, at "
          f"{result.reference_epoch_s - log_start(arrays):.1f} s from the log start (where τ is best determined)")
    print(f"  clock skew = {result.clock_skew_ppm:+.2f} ppm (1σ {sigma['clock_skew_ppm']:.2f} ppm) of the GX3 log "
          f"clock against the PHINS log clock")
    print(f"  residual RMS {math.degrees(result.residual_rms_radps):.4f} °/s over {result.samples_used} intervals"
          f" → {args.json}")
    print(f"  {_residual_model_words(result)}")
    with outputs:
        outputs.write(json_path, write_json, out)
        if plot_path:
            from calib.report_plots import plot_fine_align

            q_b_to_w = frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad)
            outputs.write(plot_path, lambda p: plot_fine_align(result, imu.t_s, imu.gyro_radps, nav.t_s, q_b_to_w, p))
        changed = update_config_file(args.config, updated) if updated is not None else None
    if args.plot:
        print(f"  figure: {args.plot}")
    if changed is not None:
        print(f"  written into {args.config}: {', '.join(changed) or 'no key changed'}")
    return 0
