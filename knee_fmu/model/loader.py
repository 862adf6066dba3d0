"""Knee model parameters: load a model data file, validate it, freeze it.

The model is immutable (a frozen dataclass of numpy arrays, SI units,
radians). Everything that changes per solve lives in the solver's state and
results, never here.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..core.constants import BODIES, COMPARTMENTS, LIGAMENT_NAMES, PATELLAR_TENDON
from ..mechanics.meniscus import (
    MEN_CX,
    MEN_CZ,
    MEN_DCX,
    MEN_DCZ,
    MEN_HEIGHT,
    MEN_K,
    MEN_KAPPA,
    MEN_KH,
    MEN_RIN,
    MEN_SLACK,
    MEN_SLOPE,
    MEN_WIDTH,
    N_BLK_COLS,
    N_MEN_GEOM,
    face_blocks,
)
from . import geometry

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: accepted (min, max) of the parameters KneeModel.with_overrides takes (kg, N/m3, N/strain, m)
PARAMETER_LIMITS = {"body_mass": (1.0, 500.0), "cartilage_stiffness": (1e8, 1e14),
                    "stiffness": (0.0, 1e6), "slack_length": (1e-3, 0.5)}

__all__ = ["BODIES", "COMPARTMENTS", "KneeModel", "LIGAMENT_NAMES", "ModelValidationError", "PARAMETER_LIMITS", "PATELLAR_TENDON",
           "Packed", "default_model_path", "load_model", "pack"]


class ModelValidationError(ValueError):
    """A model file failed validation; ``problems`` lists every issue found."""

    def __init__(self, source, problems):
        self.source = str(source)
        self.problems = list(problems)
        lines = "\n  - ".join(self.problems)
        super().__init__(f"invalid knee model {self.source}:\n  - {lines}")


def shown(value) -> str:
    """A value as a user writes it in a TOML file: ``nan``, ``1.5``, ``[100, -10]``, ``"text"`` (never ``np.float64(nan)``)."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(shown(v) for v in value) + "]"
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))           # nan, inf, -5.0, 1e-05: as TOML writes them
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {shown(v)}" for k, v in value.items()) + "}"
    return repr(value)


def default_model_path() -> Path:
    """Path of the bundled default model data file."""
    here = Path(__file__).resolve().parents[1]   # the knee_fmu package folder
    for candidate in (here / "models" / "default_knee.toml", here.parent / "models" / "default_knee.toml"):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError("bundled model file default_knee.toml not found next to the knee_fmu package")


