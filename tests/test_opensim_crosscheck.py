"""Cross-check of the mechanics against OpenSim 4.x through the exported .osim (issue 12, items 1-2).

At equilibria solved by knee_fmu (flexion 0-90 deg, with and without laxity loads) OpenSim's
coordinates are set to the solution and OpenSim's own Blankevoort1991Ligament (with WrapSphere
wrapping) and ElasticFoundationForce give each bundle's length, strain and tension and each
compartment's contact force, compared with ours. The same laws on the same kinematics: agreement
is to round-off (measured: ligaments 1e-11 relative, contact 1e-12 relative).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from knee_fmu import load_model
from knee_fmu.core.rotations import knee_rotation, rot_z
from knee_fmu.interop.opensim_export import PF_COORDINATE, SHELL_DEPTH, TF_COORDINATES, closed_shell, half_space_orientation

LIG_REL = 1e-6        # relative, lengths, strains and tensions
LIG_ABS = 1e-9        # N, floor for bundles that are (nearly) slack
CONTACT_REL = 1e-6    # relative; the brief allows 3 %, the laws are identical so round-off is expected
FLEXIONS_DEG = (0.0, 30.0, 60.0, 90.0)
LOADS = (  # tibia frame, at the tibia origin: none, anterior / posterior drawer, varus, internal rotation, compression
    None,
    ((100.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((-100.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (10.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (0.0, 5.0, 0.0)),
    ((0.0, 300.0, 0.0), (0.0, 0.0, 0.0)),
)
QUADRICEPS = 200.0    # N


@pytest.fixture(scope="module")
def model():
    # the planes knee: its contact is the project's law exactly (the rims of the default knee are written as their nearest
    # OpenSim equivalent, tests/test_opensim_export.py)
    return load_model(Path(__file__).resolve().parents[1] / "models" / "planes_knee.toml")


@pytest.fixture(scope="module")
def osim():
    osim = pytest.importorskip("opensim", reason="opensim not installed (pip install 'knee_fmu[opensim]')")
    osim.Logger.removeFileSink()   # no opensim.log in the working directory
    return osim


@pytest.fixture(scope="module")
def exported(osim, model, tmp_path_factory):
    """The exported .osim loaded back from file, its state and the path."""
    from knee_fmu.interop.opensim_export import export_osim

    path = export_osim(model, tmp_path_factory.mktemp("osim") / "knee.osim")
    m = osim.Model(str(path))
    state = m.initSystem()
    m.getCoordinateSet().get(TF_COORDINATES[0]).setLocked(state, False)   # flexion is locked in the file: set poses freely
    return m, state, path


def _project_pose(model, q):
    """Tibia and patella poses in the femur frame from the README's definitions (model fields only).

    R_FT = Rz(-flexion) Rx(adduction) Ry(internal_rotation), p_FT = knee centre + translations;
    patella pole on its sagittal circle at height s, tilted about -z by ratio * asin((cy - s) / R).
    """
    R_FT = knee_rotation(q[0], q[1], q[2])
    p_FT = model.knee_centre + np.asarray(q[3:6])
    cx, cy = model.patella_path_centre
    r, s = model.patella_path_radius, q[6]
    p_FP = np.array([cx + np.sqrt(r * r - (s - cy) ** 2), s, model.patella_lateral])
    R_FP = rot_z(-model.patella_tilt_ratio * np.arcsin((cy - s) / r))
    return R_FT, p_FT, R_FP, p_FP


def _set_pose(m, state, q):
    cs = m.getCoordinateSet()
    for name, value in zip(TF_COORDINATES + (PF_COORDINATE,), q):
        cs.get(name).setValue(state, float(value), False)
    m.realizeDynamics(state)


def _transform(m, state, body):
    X = m.getBodySet().get(body).getTransformInGround(state)
    R = np.array([[X.R().get(i, j) for j in range(3)] for i in range(3)])
    return R, np.array([X.p().get(i) for i in range(3)])


def _contact(m, state, side):
    """Force (3,) and torque about the tibia origin (3,) of one compartment's EF on the tibia, ground = femur frame."""
    ef = m.getForceSet().get(f"contact_{side}")
    labels, values = ef.getRecordLabels(), ef.getRecordValues(state)
    rec = {labels.get(k): values.get(k) for k in range(labels.getSize())}
    force = np.array([rec[f"contact_{side}.tibia_r.force.{a}"] for a in "XYZ"])
    torque = np.array([rec[f"contact_{side}.tibia_r.torque.{a}"] for a in "XYZ"])
    return force, torque


