"""The mesh-resolution tool (tools/mesh_resolution.py): its model copies carry the asked edge and still find their data
files, it refuses what has no edge to set, and a coarser femoral mesh has fewer faces while the knee it models stays
the same knee (contact in both compartments at 30 deg, forces within a few per cent)."""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

from knee_fmu import load_model, solve_equilibrium

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def mr():
    spec = importlib.util.spec_from_file_location("mesh_resolution", ROOT / "tools" / "mesh_resolution.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_copy_sets_the_edge_and_finds_its_data(mr, tmp_path):
    copy = mr.meshed_copy(ROOT / "models" / "surface_knee.toml", 2.0, tmp_path)
    assert re.search(r"^mesh_edge = 0.002\s", copy.read_text(), re.M)
    model = load_model(copy)                       # the tibial height field's .npz is named relative to the copy
    assert model.tibia_surface == "height_field"


def test_coarser_mesh_fewer_faces_same_knee(mr, tmp_path):
    fine, coarse = (load_model(mr.meshed_copy(ROOT / "models" / "planes_knee.toml", e, tmp_path)) for e in (1.2, 2.4))
    assert len(coarse.mesh_faces) < 0.5 * len(fine.mesh_faces)
    a, b = (solve_equilibrium(m, 0.5236, 200.0) for m in (fine, coarse))
    for side in ("medial", "lateral"):
        fa, fb = a.contact[side].force, b.contact[side].force
        assert fa > 50.0 and fb > 50.0 and abs(fb - fa) < 0.05 * fa, (side, fa, fb)


def test_refuses_out_of_range_edge_and_stl_surface(mr, tmp_path):
    with pytest.raises(ValueError, match="outside 0.3-5 mm"):
        mr.meshed_copy(ROOT / "models" / "planes_knee.toml", 10.0, tmp_path)
    stl = tmp_path / "stl_knee.toml"
    stl.write_text((ROOT / "models" / "planes_knee.toml").read_text().replace('source = "parametric"', 'source = "stl"'))
    with pytest.raises(ValueError, match="parametric femoral surface"):
        mr.meshed_copy(stl, 1.7, tmp_path)
    assert mr.main(["--model", str(tmp_path / "none.toml")]) == 2


@pytest.mark.integration   # end to end: the battery and the warm solve at two edges, a Markdown table
def test_cli_prints_the_table():
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "mesh_resolution.py"), "--model", "models/planes_knee.toml",
                        "--edges", "1.7", "2.0", "--repeat", "1"], capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert p.returncode == 0, p.stderr
    rows = [line for line in p.stdout.splitlines() if line.startswith("| 1.7 ") or line.startswith("| 2 ")]
    assert len(rows) == 2, p.stdout
    assert int(rows[0].split("|")[2]) > int(rows[1].split("|")[2])          # faces fall with the edge
