"""The plant ẋ = f(x, u, τ_ext) of one vehicle (thesis Algorithm 2, eqs. 2.5, 5.40, 6.13).

State x (``PlantState``): NED position p (3, m), attitude q (4, body→NED), body velocity
ν = [u, v, w, p, q, r] (6), rotor speeds ω (n, rad/s), battery charge drawn (C).
τ_lift is the lift of the fins and thruster ducts.
Input u: throttles (n, in [−1, 1]) and an external body-frame wrench τ_ext (6, N and N·m) through
which later rooms add wall contact, in-pipe hydrodynamics and currents; optionally an external rotor
acceleration ω̇_ext (n, rad/s², added to the rotor lag: an ESC/speed-loop disturbance, used by
:mod:`mauv.sim.disturbance` for Monte-Carlo truths).

    M ν̇ = τ_thrusters(ω, ν) + τ_lift(ν) + τ_ext − C(ν)ν − D(ν)ν − g(q)   (Fossen; thesis eq. 5.40)
    ṗ = R(q) ν₁,  q̇ = ½ q ⊗ [0, ν₂]                                 (ERRATA eq. 5.41, 6.13)
    ω̇ = (ω_sp(throttle·V_bus) − ω)/τ + ω̇_ext,  q̇_charge = I_battery   (eqs. 5.25–5.27, 5.33)

Integrated by fixed-step RK4 (default 1 kHz) with the quaternion renormalised after each step.
"""

from __future__ import annotations

from typing import Any

from mauv.core import quaternion as quat
from mauv.core.integrators import rk4_step
from mauv.core.pytree import pytree_dataclass, replace
from mauv.core.xp import namespace
from mauv.vehicle import battery, thrusters
from mauv.vehicle.damping import damping_force, lift_forces
from mauv.vehicle.hydrostatics import restoring_forces
from mauv.vehicle.params import VehicleParams
from mauv.vehicle.rigid_body import coriolis_force, kinetic_energy

Array = Any


@pytree_dataclass
class PlantState:
    """Plant state (see module docstring). ``charge`` is the charge drawn from the pack, in C."""

    position: Array
    attitude: Array
    velocity: Array
    rotor_speed: Array
    charge: Array


def rest_state(vp: VehicleParams, position=None, attitude=None, velocity=None) -> PlantState:
    """A vehicle at rest (or at the given pose/velocity) with stopped rotors and a full pack."""
    xp = namespace(vp)
    return PlantState(
        position=xp.zeros(3) if position is None else xp.asarray(position, dtype=float),
        attitude=xp.asarray([1.0, 0.0, 0.0, 0.0]) if attitude is None else xp.asarray(attitude, dtype=float),
        velocity=xp.zeros(6) if velocity is None else xp.asarray(velocity, dtype=float),
        rotor_speed=xp.zeros_like(vp.thrusters.spin, dtype=float),
        charge=xp.asarray(0.0),
    )


def mass_matrix(vp: VehicleParams):
    """M = M_RB + M_A (thesis eq. 2.6)."""
    return vp.m_rb + vp.m_a


def plant_derivative(vp: VehicleParams, x: PlantState, throttle, wrench_ext, rotor_accel_ext=None):
    """ẋ = f(x, u, τ_ext[, ω̇_ext]) and the signals that describe x (see module docstring).

    Returns ``(PlantState of derivatives, outputs dict)``.
    """
    xp = namespace(vp, x, throttle, wrench_ext)
    tp, bp = vp.thrusters, vp.battery
    throttle = xp.clip(throttle, -1.0, 1.0)
    omega = x.rotor_speed
    nu = x.velocity

    soc = battery.state_of_charge(bp, x.charge)
    ocv = battery.open_circuit_voltage(bp, soc)
    v_bus = battery.bus_voltage(bp, tp, soc, ocv, throttle, omega)
    i_bus = battery.bus_current(bp, ocv, v_bus)
    v_motor = throttle * v_bus
    omega_sp = thrusters.speed_setpoint(tp, v_motor)
    # with the protection open the ESCs are off and the windings float: no current
    i_motor = xp.where(v_bus > 0.0, thrusters.motor_current(tp, v_motor, omega), 0.0)

    b_hat = thrusters.allocation_matrix(tp.position, tp.direction, tp.spin)
    v_a = thrusters.axial_inflow(b_hat, nu)
    thrust, torque = thrusters.thrust_torque(tp, omega, v_a)
    tau_thr = thrusters.thruster_wrench(b_hat, thrust, torque)

    m_total = mass_matrix(vp)
    rhs = (
        tau_thr
        + wrench_ext
        + lift_forces(vp.lift_matrix, nu)
        - coriolis_force(m_total, nu)
        - damping_force(vp.d_lin, vp.d_quad, nu)
        - restoring_forces(x.attitude, vp.weight, vp.buoyancy, vp.r_g, vp.r_b)
    )
    # ν̇ = M⁻¹ rhs as a real product, not xp.matvec (perf): XLA then materialises rhs once instead
    # of recomputing it inside each of the 6 outputs (batched plant ≈ 1.2× faster on CPU).
    nu_dot = (vp.m_inv @ rhs[..., None])[..., 0]

    deriv = PlantState(
        position=quat.rotate(x.attitude, nu[..., :3]),
        attitude=quat.derivative(x.attitude, nu[..., 3:]),
        velocity=nu_dot,
        rotor_speed=thrusters.rotor_acceleration(tp, omega_sp, omega)
        + (0.0 if rotor_accel_ext is None else rotor_accel_ext),
        charge=i_bus,
    )
    p_elec = v_motor * i_motor
    p_shaft = torque * omega
    outputs = {
        "position": x.position,
        "attitude": x.attitude,
        "euler": quat.to_euler(x.attitude),
        "velocity": nu,
        "acceleration": nu_dot,
        "rotor_speed": omega,
        "rotor_speed_setpoint": omega_sp,
        "throttle": throttle,
        "advance_speed": v_a,
        "thrust": thrust,
        "shaft_torque": torque,
        "wrench_thrusters": tau_thr,
        "motor_voltage": v_motor,
        "motor_current": i_motor,
        "electrical_power": p_elec,
        "shaft_power": p_shaft,
        "thruster_efficiency": xp.where(p_elec > 1e-6, p_shaft / xp.where(p_elec > 1e-6, p_elec, 1.0), 0.0),
        "battery_voltage": v_bus,
        "battery_current": i_bus,
        "battery_ocv": ocv,
        "battery_charge": x.charge,
        "battery_soc": soc,
        "kinetic_energy": kinetic_energy(m_total, nu),
    }
    return deriv, outputs


def plant_step(vp: VehicleParams, x: PlantState, throttle, wrench_ext, dt, rotor_accel_ext=None):
    """One RK4 step of the plant with inputs held (zero-order hold); quaternion renormalised.

    Returns ``(x_{k+1}, outputs_k)`` where the outputs describe x_k and the inputs u_k.
    """
    new, outputs = rk4_step(lambda s: plant_derivative(vp, s, throttle, wrench_ext, rotor_accel_ext), x, dt)
    return replace(new, attitude=quat.normalize(new.attitude)), outputs


#: Component labels of the vector outputs, for log columns.
OUTPUT_LABELS = {
    "position": ("n", "e", "d"),
    "attitude": ("w", "x", "y", "z"),
    "euler": ("roll", "pitch", "yaw"),
    "velocity": ("u", "v", "w", "p", "q", "r"),
    "acceleration": ("u", "v", "w", "p", "q", "r"),
    "wrench_thrusters": ("x", "y", "z", "k", "m", "n"),
}
