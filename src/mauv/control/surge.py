"""Surge-velocity control with model feed-forward (thesis §9.2: "the thrust set-point is now a surge
velocity set-point ... assumes a linear velocity estimator is running").

Input: the surge set-point u_sp (m/s, body x) and the estimated body velocity (m/s, body frame,
the velocity estimator's ``velocity``). Output: the surge force set-point X (N) for the rate loop /
mixer. The same gated PID + reference model as the rate loop (:func:`mauv.control.rate.pid_step`);
the feed-forward is the surge row of the vehicle model at the reference speed u_r:

    X_ff = M₁₁ u̇_r + d_lin,u u_r + d_quad,u u_r|u_r| + g₁(q)     (eq. 9.6, surge row; eq. 2.15)

(restoring force along x: (W − B) sin θ for a non-neutral hull). Gains from
:func:`mauv.control.tuning.place_pid` on the surge axis model linearised at the trim speed.

**Hold** (``hold`` > 0.5, guidance's ``surge_hold``: a turn in place): the output is the
feed-forward at u_r = 0 alone, X = g₁(q), and the integrator is frozen. While the hull turns its
body x sweeps through the pipe's cross-section, so any surge force becomes a sideways push in
the pipe. The feedback on a noisy velocity estimate (≈ 10 mm/s RMS in the lab mission) swung
the thrust set-point by ±0.1 N there, and the thrusters' surge impulse over the lab's 180° turn
(−15 mN·s across the chamber, seed 0) was the hull's 7.5 mm/s of sideslip after it
(docs/mission.md, guidance item 4).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from mauv.control.mixer import thrust_limits
from mauv.control.rate import PIDParams, PIDState, advance_speeds, pid_init, pid_step, reference_step, wrench_limits
from mauv.core.pytree import pytree_dataclass, replace
from mauv.vehicle.damping import damping_force
from mauv.vehicle.hydrostatics import restoring_forces
from mauv.vehicle.params import VehicleParams

Array = Any


@pytree_dataclass
class SurgeParams:
    """Surge PID (all fields of ``pid`` shape (1,)), the controller's vehicle model, speed limit (m/s)."""

    pid: PIDParams
    model: VehicleParams
    max_speed: Array


def surge_feedforward(vp: VehicleParams, u_ref, u_ref_dot, attitude):
    """X_ff (N) of the module docstring at the reference speed."""
    m11 = (vp.m_rb + vp.m_a)[0, 0]
    nu = jnp.concatenate([jnp.reshape(u_ref, (1,)), jnp.zeros(5, dtype=jnp.result_type(u_ref, float))])
    g = restoring_forces(attitude, vp.weight, vp.buoyancy, vp.r_g, vp.r_b)
    return m11 * u_ref_dot + damping_force(vp.d_lin, vp.d_quad, nu)[0] + g[0]


def surge_init(p: SurgeParams) -> PIDState:
    return pid_init(p.pid)


def surge_step(p: SurgeParams, s: PIDState, surge_setpoint, velocity, rates, attitude, battery_voltage, hold=0.0):
    """One surge-loop update → (state, X (N), reference speed (m/s)); ``hold`` as in the module docstring."""
    sp = jnp.clip(jnp.where(jnp.isfinite(surge_setpoint), surge_setpoint, 0.0), -p.max_speed, p.max_speed)
    sp = jnp.reshape(sp, (1,))
    velocity = jnp.where(jnp.isfinite(velocity), velocity, 0.0)
    rates = jnp.where(jnp.isfinite(rates), rates, 0.0)
    tp = p.model.thrusters
    v_a = advance_speeds(tp, velocity, rates)
    lower, upper = wrench_limits(tp, *thrust_limits(tp, battery_voltage, v_a))
    refs = reference_step(p.pid, s, sp)
    r0, r1, r_dot, y0, _ = refs
    ff = surge_feedforward(p.model, 0.5 * (r0 + r1)[0], r_dot[0], attitude)
    state, force, _ = pid_step(p.pid, s, sp, refs, velocity[:1], jnp.reshape(ff, (1,)), lower[:1], upper[:1])
    held = jnp.where(jnp.isfinite(hold), hold, 0.0) > 0.5
    rest = jnp.clip(surge_feedforward(p.model, 0.0, 0.0, attitude), lower[0], upper[0])
    state = replace(state, integral=jnp.where(held, s.integral, state.integral))
    return state, jnp.where(held, rest, force[0]), y0[0]
