"""Run the validation battery on several model files and print them side by side (Markdown).

Default: the bundled default model (tibial planes fitted to the subject's cartilage), the seed paper's
configuration (``models/seed_planes_knee.toml``, cadaver-average plateau slopes) and the conforming
tibial surface (``models/surface_knee.toml``): planes vs surface. Per model
(:func:`knee_fmu.report.validation.model_measures`): battery rows inside, the physiological constraints, passive
internal rotation and adduction every 10 deg and the IR change 0 -> 100 deg, the largest bundle strain
per load case, centre-of-pressure travel, compartment force, area and mean/peak pressure at 0, 30, 60 and
90 deg and their maxima, battery wall time and the median stiffness-simulation time (the seed's +/-100 N
drawer at 30 deg; ``--repeat`` runs). ``knee-fmu validate`` writes the same table into its report.

Usage: python tools/compare_models.py [model.toml ...] [--out table.md] [--json out.json] [--rows] [--repeat N]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MODELS = tuple(ROOT / "models" / n for n in ("default_knee.toml", "planes_knee.toml", "seed_planes_knee.toml", "surface_knee.toml"))


def measures(path, repeat=9):
    """:func:`knee_fmu.report.validation.model_measures` of one model file, with the battery and stiffness-simulation times."""
    from knee_fmu import load_model
    from knee_fmu.report.validation import model_measures, stiffness_time
    from knee_fmu.solve.protocols import run_battery

    model = load_model(path)
    run_battery(model)                      # the first run pays any compilation; the timed one does not
    t0 = time.perf_counter()
    battery = run_battery(model)
    wall = time.perf_counter() - t0
    return model_measures(model, battery, wall, stiffness_time(model, repeat=repeat))


def outside_table(result):
    """Markdown list of one model's rows outside the literature ranges."""
    lines = [f"Rows outside, `{result['name']}`:", "", "| case | angle | model | unit | literature |", "|---|---|---|---|---|"]
    for r in result["rows_outside"]:
        a = "all" if r["angle_deg"] is None else f"{r['angle_deg']:.0f}"
        v = "no solve" if r["model"] is None else f"{r['model']:.2f}"
        lines.append(f"| {r['case']} | {a} | {v} | {r['unit']} | {r['lit_min']:g} to {r['lit_max']:g} |")
    return "\n".join(lines)


def main(argv=None):
    from knee_fmu.report.validation import comparison_table

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="*", default=[str(p) for p in DEFAULT_MODELS])
    ap.add_argument("--out", default=None, help="also write the Markdown (table and, with --rows, the rows outside) to this file")
    ap.add_argument("--json", default=None, help="also write every number to this JSON file")
    ap.add_argument("--rows", action="store_true", help="list each model's rows outside")
    ap.add_argument("--repeat", type=int, default=9, help="stiffness-simulation runs per model for the median (default 9)")
    args = ap.parse_args(argv)
    results = [measures(p, args.repeat) for p in args.models]
    text = [comparison_table(results)]
    if args.rows:
        text += [outside_table(r) for r in results]
    md = "\n\n".join(text) + "\n"
    print(md)
    if args.out:
        Path(args.out).write_text(md)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1, default=float))
    return results


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
