"""The elements at model level (Python API over :mod:`knee_fmu.mechanics`): contact per compartment, the poses of the
bodies, the bundles' lengths and energies, the extensor's moment arm. Real results from the compiled kernels; the laws
themselves are in :mod:`knee_fmu.mechanics` (contact, kinematics, ligaments, extensor).

Coordinates q (7,): flexion, adduction, internal_rotation (rad), anterior, superior, lateral (m, translation of the tibia
origin from the knee centre in the femur frame) and patella (m, the patella's distal pole height, femur y). Tibia
orientation, body-fixed Z-X-Y: R = Rz(-flexion) Rx(adduction) Ry(internal_rotation) (:mod:`knee_fmu.core.rotations`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.constants import COMPARTMENTS
from ..mechanics import assembly as _asm
from ..mechanics import contact as _con
from ..mechanics import kinematics as _kin
from ..mechanics.assembly import (
    CON_AREA,
    CON_COP_X,
    CON_COP_Z,
    CON_FACES,
    CON_FORCE,
    CON_MENISCUS,
    CON_PEAK,
    LIG_FLEXION_ARM,
    LIG_PATELLA_ARM,
    LIG_TENSION,
    MISC_QUAD_ARM,
)
from ..mechanics.data import make_data
from ..mechanics.kinematics import PATELLA
from ..model.bundle_paths import packed_bundle_lengths, packed_wrap_clearance, reference_pose
from ..model.loader import pack

FREE = np.arange(1, 7)          # indices of the coordinates solved for (flexion is prescribed)
N_COORD = 7


def poses(model, q):
    """Real poses at coordinates q (7,): tibia R (3,3), origin (3,), E (3,3); patella pole (3,) and tilt (rad).

    The tilt is the patella's rotation about -z (femur frame).
    """
    m = pack(model)
    q = np.asarray(q, complex)
    ps = _kin.pose(m, q)
    tilt = _kin.patella_path(q[6], m.pat_c, m.pat_r, m.pat_ratio, m.pat_lat)[2]
    return (np.real(np.reshape(ps.R, (3, 3))), np.real(np.array(ps.p)), np.real(np.reshape(ps.E, (3, 3))),
            np.real(np.array(ps.pole)), float(np.real(tilt)))


# contact

@dataclass(frozen=True)
class CompartmentContact:
    force: float             # N, normal force on the tibia plateau (magnitude)
    cop: np.ndarray          # (3,) m, centre of pressure on the tibial surface, tibia frame (NaN without contact)
    area: float              # m2, loaded area
    peak_pressure: float     # Pa
    faces: int               # faces in contact
    meniscus_force: float = 0.0   # N, the meniscal rims' part of ``force`` (0 in a model without menisci)

    @property
    def mean_pressure(self) -> float:
        """Pa, force over loaded area (0 without contact)."""
        return self.force / self.area if self.area > 0 else 0.0


def compartments(record):
    """'medial'/'lateral' -> CompartmentContact from a contact record (2, N_CON_COLS)."""
    out = {}
    for ci, side in enumerate(COMPARTMENTS):
        f = record[ci, CON_FORCE]
        cop = record[ci, CON_COP_X:CON_COP_Z + 1] / f if f > 0 else np.full(3, np.nan)
        out[side] = CompartmentContact(float(f), cop, float(record[ci, CON_AREA]), float(record[ci, CON_PEAK]),
                                       int(record[ci, CON_FACES]), float(record[ci, CON_MENISCUS]))
    return out


def face_depths(model, q):
    """Penetration depth (m) of every femoral face centre below its tibial surface (plateau plane, or the height field
    along its local normal; -inf over no data) at coordinates q (7,)."""
    m = pack(model)
    R, p, _ = _kin.tibia_pose(np.asarray(q, complex), m.knee_centre)
    if m.surf_kind == 1:
        out = np.full(len(m.face_comp), -np.inf)
        for i, (ci, c) in enumerate(zip(m.face_comp, m.face_centre)):
            t = _con.to_tibia(R, c[0] - p[0], c[1] - p[1], c[2] - p[2])
            ok, d = _con.surface_face(m.surf_h, ci, m.surf_origin[ci, 0], m.surf_origin[ci, 1], m.surf_step, m.surf_bound[ci, 4], t)[:2]
            if ok:
                out[i] = d.real
        return out
    rn = _con.plane_normals(R, m.plane_normal)
    return np.array([_con.face_depth(m.plane_offset[ci], rn[ci], tuple(c), p)[0].real
                     for ci, c in zip(m.face_comp, m.face_centre)])


# ligament bundles

def bundle_lengths(model, q):
    """Path lengths (m) of every bundle at coordinates q (7,) or (n, 7) (shape (n_lig,) or (n, n_lig))."""
    return packed_bundle_lengths(pack(model), q)


def reference_lengths(model):
    """Bundle path lengths (m) at :func:`reference_pose`.

    Patellar bundles are measured with the patella at the middle of its allowed range;
    they are normally given a slack length directly.
    """
    return bundle_lengths(model, reference_pose(model))


def wrap_clearance(model, q):
    """Distance (m) of each end (origin, insertion) of each bundle from its wrap sphere's surface, (n_lig, 2);
    negative inside the sphere, NaN for bundles that do not wrap."""
    return packed_wrap_clearance(pack(model), model.lig_wrap, q)


def potential_energy(model, q):
    """Total strain energy (J) of all bundles at coordinates q (7,)."""
    m = pack(model)
    return float(np.real(_asm.potential_energy(m, make_data(m), np.asarray(q, complex), 0.0)[0]))


# extensor mechanism

def patellar_tendon_indices(model):
    return np.nonzero((model.lig_origin_body == PATELLA) | (model.lig_insertion_body == PATELLA))[0]


def extensor_moment_arm(model, lig, misc):
    """Effective moment arm (m) of the vastii force about the flexion axis, from the element records.

    d(extension moment on the tibia) / d(vastii force): the patellar tendon's moment arm about the
    flexion axis times the patellar lever ratio (tendon force / vastii force) of the patella's
    equilibrium on its path. Tendon bundles share load in proportion to their tension (equally
    when all are slack).
    """
    pt = patellar_tendon_indices(model)
    tension = lig[pt, LIG_TENSION]
    w = tension / tension.sum() if tension.sum() > 0 else np.full(len(pt), 1.0 / len(pt))
    return float(np.dot(w, lig[pt, LIG_FLEXION_ARM]) * misc[MISC_QUAD_ARM] / np.dot(w, lig[pt, LIG_PATELLA_ARM]))
