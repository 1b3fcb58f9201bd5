"""Sample tables that travel between the simulator, the emulators and the decoders.

They are plain arrays in polecal frames and SI units (DESIGN.md §3), so :mod:`acq` can
stream simulated data without importing :mod:`fusion`. ``t_s`` is the true time at which a
sample is valid (s, any epoch); device clocks are separate columns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["AdvSamples", "ImuSamples", "NavSamples"]


@dataclass(frozen=True)
class ImuSamples:
    """Pole IMU (GX3) samples in the instrument frame μ.

    t_s : (N,) s, true time of validity. ticks : (N,) uint32 GX3 timer (62 500 Hz, wraps).
    gyro_radps : (N, 3) rad/s, μ. accel_mps2 : (N, 3) m/s², specific force, μ.
    mag_gauss : (N, 3) gauss, μ, or None. q_mu_to_w : (N, 4) scalar-first orientation of μ in
    NED (the device's own AHRS output), or None.
    """

    t_s: np.ndarray
    ticks: np.ndarray
    gyro_radps: np.ndarray
    accel_mps2: np.ndarray
    mag_gauss: np.ndarray | None = None
    q_mu_to_w: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class NavSamples:
    """INS (PHINS) navigation epochs in polecal conventions (body FSD, NED).

    t_s : (N,) s, true time of validity. utc_s : (N,) s since the Unix epoch of the INS
    validity time. roll_rad, pitch_rad, heading_rad : (N,) rad, roll + starboard-down,
    pitch + bow-up, heading clockwise from north. rates_b_radps : (N, 3) rad/s, b.
    vel_ned_mps : (N, 3) m/s. accel_b_mps2 : (N, 3) m/s², specific force in b.
    lat_deg, lon_deg : (N,) degrees. depth_m : (N,) m, positive down.
    """

    t_s: np.ndarray
    utc_s: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    heading_rad: np.ndarray
    rates_b_radps: np.ndarray
    vel_ned_mps: np.ndarray
    accel_b_mps2: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    depth_m: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class AdvSamples:
    """ADV water velocity relative to the probe, in the probe's XYZ frame.

    t_s : (N,) s, true time. vel_xyz_mps : (N, 3) m/s. correlation_pct : (N, 3) beam
    correlations (0–100). pressure_dbar : (N,).
    """

    t_s: np.ndarray
    vel_xyz_mps: np.ndarray
    correlation_pct: np.ndarray
    pressure_dbar: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)
