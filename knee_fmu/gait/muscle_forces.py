"""Muscle forces given by the user: an OpenSim Static Optimization or CMC force file (.sto) on a muscle set's lines.

:class:`GivenForces` maps the file's columns (gait2392 or Rajagopal 2016 names, see the aliases of
``models/muscles_gait2392.toml``) onto a :class:`.muscles.MuscleSet` and samples them over one gait cycle, so the
evaluator reads forces by cycle phase. Muscles of the set the file does not name pull 0 N; columns that name no
muscle of the set (reserve and residual actuators, other muscles) are ignored and listed in ``unused``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.errors import InputError
from .cycle import GaitDataError
from .opensim import read_mot

#: samples per cycle of the phase table
SAMPLES = 1000


class GivenForces:
    """Muscle forces (N) against cycle phase: table (SAMPLES + 1, n) over phase 0..1 for the n muscles of a set."""

    def __init__(self, table: np.ndarray, used: tuple, unused: tuple, source: str = ""):
        self.table = np.asarray(table, float)
        self.used, self.unused, self.source = used, unused, source
        self._out = np.zeros(self.table.shape[1])

    def at(self, phase: float) -> np.ndarray:
        """Forces (n,) N at cycle phase (wrapped into [0, 1)), linear between samples."""
        x = (phase % 1.0) * SAMPLES
        i = int(x)
        w = x - i
        np.multiply(self.table[i], 1.0 - w, out=self._out)
        self._out += w * self.table[i + 1]
        return self._out

    @classmethod
    def from_sto(cls, path, muscle_set, heel_strike: float, duration: float) -> "GivenForces":
        """Read an OpenSim force .sto; the cycle runs from heel_strike (s, the file's time) for duration (s).

        Raises InputError naming the file if it has no column of the set's muscles, a negative or non-finite force,
        or does not cover the cycle (within 2 % of its duration)."""
        try:
            data = read_mot(path)
        except (OSError, GaitDataError, ValueError) as exc:
            raise InputError(f"muscle_forces_file {path}: {exc}") from exc
        t = np.asarray(data["time"], float)
        idx, used, unused = {}, [], []
        for name in data:
            if name == "time":
                continue
            try:
                i = muscle_set.index(name)
            except ValueError:
                unused.append(name)
                continue
            idx[i] = name
            used.append(name)
        if not idx:
            raise InputError(f"muscle_forces_file {path}: no column names a muscle of {Path(muscle_set.source).name} "
                             f"(gait2392 names such as vas_lat_r, or Rajagopal names such as vaslat_r)")
        if not (duration > 0.0 and t[0] <= heel_strike + 0.02 * duration and t[-1] >= heel_strike + 0.98 * duration):
            raise InputError(f"muscle_forces_file {path}: time {t[0]:.3f}-{t[-1]:.3f} s does not cover the cycle "
                             f"{heel_strike:.3f}-{heel_strike + duration:.3f} s")
        phase = np.linspace(0.0, 1.0, SAMPLES + 1)
        tq = np.clip(heel_strike + phase * duration, t[0], t[-1])
        table = np.zeros((SAMPLES + 1, len(muscle_set.names)))
        for i, name in idx.items():
            f = np.asarray(data[name], float)
            if not np.all(np.isfinite(f)) or f.min() < -1e-6:
                raise InputError(f"muscle_forces_file {path}: column {name} must be finite forces >= 0 N")
            table[:, i] = np.interp(tq, t, f)
        return cls(table, tuple(used), tuple(unused), str(path))
