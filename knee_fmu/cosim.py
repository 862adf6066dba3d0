"""A small reusable FMI 2.0 co-simulation master over fmpy's low-level API.

System description (TOML)::

    [simulation]
    step = 1e-3               # s, fixed communication step
    stop_time = 1.0485        # s (start_time = 0 by default)
    ordering = "gauss-seidel" # or "jacobi"
    iterate = false           # fixed-point iteration of the algebraic loop
    tolerance = 1e-3          # on exchanged values, relative to max(1, |value|)
    max_iterations = 10
    max_halvings = 4          # Discard -> retry with h/2, h/4, ... from the saved state

    [[fmu]]
    name = "Gait"
    path = "../dist/RigidLimbGait.fmu"   # relative to the description file
    parameters = { body_mass = 77.5 }

    [[connection]]
    from = "Gait.knee.flexion"
    to = "Knee.knee.flexion"

    [output]
    record = ["Knee.ligament.*.force", "Knee.contact.*"]   # fnmatch patterns

Flow: :func:`load_system` -> :func:`validate_system` (every problem at once,
before anything is instantiated) -> :func:`run_system` (instantiate, step,
free in try/finally) -> :class:`CosimResult` (written by :func:`write_csv`,
gait report by :func:`write_gait_report`).  Time is ``t0 + k*h``.
"""

from __future__ import annotations

import ctypes
import difflib
import fnmatch
import json
import math
import shutil
import time as _time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import tomllib

ORDERINGS = ("gauss-seidel", "jacobi")


class SystemDescriptionError(ValueError):
    """The system description is invalid; ``problems`` lists every problem found."""

    def __init__(self, problems):
        self.problems = list(problems)
        super().__init__("invalid system description:\n- " + "\n- ".join(self.problems))


class CosimError(RuntimeError):
    """The co-simulation stopped: ``fmu``, ``time`` (s), ``variable`` and the partial ``result``."""

    def __init__(self, message, fmu=None, time=None, variable=None, result=None):
        super().__init__(message)
        self.fmu, self.time, self.variable, self.result = fmu, time, variable, result


@dataclass(frozen=True)
class FmuSpec:
    name: str
    path: Path
    parameters: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    src_fmu: str
    src_var: str
    dst_fmu: str
    dst_var: str

    @property
    def src(self):
        return f"{self.src_fmu}.{self.src_var}"

    @property
    def dst(self):
        return f"{self.dst_fmu}.{self.dst_var}"


@dataclass(frozen=True)
class SystemDescription:
    """FMUs, connections and master settings (step s, times s, tolerance 1)."""
    fmus: tuple
    connections: tuple
    step: float = 1e-3
    start_time: float = 0.0
    stop_time: float = 1.0
    ordering: str = "gauss-seidel"
    iterate: bool = False
    tolerance: float = 1e-3
    max_iterations: int = 10
    max_halvings: int = 4
    record: tuple = ()

    def with_options(self, **kw) -> "SystemDescription":
        """Copy with settings replaced (None values are ignored)."""
        return replace(self, **{k: v for k, v in kw.items() if v is not None})


def _split(ref: str, where: str, problems: list):
    if not isinstance(ref, str) or "." not in ref:
        problems.append(f"{where}: {ref!r} must be 'FMU.variable', e.g. 'Gait.knee.flexion'")
        return None, None
    fmu, var = ref.split(".", 1)
    return fmu, var


