"""Ligament bundles: the Blankevoort force law on straight or sphere-wrapped paths.

Strain e = L / L0 - 1, stiffness k (N per unit strain), transition strain e_t (Blankevoort et
al. 1991, as in the seed and OpenSim-JAM). Force and slope are continuous at e = e_t. No damping.
The laws branch on the real part only, so they are exact under the complex step.
"""

from __future__ import annotations

import cmath

from ..core.jit import njit
from .kinematics import body_point
from .vector import acos_clipped, add, dot, norm, scale, sub


@njit
def blankevoort_force(strain, stiffness, transition_strain):
    """Bundle tension (N) at strain e (float or complex)."""
    if strain.real <= 0.0:
        # slack: a bundle carries no compression
        return 0.0 * strain
    if strain.real < transition_strain:
        # toe region F = k e^2 / (2 e_t): collagen fibres straighten and are recruited
        return 0.5 * stiffness / transition_strain * strain * strain
    # linear region F = k (e - e_t / 2): all fibres taut
    return stiffness * (strain - 0.5 * transition_strain)


@njit
def blankevoort_energy(strain, stiffness, transition_strain, slack_length):
    """Strain energy (J) of a bundle: the integral of F dL, dL = L0 de."""
    if strain.real <= 0.0:
        return 0.0 * strain
    if strain.real < transition_strain:
        return slack_length * stiffness * strain * strain * strain / (6.0 * transition_strain)
    at_t = stiffness * transition_strain * transition_strain / 6.0
    return slack_length * (at_t + stiffness * (0.5 * (strain * strain - transition_strain * transition_strain)
                                               - 0.5 * transition_strain * (strain - transition_strain)))


@njit
def sphere_wrap(a, c, centre, radius):
    """Shortest path from a to c (3-tuples, complex) around a sphere (centre 3-tuple, radius m).

    Returns (wraps, length, tangent point seen from a, tangent point seen from c). The path wraps
    when the straight segment would cut the sphere; otherwise (wraps False) the caller keeps the
    straight segment. An end inside or on the sphere has no tangent: the sphere is then ignored
    and the path taken straight (the loader refuses such an end at the reference pose).
    """
    ra, rc = sub(a, centre), sub(c, centre)
    da, dc = norm(ra), norm(rc)
    if da.real <= radius or dc.real <= radius:
        return False, 0j, a, c
    ua, uc = scale(ra, 1.0 / da), scale(rc, 1.0 / dc)
    cos_ac = dot(ua, uc)
    alpha_a, alpha_c = cmath.acos(radius / da), cmath.acos(radius / dc)
    arc = acos_clipped(cos_ac) - alpha_a - alpha_c
    if arc.real <= 0.0:
        return False, 0j, a, c
    length = cmath.sqrt(da * da - radius * radius) + cmath.sqrt(dc * dc - radius * radius) + radius * arc
    # in-plane unit vectors: from a's direction towards c's and back
    wa = sub(uc, scale(ua, cos_ac))
    wa = scale(wa, 1.0 / norm(wa))
    wc = sub(ua, scale(uc, cos_ac))
    wc = scale(wc, 1.0 / norm(wc))
    next_a = add(centre, scale(add(scale(ua, cmath.cos(alpha_a)), scale(wa, cmath.sin(alpha_a))), radius))
    next_c = add(centre, scale(add(scale(uc, cmath.cos(alpha_c)), scale(wc, cmath.sin(alpha_c))), radius))
    return True, length, next_a, next_c


@njit
def bundle_path(ps, origin_body, origin, insertion_body, insertion, wrap, centre, radius):
    """Ends a, c (femur frame), path length (m) and the path points next to a and to c of one bundle.

    origin, insertion: 3-tuples in their body frames; wrap: True if the bundle wraps the sphere
    (centre 3-tuple femur frame, radius m).
    """
    a = body_point(ps, origin_body, origin)
    c = body_point(ps, insertion_body, insertion)
    length = norm(sub(c, a))
    if wrap:
        wraps, wrapped, next_a, next_c = sphere_wrap(a, c, centre, radius)
        if wraps:
            return a, c, wrapped, next_a, next_c
    return a, c, length, c, a


@njit
def pull_direction(end, toward):
    """Unit vector along which a bundle pulls its end: towards the next point of its path."""
    d = sub(toward, end)
    return scale(d, 1.0 / norm(d))


@njit
def bundle_energy(length, slack_length, stiffness, transition_strain):
    """Strain energy (J) of a bundle of path length L (m)."""
    return blankevoort_energy(length / slack_length - 1.0, stiffness, transition_strain, slack_length)


@njit
def wrap_clearance(ps, origin_body, origin, insertion_body, insertion, centre, radius):
    """Distance (m) of each end of a bundle from its wrap sphere's surface (negative: inside)."""
    a = body_point(ps, origin_body, origin)
    c = body_point(ps, insertion_body, insertion)
    return (norm(sub(a, centre)).real - radius, norm(sub(c, centre)).real - radius)
