"""Every JSON schema is one Foxglove and Lichtblick can parse, and describes its messages exactly.

Two independent checks:

* :func:`foxglove_problems` applies the rules of the JSON Schema parser Foxglove Studio and
  Lichtblick turn a channel's schema into message definitions with (``parseJsonSchema`` in
  their ``mcap-support`` package, read for this test): the root and every nested schema
  ``"type": "object"`` with ``properties``; each property's ``type`` one of boolean, string
  (no ``contentEncoding`` but base64), number, integer, object, array — a type union such as
  ``["number", "null"]`` or ``"null"`` is "Unsupported type" and the whole channel fails; an
  array's ``items`` an object schema whose ``type`` is boolean, string, number, integer or
  object (an array of arrays is refused); a ``oneOf`` only of numeric ``const``. To those,
  polecal's own rules (acq/log/schemas.py): ``additionalProperties: false`` on every record (a
  counter map's values typed), ``required`` only of listed keys, a description on every leaf.
* the ``jsonschema`` package validates every message of every JSON channel of every kind of log
  polecal writes (logger, split parts, simulate, fuse, recover: tests/log_kinds.py) and the
  decoded samples of the real device captures in tests/data against the schema stored in the
  file — so a key sent but not listed, or listed as always there but missing, fails.
"""

from __future__ import annotations

import json

import jsonschema
import pytest
from mcap.reader import make_reader

from acq.device.adv_stream import AdvStream
from acq.device.streams import Gx3Stream, PhinsStream
from acq.log.schemas import SCHEMAS, schema_bytes
from acq.log.writer import _json_bytes
from tests.log_kinds import every_log, log_kinds_root
from tests.paths import TEST_DATA

DATA = TEST_DATA
_SCALARS = {"boolean", "string", "number", "integer"}


def foxglove_problems(schema: dict, where: str = "$") -> list[str]:
    """What Foxglove's parseJsonSchema (and polecal's rules, module docstring) refuse in ``schema``."""
    out = []
    if schema.get("type") != "object":
        return [f"{where}: expected \"type\": \"object\", got {schema.get('type')!r}"]
    if not isinstance(schema.get("properties"), dict):
        return [f"{where}: an object without properties"]
    extra = schema.get("additionalProperties")
    if schema["properties"] and extra is not False:
        out.append(f"{where}: additionalProperties must be false, got {extra!r}")
    if not schema["properties"] and not (isinstance(extra, dict) and extra.get("type") in _SCALARS):
        out.append(f"{where}: an empty object must be a map with typed values")
    for key in schema.get("required", []):
        if key not in schema["properties"]:
            out.append(f"{where}: required {key!r} is not a property")
    for name, field in schema["properties"].items():
        here = f"{where}.{name}"
        if "oneOf" in field:
            if not all(isinstance(alt.get("const"), (int, float)) for alt in field["oneOf"]):
                out.append(f"{here}: oneOf alternatives must have number values")
            continue
        kind = field.get("type")
        if not isinstance(kind, str) or kind not in _SCALARS | {"object", "array"}:
            out.append(f"{here}: unsupported type {kind!r}")
            continue
        if kind == "string" and field.get("contentEncoding", "base64") != "base64":
            out.append(f"{here}: unsupported contentEncoding {field['contentEncoding']!r}")
        if kind in _SCALARS and not field.get("description"):
            out.append(f"{here}: no description (unit and frame)")
        if kind == "object":
            out += foxglove_problems(field, here)
        elif kind == "array":
            items = field.get("items")
            if not isinstance(items, dict):
                out.append(f"{here}: an array without items")
            elif items.get("type") == "object":
                out += foxglove_problems(items, f"{here}[]")
            elif items.get("type") not in _SCALARS:
                out.append(f"{here}: unsupported type {items.get('type')!r} for array items")
            if not field.get("description"):
                out.append(f"{here}: no description (unit and frame)")
    return out


def test_the_checker_refuses_what_foxglove_refuses():
    ok = {"type": "object", "properties": {"x": {"type": "number", "description": "x (m)"}},
          "additionalProperties": False}
    assert foxglove_problems(ok) == []
    bad = {
        "union": {"type": ["number", "null"], "description": "d"},
        "null": {"type": "null", "description": "d"},
        "nested": {"type": "object"},
        "matrix": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}, "description": "d"},
        "no_items": {"type": "array", "description": "d"},
        "enum": {"oneOf": [{"const": "a"}]},
        "bytes": {"type": "string", "contentEncoding": "hex", "description": "d"},
        "undescribed": {"type": "integer"},
    }
    problems = foxglove_problems({"type": "object", "properties": bad, "additionalProperties": True,
                                  "required": ["absent"]})
    for name in [*bad, "additionalProperties", "required 'absent'"]:
        assert any(name in p for p in problems), name
    assert foxglove_problems({"type": "array"}) != []


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_every_schema_is_one_foxglove_parses(name):
    schema = SCHEMAS[name]
    assert foxglove_problems(schema) == []
    assert schema["title"] == name
    jsonschema.Draft202012Validator.check_schema(schema)
    assert json.loads(schema_bytes(name)) == schema


