"""Meniscal rims: a compliant elastic-foundation wedge around each compartment's contact centre on its tibial plane.

Each meniscus is an annulus fixed to the tibia on its compartment's plane (Packed.plane_normal / plane_offset,
tibia frame), centred at c(flexion) = c0 + flexion * dc/dflexion (tibia-frame x, z; the menisci move back with
flexion). A femoral face centre t (tibia frame) at height y = n . t - offset above the plane and at the elliptic
radial distance r = sqrt(dx^2 + (kappa dz)^2) from the centre (dx, dz = t_x - c_x, t_z - c_z; kappa = inner
AP radius / inner ML radius) lies u = r - r_in beyond the rim's inner edge (r_in: inner AP radius). The rim's
surface rises from the plane at u = 0 with slope s to the rim height h_max: h(u) = s u^2 / (2 w) over the first
w (m) (C1 start), then linear, then rounding off over the last w to the flat top h_max (C1, piecewise quadratic
and linear). The face compresses the rim by d = h(u) - y (d > 0), with the energy

    V = 1/2 k_m A g(u) d^2

of an elastic foundation of stiffness k_m (N/m3; softer than the cartilage) over the face area A, where the
smoothstep g(u) = 3 v^2 - 2 v^3 (v = u / w clipped to [0, 1]) lets the rim's thin inner edge carry nothing at
u = 0 (a face below the plane there would otherwise enter with a jump of force). The force on the tibia
(tibia frame) at the face centre is +grad_t V = k_m A [(g'(u) d^2 / 2 + g d h'(u)) grad u - g d n]: the normal
part pushes the tibia away, the radial part pushes the femur back towards the centre, which is what makes
compression resist antero-posterior translation and axial rotation (the condyle climbs the wedge).

Kind "mobile" (Packed.men_on = 2): each meniscus also slides along its plane, by m = (m_x, m_z) (tibia frame x, z; the y
component keeps it on the plane), held by its horn attachments with the radial energy V_h(|m|) of a toe-then-linear law
(force k_h s^2 / (2 e) for s = |m| <= e, k_h (s - e / 2) beyond, plus HORN_FLOOR k_h s from zero; k_h: horn stiffness N/m,
e: horn slack m). At every pose m is the minimum of V(q, m) + V_h(m) (:func:`mobile_solve`, Newton on the 2 unknowns);
the rims' force is theirs at that m (envelope theorem: Q = -dW/dq with W(q) = min_m), and its derivative adds the
meniscus's response dm/dq = H^-1 P^T sum K dt/dq (H = P^T (sum K) P + V_h'' the reduced Hessian, P the plane's in-plane
basis): unloaded, the condyle carries the meniscus with it over the slack (the drawer is not stopped by a fixed wedge);
pressed into it, the meniscus is dragged against the horns. Horn attachments measured in tension: linear stiffness
190-420 N/mm (Pina Pina et al., "Analysis of the efforts on the horns of the menisci of the human knee", HFSP J).
The last solution is kept in the solve's data (mechanics.data.Data.men_shift) as the next solve's start.

Written for real and complex arguments (the complex step): every branch is chosen on real parts and every
operation is analytic (cmath.sqrt). Faces are culled per block (Packed.men_block: femur-frame bounding spheres
of spatially sorted runs of Packed.men_order) at the real parts of the pose before any face is evaluated.
"""

from __future__ import annotations

import cmath

import numpy as np

from ..core.jit import njit
from .kinematics import add_tibia_point_force_jacobian, tibia_pose

# Packed.men_geom columns, one row per compartment (SI units, tibia frame)
MEN_CX, MEN_CZ = 0, 1            # m, centre at full extension
MEN_DCX, MEN_DCZ = 2, 3          # m/rad, centre travel per radian of flexion
MEN_RIN = 4                      # m, inner radius (antero-posterior semi-axis)
MEN_KAPPA = 5                    # 1, inner AP radius / inner ML radius
MEN_WIDTH = 6                    # m, transition width w (rounding of the wedge's foot and top, and the weight ramp)
MEN_SLOPE = 7                    # 1, wedge slope s (tan of the wedge angle)
MEN_HEIGHT = 8                   # m, rim height h_max
MEN_K = 9                        # N/m3, foundation stiffness
MEN_KH = 10                      # N/m, horn-attachment stiffness (kind "mobile"; 0 for "rim")
MEN_SLACK = 11                   # m, the horns' free excursion (toe region) before they take up (kind "mobile")
N_MEN_GEOM = 12
N_MEN_LAW = 12                   # the law's columns (MEN_CX..MEN_SLACK), read into tuples
# kind "mobile": the horns act from zero displacement with this fraction of MEN_KH (so that an unloaded meniscus has
# one position), on top of their toe-then-linear law
HORN_FLOOR = 0.02
MOBILE_TOL = 1e-13               # m, the inner solve's step at convergence
MOBILE_ITER = 60
# Packed.men_block columns
BLK_START, BLK_STOP, BLK_X, BLK_Y, BLK_Z, BLK_R, BLK_COMP = 0, 1, 2, 3, 4, 5, 6
N_BLK_COLS = 7
# per-compartment meniscus record (2, N_MEN_REC), tibia frame
REC_FORCE = 0                    # N, normal force on the rim
REC_COP_X, REC_COP_Y, REC_COP_Z = 1, 2, 3   # N.m, force-weighted point on the rim surface
REC_AREA = 4                     # m2, loaded area
REC_PEAK = 5                     # Pa, peak pressure
REC_FACES = 6                    # faces in contact
N_MEN_REC = 7


