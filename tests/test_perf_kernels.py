"""The closed-form small kernels the SITL speed work introduced, against NumPy's LAPACK oracles."""

from __future__ import annotations

import itertools

import jax
import numpy as np
import pytest

import mauv  # noqa: F401  (float64)
from mauv.control import mixer
from mauv.estimation.attitude import ldl_pivots, ldl_solve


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


@pytest.mark.parametrize("k", [2, 3])
def test_adjugate_is_det_times_inverse(k):
    m = np.random.default_rng(k).normal(size=(50, k, k))
    det, adj = (np.asarray(x) for x in mixer._adjugate(m))
    np.testing.assert_allclose(det, np.linalg.det(m), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(adj @ m, det[:, None, None] * np.eye(k), atol=1e-12)


def test_pinv_table_equals_pinv_of_each_pattern(r1_params):
    tp = jax.tree_util.tree_map(np.asarray, r1_params.thrusters)
    pinv = mixer._pinv_by_pattern(tp)
    for bits in itertools.product([False, True], repeat=len(tp.spin)):
        reverse = np.array(bits)
        truth = np.linalg.pinv(np.asarray(mixer.axis_allocation(tp, reverse)))
        np.testing.assert_allclose(np.asarray(pinv(reverse)), truth, rtol=1e-12, atol=1e-12)