# --- without OpenSim -------------------------------------------------------------------------------

def test_closed_shell_is_watertight_and_keeps_the_faces(model):
    sel = model.face_compartment == 0
    into_bone = model.plane_normal[0]
    v, f = closed_shell(model.mesh_vertices, model.mesh_faces[sel], into_bone)
    n = int(sel.sum())
    # the first n faces are the model's own (same triangles, same order)
    assert np.array_equal(v[f[:n]], model.mesh_vertices[model.mesh_faces[sel]])
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2), "every edge of the shell is shared by exactly two faces"
    # the closing copy lies in the bone: each vertex moved by the shell depth against the surface's
    # outward (towards the tibia) vertex normal, so no added face can reach the plateau
    h = len(v) // 2
    tri = v[f[:n]]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn *= -np.sign(np.sum(fn @ into_bone))          # outward: towards the tibia, against into_bone
    vn = np.zeros((h, 3))
    for k in range(3):
        np.add.at(vn, f[:n, k], fn)
    vn /= np.linalg.norm(vn, axis=1)[:, None]
    np.testing.assert_allclose(np.sum((v[h:] - v[:h]) * vn, axis=1), -SHELL_DEPTH, rtol=1e-9)


def test_half_space_orientation_puts_the_tibia_on_local_positive_x(model):
    for n in model.plane_normal:
        R = half_space_orientation(n)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R[:, 0], -n / np.linalg.norm(n), atol=1e-15)


# --- with OpenSim ----------------------------------------------------------------------------------

def test_exported_file_loads_from_another_directory(osim, exported, tmp_path, monkeypatch):
    _, _, path = exported
    assert (path.parent / "femur_medial.obj").is_file() and (path.parent / "femur_lateral.obj").is_file()
    monkeypatch.chdir(tmp_path)   # mesh files are found beside the .osim, not in the working directory
    m = osim.Model(str(path))
    m.initSystem()
    names = [m.getCoordinateSet().get(i).getName() for i in range(m.getCoordinateSet().getSize())]
    assert names == list(TF_COORDINATES) + [PF_COORDINATE]
    forces = {m.getForceSet().get(i).getName(): m.getForceSet().get(i).getConcreteClassName()
              for i in range(m.getForceSet().getSize())}
    model = load_model()
    assert all(forces[n] == "Blankevoort1991Ligament" for n in model.ligament_names)
    assert forces["contact_medial"] == forces["contact_lateral"] == "ElasticFoundationForce"
    assert forces["vastii"] == "PathActuator"


def test_bundle_parameters_are_the_models(osim, exported, model):
    m, _, _ = exported
    for i, name in enumerate(model.ligament_names):
        lig = osim.Blankevoort1991Ligament.safeDownCast(m.getForceSet().get(name))
        assert lig.get_slack_length() == model.ligament_slack_length[i]
        assert lig.get_linear_stiffness() == model.ligament_stiffness[i]
        assert lig.get_transition_strain() == model.lig_transition_strain[i]
        assert lig.get_damping_coefficient() == 0.0
        assert lig.getGeometryPath().getWrapSet().getSize() == (1 if model.lig_wrap[i] >= 0 else 0)


def test_poses_match_the_project_kinematics(exported, model):
    m, state, _ = exported
    rng = np.random.default_rng(12)
    lo, hi = model.patella_range
    for _ in range(20):
        q = np.concatenate([[rng.uniform(*model.flexion_range)], rng.uniform(-0.2, 0.2, 2), rng.uniform(-0.01, 0.01, 3),
                            [rng.uniform(lo, hi)]])
        _set_pose(m, state, q)
        R_FT, p_FT, R_FP, p_FP = _project_pose(model, q)
        for body, R_ref, p_ref in (("tibia_r", R_FT, p_FT), ("patella_r", R_FP, p_FP)):
            R, p = _transform(m, state, body)
            np.testing.assert_allclose(R, R_ref, atol=1e-14, err_msg=body)
            np.testing.assert_allclose(p, p_ref, atol=1e-14, err_msg=body)


