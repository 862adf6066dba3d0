"""The rigid limb at one instant as one compiled call: the gait FMU's per-step path.

:func:`limb_values` evaluates the cycle's series at the three difference-stencil
instants, the segment chain, shank + foot Newton-Euler, the ground reaction and
the knee muscles (see :class:`.limb.LimbEvaluator`, which packs its constants)
and writes the outputs into a preallocated array; no allocation, no Python
objects per call.  Compiled with the project's cached ``njit`` (``..jit``), so the
gait FMU needs numba (as the knee FMU does); :mod:`.limb` imports this module
only when an evaluator is built, so ``import knee_fmu.gait`` stays numba-free.

SI units, radians; frames as :mod:`.limb`.
"""

from __future__ import annotations

from math import atan2, cos, hypot, inf, sin, sqrt

from ..constants import GRAVITY
from ..jit import njit

#: layout of the packed constants vector ``pv`` (see LimbEvaluator): index of each entry
PV = {name: i for i, name in enumerate((
    "T", "h", "stance_fraction", "bw", "bw_height", "cop_scale",
    "knee_x", "knee_y", "knee_z", "hip_x", "hip_y", "hip_z", "ankle_x", "ankle_y", "ankle_z",
    "shank_com_x", "shank_com_y", "shank_com_z", "foot_com_x", "foot_com_y", "foot_com_z",
    "m_shank", "m_foot", "I_shank_x", "I_shank_y", "I_shank_z", "I_foot_x", "I_foot_y", "I_foot_z",
    "muscles", "vastii_tone", "medial_share",
    "med_origin_x", "med_origin_y", "med_origin_z", "med_ins_x", "med_ins_y", "med_ins_z",
    "lat_origin_x", "lat_origin_y", "lat_origin_z", "lat_ins_x", "lat_ins_y", "lat_ins_z",
    "gastrocnemius", "gas_share", "gas_medial_share",
    "gas_med_origin_x", "gas_med_origin_y", "gas_med_origin_z", "gas_lat_origin_x", "gas_lat_origin_y", "gas_lat_origin_z",
    "gas_ins_x", "gas_ins_y", "gas_ins_z",
    "support", "support_margin", "support_half_spacing",
    "sup_med_origin_x", "sup_med_origin_y", "sup_med_origin_z", "sup_med_ins_x", "sup_med_ins_y", "sup_med_ins_z",
    "sup_lat_origin_x", "sup_lat_origin_y", "sup_lat_origin_z", "sup_lat_ins_x", "sup_lat_ins_y", "sup_lat_ins_z",
    "support_tendon_offset", "support_given", "support_given_medial", "support_given_lateral"))}
N_PV = len(PV)
N_CHANNELS = 11        # len(cycle.PERIODIC_CHANNELS)
N_OUT = 24             # len(limb.OUTPUT_FIELDS)
#: smallest hamstrings flexor moment arm (m) the balance divides by; below it the flexor moment stays unbalanced
MIN_FLEXOR_ARM = 1e-3
#: smallest gastrocnemius plantarflexor moment arm (m) the ankle balance divides by; below it the muscle is off
MIN_PLANTARFLEXOR_ARM = 1e-3
#: smallest rise of the supported compartment's estimated force per N of support force (N/N) the frontal support
#: divides by; below it (a line that cannot unload the moment) that side's support stays off
MIN_SUPPORT_GAIN = 0.05
#: Gauss-Seidel passes over the medial and lateral support (each pass solves each side exactly given the other)
SUPPORT_PASSES = 3
_SUPPORT, _SUP_MED, _SUP_LAT = PV["support"], PV["sup_med_origin_x"], PV["sup_lat_origin_x"]
_SUP_ZQ, _SUP_GIVEN = PV["support_tendon_offset"], PV["support_given"]


