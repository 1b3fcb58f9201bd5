"""JSON Schemas of the decoded MCAP channels, so Foxglove can show them (DESIGN.md §7).

Each decoded channel is JSON (message encoding ``json``) with a ``jsonschema`` schema whose
top level is an object, as Foxglove requires. The schemas are permissive
(``additionalProperties: true``): they list the key fields with their units so the Foxglove
panels can offer them, and later decoders may add more. Arrays of a fixed length are vectors
in the frame their name gives (``_b`` body FSD, ``_ned`` world NED, ``_mu`` instrument frame);
quaternions are scalar first. A value that is not a number (NaN) is stored as ``null``.

Times: ``log_time`` of a decoded message is the disciplined sample time (ns since the Unix
epoch, DESIGN.md §4); fields ending ``_s`` are seconds, ``_ns`` nanoseconds.

:data:`SCHEMAS` maps a schema name to its schema; :func:`schema_name_for_topic` gives the
schema of each topic of the log contract.
"""

from __future__ import annotations

import json
import re
from typing import Any

__all__ = ["SCHEMAS", "schema_bytes", "schema_name_for_topic"]

_NUMBER = {"type": ["number", "null"]}
_INTEGER = {"type": "integer"}
_STRING = {"type": "string"}


def _vector(n: int, unit: str, what: str) -> dict[str, Any]:
    return {"type": "array", "items": _NUMBER, "minItems": n, "maxItems": n,
            "description": f"{what} ({unit})"}


def _number(unit: str, what: str) -> dict[str, Any]:
    return {**_NUMBER, "description": f"{what} ({unit})"}


def _object(title: str, description: str, properties: dict[str, Any],
            required: tuple[str, ...] = ()) -> dict[str, Any]:
    schema: dict[str, Any] = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "additionalProperties": True,
    }
    if required:
        schema["required"] = list(required)
    return schema


_TYPE = {"type": "string", "description": "decoder message type, e.g. gx3.accel_rate_mag_matrix"}

