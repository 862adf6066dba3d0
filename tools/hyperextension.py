"""Ligament, capsule and contact forces in hyperextension under a gait run's mid-stance tibia load.

Reads a gait run's results.csv (columns Gait.knee.flexion, Gait.quadriceps.force, Gait.tibia.load.force.{x,y,z},
Gait.tibia.load.moment.{x,y,z}: the external load on the tibia at its origin, tibia frame, N and N.m), takes the
row of mid-stance (by default the smallest knee flexion between 15 and 35 % of the run; or --time S), and solves
each model's equilibrium at the flexion angles asked (deg, negative = hyperextension) under that load and vastii
force. Prints per angle the summed bundle forces of the ACL, PCL, MCL (aMCL iMCL pMCL pCM aCM), LCL+PFL, posterior
capsule (CAPa CAPl CAPo CAPm) and patellar tendon (N), the largest bundle strain, the contact forces (N), internal
rotation (deg), anterior translation (mm) and M_flex, the generalized force of the knee structures on flexion (N.m, + flexing; the
moment that holds the prescribed angle) and M_pass = M_flex + vastii force x extensor moment arm, the same without the
extensor mechanism: the flexing moment of the ligaments, capsule and contact, what resists a hyperextension moment in
cadaver tests.
A bundle force above --spike N is flagged (a toe region too stiff would show as kilonewton bundle forces).

    python tools/hyperextension.py --results DIR/results.csv [--model models/X.toml ...] [--angles 0 -5 -10]
                                   [--time S] [--spike 1000]
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from knee_fmu.model.loader import load_model  # noqa: E402
from knee_fmu.report.plotting import BUNDLE_GROUPS  # noqa: E402
from knee_fmu.solve.equilibrium import EquilibriumError, TibiaLoad, solve_equilibrium  # noqa: E402

#: the report's short labels for plotting.BUNDLE_GROUPS (the one list of bundle groups), in its order
GROUPS = dict(zip(("ACL", "PCL", "MCL", "LCL+PFL", "capsule", "PT"), (members for _, members in BUNDLE_GROUPS)))
LOAD_COLUMNS = tuple(f"Gait.tibia.load.force.{a}" for a in "xyz") + tuple(f"Gait.tibia.load.moment.{a}" for a in "xyz")


def read_results(path):
    """Columns of a results.csv as float arrays, by name."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    head, body = rows[0], rows[1:]
    cols = {}
    for j, name in enumerate(head):
        try:
            cols[name] = np.array([float(r[j]) for r in body])
        except ValueError:
            continue
    return cols


def mid_stance(cols, time=None, window=(0.2, 0.8)):
    """Index of the mid-stance row: the given time (s), else the smallest knee flexion within the window
    (fractions of the stance, the rows with Gait.gait.in_stance set; of the whole run without that column)."""
    t = cols["time"]
    if time is not None:
        if not t[0] <= time <= t[-1]:
            raise ValueError(f"--time = {time}: must lie in the run, {t[0]:.3f} to {t[-1]:.3f} s")
        return int(np.argmin(np.abs(t - time)))
    rows = np.flatnonzero(cols["Gait.gait.in_stance"] > 0.5) if "Gait.gait.in_stance" in cols else np.arange(len(t))
    if len(rows) < 3:
        raise ValueError("the run has fewer than 3 stance rows: give --time")
    t0, t1 = t[rows[0]], t[rows[-1]]
    idx = rows[(t[rows] >= t0 + window[0] * (t1 - t0)) & (t[rows] <= t0 + window[1] * (t1 - t0))]
    return int(idx[np.argmin(cols["Gait.knee.flexion"][idx])])


def forces_at(model, flexion, quadriceps_force, load, warm_start=None):
    """Equilibrium at flexion (rad) under the load: group forces (N), max strain, contact (N), the result."""
    r = solve_equilibrium(model, flexion, quadriceps_force=quadriceps_force, load=load, warm_start=warm_start)
    names = list(r.ligament_names)
    groups = {g: float(sum(r.ligament_force[names.index(n)] for n in members)) for g, members in GROUPS.items()}
    return groups, r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", required=True, help="results.csv of a gait run (cosim_examples/gait_cycle.py)")
    ap.add_argument("--model", nargs="+", default=["models/default_knee.toml"])
    ap.add_argument("--angles", nargs="+", type=float, default=[0.0, -5.0, -10.0], help="knee flexion (deg)")
    ap.add_argument("--time", type=float, default=None, help="time of the load (s); default: mid-stance")
    ap.add_argument("--unloaded", action="store_true", help="also the passive knee: no tibia load, vastii at the model's tone")
    ap.add_argument("--spike", type=float, default=1000.0, help="flag a bundle force above this (N)")
    a = ap.parse_args(argv)
    if not Path(a.results).is_file():
        ap.error(f"--results {a.results}: no such file")
    cols = read_results(a.results)
    missing = [c for c in ("time", "Gait.knee.flexion", "Gait.quadriceps.force", *LOAD_COLUMNS) if c not in cols]
    if missing:
        ap.error(f"--results {a.results}: missing columns {', '.join(missing)}")
    i = mid_stance(cols, a.time)
    force = tuple(float(cols[c][i]) for c in LOAD_COLUMNS[:3])
    moment = tuple(float(cols[c][i]) for c in LOAD_COLUMNS[3:])
    quad = float(cols["Gait.quadriceps.force"][i])
    flex_run = float(np.degrees(cols["Gait.knee.flexion"][i]))
    print(f"# load at t = {cols['time'][i]:.4f} s (run's knee flexion {flex_run:.1f} deg): tibia force "
          f"{np.round(force, 1).tolist()} N, moment {np.round(moment, 2).tolist()} N.m, vastii {quad:.1f} N")
    cases = [("mid-stance load" if a.time is None else f"load at {a.time:g} s", TibiaLoad(force=force, moment=moment), quad)]
    if a.unloaded:
        cases.append(("unloaded", TibiaLoad(), 0.0))
    for path, (label, load, quad_k) in ((p, c) for p in a.model for c in cases):
        model = load_model(path)
        lo = float(np.degrees(model.flexion_range[0]))
        print(f"\n## {Path(path).stem}, {label} (flexion range from {lo:g} deg)")
        print(f"{'flex':>5s} " + " ".join(f"{g:>8s}" for g in GROUPS) + f" {'maxstrain':>9s} {'medial':>8s} {'lateral':>8s}"
              f" {'IR':>6s} {'ant':>6s} {'M_flex':>6s} {'M_pass':>6s}  largest bundle")
        warm = None
        for angle in sorted(a.angles, reverse=True):
            try:
                groups, r = forces_at(model, np.radians(angle), quad_k, load, warm)
            except (EquilibriumError, ValueError) as exc:
                print(f"{angle:5.0f} failed: {str(exc)[:120]}")
                continue
            warm = r
            k = int(np.argmax(r.ligament_force))
            flag = "  SPIKE" if r.ligament_force[k] > a.spike else ""
            print(f"{angle:5.0f} " + " ".join(f"{groups[g]:8.1f}" for g in GROUPS)
                  + f" {100 * r.ligament_strain.max():8.1f}% {r.contact['medial'].force:8.1f} {r.contact['lateral'].force:8.1f}"
                  + f" {np.degrees(r.q[2]):6.1f} {1e3 * r.q[3]:6.1f} {r.flexion_moment:6.1f}"
                  + f" {r.flexion_moment + r.quadriceps_force * r.extensor_moment_arm:6.1f}"
                  + f"  {r.ligament_names[k]} {r.ligament_force[k]:.0f} N{flag}")


if __name__ == "__main__":
    main()
