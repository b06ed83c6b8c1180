"""Priority mixer (§9.1): exact when unsaturated, lexicographic priorities checked against scipy's LP."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from mauv.control import mixer


@pytest.fixture(scope="module")
def tp(r1_params):
    return jax.tree_util.tree_map(np.asarray, r1_params.thrusters)


@pytest.fixture(scope="module")
def limits(tp):
    t_min, t_max = mixer.thrust_limits(tp, 7.4, np.zeros(4))
    return np.asarray(t_min), np.asarray(t_max)


@pytest.fixture(scope="module")
def mix(tp):
    return jax.jit(lambda u, lo, hi: mixer.priority_mix(tp, u, lo, hi))


@pytest.fixture(scope="module")
def uniform(tp):
    return jax.jit(lambda u, lo, hi: mixer.uniform_scaling_mix(tp, u, lo, hi))


def _allocation(tp, thrust):
    return np.asarray(mixer.axis_allocation(tp, np.asarray(thrust) < 0.0))


def _max_pitch_yaw_scale(a, request, lo, hi):
    """LP 1 of the priorities (scipy HiGHS): the largest λ ≤ 1 with A_{M,N} T = λ u_{M,N} in the box."""
    n = a.shape[1]
    res = linprog(np.r_[np.zeros(n), -1.0], A_eq=np.c_[a[2:4], -request[2:4, None]], b_eq=np.zeros(2),
                  bounds=list(zip(lo, hi)) + [(0.0, 1.0)], method="highs")
    return res.x[-1]


def _best_error(a, row, target, fixed_rows, fixed_values, lo, hi):
    """LPs 2 and 3: min |A_row T − target| with the higher-priority rows fixed (scipy HiGHS)."""
    n = a.shape[1]
    a_ub = np.array([np.r_[a[row], -1.0], np.r_[-a[row], -1.0]])
    res = linprog(np.r_[np.zeros(n), 1.0], A_ub=a_ub, b_ub=np.array([target, -target]),
                  A_eq=np.c_[a[fixed_rows], np.zeros(len(fixed_rows))], b_eq=fixed_values,
                  bounds=list(zip(lo, hi)) + [(0, None)], method="highs")
    return res.fun


def test_unsaturated_request_is_met_exactly(tp, limits, mix):
    request = np.array([2.0, 0.005, 0.05, -0.04])
    out = mix(request, *limits)
    np.testing.assert_allclose(out.achieved, request, rtol=1e-10, atol=1e-12)
    assert float(out.pitch_yaw_scale) == 1.0
    a = _allocation(tp, out.thrust)
    np.testing.assert_allclose(np.asarray(out.thrust), np.linalg.solve(a, request), rtol=1e-9)


def test_allocation_matches_the_plant_wrench(tp):
    """A·T equals the surge/roll/pitch/yaw rows of the plant's thruster wrench with Q = κT."""
    from mauv.vehicle.thrusters import allocation_matrix, thruster_wrench

    thrust = np.array([1.0, -0.5, 2.0, 0.3])
    a = _allocation(tp, thrust)
    kappa = np.where(thrust < 0, tp.kq_quad_rev / tp.kt_quad_rev, tp.kq_quad_fwd / tp.kt_quad_fwd)
    wrench = np.asarray(thruster_wrench(allocation_matrix(tp.position, tp.direction, tp.spin), thrust, kappa * thrust))
    np.testing.assert_allclose(a @ thrust, wrench[[0, 3, 4, 5]], rtol=1e-12, atol=1e-15)
    assert abs(wrench[1]) < 1e-12 and abs(wrench[2]) < 1e-12


