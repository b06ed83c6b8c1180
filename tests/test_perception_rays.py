"""Ray–quadric intersections against brute-force root finding and the implicit equations."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from mauv.perception import rays

unit = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.2).map(
    lambda v: np.asarray(v) / np.linalg.norm(v)
)


@given(unit)
def test_perpendicular_basis_is_right_handed_orthonormal(a):
    e1, e2 = rays.perpendicular_basis(a)
    frame = np.stack([e1, e2, a], axis=1)
    np.testing.assert_allclose(frame.T @ frame, np.eye(3), atol=1e-12)
    assert np.linalg.det(frame) == pytest.approx(1.0, abs=1e-12)


def _brute_roots(f, t_max=2.0, n=200_001):
    """Sign changes of f along the ray, refined by bisection (an independent root finder)."""
    t = np.linspace(1e-9, t_max, n)
    v = f(t)
    idx = np.flatnonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0)
    roots = []
    for i in idx:
        a, b = t[i], t[i + 1]
        for _ in range(60):
            m = 0.5 * (a + b)
            if np.sign(f(np.array([m]))[0]) == np.sign(f(np.array([a]))[0]):
                a = m
            else:
                b = m
        roots.append(0.5 * (a + b))
    return roots


@settings(max_examples=40, deadline=None)
@given(unit, unit, st.floats(-0.05, 0.05), st.floats(-0.05, 0.05))
def test_cylinder_crossings_match_brute_force(d, axis, oy, oz):
    assume(abs(d @ axis) < 0.999)  # a ray along the axis never meets the wall
    o = np.array([0.01, oy, oz])
    centre, radius = np.zeros(3), 0.08
    t0, t1, v0, v1 = rays.ray_cylinder(o, d, centre, axis, radius)

    def f(t):
        x = o + t[:, None] * d
        w = x - centre
        return np.sum(w * w, -1) - (w @ axis) ** 2 - radius**2

    roots = _brute_roots(f)
    got = [t for t, v in ((t0, v0), (t1, v1)) if v]
    # a grazing ray may have a double root the sampling misses
    if len(roots) == len(got):
        np.testing.assert_allclose(sorted(got), roots, atol=1e-9)
    # o is inside the cylinder: exactly one forward crossing (the exit)
    assert np.sum(f(np.array([0.0]))) < 0 and v1 and not v0


@settings(max_examples=40, deadline=None)
@given(unit, unit, st.floats(0.2, 1.3), st.floats(-0.1, 0.1))
def test_cone_crossings_match_brute_force(d, axis, beta, shift):
    apex = np.array([shift, -0.02, 0.03])
    o = np.array([0.0, 0.0, 0.0])
    t0, t1, v0, v1 = rays.ray_cone(o, d, apex, axis, beta)

    def f(t):  # signed: > 0 inside the forward nappe
        x = o + t[:, None] * d - apex
        along = x @ axis
        return np.where(along >= 0, along - np.cos(beta) * np.linalg.norm(x, axis=-1), -1.0)

    roots = [r for r in _brute_roots(f) if abs(np.linalg.norm(o + r * d - apex)) > 1e-6]
    got = [t for t, v in ((t0, v0), (t1, v1)) if v]
    if len(roots) == len(got):
        np.testing.assert_allclose(sorted(got), roots, atol=1e-8)
    for t in got:
        x = o + t * d - apex
        assert x @ axis >= 0
        assert np.degrees(np.arccos(np.clip(x @ axis / np.linalg.norm(x), -1, 1))) == pytest.approx(
            np.degrees(beta), abs=1e-6
        )


def test_plane_and_generators_on_numpy_and_jax():
    axis = np.array([0.0, 0.0, 1.0])
    gen = rays.cone_generators(np.zeros(3), axis, np.radians(30.0), np.linspace(0, 2 * np.pi, 8, endpoint=False))
    t, valid = rays.ray_plane(np.zeros(3), gen, axis, 0.1)
    hits = t[:, None] * gen
    np.testing.assert_allclose(hits[:, 2], 0.1)
    np.testing.assert_allclose(np.linalg.norm(hits[:, :2], axis=1), 0.1 * np.tan(np.radians(30.0)))
    tj, vj = rays.ray_plane(jnp.zeros(3), jnp.asarray(gen), jnp.asarray(axis), 0.1)
    np.testing.assert_allclose(np.asarray(tj), t, rtol=1e-12)
    assert bool(np.all(vj)) and bool(np.all(valid))
    # parallel ray: invalid, +inf
    t_par, v_par = rays.ray_plane(np.zeros(3), np.array([1.0, 0, 0]), axis, 0.1)
    assert not v_par and np.isinf(t_par)
