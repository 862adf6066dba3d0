"""Report of a knee + gait co-simulation: peak contact forces in body weights, plots, summary.

Reads the columns a :class:`~knee_fmu.cosim.CosimResult` recorded from the
rigid-limb gait FMU (``<gait>.*``) and the knee FMU (``<knee>.*``); the
co-simulation master itself knows nothing of knees.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..core import literature as lit
from ..core.constants import body_weight
from ..core.errors import KneeFmuError
from ..cosim.results import CosimResult, write_csv
from ..interop.opensim_files import write_table
from .rotation_centre import rotation_centre, with_literature

#: OpenSim-JAM tibiofemoral coordinate -> (recorded column suffix, FMU, degrees): knee_kinematics.mot
JAM_COORDINATES = (
    ("knee_flex_r", "knee.flexion", "gait", True),
    ("knee_add_r", "tibia.adduction", "knee", True),
    ("knee_rot_r", "tibia.internal_rotation", "knee", True),
    ("knee_tx_r", "tibia.anterior", "knee", False),
    ("knee_ty_r", "tibia.superior", "knee", False),
    ("knee_tz_r", "tibia.lateral", "knee", False),
)
UNITS_NOTE = ("Units are S.I. units (second, meters, Newtons, ...); angles in radians; "
              "columns are <FMU>.<variable> as recorded by knee_fmu.cosim")

#: literature numbers the summary puts beside the model (not tuned to)
LITERATURE = {
    "peak_total_contact_bw": ("2-3 BW", "instrumented knee implants in walking (e.g. Fregly et al. 2012 "
                              "Grand Challenge data; Kutzner et al. 2010), medial compartment carrying most"),
    "swing_extension_bw": (0.6, "seed paper (Schmitz & Piovesan): 0.6 BW per compartment at 5 deg, "
                           "the same as swing-phase implant data [14]"),
    "swing_60deg_bw": ((0.2, 0.1, 0.22), "seed at 60 deg: medial 0.2, lateral 0.1 BW; implant swing data 0.22"),
}


def _col(result, *names):
    for n in names:
        if n in result.columns:
            return result.array(n)
    return None


def _first_cycle(phase):
    """(phase with the last point just past the cycle end at 1.0 instead of 0.0, mask of the first cycle's samples)."""
    ph = np.asarray(phase, float).copy()
    if ph.size > 1 and ph[-1] < ph[-2]:
        ph[-1] += 1.0       # the last point just past the cycle end: 100 %, not 0 %
    return ph, np.r_[True, np.cumsum(np.diff(ph) < -0.5) == 0]


def medial_share(x, medial, lateral, stance):
    """Medial share of the stance contact impulse: integral of the medial force over the integral of the total
    (medial + lateral) over the ``stance`` samples, trapezoid rule in ``x``; None when the total impulse is not positive."""
    x, m, tot = np.asarray(x, float)[stance], np.asarray(medial, float)[stance], (np.asarray(medial, float)
                                                                                  + np.asarray(lateral, float))[stance]
    total = float(np.trapezoid(tot, x)) if x.size > 1 else 0.0
    return float(np.trapezoid(m, x) / total) if total > 0 else None


#: gait FMU muscle outputs (<gait>.<name>.force, N) plotted and summarised where recorded
MUSCLES = ("quadriceps", "hamstrings", "gastrocnemius", "medial_support", "lateral_support")


def _stance_peak_pressures(result: CosimResult, knee, med, lat, st, tot) -> dict:
    """Per compartment at the stance peak of the total tot (BW) over the stance mask st: force (N), area (mm2), mean
    and peak pressure (MPa); and the largest mean pressure anywhere in stance."""
    out = {}
    i_top = np.flatnonzero(st)[np.nanargmax(tot[st])]
    for side, force in (("medial", med), ("lateral", lat)):
        area = _col(result, f"{knee}.contact.{side}.area")
        peak_p = _col(result, f"{knee}.contact.{side}.peak_pressure")
        out[f"peak_stance_{side}_force_N"] = float(force[i_top])
        if area is not None:
            out[f"peak_stance_{side}_area_mm2"] = float(area[i_top] * 1e6)
            out[f"peak_stance_{side}_mean_pressure_MPa"] = float(force[i_top] / area[i_top] / 1e6) if area[i_top] > 0 else 0.0
        if peak_p is not None:
            out[f"peak_stance_{side}_peak_pressure_MPa"] = float(peak_p[i_top] / 1e6)
        if area is not None:
            # the largest mean pressure anywhere in stance (the second, push-off peak can exceed the first's)
            with np.errstate(divide="ignore", invalid="ignore"):
                mean_p = np.where(area > 0, force / np.where(area > 0, area, 1.0), 0.0)
            out[f"max_stance_{side}_mean_pressure_MPa"] = float(np.nanmax(mean_p[st]) / 1e6)
    return out


def _muscle_peaks(result: CosimResult, gait) -> dict:
    """The gait FMU's muscle outputs over the run: each muscle group's peak force and the support forces (N), and the
    static optimization's largest reserve moment per joint (N.m; 0 under the rules)."""
    out = {}
    for muscle in MUSCLES:
        y = _col(result, f"{gait}.{muscle}.force")
        if y is not None and muscle not in ("medial_support", "lateral_support"):
            out[f"peak_{muscle}_force_N"] = float(np.nanmax(y))
    for side in ("medial", "lateral"):
        sup = _col(result, f"{gait}.{side}_support.force")
        if sup is not None:
            out[f"peak_{side}_support_force_N"] = float(np.nanmax(sup))
    for joint in ("hip", "knee", "ankle"):
        res = _col(result, f"{gait}.gait.reserve_moment.{joint}")
        if res is not None:
            out[f"peak_{joint}_reserve_moment_Nm"] = float(np.nanmax(np.abs(res)))
    return out


def gait_summary(result: CosimResult, body_mass: float, gait="Gait", knee="Knee") -> dict:
    """Peak contact forces (BW) in stance, swing contact near extension and at peak flexion, run facts."""
    bw = body_weight(body_mass)
    t = result.array("time")
    med = _col(result, f"{knee}.contact.medial.force")
    lat = _col(result, f"{knee}.contact.lateral.force")
    flex = _col(result, f"{gait}.knee.flexion")
    stance = _col(result, f"{gait}.gait.in_stance")
    phase = _col(result, f"{gait}.gait.phase")
    out = {"simulated_s": float(result.simulated_s), "wall_s": float(result.wall_s), "init_s": float(result.init_s),
           "real_time_factor": float(result.real_time_factor), "steps": int(result.steps),
           "discarded_steps": int(result.discarded_steps), "iterations": int(result.iterations),
           "completed": bool(result.completed), "message": result.message, "body_mass": body_mass}
    nan = float("nan")
    if not result.completed:
        # a failed run reports why, and no peak numbers that could be taken for results
        out["status"] = "failed"
        return out
    out["status"] = "completed"
    if med is None or lat is None or t.size == 0:
        out.update(peak_total_contact_bw=nan, peak_medial_contact_bw=nan, peak_lateral_contact_bw=nan)
        return out
    st = stance > 0.5 if stance is not None else np.ones_like(t, bool)
    sw = ~st
    tot = (med + lat) / bw

    def peak(x, m):
        return float(np.nanmax(x[m])) if np.any(m) else nan

    out.update(peak_total_contact_bw=peak(tot, st), peak_medial_contact_bw=peak(med / bw, st),
               peak_lateral_contact_bw=peak(lat / bw, st))
    # at the stance peak: area, mean and peak pressure per compartment; over the cycle: the least-loaded compartment
    if np.any(st):
        out.update(_stance_peak_pressures(result, knee, med, lat, st, tot))
    out.update(min_medial_contact_bw=float(np.nanmin(med / bw)), min_lateral_contact_bw=float(np.nanmin(lat / bw)))
    out["peak_cycle_total_contact_bw"] = float(np.nanmax(tot))   # whole cycle (the stance peak above is stance only)
    if np.any(sw) and np.any(st):
        i_sw = np.flatnonzero(sw)[np.nanargmax(tot[sw])]
        out["peak_swing_total_contact_bw"] = float(tot[i_sw])
        out["peak_swing_time_s"] = float(t[i_sw])
        if phase is not None:
            out["peak_swing_cycle_pct"] = float(100 * np.mod(phase[i_sw], 1.0) if phase[i_sw] < 1.0 else 100.0)
        # a swing peak above the stance peak is flagged (terminal swing: the hamstrings decelerating the shank)
        out["swing_peak_above_stance_peak"] = bool(tot[i_sw] > out["peak_total_contact_bw"])
    out.update(_muscle_peaks(result, gait))
    if phase is not None and stance is not None:
        # the first cycle's stance, heel strike to toe-off (the point at 100 % is the next heel strike), as
        # compare_measured_contact takes it: the model's share there is the one put beside a measurement
        ph, first = _first_cycle(phase)
        st1 = (stance[first] > 0.5) & (ph[first] < 1.0)
        out["stance_medial_share"] = medial_share(100 * ph[first], med[first], lat[first], st1)
    rot = _col(result, f"{knee}.tibia.internal_rotation")
    if rot is not None and np.any(st):
        out["stance_internal_rotation_range_deg"] = float(np.degrees(np.nanmax(rot[st]) - np.nanmin(rot[st])))
    if flex is not None and np.any(sw):
        i_peak = np.flatnonzero(sw)[np.nanargmax(flex[sw])]
        near = sw & (np.abs(flex - np.radians(5.0)) < np.radians(5.0))
        out.update(
            swing_peak_flexion_deg=float(np.degrees(flex[i_peak])),
            swing_peak_flexion_medial_bw=float(med[i_peak] / bw),
            swing_peak_flexion_lateral_bw=float(lat[i_peak] / bw),
            swing_extension_medial_bw=float(np.mean(med[near]) / bw) if np.any(near) else nan,
            swing_extension_lateral_bw=float(np.mean(lat[near]) / bw) if np.any(near) else nan,
            swing_extension_samples=int(np.sum(near)))
    return out


#: the trial's own knee coordinates (IK .mot column) -> knee FMU output, and whether it is a rotation (deg) or a
#: translation (mm). Same frames and signs on both sides: the Lenhart 2015 / OpenSim-JAM knee_r joint (femur_distal_r ->
#: tibia_proximal_r, frames coincident when all knee coordinates are zero) is the knee FMU's tibia-in-femur Z-X-Y
#: sequence of DESIGN.md (knee_flex_r about -z = flexion, knee_add_r + = varus/adduction, knee_rot_r + = internal
#: rotation; knee_tx/ty/tz_r = tibia origin in the femur frame, + anterior/superior/lateral), as in JAM_COORDINATES.
TRIAL_KNEE_COORDINATES = (
    ("knee_add_r", "tibia.adduction", "adduction", True),
    ("knee_rot_r", "tibia.internal_rotation", "internal rotation", True),
    ("knee_tx_r", "tibia.anterior", "anterior translation", False),
    ("knee_ty_r", "tibia.superior", "superior translation", False),
    ("knee_tz_r", "tibia.lateral", "lateral translation", False),
)
TRIAL_CONVENTIONS = ("trial columns knee_add_r, knee_rot_r in deg (inDegrees=yes), knee_tx_r/ty_r/tz_r in m (shown in mm); "
                     "Lenhart 2015 knee_r joint, femur_distal_r -> tibia_proximal_r (OpenSim-JAM), the knee FMU's frames and signs "
                     "(DESIGN.md: tibia in femur, Z-X-Y; + adduction = varus, + internal rotation; translations of the tibia "
                     "origin in the femur frame, + anterior / superior / lateral)")


def normative_trial_window():
    """(heel strike in the source trial, cycle duration) in s of the bundled normative cycle (models/normative_gait.toml)."""
    from ..gait.cycle_toml import default_cycle_path, tomllib

    cyc = tomllib.loads(default_cycle_path().read_text())["cycle"]
    return float(cyc["heel_strike_time_in_trial"]), float(cyc["duration"])


def compare_trial_kinematics(result: CosimResult, ik_path, heel_strike: float, duration: float, gait="Gait", knee="Knee",
                             flexion: dict | None = None, user_trial: bool = False) -> dict:
    """Stance secondary kinematics of the knee FMU beside the trial's own knee coordinates (an IK .mot).

    The model's sample at cycle phase p is compared with the trial at time ``heel_strike + p * duration`` (s,
    the trial's clock). Per coordinate over stance: model and trial ranges, RMS difference, mean offset
    (model - trial) and RMS difference once the offset is removed (deg or mm). The trial's knee flexion (whatever
    its name: ``flexion`` = :func:`knee_fmu.gait.opensim.knee_flexion_source`'s answer, None = from the names)
    against the gait FMU's checks the time alignment. A missing file or column is a stated
    reason (``status`` 'skipped'), never an error: this is a comparison, not a calibration target.
    user_trial: the trial is the user's (the summary's wording is then generic).
    """
    from ..interop.opensim_files import OpenSimFileError

    if ik_path is None:
        return {"status": "skipped", "reason": "no trial IK file given (gait_cycle.py --trial-ik PATH)"}
    path = Path(ik_path)
    if not path.is_file():
        return {"status": "skipped", "reason": f"trial IK file {path} not found", "file": str(path)}
    from ..gait.opensim import read_mot

    try:
        ik = read_mot(path)
    except (OpenSimFileError, OSError, ValueError) as exc:
        return {"status": "skipped", "reason": f"trial IK file {path} unreadable: {exc}", "file": str(path)}
    phase, stance = _col(result, f"{gait}.gait.phase"), _col(result, f"{gait}.gait.in_stance")
    if phase is None or stance is None:
        return {"status": "skipped", "reason": f"no {gait}.gait.phase / {gait}.gait.in_stance column to align the trial with",
                "file": str(path)}
    t_ik = np.asarray(ik["time"], float)
    t_trial = heel_strike + np.mod(phase, 1.0) * duration
    st = (stance > 0.5) & (t_trial >= t_ik[0]) & (t_trial <= t_ik[-1])
    if np.count_nonzero(st) < 3:
        return {"status": "skipped", "reason": f"the trial's time {t_ik[0]:.3f}-{t_ik[-1]:.3f} s does not cover the stance "
                f"of the cycle at {heel_strike:.3f} s + {duration:.4f} s", "file": str(path)}
    out = {"status": "compared", "file": str(path), "heel_strike_s": heel_strike, "duration_s": duration,
           "stance_samples": int(np.count_nonzero(st)), "conventions": TRIAL_CONVENTIONS, "coordinates": {}, "missing": [],
           "user_trial": bool(user_trial)}
    from ..gait.opensim import GaitDataError, knee_flexion_source

    try:
        fl = flexion if flexion is not None else knee_flexion_source(ik)
        out.update(flexion_column=fl["column"], flexion_sign=float(fl["sign"]), flexion_reason=fl["reason"])
    except GaitDataError as exc:
        out["flexion_skipped"] = str(exc)

    def stats(m, y, unit):
        d = m - y
        return {"unit": unit, "model_min": float(m.min()), "model_max": float(m.max()), "model_range": float(np.ptp(m)),
                "trial_min": float(y.min()), "trial_max": float(y.max()), "trial_range": float(np.ptp(y)),
                "rms_difference": float(np.sqrt(np.mean(d ** 2))), "mean_offset": float(np.mean(d)),
                "rms_difference_offset_removed": float(np.std(d)),
                "correlation": float(np.corrcoef(m, y)[0, 1]) if np.ptp(m) > 0 and np.ptp(y) > 0 else None}

    flex = _col(result, f"{gait}.knee.flexion")
    if flex is not None and "flexion_column" in out:
        y = out["flexion_sign"] * np.asarray(ik[out["flexion_column"]], float)
        out["flexion_alignment"] = stats(np.degrees(flex[st]), np.degrees(np.interp(t_trial[st], t_ik, y)), "deg")
    for column, var, label, rotation in TRIAL_KNEE_COORDINATES:
        m = _col(result, f"{knee}.{var}")
        if m is None or column not in ik:
            out["missing"].append(column if column not in ik else f"{knee}.{var}")
            continue
        scale = np.degrees(1.0) if rotation else 1e3
        y = np.interp(t_trial[st], t_ik, np.asarray(ik[column], float))
        out["coordinates"][column] = {"label": label, **stats(scale * m[st], scale * y, "deg" if rotation else "mm")}
    if "flexion_column" in out and all(c in ik for c, *_ in TRIAL_KNEE_COORDINATES):
        # the trial's own pivot over the same stance samples (report.rotation_centre, the knee FMU's conventions)
        series = [out["flexion_sign"] * np.asarray(ik[out["flexion_column"]], float)]
        series += [np.asarray(ik[c], float) for c, *_ in TRIAL_KNEE_COORDINATES]
        out["rotation_centre"] = rotation_centre(*(np.interp(t_trial[st], t_ik, y) for y in series))
    return out


def stance_rotation_centre(result: CosimResult, comparison: dict | None = None, gait="Gait", knee="Knee") -> dict:
    """Where the knee pivots axially over the stance samples (report.rotation_centre), the trial's own pivot where
    ``comparison`` (:func:`compare_trial_kinematics`) computed it, and the in-vivo finding beside them."""
    stance = _col(result, f"{gait}.gait.in_stance")
    names = [f"{gait}.knee.flexion"] + [f"{knee}.{var}" for _, var, *_ in TRIAL_KNEE_COORDINATES]
    cols = [_col(result, n) for n in names]
    if stance is None or not np.any(stance > 0.5) or any(c is None for c in cols):
        missing = [n for n, c in zip(names, cols) if c is None]
        return {"status": "skipped", "reason": f"no {', '.join(missing)} column" if missing else "no stance samples"}
    st = stance > 0.5
    trial = comparison.get("rotation_centre") if comparison else None
    return {"status": "computed", **with_literature(rotation_centre(*(np.asarray(c, float)[st] for c in cols)), trial)}


def trial_kinematics_figure(result: CosimResult, comparison: dict, gait="Gait", knee="Knee"):
    """trial_kinematics.png: the knee FMU's secondary coordinates beside the trial's own (IK file) over the cycle,
    stance RMS differences in the titles; knee flexion (gait FMU vs trial) as the alignment check."""
    from ..gait.opensim import read_mot
    from .plotting import LEGEND_FONTSIZE, panel_grid, pyplot

    plt = pyplot()
    ik = read_mot(comparison["file"])
    t_ik = np.asarray(ik["time"], float)
    phase = _col(result, f"{gait}.gait.phase")
    stance = _col(result, f"{gait}.gait.in_stance")
    x = 100 * np.mod(phase, 1.0)
    first = np.r_[True, np.cumsum(np.diff(phase) < -0.5) == 0]     # the first cycle only: one line per curve
    order = np.flatnonzero(first)[np.argsort(x[first], kind="stable")]
    t_trial = comparison["heel_strike_s"] + x / 100 * comparison["duration_s"]
    inside = (t_trial >= t_ik[0]) & (t_trial <= t_ik[-1])
    toe_off, heel_strike = _events(x[order], stance[order])
    panels = []
    if "flexion_alignment" in comparison:
        panels.append((comparison["flexion_column"], f"{gait}.knee.flexion", "knee flexion (alignment check)", True,
                       comparison["flexion_alignment"]))
    panels += [(c, f"{knee}.{v}", lab, rot, comparison["coordinates"].get(c)) for c, v, lab, rot in TRIAL_KNEE_COORDINATES
               if c in comparison["coordinates"]]
    fig, axes = panel_grid(plt, max(len(panels), 1), ncols=min(3, max(len(panels), 1)), panel_size=(5.2, 4.4), sharex=False)
    for ax, (column, var, label, rotation, st) in zip(axes, panels):
        scale, unit = (np.degrees(1.0), "deg") if rotation else (1e3, "mm")
        flexion = var == f"{gait}.knee.flexion"
        sign = comparison["flexion_sign"] if flexion else 1.0
        m = scale * result.array(var)
        y = scale * sign * np.interp(t_trial, t_ik, np.asarray(ik[column], float))
        ax.plot(x[order], m[order], color="tab:blue", lw=1.4, label="gait FMU (fitted cycle)" if flexion else "knee FMU")
        what = f"{'-' if sign < 0 else ''}{column}"
        ax.plot(x[order][inside[order]], y[order][inside[order]], color="k", ls="--", lw=1.2, label=f"trial {what} (IK file)")
        for k, xv in enumerate(toe_off):
            ax.axvline(xv, color="0.3", ls="--", lw=0.9, label="toe-off" if k == 0 else None)
        title = label if st is None else (f"{label}\nstance RMS {st['rms_difference']:.2g} {unit}, "
                                          f"{st['rms_difference_offset_removed']:.2g} {unit} offset removed")
        ax.set(xlabel="gait cycle (%)", ylabel=f"{label.split(' (')[0]} ({unit})", title=title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=LEGEND_FONTSIZE, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False)
    if not panels:
        plt.close(fig)
        return None
    fig.suptitle(f"Knee coordinates: model beside the trial's own ({Path(comparison['file']).name}, heel strike "
                 f"{comparison['heel_strike_s']:.3f} s); a comparison, not a calibration target")
    return fig


#: the stance secondary motions put beside the in-vivo ranges (knee_fmu.core.literature.STANCE_KINEMATICS_IN_VIVO):
#: summary key, knee FMU output, label, unit, scale from SI to that unit, the trial IK column, the literature key
STANCE_KINEMATICS = (
    ("internal_rotation", "tibia.internal_rotation", "internal rotation", "deg", math.degrees(1.0), "knee_rot_r",
     "internal_rotation_range_deg"),
    ("anterior_translation", "tibia.anterior", "anterior translation", "mm", 1e3, "knee_tx_r", "anterior_translation_range_mm"),
)
STANCE_KINEMATICS_FIGURE = "stance_kinematics.png"


def stance_kinematics(result: CosimResult, comparison: dict | None = None, gait="Gait", knee="Knee") -> dict:
    """Stance internal rotation (deg) and anterior translation (mm) of the tibia beside the in-vivo ranges of motion.

    Over the stance samples (``<gait>.gait.in_stance`` > 0.5, as the summary's stance IR range): the model's
    minimum, maximum, range and mean; the in-vivo range through stance, mean and SD across subjects
    (:data:`knee_fmu.core.literature.STANCE_KINEMATICS_IN_VIVO`); the band drawn in stance_kinematics.png, the in-vivo
    mean range centred on the model's stance mean (the study gives ranges, not absolute curves), and the wider one of
    the mean range + 1 SD; whether the model's range lies within the in-vivo mean +/- SD. Where ``comparison``
    (:func:`compare_trial_kinematics`) has the trial's knee_rot_r / knee_tx_r: the trial's range, the RMS
    difference, the mean offset and the correlation over stance, as that comparison computed them.
    """
    ref = lit.STANCE_KINEMATICS_IN_VIVO
    out = {"source": ref["source"], "short": ref["short"], "quantities": {},
           "band": "the in-vivo mean range of motion through stance, centred on the model's stance mean (the study gives "
                   "ranges, not absolute curves); outer edges: mean range + 1 SD"}
    stance = _col(result, f"{gait}.gait.in_stance")
    if stance is None or not np.any(stance > 0.5):
        out.update(status="skipped", reason=f"no stance samples ({gait}.gait.in_stance)")
        return out
    st = stance > 0.5
    compared = comparison is not None and comparison.get("status") == "compared"
    coords = comparison.get("coordinates", {}) if compared else {}
    for key, var, label, unit, scale, column, lit_key in STANCE_KINEMATICS:
        y = _col(result, f"{knee}.{var}")
        if y is None:
            continue
        m = scale * np.asarray(y, float)[st]
        r, sd = ref[lit_key]
        mean, rng = float(np.mean(m)), float(np.ptp(m))
        row = {"label": label, "unit": unit, "model_min": float(m.min()), "model_max": float(m.max()), "model_range": rng,
               "model_mean": mean, "in_vivo_range": r, "in_vivo_sd": sd, "band": [mean - r / 2, mean + r / 2],
               "band_plus_sd": [mean - (r + sd) / 2, mean + (r + sd) / 2],
               "range_within_in_vivo": bool(r - sd <= rng <= r + sd), "trial_column": column, "trial": None}
        c = coords.get(column)
        if c is not None:
            row["trial"] = {k: c[k] for k in ("trial_min", "trial_max", "trial_range", "rms_difference", "mean_offset",
                                              "rms_difference_offset_removed", "correlation")}
        else:
            row["trial_note"] = (f"no {column} in the trial IK file: the model alone" if compared else
                                 f"no trial comparison ({comparison['reason']})" if comparison else "no trial comparison")
        out["quantities"][key] = row
    out["status"] = "computed" if out["quantities"] else "skipped"
    if not out["quantities"]:
        out["reason"] = f"no {knee}.tibia.internal_rotation / {knee}.tibia.anterior column"
    return out


def stance_kinematics_figure(result: CosimResult, sk: dict, comparison: dict | None = None, gait="Gait", knee="Knee"):
    """stance_kinematics.png: the tibia's internal rotation (deg) and anterior translation (mm) in the first cycle's stance
    against % gait cycle, beside the trial's knee_rot_r / knee_tx_r where the IK file has them, and the in-vivo range
    band (:func:`stance_kinematics`); None when there is nothing to draw."""
    from .plotting import LEGEND_FONTSIZE, LITERATURE_COLOR, panel_grid, pyplot

    rows = [(k, v) for k, v in sk.get("quantities", {}).items()]
    phase, stance = _col(result, f"{gait}.gait.phase"), _col(result, f"{gait}.gait.in_stance")
    if not rows or phase is None or stance is None:
        return None
    plt = pyplot()
    ph, first = _first_cycle(phase)
    idx = np.flatnonzero(first & (stance > 0.5) & (ph < 1.0))
    idx = idx[np.argsort(ph[idx], kind="stable")]
    x = 100 * ph[idx]
    ik = t_trial = None
    if comparison is not None and comparison.get("status") == "compared" and any(v["trial"] for _, v in rows):
        from ..gait.opensim import read_mot

        ik = read_mot(comparison["file"])
        t_trial = comparison["heel_strike_s"] + ph[idx] * comparison["duration_s"]
    fig, axes = panel_grid(plt, len(rows), ncols=len(rows), panel_size=(6.6, 5.2), sharex=False)
    fig.set_layout_engine("constrained")
    for ax, (key, v) in zip(axes, rows):
        var = next(s[1] for s in STANCE_KINEMATICS if s[0] == key)
        scale = next(s[4] for s in STANCE_KINEMATICS if s[0] == key)
        u = v["unit"]
        m = scale * result.array(f"{knee}.{var}")[idx]
        lo, hi = v["band"]
        lo2, hi2 = v["band_plus_sd"]
        ax.fill_between([x[0], x[-1]], lo, hi, color=LITERATURE_COLOR, alpha=0.35, lw=0,
                        label=f"in vivo stance range {v['in_vivo_range']:g} {u} ({sk['short']}), about the model's mean")
        ax.hlines([lo2, hi2], x[0], x[-1], colors="darkgoldenrod", linestyles=":", lw=1.1,
                  label=f"in vivo range + 1 SD ({v['in_vivo_range']:g} + {v['in_vivo_sd']:g} {u})")
        ax.plot(x, m, color="tab:blue", lw=1.5, label=f"model (range {v['model_range']:.1f} {u})")
        if ik is not None and v["trial"] is not None:
            t_ik = np.asarray(ik["time"], float)
            inside = (t_trial >= t_ik[0]) & (t_trial <= t_ik[-1])
            y = scale * np.interp(t_trial, t_ik, np.asarray(ik[v["trial_column"]], float))
            ax.plot(x[inside], y[inside], color="k", ls="--", lw=1.2,
                    label=f"trial {v['trial_column']} (range {v['trial']['trial_range']:.1f} {u})")
            extra = f"; RMS to {v['trial_column']} {v['trial']['rms_difference']:.2f} {u}"
        else:
            extra = f"; {v.get('trial_note', 'no trial')}"
        inside_txt = "within" if v["range_within_in_vivo"] else "outside"
        ax.set(xlabel="gait cycle (%), stance", ylabel=f"tibia {v['label']} ({u})",
               title=f"{v['label']}: stance range {v['model_range']:.1f} {u}, {inside_txt} in vivo "
                     f"{v['in_vivo_range']:g} +/- {v['in_vivo_sd']:g} {u}\n{extra[2:]}")
        ax.title.set_fontsize(9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=LEGEND_FONTSIZE, ncol=1, loc="upper center", bbox_to_anchor=(0.5, -0.14), frameon=False)
    fig.suptitle("Stance internal rotation and anterior translation of the tibia (first cycle, heel strike to toe-off)")
    fig.supxlabel(f"In vivo: {sk['source']}.\nThe study gives ranges of motion through stance (mean +/- SD across "
                  "subjects), not absolute curves: the shaded band is the mean range centred on the model's stance mean,\n"
                  "the dotted lines the mean range + 1 SD (a curve that fits inside the band has a range of at most the mean); "
                  "'within' in the titles: the model's range between the mean - 1 SD and the mean + 1 SD.",
                  fontsize=8)
    return fig


def write_gait_report(result: CosimResult, out_dir, body_mass: float, gait="Gait", knee="Knee",
                      extra: dict | None = None, trial_ik=None, trial_window=None, trial_flexion=None,
                      measured: dict | None = None, user_trial: bool = False) -> dict:
    """Write results.csv, results.sto, knee_kinematics.mot, PNG plots, summary.md and summary.json; return the summary.

    ``trial_ik``: the walking trial's IK .mot whose knee coordinates are put beside the model's in stance
    (:func:`compare_trial_kinematics`; summary key ``kinematics_vs_trial``, trial_kinematics.png), with
    ``trial_window`` = (heel strike in the trial, cycle duration) in s (default: the normative cycle's).
    ``trial_flexion``: the trial IK's knee flexion column and sign (None = from its names); ``measured``:
    :func:`read_measured_contact`'s table, compared by :func:`compare_measured_contact` (summary key
    ``measured_contact``, measured_contact.png); ``user_trial``: the run is of a user's trial (generic wording).
    Always (a completed run): the stance internal rotation and anterior translation beside the in-vivo ranges and the
    trial's knee_rot_r / knee_tx_r (:func:`stance_kinematics`, summary key ``stance_kinematics``, stance_kinematics.png)
    and the model's medial share of the stance contact impulse (``stance_medial_share``).
    A failed run (``result.completed`` False) writes its partial columns and a
    summary that says failed and why, with no peaks and no plots.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for stale in (*GAIT_FIGURES, "trial_kinematics.png", STANCE_KINEMATICS_FIGURE, "measured_contact.png"):
        (out / stale).unlink(missing_ok=True)
    write_csv(result, out / "results.csv")
    write_opensim_results(result, out, gait, knee)
    summary = gait_summary(result, body_mass, gait, knee)
    summary.update(extra or {})
    if result.completed:
        _plots(result, out, body_mass, gait, knee)
        hs, dur = trial_window if trial_window is not None else normative_trial_window()
        summary["kinematics_vs_trial"] = compare_trial_kinematics(result, trial_ik, hs, dur, gait, knee, trial_flexion, user_trial)
        from .plotting import save

        if summary["kinematics_vs_trial"]["status"] == "compared":
            fig = trial_kinematics_figure(result, summary["kinematics_vs_trial"], gait, knee)
            if fig is not None:
                save(fig, out / "trial_kinematics.png", dpi=120)
        summary["stance_kinematics"] = stance_kinematics(result, summary["kinematics_vs_trial"], gait, knee)
        summary["stance_rotation_centre"] = stance_rotation_centre(result, summary["kinematics_vs_trial"], gait, knee)
        fig = stance_kinematics_figure(result, summary["stance_kinematics"], summary["kinematics_vs_trial"], gait, knee)
        if fig is not None:
            save(fig, out / STANCE_KINEMATICS_FIGURE, dpi=120)
        if measured is not None:
            c = compare_measured_contact(result, measured, hs, dur, body_mass, gait, knee)
            if c["status"] == "compared":
                save(measured_contact_figure(c), out / "measured_contact.png", dpi=120)
                c.pop("_curves")
            summary["measured_contact"] = c
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=True))
    (out / "summary.md").write_text(_summary_md(summary))
    return summary


def write_failed_summary(out_dir, message: str, status: str = "failed") -> dict:
    """Write summary.json/summary.md of a run that did not produce results (no numbers); return the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("results.csv", "results.sto", "knee_kinematics.mot", *GAIT_FIGURES, "trial_kinematics.png",
                  STANCE_KINEMATICS_FIGURE, "measured_contact.png"):
        (out / stale).unlink(missing_ok=True)
    summary = {"completed": False, "status": status, "message": message, "steps": 0}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "summary.md").write_text(_summary_md(summary))
    return summary


