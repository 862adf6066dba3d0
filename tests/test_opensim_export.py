"""The exported .osim runs as exported in OpenSim 4.x (issue 19, items 6-7).

The file's default state is the project's unloaded equilibrium (vastii at their tone through a PrescribedController,
flexion locked), its patella path is finite everywhere and limited to the patella range, its coordinate dampers leave
the equilibrium unchanged, and a forward simulation settles where solve_equilibrium puts the knee. The full matrix
(planes and default knees, 0/30/60/90 deg, 0 and +-100 N) is tools/osim_settle_matrix.py; here a subset.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from knee_fmu import TibiaLoad, load_model, solve_equilibrium
from knee_fmu.core.errors import KneeFmuError
from knee_fmu.interop import opensim_export as ox

ROOT = Path(__file__).resolve().parents[1]
PLANES = ROOT / "models" / "planes_knee.toml"
DEFAULT = ROOT / "models" / "default_knee.toml"
POSE_DEG = 1e-4      # deg, settled rotations against solve_equilibrium (the brief's limit)
POSE_MM = 1e-4       # mm, settled translations and patella


@pytest.fixture(scope="module")
def planes():
    return load_model(PLANES)


@pytest.fixture(scope="module")
def default():
    return load_model(DEFAULT)


@pytest.fixture(scope="module")
def osim():
    osim = pytest.importorskip("opensim", reason="opensim not installed (pip install 'knee_fmu[opensim]')")
    osim.Logger.removeFileSink()
    osim.Logger.setLevelString("warn")
    return osim


@pytest.fixture(scope="module")
def planes_file(osim, planes, tmp_path_factory):
    return ox.export_osim(planes, tmp_path_factory.mktemp("planes") / "planes.osim")


# --- without OpenSim -------------------------------------------------------------------------------

def test_model_name_is_the_files(planes, default):
    assert ox.model_name(planes) == "planes_knee"
    assert ox.model_name(default) == "default_knee"


def test_rim_mesh_is_closed_and_its_top_is_the_rim_profile(default):
    from knee_fmu.mechanics.meniscus import MEN_CX, MEN_CZ, MEN_DCX, MEN_DCZ, MEN_HEIGHT, MEN_KAPPA, MEN_RIN, MEN_SLOPE, MEN_WIDTH, rim_profile

    flexion = math.radians(30.0)
    for ci in (0, 1):
        v, f = ox.rim_mesh(default, ci, flexion)
        directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        _, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
        assert np.all(counts == 2), "every edge shared by two faces"
        _, counts = np.unique(directed, axis=0, return_counts=True)
        assert np.all(counts == 1), "consistently oriented"
        tri = v[f]
        assert np.sum(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))) > 0.0, "outward"
        g = default.meniscus_geometry[ci]
        n, offset = default.plane_normal[ci], default.plane_offset[ci]
        top = v[: len(v) // 2]
        dx = top[:, 0] - (g[MEN_CX] + flexion * g[MEN_DCX])
        dz = top[:, 2] - (g[MEN_CZ] + flexion * g[MEN_DCZ])
        u = np.sqrt(dx * dx + (g[MEN_KAPPA] * dz) ** 2) - g[MEN_RIN]
        h = np.array([rim_profile(float(x), g[MEN_WIDTH], g[MEN_SLOPE], g[MEN_HEIGHT])[0] for x in u])
        np.testing.assert_allclose(top @ n - offset, h, atol=1e-12)


# --- with OpenSim ----------------------------------------------------------------------------------

def _default_state_checks(osim, model, path, at_rest=True):
    m = osim.Model(str(path))
    state = m.initSystem()
    cs = m.getCoordinateSet()
    q = ox.coordinate_values(m, state)
    ref = ox.default_solution(model)
    np.testing.assert_allclose(q, ref.q, rtol=0, atol=1e-15)
    assert cs.get(ox.TF_COORDINATES[0]).getLocked(state), "flexion locked by default"
    assert cs.get(ox.PF_COORDINATE).getClamped(state)
    m.realizeDynamics(state)
    quad = osim.PathActuator.safeDownCast(m.getForceSet().get("vastii"))
    assert quad.getActuation(state) == pytest.approx(model.quadriceps_tone, rel=1e-12), "vastii at their tone, as exported"
    tendon = sum(osim.Blankevoort1991Ligament.safeDownCast(m.getForceSet().get(n)).getTotalForce(state)
                 for n in model.ligament_names if n.startswith("PT"))
    assert tendon == pytest.approx(ref.patellar_tendon_force, rel=1e-6)
    # at rest the accelerations of the free coordinates vanish: the file holds the project's equilibrium (not with
    # rims: OpenSim's elastic foundation is the rim law's nearest equivalent, docs/opensim_export.md)
    m.realizeAcceleration(state)
    udot = np.array([state.getUDot().get(i) for i in range(state.getNU())])
    assert np.all(np.isfinite(udot))
    if at_rest:
        assert np.max(np.abs(udot)) < 1e-3, udot
    return m


@pytest.mark.integration   # cross-tool: builds and evaluates the exported model in OpenSim
def test_planes_default_state_is_the_unloaded_equilibrium(osim, planes, planes_file):
    m = _default_state_checks(osim, planes, planes_file)
    assert m.getName() == "planes_knee"
    assert [m.getGravity().get(i) for i in range(3)] == [0.0, 0.0, 0.0]
    names = [m.getForceSet().get(i).getName() for i in range(m.getForceSet().getSize())]
    assert all(f"{c}_damping" in names for c in ox.TF_COORDINATES + (ox.PF_COORDINATE,)), "dampers on by default"


@pytest.mark.integration   # cross-tool: builds and evaluates the exported model in OpenSim
def test_default_knee_exports_its_rims(osim, default, tmp_path):
    path = ox.export_osim(default, tmp_path / "default.osim")
    assert (tmp_path / "rim_medial.obj").is_file() and (tmp_path / "rim_lateral.obj").is_file()
    m = _default_state_checks(osim, default, path, at_rest=False)
    assert m.getName() == "default_knee"
    for side in ("medial", "lateral"):
        assert m.getForceSet().get(f"meniscus_{side}").getConcreteClassName() == "ElasticFoundationForce"


@pytest.mark.integration   # cross-tool: builds and evaluates the exported model in OpenSim
def test_patella_path_is_finite_outside_its_range(osim, planes, planes_file):
    m = osim.Model(str(planes_file))
    state = m.initSystem()
    lo, hi = planes.patella_range
    cy, r = planes.patella_path_centre[1], planes.patella_path_radius
    assert m.getCoordinateSet().get(ox.PF_COORDINATE).getDefaultClamped()
    limit = m.getForceSet().get("pf_ty_r_limit")
    for s, end in ((cy - 1.5 * r, lo), (cy + 1.5 * r, hi)):     # beyond the path circle, where sqrt would be NaN
        state.updQ().set(6, s)    # pf_ty_r is the last coordinate; bypass the clamp as an integrator would
        assert ox.coordinate_values(m, state)[6] == s
        m.realizeDynamics(state)
        X = m.getBodySet().get("patella_r").getTransformInGround(state)
        p = np.array([X.p().get(i) for i in range(3)])
        assert np.all(np.isfinite(p))
        state.updQ().set(6, end)
        m.realizeDynamics(state)
        X = m.getBodySet().get("patella_r").getTransformInGround(state)
        assert X.p().get(0) == pytest.approx(p[0], abs=1e-15), "the path is frozen beyond the range"
        state.updQ().set(6, s)
        m.realizeDynamics(state)
        push = osim.CoordinateLimitForce.safeDownCast(limit).calcLimitForce(state)
        assert push * (end - s) > 1e3, "the limit force returns the coordinate"
        with pytest.raises(KneeFmuError, match="pf_ty_r"):
            ox.check_state(planes, ox.coordinate_values(m, state))


@pytest.mark.integration   # cross-tool: builds and evaluates the exported model in OpenSim
def test_export_refuses_to_overwrite(osim, planes, tmp_path, capsys):
    from knee_fmu.cli.main import main

    out = tmp_path / "knee.osim"
    assert main(["export-osim", "--model", str(PLANES), "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert main(["export-osim", "--model", str(PLANES), "--out", str(out), "--flexion-deg", "30"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(["export-osim", "--model", str(PLANES), "--out", str(tmp_path / "other.osim"), "--flexion-deg", "300"]) == 2
    assert "--flexion-deg" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before, "refused runs change nothing"
    assert main(["export-osim", "--model", str(PLANES), "--out", str(out), "--flexion-deg", "30", "--overwrite"]) == 0
    m = osim.Model(str(out))
    state = m.initSystem()
    assert ox.coordinate_values(m, state)[0] == pytest.approx(math.radians(30.0))


@pytest.mark.integration
@pytest.mark.parametrize("name", ["planes", "default"])
def test_manager_integrate_with_default_settings_stays_finite(osim, name, planes, tmp_path):
    """A plain Manager on the file as exported (the issue: the first step was huge and the state went NaN)."""
    model = planes if name == "planes" else load_model(DEFAULT)
    m = osim.Model(str(ox.export_osim(model, tmp_path / "knee.osim")))
    state = m.initSystem()
    q0 = ox.coordinate_values(m, state)
    manager = osim.Manager(m)
    manager.initialize(state)
    state = manager.integrate(1.0 if name == "planes" else 0.2)
    q = ox.coordinate_values(m, state)
    assert np.all(np.isfinite(q))
    if name == "planes":
        assert np.max(np.abs(q - q0)) < 1e-6, "the default state is at rest"


def _settle(model, folder, flexion_deg, fx):
    flexion = math.radians(flexion_deg)
    path = ox.export_osim(model, Path(folder) / "knee.osim", flexion=flexion, overwrite=True)
    start = ox.default_solution(model, flexion).q.copy()
    if fx == 0.0:          # unloaded: start away from the equilibrium
        start[1:3] += math.radians(0.3)
        start[3:7] += 3e-4
    m, state = ox.load_opensim(path, flexion, start, force=(fx, 0.0, 0.0))
    q, _ = ox.forward_to_rest(m, state)
    ref = solve_equilibrium(model, flexion, load=TibiaLoad(force=(fx, 0.0, 0.0)), tolerance=ox.EQUILIBRIUM_TOLERANCE[0],
                            moment_tolerance=ox.EQUILIBRIUM_TOLERANCE[1])
    return q - ref.q


@pytest.mark.integration
@pytest.mark.parametrize("flexion_deg, fx", [(30.0, 100.0), (90.0, 0.0), (0.0, -100.0)])
def test_planes_knee_settles_at_the_projects_equilibrium(osim, planes, tmp_path, flexion_deg, fx):
    d = _settle(planes, tmp_path, flexion_deg, fx)
    assert np.degrees(np.max(np.abs(d[:3]))) <= POSE_DEG, d
    assert 1e3 * np.max(np.abs(d[3:])) <= POSE_MM, d


#: the exported default knee at rest in OpenSim against solve_equilibrium, as exported (0 deg, unloaded): the rims'
#: nearest equivalent moves the knee (measured 2.1e-3 deg and 6.9e-3 mm, docs/opensim_export.md); the limits are twice that
DEFAULT_KNEE_DEG = 5e-3
DEFAULT_KNEE_MM = 1.5e-2


@pytest.mark.integration
@pytest.mark.slow
def test_default_knee_as_exported_comes_to_rest_near_the_projects_equilibrium(osim, default, tmp_path):
    m = osim.Model(str(ox.export_osim(default, tmp_path / "default.osim")))
    state = m.initSystem()
    q, _ = ox.forward_to_rest(m, state)
    d = q - ox.default_solution(default).q
    print(f"default knee, as exported: max rotation difference {np.degrees(np.max(np.abs(d[:3]))):.1e} deg, "
          f"translation {1e3 * np.max(np.abs(d[3:6])):.1e} mm, patella {1e3 * abs(d[6]):.1e} mm")
    assert np.degrees(np.max(np.abs(d[:3]))) <= DEFAULT_KNEE_DEG, d
    assert 1e3 * np.max(np.abs(d[3:])) <= DEFAULT_KNEE_MM, d


def _pose(m, state, body):
    X = m.getBodySet().get(body).getTransformInGround(state)
    return np.array([[X.R().get(i, j) for j in range(3)] for i in range(3)]), np.array([X.p().get(i) for i in range(3)])


@pytest.mark.integration   # cross-tool: builds and evaluates the exported model in OpenSim
def test_rims_follow_flexion(osim, default, tmp_path):
    """The rim bodies move with flexion as the project's rim centres do (coupled to knee_flex_r), along the plane."""
    from knee_fmu.mechanics.meniscus import MEN_DCX, MEN_DCZ

    path = ox.export_osim(default, tmp_path / "default.osim")
    flexion = math.radians(60.0)
    m, state = ox.load_opensim(path, flexion=flexion)
    m.realizePosition(state)
    for ci, side in enumerate(("medial", "lateral")):
        R_T, p_T = _pose(m, state, "tibia_r")
        R_M, p_M = _pose(m, state, f"meniscus_{side}_r")
        np.testing.assert_allclose(R_M, R_T, atol=1e-12)
        shift = R_T.T @ (p_M - p_T)                                   # rim body origin in the tibia frame
        g = default.meniscus_geometry[ci]
        assert shift[0] == pytest.approx(flexion * g[MEN_DCX], abs=1e-12)
        assert shift[2] == pytest.approx(flexion * g[MEN_DCZ], abs=1e-12)
        assert shift @ default.plane_normal[ci] == pytest.approx(0.0, abs=1e-12), "along the plateau plane"


