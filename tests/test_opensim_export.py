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
from knee_fmu import opensim_export as ox
from knee_fmu.errors import KneeFmuError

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


def test_planes_default_state_is_the_unloaded_equilibrium(osim, planes, planes_file):
    m = _default_state_checks(osim, planes, planes_file)
    assert m.getName() == "planes_knee"
    assert [m.getGravity().get(i) for i in range(3)] == [0.0, 0.0, 0.0]
    names = [m.getForceSet().get(i).getName() for i in range(m.getForceSet().getSize())]
    assert all(f"{c}_damping" in names for c in ox.TF_COORDINATES + (ox.PF_COORDINATE,)), "dampers on by default"


def test_default_knee_exports_its_rims(osim, default, tmp_path):
    path = ox.export_osim(default, tmp_path / "default.osim")
    assert (tmp_path / "rim_medial.obj").is_file() and (tmp_path / "rim_lateral.obj").is_file()
    m = _default_state_checks(osim, default, path, at_rest=False)
    assert m.getName() == "default_knee"
    for side in ("medial", "lateral"):
        assert m.getForceSet().get(f"meniscus_{side}").getConcreteClassName() == "ElasticFoundationForce"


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


def test_export_refuses_to_overwrite(osim, planes, tmp_path, capsys):
    from knee_fmu.cli import main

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