def load_system(path, **overrides) -> SystemDescription:
    """Read a TOML system description; relative FMU paths are relative to the file.

    overrides: SystemDescription fields (step, stop_time, ordering, iterate, ...).
    Raises SystemDescriptionError for malformed entries (names checked later).
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SystemDescriptionError([f"{path}: cannot read: {exc}"]) from exc
    return system_from_dict(data, base_dir=path.parent, **overrides)


def system_from_dict(data: dict, base_dir=".", **overrides) -> SystemDescription:
    """Build a SystemDescription from the parsed TOML structure (see module doc)."""
    problems = []
    base = Path(base_dir)
    fmus = []
    for i, f in enumerate(data.get("fmu", [])):
        if "name" not in f or "path" not in f:
            problems.append(f"fmu[{i}]: needs 'name' and 'path'")
            continue
        p = Path(f["path"])
        fmus.append(FmuSpec(str(f["name"]), p if p.is_absolute() else base / p,
                            dict(f.get("parameters", {}))))
    if not fmus:
        problems.append("no [[fmu]] entries")
    conns = []
    for i, c in enumerate(data.get("connection", [])):
        sf, sv = _split(c.get("from"), f"connection[{i}].from", problems)
        df, dv = _split(c.get("to"), f"connection[{i}].to", problems)
        if sf is not None and df is not None:
            conns.append(Connection(sf, sv, df, dv))
    sim = dict(data.get("simulation", {}))
    record = tuple(data.get("output", {}).get("record", ()))
    if problems:
        raise SystemDescriptionError(problems)
    known = {"step", "start_time", "stop_time", "ordering", "iterate", "tolerance",
             "max_iterations", "max_halvings"}
    unknown = set(sim) - known
    if unknown:
        raise SystemDescriptionError([f"[simulation]: unknown keys {sorted(unknown)}; valid: {sorted(known)}"])
    desc = SystemDescription(tuple(fmus), tuple(conns), record=record, **sim)
    return desc.with_options(**overrides)


# ---------------------------------------------------------------- validation

@dataclass
class _Info:
    """Model description facts of one FMU: name -> variable."""
    spec: FmuSpec
    md: object
    variables: dict


def _names_hint(names, wanted):
    close = difflib.get_close_matches(wanted, names, n=3)
    hint = f" (did you mean {', '.join(close)}?)" if close else ""
    return f"{hint}; valid: {sorted(names)}"


def validate_system(desc: SystemDescription) -> dict:
    """Check FMU files, names, causalities and settings; return {fmu name: _Info}.

    Raises SystemDescriptionError with every problem, each naming the entry
    and listing valid names.
    """
    from fmpy import read_model_description

    problems = []
    infos = {}
    names = [f.name for f in desc.fmus]
    for n in {n for n in names if names.count(n) > 1}:
        problems.append(f"fmu name {n!r} used more than once")
    if not (math.isfinite(desc.step) and desc.step > 0):
        problems.append(f"simulation.step must be > 0 s, got {desc.step!r}")
    if not desc.stop_time > desc.start_time:
        problems.append(f"simulation.stop_time ({desc.stop_time}) must exceed start_time ({desc.start_time})")
    if desc.ordering not in ORDERINGS:
        problems.append(f"simulation.ordering must be one of {list(ORDERINGS)}, got {desc.ordering!r}")
    if not desc.tolerance > 0:
        problems.append(f"simulation.tolerance must be > 0, got {desc.tolerance!r}")
    if not (isinstance(desc.max_iterations, int) and desc.max_iterations >= 1):
        problems.append(f"simulation.max_iterations must be an integer >= 1, got {desc.max_iterations!r}")
    if not (isinstance(desc.max_halvings, int) and 0 <= desc.max_halvings <= 20):
        problems.append(f"simulation.max_halvings must be an integer in [0, 20], got {desc.max_halvings!r}")
    for spec in desc.fmus:
        if not spec.path.is_file():
            problems.append(f"fmu {spec.name!r}: file not found: {spec.path}")
            continue
        try:
            md = read_model_description(str(spec.path), validate=False)
        except Exception as exc:  # noqa: BLE001 - report any unreadable FMU
            problems.append(f"fmu {spec.name!r}: cannot read modelDescription: {exc}")
            continue
        if md.coSimulation is None:
            problems.append(f"fmu {spec.name!r}: not a co-simulation FMU")
            continue
        infos[spec.name] = _Info(spec, md, {v.name: v for v in md.modelVariables})
        if desc.iterate and not md.coSimulation.canGetAndSetFMUstate:
            problems.append(f"fmu {spec.name!r}: iterate = true needs canGetAndSetFMUstate")
        params = [n for n, v in infos[spec.name].variables.items() if v.causality == "parameter"]
        for p, value in spec.parameters.items():
            v = infos[spec.name].variables.get(p)
            if v is None or v.causality != "parameter":
                what = "unknown parameter" if v is None else f"{p!r} has causality {v.causality!r}, not a parameter"
                problems.append(f"fmu {spec.name!r}: {what if v is not None else what + ' ' + repr(p)}"
                                + _names_hint(params, p))
            elif v.type == "String" and not isinstance(value, str):
                problems.append(f"fmu {spec.name!r}: parameter {p!r} is a String, got {value!r}")
            elif v.type in ("Real", "Integer") and (isinstance(value, (str, bool)) or not isinstance(value, (int, float))):
                problems.append(f"fmu {spec.name!r}: parameter {p!r} is {v.type}, got {value!r}")
    seen_dst = {}
    for c in desc.connections:
        ok = True
        for side, fmu, var, need in (("from", c.src_fmu, c.src_var, "output"), ("to", c.dst_fmu, c.dst_var, "input")):
            ref = f"{fmu}.{var}"
            if fmu not in names:
                problems.append(f"connection {c.src} -> {c.dst}: unknown FMU {fmu!r} in '{side}'; valid: {names}")
                ok = False
                continue
            if fmu not in infos:
                ok = False
                continue
            v = infos[fmu].variables.get(var)
            valid = [n for n, x in infos[fmu].variables.items() if x.causality == need]
            if v is None:
                problems.append(f"connection {c.src} -> {c.dst}: unknown variable {ref!r} in '{side}'"
                                + _names_hint(valid, var))
                ok = False
            elif v.causality != need:
                problems.append(f"connection {c.src} -> {c.dst}: {ref!r} has causality {v.causality!r}, "
                                f"'{side}' needs an {need}" + _names_hint(valid, var))
                ok = False
        if ok:
            ts, td = infos[c.src_fmu].variables[c.src_var].type, infos[c.dst_fmu].variables[c.dst_var].type
            if ts != td:
                problems.append(f"connection {c.src} -> {c.dst}: type mismatch {ts} -> {td}")
            elif ts not in _KINDS:
                problems.append(f"connection {c.src} -> {c.dst}: {ts} variables cannot be exchanged "
                                f"(only {', '.join(sorted(_KINDS))})")
            if c.dst in seen_dst:
                problems.append(f"input {c.dst} is connected twice (from {seen_dst[c.dst]} and {c.src})")
            seen_dst[c.dst] = c.src
    for pattern in desc.record:
        fmu = pattern.split(".", 1)[0]
        if fmu not in names:
            problems.append(f"output.record {pattern!r}: unknown FMU {fmu!r}; valid: {names}")
    if problems:
        raise SystemDescriptionError(problems)
    return infos


# ---------------------------------------------------------------- running

@dataclass
class CosimResult:
    """Recorded columns (name -> array) at the communication points, and run facts.

    timing: seconds spent in the stepping loop per activity: ``<FMU>.set``,
    ``<FMU>.do_step``, ``<FMU>.get`` (the FMI calls and the master's packing
    around them), ``state`` (get/set/free FMU state); the rest of ``wall_s``
    is the master's own bookkeeping (recording, checks, iteration logic).
    """
    columns: dict
    completed: bool = True
    message: str = ""
    steps: int = 0
    discarded_steps: int = 0
    iterations: int = 0
    wall_s: float = 0.0         # stepping loop only
    init_s: float = 0.0         # instantiate + initialize (first run also compiles the knee's kernels)
    simulated_s: float = 0.0
    log: list = field(default_factory=list)
    timing: dict = field(default_factory=dict)

    def array(self, name) -> np.ndarray:
        return np.asarray(self.columns[name], float)

    @property
    def real_time_factor(self) -> float:
        return self.simulated_s / self.wall_s if self.wall_s > 0 else float("nan")


#: FMI type -> (ctypes element, setter, getter); every exchanged value travels as a float
_KINDS = {"Real": (ctypes.c_double, "fmi2SetReal", "fmi2GetReal"),
          "Integer": (ctypes.c_int, "fmi2SetInteger", "fmi2GetInteger"),
          "Enumeration": (ctypes.c_int, "fmi2SetInteger", "fmi2GetInteger"),
          "Boolean": (ctypes.c_int, "fmi2SetBoolean", "fmi2GetBoolean")}
_STATUS = ("ok", "warning", "discard", "error", "fatal")


class _FmiStatus(RuntimeError):
    """An FMI call returned Discard or worse (``status``), raised by the master's raw calls."""

    def __init__(self, function, status):
        super().__init__(f"{function} returned {_STATUS[min(int(status), 4)]}")
        self.function, self.status = function, int(status)


