"""Segment inertial parameters of the right leg scaled to body mass and height.

Mass fractions, centre-of-mass positions and radii of gyration are the
adjusted Zatsiorsky-Seluyanov parameters of de Leva (1996), "Adjustments to
Zatsiorsky-Seluyanov's segment inertia parameters", J Biomech 29:1223-1230,
Table 4 (shank to the sphyrion, i.e. close to the ankle joint centre).
Segment lengths are not taken from de Leva: they are the limb geometry of
the reference subject (see ``models/normative_gait.toml``, ``[geometry]``)
scaled by ``height / reference_height`` so that the segments join where the
measured kinematics put them.

Frames: each segment frame has x anterior, y superior (along the segment,
proximal), z to the right, as the OpenSim femur/tibia frames.  The inertia
tensor is principal in these axes: sagittal radius about z, transverse
radius about x, longitudinal radius about y.  Units: kg, m, kg.m2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import InputError

#: de Leva (1996) Table 4 per sex and segment:
#: (mass fraction of body mass, COM from the proximal joint as a fraction of
#: the segment length, r_sagittal, r_transverse, r_longitudinal as fractions
#: of the segment length).  The foot is measured from the heel.
DE_LEVA_1996 = {
    "female": {
        "pelvis": (0.1247, 0.4920, 0.433, 0.402, 0.444),
        "thigh": (0.1478, 0.3612, 0.369, 0.364, 0.162),
        "shank": (0.0481, 0.4352, 0.267, 0.263, 0.092),
        "foot": (0.0129, 0.4014, 0.299, 0.279, 0.139),
    },
    "male": {
        "pelvis": (0.1117, 0.6115, 0.615, 0.551, 0.587),
        "thigh": (0.1416, 0.4095, 0.329, 0.329, 0.149),
        "shank": (0.0433, 0.4395, 0.251, 0.246, 0.102),
        "foot": (0.0137, 0.4415, 0.257, 0.245, 0.124),
    },
}

SEGMENTS = ("pelvis", "thigh", "shank", "foot")
BODY_MASS_RANGE = (20.0, 250.0)   # kg
HEIGHT_RANGE = (1.0, 2.5)         # m


@dataclass(frozen=True)
class Segment:
    """Inertial parameters of one rigid segment.

    mass: kg; com: (3,) m, COM in the segment frame; inertia: (3, 3) kg.m2
    about the COM in the segment frame.
    """
    name: str
    mass: float
    com: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class LegGeometry:
    """Joint positions of the right leg (m), each in its parent segment frame.

    hip_in_pelvis: hip joint centre in the pelvis frame.
    knee_in_femur: tibia origin (knee centre, full extension) in the femur frame.
    ankle_in_tibia: ankle joint centre in the tibia frame.
    heel_in_foot, toe_in_foot: heel and toe-tip points in the foot frame
    (foot frame origin at the ankle centre, axes as the tibia at zero ankle angle).
    """
    hip_in_pelvis: np.ndarray
    knee_in_femur: np.ndarray
    ankle_in_tibia: np.ndarray
    heel_in_foot: np.ndarray
    toe_in_foot: np.ndarray

    def scaled(self, factor: float) -> "LegGeometry":
        """Return the geometry with every length multiplied by ``factor`` (1)."""
        return LegGeometry(*(factor * np.asarray(v, float) for v in (
            self.hip_in_pelvis, self.knee_in_femur, self.ankle_in_tibia,
            self.heel_in_foot, self.toe_in_foot)))


@dataclass(frozen=True)
class LegSegments:
    """Inertial model of the right leg: four segments and their geometry."""
    body_mass: float
    height: float
    sex: str
    geometry: LegGeometry
    pelvis: Segment
    thigh: Segment
    shank: Segment
    foot: Segment


def _check_range(name, value, lo, hi):
    value = float(value)
    if not np.isfinite(value) or not lo <= value <= hi:
        raise InputError(f"{name} must be in [{lo}, {hi}], got {value!r}")
    return value


def _segment(name, mass, origin_to_com, length, radii):
    # principal inertia: sagittal about z, transverse about x, longitudinal about y
    r_sag, r_tr, r_long = radii
    inertia = mass * np.diag([(r_tr * length) ** 2, (r_long * length) ** 2,
                              (r_sag * length) ** 2])
    return Segment(name, mass, np.asarray(origin_to_com, float), inertia)


def leg_segments(body_mass: float, height: float, geometry: LegGeometry,
                 reference_height: float, sex: str = "female") -> LegSegments:
    """Scale de Leva's parameters to a subject.

    body_mass: kg, in BODY_MASS_RANGE; height: m, in HEIGHT_RANGE;
    geometry: the reference subject's LegGeometry (m) at ``reference_height`` (m);
    sex: "female" or "male" (selects the de Leva table).

    Raises ValueError naming the field and its allowed range.
    """
    body_mass = _check_range("body_mass", body_mass, *BODY_MASS_RANGE)
    height = _check_range("height", height, *HEIGHT_RANGE)
    reference_height = _check_range("reference_height", reference_height, *HEIGHT_RANGE)
    if sex not in DE_LEVA_1996:
        raise InputError(f"sex must be one of {sorted(DE_LEVA_1996)}, got {sex!r}")
    table = DE_LEVA_1996[sex]
    geo = geometry.scaled(height / reference_height)

    segs = {}
    # pelvis: origin at the pelvis frame origin, COM taken midway towards the hips
    # (the lower trunk's de Leva length runs from the navel to the hip centres)
    frac, com, *radii = table["pelvis"]
    l_pelvis = float(np.linalg.norm(geo.hip_in_pelvis[:2])) * 2.0
    segs["pelvis"] = _segment("pelvis", frac * body_mass,
                              [0.0, geo.hip_in_pelvis[1] * 0.5, 0.0], l_pelvis, radii)
    # thigh: hip centre -> knee centre
    frac, com, *radii = table["thigh"]
    segs["thigh"] = _segment("thigh", frac * body_mass, com * geo.knee_in_femur,
                             float(np.linalg.norm(geo.knee_in_femur)), radii)
    # shank: knee centre -> ankle centre
    frac, com, *radii = table["shank"]
    segs["shank"] = _segment("shank", frac * body_mass, com * geo.ankle_in_tibia,
                             float(np.linalg.norm(geo.ankle_in_tibia)), radii)
    # foot: heel -> toe tip, COM on that line, frame origin at the ankle
    frac, com, *radii = table["foot"]
    heel, toe = geo.heel_in_foot, geo.toe_in_foot
    segs["foot"] = _segment("foot", frac * body_mass, heel + com * (toe - heel),
                            float(np.linalg.norm(toe - heel)), radii)
    return LegSegments(body_mass, height, sex, geo, **segs)
