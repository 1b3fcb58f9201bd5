"""Decode a raw capture (or a polecal log's raw channels): one JSON object per frame on stdout.

Every object has "type" (protocol.message, e.g. gx3.accel_rate_mag_orient, nmea.PIXSE,ATITUD,
stdbin.nav, mip.imu) and "offset" (byte offset in its stream). IMU frames give accel_mps2 [3]
and gyro_radps [3] in the instrument frame, ticks and device_time_s where present; PHINS
frames give roll_rad (+ starboard down), pitch_rad (+ bow up), heading_rad (clockwise from
north), vel_ned_mps [3], lat_deg, lon_deg where present; every other decoded field follows
under the names of the decoders' tables (acq/*_table.py), then "raw": the values as sent.
A summary with frame counts, bad checksums and skipped bytes goes to stderr.
"""

from __future__ import annotations

import csv
import json
import sys

from acq.log.capture import PROTOCOLS
from polecal.progress import Progress

HELP = "decode a raw capture or log to JSON lines or CSV"


def add_arguments(parser) -> None:
    parser.add_argument("file", metavar="FILE", help="raw capture (bytes of one port) or polecal MCAP log")
    parser.add_argument("--protocol", choices=PROTOCOLS, default="auto",
                        help="gx3 (single-byte), mip, nmea, stdbin, phins (NMEA + Std Bin), or detect")
    parser.add_argument("--format", choices=("jsonl", "csv"), default="jsonl", help="output format")
    parser.add_argument("--device", metavar="NAME", help="for a log: the raw channel to decode (gx3, phins, …)")
    parser.add_argument("--no-raw", action="store_true", help="leave out the as-sent values")


def _record(source: str, frame, with_raw: bool, is_log: bool) -> dict:
    out = frame.message.to_dict()
    if not with_raw:
        out.pop("raw", None)
    out["offset"] = frame.offset
    if is_log:
        out["device"] = source
    return out


def _flat(record: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in record.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flat(value, name + "."))
        elif isinstance(value, list) and all(not isinstance(v, (list, dict)) for v in value):
            out.update({f"{name}.{i}": v for i, v in enumerate(value)})
        elif isinstance(value, list):
            out[name] = json.dumps(value)
        else:
            out[name] = value
    return out


def _shown(bar: Progress, capture, with_raw: bool = True):
    """The capture's records, the progress line following the bytes / messages read."""
    for n, (source, frame) in enumerate(capture.frames(), 1):
        yield _record(source, frame, with_raw, capture.is_log)
        bar.update(capture.fraction, f"{n:,} frames")


def run(args) -> int:
    from acq.log.capture import Capture

    capture = Capture(args.file, args.protocol, args.device)
    with Progress("decode") as bar:
        records = _shown(bar, capture, not args.no_raw)
        if args.format == "jsonl":
            write = sys.stdout.write
            for record in records:
                write(json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n")
        else:
            columns: dict[str, None] = {}
            bar.label = "decode (pass 1 of 2: columns)"
            for record in records:  # first pass: the union of columns, in first-seen order
                columns.update(dict.fromkeys(_flat(record)))
            writer = csv.DictWriter(sys.stdout, fieldnames=list(columns), restval="", lineterminator="\n")
            writer.writeheader()
            bar.label = "decode (pass 2 of 2: rows)"
            for record in _shown(bar, capture, not args.no_raw):
                writer.writerow(_flat(record))
    total = 0
    for source, stats in capture.stats.items():
        total += stats.frame_count
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(stats.frames.items()))
        print(f"{args.file} [{source}]: {stats.frame_count} frames ({kinds}), {stats.bad_checksums} bad checksums, "
              f"{stats.skipped_bytes} skipped bytes of {stats.bytes_in}", file=sys.stderr)
    if total == 0:
        from acq.errors import ProtocolError

        raise ProtocolError(f"{args.file}: no valid frame found")
    return 0
