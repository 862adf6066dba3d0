"""3-vectors as tuples (no heap allocation inside the kernels' loops), real."""

from __future__ import annotations

import numpy as np

from ..core.jit import njit


@njit
def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit
def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit
def scale(a, k):
    return (a[0] * k, a[1] * k, a[2] * k)


@njit
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit
def norm(a):
    return np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@njit
def acos_clipped(x):
    """arccos of x clipped to [-1, 1] (round-off of a unit dot product)."""
    return np.arccos(min(max(x, -1.0), 1.0))


@njit
def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit
def rotate(R, v):
    """R v for R a row-major 9-tuple (tibia frame -> femur frame)."""
    return (R[0] * v[0] + R[1] * v[1] + R[2] * v[2], R[3] * v[0] + R[4] * v[1] + R[5] * v[2], R[6] * v[0] + R[7] * v[1] + R[8] * v[2])


@njit
def rotate_back(R, v):
    """R^T v for R a row-major 9-tuple (femur frame -> tibia frame)."""
    return (R[0] * v[0] + R[3] * v[1] + R[6] * v[2], R[1] * v[0] + R[4] * v[1] + R[7] * v[2], R[2] * v[0] + R[5] * v[1] + R[8] * v[2])


@njit
def mat3(K, v):
    """K v for K a row-major 9-tuple."""
    return (K[0] * v[0] + K[1] * v[1] + K[2] * v[2], K[3] * v[0] + K[4] * v[1] + K[5] * v[2], K[6] * v[0] + K[7] * v[1] + K[8] * v[2])
