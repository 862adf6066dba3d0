"""The generalized-force map: one loop per element type calling the laws, residual and Jacobian.

Q (7,) are the generalized forces of all elements on the coordinates q (kinematics order);
the residual is Q over the free coordinates q[1:7] (N.m for adduction and internal rotation,
N for the translations and the patella). Two forms of the same map: :func:`generalized`, complex, whose complex step
(:func:`jacobian`, one complex evaluation per free coordinate, exact to round-off) is the reference; and
:func:`evaluate`, the solver's pass, real, with the analytic Jacobian (equal to the complex step to round-off,
tests/unit/test_solver_kernel.py): a new element goes into both. Given non-empty record buffers, the
real parts of the per-element results go into them, columns named below. (No boolean switches
are passed between kernels: a constant True/False would compile a specialization per value.
The element functions take tuples and scalars, never the packed model: passing arrays to a
function costs reference counting on each, which the hot loop here does not pay.)
"""

from __future__ import annotations

import numpy as np

from ..core.jit import njit
from .contact import (
    CAND_O,
    N_MOMENTS,
    SD_H,
    SD_HU,
    SD_HW,
    SD_IX,
    SD_IZ,
    SD_U,
    SD_W,
    cell_coefficients,
    cell_curvature,
    cell_height,
    cell_jet,
    contact_faces,
    face_depth,
    face_energy,
    face_force,
    plane_area_moments,
    plane_contact_closed,
    plane_faces_moments,
    plane_normals,
    surface_face,
    surface_faces_data,
    to_tibia,
)
from .extensor import quadriceps_energy, quadriceps_patella_arm
from .kinematics import FEMUR, PATELLA, TIBIA, add_tibia_point_force_jacobian, patella_rate, pose, row3, tibia_pose, vec3, zxy
from .ligaments import blankevoort_force, bundle_energy, bundle_path, pull_direction, sphere_wrap
from .loads import tibia_load
from .meniscus import N_MEN_REC, REC_AREA, REC_COP_X, REC_FACES, REC_FORCE, REC_PEAK, meniscus_contact, meniscus_energy, meniscus_jacobian
from .vector import cross, dot, sub

COMPLEX_STEP = 1e-20
NO_MOMENTS = np.zeros((0, N_MOMENTS))   # generalized() from Python: no area moments, the per-face loop

# per-bundle record (n_lig, N_LIG_COLS)
LIG_LENGTH, LIG_STRAIN, LIG_TENSION = 0, 1, 2
LIG_FLEXION_ARM = 3     # flexion generalized force per newton of tension (tibia end), m
LIG_PATELLA_ARM = 4     # patella generalized force per newton of tension (patellar bundles), 1
N_LIG_COLS = 5
# per-compartment record (2, N_CON_COLS), tibia frame
CON_FORCE = 0           # N, normal force magnitude
CON_COP_X, CON_COP_Y, CON_COP_Z = 1, 2, 3   # N.m, force-weighted centre of pressure on the tibial surface (divide by CON_FORCE)
CON_AREA = 4            # m2, loaded area
CON_PEAK = 5            # Pa, peak pressure
CON_FACES = 6           # faces in contact
CON_MENISCUS = 7        # N, the meniscal rims' part of CON_FORCE (mechanics.meniscus; 0 without menisci)
N_CON_COLS = 8
# misc record (N_MISC,), femur frame, about the tibia origin
MISC_FORCE = 0          # 3: force of the knee structures (ligaments + contact) on the tibia, N
MISC_MOMENT = 3         # 3: their moment, N.m
MISC_QUAD_ARM = 6       # vastii generalized force on the patella per newton
MISC_CONTACT_FORCE = 7  # 3: contact force on the tibia, N
MISC_CONTACT_MOMENT = 10  # 3: contact moment, N.m
N_MISC = 13


@njit
def record_face(out_con, ci, fn, px, py, pz, area, pressure):
    """Add one loaded face to compartment ci's record: normal force fn (N) at the tibia-frame point p (m)
    on the tibial surface, its area (m2) and pressure (Pa)."""
    out_con[ci, CON_FORCE] += fn
    out_con[ci, CON_COP_X] += fn * px
    out_con[ci, CON_COP_Y] += fn * py
    out_con[ci, CON_COP_Z] += fn * pz
    out_con[ci, CON_AREA] += area
    out_con[ci, CON_PEAK] = max(out_con[ci, CON_PEAK], pressure)
    out_con[ci, CON_FACES] += 1.0


@njit
def plane_contact(m, R, pt, active, record, out_con):
    """Force and moment (femur frame, about the tibia origin pt) of the faces ``active`` on the tibia, plateau planes;
    records into out_con when ``record``."""
    rn0, rn1 = plane_normals(R, m.plane_normal)
    fx, fy, fz, mx, my, mz = 0j, 0j, 0j, 0j, 0j, 0j
    for k in range(active.shape[0]):
        i = active[k]
        ci = m.face_comp[i]
        n_F = rn0 if ci == 0 else rn1
        depth, rx, ry, rz = face_depth(m.plane_offset[ci], n_F, (m.face_centre[i, 0], m.face_centre[i, 1], m.face_centre[i, 2]), pt)
        if depth.real <= 0.0:
            continue
        # the femur pushes the tibia away: -f (R n)
        s = -face_force(m.k_cart, m.face_area[i], depth)
        gx, gy, gz = s * n_F[0], s * n_F[1], s * n_F[2]
        if record:
            # face centre in the tibia frame, moved onto the plane
            ctx = R[0] * rx + R[3] * ry + R[6] * rz
            cty = R[1] * rx + R[4] * ry + R[7] * rz
            ctz = R[2] * rx + R[5] * ry + R[8] * rz
            fn = -s.real
            record_face(out_con, ci, fn, ctx.real + depth.real * m.plane_normal[ci, 0],
                        cty.real + depth.real * m.plane_normal[ci, 1], ctz.real + depth.real * m.plane_normal[ci, 2],
                        m.face_area[i], m.k_cart * depth.real)
        fx += gx
        fy += gy
        fz += gz
        mx += ry * gz - rz * gy
        my += rz * gx - rx * gz
        mz += rx * gy - ry * gx
    return fx, fy, fz, mx, my, mz


@njit
def surface_contact(m, R, pt, active, record, out_con):
    """As :func:`plane_contact` on the height field: the force on the tibia at the face centre t (tibia frame) is
    k A d grad_t d (mechanics.contact); force and moment are summed in the tibia frame and rotated once."""
    fx, fy, fz, mx, my, mz = 0j, 0j, 0j, 0j, 0j, 0j
    for k in range(active.shape[0]):
        i = active[k]
        ci = m.face_comp[i]
        t = to_tibia(R, m.face_centre[i, 0] - pt[0], m.face_centre[i, 1] - pt[1], m.face_centre[i, 2] - pt[2])
        ok, depth, ddx, ddy, ddz = surface_face(m.surf_h, ci, m.surf_origin[ci, 0], m.surf_origin[ci, 1], m.surf_step,
                                                m.surf_bound[ci, 4], t)
        if not ok or depth.real <= 0.0:
            continue
        s = face_force(m.k_cart, m.face_area[i], depth)
        # the femur pushes the tibia along -normal: + k A d grad d (tibia frame)
        gx, gy, gz = s * ddx, s * ddy, s * ddz
        if record:
            # face centre moved onto the surface along the normal (|grad d| = 1 on a flat field)
            fn = s.real
            record_face(out_con, ci, fn, t[0].real - depth.real * ddx.real, t[1].real - depth.real * ddy.real,
                        t[2].real - depth.real * ddz.real, m.face_area[i], m.k_cart * depth.real)
        fx += gx
        fy += gy
        fz += gz
        mx += t[1] * gz - t[2] * gy
        my += t[2] * gx - t[0] * gz
        mz += t[0] * gy - t[1] * gx
    # tibia frame -> femur frame (the moment about the tibia origin rotates as a vector)
    return (R[0] * fx + R[1] * fy + R[2] * fz, R[3] * fx + R[4] * fy + R[5] * fz, R[6] * fx + R[7] * fy + R[8] * fz,
            R[0] * mx + R[1] * my + R[2] * mz, R[3] * mx + R[4] * my + R[5] * mz, R[6] * mx + R[7] * my + R[8] * mz)


