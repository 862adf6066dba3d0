"""Restraint curves of the knee under axial compression: IE torque-rotation and AP force-translation.

For each model file, flexion angle (deg) and compressive load (N along the tibial +y at the tibia origin, tibia
frame, as the gait's inverse-dynamics load in stance), sweep an axial moment (N.m about tibial +y, + internal) and,
separately, an anterior-posterior force (N along tibial +x, + anterior drawer of the tibia) through the equilibrium,
warm-starting each point from its neighbour on a path that starts at zero. Prints the IE secant stiffness
2 M / (IR(+M) - IR(-M)) (N.m/deg) and the AP secant stiffness 2 F / (AP(+F) - AP(-F)) (N/mm), and writes the curves
(CSV) and one PNG per model into --out (never into the repository).

    python tools/restraint_curves.py --out /tmp/restraint [--model models/X.toml ...] [--angles 0 30 60]
                                     [--loads 0 500 1000 2000] [--moment 5] [--ap-force 100] [--points 5]
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from knee_fmu.model.loader import load_model  # noqa: E402
from knee_fmu.solve.equilibrium import EquilibriumError, TibiaLoad, solve  # noqa: E402

DEFAULT_MODELS = ("default", "planes", "surface", "surface_rims", "surface_rims_tight", "meniscus", "meniscus_mobile", "calibrated", "hand_tuned",
                  "seed_planes")
IR, ANTERIOR = 2, 3          # indices of internal_rotation (rad) and anterior (m) in the coordinates


def sweep(model, flexion, compression, kind, amplitude, points=5, start=None):
    """One restraint curve at a flexion (rad) and compression (N).

    kind 'ie': axial moment (N.m, + internal) from -amplitude to +amplitude; returns (moments, IR in deg).
    kind 'ap': anterior force on the tibia (N); returns (forces, anterior translation in mm).
    Each half of the sweep walks out from zero, warm-started from the previous point. A point that does not
    converge ends its half (NaN beyond it) and is counted in the returned number of failures.
    """
    levels = np.linspace(0.0, amplitude, points + 1)
    base = solve(model, flexion, load=TibiaLoad(force=(0.0, compression, 0.0)), warm_start=start)
    out = {0.0: base.q}
    failures = 0
    for sign in (-1.0, 1.0):
        q = base.q
        for level in levels[1:]:
            value = sign * level
            load = (TibiaLoad(force=(0.0, compression, 0.0), moment=(0.0, value, 0.0)) if kind == "ie"
                    else TibiaLoad(force=(value, compression, 0.0)))
            try:
                q = solve(model, flexion, load=load, warm_start=q).q
            except EquilibriumError:
                failures += 1
                break
            out[value] = q
    x = np.concatenate([-levels[:0:-1], levels])
    col, scale = (IR, np.degrees(1.0)) if kind == "ie" else (ANTERIOR, 1e3)
    y = np.array([out[v][col] * scale if v in out else np.nan for v in x])
    return x, y, failures, base


def secant(x, y, reduced=False):
    """Secant stiffness between the end points of a symmetric sweep (x units per y unit); NaN if an end is missing.

    With reduced=True, between the outermost pair of points that both converged instead, returned with that
    pair's amplitude: (stiffness, amplitude), NaN and 0 when only the middle point is there."""
    if not reduced:
        return float((x[-1] - x[0]) / (y[-1] - y[0])) if np.isfinite(y[0]) and np.isfinite(y[-1]) else float("nan")
    mid = len(x) // 2
    for k in range(mid, 0, -1):
        if np.isfinite(y[mid - k]) and np.isfinite(y[mid + k]):
            return float((x[mid + k] - x[mid - k]) / (y[mid + k] - y[mid - k])), float(x[mid + k])
    return float("nan"), 0.0


def model_curves(model, angles_deg, loads_n, moment, ap_force, points):
    """Rows (angle deg, load N, kind, x (N.m or N), y (deg or mm), secant, failures) for one model."""
    rows = []
    for angle in angles_deg:
        flex = np.radians(angle)
        start = solve(model, flex)
        for fy in loads_n:
            for kind, amp in (("ie", moment), ("ap", ap_force)):
                try:
                    x, y, fails, base = sweep(model, flex, fy, kind, amp, points, start=start)
                except EquilibriumError:
                    x = np.linspace(-amp, amp, 2 * points + 1)
                    rows.append((angle, fy, kind, x, np.full_like(x, np.nan), float("nan"), len(x)))
                    continue
                rows.append((angle, fy, kind, x, y, secant(x, y, reduced=True)[0], fails))
    return rows


def literature_bands(kind, angle):
    """Unloaded laxity ranges of the validation battery (knee_fmu/core/literature.py, the seed paper's cadaver ranges) at
    this flexion: [(load, lo, hi)] as displacement from neutral, deg for 'ie' at +/-5 N.m, mm for 'ap' at +/-100 N."""
    from knee_fmu.core.literature import LAXITY_TARGETS

    cases = (("internal_5Nm", 5.0, 1.0), ("external_5Nm", -5.0, -1.0)) if kind == "ie" else \
        (("anterior_100N", 100.0, 1.0), ("posterior_100N", -100.0, -1.0))
    out = []
    for case, load, sign in cases:
        by_angle = LAXITY_TARGETS[case][1]
        if int(angle) in by_angle and angle == int(angle):
            lo, hi, _ = by_angle[int(angle)]
            out.append((load, sign * lo, sign * hi))
    return out


