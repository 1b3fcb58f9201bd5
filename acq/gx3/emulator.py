"""Byte-level emulator of a 3DM-GX3-25 / -15 in single-byte mode (firmware 1.x).

The emulator has the byte interface every polecal emulator has (:mod:`acq.link.pty_device`):
``receive(data, now_s)`` takes the bytes the host wrote, ``poll(now_s)`` returns the bytes
the device has sent by ``now_s``; ``baud`` is the device's current UART rate and
``reset()`` a device reset. It is deterministic: the same calls give the same bytes.

It answers the commands of :mod:`acq.gx3.table` as the device does (gx3.md §1.3): stop
(``FA 75 B4``, no reply), set-continuous (8-byte echo, then the stream), modes and presets
(0xD4/0xD5/0xD6, 4-byte replies, 0 reads), timer (0xD7: read or restart at a value), comm
settings (0xD9: the echo goes out at the old baud, then the rate changes), sampling settings
(0xDB: read, change, change and save; decimation sets the rate 1000/decimation Hz and flag
0x0010 switches floats to little-endian), gyro-bias capture (0xCD, reply after the
capture time), firmware (0xE9), identifier strings (0xEA) and soft reset (0xFE: timer back
to 0, saved settings, power-up mode; input still unread is lost). One-byte data commands are
polled replies; during a gyro-bias capture the device stops streaming and ignores input.
Unknown bytes and commands with wrong confirm bytes are ignored, as is a partial command
that is not completed within :data:`COMMAND_TIMEOUT_S`.

Samples come from the truth simulator (:class:`acq.samples.ImuSamples`): in continuous mode
the data reply of each sample is queued at the sample's time ``t_s`` carrying the sample's
``ticks`` (plus any offset the host set with 0xD7 or a reset caused); samples closer together
than the configured output period are skipped (the device decimates). Without samples the
emulator is a static, level device (instrument axes along NED) with an ideal clock.

The serial line is modelled: bytes leave one after another at ``10 / baud`` s each, so a
stream that needs more than the link budget (gx3.md §1.6) falls behind; a data reply that
cannot start within one output period of its sample time is dropped (``dropped_samples``),
as a device with a busy UART skips samples.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from acq.errors import ProtocolError
from acq.gx3.batch import encode_frames
from acq.gx3.codec import decode_command, encode
from acq.gx3.table import (
    COMMANDS,
    DATA_HEADERS,
    DEFAULT_SAMPLING,
    FLAG_LITTLE_ENDIAN,
    MODES,
    REPLIES,
    TICKS_PER_S,
    G,
)
from acq.samples import ImuSamples

__all__ = ["Gx3Emulator", "SUPPORTED_BAUDS"]

SUPPORTED_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
COMMAND_TIMEOUT_S = 0.1
"""A command whose remaining bytes do not arrive within this time is dropped byte by byte."""
STATIC_MAG_GAUSS = (0.2, 0.0, 0.45)
"""Magnetic field of the static device and of samples without ``mag_gauss`` (gauss, NED ≈ μ)."""
_WRAP = 1 << 32
_MODE_ACTIVE, _MODE_CONTINUOUS = 1, 2


@dataclass
class _Settings:
    """What a reset restores (the device's non-volatile settings)."""

    sampling: dict
    mode_preset: int
    continuous_preset: int
    baud: int


class Gx3Emulator:
    """A 3DM-GX3 in single-byte mode, at byte level.

    Parameters
    ----------
    samples : sensor samples to stream (μ frame, SI), or None for a static device. The
        orientation replies (matrix, Euler angles, quaternion) come from ``q_mu_to_w`` and
        are the identity when it is None; a missing ``mag_gauss`` is :data:`STATIC_MAG_GAUSS`.
    model : model name answered to 0xEA selector 2 (e.g. "3DM-GX3-25", "3DM-GX3-15").
    serial, model_number, options : the other 0xEA strings (≤ 16 ASCII characters).
    firmware : firmware number answered to 0xE9 (1127 = "1.1.27").
    streaming : the device streams at power-up (mode preset continuous), as the unit of
        gx3.md §5.1 did; otherwise it starts in active mode, silent until asked.
    data_command : the continuous preset (data reply streamed).
    decimation : output rate 1000/decimation Hz.
    baud : UART rate at power-up.
    line_rate : model the serial line's byte time (otherwise bytes leave instantly).
    boot_s : after a reset the device is deaf and silent for this long (s).
    """

    def __init__(self, samples: ImuSamples | None = None, *, model: str = "3DM-GX3-25",
                 serial: str = "6223.01234", model_number: str = "6223", options: str = "5g 300d/s",
                 firmware: int = 1127, streaming: bool = False, data_command: int = 0xCC,
                 decimation: int = 10, baud: int = 115200, line_rate: bool = True, boot_s: float = 0.0):
        if data_command not in DATA_HEADERS:
            raise ProtocolError(f"GX3 emulator: data_command 0x{data_command:02X} is not a data reply")
        if baud not in SUPPORTED_BAUDS:
            raise ProtocolError(f"GX3 emulator: baud {baud} not in {SUPPORTED_BAUDS}")
        if not 1 <= decimation <= 0xFFFF:
            raise ProtocolError(f"GX3 emulator: decimation must be 1–65535, got {decimation}")
        self._ids = {0: model_number, 1: serial, 2: model, 3: options}
        for sel, text in self._ids.items():
            encode("device_id", selector=sel, text=text)  # validates length and ASCII now
        self.firmware = firmware
        self.line_rate = line_rate
        self.boot_s = boot_s
        self._source = _SampleSource(samples) if samples is not None else _StaticSource()
        self._saved = _Settings({**DEFAULT_SAMPLING, "decimation": decimation},
                                _MODE_CONTINUOUS if streaming else _MODE_ACTIVE, data_command, baud)
        self.dropped_samples = 0
        self.resets = 0
        self._now = 0.0
        self._power_up(0.0, tick_offset=0)

    # -- byte interface -----------------------------------------------------------------------
    def receive(self, data: bytes, now_s: float) -> None:
        """Bytes the host wrote, arriving at ``now_s``."""
        self._advance(now_s)
        if now_s < self._deaf_until:
            return
        if data and not self._inbox:
            self._inbox_since = now_s
        self._inbox += data
        self._parse(now_s)

    def poll(self, now_s: float) -> bytes:
        """Bytes the device has finished sending by ``now_s``."""
        self._advance(now_s)
        if self._inbox and now_s - self._inbox_since > COMMAND_TIMEOUT_S:
            self._parse(now_s, timeout=True)
        out = bytearray()
        byte_s = 10.0 / self.baud if self.line_rate else 0.0
        while self._tx:
            start, data, sent, new_baud = self._tx[0]
            done = len(data) if byte_s == 0.0 else min(len(data), int((now_s - start) / byte_s + 1e-9))
            if done <= sent:
                break
            out += data[sent:done]
            if done < len(data):
                self._tx[0][2] = done
                break
            self._tx.popleft()
            if new_baud is not None:  # the echo went out at the old rate; switch now
                self.baud = new_baud
                byte_s = 10.0 / self.baud if self.line_rate else 0.0
        return bytes(out)

    def reset(self, now_s: float | None = None) -> None:
        """Device reset (power cycle or 0xFE): timer back to 0, saved settings, power-up mode."""
        now = self._now if now_s is None else now_s
        self._advance(now)
        self.resets += 1
        self._power_up(now, tick_offset=-self._source.ticks_at(now))

    # -- state --------------------------------------------------------------------------------
    @property
    def streaming(self) -> bool:
        return self._stream_cmd is not None

    @property
    def sampling(self) -> dict:
        """Current sampling settings (decimation, flags, filter windows …)."""
        return dict(self._sampling)

    def timer(self, now_s: float) -> int:
        """The device timer (u32 ticks) at ``now_s``."""
        return (self._source.ticks_at(now_s) + self._tick_offset) % _WRAP

    # -- internals ------------------------------------------------------------------------------
    def _power_up(self, now: float, tick_offset: int) -> None:
        saved = self._saved
        self._sampling = dict(saved.sampling)
        self.baud = saved.baud
        self.mode = saved.mode_preset
        self._tick_offset = tick_offset
        self._inbox = bytearray()
        self._inbox_since = now
        self._tx: deque[list] = deque()
        self._line_free = now
        self._deaf_until = now + self.boot_s
        self._stream_cmd = None
        if self.mode == _MODE_CONTINUOUS:
            self._start_stream(saved.continuous_preset, self._deaf_until)

    @property
    def _period_s(self) -> float:
        return self._sampling["decimation"] / 1000.0

    @property
    def _little_endian(self) -> bool:
        return bool(self._sampling["flags"] & FLAG_LITTLE_ENDIAN)

    def _start_stream(self, data_command: int, now: float) -> None:
        self._stream_cmd = data_command
        self._source.start(now, self._period_s)

    def _advance(self, now: float) -> None:
        """Queue the data replies of every sample that has come by ``now``."""
        if now < self._now:
            now = self._now  # time never runs backwards for the device
        self._now = now
        if self._stream_cmd is None:
            return
        times, columns = self._source.due(now, self._period_s)
        if len(times):
            self._queue_data(self._stream_cmd, times, columns)

    def _queue_data(self, header: int, times: np.ndarray, columns: dict, streamed: bool = True) -> None:
        spec = REPLIES[header]
        columns = dict(columns)
        columns["ticks"] = (columns.pop("ticks_raw") + self._tick_offset) % _WRAP
        needed = {f.si_name for f in spec.fields} & set(columns)
        data = encode_frames(header, len(times), little_endian=self._little_endian,
                             **{k: columns[k] for k in needed})
        length = spec.length
        byte_s = 10.0 / self.baud if self.line_rate else 0.0
        for i, t in enumerate(times.tolist()):
            if streamed and self._line_free > t + self._period_s:
                self.dropped_samples += 1
                continue
            self._send(data[i * length:(i + 1) * length], t, byte_s)

    def _send(self, data: bytes, t: float, byte_s: float | None = None, new_baud: int | None = None) -> None:
        if byte_s is None:
            byte_s = 10.0 / self.baud if self.line_rate else 0.0
        start = max(t, self._line_free)
        self._line_free = start + len(data) * byte_s
        self._tx.append([start, data, 0, new_baud])

    def _reply(self, name: str, now: float, **values) -> None:
        self._send(encode(name, **values), now)

    def _parse(self, now: float, timeout: bool = False) -> None:
        while self._inbox:
            box = self._inbox  # a reset replaces it
            cmd = COMMANDS.get(box[0])
            if cmd is None:
                del box[0]
                continue
            if len(box) < cmd.length:
                if timeout:
                    del box[0]
                    continue
                break
            raw = bytes(box[:cmd.length])
            try:
                msg = decode_command(raw)
            except ProtocolError:  # wrong confirm bytes: not a command start
                del box[0]
                continue
            del box[:cmd.length]
            self._execute(cmd.byte, msg, now)
        self._inbox_since = now

    def _execute(self, byte: int, msg, now: float) -> None:
        f = msg.fields
        if byte == 0xFA:
            self._stop()
        elif byte == 0xC4:
            cmd = f["data_command"]
            if cmd == 0:
                self._stop()
            elif cmd in DATA_HEADERS:
                self.mode = _MODE_CONTINUOUS
            else:
                return
            self._reply("continuous_mode", now, data_command=cmd, timer=self.timer(now))
            if cmd:
                self._start_stream(cmd, now)
        elif byte == 0xD4:
            mode = f["mode"]
            if mode not in MODES:
                return
            if mode:
                self._stop()
                self.mode = mode
                if mode == _MODE_CONTINUOUS:
                    self._start_stream(self._saved.continuous_preset, now)
            self._reply("mode", now, mode=self.mode)
        elif byte == 0xD5:
            if f["mode"] in MODES and f["mode"]:
                self._saved.mode_preset = f["mode"]
            self._reply("mode_preset", now, mode=self._saved.mode_preset)
        elif byte == 0xD6:
            if f["data_command"] in DATA_HEADERS:
                self._saved.continuous_preset = f["data_command"]
            self._reply("continuous_preset", now, data_command=self._saved.continuous_preset)
        elif byte == 0xD7:
            if f["function"] == 1:
                self._tick_offset = f["value"] - self._source.ticks_at(now)
            self._reply("timer", now, timer=self.timer(now))
        elif byte == 0xD9:
            self._comm_settings(f, now)
        elif byte == 0xDB:
            self._sampling_settings(f, now)
        elif byte == 0xCD:
            self._capture_bias(f["duration_ms"], now)
        elif byte == 0xE9:
            self._reply("firmware_version", now, version=self.firmware)
        elif byte == 0xEA:
            if f["selector"] in self._ids:
                self._reply("device_id", now, selector=f["selector"], text=self._ids[f["selector"]])
        elif byte == 0xFE:
            self.reset(now)
        elif byte in DATA_HEADERS:
            t, columns = self._source.at(now, self._period_s)
            self._queue_data(byte, np.array([now]), columns, streamed=False)

    def _stop(self) -> None:
        self._stream_cmd = None
        self.mode = _MODE_ACTIVE

    def _comm_settings(self, f, now: float) -> None:
        new_baud = None
        if f["port"] == 1 and f["baud"] in SUPPORTED_BAUDS and f["baud"] != self.baud:
            new_baud = f["baud"]
        echo = encode("comm_settings", port=f["port"], baud=new_baud or self.baud,
                      port_config=f["port_config"])
        self._send(echo, now, new_baud=new_baud)

    def _sampling_settings(self, f, now: float) -> None:
        function = f["function"]
        if function in (1, 2, 3):
            new = {k: f[k] for k in DEFAULT_SAMPLING}
            valid = (new["decimation"] >= 1 and 1 <= new["filter_window"] <= 32
                     and 1 <= new["mag_window"] <= 32)
            if valid:
                changed_rate = new["decimation"] != self._sampling["decimation"]
                self._sampling = new
                if function in (2, 3):
                    self._saved.sampling = dict(new)
                if changed_rate and self._stream_cmd is not None:
                    self._source.start(now, self._period_s)
        if function != 3:  # 3 = change and save without reply
            self._reply("sampling_settings", now, **self._sampling)

    def _capture_bias(self, duration_ms: int, now: float) -> None:
        """Streaming stops; the device is busy averaging, then sends the bias."""
        self._stop()
        end = now + duration_ms / 1000.0
        self._deaf_until = max(self._deaf_until, end)
        bias = self._source.mean_gyro(now, end)
        ticks = (self._source.ticks_at(end) + self._tick_offset) % _WRAP
        self._send(encode("gyro_bias", gyro_bias=bias, timer=ticks), end)


# ------------------------------------------------------------------------------------------
# Sample sources: what the sensor measures, and its clock
def _columns(accel: np.ndarray, gyro: np.ndarray, mag: np.ndarray, q_mu_to_w: np.ndarray | None,
             ticks_raw: np.ndarray, period_s: float) -> dict[str, np.ndarray]:
    """SI columns of every data reply for N samples (μ frame).

    M = R_wμ maps NED to μ (gx3_table docstring), the transpose of R(q_μw); Euler angles are
    those of R(q_μw) = Rz(yaw) Ry(pitch) Rx(roll); the quaternion is q_wμ. Delta angle and
    delta velocity integrate over one output period. Raw A/D counts and temperature words
    are synthetic (a mid-scale offset plus a fixed gain), not a device calibration.
    """
    n = len(ticks_raw)
    if q_mu_to_w is None:
        rot = Rotation.identity(n)
    else:
        rot = Rotation.from_quat(q_mu_to_w, scalar_first=True)
    matrix = np.transpose(rot.as_matrix(), (0, 2, 1))
    ypr = rot.as_euler("ZYX")
    q_w_to_mu = rot.inv().as_quat(scalar_first=True)
    accel_g = accel / G
    return {
        "ticks_raw": ticks_raw,
        "accel_mps2": accel, "gyro_radps": gyro, "mag_gauss": mag,
        "orientation_matrix": matrix, "orientation_update_matrix": np.broadcast_to(np.eye(3), (n, 3, 3)),
        "roll_rad": ypr[:, 2], "pitch_rad": ypr[:, 1], "yaw_rad": ypr[:, 0], "q": q_w_to_mu,
        "delta_angle_rad": gyro * period_s, "delta_velocity_mps": accel * period_s,
        "stab_accel_mps2": accel, "stab_mag_gauss": mag,
        "accel_counts": np.clip(32768.0 + accel_g * 4096.0, 0.0, 65535.0),
        "gyro_counts": np.clip(32768.0 + gyro * 3000.0, 0.0, 65535.0),
        "temperature_words": np.full((n, 4), 2048, dtype=np.int64),
        "gyro_bias_radps": np.zeros((n, 3)),
    }


class _SampleSource:
    """Simulator samples: emitted at ``t_s`` with their ``ticks``, decimated to the output period."""

    def __init__(self, samples: ImuSamples):
        t = np.asarray(samples.t_s, dtype=np.float64)
        if t.ndim != 1 or len(t) == 0 or np.any(np.diff(t) <= 0):
            raise ProtocolError("GX3 emulator: samples.t_s must be a non-empty increasing (N,) array")
        self.samples = samples
        self.t = t
        ticks = np.asarray(samples.ticks).astype(np.int64)
        self.ticks_u = ticks + _WRAP * np.concatenate(([0], np.cumsum(np.diff(ticks) < 0)))
        spacing = np.median(np.diff(t)) if len(t) > 1 else 0.01
        self.tolerance_s = 0.5 * spacing
        self.cursor = 0
        self.next_due = -np.inf
        mag = samples.mag_gauss
        self.mag = (np.asarray(mag, dtype=np.float64) if mag is not None
                    else np.tile(STATIC_MAG_GAUSS, (len(t), 1)))

    def ticks_at(self, now: float) -> int:
        """Device timer (unwrapped, before offsets) at ``now``: interpolated, extrapolated at 62 500/s."""
        t, k = self.t, self.ticks_u
        if now <= t[0]:
            return int(k[0] + round((now - t[0]) * TICKS_PER_S))
        if now >= t[-1]:
            return int(k[-1] + round((now - t[-1]) * TICKS_PER_S))
        return int(round(float(np.interp(now, t, k))))

    def start(self, now: float, period_s: float) -> None:
        self.cursor = int(np.searchsorted(self.t, now, side="right"))
        self.next_due = -np.inf

    def due(self, now: float, period_s: float):
        end = int(np.searchsorted(self.t, now, side="right"))
        if end <= self.cursor:
            return np.empty(0), {}
        idx = []
        for i in range(self.cursor, end):
            if self.t[i] >= self.next_due - self.tolerance_s:
                idx.append(i)
                self.next_due = self.t[i] + period_s
        self.cursor = end
        sel = np.array(idx, dtype=np.int64)
        return self.t[sel], self._cols(sel, period_s)

    def at(self, now: float, period_s: float):
        i = max(0, int(np.searchsorted(self.t, now, side="right")) - 1)
        sel = np.array([i])
        return self.t[i], self._cols(sel, period_s)

    def mean_gyro(self, t0: float, t1: float) -> np.ndarray:
        inside = (self.t >= t0) & (self.t <= t1)
        gyro = np.asarray(self.samples.gyro_radps, dtype=np.float64)
        if inside.any():
            return gyro[inside].mean(axis=0)
        return gyro[max(0, int(np.searchsorted(self.t, t0, side="right")) - 1)]

    def _cols(self, sel: np.ndarray, period_s: float) -> dict[str, np.ndarray]:
        s = self.samples
        q = None if s.q_mu_to_w is None else np.asarray(s.q_mu_to_w, dtype=np.float64)[sel]
        accel = np.asarray(s.accel_mps2, dtype=np.float64)[sel]
        gyro = np.asarray(s.gyro_radps, dtype=np.float64)[sel]
        return _columns(accel, gyro, self.mag[sel], q, self.ticks_u[sel], period_s)


class _StaticSource:
    """A level, motionless device with an ideal clock started at time 0."""

    def __init__(self) -> None:
        self.next_t = np.inf

    @staticmethod
    def ticks_at(now: float) -> int:
        return int(np.floor(now * TICKS_PER_S))

    def start(self, now: float, period_s: float) -> None:
        self.next_t = now + period_s

    def due(self, now: float, period_s: float):
        if now < self.next_t:
            return np.empty(0), {}
        count = int(np.floor((now - self.next_t) / period_s + 1e-9)) + 1
        times = self.next_t + period_s * np.arange(count)
        self.next_t = float(times[-1] + period_s)
        return times, self._cols(times, period_s)

    def at(self, now: float, period_s: float):
        return now, self._cols(np.array([now]), period_s)

    @staticmethod
    def mean_gyro(t0: float, t1: float) -> np.ndarray:
        return np.zeros(3)

    def _cols(self, times: np.ndarray, period_s: float) -> dict[str, np.ndarray]:
        n = len(times)
        accel = np.tile((0.0, 0.0, -G), (n, 1))
        ticks = np.floor(times * TICKS_PER_S).astype(np.int64)
        return _columns(accel, np.zeros((n, 3)), np.tile(STATIC_MAG_GAUSS, (n, 1)), None, ticks, period_s)
