"""Compiled hot path: the equilibrium residual and its exact Jacobian in one call.

Numba-compiled scalar loops over the same physics as the element functions in
:mod:`knee_fmu.ligaments`, :mod:`knee_fmu.contact` and :mod:`knee_fmu.extensor`
(those stay the readable reference; ``tests/unit/test_fast_residual.py``
checks that both agree to round-off). The Jacobian is the complex step:
one complex evaluation per free coordinate, exact to round-off.

Units and frames as in :mod:`knee_fmu.kinematics` (femur frame, m, rad, N).
"""

from __future__ import annotations

import cmath

import numpy as np
from numba import njit

COMPLEX_STEP = 1e-20
FREE = np.arange(1, 7)


@njit(cache=True)
def _rotation(flex, add, rot):
    """R = Rz(-flex) Rx(add) Ry(rot) and the angular-rate columns E (3,3) each, complex."""
    cz, sz = cmath.cos(-flex), cmath.sin(-flex)
    cx, sx = cmath.cos(add), cmath.sin(add)
    cy, sy = cmath.cos(rot), cmath.sin(rot)
    rz = np.zeros((3, 3), np.complex128)
    rz[0, 0], rz[0, 1], rz[1, 0], rz[1, 1], rz[2, 2] = cz, -sz, sz, cz, 1.0
    rx = np.zeros((3, 3), np.complex128)
    rx[0, 0], rx[1, 1], rx[1, 2], rx[2, 1], rx[2, 2] = 1.0, cx, -sx, sx, cx
    ry = np.zeros((3, 3), np.complex128)
    ry[0, 0], ry[0, 2], ry[1, 1], ry[2, 0], ry[2, 2] = cy, sy, 1.0, -sy, cy
    rzx = rz @ rx
    R = rzx @ ry
    E = np.zeros((3, 3), np.complex128)
    E[2, 0] = -1.0
    for i in range(3):
        E[i, 1] = rz[i, 0]
        E[i, 2] = rzx[i, 1]
    return R, E


@njit(cache=True)
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@njit(cache=True)
def _norm(v):
    return cmath.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


@njit(cache=True)
def _acos(x):
    re = min(max(x.real, -1.0), 1.0)
    return cmath.acos(complex(re, x.imag))


