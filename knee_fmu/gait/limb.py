"""Rigid right leg: segment poses, shank-foot inverse dynamics, quadriceps force.

Pure functions, SI units, radians.  Ground frame (OpenSim): x forward, y up,
z right; gravity along -y.  Segment frames: x anterior, y superior, z right.

Chain: pelvis (ground, body-fixed Z-X-Y) -> hip joint centre -> femur
(Z-X-Y hip angles; femur origin = hip centre) -> tibia (knee flexion about
z, positive flexed, so R_FT = Rz(-flexion) Rx(adduction) Ry(internal_rotation);
tibia origin = knee centre plus the knee's secondary translations, femur frame)
-> foot (ankle dorsiflexion about the tibia z axis; foot origin = ankle centre).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .anthropometry import LegGeometry, LegSegments
from .normative import GRAVITY, GaitCycle, evaluate

GRAVITY_G = np.array([0.0, -GRAVITY, 0.0])  # m/s2, ground
#: order of the knee's secondary coordinates used to place the shank
SECONDARY = ("adduction", "internal_rotation", "anterior", "superior", "lateral")


# ---------------------------------------------------------------- rotations

def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def zxy_matrix(z: float, x: float, y: float) -> np.ndarray:
    """Rotation matrix of body-fixed Z-X-Y angles (rad): Rz(z) Rx(x) Ry(y)."""
    return rot_z(z) @ rot_x(x) @ rot_y(y)


def zxy_angles(R: np.ndarray) -> tuple:
    """Body-fixed Z-X-Y angles (z, x, y) in rad of a rotation matrix; x in [-pi/2, pi/2]."""
    x = np.arctan2(R[2, 1], np.hypot(R[2, 0], R[2, 2]))
    z = np.arctan2(-R[0, 1], R[1, 1])
    y = np.arctan2(-R[2, 0], R[2, 2])
    return float(z), float(x), float(y)


def knee_rotation(flexion: float, adduction: float, internal_rotation: float) -> np.ndarray:
    """R_FT, tibia orientation in the femur frame (DESIGN.md Z-X-Y, flexion positive flexed)."""
    return rot_z(-flexion) @ rot_x(adduction) @ rot_y(internal_rotation)


def _vee(W: np.ndarray) -> np.ndarray:
    return 0.5 * np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])


# ---------------------------------------------------------------- poses

@dataclass(frozen=True)
class LimbPose:
    """Positions (m) and orientations of the segment frames in ground."""
    p_pelvis: np.ndarray
    R_pelvis: np.ndarray
    p_hip: np.ndarray
    R_femur: np.ndarray
    p_knee: np.ndarray
    R_tibia: np.ndarray
    p_ankle: np.ndarray
    R_foot: np.ndarray


def segment_poses(geometry: LegGeometry, q: dict, secondary) -> LimbPose:
    """Segment poses from the cycle's coordinates.

    q: dict with the normative channel names (rad, m);
    secondary: (5,) [adduction, internal_rotation (rad), anterior, superior,
    lateral (m, femur frame)] of the tibia relative to the femur, from the knee.
    """
    add, irot, ant, sup, lat = (float(v) for v in secondary)
    p_pelvis = np.array([q["pelvis_tx"], q["pelvis_ty"], q["pelvis_tz"]])
    R_pelvis = zxy_matrix(q["pelvis_tilt"], q["pelvis_list"], q["pelvis_rot"])
    p_hip = p_pelvis + R_pelvis @ geometry.hip_in_pelvis
    R_femur = R_pelvis @ zxy_matrix(q["hip_flexion"], q["hip_adduction"], q["hip_rotation"])
    p_knee = p_hip + R_femur @ (geometry.knee_in_femur + np.array([ant, sup, lat]))
    R_tibia = R_femur @ knee_rotation(q["knee_flexion"], add, irot)
    p_ankle = p_knee + R_tibia @ geometry.ankle_in_tibia
    R_foot = R_tibia @ rot_z(q["ankle_flexion"])
    return LimbPose(p_pelvis, R_pelvis, p_hip, R_femur, p_knee, R_tibia, p_ankle, R_foot)


@dataclass(frozen=True)
class SegmentMotion:
    """COM acceleration a (m/s2), angular velocity w (rad/s) and acceleration
    alpha (rad/s2) of one segment, all in ground, plus its COM position c (m)."""
    c: np.ndarray
    a: np.ndarray
    w: np.ndarray
    alpha: np.ndarray


def _motion(p, R, com, h) -> SegmentMotion:
    # p, R: sequences of 3 samples at t-h, t, t+h (segment origin, orientation)
    c = [p[i] + R[i] @ com for i in range(3)]
    a = (c[2] - 2.0 * c[1] + c[0]) / h ** 2
    w_plus = _vee(R[2] @ R[1].T - np.eye(3)) / h     # at t + h/2
    w_minus = _vee(R[1] @ R[0].T - np.eye(3)) / h    # at t - h/2
    return SegmentMotion(c[1], a, 0.5 * (w_plus + w_minus), (w_plus - w_minus) / h)


def shank_foot_motion(pose_at, segments: LegSegments, t: float, h: float = 1e-3):
    """Central-difference motion of shank and foot; ``pose_at(t) -> LimbPose``.

    Returns (pose at t, shank SegmentMotion, foot SegmentMotion).  h: s.
    """
    poses = [pose_at(t - h), pose_at(t), pose_at(t + h)]
    shank = _motion([P.p_knee for P in poses], [P.R_tibia for P in poses], segments.shank.com, h)
    foot = _motion([P.p_ankle for P in poses], [P.R_foot for P in poses], segments.foot.com, h)
    return poses[1], shank, foot


# ---------------------------------------------------------------- dynamics

def tibia_external_load(segments: LegSegments, pose: LimbPose, shank: SegmentMotion,
                        foot: SegmentMotion, grf=np.zeros(3), cop_ground=None,
                        free_moment=np.zeros(3)):
    """External load on the tibia at its origin, tibia frame: (force N, moment N.m).

    Newton-Euler of shank + foot as one free body minus the knee:
    F = sum_i m_i (g - a_i) + F_grf,
    M_O = sum_i [ (c_i - O) x m_i (g - a_i) - (I_i alpha_i + w_i x I_i w_i) ]
          + (cop - O) x F_grf + M_free,
    O = tibia origin.  This is what the knee structures must balance.
    grf, free_moment: (3,) ground; cop_ground: (3,) m ground (needed if grf != 0).
    """
    O = pose.p_knee
    F = np.zeros(3)
    M = np.zeros(3)
    for seg, mot, R in ((segments.shank, shank, pose.R_tibia), (segments.foot, foot, pose.R_foot)):
        f = seg.mass * (GRAVITY_G - mot.a)
        I_G = R @ seg.inertia @ R.T
        F += f
        M += np.cross(mot.c - O, f) - (I_G @ mot.alpha + np.cross(mot.w, I_G @ mot.w))
    grf = np.asarray(grf, float)
    if np.any(grf != 0.0):
        F += grf
        M += np.cross(np.asarray(cop_ground, float) - O, grf)
    M += np.asarray(free_moment, float)
    RT = pose.R_tibia.T
    return RT @ F, RT @ M


def flexion_axis(pose: LimbPose) -> np.ndarray:
    """Unit flexion axis (the femur's z axis) in the tibia frame; extension is positive about it."""
    return pose.R_tibia.T @ pose.R_femur[:, 2]


def extensor_moment(moment_tibia, axis_tibia) -> float:
    """Knee extensor moment (N.m) the motion requires: the knee must apply -M_ext, take its
    component about the flexion axis (positive = extension, since flexion is about -z)."""
    return -float(np.dot(moment_tibia, axis_tibia))


def quadriceps_force(extensor_moment_required: float, moment_arm: float):
    """(quadriceps force N >= 0, unbalanced flexor moment N.m >= 0).

    Q = max(0, E) / r: the model has no flexor muscles, so a required flexor
    moment (E < 0) is left unbalanced and reported.  moment_arm r: m, > 0.
    Raises ValueError if r is not a finite positive number.
    """
    r = float(moment_arm)
    if not np.isfinite(r) or r <= 0.0:
        raise ValueError(f"knee.extensor_moment_arm must be finite and > 0 m, got {moment_arm!r}")
    E = float(extensor_moment_required)
    if not np.isfinite(E):
        raise ValueError(f"extensor moment must be finite, got {E!r}")
    return max(E, 0.0) / r, max(-E, 0.0)


# ---------------------------------------------------------------- one instant

@dataclass(frozen=True)
class GaitOutputs:
    """What the knee needs at one instant (see DESIGN.md FMU inputs).

    femur_position (3,) m ground; femur_rotation (3,) rad Z-X-Y (z, x, y);
    knee_flexion rad; tibia_force (3,) N and tibia_moment (3,) N.m on the
    tibia at its origin, tibia frame; extensor_moment N.m; quadriceps_force N;
    unbalanced_flexor_moment N.m; phase 1; grf (3,) N ground; pose LimbPose.
    """
    femur_position: np.ndarray
    femur_rotation: tuple
    knee_flexion: float
    tibia_force: np.ndarray
    tibia_moment: np.ndarray
    extensor_moment: float
    quadriceps_force: float
    unbalanced_flexor_moment: float
    phase: float
    in_stance: bool
    grf: np.ndarray
    pose: LimbPose


def gait_outputs(cycle: GaitCycle, segments: LegSegments, t: float,
                 secondary=np.zeros(5), extensor_moment_arm: float = 0.045,
                 duration: float | None = None, h: float = 1e-3) -> GaitOutputs:
    """Evaluate the rigid limb at time t (s, 0 = right heel strike).

    secondary: (5,) tibia coordinates from the knee (held over the difference
    stencil), used to place the shank and foot masses; the centre of pressure
    stays where the nominal limb puts it on the ground; extensor_moment_arm: m;
    duration: cycle duration s (None = cycle's).
    """
    geo = segments.geometry

    def pose_at(tt):
        smp = evaluate(cycle, tt, segments.body_mass, segments.height, duration, False)
        return segment_poses(geo, smp.q, secondary)

    sample = evaluate(cycle, t, segments.body_mass, segments.height, duration, False)
    pose, shank, foot = shank_foot_motion(pose_at, segments, t, h)
    # the centre of pressure is a point on the ground: place it with the nominal limb
    # (no knee secondary motion), so a yielding knee does not drag the ground reaction along
    nominal = pose if not np.any(secondary) else segment_poses(geo, sample.q, np.zeros(5))
    cop_g = nominal.p_ankle + nominal.R_foot @ sample.cop_foot
    F_T, M_T = tibia_external_load(segments, pose, shank, foot, sample.grf, cop_g,
                                   sample.free_moment)
    E = extensor_moment(M_T, flexion_axis(pose))
    Q, unbalanced = quadriceps_force(E, extensor_moment_arm)
    return GaitOutputs(pose.p_hip, zxy_angles(pose.R_femur), sample.q["knee_flexion"],
                       F_T, M_T, E, Q, unbalanced, sample.phase, sample.in_stance,
                       sample.grf, pose)


# ---------------------------------------------------------------- fast path (the FMU's)

#: layout of :meth:`LimbEvaluator.evaluate`'s vector (units as GaitOutputs)
FAST_FIELDS = (
    "femur_position.x", "femur_position.y", "femur_position.z",
    "femur_rotation.z", "femur_rotation.x", "femur_rotation.y",
    "knee_flexion", "quadriceps_force",
    "tibia_force.x", "tibia_force.y", "tibia_force.z",
    "tibia_moment.x", "tibia_moment.y", "tibia_moment.z",
    "unbalanced_flexor_moment", "extensor_moment", "phase",
    "grf.x", "grf.y", "grf.z",
)
_I1, _J1 = np.array([2, 0, 1]), np.array([1, 2, 0])   # vee(W) = 0.5 (W[i1, j1] - W[j1, i1])
_C1, _C2 = _J1, _I1                                    # a x b = a[c1] b[c2] - a[c2] b[c1]


class LimbEvaluator:
    """:func:`gait_outputs` for one cycle, subject and duration, vectorized.

    The same mechanics (central differences over t - h, t, t + h with the
    knee's secondary coordinates held; centre of pressure placed with the
    nominal limb) evaluated as stacked arrays: one Fourier product for the
    four samples (three stencil instants plus the nominal limb at t), closed-form
    Z-X-Y matrices for all chains at once, hand-written cross products.  Agrees
    with :func:`gait_outputs` to rounding (tests/gait/test_limb.py).

    evaluate(t, secondary, moment_arm) -> (vector in FAST_FIELDS order, in_stance).
    Units: s, rad, m, N, N.m.  Raises ValueError on a bad moment arm or a
    non-finite result, as :func:`gait_outputs`.
    """

    def __init__(self, cycle: GaitCycle, segments: LegSegments, duration: float | None = None,
                 h: float = 1e-3):
        from .normative import _IS_TRANSLATION  # the cycle's scaling of lengths

        a0, A, B, slope, S = cycle._stack
        scale = segments.height / cycle.reference_height
        f = np.where(_IS_TRANSLATION, scale, 1.0)
        self.T = cycle.duration if duration is None else float(duration)
        self.h = float(h)
        self._a0, self._slope = f * a0, f * slope
        self._AB = np.vstack([(f[:, None] * A).T, (f[:, None] * B).T])   # (2K, channels): cos, sin rows
        self._w = 2.0 * np.pi * np.arange(1, A.shape[1] + 1)
        self._K = A.shape[1]
        # Z-X-Y angles (axis, chain) of pelvis, hip, knee, ankle as columns of [Q, adduction,
        # internal rotation, 0]; the knee's flexion angle enters negated
        n_ch = A.shape[0]
        col = {c: i for i, c in enumerate(("pelvis_tilt", "pelvis_list", "pelvis_rot", "pelvis_tx", "pelvis_ty",
                                             "pelvis_tz", "hip_flexion", "hip_adduction", "hip_rotation",
                                             "knee_flexion", "ankle_flexion"))}
        add, irot, zero = n_ch, n_ch + 1, n_ch + 2
        self._n_cols = n_ch + 3
        self._ang_idx = np.array([
            [col["pelvis_tilt"], col["hip_flexion"], col["knee_flexion"], col["ankle_flexion"]],   # z
            [col["pelvis_list"], col["hip_adduction"], add, zero],                                # x
            [col["pelvis_rot"], col["hip_rotation"], irot, zero]])                                # y
        self._ang_sign = np.ones((3, 4))
        self._ang_sign[0, 2] = -1.0
        self._S = S
        self._k_stance = np.pi * np.arange(S.shape[1])
        self._stance_fraction = float(cycle.stance_fraction)
        self._bw = segments.body_mass * GRAVITY
        self._bw_height = self._bw * segments.height
        self._cop_scale = scale
        geo = segments.geometry
        self._hip = np.asarray(geo.hip_in_pelvis, float)
        self._knee = np.asarray(geo.knee_in_femur, float)
        # tibia-frame points: ankle centre, shank COM; foot-frame point: foot COM
        self._tibia_pts = np.column_stack([geo.ankle_in_tibia, segments.shank.com])   # (3, 2)
        self._foot_com = np.asarray(segments.foot.com, float)
        self._mass = np.array([segments.shank.mass, segments.foot.mass])
        self._inertia = np.stack([segments.shank.inertia, segments.foot.inertia])       # (2, 3, 3)
        self._offsets = np.array([-self.h, 0.0, self.h, 0.0])
        self._zero_secondary = np.zeros(5)
        self._knee_rows = np.tile(self._knee, (4, 1))

    def evaluate(self, t: float, secondary=None, moment_arm: float = 0.045):
        sec = self._zero_secondary if secondary is None else np.asarray(secondary, float)
        h, T = self.h, self.T
        # rows: t - h, t, t + h (knee secondary held), nominal limb at t (no secondary)
        n = (t + self._offsets) / T
        p = n % 1.0
        arg = np.multiply.outer(p, self._w)
        K = self._K
        cs = np.empty((4, 2 * K))
        np.cos(arg, out=cs[:, :K])
        np.sin(arg, out=cs[:, K:])
        Qx = np.zeros((4, self._n_cols))
        Q = Qx[:, :-3]
        np.matmul(cs, self._AB, out=Q)
        Q += self._a0 + np.multiply.outer(n, self._slope)
        Qx[:3, -3:-1] = sec[0:2]
        # Z-X-Y angles (axis, row, chain) of the chains pelvis, hip, knee, ankle
        ang = Qx[:, self._ang_idx].transpose(1, 0, 2) * self._ang_sign[:, None, :]
        c, s = np.cos(ang), np.sin(ang)
        cz, cx, cy = c
        sz, sx, sy = s
        sxsy, sxcy = sx * sy, sx * cy
        R = np.empty((4, 4, 3, 3))
        R[..., 0, 0] = cz * cy - sz * sxsy
        R[..., 0, 1] = -sz * cx
        R[..., 0, 2] = cz * sy + sz * sxcy
        R[..., 1, 0] = sz * cy + cz * sxsy
        R[..., 1, 1] = cz * cx
        R[..., 1, 2] = sz * sy - cz * sxcy
        R[..., 2, 0] = -cx * sy
        R[..., 2, 1] = sx
        R[..., 2, 2] = cx * cy
        R_pelvis = R[:, 0]
        R_femur = R_pelvis @ R[:, 1]
        R_tibia = R_femur @ R[:, 2]
        R_foot = R_tibia @ R[:, 3]
        p_hip = Q[:, 3:6] + R_pelvis @ self._hip
        knee_off = self._knee_rows.copy()
        knee_off[:3] += sec[2:5]
        p_knee = p_hip + (R_femur @ knee_off[:, :, None])[:, :, 0]
        tib = R_tibia @ self._tibia_pts                     # (4, 3, 2): ankle, shank COM
        p_ankle = p_knee + tib[:, :, 0]
        # COM of shank and foot at the stencil rows: (3, 2, 3)
        com = np.empty((3, 2, 3))
        com[:, 0] = p_knee[:3] + tib[:3, :, 1]
        com[:, 1] = p_ankle[:3] + R_foot[:3] @ self._foot_com
        acc = (com[2] - 2.0 * com[1] + com[0]) / (h * h)    # (2, 3)
        Rs = np.empty((3, 2, 3, 3))
        Rs[:, 0], Rs[:, 1] = R_tibia[:3], R_foot[:3]
        W = Rs[1:] @ Rs[:-1].swapaxes(-1, -2)               # (2: minus, plus; 2 segments; 3, 3)
        v = 0.5 * (W[..., _I1, _J1] - W[..., _J1, _I1]) / h  # (2, 2, 3) rates at t -/+ h/2
        omega = 0.5 * (v[0] + v[1])
        alpha = (v[1] - v[0]) / h
        R1 = Rs[1]
        I_G = R1 @ self._inertia @ R1.swapaxes(-1, -2)     # (2, 3, 3), ground
        force = self._mass[:, None] * (GRAVITY_G - acc)     # (2, 3)
        O = p_knee[1]
        Iw = (I_G @ omega[:, :, None])[:, :, 0]
        Ia = (I_G @ alpha[:, :, None])[:, :, 0]
        # cross products: (c - O) x f for both segments, w x I w for both
        a_, b_ = np.empty((4, 3)), np.empty((4, 3))
        a_[:2], a_[2:] = com[1] - O, omega
        b_[:2], b_[2:] = force, Iw
        cr = a_[:, _C1] * b_[:, _C2] - a_[:, _C2] * b_[:, _C1]
        F = force[0] + force[1]
        M = cr[0] + cr[1] - cr[2] - cr[3] - Ia[0] - Ia[1]
        # stance: ground reaction at the centre of pressure (nominal limb, row 3)
        ph = float(p[1])
        in_stance = ph < self._stance_fraction
        grf = np.zeros(3)
        if in_stance:
            st = self._S @ np.cos(self._k_stance * (ph / self._stance_fraction))
            if st[1] > 0.0:   # the series may dip below zero at the very ends
                grf = self._bw * st[0:3]
                cop = p_ankle[3] + R_foot[3] @ (self._cop_scale * st[3:6])
                r = cop - O
                F = F + grf
                M = M + r[_C1] * grf[_C2] - r[_C2] * grf[_C1]
                M[1] += self._bw_height * st[6]
        RT = R_tibia[1].T
        F_T, M_T = RT @ F, RT @ M
        Rf = R_femur[1]
        E = -float(M_T @ (RT @ Rf[:, 2]))
        Q_force, unbalanced = quadriceps_force(E, moment_arm)
        out = np.empty(len(FAST_FIELDS))
        out[0:3] = p_hip[1]
        out[3] = math.atan2(-Rf[0, 1], Rf[1, 1])
        out[4] = math.atan2(Rf[2, 1], math.hypot(Rf[2, 0], Rf[2, 2]))
        out[5] = math.atan2(-Rf[2, 0], Rf[2, 2])
        out[6] = Q[1, 9]
        out[7] = Q_force
        out[8:11] = F_T
        out[11:14] = M_T
        out[14] = unbalanced
        out[15] = E
        out[16] = ph
        out[17:20] = grf
        if not np.isfinite(out).all():
            raise ValueError(f"non-finite gait output at t = {t:.6f} s")
        return out, bool(in_stance)
