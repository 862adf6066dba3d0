"""The physiological constraints of a battery (knee_fmu.solve.protocols.run_battery): enforced by the calibration
(:mod:`knee_fmu.studies.calibration`) and tabled by the report (:mod:`knee_fmu.report.validation`), below both."""

from __future__ import annotations

import numpy as np

from ..core.constants import GRAVITY

STRAIN_LIMIT = 0.10                    # every bundle, every battery case (seed ref. [66])
MIN_COMPARTMENT_BW = 0.05              # both compartments, every passive flexion angle
MIN_TENSION_N = 1.0                    # "carries tension": > 1 N somewhere in the battery
TONE_RANGE_N = (20.0, 100.0)           # vastii tone
CARTILAGE_RANGE = (2e10, 1e11)         # N/m3, the seed's 20-100 GN/m3


def _battery_results(battery):
    """(label, EquilibriumResult or None) for every solve of the battery: passive angles, then laxity cases."""
    out = [(f"passive {a:.0f} deg", r) for a, r in zip(battery.passive.angles_deg, battery.passive.results)]
    for x in battery.laxity:
        res = x.result if hasattr(x.result, "ligament_strain") else None
        out.append((f"{x.case} {x.angle_deg:.0f} deg", res))
    return out


def constraint_checks(model, battery):
    """The physiological constraints of the battery: list of dicts, one per constraint.

    Keys: name, value, limit (text), unit, passed (bool), violation (>= 0, normalised: 0 when passed),
    detail (where the worst case is). Strains in %, forces in N or BW, stiffness in GN/m3.
    """
    solves = _battery_results(battery)
    failed = [lab for lab, r in solves if r is None]
    good = [(lab, r) for lab, r in solves if r is not None]
    names = model.ligament_names
    strains = np.array([r.ligament_strain for _, r in good])
    forces = np.array([r.ligament_force for _, r in good])
    k = np.unravel_index(int(np.argmax(strains)), strains.shape)
    max_strain = float(strains[k])
    checks = [{
        "name": "every bundle strain <= 10 % in every battery case", "value": 100 * max_strain,
        "limit": f"<= {100 * STRAIN_LIMIT:g}", "unit": "%",
        "passed": bool(max_strain <= STRAIN_LIMIT and not failed),
        "violation": max(0.0, max_strain - STRAIN_LIMIT) / 0.01 + len(failed),
        "detail": f"{names[k[1]]} in {good[k[0]][0]}" + (f"; {len(failed)} solves did not converge ({failed[0]}, ...)" if failed else ""),
    }]
    bw = model.body_mass * GRAVITY
    passive = battery.passive
    comp = np.array([[r.contact[s].force / bw for s in ("medial", "lateral")] for r in passive.results])
    i, j = np.unravel_index(int(np.argmin(comp)), comp.shape)
    low = float(comp[i, j])
    complete = float(passive.angles_deg[-1]) >= 100.0 - 1e-9
    checks.append({
        "name": "both compartments >= 0.05 BW at every passive flexion angle", "value": low,
        "limit": f">= {MIN_COMPARTMENT_BW:g}", "unit": "BW", "passed": bool(low >= MIN_COMPARTMENT_BW and complete),
        "violation": max(0.0, MIN_COMPARTMENT_BW - low) / 0.01 + (0.0 if complete else 1.0),
        "detail": f"{('medial', 'lateral')[j]} at {passive.angles_deg[i]:.0f} deg"
                  + ("" if complete else f"; passive flexion stopped at {passive.angles_deg[-1]:.0f} deg"),
    })
    peak = forces.max(axis=0)
    slack = [n for n, f in zip(names, peak) if f <= MIN_TENSION_N]
    weakest = int(np.argmin(peak))
    checks.append({
        "name": "every bundle carries tension somewhere in the battery", "value": abs(float(peak[weakest])),
        "limit": f"> {MIN_TENSION_N:g}", "unit": "N", "passed": not slack,
        "violation": float(len(slack)),
        "detail": ("slack throughout: " + ", ".join(slack)) if slack else f"least: {names[weakest]}, peak {peak[weakest]:.1f} N",
    })
    lo, hi = TONE_RANGE_N
    tone = float(model.quadriceps_tone)
    checks.append({
        "name": "vastii tone within 20-100 N", "value": tone, "limit": f"{lo:g} to {hi:g}", "unit": "N",
        "passed": bool(lo <= tone <= hi), "violation": max(0.0, lo - tone, tone - hi) / 10.0, "detail": "quadriceps.tone",
    })
    lo, hi = CARTILAGE_RANGE
    kc = float(model.cartilage_stiffness)
    checks.append({
        "name": "cartilage stiffness within 20-100 GN/m3", "value": kc / 1e9, "limit": f"{lo / 1e9:g} to {hi / 1e9:g}",
        "unit": "GN/m3", "passed": bool(lo * (1 - 1e-12) <= kc <= hi * (1 + 1e-12)),
        "violation": max(0.0, lo - kc, kc - hi) / 1e10, "detail": "contact.cartilage_stiffness",
    })
    return checks
