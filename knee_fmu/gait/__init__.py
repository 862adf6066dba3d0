"""Rigid right-leg gait model: normative cycle, anthropometry, limb dynamics.

Relative imports only (the package is copied into FMU resources under
another name).
"""

from . import anthropometry, limb, normative
from .anthropometry import LegGeometry, LegSegments, leg_segments
from .limb import GaitOutputs, gait_outputs
from .normative import GaitCycle, GaitDataError, cycle_from_mot, load_cycle, read_mot

__all__ = ["anthropometry", "limb", "normative", "LegGeometry", "LegSegments",
           "leg_segments", "GaitOutputs", "gait_outputs", "GaitCycle", "GaitDataError",
           "cycle_from_mot", "load_cycle", "read_mot"]