@dataclass(frozen=True)
class KneeModel:
    """Immutable knee model (SI units, radians; frames as in the README).

    Arrays are per element type: ``lig_*`` have one row per bundle in
    ``ligament_names`` order; ``face_*`` one row per femoral surface face.
    """

    source: str
    name: str
    body_mass: float                       # kg
    flexion_range: tuple                   # (min, max) rad
    knee_centre: np.ndarray                # (3,) tibia origin in femur frame at full extension, m
    # femoral articular surface, femur frame
    face_centre: np.ndarray                # (n_face, 3) m
    face_area: np.ndarray                  # (n_face,) m2
    face_compartment: np.ndarray           # (n_face,) 0 medial, 1 lateral
    mesh_vertices: np.ndarray              # (n_vert, 3) m
    mesh_faces: np.ndarray                 # (n_face, 3) int
    # tibial plateau planes in the tibia frame: normal . x = offset
    plane_normal: np.ndarray               # (2, 3) unit, superior
    plane_offset: np.ndarray               # (2,) m
    cartilage_stiffness: float             # N/m3
    # ligament bundles
    ligament_names: tuple
    lig_origin_body: np.ndarray            # (n_lig,) index into BODIES
    lig_origin: np.ndarray                 # (n_lig, 3) m, in the origin body frame
    lig_insertion_body: np.ndarray         # (n_lig,)
    lig_insertion: np.ndarray              # (n_lig, 3) m
    ligament_stiffness: np.ndarray         # (n_lig,) N per unit strain
    ligament_slack_length: np.ndarray      # (n_lig,) m
    lig_transition_strain: np.ndarray      # (n_lig,)
    lig_wrap: np.ndarray                   # (n_lig,) index into wrap spheres or -1
    wrap_centre: np.ndarray                # (n_wrap, 3) femur frame, m
    wrap_radius: np.ndarray                # (n_wrap,) m
    # patellar path and quadriceps
    patella_path_centre: np.ndarray        # (2,) femur frame x, y of the path circle, m
    patella_path_radius: float             # m
    patella_tilt_ratio: float              # patellar tilt per radian of pole travel
    patella_lateral: float                 # m
    patella_range: tuple                   # (min, max) m
    quad_patella_point: np.ndarray         # (3,) patella frame
    quad_femur_point: np.ndarray           # (3,) femur frame
    quadriceps_tone: float                 # N
    reference_strain: dict = field(default_factory=dict)
    # tibial articular surface for the contact law: "planes" (the plateau planes above) or "height_field"
    tibia_surface: str = "planes"
    surface_source: str = ""               # height-field file (provenance inside it)
    surface_origin: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))      # (2, 2) m, grid (x0, z0) per compartment, tibia frame
    surface_spacing: float = 1.0           # m, grid step (both axes)
    surface_height: np.ndarray = field(default_factory=lambda: np.zeros((2, 1, 1)))   # (2, nx, nz) m, tibia-frame y; NaN = no surface
    # meniscal rims on the tibial planes (mechanics.meniscus): "none", "rim" or "mobile"; geometry (2, N_MEN_GEOM) per compartment
    meniscus: str = "none"
    meniscus_geometry: np.ndarray = field(default_factory=lambda: np.zeros((2, N_MEN_GEOM)))

    @property
    def n_faces(self) -> int:
        return len(self.face_area)

    @property
    def n_medial_faces(self) -> int:
        """Faces are grouped: the first n_medial_faces are medial, the rest lateral."""
        return int(np.searchsorted(self.face_compartment, 1))

    def ligament_index(self, name: str) -> int:
        """Index of a bundle; a bad name raises KeyError listing the valid ones."""
        try:
            return self.ligament_names.index(name)
        except ValueError:
            raise KeyError(f"unknown ligament {name!r}; valid names: {list(self.ligament_names)}") from None

    def with_overrides(self, body_mass=None, cartilage_stiffness=None, stiffness=None, slack_length=None):
        """A copy with some parameters replaced (SI units); values are validated."""
        problems = []
        changes = {}
        if body_mass is not None:
            lo, hi = PARAMETER_LIMITS["body_mass"]
            if not (math.isfinite(body_mass) and lo <= body_mass <= hi):
                problems.append(f"body_mass = {shown(body_mass)}: must be in [{lo:g}, {hi:g}] kg")
            changes["body_mass"] = float(body_mass)
        if cartilage_stiffness is not None:
            lo, hi = PARAMETER_LIMITS["cartilage_stiffness"]
            if not (math.isfinite(cartilage_stiffness) and lo <= cartilage_stiffness <= hi):
                problems.append(f"cartilage_stiffness = {shown(cartilage_stiffness)}: must be in [{lo:g}, {hi:g}] N/m3")
            changes["cartilage_stiffness"] = float(cartilage_stiffness)
        for label, values, attr, lo, hi, unit in (
            ("stiffness", stiffness, "ligament_stiffness", *PARAMETER_LIMITS["stiffness"], "N/strain"),
            ("slack_length", slack_length, "ligament_slack_length", *PARAMETER_LIMITS["slack_length"], "m"),
        ):
            if not values:
                continue
            arr = getattr(self, attr).copy()
            for name, value in values.items():
                if name not in self.ligament_names:
                    problems.append(f"ligament {name!r}: unknown; valid names: {list(self.ligament_names)}")
                    continue
                if not (math.isfinite(value) and lo <= value <= hi):
                    problems.append(f"ligament.{name}.{label} = {shown(value)}: must be in [{lo}, {hi}] {unit}")
                    continue
                arr[self.ligament_names.index(name)] = float(value)
            changes[attr] = arr
        if problems:
            raise ModelValidationError(self.source + " (overrides)", problems)
        return dataclasses.replace(self, **changes)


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
    cached = model.__dict__.get("_packed")
    if cached is None:
        cells, bound = surface_cells(model.surface_origin, model.surface_spacing, model.surface_height)
        if model.meniscus == "none":
            order, blocks = np.zeros(0, np.int64), np.zeros((0, N_BLK_COLS))
        else:
            order, blocks = face_blocks(model.face_centre, model.face_compartment)

        def arr(x, dtype=float):
            return np.array(x, dtype=dtype, order="C", copy=True)       # contiguous, writable: one numba type

        cached = Packed(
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
        _check_packed_type(cached)
        object.__setattr__(model, "_packed", cached)
    return cached


_PACKED_TYPE = []

#: the allowed values of tibia_surface.kind (Packed.surf_kind is the index)
TIBIA_SURFACES = ("planes", "height_field")
#: the allowed values of meniscus.kind (Packed.men_on is the index)
MENISCUS_KINDS = ("none", "rim", "mobile")


def _node_slope(h, axis):
    """Per-node slope of the grid h (nx, nz) along axis (per grid step): central differences, one-sided at the edge of
    the data (NaN nodes), 0 for an isolated node, NaN at NaN nodes."""
    h = np.moveaxis(h, axis, 0)
    out = np.full(h.shape, np.nan)
    for i in range(h.shape[0]):
        here = h[i]
        prev = h[i - 1] if i > 0 else np.full_like(here, np.nan)
        nxt = h[i + 1] if i + 1 < h.shape[0] else np.full_like(here, np.nan)
        central, fwd, back = 0.5 * (nxt - prev), nxt - here, here - prev
        out[i] = np.where(np.isfinite(central), central, np.where(np.isfinite(fwd), fwd, np.where(np.isfinite(back), back, 0.0)))
        out[i][~np.isfinite(here)] = np.nan
    return np.moveaxis(out, 0, axis)


def surface_nodes(height):
    """(2, nx, nz, 4) Hermite node data of the height field (2, nx, nz) (m): height and its x, z and cross slopes per
    grid step (finite differences), the bicubic cells of mechanics.contact.surface_height."""
    out = np.zeros(height.shape + (4,))
    for ci in range(height.shape[0]):
        hx = _node_slope(height[ci], 0)
        out[ci, ..., 0], out[ci, ..., 1], out[ci, ..., 2] = height[ci], hx, _node_slope(height[ci], 1)
        out[ci, ..., 3] = _node_slope(hx, 1)
    return out


# Hermite basis (value at 0, value at 1, slope at 0, slope at 1) in the power basis 1, u, u^2, u^3 (columns)
_HERMITE = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [-3.0, 3.0, -2.0, -1.0], [2.0, -2.0, 1.0, 1.0]])


