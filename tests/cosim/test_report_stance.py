"""Gait report: stance internal rotation and anterior translation beside the trial's knee_rot_r / knee_tx_r and the
in-vivo range band of Kefala et al. 2017, and the medial share of the stance contact impulse
(knee_fmu.report.cosim.stance_kinematics, stance_kinematics.png, summary.md; issue 22, deliverable 4).

The results table is the synthetic one of tests/test_figures.py (stance at phase < 0.62, one cycle of 1 s) with
known sinusoids in stance: internal rotation C + A sin(u), u = 2 pi phase / 0.62 (one period over stance: range 2A,
mean C), and a trial knee_rot_r = C + D + A sin(u + PHI), so that over the period the RMS difference is
sqrt(D^2 + A^2 (1 - cos PHI)) and the correlation cos PHI. Every figure in the table is also computed here directly
from the arrays.
"""

import json
import math

import numpy as np
import pytest

from knee_fmu.core import literature as lit
from knee_fmu.interop.opensim_files import write_table
from knee_fmu.report.cosim import (
    STANCE_KINEMATICS_FIGURE,
    medial_share,
    read_measured_contact,
    stance_kinematics,
    stance_kinematics_figure,
    write_cycles_summary,
    write_gait_report,
)
from tests.test_figures import _gait_result, check_figure

HEEL_STRIKE, DURATION, STANCE = 0.7, 1.0, 0.62      # s, s, stance fraction of _gait_result
IR_MEAN, IR_AMP = 2.0, 4.0                          # deg: C, A
TRIAL_OFFSET, TRIAL_PHASE = -1.0, math.pi / 3       # deg, rad: D, PHI
AP_MEAN, AP_AMP = 0.5, 1.5                          # mm


def _u(phase):
    return 2 * np.pi * np.asarray(phase) / STANCE


def _result(ir_amp=IR_AMP, medial=None, lateral=None):
    res = _gait_result()
    p = res.columns["Gait.gait.phase"]
    res.columns["Knee.tibia.internal_rotation"] = np.radians(IR_MEAN + ir_amp * np.sin(_u(p)))
    res.columns["Knee.tibia.anterior"] = 1e-3 * (AP_MEAN + AP_AMP * np.sin(_u(p)))
    if medial is not None:
        res.columns["Knee.contact.medial.force"] = np.full_like(p, medial)
        res.columns["Knee.contact.lateral.force"] = np.full_like(p, lateral)
    return res


def _trial(path, with_knee_coordinates=True):
    """An IK .mot (deg, m) over 0..2.5 s: the model's flexion, and (``with_knee_coordinates``) knee_rot_r shifted by D
    and PHI from the model's, knee_tx_r equal to the model's anterior translation; without them it is like a JW trial's,
    which has only the knee angle."""
    res = _gait_result()
    t = np.linspace(0.0, 2.5, 2001)
    p = np.clip((t - HEEL_STRIKE) / DURATION, 0.0, 1.0)
    cols = {"time": t, "knee_flex_r": np.degrees(np.interp(p, res.columns["Gait.gait.phase"], res.columns["Gait.knee.flexion"]))}
    if with_knee_coordinates:
        cols["knee_rot_r"] = IR_MEAN + TRIAL_OFFSET + IR_AMP * np.sin(_u(p) + TRIAL_PHASE)
        cols["knee_tx_r"] = 1e-3 * (AP_MEAN + AP_AMP * np.sin(_u(p)))
    return write_table(path, cols, in_degrees=True, name="trial_ik")


def test_the_band_is_kefala_2017():
    ref = lit.STANCE_KINEMATICS_IN_VIVO
    assert ref["internal_rotation_range_deg"] == (3.6, 1.1)
    assert ref["anterior_translation_range_mm"] == (3.4, 1.57)
    assert "Kefala" in ref["source"] and "2017" in ref["source"] and "Med Sci Sports Exerc 49:2260" in ref["source"]


