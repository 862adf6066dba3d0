"""Equilibrium solver: exact Jacobian, residual at the solution, errors."""

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from knee_fmu import EquilibriumError, Status, TibiaLoad, check_jacobian, load_model, solve_equilibrium
from knee_fmu.mechanics.assembly import CON_FORCE, LIG_TENSION, MISC_MOMENT
from knee_fmu.solve.equilibrium import MESSAGES, element_results, potential_energies, residual, residual_and_jacobian


def test_jacobian_matches_finite_differences(model, unloaded_30):
    # loose: a face entering contact within the finite-difference step makes the difference quotient
    # jump (without contact the test below is tight)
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


def test_result_carries_status_and_message(unloaded_30):
    assert unloaded_30.status == Status.CONVERGED and unloaded_30.converged
    assert unloaded_30.message == MESSAGES[Status.CONVERGED]


def test_non_convergence_status_is_reported(model):
    with pytest.raises(EquilibriumError) as err:
        solve_equilibrium(model, np.radians(30.0), max_iterations=1)
    assert err.value.status in (Status.MAX_ITERATIONS, Status.LINE_SEARCH_FAILED)
    assert MESSAGES[err.value.status] in str(err.value)


@pytest.mark.parametrize("offset, load", [
    (np.zeros(7), TibiaLoad()),
    (np.array([0, 0.01, 0.02, 0.001, -0.0005, 0.0003, 0.001]), TibiaLoad((100.0, 20.0, -5.0), (1.0, 5.0, -2.0))),
])
def test_complex_step_matches_central_differences_without_contact(model, unloaded_30, offset, load):
    """Bundles, vastii and load only (no contact kinks): the exact Jacobian equals central differences."""
    smooth = dataclasses.replace(model, cartilage_stiffness=0.0)
    err, scale = check_jacobian(smooth, unloaded_30.q + offset, 300.0, load, step=1e-7)
    assert err < 1e-5 * scale


def test_generalized_forces_are_minus_total_energy_gradient(model, unloaded_30):
    """Bundles + contact + vastii together, no external load: Q = -d(V_lig + V_con + V_quad)/dq."""
    q = unloaded_30.q + np.array([0, 0.005, -0.01, 0.0005, -0.0001, 0.0002, 0.001])
    r = residual(model, q, 300.0)
    h = 1e-8

    def total(x):
        return sum(potential_energies(model, x, 300.0))

    for j in range(1, 7):
        dq = np.zeros(7)
        dq[j] = h
        assert r[j - 1] == pytest.approx(-(total(q + dq) - total(q - dq)) / (2 * h), rel=1e-5, abs=2e-3)


def test_vastii_generalized_force_is_minus_energy_gradient(model, unloaded_30):
    """Vastii alone (bundles and contact off): the patella term is -dV/ds with V = F x distance."""
    m = dataclasses.replace(model, cartilage_stiffness=0.0, ligament_stiffness=np.zeros_like(model.ligament_stiffness))
    q = unloaded_30.q
    r = residual(m, q, 250.0)
    h = 1e-7
    dq = np.zeros(7)
    dq[6] = h
    dV = (potential_energies(m, q + dq, 250.0)[2] - potential_energies(m, q - dq, 250.0)[2]) / (2 * h)
    assert abs(r[5]) > 10.0 and r[5] == pytest.approx(-dV, rel=1e-7)
    assert np.all(r[:5] == 0.0)      # the vastii act on the patella only


def test_records_are_consistent_with_the_residual(model):
    """The result post-processing (reaction, flexion moment) equals the generalized forces it summarizes."""
    load = TibiaLoad((30.0, 0.0, 0.0), (0.0, 1.0, 2.0))
    res = solve_equilibrium(model, np.radians(20.0), 200.0, load=load)
    lig, con, misc = element_results(model, res.q, 200.0)
    np.testing.assert_array_equal(lig[:, LIG_TENSION], res.ligament_force)
    # the knee structures balance the external load in the free directions (tibia frame)
    assert res.reaction_force[0] == pytest.approx(-30.0, abs=0.01)
    assert res.reaction_moment[1] == pytest.approx(-1.0, abs=1e-3)
    # flexion moment = generalized force of the knee structures on flexion = E[:, 0] . M = -M_z
    assert res.flexion_moment == pytest.approx(-misc[MISC_MOMENT + 2], rel=1e-12)
    # the contact record sums to the compartment forces of the result
    assert res.contact["medial"].force + res.contact["lateral"].force == pytest.approx(con[:, CON_FORCE].sum(), rel=1e-12)


