"""OpenSim tables (.mot/.sto) for gait: reading (via knee_fmu.interop.opensim_files), IK column mapping, force sets, stance intervals.

Ground frame (OpenSim): x forward, y up, z right.  Degrees are converted to radians here, once.

Coordinate names and signs of the OpenSim models whose IK files are read (docs/opensim_data.md has the table):
the names differ, the signs agree except knee flexion, which is negative in gait2392/gait2354 (``knee_angle_r``,
range -120..10 deg) and positive in Rajagopal 2015/2016 (also ``knee_angle_r``, 0..120 deg) and OpenSim-JAM /
Lenhart 2015 (``knee_flex_r``).  ``knee_angle_r`` alone does not say which: the caller states the source model
or the sign (:func:`knee_flexion_source`); nothing is guessed from the data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..interop.opensim_files import read_table, rotational_columns
from .cycle import GaitDataError

# OpenSim coordinate names accepted for each channel, first match wins
MOT_NAMES = {
    "pelvis_tilt": ("pelvis_tilt",), "pelvis_list": ("pelvis_list",),
    "pelvis_rot": ("pelvis_rot", "pelvis_rotation"),
    "pelvis_tx": ("pelvis_tx",), "pelvis_ty": ("pelvis_ty",), "pelvis_tz": ("pelvis_tz",),
    "hip_flexion": ("hip_flex_r", "hip_flexion_r"),
    "hip_adduction": ("hip_add_r", "hip_adduction_r"),
    "hip_rotation": ("hip_rot_r", "hip_rotation_r"),
    "knee_flexion": ("knee_flex_r", "knee_angle_r"),
    "ankle_flexion": ("ankle_flex_r", "ankle_angle_r"),
}

#: source model -> (its right-leg coordinate names per channel, sign of its knee flexion coordinate in flexion)
SOURCE_MODELS = {
    "gait2392": ({"pelvis_rot": "pelvis_rotation", "hip_flexion": "hip_flexion_r", "hip_adduction": "hip_adduction_r",
                  "hip_rotation": "hip_rotation_r", "knee_flexion": "knee_angle_r", "ankle_flexion": "ankle_angle_r"}, -1.0),
    "rajagopal": ({"pelvis_rot": "pelvis_rotation", "hip_flexion": "hip_flexion_r", "hip_adduction": "hip_adduction_r",
                   "hip_rotation": "hip_rotation_r", "knee_flexion": "knee_angle_r", "ankle_flexion": "ankle_angle_r"}, 1.0),
    "jam": ({"pelvis_rot": "pelvis_rot", "hip_flexion": "hip_flex_r", "hip_adduction": "hip_add_r",
             "hip_rotation": "hip_rot_r", "knee_flexion": "knee_flex_r", "ankle_flexion": "ankle_flex_r"}, 1.0),
}
SOURCE_MODELS["gait2354"] = SOURCE_MODELS["gait2392"]      # gait2354: gait2392's coordinates with fewer muscles
SOURCE_MODEL_ALIASES = {"rajagopal2015": "rajagopal", "rajagopal2016": "rajagopal", "lenhart": "jam", "lenhart2015": "jam",
                        "opensim-jam": "jam", "gait2392": "gait2392", "gait2354": "gait2354", "rajagopal": "rajagopal",
                        "jam": "jam"}
#: a swing (right foot unloaded) whose largest knee flexion is below this (rad) has the wrong sign or no swing
SWING_FLEXION_MIN = np.radians(20.0)


def source_model_name(name: str) -> str:
    """Canonical source-model name (gait2392, gait2354, rajagopal, jam) of a user's spelling; raises GaitDataError."""
    key = str(name).strip().lower().replace("_", "-")
    if key not in SOURCE_MODEL_ALIASES:
        raise GaitDataError(f"--source-model must be one of {sorted(set(SOURCE_MODEL_ALIASES))}, got {name!r}")
    return SOURCE_MODEL_ALIASES[key]


