#!/usr/bin/env python
"""Checks of the gait co-simulation: step-size convergence, FMU/API consistency, literature.

    python cosim_examples/check_gait.py --out DIR [--fmu-dir dist] [--samples 24]

Runs one gait cycle at 1 ms and at 0.5 ms communication steps (one process;
the reports of both runs go to DIR/run_1ms and DIR/run_0.5ms) and writes
DIR/checks.json and DIR/checks.md:

* step-size convergence: peak stance contact forces (total, medial, lateral)
  at 1 ms and 0.5 ms; passes when every relative difference is within 2 %;
* consistency: at a sample of steps of the 1 ms run, the knee's recorded
  outputs against the Python API (``KneeState.step`` + ``fmu_outputs``) called
  with the inputs the knee received (the gait's outputs of that step, in
  memory, full precision) and the FMU's own continuation (a ``KneeState``
  rebuilt from the coordinates and inputs of the two steps before); max absolute and
  relative difference (relative to max(1, |API value|));
* literature, side by side and not tuned: peak total stance contact vs
  2-3 BW from instrumented implants, swing contact near extension vs the
  seed's 0.6 BW per compartment;
* ``knee.extensor_moment_arm`` over the cycle: range, steps outside
  0.01-0.08 m, and steps where the gait model's guard clamp
  (``rigid_limb_slave.ARM_RANGE``) would act.

The API is called here, in the check, never from the master. Exit status 0
when both runs complete (the check results are in the files, pass or not).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

from knee_fmu import cosim  # noqa: E402
from knee_fmu.report import cosim as cosim_report  # noqa: E402
from knee_fmu.solve.state import KneeInputs, KneeState  # noqa: E402

CYCLE_S = 1.0485           # s, the normative cycle
CONVERGENCE_LIMIT = 0.02   # relative
ARM_PHYSICAL = (0.01, 0.08)  # m, a physical range for the patellar-tendon lever
SECONDARY = ("adduction", "internal_rotation", "anterior", "superior", "lateral")
LOAD = tuple(f"tibia.load.force.{a}" for a in "xyz")
MOMENT = tuple(f"tibia.load.moment.{a}" for a in "xyz")


def _system(system, fmu_dir, step):
    desc = cosim.load_system(system)
    if fmu_dir is not None:
        desc = replace(desc, fmus=tuple(replace(f, path=Path(fmu_dir) / f.path.name) for f in desc.fmus))
    return desc.with_options(step=step, stop_time=desc.start_time + CYCLE_S, iterate=False)


def _param(desc, fmu, name, default):
    return next(f for f in desc.fmus if f.name == fmu).parameters.get(name, default)


def consistency(result: cosim.CosimResult, desc, samples: int) -> dict:
    """Knee outputs of ``samples`` steps against the Python API (see module doc)."""
    import knee_fmu

    model = knee_fmu.load_model()
    body_mass = _param(desc, "Knee", "body_mass", None)
    if body_mass is not None:
        model = model.with_overrides(body_mass=float(body_mass))
    tolerance = float(_param(desc, "Knee", "solver.tolerance", 1e-3))
    col = result.columns
    n = len(col["time"])

    def q_at(k):
        return np.array([col["Gait.knee.flexion"][k], *(col[f"Knee.tibia.{c}"][k] for c in SECONDARY),
                         col["Knee.patella.position"][k]])

    total = col["Knee.contact.medial.force"] + col["Knee.contact.lateral.force"]
    picks = set(np.linspace(1, n - 1, samples).round().astype(int).tolist()) | {int(np.argmax(total))}
    picks.discard(0)
    rows, worst_rel, worst_abs, worst_at = [], 0.0, 0.0, None
    def inputs_at(k):
        load = knee_fmu.TibiaLoad(force=tuple(col[f"Gait.{x}"][k] for x in LOAD),
                                  moment=tuple(col[f"Gait.{x}"][k] for x in MOMENT))
        return KneeInputs(col["Gait.knee.flexion"][k], col["Gait.quadriceps.force"][k], load)

    def state_before(k):
        """The knee FMU's KneeState after step k - 1, rebuilt from the recorded coordinates and inputs."""
        state = KneeState(tolerance=tolerance)
        state.q, state.inputs = q_at(k - 1), inputs_at(k - 1)
        if k >= 2:   # the initial solve (k = 0) has no step before it: no predictor for step 1
            state.q_before, state.last_dt = q_at(k - 2), float(col["time"][k - 1] - col["time"][k - 2])
        return state

    for k in sorted(picks):
        inputs = inputs_at(k)
        kw = dict(quadriceps_force=inputs.quadriceps_force, load=inputs.load, tolerance=tolerance)
        flexion = inputs.flexion
        res = state_before(k).step(model, inputs, float(col["time"][k] - col["time"][k - 1]))
        api = knee_fmu.fmu_outputs(model, res, tuple(col[f"Gait.femur.position.{a}"][k] for a in "xyz"),
                                   tuple(col[f"Gait.femur.rotation.{a}"][k] for a in "zxy"))
        rel_k, abs_k, name_k = 0.0, 0.0, None
        for name, value in api.items():
            key = f"Knee.{name}"
            if key not in col:
                continue
            a, b = float(col[key][k]), float(value)
            d = abs(a - b)
            r = d / max(1.0, abs(b))
            abs_k = max(abs_k, d)
            if r >= rel_k:
                rel_k, name_k = r, name
        # the same solve from the default unloaded guess: differences of the size the tolerance allows
        try:
            cold = knee_fmu.fmu_outputs(model, knee_fmu.solve_equilibrium(model, flexion, **kw),
                                        tuple(col[f"Gait.femur.position.{a}"][k] for a in "xyz"),
                                        tuple(col[f"Gait.femur.rotation.{a}"][k] for a in "zxy"))
            cold_rel = max(abs(float(col[f"Knee.{n}"][k]) - float(v)) / max(1.0, abs(float(v)))
                           for n, v in cold.items() if f"Knee.{n}" in col and not n.startswith("solver."))
        except knee_fmu.EquilibriumError:
            cold_rel = math.nan
        rows.append({"step": k, "time_s": float(col["time"][k]), "max_rel": rel_k, "max_abs": abs_k,
                     "worst_output": name_k, "cold_start_max_rel": cold_rel})
        if rel_k >= worst_rel:
            worst_rel, worst_at = rel_k, (k, name_k)
        worst_abs = max(worst_abs, abs_k)
    compared = sorted(f"Knee.{n}" for n in api if f"Knee.{n}" in col)
    colds = [r["cold_start_max_rel"] for r in rows if math.isfinite(r["cold_start_max_rel"])]
    return {"samples": len(rows), "outputs_compared": len(compared), "solver_tolerance_N": tolerance,
            "max_rel_diff": worst_rel, "max_abs_diff": worst_abs,
            "cold_start_max_rel_diff": max(colds) if colds else math.nan,
            "cold_start_failures": len(rows) - len(colds),
            "worst": {"step": worst_at[0], "output": worst_at[1]} if worst_at else None,
            "warm_start": "FMU chain: KneeState rebuilt from the recorded coordinates and inputs of the two steps before",
            "rows": rows}


