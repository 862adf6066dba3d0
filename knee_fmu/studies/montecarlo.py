"""The seed's Monte Carlo sensitivity study (supplement, Figs. S1-S3), repeatable and resumable.

Every sample perturbs all selected ligament parameters at once: stiffness ~ Normal(nominal,
1000 N/strain), slack length ~ Normal(nominal, 3 mm) (the seed's supplement), clipped to physical
values (stiffness >= 100 N/strain; slack length within 50-150% of nominal), and runs the passive
validation battery (``protocols.run_battery``). Outcomes are the battery's rows: laxity per load case
and angle (mm, deg), the passive-flexion end values, compartment contact forces (BW) and maximum
strains (%). For every parameter and outcome: Pearson's r and its p-value.

Parameters: :mod:`.parameters`; outcomes and the sample task: :mod:`.outcomes`; statistics:
:mod:`.statistics`; mc_report.md and figures: :mod:`.montecarlo_report`.

Sample ``i`` of seed ``S`` is drawn from ``numpy.random.default_rng([S, i])``, so a sample does not
depend on N, on the parameter subset or on where it runs: a larger N extends a finished study, and a
stored study resumes without recomputing anything.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from .execution import ExecutionPlan, Runner, SampleStore, StudyError, plan_execution
from .outcomes import battery_outcomes, check_outcomes, evaluate_battery, outcome_info
from .parameters import (
    SD_SLACK_LENGTH,
    SD_STIFFNESS,
    SLACK_FRACTION,
    STIFFNESS_MIN,
    check_parameters,
    draw_samples,
    model_fingerprint,
    nominal_values,
    split_name,
)
from .statistics import outcome_summary, pearson_matrix, significance_table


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
    from ..model.loader import load_model
    from ..solve.protocols import run_battery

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
            store_problems = list(store.problems)
    finally:
        if own_runner:
            runner.close()
    wall = time.perf_counter() - t0
    doc = analyse(model, parameters, outcomes, info, nominal_out, X, clip_mask, rows, n, seed, sd_stiffness, sd_slack)
    doc.update(wall_s=wall, samples_computed_this_run=computed, execution=plan.describe(), workers=plan.workers,
               store=str(out / "mc_samples.jsonl"), model=model.source,
               model_contact=getattr(model, "tibia_surface", "planes"), model_meniscus=getattr(model, "meniscus", "none"),
               sample_wall_s_total=float(sum(r.get("wall_s", 0.0) for r in rows.values())),
               nominal_rows_inside=int(sum(r["inside"] for r in nominal_battery.rows)), rows_total=len(nominal_battery.rows))
    doc["store_problems"] = store_problems          # already printed when the store was opened
    doc["warnings"] = small_sample_warnings(doc["samples_done"], len(parameters))
    out.mkdir(parents=True, exist_ok=True)
    (out / "mc.json").write_text(json.dumps(_nan_to_none(doc), indent=1))
    from .montecarlo_report import write_mc_plots, write_mc_report

    files = write_mc_plots(doc, rows, nominal_battery, model, out) if plots else []
    write_mc_report(doc, out, files)
    return doc


def small_sample_warnings(n_usable, n_parameters):
    """Warnings when the samples are too few for the statistics: n <= number of parameters."""
    if n_usable > n_parameters:
        return []
    half = math.tanh(1.96 / math.sqrt(n_usable - 3)) if n_usable > 3 else 1.0    # 95% CI of r at r = 0 (Fisher z)
    return [f"Monte Carlo with {n_usable} usable samples for {n_parameters} parameters (n <= number of parameters): "
            f"each Pearson r has a 95% confidence half-width of about {half:.2f} at r = 0, and with this many parameter-"
            f"outcome tests some 'significant' parameters are expected by chance; use --n > {n_parameters} "
            f"(e.g. {max(100, 3 * n_parameters)}) before trusting the ranking"]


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


__all__ = ["run_monte_carlo", "analyse", "small_sample_warnings"]
