"""The gait cycle: one walking cycle held as compact series, evaluated at an instant for a subject.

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
inside; degrees are converted once, in :func:`.opensim.read_mot`.
Read and written as TOML by :mod:`.cycle_toml`, fitted to OpenSim files by :mod:`.fitting`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..core.constants import GRAVITY
from ..core.errors import KneeFmuError
from .anthropometry import LegGeometry

PERIODIC_CHANNELS = (
    "pelvis_tilt", "pelvis_list", "pelvis_rot", "pelvis_tx", "pelvis_ty", "pelvis_tz",
    "hip_flexion", "hip_adduction", "hip_rotation", "knee_flexion", "ankle_flexion",
)
TRANSLATION_CHANNELS = ("pelvis_tx", "pelvis_ty", "pelvis_tz")
ANGLE_CHANNELS = tuple(c for c in PERIODIC_CHANNELS if c not in TRANSLATION_CHANNELS)
STANCE_CHANNELS = ("grf_x", "grf_y", "grf_z", "cop_x", "cop_y", "cop_z", "free_moment_y")


class GaitDataError(KneeFmuError, ValueError):
    """A gait data file or description is unusable; the message says why."""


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
