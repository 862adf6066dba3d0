"""Build the project's co-simulation FMUs: FMI 2.0 with pythonfmu, KneeModel3 as FMI 3.0 with pythonfmu3.

    python build_fmu.py                      # dist/KneeModel.fmu, dist/RigidLimbGait.fmu, dist/KneeModel3.fmu
    python build_fmu.py --only KneeModel --out /tmp/fmus
    python -m knee_fmu.fmu.build ...         # the same (build_fmu.py at the repository root calls :func:`main`)

The build reads a project checkout (``--source``, default the one holding this package: ``knee_fmu/``, ``models/``,
``pyproject.toml``); the package's own tools (``knee-fmu bench --build-fmu``, :mod:`.bench_fmu`) call :func:`build`.

KneeModel3.fmu (FMI 3.0) is the FMI 2.0 adapter behind pythonfmu3's interface
(``knee_fmu/fmu/knee_slave3.py``); the build differs only where FMI 3.0 or
pythonfmu3 does: the entry script declares the class (pythonfmu3 finds it by
a pattern in that file), pythonfmu's Python files travel too (the wrapped
adapter imports them), ``postprocess_model_description3`` writes the units and
min/max, and the warm-up runs it through fmpy's FMU3Slave. Without pythonfmu3
it is skipped with a printed reason; with it, a failure fails the build.

Each FMU carries, in its ``resources/`` folder:

- a copy of the ``knee_fmu`` package under a name unique to the FMU and to the
  content of the build (``knee_fmu_kneemodel_<hash>``, ``knee_fmu_rigidlimbgait_<hash>``,
  ``<hash>`` = 10 hex digits of a SHA-256 of the package and model files):
  pythonfmu FMUs loaded in one process share ``sys.modules``, so two FMUs (or
  two builds of one FMU) with a package of the same name would silently use one
  copy. All imports inside ``knee_fmu`` are relative, so the renamed copy works
  unchanged; the slaves are modules of it (``knee_fmu/fmu/knee_slave.py``,
  ``knee_fmu/fmu/rigid_limb_slave.py``);
- a one-line entry script (``knee_slave.py``) that pythonfmu loads by name and
  that imports the slave class from the bundled copy; and pythonfmu itself;
- ``models/`` (the default model data), ``requirements.txt`` (what the target
  Python needs; ``pythonfmu deploy -f X.fmu`` installs it) and ``fmu_bundle.json``
  (package name, default model, parameter start values).

``requirements.txt`` is generated from what the bundled code imports: the build
imports the staged slave, takes the modules of the bundled package that this
loaded and every module of the package they can import (the import graph over
the bundled files: imports inside functions and ``try`` blocks and lazy
``import_module`` names included, :func:`import_closure`), collects every
non-standard-library top-level import in their source (e.g. ``stl`` for STL
surfaces, ``tomli`` on Python < 3.11), and writes the matching entries of
``pyproject.toml``'s ``[project] dependencies`` (a third-party import that
pyproject does not list fails the build). So the gait FMU lists only what its
import chain uses.

After validation the build warms the compiled-kernel cache (``knee_fmu/core/jit.py``):
a fresh process extracts the FMU, instantiates and initializes it and runs a
few steps, so the numba kernels of this build are in the user's cache and the
first process after the build starts in about a second; the cached kernels
are then shipped in ``resources/kernel_cache/`` (used on a target whose numba,
Python and CPU match; ``--no-warm`` skips both).

pythonfmu writes neither units nor initial unknowns, so the build then rewrites
``modelDescription.xml`` inside the zip: unit and type definitions, ``unit`` /
``declaredType`` / ``min`` / ``max`` on the variables (from the slave class's
``variable_metadata()`` or, failing that, a ``[unit]`` prefix of the variable's
description), ``ModelStructure`` with every output and the initial
unknowns, a default experiment and log categories. Finally it runs
``fmpy.validation.validate_fmu`` (what ``fmpy validate`` runs) and fails if any
problem is reported.
"""

from __future__ import annotations

import argparse
import ast
import fnmatch
import functools
import hashlib
import importlib
import importlib.metadata
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path
from xml.etree import ElementTree as ET

HERE = Path(__file__).resolve().parents[2]   # the project checkout holding knee_fmu/ (and models/, pyproject.toml)
PACKAGE = "knee_fmu"


@dataclass(frozen=True)
class FmuSpec:
    name: str     # model identifier = FMU file stem = slave class name
    slave: str    # slave script, relative to the package folder
    optional: bool  # skipped (with a note) when the slave script does not exist
    digest: str = ""  # content hash of the build (build_digest); set by build_one
    fmi: int = 2  # FMI version: 2 (pythonfmu) or 3 (pythonfmu3)

    @property
    def package(self) -> str:
        """Unique name of the bundled package copy: FMU name and content hash of the build."""
        return f"{PACKAGE}_{self.name.lower()}" + (f"_{self.digest}" if self.digest else "")


FMUS = (
    FmuSpec("KneeModel", "fmu/knee_slave.py", optional=False),
    FmuSpec("RigidLimbGait", "fmu/rigid_limb_slave.py", optional=True),
    # FMI 3.0 face of the same adapter (knee_slave3.KneeModel3 wraps knee_slave.KneeModel); skipped with a note when
    # pythonfmu3 is not installed
    FmuSpec("KneeModel3", "fmu/knee_slave3.py", optional=False, fmi=3),
)
#: the builder module of each FMI version
BUILDERS = {2: "pythonfmu", 3: "pythonfmu3"}

