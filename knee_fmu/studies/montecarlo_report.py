"""Report of the Monte Carlo study: ``mc_report.md`` and the figures (seed supplement Figs. S1-S3, r heat map,
laxity and passive-flexion bands over the samples)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..core import literature as lit
from ..report.validation import model_line
from .outcomes import CURVE_STEP_DEG
from .parameters import short_name
from .statistics import SIGNIFICANCE_P, SIGNIFICANCE_R, significance_markdown


def _f(v):
    return np.nan if v is None else float(v)


def write_mc_report(doc, out, files=()):
    clip = doc["clipping"]
    lines = [
        "# Monte Carlo sensitivity study (seed supplement, Figs. S1-S3)\n",
        model_line(doc["model"], doc.get("model_contact"), doc.get("model_meniscus")) + "\n",
        f"Model `{Path(doc['model']).name}`; {doc['samples_requested']} samples, seed {doc['seed']}; every parameter at once: "
        f"stiffness ~ Normal(nominal, {doc['sd_stiffness']:g} N/strain), slack length ~ Normal(nominal, {1e3 * doc['sd_slack_length']:g} mm), "
        f"{len(doc['parameters'])} parameters.\n",
        f"Clipping ({clip['rule']}): {clip['values_clipped']} of {clip['values_total']} sampled values clipped"
        + (f" ({', '.join(f'{k}: {v}' for k, v in clip['per_parameter'].items())})" if clip["per_parameter"] else "") + ".\n",
        f"Samples done {doc['samples_done']} (of which {doc['samples_partial']} with some laxity rows not converged), "
        f"failed {doc['samples_failed']}, missing {doc['samples_missing']}. Wall time {doc['wall_s']:.1f} s "
        f"({doc['execution']}; {doc['samples_computed_this_run']} computed in this run). "
        f"Nominal model: {doc['nominal_rows_inside']} of {doc['rows_total']} battery rows inside the literature ranges.\n",
    ]
    if doc["failed"]:
        lines.append("Failed samples: " + "; ".join(f"{i}: {e}" for i, e in doc["failed"].items()) + "\n")
    lines += ["## Significant correlations\n", significance_markdown(
        {o: [(h["parameter"], h["r"], h["p"]) for h in hits] for o, hits in doc["significant"].items()}), "\n",
        "## Spread of the outcomes over the samples\n",
        "| outcome | unit | nominal | min | p5 | median | p95 | max | literature | inside |", "|---|---|---|---|---|---|---|---|---|---|"]
    for o, s in doc["outcome_summary"].items():
        if "min" not in s:
            lines.append(f"| {o} | {s['unit']} | n/a | | | | | | {s['lit_min']:g} to {s['lit_max']:g} | |")
            continue
        nom = "n/a" if s["nominal"] is None else f"{s['nominal']:.2f}"
        lines.append(f"| {o} | {s['unit']} | {nom} | {s['min']:.2f} | {s['p5']:.2f} | {s['median']:.2f} | {s['p95']:.2f} | "
                     f"{s['max']:.2f} | {s['lit_min']:g} to {s['lit_max']:g} | {100 * s['fraction_inside']:.0f}% |")
    lines.append("")
    lines += [f"![{Path(f).stem}]({Path(f).name})" for f in files]
    (Path(out) / "mc_report.md").write_text("\n".join(lines) + "\n")


FIGURES = (("mc_fig_s1_anterior_posterior.png", ("anterior_100N", "posterior_100N"), "anterior-posterior translation"),
           ("mc_fig_s2_axial_rotation.png", ("internal_5Nm", "external_5Nm"), "axial rotation"),
           ("mc_fig_s3_ab_adduction.png", ("adduction_10Nm", "abduction_10Nm"), "ab-adduction rotation"))


def write_mc_plots(doc, rows, nominal_battery, model, out, bar_angle_deg=0):
    """Write :func:`mc_figures` as PNG into ``out`` and close them; returns the paths."""
    from ..report.plotting import save

    return [save(f, Path(out) / name) for name, f in mc_figures(doc, rows, nominal_battery, model, bar_angle_deg).items()]


def mc_figures(doc, rows, nominal_battery, model, bar_angle_deg=0) -> dict:
    """Figures of the Monte Carlo study, file name -> matplotlib Figure (caller saves and closes).

    Figs. S1-S3 (Pearson r per parameter at one angle), the r heat map, and the laxity and
    passive-flexion bands over the samples (passive bands over the whole converged range, as the
    nominal line and the literature values).
    """
    from matplotlib.patches import Patch

    from ..report.plotting import LEGEND_FONTSIZE, pyplot

    plt = pyplot()
    params, outs = doc["parameters"], doc["outcomes"]
    r = np.array(doc["pearson_r"], float)
    p = np.array(doc["p_value"], float)
    labels = [short_name(x) for x in params]
    figs = {}
    # Figs. S1-S3: bars of r per parameter, significant (p < 0.05) in red, at one angle
    for fname, pair, title in FIGURES:
        keys = [f"{case}@{bar_angle_deg:g}" for case in pair]
        if not all(k in outs for k in keys):
            continue
        fig, axes = plt.subplots(2, 1, figsize=(13, 7), sharex=True)
        for ax, key in zip(axes, keys):
            j = outs.index(key)
            colors = ["tab:red" if (np.isfinite(p[j, k]) and p[j, k] < SIGNIFICANCE_P) else "tab:gray" for k in range(len(params))]
            ax.bar(np.arange(len(params)), np.nan_to_num(r[j]), color=colors)
            for k in range(len(params)):
                if np.isfinite(r[j, k]) and p[j, k] < SIGNIFICANCE_P and abs(r[j, k]) > SIGNIFICANCE_R:
                    ax.text(k, r[j, k] + 0.04 * np.sign(r[j, k]), "*", ha="center", va="center", fontsize=12)
            for y in (-SIGNIFICANCE_R, SIGNIFICANCE_R):
                ax.axhline(y, color="k", ls=":", lw=0.7)
            ax.axhline(0, color="k", lw=0.6)
            ax.set(ylim=(-1.05, 1.05), ylabel="Pearson r (-)", title=f"{key.replace('@', ' at ')} deg flexion")
            handles = [Patch(color="tab:red", label=f"p < {SIGNIFICANCE_P:g}"), Patch(color="tab:gray", label=f"p >= {SIGNIFICANCE_P:g}"),
                       plt.Line2D([], [], color="k", ls=":", lw=0.7,
                                  label=f"|r| = {SIGNIFICANCE_R:g}; * = p < {SIGNIFICANCE_P:g} and |r| > {SIGNIFICANCE_R:g}")]
            ax.legend(handles=handles, fontsize=LEGEND_FONTSIZE, loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False)
        axes[-1].set_xticks(np.arange(len(params)), labels, rotation=90, fontsize=7)
        axes[-1].set_xlabel("ligament parameter (sl = slack length, k = stiffness)")
        fig.suptitle(f"Sensitivity of {title} to ligament properties, {doc['samples_done']} samples")
        figs[fname] = fig
    # every outcome x parameter
    fig, ax = plt.subplots(figsize=(max(8, 0.28 * len(params) + 4), max(6, 0.2 * len(outs) + 2)))
    im = ax.imshow(np.nan_to_num(r), cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
    sig = np.isfinite(r) & (np.nan_to_num(p, nan=1.0) < SIGNIFICANCE_P) & (np.abs(np.nan_to_num(r)) > SIGNIFICANCE_R)
    yy, xx = np.nonzero(sig)
    ax.plot(xx, yy, "k.", ms=3)
    ax.set_xticks(np.arange(len(params)), labels, rotation=90, fontsize=6)
    ax.set_yticks(np.arange(len(outs)), outs, fontsize=6)
    ax.set(xlabel="ligament parameter (sl = slack length, k = stiffness)", ylabel="outcome (case @ flexion deg)")
    fig.colorbar(im, ax=ax, label="Pearson r (-); dot: p < 0.05 and |r| > 0.5")
    ax.set_title("Pearson r, outcome x parameter")
    figs["mc_r_heatmap.png"] = fig
    usable = [row for _, row in sorted(rows.items()) if row["status"] != "failed"]
    figs["mc_laxity_bands.png"] = _laxity_bands(plt, usable, nominal_battery)
    figs["mc_passive_bands.png"] = _passive_bands(plt, usable, nominal_battery, model)
    return figs


def _band(ax, x, V, color, label):
    """min-max and 25-75% bands and the median of V (samples x len(x)), NaN-aware."""
    V = np.asarray(V, float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lo, hi = np.nanmin(V, 0), np.nanmax(V, 0)
        q25, q50, q75 = np.nanpercentile(V, [25, 50, 75], axis=0)
    ax.fill_between(x, lo, hi, color=color, alpha=0.15, lw=0, label=f"{label}: samples min-max")
    ax.fill_between(x, q25, q75, color=color, alpha=0.35, lw=0, label=f"{label}: samples 25-75%")
    ax.plot(x, q50, color=color, lw=1.2, ls="--", label=f"{label}: samples median")


def _legend_below(ax, ncol=2, dy=-0.14):
    from ..report.plotting import LEGEND_FONTSIZE

    ax.legend(fontsize=LEGEND_FONTSIZE, ncol=ncol, loc="upper center", bbox_to_anchor=(0.5, dy), frameon=False)


LAXITY_YLABEL = {"mm": "tibial translation (mm)", "deg": "rotation (deg)"}


def _laxity_bands(plt, usable, nominal_battery):
    ang = np.array(lit.LAXITY_ANGLES_DEG, float)
    fig, axes = plt.subplots(2, 3, figsize=(15, 9.5))
    for col, (_, pair, title) in enumerate(FIGURES):
        for rowi, case in enumerate(pair):
            ax = axes[rowi, col]
            unit, specific, env = lit.LAXITY_TARGETS[case]
            lo = [specific.get(int(a), env)[0] for a in ang]
            hi = [specific.get(int(a), env)[1] for a in ang]
            ax.fill_between(ang, lo, hi, color="gold", alpha=0.3, step="mid", label="literature range")
            V = [[_f(row["outcomes"].get(f"{case}@{a:g}")) for a in ang] for row in usable]
            if V:
                _band(ax, ang, V, "tab:blue", "laxity")
            nom = [x.value for x in nominal_battery.laxity if x.case == case]
            ax.plot([x.angle_deg for x in nominal_battery.laxity if x.case == case], nom, "ko-", ms=3, lw=1, label="nominal model")
            ax.set(title=f"{case} ({title})", ylabel=LAXITY_YLABEL[unit], xlabel="flexion (deg)")
    for ax in axes[1]:
        _legend_below(ax)
    fig.suptitle(f"Laxity over {len(usable)} Monte Carlo samples against the literature ranges")
    return fig


PASSIVE_LABELS = {"adduction_deg": "adduction", "internal_rotation_deg": "internal rotation", "acl_anterior_mm": "anterior (AP)",
                  "acl_superior_mm": "superior (SI)", "acl_lateral_mm": "lateral (ML)", "contact_medial_bw": "medial",
                  "contact_lateral_bw": "lateral"}


def _passive_bands(plt, usable, nominal_battery, model):
    s = nominal_battery.passive.series(model)
    # the bands span what converged: the nominal line's range and every sample's curve (literature is at the end)
    top = max([float(s["flexion_deg"][-1])] + [max((row.get("curves") or {}).get("flexion_deg") or [0.0]) for row in usable])
    grid = np.arange(0.0, top + 1e-9, CURVE_STEP_DEG)

    def on_grid(row, key):
        c = row.get("curves") or {}
        fl = np.asarray(c.get("flexion_deg", []), float)
        v = np.asarray(c.get(key, []), float)
        out_v = np.full(grid.size, np.nan)
        for k, a in enumerate(grid):
            hit = np.nonzero(np.isclose(fl, a))[0]
            if hit.size:
                out_v[k] = v[hit[0]]
        return out_v

    panels = ((("adduction_deg", "passive_adduction"), ("internal_rotation_deg", "passive_internal_rotation")),
              (("acl_anterior_mm", "passive_acl_anterior"), ("acl_superior_mm", "passive_acl_superior"),
               ("acl_lateral_mm", "passive_acl_lateral")),
              (("contact_medial_bw", None), ("contact_lateral_bw", None)))
    titles = ("secondary rotations", "ACL tibial attachment (femur frame)", "compartment contact force")
    ylabels = ("rotation, change from full extension (deg)", "displacement from full extension (mm)", "compartment contact force (BW)")
    colors = ("tab:blue", "tab:orange", "tab:green")
    fig, axes = plt.subplots(1, 3, figsize=(16, 8.5))
    for ax, panel, title, ylabel in zip(axes, panels, titles, ylabels):
        for (key, target), color in zip(panel, colors):
            lab = PASSIVE_LABELS[key]
            V = [on_grid(row, key) for row in usable]
            if key in ("adduction_deg", "internal_rotation_deg"):   # reported relative to full extension
                V = [v - v[0] for v in V]
            if V:
                _band(ax, grid, V, color, lab)
            base = s[key] - (s[key][0] if key in ("adduction_deg", "internal_rotation_deg") else 0.0)
            ax.plot(s["flexion_deg"], base, color=color, lw=0.9, label=f"{lab}: nominal model")
            if target is not None:
                unit, seed, dev = lit.PASSIVE_END_TARGETS[target]
                ax.errorbar([s["flexion_deg"][-1]], [seed], yerr=[dev], fmt="s", color=color, mfc="white", mew=1.5, capsize=4,
                            label=f"{lab}: reference (seed +/- max. deviation)")
        if title.startswith("compartment"):
            for k, (angle, sides) in enumerate(lit.CONTACT_TARGETS.items()):
                v = sides["medial"][0]
                ax.fill_between([angle - 2, angle + 2], v - lit.CONTACT_TOLERANCE, v + lit.CONTACT_TOLERANCE, color="gold", alpha=0.5,
                                label=f"implant swing data +/- {lit.CONTACT_TOLERANCE:g} BW" if k == 0 else None)
        ax.set(xlabel="flexion (deg)", ylabel=ylabel, title=title)
        _legend_below(ax, ncol=1, dy=-0.1)
    fig.suptitle(f"Passive flexion over {len(usable)} Monte Carlo samples (bands), nominal model (line), literature (markers, gold)")
    return fig
