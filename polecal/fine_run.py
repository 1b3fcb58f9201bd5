"""The fine alignment of a log, as `polecal align fine` and the deck's fine-alignment screen run it.

One place builds the :func:`calib.fine_align.fine_align` call from a log's arrays and the
config (PHINS attitude as ``q_b_to_w``, its body rates when the log carries them, its velocity
for the pole's bending under linear acceleration, the pole lever arm, the coarse mount, the site
latitude, the GX3 noise densities for the bias wander's share of the covariance) and one place
turns a result into the config update ``--write-config`` makes, so the command line and the UI
cannot drift apart.
"""

from __future__ import annotations

from pathlib import Path

from acq.errors import LogFileError
from calib import frames
from calib.config import Config
from calib.fine_align import FineAlignOptions, FineAlignResult, fine_align

__all__ = ["accepted_config", "solve_fine_arrays", "solve_fine_log"]


def solve_fine_arrays(arrays, config: Config, span: tuple[float, float] | None,
                      estimate_time: bool = True) -> FineAlignResult:
    """Fine alignment of a log's :func:`acq.log.arrays.load_log_arrays` with ``config``.

    span : (t0, t1) s from the log start (``--window``) or None for automatic selection.
    estimate_time : False holds the time offset and skew at zero (``--no-time``).
    """
    from polecal.commands.logwindow import absolute

    imu, nav = arrays.gx3, arrays.phins
    if imu is None or nav is None:
        raise LogFileError(f"{arrays.path}: alignment needs both /gx3/raw and /phins/raw")
    q_b_to_w = frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad)
    ms = config.microstrain
    options = FineAlignOptions() if estimate_time else FineAlignOptions(estimate_time=False)
    return fine_align(imu.t_s, imu.gyro_radps, nav.t_s, q_b_to_w,
                      rates_b=nav.rates_b_radps if arrays.phins_has_rates else None,
                      latitude_deg=config.site.latitude_deg, pole_b=ms.lever_arm - ms.pivot,
                      velocity_ned=nav.vel_ned_mps, q_b_to_mu_coarse=ms.q_b_to_mu, window=absolute(arrays, span),
                      noise=ms.noise, options=options)


def solve_fine_log(path: str | Path, config: Config, span: tuple[float, float] | None,
                   estimate_time: bool = True) -> FineAlignResult:
    """:func:`solve_fine_arrays` of the log at ``path``."""
    from acq.log.arrays import load_log_arrays

    return solve_fine_arrays(load_log_arrays(path), config, span, estimate_time)


def accepted_config(config: Config, result: FineAlignResult, produced_by: str) -> Config:
    """``config`` with the fine alignment in force: mount, gyro bias, time offset, skew, provenance."""
    return config.replace("microstrain", mount_q_b_to_mu=frames.canonical(result.q_b_to_mu).tolist()).replace(
        "calibration", gyro_bias_radps=result.gyro_bias_radps.tolist(), time_offset_s=result.time_offset_s,
        clock_skew_ppm=result.clock_skew_ppm, produced_by=produced_by)