def test_table_numbers_are_the_direct_computation(tmp_path):
    from knee_fmu.report.cosim import compare_trial_kinematics

    res = _result()
    c = compare_trial_kinematics(res, _trial(tmp_path / "ik.mot"), HEEL_STRIKE, DURATION)
    sk = stance_kinematics(res, c)
    assert sk["status"] == "computed" and sk["source"] == lit.STANCE_KINEMATICS_IN_VIVO["source"]
    st = res.columns["Gait.gait.in_stance"] > 0.5
    ir = np.degrees(res.columns["Knee.tibia.internal_rotation"][st])
    q = sk["quantities"]["internal_rotation"]
    # direct computation from the arrays
    assert q["model_range"] == pytest.approx(np.ptp(ir), rel=1e-12) and q["model_mean"] == pytest.approx(np.mean(ir), rel=1e-12)
    t_trial = HEEL_STRIKE + res.columns["Gait.gait.phase"][st] * DURATION
    trial = IR_MEAN + TRIAL_OFFSET + IR_AMP * np.sin(_u((t_trial - HEEL_STRIKE) / DURATION) + TRIAL_PHASE)
    assert q["trial"]["rms_difference"] == pytest.approx(np.sqrt(np.mean((ir - trial) ** 2)), abs=1e-3)
    assert q["trial"]["correlation"] == pytest.approx(np.corrcoef(ir, trial)[0, 1], abs=1e-4)
    # and the known sinusoid's figures: range 2A, mean C, RMS sqrt(D^2 + A^2 (1 - cos PHI)), correlation cos PHI
    assert q["model_range"] == pytest.approx(2 * IR_AMP, abs=0.01) and q["model_mean"] == pytest.approx(IR_MEAN, abs=0.05)
    rms = math.sqrt(TRIAL_OFFSET ** 2 + IR_AMP ** 2 * (1 - math.cos(TRIAL_PHASE)))      # 3 deg
    assert q["trial"]["rms_difference"] == pytest.approx(rms, abs=0.05)
    assert q["trial"]["correlation"] == pytest.approx(math.cos(TRIAL_PHASE), abs=0.02)
    assert q["trial"]["mean_offset"] == pytest.approx(-TRIAL_OFFSET, abs=0.05)
    # the band: the cited mean range about the model's stance mean; 8 deg is outside 3.6 +/- 1.1 deg
    r, sd = lit.STANCE_KINEMATICS_IN_VIVO["internal_rotation_range_deg"]
    assert q["band"] == pytest.approx([q["model_mean"] - r / 2, q["model_mean"] + r / 2])
    assert q["band_plus_sd"] == pytest.approx([q["model_mean"] - (r + sd) / 2, q["model_mean"] + (r + sd) / 2])
    assert q["range_within_in_vivo"] is False
    a = sk["quantities"]["anterior_translation"]
    ap = 1e3 * res.columns["Knee.tibia.anterior"][st]
    assert a["unit"] == "mm" and a["model_range"] == pytest.approx(np.ptp(ap), rel=1e-12)
    assert a["model_range"] == pytest.approx(2 * AP_AMP, abs=0.01)           # 3.0 mm: inside 3.4 +/- 1.57 mm
    assert a["range_within_in_vivo"] is True
    assert a["trial"]["rms_difference"] < 0.01 and a["trial"]["correlation"] == pytest.approx(1.0, abs=1e-4)
    # a range of 3.5 deg lies inside the in-vivo band
    assert stance_kinematics(_result(ir_amp=1.75), c)["quantities"]["internal_rotation"]["range_within_in_vivo"] is True


def test_medial_share_is_the_stance_impulse_ratio(tmp_path):
    x = np.linspace(0.0, 100.0, 11)
    st = x < 55
    assert medial_share(x, np.full(11, 600.0), np.full(11, 400.0), st) == pytest.approx(0.6)
    med = np.where(x < 30, 900.0, 300.0)
    direct = np.trapezoid(med[st], x[st]) / np.trapezoid(med[st] + 200.0, x[st])
    assert medial_share(x, med, np.full(11, 200.0), st) == pytest.approx(direct)
    assert medial_share(x, np.zeros(11), np.zeros(11), st) is None