def write_opensim_results(result: CosimResult, out_dir, gait="Gait", knee="Knee") -> list:
    """Write results.sto (every recorded column, SI, radians) and knee_kinematics.mot; return the paths.

    knee_kinematics.mot holds the OpenSim-JAM tibiofemoral coordinates
    (knee_flex_r, knee_add_r, knee_rot_r in degrees; knee_tx_r, knee_ty_r,
    knee_tz_r in m, femur frame; ``inDegrees=yes``), for the exported .osim.
    """
    out = Path(out_dir)
    cols = {k: np.asarray(v, float) for k, v in result.columns.items()}
    paths = [write_table(out / "results.sto", cols, name="knee_fmu co-simulation results", version=1,
                         in_degrees=False, comments=(UNITS_NOTE,))]
    names = {"gait": gait, "knee": knee}
    kin = {"time": cols["time"]}
    for coord, var, fmu, degrees in JAM_COORDINATES:
        key = f"{names[fmu]}.{var}"
        if key in cols:
            kin[coord] = np.degrees(cols[key]) if degrees else cols[key]
    if len(kin) > 1:
        paths.append(write_table(out / "knee_kinematics.mot", kin, name="knee_kinematics", version=1,
                                 in_degrees=True, comments=("Units are S.I. units (second, meters); rotations "
                                                            "in degrees; tibia in femur, Z-X-Y (OpenSim-JAM names)",)))
    return paths