@njit
def add_meniscus_records(out_con, out_men):
    """Add the meniscal rims' per-compartment records (mechanics.meniscus REC_*) to the contact records."""
    for ci in range(2):
        out_con[ci, CON_FORCE] += out_men[ci, REC_FORCE]
        for k in range(3):
            out_con[ci, CON_COP_X + k] += out_men[ci, REC_COP_X + k]
        out_con[ci, CON_AREA] += out_men[ci, REC_AREA]
        out_con[ci, CON_PEAK] = max(out_con[ci, CON_PEAK], out_men[ci, REC_PEAK])
        out_con[ci, CON_FACES] += out_men[ci, REC_FACES]
        out_con[ci, CON_MENISCUS] = out_men[ci, REC_FORCE]


@njit
def generalized(m, d, q, quad_force, load_f, load_m, active, moments, out_lig, out_con, out_misc):
    """Generalized forces (7,) complex at coordinates q (7,) complex; faces ``active`` are evaluated (on the planes, given
    their area moments (2, N_MOMENTS), contact.plane_area_moments, in closed form unless recording; else pass an empty
    (0, N_MOMENTS) array).

    Records into out_lig (n_lig, N_LIG_COLS), out_con (2, N_CON_COLS), out_misc (N_MISC,) (zeroed
    by the caller) unless they are empty.
    """
    record = out_lig.shape[0] > 0
    ps = pose(m, q)
    R, pt, E = ps.R, ps.p, ps.E
    fx, fy, fz, mx, my, mz = 0j, 0j, 0j, 0j, 0j, 0j     # on the tibia (femur frame), about its origin
    q_patella = 0j

    # ligament bundles
    for b in range(m.lig_k.shape[0]):
        w = m.lig_wrap[b]
        centre = (m.wrap_c[w, 0] + 0j, m.wrap_c[w, 1] + 0j, m.wrap_c[w, 2] + 0j) if w >= 0 else (0j, 0j, 0j)
        radius = m.wrap_r[w] if w >= 0 else 1.0
        a, c, length, next_a, next_c = bundle_path(
            ps, m.lig_ob[b], (m.lig_o[b, 0] + 0j, m.lig_o[b, 1] + 0j, m.lig_o[b, 2] + 0j),
            m.lig_ib[b], (m.lig_i[b, 0] + 0j, m.lig_i[b, 1] + 0j, m.lig_i[b, 2] + 0j), w >= 0, centre, radius)
        strain = length / m.lig_l0[b] - 1.0
        tension = blankevoort_force(strain, m.lig_k[b], m.lig_et[b])
        if record:
            out_lig[b, LIG_LENGTH], out_lig[b, LIG_STRAIN], out_lig[b, LIG_TENSION] = length.real, strain.real, tension.real
            out_lig[b, LIG_FLEXION_ARM], out_lig[b, LIG_PATELLA_ARM] = 0.0, 0.0
        elif strain.real <= 0.0:
            continue
        for end in range(2):
            body = m.lig_ob[b] if end == 0 else m.lig_ib[b]
            x = a if end == 0 else c
            u = pull_direction(a, next_a) if end == 0 else pull_direction(c, next_c)
            if body == TIBIA:
                mu = cross(sub(x, pt), u)
                fx += tension * u[0]
                fy += tension * u[1]
                fz += tension * u[2]
                mx += tension * mu[0]
                my += tension * mu[1]
                mz += tension * mu[2]
                if record:
                    out_lig[b, LIG_FLEXION_ARM] = (E[0] * mu[0] + E[3] * mu[1] + E[6] * mu[2]).real
            elif body == PATELLA:
                h = dot(u, patella_rate(ps, x))
                q_patella += tension * h
                if record:
                    out_lig[b, LIG_PATELLA_ARM] = h.real
    lfx, lfy, lfz, lmx, lmy, lmz = fx, fy, fz, mx, my, mz

    # elastic-foundation contact on the tibial surface
    if m.surf_kind == 1:
        fx, fy, fz, mx, my, mz = surface_contact(m, R, pt, active, record, out_con)
    elif moments.shape[0] > 0 and not record:
        fx, fy, fz, mx, my, mz = plane_contact_closed(m, d, R, pt, moments)
    else:
        fx, fy, fz, mx, my, mz = plane_contact(m, R, pt, active, record, out_con)
    # --- meniscal rims (mechanics.meniscus; nothing when the model has none) ---
    out_men = np.zeros((2, N_MEN_REC)) if record else np.empty((0, N_MEN_REC))
    nfx, nfy, nfz, nmx, nmy, nmz = meniscus_contact(m, d, R, pt, q[0], record, out_men)
    fx, fy, fz, mx, my, mz = fx + nfx, fy + nfy, fz + nfz, mx + nmx, my + nmy, mz + nmz
    if record:
        add_meniscus_records(out_con, out_men)
    # --- end of the meniscal rims ---
    force = (lfx + fx, lfy + fy, lfz + fz)
    moment = (lmx + mx, lmy + my, lmz + mz)
    if record:
        for i in range(3):
            out_misc[MISC_FORCE + i] = force[i].real
            out_misc[MISC_MOMENT + i] = moment[i].real
        out_misc[MISC_CONTACT_FORCE], out_misc[MISC_CONTACT_FORCE + 1], out_misc[MISC_CONTACT_FORCE + 2] = fx.real, fy.real, fz.real
        out_misc[MISC_CONTACT_MOMENT], out_misc[MISC_CONTACT_MOMENT + 1], out_misc[MISC_CONTACT_MOMENT + 2] = mx.real, my.real, mz.real

    # vastii on the patella
    hq = quadriceps_patella_arm(ps, vec3(m.quad_p), vec3(m.quad_f))
    q_patella += quad_force * hq
    if record:
        out_misc[MISC_QUAD_ARM] = hq.real

    # external load at the tibia origin
    load_force, load_moment = tibia_load(R, load_f, load_m)
    force = (force[0] + load_force[0], force[1] + load_force[1], force[2] + load_force[2])
    moment = (moment[0] + load_moment[0], moment[1] + load_moment[1], moment[2] + load_moment[2])

    Q = np.empty(7, np.complex128)
    for k in range(3):
        Q[k] = E[k] * moment[0] + E[3 + k] * moment[1] + E[6 + k] * moment[2]
        Q[3 + k] = force[k]
    Q[6] = q_patella
    return Q