@settings(max_examples=40, deadline=None)
@given(
    surge=st.floats(-30.0, 30.0),
    roll=st.floats(-0.3, 0.3),
    pitch=st.floats(-1.5, 1.5),
    yaw=st.floats(-1.5, 1.5),
)
@example(surge=-4.0, roll=0.0, pitch=1.2578125, yaw=1.1484375)
def test_saturated_priorities_match_the_lexicographic_lp(tp, limits, mix, surge, roll, pitch, yaw):
    request = np.array([surge, roll, pitch, yaw])
    out = mix(request, *limits)
    thrust = np.asarray(out.thrust)
    lo, hi = limits
    assert np.all(thrust >= lo - 1e-12) and np.all(thrust <= hi + 1e-12)
    a = _allocation(tp, thrust)
    achieved, lam = np.asarray(out.achieved), float(out.pitch_yaw_scale)
    # priority 1: pitch and yaw are λ·request with the largest feasible λ
    # atol 1e-8 N·m (1e-7 of the ≈ 0.1 N·m yaw limit): a request of ~1e-9 N·m on one axis may come
    # back as ~1e-11 through the second pass's direction change (mauv.control.mixer docstring)
    np.testing.assert_allclose(achieved[2:], lam * request[2:], rtol=1e-9, atol=1e-8)
    assert lam == pytest.approx(_max_pitch_yaw_scale(a, request, lo, hi), abs=1e-7)
    # priority 2 and 3: no smaller roll error given pitch and yaw, then no smaller surge error
    # atol 1e-6 N·m: HiGHS holds the fixed pitch/yaw rows only to its feasibility tolerance (1e-7),
    # which moves the reference roll error by that order (found: 1.8e-7 N·m at surge −4 N, pitch
    # 1.258, yaw 1.148 N·m; the pinned example below)
    roll_error = _best_error(a, 1, request[1], [2, 3], achieved[2:], lo, hi)
    assert abs(achieved[1] - request[1]) <= roll_error + 1e-6
    surge_error = _best_error(a, 0, request[0], [1, 2, 3], achieved[1:], lo, hi)
    assert abs(achieved[0] - request[0]) <= surge_error + 1e-6


def test_pitch_and_yaw_kept_exact_while_surge_gives_way(tp, limits, mix, uniform):
    """Full surge plus a turn: the priority mixer keeps the turn; uniform scaling shrinks it."""
    lo, hi = limits
    request = np.array([float(np.sum(hi)), 0.0, 0.15, 0.1])  # all the forward thrust there is, and a turn
    prio, flat = mix(request, lo, hi), uniform(request, lo, hi)
    np.testing.assert_allclose(np.asarray(prio.achieved)[2:], request[2:], rtol=1e-9)
    assert float(prio.achieved[0]) < request[0]
    turn_loss = 1.0 - np.linalg.norm(np.asarray(flat.achieved)[2:]) / np.linalg.norm(request[2:])
    assert turn_loss > 0.1  # uniform scaling gives up >10 % of the commanded pitch–yaw torque


def test_infeasible_turn_keeps_its_direction(tp, limits, mix):
    """A pitch–yaw request beyond the thrusters is scaled, never rotated: the thrust axis turns the right way."""
    request = np.array([0.0, 0.0, 5.0, -3.0])
    out = mix(request, *limits)
    achieved = np.asarray(out.achieved)
    lam = float(out.pitch_yaw_scale)
    assert 0.0 < lam < 1.0
    np.testing.assert_allclose(achieved[2:], lam * request[2:], rtol=1e-6)
    cos = achieved[2:] @ request[2:] / (np.linalg.norm(achieved[2:]) * np.linalg.norm(request[2:]))
    assert cos == pytest.approx(1.0, abs=1e-12)


def test_per_thruster_clipping_rotates_the_turn(tp, limits):
    """The naive mixer (clip each thruster) changes the pitch:yaw ratio — the direction error priorities avoid."""
    lo, hi = limits
    request = np.array([10.0, 0.0, 0.3, 0.1])
    forward = np.asarray(mixer.axis_allocation(tp, np.zeros(4, bool)))
    thrust = np.clip(np.linalg.solve(forward, request), lo, hi)
    achieved = _allocation(tp, thrust) @ thrust
    angle = np.degrees(np.arctan2(achieved[3], achieved[2]) - np.arctan2(request[3], request[2]))
    assert abs(angle) > 3.0  # ≈ 6° for this request


def test_dead_battery_allocates_nothing(tp, mix):
    lo, hi = (np.asarray(v) for v in mixer.thrust_limits(tp, 0.0, np.zeros(4)))
    assert np.all(lo == 0.0) and np.all(hi == 0.0)
    out = mix(np.array([1.0, 0.1, 0.2, 0.3]), lo, hi)
    assert np.all(np.isfinite(np.asarray(out.thrust))) and np.all(np.asarray(out.thrust) == 0.0)


def test_batched_mixing_under_vmap(tp, limits):
    rng = np.random.default_rng(3)
    requests = rng.uniform([-20, -0.2, -1, -1], [20, 0.2, 1, 1], size=(64, 4))
    batch = jax.jit(jax.vmap(lambda u: mixer.priority_mix(tp, u, *limits)))(requests)
    single = mixer.priority_mix(tp, requests[5], *limits)
    np.testing.assert_allclose(np.asarray(batch.thrust[5]), np.asarray(single.thrust), rtol=1e-9, atol=1e-12)
