"""An independent, readable rigid-limb model for the tests (not shipped): one instant at a time,
per-segment Newton-Euler, the chain written out with rotations.rotation_zxy.

knee_fmu.gait.limb evaluates the same mechanics stacked over the difference stencil; the tests
compare the two.
"""

from __future__ import annotations

import numpy as np

from knee_fmu.core.constants import GRAVITY
from knee_fmu.core.rotations import euler_zxy, knee_rotation, rot_z, rotation_zxy
from knee_fmu.gait import cycle as gait_cycle

G = np.array([0.0, -GRAVITY, 0.0])


def vee(W):
    return 0.5 * np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])


def poses(geometry, q, secondary):
    """dict of p_* (3,) m and R_* (3, 3) in ground for channel values q and secondary (5,)."""
    add, irot, ant, sup, lat = (float(v) for v in secondary)
    p_pelvis = np.array([q["pelvis_tx"], q["pelvis_ty"], q["pelvis_tz"]])
    R_pelvis = rotation_zxy(q["pelvis_tilt"], q["pelvis_list"], q["pelvis_rot"])
    p_hip = p_pelvis + R_pelvis @ geometry.hip_in_pelvis
    R_femur = R_pelvis @ rotation_zxy(q["hip_flexion"], q["hip_adduction"], q["hip_rotation"])
    p_knee = p_hip + R_femur @ (geometry.knee_in_femur + np.array([ant, sup, lat]))
    R_tibia = R_femur @ knee_rotation(q["knee_flexion"], add, irot)
    p_ankle = p_knee + R_tibia @ geometry.ankle_in_tibia
    R_foot = R_tibia @ rot_z(q["ankle_flexion"])
    return dict(p_pelvis=p_pelvis, R_pelvis=R_pelvis, p_hip=p_hip, R_femur=R_femur, p_knee=p_knee,
                R_tibia=R_tibia, p_ankle=p_ankle, R_foot=R_foot)


def motion(p, R, com, h):
    """(COM position, COM acceleration, angular velocity, angular acceleration) at the middle sample."""
    c = [p[i] + R[i] @ com for i in range(3)]
    a = (c[2] - 2.0 * c[1] + c[0]) / h ** 2
    w_plus = vee(R[2] @ R[1].T - np.eye(3)) / h
    w_minus = vee(R[1] @ R[0].T - np.eye(3)) / h
    return c[1], a, 0.5 * (w_plus + w_minus), (w_plus - w_minus) / h


def outputs(cycle, segments, t, secondary=np.zeros(5), moment_arm=0.045, h=1e-3):
    """dict of the limb's outputs at t (same names and units as GaitOutputs)."""
    geo = segments.geometry

    def pose_at(tt):
        return poses(geo, gait_cycle.evaluate(cycle, tt, segments.body_mass, segments.height, None, False).q, secondary)

    P = [pose_at(t - h), pose_at(t), pose_at(t + h)]
    sample = gait_cycle.evaluate(cycle, t, segments.body_mass, segments.height, None, False)
    pose = P[1]
    O = pose["p_knee"]
    F, M = np.zeros(3), np.zeros(3)
    for seg, p_key, R_key in ((segments.shank, "p_knee", "R_tibia"), (segments.foot, "p_ankle", "R_foot")):
        c, a, w, alpha = motion([x[p_key] for x in P], [x[R_key] for x in P], seg.com, h)
        f = seg.mass * (G - a)
        I_G = pose[R_key] @ seg.inertia @ pose[R_key].T
        F += f
        M += np.cross(c - O, f) - (I_G @ alpha + np.cross(w, I_G @ w))
    if np.any(sample.grf != 0.0):
        nominal = poses(geo, sample.q, np.zeros(5))
        cop = nominal["p_ankle"] + nominal["R_foot"] @ sample.cop_foot
        F += sample.grf
        M += np.cross(cop - O, sample.grf)
    M += sample.free_moment
    RT = pose["R_tibia"].T
    F_T, M_T = RT @ F, RT @ M
    E = -float(M_T @ (RT @ pose["R_femur"][:, 2]))
    return dict(femur_position=pose["p_hip"], femur_rotation=np.array(euler_zxy(pose["R_femur"]), float),
                knee_flexion=sample.q["knee_flexion"], quadriceps_force=max(E, 0.0) / moment_arm,
                tibia_force=F_T, tibia_moment=M_T, unbalanced_flexor_moment=max(-E, 0.0), extensor_moment=E,
                phase=sample.phase, grf=sample.grf, in_stance=sample.in_stance)


def ankle_plantarflexor_moment(cycle, segments, t, secondary=np.zeros(5), h=1e-3):
    """Plantarflexor moment (N.m) the muscles must supply to the foot about the ankle centre (tibia z axis) at t:
    the external moment of the foot's weight, inertia, ground reaction and free moment, from the foot alone."""
    geo = segments.geometry

    def pose_at(tt):
        return poses(geo, gait_cycle.evaluate(cycle, tt, segments.body_mass, segments.height, None, False).q, secondary)

    P = [pose_at(t - h), pose_at(t), pose_at(t + h)]
    sample = gait_cycle.evaluate(cycle, t, segments.body_mass, segments.height, None, False)
    pose = P[1]
    A = pose["p_ankle"]
    seg = segments.foot
    c, a, w, alpha = motion([x["p_ankle"] for x in P], [x["R_foot"] for x in P], seg.com, h)
    f = seg.mass * (G - a)
    I_G = pose["R_foot"] @ seg.inertia @ pose["R_foot"].T
    M = np.cross(c - A, f) - (I_G @ alpha + np.cross(w, I_G @ w))
    if np.any(sample.grf != 0.0):
        nominal = poses(geo, sample.q, np.zeros(5))
        cop = nominal["p_ankle"] + nominal["R_foot"] @ sample.cop_foot
        M += np.cross(cop - A, sample.grf)
    M += sample.free_moment
    return float(M @ pose["R_tibia"][:, 2])
