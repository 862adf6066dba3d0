"""Where the knee pivots in stance: the centre of the femur's axial rotation on the tibia, medial or lateral.

The femur's medial-lateral axis (femur frame z through the femoral knee centre, which is the tibia origin at full
extension) is a line in the tibia frame at every instant; projected onto the tibia's transverse plane (x anterior,
z lateral) it turns as the knee rotates axially. Two positions of that line cross at the point of the line nearest
the rotation's centre, so the crossing's z says on which side of the knee the rotation happens:

- **average centre**: the point of the transverse plane nearest (least squares) to all the stance lines, (x, z) in
  the tibia frame; z > 0 is lateral of the knee centre (right knee);
- **instantaneous centres**: the crossing of each stance line with the next one that has turned by at least
  ``min_angle``; the share of them with z < 0 is the share of stance pivoting medially.

This is the measure of Koo & Andriacchi 2008 (:data:`knee_fmu.core.literature.KNEE_PIVOT_IN_VIVO`): in 46 normal
knees in level walking, the average centre of rotation lay in the lateral compartment in every knee, and the
instantaneous centre was medial in less than a quarter of stance on average.

Inputs are the knee's six tibiofemoral coordinates (rad, m) as the knee FMU outputs them (and as OpenSim-JAM's
knee_flex_r ... knee_tz_r are read): the tibia's orientation in the femur frame R = Rz(-flexion) Rx(adduction)
Ry(internal_rotation), its origin displaced by (anterior, superior, lateral) in the femur frame.
"""

from __future__ import annotations

import numpy as np

from ..core import literature as lit
from ..core.rotations import knee_rotation

#: smallest axial turn (rad) between the two lines an instantaneous centre is taken from
MIN_ANGLE = np.radians(0.25)
#: smallest axial rotation range over stance (rad) for an average centre
MIN_RANGE = np.radians(0.5)


def femoral_axis_lines(flexion, adduction, internal_rotation, anterior, superior, lateral):
    """The femur's medial-lateral axis in the tibia's transverse plane at each sample: (points (n, 2), unit
    directions (n, 2)), columns (x, z) of the tibia frame (m). Angles rad, translations m (femur frame)."""
    R = knee_rotation(np.asarray(flexion, float), np.asarray(adduction, float), np.asarray(internal_rotation, float))
    t = np.stack([np.asarray(anterior, float), np.asarray(superior, float), np.asarray(lateral, float)], axis=-1)
    point = -np.einsum("nji,nj->ni", R, t)          # R^T (0 - t): the femoral knee centre in the tibia frame
    direction = R[:, 2, :]                          # R^T e_z: the femur's z axis in the tibia frame
    d = direction[:, [0, 2]]
    return point[:, [0, 2]], d / np.linalg.norm(d, axis=1)[:, None]


def axial_angle(directions):
    """The lines' turn about the tibia's y axis (rad): atan2(d_x, d_z)."""
    return np.arctan2(directions[:, 0], directions[:, 1])


def nearest_point(points, directions):
    """The point (2,) nearest in least squares to the lines through ``points`` along unit ``directions``."""
    P = np.eye(2)[None, :, :] - directions[:, :, None] * directions[:, None, :]
    return np.linalg.solve(P.sum(axis=0), np.einsum("nij,nj->i", P, points))


def instantaneous_centres(points, directions, min_angle=MIN_ANGLE):
    """Crossings (m, (k, 2)) of each line with the first later line turned by >= min_angle from it."""
    theta = axial_angle(directions).tolist()
    out = []
    n = len(theta)
    for k in range(n - 1):
        # the first later line turned far enough (a forward scan: it stops a few samples on unless the knee stands still)
        j = k + 1
        while j < n and abs(theta[j] - theta[k]) < min_angle:
            j += 1
        if j == n:
            continue
        A = np.column_stack([directions[k], -directions[j]])
        s = np.linalg.solve(A, points[j] - points[k])[0]
        out.append(points[k] + s * directions[k])
    return np.array(out).reshape(-1, 2)


def rotation_centre(flexion, adduction, internal_rotation, anterior, superior, lateral, min_angle=MIN_ANGLE) -> dict:
    """The average and instantaneous centres of axial rotation over the samples given (stance): a summary dict
    (mm, deg; ``status`` 'computed', or 'undetermined' with a reason when the axial rotation is too small)."""
    points, directions = femoral_axis_lines(flexion, adduction, internal_rotation, anterior, superior, lateral)
    turn = float(np.ptp(axial_angle(directions)))
    out = {"axial_turn_range_deg": float(np.degrees(turn)), "samples": int(len(points))}
    if len(points) < 3 or turn < MIN_RANGE:
        out.update(status="undetermined", reason=f"the femur's axis turns {np.degrees(turn):.2f} deg over the samples "
                                                  f"(a centre needs >= {np.degrees(MIN_RANGE):g})")
        return out
    x, z = nearest_point(points, directions)
    inst = instantaneous_centres(points, directions, min_angle)
    out.update(status="computed", average_anterior_mm=float(1e3 * x), average_lateral_mm=float(1e3 * z),
               average_side="lateral" if z > 0.0 else "medial", instantaneous_count=int(len(inst)),
               instantaneous_medial_share=float(np.mean(inst[:, 1] < 0.0)) if len(inst) else None,
               instantaneous_lateral_median_mm=float(1e3 * np.median(inst[:, 1])) if len(inst) else None,
               min_angle_deg=float(np.degrees(min_angle)))
    return out


def with_literature(model: dict, trial: dict | None = None) -> dict:
    """The summary entry: the model's centre, the trial's (the same measure on its own knee coordinates, or None) and
    the in-vivo finding beside them."""
    ref = lit.KNEE_PIVOT_IN_VIVO
    return {"model": model, "trial": trial, "in_vivo": {"source": ref["source"], "short": ref["short"],
                                                        "finding": ref["finding"],
                                                        "medial_share_below": ref["instantaneous_medial_share_below"]}}
