"""The PHINS NMEA sentence table: one entry per sentence drives decoding *and* encoding.

Facts: /work/shared/reference/phins.md §1 (field lists §1.3, §1.5, §1.6; signs §1.4) and the
vector notes tests/data/nmea/README.md. Each :class:`Sentence` has

* ``fields`` — the ordered comma-separated tokens after the address: ``Field(name, kind, unit)``.
  ``kind`` parses a token and prints it back exactly as the device does (decimals, width, sign).
  Decoded token values form ``Message.raw``: iXblue units and signs, unchanged.
* ``si`` — the values of ``Message.fields``, in SI units and polecal frames (DESIGN.md §3):
  ``Si(name, unit, expr, put)``. ``expr`` is an expression over the raw field names
  (``"pitch * -DEG"``, ``"north, east, -up"``), ``put`` its inverse for encoding.

:mod:`acq.phins.nmea_codec` compiles each entry into one decoder function and walks the same entry
back to encode. Type names: the sentence address without ``$``; for ``$PIXSE`` the
sub-identifier follows after a comma, as on the wire: ``"HEHDT"``, ``"PHTRO"``, ``"PIXSE,ATITUD"``.

Conventions at this boundary (phins.md §1.4 → DESIGN.md §3):

* roll: PHINS + port up = polecal + starboard down, so ``roll_rad = +radians(roll)``;
* pitch: PHINS + bow down, polecal + bow up, so ``pitch_rad = −radians(pitch)``;
  ``$PHTRO``: M (bow up) and T (port up) give positive values;
* heading clockwise from true north in both (rad, 0–2π as sent);
* ``SPEED_`` is east, north, up: ``vel_ned_mps = [north, east, −up]``; ``STDSPD`` east, north,
  vertical → ``vel_std_ned_mps = [north, east, vertical]``; ``STDPOS`` → ``pos_std_m``
  ``[north (latitude), east (longitude), vertical]``;
* vessel frame XV1 forward, XV2 port, XV3 up → body FSD ``[XV1, −XV2, −XV3]`` (HSATIT rates
  ``rates_b_radps`` and speeds ``vel_b_mps``);
* Euler-angle rates (INDYN): heading rate and roll rate keep their sign, pitch rate is negated;
* longitude 0–360 east → ``lon_deg`` in (−180, 180]; altitude (+ up) → ``altitude_m`` and
  ``depth_m = −altitude``;
* surge/sway/heave (HEAVE_, PHLIN, PHSPD, HSATIT, PHOCT) → ``surge_m`` + forward, ``sway_m``
  + starboard, ``heave_m`` + down (and ``*_speed_mps``). The NMEA sources do not state the native
  signs; the Std Bin block 2/21 convention (+ forward, + port, + up; phins.md §2.2) is assumed;
* status words → ``*_status`` integers (``algo_status`` and ``system_status`` 64-bit: word 1 |
  word 2 << 32) and ``*_flags`` name tuples (:mod:`acq.phins.status`);
* times ``hhmmss.ssssss`` → seconds of day (``time_utc_s``, ``validity_time_s``);
* DVL/log input echoes (LOGWAT, LOGIN_, LMNIN_) keep their vendor axes (undocumented), SI units only.

Expressions use only ``+ − * / // %``, comparisons and bit operators (plus the functions of
:data:`NAMESPACE`), so the same expression works on one value (streaming) and on numpy columns
(:func:`acq.phins.nmea_framer.decode_capture`) with bit-identical results.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from acq.phins import status as phins_status

__all__ = [
    "DEG", "KNOT", "NAMESPACE", "SENTENCES", "STANDARD_BURST", "Clock", "Field", "Fixed", "Hex", "Int",
    "Kind", "Letter", "Sentence", "Si", "Text", "clock_seconds", "format_clock",
]

DEG = math.pi / 180.0  #: rad per degree
KNOT = 1852.0 / 3600.0  #: m/s per knot

#: The "PHINS standard" burst in output order (phins.md §1.2).
STANDARD_BURST = (
    "HEHDT", "PIXSE,ATITUD", "PIXSE,POSITI", "PIXSE,SPEED_", "PIXSE,UTMWGS", "PIXSE,HEAVE_",
    "PIXSE,TIME__", "PIXSE,STDHRP", "PIXSE,STDPOS", "PIXSE,STDSPD", "PIXSE,ALGSTS", "PIXSE,STATUS",
    "PIXSE,HT_STS",
)


# ---------------------------------------------------------------------------------------------
# token kinds


class Kind:
    """Parser/printer of one token. ``parse`` is strict and fast (raises ValueError)."""

    parse: Callable[[str], Any]
    dtype: Any = object

    def lenient(self, token: str) -> Any:
        """Like ``parse``; numeric kinds also accept an empty token (→ NaN)."""
        return self.parse(token)

    def parse_column(self, tokens: list[str]) -> list:
        """``[parse(t) for t in tokens]`` (the same values, a ValueError if one does not parse),
        checked for the whole column at once where the kind allows."""
        return list(map(self.parse, tokens))

    def format(self, value) -> str:
        raise NotImplementedError

    def column(self, tokens: list[str]) -> np.ndarray:
        """Parse a column of tokens; same values as ``parse``/``lenient`` token by token."""
        try:
            values = [self.parse(t) for t in tokens]
        except ValueError:
            values = [self.lenient(t) for t in tokens]
        return np.array(values, dtype=self.dtype)


class Fixed(Kind):
    """Decimal number printed with ``decimals`` digits, zero-padded to ``width``, ``plus`` sign."""

    dtype = np.float64

    def __init__(self, decimals: int, width: int = 0, plus: bool = False):
        self.decimals = decimals
        self.spec = ("+" if plus else "") + (f"0{width}" if width else "") + f".{decimals}f"
        self.parse = float

    def lenient(self, token: str) -> float:
        return math.nan if token == "" else float(token)

    def format(self, value) -> str:
        value = float(value)
        return "" if value != value else format(value, self.spec)

    def column(self, tokens: list[str]) -> np.ndarray:
        try:
            return np.array(tokens, dtype=str).astype(np.float64)
        except ValueError:
            return np.array([self.lenient(t) for t in tokens], dtype=np.float64)


def _parse_uint(token: str) -> int:
    if not (token.isascii() and token.isdigit()):
        raise ValueError(f"{token!r} is not an unsigned integer")
    return int(token)


class Int(Kind):
    """Unsigned decimal integer, zero-padded to ``width``."""

    dtype = np.int64

    def __init__(self, width: int = 0):
        self.spec = f"0{width}d"
        self.parse = _parse_uint

    def parse_column(self, tokens: list[str]) -> list[int]:
        if all(tokens) and "".join(tokens).isdigit() and "".join(tokens).isascii():  # every token digits only
            return list(map(int, tokens))
        return super().parse_column(tokens)  # raises ValueError naming the bad token

    def format(self, value) -> str:
        return format(int(value), self.spec)


def _parse_hex8(token: str) -> int:
    # 8 ASCII letters or digits rule out the signs, "_", "0x" and spaces that int() also takes
    if len(token) != 8 or not (token.isascii() and token.isalnum()):
        raise ValueError(f"{token!r} is not 8 hexadecimal digits")
    try:
        return int(token, 16)
    except ValueError:
        raise ValueError(f"{token!r} is not 8 hexadecimal digits") from None


_HEX_VALUE = np.full(256, 255, dtype=np.uint64)
_HEX_VALUE[np.frombuffer(b"0123456789ABCDEFabcdef", dtype=np.uint8)] = [*range(16), *range(10, 16)]
_NIBBLE_SHIFT = np.arange(28, -1, -4, dtype=np.uint64)


class Hex(Kind):
    """32-bit status word as 8 hexadecimal digits (printed upper case)."""

    dtype = np.uint64
    parse = staticmethod(_parse_hex8)

    def column(self, tokens: list[str]) -> np.ndarray:
        if not tokens:
            return np.zeros(0, dtype=np.uint64)
        text = np.array(tokens, dtype="S")
        if text.dtype.itemsize == 8:
            nibbles = _HEX_VALUE[text.view(np.uint8).reshape(-1, 8)]
            if np.all(nibbles < 16):  # shorter tokens are NUL-padded: NUL is not a hex digit
                return np.bitwise_or.reduce(nibbles << _NIBBLE_SHIFT, axis=1)
        return super().column(tokens)  # raises ValueError naming the bad token

    def parse_column(self, tokens: list[str]) -> list[int]:
        return self.column(tokens).tolist()

    def format(self, value) -> str:
        return f"{int(value):08X}"


class Letter(Kind):
    """One of a fixed set of texts (``choices``)."""

    dtype = str

    def __init__(self, choices: str | tuple[str, ...]):
        self.choices = frozenset(choices)

        def parse(token: str) -> str:
            if token not in self.choices:
                raise ValueError(f"{token!r} is not one of {sorted(self.choices)}")
            return token
        self.parse = parse

    def parse_column(self, tokens: list[str]) -> list[str]:
        if self.choices.issuperset(tokens):
            return list(tokens)
        return super().parse_column(tokens)  # raises ValueError naming the bad token

    def format(self, value) -> str:
        return self.parse(str(value))


class Text(Kind):
    """Any text."""

    dtype = str
    parse = staticmethod(str)

    def parse_column(self, tokens: list[str]) -> list[str]:
        return list(map(str, tokens))

    def format(self, value) -> str:
        return str(value)


_CLOCK = re.compile(r"([01]\d|2[0-3])([0-5]\d)([0-5]\d|60)(\.\d+)?")
_CLOCKS = re.compile(r"(?:(?:[01]\d|2[0-3])[0-5]\d(?:[0-5]\d|60)(?:\.\d+)?\n)*")  # one per line


def _parse_clock(token: str) -> str:
    if not _CLOCK.fullmatch(token):
        raise ValueError(f"{token!r} is not a time hhmmss.sss (seconds may read 60)")
    return token


class Clock(Kind):
    """Time of day ``hhmmss.sss`` with ``decimals`` digits; the raw value is the text as sent
    (seconds may read 60, phins.md §1.3). Printing also accepts seconds of day (a number)."""

    dtype = str
    parse = staticmethod(_parse_clock)

    def __init__(self, decimals: int):
        self.decimals = decimals

    def parse_column(self, tokens: list[str]) -> list[str]:
        if _CLOCKS.fullmatch("".join(t + "\n" for t in tokens)):  # one regular-expression pass for all
            return list(tokens)
        return super().parse_column(tokens)  # raises ValueError naming the bad token

    def format(self, value) -> str:
        if isinstance(value, str):
            return _parse_clock(value)
        return format_clock(value, self.decimals)


def clock_seconds(text):
    """Seconds of day (s) of ``hhmmss.sss`` text: one str, or an array of them."""
    if isinstance(text, np.ndarray):
        h = np.strings.slice(text, 0, 2).astype(np.int64)
        m = np.strings.slice(text, 2, 4).astype(np.int64)
        s = np.strings.slice(text, 4, None).astype(np.float64)
    else:
        h, m, s = int(text[0:2]), int(text[2:4]), float(text[4:])
    return (h * 3600 + m * 60) + s


def format_clock(seconds: float, decimals: int) -> str:
    """``hhmmss.sss`` text (``decimals`` digits) of ``seconds`` of day (taken modulo one day)."""
    scale = 10 ** decimals
    units = round(float(seconds) * scale) % (86400 * scale)
    whole, frac = divmod(units, scale)
    h, rest = divmod(whole, 3600)
    m, s = divmod(rest, 60)
    return f"{h:02d}{m:02d}{s:02d}" + (f".{frac:0{decimals}d}" if decimals else "")


# ---------------------------------------------------------------------------------------------
# table entries


@dataclass(frozen=True)
class Field:
    """One token: raw name (a Python identifier), kind, unit as sent; ``default`` when encoding."""

    name: str
    kind: Kind
    unit: str = ""
    default: Any = None


def ddmm_degrees(ddmm):
    """Degrees of an unsigned ``ddmm.mm`` (degrees and minutes) value: one number or an array."""
    d = ddmm // 100.0
    return d + (ddmm - 100.0 * d) / 60.0


_NAMESPACE = {
    "__builtins__": {}, "DEG": DEG, "KNOT": KNOT, "clock_seconds": clock_seconds,
    "ddmm_degrees": ddmm_degrees, "algo_flags": phins_status.algo_flags,
    "system_flags": phins_status.system_flags, "user_flags": phins_status.user_flags,
    "high_level_flags": phins_status.high_level_flags,
}
#: Names an SI expression may use besides the raw field names of its sentence.
NAMESPACE: Mapping[str, Any] = MappingProxyType(_NAMESPACE)


@dataclass(frozen=True)
class Si:
    """One decoded value in SI units and polecal frames.

    ``expr`` is a Python expression over the sentence's raw field names (and :data:`NAMESPACE`);
    with ``vector`` it lists the components (``"north, east, -up"``). It only uses operators that
    act alike on numbers and numpy columns. ``put(value) -> {raw name: value}`` inverts it for
    encoding (None: derived only). ``columnar=False``: not a number (flag names), left out of
    batch columns.
    """

    name: str
    unit: str
    expr: str
    put: Callable[[Any], dict[str, Any]] | None = None
    vector: bool = False
    columnar: bool = True
    doc: str = ""
    code: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "code", compile(self.expr, f"<si {self.name}>", "eval"))

    def get(self, raw: Mapping[str, Any]):
        """Evaluate on raw values (numbers or numpy columns); a vector gives a tuple of components."""
        return eval(self.code, _NAMESPACE, dict(raw))  # noqa: S307 - table expressions only


@dataclass(frozen=True)
class Sentence:
    """A sentence type: ordered fields, SI values and a one-line description (source section)."""

    type: str
    doc: str
    fields: tuple[Field, ...]
    si: tuple[Si, ...]

    def __post_init__(self):
        names = [f.name for f in self.fields]
        bad = [n for n in names if not n.isidentifier() or n in NAMESPACE]
        if bad or len(set(names)) != len(names):
            raise ValueError(f"{self.type}: field names must be distinct identifiers not in NAMESPACE: {bad}")
        for s in self.si:
            unknown = set(s.code.co_names) - set(names) - set(NAMESPACE)
            puts = set(s.put(_probe(s))) if s.put is not None else set()
            if unknown or not puts <= set(names):
                missing = sorted(unknown | (puts - set(names)))
                raise ValueError(f"{self.type}: SI {s.name} uses unknown fields {missing}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)


def _probe(s: Si):
    return (0.0, 0.0, 0.0) if s.vector else 0.0


# ---------------------------------------------------------------------------------------------
# SI helpers: each returns the Si (expression and its inverse) of one convention


def _scaled(name: str, unit: str, raw: str, k: float = 1.0, doc: str = "") -> Si:
    """``raw · k`` for a unit or sign factor ``k`` (angles in degrees: :func:`_deg`)."""
    expr = raw if k == 1.0 else f"{raw} * {k!r}"
    return Si(name, unit, expr, lambda v: {raw: v / k + 0.0}, doc=doc)  # + 0.0: no "-0.000" from 0


def _deg(name: str, raw: str, sign: int = 1, doc: str = "") -> Si:
    """Angle or angle rate in degrees → rad (``sign`` −1 flips the sense)."""
    expr = f"{raw} * DEG" if sign > 0 else f"{raw} * -DEG"
    return Si(name, "rad", expr, lambda v: {raw: v / (sign * DEG)}, doc=doc)


def _round_wrap(deg: float, decimals: int, period: float = 360.0) -> float:
    """``deg`` modulo ``period``, rounded to the printed decimals so it never prints as 360."""
    return round(float(deg) % period, decimals) % period


def _heading(name: str, raw: str, decimals: int = 3) -> Si:
    return Si(name, "rad", f"{raw} * DEG", lambda v: {raw: _round_wrap(v / DEG, decimals)},
              doc="clockwise from true north")


def _roll(raw: str) -> Si:
    return _deg("roll_rad", raw, +1, "+ starboard down (iXblue: + port up, same sense)")


def _pitch(raw: str) -> Si:
    return _deg("pitch_rad", raw, -1, "+ bow up (iXblue: + bow down)")


def _vec3(name: str, unit: str, comps: tuple[tuple[str, str], ...], doc: str) -> Si:
    """Vector of three raw fields, each with a factor written as an expression suffix."""
    factor = {"": 1.0, "-": -1.0, "DEG": DEG, "-DEG": -DEG}
    text = {"": "{}", "-": "-{}", "DEG": "{} * DEG", "-DEG": "{} * -DEG"}
    expr = ", ".join(text[k].format(raw) for raw, k in comps)
    return Si(name, unit, expr, lambda v: {raw: v[i] / factor[k] for i, (raw, k) in enumerate(comps)},
              vector=True, doc=doc)


def _lon(raw: str) -> Si:
    # x − 360 is exact for x in (180, 360] (Sterbenz), so no rounding is added.
    return Si("lon_deg", "deg", f"{raw} - 360.0 * ({raw} > 180.0)", lambda v: {raw: _round_wrap(v, 8)},
              doc="east, (−180, 180]; iXblue sends 0–360")


def _position(lat: str, lon: str, alt: str) -> tuple[Si, ...]:
    return (_scaled("lat_deg", "deg", lat, doc="+ north"), _lon(lon),
            _scaled("altitude_m", "m", alt, doc="+ up"),
            _scaled("depth_m", "m", alt, -1.0, "+ down, = −altitude"))


def _as_sent(name: str, raw: str, doc: str = "") -> Si:
    """The raw value unchanged (letters, integers, status words)."""
    return Si(name, "", raw, lambda v: {raw: v}, doc=doc)


def _clock(name: str, raw: str) -> Si:
    return Si(name, "s", f"clock_seconds({raw})", lambda v: {raw: float(v)},
              doc="seconds of day (UTC when the INS is synchronised)")


def _word64(name: str, lo: str, hi: str) -> Si:
    return Si(name, "", f"{lo} | ({hi} << 32)", lambda v: {lo: int(v) & 0xFFFFFFFF, hi: int(v) >> 32},
              doc="64-bit word: word 1 | word 2 << 32")


def _flags(name: str, fn: str, *raw: str) -> Si:
    return Si(name, "", f"{fn}({', '.join(raw)})", columnar=False, doc="flag names, acq.phins.status")


def _lettered(name: str, raw: str, letter: str, positive: str, negative: str, doc: str) -> Si:
    """Angle magnitude ``raw`` (deg) with a direction ``letter``: ``negative`` means SI < 0."""
    return Si(name, "rad", f"{raw} * DEG * (1 - 2 * ({letter} == {negative!r}))",
              lambda v: {raw: abs(v / DEG), letter: negative if v < 0 else positive}, doc=doc)


def _ddmm_put(v: float) -> dict[str, Any]:
    d, m = divmod(round(abs(v) * 60.0, 2), 60.0)
    return {"latitude_ddmm": d * 100.0 + m, "hemisphere": "S" if v < 0 else "N"}


def _surge_sway_heave(suffix: str, unit: str, surge: str, sway: str, heave: str) -> tuple[Si, ...]:
    """Horizontal vessel frame to forward-starboard-down: surge +fwd, sway −(+port), heave −(+up)."""
    frame = "horizontal vessel frame, forward-starboard-down"
    return (_scaled(f"surge{suffix}", unit, surge, 1.0, f"{frame}: + forward"),
            _scaled(f"sway{suffix}", unit, sway, -1.0, f"{frame}: + starboard"),
            _scaled(f"heave{suffix}", unit, heave, -1.0, f"{frame}: + down"))


F2, F3, F8, CLOCK = Fixed(2), Fixed(3), Fixed(8), Clock(6)
S73 = Fixed(3, width=7, plus=True)  # PHOCT "+00.220"
TEI = Letter("TEI")  # PHOCT status: T valid, E invalid, I initialising


def _fields(*specs) -> tuple[Field, ...]:
    return tuple(Field(*s) for s in specs)


_TABLE = (
    Sentence("HEHDT", "true heading (phins.md §1.3)",
             _fields(("heading_true", F3, "deg"), ("true_flag", Letter("T"), "", "T")),
             (_heading("heading_rad", "heading_true"),)),
    Sentence("HETHS", "true heading and mode (§1.3)",
             _fields(("heading_true", F2, "deg"), ("mode", Letter("AEMSV"), "", "A")),
             (_heading("heading_rad", "heading_true", 2),
              _as_sent("heading_mode", "mode",
                       "A autonomous, E estimated, M manual, S simulator, V invalid"))),
    Sentence("PHTRO", "pitch and roll with direction letters (§1.5)",
             _fields(("pitch_magnitude", F2, "deg"), ("pitch_letter", Letter("MP")),
                     ("roll_magnitude", F2, "deg"), ("roll_letter", Letter("BT"))),
             (_lettered("pitch_rad", "pitch_magnitude", "pitch_letter", "M", "P", "+ bow up (M)"),
              _lettered("roll_rad", "roll_magnitude", "roll_letter", "T", "B",
                        "+ starboard down (T: port up)"))),
    Sentence("PHLIN", "surge, sway, heave (§1.5)",
             _fields(("surge", F3, "m"), ("sway", F3, "m"), ("heave", F3, "m")),
             _surge_sway_heave("_m", "m", "surge", "sway", "heave")),
    Sentence("PHSPD", "surge, sway, heave speeds (§1.5)",
             _fields(("surge_speed", F3, "m/s"), ("sway_speed", F3, "m/s"), ("heave_speed", F3, "m/s")),
             _surge_sway_heave("_speed_mps", "m/s", "surge_speed", "sway_speed", "heave_speed")),
    Sentence("PHCMP", "latitude and horizontal speed (§1.5)",
             _fields(("latitude_ddmm", Fixed(2, width=7), "ddmm.mm"), ("hemisphere", Letter("NS")),
                     ("horizontal_speed", F2, "kn"), ("fixed_char", Letter("N"), "", "N")),
             (Si("lat_deg", "deg", "ddmm_degrees(latitude_ddmm) * (1 - 2 * (hemisphere == 'S'))", _ddmm_put,
                 doc="+ north"),
              _scaled("horizontal_speed_mps", "m/s", "horizontal_speed", KNOT))),
    Sentence("PHINF", "INS user status (§1.5, §1.7)",
             _fields(("status_word", Hex(), "hex"),),
             (_as_sent("user_status", "status_word"), _flags("user_flags", "user_flags", "status_word"))),
    Sentence("PHOCT", "IXSEA TAH: time, attitude, heave, rate of turn (§1.6, vector notes)",
             _fields(("protocol_version", Text(), "", "01"), ("utc_time", Clock(3), "hhmmss.sss"),
                     ("utc_time_status", TEI, "", "T"), ("latency", Int(2), "undocumented", 0),
                     ("heading_true", Fixed(3, width=7), "deg"), ("heading_status", TEI, "", "T"),
                     ("roll_port_up_positive", Fixed(3, width=8, plus=True), "deg"),
                     ("roll_status", TEI, "", "T"),
                     ("pitch_bow_down_positive", S73, "deg"), ("pitch_status", TEI, "", "T"),
                     ("heave_no_lever_arm", S73, "m"), ("heave_surge_sway_status", TEI, "", "T"),
                     ("heave_lever_arm", S73, "m"), ("surge_lever_arm", S73, "m"),
                     ("sway_lever_arm", S73, "m"),
                     ("heave_speed", S73, "m/s"), ("surge_speed", S73, "m/s"), ("sway_speed", S73, "m/s"),
                     ("heading_rate_of_turn", Fixed(2, width=8, plus=True), "deg/min")),
             (_as_sent("protocol_version", "protocol_version"), _clock("time_utc_s", "utc_time"),
              _as_sent("time_status", "utc_time_status", "T valid, E invalid, I initialising"),
              _as_sent("latency", "latency", "undocumented unit"),
              _heading("heading_rad", "heading_true"), _as_sent("heading_status", "heading_status"),
              _roll("roll_port_up_positive"), _as_sent("roll_status", "roll_status"),
              _pitch("pitch_bow_down_positive"), _as_sent("pitch_status", "pitch_status"),
              _scaled("heave_no_lever_arm_m", "m", "heave_no_lever_arm", -1.0, "+ down"),
              _as_sent("heave_surge_sway_status", "heave_surge_sway_status"),
              *_surge_sway_heave("_m", "m", "surge_lever_arm", "sway_lever_arm", "heave_lever_arm"),
              *_surge_sway_heave("_speed_mps", "m/s", "surge_speed", "sway_speed", "heave_speed"),
              _scaled("heading_rate_radps", "rad/s", "heading_rate_of_turn", DEG / 60.0,
                      "+ heading increasing"))),
    Sentence("INDYN", "position, attitude, Euler rates, forward speed (vector notes)",
             _fields(("latitude", F8, "deg"), ("longitude", F8, "deg"), ("altitude", F3, "m"),
                     ("heading", F3, "deg"), ("roll_port_up_positive", F3, "deg"),
                     ("pitch_bow_down_positive", F3, "deg"), ("heading_rate", F3, "deg/s"),
                     ("roll_rate", F3, "deg/s"), ("pitch_rate", F3, "deg/s"),
                     ("speed_xv1_forward", F3, "m/s")),
             (*_position("latitude", "longitude", "altitude"), _heading("heading_rad", "heading"),
              _roll("roll_port_up_positive"), _pitch("pitch_bow_down_positive"),
              _deg("heading_rate_radps", "heading_rate", +1, "Euler rate, + heading increasing"),
              _deg("roll_rate_radps", "roll_rate", +1, "Euler rate, + starboard going down"),
              _deg("pitch_rate_radps", "pitch_rate", -1, "Euler rate, + bow going up"),
              _scaled("speed_fwd_mps", "m/s", "speed_xv1_forward", doc="+ forward"))),
    Sentence("PIXSE,ATITUD", "roll, pitch (§1.3)",
             _fields(("roll", F3, "deg"), ("pitch", F3, "deg")),
             (_roll("roll"), _pitch("pitch"))),
    Sentence("PIXSE,POSITI", "latitude, longitude 0–360 east, altitude (§1.3)",
             _fields(("latitude", F8, "deg"), ("longitude", F8, "deg"), ("altitude", F3, "m")),
             _position("latitude", "longitude", "altitude")),
    Sentence("PIXSE,SPEED_", "velocity east, north, up (§1.3)",
             _fields(("east", F3, "m/s"), ("north", F3, "m/s"), ("up", F3, "m/s")),
             (_vec3("vel_ned_mps", "m/s", (("north", ""), ("east", ""), ("up", "-")), "north, east, down"),)),
    Sentence("PIXSE,UTMWGS", "UTM position on WGS84 (§1.3)",
             _fields(("latitude_utm_zone", Letter("CDEFGHJKLMNPQRSTUVWX")), ("longitude_utm_zone", Int()),
                     ("easting", F3, "m"), ("northing", F3, "m"), ("altitude", F3, "m")),
             (_as_sent("utm_zone_letter", "latitude_utm_zone"), _as_sent("utm_zone", "longitude_utm_zone"),
              _scaled("utm_easting_m", "m", "easting"), _scaled("utm_northing_m", "m", "northing"),
              _scaled("altitude_m", "m", "altitude", doc="+ up"),
              _scaled("depth_m", "m", "altitude", -1.0, "+ down"))),
    Sentence("PIXSE,HEAVE_", "surge, sway, heave (§1.3)",
             _fields(("surge", F3, "m"), ("sway", F3, "m"), ("heave", F3, "m")),
             _surge_sway_heave("_m", "m", "surge", "sway", "heave")),
    Sentence("PIXSE,TIME__", "time of the burst (§1.3)",
             _fields(("time", CLOCK, "hhmmss.ssssss"),),
             (_clock("time_utc_s", "time"),)),
    Sentence("PIXSE,STDHRP", "heading, roll, pitch std dev (§1.3)",
             _fields(("heading_std", F3, "deg"), ("roll_std", F3, "deg"), ("pitch_std", F3, "deg")),
             (_deg("heading_std_rad", "heading_std"), _deg("roll_std_rad", "roll_std"),
              _deg("pitch_std_rad", "pitch_std"))),
    Sentence("PIXSE,STDPOS", "position std dev (§1.3)",
             _fields(("latitude_std", F2, "m"), ("longitude_std", F2, "m"), ("altitude_std", F2, "m")),
             (_vec3("pos_std_m", "m", (("latitude_std", ""), ("longitude_std", ""), ("altitude_std", "")),
                    "north, east, vertical"),)),
    Sentence("PIXSE,STDSPD", "velocity std dev east, north, vertical (§1.3)",
             _fields(("east_speed_std", F3, "m/s"), ("north_speed_std", F3, "m/s"),
                     ("vertical_speed_std", F3, "m/s")),
             (_vec3("vel_std_ned_mps", "m/s",
                    (("north_speed_std", ""), ("east_speed_std", ""), ("vertical_speed_std", "")),
                    "north, east, vertical"),)),
    Sentence("PIXSE,ALGSTS", "INS algorithm status words 1, 2 (§1.3, §1.7)",
             _fields(("word1_lsb", Hex(), "hex"), ("word2_msb", Hex(), "hex")),
             (_word64("algo_status", "word1_lsb", "word2_msb"),
              _flags("algo_flags", "algo_flags", "word1_lsb", "word2_msb"))),
    Sentence("PIXSE,STATUS", "INS system status words 1, 2 (§1.3, §1.7)",
             _fields(("word1_lsb", Hex(), "hex"), ("word2_msb", Hex(), "hex")),
             (_word64("system_status", "word1_lsb", "word2_msb"),
              _flags("system_flags", "system_flags", "word1_lsb", "word2_msb"))),
    Sentence("PIXSE,HT_STS", "high-level status, not the user status (§1.3)",
             _fields(("high_level_status", Hex(), "hex"),),
             (_as_sent("ht_status", "high_level_status"),
              _flags("ht_flags", "high_level_flags", "high_level_status"))),
    Sentence("PIXSE,HSATIT", "Halliburton SAS attitude, body rates, speeds (§1.6; no public sample: "
             "3 decimals assumed)",
             _fields(("heading", F3, "deg"), ("roll", F3, "deg"), ("pitch", F3, "deg"), ("heave", F3, "m"),
                     ("rate_xv3", F3, "deg/s"), ("rate_xv1", F3, "deg/s"), ("rate_xv2", F3, "deg/s"),
                     ("course", F3, "deg"), ("horizontal_speed", F3, "m/s"), ("speed_xv1", F3, "m/s"),
                     ("speed_xv2", F3, "m/s"), ("speed_xv3", F3, "m/s"), ("heading_std", F3, "deg"),
                     ("roll_std", F3, "deg"), ("pitch_std", F3, "deg"), ("north_speed_std", F3, "m/s"),
                     ("east_speed_std", F3, "m/s"), ("vertical_speed_std", F3, "m/s")),
             (_heading("heading_rad", "heading"), _roll("roll"), _pitch("pitch"),
              _scaled("heave_m", "m", "heave", -1.0, "+ down"),
              _vec3("rates_b_radps", "rad/s",
                    (("rate_xv1", "DEG"), ("rate_xv2", "-DEG"), ("rate_xv3", "-DEG")),
                    "body rates, forward-starboard-down (XV1, −XV2, −XV3)"),
              _heading("course_rad", "course"), _scaled("horizontal_speed_mps", "m/s", "horizontal_speed"),
              _vec3("vel_b_mps", "m/s", (("speed_xv1", ""), ("speed_xv2", "-"), ("speed_xv3", "-")),
                    "body velocity, forward-starboard-down"),
              _deg("heading_std_rad", "heading_std"), _deg("roll_std_rad", "roll_std"),
              _deg("pitch_std_rad", "pitch_std"),
              _vec3("vel_std_ned_mps", "m/s",
                    (("north_speed_std", ""), ("east_speed_std", ""), ("vertical_speed_std", "")),
                    "north, east, vertical"))),
    Sentence("PIXSE,DEPIN_", "depth-sensor input echo (vector notes)",
             _fields(("depth", F3, "m"), ("validity_time", CLOCK, "hhmmss.ssssss")),
             (_scaled("depth_input_m", "m", "depth", doc="+ down, sensor input"),
              _clock("validity_time_s", "validity_time"))),
    Sentence("PIXSE,LOGDVL", "DVL sound velocity and distance to bottom (vector notes)",
             _fields(("dvl_set_sound_velocity", F2, "m/s"),
                     ("dvl_measured_compensation_sound_velocity", F2, "m/s"),
                     ("dvl_distance_to_bottom", F2, "m")),
             (_scaled("dvl_set_sound_velocity_mps", "m/s", "dvl_set_sound_velocity"),
              _scaled("dvl_compensation_sound_velocity_mps", "m/s",
                      "dvl_measured_compensation_sound_velocity"),
              _scaled("dvl_distance_to_bottom_m", "m", "dvl_distance_to_bottom"))),
    Sentence("PIXSE,LOGWAT", "DVL water-track input echo, vendor axes (vector notes)",
             _fields(("water_speed_longitudinal", F3, "m/s"), ("water_speed_transverse", F3, "m/s"),
                     ("water_speed_vertical", F3, "m/s"), ("current_north", F3, "m/s"),
                     ("current_east", F3, "m/s"),
                     ("current_north_std", F3, "m/s"), ("current_east_std", F3, "m/s"),
                     ("validity_time", CLOCK, "hhmmss.ssssss")),
             (_scaled("water_speed_longitudinal_mps", "m/s", "water_speed_longitudinal"),
              _scaled("water_speed_transverse_mps", "m/s", "water_speed_transverse"),
              _scaled("water_speed_vertical_mps", "m/s", "water_speed_vertical"),
              _scaled("current_north_mps", "m/s", "current_north"),
              _scaled("current_east_mps", "m/s", "current_east"),
              _scaled("current_north_std_mps", "m/s", "current_north_std"),
              _scaled("current_east_std_mps", "m/s", "current_east_std"),
              _clock("validity_time_s", "validity_time"))),
    Sentence("PIXSE,LOGIN_", "DVL bottom-track input echo, vendor axes (vector notes)",
             _fields(("ground_speed_longitudinal", F3, "m/s"), ("ground_speed_transverse", F3, "m/s"),
                     ("ground_speed_vertical", F3, "m/s"), ("heading_misalignment_estimate", F3, "deg"),
                     ("validity_time", CLOCK, "hhmmss.ssssss")),
             (_scaled("ground_speed_longitudinal_mps", "m/s", "ground_speed_longitudinal"),
              _scaled("ground_speed_transverse_mps", "m/s", "ground_speed_transverse"),
              _scaled("ground_speed_vertical_mps", "m/s", "ground_speed_vertical"),
              _deg("heading_misalignment_rad", "heading_misalignment_estimate"),
              _clock("validity_time_s", "validity_time"))),
    Sentence("PIXSE,LMNIN_", "EM-log input echo (vector notes)",
             _fields(("longitudinal_speed", F3, "m/s"), ("current_north", F3, "m/s"),
                     ("current_east", F3, "m/s"),
                     ("current_north_std", F3, "m/s"), ("current_east_std", F3, "m/s"),
                     ("validity_time", CLOCK, "hhmmss.ssssss"), ("last_field_undocumented", Text(), "", "1")),
             (_scaled("emlog_speed_mps", "m/s", "longitudinal_speed"),
              _scaled("current_north_mps", "m/s", "current_north"),
              _scaled("current_east_mps", "m/s", "current_east"),
              _scaled("current_north_std_mps", "m/s", "current_north_std"),
              _scaled("current_east_std_mps", "m/s", "current_east_std"),
              _clock("validity_time_s", "validity_time"),
              _as_sent("last_field_undocumented", "last_field_undocumented"))),
)

#: Every known sentence by type name.
SENTENCES: Mapping[str, Sentence] = MappingProxyType({s.type: s for s in _TABLE})
