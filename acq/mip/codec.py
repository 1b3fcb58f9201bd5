"""Encode and decode single MIP packets by walking the table of :mod:`acq.mip.table`.

Pure functions, no I/O. :func:`decode` checks a whole packet (sync, length, Fletcher
checksum, fields tiling the payload) and returns one :class:`acq.message.Message`;
:func:`encode` is its inverse; :func:`build` makes a Message the way the device would see it
(``build(type, **fields) == decode(encode(Message("mip", type, fields)))``), filling fields
not given with zero, like pyubx2.

A packet is one Message (``protocol="mip"``), its fields merged (naming rules: module
docstring of :mod:`acq.mip.table`). Fields the table does not know, a known field with the
wrong length, or a second copy of a field already merged stay undecoded in
``raw["unknown_fields"]`` as ``(descriptor, data bytes)`` pairs; :func:`encode` writes them
back after the known fields.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from functools import cache
from itertools import accumulate

import numpy as np

from acq.errors import ProtocolError
from acq.message import Message
from acq.mip.table import (
    ACK_DESCRIPTOR,
    CHECKSUM_LEN,
    FIELDS,
    HEADER_LEN,
    IMU_SET,
    MAX_PAYLOAD,
    MESSAGES,
    SYNC,
    FieldSpec,
    Member,
    Repeat,
    field_spec,
)

__all__ = ["build", "decode", "decode_field", "decode_payload", "encode", "encode_field", "fletcher",
           "packet", "split_fields", "valid_descriptor_set"]

_IMU_SPEC_OF_NAME = {name: spec for (dset, _), spec in FIELDS.items() if dset == IMU_SET
                     for name in spec.si_names}


@cache
def _struct(fmt: str) -> struct.Struct:
    return struct.Struct(fmt)


# -- framing -------------------------------------------------------------------------------
def fletcher(data, start: int = 0, end: int | None = None) -> int:
    """MIP checksum of ``data[start:end]``: ``a += byte; b += a`` (mod 256), as ``(a << 8) | b``
    (gx3.md §2.1; ``a`` is sent first)."""
    view = memoryview(data)[start:end]
    return ((sum(view) & 0xFF) << 8) | (sum(accumulate(view)) & 0xFF)


def valid_descriptor_set(descriptor_set: int) -> bool:
    """0x01–0xEF: 0x00 is invalid and 0xF0–0xFF reserved (MIP SDK ``mip_descriptors.h``)."""
    return 0x01 <= descriptor_set < 0xF0


def split_fields(buf, start: int, end: int) -> list[tuple[int, int, int]] | None:
    """``(descriptor, data start, data end)`` of each field of ``buf[start:end]``, or None when
    the field lengths do not tile the payload exactly."""
    out = []
    i = start
    while i < end:
        if i + 2 > end:
            return None
        n = buf[i]
        if n < 2 or i + n > end:
            return None
        out.append((buf[i + 1], i + 2, i + n))
        i += n
    return out


def packet(descriptor_set: int, payload: bytes) -> bytes:
    """Header + ``payload`` + checksum."""
    if not valid_descriptor_set(descriptor_set):
        raise ProtocolError(f"MIP descriptor set 0x{descriptor_set:02X} is not 0x01–0xEF")
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"MIP payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = SYNC + bytes((descriptor_set, len(payload))) + payload
    return body + fletcher(body).to_bytes(2, "big")


# -- one field -----------------------------------------------------------------------------
def decode_field(spec: FieldSpec, data: bytes) -> tuple[dict, dict] | None:
    """``(raw, si)`` dicts of one field's data (header excluded), or None when ``data`` does not
    have the layout of ``spec``."""
    whole = spec.fixed_struct
    if whole is not None:
        if len(data) != whole.size:
            return None
        return _split_values(spec.members, whole.unpack(data))
    raw: dict = {}
    si: dict = {}
    off = 0
    size = len(data)
    for m in spec.members:
        if m.when is not None and raw.get(m.when[0]) != m.when[1]:
            _put_absent(m, si)
            continue
        if isinstance(m, Repeat):
            if off + m.count_struct.size > size:
                return None
            (n,) = m.count_struct.unpack_from(data, off)
            off += m.count_struct.size
            end = off + n * m.item_struct.size
            if end > size:
                return None
            items = tuple(m.item_struct.iter_unpack(data[off:end]))
            off = end
            raw[m.raw] = items
            si[m.si] = items
            continue
        if off + m.size > size:
            return None
        part_raw, part_si = _split_values((m,), _struct(">" + m.struct_format).unpack_from(data, off))
        off += m.size
        raw.update(part_raw)
        si.update(part_si)
    return (raw, si) if off == size else None


def _split_values(members, values: tuple) -> tuple[dict, dict]:
    """Raw and SI dicts of fixed members from their unpacked ``values`` (in order)."""
    raw: dict = {}
    si: dict = {}
    i = 0
    for m in members:
        if m.shape:
            value = np.array(values[i:i + m.count], dtype=m.native_dtype)
            if len(m.shape) > 1:
                value = value.reshape(m.shape)
            value.flags.writeable = False
            i += m.count
        else:
            value = values[i]
            i += 1
        raw[m.raw] = value
        for name, conv in m.si:
            si[name] = conv.to_si(value)
    return raw, si


def encode_field(spec: FieldSpec, fields: Mapping) -> bytes:
    """One field (header included) from SI ``fields``; members not given are zero."""
    raw: dict = {}
    parts: list[bytes] = []
    for m in spec.members:
        if m.when is not None and raw.get(m.when[0]) != m.when[1]:
            continue
        try:
            if isinstance(m, Repeat):
                items = tuple(tuple(int(v) for v in item) for item in (fields.get(m.si) or ()))
                parts.append(m.count_struct.pack(len(items)))
                parts.extend(m.item_struct.pack(*it) for it in items)
                raw[m.raw] = items
                continue
            name, conv = m.si[0]
            value = fields.get(name)
            raw_value = _default(m) if value is None else conv.from_si(value)
            if m.shape:
                flat = np.asarray(raw_value, dtype=np.float64).reshape(-1)
                if flat.size != m.count:
                    raise ValueError(f"needs {m.count} values, got {flat.size}")
                packed = _struct(">" + m.struct_format).pack(*flat.tolist())
            else:
                packed = _struct(">" + m.struct_format).pack(raw_value)
        except (struct.error, ValueError, TypeError, OverflowError) as exc:
            shown = m.si if isinstance(m, Repeat) else m.si[0][0]
            raise ProtocolError(f"MIP {spec.name}: cannot encode {shown}={fields.get(shown)!r} ({exc})") \
                from None
        raw[m.raw] = raw_value
        parts.append(packed)
    data = b"".join(parts)
    if len(data) + 2 > MAX_PAYLOAD:
        raise ProtocolError(f"MIP {spec.name}: field of {len(data) + 2} bytes exceeds {MAX_PAYLOAD}")
    return bytes((len(data) + 2, spec.descriptor)) + data


# -- whole packets -------------------------------------------------------------------------
def decode(data: bytes) -> Message:
    """Message of one complete packet; :class:`ProtocolError` names what is wrong with it."""
    data = bytes(data)
    if len(data) < HEADER_LEN + CHECKSUM_LEN:
        raise ProtocolError(f"MIP packet of {len(data)} bytes is shorter than the 6-byte minimum")
    if data[:2] != SYNC:
        raise ProtocolError(f"MIP packet starts with {data[:2].hex(' ')}, not 75 65")
    if len(data) != data[3] + HEADER_LEN + CHECKSUM_LEN:
        raise ProtocolError(f"MIP packet of {len(data)} bytes, its length byte says {data[3] + 6}")
    want, got = fletcher(data, 0, len(data) - 2), int.from_bytes(data[-2:], "big")
    if want != got:
        raise ProtocolError(f"MIP checksum 0x{got:04X} does not match the computed 0x{want:04X}")
    return decode_payload(data[2], data, HEADER_LEN, len(data) - CHECKSUM_LEN)


def decode_payload(descriptor_set: int, buf, start: int, end: int) -> Message:
    """Message of the payload ``buf[start:end]`` of a packet whose checksum was verified."""
    if not valid_descriptor_set(descriptor_set):
        raise ProtocolError(f"MIP descriptor set 0x{descriptor_set:02X} is not 0x01–0xEF")
    located = split_fields(buf, start, end)
    if located is None:
        raise ProtocolError(f"MIP 0x{descriptor_set:02X} packet: field lengths do not tile its payload")
    decoded = []
    for desc, a, b in located:
        data = bytes(buf[a:b])
        spec = field_spec(descriptor_set, desc)
        decoded.append((desc, data, spec, None if spec is None else decode_field(spec, data)))
    mtype, allowed = _message_type(descriptor_set, decoded)
    fields: dict = {"descriptor_set": descriptor_set} if mtype in ("ack", "unknown") else {}
    raw: dict = {}
    unknown = []
    used = set()
    for desc, data, _, result in decoded:
        if result is None or desc in used or (allowed is not None and desc not in allowed):
            unknown.append((desc, data))
            continue
        used.add(desc)
        raw.update(result[0])
        fields.update(result[1])
    if unknown:
        raw["unknown_fields"] = tuple(unknown)
    return Message("mip", mtype, fields, raw)


def _message_type(descriptor_set: int, decoded) -> tuple[str, set | None]:
    """Message type of a packet and the field descriptors that merge into it (None: any)."""
    if descriptor_set == IMU_SET:
        return "imu", None
    if descriptor_set >= 0x80:
        return "unknown", set()
    good = [(desc, spec) for desc, _, spec, result in decoded if result is not None]
    if any(desc == ACK_DESCRIPTOR for desc, _ in good):
        for desc, spec in good:
            if desc >= 0x80 and desc != ACK_DESCRIPTOR:
                return spec.message, {ACK_DESCRIPTOR, desc}
        return "ack", {ACK_DESCRIPTOR}
    for desc, spec in good:
        if desc < 0x80:
            return spec.message, {desc}
    return "unknown", set()


def encode(msg: Message) -> bytes:
    """Packet bytes of a Message as :func:`decode` returns it (SI fields, unknown fields last)."""
    if msg.protocol != "mip":
        raise ProtocolError(f"cannot encode a {msg.protocol} message as MIP")
    if msg.type not in MESSAGES:
        raise ProtocolError(f"unknown MIP message type {msg.type!r} (known: {', '.join(sorted(MESSAGES))})")
    descriptor_set, descriptors = MESSAGES[msg.type]
    fields = msg.fields
    if descriptor_set is None:
        if "descriptor_set" not in fields:
            raise ProtocolError(f"MIP {msg.type} message needs a descriptor_set field")
        descriptor_set = int(fields["descriptor_set"])
    if msg.type == "imu":
        specs = _imu_specs(fields)
    else:
        specs = []
        for desc in descriptors:
            spec = field_spec(descriptor_set, desc)
            if spec is None:
                raise ProtocolError(f"MIP {msg.type}: no field 0x{desc:02X} in descriptor set "
                                    f"0x{descriptor_set:02X}")
            specs.append(spec)
    payload = b"".join(encode_field(spec, fields) for spec in specs)
    for desc, data in msg.raw.get("unknown_fields", ()):
        payload += bytes((len(data) + 2, desc)) + bytes(data)
    return packet(descriptor_set, payload)


def _imu_specs(fields: Mapping) -> list[FieldSpec]:
    specs: list[FieldSpec] = []
    for name in fields:
        spec = _IMU_SPEC_OF_NAME.get(name)
        if spec is None:
            raise ProtocolError(f"MIP imu message has no field {name!r} "
                                f"(known: {', '.join(_IMU_SPEC_OF_NAME)})")
        if spec not in specs:
            specs.append(spec)
    return specs


def build(type: str, **fields) -> Message:
    """A Message as the device would send or receive it: encoded, then decoded."""
    return decode(encode(Message("mip", type, fields)))


# -- helpers -------------------------------------------------------------------------------
def _default(m: Member):
    if m.code == "C16":
        return b" " * 16
    return np.zeros(m.shape) if m.shape else 0


def _put_absent(m, si: dict) -> None:
    if isinstance(m, Repeat):
        si[m.si] = m.absent()
    else:
        for name, _ in m.si:
            si[name] = m.absent()

