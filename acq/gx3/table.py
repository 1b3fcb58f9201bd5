"""The one message table of the MicroStrain 3DM-GX3-15/-25 single-byte protocol (firmware 1.x).

Both directions walk this table (STYLE.md, "one table, both directions"): :mod:`acq.gx3.codec`
encodes and decodes every reply and command from it, :mod:`acq.gx3.framer` and
:mod:`acq.gx3.batch` take frame lengths and layouts from it, :mod:`acq.gx3.emulator` answers
the commands it lists. Facts are from ``reference/gx3.md`` (cited as §n).

Framing (§1.1): a reply starts with the command byte it answers and has a fixed length per
byte; no length field, no sync word. Multi-byte fields are big-endian; floats are IEEE-754
float32, big-endian unless flag 0x0010 of the 0xDB sampling settings is set, which switches
*floats* to little-endian. Integers (timer, counters, checksum) are taken to stay big-endian
in that mode: the sources name the flag "little-endian floats" and none shows an integer
swapped (assumption, see :data:`FLAG_LITTLE_ENDIAN`). The last two bytes are the 16-bit sum
of all earlier bytes, most significant byte first.

Message names. A reply's ``Message.type`` is a readable name (``accel_rate_mag_orient`` for
0xCC) and its header byte is ``Message.raw["header"]``; a command's type is a verb
(``set_continuous``) and its byte is ``Message.raw["command"]``. Names are unique across both
tables.

Fields. Each :class:`Field` names the value as sent (key in ``Message.raw``, vendor unit) and,
when it has one, its SI value (key in ``Message.fields``, ``SI = raw × scale``). Vectors are in
the GX3 instrument frame μ as the device sends them. Two conventions are fixed here:

* a ``u32`` field whose SI name is ``ticks`` is the device timer (§1.4, 62 500 ticks/s); the
  codec adds ``device_time_s = ticks / 62 500`` beside it;
* the orientation matrix M is sent row-major M11, M12, … M33 and kept as a 3×3 array; per the
  check of §1.2 on the real frame of §5.1 it maps NED coordinates to instrument coordinates,
  ``v_μ = M · v_NED`` (polecal notation: M = R_wμ). The quaternion of 0xDF is scalar first and
  taken to be the same rotation (q_wμ); that identification is an assumption.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

__all__ = [
    "COMMANDS", "COMMAND_BY_NAME", "CONTROL_REPLY_HEADERS", "DATA_HEADERS", "DEFAULT_SAMPLING",
    "FLAG_LITTLE_ENDIAN", "FLAG_QUATERNION", "G", "MODES", "REPLIES", "REPLY_BY_NAME", "TICKS_PER_S",
    "Command", "Field", "Reply", "CODE_SIZE", "format_firmware", "rate_hz",
]

G = 9.80665
"""Standard gravity (m/s² per g): GX3 accelerations arrive in g (§1.2, DESIGN.md §3)."""
TICKS_PER_S = 62_500
"""GX3 timer rate: u32 ticks of 16 µs, wrap after 2³² ticks ≈ 19.09 h (§1.4)."""
FLAG_LITTLE_ENDIAN = 0x0010
"""0xDB data-conditioning flag: floats are sent little-endian (§1.1, §1.5)."""
FLAG_QUATERNION = 0x1000
"""0xDB data-conditioning flag: quaternion output enabled (§1.2, 0xDF)."""
MODES = {0: "read", 1: "active", 2: "continuous", 3: "idle", 4: "sleep", 5: "deep_sleep"}
"""0xD4 / 0xD5 mode byte (§1.3); 0 reads the current mode."""
DEVICE_ID_KINDS = {0: "model_number", 1: "serial_number", 2: "model_name", 3: "options"}
"""0xEA selector byte (§1.3)."""

CODE_SIZE = {"f32": 4, "u32": 4, "u16": 2, "u8": 1, "str16": 16, "pad": 1}
"""Bytes per element of each type code. ``pad``: reserved bytes, kept as ``bytes``."""


class Field(NamedTuple):
    """One field of a reply or command, between the header bytes and the checksum.

    name : key in ``Message.raw`` (the value as sent). code : type code (:data:`CODE_SIZE`).
    shape : () for a scalar, (3,), (4,), (3, 3)… for arrays (row-major on the wire).
    unit : unit as sent. si_name : key in ``Message.fields`` or None (raw only).
    scale : SI value = raw × scale; None copies the value unchanged. si_unit : SI unit.
    """

    name: str
    code: str
    shape: tuple[int, ...] = ()
    unit: str = ""
    si_name: str | None = None
    scale: float | None = None
    si_unit: str = ""

    @property
    def count(self) -> int:
        return math.prod(self.shape)

    @property
    def size(self) -> int:
        """Bytes on the wire."""
        return CODE_SIZE[self.code] * (1 if self.code == "str16" else self.count)


class Reply(NamedTuple):
    """A frame the device sends: header byte, readable name, total length, fields.

    derive : optional function of the raw values returning extra SI fields (firmware
    string, output rate, …). is_data : a sensor data reply (may be streamed).
    """

    header: int
    name: str
    length: int
    fields: tuple[Field, ...]
    doc: str
    derive: Callable[[dict[str, Any]], dict[str, Any]] | None = None
    is_data: bool = True


class Command(NamedTuple):
    """A command the host sends: command byte, confirm bytes, parameters, reply header (or None)."""

    byte: int
    name: str
    confirm: bytes
    params: tuple[Field, ...]
    reply: int | None
    doc: str

    @property
    def length(self) -> int:
        return 1 + len(self.confirm) + sum(f.size for f in self.params)


def format_firmware(number: int) -> str:
    """Firmware number → ``major.minor.build`` (§1.3 0xE9): 1127 → "1.1.27"."""
    return f"{number // 1000}.{number % 1000 // 100}.{number % 100}"


def rate_hz(decimation: int) -> float:
    """Output rate of a decimation (§1.5): 1000 / decimation Hz; NaN for decimation 0."""
    return 1000.0 / decimation if decimation else math.nan


# ------------------------------------------------------------------------------------------
# Field building blocks
_TIMER = Field("timer", "u32", (), "tick", "ticks", None, "tick")


def _vec(name: str, unit: str, si_name: str, scale: float | None = None, si_unit: str | None = None,
         code: str = "f32", shape: tuple[int, ...] = (3,)) -> Field:
    return Field(name, code, shape, unit, si_name, scale, unit if si_unit is None else si_unit)


_ACCEL = _vec("accel", "g", "accel_mps2", G, "m/s^2")
_GYRO = _vec("gyro", "rad/s", "gyro_radps")
_MAG = _vec("mag", "gauss", "mag_gauss")
_MATRIX = _vec("M", "1", "orientation_matrix", shape=(3, 3))
_DTHETA = _vec("delta_angle", "rad", "delta_angle_rad")
_DVEL = _vec("delta_velocity", "g*s", "delta_velocity_mps", G, "m/s")
_EULER = tuple(Field(a, "f32", (), "rad", f"{a}_rad", None, "rad") for a in ("roll", "pitch", "yaw"))


def _u8(name: str, si_name: str | None = None) -> Field:
    return Field(name, "u8", (), "", si_name or name)


def _u16(name: str, unit: str = "") -> Field:
    return Field(name, "u16", (), unit, name, None, unit)


def _u32(name: str, unit: str = "") -> Field:
    return Field(name, "u32", (), unit, name, None, unit)


def _reply(header: int, name: str, length: int, fields: tuple[Field, ...], doc: str,
           derive=None, is_data: bool = True) -> Reply:
    return Reply(header, name, length, fields, doc, derive, is_data)


# ------------------------------------------------------------------------------------------
# Derived SI values of the control replies
def _derive_sampling(raw: dict[str, Any]) -> dict[str, Any]:
    flags = raw["flags"]
    return {"rate_hz": rate_hz(raw["decimation"]), "little_endian": bool(flags & FLAG_LITTLE_ENDIAN)}


def _derive_firmware(raw: dict[str, Any]) -> dict[str, Any]:
    return {"firmware": format_firmware(raw["version"])}


def _derive_device_id(raw: dict[str, Any]) -> dict[str, Any]:
    return {"kind": DEVICE_ID_KINDS.get(raw["selector"], "unknown"), "text": raw["text"].strip()}


def _derive_mode(raw: dict[str, Any]) -> dict[str, Any]:
    return {"mode_name": MODES.get(raw["mode"], "unknown")}


# ------------------------------------------------------------------------------------------
# Replies (§1.2 data, §1.3 control). Lengths include header and checksum.
_REPLY_LIST: tuple[Reply, ...] = (
    _reply(0xC1, "raw_sensors", 31, (_vec("accel_counts", "count", "accel_counts"),
                                     _vec("gyro_counts", "count", "gyro_counts"), _TIMER),
           "raw accelerometer and gyro A/D values (0–65535, sent as floats; not SI)"),
    _reply(0xC2, "accel_rate", 31, (_ACCEL, _GYRO, _TIMER), "acceleration and angular rate"),
    _reply(0xC3, "delta_angle_velocity", 31, (_DTHETA, _DVEL, _TIMER), "delta angle and delta velocity"),
    _reply(0xC5, "orientation", 43, (_MATRIX, _TIMER), "orientation matrix"),
    _reply(0xC6, "orientation_update", 43, (_vec("M_update", "1", "orientation_update_matrix", shape=(3, 3)),
                                            _TIMER), "orientation update matrix"),
    _reply(0xC7, "mag", 19, (_MAG, _TIMER), "scaled magnetometer vector"),
    _reply(0xC8, "accel_rate_orient", 67, (_ACCEL, _GYRO, _MATRIX, _TIMER),
           "acceleration, angular rate, orientation matrix"),
    _reply(0xCB, "accel_rate_mag", 43, (_ACCEL, _GYRO, _MAG, _TIMER),
           "acceleration, angular rate, magnetometer"),
    _reply(0xCC, "accel_rate_mag_orient", 79, (_ACCEL, _GYRO, _MAG, _MATRIX, _TIMER),
           "acceleration, angular rate, magnetometer, orientation matrix"),
    _reply(0xCD, "gyro_bias", 19, (_vec("gyro_bias", "rad/s", "gyro_bias_radps"), _TIMER),
           "gyro bias captured by command 0xCD (layout inferred from the 19-byte length)"),
    _reply(0xCE, "euler", 19, (*_EULER, _TIMER), "Euler angles roll, pitch, yaw"),
    _reply(0xCF, "euler_rate", 31, (*_EULER, _GYRO, _TIMER), "Euler angles and angular rate"),
    _reply(0xD1, "temperatures", 15, (Field("temperature_words", "u16", (4,), "count", "temperature_words"),
                                      _TIMER), "4 raw temperature words (meaning unconfirmed, §1.2)"),
    _reply(0xD2, "stab_accel_rate_mag", 43, (_vec("stab_accel", "g", "stab_accel_mps2", G, "m/s^2"), _GYRO,
                                             _vec("stab_mag", "gauss", "stab_mag_gauss"), _TIMER),
           "gyro-stabilised acceleration, compensated angular rate, stabilised magnetometer"),
    _reply(0xD3, "delta_angle_velocity_mag", 43, (_DTHETA, _DVEL, _MAG, _TIMER),
           "delta angle, delta velocity, magnetometer"),
    _reply(0xDF, "quaternion", 23, (_vec("q", "1", "q", shape=(4,)), _TIMER),
           "orientation quaternion, scalar first (firmware ≥ 1.1.27 and flag 0x1000)"),
    # control replies
    _reply(0xC4, "continuous_mode", 8, (_u8("data_command"), _TIMER),
           "echo of set-continuous: the data command now streamed (0 = stopped)", is_data=False),
    _reply(0xD4, "mode", 4, (_u8("mode"),), "current mode (MODES)", _derive_mode, is_data=False),
    _reply(0xD5, "mode_preset", 4, (_u8("mode"),), "power-up mode (MODES)", _derive_mode, is_data=False),
    _reply(0xD6, "continuous_preset", 4, (_u8("data_command"),),
           "data command that continuous mode streams", is_data=False),
    _reply(0xD7, "timer", 7, (_TIMER,), "timer value after the command", is_data=False),
    _reply(0xD9, "comm_settings", 10, (_u8("port"), _u32("baud", "baud"), _u8("port_config"),
                                       Field("reserved", "pad", (1,))),
           "communication settings; layout assumed to echo the command's port, baud, config "
           "and reserved bytes (only the 10-byte length is confirmed, §1.3)", is_data=False),
    _reply(0xDB, "sampling_settings", 19, (
        _u16("decimation"), _u16("flags"), _u8("filter_window"), _u8("mag_window"),
        _u16("up_comp_s", "s"), _u16("north_comp_s", "s"), _u8("mag_power"), Field("reserved", "pad", (5,))),
           "sampling settings: rate = 1000/decimation Hz; bytes 1–4 confirmed, the rest assumed to echo "
           "the command's parameter bytes (§1.5)", _derive_sampling, is_data=False),
    _reply(0xE9, "firmware_version", 7, (_u32("version"),), "firmware number (1127 = 1.1.27)",
           _derive_firmware, is_data=False),
    _reply(0xEA, "device_id", 20, (_u8("selector"), Field("text", "str16", (), "", None)),
           "device identifier string, left-padded with spaces", _derive_device_id, is_data=False),
)


def _cmd(byte: int, name: str, confirm: bytes, params: tuple[Field, ...], reply: int | None,
         doc: str) -> Command:
    return Command(byte, name, confirm, params, reply, doc)


_SAMPLING_PARAMS = (
    _u8("function"), _u16("decimation"), _u16("flags"), _u8("filter_window"), _u8("mag_window"),
    _u16("up_comp_s", "s"), _u16("north_comp_s", "s"), _u8("mag_power"), Field("reserved", "pad", (5,)))

_COMMAND_LIST: tuple[Command, ...] = (
    _cmd(0xC4, "set_continuous", b"\xc1\x29", (_u8("data_command"),), 0xC4,
         "stream the data command (0 stops)"),
    _cmd(0xFA, "stop_continuous", b"\x75\xb4", (), None, "stop continuous mode; no reply"),
    _cmd(0xD4, "set_mode", b"\xa3\x47", (_u8("mode"),), 0xD4, "set (or read, mode 0) the mode"),
    _cmd(0xD5, "set_mode_preset", b"\xba\x89", (_u8("mode"),), 0xD5, "power-up mode"),
    _cmd(0xD6, "set_continuous_preset", b"\xc6\x6b", (_u8("data_command"),), 0xD6,
         "data command streamed in continuous mode"),
    _cmd(0xD7, "set_timer", b"\xc1\x29", (_u8("function"), _u32("value", "tick")), 0xD7,
         "function 0 read, 1 restart the timer at value, 2 restart the PPS counter"),
    _cmd(0xD9, "set_comm", b"\xc3\x55", (_u8("port"), _u8("function"), _u32("baud", "baud"),
                                         _u8("port_config"), Field("reserved", "pad", (1,))), 0xD9,
         "communication settings (function/config values differ between sources, §1.3)"),
    _cmd(0xDB, "set_sampling", b"\xa8\xb9", _SAMPLING_PARAMS, 0xDB,
         "function 0 read, 1 change, 2 change and save, 3 change and save without reply"),
    _cmd(0xCD, "capture_gyro_bias", b"\xc1\x29", (_u16("duration_ms", "ms"),), 0xCD,
         "average the gyros for duration_ms, reply with the bias"),
    _cmd(0xE9, "get_firmware", b"", (), 0xE9, "firmware version"),
    _cmd(0xEA, "get_device_id", b"", (_u8("selector"),), 0xEA, "identifier string (DEVICE_ID_KINDS)"),
    _cmd(0xFE, "reset", b"\x9e\x3a", (), None, "soft reset to default settings; no reply"),
)

REPLIES: dict[int, Reply] = {r.header: r for r in _REPLY_LIST}
"""Every reply the framer knows, by header byte."""
DATA_HEADERS: frozenset[int] = frozenset(r.header for r in _REPLY_LIST if r.is_data)
"""Sensor data replies; each is also a one-byte poll command (``poll_<name>``)."""
CONTROL_REPLY_HEADERS: frozenset[int] = frozenset(REPLIES) - DATA_HEADERS
COMMANDS: dict[int, Command] = {c.byte: c for c in _COMMAND_LIST}
for _h in sorted(DATA_HEADERS - {0xCD}):  # 0xCD needs its duration parameter
    COMMANDS[_h] = Command(_h, f"poll_{REPLIES[_h].name}", b"", (), _h, f"poll one {REPLIES[_h].name} reply")
REPLY_BY_NAME: dict[str, Reply] = {r.name: r for r in REPLIES.values()}
COMMAND_BY_NAME: dict[str, Command] = {c.name: c for c in COMMANDS.values()}

DEFAULT_SAMPLING = {"decimation": 10, "flags": 0x0003, "filter_window": 15, "mag_window": 15,
                    "up_comp_s": 10, "north_comp_s": 10, "mag_power": 0}
"""Power-up sampling settings assumed for the device (§1.5: decimation 10 = 100 Hz, filter
window 15, up/north compensation 10 s; flags 0x0003 = orientation + coning & sculling as PPZ
sets them; the magnetometer window default is not in the sources and taken equal to 15)."""


def _check_table() -> None:
    """The table is self-consistent: lengths add up, names are unique."""
    for r in REPLIES.values():
        body = sum(f.size for f in r.fields)
        if 1 + body + 2 != r.length:
            raise AssertionError(f"GX3 reply 0x{r.header:02X} {r.name}: fields give {1 + body + 2} bytes, "
                                 f"table says {r.length}")
    names = [r.name for r in REPLIES.values()] + [c.name for c in COMMANDS.values()]
    if len(names) != len(set(names)):
        raise AssertionError("GX3 message names are not unique")


_check_table()
