"""External load on the tibia: a force and a moment at its origin, given in the tibia frame."""

from __future__ import annotations

from ..core.jit import njit


@njit
def tibia_load(R, force_T, moment_T):
    """The load in the femur frame, R f and R m (complex 3-tuples; R row-major 9-tuple, f and m (3,) arrays)."""
    f = (R[0] * force_T[0] + R[1] * force_T[1] + R[2] * force_T[2],
         R[3] * force_T[0] + R[4] * force_T[1] + R[5] * force_T[2],
         R[6] * force_T[0] + R[7] * force_T[1] + R[8] * force_T[2])
    m = (R[0] * moment_T[0] + R[1] * moment_T[1] + R[2] * moment_T[2],
         R[3] * moment_T[0] + R[4] * moment_T[1] + R[5] * moment_T[2],
         R[6] * moment_T[0] + R[7] * moment_T[1] + R[8] * moment_T[2])
    return f, m
