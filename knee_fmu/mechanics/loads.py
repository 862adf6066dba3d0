"""External load on the tibia: a force and a moment at its origin, given in the tibia frame (rotating with it)."""

from __future__ import annotations

from ..core.jit import njit


@njit
def tibia_load(R, e1, e2, force_T, moment_T, want, acc, dF, dM):
    """Add the load in the femur frame, F = R f and M = R m (R row-major 9-tuple; f, m (3,) arrays, N and N.m), to
    acc[0:6] and, if ``want``, its derivatives to dF, dM (3, 6): a rotation about e_j turns them, dF = e_j x F."""
    lf = (R[0] * force_T[0] + R[1] * force_T[1] + R[2] * force_T[2], R[3] * force_T[0] + R[4] * force_T[1] + R[5] * force_T[2],
          R[6] * force_T[0] + R[7] * force_T[1] + R[8] * force_T[2])
    lm = (R[0] * moment_T[0] + R[1] * moment_T[1] + R[2] * moment_T[2], R[3] * moment_T[0] + R[4] * moment_T[1] + R[5] * moment_T[2],
          R[6] * moment_T[0] + R[7] * moment_T[1] + R[8] * moment_T[2])
    for i in range(3):
        acc[i] += lf[i]
        acc[3 + i] += lm[i]
    if want:
        for j in range(2):
            a = e1 if j == 0 else e2
            dF[0, j] += a[1] * lf[2] - a[2] * lf[1]
            dF[1, j] += a[2] * lf[0] - a[0] * lf[2]
            dF[2, j] += a[0] * lf[1] - a[1] * lf[0]
            dM[0, j] += a[1] * lm[2] - a[2] * lm[1]
            dM[1, j] += a[2] * lm[0] - a[0] * lm[2]
            dM[2, j] += a[0] * lm[1] - a[1] * lm[0]
