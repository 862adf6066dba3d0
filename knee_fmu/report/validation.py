"""Validation report: JSON with every number, CSV tables, PNG plots and a Markdown table."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from ..core import literature as lit
from .constraints import constraint_checks

#: how the report names a model's tibial contact (tibia_surface.kind) and menisci (meniscus.kind)
CONTACT_KINDS = {"planes": "two sloped plateau planes", "height_field": "conforming tibial height field"}
MENISCUS_KINDS = {"none": "none (cartilage on cartilage only)", "rim": "fixed meniscal rims", "mobile": "mobile medial meniscus (horn springs)"}


def model_kinds(model) -> dict:
    """The model file, its tibial contact kind and its meniscus kind, as the reports name them."""
    surface = getattr(model, "tibia_surface", "planes")
    meniscus = getattr(model, "meniscus", "none")
    return {"model": str(model.source), "name": Path(str(model.source)).name, "contact": surface, "meniscus": meniscus,
            "contact_text": f"{CONTACT_KINDS.get(surface, surface)} (tibia_surface.kind = \"{surface}\")",
            "meniscus_text": f"{MENISCUS_KINDS.get(meniscus, meniscus)} (meniscus.kind = \"{meniscus}\")"}


def model_line(source, contact=None, meniscus=None) -> str:
    """``Model file `path`: tibial contact ...; menisci ...`` for a study report (kinds from the model's measures)."""
    kinds = {"contact": contact or "planes", "meniscus": meniscus or "none"}
    return (f"Model file `{source}`; tibial contact: {CONTACT_KINDS.get(kinds['contact'], kinds['contact'])} "
            f"(tibia_surface.kind = \"{kinds['contact']}\"); menisci: {MENISCUS_KINDS.get(kinds['meniscus'], kinds['meniscus'])} "
            f"(meniscus.kind = \"{kinds['meniscus']}\").")


def contact_scope(kinds) -> str:
    """What the model's contact force and area include, in words true to the model."""
    if kinds["meniscus"] == "none":
        return "the model has no menisci: its contact is cartilage on cartilage"
    return (f"the model's contact force and area include its {MENISCUS_KINDS[kinds['meniscus']]}' share "
            "(meniscus force per compartment in the profile table)")


def _fmt(v):
    return "n/a" if v is None else (f"{v:.2f}" if isinstance(v, float) else str(v))


def markdown_table(rows):
    lines = ["| case | angle (deg) | model | unit | literature range | seed model | inside | note |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        angle = "all" if r["angle_deg"] is None else f"{r['angle_deg']:.0f}"
        lines.append(f"| {r['case']} | {angle} | {_fmt(r['model'])} | {r['unit']} | {r['lit_min']:g} to {r['lit_max']:g} "
                     f"| {_fmt(r['seed'])} | {'inside' if r['inside'] else 'OUTSIDE'} | {r['note']} |")
    return "\n".join(lines)


def constraint_table(checks):
    """Markdown table of the physiological constraints (knee_fmu.report.constraints.constraint_checks)."""
    lines = ["| constraint | model | limit | pass | where |", "|---|---|---|---|---|"]
    for c in checks:
        lines.append(f"| {c['name']} | {c['value']:.3g} {c['unit']} | {c['limit']} {c['unit']} | "
                     f"{'pass' if c['passed'] else 'FAIL'} | {c['detail']} |")
    return "\n".join(lines)


def passive_profile(model, battery, step_deg=10.0):
    """Passive flexion every ``step_deg``: rotations (deg), per compartment force (BW), area (mm2),
    mean and peak pressure (MPa) and centre of pressure AP position (mm, tibia frame). List of dicts."""
    from ..solve.protocols import GRAVITY

    bw = model.body_mass * GRAVITY
    rows = []
    for a, r in zip(battery.passive.angles_deg, battery.passive.results):
        if abs(a / step_deg - round(a / step_deg)) > 1e-9:
            continue
        row = {"flexion_deg": float(a), "adduction_deg": float(np.degrees(r.q[1])), "internal_rotation_deg": float(np.degrees(r.q[2]))}
        for side in ("medial", "lateral"):
            c = r.contact[side]
            row[f"{side}_force_bw"] = float(c.force / bw)
            row[f"{side}_meniscus_force_bw"] = float(c.meniscus_force / bw)
            row[f"{side}_area_mm2"] = float(1e6 * c.area)
            row[f"{side}_mean_pressure_mpa"] = float(c.force / c.area / 1e6) if c.area > 0 else 0.0
            row[f"{side}_peak_pressure_mpa"] = float(c.peak_pressure / 1e6)
            row[f"{side}_cop_ap_mm"] = float(1e3 * c.cop[0]) if np.isfinite(c.cop[0]) else None
        rows.append(row)
    return rows


def profile_table(rows):
    """Markdown table of :func:`passive_profile`."""
    head = ("| flexion (deg) | adduction (deg) | IR (deg) | medial (BW) | lateral (BW) | medial / lateral on the menisci (BW) | "
            "medial mean/peak (MPa) | lateral mean/peak (MPa) | medial area (mm2) | lateral area (mm2) | medial CoP AP (mm) | "
            "lateral CoP AP (mm) |")
    lines = [head, "|" + "---|" * 12]
    f = lambda v: "n/a" if v is None else f"{v:.1f}"  # noqa: E731
    for r in rows:
        lines.append(f"| {r['flexion_deg']:.0f} | {r['adduction_deg']:.2f} | {r['internal_rotation_deg']:.2f} | {r['medial_force_bw']:.3f} | "
                     f"{r['lateral_force_bw']:.3f} | {r['medial_meniscus_force_bw']:.3f} / {r['lateral_meniscus_force_bw']:.3f} | "
                     f"{r['medial_mean_pressure_mpa']:.2f}/{r['medial_peak_pressure_mpa']:.2f} | "
                     f"{r['lateral_mean_pressure_mpa']:.2f}/{r['lateral_peak_pressure_mpa']:.2f} | {r['medial_area_mm2']:.0f} | "
                     f"{r['lateral_area_mm2']:.0f} | {f(r['medial_cop_ap_mm'])} | {f(r['lateral_cop_ap_mm'])} |")
    return "\n".join(lines)


PROFILE_ANGLES_DEG = (0, 30, 60, 90)


def stiffness_time(model, repeat=5, flexion_deg=30.0):
    """Median wall time (s) of the seed's stiffness simulation (+/-100 N drawer from the unloaded state) at ``flexion_deg``."""
    import statistics
    import time

    from ..solve.protocols import stiffness_simulation

    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        stiffness_simulation(model, np.radians(flexion_deg))
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def model_measures(model, battery, wall_s=None, stiffness_s=None) -> dict:
    """The numbers one model is compared by (units in the keys; JSON-safe).

    Battery rows inside, the physiological constraints, passive internal rotation and adduction every
    10 deg (deg) and the IR change 0 -> end, the largest bundle strains (%), medial/lateral centre-of-pressure
    travel (mm, tibia frame, + anterior), compartment force (BW), area (mm2) and mean/peak pressure (MPa)
    at :data:`PROFILE_ANGLES_DEG` and their maxima over passive flexion, battery and stiffness-simulation time (s).
    """
    checks = constraint_checks(model, battery)
    s = battery.passive.series(model)
    fl = np.asarray(s["flexion_deg"], float)
    ir, add = np.asarray(s["internal_rotation_deg"], float), np.asarray(s["adduction_deg"], float)
    prof = passive_profile(model, battery, step_deg=1.0)
    by_angle = {int(round(r["flexion_deg"])): r for r in prof}
    cop = {side: np.array([r.contact[side].cop[0] for r in battery.passive.results], float) for side in ("medial", "lateral")}
    rows = {(r["case"], r["angle_deg"]): r for r in battery.rows}
    max_strain = {r["case"].replace("_max_strain", ""): r["model"] for r in battery.rows if r["case"].endswith("_max_strain")}
    out = {
        "model": str(model.source), "name": Path(str(model.source)).name, "tibia_surface": getattr(model, "tibia_surface", "planes"),
        "meniscus": getattr(model, "meniscus", "none"),
        "rows_inside": int(sum(r["inside"] for r in battery.rows)), "rows_total": len(battery.rows),
        "constraints": checks, "constraints_passed": int(sum(c["passed"] for c in checks)),
        "passive_end_deg": float(fl[-1]),
        "ir_deg": {int(round(a)): float(v) for a, v in zip(fl, ir) if abs(a / 10 - round(a / 10)) < 1e-6},
        "adduction_deg": {int(round(a)): float(v) for a, v in zip(fl, add) if abs(a / 10 - round(a / 10)) < 1e-6},
        "ir_change_deg": float(ir[-1] - ir[0]),
        "adduction_change_deg": float(add[-1] - add[0]),
        "max_strain_pct": {"battery": float(checks[0]["value"]), "where": checks[0]["detail"], **max_strain},
        "cop_end_minus_start_mm": {side: float(1e3 * (c[-1] - c[0])) if np.all(np.isfinite(c[[0, -1]])) else None
                                   for side, c in cop.items()},
        "profile": {a: by_angle[a] for a in PROFILE_ANGLES_DEG if a in by_angle},
        "battery_wall_s": wall_s, "stiffness_simulation_s": stiffness_s,
        "rows_outside": [r for r in battery.rows if not r["inside"]],
    }
    for side in ("medial", "lateral"):
        for key in ("mean_pressure_mpa", "peak_pressure_mpa", "area_mm2", "force_bw"):
            vals = np.array([r[f"{side}_{key}"] for r in prof], float)
            k = int(np.nanargmax(vals))
            out[f"max_{side}_{key}"] = {"value": float(vals[k]), "flexion_deg": float(prof[k]["flexion_deg"])}
    out["passive_max_strain_row"] = rows.get(("passive_max_strain", None), {}).get("model")
    return out


def comparison_table(results) -> str:
    """Markdown table of :func:`model_measures`, one column per model."""
    f = lambda v, spec=".2f": "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)  # noqa: E731
    lines = ["| measure | " + " | ".join(f"`{r['name']}`" for r in results) + " |", "|---|" + "---|" * len(results)]

    def row(label, values):
        lines.append(f"| {label} | " + " | ".join(values) + " |")

    row("model file", [f"`{r['model']}`" for r in results])
    row("tibial contact (tibia_surface.kind)", [CONTACT_KINDS.get(r["tibia_surface"], r["tibia_surface"]) for r in results])
    row("menisci (meniscus.kind)", [MENISCUS_KINDS.get(r.get("meniscus", "none"), r.get("meniscus")) for r in results])
    row("battery rows inside", [f"**{r['rows_inside']} of {r['rows_total']}**" for r in results])
    row("physiological constraints holding", [f"{r['constraints_passed']} of {len(r['constraints'])}" for r in results])
    for k, c in enumerate(results[0]["constraints"]):
        row(f"&nbsp;&nbsp;{c['name']}", [f"{r['constraints'][k]['value']:.3g} {r['constraints'][k]['unit']} "
                                         f"{'pass' if r['constraints'][k]['passed'] else 'FAIL'} ({r['constraints'][k]['detail']})"
                                         for r in results])
    row(f"passive IR change 0 -> end (deg; target >= +{lit.PASSIVE_IR_CHANGE_MIN_DEG:g})",
        [f"{f(r['ir_change_deg'], '+.2f')} (0 -> {r['passive_end_deg']:.0f})" for r in results])
    row("passive adduction change 0 -> end (deg)", [f(r["adduction_change_deg"], "+.2f") for r in results])
    for a in range(0, 101, 10):
        row(f"passive IR / adduction at {a} deg (deg)",
            [f"{f(r['ir_deg'].get(a), '+.1f')} / {f(r['adduction_deg'].get(a), '+.1f')}" for r in results])
    row("largest bundle strain, whole battery (%)", [f"{r['max_strain_pct']['battery']:.2f} ({r['max_strain_pct']['where']})" for r in results])
    for case in ("passive", "anterior_100N", "posterior_100N", "internal_5Nm", "external_5Nm", "adduction_10Nm", "abduction_10Nm"):
        row(f"&nbsp;&nbsp;largest strain, {case} (%)", [f(r["max_strain_pct"].get(case)) for r in results])
    for side in ("medial", "lateral"):
        row(f"{side} CoP AP travel 0 -> end (mm, + anterior)", [f(r["cop_end_minus_start_mm"][side], "+.1f") for r in results])
    for a in PROFILE_ANGLES_DEG:
        for side in ("medial", "lateral"):
            row(f"{side} at {a} deg: force (BW) / area (mm2) / mean / peak pressure (MPa)",
                [(lambda p: f"{p[side + '_force_bw']:.3f} / {p[side + '_area_mm2']:.0f} / {p[side + '_mean_pressure_mpa']:.2f} / "
                  f"{p[side + '_peak_pressure_mpa']:.2f}")(r["profile"][a]) if a in r["profile"] else "n/a" for r in results])
    for side in ("medial", "lateral"):
        for key, lab in (("mean_pressure_mpa", "largest mean pressure"), ("peak_pressure_mpa", "largest peak pressure")):
            row(f"{side} {lab} in passive flexion (MPa)",
                [f"{r[f'max_{side}_{key}']['value']:.2f} at {r[f'max_{side}_{key}']['flexion_deg']:.0f} deg" for r in results])
    row("battery wall time, kernels already loaded (s)", [f(r["battery_wall_s"], ".2f") for r in results])
    row("stiffness simulation, median (ms)", [f(None if r["stiffness_simulation_s"] is None else 1e3 * r["stiffness_simulation_s"], ".2f")
                                                 for r in results])
    return "\n".join(lines)


def summary_lines(measures) -> list:
    """The few lines ``knee-fmu validate`` prints per model: rows, constraints, IR change, largest strain, pressure."""
    out = []
    for m in measures:
        failed = [c["name"] for c in m["constraints"] if not c["passed"]]
        out.append(f"{m['name']}: {m['rows_inside']} of {m['rows_total']} rows inside; "
                   f"{m['constraints_passed']} of {len(m['constraints'])} constraints hold"
                   + (f" (failing: {'; '.join(failed)})" if failed else "")
                   + f"; passive IR change 0->{m['passive_end_deg']:.0f} deg {m['ir_change_deg']:+.1f} deg; "
                   f"largest strain {m['max_strain_pct']['battery']:.1f} % ({m['max_strain_pct']['where']}); "
                   f"largest mean pressure medial {m['max_medial_mean_pressure_mpa']['value']:.1f} / "
                   f"lateral {m['max_lateral_mean_pressure_mpa']['value']:.1f} MPa")
    return out


def write_validation(model, battery, out_dir, wall_s=None, compare=(), stiffness_s=None, compile_s=None):
    """Write validation.json, passive_flexion.csv, laxity.csv, report.md and the plots into out_dir.

    ``compare``: (model, battery, wall_s, stiffness_s) of other models, reported side by side with this one
    (comparison table, their constraint tables and model_comparison.png). ``wall_s``: the battery's time with the
    kernels loaded; ``compile_s``: the kernel loading (or first-install compilation) before it, reported apart.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    series = battery.passive.series(model)
    _write_tables(out, series, battery)
    doc, measures = _validation_doc(model, battery, series, wall_s, compare, stiffness_s, compile_s)
    (out / "validation.json").write_text(json.dumps(doc, indent=1))
    plots = write_plots(model, battery, out)
    if compare:
        from .plotting import save

        plots.append(save(comparison_figure([(model, battery)] + [(c[0], c[1]) for c in compare]), out / "model_comparison.png"))
    md = _report_lines(model, battery, series, doc, measures, wall_s, compile_s)
    md += [f"![{p.stem}]({p.name})" for p in plots]
    (out / "report.md").write_text("\n".join(md) + "\n")
    return out / "validation.json"


def _write_tables(out, series, battery):
    """passive_flexion.csv (the passive series) and laxity.csv (one row per laxity case) into out."""
    with open(out / "passive_flexion.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        keys = list(series)
        w.writerow(keys)
        for i in range(len(series["flexion_deg"])):
            w.writerow([f"{series[k][i]:.6g}" for k in keys])
    with open(out / "laxity.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["case", "angle_deg", "value", "unit", "most_strained", "max_strain_pct"])
        for x in battery.laxity:
            w.writerow([x.case, f"{x.angle_deg:.0f}", f"{x.value:.6g}", x.unit, x.most_strained, f"{100 * x.max_strain:.4g}"])


def _validation_doc(model, battery, series, wall_s, compare, stiffness_s, compile_s):
    """(validation.json's content, the measures of this model and of the compared ones)."""
    inside = sum(r["inside"] for r in battery.rows)
    checks = constraint_checks(model, battery)
    profile = passive_profile(model, battery)
    doc = {
        "model": model.source, "mesh_faces": model.n_faces, "quadriceps_tone_N": model.quadriceps_tone,
        "rows": battery.rows, "rows_inside": inside, "rows_total": len(battery.rows),
        "passive_flexion": {k: np.asarray(v).tolist() for k, v in series.items()},
        "passive_max_converged_deg": float(series["flexion_deg"][-1]),
        "laxity": [{"case": x.case, "angle_deg": x.angle_deg, "value": None if not np.isfinite(x.value) else x.value,
                    "unit": x.unit, "most_strained": x.most_strained,
                    "max_strain": None if not np.isfinite(x.max_strain) else x.max_strain} for x in battery.laxity],
        "wall_s": wall_s, "kernel_compile_s": compile_s,
        "model_kinds": {k: v for k, v in model_kinds(model).items() if not k.endswith("_text")},
        "constraints": checks, "constraints_hold": all(c["passed"] for c in checks),
        "passive_profile": profile,
    }
    measures = [model_measures(model, battery, wall_s, stiffness_s)] + [model_measures(*c) for c in compare]
    doc["measures"] = measures[0]
    doc["compare"] = measures[1:]
    return doc, measures


def _report_lines(model, battery, series, doc, measures, wall_s, compile_s):
    """report.md's lines before the figures: the battery table, the constraints, the passive profile and, with
    compared models, the side-by-side tables."""
    inside, checks, profile = doc["rows_inside"], doc["constraints"], doc["passive_profile"]
    kinds = model_kinds(model)
    md = ["# knee_fmu validation battery\n",
          f"Model file `{model.source}`; tibial contact: {kinds['contact_text']}; menisci: {kinds['meniscus_text']}. "
          f"{model.n_faces} femoral faces, vastii tone {model.quadriceps_tone:g} N, "
          f"body mass {model.body_mass:g} kg. Passive flexion converged to {series['flexion_deg'][-1]:.0f} deg."
          + (f" Battery wall time {wall_s:.2f} s" if wall_s is not None else "")
          + (f" (kernels loaded or compiled before it, not counted: {compile_s:.1f} s)" if compile_s is not None else "")
          + ("." if wall_s is not None or compile_s is not None else "") + "\n",
          f"**{inside} of {len(battery.rows)} rows inside the literature range.**\n",
          *[f"- {line}" for line in summary_lines(measures)], "",
          markdown_table(battery.rows), "\n",
          "## Physiological constraints\n",
          f"**{sum(c['passed'] for c in checks)} of {len(checks)} constraints hold.**\n",
          constraint_table(checks), "\n",
          "## Passive flexion every 10 deg\n",
          "Reference values: internal rotation "
          f"{lit.PASSIVE_END_TARGETS['passive_internal_rotation'][1]:g} +/- {lit.PASSIVE_END_TARGETS['passive_internal_rotation'][2]:g} deg "
          f"and adduction {lit.PASSIVE_END_TARGETS['passive_adduction'][1]:g} +/- {lit.PASSIVE_END_TARGETS['passive_adduction'][2]:g} deg "
          "at the most flexed angle (seed); compartment force "
          + ", ".join(f"{v[0]:g} +/- {lit.CONTACT_TOLERANCE:g} BW at {a} deg" for a, s in lit.CONTACT_TARGETS.items() for v in [s['medial']])
          + f" (swing-phase implant data). Contact area and pressure for scale ({contact_scope(kinds)}): "
          f"{lit.CADAVER_CONTACT['source']}: per compartment "
          + ", ".join(f"{a:.0f} mm2 ({k})" for k, a in lit.CADAVER_COMPARTMENT_AREA_MM2.items()) + "; mean "
          + ", ".join(f"{p:.1f} MPa ({k})" for k, p in lit.CADAVER_MEAN_PRESSURE_MPA.items()) + "; peak "
          + ", ".join(f"{p:g} MPa ({k})" for k, p in lit.CADAVER_CONTACT["peak_pressure_MPa"].items()) + ".\n",
          profile_table(profile), "\n"]
    if len(measures) > 1:
        md += [f"## Side by side: {', '.join(m['name'] for m in measures)}\n",
               "Each model runs the same battery and the same physiological constraints; pressures are each model's "
               "contact (cartilage, and the meniscal rims where its menisci row names them), for scale: "
               f"{lit.CADAVER_CONTACT['source']}: whole-knee area "
               + ", ".join(f"{a:g} mm2 ({k})" for k, a in lit.CADAVER_CONTACT["area_total_mm2"].items())
               + ", peak pressure " + ", ".join(f"{p:g} MPa ({k})" for k, p in lit.CADAVER_CONTACT["peak_pressure_MPa"].items())
               + ", mean " + ", ".join(f"{p:.1f} MPa ({k})" for k, p in lit.CADAVER_MEAN_PRESSURE_MPA.items()) + ".\n",
               comparison_table(measures), "\n"]
        for m in measures[1:]:
            md += [f"### Physiological constraints, `{m['name']}`\n", constraint_table(m["constraints"]), "\n",
                   f"Rows outside, `{m['name']}`: " + (", ".join(
                       f"{r['case']} {'all' if r['angle_deg'] is None else format(r['angle_deg'], '.0f')}"
                       + (f" ({r['model']:.2f} {r['unit']}, range {r['lit_min']:g} to {r['lit_max']:g})" if r["model"] is not None else " (no solve)")
                       for r in m["rows_outside"]) or "none") + "\n"]
    return md


LAXITY_PANELS = ((("anterior_100N", "posterior_100N"), "AP drawer, 100 N", "tibial translation (mm)"),
                 (("internal_5Nm", "external_5Nm"), "axial torque, 5 N.m", "tibial rotation (deg)"),
                 (("adduction_10Nm", "abduction_10Nm"), "varus-valgus moment, 10 N.m", "ab/adduction rotation (deg)"))
_ROT_REL = "change from full extension"


def _case_label(case):
    """'anterior_100N' -> 'anterior 100 N', 'internal_5Nm' -> 'internal 5 N.m'."""
    name, load = case.split("_")
    return f"{name} {load[:-2]} N.m" if load.endswith("Nm") else f"{name} {load[:-1]} N"


def _legend_below(ax, ncol=1, dy=-0.16):
    from .plotting import LEGEND_FONTSIZE

    ax.legend(fontsize=LEGEND_FONTSIZE, ncol=ncol, loc="upper center", bbox_to_anchor=(0.5, dy), frameon=False)


def _contact_references(ax, boxes=True):
    """Implant swing-phase values (box or error bar, +/- tolerance) and the seed model's values, with legend entries."""
    from .plotting import COMPARTMENT_COLORS, LITERATURE_COLOR

    for k, (angle, sides) in enumerate(lit.CONTACT_TARGETS.items()):
        v = sides["medial"][0]
        lab = f"implant swing data +/- {lit.CONTACT_TOLERANCE:g} BW (seed ref. [14])" if k == 0 else None
        if boxes:
            ax.fill_between([angle - 2, angle + 2], v - lit.CONTACT_TOLERANCE, v + lit.CONTACT_TOLERANCE,
                            color=LITERATURE_COLOR, alpha=0.45, lw=0, label=lab)
        else:
            ax.errorbar([angle], [v], yerr=[lit.CONTACT_TOLERANCE], fmt="D", color="darkgoldenrod", capsize=4, ms=4, label=lab)
        for side in ("medial", "lateral"):
            ax.plot([angle], [sides[side][1]], "x", color=COMPARTMENT_COLORS[side], ms=8, mew=1.8,
                    label=f"seed model {side}" if k == 0 else None)


def _rotations(ax, fl, s, rel_to_extension=True):
    """Secondary rotations and the seed's end-of-range values (+/- deviation), colour-matched."""
    for (key, case, lab), colour in zip((("adduction_deg", "passive_adduction", "adduction"),
                                         ("internal_rotation_deg", "passive_internal_rotation", "internal rotation")),
                                        ("tab:blue", "tab:orange")):
        y = np.asarray(s[key], float)
        ax.plot(fl, y - y[0] if rel_to_extension else y, color=colour, label=f"model {lab}")
        unit, seed, dev = lit.PASSIVE_END_TARGETS[case]
        ax.errorbar([fl[-1]], [seed], yerr=[dev], fmt="s", color=colour, capsize=4, mfc="white", mew=1.5,
                    label=f"reference {lab} at {fl[-1]:.0f} deg: seed +/- max. cadaver deviation")
    ax.axhline(0, color="k", lw=0.5)
    ax.set(xlabel="flexion (deg)", ylabel=f"rotation, {_ROT_REL} (deg)", title="passive secondary rotations")


def _cadaver_marks(ax, kind, x, peaks=True):
    """Loaded-cadaver reference (Fukubayashi & Kurosawa 1980, 1000 N at 0 deg) at flexion ``x``: per-compartment
    area (``kind`` 'area') or mean and peak pressure ('pressure'), intact and with the menisci removed."""
    ref = lit.CADAVER_CONTACT
    for state, marker in (("intact", "^"), ("menisci removed", "v")):
        if kind == "area":
            ax.plot([x], [lit.CADAVER_COMPARTMENT_AREA_MM2[state]], marker, color="darkgoldenrod", ms=8, ls="none",
                    label=f"cadaver 1000 N total, {state}: half the whole-knee area ({ref['source'].split(' (')[0]})")
        else:
            ax.plot([x], [lit.CADAVER_MEAN_PRESSURE_MPA[state]], marker, color="darkgoldenrod", ms=8, ls="none",
                    label=f"cadaver 1000 N, {state}: mean = load / area ({ref['source'].split(' (')[0]})")
            if peaks:
                ax.plot([x], [ref["peak_pressure_MPa"][state]], marker, color="darkgoldenrod", mfc="white", mew=1.5, ms=8, ls="none",
                        label=f"cadaver 1000 N, {state}: peak ({ref['source'].split(' (')[0]})")


def _area_inset(ax, first, flexion):
    """The loaded cadaver's per-compartment areas (about ten times the model's unloaded ones) in an inset on a log
    scale beside the model's at ``flexion``, so that the main axes keep the model's scale."""
    from .plotting import COMPARTMENT_COLORS

    ref = lit.CADAVER_CONTACT
    labels = ["model\nmedial", "model\nlateral"] + [f"cadaver\n{k}" for k in lit.CADAVER_COMPARTMENT_AREA_MM2]
    values = [first["medial_area_mm2"], first["lateral_area_mm2"], *lit.CADAVER_COMPARTMENT_AREA_MM2.values()]
    colours = [COMPARTMENT_COLORS["medial"], COMPARTMENT_COLORS["lateral"]] + ["darkgoldenrod"] * len(lit.CADAVER_COMPARTMENT_AREA_MM2)
    top = max(max(float(line.get_ydata().max()) for line in ax.get_lines() if len(line.get_ydata())), 1.0)
    ax.set_ylim(0.0, 1.9 * top)               # room above the model's curves for the inset
    ins = ax.inset_axes([0.30, 0.60, 0.45, 0.30])
    ins.bar(range(len(values)), [max(v, 1e-3) for v in values], color=colours)
    ins.set_yscale("log")
    ins.set_xticks(range(len(values)), labels, fontsize=6)
    ins.tick_params(axis="y", labelsize=6)
    ins.set_title(f"at {flexion:.0f} deg, mm2 (log): cadaver 1000 N = half the whole-knee area", fontsize=6)
    for k, v in enumerate(values):
        ins.text(k, max(v, 1e-3), f"{v:.0f}", ha="center", va="bottom", fontsize=6)
    ins.set_ylim(top=max(values) * 3)
    ax.plot([], [], "s", color="darkgoldenrod", label=f"cadaver 1000 N per compartment, inset ({ref['source'].split(' (')[0]})")


def _profile_figure(plt, model, battery):
    """passive_contact_profile.png: IR and adduction, compartment force, contact area, mean/peak pressure vs flexion."""
    from .plotting import COMPARTMENT_COLORS

    prof = passive_profile(model, battery, step_deg=1.0)
    pf = np.array([r["flexion_deg"] for r in prof])
    ps = {k: np.array([r[k] for r in prof]) for k in ("adduction_deg", "internal_rotation_deg")}
    fig, axes = plt.subplots(2, 2, figsize=(13, 11.5))
    ax = axes.ravel()
    _rotations(ax[0], pf, ps)
    ax[0].plot([pf[-1] + 2], [lit.PASSIVE_IR_CHANGE_MIN_DEG], "^", color="tab:orange", ms=9,
               label=f"IR change target >= +{lit.PASSIVE_IR_CHANGE_MIN_DEG:g} deg at {pf[-1]:.0f} deg (screw-home sign)")
    total0 = sum(prof[0][f"{side}_force_bw"] for side in ("medial", "lateral")) * model.body_mass * 9.80665
    for side in ("medial", "lateral"):
        c = COMPARTMENT_COLORS[side]
        ax[1].plot(pf, [r[f"{side}_force_bw"] for r in prof], color=c, label=f"model {side}")
        ax[2].plot(pf, [r[f"{side}_area_mm2"] for r in prof], color=c, label=f"model {side}")
        ax[3].plot(pf, [r[f"{side}_mean_pressure_mpa"] for r in prof], color=c, label=f"model {side} mean")
        ax[3].plot(pf, [r[f"{side}_peak_pressure_mpa"] for r in prof], color=c, ls="--", label=f"model {side} peak")
    _contact_references(ax[1], boxes=False)
    ax[1].axhline(0.05, color="r", lw=0.8, ls=":", label="0.05 BW minimum-contact constraint")
    _area_inset(ax[2], prof[0], pf[0])
    _cadaver_marks(ax[3], "pressure", pf[0])
    ax[1].set(xlabel="flexion (deg)", ylabel="compartment contact force (BW)", title="compartment contact force")
    ax[2].set(xlabel="flexion (deg)", ylabel="contact area (mm2)",
              title=f"contact area (model total at {pf[0]:.0f} deg: {total0:.0f} N; cadaver: 1000 N)")
    ax[3].set(xlabel="flexion (deg)", ylabel="contact pressure (MPa)", title="contact pressure, mean and peak")
    ax[3].set_ylim(bottom=0)
    for a in ax:
        a.grid(alpha=0.3)
        _legend_below(a, ncol=2 if a is ax[3] else 1, dy=-0.12)
    fig.suptitle(f"Passive flexion 0-{pf[-1]:.0f} deg, `{Path(str(model.source)).name}`: secondary rotations and tibiofemoral contact")
    return fig


#: line styles of the models in model_comparison.png (first = the validated model)
_MODEL_STYLES = ("-", "--", "-.", ":")


def comparison_figure(models_batteries):
    """model_comparison.png: [(model, battery)] side by side: passive IR, adduction, compartment force and mean
    pressure vs flexion (one line style per model; medial/lateral in the compartment colours)."""
    from .plotting import COMPARTMENT_COLORS, pyplot

    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(13, 11.5))
    ax = axes.ravel()
    for k, (model, battery) in enumerate(models_batteries):
        name = Path(str(model.source)).name
        ls = _MODEL_STYLES[k % len(_MODEL_STYLES)]
        prof = passive_profile(model, battery, step_deg=1.0)
        pf = np.array([r["flexion_deg"] for r in prof])
        ir = np.array([r["internal_rotation_deg"] for r in prof])
        ad = np.array([r["adduction_deg"] for r in prof])
        ax[0].plot(pf, ir - ir[0], color="tab:orange", ls=ls, label=f"{name}")
        ax[1].plot(pf, ad - ad[0], color="tab:blue", ls=ls, label=f"{name}")
        for side in ("medial", "lateral"):
            c = COMPARTMENT_COLORS[side]
            ax[2].plot(pf, [r[f"{side}_force_bw"] for r in prof], color=c, ls=ls, label=f"{name} {side}")
            ax[3].plot(pf, [r[f"{side}_mean_pressure_mpa"] for r in prof], color=c, ls=ls, label=f"{name} {side}")
    end = float(models_batteries[0][1].passive.angles_deg[-1])
    for a, case, colour in ((ax[0], "passive_internal_rotation", "tab:orange"), (ax[1], "passive_adduction", "tab:blue")):
        unit, seed, dev = lit.PASSIVE_END_TARGETS[case]
        a.errorbar([end], [seed], yerr=[dev], fmt="s", color=colour, capsize=4, mfc="white", mew=1.5,
                   label=f"reference at {end:.0f} deg: seed +/- max. cadaver deviation")
        a.axhline(0, color="k", lw=0.5)
    ax[0].plot([end + 2], [lit.PASSIVE_IR_CHANGE_MIN_DEG], "^", color="tab:orange", ms=9,
               label=f"IR change target >= +{lit.PASSIVE_IR_CHANGE_MIN_DEG:g} deg (screw-home sign)")
    _contact_references(ax[2], boxes=False)
    ax[2].axhline(0.05, color="r", lw=0.8, ls=":", label="0.05 BW minimum-contact constraint")
    _cadaver_marks(ax[3], "pressure", 0.0, peaks=False)
    ax[0].set(xlabel="flexion (deg)", ylabel=f"internal rotation, {_ROT_REL} (deg)", title="passive internal rotation")
    ax[1].set(xlabel="flexion (deg)", ylabel=f"adduction, {_ROT_REL} (deg)", title="passive adduction")
    ax[2].set(xlabel="flexion (deg)", ylabel="compartment contact force (BW)", title="compartment contact force")
    ax[3].set(xlabel="flexion (deg)", ylabel="mean contact pressure (MPa)", title="mean contact pressure")
    ax[3].set_ylim(bottom=0)
    for a in ax:
        a.grid(alpha=0.3)
        _legend_below(a, ncol=2 if a in (ax[2], ax[3]) else 1, dy=-0.12)
    fig.suptitle("Models side by side in the same battery (line style = model)")
    return fig



def validation_figures(model, battery) -> dict:
    """Figures of the validation battery, file name -> matplotlib Figure (caller saves and closes).

    passive_flexion.png (seed Fig. 3), passive_contact_profile.png, passive_strain.png (one panel per
    ligament), laxity.png (seed Figs. 4-6). Reference values are colour-matched to their curve and named
    in the legends; legends sit below the axes.
    """
    from .plotting import COMPARTMENT_COLORS, bundle_style, grouped, panel_grid, pyplot

    plt = pyplot()
    figs = {}
    s = battery.passive.series(model)
    fl = np.asarray(s["flexion_deg"], float)
    # passive flexion (seed Fig. 3)
    fig, ax = plt.subplots(1, 3, figsize=(15, 5.6))
    _rotations(ax[0], fl, s)
    for (key, case, lab), colour in zip((("acl_anterior_mm", "passive_acl_anterior", "anterior (AP)"),
                                         ("acl_superior_mm", "passive_acl_superior", "superior (SI)"),
                                         ("acl_lateral_mm", "passive_acl_lateral", "lateral (ML)")),
                                        ("tab:blue", "tab:orange", "tab:green")):
        ax[1].plot(fl, s[key], color=colour, label=f"model {lab}")
        unit, seed, dev = lit.PASSIVE_END_TARGETS[case]
        ax[1].errorbar([fl[-1]], [seed], yerr=[dev], fmt="s", color=colour, capsize=4, mfc="white", mew=1.5,
                       label=f"reference {lab}: seed +/- max. cadaver deviation")
    ax[1].set(xlabel="flexion (deg)", ylabel="displacement from full extension (mm)", title="ACL tibial attachment (femur frame)")
    for side in ("medial", "lateral"):
        ax[2].plot(fl, s[f"contact_{side}_bw"], color=COMPARTMENT_COLORS[side], label=f"model {side}")
    _contact_references(ax[2])
    ax[2].set(xlabel="flexion (deg)", ylabel="compartment contact force (BW)", title="compartment contact force")
    for a in ax:
        _legend_below(a, dy=-0.13)
    figs["passive_flexion.png"] = fig
    # whole-range passive profile: rotations, contact force, area and pressure per compartment
    figs["passive_contact_profile.png"] = _profile_figure(plt, model, battery)
    # strains, one panel per ligament
    groups = grouped(model.ligament_names)
    fig, axes = panel_grid(plt, len(groups), ncols=3, panel_size=(5.0, 4.0), sharex=False)
    for ax, (title, names) in zip(axes, groups):
        for name in names:
            ax.plot(fl, s[f"strain_{name}_pct"], lw=1.3, **bundle_style(name))
        ax.axhline(100 * lit.STRAIN_LIMIT, color="r", ls=":", lw=1.0, label=f"strain limit {100 * lit.STRAIN_LIMIT:g} % (seed ref. [66])")
        ax.axhline(0, color="k", lw=0.5)
        ax.set(xlabel="flexion (deg)", ylabel="bundle strain (%)", title=title)
        ax.grid(alpha=0.3)
        _legend_below(ax, ncol=3, dy=-0.17)
    fig.suptitle("Bundle strain in passive flexion (one panel per ligament)")
    figs["passive_strain.png"] = fig
    # laxity (seed Figs. 4-6)
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.8))
    ang = np.array(lit.LAXITY_ANGLES_DEG, float)
    for ax, (pair, title, ylabel) in zip(axes, LAXITY_PANELS):
        for k, (case, colour) in enumerate(zip(pair, ("tab:blue", "tab:orange"))):
            lab = _case_label(case)
            unit, specific, env = lit.LAXITY_TARGETS[case]
            # each angle's range drawn at its angle (a bar, not a band joining angles); the two cases side by side
            dx = -1.2 if k == 0 else 1.2
            for per_angle, style in ((True, {"lw": 2.2, "capsize": 5, "alpha": 0.55}), (False, {"lw": 1.2, "capsize": 3, "alpha": 0.35,
                                                                                               "ls": ":"})):
                sel = [a for a in ang if (int(a) in specific) == per_angle]
                if not sel:
                    continue
                lo = np.array([specific.get(int(a), env)[0] for a in sel])
                hi = np.array([specific.get(int(a), env)[1] for a in sel])
                bars = ax.errorbar(np.array(sel) + dx, (lo + hi) / 2, yerr=(hi - lo) / 2, fmt="none", ecolor=colour,
                                   label=f"{lab}: literature range at " + ("this angle" if per_angle else "no angle of its own (envelope)"),
                                   elinewidth=style["lw"], capsize=style["capsize"], alpha=style["alpha"])
                if "ls" in style:
                    bars[-1][0].set_linestyle(style["ls"])
            xs = [x for x in battery.laxity if x.case == case]
            ax.plot([x.angle_deg for x in xs], [x.value for x in xs], "o-", color=colour, label=f"{lab}: model")
            seeds = [(a, specific[a][2]) for a in specific]
            if seeds:
                ax.plot(*zip(*seeds), "x", color=colour, ms=9, mew=1.8, label=f"{lab}: seed model")
        ax.set(xlabel="flexion (deg)", ylabel=ylabel, title=title)
        _legend_below(ax, ncol=2, dy=-0.13)
    figs["laxity.png"] = fig
    return figs


def write_plots(model, battery, out):
    """Write :func:`validation_figures` as PNG into ``out`` and close them; returns the paths."""
    from .plotting import save

    return [save(f, Path(out) / name) for name, f in validation_figures(model, battery).items()]
