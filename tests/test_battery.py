"""The validation battery end to end: its rows are the ones the report shows."""

import json

import pytest

from knee_fmu.protocols import run_battery
from knee_fmu.report import write_validation


@pytest.fixture(scope="module")
def battery(model):
    return run_battery(model)


def test_battery_rows_match_report(model, battery, tmp_path):
    path = write_validation(model, battery, tmp_path)
    doc = json.loads(path.read_text())
    assert [r["case"] for r in doc["rows"]] == [r["case"] for r in battery.rows]
    assert doc["rows_inside"] == sum(r["inside"] for r in battery.rows)
    report = (tmp_path / "report.md").read_text()
    assert f"{doc['rows_inside']} of {len(battery.rows)} rows inside" in report
    for name in ("passive_flexion.png", "laxity.png", "passive_flexion.csv", "laxity.csv"):
        assert (tmp_path / name).stat().st_size > 0
    required = {"case", "angle_deg", "model", "unit", "lit_min", "lit_max", "seed", "inside"}
    assert all(required <= set(r) for r in doc["rows"])


def test_passive_flexion_reaches_90_deg(battery):
    assert battery.passive.angles_deg[-1] >= 90


def test_laxity_signs(battery):
    """Each load moves the knee in its own direction (positive reported value) where it converged."""
    values = [x.value for x in battery.laxity if x.value == x.value]
    assert len(values) >= 0.9 * len(battery.laxity)
    assert all(v > 0 for v in values)