@njit
def residual_records(m, d, q, quad_force, load_f, load_m):
    """Residual (6,) at q (7,) float, the element records (ligaments, contact, misc) and the faces in contact there,
    by the complex form (generalized(), the per-face loop): the reference of :func:`evaluate`."""
    active = contact_faces(m, d, q)
    out_lig, out_con, out_misc = np.zeros((m.lig_k.shape[0], N_LIG_COLS)), np.zeros((2, N_CON_COLS)), np.zeros(N_MISC)
    Q = generalized(m, d, q.astype(np.complex128), quad_force, load_f, load_m, active, np.zeros((0, N_MOMENTS)), out_lig, out_con, out_misc)
    residual = np.empty(6)
    for i in range(6):
        residual[i] = Q[1 + i].real
    return residual, out_lig, out_con, out_misc, active


@njit
def jacobian(m, d, q, quad_force, load_f, load_m, active):
    """Jacobian (6,6) of the residual at q (7,) float, d(residual_i)/d(q[1 + j]) by the complex step,
    with the faces ``active`` (those in contact at q)."""
    no_lig, no_con, no_misc = np.empty((0, N_LIG_COLS)), np.empty((0, N_CON_COLS)), np.empty(0)
    jac = np.zeros((6, 6))
    # on the height field the contact part is analytic (surface_contact_jacobian), one real pass over the faces;
    # on the planes it is in closed form from the area moments of the faces
    faces = active[:0] if m.surf_kind == 1 else active
    moments = np.zeros((0, N_MOMENTS)) if m.surf_kind == 1 else plane_area_moments(m, d, active)
    for j in range(6):
        qj = q.astype(np.complex128)
        qj[1 + j] += 1j * COMPLEX_STEP
        Qj = generalized(m, d, qj, quad_force, load_f, load_m, faces, moments, no_lig, no_con, no_misc)
        for i in range(6):
            jac[i, j] = Qj[1 + i].imag / COMPLEX_STEP
    if m.surf_kind == 1:
        surface_contact_jacobian(m, q, active, jac)
    return jac


@njit
def surface_contact_jacobian(m, q, active, jac):
    """Add the height-field contact's part of d(residual)/d(q[1:7]) at the real pose q (7,) to jac (6,6), analytic.

    Per face: r = c - p, t = R^T r, tibia-frame force f = k A d grad d with d/dt f = k A (grad d grad d^T + d H),
    H = cosine [[h_xx, 0, h_xz], [0, 0, 0], [h_xz, 0, h_zz]]; dR/dq_j = [e_j]x R (e_j column j of E), so
    dt/dq_j = -R^T (e_j x r) (rotations), -R^T u_k (translations); F = R f, M = r x F, Q = (E^T M, F).
    The same numbers as the complex step of :func:`surface_contact`, in one real pass instead of six complex ones."""
    Rc, pc, Ec = tibia_pose(q.astype(np.complex128), m.knee_centre)
    R = (Rc[0].real, Rc[1].real, Rc[2].real, Rc[3].real, Rc[4].real, Rc[5].real, Rc[6].real, Rc[7].real, Rc[8].real)
    e1 = (Ec[1].real, Ec[4].real, Ec[7].real)       # adduction rate axis (femur frame)
    e2 = (Ec[2].real, Ec[5].real, Ec[8].real)       # internal-rotation rate axis
    inv = 1.0 / m.surf_step
    mcx, mcy, mcz = 0.0, 0.0, 0.0
    for k in range(active.shape[0]):
        i = active[k]
        ci = m.face_comp[i]
        rx, ry, rz = m.face_centre[i, 0] - pc[0].real, m.face_centre[i, 1] - pc[1].real, m.face_centre[i, 2] - pc[2].real
        tx, ty, tz = R[0] * rx + R[3] * ry + R[6] * rz, R[1] * rx + R[4] * ry + R[7] * rz, R[2] * rx + R[5] * ry + R[8] * rz
        gu, gw = (tx - m.surf_origin[ci, 0]) * inv, (tz - m.surf_origin[ci, 1]) * inv
        ix, iz = int(np.floor(gu)), int(np.floor(gw))
        if ix < 0 or iz < 0 or ix >= m.surf_h.shape[1] or iz >= m.surf_h.shape[2] or not np.isfinite(m.surf_h[ci, ix, iz, 0]):
            continue
        h, hu, hw, huu, huw, hww = cell_jet(cell_coefficients(m.surf_h, ci, ix, iz), gu - ix, gw - iz)
        cs = m.surf_bound[ci, 4]
        dep = cs * (h - ty)
        if dep <= 0.0:
            continue
        gx, gy, gz = cs * hu * inv, -cs, cs * hw * inv
        ka = m.k_cart * m.face_area[i]
        hxx, hxz, hzz = cs * huu * inv * inv, cs * huw * inv * inv, cs * hww * inv * inv
        # K = d f / d t, symmetric
        k00, k01, k02 = ka * (gx * gx + dep * hxx), ka * gx * gy, ka * (gx * gz + dep * hxz)
        k11, k12, k22 = ka * gy * gy, ka * gy * gz, ka * (gz * gz + dep * hzz)
        s = ka * dep
        fx_t, fy_t, fz_t = s * gx, s * gy, s * gz
        Fx = R[0] * fx_t + R[1] * fy_t + R[2] * fz_t
        Fy = R[3] * fx_t + R[4] * fy_t + R[5] * fz_t
        Fz = R[6] * fx_t + R[7] * fy_t + R[8] * fz_t
        mcx += ry * Fz - rz * Fy
        mcy += rz * Fx - rx * Fz
        mcz += rx * Fy - ry * Fx
        add_tibia_point_force_jacobian(jac, R, e1, e2, (rx, ry, rz), (Fx, Fy, Fz), (k00, k01, k02, k01, k11, k12, k02, k12, k22))
    # the rotation axis depends on the adduction: d e2 / d(adduction) . M_contact (e1 does not)
    cz, sz = np.cos(-q[0]), np.sin(-q[0])
    cx, sx = np.cos(q[1]), np.sin(q[1])
    jac[1, 0] += sz * sx * mcx - cz * sx * mcy + cx * mcz


@njit
def residual_jacobian(m, d, q, quad_force, load_f, load_m, want_jacobian):
    """Residual (6,), Jacobian (6,6) (zeros unless ``want_jacobian``) and the element records at q (7,): the solver's
    pass (:func:`evaluate`, analytic Jacobian; :func:`jacobian` is its complex-step reference)."""
    active, moments = faces_and_moments(m, d, q)
    out_lig, out_con, out_misc = np.zeros((m.lig_k.shape[0], N_LIG_COLS)), np.zeros((2, N_CON_COLS)), np.zeros(N_MISC)
    residual, jac = evaluate(m, d, q, quad_force, load_f, load_m, active, moments, want_jacobian, out_lig, out_con, out_misc)
    return residual, jac, out_lig, out_con, out_misc


@njit
def element_results(m, d, q, quad_force):
    """The element records (ligaments, contact, misc) at coordinates q (7,) float, no external load."""
    active = contact_faces(m, d, q)
    out_lig, out_con, out_misc = np.zeros((m.lig_k.shape[0], N_LIG_COLS)), np.zeros((2, N_CON_COLS)), np.zeros(N_MISC)
    generalized(m, d, q.astype(np.complex128), quad_force, np.zeros(3), np.zeros(3), active, np.zeros((0, N_MOMENTS)), out_lig, out_con, out_misc)
    return out_lig, out_con, out_misc


