"""Forward-simulate exported .osim knees in OpenSim to rest and compare the settled pose with solve_equilibrium.

For each model, flexion and anterior tibia load: ``knee-fmu export-osim`` (opensim_export.export_osim) at that flexion
(locked; the rims, if any, placed for it), the file loaded back, a constant ``PrescribedForce`` on the tibia origin
(tibia frame) added, started from the unloaded equilibrium (for the unloaded case, displaced by 0.3 mm / 0.3 deg on
every free coordinate), integrated to rest (opensim_export.forward_to_rest) and compared with the project's
equilibrium under the same load. Also checks that a plain ``Manager.integrate(1.0)`` with default settings on the
file as exported stays finite.

    python tools/osim_settle_matrix.py                       # planes and default knees, 0/30/60/90 deg, 0 and +-100 N
    python tools/osim_settle_matrix.py --model models/planes_knee.toml --flexion-deg 30
    python tools/osim_settle_matrix.py --rim-forces          # rim forces, project against OpenSim, at the project's poses
    python tools/osim_settle_matrix.py --static              # OpenSim's static rest (no integration) and the force balance
                                                             # there with the project's force map (rim law difference)
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from knee_fmu import TibiaLoad, load_model, solve_equilibrium  # noqa: E402
from knee_fmu.interop import opensim_export as ox  # noqa: E402

PERTURBATION = (math.radians(0.3), 3e-4)   # rad, m: the unloaded runs' start offset from the equilibrium


def settle_case(model, folder, flexion_deg, fx):
    """(difference q_osim - q_project (7,), simulated s, wall s) for one case."""
    flexion = math.radians(flexion_deg)
    path = ox.export_osim(model, Path(folder) / f"knee_{flexion_deg:g}.osim", flexion=flexion, overwrite=True)
    start = ox.default_solution(model, flexion).q.copy()
    if fx == 0.0:
        start[1:3] += PERTURBATION[0]
        start[3:7] += PERTURBATION[1]
    m, state = ox.load_opensim(path, flexion, start, force=(fx, 0.0, 0.0))
    t0 = time.perf_counter()
    q, t = ox.forward_to_rest(m, state)
    wall = time.perf_counter() - t0
    ref = solve_equilibrium(model, flexion, model.quadriceps_tone, load=TibiaLoad(force=(fx, 0.0, 0.0)),
                            tolerance=ox.EQUILIBRIUM_TOLERANCE[0], moment_tolerance=ox.EQUILIBRIUM_TOLERANCE[1])
    return q - ref.q, t, wall


def static_case(model, folder, flexion_deg, fx):
    """OpenSim's static rest (opensim_export.OpenSimStatics.rest, no integration) against the project's equilibrium, and the
    force balance at OpenSim's rest with the project's force map: (difference q (7,), project residual there (6,), the
    project's rim generalized forces minus OpenSim's there (6,), largest slide difference of mobile menisci m) or None."""
    import dataclasses

    from knee_fmu.solve.equilibrium import residual

    flexion = math.radians(flexion_deg)
    path = ox.export_osim(model, Path(folder) / f"static_{flexion_deg:g}.osim", flexion=flexion, overwrite=True)
    load = TibiaLoad(force=(fx, 0.0, 0.0))
    ref = solve_equilibrium(model, flexion, model.quadriceps_tone, load=load, tolerance=ox.EQUILIBRIUM_TOLERANCE[0],
                            moment_tolerance=ox.EQUILIBRIUM_TOLERANCE[1])
    m, state = ox.load_opensim(path, flexion, force=(fx, 0.0, 0.0))
    statics = ox.OpenSimStatics(m, state)
    shift = ox.meniscus_shift(model, ref.q)
    start = np.concatenate([ref.q, shift.ravel()]) if len(statics.names) > 7 else ref.q
    try:
        q, _, _ = statics.rest(start)
    except ox.KneeFmuError as exc:
        print(f"  {Path(str(model.source)).stem} {flexion_deg:g} deg {fx:+g} N: {exc}", file=sys.stderr)
        return None
    r = residual(model, q[:7], model.quadriceps_tone, load)
    rims = [f"meniscus_{side}" for side in ("medial", "lateral") if m.getForceSet().contains(f"meniscus_{side}")]
    rim_difference = np.zeros(6)
    if rims:
        no_rims = dataclasses.replace(model, meniscus="none")
        Q = statics.forces(q)
        for name in rims:
            m.getForceSet().get(name).setAppliesForce(statics.state, False)
        Q_without = statics.forces(q)
        for name in rims:
            m.getForceSet().get(name).setAppliesForce(statics.state, True)
        rim_difference = (r - residual(no_rims, q[:7], model.quadriceps_tone, load)) - (Q - Q_without)[1:7]
        if len(q) > 7:
            # at OpenSim's slides the project's own menisci would slide elsewhere: compare the slides
            shift_here = ox.meniscus_shift(model, q[:7])
            return q[:7] - ref.q, r, rim_difference, float(np.max(np.abs(q[7:] - shift_here.ravel())))
    return q[:7] - ref.q, r, rim_difference, 0.0


def default_integrate_finite(model, folder):
    """(finite, largest coordinate change) of Manager.integrate(1.0) with default settings on the file as exported."""
    osim = ox.import_opensim()
    path = ox.export_osim(model, Path(folder) / "as_exported.osim", overwrite=True)
    m = osim.Model(str(path))
    state = m.initSystem()
    q0 = ox.coordinate_values(m, state)
    manager = osim.Manager(m)
    manager.initialize(state)
    state = manager.integrate(1.0)
    q = ox.coordinate_values(m, state)
    return bool(np.all(np.isfinite(q))), float(np.max(np.abs(q - q0)))


def rim_force_table(model, folder, flexions_deg, loads):
    """Markdown rows: per pose, each compartment's rim force from the project's law (mechanics.meniscus.rim_face summed
    over the compartment's faces) and from the exported meniscus_<side> ElasticFoundationForce, at the project's
    equilibrium."""
    from knee_fmu.core.rotations import knee_rotation
    from knee_fmu.mechanics.meniscus import law_tuple, rim_face

    osim = ox.import_opensim()
    rows = ["| flexion deg | Fx N | compartment | project rim force N | OpenSim N | difference N (vector) | faces on the rim |",
            "|---:|---:|---|---:|---:|---:|---:|"]
    for flex in flexions_deg:
        path = ox.export_osim(model, Path(folder) / f"rims_{flex:g}.osim", flexion=math.radians(flex), overwrite=True)
        m = osim.Model(str(path))
        state = m.initSystem()
        cs = m.getCoordinateSet()
        cs.get(ox.TF_COORDINATES[0]).setLocked(state, False)   # poses set freely (the rims follow flexion by their constraint)
        for fx in loads:
            res = solve_equilibrium(model, math.radians(flex), model.quadriceps_tone, load=TibiaLoad(force=(fx, 0.0, 0.0)),
                                    tolerance=ox.EQUILIBRIUM_TOLERANCE[0], moment_tolerance=ox.EQUILIBRIUM_TOLERANCE[1])
            for name, value in zip(ox.TF_COORDINATES + (ox.PF_COORDINATE,), res.q):
                cs.get(name).setValue(state, float(value), False)
            m.realizeDynamics(state)
            R = knee_rotation(res.q[0], res.q[1], res.q[2])
            p = model.knee_centre + res.q[3:6]
            for ci, side in enumerate(("medial", "lateral")):
                sel = np.nonzero(model.face_compartment == ci)[0]
                T = (model.face_centre[sel] - p) @ R
                n = tuple(float(x) for x in model.plane_normal[ci])
                f_project, engaged = np.zeros(3), 0
                for t, area in zip(T, model.face_area[sel]):
                    on, f, *_ = rim_face(law_tuple(np.asarray(model.meniscus_geometry[ci], float)), n, float(model.plane_offset[ci]),
                                         float(res.q[0]), (float(t[0]), float(t[1]), float(t[2])), float(area))
                    if on:
                        f_project += f
                        engaged += 1
                f_project = R @ f_project                       # femur frame (ground), on the tibia
                ef = m.getForceSet().get(f"meniscus_{side}")
                labels, values = ef.getRecordLabels(), ef.getRecordValues(state)
                rec = {labels.get(k): values.get(k) for k in range(labels.getSize())}
                f_osim = np.array([rec[f"meniscus_{side}.meniscus_{side}_r.force.{a}"] for a in "XYZ"])   # on the rim
                rows.append(f"| {flex:g} | {fx:+g} | {side} | {np.linalg.norm(f_project):.1f} | {np.linalg.norm(f_osim):.1f} | "
                            f"{np.linalg.norm(f_osim - f_project):.1f} | {engaged} |")
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", action="append", default=None, help="model TOML (repeatable; default planes and default knees)")
    p.add_argument("--flexion-deg", type=float, nargs="+", default=[0.0, 30.0, 60.0, 90.0])
    p.add_argument("--load", type=float, nargs="+", default=[0.0, 100.0, -100.0], help="anterior tibia loads, N")
    p.add_argument("--rim-forces", action="store_true", help="only the rim forces, project against OpenSim, at the project's "
                                                              "equilibria (default knee unless --model)")
    p.add_argument("--static", action="store_true", help="OpenSim's static rest instead of forward simulations, with the force "
                                                          "balance at it in the project's force map (fast)")
    args = p.parse_args(argv)
    osim = ox.import_opensim()
    osim.Logger.removeFileSink()
    osim.Logger.setLevelString("warn")
    if args.rim_forces:
        with tempfile.TemporaryDirectory() as tmp:
            for path in args.model or [str(ROOT / "models" / "default_knee.toml")]:
                print("\n".join(rim_force_table(load_model(path), tmp, args.flexion_deg, args.load)))
        return 0
    models = args.model or [str(ROOT / "models" / "planes_knee.toml"), str(ROOT / "models" / "default_knee.toml")]
    if args.static:
        print("| model | flexion deg | Fx N | max rotation diff deg | max translation diff mm | patella diff mm | project residual at "
              "OpenSim's rest, max N / N.m | of it the rims' law difference, max N / N.m | slide diff mm |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
        with tempfile.TemporaryDirectory() as tmp:
            for path in models:
                model = load_model(path)
                for flex in args.flexion_deg:
                    for fx in args.load:
                        out = static_case(model, tmp, flex, fx)
                        if out is None:
                            print(f"| {Path(path).stem} | {flex:g} | {fx:+g} | no static rest found | | | | | |", flush=True)
                            continue
                        d, r, rim, slide = out
                        print(f"| {Path(path).stem} | {flex:g} | {fx:+g} | {np.degrees(np.max(np.abs(d[1:3]))):.1e} | "
                              f"{1e3 * np.max(np.abs(d[3:6])):.1e} | {1e3 * abs(d[6]):.1e} | {np.max(np.abs(r[2:6])):.1e} / "
                              f"{np.max(np.abs(r[:2])):.1e} | {np.max(np.abs(rim[2:6])):.1e} / {np.max(np.abs(rim[:2])):.1e} | "
                              f"{1e3 * slide:.1e} |", flush=True)
        return 0
    print("| model | flexion deg | Fx N | max rotation diff deg | max translation diff mm | patella diff mm | simulated s | wall s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for path in models:
            model = load_model(path)
            for flex in args.flexion_deg:
                for fx in args.load:
                    d, t, wall = settle_case(model, tmp, flex, fx)
                    print(f"| {Path(path).stem} | {flex:g} | {fx:+g} | {np.degrees(np.max(np.abs(d[1:3]))):.1e} | "
                          f"{1e3 * np.max(np.abs(d[3:6])):.1e} | {1e3 * abs(d[6]):.1e} | {t:.2f} | {wall:.1f} |", flush=True)
        for path in models:
            finite, moved = default_integrate_finite(load_model(path), tmp)
            print(f"{Path(path).stem}: Manager.integrate(1.0), default settings, as exported: finite {finite}, "
                  f"largest coordinate change {moved:.1e} (m or rad)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