def surface_cells(origin, spacing, height):
    """The compiled kernels' form of the height field (2, nx, nz) (tibia frame, m), bicubic Hermite through the nodes.

    Returns cells (2, nx - 1, nz - 1, 17): per cell the power coefficients c[4 i + j] of h = sum c_ij u^i w^j (m; local
    u along x, w along z, in [0, 1]; NaN for a cell with a NaN node) and the cell's largest height (m, from its Bezier
    control net, which bounds it; -inf without data); and bound (2, 5): per compartment the least-squares plane
    y = a + b x + c z of the nodes (a, b, c), the largest height of the surface above it (m) and the plane's normal
    cosine 1 / sqrt(1 + b^2 + c^2) (a plane-only model, no nodes: zeros and cosine 1)."""
    n_c, nx, nz = height.shape
    cells = np.full((n_c, max(nx - 1, 1), max(nz - 1, 1), 17), np.nan)
    cells[..., 16] = -np.inf
    bound = np.zeros((2, 5))
    bound[:, 4] = 1.0
    nodes = surface_nodes(height)
    third = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])
    for ci in range(n_c):
        ix, iz = np.nonzero(np.isfinite(height[ci]))
        if len(ix) < 3:
            continue
        x, z, y = origin[ci, 0] + ix * spacing, origin[ci, 1] + iz * spacing, height[ci][ix, iz]
        a, b, c = np.linalg.lstsq(np.column_stack([np.ones_like(x), x, z]), y, rcond=None)[0]
        top = -np.inf
        for i in range(nx - 1):
            for k in range(nz - 1):
                n = nodes[ci, i:i + 2, k:k + 2]
                if not np.all(np.isfinite(n[..., 0])):
                    continue
                g = np.array([[n[0, 0, 0], n[0, 1, 0], n[0, 0, 2], n[0, 1, 2]], [n[1, 0, 0], n[1, 1, 0], n[1, 0, 2], n[1, 1, 2]],
                              [n[0, 0, 1], n[0, 1, 1], n[0, 0, 3], n[0, 1, 3]], [n[1, 0, 1], n[1, 1, 1], n[1, 0, 3], n[1, 1, 3]]])
                coef = _HERMITE @ g @ _HERMITE.T
                # Bezier control net: corner value +/- slope / 3 (+/- cross / 9), at u, w in {0, 1/3, 2/3, 1}
                su, du = np.array([0.0, 1.0, -1.0, 0.0]) / 3.0, np.array([0, 0, 1, 1])
                net = (g[du][:, du] + su[:, None] * g[2 + du][:, du] + su[None, :] * g[du][:, 2 + du]
                       + su[:, None] * su[None, :] * g[2 + du][:, 2 + du])
                cells[ci, i, k, :16] = coef.ravel()
                cells[ci, i, k, 16] = net.max()
                xc, zc = origin[ci, 0] + (i + third) * spacing, origin[ci, 1] + (k + third) * spacing
                top = max(top, float(np.max(net - (a + b * xc[:, None] + c * zc[None, :]))))
        bound[ci] = a, b, c, top, 1.0 / math.sqrt(1.0 + b * b + c * c)
    return cells, bound


def _harmonic_fill(h, iterations=3000):
    """h (nx, nz) with its NaN nodes replaced by a discrete harmonic extension of the others (Jacobi iterations from the
    least-squares plane, free edges: each node the mean of its existing neighbours): continuous, no cliff at the data edge."""
    known = np.isfinite(h)
    ix, iz = np.nonzero(known)
    a, b, c = np.linalg.lstsq(np.column_stack([np.ones(len(ix)), ix, iz]), h[known], rcond=None)[0]
    gx, gz = np.meshgrid(np.arange(h.shape[0]), np.arange(h.shape[1]), indexing="ij")
    out = np.where(known, h, a + b * gx + c * gz)
    count = np.zeros(h.shape)
    count[1:] += 1
    count[:-1] += 1
    count[:, 1:] += 1
    count[:, :-1] += 1
    for _ in range(iterations):
        acc = np.zeros(h.shape)
        acc[1:] += out[:-1]
        acc[:-1] += out[1:]
        acc[:, 1:] += out[:, :-1]
        acc[:, :-1] += out[:, 1:]
        out = np.where(known, h, acc / count)
    return out


def _load_height_field(path, gap, extend, face_centre_T, face_comp, problems):
    """The tibial height field of a .npz file (COMPARTMENTS_x, _z, _height, spacing; tibia frame, m), moved rigidly along
    the tibial y so that the femoral face centres face_centre_T (tibia frame at full extension) just touch it (+ gap, m).
    With extend > 0 (m) each compartment's grid is padded by that much on every side and every node without data is
    filled by a harmonic extension of the data (no cliff where the cartilage data ends, which stalls Newton).

    Returns (origin (2, 2), spacing, height (2, nx, nz)) or None with the problems appended."""
    try:
        data = np.load(path, allow_pickle=False)
        spacing = float(data["spacing"])
        grids = [(np.asarray(data[f"{side}_x"], float), np.asarray(data[f"{side}_z"], float), np.asarray(data[f"{side}_height"], float))
                 for side in COMPARTMENTS]
    except Exception as exc:  # a broken file is a model error, reported with the rest
        problems.append(f"tibia_surface.source = {str(path)!r}: cannot read the height field ({exc})")
        return None
    if not (math.isfinite(spacing) and 1e-4 <= spacing <= 5e-3):
        problems.append(f"tibia_surface.source = {str(path)!r}: spacing = {shown(spacing)} m must be in [0.0001, 0.005] m")
        return None
    pad = int(round(extend / spacing))
    for ci, (x, z, h) in enumerate(grids):
        if h.shape != (len(x), len(z)) or not np.allclose(np.diff(x), spacing) or not np.allclose(np.diff(z), spacing):
            problems.append(f"tibia_surface.source = {str(path)!r}: {COMPARTMENTS[ci]} grid must be regular with step spacing "
                            f"and height of shape (len(x), len(z))")
            return None
        if np.count_nonzero(np.isfinite(h)) < 3:
            problems.append(f"tibia_surface.source = {str(path)!r}: {COMPARTMENTS[ci]} height field has fewer than 3 nodes with data")
            return None
        if pad > 0:
            h = _harmonic_fill(np.pad(h, pad, constant_values=np.nan))
            grids[ci] = (x[0] - pad * spacing + spacing * np.arange(h.shape[0]), z[0] - pad * spacing + spacing * np.arange(h.shape[1]), h)
    nx, nz = max(g[2].shape[0] for g in grids), max(g[2].shape[1] for g in grids)
    height = np.full((2, nx, nz), np.nan)
    origin = np.zeros((2, 2))
    for ci, (x, z, h) in enumerate(grids):
        height[ci, :h.shape[0], :h.shape[1]] = h
        origin[ci] = x[0], z[0]
    # vertical depth h(x, z) - y of every face centre on the contact law's own surface; the shift makes its maximum = gap
    from ..mechanics.contact import surface_heights  # local import: compiled on first use

    hv = surface_heights(surface_cells(origin, spacing, height)[0], origin, spacing, np.asarray(face_comp, np.int64),
                         np.ascontiguousarray(face_centre_T[:, [0, 2]]))
    depth = np.where(np.isfinite(hv), hv - face_centre_T[:, 1], -np.inf)
    if not np.isfinite(depth).any():
        problems.append(f"tibia_surface.source = {str(path)!r}: no femoral face lies over the height field")
        return None
    return origin, spacing, height - (depth.max() - gap)


