"""Argument types shared by subcommands: they turn a bad value into a usage error (exit 2)."""

from __future__ import annotations

import argparse
import math


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def non_negative_float(text: str) -> float:
    """argparse type: a finite number ≥ 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value < 0.0:
        raise argparse.ArgumentTypeError(f"must be a finite number ≥ 0, got {text!r}")
    return value


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def positive_int(text: str) -> int:
    """argparse type: an integer ≥ 1."""
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be ≥ 1, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    """argparse type: an integer ≥ 0."""
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be ≥ 0, got {text!r}")
    return value


def baud(text: str) -> int | str:
    """argparse type: a baud rate in bit/s, or ``auto`` to detect it."""
    if text == "auto":
        return text
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"baud must be a number or 'auto', got {text!r}") from None
    if not 1200 <= value <= 4_000_000:
        raise argparse.ArgumentTypeError(f"baud out of range: {text!r}")
    return value


def add_device_arguments(parser: argparse.ArgumentParser, *, required: bool = False) -> None:
    """The device options shared by ``log``, ``deck`` and friends (STYLE.md item 7)."""
    group = parser.add_argument_group("devices (a path such as /dev/polecal/gx3, or a pyserial URL)")
    group.add_argument("--gx3", metavar="PORT", required=required, help="the MicroStrain GX3 port")
    group.add_argument("--phins", metavar="PORT", action="append", default=[], required=required,
                       help="a PHINS port (repeat for more than one: logged as phins, phins2, …)")
    group.add_argument("--adv", metavar="PORT", help="the Nortek Vector ADV port (listen only)")
    group.add_argument("--gx3-baud", type=baud, default=None, metavar="BAUD",
                       help="GX3 speed in bit/s or 'auto' (default: the config's microstrain.baud)")
    group.add_argument("--phins-baud", type=baud, default=None, metavar="BAUD",
                       help="PHINS speed in bit/s or 'auto' (default: the config's phins.baud)")
    group.add_argument("--adv-baud", type=baud, default=None, metavar="BAUD",
                       help="ADV speed in bit/s or 'auto' (default: the config's adv.baud)")
    group.add_argument("--adv-rate", type=positive_float, default=None, metavar="HZ",
                       help="ADV sampling rate until its user configuration is seen (default: adv.sample_rate_hz)")
    group.add_argument("--adv-coord", choices=("xyz", "beam", "enu"), default=None,
                       help="ADV velocity coordinates until its user configuration is seen (default: adv.coord_system)")
    group.add_argument("--gx3-protocol", choices=("auto", "gx3", "mip"), default="auto",
                       help="GX3 protocol: single-byte (gx3), MIP, or detect (default)")
    group.add_argument("--phins-protocol", choices=("nmea", "stdbin", "both"), default=None,
                       help="what the PHINS port carries (default: the config's phins.protocol)")
    group.add_argument("--no-configure", action="store_true",
                       help="attach to a GX3 already streaming without sending it a byte")
