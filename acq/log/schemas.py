"""JSON Schemas of the JSON MCAP channels, written so Foxglove and Lichtblick read them (DESIGN.md §7).

Every JSON channel of a polecal log (message encoding ``json``, schema encoding
``jsonschema``) names one schema of :data:`SCHEMAS`. The schemas follow the rules of the JSON
Schema parser of Foxglove and Lichtblick (``parseJsonSchema``, which turns a schema into the
message definitions their panels offer; ``tests/acq/log/test_schemas.py`` applies them):

* the top level and every nested object has ``"type": "object"`` and ``properties``;
* every field has one plain type — ``number``, ``integer``, ``string``, ``boolean``, ``object``
  or ``array`` — never a union such as ``["number", "null"]``; an array has ``items`` of one
  plain, non-array type (a matrix is written flat, row-major: :mod:`acq.log.writer`);
* a value that is missing or not a number (NaN) is a missing key, never ``null``.

And they describe their messages exactly: ``required`` lists the keys every message of the
schema carries, ``additionalProperties: false`` refuses any other key (a counter map such as
the framer's ``frames`` is the one kind of open object: its values are typed), and each field's
description gives its unit and frame. Vectors are in the frame their name gives (``_b`` body
FSD, ``_ned`` world NED, ``_mu`` or none on a GX3 channel: the instrument frame μ);
quaternions are scalar first. Times: ``log_time`` of a message is its disciplined sample time
(ns since the Unix epoch, DESIGN.md §4); fields ending ``_s`` are seconds, ``_ns`` nanoseconds.

The device schemas are built from the protocol tables (:mod:`acq.gx3.table`,
:mod:`acq.mip.table`, :mod:`acq.phins.nmea_table`, :mod:`acq.phins.stdbin_table`, :mod:`acq.nortek.table`),
so a field added to a table is described where it is decoded.

Well-known schemas, so that the panels work without set-up: ``foxglove.Log`` (``/<device>/log``
and ``/fusion/log``: every device and fusion event, for the Log panel;
:func:`acq.log.foxglove_messages.foxglove_log`) and
``foxglove.FrameTransforms`` (``/tf`` of a fused log: world → body → GX3 → ADV head with the
fused flex tilt, :func:`acq.log.foxglove_messages.frame_transforms`; ``/<device>/tf``: the PHINS
attitude and the GX3's own
AHRS, :mod:`acq.log.attitude_frames` — for the 3D panel), field for field as Foxglove defines them
(https://docs.foxglove.dev/docs/sdk/schemas, ``schemas/jsonschema`` of foxglove-sdk).

:func:`schema_name_for_topic` gives the schema of each topic of the log contract.
"""

from __future__ import annotations

import json
import re
from typing import Any

import numpy as np

from acq.gx3 import table as gx3_table
from acq.mip import table as mip_table
from acq.nortek import table as nortek_table
from acq.phins import nmea_table, stdbin_table

__all__ = ["FRAMES", "LOG_LEVELS", "SCHEMAS", "schema_bytes", "schema_name_for_topic"]

_DRAFT = "https://json-schema.org/draft/2020-12/schema"


# -- building blocks ---------------------------------------------------------------------------


def _number(what: str, unit: str = "") -> dict[str, Any]:
    return {"type": "number", "description": f"{what} ({unit})" if unit else what}


def _integer(what: str, unit: str = "") -> dict[str, Any]:
    return {"type": "integer", "description": f"{what} ({unit})" if unit else what}


def _string(what: str) -> dict[str, Any]:
    return {"type": "string", "description": what}


def _boolean(what: str) -> dict[str, Any]:
    return {"type": "boolean", "description": what}


def _vector(n: int, what: str, unit: str = "", item: str = "number") -> dict[str, Any]:
    return {"type": "array", "items": {"type": item}, "minItems": n, "maxItems": n,
            "description": f"{what} ({unit})" if unit else what}


def _strings(what: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "string"}, "description": what}


def _counts(what: str) -> dict[str, Any]:
    """A counter map: name → count (the one open object, module docstring)."""
    return {"type": "object", "properties": {}, "additionalProperties": {"type": "integer", "minimum": 0},
            "description": what}


def _record(properties: dict[str, Any], required: tuple[str, ...] = (), description: str = "") -> dict[str, Any]:
    """A nested (or top-level) object: exactly ``properties``, ``required`` always present."""
    missing = set(required) - set(properties)
    if missing:
        raise ValueError(f"required keys without a property: {sorted(missing)}")
    out: dict[str, Any] = {"type": "object", "properties": properties, "additionalProperties": False}
    if required:
        out["required"] = list(required)
    if description:
        out["description"] = description
    return out


def _schema(title: str, description: str, properties: dict[str, Any],
            required: tuple[str, ...] = ()) -> dict[str, Any]:
    return {"$schema": _DRAFT, "title": title, **_record(properties, required, description)}


def _matrix(what: str, unit: str = "1") -> dict[str, Any]:
    return _vector(9, f"{what}, 3×3 row-major M11 M12 … M33", unit)


