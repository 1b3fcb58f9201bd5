"""The MIP message table: one entry per (descriptor set, field descriptor), walked both ways.

MIP packets (gx3.md §2.1): ``75 65``, u8 descriptor set, u8 payload length, payload = fields,
then a 2-byte Fletcher checksum. A field is u8 length (counting its own 2 header bytes), u8
field descriptor, data. Every multi-byte value is big-endian.

Each :class:`FieldSpec` lists its members in wire order. A member has a type code (pyubx2
style: ``U1``/``U2``/``U4`` unsigned, ``R4``/``R8`` IEEE float, ``C16`` 16 ASCII bytes), a
shape, the key it keeps in ``Message.raw`` (vendor units, as sent) and the SI fields it
becomes (``Message.fields``). :mod:`acq.mip.codec` walks these members to decode and to
encode; :mod:`acq.mip.batch` turns the same members into numpy dtypes.

IMU data set 0x80 (gx3.md §2.2), instrument frame μ (the GX3 sensor frame):

========  =====================  ==============================================================
desc      raw (vendor)           SI field(s)
========  =====================  ==============================================================
0x04      accel_g (3,) g         accel_mps2 (3,) m/s², specific force, μ (× 9.80665)
0x05      gyro_radps (3,)        gyro_radps (3,) rad/s, μ
0x06      mag_gauss (3,)         mag_gauss (3,) gauss, μ
0x07      delta_theta_rad (3,)   delta_theta_rad (3,) rad, μ
0x08      delta_velocity_gs (3,) delta_velocity_mps (3,) m/s, μ (g·s × 9.80665)
0x09      orientation_matrix (9) orientation_matrix (3, 3) row-major, v_μ = M v_w (M = R_wμ)
0x0A      q (4,)                 q (4,) scalar first, q_μw: v_w = R(q) v_μ (MIP: p_μ = q⁻¹ p_w q)
0x0C      roll/pitch/yaw_rad     roll_rad, pitch_rad, yaw_rad: R_μw = Rz(yaw) Ry(pitch) Rx(roll)
0x0E      ticks u32              ticks, device_time_s = ticks / 62 500 (16 µs ticks, wraps)
0x12      gps_tow_s, gps_week,   gps_tow_s s, gps_week, gps_time_flags (0x01 PPS valid,
          gps_time_flags         0x02 refreshed, 0x04 initialised, 0x08 TOW valid, 0x10 week valid)
========  =====================  ==============================================================

Commands (host → device, descriptor < 0x80) and replies (device → host, ≥ 0x80): base set
0x01 — ping 0x01, set to idle 0x02, get device info 0x03 (reply 0x81), resume 0x06, soft reset
0x7E; 3DM set 0x0C — get IMU base rate 0x06 (reply 0x83), IMU message format 0x08 (reply 0x80),
data stream enable 0x11 (reply 0x85). Field 0xF1 in any command set is the ACK/NACK: echoed
command descriptor and error code (:data:`ERROR_CODES`). Descriptor values: MIP SDK
``mip_descriptors.h``, ``commands_base.h``, ``commands_3dm.h``; stream enable's device
selector 1 = IMU follows the captured command ``75 65 0C 05 05 11 01 01 01 04 1A`` (gx3.md §2.1).

Message types: a packet is one :class:`acq.message.Message`. Data set 0x80 → ``imu`` with the
fields of every IMU field merged. A command packet is named after its command (``ping``,
``imu_message_format``…). A reply packet (it holds an 0xF1 field) is named after its reply
data field (``device_info``, ``imu_base_rate``, ``imu_message_format_reply``,
``stream_enable_reply``) with the ACK's ``command`` and ``error_code`` merged in, or ``ack``
when it holds only the ACK/NACK. Anything else is ``unknown``. ``ack`` and ``unknown`` carry
``descriptor_set``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import cached_property

import numpy as np

__all__ = [
    "ACK_DESCRIPTOR", "BASE_SET", "DM3_SET", "ERROR_CODES", "FIELDS", "FUNCTIONS", "G_MPS2", "IMU_SET",
    "MESSAGES", "SYNC", "TICKS_PER_S", "Div", "FieldSpec", "Member", "Repeat", "Scale", "field_spec",
    "read_only",
]

G_MPS2 = 9.80665          # m/s² per g (DESIGN.md §3)
TICKS_PER_S = 62_500      # GX3 internal timestamp rate (gx3.md §1.4, §2.2)
SYNC = b"\x75\x65"
HEADER_LEN = 4            # sync, descriptor set, payload length
CHECKSUM_LEN = 2
MAX_PAYLOAD = 255

BASE_SET = 0x01
DM3_SET = 0x0C
IMU_SET = 0x80
ACK_DESCRIPTOR = 0xF1

ERROR_CODES = {0x00: "ACK", 0x01: "unknown command", 0x02: "invalid checksum", 0x03: "invalid parameter",
               0x04: "command failed", 0x05: "command timeout"}   # MIP SDK mip_result.h
FUNCTIONS = {1: "apply new settings", 2: "read current settings", 3: "save current settings as startup",
             4: "load startup settings", 5: "load factory defaults"}   # MIP function selector

_CODES = {  # type code → (struct format, numpy big-endian dtype)
    "U1": ("B", ">u1"), "U2": ("H", ">u2"), "U4": ("I", ">u4"),
    "R4": ("f", ">f4"), "R8": ("d", ">f8"), "C16": ("16s", "S16"),
}


# -- conversions raw (vendor units) ↔ SI ----------------------------------------------------
class Same:
    """SI value = raw value (arrays become read-only float64)."""

    def to_si(self, raw):
        return read_only(np.asarray(raw, dtype=np.float64)) if isinstance(raw, np.ndarray) else raw

    def to_si_array(self, column: np.ndarray) -> np.ndarray:
        return column.astype(np.float64) if column.dtype.kind == "f" else column

    def from_si(self, value):
        return value


class Scale:
    """SI value = raw × ``factor`` (e.g. g → m/s²)."""

    def __init__(self, factor: float):
        self.factor = factor

    def to_si(self, raw):
        if isinstance(raw, np.ndarray):
            return read_only(raw.astype(np.float64) * self.factor)
        return float(raw) * self.factor

    def to_si_array(self, column: np.ndarray) -> np.ndarray:
        return column.astype(np.float64) * self.factor

    def from_si(self, value):
        return np.asarray(value, dtype=np.float64) / self.factor


class Div:
    """SI value = raw / ``divisor`` (ticks → s); derived only, never encoded."""

    def __init__(self, divisor: float):
        self.divisor = float(divisor)

    def to_si(self, raw):
        return float(raw) / self.divisor

    def to_si_array(self, column: np.ndarray) -> np.ndarray:
        return column.astype(np.float64) / self.divisor


class Version:
    """Firmware number n ↔ ``"major.minor.patch"`` = n // 1000, n // 100 % 10, n % 100 (MIP SDK examples)."""

    def to_si(self, raw: int) -> str:
        return f"{raw // 1000}.{raw // 100 % 10}.{raw % 100:02d}"

    def from_si(self, value) -> int:
        if isinstance(value, int):
            return value
        try:
            major, minor, patch = (int(p) for p in str(value).split("."))
        except ValueError:
            raise ValueError(f"firmware_version must look like '2.0.06', got {value!r}") from None
        if not (0 <= minor <= 9 and 0 <= patch <= 99):
            raise ValueError(f"firmware_version {value!r}: minor must be 0–9 and patch 0–99")
        return major * 1000 + minor * 100 + patch


