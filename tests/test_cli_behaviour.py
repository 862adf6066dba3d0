"""What a user sees from ``knee-fmu``: units in names and errors, checks before work, no writes into tracked
files, help for every option, warnings for studies too small for their statistics."""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path

import pytest

from knee_fmu import __version__
from knee_fmu.cli import main as cli_module
from knee_fmu.cli.main import _clean, build_parser, check_out_dir, main, solve_report
from knee_fmu.studies.montecarlo import small_sample_warnings
from knee_fmu.studies.sobol import confidence_warnings

from .test_cli import knee_fmu

ROOT = Path(__file__).resolve().parents[1]
UNITS = ("_deg", "_mm", "_N", "_strain_percent", "_mm2", "_MPa", "_Nm", "_N_or_Nm")


class Ran(Exception):
    """Raised by a patched study function: reaching it means the command started work."""


def _parsers(parser, path=("knee-fmu",)):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, path + (name,))


def test_every_option_and_subcommand_has_help():
    missing = []
    for path, parser in _parsers(build_parser()):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                missing += [f"{' '.join(path)} {c.dest}" for c in action._choices_actions if not (c.help or "").strip()]
            elif not (action.help or "").strip():
                missing.append(f"{' '.join(path)} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, f"options without help text: {missing}"


def test_version():
    r = knee_fmu("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"knee-fmu {__version__}"


def test_bench_repeat_zero_is_a_usage_error():
    r = knee_fmu("bench", "--repeat", 0)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "argument --repeat: 0 is not allowed: must be an integer >= 1" in r.stderr


# validate --no-compare: the five compared models (two of them height fields, about 1 s to load) are not the work
# this is about; the battery is
@pytest.mark.parametrize("argv", [["validate", "--no-compare"], ["sensitivity", "mc", "--n", "4"], ["sensitivity", "sobol", "--base-n", "4"],
                                  ["calibrate"]], ids=" ".join)
def test_unwritable_out_fails_before_any_work(argv, tmp_path, monkeypatch, capsys):
    import knee_fmu.solve.protocols
    import knee_fmu.studies.calibration
    import knee_fmu.studies.montecarlo
    import knee_fmu.studies.sobol

    def ran(*a, **k):
        raise Ran

    for mod, name in ((knee_fmu.solve.protocols, "run_battery"), (knee_fmu.studies.montecarlo, "run_monte_carlo"),
                      (knee_fmu.studies.sobol, "run_sobol"), (knee_fmu.studies.calibration, "run_calibration")):
        monkeypatch.setattr(mod, name, ran)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    bad = [str(blocker / "sub")] + (["/proc/nope"] if sys.platform.startswith("linux") else [])
    for out in bad:
        assert main([*argv, "--out", out, *(["--scheduler", "serial"] if argv[0] != "validate" else [])]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"knee-fmu: error: --out {out}: cannot create this folder or write into it"), err
    assert blocker.read_text() == ""


def test_out_check_leaves_nothing_behind(tmp_path):
    target = tmp_path / "x" / "y" / "z"
    check_out_dir(target)
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "f").write_text("")
    with pytest.raises(ValueError, match="exists and is not a folder"):
        check_out_dir(tmp_path / "f")


def test_missing_femur_surface_names_the_stl(tmp_path, capsys):
    stl = tmp_path / "missing.stl"
    assert main(["validate", "--femur-surface", str(stl), "--out", str(tmp_path / "v")]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"knee-fmu: error: --femur-surface {stl}: STL file not found"
    assert "default_knee.toml" not in err


def test_bogus_scheduler_names_the_accepted_ones(tmp_path, capsys):
    assert main(["sensitivity", "mc", "--n", "4", "--scheduler", "bogus", "--out", str(tmp_path / "mc")]) == 2
    err = capsys.readouterr().err
    assert "--scheduler 'bogus': must be 'processes'" in err and "'serial'" in err and "'local'" in err and "host:port" in err
    assert not (tmp_path / "mc").exists()


def test_solve_errors_are_in_the_units_typed(capsys):
    from knee_fmu import load_model

    lo, hi = (round(math.degrees(v)) for v in load_model().flexion_range)
    assert main(["solve", "--flexion-deg", "200"]) == 2
    assert capsys.readouterr().err.strip() == f"knee-fmu: error: --flexion-deg 200: must be in [{lo}, {hi}] deg (the model's flexion range)"
    assert main(["solve", "--quadriceps", "-5"]) == 2
    assert "--quadriceps -5: must be a finite force >= 0 N" in capsys.readouterr().err
    assert main(["solve", "--force", "nan", "0", "0"]) == 2
    assert "--force nan 0 0: must be 3 finite numbers (N)" in capsys.readouterr().err


def test_negative_zero_is_printed_as_zero():
    assert math.copysign(1.0, _clean(-0.0)) == 1.0
    assert math.copysign(1.0, _clean(-1e-12)) == 1.0          # rounds to -0.0, printed as 0.0
    assert _clean(float("nan")) is None and _clean([-0.0, 1.5]) == [0.0, 1.5]
    assert "-0.0" not in json.dumps(_clean([-0.0, -1e-12, -0.0]))


def test_solve_report_names_carry_units(model, unloaded_30):
    out = solve_report(model, unloaded_30)
    plain = {"solver_status", "converged", "iterations"}
    assert all(k in plain or k.endswith(UNITS) for k in out), [k for k in out if k not in plain and not k.endswith(UNITS)]
    assert out["flexion_deg"] == pytest.approx(30.0, abs=1e-6)
    assert out["solver_status"] == "converged" and out["converged"] is True and out["iterations"] >= 1
    for name in model.ligament_names:
        assert out[f"{name}_force_N"] >= 0.0 and math.isfinite(out[f"{name}_strain_percent"])
    bundle = model.ligament_names[0]
    assert out[f"{bundle}_strain_percent"] == pytest.approx(100 * unloaded_30.ligament_strain[0], abs=1e-6)
    # centres of pressure in mm, tibia frame (z lateral for a right knee): medial at z < 0, lateral at z > 0
    assert out["contact_medial_cop_tibia_mm"][2] < 0.0 < out["contact_lateral_cop_tibia_mm"][2]
    assert all(abs(v) < 60.0 for side in ("medial", "lateral") for v in out[f"contact_{side}_cop_tibia_mm"])
    assert out["contact_medial_area_mm2"] > 0.0 and out["contact_lateral_area_mm2"] > 0.0
    text = json.dumps(out)
    assert "-0.0," not in text and "-0.0\n" not in text and "-0.0]" not in text


def test_calibrate_writes_its_model_only_into_out(tmp_path, monkeypatch, capsys):
    import knee_fmu.studies.calibration

    seen = {}

    def ran(model, **kwargs):
        seen.update(kwargs)
        raise Ran

    monkeypatch.setattr(knee_fmu.studies.calibration, "run_calibration", ran)
    tracked = ROOT / "models" / "calibrated_knee.toml"
    before = hashlib.sha256(tracked.read_bytes()).hexdigest() if tracked.exists() else None
    with pytest.raises(Ran):
        main(["calibrate", "--bounds", "strain", "--out", str(tmp_path / "cal_out"), "--scheduler", "serial"])
    # written into the temporary folder that becomes --out on success, and reported under its final name
    assert Path(seen["model_out"]).parent.name.startswith(".cal_out.partial-")
    assert Path(seen["model_out_shown"]) == tmp_path / "cal_out" / "calibrated_knee.toml"
    assert not (tmp_path / "cal_out").exists()              # the run failed: nothing left behind
    with pytest.raises(Ran):
        main(["calibrate", "--out", str(tmp_path / "cal_out"), "--model-out", str(tmp_path / "mine.toml"), "--scheduler", "serial"])
    assert Path(seen["model_out"]) == Path(seen["model_out_shown"]) == tmp_path / "mine.toml"
    assert main(["calibrate", "--out", str(tmp_path / "c"), "--model-out", str(tmp_path), "--scheduler", "serial"]) == 2
    assert f"--model-out {tmp_path}: is a folder, expected a file name" in capsys.readouterr().err
    if before is not None:
        assert hashlib.sha256(tracked.read_bytes()).hexdigest() == before


def test_calibration_api_default_is_inside_out():
    import inspect

    import knee_fmu.studies.calibration as cal

    src = inspect.getsource(cal.run_calibration)
    assert 'else Path(out) / "calibrated_knee.toml"' in src


def test_calibrate_prints_the_budget_of_its_method():
    from knee_fmu.cli.studies import calibration_budget

    evo = argparse.Namespace(method="evolution", maxiter=20, popsize=8, max_nfev=25)
    text = calibration_budget(evo, 8, 1300)
    assert "differential evolution budget" in text and "= 1344 batteries" in text and "max_nfev" not in text
    ls = argparse.Namespace(method="least_squares", maxiter=20, popsize=8, max_nfev=25)
    assert "least_squares budget max_nfev 25" in calibration_budget(ls, 8, 90)


def test_bench_does_not_build_an_fmu_unasked(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli_module, "ROOT", tmp_path)        # no dist/KneeModel.fmu anywhere
    import knee_fmu.studies.bench_model

    def ran(*a, **k):
        raise Ran

    monkeypatch.setattr(knee_fmu.studies.bench_model, "run_benchmarks", ran)
    assert main(["bench", "--json"]) == 2
    err = capsys.readouterr().err
    assert "no FMU to benchmark" in err and "--fmu PATH" in err and "--build-fmu" in err and "--no-fmu" in err
    assert main(["bench", "--fmu", "missing.fmu"]) == 2
    assert "--fmu missing.fmu: FMU not found" in capsys.readouterr().err
    with pytest.raises(Ran):
        main(["bench", "--build-fmu"])
    assert "building a fresh KneeModel.fmu" in capsys.readouterr().err


def test_small_monte_carlo_warns():
    (w,) = small_sample_warnings(6, 36)
    assert "6 usable samples for 36 parameters" in w and "--n > 36" in w
    assert small_sample_warnings(36, 36) and small_sample_warnings(37, 36) == []


def test_sobol_indices_inside_their_confidence_warn():
    good = {"a": [{"parameter": "p", "S1": 0.6, "S1_conf": 0.1, "ST": 0.7, "ST_conf": 0.1}]}
    assert confidence_warnings(good, 64) == []
    bad = {"a": [{"parameter": "p", "S1": 0.2, "S1_conf": 0.3, "ST": 0.7, "ST_conf": 0.1}],
           "b": [{"parameter": "q", "S1": 0.5, "S1_conf": 0.1, "ST": 0.4, "ST_conf": 0.5}]}
    (w,) = confidence_warnings(bad, 64)
    assert "base N 64: 2 of 2 reported top indices" in w and "--base-n" in w and "top parameter of 2 of 2 outcomes" in w


@pytest.mark.integration   # a Monte Carlo study run through the command
def test_tiny_monte_carlo_prints_its_warning(model, tmp_path, capsys):
    params = "aACL.slack_length,pACL.slack_length,LCL.slack_length"
    argv = ["sensitivity", "mc", "--n", "3", "--parameters", params, "--outcomes", "anterior_100N@0",
            "--out", str(tmp_path / "mc"), "--scheduler", "serial", "--no-plots", "--no-progress"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "knee-fmu: warning: Monte Carlo with 3 usable samples for 3 parameters" in err
    doc = json.loads((tmp_path / "mc" / "mc.json").read_text())
    assert doc["warnings"] and "3 usable samples" in doc["warnings"][0]


def test_missing_compare_model_is_refused_before_any_work(tmp_path, monkeypatch, capsys):
    import knee_fmu.solve.protocols

    def ran(*a, **k):
        raise Ran

    monkeypatch.setattr(knee_fmu.solve.protocols, "run_battery", ran)
    missing = tmp_path / "no_such.toml"
    assert main(["validate", "--compare", str(missing), "--out", str(tmp_path / "v")]) == 2
    assert capsys.readouterr().err.strip() == f"knee-fmu: error: --compare {missing}: model TOML not found"
    assert not (tmp_path / "v").exists()


def test_first_run_announces_kernel_compilation(monkeypatch, capsys, model):
    import knee_fmu.core.jit

    monkeypatch.setattr(knee_fmu.core.jit, "kernels_cached", lambda: False)
    seconds = cli_module.kernel_stage([model])
    err = capsys.readouterr().err
    assert "compiling kernels once for this install, about a minute" in err and "kernels compiled in" in err
    assert seconds >= 0.0
    monkeypatch.setattr(knee_fmu.core.jit, "kernels_cached", lambda: True)
    cli_module.kernel_stage([model])
    assert capsys.readouterr().err == ""


def test_bench_shows_no_negative_differences():
    from knee_fmu.studies.bench_model import explain_negative

    out = explain_negative({"fmu_do_step": 2e-4, "fmu_do_step_overhead": -1.4e-5, "layer_python_slave": 3e-6})
    assert out["fmu_do_step_overhead"] == 0.0 and out["layer_python_slave"] == 3e-6
    assert "timing noise" in out["notes"]["fmu_do_step_overhead"] and "-1.4e-05" in out["notes"]["fmu_do_step_overhead"]
    assert "notes" not in explain_negative({"fmu_do_step_overhead": 1e-6})


def test_bench_table_prints_ratios_as_ratios_and_start_up_in_seconds():
    from knee_fmu.cli.main import bench_line

    assert bench_line("fmu_do_step", 1.5e-4).split()[1:] == ["150.0", "us"]
    assert bench_line("ratio_knee_to_trivial_do_step", 8.73).split()[1:] == ["8.73", "x"]
    assert bench_line("layer_compiled_step_fraction", 0.5).split()[1:] == ["0.50", "x"]
    assert bench_line("fmu_start_warm", 0.86).split()[1:] == ["0.860", "s"]
    assert bench_line("fmu_start_warm_runs", [1.1, 0.86]).split()[1:] == ["1.100,", "0.860", "s"]
    assert bench_line("n_steps", 300).split()[1:] == ["300"]
    assert bench_line("fmu_start_identical", True).split()[1:] == ["True"]