def _shaped(shape: tuple[int, ...], what: str, unit: str, item: str = "number") -> dict[str, Any]:
    if not shape:
        return {"type": item, "description": f"{what} ({unit})" if unit else what}
    if len(shape) == 2:
        return _vector(int(np.prod(shape)), f"{what}, {shape[0]}×{shape[1]} row-major", unit, item)
    return _vector(shape[0], what, unit, item)


_T_HOST = _number("host receive time of the read that completed the frame, monotonic clock", "s")
_DEVICE = _string("device name (the topic prefix)")


# -- GX3 (single-byte and MIP) --------------------------------------------------------------------


_GX3_MEANING = {
    "accel_mps2": "specific force, μ", "gyro_radps": "angular rate, μ", "mag_gauss": "magnetic field, μ",
    "delta_angle_rad": "delta angle over the output interval, μ",
    "delta_velocity_mps": "delta velocity over the output interval, μ",
    "stab_accel_mps2": "gyro-stabilised specific force, μ", "stab_mag_gauss": "gyro-stabilised magnetic field, μ",
    "gyro_bias_radps": "gyro bias captured by the device, μ", "accel_counts": "raw accelerometer A/D values",
    "gyro_counts": "raw gyro A/D values", "roll_rad": "AHRS roll of μ relative to NED",
    "pitch_rad": "AHRS pitch of μ relative to NED", "yaw_rad": "AHRS yaw of μ relative to NED",
    "q": "AHRS orientation quaternion, scalar first", "temperature_words": "raw temperature words",
}


def _gx3_properties() -> dict[str, Any]:
    """SI fields of every GX3 data reply and MIP IMU field (instrument frame μ), as the stream logs them."""
    props: dict[str, Any] = {}
    for header in sorted(gx3_table.DATA_HEADERS):
        reply = gx3_table.REPLIES[header]
        for f in reply.fields:
            if f.si_name is None or f.si_name in props:
                continue
            what = _GX3_MEANING.get(f.si_name) or f"{f.si_name}: {reply.doc}"
            if f.si_name == "ticks":
                props["ticks"] = _integer("GX3 timer, u32, 62 500 ticks/s, wraps every 19.09 h", "tick")
            elif f.si_name == "orientation_matrix":
                props[f.si_name] = _matrix("orientation matrix M, v_μ = M·v_NED (M = R_wμ)")
            elif f.si_name == "orientation_update_matrix":
                props[f.si_name] = _matrix("orientation update matrix")
            else:
                props[f.si_name] = _shaped(f.shape, what, f.si_unit.replace("^2", "²"),
                                           "integer" if f.code in ("u8", "u16", "u32") else "number")
    for spec in mip_table.FIELDS.values():
        if spec.message != "imu":
            continue
        for m in spec.members:
            for name, _ in m.si:
                if name in props or name == "device_time_s":
                    continue
                item = "integer" if m.code.startswith("U") else "number"
                props[name] = _shaped(m.shape, _GX3_MEANING.get(name) or f"{name}: MIP {spec.name}, {spec.doc}",
                                      m.unit, item)
    return props


_GX3_IMU = _schema(
    "polecal.gx3.Imu",
    "One GX3 sample (single-byte reply or MIP IMU packet), SI units, instrument frame μ.",
    {"type": _string("reply decoded: accel_rate_mag_orient (0xCC), accel_rate (0xC2), … or imu (MIP)"),
     "protocol": _string("gx3 (single-byte) or mip"),
     "t_host_s": _T_HOST,
     **_gx3_properties()},
    required=("type", "protocol", "t_host_s"))


# -- PHINS (NMEA epochs and Std Bin telegrams) ---------------------------------------------------


def _nmea_kind(sentence: nmea_table.Sentence, si: nmea_table.Si) -> str:
    """JSON type of an NMEA SI value: the raw field's type when passed on as sent, else a number."""
    raw = {f.name: f for f in sentence.fields}.get(si.expr.strip())
    if raw is not None and np.dtype(raw.kind.dtype).kind not in "fiu":
        return "string"
    return "number"


def _phins_properties() -> dict[str, Any]:
    props: dict[str, Any] = {}
    sources: dict[str, list[str]] = {}
    for sentence in nmea_table.SENTENCES.values():
        for si in sentence.si:
            sources.setdefault(si.name, []).append(sentence.type)
    for sentence in nmea_table.SENTENCES.values():
        for si in sentence.si:
            if si.name in props:
                continue
            what = f"{si.doc or si.name} — NMEA {', '.join(sources[si.name])}"
            if si.vector:
                props[si.name] = _vector(si.expr.count(",") + 1, what, si.unit)
            elif not si.columnar:
                props[si.name] = _strings(what)
            else:
                props[si.name] = {"type": _nmea_kind(sentence, si), "description": f"{what} ({si.unit})"
                                  if si.unit else what}
    stdbin = [("header", None, s) for s in stdbin_table.HEADER_SI]
    stdbin += [(f"{b.group} block {b.name}", b, s) for g in stdbin_table.GROUPS for b in stdbin_table.BLOCKS[g]
               for s in b.si]
    for where, block, si in stdbin:
        if si.name in props:
            continue
        what = f"{si.doc or si.name} — Std Bin {where}"
        if si.kind in ("algo_flags", "system_flags", "user_flags"):
            props[si.name] = _strings(what)
        elif block is not None and any(f.name in si.sources and f.kind == "bytes" for f in block.fields):
            props[si.name] = _string(f"{what}: the bytes as sent, hex")
        elif si.width:
            props[si.name] = _vector(si.width, what, si.unit)
        else:
            props[si.name] = _number(what, si.unit)
    return props