@njit
def rim_profile(u, w, s, hmax):
    """Rim height h (m) and slope dh/du at u (m beyond the inner edge, float or complex; branches on u.real):
    a quadratic foot over w, a line of slope s, a quadratic rounding over w to the flat top hmax (C1)."""
    length = hmax / s - w                    # the linear part, >= 0 (loader)
    ur = u.real
    if ur <= 0.0:
        return 0.0 * u, 0.0 * u
    if ur < w:
        return 0.5 * s * u * u / w, s * u / w
    if ur < w + length:
        return s * (u - 0.5 * w), s + 0.0 * u
    if ur < 2.0 * w + length:
        v = 2.0 * w + length - u
        return hmax - 0.5 * s * v * v / w, s * v / w
    return hmax + 0.0 * u, 0.0 * u


@njit
def rim_weight(u, w):
    """Smoothstep weight g (1) and dg/du (1/m) of the rim's inner edge, 0 at u <= 0, 1 at u >= w."""
    ur = u.real
    if ur <= 0.0:
        return 0.0 * u, 0.0 * u
    if ur >= w:
        return 1.0 + 0.0 * u, 0.0 * u
    v = u / w
    return v * v * (3.0 - 2.0 * v), 6.0 * v * (1.0 - v) / w


@njit
def rim_profile_jet(u, w, s, hmax):
    """rim_profile at real u > 0 with the curvature: h, dh/du, d2h/du2."""
    length = hmax / s - w
    if u < w:
        return 0.5 * s * u * u / w, s * u / w, s / w
    if u < w + length:
        return s * (u - 0.5 * w), s, 0.0
    if u < 2.0 * w + length:
        v = 2.0 * w + length - u
        return hmax - 0.5 * s * v * v / w, s * v / w, -s / w
    return hmax, 0.0, 0.0


@njit
def rim_weight_jet(u, w):
    """rim_weight at real u > 0 with the curvature: g, dg/du, d2g/du2."""
    if u >= w:
        return 1.0, 0.0, 0.0
    v = u / w
    return v * v * (3.0 - 2.0 * v), 6.0 * v * (1.0 - v) / w, (6.0 - 12.0 * v) / (w * w)


@njit
def rim_face_jet(geom, n, offset, flexion, t, area):
    """:func:`rim_face` in real arithmetic at the real face centre t (3 floats, tibia frame) with the force's derivative
    K = d f / d t (the energy's Hessian, 9-tuple row-major, N/m): the complex step's first order, f(t + i e) = f + i K e,
    exact to round-off, without complex arithmetic. Returns (engaged, force (3), K (9), compression d (m), weight g)."""
    cx = geom[MEN_CX] + flexion * geom[MEN_DCX]
    cz = geom[MEN_CZ] + flexion * geom[MEN_DCZ]
    kappa = geom[MEN_KAPPA]
    k2 = kappa * kappa
    w = geom[MEN_WIDTH]
    dx, dz = t[0] - cx, t[2] - cz
    r = np.sqrt(dx * dx + k2 * dz * dz)
    u = r - geom[MEN_RIN]
    zero3 = (0.0, 0.0, 0.0)
    zero9 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if u <= 0.0:
        return False, zero3, zero9, 0.0, 0.0
    y = n[0] * t[0] + n[1] * t[1] + n[2] * t[2] - offset
    h, dh, ddh = rim_profile_jet(u, w, geom[MEN_SLOPE], geom[MEN_HEIGHT])
    d = h - y
    if d <= 0.0:
        return False, zero3, zero9, 0.0, 0.0
    g, dg, ddg = rim_weight_jet(u, w)
    ka = geom[MEN_K] * area
    a0, a2 = dx / r, k2 * dz / r                        # grad u = (a0, 0, a2)
    A = 0.5 * dg * d * d + g * d * dh                   # coefficient of grad u in f / ka
    B = g * d                                           # coefficient of -n
    f = (ka * (A * a0 - B * n[0]), -ka * B * n[1], ka * (A * a2 - B * n[2]))
    # dA/dt = Au grad u + Ad grad d, dB/dt = Bu grad u + g grad d, grad d = dh grad u - n
    Au = 0.5 * ddg * d * d + 2.0 * dg * d * dh + g * d * ddh - dg * d * dh   # d/du at fixed d
    Ad = dg * d + g * dh
    Bu = dg * d
    # grad A, grad B as 3-vectors
    ga = (Au * a0 + Ad * (dh * a0 - n[0]), Ad * (-n[1]), Au * a2 + Ad * (dh * a2 - n[2]))
    gb = (Bu * a0 + g * (dh * a0 - n[0]), g * (-n[1]), Bu * a2 + g * (dh * a2 - n[2]))
    # Hessian of u: (diag(1, 0, k2) - grad u grad u^T) / r
    ir = 1.0 / r
    hu = ((1.0 - a0 * a0) * ir, 0.0, -a0 * a2 * ir, 0.0, 0.0, 0.0, -a0 * a2 * ir, 0.0, (k2 - a2 * a2) * ir)
    au = (a0, 0.0, a2)
    K = (ka * (au[0] * ga[0] + A * hu[0] - n[0] * gb[0]), ka * (au[0] * ga[1] + A * hu[1] - n[0] * gb[1]),
         ka * (au[0] * ga[2] + A * hu[2] - n[0] * gb[2]),
         ka * (au[1] * ga[0] + A * hu[3] - n[1] * gb[0]), ka * (au[1] * ga[1] + A * hu[4] - n[1] * gb[1]),
         ka * (au[1] * ga[2] + A * hu[5] - n[1] * gb[2]),
         ka * (au[2] * ga[0] + A * hu[6] - n[2] * gb[0]), ka * (au[2] * ga[1] + A * hu[7] - n[2] * gb[1]),
         ka * (au[2] * ga[2] + A * hu[8] - n[2] * gb[2]))
    return True, f, K, d, g


