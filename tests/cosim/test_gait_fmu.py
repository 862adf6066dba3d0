"""RigidLimbGait.fmu through fmpy: FMU state round trips are bit-identical; a NaN input is discarded."""

import math
import subprocess
import sys
from pathlib import Path

import pytest

fmpy = pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
H = 1e-3  # s


@pytest.fixture(scope="module")
def gait_fmu(rigid_limb_fmu_path):
    """RigidLimbGait.fmu of the session build from this checkout (tests/conftest.py)."""
    return rigid_limb_fmu_path


@pytest.fixture()
def slave(gait_fmu, tmp_path):
    md = read_model_description(str(gait_fmu))
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(gait_fmu), str(tmp_path / "x")),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="gait")
    s.instantiate(loggingOn=False)
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.vars = {v.name: v for v in md.modelVariables}
    s.outs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    s.stance = [s.vars["gait.in_stance"].valueReference]
    yield s
    s.terminate()
    s.freeInstance()


def knee_inputs(s, k):
    """Plausible, changing knee feedback at step k (rad, m, N, N.m)."""
    names = ["tibia.adduction", "tibia.internal_rotation", "tibia.anterior", "knee.extensor_moment_arm",
             "knee.reaction.force.y"]
    values = [0.01 * math.sin(k / 7), 0.05 * math.cos(k / 5), 0.002 * math.sin(k / 3), 0.04 + 0.005 * math.sin(k / 9),
              -500.0 * math.sin(k / 11)]
    return [s.vars[n].valueReference for n in names], values


def run(s, k0, n):
    """n steps from step k0 with the knee_inputs; outputs after each (Real list, in_stance)."""
    rows = []
    for k in range(k0, k0 + n):
        s.setReal(*knee_inputs(s, k))
        s.doStep(k * H, H)
        rows.append((s.getReal(s.outs), s.getBoolean(s.stance)))
    return rows


@pytest.mark.integration
def test_state_round_trip_is_bit_identical(slave):
    run(slave, 0, 150)                     # into stance, loaded
    state = slave.getFMUstate()
    first = run(slave, 150, 40)
    slave.setFMUstate(state)
    again = run(slave, 150, 40)
    assert again == first                  # exact float equality, every output, every step
    # serialized and restored: the same again
    blob = slave.serializeFMUstate(state)
    restored = slave.deSerializeFMUstate(blob)
    run(slave, 190, 5)                     # move on, then roll back from the bytes
    slave.setFMUstate(restored)
    assert run(slave, 150, 40) == first
    slave.freeFMUstate(restored)
    slave.freeFMUstate(state)


@pytest.mark.integration
def test_nan_input_is_discarded_and_a_later_valid_step_works(slave):
    run(slave, 0, 100)
    before = slave.getReal(slave.outs)
    state = slave.getFMUstate()
    reference = run(slave, 100, 1)[0]
    slave.setFMUstate(state)
    adduction = slave.vars["tibia.adduction"].valueReference
    slave.setReal([adduction], [float("nan")])
    with pytest.raises(FMICallException) as info:
        slave.doStep(100 * H, H)
    assert info.value.status == 2          # fmi2Discard
    assert slave.getReal(slave.outs) == before   # outputs keep the last valid values
    assert run(slave, 100, 1)[0] == reference    # the retried step with valid inputs
    slave.freeFMUstate(state)