# unit -> (SI base-unit exponents, type name); every unit a variable may use
UNITS = {
    "m": ({"m": 1}, "Length"),
    "m2": ({"m": 2}, "Area"),
    "rad": ({"rad": 1}, "Angle"),
    "kg": ({"kg": 1}, "Mass"),
    "s": ({"s": 1}, "Time"),
    "N": ({"kg": 1, "m": 1, "s": -2}, "Force"),
    "N.m": ({"kg": 1, "m": 2, "s": -2}, "Torque"),
    "N/m3": ({"kg": 1, "m": -2, "s": -2}, "FoundationModulus"),
    "Pa": ({"kg": 1, "m": -1, "s": -2}, "Pressure"),
}
DISPLAY_UNITS = {"rad": [("deg", 57.29577951308232)]}
BASE_UNIT_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

LOG_CATEGORIES = {
    "logStatusWarning": "Log messages with fmi2Warning status.",
    "logStatusDiscard": "Log messages with fmi2Discard status (rejected steps).",
    "logStatusError": "Log messages with fmi2Error status.",
    "logStatusFatal": "Log messages with fmi2Fatal status.",
    "logAll": "Log all messages.",
}
DEFAULT_EXPERIMENT = {"startTime": "0.0", "stopTime": "1.0", "stepSize": "0.001"}

# top-level imports that are not requirements: pythonfmu travels inside the FMU (pythonfmu's builder copies it);
# pythonfmu3 inside the FMI 3.0 FMU (pythonfmu3's builder copies it), with pythonfmu's Python files (_stage) for the
# FMI 2.0 adapter that KneeModel3 wraps
BUNDLED_IMPORTS = {"pythonfmu", "pythonfmu3"}
# requirements of a dependency's feature that its own metadata does not declare: numba compiles np.linalg
# (np.linalg.solve in the Newton kernel) to LAPACK calls through scipy, an optional numba dependency
# ("ImportError: scipy 0.16+ is required for linear algebra" at the first solve without it)
IMPLIED = {"numba": ("scipy",)}
IGNORE_NAMES = ("__pycache__", "*.pyc", "*.pyo", ".pytest_cache", "*.egg-info")
IGNORE = shutil.ignore_patterns(*IGNORE_NAMES)


class BuildError(RuntimeError):
    pass


# --------------------------------------------------------------------------- staging
def _set_unit(element, info: dict, used: set) -> None:
    """Give a real variable's element (FMI 2.0 <Real>, FMI 3.0 <Float64>) its unit, declared type and display unit
    from ``info``, and note the unit in ``used`` (for the unit definitions)."""
    unit = info.get("unit") or ""
    if unit:
        used.add(unit)
        element.set("declaredType", UNITS[unit][1] if unit in UNITS else unit)
        element.set("unit", unit)
        if info.get("displayUnit"):
            element.set("displayUnit", info["displayUnit"])


def _entry_script(spec: FmuSpec) -> str:
    """resources/<slave>.py: the module pythonfmu loads by name; the class lives in the bundled package.

    pythonfmu 0.7.0's loader (findClass in the FMU binary) re-executes this file
    on every fmi2Instantiate and then releases one reference to its globals dict
    that it never owned. A module without functions has few references to its
    globals, so the second instantiation frees the dict and the host crashes.
    Each execution of the file therefore keeps one extra reference to its globals.
    """
    module = spec.slave[:-3].replace("/", ".")
    if spec.fmi == 3:
        # pythonfmu3 finds the slave class with the pattern "^class Name(... Fmi3Slave ...):" in this very file
        # (at build and at instantiation), so the class is declared here, as a subclass of the bundled one
        return (f'"""Entry point of {spec.name}.fmu (resources/slavemodule.txt): the slave class is in the '
                f'bundled package {spec.package}."""\n'
                "from pythonfmu3 import Fmi3Slave\n\n"
                f"from {spec.package}.{module} import {spec.name} as _Slave\n\n\n"
                f"class {spec.name}(_Slave, Fmi3Slave):  # the pattern pythonfmu3's loader looks for\n"
                f'    """{spec.name} of {spec.package}."""\n')
    return (f'"""Entry point of {spec.name}.fmu (resources/slavemodule.txt): the slave class is in the '
            f'bundled package {spec.package}."""\n'
            "# pythonfmu 0.7.0 drops one reference to this module's globals per fmi2Instantiate after\n"
            "# re-executing this file: keep one per execution (see build_fmu._entry_script)\n"
            'globals().setdefault("_pythonfmu_globals_refs", []).append(globals())\n'
            f"from {spec.package}.{module} import {spec.name}  # noqa: E402,F401\n")


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _load_toml(path: Path) -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    return tomllib.loads(path.read_text(encoding="utf-8"))


def project_dependencies(source: Path) -> dict[str, str]:
    """pyproject.toml [project] dependencies: canonical distribution name -> requirement string."""
    pyproject = source / "pyproject.toml"
    if not pyproject.is_file():
        raise BuildError(f"{pyproject} not found: requirements.txt is generated from its [project] dependencies")
    deps = {}
    for dep in _load_toml(pyproject).get("project", {}).get("dependencies", []):
        deps[_canonical(re.split(r"[<>=!~;\[ @]", dep, maxsplit=1)[0].strip())] = dep
    return deps


_RELATIVE_NAME = re.compile(r"\.+[A-Za-z_][\w.]*")     # a string literal that looks like a relative module name


