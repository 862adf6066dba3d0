"""Poses of the tibia and the patella from the coordinates q (femur frame, m, rad; complex).

q (7,): flexion, adduction, internal_rotation (rad), anterior, superior, lateral (m, tibia origin
from the knee centre, femur frame), patella (m, the pole height, femur y). Tibia orientation
R = Rz(-flexion) Rx(adduction) Ry(internal_rotation); E (3,3): its columns map the rotational
coordinate rates to the angular velocity (femur frame). The patella's pole rides on a sagittal
circle (centre c, radius r) on its anterior side, x = c_x + sqrt(r^2 - (s - c_y)^2), and tilts
by ratio * asin((c_y - s) / r) about -z. Everything is complex so that the complex step passes.
"""

from __future__ import annotations

import cmath
from typing import NamedTuple

from ..core.jit import njit
from ..core.rotations import zxy_from_trig

FEMUR, TIBIA, PATELLA = 0, 1, 2     # constants.BODIES order

zxy = njit(zxy_from_trig)


class Pose(NamedTuple):
    """Both bodies' poses, femur frame, complex; tuples only (no arrays: passing a Pose costs no reference counts)."""

    R: tuple            # tibia orientation, 9 entries row-major
    p: tuple            # tibia origin
    E: tuple            # angular-rate matrix of the tibia, 9 entries row-major (columns: flexion, adduction, rotation)
    pole: tuple         # patella pole (patella frame origin)
    dpole: tuple        # d(pole)/ds
    omega_z: complex    # patella rotation rate d/ds about +z (omega = -dtilt e_z)
    ct: complex         # cos and sin of the patella rotation angle -tilt about z
    st: complex


@njit
def row3(a, i):
    """Row i of an (n, 3) array as a complex 3-tuple."""
    return (a[i, 0] + 0j, a[i, 1] + 0j, a[i, 2] + 0j)


@njit
def vec3(a):
    """A (3,) array as a complex 3-tuple."""
    return (a[0] + 0j, a[1] + 0j, a[2] + 0j)


@njit
def tibia_pose(q, knee_centre):
    """R (9-tuple, row-major), origin p (3-tuple) and angular-rate matrix E (9-tuple) of the tibia, complex."""
    cz, sz = cmath.cos(-q[0]), cmath.sin(-q[0])
    cx, sx = cmath.cos(q[1]), cmath.sin(q[1])
    cy, sy = cmath.cos(q[2]), cmath.sin(q[2])
    R = zxy(cz, sz, cx, sx, cy, sy)
    # omega = -qdot_flex e_z + qdot_add Rz e_x + qdot_rot Rz Rx e_y
    E = (0j, cz, -sz * cx,
         0j, sz, cz * cx,
         -1.0 + 0j, 0j, sx)
    p = (knee_centre[0] + q[3], knee_centre[1] + q[4], knee_centre[2] + q[5])
    return R, p, E


@njit
def patella_path(s, centre, radius, tilt_ratio, lateral):
    """Pole (3-tuple), d(pole)/ds, tilt (rad) and d(tilt)/ds on the circular path, s = pole height (m)."""
    v = s - centre[1]
    root = cmath.sqrt(radius * radius - v * v)
    pole = (centre[0] + root, s, lateral + 0j)
    dpole = (-v / root, 1.0 + 0j, 0j)
    tilt = tilt_ratio * cmath.asin(-v / radius)
    dtilt = -tilt_ratio / root
    return pole, dpole, tilt, dtilt


@njit
def pose(m, q):
    """Both bodies' poses at coordinates q (7,) complex."""
    R, p, E = tibia_pose(q, m.knee_centre)
    pole, dpole, tilt, dtilt = patella_path(q[6], m.pat_c, m.pat_r, m.pat_ratio, m.pat_lat)
    return Pose(R, p, E, pole, dpole, -dtilt, cmath.cos(-tilt), cmath.sin(-tilt))


