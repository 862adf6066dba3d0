"""Body-fixed Z-X-Y rotations, written once for the knee and the gait model.

``R = Rz(z) Rx(x) Ry(y)`` (rad). The element functions :func:`zxy_from_trig` (the
matrix from the six sines and cosines) and :func:`mat3_mul` are plain arithmetic
on scalars and tuples, so the very same source runs in plain Python, on complex
numbers (complex-step derivatives) and, wrapped with ``njit`` by the compiled
users (``mechanics.kinematics``, ``outputs.fill_outputs``, the gait kernel), in
nopython mode: the Z-X-Y expansion is written here only. This module itself
imports no numba: ``import knee_fmu.gait`` uses it without paying numba's import.
"""

from __future__ import annotations

import math

import numpy as np


def zxy_from_trig(cz, sz, cx, sx, cy, sy):
    """Rows of Rz(z) Rx(x) Ry(y) from cos/sin of each angle, as a 9-tuple (row-major)."""
    return (cz * cy - sz * sx * sy, -sz * cx, cz * sy + sz * sx * cy,
            sz * cy + cz * sx * sy, cz * cx, sz * sy - cz * sx * cy,
            -cx * sy, sx, cx * cy)


def rotation_zxy(z, x, y):
    """R = Rz(z) Rx(x) Ry(y), shape (..., 3, 3) for scalar or array angles (real or complex)."""
    z, x, y = np.broadcast_arrays(np.asarray(z), np.asarray(x), np.asarray(y))
    m = zxy_from_trig(np.cos(z), np.sin(z), np.cos(x), np.sin(x), np.cos(y), np.sin(y))
    return np.stack(m, axis=-1).reshape(z.shape + (3, 3))


def euler_zxy(R):
    """Angles (z, x, y) in rad of R = Rz(z) Rx(x) Ry(y); x in [-pi/2, pi/2] (real matrices, (..., 3, 3))."""
    R = np.asarray(R)
    x = np.arctan2(R[..., 2, 1], np.hypot(R[..., 2, 0], R[..., 2, 2]))
    y = np.arctan2(-R[..., 2, 0], R[..., 2, 2])
    z = np.arctan2(-R[..., 0, 1], R[..., 1, 1])
    return z, x, y


def rot_x(a):
    """Rotation about x by a (rad), (..., 3, 3)."""
    return rotation_zxy(0.0 * np.asarray(a), a, 0.0 * np.asarray(a))


def rot_y(a):
    """Rotation about y by a (rad), (..., 3, 3)."""
    return rotation_zxy(0.0 * np.asarray(a), 0.0 * np.asarray(a), a)


def rot_z(a):
    """Rotation about z by a (rad), (..., 3, 3)."""
    return rotation_zxy(a, 0.0 * np.asarray(a), 0.0 * np.asarray(a))


def knee_rotation(flexion, adduction, internal_rotation):
    """R_FT, tibia orientation in the femur frame: Rz(-flexion) Rx(adduction) Ry(internal_rotation)."""
    return rotation_zxy(-np.asarray(flexion), adduction, internal_rotation)


def mat3_mul(a, b):
    """Product a b of two 3x3 matrices given as row-major 9-tuples (plain arithmetic: numba-compatible, njit-wrap it)."""
    return (a[0] * b[0] + a[1] * b[3] + a[2] * b[6], a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
            a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
            a[3] * b[0] + a[4] * b[3] + a[5] * b[6], a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
            a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[3] + a[8] * b[6], a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
            a[6] * b[2] + a[7] * b[5] + a[8] * b[8])


def zxy_matrix(z, x, y):
    """Rz(z) Rx(x) Ry(y) (3,3) for real scalar angles (rad): :func:`zxy_from_trig` on math scalars, an order of
    magnitude faster than the broadcasting :func:`rotation_zxy` per call."""
    return np.array(zxy_from_trig(math.cos(z), math.sin(z), math.cos(x), math.sin(x), math.cos(y), math.sin(y))).reshape(3, 3)


def tibia_rotation(q):
    """R_FT (3,3) of real knee coordinates q (flexion, adduction, internal_rotation first, rad):
    Rz(-flexion) Rx(adduction) Ry(internal_rotation)."""
    return zxy_matrix(-float(q[0]), float(q[1]), float(q[2]))
