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

from . import literature as lit
from .constants import body_weight
from .cosim.results import CosimResult, write_csv
from .opensim_files import write_table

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


def gait_summary(result: CosimResult, body_mass: float, gait="Gait", knee="Knee") -> dict:
    """Peak contact forces (BW) in stance, swing contact near extension and at peak flexion, run facts."""
    bw = body_weight(body_mass)
    t = result.array("time")
    med = _col(result, f"{knee}.contact.medial.force")
    lat = _col(result, f"{knee}.contact.lateral.force")
    flex = _col(result, f"{gait}.knee.flexion")
    stance = _col(result, f"{gait}.gait.in_stance")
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
    out.update(min_medial_contact_bw=float(np.nanmin(med / bw)), min_lateral_contact_bw=float(np.nanmin(lat / bw)))
    out["peak_cycle_total_contact_bw"] = float(np.nanmax(tot))   # whole cycle (the stance peak above is stance only)
    ham = _col(result, f"{gait}.hamstrings.force")
    if ham is not None:
        out["peak_hamstrings_force_N"] = float(np.nanmax(ham))
    for side in ("medial", "lateral"):
        sup = _col(result, f"{gait}.{side}_support.force")
        if sup is not None:
            out[f"peak_{side}_support_force_N"] = float(np.nanmax(sup))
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
    from .gait.cycle_toml import default_cycle_path, tomllib

    cyc = tomllib.loads(default_cycle_path().read_text())["cycle"]
    return float(cyc["heel_strike_time_in_trial"]), float(cyc["duration"])


def compare_trial_kinematics(result: CosimResult, ik_path, heel_strike: float, duration: float, gait="Gait", knee="Knee") -> dict:
    """Stance secondary kinematics of the knee FMU beside the trial's own knee coordinates (an IK .mot).

    The model's sample at cycle phase p is compared with the trial at time ``heel_strike + p * duration`` (s,
    the trial's clock). Per coordinate over stance: model and trial ranges, RMS difference, mean offset
    (model - trial) and RMS difference once the offset is removed (deg or mm). The trial's knee_flex_r
    against the gait FMU's knee flexion checks the time alignment. A missing file or column is a stated
    reason (``status`` 'skipped'), never an error: this is a comparison, not a calibration target.
    """
    from .opensim_files import OpenSimFileError

    if ik_path is None:
        return {"status": "skipped", "reason": "no trial IK file given (gait_cycle.py --trial-ik PATH)"}
    path = Path(ik_path)
    if not path.is_file():
        return {"status": "skipped", "reason": f"trial IK file {path} not found", "file": str(path)}
    from .gait.opensim import read_mot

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
           "stance_samples": int(np.count_nonzero(st)), "conventions": TRIAL_CONVENTIONS, "coordinates": {}, "missing": []}

    def stats(m, y, unit):
        d = m - y
        return {"unit": unit, "model_min": float(m.min()), "model_max": float(m.max()), "model_range": float(np.ptp(m)),
                "trial_min": float(y.min()), "trial_max": float(y.max()), "trial_range": float(np.ptp(y)),
                "rms_difference": float(np.sqrt(np.mean(d ** 2))), "mean_offset": float(np.mean(d)),
                "rms_difference_offset_removed": float(np.std(d)),
                "correlation": float(np.corrcoef(m, y)[0, 1]) if np.ptp(m) > 0 and np.ptp(y) > 0 else None}

    flex = _col(result, f"{gait}.knee.flexion")
    if flex is not None and "knee_flex_r" in ik:
        out["flexion_alignment"] = stats(np.degrees(flex[st]), np.degrees(np.interp(t_trial[st], t_ik, ik["knee_flex_r"])), "deg")
    for column, var, label, rotation in TRIAL_KNEE_COORDINATES:
        m = _col(result, f"{knee}.{var}")
        if m is None or column not in ik:
            out["missing"].append(column if column not in ik else f"{knee}.{var}")
            continue
        scale = np.degrees(1.0) if rotation else 1e3
        y = np.interp(t_trial[st], t_ik, np.asarray(ik[column], float))
        out["coordinates"][column] = {"label": label, **stats(scale * m[st], scale * y, "deg" if rotation else "mm")}
    return out


