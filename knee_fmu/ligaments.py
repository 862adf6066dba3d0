"""Ligament bundles: nonlinear springs on straight or sphere-wrapped paths.

Force law (Blankevoort et al. 1991, as in the seed and OpenSim-JAM), strain
e = L / L0 - 1, stiffness k (N per unit strain), transition strain e_t:
    F = 0                      e <= 0      (slack)
    F = k e^2 / (2 e_t)        0 < e < e_t (toe region)
    F = k (e - e_t / 2)        e >= e_t    (linear region)
Force and slope are continuous at e = e_t. No damping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kinematics import generalized_forces, kinematics, norm, patella_points, tibia_points

FEMUR, TIBIA, PATELLA = 0, 1, 2


def blankevoort_force(strain, stiffness, transition_strain):
    """Bundle tension (N) for strain (1); complex-step safe (branches on the real part)."""
    e = strain
    re = np.real(e)
    # toe region F = 1/2 k/e_t e^2
    toe = 0.5 * stiffness / transition_strain * e * e
    # linear region F = k (e - e_t/2)
    linear = stiffness * (e - 0.5 * transition_strain)
    return np.where(re <= 0.0, 0.0 * e, np.where(re < transition_strain, toe, linear))


def blankevoort_energy(strain, stiffness, transition_strain, slack_length):
    """Strain energy (J) of a bundle: integral of F dL with dL = L0 de."""
    e = np.asarray(strain, float)
    toe = stiffness * e**3 / (6.0 * transition_strain)
    at_t = stiffness * transition_strain**2 / 6.0
    linear = at_t + stiffness * (0.5 * (e**2 - transition_strain**2) - 0.5 * transition_strain * (e - transition_strain))
    return slack_length * np.where(e <= 0, 0.0, np.where(e < transition_strain, toe, linear))


def _arccos(x):
    """arccos with the real part clipped to [-1, 1] (round-off), complex-step safe."""
    if np.iscomplexobj(x):
        return np.arccos(np.clip(x.real, -1.0, 1.0) + 1j * x.imag)
    return np.arccos(np.clip(x, -1.0, 1.0))


def sphere_wrap(a, b, centre, radius):
    """Shortest path from a to b around a sphere (points (...,3), centre (3,), radius).

    Returns (length, tangent point seen from a, tangent point seen from b). When the
    straight segment clears the sphere the tangent points are b and a themselves.
    """
    ra, rb = a - centre, b - centre
    da, db = norm(ra), norm(rb)
    ua, ub = ra / da[..., None], rb / db[..., None]
    cos_ab = np.sum(ua * ub, axis=-1)
    angle = _arccos(cos_ab)
    alpha_a = np.arccos(radius / da)
    alpha_b = np.arccos(radius / db)
    arc = angle - alpha_a - alpha_b
    wraps = np.real(arc) > 0.0
    straight = norm(b - a)
    wrapped = np.sqrt(da * da - radius * radius) + np.sqrt(db * db - radius * radius) + radius * arc
    # in-plane unit vectors: from a's direction towards b's and back
    wa = ub - cos_ab[..., None] * ua
    wa = wa / norm(wa)[..., None]
    wb = ua - cos_ab[..., None] * ub
    wb = wb / norm(wb)[..., None]
    ta = centre + radius * (np.cos(alpha_a)[..., None] * ua + np.sin(alpha_a)[..., None] * wa)
    tb = centre + radius * (np.cos(alpha_b)[..., None] * ub + np.sin(alpha_b)[..., None] * wb)
    length = np.where(wraps, wrapped, straight)
    ta = np.where(wraps[..., None], ta, b)
    tb = np.where(wraps[..., None], tb, a)
    return length, ta, tb


def attachment_points(model, kin):
    """Femur-frame positions (B,n_lig,3) of bundle origins and insertions."""
    out = []
    for body, points in ((model.lig_origin_body, model.lig_origin), (model.lig_insertion_body, model.lig_insertion)):
        on_tibia = tibia_points(kin, points)
        on_patella = patella_points(kin, points)
        fem = np.broadcast_to(points, on_tibia.shape).astype(on_tibia.dtype)
        sel = body[None, :, None]
        out.append(np.where(sel == TIBIA, on_tibia, np.where(sel == PATELLA, on_patella, fem)))
    return out[0], out[1]


def bundle_paths(model, kin):
    """Lengths (B,n) and, per end, the unit direction the bundle pulls that end (B,n,3)."""
    a, b = attachment_points(model, kin)
    length = norm(b - a)
    toward_a = b  # the path point next to end a
    toward_b = a
    wrapped = np.nonzero(model.lig_wrap >= 0)[0]
    if len(wrapped):
        ww = model.lig_wrap[wrapped]
        L, ta, tb = sphere_wrap(a[:, wrapped], b[:, wrapped], model.wrap_centre[ww], model.wrap_radius[ww][None, :])
        length = length.copy()
        length[:, wrapped] = L
        toward_a = toward_a.copy()
        toward_b = toward_b.copy()
        toward_a[:, wrapped] = ta
        toward_b[:, wrapped] = tb
    da = toward_a - a
    db = toward_b - b
    return a, b, length, da / norm(da)[..., None], db / norm(db)[..., None]


@dataclass(frozen=True)
class LigamentResult:
    length: np.ndarray        # (B,n) m
    strain: np.ndarray        # (B,n)
    force: np.ndarray         # (B,n) N tension
    generalized: np.ndarray   # (B,7) generalized forces on the free bodies
    tibia_points: np.ndarray  # (B,n,3) femur frame, insertion/origin on the tibia
    tibia_forces: np.ndarray  # (B,n,3) N, femur frame, force of each bundle on the tibia


def ligament_forces(model, kin) -> LigamentResult:
    """Tension of every bundle and its generalized forces on tibia and patella."""
    a, b, length, ua, ub = bundle_paths(model, kin)
    strain = length / model.ligament_slack_length - 1.0
    force = blankevoort_force(strain, model.ligament_stiffness, model.lig_transition_strain)
    fa = force[..., None] * ua
    fb = force[..., None] * ub
    zero = 0.0 * fa
    ob, ib = model.lig_origin_body[None, :, None], model.lig_insertion_body[None, :, None]
    f_tib = np.where(ob == TIBIA, fa, zero) + np.where(ib == TIBIA, fb, zero)
    p_tib = np.where(ob == TIBIA, a, b)
    f_pat = np.where(ob == PATELLA, fa, zero) + np.where(ib == PATELLA, fb, zero)
    p_pat = np.where(ob == PATELLA, a, b)
    Q = generalized_forces(kin, tibia=(p_tib, f_tib), patella=(p_pat, f_pat))
    return LigamentResult(length, strain, force, Q, p_tib, f_tib)


def reference_lengths(model):
    """Bundle path lengths (m) with all coordinates zero (the reference pose, full extension).

    Patellar bundles are measured with the patella at the middle of its allowed range;
    they are normally given a slack length directly.
    """
    q = np.zeros((1, 7))
    q[0, 6] = 0.5 * (model.patella_range[0] + model.patella_range[1])
    _, _, length, _, _ = bundle_paths(model, kinematics(model, q))
    return length[0]


def potential_energy(model, q):
    """Total strain energy (J) of all bundles at coordinates q (7,)."""
    kin = kinematics(model, np.asarray(q, float))
    _, _, length, _, _ = bundle_paths(model, kin)
    strain = length[0] / model.ligament_slack_length - 1.0
    return float(np.sum(blankevoort_energy(strain, model.ligament_stiffness, model.lig_transition_strain,
                                           model.ligament_slack_length)))


__all__ = ["blankevoort_force", "blankevoort_energy", "sphere_wrap", "ligament_forces", "LigamentResult",
           "reference_lengths", "potential_energy"]
