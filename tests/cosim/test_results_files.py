"""Results OpenSim reads (results.sto, knee_kinematics.mot) and a consistent first row of the coupled run."""

from dataclasses import replace

import numpy as np
import pytest
from cosim_trials import ROOT, built_fmus

from knee_fmu.cosim.results import CosimResult
from knee_fmu.gait.opensim import read_mot
from knee_fmu.interop.opensim_files import read_table
from knee_fmu.report.cosim import JAM_COORDINATES, write_gait_report, write_opensim_results


def fake_result(n=50):
    t = np.linspace(0.0, 0.049, n)
    cols = {"time": t, "Gait.knee.flexion": 0.2 + 0.5 * t, "Gait.gait.in_stance": np.ones(n),
            "Knee.tibia.adduction": 0.01 * np.sin(t), "Knee.tibia.internal_rotation": 0.05 + t,
            "Knee.tibia.anterior": 1e-3 * t, "Knee.tibia.superior": -2e-3 + t * 0, "Knee.tibia.lateral": 5e-4 * t,
            "Knee.contact.medial.force": 600 + t, "Knee.contact.lateral.force": 300 + t,
            "Knee.ligament.aACL.force": 10 * t}
    return CosimResult(columns=cols, steps=n - 1, simulated_s=float(t[-1]))


def test_results_sto_and_kinematics_mot_read_back(tmp_path):
    res = fake_result()
    write_opensim_results(res, tmp_path)
    sto = read_table(tmp_path / "results.sto")
    assert sto.labels == list(res.columns) and sto.in_degrees is False
    assert "S.I. units" in (tmp_path / "results.sto").read_text().split("endheader")[0]
    for k, v in res.columns.items():
        np.testing.assert_allclose(sto.columns[k], v, rtol=1e-9, atol=1e-15)
    mot = read_table(tmp_path / "knee_kinematics.mot")
    assert mot.in_degrees is True
    assert mot.labels == ["time", "knee_flex_r", "knee_add_r", "knee_rot_r", "knee_tx_r", "knee_ty_r", "knee_tz_r"]
    np.testing.assert_allclose(mot.columns["knee_flex_r"], np.degrees(res.columns["Gait.knee.flexion"]), rtol=1e-9)
    np.testing.assert_allclose(mot.columns["knee_tx_r"], res.columns["Knee.tibia.anterior"], rtol=1e-9, atol=1e-15)
    back = read_mot(tmp_path / "knee_kinematics.mot")      # degrees -> radians for the angles only
    for coord, var, fmu, _ in JAM_COORDINATES:
        key = f"{'Gait' if fmu == 'gait' else 'Knee'}.{var}"
        np.testing.assert_allclose(back[coord], res.columns[key], rtol=1e-9, atol=1e-15)


def test_opensim_timeseriestable_reads_both(tmp_path):
    opensim = pytest.importorskip("opensim", reason="opensim not installed (pip install opensim): OpenSim read skipped")
    res = fake_result()
    write_opensim_results(res, tmp_path)
    sto = opensim.TimeSeriesTable(str(tmp_path / "results.sto"))
    assert list(sto.getColumnLabels()) == list(res.columns)[1:] and sto.getNumRows() == len(res.columns["time"])
    np.testing.assert_allclose(np.asarray(sto.getIndependentColumn()), res.columns["time"], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(sto.getDependentColumn("Knee.contact.medial.force").to_numpy(),
                               res.columns["Knee.contact.medial.force"], rtol=1e-9)
    mot = opensim.TimeSeriesTable(str(tmp_path / "knee_kinematics.mot"))
    assert mot.getTableMetaDataAsString("inDegrees") == "yes"
    np.testing.assert_allclose(mot.getDependentColumn("knee_rot_r").to_numpy(),
                               np.degrees(res.columns["Knee.tibia.internal_rotation"]), rtol=1e-9)


# ---------------------------------------------------------------- the two real FMUs

@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    from knee_fmu import cosim

    dist = built_fmus(tmp_path_factory)
    desc = cosim.load_system(ROOT / "cosim_examples" / "gait_system.toml", stop_time=0.03)
    desc = replace(desc, fmus=tuple(replace(f, path=dist / f.path.name) for f in desc.fmus))
    res = cosim.run_system(desc, progress=False)
    assert res.completed, res.message
    return res


@pytest.mark.integration
def test_first_row_is_an_equilibrium_of_the_coupled_system(short_run):
    res = short_run
    assert res.init_order == ["Gait", "Knee"]
    total = res.array("Knee.contact.medial.force") + res.array("Knee.contact.lateral.force")
    steps = np.abs(np.diff(total))
    # row 0 -> row 1 is an ordinary step of the loading response (about 20-25 N per ms here), not the jump from the
    # zero-load start (244 N before the fix)
    assert steps[0] <= 1.5 * steps[1:].max(), (steps[0], steps[1:].max())
    # at t = 0 the knee balances the load the gait FMU puts on the tibia
    for a in "xyz":
        load, reaction = res.array(f"Gait.tibia.load.force.{a}")[0], res.array(f"Knee.knee.reaction.force.{a}")[0]
        assert abs(load + reaction) <= 1e-3 * max(1.0, abs(load)), (a, load, reaction)


@pytest.mark.integration
def test_gait_report_files_load(short_run, tmp_path):
    write_gait_report(short_run, tmp_path, 77.5)
    sto = read_table(tmp_path / "results.sto")
    assert sto.labels == list(short_run.columns)
    np.testing.assert_allclose(sto.columns["Knee.contact.medial.force"], short_run.array("Knee.contact.medial.force"),
                               rtol=1e-9)
    mot = read_table(tmp_path / "knee_kinematics.mot")
    np.testing.assert_allclose(mot.columns["knee_flex_r"], np.degrees(short_run.array("Gait.knee.flexion")), rtol=1e-9)
    try:
        import opensim
    except ImportError:
        return   # reading with OpenSim: test_opensim_timeseriestable_reads_both (skipped with its reason)
    table = opensim.TimeSeriesTable(str(tmp_path / "results.sto"))
    assert table.getNumColumns() == len(short_run.columns) - 1
    assert opensim.TimeSeriesTable(str(tmp_path / "knee_kinematics.mot")).getNumColumns() == 6
