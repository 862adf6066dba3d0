"""Extensor mechanism: the vastii force on the patella's superior pole, with its derivative and potential.

The force has a given magnitude F (N) and acts from a point fixed to the patella towards a point
on the anterior femoral shaft; the patellar-tendon bundles (ligaments) carry it on to the tibia.
Its generalized force on the patella coordinate s is F u . h (u the unit line of action, h = dx/ds of the point).
"""

from __future__ import annotations

import numpy as np

from ..core.jit import njit
from .kinematics import PATELLA, body_point, point_motion


@njit
def vastii(m, force, p, pole, dpole, ddpole, w, dw, ct, st, e1, e2, G, want, acc, dQp):
    """Add the vastii's generalized force on the patella to acc[6] and, if ``want``, its derivative d/ds to dQp[5]
    (G: (3, 6) scratch); returns the generalized force per newton (1). dQ/ds = F (-(|h|^2 - (u . h)^2) / l + u . dh/ds)
    (l the distance to the femoral point)."""
    xq = body_point(PATELLA, (m.quad_p[0], m.quad_p[1], m.quad_p[2]), (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), p, pole, ct, st)
    dh = point_motion(PATELLA, xq, p, pole, dpole, ddpole, w, dw, e1, e2, G)
    v0, v1, v2 = m.quad_f[0] - xq[0], m.quad_f[1] - xq[1], m.quad_f[2] - xq[2]
    lq = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    v0, v1, v2 = v0 / lq, v1 / lq, v2 / lq
    h0, h1, h2 = G[0, 5], G[1, 5], G[2, 5]
    uh = v0 * h0 + v1 * h1 + v2 * h2
    acc[6] += force * uh
    if want:
        dQp[5] += force * (-(h0 * h0 + h1 * h1 + h2 * h2 - uh * uh) / lq + v0 * dh[0] + v1 * dh[1] + v2 * dh[2])
    return uh


@njit
def vastii_energy(m, force, pole, ct, st):
    """Potential (J) of a constant vastii force (N): force x distance from the patella point to the femoral point."""
    xq = body_point(PATELLA, (m.quad_p[0], m.quad_p[1], m.quad_p[2]), (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0),
                    pole, ct, st)
    v0, v1, v2 = m.quad_f[0] - xq[0], m.quad_f[1] - xq[1], m.quad_f[2] - xq[2]
    return force * np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