GAIT_FIGURES = ("contact_bw.png", "ligament_forces.png", "secondary_kinematics.png", "quadriceps_force.png", "muscle_forces.png")


def _plots(result, out, body_mass, gait, knee):
    """Write the gait figures (:func:`gait_figures`) as PNG into ``out`` and close them; returns the paths."""
    from .plotting import save

    return [save(f, Path(out) / name, dpi=120) for name, f in gait_figures(result, body_mass, gait, knee).items()]


def _events(x, stance):
    """x positions of toe-off (stance -> swing) and heel strike (swing -> stance) from the in_stance flag."""
    if stance is None or stance.size < 2:
        return [], []
    st = stance > 0.5
    d = np.diff(st.astype(int))
    return [float(x[i + 1]) for i in np.flatnonzero(d < 0)], [float(x[i + 1]) for i in np.flatnonzero(d > 0)]


def _segments(x, mask):
    """(x start, x end) of each run of True in ``mask`` longer than one sample."""
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    return [(float(x[a]), float(x[b - 1])) for a, b in zip(edges[::2], edges[1::2]) if b - a > 1]


def _mark_events(ax, toe_off, heel_strike, label=True):
    for k, xv in enumerate(toe_off):
        ax.axvline(xv, color="0.3", ls="--", lw=0.9, label="toe-off" if label and k == 0 else None)
    for k, xv in enumerate(heel_strike):
        ax.axvline(xv, color="0.3", ls=":", lw=0.9, label="heel strike" if label and k == 0 else None)


