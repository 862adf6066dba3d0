"""Which structures take an axial moment under compression: every bundle's force, each compartment's contact and rim
force, and the internal rotation, as an internal moment on the tibia rises at a fixed flexion and compression.

The knee is first compressed (N along tibial +y at the tibia origin, tibia frame) from its unloaded equilibrium at
the vastii tone, then the axial moment (N.m about tibial +y, + internal) raised in steps, each solve warm-started
from the last. Prints one row per moment: internal rotation (deg, and its change from zero moment) and the forces
(N). Also the anterior cruciate's total (aACL + pACL) at the first and last moment: a knee turning about a lateral
pivot slackens it, one turning about a medial pivot stretches it.

    python tools/axial_restraint_structures.py [--model models/X.toml] [--flexion -6.1] [--compression 900]
                                               [--moments 0 4 8 12] [--steps 6]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from knee_fmu.model.loader import load_model  # noqa: E402
from knee_fmu.solve.equilibrium import TibiaLoad, solve_equilibrium  # noqa: E402


def sweep(model, flexion_deg, compression, moments, steps):
    """Equilibria (list of EquilibriumResult) at each axial moment, continued from the compressed knee."""
    fl = np.radians(flexion_deg)
    r = solve_equilibrium(model, fl)
    for f in np.linspace(0.0, 1.0, steps + 1)[1:]:
        r = solve_equilibrium(model, fl, load=TibiaLoad((0.0, f * compression, 0.0), (0.0, 0.0, 0.0)), warm_start=r)
    out, last = [], 0.0
    for m in moments:
        for f in np.linspace(0.0, 1.0, steps + 1)[1:]:
            r = solve_equilibrium(model, fl, load=TibiaLoad((0.0, compression, 0.0), (0.0, last + f * (m - last), 0.0)),
                                  warm_start=r)
        out.append(r)
        last = m
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="knee model TOML (default: the package default)")
    ap.add_argument("--flexion", type=float, default=-6.1, help="deg (default -6.1: the reference walk's terminal stance)")
    ap.add_argument("--compression", type=float, default=900.0, help="N along tibial +y (default 900)")
    ap.add_argument("--moments", type=float, nargs="+", default=[0.0, 4.0, 8.0, 12.0], help="N.m, + internal")
    ap.add_argument("--steps", type=int, default=6, help="continuation steps per load change")
    a = ap.parse_args(argv)
    model = load_model(a.model)
    results = sweep(model, a.flexion, a.compression, a.moments, a.steps)
    names = results[0].ligament_names
    print(f"{model.name}: flexion {a.flexion:g} deg, compression {a.compression:g} N")
    print("| axial moment (N.m) | IR (deg) | IR change | " + " | ".join(names)
          + " | medial contact | lateral contact | medial rim | lateral rim |")
    print("|" + "---|" * (3 + len(names) + 4))
    ir0 = np.degrees(results[0].q[2])
    for m, r in zip(a.moments, results):
        c = r.contact
        print(f"| {m:g} | {np.degrees(r.q[2]):.1f} | {np.degrees(r.q[2]) - ir0:+.1f} | "
              + " | ".join(f"{r.ligament(n)['force']:.0f}" for n in names)
              + f" | {c['medial'].force:.0f} | {c['lateral'].force:.0f} | {c['medial'].meniscus_force:.0f} | "
                f"{c['lateral'].meniscus_force:.0f} |")
    acl = [r.ligament("aACL")["force"] + r.ligament("pACL")["force"] for r in (results[0], results[-1])]
    print(f"ACL (aACL + pACL): {acl[0]:.0f} N at {a.moments[0]:g} N.m -> {acl[1]:.0f} N at {a.moments[-1]:g} N.m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