class _Group:
    """One FMI type of a unit's inputs or outputs: value references and a preallocated buffer.

    ``view`` is a numpy view of the ctypes buffer; ``slots`` index the master's value vector.
    """

    def __init__(self, fn, fname, ctype, vrs, slots):
        n = len(vrs)
        self.fn, self.fname, self.n = fn, fname, n
        self.vrs = (ctypes.c_uint * n)(*vrs)
        self.buf = (ctype * n)()
        self.view = np.ctypeslib.as_array(self.buf)
        self.slots = np.asarray(slots, dtype=np.intp)
        self.real = ctype is ctypes.c_double


class _Unit:
    """One FMU instance: value references, exchange lists, fmpy slave."""

    def __init__(self, info: _Info, log: list):
        from fmpy import extract
        from fmpy.fmi2 import FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

        self.name = info.spec.name
        self.info = info
        self.vars = info.variables
        self.last_message = ""
        self.unzipdir = extract(str(info.spec.path))    # removed again when the instance is freed

        def logger(env, instance, status, category, message):
            text = message.decode("utf-8", "replace") if message else ""
            self.last_message = text
            log.append((self.name, int(status), text))

        # keep the callbacks alive for the life of the instance (fmpy's own pattern)
        from fmpy import calloc, free
        self._cb = fmi2CallbackFunctions()
        self._cb.logger = fmi2CallbackLoggerTYPE(logger)
        self._cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(ctypes.byref(self._cb))
        except Exception:  # noqa: BLE001 - the proxy only formats printf-style messages
            pass
        md = info.md
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=self.unzipdir,
                               modelIdentifier=md.coSimulation.modelIdentifier,
                               instanceName=self.name)
        self.instantiated = False
        self.worst_status = 0   # 3 error: only freeInstance allowed; 4 fatal: nothing
        self.inputs = []   # (dst vr, dst type, src key)
        self.outputs = []  # (key, vr, type)
        self.can_state = bool(md.coSimulation.canGetAndSetFMUstate)
        self.t_set = self.t_step = self.t_get = 0.0   # s in the stepping loop

    def vr(self, name):
        return self.vars[name].valueReference

    def set_values(self, items):
        """items: [(vr, type, value)] grouped per type (parameters, through fmpy)."""
        by = {}
        for vr, typ, value in items:
            by.setdefault(typ, ([], []))
            by[typ][0].append(vr)
            by[typ][1].append(value)
        for typ, (vrs, vals) in by.items():
            if typ == "Real":
                self.slave.setReal(vrs, [float(v) for v in vals])
            elif typ in ("Integer", "Enumeration"):
                self.slave.setInteger(vrs, [int(v) for v in vals])
            elif typ == "Boolean":
                self.slave.setBoolean(vrs, [bool(v) for v in vals])
            else:
                self.slave.setString(vrs, [str(v) for v in vals])

    # ------------------------------------------------------------ the stepping loop's raw calls

    def plan(self, slot: dict):
        """Preallocate one buffer per FMI type for the inputs and the outputs.

        slot: exchanged/recorded key -> index in the master's value vector.  The
        loop then makes one set call and one get call per type and unit, with
        the raw fmpy ctypes functions (status codes checked here).
        """
        fns = self.slave._functions
        self._comp = self.slave.component
        self._do_step = fns["fmi2DoStep"]
        self._get_state, self._set_state = fns["fmi2GetFMUstate"], fns["fmi2SetFMUstate"]
        self._free_state = fns["fmi2FreeFMUstate"]

        def groups(items, which):
            by = {}
            for vr, typ, key in items:
                by.setdefault(typ, []).append((vr, slot[key]))
            out = []
            for typ, rows in by.items():
                ctype, setter, getter = _KINDS[typ]
                fname = setter if which == "set" else getter
                out.append(_Group(fns[fname], fname, ctype, [r[0] for r in rows], [r[1] for r in rows]))
            return out

        self.in_groups = groups(self.inputs, "set")
        self.out_groups = groups([(vr, typ, key) for key, vr, typ in self.outputs], "get")

    def write_inputs(self, values):
        for g in self.in_groups:
            if g.real:
                np.take(values, g.slots, out=g.view)
            else:
                g.view[:] = np.rint(values[g.slots])
            status = g.fn(self._comp, g.vrs, g.n, g.buf)
            if status > 1:
                raise _FmiStatus(g.fname, status)

    def read_outputs(self, values):
        for g in self.out_groups:
            status = g.fn(self._comp, g.vrs, g.n, g.buf)
            if status > 1:
                raise _FmiStatus(g.fname, status)
            values[g.slots] = g.view

    def do_step(self, t, h) -> int:
        return int(self._do_step(self._comp, t, h, 1))

    def get_state(self):
        from fmpy.fmi2 import fmi2FMUstate
        state = fmi2FMUstate()
        status = self._get_state(self._comp, ctypes.byref(state))
        if status > 1:
            raise _FmiStatus("fmi2GetFMUstate", status)
        return state

    def set_state(self, state):
        status = self._set_state(self._comp, state)
        if status > 1:
            raise _FmiStatus("fmi2SetFMUstate", status)

    def free_state(self, state):
        self._free_state(self._comp, ctypes.byref(state))