def gait_figures(result: CosimResult, body_mass: float, gait="Gait", knee="Knee") -> dict:
    """Figures of a completed gait run, name -> matplotlib Figure (caller saves and closes).

    contact_bw.png: medial/lateral/total tibiofemoral contact (BW) with the instrumented-implant
    stance-peak band and swing value (:data:`knee_fmu.core.literature.GAIT_CONTACT_LITERATURE`);
    ligament_forces.png: bundle forces (N), one panel per ligament; secondary_kinematics.png:
    rotations (deg) and translations (mm) on separate axes; quadriceps_force.png: force (N) and
    unbalanced flexor moment (N.m) on separate axes. Toe-off is marked on every panel.
    """
    from .plotting import pyplot

    plt = pyplot()
    bw = body_weight(body_mass)
    t = result.array("time")
    figs = {}
    if t.size == 0:
        return figs
    phase = _col(result, f"{gait}.gait.phase")
    if phase is not None and phase.size > 1 and phase[-1] < phase[-2]:
        phase = phase.copy()
        phase[-1] += 1.0    # the last point just past the cycle end: 100 %, not 0 %
    x, xlabel = (100 * phase, "gait cycle (%)") if phase is not None else (t, "time (s)")
    if phase is not None and np.any(np.diff(phase) < 0):   # several cycles: plot against time
        x, xlabel = t, "time (s)"
    stance = _col(result, f"{gait}.gait.in_stance")
    panels = _Panels(x, xlabel, *_events(x, stance))

    pt = _col(result, f"{knee}.patellar_tendon.force")
    for name, fig in (("contact_bw.png", _contact_figure(plt, panels, result, stance, bw, body_mass, gait, knee)),
                      ("ligament_forces.png", _ligament_figure(plt, panels, result, pt, knee)),
                      ("secondary_kinematics.png", _kinematics_figure(plt, panels, result, knee)),
                      ("quadriceps_force.png", _quadriceps_figure(plt, panels, result, pt, gait)),
                      ("muscle_forces.png", _muscle_figure(plt, panels, result, gait))):
        if fig is not None:
            figs[name] = fig
    return figs


