"""The user's own OpenSim trial through gait_cycle.py: refusals before any stepping, the data's own cycle,
failed runs without result numbers, and FMU log messages attributed to the FMU that sent them."""

import functools
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cosim_trials import ROOT, built_fmus, derived_trial, synthetic_trial

fmpy = pytest.importorskip("fmpy")
pythonfmu = pytest.importorskip("pythonfmu")

from knee_fmu import cosim  # noqa: E402
from knee_fmu.report.cosim import write_gait_report  # noqa: E402
from tests.slaves.build import build_tiny_fmu  # noqa: E402

SHARED = Path(os.environ.get("KNEE_FMU_SHARED", ROOT.parent / "shared"))
REF_IK = SHARED / "reference" / "overground_17_ik.mot"
REF_GRF = SHARED / "reference" / "overground_17_grf.mot"
needs_reference = pytest.mark.skipif(not REF_IK.is_file(), reason=f"reference trial absent ({REF_IK}; ../shared missing)")


@functools.lru_cache(maxsize=None)
def gait_cycle_module():
    """cosim_examples/gait_cycle.py as a module, executed once per session (its main() keeps no state between calls)."""
    spec = importlib.util.spec_from_file_location("gait_cycle", ROOT / "cosim_examples" / "gait_cycle.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def tiny_fmu(tmp_path_factory):
    return build_tiny_fmu(tmp_path_factory.mktemp("tiny_log"))


# ---------------------------------------------------------------- refused before any stepping

def _cases(tmp_path):
    ik, grf = synthetic_trial(tmp_path)
    bad = tmp_path / "bad"
    bad.mkdir()
    empty = bad / "empty.mot"
    empty.write_text("")
    lines = ik.read_text().splitlines()
    truncated = bad / "truncated.mot"
    truncated.write_text("\n".join(lines[:-1] + [lines[-1].rsplit("\t", 3)[0]]) + "\n")
    end = lines.index("endheader")
    malformed = bad / "malformed.mot"
    malformed.write_text("\n".join(lines[:end + 3] + [lines[end + 3].replace("\t", "\tabc\t", 1).split("\t", 2)[0]
                                                       + "\tabc\t" + lines[end + 3].split("\t", 2)[2]]
                                   + lines[end + 4:]) + "\n")
    no_header_end = bad / "noend.mot"
    no_header_end.write_text("\n".join(l for l in lines if l != "endheader") + "\n")
    no_knee, _ = synthetic_trial(bad / "noknee", drop=("knee_flex_r",))
    _, no_force = synthetic_trial(bad / "noforce", grf_drop=("pz",))
    short_ik, short_grf = synthetic_trial(bad / "short", duration=0.5)
    return {
        "missing": (["--kinematics", str(bad / "nope.mot"), "--grf", str(grf)], "nope.mot", "file not found"),
        "empty": (["--kinematics", str(ik), "--grf", str(empty)], "empty.mot", "file is empty"),
        "truncated": (["--kinematics", str(truncated), "--grf", str(grf)], "truncated.mot", f"line {len(lines)}"),
        "malformed": (["--kinematics", str(malformed), "--grf", str(grf)], "malformed.mot", "non-numeric value 'abc'"),
        "no endheader": (["--kinematics", str(no_header_end), "--grf", str(grf)], "noend.mot", "endheader"),
        "no knee column": (["--kinematics", str(no_knee), "--grf", str(grf)], "noknee", "knee_flexion"),
        "no force set": (["--kinematics", str(ik), "--grf", str(no_force)], "noforce", "lacks column(s) ground_force_pz"),
        "too short": (["--kinematics", str(short_ik), "--grf", str(short_grf)], "short", "shorter than one gait cycle"),
        "knee model missing": (["--knee-model", str(bad / "no_knee.toml")], "no_knee.toml", "--knee-model"),
    }


CASES = ("missing", "empty", "truncated", "malformed", "no endheader", "no knee column", "no force set", "too short",
         "knee model missing")
WALK_CASES = ("nan in ik", "no vertical force", "ambiguous knee_angle_r", "wrong sign", "bad source model", "cycle index",
              "not a heel strike", "unknown force set", "measured column", "measured short", "mass off the plates",
              "height out of range")


def _walk_cases(tmp_path):
    from cosim_trials import walking_trial

    ik, grf, kcf = walking_trial(tmp_path / "walk")
    nan_ik, _, _ = walking_trial(tmp_path / "nan", nan_at=0.5)
    _, no_vy = synthetic_trial(tmp_path / "novy", grf_drop=("vy",))
    bad_kcf = tmp_path / "bad_kcf.csv"
    bad_kcf.write_text(kcf.read_text().replace("medial_N", "med_N", 1))
    short_kcf = tmp_path / "short_kcf.csv"
    short_kcf.write_text("\n".join(kcf.read_text().splitlines()[:60]) + "\n")
    right_only = tmp_path / "right_only.mot"
    from knee_fmu.interop.opensim_files import read_table, write_table

    cols = {k: v for k, v in read_table(grf).columns.items() if not k.startswith("1_")}
    write_table(right_only, cols)
    walk = ["--kinematics", str(ik), "--grf", str(grf), "--height", "1.70"]
    g2392 = [*walk, "--source-model", "gait2392"]
    return {
        "nan in ik": (["--kinematics", str(nan_ik), "--grf", str(grf), "--height", "1.7", "--source-model", "gait2392"],
                      "nan/walk_ik.mot", "column 'knee_angle_r': non-finite value 'nan'"),
        "no vertical force": (["--kinematics", str(ik), "--grf", str(no_vy), "--height", "1.7", "--source-model", "gait2392"],
                              "novy", "lacks column(s) ground_force_vy"),
        "ambiguous knee_angle_r": (walk, "walk_ik.mot", "--source-model gait2392|gait2354|rajagopal"),
        "wrong sign": ([*walk, "--source-model", "rajagopal"], "", "the sign is wrong for this file"),
        "bad source model": ([*walk, "--source-model", "gait2393"], "", "--source-model must be one of"),
        "cycle index": ([*g2392, "--cycle-index", "4"], "", "the files have 3 (1: 0.002 s, 2: 1.050 s, 3: 2.098 s)"),
        "not a heel strike": ([*g2392, "--cycle-start", "1.3"], "", "--cycle-start 1.3 s is not a right heel strike"),
        "unknown force set": ([*g2392, "--right-force-set", "2_ground_force_"], "", "has force sets ['ground_force_', '1_ground_force_']"),
        "measured column": ([*g2392, "--measured-contact", str(bad_kcf)], "bad_kcf.csv", "column 'medial_N' missing"),
        "measured short": ([*g2392, "--measured-contact", str(short_kcf)], "short_kcf.csv", "does not cover the cycle"),
        "mass off the plates": (["--kinematics", str(ik), "--grf", str(right_only), "--height", "1.7", "--source-model", "gait2392"],
                                "right_only.mot", "give --body-mass KG"),
        "height out of range": ([*g2392[:4], "--height", "17", "--source-model", "gait2392"], "", "--height must be in [1.0, 2.5] m, got 17"),
    }


@pytest.fixture(scope="session")
def bad_user_files(tmp_path_factory):
    """Every refused case's arguments, its files written once per session (the cases only read them)."""
    return {**_cases(tmp_path_factory.mktemp("cases")), **_walk_cases(tmp_path_factory.mktemp("walk_cases"))}


@pytest.mark.parametrize("case", CASES + WALK_CASES)
def test_bad_user_files_refused_before_any_fmu_runs(tmp_path, capsys, case, bad_user_files):
    args, name, words = bad_user_files[case]
    if "--kinematics" in args and "--height" not in args:
        args = [*args, "--height", "1.76"]
    fmu_dir = tmp_path / "no_fmus"          # empty: a run (or a build) would put files here
    fmu_dir.mkdir()
    out = tmp_path / "out"
    rc = gait_cycle_module().main(["--out", str(out), "--fmu-dir", str(fmu_dir), "--no-progress", *args])
    err = capsys.readouterr().err
    assert rc == 2
    lines = [l for l in err.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert name in lines[0] and words in lines[0], lines[0]
    assert "Traceback" not in err and not any(fmu_dir.iterdir())
    assert "np.float64" not in err
    assert not out.exists()                  # a refused input touches nothing
    assert not any(p.name.startswith(".out.") for p in tmp_path.iterdir())     # no temporary folder left behind


def test_height_is_required_with_user_files(tmp_path, capsys):
    ik, grf = synthetic_trial(tmp_path)
    with pytest.raises(SystemExit) as exc:
        gait_cycle_module().main(["--out", str(tmp_path / "o"), "--kinematics", str(ik), "--grf", str(grf)])
    assert exc.value.code == 2 and "--height M is needed" in capsys.readouterr().err


def test_out_holding_a_run_is_refused_without_overwrite(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text('{"completed": true}')
    (out / "results.csv").write_text("time\n0\n")
    rc = gait_cycle_module().main(["--out", str(out), "--fmu-dir", str(tmp_path / "none"), "--no-progress"])
    assert rc == 2 and "holds another run's results" in capsys.readouterr().err
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    rc = gait_cycle_module().main(["--out", str(other), "--overwrite", "--no-progress"])
    assert rc == 2 and "not a gait run's results" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "mine" and (out / "results.csv").read_text() == "time\n0\n"


@pytest.mark.integration   # runs gait_cycle.py as a program
def test_refusal_exit_code_without_traceback(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "cosim_examples" / "gait_cycle.py"), "--out", str(tmp_path / "o"),
                           "--fmu-dir", str(tmp_path), "--kinematics", str(tmp_path / "ik.mot"),
                           "--grf", str(tmp_path / "grf.mot"), "--height", "1.7"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"{tmp_path / 'ik.mot'}: file not found" in proc.stderr


# ---------------------------------------------------------------- the data's own cycle

@needs_reference
def test_cycle_heel_strike_to_heel_strike(tmp_path):
    mod = gait_cycle_module()
    ref = mod.fit_user_trial(REF_IK, REF_GRF, None, 1.76)
    assert ref["source_model"] == "jam" and ref["knee_flexion_sign"] == 1.0
    ik, grf = derived_trial(REF_IK, REF_GRF, tmp_path, slow=1.08)
    der = mod.fit_user_trial(ik, grf, 84.5, 1.80)
    # reference: one right stance on the plates, the cycle from the kinematics' period
    assert ref["force_prefix"] == "ground_force_2_" and ref["cycle_from"] == "kinematics"
    assert ref["heel_strike"] == pytest.approx(1.263, abs=1e-3)
    # derived: the next right heel strike is in the GRF; time stretched by 1.08 and shifted by 0.37 s
    assert der["cycle_from"] == "grf"
    assert der["heel_strike"] == pytest.approx(1.263 * 1.08 + 0.37, abs=2e-3)
    assert der["duration"] == pytest.approx(ref["duration"] * 1.08, abs=3e-3)
    assert der["stance_s"] == pytest.approx(ref["stance_s"] * 1.08, abs=3e-3)
    assert der["body_mass"] == 84.5
    given = mod.fit_user_trial(ik, grf, 84.5, 1.80, cycle_start=1.74, cycle_end=2.85)
    # --cycle-start picks the cycle whose heel strike is within 20 ms; the cycle starts at that heel strike
    assert given["cycle_from"] == "given" and given["heel_strike"] == der["heel_strike"]
    assert given["duration"] == pytest.approx(2.85 - der["heel_strike"])


# ---------------------------------------------------------------- log messages reach the right FMU

def test_log_messages_attributed_to_the_instance_that_sent_them(tiny_fmu):
    # A discards (and logs why); B is registered last, which fmpy's single global logger would credit
    desc = cosim.system_from_dict({
        "simulation": {"step": 1e-3, "stop_time": 0.002, "max_halvings": 0},
        "fmu": [{"name": "A", "path": str(tiny_fmu), "parameters": {"discard_above": 1e-4}},
                {"name": "B", "path": str(tiny_fmu)}],
        "connection": [{"from": "A.y", "to": "B.u"}]})
    res = cosim.run_system(desc, progress=False)
    assert not res.completed
    said = [(fmu, text) for fmu, _, text in res.log if "longer than" in text]
    assert said and all(fmu == "A" for fmu, _ in said), res.log


@pytest.fixture(scope="module")
def gait_only(tmp_path_factory):
    return built_fmus(tmp_path_factory, only="RigidLimbGait") / "RigidLimbGait.fmu"


@pytest.mark.integration
def test_gait_fmu_message_attributed_to_gait_and_failed_run_has_no_peaks(gait_only, tiny_fmu, tmp_path):
    desc = cosim.system_from_dict({
        "simulation": {"step": 1e-3, "stop_time": 0.003, "max_halvings": 1},
        "fmu": [{"name": "Gait", "path": str(gait_only),
                 "parameters": {"kinematics_file": str(tmp_path / "gone_ik.mot"),
                                "grf_file": str(tmp_path / "gone_grf.mot")}},
                {"name": "B", "path": str(tiny_fmu)}],
        "connection": [{"from": "Gait.knee.flexion", "to": "B.u"}]})
    res = cosim.run_system(desc, progress=False)
    assert not res.completed and "FMU 'Gait'" in res.message
    said = [(fmu, text) for fmu, _, text in res.log if "gone_ik.mot" in text]
    assert said and all(fmu == "Gait" for fmu, _ in said), res.log
    assert any("initialization failed" in text and "file not found" in text for _, text in said)
    assert "gone_ik.mot" in res.message            # the real cause reaches the user in the run's message
    summary = write_gait_report(res, tmp_path / "out", 77.5)
    assert summary["status"] == "failed" and not any(k.startswith("peak") for k in summary)
    assert not (tmp_path / "out" / "contact_bw.png").exists()
    assert "Run failed: no results" in (tmp_path / "out" / "summary.md").read_text()


# ---------------------------------------------------------------- two walking trials end to end

@pytest.mark.integration
@needs_reference
@pytest.mark.parametrize("trial", ["reference", "derived"])
def test_user_trial_end_to_end(tmp_path_factory, tmp_path, trial, capsys):
    dist = built_fmus(tmp_path_factory)
    if trial == "reference":
        files, extra = (REF_IK, REF_GRF), ["--height", "1.76"]
    else:
        files, extra = derived_trial(REF_IK, REF_GRF, tmp_path, slow=1.08), ["--body-mass", "84.5", "--height", "1.80"]
    out = tmp_path / "out"
    rc = gait_cycle_module().main(["--out", str(out), "--fmu-dir", str(dist), "--no-progress",
                                   "--kinematics", str(files[0]), "--grf", str(files[1]), *extra])
    summary = json.loads((out / "summary.json").read_text())
    print(f"\n{trial}: peak {summary.get('peak_total_contact_bw')} BW, stance {summary['trial_stance_s']:.4f} s, "
          f"cycle {summary['trial_duration']:.4f} s ({summary['trial_cycle_from']}), completed {summary['completed']}")
    assert rc == 0 and summary["completed"], summary.get("message")
    assert summary["simulated_s"] >= summary["trial_duration"] - 1e-9          # the whole cycle of the data
    assert summary["simulated_s"] < summary["trial_duration"] + summary["step_s"] + 1e-9
    assert np.isfinite(summary["peak_total_contact_bw"])
    phase = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1,
                       usecols=open(out / "results.csv").readline().strip().split(",").index("Gait.gait.phase"))
    assert phase[-2] > 0.99   # the last step before the end is at the end of the cycle
