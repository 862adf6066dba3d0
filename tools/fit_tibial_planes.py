"""Fit one plane per compartment to the subject's tibial cartilage and print the plateau slopes.

Reads ``../shared/reference/lenhart2015-R-tibia-cartilage.stl`` (OpenSim-JAM lenhart2015 model,
Apache-2.0; the same subject as the femoral cartilage that ``tools/fit_condyles.py`` fits). The mesh
is the superior articular surface in the ``tibia_proximal_r`` frame, which coincides with the
model's tibia frame (origin at the knee centre, axes parallel to the femur frame in full extension):
the Lenhart ligament points on the tibia have the same coordinates in both frames
(``lenhart2015-ligament-points.csv``, columns ``x_m`` and ``x_knee_m``).

Method: faces split medial/lateral at the gap between the compartments (z = +1 mm, the empty band
between the tibial spines); in each compartment the central region is the disc of radius
``RADIUS`` in the transverse (x-z) plane about the compartment centre, taken as the area centroid's
x and the femoral condyle crest's z (the ``centre`` z of the model's condyle fit, minus the knee
centre): the track the condyle rolls on, away from the rising slopes of the tibial spines. The
height y = a + b x + c z is fitted by area-weighted least squares to the face centres. In the
model file's convention (``knee_fmu.model.loader``, h = tan(posterior) x + sign tan(side) z with sign +1
medial, -1 lateral) the slopes are posterior = atan(b), side = atan(sign c).

The slopes depend on the region (the plateaus are curved); the tool prints that sensitivity too.
Usage: python tools/fit_tibial_planes.py [path/to/stl] [--model models/default_knee.toml]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / ".." / "shared" / "reference" / "lenhart2015-R-tibia-cartilage.stl"
SPLIT_Z = 0.001          # m, tibia frame: medial z < SPLIT_Z
RADIUS = 0.008           # m, radius of the central region


def read_faces(path):
    """Face centres (n,3) m and areas (n,) m2 of an STL in the tibia frame."""
    from stl import mesh as stl_mesh

    m = stl_mesh.Mesh.from_file(str(path))
    v = m.vectors.astype(float)
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    return v.mean(axis=1), area


def condyle_track_z(model_path):
    """Tibia-frame z (m) of each femoral condyle's crest, from the model file's condyle fit."""
    from knee_fmu.model.loader import tomllib

    data = tomllib.loads(Path(model_path).read_text())
    kc = np.array(data["frames"]["knee_centre"])
    return {s: float(data["femur_surface"][s]["centre"][2] - kc[2]) for s in ("medial", "lateral")}


def fit_plane(centres, area, sel):
    """Area-weighted least squares height y = a + b x + c z; returns (a, b, c) and the rms residual (m)."""
    A = np.c_[np.ones(int(sel.sum())), centres[sel, 0], centres[sel, 2]]
    w = np.sqrt(area[sel])
    coef, *_ = np.linalg.lstsq(A * w[:, None], centres[sel, 1] * w, rcond=None)
    rms = float(np.sqrt(np.average((A @ coef - centres[sel, 1]) ** 2, weights=area[sel])))
    return coef, rms


def slopes_deg(coef, side):
    """(posterior, side) slopes in degrees in the model file's convention."""
    sign = 1.0 if side == "medial" else -1.0
    return float(np.degrees(np.arctan(coef[1]))), float(np.degrees(np.arctan(sign * coef[2])))


def fit_tibial_planes(stl_path=DEFAULT, model_path=ROOT / "models" / "default_knee.toml", radius=RADIUS):
    """Per compartment: dict(posterior_slope_deg, side_slope_deg, centre (x, z) m, faces, rms_m)."""
    centres, area = read_faces(stl_path)
    track = condyle_track_z(model_path)
    out = {}
    for side in ("medial", "lateral"):
        comp = centres[:, 2] < SPLIT_Z if side == "medial" else centres[:, 2] > SPLIT_Z
        cx = float(np.average(centres[comp, 0], weights=area[comp]))
        cz = track[side]
        sel = comp & (np.hypot(centres[:, 0] - cx, centres[:, 2] - cz) < radius)
        coef, rms = fit_plane(centres, area, sel)
        post, side_slope = slopes_deg(coef, side)
        out[side] = {"posterior_slope_deg": post, "side_slope_deg": side_slope, "centre": (cx, cz),
                     "faces": int(sel.sum()), "rms_m": rms, "compartment_faces": int(comp.sum())}
    return out


def sensitivity(stl_path, model_path):
    """Slopes for other central regions: (label, side, posterior, side slope)."""
    centres, area = read_faces(stl_path)
    track = condyle_track_z(model_path)
    rows = []
    for side in ("medial", "lateral"):
        comp = centres[:, 2] < SPLIT_Z if side == "medial" else centres[:, 2] > SPLIT_Z
        cen = np.average(centres[comp], axis=0, weights=area[comp])
        for label, (cx, cz) in (("condyle track", (cen[0], track[side])), ("area centroid", (cen[0], cen[2]))):
            for r in (0.006, 0.008, 0.010):
                sel = comp & (np.hypot(centres[:, 0] - cx, centres[:, 2] - cz) < r)
                rows.append((f"{label}, r = {1e3 * r:.0f} mm", side, *slopes_deg(fit_plane(centres, area, sel)[0], side)))
        rows.append(("whole compartment", side, *slopes_deg(fit_plane(centres, area, comp)[0], side)))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stl", nargs="?", default=str(DEFAULT))
    ap.add_argument("--model", default=str(ROOT / "models" / "default_knee.toml"), help="model file with the condyle fit")
    args = ap.parse_args(argv)
    if not Path(args.stl).is_file():
        sys.exit(f"tibial cartilage STL not found: {args.stl}")
    fit = fit_tibial_planes(args.stl, args.model)
    print(f"# tibial plateau planes fitted to {Path(args.stl).name} (disc r = {1e3 * RADIUS:.0f} mm about the condyle track)")
    for side, f in fit.items():
        print(f"[tibial_plateaus.{side}]   # {f['faces']} of {f['compartment_faces']} faces, centre x = {1e3 * f['centre'][0]:.1f} mm, "
              f"z = {1e3 * f['centre'][1]:.1f} mm, rms {1e6 * f['rms_m']:.0f} um")
        print(f"posterior_slope_deg = {f['posterior_slope_deg']:.1f}")
        print(f"side_slope_deg = {f['side_slope_deg']:.1f}")
    print("\n# sensitivity to the central region (posterior, side; deg)")
    for label, side, p, s in sensitivity(args.stl, args.model):
        print(f"  {side:7s} {label:28s} {p:5.1f} {s:5.1f}")
    return fit


if __name__ == "__main__":
    main()
