"""The project's numba policy: ``njit``, a drop-in for ``numba.njit`` with a content-keyed persistent cache.

numba's own disk cache lives in ``__pycache__`` beside each source file, so an
FMU that every host extracts to a fresh temporary folder misses it and
recompiles its kernels in every process (18-40 s). Here compiled kernels are
cached under a user cache folder named after a hash of the *content* of the
package's source files (not their path, not their modification time)::

    <cache root>/knee_fmu/numba/<package name>-<hash of every .py file of the package>/

so every extraction of one FMU build, and every checkout of one tree, finds
the same cache. Any change to any module of the package gives a new folder
(numba itself would miss a change in a callee defined in another file).
``build_fmu.py`` warms the cache at build time, so the first process after a
build starts in about a second.

Cache root: ``$KNEE_FMU_CACHE_DIR``, else ``$NUMBA_CACHE_DIR``, else
``$XDG_CACHE_HOME`` (``~/.cache``; ``%LOCALAPPDATA%`` on Windows,
``~/Library/Caches`` on macOS). ``KNEE_FMU_NUMBA_CACHE=0`` turns caching off;
so does a cache folder that cannot be written (the kernels then compile in
each process, as plain ``numba.njit`` does). Each build or edit of the package
adds a folder (about 3 MB for KneeModel); folders not used for a week are
removed once more than ``KEEP`` exist.

Shipped kernels: ``build_fmu.py`` also copies the warmed cache folder into the
FMU (``resources/kernel_cache/<folder>/``, beside the bundled package). When a
process finds its cache folder without an index, it first copies those files
in, so the first process on another machine starts warm too, provided numba
accepts them there: numba keys every cached kernel on its version, the Python
version and the target CPU (name and features), and compiles anew on any
mismatch. ``KNEE_FMU_CACHE_SEED=0`` ignores shipped kernels.
"""

from __future__ import annotations

import functools
import hashlib
import os
import sys
from pathlib import Path

import numba

try:  # numba's cache machinery (numba >= 0.58 has both names)
    from numba.core.caching import CompileResultCacheImpl, FunctionCache, _CacheLocator
except ImportError:  # pragma: no cover - a numba without them: no persistent cache
    CompileResultCacheImpl = FunctionCache = _CacheLocator = None

__all__ = ["njit", "cache_root", "cache_dir", "package_cache_dir", "cache_enabled", "kernels_cached"]

SEED_FOLDER = "kernel_cache"  # beside the package folder (an FMU's resources/): kernels shipped by build_fmu.py
KEEP = 16                    # cache folders always kept (the most recently used)
MAX_IDLE = 7 * 24 * 3600.0   # s: older unused folders beyond KEEP are removed


def cache_root() -> Path:
    """Folder holding every knee_fmu numba cache (see the module docstring for the order of precedence)."""
    explicit = os.environ.get("KNEE_FMU_CACHE_DIR") or os.environ.get("NUMBA_CACHE_DIR")
    if explicit:
        return Path(explicit).expanduser() / "knee_fmu" / "numba"
    base = os.environ.get("XDG_CACHE_HOME")
    if not base:
        if sys.platform == "win32":
            base = os.environ.get("LOCALAPPDATA") or str(Path.home() / "AppData" / "Local")
        elif sys.platform == "darwin":
            base = str(Path.home() / "Library" / "Caches")
        else:
            base = str(Path.home() / ".cache")
    return Path(base).expanduser() / "knee_fmu" / "numba"


def cache_enabled() -> bool:
    """False when ``KNEE_FMU_NUMBA_CACHE`` is 0/false/no/off or numba lacks the cache machinery."""
    return _flag("KNEE_FMU_NUMBA_CACHE") and FunctionCache is not None


