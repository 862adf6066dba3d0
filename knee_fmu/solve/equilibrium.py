"""Quasi-static equilibrium of the knee's free coordinates.

Given the prescribed flexion, the vastii force and an external load on the
tibia, find the adduction, internal rotation, three translations and the
patella coordinate at which all generalized forces vanish. Newton's method on
the exact Jacobian (analytic, one real pass; equal to the complex-step
derivative of the generalized forces to round-off), with step limits, a backtracking line search, a
Levenberg-Marquardt fallback (one compiled driver, knee_fmu.mechanics.newton) and load continuation when a full
step fails.
"""

from __future__ import annotations

import enum
import math
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..core.constants import COORDINATES
from ..core.rotations import tibia_rotation
from ..mechanics import assembly, newton
from ..mechanics.assembly import LIG_LENGTH, LIG_STRAIN, LIG_TENSION, MISC_FORCE, MISC_MOMENT
from ..mechanics.data import make_data
from ..mechanics.kinematics import TIBIA
from ..mechanics.newton import CHORD_MERIT_FACTOR, MAX_CHORD_STEPS  # noqa: F401  (re-exported: the warm solve's settings)
from ..model.packed import cached_on_model, pack
from .elements import FREE, N_COORD, bundle_lengths, compartments, extensor_moment_arm, patellar_tendon_indices

MAX_STEP_ROT = 0.05      # rad per Newton step
MAX_STEP_TRANS = 0.002   # m per Newton step
MAX_STEP_PATELLA = 0.005  # m per Newton step
STEP_LIMIT = np.array([MAX_STEP_ROT, MAX_STEP_ROT, MAX_STEP_TRANS, MAX_STEP_TRANS, MAX_STEP_TRANS, MAX_STEP_PATELLA])
MOMENT_WEIGHT = 20.0     # 1/m: moments weighted as forces at 50 mm in the merit function


class Status(enum.IntEnum):
    CONVERGED = newton.CONVERGED
    MAX_ITERATIONS = newton.MAX_ITERATIONS
    LINE_SEARCH_FAILED = newton.LINE_SEARCH_FAILED
    NON_FINITE = newton.NON_FINITE


_STATUS = tuple(Status(i) for i in range(len(Status)))

MESSAGES = {
    Status.CONVERGED: "converged",
    Status.MAX_ITERATIONS: "maximum number of Newton iterations reached",
    Status.LINE_SEARCH_FAILED: "line search could not reduce the residual",
    Status.NON_FINITE: "residual or Jacobian is not finite",
}


class EquilibriumError(RuntimeError):
    """The equilibrium did not converge; carries the residual (N, N.m) and last iterate."""

    def __init__(self, message, residual, last_iterate, status):
        self.residual = residual
        self.last_iterate = last_iterate
        self.status = status
        super().__init__(message)


@dataclass(frozen=True)
class TibiaLoad:
    """External load on the tibia at its origin, tibia frame: force (N), moment (N.m)."""

    force: tuple = (0.0, 0.0, 0.0)
    moment: tuple = (0.0, 0.0, 0.0)

    def scaled(self, factor):
        return TibiaLoad(tuple(factor * np.asarray(self.force, float)), tuple(factor * np.asarray(self.moment, float)))


NO_LOAD = TibiaLoad()


@contextmanager
def solve_data(model, data=None):
    """``with solve_data(model, data) as d``: the kernels' data of one solve on this model (mechanics.data.Data):
    ``data`` itself (a KneeState's, as it is), or when None one lent for the call from the model's pool with the
    mobile menisci at rest: as a fresh one (the candidate cache it keeps is scratch: results never depend on it),
    without the cost of a first scan. Never seen by another call while lent. The model (model.Packed) is never written."""
    if data is not None:
        yield data
        return
    pool = cached_on_model(model, "_data_pool", lambda _: [])
    d = pool.pop() if pool else make_data(pack(model))
    d.men_shift[:] = 0.0
    try:
        yield d
    finally:
        pool.append(d)


def residual_and_jacobian(model, q, quadriceps_force, load=NO_LOAD, data=None):
    """Residual (6,) over the free coordinates (N, N.m) and its exact Jacobian (6,6) (analytic; the complex step of
    the generalized forces to round-off). ``data``: the solve's kernel data (:func:`solve_data`)."""
    return _evaluate(model, q, quadriceps_force, load, data=data)[:2]


