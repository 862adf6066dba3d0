"""The KneeModel slave class driven directly (as pythonfmu instantiates it): fuzz, statuses, life cycle.

No FMU build: ``KneeModel(instance_name=..., resources=None)`` runs from the source tree.
The 2,000-step fuzz is ``python tools/fuzz_knee_fmu.py``; here a shorter one.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from knee_fmu.solve.state import accepted_flexion_range

pytest.importorskip("pythonfmu")

import knee_fmu.solve.state as kstate  # noqa: E402
from knee_fmu import EquilibriumError  # noqa: E402
from knee_fmu.fmu.knee_slave import REAL_OUTPUTS, KneeModel  # noqa: E402
from knee_fmu.model.schema import PARAMETER_LIMITS  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
H = 1e-3
DEG = math.pi / 180.0


def _fuzz_tool():
    spec = importlib.util.spec_from_file_location("fuzz_knee_fmu", ROOT / "tools" / "fuzz_knee_fmu.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class Slave:
    def __init__(self, name="t", **parameters):
        self.s = KneeModel(instance_name=name, resources=None)
        self.vr = {v.name: v.value_reference for v in self.s.vars.values()}

    def set(self, **values):
        for name, value in values.items():
            name = name.replace("__", ".")
            if name == "model_file":
                self.s.set_string([self.vr[name]], [value])
            else:
                self.s.set_real([self.vr[name]], [float(value)])

    def init(self, **values):
        self.s.setup_experiment(0.0, None, None)
        self.s.enter_initialization_mode()
        self.set(**values)
        self.s.exit_initialization_mode()
        return self

    def get(self, name):
        return self.s.get_real([self.vr[name]])[0]

    def outputs(self):
        return self.s.get_real([self.vr[r[0]] for r in REAL_OUTPUTS])

    def messages(self, status=2):
        return [m.msg for m in self.s.log_queue if int(m.status) >= status]


@pytest.mark.integration
def test_fuzz_counts_are_zero():
    counts = _fuzz_tool().run_fuzz(n_steps=150, seed=7)
    for key in ("wrong_beyond_tolerance", "no_cold", "valid_refused", "bad_accepted", "exceptions",
                "changed_after_discard", "not_recovered"):
        assert counts[key] == 0, (key, counts)
    assert counts["hostile"] > 20 and counts["recovered"] == counts["refusals_followed"] > 0
    # a dislocated branch is 0.1-1 rad away; solutions that both meet the tolerance differ by ~1e-6
    assert counts["max_normalised_difference"] < 1e-4


def test_big_jump_steps_are_the_cold_solution(default_model):
    """Issue 10: from 0 deg, one step to 75 deg at 0 N returned internal rotation -1.416 rad, 21.5 kN."""
    knee = Slave().init(**{"knee.flexion": 0.0, "quadriceps.force": 0.0})
    model = default_model
    for flexion in (75 * DEG, 0.0, accepted_flexion_range(model)[1], accepted_flexion_range(model)[0]):
        knee.set(**{"knee.flexion": flexion})
        assert knee.s.do_step(knee.s._time, H) is True
        cold = kstate.solve_equilibrium(model, flexion, quadriceps_force=0.0)
        assert knee.get("tibia.internal_rotation") == pytest.approx(cold.q[2], abs=1e-6)
        assert knee.get("patellar_tendon.force") == pytest.approx(cold.patellar_tendon_force, rel=1e-4)


def test_bad_input_discards_with_one_message_and_keeps_outputs():
    knee = Slave().init(**{"knee.flexion": 20 * DEG})
    before = knee.outputs()
    knee.s.log_queue.clear()
    knee.set(**{"tibia.load.moment.x": -1e12})
    assert knee.s.do_step(0.0, H) is False
    msgs = knee.messages()
    assert len(msgs) == 1 and "tibia.load.moment.x" in msgs[0] and repr(-1e12) in msgs[0]
    assert knee.outputs() == before
    knee.set(**{"tibia.load.moment.x": 0.0})
    assert knee.s.do_step(0.0, H) is True


def test_non_convergence_discards(monkeypatch):
    knee = Slave().init(**{"knee.flexion": 20 * DEG})
    before = knee.outputs()
    knee.s.log_queue.clear()

    def fail(*args, **kwargs):
        raise EquilibriumError("forced non-convergence", residual=np.ones(6), last_iterate=np.zeros(7), status=None)

    monkeypatch.setattr(kstate, "solve", fail)
    monkeypatch.setattr(knee.s, "_fast", (lambda dt: -1, ()))   # the compiled step declines: the Python path runs
    knee.set(**{"knee.flexion": 21 * DEG})
    assert knee.s.do_step(0.0, H) is False
    msgs = knee.messages()
    assert len(msgs) == 1 and "no plausible equilibrium" in msgs[0] and "knee.flexion" in msgs[0]
    assert knee.outputs() == before
    monkeypatch.undo()
    assert knee.s.do_step(0.0, H) is True


@pytest.mark.parametrize("where", ["python path", "compiled step"])
def test_internal_error_raises_and_refuses_until_reset(monkeypatch, where):
    knee = Slave().init(**{"knee.flexion": 20 * DEG})

    def bug(*args, **kwargs):
        raise ZeroDivisionError("a bug")

    if where == "python path":
        monkeypatch.setattr(kstate, "solve", bug)
        monkeypatch.setattr(knee.s, "_fast", (lambda dt: -1, ()))
    else:
        assert knee.s._fast is not None
        monkeypatch.setattr(knee.s, "_fast", (bug, ()))
    with pytest.raises(ZeroDivisionError):
        knee.s.do_step(0.0, H)
    assert any("ZeroDivisionError" in m and "Traceback" in m for m in knee.messages(3))
    monkeypatch.undo()
    with pytest.raises(Exception, match="internal error"):
        knee.s.do_step(0.0, H)
    knee.s.reset()
    knee = Slave()
    knee.init(**{"knee.flexion": 20 * DEG})
    assert knee.s.do_step(0.0, H) is True


def test_reset_returns_to_instantiated():
    knee = Slave().init(**{"knee.flexion": 20 * DEG})
    knee.s.terminate()
    knee.s.reset()
    knee.vr = {v.name: v.value_reference for v in knee.s.vars.values()}
    knee.init(**{"knee.flexion": 25 * DEG})
    assert knee.s.do_step(0.0, H) is True


@pytest.mark.parametrize("step", [-1e-3, 0.0, math.nan, math.inf])
def test_bad_step_size_is_an_error(step):
    knee = Slave().init()
    with pytest.raises(Exception, match="step size"):
        knee.s.do_step(0.0, step)
    assert knee.messages(3)


def test_time_going_backwards_is_an_error():
    knee = Slave().init()
    assert knee.s.do_step(0.0, H) is True
    assert knee.s.do_step(H, H) is True
    with pytest.raises(Exception, match="current time"):
        knee.s.do_step(0.0, H)
    assert knee.s.do_step(2 * H, H) is True   # a discarded step may be retried from the same point


def test_life_cycle_misuse_is_an_error():
    knee = Slave()
    with pytest.raises(Exception, match="doStep"):
        knee.s.do_step(0.0, H)
    with pytest.raises(Exception, match="exitInitializationMode"):
        knee.s.exit_initialization_mode()
    knee.init()
    with pytest.raises(Exception, match="enterInitializationMode"):
        knee.s.enter_initialization_mode()
    with pytest.raises(Exception, match="setupExperiment"):
        knee.s.setup_experiment(0.0, None, None)
    slack = knee.get("ligament.aACL.slack_length")
    with pytest.raises(Exception, match="fixed parameter"):
        knee.set(**{"ligament.aACL.slack_length": 2 * slack})
    assert knee.get("ligament.aACL.slack_length") == slack
    with pytest.raises(Exception, match="output"):
        knee.set(**{"tibia.anterior": 1.0})
    assert knee.s.do_step(0.0, H) is True
    knee.s.terminate()
    with pytest.raises(Exception, match="terminate"):
        knee.s.do_step(H, H)


@pytest.mark.parametrize("name,value", [("body_mass", 0.5), ("cartilage_stiffness", 1e7),
                                        ("ligament.aACL.slack_length", 0.0), ("solver.tolerance", 1e-300)])
def test_parameter_outside_its_declared_range_fails_initialization(name, value):
    knee = Slave()
    with pytest.raises(Exception, match=name.replace(".", r"\.")):
        knee.init(**{name: value})
    assert any(name in m for m in knee.messages(3))
    with pytest.raises(Exception):
        knee.s.do_step(0.0, H)


def test_missing_model_file_fails_initialization(tmp_path):
    missing = tmp_path / "no_such_model.toml"
    knee = Slave()
    with pytest.raises(Exception, match="does not exist"):
        knee.init(model_file=str(missing))
    assert any(str(missing) in m for m in knee.messages(3))


def test_declared_ranges_are_the_accepted_ranges(default_model):
    meta = KneeModel.variable_metadata()
    assert (meta["body_mass"]["min"], meta["body_mass"]["max"]) == PARAMETER_LIMITS["body_mass"]
    assert (meta["cartilage_stiffness"]["min"], meta["cartilage_stiffness"]["max"]) == PARAMETER_LIMITS["cartilage_stiffness"]
    assert (meta["ligament.PTm.slack_length"]["min"], meta["ligament.PTm.slack_length"]["max"]) == PARAMETER_LIMITS["slack_length"]
    assert meta["solver.tolerance"]["min"] > 0.0
    for name, (lo, hi) in kstate.INPUT_LIMITS.items():
        assert (meta[name]["min"], meta[name]["max"]) == (lo, hi)
    # the model refuses just outside the declared parameter ranges and accepts their ends
    model = default_model
    lo, hi = PARAMETER_LIMITS["body_mass"]
    model.with_overrides(body_mass=lo)
    model.with_overrides(body_mass=hi)
    with pytest.raises(ValueError):
        model.with_overrides(body_mass=hi * 1.001)


def test_fmu_state_carries_the_knee_state():
    a = Slave("a").init(**{"knee.flexion": 10 * DEG})
    for k in range(3):
        a.set(**{"knee.flexion": (12 + 2 * k) * DEG})
        assert a.s.do_step(k * H, H) is True
    snapshot = json.loads(a.s._fmu_state_to_bytes(a.s._get_fmu_state()))   # fmi2SerializeFMUstate
    assert snapshot["knee_state"]["q"] is not None and snapshot["knee_state"]["q_before"] is not None
    a.set(**{"knee.flexion": 40 * DEG})
    assert a.s.do_step(3 * H, H) is True
    first = a.outputs()
    b = Slave("b").init()
    b.s._set_fmu_state(snapshot)
    assert b.s.do_step(3 * H, H) is True   # inputs restored with the state (40 deg was set after it)
    b.set(**{"knee.flexion": 40 * DEG})
    b.s._set_fmu_state(snapshot)
    b.set(**{"knee.flexion": 40 * DEG})
    assert b.s.do_step(3 * H, H) is True
    assert b.outputs() == first


def test_invalid_model_file_fails_initialization(tmp_path):
    bad = tmp_path / "bad_model.toml"
    bad.write_text("[model]\nname = 'broken'\nbody_mass = -3\n")
    knee = Slave()
    with pytest.raises(Exception, match="does not validate"):
        knee.init(model_file=str(bad))
    assert any(str(bad) in m for m in knee.messages(3))


def test_smooth_sweep_over_the_declared_range_and_back_is_the_cold_solution(default_model):
    """Issue 10: a 0-120 deg sweep Discarded from 102.8 deg and came back to 0 deg at internal rotation -1.6 rad."""
    model = default_model
    lo, hi = accepted_flexion_range(model)
    angles = np.concatenate([np.linspace(0.0, hi, 46), np.linspace(hi, lo, 51)[1:], np.linspace(lo, 0.0, 6)[1:]])
    knee = Slave().init(**{"knee.flexion": 0.0, "quadriceps.force": 0.0})
    for k, flexion in enumerate(angles[1:]):
        knee.set(**{"knee.flexion": float(flexion)})
        assert knee.s.do_step(k * H, H) is True, flexion
    cold = kstate.solve_equilibrium(model, 0.0, quadriceps_force=0.0)
    assert knee.get("tibia.internal_rotation") == pytest.approx(cold.q[2], abs=1e-5)
    assert knee.get("tibia.adduction") == pytest.approx(cold.q[1], abs=1e-5)


def test_vectorized_real_access_matches_the_per_variable_getters(default_model):
    knee = Slave().init(**{"knee.flexion": 20 * DEG, "quadriceps.force": 150.0})
    assert knee.s.do_step(0.0, H) is True
    s = knee.s
    reals = [vr for vr, v in s.vars.items() if type(v).__name__ == "Real"]   # parameters, inputs, outputs
    expected = [float(s.vars[vr].getter()) for vr in reals]
    assert s.get_real(reals) == expected                     # mixed with parameters: the generic path
    fast = [vr for vr in reals if s.vars[vr].causality.name in ("input", "output")]
    assert s.get_real(fast) == [float(s.vars[vr].getter()) for vr in fast]
    assert s.get_real(fast[::-1]) == [float(s.vars[vr].getter()) for vr in fast[::-1]]   # any order, repeats cached
    assert s.get_real([]) == []
    with pytest.raises(TypeError):
        s.get_real([knee.vr["solver.iterations"]])           # an Integer through getReal
    s.set_real([knee.vr["tibia.load.force.x"], knee.vr["knee.flexion"]], [12.5, 21 * DEG])
    assert knee.get("tibia.load.force.x") == 12.5 and knee.get("knee.flexion") == 21 * DEG
    with pytest.raises(Exception, match="is an output"):
        s.set_real([knee.vr["knee.flexion"], knee.vr["contact.medial.force"]], [0.2, 1.0])
    with pytest.raises(Exception, match="fixed parameter"):
        s.set_real([knee.vr["body_mass"]], [70.0])
    s.set_real([knee.vr["knee.flexion"]], [21 * DEG])   # pythonfmu's generic path set it before refusing the output
    # outputs written by the step are the API's, in value-reference order
    assert s.do_step(H, H) is True
    model = default_model
    state = kstate.KneeState()
    state.step(model, (20 * DEG, 150.0), 0.0)
    state.step(model, (20 * DEG, 150.0), H)
    res = state.step(model, (21 * DEG, 150.0, kstate.TibiaLoad((12.5, 0.0, 0.0))), H)
    want = __import__("knee_fmu").fmu_outputs(model, res)
    got = dict(zip([r[0] for r in REAL_OUTPUTS], knee.outputs()))
    assert all(got[k] == pytest.approx(want[k], rel=1e-12, abs=1e-12) for k in got)
    s.terminate()
    with pytest.raises(Exception, match="after terminate"):
        s.set_real([knee.vr["knee.flexion"]], [0.1])
