"""Derive the default model's attachment sites and patellar path from the reference data.

Reads ``../shared/reference/lenhart2015-ligament-points.csv`` and
``overground_17_ik.mot`` (OpenSim-JAM, Lenhart et al. 2015, Apache-2.0) and
prints the numbers that ``models/default_knee.toml`` carries:

* the 18-bundle attachment sites: each bundle is the mean of the Lenhart
  sub-bundle end points listed in ``BUNDLE_MAP`` (knee frame, m);
* the patellar path: the patella's distal pole (our patella origin, taken as
  the centroid of the patellar-tendon attachments on the patella) in the knee
  frame over the walking trial, with the unknown pf-joint parent offset
  found by requiring a constant patellar tendon length, and quadratic fits of
  its anterior position and tilt against its superior position.

Usage: python tools/derive_reference_numbers.py
"""

import csv
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

REF = Path(__file__).resolve().parents[1] / ".." / "shared" / "reference"

# 18-bundle scheme (seed Fig. 2 names) <- Lenhart 2015 sub-bundles
BUNDLE_MAP = {
    "aACL": ["ACLam%d" % i for i in range(1, 7)],
    "pACL": ["ACLpl%d" % i for i in range(1, 7)],
    "aPCL": ["PCLal%d" % i for i in range(1, 6)],
    "pPCL": ["PCLpm%d" % i for i in range(1, 6)],
    "aMCL": ["MCLs1", "MCLs2"],
    "iMCL": ["MCLs5", "MCLs6"],
    "pCM": ["MCLs3", "MCLs4"],
    "aCM": ["MCLd%d" % i for i in range(1, 6)],
    "pMCL": ["MCLp%d" % i for i in range(1, 6)],
    "LCL": ["LCL%d" % i for i in range(1, 5)],
    "PFL": ["PFL%d" % i for i in range(1, 6)],
    "CAPa": ["pCAP3"],
    "CAPl": ["pCAP2", "pCAP6", "pCAP8"],
    "CAPo": ["pCAP4"],
    "CAPm": ["pCAP1", "pCAP5", "pCAP7"],
    "PTm": ["PT2", "PT6"],
    "PTc": ["PT3", "PT4"],
    "PTl": ["PT1", "PT5"],
}


def read_points():
    rows = list(csv.DictReader(open(REF / "lenhart2015-ligament-points.csv")))
    pts = {}
    for r in rows:
        pts.setdefault(r["ligament"], []).append(
            (r["body"], np.array([float(r["x_knee_m"]), float(r["y_knee_m"]), float(r["z_knee_m"])])))
    return pts


def rz(a):
    c, s = np.cos(a), np.sin(a)
    o, one = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, o], -1), np.stack([s, c, o], -1), np.stack([o, o, one], -1)], -2)


def main():
    pts = read_points()
    ends = {}
    for name, subs in BUNDLE_MAP.items():
        a = np.mean([pts[s][0][1] for s in subs], axis=0)
        b = np.mean([pts[s][-1][1] for s in subs], axis=0)
        ends[name] = (a, b)
    pole = ends["PTm"][0] * 0 + np.mean([pts["PT%d" % i][0][1] for i in range(1, 7)], axis=0)
    tib_pt = np.mean([pts["PT%d" % i][-1][1] for i in range(1, 7)], axis=0)
    print("# attachment sites, knee frame (m); patellar ones relative to the distal pole")
    for name, (a, b) in ends.items():
        if name.startswith("PT"):
            a = a - pole
        print(f'{name:5s} origin = [{a[0]:.4f}, {a[1]:.4f}, {a[2]:.4f}]  insertion = [{b[0]:.4f}, {b[1]:.4f}, {b[2]:.4f}]')
    print("distal pole (knee frame, default pose) =", pole.round(4))

    ik = np.genfromtxt(REF / "overground_17_ik.mot", skip_header=10, names=True)
    flex = np.radians(ik["knee_flex_r"])
    r_knee = rz(-flex)
    t_knee = np.stack([ik["knee_tx_r"], ik["knee_ty_r"], ik["knee_tz_r"]], -1)
    r_pat = rz(-np.radians(ik["pf_flex_r"]))
    t_pat = np.stack([ik["pf_tx_r"], ik["pf_ty_r"], ik["pf_tz_r"]], -1)
    p_tub = t_knee + np.einsum("nij,j->ni", r_knee, tib_pt)
    length0 = np.linalg.norm(pole - tib_pt)

    def residual(offset):
        p_pole = offset + t_pat + np.einsum("nij,j->ni", r_pat, pole)
        return np.linalg.norm(p_pole - p_tub, axis=1) - length0

    sol = least_squares(residual, np.zeros(3))
    p_pole = sol.x + t_pat + np.einsum("nij,j->ni", r_pat, pole)
    print("pf parent offset (m) =", sol.x.round(5), " max tendon length error (mm) = %.2f" % (1e3 * np.abs(sol.fun).max()))
    s = p_pole[:, 1]
    tilt = np.radians(ik["pf_flex_r"])
    cx = np.polyfit(s, p_pole[:, 0], 2)
    ct = np.polyfit(s, tilt, 2)
    print("s range (m, knee frame):", s.min().round(4), s.max().round(4), " z mean:", p_pole[:, 2].mean().round(4))
    print("anterior(s) = polyval", cx.round(5).tolist(), "rms mm %.2f" % (1e3 * np.std(np.polyval(cx, s) - p_pole[:, 0])))
    print("tilt(s) = polyval", ct.round(4).tolist(), "rms deg %.2f" % np.degrees(np.std(np.polyval(ct, s) - tilt)))
    for f in (0, 30, 60):
        i = np.argmin(np.abs(ik["knee_flex_r"] - f))
        print(f"  knee {ik['knee_flex_r'][i]:.1f} deg: s = {s[i]:.4f}")


if __name__ == "__main__":
    main()
