"""Truth simulator: one physically consistent simulated world (DESIGN.md §6).

``simulate("dive", 600.0, seed=1)`` integrates a vehicle trajectory and a flexing pole and
derives from them the GX3, PHINS and ADV samples with their errors, clocks and host arrival
times, plus the truth and the answer key (:class:`SimResult`).

Modules: :mod:`~fusion.sim.params` (parameters, presets, seeded draws, sign conventions),
:mod:`~fusion.sim.profiles` and :mod:`~fusion.sim.trajectory` (vehicle motion),
:mod:`~fusion.sim.scenarios` (deck, dive, flex, lawnmower), :mod:`~fusion.sim.flex` (pole
resonator), :mod:`~fusion.sim.kinematics` (lever-arm motion), :mod:`~fusion.sim.world`
(evaluation at any time), :mod:`~fusion.sim.gx3`, :mod:`~fusion.sim.phins`,
:mod:`~fusion.sim.adv`, :mod:`~fusion.sim.current`, :mod:`~fusion.sim.host` (sensors and
environment), :mod:`~fusion.sim.result` (result, ``.npz``), :mod:`~fusion.sim.simulator`
(the run), :mod:`~fusion.sim.quat` (fast row-wise quaternions).
"""

from fusion.sim.errors import SimulationError
from fusion.sim.params import FLEX_WORLDS, PRESETS, SCENARIOS, SimParams, resolve
from fusion.sim.result import SimResult, load_npz
from fusion.sim.simulator import simulate

__all__ = ["FLEX_WORLDS", "PRESETS", "SCENARIOS", "SimParams", "SimResult", "SimulationError", "load_npz", "resolve",
           "simulate"]