def _status_of(exc) -> int:
    return int(getattr(exc, "status", 3))


class _Loop:
    """The stepping loop's fixed data: units, value-vector layout, settings, clocks."""

    def __init__(self, desc, units, keys):
        self.desc, self.units, self.keys = desc, units, keys
        slot = {k: i for i, k in enumerate(keys)}
        self.conn_slots = np.array(sorted({slot[c.src] for c in desc.connections}), dtype=np.intp)
        self.jacobi = desc.ordering == "jacobi"
        self.need_state = (desc.iterate or desc.max_halvings > 0) and all(u.can_state for u in units)
        self.t_state = 0.0
        for u in units:
            u.plan(slot)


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
            u = _Unit(infos[spec.name], log)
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
                             and v.type in _KINDS and fnmatch.fnmatchcase(n, pat)}
            u.outputs = [(f"{u.name}.{n}", u.vars[n].valueReference, u.vars[n].type) for n in sorted(keys)]
            recorded += [k for k, _, _ in u.outputs]
        record = list(dict.fromkeys(exchanged + sorted(set(recorded) - set(exchanged))))
        for u in units:
            params = [(u.vr(p), u.vars[p].type, val) for p, val in u.info.spec.parameters.items()]
            u.slave.setupExperiment(startTime=t0, stopTime=desc.stop_time)
            try:
                u.slave.enterInitializationMode()
                u.set_values(params)
                u.slave.exitInitializationMode()
            except Exception as exc:
                u.worst_status = max(u.worst_status, _status_of(exc))
                raise CosimError(f"FMU {u.name!r} failed to initialize at t = {t0} s: {exc}; "
                                 f"last message: {u.last_message!r}", u.name, t0) from exc
        loop = _Loop(desc, units, record)
        data = np.empty((n_steps + 1, 1 + len(record)))
        values = np.zeros(len(record))
        for u in units:
            try:
                u.read_outputs(values)
            except _FmiStatus as exc:
                u.worst_status = max(u.worst_status, exc.status)
                raise CosimError(f"FMU {u.name!r}: {exc} after initialization; last message: "
                                 f"{u.last_message!r}", u.name, t0) from exc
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
            for k in range(n_steps):
                t = t0 + k * h
                values = _macro_step(loop, values, t, h, result, depth=0)
                if not np.isfinite(values).all():
                    bad = int(np.flatnonzero(~np.isfinite(values))[0])
                    fmu, var = record[bad].split(".", 1)
                    raise CosimError(f"FMU {fmu!r} output {var!r} is not finite ({values[bad]}) "
                                     f"at t = {t + h:.6f} s", fmu, t + h, var)
                result.steps += 1
                data[rows, 0], data[rows, 1:] = t0 + (k + 1) * h, values
                rows += 1
                if bar is not None and k % 64 == 63:
                    bar.update(64)
        finally:
            if bar is not None:
                bar.close()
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
            result.timing["state"] = loop.t_state
    return result


