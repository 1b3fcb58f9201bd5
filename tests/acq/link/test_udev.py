"""udev rules: template syntax (udevadm verify where available, else the udev(7) check), policy, install.

The known-bad lines and messages are those `udevadm verify` (systemd 254–257) gives for the
same mistakes (research notes, ecosystem §5): "Invalid operator for ATTRS." for ``=`` on a
match key, "Invalid key 'SYMLNK'.", "Invalid operator for MODE." for ``==``, "a comma between
tokens is expected.", "stray trailing comma.".
"""

from __future__ import annotations

import os
import stat

import pytest

import polecal.cli
from acq.link import udev_rules
from acq.link.udev_rules import (
    UdevError,
    check_rules,
    check_serial,
    default_template_path,
    parse_rules,
    render_rules,
    udevadm_can_verify,
    verify_rules,
)

TEMPLATE = default_template_path().read_text()
SERIALS = {"gx3": "0000__6251.12345", "phins": "A12345BC", "adv": "FTX9Q2"}


def main(argv):
    """``polecal.cli.main`` with this module's commands registered (until cli.py lists them)."""
    saved = polecal.cli.COMMANDS
    polecal.cli.COMMANDS = {"recover": "polecal.commands.recover", "udev": "polecal.commands.udev"}
    try:
        return polecal.cli.main(argv)
    finally:
        polecal.cli.COMMANDS = saved


def test_template_syntax():
    assert check_rules(TEMPLATE, allow_placeholders=True) == []
    checker, problems = verify_rules(TEMPLATE, allow_placeholders=True)
    assert problems == [], checker


@pytest.mark.skipif(not udevadm_can_verify(), reason="installed udev has no `udevadm verify` (systemd < 254)")
def test_rendered_rules_pass_udevadm_verify():
    checker, problems = verify_rules(render_rules(TEMPLATE, SERIALS))
    assert checker == "udevadm verify" and problems == []
    bad = 'SUBSYSTEM=="tty", ATTRS{idVendor}="0403", MODE="0660", GROUP="dialout"\n'
    checker, problems = verify_rules(bad)
    assert any(p.startswith("udevadm verify:") for p in problems)


def test_template_covers_the_usb_ids_of_every_device():
    rules, _ = parse_rules(TEMPLATE)
    ids = {role: {udev_rules._usb_id(r) for r in rules if r.role == role} for role in ("gx3", "phins", "adv")}
    assert {"199b:3065", "199b:3d65", "0483:5740", "10c4:ea60", "0403:6001"} <= ids["gx3"]  # gx3.md §4
    assert {"10c4:ea60", "0403:6001"} <= ids["phins"] and {"10c4:ea60", "0403:6001"} <= ids["adv"]
    for rule in rules:
        assert rule.get("SUBSYSTEM").value == "tty"
        assert rule.get("ATTRS", "serial").value == f"@{rule.role.upper()}_SERIAL@"
        assert rule.get("SYMLINK").op == "+=" and rule.get("SYMLINK").value == f"polecal/{rule.role}"
        assert (rule.get("MODE").value, rule.get("GROUP").value) == ("0660", "dialout")
    modes = [t.value for r in rules for t in r.tokens if t.key == "MODE"]
    assert len(modes) == len(rules) and set(modes) == {"0660"}  # never 0666


def test_render_fills_serials_and_comments_out_the_rest():
    text = render_rules(TEMPLATE, {"gx3": "G1", "phins": "P2"}, {"phins": {"0403:6001"}})
    assert check_rules(text) == []
    rules, _ = parse_rules(text)
    active = {(r.role, udev_rules._usb_id(r), r.get("ATTRS", "serial").value) for r in rules}
    assert ("phins", "0403:6001", "P2") in active and ("phins", "10c4:ea60", "P2") not in active
    assert {r for r in active if r[0] == "gx3"} == {("gx3", i, "G1") for i in
                                                    ("199b:3065", "199b:3d65", "0483:5740", "10c4:ea60",
                                                     "0403:6001")}
    assert not any(r[0] == "adv" for r in active)
    assert "#(no --adv-serial) SUBSYSTEM==" in text and "#(10c4:ea60 not chosen)" in text


@pytest.mark.parametrize("serial", ["", "A 1", 'A"1', "A'1", "A*", "A?", "[A]", "A|B", "A\\1", "A,B", "Ä1",
                                    "x" * 127])
