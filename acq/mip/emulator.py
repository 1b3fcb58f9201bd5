"""A 3DM-GX3 in MIP mode (GX3-25 firmware 2.x, GX3-35/45), emulated at the byte level.

:class:`MipEmulator` takes the bytes a host writes (:meth:`~MipEmulator.receive`) and gives
the bytes the device has sent by a time (:meth:`~MipEmulator.poll`), so it runs behind
:class:`acq.link.pty_device.PtyDevice` or directly in tests. It answers, with ACK/NACK fields as
MIP devices do (gx3.md §2.1): ping, set to idle, resume, get device info, soft reset (base set
0x01); get IMU base rate, IMU message format (apply, read, save, load, defaults) and data
stream enable (3DM set 0x0C). Unknown commands get NACK 0x01; bad parameters NACK 0x03;
packets with a bad checksum are ignored (they never reach the command parser).

Streaming (assumptions, documented because the public sources do not settle them):

* The device samples at its base rate (``base_rate_hz``, default 1000 Hz: the single-byte
  rate rule 1000 / decimation, gx3.md §1.5, and the 1000/500/100 Hz options of §2.2). Each
  sample supplied is one base-rate sample; the format lists (field descriptor, decimation)
  pairs and a field goes into sample i's packet when i % decimation == 0 (i counted from
  power-up or reset). Fields due together share one 0x80 packet, in format order.
* Sample i is sent at ``samples.t_s[i]`` on the emulator clock (the ``now_s`` of
  receive/poll), its internal timestamp 0x0E is ``samples.ticks[i]`` (the device's own
  clock, so drift and wrap pass through), restarted at 0 by a reset. Replies leave at the
  time of the command. The UART's capacity is not modelled.
* Delta theta / delta velocity are the rectangular integrals of rate / specific force over
  the decimation interval (the base samples i − d + 1 … i, each 1 / base_rate long).
* Orientation (0x09, 0x0A, 0x0C) comes from ``samples.q_mu_to_w`` and magnetometer (0x06)
  from ``samples.mag_gauss``; without them those descriptors are NACKed (0x03), as is the
  GPS timestamp 0x12 (a GX3-25 has no GPS). With ``samples=None`` the device is level,
  still and facing north (μ = NED): specific force (0, 0, −g), zero rate, identity attitude.
* At power-up the device streams ``imu_format`` if ``stream_enabled``; "load factory
  defaults" restores the constructor values, "save" keeps the current ones for resets.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
from scipy.spatial.transform import Rotation

from acq.errors import DeviceError, ProtocolError
from acq.mip.batch import encode_imu
from acq.mip.codec import decode_field, encode_field, packet, split_fields
from acq.mip.framer import MipFramer
from acq.mip.table import ACK_DESCRIPTOR, BASE_SET, DM3_SET, FIELDS, G_MPS2, IMU_SET, TICKS_PER_S, field_spec
from acq.samples import ImuSamples

__all__ = ["DEFAULT_FORMAT", "MipEmulator"]

DEFAULT_FORMAT = ((0x04, 10), (0x05, 10), (0x0E, 10))   # accel, gyro, timestamp at 100 Hz
NACK_UNKNOWN, NACK_PARAM = 0x01, 0x03
IMU_DEVICE = 0x01
_ALWAYS = {0x04, 0x05, 0x07, 0x08, 0x0E}
_ATTITUDE = {0x09, 0x0A, 0x0C}


class MipEmulator:
    """A GX3 talking MIP. ``samples`` : base-rate IMU samples to stream (None: a still device).

    Parameters: model_name, firmware ("major.minor.patch"), model_number, serial_number,
    lot_number, device_options (device info strings, ≤ 16 ASCII characters), base_rate_hz,
    imu_format ((descriptor, decimation), …) and stream_enabled at power-up, baud (for
    :class:`acq.link.pty_device.PtyDevice`). ``commands`` counts the commands received by type.
    """

    def __init__(self, samples: ImuSamples | None = None, *, model_name: str = "3DM-GX3-25",
                 firmware: str = "2.0.06", model_number: str = "6223", serial_number: str = "6223.00001",
                 lot_number: str = "", device_options: str = "", base_rate_hz: int = 1000,
                 imu_format=DEFAULT_FORMAT, stream_enabled: bool = True, baud: int = 115200):
        if not 1 <= int(base_rate_hz) <= 0xFFFF:
            raise DeviceError(f"MipEmulator: base_rate_hz must be 1–65535, got {base_rate_hz}")
        self.base_rate_hz = int(base_rate_hz)
        self.baud = baud
        self._source = _Still(self.base_rate_hz) if samples is None else _Recorded(samples, self.base_rate_hz)
        self._info = {"firmware_version": firmware, "model_name": model_name, "model_number": model_number,
                      "serial_number": serial_number, "lot_number": lot_number,
                      "device_options": device_options}
        try:   # fail now on a bad string or version
            encode_field(FIELDS[(BASE_SET, 0x81)], self._info)
        except ProtocolError as exc:
            raise DeviceError(f"MipEmulator: {exc}") from None
        self._factory = {"format": self._checked_format(imu_format), "enabled": bool(stream_enabled)}
        self._startup = dict(self._factory)
        self.commands: Counter = Counter()
        self._reset_requested = False
        self._last_now = 0.0
        self._power_up(None)

    # -- byte interface -------------------------------------------------------------------
    def receive(self, data: bytes, now_s: float) -> None:
        """Bytes the host wrote at ``now_s``; commands in them are answered at ``now_s``."""
        self._advance(now_s)
        for frame in self._framer.feed(data):
            self._answer(frame.raw, now_s)

    def poll(self, now_s: float) -> bytes:
        """Everything the device has sent by ``now_s`` and not yet returned."""
        self._advance(now_s)
        out, self._out = bytes(self._out), bytearray()
        return out

    def reset(self, now_s: float | None = None) -> None:
        """Power cycle at ``now_s`` (default: the latest time seen): startup settings back,
        output dropped, internal timestamp restarts at 0."""
        now = self._last_now if now_s is None else float(now_s)
        self._advance(now)
        self._power_up(now)

    # -- state ----------------------------------------------------------------------------
    @property
    def imu_format(self) -> tuple[tuple[int, int], ...]:
        """Current (field descriptor, decimation) pairs."""
        return self._now["format"]

    @property
    def streaming(self) -> bool:
        return self._now["enabled"] and not self._idle and bool(self._now["format"])

    def _power_up(self, now: float | None) -> None:
        """Start with the startup settings at ``now``; None: first start, from sample 0 with the
        samples' own ticks. Otherwise samples due by ``now`` are skipped and ticks restart at 0."""
        self._now = dict(self._startup)   # current settings: "format", "enabled"
        self._idle = False
        self._reset_requested = False
        self._framer = MipFramer()
        self._out = bytearray()
        self._next = 0 if now is None else self._source.due(now)
        self._index0 = self._next
        self._tick_offset = 0 if now is None else self._source.ticks_at(now)

    def _checked_format(self, fmt) -> tuple[tuple[int, int], ...]:
        fmt = tuple((int(d), int(k)) for d, k in fmt)
        bad = self._format_error(fmt)
        if bad:
            raise DeviceError(f"MipEmulator: imu_format {fmt}: {bad}")
        return fmt

    def _format_error(self, fmt) -> str:
        """Why the device would refuse this IMU format ('' if it accepts it)."""
        supported = self._source.supported()
        size = 0
        for desc, decimation in fmt:
            if desc not in supported:
                return f"descriptor 0x{desc:02X} not available (available: {sorted(supported)})"
            if not 1 <= decimation <= 0xFFFF:
                return f"decimation {decimation} of 0x{desc:02X} is not 1–65535"
            size += FIELDS[(IMU_SET, desc)].data_size + 2
        if len({d for d, _ in fmt}) != len(fmt):
            return "a descriptor appears twice"
        if size > 255:
            return f"packet payload of {size} bytes exceeds 255"
        return ""

    # -- streaming ------------------------------------------------------------------------
    def _advance(self, now: float) -> None:
        """Queue the packets of every sample due by ``now``."""
        self._last_now = max(self._last_now, float(now))
        end = self._source.due(now)
        if end <= self._next:
            return
        start, self._next = self._next, end
        if self.streaming:
            self._out += self._stream(np.arange(start, end))

    def _stream(self, index: np.ndarray) -> bytes:
        """Packets of samples ``index``, in order."""
        fmt = self._now["format"]
        due = np.stack([(index - self._index0) % k == 0 for _, k in fmt], axis=1)
        patterns, which = np.unique(due, axis=0, return_inverse=True)
        which = which.reshape(-1)
        groups = []
        for g, pattern in enumerate(patterns):
            if not pattern.any():
                continue
            rows = np.flatnonzero(which == g)
            chosen = [fmt[k] for k in np.flatnonzero(pattern)]
            packets = encode_imu([d for d, _ in chosen], self._columns(index[rows], chosen))
            groups.append((rows, packets))
        if not groups:
            return b""
        length = np.zeros(len(index), np.int64)
        for rows, packets in groups:
            length[rows] = packets.shape[1]
        offset = np.concatenate(([0], np.cumsum(length)[:-1]))
        out = np.zeros(int(length.sum()), np.uint8)
        for rows, packets in groups:
            out[offset[rows][:, None] + np.arange(packets.shape[1])] = packets
        return out.tobytes()

    def _columns(self, index: np.ndarray, chosen) -> dict:
        src = self._source
        cols: dict = {}
        for desc, decimation in chosen:
            if desc == 0x04:
                cols["accel_mps2"] = src.column("accel", index)
            elif desc == 0x05:
                cols["gyro_radps"] = src.column("gyro", index)
            elif desc == 0x06:
                cols["mag_gauss"] = src.column("mag", index)
            elif desc == 0x07:
                cols["delta_theta_rad"] = src.integral("gyro", index, decimation, self._index0)
            elif desc == 0x08:
                cols["delta_velocity_mps"] = src.integral("accel", index, decimation, self._index0)
            elif desc == 0x09:
                cols["orientation_matrix"] = src.attitude(index).inv().as_matrix()
            elif desc == 0x0A:
                cols["q"] = src.attitude(index).as_quat(scalar_first=True)
            elif desc == 0x0C:
                yaw, pitch, roll = src.attitude(index).as_euler("ZYX").T
                cols.update(roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw)
            elif desc == 0x0E:
                cols["ticks"] = (src.ticks(index) - self._tick_offset) % (1 << 32)
        return cols

    # -- commands -------------------------------------------------------------------------
    def _answer(self, raw: bytes, now: float) -> None:
        descriptor_set = raw[2]
        if descriptor_set >= 0x80:   # data sent to the device: nothing to answer
            return
        reply = b""
        for desc, a, b in split_fields(raw, 4, len(raw) - 2):
            code, extra = self._command(descriptor_set, desc, raw[a:b])
            ack = field_spec(descriptor_set, ACK_DESCRIPTOR)
            reply += encode_field(ack, {"command": desc, "error_code": code}) + extra
        if reply:
            self._out += packet(descriptor_set, reply)
        if self._reset_requested:   # after the ACK (and everything before it) has left
            sent = self._out
            self._power_up(now)
            self._out = sent

    def _command(self, descriptor_set: int, desc: int, data: bytes) -> tuple[int, bytes]:
        """(error code, reply data fields) of one command field."""
        spec = field_spec(descriptor_set, desc)
        if spec is None or desc >= 0x80:
            self.commands["unknown"] += 1
            return NACK_UNKNOWN, b""
        decoded = decode_field(spec, data)
        self.commands[spec.message] += 1
        if decoded is None:
            return NACK_PARAM, b""
        args = decoded[1]
        name = spec.message
        if name == "ping":
            return 0, b""
        if name == "idle":
            self._idle = True
            return 0, b""
        if name == "resume":
            self._idle = False
            return 0, b""
        if name == "get_device_info":
            return 0, encode_field(FIELDS[(BASE_SET, 0x81)], self._info)
        if name == "device_reset":
            self._reset_requested = True
            return 0, b""
        if name == "get_imu_base_rate":
            return 0, encode_field(FIELDS[(DM3_SET, 0x83)], {"imu_base_rate_hz": self.base_rate_hz})
        if name == "imu_message_format":
            return self._message_format(args)
        if name == "stream_enable":
            return self._stream_enable(args)
        return NACK_UNKNOWN, b""

    def _message_format(self, args: dict) -> tuple[int, bytes]:
        function = args["function"]
        if function == 1:
            fmt = tuple(args["descriptors"])
            if self._format_error(fmt):
                return NACK_PARAM, b""
            self._now["format"] = fmt
            return 0, b""
        if function == 2:
            return 0, encode_field(FIELDS[(DM3_SET, 0x80)], {"descriptors": self._now["format"]})
        return self._settings(function, "format")

    def _stream_enable(self, args: dict) -> tuple[int, bytes]:
        if args["device"] != IMU_DEVICE:
            return NACK_PARAM, b""
        function = args["function"]
        if function == 1:
            if args["enable"] not in (0, 1):
                return NACK_PARAM, b""
            self._now["enabled"] = bool(args["enable"])
            return 0, b""
        if function == 2:
            return 0, encode_field(FIELDS[(DM3_SET, 0x85)],
                                   {"device": IMU_DEVICE, "enable": int(self._now["enabled"])})
        return self._settings(function, "enabled")

    def _settings(self, function: int, key: str) -> tuple[int, bytes]:
        """Functions 3 (save as startup), 4 (load startup), 5 (load factory default) of a setting."""
        if function == 3:
            self._startup[key] = self._now[key]
        elif function == 4:
            self._now[key] = self._startup[key]
        elif function == 5:
            self._now[key] = self._factory[key]
        else:
            return NACK_PARAM, b""
        return 0, b""


