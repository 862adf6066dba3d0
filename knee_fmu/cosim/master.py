"""The co-simulation master: fixed communication steps, Gauss-Seidel or Jacobi ordering,
optional fixed-point iteration, and Discard handling by retrying with halved steps
from the saved FMU states.

FMU states are saved only where a rollback can be needed: every step when iterating;
otherwise a checkpoint every :data:`CHECKPOINT_EVERY` steps. A Discard in a step without
saved states restores the last checkpoint, replays the steps since then with the
recorded inputs (the replay must reproduce the recorded values exactly, else the run
stops: an FMU that is not deterministic cannot be rolled back this way), and retries
the step from a state saved before it; from then on every step is saved.

Flow: :func:`~.system.load_system` -> :func:`~.system.validate_system` ->
:func:`run_system` (instantiate, initialize, step, free in try/finally) ->
:class:`~.results.CosimResult`.  Time is ``t0 + k*h``.
"""

from __future__ import annotations

import fnmatch
import math
import shutil
import time as _time

import numpy as np

from ..core.errors import KneeFmuError
from .results import CosimResult
from .runtime import KINDS, STATUS_NAMES, FmiStatusError, Unit, status_of
from .system import SystemDescription, validate_system


class CosimError(KneeFmuError, RuntimeError):
    """The co-simulation stopped: ``fmu``, ``time`` (s), ``variable`` and the partial ``result``."""

    def __init__(self, message, fmu=None, time=None, variable=None, result=None):
        super().__init__(message)
        self.fmu, self.time, self.variable, self.result = fmu, time, variable, result


#: steps between FMU state checkpoints when no step needs its own saved state (no iteration, no Discard yet)
CHECKPOINT_EVERY = 64


class _NeedRollback(Exception):
    """A step without saved states was discarded: the run loop rolls back to the last checkpoint."""


class _Loop:
    """The stepping loop's fixed data: units, value-vector layout, settings, clocks, preallocated buffers."""

    def __init__(self, desc, units, keys):
        self.desc, self.units, self.keys = desc, units, keys
        slot = {k: i for i, k in enumerate(keys)}
        self.conn_slots = np.array(sorted({slot[c.src] for c in desc.connections}), dtype=np.intp)
        self.jacobi = desc.ordering == "jacobi"
        self.can_state = all(u.can_state for u in units)
        # states before every step: iteration repeats each step; after a Discard (set then) halvings may follow
        self.state_every_step = bool(desc.iterate) and self.can_state
        self.checkpoints = self.can_state and desc.max_halvings > 0 and not desc.iterate
        self.checkpoint = None   # (step index, states, values at its start)
        self.t_state = 0.0
        self.rollbacks = 0
        n = len(keys)
        self._bufs = [np.empty(n) for _ in range(4)]   # pass outputs, reused (see _one_pass)
        self._next = 0
        self.conn_tmp = np.empty(len(self.conn_slots))
        for u in units:
            u.plan(slot)

    def buffer(self, avoid):
        """A preallocated value vector that is none of the arrays in ``avoid``."""
        for _ in range(len(self._bufs)):
            b = self._bufs[self._next]
            self._next = (self._next + 1) % len(self._bufs)
            if not any(b is a for a in avoid):
                return b
        return np.empty_like(self._bufs[0])

    def save(self):
        c0 = _time.perf_counter()
        states = [u.get_state() for u in self.units]
        self.t_state += _time.perf_counter() - c0
        return states

    def free(self, states):
        c0 = _time.perf_counter()
        for u, st in zip(self.units, states):
            u.free_state(st)
        self.t_state += _time.perf_counter() - c0


