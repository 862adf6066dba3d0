"""Poses of the tibia and the patella from the coordinates q (femur frame, m, rad), real, with their derivatives.

q (7,): flexion, adduction, internal_rotation (rad), anterior, superior, lateral (m, tibia origin
from the knee centre, femur frame), patella (m, the pole height, femur y). Tibia orientation
R = Rz(-flexion) Rx(adduction) Ry(internal_rotation); its angular velocity is -qdot_flex e_z + qdot_add e1 + qdot_rot e2
(e1 = Rz e_x, e2 = Rz Rx e_y: the columns of the rate matrix E = (-e_z, e1, e2)). The patella's pole rides on a
sagittal circle (centre c, radius r) on its anterior side, x = c_x + sqrt(r^2 - (s - c_y)^2), and tilts
by ratio * asin((c_y - s) / r) about -z. A point fixed in a body moves by dx/dq_j = e_j x (x - p) for the free
rotations and by the unit vector for the translations (:func:`point_motion`).
"""

from __future__ import annotations

import numpy as np

from ..core.jit import njit
from ..core.rotations import zxy_from_trig
from .vector import cross, mat3, rotate, rotate_back

FEMUR, TIBIA, PATELLA = 0, 1, 2     # constants.BODIES order

zxy = njit(zxy_from_trig)


@njit
def tibia_pose(q, knee_centre):
    """R (9-tuple, row-major), p (3-tuple) and the free rotation axes e1 (adduction), e2 (internal rotation) and
    d e2/d adduction at the coordinates q (7,), femur frame."""
    cz, sz = np.cos(-q[0]), np.sin(-q[0])
    cx, sx = np.cos(q[1]), np.sin(q[1])
    cy, sy = np.cos(q[2]), np.sin(q[2])
    R = zxy(cz, sz, cx, sx, cy, sy)
    p = (knee_centre[0] + q[3], knee_centre[1] + q[4], knee_centre[2] + q[5])
    return R, p, (cz, sz, 0.0), (-sz * cx, cz * cx, sx), (sz * sx, -cz * sx, cx)


@njit
def patella_pose(m, s):
    """Patella pole (3-tuple), d pole/ds, d2 pole/ds2, rotation rate w = d(angle)/ds about +z and dw/ds, and the
    cosine and sine of its rotation angle -tilt, at the pole height s (m)."""
    v = s - m.pat_c[1]
    root = np.sqrt(m.pat_r * m.pat_r - v * v)
    pole = (m.pat_c[0] + root, s, m.pat_lat)
    dpole = (-v / root, 1.0, 0.0)
    ddpole = (-m.pat_r * m.pat_r / (root * root * root), 0.0, 0.0)
    tilt = m.pat_ratio * np.arcsin(-v / m.pat_r)
    w = m.pat_ratio / root
    dw = m.pat_ratio * v / (root * root * root)
    return pole, dpole, ddpole, w, dw, np.cos(-tilt), np.sin(-tilt)


@njit
def patella_tilt(m, s):
    """Patella tilt (rad, rotation about -z) at the pole height s (m)."""
    return m.pat_ratio * np.arcsin((m.pat_c[1] - s) / m.pat_r)


@njit
def body_point(body, r, R, p, pole, ct, st):
    """Femur-frame position of the point r (3-tuple) fixed in body (FEMUR, TIBIA, PATELLA)."""
    if body == TIBIA:
        return (p[0] + R[0] * r[0] + R[1] * r[1] + R[2] * r[2], p[1] + R[3] * r[0] + R[4] * r[1] + R[5] * r[2],
                p[2] + R[6] * r[0] + R[7] * r[1] + R[8] * r[2])
    if body == PATELLA:
        return (pole[0] + ct * r[0] - st * r[1], pole[1] + st * r[0] + ct * r[1], pole[2] + r[2])
    return (r[0], r[1], r[2])


