"""Fitting a :class:`~.cycle.GaitCycle` to a user's OpenSim IK and GRF tables (least-squares series fits)."""

from __future__ import annotations

import numpy as np

from . import limb
from .anthropometry import LegGeometry
from .cycle import PERIODIC_CHANNELS, STANCE_CHANNELS, GaitCycle, GaitDataError, evaluate
from .opensim import force_sets, kinematics_channels, read_mot, stance_intervals
from .series import cosine_fit, fourier_fit

#: m, largest mid-stance distance of the centre of pressure from the right ankle for a right-foot stance
RIGHT_FOOT_COP_DISTANCE = 0.25
#: s, accepted gait cycle durations
PERIOD_BOUNDS = (0.7, 1.8)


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


def loaded_stances(ik: dict, grf: dict, geometry: LegGeometry, threshold: float = 20.0, channels: dict | None = None) -> list:
    """Every loaded interval of every force set within the kinematics, nearest the right ankle first.

    Returns [(d, prefix, on, off)]: d the mean distance (m) of the loaded centre of pressure from the right
    ankle early in the stance (the right foot's stances are the near ones), on/off in s.
    channels: :func:`~.opensim.kinematics_channels` of ``ik`` (None = from the names).
    """
    ch = channels if channels is not None else kinematics_channels(ik)
    t_ik = np.asarray(ik["time"], float)
    t_g = np.asarray(grf["time"], float)

    def ankle_at(times):
        rows = np.zeros((len(times), limb.ROW_WIDTH))
        for i, c in enumerate(PERIODIC_CHANNELS):
            rows[:, i] = np.interp(times, t_ik, ch[c])
        return limb.chain_poses(geometry, rows, np.zeros((len(times), 3))).p_ankle

    loaded = []
    for pre in force_sets(grf):
        for on, off in stance_intervals(t_g, grf[pre + "vy"], threshold):
            mid = np.linspace(on + 0.05 * (off - on), on + 0.6 * (off - on), 12)
            mid = mid[(mid >= t_ik[0]) & (mid <= t_ik[-1])]   # a stance the kinematics only partly cover counts too
            if mid.size < 3:
                continue
            cop = np.column_stack([np.interp(mid, t_g, grf[pre + k]) for k in ("px", "pz")])
            d = float(np.mean(np.linalg.norm(ankle_at(mid)[:, [0, 2]] - cop, axis=1)))
            loaded.append((d, pre, float(on), float(off)))
    return sorted(loaded)


def right_foot_stances(loaded: list) -> list:
    """The right foot's stances among :func:`loaded_stances`: [(on, off, prefix, d)] by time."""
    if not loaded:
        return []
    near = min(loaded)[0]
    return sorted((on, off, pre, d) for d, pre, on, off in loaded if d <= max(RIGHT_FOOT_COP_DISTANCE, 1.5 * near))


# Longer than 80 lines: one fit in the order of its data (period and heel strike, the force set, kinematics harmonics,
# stance loads); each step is a helper (loaded_stances, estimate_period, fourier_fit, cosine_fit, segment_poses) and the
# rest is their wiring.
def fit_cycle(ik: dict, grf: dict, geometry: LegGeometry, reference_height: float,
              body_weight: float | None = None, force_prefix: str | None = None,
              heel_strike: float | None = None, duration: float | None = None,
              harmonics: int = 10, stance_terms: int = 14, threshold: float = 20.0,
              source: str = "", flexion: dict | None = None):
    """Fit a GaitCycle to an IK table and a GRF table (both from :func:`read_mot`).

    geometry/reference_height: the subject's leg (m), used to place the
    centre of pressure in the foot frame; body_weight: N (None = mean
    vertical force of all force sets over the cycle); force_prefix: the
    right foot's force set (None = the set whose loaded centre of pressure
    lies nearest the right ankle); heel_strike: s (None = onset on that set);
    duration: s (None = to the next right heel strike in the GRF, any force
    set, else estimated from right-leg kinematics); threshold: N; flexion: the
    knee flexion column and sign (:func:`~.opensim.knee_flexion_source`; None = from the names).
    The stance is the one of ``force_prefix`` that contains ``heel_strike`` (within 20 ms of its onset).

    Returns (GaitCycle, info dict with the choices made).
    """
    ch = kinematics_channels(ik, flexion)
    t_ik = np.asarray(ik["time"], float)
    t_g = np.asarray(grf["time"], float)
    sets = force_sets(grf)
    if not sets:
        raise GaitDataError("GRF file has no force set with vx vy vz px py pz columns")

    loaded = loaded_stances(ik, grf, geometry, threshold, ch)
    if force_prefix is None:
        if not loaded:
            raise GaitDataError("no loaded interval of any force set lies within the kinematics")
        force_prefix = min(loaded)[1]
    if force_prefix not in sets:
        raise GaitDataError(f"force_prefix {force_prefix!r} unknown; valid: {sets}")
    intervals = stance_intervals(t_g, grf[force_prefix + "vy"], threshold)
    intervals = [iv for iv in intervals if iv[0] >= t_ik[0]]
    if heel_strike is None:
        if not intervals:
            raise GaitDataError(f"force set {force_prefix!r} is never loaded above {threshold} N")
        heel_strike, toe_off = intervals[0]
    else:
        toe_off = next((off for on, off in intervals if on - 0.02 <= heel_strike < off), None)
        if toe_off is None:
            raise GaitDataError(f"no stance of {force_prefix!r} starts at heel_strike={heel_strike}")
    cycle_from = "given"
    if duration is None:
        # heel strike to the next right heel strike on any force set; else the kinematics' period
        right_on = [on for on, _, _, _ in right_foot_stances(loaded)]
        nxt = next((on for on in right_on if on > toe_off - 1e-9), None)
        if nxt is not None and PERIOD_BOUNDS[0] <= nxt - heel_strike <= PERIOD_BOUNDS[1]:
            duration, cycle_from = nxt - heel_strike, "grf"
        else:
            duration, cycle_from = estimate_period(t_ik, ch, heel_strike, PERIOD_BOUNDS), "kinematics"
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
    info = dict(force_prefix=force_prefix, heel_strike=float(heel_strike), cycle_end=float(t_end), cycle_from=cycle_from,
                toe_off=float(toe_off), duration=float(duration),
                body_weight=float(body_weight), stance_fraction=float(stance_fraction))
    return cycle, info


def cycle_from_mot(kinematics_file, grf_file, geometry: LegGeometry, reference_height: float,
                   **kwargs) -> GaitCycle:
    """Build a GaitCycle from a user's OpenSim IK .mot and GRF .mot (see :func:`fit_cycle`)."""
    cycle, _ = fit_cycle(read_mot(kinematics_file), read_mot(grf_file), geometry,
                         reference_height, source=f"{kinematics_file} + {grf_file}", **kwargs)
    return cycle