# --- OpenSim's static rest and the rims' law; the mobile meniscus --------------------------------------------------------
MOBILE = ROOT / "models" / "meniscus_mobile_knee.toml"

#: OpenSim's rest against solve_equilibrium for the models with rims (measured with tools/osim_settle_matrix.py --static,
#: docs/opensim_export.md): the rims' elastic foundation is not the project's rim law (the difference is the law's, below);
#: limits 1.5 x the measured difference at the pose tested
RIM_POSE_LIMITS = {"default_30_-100": (1.5 * 3.4e-2, 1.5 * 4.5e-2), "mobile_0_0": (1.5 * 4.6e-2, 1.5 * 1.7e-2)}


@pytest.fixture(scope="module")
def mobile():
    return load_model(MOBILE)


def _static(model, folder, flexion_deg, fx):
    """(OpenSim's static rest q (7 + slides,), the project's equilibrium, the OpenSimStatics)."""
    flexion = math.radians(flexion_deg)
    path = ox.export_osim(model, Path(folder) / "knee.osim", flexion=flexion, overwrite=True)
    ref = solve_equilibrium(model, flexion, load=TibiaLoad(force=(fx, 0.0, 0.0)), tolerance=ox.EQUILIBRIUM_TOLERANCE[0],
                            moment_tolerance=ox.EQUILIBRIUM_TOLERANCE[1])
    m, state = ox.load_opensim(path, flexion, force=(fx, 0.0, 0.0))
    statics = ox.OpenSimStatics(m, state)
    start = np.concatenate([ref.q, ox.meniscus_shift(model, ref.q).ravel()]) if len(statics.names) > 7 else ref.q
    q, left, _ = statics.rest(start)
    assert left <= 1e-8
    return q, ref, statics


