"""Nothing lost: a command rerun with bad input into a folder holding good results leaves them byte for byte, a folder
holding another run's results is refused unless --overwrite, and a study still resumes its own samples.

Small, fast configurations: the planes knee (no rims; its battery takes a fraction of a second), one bundle, two samples.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import pytest

from knee_fmu.cli.main import main
from knee_fmu.cli.outdir import MARKER, check_out, staged
from knee_fmu.core.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
PLANES = str(ROOT / "models" / "planes_knee.toml")
SERIAL = ["--scheduler", "serial", "--no-progress"]


def snapshot(folder: Path) -> dict:
    """Every file below ``folder`` (hidden ones too) -> sha256 of its bytes."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


def bad_models(tmp_path) -> dict:
    """Model files a user might get wrong: a misspelt key, a flexion range too short for the battery, one reversed."""
    text = Path(PLANES).read_text()
    out = {}
    at = text.index('name = "aACL"')
    for label, new in (("misspelt key", text[:at] + text[at:].replace("\nstiffness =", "\nstifness =", 1)),
                       ("short range", re.sub(r"flexion_range_deg = \[.*\]", "flexion_range_deg = [-10, 60]", text)),
                       ("reversed range", re.sub(r"flexion_range_deg = \[.*\]", "flexion_range_deg = [100, -10]", text))):
        assert new != text, label
        path = tmp_path / f"{label.replace(' ', '_')}.toml"
        path.write_text(new)
        out[label] = str(path)
    return out


def refused(argv, capsys, *expected):
    """Run ``knee-fmu argv``: exit status 2 with every ``expected`` text in its error."""
    assert main([str(a) for a in argv]) == 2, argv
    err = capsys.readouterr().err
    assert "Traceback" not in err
    for text in expected:
        assert text in err, (text, err)
    return err


@pytest.mark.integration   # end to end: whole commands (validate, calibrate, studies) and their reruns
def test_validate_bad_input_keeps_good_results(tmp_path, capsys):
    out = tmp_path / "validation_out"
    assert main(["validate", "--model", PLANES, "--no-compare", "--out", str(out)]) == 0
    good = snapshot(out)
    assert "validation.json" in good and "report.md" in good and MARKER in good
    capsys.readouterr()
    bad = bad_models(tmp_path)
    # bad input, even with --overwrite (which replaces the folder only once a run succeeds)
    for extra in ([], ["--overwrite"]):
        refused(["validate", "--model", bad["misspelt key"], "--no-compare", "--out", out, *extra], capsys,
                "ligament[0] (aACL).stifness: unknown key; did you mean 'stiffness'?")
        refused(["validate", "--model", bad["short range"], "--no-compare", "--out", out, *extra], capsys, "flexion_range_deg = [-10, 60]")
        refused(["validate", "--model", bad["reversed range"], "--no-compare", "--out", out, *extra], capsys, "flexion_range_deg = [100, -10]")
        refused(["validate", "--model", PLANES, "--compare", tmp_path / "missing.toml", "--out", out, *extra], capsys, "missing.toml")
    # another run (another model) into the same folder: refused unless --overwrite
    refused(["validate", "--no-compare", "--out", out], capsys, "another `knee-fmu validate` run", "--overwrite")
    assert snapshot(out) == good
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".validation_out")], "a temporary folder was left behind"
    # the same run again replaces its own results
    assert main(["validate", "--model", PLANES, "--no-compare", "--out", str(out)]) == 0
    assert set(snapshot(out)) == set(good)


@pytest.mark.integration   # end to end: whole commands (validate, calibrate, studies) and their reruns
def test_validate_refuses_a_folder_it_did_not_write(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes\n")
    refused(["validate", "--model", PLANES, "--no-compare", "--out", out], capsys, "did not write (notes.txt)", "--overwrite")
    assert (out / "notes.txt").read_text() == "my notes\n"


CAL = ["calibrate", "--model", PLANES, "--bundles", "aACL", "--max-nfev", "1", *SERIAL]


@pytest.mark.integration   # end to end: whole commands (validate, calibrate, studies) and their reruns
def test_calibrate_bad_input_keeps_good_results(tmp_path, capsys):
    out = tmp_path / "cal_out"
    assert main([*CAL, "--out", str(out), "--accept-worse"]) == 0
    good = snapshot(out)
    assert "calibration.json" in good and "calibration_report.md" in good
    doc = json.loads((out / "calibration.json").read_text())
    assert doc["model_out"] == str(out / "calibrated_knee.toml")        # the final name, not the temporary folder's
    capsys.readouterr()
    bad = bad_models(tmp_path)
    same = ["--out", out, "--accept-worse", "--overwrite"]
    refused([*CAL, "--bundles", "XYZ", *same], capsys, "unknown bundle 'XYZ'")
    refused(["calibrate", "--model", bad["misspelt key"], "--bundles", "aACL", "--max-nfev", "1", *SERIAL, *same], capsys, "stifness")
    refused(["calibrate", "--model", bad["short range"], "--bundles", "aACL", "--max-nfev", "1", *SERIAL, *same], capsys, "[-10, 60]")
    refused([*CAL, "--gait-rotation-limit", "-1", *same], capsys, "--gait-rotation-limit -1")
    refused([*CAL, "--row-weight", "passive", *same], capsys, "--row-weight 'passive'")
    # the README's two examples into one folder: the second is another run
    refused([*CAL, "--bounds", "strain", "--out", out, "--accept-worse"], capsys, "another `knee-fmu calibrate` run", "bounds")
    assert snapshot(out) == good
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".cal_out")]
    # --overwrite replaces the folder once the new run succeeds
    assert main([*CAL, "--bounds", "strain", "--out", str(out), "--accept-worse", "--overwrite"]) == 0
    assert json.loads((out / "calibration.json").read_text())["bounds"] == "strain"


