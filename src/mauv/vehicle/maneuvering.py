"""Steady manoeuvres of the vehicle model: the sideslip a steady turn needs.

A hull without a sway actuator turns on a circle of radius R at surge u only if its own
hydrodynamics supply the lateral force: in the body-frame sway equation (Fossen, *Handbook of
Marine Craft Hydrodynamics and Motion Control*, 2011, eq. 6.42 with ν̇ = 0) the Coriolis term
m₁₁ u r (r = u/R, m₁₁ the surge mass with added mass) must be balanced by the sway damping and
the fins' and ducts' lift of a sideslip velocity v. :func:`steady_turn_sideslip` solves that
balance for v and returns the angle β = atan(−v/u) by which the nose must point into the turn.
The yaw moment is left to the thrusters (they can produce it; they cannot produce sway force).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from mauv.vehicle.damping import damping_force, lift_forces
from mauv.vehicle.rigid_body import coriolis_force


def sway_residual(vp, speed: float, yaw_rate: float, sway: float) -> float:
    """Sway component (N) of C(ν)ν + D(ν)ν − τ_lift(ν) at ν = (u, v, 0, 0, 0, r): zero in a steady
    turn without sway actuation. ``vp``: :class:`~mauv.vehicle.params.VehicleParams`."""
    mass = np.asarray(vp.m_rb, float) + np.asarray(vp.m_a, float)
    nu = np.array([speed, sway, 0.0, 0.0, 0.0, yaw_rate])
    total = (np.asarray(coriolis_force(mass, nu)) + np.asarray(damping_force(np.asarray(vp.d_lin), np.asarray(vp.d_quad), nu))
             - np.asarray(lift_forces(np.asarray(vp.lift_matrix), nu)))
    return float(total[1])


def steady_turn_sideslip(vp, speed: float, radius: float) -> float:
    """Sideslip angle β (rad, positive: nose into the turn) of a steady turn at surge ``speed``
    (m/s, > 0) on a circle of ``radius`` (m, > 0): the root v of :func:`sway_residual` with
    r = u/R (scipy brentq, bracket |v| ≤ 10 u), β = atan(−v/u)."""
    if not (math.isfinite(speed) and speed > 0 and math.isfinite(radius) and radius > 0):
        raise ValueError(f"steady_turn_sideslip: speed = {speed}, radius = {radius}: both must be finite and > 0")
    rate = speed / radius
    v = brentq(lambda sway: sway_residual(vp, speed, rate, sway), -10.0 * speed, 10.0 * speed, xtol=1e-12)
    return math.atan2(-v, speed)