class _Panels:
    """What every gait panel shares: the x axis (gait cycle % or time, its label) and the gait events on it."""

    def __init__(self, x, xlabel, toe_off, heel_strike):
        self.x, self.xlabel, self.toe_off, self.heel_strike = x, xlabel, toe_off, heel_strike

    def finish(self, ax, ylabel, title, ncol=2):
        """Events, labels, grid and a legend below the axes (so it never hides a curve or a literature band)."""
        from .plotting import LEGEND_FONTSIZE

        _mark_events(ax, self.toe_off, self.heel_strike)
        ax.set_xlabel(self.xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        # below the axes, so the legend never hides a curve or a literature band
        ax.legend(fontsize=LEGEND_FONTSIZE, ncol=ncol, loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False)


def _contact_figure(plt, panels, result, stance, bw, body_mass, gait, knee):
    """contact_bw.png: medial/lateral/total contact (BW) with the implant data's stance-peak band and swing value."""
    from ..core import literature as lit
    from .plotting import COMPARTMENT_COLORS, LITERATURE_COLOR

    x, finish, t = panels.x, panels.finish, result.array("time")
    med, lat = _col(result, f"{knee}.contact.medial.force"), _col(result, f"{knee}.contact.lateral.force")
    if med is not None and lat is not None:
        f, ax = plt.subplots(figsize=(8.5, 6.4))
        for name, y in (("medial", med / bw), ("lateral", lat / bw), ("total", (med + lat) / bw)):
            ax.plot(x, y, color=COMPARTMENT_COLORS[name], lw=1.3, label=f"model {name}")
        ref = lit.GAIT_CONTACT_LITERATURE
        st = stance > 0.5 if stance is not None else np.ones_like(t, bool)
        lo, hi = ref["stance_peak_total_bw_range"]
        for k, (a, b) in enumerate(_segments(x, st)):     # over each stance, heel strike to toe-off
            ax.fill_between([a, b], lo, hi, color=LITERATURE_COLOR, alpha=0.3, lw=0,
                            label=f"stance peak total, implants {lo:g}-{hi:g} BW ({ref['stance_peak_total_source']})" if k == 0 else None)
            ax.hlines(ref["stance_peak_total_bw_mean"], a, b, color="darkgoldenrod", ls="-.", lw=1.0,
                      label=f"mean peak total walking {ref['stance_peak_total_bw_mean']:g} BW ({ref['stance_peak_total_mean_source']})"
                      if k == 0 else None)
        flex = _col(result, f"{gait}.knee.flexion")
        sw = ~st
        if flex is not None and np.any(sw):
            i_pk = np.flatnonzero(sw)[np.nanargmax(flex[sw])]
            v, tol = ref["swing_60deg_compartment_bw"], lit.CONTACT_TOLERANCE
            ax.errorbar([x[i_pk]], [v], yerr=[tol], fmt="D", color="darkgoldenrod", capsize=4, ms=5,
                        label=f"swing at ~60 deg flexion, per compartment {v:g} +/- {tol:g} BW ({ref['swing_source']})")
        tot = (med + lat) / bw
        if np.any(sw) and np.any(st) and np.nanmax(tot[sw]) > np.nanmax(tot[st]):
            # flagged: a swing peak (terminal swing, the hamstrings decelerating the shank) above the stance peak
            i_sw = np.flatnonzero(sw)[np.nanargmax(tot[sw])]
            ax.plot([x[i_sw]], [tot[i_sw]], marker="v", color="crimson", ms=9, ls="none",
                    label=f"swing peak {tot[i_sw]:.2f} BW above the stance peak {np.nanmax(tot[st]):.2f} BW")
            ax.annotate("swing peak above stance peak", (x[i_sw], tot[i_sw]), textcoords="offset points", xytext=(-60, 10),
                        color="crimson", fontsize=8)
        finish(ax, f"tibiofemoral contact force (BW), 1 BW = {body_mass:.1f} kg x g",
               "Tibiofemoral contact force: model and instrumented-implant data\n"
               "(toe-off and heel strike from the gait FMU's in_stance)", ncol=1)
        return f
    return None


def _ligament_figure(plt, panels, result, pt, knee):
    """ligament_forces.png: bundle forces (N), one panel per ligament."""
    from .plotting import bundle_style, grouped, panel_grid

    x, finish = panels.x, panels.finish
    ligs = {k.split(".")[2]: result.array(k) for k in result.columns
            if k.startswith(f"{knee}.ligament.") and k.endswith(".force")}
    if ligs:
        groups = grouped(ligs)
        f, axes = panel_grid(plt, len(groups), ncols=3, panel_size=(5.0, 4.3), sharex=False)
        for ax, (title, names) in zip(axes, groups):
            if title == "patellar tendon" and pt is not None:
                ax.plot(x, pt, color="tab:red", lw=3.0, alpha=0.3, label="patellar tendon total")
            for n in names:
                ax.plot(x, ligs[n], lw=1.3, **bundle_style(n))
            finish(ax, "bundle force (N)", title, ncol=2)
        f.suptitle("Ligament bundle forces in the gait cycle (one panel per ligament; toe-off and heel strike from the gait FMU's in_stance)")
        return f
    return None


def _kinematics_figure(plt, panels, result, knee):
    """secondary_kinematics.png: rotations (deg) and translations (mm) of the tibia, on separate axes."""
    from .plotting import panel_grid

    x, finish = panels.x, panels.finish
    rot = [(n, _col(result, f"{knee}.tibia.{n}")) for n in ("adduction", "internal_rotation")]
    tra = [(n, _col(result, f"{knee}.tibia.{n}")) for n in ("anterior", "superior", "lateral")]
    rot, tra = [(n, y) for n, y in rot if y is not None], [(n, y) for n, y in tra if y is not None]
    if rot or tra:
        f, axes = panel_grid(plt, 2, ncols=2, panel_size=(5.5, 4.4), sharex=False)
        for n, y in rot:
            axes[0].plot(x, np.degrees(y), lw=1.3, label=f"tibia {n.replace('_', ' ')}")
        finish(axes[0], "rotation (deg)", "secondary rotations (tibia in femur, Z-X-Y)")
        for n, y in tra:
            axes[1].plot(x, 1000 * y, lw=1.3, label=f"tibia {n}")
        finish(axes[1], "translation (mm)", "tibia translations (femur frame)")
        f.suptitle("Secondary tibiofemoral kinematics (toe-off and heel strike from the gait FMU's in_stance)")
        return f
    return None


def _quadriceps_figure(plt, panels, result, pt, gait):
    """quadriceps_force.png: quadriceps force (N) and the unbalanced flexor moment (N.m), on separate axes."""
    from .plotting import panel_grid

    x, finish = panels.x, panels.finish
    q = _col(result, f"{gait}.quadriceps.force")
    if q is not None:
        fm = _col(result, f"{gait}.gait.unbalanced_flexor_moment")
        f, axes = panel_grid(plt, 2 if fm is not None else 1, ncols=2, panel_size=(5.5, 4.4), sharex=False)
        axes[0].plot(x, q, color="tab:red", lw=1.3, label="quadriceps force (gait FMU)")
        if pt is not None:
            axes[0].plot(x, pt, color="tab:blue", lw=1.1, ls="-.", label="patellar tendon force (knee FMU)")
        finish(axes[0], "force (N)", "Quadriceps force")
        if fm is not None:
            axes[1].plot(x, fm, color="tab:purple", lw=1.3, label="unbalanced flexor moment")
            axes[1].axhline(0, color="k", lw=0.6)
            finish(axes[1], "moment (N.m)", "Knee flexor moment the quadriceps could not balance")
        return f
    return None


def _muscle_figure(plt, panels, result, gait):
    """muscle_forces.png: each recorded muscle's force (N), one panel each (switched-off muscles named in the title)."""
    from .plotting import panel_grid

    x, finish = panels.x, panels.finish
    muscles = [(m, _col(result, f"{gait}.{m}.force")) for m in MUSCLES]
    off = [m for m, y in muscles if y is not None and not np.any(y != 0)]     # recorded but switched off: 0 N throughout
    muscles = [(m, y) for m, y in muscles if y is not None and m not in off]
    if muscles:
        f, axes = panel_grid(plt, len(muscles), ncols=3, panel_size=(5.0, 4.2), sharex=False)
        for ax, (m, y) in zip(axes, muscles):     # one panel each: a 900 N hamstrings pull never hides a 50 N support
            ax.plot(x, y, lw=1.3, color="tab:red" if m == "quadriceps" else "tab:green", label=f"{m.replace('_', ' ')} (gait FMU)")
            finish(ax, "force (N)", m.replace("_", " "), ncol=1)
        f.suptitle("Muscle forces of the gait model (toe-off and heel strike from the gait FMU's in_stance)"
                   + (f"; 0 N throughout: {', '.join(m.replace('_', ' ') for m in off)}" if off else ""))
        return f
    return None


def _contact_rows(s: dict, f) -> list:
    """summary.md rows: area and mean/peak pressure per compartment at the stance peak, the least compartment
    force over the cycle and the stance IR range, beside the cadaver figures and the project's gait targets."""
    ref, tg = lit.CADAVER_CONTACT, lit.GAIT_TARGETS
    area = " / ".join(f"{a:.0f} mm2 ({k})" for k, a in lit.CADAVER_COMPARTMENT_AREA_MM2.items())
    mean = " / ".join(f"{p:.1f} MPa ({k})" for k, p in lit.CADAVER_MEAN_PRESSURE_MPA.items())
    peak = " / ".join(f"{p:g} MPa ({k})" for k, p in ref["peak_pressure_MPa"].items())
    rows = []
    for side in ("medial", "lateral"):
        rows += [f"| {side} contact area at the stance peak | {f(s.get(f'peak_stance_{side}_area_mm2'), '{:.0f}')} mm2 "
                 f"(at {f(s.get(f'peak_stance_{side}_force_N'), '{:.0f}')} N) | "
                 f"cadaver at {ref['load_N']:g} N total: {area} |",
                 f"| {side} mean pressure at the stance peak | {f(s.get(f'peak_stance_{side}_mean_pressure_MPa'))} MPa | "
                 f"cadaver at {ref['load_N']:g} N: {mean}; target <= {tg['peak_stance_mean_pressure_MPa']:g} MPa |",
                 f"| {side} peak pressure at the stance peak | {f(s.get(f'peak_stance_{side}_peak_pressure_MPa'))} MPa | "
                 f"cadaver at {ref['load_N']:g} N: {peak} |",
                 f"| {side} largest mean pressure anywhere in stance | {f(s.get(f'max_stance_{side}_mean_pressure_MPa'))} MPa | "
                 f"target <= {tg['peak_stance_mean_pressure_MPa']:g} MPa |"]
    rows += [f"| least compartment force over the cycle: medial / lateral | {f(s.get('min_medial_contact_bw'), '{:.3f}')} / "
             f"{f(s.get('min_lateral_contact_bw'), '{:.3f}')} BW | target >= {tg['min_compartment_bw']:g} BW |",
             f"| tibial internal-rotation range in stance | {f(s.get('stance_internal_rotation_range_deg'), '{:.1f}')} deg | "
             f"target <= {tg['stance_ir_range_deg']:g} deg |"]
    if "peak_knee_reserve_moment_Nm" in s:
        rows.append("| largest reserve actuator moment: hip / knee / ankle (static optimization; 0 under the rules) | "
                    + " / ".join(f(s.get(f"peak_{j}_reserve_moment_Nm")) for j in ("hip", "knee", "ankle"))
                    + " N.m | what the muscles could not carry: small (<= 1 N.m) |")
    return rows


def _trial_md(c, f) -> list:
    """summary.md section: stance secondary kinematics beside the trial's own knee coordinates."""
    if not c:
        return []
    lines = ["## Stance secondary kinematics beside the trial's own knee coordinates", ""]
    if c["status"] != "compared":
        return lines + [f"Comparison skipped: {c['reason']}.", ""]
    what = ("the knee coordinates in the trial's IK file" if c.get("user_trial") else
            "the normative cycle's source trial, whose knee coordinates come from a published concurrent-optimization knee "
            "model of the same subject and motion")
    lines += [f"Trial: `{c['file']}`, the cycle from heel strike {c['heel_strike_s']:.3f} s for {c['duration_s']:.4f} s; "
              f"{c['stance_samples']} stance samples. A comparison with {what}, not a calibration target. Conventions: "
              + c["conventions"] + ".", "",
              "| coordinate | model range in stance | trial range in stance | RMS difference | mean offset (model - trial) "
              "| RMS difference, offset removed | correlation |", "|---|---|---|---|---|---|---|"]
    rows = ([(f"knee flexion (gait FMU vs trial {'-' if c['flexion_sign'] < 0 else ''}{c['flexion_column']}: alignment check)",
              c["flexion_alignment"])] if "flexion_alignment" in c else [])
    rows += [(f"{v['label']} ({k})", v) for k, v in c["coordinates"].items()]
    for label, v in rows:
        u = v["unit"]
        lines.append(f"| {label} | {v['model_min']:.1f} to {v['model_max']:.1f} {u} ({v['model_range']:.1f}) | "
                     f"{v['trial_min']:.1f} to {v['trial_max']:.1f} {u} ({v['trial_range']:.1f}) | {v['rms_difference']:.2f} {u} | "
                     f"{v['mean_offset']:+.2f} {u} | {v['rms_difference_offset_removed']:.2f} {u} | {f(v['correlation'])} |")
    if c["missing"]:
        lines.append(f"\nNot compared (column missing): {', '.join(c['missing'])}.")
    if "flexion_skipped" in c:
        lines.append(f"\nKnee flexion not compared: {c['flexion_skipped']}.")
    return lines + [""]


def _stance_kinematics_md(sk, s: dict, f) -> list:
    """summary.md section: stance IR and AP ranges beside the in-vivo ranges and the trial; the medial share of stance."""
    if not sk:
        return []
    lines = ["## Stance internal rotation and anterior translation beside the in-vivo range", ""]
    if sk.get("status") != "computed":
        return lines + [f"Not computed: {sk.get('reason')}.", ""]
    lines += [f"Over the stance samples. In vivo: {sk['source']}: ranges of motion through stance, mean +/- SD across "
              f"subjects. The study gives ranges, not absolute curves: `{STANCE_KINEMATICS_FIGURE}` draws each as a band of "
              "the mean range centred on the model's stance mean (dotted: the mean range + 1 SD). Trial: the "
              "`knee_rot_r` / `knee_tx_r` of the trial's IK file where it has them (RMS and correlation over stance, as in "
              "the trial comparison).", "",
              "| quantity | model in stance: min to max (range) | model stance mean | in vivo range (mean +/- SD) | model range "
              "within in vivo mean +/- SD | trial range in stance | RMS difference to trial | mean offset (model - trial) "
              "| correlation with trial |", "|---|---|---|---|---|---|---|---|---|"]
    for v in sk["quantities"].values():
        u, t = v["unit"], v["trial"]
        trial = ([f"{t['trial_range']:.1f} {u} ({v['trial_column']})", f"{t['rms_difference']:.2f} {u}",
                  f"{t['mean_offset']:+.2f} {u}", f(t["correlation"])] if t is not None else
                 [f"n/a ({v['trial_note']})", "n/a", "n/a", "n/a"])
        lines.append(f"| {v['label']} | {v['model_min']:.1f} to {v['model_max']:.1f} {u} ({v['model_range']:.1f}) | "
                     f"{v['model_mean']:.2f} {u} | {v['in_vivo_range']:g} +/- {v['in_vivo_sd']:g} {u} ({sk['short']}) | "
                     f"{'yes' if v['range_within_in_vivo'] else 'no'} | " + " | ".join(trial) + " |")
    lines += ["", _share_sentence(s, f), ""]
    return lines


def _rotation_centre_md(rc) -> list:
    """summary.md section: where the knee pivots axially in stance, beside the trial's own knee and in vivo."""
    if not rc:
        return []
    lines = ["## Where the knee pivots in stance", ""]
    if rc.get("status") != "computed":
        return lines + [f"Not computed: {rc.get('reason')}.", ""]
    iv = rc["in_vivo"]
    lines += ["The centre of the femur's axial rotation on the tibia over the stance samples "
              "(`knee_fmu.report.rotation_centre`): the point of the tibia's transverse plane nearest to all positions of "
              "the femur's medial-lateral axis (+ lateral of the knee centre), and the share of the instantaneous centres "
              f"(crossings of the axis with its next position turned by at least the angle shown) that lie medial. In vivo: "
              f"{iv['source']}: {iv['finding']}.", "",
              "| knee | axial turn over stance | average centre: lateral (mm), anterior (mm) | side | instantaneous centres "
              "medial (share) | median instantaneous lateral position |", "|---|---|---|---|---|---|"]
    for name, c in (("model", rc["model"]), ("trial (its own knee coordinates)", rc.get("trial"))):
        if c is None:
            continue
        if c.get("status") != "computed":
            lines.append(f"| {name} | {c['axial_turn_range_deg']:.1f} deg | {c.get('reason')} | | | |")
            continue
        share = c["instantaneous_medial_share"]
        lines.append(f"| {name} | {c['axial_turn_range_deg']:.1f} deg | {c['average_lateral_mm']:+.1f}, {c['average_anterior_mm']:+.1f} | "
                     f"{c['average_side']} | " + ("n/a" if share is None else
                                                 f"{share:.2f} of {c['instantaneous_count']} (min turn {c['min_angle_deg']:g} deg)")
                     + " | " + ("n/a" if c["instantaneous_lateral_median_mm"] is None else f"{c['instantaneous_lateral_median_mm']:+.1f} mm")
                     + " |")
    lines += ["", f"In vivo the average centre is lateral and the instantaneous centre medial in less than "
              f"{iv['medial_share_below']:.0%} of stance ({iv['short']}).", ""]
    return lines


def _share_sentence(s: dict, f) -> str:
    c = s.get("measured_contact") or {}
    meas = (f"measured {f(c['stance_medial_share']['measured'])} (`{Path(c['file']).name}`)" if c.get("status") == "compared"
            else "no measured contact given (gait_cycle.py --measured-contact)")
    return (f"Medial share of the stance contact impulse (medial / total, first cycle, heel strike to toe-off): model "
            f"{f(s.get('stance_medial_share'))}, {meas}.")


def _model_md(s: dict) -> list:
    """The knee model and the subject the run used."""
    lines = []
    if "model_file" in s:
        lines += [f"Knee model: `{s['model_file']}`" + (f" ({s['model_name']})" if s.get("model_name") else "")
                  + (f"; contact: {s['model_contact']}; menisci: {s['model_meniscus']}" if "model_contact" in s else "") + ".", ""]
    if "body_mass" in s:
        lines += [f"BW = {s['body_mass']:.1f} kg x g ({s.get('body_mass_source', 'body_mass')})"
                  + (f"; height {s['height_m']:.2f} m" if "height_m" in s else "") + ".", ""]
    for w in s.get("trial_warnings", ()):
        lines += [f"**Warning:** {w}.", ""]
    return lines


def _meniscus_note(s: dict) -> str:
    kind = s.get("model_meniscus")
    if kind is None:
        return "Compare with the intact or the menisci-removed figures according to the model's menisci."
    if kind == "none":
        return "This model has no menisci: its cartilage-to-cartilage contact compares with the menisci-removed figures."
    return (f"This model has meniscal rims ({kind}): its compartment forces and areas include the rims' share, to be "
            "compared with the intact figures.")


def _swing_flag_rows(s: dict, f) -> list:
    if not s.get("swing_peak_above_stance_peak"):
        return []
    at = f" at {s['peak_swing_cycle_pct']:.0f} % of the cycle" if "peak_swing_cycle_pct" in s else ""
    return [f"| **flag: swing peak above the stance peak** | {f(s.get('peak_swing_total_contact_bw'))} BW{at} "
            f"(stance peak {f(s.get('peak_total_contact_bw'))} BW; hamstrings peak {f(s.get('peak_hamstrings_force_N'), '{:.0f}')} N) "
            "| implants: swing contact well below stance |"]


def _summary_md(s: dict) -> str:
    def f(v, fmt="{:.2f}"):
        return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)

    lines = ["# Gait co-simulation summary", ""]
    if not s.get("completed", True):
        lines += ["**Run failed: no results.**", "", f"Reason: {s.get('message', '')}", ""]
        if s.get("status") == "failed" and s.get("steps", 0) > 0:
            lines += [f"Communication steps completed: {s.get('steps', 0)}; simulated {f(s.get('simulated_s'), '{:.4f}')} s "
                      "(partial columns in results.csv / results.sto, for diagnosis only).", ""]
        else:
            lines += [f"Communication steps completed: {s.get('steps', 0)}; no result columns were written.", ""]
        return "\n".join(lines) + "\n"
    lines += _model_md(s)
    lines += ["| quantity | model | literature |", "|---|---|---|",
              f"| peak total tibiofemoral contact in stance | {f(s.get('peak_total_contact_bw'))} BW | "
              f"{LITERATURE['peak_total_contact_bw'][0]} ({LITERATURE['peak_total_contact_bw'][1]}) |",
              f"| peak medial contact in stance | {f(s.get('peak_medial_contact_bw'))} BW | medial carries most |",
              f"| peak lateral contact in stance | {f(s.get('peak_lateral_contact_bw'))} BW | |",
              f"| swing, flexion 0-10 deg: medial / lateral | {f(s.get('swing_extension_medial_bw'))} / "
              f"{f(s.get('swing_extension_lateral_bw'))} BW | 0.6 / 0.6 BW (seed, 5 deg) |",
              f"| swing, peak flexion {f(s.get('swing_peak_flexion_deg'), '{:.0f}')} deg: medial / lateral | "
              f"{f(s.get('swing_peak_flexion_medial_bw'))} / {f(s.get('swing_peak_flexion_lateral_bw'))} BW | "
              "0.2 / 0.1 (seed, 60 deg); 0.22 (implant) |",
              *_contact_rows(s, f),
              f"| medial share of the stance contact impulse (medial / total) | {f(s.get('stance_medial_share'))} | "
              + (f"measured {f(s['measured_contact']['stance_medial_share']['measured'])} |"
                 if (s.get("measured_contact") or {}).get("status") == "compared" else "no measured contact given |"),
              *_swing_flag_rows(s, f),
              "", "Numbers are reported side by side, not tuned to the literature. Cadaver figures: "
              f"{lit.CADAVER_CONTACT['source']}; whole-knee area halved per compartment (an equal split). " + _meniscus_note(s)
              + " Targets: the project's gait targets (knee_fmu.core.literature.GAIT_TARGETS), not literature values.", "",
              *_measured_md(s.get("measured_contact"), f),
              *_trial_md(s.get("kinematics_vs_trial"), f),
              *_stance_kinematics_md(s.get("stance_kinematics"), s, f),
              *_rotation_centre_md(s.get("stance_rotation_centre")),
              "| run | value |", "|---|---|",
              f"| simulated | {f(s.get('simulated_s'), '{:.4f}')} s |",
              f"| wall clock, stepping | {f(s.get('wall_s'), '{:.2f}')} s |",
              f"| wall clock, instantiate + initialize | {f(s.get('init_s'), '{:.2f}')} s |",
              f"| real-time factor (simulated / wall) | {f(s.get('real_time_factor'), '{:.3f}')} |",
              f"| communication steps | {s.get('steps')} |",
              f"| discarded steps (retried with h/2) | {s.get('discarded_steps')} |",
              f"| FMU passes (iterations) | {s.get('iterations')} |"]
    for k in ("step_s", "ordering", "iterate", "cycle_s"):
        if k in s:
            lines.append(f"| {k} | {s[k]} |")
    trial = [k for k in s if k.startswith("trial_") and k != "trial_warnings"]
    if trial:
        lines += ["", "| user trial | value |", "|---|---|"]
        lines += [f"| {k[6:]} | {f(s[k], '{:.4f}') if isinstance(s[k], float) else s[k]} |" for k in trial]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- measured contact forces beside the model

