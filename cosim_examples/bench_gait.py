#!/usr/bin/env python
"""Benchmark of the gait co-simulation: one whole gait cycle at 1 ms steps, without and with iteration.

    python cosim_examples/bench_gait.py --out DIR [--repeats 3] [--step 1e-3] [--fmu-dir dist]
                                        [--modes plain,iterate]

Runs the system of ``cosim_examples/gait_system.toml`` in this process: one
short warm-up run first (the first KneeModel instance in a process compiles
its kernels; that time is reported as ``warmup_init_s``), then ``--repeats``
whole cycles per mode.  Reports medians over the repeats: stepping wall time,
real-time factor (simulated / stepping wall), and the split of the stepping
time per communication step: each FMU's ``doStep``, each FMU's set/get of the
exchanged and recorded values (the FMI calls with the FMU's side of them),
get/set/free FMU state, and the master's own bookkeeping (the rest: recording,
finiteness checks, iteration logic).  Writes ``DIR/bench_gait.json`` and
``DIR/bench_gait.md``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

from knee_fmu import cosim  # noqa: E402

CYCLE_S = 1.0485  # s, the normative cycle
MODES = {"plain": {"iterate": False}, "iterate": {"iterate": True}}


def _system(system: Path, fmu_dir: Path | None, step: float, stop: float, **options):
    desc = cosim.load_system(system)
    if fmu_dir is not None:
        desc = replace(desc, fmus=tuple(replace(f, path=fmu_dir / f.path.name) for f in desc.fmus))
    return replace(desc, step=step, stop_time=desc.start_time + stop, **options)


def _split(result: cosim.CosimResult, fmus) -> dict:
    """Seconds per communication step of each activity (see module doc)."""
    n = max(result.steps, 1)
    t = result.timing
    out = {}
    for f in fmus:
        out[f"{f}.do_step"] = t.get(f"{f}.do_step", 0.0) / n
        out[f"{f}.set_get"] = (t.get(f"{f}.set", 0.0) + t.get(f"{f}.get", 0.0)) / n
    out["state"] = t.get("state", 0.0) / n
    out["master_rest"] = (result.wall_s - sum(t.values())) / n
    out["total"] = result.wall_s / n
    return out


def bench(system=HERE / "gait_system.toml", fmu_dir=None, step=1e-3, repeats=3, modes=("plain", "iterate"),
          cycles=1.0, progress=False) -> dict:
    """Run the benchmark; returns the report dict (also what bench_gait.json holds)."""
    fmu_dir = Path(fmu_dir).resolve() if fmu_dir else None
    warm = _system(system, fmu_dir, step, 5 * step)
    infos = cosim.validate_system(warm)
    t0 = time.perf_counter()
    first = cosim.run_system(warm, progress=False, infos=infos)
    if not first.completed:
        raise RuntimeError(f"warm-up run failed: {first.message}")
    report = {"step_s": step, "cycles": cycles, "repeats": repeats, "warmup_init_s": first.init_s,
              "warmup_total_s": time.perf_counter() - t0, "python": sys.version.split()[0],
              "machine": platform.machine(), "processor": platform.processor(), "modes": {}}
    fmus = [f.name for f in warm.fmus]
    for mode in modes:
        desc = _system(system, fmu_dir, step, cycles * CYCLE_S, **MODES[mode])
        runs = []
        for _ in range(repeats):
            res = cosim.run_system(desc, progress=progress, infos=infos)
            if not res.completed:
                raise RuntimeError(f"{mode} run failed: {res.message}")
            runs.append(res)
        splits = [_split(r, fmus) for r in runs]
        med = {k: statistics.median(s[k] for s in splits) for k in splits[0]}
        walls = [r.wall_s for r in runs]
        report["modes"][mode] = {
            "simulated_s": runs[0].simulated_s, "steps": runs[0].steps,
            "fmu_passes_per_step": runs[0].iterations / max(runs[0].steps, 1),
            "discarded_steps": runs[0].discarded_steps,
            "wall_s_median": statistics.median(walls), "wall_s_all": walls,
            "init_s_median": statistics.median(r.init_s for r in runs),
            "real_time_factor_median": runs[0].simulated_s / statistics.median(walls),
            "per_step_s_median": med,
        }
    return report


def to_markdown(report: dict) -> str:
    lines = ["# Gait co-simulation benchmark", "",
             f"One gait cycle ({CYCLE_S * report['cycles']:.4f} s simulated) at {report['step_s'] * 1e3:g} ms "
             f"communication steps; medians over {report['repeats']} runs in one process after a warm-up run "
             f"(whose initialization, {report['warmup_init_s']:.1f} s, compiled the knee's kernels). "
             f"Python {report['python']}, {report['machine']}.", "",
             "| mode | stepping wall (s) | real-time factor | FMU passes / step |", "|---|---|---|---|"]
    for mode, m in report["modes"].items():
        lines.append(f"| {mode} | {m['wall_s_median']:.3f} | {m['real_time_factor_median']:.2f} | "
                     f"{m['fmu_passes_per_step']:.2f} |")
    lines += ["", "Split of the stepping time per communication step (µs, medians):", ""]
    modes = list(report["modes"])
    keys = list(report["modes"][modes[0]]["per_step_s_median"])
    lines += ["| activity | " + " | ".join(modes) + " |", "|---|" + "---|" * len(modes)]
    labels = {"state": "get/set/free FMU state (all FMUs)",
              "master_rest": "master bookkeeping (recording, checks, iteration)", "total": "**total**"}
    for k in keys:
        label = labels.get(k, k.replace(".set_get", " set/get (FMI calls + FMU side)")
                           .replace(".do_step", " doStep"))
        cells = [f"{1e6 * report['modes'][m]['per_step_s_median'][k]:.0f}" for m in modes]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--step", type=float, default=1e-3, help="communication step, s")
    ap.add_argument("--cycles", type=float, default=1.0)
    ap.add_argument("--fmu-dir", default=None, help="directory holding the two FMUs (default dist/)")
    ap.add_argument("--system", default=str(HERE / "gait_system.toml"))
    ap.add_argument("--modes", default="plain,iterate", help="comma list of: " + ", ".join(MODES))
    args = ap.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in MODES]
    if bad or args.repeats < 1:
        ap.error(f"unknown modes {bad}; valid: {list(MODES)}" if bad else "--repeats must be >= 1")
    report = bench(Path(args.system), args.fmu_dir, args.step, args.repeats, modes, args.cycles)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_gait.json").write_text(json.dumps(report, indent=2))
    md = to_markdown(report)
    (out / "bench_gait.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
