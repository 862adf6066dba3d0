"""Execution layer: serial / process pool agree, failures are rows, interrupted studies resume."""

import json

import pytest

from knee_fmu.studies.execution import SCHEDULER_ENV, Runner, SampleStore, StudyError, plan_execution

from .helpers import square_task

SAMPLES = [(i, float(i)) for i in range(6)]


def _run(plan, store, context, samples=SAMPLES):
    with Runner(plan) as runner:
        return runner.run(square_task, context, samples, store, progress=False)


def test_plan_options(monkeypatch):
    monkeypatch.delenv(SCHEDULER_ENV, raising=False)
    assert plan_execution().mode == "processes"
    assert plan_execution("serial").mode == "serial"
    assert plan_execution("local", workers=2) == plan_execution("local", 2)
    assert plan_execution("local", 2).address == "local"
    monkeypatch.setenv(SCHEDULER_ENV, "tcp://10.0.0.1:8786")
    plan = plan_execution()
    assert (plan.mode, plan.address) == ("dask", "tcp://10.0.0.1:8786")
    assert plan_execution("serial").mode == "serial"          # the option wins over the environment
    with pytest.raises(StudyError, match="--workers"):
        plan_execution("processes", workers=0)


def test_unreachable_scheduler_fails_before_work(tmp_path):
    store = SampleStore(tmp_path / "s.jsonl", {"study": "t"})
    runner = Runner(plan_execution("tcp://127.0.0.1:9"), connect_timeout=1.0)
    with pytest.raises(StudyError, match="cannot reach the Dask scheduler"):
        runner.open()
    assert store.rows == {}


def test_failure_is_recorded_serial_and_pool(tmp_path):
    ctx = {"fail": 3.0}
    rows_s, _ = _run(plan_execution("serial"), SampleStore(tmp_path / "a.jsonl", {"k": 1}), ctx)
    rows_p, _ = _run(plan_execution("processes", 2), SampleStore(tmp_path / "b.jsonl", {"k": 1}), ctx)
    for rows in (rows_s, rows_p):
        assert len(rows) == 6
        assert rows[3]["status"] == "failed"
        assert "RuntimeError: forced failure at x = 3.0" in rows[3]["error"]
        assert all(rows[i]["status"] == "ok" for i in (0, 1, 2, 4, 5))
    assert [rows_s[i]["outcomes"].get("y") for i in rows_s] == [rows_p[i]["outcomes"].get("y") for i in rows_p]
    # the pool really ran elsewhere
    assert {rows_p[i]["outcomes"]["pid"] for i in (0, 1, 2, 4, 5)}.isdisjoint({rows_s[0]["outcomes"]["pid"]})
    # failed rows are on disk too
    lines = (tmp_path / "b.jsonl").read_text().splitlines()
    assert json.loads(lines[0])["header"] == {"k": 1}
    assert sum(json.loads(x)["status"] == "failed" for x in lines[1:]) == 1


def test_resume_after_interruption_recomputes_nothing(tmp_path):
    path = tmp_path / "store.jsonl"
    log = tmp_path / "computed.txt"
    with pytest.raises(KeyboardInterrupt):
        _run(plan_execution("serial"), SampleStore(path, {"k": 2}), {"interrupt": 4.0, "log": str(log)})
    assert log.read_text().split() == ["0.0", "1.0", "2.0", "3.0"]
    # a torn last line, as a kill during a write leaves it
    with open(path, "a") as fh:
        fh.write('{"id": 9, "params": 9.0, "outc')
    store = SampleStore(path, {"k": 2})
    assert sorted(store.rows) == [0, 1, 2, 3]
    log.write_text("")
    rows, computed = _run(plan_execution("serial"), store, {"log": str(log)})
    store.close()
    assert computed == 2 and log.read_text().split() == ["4.0", "5.0"]
    assert [rows[i]["outcomes"]["y"] for i in range(6)] == [float(i * i) for i in range(6)]
    # and once more: nothing to do
    log.write_text("")
    rows2, computed2 = _run(plan_execution("processes", 2), SampleStore(path, {"k": 2}), {"log": str(log)})
    assert computed2 == 0 and log.read_text() == ""
    assert rows2 == rows
    assert len(path.read_text().splitlines()) == 1 + 6


def test_store_of_another_study_is_refused(tmp_path):
    path = tmp_path / "store.jsonl"
    SampleStore(path, {"seed": 1}).close()
    with pytest.raises(StudyError, match="differs in: seed"):
        SampleStore(path, {"seed": 2})
