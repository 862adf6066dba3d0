"""Sobol sensitivity indices of the battery outcomes (SALib: Saltelli sampling, Jansen/Saltelli estimators).

The parameters have the Monte Carlo's distributions (stiffness ~ Normal(nominal, 1000 N/strain),
slack length ~ Normal(nominal, 3 mm), clipped to the same physical values), so first-order and total
indices can be set beside the Monte Carlo's Pearson r (for a linear model with independent inputs,
S1 = r^2).

Saltelli sampling costs ``base_n * (D + 2)`` batteries for D parameters (first-order and total indices
only), so the default is a subset: the eight parameters that the 36-sample Monte Carlo of the
default model (``knee-fmu sensitivity mc --n 36 --seed 1``, models/default_knee.toml) ranks first by
:func:`parameters_from_mc` (``DEFAULT_PARAMETERS``); ``parameters="all"`` takes all 36, and ``from_mc``
picks the top-k of any mc.json (the ranking of another model or seed).

A sample whose battery fails has no outcomes. SALib's estimators need complete blocks of
``D + 2`` rows (A, the D mixed rows, B), so for each outcome the blocks with a missing value are
dropped and the indices use the remaining base samples; how many were used is reported per outcome.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np

from .execution import ExecutionPlan, Runner, SampleStore, StudyError, plan_execution
from .outcomes import check_outcomes, evaluate_battery, outcome_info
from .parameters import (
    SD_SLACK_LENGTH,
    SD_STIFFNESS,
    all_parameter_names,
    check_parameters,
    clip_physical,
    model_fingerprint,
    nominal_values,
    standard_deviations,
)
from .statistics import pearson_matrix

#: the top 8 of parameters_from_mc on the default model's 36-sample Monte Carlo (seed 1): times significant
#: (p < 0.05, |r| > 0.5) over the 58 outcomes 38, 12, 4, 4, 3, 1, 1, 0 (PFL's slack length: first by mean |r| of the rest)
DEFAULT_PARAMETERS = ("aACL.slack_length", "aMCL.slack_length", "pACL.slack_length", "CAPm.stiffness",
                      "LCL.slack_length", "aPCL.slack_length", "CAPm.slack_length", "PFL.slack_length")
DEFAULT_BASE_N = 64
TOP_K = 3


def check_base_n(base_n):
    if isinstance(base_n, bool) or int(base_n) != base_n or base_n < 4 or (int(base_n) & (int(base_n) - 1)):
        raise StudyError(f"--base-n = {base_n!r}: Saltelli sampling needs a power of 2 >= 4 (e.g. 32, 64, 128)")
    return int(base_n)


def saltelli_samples(problem, base_n, seed):
    """The Saltelli/Sobol' sample matrix ((base_n * (D + 2)), D) for first-order and total indices."""
    from SALib.sample import sobol as sobol_sampler

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return sobol_sampler.sample(problem, base_n, calc_second_order=False, scramble=True, seed=int(seed))


