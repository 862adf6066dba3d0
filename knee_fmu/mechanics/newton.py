"""The compiled damped Newton iteration on the free coordinates q[1:7]."""

from __future__ import annotations

import numpy as np

from ..core.jit import njit
from .assembly import N_CON_COLS, N_LIG_COLS, N_MISC, evaluate, faces_and_moments

# statuses, shared with knee_fmu.solve.equilibrium.Status
CONVERGED, MAX_ITERATIONS, LINE_SEARCH_FAILED, NON_FINITE = 0, 1, 2, 3
# Line-search trials: the first (full-length) trial is evaluated with its Jacobian in the same pass when the iteration
# is not expected to stop there, i.e. when its start's residual exceeds TRIAL_JACOBIAN_SCALE tolerances in some
# coordinate (Newton's quadratic rate: from closer starts the step usually converges); else residual (and records)
# only, and the Jacobian in a second pass once such a trial is accepted and not converged. The choice changes no
# number (the residual and records of a pass do not depend on whether it also forms the Jacobian), only which pass
# pays: forming the Jacobian costs about 0.5-0.7 of a residual pass (default model, in-kernel), a second pass a whole
# one. On the FMU benchmark's warm sweep (default model: 225 of 300 solves converge in one step, their start residuals
# 2 to 2000 tolerances; 72 in two, 160 to 4000) the break-even threshold is near 1000 (a few per cent of a pass per
# solve either way); cold solves (the stiffness simulation's walk, the battery) start far above it and gain a pass
# per non-final iteration.
TRIAL_JACOBIAN_SCALE = 1000.0


@njit
def weighted_merit(r, moment_weight):
    """Sum of squared residuals, the moments (adduction, internal rotation) weighted (1/m)."""
    total = 0.0
    for i in range(6):
        w = moment_weight if i < 2 else 1.0
        total += (w * r[i]) ** 2
    return total


@njit
def is_converged(r, tol, mtol):
    for i in range(6):
        if abs(r[i]) > (mtol if i < 2 else tol):
            return False
    return True


@njit
def tolerance_scale(r, tol, mtol):
    """Largest |r_i| in units of its tolerance (mtol for the two moments, tol for the rest)."""
    worst = 0.0
    for i in range(6):
        worst = max(worst, abs(r[i]) / (mtol if i < 2 else tol))
    return worst


@njit
def new_records(m):
    """Zeroed element records (ligaments, contact, misc)."""
    return np.zeros((m.lig_k.shape[0], N_LIG_COLS)), np.zeros((2, N_CON_COLS)), np.zeros(N_MISC)


@njit
def newton(m, d, q0, quad_force, load_f, load_m, tol, mtol, max_iter, step_limit, moment_weight):
    """Damped Newton; the (analytic) Jacobian only where a step starts.

    Step limited per coordinate (keeping its direction), then backtracking on the weighted
    squared residual. Returns (q, residual, iterations, status, element records at q);
    LINE_SEARCH_FAILED hands the iterate back for the caller's fallback.
    """
    q = q0.copy()
    # residual and analytic Jacobian in one real pass (assembly.evaluate); the element records with the line search's
    # residuals (an accepted trial is mostly the solution), at the start only if the iteration stops there
    active, moments = faces_and_moments(m, d, q)
    lig, con, misc = np.empty((0, N_LIG_COLS)), np.empty((0, N_CON_COLS)), np.empty(0)
    r, jac = evaluate(m, d, q, quad_force, load_f, load_m, active, moments, True, lig, con, misc)
    it = 0
    while True:
        status = -1
        if not np.all(np.isfinite(r)):
            status = NON_FINITE
        elif is_converged(r, tol, mtol):
            status = CONVERGED
        elif it >= max_iter:
            status = MAX_ITERATIONS
        elif not np.all(np.isfinite(jac)):
            status = NON_FINITE
        elif abs(np.linalg.det(jac)) < 1e-300:
            # a singular Jacobian (a coordinate with no stiffness) goes to the caller's fallback
            status = LINE_SEARCH_FAILED
        if status >= 0:
            if lig.shape[0] == 0:
                lig, con, misc = new_records(m)
                evaluate(m, d, q, quad_force, load_f, load_m, active, moments, False, lig, con, misc)
            return q, r, it, status, lig, con, misc
        dx = np.linalg.solve(jac, -r)
        scale = 1.0
        for i in range(6):
            if abs(dx[i]) * scale > step_limit[i]:
                scale = step_limit[i] / abs(dx[i])
        m0 = weighted_merit(r, moment_weight)
        alpha = scale
        accepted = False
        # the first trial's Jacobian with its residual when the step is not expected to converge (TRIAL_JACOBIAN_SCALE)
        with_jacobian = tolerance_scale(r, tol, mtol) > TRIAL_JACOBIAN_SCALE and it + 1 < max_iter
        for trial_k in range(10):
            trial = q.copy()
            for i in range(6):
                trial[1 + i] += alpha * dx[i]
            at, mt = faces_and_moments(m, d, trial)
            lt, ct, mct = new_records(m)
            trial_jacobian = with_jacobian and trial_k == 0
            rt, jt = evaluate(m, d, trial, quad_force, load_f, load_m, at, mt, trial_jacobian, lt, ct, mct)
            if np.all(np.isfinite(rt)) and weighted_merit(rt, moment_weight) < (1.0 - 1e-4 * alpha / scale) * m0:
                accepted = True
                break
            alpha *= 0.5
        it += 1
        if not accepted:
            if lig.shape[0] == 0:
                lig, con, misc = new_records(m)
                evaluate(m, d, q, quad_force, load_f, load_m, active, moments, False, lig, con, misc)
            return q, r, it, LINE_SEARCH_FAILED, lig, con, misc
        if not trial_jacobian and np.all(np.isfinite(rt)) and not is_converged(rt, tol, mtol) and it < max_iter:
            jt = evaluate(m, d, trial, quad_force, load_f, load_m, at, mt, True, np.empty((0, N_LIG_COLS)), np.empty((0, N_CON_COLS)),
                          np.empty(0))[1]
        q, r, jac, lig, con, misc, active, moments = trial, rt, jt, lt, ct, mct, at, mt
