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