def _is_import_module_call(node) -> bool:
    return isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None)) == "import_module" \
        and bool(node.args)


@functools.lru_cache(maxsize=1024)
def _import_nodes_of(text: str, filename: str) -> tuple:
    """The nodes of a source text's syntax tree that name imports (ast.walk order): import statements, import_module
    calls and relative-looking string literals; parsed once per text (a build and the import checks read the same files
    several times), and only these kept (a whole tree of the package is ~80 MB)."""
    return tuple(node for node in ast.walk(ast.parse(text, filename=filename))
                 if isinstance(node, (ast.Import, ast.ImportFrom)) or _is_import_module_call(node)
                 or (isinstance(node, ast.Constant) and isinstance(node.value, str) and _RELATIVE_NAME.fullmatch(node.value)))


def import_nodes(path: Path) -> tuple:
    """The import-naming nodes (:func:`_import_nodes_of`) of a source file as it is now."""
    return _import_nodes_of(path.read_text(encoding="utf-8"), str(path))


@functools.lru_cache(maxsize=1)
def _installed_distributions() -> dict:
    # scans every installed distribution's metadata (0.4 s); what is installed does not change during one process
    return importlib.metadata.packages_distributions()


def module_imports(path: Path) -> set[str]:
    """Top-level names of every absolute import in a source file (module level, functions, try blocks)."""
    names = set()
    for node in import_nodes(path):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def package_modules(package_dir: Path, package: str) -> dict[str, Path]:
    """Dotted module name -> source file, for every .py file under ``package_dir`` (``pkg/__init__.py`` -> ``pkg``)."""
    out = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = [package, *path.relative_to(package_dir).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _relative(name: str, base_package: str) -> str:
    """Absolute name of a relative module name (``"..x"``) seen from ``base_package``."""
    dots = len(name) - len(name.lstrip("."))
    parts = base_package.split(".")
    base = parts[: len(parts) - (dots - 1)] if dots > 1 else parts
    rest = name[dots:]
    return ".".join(base + ([rest] if rest else []))


def package_imports(module: str, path: Path, modules: dict[str, Path]) -> tuple[set[str], set[str]]:
    """(imported, lazy): the modules of the package (keys of ``modules``) that ``module`` can import.

    imported: every ``import`` / ``from ... import`` statement (module level, functions, ``try`` blocks) and every
    ``import_module("<literal>", ...)`` call (relative literals resolved against the module's package). lazy: in a
    module calling ``import_module`` on a computed name, every relative-looking string literal that names a package
    module (its own package first, then the root package): the lazy names of an ``__init__``, reached only by who holds
    the package (``knee = import_module("..")``), and ``_package_root() + ".gait"``."""
    root = next(iter(modules)).split(".")[0] if modules else ""
    own = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found, lazy, dynamic, literals = set(), set(), False, []

    def add(name, into):
        while name and name not in modules:          # import a.b.c reaches the deepest package module it names
            name = name.rpartition(".")[0]
        if name and name != module and (name == root or name.startswith(root + ".")):
            into.add(name)

    for node in import_nodes(path):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name, found)
        elif isinstance(node, ast.ImportFrom):
            base = _relative("." * node.level + (node.module or ""), own) if node.level else (node.module or "")
            for alias in node.names:
                add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base, found)
        elif _is_import_module_call(node):
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                add(_relative(arg.value, own) if arg.value.startswith(".") else arg.value, found)
            else:
                dynamic = True
        elif isinstance(node, ast.Constant):      # (import_nodes keeps only relative-looking string literals)
            literals.append(node.value)
    if dynamic:
        for lit in literals:
            name = _relative(lit, own)
            add(name if name in modules else root + "." + lit.lstrip("."), lazy)
    return found, lazy - found


