"""Coordinates of the knee and the poses of its bodies (Python API over :mod:`knee_fmu.mechanics.kinematics`).

Coordinates q (7,): flexion, adduction, internal_rotation (rad), anterior, superior, lateral (m,
translation of the tibia origin from the knee centre in the femur frame) and patella (m, the
patella's distal pole height, femur y). Tibia orientation, body-fixed Z-X-Y:
R = Rz(-flexion) Rx(adduction) Ry(internal_rotation) (right knee, z lateral).
"""

from __future__ import annotations

import math

import numpy as np

from .constants import COORDINATES
from .mechanics import kinematics as _kin
from .model import pack
from .rotations import euler_zxy, knee_rotation, rotation_zxy, zxy_from_trig

FREE = np.arange(1, 7)          # indices of the coordinates solved for (flexion is prescribed)
N_COORD = 7


def zxy_matrix(z, x, y):
    """Rz(z) Rx(x) Ry(y) (3,3) for real scalar angles (rad): the shared Z-X-Y element on math scalars,
    an order of magnitude faster than the broadcasting :func:`knee_fmu.rotations.rotation_zxy` per call."""
    return np.array(zxy_from_trig(math.cos(z), math.sin(z), math.cos(x), math.sin(x), math.cos(y), math.sin(y))).reshape(3, 3)


def tibia_rotation(q):
    """R_FT (3,3) of real coordinates q (flexion, adduction, internal_rotation first): Rz(-flexion) Rx(adduction) Ry(rotation)."""
    return zxy_matrix(-float(q[0]), float(q[1]), float(q[2]))


def poses(model, q):
    """Real poses at coordinates q (7,): tibia R (3,3), origin (3,), E (3,3); patella pole (3,) and tilt (rad).

    The tilt is the patella's rotation about -z (femur frame).
    """
    m = pack(model)
    q = np.asarray(q, float)
    R, p, e1, e2, _ = _kin.tibia_pose(q, m.knee_centre)
    pole = _kin.patella_pose(m, float(q[6]))[0]
    E = np.column_stack([(0.0, 0.0, -1.0), e1, e2])      # columns: flexion, adduction, rotation rate axes
    return np.reshape(R, (3, 3)), np.array(p), E, np.array(pole), float(_kin.patella_tilt(m, float(q[6])))


__all__ = ["COORDINATES", "FREE", "N_COORD", "euler_zxy", "knee_rotation", "poses", "rotation_zxy", "tibia_rotation", "zxy_matrix"]
