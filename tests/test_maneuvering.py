"""Steady-turn sideslip (mauv.vehicle.maneuvering) against closed forms of the sway balance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mauv.core.pytree import replace
from mauv.vehicle.design import build_params, load_design
from mauv.vehicle.maneuvering import steady_turn_sideslip


@pytest.fixture(scope="module")
def r1():
    return build_params(load_design("r1"))


def _only(vp, d_lin_v=0.0, d_quad_v=0.0, lift_vv=0.0, lift_vr=0.0):
    lift = np.zeros((6, 6))
    lift[1, 1], lift[1, 5] = lift_vv, lift_vr
    d_lin, d_quad = np.zeros(6), np.zeros(6)
    d_lin[1], d_quad[1] = d_lin_v, d_quad_v
    return replace(vp, d_lin=d_lin, d_quad=d_quad, lift_matrix=lift)


def test_linear_damping_alone_gives_v_equal_to_m11_u_r_over_d(r1):
    """Sway balance m₁₁ u r + d v = 0 (M diagonal in sway/yaw coupling for r1's origin)."""
    m11 = float(np.asarray(r1.m_rb)[0, 0] + np.asarray(r1.m_a)[0, 0])
    vp = _only(r1, d_lin_v=0.5)
    u, radius = 0.05, 0.24
    v = -m11 * u * (u / radius) / 0.5
    assert steady_turn_sideslip(vp, u, radius) == pytest.approx(math.atan2(-v, u), rel=1e-9)


def test_lift_and_quadratic_damping_give_the_quadratic_closed_form(r1):
    """With lift |u|(L_vv v + L_vr r) and d_q v|v|, tan β solves d_q t² + L_vv t = (m₁₁ + L_vr)/R
    for every speed (all terms ∝ u²): the sideslip does not shrink when the hull slows down."""
    m11 = float(np.asarray(r1.m_rb)[0, 0] + np.asarray(r1.m_a)[0, 0])
    lvv, lvr, dq, radius = 6.4, -0.63, 2.1, 0.24
    vp = _only(r1, d_quad_v=dq, lift_vv=lvv, lift_vr=lvr)
    rhs = (m11 + lvr) / radius
    t = (-lvv + math.sqrt(lvv * lvv + 4 * dq * rhs)) / (2 * dq)
    for u in (0.01, 0.2):
        assert steady_turn_sideslip(vp, u, radius) == pytest.approx(math.atan(t), rel=1e-9)


def test_r1_in_the_lab_bends_needs_more_crab_than_the_pipe_allows(r1):
    beta = [math.degrees(steady_turn_sideslip(r1, u, 0.24)) for u in (0.01, 0.05, 0.2)]
    assert 10.0 < beta[0] < beta[1] < beta[2] < 40.0
    with pytest.raises(ValueError, match="speed"):
        steady_turn_sideslip(r1, 0.0, 0.24)
