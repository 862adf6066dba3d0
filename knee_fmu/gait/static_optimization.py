"""Static optimization of the limb's muscle forces at one instant, compiled: the gait FMU's ``optimization`` allocation.

At time t, on the nominal limb (no knee secondary motion, as the centre of pressure is placed), the sagittal joint
moments the motion requires (hip flexion about the pelvis z axis, knee about the femur z axis, ankle about the tibia
z axis; from the shank + foot load of :func:`.kernel.limb_values`, a thigh Newton-Euler and a shank one) are shared
among the muscles of a :class:`.muscles.MuscleSet` by

    minimize  sum_i a_i^p + sum_j rho_j^2   subject to   sum_i a_i F_i r_ij + rho_j R = tau_j,   0 <= a_i <= 1,

F_i the muscle's strength: its maximal isometric force times, with ``force_length`` (the default), the active
force-length curve exp(-(l - 1)^2 / 0.45) (Thelen 2003) at the fibre length l = (path length - tendon slack length) /
optimal fibre length of the nominal limb (rigid tendon, pennation left out; the paths have no wrapping surfaces, so
lengths are good to about a centimetre); no force-velocity scaling (a static problem per instant), r_ij the moment arm of the path's
segment that crosses joint j about its axis, rho_j a reserve actuator of optimal moment R (N.m) per joint: it carries
only what the muscles cannot (reported per joint, never silent). Quadriceps muscles (kind 1) act on the knee with the
knee FMU's extensor moment arm (``arm``), on top of the vastii tone (a floor the knee model keeps). The solution is
the dual's: a_i(lambda) = clip((lambda . A_i / p)^(1 / (p - 1)), 0, 1), Newton on the three multipliers with
backtracking on the dual function (concave), started from the unbounded p = 2 solution.

The forces then pull along the lines of the actual pose: each muscle that crosses the knee (not through the patellar
tendon) adds its pull on the shank + foot (at the distal point of its knee-crossing segment) to the tibia load; the
quadriceps' sum is quadriceps.force. Mode 1 applies given forces (an OpenSim force file) the same way, no solve.

SI units, radians; frames as :mod:`.limb`.
"""

from __future__ import annotations

from math import cos, sin, sqrt

import numpy as np

from ..core.constants import GRAVITY
from ..core.jit import njit
from . import kernel

#: layout of the static-optimization constants vector ``sp``
SP = {name: i for i, name in enumerate((
    "tone", "p", "reserve", "thigh_mass", "thigh_com_x", "thigh_com_y", "thigh_com_z",
    "I_thigh_x", "I_thigh_y", "I_thigh_z", "mode", "tol", "hip", "knee", "ankle", "force_length"))}
#: width of the active force-length curve exp(-(l - 1)^2 / FL_WIDTH), l the fibre length over its optimum
#: (Thelen 2003, J Biomech Eng 125:70: gamma = 0.45)
FL_WIDTH = 0.45
N_SP = len(SP)
#: extra outputs after kernel.N_OUT: reserve moments of the hip, knee and ankle (N.m, positive = the muscles' sign of
#: the joint's moment: hip flexor, knee extensor, ankle dorsiflexor)
N_EXTRA = 3
MAX_NEWTON = 200
#: a frame is "unsolved" when a reserve carries more than this (N.m)
RESERVE_REPORT = 1.0