@njit
def _row(q, o, ca, sa, ci, si, kox, koy, koz, g):
    """Chain of one coordinate row: q[o:o + 11] are the cycle's channel values (rad, m); (ca, sa), (ci, si):
    cos/sin of the knee's adduction and internal rotation; ko: knee position in the femur frame (m).

    Returns (R_pelvis 9, p_pelvis 3, p_hip 3, R_femur 9, p_knee 3, R_tibia 9, foot x and y columns 6,
    shank COM 3, foot COM 3), rotations row-major, in ground.
    """
    hx, hy, hz, ax, ay, az, sx_, sy_, sz_, fx_, fy_, fz_ = g
    tilt, lst, rot, tx, ty, tz = q[o], q[o + 1], q[o + 2], q[o + 3], q[o + 4], q[o + 5]
    hf, ha, hr, kf, af = q[o + 6], q[o + 7], q[o + 8], q[o + 9], q[o + 10]
    cz, sz, cx, sx, cy, sy = cos(tilt), sin(tilt), cos(lst), sin(lst), cos(rot), sin(rot)
    p00, p01, p02 = cz * cy - sz * sx * sy, -sz * cx, cz * sy + sz * sx * cy
    p10, p11, p12 = sz * cy + cz * sx * sy, cz * cx, sz * sy - cz * sx * cy
    p20, p21, p22 = -cx * sy, sx, cx * cy
    px = tx + p00 * hx + p01 * hy + p02 * hz
    py = ty + p10 * hx + p11 * hy + p12 * hz
    pz = tz + p20 * hx + p21 * hy + p22 * hz
    cz, sz, cx, sx, cy, sy = cos(hf), sin(hf), cos(ha), sin(ha), cos(hr), sin(hr)
    h00, h01, h02 = cz * cy - sz * sx * sy, -sz * cx, cz * sy + sz * sx * cy
    h10, h11, h12 = sz * cy + cz * sx * sy, cz * cx, sz * sy - cz * sx * cy
    h20, h21, h22 = -cx * sy, sx, cx * cy
    f00 = p00 * h00 + p01 * h10 + p02 * h20
    f01 = p00 * h01 + p01 * h11 + p02 * h21
    f02 = p00 * h02 + p01 * h12 + p02 * h22
    f10 = p10 * h00 + p11 * h10 + p12 * h20
    f11 = p10 * h01 + p11 * h11 + p12 * h21
    f12 = p10 * h02 + p11 * h12 + p12 * h22
    f20 = p20 * h00 + p21 * h10 + p22 * h20
    f21 = p20 * h01 + p21 * h11 + p22 * h21
    f22 = p20 * h02 + p21 * h12 + p22 * h22
    kx = px + f00 * kox + f01 * koy + f02 * koz
    ky = py + f10 * kox + f11 * koy + f12 * koz
    kz = pz + f20 * kox + f21 * koy + f22 * koz
    # knee: Z-X-Y of (-flexion, adduction, internal rotation)
    cz, sz = cos(kf), -sin(kf)
    k00, k01, k02 = cz * ci - sz * sa * si, -sz * ca, cz * si + sz * sa * ci
    k10, k11, k12 = sz * ci + cz * sa * si, cz * ca, sz * si - cz * sa * ci
    k20, k21, k22 = -ca * si, sa, ca * ci
    t00 = f00 * k00 + f01 * k10 + f02 * k20
    t01 = f00 * k01 + f01 * k11 + f02 * k21
    t02 = f00 * k02 + f01 * k12 + f02 * k22
    t10 = f10 * k00 + f11 * k10 + f12 * k20
    t11 = f10 * k01 + f11 * k11 + f12 * k21
    t12 = f10 * k02 + f11 * k12 + f12 * k22
    t20 = f20 * k00 + f21 * k10 + f22 * k20
    t21 = f20 * k01 + f21 * k11 + f22 * k21
    t22 = f20 * k02 + f21 * k12 + f22 * k22
    # foot = tibia Rz(ankle): new x and y columns; its COM = ankle + Rz(ankle) com, placed by the tibia
    c, s = cos(af), sin(af)
    u00, u10, u20 = c * t00 + s * t01, c * t10 + s * t11, c * t20 + s * t21
    u01, u11, u21 = c * t01 - s * t00, c * t11 - s * t10, c * t21 - s * t20
    bx, by, bz = ax + c * fx_ - s * fy_, ay + s * fx_ + c * fy_, az + fz_
    return (p00, p01, p02, p10, p11, p12, p20, p21, p22, tx, ty, tz, px, py, pz,
            f00, f01, f02, f10, f11, f12, f20, f21, f22, kx, ky, kz,
            t00, t01, t02, t10, t11, t12, t20, t21, t22, u00, u10, u20, u01, u11, u21,
            kx + t00 * sx_ + t01 * sy_ + t02 * sz_, ky + t10 * sx_ + t11 * sy_ + t12 * sz_,
            kz + t20 * sx_ + t21 * sy_ + t22 * sz_,
            kx + t00 * bx + t01 * by + t02 * bz, ky + t10 * bx + t11 * by + t12 * bz,
            kz + t20 * bx + t21 * by + t22 * bz)


