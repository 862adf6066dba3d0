"""Output folders that lose nothing: a command's results replace an ``--out`` folder only when the command succeeds.

Every folder a command writes carries a small marker file (:data:`MARKER`) naming the command and the options that
decide its results (its *run key*). Before any work, :func:`check_out` refuses an ``--out`` that

- holds another command's results, or the same command's results for other options ("another run"), unless
  ``overwrite`` (``--overwrite``) is given;
- holds files no knee-fmu command wrote (no marker) unless ``overwrite``; an empty folder is fine;
- is the current folder or one of its parents (replacing it would take the working folder with it).

:func:`staged` then writes into a temporary folder beside ``--out`` (``.<name>.partial-<pid>``) and swaps it in only
when the block finishes without an exception; a refused or failed run leaves the old folder byte for byte as it was.
Studies that resume (Monte Carlo, Sobol) work in place when ``--out`` holds their own run (the sample store is
append-only and checksummed; :class:`knee_fmu.studies.execution.SampleStore`), so an interrupted study still resumes.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path

from ..core.errors import InputError

MARKER = ".knee-fmu-run.json"


def _json_key(key):
    return json.loads(json.dumps(key, sort_keys=True, default=str))


def read_marker(path) -> dict | None:
    """The marker of folder ``path`` ({"command", "key"}), or None (no marker or unreadable)."""
    try:
        doc = json.loads((Path(path) / MARKER).read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def write_marker(path, command: str, key: dict):
    """Write the marker naming ``command`` and its run ``key`` into folder ``path``."""
    from ..core.constants import __version__

    doc = {"command": command, "key": _json_key(key), "knee_fmu_version": __version__}
    (Path(path) / MARKER).write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")


def _describe_key(key: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(key.items())) or "default options"


def _key_diff(old: dict, new: dict) -> str:
    keys = sorted(set(old) | set(new))
    diff = [f"{k}: {old.get(k)!r} there, {new.get(k)!r} now" for k in keys if old.get(k) != new.get(k)]
    return "; ".join(diff)


def check_out(path, command: str, key: dict, overwrite=False, option="--out", legacy_files=()) -> str:
    """Check ``--out`` before any work; returns ``"new"`` (absent or empty), ``"same"`` (this command's results for
    the same run key) or ``"replace"`` (other results, ``overwrite`` given). Raises InputError otherwise.

    ``legacy_files``: file names that identify this command's results in a folder written before markers existed
    (treated as ``"same"``).
    """
    p = Path(path)
    here = Path.cwd().resolve()
    target = p.resolve()
    if target == here or target in here.parents:
        raise InputError(f"{option} {path}: is the current folder or one of its parents; name a folder for the results")
    if not p.exists():
        return "new"
    if not p.is_dir():
        raise InputError(f"{option} {path}: exists and is not a folder")
    entries = [e for e in p.iterdir() if not e.name.startswith(".knee-fmu-write-check-")]
    if not entries:
        return "new"
    marker = read_marker(p)
    hint = f"give --overwrite to replace the folder (all of it) once this run succeeds, or another {option}"
    if marker is None:
        names = {e.name for e in entries}
        if legacy_files and names & set(legacy_files):
            return "same"
        shown = ", ".join(sorted(names)[:5]) + (", ..." if len(names) > 5 else "")
        if overwrite:
            return "replace"
        raise InputError(f"{option} {path}: holds files that knee-fmu {command} did not write ({shown}); {hint}")
    if marker.get("command") != command:
        if overwrite:
            return "replace"
        raise InputError(f"{option} {path}: holds the results of `knee-fmu {marker.get('command')}`; {hint}")
    old = marker.get("key") or {}
    if old != _json_key(key):
        if overwrite:
            return "replace"
        raise InputError(f"{option} {path}: holds the results of another `knee-fmu {command}` run "
                         f"({_key_diff(old, _json_key(key))}); {hint}")
    return "same"


@contextlib.contextmanager
def staged(path, command: str, key: dict):
    """Yield a temporary folder beside ``path``; on success write the marker and put it in place of ``path``
    (the old folder is removed only after the new one is in place). On any exception the temporary folder is
    removed and ``path`` is left untouched."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.parent / f".{p.name}.partial-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        yield tmp
        write_marker(tmp, command, key)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if p.exists():
        old = p.parent / f".{p.name}.old-{os.getpid()}"
        if old.exists():
            shutil.rmtree(old)
        os.replace(p, old)
    os.replace(tmp, p)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def in_place(path, command: str, key: dict):
    """Yield ``path`` itself (created if needed) and write its marker first: for studies resuming their own store."""
    p = Path(path)
    new = not p.exists()
    p.mkdir(parents=True, exist_ok=True)
    write_marker(p, command, key)
    try:
        yield p
    except Exception:
        if new and [e.name for e in p.iterdir()] == [MARKER]:   # refused before any result: leave no folder behind
            shutil.rmtree(p, ignore_errors=True)
        raise
