"""udev rules giving stable device names /dev/polecal/<role> (DESIGN.md §2, udev/README.md).

The rules come from one user-editable template, ``udev/99-polecal.rules.template``: one line
per (role, USB vendor:product id), each matching ``ATTRS{serial}=="@<ROLE>_SERIAL@"``.
:func:`render_rules` fills in the serial numbers and comments out the rules of a role given
none (or of USB ids not chosen); :func:`check_rules` checks a rules text against the rule
syntax of udev(7) (keys, ``{attribute}``, operators, quoting, commas) and polecal's policy
(MODE 0660 and GROUP dialout on every polecal rule, never a world-accessible mode, no
placeholder left); :func:`verify_rules` also runs ``udevadm verify`` where the installed
udev has it (systemd ≥ 254); :func:`install_rules` writes the file and reloads udev.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from acq.atomic_file import OutputError, publish
from acq.errors import PolecalError

__all__ = ["DEFAULT_DEST", "ROLES", "Rule", "Token", "UdevError", "check_rules", "check_serial",
           "default_template_path", "install_rules", "parse_rules", "render_rules", "udevadm_can_verify",
           "verify_rules"]

ROLES = ("gx3", "phins", "adv")
DEFAULT_DEST = Path("/etc/udev/rules.d/99-polecal.rules")
TEMPLATE_NAME = "99-polecal.rules.template"
MODE = "0660"
GROUP = "dialout"


class UdevError(PolecalError):
    """A udev rules file or template that is invalid, or that cannot be installed."""


# udev(7): which operators each key takes and whether it takes an {attribute}
# ("required", "optional" or "none"). Match operators ==, !=; assignments =, +=, -=, :=.
_M = frozenset({"==", "!="})
_KEYS: dict[str, tuple[frozenset[str], str]] = {
    **{key: (_M, "none") for key in ("ACTION", "DEVPATH", "KERNEL", "KERNELS", "SUBSYSTEM", "SUBSYSTEMS",
                                     "DRIVER", "DRIVERS", "TAGS", "RESULT")},
    "ATTRS": (_M, "required"),
    "CONST": (_M, "required"),
    "TEST": (_M, "optional"),
    "PROGRAM": (_M | {"="}, "none"),
    "NAME": (_M | {"=", ":="}, "none"),
    "SYMLINK": (_M | {"=", "+=", "-=", ":="}, "none"),
    "TAG": (_M | {"=", "+=", "-=", ":="}, "none"),
    "ENV": (_M | {"=", "+=", ":="}, "required"),
    "ATTR": (_M | {"=", ":="}, "required"),
    "SYSCTL": (_M | {"=", ":="}, "required"),
    "IMPORT": (_M | {"="}, "required"),
    "OWNER": (frozenset({"=", ":="}), "none"),
    "GROUP": (frozenset({"=", ":="}), "none"),
    "MODE": (frozenset({"=", ":="}), "none"),
    "SECLABEL": (frozenset({"=", "+=", ":="}), "required"),
    "RUN": (frozenset({"=", "+=", ":="}), "optional"),
    "OPTIONS": (frozenset({"=", "+=", ":="}), "none"),
    "LABEL": (frozenset({"="}), "none"),
    "GOTO": (frozenset({"="}), "none"),
}
_TOKEN = re.compile(r'\s*(?P<key>[A-Za-z_]+)(?:\{(?P<attr>[^{}"]*)\})?\s*(?P<op>==|!=|\+=|-=|:=|=)\s*'
                    r'(?P<value>e?"(?:[^"\\]|\\.)*")\s*')
_PLACEHOLDER = re.compile(r"@([A-Z0-9_]+)@")
_SERIAL = re.compile(r"^[A-Za-z0-9._:-]{1,126}$")  # a USB string descriptor holds at most 126 characters
_USB_ID = re.compile(r"^[0-9a-f]{4}:[0-9a-f]{4}$")


@dataclass(frozen=True)
class Token:
    """``KEY{attr} op "value"`` of a rule (value without its quotes)."""

    key: str
    attr: str | None
    op: str
    value: str


@dataclass(frozen=True)
class Rule:
    """One rule: its (first) line number in the file and its tokens."""

    line: int
    tokens: tuple[Token, ...]

    def get(self, key: str, attr: str | None = None) -> Token | None:
        """The first token with ``key`` (and ``attr``), or None."""
        return next((t for t in self.tokens if t.key == key and t.attr == attr), None)

    @property
    def role(self) -> str | None:
        """The polecal role this rule names with ``SYMLINK+="polecal/<role>"``, if any."""
        for token in self.tokens:
            if token.key == "SYMLINK" and token.op != "-=" and token.value.startswith("polecal/"):
                return token.value[len("polecal/"):]
        return None


def _logical_lines(text: str) -> list[tuple[int, str]]:
    """(first line number, text) of each line, joining backslash continuations."""
    out: list[tuple[int, str]] = []
    pending, start = "", 0
    for number, line in enumerate(text.splitlines(), 1):
        if not pending:
            start = number
        if line.endswith("\\"):
            pending += line[:-1]
            continue
        out.append((start, pending + line))
        pending = ""
    if pending:
        out.append((start, pending))
    return out


def parse_rules(text: str) -> tuple[list[Rule], list[str]]:
    """Rules of a rules file and its syntax problems (``line N: …``), per udev(7)."""
    rules: list[Rule] = []
    problems: list[str] = []
    for number, line in _logical_lines(text):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        tokens: list[Token] = []
        pos, bad = 0, False
        while pos < len(line):
            match = _TOKEN.match(line, pos)
            if match is None:
                problems.append(f"line {number}: cannot parse {line[pos:].strip()[:40]!r} "
                                '(expected KEY op "value")')
                bad = True
                break
            tokens.append(_token(match, number, problems))
            pos = match.end()
            if pos < len(line):
                if line[pos] != ",":
                    problems.append(f"line {number}: a comma between tokens is expected before "
                                    f"{line[pos:].strip()[:20]!r}")
                    continue
                pos += 1
                if not line[pos:].strip():
                    problems.append(f"line {number}: stray trailing comma")
                    break
        if not bad:
            rules.append(Rule(number, tuple(tokens)))
    return rules, problems


def _token(match: re.Match, number: int, problems: list[str]) -> Token:
    key, attr, op, value = match.group("key", "attr", "op", "value")
    token = Token(key, attr, op, value[value.index('"') + 1:-1])
    spec = _KEYS.get(key)
    if spec is None:
        problems.append(f"line {number}: invalid key {key!r}")
        return token
    operators, attribute = spec
    if op not in operators:
        allowed = " ".join(sorted(operators))
        problems.append(f"line {number}: invalid operator {op!r} for {key} (allowed: {allowed})")
    if attribute == "required" and not attr:
        problems.append(f"line {number}: {key} needs an attribute, {key}{{…}}")
    elif attribute == "none" and attr is not None:
        problems.append(f"line {number}: {key} takes no attribute, got {key}{{{attr}}}")
    if key == "MODE" and not re.fullmatch(r"[0-7]{3,4}", token.value):
        problems.append(f"line {number}: MODE {token.value!r} is not an octal mode")
    return token


def check_rules(text: str, *, allow_placeholders: bool = False) -> list[str]:
    """Syntax (udev(7)) and polecal policy problems of a rules text; empty if it is fine. A text
    with no rule at all (empty, or only comments) is a problem: it would name no device."""
    rules, problems = parse_rules(text)
    if not rules and not problems:
        problems.append("holds no rules (empty, or only comments and blank lines): no device would get a name")
    for rule in rules:
        for token in rule.tokens:
            octal = token.key == "MODE" and re.fullmatch(r"[0-7]{3,4}", token.value)
            if octal and int(token.value, 8) & 0o007:
                problems.append(f"line {rule.line}: MODE={token.value} lets every user open the port; "
                                f"polecal rules use MODE={MODE} with GROUP={GROUP}")
            if not allow_placeholders and _PLACEHOLDER.search(token.value):
                problems.append(f"line {rule.line}: placeholder {token.value!r} is not filled in")
        if rule.role is not None:
            mode, group = rule.get("MODE"), rule.get("GROUP")
            if mode is None or mode.value != MODE:
                problems.append(f"line {rule.line}: the {rule.role} rule must set MODE=\"{MODE}\"")
            if group is None or group.value != GROUP:
                problems.append(f"line {rule.line}: the {rule.role} rule must set GROUP=\"{GROUP}\"")
            if rule.get("ATTRS", "serial") is None:
                problems.append(f"line {rule.line}: the {rule.role} rule must match ATTRS{{serial}}")
    return problems


def check_serial(serial: str, role: str) -> str:
    """``serial`` if it is a plausible USB serial number (letters, digits, ``. _ : -``)."""
    if not _SERIAL.match(serial):
        raise UdevError(f"bad --{role}-serial {serial!r}: a USB serial number is 1–126 letters, digits or "
                        "'._:-' (no spaces, quotes or glob characters)")
    return serial


def render_rules(template: str, serials: Mapping[str, str],
                 usb_ids: Mapping[str, set[str]] | None = None, source: str = TEMPLATE_NAME) -> str:
    """The template with ``@<ROLE>_SERIAL@`` replaced by ``serials[role]``.

    Rules of a role without a serial, or (when ``usb_ids[role]`` is given, "vvvv:pppp" ids)
    with another USB id, are commented out. The result must pass :func:`check_rules`.
    """
    unknown = set(serials) - set(ROLES) | set(usb_ids or {}) - set(ROLES)
    if unknown:
        raise UdevError(f"unknown device role {', '.join(sorted(unknown))} (roles: {', '.join(ROLES)})")
    for role, serial in serials.items():
        check_serial(serial, role)
    by_serial: dict[str, str] = {}
    for role, serial in serials.items():
        if serial in by_serial:
            raise UdevError(f"--{by_serial[serial]}-serial and --{role}-serial are both {serial!r}: each device "
                            "needs its own USB serial number (two rules matching one port would fight over it)")
        by_serial[serial] = role
    for role, ids in (usb_ids or {}).items():
        for usb_id in ids:
            if not _USB_ID.match(usb_id):
                raise UdevError(f"bad USB id {usb_id!r} for {role}: expected vvvv:pppp in lower-case hex")
    rules, problems = parse_rules(template)
    if problems:
        raise UdevError(f"template {source} is invalid: " + "; ".join(problems))
    by_line = {rule.line: rule for rule in rules}
    lines = template.splitlines()
    kept: dict[str, set[str]] = {role: set() for role in ROLES}
    for number, rule in by_line.items():
        role = rule.role
        if role is None:
            continue
        usb_id = _usb_id(rule)
        chosen = (usb_ids or {}).get(role)
        if role in serials and (chosen is None or usb_id in chosen):
            kept[role].add(usb_id)
            lines[number - 1] = lines[number - 1].replace(f"@{role.upper()}_SERIAL@", serials[role])
        else:
            why = f"no --{role}-serial" if role not in serials else f"{usb_id} not chosen"
            lines[number - 1] = f"#({why}) {lines[number - 1]}"
    for role, ids in (usb_ids or {}).items():
        missing = ids - kept[role]
        if missing:
            raise UdevError(f"template {source} has no {role} rule for USB id {', '.join(sorted(missing))}")
    text = f"# Generated by `polecal udev install` from {source}.\n" + "\n".join(lines) + "\n"
    problems = check_rules(text)
    if problems:
        raise UdevError("generated rules are invalid: " + "; ".join(problems))
    return text


def _usb_id(rule: Rule) -> str:
    vendor, product = rule.get("ATTRS", "idVendor"), rule.get("ATTRS", "idProduct")
    return f"{vendor.value if vendor else '?'}:{product.value if product else '?'}"


def default_template_path() -> Path:
    """``udev/99-polecal.rules.template``, shipped as package data of the ``udev`` package."""
    return Path(str(resources.files("udev").joinpath(TEMPLATE_NAME)))


def udevadm_can_verify() -> bool:
    """Whether this system's udevadm has ``verify`` (systemd ≥ 254)."""
    udevadm = shutil.which("udevadm")
    if udevadm is None:
        return False
    try:
        result = subprocess.run([udevadm, "verify", "--help"], capture_output=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return result.returncode == 0


def verify_rules(text: str, *, allow_placeholders: bool = False) -> tuple[str, list[str]]:
    """Check a rules text: (checker used, problems). ``udevadm verify`` where available, and always
    :func:`check_rules` (which also checks polecal's policy)."""
    problems = check_rules(text, allow_placeholders=allow_placeholders)
    if not udevadm_can_verify():
        return "python", problems
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "99-polecal.rules"
        path.write_text(text)
        result = subprocess.run(["udevadm", "verify", "--resolve-names=never", "--no-style", str(path)],
                                capture_output=True, text=True, timeout=30)
    if result.returncode != 0:
        problems += [f"udevadm verify: {line}" for line in (result.stderr or result.stdout).splitlines()
                     if line.strip()]
    return "udevadm verify", problems


def reload_commands() -> list[list[str]]:
    """The commands that make udev apply new rules to the serial ports present."""
    return [["udevadm", "control", "--reload-rules"], ["udevadm", "trigger", "--subsystem-match=tty"]]


def install_rules(text: str, dest: Path = DEFAULT_DEST,
                  run: Callable[..., subprocess.CompletedProcess] = subprocess.run) -> None:
    """Write ``text`` to ``dest`` (atomically, mode 0644), then reload udev and re-trigger tty devices."""
    if shutil.which("udevadm") is None:
        raise UdevError("udevadm not found: this system does not run udev (rules not written)")
    dest = Path(dest)
    try:
        fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=f".{dest.name}.")
    except PermissionError:
        raise UdevError(f"writing {dest} needs root: run `sudo polecal udev install …`") from None
    except OSError as exc:
        raise UdevError(f"cannot write {dest}: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        publish(tmp, dest, mode=0o644)  # fsync, rename, fsync of the folder
    except (OSError, OutputError) as exc:
        Path(tmp).unlink(missing_ok=True)
        raise UdevError(f"cannot write {dest}: {getattr(exc, 'strerror', None) or exc}") from None
    for command in reload_commands():
        result = run(command, capture_output=True, text=True)
        if result.returncode != 0:
            detail = (result.stderr or result.stdout).strip()
            raise UdevError(f"{' '.join(command)} failed ({detail or f'exit status {result.returncode}'}); "
                            f"{dest} is written: reload udev as root or replug the devices")
