"""The conforming tibial surface with meniscal rims (models/surface_rims_knee.toml, docs/gait_restraint.md section 4).

On the height field alone (surface_knee.toml) the knee's IE stiffness at full extension does not rise with compression;
with the rims it does, because a compressed condyle that rotates climbs a rim. The reference gait cycle, at whose
push-off surface_knee.toml folds, completes with this model and no discarded step."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from knee_fmu import load_model

ROOT = Path(__file__).resolve().parents[1]
SURFACE_RIMS = ROOT / "models" / "surface_rims_knee.toml"


def _restraint_curves():
    spec = importlib.util.spec_from_file_location("restraint_curves", ROOT / "tools" / "restraint_curves.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _ie_stiffness(rc, model, compression):
    """IE secant stiffness (N.m/deg) at 0 deg flexion under the compression (N), +/-5 N.m; every point converged."""
    moments, ir, failures, _ = rc.sweep(model, 0.0, compression, "ie", 5.0, points=2)
    assert failures == 0, (compression, ir)
    return rc.secant(moments, ir)


def test_rims_make_the_conforming_surface_stiffen_with_compression(surface_model):
    rc = _restraint_curves()
    surface = surface_model
    rims = load_model(SURFACE_RIMS)
    k_surface = [_ie_stiffness(rc, surface, f) for f in (0.0, 1000.0)]
    k_rims = [_ie_stiffness(rc, rims, f) for f in (0.0, 1000.0, 2000.0)]
    assert abs(k_surface[1] / k_surface[0] - 1.0) < 0.1, k_surface        # the height field alone: no stiffening
    assert k_rims[0] < k_rims[1] < k_rims[2], k_rims                       # with the rims: rises with compression
    assert k_rims[2] > 1.8 * k_rims[0], k_rims                             # measured 0.90 -> 2.05 N.m/deg
    assert k_rims[0] > k_surface[0]


@pytest.mark.integration
def test_reference_cycle_completes_without_a_discarded_step(fmu_build, tmp_path):
    """The normative (reference) cycle with surface_rims_knee.toml: complete, every communication step taken at its
    full size (surface_knee.toml stops at 0.584 s after four halvings)."""
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, str(ROOT / "cosim_examples" / "gait_cycle.py"), "--out", str(out),
                           "--fmu-dir", str(fmu_build[0]), "--knee-model", str(SURFACE_RIMS), "--no-progress"],
                          capture_output=True, text=True, cwd=str(tmp_path), timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["discarded_steps"] == 0, summary["message"]
    assert summary["simulated_s"] >= summary["cycle_s"]
    assert summary["model_contact"] == "cartilage on the tibial height_field" and summary["model_meniscus"] == "rim"