def trial_kinematics_figure(result: CosimResult, comparison: dict, gait="Gait", knee="Knee"):
    """trial_kinematics.png: the knee FMU's secondary coordinates beside the trial's own (IK file) over the cycle,
    stance RMS differences in the titles; knee flexion (gait FMU vs trial) as the alignment check."""
    from .gait.opensim import read_mot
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
    panels = [("knee_flex_r", f"{gait}.knee.flexion", "knee flexion (alignment check)", True, comparison.get("flexion_alignment"))]
    panels += [(c, f"{knee}.{v}", lab, rot, comparison["coordinates"].get(c)) for c, v, lab, rot in TRIAL_KNEE_COORDINATES
               if c in comparison["coordinates"]]
    fig, axes = panel_grid(plt, len(panels), ncols=3, panel_size=(5.2, 4.4), sharex=False)
    for ax, (column, var, label, rotation, st) in zip(axes, panels):
        scale, unit = (np.degrees(1.0), "deg") if rotation else (1e3, "mm")
        m = scale * result.array(var)
        y = scale * np.interp(t_trial, t_ik, np.asarray(ik[column], float))
        ax.plot(x[order], m[order], color="tab:blue", lw=1.4, label="knee FMU" if column != "knee_flex_r" else "gait FMU (fitted cycle)")
        ax.plot(x[order][inside[order]], y[order][inside[order]], color="k", ls="--", lw=1.2, label=f"trial {column} (IK file)")
        for k, xv in enumerate(toe_off):
            ax.axvline(xv, color="0.3", ls="--", lw=0.9, label="toe-off" if k == 0 else None)
        title = label if st is None else (f"{label}\nstance RMS {st['rms_difference']:.2g} {unit}, "
                                          f"{st['rms_difference_offset_removed']:.2g} {unit} offset removed")
        ax.set(xlabel="gait cycle (%)", ylabel=f"{label.split(' (')[0]} ({unit})", title=title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=LEGEND_FONTSIZE, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False)
    fig.suptitle(f"Knee coordinates: model beside the trial's own ({Path(comparison['file']).name}, heel strike "
                 f"{comparison['heel_strike_s']:.3f} s); a comparison, not a calibration target")
    return fig


def write_gait_report(result: CosimResult, out_dir, body_mass: float, gait="Gait", knee="Knee",
                      extra: dict | None = None, trial_ik=None, trial_window=None) -> dict:
    """Write results.csv, results.sto, knee_kinematics.mot, PNG plots, summary.md and summary.json; return the summary.

    ``trial_ik``: the walking trial's IK .mot whose knee coordinates are put beside the model's in stance
    (:func:`compare_trial_kinematics`; summary key ``kinematics_vs_trial``, trial_kinematics.png), with
    ``trial_window`` = (heel strike in the trial, cycle duration) in s (default: the normative cycle's).
    A failed run (``result.completed`` False) writes its partial columns and a
    summary that says failed and why, with no peaks and no plots.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for stale in (*GAIT_FIGURES, "trial_kinematics.png"):
        (out / stale).unlink(missing_ok=True)
    write_csv(result, out / "results.csv")
    write_opensim_results(result, out, gait, knee)
    summary = gait_summary(result, body_mass, gait, knee)
    summary.update(extra or {})
    if result.completed:
        _plots(result, out, body_mass, gait, knee)
        hs, dur = trial_window if trial_window is not None else normative_trial_window()
        summary["kinematics_vs_trial"] = compare_trial_kinematics(result, trial_ik, hs, dur, gait, knee)
        if summary["kinematics_vs_trial"]["status"] == "compared":
            from .plotting import save

            save(trial_kinematics_figure(result, summary["kinematics_vs_trial"], gait, knee), out / "trial_kinematics.png", dpi=120)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=True))
    (out / "summary.md").write_text(_summary_md(summary))
    return summary


def write_failed_summary(out_dir, message: str, status: str = "failed") -> dict:
    """Write summary.json/summary.md of a run that did not produce results (no numbers); return the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("results.csv", "results.sto", "knee_kinematics.mot", *GAIT_FIGURES, "trial_kinematics.png"):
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