def _evaluate(model, q, quadriceps_force, load, jacobian=True, data=None):
    """Residual, Jacobian (zeros unless asked) and the element records at q (ligaments, contact, misc)."""
    with solve_data(model, data) as d:
        r, jac, lig, con, misc = assembly.residual_jacobian(pack(model), d, np.asarray(q, float), float(quadriceps_force),
                                                            np.asarray(load.force, float), np.asarray(load.moment, float),
                                                            bool(jacobian))
    return r, jac, (lig, con, misc)


def residual(model, q, quadriceps_force, load=NO_LOAD, data=None):
    """Residual (6,) over the free coordinates, N and N.m (real)."""
    return _evaluate(model, q, quadriceps_force, load, jacobian=False, data=data)[0]


def element_results(model, q, quadriceps_force, data=None):
    """Element records at coordinates q (7,) with no external load: ligaments (n_lig, N_LIG_COLS),
    contact (2, N_CON_COLS), misc (N_MISC,); columns in :mod:`knee_fmu.mechanics.assembly`."""
    with solve_data(model, data) as d:
        return assembly.element_results(pack(model), d, np.asarray(q, float), float(quadriceps_force))


def potential_energies(model, q, quadriceps_force, data=None):
    """Energies (J) of the bundles, the contact faces and the vastii (constant force) at q (7,):
    their generalized forces are -dV/dq."""
    with solve_data(model, data) as d:
        energies = assembly.potential_energy(pack(model), d, np.asarray(q, float), float(quadriceps_force))
    return tuple(float(v) for v in energies)


def check_jacobian(model, q, quadriceps_force, load=NO_LOAD, step=1e-7):
    """Max abs difference between the exact Jacobian and central finite differences, and its scale."""
    _, jac = residual_and_jacobian(model, q, quadriceps_force, load)
    fd = np.zeros_like(jac)
    for j, k in enumerate(FREE):
        dq = np.zeros(N_COORD)
        dq[k] = step
        fd[:, j] = (residual(model, q + dq, quadriceps_force, load) - residual(model, q - dq, quadriceps_force, load)) / (2 * step)
    return float(np.max(np.abs(jac - fd))), float(np.max(np.abs(jac)))


class Solution(NamedTuple):
    """A converged solve as the kernel's arrays (no per-solve objects): what the FMU path uses.

    q (7,) coordinates, r (6,) residual (N, N.m), iterations, status (newton code), the element
    records at q (lig (n_lig, N_LIG_COLS), con (2, N_CON_COLS), misc (N_MISC,); columns in
    :mod:`knee_fmu.mechanics.assembly`), the vastii force used (N) and the TibiaLoad.
    """

    q: np.ndarray
    r: np.ndarray
    iterations: int
    status: int
    lig: np.ndarray
    con: np.ndarray
    misc: np.ndarray
    quadriceps_force: float
    load: TibiaLoad

    @property
    def converged(self) -> bool:
        return self.status == 0


@dataclass(frozen=True)
class EquilibriumResult:
    """Solution of the knee equilibrium (SI units, radians; frames as in the README)."""

    q: np.ndarray                   # (7,) coordinates, kinematics.COORDINATES order
    quadriceps_force: float         # N
    load: TibiaLoad
    iterations: int
    residual: float                 # max abs of the generalized-force residual (N or N.m)
    ligament_length: np.ndarray     # (18,) m
    ligament_strain: np.ndarray     # (18,)
    ligament_force: np.ndarray      # (18,) N
    contact: dict                   # 'medial'/'lateral' -> elements.CompartmentContact
    patellar_tendon_force: float    # N, sum of the three bundles
    flexion_moment: float           # N.m, generalized force of the knee structures on flexion
    extensor_moment_arm: float      # m
    reaction_force: np.ndarray      # (3,) N, knee structures on the tibia, tibia frame
    reaction_moment: np.ndarray     # (3,) N.m, about the tibia origin, tibia frame
    acl_tibial_attachment: np.ndarray  # (3,) m, pACL tibial attachment in the femur frame
    ligament_names: tuple = field(default=())
    status: Status = Status.CONVERGED
    message: str = "converged"
    solution: Solution | None = field(default=None, repr=False, compare=False)   # the kernel's arrays it was built from

    @property
    def converged(self) -> bool:
        return self.status == Status.CONVERGED

    @property
    def coordinates(self):
        return dict(zip(COORDINATES, self.q.tolist()))

    def ligament(self, name):
        i = self.ligament_names.index(name)
        return {"length": self.ligament_length[i], "strain": self.ligament_strain[i], "force": self.ligament_force[i]}


