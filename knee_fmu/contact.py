"""Tibiofemoral contact: frictionless linear elastic foundation on two plateau planes.

Each femoral face whose centre lies below its compartment's plateau plane by a
depth d > 0 carries the normal force k * A * d (k cartilage stiffness N/m3,
A face area m2) along the plane normal, as in Simbody's elastic foundation.
Planes live in the tibia frame: n . x = offset, n pointing superior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kinematics import generalized_forces

COMPARTMENTS = ("medial", "lateral")


@dataclass(frozen=True)
class CompartmentContact:
    force: float             # N, normal force on the tibia plateau (magnitude)
    cop: np.ndarray          # (3,) m, centre of pressure on the plane, tibia frame
    area: float              # m2, loaded area
    peak_pressure: float     # Pa
    faces: int               # faces in contact


def face_depths(model, R_FT, p_FT):
    """Penetration depth (m) of every femoral face centre below its plateau plane (real pose).

    Faces are stored grouped by compartment, so each plane needs one matrix-vector product:
    depth = offset - (R n) . (c - p) with the plane normal n rotated into the femur frame.
    """
    n_medial = model.n_medial_faces
    depth = np.empty(model.n_faces)
    for ci, part in ((0, slice(0, n_medial)), (1, slice(n_medial, None))):
        n_F = R_FT @ model.plane_normal[ci]
        depth[part] = model.plane_offset[ci] + float(p_FT @ n_F) - model.face_centre[part] @ n_F
    return depth


def active_faces(model, kin, margin=0.0):
    """Indices of faces in contact (depth > -margin) at the real part of the first batch row."""
    depth = face_depths(model, np.real(kin.R_FT[0]), np.real(kin.p_FT[0]))
    return np.nonzero(depth > -margin)[0]


def contact_forces(model, kin, faces=None):
    """Generalized forces (B,7) of the contact on the tibia, and per-face data.

    faces: indices to evaluate (default: those in contact at the current pose).
    Returns (Q, faces, depth (B,nf), force per face (B,nf), tibia-frame centres (B,nf,3)).
    """
    if faces is None:
        faces = active_faces(model, kin)
    c_F = model.face_centre[faces]
    comp = model.face_compartment[faces]
    n_T = model.plane_normal[comp]                                      # (nf,3)
    c_T = np.einsum("bji,bnj->bni", kin.R_FT, c_F[None] - kin.p_FT[:, None, :])
    depth = model.plane_offset[comp] - np.sum(c_T * n_T, axis=-1)      # (B,nf)
    depth = np.where(np.real(depth) > 0.0, depth, 0.0 * depth)
    pressure = model.cartilage_stiffness * depth
    f = pressure * model.face_area[faces]                              # (B,nf) N
    # force on the tibia pushes it away from the femur: -f n, in the femur frame
    n_F = np.einsum("bij,nj->bni", kin.R_FT, n_T)
    Q = generalized_forces(kin, tibia=(c_F[None] + 0.0 * n_F, -f[..., None] * n_F))
    return Q, faces, depth, f, c_T


def compartment_summary(model, faces, depth, f, c_T):
    """Per-compartment force, centre of pressure, loaded area and peak pressure (real, batch row 0)."""
    depth, f, c_T = np.real(depth[0]), np.real(f[0]), np.real(c_T[0])
    comp = model.face_compartment[faces]
    out = {}
    for ci, side in enumerate(COMPARTMENTS):
        sel = (comp == ci) & (depth > 0.0)
        total = float(f[sel].sum())
        if total > 0.0:
            n = model.plane_normal[ci]
            on_plane = c_T[sel] + depth[sel, None] * n          # projected onto the plateau
            cop = (f[sel, None] * on_plane).sum(axis=0) / total
            peak = float(model.cartilage_stiffness * depth[sel].max())
        else:
            cop, peak = np.full(3, np.nan), 0.0
        out[side] = CompartmentContact(total, cop, float(model.face_area[faces][sel].sum()), peak, int(sel.sum()))
    return out
