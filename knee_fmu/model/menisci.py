"""The meniscal rims of a model file: the [meniscus] table read and checked, and the rim geometry of the kernels
(``Packed.men_geom``, columns of :mod:`knee_fmu.mechanics.meniscus`) placed on the tibial planes. SI units, radians."""

from __future__ import annotations

import math

import numpy as np

from ..core.constants import COMPARTMENTS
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
    N_MEN_GEOM,
)
from .schema import MENISCUS_KEYS, MENISCUS_KINDS, shown


def read_meniscus(r, data):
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
        row = {key: r.get(c, key, p, lo=lo, hi=hi, unit=unit) for key, lo, hi, unit in MENISCUS_KEYS}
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


def meniscus_geometry(rows, normals, centres_T, face_comp):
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