@njit
def bundle_of(m, ps, b):
    """Path of bundle b at the pose (see ligaments.bundle_path), for the callers outside the hot loop."""
    w = m.lig_wrap[b]
    centre = row3(m.wrap_c, w) if w >= 0 else (0j, 0j, 0j)
    radius = m.wrap_r[w] if w >= 0 else 1.0
    return bundle_path(ps, m.lig_ob[b], row3(m.lig_o, b), m.lig_ib[b], row3(m.lig_i, b), w >= 0, centre, radius)


@njit
def bundle_lengths(m, qs):
    """Path lengths (n_q, n_lig) in m of every bundle at each row of coordinates qs (n_q, 7) float."""
    out = np.empty((qs.shape[0], m.lig_k.shape[0]))
    for r in range(qs.shape[0]):
        q = qs[r]
        R, p = real_tibia_pose(q, m.knee_centre)[:2]
        pole, ct, st = real_patella(m, q[6])[0], real_patella(m, q[6])[5], real_patella(m, q[6])[6]
        for b in range(m.lig_k.shape[0]):
            # real arithmetic; the sphere wrap (complex kernels) only for the bundles that have one
            x1 = real_point(m.lig_ob[b], (m.lig_o[b, 0], m.lig_o[b, 1], m.lig_o[b, 2]), R, p, pole, ct, st)
            x2 = real_point(m.lig_ib[b], (m.lig_i[b, 0], m.lig_i[b, 1], m.lig_i[b, 2]), R, p, pole, ct, st)
            d0, d1, d2 = x2[0] - x1[0], x2[1] - x1[1], x2[2] - x1[2]
            length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            w = m.lig_wrap[b]
            if w >= 0:
                wraps, wrapped = sphere_wrap((x1[0] + 0j, x1[1] + 0j, x1[2] + 0j), (x2[0] + 0j, x2[1] + 0j, x2[2] + 0j),
                                             (m.wrap_c[w, 0] + 0j, m.wrap_c[w, 1] + 0j, m.wrap_c[w, 2] + 0j), m.wrap_r[w])[:2]
                if wraps:
                    length = wrapped.real
            out[r, b] = length
    return out


@njit
def potential_energy(m, d, q, quad_force):
    """Energies (J) at coordinates q (7,) complex: bundles, contact faces, vastii (force constant).

    Their sum V gives the generalized forces of these elements as Q = -dV/dq (the external load,
    fixed in the tibia frame, has no potential).
    """
    ps = pose(m, q)
    v_lig = 0j
    for b in range(m.lig_k.shape[0]):
        v_lig += bundle_energy(bundle_of(m, ps, b)[2], m.lig_l0[b], m.lig_k[b], m.lig_et[b])
    rn = plane_normals(ps.R, m.plane_normal)
    v_con = 0j
    for i in range(m.face_area.shape[0]):
        ci = m.face_comp[i]
        if m.surf_kind == 1:
            c = row3(m.face_centre, i)
            t = to_tibia(ps.R, c[0] - ps.p[0], c[1] - ps.p[1], c[2] - ps.p[2])
            ok, depth = surface_face(m.surf_h, ci, m.surf_origin[ci, 0], m.surf_origin[ci, 1], m.surf_step, m.surf_bound[ci, 4], t)[:2]
            if not ok:
                continue
        else:
            depth = face_depth(m.plane_offset[ci], rn[ci], row3(m.face_centre, i), ps.p)[0]
        if depth.real > 0.0:
            v_con += face_energy(m.k_cart, m.face_area[i], depth)
    v_con += meniscus_energy(m, d, ps.R, ps.p, q[0])     # meniscal rims (0 without menisci)
    return v_lig, v_con, quadriceps_energy(ps, vec3(m.quad_p), vec3(m.quad_f), quad_force)


# ---------------------------------------------------------------------------------------------------------------
# The solver's pass: residual and analytic Jacobian in real arithmetic, one pass (no complex step).
#
# Every element acts on the tibia by forces f at tibia points x (F += f, M += (x - p) x f, femur frame) or on the
# patella coordinate (Q_p += f . dx/ds). Their derivatives over the free coordinates j (adduction, internal rotation,
# three translations, patella) are accumulated as dF (3, 6), dM (3, 6), dQp (6,); then J = (E^T dM + dE^T M, dF, dQp)
# where only the internal-rotation axis e2 depends on a free coordinate (the adduction). A tibia point moves by
# dx/dq_j = e_j x (x - p) for the rotations (axes e1, e2: columns of E) and by the unit vector for the translations.
# A bundle's end forces are T u at each end (u: unit along the path); straight, d(T u_1)/dX_2 = K =
# T' u u^T + (T / L)(I - u u^T) (T' = dT/dL); on a wrapped path the 3x3 blocks come from a complex step of the
# end forces in the moving ends' coordinates (3 evaluations of the wrap per moving end). Must equal the complex step
# of generalized() (tests/unit/test_analytic_jacobian.py): a new element goes into both.


@njit
def tension_slope(strain, stiffness, transition_strain):
    """dT/de (N per unit strain) of the Blankevoort law at a real strain e (0 when slack)."""
    if strain <= 0.0:
        return 0.0
    if strain < transition_strain:
        return stiffness / transition_strain * strain
    return stiffness


@njit
def real_tibia_pose(q, knee_centre):
    """R (9-tuple), p (3-tuple) and the free rotation axes e1 (adduction), e2 (internal rotation) and d e2/d adduction
    at the real coordinates q (7,), femur frame."""
    cz, sz = np.cos(-q[0]), np.sin(-q[0])
    cx, sx = np.cos(q[1]), np.sin(q[1])
    cy, sy = np.cos(q[2]), np.sin(q[2])
    R = zxy(cz, sz, cx, sx, cy, sy)
    p = (knee_centre[0] + q[3], knee_centre[1] + q[4], knee_centre[2] + q[5])
    return R, p, (cz, sz, 0.0), (-sz * cx, cz * cx, sx), (sz * sx, -cz * sx, cx)


@njit
def real_patella(m, s):
    """Patella pole (3-tuple), d pole/ds, d2 pole/ds2, rotation rate w = d(angle)/ds about +z and dw/ds, and the
    cosine and sine of its rotation angle, at the real pole height s (m); as kinematics.patella_path."""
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
def real_point(body, r, R, p, pole, ct, st):
    """Femur-frame position of the point r (3-tuple) fixed in body, real pose."""
    if body == TIBIA:
        return (p[0] + R[0] * r[0] + R[1] * r[1] + R[2] * r[2], p[1] + R[3] * r[0] + R[4] * r[1] + R[5] * r[2],
                p[2] + R[6] * r[0] + R[7] * r[1] + R[8] * r[2])
    if body == PATELLA:
        return (pole[0] + ct * r[0] - st * r[1], pole[1] + st * r[0] + ct * r[1], pole[2] + r[2])
    return (r[0], r[1], r[2])


@njit
def patella_velocity(x, pole, dpole, w):
    """dx/ds of the femur-frame point x fixed to the patella (kinematics.patella_rate, real)."""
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
def wrapped_end_forces(x1, x2, centre, radius, l0, stiffness, et):
    """Whether a bundle from x1 to x2 (complex 3-tuples) wraps the sphere (else the straight path: the caller's
    formula), its length, the end forces T u_1, T u_2 and the unit pull directions u_1, u_2 (complex 3-tuples)."""
    wraps, length, next1, next2 = sphere_wrap(x1, x2, centre, radius)
    if not wraps:
        return False, length, (0j, 0j, 0j), (0j, 0j, 0j), (0j, 0j, 0j), (0j, 0j, 0j)
    tension = blankevoort_force(length / l0 - 1.0, stiffness, et)
    u1, u2 = pull_direction(x1, next1), pull_direction(x2, next2)
    return (wraps, length, (tension * u1[0], tension * u1[1], tension * u1[2]), (tension * u2[0], tension * u2[1], tension * u2[2]),
            u1, u2)