class MeasuredContactError(KneeFmuError, ValueError):
    """An unusable measured-contact CSV; the message names the file and, where known, the line and column."""


#: columns of the measured-contact CSV (docs/opensim_data.md): time in s on the trial files' clock, forces in N
MEASURED_COLUMNS = ("time", "medial_N", "lateral_N")


def read_measured_contact(path) -> dict:
    """Read a measured tibiofemoral contact CSV: a header line naming at least time, medial_N, lateral_N (any order,
    more columns allowed, ``#`` lines skipped), then one row per sample; time (s) on the IK/GRF files' clock, strictly
    increasing; forces (N, compression positive).  Returns {file, time, medial, lateral} (arrays); raises
    MeasuredContactError naming the file, line and column, with values as written in the file."""
    path = Path(path)
    if not path.is_file():
        raise MeasuredContactError(f"{path}: file not found" if not path.exists() else f"{path}: not a regular file")
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    rows = [(i + 1, l) for i, l in enumerate(lines) if l.strip() and not l.lstrip().startswith("#")]
    if not rows:
        raise MeasuredContactError(f"{path}: file is empty")
    head_line, head = rows[0]
    labels = [c.strip() for c in head.split(",")]
    for c in MEASURED_COLUMNS:
        if c not in labels:
            raise MeasuredContactError(f"{path}, line {head_line}: column {c!r} missing; the header names {labels[:8]} "
                                       f"(needed: {', '.join(MEASURED_COLUMNS)})")
    idx = [labels.index(c) for c in MEASURED_COLUMNS]
    data = []
    for number, line in rows[1:]:
        cells = [c.strip() for c in line.split(",")]
        if len(cells) < len(labels):
            raise MeasuredContactError(f"{path}, line {number}: truncated row ({len(cells)} values for {len(labels)} columns)")
        vals = []
        for j, c in zip(idx, MEASURED_COLUMNS):
            try:
                v = float(cells[j])
            except ValueError:
                raise MeasuredContactError(f"{path}, line {number}, column {c!r}: non-numeric value {cells[j]!r}") from None
            if not math.isfinite(v):
                raise MeasuredContactError(f"{path}, line {number}, column {c!r}: non-finite value {cells[j]!r}")
            vals.append(v)
        if data and not vals[0] > data[-1][0]:
            raise MeasuredContactError(f"{path}, line {number}, column 'time': time must increase, got {cells[idx[0]]} "
                                       f"after {data[-1][0]:g}")
        data.append(vals)
    if len(data) < 3:
        raise MeasuredContactError(f"{path}: fewer than 3 data rows")
    a = np.array(data)
    return {"file": str(path), "time": a[:, 0], "medial": a[:, 1], "lateral": a[:, 2]}


