"""The shipped model files: the seed-planes configuration loads and solves; the default's fitted
numbers match the tools that derive them (when ../shared is present)."""

import math
import sys

import numpy as np
import pytest

from knee_fmu.model.loader import tomllib
from tests.conftest import ROOT, SHARED

MODELS = ROOT / "models"
TIBIA_STL = SHARED / "reference" / "lenhart2015-R-tibia-cartilage.stl"
POINTS = SHARED / "reference" / "lenhart2015-ligament-points.csv"
needs_shared = pytest.mark.skipif(not (TIBIA_STL.is_file() and POINTS.is_file()),
                                  reason="reference data ../shared/reference not present (tests of the derivation tools only)")


def _slopes(model):
    """(posterior, side) slopes in deg per compartment from the plane normals (medial descends to -z)."""
    out = {}
    for ci, side in enumerate(("medial", "lateral")):
        n = model.plane_normal[ci]
        sign = 1.0 if side == "medial" else -1.0
        out[side] = (math.degrees(math.atan(-n[0] / n[1])), math.degrees(math.atan(-sign * n[2] / n[1])))
    return out


def test_seed_planes_model_loads_and_solves():
    from knee_fmu import load_model, solve_equilibrium

    m = load_model(MODELS / "seed_planes_knee.toml")
    s = _slopes(m)
    assert s["medial"] == pytest.approx((2.0, 2.0))
    assert s["lateral"] == pytest.approx((7.0, 2.0))
    res = solve_equilibrium(m, math.radians(30.0))
    assert res.converged
    assert res.contact["medial"].force > 0 and res.contact["lateral"].force > 0


def test_default_model_slopes_are_the_files():
    from knee_fmu import load_model

    data = tomllib.loads((MODELS / "default_knee.toml").read_text())
    s = _slopes(load_model(MODELS / "default_knee.toml"))
    for side in ("medial", "lateral"):
        t = data["tibial_plateaus"][side]
        assert s[side] == pytest.approx((t["posterior_slope_deg"], t["side_slope_deg"]), abs=1e-9)
        assert s[side] != pytest.approx(_slopes(load_model(MODELS / "seed_planes_knee.toml"))[side], abs=0.5)


def test_default_model_within_physiological_ranges():
    from knee_fmu import load_model
    from knee_fmu.studies.calibration import CARTILAGE_RANGE, TONE_RANGE_N

    m = load_model()
    assert CARTILAGE_RANGE[0] <= m.cartilage_stiffness <= CARTILAGE_RANGE[1]
    assert TONE_RANGE_N[0] <= m.quadriceps_tone <= TONE_RANGE_N[1]


@needs_shared
def test_fitted_slopes_match_the_tool():
    sys.path.insert(0, str(ROOT / "tools"))
    from fit_tibial_planes import fit_tibial_planes

    fit = fit_tibial_planes(TIBIA_STL, MODELS / "default_knee.toml")
    data = tomllib.loads((MODELS / "default_knee.toml").read_text())
    for side in ("medial", "lateral"):
        t = data["tibial_plateaus"][side]
        assert t["posterior_slope_deg"] == pytest.approx(fit[side]["posterior_slope_deg"], abs=0.051)
        assert t["side_slope_deg"] == pytest.approx(fit[side]["side_slope_deg"], abs=0.051)
        assert 0 < fit[side]["rms_m"] < 5e-4


@needs_shared
def test_adjusted_femoral_sites_match_the_tool():
    sys.path.insert(0, str(ROOT / "tools"))
    from derive_reference_numbers import BUNDLE_MAP, SITE_ADJUSTMENTS, adjusted_origin, read_points

    from knee_fmu import load_model

    pts = read_points()
    ends = {n: (np.mean([pts[s][0][1] for s in subs], axis=0), None) for n, subs in BUNDLE_MAP.items()}
    m = load_model()
    for name in SITE_ADJUSTMENTS:
        got = m.lig_origin[m.ligament_index(name)] - m.knee_centre
        assert got == pytest.approx(adjusted_origin(name, ends), abs=2e-5), name
    # the other femoral origins are the Lenhart means
    for name in ("aACL", "pACL", "aPCL", "LCL"):
        got = m.lig_origin[m.ligament_index(name)] - m.knee_centre
        assert got == pytest.approx(ends[name][0], abs=6e-5), name


def test_tibial_surface_data_file():
    sys.path.insert(0, str(ROOT / "tools"))
    from derive_tibial_surface import load

    fields, meta = load(MODELS / "lenhart2015_tibial_surface.npz")
    assert "Apache License" in meta["attribution"] and "lenhart2015" in meta["attribution"]
    for side, (x, z, h) in fields.items():
        assert h.shape == (len(x), len(z))
        assert np.allclose(np.diff(x), 1e-3) and np.allclose(np.diff(z), 1e-3)
        ok = np.isfinite(h)
        assert 500 < ok.sum() < 1500, side                 # mm2 of cartilage at 1 mm spacing
        assert -0.035 < np.nanmin(h) < np.nanmax(h) < -0.010, side     # below the knee centre
        zs = np.broadcast_to(z, h.shape)[ok]
        assert (zs < 0.001).all() if side == "medial" else (zs > 0.001).all()


@needs_shared
def test_tibial_surface_data_matches_the_tool():
    sys.path.insert(0, str(ROOT / "tools"))
    from derive_tibial_surface import derive, load

    fields, _ = load(MODELS / "lenhart2015_tibial_surface.npz")
    fresh = derive(TIBIA_STL)
    for side in fields:
        np.testing.assert_allclose(fields[side][2], fresh[side][2], atol=1e-12, equal_nan=True)
