"""Gait report: where the knee pivots axially in stance (knee_fmu.report.rotation_centre, summary key
stance_rotation_centre, summary.md), against kinematics built by rotating the tibia about a known vertical axis:
pivoting about a tibia-fixed axis through C, the tibia origin moves by p = (R(0) - R) C (femur frame), and the
centre found is C's medial-lateral position, on either side, at any flexion and adduction."""


import numpy as np
import pytest

from knee_fmu.core import literature as lit
from knee_fmu.core.rotations import knee_rotation
from knee_fmu.report.rotation_centre import MIN_RANGE, rotation_centre


def _pivot(centre, flexion_deg=10.0, adduction_deg=0.0, turn_deg=6.0, n=60):
    """The six coordinates of a knee turning axially by turn_deg about the tibia's y axis through ``centre`` (m,
    tibia frame) at a fixed flexion and adduction."""
    fl, ad = np.full(n, np.radians(flexion_deg)), np.full(n, np.radians(adduction_deg))
    ir = np.radians(np.linspace(0.0, turn_deg, n))
    R = knee_rotation(fl, ad, ir)
    p = (R[0] - R) @ np.asarray(centre)
    return fl, ad, ir, p[:, 0], p[:, 1], p[:, 2]


@pytest.mark.parametrize("flexion, adduction", [(0.0, 0.0), (10.0, 0.0), (-6.0, 2.0), (30.0, -3.0)])
@pytest.mark.parametrize("lateral", [0.018, -0.021])
def test_the_centre_is_the_pivot_axis_on_its_side(flexion, adduction, lateral):
    c = rotation_centre(*_pivot((0.0, 0.0, lateral), flexion, adduction))
    assert c["status"] == "computed"
    assert c["average_lateral_mm"] == pytest.approx(1e3 * lateral, abs=0.05)
    assert c["average_anterior_mm"] == pytest.approx(0.0, abs=0.05)
    assert c["average_side"] == ("lateral" if lateral > 0 else "medial")
    assert c["instantaneous_medial_share"] == (0.0 if lateral > 0 else 1.0)
    assert c["instantaneous_lateral_median_mm"] == pytest.approx(1e3 * lateral, abs=0.05)
    assert c["axial_turn_range_deg"] == pytest.approx(6.0, abs=0.05 + abs(adduction) * 0.02)


def test_a_pivot_off_the_femoral_axis_keeps_its_medial_lateral_position():
    # 5 mm anterior of the femur's medial-lateral axis: the axis's crossings lie at the foot of the perpendicular from
    # the pivot, whose medial-lateral position is the pivot's to within the turn's second order
    c = rotation_centre(*_pivot((0.005, 0.0, 0.015)))
    assert c["average_lateral_mm"] == pytest.approx(15.0, abs=0.5)


def test_a_turn_that_changes_sides_shares_its_instantaneous_centres():
    a = _pivot((0.0, 0.0, 0.02), turn_deg=4.0, n=40)
    b = _pivot((0.0, 0.0, -0.02), turn_deg=4.0, n=120)
    # continue the second pivot from where the first ended: a lateral third of the stance, then a medial two thirds
    R_end = knee_rotation(a[0][-1:], a[1][-1:], a[2][-1:])[0]
    ir = a[2][-1] + b[2]
    R = knee_rotation(b[0], b[1], ir)
    C = np.array([0.0, 0.0, -0.02])
    p = np.array([a[3][-1], a[4][-1], a[5][-1]]) + (R_end - R) @ C
    coords = [np.concatenate([x, y]) for x, y in zip(a, (b[0], b[1], ir, p[:, 0], p[:, 1], p[:, 2]))]
    c = rotation_centre(*coords)
    assert c["instantaneous_medial_share"] == pytest.approx(120 / 159, abs=0.03)
    assert c["average_side"] == "medial"


def test_no_axial_turn_is_undetermined():
    fl, ad, ir, x, y, z = _pivot((0.0, 0.0, 0.02), turn_deg=0.9 * np.degrees(MIN_RANGE))
    c = rotation_centre(fl, ad, ir, x, y, z)
    assert c["status"] == "undetermined" and "turns" in c["reason"]
    # a pure translation does not turn the femur's axis either
    c = rotation_centre(fl, ad, np.zeros_like(ir), np.linspace(0, 0.004, len(fl)), y, z)
    assert c["status"] == "undetermined"


