"""PHINS NMEA codec: checksum, sentence ↔ :class:`~acq.message.Message`, no I/O.

Framing (phins.md §1.1): ``$`` + comma-separated fields + ``*`` + two hex digits + CR LF; the
checksum is the XOR of every byte strictly between ``$`` and ``*``, printed upper case.

Decoding walks :data:`acq.phins.nmea_table.SENTENCES`: ``Message(protocol="nmea", type=<type>,
fields=<SI values>, raw=<values as sent>)``. A well-formed sentence of a type not in the table
decodes to ``type="unknown"`` with ``fields = {"sentence": <type>, "tokens": (...)}``; a known
type whose tokens do not parse raises :class:`~acq.errors.ProtocolError` naming the field
(the framer turns that into a ``type="malformed"`` message). Encoding walks the same table back:
:func:`encode` from raw (vendor) values, :func:`encode_si` from SI values.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping, Sequence
from functools import reduce
from itertools import repeat
from operator import xor
from typing import Any

import numpy as np

from acq.errors import ProtocolError
from acq.message import Message, message_class
from acq.phins.nmea_table import NAMESPACE, SENTENCES, Sentence

__all__ = [
    "PIXSE_DECODERS", "ROW_DECODERS", "TOKEN_DECODERS", "checksum", "decode_body", "decode_columns", "decode_fields",
    "decode_sentence", "encode", "encode_message", "encode_si", "frame_body", "split_body", "unknown_message",
]


def checksum(body: bytes | str) -> int:
    """XOR of the bytes of ``body`` (the text strictly between ``$`` and ``*``)."""
    if isinstance(body, str):
        body = body.encode("ascii")
    return reduce(xor, body, 0)


def frame_body(body: str) -> bytes:
    """The full sentence ``$<body>*HH\\r\\n`` for ``body`` (ASCII, without ``$`` and ``*``)."""
    data = body.encode("ascii")
    if b"$" in data or b"*" in data or b"\r" in data or b"\n" in data:
        raise ValueError(f"NMEA body {body!r} must not contain '$', '*', CR or LF")
    return b"$%s*%02X\r\n" % (data, checksum(data))


def split_body(body: str) -> tuple[str, list[str]]:
    """Type name and field tokens of a body: ``"PIXSE,ATITUD,1,2"`` → ``("PIXSE,ATITUD", ["1", "2"])``."""
    tokens = body.split(",")
    if tokens[0] == "PIXSE" and len(tokens) > 1:
        return "PIXSE," + tokens[1], tokens[2:]
    return tokens[0], tokens[1:]


_SET_FIELDS = Message.fields.__set__
_NEW = object.__new__


def _message_source(indent: str, fields: str, raw: str, target: str) -> list[str]:
    """Source lines that make ``target`` a Message of the sentence's
    :func:`~acq.message.message_class` (protocol and type are class attributes; the fields dict
    handed over, the raw values a tuple) from a fresh dict and tuple: the slots are set directly,
    without the copies ``Message.__init__`` makes."""
    return [f"{indent}{target} = _new(_Message)", f"{indent}_sf({target}, {fields})", f"{indent}_sv({target}, {raw})"]


def _namespace(sentence: Sentence) -> dict:
    cls = message_class("nmea", sentence.type, sentence.names)
    ns = {**NAMESPACE, "_Message": cls, "_new": _NEW, "_sf": _SET_FIELDS,
          "_sv": cls.raw_values.__set__, "_array": np.array, "_f64": np.float64, "_stack": np.stack,
          "_asarray": np.asarray, "_map": map, "_list": list, "_zip": zip, "_repeat": repeat, "_consume": deque,
          "_len": len}
    ns.update({f"_p{i}": f.kind.parse for i, f in enumerate(sentence.fields)})
    ns.update({f"_c{i}": f.kind.parse_column for i, f in enumerate(sentence.fields)})
    return ns


def _check_names(sentence: Sentence) -> None:
    names = sentence.names
    if {"tokens", "fields", "columns", "out", "append", "m"} & set(names) or any(n.startswith("_") for n in names):
        raise ValueError(f"{sentence.type}: field names 'tokens', 'fields', 'columns', 'out', 'append', 'm' and "
                         "'_…' are reserved")


def _compile(sentence: Sentence) -> Callable[[Sequence[str]], Message]:
    """The table entry as one function ``tokens -> Message`` (like ``dataclasses``, via exec).

    ``tokens`` are all comma-separated tokens of the body, address included (``["PIXSE",
    "ATITUD", "1.0", "2.0"]``). It parses each field with its kind's strict parser and evaluates
    every SI expression inline; a ValueError/ArithmeticError (wrong count, bad token) sends the
    caller to the checked path (:func:`_decode_checked`).
    """
    _check_names(sentence)
    names = sentence.names
    address = [f"_a{i}" for i in range(len(sentence.type.split(",")))]
    ns = _namespace(sentence)
    scalars = ", ".join(f"{s.name!r}: {s.expr}" for s in sentence.si if not s.vector)
    src = ["def decode(tokens):", f"    {', '.join(address + list(names))} = tokens"]
    src += [f"    {n} = _p{i}({n})" for i, n in enumerate(names)]
    src.append(f"    fields = {{{scalars}}}")
    for s in sentence.si:  # vectors are read-only: messages are shared (framer cache) and immutable
        if s.vector:
            src += [f"    _v = _array(({s.expr}), _f64)", "    _v.flags.writeable = False",
                    f"    fields[{s.name!r}] = _v"]
    src += _message_source("    ", "fields", f"({', '.join(names)},)", "m")
    src.append("    return m")
    exec("\n".join(src), ns)  # noqa: S102 - source built from the table above
    return ns["decode"]


def _compile_rows(sentence: Sentence) -> Callable[[Sequence[Sequence[str]]], list[Message]]:
    """The table entry as one function ``columns -> [Message, …]`` for many sentences of one type.

    ``columns`` holds one token list per field (:func:`acq.phins.nmea_framer` gathers them from a
    buffer). Each column is parsed with the field kind's strict parser, scalar SI expressions
    are evaluated per row exactly as in :func:`_compile`, vectors column-wise with numpy (the
    same IEEE operations, so the same bits: :func:`decode_columns`) and handed out as read-only
    rows. A ValueError/ArithmeticError means "decode these sentences one by one"
    (:func:`decode_fields` names the bad one).
    """
    _check_names(sentence)
    names = sentence.names
    ns = _namespace(sentence)
    src = ["def decode_rows(columns):", f"    {', '.join(names)}{',' if len(names) == 1 else ''} = columns"]
    src += [f"    {n} = _c{i}({n})" for i, n in enumerate(names)]
    vectors = [s for s in sentence.si if s.vector]
    for k, s in enumerate(vectors):
        used = sorted(set(s.code.co_names) & set(names))
        kinds = {type(f.kind).__name__ for f in sentence.fields if f.name in used}
        if kinds - {"Fixed"}:
            raise ValueError(f"{sentence.type}: vector {s.name} of non-decimal fields")
        src.append(f"    def _vec{k}({', '.join(used)}):")
        src.append(f"        return ({s.expr},)")
        args = ", ".join(f"_asarray({u}, _f64)" for u in used)
        src += [f"    _w = _stack([_asarray(c, _f64) for c in _vec{k}({args})], axis=-1).reshape(-1, 3)",
                "    _w.flags.writeable = False", f"    _r{k} = _list(_w)"]
    scalars = [s for s in sentence.si if not s.vector]
    used = [n for n in names if any(n in s.code.co_names for s in scalars)] or ([] if vectors else list(names[:1]))
    items = [f"{s.name!r}: {s.expr}" for s in scalars] + [f"{s.name!r}: _e{k}" for k, s in enumerate(vectors)]
    # The field dicts in a list comprehension; the messages, their slots and the raw values'
    # tuples in C loops (map, zip): a third less time per sentence than one Python loop that
    # builds and fills each message, raw dict included, in turn.
    rows = [f"_e{k}" for k in range(len(vectors))], [f"_r{k}" for k in range(len(vectors))]
    src += [f"    _fields = {_comprehension(', '.join(items), used + rows[0], used + rows[1])}",
            "    out = _list(_map(_new, _repeat(_Message, _len(_fields))))",
            "    _consume(_map(_sf, out, _fields), 0)",
            f"    _consume(_map(_sv, out, _zip({', '.join(names)})), 0)",
            "    return out"]
    exec("\n".join(src), ns)  # noqa: S102 - source built from the table above
    return ns["decode_rows"]


def _comprehension(items: str, variables: list[str], lists: list[str]) -> str:
    """Source of ``[{items} for variables in zip(lists)]`` (one list: no zip)."""
    if len(lists) == 1:
        return f"[{{{items}}} for {variables[0]} in {lists[0]}]"
    return f"[{{{items}}} for {', '.join(variables)} in _zip({', '.join(lists)})]"


_DECODERS = {name: _compile(s) for name, s in SENTENCES.items()}
#: Column decoders (:func:`_compile_rows`) by type name, for the framer's batches.
ROW_DECODERS = {name: _compile_rows(s) for name, s in SENTENCES.items()}
#: Compiled decoders of all body tokens, by first token (``"HEHDT"``) — ``$PIXSE`` ones by second
#: token (``"ATITUD"``) in :data:`PIXSE_DECODERS`. A ValueError/ArithmeticError from one means
#: "use :func:`decode_fields`", which names the problem.
TOKEN_DECODERS = {name: d for name, d in _DECODERS.items() if "," not in name}
PIXSE_DECODERS = {name.split(",")[1]: d for name, d in _DECODERS.items() if name.startswith("PIXSE,")}


def decode_fields(sentence: Sentence, tokens: Sequence[str]) -> Message:
    """Message of a known ``sentence`` from its field ``tokens``; ProtocolError naming a bad field."""
    try:
        return _DECODERS[sentence.type]([*sentence.type.split(","), *tokens])
    except (ValueError, ArithmeticError):
        return _decode_checked(sentence, tokens)


def _decode_checked(sentence: Sentence, tokens: Sequence[str]) -> Message:
    """Slow path of :func:`decode_fields`: empty numbers → NaN, errors name the field."""
    if len(tokens) != len(sentence.fields):
        raise ProtocolError(f"NMEA {sentence.type}: expected {len(sentence.fields)} fields, "
                            f"got {len(tokens)}")
    raw = {}
    for i, (f, token) in enumerate(zip(sentence.fields, tokens, strict=True)):
        try:
            raw[f.name] = f.kind.lenient(token)
        except ValueError as exc:
            raise ProtocolError(f"NMEA {sentence.type} field {i + 1} {f.name!r}: {exc}") from None
    fields = {}
    for s in sentence.si:
        try:
            value = s.get(raw)
        except (ValueError, ArithmeticError) as exc:
            raise ProtocolError(f"NMEA {sentence.type} {s.name}: {exc}") from None
        if s.vector:
            value = np.array(value, dtype=np.float64)
            value.flags.writeable = False
        fields[s.name] = value
    return Message("nmea", sentence.type, {k: fields[k] for k in _field_order(sentence)}, raw)


def _field_order(sentence: Sentence) -> list[str]:
    return [s.name for s in sentence.si if not s.vector] + [s.name for s in sentence.si if s.vector]


def decode_sentence(line: bytes | str) -> Message:
    """Decode one whole sentence ``$...*HH`` (CR LF optional), checking its checksum.

    Raises ProtocolError naming the problem (framing, checksum, field).
    """
    text = line.decode("ascii", "replace") if isinstance(line, (bytes, bytearray)) else line
    text = text.rstrip("\r\n")
    star = text.rfind("*")
    if not text.startswith("$") or star < 0 or len(text) != star + 3:
        raise ProtocolError(f"NMEA sentence {text[:40]!r} is not framed as $...*HH")
    body, given = text[1:star], text[star + 1:]
    try:
        expected = int(given, 16)
    except ValueError:
        raise ProtocolError(f"NMEA sentence {text[:40]!r}: checksum {given!r} is not hexadecimal") from None
    actual = checksum(body.encode("ascii", "replace"))
    if actual != expected:
        raise ProtocolError(f"NMEA sentence {text[:40]!r}: checksum {given} does not match {actual:02X}")
    return decode_body(body)


def decode_body(body: str) -> Message:
    """Message of a checksum-verified ``body``: known, or ``type="unknown"``; ProtocolError if malformed."""
    name, tokens = split_body(body)
    sentence = SENTENCES.get(name)
    if sentence is None:
        return unknown_message(name, tokens)
    return decode_fields(sentence, tokens)


def unknown_message(name: str, tokens: Sequence[str]) -> Message:
    """The ``type="unknown"`` message of a well-formed sentence of type ``name``."""
    return Message("nmea", "unknown", {"sentence": name, "tokens": tuple(tokens)},
                   {"sentence": name, "tokens": tuple(tokens)})


def encode(type: str, raw: Mapping[str, Any]) -> bytes:
    """Sentence bytes (``$…*HH\\r\\n``) of ``type`` from raw (vendor unit and sign) values.

    Missing fields take the table default; a field without value or default raises ValueError.
    """
    sentence = _sentence(type)
    tokens = []
    for f in sentence.fields:
        value = raw.get(f.name, f.default)
        if value is None:
            raise ValueError(f"NMEA {type}: no value for field {f.name!r}")
        tokens.append(f.kind.format(value))
    return frame_body(",".join((sentence.type, *tokens)))


def encode_si(type: str, values: Mapping[str, Any]) -> bytes:
    """Sentence bytes of ``type`` from SI values (names as decoded: ``roll_rad``, ``vel_ned_mps``, …).

    Each SI value is converted back with its table ``put``; the first SI name given for a raw
    field wins (e.g. ``altitude_m`` before ``depth_m``). Raw-only fields may be passed under
    their raw names (e.g. ``true_flag``).
    """
    sentence = _sentence(type)
    raw: dict[str, Any] = {}
    for s in sentence.si:
        if s.put is not None and s.name in values:
            for k, v in s.put(values[s.name]).items():
                raw.setdefault(k, v)
    for name in sentence.names:
        if name in values:
            raw.setdefault(name, values[name])
    return encode(type, raw)


def encode_message(message: Message) -> bytes:
    """Sentence bytes of a decoded (or hand-built) message, from its raw values."""
    if message.protocol != "nmea":
        raise ValueError(f"cannot encode a {message.protocol} message as NMEA")
    return encode(message.type, message.raw)


def decode_columns(sentence: Sentence, columns: Sequence[Sequence[str]]) -> tuple[dict, dict]:
    """Vectorised decoding of many sentences of one type: ``(raw columns, SI columns)``.

    ``columns`` holds one token list per field (all the same length). SI vectors are ``(N, 3)``;
    non-numeric SI values (flag names) are left out. Raises ValueError if a token does not parse
    (callers then decode row by row to find it). Values equal :func:`decode_fields` row by row,
    bit for bit: the same expressions run on numpy columns.
    """
    if len(columns) != len(sentence.fields):
        raise ValueError(f"NMEA {sentence.type}: expected {len(sentence.fields)} columns, got {len(columns)}")
    raw = {f.name: f.kind.column(list(col)) for f, col in zip(sentence.fields, columns, strict=True)}
    si = {}
    for s in sentence.si:
        if not s.columnar:
            continue
        with np.errstate(all="ignore"):  # inf/NaN tokens behave as in Python scalar arithmetic
            value = s.get(raw)
        if s.vector:
            value = np.stack([np.asarray(c, dtype=np.float64) for c in value], axis=-1).reshape(-1, 3)
        si[s.name] = np.asarray(value)
    return raw, si


def _sentence(type: str) -> Sentence:
    try:
        return SENTENCES[type]
    except KeyError:
        known = ", ".join(sorted(SENTENCES))
        raise ValueError(f"unknown NMEA sentence type {type!r}; known: {known}") from None