def measured_contact_coverage(measured: dict, start: float, end: float):
    """Raise MeasuredContactError unless the measured time covers [start, end] s (within one sample)."""
    t = measured["time"]
    tol = float(np.max(np.diff(t)))
    if t[0] > start + tol or t[-1] < end - tol:
        raise MeasuredContactError(f"{measured['file']}: time {t[0]:.3f}-{t[-1]:.3f} s does not cover the cycle "
                                   f"{start:.3f}-{end:.3f} s of the trial files")


def _r2(model, meas):
    ss = float(np.sum((meas - meas.mean()) ** 2))
    return float(1.0 - np.sum((model - meas) ** 2) / ss) if ss > 0 else None


def _two_peaks(x, y, st):
    """The stance's two peaks: the largest local maximum in the first and in the second half of stance (the half's
    largest value when it has none inside): [(value, x at peak)]."""
    i = np.flatnonzero(st)
    if i.size < 4:
        return []
    half = i.size // 2
    out = []
    for part in (i[:half], i[half:]):
        inner = part[1:-1]
        local = inner[(y[inner] >= y[inner - 1]) & (y[inner] >= y[inner + 1])] if inner.size else inner
        pool = local if local.size else part
        k = pool[np.nanargmax(y[pool])]
        out.append((float(y[k]), float(x[k])))
    return out


