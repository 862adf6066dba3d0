"""Ligament force law and path geometry: values by hand, wrap geometry, the wrap-sphere refusal."""

import math
import re

import numpy as np
import pytest

from knee_fmu import ModelValidationError, default_model_path, load_model
from knee_fmu.mechanics.ligaments import blankevoort_energy, blankevoort_force, sphere_wrap
from knee_fmu.model.bundle_paths import reference_pose
from knee_fmu.solve.elements import bundle_lengths, potential_energy, wrap_clearance

K = 2000.0      # [N per unit strain]
E_T = 0.03      # transition strain


def test_zero_when_slack():
    assert [blankevoort_force(e, K, E_T) for e in (-0.2, -1e-9, 0.0)] == [0.0, 0.0, 0.0]


def test_toe_region_value():
    # F = k e^2 / (2 e_t) = 2000 * 0.0001 / 0.06 = 3.333 N at 1% strain
    assert blankevoort_force(0.01, K, E_T) == pytest.approx(10.0 / 3.0, rel=1e-12)


def test_value_at_the_transition_strain():
    # both branches give k e_t / 2 = 30 N at e = e_t
    assert blankevoort_force(E_T, K, E_T) == pytest.approx(30.0, rel=1e-12)
    assert blankevoort_force(math.nextafter(E_T, 0.0), K, E_T) == pytest.approx(30.0, rel=1e-12)


def test_linear_region_value():
    # F = k (e - e_t/2) = 2000 * (0.05 - 0.015) = 70 N
    assert blankevoort_force(0.05, K, E_T) == pytest.approx(70.0, rel=1e-12)


def test_force_and_slope_continuous_at_transition():
    h = 1e-9
    below = [blankevoort_force(E_T - h, K, E_T), blankevoort_force(E_T - 2 * h, K, E_T)]
    above = [blankevoort_force(E_T + h, K, E_T), blankevoort_force(E_T + 2 * h, K, E_T)]
    assert below[0] == pytest.approx(0.5 * K * E_T, rel=1e-6)
    assert above[0] == pytest.approx(0.5 * K * E_T, rel=1e-6)
    assert (below[0] - below[1]) / h == pytest.approx(K, rel=1e-4)
    assert (above[1] - above[0]) / h == pytest.approx(K, rel=1e-4)
    # and the slope is zero where the bundle goes slack
    assert blankevoort_force(1e-6, K, E_T) / 1e-6 == pytest.approx(0.0, abs=0.1)


def test_energy_derivative_is_force():
    L0 = 0.04
    h = 1e-7
    for e in np.linspace(-0.01, 0.08, 19):
        dV = (blankevoort_energy(e + h, K, E_T, L0) - blankevoort_energy(e - h, K, E_T, L0)) / (2 * h) / L0
        assert dV == pytest.approx(blankevoort_force(e, K, E_T), abs=1e-4)


def test_slope_is_the_complex_step_of_the_law():
    from knee_fmu.mechanics.ligaments import tension_slope
    from tests.oracle import complex_oracle as oracle

    for e in (0.02, 0.05, 0.2):
        cs = np.imag(oracle.blankevoort_force(e + 1e-20j, K, E_T)) / 1e-20
        assert tension_slope(e, K, E_T) == pytest.approx(cs, rel=1e-12)
        assert blankevoort_force(e, K, E_T) == pytest.approx(np.real(oracle.blankevoort_force(e + 0j, K, E_T)), rel=1e-15)
    assert tension_slope(0.02, K, E_T) == pytest.approx(K * 0.02 / E_T, rel=1e-12)


def _c(*x):
    return tuple(float(v) for v in x)


def test_sphere_wrap_clear_path_is_straight():
    wraps, _, _, _ = sphere_wrap(_c(0.0, 0.05, 0.02), _c(0.0, -0.05, 0.02), _c(0, 0, 0), 0.01)
    assert not wraps


