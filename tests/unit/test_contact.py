"""Elastic-foundation contact against the plateau planes: analytic cases through the compiled kernel."""

import dataclasses

import numpy as np
import pytest

from knee_fmu.mechanics.assembly import MISC_CONTACT_FORCE, MISC_CONTACT_MOMENT
from knee_fmu.mechanics.contact import face_energy, face_force
from knee_fmu.solve import elements as contact
from knee_fmu.solve.equilibrium import element_results, potential_energies, residual


def flat_patch_model(model, depth, side=0, n=10, edge=0.001):
    """A flat square patch of n x n faces of area edge^2, parallel to a plateau, `depth` below it
    (all faces in compartment `side`)."""
    normal = model.plane_normal[side]
    # two in-plane unit vectors
    u = np.cross(normal, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    centre_T = normal * (model.plane_offset[side] - depth) + 0.01 * u
    g = (np.arange(n) - (n - 1) / 2) * edge
    pts = centre_T + g[:, None, None] * u + g[None, :, None] * v
    centres = pts.reshape(-1, 3) + model.knee_centre          # tibia frame = femur frame at q = 0
    return dataclasses.replace(model, face_centre=centres, face_area=np.full(n * n, edge * edge),
                               face_compartment=np.full(n * n, side, dtype=np.int8)), centre_T


def test_face_law_values():
    # F = k A d = 1e11 * 1e-6 * 1e-4 = 10 N; energy k A d^2 / 2 = 5e-4 J
    assert face_force(1e11, 1e-6, 1e-4) == pytest.approx(10.0, rel=1e-12)
    assert face_energy(1e11, 1e-6, 1e-4) == pytest.approx(5e-4, rel=1e-12)


@pytest.mark.parametrize("depth", [1e-5, 2e-4])
def test_flat_patch_force_and_centre_of_pressure(model, depth):
    m, centre_T = flat_patch_model(model, depth)
    q = np.zeros(7)
    q[6] = -0.38
    _, con, misc = element_results(m, q, 0.0)
    summary = contact.compartments(con)["medial"]
    area = 100 * 1e-6
    # [N] F = k A d
    assert summary.force == pytest.approx(m.cartilage_stiffness * area * depth, rel=1e-9)
    assert summary.area == pytest.approx(area)
    assert summary.faces == 100
    assert summary.peak_pressure == pytest.approx(m.cartilage_stiffness * depth, rel=1e-9)
    np.testing.assert_allclose(summary.cop, centre_T + depth * m.plane_normal[0], atol=1e-12)
    assert contact.compartments(con)["lateral"].force == 0.0
    # the force on the tibia points along -normal (tibia frame = femur frame at q = 0) and acts at the patch
    f = misc[MISC_CONTACT_FORCE:MISC_CONTACT_FORCE + 3]
    np.testing.assert_allclose(f, -summary.force * m.plane_normal[0], rtol=1e-9)
    r = centre_T + m.knee_centre - (m.knee_centre + q[3:6])
    np.testing.assert_allclose(misc[MISC_CONTACT_MOMENT:MISC_CONTACT_MOMENT + 3], np.cross(r, f), rtol=1e-7, atol=1e-12)


def test_patch_above_plane_carries_nothing(model):
    m, _ = flat_patch_model(model, -1e-4)
    q = np.zeros(7)
    q[6] = -0.38
    _, con, misc = element_results(m, q, 0.0)
    assert np.all(con == 0) and np.all(misc[MISC_CONTACT_FORCE:MISC_CONTACT_MOMENT + 3] == 0)


def test_planes_just_touch_in_full_extension(model):
    depth = contact.face_depths(model, np.zeros(7))
    for ci in (0, 1):
        assert depth[model.face_compartment == ci].max() == pytest.approx(0.0, abs=1e-12)


def test_plateau_slopes():
    from knee_fmu import load_model
    from knee_fmu.model.loader import default_model_path

    # the seed's slopes live in the seed-planes model; the default's are fitted (tests/test_model_files.py)
    med, lat = load_model(default_model_path().parent / "seed_planes_knee.toml").plane_normal
    # lateral 7 deg posterior slope: normal tilts anteriorly by 7 deg ... i.e. n_x / n_y = -tan(7 deg)
    assert -lat[0] / lat[1] == pytest.approx(np.tan(np.radians(7.0)))
    assert -med[0] / med[1] == pytest.approx(np.tan(np.radians(2.0)))
    # medial plateau descends medially (-z), lateral descends laterally (+z)
    assert med[2] < 0 < lat[2]


def test_contact_generalized_forces_are_minus_energy_gradient(model, unloaded_30):
    """Contact alone (bundles and vastii off): Q = -dV/dq with V the foundation energy."""
    m = dataclasses.replace(model, ligament_stiffness=np.zeros_like(model.ligament_stiffness))
    q = unloaded_30.q.copy()
    q[4] += 2e-4       # lift the tibia 0.2 mm into the femur: both compartments loaded
    r = residual(m, q, 0.0)
    assert np.abs(r[2:5]).max() > 10.0
    h = 1e-9
    for j in range(1, 7):
        dq = np.zeros(7)
        dq[j] = h
        dV = (potential_energies(m, q + dq, 0.0)[1] - potential_energies(m, q - dq, 0.0)[1]) / (2 * h)
        assert r[j - 1] == pytest.approx(-dV, rel=1e-5, abs=1e-3)