@njit
def apply_end(body, x, f, df, G, dh, p, want, acc, dF, dM, dQp):
    """Add the force f (3-tuple) at the end x of body, with df/dq (3, 6), to the sums acc (F 0:3, M 3:6, Q_p 6) and
    their derivatives; G = dx/dq (point_motion), dh = d2x/ds2 for a patella end."""
    if body == TIBIA:
        rx, ry, rz = x[0] - p[0], x[1] - p[1], x[2] - p[2]
        acc[0] += f[0]
        acc[1] += f[1]
        acc[2] += f[2]
        acc[3] += ry * f[2] - rz * f[1]
        acc[4] += rz * f[0] - rx * f[2]
        acc[5] += rx * f[1] - ry * f[0]
        if want:
            for j in range(6):
                d0, d1, d2 = df[0, j], df[1, j], df[2, j]
                dF[0, j] += d0
                dF[1, j] += d1
                dF[2, j] += d2
                # d(x - p) = dx for the rotations, 0 for the translations
                a0, a1, a2 = (G[0, j], G[1, j], G[2, j]) if j < 2 else (0.0, 0.0, 0.0)
                dM[0, j] += a1 * f[2] - a2 * f[1] + ry * d2 - rz * d1
                dM[1, j] += a2 * f[0] - a0 * f[2] + rz * d0 - rx * d2
                dM[2, j] += a0 * f[1] - a1 * f[0] + rx * d1 - ry * d0
    elif body == PATELLA:
        h0, h1, h2 = G[0, 5], G[1, 5], G[2, 5]
        acc[6] += f[0] * h0 + f[1] * h1 + f[2] * h2
        if want:
            for j in range(6):
                dQp[j] += df[0, j] * h0 + df[1, j] * h1 + df[2, j] * h2
            dQp[5] += f[0] * dh[0] + f[1] * dh[1] + f[2] * dh[2]


@njit
def block_times(A, G, out, sign):
    """out (3, 6) += sign * A (3, 3) @ G (3, 6)."""
    for i in range(3):
        for j in range(6):
            out[i, j] += sign * (A[i, 0] * G[0, j] + A[i, 1] * G[1, j] + A[i, 2] * G[2, j])


