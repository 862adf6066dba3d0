"""Attachment sites re-examined: bundle length change in flexion and near-isometric femoral sites.

For every femur-tibia bundle of a model file this prints
* the Lenhart 2015 sub-bundles it was mapped from (``tools/derive_reference_numbers.py``, BUNDLE_MAP)
  and the spread of their femoral points (``../shared/reference/lenhart2015-ligament-points.csv``,
  OpenSim-JAM, Apache-2.0; skipped when ../shared is absent);
* its length change from 0 to 100 deg under pure flexion about the knee centre (all other
  coordinates zero; straight line, no wrap) and along the model's solved passive path (0-100 deg,
  the battery's passive flexion, wrap included), as L(100)/L(0) - 1 and (max - min) / L(0);
* for the bundles given with --search (default pPCL, aPCL, pMCL, PFL): the femoral origin shifts
  in the sagittal plane (x anterior, y proximal; +/- SEARCH_MM in 1 mm steps) that make the bundle
  most nearly isometric along the same solved path (first order: the path is held fixed while the
  site moves), and the change the best shift gives.

Usage: python tools/attachment_isometry.py [--model models/default_knee.toml] [--search pPCL PFL]
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REF = ROOT / ".." / "shared" / "reference" / "lenhart2015-ligament-points.csv"
SEARCH_MM = 6
FLEX_DEG = np.arange(0.0, 101.0, 5.0)

sys.path.insert(0, str(ROOT / "tools"))


def femur_tibia_bundles(model):
    """Indices of the bundles from the femur (body 0) to the tibia (body 1)."""
    return [i for i in range(len(model.ligament_names)) if model.lig_origin_body[i] == 0 and model.lig_insertion_body[i] == 1]


def tibia_in_femur(model, q, points_T):
    """Femur-frame positions (n_pose, n_pt, 3) of tibia points for poses q (n_pose, 7)."""
    from knee_fmu.core.rotations import knee_rotation

    R = knee_rotation(q[:, 0], q[:, 1], q[:, 2])
    return model.knee_centre + q[:, None, 3:6] + np.einsum("pij,nj->pni", R, points_T)


def pure_flexion_lengths(model, idx, flex_deg=FLEX_DEG):
    """Straight-line lengths (n_angle, n_bundle) m under pure flexion about the knee centre."""
    q = np.zeros((len(flex_deg), 7))
    q[:, 0] = np.radians(flex_deg)
    ins = tibia_in_femur(model, q, model.lig_insertion[idx])
    return np.linalg.norm(ins - model.lig_origin[idx][None], axis=-1)


def passive_path(model):
    """The battery's passive flexion (0-100 deg): angles (deg), coordinates (n,7), bundle lengths (n,18)."""
    from knee_fmu.solve.protocols import passive_flexion

    p = passive_flexion(model)
    return p.angles_deg, np.array([r.q for r in p.results]), np.array([r.ligament_length for r in p.results])


def change(lengths):
    """(L_end / L_0 - 1, (max - min) / L_0) per column, in %."""
    return 100 * (lengths[-1] / lengths[0] - 1), 100 * (lengths.max(0) - lengths.min(0)) / lengths[0]


def isometry_search(model, i, q_path, span_mm=SEARCH_MM):
    """Range of length change (%) along the fixed path for femoral-origin shifts (dx, dy) mm: dict."""
    ins = tibia_in_femur(model, q_path, model.lig_insertion[[i]])[:, 0]
    out = {}
    for dx in range(-span_mm, span_mm + 1):
        for dy in range(-span_mm, span_mm + 1):
            o = model.lig_origin[i] + 1e-3 * np.array([dx, dy, 0.0])
            L = np.linalg.norm(ins - o, axis=-1)
            out[(dx, dy)] = (100 * (L.max() - L.min()) / L[0], 100 * (L[-1] / L[0] - 1))
    return out


