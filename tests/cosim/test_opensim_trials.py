"""Other people's OpenSim trials: coordinate names and signs, any right cycle, the right foot's force set, the body
mass from whole strides on the plates, measured contact forces beside the model, and nothing lost on a refused rerun.

A synthetic gait2392-named walk (tests/cosim/cosim_trials.py:walking_trial, made from the bundled normative cycle)
runs without ../shared; the three Grand Challenge JW trials (../shared/reference/grandchallenge-jw/) skip without it.
"""

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest
from cosim_trials import ROOT, built_fmus, walking_trial

from knee_fmu.gait import GaitDataError
from knee_fmu.gait.opensim import body_mass_from_grf, check_swing_flexion, knee_flexion_source, read_mot
from knee_fmu.report.cosim import (
    MeasuredContactError,
    compare_measured_contact,
    compare_trial_kinematics,
    read_measured_contact,
    trial_kinematics_figure,
    write_gait_report,
)

SHARED = Path(os.environ.get("KNEE_FMU_SHARED", ROOT.parent / "shared"))
JW = SHARED / "reference" / "grandchallenge-jw"
JW_TRIALS = ("bouncy7", "mtpgait3", "ngait_tm_fast1")
needs_jw = pytest.mark.skipif(not (JW / "bouncy7_ik.mot").is_file(), reason=f"Grand Challenge JW trials absent ({JW}; ../shared missing)")
JW_MASS, JW_HEIGHT = 66.7, 1.68          # kg, m: the competition's subject file (../shared/README.md)


