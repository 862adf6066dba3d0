"""The generalized-force map: one loop per element type calling the elements, residual and analytic Jacobian.

Q (7,) are the generalized forces of all elements on the coordinates q (kinematics order); the residual is Q over the
free coordinates q[1:7] (N.m for adduction and internal rotation, N for the translations and the patella). Each element
lives in its module and computes its force, its stiffness and its energy in real arithmetic: ligament bundles
(mechanics.ligaments), the tibial surface (mechanics.contact: planes or height field), the meniscal rims
(mechanics.meniscus), the vastii (mechanics.extensor) and the external load (mechanics.loads); the poses and the point
motions are mechanics.kinematics. :func:`evaluate` is the solver's pass (as MuJoCo's mj_passive: a loop per element
type summing into the tibia's force and moment and their derivatives); the complex step of the same map is the
tests' oracle (tests/oracle/complex_oracle.py). Given non-empty record buffers, the per-element results go into them
(columns in mechanics.records). (No boolean switches are passed between kernels as compile-time constants: a
constant True/False would compile a specialization per value. The element functions take tuples and scalars where
they can: passing arrays to a function costs reference counting on each.)

Every element acts on the tibia by forces f at tibia points x (F += f, M += (x - p) x f, femur frame) or on the
patella coordinate (Q_p += f . dx/ds). Their derivatives over the free coordinates j (adduction, internal rotation,
three translations, patella) are accumulated as dF (3, 6), dM (3, 6), dQp (6,); then J = (E^T dM + dE^T M, dF, dQp)
where only the internal-rotation axis e2 depends on a free coordinate (the adduction). A point fixed in a body moves
by dx/dq_j (mechanics.kinematics.point_motion).
"""

from __future__ import annotations

import numpy as np

from ..core.jit import njit
from .contact import contact_energy, plane_contact, plane_faces_moments, surface_contact, surface_faces_data
from .extensor import vastii, vastii_energy
from .kinematics import PATELLA, TIBIA, patella_pose, patella_velocity, point_motion, tibia_pose
from .ligaments import blankevoort_force, bundle_path, bundle_stiffness, bundles_energy
from .ligaments import bundle_lengths as lengths_at
from .loads import tibia_load
from .meniscus import N_MEN_REC, REC_AREA, REC_COP_X, REC_FACES, REC_FORCE, REC_PEAK, meniscus_contact, meniscus_energy
from .records import (  # noqa: F401  (the record columns, re-exported for the API modules)
    CON_AREA,
    CON_COP_X,
    CON_COP_Y,
    CON_COP_Z,
    CON_FACES,
    CON_FORCE,
    CON_MENISCUS,
    CON_PEAK,
    LIG_FLEXION_ARM,
    LIG_LENGTH,
    LIG_PATELLA_ARM,
    LIG_STRAIN,
    LIG_TENSION,
    MISC_CONTACT_FORCE,
    MISC_CONTACT_MOMENT,
    MISC_FORCE,
    MISC_MOMENT,
    MISC_QUAD_ARM,
    N_CON_COLS,
    N_LIG_COLS,
    N_MISC,
)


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
def block_times(A, G, out, sign):
    """out (3, 6) += sign * A (3, 3) @ G (3, 6)."""
    for i in range(3):
        for j in range(6):
            out[i, j] += sign * (A[i, 0] * G[0, j] + A[i, 1] * G[1, j] + A[i, 2] * G[2, j])


@njit
def faces_and_moments(m, d, q):
    """The faces in contact at the real q (7,) and (planes) their area moments (2, N_MOMENTS) or (height field) their
    interpolations there (contact.surface_faces_data rows, which evaluate takes as its ``moments``)."""
    if m.surf_kind == 1:
        return surface_faces_data(m, d, q)
    return plane_faces_moments(m, d, q)


