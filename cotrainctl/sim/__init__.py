"""Drake planar pushing: scenarios, physics models, rendering, shifts, slider shapes.

The environment API (``PushTEnv``, ``InitialCondition``, ``sample_initial_conditions``,
``evaluate_success``) lives in the submodules ``env``, ``initial_conditions`` and ``success``;
importing this package does not import Drake.
"""

from cotrainctl.sim.initial_conditions import InitialCondition, sample_initial_conditions
from cotrainctl.sim.scenario import SHIFTS, Scenario, apply_shifts, load_scenario, preset_names
from cotrainctl.sim.success import SuccessLimits, SuccessResult, evaluate_success

__all__ = [
    "SHIFTS",
    "InitialCondition",
    "Scenario",
    "SuccessLimits",
    "SuccessResult",
    "apply_shifts",
    "evaluate_success",
    "load_scenario",
    "preset_names",
    "sample_initial_conditions",
]
