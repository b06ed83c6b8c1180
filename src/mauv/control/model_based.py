"""Model-based surge + attitude controller (thesis eqs. 9.4, 9.6, 9.7, §3.2.7 eq. 3.13).

Eq. 9.6 in the body frame, reduced to the four controllable degrees of freedom a = (surge, roll,
pitch, yaw) the thesis keeps (sway and heave are unactuated):

    τ̂ = M ν̇_r + C(ν_r)ν_r + D(ν_r)ν_r − τ_lift(ν_r) + g(q)  |_a   − K_s (ν − ν_r)|_a

* ν_r (the reference velocity) = [u_r, v, w, p_r, q_r, r_r]: the reduced reference
  [u_r, ω_r] with the *measured* sway and heave (the model cannot command them, but their Coriolis,
  damping and lift couplings are real). ω_r is the attitude controller's output (full or segmented,
  :mod:`mauv.control.attitude`, gains Λ = 1/T_att: ν_r = Λ e, the sliding variable of eq. 9.7 is
  s = ν − ν_r with K_P/K_D = Λ); u_r the surge set-point. Both pass through the same first-order
  reference model as the rate loop (time constant T − τ_m), which makes ν̇_r bounded and smooth.
* The reduction is exact, not a 4×4 sub-block of M: with the sway/heave forces zero,
  M ν̇ = τ + f(ν) splits into M_aa ν̇_a + M_au ν̇_u = τ_a + f_a and M_ua ν̇_a + M_uu ν̇_u = f_u, so
  ν̇_u = M_uu⁻¹(f_u − M_ua ν̇_r) and τ_a = M_aa ν̇_r + M_au ν̇_u − f_a (a Schur complement). With
  ν = ν_r this gives ν̇_a = ν̇_r exactly on the model — the tests check it on ``plant_derivative``.
  (The thesis' M̂_B, the 4×4 block alone, ignores the surge–pitch and roll–sway–yaw coupling of
  M = M_RB + M_A through M₁₅, M₂₄, M₂₆ ≠ 0: for r1 it misses the roll acceleration by ≈ 3 %.)
* f(ν) = −C(ν)ν − D(ν)ν + τ_lift(ν) − g(q) from the vehicle model's own functions
  (:func:`~mauv.vehicle.rigid_body.coriolis_force`, :func:`~mauv.vehicle.damping.damping_force`,
  :func:`~mauv.vehicle.damping.lift_forces`, :func:`~mauv.vehicle.hydrostatics.restoring_forces`).
* K_s = M_jj / T_j per axis (gains from the design's closed-loop time constants): on the model the
  error obeys M ṡ = −K_s s, first order with time constant T_j.

The wrench τ̂ goes through the same compensation (mixer + inverse thruster model) as the rate
loop (:func:`mauv.control.rate.compensate`). Frames: body; units: N, N·m, m/s, rad/s.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from mauv.control import attitude as att
from mauv.control.mixer import thrust_limits
from mauv.control.rate import advance_speeds, compensate, wrench_limits
from mauv.core.linalg import ldl_solve
from mauv.core.pytree import pytree_dataclass, static_field
from mauv.vehicle.damping import damping_force, lift_forces
from mauv.vehicle.hydrostatics import restoring_forces
from mauv.vehicle.params import VehicleParams
from mauv.vehicle.rigid_body import coriolis_force

Array = Any

#: Controlled rows of ν and of the wrench, and the unactuated ones.
ACTUATED = (0, 3, 4, 5)
UNACTUATED = (1, 2)


def model_forces(vp: VehicleParams, nu, q):
    """f(ν) = −C(ν)ν − D(ν)ν + τ_lift(ν) − g(q) (6, body frame), the plant's right-hand side less τ."""
    m = vp.m_rb + vp.m_a
    return (
        -coriolis_force(m, nu)
        - damping_force(vp.d_lin, vp.d_quad, nu)
        + lift_forces(vp.lift_matrix, nu)
        - restoring_forces(q, vp.weight, vp.buoyancy, vp.r_g, vp.r_b)
    )