@njit(cache=True)
def _generalized(q, quad_force, load_f, load_m, knee_centre, face_centre, face_area, face_comp, active,
                 plane_normal, plane_offset, k_cart, lig_ob, lig_o, lig_ib, lig_i, lig_k, lig_l0, lig_et,
                 lig_wrap, wrap_c, wrap_r, pat_c, pat_r, pat_ratio, pat_lat, quad_p, quad_f):
    """Generalized forces (7,) complex at coordinates q (7,) complex."""
    R, E = _rotation(q[0], q[1], q[2])
    p_t = np.empty(3, np.complex128)
    for i in range(3):
        p_t[i] = knee_centre[i] + q[3 + i]
    # patella on its circular path
    v = q[6] - pat_c[1]
    root = cmath.sqrt(pat_r * pat_r - v * v)
    pole = np.array([pat_c[0] + root, q[6], pat_lat + 0j])
    dpole = np.array([-v / root, 1.0 + 0j, 0j])
    tilt = pat_ratio * cmath.asin(-v / pat_r)
    omega_z = -(-pat_ratio / root)            # omega = -dtilt e_z
    ct, st = cmath.cos(-tilt), cmath.sin(-tilt)

    force = np.zeros(3, np.complex128)       # on the tibia, femur frame
    moment = np.zeros(3, np.complex128)      # about the tibia origin
    q_patella = 0j

    def body_point(body, r):
        if body == 1:
            return p_t + R @ r.astype(np.complex128)
        if body == 2:
            return pole + np.array([ct * r[0] - st * r[1], st * r[0] + ct * r[1], r[2] + 0j])
        return r.astype(np.complex128)

    n_lig = lig_k.shape[0]
    for b in range(n_lig):
        a = body_point(lig_ob[b], lig_o[b])
        c = body_point(lig_ib[b], lig_i[b])
        next_a = c
        next_c = a
        w = lig_wrap[b]
        if w >= 0:
            ra = a - wrap_c[w]
            rc = c - wrap_c[w]
            da, dc = _norm(ra), _norm(rc)
            ua, uc = ra / da, rc / dc
            cos_ac = ua[0] * uc[0] + ua[1] * uc[1] + ua[2] * uc[2]
            rad = wrap_r[w]
            alpha_a, alpha_c = _acos(rad / da), _acos(rad / dc)
            arc = _acos(cos_ac) - alpha_a - alpha_c
            if arc.real > 0.0:
                length = cmath.sqrt(da * da - rad * rad) + cmath.sqrt(dc * dc - rad * rad) + rad * arc
                wa = uc - cos_ac * ua
                wa = wa / _norm(wa)
                wc = ua - cos_ac * uc
                wc = wc / _norm(wc)
                next_a = wrap_c[w] + rad * (cmath.cos(alpha_a) * ua + cmath.sin(alpha_a) * wa)
                next_c = wrap_c[w] + rad * (cmath.cos(alpha_c) * uc + cmath.sin(alpha_c) * wc)
            else:
                length = _norm(c - a)
        else:
            length = _norm(c - a)
        strain = length / lig_l0[b] - 1.0
        et = lig_et[b]
        if strain.real <= 0.0:
            continue
        elif strain.real < et:
            tension = 0.5 * lig_k[b] / et * strain * strain      # toe region
        else:
            tension = lig_k[b] * (strain - 0.5 * et)             # linear region
        for end in range(2):
            body = lig_ob[b] if end == 0 else lig_ib[b]
            p = a if end == 0 else c
            d = (next_a - a) if end == 0 else (next_c - c)
            f = tension * d / _norm(d)
            if body == 1:
                force += f
                moment += _cross(p - p_t, f)
            elif body == 2:
                rel = p - pole
                dp = dpole + np.array([-omega_z * rel[1], omega_z * rel[0], 0j])
                q_patella += f[0] * dp[0] + f[1] * dp[1] + f[2] * dp[2]

    # elastic-foundation contact on the plateau planes (tibia frame normals n, rotated: R n)
    rn = np.empty((2, 3), np.complex128)
    for ci in range(2):
        for i in range(3):
            rn[ci, i] = R[i, 0] * plane_normal[ci, 0] + R[i, 1] * plane_normal[ci, 1] + R[i, 2] * plane_normal[ci, 2]
    fx, fy, fz, mx, my, mz = 0j, 0j, 0j, 0j, 0j, 0j
    for k in range(active.shape[0]):
        i = active[k]
        ci = face_comp[i]
        rx, ry, rz = face_centre[i, 0] - p_t[0], face_centre[i, 1] - p_t[1], face_centre[i, 2] - p_t[2]
        nx, ny, nz = rn[ci, 0], rn[ci, 1], rn[ci, 2]
        # depth = offset - n . R^T (c - p) = offset - (R n) . (c - p)
        depth = plane_offset[ci] - (nx * rx + ny * ry + nz * rz)
        if depth.real <= 0.0:
            continue
        s = -k_cart * face_area[i] * depth
        gx, gy, gz = s * nx, s * ny, s * nz
        fx += gx
        fy += gy
        fz += gz
        mx += ry * gz - rz * gy
        my += rz * gx - rx * gz
        mz += rx * gy - ry * gx
    force[0] += fx
    force[1] += fy
    force[2] += fz
    moment[0] += mx
    moment[1] += my
    moment[2] += mz

    # vastii on the patella
    pq = body_point(2, quad_p)
    d = quad_f - pq
    f = quad_force * d / _norm(d)
    rel = pq - pole
    dp = dpole + np.array([-omega_z * rel[1], omega_z * rel[0], 0j])
    q_patella += f[0] * dp[0] + f[1] * dp[1] + f[2] * dp[2]

    # external load at the tibia origin, tibia frame
    force += R @ load_f.astype(np.complex128)
    moment += R @ load_m.astype(np.complex128)

    Q = np.zeros(7, np.complex128)
    for k in range(3):
        Q[k] = E[0, k] * moment[0] + E[1, k] * moment[1] + E[2, k] * moment[2]
        Q[3 + k] = force[k]
    Q[6] = q_patella
    return Q