@njit
def evaluate(m, d, q, quad_force, load_f, load_m, active, moments, want_jacobian, out_lig, out_con, out_misc):
    """Residual (6,) at the real coordinates q (7,) and, if ``want_jacobian``, its Jacobian (6, 6) d r_i / d q[1 + j]
    (else zeros), analytic, in one real pass; ``active`` the faces in contact at q with (planes) their area moments
    (contact.plane_area_moments). The same residual and records as generalized() (to round-off): records into
    out_lig, out_con, out_misc (zeroed by the caller) unless they are empty."""
    record = out_lig.shape[0] > 0
    R, p, e1, e2, de2 = real_tibia_pose(q, m.knee_centre)
    pole, dpole, ddpole, w, dw, ct, st = real_patella(m, q[6])
    want = want_jacobian
    acc = np.zeros(7)                   # F (3), M (3) on the tibia about p, femur frame; Q_p
    dF, dM, dQp = np.zeros((3, 6)), np.zeros((3, 6)), np.zeros(6)
    G1, G2 = np.zeros((3, 6)), np.zeros((3, 6))
    df1, df2 = np.zeros((3, 6)), np.zeros((3, 6))
    K = np.zeros((3, 3))

    # ligament bundles
    for b in range(m.lig_k.shape[0]):
        ob, ib = m.lig_ob[b], m.lig_ib[b]
        x1 = real_point(ob, (m.lig_o[b, 0], m.lig_o[b, 1], m.lig_o[b, 2]), R, p, pole, ct, st)
        x2 = real_point(ib, (m.lig_i[b, 0], m.lig_i[b, 1], m.lig_i[b, 2]), R, p, pole, ct, st)
        l0, kb, et = m.lig_l0[b], m.lig_k[b], m.lig_et[b]
        d0, d1, d2 = x2[0] - x1[0], x2[1] - x1[1], x2[2] - x1[2]
        length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        wg = m.lig_wrap[b]
        wraps = False
        if wg >= 0:
            centre = (m.wrap_c[wg, 0] + 0j, m.wrap_c[wg, 1] + 0j, m.wrap_c[wg, 2] + 0j)
            x1c, x2c = (x1[0] + 0j, x1[1] + 0j, x1[2] + 0j), (x2[0] + 0j, x2[1] + 0j, x2[2] + 0j)
            wraps, wl, f1c, f2c, u1c, u2c = wrapped_end_forces(x1c, x2c, centre, m.wrap_r[wg], l0, kb, et)
            if wraps:
                length = wl.real
        strain = length / l0 - 1.0
        if record:
            # per bundle: length, strain, tension and the generalized-force arms per newton (tibia end: flexion,
            # E[:, 0] . ((x - p) x u) = -((x - p) x u)_z; patella end: u . dx/ds)
            if wraps:
                ua, ub = (u1c[0].real, u1c[1].real, u1c[2].real), (u2c[0].real, u2c[1].real, u2c[2].real)
            else:
                ua = (d0 / length, d1 / length, d2 / length)
                ub = (-ua[0], -ua[1], -ua[2])
            out_lig[b, LIG_LENGTH], out_lig[b, LIG_STRAIN] = length, strain
            out_lig[b, LIG_TENSION] = blankevoort_force(strain, kb, et)
            out_lig[b, LIG_FLEXION_ARM], out_lig[b, LIG_PATELLA_ARM] = 0.0, 0.0
            for end in range(2):
                body, x, u = (ob, x1, ua) if end == 0 else (ib, x2, ub)
                if body == TIBIA:
                    out_lig[b, LIG_FLEXION_ARM] = -((x[0] - p[0]) * u[1] - (x[1] - p[1]) * u[0])
                elif body == PATELLA:
                    v = patella_velocity(x, pole, dpole, w)
                    out_lig[b, LIG_PATELLA_ARM] = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
        if strain <= 0.0:
            continue
        # the end motions (a patella end's rate dx/ds is needed for the residual too)
        dh1 = point_motion(ob, x1, p, pole, dpole, ddpole, w, dw, e1, e2, G1)
        dh2 = point_motion(ib, x2, p, pole, dpole, ddpole, w, dw, e1, e2, G2)
        if wraps:
            f1 = (f1c[0].real, f1c[1].real, f1c[2].real)
            f2 = (f2c[0].real, f2c[1].real, f2c[2].real)
            if want:
                for i in range(3):
                    for j in range(6):
                        df1[i, j] = 0.0
                        df2[i, j] = 0.0
                for end in range(2):
                    if (ob if end == 0 else ib) == FEMUR:
                        continue
                    Gm = G1 if end == 0 else G2
                    for k in range(3):
                        y1, y2 = x1c, x2c
                        if end == 0:
                            y1 = (x1c[0] + (1j * COMPLEX_STEP if k == 0 else 0j), x1c[1] + (1j * COMPLEX_STEP if k == 1 else 0j),
                                  x1c[2] + (1j * COMPLEX_STEP if k == 2 else 0j))
                        else:
                            y2 = (x2c[0] + (1j * COMPLEX_STEP if k == 0 else 0j), x2c[1] + (1j * COMPLEX_STEP if k == 1 else 0j),
                                  x2c[2] + (1j * COMPLEX_STEP if k == 2 else 0j))
                        g1, g2 = wrapped_end_forces(y1, y2, centre, m.wrap_r[wg], l0, kb, et)[2:4]
                        for i in range(3):
                            # column k of d f_e' / d x_end, times row k of d x_end / dq
                            a1, a2 = g1[i].imag / COMPLEX_STEP, g2[i].imag / COMPLEX_STEP
                            for j in range(6):
                                df1[i, j] += a1 * Gm[k, j]
                                df2[i, j] += a2 * Gm[k, j]
        else:
            u0, u1, u2 = d0 / length, d1 / length, d2 / length
            tension = blankevoort_force(strain, kb, et)
            f1 = (tension * u0, tension * u1, tension * u2)
            f2 = (-f1[0], -f1[1], -f1[2])
            if want:
                slope = tension_slope(strain, kb, et) / l0
                tl = tension / length
                u = (u0, u1, u2)
                for i in range(3):
                    for k in range(3):
                        K[i, k] = (slope - tl) * u[i] * u[k] + (tl if i == k else 0.0)
                # f1 = T u: d f1 = K (dx2 - dx1); f2 = -f1
                for i in range(3):
                    for j in range(6):
                        df1[i, j] = 0.0
                block_times(K, G2, df1, 1.0)
                block_times(K, G1, df1, -1.0)
                for i in range(3):
                    for j in range(6):
                        df2[i, j] = -df1[i, j]
        apply_end(ob, x1, f1, df1, G1, dh1, p, want, acc, dF, dM, dQp)
        apply_end(ib, x2, f2, df2, G2, dh2, p, want, acc, dF, dM, dQp)

    # elastic-foundation contact on the tibial surface
    lig_sum = (acc[0], acc[1], acc[2], acc[3], acc[4], acc[5])
    if m.surf_kind == 1:
        surface_contact_real(m, R, p, e1, e2, active, moments, want, acc, dF, dM, out_con)
    else:
        plane_contact_real(m, d, R, p, e1, e2, moments, want, acc, dF, dM)
        if record:
            plane_records(m, R, p, active, out_con)
    # --- meniscal rims (mechanics.meniscus; nothing when the model has none) ---
    jac_men = np.zeros((6, 6))
    if m.men_on != 0:
        Rc = (R[0] + 0j, R[1] + 0j, R[2] + 0j, R[3] + 0j, R[4] + 0j, R[5] + 0j, R[6] + 0j, R[7] + 0j, R[8] + 0j)
        out_men = np.zeros((2, N_MEN_REC)) if record else np.empty((0, N_MEN_REC))
        men = meniscus_contact(m, d, Rc, (p[0] + 0j, p[1] + 0j, p[2] + 0j), q[0] + 0j, record, out_men)
        for i in range(6):
            acc[i] += men[i].real
        if record:
            add_meniscus_records(out_con, out_men)
        if want:
            meniscus_jacobian(m, d, q, jac_men)
            # meniscus_jacobian includes d e2/d adduction . M of the rims, which the total's term below adds again
            jac_men[1, 0] -= de2[0] * men[3].real + de2[1] * men[4].real + de2[2] * men[5].real
    # --- end of the meniscal rims ---
    if record:
        for i in range(6):
            out_misc[MISC_FORCE + i] = acc[i]       # MISC_MOMENT follows MISC_FORCE
            out_misc[MISC_CONTACT_FORCE + i] = acc[i] - lig_sum[i]

    # vastii on the patella: Q_p += F_q u . h, u towards the femoral point
    xq = real_point(PATELLA, (m.quad_p[0], m.quad_p[1], m.quad_p[2]), R, p, pole, ct, st)
    dhq = point_motion(PATELLA, xq, p, pole, dpole, ddpole, w, dw, e1, e2, G1)
    v0, v1, v2 = m.quad_f[0] - xq[0], m.quad_f[1] - xq[1], m.quad_f[2] - xq[2]
    lq = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    v0, v1, v2 = v0 / lq, v1 / lq, v2 / lq
    h0, h1, h2 = G1[0, 5], G1[1, 5], G1[2, 5]
    uh = v0 * h0 + v1 * h1 + v2 * h2
    acc[6] += quad_force * uh
    if record:
        out_misc[MISC_QUAD_ARM] = uh
    if want:
        dQp[5] += quad_force * (-(h0 * h0 + h1 * h1 + h2 * h2 - uh * uh) / lq + v0 * dhq[0] + v1 * dhq[1] + v2 * dhq[2])

    # external load at the tibia origin, fixed in the tibia frame: F = R f, M = R m, rotating with the tibia
    lf = (R[0] * load_f[0] + R[1] * load_f[1] + R[2] * load_f[2], R[3] * load_f[0] + R[4] * load_f[1] + R[5] * load_f[2],
          R[6] * load_f[0] + R[7] * load_f[1] + R[8] * load_f[2])
    lm = (R[0] * load_m[0] + R[1] * load_m[1] + R[2] * load_m[2], R[3] * load_m[0] + R[4] * load_m[1] + R[5] * load_m[2],
          R[6] * load_m[0] + R[7] * load_m[1] + R[8] * load_m[2])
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

    r = np.empty(6)
    r[0] = e1[0] * acc[3] + e1[1] * acc[4] + e1[2] * acc[5]
    r[1] = e2[0] * acc[3] + e2[1] * acc[4] + e2[2] * acc[5]
    r[2], r[3], r[4], r[5] = acc[0], acc[1], acc[2], acc[6]
    jac = np.zeros((6, 6))
    if want:
        for j in range(6):
            jac[0, j] = e1[0] * dM[0, j] + e1[1] * dM[1, j] + e1[2] * dM[2, j]
            jac[1, j] = e2[0] * dM[0, j] + e2[1] * dM[1, j] + e2[2] * dM[2, j]
            jac[2, j], jac[3, j], jac[4, j], jac[5, j] = dF[0, j], dF[1, j], dF[2, j], dQp[j]
        jac[1, 0] += de2[0] * acc[3] + de2[1] * acc[4] + de2[2] * acc[5]
        jac += jac_men
    return r, jac