@functools.lru_cache(maxsize=None)
def _package_key(package_dir: str, package_name: str) -> str:
    """``<package name>-<sha256 of the relative path and bytes of every .py file below package_dir>`` (20 hex)."""
    digest = hashlib.sha256(package_name.encode())
    root = Path(package_dir)
    for path in sorted(root.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return f"{package_name}-{digest.hexdigest()[:20]}"


def _package_of(py_func):
    """(top-level package folder, package name) of a function's module, or None outside a package."""
    name = (getattr(py_func, "__module__", None) or "").split(".")[0]
    module = sys.modules.get(name)
    path = getattr(module, "__file__", None)
    if not name or path is None or Path(path).name != "__init__.py":
        return None
    return str(Path(path).resolve().parent), name


def cache_dir(py_func) -> Path | None:
    """The content-keyed cache folder of a function (None outside a package)."""
    found = _package_of(py_func)
    return None if found is None else cache_root() / _package_key(*found)


def package_cache_dir(package_dir: str | Path, package_name: str) -> Path:
    """The cache folder of every kernel of a package (folder, import name), as :func:`cache_dir` names it."""
    return cache_root() / _package_key(str(Path(package_dir).resolve()), package_name)


def kernels_cached() -> bool:
    """True when this tree's kernels are in the cache (its folder has a numba index, or kernels shipped beside the
    package will seed it): the first solve then loads them in about a second instead of compiling for about a minute."""
    if os.environ.get("NUMBA_DISABLE_JIT", "0").strip() == "1":
        return True                     # plain Python: nothing to compile
    if not cache_enabled():
        return False
    package = Path(__file__).resolve().parents[1]   # the knee_fmu package folder (this is knee_fmu/core/jit.py)
    folder = package_cache_dir(package, package.name)
    seed = package.parent / SEED_FOLDER / folder.name
    return any(folder.glob("*.nbi")) or (_flag("KNEE_FMU_CACHE_SEED") and any(seed.glob("*.nbi")))


def _flag(name: str) -> bool:
    return os.environ.get(name, "1").strip().lower() not in ("0", "false", "no", "off")


@functools.lru_cache(maxsize=None)
def _seed(path: str, package_dir: str):
    """Once per process and folder: copy shipped kernels (SEED_FOLDER beside the package) into an index-less cache folder."""
    target = Path(path)
    seed = Path(package_dir).parent / SEED_FOLDER / target.name
    if not _flag("KNEE_FMU_CACHE_SEED") or not seed.is_dir() or any(target.glob("*.nbi")):
        return
    import shutil
    import tempfile
    for src in sorted(seed.iterdir(), key=lambda p: p.suffix != ".nbc"):  # data before the index that names it
        if src.is_file() and src.suffix in (".nbi", ".nbc") and not (target / src.name).exists():
            try:
                fd, tmp = tempfile.mkstemp(dir=target, prefix=".seed-")
                os.close(fd)
                shutil.copyfile(src, tmp)
                os.replace(tmp, target / src.name)  # atomic: a concurrent process sees the whole file or none
            except OSError:
                return


@functools.lru_cache(maxsize=None)
def _mark_used(path: str):
    """Once per process and folder: record its use (mtime) and prune folders idle for MAX_IDLE beyond KEEP."""
    import shutil
    import time
    try:
        os.makedirs(path, exist_ok=True)
        os.utime(path)
        folders = sorted((p for p in Path(path).parent.iterdir() if p.is_dir()), key=lambda p: p.stat().st_mtime,
                         reverse=True)
        now = time.time()
        for old in folders[KEEP:]:
            if now - old.stat().st_mtime > MAX_IDLE:
                shutil.rmtree(old, ignore_errors=True)
    except OSError:  # a cache that cannot be tidied still works
        pass


if _CacheLocator is not None:
    class ContentKeyedCacheLocator(_CacheLocator):
        """numba cache locator: one folder per content hash of the function's package (see module docstring)."""

        def __init__(self, py_func, py_file, path: Path):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = str(path)

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            # the folder already names the content of every source file: nothing else may invalidate it
            return "content-keyed"

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            found = _package_of(py_func)
            if found is None or not os.path.exists(py_file):
                return None
            path = cache_root() / _package_key(*found)
            self = cls(py_func, py_file, path)
            _mark_used(str(path))
            try:
                self.ensure_cache_path()
            except OSError:  # not writable: numba then compiles in each process
                return None
            _seed(str(path), found[0])
            return self

    class _ContentKeyedImpl(CompileResultCacheImpl):
        _locator_classes = [ContentKeyedCacheLocator]

    class ContentKeyedFunctionCache(FunctionCache):
        """numba's FunctionCache with the content-keyed locator only."""
        _impl_class = _ContentKeyedImpl


def _attach_cache(dispatcher):
    """Give a compiled dispatcher the content-keyed cache; leaves it uncached if no cache folder is usable."""
    if not cache_enabled() or not isinstance(dispatcher, numba.core.dispatcher.Dispatcher):
        return dispatcher  # NUMBA_DISABLE_JIT=1 gives the plain Python function
    try:
        dispatcher._cache = ContentKeyedFunctionCache(dispatcher.py_func)
    except RuntimeError:  # "no locator available": the cache folder cannot be created or written
        pass
    return dispatcher


def njit(*args, **kwargs):
    """``numba.njit`` with the project's cache policy; ``@njit``, ``@njit(...)`` and ``@njit(signature(s))`` all work.

    ``cache=`` is decided here (the content-keyed cache above) and may not be passed. Explicit
    signatures are compiled (or loaded from the cache) at decoration time, as numba does.
    """
    if "cache" in kwargs:
        raise TypeError(f"knee_fmu.core.jit.njit decides caching itself; got cache={kwargs['cache']!r}")
    if len(args) == 1 and not kwargs and callable(args[0]) and not hasattr(args[0], "return_type"):
        return _attach_cache(numba.njit(args[0]))
    if len(args) > 1:
        raise TypeError(f"knee_fmu.core.jit.njit takes at most one positional argument (signature(s)); got {len(args)}")
    sigs = args[0] if args else None
    sigs = [] if sigs is None else list(sigs) if isinstance(sigs, (list, tuple)) else [sigs]

    def decorate(func):
        dispatcher = _attach_cache(numba.njit(**kwargs)(func))
        if sigs and isinstance(dispatcher, numba.core.dispatcher.Dispatcher):
            for sig in sigs:
                dispatcher.compile(sig)
            dispatcher.disable_compile()
        return dispatcher
    return decorate
