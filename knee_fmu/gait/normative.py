"""A walking cycle held as a compact series, and readers for OpenSim files.

Channels over one cycle (heel strike to heel strike of the right foot),
phase ``p = (t - t0) / duration`` in [0, 1):

* periodic channels, a Fourier series ``a0 + sum_k a_k cos(2 pi k p) + b_k sin(2 pi k p)``:
  ``pelvis_tilt pelvis_list pelvis_rot`` (rad; pelvis in ground, body-fixed
  Z-X-Y as the OpenSim pelvis joint), ``pelvis_tx pelvis_ty pelvis_tz`` (m,
  ground; ``pelvis_tx`` and ``pelvis_tz`` also have a linear part per cycle,
  ``stride``), ``hip_flexion hip_adduction hip_rotation`` (rad, femur in
  pelvis, Z-X-Y), ``knee_flexion`` (rad, positive flexed), ``ankle_flexion``
  (rad, positive dorsiflexion);
* stance channels, a half-range cosine series ``sum_k c_k cos(pi k s)`` of
  the stance phase ``s = p / stance_fraction`` in [0, 1], zero in swing:
  ``grf_x grf_y grf_z`` (ground reaction on the right foot, ground frame, in
  body weights), ``cop_x cop_y cop_z`` (centre of pressure in the foot
  frame, m at the reference height), ``free_moment_y`` (vertical free
  moment / (body weight * reference height)).

A cosine series is used in stance because the centre of pressure runs heel to
toe: its periodic extension would jump, the even extension does not.

Ground frame (OpenSim): x forward, y up, z right.  SI units and radians
inside; degrees are converted once, in :func:`read_mot`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomllib

from .anthropometry import LegGeometry

PERIODIC_CHANNELS = (
    "pelvis_tilt", "pelvis_list", "pelvis_rot", "pelvis_tx", "pelvis_ty", "pelvis_tz",
    "hip_flexion", "hip_adduction", "hip_rotation", "knee_flexion", "ankle_flexion",
)
TRANSLATION_CHANNELS = ("pelvis_tx", "pelvis_ty", "pelvis_tz")
ANGLE_CHANNELS = tuple(c for c in PERIODIC_CHANNELS if c not in TRANSLATION_CHANNELS)
STANCE_CHANNELS = ("grf_x", "grf_y", "grf_z", "cop_x", "cop_y", "cop_z", "free_moment_y")
GRAVITY = 9.80665  # m/s2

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


class GaitDataError(ValueError):
    """A gait data file or description is unusable; the message says why."""


# ---------------------------------------------------------------- series

def fourier_eval(coef: np.ndarray, phase, deriv: int = 0) -> np.ndarray:
    """Evaluate a Fourier series or its ``deriv``-th derivative with respect to phase.

    coef: (2K+1,) as [a0, a1..aK, b1..bK]; phase: scalar or array (1).
    """
    coef = np.asarray(coef, float)
    K = (coef.size - 1) // 2
    p = np.asarray(phase, float)
    w = 2.0 * math.pi * np.arange(1, K + 1)
    arg = np.multiply.outer(p, w)
    a, b = coef[1:K + 1], coef[K + 1:]
    c, s = np.cos(arg), np.sin(arg)
    if deriv == 0:
        return coef[0] + c @ a + s @ b
    # d^n/dp^n of cos and sin: cycle through (-s, -c, s, c) times w^n
    wn = w ** deriv
    r = deriv % 4
    dc = (-s, -c, s, c)[r - 1] if r else c
    ds = (c, -s, -c, s)[r - 1] if r else s
    return dc @ (a * wn) + ds @ (b * wn)


def fourier_fit(phase, values, harmonics: int, linear: bool = False):
    """Least-squares Fourier coefficients of ``values`` sampled at ``phase`` (1).

    Returns (coef (2K+1,), slope) where slope (per unit phase) is 0 unless ``linear``.
    """
    p = np.asarray(phase, float)
    w = 2.0 * math.pi * np.arange(1, harmonics + 1)
    cols = [np.ones_like(p), *np.cos(np.multiply.outer(p, w)).T, *np.sin(np.multiply.outer(p, w)).T]
    if linear:
        cols.append(p)
    A = np.column_stack(cols)
    sol = np.linalg.lstsq(A, np.asarray(values, float), rcond=None)[0]
    if linear:
        return sol[:-1], float(sol[-1])
    return sol, 0.0


def cosine_eval(coef: np.ndarray, s) -> np.ndarray:
    """Evaluate ``sum_k c_k cos(pi k s)``, k = 0..len-1, s in [0, 1]."""
    coef = np.asarray(coef, float)
    k = math.pi * np.arange(coef.size)
    return np.cos(np.multiply.outer(np.asarray(s, float), k)) @ coef


def cosine_fit(s, values, terms: int) -> np.ndarray:
    """Least-squares half-range cosine coefficients (``terms`` of them)."""
    A = np.cos(np.multiply.outer(np.asarray(s, float), math.pi * np.arange(terms)))
    return np.linalg.lstsq(A, np.asarray(values, float), rcond=None)[0]


# ---------------------------------------------------------------- cycle

@dataclass(frozen=True)
class GaitCycle:
    """One walking cycle as series coefficients (reference subject units).

    duration: s; stance_fraction: 1; reference_height: m; stride: dict of the
    per-cycle linear drift of pelvis_tx/pelvis_tz (m); periodic, stance: dicts
    channel -> coefficient array; geometry: the reference subject's LegGeometry.
    """
    duration: float
    stance_fraction: float
    reference_height: float
    geometry: LegGeometry
    periodic: dict
    stance: dict
    stride: dict = field(default_factory=dict)
    source: str = ""

    def __post_init__(self):
        problems = []
        if not (np.isfinite(self.duration) and 0.2 <= self.duration <= 5.0):
            problems.append(f"duration must be in [0.2, 5] s, got {self.duration!r}")
        if not 0.0 < self.stance_fraction < 1.0:
            problems.append(f"stance_fraction must be in (0, 1), got {self.stance_fraction!r}")
        for c in PERIODIC_CHANNELS:
            v = self.periodic.get(c)
            if v is None or np.asarray(v).size % 2 != 1 or not np.all(np.isfinite(v)):
                problems.append(f"periodic.{c}: need an odd-length finite coefficient list")
        for c in STANCE_CHANNELS:
            v = self.stance.get(c)
            if v is None or np.asarray(v).size < 1 or not np.all(np.isfinite(v)):
                problems.append(f"stance.{c}: need a non-empty finite coefficient list")
        if problems:
            raise GaitDataError("invalid gait cycle: " + "; ".join(problems))
        # stacked coefficients for fast evaluation (channels x harmonics)
        K = max((np.asarray(self.periodic[c]).size - 1) // 2 for c in PERIODIC_CHANNELS)
        A = np.zeros((len(PERIODIC_CHANNELS), K))
        B = np.zeros_like(A)
        a0 = np.zeros(len(PERIODIC_CHANNELS))
        for i, c in enumerate(PERIODIC_CHANNELS):
            v = np.asarray(self.periodic[c], float)
            k = (v.size - 1) // 2
            a0[i], A[i, :k], B[i, :k] = v[0], v[1:k + 1], v[k + 1:]
        n = max(np.asarray(self.stance[c]).size for c in STANCE_CHANNELS)
        S = np.zeros((len(STANCE_CHANNELS), n))
        for i, c in enumerate(STANCE_CHANNELS):
            v = np.asarray(self.stance[c], float)
            S[i, :v.size] = v
        slope = np.array([self.stride.get(c, 0.0) for c in PERIODIC_CHANNELS])
        object.__setattr__(self, "_stack", (a0, A, B, slope, S))

    def phase(self, t, duration: float | None = None):
        """Phase in [0, 1) of time t (s) for a cycle of ``duration`` s (default own)."""
        T = self.duration if duration is None else duration
        return np.mod(np.asarray(t, float) / T, 1.0)


@dataclass(frozen=True)
class GaitSample:
    """The cycle evaluated at one instant, scaled to a subject.

    q, qd, qdd: dict channel -> value and first/second time derivatives
    (rad, m; per s, per s2); grf: (3,) N ground frame; cop_foot: (3,) m
    foot frame; free_moment: (3,) N.m ground frame; phase: 1; in_stance: bool.
    """
    q: dict
    qd: dict
    qdd: dict
    grf: np.ndarray
    cop_foot: np.ndarray
    free_moment: np.ndarray
    phase: float
    in_stance: bool


def evaluate(cycle: GaitCycle, t: float, body_mass: float, height: float,
             duration: float | None = None, derivatives: bool = True) -> GaitSample:
    """Evaluate the cycle at time t (s, t = 0 at right heel strike).

    body_mass: kg (scales the ground reaction); height: m (scales lengths by
    height / reference_height); duration: s (cycle duration, default the
    cycle's own; angles follow phase, so speeds scale with 1/duration);
    derivatives: False skips qd, qdd (returned as empty dicts).
    """
    T = cycle.duration if duration is None else float(duration)
    scale = height / cycle.reference_height
    bw = body_mass * GRAVITY
    a0, A, B, slope, S = cycle._stack
    n_cycles = float(t) / T
    p = n_cycles % 1.0
    w = _TWO_PI_K[:A.shape[1]] if A.shape[1] <= _TWO_PI_K.size else 2.0 * math.pi * np.arange(1, A.shape[1] + 1)
    c, s = np.cos(w * p), np.sin(w * p)
    f = np.where(_IS_TRANSLATION, scale, 1.0)
    vals = f * (a0 + A @ c + B @ s + slope * n_cycles)
    q = dict(zip(PERIODIC_CHANNELS, vals.tolist()))
    qd, qdd = {}, {}
    if derivatives:
        d1 = f * ((B @ (w * c) - A @ (w * s)) + slope) / T
        d2 = -f * (A @ (w * w * c) + B @ (w * w * s)) / T ** 2
        qd = dict(zip(PERIODIC_CHANNELS, d1.tolist()))
        qdd = dict(zip(PERIODIC_CHANNELS, d2.tolist()))
    in_stance = p < cycle.stance_fraction
    if in_stance:
        st = S @ np.cos(math.pi * np.arange(S.shape[1]) * (p / cycle.stance_fraction))
        grf = bw * st[0:3]
        cop = scale * st[3:6]
        free = np.array([0.0, bw * height * st[6], 0.0])
        if grf[1] <= 0.0:   # the series may dip below zero at the very ends
            grf, free = np.zeros(3), np.zeros(3)
    else:
        grf, cop, free = np.zeros(3), np.zeros(3), np.zeros(3)
    return GaitSample(q, qd, qdd, grf, cop, free, p, bool(in_stance))


_TWO_PI_K = 2.0 * math.pi * np.arange(1, 33)
_IS_TRANSLATION = np.array([c in TRANSLATION_CHANNELS for c in PERIODIC_CHANNELS])


# ---------------------------------------------------------------- TOML io

def default_cycle_path(resources: str | None = None) -> Path:
    """Path of ``normative_gait.toml``: in FMU resources if given, else the repo's models/."""
    names = []
    if resources:
        r = Path(resources)
        names += [r / "models" / "normative_gait.toml", r / "normative_gait.toml"]
    here = Path(__file__).resolve()
    names += [here.parents[2] / "models" / "normative_gait.toml",
              here.parents[1] / "models" / "normative_gait.toml"]
    for n in names:
        if n.is_file():
            return n
    raise GaitDataError("normative_gait.toml not found; looked in: " + ", ".join(map(str, names)))


def load_cycle(path: str | Path | None = None, resources: str | None = None) -> GaitCycle:
    """Load a GaitCycle from TOML (None = bundled default). Raises GaitDataError."""
    path = default_cycle_path(resources) if path is None else Path(path)
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise GaitDataError(f"{path}: cannot read gait cycle: {exc}") from exc
    try:
        cyc, geo = data["cycle"], data["geometry"]
        geometry = LegGeometry(*(np.asarray(geo[k], float) for k in (
            "hip_in_pelvis", "knee_in_femur", "ankle_in_tibia", "heel_in_foot", "toe_in_foot")))
        periodic = {c: np.asarray(data["periodic"][c], float) for c in PERIODIC_CHANNELS}
        stance = {c: np.asarray(data["stance"][c], float) for c in STANCE_CHANNELS}
        return GaitCycle(float(cyc["duration"]), float(cyc["stance_fraction"]),
                         float(cyc["reference_height"]), geometry, periodic, stance,
                         {k: float(v) for k, v in data.get("stride", {}).items()},
                         str(data.get("source", {}).get("text", "")))
    except KeyError as exc:
        raise GaitDataError(f"{path}: missing key {exc}") from exc


def _fmt(values) -> str:
    return "[" + ", ".join(f"{float(v):.6e}" for v in np.atleast_1d(values)) + "]"


def cycle_to_toml(cycle: GaitCycle, header: str = "", extra: dict | None = None) -> str:
    """Serialize a GaitCycle to TOML text (inverse of :func:`load_cycle`)."""
    out = [header.rstrip(), ""] if header else []
    out += ["[source]", f'text = """{cycle.source}"""', ""]
    out += ["[cycle]", f"duration = {cycle.duration:.6f}  # s",
            f"stance_fraction = {cycle.stance_fraction:.6f}",
            f"reference_height = {cycle.reference_height:.4f}  # m"]
    for k, v in (extra or {}).items():
        out.append(f"{k} = {v!r}" if isinstance(v, str) else f"{k} = {float(v):.6g}")
    g = cycle.geometry
    out += ["", "[geometry]  # m, reference subject"]
    for k in ("hip_in_pelvis", "knee_in_femur", "ankle_in_tibia", "heel_in_foot", "toe_in_foot"):
        out.append(f"{k} = {_fmt(getattr(g, k))}")
    out += ["", "[stride]  # m per cycle, linear part of the pelvis translation"]
    for k, v in cycle.stride.items():
        out.append(f"{k} = {v:.6e}")
    out += ["", "[periodic]  # Fourier [a0, a1..aK, b1..bK]; rad or m"]
    out += [f"{c} = {_fmt(cycle.periodic[c])}" for c in PERIODIC_CHANNELS]
    out += ["", "[stance]  # cosine series over stance; BW, m (foot frame), 1"]
    out += [f"{c} = {_fmt(cycle.stance[c])}" for c in STANCE_CHANNELS]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- OpenSim files

def read_mot(path: str | Path) -> dict:
    """Read an OpenSim .mot/.sto table into {column: array}.

    Rotational columns are converted to radians when the header says
    ``inDegrees=yes`` (columns whose names contain ``_t`` + x/y/z translation
    suffixes, forces, moments and positions are left as they are).
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise GaitDataError(f"{path}: cannot read: {exc}") from exc
    try:
        end = next(i for i, l in enumerate(lines) if l.strip().lower() == "endheader")
    except StopIteration:
        raise GaitDataError(f"{path}: no 'endheader' line; not an OpenSim .mot file") from None
    degrees = any(l.replace(" ", "").lower() == "indegrees=yes" for l in lines[:end])
    names = lines[end + 1].split()
    try:
        data = np.loadtxt(lines[end + 2:], ndmin=2)
    except ValueError as exc:
        raise GaitDataError(f"{path}: bad numeric data: {exc}") from exc
    if data.shape[1] != len(names):
        raise GaitDataError(f"{path}: {len(names)} column names but {data.shape[1]} columns")
    table = {n: data[:, j].copy() for j, n in enumerate(names)}
    if "time" not in table:
        raise GaitDataError(f"{path}: no 'time' column; columns are {names[:10]}...")
    if degrees:
        for n in names:
            if n != "time" and not _is_length_column(n):
                table[n] = np.radians(table[n])
    return table


def _is_length_column(name: str) -> bool:
    # translations (pelvis_tx, knee_ty_r, pf_tz_r) and force-plate columns are not angles
    base = name[:-2] if name.endswith(("_r", "_l")) else name
    return base.endswith(("_tx", "_ty", "_tz")) or "force" in name or "torque" in name \
        or "moment" in name or name.endswith(("_px", "_py", "_pz"))


def kinematics_channels(ik: dict) -> dict:
    """Map an IK table (radians) to the cycle's channel names.

    Raises GaitDataError listing the accepted column names of a missing channel.
    """
    out = {}
    for c, options in MOT_NAMES.items():
        name = next((o for o in options if o in ik), None)
        if name is None:
            raise GaitDataError(f"kinematics file has no column for {c}; accepted names: {list(options)}")
        out[c] = np.asarray(ik[name], float)
        if c == "knee_flexion" and name == "knee_angle_r" and np.median(out[c]) < 0:
            out[c] = -out[c]   # gait2392 style: flexion negative
    return out


def force_sets(grf: dict) -> list:
    """Prefixes of the force sets in a GRF table (each has vx vy vz px py pz)."""
    prefixes = [n[:-2] for n in grf if n.endswith("vy")]
    return [p for p in prefixes if all(p + s in grf for s in ("vx", "vz", "px", "py", "pz"))]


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


def estimate_period(time, channels: dict, t_start: float, bounds=(0.7, 1.8)) -> float:
    """Gait period (s) of the right leg: the shift that best repeats hip, knee and ankle angles after t_start."""
    t = np.asarray(time, float)
    names = ("hip_flexion", "knee_flexion", "ankle_flexion")
    best = (np.inf, None)
    for T in np.arange(bounds[0], bounds[1], 0.0005):
        if t_start + T > t[-1]:
            break
        ts = np.linspace(max(t[0], t_start - 0.1), min(t[-1] - T, t_start + 0.2), 60)
        if ts.size < 2 or ts[-1] <= ts[0]:
            continue
        err = sum(np.mean((np.interp(ts + T, t, channels[n]) - np.interp(ts, t, channels[n])) ** 2)
                  for n in names)
        if err < best[0]:
            best = (err, T)
    if best[1] is None:
        raise GaitDataError("kinematics do not cover a whole gait cycle after heel strike "
                            f"({t_start:.3f} s); need at least {bounds[0]} s more data")
    return float(best[1])


def fit_cycle(ik: dict, grf: dict, geometry: LegGeometry, reference_height: float,
              body_weight: float | None = None, force_prefix: str | None = None,
              heel_strike: float | None = None, duration: float | None = None,
              harmonics: int = 10, stance_terms: int = 14, threshold: float = 20.0,
              source: str = ""):
    """Fit a GaitCycle to an IK table and a GRF table (both from :func:`read_mot`).

    geometry/reference_height: the subject's leg (m), used to place the
    centre of pressure in the foot frame; body_weight: N (None = mean
    vertical force of all force sets over the cycle); force_prefix: the
    right foot's force set (None = the set whose loaded centre of pressure
    lies nearest the right ankle); heel_strike: s (None = onset on that set);
    duration: s (None = estimated from right-leg kinematics); threshold: N.

    Returns (GaitCycle, info dict with the choices made).
    """
    from . import limb  # local import: limb depends on this module

    ch = kinematics_channels(ik)
    t_ik = np.asarray(ik["time"], float)
    t_g = np.asarray(grf["time"], float)
    sets = force_sets(grf)
    if not sets:
        raise GaitDataError("GRF file has no force set with vx vy vz px py pz columns")

    def ankle_at(times):
        qs = {c: np.interp(times, t_ik, ch[c]) for c in PERIODIC_CHANNELS}
        zero = np.zeros(5)
        return np.array([limb.segment_poses(geometry, {c: qs[c][i] for c in qs}, zero).p_ankle
                         for i in range(len(times))])

    # which force set carries the right foot
    if force_prefix is None:
        best = (np.inf, None)
        for pre in sets:
            for on, off in stance_intervals(t_g, grf[pre + "vy"], threshold):
                mid = np.linspace(on + 0.3 * (off - on), on + 0.6 * (off - on), 5)
                if mid[-1] > t_ik[-1] or mid[0] < t_ik[0]:
                    continue
                cop = np.column_stack([np.interp(mid, t_g, grf[pre + k]) for k in ("px", "pz")])
                d = np.mean(np.linalg.norm(ankle_at(mid)[:, [0, 2]] - cop, axis=1))
                if d < best[0]:
                    best = (d, pre)
        if best[1] is None:
            raise GaitDataError("no loaded interval of any force set lies within the kinematics")
        force_prefix = best[1]
    if force_prefix not in sets:
        raise GaitDataError(f"force_prefix {force_prefix!r} unknown; valid: {sets}")
    intervals = stance_intervals(t_g, grf[force_prefix + "vy"], threshold)
    intervals = [iv for iv in intervals if iv[0] >= t_ik[0]]
    if heel_strike is None:
        if not intervals:
            raise GaitDataError(f"force set {force_prefix!r} is never loaded above {threshold} N")
        heel_strike, toe_off = intervals[0]
    else:
        toe_off = next((off for on, off in intervals if on <= heel_strike + 0.02), None)
        if toe_off is None:
            raise GaitDataError(f"no stance of {force_prefix!r} starts at heel_strike={heel_strike}")
    if duration is None:
        duration = estimate_period(t_ik, ch, heel_strike)
    t_end = heel_strike + duration
    if t_end > t_ik[-1] + 1e-9:
        raise GaitDataError(f"kinematics end at {t_ik[-1]:.3f} s, before the cycle end {t_end:.3f} s")
    stance_fraction = (toe_off - heel_strike) / duration
    if body_weight is None:
        m = (t_g >= heel_strike) & (t_g < t_end)
        body_weight = float(np.mean(sum(grf[p + "vy"][m] for p in sets)))

    # periodic channels from the kinematics in [heel_strike, heel_strike + duration]
    m = (t_ik >= heel_strike - 1e-9) & (t_ik <= t_end + 1e-9)
    p = (t_ik[m] - heel_strike) / duration
    periodic, stride = {}, {}
    for c in PERIODIC_CHANNELS:
        linear = c in ("pelvis_tx", "pelvis_tz")
        coef, slope = fourier_fit(p, ch[c][m], harmonics, linear)
        if linear:
            stride[c] = slope
        periodic[c] = coef

    # stance channels: force in BW, COP in the foot frame of the fitted kinematics
    mg = (t_g >= heel_strike) & (t_g <= toe_off)
    tg = t_g[mg]
    s = (tg - heel_strike) / (toe_off - heel_strike)
    F = np.column_stack([grf[force_prefix + k][mg] for k in ("vx", "vy", "vz")]) / body_weight
    cop_g = np.column_stack([grf[force_prefix + k][mg] for k in ("px", "py", "pz")])
    ty = grf.get(force_prefix.replace("force", "torque") + "y")
    if ty is None:
        ty = grf.get(force_prefix.replace("force_v", "torque_") + "y", np.zeros_like(t_g))
    free = np.asarray(ty)[mg] / (body_weight * reference_height)
    stance = {"grf_x": cosine_fit(s, F[:, 0], stance_terms),
              "grf_y": cosine_fit(s, F[:, 1], stance_terms),
              "grf_z": cosine_fit(s, F[:, 2], stance_terms),
              "free_moment_y": cosine_fit(s, free, stance_terms)}
    proto = GaitCycle(duration, stance_fraction, reference_height, geometry, periodic,
                      {c: np.zeros(1) for c in STANCE_CHANNELS}, stride, source)
    loaded = F[:, 1] > 0.05
    idx = np.flatnonzero(loaded)[::10]
    cop_f = np.empty((idx.size, 3))
    for j, i in enumerate(idx):
        smp = evaluate(proto, tg[i] - heel_strike, 1.0, reference_height)
        pose = limb.segment_poses(geometry, smp.q, np.zeros(5))
        cop_f[j] = pose.R_foot.T @ (cop_g[i] - pose.p_ankle)
    cop_terms = min(8, stance_terms)
    for k, c in enumerate(("cop_x", "cop_y", "cop_z")):
        stance[c] = cosine_fit(s[idx], cop_f[:, k], cop_terms)
    cycle = GaitCycle(duration, stance_fraction, reference_height, geometry, periodic,
                      stance, stride, source)
    info = dict(force_prefix=force_prefix, heel_strike=float(heel_strike),
                toe_off=float(toe_off), duration=float(duration),
                body_weight=float(body_weight), stance_fraction=float(stance_fraction))
    return cycle, info


def cycle_from_mot(kinematics_file, grf_file, geometry: LegGeometry, reference_height: float,
                   **kwargs) -> GaitCycle:
    """Build a GaitCycle from a user's OpenSim IK .mot and GRF .mot (see :func:`fit_cycle`)."""
    cycle, _ = fit_cycle(read_mot(kinematics_file), read_mot(grf_file), geometry,
                         reference_height, source=f"{kinematics_file} + {grf_file}", **kwargs)
    return cycle