@njit
def _mv(R, v):
    """R v for a 3 x 3 R (no BLAS call: these are small)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = R[i, 0] * v[0] + R[i, 1] * v[1] + R[i, 2] * v[2]
    return out


@njit
def _mtv(R, v):
    """R^T v for a 3 x 3 R."""
    out = np.empty(3)
    for i in range(3):
        out[i] = R[0, i] * v[0] + R[1, i] * v[1] + R[2, i] * v[2]
    return out


@njit
def _vee_mmt(A, B):
    """vee of the skew part of A B^T: 0.5 (W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]), W = A B^T."""
    def w(i, j):
        return A[i, 0] * B[j, 0] + A[i, 1] * B[j, 1] + A[i, 2] * B[j, 2]
    out = np.empty(3)
    out[0] = 0.5 * (w(2, 1) - w(1, 2))
    out[1] = 0.5 * (w(0, 2) - w(2, 0))
    out[2] = 0.5 * (w(1, 0) - w(0, 1))
    return out


@njit
def _cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit
def _ne(R0, R1, R2, c0, c1, c2, m, I, h):
    """Newton-Euler of one segment: (force m (g - a), moment -(I alpha + w x I w) in ground) from its rotations (3x3,
    ground) and COM positions (ground) at t - h, t, t + h; I: principal inertia (3,) in the segment frame."""
    ih = 1.0 / h
    wm = _vee_mmt(R1, R0) * ih
    wp = _vee_mmt(R2, R1) * ih
    w = 0.5 * (wm + wp)
    al = (wp - wm) * ih
    b = _mtv(R1, w)
    c = _mtv(R1, al)
    Ib = I * b
    q = I * c + _cross(b, Ib)
    acc = (c2 - 2.0 * c1 + c0) * ih * ih
    f = np.empty(3)
    f[0], f[1], f[2] = -m * acc[0], m * (-GRAVITY - acc[1]), -m * acc[2]
    return f, -_mv(R1, q)


@njit
def _bodies(r, ankle):
    """Body rotations (4, 3, 3) and origins (4, 3), ground, of pelvis, femur, tibia, foot from a kernel._row tuple."""
    R = np.zeros((4, 3, 3))
    o = np.zeros((4, 3))
    for k in range(9):
        R[0, k // 3, k % 3] = r[k]
        R[1, k // 3, k % 3] = r[15 + k]
        R[2, k // 3, k % 3] = r[27 + k]
    for k in range(3):
        o[0, k] = r[9 + k]
        o[1, k] = r[12 + k]
        o[2, k] = r[24 + k]
        R[3, k, 0] = r[36 + k]
        R[3, k, 1] = r[39 + k]
        R[3, k, 2] = R[2, k, 2]
    o[3] = o[2] + _mv(R[2], ankle)
    return R, o


@njit
def _crossing(body, s, e, j):
    """Index k of the path point before the segment (k, k + 1) that crosses joint j, or -1."""
    for k in range(s, e - 1):
        if body[k] <= j and body[k + 1] > j:
            return k
    return -1


@njit
def _solve3(J, g, x):
    """x = J^-1 g for a 3 x 3 J (symmetric positive definite here), by cofactors."""
    c00 = J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1]
    c01 = J[1, 2] * J[2, 0] - J[1, 0] * J[2, 2]
    c02 = J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0]
    det = J[0, 0] * c00 + J[0, 1] * c01 + J[0, 2] * c02
    inv = 1.0 / det
    x[0] = inv * (c00 * g[0] + (J[0, 2] * J[2, 1] - J[0, 1] * J[2, 2]) * g[1] + (J[0, 1] * J[1, 2] - J[0, 2] * J[1, 1]) * g[2])
    x[1] = inv * (c01 * g[0] + (J[0, 0] * J[2, 2] - J[0, 2] * J[2, 0]) * g[1] + (J[0, 2] * J[1, 0] - J[0, 0] * J[1, 2]) * g[2])
    x[2] = inv * (c02 * g[0] + (J[0, 1] * J[2, 0] - J[0, 0] * J[2, 1]) * g[1] + (J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]) * g[2])


@njit
def _dual(A, tau, p, R, lam, a, rho):
    """Dual function of the allocation at lam, with the primal a(lam), rho(lam) written in a, rho."""
    n = A.shape[1]
    D = lam[0] * tau[0] + lam[1] * tau[1] + lam[2] * tau[2]
    for i in range(n):
        s = lam[0] * A[0, i] + lam[1] * A[1, i] + lam[2] * A[2, i]
        if s <= 0.0:
            x = 0.0
        elif p == 2.0:
            x = min(0.5 * s, 1.0)
        else:
            x = min((s / p) ** (1.0 / (p - 1.0)), 1.0)
        a[i] = x
        D += x ** p - s * x
    for j in range(3):
        rho[j] = 0.5 * R * lam[j]
        D += rho[j] * rho[j] - lam[j] * R * rho[j]
    return D


@njit
def _residual(A, tau, R, a, rho, g):
    """g = A a + R rho - tau (N.m)."""
    n = A.shape[1]
    for j in range(3):
        acc = R * rho[j] - tau[j]
        for i in range(n):
            acc += A[j, i] * a[i]
        g[j] = acc


@njit
def solve_activations(A, tau, p, R, tol, a, rho, lam):
    """Activations a (n,) in [0, 1] and reserve activations rho (3,) of the allocation (module docstring) for
    A (3, n) = F_i r_ij (N.m per unit activation) and tau (3,) N.m; lam (3,) multipliers out.
    Returns the Newton iterations used; MAX_NEWTON if it stopped there (its leftover moment, < RESERVE_REPORT, moved
    into the reserves), MAX_NEWTON + 1 if the leftover was larger (also moved)."""
    n = A.shape[1]
    J = np.zeros((3, 3))
    g = np.empty(3)
    step = np.empty(3)
    at = np.empty(n)
    rt = np.empty(3)
    lt = np.empty(3)
    # start: the unbounded p = 2 solution, (A A^T / 2 + R^2 / 2 I) lam = tau
    for u in range(3):
        for v in range(3):
            acc = 0.0
            for i in range(n):
                acc += A[u, i] * A[v, i]
            J[u, v] = 0.5 * acc
        J[u, u] += 0.5 * R * R
    _solve3(J, tau, lam)
    D = _dual(A, tau, p, R, lam, a, rho)
    for it in range(MAX_NEWTON):
        _residual(A, tau, R, a, rho, g)
        if abs(g[0]) < tol and abs(g[1]) < tol and abs(g[2]) < tol:
            return it
        J[:, :] = 0.0
        for j in range(3):
            J[j, j] = 0.5 * R * R
        for i in range(n):
            x = a[i]
            if 0.0 < x < 1.0:
                s = lam[0] * A[0, i] + lam[1] * A[1, i] + lam[2] * A[2, i]
                d = 0.5 if p == 2.0 else x / ((p - 1.0) * s)
                a0, a1, a2 = A[0, i], A[1, i], A[2, i]
                J[0, 0] += d * a0 * a0
                J[0, 1] += d * a0 * a1
                J[0, 2] += d * a0 * a2
                J[1, 1] += d * a1 * a1
                J[1, 2] += d * a1 * a2
                J[2, 2] += d * a2 * a2
        J[1, 0], J[2, 0], J[2, 1] = J[0, 1], J[0, 2], J[1, 2]
        _solve3(J, g, step)
        t = 1.0
        Dt = D
        for _ in range(30):
            for j in range(3):
                lt[j] = lam[j] - t * step[j]
            Dt = _dual(A, tau, p, R, lt, at, rt)
            if Dt >= D - 1e-12 * (1.0 + abs(D)):
                break
            t *= 0.5
        lam[:] = lt
        a[:] = at
        rho[:] = rt
        D = Dt
    # p > 2: at a joint whose moment is near zero its muscles switch on and off at s = 0 (da/ds unbounded there) and
    # Newton may cycle: the leftover moment goes to the reserves (the balance stays exact, the reserve reports it)
    _residual(A, tau, R, a, rho, g)
    left = max(abs(g[0]), abs(g[1]), abs(g[2]))
    for j in range(3):
        rho[j] -= g[j] / R
    return MAX_NEWTON if left < RESERVE_REPORT else MAX_NEWTON + 1


@njit
def _to_ground(R, o, pts, body, G):
    """Ground positions G (m, 3) of the path points pts (m, 3) on their bodies."""
    for k in range(pts.shape[0]):
        b = body[k]
        x, y, z = pts[k, 0], pts[k, 1], pts[k, 2]
        for u in range(3):
            G[k, u] = R[b, u, 0] * x + R[b, u, 1] * y + R[b, u, 2] * z + o[b, u]


@njit
def _point(R, o, pts, body, k):
    """Ground position of path point k."""
    b = body[k]
    x, y, z = pts[k, 0], pts[k, 1], pts[k, 2]
    return (R[b, 0, 0] * x + R[b, 0, 1] * y + R[b, 0, 2] * z + o[b, 0], R[b, 1, 0] * x + R[b, 1, 1] * y + R[b, 1, 2] * z + o[b, 1],
            R[b, 2, 0] * x + R[b, 2, 1] * y + R[b, 2, 2] * z + o[b, 2])


@njit
def _arm(G, k, c, ax):
    """Moment per N about the axis ax through c of a unit pull at G[k + 1] towards G[k]."""
    ux, uy, uz = G[k, 0] - G[k + 1, 0], G[k, 1] - G[k + 1, 1], G[k, 2] - G[k + 1, 2]
    inv = 1.0 / sqrt(ux * ux + uy * uy + uz * uz)
    dx, dy, dz = G[k + 1, 0] - c[0], G[k + 1, 1] - c[1], G[k + 1, 2] - c[2]
    return inv * ((dy * uz - dz * uy) * ax[0] + (dz * ux - dx * uz) * ax[1] + (dx * uy - dy * ux) * ax[2])


@njit
def _pose(pv, q, ca, sa, ci, si, ant, sup, lat):
    """kernel._row of the three stencil rows with the knee's secondary coordinates."""
    g = (pv[9], pv[10], pv[11], pv[12], pv[13], pv[14], pv[15], pv[16], pv[17], pv[18], pv[19], pv[20])
    kx, ky, kz = pv[6] + ant, pv[7] + sup, pv[8] + lat
    r0 = kernel._row(q, 0, ca, sa, ci, si, kx, ky, kz, g)
    r1 = kernel._row(q, kernel.N_CHANNELS, ca, sa, ci, si, kx, ky, kz, g)
    r2 = kernel._row(q, 2 * kernel.N_CHANNELS, ca, sa, ci, si, kx, ky, kz, g)
    return r0, r1, r2


