"""Geometry and sensor configuration: one documented TOML format, typed dataclasses.

The format is the file :file:`calib/default_config.toml` (its comments document every key;
its values are those of report AT26-17). A user file may give any subset of the keys; the
rest keep their defaults. Each key is declared once, in the dataclasses below, by a
:func:`_key` entry that carries its kind and bounds; the same declarations drive parsing,
validation and :func:`dump_config`. :func:`update_config_file` writes a changed configuration
back into a user's file, keeping its comments and layout and touching only the changed keys.

Frames and units: DESIGN.md §3 (body FSD, scalar-first ``q_a_to_b``, SI units).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from calib.errors import ConfigError

__all__ = [
    "AdvConfig",
    "CalibrationConfig",
    "Config",
    "DvlConfig",
    "MicrostrainConfig",
    "MicrostrainNoise",
    "PhinsConfig",
    "PhinsNoise",
    "SiteConfig",
    "changed_keys",
    "default_config_path",
    "dump_config",
    "load_config",
    "update_config_file",
]

MAX_LEVER_ARM_M = 20.0
UNIT_QUATERNION_TOLERANCE = 1e-6


def _key(kind: str, *, low: float | None = None, high: float | None = None,
         choices: tuple[str, ...] = (), optional: bool = False):
    """Declare one config key: ``kind`` is float, int, str, vec3, quat, tol3 (3×[minus, plus]).

    Values come from the packaged default file; an ``optional`` key may be absent (None).
    """
    meta = {"kind": kind, "low": low, "high": high, "choices": choices}
    return field(default=None, metadata=meta) if optional else field(metadata=meta)


def _section(cls):
    """Declare a nested table holding dataclass ``cls``."""
    return field(metadata={"kind": "table", "cls": cls})


@dataclass(frozen=True)
class MicrostrainNoise:
    """GX3 noise spectral densities (report eq. 3.22–3.29)."""

    gyro_white_radps_rthz: float = _key("float", low=0.0)
    gyro_bias_instability_radps: float = _key("float", low=0.0)
    gyro_bias_walk_radps2_rthz: float = _key("float", low=0.0)
    accel_white_mps2_rthz: float = _key("float", low=0.0)
    accel_bias_instability_mps2: float = _key("float", low=0.0)
    accel_bias_walk_mps3_rthz: float = _key("float", low=0.0)
    gyro_bias_instability_tau_s: float = _key("float", low=0.0)


@dataclass(frozen=True)
class MicrostrainConfig:
    """Pole IMU: lever arm and pivot in body FSD (m), mount rotation ``q_b_to_mu``."""

    lever_arm_m: list = _key("vec3")
    lever_arm_tolerance_m: list = _key("tol3")
    mount_q_b_to_mu: list = _key("quat")
    pivot_m: list = _key("vec3")
    sample_rate_hz: float = _key("float", low=1.0, high=1000.0)
    baud: int = _key("int", low=1200, high=921600)
    noise: MicrostrainNoise = _section(MicrostrainNoise)

    @property
    def lever_arm(self) -> np.ndarray:
        """Lever arm PHINS centre → Microstrain (3,), m, body FSD."""
        return np.array(self.lever_arm_m)

    @property
    def pivot(self) -> np.ndarray:
        """Pole pivot (3,), m, body FSD."""
        return np.array(self.pivot_m)

    @property
    def q_b_to_mu(self) -> np.ndarray:
        """Mount rotation (4,), scalar first, normalised."""
        q = np.array(self.mount_q_b_to_mu)
        return q / np.linalg.norm(q)


@dataclass(frozen=True)
class PhinsNoise:
    """PHINS output noise (RMS) and inertial spectral densities."""

    attitude_rad: float = _key("float", low=0.0)
    velocity_mps: float = _key("float", low=0.0)
    gyro_white_radps_rthz: float = _key("float", low=0.0)
    accel_white_mps2_rthz: float = _key("float", low=0.0)


@dataclass(frozen=True)
class PhinsConfig:
    """PHINS output settings."""

    protocol: str = _key("str", choices=("nmea", "stdbin", "both"))
    rate_hz: float = _key("float", low=0.1, high=200.0)
    baud: int = _key("int", low=1200, high=921600)
    latency_s: float = _key("float", low=0.0, high=1.0)
    noise: PhinsNoise = _section(PhinsNoise)


@dataclass(frozen=True)
class AdvConfig:
    """ADV sample volume: lever arm in body FSD (m), probe mount rotation ``q_b_to_adv``; the
    Vector's output rate (Hz), serial speed and velocity coordinates, which hold until the
    instrument's own configuration record is seen in the stream."""

    lever_arm_m: list = _key("vec3")
    lever_arm_tolerance_m: list = _key("tol3")
    mount_q_b_to_adv: list = _key("quat")
    sample_rate_hz: float = _key("float", low=0.1, high=64.0)
    baud: int = _key("int", low=1200, high=921600)
    coord_system: str = _key("str", choices=("xyz", "beam", "enu"))

    @property
    def lever_arm(self) -> np.ndarray:
        """Lever arm PHINS centre → ADV sample volume (3,), m, body FSD."""
        return np.array(self.lever_arm_m)

    @property
    def q_b_to_adv(self) -> np.ndarray:
        """Probe mount rotation (4,), scalar first, normalised."""
        q = np.array(self.mount_q_b_to_adv)
        return q / np.linalg.norm(q)