@njit
def rim_face(geom, n, offset, flexion, t, area):
    """One face on one rim. geom: the compartment's Packed.men_geom row; n: plane normal (3-tuple, tibia frame);
    offset: plane offset (m); flexion (rad); t: face centre (complex 3-tuple, tibia frame); area (m2).

    Returns (engaged, energy J, force on the tibia (3 complex, tibia frame, N), compression d (m), weight g):
    engaged = False (and zeros) when the face does not touch the rim at the real parts."""
    z = 0j
    cx = geom[MEN_CX] + flexion * geom[MEN_DCX]
    cz = geom[MEN_CZ] + flexion * geom[MEN_DCZ]
    kappa = geom[MEN_KAPPA]
    w = geom[MEN_WIDTH]
    dx, dz = t[0] - cx, t[2] - cz
    r = cmath.sqrt(dx * dx + kappa * kappa * dz * dz)
    u = r - geom[MEN_RIN]
    if u.real <= 0.0:
        return False, z, (z, z, z), z, z
    y = n[0] * t[0] + n[1] * t[1] + n[2] * t[2] - offset
    h, dh = rim_profile(u, w, geom[MEN_SLOPE], geom[MEN_HEIGHT])
    d = h - y
    if d.real <= 0.0:
        return False, z, (z, z, z), z, z
    g, dg = rim_weight(u, w)
    ka = geom[MEN_K] * area
    radial = ka * (0.5 * dg * d * d + g * d * dh)      # coefficient of grad u
    normal = ka * g * d
    ux, uz = dx / r, kappa * kappa * dz / r            # grad u (in the tibia x, z)
    f = (radial * ux - normal * n[0], -normal * n[1], radial * uz - normal * n[2])
    return True, 0.5 * ka * g * d * d, f, d, g


@njit
def block_may_touch(geom, n, offset, flexion, R, p, centre, rad):
    """Whether any face of a block (femur-frame bounding sphere: centre (3 floats), radius rad, m) may touch its rim at
    the real pose R (9 real), p (3 real): within the rim height of the plane and reaching beyond the inner edge."""
    bx, by, bz = centre[0] - p[0], centre[1] - p[1], centre[2] - p[2]
    tx = R[0] * bx + R[3] * by + R[6] * bz
    ty = R[1] * bx + R[4] * by + R[7] * bz
    tz = R[2] * bx + R[5] * by + R[8] * bz
    low = n[0] * tx + n[1] * ty + n[2] * tz - offset - rad
    if low > geom[MEN_HEIGHT]:
        return False
    cx = geom[MEN_CX] + flexion * geom[MEN_DCX]
    cz = geom[MEN_CZ] + flexion * geom[MEN_DCZ]
    kappa = geom[MEN_KAPPA]
    # the elliptic distance grows at most max(1, kappa) times as fast as the Euclidean one; the rim rises with it
    reach = rad * max(1.0, kappa)
    u = np.sqrt((tx - cx) ** 2 + (kappa * (tz - cz)) ** 2) + reach - geom[MEN_RIN]
    if u <= 0.0:
        return False
    return low < rim_profile(u, geom[MEN_WIDTH], geom[MEN_SLOPE], geom[MEN_HEIGHT])[0]


@njit
def law_tuple(row):
    """A compartment's Packed.men_geom law columns (MEN_CX..MEN_SLACK) as a tuple (no array views in the face loops)."""
    return (row[0], row[1], row[2], row[3], row[4], row[5], row[6], row[7], row[8], row[9], row[10], row[11])