def knee_flexion_source(ik: dict, source_model: str | None = None, knee_flexion_sign: float | None = None) -> dict:
    """Which IK column is knee flexion and with what sign: {column, sign, source_model, reason}.

    source_model: gait2392 / gait2354 / rajagopal / jam (None = from the names); knee_flexion_sign: +1 or -1,
    the sign of the column in flexion (None = from source_model or the names).  ``knee_flex_r`` is OpenSim-JAM's
    (flexion positive); ``knee_angle_r`` with ``knee_angle_r_beta`` is Rajagopal's (flexion positive);
    ``knee_angle_r`` alone is gait2392's (flexion negative) or Rajagopal's: refused unless the caller says which.
    """
    if knee_flexion_sign is not None and knee_flexion_sign not in (1, -1, 1.0, -1.0):
        raise GaitDataError(f"--knee-flexion-sign must be +1 or -1, got {knee_flexion_sign!r}")
    if source_model is not None:
        model = source_model_name(source_model)
        names, sign = SOURCE_MODELS[model]
        column = names["knee_flexion"]
        if column not in ik:
            other = [c for c in MOT_NAMES["knee_flexion"] if c in ik]
            raise GaitDataError(f"--source-model {model} names knee flexion {column!r}, but the kinematics file has no such "
                                f"column" + (f" (it has {other[0]!r})" if other else ""))
        if knee_flexion_sign is not None and float(knee_flexion_sign) != sign:
            raise GaitDataError(f"--knee-flexion-sign {knee_flexion_sign:+g} contradicts --source-model {model} "
                                f"({column} is {'+' if sign > 0 else '-'} in flexion); give one of them")
        return {"column": column, "sign": sign, "source_model": model, "reason": f"--source-model {model}"}
    column = next((c for c in MOT_NAMES["knee_flexion"] if c in ik), None)
    if column is None:
        raise GaitDataError(f"kinematics file has no column for knee_flexion; accepted names: {list(MOT_NAMES['knee_flexion'])}")
    if knee_flexion_sign is not None:
        return {"column": column, "sign": float(knee_flexion_sign), "source_model": None,
                "reason": f"--knee-flexion-sign {float(knee_flexion_sign):+g}"}
    if column == "knee_flex_r":
        return {"column": column, "sign": 1.0, "source_model": "jam", "reason": "column knee_flex_r (OpenSim-JAM / Lenhart 2015 name)"}
    if "knee_angle_r_beta" in ik:
        return {"column": column, "sign": 1.0, "source_model": "rajagopal",
                "reason": "columns knee_angle_r with knee_angle_r_beta (Rajagopal 2015/2016 names)"}
    raise GaitDataError("knee_angle_r is negative in flexion in gait2392/gait2354 and positive in Rajagopal 2015/2016; "
                        "say which with --source-model gait2392|gait2354|rajagopal (or --knee-flexion-sign -1|+1)"
                        + _swing_hint(ik, column))


def _swing_hint(ik, column) -> str:
    x = np.degrees(np.asarray(ik[column], float))
    lo, hi = float(x.min()), float(x.max())
    if abs(lo) > 2 * abs(hi):
        return f"; the file's {column} spans {lo:.0f} to {hi:.0f} deg, as gait2392 writes walking"
    if abs(hi) > 2 * abs(lo):
        return f"; the file's {column} spans {lo:.0f} to {hi:.0f} deg, as Rajagopal writes walking"
    return f"; the file's {column} spans {lo:.0f} to {hi:.0f} deg"


def check_swing_flexion(time, knee_flexion, swings, how: str) -> float:
    """Largest knee flexion (rad) over the swings [(start, end) s]; raises GaitDataError when it is not positive flexion.

    how: what set the sign, for the message (e.g. "--source-model gait2392").
    """
    t = np.asarray(time, float)
    peaks = [float(np.max(knee_flexion[(t >= a) & (t <= b)])) for a, b in swings if np.any((t >= a) & (t <= b))]
    if not peaks:
        return float("nan")
    top = max(peaks)
    if top < SWING_FLEXION_MIN:
        lows = min(float(np.min(knee_flexion[(t >= a) & (t <= b)])) for a, b in swings if np.any((t >= a) & (t <= b)))
        raise GaitDataError(f"with {how}, knee flexion in swing (right foot unloaded) peaks at {np.degrees(top):.0f} deg "
                            f"and reaches {np.degrees(lows):.0f} deg: a walking knee flexes some 60 deg in swing, so the "
                            "sign is wrong for this file (gait2392 writes knee_angle_r negative in flexion, Rajagopal and "
                            "OpenSim-JAM positive); give the other --source-model or --knee-flexion-sign")
    return top


