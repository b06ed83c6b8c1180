"""Thrust allocation with saturation priorities (thesis §9.1, the output mixer).

The controllers ask for the four controllable components of the body wrench,
u = [X (N), K (N·m), M (N·m), N (N·m)] = [surge force, roll, pitch, yaw torque]. Each thruster i
contributes, per newton of thrust T_i, the column

    a_i = [d_x,  (r × d)_x − s_i κ_i d_x,  (r × d)_y,  (r × d)_z]ᵀ          (eq. 2.24, rows 1, 4, 5, 6)

of the axis allocation A (4 × n): its thrust along d_i, the moment of that thrust about the origin
and the propeller's reaction torque −s_i Q_i d_i with Q_i = κ_i T_i. κ = k_Q/k_T is the ratio of
the quadratic torque and thrust coefficients (forward or reverse by the sign of T_i; both laws are
odd, so κ > 0 either way). That ratio is exact above the low-speed band and is what makes roll
controllable at all on a four-thruster ring: roll comes only from the reaction torques (§9.1).

The unconstrained allocation is T = A⁺u. When that leaves the thrust box
T_min,i ≤ T_i ≤ T_max,i (what the thrusters can produce at the present battery voltage), the
mixer keeps the thesis' priorities (§9.1, §9.3): the pitch and yaw torques that turn the thrust
axis first, then roll, then surge, each reduced only as much as the higher ones require:

1. write T(λ, r, x) = λ·T_py + r·c_K + x·c_X with T_py = c_M·M + c_N·N and c_· the columns of
   A⁺. The set of (r, x) that keeps T in the box is a convex polygon P(λ) (the intersection of n
   slabs). λ* = 1 if P(1) is non-empty — pitch and yaw exactly as requested — otherwise the largest
   λ with P(λ) ≠ ∅ (a 3-D linear programme in (λ, r, x); λ = 0 is always feasible because T = 0
   is in the box), so the pitch–yaw torque keeps its direction and loses only magnitude;
2. the roll torque is the request clipped to the projection of P(λ*) onto r (a 2-D linear
   programme);
3. the surge force is the request clipped to the interval that remains at (λ*, r*).

Uniform scaling (:func:`uniform_scaling_mix`, what e.g. the HippoCampus mixer does) divides the
whole allocation by its largest saturation ratio instead, which shrinks the pitch and yaw torques
together with the surge force and changes the direction of the commanded turn when surge is large;
see the tests. For n > 4 thrusters the mixer works in the span of A⁺ (the null space of A is not
used), for n = 4 with an invertible A that is the whole thrust space.
"""

from __future__ import annotations

import itertools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mauv.core.pytree import pytree_dataclass
from mauv.core.xp import cross
from mauv.vehicle.params import ThrusterParams
from mauv.vehicle.thrusters import allocation_matrix, speed_setpoint, thrust_torque

Array = Any

#: The components of the controllable wrench, in order.
AXES = ("surge", "roll", "pitch", "yaw")
#: Rows of the 6-DOF wrench that make up the controllable wrench.
WRENCH_ROWS = (0, 3, 4, 5)


@pytree_dataclass
class MixResult:
    """Per-thruster thrust set-points (n, N), the achieved wrench A·T (4) and the pitch–yaw scale λ*."""

    thrust: Array
    achieved: Array
    pitch_yaw_scale: Array


def axis_allocation(tp: ThrusterParams, reverse) -> Array:
    """The axis allocation A (4, n) for thrusters running forward (``reverse`` False) or in reverse.

    ``reverse`` is a boolean per thruster; it selects the torque/thrust ratio κ of that direction.
    """
    n = tp.spin.shape[-1]
    b_hat = allocation_matrix(tp.position, tp.direction, tp.spin)
    kappa = jnp.where(reverse, tp.kq_quad_rev / tp.kt_quad_rev, tp.kq_quad_fwd / tp.kt_quad_fwd)
    per_newton = b_hat[..., :n] + kappa * b_hat[..., n:]
    return per_newton[..., WRENCH_ROWS, :]


def thrust_limits(tp: ThrusterParams, battery_voltage, v_a) -> tuple[Array, Array]:
    """(T_min, T_max) per thruster: full reverse and full forward throttle at the battery voltage.

    Steady state of the motor model (eq. 5.25) at |V| = V_battery, thrust at the present advance
    speed ``v_a`` (eq. 5.22). Both are 0 when the battery cannot overcome the motor's dead band.
    """
    v = jnp.asarray(battery_voltage) * jnp.ones_like(tp.spin, dtype=float)
    t_max = thrust_torque(tp, speed_setpoint(tp, v), v_a)[0]
    t_min = thrust_torque(tp, speed_setpoint(tp, -v), v_a)[0]
    return jnp.minimum(t_min, 0.0), jnp.maximum(t_max, 0.0)


