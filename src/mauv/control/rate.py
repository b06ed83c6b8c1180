"""Rate loop (thesis §9.1): PID + feed-forward per axis, gated integrator, filtered derivative,
torque limits at the present battery voltage, and thruster compensation (Algorithm 4, corrected).

Frames and units: body rates ω = [p, q, r] (rad/s, body frame, from the rate estimator), torques
N·m about the body axes, surge force N, battery voltage V, throttles in [−1, 1].

Per axis (:func:`pid_step`, used by the rate loop for roll/pitch/yaw and by :mod:`mauv.control.surge`):

* **Reference model** (two-degree-of-freedom design, :mod:`mauv.control.tuning`): the reference
  r follows the set-point through a first-order lag of T_r = T − τ_m, discretised exactly,
  r_{k+1} = r_k + (1 − e^{−dt/T_r})(ω_sp − r_k).
* **Feed-forward** from the first-order rate dynamics of the axis (§9.1):
  τ_ff = J (r_{k+1} − r_k)/dt + [D(ν_r)ν_r − τ_lift(ν_r) + g(q)]_axis, with ν_r the reference
  rates and the measured surge speed, damping and lift from :mod:`mauv.vehicle.damping` and the
  restoring moment from :mod:`mauv.vehicle.hydrostatics` at the estimated attitude. Roll, driven
  only by the propellers' reaction torques and held by W·BG, is where this matters most.
* **Model output** y: r passed through the rotor lag τ_m — the rate the plant should have when
  driven by the feed-forward of r. Nominally ω = y, and y's step response has the first moment
  T_r + τ_m = T, the designed closed-loop time constant.
* **Feedback** u = K_p e + K_i I + K_d D on e = y − ω (gains from :func:`tuning.place_pid`).
  Derivative through a first-order filter: D_k = a D_{k−1} + (1−a)(e_k − e_{k−1})/dt,
  a = e^{−2π f_c dt}.
* **Integrator gating** (§9.1, both of the thesis' conditions plus the hard limit): I integrates
  only while the axis has a non-zero set-point (|ω_sp| > ``setpoint_deadband``; can be switched
  off with ``gate_on_setpoint = 0``) and the axis is not saturated — neither clipped by the torque
  limit nor reduced by the mixer on the previous step; and |K_i I| ≤ ``integrator_limit``.
* **Torque limits**: the output is clipped to what the thrusters can produce on that axis alone
  at the measured battery voltage (:func:`wrench_limits`).

Thruster compensation (:func:`compensate`, Algorithm 4 as corrected in ERRATA): the set-points
[X, K, M, N] go through the priority mixer (:func:`mauv.control.mixer.priority_mix`), which
returns per-thruster thrusts T_i — their reaction torques Q_i = κT_i supply the roll torque, so
the "thrust per thruster" and "torque per thruster" lines of Algorithm 4 are one number per rotor.
A spin-direction hysteresis (:func:`reversal_hysteresis`, not in the thesis) holds a rotor at zero
instead of reversing it for a request inside ``reversal_band`` the other way. Each T_i is then
mapped thrust → rotor speed → motor voltage → throttle = V/V_battery with the
inverse thruster model (:func:`mauv.vehicle.thrusters.throttle_for_thrust`) at the present advance
speed and the *measured* battery voltage. The thesis superimposes per-axis voltages
(V_thrust ± V_roll ± V_pitch ± V_yaw); thrust is not linear in voltage, so mauv superimposes in
thrust, where the allocation is linear, and inverts the nonlinear map once per rotor.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from mauv.control.mixer import axis_allocation, priority_mix, thrust_limits
from mauv.core import quaternion as quat
from mauv.core.pytree import pytree_dataclass
from mauv.vehicle import thrusters
from mauv.vehicle.damping import damping_force, lift_forces
from mauv.vehicle.hydrostatics import restoring_forces
from mauv.vehicle.params import ThrusterParams, VehicleParams

Array = Any


@pytree_dataclass
class PIDParams:
    """Per-axis PID + reference-model parameters; every field has shape (m,) for m axes.

    ``ref_time_constant`` T_r = T − τ_m (s); ``lag_time_constant`` τ_m (s); ``inertia`` J for the feed-forward (kg·m² or kg);
    ``integrator_limit`` bound on |K_i I| (output units); ``derivative_coefficient`` a of the
    derivative filter; ``setpoint_deadband`` (set-point units); ``gate_on_setpoint`` 1.0 to apply
    the thesis' non-zero-set-point condition, 0.0 to integrate whenever unsaturated; ``dt`` the
    loop period (s, scalar).
    """

    kp: Array
    ki: Array
    kd: Array
    ref_time_constant: Array
    lag_time_constant: Array
    inertia: Array
    integrator_limit: Array
    derivative_coefficient: Array
    setpoint_deadband: Array
    gate_on_setpoint: Array
    dt: Array


@pytree_dataclass
class PIDState:
    """Reference r, model output y, integral I = Σe·dt, filtered derivative D, previous error, saturation flags, started."""

    reference: Array
    model_output: Array
    integral: Array
    derivative: Array
    previous_error: Array
    saturated: Array
    started: Array


def pid_init(p: PIDParams) -> PIDState:
    z = jnp.zeros_like(jnp.asarray(p.kp, dtype=float))
    return PIDState(reference=z, model_output=z, integral=z, derivative=z, previous_error=z, saturated=z, started=jnp.asarray(0.0))


def reference_step(p: PIDParams, s: PIDState, setpoint):
    """Reference model (exact discretisation) → (r_k, r_{k+1}, ṙ, y_k, y_{k+1}).

    r follows the set-point with T_r; y follows r with the rotor lag τ_m (``lag_time_constant``):
    y is the response the model predicts for the plant driven by the feed-forward of r, and is
    what the feedback compares the measurement with.
    """
    started = s.started > 0
    r0 = jnp.where(started, s.reference, setpoint * 0.0)
    y0 = jnp.where(started, s.model_output, setpoint * 0.0)
    alpha = 1.0 - jnp.exp(-p.dt / p.ref_time_constant)
    r1 = r0 + alpha * (setpoint - r0)
    # y' = (r − y)/τ_m with r ramping linearly from r0 to r1 over the step (exact for that input)
    beta = jnp.exp(-p.dt / p.lag_time_constant)
    slope = (r1 - r0) / p.dt
    y1 = r1 - slope * p.lag_time_constant + (y0 - r0 + slope * p.lag_time_constant) * beta
    return r0, r1, slope, y0, y1


def pid_step(p: PIDParams, s: PIDState, setpoint, refs, measurement, feedforward, lower, upper,
             mixer_saturated=None):
    """One update of the gated PID + feed-forward; returns (state, output, unclipped output).

    ``refs`` is the tuple of :func:`reference_step`; the error is e = y_k − measurement;
    ``feedforward`` is the
    model term for the interval; ``lower``/``upper`` the per-axis output limits; ``mixer_saturated``
    (m,) flags axes the mixer reduced on the previous step (gating condition 2).
    """
    _, reference_next, _, model_output, model_output_next = refs
    e = model_output - measurement
    prev_e = jnp.where(s.started > 0, s.previous_error, e)
    a = p.derivative_coefficient
    deriv = a * s.derivative + (1.0 - a) * (e - prev_e) / p.dt
    unclipped = feedforward + p.kp * e + p.ki * s.integral + p.kd * deriv
    out = jnp.clip(unclipped, lower, upper)
    clipped = (unclipped > upper) | (unclipped < lower)
    sat = clipped if mixer_saturated is None else clipped | (mixer_saturated > 0)
    commanded = (jnp.abs(setpoint) > p.setpoint_deadband) | (p.gate_on_setpoint <= 0)
    gate = commanded & ~sat
    integral = s.integral + jnp.where(gate, e * p.dt, 0.0)
    limit = p.integrator_limit / jnp.where(p.ki > 0, p.ki, 1.0)
    integral = jnp.where(p.ki > 0, jnp.clip(integral, -limit, limit), 0.0)
    state = PIDState(reference=reference_next, model_output=model_output_next, integral=integral, derivative=deriv, previous_error=e,
                     saturated=sat.astype(e.dtype), started=jnp.asarray(1.0))
    return state, out, unclipped


# ------------------------------------------------------------------ limits and compensation


def _safe_voltage(v):
    return jnp.where(v > 0.0, v, 1.0)


def wrench_limits(tp: ThrusterParams, t_min, t_max):
    """(lower, upper) (4,) of each of [X, K, M, N] commanded alone within the thrust box.

    For axis k the thrusts are s·A⁺e_k (A with the direction pattern of that request, so κ is the
    reverse ratio for reversed rotors); the largest s that keeps every T_i in [T_min,i, T_max,i]
    is the limit. At 0 V both limits are 0.
    """
    eye = jnp.eye(4)

    def one(direction):
        fwd = axis_allocation(tp, jnp.zeros_like(tp.spin, dtype=bool))
        col0 = jnp.linalg.pinv(fwd) @ direction
        col = jnp.linalg.pinv(axis_allocation(tp, col0 < 0.0)) @ direction
        pos = jnp.where(col > 1e-12, t_max / jnp.where(col > 1e-12, col, 1.0), jnp.inf)
        neg = jnp.where(col < -1e-12, t_min / jnp.where(col < -1e-12, col, 1.0), jnp.inf)
        return jnp.maximum(jnp.min(jnp.minimum(pos, neg)), 0.0)

    upper = jnp.stack([one(eye[k]) for k in range(4)])
    lower = -jnp.stack([one(-eye[k]) for k in range(4)])
    return lower, upper


def advance_speeds(tp: ThrusterParams, velocity, rates):
    """Advance speed of each thruster from the estimated body velocity and rates (eq. 5.24)."""
    b_hat = thrusters.allocation_matrix(tp.position, tp.direction, tp.spin)
    return thrusters.axial_inflow(b_hat, jnp.concatenate([velocity, rates]))


@pytree_dataclass
class Compensation:
    """Result of :func:`compensate`: ``throttle`` (n, [−1, 1]), the applied per-rotor ``thrust`` (n, N)
    and the wrench it produces in steady state, ``achieved`` [X, K, M, N]; ``mixed`` the priority
    mixer's wrench before the reversal hysteresis held any rotor (what the thrusters *could* do:
    the rate loop's saturation test reads it), ``pitch_yaw_scale`` λ* and the latched spin
    ``direction`` (n: +1 forward, −1 reverse, 0 not yet started) to carry to the next update."""

    throttle: Array
    thrust: Array
    achieved: Array
    mixed: Array
    pitch_yaw_scale: Array
    direction: Array


def reversal_hysteresis(direction, thrust, band):
    """Spin-direction hysteresis of each rotor → (direction, applied thrust) (n each).

    A rotor keeps its latched direction d until the mixer asks for more than ``band`` (N) of thrust
    the other way (d·T < −band), or, not yet started (d = 0), for more than ``band`` either way;
    while a request in the other direction is inside the band the rotor is commanded zero thrust
    instead of reversing. Noise in the torque request around a rotor's zero crossing (the thrust →
    speed map is a square root there, so a few mN·m of noise are ±0.1 of throttle) then no longer
    reverses the motor on every sample — the motor-command jitter of thesis §9.1 ("rapid reversal
    of motor commands, inducing jitter, energy loss ... and degrading the high speed motor
    bearings") — and a real braking reversal happens once. The cost is a wrench error of at most
    ``band`` per rotor while a rotor is held, which the feedback removes; ``band`` = 0 is the plain
    allocation (every sign change passes).
    """
    flip = jnp.where(direction == 0, jnp.abs(thrust) > band, direction * thrust < -band)
    direction = jnp.where(flip, jnp.sign(thrust), direction)
    return direction, jnp.where(direction * thrust > 0.0, thrust, 0.0)


def compensate(tp: ThrusterParams, request, battery_voltage, v_a, direction=None, reversal_band=0.0) -> Compensation:
    """Algorithm 4 (corrected): [X, K, M, N] → priority mix → reversal hysteresis → per-rotor thrust
    → ω → V → throttle.

    ``direction``: the latched spin directions of the previous update (:func:`reversal_hysteresis`;
    None: none latched); ``reversal_band`` (N). Never returns NaN or throttles outside [−1, 1]: a
    non-finite request is treated as zero and a dead battery (V ≤ 0) gives zero thrust limits,
    hence zero throttles.
    """
    request = jnp.where(jnp.isfinite(request), request, 0.0)
    v_batt = jnp.where(jnp.isfinite(battery_voltage), battery_voltage, 0.0)
    t_min, t_max = thrust_limits(tp, v_batt, v_a)
    mix = priority_mix(tp, request, t_min, t_max)
    if direction is None:
        direction = jnp.zeros_like(mix.thrust)
    direction, thrust = reversal_hysteresis(direction, mix.thrust, reversal_band)
    throttle = thrusters.throttle_for_thrust(tp, thrust, v_a, _safe_voltage(v_batt))
    throttle = jnp.where((v_batt > 0.0) & jnp.isfinite(throttle), throttle, 0.0)
    achieved = axis_allocation(tp, thrust < 0.0) @ thrust
    return Compensation(throttle=jnp.clip(throttle, -1.0, 1.0), thrust=thrust, achieved=achieved, mixed=mix.achieved,
                        pitch_yaw_scale=mix.pitch_yaw_scale, direction=direction)


# ------------------------------------------------------------------ the rate controller


@pytree_dataclass
class RateParams:
    """Rate loop: the roll/pitch/yaw :class:`PIDParams` and the controller's vehicle model.

    ``model`` is the vehicle model the feed-forward and the compensation use (design values; it
    may differ from the simulated plant). ``restoring_compensation`` 1.0 adds g(q) to the
    feed-forward (needs the attitude estimate), 0.0 leaves the restoring moment to the integrator.
    ``setpoint_hold`` (s): period of the rate set-point's producer, for :func:`interpolate_setpoint`.
    ``reversal_band`` (N): the rotors' spin-direction hysteresis (:func:`reversal_hysteresis`).
    """

    pid: PIDParams
    model: VehicleParams
    restoring_compensation: Array
    setpoint_hold: Array
    reversal_band: Array


@pytree_dataclass
class RateState:
    """PID state, the set-point interpolation (ramp from ``sp_from`` to ``sp_to``, ``phase`` ∈ [0, 1])
    and the rotors' latched spin ``direction`` (n)."""

    pid: PIDState
    sp_from: Array
    sp_to: Array
    phase: Array
    direction: Array


def interpolate_setpoint(s: RateState, setpoint, dt, hold):
    """First-order hold of a slower set-point stream (e.g. the 100 Hz attitude loop into 250 Hz).

    A new sample (a value different from the last one) starts a ramp from the value in use to the
    new sample over ``hold`` seconds (the producer's period; 0 disables). A held sample then is a
    ramp, not a staircase: the reference model's feed-forward J ṙ would otherwise turn each stair
    into a torque pulse (a sawtooth at the producer's rate that reverses lightly loaded rotors).
    Returns (state, set-point to use).
    """
    current = s.sp_from + s.phase * (s.sp_to - s.sp_from)
    new = jnp.any(setpoint != s.sp_to)
    sp_from = jnp.where(new, current, s.sp_from)
    phase = jnp.where(new, 0.0, s.phase)
    phase = jnp.where(hold > 0, jnp.minimum(phase + dt / jnp.where(hold > 0, hold, 1.0), 1.0), 1.0)
    used = sp_from + phase * (setpoint - sp_from)
    return RateState(pid=s.pid, sp_from=sp_from, sp_to=setpoint, phase=phase, direction=s.direction), used


def rate_feedforward(vp: VehicleParams, ref_rates, ref_rates_dot, surge_speed, attitude, restoring, rates=None):
    """τ_ff (3) = J ṙ + [D(ν_r)ν_r − τ_lift(ν_r) + c·g(q̂)]_{K,M,N} with ν_r = [u, 0, 0, r] (N·m).

    q̂ is the attitude predicted one rotor time constant ahead, q ⊗ exp(ω τ_m) (eq. 6.16), so the
    restoring compensation arrives when the moment it cancels does (lead for the rotor lag).
    """
    m = vp.m_rb + vp.m_a
    j = jnp.diagonal(m)[3:]
    nu = jnp.concatenate([jnp.stack([surge_speed, 0.0 * surge_speed, 0.0 * surge_speed]), ref_rates])
    static = damping_force(vp.d_lin, vp.d_quad, nu) - lift_forces(vp.lift_matrix, nu)
    if rates is not None:
        attitude = quat.integrate(attitude, rates, jnp.mean(vp.thrusters.time_constant))
    g = restoring_forces(attitude, vp.weight, vp.buoyancy, vp.r_g, vp.r_b)
    return j * ref_rates_dot + static[3:] + restoring * g[3:]


def rate_init(p: RateParams) -> RateState:
    z = jnp.zeros(3)
    return RateState(pid=pid_init(p.pid), sp_from=z, sp_to=z, phase=jnp.asarray(1.0),
                     direction=jnp.zeros(p.model.thrusters.spin.shape, dtype=float))


def rate_step(p: RateParams, rs: RateState, rate_setpoint, thrust_setpoint, rates, velocity, attitude, battery_voltage):
    """One rate-loop update. Returns (state, outputs) with outputs

    ``throttle`` (n), ``wrench_request`` [X, K, M, N] (what the PID asked, after the per-axis
    limits), ``wrench_achieved`` (what the mixed thrusts produce in steady state), ``torque_limit_low``
    / ``torque_limit_high`` (3), ``pitch_yaw_scale`` (mixer λ*), ``rate_reference`` (3, the model
    output y the gyro rates should follow).
    """
    tp = p.model.thrusters
    rate_setpoint = jnp.where(jnp.isfinite(rate_setpoint), rate_setpoint, 0.0)
    rs, rate_setpoint = interpolate_setpoint(rs, rate_setpoint, p.pid.dt, p.setpoint_hold)
    s = rs.pid
    rates = jnp.where(jnp.isfinite(rates), rates, 0.0)
    velocity = jnp.where(jnp.isfinite(velocity), velocity, 0.0)
    v_batt = jnp.where(jnp.isfinite(battery_voltage), battery_voltage, 0.0)
    v_a = advance_speeds(tp, velocity, rates)
    t_min, t_max = thrust_limits(tp, v_batt, v_a)
    lower, upper = wrench_limits(tp, t_min, t_max)
    refs = reference_step(p.pid, s, rate_setpoint)
    r0, r1, r_dot, y0, _ = refs
    ff = rate_feedforward(p.model, 0.5 * (r0 + r1), r_dot, velocity[0], attitude, p.restoring_compensation, rates)
    state, torque, _ = pid_step(p.pid, s, rate_setpoint, refs, rates, ff, lower[1:], upper[1:], s.saturated)
    surge = jnp.clip(jnp.where(jnp.isfinite(thrust_setpoint), thrust_setpoint, 0.0), lower[0], upper[0])
    request = jnp.concatenate([jnp.reshape(surge, (1,)), torque])
    mix = compensate(tp, request, v_batt, v_a, rs.direction, p.reversal_band)
    scale = jnp.maximum(jnp.abs(upper[1:]), 1e-9)
    # saturation = the thrusters could not do it (the mixer), not a rotor held by the hysteresis
    mixer_sat = jnp.abs(mix.mixed[1:] - request[1:]) > 1e-6 * scale
    state = PIDState(reference=state.reference, model_output=state.model_output, integral=state.integral, derivative=state.derivative,
                     previous_error=state.previous_error,
                     saturated=jnp.maximum(state.saturated, mixer_sat.astype(state.saturated.dtype)),
                     started=state.started)
    state = RateState(pid=state, sp_from=rs.sp_from, sp_to=rs.sp_to, phase=rs.phase, direction=mix.direction)
    outputs = {
        "throttle": mix.throttle,
        "wrench_request": request,
        "wrench_achieved": mix.achieved,
        "torque_limit_low": lower[1:],
        "torque_limit_high": upper[1:],
        "pitch_yaw_scale": mix.pitch_yaw_scale,
        "rate_reference": y0,
    }
    return state, outputs
