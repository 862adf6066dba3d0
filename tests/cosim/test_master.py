"""knee_fmu.cosim: description errors, Discard retry, Error with partial results, real FMUs."""

import shutil
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
pythonfmu = pytest.importorskip("pythonfmu")

from knee_fmu import cosim  # noqa: E402
from knee_fmu.report import cosim as cosim_report  # noqa: E402
from tests.slaves.build import build_tiny_fmu  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SLAVES = ROOT / "tests" / "slaves"


@pytest.fixture(scope="session")
def tiny_fmu(tmp_path_factory):
    """tests/slaves/tiny_slave.py built with pythonfmu (state support on) and the patched wrapper."""
    return build_tiny_fmu(tmp_path_factory.mktemp("tiny"))


def system(tiny_fmu, a_params=None, b_params=None, connections=None, record=("A.x",), **sim):
    data = {
        "simulation": {"step": 1e-3, "stop_time": 0.01, **sim},
        "fmu": [{"name": "A", "path": str(tiny_fmu), "parameters": a_params or {}},
                {"name": "B", "path": str(tiny_fmu), "parameters": b_params or {}}],
        "connection": connections if connections is not None else
        [{"from": "A.y", "to": "B.u"}, {"from": "B.y", "to": "A.u"}],
        "output": {"record": list(record)},
    }
    return cosim.system_from_dict(data)


def problems_of(desc):
    with pytest.raises(cosim.SystemDescriptionError) as info:
        cosim.validate_system(desc)
    return "\n".join(info.value.problems)


def test_unknown_fmu_lists_valid_names(tiny_fmu):
    msg = problems_of(system(tiny_fmu, connections=[{"from": "Nope.y", "to": "B.u"}]))
    assert "unknown FMU 'Nope'" in msg and "['A', 'B']" in msg


def test_unknown_variable_lists_valid_names(tiny_fmu):
    msg = problems_of(system(tiny_fmu, connections=[{"from": "A.yy", "to": "B.u"}]))
    assert "unknown variable 'A.yy'" in msg and "did you mean y" in msg and "valid: ['x', 'y']" in msg


def test_causality_mismatch(tiny_fmu):
    msg = problems_of(system(tiny_fmu, connections=[{"from": "A.u", "to": "B.y"}]))
    assert "'A.u' has causality 'input', 'from' needs an output" in msg
    assert "'B.y' has causality 'output', 'to' needs an input" in msg


def test_bad_parameter_and_settings_reported_together(tiny_fmu):
    msg = problems_of(system(tiny_fmu, a_params={"nope": 1.0}, ordering="random", step=-1.0))
    assert "unknown parameter 'nope'" in msg and "discard_above" in msg
    assert "ordering must be one of" in msg and "step must be > 0" in msg


def test_malformed_reference():
    with pytest.raises(cosim.SystemDescriptionError, match="must be 'FMU.variable'"):
        cosim.system_from_dict({"fmu": [{"name": "A", "path": "x.fmu"}],
                                "connection": [{"from": "Ay", "to": "B.u"}]})


@pytest.mark.parametrize("ordering", ["gauss-seidel", "jacobi"])
def test_plain_run_time_grid_and_values(tiny_fmu, ordering):
    res = cosim.run_system(system(tiny_fmu, ordering=ordering), progress=False)
    assert res.completed, res.message
    t = res.array("time")
    assert t == pytest.approx(np.arange(11) * 1e-3, abs=1e-15)
    assert res.steps == 10 and res.discarded_steps == 0
    assert res.array("A.x")[-1] == pytest.approx(0.01)


def test_iteration_reaches_the_fixed_point(tiny_fmu):
    # y_A = y_B + t, y_B = y_A + t has no fixed point; use a one-way loop A -> B instead
    desc = system(tiny_fmu, connections=[{"from": "A.y", "to": "B.u"}], iterate=True, max_iterations=5, record=("A.x", "B.y"))
    res = cosim.run_system(desc, progress=False)
    assert res.completed and res.iterations == 2 * res.steps   # second pass confirms the first
    # the fixed point of B.y = A.y + t, A.y = A.u + t with A.u = 0: B.y = 2 t at every recorded time
    t = res.array("time")
    np.testing.assert_allclose(res.array("B.y")[1:], 2.0 * t[1:], rtol=1e-12)