def extrapolated_start(q_last, q_before=None, ratio=1.0):
    """Warm start for the next solve of a sequence: q_last + ratio (q_last - q_before).

    ratio = next step / last step (in time or flexion); with no q_before, q_last itself.
    """
    if q_last is None:
        return None
    q_last = np.asarray(q_last.q if isinstance(q_last, (EquilibriumResult, Solution)) else q_last, float)
    if q_before is None:
        return q_last.copy()
    q_before = np.asarray(q_before.q if isinstance(q_before, (EquilibriumResult, Solution)) else q_before, float)
    return q_last + ratio * (q_last - q_before)


def _extension_start(model):
    """The cold start's first guess (7,), at full extension: tibia at the knee centre, patella where its tendon is just
    taut (1 % strain, on a 281-point grid of its path). A constant of the model: computed once and cached on the frozen
    model (model.packed.cached_on_model; a copy is returned)."""
    return cached_on_model(model, "_extension_start", _patella_taut_start).copy()


def _patella_taut_start(model):
    q = np.zeros(N_COORD)
    lo, hi = model.patella_range
    grid = np.linspace(lo, hi, 281)
    qs = np.tile(q, (len(grid), 1))
    qs[:, 6] = grid
    pt = patellar_tendon_indices(model)
    strain = (bundle_lengths(model, qs, pt) / model.ligament_slack_length[pt] - 1.0).max(axis=1)
    q[6] = grid[int(np.argmin(np.abs(strain - 0.01)))]
    return q


#: the cold start's walk from full extension: unloaded equilibria at most this far apart (rad)
WALK_STEP = np.radians(5.0)


def _unloaded_walk(model, flexion, tol, mtol, max_iter, data):
    """The cold start: unloaded equilibria from full extension towards ``flexion`` (rad) in <= WALK_STEP steps.

    Each step starts from the secant through the last two equilibria (the unloaded path extrapolated; from the
    last equilibrium alone when that start does not converge). Returns (the last equilibrium, with flexion set to
    ``flexion``; the secant's start at ``flexion``, or None with fewer than two equilibria). Raises EquilibriumError.
    """
    angles = np.linspace(0.0, flexion, int(np.ceil(abs(flexion) / WALK_STEP)) + 1)
    q = _extension_start(model)
    prev = last = None
    for angle in angles[:-1]:
        q = q.copy()
        q[0] = angle
        start = _secant(prev, last, angle)
        sol, r, _, status, _ = _newton(model, q if start is None else start, model.quadriceps_tone, NO_LOAD, tol, mtol,
                                       max_iter, data)
        if status != Status.CONVERGED and start is not None:
            sol, r, _, status, _ = _newton(model, q, model.quadriceps_tone, NO_LOAD, tol, mtol, max_iter, data)
        if status != Status.CONVERGED:
            raise EquilibriumError(f"unloaded equilibrium did not converge at flexion {np.degrees(angle):.2f} deg "
                                   f"while walking to {np.degrees(flexion):.2f} deg: {MESSAGES[status]}",
                                   residual=r, last_iterate=sol, status=status)
        prev, last, q = last, sol, sol
    q = q.copy()
    start = _secant(prev, last, flexion)
    q[0] = flexion
    return q, start


def _secant(prev, last, angle):
    """The unloaded path's secant extrapolation (:func:`extrapolated_start`) to flexion ``angle`` (rad) through the
    equilibria prev and last (7,), or None without prev."""
    if prev is None or last[0] == prev[0]:
        return None
    return extrapolated_start(last, prev, (angle - last[0]) / (last[0] - prev[0]))


def _newton(model, q, quadriceps_force, load, tol, mtol, max_iter, data, warm=False):
    """The compiled Newton driver (:func:`knee_fmu.mechanics.newton.newton`: damped Newton, its Levenberg-Marquardt
    fallback; ``warm``: first chord steps on the start's Jacobian, MAX_CHORD_STEPS).
    Returns (q, residual, iterations, Status, element results at q)."""
    q, r, it, status, lig, con, misc = newton.newton(
        pack(model), data, np.asarray(q, float), float(quadriceps_force), np.asarray(load.force, float), np.asarray(load.moment, float),
        float(tol), float(mtol), int(max_iter), STEP_LIMIT, MOMENT_WEIGHT, MAX_CHORD_STEPS if warm else 0)
    return q, r, it, _STATUS[status], (lig, con, misc)