#: [meniscus.<compartment>] keys: (name, lo, hi, unit); SI units, angles in degrees where the key ends in _deg
_MENISCUS_KEYS = (("inner_radius", 0.002, 0.03, "m"), ("inner_radius_ml", 0.002, 0.03, "m"), ("slope_deg", 1.0, 60.0, "deg"),
                  ("height", 0.001, 0.012, "m"), ("transition", 2e-4, 0.005, "m"))


def _read_meniscus(r, data):
    """The [meniscus] table: kind ("none", "rim" or "mobile": also horn_stiffness, horn_slack), and per compartment a dict
    of the rim's numbers (SI, radians), with the problems appended to the reader. Returns (kind, {compartment: dict} or None)."""
    t = data.get("meniscus", {})
    if not isinstance(t, dict):
        r.problems.append(f"meniscus = {shown(t)}: must be a table (kind, stiffness, [meniscus.medial], [meniscus.lateral])")
        return "none", None
    kind = t.get("kind", "none")
    if kind not in MENISCUS_KINDS:
        r.problems.append(f"meniscus.kind = {kind!r}: must be one of {list(MENISCUS_KINDS)}")
        return "none", None
    if kind == "none":
        return kind, None
    k_default = r.get(t, "stiffness", "meniscus", lo=1e7, hi=1e12, unit="N/m3")
    rows = {}
    for side in COMPARTMENTS:
        c = r.table(t, side, "meniscus.")
        p = f"meniscus.{side}"
        row = {key: r.get(c, key, p, lo=lo, hi=hi, unit=unit) for key, lo, hi, unit in _MENISCUS_KEYS}
        row["stiffness"] = r.get(c, "stiffness", p, lo=1e7, hi=1e12, unit="N/m3") if "stiffness" in c else k_default
        off = r.get(c, "centre_offset", p, kind=list, lo=-0.02, hi=0.02, unit="m", length=2) if "centre_offset" in c else np.zeros(2)
        travel = r.get(c, "travel_per_90deg", p, kind=list, lo=-0.03, hi=0.03, unit="m", length=2) if "travel_per_90deg" in c \
            else np.zeros(2)
        row["centre_offset"], row["travel"] = off, travel
        if kind == "mobile":    # the horns of a mobile meniscus (mechanics.meniscus.horn_energy)
            row["horn_stiffness"] = r.get(c, "horn_stiffness", p, lo=1e3, hi=1e7, unit="N/m")
            row["horn_slack"] = r.get(c, "horn_slack", p, lo=0.0, hi=0.01, unit="m")
        if all(v is not None for v in row.values()):
            s, w, h = math.tan(math.radians(row["slope_deg"])), row["transition"], row["height"]
            if h < s * w:
                r.problems.append(f"{p}.height = {shown(h)} m: must be at least transition x tan(slope) = {s * w:.5f} m "
                                  f"(the rim's rounded foot and top, transition = {shown(w)} m, slope_deg = {shown(row['slope_deg'])})")
            row["slope"] = s
        rows[side] = row
    return kind, rows


def _meniscus_geometry(rows, normals, centres_T, face_comp):
    """Packed.men_geom (2, N_MEN_GEOM) from the [meniscus] numbers: each rim centred at its compartment's lowest femoral
    face at full extension (where the plane touches the femur; tibia frame x, z) plus centre_offset, moving by travel per
    90 deg of flexion."""
    geom = np.zeros((2, N_MEN_GEOM))
    for ci, side in enumerate(COMPARTMENTS):
        row = rows[side]
        sel = np.nonzero(face_comp == ci)[0]
        low = sel[int(np.argmin(centres_T[sel] @ normals[ci]))]
        geom[ci, MEN_CX] = centres_T[low, 0] + row["centre_offset"][0]
        geom[ci, MEN_CZ] = centres_T[low, 2] + row["centre_offset"][1]
        geom[ci, MEN_DCX], geom[ci, MEN_DCZ] = np.asarray(row["travel"]) / (0.5 * math.pi)
        geom[ci, MEN_RIN] = row["inner_radius"]
        geom[ci, MEN_KAPPA] = row["inner_radius"] / row["inner_radius_ml"]
        geom[ci, MEN_WIDTH] = row["transition"]
        geom[ci, MEN_SLOPE] = row["slope"]
        geom[ci, MEN_HEIGHT] = row["height"]
        geom[ci, MEN_K] = row["stiffness"]
        geom[ci, MEN_KH], geom[ci, MEN_SLACK] = row.get("horn_stiffness", 0.0), row.get("horn_slack", 0.0)
    return geom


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


