"""Ligament force law and path geometry."""

import numpy as np
import pytest

from knee_fmu.ligaments import blankevoort_energy, blankevoort_force, potential_energy, sphere_wrap

K = 2000.0      # [N per unit strain]
E_T = 0.03      # transition strain


def test_zero_when_slack():
    assert blankevoort_force(np.array([-0.2, -1e-9, 0.0]), K, E_T).tolist() == [0.0, 0.0, 0.0]


def test_toe_region_value():
    # F = k e^2 / (2 e_t) = 2000 * 0.0001 / 0.06 = 3.333 N at 1% strain
    assert blankevoort_force(np.array(0.01), K, E_T) == pytest.approx(10.0 / 3.0, rel=1e-12)


def test_linear_region_value():
    # F = k (e - e_t/2) = 2000 * (0.05 - 0.015) = 70 N
    assert blankevoort_force(np.array(0.05), K, E_T) == pytest.approx(70.0, rel=1e-12)


def test_force_and_slope_continuous_at_transition():
    h = 1e-9
    below = blankevoort_force(np.array([E_T - h, E_T - 2 * h]), K, E_T)
    above = blankevoort_force(np.array([E_T + h, E_T + 2 * h]), K, E_T)
    assert below[0] == pytest.approx(0.5 * K * E_T, rel=1e-6)
    assert above[0] == pytest.approx(0.5 * K * E_T, rel=1e-6)
    assert (below[0] - below[1]) / h == pytest.approx(K, rel=1e-4)
    assert (above[1] - above[0]) / h == pytest.approx(K, rel=1e-4)


def test_energy_derivative_is_force():
    e = np.linspace(-0.01, 0.08, 19)
    L0 = 0.04
    h = 1e-7
    dV = (blankevoort_energy(e + h, K, E_T, L0) - blankevoort_energy(e - h, K, E_T, L0)) / (2 * h) / L0
    np.testing.assert_allclose(dV, blankevoort_force(e, K, E_T), atol=1e-4)


def test_complex_step_gives_exact_slope():
    e = 0.02 + 1e-20j
    assert np.imag(blankevoort_force(e, K, E_T)) / 1e-20 == pytest.approx(K * 0.02 / E_T, rel=1e-12)


def test_sphere_wrap_clear_path_is_straight():
    a, b = np.array([[0.0, 0.05, 0.02]]), np.array([[0.0, -0.05, 0.02]])
    L, ta, tb = sphere_wrap(a, b, np.zeros(3), np.array([0.01]))
    assert L[0] == pytest.approx(0.1)
    np.testing.assert_allclose(ta, b)


def test_sphere_wrap_around_sphere_analytic():
    # points at distance d, 160 deg apart: 2 sqrt(d^2 - r^2) + r (angle - 2 acos(r/d))
    r, d, angle = 0.01, 0.03, np.radians(160.0)
    a = np.array([[0.0, d, 0.0]])
    b = np.array([[d * np.sin(angle), d * np.cos(angle), 0.0]])
    L, ta, tb = sphere_wrap(a, b, np.zeros(3), np.array([r]))
    expected = 2 * np.sqrt(d * d - r * r) + r * (angle - 2 * np.arccos(r / d))
    assert L[0] == pytest.approx(expected, rel=1e-12)
    # tangent points lie on the sphere and the segments are tangent to it
    assert np.linalg.norm(ta[0]) == pytest.approx(r)
    assert np.dot(ta[0], a[0] - ta[0]) == pytest.approx(0.0, abs=1e-15)


def test_generalized_forces_are_minus_energy_gradient(model, unloaded_30):
    """Ligament generalized forces equal -dV/dq (conservative springs)."""
    from knee_fmu.kinematics import kinematics
    from knee_fmu.ligaments import ligament_forces

    q = unloaded_30.q
    Q = np.real(ligament_forces(model, kinematics(model, q)).generalized[0])
    h = 1e-7
    for j in range(1, 7):
        dq = np.zeros(7)
        dq[j] = h
        dV = (potential_energy(model, q + dq) - potential_energy(model, q - dq)) / (2 * h)
        assert Q[j] == pytest.approx(-dV, rel=1e-4, abs=1e-4)