def validate_inputs(model, flexion, quadriceps_force, load):
    """Raise ValueError naming the bad input and its allowed range."""
    lo, hi = model.flexion_range
    if not _finite(flexion) or not (lo <= flexion <= hi):
        raise ValueError(f"knee.flexion = {flexion!r} rad: must be finite and in [{lo:.4f}, {hi:.4f}] rad")
    if not _finite(quadriceps_force) or quadriceps_force < 0:
        raise ValueError(f"quadriceps.force = {quadriceps_force!r} N: must be finite and >= 0")
    for label, vec in (("tibia.load.force", load.force), ("tibia.load.moment", load.moment)):
        if not _finite3(vec):
            raise ValueError(f"{label} = {vec!r}: must be 3 finite numbers")


def _finite(x):
    """A finite real scalar (float, int or numpy scalar; numpy's test for anything else)."""
    if type(x) is float or type(x) is int:
        return math.isfinite(x)
    return bool(np.isfinite(x))


def _finite3(vec):
    """Three finite numbers (a tuple or list of floats without numpy, anything else through numpy)."""
    if type(vec) in (tuple, list) and len(vec) == 3 and all(type(x) is float or type(x) is int for x in vec):
        return math.isfinite(vec[0]) and math.isfinite(vec[1]) and math.isfinite(vec[2])
    v = np.asarray(vec, float)
    return v.shape == (3,) and bool(np.all(np.isfinite(v)))


def solve_equilibrium(model, flexion, quadriceps_force=None, load=None, warm_start=None,
                      tolerance=1e-3, moment_tolerance=1e-4, max_iterations=100, data=None, reuse_jacobian=False) -> EquilibriumResult:
    """Solve the free coordinates at a prescribed flexion (rad); :func:`solve` with the result object.

    Args:
        quadriceps_force: vastii force (N, >= 0); default the model's tone. Values below the
            model's tone (``quadriceps.tone``) are raised to it; the result records the force used.
        load: TibiaLoad on the tibia origin, tibia frame; default none.
        warm_start: previous EquilibriumResult or coordinates (7,); default an unloaded guess.
        tolerance, moment_tolerance: residual limits (N; N.m).
        data: the kernels' data of the solve sequence (a KneeState's own); None: one of the model's for this solve, the
            mobile menisci starting at rest (:func:`solve_data`).
        reuse_jacobian: start the solve from ``warm_start`` with chord steps on the start's Jacobian (mechanics.newton's
            ``chord_steps``; what knee_fmu.solve.state's warm step does); the result is an equilibrium to the same tolerances.
    Raises:
        ValueError: a bad input (names the field and allowed range).
        EquilibriumError: no convergence, with the residual and the last iterate.
    """
    return result_of(model, solve(model, flexion, quadriceps_force, load, warm_start, tolerance, moment_tolerance, max_iterations, data,
                                  reuse_jacobian))


def solve(model, flexion, quadriceps_force=None, load=None, warm_start=None,
          tolerance=1e-3, moment_tolerance=1e-4, max_iterations=100, data=None, reuse_jacobian=False) -> Solution:
    """As :func:`solve_equilibrium` (same arguments and errors), the solution as the kernel's arrays.

    reuse_jacobian: the solve from ``warm_start`` begins with chord steps on the start's Jacobian (mechanics.newton's
    ``chord_steps``; the co-simulation's warm step, knee_fmu.solve.state), not with the damped Newton."""
    with solve_data(model, data) as d:
        return _solve(model, flexion, quadriceps_force, load, warm_start, tolerance, moment_tolerance, max_iterations, d,
                      reuse_jacobian and warm_start is not None)