@njit
def body_point(ps, body, r):
    """Femur-frame position of the point r (3-tuple) fixed in body (FEMUR, TIBIA, PATELLA)."""
    if body == TIBIA:
        R, p = ps.R, ps.p
        return (p[0] + R[0] * r[0] + R[1] * r[1] + R[2] * r[2],
                p[1] + R[3] * r[0] + R[4] * r[1] + R[5] * r[2],
                p[2] + R[6] * r[0] + R[7] * r[1] + R[8] * r[2])
    if body == PATELLA:
        pl, ct, st = ps.pole, ps.ct, ps.st
        return (pl[0] + ct * r[0] - st * r[1], pl[1] + st * r[0] + ct * r[1], pl[2] + r[2])
    return (r[0] + 0j, r[1] + 0j, r[2] + 0j)


@njit
def patella_rate(ps, x):
    """d(x)/ds of a femur-frame point x fixed to the patella: dpole + omega x (x - pole)."""
    pl, dp, w = ps.pole, ps.dpole, ps.omega_z
    return (dp[0] - w * (x[1] - pl[1]), dp[1] + w * (x[0] - pl[0]), dp[2])


@njit
def add_tibia_point_force_jacobian(jac, R, e1, e2, r, F, K):
    """Add to jac (6, 6) the derivative of a tibia-fixed point force's generalized force (E^T M, F) with respect to the
    free coordinates adduction, rotation and three translations (columns 0-4; the patella moves no tibia point).

    Real arguments: R tibia orientation (9, row-major), e1/e2 adduction/rotation rate axes, r = point - tibia origin,
    F = R f the force (femur frame), K = df/dt (9, row-major) the force's derivative in the tibia frame with respect to
    the point's tibia-frame position t = R^T r. The axis term d e2/d adduction . M is the caller's (it needs the total M).
    """
    rx, ry, rz = r
    Fx, Fy, Fz = F
    for j in range(5):
        if j < 2:
            e = e1 if j == 0 else e2
            vx, vy, vz = e[1] * rz - e[2] * ry, e[2] * rx - e[0] * rz, e[0] * ry - e[1] * rx
        else:
            e = (1.0 if j == 2 else 0.0, 1.0 if j == 3 else 0.0, 1.0 if j == 4 else 0.0)
            vx, vy, vz = e[0], e[1], e[2]
        # dt = -R^T v, then df = K dt, dF = R df (+ e x F for a rotation)
        dtx = -(R[0] * vx + R[3] * vy + R[6] * vz)
        dty = -(R[1] * vx + R[4] * vy + R[7] * vz)
        dtz = -(R[2] * vx + R[5] * vy + R[8] * vz)
        dfx = K[0] * dtx + K[1] * dty + K[2] * dtz
        dfy = K[3] * dtx + K[4] * dty + K[5] * dtz
        dfz = K[6] * dtx + K[7] * dty + K[8] * dtz
        dFx = R[0] * dfx + R[1] * dfy + R[2] * dfz
        dFy = R[3] * dfx + R[4] * dfy + R[5] * dfz
        dFz = R[6] * dfx + R[7] * dfy + R[8] * dfz
        if j < 2:
            dFx += e[1] * Fz - e[2] * Fy
            dFy += e[2] * Fx - e[0] * Fz
            dFz += e[0] * Fy - e[1] * Fx
            dMx, dMy, dMz = ry * dFz - rz * dFy, rz * dFx - rx * dFz, rx * dFy - ry * dFx
        else:
            # dr = -e: dM = -e x F + r x dF
            dMx = -(e[1] * Fz - e[2] * Fy) + ry * dFz - rz * dFy
            dMy = -(e[2] * Fx - e[0] * Fz) + rz * dFx - rx * dFz
            dMz = -(e[0] * Fy - e[1] * Fx) + rx * dFy - ry * dFx
        jac[0, j] += e1[0] * dMx + e1[1] * dMy + e1[2] * dMz
        jac[1, j] += e2[0] * dMx + e2[1] * dMy + e2[2] * dMz
        jac[2, j] += dFx
        jac[3, j] += dFy
        jac[4, j] += dFz