_PHINS_NAV = _schema(
    "polecal.phins.Nav",
    "One PHINS navigation epoch (an NMEA burst or a Std Bin telegram) in polecal conventions: "
    "body b forward-starboard-down, world NED, SI units; attitude roll_rad, pitch_rad, heading_rad "
    "(and q_b_to_w, scalar first, when Std Bin sends it).",
    {"type": _string("epoch (NMEA burst) or nav (Std Bin telegram)"),
     "source": _string("nmea or stdbin"),
     "sentences": _strings("NMEA sentence types of the burst, in order (NMEA epochs only)"),
     "t_host_s": _T_HOST,
     **_phins_properties()},
    required=("type", "source", "t_host_s"))


# -- Nortek Vector -------------------------------------------------------------------------------


def _nortek_field(f: nortek_table.Field, record: str) -> dict[str, dict[str, Any]]:
    if f.si_name is None:
        return {}
    what = f"{f.si_name} — {record} record"
    if f.code == "bcd":
        return {f"{f.si_name}_s": _number(f"{what}: instrument clock read as UTC", "s since the Unix epoch"),
                f"{f.si_name}_iso": _string(f"{what}: instrument clock, ISO 8601")}
    if f.code == "str":
        return {f.si_name: _string(what)}
    item = "integer" if f.scale is None else "number"
    return {f.si_name: _shaped(f.array_shape, what, f.si_unit, item)}


def _nortek_properties(*records: str) -> dict[str, Any]:
    props: dict[str, Any] = {}
    for name in records:
        for f in nortek_table.RECORD_BY_NAME[name].fields:
            if f.name != "size_words":
                props.update(_nortek_field(f, name))
    return props


_NORTEK_VELOCITY = _schema(
    "polecal.nortek.Velocity",
    "One Nortek Vector velocity data record (0xA5 0x10) as the instrument reports it (reference/phins.md §4.1).",
    {"type": _string("velocity"), "t_host_s": _T_HOST,
     **_nortek_properties("velocity"),
     "count": _integer("ensemble count, u8, wraps at 256; device time = unwrapped count / fs_hz"),
     "vel_mps": _vector(3, "water velocity relative to the probe, in coord_system", "m/s"),
     "coord_system": _string("xyz | beam | enu | unknown (from the user configuration)"),
     "vel_xyz_mps": _vector(3, "water velocity relative to the probe, probe XYZ (when XYZ, or beam with "
                               "the head's beam-to-XYZ matrix)", "m/s"),
     "vel_scale_mm": _number("velocity scale, 1 or 0.1", "mm/s per count"),
     "pressure_dbar": _number("pressure", "dbar"),
     "ana_in2": _integer("analog input 2", "count"),
     "fs_hz": _number("sampling rate the device time is computed with", "Hz")},
    required=("type", "t_host_s", "count", "vel_mps", "coord_system", "vel_scale_mm", "fs_hz"))

_NORTEK_SYSTEM = _schema(
    "polecal.nortek.System", "One Nortek Vector system data record (0xA5 0x11); angles in the Nortek convention.",
    {"type": _string("system"), "t_host_s": _T_HOST, **_nortek_properties("system")},
    required=("type", "t_host_s"))


def _nortek_imu_properties() -> dict[str, Any]:
    props: dict[str, Any] = {}
    for variant in nortek_table.IMU_VARIANTS.values():
        for f in variant.fields:
            if f.si_name is None or f.si_name in props:
                continue
            if f.si_name == "orientation_matrix":
                props[f.si_name] = _matrix("GX3 orientation matrix M, v_μ = M·v_NED")
            elif f.si_name == "ticks":
                props[f.si_name] = _integer("GX3 timer, u32, 62 500 ticks/s", "tick")
            else:
                props[f.si_name] = _shaped(f.shape, f"{f.si_name}, GX3 frame μ" if f.shape == (3,) else f.si_name,
                                           f.si_unit.replace("^2", "²"))
    return props