@njit
def _hamstrings_head(x, o, P, px, py, pz, Ox, Oy, Oz, t00, t01, t02, t10, t11, t12, t20, t21, t22):
    """Unit pull direction u (tibia frame) of one head and its moment per N at the tibia origin, ins x u."""
    ox_, oy_, oz_, ix, iy, iz = x[o], x[o + 1], x[o + 2], x[o + 3], x[o + 4], x[o + 5]
    gx_ = px + P[0] * ox_ + P[1] * oy_ + P[2] * oz_ - Ox
    gy_ = py + P[3] * ox_ + P[4] * oy_ + P[5] * oz_ - Oy
    gz_ = pz + P[6] * ox_ + P[7] * oy_ + P[8] * oz_ - Oz
    ux = t00 * gx_ + t10 * gy_ + t20 * gz_ - ix
    uy = t01 * gx_ + t11 * gy_ + t21 * gz_ - iy
    uz = t02 * gx_ + t12 * gy_ + t22 * gz_ - iz
    inv = 1.0 / sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux * inv, uy * inv, uz * inv
    return ux, uy, uz, iy * uz - iz * uy, iz * ux - ix * uz, ix * uy - iy * ux


@njit
def _gastrocnemius_head(x, o, px, py, pz, f00, f01, f02, f10, f11, f12, f20, f21, f22, ix, iy, iz):
    """Unit pull u (ground) of one gastrocnemius head on the calcaneus point i (ground): from i towards the head's
    femoral origin x[o:o + 3] (femur frame; femur origin p at the hip centre)."""
    ux = px + f00 * x[o] + f01 * x[o + 1] + f02 * x[o + 2] - ix
    uy = py + f10 * x[o] + f11 * x[o + 1] + f12 * x[o + 2] - iy
    uz = pz + f20 * x[o] + f21 * x[o + 1] + f22 * x[o + 2] - iz
    inv = 1.0 / sqrt(ux * ux + uy * uy + uz * uz)
    return ux * inv, uy * inv, uz * inv


@njit
def _hamstrings_pair(pv, r1, Ox, Oy, Oz, t00, t01, t02, t10, t11, t12, t20, t21, t22, f02, f12, f22, share):
    """Both hamstrings heads at one instant: the femur z axis in the tibia frame (zx, zy, zz), each head's unit pull
    and moment per N (medial mu, mm; lateral lu, lm; tibia frame, at the tibia origin) and the pair's flexing moment
    per N of hamstrings force, the pull split share : 1 - share (m)."""
    zx = t00 * f02 + t10 * f12 + t20 * f22
    zy = t01 * f02 + t11 * f12 + t21 * f22
    zz = t02 * f02 + t12 * f12 + t22 * f22
    P = (r1[0], r1[1], r1[2], r1[3], r1[4], r1[5], r1[6], r1[7], r1[8])
    mux, muy, muz, mmx, mmy, mmz = _hamstrings_head(pv, 32, P, r1[9], r1[10], r1[11], Ox, Oy, Oz,
                                                    t00, t01, t02, t10, t11, t12, t20, t21, t22)
    lux, luy, luz, lmx, lmy, lmz = _hamstrings_head(pv, 38, P, r1[9], r1[10], r1[11], Ox, Oy, Oz,
                                                    t00, t01, t02, t10, t11, t12, t20, t21, t22)
    flex = -(share * (mmx * zx + mmy * zy + mmz * zz) + (1.0 - share) * (lmx * zx + lmy * zy + lmz * zz))
    return (zx, zy, zz, P, mux, muy, muz, mmx, mmy, mmz, lux, luy, luz, lmx, lmy, lmz, flex)


@njit
def _support_state(sm, sl, c):
    """Sagittal balance and the compartment estimate with medial / lateral support forces sm, sl (N).

    c = (Eg, tone r, r, tone, foot loaded 1/0, hamstrings flexor arm per N, hamstrings' Fy and Mx per N, medial and
    lateral flexor moment per N, medial Fy and Mx per N, lateral Fy and Mx per N, base Fy, base Mx, w, zq) (tibia
    frame, N, N.m, m).  Returns (Q, H, unbalanced, medial, lateral): vastii, hamstrings, unbalanced flexor moment and
    the compartments' estimated forces (C +- M / w) / 2 with the compression C = Fy + Q and the frontal moment
    M = Mx - zq Q (the patellar tendon's pull acts zq lateral of the knee centre).
    """
    Eg, ta, arm, tone, loaded, flex, hy, hx, fm, fl, ym, xm, yl, xl, fy0, mx0, w, zq = c
    Es = Eg + sm * fm + sl * fl
    H = 0.0
    unbalanced = 0.0
    if Es >= ta:
        Q = Es / arm
    else:
        Q = tone
        if loaded == 0.0 and flex > MIN_FLEXOR_ARM:
            H = (ta - Es) / flex
        else:
            unbalanced = ta - Es
    C = fy0 + H * hy + sm * ym + sl * yl + Q
    Mx = mx0 + H * hx + sm * xm + sl * xl - zq * Q
    return Q, H, unbalanced, 0.5 * (C + Mx / w), 0.5 * (C - Mx / w)