@njit
def plane_contact_real(m, d, R, p, e1, e2, S, want, acc, dF, dM):
    """contact.plane_contact_closed in real arithmetic with its derivatives: n = R n_t turns with the tibia
    (dn = e_j x n), p moves with the translations; sums into acc (F, M about p) and dF, dM (see evaluate)."""
    for ci in range(2):
        if S[ci, 0] == 0.0:
            continue
        nt = m.plane_normal[ci]
        n = (R[0] * nt[0] + R[1] * nt[1] + R[2] * nt[2], R[3] * nt[0] + R[4] * nt[1] + R[5] * nt[2],
             R[6] * nt[0] + R[7] * nt[1] + R[8] * nt[2])
        b = (p[0] - d.cand_ref[ci, CAND_O], p[1] - d.cand_ref[ci, CAND_O + 1], p[2] - d.cand_ref[ci, CAND_O + 2])
        beta = m.plane_offset[ci] + n[0] * b[0] + n[1] * b[1] + n[2] * b[2]
        s1 = (S[ci, 1], S[ci, 2], S[ci, 3])
        total = beta * S[ci, 0] - (n[0] * s1[0] + n[1] * s1[1] + n[2] * s1[2])
        W = (beta * s1[0] - (S[ci, 4] * n[0] + S[ci, 5] * n[1] + S[ci, 6] * n[2]),
             beta * s1[1] - (S[ci, 5] * n[0] + S[ci, 7] * n[1] + S[ci, 8] * n[2]),
             beta * s1[2] - (S[ci, 6] * n[0] + S[ci, 8] * n[1] + S[ci, 9] * n[2]))
        k = -m.k_cart
        F = (k * total * n[0], k * total * n[1], k * total * n[2])
        acc[0] += F[0]
        acc[1] += F[1]
        acc[2] += F[2]
        # M = k W x n - b x F
        acc[3] += k * (W[1] * n[2] - W[2] * n[1]) - (b[1] * F[2] - b[2] * F[1])
        acc[4] += k * (W[2] * n[0] - W[0] * n[2]) - (b[2] * F[0] - b[0] * F[2])
        acc[5] += k * (W[0] * n[1] - W[1] * n[0]) - (b[0] * F[1] - b[1] * F[0])
        if not want:
            continue
        for j in range(5):
            if j < 2:
                a = e1 if j == 0 else e2
                dn = (a[1] * n[2] - a[2] * n[1], a[2] * n[0] - a[0] * n[2], a[0] * n[1] - a[1] * n[0])
                db = (0.0, 0.0, 0.0)
            else:
                dn = (0.0, 0.0, 0.0)
                db = (1.0 if j == 2 else 0.0, 1.0 if j == 3 else 0.0, 1.0 if j == 4 else 0.0)
            dbeta = dn[0] * b[0] + dn[1] * b[1] + dn[2] * b[2] + n[0] * db[0] + n[1] * db[1] + n[2] * db[2]
            dtotal = dbeta * S[ci, 0] - (dn[0] * s1[0] + dn[1] * s1[1] + dn[2] * s1[2])
            dW = (dbeta * s1[0] - (S[ci, 4] * dn[0] + S[ci, 5] * dn[1] + S[ci, 6] * dn[2]),
                  dbeta * s1[1] - (S[ci, 5] * dn[0] + S[ci, 7] * dn[1] + S[ci, 8] * dn[2]),
                  dbeta * s1[2] - (S[ci, 6] * dn[0] + S[ci, 8] * dn[1] + S[ci, 9] * dn[2]))
            dFc = (k * (dtotal * n[0] + total * dn[0]), k * (dtotal * n[1] + total * dn[1]), k * (dtotal * n[2] + total * dn[2]))
            dF[0, j] += dFc[0]
            dF[1, j] += dFc[1]
            dF[2, j] += dFc[2]
            dM[0, j] += (k * (dW[1] * n[2] - dW[2] * n[1] + W[1] * dn[2] - W[2] * dn[1])
                         - (db[1] * F[2] - db[2] * F[1]) - (b[1] * dFc[2] - b[2] * dFc[1]))
            dM[1, j] += (k * (dW[2] * n[0] - dW[0] * n[2] + W[2] * dn[0] - W[0] * dn[2])
                         - (db[2] * F[0] - db[0] * F[2]) - (b[2] * dFc[0] - b[0] * dFc[2]))
            dM[2, j] += (k * (dW[0] * n[1] - dW[1] * n[0] + W[0] * dn[1] - W[1] * dn[0])
                         - (db[0] * F[1] - db[1] * F[0]) - (b[0] * dFc[1] - b[1] * dFc[0]))


@njit
def plane_records(m, R, p, active, out_con):
    """The plateau planes' per-compartment records (as plane_contact) of the faces ``active``, real pose (R, p)."""
    for ci in range(2):
        nt = m.plane_normal[ci]
        n0 = R[0] * nt[0] + R[1] * nt[1] + R[2] * nt[2]
        n1 = R[3] * nt[0] + R[4] * nt[1] + R[5] * nt[2]
        n2 = R[6] * nt[0] + R[7] * nt[1] + R[8] * nt[2]
        for k in range(active.shape[0]):
            i = active[k]
            if m.face_comp[i] != ci:
                continue
            rx, ry, rz = m.face_centre[i, 0] - p[0], m.face_centre[i, 1] - p[1], m.face_centre[i, 2] - p[2]
            depth = m.plane_offset[ci] - (n0 * rx + n1 * ry + n2 * rz)
            if depth <= 0.0:
                continue
            # face centre in the tibia frame, moved onto the plane
            ctx = R[0] * rx + R[3] * ry + R[6] * rz
            cty = R[1] * rx + R[4] * ry + R[7] * rz
            ctz = R[2] * rx + R[5] * ry + R[8] * rz
            record_face(out_con, ci, m.k_cart * m.face_area[i] * depth, ctx + depth * nt[0], cty + depth * nt[1], ctz + depth * nt[2],
                        m.face_area[i], m.k_cart * depth)