@njit
def ligament_forces(m, R, p, e1, e2, pole, dpole, ddpole, w, dw, ct, st, want, acc, dF, dM, dQp, out_lig):
    """The bundles' loop: each bundle's end forces T u_e (mechanics.ligaments.bundle_path) added to the sums acc (F 0:3,
    M 3:6 on the tibia about p, Q_p 6) and, if ``want``, their derivatives dF, dM, dQp through the path's stiffness
    (bundle_stiffness) and the ends' motions; records into out_lig unless empty.

    The ends' sums are written here, not in a helper taking the seven arrays: where such a call is not inlined it costs
    their reference counts (residual_jacobian from Python: 13.9 -> 12.1 us on the default model; the FMU's warm step,
    compiled in one piece, did not change)."""
    record = out_lig.shape[0] > 0
    G = np.zeros((2, 3, 6))       # dx_e / dq per end (point_motion)
    df = np.zeros((2, 3, 6))      # d f_e / dq per end
    Kb = np.zeros((6, 6))
    for b in range(m.lig_k.shape[0]):
        ob, ib = m.lig_ob[b], m.lig_ib[b]
        s = m.lig_wrap[b]       # its wrap sphere (w is the patella's rotation rate)
        geometry = (ob, (m.lig_o[b, 0], m.lig_o[b, 1], m.lig_o[b, 2]), ib, (m.lig_i[b, 0], m.lig_i[b, 1], m.lig_i[b, 2]), s >= 0,
                    (m.wrap_c[s, 0], m.wrap_c[s, 1], m.wrap_c[s, 2]) if s >= 0 else (0.0, 0.0, 0.0), m.wrap_r[s] if s >= 0 else 1.0)
        law = (m.lig_l0[b], m.lig_k[b], m.lig_et[b])
        x1, x2, length, wraps, u1, u2 = bundle_path(geometry, R, p, pole, ct, st)
        strain = length / law[0] - 1.0
        tension = blankevoort_force(strain, law[1], law[2])
        if record:
            # per bundle: length, strain, tension and the generalized-force arms per newton (tibia end: flexion,
            # E[:, 0] . ((x - p) x u) = -((x - p) x u)_z; patella end: u . dx/ds)
            out_lig[b, LIG_LENGTH], out_lig[b, LIG_STRAIN], out_lig[b, LIG_TENSION] = length, strain, tension
            out_lig[b, LIG_FLEXION_ARM], out_lig[b, LIG_PATELLA_ARM] = 0.0, 0.0
            for end in range(2):
                body, x, u = (ob, x1, u1) if end == 0 else (ib, x2, u2)
                if body == TIBIA:
                    out_lig[b, LIG_FLEXION_ARM] = -((x[0] - p[0]) * u[1] - (x[1] - p[1]) * u[0])
                elif body == PATELLA:
                    v = patella_velocity(x, pole, dpole, w)
                    out_lig[b, LIG_PATELLA_ARM] = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
        if strain <= 0.0:
            continue
        # the end motions (a patella end's rate dx/ds is needed for the residual too)
        dh1 = point_motion(ob, x1, p, pole, dpole, ddpole, w, dw, e1, e2, G[0])
        dh2 = point_motion(ib, x2, p, pole, dpole, ddpole, w, dw, e1, e2, G[1])
        if want:
            # d f_e = K_e1 dx1 + K_e2 dx2
            bundle_stiffness(geometry, law, x1, x2, length, wraps, u1, u2, tension, Kb)
            for i in range(3):
                for j in range(6):
                    a1, a2 = 0.0, 0.0
                    for k in range(3):
                        a1 += Kb[i, k] * G[0, k, j] + Kb[i, 3 + k] * G[1, k, j]
                        a2 += Kb[3 + i, k] * G[0, k, j] + Kb[3 + i, 3 + k] * G[1, k, j]
                    df[0, i, j], df[1, i, j] = a1, a2
        for e in range(2):
            # the force f = T u_e at the end x of body, with df/dq, into the sums
            body, x, u, dh = (ob, x1, u1, dh1) if e == 0 else (ib, x2, u2, dh2)
            f = (tension * u[0], tension * u[1], tension * u[2])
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
                        d0, d1, d2 = df[e, 0, j], df[e, 1, j], df[e, 2, j]
                        dF[0, j] += d0
                        dF[1, j] += d1
                        dF[2, j] += d2
                        # d(x - p) = dx for the rotations, 0 for the translations
                        a0, a1, a2 = (G[e, 0, j], G[e, 1, j], G[e, 2, j]) if j < 2 else (0.0, 0.0, 0.0)
                        dM[0, j] += a1 * f[2] - a2 * f[1] + ry * d2 - rz * d1
                        dM[1, j] += a2 * f[0] - a0 * f[2] + rz * d0 - rx * d2
                        dM[2, j] += a0 * f[1] - a1 * f[0] + rx * d1 - ry * d0
            elif body == PATELLA:
                h0, h1, h2 = G[e, 0, 5], G[e, 1, 5], G[e, 2, 5]
                acc[6] += f[0] * h0 + f[1] * h1 + f[2] * h2
                if want:
                    for j in range(6):
                        dQp[j] += df[e, 0, j] * h0 + df[e, 1, j] * h1 + df[e, 2, j] * h2
                    dQp[5] += f[0] * dh[0] + f[1] * dh[1] + f[2] * dh[2]


