"""The one record table of the Nortek Vector ADV binary protocol (and its IMU option).

Both directions walk this table (STYLE.md, "one table, both directions"): :mod:`acq.nortek.codec`
decodes and encodes every record from it, :mod:`acq.nortek.framer` and :mod:`acq.nortek.batch`
take sizes and layouts from it. Facts are from ``reference/phins.md`` §4 (cited as §4.1, §4.2),
``reference/anchors.md`` §1.3 and the Nortek reader of dolfyn cited there (DOLFYN).

Framing (§4.1). Little-endian. Every record starts with the sync byte 0xA5 and an id byte.
Velocity data (0x10) is 24 bytes and has no size field; every other record carries its size
in 16-bit words (sync, id and checksum included) at bytes 2–3. The last two bytes are the
checksum: ``(0xB58C + Σ 16-bit LE words from the 0xA5 byte up to the checksum) mod 2¹⁶``.

Fields. Each :class:`Field` names the value as sent (key in ``Message.raw``, vendor unit) and,
when it has one, its SI value (key in ``Message.fields``, ``SI = raw × scale``). Offsets are
implicit: fields follow each other from byte 2 (after sync and id) to the checksum, and
:func:`_check_table` verifies that they add up to the record length. Type codes
(:data:`CODE_SIZE`): ``u8 u16 i16 u32`` integers (``n`` > 1: a vector, or the ``shape``
given); ``str`` text of ``n`` bytes (SI value: the text before the first NUL); ``pad``
reserved bytes kept as ``bytes``; ``bcd`` the 6-byte BCD clock (minute, second, day, hour,
year − 2000, month), whose SI values are ``<si_name>_s`` (s since the Unix epoch, the
instrument clock read as UTC; NaN when not a valid date) and ``<si_name>_iso``.

Values that need more than a scale (pressure split in MSB and LSW, velocity scaled by the
user configuration, configuration bits) are derived by the codec, with their inverse for
encoding; the record docs name them.

Velocity scale (§4.1, DOLFYN ``vel_scale_mm``): velocity counts are 1 mm/s, or 0.1 mm/s when
bit 4 of the user configuration's Mode word is set. A velocity record does not say which:
the scale (and the coordinate system: 0 ENU, 1 XYZ, 2 beam) is learnt from the last user
configuration record, and is 1 mm/s (coordinate system "unknown") before one is seen.
Velocities are reported in the coordinate system the instrument used; nothing is rotated.

IMU option (§4.2, anchors.md §1.3). Record 0x71 holds a size, the ensemble count (that of the
velocity record before it), then a MicroStrain 3DM-GX3 reply whose first byte, the "AHRS id",
is the GX3 single-byte command that produced it (:data:`IMU_VARIANTS`). The GX3 layouts are
those of :mod:`acq.gx3.table` (not repeated here); the Vector stores every multi-byte element
of the reply little-endian (floats, the u32 timer and the GX3 checksum: true of all 27 043
records of the public Vector-with-IMU file per ``tests/data/nortek/README.md``, and checked
here on the 97 of its slice), whereas the GX3 sends them big-endian. Vectors stay in the
MicroStrain frame μ as sent (DOLFYN's remap to ADV axes, ``(x, y, −z)_ms = (z, y, x)_adv``,
belongs to the instrument geometry, not to the decoder).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from acq.gx3.table import REPLIES as GX3_REPLIES
from acq.gx3.table import Field as Gx3Field

__all__ = [
    "CHECKSUM_SEED", "CODE_SIZE", "COORD_SYSTEMS", "DEG", "IMU_VARIANTS", "MAX_IMU_BYTES", "MAX_RECORD_BYTES",
    "RECORDS",
    "RECORD_BY_NAME", "SYNC", "VELOCITY_ID", "Field", "ImuVariant", "Record", "fs_hz", "software_version",
]

SYNC = 0xA5
"""First byte of every record."""
CHECKSUM_SEED = 0xB58C
"""Initial value of the checksum sum (§4.1; DOLFYN 46476)."""
VELOCITY_ID = 0x10
"""Velocity data: the one record without a size field (24 bytes)."""
DEG = math.pi / 180.0
COORD_SYSTEMS = {0: "enu", 1: "xyz", 2: "beam"}
"""User-configuration coordinate system (§4.1: 0 ENU, 1 XYZ, 2 beam)."""
MAX_RECORD_BYTES = 4096
"""Largest variable-size record (probe check, IMU) the framer waits for; the public probe checks
have 910 bytes (300 samples), so a corrupt size field can hold bytes back by at most this much."""

MAX_IMU_BYTES = 256
"""Largest IMU record (0x71) framed; the known variants have 50–86 bytes."""

CODE_SIZE = {"u8": 1, "u16": 2, "i16": 2, "u32": 4, "str": 1, "pad": 1, "bcd": 6}
"""Bytes per element of each type code (``str``/``pad``: per byte of ``n``; ``bcd``: one clock)."""
INTEGER_CODES = frozenset({"u8", "u16", "i16", "u32"})
INT_RANGE = {"u8": (0, 0xFF), "u16": (0, 0xFFFF), "i16": (-0x8000, 0x7FFF), "u32": (0, 0xFFFFFFFF)}
STRUCT_CODE = {"u8": "B", "u16": "H", "i16": "h", "u32": "I"}


class Field(NamedTuple):
    """One field of a record, between the id byte and the checksum.

    name : key in ``Message.raw`` (value as sent). code : type code (:data:`CODE_SIZE`).
    n : element count (bytes for ``str``/``pad``). shape : array shape on decode (default
    ``(n,)`` when n > 1). unit : unit as sent. si_name : key in ``Message.fields`` or None
    (raw only). scale : SI = raw × scale (None: unchanged). si_unit : SI unit.
    """

    name: str
    code: str
    n: int = 1
    unit: str = ""
    si_name: str | None = None
    scale: float | None = None
    si_unit: str = ""
    shape: tuple[int, ...] | None = None

    @property
    def size(self) -> int:
        """Bytes on the wire."""
        return CODE_SIZE[self.code] * (1 if self.code == "bcd" else self.n)

    @property
    def array_shape(self) -> tuple[int, ...]:
        """Shape of the decoded value: () for a scalar."""
        if self.shape is not None:
            return self.shape
        return (self.n,) if self.n > 1 and self.code in INTEGER_CODES else ()


class Record(NamedTuple):
    """A record the Vector sends: id byte, message type name, length in bytes (None: variable), fields.

    For a variable record, ``fields`` is the fixed part after the id and ``min_length`` /
    ``max_length`` bound its size; the codec handles the rest (probe-check amplitudes, the
    embedded GX3 reply).
    """

    id: int
    name: str
    length: int | None
    fields: tuple[Field, ...]
    doc: str
    min_length: int = 0
    max_length: int = 0

    @property
    def has_size(self) -> bool:
        return self.id != VELOCITY_ID


class ImuVariant(NamedTuple):
    """The content of an IMU record (0x71) for one AHRS id.

    gx3_header : the GX3 reply stored whole (AHRS id = its header byte, then its fields and
    its checksum), or None when the content is not one GX3 reply. fields : the GX3 fields
    stored when ``gx3_header`` is None (taken from :mod:`acq.gx3.table`), followed by
    ``trailer`` undecoded bytes. length : bytes of the whole 0x71 record.
    """

    ahrs_id: int
    name: str
    gx3_header: int | None
    fields: tuple[Gx3Field, ...]
    trailer: int
    length: int
    doc: str


def fs_hz(avg_interval: int) -> float:
    """Sample rate of a Vector from the user configuration's AvgInterval: 512 / avg_interval Hz
    (§4.1, DOLFYN ``init_ADV``); NaN for 0."""
    return 512.0 / avg_interval if avg_interval else math.nan


def software_version(number: int) -> str:
    """User-configuration SWVersion → text as DOLFYN prints it: 13904 → "1.39.04"."""
    s = str(number)
    return f"{s[0]}.{s[1:3]}.{s[3:]}" if len(s) >= 4 else s


# ------------------------------------------------------------------------------------------
def _u(name: str, code: str = "u16", si_name: str | None = "", unit: str = "", scale: float | None = None,
       si_unit: str | None = None, n: int = 1, shape: tuple[int, ...] | None = None) -> Field:
    """A numeric field; ``si_name`` "" means "same as name", None "raw only"."""
    return Field(name, code, n, unit, name if si_name == "" else si_name, scale,
                 unit if si_unit is None else si_unit, shape)


def _pad(name: str, n: int) -> Field:
    return Field(name, "pad", n)


def _str(name: str, n: int) -> Field:
    return Field(name, "str", n, "", name)


_SIZE = Field("size_words", "u16", 1, "word")
_ANGLE = dict(code="i16", unit="0.1 deg", scale=0.1 * DEG, si_unit="rad")

_RECORD_LIST: tuple[Record, ...] = (
    Record(0x10, "velocity", 24, (
        _u("ana_in2_lsb", "u8", None), _u("count", "u8"),
        _u("pressure_msb", "u8", None, "0.001 dbar × 65536"), _u("ana_in2_msb", "u8", None),
        _u("pressure_lsw", "u16", None, "0.001 dbar"), _u("ana_in1", "u16"),
        _u("vel", "i16", None, "count", n=3), _u("amp", "u8", "amp_counts", "count", n=3),
        _u("corr", "u8", "corr_pct", "%", n=3)),
        "velocity data (§4.1). Derived: vel_mps (3,) m/s = vel × vel_scale_mm × 0.001 in the "
        "instrument's coordinate system (coord_system: enu / xyz / beam / unknown), "
        "pressure_dbar = (pressure_msb·65536 + pressure_lsw) × 0.001, ana_in2 = ana_in2_msb·256 + "
        "ana_in2_lsb (WHOI and DOLFYN combine AnaIn2 differently, §4.1)."),
    Record(0x11, "system", 28, (
        _SIZE, Field("clock", "bcd", 1, "BCD", "clock"),
        _u("battery", unit="0.1 V", si_name="battery_v", scale=0.1, si_unit="V"),
        _u("sound_speed", unit="0.1 m/s", si_name="sound_speed_mps", scale=0.1, si_unit="m/s"),
        _u("heading", si_name="heading_rad", **_ANGLE), _u("pitch", si_name="pitch_rad", **_ANGLE),
        _u("roll", si_name="roll_rad", **_ANGLE),
        _u("temperature", "i16", "temperature_c", "0.01 degC", 0.01, "degC"),
        _u("error", "u8"), _u("status", "u8"), _u("ana_in")),
        "system data, about once a second (§4.1): instrument clock, battery, sound speed, the "
        "compass/tilt heading, pitch and roll as the instrument reports them (Nortek conventions, "
        "0 without compass, e.g. with the IMU option), temperature, error and status bytes."),
    Record(0x12, "velocity_header", 42, (
        _SIZE, Field("clock", "bcd", 1, "BCD", "clock"), _u("n_records"),
        _u("noise", "u8", "noise_amp_counts", "count", n=3), _pad("spare1", 1),
        _u("noise_corr", "u8", "noise_corr_pct", "%", n=3), _pad("spare2", 1), _pad("spare3", 20)),
        "velocity data header, at the start of a burst (§4.1): clock, number of records, noise "
        "amplitude and correlation per beam."),
    Record(0x05, "hardware_config", 48, (
        _SIZE, _str("serial_number", 8), _u("prolog_id", "u8"), _pad("spare1", 1), _str("prolog_fw", 4),
        _u("board_config"), _u("board_freq", si_name="board_freq_khz", unit="kHz"), _u("pic_version"),
        _u("hardware_rev"),
        _u("recorder_size", unit="64 KiB", si_name="recorder_size_bytes", scale=65536, si_unit="B"),
        _u("status"), _pad("spare2", 12), _str("firmware_version", 4)),
        "hardware configuration (§4.1, 48 B; DOLFYN ``read_hdw_cfg``). Derived: vel_range "
        "normal / high (status bit 0)."),
    Record(0x04, "head_config", 224, (
        _SIZE, _u("head_config"), _u("frequency", si_name="frequency_khz", unit="kHz"), _u("head_type"),
        _str("head_serial", 12), _pad("system1", 8),
        _u("beam2inst", "i16", "beam2inst_matrix", "1/4096", 1 / 4096, "1", n=9, shape=(3, 3)),
        _pad("system2", 150), _pad("spare", 22), _u("n_beams")),
        "head configuration (§4.1, 224 B; DOLFYN ``read_hdr_cfg``): beam2inst_matrix (3, 3) maps "
        "beam velocities to XYZ, v_xyz = T · v_beam (row-major int16 / 4096 at bytes 8–25 of the "
        "176-byte system block). Derived from head_config: pressure_sensor (bit 0), compass "
        "(bit 1), tilt_sensor (bit 2), tilt_sensor_mount (bit 3, OOI's name; not documented further)."),
    Record(0x00, "user_config", 512, (
        _SIZE, _u("t1_transmit_pulse", unit="count"), _u("t2_blank", unit="count"),
        _u("t3_receive", unit="count"), _u("t4_time_between_pings", unit="count"),
        _u("t5_time_between_bursts", unit="count"), _u("n_pings"), _u("avg_interval"), _u("n_beams"),
        _u("timing_ctrl_reg"), _u("power_ctrl_reg"), _u("a1"), _u("b0"), _u("b1"),
        _u("compass_update_rate", unit="s"), _u("coord_system", si_name=None), _u("n_bins"),
        _u("bin_length"), _u("measurement_interval", unit="s"), _str("deployment_name", 6),
        _u("wrap_mode"), Field("clock_deploy", "bcd", 1, "BCD", "clock_deploy"),
        _u("diagnostics_interval", "u32", unit="s"), _u("mode"), _u("sound_speed_adjust"),
        _u("n_samples_diag"), _u("n_beams_cells_diag"), _u("n_pings_diag_wave"), _u("mode_test"),
        _u("analog_input_address"), _u("software_version_number"),
        _u("salinity", unit="0.1 ppt", si_name="salinity_ppt", scale=0.1, si_unit="ppt"),
        _pad("vel_adj_table", 180), _str("comments", 180), _u("wave_measurement_mode"),
        _u("dyn_percent_position"),
        _u("wave_transmit_pulse"), _u("wave_blank_dist"), _u("wave_cell_size"), _u("n_diag_per_wave"),
        _pad("spare1", 4), _u("n_burst_samples"), _pad("spare2", 2), _u("analog_output_scale"),
        _u("correlation_threshold"), _pad("spare3", 2), _u("transmit_pulse_lag2", unit="count"),
        _pad("spare4", 30), _u("qual_constants", n=8)),
        "user configuration (§4.1, 512 B; layout of DOLFYN ``read_user_cfg``). Derived: fs_hz = "
        "512 / avg_interval, coord_system (enu / xyz / beam), software_version text; from "
        "timing_ctrl_reg: profile_mode (bit 1 single / continuous), sampling_mode (bit 2 burst / "
        "continuous), power_level (bits 5–6), sync_out (bit 7 middle / end), sample_on_sync "
        "(bit 8), start_on_sync (bit 9); from mode: user_sound_speed (bit 0), diag_wave_mode (bit 1), "
        "analog_output (bit 2), output_format (bit 3 vector / adv), vel_scale_mm (bit 4: 1 or "
        "0.1 mm/s per count), serial_output (bit 5), stage (bit 7), analog_power_output (bit 8)."),
    Record(0x07, "probe_check", None, (_SIZE, _u("samples"), _u("first_sample")),
           "probe check data (§4.1, variable): amplitudes amp_counts (3, samples) of beams 1–3 "
           "(DOLFYN ``read_vec_check``); a fill byte, if any, is kept raw.", min_length=10,
           max_length=MAX_RECORD_BYTES),
    Record(0x71, "imu", None, (_SIZE, _u("ensemble_count", "u8")),
           "IMU data (§4.2): ensemble count and one MicroStrain reply (:data:`IMU_VARIANTS`); "
           "records of other AHRS ids up to max_length are framed and kept undecoded.",
           min_length=8, max_length=MAX_IMU_BYTES),
)


def _gx3_fields(header: int, names: tuple[str, ...]) -> tuple[Gx3Field, ...]:
    by_name = {f.name: f for f in GX3_REPLIES[header].fields}
    return tuple(by_name[n] for n in names)


def _whole(ahrs_id: int, doc: str) -> ImuVariant:
    reply = GX3_REPLIES[ahrs_id]
    return ImuVariant(ahrs_id, reply.name, ahrs_id, reply.fields, 0, 2 + 2 + 1 + reply.length + 2, doc)


_C3_FIELDS = _gx3_fields(0xC3, ("delta_angle", "delta_velocity")) + _gx3_fields(0xC5, ("M",))

_IMU_LIST: tuple[ImuVariant, ...] = (
    _whole(0xCC, "GX3 0xCC reply (accel, rate, mag, orientation matrix, timer, checksum): verified on "
                 "the public Vector-with-IMU file"),
    _whole(0xD3, "GX3 0xD3 reply (delta angle, delta velocity, mag, timer, checksum): DOLFYN reads "
                 "9 floats + 6 bytes, the GX3 reply's length; byte order taken as for 0xCC"),
    _whole(0xD2, "GX3 0xD2 reply (stabilised accel, rate, stabilised mag, timer, checksum): DOLFYN "
                 "allocates but does not decode it; length and layout from the GX3 table (assumption)"),
    ImuVariant(0xC3, "delta_angle_velocity_orient", None, _C3_FIELDS, 4, 2 + 2 + 1 + 1 + 15 * 4 + 4 + 2,
               "Vector 'dAng dVel Orient': delta angle, delta velocity (GX3 0xC3 fields), orientation "
               "matrix (GX3 0xC5 field), then 4 bytes DOLFYN skips (not a GX3 reply: no timer or "
               "checksum is known, so the 4 bytes stay raw)"),
)

RECORDS: dict[int, Record] = {r.id: r for r in _RECORD_LIST}
"""Every record the framer knows, by id byte."""
RECORD_BY_NAME: dict[str, Record] = {r.name: r for r in _RECORD_LIST}
IMU_VARIANTS: dict[int, ImuVariant] = {v.ahrs_id: v for v in _IMU_LIST}
"""IMU record content by AHRS id (§4.2: 0xC3, 0xCC, 0xD2, 0xD3)."""


def _check_table() -> None:
    """The table is self-consistent: field sizes add up to each fixed record length."""
    for r in RECORDS.values():
        body = 2 + sum(f.size for f in r.fields) + 2
        if r.length is not None and body != r.length:
            raise AssertionError(f"Nortek record 0x{r.id:02X} {r.name}: fields give {body} bytes, "
                                 f"table says {r.length}")
        if r.length is None and not body <= r.min_length <= r.max_length <= MAX_RECORD_BYTES:
            raise AssertionError(f"Nortek record 0x{r.id:02X} {r.name}: bad size bounds")
        for f in r.fields:
            if f.shape is not None and math.prod(f.shape) != f.n:
                raise AssertionError(f"Nortek {r.name}.{f.name}: shape {f.shape} does not hold {f.n}")
    for v in IMU_VARIANTS.values():
        if v.length % 2 or v.length > MAX_IMU_BYTES:
            raise AssertionError(f"Nortek IMU variant 0x{v.ahrs_id:02X}: bad length {v.length}")


_check_table()
