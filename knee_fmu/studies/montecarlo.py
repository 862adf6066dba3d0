"""The seed's Monte Carlo sensitivity study (supplement, Figs. S1-S3), repeatable and resumable.

Every sample perturbs all selected ligament parameters at once: stiffness ~ Normal(nominal,
1000 N/strain), slack length ~ Normal(nominal, 3 mm) (the seed's supplement), clipped to physical
values (stiffness >= 100 N/strain; slack length within 50-150% of nominal), and runs the passive
validation battery (``protocols.run_battery``). Outcomes are the battery's rows: laxity per load case
and angle (mm, deg), the passive-flexion end values, compartment contact forces (N/BW) and maximum
strains (%). For every parameter and outcome: Pearson's r and its p-value.

Sample ``i`` of seed ``S`` is drawn from ``numpy.random.default_rng([S, i])``, so a sample does not
depend on N, on the parameter subset or on where it runs: a larger N extends a finished study, and a
stored study resumes without recomputing anything.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from pathlib import Path

import numpy as np

from .. import literature as lit
from .execution import ExecutionPlan, Runner, SampleStore, StudyError, plan_execution

SD_STIFFNESS = 1000.0          # N/strain, seed supplement
SD_SLACK_LENGTH = 0.003        # m, seed supplement
STIFFNESS_MIN = 100.0          # N/strain: a bundle keeps a positive, small stiffness
SLACK_FRACTION = (0.5, 1.5)    # slack length within 50-150% of nominal (and the loader's 1 mm-0.5 m)
KINDS = ("slack_length", "stiffness")
SIGNIFICANCE_P = 0.05
SIGNIFICANCE_R = 0.5
CURVE_STEP_DEG = 5.0           # passive-flexion curves kept per sample for the band plots


# ---------------------------------------------------------------------------
# parameters

def all_parameter_names(model) -> list:
    """``<bundle>.slack_length`` for every bundle, then ``<bundle>.stiffness`` (36 for the default model)."""
    return [f"{n}.{kind}" for kind in KINDS for n in model.ligament_names]


def split_name(name):
    bundle, _, kind = name.rpartition(".")
    return bundle, kind


def check_parameters(model, names):
    """Validate a parameter subset; None = all. Raises StudyError listing the valid names."""
    valid = all_parameter_names(model)
    if names is None:
        return valid
    names = list(dict.fromkeys(names))
    bad = [n for n in names if n not in valid]
    if bad:
        raise StudyError(f"unknown parameter(s) {bad}; valid names are <bundle>.slack_length or <bundle>.stiffness "
                         f"with bundle in {list(model.ligament_names)}")
    if not names:
        raise StudyError("the parameter list is empty")
    return names


def nominal_values(model, names) -> np.ndarray:
    """Nominal values (SI: m, N/strain) of named parameters."""
    out = []
    for name in names:
        bundle, kind = split_name(name)
        i = model.ligament_index(bundle)
        out.append(model.ligament_slack_length[i] if kind == "slack_length" else model.ligament_stiffness[i])
    return np.array(out, float)


def standard_deviations(names, sd_stiffness=SD_STIFFNESS, sd_slack=SD_SLACK_LENGTH) -> np.ndarray:
    return np.array([sd_slack if split_name(n)[1] == "slack_length" else sd_stiffness for n in names])


def physical_bounds(model, names):
    """(lower, upper) of the clipping applied to sampled values (SI units)."""
    nominal = nominal_values(model, names)
    lo, hi = [], []
    for name, v in zip(names, nominal):
        if split_name(name)[1] == "stiffness":
            lo.append(STIFFNESS_MIN)
            hi.append(1e6)
        else:
            lo.append(max(1e-3, SLACK_FRACTION[0] * v))
            hi.append(min(0.5, SLACK_FRACTION[1] * v))
    return np.array(lo), np.array(hi)


def clip_physical(model, names, X):
    """Clip samples (n, p) to physical values; returns (clipped, boolean mask of clipped entries)."""
    lo, hi = physical_bounds(model, names)
    X = np.asarray(X, float)
    clipped = np.clip(X, lo, hi)
    return clipped, clipped != X


def draw_samples(model, n, seed, names=None, sd_stiffness=SD_STIFFNESS, sd_slack=SD_SLACK_LENGTH):
    """The study's samples: (X (n, p) clipped, clip mask (n, p), parameter names).

    Each sample draws one standard normal per parameter of the full 36-parameter set (so a
    subset sees the same draws), from ``default_rng([seed, i])``.
    """
    full = all_parameter_names(model)
    names = check_parameters(model, names)
    idx = [full.index(n) for n in names]
    mean = nominal_values(model, full)
    sd = standard_deviations(full, sd_stiffness, sd_slack)
    Z = np.array([np.random.default_rng([int(seed), i]).standard_normal(len(full)) for i in range(int(n))]).reshape(int(n), len(full))
    X, mask = clip_physical(model, names, (mean + sd * Z)[:, idx])
    return X, mask, names


def apply_parameters(model, names, x):
    """The model with named parameters replaced (validated by ``KneeModel.with_overrides``)."""
    stiffness, slack = {}, {}
    for name, v in zip(names, x):
        bundle, kind = split_name(name)
        (slack if kind == "slack_length" else stiffness)[bundle] = float(v)
    return model.with_overrides(stiffness=stiffness or None, slack_length=slack or None)


# ---------------------------------------------------------------------------
# outcomes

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
    from ..protocols import run_battery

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


# ---------------------------------------------------------------------------
# statistics

def pearson_matrix(X, Y):
    """Pearson r and two-sided p (outcome x parameter) over the rows where the outcome is finite.

    X (n, p) parameters, Y (n, m) outcomes with NaN for missing values. Constant or too few (< 3)
    values give NaN. p is the t-test of r with n - 2 degrees of freedom (as ``scipy.stats.pearsonr``).
    """
    from scipy import stats

    X = np.asarray(X, float)
    Y = np.asarray(Y, float)
    m, p = Y.shape[1], X.shape[1]
    r = np.full((m, p), np.nan)
    pv = np.full((m, p), np.nan)
    for j in range(m):
        ok = np.isfinite(Y[:, j])
        n = int(ok.sum())
        if n < 3:
            continue
        y = Y[ok, j] - Y[ok, j].mean()
        x = X[ok] - X[ok].mean(axis=0)
        sy = np.sqrt(y @ y)
        sx = np.sqrt(np.einsum("ij,ij->j", x, x))
        valid = (sx > 0) & (sy > 0)
        if not valid.any():
            continue
        rj = np.clip((x[:, valid].T @ y) / (sx[valid] * sy), -1.0, 1.0)
        with np.errstate(divide="ignore"):
            t = rj * np.sqrt((n - 2) / np.maximum(1.0 - rj * rj, 1e-300))
        r[j, valid] = rj
        pv[j, valid] = 2.0 * stats.t.sf(np.abs(t), n - 2)
    return r, pv


def significance_table(outcomes, parameters, r, p, p_max=SIGNIFICANCE_P, r_min=SIGNIFICANCE_R):
    """Per outcome: the parameters with p < p_max and |r| > r_min, strongest first: [(name, r, p)]."""
    table = {}
    for j, out in enumerate(outcomes):
        hits = [(parameters[k], float(r[j, k]), float(p[j, k])) for k in range(len(parameters))
                if np.isfinite(r[j, k]) and p[j, k] < p_max and abs(r[j, k]) > r_min]
        table[out] = sorted(hits, key=lambda h: -abs(h[1]))
    return table


def significance_markdown(table):
    lines = [f"| outcome | parameters with p < {SIGNIFICANCE_P:g} and abs(r) > {SIGNIFICANCE_R:g} (r) |", "|---|---|"]
    for out, hits in table.items():
        cell = ", ".join(f"{name} ({r:+.2f})" for name, r, _ in hits) or "none"
        lines.append(f"| {out} | {cell} |")
    return "\n".join(lines)


def outcome_summary(Y, info, outcomes, nominal):
    """Spread of every outcome over the samples, and the fraction inside its literature range."""
    out = {}
    for j, name in enumerate(outcomes):
        v = Y[:, j][np.isfinite(Y[:, j])]
        lo, hi = info[name]["lit_min"], info[name]["lit_max"]
        d = {"unit": info[name]["unit"], "lit_min": lo, "lit_max": hi, "nominal": nominal.get(name), "n": int(v.size)}
        if v.size:
            q = np.percentile(v, [0, 5, 25, 50, 75, 95, 100])
            d.update(dict(zip(("min", "p5", "p25", "median", "p75", "p95", "max"), map(float, q))))
            d["fraction_inside"] = float(np.mean((v >= lo) & (v <= hi)))
        out[name] = d
    return out


# ---------------------------------------------------------------------------
# the study

def run_monte_carlo(model=None, n=36, seed=1, out="mc_out", plan: ExecutionPlan | None = None, parameters=None,
                    outcomes=None, sd_stiffness=SD_STIFFNESS, sd_slack=SD_SLACK_LENGTH, progress=True, plots=True,
                    runner: Runner | None = None):
    """Run (or resume) the Monte Carlo study and write ``OUT/mc.json``, its report and plots.

    Args:
        model: KneeModel (default: ``load_model()``, i.e. whatever models/default_knee.toml says now).
        n: samples (>= 2; the seed used 36). seed: integer seed.
        out: output folder; the sample store is ``OUT/mc_samples.jsonl``.
        plan: execution plan (default: ``plan_execution()``: process pool, or $KNEE_FMU_SCHEDULER).
        parameters, outcomes: subsets by name (default all).
    Returns:
        the mc.json document (dict).
    Raises:
        StudyError: bad options (before any sample runs).
    """
    from .. import load_model
    from ..protocols import run_battery

    t0 = time.perf_counter()
    if isinstance(n, bool) or int(n) != n or n < 2:
        raise StudyError(f"--n = {n!r}: the Monte Carlo needs at least 2 samples")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise StudyError(f"--seed = {seed!r}: must be an integer >= 0")
    if not (sd_stiffness >= 0 and sd_slack >= 0):
        raise StudyError("standard deviations must be >= 0")
    n, seed = int(n), int(seed)
    model = load_model() if model is None else model
    parameters = check_parameters(model, parameters)
    plan = plan or plan_execution()
    out = Path(out)

    own_runner = runner is None
    runner = runner or Runner(plan)
    try:
        runner.open()                           # an unreachable scheduler fails here, before any work
        context = {"model": model, "parameters": parameters, "curves": True}
        runner.prepare(context)                 # workers start while the nominal battery runs here
        nominal_battery = run_battery(model)
        info = outcome_info(nominal_battery.rows)
        outcomes = check_outcomes(info, outcomes)
        nominal_out = battery_outcomes(nominal_battery.rows)
        X, clip_mask, _ = draw_samples(model, n, seed, parameters, sd_stiffness, sd_slack)
        header = {"study": "montecarlo", "seed": seed, "sd_stiffness": sd_stiffness, "sd_slack_length": sd_slack,
                  "parameters": parameters, "model_fingerprint": model_fingerprint(model)}
        samples = [(i, X[i].tolist()) for i in range(n)]
        with SampleStore(out / "mc_samples.jsonl", header) as store:
            _check_stored_params(store, samples)
            rows, computed = runner.run(evaluate_battery, context, samples, store, desc=f"Monte Carlo ({plan.describe()})",
                                        progress=progress)
    finally:
        if own_runner:
            runner.close()
    wall = time.perf_counter() - t0
    doc = analyse(model, parameters, outcomes, info, nominal_out, X, clip_mask, rows, n, seed, sd_stiffness, sd_slack)
    doc.update(wall_s=wall, samples_computed_this_run=computed, execution=plan.describe(), workers=plan.workers,
               store=str(out / "mc_samples.jsonl"), model=model.source,
               sample_wall_s_total=float(sum(r.get("wall_s", 0.0) for r in rows.values())),
               nominal_rows_inside=int(sum(r["inside"] for r in nominal_battery.rows)), rows_total=len(nominal_battery.rows))
    out.mkdir(parents=True, exist_ok=True)
    (out / "mc.json").write_text(json.dumps(_nan_to_none(doc), indent=1))
    files = write_mc_plots(doc, rows, nominal_battery, model, out) if plots else []
    write_mc_report(doc, out, files)
    return doc


def model_fingerprint(model) -> str:
    """Hash of the ligament parameters and geometry that a study depends on."""
    import hashlib

    h = hashlib.sha256()
    for arr in (model.ligament_stiffness, model.ligament_slack_length, model.lig_origin, model.lig_insertion,
                model.face_centre, model.plane_offset, model.lig_transition_strain):
        h.update(np.ascontiguousarray(arr, dtype=float).tobytes())
    h.update(repr((model.body_mass, model.cartilage_stiffness, model.quadriceps_tone)).encode())
    return h.hexdigest()[:16]


def _check_stored_params(store, samples):
    for i, p in samples:
        row = store.rows.get(i)
        if row is not None and row["params"] != p:
            raise StudyError(f"stored sample {i} in {store.path} has other parameters than this study draws; "
                             "use another --out folder or delete the store")


def analyse(model, parameters, outcomes, info, nominal_out, X, clip_mask, rows, n, seed, sd_stiffness, sd_slack):
    """Statistics of the stored rows (used by run_monte_carlo; also works on a partial store)."""
    ids = sorted(i for i in rows if i < n)
    usable = [i for i in ids if rows[i]["status"] != "failed"]
    failed = [i for i in ids if rows[i]["status"] == "failed"]
    partial = [i for i in ids if rows[i]["status"] == "partial"]
    Xu = np.array([rows[i]["params"] for i in usable], float).reshape(len(usable), len(parameters))
    Y = np.array([[_f(rows[i]["outcomes"].get(o)) for o in outcomes] for i in usable], float).reshape(len(usable), len(outcomes))
    r, p = pearson_matrix(Xu, Y) if len(usable) >= 3 else (np.full((len(outcomes), len(parameters)), np.nan),) * 2
    table = significance_table(outcomes, parameters, r, p)
    clip_counts = {name: int(clip_mask[:, k].sum()) for k, name in enumerate(parameters) if clip_mask[:, k].any()}
    units = {name: ("m" if split_name(name)[1] == "slack_length" else "N/strain") for name in parameters}
    return {
        "parameters": parameters, "parameter_units": units,
        "parameter_nominal": dict(zip(parameters, nominal_values(model, parameters).tolist())),
        "outcomes": outcomes, "outcome_units": {o: info[o]["unit"] for o in outcomes},
        "pearson_r": r.tolist(), "p_value": p.tolist(),
        "significant": {o: [{"parameter": a, "r": b, "p": c} for a, b, c in hits] for o, hits in table.items()},
        "samples_requested": n, "samples_done": len(usable), "samples_failed": len(failed),
        "samples_partial": len(partial), "samples_missing": n - len(ids),
        "failed": {str(i): rows[i]["error"] for i in failed},
        "partial": {str(i): rows[i]["error"] for i in partial},
        "seed": seed, "sd_stiffness": sd_stiffness, "sd_slack_length": sd_slack,
        "clipping": {"rule": f"stiffness >= {STIFFNESS_MIN:g} N/strain; slack length within "
                             f"{100 * SLACK_FRACTION[0]:.0f}-{100 * SLACK_FRACTION[1]:.0f}% of nominal",
                     "values_clipped": int(clip_mask.sum()), "values_total": int(clip_mask.size), "per_parameter": clip_counts},
        "outcome_summary": outcome_summary(Y, info, outcomes, nominal_out),
    }


def _f(v):
    return np.nan if v is None else float(v)


def _nan_to_none(v):
    if isinstance(v, dict):
        return {k: _nan_to_none(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_nan_to_none(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


# ---------------------------------------------------------------------------
# report and plots

def short_name(param):
    """Seed-style label: ``aACL_sl`` / ``aACL_k``."""
    bundle, kind = split_name(param)
    return f"{bundle}_{'sl' if kind == 'slack_length' else 'k'}"


def write_mc_report(doc, out, files=()):
    clip = doc["clipping"]
    lines = [
        "# Monte Carlo sensitivity study (seed supplement, Figs. S1-S3)\n",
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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    params, outs = doc["parameters"], doc["outcomes"]
    r = np.array(doc["pearson_r"], float)
    p = np.array(doc["p_value"], float)
    labels = [short_name(x) for x in params]
    files = []
    # Figs. S1-S3: bars of r per parameter, significant (p < 0.05) in red, at one angle
    for fname, pair, title in FIGURES:
        keys = [f"{case}@{bar_angle_deg:g}" for case in pair]
        if not all(k in outs for k in keys):
            continue
        fig, axes = plt.subplots(2, 1, figsize=(13, 6.5), sharex=True)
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
            ax.set(ylim=(-1.05, 1.05), ylabel="Pearson r", title=f"{key.replace('@', ' at ')} deg: red p < 0.05, * also |r| > 0.5")
        axes[-1].set_xticks(np.arange(len(params)), labels, rotation=90, fontsize=7)
        fig.suptitle(f"Sensitivity of {title} to ligament properties (sl = slack length, k = stiffness), "
                     f"{doc['samples_done']} samples")
        files.append(_save(plt, fig, out / fname))
    # every outcome x parameter
    fig, ax = plt.subplots(figsize=(max(8, 0.28 * len(params) + 4), max(6, 0.2 * len(outs) + 2)))
    im = ax.imshow(np.nan_to_num(r), cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
    sig = np.isfinite(r) & (np.nan_to_num(p, nan=1.0) < SIGNIFICANCE_P) & (np.abs(np.nan_to_num(r)) > SIGNIFICANCE_R)
    yy, xx = np.nonzero(sig)
    ax.plot(xx, yy, "k.", ms=3)
    ax.set_xticks(np.arange(len(params)), labels, rotation=90, fontsize=6)
    ax.set_yticks(np.arange(len(outs)), outs, fontsize=6)
    fig.colorbar(im, ax=ax, label="Pearson r (dot: p < 0.05 and |r| > 0.5)")
    ax.set_title("Pearson r, outcome x parameter")
    files.append(_save(plt, fig, out / "mc_r_heatmap.png"))
    usable = [row for _, row in sorted(rows.items()) if row["status"] != "failed"]
    files.append(_laxity_bands(plt, usable, nominal_battery, out))
    files.append(_passive_bands(plt, usable, nominal_battery, model, out))
    return files


def _band(ax, x, V, color, label):
    """min-max and 25-75% bands and the median of V (samples x len(x)), NaN-aware."""
    V = np.asarray(V, float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lo, hi = np.nanmin(V, 0), np.nanmax(V, 0)
        q25, q50, q75 = np.nanpercentile(V, [25, 50, 75], axis=0)
    ax.fill_between(x, lo, hi, color=color, alpha=0.15, lw=0, label=f"{label} min-max")
    ax.fill_between(x, q25, q75, color=color, alpha=0.35, lw=0, label=f"{label} 25-75%")
    ax.plot(x, q50, color=color, lw=1.2, ls="--", label=f"{label} median")


def _laxity_bands(plt, usable, nominal_battery, out):
    ang = np.array(lit.LAXITY_ANGLES_DEG, float)
    fig, axes = plt.subplots(2, 3, figsize=(15, 7.5), sharex=True)
    for col, (_, pair, title) in enumerate(FIGURES):
        for rowi, case in enumerate(pair):
            ax = axes[rowi, col]
            unit, specific, env = lit.LAXITY_TARGETS[case]
            lo = [specific.get(int(a), env)[0] for a in ang]
            hi = [specific.get(int(a), env)[1] for a in ang]
            ax.fill_between(ang, lo, hi, color="gold", alpha=0.3, step="mid", label="literature range")
            V = [[_f(row["outcomes"].get(f"{case}@{a:g}")) for a in ang] for row in usable]
            if V:
                _band(ax, ang, V, "tab:blue", "samples")
            nom = [x.value for x in nominal_battery.laxity if x.case == case]
            ax.plot([x.angle_deg for x in nominal_battery.laxity if x.case == case], nom, "ko-", ms=3, lw=1, label="nominal model")
            ax.set(title=f"{case}", ylabel=unit)
            if rowi == 1:
                ax.set_xlabel("flexion (deg)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"Laxity over {len(usable)} Monte Carlo samples against the literature ranges")
    return _save(plt, fig, out / "mc_laxity_bands.png")


def _save(plt, fig, path):
    """Lay out, write (PNG, 110 dpi) and close a figure; returns its path."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _passive_bands(plt, usable, nominal_battery, model, out):
    s = nominal_battery.passive.series(model)
    grid = np.arange(0.0, 90.0 + 1e-9, CURVE_STEP_DEG)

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
    titles = ("secondary rotations (deg)", "ACL tibial attachment (mm)", "compartment contact (N/BW)")
    colors = ("tab:blue", "tab:orange", "tab:green")
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for ax, panel, title in zip(axes, panels, titles):
        for (key, target), color in zip(panel, colors):
            V = [on_grid(row, key) for row in usable]
            if key in ("adduction_deg", "internal_rotation_deg"):   # reported relative to full extension
                V = [v - v[0] for v in V]
            if V:
                _band(ax, grid, V, color, key)
            base = s[key] - (s[key][0] if key in ("adduction_deg", "internal_rotation_deg") else 0.0)
            ax.plot(s["flexion_deg"], base, color=color, lw=0.8)
            if target is not None:
                unit, seed, dev = lit.PASSIVE_END_TARGETS[target]
                ax.errorbar([s["flexion_deg"][-1]], [seed], yerr=[dev], fmt="s", color=color, capsize=4)
        if title.startswith("compartment"):
            for angle, sides in lit.CONTACT_TARGETS.items():
                v = sides["medial"][0]
                ax.fill_between([angle - 2, angle + 2], v - lit.CONTACT_TOLERANCE, v + lit.CONTACT_TOLERANCE, color="gold", alpha=0.4)
        ax.set(xlabel="flexion (deg)", title=title)
        ax.legend(fontsize=6)
    fig.suptitle(f"Passive flexion over {len(usable)} Monte Carlo samples (bands), nominal model (line), literature (markers, gold)")
    return _save(plt, fig, out / "mc_passive_bands.png")


__all__ = ["run_monte_carlo", "draw_samples", "apply_parameters", "all_parameter_names", "battery_outcomes",
           "evaluate_battery", "pearson_matrix", "significance_table", "nominal_values", "check_parameters"]