_NORTEK_IMU = _schema(
    "polecal.nortek.Imu", "One Vector IMU-option record (0xA5 0x71): the embedded GX3 reply, SI, GX3 frame μ.",
    {"type": _string("imu"), "t_host_s": _T_HOST,
     "ensemble_count": _integer("count of the velocity record it belongs to"),
     "ahrs_id": _integer("GX3 reply byte carried (0xC3, 0xCC, …)"),
     "ahrs_type": _string("GX3 reply carried (e.g. accel_rate_mag_orient), or unknown"),
     "ahrs_checksum_ok": _boolean("the embedded GX3 checksum agrees (missing: the variant has none)"),
     **_nortek_imu_properties()},
    required=("type", "t_host_s", "ensemble_count", "ahrs_id", "ahrs_type"))

_NORTEK_DERIVED = {
    "vel_range": _string("hardware configuration: high or normal velocity range"),
    "pressure_sensor": _boolean("head configuration: a pressure sensor is fitted"),
    "compass": _boolean("head configuration: a compass is fitted"),
    "tilt_sensor": _boolean("head configuration: a tilt sensor is fitted"),
    "tilt_sensor_mount": _integer("head configuration: tilt sensor mount (0 up, 1 down)"),
    "fs_hz": _number("user configuration: sampling rate", "Hz"),
    "coord_system": _string("user configuration: enu | xyz | beam | unknown"),
    "software_version": _string("user configuration: firmware version"),
    "profile_mode": _string("user configuration: continuous or single"),
    "sampling_mode": _string("user configuration: continuous or burst"),
    "power_level": _integer("user configuration: transmit power level 0–3"),
    "sync_out": _string("user configuration: sync out at the end or middle of a sample"),
    "sample_on_sync": _boolean("user configuration: sample on sync"),
    "start_on_sync": _boolean("user configuration: start on sync"),
    "user_sound_speed": _boolean("user configuration: user-set sound speed"),
    "diag_wave_mode": _boolean("user configuration: diagnostics/wave mode"),
    "analog_output": _boolean("user configuration: analog output on"),
    "output_format": _string("user configuration: vector or adv"),
    "vel_scale_mm": _number("user configuration: velocity scale, 1 or 0.1", "mm/s per count"),
    "serial_output": _boolean("user configuration: serial output on"),
    "stage": _boolean("user configuration: stage bit"),
    "analog_power_output": _boolean("user configuration: analog power output on"),
}

_NORTEK_CONFIG = _schema(
    "polecal.nortek.Config",
    "A Vector power-up record: hardware, head or user configuration, or a velocity data header.",
    {"type": _string("hardware_config | head_config | user_config | velocity_header"), "t_host_s": _T_HOST,
     **_nortek_properties("hardware_config", "head_config", "user_config", "velocity_header"),
     **_NORTEK_DERIVED},
    required=("type", "t_host_s"))


# -- clocks, events, configuration ---------------------------------------------------------------

_CLOCK = _schema(
    "polecal.ClockModel",
    "A clock-model update of one device: t_host ≈ t0 + (1 + ε)·t_dev, fitted from the lower envelope of "
    "t_host − t_dev (DESIGN.md §4, acq.clock.discipline.ClockModel); host times on the monotonic clock.",
    {"device": _DEVICE,
     "state": _string("acquiring (first segment, not yet locked) | reanchored (after a reset or step, not yet "
                      "locked) | locked"),
     "t0_s": _number("host time at device time zero of the current segment", "s, host monotonic"),
     "t0_sigma_s": _number("1σ of t0", "s"),
     "skew_ppm": _number("ε, device clock rate error", "ppm"),
     "skew_sigma_ppm": _number("1σ of the skew", "ppm"),
     "t_dev_ref_s": _number("device time of the fit's reference point", "s"),
     "t_host_ref_s": _number("host time of the fit's reference point", "s, host monotonic"),
     "jitter_s": _number("mean latency above the envelope (delivery jitter)", "s"),
     "span_s": _number("device-time span of the samples in the fit", "s"),
     "n_samples": _integer("samples in the fit"),
     "segment": _integer("clock segment (increments at each reset or step)")},
    required=("device", "state", "n_samples", "segment"))
# t0_s … jitter_s are missing until the first fit (NaN: no value).