@njit
def evaluate(m, d, q, quad_force, load_f, load_m, active, moments, want_jacobian, out_lig, out_con, out_misc):
    """Residual (6,) at the coordinates q (7,) and, if ``want_jacobian``, its Jacobian (6, 6) d r_i / d q[1 + j]
    (else zeros), analytic, in one pass; ``active`` the faces in contact at q with (planes) their area moments or
    (height field) their interpolations (:func:`faces_and_moments`). Records into out_lig, out_con, out_misc (zeroed by
    the caller) unless they are empty."""
    record = out_lig.shape[0] > 0
    want = want_jacobian
    R, p, e1, e2, de2 = tibia_pose(q, m.knee_centre)
    pole, dpole, ddpole, w, dw, ct, st = patella_pose(m, q[6])
    acc = np.zeros(7)                   # F (3), M (3) on the tibia about p, femur frame; Q_p
    dF, dM, dQp = np.zeros((3, 6)), np.zeros((3, 6)), np.zeros(6)
    jac_men = np.zeros((6, 6))
    ligament_forces(m, R, p, e1, e2, pole, dpole, ddpole, w, dw, ct, st, want, acc, dF, dM, dQp, out_lig)
    lig_sum = (acc[0], acc[1], acc[2], acc[3], acc[4], acc[5])
    if m.surf_kind == 1:
        surface_contact(m, R, p, e1, e2, active, moments, want, acc, dF, dM, out_con)
    else:
        plane_contact(m, d, R, p, e1, e2, moments, active, want, acc, dF, dM, out_con)
    out_men = np.zeros((2, N_MEN_REC)) if record else np.empty((0, N_MEN_REC))
    meniscus_contact(m, d, R, p, e1, e2, q[0], want, acc, jac_men, out_men)
    if record:
        add_meniscus_records(out_con, out_men)
        for i in range(6):
            out_misc[MISC_FORCE + i] = acc[i]       # MISC_MOMENT follows MISC_FORCE
            out_misc[MISC_CONTACT_FORCE + i] = acc[i] - lig_sum[i]
    arm = vastii(m, quad_force, p, pole, dpole, ddpole, w, dw, ct, st, e1, e2, np.zeros((3, 6)), want, acc, dQp)
    if record:
        out_misc[MISC_QUAD_ARM] = arm
    tibia_load(R, e1, e2, load_f, load_m, want, acc, dF, dM)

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
def residual_jacobian(m, d, q, quad_force, load_f, load_m, want_jacobian):
    """Residual (6,), Jacobian (6,6) (zeros unless ``want_jacobian``) and the element records at q (7,)."""
    active, moments = faces_and_moments(m, d, q)
    out_lig, out_con, out_misc = np.zeros((m.lig_k.shape[0], N_LIG_COLS)), np.zeros((2, N_CON_COLS)), np.zeros(N_MISC)
    residual, jac = evaluate(m, d, q, quad_force, load_f, load_m, active, moments, want_jacobian, out_lig, out_con, out_misc)
    return residual, jac, out_lig, out_con, out_misc


@njit
def element_results(m, d, q, quad_force):
    """The element records (ligaments, contact, misc) at coordinates q (7,), no external load."""
    zero = np.zeros(3)
    return residual_jacobian(m, d, q, quad_force, zero, zero, False)[2:]


@njit
def bundle_lengths(m, qs, bundles):
    """Path lengths (n_q, len(bundles)) in m of the bundles (int64 indices) at each row of coordinates qs (n_q, 7)."""
    out = np.empty((qs.shape[0], bundles.shape[0]))
    for r in range(qs.shape[0]):
        R, p = tibia_pose(qs[r], m.knee_centre)[:2]
        pole, _, _, _, _, ct, st = patella_pose(m, qs[r, 6])
        lengths_at(m, bundles, R, p, pole, ct, st, out[r])
    return out


@njit
def potential_energy(m, d, q, quad_force):
    """Energies (J) at coordinates q (7,): bundles, contact faces (tibial surface and meniscal rims, every face
    scanned), vastii (force constant). Their sum V gives the generalized forces of these elements as Q = -dV/dq (the
    external load, fixed in the tibia frame, has no potential)."""
    R, p = tibia_pose(q, m.knee_centre)[:2]
    pole, _, _, _, _, ct, st = patella_pose(m, q[6])
    v_lig = bundles_energy(m, R, p, pole, ct, st)
    v_con = contact_energy(m, q) + meniscus_energy(m, d, R, p, q[0])
    return v_lig, v_con, vastii_energy(m, quad_force, pole, ct, st)
