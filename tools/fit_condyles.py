"""Fit the parametric condyle description to the Lenhart 2015 femoral cartilage mesh.

Reads ``../shared/reference/lenhart2015-R-femur-cartilage.stl`` (femur_distal_r
frame, metres) and prints, per condyle, the parameters of the variable-radius
torus used by :mod:`knee_fmu.model.geometry` in that frame. The printed numbers are
what ``models/default_knee.toml`` carries; the mesh itself is not shipped.

Usage: python tools/fit_condyles.py [path/to/stl]
"""

import sys
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from stl import mesh as stl_mesh

DEFAULT = Path(__file__).resolve().parents[1] / ".." / "shared" / "reference" / "lenhart2015-R-femur-cartilage.stl"


def torus_distance(params, points):
    """Signed distance of points to the variable-radius torus (m)."""
    cx, cy, cz, r0, r1, rho = params
    dx, dy = points[:, 0] - cx, points[:, 1] - cy
    phi = np.arctan2(-dx, -dy)  # 0 distal, +pi/2 posterior
    r_sag = np.hypot(dx, dy)
    major = r0 + r1 * phi - rho
    return np.hypot(r_sag - major, points[:, 2] - cz) - rho


def fit(points, z_guess):
    x0 = [0.0, 0.0, z_guess, 0.025, 0.0, 0.02]
    sol = least_squares(torus_distance, x0, args=(points,), loss="soft_l1", f_scale=5e-4)
    rms = np.sqrt(np.mean(torus_distance(sol.x, points) ** 2))
    return sol.x, rms


def main(path):
    m = stl_mesh.Mesh.from_file(str(path))
    centres = m.vectors.mean(axis=1)
    # the tibial contact region: distal and posterior, no trochlea
    region = (centres[:, 0] < 0.012) & (centres[:, 1] < 0.012)
    for name, side in (("medial", centres[:, 2] < -0.008), ("lateral", centres[:, 2] > 0.008)):
        pts = centres[region & side]
        params, rms = fit(pts, np.median(pts[:, 2]))
        phi = np.arctan2(-(pts[:, 0] - params[0]), -(pts[:, 1] - params[1]))
        dz = pts[:, 2] - params[2]
        print(f"[{name}] n={len(pts)} rms={rms * 1e3:.3f} mm")
        print("  centre_knee = [%.5f, %.5f, %.5f]" % tuple(params[:3]))
        print("  sagittal_radius_distal = %.5f   sagittal_radius_slope = %.5f (m/rad)" % (params[3], params[4]))
        print("  frontal_radius = %.5f" % params[5])
        print("  phi range deg: %.1f .. %.1f ; z range %.4f .. %.4f" % (
            np.degrees(np.percentile(phi, 1)), np.degrees(np.percentile(phi, 99)),
            np.percentile(dz, 1), np.percentile(dz, 99)))


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT)
