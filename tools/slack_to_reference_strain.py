"""Rewrite a model file's femur-tibia ``slack_length = X   # calibrated ...`` lines as ``reference_strain`` lines (the form the
calibration fits: e = L_ref / slack - 1, L_ref = the bundle's length with all coordinates zero), so that a calibrated model
can start another calibration. The same slack lengths to round-off (printed per bundle).

    python tools/slack_to_reference_strain.py models/default_knee.toml OUT.toml
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from knee_fmu.model.loader import load_model
from knee_fmu.solve.elements import reference_lengths


def convert(text, model):
    ref = reference_lengths(model)
    out, current = [], None
    for line in text.splitlines(keepends=True):
        m = re.match(r'^name = "([^"]+)"', line)
        if m:
            current = m.group(1)
        m = re.match(r"^slack_length = ([0-9.eE+-]+)\s*# calibrated.*$", line)
        if m and current in model.ligament_names:
            i = model.ligament_names.index(current)
            e = ref[i] / float(m.group(1)) - 1.0
            print(f"{current}: slack {float(m.group(1)):.6f} m -> reference_strain {100 * e:+.3f} %")
            line = f"reference_strain = {e:.6f}   # from slack_length = {m.group(1)} (tools/slack_to_reference_strain.py)\n"
        out.append(line)
    return "".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("out")
    a = ap.parse_args(argv)
    Path(a.out).write_text(convert(Path(a.model).read_text(), load_model(a.model)))


if __name__ == "__main__":
    main()