MC = ["sensitivity", "mc", "--model", PLANES, "--n", "2", "--parameters", "aACL.stiffness", "--no-plots", *SERIAL]


@pytest.mark.integration   # end to end: whole commands (validate, calibrate, studies) and their reruns
def test_monte_carlo_bad_input_keeps_good_results_and_resumes(tmp_path, capsys):
    out = tmp_path / "mc_out"
    assert main([*MC, "--out", str(out)]) == 0
    good = snapshot(out)
    assert "mc_samples.jsonl" in good and "mc.json" in good
    capsys.readouterr()
    bad = bad_models(tmp_path)
    refused([*MC, "--parameters", "aACL.stifness", "--out", out, "--overwrite"], capsys, "unknown parameter")
    refused(["sensitivity", "mc", "--model", bad["short range"], "--n", "2", "--parameters", "aACL.stiffness", *SERIAL, "--out", out],
            capsys, "[-10, 60]")
    refused(["sensitivity", "mc", "--model", bad["misspelt key"], "--n", "2", *SERIAL, "--out", out], capsys, "stifness")
    refused([*MC, "--n", "1", "--out", out, "--overwrite"], capsys, "at least 2 samples")
    refused([*MC, "--seed", "2", "--out", out], capsys, "another `knee-fmu sensitivity mc` run", "seed")
    refused([*sobol(), "--out", out],
            capsys, "holds the results of `knee-fmu sensitivity mc`")
    assert snapshot(out) == good
    # the same study again resumes from its store: nothing recomputed
    assert main([*MC, "--out", str(out)]) == 0
    assert json.loads((out / "mc.json").read_text())["samples_computed_this_run"] == 0
    assert (out / "mc_samples.jsonl").read_bytes() == (tmp_path / "mc_out" / "mc_samples.jsonl").read_bytes()


def sobol(parameters="aACL.stiffness,pACL.stiffness"):
    return ["sensitivity", "sobol", "--model", PLANES, "--base-n", "4", "--parameters", parameters, "--num-resamples", "10", *SERIAL]


@pytest.mark.integration   # end to end: whole commands (validate, calibrate, studies) and their reruns
def test_sobol_bad_input_keeps_good_results(tmp_path, capsys):
    out = tmp_path / "sobol_out"
    assert main([*sobol(), "--out", str(out)]) == 0
    good = snapshot(out)
    assert "sobol.json" in good
    capsys.readouterr()
    refused([*sobol("aACL.stifness,pACL.stiffness"), "--out", out, "--overwrite"], capsys, "unknown parameter")
    refused([*sobol(), "--seed", "3", "--out", out], capsys, "another `knee-fmu sensitivity sobol` run")
    assert snapshot(out) == good


def test_staged_folder_replaces_only_on_success(tmp_path):
    out = tmp_path / "out"
    with staged(out, "validate", {"a": 1}) as tmp:
        (tmp / "result.txt").write_text("first")
    assert (out / "result.txt").read_text() == "first"
    with pytest.raises(RuntimeError):
        with staged(out, "validate", {"a": 1}) as tmp:
            (tmp / "result.txt").write_text("half")
            raise RuntimeError("failed mid-way")
    assert (out / "result.txt").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert check_out(out, "validate", {"a": 1}) == "same"
    assert check_out(out, "validate", {"a": 2}, overwrite=True) == "replace"
    with pytest.raises(InputError, match="another `knee-fmu validate` run"):
        check_out(out, "validate", {"a": 2})


def test_out_may_not_be_the_working_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "x").write_text("")
    refused(["validate", "--model", PLANES, "--out", ".", "--overwrite"], capsys, "is the current folder")
    assert (tmp_path / "x").exists()