def read_mot(path: str | Path, required=()) -> dict:
    """Read an OpenSim .mot/.sto table into {column: array}, rotational columns in radians.

    Reading is :func:`knee_fmu.interop.opensim_files.read_table` (raises
    OpenSimFileError naming the file, line or column); when the header says
    ``inDegrees=yes`` the rotational columns
    (:func:`~knee_fmu.interop.opensim_files.rotational_columns`) are converted here, once.
    """
    table = read_table(path, required)
    columns = dict(table.columns)
    if table.in_degrees:
        for n in rotational_columns(columns):
            columns[n] = np.radians(columns[n])
    return columns


def kinematics_channels(ik: dict, flexion: dict | None = None) -> dict:
    """Map an IK table (radians) to the cycle's channel names (knee flexion positive flexed).

    flexion: :func:`knee_flexion_source`'s answer (None = from the names; ``knee_angle_r`` alone is then refused).
    Raises GaitDataError listing the accepted column names of a missing channel.
    """
    out = {}
    for c, options in MOT_NAMES.items():
        if c == "knee_flexion":
            f = flexion if flexion is not None else knee_flexion_source(ik)
            out[c] = f["sign"] * np.asarray(ik[f["column"]], float)
            continue
        name = next((o for o in options if o in ik), None)
        if name is None:
            raise GaitDataError(f"kinematics file has no column for {c}; accepted names: {list(options)}")
        out[c] = np.asarray(ik[name], float)
    return out


def force_sets(grf: dict) -> list:
    """Prefixes of the force sets in a GRF table (each has vx vy vz px py pz)."""
    prefixes = [n[:-2] for n in grf if n.endswith("vy")]
    return [p for p in prefixes if all(p + s in grf for s in ("vx", "vz", "px", "py", "pz"))]


FORCE_SET_SUFFIXES = ("vx", "vy", "vz", "px", "py", "pz")


def force_set_problem(grf: dict) -> str | None:
    """Why a GRF table has no usable force set, naming the missing columns (None = every set it has is whole)."""
    found = {}
    for n in grf:
        for s in FORCE_SET_SUFFIXES:
            if n.endswith(s) and n != "time":
                found.setdefault(n[:-2], set()).add(s)
    found = {p: got for p, got in found.items() if p.endswith("_")}
    broken = {p: [p + s for s in FORCE_SET_SUFFIXES if s not in got] for p, got in found.items() if len(got) >= 2 and len(got) < 6}
    if broken:
        return "; ".join(f"force set {p!r} lacks column(s) {', '.join(m)}" for p, m in broken.items()) + \
            " (a force set has <prefix>vx vy vz px py pz, e.g. ground_force_vy for the vertical force)"
    if not force_sets(grf):
        names = [n for n in grf if n != "time"][:8]
        return ("no force set with <prefix>vx vy vz px py pz columns (OpenSim names, e.g. ground_force_vy); "
                f"columns are {names}")
    return None


def stance_intervals(time, fy, threshold: float):
    """(on, off) times where the vertical force exceeds ``threshold`` (N)."""
    on = np.asarray(fy) > threshold
    edges = np.flatnonzero(np.diff(on.astype(int)))
    starts = [time[i + 1] for i in edges if on[i + 1]]
    ends = [time[i + 1] for i in edges if not on[i + 1]]
    if on[0]:
        starts = [time[0]] + starts
    if on[-1]:
        ends = ends + [time[-1]]
    return list(zip(starts, ends))


