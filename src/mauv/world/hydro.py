"""In-pipe hydrodynamics: blockage drag augmentation, lateral forces, and a bulk flow (thesis §5.3.1).

All of it enters the plant as an extra body wrench τ_world (``mauv.world.plant``), on top of the
open-water model of ``mauv.vehicle`` (damping D(ν)ν, fin/duct lift, added mass). Frames: NED and
body as in docs/model.md; t is the unit pipe tangent at the vehicle, R(q) body→NED.

**Bulk flow** (optional). The pipe's bulk mean speed U_mean (signed along t, from the world file)
has the turbulent 1/7-power profile u(r) = U_max (1 − r/R)^{1/7}, for which the area mean is
exactly U_mean = 2∫₀¹(1 − ρ)^{1/7}ρ dρ · U_max = (49/60) U_max. The vehicle sees the value at
its origin's radial offset r (a point value: the hull averages the profile over its frontal
disc, so a centred vehicle sees somewhat less than 60/49 U_mean). With ν_c = [R(q)ᵀ u(r) t; 0],
ν_r = ν − ν_c, the open-water hydrodynamics act on the relative velocity (Fossen 2011 §10.3,
irrotational current, constant over the tick):

    τ_flow = [D(ν)ν − D(ν_r)ν_r] + [τ_lift(ν_r) − τ_lift(ν)] + [C_A(ν)ν − C_A(ν_r)ν_r] + M_A ν̇_c,
    ν̇_c = [−ω × v_c; 0]     (a current constant in NED, seen from the rotating body)

so that the plant's own −D(ν)ν + τ_lift(ν) − C_A(ν)ν become their relative-velocity forms. The
thrusters' advance speed still uses ν (the plant computes it; see the report).

**Blockage drag** (Figs. 5.5–5.6). In the pipe the water displaced by the hull must pass through
the annulus, faster than the vehicle (continuity, U_gap = U/(1 − β)), with β = A_f(ψ)/(πR²) the
blockage ratio: the hull's frontal area projected on the pipe cross-section over the pipe area.
For the spheroid (a along body x, b = c) tilted by ψ from t,

    A_f(ψ) = π b √(b² cos²ψ + a² sin²ψ)          (projection of an ellipsoid along t)

so β grows with pitch and yaw relative to the pipe axis. The axial drag is the open-water drag
times

    f(β, U) = 1 + w(U)·[(1 − β)^{−2} − 1],      w(U) = w₁ (U_c/1 m/s)^{−s},  U_c = clip(|u_a|, U_lo, U_hi)

— the continuity (Maskell-type, q_gap/q = (1 − β)^{−2}) blockage term, with a Reynolds-dependent
weight w (U ∝ Re at fixed length and viscosity) for how much of the annulus' dynamic-pressure rise
turns into drag. w₁ and s are fitted to the two thesis points for R1 (β₀ = (60/80)² = 0.5625 in the
160 mm pipe): +70 % at 2.0 m/s and +130 % at 0.125 m/s (§5.3.1: "ranges between 70 % and 130 % …
increases with decreasing stream velocity"). Fit: w(2.0) = 0.7/4.224, w(0.125) = 1.3/4.224, so
s = ln(1.3/0.7)/ln 16 = 0.2233 and w₁ = 0.1934. Outside the CFD range (U_lo = 0.125, U_hi = 4 m/s,
Table 5.1) the weight is held. The augmentation is (f − 1) times the open-water translational drag
on the relative velocity, −D₁(ν_r)ν_r, so at ψ = 0 it is (f − 1) times the surge drag and the
cross-flow components of a tilted or side-slipping vehicle are amplified alike. It acts at the
body origin (no moment).

**Lateral forces** (Fig. 5.7 discussion: "the radial hydrodynamic force becomes larger and expels
the vehicle toward the pipe wall"). Two assumed terms on q = ½ρ u_a², with u_a = t·R(q)v_r the
axial relative speed and A₀ = π b² the level frontal area:

- misalignment: F_ψ = C_ψ ½ρ A₀ |u_a| u_a (x·t)(x − (x·t)t), x = R(q)e₁ the body x axis in NED:
  magnitude C_ψ q A₀ sin ψ cos ψ, pointing to the side the *leading* end points at (the nose
  going forward, the tail in reverse), smooth in every variable;
- eccentricity: F_e = C_e q A₀ min(|e|/g₀, 1.5) ê, e the origin's offset from the centerline,
  g₀ = R − b the concentric radial gap: pushes an off-centre vehicle further off (negative
  stiffness).

C_ψ = 0.4 and C_e = 0.15 are assumptions (the CFD figures were lost in extraction): at 10°
misalignment or at half the radial gap each is ≈ 20 % of R1's in-pipe axial drag. Both act at
the body origin. Neglected: near-wall lift and squeeze-film forces, the thrusters' jets reflected
from the wall (§5.3.1 names them as significant and unmodelled), bends and tees (the local
primitive's radius and tangent are used everywhere), rectangular sections (treated as round of
the query's radius).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mauv.core import quaternion as quat
from mauv.core.pytree import pytree_dataclass, static_field
from mauv.core.xp import cross, namespace
from mauv.vehicle.damping import damping_force, lift_forces
from mauv.vehicle.rigid_body import coriolis_force

Array = Any

#: Thesis §5.3.1: increase of R1's surge drag in the 160 mm pipe over open water, (speed m/s, increase).
THESIS_DRAG_POINTS = ((2.0, 0.70), (0.125, 1.30))
#: R1's blockage in the 160 mm ID pipe, (b/R)² with b = 60 mm, R = 80 mm.
THESIS_BLOCKAGE = (60.0 / 80.0) ** 2
#: CFD speed range of Table 5.1 (m/s), where the weight w(U) is fitted.
CFD_SPEED_RANGE = (0.125, 4.0)
#: Assumed lateral-force coefficients (module docstring).
MISALIGNMENT_COEFFICIENT = 0.4
ECCENTRICITY_COEFFICIENT = 0.15
#: 1/7-power law: U_mean / U_max.
MEAN_OVER_MAX = 49.0 / 60.0


def continuity_term(beta):
    """(1 − β)^{−2} − 1: the dynamic-pressure rise in the annulus by continuity."""
    return (1.0 - beta) ** -2 - 1.0


def calibrate_blockage_weight(points=THESIS_DRAG_POINTS, beta0: float = THESIS_BLOCKAGE) -> tuple[float, float]:
    """(w₁, s) of w(U) = w₁ U^{−s} through the two (speed, increase) points at blockage β₀."""
    (u1, f1), (u2, f2) = points
    c = continuity_term(beta0)
    w1, w2 = f1 / c, f2 / c
    s = math.log(w2 / w1) / math.log(u1 / u2)
    return w1 * u1**s, s


@pytree_dataclass
class HydroParams:
    """In-pipe hydrodynamics of one vehicle (SI).

    ``hull_a``, ``hull_b`` spheroid semi-axes (m); ``weight_1`` w₁ and ``weight_exponent`` s of
    w(U); ``speed_min``/``speed_max`` the clip range of U (m/s); ``max_blockage`` cap on β
    (a vehicle wider than the pipe is a contact matter, not a drag matter); ``misalignment`` C_ψ,
    ``eccentricity`` C_e; ``in_pipe`` switch (1.0 on, 0.0 off); ``flow`` (static bool): the flow
    terms are traced only when on (a world without flow pays nothing for them).
    """

    hull_a: Array
    hull_b: Array
    weight_1: Array
    weight_exponent: Array
    speed_min: Array
    speed_max: Array
    max_blockage: Array
    misalignment: Array
    eccentricity: Array
    in_pipe: Array
    flow: bool = static_field(default=True)


def hydro_params(hull_a: float, hull_b: float, *, in_pipe: bool = True, flow: bool = True,
                 misalignment: float = MISALIGNMENT_COEFFICIENT,
                 eccentricity: float = ECCENTRICITY_COEFFICIENT) -> HydroParams:
    """HydroParams with the thesis calibration (:func:`calibrate_blockage_weight`)."""
    w1, s = calibrate_blockage_weight()
    f = lambda v: np.asarray(v, dtype=float)  # noqa: E731
    return HydroParams(
        hull_a=f(hull_a), hull_b=f(hull_b), weight_1=f(w1), weight_exponent=f(s),
        speed_min=f(CFD_SPEED_RANGE[0]), speed_max=f(CFD_SPEED_RANGE[1]), max_blockage=f(0.95),
        misalignment=f(misalignment), eccentricity=f(eccentricity),
        in_pipe=f(1.0 if in_pipe else 0.0), flow=bool(flow),
    )


def frontal_area(hull_a, hull_b, cos_psi):
    """A_f(ψ) = π b √(b² cos²ψ + a² sin²ψ) (m²): the spheroid projected along a direction at ψ from x."""
    xp = namespace(hull_a, hull_b, cos_psi)
    c2 = xp.clip(cos_psi * cos_psi, 0.0, 1.0)
    return math.pi * hull_b * xp.sqrt(hull_b * hull_b * c2 + hull_a * hull_a * (1.0 - c2))


def blockage_ratio(hull_a, hull_b, cos_psi, pipe_radius):
    """β = A_f(ψ)/(π R²)."""
    return frontal_area(hull_a, hull_b, cos_psi) / (math.pi * pipe_radius * pipe_radius)


def blockage_weight(hp: HydroParams, speed):
    """w(U) = w₁ (clip(|U|, U_lo, U_hi))^{−s}."""
    xp = namespace(hp, speed)
    u = xp.clip(xp.abs(speed), hp.speed_min, hp.speed_max)
    return hp.weight_1 * u ** (-hp.weight_exponent)


def drag_factor(hp: HydroParams, beta, speed):
    """f(β, U) = 1 + w(U)·[(1 − β)^{−2} − 1] with β capped at ``max_blockage`` (module docstring)."""
    xp = namespace(hp, beta, speed)
    b = xp.clip(beta, 0.0, hp.max_blockage)
    return 1.0 + blockage_weight(hp, speed) * continuity_term(b)


def flow_profile(u_mean, offset, radius):
    """1/7-power turbulent profile u(r) = (60/49) U_mean (1 − r/R)^{1/7}, r clipped to [0, R] (m/s)."""
    xp = namespace(u_mean, offset, radius)
    rel = xp.clip(1.0 - offset / radius, 0.0, 1.0)
    # (1 − r/R)^{1/7} with a finite gradient at the wall
    return u_mean / MEAN_OVER_MAX * xp.where(rel > 0.0, xp.where(rel > 0.0, rel, 1.0) ** (1.0 / 7.0), 0.0)


def hydro_wrench(hp: HydroParams, vp, attitude, nu, tangent, radius, offset_vector, flow_mean):
    """Body-frame world wrench (6,) of the flow and the in-pipe effects, plus details.

    ``vp`` VehicleParams; ``attitude`` q (4); ``nu`` (6); at the body origin: ``tangent`` t (3,
    NED unit), ``radius`` R (m), ``offset_vector`` e = p − centerline (3, NED), ``flow_mean``
    U_mean along t (m/s). Returns ``(wrench, info)``; ``info``: ``flow_velocity`` (3, NED),
    ``drag_factor`` f, ``blockage`` β, ``axial_speed`` u_a (m/s, relative, along t),
    ``lateral_force`` (3, NED: the in-pipe force normal to t).
    """
    xp = namespace(hp, attitude, nu, tangent)
    q = attitude
    w = nu[3:]
    zeros3 = xp.zeros(3, dtype=nu.dtype)
    if hp.flow:
        offset = xp.sqrt(xp.sum(offset_vector * offset_vector) + 1e-30)
        flow_ned = flow_profile(flow_mean, offset, radius) * tangent
        v_c = quat.rotate_inverse(q, flow_ned)
        nu_c = xp.concatenate([v_c, zeros3])
        nu_r = nu - nu_c
        nu_c_dot = xp.concatenate([-cross(w, v_c), zeros3])
        tau_flow = (
            damping_force(vp.d_lin, vp.d_quad, nu)
            - damping_force(vp.d_lin, vp.d_quad, nu_r)
            + lift_forces(vp.lift_matrix, nu_r)
            - lift_forces(vp.lift_matrix, nu)
            + coriolis_force(vp.m_a, nu)
            - coriolis_force(vp.m_a, nu_r)
            + vp.m_a @ nu_c_dot
        )
    else:
        flow_ned, nu_r, tau_flow = zeros3, nu, xp.zeros(6, dtype=nu.dtype)

    x_ned = quat.rotate(q, xp.asarray([1.0, 0.0, 0.0], dtype=nu.dtype))
    cos_psi = xp.sum(x_ned * tangent)
    beta = blockage_ratio(hp.hull_a, hp.hull_b, cos_psi, radius)
    v_r_ned = quat.rotate(q, nu_r[:3])
    u_a = xp.sum(v_r_ned * tangent)
    f = drag_factor(hp, beta, u_a)
    drag_open = -damping_force(vp.d_lin[:3], vp.d_quad[:3], nu_r[:3])
    aug_body = (f - 1.0) * drag_open

    half_rho_a0 = 0.5 * vp.rho * math.pi * hp.hull_b * hp.hull_b
    x_perp = x_ned - cos_psi * tangent
    f_mis = hp.misalignment * half_rho_a0 * xp.abs(u_a) * u_a * cos_psi * x_perp
    gap = xp.maximum(radius - hp.hull_b, 1e-3)
    e_perp = offset_vector - xp.sum(offset_vector * tangent) * tangent
    e_len = xp.sqrt(xp.sum(e_perp * e_perp) + 1e-30)
    f_ecc = hp.eccentricity * half_rho_a0 * u_a * u_a * xp.minimum(e_len / gap, 1.5) * e_perp / e_len
    lateral_ned = f_mis + f_ecc
    aug_ned = quat.rotate(q, aug_body)
    f_pipe_body = aug_body + quat.rotate_inverse(q, lateral_ned)
    tau_pipe = hp.in_pipe * xp.concatenate([f_pipe_body, xp.zeros(3, dtype=nu.dtype)])

    info = {
        "flow_velocity": flow_ned,
        "drag_factor": xp.where(hp.in_pipe > 0.0, f, 1.0),
        "blockage": beta,
        "axial_speed": u_a,
        "lateral_force": hp.in_pipe * (lateral_ned + aug_ned - xp.sum(aug_ned * tangent) * tangent),
    }
    return tau_flow + tau_pipe, info


def aligned_drag_wrench(hp: HydroParams, vp, velocity, pipe_radius):
    """Body wrench (6,) of the blockage drag augmentation for a hull centred in and aligned with a
    straight still-water pipe of radius R: (f(β₀, u) − 1)·(−D₁(ν₁)ν₁), β₀ the blockage at ψ = 0 —
    :func:`hydro_wrench`'s axial term at e = 0, ψ = 0 without flow (its lateral forces vanish
    there). For an estimator that knows the pipe but not the hull's pose in it; ``velocity`` ν₁ (3,
    body m/s). Zero where ``hp.in_pipe`` is 0."""
    xp = namespace(hp, velocity)
    beta = blockage_ratio(hp.hull_a, hp.hull_b, 1.0, pipe_radius)
    f = drag_factor(hp, beta, velocity[0])
    aug = (f - 1.0) * -damping_force(vp.d_lin[:3], vp.d_quad[:3], velocity)
    return hp.in_pipe * xp.concatenate([aug, xp.zeros(3, dtype=aug.dtype)])