class Text:
    """16 ASCII bytes (left-padded with spaces by the device, as its single-byte strings,
    gx3.md §1.3) ↔ the stripped string."""

    def to_si(self, raw: bytes) -> str:
        return raw.decode("ascii", errors="replace").strip(" \x00")

    def from_si(self, value) -> bytes:
        if isinstance(value, bytes):
            data = value
        else:
            try:
                data = str(value).encode("ascii")
            except UnicodeEncodeError:
                raise ValueError(f"device info strings are ASCII, got {value!r}") from None
        if len(data) > 16:
            raise ValueError(f"device info strings hold 16 characters, got {len(data)}: {value!r}")
        return data.rjust(16)


SAME = Same()


def read_only(a: np.ndarray) -> np.ndarray:
    """``a``, made read-only (decoded values are immutable like their Message)."""
    a.flags.writeable = False
    return a


# -- members and fields ---------------------------------------------------------------------
@dataclass(frozen=True)
class Member:
    """One value (scalar or array) of a field, in wire order.

    raw : key in ``Message.raw``. code : type code. shape : () scalar, (3,) vector, (3, 3)
    matrix sent row-major. si : (SI field name, conversion) pairs; empty = not an SI field.
    when : (raw member, value) — present on the wire only when that earlier member has that
    value (else its SI value is None). unit : unit of the SI value(s), for documentation.
    """

    raw: str
    code: str
    shape: tuple[int, ...] = ()
    si: tuple = ()
    when: tuple[str, int] | None = None
    unit: str = ""

    @cached_property
    def count(self) -> int:
        return int(np.prod(self.shape)) if self.shape else 1

    @cached_property
    def struct_format(self) -> str:
        return (str(self.count) if self.count > 1 else "") + _CODES[self.code][0]

    @cached_property
    def size(self) -> int:
        return struct.calcsize(">" + self.struct_format)

    @cached_property
    def numpy_dtype(self) -> np.dtype:
        """Wire dtype (big-endian)."""
        return np.dtype(_CODES[self.code][1])

    @cached_property
    def native_dtype(self) -> np.dtype:
        """Same type in native byte order (raw arrays and columns)."""
        return self.numpy_dtype.newbyteorder("=")

    def absent(self):
        return None


