"""Model file loading and validation."""

import re
from pathlib import Path

import numpy as np
import pytest

from knee_fmu import LIGAMENT_NAMES, ModelValidationError, default_model_path, load_model

from ..conftest import REFERENCE_STL


def test_default_model_has_all_bundles(model):
    assert np.all(model.ligament_slack_length > 0)
    # patellar tendon: slack lengths given directly in the file [m]
    from knee_fmu.model.loader import tomllib

    given = {b["name"]: b["slack_length"] for b in tomllib.loads(default_model_path().read_text())["ligament"] if "slack_length" in b}
    assert model.ligament_slack_length[-3:].tolist() == [given["PTm"], given["PTc"], given["PTl"]]


def test_reference_strain_defines_slack_length(model):
    from knee_fmu.solve.elements import reference_lengths

    i = model.ligament_index("aACL")
    assert reference_lengths(model)[i] / model.ligament_slack_length[i] - 1 == pytest.approx(model.reference_strain["aACL"])


def test_mesh_resolves_a_few_mm_patch(model):
    from knee_fmu.solve.equilibrium import solve_equilibrium

    tri = model.mesh_vertices[model.mesh_faces]
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)
    assert np.median(edges) <= 2.0e-3
    # a 40-80 mm2 patch (30 deg, vastii 200 N) is sampled by tens of faces in each compartment
    res = solve_equilibrium(model, np.radians(30.0), 200.0)
    for side in ("medial", "lateral"):
        c = res.contact[side]
        assert c.faces >= 30 and 30e-6 <= c.area <= 120e-6, (side, c.faces, c.area)


def _write(tmp_path, text):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


def test_bad_file_lists_every_problem(tmp_path):
    text = default_model_path().read_text()
    text = text.replace("stiffness = 3600.0", "stiffness = -5.0", 1)
    text = re.sub(r"cartilage_stiffness = [0-9.e+]+", "cartilage_stiffness = 7", text)
    text = re.sub(r'\[\[ligament\]\]\nname = "LCL"', '[[ligament]]\nname = "XYZ"', text)
    with pytest.raises(ModelValidationError) as err:
        load_model(_write(tmp_path, text))
    msg = str(err.value)
    assert "bad.toml" in msg
    assert "ligament.aACL.stiffness = -5.0: must be in [0, 1e+06] N/strain" in msg
    assert "contact.cartilage_stiffness = 7: must be in [1e+08, 1e+14] N/m3" in msg          # as written
    assert "'LCL'" in msg and "missing" in msg
    assert len(err.value.problems) >= 4


def test_misspelt_table_is_refused_not_ignored(tmp_path):
    """A [menisucs] table would otherwise leave the model without its meniscal rims, silently."""
    text = default_model_path().read_text() + '\n[menisucs]\nkind = "rim"\n'
    with pytest.raises(ModelValidationError, match=r"unknown table\(s\) menisucs"):
        load_model(_write(tmp_path, text))


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_model("/nonexistent/knee.toml")


def test_overrides_validate_and_apply(model):
    m2 = model.with_overrides(slack_length={"aACL": 0.03}, stiffness={"LCL": 1000.0})
    assert m2.ligament_slack_length[0] == 0.03 and m2.ligament_stiffness[model.ligament_index("LCL")] == 1000.0
    assert model.ligament_slack_length[0] != 0.03            # the original is untouched
    with pytest.raises(ModelValidationError, match="unknown"):
        model.with_overrides(stiffness={"ACL": 1.0})


@pytest.mark.skipif(not REFERENCE_STL.is_file(), reason="../shared/reference is not present (reference STL test)")
def test_reference_stl_replaces_the_surface():
    m = load_model(femur_surface=str(REFERENCE_STL))
    assert m.n_faces == 29782
    assert m.face_area.sum() == pytest.approx(0.0069905, rel=1e-3)
    assert set(np.unique(m.face_compartment)) == {0, 1}