def test_rim_gradient_squared_spans_the_mapped_stiffness(default):
    """The rim law's |grad d|^2 varies around the rim (plane tilt and elliptic radius); the export's k (1 + s^2) is its
    value on a level, circular rim only: the source of the default knee's settle difference."""
    from knee_fmu.mechanics.meniscus import MEN_SLOPE

    psi = np.linspace(0.0, 2.0 * math.pi, 721)
    for ci in range(2):
        g2 = ox.rim_gradient_squared(default, ci, psi)
        s = default.meniscus_geometry[ci][MEN_SLOPE]
        assert g2.min() < 1.0 + s * s < g2.max()
        assert g2.max() - g2.min() > 0.4


@pytest.mark.integration
def test_planes_knee_static_rest_is_the_projects_equilibrium(osim, planes, tmp_path):
    q, ref, _ = _static(planes, tmp_path, 60.0, -100.0)
    d = q[:7] - ref.q
    assert np.degrees(np.max(np.abs(d[:3]))) <= POSE_DEG, d
    assert 1e3 * np.max(np.abs(d[3:])) <= POSE_MM, d


@pytest.mark.integration
def test_default_knee_rest_differs_by_the_rim_law_only(osim, default, tmp_path):
    """At OpenSim's rest (30 deg, 100 N posterior, the matrix's largest difference) the project's force map leaves a
    residual, and all of it is the rims' law: the project's rim generalized forces minus OpenSim's rim forces there. Every
    other force (ligaments, cartilage, vastii, load) balances as in OpenSim to round-off."""
    import dataclasses

    from knee_fmu.solve.equilibrium import residual

    q, ref, statics = _static(default, tmp_path, 30.0, -100.0)
    d = q[:7] - ref.q
    deg, mm = RIM_POSE_LIMITS["default_30_-100"]
    assert np.degrees(np.max(np.abs(d[:3]))) <= deg, d
    assert 1e3 * np.max(np.abs(d[3:])) <= mm, d
    load = TibiaLoad(force=(-100.0, 0.0, 0.0))
    r = residual(default, q[:7], default.quadriceps_tone, load)
    assert np.max(np.abs(r)) > 1.0, "the rims' law differs: the project is out of balance at OpenSim's rest"
    forces = statics.m.getForceSet()
    for side in ("medial", "lateral"):
        forces.get(f"meniscus_{side}").setAppliesForce(statics.state, False)
    without_rims = statics.forces(q)[1:7]
    r_without = residual(dataclasses.replace(default, meniscus="none"), q[:7], default.quadriceps_tone, load)
    np.testing.assert_allclose(r_without, without_rims, atol=1e-8)