@njit
def _support_gap(s, other, medial, c, f):
    """The supported compartment's estimate minus the margin f (N) with support force s on that side."""
    if medial:
        return _support_state(s, other, c)[3] - f
    return _support_state(other, s, c)[4] - f


@njit
def _support_side(other, medial, c, f):
    """The smallest force (N) of one side's support that raises its compartment's estimate to the margin f, the other
    side's force held at other.  The estimate is piecewise linear in it (one knee: the vastii switch between their
    tone and the moment balance where the required extensor moment crosses tone r), so the root is exact."""
    g0 = _support_gap(0.0, other, medial, c, f)
    if g0 >= 0.0:
        return 0.0
    fs = c[8] if medial else c[9]
    Es0 = c[0] + other * (c[9] if medial else c[8])
    sb = (c[1] - Es0) / fs if fs != 0.0 else -1.0
    if sb > 0.0:
        gb = _support_gap(sb, other, medial, c, f)
        if gb >= 0.0:
            return -g0 * sb / (gb - g0)
        slope = _support_gap(sb + 1.0, other, medial, c, f) - gb
        return sb - gb / slope if slope > MIN_SUPPORT_GAIN else 0.0
    slope = _support_gap(1.0, other, medial, c, f) - g0
    return -g0 / slope if slope > MIN_SUPPORT_GAIN else 0.0


