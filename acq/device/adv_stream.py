"""Nortek Vector ADV stream: bytes of the Vector's serial port → ``/<name>/…`` samples. Listen only.

The stream protocol of :mod:`acq.device.streams` (``name``, ``feed(data) -> list[Sample]``, ``stats``,
``on_connect(link, log_read) -> dict``) over :class:`acq.nortek.framer.NortekFramer`
(reference/phins.md §4):

* ``/<name>/velocity`` — one per velocity data record (0xA5 0x10): ``vel_mps`` (3,) m/s in the
  coordinate system the instrument reports (``coord_system``: ``xyz``, ``beam`` or ``enu`` from
  the user configuration, or the ``coord_system`` option, ``unknown`` before either), amplitudes
  ``amp_counts``, correlations ``corr_pct`` (%), ``pressure_dbar``, the ensemble ``count``. When
  the velocity is XYZ, or beam and the head configuration's beam-to-XYZ matrix T has been seen,
  ``vel_xyz_mps`` = v (XYZ) or T·v (beam) is added: probe XYZ, the frame of the config's
  ``adv.mount_q_b_to_adv``. ENU needs the instrument attitude and is left as reported.
* ``/<name>/system`` — system data (0x11): instrument clock, battery, sound speed, heading /
  pitch / roll (Nortek conventions, rad), temperature, error and status bytes.
* ``/<name>/imu`` — the IMU option's records (0x71): the embedded GX3 reply, SI, GX3 frame μ
  (§4.2); records whose embedded GX3 checksum failed, or whose AHRS id is unknown, carry no values
  and are not published (raw keeps them).
* ``/<name>/config`` — hardware, head and user configuration and velocity data headers (power-up
  records of a Vector, sent once, or at every burst in burst mode).

Device time (DESIGN.md §4): the 8-bit ensemble count unwrapped (it wraps at 256) divided by the
sampling rate ``fs_hz`` = 512 / AvgInterval of the last user configuration seen, else the
``fs_hz`` option. The count is the only clock of a velocity record (the BCD clocks have whole
seconds); it wraps every 256 / fs s (16 s at 16 Hz). A new epoch (``reset`` True on the next
velocity sample, so the clock discipline re-anchors) begins when the count goes back by less than
half its range (a power cycle, not a wrap), when a power-up record follows velocity data (a restart
after the count had run: the Vector sends its configuration and a velocity header at power-up), and
after a reconnect (the wraps during an unplug are unknowable). An IMU record is stamped with the
time of the velocity record whose count it carries (the IMU is sampled with the ADV, §4.2); a
system record, which precedes the velocity record it belongs to, with the time of the next
expected velocity record (the last one + 1/fs); both carry None before the epoch's first velocity
record (host time is then all there is). Limits: a restart just before the count would have
wrapped, or a gap longer than half a wrap period without a power-up record, cannot be seen from
the count; the clock discipline then sees an offset step.

Nothing is sent to the instrument: a Vector is deployed pre-configured (and the reference
material documents no command set), so ``configure`` is accepted and ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from acq.clock.tick_unwrap import TickUnwrapper
from acq.device.streams import Sample, _payload, _UnwrapOnce
from acq.message import Message
from acq.nortek.codec import VelocityContext
from acq.nortek.framer import NortekFramer
from acq.nortek.table import COORD_SYSTEMS

__all__ = ["COUNT_MODULUS", "DEFAULT_FS_HZ", "AdvStream"]

COUNT_MODULUS = 256
"""The velocity record's ensemble count is a u8 (§4.1)."""
DEFAULT_FS_HZ = 16.0
"""Sampling rate assumed until a user configuration says otherwise (the truth simulator's, 512 / 32)."""
_POWER_UP = ("hardware_config", "head_config", "user_config", "velocity_header")
_CONFIG_SCHEMA = "polecal.nortek.Config"


def _unwrapper(fs_hz: float) -> _UnwrapOnce:
    """Count → s: a decrease by at least half the range is a wrap, a smaller one a reset."""
    half = COUNT_MODULUS // 2
    return _UnwrapOnce(TickUnwrapper(fs_hz, bits=8, wrap_window_s=half / fs_hz, gap_s=half / fs_hz))


