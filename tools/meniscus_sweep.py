"""Grid sweep of [meniscus] numbers on a model file: one line per variant with the rows inside, the constraint checks, the
drawer and 0-deg rotation rows, and the gait-load internal-rotation span (studies.calibration.gait_rotation_check).

    python tools/meniscus_sweep.py models/meniscus_knee.toml "medial.height=0.003,0.006" "stiffness=1e10,3e10" ...

Each argument is key=v1,v2,... (keys as tools/meniscus_variants.py); the grid is their product (``+`` joins keys that vary
together: "medial.inner_radius+lateral.inner_radius=0.008,0.010")."""

from __future__ import annotations

import argparse
import itertools
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from meniscus_variants import variant_text  # noqa: E402

from knee_fmu.model.loader import load_model  # noqa: E402
from knee_fmu.solve.protocols import run_battery  # noqa: E402
from knee_fmu.studies.calibration import constraint_checks, gait_rotation_check  # noqa: E402

SHOW = (("anterior_100N", (0, 15, 30, 45, 60, 75, 90)), ("posterior_100N", (0, 15, 30)), ("internal_5Nm", (0, 90)),
        ("external_5Nm", (0, 30, 60, 90)))


def evaluate(path):
    model = load_model(path)
    battery = run_battery(model)
    rows = {(r["case"], None if r["angle_deg"] is None else round(r["angle_deg"])): r for r in battery.rows}
    inside = sum(r["inside"] for r in battery.rows)
    checks = constraint_checks(model, battery)
    fails = [c["name"][:18] for c in checks if not c["passed"]]
    ser = battery.passive.series(model)
    ir = dict(zip(ser["flexion_deg"], ser["internal_rotation_deg"]))
    gait = gait_rotation_check(model, 12.0)
    shown = " ".join(f"{c[:3]}{a}={rows[(c, a)]['model']:.1f}{'' if rows[(c, a)]['inside'] else '*'}" for c, angs in SHOW for a in angs
                     if rows[(c, a)]["model"] is not None)
    return (f"rows {inside} fails {fails or '-'} IRchg {ir[100.0] - ir[0.0]:+.1f} gait {gait['value']:.1f} | {shown}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("base")
    ap.add_argument("grid", nargs="+")
    a = ap.parse_args(argv)
    base = Path(a.base).read_text()
    axes = []
    for g in a.grid:
        keys, values = g.split("=", 1)
        axes.append([(keys.split("+"), v) for v in values.split(",")])
    for combo in itertools.product(*axes):
        spec = " ".join(f"{k}={v}" for keys, v in combo for k in keys)
        with tempfile.NamedTemporaryFile("w", suffix=".toml", dir=Path(a.base).resolve().parent, delete=False) as f:
            f.write(variant_text(base, spec))
            tmp = Path(f.name)
        try:
            print(f"{spec}: {evaluate(tmp)}", flush=True)
        except Exception as exc:  # noqa: BLE001 - a sweep reports and goes on
            print(f"{spec}: failed {type(exc).__name__}: {str(exc)[:100]}", flush=True)
        finally:
            tmp.unlink()


if __name__ == "__main__":
    main()
