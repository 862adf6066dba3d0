"""knee_fmu: an open-source discrete-element right knee as an FMI co-simulation unit.

The names below are imported on first use (module ``__getattr__``): importing
``knee_fmu`` or a light subpackage (``knee_fmu.gait``, ``knee_fmu.cosim``) does
not import numba; ``knee_fmu.solve_equilibrium`` and the other mechanics names
load the compiled mechanics when first touched.
"""

from __future__ import annotations

import importlib

from .core.constants import COORDINATES, LIGAMENT_NAMES, __version__
from .core.errors import KneeFmuError

DEFAULT_QUADRICEPS_TONE = None  # None = the model file's quadriceps.tone (20 N in the default model)

#: public name -> module (relative to this package) that defines it
_LAZY = {
    **dict.fromkeys(("EquilibriumError", "EquilibriumResult", "Status", "TibiaLoad", "check_jacobian",
                     "extrapolated_start", "residual_and_jacobian", "solve_equilibrium"), ".solve.equilibrium"),
    **dict.fromkeys(("KneeModel", "default_model_path", "load_model"), ".model.loader"),
    "ModelValidationError": ".model.schema",
    **dict.fromkeys(("KneeState", "KneeInputs", "PlausibilityLimits", "INPUT_LIMITS"), ".solve.state"),
    "fmu_outputs": ".solve.outputs",
}


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value   # later look-ups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "COORDINATES", "EquilibriumError", "EquilibriumResult", "KneeFmuError", "KneeModel", "LIGAMENT_NAMES",
    "ModelValidationError", "Status", "TibiaLoad", "extrapolated_start", "check_jacobian", "default_model_path", "load_model",
    "residual_and_jacobian", "solve_equilibrium", "fmu_outputs", "DEFAULT_QUADRICEPS_TONE", "__version__",
    "KneeState", "KneeInputs", "PlausibilityLimits", "INPUT_LIMITS",
]
