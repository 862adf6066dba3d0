"""Gait summary: contact area and pressure beside the literature, and the stance knee coordinates beside a
trial's own (knee_fmu.report.cosim.compare_trial_kinematics, trial_kinematics.png, summary.md).

The gait result is the synthetic one of tests/test_figures.py; the trial is written here as an IK .mot in
degrees and metres whose coordinates are the model's plus known offsets, so the RMS differences are known.
The test on the shared walking trial skips when ../shared is absent.
"""

import json

import numpy as np
import pytest

from knee_fmu.interop.opensim_files import write_table
from knee_fmu.report.cosim import TRIAL_KNEE_COORDINATES, compare_trial_kinematics, write_gait_report
from tests.conftest import SHARED
from tests.test_figures import _gait_result, check_figure

HEEL_STRIKE, DURATION = 0.7, 1.0          # s: the cycle's heel strike in the trial's clock, cycle duration
OFFSETS = {"knee_add_r": 1.0, "knee_rot_r": -2.0, "knee_tx_r": 0.5, "knee_ty_r": 0.0, "knee_tz_r": -1.5}   # deg / mm


def _result():
    res = _gait_result()
    for k, c in enumerate(("anterior", "superior", "lateral")):      # translations that vary inside stance
        res.columns[f"Knee.tibia.{c}"] = 0.002 * (k + 1) * np.sin(2 * np.pi * res.columns["Gait.gait.phase"] + k)
    res.columns["Knee.contact.medial.area"] = np.full_like(res.columns["time"], 3e-4)       # m2
    res.columns["Knee.contact.lateral.area"] = np.full_like(res.columns["time"], 2e-4)
    res.columns["Knee.contact.medial.peak_pressure"] = 2.5 * res.columns["Knee.contact.medial.force"] / 3e-4   # Pa
    res.columns["Knee.contact.lateral.peak_pressure"] = 2.0 * res.columns["Knee.contact.lateral.force"] / 2e-4
    return res


def _trial(path, res, offsets=OFFSETS, drop=()):
    """An IK .mot (deg, m) over 0..2.5 s whose knee coordinates at heel strike + phase * duration are the model's
    plus ``offsets`` (deg or mm); knee_flex_r is the gait FMU's flexion."""
    t = np.linspace(0.0, 2.5, 1001)
    ph, cols = res.columns["Gait.gait.phase"], {"time": t}
    p = np.clip((t - HEEL_STRIKE) / DURATION, 0.0, 1.0)
    cols["knee_flex_r"] = np.degrees(np.interp(p, ph, res.columns["Gait.knee.flexion"]))
    for column, var, _, rotation in TRIAL_KNEE_COORDINATES:
        y = np.interp(p, ph, res.columns[f"Knee.{var}"])
        cols[column] = np.degrees(y) + offsets[column] if rotation else y + 1e-3 * offsets[column]
    for c in drop:
        cols.pop(c)
    return write_table(path, cols, in_degrees=True, name="trial_ik")


def test_rms_differences_are_the_offsets(tmp_path):
    res = _result()
    c = compare_trial_kinematics(res, _trial(tmp_path / "ik.mot", res), HEEL_STRIKE, DURATION)
    assert c["status"] == "compared" and c["stance_samples"] == int(np.sum(res.columns["Gait.gait.in_stance"] > 0.5))
    assert c["flexion_alignment"]["rms_difference"] < 0.05                    # same clock, same flexion
    for column, off in OFFSETS.items():
        v = c["coordinates"][column]
        assert v["unit"] == ("deg" if column in ("knee_add_r", "knee_rot_r") else "mm")
        assert v["mean_offset"] == pytest.approx(-off, abs=0.02)              # model - trial
        assert v["rms_difference"] == pytest.approx(abs(off), abs=0.02)
        assert v["rms_difference_offset_removed"] < 0.02
        assert v["model_range"] == pytest.approx(v["trial_range"], abs=0.05)
    # a wrong heel strike is seen in the alignment check and in the differences
    late = compare_trial_kinematics(res, tmp_path / "ik.mot", HEEL_STRIKE + 0.15, DURATION)
    assert late["flexion_alignment"]["rms_difference"] > 5.0
    assert late["coordinates"]["knee_rot_r"]["rms_difference_offset_removed"] > 0.5


