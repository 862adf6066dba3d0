"""Equilibrium solver: exact Jacobian, residual at the solution, errors."""

import numpy as np
import pytest

from knee_fmu import EquilibriumError, TibiaLoad, check_jacobian, solve_equilibrium
from knee_fmu.equilibrium import residual


def test_jacobian_matches_finite_differences(model, unloaded_30):
    # loose: a face entering contact within the finite-difference step makes the difference quotient
    # jump (the exact Jacobian is checked to round-off against the numpy reference below)
    err, scale = check_jacobian(model, unloaded_30.q, model.quadriceps_tone, step=1e-8)
    assert err < 1e-2 * scale
    loaded = solve_equilibrium(model, unloaded_30.q[0], load=TibiaLoad(force=(100.0, 0.0, 0.0)), warm_start=unloaded_30)
    err, scale = check_jacobian(model, loaded.q, model.quadriceps_tone, TibiaLoad(force=(100.0, 0.0, 0.0)), step=1e-8)
    assert err < 1e-2 * scale


def test_residual_vanishes_at_solution(model, unloaded_30):
    r = residual(model, unloaded_30.q, model.quadriceps_tone)
    assert np.all(np.abs(r[2:]) <= 1e-3)     # forces [N]
    assert np.all(np.abs(r[:2]) <= 1e-4)     # moments [N.m]


def test_loaded_equilibrium_balances_the_load(model, unloaded_30):
    load = TibiaLoad(force=(100.0, 0.0, 0.0))
    res = solve_equilibrium(model, unloaded_30.q[0], load=load, warm_start=unloaded_30)
    # the knee structures' reaction cancels the external load in the free directions
    assert res.reaction_force[0] == pytest.approx(-100.0, abs=0.05)
    # an anterior load moves the tibia anteriorly
    assert res.q[3] > unloaded_30.q[3]


def test_warm_start_is_deterministic(model, unloaded_30):
    a = solve_equilibrium(model, np.radians(31.0), warm_start=unloaded_30.q)
    b = solve_equilibrium(model, np.radians(31.0), warm_start=unloaded_30.q)
    assert np.array_equal(a.q, b.q)


def test_non_convergence_raises_with_residual(model):
    with pytest.raises(EquilibriumError) as err:
        solve_equilibrium(model, np.radians(30.0), max_iterations=1)
    assert err.value.residual is not None and err.value.last_iterate.shape == (7,)