@dataclass(frozen=True)
class DvlConfig:
    """DVL lever arms in body FSD (m), for reference."""

    forward_lever_arm_m: list = _key("vec3")
    aft_lever_arm_m: list = _key("vec3")


@dataclass(frozen=True)
class SiteConfig:
    """Where the vehicle works; the latitude enables earth-rate modelling (DESIGN.md §5.7)."""

    latitude_deg: float | None = _key("float", low=-90.0, high=90.0, optional=True)


@dataclass(frozen=True)
class CalibrationConfig:
    """Fine-alignment results in force besides the mount (``polecal align fine --write-config``).

    gyro_bias_radps : GX3 gyro bias, μ, rad/s. time_offset_s : add to GX3 times to align them
    with PHINS times, s. clock_skew_ppm : GX3 clock rate relative to the PHINS. produced_by : what
    produced them (log and date).
    """

    gyro_bias_radps: list | None = _key("vec3", optional=True)
    time_offset_s: float | None = _key("float", low=-10.0, high=10.0, optional=True)
    clock_skew_ppm: float | None = _key("float", low=-1000.0, high=1000.0, optional=True)
    produced_by: str | None = _key("str", optional=True)


@dataclass(frozen=True)
class Config:
    """The whole configuration; ``source`` names the file it came from."""

    microstrain: MicrostrainConfig = _section(MicrostrainConfig)
    phins: PhinsConfig = _section(PhinsConfig)
    adv: AdvConfig = _section(AdvConfig)
    dvl: DvlConfig = _section(DvlConfig)
    site: SiteConfig = _section(SiteConfig)
    calibration: CalibrationConfig = _section(CalibrationConfig)
    source: str = field(default="<defaults>", compare=False)

    def replace(self, section: str, **changes) -> Config:
        """A copy with keys of one section changed (validated like a file); ``None`` removes an optional key."""
        data = to_dict(self)
        data[section] = {k: v for k, v in _merged(data[section], changes).items() if v is not None}
        return _build(Config, data, self.source, "")


def default_config_path() -> Path:
    """Path of the packaged default file (values of report AT26-17)."""
    return Path(str(resources.files("calib").joinpath("default_config.toml")))


