"""Battery rows of two model files side by side with each laxity case's compartment forces and meniscal (rim) forces.

For each row: the value in both models, the literature range, and for the laxity cases of the second model the
medial/lateral contact force (N) and the rims' part of it (N, CON_MENISCUS) in the loaded state (issue 9 item 4).

    python tools/meniscus_rows.py models/default_knee.toml models/meniscus_knee.toml
"""

from __future__ import annotations

import argparse

from knee_fmu.mechanics.assembly import CON_FORCE, CON_MENISCUS
from knee_fmu.model.loader import load_model
from knee_fmu.solve.protocols import run_battery


def forces(res):
    """(medial N, lateral N, medial rim N, lateral rim N) of an equilibrium result."""
    con = res.solution.con
    return con[0, CON_FORCE], con[1, CON_FORCE], con[0, CON_MENISCUS], con[1, CON_MENISCUS]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("base")
    ap.add_argument("other")
    a = ap.parse_args(argv)
    out = []
    for path in (a.base, a.other):
        model = load_model(path)
        out.append((model, run_battery(model)))
    (m0, b0), (m1, b1) = out
    lax1 = {(r.case, round(r.angle_deg)): r for r in b1.laxity}
    print(f"# rows inside: {sum(r['inside'] for r in b0.rows)} ({a.base}), {sum(r['inside'] for r in b1.rows)} ({a.other})")
    print("case                      angle    base   other   [lit]          in   | other: contact med/lat N, rim med/lat N")
    for r0, r1 in zip(b0.rows, b1.rows):
        flag = "" if r0["inside"] == r1["inside"] else ("LOST" if r0["inside"] else "GAINED")
        ang = r0["angle_deg"]
        v0 = "fail" if r0["model"] is None else f"{r0['model']:7.2f}"
        v1 = "fail" if r1["model"] is None else f"{r1['model']:7.2f}"
        extra = ""
        lr = lax1.get((r1["case"], None if ang is None else round(ang)))
        if lr is not None and lr.result is not None and not isinstance(lr.result, str):
            fm, fl, rm, rl = forces(lr.result)
            extra = f"| {fm:6.0f} {fl:6.0f}  {rm:6.0f} {rl:6.0f}"
        angs = "" if ang is None else f"{ang:5.0f}"
        lit = f"[{r0['lit_min']:6.1f},{r0['lit_max']:6.1f}]"
        print(f"{r0['case']:26s}{angs:>5s} {v0:>7s} {v1:>7s}  {lit} {r0['inside']:d}{r1['inside']:d} {flag:6s} {extra}")
    for label, b in (("base", b0), ("other", b1)):
        txt = []
        for ang, res in zip(b.passive.angles_deg, b.passive.results):
            if ang % 15 == 0 or ang == 5:
                fm, fl, rm, rl = forces(res)
                txt.append(f"{ang:.0f}: {fm:.0f}/{fl:.0f} (rim {rm:.0f}/{rl:.0f})")
        print(f"# passive {label}: contact medial/lateral N " + "; ".join(txt))


if __name__ == "__main__":
    main()