# Longer than 80 lines: instantiate, initialize in dependency order, step and free share one try/finally, so that every
# failure (at any stage) still frees each FMU as FMI 2.0 allows and returns the points computed so far; the step
# itself is _macro_step / _roll_back.
def run_system(desc: SystemDescription, progress: bool = True, infos: dict | None = None) -> CosimResult:
    """Run the co-simulation; returns the CosimResult (also on failure: ``completed`` False).

    Raises SystemDescriptionError before anything runs if the description is invalid.
    Failures while running (fmi2Error/Fatal, an unrecoverable Discard, a
    non-finite exchanged value) end the run: the result holds the
    communication points computed so far and ``message`` names FMU, time and variable.
    """
    infos = validate_system(desc) if infos is None else infos
    log = []
    units = []
    h, t0 = float(desc.step), float(desc.start_time)
    n_steps = int(round((desc.stop_time - t0) / h))
    exchanged = [c.src for c in desc.connections]
    exchanged = list(dict.fromkeys(exchanged))
    result = CosimResult(columns={"time": np.zeros(0)}, log=log)
    record = exchanged
    data = None          # (n_steps + 1, 1 + len(record)): time, then the value vector
    rows = 0
    loop = None
    wall0 = _time.perf_counter()
    step0 = None
    try:
        # instantiate and initialize, in description order
        for spec in desc.fmus:
            u = Unit(infos[spec.name], log)
            units.append(u)
            u.slave.instantiate(loggingOn=True, callbacks=u._cb)
            u.instantiated = True
        by_name = {u.name: u for u in units}
        for c in desc.connections:
            v = by_name[c.dst_fmu].vars[c.dst_var]
            by_name[c.dst_fmu].inputs.append((v.valueReference, v.type, c.src))
        recorded = []
        for u in units:
            keys = set(k.split(".", 1)[1] for k in exchanged if k.split(".", 1)[0] == u.name)
            for pattern in desc.record:
                fmu, pat = pattern.split(".", 1)
                if fmu == u.name:
                    keys |= {n for n, v in u.vars.items() if v.causality == "output"
                             and v.type in KINDS and fnmatch.fnmatchcase(n, pat)}
            u.outputs = [(f"{u.name}.{n}", u.vars[n].valueReference, u.vars[n].type) for n in sorted(keys)]
            recorded += [k for k, _, _ in u.outputs]
        record = list(dict.fromkeys(exchanged + sorted(set(recorded) - set(exchanged))))
        loop = _Loop(desc, units, record)
        slot = {k: i for i, k in enumerate(record)}
        data = np.empty((n_steps + 1, 1 + len(record)))
        values = np.zeros(len(record))
        for u in units:
            params = [(u.vr(p), u.vars[p].type, val) for p, val in u.info.spec.parameters.items()]
            u.slave.setupExperiment(startTime=t0, stopTime=desc.stop_time)
            try:
                u.slave.enterInitializationMode()
                u.set_values(params)
            except Exception as exc:
                u.worst_status = max(u.worst_status, status_of(exc))
                raise CosimError(f"FMU {u.name!r} failed to initialize at t = {t0} s: {exc}; "
                                 f"last message: {u.last_message!r}", u.name, t0) from exc
        # leave initialization in dependency order: each unit gets the t0 outputs of the units
        # before it, so row 0 is one consistent pass (as a Gauss-Seidel step) and not start values
        ready = set()
        for u in _init_order(units):
            known = [(vr, typ, values[slot[src]]) for vr, typ, src in u.inputs if src.split(".", 1)[0] in ready]
            try:
                if known:
                    u.set_values(known)
                u.slave.exitInitializationMode()
            except Exception as exc:
                u.worst_status = max(u.worst_status, status_of(exc))
                raise CosimError(f"FMU {u.name!r} failed to initialize at t = {t0} s: {exc}; "
                                 f"last message: {u.last_message!r}", u.name, t0) from exc
            try:
                u.read_outputs(values)
            except FmiStatusError as exc:
                u.worst_status = max(u.worst_status, exc.status)
                raise CosimError(f"FMU {u.name!r}: {exc} after initialization; last message: "
                                 f"{u.last_message!r}", u.name, t0) from exc
            ready.add(u.name)
            result.init_order.append(u.name)
        data[0, 0], data[0, 1:] = t0, values
        rows = 1
        result.init_s = _time.perf_counter() - wall0
        step0 = _time.perf_counter()
        bar = None
        if progress:
            try:
                from tqdm import tqdm
                bar = tqdm(total=n_steps, unit="step", desc="co-simulation", leave=False, mininterval=0.5)
            except ImportError:
                bar = None
        try:
            k = 0
            while k < n_steps:
                t = t0 + k * h
                if loop.checkpoints and k % CHECKPOINT_EVERY == 0:
                    if loop.checkpoint is not None:
                        loop.free(loop.checkpoint[1])
                        loop.checkpoint = None
                    loop.checkpoint = (k, loop.save(), values.copy())
                try:
                    values = _macro_step(loop, values, t, h, result, depth=0)
                except _NeedRollback:
                    values = _roll_back(loop, data, k, t0, h, result)
                    loop.state_every_step = True   # a Discard was seen: save the state before every step now
                    loop.checkpoints = False
                    values = _macro_step(loop, values, t, h, result, depth=0)
                if not math.isfinite(float(values.sum())) and not np.isfinite(values).all():
                    bad = int(np.flatnonzero(~np.isfinite(values))[0])
                    fmu, var = record[bad].split(".", 1)
                    raise CosimError(f"FMU {fmu!r} output {var!r} is not finite ({values[bad]}) "
                                     f"at t = {t + h:.6f} s", fmu, t + h, var)
                result.steps += 1
                data[rows, 0] = t0 + (k + 1) * h
                data[rows, 1:] = values
                rows += 1
                if bar is not None and k % 64 == 63:
                    bar.update(64)
                k += 1
        finally:
            if bar is not None:
                bar.close()
            if loop.checkpoint is not None:
                try:
                    loop.free(loop.checkpoint[1])
                except Exception:  # noqa: BLE001 - an FMU in error: freeInstance follows
                    pass
                loop.checkpoint = None
    except CosimError as exc:
        result.completed = False
        result.message = str(exc)
        exc.result = result
    finally:
        if step0 is None:
            result.init_s = _time.perf_counter() - wall0
        else:
            result.wall_s = _time.perf_counter() - step0
        for u in units:
            # FMI 2.0: after fmi2Error only fmi2FreeInstance is allowed, after fmi2Fatal nothing
            if u.instantiated and u.worst_status < 4:
                try:
                    if u.worst_status < 3:
                        u.slave.terminate()
                except Exception:  # noqa: BLE001 - free whatever state it is in
                    pass
                try:
                    u.slave.freeInstance()
                    shutil.rmtree(u.unzipdir, ignore_errors=True)
                except Exception:  # noqa: BLE001
                    pass
        if data is None:
            result.columns = {"time": np.zeros(0), **{k: np.zeros(0) for k in record}}
        else:
            block = data[:rows]
            result.columns = {"time": block[:, 0], **{k: block[:, 1 + j] for j, k in enumerate(record)}}
        result.simulated_s = float(result.columns["time"][-1] - t0) if rows else 0.0
        if loop is not None:
            for u in units:
                result.timing.update({f"{u.name}.set": u.t_set, f"{u.name}.do_step": u.t_step,
                                      f"{u.name}.get": u.t_get})
            result.counts = {"rollbacks": loop.rollbacks, **{f"{u.name}.states_saved": u.n_saved for u in units}}
            result.timing["state"] = loop.t_state
    return result