def test_bad_serials_are_rejected(serial):
    with pytest.raises(UdevError, match="bad --gx3-serial"):
        check_serial(serial, "gx3")
    with pytest.raises(UdevError):
        render_rules(TEMPLATE, {"gx3": serial, "phins": "P1"})


@pytest.mark.parametrize("serial", ["A12345BC", "0001", "FT5Z6A.1:2-3", "0000__6251.12345", "x" * 126])
def test_good_serials(serial):
    assert check_serial(serial, "phins") == serial


def test_render_errors():
    with pytest.raises(UdevError, match="unknown device role dvl"):
        render_rules(TEMPLATE, {"dvl": "X1"})
    with pytest.raises(UdevError, match="bad USB id"):
        render_rules(TEMPLATE, {"gx3": "X1"}, {"gx3": {"199B3065"}})
    with pytest.raises(UdevError, match="no phins rule for USB id 199b:3065"):
        render_rules(TEMPLATE, {"phins": "X1"}, {"phins": {"199b:3065"}})
    with pytest.raises(UdevError, match="template .* is invalid"):
        render_rules(TEMPLATE + 'SYMLNK+="x"\n', {"gx3": "X1"})
    with pytest.raises(UdevError, match="--gx3-serial and --adv-serial are both 'X1'"):
        render_rules(TEMPLATE, {"gx3": "X1", "phins": "P2", "adv": "X1"})


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n  # and another\n"])
def test_a_file_without_rules_is_a_problem(text):
    assert any("holds no rules" in p for p in check_rules(text))


GOOD_LINES = [  # udev(7) style rules that must pass the syntax check
    'KERNEL=="sd*", SUBSYSTEMS=="scsi", ATTRS{model}=="*ST3120827AS*", SYMLINK+="my_disk"',
    'SUBSYSTEM=="net", ACTION=="add", DRIVERS=="?*", ATTR{address}=="00:11:22:33:44:55", NAME="eth0"',
    'ENV{ID_SERIAL}=="xyz", RUN+="/bin/true", TAG+="uaccess", OPTIONS+="last_rule"',
    'IMPORT{builtin}="usb_id", GOTO="polecal_end"',
    'LABEL="polecal_end"',
    'TEST=="/sys/x", ENV{X}:="1", SYMLINK-="old", OWNER="root", MODE:="0640"',
    'SUBSYSTEM=="tty", \\\n  ATTRS{idVendor}=="0403", MODE="0660"',
    'KERNEL!="ttyUSB[0-9]*", RUN{program}+="/bin/echo e\\"x\\"", NAME=="x"',
]


@pytest.mark.parametrize("line", GOOD_LINES)
def test_valid_udev_syntax_passes(line):
    assert parse_rules(line + "\n")[1] == []


BAD_LINES = [
    ('SUBSYSTEM=="tty", ATTRS{idVendor}="0403"', "invalid operator '=' for ATTRS"),
    ('SUBSYSTEM=="tty", SYMLNK+="polecal/gx3"', "invalid key 'SYMLNK'"),
    ('SUBSYSTEM=="tty", MODE=="0660"', "invalid operator '==' for MODE"),
    ('SUBSYSTEM=="tty" ATTRS{idVendor}=="0403"', "a comma between tokens is expected"),
    ('SUBSYSTEM=="tty", ATTRS{idVendor}=="0403",', "stray trailing comma"),
    ('SUBSYSTEM=="tty", GROUP+="dialout"', "invalid operator '+=' for GROUP"),
    ('SUBSYSTEM=="tty", ENV="x"', "ENV needs an attribute"),
    ('SUBSYSTEM{x}=="tty"', "SUBSYSTEM takes no attribute"),
    ('SUBSYSTEM=="tty", MODE="rw"', "not an octal mode"),
    ('SUBSYSTEM=="tty", SYMLINK+=polecal', "cannot parse"),
    ('SUBSYSTEM=="tty", KERNEL=="tty*", MODE="0666"', "MODE=0666 lets every user open the port"),
    ('SUBSYSTEM=="tty", MODE="0664"', "lets every user"),
    ('SUBSYSTEM=="tty", ATTRS{serial}=="A1", SYMLINK+="polecal/gx3", MODE="0600", GROUP="dialout"',
     'must set MODE="0660"'),
    ('SUBSYSTEM=="tty", ATTRS{serial}=="A1", SYMLINK+="polecal/gx3", MODE="0660"',
     'must set GROUP="dialout"'),
    ('SUBSYSTEM=="tty", SYMLINK+="polecal/gx3", MODE="0660", GROUP="dialout"', "must match ATTRS{serial}"),
    ('SUBSYSTEM=="tty", ATTRS{serial}=="@GX3_SERIAL@", SYMLINK+="polecal/gx3", MODE="0660", GROUP="dialout"',
     "placeholder"),
]


