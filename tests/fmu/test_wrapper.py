"""The patched FMU wrapper libraries: the shipped ones and their provenance, the choice between shipped and compiled,
and the compile from source under any Python invocation (knee_fmu/fmu/wrapper.py, docs/fmu_exit.md).

The unit tests here need neither a C++ toolchain nor network: they pass with cmake and the compilers shadowed by
failing stubs on PATH. The compile tests are integration tests and skip, with the reason, without a working toolchain.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from knee_fmu.fmu import wrapper

ROOT = Path(__file__).resolve().parents[2]
UPSTREAM = ROOT / "docs" / "upstream"
TOOLS = ("cmake", "c++", "g++", "cc", "gcc")

linux_x86_64 = pytest.mark.skipif(not wrapper.supported(), reason="the patched wrappers are shipped for Linux x86_64 only")


def failing_stubs(folder: Path, names=TOOLS) -> Path:
    """Executables that print a message and fail, one per name, in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        stub = folder / name
        stub.write_text(f"#!/bin/sh\necho 'failing stub: {name} is shadowed' >&2\nexit 1\n")
        stub.chmod(0o755)
    return folder


def working_toolchain() -> str | None:
    """None when cmake and a C++ compiler run; else why not."""
    for cmd in (["cmake", "--version"], [os.environ.get("CXX") or "c++", "--version"]):
        try:
            if subprocess.run(cmd, capture_output=True).returncode != 0:
                return f"'{' '.join(cmd)}' fails"
        except OSError:
            return f"no {cmd[0]} on PATH"
    return None


def sdist_cache(dest: Path, source: wrapper.WrapperSource) -> Path:
    """A fresh cache folder holding the source distribution (from the user's wrapper cache); skip when absent."""
    dest.mkdir(parents=True, exist_ok=True)
    have = wrapper.default_cache_dir() / source.sdist
    if not have.is_file():
        try:
            wrapper.fetch_sources(dest, source=source)
        except wrapper.WrapperBuildError as exc:
            pytest.skip(f"{source.sdist} is neither cached nor downloadable: {str(exc).splitlines()[0]}")
    else:
        shutil.copyfile(have, dest / source.sdist)
    return dest


# --------------------------------------------------------------------------- the shipped libraries
@linux_x86_64
@pytest.mark.parametrize("source", wrapper.SOURCES, ids=lambda s: s.package)
def test_shipped_library_fits_the_current_patches(source):
    """The provenance records exactly the current patch files (a patch changed without its binary fails here, and in CI)."""
    assert wrapper.prebuilt_mismatch(source) is None
    info = json.loads(wrapper.prebuilt_path(source).with_suffix(".json").read_text())
    assert info["patches"] == {p.name: wrapper._sha256(p) for p in wrapper.patch_files(source)}
    assert info["source_sha256"] == source.sha256 and info["source"] == source.sdist
    assert info["library_sha256"] == wrapper._sha256(wrapper.prebuilt_path(source))
    assert info["compiler"] and info["cxx_flags"] and info["rebuild"] == wrapper.REBUILD_COMMAND
    assert info["strip"] == "strip --strip-unneeded"
    assert "MIT License" in (wrapper.prebuilt_path(source).parent / f"{source.package}-LICENSE.txt").read_text()


