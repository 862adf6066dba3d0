"""The femoral mesh's edge length against the battery and the warm solve: one model file meshed at several edges.

    python tools/mesh_resolution.py                                  # default model, 1.0 / 1.2 / 1.4 / 1.7 / 2.0 mm
    python tools/mesh_resolution.py --model models/planes_knee.toml --edges 1.0 1.7

For each edge (mm) a copy of the model file with ``[femur_surface] mesh_edge`` set to it is written into a temporary
folder (the repository is not written; data files named relative to the copy) and run through the validation battery
(:func:`knee_fmu.report.validation.model_measures`) and the compiled warm solve over the FMU benchmark's sweep
(:func:`knee_fmu.studies.bench_model.compiled_solve_times`, median). Printed (Markdown): faces, battery rows inside and
constraints holding, the passive IR change 0 -> 100 deg, compartment force, area and peak pressure at 0 and 30 deg,
the rows outside that differ from the first edge's, the stiffness-simulation and warm-solve medians. Only parametric
femoral surfaces have an edge to set (``source = "parametric"``); an STL is refused.
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EDGE_LINE = re.compile(r"^mesh_edge\s*=\s*[0-9.eE+-]+", re.M)


def meshed_copy(model_file: Path, edge_mm: float, folder: Path) -> Path:
    """A copy of model_file with mesh_edge = edge_mm (mm) in folder; ValueError unless it has one parametric surface."""
    text = model_file.read_text()
    if len(EDGE_LINE.findall(text)) != 1 or not re.search(r'^source\s*=\s*"parametric"', text, re.M):
        raise ValueError(f"{model_file}: needs one `mesh_edge` line and a parametric femoral surface (source = \"parametric\")")
    if not 0.3 <= edge_mm <= 5.0:
        raise ValueError(f"--edges: {edge_mm} mm outside 0.3-5 mm")
    from knee_fmu.studies.calibration import relocated_data_paths

    out = folder / f"{model_file.stem}_edge_{edge_mm:g}mm.toml"
    text = relocated_data_paths(text, model_file.parent, folder)   # a tibial height field still found from the copy
    out.write_text(EDGE_LINE.sub(f"mesh_edge = {edge_mm * 1e-3:.6g}", text))
    return out


def measure(path: Path, repeat: int) -> dict:
    from knee_fmu import load_model
    from knee_fmu.model.packed import pack
    from knee_fmu.report.validation import model_measures, stiffness_time
    from knee_fmu.solve.protocols import run_battery
    from knee_fmu.studies.bench_model import compiled_solve_times

    model = load_model(path)
    run_battery(model)   # compiles, if anything is left to compile
    t0 = time.perf_counter()
    battery = run_battery(model)
    r = model_measures(model, battery, time.perf_counter() - t0, stiffness_time(model, repeat=repeat))
    r["faces"] = int(pack(model).face_area.shape[0])
    r["warm_solve_s"] = statistics.median(compiled_solve_times(model))
    return r


def table(edges, results) -> str:
    def prof(r, a, key):
        v = r["profile"].get(a, {}).get(key)
        return "n/a" if v is None else f"{v:.3g}"

    first_out = {(x["case"], x["angle_deg"]) for x in results[0]["rows_outside"]}
    lines = ["| edge (mm) | faces | rows | constraints | IR change (deg) | medial / lateral force at 0 deg (BW) | "
             "medial / lateral area at 30 deg (mm2) | medial peak pressure at 0 / 30 deg (MPa) | rows outside unlike the first | "
             "stiffness simulation (ms) | warm solve (us) |", "|" + "---|" * 11]
    for e, r in zip(edges, results):
        out = {(x["case"], x["angle_deg"]) for x in r["rows_outside"]}
        diff = [f"+{c}@{a:g}" if a is not None else f"+{c}" for c, a in sorted(out - first_out, key=str)]
        diff += [f"-{c}@{a:g}" if a is not None else f"-{c}" for c, a in sorted(first_out - out, key=str)]
        lines.append(
            f"| {e:g} | {r['faces']} | {r['rows_inside']} of {r['rows_total']} | {r['constraints_passed']} of 5 | "
            f"{r['ir_change_deg']:+.2f} | {prof(r, 0, 'medial_force_bw')} / {prof(r, 0, 'lateral_force_bw')} | "
            f"{prof(r, 30, 'medial_area_mm2')} / {prof(r, 30, 'lateral_area_mm2')} | "
            f"{prof(r, 0, 'medial_peak_pressure_mpa')} / {prof(r, 30, 'medial_peak_pressure_mpa')} | "
            f"{' '.join(diff) or 'none'} | {1e3 * r['stiffness_simulation_s']:.2f} | {1e6 * r['warm_solve_s']:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=ROOT / "models" / "default_knee.toml", help="model TOML (default: the default model)")
    ap.add_argument("--edges", type=float, nargs="+", default=[1.0, 1.2, 1.4, 1.7, 2.0], help="edge lengths, mm (0.3-5)")
    ap.add_argument("--repeat", type=int, default=5, help="stiffness-simulation runs per edge for the median (default 5)")
    args = ap.parse_args(argv)
    if not args.model.is_file():
        print(f"mesh_resolution: --model {args.model}: no such file", file=sys.stderr)
        return 2
    if args.repeat < 1:
        print(f"mesh_resolution: --repeat {args.repeat}: must be >= 1", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="mesh_resolution_") as tmp:
        try:
            copies = [meshed_copy(args.model, e, Path(tmp)) for e in args.edges]
        except ValueError as exc:
            print(f"mesh_resolution: {exc}", file=sys.stderr)
            return 2
        results = []
        for e, p in zip(args.edges, copies):
            print(f"mesh_resolution: {e:g} mm ...", file=sys.stderr, flush=True)
            results.append(measure(p, args.repeat))
    print(table(args.edges, results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
