"""pythonfmu's FMU wrapper library (``libpythonfmu-export.so``) rebuilt from its published sources with the project's patch.

pythonfmu 0.7.0's wrapper crashes its host at process exit and maps Python exceptions to fmi2Fatal; the patch
``wrapper_patches/0001`` fixes both (see docs/fmu_exit.md). ``0002`` and ``0003`` cut the per-step cost: value-reference
tuples reused between calls, interned method names, and fmi2GetReal read straight from a slave's Real array when the
slave offers one (``_fmi2_reals``, as KneeModel does). The 0.7.0 source distribution ships the compiled wrapper but
not its C++ sources; the 0.6.9 one ships them, and the native code of 0.6.9 and 0.7.0 differs only in
``SetupExperiment`` (0.7.0 passes stop time and tolerance), which the patch brings over. So the build downloads
``pythonfmu==0.6.9`` as a source distribution with pip (checked against a pinned SHA-256), applies the patch to its
``pythonfmu/pythonfmu-export`` tree, builds it with CMake and the system C++ compiler against the running Python's
headers (stable ABI, ``Py_LIMITED_API`` 3.10, so the binary works with any CPython >= 3.10) and caches the result
under a key hashed from everything that goes into it. pythonfmu (NTNU-IHB/PythonFMU) is MIT-licensed; its license text and the
patch travel in the FMU under ``documentation/pythonfmu-wrapper/``.

pythonfmu3 0.3.4 (FMI 3.0; stephensmith25/PythonFMU3, MIT) carries the same interpreter-lifetime code and aborts its
host at exit the same way (with fmpy's ``simulate_fmu``, 4 of 6 runs: "corrupted double-linked list", status 134).
Its sdist ships its C++ sources, so ``FMI3`` builds its export library the same way with ``wrapper3_patches/``.

    from knee_fmu.fmu.wrapper import FMI3, build_patched_wrapper, install_wrapper
    so = build_patched_wrapper()                         # Path of the cached .so (built once)
    install_wrapper("dist/KneeModel.fmu", "KneeModel")   # replaces binaries/linux64/KneeModel.so in the FMU
    install_wrapper("dist/KneeModel3.fmu", "KneeModel3", source=FMI3)   # binaries/x86_64-linux/KneeModel3.so

Linux x86_64 only: on other platforms ``install_wrapper`` leaves the FMU as pythonfmu built it and returns None.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import platform
import shutil
import subprocess
import sys
import tarfile
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

from ..errors import KneeFmuError

PY_LIMITED_API = "0x030A0000"
LIBRARY = "libpythonfmu-export.so"
RECIPE = 2  # bump when the build steps below change in a way the key does not see


@dataclass(frozen=True)
class WrapperSource:
    """One pythonfmu flavour's export library: its published C++ sources, the project's patches, its place in an FMU.

    package: the distribution (pythonfmu, pythonfmu3); runtime: the installed version whose Python side the library
    serves; version, sha256: the source distribution that holds the C++ sources; patches: folder of ``*.patch``;
    platform: the FMU's binaries folder (and upstream's CMake output folder) for Linux x86_64; cmake_args: extra
    configure arguments; fmi: 2 or 3.
    """
    package: str
    runtime: str
    version: str
    sha256: str
    patches: Path
    platform: str
    cmake_args: tuple = ()
    fmi: int = 2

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


class WrapperBuildError(KneeFmuError, RuntimeError):
    """The patched wrapper could not be built or installed."""


def default_cache_dir() -> Path:
    """$KNEE_FMU_CACHE, else $XDG_CACHE_HOME/knee_fmu, else ~/.cache/knee_fmu; plus /pythonfmu-wrapper."""
    base = os.environ.get("KNEE_FMU_CACHE")
    if not base:
        base = str(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "knee_fmu")
    return Path(base) / "pythonfmu-wrapper"


def supported() -> bool:
    """The platform the patched wrappers are built for (Linux x86_64)."""
    return sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")


def patch_files(source: WrapperSource = FMI2) -> list[Path]:
    return sorted(source.patches.glob("*.patch"))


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
        proc = subprocess.run(cmd, capture_output=True, text=True)
        got = Path(tmp) / source.sdist
        if proc.returncode != 0 or not got.is_file():
            raise WrapperBuildError(f"pip could not download the {source.package} {source.version} source distribution "
                                    f"({' '.join(cmd)}):\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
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
    configure = [cmake, "-S", str(tree), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release",
                 f"-DPython3_EXECUTABLE={sys.executable}", *source.cmake_args]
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
        license_text = (Path(tmp) / source.license).read_text(encoding="utf-8")
        # atomic: a concurrent build of the same key writes the same bytes
        partial = target.with_name(target.name + f".{os.getpid()}.tmp")
        shutil.copyfile(built, partial)
        os.chmod(partial, 0o755)
        (cache_dir / f"{source.package}-LICENSE.txt").write_text(license_text, encoding="utf-8")
        info = {"key": key, "library": target.name, "source": source.sdist, "source_sha256": source.sha256,
                "patches": {p.name: _sha256(p) for p in patches}, "runtime": f"{source.package} {source.runtime}",
                "cmake_args": list(source.cmake_args), "compiler": _compiler_id(),
                "built_with_python": sys.version.split()[0], "library_sha256": _sha256(partial)}
        target.with_suffix(".json").write_text(json.dumps(info, indent=1) + "\n", encoding="utf-8")
        os.replace(partial, target)
    if not quiet:
        print(f"built {target}")
    return target


def _documentation(library: Path, source: WrapperSource) -> dict[str, bytes]:
    """FMU members under documentation/pythonfmu-wrapper/: provenance, upstream license, the patches."""
    info = json.loads(library.with_suffix(".json").read_text(encoding="utf-8"))
    readme = (f"binaries/{source.platform} holds {source.package}'s FMU wrapper (MIT License, see LICENSE.txt), rebuilt "
              f"from {info['source']} (sha256 {info['source_sha256']}) with the knee_fmu patches in this folder, for the "
              f"Python side of {info['runtime']}. Why: docs/fmu_exit.md of knee_fmu.\n\n"
              + json.dumps(info, indent=1) + "\n")
    members = {"documentation/pythonfmu-wrapper/README.txt": readme.encode(),
               "documentation/pythonfmu-wrapper/LICENSE.txt": (library.parent / f"{source.package}-LICENSE.txt").read_bytes()}
    for patch in patch_files(source):
        members[f"documentation/pythonfmu-wrapper/{patch.name}"] = patch.read_bytes()
    return members


def install_wrapper(fmu_path: str | Path, model_identifier: str, cache_dir: str | Path | None = None,
                    source: WrapperSource = FMI2) -> Path | None:
    """Replace ``binaries/<platform>/<model_identifier>.so`` in the FMU by the patched wrapper; returns the library used.

    source: FMI2 (pythonfmu, binaries/linux64) or FMI3 (pythonfmu3, binaries/x86_64-linux).
    Returns None (FMU unchanged) where the patched wrapper is not built (not Linux x86_64).
    """
    fmu_path = Path(fmu_path)
    if not supported():
        return None
    library = build_patched_wrapper(cache_dir, source=source)
    member = f"binaries/{source.platform}/{model_identifier}.so"
    replace = {member: library.read_bytes(), **_documentation(library, source)}
    tmp = fmu_path.with_name(fmu_path.name + ".wrapper.tmp")
    with zipfile.ZipFile(fmu_path) as zin:
        if member not in zin.namelist():
            raise WrapperBuildError(f"{fmu_path}: no {member} (model identifier {model_identifier!r}?)")
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
            for item in zin.infolist():
                if item.filename in replace:
                    continue
                zout.writestr(item, zin.read(item.filename), compress_type=zipfile.ZIP_DEFLATED)
            for name, data in replace.items():
                info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))
                info.external_attr = (0o755 if name == member else 0o644) << 16
                zout.writestr(info, data, compress_type=zipfile.ZIP_DEFLATED)
    tmp.replace(fmu_path)
    return library
