"""Internal-external rotational stiffness of the knee under axial compression (a diagnostic; the curves and the AP
restraint as well: tools/restraint_curves.py).

For each model, flexion angle and compressive load (N along the tibial +y at the tibia origin, as the gait's
inverse-dynamics load in stance), solve the equilibrium with an axial moment of +/- M (N.m, + internal) and
print the internal-rotation change (deg) and the secant stiffness 2 M / (IR(+M) - IR(-M)) (N.m/deg).

    python tools/ie_stiffness.py [--model models/X.toml ...] [--angles 0 15 30] [--loads 0 500 1000 2000] [--moment 5]
"""

from __future__ import annotations

import argparse

import numpy as np

from knee_fmu.model.loader import load_model
from knee_fmu.solve.equilibrium import EquilibriumError, TibiaLoad, solve_equilibrium


def ie_table(model, angles_deg, loads_n, moment):
    """Rows (angle, load, IR at -M, 0, +M in deg, stiffness N.m/deg, medial/lateral contact N at 0 moment)."""
    rows = []
    for angle in angles_deg:
        flex = np.radians(angle)
        base = solve_equilibrium(model, flex)
        for fy in loads_n:
            ir, comp = [], None
            start = base
            try:
                mid = solve_equilibrium(model, flex, load=TibiaLoad(force=(0.0, fy, 0.0)), warm_start=start)
                comp = (mid.contact["medial"].force, mid.contact["lateral"].force)
                for sign in (-1.0, 1.0):
                    r = solve_equilibrium(model, flex, load=TibiaLoad(force=(0.0, fy, 0.0), moment=(0.0, sign * moment, 0.0)), warm_start=mid)
                    ir.append(np.degrees(r.q[2]))
                ir.insert(1, np.degrees(mid.q[2]))
                k = 2 * moment / (ir[2] - ir[0])
            except EquilibriumError as exc:
                rows.append((angle, fy, None, str(exc)[:80]))
                continue
            rows.append((angle, fy, (ir, k, comp), ""))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", nargs="+", default=["models/default_knee.toml"])
    ap.add_argument("--angles", nargs="+", type=float, default=[0.0, 15.0, 30.0])
    ap.add_argument("--loads", nargs="+", type=float, default=[0.0, 500.0, 1000.0, 2000.0])
    ap.add_argument("--moment", type=float, default=5.0)
    a = ap.parse_args(argv)
    for path in a.model:
        model = load_model(path)
        print(f"# {path}: IR (deg) at -{a.moment:g}/0/+{a.moment:g} N.m, secant IE stiffness (N.m/deg), contact medial/lateral (N)")
        for angle, fy, res, err in ie_table(model, a.angles, a.loads, a.moment):
            if res is None:
                print(f"{angle:5.0f} deg {fy:6.0f} N  failed: {err}")
                continue
            ir, k, comp = res
            print(f"{angle:5.0f} deg {fy:6.0f} N  IR {ir[0]:7.2f} {ir[1]:7.2f} {ir[2]:7.2f}  k {k:6.3f}  contact {comp[0]:7.1f} {comp[1]:7.1f}")


if __name__ == "__main__":
    main()