def load_config(path: str | Path | None = None) -> Config:
    """Read and validate a config file; ``None`` gives the packaged defaults.

    Raises :class:`ConfigError` naming file, key and value for an unknown key, a wrong
    type or length, NaN/inf, a non-unit quaternion, a lever arm over 20 m, or a value out
    of range; also for a missing or malformed file.
    """
    defaults = _read_toml(default_config_path())
    if path is None:
        return _build(Config, defaults, "<defaults>", "")
    user = _read_toml(Path(path))
    return _build(Config, _merged(defaults, user), str(path), "")


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found (`polecal config init {path}` writes a starter one; "
                          "without --config the built-in defaults are used)") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a config file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config file ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a text config file (byte 0x{exc.object[exc.start]:02x} at offset "
                          f"{exc.start} is not UTF-8; a TOML file is UTF-8 text)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


def _merged(defaults: dict, user: dict) -> dict:
    """``defaults`` with ``user``'s keys laid over it, table by table."""
    out = dict(defaults)
    for key, value in user.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def _build(cls, data: dict, source: str, prefix: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: [{prefix.rstrip('.')}] must be a table, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "source"}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{source}: unknown key {prefix}{unknown[0]} (known: {', '.join(sorted(fields))})")
    values = {}
    for name, f in fields.items():
        key = prefix + name
        if name not in data:
            if f.default is dataclasses.MISSING:
                raise ConfigError(f"{source}: missing key {key}")
            continue
        if f.metadata["kind"] == "table":
            values[name] = _build(f.metadata["cls"], data[name], source, key + ".")
        else:
            values[name] = _check_value(f.metadata, data[name], source, key)
    if cls is Config:
        values["source"] = source
    return cls(**values)


def _finite_number(value, source: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{source}: {key} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{source}: {key} must be finite, got {value!r}")
    return float(value)


def _numbers(value, n: int, source: str, key: str) -> list[float]:
    if not isinstance(value, list) or len(value) != n:
        raise ConfigError(f"{source}: {key} must be a list of {n} numbers, got {value!r}")
    return [_finite_number(v, source, f"{key}[{i}]") for i, v in enumerate(value)]


def _check_value(meta, value, source: str, key: str):
    kind = meta["kind"]
    if kind == "str":
        if not isinstance(value, str) or (meta["choices"] and value not in meta["choices"]):
            if not meta["choices"]:
                raise ConfigError(f"{source}: {key} must be a string, got {value!r}")
            raise ConfigError(f"{source}: {key} must be one of {', '.join(meta['choices'])}, got {value!r}")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: {key} must be an integer, got {value!r}")
        out = value
    elif kind == "float":
        out = _finite_number(value, source, key)
    elif kind == "vec3":
        out = _numbers(value, 3, source, key)
        if key.endswith("lever_arm_m") and np.linalg.norm(out) > MAX_LEVER_ARM_M:
            raise ConfigError(f"{source}: {key} = {value!r} is {np.linalg.norm(out):.1f} m long, "
                              f"over the {MAX_LEVER_ARM_M:.0f} m limit (metres, not millimetres?)")
        return out
    elif kind == "quat":
        out = _numbers(value, 4, source, key)
        norm = math.sqrt(sum(v * v for v in out))
        if abs(norm - 1.0) > UNIT_QUATERNION_TOLERANCE:
            raise ConfigError(f"{source}: {key} = {value!r} is not a unit quaternion (norm {norm:.9f})")
        return out
    elif kind == "tol3":
        if not isinstance(value, list) or len(value) != 3:
            raise ConfigError(f"{source}: {key} must be 3 pairs [minus, plus], got {value!r}")
        out = [_numbers(v, 2, source, f"{key}[{i}]") for i, v in enumerate(value)]
        for i, (minus, plus) in enumerate(out):
            if minus > 0.0 or plus < 0.0:
                raise ConfigError(f"{source}: {key}[{i}] = {value[i]!r} must be [minus <= 0, plus >= 0]")
        return out
    else:  # pragma: no cover - a declaration error, not a user error
        raise AssertionError(kind)
    if meta["low"] is not None and out < meta["low"] or meta["high"] is not None and out > meta["high"]:
        low, high = meta["low"], meta["high"]
        if low is not None and high is not None:
            raise ConfigError(f"{source}: {key} = {value!r} is outside [{low}, {high}]")
        raise ConfigError(f"{source}: {key} = {value!r} must be " + (f"≥ {low}" if low is not None else f"≤ {high}"))
    return out


def to_dict(obj) -> dict:
    """Plain nested dict of a config (TOML-ready; ``None`` values dropped)."""
    out = {}
    for f in dataclasses.fields(obj):
        if f.name == "source":
            continue
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = to_dict(value)
        elif value is not None:
            out[f.name] = value
    return out


def _toml_value(value) -> str:
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def dump_config(config: Config) -> str:
    """TOML text of ``config`` that :func:`load_config` reads back to an equal ``Config``."""
    lines: list[str] = []

    def table(name: str, data: dict) -> None:
        scalars = {k: v for k, v in data.items() if not isinstance(v, dict)}
        lines.append(f"[{name}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in scalars.items())
        lines.append("")
        for k, v in data.items():
            if isinstance(v, dict):
                table(f"{name}.{k}", v)

    for section, data in to_dict(config).items():
        table(section, data)
    return "\n".join(lines)


def _flat(data: dict, prefix: tuple[str, ...] = ()) -> dict[tuple[str, ...], object]:
    """``{("microstrain", "noise", "gyro_white_radps_rthz"): value, …}`` of a nested dict."""
    out = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flat(value, prefix + (key,)))
        else:
            out[prefix + (key,)] = value
    return out


def changed_keys(old: Config, new: Config) -> list[str]:
    """Dotted names of the keys whose values differ between two configs (a removed optional key
    counts as changed), in declaration order."""
    before, after = _flat(to_dict(old)), _flat(to_dict(new))
    keys = list(after) + [k for k in before if k not in after]
    return [".".join(k) for k in keys if before.get(k) != after.get(k)]


def _table_at(doc, path: tuple[str, ...]):
    """The tomlkit table at ``path`` in ``doc``, created (as a super-table where it only holds tables) if missing."""
    import tomlkit

    node = doc
    for depth, name in enumerate(path):
        if name not in node:
            node.append(name, tomlkit.table(is_super_table=depth < len(path) - 1))
        node = node[name]
    return node


def _toml_item(value):
    import tomlkit

    if isinstance(value, list) and value and isinstance(value[0], list):
        outer = tomlkit.array()
        for row in value:
            outer.append(tomlkit.array(row))
        return outer
    return tomlkit.item(value)


def update_config_file(path: str | Path, config: Config) -> list[str]:
    """Make the user config file at ``path`` give ``config``, changing only what must change.

    The file's present contents (laid over the defaults; nothing when it does not exist) are
    compared with ``config``: each key whose value differs is set — or removed, for an optional
    key ``config`` no longer has — and every other line, comment and blank is kept as it was
    (tomlkit). So a new file holds only the keys that differ from the defaults. The text is
    checked to read back as ``config``, then written atomically (a temporary file beside it,
    fsync, rename, fsync of the folder: :mod:`acq.atomic_file`). Returns the dotted names of the
    keys changed (empty: the file already gave ``config`` and was left untouched).
    """
    import tomlkit

    from acq.atomic_file import OutputError, atomic_write_text

    path = Path(path)
    if path.exists():
        current = load_config(path)
        text = path.read_text(encoding="utf-8")
    else:
        current, text = load_config(None), ""
    changed = changed_keys(current, config)
    if not changed:
        return []
    doc = tomlkit.parse(text)
    values = _flat(to_dict(config))
    for name in changed:
        *tables, key = tuple(name.split("."))
        table = _table_at(doc, tuple(tables))
        if tuple(name.split(".")) in values:
            table[key] = _toml_item(values[tuple(name.split("."))])
        elif key in table:
            del table[key]
    new_text = tomlkit.dumps(doc)
    written = _build(Config, _merged(_read_toml(default_config_path()), tomllib.loads(new_text)), str(path), "")
    if written != config:  # pragma: no cover - a bug in the update, never the user's fault
        raise ConfigError(f"{path}: the updated file would not read back as the new configuration; not written")
    try:
        atomic_write_text(path, new_text)
    except OutputError as exc:
        raise ConfigError(f"config not written: {exc}") from None
    return changed
