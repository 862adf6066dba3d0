"""The seed's Monte Carlo: seeded samples, identical numbers in every execution mode, recorded failures."""

import json

import numpy as np
import pytest

from knee_fmu.cli.studies import main
from knee_fmu.studies.execution import Runner, SampleStore, StudyError, plan_execution
from knee_fmu.studies.montecarlo import run_monte_carlo
from knee_fmu.studies.outcomes import evaluate_battery
from knee_fmu.studies.parameters import SD_SLACK_LENGTH, SD_STIFFNESS, STIFFNESS_MIN, all_parameter_names, draw_samples, nominal_values

N = 3
PARAMS = ["aACL.slack_length", "aMCL.slack_length", "pPCL.stiffness"]


def test_samples_are_seeded_prefix_stable_and_clipped(model):
    X1, m1, names = draw_samples(model, 40, seed=7)
    X2, _, _ = draw_samples(model, 40, seed=7)
    X3, _, _ = draw_samples(model, 5, seed=7)
    X4, _, _ = draw_samples(model, 5, seed=8)
    assert names == all_parameter_names(model) and len(names) == 36
    assert np.array_equal(X1, X2)
    assert np.array_equal(X1[:5], X3)               # sample i does not depend on N
    assert not np.array_equal(X3, X4)
    # a subset sees the same draws
    Xs, _, _ = draw_samples(model, 5, seed=7, names=["LCL.stiffness", "aACL.slack_length"])
    assert np.array_equal(Xs, X3[:, [names.index("LCL.stiffness"), names.index("aACL.slack_length")]])
    # the spread is the seed's and every value is physical; clipping is counted
    k = np.array([n.endswith("stiffness") for n in names])
    nominal = nominal_values(model, names)
    dev = (X1 - nominal)[~m1.any(axis=1)] if (~m1.any(axis=1)).any() else X1 - nominal
    assert np.std(dev[:, ~k]) == pytest.approx(SD_SLACK_LENGTH, rel=0.25)
    assert np.std((X1 - nominal)[:, k][~m1[:, k]]) == pytest.approx(SD_STIFFNESS, rel=0.25)
    assert X1[:, k].min() >= STIFFNESS_MIN and m1.sum() > 0       # 1350-2000 N/strain bundles do get clipped
    assert np.all(X1[:, ~k] > 0)


def test_forced_failure_is_recorded(model, tmp_path):
    """A sample that cannot be evaluated (negative stiffness) is a failed row; the others run."""
    ctx = {"model": model, "parameters": ["LCL.stiffness"], "curves": False}
    store = SampleStore(tmp_path / "s.jsonl", {"t": 1})
    rows, _ = Runner(plan_execution("serial")).run(evaluate_battery, ctx, [(0, [2700.0]), (1, [-5.0])], store, progress=False)
    assert rows[0]["status"] == "ok" and len(rows[0]["outcomes"]) == 58
    assert rows[1]["status"] == "failed" and "ModelValidationError" in rows[1]["error"] and "LCL.stiffness" in rows[1]["error"]


@pytest.fixture(scope="module")
def three_modes(model, tmp_path_factory):
    out = {}
    for mode in ("serial", "processes", "local"):
        d = tmp_path_factory.mktemp(mode)
        doc = run_monte_carlo(model, n=N, seed=3, out=d, plan=plan_execution(mode, workers=2), parameters=PARAMS,
                              progress=False, plots=(mode == "serial"))
        rows = [json.loads(x) for x in (d / "mc_samples.jsonl").read_text().splitlines()[1:]]
        out[mode] = (doc, {r["id"]: r for r in rows}, d)
    return out


@pytest.mark.integration
def test_serial_equals_pool_equals_dask(three_modes):
    (ds, rs, _), (dp, rp, _), (dd, rd, _) = (three_modes[m] for m in ("serial", "processes", "local"))
    assert sorted(rs) == sorted(rp) == sorted(rd) == list(range(N))
    for i in range(N):
        assert rs[i]["params"] == rp[i]["params"] == rd[i]["params"]
        assert rs[i]["outcomes"] == rp[i]["outcomes"] == rd[i]["outcomes"]     # bit for bit
        assert rs[i]["status"] == rp[i]["status"] == rd[i]["status"]
    # identical to the bit; an outcome that does not vary over the samples has r = NaN in every mode
    np.testing.assert_array_equal(np.array(ds["pearson_r"], float), np.array(dp["pearson_r"], float))
    np.testing.assert_array_equal(np.array(ds["pearson_r"], float), np.array(dd["pearson_r"], float))
    assert len({rp[i]["pid"] for i in range(N)} | {rs[0]["pid"]}) > 1


@pytest.mark.integration
def test_mc_json_and_plots(three_modes):
    doc, _, d = three_modes["serial"]
    disk = json.loads((d / "mc.json").read_text())
    for key in ("parameters", "outcomes", "pearson_r", "p_value", "samples_done", "samples_failed", "wall_s"):
        assert key in disk
    assert disk["parameters"] == PARAMS
    assert np.array(disk["pearson_r"], dtype=float).shape == (len(disk["outcomes"]), len(PARAMS))
    assert np.array(disk["p_value"], dtype=float).shape == (len(disk["outcomes"]), len(PARAMS))
    assert disk["samples_done"] + disk["samples_failed"] == N
    for name in ("mc_fig_s1_anterior_posterior.png", "mc_laxity_bands.png", "mc_passive_bands.png", "mc_r_heatmap.png", "mc_report.md"):
        assert (d / name).stat().st_size > 0
    assert "Significant correlations" in (d / "mc_report.md").read_text()


@pytest.mark.integration
def test_resume_recomputes_nothing_and_extends(model, three_modes):
    doc, rows, d = three_modes["serial"]
    again = run_monte_carlo(model, n=N, seed=3, out=d, plan=plan_execution("serial"), parameters=PARAMS, progress=False, plots=False)
    assert again["samples_computed_this_run"] == 0
    np.testing.assert_array_equal(np.array(again["pearson_r"], float), np.array(doc["pearson_r"], float))
    with pytest.raises(StudyError, match="different study"):
        run_monte_carlo(model, n=N, seed=4, out=d, plan=plan_execution("serial"), parameters=PARAMS, progress=False, plots=False)


@pytest.mark.integration
def test_cli_bad_options_fail_before_work(tmp_path, capsys):
    for argv, message in ((["--n", "1"], "at least 2 samples"),
                          (["--parameters", "aACL.length"], "unknown parameter"),
                          (["--outcomes", "anterior_100N@1"], "unknown outcome"),
                          (["--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler")):
        out = tmp_path / argv[0].strip("-")
        assert main(["sensitivity", "mc", "--out", str(out), "--scheduler", "serial", *argv]) == 2
        assert message in capsys.readouterr().err
        assert not (out / "mc_samples.jsonl").exists()