def inverse_dynamics(vp: VehicleParams, nu_r, nu_r_dot_a, q):
    """Reduced inverse dynamics: τ_a (4) making ν̇_a = ``nu_r_dot_a`` at ν = ``nu_r`` with τ_u = 0.

    Returns (τ_a, ν̇_u) — the wrench [X, K, M, N] and the sway/heave accelerations that come with it.
    """
    vp = jax.tree_util.tree_map(jnp.asarray, vp)  # the vehicle functions pick numpy for numpy leaves
    m = vp.m_rb + vp.m_a
    a, u = jnp.asarray(ACTUATED), jnp.asarray(UNACTUATED)
    f = model_forces(vp, nu_r, q)
    m_aa, m_au = m[a][:, a], m[a][:, u]
    m_ua, m_uu = m[u][:, a], m[u][:, u]
    nu_dot_u = ldl_solve(m_uu, f[u] - m_ua @ nu_r_dot_a)  # M_uu is SPD (a diagonal block of M)
    tau = m_aa @ nu_r_dot_a + m_au @ nu_dot_u - f[a]
    return tau, nu_dot_u


@pytree_dataclass
class ModelBasedParams:
    """``model`` (controller's vehicle model), ``attitude`` (Λ as gains, latch, max rates),
    ``sliding_gain`` K_s (4: N/(m/s), N·m/(rad/s)), ``ref_time_constant`` (4, s), ``max_speed`` (m/s),
    ``dt`` (s), ``reversal_band`` (N, :func:`mauv.control.rate.reversal_hysteresis`); ``law``
    'segmented' or 'full' (static)."""

    model: VehicleParams
    attitude: att.AttitudeParams
    sliding_gain: Array
    ref_time_constant: Array
    max_speed: Array
    dt: Array
    reversal_band: Array
    law: str = static_field(default="segmented")


@pytree_dataclass
class ModelBasedState:
    attitude: att.AttitudeState
    reference: Array
    started: Array
    direction: Array


def model_based_init(p: ModelBasedParams) -> ModelBasedState:
    return ModelBasedState(attitude=att.attitude_init(), reference=jnp.zeros(4), started=jnp.asarray(0.0),
                           direction=jnp.zeros(p.model.thrusters.spin.shape, dtype=float))


def model_based_step(p: ModelBasedParams, s: ModelBasedState, attitude_setpoint, surge_setpoint, attitude, rates,
                     velocity, battery_voltage):
    """One update → (state, outputs: throttle, wrench_request, wrench_achieved, velocity_reference (4),
    pitch_yaw_scale, error_angle)."""
    q = attitude / jnp.linalg.norm(attitude)
    q_d = attitude_setpoint / jnp.linalg.norm(attitude_setpoint)
    q_d = jnp.where(jnp.all(jnp.isfinite(q_d)), q_d, q)
    rates = jnp.where(jnp.isfinite(rates), rates, 0.0)
    velocity = jnp.where(jnp.isfinite(velocity), velocity, 0.0)
    step = att.segmented_step if p.law == "segmented" else att.full_step
    att_state, omega_r, info = step(p.attitude, s.attitude, q, q_d, rates)
    u_d = jnp.clip(jnp.where(jnp.isfinite(surge_setpoint), surge_setpoint, 0.0), -p.max_speed, p.max_speed)
    target = jnp.concatenate([jnp.reshape(u_d, (1,)), omega_r])
    r0 = jnp.where(s.started > 0, s.reference, target * 0.0)
    r1 = r0 + (1.0 - jnp.exp(-p.dt / p.ref_time_constant)) * (target - r0)
    r_dot = (r1 - r0) / p.dt
    r_mid = 0.5 * (r0 + r1)
    nu_r = jnp.concatenate([r_mid[:1], velocity[1:3], r_mid[1:]])
    tau_ff, _ = inverse_dynamics(p.model, nu_r, r_dot, q)
    nu_a = jnp.concatenate([velocity[:1], rates])
    request = tau_ff - p.sliding_gain * (nu_a - r0)
    tp = p.model.thrusters
    v_batt = jnp.where(jnp.isfinite(battery_voltage), battery_voltage, 0.0)
    v_a = advance_speeds(tp, velocity, rates)
    lower, upper = wrench_limits(tp, *thrust_limits(tp, v_batt, v_a))
    request = jnp.clip(jnp.where(jnp.isfinite(request), request, 0.0), lower, upper)
    mix = compensate(tp, request, v_batt, v_a, s.direction, p.reversal_band)
    state = ModelBasedState(attitude=att_state, reference=r1, started=jnp.asarray(1.0), direction=mix.direction)
    outputs = {
        "throttle": mix.throttle,
        "wrench_request": request,
        "wrench_achieved": mix.achieved,
        "velocity_reference": r0,
        "pitch_yaw_scale": mix.pitch_yaw_scale,
        "error_angle": info["error_angle"],
    }
    return state, outputs
