"""What every ``knee-fmu`` command shares, below :mod:`knee_fmu.cli.main` and :mod:`knee_fmu.cli.studies`: option checks
(in the units the user typed, before any work) and running a command with purposeful errors as ``knee-fmu: error: ...``
(exit status 2, no traceback)."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from ..core.errors import InputError, KneeFmuError

# ---------------------------------------------------------------------------
# option checks shared by the commands

def int_at_least(lo):
    """argparse ``type``: an integer >= lo (argparse reports a bad value as a usage error)."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < lo:
            raise argparse.ArgumentTypeError(f"{value} is not allowed: must be an integer >= {lo}")
        return value

    parse.__name__ = f"integer >= {lo}"
    return parse


def check_out_dir(path, option="--out"):
    """Raise InputError unless folder ``path`` exists or can be created and a file can be written in it.

    Checked before a command does any work; the check leaves nothing behind (folders it had to
    create for the test are removed again).
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{option} {path}: exists and is not a folder")
    created = []
    try:
        q = p.absolute()
        missing = []
        while not q.exists():
            missing.append(q)
            q = q.parent
        for d in reversed(missing):
            d.mkdir()
            created.append(d)
        with tempfile.NamedTemporaryFile(dir=p, prefix=".knee-fmu-write-check-"):
            pass
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot create this folder or write into it ({exc.strerror or exc})") from None
    finally:
        for d in reversed(created):
            try:
                d.rmdir()
            except OSError:
                pass


def check_staged_out_dir(path, option="--out"):
    """:func:`check_out_dir` for a folder written through a temporary folder beside it (knee_fmu.cli.outdir.staged): the
    folder, and when it exists already, its parent too."""
    check_out_dir(path, option)
    if Path(path).is_dir():
        parent = Path(path).absolute().parent
        try:
            with tempfile.NamedTemporaryFile(dir=parent, prefix=".knee-fmu-write-check-"):
                pass
        except OSError as exc:
            raise InputError(f"{option} {path}: cannot write beside this folder in {parent}, where its new contents are "
                             f"prepared ({exc.strerror or exc})") from None


def check_out_file(path, option):
    """Raise InputError unless ``path`` can be written as a file (its folder creatable and writable)."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{option} {path}: is a folder, expected a file name")
    check_out_dir(p.parent, option)


def check_in_file(path, option, what="file"):
    """Raise InputError naming the option unless ``path`` is an existing file."""
    if path is not None and not Path(path).is_file():
        raise InputError(f"{option} {path}: {what} not found" if not Path(path).is_dir() else f"{option} {path}: is a folder, expected a {what}")


def user_errors() -> tuple:
    """Exception types reported as ``knee-fmu: error: ...`` (exit status 2) instead of a traceback."""
    from ..model.schema import ModelValidationError
    from ..solve.equilibrium import EquilibriumError  # only imported once something failed

    return (KneeFmuError, ModelValidationError, EquilibriumError, ValueError, OSError)


def run_command(args) -> int:
    """Run ``args.func(args)``; a purposeful error prints its message to stderr and returns 2."""
    try:
        return args.func(args)
    except Exception as exc:
        if not isinstance(exc, user_errors()):
            raise
        print(f"knee-fmu: error: {exc}", file=sys.stderr)
        return 2