def test_well_known_schemas_have_foxgloves_fields():
    """foxglove.Log and foxglove.FrameTransforms as foxglove-sdk's schemas/jsonschema define them."""
    log = SCHEMAS["foxglove.Log"]
    assert set(log["required"]) == {"timestamp", "level", "message", "name", "file", "line"}
    assert set(log["properties"]["timestamp"]["required"]) == {"sec", "nsec"}
    assert log["properties"]["level"]["enum"] == [0, 1, 2, 3, 4, 5]
    item = SCHEMAS["foxglove.FrameTransforms"]["properties"]["transforms"]["items"]
    assert set(item["required"]) == {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"}
    assert item["properties"]["rotation"]["required"] == ["x", "y", "z", "w"]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    return every_log(log_kinds_root(tmp_path_factory))


def _json_messages(path):
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.message_encoding == "json":
                yield schema, channel, message


@pytest.mark.parametrize("kind", ["logger", "logger_split", "simulate", "fuse", "recover"])
def test_every_message_of_every_log_matches_its_schema(logs, kind):
    seen = {}
    for path in logs[kind]:
        validators = {}
        for schema, channel, message in _json_messages(path):
            assert schema.encoding == "jsonschema" and json.loads(schema.data) == SCHEMAS[schema.name], channel.topic
            validator = validators.setdefault(schema.id, jsonschema.Draft202012Validator(json.loads(schema.data)))
            errors = [e.message for e in validator.iter_errors(json.loads(message.data))]
            assert not errors, f"{path.name} {channel.topic} #{message.sequence}: {errors[:3]}"
            seen[channel.topic] = schema.name
    expected = {"logger": {"/gx3/imu", "/phins/nav", "/adv/velocity", "/gx3/clock", "/gx3/events", "/gx3/log",
                           "/polecal/config", "/polecal/host_clock"},
                "logger_split": {"/gx3/imu", "/phins/nav", "/phins/log"},
                "simulate": {"/polecal/config"} if seen.get("/polecal/config") else set(),
                "fuse": {"/fusion/motion", "/fusion/current", "/fusion/current_1s", "/fusion/current_1min",
                         "/fusion/events", "/fusion/log", "/tf", "/polecal/config"},
                "recover": {"/gx3/imu", "/phins/nav", "/gx3/log"}}[kind]
    assert expected <= set(seen), sorted(expected - set(seen))
    assert seen.get("/gx3/log", "foxglove.Log") == "foxglove.Log" and seen.get("/tf", "foxglove.FrameTransforms") \
        == "foxglove.FrameTransforms"


def _stream_payloads(stream, data: bytes, chunk: int = 4096):
    for i in range(0, len(data), chunk):
        for sample in stream.feed(data[i:i + chunk]):
            yield sample.topic, sample.schema, {**sample.payload, "t_host_s": 1.0}


@pytest.mark.parametrize("capture, make", [
    ("mip/mip_static.bin", lambda: Gx3Stream(protocol="mip")),
    ("nmea/phins_samples.txt", lambda: PhinsStream(protocol="nmea")),
    ("stdbin/log_STDBIN_V3.log", lambda: PhinsStream(protocol="stdbin")),
    ("stdbin/log_STDBIN_V5.log", lambda: PhinsStream(protocol="stdbin")),
    ("nortek/ooi_vector_records.bin", lambda: AdvStream()),
    ("nortek/whoi_vector_records.bin", lambda: AdvStream()),
    ("nortek/vector_burst_mode01.VEC", lambda: AdvStream()),
    ("nortek/vector_data_imu01_slice.bin", lambda: AdvStream()),
], ids=lambda v: v if isinstance(v, str) else "")
def test_samples_decoded_from_real_captures_match_their_schemas(capture, make):
    """The captures of real devices (tests/data) through the live streams, as the recorder logs them."""
    seen = set()
    for topic, name, payload in _stream_payloads(make(), (DATA / capture).read_bytes()):
        obj = json.loads(_json_bytes(payload))
        errors = [e.message for e in jsonschema.Draft202012Validator(SCHEMAS[name]).iter_errors(obj)]
        assert not errors, f"{capture} {topic}: {errors[:3]}"
        seen.add(topic)
    assert seen


def test_the_deck_results_match_their_schemas(tmp_path):
    """What the deck logs on /polecal/axis_check and /polecal/coarse_align, built as its screens build
    it, from a simulated deck session's log (the rotations of the axis-check scenario)."""
    import numpy as np

    from acq.log.arrays import load_log_arrays
    from calib import frames
    from calib.axis_check import axis_check
    from calib.coarse_align import coarse_from_ahrs, coarse_from_config, resample_attitude
    from calib.config import load_config
    from fusion.sim import simulate
    from polecal.sim_log import write_sim_log

    log = write_sim_log(simulate("deck", 150.0, 1), tmp_path / "deck.mcap", adv=False)
    arrays = load_log_arrays(log)
    imu, nav = arrays.gx3, arrays.phins
    result = axis_check(imu.t_s, imu.gyro_radps)
    steps = [{"label": "+X", "start_s": 1.0, "end_s": 3.0}, {"label": "+Y", "start_s": None, "end_s": None}]
    keep = (imu.t_s >= nav.t_s[0]) & (imu.t_s <= nav.t_s[-1])
    q_b_to_w = resample_attitude(nav.t_s, frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad),
                                 imu.t_s[keep])
    coarse = coarse_from_ahrs(imu.q_mu_to_w[keep], q_b_to_w, heading_trusted=True,
                              q_b_to_mu_nominal=coarse_from_config(load_config(None)))
    messages = {"polecal.AxisCheck": {"device": "gx3", "kind": "axis_check", "steps": steps,
                                      "result": result.to_dict()},
                "polecal.CoarseAlign": {"device": "gx3", "kind": "coarse_align", **coarse.to_dict()}}
    assert result.segments and np.isfinite(coarse.q_b_to_mu).all()
    for name, message in messages.items():
        obj = json.loads(_json_bytes(message))
        errors = [e.message for e in jsonschema.Draft202012Validator(SCHEMAS[name]).iter_errors(obj)]
        assert not errors, f"{name}: {errors[:3]}"
