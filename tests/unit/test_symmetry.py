"""Mirror symmetry: a knee symmetric about its sagittal plane responds symmetrically."""

import dataclasses

import numpy as np
import pytest

from knee_fmu import TibiaLoad, solve_equilibrium
from knee_fmu.mechanics.kinematics import FEMUR, PATELLA, TIBIA


def mirror_model(model):
    """The default knee made mirror-symmetric about the sagittal plane z = knee_centre.z.

    Lateral condyle = mirrored medial condyle, lateral plateau = mirrored medial plateau,
    bundles in mirrored pairs (aMCL/LCL, aACL/pACL), a central patellar tendon
    bundle, the others switched off; no wrapping.
    """
    kz = model.knee_centre[2]
    med = model.face_compartment == 0
    c_med = model.face_centre[med]
    c_lat = c_med * [1, 1, -1] + [0, 0, 2 * kz]
    face_centre = np.concatenate([c_med, c_lat])
    face_area = np.concatenate([model.face_area[med]] * 2)
    face_comp = np.concatenate([np.zeros(len(c_med), np.int8), np.ones(len(c_med), np.int8)])
    normal = model.plane_normal.copy()
    normal[1] = normal[0] * [1, 1, -1]
    offset = np.full(2, model.plane_offset[0])

    def mirror_point(body, p):
        p = np.array(p, float)
        if body == FEMUR:
            return p * [1, 1, -1] + [0, 0, 2 * kz]
        return p * [1, 1, -1]          # tibia and patella frames have their origin on the plane

    names = model.ligament_names
    idx = {n: i for i, n in enumerate(names)}
    ob, o = model.lig_origin_body.copy(), model.lig_origin.copy()
    ib, ins = model.lig_insertion_body.copy(), model.lig_insertion.copy()
    k, l0 = model.ligament_stiffness.copy(), model.ligament_slack_length.copy()
    for src, dst in (("aMCL", "LCL"), ("aACL", "pACL")):
        s, d = idx[src], idx[dst]
        ob[d], ib[d] = ob[s], ib[s]
        o[d], ins[d] = mirror_point(ob[s], o[s]), mirror_point(ib[s], ins[s])
        k[d], l0[d] = k[s], l0[s]
    c = idx["PTc"]
    o[c, 2], ins[c, 2] = 0.0, 0.0
    keep = {"aMCL", "LCL", "aACL", "pACL", "PTc"}
    k = np.where([n in keep for n in names], k, 0.0)
    assert ob[c] == PATELLA and ib[c] == TIBIA
    return dataclasses.replace(
        model, face_centre=face_centre, face_area=face_area, face_compartment=face_comp,
        plane_normal=normal, plane_offset=offset, lig_origin_body=ob, lig_origin=o, lig_insertion_body=ib,
        lig_insertion=ins, ligament_stiffness=k, ligament_slack_length=l0, lig_wrap=np.full(len(names), -1),
        patella_lateral=kz, quad_patella_point=model.quad_patella_point * [1, 1, 0],
        quad_femur_point=np.array([*model.quad_femur_point[:2], kz]))


@pytest.fixture(scope="module")
def symmetric(model):
    m = mirror_model(model)
    return m, solve_equilibrium(m, np.radians(20.0), 100.0)


def test_unloaded_symmetric_knee_stays_in_the_plane(symmetric):
    m, res = symmetric
    # adduction and internal rotation [rad], lateral translation [m] vanish by symmetry
    assert abs(res.q[1]) < 1e-7 and abs(res.q[2]) < 1e-7 and abs(res.q[5]) < 1e-9
    # both compartments carry the same load [N]
    assert res.contact["medial"].force == pytest.approx(res.contact["lateral"].force, rel=1e-6)
    assert res.contact["medial"].force > 1.0


@pytest.mark.parametrize("moment, index", [((0.0, 3.0, 0.0), 2), ((5.0, 0.0, 0.0), 1)])
def test_mirrored_loads_give_mirrored_responses(symmetric, moment, index):
    m, base = symmetric
    plus = solve_equilibrium(m, base.q[0], 100.0, load=TibiaLoad(moment=moment), warm_start=base)
    minus = solve_equilibrium(m, base.q[0], 100.0, load=TibiaLoad(moment=tuple(-x for x in moment)), warm_start=base)
    assert plus.q[index] > 1e-4
    assert plus.q[index] == pytest.approx(-minus.q[index], rel=1e-4)
    assert plus.q[5] == pytest.approx(-minus.q[5], rel=1e-4, abs=1e-9)
    assert plus.q[3] == pytest.approx(minus.q[3], rel=1e-4, abs=1e-9)
    assert plus.contact["medial"].force == pytest.approx(minus.contact["lateral"].force, rel=1e-4)