@njit
def surface_contact_real(m, R, p, e1, e2, active, data, want, acc, dF, dM, out_con):
    """The height-field contact (as surface_contact) in real arithmetic with its derivatives (as
    surface_contact_jacobian, without the axis term, which evaluate adds for the total moment); sums into acc, dF, dM;
    records into out_con unless it is empty. ``data``: the faces' rows of contact.surface_faces_data at this pose (the
    interpolation is not repeated) or, if it has another length, none (each face is evaluated here).

    Summed in the tibia frame and rotated once. Face i at t_i = R^T (c_i - p) carries f_i = k A d g (g = grad d) with
    stiffness K_i = df_i/dt_i = k A (g g^T + d Hess d); a pose change (tibia-frame rotation w, translation v) moves it
    by dt_i = -w x t_i - v, so with the sums Ks = sum K_i, A = sum K_i [t_i]x, P = sum t_i f_i^T,
    C = sum [t_i]x K_i [t_i]x: dF_t = A w - Ks v, dM_t = (tr P I - P + C) w + ([F_t]x + A^T) v (F_t = sum f_i,
    M_t = sum t_i x f_i, about p); in the femur frame F = R F_t, M = R M_t, and a rotation e_j adds e_j x F, e_j x M."""
    inv = 1.0 / m.surf_step
    record = out_con.shape[0] > 0
    Fx_t, Fy_t, Fz_t, Mx_t, My_t, Mz_t = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    ks00, ks01, ks02, ks11, ks12, ks22 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    A = np.zeros((3, 3))
    P = np.zeros((3, 3))
    c00, c01, c02, c11, c12, c22 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    given = data.shape[0] == active.shape[0] and data.shape[1] > SD_IZ
    for k in range(active.shape[0]):
        i = active[k]
        ci = m.face_comp[i]
        if given:
            row = data[k]
            tx, ty, tz, u, w = row[0], row[1], row[2], row[SD_U], row[SD_W]
            h, hu, hw, ix, iz = row[SD_H], row[SD_HU], row[SD_HW], int(row[SD_IX]), int(row[SD_IZ])
        else:
            rx, ry, rz = m.face_centre[i, 0] - p[0], m.face_centre[i, 1] - p[1], m.face_centre[i, 2] - p[2]
            tx, ty, tz = R[0] * rx + R[3] * ry + R[6] * rz, R[1] * rx + R[4] * ry + R[7] * rz, R[2] * rx + R[5] * ry + R[8] * rz
            gu, gw = (tx - m.surf_origin[ci, 0]) * inv, (tz - m.surf_origin[ci, 1]) * inv
            ix, iz = int(np.floor(gu)), int(np.floor(gw))
            if ix < 0 or iz < 0 or ix >= m.surf_h.shape[1] or iz >= m.surf_h.shape[2] or not np.isfinite(m.surf_h[ci, ix, iz, 0]):
                continue
            u, w = gu - ix, gw - iz
            h, hu, hw = cell_height(cell_coefficients(m.surf_h, ci, ix, iz), u, w)
        cs = m.surf_bound[ci, 4]
        huu, huw, hww = 0.0, 0.0, 0.0
        if want:
            huu, huw, hww = cell_curvature(cell_coefficients(m.surf_h, ci, ix, iz), u, w)
        dep = cs * (h - ty)
        if dep <= 0.0:
            continue
        gx, gy, gz = cs * hu * inv, -cs, cs * hw * inv
        ka = m.k_cart * m.face_area[i]
        s = ka * dep
        fx, fy, fz = s * gx, s * gy, s * gz
        Fx_t += fx
        Fy_t += fy
        Fz_t += fz
        Mx_t += ty * fz - tz * fy
        My_t += tz * fx - tx * fz
        Mz_t += tx * fy - ty * fx
        if record:
            # face centre moved onto the surface along the normal
            record_face(out_con, ci, s, tx - dep * gx, ty - dep * gy, tz - dep * gz, m.face_area[i], m.k_cart * dep)
        if not want:
            continue
        hxx, hxz, hzz = cs * huu * inv * inv, cs * huw * inv * inv, cs * hww * inv * inv
        k00, k01, k02 = ka * (gx * gx + dep * hxx), ka * gx * gy, ka * (gx * gz + dep * hxz)
        k11, k12, k22 = ka * gy * gy, ka * gy * gz, ka * (gz * gz + dep * hzz)
        ks00 += k00
        ks01 += k01
        ks02 += k02
        ks11 += k11
        ks12 += k12
        ks22 += k22
        # B = K [t]x, [t]x = ((0, -tz, ty), (tz, 0, -tx), (-ty, tx, 0))
        b00, b01, b02 = k01 * tz - k02 * ty, k02 * tx - k00 * tz, k00 * ty - k01 * tx
        b10, b11, b12 = k11 * tz - k12 * ty, k12 * tx - k01 * tz, k01 * ty - k11 * tx
        b20, b21, b22 = k12 * tz - k22 * ty, k22 * tx - k02 * tz, k02 * ty - k12 * tx
        A[0, 0] += b00
        A[0, 1] += b01
        A[0, 2] += b02
        A[1, 0] += b10
        A[1, 1] += b11
        A[1, 2] += b12
        A[2, 0] += b20
        A[2, 1] += b21
        A[2, 2] += b22
        # [t]x B (symmetric)
        c00 += ty * b20 - tz * b10
        c01 += ty * b21 - tz * b11
        c02 += ty * b22 - tz * b12
        c11 += tz * b01 - tx * b21
        c12 += tz * b02 - tx * b22
        c22 += tx * b12 - ty * b02
        P[0, 0] += tx * fx
        P[0, 1] += tx * fy
        P[0, 2] += tx * fz
        P[1, 0] += ty * fx
        P[1, 1] += ty * fy
        P[1, 2] += ty * fz
        P[2, 0] += tz * fx
        P[2, 1] += tz * fy
        P[2, 2] += tz * fz
    Fx = R[0] * Fx_t + R[1] * Fy_t + R[2] * Fz_t
    Fy = R[3] * Fx_t + R[4] * Fy_t + R[5] * Fz_t
    Fz = R[6] * Fx_t + R[7] * Fy_t + R[8] * Fz_t
    Mx = R[0] * Mx_t + R[1] * My_t + R[2] * Mz_t
    My = R[3] * Mx_t + R[4] * My_t + R[5] * Mz_t
    Mz = R[6] * Mx_t + R[7] * My_t + R[8] * Mz_t
    acc[0] += Fx
    acc[1] += Fy
    acc[2] += Fz
    acc[3] += Mx
    acc[4] += My
    acc[5] += Mz
    if not want:
        return
    trace = P[0, 0] + P[1, 1] + P[2, 2]
    for j in range(5):
        # the motion in the tibia frame: w = R^T e_j (rotations), v = R^T e_(j-2) (translations, row j - 2 of R)
        if j < 2:
            e = e1 if j == 0 else e2
            w0, w1, w2 = R[0] * e[0] + R[3] * e[1] + R[6] * e[2], R[1] * e[0] + R[4] * e[1] + R[7] * e[2], R[2] * e[0] + R[5] * e[1] + R[8] * e[2]
            a0 = A[0, 0] * w0 + A[0, 1] * w1 + A[0, 2] * w2
            a1 = A[1, 0] * w0 + A[1, 1] * w1 + A[1, 2] * w2
            a2 = A[2, 0] * w0 + A[2, 1] * w1 + A[2, 2] * w2
            m0 = (trace - P[0, 0] + c00) * w0 + (c01 - P[0, 1]) * w1 + (c02 - P[0, 2]) * w2
            m1 = (c01 - P[1, 0]) * w0 + (trace - P[1, 1] + c11) * w1 + (c12 - P[1, 2]) * w2
            m2 = (c02 - P[2, 0]) * w0 + (c12 - P[2, 1]) * w1 + (trace - P[2, 2] + c22) * w2
        else:
            v0, v1, v2 = R[3 * (j - 2)], R[3 * (j - 2) + 1], R[3 * (j - 2) + 2]
            a0 = -(ks00 * v0 + ks01 * v1 + ks02 * v2)
            a1 = -(ks01 * v0 + ks11 * v1 + ks12 * v2)
            a2 = -(ks02 * v0 + ks12 * v1 + ks22 * v2)
            m0 = (Fy_t * v2 - Fz_t * v1) + A[0, 0] * v0 + A[1, 0] * v1 + A[2, 0] * v2
            m1 = (Fz_t * v0 - Fx_t * v2) + A[0, 1] * v0 + A[1, 1] * v1 + A[2, 1] * v2
            m2 = (Fx_t * v1 - Fy_t * v0) + A[0, 2] * v0 + A[1, 2] * v1 + A[2, 2] * v2
        dFx = R[0] * a0 + R[1] * a1 + R[2] * a2
        dFy = R[3] * a0 + R[4] * a1 + R[5] * a2
        dFz = R[6] * a0 + R[7] * a1 + R[8] * a2
        dMx = R[0] * m0 + R[1] * m1 + R[2] * m2
        dMy = R[3] * m0 + R[4] * m1 + R[5] * m2
        dMz = R[6] * m0 + R[7] * m1 + R[8] * m2
        if j < 2:
            dFx += e[1] * Fz - e[2] * Fy
            dFy += e[2] * Fx - e[0] * Fz
            dFz += e[0] * Fy - e[1] * Fx
            dMx += e[1] * Mz - e[2] * My
            dMy += e[2] * Mx - e[0] * Mz
            dMz += e[0] * My - e[1] * Mx
        dF[0, j] += dFx
        dF[1, j] += dFy
        dF[2, j] += dFz
        dM[0, j] += dMx
        dM[1, j] += dMy
        dM[2, j] += dMz


@njit
def faces_and_moments(m, d, q):
    """The faces in contact at the real q (7,) and (planes) their area moments (2, N_MOMENTS) or (height field) their
    interpolations there (contact.surface_faces_data rows, which evaluate takes as its ``moments``)."""
    if m.surf_kind == 1:
        return surface_faces_data(m, d, q)
    return plane_faces_moments(m, d, q)
