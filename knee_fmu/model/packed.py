"""The packed model: :class:`Packed`, the struct of arrays the compiled kernels (:mod:`knee_fmu.mechanics`) take first
(``m``), and :func:`pack`, which builds it once per frozen model (SI units, frames as in :class:`~knee_fmu.model.loader.KneeModel`)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..mechanics.meniscus import N_BLK_COLS, face_blocks
from .schema import MENISCUS_KINDS, TIBIA_SURFACES
from .surfaces import surface_cells


# The model as the compiled kernels see it (knee_fmu.mechanics): contiguous arrays and scalars, SI units,
# frames as in KneeModel. A new model parameter = a KneeModel field, its line in load_model, a field here
# and its line in pack().
class Packed(NamedTuple):
    knee_centre: np.ndarray     # (3,) m, tibia origin at full extension, femur frame
    face_centre: np.ndarray     # (n_face, 3) m, femur frame, medial faces first
    face_area: np.ndarray       # (n_face,) m2
    face_comp: np.ndarray       # (n_face,) int64, 0 medial, 1 lateral
    n_medial: int               # faces [0, n_medial) are medial
    plane_normal: np.ndarray    # (2, 3) plateau normals, tibia frame
    plane_offset: np.ndarray    # (2,) m, plane n . x = offset, tibia frame
    k_cart: float               # N/m3, elastic-foundation stiffness
    lig_ob: np.ndarray          # (n_lig,) int64, origin body (constants.BODIES index)
    lig_o: np.ndarray           # (n_lig, 3) m, origin in its body frame
    lig_ib: np.ndarray          # (n_lig,) int64, insertion body
    lig_i: np.ndarray           # (n_lig, 3) m, insertion in its body frame
    lig_k: np.ndarray           # (n_lig,) N per unit strain
    lig_l0: np.ndarray          # (n_lig,) m, slack length
    lig_et: np.ndarray          # (n_lig,) transition strain
    lig_wrap: np.ndarray        # (n_lig,) int64, wrap sphere index or -1
    wrap_c: np.ndarray          # (n_wrap, 3) m, femur frame
    wrap_r: np.ndarray          # (n_wrap,) m
    pat_c: np.ndarray           # (2,) m, patellar path circle centre (femur x, y)
    pat_r: float                # m, path radius
    pat_ratio: float            # patellar tilt per radian of pole travel
    pat_lat: float              # m, patella z
    quad_p: np.ndarray          # (3,) m, vastii attachment, patella frame
    quad_f: np.ndarray          # (3,) m, vastii line-of-action point, femur frame
    surf_kind: int              # 0 plateau planes, 1 height field (TIBIA_SURFACES index)
    surf_origin: np.ndarray     # (2, 2) m, height-field grid origin (x0, z0) per compartment, tibia frame
    surf_step: float            # m, grid step
    surf_h: np.ndarray          # (2, nx - 1, nz - 1, 17) bicubic cells of the height y(x, z): 16 power coefficients (NaN: no data), max height
    surf_bound: np.ndarray      # (2, 5) per compartment mean plane y = a + b x + c z (a, b, c), max surface height above it (m), normal cosine
    men_on: int                 # 0 no menisci, 1 meniscal rims (MENISCUS_KINDS index)
    men_geom: np.ndarray        # (2, N_MEN_GEOM) rim geometry and stiffness per compartment (mechanics.meniscus columns)
    men_order: np.ndarray       # (n_face,) int64 face indices in culling-block order (empty without menisci)
    men_block: np.ndarray       # (n_block, N_BLK_COLS) culling blocks: run of men_order, femur-frame bounding sphere, compartment
    # parameters only: what the kernels write (candidate-face cache, mobile menisci) is the solve's mechanics.data.Data


def pack(model) -> Packed:
    """The model as one packed structure for the compiled kernels (cached on the frozen model; a replaced
    model packs anew). Kernels take it first, ``m``, and the solve's own data second (mechanics.data.Data, ``d``), as
    MuJoCo's ``(m, d)``; the kernels never write ``m``. Build a Packed only here."""
    return cached_on_model(model, "_packed", _pack)


