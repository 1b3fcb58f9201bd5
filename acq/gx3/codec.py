"""Encode and decode GX3 single-byte frames by walking :mod:`acq.gx3.table` (no I/O).

Replies (device → host): :func:`decode` checks length and checksum and returns a
:class:`~acq.message.Message` whose ``fields`` are SI (``accel_mps2`` in m/s² = g × 9.80665,
``gyro_radps``, ``ticks`` and ``device_time_s`` = ticks / 62 500, …) and whose ``raw`` keeps
the values as sent (g, gauss, the header byte). :func:`encode` is its inverse: it takes a
message, or a name and values (raw names in vendor units, or SI names), missing values being
zero. :func:`decode_records` decodes many frames of one type at once from a numpy structured
array (:func:`record_dtype`), with results identical to :func:`decode`.

Commands (host → device) have no checksum: command byte, confirm bytes, parameters
(§1.3). The builders (:func:`stop`, :func:`set_continuous`, …) return the exact bytes;
:func:`decode_command` parses them back (the emulator's side).

Floats are big-endian unless ``little_endian`` (0xDB flag 0x0010); integers always big-endian
(assumption documented in :mod:`acq.gx3.table`).
"""

from __future__ import annotations

import struct
from functools import cache
from typing import Any

import numpy as np

from acq.errors import ProtocolError
from acq.gx3.table import (
    COMMAND_BY_NAME,
    COMMANDS,
    DATA_HEADERS,
    DEFAULT_SAMPLING,
    MODES,
    REPLIES,
    REPLY_BY_NAME,
    TICKS_PER_S,
    Command,
    Field,
    Reply,
)
from acq.message import Message

__all__ = [
    "capture_gyro_bias", "checksum", "command_spec", "decode", "decode_command", "decode_records",
    "device_id", "encode", "firmware", "plausible", "poll", "record_dtype", "reply_spec", "reset",
    "sampling_settings", "set_comm", "set_continuous", "set_continuous_preset", "set_mode", "set_mode_preset",
    "set_timer", "stop",
]

PROTOCOL = "gx3"
_INT_FMT = {"u32": "I", "u16": "H", "u8": "B"}
_INT_MAX = {"u32": 0xFFFFFFFF, "u16": 0xFFFF, "u8": 0xFF}
_NP_INT = {"u32": "u4", "u16": "u2", "u8": "u1"}
_PRINTABLE = frozenset(range(0x20, 0x7F))
_F32 = struct.Struct(">f")


def checksum(data: bytes | bytearray | memoryview) -> int:
    """16-bit sum of ``data`` (§1.1): the checksum of a frame is that of all but its last 2 bytes."""
    return sum(data) & 0xFFFF


# ------------------------------------------------------------------------------------------
# Layouts compiled from the table
class _Layout:
    """Struct segments of one field list, grouped by byte order: ``(struct, offset, value count)``."""

    def __init__(self, fields: tuple[Field, ...], start: int, little_endian: bool):
        self.segments: list[tuple[struct.Struct, int, int]] = []
        order, fmt, seg_start, offset, n = None, "", start, start, 0
        for f in fields:
            f_order = "<" if (f.code == "f32" and little_endian) else ">"
            if f.code in ("str16", "pad"):
                part = f"{f.size}s"
            else:
                part = f"{f.count}{'f' if f.code == 'f32' else _INT_FMT[f.code]}"
            if f_order != order and fmt:
                self.segments.append((struct.Struct(order + fmt), seg_start, n))
                fmt, seg_start, n = "", offset, 0
            order, fmt = f_order, fmt + part
            offset += f.size
            n += 1 if f.code in ("str16", "pad") else f.count
        if fmt:
            self.segments.append((struct.Struct(order + fmt), seg_start, n))

    def unpack(self, data) -> list:
        values: list = []
        for st, off, _ in self.segments:
            values.extend(st.unpack_from(data, off))
        return values

    def pack(self, values: list) -> bytes:
        out, i = [], 0
        for st, _, n in self.segments:
            out.append(st.pack(*values[i:i + n]))
            i += n
        return b"".join(out)


