"""One Markdown table of gait runs' stance restraint figures, read from each run's summary.json (cosim_examples/gait_cycle.py).

Per run folder: whether the cycle completed, the discarded (halved) steps, the stance internal-rotation range (deg), the
RMS difference and mean offset from the trial's knee_rot_r over stance (deg), the model's anterior-translation range in
stance (mm), the medial share of the stance contact impulse, model and (for runs with --measured-contact) measured, and
where the knee pivots in stance (the average centre of axial rotation, + lateral, and the share of medial instantaneous
centres: knee_fmu.report.rotation_centre).
Nothing is computed here that the run did not write; a figure the run has not got is shown as a dash.

    python tools/gait_restraint_table.py RUN [RUN ...] [--label NAME ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

KEYS = ("completed", "discarded steps", "stance IR range (deg)", "RMS to knee_rot_r (deg)", "offset to knee_rot_r (deg)",
        "stance AP range (mm)", "medial share, model / measured", "pivot: average centre, lateral (mm)",
        "pivot: medial instantaneous share")


def figures(summary: dict) -> dict:
    """The table's figures of one run's summary.json (None where the run has not got one)."""
    coords = summary.get("kinematics_vs_trial", {}).get("coordinates", {})
    rot, tx = coords.get("knee_rot_r", {}), coords.get("knee_tx_r", {})
    share = summary.get("measured_contact", {}).get("stance_medial_share", {})
    pivot = summary.get("stance_rotation_centre", {}).get("model") or {}
    return {
        "completed": summary.get("completed"),
        "discarded steps": summary.get("discarded_steps"),
        "stance IR range (deg)": summary.get("stance_internal_rotation_range_deg"),
        "RMS to knee_rot_r (deg)": rot.get("rms_difference"),
        "offset to knee_rot_r (deg)": rot.get("mean_offset"),
        "stance AP range (mm)": tx.get("model_range", summary.get("stance_kinematics", {}).get("quantities", {})
                                       .get("anterior_translation", {}).get("model_range")),
        "medial share, model / measured": ((share["model"], share["measured"]) if "model" in share else
                                           (summary["stance_medial_share"], None) if summary.get("stance_medial_share") is not None
                                           else None),
        "pivot: average centre, lateral (mm)": pivot.get("average_lateral_mm"),
        "pivot: medial instantaneous share": ((pivot["instantaneous_medial_share"],)
                                              if pivot.get("instantaneous_medial_share") is not None else None),
    }


def cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, tuple):
        return " / ".join("-" if v is None else f"{v:.2f}" for v in value)
    return f"{value:.1f}" if isinstance(value, float) else str(value)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="gait run folders (each with summary.json)")
    ap.add_argument("--label", nargs="+", default=None, help="a column name per run (default: the folder names)")
    a = ap.parse_args(argv)
    if a.label is not None and len(a.label) != len(a.runs):
        ap.error(f"--label: {len(a.label)} names for {len(a.runs)} runs")
    cols = []
    for run in a.runs:
        path = Path(run) / "summary.json"
        if not path.is_file():
            ap.error(f"{run}: no summary.json (not a gait run's folder)")
        cols.append(figures(json.loads(path.read_text())))
    labels = a.label or [Path(r).name for r in a.runs]
    print("| figure | " + " | ".join(labels) + " |")
    print("|---|" + "---|" * len(labels))
    for key in KEYS:
        print(f"| {key} | " + " | ".join(cell(c[key]) for c in cols) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