class _Reader:
    """Collects every problem of a model file instead of stopping at the first."""

    def __init__(self, source):
        self.source = source
        self.problems = []

    def get(self, table, key, path, kind=float, lo=None, hi=None, unit="", default=None, length=None):
        if key not in table:
            if default is not None:
                return default
            self.problems.append(f"{path}.{key}: missing")
            return None
        value = raw = table[key]
        where = f"{path}.{key}"
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                self.problems.append(f"{where} = {shown(value)}: must be a finite number" + (f" in {unit}" if unit else ""))
                return None
            value = float(value)
            if (lo is not None and value < lo) or (hi is not None and value > hi):
                self.problems.append(f"{where} = {shown(raw)}: must be in [{lo:g}, {hi:g}]" + (f" {unit}" if unit else ""))
                return None
            return value
        if kind is list:
            ok = isinstance(value, list) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
            if not ok or (length is not None and len(value) != length):
                n = f"{length} " if length is not None else ""
                self.problems.append(f"{where} = {shown(value)}: must be a list of {n}finite numbers" + (f" ({unit})" if unit else ""))
                return None
            arr = np.array(value, dtype=float)
            if (lo is not None and arr.min() < lo) or (hi is not None and arr.max() > hi):
                self.problems.append(f"{where} = {shown(value)}: entries must be in [{lo:g}, {hi:g}]" + (f" {unit}" if unit else ""))
                return None
            return arr
        if kind is str:
            if not isinstance(value, str):
                self.problems.append(f"{where} = {shown(value)}: must be a string")
                return None
            return value
        raise TypeError(kind)

    def table(self, data, key, path=""):
        value = data.get(key)
        if not isinstance(value, dict):
            self.problems.append(f"{path}{key}: missing table")
            return {}
        return value


# top-level tables of a model file (a misspelt one, e.g. [menisucs], is refused rather than silently ignored)
MODEL_TABLES = frozenset({"model", "frames", "femur_surface", "tibial_plateaus", "tibia_surface", "contact", "meniscus",
                          "wrap_sphere", "ligament_defaults", "ligament", "patella", "quadriceps"})


#: every key a model file may hold, per table (``[]``: an array of tables); a key not listed is refused and named with
#: the nearest valid name (a misspelt ``stifness`` would otherwise be ignored and its default used silently)
_CONDYLE_KEYS = ("centre", "sagittal_radius_distal", "sagittal_radius_slope", "frontal_radius", "phi_range_deg", "half_width")
_RIM_KEYS = tuple(k for k, *_ in _MENISCUS_KEYS) + ("stiffness", "centre_offset", "travel_per_90deg", "horn_stiffness", "horn_slack")
MODEL_KEYS = {
    "model": ("name", "body_mass", "flexion_range_deg", "side"),
    "frames": ("knee_centre",),
    "femur_surface": ("source", "mesh_edge", "stl_origin", "medial", "lateral"),
    "femur_surface.medial": _CONDYLE_KEYS, "femur_surface.lateral": _CONDYLE_KEYS,
    "tibial_plateaus": ("gap", "medial", "lateral"),
    "tibial_plateaus.medial": ("posterior_slope_deg", "side_slope_deg"),
    "tibial_plateaus.lateral": ("posterior_slope_deg", "side_slope_deg"),
    "tibia_surface": ("kind", "source", "gap", "extend"),
    "contact": ("cartilage_stiffness",),
    "meniscus": ("kind", "stiffness", "medial", "lateral"),
    "meniscus.medial": _RIM_KEYS, "meniscus.lateral": _RIM_KEYS,
    "wrap_sphere[]": ("name", "body", "centre", "radius"),
    "ligament_defaults": ("transition_strain",),
    "ligament[]": ("name", "origin", "insertion", "stiffness", "transition_strain", "slack_length", "reference_strain", "wrap"),
    "ligament[].origin": ("body", "point"), "ligament[].insertion": ("body", "point"),
    "patella": ("path_centre", "path_radius", "tilt_ratio", "lateral", "position_range"),
    "quadriceps": ("patella_point", "femur_point", "tone"),
}


def _nearest(name, valid):
    import difflib

    near = difflib.get_close_matches(name, valid, n=1, cutoff=0.6)
    return f"did you mean {near[0]!r}?" if near else f"valid keys: {', '.join(valid)}"


def unknown_key_problems(data) -> list:
    """One problem per key of ``data`` (a parsed model file) that :data:`MODEL_KEYS` does not list, with the nearest valid
    name; table paths as a user reads them (``ligament[3] (pACL).stifness``)."""
    problems = []

    def walk(table, schema_path, shown_path):
        valid = MODEL_KEYS.get(schema_path)
        if valid is None or not isinstance(table, dict):
            return
        for key, value in table.items():
            if key not in valid:
                problems.append(f"{shown_path}.{key}: unknown key; {_nearest(key, valid)}")
                continue
            sub = f"{schema_path}.{key}"
            if isinstance(value, dict):
                walk(value, sub, f"{shown_path}.{key}")
            elif isinstance(value, list) and f"{sub}[]" in MODEL_KEYS:
                pass

    for top, value in data.items():
        if top not in MODEL_TABLES:
            continue
        if isinstance(value, list) and f"{top}[]" in MODEL_KEYS:
            for i, item in enumerate(value):
                label = f"{top}[{i}]" + (f" ({item['name']})" if isinstance(item, dict) and isinstance(item.get("name"), str) else "")
                walk(item, f"{top}[]", label)
        else:
            walk(value, top, top)
    return problems


#: flexion (deg) the validation battery solves at: passive flexion from 0 and the laxity tests up to 90 deg
BATTERY_FLEXION_DEG = (0.0, 90.0)