def moment_arm(result: cosim.CosimResult) -> dict:
    from knee_fmu.fmu.rigid_limb_slave import ARM_RANGE

    arm = result.array("Knee.knee.extensor_moment_arm")
    lo, hi = ARM_PHYSICAL
    return {"min_m": float(arm.min()), "max_m": float(arm.max()), "samples": int(arm.size),
            "physical_range_m": list(ARM_PHYSICAL),
            "outside_physical_range": int(np.sum((arm < lo) | (arm > hi))),
            "guard_range_m": list(ARM_RANGE),
            "guard_clamp_fired": int(np.sum((arm < ARM_RANGE[0]) | (arm > ARM_RANGE[1])))}


def run_checks(out_dir, fmu_dir=None, system=HERE / "gait_system.toml", samples=24, progress=False) -> dict:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs, summaries = {}, {}
    for label, step in (("1ms", 1e-3), ("0.5ms", 5e-4)):
        desc = _system(system, fmu_dir, step)
        result = cosim.run_system(desc, progress=progress)
        body_mass = float(_param(desc, "Gait", "body_mass", 77.5))
        summaries[label] = cosim_report.write_gait_report(result, out / f"run_{label}", body_mass,
                                                   extra={"step_s": step, "ordering": desc.ordering,
                                                          "iterate": desc.iterate})
        runs[label] = (desc, result)
        if not result.completed:
            raise RuntimeError(f"{label} run stopped: {result.message}")
    a, b = summaries["1ms"], summaries["0.5ms"]
    conv = {}
    for k in ("peak_total_contact_bw", "peak_medial_contact_bw", "peak_lateral_contact_bw"):
        conv[k] = {"1ms": a[k], "0.5ms": b[k], "rel_diff": abs(a[k] - b[k]) / abs(b[k])}
    # whole curves: the 0.5 ms run's every other point lies on the 1 ms grid
    r1, r05 = runs["1ms"][1], runs["0.5ms"][1]
    bw = float(_param(runs["1ms"][0], "Gait", "body_mass", 77.5)) * 9.80665
    curve = {}
    for side in ("medial", "lateral"):
        x1 = r1.array(f"Knee.contact.{side}.force")
        x05 = r05.array(f"Knee.contact.{side}.force")[::2][:x1.size]
        curve[f"{side}_max_abs_diff_bw"] = float(np.max(np.abs(x1 - x05)) / bw)
    conv["curves"] = curve
    conv["limit"] = CONVERGENCE_LIMIT
    conv["pass"] = all(conv[k]["rel_diff"] <= CONVERGENCE_LIMIT for k in conv if k.startswith("peak"))
    checks = {
        "step_convergence": conv,
        "consistency": consistency(r1, runs["1ms"][0], samples),
        "literature": {
            "peak_total_contact_bw": {"model": a["peak_total_contact_bw"], "literature": "2-3 BW",
                                      "source": cosim_report.LITERATURE["peak_total_contact_bw"][1],
                                      "medial_share_at_peak": _medial_share(r1)},
            "swing_extension_bw": {"model_medial": a.get("swing_extension_medial_bw", math.nan),
                                   "model_lateral": a.get("swing_extension_lateral_bw", math.nan),
                                   "samples": a.get("swing_extension_samples", 0),
                                   "literature": 0.6, "source": cosim_report.LITERATURE["swing_extension_bw"][1]},
            "swing_peak_flexion_bw": {"flexion_deg": a.get("swing_peak_flexion_deg", math.nan),
                                      "model_medial": a.get("swing_peak_flexion_medial_bw", math.nan),
                                      "model_lateral": a.get("swing_peak_flexion_lateral_bw", math.nan),
                                      "literature": "seed 60 deg: 0.2 / 0.1; implant 0.22"},
            "note": "reported side by side, not tuned to the literature",
        },
        "extensor_moment_arm": {"1ms": moment_arm(r1), "0.5ms": moment_arm(r05)},
        "runs": {k: {f: v[f] for f in ("steps", "discarded_steps", "wall_s", "real_time_factor", "completed")}
                 for k, v in summaries.items()},
    }
    (out / "checks.json").write_text(json.dumps(checks, indent=2, allow_nan=True))
    (out / "checks.md").write_text(to_markdown(checks))
    return checks