SCHEMAS: dict[str, dict[str, Any]] = {
    "polecal.gx3.Imu": _object(
        "polecal.gx3.Imu", "One GX3 sample in the instrument frame μ, SI units.",
        {
            "type": _TYPE,
            "ticks": {**_INTEGER, "description": "GX3 timer (u32, 62 500 ticks/s, wraps)"},
            "t_dev_s": _number("s", "device time, unwrapped"),
            "host_time_ns": {**_INTEGER, "description": "host receive time of the read (ns, Unix epoch)"},
            "gyro_radps": _vector(3, "rad/s", "angular rate, μ"),
            "accel_mps2": _vector(3, "m/s²", "specific force, μ"),
            "mag_gauss": _vector(3, "gauss", "magnetic field, μ"),
            "q_mu_to_w": _vector(4, "scalar first", "device orientation of μ in NED"),
        }),
    "polecal.phins.Nav": _object(
        "polecal.phins.Nav", "One PHINS navigation epoch in polecal conventions (body FSD, NED).",
        {
            "type": _TYPE,
            "utc_s": _number("s since the Unix epoch", "INS validity time"),
            "roll_rad": _number("rad", "roll, starboard down positive"),
            "pitch_rad": _number("rad", "pitch, bow up positive"),
            "heading_rad": _number("rad", "heading, clockwise from north"),
            "rates_b_radps": _vector(3, "rad/s", "angular rate, b"),
            "vel_ned_mps": _vector(3, "m/s", "velocity, NED"),
            "accel_b_mps2": _vector(3, "m/s²", "specific force, b"),
            "lat_deg": _number("deg", "latitude, north positive"),
            "lon_deg": _number("deg", "longitude, east positive"),
            "depth_m": _number("m", "depth, positive down"),
        }),
    "polecal.nortek.Velocity": _object(
        "polecal.nortek.Velocity",
        "One Nortek Vector velocity data record (0xA5 0x10) as the instrument reports it (reference/phins.md §4.1).",
        {
            "type": _TYPE,
            "count": {**_INTEGER, "description": "ensemble count (u8, wraps at 256; device time = unwrapped / fs)"},
            "vel_mps": _vector(3, "m/s", "water velocity relative to the probe, in coord_system"),
            "coord_system": {"type": "string", "description": "xyz | beam | enu | unknown (user configuration)"},
            "vel_xyz_mps": _vector(3, "m/s", "water velocity, probe XYZ (when XYZ, or beam with the head's T)"),
            "vel_scale_mm": _number("mm/s per count", "velocity scale, 1 or 0.1"),
            "amp_counts": _vector(3, "counts", "beam amplitudes"),
            "corr_pct": _vector(3, "%", "beam correlations"),
            "pressure_dbar": _number("dbar", "pressure"),
            "fs_hz": _number("Hz", "sampling rate the device time is computed with"),
        }),
    "polecal.nortek.System": _object(
        "polecal.nortek.System", "One Nortek Vector system data record (0xA5 0x11).",
        {
            "type": _TYPE,
            "clock_s": _number("s since the Unix epoch", "instrument clock (whole seconds), read as UTC"),
            "battery_v": _number("V", "battery voltage"),
            "sound_speed_mps": _number("m/s", "sound speed"),
            "heading_rad": _number("rad", "heading (Nortek convention; 0 with the IMU option)"),
            "pitch_rad": _number("rad", "pitch (Nortek convention)"),
            "roll_rad": _number("rad", "roll (Nortek convention)"),
            "temperature_c": _number("°C", "temperature"),
            "error": {**_INTEGER, "description": "error byte"},
            "status": {**_INTEGER, "description": "status byte (bit 0: orientation down)"},
        }),
    "polecal.nortek.Imu": _object(
        "polecal.nortek.Imu", "One Vector IMU-option record (0xA5 0x71): the embedded GX3 reply, SI, GX3 frame μ.",
        {
            "type": _TYPE,
            "ensemble_count": {**_INTEGER, "description": "count of the velocity record it belongs to"},
            "ahrs_type": {"type": "string", "description": "GX3 reply carried (e.g. accel_rate_mag_orient)"},
            "accel_mps2": _vector(3, "m/s²", "specific force, μ"),
            "gyro_radps": _vector(3, "rad/s", "angular rate, μ"),
            "mag_gauss": _vector(3, "gauss", "magnetic field, μ"),
            "ticks": {**_INTEGER, "description": "GX3 timer (u32, 62 500 ticks/s)"},
        }),
    "polecal.nortek.Config": _object(
        "polecal.nortek.Config",
        "A Vector power-up record: hardware, head or user configuration, or a velocity data header.",
        {
            "type": {"type": "string", "description": "hardware_config | head_config | user_config | velocity_header"},
            "fs_hz": _number("Hz", "sampling rate (user configuration)"),
            "coord_system": {"type": "string", "description": "xyz | beam | enu (user configuration)"},
        }),
    "polecal.ClockModel": _object(
        "polecal.ClockModel",
        "A clock-model update of one device: t_host ≈ t0 + (1 + ε)·t_dev (DESIGN.md §4).",
        {
            "device": _STRING,
            "t0_s": _number("s since the Unix epoch", "host time at device time zero"),
            "skew": _number("1", "ε, device clock rate error"),
            "latency_floor_s": _number("s", "lower envelope of t_host − t_dev − t0"),
            "residual_rms_s": _number("s", "RMS of the fit residuals"),
            "n_samples": {**_INTEGER, "description": "samples in the fit"},
            "wraps": {**_INTEGER, "description": "device counter wraps so far"},
            "resets": {**_INTEGER, "description": "device clock resets or steps so far"},
        }),
    "polecal.DeviceEvent": _object(
        "polecal.DeviceEvent",
        "A device event: connect, disconnect, reset, configuration, checksum_errors, … with details.",
        {
            "device": _STRING,
            "kind": {"type": "string", "description": "connect | disconnect | open_failed | configuration | "
                     "framer_errors | clock_reset | clock_step | clock_glitch | read_mode | …"},
            "gather_s": {"type": "number", "description": "read_mode: how long (s) a read now gathers "
                         "before it watches for a quiet line (0: one read per frame)"},
            "floor_fraction": {"type": "number", "description": "read_mode: fraction of the recent reads "
                               "whose last sample came within acq.recorder.FLOOR_BAND_S of the clock envelope"},
            "port": _STRING,
            "message": _STRING,
            "bad_checksums": {**_INTEGER, "description": "frames dropped for a bad checksum so far"},
            "skipped_bytes": {**_INTEGER, "description": "bytes outside any frame so far"},
        },
        required=("kind",)),
    "polecal.Config": _object(
        "polecal.Config",
        "Geometry, sensor configuration and calibration in force (calib/default_config.toml).",
        {
            "microstrain": {"type": "object"},
            "phins": {"type": "object"},
            "adv": {"type": "object"},
            "dvl": {"type": "object"},
            "site": {"type": "object"},
            "calibration": {"type": "object", "description": "calibration results in force, if any"},
            "source": {"type": "string", "description": "file the configuration was read from"},
        }),
    "polecal.HostClock": _object(
        "polecal.HostClock",
        "The host's monotonic clock (every host time in the log) and its mapping to UTC.",
        {
            "clock": _STRING,
            "mono_at_start_ns": {**_INTEGER, "description": "monotonic time of the mapping, ns"},
            "utc_minus_mono_ns": {**_INTEGER, "description": "UTC − monotonic at start, ns"},
            "uncertainty_ns": {**_INTEGER, "description": "uncertainty of the mapping, ns"},
            "utc_minus_mono_now_ns": {**_INTEGER, "description": "UTC − monotonic when written, ns"},
        }),
    "polecal.fusion.Motion": _object(
        "polecal.fusion.Motion",
        "Fusion state: motion of the pole tip relative to the vehicle (DESIGN.md §5).",
        {
            "dv_b_mps": _vector(3, "m/s", "Δv, tip velocity relative to the rigid-body prediction, b"),
            "v_mu_ned_mps": _vector(3, "m/s", "velocity of the GX3, NED"),
            "v_adv_ned_mps": _vector(3, "m/s", "velocity of the ADV head, NED"),
            "sigma_dv_b_mps": _vector(3, "m/s", "1σ of Δv, b"),
            "gyro_bias_radps": _vector(3, "rad/s", "GX3 gyro bias, μ"),
            "accel_bias_mps2": _vector(3, "m/s²", "GX3 accelerometer bias, μ"),
        }),
    "polecal.fusion.Current": _object(
        "polecal.fusion.Current", "Ocean current resolved in the world frame.",
        {
            "current_ned_mps": _vector(3, "m/s", "water velocity over ground, NED"),
            "sigma_current_ned_mps": _vector(3, "m/s", "1σ of the current, NED"),
        }),
}

