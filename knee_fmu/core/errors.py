"""The project's error base class: the CLI catches it and prints its message without a traceback."""

from __future__ import annotations


class KneeFmuError(Exception):
    """Base of every error the package raises on purpose (bad input, bad file, no convergence)."""


class InputError(KneeFmuError, ValueError):
    """An input outside its allowed range; the message names the field, the value and the range."""
