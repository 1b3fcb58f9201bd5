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
ADV sample), /fusion/current_1s and /fusion/current_1min (averages with their uncertainty, bins
aligned to whole seconds/minutes), /fusion/events and /polecal/config. --csv writes the motion
per GX3 sample. --current-csv and --netcdf write the current product of fusion.product.export
(east/north/up with quality flags; NetCDF: one NetCDF-4 file holding the samples along an
unlimited time dimension and the 1 s and 1 min averages). --window T0:T1 is in seconds from the
log's first GX3 or PHINS sample, as in every command. Every output is checked before the work
starts and written under a temporary name beside it, renamed into place when the fusion has
succeeded: a failure leaves the files as they were. Ctrl-C (or SIGTERM) ends the input where the
fusion is, as if the log ended there: every file is closed at the same fused sample, valid, put
in place and named, and the exit status is 130; a second Ctrl-C stops at once and writes
nothing, as does a Ctrl-C before anything was fused; one after the whole log was read lets the
run finish its files (the filter holds its last minutes), exit 0. A run whose filter never
converged, or whose every current sample carries a quality flag, still exits 0 — its files are
complete and each sample says what it is worth — but the summary line and WARNING lines say so;
an error (exit 1) always means that nothing was written. A PHINS without body rates and specific
force (NMEA only) has them derived from its attitude and velocity.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

from polecal.commands.logwindow import add_log_arguments
from polecal.outputs import OutputError, StagedOutputs
from polecal.progress import Progress as ProgressLine
from polecal.stop import install_stop_signals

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
    """The fusion's progress line on stderr while it is a terminal (:class:`polecal.progress.Progress`: the
    fraction of the log time fused, samples fused and read, samples/s); always a one-line summary at the end."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.line = ProgressLine("fuse", stream=self.stream)
        self._started = time.perf_counter()

    def __call__(self, fraction: float, summary) -> None:
        rate = summary.gx3_samples / max(time.perf_counter() - self._started, 1e-9)
        self.line.update(fraction, f"{summary.gx3_samples:,} GX3 samples fused ({summary.gx3_read:,} read), "
                                   f"{rate:,.0f} samples/s")

    def done(self, summary, written) -> None:
        self.line.close()
        rate = summary.gx3_samples / max(summary.wall_s, 1e-9)
        events = ", ".join(f"{k} {v}" for k, v in sorted(summary.events.items())) or "none"
        warned = f"; {len(summary.warnings)} WARNING(S) below" if summary.warnings else ""
        self.stream.write(f"fused {summary.gx3_samples:,} GX3 samples ({summary.log_span_s:.1f} s of log), "
                          f"{summary.adv_samples:,} ADV samples, in {summary.wall_s:.1f} s "
                          f"({rate:,.0f} samples/s); events: {events}{warned} -> {', '.join(map(str, written))}\n")
        for note in summary.notes:
            self.stream.write(f"note: {note}\n")
        for warning in summary.warnings:
            self.stream.write(f"WARNING: {warning}\n")
        self.stream.flush()


def run(args) -> int:
    from polecal.campaign import route

    if (status := route(args, "fuse")) is not None:  # a campaign, or a usage error
        return status
    if args.netcdf is not None and Path(args.netcdf).suffix != ".nc":
        raise OutputError(f"--netcdf {args.netcdf}: the file name must end in .nc")
    outputs = StagedOutputs(inputs=[args.log, args.config, args.calib])
    out = outputs.add(args.out, "--out")
    csv = outputs.add(args.csv, "--csv")
    current_csv = outputs.add(args.current_csv, "--current-csv")
    netcdf = outputs.add(args.netcdf, "--netcdf")

    from calib.config import load_config

    config = load_config(args.config)  # before the fusion's imports: a bad file is named at once

    from fusion.offline.fuse_log import fuse_log, load_alignment
    from fusion.offline.fused_log import CurrentExport

    alignment = load_alignment(args.calib) if args.calib else None
    progress = Progress()
    export = None
    if current_csv or netcdf:
        export = CurrentExport(current_csv, netcdf,
                               attrs={"source": f"polecal fuse {args.log}", "fusion_model": args.model})
    command = {"log": str(args.log), "calib": args.calib, "window": args.window}
    stop = threading.Event()
    restore_signals = install_stop_signals(stop, again_interrupts=True)  # polecal.stop; until the files are in place
    nothing_fused = False
    restore_calm = None
    try:
        with outputs:
            summary = fuse_log(args.log, out, config=config, alignment=alignment, model=args.model,
                               smooth=not args.no_smooth, span=args.window, csv=csv, export=export,
                               progress=progress, run_config={"command": command}, stop=stop)
            nothing_fused = summary.interrupted and summary.gx3_samples == 0
            if nothing_fused:
                raise KeyboardInterrupt  # no file is worth putting in place of what may be there
            restore_calm = install_stop_signals(stop)  # renaming the files into place: no Ctrl-C cuts it
    except KeyboardInterrupt:
        progress.line.close()
        print(f"polecal fuse: interrupted {'before anything was fused' if nothing_fused else 'again'}; "
              "no file written, existing ones left as they were", file=sys.stderr)
        return 130
    finally:
        if restore_calm is not None:
            restore_calm()
        restore_signals()
        progress.line.close()  # an error message starts on a clean line
    progress.done(summary, outputs.written)
    for option, target in outputs.unwritten:
        print(f"note: {option} {target} not written: nothing to put in it"
              + (f" ({target} is left as it was, from an earlier run)" if target.exists() else "")
              + (" before the interruption" if summary.interrupted else " (see the notes above)"), file=sys.stderr)
    if summary.interrupted:
        print(f"polecal fuse: interrupted; every file holds the same {summary.log_span_s:.1f} s of "
              f"fused log, each valid: {', '.join(map(str, outputs.written))}", file=sys.stderr)
        return 130
    if stop.is_set():
        print("note: Ctrl-C came after the whole log was read: the files are complete", file=sys.stderr)
    return 0