def _one_pass(loop, latest, t, h):
    """One pass over the units from t to t + h; returns (new values, None) or (None, discarding unit).

    latest: exchanged values the inputs start from (values at t, or the previous
    iterate).  Gauss-Seidel feeds each unit the values its predecessors just
    produced; Jacobi feeds every unit ``latest``.
    """
    clock = _time.perf_counter
    new = latest.copy()
    source = latest if loop.jacobi else new
    for u in loop.units:
        c0 = clock()
        try:
            u.write_inputs(source)
        except _FmiStatus as exc:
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
                f"FMU {u.name!r} returned {_STATUS[min(status, 4)]} "
                f"from doStep at t = {t:.6f} s (h = {h:g} s); last message: {u.last_message!r}; "
                f"inputs: {names}", u.name, t, u.last_message)
        try:
            u.read_outputs(new)
        except _FmiStatus as exc:
            u.worst_status = max(u.worst_status, exc.status)
            raise CosimError(f"FMU {u.name!r}: {exc} at t = {t + h:.6f} s; last message: "
                             f"{u.last_message!r}", u.name, t + h) from exc
        u.t_get += clock() - c2
    return new, None


def _macro_step(loop, values, t, h, result, depth):
    """Advance all units from t to t + h; Discard -> two half steps from the saved state."""
    desc, units = loop.desc, loop.units
    clock = _time.perf_counter
    states = None
    if loop.need_state:
        c0 = clock()
        states = [u.get_state() for u in units]
        loop.t_state += clock() - c0
    try:
        new, failed = _one_pass(loop, values, t, h)
        it = 1
        while new is not None and desc.iterate and it < desc.max_iterations:
            # fixed point: repeat the step from the saved state with the latest exchanged values
            prev = new
            _restore(loop, states)
            new, failed = _one_pass(loop, prev, t, h)
            it += 1
            if new is not None and _converged(loop, new, prev):
                break
        result.iterations += it
        if new is not None:
            return new
        # discard: retry with halved steps from the saved state
        result.discarded_steps += 1
        if states is None or depth >= desc.max_halvings:
            why = "no FMU state support" if states is None else f"{depth} halvings"
            raise CosimError(f"FMU {failed.name!r} discarded the step at t = {t:.6f} s (h = {h:g} s) "
                             f"after {why}; last message: {failed.last_message!r}", failed.name, t,
                             failed.last_message)
        _restore(loop, states)
        mid = _macro_step(loop, values, t, h / 2, result, depth + 1)
        return _macro_step(loop, mid, t + h / 2, h / 2, result, depth + 1)
    finally:
        if states is not None:
            c0 = clock()
            for u, s in zip(units, states):
                u.free_state(s)
            loop.t_state += clock() - c0


