"""Normative cycle: series evaluation, periodicity, loading, fit to the reference trial."""

from pathlib import Path

import numpy as np
import pytest

from knee_fmu.core.constants import GRAVITY
from knee_fmu.gait import normative

REF = Path(__file__).resolve().parents[2] / ".." / "shared" / "reference"
needs_ref = pytest.mark.skipif(not (REF / "overground_17_ik.mot").is_file(),
                               reason="../shared/reference (OpenSim-JAM walking trial) is not present")


@pytest.fixture(scope="module")
def cycle():
    return normative.load_cycle()


def test_fourier_derivative_matches_finite_difference():
    rng = np.random.default_rng(0)
    coef = rng.normal(size=21)
    p, d = 0.37, 1e-6
    fd1 = (normative.fourier_eval(coef, p + d) - normative.fourier_eval(coef, p - d)) / (2 * d)
    assert normative.fourier_eval(coef, p, 1) == pytest.approx(fd1, rel=1e-6)
    d = 1e-4
    fd2 = (normative.fourier_eval(coef, p + d) - 2 * normative.fourier_eval(coef, p)
           + normative.fourier_eval(coef, p - d)) / d ** 2
    assert normative.fourier_eval(coef, p, 2) == pytest.approx(fd2, rel=1e-5)


def test_fourier_fit_recovers_coefficients():
    p = np.linspace(0, 1, 200, endpoint=False)
    coef = np.array([0.3, 1.0, 0.0, -0.5, 0.2, 0.0, 0.1])
    fit, _ = normative.fourier_fit(p, normative.fourier_eval(coef, p), 3)
    assert fit == pytest.approx(coef, abs=1e-12)


def test_reconstruction_is_periodic(cycle):
    T = cycle.duration
    a = normative.evaluate(cycle, 0.0, 70.0, cycle.reference_height)
    b = normative.evaluate(cycle, T, 70.0, cycle.reference_height)
    for c in normative.ANGLE_CHANNELS + ("pelvis_ty",):
        assert b.q[c] == pytest.approx(a.q[c], abs=1e-9), c
        assert b.qd[c] == pytest.approx(a.qd[c], abs=1e-6), c
    # forward progression: one stride per cycle
    assert b.q["pelvis_tx"] - a.q["pelvis_tx"] == pytest.approx(cycle.stride["pelvis_tx"], rel=1e-9)


def test_evaluate_derivatives_match_finite_difference(cycle):
    t, d = 0.3, 1e-5
    s = normative.evaluate(cycle, t, 70.0, 1.7)
    sp, sm = (normative.evaluate(cycle, t + e, 70.0, 1.7) for e in (d, -d))
    for c in normative.PERIODIC_CHANNELS:
        assert s.qd[c] == pytest.approx((sp.q[c] - sm.q[c]) / (2 * d), rel=1e-4, abs=1e-6), c


def test_cycle_shape(cycle):
    """Walking facts: stance ~60-67 %, swing knee flexion ~60 deg, vertical GRF ~1.1-1.3 BW peaks, none in swing."""
    assert 0.55 < cycle.stance_fraction < 0.70
    bm = 70.0
    ts = np.linspace(0, cycle.duration, 400, endpoint=False)
    smp = [normative.evaluate(cycle, t, bm, cycle.reference_height) for t in ts]
    flex = np.degrees([s.q["knee_flexion"] for s in smp])
    fy = np.array([s.grf[1] for s in smp]) / (bm * GRAVITY)
    assert 55 < flex.max() < 70
    assert 1.0 < fy.max() < 1.4
    swing = np.array([not s.in_stance for s in smp])
    assert np.all(fy[swing] == 0.0)


def test_load_cycle_reports_missing_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[cycle]\nduration = 1.0\n")
    with pytest.raises(normative.GaitDataError, match="missing key"):
        normative.load_cycle(p)


def test_invalid_cycle_names_the_field(cycle):
    from dataclasses import replace
    with pytest.raises(normative.GaitDataError, match="stance_fraction"):
        replace(cycle, stance_fraction=1.5)


def test_read_mot_converts_degrees(tmp_path):
    p = tmp_path / "k.mot"
    p.write_text("Coordinates\nversion=1\ninDegrees=yes\nendheader\n"
                 "time\tknee_flex_r\tpelvis_tx\n0.0\t90.0\t1.5\n0.1\t45.0\t1.6\n")
    t = normative.read_mot(p)
    assert t["knee_flex_r"] == pytest.approx([np.pi / 2, np.pi / 4])
    assert t["pelvis_tx"] == pytest.approx([1.5, 1.6])


def test_kinematics_channels_lists_accepted_names():
    with pytest.raises(normative.GaitDataError, match="pelvis_tilt.*accepted names"):
        normative.kinematics_channels({"time": np.zeros(2)})


@needs_ref
def test_fit_matches_reference_trial(cycle):
    ik = normative.read_mot(REF / "overground_17_ik.mot")
    ch = normative.kinematics_channels(ik)
    t0 = 1.263  # right heel strike in the trial (models/normative_gait.toml header)
    m = (ik["time"] >= t0) & (ik["time"] <= t0 + cycle.duration)
    fit = np.array([normative.evaluate(cycle, t - t0, 1.0, cycle.reference_height).q["knee_flexion"]
                    for t in ik["time"][m]])
    assert np.degrees(np.sqrt(np.mean((fit - ch["knee_flexion"][m]) ** 2))) < 1.5
    assert cycle.duration == pytest.approx(1.0475, abs=0.01)   # left-foot strike-to-strike period


@needs_ref
def test_user_mot_files_give_the_same_cycle(cycle):
    user = normative.cycle_from_mot(REF / "overground_17_ik.mot", REF / "overground_17_grf.mot",
                                    cycle.geometry, cycle.reference_height)
    assert user.duration == pytest.approx(cycle.duration, abs=1e-6)
    a = normative.evaluate(user, 0.2, 70.0, 1.7)
    b = normative.evaluate(cycle, 0.2, 70.0, 1.7)
    assert a.q["knee_flexion"] == pytest.approx(b.q["knee_flexion"], abs=1e-6)
    assert a.grf == pytest.approx(b.grf, rel=1e-6)