@njit
def plane_shift(n, mx, mz):
    """The displacement (3-tuple, tibia frame, m) along the plane of normal n whose x, z components are mx, mz."""
    return (mx, -(n[0] * mx + n[2] * mz) / n[1], mz)


@njit
def horn_energy(kh, slack, mx, mz):
    """Horn attachments of a mobile meniscus displaced by (mx, mz) (m, tibia x, z): energy (J), gradient (2, N) and
    Hessian (xx, xz, zz; N/m). Radial law in s = |(mx, mz)|: stiffness HORN_FLOOR kh from zero, plus the toe region
    of the ligaments (force kh s^2 / (2 slack) up to s = slack, then kh (s - slack / 2)), so that the meniscus travels
    almost freely over its slack and is then held at kh."""
    k0 = HORN_FLOOR * kh
    sq = mx * mx + mz * mz
    sd = np.sqrt(sq)
    if slack <= 0.0:
        e, de, dde = 0.5 * kh * sq, kh * sd, kh
    elif sd <= slack:
        e, de, dde = kh * sd * sq / (6.0 * slack), 0.5 * kh * sq / slack, kh * sd / slack
    else:
        e, de, dde = kh * (0.5 * sq - 0.5 * slack * sd + slack * slack / 6.0), kh * (sd - 0.5 * slack), kh
    e += 0.5 * k0 * sq
    de += k0 * sd
    dde += k0
    if sd < 1e-15:
        return e, 0.0, 0.0, dde, 0.0, dde
    ux, uz = mx / sd, mz / sd
    c = de / sd                                        # tangential stiffness
    return e, de * ux, de * uz, dde * ux * ux + c * (1.0 - ux * ux), (dde - c) * ux * uz, dde * uz * uz + c * (1.0 - uz * uz)


@njit
def rim_pass(m, ci, geom, n, offset, fl, R, p, sx, sy, sz):
    """One real pass over compartment ci's faces with its rim displaced by (sx, sy, sz) along its plane (tibia frame):
    (energy J, sum of the face forces on the tibia S (3, tibia frame, N), sum of their K = df/dt (9, N/m))."""
    # t - s = R^T (c - p - R s): the blocks are culled at the shifted tibia origin
    ps = (p[0] + R[0] * sx + R[1] * sy + R[2] * sz, p[1] + R[3] * sx + R[4] * sy + R[5] * sz, p[2] + R[6] * sx + R[7] * sy + R[8] * sz)
    v = 0.0
    S0, S1, S2 = 0.0, 0.0, 0.0
    K = np.zeros(9)
    blocks = m.men_block
    for b in range(blocks.shape[0]):
        if int(blocks[b, BLK_COMP]) != ci:
            continue
        if not block_may_touch(geom, n, offset, fl, R, ps, (blocks[b, BLK_X], blocks[b, BLK_Y], blocks[b, BLK_Z]), blocks[b, BLK_R]):
            continue
        for k in range(int(blocks[b, BLK_START]), int(blocks[b, BLK_STOP])):
            i = m.men_order[k]
            rx, ry, rz = m.face_centre[i, 0] - ps[0], m.face_centre[i, 1] - ps[1], m.face_centre[i, 2] - ps[2]
            t = (R[0] * rx + R[3] * ry + R[6] * rz, R[1] * rx + R[4] * ry + R[7] * rz, R[2] * rx + R[5] * ry + R[8] * rz)
            ok, f, Kf, d, g = rim_face_jet(geom, n, offset, fl, t, m.face_area[i])
            if not ok:
                continue
            v += 0.5 * geom[MEN_K] * m.face_area[i] * g * d * d
            S0, S1, S2 = S0 + f[0], S1 + f[1], S2 + f[2]
            for j in range(9):
                K[j] += Kf[j]
    return v, (S0, S1, S2), K


@njit
def reduced_hessian(K, px, pz, hxx, hxz, hzz):
    """P^T K P + horn Hessian (2x2 as xx, xz, zz) for P = [[1, 0], [px, pz], [0, 1]] (the plane's in-plane basis)."""
    # K P columns
    a0, a1 = K[0] + K[1] * px, K[3] + K[4] * px
    b0, b1, b2 = K[2] + K[1] * pz, K[5] + K[4] * pz, K[8] + K[7] * pz
    return a0 + px * a1 + hxx, b0 + px * b1 + hxz, b2 + pz * b1 + hzz