def lenhart_spread():
    """{bundle: (n, mean femoral point, per-axis std) } in the knee frame, m; None without ../shared."""
    if not REF.is_file():
        return None
    from derive_reference_numbers import BUNDLE_MAP

    pts = {}
    for r in csv.DictReader(open(REF)):
        pts.setdefault(r["ligament"], []).append(np.array([float(r[k]) for k in ("x_knee_m", "y_knee_m", "z_knee_m")]))
    out = {}
    for name, subs in BUNDLE_MAP.items():
        f = np.array([pts[s][0] for s in subs])
        out[name] = (subs, f.mean(0), f.std(0))
    return out


def patellar_tendon_slack(model):
    """Slack lengths (m) giving PTm and PTl the strain of PTc in the passive equilibrium at 0 deg.

    With the Lenhart sites, Table 1's 53 / 48 / 53 mm leave PTm and PTl slack in every battery case, so
    the central bundle alone carries the extensor load; sharing the strain makes all three carry it.
    """
    from knee_fmu import solve_equilibrium

    res = solve_equilibrium(model, 0.0)
    c = model.ligament_index("PTc")
    e = res.ligament_length[c] / model.ligament_slack_length[c] - 1.0
    return {n: float(res.ligament_length[model.ligament_index(n)] / (1.0 + e)) for n in ("PTm", "PTl")}, float(e)


def main(argv=None):
    from knee_fmu import load_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT / "models" / "default_knee.toml"))
    ap.add_argument("--search", nargs="*", default=["pPCL", "aPCL", "pMCL", "PFL"])
    args = ap.parse_args(argv)
    model = load_model(args.model)
    idx = femur_tibia_bundles(model)
    names = [model.ligament_names[i] for i in idx]
    spread = lenhart_spread()
    pure = change(pure_flexion_lengths(model, idx))
    angles, q_path, L_path = passive_path(model)
    path = change(L_path[:, idx])
    print(f"# {Path(args.model).name}: bundle length change 0 -> {angles[-1]:.0f} deg (%), end / range")
    print(f"{'bundle':6s} {'pure flexion':>16s} {'passive path':>16s}   femoral origin (knee frame, mm)  Lenhart sub-bundles (femoral spread sd, mm)")
    for k, (i, n) in enumerate(zip(idx, names)):
        o = 1e3 * (model.lig_origin[i] - model.knee_centre)
        src = ""
        if spread is not None and n in spread:
            subs, _, sd = spread[n]
            src = f"{subs[0]}..{subs[-1]} ({len(subs)}; sd {1e3 * sd[0]:.1f}/{1e3 * sd[1]:.1f}/{1e3 * sd[2]:.1f})"
        print(f"{n:6s} {pure[0][k]:+7.1f} {pure[1][k]:7.1f}  {path[0][k]:+7.1f} {path[1][k]:7.1f}   "
              f"[{o[0]:+6.1f} {o[1]:+6.1f} {o[2]:+6.1f}]   {src}")
    pt, e = patellar_tendon_slack(model)
    print(f"\n# patellar tendon: PTc strain {100 * e:.2f} % at 0 deg; PTm, PTl slack lengths for the same strain: "
          + ", ".join(f"{n} {1e3 * v:.2f} mm" for n, v in pt.items()))
    for n in args.search:
        i = model.ligament_index(n)
        res = isometry_search(model, i, q_path)
        best = sorted(res.items(), key=lambda kv: (kv[1][0], abs(kv[0][0]) + abs(kv[0][1])))
        print(f"\n# {n}: femoral-origin shifts (dx anterior, dy proximal; mm) along the solved passive path")
        print(f"  as is: range {res[(0, 0)][0]:.1f} %, end {res[(0, 0)][1]:+.1f} %")
        for (dx, dy), (rng, end) in best[:5]:
            print(f"  shift ({dx:+d}, {dy:+d}): range {rng:.1f} %, end {end:+.1f} %")
        near = [kv for kv in res.items() if abs(kv[0][0]) <= 3 and abs(kv[0][1]) <= 3]
        (dx, dy), (rng, end) = min(near, key=lambda kv: kv[1][0])
        print(f"  best within +/-3 mm: ({dx:+d}, {dy:+d}): range {rng:.1f} %, end {end:+.1f} %")


if __name__ == "__main__":
    main()