@njit
def so_values(t, add, irot, ant, sup, lat, arm, pv, sp, M, S, work, out, pts, body, start, kind, gid, fmax,
              forces, act, Amat, lam, rho, lengths):
    """The limb at time t (s) with the muscles of a MuscleSet (pts scaled, body, start, kind, gid, fmax): outputs in
    limb.OUTPUT_FIELDS order into out (kernel.N_OUT + N_EXTRA,). pv: kernel constants with the rule muscles off;
    sp: SP constants; forces (n,) N: out (mode 0) or given (mode 1); act (n,), Amat (3, n), lam (3,), rho (3,): scratch
    and the solution; lengths (n, 2): optimal fibre and tendon slack lengths (m, scaled), used with sp force_length
    (active force-length, rigid tendon: l = (path length - slack) / optimal; pennation left out).
    Returns kernel.limb_values' status (1 stance, 0 swing, < 0 not finite), plus 2 when the solve stopped at
    MAX_NEWTON iterations (p > 2 near a muscle's switch-on) with its leftover moment moved into the reserves."""
    nm = fmax.shape[0]
    nrow = M.shape[0]
    ncol = M.shape[1]
    ankle = np.array([pv[12], pv[13], pv[14]])
    h = pv[1]
    tone = sp[0]
    status = 1
    if sp[10] == 0.0:
        # nominal limb: the moments the motion requires, and the muscles' moment arms
        st = kernel.limb_values(t, 0.0, 0.0, 0.0, 0.0, 0.0, arm, pv, M, S, work, out)
        if st < 0:
            return st
        q = work[nrow:nrow + ncol].copy()
        r0, r1, r2 = _pose(pv, q, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)
        R, o = _bodies(r1, ankle)
        Ra, oa = _bodies(r0, ankle)
        Rb, ob = _bodies(r2, ankle)
        Rt = R[2]
        F = _mv(Rt, out[8:11])
        Mo = _mv(Rt, out[11:14])
        O = o[2]
        A = o[3]
        # shank about the ankle centre, the foot's share of the shank + foot moment
        cs = np.array([pv[15], pv[16], pv[17]])
        fs, ms = _ne(Ra[2], R[2], Rb[2], oa[2] + _mv(Ra[2], cs), O + _mv(Rt, cs), ob[2] + _mv(Rb[2], cs), pv[21],
                     np.array([pv[23], pv[24], pv[25]]), h)
        MA = Mo + _cross(O - A, F) - (_cross(O + _mv(Rt, cs) - A, fs) + ms)
        # thigh about the hip centre, plus the shank + foot load moved there
        H = o[1]
        ct = np.array([sp[4], sp[5], sp[6]])
        ft, mt = _ne(Ra[1], R[1], Rb[1], oa[1] + _mv(Ra[1], ct), H + _mv(R[1], ct), ob[1] + _mv(Rb[1], ct), sp[3],
                     np.array([sp[7], sp[8], sp[9]]), h)
        MH = Mo + _cross(O - H, F) + _cross(_mv(R[1], ct), ft) + mt
        tau = np.empty(3)
        axes = np.empty((3, 3))
        axes[0] = R[0][:, 2]
        axes[1] = R[1][:, 2]
        axes[2] = Rt[:, 2]
        centres = np.empty((3, 3))
        centres[0], centres[1], centres[2] = H, O, A
        tau[0] = -(MH[0] * axes[0, 0] + MH[1] * axes[0, 1] + MH[2] * axes[0, 2])
        tau[1] = out[15] - tone * arm
        tau[2] = -(MA[0] * axes[2, 0] + MA[1] * axes[2, 1] + MA[2] * axes[2, 2])
        G = np.empty((pts.shape[0], 3))
        _to_ground(R, o, pts, body, G)
        for i in range(nm):
            s, e = start[i], start[i + 1]
            fi = fmax[i]
            if sp[15] != 0.0 and kind[i] == 0:
                L = 0.0
                for k in range(s, e - 1):
                    dx, dy, dz = G[k + 1, 0] - G[k, 0], G[k + 1, 1] - G[k, 1], G[k + 1, 2] - G[k, 2]
                    L += sqrt(dx * dx + dy * dy + dz * dz)
                x = (L - lengths[i, 1]) / lengths[i, 0] - 1.0
                fi *= np.exp(-x * x / FL_WIDTH)
            for j in range(3):
                Amat[j, i] = 0.0
                if kind[i] == 1 and j == 1:
                    Amat[j, i] = fi * arm * sp[13]
                    continue
                if kind[i] == 1 and j > 0:
                    continue
                k = _crossing(body, s, e, j)
                if k >= 0 and sp[12 + j] != 0.0:   # a joint left out: its reserve carries its moment
                    Amat[j, i] = fi * _arm(G, k, centres[j], axes[j])
            forces[i] = fi   # the strength (N) at this length, times the activation below
        it = solve_activations(Amat, tau, sp[1], sp[2], sp[11], act, rho, lam)
        if it >= MAX_NEWTON:
            status = 2   # stopped before the tolerance: its leftover moment is in the reserves (reported)
        for i in range(nm):
            forces[i] *= act[i]
    # the actual pose: the load without the muscles, plus their lines
    st = kernel.limb_values(t, add, irot, ant, sup, lat, arm, pv, M, S, work, out)
    if st < 0:
        return st
    q = work[nrow:nrow + ncol].copy()
    g = (pv[9], pv[10], pv[11], pv[12], pv[13], pv[14], pv[15], pv[16], pv[17], pv[18], pv[19], pv[20])
    r1 = kernel._row(q, kernel.N_CHANNELS, cos(add), sin(add), cos(irot), sin(irot), pv[6] + ant, pv[7] + sup, pv[8] + lat, g)
    R, o = _bodies(r1, ankle)
    Rt = R[2]
    O = o[2]
    Fm = np.zeros(3)
    Mm = np.zeros(3)
    Q = tone
    ham = 0.0
    gas = 0.0
    for i in range(nm):
        f = forces[i]
        if f == 0.0:
            continue
        if kind[i] == 1:
            Q += f
            continue
        if gid[i] == 1:
            ham += f
        elif gid[i] == 2:
            gas += f
        k = _crossing(body, start[i], start[i + 1], 1)
        if k < 0:
            continue
        ux, uy, uz = _point(R, o, pts, body, k)
        dx, dy, dz = _point(R, o, pts, body, k + 1)
        ux, uy, uz = ux - dx, uy - dy, uz - dz
        c = f / sqrt(ux * ux + uy * uy + uz * uz)
        ux, uy, uz = c * ux, c * uy, c * uz
        dx, dy, dz = dx - O[0], dy - O[1], dz - O[2]
        Fm[0] += ux
        Fm[1] += uy
        Fm[2] += uz
        Mm[0] += dy * uz - dz * uy
        Mm[1] += dz * ux - dx * uz
        Mm[2] += dx * uy - dy * ux
    FT = _mtv(Rt, Fm)
    MT = _mtv(Rt, Mm)
    for k in range(3):
        out[8 + k] += FT[k]
        out[11 + k] += MT[k]
    out[7] = Q
    out[14] = max(-sp[2] * rho[1], 0.0)
    out[20] = ham
    out[21] = gas
    out[22] = 0.0
    out[23] = 0.0
    n0 = kernel.N_OUT
    for j in range(3):
        out[n0 + j] = sp[2] * rho[j]
    return st + 2 if status == 2 else st
