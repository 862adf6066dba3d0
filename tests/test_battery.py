"""The validation battery end to end: its rows are the ones the report shows."""

import json
from pathlib import Path

import numpy as np
import pytest

from knee_fmu.report.validation import write_validation
from knee_fmu.solve.protocols import run_battery


@pytest.fixture(scope="module")
def battery(model):
    return run_battery(model)


@pytest.mark.integration   # end to end: the whole validation report with its figures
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


def test_passive_flexion_converges_over_the_whole_range(battery):
    # passive_flexion stops quietly past 90 deg; the default model converges at every angle to 100 deg
    assert battery.passive.failed_at_deg is None
    np.testing.assert_array_equal(battery.passive.angles_deg, np.arange(0.0, 101.0))


@pytest.fixture(scope="module")
def seed_planes_battery():
    from knee_fmu.model.loader import default_model_path, load_model

    return run_battery(load_model(default_model_path().parent / "seed_planes_knee.toml"))


def test_battery_numbers_are_unchanged(seed_planes_battery):
    """Rows and passive coordinates equal the recorded ones (tests/data/battery_identity.json; regression oracle).

    Recorded with the seed-planes model (the default model before the fitted planes and re-placed attachments)."""
    battery = seed_planes_battery
    doc = json.loads((Path(__file__).parent / "data" / "battery_identity.json").read_text())
    assert [(r["case"], r["angle_deg"]) for r in battery.rows] == [(c, a) for c, a, _ in doc["rows"]]
    for r, (case, angle, value) in zip(battery.rows, doc["rows"]):
        assert r["model"] == pytest.approx(value, rel=1e-9, abs=1e-12), (case, angle)
    q = np.array([[a] + res.q.tolist() for a, res in zip(battery.passive.angles_deg, battery.passive.results)])
    np.testing.assert_allclose(q, np.array(doc["passive_q"]), rtol=1e-9, atol=1e-12)


def test_laxity_signs(battery):
    """Each load moves the knee in its own direction (positive reported value) where it converged."""
    values = [x.value for x in battery.laxity if x.value == x.value]
    assert len(values) >= 0.9 * len(battery.laxity)
    assert all(v > 0 for v in values)