_FIXED_TOPICS = {
    "/gx3/imu": "polecal.gx3.Imu",
    "/phins/nav": "polecal.phins.Nav",
    "/adv/velocity": "polecal.nortek.Velocity",
    "/adv/system": "polecal.nortek.System",
    "/adv/imu": "polecal.nortek.Imu",
    "/adv/config": "polecal.nortek.Config",
    "/polecal/config": "polecal.Config",
    "/polecal/host_clock": "polecal.HostClock",
    "/fusion/motion": "polecal.fusion.Motion",
    "/fusion/current": "polecal.fusion.Current",
}
_DEVICE_TOPIC = re.compile(r"^/[a-z][a-z0-9_]*/(clock|events)$")
_DEVICE_SCHEMAS = {"clock": "polecal.ClockModel", "events": "polecal.DeviceEvent"}


def schema_name_for_topic(topic: str) -> str | None:
    """Schema name of a decoded topic of the log contract, or None if the topic has no default."""
    if topic in _FIXED_TOPICS:
        return _FIXED_TOPICS[topic]
    match = _DEVICE_TOPIC.match(topic)
    return _DEVICE_SCHEMAS[match.group(1)] if match else None


def schema_bytes(name: str) -> bytes:
    """The schema ``name`` as stored in an MCAP Schema record (compact UTF-8 JSON)."""
    return json.dumps(SCHEMAS[name], separators=(",", ":"), ensure_ascii=False).encode()