@njit
def mobile_solve(m, d, ci, geom, n, offset, fl, R, p):
    """Equilibrium displacement (mx, mz) (m, tibia x, z, along the plane) of compartment ci's mobile meniscus at the real
    pose: the minimum of the rim's energy plus the horns' (Newton's method on the 2 unknowns, from the stored last
    solution d.men_shift[ci], each step halved until the energy falls). Stores it there and returns
    (mx, mz, hxx, hxz, hzz): the reduced Hessian d2(energy)/dm2 there (N/m)."""
    kh, slack = geom[MEN_KH], geom[MEN_SLACK]
    px, pz = -n[0] / n[1], -n[2] / n[1]
    mx, mz = d.men_shift[ci, 0], d.men_shift[ci, 1]
    s3 = plane_shift(n, mx, mz)
    v, S, K = rim_pass(m, ci, geom, n, offset, fl, R, p, s3[0], s3[1], s3[2])
    eh, gx, gz, hxx, hxz, hzz = horn_energy(kh, slack, mx, mz)
    energy = v + eh
    for _ in range(MOBILE_ITER):
        # d(energy)/dm = -P^T S + horn gradient
        g0 = -(S[0] + px * S[1]) + gx
        g1 = -(S[2] + pz * S[1]) + gz
        a, b, c = reduced_hessian(K, px, pz, hxx, hxz, hzz)
        det = a * c - b * b
        if a <= 0.0 or det <= 0.0:
            # not convex here: a gradient step scaled by the horns' stiffness
            lam = HORN_FLOOR * kh + abs(a) + abs(c) + abs(b)
            d0, d1 = -g0 / lam, -g1 / lam
        else:
            d0, d1 = -(c * g0 - b * g1) / det, -(a * g1 - b * g0) / det
        step = np.sqrt(d0 * d0 + d1 * d1)
        if step > 5e-4:                              # at most 0.5 mm per step
            d0, d1 = d0 * 5e-4 / step, d1 * 5e-4 / step
            step = 5e-4
        accepted = False
        newton = not (a <= 0.0 or det <= 0.0)
        for _h in range(30):
            nx, nz = mx + d0, mz + d1
            s3 = plane_shift(n, nx, nz)
            v2, S2, K2 = rim_pass(m, ci, geom, n, offset, fl, R, p, s3[0], s3[1], s3[2])
            eh2, gx2, gz2, hxx2, hxz2, hzz2 = horn_energy(kh, slack, nx, nz)
            # near the minimum the energy cannot resolve the step: a small Newton step is taken as it is
            if v2 + eh2 <= energy or (newton and step < 1e-6) or step < MOBILE_TOL:
                accepted = True
                break
            d0, d1, step = 0.5 * d0, 0.5 * d1, 0.5 * step
        if not accepted:
            break
        mx, mz, energy = nx, nz, v2 + eh2
        S, K, gx, gz, hxx, hxz, hzz = S2, K2, gx2, gz2, hxx2, hxz2, hzz2
        if step < MOBILE_TOL:
            break
    d.men_shift[ci, 0], d.men_shift[ci, 1] = mx, mz
    a, b, c = reduced_hessian(K, px, pz, hxx, hxz, hzz)
    return mx, mz, a, b, c