def _slab_vertices(m, lower, upper, tol):
    """Vertices of the polytope {z ∈ ℝᵏ: lower ≤ M z ≤ upper} (M (s, k), k = 2 or 3, s ≥ k slabs).

    A vertex is where k slabs, each at its lower or upper bound, meet: M_S z = v. The k × k system
    of a subset S of slabs is the same for all 2ᵏ choices of bounds, so each subset is solved once
    by Cramer's rule (z = adj(M_S) v / det M_S: element-wise, fused by XLA, where a batched LU solve
    would be a LAPACK call per linear programme) and applied to its 2ᵏ right-hand sides; a subset
    with two parallel rows has none. A vertex counts if it satisfies every slab within ``tol``.
    Returns (points (c, k), inside (c,)), c = C(s, k)·2ᵏ, subset-major.
    """
    k = m.shape[-1]
    subsets = np.array(list(itertools.combinations(range(m.shape[-2]), k)), dtype=np.int32)
    upper_side = ((np.arange(2**k)[:, None] >> np.arange(k)) & 1).astype(bool)  # (2ᵏ, k)
    m_s = m[subsets]
    det, adj = _adjugate(m_s)
    scale = jnp.prod(jnp.linalg.norm(m_s, axis=-1), axis=-1)
    regular = jnp.abs(det) > 1e-9 * scale
    v = jnp.where(upper_side, upper[subsets][:, None, :], lower[subsets][:, None, :])  # (subsets, 2ᵏ, k)
    z = jnp.sum(adj[:, None, :, :] * v[:, :, None, :], axis=-1) / jnp.where(regular, det, 1.0)[:, None, None]
    z = jnp.where(regular[:, None, None], z, 0.0).reshape(-1, k)
    regular = jnp.repeat(regular, 2**k)
    slab = jnp.sum(z[:, None, :] * m[None], axis=-1)  # (c, s)
    inside = regular & jnp.all(slab <= upper + tol, axis=-1) & jnp.all(slab >= lower - tol, axis=-1)
    return z, inside


def _adjugate(m):
    """(det, adjugate) of a stack of 2×2 or 3×3 matrices (…, k, k), written out (M⁻¹ = adj/det)."""
    k = m.shape[-1]
    if k == 2:
        a, b, c, d = m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1]
        adj = jnp.stack([jnp.stack([d, -b], -1), jnp.stack([-c, a], -1)], -2)
        return a * d - b * c, adj
    if k == 3:
        r0, r1, r2 = m[..., 0, :], m[..., 1, :], m[..., 2, :]
        # the columns of adj(M) are the cross products of the rows: M·(r1×r2) = det·e_0, …
        c0, c1, c2 = cross(r1, r2), cross(r2, r0), cross(r0, r1)
        return jnp.sum(r0 * c0, axis=-1), jnp.stack([c0, c1, c2], -1)
    raise ValueError(f"_adjugate: only 2×2 and 3×3 matrices, got {m.shape[-2:]}")


def _interval(c, lower, upper):
    """[lo, hi] of x with lower ≤ x·c ≤ upper for every component (c ≈ 0 imposes nothing)."""
    active = jnp.abs(c) > 1e-12 * jnp.max(jnp.abs(c))
    safe = jnp.where(active, c, 1.0)
    a, b = lower / safe, upper / safe
    lo = jnp.where(active, jnp.minimum(a, b), -jnp.inf)
    hi = jnp.where(active, jnp.maximum(a, b), jnp.inf)
    return jnp.max(lo), jnp.min(hi)


def _priority_allocate(a_pinv, request, t_min, t_max):
    """Steps 1–3 of the module docstring for one allocation A⁺ (n, 4).

    Step 1 is the 3-D linear programme max λ over (λ, r, x) and step 2 the 2-D one over (r, x),
    both solved exactly by vertex enumeration (:func:`_slab_vertices`: 10 + 6 small linear
    systems for n = 4).
    """
    c_surge, c_roll, c_pitch, c_yaw = (a_pinv[:, i] for i in range(4))
    t_py = c_pitch * request[2] + c_yaw * request[3]
    scale = jnp.maximum(jnp.max(jnp.abs(t_max)), jnp.max(jnp.abs(t_min))) + jnp.max(jnp.abs(t_py))
    tol = jnp.sqrt(jnp.finfo(t_max.dtype).eps) * scale

    # slabs t_min ≤ λ·T_py + r·c_K + x·c_X ≤ t_max (one per thruster) and 0 ≤ λ ≤ 1
    m = jnp.concatenate([jnp.stack((t_py, c_roll, c_surge), -1), jnp.array([[1.0, 0.0, 0.0]], dtype=t_py.dtype)])
    z, inside = _slab_vertices(m, jnp.concatenate([t_min, jnp.zeros(1, t_min.dtype)]),
                               jnp.concatenate([t_max, jnp.ones(1, t_max.dtype)]), tol)
    best = jnp.argmax(jnp.where(inside, z[:, 0], -jnp.inf))
    lam = jnp.where(jnp.any(inside), jnp.clip(z[best, 0], 0.0, 1.0), 0.0)
    fallback_roll = jnp.where(jnp.any(inside), z[best, 1], 0.0)

    z2, inside2 = _slab_vertices(jnp.stack((c_roll, c_surge), -1), t_min - lam * t_py, t_max - lam * t_py, tol)
    r_min = jnp.min(jnp.where(inside2, z2[:, 0], jnp.inf))
    r_max = jnp.max(jnp.where(inside2, z2[:, 0], -jnp.inf))
    roll = jnp.where(jnp.any(inside2), jnp.clip(request[1], r_min, r_max), fallback_roll)

    base = lam * t_py + roll * c_roll
    x_lo, x_hi = _interval(c_surge, t_min - base, t_max - base)
    surge = jnp.where(x_lo <= x_hi, jnp.clip(request[0], x_lo, x_hi), 0.5 * (x_lo + x_hi))
    thrust = jnp.clip(base + surge * c_surge, t_min, t_max)
    return thrust, lam


