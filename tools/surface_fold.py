"""Where a gait run's equilibrium path ends: a limit point (fold) or a solver failure? (e.g. surface_knee at push-off)

Takes the last two converged rows of a gait run's results.csv (inputs: Gait.knee.flexion, Gait.quadriceps.force,
Gait.tibia.load.*; the knee's coordinates of the last row as the start), and follows the equilibrium by
pseudo-arclength continuation along the straight-line extrapolation of the inputs, lambda = 0 at the last row and
1 one row later (so the discarded step is lambda = 1), and then along the axial moment alone (tibial y, N.m) at
that last row's other inputs. At each point it prints lambda, the coordinates, the smallest singular value of the
6x6 Jacobian (N/m and N.m/rad mixed, as the solver sees it) and its singular vector's largest components. A path on
which lambda reaches a maximum and turns back while the smallest singular value passes through zero is a true
limit point of the equilibrium: no nearby equilibrium exists beyond it, whatever the solver.

With --smooth SIGMA (m) the height field of the tibial surface is first smoothed by a Gaussian of that width (a
regularization test; the model file is not changed).

    python tools/surface_fold.py --results DIR/results.csv [--model models/surface_knee.toml] [--smooth 0.001]
                                 [--ds 0.05] [--steps 60] [--lambda-max 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from hyperextension import LOAD_COLUMNS, read_results  # noqa: E402

from knee_fmu.core.constants import COORDINATES  # noqa: E402
from knee_fmu.model.loader import load_model  # noqa: E402
from knee_fmu.solve.elements import FREE  # noqa: E402
from knee_fmu.solve.equilibrium import EquilibriumError, TibiaLoad, residual, residual_and_jacobian, solve  # noqa: E402

# scales of the free coordinates for the arclength (rad for the rotations, m for the translations and the patella)
SCALE = np.array([0.01, 0.01, 0.001, 0.001, 0.001, 0.001])


def row_inputs(cols, i):
    """(flexion rad, vastii N, load vector (6,): force N then moment N.m) of a results row."""
    return (float(cols["Gait.knee.flexion"][i]), float(cols["Gait.quadriceps.force"][i]),
            np.array([cols[c][i] for c in LOAD_COLUMNS], float))


def smoothed(model, sigma):
    """The loaded model with its (padded) height field smoothed by a Gaussian of width sigma (m), NaN nodes kept NaN
    (no re-seating: for a like-for-like model use :func:`write_smoothed_model`)."""
    h = np.array(model.surface_height, float)
    out = np.stack([smooth_field(h[c], model.surface_spacing, sigma) for c in range(h.shape[0])])
    return dataclasses.replace(model, surface_height=out)


def smooth_field(h, spacing, sigma):
    """A height field (nx, nz) smoothed by a Gaussian of width sigma (m) over its data nodes; NaN nodes stay NaN."""
    n = max(1, int(np.ceil(3 * sigma / spacing)))
    k = np.exp(-0.5 * (np.arange(-n, n + 1) * spacing / sigma) ** 2)
    k /= k.sum()
    valid = np.isfinite(h)
    num, den = np.where(valid, h, 0.0), valid.astype(float)
    for axis in (0, 1):
        num = np.apply_along_axis(lambda v: np.convolve(v, k, mode="same"), axis, num)
        den = np.apply_along_axis(lambda v: np.convolve(v, k, mode="same"), axis, den)
    return np.where(valid, num / np.maximum(den, 1e-12), np.nan)


def write_smoothed_model(model_path, sigma, out_dir):
    """A copy of a height-field model file in out_dir whose tibial surface file is the original smoothed by sigma (m);
    returns the new model path (for a gait run: --knee-model). The repository's files are not touched."""
    import re

    model_path, out_dir = Path(model_path), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    text = model_path.read_text()
    src = re.search(r'^source = "([^"]+\.npz)"', text, re.M)
    if src is None:
        raise ValueError(f"{model_path}: no [tibia_surface] source = \"*.npz\" to smooth")
    data = dict(np.load(model_path.parent / src.group(1), allow_pickle=False))
    for side in ("medial", "lateral"):
        data[f"{side}_height"] = smooth_field(np.asarray(data[f"{side}_height"], float), float(data["spacing"]), sigma)
    data["method"] = np.array(str(data.get("method", "")) + f"; smoothed by a Gaussian of {sigma:g} m (tools/surface_fold.py)")
    npz = out_dir / f"tibial_surface_smooth_{sigma:g}.npz"
    np.savez(npz, **data)
    text = text.replace(src.group(0), f'source = "{npz.name}"')
    # other relative paths of the model file (STL surfaces, muscles) are made absolute
    for m in re.finditer(r'^(\w+) = "([^"]+\.(?:stl|toml|npz))"', text, re.M):
        if m.group(2) != npz.name and not Path(m.group(2)).is_absolute():
            text = text.replace(m.group(0), f'{m.group(1)} = "{(model_path.parent / m.group(2)).resolve()}"')
    out = out_dir / f"{model_path.stem}_smooth_{sigma:g}.toml"
    out.write_text(text)
    return out