def test_sphere_wrap_around_sphere_analytic():
    # points at distance d, 160 deg apart: 2 sqrt(d^2 - r^2) + r (angle - 2 acos(r/d))
    r, d, angle = 0.01, 0.03, np.radians(160.0)
    a = _c(0.0, d, 0.0)
    b = _c(d * np.sin(angle), d * np.cos(angle), 0.0)
    wraps, L, ta, tb = sphere_wrap(a, b, _c(0, 0, 0), r)
    assert wraps
    expected = 2 * np.sqrt(d * d - r * r) + r * (angle - 2 * np.arccos(r / d))
    assert L.real == pytest.approx(expected, rel=1e-12)
    ta, tb = np.real(ta), np.real(tb)
    # tangent points lie on the sphere and the segments are tangent to it
    assert np.linalg.norm(ta) == pytest.approx(r) and np.linalg.norm(tb) == pytest.approx(r)
    assert np.dot(ta, np.real(a) - ta) == pytest.approx(0.0, abs=1e-15)
    assert np.dot(tb, np.real(b) - tb) == pytest.approx(0.0, abs=1e-15)


def test_sphere_wrap_end_inside_the_sphere_is_straight():
    # the end a lies inside: no tangent exists; the sphere is ignored (documented in sphere_wrap)
    wraps, _, ta, tb = sphere_wrap(_c(0.0, 0.005, 0.0), _c(0.0, -0.03, 0.0), _c(0, 0, 0), 0.01)
    assert not wraps


def test_wrapped_bundle_length_exceeds_straight_near_extension(model):
    """Near extension the superficial MCL bundles wrap the epicondyle sphere and are longer than the chord."""
    q = np.array([np.radians(5.0), 0.0, 0.01, 0.0, 0.0002, 0.0, -0.38])
    wrapped = bundle_lengths(model, q)
    import dataclasses

    straight = bundle_lengths(dataclasses.replace(model, lig_wrap=np.full(len(model.lig_wrap), -1)), q)
    wraps = np.nonzero(wrapped > straight + 1e-9)[0]
    assert {model.ligament_names[i] for i in wraps} <= {"aMCL", "iMCL", "pCM"} and len(wraps) > 0
    assert np.all(wrapped >= straight - 1e-15)


def test_loader_refuses_a_bundle_end_inside_its_wrap_sphere(tmp_path, model):
    text = default_model_path().read_text()
    big = 0.0436
    text, n = re.subn(r"(?m)^radius = [0-9.eE+-]+$", f"radius = {big!r}", text, count=1)   # the wrap sphere's radius
    assert n == 1
    path = tmp_path / "big_sphere.toml"
    path.write_text(text)
    with pytest.raises(ModelValidationError) as err:
        load_model(path)
    msg = str(err.value)
    assert "big_sphere.toml" in msg and "reference pose" in msg and "radius 43.6 mm" in msg
    # every wrapped bundle with an end inside the sphere is named (the clearance says which)
    import dataclasses

    inside = wrap_clearance(dataclasses.replace(model, wrap_radius=np.array([big])), reference_pose(model)) <= 0.0
    named = {n for i, n in enumerate(model.ligament_names) if inside[i].any()}
    assert named and all(f"ligament.{n}." in msg for n in named)


def test_default_model_ends_lie_outside_the_sphere(model):
    gap = wrap_clearance(model, reference_pose(model))
    wrapped = model.lig_wrap >= 0
    assert np.all(gap[wrapped] > 0.0) and np.all(np.isnan(gap[~wrapped]))


def test_generalized_forces_are_minus_energy_gradient(model, unloaded_30):
    """Ligament generalized forces equal -dV/dq (conservative springs): contact and vastii switched off."""
    import dataclasses

    from knee_fmu.solve.equilibrium import residual

    lig_only = dataclasses.replace(model, cartilage_stiffness=0.0)
    q = unloaded_30.q
    r = residual(lig_only, q, 0.0)
    h = 1e-7
    for j in range(1, 7):
        dq = np.zeros(7)
        dq[j] = h
        dV = (potential_energy(model, q + dq) - potential_energy(model, q - dq)) / (2 * h)
        assert r[j - 1] == pytest.approx(-dV, rel=1e-5, abs=1e-4)