def _restore(loop, states):
    if states is None:
        return
    c0 = _time.perf_counter()
    for u, s in zip(loop.units, states):
        try:
            u.set_state(s)
        except _FmiStatus as exc:
            u.worst_status = max(u.worst_status, exc.status)
            raise CosimError(f"FMU {u.name!r}: {exc} while rolling back; last message: "
                             f"{u.last_message!r}", u.name) from exc
    loop.t_state += _time.perf_counter() - c0


def _converged(loop, a, b) -> bool:
    s = loop.conn_slots
    return bool(np.all(np.abs(a[s] - b[s]) <= loop.desc.tolerance * np.maximum(1.0, np.abs(b[s]))))


def write_csv(result: CosimResult, path) -> Path:
    """Write every recorded column (time first) to CSV; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    names = list(result.columns)
    data = np.column_stack([np.asarray(result.columns[n], float) for n in names]) if len(result.columns["time"]) \
        else np.zeros((0, len(names)))
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    return path


# ---------------------------------------------------------------- gait report

#: literature numbers the summary puts beside the model (not tuned to)
LITERATURE = {
    "peak_total_contact_bw": ("2-3 BW", "instrumented knee implants in walking (e.g. Fregly et al. 2012 "
                              "Grand Challenge data; Kutzner et al. 2010), medial compartment carrying most"),
    "swing_extension_bw": (0.6, "seed paper (Schmitz & Piovesan): 0.6 N/BW per compartment at 5 deg, "
                           "the same as swing-phase implant data [14]"),
    "swing_60deg_bw": ((0.2, 0.1, 0.22), "seed at 60 deg: medial 0.2, lateral 0.1 N/BW; implant swing data 0.22"),
}


def _col(result, *names):
    for n in names:
        if n in result.columns:
            return result.array(n)
    return None


def gait_summary(result: CosimResult, body_mass: float, gait="Gait", knee="Knee") -> dict:
    """Peak contact forces (BW) in stance, swing contact near extension and at peak flexion, run facts."""
    bw = body_mass * 9.80665
    t = result.array("time")
    med = _col(result, f"{knee}.contact.medial.force")
    lat = _col(result, f"{knee}.contact.lateral.force")
    flex = _col(result, f"{gait}.knee.flexion")
    stance = _col(result, f"{gait}.gait.in_stance")
    out = {"simulated_s": float(result.simulated_s), "wall_s": float(result.wall_s), "init_s": float(result.init_s),
           "real_time_factor": float(result.real_time_factor), "steps": int(result.steps),
           "discarded_steps": int(result.discarded_steps), "iterations": int(result.iterations),
           "completed": bool(result.completed), "message": result.message, "body_mass": body_mass}
    nan = float("nan")
    if med is None or lat is None or t.size == 0:
        out.update(peak_total_contact_bw=nan, peak_medial_contact_bw=nan, peak_lateral_contact_bw=nan)
        return out
    st = stance > 0.5 if stance is not None else np.ones_like(t, bool)
    sw = ~st
    tot = (med + lat) / bw

    def peak(x, m):
        return float(np.nanmax(x[m])) if np.any(m) else nan

    out.update(peak_total_contact_bw=peak(tot, st), peak_medial_contact_bw=peak(med / bw, st),
               peak_lateral_contact_bw=peak(lat / bw, st))
    if flex is not None and np.any(sw):
        i_peak = np.flatnonzero(sw)[np.nanargmax(flex[sw])]
        near = sw & (np.abs(flex - np.radians(5.0)) < np.radians(5.0))
        out.update(
            swing_peak_flexion_deg=float(np.degrees(flex[i_peak])),
            swing_peak_flexion_medial_bw=float(med[i_peak] / bw),
            swing_peak_flexion_lateral_bw=float(lat[i_peak] / bw),
            swing_extension_medial_bw=float(np.mean(med[near]) / bw) if np.any(near) else nan,
            swing_extension_lateral_bw=float(np.mean(lat[near]) / bw) if np.any(near) else nan,
            swing_extension_samples=int(np.sum(near)))
    return out


def write_gait_report(result: CosimResult, out_dir, body_mass: float, gait="Gait", knee="Knee",
                      extra: dict | None = None) -> dict:
    """Write results.csv, PNG plots, summary.md and summary.json into out_dir; return the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(result, out / "results.csv")
    summary = gait_summary(result, body_mass, gait, knee)
    summary.update(extra or {})
    _plots(result, out, body_mass, gait, knee)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=True))
    (out / "summary.md").write_text(_summary_md(summary))
    return summary


