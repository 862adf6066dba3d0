"""The system description of a co-simulation: reading it (SSP 1.0 or TOML) and validating it against the FMUs.

The project's system is SSP 1.0 (``cosim_examples/gait_system.ssd``, read by
:mod:`.ssp`); the TOML form below is read into the same SystemDescription.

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

:func:`load_system` / :func:`system_from_dict` check the structure;
:func:`validate_system` checks names, causalities, types and settings against
the FMU files and reports every problem at once, before anything is instantiated.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from .errors import SystemDescriptionError
from .ssp import read_ssp_dict, write_ssp

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ORDERINGS = ("gauss-seidel", "jacobi")


#: FMI types the master exchanges and records (each travels as a float)
EXCHANGED_TYPES = ("Real", "Integer", "Enumeration", "Boolean")


@dataclass(frozen=True)
class FmuSpec:
    """One [[fmu]] entry: instance name, FMU file, parameter start values."""
    name: str
    path: Path
    parameters: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    """One [[connection]]: output ``src_fmu.src_var`` feeds input ``dst_fmu.dst_var``."""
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


SSP_SUFFIXES = (".ssp", ".ssd")


def load_system(path, **overrides) -> SystemDescription:
    """Read a system description: SSP 1.0 (``.ssp`` archive or ``.ssd`` file) or TOML.

    Relative FMU paths are relative to the file (inside an ``.ssp``: to the unpacked
    archive).  A TOML holding only ``ssd = "file.ssd"`` (or ``.ssp``) is an alias
    of that file, e.g. ``cosim_examples/gait_system.toml``.
    overrides: SystemDescription fields (step, stop_time, ordering, iterate, ...).
    Raises SystemDescriptionError for malformed entries (names checked later).
    """
    path = Path(path)
    if path.suffix.lower() in SSP_SUFFIXES:
        if not path.is_file():
            raise SystemDescriptionError([f"{path}: cannot read: file not found"])
        return system_from_dict(read_ssp_dict(path), base_dir=path.parent, **overrides)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SystemDescriptionError([f"{path}: cannot read: {exc}"]) from exc
    if "ssd" in data:
        target = data["ssd"]
        if set(data) != {"ssd"} or not isinstance(target, str) or Path(target).suffix.lower() not in SSP_SUFFIXES:
            raise SystemDescriptionError([f"{path}: an alias holds only ssd = '<file>.ssd' or '<file>.ssp', got keys {sorted(data)}"])
        return load_system(path.parent / target, **overrides)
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


# ---------------------------------------------------------------- validation (against the FMUs' model descriptions)

@dataclass
class FmuInfo:
    """Model description facts of one FMU: name -> variable."""
    spec: FmuSpec
    md: object
    variables: dict


def _names_hint(names, wanted):
    close = difflib.get_close_matches(wanted, names, n=3)
    hint = f" (did you mean {', '.join(close)}?)" if close else ""
    return f"{hint}; valid: {sorted(names)}"


def validate_system(desc: SystemDescription) -> dict:
    """Check FMU files, names, causalities and settings; return {fmu name: FmuInfo}.

    Raises SystemDescriptionError with every problem, each naming the entry
    and listing valid names.
    """
    names = [f.name for f in desc.fmus]
    problems = _settings_problems(desc, names)
    infos = _read_fmus(desc, problems)
    problems += _connection_problems(desc, names, infos)
    for pattern in desc.record:
        fmu = pattern.split(".", 1)[0]
        if fmu not in names:
            problems.append(f"output.record {pattern!r}: unknown FMU {fmu!r}; valid: {names}")
    if problems:
        raise SystemDescriptionError(problems)
    return infos


def _settings_problems(desc: SystemDescription, names) -> list:
    """Problems of the [simulation] settings and of the FMU names (each used once)."""
    problems = []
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
    return problems


def _read_fmus(desc: SystemDescription, problems: list) -> dict:
    """{fmu name: FmuInfo} of every readable co-simulation FMU; appends the problems of each FMU and its parameters."""
    from fmpy import read_model_description

    infos = {}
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
        infos[spec.name] = FmuInfo(spec, md, {v.name: v for v in md.modelVariables})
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
    return infos


def _connection_problems(desc: SystemDescription, names, infos) -> list:
    """Problems of the connections: unknown FMUs or variables, wrong causality or type, an input connected twice."""
    problems = []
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
            elif ts not in EXCHANGED_TYPES:
                problems.append(f"connection {c.src} -> {c.dst}: {ts} variables cannot be exchanged "
                                f"(only {', '.join(sorted(EXCHANGED_TYPES))})")
            if c.dst in seen_dst:
                problems.append(f"input {c.dst} is connected twice (from {seen_dst[c.dst]} and {c.src})")
            seen_dst[c.dst] = c.src
    return problems


def write_build_ssp(ssd_path, fmu_dir, name: str = "gait") -> Path:
    """``fmu_dir/<name>.ssp``: the system of ``ssd_path`` packed with the FMUs of the same file names in ``fmu_dir``."""
    fmu_dir = Path(fmu_dir)
    system = load_system(ssd_path)
    return write_ssp(system, fmu_dir / f"{name}.ssp", {f.name: fmu_dir / Path(f.path).name for f in system.fmus}, name)