def _solve(model, flexion, quadriceps_force, load, warm_start, tolerance, moment_tolerance, max_iterations, data, warm=False):
    quadriceps_force = model.quadriceps_tone if quadriceps_force is None else float(quadriceps_force)
    load = NO_LOAD if load is None else load
    flexion = float(flexion)
    validate_inputs(model, flexion, quadriceps_force, load)
    # the vastii never fall below the model's tone: with a slack patellar tendon and no
    # vastii force the patella's position on its path would be undetermined
    quadriceps_force = max(quadriceps_force, model.quadriceps_tone)
    start = None
    if warm_start is None:
        q0, start = _unloaded_walk(model, flexion, tolerance, moment_tolerance, max_iterations, data)
    else:
        q0 = np.array(warm_start.q if isinstance(warm_start, (EquilibriumResult, Solution)) else warm_start, dtype=float)
        if q0.shape != (N_COORD,) or not np.all(np.isfinite(q0)):
            raise ValueError(f"warm_start = {warm_start!r}: must be 7 finite coordinates")
    q0[0] = flexion
    q, r, it, status, rec = _newton(model, q0 if start is None else start, quadriceps_force, load, tolerance, moment_tolerance,
                                    max_iterations, data, warm)
    if status != Status.CONVERGED and start is not None:   # the walk's extrapolation missed: from its last point
        q, r, it, status, rec = _newton(model, q0, quadriceps_force, load, tolerance, moment_tolerance, max_iterations, data)
    total_it = it
    if status != Status.CONVERGED:
        # load continuation from the start point: ramp load and vastii force in steps
        for n_steps in (4, 16):
            qc, ok = q0.copy(), True
            base_quad = model.quadriceps_tone if warm_start is None else min(quadriceps_force, model.quadriceps_tone)
            for k in range(1, n_steps + 1):
                f = k / n_steps
                quad_k = base_quad + f * (quadriceps_force - base_quad)
                qc, r, it, status, rec = _newton(model, qc, quad_k, load.scaled(f), tolerance, moment_tolerance, max_iterations, data)
                total_it += it
                if status != Status.CONVERGED:
                    ok = False
                    break
            if ok:
                q = qc
                break
        else:
            raise EquilibriumError(
                f"equilibrium did not converge at flexion {np.degrees(flexion):.2f} deg, "
                f"quadriceps {quadriceps_force:.1f} N, tibia load force {tuple(load.force)} N moment {tuple(load.moment)} N.m: "
                f"{MESSAGES[status]}; residual {np.abs(r).max():.3g} "
                f"(free coordinates {dict(zip(COORDINATES[1:], np.round(q[1:], 6).tolist()))})",
                residual=r, last_iterate=qc, status=status)
    return Solution(q, r, int(total_it), int(Status.CONVERGED), rec[0], rec[1], rec[2], quadriceps_force, load)


def result_of(model, sol: Solution) -> EquilibriumResult:
    """The result object of a :class:`Solution` (built on demand: the FMU path never builds it)."""
    return _result(model, sol.q, sol.quadriceps_force, sol.load, sol.iterations, sol.r, (sol.lig, sol.con, sol.misc),
                   Status(sol.status), sol)


def _result(model, q, quadriceps_force, load, iterations, r, record=None, status=Status.CONVERGED, solution=None):
    """The result object from the element records at q (computed here if not given)."""
    lig, con, misc = record if record is not None else element_results(model, q, quadriceps_force)
    if solution is None:
        solution = Solution(q.copy(), np.asarray(r, float).copy(), int(iterations), int(status), lig, con, misc,
                            quadriceps_force, load)
    R = tibia_rotation(q)
    force_F, moment_F = misc[MISC_FORCE:MISC_FORCE + 3], misc[MISC_MOMENT:MISC_MOMENT + 3]   # knee structures on the tibia, femur frame
    pt = patellar_tendon_indices(model)
    acl = model.ligament_index("pACL")
    r_acl = model.lig_insertion[acl] if model.lig_insertion_body[acl] == TIBIA else model.lig_origin[acl]
    return EquilibriumResult(
        q=q.copy(), quadriceps_force=quadriceps_force, load=load, iterations=int(iterations),
        residual=float(np.abs(r).max()),
        ligament_length=lig[:, LIG_LENGTH].copy(), ligament_strain=lig[:, LIG_STRAIN].copy(),
        ligament_force=lig[:, LIG_TENSION].copy(),
        contact=compartments(con),
        patellar_tendon_force=float(lig[pt, LIG_TENSION].sum()),
        flexion_moment=float(-moment_F[2]),          # generalized force on flexion (rotation about -z)
        extensor_moment_arm=extensor_moment_arm(model, lig, misc),
        reaction_force=R.T @ force_F, reaction_moment=R.T @ moment_F,
        acl_tibial_attachment=model.knee_centre + q[3:6] + R @ r_acl,
        ligament_names=model.ligament_names, status=Status(status), message=MESSAGES[Status(status)],
        solution=solution,
    )
