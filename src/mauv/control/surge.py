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

**Crawl floor** (``crawl`` > 0.5, guidance's ``surge_crawl``: a dead-reckoned creep onto the
mission's last stop): for a set-point u_sp ≠ 0 the feedback may add to the feed-forward in the
set-point's direction but never take from it — the surge force is limited to X ≥ X_ff (u_sp > 0)
or X ≤ X_ff (u_sp < 0), a tightened output limit, so the integrator's saturation gate freezes it
while the floor binds. Creeping on dead reckoning the velocity estimate is the least reliable
signal in the loop (the damping's restoring slope is a tenth of cruise, and a 0.06° tilt error
leaks 0.01 m/s² of gravity into the surge: docs/perception.md, "The crawl floor"), while the
force the creep needs is a few mN (1 mN for 0.03 m/s in open water): closed on an estimate
0.03–0.07 m/s too fast the loop asked −0.002 N on average (−0.004 N achieved) and drove the hull
*backwards* at 0.02–0.06 m/s, away from the end it was creeping to (the lab perception mission,
seed 0, 2026-12-25). X_ff
contains M₁₁ u̇_r, so the reference still brakes from cruise to the creep. Only the guidance
knows when the estimate is blind: applied at every slow set-point (stops at tees, the target)
the floor also took away the braking that a hull running ahead of its reference needs.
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


def surge_step(p: SurgeParams, s: PIDState, surge_setpoint, velocity, rates, attitude, battery_voltage, hold=0.0,
               crawl=0.0):
    """One surge-loop update → (state, X (N), reference speed (m/s)); ``hold`` and ``crawl`` (the
    crawl floor) as in the module docstring (a non-finite flag is 0)."""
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
    low, high = lower[:1], upper[:1]
    # the crawl floor (module docstring): the feedback never opposes a crawl set-point's feed-forward
    crawl = jnp.where(jnp.isfinite(crawl), crawl, 0.0) > 0.5
    ff_in = jnp.clip(ff, low, high)
    low = jnp.where(crawl & (sp > 0.0), ff_in, low)
    high = jnp.where(crawl & (sp < 0.0), ff_in, high)
    state, force, _ = pid_step(p.pid, s, sp, refs, velocity[:1], jnp.reshape(ff, (1,)), low, high)
    held = jnp.where(jnp.isfinite(hold), hold, 0.0) > 0.5
    rest = jnp.clip(surge_feedforward(p.model, 0.0, 0.0, attitude), lower[0], upper[0])
    state = replace(state, integral=jnp.where(held, s.integral, state.integral))
    return state, jnp.where(held, rest, force[0]), y0[0]