@linux_x86_64
@pytest.mark.parametrize("source", wrapper.SOURCES, ids=lambda s: s.package)
def test_shipped_library_loads_and_exports_the_fmi_functions(source):
    """dlopen in a fresh Python process; the FMI entry points are exported (the stripped library kept its dynamic symbols)."""
    names = (["fmi2Instantiate", "fmi2DoStep", "fmi2GetReal", "fmi2FreeInstance", "fmi2GetFMUstate"] if source.fmi == 2 else
             ["fmi3InstantiateCoSimulation", "fmi3DoStep", "fmi3GetFloat64", "fmi3FreeInstance"])
    code = ("import ctypes, sys; lib = ctypes.CDLL(sys.argv[1]); "
            "print(all(hasattr(lib, n) for n in sys.argv[2:]))")
    proc = subprocess.run([sys.executable, "-c", code, str(wrapper.prebuilt_path(source)), *names], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "True", proc.stderr


@linux_x86_64
def test_a_changed_patch_makes_the_shipped_library_unfit(tmp_path):
    patches = tmp_path / "patches"
    patches.mkdir()
    for p in wrapper.patch_files():
        (patches / p.name).write_bytes(p.read_bytes())
    assert wrapper.prebuilt_mismatch(dataclasses.replace(wrapper.FMI2, patches=patches)) is None
    first = sorted(patches.glob("*.patch"))[0]
    first.write_bytes(first.read_bytes() + b"\n")
    reason = wrapper.prebuilt_mismatch(dataclasses.replace(wrapper.FMI2, patches=patches))
    assert reason and "other patches" in reason
    # without the speed patches the shipped (full) library does not fit either
    assert "other patches" in wrapper.prebuilt_mismatch(wrapper.STOCK_CALLS)


@linux_x86_64
def test_no_fitting_library_and_no_toolchain_says_both(tmp_path, monkeypatch):
    """A changed patch and cmake/compilers shadowed: the error says why the shipped library does not fit and why compiling failed."""
    patches = tmp_path / "patches"
    patches.mkdir()
    for p in wrapper.patch_files():
        (patches / p.name).write_bytes(p.read_bytes() + b"\n")
    cache = tmp_path / "cache"
    cache.mkdir()
    if (wrapper.default_cache_dir() / wrapper.FMI2.sdist).is_file():  # so that the compile step is reached offline
        shutil.copyfile(wrapper.default_cache_dir() / wrapper.FMI2.sdist, cache / wrapper.FMI2.sdist)
    monkeypatch.setenv("PATH", f"{failing_stubs(tmp_path / 'stubs')}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv("PIP_NO_INDEX", "1")
    monkeypatch.setenv("PIP_FIND_LINKS", str(tmp_path))
    with pytest.raises(wrapper.WrapperBuildError) as info:
        wrapper.wrapper_library(dataclasses.replace(wrapper.FMI2, patches=patches), cache_dir=cache)
    text = str(info.value)
    assert "no shipped pythonfmu wrapper fits" in text and "other patches" in text and "compiling one failed" in text


@linux_x86_64
def test_builds_use_the_shipped_library_without_a_toolchain(tmp_path, monkeypatch):
    """cmake and the compilers shadowed by failing stubs, an empty wrapper cache: the FMU gets the shipped library."""
    from tests.slaves.build import build_tiny_fmu
    monkeypatch.setenv("PATH", f"{failing_stubs(tmp_path / 'stubs')}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv(wrapper.WRAPPER_CACHE_ENV, str(tmp_path / "empty_cache"))
    choice = wrapper.wrapper_library()
    assert choice.origin == "shipped" and choice.path == wrapper.prebuilt_path(wrapper.FMI2), choice
    fmu = build_tiny_fmu(tmp_path / "dist")
    with zipfile.ZipFile(fmu) as z:
        assert z.read("binaries/linux64/TinySlave.so") == wrapper.prebuilt_path(wrapper.FMI2).read_bytes()
        readme = z.read("documentation/pythonfmu-wrapper/README.txt").decode()
        patches = [n for n in z.namelist() if n.startswith("documentation/pythonfmu-wrapper/") and n.endswith(".patch")]
    assert "pythonfmu-0.6.9.tar.gz" in readme and wrapper.prebuilt_path(wrapper.FMI2).with_suffix(".json").read_text().strip()[:20] in readme
    assert sorted(Path(n).name for n in patches) == [p.name for p in wrapper.patch_files()]
    assert not (tmp_path / "empty_cache").exists()   # nothing compiled, nothing downloaded


@pytest.mark.integration   # runs pip (offline) for the sdist
@linux_x86_64
def test_build_wrapper_without_the_sdist_says_it_needs_it(tmp_path, monkeypatch):
    """--build-wrapper with no cached sdist and no reachable package index: a clear error naming the sdist."""
    monkeypatch.setenv("PIP_NO_INDEX", "1")
    monkeypatch.setenv("PIP_FIND_LINKS", str(tmp_path / "no_links"))
    (tmp_path / "no_links").mkdir()
    with pytest.raises(wrapper.WrapperBuildError) as info:
        wrapper.wrapper_library(build=True, cache_dir=tmp_path / "cache")
    text = str(info.value)
    assert "needs its source distribution pythonfmu-0.6.9.tar.gz" in text and wrapper.FMI2.sha256 in text
    assert str(tmp_path / "cache") in text   # where to put the file by hand


def test_cmake_gets_pythons_paths_from_sysconfig():
    """Executable, root, include directory (with Python.h) and library from sysconfig: CMake does not search."""
    import sysconfig
    args = dict(a[2:].split("=", 1) for a in wrapper.python_cmake_args())
    assert args["Python3_EXECUTABLE"] == sys.executable
    assert args["Python3_ROOT_DIR"] == sys.base_prefix
    assert Path(args["Python3_INCLUDE_DIR"], "Python.h").is_file()
    assert args["Python3_INCLUDE_DIR"] == (sysconfig.get_config_var("INCLUDEPY") or sysconfig.get_paths()["include"])
    assert args["Python3_FIND_STRATEGY"] == "LOCATION"


def test_missing_python_headers_are_a_clear_error(monkeypatch, tmp_path):
    import sysconfig
    real = sysconfig.get_config_var
    monkeypatch.setattr(sysconfig, "get_config_var", lambda name: str(tmp_path) if name == "INCLUDEPY" else real(name))
    with pytest.raises(wrapper.WrapperBuildError, match="no Python.h in"):
        wrapper.python_cmake_args()


def test_build_fmu_has_a_build_wrapper_option():
    proc = subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "--build-wrapper" in proc.stdout


# --------------------------------------------------------------------------- compiled from source
@pytest.mark.integration
@linux_x86_64
def test_wrapper_compiles_without_virtual_env_and_with_failing_python_configs_first_on_path(tmp_path):
    """The compile in a fresh process with VIRTUAL_ENV unset and failing python3.X-config decoys first on PATH.

    CMake's FindPython3 (Development.Module) would take the first python3.X-config it finds, newest version first
    (e.g. an inactive pyenv shim, which fails): "Could NOT find Python3 (missing: Python3_INCLUDE_DIRS)". The
    build passes sysconfig's paths instead. The result is byte-identical to the shipped library when the compiler
    is the recorded one.
    """
    reason = working_toolchain()
    if reason:
        pytest.skip(f"compiling the wrapper needs cmake and a C++ compiler: {reason}")
    cache = sdist_cache(tmp_path / "cache", wrapper.FMI2)
    decoys = failing_stubs(tmp_path / "decoys", ["python3.99-config", "python3-config", "python-config"]
                           + [f"python3.{minor}-config" for minor in range(0, 40)])
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONHOME")}
    env["PATH"] = f"{decoys}{os.pathsep}{env['PATH']}"
    code = ("import sys; from knee_fmu.fmu import wrapper; "
            "print(wrapper.build_patched_wrapper(sys.argv[1], quiet=True))")
    proc = subprocess.run([sys.executable, "-c", code, str(cache)], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    built = Path(proc.stdout.strip().splitlines()[-1])
    info = json.loads(built.with_suffix(".json").read_text())
    shipped = json.loads(wrapper.prebuilt_path(wrapper.FMI2).with_suffix(".json").read_text())
    assert info["patches"] == shipped["patches"]
    if info["compiler"] == shipped["compiler"] and info["cxx_flags"] == shipped["cxx_flags"]:
        assert info["library_sha256"] == shipped["library_sha256"]


@pytest.mark.integration
@linux_x86_64
def test_the_exit_fix_alone_compiles_and_the_upstream_reproducer_exits_cleanly(tmp_path):
    """0002-exit-crash.patch alone applies to the unmodified pythonfmu 0.6.9 sources and compiles; with 0001 (0.7.0's
    SetupExperiment, which the 0.7.0 Python side needs) the reproducer of docs/upstream/ exits cleanly 3 of 3
    (pythonfmu's own library: 5 of 5 aborted here, "free(): corrupted unsorted chunks")."""
    reason = working_toolchain()
    if reason:
        pytest.skip(f"compiling the wrapper needs cmake and a C++ compiler: {reason}")
    cache = sdist_cache(tmp_path / "cache", wrapper.FMI2)
    alone = dataclasses.replace(wrapper.FMI2, patch_names=("0002-exit-crash.patch",))
    assert list(json.loads(wrapper.build_patched_wrapper(cache, source=alone).with_suffix(".json").read_text())["patches"]) == \
        ["0002-exit-crash.patch"]
    library = wrapper.build_patched_wrapper(cache, source=wrapper.EXIT_FIX_ONLY)
    proc = subprocess.run([sys.executable, str(UPSTREAM / "reproducer" / "reproduce.py"), "pythonfmu", "--library", str(library),
                           "--runs", "3"], capture_output=True, text=True, cwd=tmp_path, timeout=900)
    assert proc.returncode == 0 and "3/3 clean exits" in proc.stdout, proc.stdout + proc.stderr[-2000:]


def test_upstream_folder_carries_the_exit_fix_patches_unchanged():
    """docs/upstream/fix/ holds the same bytes as the patches the build applies (no drifting copy)."""
    assert (UPSTREAM / "fix" / "pythonfmu-exit-crash.patch").read_bytes() == \
        (wrapper.FMI2.patches / "0002-exit-crash.patch").read_bytes()
    assert (UPSTREAM / "fix" / "pythonfmu3-exit-crash.patch").read_bytes() == \
        (wrapper.FMI3.patches / "0001-exit-crash.patch").read_bytes()
    for patch in (UPSTREAM / "fix").glob("*.patch"):
        assert "MIT License" in patch.read_text()


# --------------------------------------------------------------------------- the stock call path
STEP_SCRIPT = r"""
import json, math, os, sys, zipfile, tempfile
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
fmu, library, stock = sys.argv[1], sys.argv[2], sys.argv[3] == "stock"
unzip = tempfile.mkdtemp(prefix="stock_calls_")
with zipfile.ZipFile(fmu) as z:
    z.extractall(unzip)
if library != "-":
    with open(library, "rb") as src, open(os.path.join(unzip, "binaries", "linux64", "KneeModel.so"), "wb") as dst:
        dst.write(src.read())
md = read_model_description(fmu)
vr = {v.name: v.valueReference for v in md.modelVariables}
outs = sorted(v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real")
s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="KneeModel", instanceName="stock_calls")
s.instantiate()
s.setupExperiment(startTime=0.0)
s.enterInitializationMode()
s.exitInitializationMode()
rows = []
for k in range(12):
    s.setReal([vr["knee.flexion"], vr["quadriceps.force"]], [math.radians(3.0 * (k + 1)), 150.0 + 10.0 * k])
    s.doStep(k * 1e-3, 1e-3)
    rows.append(s.getReal([vr[n] for n in outs]))
    rows.append(s.getReal([vr[outs[0]]]))            # one reference at a time too
s.terminate()
s.freeInstance()
print(json.dumps(rows))
sys.stdout.flush()
if stock:
    os._exit(0)  # pythonfmu 0.7.0's stock library may abort at a normal exit (docs/fmu_exit.md); this test is about the calls
"""


def _step(fmu: Path, library: str, stock: bool, cwd: Path) -> list:
    proc = subprocess.run([sys.executable, "-c", STEP_SCRIPT, str(fmu), library, "stock" if stock else "patched"],
                          capture_output=True, text=True, cwd=cwd, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.integration
@linux_x86_64
def test_knee_fmu_gives_the_same_outputs_through_the_stock_call_path(knee_fmu_path, tmp_path):
    """KneeModel.fmu with pythonfmu's own library (the stock get_real/set_real calls, no `_fmi2_reals` reads, no
    reused tuples: what a Windows host gets) gives the outputs of the shipped patched library, value for value;
    so does the library without the optional speed patches (0001-0003) where a toolchain is available."""
    import pythonfmu
    stock = Path(pythonfmu.__file__).parent / "resources" / "binaries" / "linux64" / "libpythonfmu-export.so"
    assert stock.is_file()
    patched = _step(knee_fmu_path, "-", stock=False, cwd=tmp_path)
    assert len(patched) == 24 and all(math.isfinite(v) for row in patched for v in row)
    assert _step(knee_fmu_path, str(stock), stock=True, cwd=tmp_path) == patched
    if working_toolchain() is None:
        library = wrapper.build_patched_wrapper(sdist_cache(tmp_path / "cache", wrapper.STOCK_CALLS), source=wrapper.STOCK_CALLS)
        assert _step(knee_fmu_path, str(library), stock=False, cwd=tmp_path) == patched