def _plots(result, out, body_mass, gait, knee):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bw = body_mass * 9.80665
    t = result.array("time")
    if t.size == 0:
        return
    phase = _col(result, f"{gait}.gait.phase")
    x, xlabel = (100 * phase, "gait cycle (%)") if phase is not None else (t, "time (s)")
    if phase is not None and np.any(np.diff(phase) < 0):   # several cycles: plot against time
        x, xlabel = t, "time (s)"

    def fig(name, series, ylabel, title):
        f, ax = plt.subplots(figsize=(7, 4))
        for label, y in series:
            ax.plot(x, y, label=label, lw=1.2)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        if len(series) > 1:
            ax.legend(fontsize=7, ncol=3 if len(series) > 6 else 1)
        ax.grid(alpha=0.3)
        f.tight_layout()
        f.savefig(out / name, dpi=120)
        plt.close(f)

    med, lat = _col(result, f"{knee}.contact.medial.force"), _col(result, f"{knee}.contact.lateral.force")
    if med is not None and lat is not None:
        fig("contact_bw.png", [("medial", med / bw), ("lateral", lat / bw), ("total", (med + lat) / bw)],
            "contact force (BW)", "Tibiofemoral contact force")
    ligs = [(k.split(".")[1], result.array(k)) for k in result.columns
            if k.startswith(f"{knee}.ligament.") and k.endswith(".force")]
    if ligs:
        fig("ligament_forces.png", ligs, "force (N)", "Ligament bundle forces")
    sec = []
    for n in ("adduction", "internal_rotation"):
        y = _col(result, f"{knee}.tibia.{n}")
        if y is not None:
            sec.append((f"{n} (deg)", np.degrees(y)))
    for n in ("anterior", "superior", "lateral"):
        y = _col(result, f"{knee}.tibia.{n}")
        if y is not None:
            sec.append((f"{n} (mm)", 1000 * y))
    if sec:
        fig("secondary_kinematics.png", sec, "deg / mm", "Secondary tibiofemoral kinematics")
    q = _col(result, f"{gait}.quadriceps.force")
    if q is not None:
        series = [("quadriceps force (N)", q)]
        fm = _col(result, f"{gait}.gait.unbalanced_flexor_moment")
        if fm is not None:
            series.append(("unbalanced flexor moment (N.m x 10)", 10 * fm))
        fig("quadriceps_force.png", series, "N", "Quadriceps force")