_EVENT_DETAILS: dict[str, Any] = {
    # link events (acq.link.serial_link.LinkEvent)
    "url": _string("port URL (link events)"),
    "detail": _string("what happened, in words (link events)"),
    # configuration (the streams' on_connect)
    "configured": _boolean("configuration: polecal configured the device (False: listen only / attached)"),
    "listen_only": _boolean("configuration: the device is only listened to"),
    "protocol": _string("configuration: protocol in use"),
    "rate_hz": _number("configuration: output rate asked for", "Hz"),
    "data_command": _string("configuration: GX3 data reply streamed (e.g. 0xCC)"),
    "firmware": _string("configuration: GX3 firmware version"),
    "id_model": _string("configuration: GX3 model"), "id_model_name": _string("configuration: GX3 model name"),
    "id_model_number": _string("configuration: GX3 model number"),
    "id_options": _string("configuration: GX3 options"), "id_serial": _string("configuration: GX3 serial"),
    "id_serial_number": _string("configuration: GX3 serial number"),
    "coord_system": _string("configuration: ADV coordinate system (xyz, beam, enu, unknown)"),
    "fs_hz": _number("configuration: ADV sampling rate", "Hz"),
    # framer_errors (acq.message.FramerStats.as_dict)
    "bytes_in": _integer("framer_errors: bytes read so far"),
    "bad_checksums": _integer("framer_errors: frames dropped for a bad checksum so far"),
    "skipped_bytes": _integer("framer_errors: bytes outside any frame so far"),
    "frames": _counts("framer_errors: frames decoded so far, by frame type"),
    # clock events (acq.clock.discipline.ClockEvent)
    "index": _integer("clock event: update count of the first sample concerned"),
    "n_samples": _integer("clock event: samples concerned"),
    "t_host_s": _number("clock event: host time of the first sample concerned", "s, host monotonic"),
    "offset_jump_s": _number("clock event: new − old host−device offset", "s"),
    "segment": _integer("clock event: clock segment after the event"),
    # read_mode (acq.record.recorder)
    "gather_s": _number("read_mode: how long a read now gathers before it watches for a quiet line "
                        "(0: one read per frame)", "s"),
    "floor_fraction": _number("read_mode: fraction of the recent reads whose last sample came within "
                              "acq.record.recorder.FLOOR_BAND_S of the clock envelope", "1"),
    "message": _string("what happened, in words"),
    "port": _string("port path"),
}

_EVENT = _schema(
    "polecal.DeviceEvent",
    "A device event — connect, disconnect, open_failed, configuration, framer_errors, clock_reset, clock_step, "
    "clock_glitch, read_mode — with its details; the same event is on /<device>/log as a foxglove.Log.",
    {"device": _DEVICE,
     "kind": _string("connect | disconnect | open_failed | configuration | framer_errors | clock_reset | "
                     "clock_step | clock_glitch | read_mode | …"),
     **_EVENT_DETAILS},
    required=("device", "kind"))

_FUSION_EVENT = _schema(
    "polecal.fusion.Event",
    "A fusion filter event (start, adapt, divergence, gap, …); the same event is on /fusion/log as a foxglove.Log.",
    {"device": _string("fusion"),
     "kind": _string("start | adapt | divergence | gap | …"),
     "message": _string("what happened, in words"),
     "t_s": _number("time of the event, PHINS clock", "s since the Unix epoch")},
    required=("device", "kind", "message", "t_s"))

_XYZ_B = "m, body b forward-starboard-down"
_NOISE_GX3 = _record({
    "gyro_white_radps_rthz": _number("gyro angle random walk", "rad/s/√Hz"),
    "gyro_bias_instability_radps": _number("gyro bias instability", "rad/s"),
    "gyro_bias_walk_radps2_rthz": _number("gyro rate random walk", "rad/s²/√Hz"),
    "accel_white_mps2_rthz": _number("accelerometer velocity random walk", "m/s²/√Hz"),
    "accel_bias_instability_mps2": _number("accelerometer bias instability", "m/s²"),
    "accel_bias_walk_mps3_rthz": _number("accelerometer bias random walk", "m/s³/√Hz"),
    "gyro_bias_instability_tau_s": _number("correlation time of the gyro bias instability (Gauss–Markov; 0: unknown)",
                                           "s"),
}, description="GX3 noise densities")
_NOISE_PHINS = _record({
    "attitude_rad": _number("attitude noise, 1σ", "rad"),
    "velocity_mps": _number("velocity noise, 1σ", "m/s"),
    "gyro_white_radps_rthz": _number("rate noise density", "rad/s/√Hz"),
    "accel_white_mps2_rthz": _number("specific force noise density", "m/s²/√Hz"),
}, description="PHINS noise")
_TOLERANCE = _vector(6, "lever-arm tolerance: (low, high) per axis x y z, row-major", _XYZ_B)

