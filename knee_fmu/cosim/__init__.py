"""A small reusable FMI 2.0 co-simulation master over fmpy's low-level API.

Modules: :mod:`.system` (the TOML system description and its validation
against the FMUs), :mod:`.runtime` (one FMU instance: raw FMI calls),
:mod:`.master` (stepping, ordering, iteration, Discard handling),
:mod:`.results` (recorded columns, CSV).  The knee/gait report is
:mod:`knee_fmu.report.cosim` (``write_gait_report``, ``gait_summary``, ``LITERATURE``), a layer above.
"""

from __future__ import annotations

from .master import CosimError, run_system
from .results import CosimResult, write_csv
from .system import (
    EXCHANGED_TYPES,
    ORDERINGS,
    Connection,
    FmuInfo,
    FmuSpec,
    SystemDescription,
    SystemDescriptionError,
    load_system,
    system_from_dict,
    validate_system,
)

__all__ = ["CosimError", "CosimResult", "Connection", "EXCHANGED_TYPES", "FmuInfo", "FmuSpec", "ORDERINGS",
           "SystemDescription", "SystemDescriptionError", "load_system", "run_system", "system_from_dict",
           "validate_system", "write_csv"]