@pytest.mark.parametrize(("line", "problem"), BAD_LINES)
def test_bad_rules_are_reported_with_their_line(line, problem):
    problems = check_rules("# comment\n\n" + line + "\n")
    assert any(problem in p and p.startswith("line 3:") for p in problems), problems


def test_cli_dry_run_prints_checked_rules(capsys):
    assert main(["udev", "install", "--gx3-serial", "G1", "--phins-serial", "P2", "--adv-serial", "A3",
                 "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert 'ATTRS{serial}=="G1", SYMLINK+="polecal/gx3", MODE="0660", GROUP="dialout"' in out
    assert 'ATTRS{serial}=="A3", SYMLINK+="polecal/adv"' in out
    assert "udevadm control --reload-rules" in out and "udevadm trigger" in out
    assert check_rules(out) == []


@pytest.mark.parametrize("serial", ["A 1", 'A"1', "*"])
def test_cli_rejects_a_bad_serial(capsys, serial):
    assert main(["udev", "install", "--gx3-serial", serial, "--phins-serial", "P2", "--dry-run"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("polecal udev install: error: bad --gx3-serial") and len(err.splitlines()) == 1


def test_cli_install_writes_the_file_and_reloads_udev(tmp_path, monkeypatch, capsys):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    calls = tmp_path / "calls.txt"
    fake = bin_dir / "udevadm"
    fake.write_text(f'#!/bin/sh\n[ "$1" = verify ] && exit 1\necho "$@" >> {calls}\n')
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    dest = tmp_path / "rules.d" / "99-polecal.rules"
    dest.parent.mkdir()
    assert main(["udev", "install", "--gx3-serial", "G1", "--phins-serial", "P2",
                 "--vendor", "phins=0403:6001", "--dest", str(dest)]) == 0
    text = dest.read_text()
    assert check_rules(text) == [] and 'ATTRS{serial}=="P2"' in text
    assert stat.S_IMODE(dest.stat().st_mode) == 0o644
    assert calls.read_text().splitlines() == ["control --reload-rules", "trigger --subsystem-match=tty"]
    assert "/dev/polecal/gx3" in capsys.readouterr().out
    assert not [p for p in dest.parent.iterdir() if p.name != dest.name]  # no temporary left behind

    fake.write_text('#!/bin/sh\n[ "$1" = verify ] && exit 1\n'
                    'echo "Failed to send reload request" >&2; exit 1\n')
    assert main(["udev", "install", "--gx3-serial", "G1", "--phins-serial", "P2", "--dest", str(dest)]) == 1
    assert "Failed to send reload request" in capsys.readouterr().err

    assert main(["udev", "install", "--gx3-serial", "G1", "--phins-serial", "P2",
                 "--dest", str(tmp_path / "missing" / "x.rules")]) == 1
    assert "cannot write" in capsys.readouterr().err


def test_cli_install_without_udevadm(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PATH", str(tmp_path))
    dest = tmp_path / "99-polecal.rules"
    assert main(["udev", "install", "--gx3-serial", "G1", "--phins-serial", "P2", "--dest", str(dest)]) == 1
    assert "udevadm not found" in capsys.readouterr().err and not dest.exists()


def test_cli_check(tmp_path, capsys):
    assert main(["udev", "check"]) == 0
    assert "OK" in capsys.readouterr().out
    bad = tmp_path / "bad.rules"
    bad.write_text('SUBSYSTEM=="tty", MODE="0666"\n')
    assert main(["udev", "check", str(bad)]) == 1
    assert "MODE=0666" in capsys.readouterr().out
    assert main(["udev", "check", str(tmp_path / "none.rules")]) == 1
    assert main(["udev", "--help"]) == 0
    assert main(["udev", "install", "--help"]) == 0
    assert main(["udev"]) == 2


def test_cli_check_of_an_empty_file_says_it_holds_no_rules(tmp_path, capsys):
    empty = tmp_path / "empty.rules"
    empty.write_text("")
    assert main(["udev", "check", str(empty)]) == 1
    out = capsys.readouterr().out
    assert "holds no rules" in out and "OK" not in out
