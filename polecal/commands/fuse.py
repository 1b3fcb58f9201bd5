"""Fuse a recorded dive: the pole's motion relative to the vehicle, and the ocean current at the ADV.

polecal fuse LOG --config CFG [--calib ALIGN.json] [--model seed|full] [--no-smooth]
             --out FUSED.mcap [--csv OUT.csv] [--current-csv CUR.csv] [--netcdf CUR.nc] [--window T0:T1]

Reads only the raw channels of LOG (/gx3/raw, /phins/raw and, if present, /adv/raw), a few
minutes at a time, so a 12-hour dive needs no more memory than a short one. The GX3 is placed
with --calib (the JSON of `polecal align fine`: mount, gyro bias, time offset, clock skew), or
else the mount and [calibration] section of the config. The filter runs forward with a
fixed-lag RTS smoother (300 s; --no-smooth: forward filter only).

FUSED.mcap holds /fusion/motion (one message per GX3 sample: dv_b_mps, v_mu_ned_mps,
v_adv_ned_mps, sigma_dv_b_mps, gyro_bias_radps, accel_bias_mps2, …), /fusion/current (one per
ADV sample), /fusion/current_1s and /fusion/current_1min (averages with their uncertainty,
bins aligned to whole seconds/minutes), /fusion/events and /polecal/config. --csv writes the
motion per GX3 sample. --current-csv and --netcdf write the current product of fusion.export
(east/north/up with quality flags; NetCDF: OUT.nc with the 1 s and 1 min averages and
OUT.samples.NNNN.nc with the samples, one file per batch of results: about 22 min of log
with the smoother). --window T0:T1 is in seconds from the log's first message. Ctrl-C leaves
a valid FUSED.mcap holding what was fused so far. The PHINS must send Std Bin (body rates and
specific force).
"""

from __future__ import annotations

import sys
import time

from polecal.commands.logwindow import add_log_arguments

HELP = "fuse a log: pole motion (Δv) and ocean current, written to MCAP / CSV"


def add_arguments(parser) -> None:
    add_log_arguments(parser)
    parser.add_argument("--config", metavar="CFG", help="geometry/sensor config TOML (default: the built-in one)")
    parser.add_argument("--calib", metavar="ALIGN.json", help="fine-alignment result (polecal align fine --json)")
    parser.add_argument("--model", choices=("full", "seed"), default="full",
                        help="filter model (default full; seed: the report's 9-state filter, fixed)")
    parser.add_argument("--no-smooth", action="store_true", help="forward filter only (no fixed-lag smoother)")
    parser.add_argument("--out", required=True, metavar="FUSED.mcap", help="output MCAP log (overwritten)")
    parser.add_argument("--csv", metavar="OUT.csv", help="also write the motion per GX3 sample as CSV")
    parser.add_argument("--current-csv", metavar="OUT.csv", help="write the current per ADV sample as CSV")
    parser.add_argument("--netcdf", metavar="OUT.nc", help="write the current as NetCDF (CF conventions)")
    from polecal.campaign import extend_parser  # several logs at once (polecal.campaign)

    extend_parser(parser, "fuse")


class Progress:
    """A progress line on ``stream`` (default stderr) when it is a terminal (percentage of log time, samples/s);
    always a one-line summary at the end."""

    def __init__(self, stream=None, min_interval_s: float = 0.2):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.min_interval_s = min_interval_s
        self._started = time.perf_counter()
        self._last = -1e9

    def __call__(self, fraction: float, summary) -> None:
        now = time.perf_counter()
        if not self.tty or (now - self._last < self.min_interval_s and fraction < 1.0):
            return
        self._last = now
        rate = summary.gx3_read / max(now - self._started, 1e-9)
        bar = "#" * int(30 * fraction)
        self.stream.write(f"\rfuse [{bar:<30}] {100 * fraction:5.1f} %  {summary.gx3_read:,} samples read, "
                          f"{summary.gx3_samples:,} fused  {rate:,.0f} samples/s")
        self.stream.flush()

    def done(self, summary, out) -> None:
        if self.tty:
            self.stream.write("\n")
        rate = summary.gx3_samples / max(summary.wall_s, 1e-9)
        events = ", ".join(f"{k} {v}" for k, v in sorted(summary.events.items())) or "none"
        self.stream.write(f"fused {summary.gx3_samples:,} GX3 samples ({summary.log_span_s:.1f} s of log), "
                          f"{summary.adv_samples:,} ADV samples, in {summary.wall_s:.1f} s "
                          f"({rate:,.0f} samples/s); events: {events} -> {out}\n")
        for note in summary.notes:
            self.stream.write(f"note: {note}\n")
        self.stream.flush()


def run(args) -> int:
    from polecal.campaign import route

    if (status := route(args, "fuse")) is not None:  # a campaign, or a usage error
        return status
    from calib.config import load_config
    from fusion.fuse_log import fuse_log, load_alignment
    from fusion.fused_log import CurrentExport

    config = load_config(args.config)
    alignment = load_alignment(args.calib) if args.calib else None
    progress = Progress()
    export = None
    if args.current_csv or args.netcdf:
        export = CurrentExport(args.current_csv, args.netcdf,
                               attrs={"source": f"polecal fuse {args.log}", "fusion_model": args.model})
    command = {"log": str(args.log), "calib": args.calib, "window": args.window}
    summary = fuse_log(args.log, args.out, config=config, alignment=alignment, model=args.model,
                       smooth=not args.no_smooth, span=args.window, csv=args.csv, export=export,
                       progress=progress, run_config={"command": command})
    progress.done(summary, args.out)
    return 0
