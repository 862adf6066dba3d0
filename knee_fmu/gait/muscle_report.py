"""Muscle forces over the gait cycle, and the co-simulation's contact forces against an instrumented knee's.

    python -m knee_fmu.gait.muscle_report compare --results DIR [DIR ...] --kcf FILE [FILE ...]
                                          --heel-strike S [S ...] --body-mass KG [--out FILE.md] [--figure FIG.png]
    python -m knee_fmu.gait.muscle_report muscles --out FIG.png [--kinematics IK.mot ... --grf GRF.mot ...
                                          --heel-strike S ... --cycle-end S ... --body-mass KG --height M]

``compare``: each run directory's ``results.csv`` (time 0 = right heel strike, as gait_cycle.py writes it) against a
measured tibiofemoral force file with columns ``time``, ``medial_N``, ``lateral_N`` (N, in the trial's time): the
model is interpolated onto the measured samples of the cycle [heel strike, heel strike + cycle duration].  Metrics:
RMS error (N), R² as the squared Pearson correlation (the Grand Challenge's; Kinney et al. 2013, J Biomech Eng
135:021012), the medial share of the summed total over stance (model / measured), the two stance peaks of the total
(first and second half of stance, BW) and the largest total in terminal swing (the last 10 % of the cycle, BW).

``muscles``: the static optimization's muscle forces against % gait cycle on the nominal limb, with EMG on/off bands
(:data:`EMG_BANDS`).  Figures need matplotlib.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from ..core.constants import GRAVITY

#: EMG on-periods (% gait cycle, 0 = heel strike) of normal walking, for plotting beside the model (not a target it is
#: fitted to). Rounded to whole per cent. Where a statistical gait analysis (hundreds of strides per subject, onset and
#: offset per stride) reports the muscle's main activation, the band follows it:
#:   - vastii and hamstrings: vastus lateralis and medial hamstrings active together from terminal swing, 80-100 %, to
#:     the next loading response, about 0-15 %, in about 90 % of 16315 strides of 30 young adults (Strazza et al. 2017,
#:     Gait Posture 51:228, "Surface-EMG analysis for the quantification of thigh muscle dynamic co-contractions
#:     during normal gait"); the vastii's terminal-swing-to-loading-response burst in every stride of 30 young women (a
#:     statistical gait analysis of vastus medialis and lateralis, 2015, PubMed 26198265);
#:   - gastrocnemius: lateral head from flat-foot contact to push-off in every stride (a second, final-swing burst in
#:     about two strides of three, not shown), tibialis anterior ("dorsiflexors") from pre-swing to the next loading
#:     response (Di Nardo, Ghetti & Fioretti 2013, J Electromyogr Kinesiol 23:1428), taken with the phase boundaries of Perry &
#:     Burnfield 2010 (loading response 0-12 %, pre-swing 50-62 %) as 10-50 % and as 0-12 % plus 56-100 % (an onset
#:     inside pre-swing);
#:   - rectus femoris: around the stance-to-swing transition, pre-swing to initial swing (Di Nardo & Fioretti 2013,
#:     J Electromyogr Kinesiol 23:56; its low-level terminal-swing-to-mid-stance activity, likely partly cross-talk, is
#:     not shown).
#: The rest (soleus and the other plantarflexors, pes anserinus, tensor fasciae latae, hip extensors and flexors) are
#: the main bursts of the muscle timing charts of Perry & Burnfield 2010, Gait Analysis: Normal and Pathological
#: Function (2nd ed.), ch. 4-5, as recalled: approximate, not checked against a statistical gait analysis.
EMG_BANDS = {
    "vastii": ((0, 15), (80, 100)),
    "rectus_femoris": ((57, 66),),
    "hamstrings": ((0, 15), (80, 100)),
    "gastrocnemius": ((10, 50),),
    "plantarflexors": ((7, 53),),
    "dorsiflexors": ((0, 12), (56, 100)),
    "pes_anserinus": ((0, 10), (60, 100)),
    "tensor_fasciae_latae": ((0, 10), (40, 60)),
    "hip_extensors": ((0, 20), (90, 100)),
    "hip_flexors": ((50, 75),),
}


def _read_results(path: Path) -> dict:
    with path.open() as f:
        rows = list(csv.reader(f))
    head = rows[0]
    data = np.array([[float(x) if x != "" else np.nan for x in r] for r in rows[1:]])
    return {h: data[:, i] for i, h in enumerate(head)}


def _read_kcf(path: Path) -> dict:
    with Path(path).open() as f:
        rows = list(csv.reader(f))
    head = rows[0]
    data = np.array([[float(x) for x in r] for r in rows[1:]])
    return {h: data[:, i] for i, h in enumerate(head)}


def compare_contact(results_dir, kcf_file, heel_strike: float, body_mass: float) -> dict:
    """Model against measured medial / lateral contact over the run's cycle (see the module docstring).

    results_dir: gait_cycle.py output (results.csv; summary.json for the cycle and stance durations);
    kcf_file: measured force CSV (time s, medial_N, lateral_N); heel_strike: s in the measured file's time;
    body_mass: kg.  Returns the metrics (N, 1, BW)."""
    import json

    res = _read_results(Path(results_dir) / "results.csv")
    summary = json.loads((Path(results_dir) / "summary.json").read_text())
    if not summary.get("completed", False):
        return {"failed": str(summary.get("message", "run failed"))}
    extra = summary.get("extra", summary)
    duration = float(extra.get("cycle_s") or extra.get("trial_duration"))
    stance_s = float(extra.get("trial_stance_s", 0.0)) or None
    kcf = _read_kcf(kcf_file)
    t = kcf["time"] - heel_strike
    keep = (t >= 0.0) & (t <= min(duration, res["time"][-1]))
    t = t[keep]
    meas = {"medial": kcf["medial_N"][keep], "lateral": kcf["lateral_N"][keep]}
    model = {k: np.interp(t, res["time"], res[f"Knee.contact.{k}.force"]) for k in meas}
    bw = body_mass * GRAVITY
    if stance_s is None:
        stance = np.interp(t, res["time"], res["Gait.gait.in_stance"]) > 0.5
    else:
        stance = t < stance_s
    out = {"samples": int(t.size)}
    for k in meas:
        e = model[k] - meas[k]
        out[f"{k}_rms_N"] = float(np.sqrt(np.mean(e * e)))
        out[f"{k}_r2"] = float(np.corrcoef(model[k], meas[k])[0, 1] ** 2)
    tot_m, tot_x = model["medial"] + model["lateral"], meas["medial"] + meas["lateral"]
    out["medial_share_model"] = float(model["medial"][stance].sum() / tot_m[stance].sum())
    out["medial_share_measured"] = float(meas["medial"][stance].sum() / tot_x[stance].sum())
    ts = t[stance]
    half = ts < 0.5 * ts.max()
    for i, sel in enumerate((half, ~half), 1):
        out[f"peak{i}_model_bw"] = float(tot_m[stance][sel].max() / bw)
        out[f"peak{i}_measured_bw"] = float(tot_x[stance][sel].max() / bw)
    swing = t >= 0.9 * duration
    out["terminal_swing_model_bw"] = float(tot_m[swing].max() / bw)
    out["terminal_swing_measured_bw"] = float(tot_x[swing].max() / bw)
    out["least_compartment_model_bw"] = float(min(model["medial"].min(), model["lateral"].min()) / bw)
    out.update(reserve_summary(res))
    return out


#: results.csv columns of the static optimization's reserve moments (N.m), by joint
RESERVE_COLUMNS = {j: f"Gait.gait.reserve_moment.{j}" for j in ("hip", "knee", "ankle")}


def reserve_summary(results: dict) -> dict:
    """The reserve actuators of a run (results.csv columns, :data:`RESERVE_COLUMNS`): the largest |moment| per joint
    (N.m) and the samples in which any exceeds muscles.RESERVE_REPORT (frames the muscles could not solve
    alone); {} for a run without them (the rule-based allocation records zeros: reported as such)."""
    from .muscles import RESERVE_REPORT

    if not all(c in results for c in RESERVE_COLUMNS.values()):
        return {}
    r = np.column_stack([np.abs(np.nan_to_num(results[c])) for c in RESERVE_COLUMNS.values()])
    out = {f"reserve_{j}_max_Nm": float(r[:, k].max()) for k, j in enumerate(RESERVE_COLUMNS)}
    out["reserve_samples_over_limit"] = int(np.count_nonzero(r.max(axis=1) > RESERVE_REPORT))
    out["reserve_limit_Nm"] = RESERVE_REPORT
    out["samples_total"] = int(r.shape[0])
    return out


def comparison_table(rows: dict) -> str:
    """Markdown table of :func:`compare_contact` results per trial name."""
    lines = ["| trial | medial RMS | lateral RMS | medial R² | lateral R² | medial share in stance, model / measured "
             "| total peaks, model / measured (BW) | terminal swing total, model / measured (BW) | least compartment (BW) "
             "| reserves: largest hip / knee / ankle (N.m); samples over the limit |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, m in rows.items():
        if "failed" in m:
            lines.append(f"| {name} | run failed: {m['failed'][:160]} |" + " |" * 8)
            continue
        if "reserve_hip_max_Nm" in m:
            reserves = (f"{m['reserve_hip_max_Nm']:.2f} / {m['reserve_knee_max_Nm']:.2f} / {m['reserve_ankle_max_Nm']:.2f}; "
                        f"{m['reserve_samples_over_limit']} of {m['samples_total']} over {m['reserve_limit_Nm']:g}")
        else:
            reserves = "not recorded"
        lines.append(f"| {name} | {m['medial_rms_N']:.0f} N | {m['lateral_rms_N']:.0f} N | {m['medial_r2']:.2f} | "
                     f"{m['lateral_r2']:.2f} | {m['medial_share_model']:.2f} / {m['medial_share_measured']:.2f} | "
                     f"{m['peak1_model_bw']:.2f} / {m['peak1_measured_bw']:.2f}, {m['peak2_model_bw']:.2f} / "
                     f"{m['peak2_measured_bw']:.2f} | {m['terminal_swing_model_bw']:.2f} / {m['terminal_swing_measured_bw']:.2f} "
                     f"| {m['least_compartment_model_bw']:.3f} | {reserves} |")
    return "\n".join(lines)


#: muscle groups the figure shows (rows), in the muscle file's group names
FIGURE_GROUPS = ("vastii", "rectus_femoris", "hamstrings", "gastrocnemius", "plantarflexors", "dorsiflexors",
                 "pes_anserinus", "tensor_fasciae_latae", "hip_extensors", "hip_flexors")


def muscle_forces_over_cycle(evaluator, samples: int = 200, moment_arm: float = 0.045) -> dict:
    """Group force sums (N) of an optimizing (or given-forces) LimbEvaluator on the nominal limb over one cycle:
    {"phase": (samples,), group: (samples,), "reserve": (samples, 3) N.m}."""
    ms = evaluator.muscle_set
    if ms is None:
        raise ValueError("the evaluator has no muscle set (muscle_allocation rules)")
    phase = np.arange(samples) / samples
    groups = sorted(set(ms.groups))
    out = {"phase": phase, "reserve": np.zeros((samples, 3)), **{g: np.zeros(samples) for g in groups}}
    gidx = {g: [i for i, x in enumerate(ms.groups) if x == g] for g in groups}
    for k, p in enumerate(phase):
        v, _ = evaluator.values(p * evaluator.T, None, moment_arm)
        f = evaluator.forces
        for g in groups:
            out[g][k] = f[gidx[g]].sum()
        out["reserve"][k] = v[24:27]
    return out


def in_band(phase, bands):
    """Boolean mask of the phases (fraction of the cycle, 0-1) inside the on-bands (% gait cycle pairs, EMG_BANDS)."""
    pct = 100.0 * np.asarray(phase, float)
    mask = np.zeros(pct.shape, bool)
    for lo, hi in bands:
        mask |= (pct >= lo) & (pct <= hi)
    return mask


def emg_agreement(result: dict) -> dict:
    """Per group with an EMG band: the share of its force impulse (integral of force over the cycle, uniform phase
    samples) that falls inside its EMG on-bands, and the share of the cycle the bands cover (what a force constant over
    the cycle would score). result: :func:`muscle_forces_over_cycle`'s. A group with no force gets share None."""
    out = {}
    for g, bands in EMG_BANDS.items():
        if g not in result:
            continue
        f = np.asarray(result[g], float)
        mask = in_band(result["phase"], bands)
        total = float(f.sum())
        out[g] = {"inside_share": float(f[mask].sum() / total) if total > 0.0 else None,
                  "band_share": float(mask.mean()), "peak_N": float(f.max())}
    return out