def _init_order(units) -> list:
    """Units in dependency order (each after the units feeding its inputs); a loop is broken in description order."""
    feeds = {u.name: {src.split(".", 1)[0] for _, _, src in u.inputs} - {u.name} for u in units}
    order, done, pending = [], set(), list(units)
    while pending:
        u = next((u for u in pending if feeds[u.name] <= done), pending[0])
        order.append(u)
        done.add(u.name)
        pending.remove(u)
    return order


def _one_pass(loop, latest, t, h, keep=()):
    """One pass over the units from t to t + h; returns (new values, None) or (None, discarding unit).

    latest: exchanged values the inputs start from (values at t, or the previous
    iterate); keep: further vectors the caller still reads (the new values go into
    a preallocated vector that is none of these).  Gauss-Seidel feeds each unit the values its predecessors just
    produced; Jacobi feeds every unit ``latest``.
    """
    clock = _time.perf_counter
    new = loop.buffer((latest, *keep))   # a preallocated vector, not one the caller still reads
    new[:] = latest
    source = latest if loop.jacobi else new
    for u in loop.units:
        c0 = clock()
        try:
            u.write_inputs(source)
        except FmiStatusError as exc:
            u.worst_status = max(u.worst_status, exc.status)
            bad = next((src for _, _, src in u.inputs
                        if not math.isfinite(source[loop.keys.index(src)])), None)
            raise CosimError(f"FMU {u.name!r} rejected its inputs at t = {t:.6f} s"
                             f"{f' (non-finite {bad})' if bad else ''}: {exc}; last message: "
                             f"{u.last_message!r}", u.name, t, bad) from exc
        c1 = clock()
        status = u.do_step(t, h)
        c2 = clock()
        u.t_set += c1 - c0
        u.t_step += c2 - c1
        if status > 1:
            if status == 2:
                return None, u
            u.worst_status = max(u.worst_status, status)
            names = ", ".join(f"{src}={source[loop.keys.index(src)]:.6g}" for _, _, src in u.inputs)
            raise CosimError(
                f"FMU {u.name!r} returned {STATUS_NAMES[min(status, 4)]} "
                f"from doStep at t = {t:.6f} s (h = {h:g} s); last message: {u.last_message!r}; "
                f"inputs: {names}", u.name, t, u.last_message)
        try:
            u.read_outputs(new)
        except FmiStatusError as exc:
            u.worst_status = max(u.worst_status, exc.status)
            raise CosimError(f"FMU {u.name!r}: {exc} at t = {t + h:.6f} s; last message: "
                             f"{u.last_message!r}", u.name, t + h) from exc
        u.t_get += clock() - c2
    return new, None