@pytest.mark.integration
def test_gait_fmu_runs_in_a_fresh_process_with_its_compiled_kernel(gait_fmu):
    """The gait FMU in a fresh process: 10 steps through its bundled package copy and its compiled limb kernel."""
    code = ("import sys; from fmpy import simulate_fmu; "
            f"r = simulate_fmu({str(gait_fmu)!r}, stop_time=0.01, step_size=1e-3); "
            "assert len(r) == 11 and abs(r['gait.phase'][-1] - 0.01 / 1.0485) < 1e-9, r['gait.phase'][-1]; "
            "assert r['quadriceps.force'].min() >= 90.0 - 1e-9, r['quadriceps.force'].min(); "
            "assert any(m.startswith('knee_fmu_rigidlimbgait') and m.endswith('.gait.kernel') for m in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]


@pytest.mark.integration
def test_gastrocnemius_parameter_off_by_default_and_on_matches_the_limb(gait_fmu, tmp_path):
    """gastrocnemius defaults to false (gastrocnemius.force 0); set true, one push-off step gives the LimbEvaluator's
    gastrocnemius force and tibia load with Muscles(gastrocnemius=True)."""
    from knee_fmu.gait import anthropometry, cycle_toml, limb

    md = read_model_description(str(gait_fmu))
    v = {x.name: x for x in md.modelVariables}
    assert v["gastrocnemius"].type == "Boolean" and v["gastrocnemius"].start in ("false", False)
    assert v["gastrocnemius.force"].causality == "output"
    cycle = cycle_toml.load_cycle()
    segments = anthropometry.leg_segments(77.5, 1.76, cycle.geometry, cycle.reference_height)
    got = {}
    for on in (False, True):
        s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(gait_fmu), str(tmp_path / f"g{on}")),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="gait")
        s.instantiate(loggingOn=False)
        s.setupExperiment(startTime=0.0)
        s.setReal([v["start_phase"].valueReference], [0.5])
        s.setBoolean([v["gastrocnemius"].valueReference], [on])
        s.enterInitializationMode()
        s.exitInitializationMode()
        s.doStep(0.0, H)
        names = ["gastrocnemius.force", *(f"tibia.load.force.{a}" for a in "xyz"), "quadriceps.force"]
        got[on] = s.getReal([v[n].valueReference for n in names])
        s.terminate()
        s.freeInstance()
    assert got[False][0] == 0.0
    ref = limb.LimbEvaluator(cycle, segments, muscles=limb.Muscles(gastrocnemius=True)).outputs(H + 0.5 * cycle.duration)
    assert ref.gastrocnemius_force > 300.0   # push-off
    assert got[True][0] == pytest.approx(ref.gastrocnemius_force, rel=1e-9)
    assert got[True][1:4] == pytest.approx(list(ref.tibia_force), rel=1e-9)
    assert got[True][4] == pytest.approx(ref.quadriceps_force, rel=1e-9)
    assert got[True][2] > got[False][2] + 300.0   # its pull raises the axial load


@pytest.mark.integration
def test_frontal_support_parameter_off_by_default_and_on_matches_the_limb(gait_fmu, tmp_path):
    """frontal_support defaults to false (both support outputs 0); set true, a pre-swing step (phase 0.63, valgus
    moment, medial lift-off without it) gives the LimbEvaluator's medial support force and tibia load with
    Muscles(frontal_support=True); with muscles = false it refuses to initialize (every step discarded)."""
    from knee_fmu.gait import anthropometry, cycle_toml, limb

    md = read_model_description(str(gait_fmu))
    v = {x.name: x for x in md.modelVariables}
    assert v["frontal_support"].type == "Boolean" and v["frontal_support"].start in ("false", False)
    assert v["frontal_support_margin"].start in ("0.03", 0.03) and v["medial_support.force"].causality == "output"
    cycle = cycle_toml.load_cycle()
    segments = anthropometry.leg_segments(77.5, 1.76, cycle.geometry, cycle.reference_height)
    names = ["medial_support.force", "lateral_support.force", *(f"tibia.load.force.{a}" for a in "xyz"),
             "tibia.load.moment.x", "quadriceps.force"]
    got = {}
    for on in (False, True):
        s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(gait_fmu), str(tmp_path / f"s{on}")),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="gait")
        s.instantiate(loggingOn=False)
        s.setupExperiment(startTime=0.0)
        s.setReal([v["start_phase"].valueReference], [0.63])
        s.setBoolean([v["frontal_support"].valueReference], [on])
        s.enterInitializationMode()
        s.exitInitializationMode()
        s.doStep(0.0, H)
        got[on] = s.getReal([v[n].valueReference for n in names])
        s.terminate()
        s.freeInstance()
    assert got[False][0] == 0.0 and got[False][1] == 0.0
    ref = limb.LimbEvaluator(cycle, segments, muscles=limb.Muscles(frontal_support=True)).outputs(H + 0.63 * cycle.duration)
    assert ref.medial_support_force > 50.0
    assert got[True][0] == pytest.approx(ref.medial_support_force, rel=1e-9)
    assert got[True][2:6] == pytest.approx([*ref.tibia_force, ref.tibia_moment[0]], rel=1e-9, abs=1e-9)
    assert got[True][6] == pytest.approx(ref.quadriceps_force, rel=1e-9)
    assert got[True][5] > got[False][5] + 2.0   # the medial pull takes part of the valgus moment
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(gait_fmu), str(tmp_path / "bad")),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="gait")
    s.instantiate(loggingOn=False)
    s.setupExperiment(startTime=0.0)
    s.setBoolean([v["muscles"].valueReference, v["frontal_support"].valueReference], [False, True])
    s.enterInitializationMode()
    s.exitInitializationMode()
    with pytest.raises(FMICallException):
        s.doStep(0.0, H)
    s.terminate()
    s.freeInstance()
