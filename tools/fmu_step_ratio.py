"""FMU step of KneeModel.fmu with one model file against another: medians of alternated runs, and their ratio.

    python tools/fmu_step_ratio.py                                   # build dist, models/planes_knee.toml vs models/surface_knee.toml
    python tools/fmu_step_ratio.py --fmu dist/KneeModel.fmu --runs 8 --model models/surface_knee.toml

Each run is a fresh process (one FMU instance, as a host has it; no other model's arrays in its caches) that steps
the FMU over knee_fmu.fmu.bench_fmu's sweep (setReal of flexion and quadriceps force, doStep of 1 ms, getReal of every
Real output: what bench_fmu's ``fmu_do_step`` times) ``--passes`` times and prints the median seconds per step. The
runs alternate between the reference (``--reference``, default: models/planes_knee.toml) and ``--model``, so load
from other processes on the machine falls on both alike; printed: every run's median, the median of each side's
runs, their ratio and, as the noise, the ratio of every adjacent pair of runs (lowest, median, highest).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_RUN = r"""
import json, statistics, sys, tempfile, time
from pathlib import Path
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from knee_fmu.fmu.bench_fmu import STEP, _sweep

fmu_file, model_file, n_steps, passes = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
with tempfile.TemporaryDirectory(prefix="fmu_step_ratio_") as tmp:
    md = read_model_description(fmu_file)
    unzipdir = extract(fmu_file, unzipdir=str(Path(tmp) / "u"))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    out_vrs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    in_vrs = [vr["knee.flexion"], vr["quadriceps.force"]]
    sweep = list(_sweep(n_steps))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="ratio")
    fmu.instantiate(loggingOn=False)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    if model_file:
        fmu.setString([vr["model_file"]], [model_file])
    fmu.setReal(in_vrs, [sweep[0][0], 100.0])
    fmu.exitInitializationMode()
    times, t, k = [], 0.0, 0
    for p in range(passes + 1):
        for flexion, quad in sweep:
            t0 = time.perf_counter()
            fmu.setReal(in_vrs, [flexion, quad])
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
            fmu.getReal(out_vrs)
            if p > 0:            # the first pass warms up (first steps, continuation from the start)
                times.append(time.perf_counter() - t0)
            k += 1
            t = k * STEP
    fmu.terminate()
    fmu.freeInstance()
print(json.dumps({"median": statistics.median(times), "steps": len(times)}))
"""


def run_once(fmu_file, model_file, n_steps, passes):
    """Median seconds per FMU step in one fresh process."""
    proc = subprocess.run([sys.executable, "-c", _RUN, str(fmu_file), model_file, str(n_steps), str(passes)],
                          capture_output=True, text=True, cwd=str(ROOT))
    if proc.returncode != 0:
        raise RuntimeError(f"FMU run with model_file = {model_file!r} failed (exit status {proc.returncode}): {proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])["median"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmu", help="KneeModel.fmu (default: build one into a temporary folder)")
    ap.add_argument("--model", default="models/surface_knee.toml", help="model file measured (default: %(default)s)")
    ap.add_argument("--reference", default="models/planes_knee.toml",
                    help="reference model file (default: %(default)s, the planes issue 9 compares the surface with; '' = the FMU's default model)")
    ap.add_argument("--runs", type=int, default=6, help="runs per side, alternated (default: %(default)s)")
    ap.add_argument("--steps", type=int, default=300, help="steps of the sweep (default: %(default)s)")
    ap.add_argument("--passes", type=int, default=3, help="timed passes over the sweep per run (default: %(default)s)")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    args = ap.parse_args(argv)
    for label, n in (("--runs", args.runs), ("--steps", args.steps), ("--passes", args.passes)):
        if n < 1:
            ap.error(f"{label} = {n}: must be >= 1")
    paths = [str(Path(p).resolve()) if p else "" for p in (args.reference, args.model)]
    for p in paths:
        if p and not Path(p).is_file():
            ap.error(f"model file {p!r} does not exist")
    with tempfile.TemporaryDirectory(prefix="fmu_step_ratio_build_") as tmp:
        fmu_file = args.fmu
        if fmu_file is None:
            subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--only", "KneeModel", "--out", tmp], check=True,
                           capture_output=True, text=True)
            fmu_file = str(Path(tmp) / "KneeModel.fmu")
        ref, new = [], []
        for _ in range(args.runs):
            ref.append(run_once(fmu_file, paths[0], args.steps, args.passes))
            new.append(run_once(fmu_file, paths[1], args.steps, args.passes))
    pairs = sorted(b / a for a, b in zip(ref, new))
    out = {"reference": args.reference or "(default model)", "model": args.model,
           "reference_step": statistics.median(ref), "model_step": statistics.median(new),
           "ratio": statistics.median(new) / statistics.median(ref),
           "pair_ratio_low": pairs[0], "pair_ratio_median": statistics.median(pairs), "pair_ratio_high": pairs[-1],
           "reference_runs": ref, "model_runs": new}
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print("run medians (us):")
    for a, b in zip(ref, new):
        print(f"  reference {a * 1e6:7.1f}   model {b * 1e6:7.1f}   ratio {b / a:.3f}")
    print(f"median FMU step: reference {out['reference_step'] * 1e6:.1f} us, {args.model} {out['model_step'] * 1e6:.1f} us, "
          f"ratio {out['ratio']:.3f} (pair ratios {pairs[0]:.3f} .. {pairs[-1]:.3f}, median {out['pair_ratio_median']:.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
