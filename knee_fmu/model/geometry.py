"""Femoral articular surface: the parametric condyles and STL surfaces.

Both give a triangle mesh in the femur frame (m) with per-face centres,
areas and compartment (0 medial, 1 lateral).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.constants import COMPARTMENTS


@dataclass(frozen=True)
class SurfaceMesh:
    vertices: np.ndarray          # (n_vert, 3) femur frame, m
    faces: np.ndarray             # (n_face, 3) vertex indices
    face_centre: np.ndarray       # (n_face, 3) m
    face_area: np.ndarray         # (n_face,) m2
    face_compartment: np.ndarray  # (n_face,) 0 medial, 1 lateral


def _from_triangles(vertices, faces, compartment):
    tri = vertices[faces]
    centre = tri.mean(axis=1)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    keep = area > 0.0
    return SurfaceMesh(vertices, faces[keep], centre[keep], area[keep], compartment[keep].astype(np.int8))


def condyle_points(centre, sagittal_radius_distal, sagittal_radius_slope, frontal_radius, phi, psi):
    """Points on a condyle: a torus about an axis parallel to z with a sagittal radius varying in phi.

    phi: sagittal angle (rad), 0 distal, +pi/2 posterior; psi: frontal angle (rad), 0 at the crest.
    Returns (..., 3) femur-frame points (m).
    """
    major = sagittal_radius_distal + sagittal_radius_slope * phi - frontal_radius
    radial = major + frontal_radius * np.cos(psi)
    return np.stack([
        centre[0] - radial * np.sin(phi),
        centre[1] - radial * np.cos(phi),
        centre[2] + frontal_radius * np.sin(psi) * np.ones_like(phi),
    ], axis=-1)


def condyle_mesh(condyles, edge) -> SurfaceMesh:
    """Triangulate both condyles with edges of about ``edge`` metres.

    ``condyles`` maps 'medial'/'lateral' to dicts with centre, sagittal_radius_distal,
    sagittal_radius_slope, frontal_radius, phi_range (rad) and half_width (m).
    """
    all_v, all_f, all_c = [], [], []
    offset = 0
    for ci, side in enumerate(COMPARTMENTS):
        c = condyles[side]
        lo, hi = c["phi_range"]
        r_max = c["sagittal_radius_distal"] + max(c["sagittal_radius_slope"] * lo, c["sagittal_radius_slope"] * hi)
        n_phi = int(np.ceil((hi - lo) * r_max / edge)) + 1
        psi_max = np.arcsin(c["half_width"] / c["frontal_radius"])
        n_psi = int(np.ceil(2 * psi_max * c["frontal_radius"] / edge)) + 1
        phi, psi = np.meshgrid(np.linspace(lo, hi, n_phi), np.linspace(-psi_max, psi_max, n_psi), indexing="ij")
        v = condyle_points(c["centre"], c["sagittal_radius_distal"], c["sagittal_radius_slope"],
                           c["frontal_radius"], phi, psi).reshape(-1, 3)
        idx = np.arange(n_phi * n_psi).reshape(n_phi, n_psi)
        a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
        cc, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        f = np.concatenate([np.stack([a, b, cc], 1), np.stack([a, cc, d], 1)]) + offset
        all_v.append(v)
        all_f.append(f)
        all_c.append(np.full(len(f), ci))
        offset += len(v)
    return _from_triangles(np.concatenate(all_v), np.concatenate(all_f), np.concatenate(all_c))


def load_stl(path, origin_in_femur, split_z=None) -> SurfaceMesh:
    """Read an STL surface (metres) whose frame has axes parallel to the femur frame.

    origin_in_femur: (3,) the STL frame origin in the femur frame (m).
    Faces with z below ``split_z`` (femur frame; default: the STL origin's z) are medial.
    """
    from stl import mesh as stl_mesh

    m = stl_mesh.Mesh.from_file(str(path))
    tri = m.vectors.astype(float).reshape(-1, 3) + np.asarray(origin_in_femur, float)
    vertices, inverse = np.unique(np.round(tri, 9), axis=0, return_inverse=True)
    faces = inverse.reshape(-1, 3)
    centre_z = vertices[faces].mean(axis=1)[:, 2]
    split = origin_in_femur[2] if split_z is None else split_z
    return _from_triangles(vertices, faces, (centre_z > split).astype(int))