def test_patella_path_functions_are_exact(osim, exported, model):
    from knee_fmu.interop.opensim_export import patella_function_error, patella_function_kind

    if patella_function_kind(osim) != "ExpressionBasedFunction":
        pytest.skip(f"opensim {osim.__version__} has no ExpressionBasedFunction (the spline fallback is tested below)")
    m, _, _ = exported
    e_x, e_tilt = patella_function_error(m, model)
    assert e_x < 1e-12 and e_tilt < 1e-12, (e_x, e_tilt)


@pytest.mark.integration
def test_patella_spline_fallback_within_1e_9(osim, model, tmp_path, monkeypatch):
    """OpenSim builds without ExpressionBasedFunction get finely sampled SimmSplines."""
    from knee_fmu.interop import opensim_export

    monkeypatch.setattr(opensim_export, "patella_function_kind", lambda _osim: "SimmSpline")
    m = opensim_export.build_opensim_model(model, tmp_path)
    m.initSystem()
    st = osim.CustomJoint.safeDownCast(m.getJointSet().get("pf_r")).getSpatialTransform()
    assert st.getTransformAxis(3).get_function().getConcreteClassName() == "SimmSpline"
    e_x, e_tilt = opensim_export.patella_function_error(m, model, n=20001)
    assert e_x < 1e-9 and e_tilt < 1e-9, (e_x, e_tilt)


@pytest.fixture(scope="module")
def solutions(model):
    from knee_fmu import TibiaLoad, solve_equilibrium

    out = []
    for flex in FLEXIONS_DEG:
        for load in LOADS:
            tl = None if load is None else TibiaLoad(force=load[0], moment=load[1])
            out.append((flex, load, solve_equilibrium(model, np.radians(flex), QUADRICEPS, load=tl)))
    return out


def test_ligaments_agree_with_opensim(osim, exported, model, solutions):
    m, state, _ = exported
    worst = 0.0
    taut = 0
    for flex, load, res in solutions:
        _set_pose(m, state, res.q)
        for i, name in enumerate(model.ligament_names):
            lig = osim.Blankevoort1991Ligament.safeDownCast(m.getForceSet().get(name))
            where = f"{name} at {flex} deg, load {load}"
            length, strain, force = lig.getLength(state), lig.getStrain(state), lig.getTotalForce(state)
            assert length == pytest.approx(res.ligament_length[i], rel=LIG_REL), where
            assert strain == pytest.approx(res.ligament_strain[i], rel=LIG_REL, abs=LIG_ABS), where
            assert force == pytest.approx(res.ligament_force[i], rel=LIG_REL, abs=LIG_ABS), where
            if res.ligament_force[i] > 1.0:
                taut += 1
                worst = max(worst, abs(force / res.ligament_force[i] - 1.0))
    assert taut > 5 * len(solutions), "the comparison covers many taut bundles"
    print(f"ligaments: {len(solutions)} poses, {taut} taut bundle states, max relative tension error {worst:.2e}")


def test_contact_agrees_with_opensim(exported, model, solutions):
    m, state, _ = exported
    worst = {"medial": 0.0, "lateral": 0.0}
    loaded = 0
    for flex, load, res in solutions:
        _set_pose(m, state, res.q)
        R_FT = _project_pose(model, res.q)[0]
        for ci, side in enumerate(("medial", "lateral")):
            where = f"{side} at {flex} deg, load {load}"
            force, torque = _contact(m, state, side)
            ours = res.contact[side]
            # our compartment force pushes the tibia away from the femur along the plateau normal
            expected = -ours.force * (R_FT @ model.plane_normal[ci])
            np.testing.assert_allclose(force, expected, rtol=0, atol=CONTACT_REL * max(ours.force, 1.0), err_msg=where)
            if ours.force > 1.0:
                loaded += 1
                worst[side] = max(worst[side], abs(np.linalg.norm(force) / ours.force - 1.0))
                # moment about the tibia origin: the resultant at our centre of pressure (tibia frame)
                torque_T = R_FT.T @ torque
                np.testing.assert_allclose(torque_T, np.cross(ours.cop, R_FT.T @ force), rtol=0,
                                           atol=CONTACT_REL * ours.force * 0.05, err_msg=where)
    assert loaded > len(solutions), "most poses load both compartments"
    print(f"contact: max relative force error medial {worst['medial']:.2e}, lateral {worst['lateral']:.2e}")


