"""Ligament bundles (Python API): the Blankevoort law and the sphere wrap live in
:mod:`knee_fmu.mechanics.ligaments`; here are the model-level lengths and energies.
"""

from __future__ import annotations

import numpy as np

from .bundle_paths import packed_bundle_lengths, packed_wrap_clearance, reference_pose
from .mechanics import assembly as _asm
from .mechanics.data import make_data
from .mechanics.kinematics import FEMUR, PATELLA, TIBIA
from .mechanics.ligaments import blankevoort_energy, blankevoort_force, sphere_wrap
from .model import pack


def bundle_lengths(model, q):
    """Path lengths (m) of every bundle at coordinates q (7,) or (n, 7) (shape (n_lig,) or (n, n_lig))."""
    return packed_bundle_lengths(pack(model), q)


def reference_lengths(model):
    """Bundle path lengths (m) at :func:`reference_pose`.

    Patellar bundles are measured with the patella at the middle of its allowed range;
    they are normally given a slack length directly.
    """
    return bundle_lengths(model, reference_pose(model))


def wrap_clearance(model, q):
    """Distance (m) of each end (origin, insertion) of each bundle from its wrap sphere's surface, (n_lig, 2);
    negative inside the sphere, NaN for bundles that do not wrap."""
    return packed_wrap_clearance(pack(model), model.lig_wrap, q)


def potential_energy(model, q):
    """Total strain energy (J) of all bundles at coordinates q (7,)."""
    m = pack(model)
    return float(_asm.potential_energy(m, make_data(m), np.asarray(q, float), 0.0)[0])


__all__ = ["FEMUR", "PATELLA", "TIBIA", "blankevoort_energy", "blankevoort_force", "bundle_lengths", "potential_energy",
           "reference_lengths", "reference_pose", "sphere_wrap", "wrap_clearance"]
