"""Explain the largest one-step change of internal rotation in a gait run (cosim_examples/gait_cycle.py --out DIR).

Finds the communication step with the largest internal-rotation change, re-solves the knee cold (no warm start,
`solve_equilibrium`) at the inputs the knee FMU received around it, and compares: if the cold solves match the FMU's
outputs, the jump is the model's equilibrium for those inputs, not a solver branch. It then prints what changed in the
inputs over that step (muscle forces, axial moment) and the local IE stiffness there: the internal rotation at the
same inputs with the axial moment swept by +/- 1 N.m.

    python tools/rotation_step_jump.py DIR [--knee-model models/default_knee.toml] [--window 4]

Measured on the default system (models/default_knee.toml, rules allocation): the 4.1 deg step at 78 % of the cycle
(swing, 61 deg flexion) is where the vastii reach their 90 N tone and the hamstrings take over the flexor moment
from the lateral support group; the axial moment on the tibia changes by about +0.2 N.m in 1 ms, and at that
posture and compression (about 130 N) the knee sits in its IE neutral zone, where the secant stiffness is about
0.05 N.m/deg. Cold solves agree with the FMU to 0.01 deg.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from knee_fmu.model.loader import load_model
from knee_fmu.solve.equilibrium import TibiaLoad, solve_equilibrium

INPUTS = ("Gait.quadriceps.force", "Gait.hamstrings.force", "Gait.gastrocnemius.force", "Gait.medial_support.force",
          "Gait.lateral_support.force", "Gait.tibia.load.force.y", "Gait.tibia.load.moment.x", "Gait.tibia.load.moment.y")


def read_results(folder):
    """results.csv as a dict of column name -> array."""
    with open(Path(folder) / "results.csv", newline="") as f:
        rows = list(csv.reader(f))
    data = np.array(rows[1:], float)
    return {name: data[:, j] for j, name in enumerate(rows[0])}


def step_inputs(d, k):
    """Flexion (rad), vastii force (N) and tibia load of row k, as the knee FMU received them."""
    force = tuple(float(d[f"Gait.tibia.load.force.{c}"][k]) for c in "xyz")
    moment = tuple(float(d[f"Gait.tibia.load.moment.{c}"][k]) for c in "xyz")
    return float(d["Gait.knee.flexion"][k]), float(d["Gait.quadriceps.force"][k]), TibiaLoad(force, moment)


def largest_jump(d):
    """Index k of the largest |IR[k+1] - IR[k]| and that change (deg)."""
    ir = np.degrees(d["Knee.tibia.internal_rotation"])
    step = np.diff(ir)
    k = int(np.argmax(np.abs(step)))
    return k, float(step[k])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder")
    ap.add_argument("--knee-model", default=None, help="the run's knee model file (default: the bundled default)")
    ap.add_argument("--window", type=int, default=4, help="steps shown before and after the jump")
    a = ap.parse_args(argv)
    d = read_results(a.folder)
    model = load_model(a.knee_model) if a.knee_model else load_model()
    t = d["time"]
    k, jump = largest_jump(d)
    phase = 100 * (t[k + 1] - t[0]) / (t[-1] - t[0])
    print(f"largest one-step internal-rotation change: {jump:+.2f} deg from t = {t[k]:.4f} to {t[k + 1]:.4f} s "
          f"({phase:.1f} % of the run), flexion {np.degrees(d['Gait.knee.flexion'][k]):.1f} deg")
    print("\n   t (s)  IR FMU (deg)  IR cold (deg)  " + "  ".join(c.split(".", 1)[1] for c in INPUTS))
    worst = 0.0
    for j in range(max(k - a.window, 0), min(k + a.window + 2, len(t))):
        flex, vastii, load = step_inputs(d, j)
        cold = solve_equilibrium(model, flex, vastii, load)
        fmu_ir, cold_ir = np.degrees(d["Knee.tibia.internal_rotation"][j]), np.degrees(cold.q[2])
        worst = max(worst, abs(fmu_ir - cold_ir))
        print(f"{t[j]:8.4f}  {fmu_ir:12.3f}  {cold_ir:13.3f}  " + "  ".join(f"{d[c][j]:{len(c.split('.', 1)[1])}.3f}" for c in INPUTS))
    print(f"\nlargest |FMU - cold solve| over these steps: {worst:.4f} deg "
          f"({'the jump is the equilibrium of those inputs' if worst < 0.05 else 'the FMU left the cold-solve branch'})")
    flex, vastii, load = step_inputs(d, k)
    print(f"\nIE response at t = {t[k]:.4f} s (axial moment swept about its value {load.moment[1]:+.3f} N.m):")
    sweep = []
    for dm in np.linspace(-1.0, 1.0, 9):
        moment = (load.moment[0], load.moment[1] + dm, load.moment[2])
        r = solve_equilibrium(model, flex, vastii, TibiaLoad(load.force, moment))
        sweep.append((moment[1], np.degrees(r.q[2])))
        print(f"  moment.y {moment[1]:+7.3f} N.m   internal rotation {sweep[-1][1]:7.2f} deg")
    m, ir = np.array(sweep).T
    mid = len(m) // 2
    local = (m[mid + 1] - m[mid - 1]) / (ir[mid + 1] - ir[mid - 1])
    print(f"  local secant IE stiffness {local:.3f} N.m/deg")


if __name__ == "__main__":
    main()
