"""Tibiofemoral and patellofemoral kinematics (femur frame, m, rad).

Coordinates q (7,): flexion, adduction, internal_rotation (rad), anterior,
superior, lateral (m, translation of the tibia origin from the knee centre in
the femur frame) and patella (m, the patella's distal pole height, femur y).

Orientation of the tibia in the femur frame, body-fixed Z-X-Y:
R = Rz(-flexion) Rx(adduction) Ry(internal_rotation); for a right knee with z
lateral, flexion is a right-hand rotation about -z, adduction (varus) about
+x and internal rotation about +y.

All functions work on a leading batch axis and on complex arrays, so that
the equilibrium solver can differentiate the residual by the complex step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

COORDINATES = ("flexion", "adduction", "internal_rotation", "anterior", "superior", "lateral", "patella")
FREE = np.arange(1, 7)          # indices of the coordinates solved for (flexion is prescribed)
N_COORD = 7


def _rot(a, i, j):
    """Rotation by a (batched) about the axis completing (i, j): fills one (B,3,3) array."""
    a = np.asarray(a)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3), dtype=np.result_type(a, float))
    k = 3 - i - j
    R[..., k, k] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def rot_x(a):
    return _rot(a, 1, 2)


def rot_y(a):
    return _rot(a, 2, 0)


def rot_z(a):
    return _rot(a, 0, 1)


def rotation_zxy(z, x, y):
    """R = Rz(z) Rx(x) Ry(y) (body-fixed Z-X-Y), batched; a plain (3,3) array for real scalars."""
    if all(isinstance(a, (float, int, np.floating)) for a in (z, x, y)):
        cz, sz, cx, sx, cy, sy = math.cos(z), math.sin(z), math.cos(x), math.sin(x), math.cos(y), math.sin(y)
        return np.array([
            [cz * cy - sz * sx * sy, -sz * cx, cz * sy + sz * sx * cy],
            [sz * cy + cz * sx * sy, cz * cx, sz * sy - cz * sx * cy],
            [-cx * sy, sx, cx * cy],
        ])
    return rot_z(z) @ rot_x(x) @ rot_y(y)


def euler_zxy(R):
    """Angles (z, x, y) of R = Rz(z) Rx(x) Ry(y), rad (real matrices)."""
    x = np.arcsin(np.clip(R[..., 2, 1], -1.0, 1.0))
    y = np.arctan2(-R[..., 2, 0], R[..., 2, 2])
    z = np.arctan2(-R[..., 0, 1], R[..., 1, 1])
    return z, x, y


def cross(a, b):
    """Cross product along the last axis (complex-safe, broadcasting)."""
    a, b = np.broadcast_arrays(a, b)
    out = np.empty(a.shape, dtype=np.result_type(a, b))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def norm(v):
    """Euclidean norm along the last axis, analytic (no abs) so the complex step works."""
    return np.sqrt(np.sum(v * v, axis=-1))


@dataclass(frozen=True)
class Kinematics:
    """Body poses for a batch of coordinate vectors (femur fixed).

    R_FT (B,3,3), p_FT (B,3): tibia orientation and origin in the femur frame.
    E (B,3,3): columns map rotational coordinate rates to angular velocity (femur frame).
    R_FP (B,3,3), p_FP (B,3): patella; dp_FP (B,3) and omega_P (B,3) are the
    derivatives of the pole position and the patella's rotation vector with respect to
    the patella coordinate.
    """

    q: np.ndarray
    R_FT: np.ndarray
    p_FT: np.ndarray
    E: np.ndarray
    R_FP: np.ndarray
    p_FP: np.ndarray
    dp_FP: np.ndarray
    omega_P: np.ndarray

    @property
    def batch(self) -> int:
        return self.q.shape[0]


def patella_path(model, s):
    """Pole position (...,3), tilt (rad) and their derivatives d/ds for the patella coordinate s (m).

    The pole rides on a sagittal circle (centre c, radius R) on its anterior side:
    x = c_x + sqrt(R^2 - (s - c_y)^2), tilt = ratio * asin((c_y - s) / R).
    """
    cx, cy = model.patella_path_centre
    radius = model.patella_path_radius
    v = s - cy
    root = np.sqrt(radius * radius - v * v)
    pole = np.empty(np.shape(s) + (3,), dtype=np.result_type(s, float))
    pole[..., 0], pole[..., 1], pole[..., 2] = cx + root, s, model.patella_lateral
    dpole = np.zeros_like(pole)
    dpole[..., 0], dpole[..., 1] = -v / root, 1.0
    tilt = model.patella_tilt_ratio * np.arcsin(-v / radius)
    dtilt = -model.patella_tilt_ratio / root
    return pole, dpole, tilt, dtilt


def kinematics(model, q) -> Kinematics:
    """Poses of tibia and patella for coordinates q (B,7) or (7,)."""
    q = np.atleast_2d(q)
    flex, add, rot = q[:, 0], q[:, 1], q[:, 2]
    rz = rot_z(-flex)
    rzx = rz @ rot_x(add)
    R_FT = rzx @ rot_y(rot)
    ez = np.zeros((q.shape[0], 3), dtype=q.dtype)
    ez[:, 2] = 1.0
    E = np.stack([-ez, rz[:, :, 0], rzx[:, :, 1]], axis=-1)
    p_FT = model.knee_centre + q[:, 3:6]
    pole, dpole, tilt, dtilt = patella_path(model, q[:, 6])
    R_FP = rot_z(-tilt)
    omega = -ez * dtilt[:, None]
    return Kinematics(q, R_FT, p_FT, E, R_FP, pole, dpole, omega)


def tibia_points(kin, r_T):
    """Femur-frame positions (B,n,3) of tibia-frame points r_T (n,3)."""
    return kin.p_FT[:, None, :] + np.einsum("bij,nj->bni", kin.R_FT, r_T)


def patella_points(kin, r_P):
    """Femur-frame positions (B,n,3) of patella-frame points r_P (n,3)."""
    return kin.p_FP[:, None, :] + np.einsum("bij,nj->bni", kin.R_FP, r_P)


def generalized_forces(kin, tibia=None, patella=None):
    """Generalized forces (B,7) of forces on the tibia and patella.

    tibia: (points (B,n,3), forces (B,n,3)) femur frame; patella likewise.
    Tibia forces give the translational and rotational terms (E^T M about the
    tibia origin); patella forces give the term along the patella coordinate.
    """
    Q = np.zeros((kin.batch, N_COORD), dtype=kin.q.dtype)
    if tibia is not None:
        points, forces = tibia
        f = forces.sum(axis=1)
        m = cross(points - kin.p_FT[:, None, :], forces).sum(axis=1)
        Q[:, 0:3] += np.einsum("bji,bj->bi", kin.E, m)
        Q[:, 3:6] += f
    if patella is not None:
        points, forces = patella
        dp = kin.dp_FP[:, None, :] + cross(kin.omega_P[:, None, :], points - kin.p_FP[:, None, :])
        Q[:, 6] += np.sum(dp * forces, axis=(1, 2))
    return Q


def tibia_wrench(kin, points, forces):
    """Resultant force and moment about the tibia origin, tibia frame, of the first batch row."""
    f = forces[0].sum(axis=0)
    m = cross(points[0] - kin.p_FT[0], forces[0]).sum(axis=0)
    RT = kin.R_FT[0].T
    return np.real(RT @ f), np.real(RT @ m)