def _direction_pattern(tp: ThrusterParams, request):
    """Which thrusters the unconstrained allocation A⁺u (forward ratios) runs in reverse."""
    forward = axis_allocation(tp, jnp.zeros_like(tp.spin, dtype=bool))
    return (jnp.linalg.pinv(forward) @ request) < 0.0


def priority_mix(tp: ThrusterParams, request, t_min, t_max) -> MixResult:
    """Allocate ``request`` = [X, K, M, N] to thrusts in [t_min, t_max] with the §9.1 priorities.

    κ depends on each thruster's direction, so the allocation is piecewise linear. The first pass
    takes the directions of the unconstrained allocation, the second those of the first pass's
    result (saturation can reverse a lightly loaded thruster). The achieved wrench is always A·T
    with the directions of the returned thrusts, i.e. what the thrusters really produce in
    steady state; it equals the priorities' result unless a thruster changes direction again in
    the second pass, which only happens to thrusts near zero, where κT is negligible.
    """
    reverse = _direction_pattern(tp, request)
    pinv = _pinv_by_pattern(tp)
    for _ in range(2):
        thrust, lam = _priority_allocate(pinv(reverse), request, t_min, t_max)
        reverse = thrust < 0.0
    return MixResult(thrust=thrust, achieved=axis_allocation(tp, reverse) @ thrust, pitch_yaw_scale=lam)


#: Up to this many thrusters :func:`_pinv_by_pattern` tabulates A⁺ for every direction pattern.
PATTERN_TABLE_MAX_THRUSTERS = 8


def _pinv_by_pattern(tp: ThrusterParams):
    """``reverse (n,) bool -> A⁺`` (n, 4) for the axis allocation of that direction pattern.

    For n ≤ :data:`PATTERN_TABLE_MAX_THRUSTERS` the 2ⁿ pseudo-inverses are computed up front, from
    the thruster parameters alone, and the pattern selects one: the simulation runner evaluates
    parameter-only work once per run (:mod:`mauv.sim.runner`), so a rate-loop update then does no
    SVD at all. The values are those of ``pinv(axis_allocation(tp, reverse))``.
    """
    n = tp.spin.shape[-1]
    if n > PATTERN_TABLE_MAX_THRUSTERS:
        return lambda reverse: jnp.linalg.pinv(axis_allocation(tp, reverse))
    patterns = ((np.arange(2**n)[:, None] >> np.arange(n)) & 1).astype(bool)  # pattern j: bit i = thruster i
    table = jnp.linalg.pinv(jax.vmap(lambda reverse: axis_allocation(tp, reverse))(jnp.asarray(patterns)))  # (2ⁿ, n, 4)
    weights = 2 ** np.arange(n)
    return lambda reverse: table[jnp.sum(jnp.where(reverse, weights, 0))]


def uniform_scaling_mix(tp: ThrusterParams, request, t_min, t_max) -> MixResult:
    """Baseline: T = A⁺u divided by its largest saturation ratio (every component shrinks alike)."""
    thrust = jnp.linalg.pinv(axis_allocation(tp, _direction_pattern(tp, request))) @ request
    limit = jnp.where(thrust > 0.0, t_max, -t_min)
    ratio = jnp.where(limit > 0.0, jnp.abs(thrust) / jnp.where(limit > 0.0, limit, 1.0), jnp.where(thrust == 0.0, 0.0, jnp.inf))
    scale = 1.0 / jnp.maximum(jnp.max(ratio), 1.0)
    thrust = jnp.clip(thrust * scale, t_min, t_max)
    return MixResult(thrust=thrust, achieved=axis_allocation(tp, thrust < 0.0) @ thrust, pitch_yaw_scale=scale)
