"""``njit`` for the test oracles: knee_fmu's content-keyed kernel cache, keyed on this folder and on the knee_fmu package.

:func:`knee_fmu.core.jit.njit` keys a function's cached kernels on every .py file of the function's top-level package.
For the oracles that package is ``tests``: any edit of any test file gave the oracle a new cache folder (its complex
kernels recompiled, 30-60 s), while an edit of knee_fmu, whose kernels the oracle calls and numba links into the
oracle's own compiled code, did not (numba's cache does not see a callee's change). Here the folder is named after the
knee_fmu package's cache folder (its content hash) and the content of the .py files of tests/oracle/, so the oracle
recompiles exactly when either changes. Same cache root, switches and pruning as knee_fmu.core.jit.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

import numba

import knee_fmu
from knee_fmu.core import jit

__all__ = ["njit", "oracle_cache_dir"]

HERE = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=None)
def oracle_cache_dir() -> Path:
    """``<cache root>/tests-oracle-<sha256 of knee_fmu's cache folder name and of every .py file here>`` (20 hex)."""
    package = Path(knee_fmu.__file__).resolve().parent
    digest = hashlib.sha256(jit.package_cache_dir(package, package.name).name.encode() + b"\0")
    for path in sorted(HERE.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return jit.cache_root() / f"tests-oracle-{digest.hexdigest()[:20]}"


if jit._CacheLocator is not None:
    class OracleCacheLocator(jit.ContentKeyedCacheLocator):
        """knee_fmu's content-keyed locator with the oracle's folder."""

        @classmethod
        def from_function(cls, py_func, py_file):
            if not os.path.exists(py_file):
                return None
            path = oracle_cache_dir()
            self = cls(py_func, py_file, path)
            jit._mark_used(str(path))
            try:
                self.ensure_cache_path()
            except OSError:  # not writable: numba then compiles in each process
                return None
            return self

    class _OracleImpl(jit.CompileResultCacheImpl):
        _locator_classes = [OracleCacheLocator]

    class OracleFunctionCache(jit.FunctionCache):
        _impl_class = _OracleImpl


def njit(*args, **kwargs):
    """``numba.njit`` (``@njit`` or ``@njit(**options)``, no signatures) with the oracle's cache folder."""
    if "cache" in kwargs or (args and not callable(args[0])):
        raise TypeError("tests.oracle.jit.njit takes no signatures and decides caching itself")

    def decorate(func):
        dispatcher = numba.njit(**kwargs)(func)
        if jit.cache_enabled() and isinstance(dispatcher, numba.core.dispatcher.Dispatcher):
            try:
                dispatcher._cache = OracleFunctionCache(dispatcher.py_func)
            except RuntimeError:  # "no locator available": the cache folder cannot be created or written
                pass
        return dispatcher
    return decorate(args[0]) if args else decorate
