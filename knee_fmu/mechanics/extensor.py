"""Extensor mechanism: the vastii force on the patella's superior pole.

The force has a given magnitude (N) and acts from a point fixed to the patella towards a point
on the anterior femoral shaft; the patellar-tendon bundles (ligaments) carry it on to the tibia.
"""

from __future__ import annotations

from ..core.jit import njit
from .kinematics import PATELLA, body_point, patella_rate
from .vector import dot, norm, scale, sub


@njit
def quadriceps_line(ps, patella_point, femur_point):
    """Application point (femur frame) and unit line of action of the vastii (3-tuples: patella frame, femur frame)."""
    p = body_point(ps, PATELLA, patella_point)
    d = sub(femur_point, p)
    return p, scale(d, 1.0 / norm(d))


@njit
def quadriceps_patella_arm(ps, patella_point, femur_point):
    """Generalized force on the patella coordinate per newton of vastii force (1)."""
    p, u = quadriceps_line(ps, patella_point, femur_point)
    return dot(u, patella_rate(ps, p))


@njit
def quadriceps_energy(ps, patella_point, femur_point, force):
    """Potential (J) of a constant vastii force (N): force x distance to the femoral point."""
    return force * norm(sub(femur_point, body_point(ps, PATELLA, patella_point)))