def sobol_indices(problem, Y, num_resamples=200, conf_level=0.95, seed=0):
    """S1, ST and their confidence half-widths for each column of Y (rows in Saltelli order).

    Blocks of D + 2 rows with a missing value in a column are dropped for that column.
    Returns dict of arrays (outcome x parameter) and ``blocks_used`` per outcome.
    """
    from SALib.analyze import sobol as sobol_analyzer

    D = problem["num_vars"]
    Y = np.asarray(Y, float)
    if Y.ndim == 1:
        Y = Y[:, None]
    n_rows, m = Y.shape
    if n_rows % (D + 2):
        raise ValueError(f"{n_rows} rows is not a whole number of Saltelli blocks of {D + 2}")
    blocks = Y.reshape(n_rows // (D + 2), D + 2, m)
    out = {k: np.full((m, D), np.nan) for k in ("S1", "S1_conf", "ST", "ST_conf")}
    used = []
    for j in range(m):
        keep = np.all(np.isfinite(blocks[:, :, j]), axis=1)
        used.append(int(keep.sum()))
        y = blocks[keep, :, j].reshape(-1)
        if keep.sum() < 2 or np.ptp(y) == 0.0:
            continue
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            res = sobol_analyzer.analyze(problem, y, calc_second_order=False, num_resamples=num_resamples,
                                         conf_level=conf_level, print_to_console=False, seed=int(seed))
        for k in out:
            out[k][j] = np.asarray(res[k], float)
    out["blocks_used"] = used
    return out


def run_saltelli(problem, task, context, outcomes, store: SampleStore, runner: Runner, base_n, seed, transform=None,
                 num_resamples=200, conf_level=0.95, desc="Sobol", progress=True):
    """Sample, evaluate (through the runner and store) and analyse; the generic core of the Sobol study.

    Args:
        problem: SALib problem dict (names, num_vars, bounds, optional dists).
        task: ``task(context, x) -> {"outcomes": {name: value}}`` (see execution.run_one).
        outcomes: outcome names to read from each row, in the order of the result's rows.
        transform: optional map applied to the sample matrix (e.g. physical clipping) before evaluation.
    Returns:
        (indices dict from ``sobol_indices``, X, Y, rows)
    """
    X = saltelli_samples(problem, base_n, seed)
    if transform is not None:
        X = transform(X)
    samples = [(i, X[i].tolist()) for i in range(X.shape[0])]
    rows, computed = runner.run(task, context, samples, store, desc=desc, progress=progress)
    Y = np.array([[_value(rows.get(i), o) for o in outcomes] for i in range(X.shape[0])], float).reshape(X.shape[0], len(outcomes))
    idx = sobol_indices(problem, Y, num_resamples=num_resamples, conf_level=conf_level, seed=seed)
    idx["computed"] = computed
    return idx, X, Y, rows


def _value(row, name):
    if row is None or row.get("status") == "failed":
        return np.nan
    v = row["outcomes"].get(name)
    return np.nan if v is None else float(v)


def knee_problem(model, names, sd_stiffness=SD_STIFFNESS, sd_slack=SD_SLACK_LENGTH):
    """SALib problem with the Monte Carlo's normal distributions ([mean, sd] per parameter)."""
    mean = nominal_values(model, names)
    sd = standard_deviations(names, sd_stiffness, sd_slack)
    return {"num_vars": len(names), "names": list(names), "bounds": [[float(a), float(b)] for a, b in zip(mean, sd)],
            "dists": ["norm"] * len(names)}


def parameters_from_mc(mc_json, top_k):
    """The top_k parameters by how often they are significant (then by mean |r|) in an mc.json."""
    doc = json.loads(Path(mc_json).read_text())
    count = {p: 0 for p in doc["parameters"]}
    for hits in doc["significant"].values():
        for h in hits:
            count[h["parameter"]] += 1
    r = np.abs(np.array([[np.nan if v is None else v for v in row] for row in doc["pearson_r"]], float))
    mean_r = dict(zip(doc["parameters"], np.nanmean(r, axis=0)))
    return sorted(doc["parameters"], key=lambda p: (-count[p], -mean_r[p]))[:top_k]


def _load_mc(mc):
    if mc is None:
        return None
    path = Path(mc)
    path = path / "mc.json" if path.is_dir() else path
    if not path.is_file():
        raise StudyError(f"--mc {mc}: no mc.json there")
    return json.loads(path.read_text())


def compare_rankings(parameters, outcomes, ST, r, k=TOP_K):
    """Per outcome: top-k by ST vs top-k by |r| over the same parameters; agreement and rank correlation."""
    from scipy import stats

    out = {}
    for j, o in enumerate(outcomes):
        st, rr = ST[j], np.abs(r[j])
        if not (np.isfinite(st).any() and np.isfinite(rr).any()):
            continue
        top_st = [parameters[i] for i in np.argsort(-np.nan_to_num(st, nan=-1))[:k]]
        top_r = [parameters[i] for i in np.argsort(-np.nan_to_num(rr, nan=-1))[:k]]
        ok = np.isfinite(st) & np.isfinite(rr)
        rho = float(stats.spearmanr(st[ok], rr[ok])[0]) if ok.sum() >= 3 and np.ptp(st[ok]) > 0 and np.ptp(rr[ok]) > 0 else None
        out[o] = {"top_sobol": top_st, "top_pearson": top_r, "same_first": top_st[0] == top_r[0],
                  "overlap": len(set(top_st) & set(top_r)), "spearman_ST_vs_abs_r": rho}
    return out


# Longer than 80 lines: option checks before any sample, the Saltelli samples on the study's runner (resumable store),
# then the indices and sobol.json, in one place so a resumed run takes the same path; the pieces are check_*, run_saltelli,
# compare_rankings, write_sobol_report and write_sobol_figure.
def run_sobol(model=None, out="sobol_out", base_n=DEFAULT_BASE_N, seed=1, parameters=None, outcomes=None, plan: ExecutionPlan | None = None,
              from_mc=None, top_k=8, mc=None, num_resamples=200, conf_level=0.95, sd_stiffness=SD_STIFFNESS,
              sd_slack=SD_SLACK_LENGTH, progress=True, runner: Runner | None = None):
    """Sobol first-order and total indices of the battery outcomes; writes ``OUT/sobol.json`` and a report.

    Args:
        parameters: names, ``"all"`` (36), or None = DEFAULT_PARAMETERS (or the top_k of ``from_mc``).
        base_n: Saltelli base sample size (power of 2); evaluations = base_n * (D + 2).
        mc: an mc.json (or its folder) to compare rankings with; the Pearson r of the Sobol evaluations
            themselves is compared as well.
    Raises:
        StudyError: bad options, before any sample runs.
    """
    from ..model.loader import load_model
    from ..solve.protocols import run_battery

    t0 = time.perf_counter()
    base_n = check_base_n(base_n)
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise StudyError(f"--seed = {seed!r}: must be an integer >= 0")
    model = load_model() if model is None else model
    if parameters == "all" or parameters == ["all"]:
        parameters, subset_note = all_parameter_names(model), "all 36 parameters"
    elif parameters is not None:
        subset_note = "parameters given on the command line"
    elif from_mc is not None:
        src = Path(from_mc)
        src = src / "mc.json" if src.is_dir() else src
        if not src.is_file():
            raise StudyError(f"--from-mc {from_mc}: no mc.json there")
        parameters = parameters_from_mc(src, top_k)
        subset_note = f"the {top_k} parameters most often significant in {src}"
    else:
        parameters = list(DEFAULT_PARAMETERS)
        subset_note = ("default subset: the 8 parameters most often significant (p < 0.05, |r| > 0.5, then by mean |r|) in "
                       "the 36-sample Monte Carlo of models/default_knee.toml (seed 1): " + ", ".join(DEFAULT_PARAMETERS)
                       + ". For another model or seed: --from-mc MC_OUT; --parameters all for all 36 (base_n * 38 batteries)")
    parameters = check_parameters(model, parameters)
    mc_doc = _load_mc(mc)
    plan = plan or plan_execution()
    out = Path(out)
    problem = knee_problem(model, parameters, sd_stiffness, sd_slack)
    own_runner = runner is None
    runner = runner or Runner(plan)
    try:
        runner.open()
        context = {"model": model, "parameters": parameters, "curves": False}
        runner.prepare(context)
        nominal = run_battery(model)
        info = outcome_info(nominal.rows)
        outcomes = check_outcomes(info, outcomes)
        header = {"study": "sobol", "seed": int(seed), "base_n": base_n, "parameters": parameters, "sd_stiffness": sd_stiffness,
                  "sd_slack_length": sd_slack, "model_fingerprint": model_fingerprint(model)}
        with SampleStore(out / "sobol_samples.jsonl", header) as store:
            idx, X, Y, rows = run_saltelli(problem, evaluate_battery, context, outcomes, store, runner, base_n, seed,
                                           transform=lambda X: clip_physical(model, parameters, X)[0],
                                           num_resamples=num_resamples, conf_level=conf_level,
                                           desc=f"Sobol ({plan.describe()})", progress=progress)
            store_problems = list(store.problems)
    finally:
        if own_runner:
            runner.close()
    wall = time.perf_counter() - t0
    n_eval = X.shape[0]
    failed = sum(1 for r in rows.values() if r["status"] == "failed")
    S1, ST = idx["S1"], idx["ST"]
    r_own, _ = pearson_matrix(X, Y)
    top = {}
    for j, o in enumerate(outcomes):
        if not np.isfinite(ST[j]).any():
            continue
        order = np.argsort(-np.nan_to_num(ST[j], nan=-1))[:TOP_K]
        top[o] = [{"parameter": parameters[i], "S1": _num(S1[j, i]), "S1_conf": _num(idx["S1_conf"][j, i]),
                   "ST": _num(ST[j, i]), "ST_conf": _num(idx["ST_conf"][j, i])} for i in order]
    comparison = {"pearson_of_sobol_samples": compare_rankings(parameters, outcomes, ST, r_own)}
    if mc_doc is not None:
        pidx = [mc_doc["parameters"].index(p) if p in mc_doc["parameters"] else None for p in parameters]
        oidx = {o: k for k, o in enumerate(mc_doc["outcomes"])}
        r_mc = np.full((len(outcomes), len(parameters)), np.nan)
        for j, o in enumerate(outcomes):
            if o in oidx:
                for k, pi in enumerate(pidx):
                    v = None if pi is None else mc_doc["pearson_r"][oidx[o]][pi]
                    r_mc[j, k] = np.nan if v is None else v
        comparison["monte_carlo"] = compare_rankings(parameters, outcomes, ST, r_mc)
        comparison["monte_carlo_source"] = {"samples_done": mc_doc.get("samples_done"), "seed": mc_doc.get("seed")}
    doc = {"parameters": parameters, "outcomes": outcomes, "subset": subset_note, "base_n": base_n, "seed": int(seed),
           "evaluations": n_eval, "evaluations_failed": failed, "evaluations_computed_this_run": idx["computed"],
           "blocks_used": dict(zip(outcomes, idx["blocks_used"])), "blocks_total": n_eval // (len(parameters) + 2),
           "conf_level": conf_level, "num_resamples": num_resamples,
           "S1": _mat(S1), "S1_conf": _mat(idx["S1_conf"]), "ST": _mat(ST), "ST_conf": _mat(idx["ST_conf"]),
           "top": top, "comparison": comparison, "wall_s": wall, "execution": plan.describe(), "model": model.source,
           "model_contact": getattr(model, "tibia_surface", "planes"), "model_meniscus": getattr(model, "meniscus", "none"),
           "distributions": f"stiffness ~ Normal(nominal, {sd_stiffness:g} N/strain), slack length ~ Normal(nominal, "
                            f"{1e3 * sd_slack:g} mm), clipped as in the Monte Carlo"}
    doc["store_problems"] = store_problems          # already printed when the store was opened
    doc["warnings"] = confidence_warnings(top, base_n, conf_level)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sobol.json").write_text(json.dumps(doc, indent=1))
    write_sobol_figure(doc, out)
    write_sobol_report(doc, out)
    return doc


def _indistinct(h):
    """True if S1 < S1_conf or ST < ST_conf for one reported index entry."""
    return any(h[k] is not None and h[f"{k}_conf"] is not None and h[k] < h[f"{k}_conf"] for k in ("S1", "ST"))


def confidence_warnings(top, base_n, conf_level=0.95):
    """Warnings when reported (top) indices are smaller than their confidence half-width (S1 < conf or ST < conf)."""
    hits = [(o, h) for o, entries in top.items() for h in entries if _indistinct(h)]
    if not hits:
        return []
    first = sum(1 for entries in top.values() if entries and _indistinct(entries[0]))
    o, h = hits[0]
    return [f"Sobol at base N {base_n}: {len(hits)} of {sum(len(e) for e in top.values())} reported top indices are smaller than their "
            f"{100 * conf_level:.0f}% confidence half-width (S1 < S1_conf or ST < ST_conf), so they cannot be told from zero "
            f"(the top parameter of {first} of {len(top)} outcomes; e.g. {o}: {h['parameter']} ST {_f(h['ST'])} +/- {_f(h['ST_conf'])}, "
            f"S1 {_f(h['S1'])} +/- {_f(h['S1_conf'])}); increase --base-n (e.g. {4 * base_n}) before ranking them"]


def _num(v):
    return None if not np.isfinite(v) else float(v)


def _mat(a):
    return [[_num(v) for v in row] for row in np.asarray(a, float)]


def write_sobol_report(doc, out):
    from ..report.validation import model_line

    lines = ["# Sobol sensitivity indices\n", model_line(doc["model"], doc.get("model_contact"), doc.get("model_meniscus")) + "\n",
             f"{len(doc['parameters'])} parameters ({doc['subset']}); {doc['distributions']}. Saltelli sampling, base "
             f"N = {doc['base_n']}, {doc['evaluations']} batteries ({doc['evaluations_failed']} failed), seed {doc['seed']}; "
             f"{100 * doc['conf_level']:.0f}% confidence half-widths from {doc['num_resamples']} bootstrap resamples. "
             f"Wall time {doc['wall_s']:.1f} s ({doc['execution']}).\n",
             f"## Top {TOP_K} parameters per outcome (by total index ST)\n",
             "| outcome | blocks used | top parameters: ST +/- conf (S1 +/- conf) |", "|---|---|---|"]
    for o in doc["outcomes"]:
        hits = doc["top"].get(o)
        cell = "; ".join(f"{h['parameter']} {_f(h['ST'])} +/- {_f(h['ST_conf'])} ({_f(h['S1'])} +/- {_f(h['S1_conf'])})"
                         for h in hits) if hits else "not computed"
        lines.append(f"| {o} | {doc['blocks_used'][o]}/{doc['blocks_total']} | {cell} |")
    for key, title in (("monte_carlo", "the Monte Carlo's Pearson r"), ("pearson_of_sobol_samples", "Pearson r of the Sobol evaluations")):
        comp = doc["comparison"].get(key)
        if not comp:
            continue
        agree = sum(c["same_first"] for c in comp.values())
        lines += [f"\n## Agreement with {title}\n",
                  f"Same top parameter for {agree} of {len(comp)} outcomes.\n",
                  "| outcome | top by ST | top by abs(r) | same first | overlap of top 3 | Spearman(ST, abs r) |",
                  "|---|---|---|---|---|---|"]
        for o, c in comp.items():
            rho = "n/a" if c["spearman_ST_vs_abs_r"] is None else f"{c['spearman_ST_vs_abs_r']:.2f}"
            lines.append(f"| {o} | {', '.join(c['top_sobol'])} | {', '.join(c['top_pearson'])} | "
                         f"{'yes' if c['same_first'] else 'NO'} | {c['overlap']}/{TOP_K} | {rho} |")
    if doc.get("warnings"):
        lines += ["\n## Warnings\n"] + [f"- {w}" for w in doc["warnings"]]
    if (Path(out) / SOBOL_FIGURE).is_file():
        lines += ["", f"![sobol indices]({SOBOL_FIGURE})"]
    (Path(out) / "sobol_report.md").write_text("\n".join(lines) + "\n")


def _f(v):
    return "n/a" if v is None else f"{v:.2f}"


SOBOL_FIGURE = "sobol_indices.png"
#: outcomes shown first in the figure when the study has them (then the rest by their largest ST)
MAIN_OUTCOMES = ("anterior_100N@30", "posterior_100N@30", "internal_5Nm@30", "external_5Nm@30", "adduction_10Nm@0",
                 "abduction_10Nm@0", "passive_internal_rotation", "passive_adduction", "passive_max_strain")


def _finite(a):
    return np.array([[np.nan if v is None else v for v in row] for row in a], float)


def sobol_figure(doc, outcomes=None, max_panels=9):
    """Bar chart of S1 and ST per parameter with their confidence half-widths, one panel per outcome; returns the Figure.

    ``outcomes``: names to show (default: MAIN_OUTCOMES present in the study, then the others by largest ST,
    at most ``max_panels``).
    """
    from ..report.plotting import LEGEND_FONTSIZE, panel_grid, pyplot
    from .parameters import short_name

    plt = pyplot()
    S1, ST, S1c, STc = (_finite(doc[k]) for k in ("S1", "ST", "S1_conf", "ST_conf"))
    names = doc["outcomes"]
    have = [j for j, o in enumerate(names) if np.isfinite(ST[j]).any()]
    if outcomes is None:
        main = [names.index(o) for o in MAIN_OUTCOMES if o in names and names.index(o) in have]
        rest = sorted((j for j in have if j not in main), key=lambda j: -np.nanmax(ST[j]))
        rows = (main + rest)[:max_panels]
    else:
        rows = [names.index(o) for o in outcomes]
    if not rows:
        raise ValueError("sobol_figure: no outcome has finite indices")
    params = [_label(p, short_name) for p in doc["parameters"]]
    xs = np.arange(len(params))
    w = 0.38
    ncols = min(len(rows), 3 if len(params) <= 10 else 2 if len(params) <= 18 else 1)
    fig, axes = panel_grid(plt, len(rows), ncols=ncols, panel_size=(max(4.6, 0.32 * len(params) + 1.5), 3.8), sharex=False)
    for ax, j in zip(axes, rows):
        ax.bar(xs - w / 2, np.nan_to_num(S1[j]), w, yerr=np.nan_to_num(S1c[j]), capsize=2, color="tab:blue",
               label="S1 (first order)", error_kw={"lw": 0.8})
        ax.bar(xs + w / 2, np.nan_to_num(ST[j]), w, yerr=np.nan_to_num(STc[j]), capsize=2, color="tab:orange",
               label="ST (total)", error_kw={"lw": 0.8})
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xticks(xs, params, rotation=90, fontsize=7)
        ax.set(ylabel="Sobol index (-)", title=f"{names[j]} ({doc['blocks_used'][names[j]]}/{doc['blocks_total']} blocks)")
    handles, labels = axes[0].get_legend_handles_labels()
    # one legend for all panels, under them (bars and error bars fill the panels)
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=LEGEND_FONTSIZE + 1, frameon=False,
               title=f"error bars: {100 * doc['conf_level']:.0f}% confidence half-width (bootstrap)", title_fontsize=LEGEND_FONTSIZE + 1)
    fig.suptitle(f"Sobol indices, Saltelli base N = {doc['base_n']} ({doc['evaluations']} evaluations); "
                 "sl = slack length, k = stiffness")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return fig


def _label(param, short_name):
    """Seed-style label of a ligament parameter; any other input (e.g. a test function's) keeps its name."""
    return short_name(param) if param.endswith((".slack_length", ".stiffness")) else param


def write_sobol_figure(doc, out):
    """Write :func:`sobol_figure` to ``OUT/sobol_indices.png``; returns the path (None when no outcome has indices)."""
    from ..report.plotting import save

    try:
        fig = sobol_figure(doc)
    except ValueError:
        return None
    return save(fig, Path(out) / SOBOL_FIGURE)


__all__ = ["run_sobol", "sobol_figure", "write_sobol_figure",
           "run_saltelli", "sobol_indices", "saltelli_samples", "knee_problem", "confidence_warnings", "DEFAULT_PARAMETERS"]