def _medial_share(result) -> float:
    med, lat = result.array("Knee.contact.medial.force"), result.array("Knee.contact.lateral.force")
    stance = result.array("Gait.gait.in_stance") > 0.5
    i = np.flatnonzero(stance)[np.argmax((med + lat)[stance])]
    return float(med[i] / (med[i] + lat[i]))


def to_markdown(c: dict) -> str:
    conv, cons, lit, arm = c["step_convergence"], c["consistency"], c["literature"], c["extensor_moment_arm"]
    L = ["# Gait co-simulation checks", "",
         "## Step-size convergence (1 ms vs 0.5 ms communication steps)", "",
         "| peak in stance | 1 ms (BW) | 0.5 ms (BW) | relative difference |", "|---|---|---|---|"]
    for k, label in (("peak_total_contact_bw", "total"), ("peak_medial_contact_bw", "medial"),
                     ("peak_lateral_contact_bw", "lateral")):
        L.append(f"| {label} | {conv[k]['1ms']:.4f} | {conv[k]['0.5ms']:.4f} | {100 * conv[k]['rel_diff']:.3f} % |")
    L += ["", f"Within {100 * conv['limit']:.0f} %: **{'yes' if conv['pass'] else 'no'}**. Largest difference of "
          f"the whole contact curves on the common 1 ms grid: medial {conv['curves']['medial_max_abs_diff_bw']:.4f} BW, "
          f"lateral {conv['curves']['lateral_max_abs_diff_bw']:.4f} BW.", "",
          "## Consistency: KneeModel.fmu vs the Python API", "",
          f"{cons['samples']} steps of the 1 ms run, {cons['outputs_compared']} recorded knee outputs each, "
          f"the API called with the inputs the knee received and the FMU's warm-start chain "
          f"(solver tolerance {cons['solver_tolerance_N']:g} N).", "",
          f"- max relative difference (relative to max(1, |value|)): **{cons['max_rel_diff']:.3g}**"
          + (f" ({cons['worst']['output']}, step {cons['worst']['step']})" if cons["worst"] and cons["max_rel_diff"] > 0
             else ""),
          f"- max absolute difference: {cons['max_abs_diff']:.3g} (SI units)",
          f"- for scale, the same solves started from the default unloaded guess instead (not the FMU's chain): "
          f"max relative difference {cons['cold_start_max_rel_diff']:.3g} (solver outputs excluded; "
          f"{cons['cold_start_failures']} did not converge)", "",
          "## Literature, side by side (not tuned)", "",
          "| quantity | model | literature |", "|---|---|---|",
          f"| peak total tibiofemoral contact in stance | {lit['peak_total_contact_bw']['model']:.2f} BW "
          f"(medial {100 * lit['peak_total_contact_bw']['medial_share_at_peak']:.0f} % at the peak) | "
          f"2-3 BW, medial carrying most ({lit['peak_total_contact_bw']['source']}) |",
          f"| swing, flexion 0-10 deg: medial / lateral | {lit['swing_extension_bw']['model_medial']:.2f} / "
          f"{lit['swing_extension_bw']['model_lateral']:.2f} BW ({lit['swing_extension_bw']['samples']} steps) | "
          "0.6 / 0.6 BW (seed, passive flexion at 5 deg; same as swing-phase implant data) |",
          f"| swing, peak flexion {lit['swing_peak_flexion_bw']['flexion_deg']:.0f} deg: medial / lateral | "
          f"{lit['swing_peak_flexion_bw']['model_medial']:.2f} / {lit['swing_peak_flexion_bw']['model_lateral']:.2f} BW | "
          f"{lit['swing_peak_flexion_bw']['literature']} |", "",
          "## knee.extensor_moment_arm over the cycle", "",
          "| run | min (m) | max (m) | steps outside 0.01-0.08 m | guard clamp fired (outside "
          f"{arm['1ms']['guard_range_m'][0]}-{arm['1ms']['guard_range_m'][1]} m) |", "|---|---|---|---|---|"]
    for k, m in arm.items():
        L.append(f"| {k} | {m['min_m']:.4f} | {m['max_m']:.4f} | {m['outside_physical_range']} of {m['samples']} | "
                 f"{m['guard_clamp_fired']} |")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--fmu-dir", default=None, help="directory holding the two FMUs (default dist/)")
    ap.add_argument("--system", default=str(HERE / "gait_system.toml"))
    ap.add_argument("--samples", type=int, default=24, help="steps compared with the Python API")
    args = ap.parse_args(argv)
    fmu_dir = Path(args.fmu_dir).resolve() if args.fmu_dir else ROOT / "dist"
    try:
        run_checks(args.out, fmu_dir, Path(args.system), args.samples)
    except (RuntimeError, cosim.SystemDescriptionError) as exc:
        print(exc, file=sys.stderr)
        return 1
    print((Path(args.out) / "checks.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