GAIT_FIGURES = ("contact_bw.png", "ligament_forces.png", "secondary_kinematics.png", "quadriceps_force.png")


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
    stance-peak band and swing value (:data:`knee_fmu.literature.GAIT_CONTACT_LITERATURE`);
    ligament_forces.png: bundle forces (N), one panel per ligament; secondary_kinematics.png:
    rotations (deg) and translations (mm) on separate axes; quadriceps_force.png: force (N) and
    unbalanced flexor moment (N.m) on separate axes. Toe-off is marked on every panel.
    """
    from . import literature as lit
    from .plotting import COMPARTMENT_COLORS, LEGEND_FONTSIZE, LITERATURE_COLOR, bundle_style, grouped, panel_grid, pyplot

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
    toe_off, heel_strike = _events(x, stance)

    def finish(ax, ylabel, title, ncol=2):
        _mark_events(ax, toe_off, heel_strike)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        # below the axes, so the legend never hides a curve or a literature band
        ax.legend(fontsize=LEGEND_FONTSIZE, ncol=ncol, loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False)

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
        finish(ax, "tibiofemoral contact force (BW)", "Tibiofemoral contact force: model and instrumented-implant data\n"
               "(toe-off and heel strike from the gait FMU's in_stance)", ncol=1)
        figs["contact_bw.png"] = f
    ligs = {k.split(".")[2]: result.array(k) for k in result.columns
            if k.startswith(f"{knee}.ligament.") and k.endswith(".force")}
    pt = _col(result, f"{knee}.patellar_tendon.force")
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
        figs["ligament_forces.png"] = f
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
        figs["secondary_kinematics.png"] = f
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
        figs["quadriceps_force.png"] = f
    return figs


def _contact_rows(s: dict, f) -> list:
    """summary.md rows: area and mean/peak pressure per compartment at the stance peak, the least compartment
    force over the cycle and the stance IR range, beside the cadaver figures and the issue 9 targets."""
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
    return rows


def _trial_md(c, f) -> list:
    """summary.md section: stance secondary kinematics beside the trial's own knee coordinates."""
    if not c:
        return []
    lines = ["## Stance secondary kinematics beside the trial's own knee coordinates", ""]
    if c["status"] != "compared":
        return lines + [f"Comparison skipped: {c['reason']}.", ""]
    lines += [f"Trial: `{c['file']}`, the cycle from heel strike {c['heel_strike_s']:.3f} s for {c['duration_s']:.4f} s; "
              f"{c['stance_samples']} stance samples. A comparison with a published concurrent-optimization knee model of the "
              "same subject and motion, not a calibration target. Conventions: " + c["conventions"] + ".", "",
              "| coordinate | model range in stance | trial range in stance | RMS difference | mean offset (model - trial) "
              "| RMS difference, offset removed | correlation |", "|---|---|---|---|---|---|---|"]
    rows = ([("knee flexion (gait FMU vs trial knee_flex_r: alignment check)", c["flexion_alignment"])] if "flexion_alignment" in c else [])
    rows += [(f"{v['label']} ({k})", v) for k, v in c["coordinates"].items()]
    for label, v in rows:
        u = v["unit"]
        lines.append(f"| {label} | {v['model_min']:.1f} to {v['model_max']:.1f} {u} ({v['model_range']:.1f}) | "
                     f"{v['trial_min']:.1f} to {v['trial_max']:.1f} {u} ({v['trial_range']:.1f}) | {v['rms_difference']:.2f} {u} | "
                     f"{v['mean_offset']:+.2f} {u} | {v['rms_difference_offset_removed']:.2f} {u} | {f(v['correlation'])} |")
    if c["missing"]:
        lines.append(f"\nNot compared (column missing): {', '.join(c['missing'])}.")
    return lines + [""]


def _summary_md(s: dict) -> str:
    def f(v, fmt="{:.2f}"):
        return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)

    lines = ["# Gait co-simulation summary", ""]
    if not s.get("completed", True):
        lines += ["**Run failed: no results.**", "", f"Reason: {s.get('message', '')}", "",
                  f"Communication steps completed: {s.get('steps', 0)}; simulated {f(s.get('simulated_s'), '{:.4f}')} s "
                  "(partial columns in results.csv / results.sto, for diagnosis only).", ""]
        return "\n".join(lines) + "\n"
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
              "", "Numbers are reported side by side, not tuned to the literature. Cadaver figures: "
              f"{lit.CADAVER_CONTACT['source']}; whole-knee area halved per compartment (an equal split). The model has no "
              "menisci: its cartilage-to-cartilage contact compares with the menisci-removed figures. Targets: issue 9.", "",
              *_trial_md(s.get("kinematics_vs_trial"), f),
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
    trial = [k for k in s if k.startswith("trial_")]
    if trial:
        lines += ["", "| user trial | value |", "|---|---|"]
        lines += [f"| {k[6:]} | {f(s[k], '{:.4f}') if isinstance(s[k], float) else s[k]} |" for k in trial]
    return "\n".join(lines) + "\n"