class _Recorded:
    """Samples from the truth simulator (one per base-rate period)."""

    def __init__(self, s: ImuSamples, base_rate_hz: int):
        n = len(s.t_s)
        t = np.asarray(s.t_s, dtype=np.float64)
        for name, value, shape in (("ticks", s.ticks, (n,)), ("gyro_radps", s.gyro_radps, (n, 3)),
                                   ("accel_mps2", s.accel_mps2, (n, 3)), ("mag_gauss", s.mag_gauss, (n, 3)),
                                   ("q_mu_to_w", s.q_mu_to_w, (n, 4))):
            if value is not None and np.shape(value) != shape:
                raise DeviceError(f"MipEmulator: samples.{name} has shape {np.shape(value)}, "
                                  f"expected {shape}")
        if n and np.any(np.diff(t) <= 0):
            raise DeviceError("MipEmulator: samples.t_s must increase strictly")
        if n > 1:
            period = float(np.median(np.diff(t)))
            if abs(period * base_rate_hz - 1.0) > 0.05:
                raise DeviceError(f"MipEmulator: samples come every {period:.6g} s but the base rate is "
                                  f"{base_rate_hz} Hz; pass base_rate_hz={round(1 / period)} or resample")
        self.t = t
        ticks = np.asarray(s.ticks).astype(np.int64)
        steps = np.diff(ticks) % (1 << 32)
        self.ticks_unwrapped = np.concatenate((ticks[:1], ticks[:1] + np.cumsum(steps)))
        self.data = {"gyro": np.asarray(s.gyro_radps, float), "accel": np.asarray(s.accel_mps2, float)}
        if s.mag_gauss is not None:
            self.data["mag"] = np.asarray(s.mag_gauss, float)
        self.q = None if s.q_mu_to_w is None else np.asarray(s.q_mu_to_w, float)
        self.dt = 1.0 / base_rate_hz
        self.cumulative = {k: np.cumsum(self.data[k] * self.dt, axis=0) for k in ("gyro", "accel")}

    def due(self, now: float) -> int:
        return int(np.searchsorted(self.t, now, side="right"))

    def supported(self) -> set[int]:
        attitude = _ATTITUDE if self.q is not None else set()
        return _ALWAYS | attitude | ({0x06} if "mag" in self.data else set())

    def ticks(self, index: np.ndarray) -> np.ndarray:
        return self.ticks_unwrapped[index]

    def ticks_at(self, now: float) -> int:
        if self.t.size == 0:
            return 0
        return int(round(np.interp(now, self.t, self.ticks_unwrapped)))

    def column(self, name: str, index: np.ndarray) -> np.ndarray:
        return self.data[name][index]

    def integral(self, name: str, index: np.ndarray, decimation: int, index0: int) -> np.ndarray:
        c = self.cumulative[name]
        first = np.maximum(index - decimation, index0 - 1)
        before = np.where((first >= 0)[:, None], c[np.maximum(first, 0)], 0.0)
        return c[index] - before

    def attitude(self, index: np.ndarray) -> Rotation:
        return Rotation.from_quat(self.q[index], scalar_first=True)


class _Still:
    """A level, still device facing north (μ = NED), sampled at the base rate from t = 0."""

    def __init__(self, base_rate_hz: int):
        self.rate = base_rate_hz
        self.accel = np.array([0.0, 0.0, -G_MPS2])

    def due(self, now: float) -> int:
        return 0 if now < 0 else int(np.floor(now * self.rate + 1e-9)) + 1

    def supported(self) -> set[int]:
        return _ALWAYS | _ATTITUDE

    def ticks(self, index: np.ndarray) -> np.ndarray:
        return index.astype(np.int64) * TICKS_PER_S // self.rate

    def ticks_at(self, now: float) -> int:
        return int(round(now * TICKS_PER_S))

    def column(self, name: str, index: np.ndarray) -> np.ndarray:
        return np.tile(self.accel if name == "accel" else np.zeros(3), (len(index), 1))

    def integral(self, name: str, index: np.ndarray, decimation: int, index0: int) -> np.ndarray:
        periods = np.minimum(decimation, index - index0 + 1)
        return self.column(name, index) * (periods / self.rate)[:, None]

    def attitude(self, index: np.ndarray) -> Rotation:
        return Rotation.identity(len(index))
