"""The seed's validation battery: passive flexion and laxity tests, as pure computations.

No gravity and no muscles but the vastii at the model's tone. Every load is
applied at the tibia origin in the tibia frame, starting from the unloaded
equilibrium at the same flexion angle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core import literature as lit
from ..core.constants import COORDINATES, GRAVITY
from ..core.rotations import tibia_rotation
from .equilibrium import EquilibriumError, TibiaLoad, extrapolated_start, solve_equilibrium

LOAD_CASES = {
    # name: (load on the tibia, coordinate or measure, sign so that the reported value is positive when expected)
    "anterior_100N": (TibiaLoad(force=(100.0, 0.0, 0.0)), "ap", 1.0),
    "posterior_100N": (TibiaLoad(force=(-100.0, 0.0, 0.0)), "ap", -1.0),
    "internal_5Nm": (TibiaLoad(moment=(0.0, 5.0, 0.0)), "internal_rotation", 1.0),
    "external_5Nm": (TibiaLoad(moment=(0.0, -5.0, 0.0)), "internal_rotation", -1.0),
    "adduction_10Nm": (TibiaLoad(moment=(10.0, 0.0, 0.0)), "adduction", 1.0),
    "abduction_10Nm": (TibiaLoad(moment=(-10.0, 0.0, 0.0)), "adduction", -1.0),
}


@dataclass
class PassiveFlexion:
    angles_deg: np.ndarray
    results: list                     # EquilibriumResult per angle
    failed_at_deg: float | None = None

    def series(self, model):
        """Columns of the passive flexion table (deg, mm, %, BW)."""
        q = np.array([r.q for r in self.results])
        acl = np.array([r.acl_tibial_attachment for r in self.results]) - self.results[0].acl_tibial_attachment
        bw = model.body_mass * GRAVITY
        out = {
            "flexion_deg": self.angles_deg,
            "adduction_deg": np.degrees(q[:, 1]),
            "internal_rotation_deg": np.degrees(q[:, 2]),
            "acl_anterior_mm": 1e3 * acl[:, 0],
            "acl_superior_mm": 1e3 * acl[:, 1],
            "acl_lateral_mm": 1e3 * acl[:, 2],
            "contact_medial_bw": np.array([r.contact["medial"].force / bw for r in self.results]),
            "contact_lateral_bw": np.array([r.contact["lateral"].force / bw for r in self.results]),
        }
        strains = np.array([r.ligament_strain for r in self.results])
        for i, name in enumerate(model.ligament_names):
            out[f"strain_{name}_pct"] = 100 * strains[:, i]
        return out


@dataclass
class LaxityResult:
    case: str
    angle_deg: float
    value: float                      # mm or deg, positive in the loaded direction
    unit: str
    most_strained: str
    max_strain: float                 # 1
    result: object = field(repr=False, default=None)


def passive_flexion(model, max_deg=100, step_deg=1.0, required_deg=90, quadriceps_force=None, progress=None):
    """Passive flexion from 0 deg in steps, warm-started; stops quietly past ``required_deg``."""
    angles, results, failed = [], [], None
    for deg in np.arange(0.0, min(max_deg, np.degrees(model.flexion_range[1])) + 1e-9, step_deg):
        start = extrapolated_start(results[-1] if results else None, results[-2] if len(results) >= 2 else None)
        try:
            res = solve_equilibrium(model, np.radians(deg), quadriceps_force, warm_start=start)
        except EquilibriumError:
            if deg <= required_deg:
                raise
            failed = float(deg)
            break
        angles.append(deg)
        results.append(res)
        if progress is not None:
            progress()
    return PassiveFlexion(np.array(angles), results, failed)


def laxity_measure(model, unloaded, loaded, measure):
    """Change from the unloaded state: AP along the unloaded tibia x axis (mm), or a rotation (deg)."""
    if measure == "ap":
        R = tibia_rotation(unloaded.q)
        return 1e3 * float(R[:, 0] @ (loaded.q[3:6] - unloaded.q[3:6])), "mm"
    i = COORDINATES.index(measure)
    return float(np.degrees(loaded.q[i] - unloaded.q[i])), "deg"


def laxity_test(model, unloaded, case, quadriceps_force=None):
    """One load case from an unloaded equilibrium."""
    load, measure, sign = LOAD_CASES[case]
    flexion = unloaded.q[0]
    res = solve_equilibrium(model, flexion, quadriceps_force, load=load, warm_start=unloaded)
    value, unit = laxity_measure(model, unloaded, res, measure)
    k = int(np.argmax(res.ligament_strain))
    return LaxityResult(case, float(np.degrees(flexion)), sign * value, unit, model.ligament_names[k],
                        float(res.ligament_strain[k]), res)


def stiffness_simulation(model, flexion, quadriceps_force=None):
    """The seed's stiffness simulation: +100 N then -100 N anterior load from the unloaded state."""
    unloaded = solve_equilibrium(model, flexion, quadriceps_force)
    return laxity_test(model, unloaded, "anterior_100N", quadriceps_force), laxity_test(model, unloaded, "posterior_100N", quadriceps_force)


