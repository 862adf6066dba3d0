"""3-vectors as tuples (no heap allocation inside the kernels' loops); real or complex."""

from __future__ import annotations

import cmath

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
def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit
def norm(a):
    """Euclidean norm, analytic (no abs) so that the complex step goes through it."""
    return cmath.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@njit
def acos_clipped(x):
    """arccos of a complex x with the real part clipped to [-1, 1] (round-off of a unit dot product)."""
    re = min(max(x.real, -1.0), 1.0)
    return cmath.acos(complex(re, x.imag))