def plot(name, rows, angles_deg, loads_n, path):
    """One PNG: IE (top) and AP (bottom) curves per flexion angle, displacement from the zero-load point of each
    compression, with the unloaded literature laxity ranges as bars where the battery has them."""
    from knee_fmu.report.plotting import pyplot, save

    plt = pyplot()
    fig, axes = plt.subplots(2, len(angles_deg), figsize=(4.2 * len(angles_deg), 7.0), squeeze=False)
    colours = plt.cm.viridis(np.linspace(0.0, 0.85, len(loads_n)))
    for angle, fy, kind, x, y, k, _ in rows:
        ax = axes[0 if kind == "ie" else 1, angles_deg.index(angle)]
        c = colours[loads_n.index(fy)]
        unit = "N.m/deg" if kind == "ie" else "N/mm"
        ax.plot(y - y[len(y) // 2], x, "o-", ms=3, color=c, label=f"{fy:g} N (k {k:.2f} {unit})")
    for j, angle in enumerate(angles_deg):
        for i, kind in enumerate(("ie", "ap")):
            for n, (load, lo, hi) in enumerate(literature_bands(kind, angle)):
                axes[i, j].plot([lo, hi], [load, load], "-", color="tab:red", lw=4, alpha=0.5,
                                label="unloaded cadaver range (battery)" if n == 0 else None)
        axes[0, j].set_title(f"{name}: {angle:g} deg flexion")
        axes[0, j].set_xlabel("internal rotation from the zero-moment state (deg)")
        axes[0, j].set_ylabel("axial moment (N.m, + internal)")
        axes[1, j].set_xlabel("tibial AP translation from zero force (mm, + anterior)")
        axes[1, j].set_ylabel("anterior force (N)")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, title="compression", title_fontsize=7)
    fig.tight_layout()
    save(fig, path)


def model_path(name):
    p = Path(name)
    return p if p.suffix == ".toml" else ROOT / "models" / f"{name}_knee.toml"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="folder for restraint_curves.csv and the PNGs (created; files in it replaced)")
    ap.add_argument("--model", nargs="+", default=list(DEFAULT_MODELS), help="model files or names (default: models/*_knee.toml)")
    ap.add_argument("--angles", nargs="+", type=float, default=[0.0, 30.0, 60.0], help="flexion (deg)")
    ap.add_argument("--loads", nargs="+", type=float, default=[0.0, 500.0, 1000.0, 2000.0], help="compression (N)")
    ap.add_argument("--moment", type=float, default=5.0, help="IE sweep amplitude (N.m, > 0)")
    ap.add_argument("--ap-force", type=float, default=100.0, help="AP sweep amplitude (N, > 0)")
    ap.add_argument("--points", type=int, default=5, help="points on each half of a sweep (>= 1)")
    a = ap.parse_args(argv)
    for field, value, lo in (("--moment", a.moment, 0.0), ("--ap-force", a.ap_force, 0.0), ("--points", a.points, 0)):
        if not value > lo:
            ap.error(f"{field} = {value}: must be > {lo:g}")
    if any(v < 0 for v in a.loads):
        ap.error(f"--loads = {a.loads}: compression must be >= 0 N")
    paths = [model_path(m) for m in a.model]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        ap.error(f"--model: no such file {', '.join(missing)}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    table = []
    with open(out / "restraint_curves.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["model", "flexion_deg", "compression_N", "kind", "load", "displacement", "unit_load", "unit_displacement"])
        for path in paths:
            name = path.stem.removesuffix("_knee")
            rows = model_curves(load_model(path), a.angles, a.loads, a.moment, a.ap_force, a.points)
            for angle, fy, kind, x, y, k, fails in rows:
                units = ("N.m", "deg") if kind == "ie" else ("N", "mm")
                for xi, yi in zip(x, y):
                    w.writerow([name, angle, fy, kind, f"{xi:.6g}", f"{yi:.6g}", *units])
                table.append((name, angle, fy, kind, k, fails))
            plot(name, rows, a.angles, a.loads, out / f"restraint_{name}.png")
            fh.flush()
            print(f"# {name}: done", flush=True)
    print(f"\nSecant stiffness over +/-{a.moment:g} N.m (IE, N.m/deg) and +/-{a.ap_force:g} N (AP, N/mm); '*' = a sweep point failed,"
          " the secant then over the largest symmetric range that converged (the CSV has the points)")
    print(f"{'model':16s} {'flex':>5s} " + " ".join(f"{'IE@' + format(f, 'g'):>9s}" for f in a.loads)
          + " " + " ".join(f"{'AP@' + format(f, 'g'):>9s}" for f in a.loads))
    names = list(dict.fromkeys(r[0] for r in table))
    for name in names:
        for angle in a.angles:
            cells = []
            for kind in ("ie", "ap"):
                for fy in a.loads:
                    k, fails = next((r[4], r[5]) for r in table if r[:4] == (name, angle, fy, kind))
                    cells.append(f"{k:8.2f}{'*' if fails else ' '}")
            print(f"{name:16s} {angle:5.0f} " + " ".join(cells))
    print(f"\nwrote {out / 'restraint_curves.csv'} and restraint_<model>.png")


if __name__ == "__main__":
    main()
