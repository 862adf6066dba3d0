"""knee_fmu.interop.opensim_files: round trips, STOFileAdapter headers, and one error naming file, line or column."""

import numpy as np
import pytest

from knee_fmu.core.errors import KneeFmuError
from knee_fmu.gait.opensim import read_mot
from knee_fmu.interop.opensim_files import OpenSimFileError, read_table, rotational_columns, write_table

from .conftest import SHARED

HEADER_V3 = "version=3\nnRows 3\nnColumns  3\ninDegrees=yes\nendheader\n"


def _write(tmp_path, text, name="t.mot"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("version", [1, 3])
def test_round_trip(tmp_path, version):
    t = np.linspace(0.0, 1.0, 11)
    cols = {"time": t, "knee_flex_r": 60 * np.sin(t), "knee_tx_r": 1e-3 * t, "ground_force_vy": 700 + t}
    path = write_table(tmp_path / "x.mot", cols, version=version, in_degrees=True, comments=("Units are S.I.",))
    table = read_table(path, required=("knee_flex_r",))
    assert table.labels == list(cols) and table.in_degrees is True
    assert table.header["version"] == str(version) and table.header["nrows"] == "11"
    for n, v in cols.items():
        np.testing.assert_allclose(table.columns[n], v, rtol=1e-9, atol=1e-12)
    lines = path.read_text().splitlines()
    assert "endheader" in lines and lines[lines.index("endheader") + 1].split("\t")[0] == "time"


def test_stofileadapter_v3_header_with_padding(tmp_path):
    # OpenSim 4.x writes "nRows 3" without '=' and pads cells with spaces
    p = _write(tmp_path, HEADER_V3 + "  time\tknee_flex_r\tknee_tx_r\n 0.0\t 10.0\t 0.001\n0.5\t20\t0.002\n1.0\t30\t0.003\n")
    cols = read_mot(p)
    np.testing.assert_allclose(cols["knee_flex_r"], np.radians([10, 20, 30]))   # degrees converted
    np.testing.assert_allclose(cols["knee_tx_r"], [0.001, 0.002, 0.003])      # translations are not


def test_rotational_columns():
    assert rotational_columns(["time", "knee_flex_r", "knee_tx_r", "pelvis_ty", "ground_force_vy",
                               "ground_torque_x", "hip_add_l"]) == ["knee_flex_r", "hip_add_l"]


@pytest.mark.parametrize("rows", [
    "0.0\t10.0\t0.001\n0.5\t20\t0.002\n",             # tabs: numpy's reader
    "0.0   10.0  0.001\n\n0.5 20 0.002\n",               # spaces and a blank line: numpy's reader
    "0.0\t10.0\t0.001\t\n0.5\t\t20\t0.002\n",         # a trailing and a doubled tab: row by row
    "0.0\t10.0\t0.001\n0.5 20 0.002\n",                # tabs on one row, spaces on the next: row by row
])
def test_every_row_layout_reads_the_same_numbers(tmp_path, rows):
    header = "version=1\nnRows=2\nendheader\ntime\tknee_flex_r\tknee_tx_r\n"
    table = read_table(_write(tmp_path, header + rows))
    assert table.columns["knee_flex_r"].tolist() == [10.0, 20.0] and table.columns["knee_tx_r"].tolist() == [0.001, 0.002]
    assert table.columns["time"].tolist() == [0.0, 0.5]


@pytest.mark.parametrize("text, problem, line, column", [
    ("", "file is empty", None, None),
    ("version=1\nnRows=1\ntime\ta\n0\t1\n", "missing end of header", 4, None),
    (HEADER_V3 + "time\ta\tb\n0\t1\t2\n0.5\t1\n", "truncated row", 8, None),
    (HEADER_V3 + "time\ta\tb\n0\t1\t2\n0.5\t1\tx2\n1\t1\t1\n", "non-numeric value 'x2'", 8, "b"),
    (HEADER_V3 + "time\ta\tb\n0\t1\t2\n0.5\t1\t2\n", "nRows=3 but 2 data rows", None, None),
    (HEADER_V3 + "frame\ta\tb\n0\t1\t2\n", "first column must be 'time'", 6, "frame"),
    (HEADER_V3 + "time\ta\tb\n0\t1\t2\n0\t1\t2\n1\t1\t2\n", "time must increase", 8, "time"),
    (HEADER_V3 + "time\ta\tb\n0\t1\tnan\n", "non-finite", 7, "b"),
    (HEADER_V3 + "time\ta\tb\n", "no data rows", 6, None),
])
def test_bad_files_name_file_line_column(tmp_path, text, problem, line, column):
    p = _write(tmp_path, text)
    with pytest.raises(OpenSimFileError) as info:
        read_table(p)
    err = info.value
    assert isinstance(err, KneeFmuError) and str(p) in str(err) and problem in str(err)
    if line is not None:
        assert err.line == line and f"line {line}" in str(err)
    if column is not None:
        assert err.column == column


def test_missing_file_and_missing_required_column(tmp_path):
    with pytest.raises(OpenSimFileError, match="file not found"):
        read_table(tmp_path / "nope.mot")
    p = write_table(tmp_path / "a.sto", {"time": [0.0, 1.0], "a": [1.0, 2.0]})
    with pytest.raises(OpenSimFileError, match="required column missing") as info:
        read_table(p, required=("knee_flex_r",))
    assert info.value.column == "knee_flex_r" and "'knee_flex_r'" in str(info.value)


def test_reads_opensim_reference_trial():
    ik = SHARED / "reference" / "overground_17_ik.mot"
    if not ik.is_file():
        pytest.skip(f"reference trial not available ({ik}; ../shared absent)")
    table = read_table(ik)
    assert table.in_degrees and table.header["version"] == "1" and len(table.time) == int(table.header["nrows"])
    grf = read_table(SHARED / "reference" / "overground_17_grf.mot")
    assert grf.header["version"] == "3" and "ground_force_1_vy" in grf.columns


@pytest.mark.parametrize("version", [1, 3])
def test_opensim_reads_what_we_write(tmp_path, version):
    opensim = pytest.importorskip("opensim", reason="opensim not installed (pip install opensim) - cross-check skipped")
    t = np.linspace(0.0, 0.5, 6)
    path = write_table(tmp_path / "x.sto", {"time": t, "a.b": t * 2, "knee_flex_r": t + 1}, in_degrees=True,
                       version=version, comments=("Units are S.I. units",))
    table = opensim.TimeSeriesTable(str(path))
    assert list(table.getColumnLabels()) == ["a.b", "knee_flex_r"]
    assert table.getNumRows() == 6
    np.testing.assert_allclose(table.getDependentColumn("a.b").to_numpy(), t * 2)
    assert table.getTableMetaDataAsString("inDegrees") == "yes"