def gait_cycle_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("gait_cycle", ROOT / "cosim_examples" / "gait_cycle.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    return walking_trial(tmp_path_factory.mktemp("walk"))


# ---------------------------------------------------------------- names and signs

def test_knee_flexion_column_and_sign_from_names_or_the_caller():
    t = np.zeros(3)
    assert knee_flexion_source({"time": t, "knee_flex_r": t})["sign"] == 1.0
    raj = knee_flexion_source({"time": t, "knee_angle_r": t, "knee_angle_r_beta": t})
    assert raj["sign"] == 1.0 and raj["source_model"] == "rajagopal"
    with pytest.raises(GaitDataError, match="--source-model gait2392"):
        knee_flexion_source({"time": t, "knee_angle_r": -np.ones(3)})
    for model, sign in (("gait2392", -1.0), ("gait2354", -1.0), ("rajagopal", 1.0), ("Rajagopal2016", 1.0)):
        assert knee_flexion_source({"time": t, "knee_angle_r": t}, model)["sign"] == sign
    assert knee_flexion_source({"time": t, "knee_angle_r": t}, knee_flexion_sign=-1)["sign"] == -1.0
    with pytest.raises(GaitDataError, match="contradicts --source-model gait2392"):
        knee_flexion_source({"time": t, "knee_angle_r": t}, "gait2392", knee_flexion_sign=1)
    with pytest.raises(GaitDataError, match="names knee flexion 'knee_flex_r'.*it has 'knee_angle_r'"):
        knee_flexion_source({"time": t, "knee_angle_r": t}, "jam")


def test_swing_must_flex():
    t = np.linspace(0, 1, 101)
    flex = np.radians(60) * np.exp(-((t - 0.8) / 0.1) ** 2)
    assert np.degrees(check_swing_flexion(t, flex, [(0.6, 1.0)], "x")) == pytest.approx(60, abs=0.1)
    with pytest.raises(GaitDataError, match=r"with --source-model rajagopal, knee flexion in swing .* peaks at -?[01] deg and reaches -60"):
        check_swing_flexion(t, -flex, [(0.6, 1.0)], "--source-model rajagopal")


def test_gait2392_names_read_with_the_stated_sign(walk):
    ik, grf, _ = walk
    tr = gait_cycle_module().fit_user_trial(ik, grf, 70.0, 1.70, source_model="gait2392")
    assert tr["knee_flexion_column"] == "knee_angle_r" and tr["knee_flexion_sign"] == -1.0
    assert 55 < tr["swing_peak_flexion_deg_in_files"] < 75


# ---------------------------------------------------------------- any cycle, its own stance

def test_every_cycle_with_its_own_stance(walk):
    from knee_fmu.gait import cycle_toml

    ik, grf, _ = walk
    cyc = cycle_toml.load_cycle()
    mod = gait_cycle_module()
    for k in (1, 2, 3):
        tr = mod.fit_user_trial(ik, grf, 70.0, 1.70, source_model="gait2392", cycle_index=k)
        assert tr["cycle_index"] == k and tr["right_cycles_in_files"] == 3
        assert tr["heel_strike"] == pytest.approx((k - 1) * cyc.duration, abs=0.01)
        assert tr["duration"] == pytest.approx(cyc.duration, abs=0.005) and tr["cycle_from"] == "grf"
        assert tr["stance_fraction"] == pytest.approx(cyc.stance_fraction, abs=0.01)     # this cycle's toe-off
    by_time = mod.fit_user_trial(ik, grf, 70.0, 1.70, source_model="gait2392", cycle_start=2.1)
    assert by_time["cycle_index"] == 3


def test_force_set_named_or_chosen_with_the_reason(walk):
    ik, grf, _ = walk
    mod = gait_cycle_module()
    auto = mod.fit_user_trial(ik, grf, 70.0, 1.70, source_model="gait2392")
    assert auto["force_prefix"] == "ground_force_" and "nearest the right ankle" in auto["force_set_reason"]
    assert "1_ground_force_" in auto["force_set_reason"]
    given = mod.fit_user_trial(ik, grf, 70.0, 1.70, source_model="gait2392", right_force_set="ground_force")
    assert given["force_prefix"] == "ground_force_" and given["force_set_reason"].startswith("given with --right-force-set")


# ---------------------------------------------------------------- body mass

def _feet(grf, t0=-np.inf):
    from knee_fmu.gait.opensim import merge_intervals, stance_intervals

    return {f: merge_intervals([iv for iv in stance_intervals(grf["time"], grf[p + "vy"], 20.0)]) for f, p in
            (("right", "ground_force_"), ("left", "1_ground_force_"))}


def test_mass_from_whole_strides_with_every_foot_on_a_plate(walk):
    from knee_fmu.core.constants import GRAVITY
    from knee_fmu.gait import cycle_toml

    _, grf_path, _ = walk
    grf = read_mot(grf_path)
    T = cycle_toml.load_cycle().duration
    span = (grf["time"][0], grf["time"][-1])
    est = body_mass_from_grf(grf, _feet(grf), T, span, GRAVITY)
    t = grf["time"]
    m = (t >= est["windows"][0][0]) & (t < est["windows"][-1][1])
    total = grf["ground_force_vy"] + grf["1_ground_force_vy"]
    assert len(est["windows"]) >= 3
    assert est["mass_kg"] == pytest.approx(np.mean(total[m]) / GRAVITY, rel=2e-3)
    # the left foot steps off the plates for its second stance: no stride holding that stance is used
    off = dict(grf)
    lft = _feet(grf)["left"][2]
    off["1_ground_force_vy"] = np.where((t >= lft[0]) & (t <= lft[1]), 0.0, grf["1_ground_force_vy"])
    est2 = body_mass_from_grf(off, _feet(off), T, span, GRAVITY)
    assert est2["mass_kg"] == pytest.approx(est["mass_kg"], rel=0.01)
    assert all(b <= lft[0] - 0.1 or a >= lft[1] + 0.1 for a, b in est2["windows"]), (est2["windows"], lft)
    # the plain mean over the same span is far too low: that is what the old estimate did
    assert np.mean(off["ground_force_vy"] + off["1_ground_force_vy"]) / GRAVITY < 0.9 * est["mass_kg"]
    # the other foot never on a plate: no estimate, and why
    none = body_mass_from_grf(grf, {"right": _feet(grf)["right"], "left": []}, T, span, GRAVITY)
    assert none["mass_kg"] is None and "left foot" in none["reason"]


def test_given_mass_far_from_the_estimate_is_warned_about(walk):
    ik, grf, _ = walk
    mod = gait_cycle_module()
    est = mod.fit_user_trial(ik, grf, None, 1.70, source_model="gait2392")
    assert est["body_mass_source"].startswith("estimated from the GRF")
    close = mod.fit_user_trial(ik, grf, est["body_mass"] * 1.02, 1.70, source_model="gait2392")
    far = mod.fit_user_trial(ik, grf, est["body_mass"] * 1.05, 1.70, source_model="gait2392")
    assert close["warnings"] == [] and far["body_mass_source"] == "given with --body-mass"
    assert len(far["warnings"]) == 1 and "differs from the GRF's estimate" in far["warnings"][0] and "-4.8 %" in far["warnings"][0]


# ---------------------------------------------------------------- measured contact

def _result_and_measured(tmp_path, scale=1.0, shift=0.0):
    from tests.test_figures import _gait_result

    res = _gait_result()
    hs, dur = 2.0, 1.0
    t = np.linspace(1.5, 3.5, 801)
    p = np.clip((t - hs) / dur, 0, 1)
    med = scale * np.interp(p, res.columns["Gait.gait.phase"], res.columns["Knee.contact.medial.force"]) + shift
    lat = scale * np.interp(p, res.columns["Gait.gait.phase"], res.columns["Knee.contact.lateral.force"]) + shift
    path = tmp_path / "kcf.csv"
    path.write_text("# made-up measurement\ntime,lateral_N,medial_N,total_N\n"
                    + "".join(f"{a:.6f},{b:.4f},{c:.4f},{b + c:.4f}\n" for a, b, c in zip(t, lat, med)))
    return res, read_measured_contact(path), hs, dur


def test_measured_equal_to_the_model_gives_zero_error(tmp_path):
    res, meas, hs, dur = _result_and_measured(tmp_path)
    c = compare_measured_contact(res, meas, hs, dur, 70.0)
    for k in ("medial", "lateral", "total"):
        for where in ("cycle", "stance"):
            assert c["compartments"][k][where]["rms_N"] < 0.5 and c["compartments"][k][where]["r2"] > 0.9999
        for a, b in zip(c["compartments"][k]["peaks_model"], c["compartments"][k]["peaks_measured"]):
            assert a["cycle_pct"] == pytest.approx(b["cycle_pct"], abs=0.5) and a["N"] == pytest.approx(b["N"], rel=1e-3)
    assert c["compartments"]["medial"]["peaks_model"][1]["cycle_pct"] == pytest.approx(45, abs=1)   # the medial hump
    assert c["stance_medial_share"]["model"] == pytest.approx(c["stance_medial_share"]["measured"], abs=1e-4)


@pytest.mark.integration   # end to end: gait reports and figures from trial files
def test_measured_offset_gives_its_rms_and_a_plot(tmp_path):
    res, meas, hs, dur = _result_and_measured(tmp_path, shift=100.0)
    c = compare_measured_contact(res, meas, hs, dur, 70.0)
    assert c["compartments"]["medial"]["cycle"]["rms_N"] == pytest.approx(100.0, abs=0.5)
    assert c["compartments"]["total"]["stance"]["rms_N"] == pytest.approx(200.0, abs=1.0)
    assert c["compartments"]["medial"]["stance"]["rms_bw"] == pytest.approx(100.0 / (70.0 * 9.80665), rel=0.01)
    s = write_gait_report(res, tmp_path / "out", 70.0, trial_ik=None, trial_window=(hs, dur), measured=meas, user_trial=True)
    assert (tmp_path / "out" / "measured_contact.png").stat().st_size > 10_000
    saved = json.loads((tmp_path / "out" / "summary.json").read_text())["measured_contact"]
    assert saved["compartments"]["lateral"]["cycle"]["rms_N"] == pytest.approx(100.0, abs=0.5) and "_curves" not in saved
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "## Contact force: model against measured" in md and "| medial | " in md and "Medial share" in md
    assert s["measured_contact"]["status"] == "compared"


@pytest.mark.parametrize("text, words", [
    ("time,medial_N\n0,1\n", "column 'lateral_N' missing"),
    ("time,medial_N,lateral_N\n0,1,2\n0.1,abc,2\n0.2,1,2\n", "line 3, column 'medial_N': non-numeric value 'abc'"),
    ("time,medial_N,lateral_N\n0,1,2\n0.1,nan,2\n0.2,1,2\n", "line 3, column 'medial_N': non-finite value 'nan'"),
    ("time,medial_N,lateral_N\n0,1,2\n0,1,2\n0.2,1,2\n", "line 3, column 'time': time must increase, got 0 after 0"),
    ("", "file is empty"),
])
def test_measured_file_errors_name_line_and_column(tmp_path, text, words):
    p = tmp_path / "k.csv"
    p.write_text(text)
    with pytest.raises(MeasuredContactError) as exc:
        read_measured_contact(p)
    assert words in str(exc.value) and "k.csv" in str(exc.value)


# ---------------------------------------------------------------- reports with whatever names came in

@pytest.mark.integration   # end to end: gait reports and figures from trial files
def test_trial_comparison_and_figure_with_gait2392_names(tmp_path):
    from knee_fmu.interop.opensim_files import write_table
    from tests.test_figures import _gait_result

    res = _gait_result()
    t = np.linspace(0.0, 2.5, 1001)
    p = np.clip((t - 0.7) / 1.0, 0.0, 1.0)
    flex = np.degrees(np.interp(p, res.columns["Gait.gait.phase"], res.columns["Gait.knee.flexion"]))
    ik = write_table(tmp_path / "ik.mot", {"time": t, "knee_angle_r": -flex}, in_degrees=True)
    skipped = compare_trial_kinematics(res, ik, 0.7, 1.0)          # knee_angle_r alone: no sign, no guess
    assert skipped["status"] == "compared" and "flexion_alignment" not in skipped and "knee_angle_r" in skipped["flexion_skipped"]
    c = compare_trial_kinematics(res, ik, 0.7, 1.0, flexion=knee_flexion_source(read_mot(ik), "gait2392"), user_trial=True)
    assert c["flexion_alignment"]["rms_difference"] < 0.05
    fig = trial_kinematics_figure(res, c)
    assert any("-knee_angle_r" in t.get_text() for ax in fig.axes for t in ax.get_legend().get_texts())
    s = write_gait_report(res, tmp_path / "out", 70.0, trial_ik=ik, trial_window=(0.7, 1.0), user_trial=True,
                          trial_flexion=knee_flexion_source(read_mot(ik), "gait2392"))
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "published concurrent-optimization" not in md and "the knee coordinates in the trial's IK file" in md
    assert (tmp_path / "out" / "trial_kinematics.png").is_file() and s["completed"]


@pytest.mark.integration   # end to end: gait reports and figures from trial files
def test_report_says_the_model_and_its_menisci(tmp_path):
    from tests.test_figures import _gait_result

    res = _gait_result()
    s = write_gait_report(res, tmp_path / "rim", 70.0, extra={"model_file": "models/default_knee.toml", "model_meniscus": "rim",
                                                              "model_contact": "cartilage on the tibial planes"})
    md = (tmp_path / "rim" / "summary.md").read_text()
    assert "meniscal rims (rim)" in md and "has no menisci" not in md and "models/default_knee.toml" in md
    assert "BW = 70.0 kg x g" in md and s["completed"]
    write_gait_report(res, tmp_path / "none", 70.0, extra={"model_file": "models/planes_knee.toml", "model_meniscus": "none"})
    assert "This model has no menisci" in (tmp_path / "none" / "summary.md").read_text()
    import re

    for p in (tmp_path / "rim").iterdir():
        if p.suffix in (".md", ".json"):
            assert not re.search(r"issue [0-9]", p.read_text()), p


@pytest.mark.integration   # end to end: gait reports and figures from trial files
def test_swing_peak_above_the_stance_peak_is_flagged(tmp_path):
    from tests.test_figures import _gait_result

    res = _gait_result()
    ph = res.columns["Gait.gait.phase"]
    res.columns["Knee.contact.medial.force"] = res.columns["Knee.contact.medial.force"] + 3000 * np.exp(-((ph - 0.95) / 0.02) ** 2)
    s = write_gait_report(res, tmp_path / "out", 70.0)
    assert s["swing_peak_above_stance_peak"] and s["peak_swing_cycle_pct"] == pytest.approx(95, abs=1)
    assert "flag: swing peak above the stance peak" in (tmp_path / "out" / "summary.md").read_text()
    from knee_fmu.report.cosim import gait_figures

    fig = gait_figures(res, 70.0)["contact_bw.png"]
    assert any("above the stance peak" in t.get_text() for t in fig.axes[0].get_legend().get_texts())


# ---------------------------------------------------------------- the Grand Challenge JW trials

def _events(trial):
    return json.loads((JW / f"{trial}_events.json").read_text())


@pytest.mark.integration   # reads and fits the large reference trials of ../shared
@needs_jw
@pytest.mark.parametrize("trial", JW_TRIALS)
def test_jw_trials_cycle_mass_and_sign(trial):
    ev = _events(trial)
    mod = gait_cycle_module()
    ik, grf = JW / f"{trial}_ik.mot", JW / f"{trial}_grf.mot"
    with pytest.raises(GaitDataError, match="knee_angle_r is negative in flexion in gait2392"):
        mod.fit_user_trial(ik, grf, None, JW_HEIGHT)                               # gait2392 names: the sign is asked for
    with pytest.raises(GaitDataError, match="the sign is wrong for this file"):
        mod.fit_user_trial(ik, grf, None, JW_HEIGHT, source_model="rajagopal")
    tr = mod.fit_user_trial(ik, grf, None, JW_HEIGHT, source_model="gait2392", cycle_start=ev["cycle_start"])
    assert tr["heel_strike"] == pytest.approx(ev["cycle_start"], abs=0.005)
    assert tr["cycle_end"] == pytest.approx(ev["cycle_end"], abs=0.01)
    assert tr["toe_off"] == pytest.approx(ev["toe_off"], abs=0.005)               # this cycle's toe-off
    assert tr["force_prefix"] == "ground_force_"
    assert tr["body_mass"] == pytest.approx(JW_MASS, rel=0.03)                    # whole strides on the plates
    assert tr["body_mass"] > ev["mass_from_grf_over_right_cycle_kg"] + (5.0 if trial != "ngait_tm_fast1" else 0.0)
    assert 55 < tr["swing_peak_flexion_deg_in_files"] < 75
    assert tr["right_heel_strikes_s"][0] == pytest.approx(next(h for h in ev["right_heel_strikes"] if h > 0.05), abs=0.005)


@pytest.mark.integration   # reads and fits the large reference trials of ../shared
@needs_jw
def test_jw_treadmill_has_many_cycles():
    ev = _events("ngait_tm_fast1")
    mod = gait_cycle_module()
    ik, grf = JW / "ngait_tm_fast1_ik.mot", JW / "ngait_tm_fast1_grf.mot"
    first = mod.fit_user_trial(ik, grf, JW_MASS, JW_HEIGHT, source_model="gait2392")
    assert first["right_cycles_in_files"] >= 10
    for k in (2, 7, first["right_cycles_in_files"]):
        tr = mod.fit_user_trial(ik, grf, JW_MASS, JW_HEIGHT, source_model="gait2392", cycle_index=k)
        hs = tr["heel_strike"]
        assert min(abs(hs - h) for h in ev["right_heel_strikes"]) < 0.005
        assert tr["toe_off"] == pytest.approx(min((t for t in ev["right_toe_offs"] if t > hs), default=np.nan), abs=0.005)
        assert 0.55 < tr["stance_fraction"] < 0.7


# ---------------------------------------------------------------- end to end (integration: each cycle takes tens of seconds)

def _digest(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.integration
def test_refused_rerun_keeps_the_good_results_byte_for_byte(tmp_path_factory, tmp_path, walk):
    dist = built_fmus(tmp_path_factory)
    ik, grf, _ = walk
    nan_ik, _, _ = walking_trial(tmp_path / "nan", nan_at=0.5)
    mod = gait_cycle_module()
    out = tmp_path / "good"
    base = ["--out", str(out), "--fmu-dir", str(dist), "--no-progress", "--height", "1.70", "--source-model", "gait2392"]
    assert mod.main([*base, "--kinematics", str(ik), "--grf", str(grf), "--duration", "0.005"]) == 0
    before = _digest(out)
    assert "results.csv" in before and "summary.json" in before
    for bad in (["--kinematics", str(nan_ik), "--grf", str(grf)],
                ["--kinematics", str(ik), "--grf", str(grf), "--knee-model", str(tmp_path / "no_such_knee.toml")]):
        assert mod.main([*base, *bad, "--duration", "0.005", "--overwrite"]) == 2
        assert _digest(out) == before
    assert mod.main([*base, "--kinematics", str(ik), "--grf", str(grf), "--duration", "0.005"]) == 2     # no --overwrite
    assert _digest(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good", "nan"]                                  # nothing left behind


@pytest.mark.integration
def test_synthetic_gait2392_walk_two_cycles_with_measured_contact(tmp_path_factory, tmp_path, walk, capsys):
    dist = built_fmus(tmp_path_factory)
    ik, grf, kcf = walk
    out = tmp_path / "out"
    rc = gait_cycle_module().main(["--out", str(out), "--fmu-dir", str(dist), "--no-progress", "--kinematics", str(ik),
                                   "--grf", str(grf), "--height", "1.70", "--source-model", "gait2392", "--cycle-index", "2",
                                   "--cycles", "2", "--measured-contact", str(kcf)])
    assert rc == 0
    top = json.loads((out / "summary.json").read_text())
    assert top["completed"] and [c["trial_cycle_index"] for c in top["cycles"]] == [2, 3]
    for k in (2, 3):
        s = json.loads((out / f"cycle_{k}" / "summary.json").read_text())
        assert s["completed"] and s["trial_cycle_index"] == k and s["trial_knee_flexion_sign"] == -1.0
        c = s["measured_contact"]
        assert c["status"] == "compared" and np.isfinite(c["compartments"]["medial"]["stance"]["rms_bw"])
        assert (out / f"cycle_{k}" / "measured_contact.png").is_file()
        assert s["model_meniscus"] in ("none", "rim", "mobile") and s["height_m"] == 1.70
    assert "| 2 | 1.050 |" in (out / "summary.md").read_text()


@pytest.mark.integration
@needs_jw
def test_jw_trial_end_to_end_with_measured_contact(tmp_path_factory, tmp_path):
    dist = built_fmus(tmp_path_factory)
    ev = _events("mtpgait3")
    out = tmp_path / "out"
    rc = gait_cycle_module().main(["--out", str(out), "--fmu-dir", str(dist), "--no-progress",
                                   "--kinematics", str(JW / "mtpgait3_ik.mot"), "--grf", str(JW / "mtpgait3_grf.mot"),
                                   "--height", str(JW_HEIGHT), "--body-mass", str(JW_MASS), "--source-model", "gait2392",
                                   "--cycle-start", str(ev["cycle_start"]), "--measured-contact", str(JW / "mtpgait3_kcf.csv")])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    c = s["measured_contact"]
    assert s["trial_heel_strike"] == pytest.approx(ev["cycle_start"], abs=0.005) and s["body_mass"] == JW_MASS
    assert c["status"] == "compared"
    for k in ("medial", "lateral", "total"):
        assert np.isfinite(c["compartments"][k]["stance"]["rms_bw"]) and len(c["compartments"][k]["peaks_measured"]) == 2
    assert 0.5 < c["stance_medial_share"]["measured"] < 0.8


# ---------------------------------------------------------------- the output folder (the master replaced by a stand-in)

@pytest.mark.integration   # end to end: gait reports and figures from trial files
def test_results_replace_out_only_when_the_run_completes(tmp_path, monkeypatch, capsys):
    from knee_fmu.cosim.results import CosimResult
    from tests.test_figures import _gait_result

    mod = gait_cycle_module()
    fmus = tmp_path / "fmus"
    fmus.mkdir()
    for name in ("KneeModel.fmu", "RigidLimbGait.fmu"):
        (fmus / name).write_bytes(b"stand-in")            # present, so nothing is built; never opened (run_system replaced)
    outcome = {"result": _gait_result()}
    monkeypatch.setattr(mod.cosim, "validate_system", lambda desc: None)
    monkeypatch.setattr(mod.cosim, "run_system", lambda desc, progress=True, infos=None: outcome["result"])
    out = tmp_path / "out"
    args = ["--out", str(out), "--fmu-dir", str(fmus), "--no-progress"]
    assert mod.main(args) == 0 and (out / "contact_bw.png").is_file()
    good = _digest(out)
    assert mod.main(args) == 2 and _digest(out) == good                    # another run's results: kept
    assert "add --overwrite" in capsys.readouterr().err
    outcome["result"] = CosimResult(columns={k: v[:50] for k, v in _gait_result().columns.items()}, completed=False,
                                    message="FMU 'Knee' discarded the step", steps=49, simulated_s=0.12)
    assert mod.main([*args, "--overwrite"]) == 1
    assert _digest(out) == good                                            # a failed run replaces nothing
    failed = tmp_path / "out.failed"
    assert json.loads((failed / "summary.json").read_text())["status"] == "failed"
    assert "partial columns in results.csv" in (failed / "summary.md").read_text() and (failed / "results.csv").is_file()
    assert f"{out} was left as it was" in capsys.readouterr().err
    res = _gait_result()
    res.columns["Knee.contact.medial.force"] = 2 * res.columns["Knee.contact.medial.force"]
    outcome["result"] = res
    assert mod.main([*args, "--overwrite"]) == 0
    assert _digest(out) != good and (out / "summary.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fmus", "out", "out.failed"]   # no temporary folder left