def test_the_in_vivo_finding_is_koo_and_andriacchi_2008():
    ref = lit.KNEE_PIVOT_IN_VIVO
    assert "Koo & Andriacchi 2008" in ref["source"] and "J Biomech 41:1269" in ref["source"] and "46" in ref["source"]
    assert ref["instantaneous_medial_share_below"] == 0.25


def test_the_summary_has_the_pivot_of_the_model_beside_koo_and_andriacchi(tmp_path):
    from knee_fmu.report.cosim import _rotation_centre_md, compare_trial_kinematics, stance_rotation_centre
    from tests.cosim.test_report_stance import DURATION, HEEL_STRIKE, _result, _trial

    res = _result()
    c = compare_trial_kinematics(res, _trial(tmp_path / "trial.mot"), HEEL_STRIKE, DURATION)
    rc = stance_rotation_centre(res, c)
    assert rc["status"] == "computed" and rc["model"]["status"] == "computed"
    # the report's centre is the direct computation on the stance samples
    st = res.columns["Gait.gait.in_stance"] > 0.5
    cols = [res.columns[k][st] for k in ("Gait.knee.flexion", "Knee.tibia.adduction", "Knee.tibia.internal_rotation",
                                          "Knee.tibia.anterior", "Knee.tibia.superior", "Knee.tibia.lateral")]
    assert rc["model"]["average_lateral_mm"] == pytest.approx(rotation_centre(*cols)["average_lateral_mm"], rel=1e-12)
    # that trial has knee_rot_r and knee_tx_r only: no pivot of its own
    assert rc["trial"] is None and rc["in_vivo"]["short"] == "Koo & Andriacchi 2008"
    md = "\n".join(_rotation_centre_md(rc))
    assert "## Where the knee pivots in stance" in md and "| model |" in md and "trial (its own" not in md
    row = next(line for line in md.splitlines() if line.startswith("| model |"))
    assert f"{rc['model']['average_lateral_mm']:+.1f}, {rc['model']['average_anterior_mm']:+.1f}" in row
    # without the stance flag there is nothing to say
    del res.columns["Gait.gait.in_stance"]
    assert stance_rotation_centre(res, c)["status"] == "skipped"


def test_a_trial_with_all_six_knee_coordinates_gets_its_own_pivot(tmp_path):
    from knee_fmu.interop.opensim_files import write_table
    from knee_fmu.report.cosim import _rotation_centre_md, compare_trial_kinematics, stance_rotation_centre
    from tests.cosim.test_report_stance import DURATION, HEEL_STRIKE, _result

    res = _result()
    t = np.linspace(0.0, 2.5, 4001)
    ph = np.clip((t - HEEL_STRIKE) / DURATION, 0.0, 1.0)
    cols = {"time": t}
    for name, col, deg in (("knee_flex_r", "Gait.knee.flexion", True), ("knee_add_r", "Knee.tibia.adduction", True),
                           ("knee_rot_r", "Knee.tibia.internal_rotation", True), ("knee_tx_r", "Knee.tibia.anterior", False),
                           ("knee_ty_r", "Knee.tibia.superior", False), ("knee_tz_r", "Knee.tibia.lateral", False)):
        y = np.interp(ph, res.columns["Gait.gait.phase"], res.columns[col])
        cols[name] = np.degrees(y) if deg else y
    trial = write_table(tmp_path / "trial.mot", cols, in_degrees=True, name="trial_ik")
    rc = stance_rotation_centre(res, compare_trial_kinematics(res, trial, HEEL_STRIKE, DURATION))
    # the trial is the model's own motion, resampled: the same pivot
    assert rc["trial"]["status"] == "computed"
    assert rc["trial"]["average_lateral_mm"] == pytest.approx(rc["model"]["average_lateral_mm"], abs=0.2)
    assert "| trial (its own knee coordinates) |" in "\n".join(_rotation_centre_md(rc))
