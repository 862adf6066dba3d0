"""Battery, constraints and loaded internal-external stiffness of meniscal-rim variants of a model file (issue 9 item 4).

Each variant is the base model file with [meniscus] numbers replaced (``key=value`` pairs; ``medial.inner_radius=0.007``,
``lateral.slope_deg=30``, ``stiffness=2e9``, ``kind=none``; ligament reference strains as ``lig.NAME=0.05``; the vastii tone as
``tone=60``). Prints per variant: rows inside, the constraint checks, passive internal rotation every 10 deg, the rows
outside, the meniscal share of each compartment's force at 0 deg, and the IE stiffness under 1000 N compression at 0
and 15 deg. With ``--write FILE`` the (last) variant's model file is written there.

    python tools/meniscus_variants.py models/default_knee.toml "medial.inner_radius=0.007 lateral.inner_radius=0.008" ...
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ie_stiffness import ie_table  # noqa: E402

from knee_fmu.model.loader import load_model  # noqa: E402
from knee_fmu.solve.protocols import run_battery  # noqa: E402
from knee_fmu.studies.calibration import constraint_checks  # noqa: E402


def set_key(text, table, key, value):
    """The TOML text with ``key = value`` set in [table] (added at the table's end, or the table added)."""
    head = re.compile(r"^\[" + re.escape(table) + r"\]\s*$", re.M)
    m = head.search(text)
    if m is None:
        return text.rstrip("\n") + f"\n\n[{table}]\n{key} = {value}\n"
    nxt = re.compile(r"^\[", re.M).search(text, m.end())
    end = nxt.start() if nxt else len(text)
    body = text[m.end():end]
    line = re.compile(r"^" + re.escape(key) + r"\s*=.*$", re.M)
    body = line.sub(f"{key} = {value}", body, count=1) if line.search(body) else body.rstrip("\n") + f"\n{key} = {value}\n\n"
    return text[:m.end()] + body + text[end:]


def set_ligament(text, name, strain):
    """The TOML text with bundle ``name``'s reference_strain replaced."""
    pat = re.compile(r'(name = "' + re.escape(name) + r'"\n(?:(?!\[\[).*\n)*?reference_strain = )([-0-9.eE+]+)')
    if not pat.search(text):
        raise KeyError(f"ligament {name}: no reference_strain line")
    return pat.sub(lambda m: m.group(1) + f"{strain:.4f}", text, count=1)


def variant_text(base_text, spec):
    text = base_text
    for item in spec.split():
        key, value = item.split("=", 1)
        if key.startswith("lig."):
            text = set_ligament(text, key[4:], float(value))
        elif key == "tone":
            text = set_key(text, "quadriceps", "tone", value)
        elif "." in key:
            side, k = key.split(".", 1)
            text = set_key(text, f"meniscus.{side}", k, value if not value.startswith("[") else value)
        else:
            text = set_key(text, "meniscus", key, f'"{value}"' if key == "kind" else value)
    return text


def evaluate(path, ie=True):
    model = load_model(path)
    battery = run_battery(model)
    rows = battery.rows
    inside = sum(r["inside"] for r in rows)
    checks = constraint_checks(model, battery)
    print(f"  rows inside {inside}/{len(rows)}; constraints " + "; ".join(
        f"{'ok' if c['passed'] else 'FAIL'} {c['value']:.3g}{c['unit']} ({c['detail']})" for c in checks[:3]))
    ser = battery.passive.series(model)
    ir = [f"{v:.1f}" for a, v in zip(ser["flexion_deg"], ser["internal_rotation_deg"]) if a % 10 == 0]
    print("  passive IR every 10 deg: " + " ".join(ir))
    def row_text(r):
        return f"{r['case']}@{r['angle_deg']}=" + (f"{r['model']:.2f}" if r["model"] is not None else "fail")

    print("  outside: " + ", ".join(row_text(r) for r in rows if not r["inside"]))
    r0 = battery.passive.results[0]
    con = r0.solution.con
    print(f"  0 deg: meniscal share medial {con[0, 7] / max(con[0, 0], 1e-9):.2f}, lateral {con[1, 7] / max(con[1, 0], 1e-9):.2f}")
    if ie:
        for angle, fy, res, err in ie_table(model, [-6.0], [700.0], 11.0):
            if res is None:
                print(f"  IE {angle:.0f} deg {fy:.0f} N failed")
                continue
            irs, k, comp = res
            print(f"  IE {angle:.0f} deg {fy:.0f} N: IR {irs[0]:.1f}/{irs[1]:.1f}/{irs[2]:.1f} deg, k {k:.2f} N.m/deg")
    return inside, checks


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("base")
    ap.add_argument("variants", nargs="+")
    ap.add_argument("--write", default=None)
    ap.add_argument("--no-ie", action="store_true")
    a = ap.parse_args(argv)
    base = Path(a.base).read_text()
    for spec in a.variants:
        text = variant_text(base, spec)
        with tempfile.NamedTemporaryFile("w", suffix=".toml", dir=Path(a.base).resolve().parent, delete=False) as f:
            f.write(text)
            tmp = Path(f.name)
        try:
            print(f"# {spec}")
            evaluate(tmp, ie=not a.no_ie)
        finally:
            if a.write:
                Path(a.write).write_text(text)
            tmp.unlink()


if __name__ == "__main__":
    main()
