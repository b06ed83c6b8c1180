"""Surge-velocity loop (mauv.control.surge): the hold of a turn in place gives the restoring
feed-forward alone, (W − B) sin θ (Fossen 2011 eq. 4.6, first row), whatever the velocity error,
and freezes the integrator; released, the loop acts on the error again."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from mauv.control.config import load_controller
from mauv.control.surge import surge_init, surge_step
from mauv.core import quaternion as quat
from mauv.core.pytree import replace


@pytest.fixture(scope="module")
def heavy():
    """r1's surge loop with a model 0.2 N heavier than buoyant (so the restoring term is not 0)."""
    p = load_controller("r1").surge
    model = replace(p.model, weight=np.asarray(float(p.model.buoyancy) + 0.2))
    return replace(p, model=model)


def test_hold_gives_the_restoring_feedforward_alone(heavy):
    step = jax.jit(surge_step)
    theta = math.radians(10.0)
    q = quat.from_euler(0.0, theta, 0.3)
    rest = 0.2 * math.sin(theta)  # (W − B) sin θ
    state = surge_init(heavy)
    # build up some integral while tracking 0.1 m/s from rest
    for _ in range(50):
        state, force, _ = step(heavy, state, 0.1, np.zeros(3), np.zeros(3), q, 11.1, 0.0)
    integral = float(state.integral[0])
    assert integral != 0.0 and abs(float(force) - rest) > 0.05
    for u in (-0.3, 0.0, 0.02, 0.5):  # a velocity error of any size or sign
        state, force, _ = step(heavy, state, 0.0, np.array([u, 0.01, 0.0]), np.array([0.0, 0.0, 2.0]), q, 11.1, 1.0)
        assert float(force) == pytest.approx(rest, rel=1e-9, abs=1e-12)
        assert float(state.integral[0]) == integral
    # released: feedback on the error again (0.5 m/s too fast → braking force)
    state, force, _ = step(heavy, state, 0.0, np.array([0.5, 0.0, 0.0]), np.zeros(3), q, 11.1, 0.0)
    assert float(force) < rest - 0.1
    # a non-finite hold is no hold
    _, force_nan, _ = step(heavy, state, 0.0, np.array([0.5, 0.0, 0.0]), np.zeros(3), q, 11.1, np.nan)
    assert float(force_nan) < rest - 0.1


_STEP = jax.jit(surge_step)


def _converged(p, setpoint, q, velocity, crawl, steps=1500):
    """The loop after ``steps`` updates at ``setpoint`` with the estimate held at ``velocity`` and
    the crawl flag ``crawl`` (the reference model has converged: 1500 × 4 ms = 13 T_r)."""
    state = surge_init(p)
    for _ in range(steps):
        state, force, _ = _STEP(p, state, setpoint, np.array([velocity, 0.0, 0.0]), np.zeros(3), q, 11.1, 0.0, crawl)
    return state, float(force)


def test_the_crawl_floor_keeps_the_feedforward_against_a_wrong_estimate(heavy):
    """With the crawl floor a set-point's force never falls below (above, backing up) the model's
    own X_ff = d_lin u + d_quad u|u| + (W − B) sin θ (eq. 9.6, surge row), however fast the
    estimate says the hull goes — the wrong-estimate reversal of the lab's final approach — and
    the integrator does not wind while it binds; a stall (estimate slower than the set-point)
    still gets the feedback's push. Without the flag the loop brakes on the same error."""
    theta = math.radians(3.0)
    q = quat.from_euler(0.0, theta, 0.0)
    vp = heavy.model
    ff = lambda u: float(vp.d_lin[0]) * u + float(vp.d_quad[0]) * u * abs(u) + 0.2 * math.sin(theta)  # noqa: E731
    for sp in (0.03, 0.1):
        state, force = _converged(heavy, sp, q, sp + 0.05, 1.0)  # the estimate 0.05 m/s too fast
        assert force == pytest.approx(ff(sp), abs=1e-5)  # the reference converged to 1e-5 N
        assert abs(float(state.integral[0])) < 0.05 * 4e-3 * 10  # gated: at most ~10 updates' worth
        _, free = _converged(heavy, sp, q, sp + 0.05, 0.0)
        assert free < ff(sp) - 0.02  # without the floor the feedback brakes: the reversal
    _, stalled = _converged(heavy, 0.03, q, 0.0, 1.0)  # the estimate says stopped: push
    assert stalled > ff(0.03) + 0.02
    _, back = _converged(heavy, -0.03, q, -0.08, 1.0)  # backing up, too fast backwards
    assert back == pytest.approx(ff(-0.03), abs=1e-5)
    _, nan_flag = _converged(heavy, 0.03, q, 0.08, np.nan)  # a non-finite flag is no floor
    _, off = _converged(heavy, 0.03, q, 0.08, 0.0)
    assert nan_flag == off
