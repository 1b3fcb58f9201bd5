"""The simulation result and its ``.npz`` file.

``SimResult.truth`` — arrays at ``truth_rate_hz`` over ``[0, duration_s]`` (frames DESIGN.md §3):

=================  ========  ============================================================
key                shape     meaning
=================  ========  ============================================================
t_s                (N,)      true time, s
q_b_to_w           (N, 4)    vehicle attitude q_bw (body FSD → NED), scalar first
euler_rad          (N, 3)    roll, pitch, heading (rad; heading unwrapped, continuous)
pos_ned_m          (N, 3)    PHINS-centre position from the start point, m, NED
vel_ned_mps        (N, 3)    PHINS-centre velocity, m/s, NED
accel_ned_mps2     (N, 3)    PHINS-centre acceleration, m/s², NED
omega_b_radps      (N, 3)    body rate relative to NED, rad/s, b
alpha_b_radps2     (N, 3)    body angular acceleration, rad/s², b
f_b_mps2           (N, 3)    specific force at the PHINS centre R_wb(a − g), m/s², b
flex_tilt_rad      (N, 3)    pole flex tilt δθ about the pivot (rotation vector), rad, b
flex_rate_radps    (N, 3)    d/dt δθ, rad/s, b
q_mu_to_b          (N, 4)    R_μb(t) = Exp(δθ) R_μb,true H(t) (H: deck hand rotation)
q_mu_to_w          (N, 4)    Microstrain attitude q_μw
p_mu_ned_m         (N, 3)    Microstrain position, m, NED
v_mu_ned_mps       (N, 3)    Microstrain velocity, m/s, NED
q_adv_to_w         (N, 4)    ADV probe attitude: q_bw ⊗ Exp(δθ) ⊗ q_adv→b (probe XYZ → NED)
p_adv_ned_m        (N, 3)    ADV sample-volume position, m, NED
v_adv_ned_mps      (N, 3)    ADV sample-volume velocity, m/s, NED
current_ned_mps    (N, 3)    water velocity (current field), m/s, NED
segment_kind       (K,)      schedule: hand | swing | mixed | descent | leg | turn | still
segment_frame      (K,)      mu (Microstrain axes) | b (body axes) | -
segment_axis       (K,)      0, 1, 2 = X, Y, Z of that frame; −1: none
segment_sign       (K,)      sign of the rotation about that axis (+1 / −1; 0: none)
segment_t_s        (K, 2)    start, end, s
segment_angle_rad  (K,)      signed rotation angle of the segment, rad
=================  ========  ============================================================

``gx3`` / ``gx3_clean``: :class:`acq.samples.ImuSamples` (``t_s`` true validity time; ticks
u32). ``gx3_clean`` is the perfect sensor (no bias, noise or scale; earth rate included when
the latitude is set) and carries the true ``q_mu_to_w``; ``gx3`` has ``q_mu_to_w = None``.
``phins`` / ``phins_clean``, ``adv`` / ``adv_clean`` likewise. ``host_time_s``: host arrival
times per stream (``gx3``, ``phins``, ``adv``), aligned with the samples. ``params``: the
resolved :class:`~fusion.sim.params.SimParams` (the answer key, with the properties
``q_b_to_mu_true`` and ``earth_rate_ned_radps``); ``derived``: quantities computed from them
(true mount, mount error angle, earth rate, true time at GX3 tick zero, realised RMS flex tilt).

File: one ``.npz`` (no pickles) with keys ``<part>/<field>`` and ``params_json``.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acq.samples import AdvSamples, ImuSamples, NavSamples
from fusion.sim.errors import SimulationError
from fusion.sim.params import SimParams, json_ready

__all__ = ["SimResult", "load_npz"]

_PARTS = {"gx3": ImuSamples, "gx3_clean": ImuSamples, "phins": NavSamples, "phins_clean": NavSamples,
          "adv": AdvSamples, "adv_clean": AdvSamples}


@dataclass
class SimResult:
    """Truth and sensor samples of one simulated run (module docstring)."""

    truth: dict[str, np.ndarray]
    gx3: ImuSamples
    gx3_clean: ImuSamples
    phins: NavSamples
    phins_clean: NavSamples
    adv: AdvSamples
    adv_clean: AdvSamples
    host_time_s: dict[str, np.ndarray]
    params: SimParams
    derived: dict

    def save_npz(self, path: str | Path) -> Path:
        """Write the result to ``path`` (``.npz`` added if missing); returns the path written.

        Raises :class:`SimulationError` when the file cannot be written.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        arrays: dict[str, np.ndarray] = {f"truth/{k}": v for k, v in self.truth.items()}
        for part in _PARTS:
            samples = getattr(self, part)
            for f in dataclasses.fields(samples):
                value = getattr(samples, f.name)
                if value is not None:
                    arrays[f"{part}/{f.name}"] = value
        arrays.update({f"host_time_s/{k}": v for k, v in self.host_time_s.items()})
        doc = {"params": self.params.to_dict(), "derived": json_ready(self.derived)}
        arrays["params_json"] = np.array(json.dumps(doc))
        try:
            with open(path, "wb") as fh:
                np.savez(fh, **arrays)
        except OSError as exc:
            raise SimulationError(f"{path}: cannot write simulation output ({exc.strerror})") from None
        return path


def load_npz(path: str | Path) -> SimResult:
    """Read a file written by :meth:`SimResult.save_npz`.

    Raises :class:`SimulationError` for a missing, unreadable or foreign file.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise SimulationError(f"{path}: simulation file not found") from None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise SimulationError(f"{path}: not a readable simulation .npz ({exc})") from None
    if "params_json" not in arrays:
        raise SimulationError(f"{path}: not a polecal simulation file (no params_json)")
    try:
        doc = json.loads(str(arrays.pop("params_json")))
        params = SimParams.from_dict(doc["params"])
    except (ValueError, KeyError, TypeError, SimulationError) as exc:
        raise SimulationError(f"{path}: bad params_json ({exc})") from None
    groups: dict[str, dict[str, np.ndarray]] = {}
    for key, value in arrays.items():
        part, _, name = key.partition("/")
        groups.setdefault(part, {})[name] = value
    try:
        parts = {part: cls(**groups[part]) for part, cls in _PARTS.items()}
    except (KeyError, TypeError) as exc:
        raise SimulationError(f"{path}: incomplete simulation file ({exc})") from None
    return SimResult(truth=groups.get("truth", {}), host_time_s=groups.get("host_time_s", {}), params=params,
                     derived=doc.get("derived", {}), **parts)