def cached_on_model(model, name, make):
    """``make(model)``, computed once per model and kept on the frozen model under ``name`` (a replaced model computes
    it anew): for what follows from the parameters alone (the packed model, a solve's first guess, the data pool)."""
    value = model.__dict__.get(name)
    if value is None:
        value = make(model)
        object.__setattr__(model, name, value)
    return value


def _pack(model) -> Packed:
    cells, bound = _derived("cells", surface_cells, model.surface_origin, model.surface_spacing, model.surface_height)
    if model.meniscus == "none":
        order, blocks = np.zeros(0, np.int64), np.zeros((0, N_BLK_COLS))
    else:
        order, blocks = _derived("blocks", face_blocks, model.face_centre, model.face_compartment)

    def arr(x, dtype=float):
        return np.array(x, dtype=dtype, order="C", copy=True)       # contiguous, writable: one numba type

    packed = Packed(
        arr(model.knee_centre), arr(model.face_centre), arr(model.face_area),
        arr(model.face_compartment, np.int64), int(model.n_medial_faces), arr(model.plane_normal),
        arr(model.plane_offset), float(model.cartilage_stiffness),
        arr(model.lig_origin_body, np.int64), arr(model.lig_origin),
        arr(model.lig_insertion_body, np.int64), arr(model.lig_insertion),
        arr(model.ligament_stiffness), arr(model.ligament_slack_length),
        arr(model.lig_transition_strain), arr(model.lig_wrap, np.int64),
        arr(np.reshape(model.wrap_centre, (-1, 3))), arr(model.wrap_radius),
        arr(model.patella_path_centre), float(model.patella_path_radius), float(model.patella_tilt_ratio),
        float(model.patella_lateral), arr(model.quad_patella_point), arr(model.quad_femur_point),
        TIBIA_SURFACES.index(model.tibia_surface), arr(model.surface_origin), float(model.surface_spacing),
        arr(cells), arr(bound), MENISCUS_KINDS.index(model.meniscus), arr(model.meniscus_geometry),
        arr(order, np.int64), arr(blocks),
    )
    _check_packed_type(packed)
    return packed


# The derived arrays (bicubic cells, culling blocks) of the geometry last packed, keyed by the geometry's bytes: models
# that differ in parameters only (dataclasses.replace in the studies and the calibration) share the geometry, whose
# derivation is a Python loop of up to half a second. Each pack gets its own copies.
_DERIVED: dict = {}
_DERIVED_SIZE = 8


def _derived(kind, derive, *args):
    """derive(*args) (a tuple of arrays), from the cache when the same kind was derived from equal arguments."""
    key = (kind,) + tuple((a.shape, a.dtype.str, a.tobytes()) if isinstance(a, np.ndarray) else
                          (np.shape(a), np.asarray(a).tobytes()) for a in args)
    hit = _DERIVED.get(key)
    if hit is None:
        hit = tuple(np.array(x, copy=True) for x in derive(*args))
        if len(_DERIVED) >= _DERIVED_SIZE:
            _DERIVED.pop(next(iter(_DERIVED)))
        _DERIVED[key] = hit
    return tuple(np.array(x, copy=True) for x in hit)


_PACKED_TYPE = []


def _check_packed_type(packed):
    """Give Packed one numba type, checked here for every packed model.

    numba would otherwise type the 24 fields of the argument at every kernel call from Python
    (tens of microseconds, more than a residual evaluation); pack() makes every field the same
    dtype, dimension and layout, so the type is computed once and the dispatcher is told it.
    """
    import numba
    from numba.core import types
    from numba.extending import typeof_impl

    ty = types.BaseTuple.from_types([numba.typeof(x) for x in packed], Packed)
    if not _PACKED_TYPE:
        _PACKED_TYPE.append(ty)
        typeof_impl.register(Packed)(lambda val, c: _PACKED_TYPE[0])
    elif ty != _PACKED_TYPE[0]:
        raise TypeError(f"packed model has numba type {ty}, expected {_PACKED_TYPE[0]}")
