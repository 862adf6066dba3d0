"""Definitions shared by the knee, the gait model, the FMUs and the reports (no numba, no heavy imports)."""

from __future__ import annotations

__version__ = "0.2.0"

#: standard gravity, m/s2 (one value for body weights everywhere: FMU outputs, reports, gait)
GRAVITY = 9.80665

#: bundle names (seed Fig. 2 abbreviations), the order of every per-bundle array and FMU variable
LIGAMENT_NAMES = (
    "aACL", "pACL", "aPCL", "pPCL", "aMCL", "iMCL", "pCM", "aCM", "pMCL",
    "LCL", "PFL", "CAPa", "CAPl", "CAPo", "CAPm", "PTm", "PTc", "PTl",
)
PATELLAR_TENDON = ("PTm", "PTc", "PTl")
#: tibiofemoral compartments, the order of every per-compartment array
COMPARTMENTS = ("medial", "lateral")
#: rigid bodies of the knee, the order of body indices in the model arrays
BODIES = ("femur", "tibia", "patella")
#: generalized coordinates q (7,): rad, rad, rad, m, m, m, m
COORDINATES = ("flexion", "adduction", "internal_rotation", "anterior", "superior", "lateral", "patella")


def body_weight(body_mass):
    """Body weight (N) of a mass (kg)."""
    return body_mass * GRAVITY
