"""Outcomes of the sensitivity studies: the validation battery's rows as named values, and the sample task.

An outcome is a battery row (laxity per load case and angle in mm or deg, passive-flexion end values,
compartment contact forces in BW, maximum strains in %), named by its case with ``@angle`` when the
case has several rows.
"""

from __future__ import annotations

import numpy as np

from .execution import StudyError
from .parameters import apply_parameters

CURVE_STEP_DEG = 5.0           # passive-flexion curves kept per sample for the band plots


def outcome_key(case, angle, count):
    """Outcome name of a battery row: the case, with ``@angle`` when the case has several rows."""
    return case if count == 1 or angle is None else f"{case}@{angle:g}"


def battery_outcomes(rows) -> dict:
    """Outcome name -> value (None where the row did not converge), in the battery's row order."""
    counts = {}
    for r in rows:
        counts[r["case"]] = counts.get(r["case"], 0) + 1
    return {outcome_key(r["case"], r["angle_deg"], counts[r["case"]]): r["model"] for r in rows}


def outcome_info(rows) -> dict:
    """Outcome name -> {unit, lit_min, lit_max, case, angle_deg} from a battery's rows."""
    counts = {}
    for r in rows:
        counts[r["case"]] = counts.get(r["case"], 0) + 1
    return {outcome_key(r["case"], r["angle_deg"], counts[r["case"]]):
            {"unit": r["unit"], "lit_min": r["lit_min"], "lit_max": r["lit_max"], "case": r["case"], "angle_deg": r["angle_deg"]}
            for r in rows}


def check_outcomes(available, names):
    if names is None:
        return list(available)
    names = list(dict.fromkeys(names))
    bad = [n for n in names if n not in available]
    if bad:
        raise StudyError(f"unknown outcome(s) {bad}; valid outcomes: {list(available)}")
    if not names:
        raise StudyError("the outcome list is empty")
    return names


def passive_curves(model, battery, step_deg=CURVE_STEP_DEG) -> dict:
    """Passive-flexion series every ``step_deg`` (for the band plots)."""
    s = battery.passive.series(model)
    keep = np.isclose(np.mod(s["flexion_deg"], step_deg), 0.0)
    keys = ("flexion_deg", "adduction_deg", "internal_rotation_deg", "acl_anterior_mm", "acl_superior_mm",
            "acl_lateral_mm", "contact_medial_bw", "contact_lateral_bw")
    return {k: np.asarray(s[k])[keep].tolist() for k in keys}


def evaluate_battery(context, x):
    """Sample task: the battery of the model with parameters ``x``; outcomes as in ``battery_outcomes``.

    ``context``: {"model": KneeModel, "parameters": names, "curves": bool}.
    """
    from ..solve.protocols import run_battery

    model = apply_parameters(context["model"], context["parameters"], x)
    battery = run_battery(model)
    outcomes = battery_outcomes(battery.rows)
    bad = [k for k, v in outcomes.items() if v is None]
    out = {"outcomes": outcomes, "status": "partial" if bad else "ok",
           "error": f"{len(bad)} row(s) did not converge: {', '.join(bad)}" if bad else None,
           "rows_inside": int(sum(r["inside"] for r in battery.rows))}
    if context.get("curves", True):
        out["curves"] = passive_curves(model, battery)
    return out
