"""The ``knee-fmu`` entry point, run as a user runs it: a subprocess of the installed script
(or ``python -m knee_fmu.cli.main`` when no script is installed)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration   # every test runs knee-fmu as a program (a subprocess of the installed script)

SUBCOMMANDS = (["validate"], ["bench"], ["solve"], ["sensitivity"], ["sensitivity", "mc"], ["sensitivity", "sobol"],
               ["calibrate"])


def knee_fmu(*args, timeout=900):
    # the script installed next to this interpreter (its venv), else the one on PATH, else the module
    here = Path(sys.executable).parent / "knee-fmu"
    exe = str(here) if here.is_file() else shutil.which("knee-fmu")
    cmd = [exe] if exe else [sys.executable, "-m", "knee_fmu.cli.main"]
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("sub", SUBCOMMANDS, ids=" ".join)
def test_help_of_every_subcommand(sub):
    r = knee_fmu(*sub, "--help")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: knee-fmu " + " ".join(sub))


def test_bad_input_is_one_line_without_traceback(tmp_path):
    missing = tmp_path / "no_such_model.toml"
    r = knee_fmu("solve", "--model", missing)
    assert r.returncode == 2
    assert r.stderr.startswith("knee-fmu: error: ") and str(missing) in r.stderr
    assert "Traceback" not in r.stderr
    r = knee_fmu("sensitivity", "mc", "--n", 1, "--out", tmp_path / "mc")
    assert r.returncode == 2 and r.stderr.startswith("knee-fmu: error: --n = 1")
    assert not (tmp_path / "mc").exists()   # refused before any work


@pytest.mark.slow
@pytest.mark.integration
def test_solve_prints_an_equilibrium_at_the_prescribed_flexion():
    r = knee_fmu("solve", "--flexion-deg", 30)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["flexion_deg"] == pytest.approx(30.0, abs=1e-6)                  # prescribed
    assert abs(out["adduction_deg"]) < 10.0 and abs(out["internal_rotation_deg"]) < 30.0   # secondary, small
    assert out["iterations"] >= 1 and out["converged"] is True
    assert out["contact_medial_force_N"] > 0.0 and out["contact_lateral_force_N"] >= 0.0     # the quadriceps tone presses
    forces = [v for k, v in out.items() if k.endswith("_force_N") and not k.startswith(("contact_", "quadriceps", "patellar_tendon"))]
    assert len(forces) == 18 and all(math.isfinite(f) and f >= 0.0 for f in forces)   # bundles only pull


@pytest.mark.slow
@pytest.mark.integration
def test_validate_writes_the_58_row_report(tmp_path):
    out = tmp_path / "validation"
    r = knee_fmu("validate", "--out", out)
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "validation.json").read_text())
    assert doc["rows_total"] == 58 and len(doc["rows"]) == 58
    inside = sum(row["inside"] for row in doc["rows"])
    assert doc["rows_inside"] == inside
    assert f"{inside} of 58 rows inside" in r.stdout
    assert (out / "report.md").is_file() and (out / "laxity.csv").is_file()
    # the bundled default is reported beside the same knee without rims, the seed's plateau slopes and the conforming surface
    assert [c["name"] for c in doc["compare"]] == ["planes_knee.toml", "seed_planes_knee.toml", "surface_knee.toml"]
    for m in (doc["measures"], *doc["compare"]):
        assert r.stdout.count(f"{m['name']}: {m['rows_inside']} of 58 rows inside;") == 1
    assert "validate wall time" in r.stdout and (out / "model_comparison.png").is_file()
    md = (out / "report.md").read_text()
    assert "## Side by side: default_knee.toml, planes_knee.toml, seed_planes_knee.toml, surface_knee.toml" in md
    assert "### Physiological constraints, `seed_planes_knee.toml`" in md


@pytest.mark.slow
@pytest.mark.integration
def test_validate_compare_options(tmp_path):
    from knee_fmu.model.loader import default_model_path

    seed = default_model_path().parent / "seed_planes_knee.toml"
    r = knee_fmu("validate", "--out", tmp_path / "a", "--no-compare")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "a" / "validation.json").read_text())["compare"] == []
    assert not (tmp_path / "a" / "model_comparison.png").exists()
    r = knee_fmu("validate", "--out", tmp_path / "b", "--model", seed, "--compare", default_model_path())
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "b" / "validation.json").read_text())
    assert doc["measures"]["name"] == "seed_planes_knee.toml" and [c["name"] for c in doc["compare"]] == ["default_knee.toml"]