@pytest.mark.integration   # end to end: the gait report with its figures
def test_report_figure_and_tables(tmp_path):
    res = _result(medial=600.0, lateral=400.0)
    meas_csv = tmp_path / "kcf.csv"
    t = np.linspace(0.0, 2.5, 501)
    meas_csv.write_text("time,medial_N,lateral_N\n" + "".join(f"{v:.4f},650,350\n" for v in t))
    s = write_gait_report(res, tmp_path / "out", 77.5, trial_ik=_trial(tmp_path / "ik.mot"), trial_window=(HEEL_STRIKE, DURATION),
                          measured=read_measured_contact(meas_csv))
    out = tmp_path / "out"
    assert (out / STANCE_KINEMATICS_FIGURE).stat().st_size > 10_000
    assert s["stance_medial_share"] == pytest.approx(0.6) and s["measured_contact"]["stance_medial_share"]["measured"] == pytest.approx(0.65)
    assert json.loads((out / "summary.json").read_text())["stance_kinematics"]["quantities"].keys() == {"internal_rotation",
                                                                                                      "anterior_translation"}
    md = (out / "summary.md").read_text()
    q = s["stance_kinematics"]["quantities"]["internal_rotation"]
    assert "## Stance internal rotation and anterior translation beside the in-vivo range" in md
    # and where the knee pivots (tests/cosim/test_report_pivot.py has its numbers)
    assert s["stance_rotation_centre"]["status"] == "computed" and "## Where the knee pivots in stance" in md
    row = next(line for line in md.splitlines() if line.startswith("| internal rotation |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == f"{q['model_min']:.1f} to {q['model_max']:.1f} deg ({q['model_range']:.1f})" and "(8.0)" in cells[1]
    assert cells[3] == "3.6 +/- 1.1 deg (Kefala et al. 2017)" and cells[4] == "no"
    assert cells[6] == f"{q['trial']['rms_difference']:.2f} deg" == "3.00 deg" and cells[8] == "0.50"
    ap_row = next(line for line in md.splitlines() if line.startswith("| anterior translation |"))
    assert "(3.0)" in ap_row and "| 3.4 +/- 1.57 mm (Kefala et al. 2017) | yes |" in ap_row
    assert "| medial share of the stance contact impulse (medial / total) | 0.60 | measured 0.65 |" in md
    assert "Medial share of the stance contact impulse (medial / total, first cycle, heel strike to toe-off): model 0.60, " \
           "measured 0.65 (`kcf.csv`)." in md
    # the figure: model, trial and the cited band (its height the in-vivo mean range, about the model's stance mean)
    fig = stance_kinematics_figure(res, s["stance_kinematics"], s["kinematics_vs_trial"])
    axes = fig.axes
    ys = [p.get_paths()[0].vertices[:, 1] for p in axes[0].collections if p.get_label().startswith("in vivo stance range")]
    assert len(ys) == 1 and (ys[0].min(), ys[0].max()) == pytest.approx(tuple(q["band"]))
    assert ys[0].max() - ys[0].min() == pytest.approx(3.6)
    labels = check_figure(fig, 2)
    for v in labels.values():
        assert any("Kefala et al. 2017" in lab for lab in v) and any(lab.startswith("model (range") for lab in v)
    assert {lab for v in labels.values() for lab in v if lab.startswith("trial ")} == {"trial knee_rot_r (range 8.0 deg)",
                                                                                      "trial knee_tx_r (range 3.0 mm)"}
    assert "not absolute curves" in fig.get_supxlabel() and "Kefala et al. 2017" in fig.get_supxlabel()


@pytest.mark.integration   # end to end: the gait report with its figures
def test_a_trial_without_knee_coordinates_gives_the_model_alone(tmp_path):
    res = _result()
    s = write_gait_report(res, tmp_path / "out", 77.5, trial_ik=_trial(tmp_path / "ik.mot", with_knee_coordinates=False),
                          trial_window=(HEEL_STRIKE, DURATION), user_trial=True)
    assert s["kinematics_vs_trial"]["status"] == "compared"
    assert (tmp_path / "out" / STANCE_KINEMATICS_FIGURE).stat().st_size > 10_000
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "| n/a (no knee_rot_r in the trial IK file: the model alone) | n/a | n/a | n/a |" in md
    assert "model 0." in md and "no measured contact given (gait_cycle.py --measured-contact)" in md
    labels = check_figure(stance_kinematics_figure(res, s["stance_kinematics"], s["kinematics_vs_trial"]), 2)
    assert not any(lab.startswith("trial ") for v in labels.values() for lab in v)
    # no trial file at all: the model and the band still
    s2 = write_gait_report(res, tmp_path / "out2", 77.5, trial_ik=None)
    assert s2["stance_kinematics"]["quantities"]["internal_rotation"]["trial"] is None
    assert (tmp_path / "out2" / STANCE_KINEMATICS_FIGURE).is_file()
    # the cycles summary tables each cycle's medial share and stance ranges
    for k, x in enumerate((s, s2)):
        x.update(trial_cycle_index=k + 1, trial_heel_strike=0.7 + k, trial_duration=1.0, trial_stance_fraction=0.62)
    write_cycles_summary([s, s2], tmp_path)
    cycles = (tmp_path / "summary.md").read_text()
    share = f"{s['stance_medial_share']:.2f}"
    assert "medial share of the stance impulse, model / measured | stance IR range (deg), within in vivo 3.6 +/- 1.1" in cycles
    assert f"| {share} / n/a | 8.0, no | 3.0, yes |" in cycles


def test_restraint_table_tool_reads_the_model_share_and_ap_range_without_a_measurement():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "tools" / "gait_restraint_table.py"
    spec = importlib.util.spec_from_file_location("gait_restraint_table", path)
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    s = {"completed": True, "stance_medial_share": 0.79,
         "stance_kinematics": {"quantities": {"anterior_translation": {"model_range": 3.14}}}}
    row = tool.figures(s)
    assert row["medial share, model / measured"] == (0.79, None) and tool.cell(row["medial share, model / measured"]) == "0.79 / -"
    assert tool.cell(row["stance AP range (mm)"]) == "3.1"
    s["measured_contact"] = {"stance_medial_share": {"model": 0.78, "measured": 0.64}}
    assert tool.cell(tool.figures(s)["medial share, model / measured"]) == "0.78 / 0.64"
    # the pivot: '-' without the entry (an older run), the model's centre and share with it
    assert tool.cell(row["pivot: average centre, lateral (mm)"]) == "-" and tool.cell(row["pivot: medial instantaneous share"]) == "-"
    s["stance_rotation_centre"] = {"status": "computed", "model": {"average_lateral_mm": 12.77, "instantaneous_medial_share": 0.413}}
    row = tool.figures(s)
    assert tool.cell(row["pivot: average centre, lateral (mm)"]) == "12.8" and tool.cell(row["pivot: medial instantaneous share"]) == "0.41"


def test_the_summary_reports_the_optimizations_largest_reserves():
    """The static optimization's reserve actuators (gait.reserve_moment.*) reach summary.json and summary.md as the
    largest magnitude over the run; without the columns (an older gait FMU) the row is left out."""
    from knee_fmu.report.cosim import _summary_md, gait_summary

    res = _gait_result()
    assert "peak_knee_reserve_moment_Nm" not in gait_summary(res, 77.5)
    phase = res.array("time")
    for k, joint in enumerate(("hip", "knee", "ankle")):
        res.columns[f"Gait.gait.reserve_moment.{joint}"] = -(k + 1) * 0.25 * np.sin(np.pi * phase)
    s = gait_summary(res, 77.5)
    assert [s[f"peak_{j}_reserve_moment_Nm"] for j in ("hip", "knee", "ankle")] == pytest.approx([0.25, 0.5, 0.75], abs=1e-4)
    md = _summary_md(s)
    assert "| largest reserve actuator moment: hip / knee / ankle (static optimization; 0 under the rules) | 0.25 / 0.50 / 0.75 N.m |" in md
