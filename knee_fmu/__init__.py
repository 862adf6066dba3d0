"""knee_fmu: an open-source discrete-element right knee as an FMI co-simulation unit."""

from .equilibrium import (
                          EquilibriumError,
                          EquilibriumResult,
                          Status,
                          TibiaLoad,
                          check_jacobian,
                          extrapolated_start,
                          residual_and_jacobian,
                          solve_equilibrium,
)
from .kinematics import COORDINATES
from .model import LIGAMENT_NAMES, KneeModel, ModelValidationError, default_model_path, load_model
from .outputs import fmu_outputs

DEFAULT_QUADRICEPS_TONE = None  # None = the model file's quadriceps.tone (20 N in the default model)

__version__ = "0.1.0"

__all__ = [
    "COORDINATES", "EquilibriumError", "EquilibriumResult", "KneeModel", "LIGAMENT_NAMES",
    "ModelValidationError", "Status", "TibiaLoad", "extrapolated_start", "check_jacobian", "default_model_path", "load_model",
    "residual_and_jacobian", "solve_equilibrium", "fmu_outputs", "DEFAULT_QUADRICEPS_TONE",
]
