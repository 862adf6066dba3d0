"""Rigid limb: rotations, static standing load, quadriceps clipping, a whole cycle."""

import numpy as np
import pytest

from knee_fmu.gait import anthropometry, limb, normative

G = normative.GRAVITY


@pytest.fixture(scope="module")
def cycle():
    return normative.load_cycle()


@pytest.fixture(scope="module")
def segments(cycle):
    return anthropometry.leg_segments(70.0, cycle.reference_height, cycle.geometry, cycle.reference_height)


def standing_cycle(cycle):
    """All angles and translations constant (zero), no ground reaction."""
    from dataclasses import replace
    periodic = {c: np.zeros(21) for c in normative.PERIODIC_CHANNELS}
    periodic["pelvis_ty"] = np.r_[0.9, np.zeros(20)]
    stance = {c: np.zeros(3) for c in normative.STANCE_CHANNELS}
    return replace(cycle, periodic=periodic, stance=stance, stride={})


def test_zxy_round_trip():
    z, x, y = 0.3, -0.4, 1.1
    assert limb.zxy_angles(limb.zxy_matrix(z, x, y)) == pytest.approx((z, x, y))


def test_knee_flexion_moves_ankle_posteriorly():
    R = limb.knee_rotation(np.radians(60), 0.0, 0.0)
    ankle = R @ np.array([0.0, -0.4, 0.0])
    assert ankle[0] < -0.3   # x anterior: a flexed shank points backwards


def test_static_standing_zero_grf_load_is_shank_foot_weight(cycle, segments):
    out = limb.gait_outputs(standing_cycle(cycle), segments, 0.3)
    m = segments.shank.mass + segments.foot.mass                       # [kg]
    assert out.tibia_force == pytest.approx([0.0, -m * G, 0.0], abs=1e-6)  # [N], tibia frame
    # moment about the knee: only the foot COM lies off the shank axis (x, z)
    r = segments.geometry.ankle_in_tibia + segments.foot.com
    expected = np.cross(r, [0.0, -segments.foot.mass * G, 0.0]) \
        + np.cross(segments.shank.com, [0.0, -segments.shank.mass * G, 0.0])
    assert out.tibia_moment == pytest.approx(expected, abs=1e-6)      # [N.m]


def test_grf_under_the_knee_adds_directly(cycle, segments):
    """A vertical GRF through the knee changes the force, not the moment."""
    still = standing_cycle(cycle)
    def pose_at(t):
        return limb.segment_poses(segments.geometry,
                                               normative.evaluate(still, t, 70.0, segments.height).q, np.zeros(5))
    pose, shank, foot = limb.shank_foot_motion(pose_at, segments, 0.1)
    F0, M0 = limb.tibia_external_load(segments, pose, shank, foot)
    grf = np.array([0.0, 700.0, 0.0])
    cop = pose.p_knee - np.array([0.0, 0.5, 0.0])
    F1, M1 = limb.tibia_external_load(segments, pose, shank, foot, grf, cop)
    assert F1 - F0 == pytest.approx(pose.R_tibia.T @ grf)
    assert M1 == pytest.approx(M0, abs=1e-9)


def test_quadriceps_force_clips_at_zero():
    assert limb.quadriceps_force(45.0, 0.045) == pytest.approx((1000.0, 0.0))   # [N], [N.m]
    assert limb.quadriceps_force(-20.0, 0.045) == pytest.approx((0.0, 20.0))
    with pytest.raises(ValueError, match="extensor_moment_arm"):
        limb.quadriceps_force(10.0, 0.0)


def test_segment_masses_scale_with_body_mass(cycle):
    a = anthropometry.leg_segments(60.0, 1.7, cycle.geometry, cycle.reference_height)
    b = anthropometry.leg_segments(90.0, 1.7, cycle.geometry, cycle.reference_height)
    assert b.shank.mass / a.shank.mass == pytest.approx(1.5)
    assert a.shank.mass == pytest.approx(0.0481 * 60.0)   # de Leva 1996, female
    with pytest.raises(ValueError, match="body_mass"):
        anthropometry.leg_segments(5.0, 1.7, cycle.geometry, cycle.reference_height)


def test_whole_cycle_is_plausible(cycle, segments):
    """Stance: tibia axial load ~1 BW, a knee extensor moment in loading response; swing: small loads."""
    ts = np.linspace(0, cycle.duration, 200, endpoint=False)
    outs = [limb.gait_outputs(cycle, segments, t) for t in ts]
    bw = segments.body_mass * G
    fy = np.array([o.tibia_force[1] for o in outs])
    E = np.array([o.extensor_moment for o in outs])
    stance = np.array([o.in_stance for o in outs])
    assert 0.9 < fy[stance].max() / bw < 1.4
    assert np.abs(fy[~stance]).max() < 0.3 * bw
    early = stance & (ts < 0.25 * cycle.duration)
    assert E[early].max() > 0.1 * segments.body_mass          # [N.m], > 0.1 N.m/kg
    assert np.all(np.isfinite([o.quadriceps_force for o in outs]))


def test_fast_evaluator_matches_gait_outputs(cycle, segments):
    """LimbEvaluator (the FMU's path) reproduces gait_outputs, with and without knee secondary motion."""
    ev = limb.LimbEvaluator(cycle, segments)
    rng = np.random.default_rng(1)
    for t in np.linspace(0.0, 2.0 * cycle.duration, 97):
        sec = rng.normal(size=5) * [0.05, 0.1, 0.003, 0.003, 0.003] * (t > 0.3)
        arm = 0.03 + 0.02 * rng.random()
        ref = limb.gait_outputs(cycle, segments, t, sec, arm)
        vec, in_stance = ev.evaluate(t, sec, arm)
        expected = np.r_[ref.femur_position, ref.femur_rotation, ref.knee_flexion, ref.quadriceps_force,
                         ref.tibia_force, ref.tibia_moment, ref.unbalanced_flexor_moment,
                         ref.extensor_moment, ref.phase, ref.grf]
        assert in_stance == ref.in_stance
        # central differences over 1 ms amplify rounding: agreement to ~1e-8 of max(1, |value|)
        assert np.all(np.abs(vec - expected) <= 1e-7 * np.maximum(1.0, np.abs(expected))), t
    with pytest.raises(ValueError, match="extensor_moment_arm"):
        ev.evaluate(0.1, None, 0.0)
