"""pythonfmu's FMU wrapper library (``libpythonfmu-export.so``) with the project's patches: shipped prebuilt, or rebuilt.

pythonfmu 0.7.0's wrapper crashes its host at process exit (docs/fmu_exit.md). ``wrapper_patches/`` (FMI 2.0,
pythonfmu): 0001 brings 0.7.0's one native change to the 0.6.9 sources, 0002 is the exit fix (standalone, proposed
upstream: docs/upstream/), 0003 the FMI error statuses, 0004 and 0005 optional speed patches (reused value-reference
tuples, direct reads of a slave's ``_fmi2_reals`` array). ``wrapper3_patches/`` (FMI 3.0, pythonfmu3): the exit fix.
The package ships the patched libraries for Linux x86_64 in
``prebuilt/<package>/<platform>/`` with a provenance record (``libpythonfmu-export.json``: sdist and patch SHA-256s,
compiler, flags, library SHA-256, the rebuild command), so exporting an FMU needs neither a C++ toolchain nor network.

``wrapper_library`` picks the library an FMU gets: the shipped one when it fits (Linux x86_64, the installed
pythonfmu/pythonfmu3 version it serves, its recorded patches are the current patch files byte for byte, its SHA-256
matches, the host's glibc is new enough), else -- or when asked (``build=True``, ``build_fmu.py --build-wrapper``) --
one compiled from source: the source distribution (pythonfmu 0.6.9 for the 0.7.0 runtime: the 0.7.0 sdist ships no
C++ sources and 0.6.9's native code differs only in ``SetupExperiment``, which a patch brings over; pythonfmu3 0.3.4)
from the cache or with pip (checked against a pinned SHA-256), the patches applied, CMake and the system C++ compiler,
the running Python's headers as ``sysconfig`` gives them (passed to CMake, never searched for), stripped, cached under
a key hashed from everything that goes into it (``$KNEE_FMU_WRAPPER_CACHE``, else ``$KNEE_FMU_CACHE/pythonfmu-wrapper``,
else ``~/.cache/knee_fmu/pythonfmu-wrapper``). pythonfmu (NTNU-IHB/PythonFMU) and pythonfmu3
(stephensmith25/PythonFMU3) are MIT-licensed; the license text, the patches and the provenance travel in the FMU under
``documentation/pythonfmu-wrapper/``.

    from knee_fmu.fmu.wrapper import FMI3, install_wrapper, wrapper_library
    choice = wrapper_library()                           # WrapperChoice(path, origin, reason)
    install_wrapper("dist/KneeModel.fmu", "KneeModel")   # replaces binaries/linux64/KneeModel.so in the FMU
    install_wrapper("dist/KneeModel3.fmu", "KneeModel3", source=FMI3)   # binaries/x86_64-linux/KneeModel3.so

    python -m knee_fmu.fmu.wrapper update-prebuilt       # rebuild the shipped libraries from source (writes prebuilt/)
    python -m knee_fmu.fmu.wrapper check-prebuilt        # rebuild in a temporary cache, compare with the shipped provenance

Linux x86_64 only: on other platforms ``install_wrapper`` leaves the FMU as pythonfmu built it and returns None.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import tempfile
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path

from ..core.errors import KneeFmuError

PY_LIMITED_API = "0x030A0000"
LIBRARY = "libpythonfmu-export.so"
RECIPE = 3  # bump when the build steps below change in a way the key does not see


@dataclass(frozen=True)
class WrapperSource:
    """One pythonfmu flavour's export library: its published C++ sources, the project's patches, its place in an FMU.

    package: the distribution (pythonfmu, pythonfmu3); runtime: the installed version whose Python side the library
    serves; version, sha256: the source distribution that holds the C++ sources; patches: folder of ``*.patch``;
    platform: the FMU's binaries folder (and upstream's CMake output folder) for Linux x86_64; cmake_args: extra
    configure arguments; fmi: 2 or 3; patch_names: a subset of the patches (e.g. STOCK_CALLS: without the speed ones).
    """
    package: str
    runtime: str
    version: str
    sha256: str
    patches: Path
    platform: str
    cmake_args: tuple = ()
    fmi: int = 2
    patch_names: tuple = ()  # the patch files to apply (in name order); empty: every *.patch in the folder

    @property
    def sdist(self) -> str:
        return f"{self.package}-{self.version}.tar.gz"

    @property
    def tree(self) -> str:
        return f"{self.package}-{self.version}/{self.package}/pythonfmu-export"

    @property
    def license(self) -> str:
        return f"{self.package}-{self.version}/LICENSE"


_HERE = Path(__file__).resolve().parent
#: pythonfmu (FMI 2.0): the 0.6.9 sources (the last sdist with them) for the 0.7.0 runtime, stable ABI 3.10
FMI2 = WrapperSource("pythonfmu", "0.7.0", "0.6.9", "13eab981d3c86704ab19b35ebcee9347b2dcc378bbe8d0b43c9ae1fe35bc9fa7",
                     _HERE / "wrapper_patches", "linux64",
                     ("-DUSE_PYTHON_SABI=OFF", f"-DCMAKE_CXX_FLAGS=-DPy_LIMITED_API={PY_LIMITED_API}"))
#: pythonfmu3 (FMI 3.0): its 0.3.4 sdist carries its sources (upstream's CMake defines Py_LIMITED_API itself)
FMI3 = WrapperSource("pythonfmu3", "0.3.4", "0.3.4", "aed8b87de9598b6653f2bbac37453db1e911de75f1bbce471c2df9526a9d6471",
                     _HERE / "wrapper3_patches", "x86_64-linux", fmi=3)


#: FMI 2.0 without the optional speed patches (0004 fast calls, 0005 direct reads): the exit fix and the statuses only;
#: the slave is called as stock pythonfmu 0.7.0 calls it (compiled from source, never shipped)
STOCK_CALLS = replace(FMI2, patch_names=("0001-pythonfmu-0.7.0-setup-experiment.patch", "0002-exit-crash.patch",
                                          "0003-error-statuses.patch"))
#: FMI 2.0 with the exit fix only (and the 0.7.0 SetupExperiment it needs to serve the 0.7.0 Python side): what
#: docs/upstream/ proposes to pythonfmu
EXIT_FIX_ONLY = replace(FMI2, patch_names=("0001-pythonfmu-0.7.0-setup-experiment.patch", "0002-exit-crash.patch"))


class WrapperBuildError(KneeFmuError, RuntimeError):
    """The patched wrapper could not be built or installed."""


#: the shipped prebuilt libraries: prebuilt/<package>/<platform>/libpythonfmu-export.so (+ .json provenance, LICENSE)
PREBUILT = _HERE / "prebuilt"
#: the one command that rebuilds them (from a checkout, with the [test] extra installed)
REBUILD_COMMAND = "python -m knee_fmu.fmu.wrapper update-prebuilt"
WRAPPER_CACHE_ENV = "KNEE_FMU_WRAPPER_CACHE"


def default_cache_dir() -> Path:
    """$KNEE_FMU_WRAPPER_CACHE; else $KNEE_FMU_CACHE, else $XDG_CACHE_HOME/knee_fmu, else ~/.cache/knee_fmu, plus /pythonfmu-wrapper."""
    if os.environ.get(WRAPPER_CACHE_ENV):
        return Path(os.environ[WRAPPER_CACHE_ENV])
    base = os.environ.get("KNEE_FMU_CACHE")
    if not base:
        base = str(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "knee_fmu")
    return Path(base) / "pythonfmu-wrapper"


def supported() -> bool:
    """The platform the patched wrappers are built for (Linux x86_64)."""
    return sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")


def patch_files(source: WrapperSource = FMI2) -> list[Path]:
    """The patches of ``source`` in the order they are applied."""
    patches = sorted(source.patches.glob("*.patch"))
    if source.patch_names:
        missing = set(source.patch_names) - {p.name for p in patches}
        if missing:
            raise WrapperBuildError(f"no patch {sorted(missing)} in {source.patches}")
        patches = [p for p in patches if p.name in source.patch_names]
    return patches


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise WrapperBuildError(f"building the FMU wrapper needs '{name}' on PATH (not found)")
    return path


def _compiler_id() -> str:
    cxx = os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++") or ""
    if not cxx:
        raise WrapperBuildError("building the FMU wrapper needs a C++ compiler (c++ or g++ on PATH, or $CXX)")
    out = subprocess.run([cxx, "--version"], capture_output=True, text=True).stdout
    return f"{cxx}: {out.splitlines()[0] if out else '?'}"


def build_key(source: WrapperSource = FMI2) -> str:
    """Hash of what goes into the binary: sources, patches, recipe, compiler, Python major.minor, platform."""
    h = hashlib.sha256()
    parts = [source.package, source.sha256, *source.cmake_args, str(RECIPE), _compiler_id(),
             f"{sys.version_info[0]}.{sys.version_info[1]}", platform.machine(), sys.platform]
    for part in parts:
        h.update(part.encode() + b"\0")
    for patch in patch_files(source):
        h.update(patch.name.encode() + b"\0" + patch.read_bytes() + b"\0")
    return h.hexdigest()


def python_cmake_args() -> list[str]:
    """CMake's Python3 hints from this interpreter's ``sysconfig``: executable, root, include directory, library.

    pythonfmu's CMakeLists asks FindPython3 for ``Development.Module`` only, which does not derive the headers from
    ``Python3_EXECUTABLE``: without these hints CMake searches PATH for ``python3.X-config`` (newest first) and takes,
    e.g., a pyenv shim of another, inactive version that fails ("Could NOT find Python3 (missing:
    Python3_INCLUDE_DIRS Development.Module)"). A venv called by path (not activated) is then not found either.
    """
    include = sysconfig.get_config_var("INCLUDEPY") or sysconfig.get_paths()["include"]
    if not (Path(include) / "Python.h").is_file():
        raise WrapperBuildError(f"building the FMU wrapper needs this Python's headers: no Python.h in {include} "
                                f"(sysconfig of {sys.executable}; on Debian/Ubuntu: apt install python3-dev)")
    args = [f"-DPython3_EXECUTABLE={sys.executable}", f"-DPython3_ROOT_DIR={sys.base_prefix}",
            f"-DPython3_INCLUDE_DIR={include}", "-DPython3_FIND_STRATEGY=LOCATION"]
    name = sysconfig.get_config_var("LDLIBRARY") or ""
    library = Path(sysconfig.get_config_var("LIBDIR") or "") / name
    if name and library.is_file():
        args.append(f"-DPython3_LIBRARY={library}")
    return args


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def fetch_sources(cache_dir: Path, quiet: bool = True, source: WrapperSource = FMI2) -> Path:
    """The source distribution with the wrapper sources, from the cache or with pip; checked against its SHA-256."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    sdist = cache_dir / source.sdist
    if sdist.is_file() and _sha256(sdist) == source.sha256:
        return sdist
    with tempfile.TemporaryDirectory(prefix="pythonfmu_sdist_") as tmp:
        cmd = [sys.executable, "-m", "pip", "download", f"{source.package}=={source.version}", "--no-binary", ":all:",
               "--no-deps", "--dest", tmp]
        if not quiet:
            print(f"compiling the {source.package} wrapper needs its source distribution {source.sdist}: {' '.join(cmd)}")
        proc = subprocess.run(cmd, capture_output=True, text=True)
        got = Path(tmp) / source.sdist
        if proc.returncode != 0 or not got.is_file():
            raise WrapperBuildError(f"compiling the {source.package} wrapper needs its source distribution {source.sdist} "
                                    f"(sha256 {source.sha256}), and pip could not download it ({' '.join(cmd)}; no network "
                                    f"or no package index?). Put the file into {cache_dir}, or build without "
                                    f"--build-wrapper to use the shipped library.\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
        digest = _sha256(got)
        if digest != source.sha256:
            raise WrapperBuildError(f"{source.sdist}: SHA-256 {digest}, expected {source.sha256}")
        shutil.copyfile(got, sdist)
    if not quiet:
        print(f"fetched {source.sdist} (sha256 {source.sha256[:12]}...)")
    return sdist


def _extract(sdist: Path, dest: Path, source: WrapperSource) -> Path:
    """The wrapper's source tree and the license, out of the sdist, into dest."""
    with tarfile.open(sdist) as tar:
        members = [m for m in tar.getmembers() if (m.name == source.license or m.name.startswith(source.tree + "/"))
                   and (m.isfile() or m.isdir()) and ".." not in Path(m.name).parts and not m.name.startswith("/")]
        if hasattr(tarfile, "data_filter"):
            tar.extractall(dest, members=members, filter="data")
        else:
            tar.extractall(dest, members=members)
    tree = dest / source.tree
    if not (tree / "CMakeLists.txt").is_file():
        raise WrapperBuildError(f"{source.sdist} has no {source.tree}/CMakeLists.txt")
    return tree


def _apply(tree: Path, patch: Path, source: WrapperSource):
    if shutil.which("patch"):
        cmd = [_tool("patch"), "-p1", "--forward", "--batch", "-i", str(patch)]
    else:
        cmd = [_tool("git"), "apply", "-p1", str(patch)]
    proc = subprocess.run(cmd, cwd=tree, capture_output=True, text=True)
    if proc.returncode != 0:
        raise WrapperBuildError(f"{patch.name} does not apply to the {source.package} {source.version} sources:\n"
                                f"{proc.stdout}{proc.stderr}")


def _cmake(tree: Path, build: Path, quiet: bool, source: WrapperSource) -> Path:
    cmake = _tool("cmake")
    configure = [cmake, "-S", str(tree), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release", *python_cmake_args(),
                 *source.cmake_args]
    for cmd in (configure, [cmake, "--build", str(build), "--config", "Release", "-j", "2"]):
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if not quiet:
            print(proc.stdout[-4000:])
        if proc.returncode != 0:
            raise WrapperBuildError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    # upstream's CMakeLists writes the library to <tree>/../resources/binaries/<platform>
    built = tree.parent / "resources" / "binaries" / source.platform / LIBRARY
    if not built.is_file():
        raise WrapperBuildError(f"the CMake build did not produce {built}")
    return built


def _cmake_flags(build: Path) -> str:
    """The C++ flags of the build, from CMake's cache: CMAKE_CXX_FLAGS and CMAKE_CXX_FLAGS_RELEASE."""
    cache = (build / "CMakeCache.txt").read_text(encoding="utf-8", errors="replace")
    flags = {}
    for line in cache.splitlines():
        for key in ("CMAKE_CXX_FLAGS", "CMAKE_CXX_FLAGS_RELEASE"):
            if line.startswith(key + ":"):
                flags[key] = line.split("=", 1)[1]
    return " ".join(v for v in (flags.get("CMAKE_CXX_FLAGS", ""), flags.get("CMAKE_CXX_FLAGS_RELEASE", "")) if v)


def _strip(library: Path) -> str:
    """``strip --strip-unneeded`` (keeps the dynamic symbol table the host resolves fmi2* from); the command used, or ''."""
    strip = shutil.which("strip")
    if strip is None:
        return ""
    proc = subprocess.run([strip, "--strip-unneeded", str(library)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise WrapperBuildError(f"strip --strip-unneeded {library} failed:\n{proc.stderr}")
    return "strip --strip-unneeded"


def _version_tuple(text: str) -> tuple:
    return tuple(int(x) for x in text.split("."))


def required_symbol_versions(library: Path) -> dict[str, str]:
    """The newest GLIBC_, GLIBCXX_ and CXXABI_ symbol versions the library needs (from its version strings)."""
    found: dict[str, str] = {}
    for tag, version in re.findall(rb"(GLIBC|GLIBCXX|CXXABI)_([0-9]+(?:\.[0-9]+)+)", library.read_bytes()):
        tag, version = tag.decode(), version.decode()
        if tag not in found or _version_tuple(version) > _version_tuple(found[tag]):
            found[tag] = version
    return dict(sorted(found.items()))


def host_glibc() -> str | None:
    """This process's glibc version ('2.36'), None if not glibc."""
    try:
        name, version = os.confstr("CS_GNU_LIBC_VERSION").split()
    except (AttributeError, ValueError, OSError):
        return None
    return version if name == "glibc" else None


def _check_runtime(source: WrapperSource):
    try:
        installed = importlib.metadata.version(source.package)
    except importlib.metadata.PackageNotFoundError:
        raise WrapperBuildError(f"{source.package} {source.runtime} is not installed") from None
    if installed != source.runtime:
        raise WrapperBuildError(f"{source.package} {installed} is installed; the patched wrapper is for {source.runtime}")


def build_patched_wrapper(cache_dir: str | Path | None = None, quiet: bool = True, source: WrapperSource = FMI2) -> Path:
    """Path of the patched ``libpythonfmu-export.so`` of ``source`` in ``cache_dir`` (default_cache_dir()), built there if missing.

    The file is named by build_key(), so a change of sources, patches, compiler or recipe builds anew and an
    unchanged one is reused. Beside it, ``<name>.json`` records the provenance and the license text is kept.
    """
    if not supported():
        raise WrapperBuildError(f"the patched wrapper is built for Linux x86_64 only (this is {sys.platform} {platform.machine()})")
    _check_runtime(source)
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache_dir.mkdir(parents=True, exist_ok=True)
    key = build_key(source)
    target = cache_dir / f"{source.package}-export-{key[:20]}.so"
    if target.is_file() and target.with_suffix(".json").is_file():
        return target
    patches = patch_files(source)
    if not patches:
        raise WrapperBuildError(f"no patch in {source.patches}")
    sdist = fetch_sources(cache_dir, quiet=quiet, source=source)
    with tempfile.TemporaryDirectory(prefix="pythonfmu_wrapper_") as tmp:
        tree = _extract(sdist, Path(tmp), source)
        for patch in patches:
            _apply(tree, patch, source)
        built = _cmake(tree, Path(tmp) / "build", quiet, source)
        flags = _cmake_flags(Path(tmp) / "build")
        license_text = (Path(tmp) / source.license).read_text(encoding="utf-8")
        # atomic: a concurrent build of the same key writes the same bytes
        partial = target.with_name(target.name + f".{os.getpid()}.tmp")
        shutil.copyfile(built, partial)
        os.chmod(partial, 0o755)
        stripped = _strip(partial)
        (cache_dir / f"{source.package}-LICENSE.txt").write_text(license_text, encoding="utf-8")
        info = {"key": key, "library": target.name, "source": source.sdist, "source_sha256": source.sha256,
                "patches": {p.name: _sha256(p) for p in patches}, "runtime": f"{source.package} {source.runtime}",
                "platform": f"{sys.platform} {platform.machine()} ({source.platform})",
                "cmake_args": list(source.cmake_args), "compiler": _compiler_id(), "cxx_flags": flags,
                "strip": stripped, "requires": required_symbol_versions(partial),
                "built_with_python": sys.version.split()[0], "library_sha256": _sha256(partial),
                "rebuild": REBUILD_COMMAND}
        target.with_suffix(".json").write_text(json.dumps(info, indent=1) + "\n", encoding="utf-8")
        os.replace(partial, target)
    if not quiet:
        print(f"built {target}")
    return target


@dataclass(frozen=True)
class WrapperChoice:
    """The library an FMU gets: path, origin ("shipped" or "built"), and why (one line)."""
    path: Path
    origin: str
    reason: str


def prebuilt_path(source: WrapperSource = FMI2) -> Path:
    """Where the shipped library of ``source`` lives (whether or not it exists)."""
    return PREBUILT / source.package / source.platform / LIBRARY


def prebuilt_mismatch(source: WrapperSource = FMI2) -> str | None:
    """Why the shipped library of ``source`` does not fit this machine and these patches; None when it does."""
    library = prebuilt_path(source)
    if not supported():
        return f"the shipped wrappers are for Linux x86_64 (this is {sys.platform} {platform.machine()})"
    record = library.with_suffix(".json")
    if not library.is_file() or not record.is_file():
        return f"no shipped library at {library}"
    info = json.loads(record.read_text(encoding="utf-8"))
    current = {p.name: _sha256(p) for p in patch_files(source)}
    recorded = info.get("patches", {})
    if recorded != current:
        changed = sorted(n for n in set(recorded) | set(current) if recorded.get(n) != current.get(n))
        return (f"the shipped library was built from other patches than {source.patches.name}/ holds now "
                f"(changed, added or removed since: {', '.join(changed)}; rebuild with {REBUILD_COMMAND})")
    if info.get("source_sha256") != source.sha256 or info.get("cmake_args") != list(source.cmake_args):
        return "the shipped library was built from another source distribution or with other CMake arguments"
    if info.get("library_sha256") != _sha256(library):
        return f"{library.name}: SHA-256 does not match its provenance record"
    try:
        _check_runtime(source)
    except WrapperBuildError as exc:
        return str(exc)
    need, have = info.get("requires", {}).get("GLIBC"), host_glibc()
    if need and (have is None or _version_tuple(have) < _version_tuple(need)):
        return f"the shipped library needs glibc >= {need} (this host: {have or 'not glibc'})"
    return None


def wrapper_library(source: WrapperSource = FMI2, cache_dir: str | Path | None = None, build: bool = False,
                    quiet: bool = True) -> WrapperChoice:
    """The patched library for ``source``: the shipped one when it fits and ``build`` is False, else compiled from source."""
    mismatch = prebuilt_mismatch(source)
    if not build and mismatch is None:
        return WrapperChoice(prebuilt_path(source), "shipped", f"shipped prebuilt {source.package} wrapper "
                             f"({prebuilt_path(source).relative_to(_HERE.parent.parent)})")
    reason = "compiled from source on request (--build-wrapper)" if build else f"compiled from source: {mismatch}"
    try:
        return WrapperChoice(build_patched_wrapper(cache_dir, quiet=quiet, source=source), "built", reason)
    except WrapperBuildError as exc:
        if build:
            raise
        raise WrapperBuildError(f"no shipped {source.package} wrapper fits ({mismatch}), and compiling one failed: {exc}") from exc


def _documentation(library: Path, source: WrapperSource) -> dict[str, bytes]:
    """FMU members under documentation/pythonfmu-wrapper/: provenance, upstream license, the patches."""
    info = json.loads(library.with_suffix(".json").read_text(encoding="utf-8"))
    readme = (f"binaries/{source.platform} holds {source.package}'s FMU wrapper (MIT License, see LICENSE.txt), built "
              f"from {info['source']} (sha256 {info['source_sha256']}) with the knee_fmu patches in this folder, for the "
              f"Python side of {info['runtime']}. Why: docs/fmu_exit.md of knee_fmu. Only this platform carries the "
              f"patched library; the FMU's other binaries folders (e.g. win64) hold {source.package}'s stock one.\n\n"
              + json.dumps(info, indent=1) + "\n")
    members = {"documentation/pythonfmu-wrapper/README.txt": readme.encode(),
               "documentation/pythonfmu-wrapper/LICENSE.txt": (library.parent / f"{source.package}-LICENSE.txt").read_bytes()}
    for patch in patch_files(source):
        members[f"documentation/pythonfmu-wrapper/{patch.name}"] = patch.read_bytes()
    return members


def install_wrapper(fmu_path: str | Path, model_identifier: str, cache_dir: str | Path | None = None,
                    source: WrapperSource = FMI2, library: str | Path | WrapperChoice | None = None) -> Path | None:
    """Replace ``binaries/<platform>/<model_identifier>.so`` in the FMU by the patched wrapper; returns the library used.

    source: FMI2 (pythonfmu, binaries/linux64) or FMI3 (pythonfmu3, binaries/x86_64-linux). library: the one to
    install (a path with its ``.json`` provenance beside it, or a WrapperChoice); default ``wrapper_library(source)``
    (the shipped library when it fits). Returns None (FMU unchanged) where no patched wrapper exists (not Linux x86_64).
    """
    fmu_path = Path(fmu_path)
    if not supported():
        return None
    if library is None:
        library = wrapper_library(source, cache_dir)
    library = Path(library.path if isinstance(library, WrapperChoice) else library)
    member = f"binaries/{source.platform}/{model_identifier}.so"
    members = {member: library.read_bytes(), **_documentation(library, source)}
    tmp = fmu_path.with_name(fmu_path.name + ".wrapper.tmp")
    with zipfile.ZipFile(fmu_path) as zin:
        if member not in zin.namelist():
            raise WrapperBuildError(f"{fmu_path}: no {member} (model identifier {model_identifier!r}?)")
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
            for item in zin.infolist():
                if item.filename in members:
                    continue
                zout.writestr(item, zin.read(item.filename), compress_type=zipfile.ZIP_DEFLATED)
            for name, data in members.items():
                info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))
                info.external_attr = (0o755 if name == member else 0o644) << 16
                zout.writestr(info, data, compress_type=zipfile.ZIP_DEFLATED)
    tmp.replace(fmu_path)
    return library


# --------------------------------------------------------------------------- the shipped libraries
SOURCES = (FMI2, FMI3)


def update_prebuilt(cache_dir: str | Path | None = None, quiet: bool = False) -> list[Path]:
    """Compile every flavour from source (in ``cache_dir``, default a fresh temporary one) and copy it into PREBUILT."""
    written = []
    with tempfile.TemporaryDirectory(prefix="pythonfmu_prebuilt_") as tmp:
        cache = Path(cache_dir) if cache_dir is not None else Path(tmp)
        for source in SOURCES:
            built = build_patched_wrapper(cache, quiet=quiet, source=source)
            dest = prebuilt_path(source)
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(built, dest)
            os.chmod(dest, 0o755)
            info = json.loads(built.with_suffix(".json").read_text(encoding="utf-8"))
            info["library"] = LIBRARY
            dest.with_suffix(".json").write_text(json.dumps(info, indent=1) + "\n", encoding="utf-8")
            shutil.copyfile(built.parent / f"{source.package}-LICENSE.txt", dest.parent / f"{source.package}-LICENSE.txt")
            written.append(dest)
            if not quiet:
                print(f"{dest}: {dest.stat().st_size} bytes, sha256 {info['library_sha256']}")
    return written


def check_prebuilt(cache_dir: str | Path | None = None, quiet: bool = False) -> list[str]:
    """Problems of the shipped libraries against the current patches and a rebuild from source; [] when none.

    A problem: a shipped library is missing, its provenance records other patches, sources or CMake arguments than
    the current ones (a patch changed without its binary), or its SHA-256 does not match the record. A rebuild
    whose SHA-256 differs from the shipped one is a problem when the compiler is the recorded one (the build is
    reproducible: same sources, patches, flags and compiler give the same bytes), a note otherwise.
    """
    problems = []
    with tempfile.TemporaryDirectory(prefix="pythonfmu_check_") as tmp:
        cache = Path(cache_dir) if cache_dir is not None else Path(tmp)
        for source in SOURCES:
            mismatch = prebuilt_mismatch(source)
            if mismatch is not None:
                problems.append(f"{source.package}: {mismatch}")
                continue
            shipped = json.loads(prebuilt_path(source).with_suffix(".json").read_text(encoding="utf-8"))
            built = build_patched_wrapper(cache, quiet=True, source=source)
            rebuilt = json.loads(built.with_suffix(".json").read_text(encoding="utf-8"))
            same = rebuilt["library_sha256"] == shipped["library_sha256"]
            line = (f"{source.package}: shipped sha256 {shipped['library_sha256'][:16]}..., rebuilt "
                    f"{rebuilt['library_sha256'][:16]}... ({'identical' if same else 'different'}; "
                    f"compiler {'as recorded' if rebuilt['compiler'] == shipped['compiler'] else rebuilt['compiler']})")
            if not quiet:
                print(line)
            if not same and rebuilt["compiler"] == shipped["compiler"] and rebuilt["cxx_flags"] == shipped["cxx_flags"]:
                problems.append(line + ": same compiler and flags, other bytes: the shipped library is not this build")
    return problems


def main(argv=None) -> int:
    import argparse
    parser = argparse.ArgumentParser(prog="python -m knee_fmu.fmu.wrapper",
                                     description="The shipped patched pythonfmu/pythonfmu3 wrapper libraries (knee_fmu/fmu/prebuilt).")
    parser.add_argument("command", choices=("update-prebuilt", "check-prebuilt", "show"),
                        help="update-prebuilt: compile from source and write prebuilt/; check-prebuilt: rebuild in an "
                             "empty cache and compare with the shipped provenance (exit status 1 on a mismatch); "
                             "show: which library an FMU build would use")
    parser.add_argument("--cache", type=Path, help="wrapper cache folder (default: a fresh temporary one)")
    args = parser.parse_args(argv)
    try:
        if args.command == "update-prebuilt":
            update_prebuilt(args.cache)
            return 0
        if args.command == "check-prebuilt":
            problems = check_prebuilt(args.cache)
            for problem in problems:
                print(f"error: {problem}", file=sys.stderr)
            return 1 if problems else 0
        for source in SOURCES:
            mismatch = prebuilt_mismatch(source)
            print(f"{source.package}: {'shipped ' + str(prebuilt_path(source)) if mismatch is None else 'compile from source: ' + mismatch}")
        return 0
    except WrapperBuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