def test_discard_is_retried_with_halved_steps(tiny_fmu):
    desc = system(tiny_fmu, a_params={"discard_above": 6e-4})
    res = cosim.run_system(desc, progress=False)
    assert res.completed, res.message
    assert res.steps == 10 and res.discarded_steps == 10
    assert res.array("time")[-1] == pytest.approx(0.01)
    assert res.array("A.x")[-1] == pytest.approx(0.01)


def test_plain_run_saves_states_only_at_checkpoints(tiny_fmu):
    """Without iteration and without a Discard, FMU states are saved once every CHECKPOINT_EVERY steps, not per step."""
    from knee_fmu.cosim import master
    desc = system(tiny_fmu, stop_time=0.2)
    res = cosim.run_system(desc, progress=False)
    assert res.completed and res.steps == 200 and res.discarded_steps == 0
    expected = -(-200 // master.CHECKPOINT_EVERY)
    assert res.counts == {"rollbacks": 0, "A.states_saved": expected, "B.states_saved": expected}
    it = cosim.run_system(system(tiny_fmu, stop_time=0.02, iterate=True), progress=False)
    assert it.counts["A.states_saved"] == 20       # iteration repeats steps: a state before every one


def test_discard_after_checkpoint_rolls_back_and_replays(tiny_fmu):
    """A Discard 6 steps after a checkpoint: restore it, replay the 6 steps exactly, retry the step with halving;
    from then on every step saves its state. Same results as the closed form."""
    from knee_fmu.cosim import master
    k = master.CHECKPOINT_EVERY + 6
    desc = system(tiny_fmu, a_params={"discard_above": 6e-4, "discard_from": k * 1e-3 - 1e-9}, stop_time=(k + 10) * 1e-3,
                  record=("A.x", "B.y"))
    res = cosim.run_system(desc, progress=False)
    assert res.completed, res.message
    assert res.counts["rollbacks"] == 1 and res.discarded_steps == 10
    t = res.array("time")
    assert res.steps == k + 10 and t[-1] == pytest.approx((k + 10) * 1e-3)
    np.testing.assert_allclose(res.array("A.x")[1:], t[1:], rtol=1e-12)


def test_discard_beyond_max_halvings_stops(tiny_fmu):
    desc = system(tiny_fmu, a_params={"discard_above": 1e-6}, max_halvings=2)
    res = cosim.run_system(desc, progress=False)
    assert not res.completed
    assert "FMU 'A' discarded the step at t = 0.000000 s" in res.message


def test_error_stops_and_keeps_partial_results(tiny_fmu, tmp_path):
    desc = system(tiny_fmu, b_params={"error_at": 0.005})
    res = cosim.run_system(desc, progress=False)
    assert not res.completed
    assert "FMU 'B'" in res.message and "t = 0.005000 s" in res.message and "A.y=" in res.message
    path = cosim.write_csv(res, tmp_path / "results.csv")
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert data[-1, 0] == pytest.approx(0.005) and data.shape[0] == 6
    assert path.read_text().splitlines()[0].startswith("time,A.y,B.y")


# ---------------------------------------------------------------- the two real FMUs

@pytest.fixture(scope="session")
def real_fmus(rigid_limb_fmu_path, knee_fmu_path):
    """(RigidLimbGait.fmu, KneeModel.fmu) of the session build (tests/conftest.py; never dist/)."""
    return rigid_limb_fmu_path, knee_fmu_path


@pytest.mark.integration
def test_gait_and_knee_short_stance_window(real_fmus, tmp_path):
    gait, knee = real_fmus
    work = tmp_path / "fmus"
    work.mkdir()
    for f in (gait, knee):
        shutil.copy(f, work / f.name)
    desc = cosim.load_system(ROOT / "cosim_examples" / "gait_system.toml", stop_time=0.02)
    from dataclasses import replace
    desc = replace(desc, fmus=tuple(replace(f, path=work / f.path.name) for f in desc.fmus))
    res = cosim.run_system(desc, progress=False)
    assert res.completed, res.message
    summary = cosim_report.write_gait_report(res, tmp_path / "out", 77.5)
    for name in ("results.csv", "summary.md", "summary.json", "contact_bw.png"):
        assert (tmp_path / "out" / name).is_file()
    assert summary["steps"] == 20 and np.isfinite(summary["peak_total_contact_bw"])
