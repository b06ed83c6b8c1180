"""The closed-form small kernels the SITL speed work introduced, against NumPy's LAPACK oracles."""

from __future__ import annotations

import itertools

import jax
import numpy as np
import pytest

import mauv  # noqa: F401  (float64)
from mauv.control import mixer
from mauv.core import linalg
from mauv.core.linalg import ldl_pivots, ldl_solve


@pytest.mark.parametrize("n", [1, 3, 6, 12])
def test_ldl_solve_matches_lapack(n):
    rng = np.random.default_rng(n)
    a = rng.normal(size=(n, n))
    spd = a @ a.T + n * np.eye(n) * 0.1
    b = rng.normal(size=(n, 7))
    np.testing.assert_allclose(np.asarray(ldl_solve(spd, b)), np.linalg.solve(spd, b), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ldl_solve(spd, b[:, 0])), np.linalg.solve(spd, b[:, 0]), rtol=1e-10, atol=1e-12)
    # the pivots of LDLᵀ multiply to the determinant
    assert np.prod(np.asarray(ldl_pivots(spd))) == pytest.approx(np.linalg.det(spd), rel=1e-10)


@pytest.mark.parametrize("n", [1, 4, 17, 42])
def test_loop_cholesky_solve_and_inverse_match_lapack(n):
    """core.linalg's loop Cholesky / cho_solve / Gauss–Jordan inverse against NumPy's LAPACK, on an
    ill-scaled SPD matrix (variances over 12 decades, as a filter covariance has) and an
    indefinite one (the inverse needs the pivoting)."""
    rng = np.random.default_rng(n)
    a = rng.normal(size=(n, n))
    scale = np.logspace(-6, 0, n)
    spd = scale[:, None] * (a @ a.T + 0.1 * n * np.eye(n)) * scale[None, :]
    b = rng.normal(size=(n, 5))
    low = np.asarray(linalg.cholesky(spd))
    np.testing.assert_allclose(low, np.linalg.cholesky(spd), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(np.asarray(linalg.cho_solve(low, b)), np.linalg.solve(spd, b), rtol=1e-7)
    np.testing.assert_allclose(np.asarray(linalg.cho_solve(low, b[:, 0])), np.linalg.solve(spd, b[:, 0]), rtol=1e-7)
    indefinite = a + np.diag(rng.choice([-1.0, 1.0], n))
    expected = np.linalg.inv(indefinite)
    np.testing.assert_allclose(np.asarray(linalg.inv(indefinite)), expected, rtol=1e-8, atol=1e-10 * np.abs(expected).max())
    if n > 1:
        assert not np.all(np.isfinite(np.asarray(linalg.cholesky(indefinite @ np.diag(np.r_[-1.0, np.ones(n - 1)]) @ indefinite.T))))
        singular = a.copy()
        singular[:, -1] = 0.0  # an exactly zero pivot
        assert not np.all(np.isfinite(np.asarray(linalg.inv(singular))))


def test_batched_loop_linalg_has_no_lapack_call():
    """vmapped, the loop kernels lower to plain HLO: no LAPACK custom call that could split the
    batch over the thread pool and deadlock it (core/linalg.py docstring)."""
    spd = np.broadcast_to(np.eye(6) * 2.0, (16, 6, 6))

    def all_three(m):
        return linalg.cho_solve(linalg.cholesky(m), m[0]), linalg.inv(m)

    text = jax.jit(jax.vmap(all_three)).lower(spd).as_text()
    assert "lapack" not in text and "custom_call" not in text
    assert "lapack" in jax.jit(jax.vmap(jax.numpy.linalg.cholesky)).lower(spd).as_text()


def test_symmetric3_max_eigenvalue_matches_lapack():
    """Smith's closed form against numpy's eigvalsh (LAPACK) on random SPD, indefinite and rank-one
    matrices, a double and a triple eigenvalue, and a position covariance like the perception
    mission's (mm across the pipe, metres along a diagonal axis); vmapped it lowers to plain HLO."""
    rng = np.random.default_rng(3)
    cases = []
    for _ in range(200):
        a = rng.normal(size=(3, 3))
        cases += [a @ a.T, a + a.T]
    v = rng.normal(size=3)
    cases += [np.outer(v, v), np.eye(3) * 2.5, np.diag([1.0, 1.0, 3.0]), np.diag([3.0, 3.0, 1.0]), np.zeros((3, 3))]
    axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    cases.append(9.0 * np.outer(axis, axis) + 1e-6 * (np.eye(3) - np.outer(axis, axis)))
    batch = np.stack(cases)
    batched = jax.jit(jax.vmap(linalg.symmetric3_max_eigenvalue))
    got = np.asarray(batched(batch))
    expected = np.linalg.eigvalsh(batch)[:, -1]
    scale = np.maximum(1.0, np.abs(batch).max(axis=(1, 2)))
    # near a double eigenvalue det(B)/2 → ±1, where arccos keeps only half the digits (≈ √ε)
    np.testing.assert_array_less(np.abs(got - expected), 1e-7 * np.abs(expected) + 1e-12 * scale)
    assert float(linalg.symmetric3_max_eigenvalue(batch[-1])) == pytest.approx(9.0, rel=1e-9)  # unbatched
    text = batched.lower(batch).as_text()
    assert "lapack" not in text and "custom_call" not in text


@pytest.mark.parametrize("k", [2, 3])
def test_adjugate_is_det_times_inverse(k):
    m = np.random.default_rng(k).normal(size=(50, k, k))
    det, adj = (np.asarray(x) for x in mixer._adjugate(m))
    np.testing.assert_allclose(det, np.linalg.det(m), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(adj @ m, det[:, None, None] * np.eye(k), atol=1e-12)


@pytest.mark.parametrize("k, s", [(2, 4), (3, 5), (3, 9)])
def test_slab_vertices_are_the_polytopes_vertices(k, s):
    """The mixer's vertex enumeration against scipy's half-space intersection (Qhull): the same
    vertex set of {lower ≤ M z ≤ upper} for random bounded polytopes around the origin."""
    from scipy.spatial import HalfspaceIntersection

    rng = np.random.default_rng(10 * k + s)
    for _ in range(20):
        m = rng.normal(size=(s, k))
        m[:k] += 3.0 * np.eye(k)  # k well-conditioned slabs keep the polytope bounded
        lower, upper = -rng.uniform(0.2, 2.0, s), rng.uniform(0.2, 2.0, s)
        z, inside = (np.asarray(x) for x in mixer._slab_vertices(m, lower, upper, 1e-9))
        ours = z[inside]
        halfspaces = np.r_[np.c_[m, -upper], np.c_[-m, lower]]  # A z + b ≤ 0
        truth = HalfspaceIntersection(halfspaces, np.zeros(k)).intersections
        # every true vertex is found, and every vertex found is a true one (duplicates allowed:
        # a degenerate vertex lies on more than k slabs)
        d = np.linalg.norm(ours[:, None, :] - truth[None], axis=-1)
        assert np.all(d.min(axis=0) < 1e-9) and np.all(d.min(axis=1) < 1e-9)
    assert z.shape == (len(list(itertools.combinations(range(s), k))) * 2**k, k)


def test_pinv_table_equals_pinv_of_each_pattern(r1_params):
    tp = jax.tree_util.tree_map(np.asarray, r1_params.thrusters)
    pinv = mixer._pinv_by_pattern(tp)
    for bits in itertools.product([False, True], repeat=len(tp.spin)):
        reverse = np.array(bits)
        truth = np.linalg.pinv(np.asarray(mixer.axis_allocation(tp, reverse)))
        np.testing.assert_allclose(np.asarray(pinv(reverse)), truth, rtol=1e-12, atol=1e-12)
