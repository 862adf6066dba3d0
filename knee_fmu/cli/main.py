"""Command line: ``knee-fmu validate | bench | solve`` and the studies (thin adapter over the Python API).

Purposeful errors (:class:`~knee_fmu.core.errors.KneeFmuError` and its subclasses, a model file the
loader refuses, a missing file, a solve that does not converge) print ``knee-fmu: error: <message>``
and exit with status 2, without a traceback. Options are checked, in the units the user typed, and
output folders are checked to be writable before any work starts. Nothing is written outside the
folders and files named on the command line. ``validate`` (and the studies) write into a temporary folder
beside ``--out`` that replaces it only on success, and refuse an ``--out`` holding another run's results
unless ``--overwrite`` (:mod:`knee_fmu.cli.outdir`). The first command of an install says when the kernels compile.
The mechanics are imported by the commands that use
them, so ``--help`` does not compile anything.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..core.constants import __version__
from ..core.errors import InputError
from .common import check_in_file, check_out_dir, check_out_file, check_staged_out_dir, int_at_least, run_command, user_errors  # noqa: F401

ROOT = Path(__file__).resolve().parents[2]   # the checkout holding knee_fmu/ (dist/ of a source checkout)
RAD_COORDINATES = ("flexion", "adduction", "internal_rotation")      # printed in deg; the others in mm


def _progress(total, desc):
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="solve", file=sys.stderr)
    return bar


# ---------------------------------------------------------------------------
# commands

#: models reported beside the bundled default by ``knee-fmu validate`` (unless --no-compare)
DEFAULT_COMPARE = ("planes_knee.toml", "seed_planes_knee.toml", "surface_knee.toml")


def _compare_paths(args, model):
    """Model files ``validate`` reports beside ``model``: --compare, else DEFAULT_COMPARE for the bundled default."""
    if args.no_compare:
        return []
    if args.compare:
        paths = list(args.compare)
    elif args.model is None and args.femur_surface is None:
        folder = Path(str(model.source)).parent
        paths = [str(folder / name) for name in DEFAULT_COMPARE if (folder / name).is_file()]
    else:
        paths = []
    own = Path(str(model.source)).resolve()
    return [p for p in paths if Path(p).resolve() != own]


def _abs(path):
    return None if path is None else str(Path(path).resolve())


def validate_run_key(args) -> dict:
    """The options that decide ``validate``'s results (an --out holding another key is another run's)."""
    return {"model": _abs(args.model), "femur_surface": _abs(args.femur_surface),
            "compare": None if args.compare is None else [_abs(p) for p in args.compare], "no_compare": bool(args.no_compare)}


#: s: a first solve slower than this is compiling kernels (from the cache it takes well under a second)
COMPILE_NOTICE_S = 3.0


def kernel_stage(models, label="knee-fmu"):
    """Load or compile the numba kernels before any progress bar starts: one solve per model, said on stderr.

    Announced at once when the cache holds none of this tree's kernels, else after :data:`COMPILE_NOTICE_S` seconds
    (a partly filled cache). Returns the seconds it took (about a minute when the kernels compile).
    """
    import threading

    from ..core.jit import kernels_cached
    from ..solve.equilibrium import solve_equilibrium

    said = threading.Event()

    def announce(partly=False):
        said.set()
        print(f"{label}: compiling kernels once for this install, about a minute on an idle machine (cached for later runs)"
              + (" [some were cached]" if partly else "") + "...", file=sys.stderr, flush=True)

    if not kernels_cached():
        announce()
        timer = None
    else:
        timer = threading.Timer(COMPILE_NOTICE_S, announce, kwargs={"partly": True})
        timer.daemon = True
        timer.start()
    t = time.perf_counter()
    try:
        for m in models:
            solve_equilibrium(m, 0.0)
    finally:
        if timer is not None:
            timer.cancel()
    dt = time.perf_counter() - t
    if said.is_set():
        print(f"{label}: kernels compiled in {dt:.0f} s", file=sys.stderr, flush=True)
    return dt


def cmd_validate(args):
    from ..model.loader import load_model
    from ..model.schema import check_battery_range
    from ..report.validation import stiffness_time, summary_lines, write_validation
    from ..solve.protocols import run_battery
    from .outdir import check_out, staged

    check_in_file(args.model, "--model", "model TOML")
    check_in_file(args.femur_surface, "--femur-surface", "STL file")
    for p in args.compare or ():
        check_in_file(p, "--compare", "model TOML")
    t_all = time.perf_counter()
    model = load_model(args.model, femur_surface=args.femur_surface)
    compare_paths = _compare_paths(args, model)
    others = [load_model(p) for p in compare_paths]
    for m in (model, *others):
        check_battery_range(m)
    key = validate_run_key(args)
    check_staged_out_dir(args.out)
    check_out(args.out, "validate", key, overwrite=args.overwrite, legacy_files=("validation.json",))
    compile_s = kernel_stage([model, *others])
    bar = _progress((101 + 42) * (1 + len(others)), "validation battery" + (f" (+ {len(others)} compared)" if others else ""))
    runs = []
    for m in [model, *others]:
        t = time.perf_counter()
        battery = run_battery(m, progress=lambda: bar.update(1))
        runs.append((m, battery, time.perf_counter() - t, stiffness_time(m)))
    bar.close()
    (model, battery, wall, stiff), compare = runs[0], runs[1:]
    with staged(args.out, "validate", key) as tmp:
        path = write_validation(model, battery, tmp, wall_s=wall, compare=compare, stiffness_s=stiff, compile_s=compile_s)
        doc = json.loads(path.read_text())
    inside = sum(r["inside"] for r in battery.rows)
    print(f"{inside} of {len(battery.rows)} rows inside the literature ranges; report in {args.out}/report.md")
    for line in summary_lines([doc["measures"], *doc["compare"]]):
        print(line)
    print(f"validate wall time {time.perf_counter() - t_all:.1f} s ({1 + len(compare)} models; kernels {compile_s:.1f} s, batteries "
          + ", ".join(f"{r[2]:.2f}" for r in runs) + " s)")
    return 0


def _bench_fmu_path(args):
    """The FMU the benchmark measures (None: build one), said on stderr; refuses to build one unasked."""
    if args.no_fmu:
        return None
    if args.fmu is not None:
        check_in_file(args.fmu, "--fmu", "FMU")
        print(f"knee-fmu bench: FMU benchmarks on {args.fmu}", file=sys.stderr)
        return args.fmu
    if args.build_fmu:
        print("knee-fmu bench: building a fresh KneeModel.fmu into a temporary folder for the FMU benchmarks "
              "(knee_fmu.fmu.build, as build_fmu.py --only KneeModel; about a minute)", file=sys.stderr)
        return None
    for candidate in (Path("dist") / "KneeModel.fmu", ROOT / "dist" / "KneeModel.fmu"):
        if candidate.is_file():
            stamp = time.strftime("%Y-%m-%d %H:%M", time.localtime(candidate.stat().st_mtime))
            print(f"knee-fmu bench: FMU benchmarks on {candidate} (built {stamp}); --fmu PATH for another, --no-fmu to skip",
                  file=sys.stderr)
            return str(candidate)
    raise InputError("bench: no FMU to benchmark (dist/KneeModel.fmu does not exist): run `python build_fmu.py`, "
                     "or give --fmu PATH, --build-fmu (build one into a temporary folder) or --no-fmu (skip the FMU benchmarks)")


def bench_line(name, value):
    """One line of `knee-fmu bench`'s table: ratios and fractions as plain numbers (x), start-up times in seconds,
    other float medians (seconds) in microseconds, counts and flags as they are."""
    if isinstance(value, bool) or not isinstance(value, (float, list)):
        return f"{name:24s} {value}"
    if name.startswith("ratio_") or name.endswith("_fraction"):
        return f"{name:24s} {value:12.2f} x"
    if name.startswith("fmu_start_"):
        if isinstance(value, list):
            return f"{name:24s} " + ", ".join(f"{v:.3f}" for v in value) + " s"
        return f"{name:24s} {value:12.3f} s"
    if isinstance(value, list):
        return f"{name:24s} {value}"
    return f"{name:24s} {value * 1e6:12.1f} us"


def cmd_bench(args):
    from ..model.loader import load_model
    from ..studies.bench_model import explain_negative, run_benchmarks

    check_in_file(args.model, "--model", "model TOML")
    fmu_path = _bench_fmu_path(args)
    model = load_model(args.model)
    if args.model is not None and fmu_path is not None:
        print(f"knee-fmu: note: the fmu_* rows step the FMU's bundled default model, not {args.model}; "
              "tools/fmu_step_ratio.py --model FILE times the FMU step with a model file", file=sys.stderr)
    kernel_stage([model], label="knee-fmu bench")
    t0 = time.perf_counter()

    def stage(name):
        print(f"knee-fmu bench: [{time.perf_counter() - t0:5.0f} s] {name}", file=sys.stderr, flush=True)

    result = explain_negative(run_benchmarks(model, repeat=args.repeat, include_fmu=not args.no_fmu, fmu_path=fmu_path,
                                             progress=stage))
    stage("done")
    if args.json:
        print(json.dumps(result))
    else:
        notes = result.pop("notes", {})
        for k, v in result.items():
            print(bench_line(k, v))
        for k, text in notes.items():
            print(f"note: {k}: {text}")
    return 0


def _clean(value, digits=6):
    """Round for printing; -0.0 -> 0.0, NaN/inf -> None (JSON null)."""
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_clean(v, digits) for v in value]
    value = float(value)
    if not math.isfinite(value):
        return None
    return round(value, digits) + 0.0      # + 0.0 turns -0.0 into 0.0


def solve_report(model, res) -> dict:
    """The ``solve`` output: every name carries its unit; strains in percent; CoP in mm, tibia frame."""
    out = {}
    for name, v in res.coordinates.items():
        out[f"{name}_deg" if name in RAD_COORDINATES else f"{name}_mm"] = _clean(np.degrees(v) if name in RAD_COORDINATES else 1e3 * v)
    out["quadriceps_force_N"] = _clean(res.quadriceps_force)
    for n, f, e in zip(model.ligament_names, res.ligament_force, res.ligament_strain):
        out[f"{n}_force_N"] = _clean(f)
        out[f"{n}_strain_percent"] = _clean(100.0 * e)
    out["patellar_tendon_force_N"] = _clean(res.patellar_tendon_force)
    for side, c in res.contact.items():
        out[f"contact_{side}_force_N"] = _clean(c.force)
        out[f"contact_{side}_meniscus_force_N"] = _clean(c.meniscus_force)
        out[f"contact_{side}_cop_tibia_mm"] = _clean(1e3 * np.asarray(c.cop, float))
        out[f"contact_{side}_area_mm2"] = _clean(1e6 * c.area)
        out[f"contact_{side}_peak_pressure_MPa"] = _clean(1e-6 * c.peak_pressure)
    out["flexion_moment_Nm"] = _clean(res.flexion_moment)
    out["extensor_moment_arm_mm"] = _clean(1e3 * res.extensor_moment_arm)
    out["solver_status"] = "converged" if res.converged else "not converged"
    out["converged"] = bool(res.converged)
    out["iterations"] = int(res.iterations)
    out["residual_max_N_or_Nm"] = _clean(res.residual, 9)
    return out


def check_solve_options(model, args):
    """InputError in the units of the options (deg, N, N.m) before any solve."""
    lo, hi = (float(np.degrees(v)) for v in model.flexion_range)
    if not math.isfinite(args.flexion_deg) or not (lo - 1e-9 <= args.flexion_deg <= hi + 1e-9):
        raise InputError(f"--flexion-deg {args.flexion_deg:g}: must be in [{lo:g}, {hi:g}] deg (the model's flexion range)")
    if args.quadriceps is not None and not (math.isfinite(args.quadriceps) and args.quadriceps >= 0):
        raise InputError(f"--quadriceps {args.quadriceps:g}: must be a finite force >= 0 N")
    for option, vec, unit in (("--force", args.force, "N"), ("--moment", args.moment, "N.m")):
        if not all(math.isfinite(v) for v in vec):
            raise InputError(f"{option} {' '.join(f'{v:g}' for v in vec)}: must be 3 finite numbers ({unit})")


def cmd_solve(args):
    from ..model.loader import load_model
    from ..solve.equilibrium import TibiaLoad, solve_equilibrium

    check_in_file(args.model, "--model", "model TOML")
    model = load_model(args.model)
    check_solve_options(model, args)
    res = solve_equilibrium(model, np.radians(args.flexion_deg), args.quadriceps,
                            load=TibiaLoad(tuple(args.force), tuple(args.moment)))
    print(json.dumps(solve_report(model, res), indent=1))
    return 0


def cmd_export_osim(args):
    from ..interop.opensim_export import export_osim, import_opensim, output_files
    from ..model.loader import load_model

    import_opensim().Logger.removeFileSink()   # OpenSim would otherwise leave opensim.log in the working directory
    model = load_model(args.model, femur_surface=args.femur_surface)
    path = export_osim(model, args.out, flexion=math.radians(args.flexion_deg), overwrite=args.overwrite)
    print(f"wrote {path} (meshes {', '.join(p.name for p in output_files(model, path)[1:])} beside it)")
    if model.meniscus != "none":
        print(f"note: {Path(model.source).name} has meniscal rims (meniscus.kind = {model.meniscus!r}); the .osim writes them as "
              "rim meshes in elastic foundations, OpenSim's nearest equivalent of the rim law (its force differs from the "
              "project's by the rim's local |grad d|^2, so the exported knee rests hundredths of a degree and of a millimetre "
              "away from the project's equilibrium)"
              + ("; the mobile menisci slide on their seats, held by their horn law (ExpressionBasedBushingForce)"
                 if model.meniscus == "mobile" else "")
              + "; docs/opensim_export.md gives the measured differences", file=sys.stderr)
    return 0


def build_parser():
    p = argparse.ArgumentParser(prog="knee-fmu", description="discrete-element knee model: validation, benchmarks, solves, studies")
    p.add_argument("--version", action="version", version=f"knee-fmu {__version__}", help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True)
    v = sub.add_parser("validate", help="run the seed's validation battery and write the report")
    v.add_argument("--out", default="validation_out", help="output folder (default validation_out)")
    v.add_argument("--model", default=None, help="model TOML (default: bundled models/default_knee.toml)")
    v.add_argument("--femur-surface", default=None, help="STL replacing the model's femoral surface")
    v.add_argument("--compare", action="append", default=None, metavar="MODEL",
                   help="model TOML run through the same battery and reported side by side (repeatable; default for the "
                        "bundled model: models/" + " and models/".join(DEFAULT_COMPARE) + ")")
    v.add_argument("--no-compare", action="store_true", help="report the model alone")
    v.add_argument("--overwrite", action="store_true", help="replace an --out folder holding another run's results "
                                                           "(the old folder is kept until this run succeeds)")
    v.set_defaults(func=cmd_validate)
    b = sub.add_parser("bench", help="benchmark medians (Python API, and the FMU: dist/KneeModel.fmu or --fmu)")
    b.add_argument("--json", action="store_true", help="print one JSON object of medians in seconds")
    b.add_argument("--repeat", type=int_at_least(1), default=20, help="timed repeats per benchmark (>= 1, default 20)")
    b.add_argument("--fmu", default=None, help="KneeModel.fmu to benchmark (default dist/KneeModel.fmu, which must exist)")
    b.add_argument("--build-fmu", action="store_true", help="build a fresh KneeModel.fmu into a temporary folder and benchmark it")
    b.add_argument("--no-fmu", action="store_true", help="skip the FMU benchmarks")
    b.add_argument("--model", default=None, help="model TOML (default: bundled models/default_knee.toml)")
    b.set_defaults(func=cmd_bench)
    s = sub.add_parser("solve", help="one equilibrium; prints coordinates, forces, strains, contact and solver status as JSON "
                                     "(names carry their units)")
    s.add_argument("--flexion-deg", type=float, default=30.0, help="prescribed knee flexion, deg (default 30; within the model's range)")
    s.add_argument("--quadriceps", type=float, default=None, help="vastii force, N (default: model tone)")
    s.add_argument("--force", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("FX", "FY", "FZ"),
                   help="tibia load force at the tibia origin, N, tibia frame (x anterior, y superior, z lateral)")
    s.add_argument("--moment", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("MX", "MY", "MZ"),
                   help="tibia load moment about the tibia origin, N.m, tibia frame")
    s.add_argument("--model", default=None, help="model TOML (default: bundled models/default_knee.toml)")
    s.set_defaults(func=cmd_solve)
    x = sub.add_parser("export-osim", help="write the knee as an OpenSim 4.x model (.osim and contact meshes); needs knee_fmu[opensim]")
    x.add_argument("--out", default="knee.osim", help="output .osim file; meshes are written beside it (default knee.osim)")
    x.add_argument("--model", default=None, help="model TOML (default: bundled)")
    x.add_argument("--femur-surface", default=None, help="STL replacing the model's femoral surface")
    x.add_argument("--flexion-deg", type=float, default=0.0,
                   help="locked knee flexion of the default state, deg (default 0; the rims are placed for it)")
    x.add_argument("--overwrite", action="store_true", help="replace existing output files (refused otherwise)")
    x.set_defaults(func=cmd_export_osim)
    from .studies import add_study_commands

    add_study_commands(sub)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    return run_command(args)


if __name__ == "__main__":
    sys.exit(main())