def test_bundles_are_stored_in_name_order_whatever_the_file_order(model, tmp_path):
    """The per-bundle arrays follow LIGAMENT_NAMES, not the order of the [[ligament]] tables in the file."""
    text = Path(model.source).read_text()
    head, *blocks = text.split("[[ligament]]\n")
    assert blocks[0].startswith('name = "aACL"')
    # aACL's table goes second to last (the last bundle's table is followed by the other tables)
    moved = blocks[1:-1] + [blocks[0], blocks[-1]]
    m2 = load_model(_write(tmp_path, head + "".join("[[ligament]]\n" + b for b in moved)))
    assert m2.ligament_names == LIGAMENT_NAMES
    assert m2.ligament_names == LIGAMENT_NAMES
    np.testing.assert_array_equal(m2.lig_origin, model.lig_origin)
    np.testing.assert_array_equal(m2.ligament_stiffness, model.ligament_stiffness)
    np.testing.assert_array_equal(m2.ligament_slack_length, model.ligament_slack_length)


def test_unknown_keys_are_named_with_the_nearest_valid_one(tmp_path):
    """A misspelt key would otherwise be ignored (and its default used) silently."""
    text = default_model_path().read_text()
    at = text.index('name = "pACL"')
    text = text[:at] + text[at:].replace("\nstiffness =", "\nstifness =", 1)
    text = text.replace("[contact]\n", "[contact]\nfriction = 0.0\n", 1)
    text = re.sub(r"\[meniscus\]\n", "[meniscus]\nknd = \"rim\"\n", text, count=1)
    with pytest.raises(ModelValidationError) as err:
        load_model(_write(tmp_path, text))
    msg = str(err.value)
    assert "ligament[1] (pACL).stifness: unknown key; did you mean 'stiffness'?" in msg
    assert "meniscus.knd: unknown key; did you mean 'kind'?" in msg
    assert "contact.friction: unknown key; valid keys: cartilage_stiffness" in msg


def test_every_bundled_model_file_uses_known_keys_only():
    from knee_fmu.model.loader import tomllib
    from knee_fmu.model.schema import unknown_key_problems

    for path in sorted(default_model_path().parent.glob("*_knee.toml")):
        assert unknown_key_problems(tomllib.loads(path.read_text())) == [], path.name


@pytest.mark.parametrize("flexion_range", ["[100, -10]", "[10, 100]", "[-10, -5]"])
def test_flexion_range_must_be_ordered_around_extension(tmp_path, flexion_range):
    text = re.sub(r"flexion_range_deg = \[.*\]", f"flexion_range_deg = {flexion_range}", default_model_path().read_text())
    with pytest.raises(ModelValidationError, match=re.escape(f"model.flexion_range_deg = {flexion_range}: must be [min, max] with min <= 0 < max")):
        load_model(_write(tmp_path, text))


def test_a_flexion_range_short_of_the_battery_is_refused_by_it(tmp_path):
    """[-10, 60] is a valid model (the FMU accepts 60 deg at most) but the battery's laxity tests reach 90 deg."""
    from knee_fmu.model.schema import check_battery_range
    from knee_fmu.solve.protocols import run_battery

    text = re.sub(r"flexion_range_deg = \[.*\]", "flexion_range_deg = [-10, 60]", default_model_path().read_text())
    short = load_model(_write(tmp_path, text))
    assert np.degrees(short.flexion_range[1]) == pytest.approx(60.0)
    for check in (check_battery_range, run_battery):
        with pytest.raises(ModelValidationError, match=r"flexion_range_deg = \[-10, 60\]: the validation battery solves from 0 to 90 deg"):
            check(short)


def test_values_are_shown_as_written():
    from knee_fmu.model.schema import shown

    assert shown(np.float64("nan")) == "nan" and shown(float("inf")) == "inf" and shown(np.float64(-5.0)) == "-5.0"
    assert shown([100, -10]) == "[100, -10]" and shown(np.array([1.5, 2.0])) == "[1.5, 2.0]" and shown("rim") == '"rim"'


def test_overrides_show_values_as_written(model):
    with pytest.raises(ModelValidationError) as err:
        model.with_overrides(body_mass=np.float64("nan"))
    assert "body_mass = nan: must be in" in str(err.value) and "np.float64" not in str(err.value)