@njit
def meniscus_contact(m, d, R, pt, flexion, record, out_men):
    """Force and moment (femur frame, about the tibia origin pt) of the meniscal rims on the tibia at the pose
    R (9 complex), pt (3 complex), flexion (rad, complex); zeros when the model has none (Packed.men_on = 0).
    Records per compartment into out_men (2, N_MEN_REC) when ``record``.

    Kind "mobile" (men_on = 2): each rim first slides along its plane to its equilibrium m* (:func:`mobile_solve`, real
    parts); the force is the rim's at m* (the horns act on the meniscus only). The complex step's imaginary part adds
    the meniscus's own response, dm = H^-1 P^T sum K e (implicit function theorem on d(energy)/dm = 0)."""
    fx, fy, fz, mx, my, mz = 0j, 0j, 0j, 0j, 0j, 0j
    if m.men_on == 0:
        return fx, fy, fz, mx, my, mz
    Rr = (R[0].real, R[1].real, R[2].real, R[3].real, R[4].real, R[5].real, R[6].real, R[7].real, R[8].real)
    pr = (pt[0].real, pt[1].real, pt[2].real)
    fl = flexion.real
    # per compartment: the rim's numbers and its plane as tuples (no array views in the loop)
    geoms = (law_tuple(m.men_geom[0]), law_tuple(m.men_geom[1]))
    pn = m.plane_normal
    normals = ((pn[0, 0], pn[0, 1], pn[0, 2]), (pn[1, 0], pn[1, 1], pn[1, 2]))
    mobile = m.men_on == 2
    imaginary = flexion.imag != 0.0
    for k in range(9):
        imaginary = imaginary or R[k].imag != 0.0
    for k in range(3):
        imaginary = imaginary or pt[k].imag != 0.0
    blocks = m.men_block
    for ci in range(2):
        geom, n, offset = geoms[ci], normals[ci], m.plane_offset[ci]
        s3 = (0.0, 0.0, 0.0)
        dmx, dmz = 0.0, 0.0
        px, pz = -n[0] / n[1], -n[2] / n[1]
        if mobile:
            smx, smz, ha, hb, hc = mobile_solve(m, d, ci, geom, n, offset, fl, Rr, pr)
            s3 = plane_shift(n, smx, smz)
        ps = (pr[0] + Rr[0] * s3[0] + Rr[1] * s3[1] + Rr[2] * s3[2], pr[1] + Rr[3] * s3[0] + Rr[4] * s3[1] + Rr[5] * s3[2],
              pr[2] + Rr[6] * s3[0] + Rr[7] * s3[1] + Rr[8] * s3[2])
        for sweep in range(2):
            if sweep == 0 and not (mobile and imaginary):
                continue
            KE0, KE1, KE2 = 0.0, 0.0, 0.0
            for b in range(blocks.shape[0]):
                if int(blocks[b, BLK_COMP]) != ci:
                    continue
                if not block_may_touch(geom, n, offset, fl, Rr, ps, (blocks[b, BLK_X], blocks[b, BLK_Y], blocks[b, BLK_Z]), blocks[b, BLK_R]):
                    continue
                for k in range(int(blocks[b, BLK_START]), int(blocks[b, BLK_STOP])):
                    i = m.men_order[k]
                    sx, sy, sz = m.face_centre[i, 0] - ps[0], m.face_centre[i, 1] - ps[1], m.face_centre[i, 2] - ps[2]
                    tr = (Rr[0] * sx + Rr[3] * sy + Rr[6] * sz, Rr[1] * sx + Rr[4] * sy + Rr[7] * sz, Rr[2] * sx + Rr[5] * sy + Rr[8] * sz)
                    ok, fr, K, dep, g = rim_face_jet(geom, n, offset, fl, tr, m.face_area[i])
                    if not ok:
                        continue
                    rx, ry, rz = m.face_centre[i, 0] - pt[0], m.face_centre[i, 1] - pt[1], m.face_centre[i, 2] - pt[2]
                    t = (R[0] * rx + R[3] * ry + R[6] * rz, R[1] * rx + R[4] * ry + R[7] * rz, R[2] * rx + R[5] * ry + R[8] * rz)
                    # the complex step's imaginary part of t, the centre's travel with a complex flexion included
                    e0 = t[0].imag - flexion.imag * geom[MEN_DCX]
                    e1 = t[1].imag
                    e2 = t[2].imag - flexion.imag * geom[MEN_DCZ]
                    if sweep == 0:
                        KE0 += K[0] * e0 + K[1] * e1 + K[2] * e2
                        KE1 += K[3] * e0 + K[4] * e1 + K[5] * e2
                        KE2 += K[6] * e0 + K[7] * e1 + K[8] * e2
                        continue
                    # the meniscus's own response moves the face relative to the rim by -P dm
                    e0, e1, e2 = e0 - dmx, e1 - (px * dmx + pz * dmz), e2 - dmz
                    f = (complex(fr[0], K[0] * e0 + K[1] * e1 + K[2] * e2), complex(fr[1], K[3] * e0 + K[4] * e1 + K[5] * e2),
                         complex(fr[2], K[6] * e0 + K[7] * e1 + K[8] * e2))
                    if record:
                        fn = geom[MEN_K] * m.face_area[i] * g * dep
                        out_men[ci, REC_FORCE] += fn
                        # the face centre moved onto the rim surface along the plane normal, in the tibia frame
                        out_men[ci, REC_COP_X] += fn * (tr[0] + dep * n[0] + s3[0])
                        out_men[ci, REC_COP_Y] += fn * (tr[1] + dep * n[1] + s3[1])
                        out_men[ci, REC_COP_Z] += fn * (tr[2] + dep * n[2] + s3[2])
                        out_men[ci, REC_AREA] += m.face_area[i]
                        out_men[ci, REC_PEAK] = max(out_men[ci, REC_PEAK], geom[MEN_K] * g * dep)
                        out_men[ci, REC_FACES] += 1.0
                    # tibia frame -> femur frame
                    gx = R[0] * f[0] + R[1] * f[1] + R[2] * f[2]
                    gy = R[3] * f[0] + R[4] * f[1] + R[5] * f[2]
                    gz = R[6] * f[0] + R[7] * f[1] + R[8] * f[2]
                    fx += gx
                    fy += gy
                    fz += gz
                    mx += ry * gz - rz * gy
                    my += rz * gx - rx * gz
                    mz += rx * gy - ry * gx
            if sweep == 0:
                # H dm = P^T sum K e
                r0, r1 = KE0 + px * KE1, KE2 + pz * KE1
                det = ha * hc - hb * hb
                dmx, dmz = (hc * r0 - hb * r1) / det, (ha * r1 - hb * r0) / det
    return fx, fy, fz, mx, my, mz


