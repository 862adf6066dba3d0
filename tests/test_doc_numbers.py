"""The numbers the README and docs/fmu.md quote come from running the code: each is recomputed here and compared.

README: the model-file table (rows inside, constraints holding, passive IR change, contact and meniscus kinds per file)
and the default model's paragraph (rows, IR change, centre-of-pressure travel); docs/fmu.md: the deploy check's solve at
30 deg with 200 N of vastii force (medial/lateral contact, patellar tendon).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from knee_fmu import load_model, solve_equilibrium
from knee_fmu.report.validation import model_measures
from knee_fmu.solve.protocols import run_battery

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
FMU_DOC = (ROOT / "docs" / "fmu.md").read_text()
ROW = re.compile(r"^\| `(?P<file>[a-z_]+\.toml)` \| (?P<contact>\w+) \| (?P<meniscus>\w+) \| (?P<rows>\d+) of (?P<total>\d+) \| "
                 r"(?P<passed>\d+) of (?P<checks>\d+) \| (?P<ir>[+-]\d+\.\d) \|", re.M)


def readme_model_rows():
    return {m["file"]: m for m in ROW.finditer(README)}


def test_readme_describes_every_model_file():
    files = {p.name for p in (ROOT / "models").glob("*.toml")} | {p.name for p in (ROOT / "models").glob("*.npz")}
    knee_models = {p.name for p in (ROOT / "models").glob("*.toml") if "[[ligament]]" in p.read_text()}
    assert set(readme_model_rows()) == knee_models
    for name in files - knee_models:
        assert f"`{name}`" in README, f"models/{name} is not described in the README"


@pytest.fixture(scope="module")
def measured():
    out = {}
    for name in readme_model_rows():
        model = load_model(ROOT / "models" / name)
        out[name] = (model, model_measures(model, run_battery(model)))
    return out


@pytest.mark.integration   # documents against the full battery of every model file
@pytest.mark.parametrize("name", sorted(readme_model_rows()))
def test_readme_model_table_matches_the_battery(name, measured):
    row = readme_model_rows()[name]
    model, m = measured[name]
    assert (row["contact"], row["meniscus"]) == (model.tibia_surface, model.meniscus)
    assert (int(row["rows"]), int(row["total"])) == (m["rows_inside"], m["rows_total"])
    assert (int(row["passed"]), int(row["checks"])) == (m["constraints_passed"], len(m["constraints"]))
    assert float(row["ir"]) == pytest.approx(m["ir_change_deg"], abs=0.051)


@pytest.mark.integration   # documents against the full battery of every model file
def test_readme_default_paragraph(measured):
    _, m = measured["default_knee.toml"]
    rows = re.search(r"With the default model, (\d+) of the battery's (\d+) comparisons", README)
    assert (int(rows[1]), int(rows[2])) == (m["rows_inside"], m["rows_total"])
    ir = re.search(r"Passive internal rotation rises by ([+-]\d+\.\d) deg from 0 to 100 deg", README)
    assert float(ir[1]) == pytest.approx(m["ir_change_deg"], abs=0.051)
    cop = re.search(r"it moves forward (\d+\.\d) mm, the lateral back (\d+\.\d) mm", README)
    assert float(cop[1]) == pytest.approx(m["cop_end_minus_start_mm"]["medial"], abs=0.051)
    assert -float(cop[2]) == pytest.approx(m["cop_end_minus_start_mm"]["lateral"], abs=0.051)


def test_fmu_doc_deploy_numbers():
    text = re.search(r"30 deg, quadriceps 200 N: medial/lateral contact (\d+)/(\d+) N, patellar tendon\s+(\d+) N", FMU_DOC)
    assert text, "docs/fmu.md no longer quotes the deploy check's solve"
    res = solve_equilibrium(load_model(), np.radians(30.0), 200.0)
    assert int(text[1]) == round(res.contact["medial"].force)
    assert int(text[2]) == round(res.contact["lateral"].force)
    assert int(text[3]) == round(res.patellar_tendon_force)