@njit
def patella_velocity(x, pole, dpole, w):
    """dx/ds of the femur-frame point x fixed to the patella: dpole + w e_z x (x - pole)."""
    return (dpole[0] - w * (x[1] - pole[1]), dpole[1] + w * (x[0] - pole[0]), dpole[2])


@njit
def point_motion(body, x, p, pole, dpole, ddpole, w, dw, e1, e2, G):
    """dx/dq_j (3, 6) of the femur-frame point x fixed in body into G; returns d2x/ds2 (3-tuple) for a patella point."""
    for i in range(3):
        for j in range(6):
            G[i, j] = 0.0
    if body == TIBIA:
        rx, ry, rz = x[0] - p[0], x[1] - p[1], x[2] - p[2]
        G[0, 0], G[1, 0], G[2, 0] = e1[1] * rz - e1[2] * ry, e1[2] * rx - e1[0] * rz, e1[0] * ry - e1[1] * rx
        G[0, 1], G[1, 1], G[2, 1] = e2[1] * rz - e2[2] * ry, e2[2] * rx - e2[0] * rz, e2[0] * ry - e2[1] * rx
        G[0, 2], G[1, 3], G[2, 4] = 1.0, 1.0, 1.0
    elif body == PATELLA:
        dx, dy = x[0] - pole[0], x[1] - pole[1]
        G[0, 5], G[1, 5], G[2, 5] = dpole[0] - w * dy, dpole[1] + w * dx, dpole[2]
        return (ddpole[0] - dw * dy - w * w * dx, ddpole[1] + dw * dx - w * w * dy, ddpole[2])
    return (0.0, 0.0, 0.0)


@njit
def tibia_point_shift(R, e1, e2, r, j):
    """For free coordinate j (0 adduction, 1 internal rotation, 2-4 translations): its femur-frame axis or unit vector
    e, and dt/dq_j = -R^T v (v = e x r, or e) of a femur-fixed point at r = point - tibia origin seen in the tibia frame."""
    if j < 2:
        e = e1 if j == 0 else e2
        v = cross(e, r)
    else:
        e = (1.0 if j == 2 else 0.0, 1.0 if j == 3 else 0.0, 1.0 if j == 4 else 0.0)
        v = e
    t = rotate_back(R, v)
    return e, (-t[0], -t[1], -t[2])


@njit
def add_tibia_point_force_jacobian(jac, R, e1, e2, r, F, K):
    """Add to jac (6, 6) the derivative of a tibia-fixed point force's generalized force (E^T M, F) with respect to the
    free coordinates adduction, rotation and three translations (columns 0-4; the patella moves no tibia point).

    R tibia orientation (9, row-major), e1/e2 adduction/rotation rate axes, r = point - tibia origin,
    F = R f the force (femur frame), K = df/dt (9, row-major) the force's derivative in the tibia frame with respect to
    the point's tibia-frame position t = R^T r. The axis term d e2/d adduction . M is the caller's (it needs the total M).
    """
    for j in range(5):
        # dt = -R^T v, then df = K dt, dF = R df (+ e x F for a rotation)
        e, dt = tibia_point_shift(R, e1, e2, r, j)
        dFx, dFy, dFz = rotate(R, mat3(K, dt))
        if j < 2:
            eF = cross(e, F)
            dFx, dFy, dFz = dFx + eF[0], dFy + eF[1], dFz + eF[2]
            dMx, dMy, dMz = cross(r, (dFx, dFy, dFz))
        else:
            # dr = -e: dM = -e x F + r x dF
            eF, rF = cross(e, F), cross(r, (dFx, dFy, dFz))
            dMx, dMy, dMz = -eF[0] + rF[0], -eF[1] + rF[1], -eF[2] + rF[2]
        jac[0, j] += e1[0] * dMx + e1[1] * dMy + e1[2] * dMz
        jac[1, j] += e2[0] * dMx + e2[1] * dMy + e2[2] * dMz
        jac[2, j] += dFx
        jac[3, j] += dFy
        jac[4, j] += dFz
