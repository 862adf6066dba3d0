"""3-vectors as tuples (no heap allocation inside the kernels' loops), real."""

from __future__ import annotations

import numpy as np

from ..jit import njit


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
