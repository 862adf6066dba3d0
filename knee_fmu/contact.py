"""Tibiofemoral contact (Python API): per-compartment results; the elastic-foundation law is in
:mod:`knee_fmu.mechanics.contact`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .constants import COMPARTMENTS
from .mechanics import contact as _con
from .mechanics.assembly import CON_AREA, CON_COP_X, CON_COP_Z, CON_FACES, CON_FORCE, CON_MENISCUS, CON_PEAK
from .model import pack


@dataclass(frozen=True)
class CompartmentContact:
    force: float             # N, normal force on the tibia plateau (magnitude)
    cop: np.ndarray          # (3,) m, centre of pressure on the tibial surface, tibia frame (NaN without contact)
    area: float              # m2, loaded area
    peak_pressure: float     # Pa
    faces: int               # faces in contact
    meniscus_force: float = 0.0   # N, the meniscal rims' part of ``force`` (0 in a model without menisci)

    @property
    def mean_pressure(self) -> float:
        """Pa, force over loaded area (0 without contact)."""
        return self.force / self.area if self.area > 0 else 0.0


def compartments(record):
    """'medial'/'lateral' -> CompartmentContact from a contact record (2, N_CON_COLS)."""
    out = {}
    for ci, side in enumerate(COMPARTMENTS):
        f = record[ci, CON_FORCE]
        cop = record[ci, CON_COP_X:CON_COP_Z + 1] / f if f > 0 else np.full(3, np.nan)
        out[side] = CompartmentContact(float(f), cop, float(record[ci, CON_AREA]), float(record[ci, CON_PEAK]),
                                       int(record[ci, CON_FACES]), float(record[ci, CON_MENISCUS]))
    return out


def face_depths(model, q):
    """Penetration depth (m) of every femoral face centre below its tibial surface (plateau plane, or the height field
    along its local normal; -inf over no data) at coordinates q (7,)."""
    return _con.face_depths(pack(model), np.asarray(q, float))


__all__ = ["COMPARTMENTS", "CompartmentContact", "compartments", "face_depths"]
