"""Benchmark of the Monte Carlo study: wall time of N samples, samples/s per core, 1 -> k workers.

``python -m knee_fmu.cli.bench_montecarlo [--n 36] [--workers 1,2] [--json]``

Each configuration runs the full study (nominal battery, N sample batteries, statistics; no plots)
into a fresh temporary folder, so nothing is resumed. Worker start (spawned processes importing
knee_fmu and loading compiled kernels) is part of the wall time, as a user sees it; the per-sample
compute time is reported apart.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time

from ..studies.execution import available_cores, plan_execution
from ..studies.montecarlo import run_monte_carlo
from .common import int_at_least


def bench_montecarlo(n=36, seed=1, workers=(1, 2), include_serial=True, model=None):
    """Wall time of the n-sample Monte Carlo for each worker count; returns a dict."""
    from ..model.loader import load_model

    model = model or load_model()
    configs = ([("serial", 1)] if include_serial else []) + [("processes", w) for w in workers]
    results = []
    for mode, w in configs:
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            doc = run_monte_carlo(model, n=n, seed=seed, out=d, plan=plan_execution(mode, w), progress=False, plots=False)
            wall = time.perf_counter() - t
        results.append({"mode": mode, "workers": w, "wall_s": wall, "samples_per_s": n / wall,
                        "samples_per_s_per_core": n / wall / w, "sample_compute_s_mean": doc["sample_wall_s_total"] / n,
                        "samples_done": doc["samples_done"], "samples_failed": doc["samples_failed"]})
    base = next((r for r in results if r["mode"] == "processes" and r["workers"] == 1), None)
    for r in results:
        if base is not None:
            r["speedup_vs_1_worker"] = base["wall_s"] / r["wall_s"]
    return {"n": n, "seed": seed, "cores": available_cores(), "results": results, "target_wall_s": 30.0}


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m knee_fmu.cli.bench_montecarlo", description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int_at_least(2), default=36, help="Monte Carlo samples per configuration (>= 2, default 36)")
    p.add_argument("--seed", type=int_at_least(0), default=1, help="random seed (default 1)")
    p.add_argument("--workers", default="1,2", help="comma-separated worker counts (default 1,2)")
    p.add_argument("--no-serial", action="store_true", help="skip the in-process (serial) configuration")
    p.add_argument("--json", action="store_true", help="print the results as one JSON document")
    args = p.parse_args(argv)
    try:
        workers = [int(w) for w in args.workers.split(",")]
        if any(w < 1 for w in workers):
            raise ValueError
    except ValueError:
        p.error(f"argument --workers: {args.workers!r} is not a comma-separated list of integers >= 1")
    res = bench_montecarlo(args.n, args.seed, workers, not args.no_serial)
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print(f"Monte Carlo, {res['n']} samples, {res['cores']} cores")
        for r in res["results"]:
            print(f"  {r['mode']:9s} {r['workers']} worker(s): {r['wall_s']:6.2f} s wall, {r['samples_per_s']:.2f} samples/s, "
                  f"{r['samples_per_s_per_core']:.2f} /s/core, {r['sample_compute_s_mean']:.3f} s per sample"
                  + (f", speedup {r['speedup_vs_1_worker']:.2f}x" if "speedup_vs_1_worker" in r else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