@pytest.mark.parametrize("kwargs, field", [
    (dict(flexion=float("nan")), "knee.flexion"),
    (dict(flexion=3.0), "knee.flexion"),
    (dict(flexion=0.2, quadriceps_force=-1.0), "quadriceps.force"),
    (dict(flexion=0.2, load=TibiaLoad(force=(float("inf"), 0, 0))), "tibia.load.force"),
])
def test_bad_inputs_name_the_field(model, kwargs, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        solve_equilibrium(model, **kwargs)


@pytest.mark.parametrize("offset, load", [
    (np.zeros(7), TibiaLoad()),
    (np.array([0, 0.01, 0.02, 0.001, -0.0005, 0.0003, 0.001]), TibiaLoad((100.0, 20.0, -5.0), (1.0, 5.0, -2.0))),
    (np.array([0, -0.02, -0.05, -0.002, 0.0002, 0.001, -0.002]), TibiaLoad((-100.0, 0.0, 0.0), (-10.0, 0.0, 0.0))),
])
def test_compiled_kernel_matches_the_element_functions(model, unloaded_30, offset, load):
    from knee_fmu.equilibrium import reference_residual_and_jacobian, residual_and_jacobian

    q = unloaded_30.q + offset
    r_ref, j_ref = reference_residual_and_jacobian(model, q, 300.0, load)
    r_fast, j_fast = residual_and_jacobian(model, q, 300.0, load)
    np.testing.assert_allclose(r_fast, r_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(j_fast, j_ref, rtol=1e-9, atol=1e-6)


def test_compiled_kernel_matches_with_mcl_wrapping(model):
    """Near extension the superficial MCL bundles wrap the epicondyle sphere."""
    from knee_fmu.equilibrium import reference_residual_and_jacobian, residual_and_jacobian
    from knee_fmu.kinematics import kinematics
    from knee_fmu.ligaments import bundle_paths

    q = np.array([np.radians(5.0), 0.0, 0.01, 0.0, 0.0002, 0.0, -0.38])
    a, b, length, _, _ = bundle_paths(model, kinematics(model, q))
    straight = np.linalg.norm(b - a, axis=-1)[0]
    wraps = np.nonzero(length[0] > straight + 1e-9)[0]
    assert len(wraps) > 0, "test pose should make at least one bundle wrap"
    r_ref, j_ref = reference_residual_and_jacobian(model, q, 50.0)
    r_fast, j_fast = residual_and_jacobian(model, q, 50.0)
    np.testing.assert_allclose(r_fast, r_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(j_fast, j_ref, rtol=1e-9, atol=1e-6)


def test_result_matches_the_element_functions(model):
    """The compiled result post-processing equals the numpy element functions."""
    from knee_fmu import contact, extensor, ligaments
    from knee_fmu.kinematics import kinematics, tibia_wrench

    res = solve_equilibrium(model, np.radians(20.0), 200.0, load=TibiaLoad((30.0, 0.0, 0.0), (0.0, 1.0, 2.0)))
    kin = kinematics(model, res.q)
    lig = ligaments.ligament_forces(model, kin)
    np.testing.assert_allclose(res.ligament_force, np.real(lig.force[0]), rtol=1e-10, atol=1e-9)
    Qc, faces, depth, f, c_T = contact.contact_forces(model, kin)
    summary = contact.compartment_summary(model, faces, depth, f, c_T)
    for side in ("medial", "lateral"):
        assert res.contact[side].force == pytest.approx(summary[side].force, rel=1e-10)
        np.testing.assert_allclose(res.contact[side].cop, summary[side].cop, atol=1e-12)
        assert res.contact[side].area == pytest.approx(summary[side].area, rel=1e-12)
    n_F = np.einsum("ij,nj->ni", kin.R_FT[0], model.plane_normal[model.face_compartment[faces]])
    f_lig, m_lig = tibia_wrench(kin, lig.tibia_points, lig.tibia_forces)
    f_con, m_con = tibia_wrench(kin, model.face_centre[faces][None], -(np.real(f[0])[:, None] * n_F)[None])
    np.testing.assert_allclose(res.reaction_force, f_lig + f_con, atol=1e-8)
    np.testing.assert_allclose(res.reaction_moment, m_lig + m_con, atol=1e-9)
    # flexion moment: generalized force of ligaments and contact on the flexion coordinate
    assert res.flexion_moment == pytest.approx(float(np.real(lig.generalized[0, 0] + Qc[0, 0])), abs=1e-9)
    pt = extensor.patellar_tendon_indices(model)
    assert res.extensor_moment_arm == pytest.approx(extensor.extensor_moment_arm(model, kin, res.ligament_force[pt]), rel=1e-9)
    # the external load is balanced by the knee structures in the free directions
    assert res.reaction_force[0] == pytest.approx(-30.0, abs=0.01)


def test_scalar_rotation_equals_batched():
    from knee_fmu.kinematics import rotation_zxy

    angles = (0.3, -0.2, 0.7)
    batched = rotation_zxy(*[np.array([a]) for a in angles])[0]
    np.testing.assert_allclose(rotation_zxy(*angles), batched, atol=1e-15)


def test_tibia_pose_in_ground_composes_femur_and_knee(model, unloaded_30):
    from knee_fmu.kinematics import euler_zxy, kinematics, rotation_zxy
    from knee_fmu.outputs import tibia_pose_in_ground

    p, angles = tibia_pose_in_ground(model, unloaded_30.q, (0.1, 0.9, -0.05), (0.2, 0.05, -0.1))
    kin = kinematics(model, unloaded_30.q)
    R_GF = rotation_zxy(0.2, 0.05, -0.1)
    np.testing.assert_allclose(p, np.array([0.1, 0.9, -0.05]) + R_GF @ kin.p_FT[0], atol=1e-15)
    np.testing.assert_allclose(angles, euler_zxy(R_GF @ kin.R_FT[0]), atol=1e-14)