def compare_measured_contact(result: CosimResult, measured: dict, heel_strike: float, duration: float, body_mass: float,
                             gait="Gait", knee="Knee") -> dict:
    """Model tibiofemoral contact against measured forces, aligned by the same heel strikes.

    The model's sample at cycle phase p meets the measurement at ``heel_strike + p * duration`` (s, the trial's clock).
    Per compartment (medial, lateral) and total, over the cycle and over stance: RMS error (N and BW) and R^2 (of the
    measurement); the stance's two peaks (first and second half of stance: BW and % of the cycle); the medial share
    of the stance impulse (medial / total).
    """
    bw = body_weight(body_mass)
    phase, stance = _col(result, f"{gait}.gait.phase"), _col(result, f"{gait}.gait.in_stance")
    med, lat = _col(result, f"{knee}.contact.medial.force"), _col(result, f"{knee}.contact.lateral.force")
    if phase is None or stance is None or med is None or lat is None:
        return {"status": "skipped", "reason": "no gait phase / stance / contact force columns to compare"}
    ph, first = _first_cycle(phase)     # the first cycle only
    p = ph[first]
    t_trial = heel_strike + p * duration
    model = {"medial": med[first], "lateral": lat[first]}
    model["total"] = model["medial"] + model["lateral"]
    meas = {k: np.interp(t_trial, measured["time"], measured[k]) for k in ("medial", "lateral")}
    meas["total"] = meas["medial"] + meas["lateral"]
    st = (stance[first] > 0.5) & (p < 1.0)      # the point at 100 % is the next cycle's heel strike
    x = 100 * p
    out = {"status": "compared", "file": measured["file"], "heel_strike_s": heel_strike, "duration_s": duration,
           "body_mass_kg": body_mass, "samples": int(p.size), "stance_samples": int(np.count_nonzero(st)),
           "alignment": "model phase p at trial time heel_strike + p * duration (the same heel strikes)", "compartments": {}}
    for k in ("medial", "lateral", "total"):
        row = {}
        for where, m in (("cycle", np.ones_like(st)), ("stance", st)):
            d = model[k][m] - meas[k][m]
            rms = float(np.sqrt(np.mean(d ** 2))) if np.any(m) else float("nan")
            row[where] = {"rms_N": rms, "rms_bw": rms / bw, "r2": _r2(model[k][m], meas[k][m]) if np.any(m) else None,
                          "mean_model_bw": float(np.mean(model[k][m]) / bw), "mean_measured_bw": float(np.mean(meas[k][m]) / bw)}
        row["peaks_model"] = [{"bw": v / bw, "N": v, "cycle_pct": xx} for v, xx in _two_peaks(x, model[k], st)]
        row["peaks_measured"] = [{"bw": v / bw, "N": v, "cycle_pct": xx} for v, xx in _two_peaks(x, meas[k], st)]
        out["compartments"][k] = row
    out["stance_medial_share"] = {name: medial_share(x, f["medial"], f["lateral"], st) for name, f in (("model", model),
                                                                                                    ("measured", meas))}
    out["_curves"] = {"x": x, "stance": st, **{f"model_{k}": v / bw for k, v in model.items()},
                      **{f"measured_{k}": v / bw for k, v in meas.items()}}
    return out


def measured_contact_figure(c: dict):
    """measured_contact.png: model against measured medial, lateral and total contact (BW) over the cycle."""
    from .plotting import COMPARTMENT_COLORS, LEGEND_FONTSIZE, panel_grid, pyplot

    plt = pyplot()
    cv = c["_curves"]
    fig, axes = panel_grid(plt, 3, ncols=3, panel_size=(5.2, 4.4), sharex=False)
    toe = _events(cv["x"], cv["stance"].astype(float))[0]
    top = max(np.nanmax(cv["model_total"]), np.nanmax(cv["measured_total"]))
    for ax, k in zip(axes, ("medial", "lateral", "total")):
        s = c["compartments"][k]["stance"]
        ax.plot(cv["x"], cv[f"model_{k}"], color=COMPARTMENT_COLORS[k], lw=1.5, label="model")
        ax.plot(cv["x"], cv[f"measured_{k}"], color="k", ls="--", lw=1.2, label="measured")
        for j, xv in enumerate(toe):
            ax.axvline(xv, color="0.3", ls=":", lw=0.9, label="toe-off" if j == 0 else None)
        ax.set_ylim(0, 1.08 * top)     # one scale for model and measurement, every panel
        r2 = "n/a" if s["r2"] is None else f"{s['r2']:.2f}"
        ax.set(xlabel="gait cycle (%)", ylabel=f"contact force (BW), 1 BW = {c['body_mass_kg']:.1f} kg x g",
               title=f"{k}: stance RMS {s['rms_bw']:.2f} BW, R2 {r2}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=LEGEND_FONTSIZE, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False)
    fig.suptitle(f"Tibiofemoral contact: model against measured ({Path(c['file']).name}, heel strike {c['heel_strike_s']:.3f} s)")
    return fig


def _measured_md(c, f) -> list:
    if not c:
        return []
    lines = ["## Contact force: model against measured", ""]
    if c["status"] != "compared":
        return lines + [f"Comparison skipped: {c['reason']}.", ""]
    lines += [f"Measured: `{c['file']}`, aligned by the same heel strikes (cycle from {c['heel_strike_s']:.3f} s for "
              f"{c['duration_s']:.4f} s); BW = {c['body_mass_kg']:.1f} kg x g. R2 is the coefficient of determination of "
              "the measurement (1 - residual / variance).", "",
              "| force | RMS error, cycle | R2, cycle | RMS error, stance | R2, stance | first peak model / measured "
              "(% cycle) | second peak model / measured (% cycle) |", "|---|---|---|---|---|---|---|"]

    def pk(row, j):
        m, y = row["peaks_model"], row["peaks_measured"]
        if len(m) <= j or len(y) <= j:
            return "n/a"
        return f"{m[j]['bw']:.2f} ({m[j]['cycle_pct']:.0f} %) / {y[j]['bw']:.2f} ({y[j]['cycle_pct']:.0f} %) BW"

    for k, row in c["compartments"].items():
        cy, st = row["cycle"], row["stance"]
        lines.append(f"| {k} | {cy['rms_bw']:.2f} BW ({cy['rms_N']:.0f} N) | {f(cy['r2'])} | {st['rms_bw']:.2f} BW "
                     f"({st['rms_N']:.0f} N) | {f(st['r2'])} | {pk(row, 0)} | {pk(row, 1)} |")
    sh = c["stance_medial_share"]
    lines += ["", f"Medial share of the stance contact impulse: model {f(sh['model'], '{:.2f}')}, measured "
              f"{f(sh['measured'], '{:.2f}')}.", ""]
    return lines


def write_cycles_summary(summaries: list, out_dir) -> dict:
    """summary.json / summary.md of several consecutive cycles of a user trial (each cycle's report in cycle_K/)."""
    out = Path(out_dir)
    keys = ("trial_cycle_index", "trial_heel_strike", "trial_duration", "trial_stance_fraction", "peak_total_contact_bw",
            "peak_medial_contact_bw", "peak_lateral_contact_bw", "completed")
    rows = [{k: s.get(k) for k in keys} for s in summaries]
    for r, s in zip(rows, summaries):
        c = s.get("measured_contact") or {}
        if c.get("status") == "compared":
            r["measured_medial_rms_stance_bw"] = c["compartments"]["medial"]["stance"]["rms_bw"]
            r["measured_lateral_rms_stance_bw"] = c["compartments"]["lateral"]["stance"]["rms_bw"]
            r["measured_stance_medial_share"] = c["stance_medial_share"]["measured"]
        r["stance_medial_share"] = s.get("stance_medial_share")
        q = (s.get("stance_kinematics") or {}).get("quantities", {})
        for key in ("internal_rotation", "anterior_translation"):
            if key in q:
                r[f"stance_{key}_range"] = q[key]["model_range"]
                r[f"stance_{key}_within_in_vivo"] = q[key]["range_within_in_vivo"]
    summary = {"completed": all(s.get("completed") for s in summaries), "status": "completed" if all(
        s.get("completed") for s in summaries) else "failed", "cycles": rows, "folders": [f"cycle_{r['trial_cycle_index']}" for r in rows]}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=True))
    ir = lit.STANCE_KINEMATICS_IN_VIVO["internal_rotation_range_deg"]
    ap = lit.STANCE_KINEMATICS_IN_VIVO["anterior_translation_range_mm"]
    lines = ["# Gait co-simulation summary: consecutive cycles of the user's trial", "",
             "Each cycle ran as its own co-simulation from its heel strike, its report in `cycle_K/`.", "",
             "| cycle | heel strike (s) | duration (s) | stance fraction | peak total / medial / lateral in stance (BW) "
             "| measured: stance RMS medial / lateral (BW) | medial share of the stance impulse, model / measured "
             f"| stance IR range (deg), within in vivo {ir[0]:g} +/- {ir[1]:g} | stance AP range (mm), within in vivo "
             f"{ap[0]:g} +/- {ap[1]:g} | completed |", "|---|---|---|---|---|---|---|---|---|---|"]

    def num(v, fmt="{:.2f}"):
        return "n/a" if v is None else fmt.format(v)

    def rng(r, key):
        k = f"stance_{key}_range"
        return f"{r[k]:.1f}, {'yes' if r[f'stance_{key}_within_in_vivo'] else 'no'}" if k in r else "n/a"

    for r in rows:
        meas = (f"{r['measured_medial_rms_stance_bw']:.2f} / {r['measured_lateral_rms_stance_bw']:.2f}"
                if "measured_medial_rms_stance_bw" in r else "n/a")
        pk = " / ".join("n/a" if r[k] is None else f"{r[k]:.2f}" for k in ("peak_total_contact_bw", "peak_medial_contact_bw",
                                                                            "peak_lateral_contact_bw"))
        share = f"{num(r['stance_medial_share'])} / {num(r.get('measured_stance_medial_share'))}"
        lines.append(f"| {r['trial_cycle_index']} | {r['trial_heel_strike']:.3f} | {r['trial_duration']:.4f} | "
                     f"{r['trial_stance_fraction']:.3f} | {pk} | {meas} | {share} | {rng(r, 'internal_rotation')} | "
                     f"{rng(r, 'anterior_translation')} | {r['completed']} |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return summary
