"""Sobol wiring: Saltelli sample -> store -> rows in order -> SALib estimators recovers the Ishigami indices."""

import json
import math

import numpy as np
import pytest

from knee_fmu.studies.execution import Runner, SampleStore, StudyError, plan_execution
from knee_fmu.studies.sobol import run_saltelli, run_sobol, sobol_indices

from .helpers import ishigami_task

A, B = 7.0, 0.1
# analytic Ishigami indices (x_i ~ U(-pi, pi))
V = A**2 / 8 + B * math.pi**4 / 5 + B**2 * math.pi**8 / 18 + 0.5
V1 = 0.5 * (1 + B * math.pi**4 / 5) ** 2
V2 = A**2 / 8
V13 = B**2 * math.pi**8 * (1 / 18 - 1 / 50)
S1_TRUE = np.array([V1 / V, V2 / V, 0.0])
ST_TRUE = np.array([(V1 + V13) / V, V2 / V, V13 / V])
PROBLEM = {"num_vars": 3, "names": ["x1", "x2", "x3"], "bounds": [[-math.pi, math.pi]] * 3}


@pytest.fixture(scope="module")
def ishigami(tmp_path_factory):
    store = SampleStore(tmp_path_factory.mktemp("sobol") / "s.jsonl", {"study": "ishigami"})
    with store:
        return run_saltelli(PROBLEM, ishigami_task, None, ["y", "x1_only"], store, Runner(plan_execution("serial")),
                            base_n=1024, seed=2, progress=False)


@pytest.mark.integration   # a study: 5120 Saltelli samples, or the knee study with its report
def test_ishigami_indices(ishigami):
    idx, X, Y, rows = ishigami
    assert X.shape == (1024 * 5, 3) and len(rows) == X.shape[0]
    assert np.allclose(idx["S1"][0], S1_TRUE, atol=0.05)
    assert np.allclose(idx["ST"][0], ST_TRUE, atol=0.05)
    assert np.all(idx["ST_conf"][0] < 0.1)
    # an outcome of x1 alone: all of it is x1's
    assert np.allclose(idx["S1"][1], [1, 0, 0], atol=0.02) and np.allclose(idx["ST"][1], [1, 0, 0], atol=0.02)


@pytest.mark.integration   # a study: 5120 Saltelli samples, or the knee study with its report
def test_missing_values_drop_whole_blocks(ishigami):
    idx, X, Y, rows = ishigami
    Y = Y[:, :1].copy()
    Y[[7, 100, 2049], 0] = np.nan           # three failed batteries in three different blocks
    res = sobol_indices(PROBLEM, Y, seed=2)
    assert res["blocks_used"] == [1024 - 3]
    assert np.allclose(res["S1"][0], S1_TRUE, atol=0.06) and np.allclose(res["ST"][0], ST_TRUE, atol=0.06)


@pytest.mark.integration   # a study: 5120 Saltelli samples, or the knee study with its report
def test_knee_sobol_tiny(model, tmp_path):
    """Two parameters, base N 4 (16 batteries): the file has S1, ST and their confidence intervals."""
    doc = run_sobol(model, out=tmp_path, base_n=4, seed=1, parameters=["aACL.slack_length", "LCL.stiffness"],
                    outcomes=["anterior_100N@30", "passive_max_strain"], plan=plan_execution("serial"), progress=False,
                    num_resamples=20)
    disk = json.loads((tmp_path / "sobol.json").read_text())
    for key in ("S1", "ST", "S1_conf", "ST_conf"):
        assert np.array(disk[key], dtype=float).shape == (2, 2)
    assert disk["evaluations"] == 16 and doc["parameters"] == ["aACL.slack_length", "LCL.stiffness"]
    assert (tmp_path / "sobol_report.md").read_text().count("| anterior_100N@30 |") >= 1
    with pytest.raises(StudyError, match="power of 2"):
        run_sobol(model, out=tmp_path / "x", base_n=12, plan=plan_execution("serial"))
