"""Knee model parameters: load a model data file, validate it, freeze it.

The model is immutable (a frozen dataclass of numpy arrays, SI units,
radians). Everything that changes per solve lives in the solver's state and
results, never here. :func:`load_model` runs the steps in the file's order: the
tables read and checked (:mod:`.schema`, :mod:`.surfaces`, :mod:`.menisci`), the
surfaces placed, the model assembled and its slack lengths set (:mod:`.bundle_paths`).
``pack`` and ``ModelValidationError`` are re-exported from :mod:`.packed` and :mod:`.schema`.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.constants import BODIES, COMPARTMENTS, LIGAMENT_NAMES, PATELLAR_TENDON
from ..mechanics.meniscus import N_MEN_GEOM
from .menisci import meniscus_geometry, read_meniscus
from .packed import Packed, pack
from .schema import MODEL_TABLES, PARAMETER_LIMITS, ModelValidationError, Reader, nearest, shown, unknown_key_problems
from .surfaces import faces_by_compartment, load_height_field, plateau_planes, read_femur_surface, read_tibia

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["BODIES", "COMPARTMENTS", "KneeModel", "LIGAMENT_NAMES", "ModelValidationError", "PATELLAR_TENDON",
           "Packed", "default_model_path", "load_model", "pack"]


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



def load_model(path=None, femur_surface=None) -> KneeModel:
    """Load and validate a knee model data file (TOML).

    One pass over the model file's tables in the file's order, every problem collected with its field and allowed range
    (schema.Reader) before one ModelValidationError; then the surfaces are placed and the slack lengths set.

    Args:
        path: model file; None = the bundled default.
        femur_surface: optional STL path replacing the file's femoral surface.
    Raises:
        ModelValidationError: naming the file, each bad field and its allowed range.
        FileNotFoundError: the file does not exist.
    """
    path = Path(path) if path is not None else default_model_path()
    data, r = _read_file(path)
    fields = _read_model_table(r, data, path)
    mesh = read_femur_surface(r, r.table(data, "femur_surface"), path, femur_surface)
    tibia = read_tibia(r, data, path)
    fields["cartilage_stiffness"] = r.get(r.table(data, "contact"), "cartilage_stiffness", "contact", lo=1e8, hi=1e14, unit="N/m3")
    meniscus = read_meniscus(r, data)
    wraps = _read_wrap_spheres(r, data)
    by_name = _read_ligaments(r, data, wraps[0])
    fields.update(_read_patella(r, data))
    if r.problems:
        raise ModelValidationError(path, r.problems)
    fields.update(_surface_fields(path, r, faces_by_compartment(mesh), fields["knee_centre"], tibia, meniscus))
    model = _assemble(path, fields, wraps, by_name)
    return _with_slack_lengths(path, r, model, by_name, wraps[0])


def _read_file(path):
    """The parsed model file and a Reader holding the problems of its unknown tables and keys."""
    if not path.is_file():
        raise FileNotFoundError(f"knee model file {path} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ModelValidationError(path, [f"not valid TOML: {exc}"]) from None
    r = Reader(path)
    unknown = sorted(set(data) - MODEL_TABLES)
    if unknown:
        r.problems.append(f"unknown table(s) {', '.join(unknown)}: a model file has only {', '.join(sorted(MODEL_TABLES))}"
                          + "".join(f" ({u}: {nearest(u, sorted(MODEL_TABLES))})" for u in unknown))
    r.problems += unknown_key_problems(data)
    return data, r


def _read_model_table(r, data, path):
    """KneeModel fields of the [model] and [frames] tables: name (default: the file name's stem), body_mass (kg),
    flexion_range (deg here; None if invalid), knee_centre (m)."""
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
    return dict(name=str(model_t.get("name", path.stem)), body_mass=body_mass, flexion_range=flex_range, knee_centre=knee_centre)


def _read_wrap_spheres(r, data):
    """The [[wrap_sphere]] tables: (names, centres (femur frame, m), radii (m)) as lists in file order."""
    wrap_names, wrap_centre, wrap_radius = [], [], []
    for i, w in enumerate(data.get("wrap_sphere", [])):
        p = f"wrap_sphere[{i}]"
        wrap_names.append(r.get(w, "name", p, kind=str))
        if w.get("body", "femur") != "femur":
            r.problems.append(f"{p}.body = {w.get('body')!r}: wrap spheres are fixed to the femur")
        wrap_centre.append(r.get(w, "centre", p, kind=list, lo=-2.0, hi=2.0, unit="m", length=3))
        wrap_radius.append(r.get(w, "radius", p, lo=1e-3, hi=0.1, unit="m"))
    return wrap_names, wrap_centre, wrap_radius


def _read_ligaments(r, data, wrap_names):
    """The [[ligament]] tables (and [ligament_defaults]): {bundle name: dict of ends ((body index, point m) per end),
    stiffness (N/strain), transition_strain, wrap (sphere index or -1), and slack_length (m) or reference_strain}."""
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
    return by_name


def _read_patella(r, data):
    """KneeModel fields of the [patella] path (femur frame, m) and the [quadriceps] (points m, tone N)."""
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
    return dict(patella_path_centre=pat_centre, patella_path_radius=pat_radius, patella_tilt_ratio=pat_ratio, patella_lateral=pat_lat,
                patella_range=pat_range, quad_patella_point=quad_p, quad_femur_point=quad_f, quadriceps_tone=tone)


def _surface_fields(path, r, mesh, knee_centre, tibia, meniscus):
    """KneeModel fields of the articular surfaces: the femoral mesh (faces grouped by compartment), the plateau planes through
    the lowest femoral point of each compartment at full extension, the tibial height field and the meniscal rims."""
    centres_T = mesh.face_centre - knee_centre
    normals, offsets = plateau_planes(path, tibia["slopes"], tibia["gap"], centres_T, mesh.face_compartment)
    fields = dict(face_centre=mesh.face_centre, face_area=mesh.face_area, face_compartment=mesh.face_compartment,
                  mesh_vertices=mesh.vertices, mesh_faces=mesh.faces, plane_normal=np.array(normals), plane_offset=np.array(offsets))
    if tibia["kind"] == "height_field":
        grid = load_height_field(tibia["surface_path"], tibia["surface_gap"], tibia["surface_extend"], centres_T, mesh.face_compartment,
                                 r.problems)
        if grid is None:
            raise ModelValidationError(path, r.problems)
        fields.update(tibia_surface=tibia["kind"], surface_source=str(tibia["surface_path"]), surface_origin=grid[0],
                      surface_spacing=grid[1], surface_height=grid[2])
    meniscus_kind, meniscus_rows = meniscus
    if meniscus_kind in ("rim", "mobile"):
        fields.update(meniscus=meniscus_kind, meniscus_geometry=meniscus_geometry(meniscus_rows, normals, centres_T, mesh.face_compartment))
    return fields


def _assemble(path, fields, wraps, by_name):
    """The KneeModel of the validated fields, the bundles in LIGAMENT_NAMES order, slack lengths zero (set afterwards)."""
    names = LIGAMENT_NAMES
    _, wrap_centre, wrap_radius = wraps
    return KneeModel(
        source=str(path), name=fields.pop("name"),
        flexion_range=tuple(np.radians(fields.pop("flexion_range"))), patella_range=tuple(fields.pop("patella_range")),
        ligament_names=names,
        lig_origin_body=np.array([by_name[n]["ends"][0][0] for n in names]),
        lig_origin=np.array([by_name[n]["ends"][0][1] for n in names]),
        lig_insertion_body=np.array([by_name[n]["ends"][1][0] for n in names]),
        lig_insertion=np.array([by_name[n]["ends"][1][1] for n in names]),
        ligament_stiffness=np.array([by_name[n]["stiffness"] for n in names]),
        ligament_slack_length=np.zeros(len(names)),
        lig_transition_strain=np.array([by_name[n]["transition_strain"] for n in names]),
        lig_wrap=np.array([by_name[n]["wrap"] for n in names]),
        wrap_centre=np.array(wrap_centre).reshape(-1, 3), wrap_radius=np.array(wrap_radius, dtype=float),
        reference_strain={n: by_name[n]["reference_strain"] for n in names if "reference_strain" in by_name[n]},
        **fields,
    )


def _with_slack_lengths(path, r, model, by_name, wrap_names):
    """The model with its slack lengths: given, or from the reference strains at the reference pose (all coordinates zero,
    patella mid-range), after checking that every wrapped bundle's ends lie outside its sphere there (the path has no
    tangent from inside)."""
    from .bundle_paths import packed_bundle_lengths, packed_wrap_clearance, reference_pose  # below this module: no import cycle

    names, wrap_idx, wrap_radius = model.ligament_names, model.lig_wrap, model.wrap_radius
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