def check_battery_range(model):
    """Raise ModelValidationError unless the model's flexion range covers the battery's (:data:`BATTERY_FLEXION_DEG`)."""
    lo, hi = (float(np.degrees(v)) for v in model.flexion_range)
    need_lo, need_hi = BATTERY_FLEXION_DEG
    if lo > need_lo + 1e-9 or hi < need_hi - 1e-9:
        raise ModelValidationError(model.source, [
            f"model.flexion_range_deg = [{lo:.6g}, {hi:.6g}]: the validation battery solves from {need_lo:g} to "
            f"{need_hi:g} deg (passive flexion, laxity tests at 0, 15, ..., 90 deg); widen the range to cover "
            f"[{need_lo:g}, {need_hi:g}] to run validate, calibrate or sensitivity"])


# Longer than 80 lines: one pass over the model file's tables in the file's order, every problem collected with its field
# and allowed range before one ModelValidationError; the checks themselves live in _Reader and the per-table helpers
# (_read_meniscus, _load_height_field, _meniscus_geometry). Splitting it by table waits for the Packed rework under way.
def load_model(path=None, femur_surface=None) -> KneeModel:
    """Load and validate a knee model data file (TOML).

    Args:
        path: model file; None = the bundled default.
        femur_surface: optional STL path replacing the file's femoral surface.
    Raises:
        ModelValidationError: naming the file, each bad field and its allowed range.
        FileNotFoundError: the file does not exist.
    """
    path = Path(path) if path is not None else default_model_path()
    if not path.is_file():
        raise FileNotFoundError(f"knee model file {path} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ModelValidationError(path, [f"not valid TOML: {exc}"]) from None
    r = _Reader(path)
    unknown = sorted(set(data) - MODEL_TABLES)
    if unknown:
        r.problems.append(f"unknown table(s) {', '.join(unknown)}: a model file has only {', '.join(sorted(MODEL_TABLES))}"
                          + "".join(f" ({u}: {_nearest(u, sorted(MODEL_TABLES))})" for u in unknown))
    r.problems += unknown_key_problems(data)

    model_t = r.table(data, "model")
    body_mass = r.get(model_t, "body_mass", "model", lo=1.0, hi=500.0, unit="kg")
    flex_range = r.get(model_t, "flexion_range_deg", "model", kind=list, lo=-30.0, hi=160.0, unit="deg", length=2)
    if flex_range is not None and not (flex_range[0] <= 0.0 < flex_range[1]):
        r.problems.append(f"model.flexion_range_deg = {shown(model_t['flexion_range_deg'])}: must be [min, max] with min <= 0 < max deg "
                          "(min first; full extension, 0 deg, is the reference pose)")
        flex_range = None
    if model_t.get("side", "right") != "right":
        r.problems.append(f"model.side = {model_t.get('side')!r}: only 'right' is supported")
    frames = r.table(data, "frames")
    knee_centre = r.get(frames, "knee_centre", "frames", kind=list, lo=-2.0, hi=2.0, unit="m", length=3)

    # femoral surface
    fs = r.table(data, "femur_surface")
    source = femur_surface if femur_surface is not None else fs.get("source", "parametric")
    mesh = None
    if source == "parametric":
        condyles = {}
        for side in COMPARTMENTS:
            t = r.table(fs, side, "femur_surface.")
            p = f"femur_surface.{side}"
            condyles[side] = dict(
                centre=r.get(t, "centre", p, kind=list, lo=-2.0, hi=2.0, unit="m", length=3),
                sagittal_radius_distal=r.get(t, "sagittal_radius_distal", p, lo=0.005, hi=0.1, unit="m"),
                sagittal_radius_slope=r.get(t, "sagittal_radius_slope", p, lo=-0.05, hi=0.05, unit="m/rad"),
                frontal_radius=r.get(t, "frontal_radius", p, lo=0.003, hi=0.1, unit="m"),
                phi_range=r.get(t, "phi_range_deg", p, kind=list, lo=-90.0, hi=180.0, unit="deg", length=2),
                half_width=r.get(t, "half_width", p, lo=0.002, hi=0.05, unit="m"),
            )
        edge = r.get(fs, "mesh_edge", "femur_surface", lo=2e-4, hi=5e-3, unit="m")
        if not r.problems:
            for c in condyles.values():
                c["phi_range"] = np.radians(c["phi_range"])
                if c["half_width"] >= c["frontal_radius"]:
                    r.problems.append("femur_surface: half_width must be smaller than frontal_radius")
            if not r.problems:
                mesh = geometry.condyle_mesh(condyles, edge)
    else:
        stl_path = Path(source)
        if not stl_path.is_absolute() and femur_surface is None:
            stl_path = path.parent / stl_path
        stl_origin = r.get(fs, "stl_origin", "femur_surface", kind=list, lo=-2.0, hi=2.0, unit="m", length=3)
        if not stl_path.is_file():
            r.problems.append(f"femur_surface.source = {str(source)!r}: STL file not found")
        elif stl_origin is not None:
            try:
                mesh = geometry.load_stl(stl_path, stl_origin)
            except Exception as exc:  # a broken STL is a model error, reported with the rest
                r.problems.append(f"femur_surface.source = {str(source)!r}: cannot read STL ({exc})")

    # plateaus
    tp = r.table(data, "tibial_plateaus")
    gap = r.get(tp, "gap", "tibial_plateaus", lo=-0.01, hi=0.01, unit="m", default=0.0)
    slopes = {}
    for side in COMPARTMENTS:
        t = r.table(tp, side, "tibial_plateaus.")
        p = f"tibial_plateaus.{side}"
        slopes[side] = (
            r.get(t, "posterior_slope_deg", p, lo=-20.0, hi=20.0, unit="deg"),
            r.get(t, "side_slope_deg", p, lo=-20.0, hi=20.0, unit="deg"),
        )
    ts = data.get("tibia_surface", {})
    if not isinstance(ts, dict):
        r.problems.append(f"tibia_surface = {shown(ts)}: must be a table (kind, source, gap)")
        ts = {}
    surface_kind = ts.get("kind", "planes")
    if surface_kind not in TIBIA_SURFACES:
        r.problems.append(f"tibia_surface.kind = {surface_kind!r}: must be one of {list(TIBIA_SURFACES)}")
    surface_gap = r.get(ts, "gap", "tibia_surface", lo=-0.01, hi=0.01, unit="m", default=0.0)
    surface_extend = r.get(ts, "extend", "tibia_surface", lo=0.0, hi=0.03, unit="m", default=0.0)
    surface_path = None
    if surface_kind == "height_field":
        src = r.get(ts, "source", "tibia_surface", kind=str)
        if src is not None:
            surface_path = Path(src) if Path(src).is_absolute() else path.parent / src
            if not surface_path.is_file():
                r.problems.append(f"tibia_surface.source = {src!r}: height-field file {surface_path} not found")
    contact_t = r.table(data, "contact")
    k_cart = r.get(contact_t, "cartilage_stiffness", "contact", lo=1e8, hi=1e14, unit="N/m3")
    meniscus_kind, meniscus_rows = _read_meniscus(r, data)

    # wrap spheres
    wrap_names, wrap_centre, wrap_radius = [], [], []
    for i, w in enumerate(data.get("wrap_sphere", [])):
        p = f"wrap_sphere[{i}]"
        wrap_names.append(r.get(w, "name", p, kind=str))
        if w.get("body", "femur") != "femur":
            r.problems.append(f"{p}.body = {w.get('body')!r}: wrap spheres are fixed to the femur")
        wrap_centre.append(r.get(w, "centre", p, kind=list, lo=-2.0, hi=2.0, unit="m", length=3))
        wrap_radius.append(r.get(w, "radius", p, lo=1e-3, hi=0.1, unit="m"))

    # ligaments
    defaults = data.get("ligament_defaults", {})
    e_t_default = r.get(defaults, "transition_strain", "ligament_defaults", lo=1e-3, hi=0.2, default=0.03)
    ligs = data.get("ligament", [])
    by_name = {}
    for i, lig in enumerate(ligs):
        name = lig.get("name")
        if name not in LIGAMENT_NAMES:
            r.problems.append(f"ligament[{i}].name = {name!r}: must be one of {list(LIGAMENT_NAMES)}")
            continue
        if name in by_name:
            r.problems.append(f"ligament[{i}].name = {name!r}: duplicate bundle")
        p = f"ligament.{name}"
        ends = []
        for end in ("origin", "insertion"):
            e = lig.get(end)
            if not isinstance(e, dict) or e.get("body") not in BODIES:
                r.problems.append(f"{p}.{end}: needs body (one of {list(BODIES)}) and point [x, y, z] in m")
                ends.append((None, None))
                continue
            ends.append((BODIES.index(e["body"]), r.get(e, "point", f"{p}.{end}", kind=list, lo=-2.0, hi=2.0, unit="m", length=3)))
        entry = dict(
            ends=ends,
            stiffness=r.get(lig, "stiffness", p, lo=0.0, hi=1e6, unit="N/strain"),
            transition_strain=r.get(lig, "transition_strain", p, lo=1e-3, hi=0.2, default=e_t_default),
            wrap=-1,
        )
        if ("slack_length" in lig) == ("reference_strain" in lig):
            r.problems.append(f"{p}: give exactly one of slack_length (m) or reference_strain (1)")
        elif "slack_length" in lig:
            entry["slack_length"] = r.get(lig, "slack_length", p, lo=1e-3, hi=0.5, unit="m")
        else:
            entry["reference_strain"] = r.get(lig, "reference_strain", p, lo=-0.5, hi=0.5, unit="(strain)")
        if "wrap" in lig:
            if lig["wrap"] not in wrap_names:
                r.problems.append(f"{p}.wrap = {lig['wrap']!r}: unknown wrap sphere; defined: {wrap_names}")
            else:
                entry["wrap"] = wrap_names.index(lig["wrap"])
        if ends[0][0] is not None and ends[1][0] is not None:
            pair = {BODIES[ends[0][0]], BODIES[ends[1][0]]}
            allowed = ({"femur", "tibia"}, {"patella", "tibia"})
            if pair not in allowed:
                r.problems.append(f"{p}: bundles connect femur-tibia or patella-tibia, not {sorted(pair)}")
        by_name[name] = entry
    missing = [n for n in LIGAMENT_NAMES if n not in by_name]
    if missing:
        r.problems.append(f"ligament: bundles missing: {missing} (all 18 are required)")

    pat = r.table(data, "patella")
    pat_centre = r.get(pat, "path_centre", "patella", kind=list, lo=-2.0, hi=2.0, unit="m", length=2)
    pat_radius = r.get(pat, "path_radius", "patella", lo=0.02, hi=0.15, unit="m")
    pat_ratio = r.get(pat, "tilt_ratio", "patella", lo=0.0, hi=2.0)
    pat_lat = r.get(pat, "lateral", "patella", lo=-0.1, hi=0.1, unit="m")
    pat_range = r.get(pat, "position_range", "patella", kind=list, lo=-2.0, hi=2.0, unit="m", length=2)
    quad = r.table(data, "quadriceps")
    quad_p = r.get(quad, "patella_point", "quadriceps", kind=list, lo=-0.2, hi=0.2, unit="m", length=3)
    quad_f = r.get(quad, "femur_point", "quadriceps", kind=list, lo=-2.0, hi=2.0, unit="m", length=3)
    tone = r.get(quad, "tone", "quadriceps", lo=0.0, hi=2000.0, unit="N")

    if pat_range is not None and pat_centre is not None and pat_radius is not None:
        if pat_range[0] >= pat_range[1] or pat_range[0] < pat_centre[1] - pat_radius or pat_range[1] > pat_centre[1] + pat_radius:
            r.problems.append(f"patella.position_range = {pat_range.tolist()}: must be increasing and within "
                              f"path_centre.y +/- path_radius = [{pat_centre[1] - pat_radius:.4f}, {pat_centre[1] + pat_radius:.4f}] m")
    if r.problems:
        raise ModelValidationError(path, r.problems)

    # group faces by compartment (medial first) so that contact works on contiguous blocks
    order = np.argsort(mesh.face_compartment, kind="stable")
    mesh = geometry.SurfaceMesh(mesh.vertices, mesh.faces[order], mesh.face_centre[order], mesh.face_area[order],
                                mesh.face_compartment[order])
    # plateau planes through the lowest femoral point of each compartment at full extension
    centres_T = mesh.face_centre - knee_centre
    normals, offsets = [], []
    for ci, side in enumerate(COMPARTMENTS):
        posterior, side_slope = np.radians(slopes[side])
        # height h(x, z) = tan(posterior)*x + sign*tan(side)*z; medial descends towards -z
        sign = 1.0 if side == "medial" else -1.0
        n = np.array([-math.tan(posterior), 1.0, -sign * math.tan(side_slope)])
        n /= np.linalg.norm(n)
        sel = mesh.face_compartment == ci
        if not sel.any():
            raise ModelValidationError(path, [f"femur_surface: no faces in the {side} compartment"])
        normals.append(n)
        offsets.append(float(np.min(centres_T[sel] @ n)) - gap)

    surface = {}
    if surface_kind == "height_field":
        grid = _load_height_field(surface_path, surface_gap, surface_extend, centres_T, mesh.face_compartment, r.problems)
        if grid is None:
            raise ModelValidationError(path, r.problems)
        surface = dict(tibia_surface=surface_kind, surface_source=str(surface_path), surface_origin=grid[0],
                       surface_spacing=grid[1], surface_height=grid[2])
    if meniscus_kind in ("rim", "mobile"):
        surface.update(meniscus=meniscus_kind, meniscus_geometry=_meniscus_geometry(meniscus_rows, normals, centres_T, mesh.face_compartment))

    names = LIGAMENT_NAMES
    lig_origin_body = np.array([by_name[n]["ends"][0][0] for n in names])
    lig_origin = np.array([by_name[n]["ends"][0][1] for n in names])
    lig_ins_body = np.array([by_name[n]["ends"][1][0] for n in names])
    lig_ins = np.array([by_name[n]["ends"][1][1] for n in names])
    wrap_idx = np.array([by_name[n]["wrap"] for n in names])
    wrap_centre = np.array(wrap_centre).reshape(-1, 3)
    wrap_radius = np.array(wrap_radius, dtype=float)

    model = KneeModel(
        source=str(path), name=str(model_t.get("name", path.stem)), body_mass=body_mass,
        flexion_range=tuple(np.radians(flex_range)), knee_centre=knee_centre,
        face_centre=mesh.face_centre, face_area=mesh.face_area, face_compartment=mesh.face_compartment,
        mesh_vertices=mesh.vertices, mesh_faces=mesh.faces,
        plane_normal=np.array(normals), plane_offset=np.array(offsets), cartilage_stiffness=k_cart,
        ligament_names=names, lig_origin_body=lig_origin_body, lig_origin=lig_origin,
        lig_insertion_body=lig_ins_body, lig_insertion=lig_ins,
        ligament_stiffness=np.array([by_name[n]["stiffness"] for n in names]),
        ligament_slack_length=np.zeros(len(names)),
        lig_transition_strain=np.array([by_name[n]["transition_strain"] for n in names]),
        lig_wrap=wrap_idx, wrap_centre=wrap_centre, wrap_radius=wrap_radius,
        patella_path_centre=pat_centre, patella_path_radius=pat_radius, patella_tilt_ratio=pat_ratio,
        patella_lateral=pat_lat,
        patella_range=tuple(pat_range), quad_patella_point=quad_p, quad_femur_point=quad_f,
        quadriceps_tone=tone,
        reference_strain={n: by_name[n]["reference_strain"] for n in names if "reference_strain" in by_name[n]},
        **surface,
    )
    # slack lengths from reference strains at the reference pose (all coordinates zero)
    from .bundle_paths import packed_bundle_lengths, packed_wrap_clearance, reference_pose  # below this module: no import cycle

    # a wrapped bundle's end must lie outside its sphere (the path has no tangent from inside);
    # checked at the reference pose, where the reference strains define the slack lengths
    clearance = packed_wrap_clearance(pack(model), model.lig_wrap, reference_pose(model))
    for b, n in enumerate(names):
        w = wrap_idx[b]
        for end, gap in zip(("origin", "insertion"), clearance[b]):
            if w >= 0 and not gap > 0.0:
                d = 1e3 * (gap + wrap_radius[w])
                r.problems.append(
                    f"wrap_sphere[{w}].radius = {shown(wrap_radius[w])} m ({wrap_names[w]!r}, radius {1e3 * wrap_radius[w]:.1f} mm): "
                    f"ligament.{n}.{end} lies {d:.1f} mm from its centre, inside the sphere, at the reference pose "
                    f"(all coordinates zero, patella mid-range); wrapped bundle ends must lie outside it (radius < {d:.1f} mm)")
    if r.problems:
        raise ModelValidationError(path, r.problems)
    ref_len = packed_bundle_lengths(pack(model), reference_pose(model))
    slack = np.array([
        by_name[n]["slack_length"] if "slack_length" in by_name[n]
        else ref_len[i] / (1.0 + by_name[n]["reference_strain"]) for i, n in enumerate(names)])
    return dataclasses.replace(model, ligament_slack_length=slack)