def _macro_step(loop, values, t, h, result, depth):
    """Advance all units from t to t + h; Discard -> two half steps from the saved state."""
    desc = loop.desc
    states = loop.save() if (loop.state_every_step or depth > 0) and loop.can_state else None
    try:
        new, failed = _one_pass(loop, values, t, h)
        it = 1
        while new is not None and desc.iterate and it < desc.max_iterations:
            # fixed point: repeat the step from the saved state with the latest exchanged values
            prev = new
            _restore(loop, states)
            new, failed = _one_pass(loop, prev, t, h, keep=(values,))
            it += 1
            if new is not None and _converged(loop, new, prev):
                break
        result.iterations += it
        if new is not None:
            return new
        # discard: retry with halved steps from the saved state
        if states is None and depth == 0 and loop.checkpoint is not None and desc.max_halvings > 0:
            raise _NeedRollback()   # counted when the step is retried with its state saved
        result.discarded_steps += 1
        if states is None or depth >= desc.max_halvings:
            why = "no FMU state support" if states is None else f"{depth} halvings"
            raise CosimError(f"FMU {failed.name!r} discarded the step at t = {t:.6f} s (h = {h:g} s) "
                             f"after {why}; last message: {failed.last_message!r}", failed.name, t,
                             failed.last_message)
        _restore(loop, states)
        mid = _macro_step(loop, values, t, h / 2, result, depth + 1).copy()
        return _macro_step(loop, mid, t + h / 2, h / 2, result, depth + 1)
    finally:
        if states is not None:
            loop.free(states)


def _roll_back(loop, data, k, t0, h, result):
    """Restore the last checkpoint and replay the steps up to step k (start of the discarded one) with the recorded
    inputs; returns the values at the start of step k. The replay must reproduce the recorded rows exactly."""
    k0, states, values = loop.checkpoint
    _restore(loop, states)
    loop.rollbacks += 1
    iterations = result.iterations
    for j in range(k0, k):
        try:
            values = _macro_step(loop, values, t0 + j * h, h, result, depth=0).copy()
        except _NeedRollback:
            raise CosimError(f"rolling back to t = {t0 + k0 * h:.6f} s for a Discard at t = {t0 + k * h:.6f} s: the "
                             f"replay of t = {t0 + j * h:.6f} s was discarded although it was accepted before (an FMU "
                             f"that does not repeat a step exactly cannot be rolled back this way)", None, t0 + j * h) from None
        if not np.array_equal(values, data[j + 1, 1:]):
            bad = int(np.flatnonzero(values != data[j + 1, 1:])[0])
            raise CosimError(f"rolling back to t = {t0 + k0 * h:.6f} s for a Discard at t = {t0 + k * h:.6f} s: "
                             f"the replay of t = {t0 + j * h:.6f} s gave {loop.keys[bad]} = {values[bad]!r}, recorded "
                             f"{data[j + 1, 1 + bad]!r} (an FMU that does not repeat a step exactly cannot be rolled "
                             f"back without a state saved before every step)", loop.keys[bad].split(".", 1)[0], t0 + j * h)
    result.iterations = iterations   # the replayed passes are not new steps
    return values


def _restore(loop, states):
    if states is None:
        return
    c0 = _time.perf_counter()
    for u, s in zip(loop.units, states):
        try:
            u.set_state(s)
        except FmiStatusError as exc:
            u.worst_status = max(u.worst_status, exc.status)
            raise CosimError(f"FMU {u.name!r}: {exc} while rolling back; last message: "
                             f"{u.last_message!r}", u.name) from exc
    loop.t_state += _time.perf_counter() - c0


def _converged(loop, a, b) -> bool:
    s = loop.conn_slots
    return bool(np.all(np.abs(a[s] - b[s]) <= loop.desc.tolerance * np.maximum(1.0, np.abs(b[s]))))
