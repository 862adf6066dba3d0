"""Models side by side in the validation report: knee_fmu.report.validation.model_measures, comparison_table, summary_lines.

The battery is a small subset (passive flexion every 5 deg, laxity at 0 and 90 deg) of the default model;
the second column is the same model under another file name, so both columns must agree exactly.
"""

from dataclasses import replace

import numpy as np
import pytest

ANGLES = (0, 90)


@pytest.fixture(scope="module")
def small(small_battery):
    """conftest's small battery (laxity at ANGLES)."""
    assert {float(x.angle_deg) for x in small_battery.laxity} == {float(a) for a in ANGLES}
    return small_battery


def test_measures_agree_with_the_battery(model, small):
    from knee_fmu.report.validation import model_measures

    m = model_measures(model, small, wall_s=0.5, stiffness_s=0.004)
    s = small.passive.series(model)
    assert m["rows_inside"] == sum(r["inside"] for r in small.rows) and m["rows_total"] == len(small.rows)
    row = next(r for r in small.rows if r["case"] == "passive_internal_rotation")
    assert m["ir_change_deg"] == pytest.approx(row["model"])                # the IR change is the report row
    end = float(s["flexion_deg"][-1])
    assert m["passive_end_deg"] == end
    assert m["ir_deg"][0] == pytest.approx(s["internal_rotation_deg"][0])
    assert set(m["ir_deg"]) == {a for a in range(0, 101, 10) if a <= end + 1e-9}
    strains = [r["model"] for r in small.rows if r["case"].endswith("_max_strain")]
    assert m["max_strain_pct"]["battery"] == pytest.approx(max(strains), rel=1e-9)   # every bundle, every case
    c = small.passive.results[0].contact["medial"]
    p0 = m["profile"][0]
    assert p0["medial_mean_pressure_mpa"] == pytest.approx(c.force / c.area / 1e6)    # mean = force / area
    assert p0["medial_peak_pressure_mpa"] >= p0["medial_mean_pressure_mpa"]
    assert m["max_medial_mean_pressure_mpa"]["value"] >= max(v["medial_mean_pressure_mpa"] for v in m["profile"].values())
    assert m["constraints_passed"] == sum(c["passed"] for c in m["constraints"])


def test_comparison_table_one_column_per_model(model, small):
    from knee_fmu.report.validation import comparison_table, model_measures, summary_lines

    other = replace(model, source=str(model.source).replace("planes_knee", "renamed_knee"))
    ms = [model_measures(model, small, 0.5, 0.004), model_measures(other, small, None, None)]
    table = comparison_table(ms).splitlines()
    assert table[0] == "| measure | `planes_knee.toml` | `renamed_knee.toml` |"
    cells = {ln.split(" | ")[0].lstrip("| "): ln.split(" | ")[1:] for ln in table[2:]}
    assert all(len(v) == 2 for v in cells.values())
    rows = cells["battery rows inside"]
    assert rows[0] == rows[1].rstrip(" |") == f"**{ms[0]['rows_inside']} of {ms[0]['rows_total']}**"
    ir = next(v for k, v in cells.items() if k.startswith("passive IR change"))
    assert ir[0].startswith(f"{ms[0]['ir_change_deg']:+.2f}")
    assert cells["stiffness simulation, median (ms)"] == ["4.00", "n/a |"]
    assert any(k.startswith("medial at 60 deg") for k in cells) and any("largest strain, internal_5Nm" in k for k in cells)
    lines = summary_lines(ms)
    assert len(lines) == 2 and lines[0].startswith(f"planes_knee.toml: {ms[0]['rows_inside']} of {ms[0]['rows_total']} rows inside")
    assert f"{ms[0]['ir_change_deg']:+.1f} deg" in lines[0]


@pytest.mark.integration   # end to end: the whole report with its figures
def test_write_validation_with_a_comparison(model, small, tmp_path):
    import json

    from knee_fmu.report.validation import write_validation

    other = replace(model, source=str(model.source).replace("planes_knee", "renamed_knee"))
    path = write_validation(model, small, tmp_path, wall_s=0.1, compare=[(other, small, 0.1, 0.002)], stiffness_s=0.003)
    doc = json.loads(path.read_text())
    assert doc["measures"]["name"] == "planes_knee.toml" and [c["name"] for c in doc["compare"]] == ["renamed_knee.toml"]
    assert np.isclose(doc["compare"][0]["ir_change_deg"], doc["measures"]["ir_change_deg"])
    md = (tmp_path / "report.md").read_text()
    assert "## Side by side: planes_knee.toml, renamed_knee.toml" in md
    assert "### Physiological constraints, `renamed_knee.toml`" in md and "![model_comparison](model_comparison.png)" in md
    assert (tmp_path / "model_comparison.png").stat().st_size > 10_000