_CONFIG = _schema(
    "polecal.Config",
    "Geometry, sensor configuration and calibration in force (calib/default_config.toml, calib.config); "
    "a fused log adds the alignment and fusion options used.",
    {"microstrain": _record({
        "lever_arm_m": _vector(3, "GX3 lever arm from the PHINS origin", _XYZ_B),
        "lever_arm_tolerance_m": _TOLERANCE,
        "mount_q_b_to_mu": _vector(4, "GX3 mount rotation q_bμ, scalar first", "1"),
        "pivot_m": _vector(3, "pole pivot", _XYZ_B),
        "sample_rate_hz": _number("GX3 output rate", "Hz"),
        "baud": _integer("GX3 baud rate", "bit/s"),
        "noise": _NOISE_GX3}, description="the MicroStrain 3DM-GX3 on the pole"),
     "phins": _record({
         "protocol": _string("nmea | stdbin | both"),
         "rate_hz": _number("PHINS output rate", "Hz"),
         "baud": _integer("PHINS baud rate", "bit/s"),
         "latency_s": _number("PHINS output latency", "s"),
         "noise": _NOISE_PHINS}, description="the iXblue PHINS"),
     "adv": _record({
         "lever_arm_m": _vector(3, "ADV head lever arm from the PHINS origin", _XYZ_B),
         "lever_arm_tolerance_m": _TOLERANCE,
         "mount_q_b_to_adv": _vector(4, "ADV probe mount rotation q_b→adv, scalar first", "1"),
         "sample_rate_hz": _number("ADV sampling rate", "Hz"),
         "baud": _integer("ADV baud rate", "bit/s"),
         "coord_system": _string("ADV coordinate system: xyz | beam | enu")}, description="the Nortek Vector ADV"),
     "dvl": _record({
         "forward_lever_arm_m": _vector(3, "forward DVL lever arm", _XYZ_B),
         "aft_lever_arm_m": _vector(3, "aft DVL lever arm", _XYZ_B)}, description="the DVLs"),
     "site": _record({
         "latitude_deg": _number("latitude, north positive, for the earth rate (missing: unknown)", "deg")},
         description="where the dive is"),
     "calibration": _record({
         "gyro_bias_radps": _vector(3, "GX3 gyro bias, μ", "rad/s"),
         "time_offset_s": _number("added to GX3 times to align them with PHINS times", "s"),
         "clock_skew_ppm": _number("GX3 clock rate relative to the PHINS", "ppm"),
         "produced_by": _string("what produced them (log and date)")}, description="calibration results in force"),
     "source": _string("file the configuration was read from (empty: the built-in one)"),
     "alignment": _record({
         "q_b_to_mu": _vector(4, "mount rotation used, scalar first", "1"),
         "gyro_bias_radps": _vector(3, "gyro bias used, μ", "rad/s"),
         "time_offset_s": _number("GX3 time offset used", "s"),
         "clock_skew_ppm": _number("GX3 clock skew used", "ppm"),
         "reference_epoch_s": _number("epoch the skew is applied from", "s since the Unix epoch"),
         "source": _string("where the alignment came from")},
         description="fused log: the alignment used"),
     "fusion": _record({
         "model": _string("filter model: full or seed"),
         "smooth": _boolean("RTS smoothing on"),
         "lag_s": _number("fixed-lag smoother lag (missing when not smoothing)", "s"),
         "window_s": _number("length of the windows the log is read in", "s")},
         description="fused log: the fusion options used"),
     "command": _record({
         "log": _string("the log fused"),
         "calib": _string("the alignment file given (missing: none)"),
         "window": _vector(2, "the span fused, from the log's first message (missing: all)", "s")},
         description="fused log: the polecal fuse command")})

_HOST_CLOCK = _schema(
    "polecal.HostClock",
    "The host's monotonic clock (every host time in the log) and its mapping to UTC.",
    {"clock": _string("the host clock (e.g. CLOCK_MONOTONIC)"),
     "mono_at_start_ns": _integer("monotonic time of the mapping", "ns"),
     "utc_at_start_ns": _integer("UTC at the mapping", "ns since the Unix epoch"),
     "utc_minus_mono_ns": _integer("UTC − monotonic at start", "ns"),
     "uncertainty_ns": _integer("uncertainty of the mapping", "ns"),
     "utc_minus_mono_now_ns": _integer("UTC − monotonic when written", "ns")},
    required=("clock", "mono_at_start_ns", "utc_minus_mono_ns"))

# -- deck results -----------------------------------------------------------------------------------

_SEGMENT = _record({
    "start_s": _number("start of the rotation, session clock", "s"), "end_s": _number("its end", "s"),
    "label": _string("signed dominant axis, e.g. +X"), "angle_deg": _number("rotation angle", "deg"),
    "rotvec_rad": _vector(3, "∫ω dt, bias removed, in the sensor frame", "rad"),
    "purity": _number("|φ_axis| / path", "1"), "peak_rate_radps": _number("largest smoothed rate norm", "rad/s")},
    description="a rotation found in the sensor's rates")
_TRIAL = _record({
    "intended": _string("the rotation made, mechanical axes (e.g. +X)"),
    "status": _string("ok | wrong | impure | not-found | no-response"),
    "start_s": _number("start of the rotation used", "s"), "end_s": _number("its end", "s"),
    "segment": _integer("index of the rotation used in segments"),
    "return_segment": _integer("index of its way back"), "measured": _string("signed dominant axis measured"),
    "purity": _number("purity of the rotation", "1"), "angle_deg": _number("measured angle", "deg"),
    "reference_angle_deg": _number("reference mode: the PHINS' angle", "deg")},
    required=("intended", "status"), description="an intended rotation and what was measured")
_VERDICT = _record({
    "axis": _string("X, Y or Z"), "verdict": _string("ok, or what is wrong with the axis"),
    "message": _string("for the technician"), "reads_as": _string("what +axis was measured as, e.g. -Y"),
    "purity": _number("median purity of the rotations used", "1"),
    "trials": {"type": "array", "items": {"type": "integer"}, "description": "indices of the trials about it"}},
    required=("axis", "verdict", "message"), description="verdict about one axis")

