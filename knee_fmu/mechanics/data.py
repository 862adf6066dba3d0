"""The solve's own data beside the constant model: ``(m, d)`` as MuJoCo's mjModel / mjData.

``m`` (model.Packed) holds parameters only and is shared by every user of one model; ``d`` (:class:`Data`) is owned by
one solve sequence (a :class:`knee_fmu.solve.state.KneeState`, one call of the Python API) and holds what the kernels write:

- the contact kernels' candidate-face cache (mechanics.contact ``candidates``) and the rims' candidate blocks
  (mechanics.meniscus ``rim_candidates``): scratch, results never depend on them;
- the mobile menisci's displacement along their planes (mechanics.meniscus ``mobile_solve``): the inner solve's last
  solution and the next one's start. It is state: results depend on it to the inner solve's tolerance, so it is part
  of the FMU state (KneeState keeps it in its history vector and passes a view of it).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

N_MEN_REF = 20        # mechanics.meniscus.N_MEN_REF (this module imports no kernels)


class Data(NamedTuple):
    cand: np.ndarray            # (n_face,) int64, candidate faces: medial from 0, lateral from n_medial
    cand_ref: np.ndarray        # (2, 32) the pose bound of each compartment's candidates (mechanics.contact CAND_*)
    cand_data: np.ndarray       # (n_face, 6) centre (femur frame), area and (height field) key and distance of each candidate
    cell_slope: np.ndarray      # (2, nx - 1, nz - 1) bound of each height-field cell's slope (m/m; computed on first use)
    men_shift: np.ndarray       # (2, 2) m, each mobile meniscus's displacement (tibia x, z) along its plane: the last solution
    men_cand: np.ndarray        # (2, n_face) int64, each rim's candidate faces (mechanics.meniscus.rim_candidates)
    men_key: np.ndarray         # (2, n_face) m, their clearance keys (mechanics.meniscus.rim_gap)
    men_ref: np.ndarray         # (2, N_MEN_REF) the pose of each rim's candidates (mechanics.meniscus MR_*)


_DATA_TYPE = []


def make_data(m, men_shift=None) -> Data:
    """Fresh data for the packed model m: an empty candidate cache, the menisci at ``men_shift`` ((2, 2) m, tibia x, z;
    None: at rest, zeros). A given men_shift array that is C-contiguous float64 is used as it is (not copied): the
    kernels update it in place."""
    n_face = m.face_area.shape[0]
    if men_shift is None:
        men_shift = np.zeros((2, 2))
    elif not (isinstance(men_shift, np.ndarray) and men_shift.dtype == np.float64 and men_shift.shape == (2, 2)
              and men_shift.flags.c_contiguous):
        raise TypeError("men_shift: must be a C-contiguous (2, 2) float64 array")
    n_rim = n_face if m.men_on != 0 else 0
    d = Data(np.zeros(n_face, np.int64), np.zeros((2, 32)), np.zeros((n_face, 6)), np.zeros(m.surf_h.shape[:3]), men_shift,
             np.zeros((2, n_rim), np.int64), np.zeros((2, n_rim)), np.zeros((2, N_MEN_REF)))
    if not _DATA_TYPE:          # every Data is built here, of one type: typed once
        _check_data_type(d)
    return d


def _check_data_type(d):
    """One numba type for every Data (as model.packed._check_packed_type): typed once, not at every kernel call."""
    import numba
    from numba.core import types
    from numba.extending import typeof_impl

    ty = types.BaseTuple.from_types([numba.typeof(x) for x in d], Data)
    if not _DATA_TYPE:
        _DATA_TYPE.append(ty)
        typeof_impl.register(Data)(lambda val, c: _DATA_TYPE[0])
    elif ty != _DATA_TYPE[0]:
        raise TypeError(f"kernel data has numba type {ty}, expected {_DATA_TYPE[0]}")