@njit
def limb_values(t, add, irot, ant, sup, lat, arm, pv, M, S, work, out):
    """The limb at time t (s): outputs in limb.OUTPUT_FIELDS order into out (N_OUT,).

    add, irot: knee secondary rotations (rad); ant, sup, lat: translations (m, femur frame); arm: the knee's
    extensor moment arm (m, > 0); pv: packed constants (PV); M: (2K + 2, 3 * N_CHANNELS) shifted series
    coefficients; S: (7, n) stance cosine series; work: scratch of >= 2K + 2 + 3 * N_CHANNELS + n + 7.
    Returns 1 in stance, 0 in swing, -1 if an output is not finite.
    """
    T, h = pv[0], pv[1]
    nrow = M.shape[0]
    K = (nrow - 2) // 2
    ncol = M.shape[1]
    n = t / T
    p = n % 1.0
    cs = work[0:nrow]
    q = work[nrow:nrow + ncol]
    for k in range(K):
        x = 2.0 * 3.141592653589793 * (k + 1) * p
        cs[k] = cos(x)
        cs[K + k] = sin(x)
    cs[2 * K] = 1.0
    cs[2 * K + 1] = n
    for j in range(ncol):
        acc = 0.0
        for i in range(nrow):
            acc += cs[i] * M[i, j]
        q[j] = acc
    ca, sa, ci, si = cos(add), sin(add), cos(irot), sin(irot)
    kx0, ky0, kz0 = pv[6], pv[7], pv[8]
    kox, koy, koz = kx0 + ant, ky0 + sup, kz0 + lat
    g = (pv[9], pv[10], pv[11], pv[12], pv[13], pv[14], pv[15], pv[16], pv[17], pv[18], pv[19], pv[20])
    r0 = _row(q, 0, ca, sa, ci, si, kox, koy, koz, g)
    r1 = _row(q, N_CHANNELS, ca, sa, ci, si, kox, koy, koz, g)
    r2 = _row(q, 2 * N_CHANNELS, ca, sa, ci, si, kox, koy, koz, g)
    ih = 1.0 / h
    ih2 = 1.0 / (h * h)
    # Newton-Euler of shank (t_) and foot (u_): rows 0, 1, 2 = t - h, t, t + h; R row-major, foot = tibia Rz(ankle)
    Ox, Oy, Oz = r1[24], r1[25], r1[26]
    gy = -GRAVITY
    ms, mf = pv[21], pv[22]
    Isx, Isy, Isz = pv[23], pv[24], pv[25]
    Ifx, Ify, Ifz = pv[26], pv[27], pv[28]
    (t000, t001, t002, t010, t011, t012, t020, t021, t022, u000, u010, u020, u001, u011, u021, s0x, s0y, s0z, c0x, c0y, c0z) = r0[27:48]
    (t100, t101, t102, t110, t111, t112, t120, t121, t122, u100, u110, u120, u101, u111, u121, s1x, s1y, s1z, c1x, c1y, c1z) = r1[27:48]
    (t200, t201, t202, t210, t211, t212, t220, t221, t222, u200, u210, u220, u201, u211, u221, s2x, s2y, s2z, c2x, c2y, c2z) = r2[27:48]
    t_fx = ms * (0.0 - (s2x - 2.0 * s1x + s0x) * ih2)
    t_fy = ms * (gy - (s2y - 2.0 * s1y + s0y) * ih2)
    t_fz = ms * (0.0 - (s2z - 2.0 * s1z + s0z) * ih2)
    t_vmx = 0.5 * ((t120 * t010 + t121 * t011 + t122 * t012) - (t110 * t020 + t111 * t021 + t112 * t022)) * ih
    t_vmy = 0.5 * ((t100 * t020 + t101 * t021 + t102 * t022) - (t120 * t000 + t121 * t001 + t122 * t002)) * ih
    t_vmz = 0.5 * ((t110 * t000 + t111 * t001 + t112 * t002) - (t100 * t010 + t101 * t011 + t102 * t012)) * ih
    t_vpx = 0.5 * ((t220 * t110 + t221 * t111 + t222 * t112) - (t210 * t120 + t211 * t121 + t212 * t122)) * ih
    t_vpy = 0.5 * ((t200 * t120 + t201 * t121 + t202 * t122) - (t220 * t100 + t221 * t101 + t222 * t102)) * ih
    t_vpz = 0.5 * ((t210 * t100 + t211 * t101 + t212 * t102) - (t200 * t110 + t201 * t111 + t202 * t112)) * ih
    t_wx = 0.5 * (t_vmx + t_vpx)
    t_ax = (t_vpx - t_vmx) * ih
    t_wy = 0.5 * (t_vmy + t_vpy)
    t_ay = (t_vpy - t_vmy) * ih
    t_wz = 0.5 * (t_vmz + t_vpz)
    t_az = (t_vpz - t_vmz) * ih
    t_bx = t100 * t_wx + t110 * t_wy + t120 * t_wz
    t_cx = t100 * t_ax + t110 * t_ay + t120 * t_az
    t_by = t101 * t_wx + t111 * t_wy + t121 * t_wz
    t_cy = t101 * t_ax + t111 * t_ay + t121 * t_az
    t_bz = t102 * t_wx + t112 * t_wy + t122 * t_wz
    t_cz = t102 * t_ax + t112 * t_ay + t122 * t_az
    t_lx, t_ly, t_lz = Isx * t_bx, Isy * t_by, Isz * t_bz
    t_qx = Isx * t_cx + t_by * t_lz - t_bz * t_ly
    t_qy = Isy * t_cy + t_bz * t_lx - t_bx * t_lz
    t_qz = Isz * t_cz + t_bx * t_ly - t_by * t_lx
    t_Tx = t100 * t_qx + t101 * t_qy + t102 * t_qz
    t_Ty = t110 * t_qx + t111 * t_qy + t112 * t_qz
    t_Tz = t120 * t_qx + t121 * t_qy + t122 * t_qz
    t_dx, t_dy, t_dz = s1x - Ox, s1y - Oy, s1z - Oz
    u_fx = mf * (0.0 - (c2x - 2.0 * c1x + c0x) * ih2)
    u_fy = mf * (gy - (c2y - 2.0 * c1y + c0y) * ih2)
    u_fz = mf * (0.0 - (c2z - 2.0 * c1z + c0z) * ih2)
    u_vmx = 0.5 * ((u120 * u010 + u121 * u011 + t122 * t012) - (u110 * u020 + u111 * u021 + t112 * t022)) * ih
    u_vmy = 0.5 * ((u100 * u020 + u101 * u021 + t102 * t022) - (u120 * u000 + u121 * u001 + t122 * t002)) * ih
    u_vmz = 0.5 * ((u110 * u000 + u111 * u001 + t112 * t002) - (u100 * u010 + u101 * u011 + t102 * t012)) * ih
    u_vpx = 0.5 * ((u220 * u110 + u221 * u111 + t222 * t112) - (u210 * u120 + u211 * u121 + t212 * t122)) * ih
    u_vpy = 0.5 * ((u200 * u120 + u201 * u121 + t202 * t122) - (u220 * u100 + u221 * u101 + t222 * t102)) * ih
    u_vpz = 0.5 * ((u210 * u100 + u211 * u101 + t212 * t102) - (u200 * u110 + u201 * u111 + t202 * t112)) * ih
    u_wx = 0.5 * (u_vmx + u_vpx)
    u_ax = (u_vpx - u_vmx) * ih
    u_wy = 0.5 * (u_vmy + u_vpy)
    u_ay = (u_vpy - u_vmy) * ih
    u_wz = 0.5 * (u_vmz + u_vpz)
    u_az = (u_vpz - u_vmz) * ih
    u_bx = u100 * u_wx + u110 * u_wy + u120 * u_wz
    u_cx = u100 * u_ax + u110 * u_ay + u120 * u_az
    u_by = u101 * u_wx + u111 * u_wy + u121 * u_wz
    u_cy = u101 * u_ax + u111 * u_ay + u121 * u_az
    u_bz = t102 * u_wx + t112 * u_wy + t122 * u_wz
    u_cz = t102 * u_ax + t112 * u_ay + t122 * u_az
    u_lx, u_ly, u_lz = Ifx * u_bx, Ify * u_by, Ifz * u_bz
    u_qx = Ifx * u_cx + u_by * u_lz - u_bz * u_ly
    u_qy = Ify * u_cy + u_bz * u_lx - u_bx * u_lz
    u_qz = Ifz * u_cz + u_bx * u_ly - u_by * u_lx
    u_Tx = u100 * u_qx + u101 * u_qy + t102 * u_qz
    u_Ty = u110 * u_qx + u111 * u_qy + t112 * u_qz
    u_Tz = u120 * u_qx + u121 * u_qy + t122 * u_qz
    u_dx, u_dy, u_dz = c1x - Ox, c1y - Oy, c1z - Oz
    Fx, Fy, Fz = t_fx + u_fx, t_fy + u_fy, t_fz + u_fz
    Mx = t_dy * t_fz - t_dz * t_fy - t_Tx + (u_dy * u_fz - u_dz * u_fy - u_Tx)
    My = t_dz * t_fx - t_dx * t_fz - t_Ty + (u_dz * u_fx - u_dx * u_fz - u_Ty)
    Mz = t_dx * t_fy - t_dy * t_fx - t_Tz + (u_dx * u_fy - u_dy * u_fx - u_Tz)
    # stance: ground reaction at the centre of pressure (nominal limb: no knee secondary motion)
    sf = pv[2]
    in_stance = p < sf
    gx = gyr = gz = 0.0
    rx = ry = rz = free = 0.0   # centre of pressure - O (m, ground) and the free moment (N.m, about y)
    if in_stance:
        nk = S.shape[1]
        s = p / sf
        buf = work[nrow + ncol:nrow + ncol + nk]
        for k in range(nk):
            buf[k] = cos(3.141592653589793 * k * s)
        st = work[nrow + ncol + nk:nrow + ncol + nk + 7]
        for i in range(7):
            acc = 0.0
            for k in range(nk):
                acc += S[i, k] * buf[k]
            st[i] = acc
        if st[1] > 0.0:   # the series may dip below zero at the very ends
            bw = pv[3]
            gx, gyr, gz = bw * st[0], bw * st[1], bw * st[2]
            sc = pv[5]
            vx, vy, vz = sc * st[3], sc * st[4], sc * st[5]
            # cop = p_hip + R_femur (knee + Rz(-flexion) (ankle + Rz(ankle) v)), row 1
            kf, af = q[N_CHANNELS + 9], q[N_CHANNELS + 10]
            c, s_ = cos(af), sin(af)
            ax, ay, az = pv[12], pv[13], pv[14]
            bx, by, bz = ax + c * vx - s_ * vy, ay + s_ * vx + c * vy, az + vz
            c, s_ = cos(kf), sin(kf)
            ex, ey, ez = kx0 + c * bx + s_ * by, ky0 - s_ * bx + c * by, kz0 + bz
            rx = r1[12] + r1[15] * ex + r1[16] * ey + r1[17] * ez - Ox
            ry = r1[13] + r1[18] * ex + r1[19] * ey + r1[20] * ez - Oy
            rz = r1[14] + r1[21] * ex + r1[22] * ey + r1[23] * ez - Oz
            Fx += gx
            Fy += gyr
            Fz += gz
            Mx += ry * gz - rz * gyr
            free = pv[4] * st[6]
            My += rz * gx - rx * gz + free
            Mz += rx * gyr - ry * gx
    t00, t01, t02, t10, t11, t12, t20, t21, t22 = t100, t101, t102, t110, t111, t112, t120, t121, t122
    f01, f02, f11, f12, f20, f21, f22 = r1[16], r1[17], r1[19], r1[20], r1[21], r1[22], r1[23]
    # extensor moment the motion requires: -M about the femur's z axis (flexion is about -z)
    E = -(Mx * f02 + My * f12 + Mz * f22)
    G = 0.0
    Eg = E   # the extensor moment the vastii balance: E plus the gastrocnemius' knee flexor moment
    if pv[29] != 0.0 and pv[44] != 0.0 and gyr > 0.0:
        # foot free body about the ankle centre A (O + R_tibia ankle): the plantarflexor moment the muscles supply,
        # P = M_A . z_tibia (external dorsiflexing moment of the foot's weight, inertia and the ground reaction)
        dAx = t00 * pv[12] + t01 * pv[13] + t02 * pv[14]
        dAy = t10 * pv[12] + t11 * pv[13] + t12 * pv[14]
        dAz = t20 * pv[12] + t21 * pv[13] + t22 * pv[14]
        Ax, Ay, Az = Ox + dAx, Oy + dAy, Oz + dAz
        ffx, ffy, ffz = u_fx + gx, u_fy + gyr, u_fz + gz
        mfx = u_dy * u_fz - u_dz * u_fy - u_Tx + (ry * gz - rz * gyr)
        mfy = u_dz * u_fx - u_dx * u_fz - u_Ty + (rz * gx - rx * gz + free)
        mfz = u_dx * u_fy - u_dy * u_fx - u_Tz + (rx * gyr - ry * gx)
        Pf = ((mfx - (dAy * ffz - dAz * ffy)) * t02 + (mfy - (dAz * ffx - dAx * ffz)) * t12
             + (mfz - (dAx * ffy - dAy * ffx)) * t22)
        if Pf > 0.0:
            # the calcaneus point (foot frame: x, y columns u, z = tibia z), ground
            iAx = u100 * pv[53] + u101 * pv[54] + t02 * pv[55]
            iAy = u110 * pv[53] + u111 * pv[54] + t12 * pv[55]
            iAz = u120 * pv[53] + u121 * pv[54] + t22 * pv[55]
            ix, iy, iz = Ax + iAx, Ay + iAy, Az + iAz
            mx_, my_, mz_ = _gastrocnemius_head(pv, 47, r1[12], r1[13], r1[14], r1[15], r1[16], r1[17], r1[18], r1[19],
                                                r1[20], r1[21], r1[22], r1[23], ix, iy, iz)
            lx_, ly_, lz_ = _gastrocnemius_head(pv, 50, r1[12], r1[13], r1[14], r1[15], r1[16], r1[17], r1[18], r1[19],
                                                r1[20], r1[21], r1[22], r1[23], ix, iy, iz)
            gs = pv[46]
            wx, wy, wz = gs * mx_ + (1.0 - gs) * lx_, gs * my_ + (1.0 - gs) * ly_, gs * mz_ + (1.0 - gs) * lz_
            # plantarflexor moment arm per N: -((i - A) x w) . z_tibia
            parm = -((iAy * wz - iAz * wy) * t02 + (iAz * wx - iAx * wz) * t12 + (iAx * wy - iAy * wx) * t22)
            if parm > MIN_PLANTARFLEXOR_ARM:
                G = pv[45] * Pf / parm
                dix, diy, diz = ix - Ox, iy - Oy, iz - Oz
                gmx, gmy, gmz = G * (diy * wz - diz * wy), G * (diz * wx - dix * wz), G * (dix * wy - diy * wx)
                Fx += G * wx
                Fy += G * wy
                Fz += G * wz
                Mx += gmx
                My += gmy
                Mz += gmz
                Eg = E - (gmx * f02 + gmy * f12 + gmz * f22)
    FTx = t00 * Fx + t10 * Fy + t20 * Fz
    FTy = t01 * Fx + t11 * Fy + t21 * Fz
    FTz = t02 * Fx + t12 * Fy + t22 * Fz
    MTx = t00 * Mx + t10 * My + t20 * Mz
    MTy = t01 * Mx + t11 * My + t21 * Mz
    MTz = t02 * Mx + t12 * My + t22 * Mz
    H = 0.0
    Sm = Sl = 0.0
    if pv[29] == 0.0:
        Q = max(E, 0.0) / arm
        unbalanced = max(-E, 0.0)
    elif pv[_SUPPORT] != 0.0:
        # frontal support: the medial (gracilis line) or lateral (biceps femoris line) muscles pull just enough that
        # the compression C = Fy + Q keeps the margin on the compartment the frontal moment unloads, with the
        # sagittal balance (vastii, swing hamstrings) redone for their flexor moment
        tone, share = pv[30], pv[31]
        (zx, zy, zz, P, mux, muy, muz, mmx, mmy, mmz, lux, luy, luz, lmx, lmy, lmz,
         flex) = _hamstrings_pair(pv, r1, Ox, Oy, Oz, t00, t01, t02, t10, t11, t12, t20, t21, t22, f02, f12, f22, share)
        aux, auy, auz, amx, amy, amz = _hamstrings_head(pv, _SUP_MED, P, r1[9], r1[10], r1[11], Ox, Oy, Oz,
                                                        t00, t01, t02, t10, t11, t12, t20, t21, t22)
        bux, buy, buz, bmx, bmy, bmz = _hamstrings_head(pv, _SUP_LAT, P, r1[9], r1[10], r1[11], Ox, Oy, Oz,
                                                        t00, t01, t02, t10, t11, t12, t20, t21, t22)
        c = (Eg, tone * arm, arm, tone, 1.0 if gyr > 0.0 else 0.0, flex,
             share * muy + (1.0 - share) * luy, share * mmx + (1.0 - share) * lmx,
             -(amx * zx + amy * zy + amz * zz), -(bmx * zx + bmy * zy + bmz * zz),
             auy, amx, buy, bmx, FTy, MTx, pv[_SUPPORT + 2], pv[_SUP_ZQ])
        if pv[_SUP_GIVEN] != 0.0:   # the forces decided on the nominal limb (LimbEvaluator.values)
            Sm, Sl = pv[_SUP_GIVEN + 1], pv[_SUP_GIVEN + 2]
        else:
            f = pv[_SUPPORT + 1]
            for _ in range(SUPPORT_PASSES):
                Sm = _support_side(Sl, True, c, f)
                Sl = _support_side(Sm, False, c, f)
        Q, H, unbalanced, _cm, _cl = _support_state(Sm, Sl, c)
        hm, hl = share * H, (1.0 - share) * H
        FTx += hm * mux + hl * lux + Sm * aux + Sl * bux
        FTy += hm * muy + hl * luy + Sm * auy + Sl * buy
        FTz += hm * muz + hl * luz + Sm * auz + Sl * buz
        MTx += hm * mmx + hl * lmx + Sm * amx + Sl * bmx
        MTy += hm * mmy + hl * lmy + Sm * amy + Sl * bmy
        MTz += hm * mmz + hl * lmz + Sm * amz + Sl * bmz
    else:
        tone, share = pv[30], pv[31]
        if Eg >= tone * arm:
            Q, unbalanced = Eg / arm, 0.0
        elif gyr > 0.0:
            # foot loaded: the stance flexor moment beyond the gastrocnemius' (if modelled) is left unbalanced
            Q, unbalanced = tone, tone * arm - Eg
        else:
            Q = tone
            (_zx, _zy, _zz, _P, mux, muy, muz, mmx, mmy, mmz, lux, luy, luz, lmx, lmy, lmz,
             flex) = _hamstrings_pair(pv, r1, Ox, Oy, Oz, t00, t01, t02, t10, t11, t12, t20, t21, t22, f02, f12, f22, share)
            if flex > MIN_FLEXOR_ARM:
                H = (tone * arm - Eg) / flex
                unbalanced = 0.0
                hm, hl = share * H, (1.0 - share) * H
                FTx += hm * mux + hl * lux
                FTy += hm * muy + hl * luy
                FTz += hm * muz + hl * luz
                MTx += hm * mmx + hl * lmx
                MTy += hm * mmy + hl * lmy
                MTz += hm * mmz + hl * lmz
            else:
                unbalanced = max(tone * arm - Eg, 0.0)
    out[0], out[1], out[2] = r1[12], r1[13], r1[14]
    out[3], out[4], out[5] = atan2(-f01, f11), atan2(f21, hypot(f20, f22)), atan2(-f20, f22)
    out[6], out[7] = q[N_CHANNELS + 9], Q
    out[8], out[9], out[10], out[11], out[12], out[13] = FTx, FTy, FTz, MTx, MTy, MTz
    out[14], out[15], out[16] = unbalanced, E, p
    out[17], out[18], out[19], out[20], out[21] = gx, gyr, gz, H, G
    out[22], out[23] = Sm, Sl
    total = 0.0
    for i in range(N_OUT):
        total += out[i]
    if not (-inf < total < inf):
        return -1
    return 1 if in_stance else 0
