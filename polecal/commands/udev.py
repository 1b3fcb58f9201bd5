"""Install or check the udev rules that give the sensors stable names.

``polecal udev install`` fills the serial numbers of the USB serial ports into
udev/99-polecal.rules.template (find one with ``udevadm info -a -n /dev/ttyUSB0 | grep serial``),
checks the result (``udevadm verify`` where the installed udev has it, and polecal's own check
of keys, operators, MODE 0660 and GROUP dialout), writes /etc/udev/rules.d/99-polecal.rules
and runs ``udevadm control --reload-rules`` and ``udevadm trigger``. The devices then appear
as /dev/polecal/gx3, /dev/polecal/phins and /dev/polecal/adv for members of group dialout.
``--dry-run`` prints the rules and the commands instead. ``polecal udev check [FILE]`` checks
a rules file (default: the template).
"""

from __future__ import annotations

import argparse
import sys

HELP = "install or check the udev rules for stable /dev/polecal/* device names"


def _usb_id(text: str) -> tuple[str, str]:
    role, sep, usb_id = text.partition("=")
    if not sep or not role or not usb_id:
        raise argparse.ArgumentTypeError(f"expected ROLE=VID:PID (e.g. phins=0403:6001), got {text!r}")
    return role, usb_id.lower()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from acq.link.udev_rules import DEFAULT_DEST  # light: no heavy dependencies

    sub = parser.add_subparsers(dest="udev_command", metavar="ACTION", required=True)
    install = sub.add_parser("install", help="fill in serial numbers, write the rules, reload udev",
                             description="Fill the serial numbers into the template, check, write the "
                             "rules file and reload udev.")
    install.add_argument("--gx3-serial", metavar="S", required=True,
                         help="USB serial number of the GX3 port")
    install.add_argument("--phins-serial", metavar="S", required=True,
                         help="USB serial number of the PHINS port")
    install.add_argument("--adv-serial", metavar="S", help="USB serial number of the ADV port (optional)")
    install.add_argument("--vendor", metavar="ROLE=VID:PID", type=_usb_id, action="append", default=[],
                         help="keep only this USB id for ROLE (repeatable), e.g. phins=0403:6001; "
                         "default: every id of the template")
    install.add_argument("--template", metavar="PATH",
                         help="rules template (default: udev/99-polecal.rules.template)")
    install.add_argument("--dest", metavar="PATH", default=str(DEFAULT_DEST),
                         help=f"rules file (default: {DEFAULT_DEST})")
    install.add_argument("--dry-run", action="store_true",
                         help="print the rules and commands, change nothing")
    check = sub.add_parser("check", help="check a rules file (syntax, MODE 0660, GROUP dialout)",
                           description="Check a udev rules file: udevadm verify where available, and "
                           "polecal's check of keys, operators and access policy.")
    check.add_argument("file", metavar="FILE", nargs="?", help="rules file (default: the template)")


def run(args: argparse.Namespace) -> int:
    from acq.link import udev_rules

    if args.udev_command == "check":
        return _check(args, udev_rules)
    template_path = args.template or udev_rules.default_template_path()
    template = _read(template_path, udev_rules)
    serials = {role: value for role, value in (("gx3", args.gx3_serial), ("phins", args.phins_serial),
                                                ("adv", args.adv_serial)) if value is not None}
    usb_ids: dict[str, set[str]] = {}
    for role, usb_id in args.vendor:
        usb_ids.setdefault(role, set()).add(usb_id)
    text = udev_rules.render_rules(template, serials, usb_ids, source=str(template_path))
    checker, problems = udev_rules.verify_rules(text)
    if problems:
        raise udev_rules.UdevError(f"generated rules fail {checker}: " + "; ".join(problems))
    if args.dry_run:
        sys.stdout.write(text)
        print(f"# checked with {checker}; would write {args.dest} and run:")
        for command in udev_rules.reload_commands():
            print("#   " + " ".join(command))
        return 0
    udev_rules.install_rules(text, args.dest)
    print(f"wrote {args.dest} (checked with {checker}) and reloaded udev: "
          + ", ".join(f"/dev/polecal/{role}" for role in serials))
    return 0


def _check(args: argparse.Namespace, udev_rules) -> int:
    path = args.file or udev_rules.default_template_path()
    checker, problems = udev_rules.verify_rules(_read(path, udev_rules),
                                                allow_placeholders=str(path).endswith(".template"))
    for problem in problems:
        print(f"{path}: {problem}")
    print(f"{path}: {'OK' if not problems else f'{len(problems)} problem(s)'} ({checker})")
    return 0 if not problems else 1


def _read(path, udev_rules) -> str:
    try:
        with open(path) as f:
            return f.read()
    except OSError as exc:
        raise udev_rules.UdevError(f"cannot read rules file {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise udev_rules.UdevError(f"{path}: not a udev rules file (byte 0x{exc.object[exc.start]:02x} at offset "
                                   f"{exc.start} is not UTF-8 text)") from None