def emg_table(results: dict) -> str:
    """Markdown: per group, each trial's share of force inside its EMG bands (and the bands' share of the cycle)."""
    groups = [g for g in EMG_BANDS if any(g in r for r in results.values())]
    names = list(results)
    agree = {n: emg_agreement(r) for n, r in results.items()}
    lines = ["| group | EMG on (% cycle) | cycle share of the bands | " + " | ".join(f"{n}: force inside the bands" for n in names) + " |",
             "|---|---|---|" + "---|" * len(names)]
    for g in groups:
        bands = ", ".join(f"{lo}-{hi}" for lo, hi in EMG_BANDS[g])
        cells = []
        for n in names:
            a = agree[n].get(g)
            cells.append("-" if a is None or a["inside_share"] is None else f"{a['inside_share']:.2f}")
        share = next(a[g]["band_share"] for a in agree.values() if g in a)
        lines.append(f"| {g.replace('_', ' ')} | {bands} | {share:.2f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_muscle_forces(trials: dict, path, body_weights: dict | None = None):
    """Figure: one column per trial (name -> :func:`muscle_forces_over_cycle` result), one row per FIGURE_GROUPS
    entry, force in body weights (body_weights: name -> N, else N) against % gait cycle, EMG on-bands shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(trials)
    fig, axes = plt.subplots(len(FIGURE_GROUPS), len(names), figsize=(3.6 * len(names), 1.35 * len(FIGURE_GROUPS)),
                             sharex=True, squeeze=False)
    for c, name in enumerate(names):
        res = trials[name]
        bw = (body_weights or {}).get(name)
        for r, g in enumerate(FIGURE_GROUPS):
            ax = axes[r, c]
            for lo, hi in EMG_BANDS.get(g, ()):
                ax.axvspan(lo, hi, color="0.85", lw=0)
            y = res.get(g, np.zeros_like(res["phase"]))
            ax.plot(100.0 * res["phase"], y / bw if bw else y, color="C0", lw=1.2)
            if c == 0:
                ax.set_ylabel(g.replace("_", " ") + ("\n(BW)" if bw else "\n(N)"), fontsize=7)
            if r == 0:
                ax.set_title(name, fontsize=9)
            ax.tick_params(labelsize=7)
        axes[-1, c].set_xlabel("% gait cycle", fontsize=8)
    fig.suptitle("Static optimization, gait2392 muscle set\ngrey: EMG on-periods of normal walking (muscle_report.EMG_BANDS)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_contact(runs: dict, kcf: dict, heel_strike: dict, path, body_mass: float):
    """Figure: one column per trial, medial and lateral rows: measured (black) and each run variant's contact force
    (BW) against % gait cycle. runs: trial -> {variant label: results directory}."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bw = body_mass * GRAVITY
    names = list(runs)
    fig, axes = plt.subplots(2, len(names), figsize=(4.0 * len(names), 5.0), sharex=True, squeeze=False)
    for c, name in enumerate(names):
        meas = _read_kcf(kcf[name])
        first = next(iter(runs[name].values()))
        duration = float(json.loads((Path(first) / "summary.json").read_text())["cycle_s"])
        t = meas["time"] - heel_strike[name]
        keep = (t >= 0) & (t <= duration)
        for r, side in enumerate(("medial", "lateral")):
            ax = axes[r, c]
            ax.plot(100 * t[keep] / duration, meas[f"{side}_N"][keep] / bw, color="k", lw=1.6, label="measured")
            for k, (label, d) in enumerate(runs[name].items()):
                res = _read_results(Path(d) / "results.csv")
                ax.plot(100 * res["time"] / duration, res[f"Knee.contact.{side}.force"] / bw, color=f"C{k}", lw=1.0, label=label)
            ax.set_ylabel(f"{side} (BW)", fontsize=8)
            if r == 0:
                ax.set_title(name, fontsize=9)
            ax.tick_params(labelsize=7)
        axes[-1, c].set_xlabel("% gait cycle", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    c = sub.add_parser("compare", help="co-simulation contact forces against measured ones")
    c.add_argument("--results", nargs="+", required=True, help="gait_cycle.py output directories")
    c.add_argument("--kcf", nargs="+", required=True, help="measured force CSV per run (time, medial_N, lateral_N)")
    c.add_argument("--heel-strike", nargs="+", type=float, required=True, help="right heel strike per run, s (file time)")
    c.add_argument("--body-mass", type=float, required=True, help="kg")
    c.add_argument("--names", nargs="*", default=None, help="trial names (default: the directories' names)")
    c.add_argument("--out", default=None, help="write the table (markdown) and metrics (.json beside it) here")
    c.add_argument("--figure", default=None, help="PNG: each run's medial and lateral contact against the measured")
    m = sub.add_parser("muscles", help="figure of the static optimization's muscle forces over the cycle")
    m.add_argument("--out", required=True, help="PNG path")
    m.add_argument("--kinematics", nargs="*", default=[], help="IK .mot per trial (none: the bundled normative cycle)")
    m.add_argument("--grf", nargs="*", default=[], help="GRF .mot per trial")
    m.add_argument("--heel-strike", nargs="*", type=float, default=[], help="s per trial")
    m.add_argument("--cycle-end", nargs="*", type=float, default=[], help="s per trial")
    m.add_argument("--names", nargs="*", default=None)
    m.add_argument("--body-mass", type=float, default=77.5, help="kg")
    m.add_argument("--height", type=float, default=1.76, help="m")
    m.add_argument("--activation-exponent", type=float, default=2.0)
    m.add_argument("--source-model", default=None,
                   help="the IK files' OpenSim model (gait2392, gait2354, rajagopal, jam): which column is knee flexion, and its sign")
    m.add_argument("--knee-flexion-sign", type=float, choices=(-1.0, 1.0), default=None,
                   help="sign of the IK files' knee column in flexion (instead of --source-model)")
    args = ap.parse_args(argv)
    if args.command == "muscles":
        from . import anthropometry, cycle_toml, fitting, limb, opensim

        base = cycle_toml.load_cycle()
        cycles = {}
        if not args.kinematics:
            cycles["normative"] = base
        if not len(args.kinematics) == len(args.grf) == len(args.heel_strike) == len(args.cycle_end):
            ap.error("--kinematics, --grf, --heel-strike and --cycle-end need one entry per trial")
        names = args.names or [Path(k).stem.replace("_ik", "") for k in args.kinematics]
        for n, k, g, h0, h1 in zip(names, args.kinematics, args.grf, args.heel_strike, args.cycle_end):
            ik = opensim.read_mot(k)      # read once: for the flexion column's sign and for the fit
            flexion = opensim.knee_flexion_source(ik, args.source_model, args.knee_flexion_sign)
            cycles[n], _ = fitting.fit_cycle(ik, opensim.read_mot(g), base.geometry.scaled(args.height / base.reference_height),
                                             args.height, body_weight=args.body_mass * GRAVITY, heel_strike=h0,
                                             duration=h1 - h0, source=f"{k} + {g}", flexion=flexion)
        res = {}
        for n, cyc in cycles.items():
            seg = anthropometry.leg_segments(args.body_mass, args.height, cyc.geometry, cyc.reference_height)
            ev = limb.LimbEvaluator(cyc, seg, muscles=limb.Muscles(allocation="optimization",
                                                                   activation_exponent=args.activation_exponent))
            res[n] = muscle_forces_over_cycle(ev)
            worst = np.abs(res[n]["reserve"]).max(axis=0)
            print(f"{n}: peak group forces (N): " + ", ".join(f"{g} {res[n][g].max():.0f}" for g in FIGURE_GROUPS if g in res[n])
                  + f"; largest reserve moments hip/knee/ankle {worst[0]:.2f} / {worst[1]:.2f} / {worst[2]:.2f} N.m")
        print(emg_table(res))
        plot_muscle_forces(res, args.out, {n: args.body_mass * GRAVITY for n in res})
        return 0
    if args.command == "compare":
        if not len(args.results) == len(args.kcf) == len(args.heel_strike):
            ap.error("--results, --kcf and --heel-strike need one entry per run")
        names = args.names or [Path(r).name for r in args.results]
        rows = {n: compare_contact(r, k, h, args.body_mass)
                for n, r, k, h in zip(names, args.results, args.kcf, args.heel_strike)}
        table = comparison_table(rows)
        print(table)
        if args.out:
            import json
            Path(args.out).write_text(table + "\n")
            Path(args.out).with_suffix(".json").write_text(json.dumps(rows, indent=1))
        if args.figure:
            done = [i for i, n in enumerate(names) if "failed" not in rows[n]]
            plot_contact({names[i]: {"model": args.results[i]} for i in done}, {names[i]: args.kcf[i] for i in done},
                         {names[i]: args.heel_strike[i] for i in done}, args.figure, args.body_mass)
    return 0


if __name__ == "__main__":
    sys.exit(main())