_AXIS_CHECK = _schema(
    "polecal.AxisCheck", "The deck's hand-rotation axis check (calib.axis_check): its steps and verdicts.",
    {"device": _DEVICE, "kind": _string("axis_check"),
     "steps": {"type": "array", "description": "the wizard's steps", "items": _record({
         "label": _string("the rotation asked for"), "start_s": _number("start, session clock", "s"),
         "end_s": _number("end, session clock", "s")}, required=("label",))},
     "result": _record({
         "passed": _boolean("every axis ok"), "mode": _string("guided | reference | unguided"),
         "sensor": _string("gx3 or phins"), "sign_checked": _boolean("signs and axis order were judged"),
         "axes": _record({a: _VERDICT for a in "XYZ"}, description="verdict per axis"),
         "segments": {"type": "array", "items": _SEGMENT, "description": "rotations detected"},
         "trials": {"type": "array", "items": _TRIAL, "description": "intended rotations and what was measured"},
         "extra_segments": {"type": "array", "items": {"type": "integer"},
                            "description": "detected rotations no trial used"},
         "bias_radps": _vector(3, "rate bias removed, sensor frame", "rad/s"),
         "noise_floor_radps": _number("smoothed rate-norm noise", "rad/s"),
         "thresholds_radps": _vector(2, "detection thresholds (low, high)", "rad/s"),
         "purity_min": _number("least purity of a clean rotation", "1"),
         "notes": _strings("further remarks for the technician")},
         required=("passed", "mode", "sensor", "sign_checked", "axes"), description="missing until finished")},
    required=("device", "kind", "steps"))

_COARSE = _schema(
    "polecal.CoarseAlign", "The deck's coarse alignment (calib.coarse_align): the GX3 mount from its AHRS.",
    {"device": _DEVICE, "kind": _string("coarse_align"),
     "q_b_to_mu": _vector(4, "mount rotation q_bμ, scalar first", "1"), "method": _string("how it was found"),
     "heading_trusted": _boolean("the GX3 heading (magnetometer) was used"),
     "samples_used": _integer("samples used"), "samples_rejected": _integer("samples rejected"),
     "scatter_deg": {"type": "array", "items": {"type": "number"}, "description": "scatter per axis (deg)"},
     "scatter_rms_deg": _number("RMS scatter", "deg"), "tilt_spread_deg": _number("spread of the tilts seen", "deg"),
     "unobserved_axis_mu": _vector(3, "axis the motion did not observe, μ", "1"),
     "angle_from_nominal_deg": _number("angle from the configured mount", "deg"),
     "message": _string("for the technician")},
    required=("device", "kind", "method", "message"))

# -- fusion ---------------------------------------------------------------------------------------

_MOTION = _schema(
    "polecal.fusion.Motion",
    "Fusion state per GX3 sample: motion of the pole tip relative to the vehicle (DESIGN.md §5).",
    {"dv_b_mps": _vector(3, "Δv, tip velocity relative to the rigid-body prediction, b", "m/s"),
     "v_mu_ned_mps": _vector(3, "velocity of the GX3, NED", "m/s"),
     "v_adv_ned_mps": _vector(3, "velocity of the ADV head, NED", "m/s"),
     "sigma_dv_b_mps": _vector(3, "1σ of Δv, b", "m/s"),
     "gyro_bias_radps": _vector(3, "GX3 gyro bias, μ", "rad/s"),
     "accel_bias_mps2": _vector(3, "GX3 accelerometer bias, μ", "m/s²"),
     "sigma_v_adv_ned_mps": _vector(3, "1σ of the ADV head velocity, NED", "m/s"),
     "flex_tilt_rad": _vector(3, "flex tilt of the pole δθ (R_μb(t) = Exp(δθ) R_μb), b", "rad"),
     "nis": _number("normalised innovation squared of the gyro measurement (≈ 3 when healthy; missing "
                    "where no update was made)", "1"),
     "alpha": _number("process-noise scale α", "1")})

_CURRENT = _schema(
    "polecal.fusion.Current",
    "Ocean current resolved in the world frame, per ADV sample (/fusion/current) or averaged over a bin "
    "(/fusion/current_1s, /fusion/current_1min; log time: the later of the bin start and its first sample).",
    {"current_ned_mps": _vector(3, "water velocity over ground, NED (bins: the mean)", "m/s"),
     "sigma_current_ned_mps": _vector(3, "1σ of the current, NED (bins: of the mean)", "m/s"),
     "v_adv_ned_mps": _vector(3, "per sample: ADV head velocity used, NED", "m/s"),
     "std_current_ned_mps": _vector(3, "bins: sample standard deviation (turbulence and noise), NED", "m/s"),
     "count": _integer("bins: ADV samples averaged"),
     "width_s": _number("bins: bin width", "s"),
     "start_s": _number("bins: bin start, a multiple of width_s", "s since the Unix epoch")},
    required=("current_ned_mps", "sigma_current_ned_mps"))

# -- well-known Foxglove schemas -----------------------------------------------------------------