@njit
def meniscus_energy(m, d, R, pt, flexion):
    """Elastic energy (J) of the meniscal rims at the pose (complex; for Q = -dV/dq checks): every face scanned; a mobile
    meniscus at its equilibrium displacement (solved at the real parts), with its horns' energy."""
    v = 0j
    if m.men_on == 0:
        return v
    shifts = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    if m.men_on == 2:
        Rr = (R[0].real, R[1].real, R[2].real, R[3].real, R[4].real, R[5].real, R[6].real, R[7].real, R[8].real)
        pr = (pt[0].real, pt[1].real, pt[2].real)
        pn = m.plane_normal
        s = []
        for ci in range(2):
            geom = law_tuple(m.men_geom[ci])
            n = (pn[ci, 0], pn[ci, 1], pn[ci, 2])
            smx, smz, _, _, _ = mobile_solve(m, d, ci, geom, n, m.plane_offset[ci], flexion.real, Rr, pr)
            v += horn_energy(geom[MEN_KH], geom[MEN_SLACK], smx, smz)[0]
            s.append(plane_shift(n, smx, smz))
        shifts = (s[0], s[1])
    for i in range(m.face_area.shape[0]):
        ci = m.face_comp[i]
        sh = shifts[ci]
        rx, ry, rz = m.face_centre[i, 0] - pt[0], m.face_centre[i, 1] - pt[1], m.face_centre[i, 2] - pt[2]
        t = (R[0] * rx + R[3] * ry + R[6] * rz - sh[0], R[1] * rx + R[4] * ry + R[7] * rz - sh[1], R[2] * rx + R[5] * ry + R[8] * rz - sh[2])
        n = (m.plane_normal[ci, 0], m.plane_normal[ci, 1], m.plane_normal[ci, 2])
        ok, e, _, _, _ = rim_face(m.men_geom[ci], n, m.plane_offset[ci], flexion, t, m.face_area[i])
        if ok:
            v += e
    return v


def face_blocks(face_centre, face_comp, size=16):
    """Spatial blocks of the femoral faces for the rim's culling (numpy, at pack time): (order (n_face,) int64, blocks
    (n_block, N_BLK_COLS)): per compartment the faces split by recursive median cuts along the longest extent into runs of
    <= size faces; each block's run of ``order``, its bounding sphere (femur frame, m) and compartment."""
    order, blocks = [], []

    def split(idx, ci):
        pts = face_centre[idx]
        if len(idx) <= size:
            start = len(order)
            order.extend(idx.tolist())
            c = pts.mean(axis=0)
            blocks.append([start, len(order), c[0], c[1], c[2], float(np.sqrt(((pts - c) ** 2).sum(axis=1)).max()), ci])
            return
        axis = int(np.argmax(pts.max(axis=0) - pts.min(axis=0)))
        srt = idx[np.argsort(pts[:, axis], kind="stable")]
        half = len(srt) // 2
        split(srt[:half], ci)
        split(srt[half:], ci)

    for ci in (0, 1):
        idx = np.nonzero(np.asarray(face_comp) == ci)[0]
        if len(idx):
            split(idx, ci)
    return np.array(order, np.int64), np.array(blocks, float).reshape(-1, N_BLK_COLS)