@pytest.mark.integration
def test_mobile_meniscus_horns_are_the_horn_law(osim, mobile, tmp_path):
    """The exported horns (ExpressionBasedBushingForce) give each slide coordinate minus the horn law's gradient
    (mechanics.meniscus.horn_energy) to round-off, over and beyond the slack; the default slides are the project's."""
    from knee_fmu.mechanics.meniscus import MEN_KH, MEN_SLACK, horn_energy

    m, state = ox.load_opensim(ox.export_osim(mobile, tmp_path / "mobile.osim"))
    statics = ox.OpenSimStatics(m, state)
    assert statics.names[7:] == ox.meniscus_slide_coordinates("medial") + ox.meniscus_slide_coordinates("lateral")
    q0 = statics.full(ox.default_solution(mobile).q)
    np.testing.assert_allclose(q0[7:], ox.meniscus_shift(mobile, q0[:7]).ravel(), atol=1e-12)
    for side in ("medial", "lateral"):
        m.getForceSet().get(f"meniscus_{side}").setAppliesForce(statics.state, False)
    for ci in range(2):
        g = mobile.meniscus_geometry[ci]
        for mx, mz in [(1e-3, 0.0), (3e-3, -2e-3), (6e-3, 1e-3)]:
            q = q0.copy()
            q[7 + 2 * ci], q[8 + 2 * ci] = mx, mz
            Q = statics.forces(q)
            _, gx, gz, *_ = horn_energy(g[MEN_KH], g[MEN_SLACK], mx, mz)
            assert Q[7 + 2 * ci] == pytest.approx(-gx, rel=1e-9, abs=1e-9)
            assert Q[8 + 2 * ci] == pytest.approx(-gz, rel=1e-9, abs=1e-9)


@pytest.mark.integration
def test_mobile_meniscus_knee_rests_near_the_projects_mobile_equilibrium(osim, mobile, tmp_path):
    """The mobile export rests within its rims' law difference of the project's mobile equilibrium (0 deg, unloaded),
    where rims fixed at the seat (the earlier export) would be 0.9 deg away."""
    import dataclasses

    q, ref, _ = _static(mobile, tmp_path, 0.0, 0.0)
    d = q[:7] - ref.q
    deg, mm = RIM_POSE_LIMITS["mobile_0_0"]
    assert np.degrees(np.max(np.abs(d[:3]))) <= deg, d
    assert 1e3 * np.max(np.abs(d[3:])) <= mm, d
    fixed = solve_equilibrium(dataclasses.replace(mobile, meniscus="rim"), 0.0, tolerance=ox.EQUILIBRIUM_TOLERANCE[0],
                              moment_tolerance=ox.EQUILIBRIUM_TOLERANCE[1])
    assert np.degrees(np.max(np.abs(fixed.q[1:3] - ref.q[1:3]))) > 10 * deg, "fixed rims would not do"