_TIME = _record({"sec": {"type": "integer", "minimum": 0, "description": "whole seconds since the Unix epoch"},
                 "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999,
                          "description": "nanoseconds past sec"}},
                required=("sec", "nsec"), description="time, since the Unix epoch")

LOG_LEVELS = {"UNKNOWN": 0, "DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}
"""foxglove.LogLevel values."""

_FOXGLOVE_LOG = _schema(
    "foxglove.Log", "A log message (foxglove.Log): one device or fusion event for the Log panel.",
    {"timestamp": {**_TIME, "description": "time of the event"},
     "level": {"type": "integer", "enum": list(LOG_LEVELS.values()),
               "description": "foxglove.LogLevel: 0 unknown, 1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
     "message": _string("the event in words: kind, then its details"),
     "name": _string("the device (gx3, phins, adv) or fusion"),
     "file": _string("the topic the full event is on"),
     "line": {"type": "integer", "minimum": 0, "description": "sequence of the event on its topic (0: unknown)"}},
    required=("timestamp", "level", "message", "name", "file", "line"))

_XYZ = _record({a: _number(f"{a} coordinate", "m") for a in "xyz"}, required=tuple("xyz"))
_QUATERNION = _record({a: _number(f"{a} component", "1") for a in "xyzw"}, required=tuple("xyzw"))

_FRAME_TRANSFORMS = _schema(
    "foxglove.FrameTransforms",
    "foxglove.FrameTransforms: the frames of the pole (FRAMES), each child's origin and orientation in its parent.",
    {"transforms": {"type": "array", "description": "the transforms at one instant",
                    "items": _record({
                        "timestamp": {**_TIME, "description": "time of the transform"},
                        "parent_frame_id": _string("parent frame"),
                        "child_frame_id": _string("child frame"),
                        "translation": {**_XYZ, "description": "child origin in the parent frame (m)"},
                        "rotation": {**_QUATERNION, "description": "child orientation in the parent frame, "
                                     "x y z w (v_parent = R v_child)"}},
                        required=("timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"),
                        description="foxglove.FrameTransform")}},
    required=("transforms",))

FRAMES = {"world": "NED, origin at the vehicle's PHINS (flat world)", "body": "vehicle body b, FSD, PHINS origin",
          "gx3": "the GX3 instrument frame μ, on the flexing pole", "adv": "the ADV head, on the flexing pole"}
"""Frame ids of ``/tf`` (:func:`acq.log.foxglove_messages.frame_transforms`)."""

SCHEMAS: dict[str, dict[str, Any]] = {s["title"]: s for s in (
    _GX3_IMU, _PHINS_NAV, _NORTEK_VELOCITY, _NORTEK_SYSTEM, _NORTEK_IMU, _NORTEK_CONFIG, _CLOCK, _EVENT,
    _FUSION_EVENT, _CONFIG, _HOST_CLOCK, _AXIS_CHECK, _COARSE, _MOTION, _CURRENT, _FOXGLOVE_LOG,
    _FRAME_TRANSFORMS)}

_FIXED_TOPICS = {
    "/gx3/imu": "polecal.gx3.Imu",
    "/phins/nav": "polecal.phins.Nav",
    "/adv/velocity": "polecal.nortek.Velocity",
    "/adv/system": "polecal.nortek.System",
    "/adv/imu": "polecal.nortek.Imu",
    "/adv/config": "polecal.nortek.Config",
    "/polecal/config": "polecal.Config",
    "/polecal/host_clock": "polecal.HostClock",
    "/polecal/axis_check": "polecal.AxisCheck",
    "/polecal/coarse_align": "polecal.CoarseAlign",
    "/fusion/motion": "polecal.fusion.Motion",
    "/fusion/current": "polecal.fusion.Current",
    "/fusion/current_1s": "polecal.fusion.Current",
    "/fusion/current_1min": "polecal.fusion.Current",
    "/fusion/events": "polecal.fusion.Event",
    "/tf": "foxglove.FrameTransforms",
}
_DEVICE_TOPIC = re.compile(r"^/[a-z][a-z0-9_]*/(clock|events|log|tf)$")
_DEVICE_SCHEMAS = {"clock": "polecal.ClockModel", "events": "polecal.DeviceEvent", "log": "foxglove.Log",
                   "tf": "foxglove.FrameTransforms"}


def schema_name_for_topic(topic: str) -> str | None:
    """Schema name of a decoded topic of the log contract, or None if the topic has no default."""
    if topic in _FIXED_TOPICS:
        return _FIXED_TOPICS[topic]
    match = _DEVICE_TOPIC.match(topic)
    return _DEVICE_SCHEMAS[match.group(1)] if match else None


def schema_bytes(name: str) -> bytes:
    """The schema ``name`` as stored in an MCAP Schema record (compact UTF-8 JSON)."""
    return _BYTES[name]


_BYTES = {name: json.dumps(s, separators=(",", ":"), ensure_ascii=False).encode() for name, s in SCHEMAS.items()}