def test_skipped_with_a_reason(tmp_path):
    res = _result()
    assert "no trial IK file" in compare_trial_kinematics(res, None, HEEL_STRIKE, DURATION)["reason"]
    missing = compare_trial_kinematics(res, tmp_path / "none.mot", HEEL_STRIKE, DURATION)
    assert missing["status"] == "skipped" and "not found" in missing["reason"] and "none.mot" in missing["reason"]
    outside = compare_trial_kinematics(res, _trial(tmp_path / "ik.mot", res), 10.0, DURATION)
    assert outside["status"] == "skipped" and "does not cover" in outside["reason"]
    part = compare_trial_kinematics(res, _trial(tmp_path / "ik2.mot", res, drop=("knee_tx_r", "knee_ty_r")), HEEL_STRIKE, DURATION)
    assert part["status"] == "compared" and part["missing"] == ["knee_tx_r", "knee_ty_r"]
    assert set(part["coordinates"]) == {"knee_add_r", "knee_rot_r", "knee_tz_r"}


@pytest.mark.integration   # end to end: the gait report with its figures
def test_summary_and_figure(tmp_path):
    res = _result()
    ik = _trial(tmp_path / "ik.mot", res)
    summary = write_gait_report(res, tmp_path / "out", 77.5, trial_ik=ik, trial_window=(HEEL_STRIKE, DURATION))
    assert summary["kinematics_vs_trial"]["status"] == "compared"
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["kinematics_vs_trial"]["coordinates"].keys() == set(OFFSETS)
    md = (tmp_path / "out" / "summary.md").read_text()
    i_peak = int(np.argmax((res.columns["Knee.contact.medial.force"] + res.columns["Knee.contact.lateral.force"])
                           * (res.columns["Gait.gait.in_stance"] > 0.5)))
    mean = res.columns["Knee.contact.medial.force"][i_peak] / 3e-4 / 1e6
    assert "| medial contact area at the stance peak | 300 mm2 (at " in md and f"| {mean:.2f} MPa |" in md
    assert "Fukubayashi & Kurosawa 1980" in md and "target <= 15 MPa" in md
    assert "## Stance secondary kinematics beside the trial's own knee coordinates" in md
    assert "| internal rotation (knee_rot_r) |" in md and "| +2.00 deg |" in md      # model - trial = +2 deg
    assert "| user trial |" not in md                                             # not mistaken for the user trial table
    from knee_fmu.report.cosim import trial_kinematics_figure

    labels = check_figure(trial_kinematics_figure(res, summary["kinematics_vs_trial"]), 1 + len(OFFSETS))
    assert all(any(lab.startswith("trial knee_") for lab in v) for v in labels.values())
    assert (tmp_path / "out" / "trial_kinematics.png").stat().st_size > 10_000
    # without a trial file: the summary states why
    s2 = write_gait_report(res, tmp_path / "out2", 77.5, trial_ik=tmp_path / "absent.mot")
    assert s2["kinematics_vs_trial"]["status"] == "skipped"
    assert "Comparison skipped: trial IK file" in (tmp_path / "out2" / "summary.md").read_text()
    assert not (tmp_path / "out2" / "trial_kinematics.png").exists()


@pytest.mark.skipif(not (SHARED / "reference" / "overground_17_ik.mot").is_file(),
                    reason="the walking trial ../shared/reference/overground_17_ik.mot is not present")
def test_the_shared_trial_has_the_compared_columns_in_its_units():
    from knee_fmu.gait.opensim import read_mot
    from knee_fmu.report.cosim import normative_trial_window

    ik = read_mot(SHARED / "reference" / "overground_17_ik.mot")           # rotations read in rad (inDegrees=yes)
    hs, dur = normative_trial_window()
    assert ik["time"][0] <= hs and hs + dur <= ik["time"][-1] + 1e-9         # the normative cycle lies in the trial
    for column, _, _, rotation in TRIAL_KNEE_COORDINATES:
        y = ik[column]
        assert np.all(np.abs(y) < (np.radians(15.0) if rotation else 0.01)), column   # deg -> rad, translations in m