@pytest.mark.integration   # runs a program (a fresh process without numba's JIT)
def test_pure_python_run_equals_the_compiled_one(tmp_path):
    """NUMBA_DISABLE_JIT=1 runs the same source as plain Python: same residual and Jacobian (the default model,
    meniscal rims included)."""
    model = load_model()
    q = [0.5, 0.02, 0.15, 0.0014, 0.0009, -0.0008, -0.398]
    script = tmp_path / "run.py"
    script.write_text(
        "import json, sys, numpy as np\n"
        "from knee_fmu import TibiaLoad, load_model\n"
        "from knee_fmu.solve.equilibrium import residual_and_jacobian\n"
        "import numba\n"
        "assert numba.config.DISABLE_JIT\n"
        f"r, j = residual_and_jacobian(load_model(), np.array({q!r}), 300.0, TibiaLoad((50.0, 0, 0), (0, 2.0, 0)))\n"
        "json.dump([r.tolist(), j.tolist()], sys.stdout)\n")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    r_py, j_py = json.loads(out.stdout)
    r, j = residual_and_jacobian(model, np.array(q), 300.0, TibiaLoad((50.0, 0, 0), (0, 2.0, 0)))
    np.testing.assert_allclose(r_py, r, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(j_py, j, rtol=1e-10, atol=1e-7)


def test_scalar_rotation_equals_batched():
    from knee_fmu.core.rotations import rotation_zxy

    angles = (0.3, -0.2, 0.7)
    batched = rotation_zxy(*[np.array([a]) for a in angles])[0]
    np.testing.assert_allclose(rotation_zxy(*angles), batched, atol=1e-15)


def test_kernel_pose_is_the_shared_rotation(model, unloaded_30):
    from knee_fmu.core.rotations import knee_rotation
    from knee_fmu.solve.elements import poses

    R, p, E, _, _ = poses(model, unloaded_30.q)
    np.testing.assert_allclose(R, knee_rotation(*unloaded_30.q[:3]), atol=1e-15)
    np.testing.assert_allclose(p, model.knee_centre + unloaded_30.q[3:6], atol=1e-15)
    # E's columns are the angular velocity per unit rate: check by differentiating R
    h = 1e-7
    for k in range(3):
        dq = np.zeros(3)
        dq[k] = h
        dR = (knee_rotation(*(unloaded_30.q[:3] + dq)) - knee_rotation(*(unloaded_30.q[:3] - dq))) / (2 * h)
        W = dR @ R.T
        np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], E[:, k], atol=1e-8)


def test_tibia_pose_in_ground_composes_femur_and_knee(model, unloaded_30):
    from knee_fmu.core.rotations import euler_zxy, knee_rotation, rotation_zxy
    from knee_fmu.solve.outputs import tibia_pose_in_ground

    p, angles = tibia_pose_in_ground(model, unloaded_30.q, (0.1, 0.9, -0.05), (0.2, 0.05, -0.1))
    R_GF = rotation_zxy(0.2, 0.05, -0.1)
    np.testing.assert_allclose(p, np.array([0.1, 0.9, -0.05]) + R_GF @ (model.knee_centre + unloaded_30.q[3:6]), atol=1e-15)
    np.testing.assert_allclose(angles, euler_zxy(R_GF @ knee_rotation(*unloaded_30.q[:3])), atol=1e-14)


@pytest.mark.parametrize("flexion_deg", [-8.0, 37.0, 90.0])
def test_cold_start_walk_lands_on_the_continuation_equilibrium(default_model, flexion_deg):
    """A cold solve (the unloaded walk from full extension, each step started on the secant of the last two
    equilibria) is the equilibrium that a 1 deg warm-started continuation reaches: the same pose to within what the
    residual tolerances allow, and a residual within them."""
    model = default_model
    cold = solve_equilibrium(model, np.radians(flexion_deg))
    warm = solve_equilibrium(model, 0.0)
    for deg in np.linspace(0.0, flexion_deg, int(abs(flexion_deg)) + 1)[1:]:
        warm = solve_equilibrium(model, np.radians(deg), warm_start=warm)
    assert cold.residual <= 1e-3
    assert np.abs(cold.q[1:3] - warm.q[1:3]).max() < 1e-5          # rad
    assert np.abs(cold.q[3:6] - warm.q[3:6]).max() < 1e-6          # m
    assert cold.q[0] == warm.q[0] == pytest.approx(np.radians(flexion_deg))


def test_walk_secant_extrapolates_a_straight_path_exactly():
    from knee_fmu.solve.equilibrium import _secant

    a, b = np.r_[0.1, np.arange(6.0)], np.r_[0.2, np.arange(6.0) * 2.0]
    np.testing.assert_allclose(_secant(a, b, 0.35), np.r_[0.35, np.arange(6.0) * 3.5], rtol=1e-12)
    assert _secant(None, b, 0.35) is None


def test_extension_start_tautens_the_patellar_tendon_and_is_a_constant_of_the_model(model):
    """The cold start's first guess puts the patella where its tendon is just taut (about 1 % strain, the grid's
    resolution allowing); it is computed once per model, and a caller changing its copy changes nothing."""
    from knee_fmu.model.bundle_paths import packed_bundle_lengths
    from knee_fmu.model.packed import pack
    from knee_fmu.solve.elements import patellar_tendon_indices
    from knee_fmu.solve.equilibrium import _extension_start

    q = _extension_start(model)
    assert np.all(q[:6] == 0.0) and model.patella_range[0] < q[6] < model.patella_range[1]
    pt = patellar_tendon_indices(model)
    strain = packed_bundle_lengths(pack(model), q, pt) / model.ligament_slack_length[pt] - 1.0
    assert abs(strain.max() - 0.01) < 2e-3, strain
    kept = q.copy()
    q[6] += 1.0
    np.testing.assert_array_equal(_extension_start(model), kept)
