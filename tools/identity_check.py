"""Identity check of the mechanics: a fresh run of the battery and a set of solves against a saved JSON.

    python tools/identity_check.py --save baseline.json     # record (run on the code before a change)
    python tools/identity_check.py baseline.json            # compare (run on the code after it)

Recorded, for the default model and the height-field model (keys prefixed ``surface/``): the compiled Newton's
warm solves over the FMU benchmark's sweep (coordinates, residual, iterations, status, element records); the
battery's report rows and passive-flexion coordinates; cold solves at 0-100 deg every
5 deg, unloaded and under each laxity load (warm-started from the unloaded solution), with their
coordinates, bundle forces and strains, compartment forces, reaction and every FMU output. The
comparison is relative, |a - b| <= rtol * max(|a|, |b|, floor), with ``floor`` the largest magnitude
of that quantity over the whole run (so values that cross zero are compared on their own scale).
Quantities that are an equilibrium residual (the solver residual and the reaction components in
the unloaded free directions, differences of forces of hundreds of newtons that cancel to below
the tolerance) are compared on the scale of the forces that cancel: the largest bundle or contact
force of the run. ``--gravity-from G`` rescales the baseline's body-weight quantities (FMU
``contact.*.force_bw``, the battery's ``passive_contact_*`` rows in N/BW) recorded with gravity G to
the current ``constants.GRAVITY``. Exit status 1 when any value differs beyond ``--rtol``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

MODELS = {"": None, "surface/": "models/surface_knee.toml"}     # key prefix: model TOML (None: the default model)
EXTRA_MODELS = {"planes/": "models/planes_knee.toml", "mobile/": "models/meniscus_mobile_knee.toml"}   # with --all-models


def collect():
    out = {}
    for prefix, path in MODELS.items():
        for k, v in collect_model(path).items():
            out[prefix + k] = v
    return out


MISC_GROUPS = {"misc_force": (0, 3), "misc_moment": (3, 6), "misc_quad_arm": (6, 7), "misc_contact_force": (7, 10),
               "misc_contact_moment": (10, 13)}     # mechanics.assembly MISC_* slices


def sweep_solves(model, n_steps=300):
    """The compiled Newton over the FMU benchmark's sweep (knee_fmu.studies.bench_model.compiled_sweep): q, residual, iterations,
    status and the element records of every warm solve."""
    from knee_fmu.mechanics.newton import newton
    from knee_fmu.model.loader import pack
    from knee_fmu.solve.equilibrium import MOMENT_WEIGHT, STEP_LIMIT
    from knee_fmu.studies.bench_model import compiled_sweep
    try:
        from knee_fmu.mechanics.data import make_data
    except ImportError:                 # a tree before the model/data split (Packed held the kernels' scratch)
        make_data = None

    m, zero = pack(model), np.zeros(3)
    d = make_data(m) if make_data is not None else None       # the sweep's own kernel data (None: before mechanics.data)
    out = {}
    for k, (start, quad, tol, mtol, max_iter) in enumerate(compiled_sweep(model, n_steps)):
        args = (m, start) if d is None else (m, d, start)
        q, r, it, status, lig, con, misc = newton(*args, quad, zero, zero, tol, mtol, max_iter, STEP_LIMIT, MOMENT_WEIGHT)
        key = f"sweep/{k}"
        out[key + "/q"] = q.tolist()
        out[key + "/residual"] = r.tolist()
        out[key + "/iterations"] = int(it)
        out[key + "/status"] = int(status)
        for c in range(lig.shape[1]):
            out[f"{key}/lig{c}"] = lig[:, c].tolist()
        for c in range(con.shape[1]):
            out[f"{key}/con{c}"] = con[:, c].tolist()
        for name, (lo, hi) in MISC_GROUPS.items():
            out[f"{key}/{name}"] = misc[lo:hi].tolist()
    return out


def collect_model(path):
    from knee_fmu import load_model, solve_equilibrium
    from knee_fmu.solve.equilibrium import EquilibriumError
    from knee_fmu.solve.outputs import fmu_outputs
    from knee_fmu.solve.protocols import LOAD_CASES, run_battery

    model = load_model(path)
    out = sweep_solves(model)
    battery = run_battery(model)
    for r in battery.rows:
        out[f"row/{r['case']}/{r['angle_deg']}"] = r["model"]
    for a, res in zip(battery.passive.angles_deg, battery.passive.results):
        out[f"passive/{a:g}/q"] = res.q.tolist()
    for x in battery.laxity:
        out[f"laxity/{x.case}/{x.angle_deg:g}"] = x.value
    for deg in range(0, 101, 5):
        base = solve_equilibrium(model, math.radians(deg))
        cases = {"unloaded": base}
        for case, (load, _, _) in LOAD_CASES.items():
            try:
                cases[case] = solve_equilibrium(model, math.radians(deg), load=load, warm_start=base)
            except EquilibriumError as exc:    # a failure is a result too: its last iterate and residual
                out[f"solve/{deg}/{case}/failed_q"] = np.asarray(exc.last_iterate, float).tolist()
                out[f"solve/{deg}/{case}/failed_residual"] = np.asarray(exc.residual, float).tolist()
        for case, res in cases.items():
            key = f"solve/{deg}/{case}"
            out[key + "/q"] = res.q.tolist()
            out[key + "/ligament_force"] = res.ligament_force.tolist()
            out[key + "/ligament_strain"] = res.ligament_strain.tolist()
            out[key + "/reaction"] = res.reaction_force.tolist() + res.reaction_moment.tolist()
            out[key + "/iterations"] = res.iterations
            for name, value in fmu_outputs(model, res).items():
                out[f"fmu/{deg}/{case}/{name}"] = float(value)
    return out


def family(key):
    """Quantity name of a key, with the angle and case removed (the scale of the comparison)."""
    prefix = next((p for p in MODELS if p and key.startswith(p)), "")
    parts = key[len(prefix):].split("/")
    return prefix + parts[0] + "/" + parts[-1]


RESIDUAL_LIKE = ("fmu/solver.residual", "fmu/knee.reaction.force.x", "fmu/knee.reaction.force.y", "fmu/knee.reaction.force.z",
                 "solve/reaction", "sweep/residual", "solve/failed_residual", "sweep/misc_force", "sweep/misc_moment")
FORCES = ("/ligament_force", ".force")


def compare(old, new, rtol):
    worst = {}
    bad = []
    missing = sorted(set(old) ^ set(new))
    floors = {}
    force_scale = 0.0
    for k, v in old.items():
        a = np.atleast_1d(np.array(v, dtype=float))
        peak = float(np.nanmax(np.abs(a))) if np.any(np.isfinite(a)) else 0.0
        floors[family(k)] = max(floors.get(family(k), 0.0), peak)
        if k.endswith(FORCES) and "reaction" not in k:
            force_scale = max(force_scale, peak)
    for prefix in MODELS:
        for f in RESIDUAL_LIKE:
            floors[prefix + f] = max(floors.get(prefix + f, 0.0), force_scale)
    for k in sorted(set(old) & set(new)):
        a = np.atleast_1d(np.array(old[k], dtype=float))
        b = np.atleast_1d(np.array(new[k], dtype=float))
        if a.shape != b.shape or not np.array_equal(np.isnan(a), np.isnan(b)):
            bad.append((k, "shape or NaN pattern differs", old[k], new[k]))
            continue
        ok = ~np.isnan(a)
        if not ok.any():
            continue
        scale = np.maximum(np.maximum(np.abs(a[ok]), np.abs(b[ok])), floors[family(k)])
        scale = np.where(scale > 0, scale, 1.0)
        diff = np.abs(a[ok] - b[ok])
        rel = float(np.max(diff / scale))
        f = family(k)
        if rel >= worst.get(f, (-1.0, "", 0.0))[0]:
            worst[f] = (rel, k, max(float(np.max(diff)), worst.get(f, (0.0, "", 0.0))[2]))
        else:
            worst[f] = (worst[f][0], worst[f][1], max(float(np.max(diff)), worst[f][2]))
        if rel > rtol:
            bad.append((k, f"relative difference {rel:.3g}", old[k], new[k]))
    return worst, bad, missing


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("baseline", nargs="?", help="saved JSON to compare with")
    ap.add_argument("--save", help="write a fresh run to this JSON instead of comparing")
    ap.add_argument("--rtol", type=float, default=1e-12)
    ap.add_argument("--ignore", action="append", default=[], help="substring of keys to leave out (repeatable)")
    ap.add_argument("--all-models", action="store_true", help="also the planes and the mobile-meniscus models (EXTRA_MODELS)")
    ap.add_argument("--gravity-from", type=float, help="gravity (m/s2) the baseline's body weights were computed with")
    args = ap.parse_args(argv)
    if args.all_models:
        MODELS.update(EXTRA_MODELS)
    new = collect()
    if args.save:
        with open(args.save, "w") as fh:
            json.dump(new, fh)
        print(f"wrote {len(new)} entries to {args.save}")
        return 0
    if not args.baseline:
        ap.error("give a baseline JSON or --save")
    with open(args.baseline) as fh:
        old = json.load(fh)
    keep = [k for k in old if not any(s in k for s in args.ignore)]
    old = {k: old[k] for k in keep}
    new = {k: v for k, v in new.items() if not any(s in k for s in args.ignore)}
    if args.gravity_from:
        from knee_fmu.core.constants import GRAVITY

        for k in old:
            if k.endswith("force_bw") or k.startswith("row/passive_contact_"):
                old[k] = old[k] * args.gravity_from / GRAVITY
    worst, bad, missing = compare(old, new, args.rtol)
    for f, (rel, k, absdiff) in sorted(worst.items(), key=lambda x: -x[1][0])[:25]:
        print(f"{rel:10.3g}  abs {absdiff:10.3g}  {f}  (worst at {k})")
    print(f"max abs difference over every value: {max((w[2] for w in worst.values()), default=0.0):.3g}")
    print(f"{len(old)} entries compared, {len(bad)} beyond rtol {args.rtol:g}, {len(missing)} keys only on one side")
    for k, why, a, b in bad[:40]:
        print(f"DIFF {k}: {why}: {a} -> {b}")
    for k in missing[:20]:
        print(f"ONLY ONE SIDE {k}")
    return 1 if bad or missing else 0


if __name__ == "__main__":
    sys.exit(main())