@njit(cache=True)
def _active_faces(q, knee_centre, face_centre, n_medial, plane_normal, plane_offset):
    """Faces whose centre lies below its plateau plane at the real pose q."""
    R, _ = _rotation(q[0] + 0j, q[1] + 0j, q[2] + 0j)
    n_face = face_centre.shape[0]
    out = np.empty(n_face, np.int64)
    count = 0
    for ci in range(2):
        rn = np.empty(3)
        for i in range(3):
            rn[i] = (R[i, 0] * plane_normal[ci, 0] + R[i, 1] * plane_normal[ci, 1] + R[i, 2] * plane_normal[ci, 2]).real
        offset = plane_offset[ci] + rn[0] * (knee_centre[0] + q[3]) + rn[1] * (knee_centre[1] + q[4]) + rn[2] * (knee_centre[2] + q[5])
        lo, hi = (0, n_medial) if ci == 0 else (n_medial, n_face)
        for i in range(lo, hi):
            if offset - (rn[0] * face_centre[i, 0] + rn[1] * face_centre[i, 1] + rn[2] * face_centre[i, 2]) > 0.0:
                out[count] = i
                count += 1
    return out[:count]


@njit(cache=True)
def _residual_jacobian(q, quad_force, load_f, load_m, want_jacobian, knee_centre, face_centre, face_area, face_comp,
                       n_medial, plane_normal, plane_offset, k_cart, lig_ob, lig_o, lig_ib, lig_i, lig_k, lig_l0, lig_et,
                       lig_wrap, wrap_c, wrap_r, pat_c, pat_r, pat_ratio, pat_lat, quad_p, quad_f):
    active = _active_faces(q, knee_centre, face_centre, n_medial, plane_normal, plane_offset)
    residual = np.empty(6)
    jac = np.zeros((6, 6))
    qc = q.astype(np.complex128)
    Q = _generalized(qc, quad_force, load_f, load_m, knee_centre, face_centre, face_area, face_comp, active,
                     plane_normal, plane_offset, k_cart, lig_ob, lig_o, lig_ib, lig_i, lig_k, lig_l0, lig_et,
                     lig_wrap, wrap_c, wrap_r, pat_c, pat_r, pat_ratio, pat_lat, quad_p, quad_f)
    for i in range(6):
        residual[i] = Q[1 + i].real
    if want_jacobian:
        for j in range(6):
            qj = q.astype(np.complex128)
            qj[1 + j] += 1j * COMPLEX_STEP
            Qj = _generalized(qj, quad_force, load_f, load_m, knee_centre, face_centre, face_area, face_comp, active,
                              plane_normal, plane_offset, k_cart, lig_ob, lig_o, lig_ib, lig_i, lig_k, lig_l0, lig_et,
                              lig_wrap, wrap_c, wrap_r, pat_c, pat_r, pat_ratio, pat_lat, quad_p, quad_f)
            for i in range(6):
                jac[i, j] = Qj[1 + i].imag / COMPLEX_STEP
    return residual, jac


def _packed(model):
    """The model's arrays in the kernel's argument order (cached on the frozen model)."""
    cached = model.__dict__.get("_fast_args")
    if cached is None:
        f64 = np.ascontiguousarray
        cached = (
            f64(model.knee_centre, float), f64(model.face_centre, float), f64(model.face_area, float),
            f64(model.face_compartment, np.int64), model.n_medial_faces, f64(model.plane_normal, float),
            f64(model.plane_offset, float), float(model.cartilage_stiffness),
            f64(model.lig_origin_body, np.int64), f64(model.lig_origin, float),
            f64(model.lig_insertion_body, np.int64), f64(model.lig_insertion, float),
            f64(model.ligament_stiffness, float), f64(model.ligament_slack_length, float),
            f64(model.lig_transition_strain, float), f64(model.lig_wrap, np.int64),
            f64(model.wrap_centre.reshape(-1, 3), float), f64(model.wrap_radius, float),
            f64(model.patella_path_centre, float), float(model.patella_path_radius), float(model.patella_tilt_ratio),
            float(model.patella_lateral), f64(model.quad_patella_point, float), f64(model.quad_femur_point, float),
        )
        object.__setattr__(model, "_fast_args", cached)
    return cached


def residual_and_jacobian(model, q, quadriceps_force, load_force, load_moment, jacobian=True):
    """Residual (6,) over the free coordinates (N, N.m) and, if asked, its exact Jacobian (6,6)."""
    return _residual_jacobian(np.asarray(q, float), float(quadriceps_force), np.asarray(load_force, float),
                              np.asarray(load_moment, float), jacobian, *_packed(model))