@dataclass
class Battery:
    passive: PassiveFlexion
    laxity: list                      # LaxityResult
    rows: list                        # report rows (dicts)


def run_battery(model, quadriceps_force=None, progress=None) -> Battery:
    """Passive flexion 0-100 deg and the six laxity cases at 0-90 deg; returns the report rows.

    Raises ModelValidationError when the model's flexion range does not cover 0-90 deg (model.check_battery_range)."""
    from ..model.schema import check_battery_range

    check_battery_range(model)
    passive = passive_flexion(model, quadriceps_force=quadriceps_force, progress=progress)
    by_angle = {float(a): r for a, r in zip(passive.angles_deg, passive.results)}
    laxity = []
    for case in LOAD_CASES:
        for angle in lit.LAXITY_ANGLES_DEG:
            try:
                laxity.append(laxity_test(model, by_angle[float(angle)], case, quadriceps_force))
            except EquilibriumError as exc:
                # keep the rest of the battery; the row reports the failure
                laxity.append(LaxityResult(case, float(angle), float("nan"), LOAD_CASES[case][1] == "ap" and "mm" or "deg",
                                           "", float("nan"), str(exc)))
            if progress is not None:
                progress()
    return Battery(passive, laxity, report_rows(model, passive, laxity))


def _row(case, angle, model_value, unit, lo, hi, seed, note):
    converged = bool(np.isfinite(model_value))
    return {"case": case, "angle_deg": angle, "model": float(model_value) if converged else None, "unit": unit,
            "lit_min": float(lo), "lit_max": float(hi), "seed": seed,
            "inside": bool(converged and lo <= model_value <= hi),
            "note": note if converged else "did not converge: " + note}


def report_rows(model, passive, laxity):
    """One row per comparison with the literature (units mm, deg, BW, %)."""
    rows = []
    s = passive.series(model)
    last = -1
    end_angle = float(s["flexion_deg"][last])
    end_values = {
        "passive_adduction": s["adduction_deg"][last] - s["adduction_deg"][0],
        "passive_internal_rotation": s["internal_rotation_deg"][last] - s["internal_rotation_deg"][0],
        "passive_acl_anterior": s["acl_anterior_mm"][last],
        "passive_acl_superior": s["acl_superior_mm"][last],
        "passive_acl_lateral": s["acl_lateral_mm"][last],
    }
    for case, (unit, seed, dev) in lit.PASSIVE_END_TARGETS.items():
        rows.append(_row(case, end_angle, end_values[case], unit, seed - dev, seed + dev, seed,
                         "derived: seed value at the most flexed angle +/- its largest deviation from cadaver data"))
    for angle, sides in lit.CONTACT_TARGETS.items():
        i = int(np.argmin(np.abs(s["flexion_deg"] - angle)))
        for side, (value, seed) in sides.items():
            rows.append(_row(f"passive_contact_{side}", float(angle), s[f"contact_{side}_bw"][i], "BW",
                             value - lit.CONTACT_TOLERANCE, value + lit.CONTACT_TOLERANCE, seed,
                             "single literature value (swing phase, instrumented implant) +/- 0.1 BW"))
    strains = np.array([r.ligament_strain for r in passive.results])
    rows.append(_row("passive_max_strain", None, 100 * strains.max(), "%", 0.0, 100 * lit.STRAIN_LIMIT,
                     lit.SEED_MAX_STRAIN["passive"],
                     f"largest strain over passive flexion ({model.ligament_names[int(np.argmax(strains.max(axis=0)))]}) vs the 10% limit"))
    for case, (unit, specific, envelope) in lit.LAXITY_TARGETS.items():
        results = [x for x in laxity if x.case == case]
        for x in results:
            a = int(round(x.angle_deg))
            if a in specific:
                lo, hi, seed = specific[a]
                note = "seed Results, this angle"
            else:
                lo, hi, seed = envelope
                note = "envelope over all angles (seed gives no per-angle range)"
            rows.append(_row(case, float(a), x.value, unit, lo, hi, seed, note))
        finite = [x for x in results if np.isfinite(x.max_strain)] or results
        worst = max(finite, key=lambda x: x.max_strain)
        rows.append(_row(f"{case}_max_strain", None, 100 * worst.max_strain, "%", 0.0, 100 * lit.STRAIN_LIMIT,
                         lit.SEED_MAX_STRAIN["laxity"],
                         f"largest strain over the angles ({worst.most_strained} at {worst.angle_deg:.0f} deg) vs the 10% limit"))
    return rows
