"""Compartment forces, the rims' share, contact area and mean pressure of a model at the six stance instants of
studies.calibration.GAIT_STANCE_LOADS (static equilibria reached by load continuation, as gait_rotation_check), and the
internal rotation there: a quick look at what carries the load in stance without a co-simulation.

    python tools/meniscus_gait_states.py models/meniscus_knee.toml [...]
"""

from __future__ import annotations

import argparse

import numpy as np

from knee_fmu.mechanics.assembly import CON_AREA, CON_FORCE, CON_MENISCUS
from knee_fmu.model.loader import load_model
from knee_fmu.solve.equilibrium import TibiaLoad, solve_equilibrium
from knee_fmu.studies.calibration import GAIT_STANCE_LOADS


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="+")
    a = ap.parse_args(argv)
    for path in a.models:
        model = load_model(path)
        print(f"# {path}: t s, flexion deg, IR deg | per compartment force N (rim N) area mm2 mean MPa")
        for t, flexion, vastii, force, moment in GAIT_STANCE_LOADS:
            r = solve_equilibrium(model, flexion)
            for f in (0.25, 0.5, 0.75, 1.0):
                r = solve_equilibrium(model, flexion, quadriceps_force=f * vastii,
                                      load=TibiaLoad(tuple(f * x for x in force), tuple(f * x for x in moment)), warm_start=r)
            con = r.solution.con
            parts = []
            for ci, name in enumerate(("med", "lat")):
                area = con[ci, CON_AREA]
                parts.append(f"{name} {con[ci, CON_FORCE]:6.0f} ({con[ci, CON_MENISCUS]:5.0f}) {1e6 * area:5.0f} mm2 "
                             f"{con[ci, CON_FORCE] / max(area, 1e-12) / 1e6:5.1f} MPa")
            print(f"{t:5.3f} {np.degrees(flexion):6.1f} {np.degrees(r.q[2]):6.1f} | " + " | ".join(parts))


if __name__ == "__main__":
    main()
