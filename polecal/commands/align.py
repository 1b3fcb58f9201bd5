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

import json
import math
from datetime import UTC, datetime

from polecal.commands.logwindow import add_log_arguments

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


def run(args) -> int:
    return {"coarse": run_coarse, "fine": run_fine}[args.align_command](args)


def _gx3_phins(arrays):
    from acq.errors import LogFileError

    if arrays.gx3 is None or arrays.phins is None:
        raise LogFileError(f"{arrays.path}: alignment needs both /gx3/raw and /phins/raw")
    return arrays.gx3, arrays.phins


def run_coarse(args) -> int:
    import numpy as np

    from acq.errors import PolecalError
    from acq.log_arrays import load_log_arrays
    from calib import frames
    from calib.coarse_align import angle_between_deg, coarse_from_ahrs, coarse_from_config, resample_attitude
    from calib.config import load_config
    from polecal.commands.logwindow import absolute

    config = load_config(args.config)
    arrays = load_log_arrays(args.log)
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
    if args.json:
        out = {"q_b_to_mu_config": q_config.tolist(), "angle_deg": angle, **result.to_dict()}
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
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
    import numpy as np

    from acq.log_arrays import load_log_arrays
    from calib import frames
    from calib.config import dump_config, load_config
    from polecal.fine_run import accepted_config, solve_fine_arrays

    config = load_config(args.config)
    if args.write_config and not args.config:
        from acq.errors import PolecalError

        raise PolecalError("--write-config needs --config FILE (the file to update)")
    arrays = load_log_arrays(args.log)
    imu, nav = _gx3_phins(arrays)
    result = solve_fine_arrays(arrays, config, args.window, estimate_time=not args.no_time)
    out = result.to_json_dict()
    with open(args.json, "w") as fh:
        json.dump(out, fh, indent=2)
    sigma = out["sigma"]
    print(f"fine alignment: {result.message}")
    print(f"  q_b_to_mu = {np.round(result.q_b_to_mu, 8).tolist()}  "
          f"(1σ {np.round(sigma['rotation_mrad'], 3).tolist()} mrad; {result.angle_from_coarse_deg:.3f}° from coarse)")
    print(f"  gyro bias = {np.array2string(result.gyro_bias_radps, precision=6)} rad/s "
          f"(1σ {np.array2string(np.asarray(sigma['gyro_bias_radps']), precision=2)})")
    print(f"  time offset = {result.time_offset_s * 1e3:.3f} ms (1σ {sigma['time_offset_s'] * 1e3:.3f}), "
          f"clock skew = {result.clock_skew_ppm:+.2f} ppm (1σ {sigma['clock_skew_ppm']:.2f})")
    print(f"  residual RMS {math.degrees(result.residual_rms_radps):.4f} °/s over {result.samples_used} intervals"
          f" → {args.json}")
    print(f"  {_residual_model_words(result)}")
    if args.plot:
        from calib.report_plots import plot_fine_align

        q_b_to_w = frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad)
        plot_fine_align(result, imu.t_s, imu.gyro_radps, nav.t_s, q_b_to_w, args.plot)
        print(f"  figure: {args.plot}")
    if args.write_config:
        when = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
        updated = accepted_config(config, result, f"polecal align fine {args.log} on {when}")
        with open(args.config, "w") as fh:
            fh.write(dump_config(updated))
        print(f"  written into {args.config}")
    return 0
