"""Extensor mechanism: vastii force on the patella and the patellar-tendon lever.

The quadriceps (vastii) force has a given magnitude (N) and acts on the
patella's superior pole towards a point on the anterior femoral shaft. The
patella slides on its 1-dof path; the three patellar-tendon bundles (in
:mod:`knee_fmu.ligaments`) carry the load on to the tibial tuberosity.
"""

from __future__ import annotations

import numpy as np

from .kinematics import generalized_forces, norm, patella_points
from .ligaments import PATELLA, TIBIA, bundle_paths


def quadriceps_line(model, kin):
    """Femur-frame application point (B,1,3) and unit line of action (B,1,3) of the vastii."""
    p = patella_points(kin, model.quad_patella_point[None, :])
    d = model.quad_femur_point - p
    return p, d / norm(d)[..., None]


def quadriceps_forces(model, kin, quadriceps_force):
    """Generalized forces (B,7) of a vastii force (N) acting on the patella."""
    p, u = quadriceps_line(model, kin)
    return generalized_forces(kin, patella=(p, quadriceps_force * u))


def patellar_tendon_indices(model):
    return np.nonzero((model.lig_origin_body == PATELLA) | (model.lig_insertion_body == PATELLA))[0]


def extensor_moment_arm(model, kin, tendon_force):
    """Effective moment arm (m) of the vastii force about the flexion axis.

    d(extension moment on the tibia) / d(vastii force) at the current pose:
    the patellar tendon's moment arm about the flexion axis times the patellar
    lever ratio (tendon force / vastii force) that the patella's equilibrium on
    its path gives. Tendon bundles share load in proportion to ``tendon_force``
    (n_pt,) (equally when all are slack).
    """
    idx = patellar_tendon_indices(model)
    a, b, _, ua, ub = bundle_paths(model, kin)
    g, h = [], []
    for i in idx:
        on_tibia_a = model.lig_origin_body[i] == TIBIA
        p_t, u_t = (a[:, i:i + 1], ua[:, i:i + 1]) if on_tibia_a else (b[:, i:i + 1], ub[:, i:i + 1])
        p_p, u_p = (b[:, i:i + 1], ub[:, i:i + 1]) if on_tibia_a else (a[:, i:i + 1], ua[:, i:i + 1])
        Q = generalized_forces(kin, tibia=(p_t, u_t), patella=(p_p, u_p))
        g.append(np.real(Q[0, 0]))
        h.append(np.real(Q[0, 6]))
    g, h = np.array(g), np.array(h)
    total = float(np.sum(tendon_force))
    w = np.asarray(tendon_force, float) / total if total > 0 else np.full(len(idx), 1.0 / len(idx))
    p, u = quadriceps_line(model, kin)
    hq = np.real(generalized_forces(kin, patella=(p, u))[0, 6])
    return float(np.dot(w, g) * hq / np.dot(w, h))
