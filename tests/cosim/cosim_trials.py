"""A second walking trial made from the reference one: resampled, time-shifted, slowed, rescaled, in radians.

Written with knee_fmu.interop.opensim_files.write_table, so the user-data path reads a
file this project wrote (version=3 header, inDegrees=no) as well as OpenSim's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from knee_fmu.interop.opensim_files import read_table, rotational_columns, write_table


def derived_trial(ik_path, grf_path, out_dir, shift=0.37, slow=1.08, mass_ratio=1.15, ik_rate=120.0,
                  grf_rate=1500.0, second_stance=True):
    """Write ``derived_ik.mot`` and ``derived_grf.mot`` into out_dir; return their paths.

    shift: s added to time; slow: time stretch (cycle slower by this factor);
    mass_ratio: GRF scale (a heavier subject); rates: Hz of the resampled
    files; second_stance: add a force set with the right foot's stance one
    cycle later (copied from the reference), so heel strike to heel strike
    is found in the GRF.
    """
    out = Path(out_dir)
    ik, grf = read_table(ik_path), read_table(grf_path)
    t_ik = ik.time * slow + shift
    t_new = np.arange(t_ik[0], t_ik[-1], 1.0 / ik_rate)
    kin = {"time": t_new}
    rot = set(rotational_columns(ik.columns)) if ik.in_degrees else set()
    for n, v in ik.columns.items():
        if n != "time":
            x = np.interp(t_new, t_ik, v)
            kin[n] = np.radians(x) if n in rot else x          # written in radians
    t_g = grf.time * slow + shift
    g_new = np.arange(t_g[0], t_g[-1], 1.0 / grf_rate)
    forces = {"time": g_new}
    for n, v in grf.columns.items():
        if n != "time":
            x = np.interp(g_new, t_g, v)
            forces[n] = x * mass_ratio if ("force_v" in n or "torque" in n) else x
    if second_stance:
        # the reference's right stance on set 2, one cycle (1.0485 s * slow) later, as set 4
        period = 1.0485 * slow
        px = kin["pelvis_tx"]
        stride = float(np.interp(t_new[0] + period + 0.5, t_new, px) - np.interp(t_new[0] + 0.5, t_new, px))
        for suffix in ("vx", "vy", "vz", "px", "py", "pz"):
            src = forces[f"ground_force_2_{suffix}"]
            x = np.interp(g_new - period, g_new, src, left=0.0, right=0.0)
            if suffix == "px":   # walked on: the foot lands one stride further forward
                x = np.where(x != 0.0, x + stride, 0.0)
            forces[f"ground_force_4_{suffix}"] = x
        for a in "xyz":
            forces[f"ground_torque_4_{a}"] = np.interp(g_new - period, g_new, forces[f"ground_torque_2_{a}"],
                                                       left=0.0, right=0.0)
    units = ("Units are S.I. units (second, meters, Newtons, ...)",)
    ik_out = write_table(out / "derived_ik.mot", kin, name="derived_ik", version=3, in_degrees=False, comments=units)
    grf_out = write_table(out / "derived_grf.mot", forces, name="derived_grf", version=3, in_degrees=False,
                          comments=units)
    return ik_out, grf_out


ROOT = Path(__file__).resolve().parents[2]
_BUILT = {}


def built_fmus(tmp_path_factory, only: str | None = None) -> Path:
    """Folder with the FMUs built from this checkout by build_fmu.py (once per test session)."""
    import subprocess
    import sys

    import pytest

    key = only or "all"
    if key not in _BUILT:
        out = tmp_path_factory.mktemp(f"dist_{key}")
        cmd = [sys.executable, str(ROOT / "build_fmu.py"), "--out", str(out)] + (["--only", only] if only else [])
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
        if proc.returncode != 0:
            pytest.fail(f"build_fmu.py failed ({proc.returncode}): {(proc.stderr or proc.stdout)[-1500:]}")
        _BUILT[key] = out
    return _BUILT[key]


def synthetic_trial(out_dir, duration=2.0, rate=100.0, drop=(), grf_drop=()):
    """A small valid-format IK + GRF pair (every column the gait fit needs), for refusal tests; returns paths."""
    from knee_fmu.gait.opensim import MOT_NAMES

    out = Path(out_dir)
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    kin = {"time": t}
    for options in MOT_NAMES.values():
        if options[0] not in drop:
            kin[options[0]] = 10.0 * np.sin(2 * np.pi * t)   # degrees (or m for pelvis_t*)
    grf = {"time": t}
    for s in ("vx", "vy", "vz", "px", "py", "pz"):
        if s not in grf_drop:
            grf[f"ground_force_{s}"] = np.where(np.sin(2 * np.pi * t) > 0, 700.0, 0.0) if s == "vy" else 0 * t
    ik = write_table(out / "ik.mot", kin, in_degrees=True)
    gr = write_table(out / "grf.mot", grf, in_degrees=False)
    return ik, gr


def walking_trial(out_dir, cycles: int = 3, body_mass: float = 70.0, height: float = 1.70, start: float = -0.3,
                  ik_rate: float = 100.0, grf_rate: float = 600.0, nan_at: float | None = None):
    """A SYNTHETIC overground walk under gait2392 names and signs, made from the bundled normative cycle.

    Writes ``walk_ik.mot`` (degrees, knee_angle_r negative in flexion, ``cycles`` right cycles from the heel strike at
    t = 0, data from ``start`` s), ``walk_grf.mot`` (right foot ``ground_force_*``, left foot ``1_ground_force_*`` = the
    right half a cycle later, mirrored 0.2 m to the left and half a stride ahead) and ``walk_kcf.csv`` (a made-up
    "measured" contact: two stance peaks, at 25 % and 75 % of stance, of 1.6 and 1.3 BW medial and 0.9 and 0.8 BW lateral;
    0.2 BW each in swing, with the columns of
    the measured-contact format).  nan_at: s, a NaN written into knee_angle_r there.  Returns the three paths.
    """
    from knee_fmu.core.constants import GRAVITY
    from knee_fmu.gait import cycle_toml, limb
    from knee_fmu.gait.cycle import evaluate

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cyc = cycle_toml.load_cycle()
    T = cyc.duration
    end = cycles * T + 0.3
    geometry = cyc.geometry.scaled(height / cyc.reference_height)
    t_ik = np.arange(start, end, 1.0 / ik_rate)
    names = {"pelvis_rot": "pelvis_rotation", "hip_flexion": "hip_flexion_r", "hip_adduction": "hip_adduction_r",
             "hip_rotation": "hip_rotation_r", "knee_flexion": "knee_angle_r", "ankle_flexion": "ankle_angle_r"}
    kin = {"time": t_ik}
    samples = [evaluate(cyc, t, body_mass, height, derivatives=False) for t in t_ik]
    for c in samples[0].q:
        v = np.array([s.q[c] for s in samples])
        if c in ("pelvis_tx", "pelvis_ty", "pelvis_tz"):
            kin[c] = v
        else:
            kin[names.get(c, c)] = np.degrees(-v if c == "knee_flexion" else v)
    if nan_at is not None:
        kin["knee_angle_r"][int(np.argmin(np.abs(t_ik - nan_at)))] = np.nan
    t_g = np.arange(start, end, 1.0 / grf_rate)

    def foot(t):
        s = evaluate(cyc, t, body_mass, height, derivatives=False)
        if not s.in_stance or s.grf[1] <= 0:
            return np.zeros(3), np.zeros(3), 0.0
        pose = limb.segment_poses(geometry, s.q, np.zeros(5))
        return s.grf, pose.p_ankle + pose.R_foot @ s.cop_foot, s.free_moment[1]

    right = [foot(t) for t in t_g]
    stride = float(evaluate(cyc, T, body_mass, height, derivatives=False).q["pelvis_tx"]
                   - evaluate(cyc, 0.0, body_mass, height, derivatives=False).q["pelvis_tx"])
    left = [foot(t - T / 2) for t in t_g]
    forces = {"time": t_g}
    for pre, rows, dx, dz in (("ground_force_", right, 0.0, 0.0), ("1_ground_force_", left, stride / 2, -0.2)):
        F = np.array([r[0] for r in rows])
        P = np.array([r[1] for r in rows])
        loaded = F[:, 1] > 0
        P = np.where(loaded[:, None], P + np.array([dx, 0.0, dz]), 0.0)
        for k, a in enumerate("xyz"):
            forces[f"{pre}v{a}"] = F[:, k]
        for k, a in enumerate("xyz"):
            forces[f"{pre}p{a}"] = P[:, k]
    for pre, rows in (("ground_torque_", right), ("1_ground_torque_", left)):
        forces[f"{pre}x"] = 0 * t_g
        forces[f"{pre}y"] = np.array([r[2] for r in rows])
        forces[f"{pre}z"] = 0 * t_g
    ik = write_table(out / "walk_ik.mot", kin, name="walk_ik", in_degrees=True)
    grf = write_table(out / "walk_grf.mot", forces, name="walk_grf", in_degrees=False)
    bw = body_mass * GRAVITY
    t_k = np.arange(start, end, 1.0 / 120.0)
    p = np.mod(t_k, T) / T
    s = np.clip(p / cyc.stance_fraction, 0.0, 1.0)
    hump = np.where(p < cyc.stance_fraction, np.exp(-((s - 0.25) / 0.12) ** 2) + 0.8 * np.exp(-((s - 0.75) / 0.12) ** 2), 0.0)
    medial, lateral = bw * (0.2 + 1.4 * hump), bw * (0.2 + 0.7 * hump)
    kcf = out / "walk_kcf.csv"
    kcf.write_text("time,medial_N,lateral_N,total_N\n" + "".join(
        f"{a:.6f},{m:.3f},{b:.3f},{m + b:.3f}\n" for a, m, b in zip(t_k, medial, lateral)))
    return ik, grf, kcf
