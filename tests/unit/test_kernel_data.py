"""The model constant, the solve's data its own: (m, d) as MuJoCo's mjModel / mjData.

Packed (m) holds parameters only and is never written; the candidate cache and the mobile menisci's displacement are
the solve's (mechanics.data.Data, owned by a KneeState), so states on one model do not see each other, and the
menisci's displacement goes into the FMU state (get/set state bit-identical for the mobile-meniscus model).
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest

from knee_fmu import load_model
from knee_fmu.mechanics.data import Data, make_data
from knee_fmu.model.packed import Packed, pack
from knee_fmu.solve.equilibrium import TibiaLoad
from knee_fmu.solve.state import KneeInputs, KneeState

MODELS = Path(__file__).resolve().parents[2] / "models"
MOBILE = MODELS / "meniscus_mobile_knee.toml"
SURFACE = MODELS / "surface_knee.toml"
DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def mobile():
    return load_model(MOBILE)


def inputs(k, phase=0.0):
    """A gait-like sequence (rad, N, TibiaLoad): flexion 10-40 deg, loads that press the menisci and pull the tibia."""
    s = 2.0 * math.pi * k / 24.0 + phase
    load = TibiaLoad((40.0 * math.sin(s), 400.0 + 300.0 * math.sin(s + 1.0), 15.0 * math.cos(s)),
                     (3.0 * math.sin(s), 1.5 * math.cos(s), 8.0 * math.sin(2 * s)))
    return KneeInputs((25.0 - 15.0 * math.cos(s)) * DEG, 150.0 + 100.0 * math.sin(2 * s), load)


def bits(a):
    return [struct.pack("<d", float(x)) for x in np.ravel(a)]


def run(state, model, ks, phase=0.0):
    """(q, meniscus shift) after each step of the sequence ks on state."""
    out = []
    for k in ks:
        sol = state.step_solution(model, inputs(k, phase), 1e-3)
        out.append(bits(sol.q) + bits(state.meniscus_shift))
    return out


def test_packed_holds_parameters_only_and_solves_never_write_it(mobile, surface_model):
    assert not set(Packed._fields) & {"cand", "cand_ref", "cand_data", "cell_slope", "men_cand", "men_key", "men_ref"}
    assert set(Data._fields) == {"cand", "cand_ref", "cand_data", "cell_slope", "men_shift", "men_cand", "men_key", "men_ref"}
    for model in (mobile, surface_model):
        m = pack(model)
        before = [np.array(x, copy=True) if isinstance(x, np.ndarray) else x for x in m]
        state = KneeState()
        run(state, model, range(6))
        for name, a, b in zip(Packed._fields, before, m):
            assert np.asarray(a).tobytes() == np.asarray(b).tobytes(), name      # bit for bit (NaN cells included)


def test_the_mobile_menisci_move_and_their_displacement_is_the_states(mobile):
    state = KneeState()
    run(state, mobile, range(3))
    shift = state.meniscus_shift
    assert np.all(np.isfinite(shift)) and np.abs(shift).max() > 1e-5      # m: the menisci slid (state that matters)
    # the kernels' data is a view of the state's history: what the solves wrote is what the state holds
    assert np.shares_memory(state.data(mobile).men_shift, state.history)
    # a fresh data of the model starts at rest, not where this state left the menisci
    assert np.all(make_data(pack(mobile)).men_shift == 0.0)


@pytest.mark.parametrize("which", ["mobile", "surface_model"], ids=["mobile", "surface"])
def test_two_states_on_one_model_do_not_see_each_other(which, request):
    """Interleaved steps of two KneeStates on one model (one Packed) give, bit for bit, what each gives alone."""
    model = request.getfixturevalue(which)    # models/meniscus_mobile_knee.toml, models/surface_knee.toml
    ks = range(8)
    alone_a = run(KneeState(), model, ks)
    alone_b = run(KneeState(), model, ks, phase=2.0)
    a, b = KneeState(), KneeState()
    inter_a, inter_b = [], []
    for k in ks:
        inter_a += run(a, model, [k])
        inter_b += run(b, model, [k], phase=2.0)
    assert inter_a == alone_a
    assert inter_b == alone_b
    assert alone_a != alone_b


def test_state_snapshots_carry_the_menisci_bit_identically(mobile):
    """copy(), assign() and to_dict()/from_dict() (JSON) restore the continuation with the menisci's displacement: the
    next steps repeat bit for bit (the FMU's get/set/serialize state)."""
    state = KneeState()
    run(state, mobile, range(4))
    copy = state.copy()
    snapshot = json.loads(json.dumps(state.to_dict()))
    assert snapshot["meniscus_shift"] == state.meniscus_shift.ravel().tolist()
    first = run(state, mobile, range(4, 9))
    assert run(copy, mobile, range(4, 9)) == first
    restored = KneeState.from_dict(snapshot)
    assert run(restored, mobile, range(4, 9)) == first
    rolled = KneeState()
    run(rolled, mobile, range(2), phase=1.0)        # elsewhere, its menisci elsewhere
    rolled.assign(KneeState.from_dict(snapshot))
    assert run(rolled, mobile, range(4, 9)) == first
    with pytest.raises(Exception, match="meniscus_shift"):
        KneeState.from_dict({**snapshot, "meniscus_shift": [0.0, math.nan, 0.0, 0.0]})


def test_slave_get_set_state_is_bit_identical_for_the_mobile_meniscus_model():
    """The KneeModel slave in this process on the mobile-meniscus model: a rollback (in memory) and a serialized state
    restored into a fresh instance repeat the steps bit for bit (compiled warm step and Python path alike)."""
    from knee_fmu.fmu.knee_slave import INPUT_NAMES, REAL_OUTPUTS, RESIDUAL, KneeModel

    names = [r[0] for r in REAL_OUTPUTS] + [RESIDUAL]

    def u(k):
        x = inputs(k)
        return [0.0, 0.9, 0.0, 0.0, 0.0, 0.0, x.flexion, x.quadriceps_force] + list(x.load.force) + list(x.load.moment)

    def slave(name):
        s = KneeModel(instance_name=name)
        s.setup_experiment(0.0)
        s.enter_initialization_mode()
        s.set_string([s._vr["model_file"]], [str(MOBILE)])
        s.set_real([s._vr[n] for n in INPUT_NAMES], u(0))
        s.exit_initialization_mode()
        return s

    def steps(s, ks, t0):
        ins, outs, rec = [s._vr[n] for n in INPUT_NAMES], [s._vr[n] for n in names], []
        for i, k in enumerate(ks):
            s.set_real(ins, u(k))
            assert s.do_step(t0 + i * 1e-3, 1e-3)
            rec.append(bits(s.get_real(outs)))
        return rec

    a = slave("a")
    steps(a, range(1, 5), 0.0)
    snapshot = a._get_fmu_state()
    serialized = json.loads(a._fmu_state_to_bytes(snapshot))
    assert np.abs(np.array(serialized["knee_state"]["meniscus_shift"])).max() > 1e-5
    first = steps(a, range(5, 11), 4e-3)
    a._set_fmu_state(snapshot)
    assert steps(a, range(5, 11), 4e-3) == first
    b = slave("b")
    b._set_fmu_state(serialized)
    assert steps(b, range(5, 11), 4e-3) == first


def test_api_solves_do_not_depend_on_the_solves_before(mobile):
    """A solve of the Python API without a state starts its menisci at rest (its data lent from the model's pool, the
    candidate cache kept): the same solve gives the same bits before and after others, and as on a fresh model."""
    from knee_fmu import solve_equilibrium
    from knee_fmu.solve.equilibrium import residual_and_jacobian

    x = inputs(5)
    first = solve_equilibrium(mobile, x.flexion, x.quadriceps_force, x.load)
    r1 = residual_and_jacobian(mobile, first.q, x.quadriceps_force, x.load)
    for k in (1, 9, 14):
        y = inputs(k)
        solve_equilibrium(mobile, y.flexion, y.quadriceps_force, y.load)
    again = solve_equilibrium(mobile, x.flexion, x.quadriceps_force, x.load)
    fresh = solve_equilibrium(load_model(MOBILE), x.flexion, x.quadriceps_force, x.load)
    assert bits(again.q) == bits(first.q) == bits(fresh.q)
    assert [bits(a) for a in residual_and_jacobian(mobile, first.q, x.quadriceps_force, x.load)] == [bits(a) for a in r1]


def test_a_declined_or_failed_step_leaves_the_menisci_where_they_were(mobile):
    """The compiled warm step declining (-1) and a step that fails every way change nothing, the menisci included."""
    from knee_fmu.solve.equilibrium import EquilibriumError
    from knee_fmu.solve.outputs import output_layout, output_names
    from knee_fmu.solve.state import H_MEN, N_U, PlausibilityLimits, warm_step

    ok = KneeState()
    run(ok, mobile, range(3))
    strict = KneeState(limits=PlausibilityLimits(max_translation=1e-6))   # every equilibrium implausible
    strict.history[:] = ok.history
    before = strict.history.copy()
    assert np.abs(before[H_MEN:H_MEN + 4]).max() > 1e-5
    x = inputs(3)
    u = np.zeros(N_U)
    u[1], u[6], u[7], u[8:11], u[11:14] = 0.9, x.flexion, x.quadriceps_force, x.load.force, x.load.moment
    pt = output_layout(mobile)[2]
    out, dest = np.zeros(len(output_names(mobile)) + 5), np.arange(5, 5 + len(output_names(mobile)), dtype=np.int64)
    assert warm_step(1e-3, pack(mobile), strict.data(mobile), strict.history, u, strict.kernel_config(mobile), out, dest, pt) == -1
    assert bits(strict.history) == bits(before)
    with pytest.raises(EquilibriumError):
        strict.step_solution(mobile, x, 1e-3)
    assert bits(strict.history) == bits(before)
