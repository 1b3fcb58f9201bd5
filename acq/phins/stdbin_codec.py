"""iXblue PHINS Std Bin codec: one frame's bytes ↔ :class:`acq.message.Message`, no I/O.

Both directions walk the one table of :mod:`acq.phins.stdbin_table`. A decoded frame is
``Message(protocol="stdbin", type="nav")`` for every version 2–5 (the version is the field
``version``). Its ``fields`` are SI values in polecal frames under the names of
:func:`acq.phins.stdbin_table.field_docs` (scalars are Python numbers, vectors tuples, beacon ids
bytes, status words ints, and for the INS algorithm/system/user words also the tuple of their
flag names from :mod:`acq.phins.status`); its ``raw`` holds every value as sent, keyed
``"<block>.<field>"`` (header: ``"header.<field>"``, plus ``"header.magic"`` and
``"checksum"``), in native units and signs.

Decoding is compiled once per layout (version + masks): the table's conversions are turned
into Python source for one ``struct`` unpack and one tuple of converted values
(:class:`Decoder`), so the streaming framer decodes ≈ 10⁵ frames/s of a typical layout on one
core (bench/results_stdbin.md). :mod:`acq.phins.stdbin_batch` applies the same conversions to numpy
columns; tests hold the two to bit-identical results.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Iterable, Mapping
from functools import lru_cache
from typing import Any

from acq.errors import ProtocolError
from acq.message import Message
from acq.phins.status import algo_flags, system_flags, user_flags
from acq.phins.stdbin_table import (
    BLOCKS_BY_NAME,
    GROUPS,
    HEADER_SI,
    HEADERS,
    MAGIC,
    TICKS_PER_S,
    Layout,
    Si,
    layout,
    layout_for_blocks,
)

__all__ = [
    "MESSAGE_TYPE",
    "PROTOCOL",
    "Decoder",
    "checksum",
    "days_from_civil",
    "decode",
    "decoder",
    "encode",
    "encode_message",
    "encode_raw",
    "utc_seconds",
]

PROTOCOL = "stdbin"
MESSAGE_TYPE = "nav"
_NAN = math.nan


def checksum(data) -> int:
    """Std Bin checksum: unsigned byte sum modulo 2**32 (phins.md §2.1)."""
    return sum(data) & 0xFFFFFFFF


def days_from_civil(year, month, day):
    """Days since 1970-01-01 of a proleptic Gregorian date (ints or numpy int arrays).

    H. Hinnant's ``days_from_civil``, written without branches so that it vectorises.
    """
    y = year - (month <= 2)
    era = y // 400
    yoe = y - era * 400
    doy = (153 * ((month + 9) % 12) + 2) // 5 + day - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    return era * 146097 + doe - 719468


def _month_days(year, month):
    return days_from_civil(year + month // 12, month % 12 + 1, 1) - days_from_civil(year, month, 1)


def utc_seconds(year: int, month: int, day: int, ticks: int) -> float:
    """Seconds since 1970 of ``day.month.year`` 00:00 plus ``ticks`` × 100 µs (NaN: no such date).

    The system-date block plus the frame validity time (phins.md §2.3).
    """
    return _midnight_s(year, month, day) + ticks / TICKS_PER_S


@lru_cache(maxsize=64)
def _midnight_s(year: int, month: int, day: int) -> int | float:
    if not (1 <= month <= 12 and 1 <= day <= _month_days(year, month)):
        return _NAN
    return days_from_civil(year, month, day) * 86400


# ---------------------------------------------------------------------------------------
# decode


class Decoder:
    """Compiled decoder of one :class:`Layout`: ``message(buf, pos)`` for a checked frame.

    The table is translated into Python source once: an unpack of the whole frame into
    locals, a tuple of the table's conversions (``v3 * 0.0174…``, ``(v5, -v6, -v7)``, …)
    zipped with the field names, and the unpacked values zipped with the raw names.
    ``source`` keeps the generated code for inspection.
    """

    def __init__(self, lay: Layout):
        self.layout = lay
        self.size = lay.size
        source = _decoder_source(lay)
        namespace = {"_unpack": struct.Struct(lay.format).unpack_from, "_NAN": _NAN, "_utc": utc_seconds,
                     "algo_flags": algo_flags, "system_flags": system_flags, "user_flags": user_flags,
                     "_Message": Message, "_P": PROTOCOL, "_T": MESSAGE_TYPE,
                     "_SI_NAMES": tuple(s.name for s, _ in lay.si),
                     "_RAW_NAMES": ("header.magic",) + tuple(n for n, _, _ in lay.raw_fields) + ("checksum",)}
        exec(compile(source, f"<stdbin decoder v{lay.version} {lay.nav_mask:#x}/{lay.ext_mask:#x}/"
                     f"{lay.external_mask:#x}>", "exec"), namespace)
        self.message = namespace["message"]
        self.source = source


def _decoder_source(lay: Layout) -> str:
    var = {raw_name: f"v{i + 1}" for i, (raw_name, _, _) in enumerate(lay.raw_fields)}
    values = [_si_expression(s, [var[q] for q in sources]) for s, sources in lay.si]
    return (f"def message(buf, pos):\n"
            f"    values = _unpack(buf, pos)\n"
            f"    (_magic, {', '.join(var.values())}, _ck) = values\n"
            f"    return _Message(_P, _T, dict(zip(_SI_NAMES, ({', '.join(values)},))),\n"
            f"                    dict(zip(_RAW_NAMES, values)))\n")


def _scaled(v: str, factor: float | None) -> str:
    if factor is None or factor == 1.0:
        return v  # x * 1.0 == x, bit for bit
    return f"-{v}" if factor == -1.0 else f"{v} * {factor!r}"


def _si_expression(s: Si, v: list[str]) -> str:
    """Python expression of one table conversion (the numpy twin is in acq.phins.stdbin_batch)."""
    if s.kind == "linear":
        terms = [_scaled(x, f) for x, f in zip(v, s.factors, strict=True)]
        return terms[0] if len(terms) == 1 else f"({', '.join(terms)})"
    if s.kind == "ticks":
        return f"{v[0]} / {TICKS_PER_S!r}"
    if s.kind == "lon":
        return f"({v[0]} - 360.0 if {v[0]} > 180.0 else {v[0]})"
    if s.kind == "depth":
        return f"(-{v[1]} if {v[0]} == 0 else _NAN)"
    if s.kind == "utc":
        return f"_utc({', '.join(v)})"
    if s.kind in ("algo_flags", "system_flags", "user_flags"):  # STATUS FLAGS: attached here
        return f"{s.kind}({', '.join(v)})"
    raise AssertionError(f"unknown conversion kind {s.kind!r}")


_DECODERS: dict[Layout, Decoder] = {}


def decoder(lay: Layout) -> Decoder:
    """The (cached) compiled decoder of a layout."""
    dec = _DECODERS.get(lay)
    if dec is None:
        if len(_DECODERS) >= 512:  # bounded: layouts come from checksum-valid frames only
            _DECODERS.clear()
        dec = _DECODERS[lay] = Decoder(lay)
    return dec


def _parse_header(data, pos: int = 0) -> tuple[int, int, int, int, int]:
    """``(version, nav_mask, ext_mask, external_mask, telegram_size)`` of a header at ``pos``.

    The caller has checked the magic, a known version and that the whole header is there.
    """
    header = HEADERS[data[pos + 2]]
    names = (f.name for f in header.fields)
    values = dict(zip(names, struct.unpack_from(header.format, data, pos), strict=True))
    return (values["protocol_version"], values["navigation_bitmask"],
            values.get("extended_navigation_bitmask", 0), values["external_data_bitmask"],
            values["telegram_size"])


def decode(frame: bytes) -> Message:
    """Decode exactly one complete Std Bin navigation frame; raise ProtocolError naming the fault."""
    frame = bytes(frame)
    if frame[:2] != MAGIC:
        raise ProtocolError(f"stdbin: frame must start with 'IX', got {frame[:2]!r}")
    if len(frame) < 3 or frame[2] not in HEADERS:
        got = frame[2] if len(frame) > 2 else "nothing"
        raise ProtocolError(f"stdbin: unknown protocol version {got} (known: 2, 3, 4, 5)")
    header = HEADERS[frame[2]]
    if len(frame) < header.size:
        raise ProtocolError(f"stdbin: truncated v{frame[2]} header: {len(frame)} of {header.size} bytes")
    version, nav, ext, external, size = _parse_header(frame)
    lay = layout(version, nav, ext, external)
    if lay is None:
        raise ProtocolError(f"stdbin: {_unknown_bits(nav, ext, external)}; cannot locate the blocks")
    if size != lay.size:
        raise ProtocolError(f"stdbin: telegram size field says {size} bytes, the bitmasks imply {lay.size}")
    if len(frame) != size:
        raise ProtocolError(f"stdbin: frame is {len(frame)} bytes, its telegram size field says {size}")
    received = int.from_bytes(frame[-4:], "big")
    computed = checksum(frame[:-4])
    if received != computed:
        raise ProtocolError(f"stdbin: bad checksum: received {received:#010x}, computed {computed:#010x}")
    return decoder(lay).message(frame, 0)


def _unknown_bits(nav: int, ext: int, external: int) -> str:
    parts = []
    for group, mask in zip(GROUPS, (nav, ext, external), strict=True):
        known = sum(1 << b.bit for b in BLOCKS_BY_NAME.values() if b.group == group)
        if mask & ~known:
            parts.append(f"{group} bitmask {mask:#010x} has unknown bits {mask & ~known:#010x}")
    return "; ".join(parts)


# ---------------------------------------------------------------------------------------
# encode


def encode(fields: Mapping[str, Any], blocks: Iterable[str], *, version: int = 3) -> bytes:
    """Frame carrying ``blocks`` (names, any group) built from polecal ``fields`` (SI, polecal frames).

    ``fields`` needs ``validity_time_s``, ``counter`` and every non-derived field of each block
    (``depth_m``, ``utc_s`` and the ``*_flags`` are derived and ignored). For v4/v5
    ``navigation_size`` is taken from ``fields`` if present, else the navigation + extended
    block bytes.
    """
    try:
        lay = layout_for_blocks(version, blocks)
    except KeyError as exc:
        raise ProtocolError(f"stdbin encode: {exc.args[0]}") from None
    raw = _header_raw(lay, fields.get("navigation_size"))
    for s in (s for s in HEADER_SI if s.name in ("validity_time_s", "counter")):
        raw.update(_invert(s, ("header." + s.sources[0],), _need(fields, s.name, "header")))
    for si, sources in lay.si:
        if si.derived or sources[0].startswith("header."):
            continue
        block = sources[0].split(".", 1)[0]
        raw.update(_invert(si, sources, _need(fields, si.name, block)))
    return _pack(lay, raw)


def _invert(s: Si, sources: tuple[str, ...], value) -> dict[str, Any]:
    try:
        return _native_values(s, sources, value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ProtocolError(f"stdbin encode: field {s.name!r} cannot take {value!r}: {exc}") from None


def encode_message(message: Message) -> bytes:
    """Bytes of a decoded (or hand-built) stdbin message; ``decode(encode_message(m)) == m``."""
    f = message.fields
    try:
        version = f["version"]
        masks = (f["nav_mask"], f.get("ext_nav_mask", 0), f["external_mask"])
    except KeyError as exc:
        raise ProtocolError(f"stdbin encode: message has no field {exc.args[0]!r}") from None
    if version not in HEADERS:
        raise ProtocolError(f"stdbin encode: unknown protocol version {version!r}")
    lay = layout(version, *masks)
    if lay is None:
        raise ProtocolError(f"stdbin encode: {_unknown_bits(*masks)}")
    return encode(f, [b.name for b in lay.blocks], version=version)


def encode_raw(raw: Mapping[str, Any]) -> bytes:
    """Bytes of a frame from native values keyed like ``Message.raw`` (``"header.counter"``…).

    Needs ``header.protocol_version``, the masks of that version, ``header.validity_time_100us``,
    ``header.counter`` and every field of the blocks the masks select. Sizes are computed
    (``header.navigation_size`` is kept if given; ``header.telegram_size`` must agree if given).
    """
    head = HEADERS.get(raw.get("header.protocol_version"))
    if head is None:
        raise ProtocolError(f"stdbin encode: unknown protocol version {raw.get('header.protocol_version')!r}")
    masks = [raw.get(f"header.{n}", 0) for n in ("navigation_bitmask", "extended_navigation_bitmask",
                                                  "external_data_bitmask")]
    lay = layout(head.version, *masks)
    if lay is None:
        raise ProtocolError(f"stdbin encode: {_unknown_bits(*masks)}")
    if raw.get("header.telegram_size", lay.size) != lay.size:
        raise ProtocolError(f"stdbin encode: header.telegram_size {raw['header.telegram_size']} disagrees "
                            f"with the {lay.size} bytes the bitmasks imply")
    values = _header_raw(lay, raw.get("header.navigation_size"))
    for name, _, _ in lay.raw_fields:
        if name not in values:
            values[name] = _need(raw, name, "raw")
    return _pack(lay, values)


def _header_raw(lay: Layout, navigation_size) -> dict[str, Any]:
    raw = {"header.protocol_version": lay.version, "header.navigation_bitmask": lay.nav_mask,
           "header.external_data_bitmask": lay.external_mask, "header.telegram_size": lay.size}
    if lay.version >= 3:
        raw["header.extended_navigation_bitmask"] = lay.ext_mask
    if lay.version >= 4:
        raw["header.navigation_size"] = lay.navigation_size if navigation_size is None else navigation_size
    return raw


def _need(values: Mapping[str, Any], name: str, where: str):
    try:
        return values[name]
    except KeyError:
        raise ProtocolError(f"stdbin encode: {where} needs field {name!r}") from None


def _native_values(s: Si, sources: tuple[str, ...], value) -> dict[str, Any]:
    """Native values of one table conversion's sources (inverse of ``_si_expression``)."""
    if s.kind == "ticks":
        return {sources[0]: round(float(value) * TICKS_PER_S)}
    if s.kind == "lon":
        value = float(value)
        return {sources[0]: value + 360.0 if value < 0.0 else value}
    if len(sources) == 1:
        return {sources[0]: value if s.factors[0] is None else float(value) / s.factors[0]}
    if len(value) != len(sources):
        raise ProtocolError(f"stdbin encode: field {s.name!r} needs {len(sources)} components, "
                            f"got {len(value)}")
    return {q: x if f is None else float(x) / f for q, f, x in zip(sources, s.factors, value, strict=True)}


def _native(field, name: str, value):
    try:
        if field.kind == "float":
            return float(value)
        if field.kind == "int":
            return operator.index(value)
        value = bytes(value)
        if len(value) != field.size:
            raise ValueError(f"needs {field.size} bytes, got {len(value)}")
        return value
    except (TypeError, ValueError) as exc:
        raise ProtocolError(f"stdbin encode: field {name!r} ({field.code}) cannot take {value!r}: "
                            f"{exc}") from None


def _pack(lay: Layout, raw: Mapping[str, Any]) -> bytes:
    values = [MAGIC] + [_native(f, name, raw[name]) for name, f, _ in lay.raw_fields]
    try:
        body = struct.pack(lay.format[:-1], *values)
    except (struct.error, OverflowError):
        for (name, f, _), value in zip(lay.raw_fields, values[1:], strict=True):
            try:
                struct.pack(f.struct, value)
            except (struct.error, OverflowError) as exc:
                raise ProtocolError(f"stdbin encode: field {name!r} ({f.code}) out of range: {value!r} "
                                    f"({exc})") from None
        raise
    return body + struct.pack(">I", checksum(body))