@dataclass
class AdvStream:
    """A Nortek Vector port → ``/<name>/velocity``, ``/system``, ``/imu``, ``/config`` samples.

    fs_hz : sampling rate (Hz) until a user configuration record is seen. coord_system and
    vel_scale_mm : the velocity context until then (``unknown`` / 1 mm/s per count: a Vector
    attached to while streaming has sent its configuration long before). configure : ignored
    (listen only).
    """

    name: str = "adv"
    fs_hz: float = DEFAULT_FS_HZ
    coord_system: str = "unknown"
    vel_scale_mm: float = 1.0
    configure: bool = False

    def __post_init__(self):
        if not (isinstance(self.fs_hz, (int, float)) and math.isfinite(self.fs_hz) and self.fs_hz > 0):
            raise ValueError(f"AdvStream: fs_hz must be a positive number of Hz, got {self.fs_hz!r}")
        if self.coord_system not in (*COORD_SYSTEMS.values(), "unknown"):
            raise ValueError(f"AdvStream: coord_system must be one of enu, xyz, beam, unknown, "
                             f"got {self.coord_system!r}")
        if self.vel_scale_mm not in (1.0, 0.1):
            raise ValueError(f"AdvStream: vel_scale_mm must be 1.0 or 0.1 (mm/s per count), got {self.vel_scale_mm!r}")
        self.framer = NortekFramer(VelocityContext(float(self.vel_scale_mm), self.coord_system))
        self.beam_to_xyz: np.ndarray | None = None  # head configuration's T (3, 3), once seen
        self._unwrap = _unwrapper(self.fs_hz)
        self._new_epoch = False   # the next velocity record begins a new epoch
        self._last: tuple[int, float] | None = None  # (count, t_dev_s) of the epoch's last velocity record
        self.topics = {kind: f"/{self.name}/{kind}" for kind in ("velocity", "system", "imu", "config")}
        self.rate_topic = self.topics["velocity"]  # the sampling rate is the velocity records' (1 Hz system ones aside)

    @property
    def stats(self):
        return self.framer.stats

    def feed(self, data: bytes) -> list[Sample]:
        samples = []
        for frame in self.framer.feed(data):
            message = frame.message
            if message.type == "velocity":
                samples.append(self._velocity(message))
            elif message.type == "system":
                samples.append(self._system(message))
            elif message.type == "imu":
                if message.fields["ahrs_checksum_ok"] is not False and message.fields["ahrs_type"] != "unknown":
                    samples.append(self._imu(message))
            elif message.type in _POWER_UP:
                samples.append(self._config(message))
        return samples

    def on_connect(self, link, log_read) -> dict:
        if self._last is not None:  # how many wraps passed while unplugged is unknowable
            self._new_epoch = True
        return {"configured": False, "listen_only": True, "fs_hz": self.fs_hz,
                "coord_system": self.framer.context.coord_system}

    # -- records --------------------------------------------------------------------------------
    def _velocity(self, message: Message) -> Sample:
        count = int(message.fields["count"])
        forced = self._new_epoch
        if forced:
            self._unwrap.unwrapper.reset()
            self._new_epoch = False
        t_dev, reset = self._unwrap(count)
        self._last = (count, t_dev)
        payload = _payload(message)
        payload["fs_hz"] = self.fs_hz
        xyz = self._xyz(message)
        if xyz is not None:
            payload["vel_xyz_mps"] = xyz
        return Sample(self.topics["velocity"], t_dev, payload, forced or reset, "polecal.nortek.Velocity")

    def _xyz(self, message: Message) -> np.ndarray | None:
        """Probe-XYZ velocity (3,) m/s when it follows from what the instrument reports."""
        system = message.fields["coord_system"]
        if system == "xyz":
            return message.fields["vel_mps"]
        if system == "beam" and self.beam_to_xyz is not None:
            return self.beam_to_xyz @ message.fields["vel_mps"]
        return None

    def _related_time(self, count_step: int | None) -> float | None:
        """Device time ``count_step`` samples after the epoch's last velocity record (None before one)."""
        if self._last is None or self._new_epoch:
            return None
        return self._last[1] + count_step / self.fs_hz

    def _system(self, message: Message) -> Sample:
        return Sample(self.topics["system"], self._related_time(1), _payload(message), False,
                      "polecal.nortek.System")

    def _imu(self, message: Message) -> Sample:
        step = None
        if self._last is not None:  # signed count difference to the last velocity record, in [−128, 128)
            step = (int(message.fields["ensemble_count"]) - self._last[0] + 128) % COUNT_MODULUS - 128
        t_dev = None if step is None else self._related_time(step)
        return Sample(self.topics["imu"], t_dev, _payload(message, drop=("device_time_s",)), False,
                      "polecal.nortek.Imu")

    def _config(self, message: Message) -> Sample:
        if self._last is not None:
            self._new_epoch = True  # a power-up record after velocity data: the instrument restarted
        if message.type == "head_config":
            self.beam_to_xyz = np.asarray(message.fields["beam2inst_matrix"], dtype=np.float64)
        elif message.type == "user_config":
            fs = message.fields["fs_hz"]
            if math.isfinite(fs) and fs > 0 and fs != self.fs_hz:
                self.fs_hz = float(fs)
                self._unwrap = _unwrapper(self.fs_hz)
        return Sample(self.topics["config"], None, _payload(message), False, _CONFIG_SCHEMA)