class Path_:
    """Equilibrium path R(q, lambda) = 0 for inputs affine in lambda: flexion, vastii, load = a + lambda b."""

    def __init__(self, model, base, slope):
        self.model, self.base, self.slope = model, base, slope

    def inputs(self, lam):
        flex = self.base[0] + lam * self.slope[0]
        quad = self.base[1] + lam * self.slope[1]
        v = self.base[2] + lam * self.slope[2]
        return flex, quad, TibiaLoad(force=tuple(v[:3]), moment=tuple(v[3:]))

    def full_q(self, z, lam, q_template):
        q = q_template.copy()
        q[FREE] = z * SCALE
        q[0] = self.inputs(lam)[0]
        return q

    def f_and_jac(self, z, lam, q_template, h=1e-6):
        """Residual (6,), d/dz (6,6), d/dlambda (6,)."""
        q = self.full_q(z, lam, q_template)
        _, quad, load = self.inputs(lam)
        r, jac = residual_and_jacobian(self.model, q, quad, load)
        rl = []
        for s in (1.0, -1.0):
            qs = self.full_q(z, lam + s * h, q_template)
            _, qd, ld = self.inputs(lam + s * h)
            rl.append(residual(self.model, qs, qd, ld))
        return r, jac * SCALE[None, :], (rl[0] - rl[1]) / (2 * h), jac


def tangent(jz, fl, previous=None):
    """Unit null vector of [jz | fl] (7,), oriented along the previous tangent (or + lambda)."""
    _, _, vt = np.linalg.svd(np.hstack([jz, fl[:, None]]))
    t = vt[-1]
    ref = previous if previous is not None else np.eye(7)[6]
    return t if t @ ref >= 0 else -t