@dataclass(frozen=True)
class Repeat:
    """A count (``count_code``) followed by that many items of ``item_codes`` (pyubx2's repeated
    group). SI and raw value: a tuple of item tuples. ``when`` as for :class:`Member`."""

    raw: str
    count_code: str
    item_codes: tuple[str, ...]
    si: str
    when: tuple[str, int] | None = None
    unit: str = ""

    @cached_property
    def count_struct(self) -> struct.Struct:
        return struct.Struct(">" + _CODES[self.count_code][0])

    @cached_property
    def item_struct(self) -> struct.Struct:
        return struct.Struct(">" + "".join(_CODES[c][0] for c in self.item_codes))

    def absent(self):
        return ()


@dataclass(frozen=True)
class FieldSpec:
    """One MIP field: where it lives, what it is called, and its members in wire order.

    message : the Message type a packet led by this field gets (commands and reply data);
    ``imu`` for the 0x80 data set, ``ack`` for the ACK/NACK field.
    """

    descriptor_set: int
    descriptor: int
    name: str
    message: str
    members: tuple = ()
    doc: str = ""

    @cached_property
    def fixed(self) -> bool:
        return all(isinstance(m, Member) and m.when is None for m in self.members)

    @cached_property
    def data_size(self) -> int | None:
        """Bytes of field data (header excluded) when fixed, else None."""
        return sum(m.size for m in self.members) if self.fixed else None

    @cached_property
    def fixed_struct(self) -> struct.Struct | None:
        """All members of a fixed field in one struct, else None."""
        return struct.Struct(">" + "".join(m.struct_format for m in self.members)) if self.fixed else None

    @cached_property
    def si_names(self) -> tuple[str, ...]:
        names: list[str] = []
        for m in self.members:
            names.extend([m.si] if isinstance(m, Repeat) else [name for name, _ in m.si])
        return tuple(names)


def _vec(raw: str, si_name: str, conv=SAME, unit: str = "", n: int = 3) -> tuple:
    return (Member(raw, "R4", (n,), ((si_name, conv),), unit=unit),)


def _scalar(raw: str, code: str = "U1", conv=SAME, si_name: str | None = None, when=None, unit="") -> Member:
    return Member(raw, code, (), ((si_name or raw, conv),), when=when, unit=unit)


_G = Scale(G_MPS2)
_FUNCTION = _scalar("function")