@cache
def _reply_layout(header: int, little_endian: bool) -> _Layout:
    return _Layout(REPLIES[header].fields, 1, little_endian)


@cache
def _command_layout(byte: int) -> _Layout:
    cmd = COMMANDS[byte]
    return _Layout(cmd.params, 1 + len(cmd.confirm), False)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _split_values(fields: tuple[Field, ...], values: list) -> dict[str, Any]:
    """Wire values (flat) → raw values per field: scalars, read-only float64/int64 arrays, str, bytes."""
    raw: dict[str, Any] = {}
    i = 0
    for f in fields:
        if f.code in ("str16", "pad"):
            v = values[i]
            raw[f.name] = v.decode("latin-1") if f.code == "str16" else v
            i += 1
        elif f.shape:
            n = f.count
            dtype = np.float64 if f.code == "f32" else np.int64
            raw[f.name] = _readonly(np.array(values[i:i + n], dtype=dtype).reshape(f.shape))
            i += n
        else:
            raw[f.name] = values[i]
            i += 1
    return raw


def _si_values(spec_fields: tuple[Field, ...], raw: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in spec_fields:
        if f.si_name is None:
            continue
        v = raw[f.name]
        if f.scale is not None:
            v = _readonly(v * f.scale) if isinstance(v, np.ndarray) else v * f.scale
        out[f.si_name] = v
        if f.si_name == "ticks":
            out["device_time_s"] = v / TICKS_PER_S
    return out


# ------------------------------------------------------------------------------------------
# Replies
def reply_spec(header: int) -> Reply:
    """The table entry of a reply header, or ProtocolError naming the byte."""
    try:
        return REPLIES[header]
    except KeyError:
        raise ProtocolError(f"GX3: unknown reply header 0x{header:02X}") from None


def decode(frame: bytes | bytearray | memoryview, *, little_endian: bool = False) -> Message:
    """One complete reply frame → Message (SI ``fields``, as-sent ``raw`` with ``header``).

    Raises ProtocolError for an empty frame, an unknown header, a wrong length or a bad checksum.
    """
    if len(frame) == 0:
        raise ProtocolError("GX3: empty frame")
    spec = reply_spec(frame[0])
    if len(frame) != spec.length:
        raise ProtocolError(f"GX3 0x{spec.header:02X} {spec.name}: frame has {len(frame)} bytes, "
                            f"expected {spec.length}")
    sent = frame[-2] << 8 | frame[-1]
    computed = checksum(frame[:-2])
    if sent != computed:
        raise ProtocolError(f"GX3 0x{spec.header:02X} {spec.name}: checksum 0x{sent:04X} sent, "
                            f"0x{computed:04X} computed")
    return _decode_unchecked(spec, frame, little_endian)


def _decode_unchecked(spec: Reply, frame, little_endian: bool) -> Message:
    raw = _split_values(spec.fields, _reply_layout(spec.header, little_endian).unpack(frame))
    fields = _si_values(spec.fields, raw)
    if spec.derive is not None:
        fields.update(spec.derive(raw))
    raw = {"header": spec.header, **raw}
    return Message(PROTOCOL, spec.name, fields, raw)


def plausible(frame: bytes | bytearray | memoryview) -> bool:
    """Cheap sanity check of a checksum-valid control reply (data replies always pass).

    Control replies are short, so a header byte inside float data followed by bytes that
    happen to sum right would pass the 16-bit checksum 1 time in 65 536; these checks on
    their integer fields (never on floats, whose byte order may change) reject most such
    false frames: echoed data commands must be data commands, modes 0–5, ports 1–3,
    decimation ≥ 1, filter windows 1–32, identifier strings printable ASCII.
    """
    h = frame[0]
    if h in DATA_HEADERS:
        return True
    if h == 0xC4:
        return frame[1] == 0 or frame[1] in DATA_HEADERS
    if h in (0xD4, 0xD5):
        return frame[1] in MODES
    if h == 0xD6:
        return frame[1] in DATA_HEADERS
    if h == 0xD9:
        return 1 <= frame[1] <= 3
    if h == 0xDB:
        return (frame[1] << 8 | frame[2]) >= 1 and 1 <= frame[5] <= 32 and 1 <= frame[6] <= 32
    if h == 0xE9:
        return (frame[1] << 24 | frame[2] << 16 | frame[3] << 8 | frame[4]) <= 99_999
    if h == 0xEA:
        return frame[1] <= 3 and all(b in _PRINTABLE for b in frame[2:18])
    return True


# ------------------------------------------------------------------------------------------
# Encoding
def _wire_value(f: Field, value, where: str):
    """A raw value → what struct packs for field ``f`` (flat list for arrays)."""
    try:
        if f.code == "str16":
            text = str(value).encode("ascii")
            if len(text) > 16:
                raise ProtocolError(f"{where}: {f.name} {value!r} is longer than 16 characters")
            return [text.rjust(16)]
        if f.code == "pad":
            data = bytes(value)
            if len(data) != f.size:
                raise ProtocolError(f"{where}: {f.name} needs {f.size} bytes, got {len(data)}")
            return [data]
        arr = np.asarray(value, dtype=np.float64 if f.code == "f32" else object)
        if arr.shape != f.shape:
            raise ProtocolError(f"{where}: {f.name} needs shape {f.shape}, got {arr.shape}")
        flat = arr.reshape(-1).tolist()
        if f.code == "f32":
            for v in flat:
                try:
                    _F32.pack(v)
                except OverflowError:
                    raise ProtocolError(f"{where}: {f.name} value {v!r} does not fit a float32") from None
            return flat
        out = []
        for v in flat:
            iv = int(v)
            if iv != v or not 0 <= iv <= _INT_MAX[f.code]:
                raise ProtocolError(f"{where}: {f.name} value {v!r} is not a {f.code}")
            out.append(iv)
        return out
    except (TypeError, ValueError, UnicodeEncodeError) as exc:
        raise ProtocolError(f"{where}: bad value for {f.name}: {value!r} ({exc})") from None


def _default(f: Field):
    if f.code == "str16":
        return ""
    if f.code == "pad":
        return bytes(f.size)
    return np.zeros(f.shape) if f.shape else 0


def _collect(fields: tuple[Field, ...], message: Message | None, values: dict[str, Any], where: str) -> list:
    """Wire values for ``fields``: explicit values (raw or SI name), then the message's raw, then SI."""
    known = {f.name for f in fields} | {f.si_name for f in fields if f.si_name}
    if "device_time_s" in values:
        raise ProtocolError(f"{where}: device_time_s is derived from the timer; give ticks instead")
    extra = set(values) - known
    if extra:
        raise ProtocolError(f"{where}: unknown field(s) {', '.join(sorted(extra))}; "
                            f"known: {', '.join(sorted(known))}")
    wire: list = []
    for f in fields:
        if f.name in values:
            raw = values[f.name]
        elif f.si_name in values:
            raw = _from_si(f, values[f.si_name])
        elif message is not None and f.name in message.raw:
            raw = message.raw[f.name]
        elif message is not None and f.si_name in message.fields:
            raw = _from_si(f, message.fields[f.si_name])
        else:
            raw = _default(f)
        wire.extend(_wire_value(f, raw, where))
    return wire


def _from_si(f: Field, value):
    if f.scale is None:
        return value
    try:
        return np.asarray(value, dtype=np.float64) / f.scale
    except (TypeError, ValueError):
        raise ProtocolError(f"GX3: bad SI value for {f.si_name}: {value!r}") from None


def encode(message: Message | str, *, little_endian: bool = False, **values) -> bytes:
    """Bytes of a reply (with checksum) or a command (without) from a Message or a type name.

    ``values`` override fields by raw name (vendor units: ``accel`` in g) or SI name
    (``accel_mps2`` in m/s²); a message supplies the rest (its raw values first, so a decoded
    frame re-encodes to the same bytes); anything still missing is zero (strings: spaces).
    """
    msg = message if isinstance(message, Message) else None
    name = msg.type if msg is not None else message
    if msg is not None and msg.protocol != PROTOCOL:
        raise ProtocolError(f"GX3: cannot encode a {msg.protocol} message")
    if name in REPLY_BY_NAME:
        spec = REPLY_BY_NAME[name]
        wire = _collect(spec.fields, msg, values, f"GX3 0x{spec.header:02X} {spec.name}")
        body = bytes((spec.header,)) + _reply_layout(spec.header, little_endian).pack(wire)
        return body + checksum(body).to_bytes(2, "big")
    if name in COMMAND_BY_NAME:
        cmd = COMMAND_BY_NAME[name]
        wire = _collect(cmd.params, msg, values, f"GX3 command 0x{cmd.byte:02X} {cmd.name}")
        return bytes((cmd.byte,)) + cmd.confirm + _command_layout(cmd.byte).pack(wire)
    raise ProtocolError(f"GX3: unknown message type {name!r}")


# ------------------------------------------------------------------------------------------
# Commands (host → device)
def command_spec(byte: int) -> Command:
    """The table entry of a command byte, or ProtocolError naming the byte."""
    try:
        return COMMANDS[byte]
    except KeyError:
        raise ProtocolError(f"GX3: unknown command byte 0x{byte:02X}") from None


def decode_command(data: bytes | bytearray | memoryview) -> Message:
    """A complete command → Message (``fields`` = parameters, ``raw["command"]`` = byte).

    Raises ProtocolError for an unknown byte, a wrong length or wrong confirm bytes.
    """
    if len(data) == 0:
        raise ProtocolError("GX3: empty command")
    cmd = command_spec(data[0])
    if len(data) != cmd.length:
        raise ProtocolError(f"GX3 command 0x{cmd.byte:02X} {cmd.name}: {len(data)} bytes, "
                            f"expected {cmd.length}")
    confirm = bytes(data[1:1 + len(cmd.confirm)])
    if confirm != cmd.confirm:
        raise ProtocolError(f"GX3 command 0x{cmd.byte:02X} {cmd.name}: confirm bytes {confirm.hex(' ')}, "
                            f"expected {cmd.confirm.hex(' ')}")
    raw = _split_values(cmd.params, _command_layout(cmd.byte).unpack(data))
    fields = {f.si_name: raw[f.name] for f in cmd.params if f.si_name}
    return Message(PROTOCOL, cmd.name, fields, {"command": cmd.byte, **raw})


def stop() -> bytes:
    """Stop continuous mode: ``FA 75 B4`` (no reply)."""
    return encode("stop_continuous")


def set_continuous(data_command: int = 0xCC) -> bytes:
    """Stream ``data_command`` continuously: ``C4 C1 29 cmd`` (8-byte echo ``continuous_mode``)."""
    _check_data_command(data_command, allow_zero=True)
    return encode("set_continuous", data_command=data_command)


def set_mode(mode: int) -> bytes:
    """``D4 A3 47 m`` (MODES; 0 reads): 4-byte ``mode`` reply."""
    _check_mode(mode)
    return encode("set_mode", mode=mode)


def set_mode_preset(mode: int) -> bytes:
    """``D5 BA 89 m``: power-up mode, 4-byte ``mode_preset`` reply."""
    _check_mode(mode)
    return encode("set_mode_preset", mode=mode)


def set_continuous_preset(data_command: int) -> bytes:
    """``D6 C6 6B cmd``: the data command continuous mode streams; 4-byte reply."""
    _check_data_command(data_command, allow_zero=True)
    return encode("set_continuous_preset", data_command=data_command)


def set_timer(value: int = 0, function: int = 1) -> bytes:
    """``D7 C1 29 f value``: f 0 read, 1 restart the timer at ``value`` ticks, 2 restart PPS."""
    if function not in (0, 1, 2):
        raise ProtocolError(f"GX3 set_timer: function must be 0, 1 or 2, got {function!r}")
    return encode("set_timer", function=function, value=value)


def set_comm(baud: int, port: int = 1, function: int = 1, port_config: int = 2) -> bytes:
    """``D9 C3 55 port f baud cfg 0``: change the baud rate (defaults as OH, §1.3); 10-byte reply."""
    if not 1 <= port <= 3:
        raise ProtocolError(f"GX3 set_comm: port must be 1–3, got {port!r}")
    return encode("set_comm", port=port, function=function, baud=baud, port_config=port_config)


def sampling_settings(function: int = 0, **settings) -> bytes:
    """``DB A8 B9 f`` + 16 bytes: read (f=0, all zero) or change (f=1, 2, 3) the sampling settings.

    ``settings`` (when changing): decimation (rate = 1000/decimation Hz), flags, filter_window,
    mag_window (1–32), up_comp_s, north_comp_s, mag_power; unspecified ones take
    :data:`~acq.gx3.table.DEFAULT_SAMPLING`.
    """
    if function not in (0, 1, 2, 3):
        raise ProtocolError(f"GX3 sampling_settings: function must be 0–3, got {function!r}")
    unknown = set(settings) - set(DEFAULT_SAMPLING)
    if unknown:
        raise ProtocolError(f"GX3 sampling_settings: unknown setting(s) {', '.join(sorted(unknown))}")
    if function == 0:
        if settings:
            raise ProtocolError("GX3 sampling_settings: a read (function 0) takes no settings")
        return encode("set_sampling", function=0)
    values = {**DEFAULT_SAMPLING, **settings}
    if not 1 <= values["decimation"] <= 0xFFFF:
        raise ProtocolError(f"GX3 sampling_settings: decimation must be 1–65535, "
                            f"got {values['decimation']!r}")
    for key in ("filter_window", "mag_window"):
        if not 1 <= values[key] <= 32:
            raise ProtocolError(f"GX3 sampling_settings: {key} must be 1–32, got {values[key]!r}")
    return encode("set_sampling", function=function, **values)


def capture_gyro_bias(duration_ms: int = 10_000) -> bytes:
    """``CD C1 29 ms``: capture the gyro bias over ``duration_ms``; 19-byte ``gyro_bias`` reply."""
    return encode("capture_gyro_bias", duration_ms=duration_ms)


def firmware() -> bytes:
    """``E9``: firmware version; 7-byte reply, ``fields["firmware"]`` like "1.1.27"."""
    return encode("get_firmware")


def device_id(selector: int = 2) -> bytes:
    """``EA sel``: 0 model number, 1 serial number, 2 model name, 3 options; 20-byte reply."""
    if selector not in (0, 1, 2, 3):
        raise ProtocolError(f"GX3 device_id: selector must be 0–3, got {selector!r}")
    return encode("get_device_id", selector=selector)


def reset() -> bytes:
    """``FE 9E 3A``: soft reset to default settings (no reply)."""
    return encode("reset")


def poll(data_command: int) -> bytes:
    """One byte: poll a single data reply (0xCD needs :func:`capture_gyro_bias`)."""
    _check_data_command(data_command, allow_zero=False)
    if data_command not in COMMANDS:
        raise ProtocolError(f"GX3 poll: 0x{data_command:02X} is not a one-byte poll")
    return bytes((data_command,))


def _check_data_command(cmd: int, *, allow_zero: bool) -> None:
    if not ((allow_zero and cmd == 0) or cmd in DATA_HEADERS):
        raise ProtocolError(f"GX3: 0x{cmd:02X} is not a data command "
                            f"(known: {', '.join(f'0x{h:02X}' for h in sorted(DATA_HEADERS))})")


def _check_mode(mode: int) -> None:
    if mode not in MODES:
        raise ProtocolError(f"GX3: mode must be one of {sorted(MODES)}, got {mode!r}")


# ------------------------------------------------------------------------------------------
# Vectorised decoding
@cache
def record_dtype(header: int, little_endian: bool = False) -> np.dtype:
    """numpy structured dtype of one whole reply frame (header, fields, checksum), as sent."""
    spec = reply_spec(header)
    parts: list[tuple] = [("header", "u1")]
    for f in spec.fields:
        if f.code == "str16":
            parts.append((f.name, "S16"))
        elif f.code == "pad":
            parts.append((f.name, f"V{f.size}"))
        else:
            kind = ("<f4" if little_endian else ">f4") if f.code == "f32" else ">" + _NP_INT[f.code]
            parts.append((f.name, kind, f.shape) if f.shape else (f.name, kind))
    parts.append(("checksum", ">u2"))
    dt = np.dtype(parts)
    if dt.itemsize != spec.length:
        raise AssertionError(f"record dtype of 0x{header:02X} has {dt.itemsize} bytes, "
                             f"expected {spec.length}")
    return dt


@cache
def _float_block(header: int, little_endian: bool) -> tuple[np.dtype, list[tuple[Field, int]]] | None:
    """A dtype viewing all float fields of a reply as one ``floats`` (nf,) field, and each field's column.

    None when the float fields are not contiguous (they are in every GX3 data reply).
    """
    spec = REPLIES[header]
    floats = [f for f in spec.fields if f.code == "f32"]
    if not floats:
        return None
    first = spec.fields.index(floats[0])
    if spec.fields[first:first + len(floats)] != tuple(floats):
        return None
    base = record_dtype(header, little_endian)
    offset = base.fields[floats[0].name][1]
    columns, col = [], 0
    for f in floats:
        columns.append((f, col))
        col += f.count
    dt = np.dtype({"names": ["floats"], "formats": [(base.fields[floats[0].name][0].base, (col,))],
                   "offsets": [offset], "itemsize": base.itemsize})
    return dt, columns


def decode_records(records: np.ndarray, header: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Decode N data frames of one type: ``(fields, raw)`` dicts of read-only arrays.

    records : (N,) array of :func:`record_dtype` (checksums already verified).
    fields : SI columns, (N, *shape) float64 (``accel_mps2`` (N, 3) m/s², μ …), ``ticks``
    (N,) int64, ``device_time_s`` (N,) s. raw : as-sent columns (``accel`` (N, 3) g, ``timer``).
    Element values equal those of :func:`decode` on each frame. All float fields are
    converted in one pass (byte swap, then widening), the columns being views of it.
    """
    spec = reply_spec(header)
    if not spec.is_data:
        raise ProtocolError(f"GX3 0x{header:02X} {spec.name}: only data replies decode in batch")
    n = len(records)
    little_endian = records.dtype[spec.fields[0].name].base.str[0] == "<"
    block = _float_block(header, little_endian)
    float_cols: dict[str, np.ndarray] = {}
    with np.errstate(invalid="ignore"):
        if block is not None:
            dt, columns = block
            wide = records.view(dt)["floats"].astype(np.float32).astype(np.float64)
            wide.flags.writeable = False
            for f, col in columns:
                float_cols[f.name] = wide[:, col:col + f.count].reshape((n, *f.shape))
        raw: dict[str, np.ndarray] = {}
        fields: dict[str, np.ndarray] = {}
        for f in spec.fields:
            v = float_cols.get(f.name)
            if v is None:
                v = _readonly(records[f.name].astype(np.float64 if f.code == "f32" else np.int64))
            raw[f.name] = v
            if f.si_name is None:
                continue
            si = v if f.scale is None else _readonly(v * f.scale)
            fields[f.si_name] = si
            if f.si_name == "ticks":
                fields["device_time_s"] = _readonly(si / TICKS_PER_S)
    return fields, raw