@njit
def meniscus_jacobian(m, d, q, jac):
    """Add the meniscal rims' part of d(residual)/d(q[1:7]) at the real pose q (7,) to jac (6,6), analytic, in one real
    pass (the complex step of :func:`meniscus_contact` through the assembly costs six): per face r = c - p, t = R^T r,
    tibia-frame force f(t) with K = df/dt (:func:`rim_face_jet`), F = R f, M = r x F; dt/dq_j = -R^T (e_j x r) for the
    rotations (dF gains e_j x F), -R^T u_k for the translations (dM gains -u_k x F); Q = (E^T M, F). The same numbers
    as the complex step, for a caller that leaves the rims out of its complex passes.

    A mobile meniscus (men_on = 2) adds its response to the pose, the Schur complement of the energy in (q, m):
    dQ/dq += -B H^-1 P^T A, with A_j = sum K dt/dq_j, B the generalized force of the face forces K P per unit
    meniscus displacement, H the reduced Hessian of :func:`mobile_solve` (meniscus at its stored solution)."""
    if m.men_on == 0:
        return
    Rc, pc, Ec = tibia_pose(q.astype(np.complex128), m.knee_centre)
    R = (Rc[0].real, Rc[1].real, Rc[2].real, Rc[3].real, Rc[4].real, Rc[5].real, Rc[6].real, Rc[7].real, Rc[8].real)
    p = (pc[0].real, pc[1].real, pc[2].real)
    e1 = (Ec[1].real, Ec[4].real, Ec[7].real)       # adduction rate axis (femur frame)
    e2 = (Ec[2].real, Ec[5].real, Ec[8].real)       # internal-rotation rate axis
    fl = q[0]
    geoms = (law_tuple(m.men_geom[0]), law_tuple(m.men_geom[1]))
    pn = m.plane_normal
    normals = ((pn[0, 0], pn[0, 1], pn[0, 2]), (pn[1, 0], pn[1, 1], pn[1, 2]))
    mobile = m.men_on == 2
    blocks = m.men_block
    mcx, mcy, mcz = 0.0, 0.0, 0.0
    A = np.zeros((3, 5))
    B = np.zeros((5, 2))
    for ci in range(2):
        geom, n, offset = geoms[ci], normals[ci], m.plane_offset[ci]
        s3 = (0.0, 0.0, 0.0)
        px, pz = -n[0] / n[1], -n[2] / n[1]
        if mobile:
            smx, smz, ha, hb, hc = mobile_solve(m, d, ci, geom, n, offset, fl, R, p)
            s3 = plane_shift(n, smx, smz)
            A[:, :] = 0.0
            B[:, :] = 0.0
        ps = (p[0] + R[0] * s3[0] + R[1] * s3[1] + R[2] * s3[2], p[1] + R[3] * s3[0] + R[4] * s3[1] + R[5] * s3[2],
              p[2] + R[6] * s3[0] + R[7] * s3[1] + R[8] * s3[2])
        for b in range(blocks.shape[0]):
            if int(blocks[b, BLK_COMP]) != ci:
                continue
            if not block_may_touch(geom, n, offset, fl, R, ps, (blocks[b, BLK_X], blocks[b, BLK_Y], blocks[b, BLK_Z]), blocks[b, BLK_R]):
                continue
            for k in range(int(blocks[b, BLK_START]), int(blocks[b, BLK_STOP])):
                i = m.men_order[k]
                sx, sy, sz = m.face_centre[i, 0] - ps[0], m.face_centre[i, 1] - ps[1], m.face_centre[i, 2] - ps[2]
                t = (R[0] * sx + R[3] * sy + R[6] * sz, R[1] * sx + R[4] * sy + R[7] * sz, R[2] * sx + R[5] * sy + R[8] * sz)
                ok, f, K, _, _ = rim_face_jet(geom, n, offset, fl, t, m.face_area[i])
                if not ok:
                    continue
                rx, ry, rz = m.face_centre[i, 0] - p[0], m.face_centre[i, 1] - p[1], m.face_centre[i, 2] - p[2]
                Fx = R[0] * f[0] + R[1] * f[1] + R[2] * f[2]
                Fy = R[3] * f[0] + R[4] * f[1] + R[5] * f[2]
                Fz = R[6] * f[0] + R[7] * f[1] + R[8] * f[2]
                mcx += ry * Fz - rz * Fy
                mcy += rz * Fx - rx * Fz
                mcz += rx * Fy - ry * Fx
                add_tibia_point_force_jacobian(jac, R, e1, e2, (rx, ry, rz), (Fx, Fy, Fz), K)
                if not mobile:
                    continue
                for j in range(5):
                    if j < 2:
                        e = e1 if j == 0 else e2
                        vx, vy, vz = e[1] * rz - e[2] * ry, e[2] * rx - e[0] * rz, e[0] * ry - e[1] * rx
                    else:
                        vx, vy, vz = 1.0 if j == 2 else 0.0, 1.0 if j == 3 else 0.0, 1.0 if j == 4 else 0.0
                    dtx = -(R[0] * vx + R[3] * vy + R[6] * vz)
                    dty = -(R[1] * vx + R[4] * vy + R[7] * vz)
                    dtz = -(R[2] * vx + R[5] * vy + R[8] * vz)
                    A[0, j] += K[0] * dtx + K[1] * dty + K[2] * dtz
                    A[1, j] += K[3] * dtx + K[4] * dty + K[5] * dtz
                    A[2, j] += K[6] * dtx + K[7] * dty + K[8] * dtz
                for c in range(2):
                    # df = K P[:, c], F = R df, M = r x F
                    ux, uy, uz = (1.0, px, 0.0) if c == 0 else (0.0, pz, 1.0)
                    dfx = K[0] * ux + K[1] * uy + K[2] * uz
                    dfy = K[3] * ux + K[4] * uy + K[5] * uz
                    dfz = K[6] * ux + K[7] * uy + K[8] * uz
                    dFx = R[0] * dfx + R[1] * dfy + R[2] * dfz
                    dFy = R[3] * dfx + R[4] * dfy + R[5] * dfz
                    dFz = R[6] * dfx + R[7] * dfy + R[8] * dfz
                    dMx, dMy, dMz = ry * dFz - rz * dFy, rz * dFx - rx * dFz, rx * dFy - ry * dFx
                    B[0, c] += e1[0] * dMx + e1[1] * dMy + e1[2] * dMz
                    B[1, c] += e2[0] * dMx + e2[1] * dMy + e2[2] * dMz
                    B[2, c] += dFx
                    B[3, c] += dFy
                    B[4, c] += dFz
        if mobile:
            det = ha * hc - hb * hb
            for j in range(5):
                r0 = A[0, j] + px * A[1, j]
                r1 = A[2, j] + pz * A[1, j]
                d0, d1 = (hc * r0 - hb * r1) / det, (ha * r1 - hb * r0) / det
                for row in range(5):
                    jac[row, j] -= B[row, 0] * d0 + B[row, 1] * d1
    # the rotation axis depends on the adduction: d e2 / d(adduction) . M
    cz, sz = np.cos(-q[0]), np.sin(-q[0])
    cx, sx = np.cos(q[1]), np.sin(q[1])
    jac[1, 0] += sz * sx * mcx - cz * sx * mcy + cx * mcz