def continue_path(path, q0, ds, steps, lam_max, label, quiet=False):
    """Pseudo-arclength continuation from (q0, lambda 0); prints the path (only its summary if quiet); returns rows
    (lambda, q, sigma_min)."""
    z, lam, t_prev, rows = q0[FREE] / SCALE, 0.0, None, []
    say = (lambda *x: None) if quiet else print
    print(f"\n## {label}")
    say(f"{'lambda':>8s} {'flex':>6s} {'My':>7s} " + " ".join(f"{n[:8]:>8s}" for n in COORDINATES[1:])
          + f" {'sig_min':>9s}  singular vector (largest, SI)")
    for _ in range(steps):
        r, jz, fl, jac = path.f_and_jac(z, lam, q0)
        sv = np.linalg.svd(jac)
        smin, vec = sv[1][-1], sv[2][-1]
        order = np.argsort(-np.abs(vec))[:3]
        q = path.full_q(z, lam, q0)
        my = path.inputs(lam)[2].moment[1]
        units = np.where(np.arange(6) < 2, np.degrees(1.0), 1e3)
        say(f"{lam:8.4f} {np.degrees(q[0]):6.2f} {my:7.3f} " + " ".join(f"{v:8.3f}" for v in q[FREE] * units)
              + f" {smin:9.3g}  " + ", ".join(f"{COORDINATES[1 + j]} {vec[j]:+.2f}" for j in order))
        rows.append((lam, q, smin))
        if lam > lam_max or lam < -1.0:
            break
        t = tangent(jz, fl, t_prev)
        t_prev = t
        zp, lp = z + ds * t[:6], lam + ds * t[6]
        zc, lc, ok = zp.copy(), lp, False
        for _ in range(30):        # corrector: R = 0 and the step orthogonal to the tangent
            r, jz, fl, _ = path.f_and_jac(zc, lc, q0)
            g = np.concatenate([r, [t[:6] @ (zc - zp) + t[6] * (lc - lp)]])
            if np.abs(r).max() < 1e-6:
                ok = True
                break
            a = np.vstack([np.hstack([jz, fl[:, None]]), t[None, :]])
            d = np.linalg.solve(a, -g)
            zc, lc = zc + d[:6], lc + d[6]
        if not ok:
            say(f"corrector failed after lambda {lam:.4f} (residual {np.abs(r).max():.3g}); halving ds")
            ds /= 2
            if ds < 1e-4:
                break
            continue
        z, lam = zc, lc
    lams = np.array([row[0] for row in rows])
    turn = int(np.argmax(lams))
    dq = np.abs(rows[-1][1] - rows[0][1])[FREE] * np.where(np.arange(6) < 2, np.degrees(1.0), 1e3)
    print(f"largest lambda {lams[turn]:.4f} at step {turn} of {len(rows)}; smallest sigma_min {min(r[2] for r in rows):.3g}; "
          f"largest coordinate change {COORDINATES[1 + int(np.argmax(dq))]} {dq.max():.2f} (deg or mm); "
          + ("the path turns back: a limit point" if turn < len(rows) - 1 and lams[-1] < lams[turn] - 1e-6 else "no turning point"))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", default=None, help="results.csv of a gait run that stopped (required unless --write-smoothed)")
    ap.add_argument("--model", default=str(ROOT / "models" / "surface_knee.toml"))
    ap.add_argument("--smooth", type=float, default=0.0, help="Gaussian width for the height field (m, >= 0)")
    ap.add_argument("--ds", type=float, default=0.05, help="arclength step (scaled units)")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--lambda-max", type=float, default=3.0)
    ap.add_argument("--write-smoothed", metavar="DIR", default=None,
                    help="only write a copy of --model with its height field smoothed by --smooth into DIR, and exit")
    ap.add_argument("--moment-step", type=float, default=1.0, help="lambda of the moment path = this many N.m")
    a = ap.parse_args(argv)
    if a.smooth < 0:
        ap.error(f"--smooth = {a.smooth}: must be >= 0 m")
    if a.write_smoothed:
        if not a.smooth > 0:
            ap.error("--write-smoothed needs --smooth > 0")
        print(write_smoothed_model(a.model, a.smooth, a.write_smoothed))
        return 0
    if a.results is None:
        ap.error("--results is required")
    cols = read_results(a.results)
    model = load_model(a.model)
    if a.smooth > 0:
        model = smoothed(model, a.smooth)
    i = len(cols["time"]) - 1
    f1, q1, v1 = row_inputs(cols, i)
    f0, q0_, v0 = row_inputs(cols, i - 1)
    print(f"# last converged row t = {cols['time'][i]:.4f} s: flexion {np.degrees(f1):.3f} deg, axial moment {v1[4]:.3f} N.m, "
          f"compression {v1[1]:.1f} N; model {a.model}, smooth {a.smooth:g} m")
    start = np.zeros(7)
    start[0] = f1
    start[1:6] = [cols[f"Knee.tibia.{n}"][i] for n in COORDINATES[1:6]]
    start[6] = cols["Knee.patella.position"][i] if "Knee.patella.position" in cols else 0.0
    try:
        sol = solve(model, f1, q1, TibiaLoad(force=tuple(v1[:3]), moment=tuple(v1[3:])), warm_start=start)
    except EquilibriumError as exc:
        print(f"the last row does not re-solve on this model: {str(exc)[:200]}")
        return 1
    print(f"re-solved: IR {np.degrees(sol.q[2]):.2f} deg (run {np.degrees(start[2]):.2f}), anterior {1e3 * sol.q[3]:.2f} mm "
          f"(run {1e3 * start[3]:.2f})")
    gait = Path_(model, (f1, q1, v1), (f1 - f0, q1 - q0_, v1 - v0))
    continue_path(gait, sol.q, a.ds, a.steps, a.lambda_max, "along the gait inputs (lambda 1 = the discarded step)")
    e_my = np.zeros(6)
    e_my[4] = a.moment_step
    moment = Path_(model, (f1, q1, v1), (0.0, 0.0, e_my))
    continue_path(moment, sol.q, a.ds, a.steps, 6.0 / a.moment_step, f"axial moment alone (lambda = +{a.moment_step:g} N.m each)")
    # each input's own change over the last step, the others held at the last row
    names = ("flexion", "vastii") + tuple(c.removeprefix("Gait.tibia.load.") for c in LOAD_COLUMNS)
    slope = np.concatenate([[f1 - f0, q1 - q0_], v1 - v0])
    for k, name in enumerate(names):
        e = np.zeros(8)
        e[k] = slope[k]
        if e[k] == 0.0:
            print(f"\n## {name} alone: unchanged over the last step")
            continue
        one = Path_(model, (f1, q1, v1), (e[0], e[1], e[2:]))
        continue_path(one, sol.q, a.ds, a.steps, a.lambda_max, f"{name} alone (its change over the last step: {e[k]:.4g})", quiet=True)
    # a distant equilibrium at the discarded step (lambda 1): Newton from starts displaced in AP and IR
    flex, quad, load = gait.inputs(1.0)
    found = set()
    for ant_mm in np.arange(-4.0, -13.0, -1.0):
        for ir_deg in (4.0, 8.0, 12.0, 16.0, 20.0):
            s0 = sol.q.copy()
            s0[3], s0[2] = ant_mm * 1e-3, np.radians(ir_deg)
            try:
                far = solve(model, flex, quad, load, warm_start=s0)
            except EquilibriumError:
                continue
            found.add((round(1e3 * far.q[3], 2), round(float(np.degrees(far.q[2])), 2)))
    print(f"\n## equilibria at the discarded step (lambda 1, flexion {np.degrees(flex):.3f} deg) from 45 displaced starts: "
          + (", ".join(f"anterior {a_:.2f} mm, IR {r_:.2f} deg" for a_, r_ in sorted(found)) or "none"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