def _summary_md(s: dict) -> str:
    def f(v, fmt="{:.2f}"):
        return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)

    lines = ["# Gait co-simulation summary", ""]
    if not s.get("completed", True):
        lines += [f"**Run stopped early:** {s.get('message', '')}", ""]
    lines += ["| quantity | model | literature |", "|---|---|---|",
              f"| peak total tibiofemoral contact in stance | {f(s.get('peak_total_contact_bw'))} BW | "
              f"{LITERATURE['peak_total_contact_bw'][0]} ({LITERATURE['peak_total_contact_bw'][1]}) |",
              f"| peak medial contact in stance | {f(s.get('peak_medial_contact_bw'))} BW | medial carries most |",
              f"| peak lateral contact in stance | {f(s.get('peak_lateral_contact_bw'))} BW | |",
              f"| swing, flexion 0-10 deg: medial / lateral | {f(s.get('swing_extension_medial_bw'))} / "
              f"{f(s.get('swing_extension_lateral_bw'))} BW | 0.6 / 0.6 N/BW (seed, 5 deg) |",
              f"| swing, peak flexion {f(s.get('swing_peak_flexion_deg'), '{:.0f}')} deg: medial / lateral | "
              f"{f(s.get('swing_peak_flexion_medial_bw'))} / {f(s.get('swing_peak_flexion_lateral_bw'))} BW | "
              "0.2 / 0.1 (seed, 60 deg); 0.22 (implant) |",
              "", "Numbers are reported side by side, not tuned to the literature.", "",
              "| run | value |", "|---|---|",
              f"| simulated | {f(s.get('simulated_s'), '{:.4f}')} s |",
              f"| wall clock, stepping | {f(s.get('wall_s'), '{:.2f}')} s |",
              f"| wall clock, instantiate + initialize (first run compiles the kernels) | {f(s.get('init_s'), '{:.2f}')} s |",
              f"| real-time factor (simulated / wall) | {f(s.get('real_time_factor'), '{:.3f}')} |",
              f"| communication steps | {s.get('steps')} |",
              f"| discarded steps (retried with h/2) | {s.get('discarded_steps')} |",
              f"| FMU passes (iterations) | {s.get('iterations')} |"]
    for k in ("step_s", "ordering", "iterate"):
        if k in s:
            lines.append(f"| {k} | {s[k]} |")
    return "\n".join(lines) + "\n"