def test_vastii_line_is_the_models(osim, exported, model, solutions):
    m, state, _ = exported
    quad = osim.PathActuator.safeDownCast(m.getForceSet().get("vastii"))
    for _, _, res in solutions[:: len(LOADS)]:
        _set_pose(m, state, res.q)
        _, _, R_FP, p_FP = _project_pose(model, res.q)
        p = p_FP + R_FP @ model.quad_patella_point
        assert quad.getLength(state) == pytest.approx(np.linalg.norm(model.quad_femur_point - p), rel=1e-12)


@pytest.mark.integration   # end to end: the export command
def test_cli_export_osim(osim, tmp_path, capsys):
    from knee_fmu.cli.main import main

    out = tmp_path / "sub" / "knee.osim"
    assert main(["export-osim", "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    osim.Model(str(out)).initSystem()
    assert main(["export-osim", "--out", str(tmp_path / "knee.xml")]) == 2
    assert "must end in .osim" in capsys.readouterr().err


def _load_generalized(res):
    """Generalized forces (7,) of the external tibia load, from the README's coordinate definitions.

    Translations: the load force in the femur frame; rotations: the load moment on the body-fixed
    Z-X-Y axes (-z, the floating x, the tibia's y); the patella coordinate: none.
    """
    flex, add = res.q[0], res.q[1]
    R_FT = knee_rotation(res.q[0], res.q[1], res.q[2])
    axes = np.column_stack([[0.0, 0.0, -1.0], knee_rotation(flex, 0.0, 0.0)[:, 0], knee_rotation(flex, add, 0.0)[:, 1]])
    Q = np.zeros(7)
    Q[0:3] = axes.T @ (R_FT @ np.asarray(res.load.moment, float))
    Q[3:6] = R_FT @ np.asarray(res.load.force, float)
    return Q


def test_equilibrium_holds_in_opensim(osim, exported, model, solutions):
    """OpenSim's inverse dynamics at our solution (zero speeds and accelerations, vastii at our force):
    the knee structures' generalized forces balance the load on the free coordinates to our residual,
    and their flexion component is our flexion_moment."""
    m, state, _ = exported
    cs = m.getCoordinateSet()
    names = TF_COORDINATES + (PF_COORDINATE,)
    u_index = []
    for name in names:
        for other in names:
            cs.get(other).setSpeedValue(state, 0.0)
        cs.get(name).setSpeedValue(state, 1.0)
        u = state.getU()
        u_index.append([u.get(i) for i in range(u.size())].index(1.0))
    for other in names:
        cs.get(other).setSpeedValue(state, 0.0)
    quad = osim.PathActuator.safeDownCast(m.getForceSet().get("vastii"))
    quad.overrideActuation(state, True)
    solver = osim.InverseDynamicsSolver(m)
    try:
        for flex, load, res in solutions:
            where = f"{flex} deg, load {load}"
            _set_pose(m, state, res.q)
            quad.setOverrideActuation(state, float(res.quadriceps_force))
            tau = solver.solve(state, osim.Vector(len(names), 0.0))
            Q = -np.array([tau.get(i) for i in range(tau.size())])[u_index]   # applied generalized forces
            assert Q[0] == pytest.approx(res.flexion_moment, rel=1e-6, abs=1e-6), where
            total = Q + _load_generalized(res)
            assert np.max(np.abs(total[1:])) == pytest.approx(res.residual, abs=1e-6), where
    finally:
        quad.overrideActuation(state, False)
