"""The articular surfaces of a model file: the femoral mesh (parametric condyles or an STL, faces grouped medial first),
the tibial plateau planes placed against it, and the tibial height field (read, padded, shifted to touch the femur, and
turned into the bicubic cells the contact kernel evaluates). Tibia frame at full extension, m."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core.constants import COMPARTMENTS
from . import geometry
from .schema import TIBIA_SURFACES, ModelValidationError, shown


def read_femur_surface(r, fs, path, femur_surface=None):
    """The femoral mesh of the [femur_surface] table fs (parametric condyles, or an STL given by its source, relative to the
    model file path's folder), or ``femur_surface`` (an STL path) instead; None with the problems appended to the reader r."""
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
    return mesh


def read_tibia(r, data, path):
    """The [tibial_plateaus] and [tibia_surface] tables: dict of the plateaus' gap (m) and (posterior, side) slopes (deg) per
    compartment, and the surface kind with its gap and extend (m) and the height-field path (relative to the model file's
    folder; None for planes), with the problems appended to the reader r."""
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
    return dict(gap=gap, slopes=slopes, kind=surface_kind, surface_gap=surface_gap, surface_extend=surface_extend,
                surface_path=surface_path)


def faces_by_compartment(mesh):
    """The mesh with its faces grouped by compartment (medial first, stable), so that contact works on contiguous blocks."""
    order = np.argsort(mesh.face_compartment, kind="stable")
    return geometry.SurfaceMesh(mesh.vertices, mesh.faces[order], mesh.face_centre[order], mesh.face_area[order],
                                mesh.face_compartment[order])


def plateau_planes(path, slopes, gap, centres_T, face_comp):
    """Plateau planes (normals (2, 3) unit, offsets (2,) m; n . x = offset, tibia frame) of the given (posterior, side)
    slopes (deg) through the lowest femoral face centre centres_T (tibia frame at full extension) of each compartment,
    lowered by gap (m). Raises ModelValidationError for a compartment without faces."""
    normals, offsets = [], []
    for ci, side in enumerate(COMPARTMENTS):
        posterior, side_slope = np.radians(slopes[side])
        # height h(x, z) = tan(posterior)*x + sign*tan(side)*z; medial descends towards -z
        sign = 1.0 if side == "medial" else -1.0
        n = np.array([-math.tan(posterior), 1.0, -sign * math.tan(side_slope)])
        n /= np.linalg.norm(n)
        sel = face_comp == ci
        if not sel.any():
            raise ModelValidationError(path, [f"femur_surface: no faces in the {side} compartment"])
        normals.append(n)
        offsets.append(float(np.min(centres_T[sel] @ n)) - gap)
    return normals, offsets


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
        n = nodes[ci]

        def corner(d, di, dk):
            # node datum d (height, x, z, cross slope) at node (i + di, k + dk) of every cell (i, k)
            return n[di:nx - 1 + di, dk:nz - 1 + dk, d]

        # per cell the 4x4 Hermite data g: rows height at i, i + 1, x slope at i, i + 1; columns height at k, k + 1,
        # z slope at k, k + 1 (the slope rows' z-slope columns the cross slope)
        g = np.stack([np.stack([corner(0, 0, 0), corner(0, 0, 1), corner(2, 0, 0), corner(2, 0, 1)], -1),
                      np.stack([corner(0, 1, 0), corner(0, 1, 1), corner(2, 1, 0), corner(2, 1, 1)], -1),
                      np.stack([corner(1, 0, 0), corner(1, 0, 1), corner(3, 0, 0), corner(3, 0, 1)], -1),
                      np.stack([corner(1, 1, 0), corner(1, 1, 1), corner(3, 1, 0), corner(3, 1, 1)], -1)], -2)
        finite = np.isfinite(n[..., 0])
        ok = finite[:-1, :-1] & finite[1:, :-1] & finite[:-1, 1:] & finite[1:, 1:]
        top = -np.inf
        if ok.any():
            g = g[ok]
            coef = _HERMITE @ g @ _HERMITE.T
            # Bezier control net: corner value +/- slope / 3 (+/- cross / 9), at u, w in {0, 1/3, 2/3, 1}
            su, du = np.array([0.0, 1.0, -1.0, 0.0]) / 3.0, np.array([0, 0, 1, 1])
            net = (g[:, du][:, :, du] + su[:, None] * g[:, 2 + du][:, :, du] + su[None, :] * g[:, du][:, :, 2 + du]
                   + su[:, None] * su[None, :] * g[:, 2 + du][:, :, 2 + du])
            ii, kk = np.nonzero(ok)
            cells[ci, ii, kk, :16] = coef.reshape(-1, 16)
            cells[ci, ii, kk, 16] = net.max(axis=(1, 2))
            xc = origin[ci, 0] + (ii[:, None] + third) * spacing
            zc = origin[ci, 1] + (kk[:, None] + third) * spacing
            top = float(np.max(net - (a + b * xc[:, :, None] + c * zc[:, None, :])))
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


def load_height_field(path, gap, extend, face_centre_T, face_comp, problems):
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
