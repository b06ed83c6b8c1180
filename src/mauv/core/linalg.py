"""Small dense linear algebra in plain XLA operations (no LAPACK custom calls).

Why not ``jnp.linalg``: on the CPU backend ``jnp.linalg.cholesky`` / ``solve`` / ``inv`` are
LAPACK custom calls (``lapack_dpotrf_ffi``, ``lapack_dgetrf_ffi`` …). Batched by ``vmap`` they
split the batch over XLA's intra-op thread pool (``ParallelBatchMap``) and *block a pool thread*
until their pieces finish. When as many of them run concurrently as the pool has threads (two on
a 2-core machine: the thunk executor runs independent thunks in parallel), every thread waits on
work that no thread is left to run — a deadlock. Measured here: a 10-member hybrid-EKF Monte-Carlo
batch hung after compiling with one pool thread in ``dpotrf`` and the other in ``dgetrf``, both in
``BlockingCounter::Wait`` (gdb backtrace, 2026-12-12); 8-member batches did not split and ran.
Per-tick code that may be batched therefore uses the functions below. They are also cheaper for
the small matrices of a filter update (no custom-call overhead; the unrolled forms fuse).

- :func:`ldl_pivots`, :func:`ldl_solve`: unrolled LDLᵀ for small SPD matrices (n ≲ 8);
- :func:`cholesky`, :func:`cho_solve`: column Cholesky (Golub & Van Loan, *Matrix Computations*,
  4th ed., Alg. 4.2.1) and the two triangular substitutions, as ``lax.fori_loop`` over columns;
- :func:`inv`: Gauss–Jordan elimination with partial pivoting (ibid. §3.4), for the inverse of a
  possibly indefinite matrix;
- :func:`symmetric3_max_eigenvalue`: the largest eigenvalue of a symmetric 3×3 matrix in closed
  form (``jnp.linalg.eigvalsh`` is a LAPACK ``syevd`` call).

Failure behaves like ``jnp.linalg``: a matrix that is not positive-definite gives a Cholesky factor
with non-finite entries; an exactly singular one a non-finite inverse.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
from jax import lax

Array = Any


def ldl_pivots(m):
    """Pivots d_j of the LDLᵀ factorisation of a symmetric matrix (all > 0 ⇔ positive-definite).

    Unrolled (the matrix is small): d_j = m_jj − Σ_k<j L_jk² d_k, L_ij = (m_ij − Σ_k<j L_ik L_jk d_k)/d_j.
    A non-positive pivot makes the rest meaningless; it is replaced by 1 to keep the arithmetic finite.
    """
    return jnp.stack(_ldl(m)[1])


def _ldl(m):
    """Unrolled LDLᵀ factors of :func:`ldl_pivots`: (L as nested lists, below the diagonal; d)."""
    n = m.shape[-1]
    L = [[None] * n for _ in range(n)]
    d = []
    for j in range(n):
        dj = m[j, j] - sum(L[j][k] ** 2 * d[k] for k in range(j))
        d.append(dj)
        safe = jnp.where(dj > 0, dj, 1.0)
        for i in range(j + 1, n):
            L[i][j] = (m[i, j] - sum(L[i][k] * L[j][k] * d[k] for k in range(j))) / safe
    return L, d


def ldl_solve(m, b):
    """m⁻¹ b for a small symmetric positive-definite m (n×n) and b (n,) or (n, k).

    The unrolled LDLᵀ factorisation of :func:`ldl_pivots`, then L y = b, D z = y, Lᵀ x = z written
    out by components: a few element-wise operations that XLA fuses (for an SPD matrix as
    backward stable as LU). The pivots must be positive (callers check them with :func:`ldl_pivots`).
    """
    n = m.shape[-1]
    L, d = _ldl(m)
    y = []
    for i in range(n):
        y.append(b[i] - sum(L[i][k] * y[k] for k in range(i)))
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = y[i] / d[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))
    return jnp.stack(x)


def cholesky(a):
    """Lower Cholesky factor L of a symmetric positive-definite ``a`` (n×n), L Lᵀ = a.

    Column j: L_jj = √(a_jj − Σ_k<j L_jk²), L_ij = (a_ij − Σ_k<j L_ik L_jk)/L_jj for i > j. Only the
    lower triangle of ``a`` is read. Not positive-definite → non-finite entries (√ of a negative
    pivot or a division by a zero one), as ``jnp.linalg.cholesky``.
    """
    a = jnp.asarray(a)
    n = a.shape[-1]
    index = jnp.arange(n)

    def column(j, low):
        row = low[j]  # L_j,k for k < j; zero from j on (not filled yet)
        ljj = jnp.sqrt(a[j, j] - row @ row)
        col = (a[:, j] - low @ row) / ljj
        col = jnp.where(index > j, col, jnp.where(index == j, ljj, 0.0))
        return low.at[:, j].set(col)

    return lax.fori_loop(0, n, column, jnp.zeros_like(a))


def cho_solve(low, b):
    """a⁻¹ b from the Cholesky factor ``low`` of a (:func:`cholesky`): L y = b, then Lᵀ x = y.

    ``b`` is (n,) or (n, k).
    """
    low, b = jnp.asarray(low), jnp.asarray(b)
    n = low.shape[-1]

    def forward(i, y):
        return y.at[i].set((b[i] - low[i] @ y) / low[i, i])  # y_k = 0 for k ≥ i so far

    def backward(j, x):
        i = n - 1 - j
        return x.at[i].set((y[i] - low[:, i] @ x) / low[i, i])  # x_k = 0 for k ≤ i so far

    y = lax.fori_loop(0, n, forward, jnp.zeros_like(b))
    return lax.fori_loop(0, n, backward, jnp.zeros_like(b))


def inv(a):
    """a⁻¹ of a square matrix by Gauss–Jordan elimination with partial pivoting.

    Each step swaps the row with the largest remaining |entry| of column k into place, scales it
    and eliminates column k from every other row of [a | I]. A zero pivot (exactly singular) →
    non-finite entries; a nearly singular matrix gives huge ones, as LAPACK does.
    """
    a = jnp.asarray(a)
    n = a.shape[-1]
    index = jnp.arange(n)

    def step(k, m):
        pivot_row = jnp.argmax(jnp.where(index >= k, jnp.abs(m[:, k]), -1.0))
        row_k, row_p = m[k], m[pivot_row]
        m = m.at[pivot_row].set(row_k).at[k].set(row_p)
        scaled = m[k] / m[k, k]
        m = m - jnp.outer(m[:, k], scaled)
        return m.at[k].set(scaled)

    augmented = jnp.concatenate([a, jnp.eye(n, dtype=a.dtype)], axis=1)
    return lax.fori_loop(0, n, step, augmented)[:, n:]


def symmetric3_max_eigenvalue(a):
    """Largest eigenvalue of a real symmetric 3×3 matrix ``a`` (only its upper triangle is read).

    O. K. Smith, "Eigenvalues of a symmetric 3 × 3 matrix", Comm. ACM 4(4), 168 (1961): with
    q = tr(a)/3, p = ‖a − qI‖_F/√6 and B = (a − qI)/p, the eigenvalues are q + 2p cos(φ + 2πk/3),
    φ = arccos(det(B)/2)/3, the largest for k = 0. det(B)/2 is clipped to [−1, 1] (round-off near
    a double eigenvalue); a multiple of the identity (p = 0) returns q.
    """
    a = jnp.asarray(a)
    off = a[0, 1] ** 2 + a[0, 2] ** 2 + a[1, 2] ** 2
    q = (a[0, 0] + a[1, 1] + a[2, 2]) / 3.0
    d = jnp.stack([a[0, 0] - q, a[1, 1] - q, a[2, 2] - q])
    p = jnp.sqrt((jnp.sum(d * d) + 2.0 * off) / 6.0)
    safe = jnp.where(p > 0, p, 1.0)
    b00, b11, b22 = d / safe
    b01, b02, b12 = a[0, 1] / safe, a[0, 2] / safe, a[1, 2] / safe
    det = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)
    phi = jnp.arccos(jnp.clip(0.5 * det, -1.0, 1.0)) / 3.0
    return jnp.where(p > 0, q + 2.0 * p * jnp.cos(phi), q)