def import_closure(package_dir: Path, package: str, start: set[str] | list[str], loaded: set[str] | list[str] = ()) -> list[Path]:
    """Source files of every module of the package that importing the ``start`` modules can import, at once or on
    first use (package_imports, followed transitively), and of the ``loaded`` ones (already imported, e.g. by importing
    the slave) with what they can import. A module imported by name gets its lazy names followed too; a package that
    runs only as the parent of an imported submodule (importing ``a.b.c`` runs ``a`` and ``a.b``) and a ``loaded``
    module get their imports followed, not their lazy names (nobody holds them to look one up)."""
    modules = package_modules(package_dir, package)
    named, parents_only = set(), set()
    todo = [(m, True) for m in start if m in modules] + [(m, False) for m in loaded if m in modules]
    while todo:
        name, by_name = todo.pop()
        if name in named or (not by_name and name in parents_only):
            continue
        (named if by_name else parents_only).add(name)
        imported, lazy = package_imports(name, modules[name], modules)
        parents = [".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)]
        todo += [(m, False) for m in parents] + [(m, True) for m in imported | (lazy if by_name else set())]
    return sorted(modules[m] for m in named | parents_only)


#: import name -> distribution, for imports whose distribution is not installed where the build runs
KNOWN_DISTRIBUTIONS = {"stl": ("numpy-stl",)}


def requirements_for(files: list[Path], source: Path, exclude: set[str]) -> tuple[list[str], dict[str, list[str]]]:
    """The pyproject dependencies the given source files import; returns (requirements, import -> files).

    Raises BuildError for a third-party import that pyproject.toml does not list.
    """
    deps = project_dependencies(source)
    dists = _installed_distributions()
    # tomllib is the standard library's from 3.11 on (3.10 takes the tomli fallback, a marked dependency)
    stdlib = set(getattr(sys, "stdlib_module_names", ())) | {"__future__", "tomllib"}
    users: dict[str, list[str]] = {}
    for path in files:
        for name in module_imports(path):
            if name not in stdlib and name not in exclude:
                users.setdefault(name, []).append(path.name)
    required, missing = {}, []
    for name in sorted(users):
        candidates = [_canonical(d) for d in dists.get(name, [])] + [_canonical(name)] + \
            [_canonical(d) for d in KNOWN_DISTRIBUTIONS.get(name, ())]
        dist = next((c for c in candidates if c in deps), None)
        if dist is None:
            missing.append(f"{name} (imported by {', '.join(sorted(set(users[name])))})")
        else:
            required[dist] = deps[dist]
            for extra in IMPLIED.get(dist, ()):
                if _canonical(extra) not in deps:
                    missing.append(f"{extra} (needed by {dist} at run time; build_fmu.IMPLIED)")
                else:
                    required[_canonical(extra)] = deps[_canonical(extra)]
    if missing:
        raise BuildError("the bundled code imports modules that pyproject.toml [project] dependencies do not list: "
                         + "; ".join(missing))
    return [required[d] for d in sorted(required)], users


def check_runtime_imports(fmu: Path, loaded: list[str], source: Path):
    """BuildError if running ``fmu`` loaded a distribution of pyproject's dependencies that its requirements.txt lacks.

    ``loaded``: top-level modules the FMU's instance added to a fresh host process (warm_cache's run). This is
    the check behind IMPLIED: imports no bundled source file names (a dependency's own optional imports).
    """
    deps = project_dependencies(source)
    with zipfile.ZipFile(fmu) as z:
        listed = {_canonical(re.split(r"[<>=!~;\[ @]", line, maxsplit=1)[0].strip())
                  for line in z.read("resources/requirements.txt").decode().splitlines()
                  if line.strip() and not line.startswith("#")}
    dists = _installed_distributions()
    unlisted = set()
    for name in loaded:
        for dist in [_canonical(d) for d in dists.get(name, [])] or [_canonical(name)]:
            if dist in deps and dist not in listed:
                unlisted.add(f"{dist} (module {name})")
    if unlisted:
        raise BuildError(f"{fmu}: running it loaded {', '.join(sorted(unlisted))}, which its requirements.txt does not "
                         "list; add the module to the bundled code's imports or to build_fmu.IMPLIED")


def _requirements_text(spec: FmuSpec, requirements: list[str]) -> str:
    """requirements.txt: the generated requirement lines with a header naming the tested versions."""
    tested = []
    for req in requirements:
        name = re.split(r"[<>=!~;\[ @]", req, maxsplit=1)[0].strip()
        try:
            tested.append(f"{name} {importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            pass
    lines = [f"# Python packages {spec.name}.fmu needs on the target: `{BUILDERS[spec.fmi]} deploy -f {spec.name}.fmu` installs them",
             "# (generated by build_fmu.py from the bundled code's imports and pyproject.toml's dependencies)",
             f"# built with Python {sys.version.split()[0]}" + (", " + ", ".join(tested) if tested else "")]
    return "\n".join(lines + requirements) + "\n"


def build_digest(spec: FmuSpec, source: Path) -> str:
    """10 hex digits of a SHA-256 over the FMU name, the slave and every file bundled from ``source``."""
    digest = hashlib.sha256(f"{spec.name}\0{spec.slave}\0".encode())
    for folder in (source / PACKAGE, source / "models"):
        if not folder.is_dir():
            continue
        for path in sorted(folder.rglob("*")):
            rel = path.relative_to(source)
            if path.is_file() and not any(fnmatch.fnmatch(part, pat) for part in rel.parts for pat in IGNORE_NAMES):
                digest.update(rel.as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:10]


def _bundle_info(spec: FmuSpec, source: Path, models_rel: str | None) -> dict:
    """fmu_bundle.json: package name, default model and parameter start values."""
    info = {"fmu": spec.name, "package": spec.package, "default_model": models_rel}
    if spec.name in ("KneeModel", "KneeModel3"):
        sys.path.insert(0, str(source))
        try:   # the knee_fmu running this build (imported already, as it was when build_fmu.py held this code)
            import knee_fmu
            from knee_fmu.fmu.knee_slave import defaults_from_model
            info["defaults"] = defaults_from_model(knee_fmu.load_model(None))
            info["version"] = str(getattr(knee_fmu, "__version__", "0"))
        finally:
            sys.path.remove(str(source))
    return info


def _stage(spec: FmuSpec, source: Path, staging: Path) -> tuple[Path, list[Path], dict]:
    """Copy everything the FMU's resources need into ``staging``; returns (entry script, files, bundle info)."""
    staging.mkdir(parents=True)
    script = staging / Path(spec.slave).name
    script.write_text(_entry_script(spec), encoding="utf-8")

    pkg_copy = staging / spec.package
    shutil.copytree(source / PACKAGE, pkg_copy, ignore=IGNORE)
    files = [pkg_copy]

    models_rel = None
    models = source / "models"
    if models.is_dir():
        shutil.copytree(models, staging / "models", ignore=IGNORE)
        files.append(staging / "models")
        default = models / "default_knee.toml"
        if default.is_file():
            models_rel = f"models/{default.name}"

    if spec.fmi == 3:  # the FMI 2.0 adapter that KneeModel3 wraps imports pythonfmu: its Python files travel too
        import pythonfmu
        dep = staging / "pythonfmu"
        dep.mkdir()
        for path in Path(pythonfmu.__file__).parent.glob("*.py"):
            shutil.copy2(path, dep)
        files.append(dep)

    files.append(staging / "requirements.txt")  # written by build_one once the slave is imported
    info = _bundle_info(spec, source, models_rel)
    (staging / "fmu_bundle.json").write_text(json.dumps(info, indent=1), encoding="utf-8")
    files.append(staging / "fmu_bundle.json")
    return script, files, info


# --------------------------------------------------------------------------- modelDescription
def _fmt(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, int):
        return str(value)
    return repr(float(value))  # shortest exact round trip


def _unit_definitions(used: set[str]) -> ET.Element:
    defs = ET.Element("UnitDefinitions")
    for unit, (exponents, _) in UNITS.items():
        el = ET.SubElement(defs, "Unit", name=unit)
        ET.SubElement(el, "BaseUnit", {k: str(exponents[k]) for k in BASE_UNIT_ORDER if k in exponents})
        for display, factor in DISPLAY_UNITS.get(unit, []):
            ET.SubElement(el, "DisplayUnit", name=display, factor=_fmt(factor))
    unknown = used - set(UNITS)
    if unknown:
        raise BuildError(f"units {sorted(unknown)} have no definition in build_fmu.UNITS")
    return defs


def _type_definitions(used: set[str]) -> ET.Element:
    types = ET.Element("TypeDefinitions")
    for unit, (_, type_name) in UNITS.items():
        if unit in used:
            st = ET.SubElement(types, "SimpleType", name=type_name)
            ET.SubElement(st, "Real", quantity=type_name, unit=unit)
    return types


def _reorder_real_attributes(el: ET.Element):
    """Attribute order of the FMI 2.0 schema (cosmetic; XML does not require it)."""
    order = ("declaredType", "quantity", "unit", "displayUnit", "relativeQuantity",
             "min", "max", "nominal", "unbounded", "start", "derivative", "reinit")
    items = dict(el.attrib)
    el.attrib.clear()
    for key in order:
        if key in items:
            el.set(key, items.pop(key))
    for key, value in items.items():
        el.set(key, value)


def _merged_metadata(metadata: dict, extra: dict | None) -> dict:
    """Variable name -> metadata, with ``extra`` merged over ``metadata`` (neither is changed)."""
    meta = {k: dict(v) for k, v in metadata.items()}
    for name, more in (extra or {}).items():
        meta.setdefault(name, {}).update(more)
    return meta


def _model_variables(root: ET.Element) -> ET.Element:
    variables = root.find("ModelVariables")
    if variables is None:
        raise BuildError("modelDescription.xml has no ModelVariables")
    return variables


def postprocess_model_description(xml_bytes: bytes, metadata: dict, extra: dict | None = None) -> bytes:
    """Complete pythonfmu's modelDescription.xml; returns the new document.

    metadata: variable name -> {"unit": str, "min": x, "max": x, "displayUnit": str};
    extra: variable name -> more of the same (merged over metadata).
    """
    root = ET.fromstring(xml_bytes)
    meta = _merged_metadata(metadata, extra)

    variables = _model_variables(root)
    used = set()
    for sv in variables.findall("ScalarVariable"):
        info = meta.get(sv.get("name"))
        if info is None:  # no metadata: a "[unit] ..." description prefix, if any
            found = re.match(r"\s*\[([^\]]*)\]", sv.get("description") or "")
            unit = found.group(1).strip() if found else ""
            info = {"unit": "" if unit in ("1", "-", "") else unit}
        typed = sv[0]
        if typed.tag == "Real":
            _set_unit(typed, info, used)
        if typed.tag in ("Real", "Integer"):
            for key in ("min", "max"):
                if info.get(key) is not None:
                    value = info[key]
                    typed.set(key, _fmt(int(value) if typed.tag == "Integer" else float(value)))
        if typed.tag == "Real":
            _reorder_real_attributes(typed)

    # rebuild the header elements in schema order after the CoSimulation element
    for tag in ("UnitDefinitions", "TypeDefinitions", "LogCategories", "DefaultExperiment"):
        for old in root.findall(tag):
            if tag in ("LogCategories", "DefaultExperiment"):
                continue
            root.remove(old)
    categories = root.find("LogCategories")
    if categories is None:
        categories = ET.Element("LogCategories")
        for name, description in LOG_CATEGORIES.items():
            ET.SubElement(categories, "Category", name=name, description=description)
    else:
        root.remove(categories)
    experiment = root.find("DefaultExperiment")
    if experiment is None:
        experiment = ET.Element("DefaultExperiment", DEFAULT_EXPERIMENT)
    else:
        root.remove(experiment)
    header = [el for el in (_unit_definitions(used), _type_definitions(used)) if len(el)]
    header += [categories, experiment]
    position = list(root).index(root.find("CoSimulation")) + 1
    for offset, el in enumerate(header):
        root.insert(position + offset, el)

    # ModelStructure: every output, and the initial unknowns (outputs with initial approx/calculated)
    structure = root.find("ModelStructure")
    if structure is not None:
        root.remove(structure)
    structure = ET.SubElement(root, "ModelStructure")
    svs = variables.findall("ScalarVariable")
    outputs = [i for i, sv in enumerate(svs, 1) if sv.get("causality") == "output"]
    initial = [i for i, sv in enumerate(svs, 1)
               if (sv.get("causality") == "output" and sv.get("initial", "calculated") in ("approx", "calculated"))
               or sv.get("causality") == "calculatedParameter"]
    if outputs:
        node = ET.SubElement(structure, "Outputs")
        for i in outputs:
            ET.SubElement(node, "Unknown", index=str(i))
    if initial:
        node = ET.SubElement(structure, "InitialUnknowns")
        for i in initial:
            ET.SubElement(node, "Unknown", index=str(i))

    ET.indent(root, space="  ")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


_FMI3_ATTRIBUTE_ORDER = ("name", "valueReference", "description", "causality", "variability", "initial",
                         "declaredType", "quantity", "unit", "displayUnit", "min", "max", "nominal", "start")


def postprocess_model_description3(xml_bytes: bytes, metadata: dict, extra: dict | None = None,
                                   starts: dict | None = None) -> bytes:
    """Complete pythonfmu3's FMI 3.0 modelDescription.xml; returns the new document.

    Adds UnitDefinitions and TypeDefinitions (``Float64Type``), ``declaredType`` / ``unit`` / ``displayUnit`` /
    ``min`` / ``max`` on the Float64 and Int32 variables (same metadata as the FMI 2.0 FMU), and rewrites the
    Float64 start values exactly (``starts``: name -> value; pythonfmu3 writes 16 significant digits, which
    does not round-trip every double). pythonfmu3 already writes LogCategories, DefaultExperiment and the
    ModelStructure (Output / InitialUnknown by value reference).
    """
    root = ET.fromstring(xml_bytes)
    meta = _merged_metadata(metadata, extra)
    variables = _model_variables(root)
    used = set()
    for var in variables:
        info = meta.get(var.get("name"), {})
        if var.tag == "Float64":
            _set_unit(var, info, used)
            if starts and var.get("name") in starts and var.get("start") is not None:
                var.set("start", _fmt(starts[var.get("name")]))
        if var.tag in ("Float64", "Int32"):
            for key in ("min", "max"):
                if info.get(key) is not None:
                    var.set(key, _fmt(int(info[key]) if var.tag == "Int32" else float(info[key])))
        items = dict(var.attrib)
        var.attrib.clear()
        for key in _FMI3_ATTRIBUTE_ORDER:
            if key in items:
                var.set(key, items.pop(key))
        for key, value in items.items():
            var.set(key, value)

    for tag in ("UnitDefinitions", "TypeDefinitions"):
        for old in root.findall(tag):
            root.remove(old)
    types = ET.Element("TypeDefinitions")
    for unit, (_, type_name) in UNITS.items():
        if unit in used:
            ET.SubElement(types, "Float64Type", name=type_name, quantity=type_name, unit=unit)
    header = [el for el in (_unit_definitions(used), types) if len(el)]
    position = list(root).index(root.find("CoSimulation")) + 1
    for offset, el in enumerate(header):
        root.insert(position + offset, el)
    ET.indent(root, space="  ")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


def _rewrite_zip_member(fmu: Path, member: str, data: bytes):
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            payload = data if item.filename == member else zin.read(item.filename)
            zout.writestr(item.filename, payload, compress_type=zipfile.ZIP_DEFLATED)
    tmp.replace(fmu)


def _import_slave(spec: FmuSpec, staging: Path):
    """Import the staged copy of the slave module; returns (module, slave class)."""
    # an FMU of the same build may already run in this process, its copy imported from another folder
    _forget_modules(spec.package)
    importlib.invalidate_caches()
    sys.path.insert(0, str(staging))
    module = importlib.import_module(f"{spec.package}.{spec.slave[:-3].replace('/', '.')}")
    return module, getattr(module, spec.name)


def _forget_modules(*prefixes: str):
    for name in [m for m in sys.modules if any(m == p or m.startswith(p + ".") for p in prefixes)]:
        del sys.modules[name]


# --------------------------------------------------------------------------- build
def validate(fmu: Path) -> list[str]:
    """Problems reported by fmpy's validation (the ``fmpy validate`` command)."""
    from fmpy.validation import validate_fmu
    return list(validate_fmu(str(fmu)))


def format_problems(problems: list[str]) -> str:
    """The text ``fmpy validate`` prints."""
    if not problems:
        return "No problems found."
    return f"{len(problems)} problems were found:\n\n" + "\n\n".join(problems)


def build_one(spec: FmuSpec, out: Path, source: Path = HERE, build_wrapper: bool = False, quiet: bool = True) -> Path:
    """Stage, build and post-process one FMU; its Linux x86_64 binary is the patched wrapper (shipped, or compiled
    from source with ``build_wrapper`` or when the shipped one does not fit; knee_fmu/fmu/wrapper.py)."""
    FmuBuilder = importlib.import_module(BUILDERS[spec.fmi]).FmuBuilder

    out.mkdir(parents=True, exist_ok=True)
    spec = replace(spec, digest=build_digest(spec, source))
    dest = out / f"{spec.name}.fmu"
    with tempfile.TemporaryDirectory(prefix=f"build_{spec.name}_") as tmp:
        staging = Path(tmp) / "resources"
        script, files, info = _stage(spec, source, staging)
        saved_path = list(sys.path)
        try:
            module, cls = _import_slave(spec, staging)
            # every module the slave can import (function-level and lazy imports included), not only those it loaded
            slave_module = f"{spec.package}.{spec.slave[:-3].replace('/', '.')}"
            loaded = {m for m in sys.modules if m == spec.package or m.startswith(spec.package + ".")}
            scanned = import_closure(staging / spec.package, spec.package, {slave_module}, loaded)
            requirements, _ = requirements_for(scanned, source, BUNDLED_IMPORTS | {spec.package})
            (staging / "requirements.txt").write_text(_requirements_text(spec, requirements), encoding="utf-8")
            options = dict(getattr(module, "BUILD_OPTIONS", {}))
            metadata = cls.variable_metadata() if hasattr(cls, "variable_metadata") else {}
            starts = {}
            if spec.fmi == 3:  # exact start values of the Float64 variables (see postprocess_model_description3)
                instance = cls(instance_name="starts", resources=str(staging))
                starts = {v.name: instance.get_float64([vr])[0] for vr, v in instance.vars.items()
                          if type(v).__name__ == "Float64"}
            # pythonfmu takes the FMU's file name, pythonfmu3 its folder (and names the file after the class)
            FmuBuilder.build_FMU(script, dest=dest.parent if spec.fmi == 3 else dest, project_files=files, **options)
        finally:
            sys.path[:] = saved_path
            _forget_modules(script.stem, spec.package)  # imported from the staging folder

    extra = {}
    flexion_range = info.get("defaults", {}).get("flexion_range")
    if flexion_range is not None:
        extra["knee.flexion"] = {"min": flexion_range[0], "max": flexion_range[1], "displayUnit": "deg"}
    with zipfile.ZipFile(dest) as z:
        xml = z.read("modelDescription.xml")
    if spec.fmi == 3:
        xml = postprocess_model_description3(xml, metadata, extra, starts)
    else:
        xml = postprocess_model_description(xml, metadata, extra)
    _rewrite_zip_member(dest, "modelDescription.xml", xml)
    from .wrapper import FMI2, FMI3, install_wrapper, supported, wrapper_library  # docs/fmu_exit.md
    flavour = FMI3 if spec.fmi == 3 else FMI2
    if supported():
        choice = wrapper_library(flavour, build=build_wrapper, quiet=quiet)
        install_wrapper(dest, spec.name, source=flavour, library=choice)
        if not quiet:
            print(f"{dest.name}: binaries/{flavour.platform}: {choice.reason}")
    elif not quiet:
        print(f"{dest.name}: {flavour.package}'s stock wrapper only (the patched one is built for Linux x86_64; docs/fmu.md)")
    return dest


# run in a fresh process by warm_cache: the first instance of an FMU, a flexion sweep, a state round trip
_WARM_SCRIPT = r"""
import json, math, os, shutil, sys, tempfile, time
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
path = sys.argv[1]
md = read_model_description(path)
fmi3 = md.fmiVersion.startswith("3")
tmp = tempfile.mkdtemp(prefix="warm_" + md.coSimulation.modelIdentifier + "_")
unzip = extract(path, unzipdir=tmp)
vr = {v.name: v.valueReference for v in md.modelVariables}
before = set(sys.modules)
s = (FMU3Slave if fmi3 else FMU2Slave)(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                                       instanceName="warm")
t0 = time.perf_counter()
s.instantiate(loggingOn=False)
if fmi3:
    s.enterInitializationMode(startTime=0.0)
else:
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
s.exitInitializationMode()
t1 = time.perf_counter()
h = float(md.defaultExperiment.stepSize) if md.defaultExperiment and md.defaultExperiment.stepSize else 1e-3
outs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type in ("Real", "Float64")]
set_real, get_real = (s.setFloat64, s.getFloat64) if fmi3 else (s.setReal, s.getReal)
discards = 0
for k in range(60):
    if "knee.flexion" in vr:
        set_real([vr["knee.flexion"]], [math.radians(1.5 * (k + 1))])
    if "quadriceps.force" in vr:
        set_real([vr["quadriceps.force"]], [200.0 * (k % 2)])
    try:
        s.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
    except FMICallException:
        discards += 1
    get_real(outs)
if fmi3:
    state = s.getFMUState()
    s.setFMUState(state)
    s.freeFMUState(state)
else:
    state = s.getFMUstate()
    s.setFMUstate(state)
    s.freeFMUstate(state)
t2 = time.perf_counter()
s.terminate()
s.freeInstance()
loaded = sorted({m.split(".")[0] for m in set(sys.modules) - before})
package = json.load(open(os.path.join(unzip, "resources", "fmu_bundle.json")))["package"]
jit = sys.modules.get(package + ".core.jit")  # the bundled copy's kernel cache policy (knee_fmu/core/jit.py)
cache = str(jit.package_cache_dir(os.path.join(unzip, "resources", package), package)) if jit else None
print(json.dumps({"initialize_s": t1 - t0, "steps_s": t2 - t1, "discards": discards, "loaded": loaded, "cache_dir": cache}))
sys.stdout.flush()
shutil.rmtree(tmp, ignore_errors=True)
os._exit(0)  # the warm-up only needs the cache files; skip interpreter finalization
"""


def warm_cache(fmu: Path, timeout: float = 600.0) -> dict:
    """Run ``fmu`` once in a fresh process (instantiate, initialize, 60 steps) so its kernels are cached.

    Returns the timings the process printed; raises BuildError if the FMU does not instantiate/initialize.
    """
    proc = subprocess.run([sys.executable, "-c", _WARM_SCRIPT, str(fmu)], capture_output=True, text=True,
                          timeout=timeout, cwd=tempfile.gettempdir(), env=dict(os.environ))
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        raise BuildError(f"{fmu}: warming the kernel cache failed (exit status {proc.returncode}):\n"
                         f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    return json.loads(lines[-1])


def ship_kernel_cache(fmu: Path, cache_dir: str | None) -> int:
    """Add the warmed kernel cache folder to the FMU as resources/kernel_cache/<folder>/; returns the files added.

    knee_fmu/core/jit.py copies them into an empty cache folder on the target (numba uses them only where its
    version, the Python version and the CPU match, and compiles otherwise).
    """
    if not cache_dir or not Path(cache_dir).is_dir():
        return 0
    files = sorted(p for p in Path(cache_dir).iterdir() if p.is_file() and p.suffix in (".nbi", ".nbc"))
    if files:
        with zipfile.ZipFile(fmu, "a", zipfile.ZIP_DEFLATED) as z:
            for path in files:
                z.write(path, f"resources/kernel_cache/{Path(cache_dir).name}/{path.name}")
    return len(files)


def build(out: Path, only: list[str] | None = None, source: Path = HERE, quiet: bool = False,
          warm: bool = True, build_wrapper: bool = False) -> list[Path]:
    """Build, validate and (``warm``) run each FMU once; raises BuildError if one fails validation or warm-up.

    build_wrapper: compile the patched wrapper libraries from source (needs cmake, a C++ compiler, Python's
    headers and the upstream source distribution) instead of using the shipped ones.
    """
    built = []
    for spec in FMUS:
        if only and spec.name not in only:
            continue
        if importlib.util.find_spec(BUILDERS[spec.fmi]) is None:
            if not only:  # an FMI version whose builder is not installed: skipped, never silently
                if not quiet:
                    print(f"{spec.name}: skipped: FMI {spec.fmi}.0 needs {BUILDERS[spec.fmi]}, which is not installed "
                          f"(pip install {BUILDERS[spec.fmi]}, or the [fmu] extra)")
                continue
            raise BuildError(f"{spec.name}: FMI {spec.fmi}.0 needs {BUILDERS[spec.fmi]}, which is not installed")
        if not (source / PACKAGE / spec.slave).is_file():
            if spec.optional and not only:
                if not quiet:
                    print(f"{spec.name}: {PACKAGE}/{spec.slave} not found, skipped")
                continue
            raise BuildError(f"{spec.name}: slave script {source / PACKAGE / spec.slave} not found")
        from .wrapper import WrapperBuildError
        try:
            fmu = build_one(spec, out, source, build_wrapper=build_wrapper, quiet=quiet)
        except WrapperBuildError as exc:  # the wrapper could not be compiled or installed
            raise BuildError(f"{spec.name}: {exc}") from exc
        problems = validate(fmu)
        if not quiet:
            print(f"{fmu}: fmpy validate")
            print(format_problems(problems))
        if problems:
            raise BuildError(f"{fmu}: fmpy validate found {len(problems)} problem(s):\n" + "\n".join(problems))
        if warm:
            timing = warm_cache(fmu)
            check_runtime_imports(fmu, timing["loaded"], source)
            shipped = ship_kernel_cache(fmu, timing.get("cache_dir"))
            if not quiet:
                print(f"{fmu}: kernel cache warmed (first instance initialized in {timing['initialize_s']:.1f} s), "
                      f"{shipped} cache files shipped in resources/kernel_cache/")
        built.append(fmu)
    return built


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="build_fmu.py",
        description="Build the knee_fmu co-simulation FMUs (FMI 2.0 with pythonfmu, KneeModel3 as FMI 3.0 with pythonfmu3) "
                    "and validate them with fmpy. RigidLimbGait is built when knee_fmu/fmu/rigid_limb_slave.py exists; "
                    "KneeModel3 is skipped, with a note, when pythonfmu3 is not installed.")
    parser.add_argument("--out", type=Path, default=HERE / "dist", metavar="DIR",
                        help="output folder for the .fmu files (default: dist/ in the project checkout)")
    parser.add_argument("--only", action="append", choices=[s.name for s in FMUS], metavar="NAME",
                        help="build only this FMU (KneeModel, RigidLimbGait or KneeModel3); may be repeated")
    parser.add_argument("--source", type=Path, default=HERE, metavar="DIR",
                        help="project checkout holding knee_fmu/ and models/ (default: the one holding this package)")
    parser.add_argument("--build-wrapper", action="store_true",
                        help="compile the patched pythonfmu/pythonfmu3 wrapper libraries from source (cmake, a C++ compiler, "
                             "Python's headers, and the upstream sdist from the cache or with pip) instead of using the "
                             "ones shipped in knee_fmu/fmu/prebuilt (the default; compiled anyway where none fits)")
    parser.add_argument("--no-warm", action="store_true",
                        help="do not run each built FMU once to fill the compiled-kernel cache (knee_fmu/core/jit.py) "
                             "and do not ship the cached kernels in the FMU")
    args = parser.parse_args(argv)
    try:
        out = args.out.resolve()                 # the warm-up runs in another folder
        built = build(out, args.only, args.source.resolve(), warm=not args.no_warm, build_wrapper=args.build_wrapper)
        if {"KneeModel", "RigidLimbGait"} <= {p.stem for p in built}:  # the gait system as SSP 1.0 with these FMUs
            from ..cosim.system import write_build_ssp
            print(f"{write_build_ssp(args.source.resolve() / 'cosim_examples' / 'gait_system.ssd', out)}: SSP 1.0 gait system")
    except (BuildError, ValueError) as exc:   # ValueError: knee_fmu.cosim.SystemDescriptionError of the SSP
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