_SPECS = (
    # IMU / AHRS data set 0x80
    FieldSpec(IMU_SET, 0x04, "scaled_accel", "imu", _vec("accel_g", "accel_mps2", _G, "m/s²"),
              "specific force, μ; sent in g"),
    FieldSpec(IMU_SET, 0x05, "scaled_gyro", "imu", _vec("gyro_radps", "gyro_radps", unit="rad/s"),
              "angular rate, μ"),
    FieldSpec(IMU_SET, 0x06, "scaled_mag", "imu", _vec("mag_gauss", "mag_gauss", unit="gauss"),
              "magnetic field, μ"),
    FieldSpec(IMU_SET, 0x07, "delta_theta", "imu", _vec("delta_theta_rad", "delta_theta_rad", unit="rad"),
              "integrated angular rate over the output interval, μ"),
    FieldSpec(IMU_SET, 0x08, "delta_velocity", "imu",
              _vec("delta_velocity_gs", "delta_velocity_mps", _G, "m/s"),
              "integrated specific force over the output interval, μ; sent in g·s"),
    FieldSpec(IMU_SET, 0x09, "orientation_matrix", "imu",
              (Member("orientation_matrix", "R4", (3, 3), (("orientation_matrix", SAME),)),),
              "row-major M with v_μ = M v_w (M = R_wμ)"),
    FieldSpec(IMU_SET, 0x0A, "quaternion", "imu", _vec("q", "q", n=4),
              "scalar-first q_μw: v_w = R(q) v_μ"),
    FieldSpec(IMU_SET, 0x0C, "euler_angles", "imu",
              tuple(_scalar(n, "R4", unit="rad") for n in ("roll_rad", "pitch_rad", "yaw_rad")),
              "R_μw = Rz(yaw) Ry(pitch) Rx(roll), μ relative to NED"),
    FieldSpec(IMU_SET, 0x0E, "internal_timestamp", "imu",
              (Member("ticks", "U4", (), (("ticks", SAME), ("device_time_s", Div(TICKS_PER_S)))),),
              "u32 device timer, 62 500 ticks/s (16 µs), wraps every 19.09 h"),
    FieldSpec(IMU_SET, 0x12, "gps_timestamp", "imu",
              (_scalar("gps_tow_s", "R8", unit="s"), _scalar("gps_week", "U2"),
               _scalar("gps_time_flags", "U2")),
              "GPS time of week, week number, validity flags"),
    # base command set 0x01
    FieldSpec(BASE_SET, 0x01, "ping", "ping"),
    FieldSpec(BASE_SET, 0x02, "set_to_idle", "idle", doc="stop streaming until resume"),
    FieldSpec(BASE_SET, 0x03, "get_device_info", "get_device_info"),
    FieldSpec(BASE_SET, 0x06, "resume", "resume", doc="back to the mode before idle"),
    FieldSpec(BASE_SET, 0x7E, "soft_reset", "device_reset"),
    FieldSpec(BASE_SET, 0x81, "device_info", "device_info",
              (Member("firmware_number", "U2", (), (("firmware_version", Version()),)),)
              + tuple(Member(n, "C16", (), ((n, Text()),)) for n in
                      ("model_name", "model_number", "serial_number", "lot_number", "device_options")),
              "firmware version and 5 × 16-character identity strings"),
    # 3DM command set 0x0C
    FieldSpec(DM3_SET, 0x06, "get_imu_base_rate", "get_imu_base_rate"),
    FieldSpec(DM3_SET, 0x83, "imu_base_rate", "imu_base_rate",
              (_scalar("imu_base_rate_hz", "U2", unit="Hz"),), "rate that IMU decimations divide (Hz)"),
    FieldSpec(DM3_SET, 0x08, "imu_message_format", "imu_message_format",
              (_FUNCTION, Repeat("descriptors", "U1", ("U1", "U2"), "descriptors", when=("function", 1))),
              "function selector; on apply, (field descriptor, rate decimation) pairs"),
    FieldSpec(DM3_SET, 0x80, "imu_message_format_reply", "imu_message_format_reply",
              (Repeat("descriptors", "U1", ("U1", "U2"), "descriptors"),),
              "current (field descriptor, rate decimation) pairs"),
    FieldSpec(DM3_SET, 0x11, "stream_enable", "stream_enable",
              (_FUNCTION, _scalar("device"), _scalar("enable", when=("function", 1))),
              "function selector, device (1 = IMU), enable (0/1, on apply only)"),
    FieldSpec(DM3_SET, 0x85, "stream_enable_reply", "stream_enable_reply",
              (_scalar("device"), _scalar("enable"))),
)

FIELDS: dict[tuple[int, int], FieldSpec] = {(s.descriptor_set, s.descriptor): s for s in _SPECS}

_ACK_MEMBERS = (_scalar("command"), _scalar("error_code"))


_ACKS = {s: FieldSpec(s, ACK_DESCRIPTOR, "ack_nack", "ack", _ACK_MEMBERS,
                     "echoed command descriptor, error code (0 = ACK)") for s in range(0x01, 0x80)}


def field_spec(descriptor_set: int, descriptor: int) -> FieldSpec | None:
    """The table entry of a field, or None when it is not in the table.

    The ACK/NACK field 0xF1 exists in every command set (0x01–0x7F).
    """
    if descriptor == ACK_DESCRIPTOR:
        return _ACKS.get(descriptor_set)
    return FIELDS.get((descriptor_set, descriptor))


# Message type → (descriptor set, field descriptors in packet order). ``imu`` takes any 0x80
# field in the order of its message's fields; ``ack`` and ``unknown`` take their set from the
# ``descriptor_set`` field.
MESSAGES: dict[str, tuple[int | None, tuple[int, ...]]] = {
    "imu": (IMU_SET, ()),
    "ack": (None, (ACK_DESCRIPTOR,)),
    "unknown": (None, ()),
}
for _spec in _SPECS:
    if _spec.descriptor_set == IMU_SET:
        continue
    if _spec.descriptor < 0x80:
        MESSAGES[_spec.message] = (_spec.descriptor_set, (_spec.descriptor,))
    else:
        MESSAGES[_spec.message] = (_spec.descriptor_set, (ACK_DESCRIPTOR, _spec.descriptor))
del _spec
