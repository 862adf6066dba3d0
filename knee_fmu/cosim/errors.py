"""The system description's error, below both readers (:mod:`.system` for TOML, :mod:`.ssp` for SSP 1.0)."""

from __future__ import annotations

from ..core.errors import KneeFmuError


class SystemDescriptionError(KneeFmuError, ValueError):
    """The system description is invalid; ``problems`` lists every problem found."""

    def __init__(self, problems):
        self.problems = list(problems)
        super().__init__("invalid system description:\n- " + "\n- ".join(self.problems))