def merge_intervals(intervals, gap: float = 0.03) -> list:
    """Union of (on, off) intervals (s), joining those less than ``gap`` apart (a foot stepping from plate to plate)."""
    out = []
    for on, off in sorted(intervals):
        if out and on <= out[-1][1] + gap:
            out[-1] = (out[-1][0], max(out[-1][1], off))
        else:
            out.append((on, off))
    return out


def _intersect(a: list, b: list) -> list:
    out, i, j = [], 0, 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if hi > lo:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def on_plate_frames(feet: dict, stride: float, span: tuple) -> list:
    """Time intervals (s) in which every foot in contact with the ground is on a force plate.

    feet: {foot: [(on, off)]} each foot's stances seen on the plates (merged over force sets); stride: s, the
    gait cycle; span: (start, end) s of the data.  A foot is accounted for while loaded, and in the swing
    before and after a whole stance seen on the plates, up to the heel strike one stride after its onset and
    from the toe-off one stride before its end (a gait cycle repeats): a longer gap than that means the foot
    stood off the plates.  A stance cut by the ends of the data, or shorter than 40 % or longer than 85 % of a
    stride, is measured while loaded but does not vouch for the swings around it.
    """
    t0, t1 = span
    result = [(t0, t1)]
    for stances in feet.values():
        covered = []
        for on, off in stances:
            covered.append((on, off))
            whole = on > t0 + 1e-6 and off < t1 - 1e-6 and 0.4 * stride <= off - on <= 0.85 * stride
            if whole:
                covered += [(off, on + stride), (off - stride, on)]
        result = _intersect(result, merge_intervals([(max(a, t0), min(b, t1)) for a, b in covered if b > a], gap=1e-6))
    return result


def body_mass_from_grf(grf: dict, feet: dict, stride: float, span: tuple, gravity: float) -> dict:
    """Body mass (kg) = mean vertical ground force over whole strides in which every foot in contact is on a plate.

    feet/stride/span as :func:`on_plate_frames`; the strides start at the feet's heel strikes (stance onsets),
    do not overlap (by more than 2 % of a stride), and lie wholly in those frames.  Returns {mass_kg, windows [(start, end) s], reason}; mass_kg
    is None (and reason says why) when no such stride exists.  The mean vertical force over a whole gait cycle is
    the body weight because the body's vertical velocity repeats after one cycle.
    """
    if len(feet) < 2 or any(not s for s in feet.values()):
        missing = [f for f, s in feet.items() if not s] or ["left"]
        return {"mass_kg": None, "windows": [],
                "reason": f"the GRF has no stance of the {' and '.join(missing)} foot on a plate, so the frames in which "
                          "every foot in contact is on a plate cannot be told"}
    ok = on_plate_frames(feet, stride, span)
    starts = sorted(on for s in feet.values() for on, _ in s if on > span[0] + 1e-6)   # heel strikes, not the data's start
    windows, last = [], -np.inf
    for a in starts:
        if a >= last - 0.02 * stride and any(lo <= a + 1e-9 and a + stride <= hi + 1e-9 for lo, hi in ok):
            windows.append((float(a), float(a + stride)))
            last = a + stride
    if not windows:
        return {"mass_kg": None, "windows": [],
                "reason": "no whole stride of the data has every foot in contact on a plate (frames where it holds: "
                          + (", ".join(f"{a:.3f}-{b:.3f} s" for a, b in ok) or "none") + f"; a stride is {stride:.3f} s)"}
    t = np.asarray(grf["time"], float)
    fy = sum(np.asarray(grf[p + "vy"], float) for p in force_sets(grf))
    means = []
    for a, b in windows:
        m = (t >= a) & (t < b)
        means.append(float(np.trapezoid(fy[m], t[m]) / (t[m][-1] - t[m][0])) if np.count_nonzero(m) > 2 else np.nan)
    return {"mass_kg": float(np.nanmean(means)) / gravity, "windows": windows,
            "per_window_kg": [m / gravity for m in means],
            "reason": f"mean vertical ground force over {len(windows)} whole stride(s) with every foot in contact on a plate"}
