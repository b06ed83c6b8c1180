"""Wall contact of the hull spheres: Hunt–Crossley normal force, smoothed Coulomb friction, events.

Per sphere i (centre c_i in the body frame, radius r_i; :mod:`mauv.world.hull`), with the wall
query at its NED centre p_i = p + R(q) c_i giving the signed clearance d_i and the outward wall
normal n_i (NED, from the centre towards the wall):

    penetration      δ_i = max(0, r_i − d_i)                                              (m)
    penetration rate δ̇_i = n_i · R(q)(v + ω × c_i)        (the centre's approach speed; wall at rest)
    normal force     F_n,i = max(0, k δ_i^n (1 + 3/2 α δ̇_i))                              (N)
    contact point    r_c,i = c_i + r_i R(q)ᵀ n_i                                          (body, m)
    slip velocity    v_t,i = (I − n nᵀ) R(q)(v + ω × r_c,i)                               (NED, m/s)
    friction         F_t,i = −μ F_n,i tanh(|v_t|/v_ε,i) v_t/|v_t|
    force on hull    F_i = −F_n,i n_i + F_t,i (NED);  body wrench [f; r_c,i × f], f = R(q)ᵀ F_i

The normal force is Hunt & Crossley's (K. H. Hunt, F. R. E. Crossley, "Coefficient of restitution
interpreted as damping in vibroimpact", J. Appl. Mech. 42, 1975): the damping grows with δ^n, so
the force is continuous at touch-down and lift-off; the clip at zero removes the small "sticky"
tension it would otherwise pull at the end of a fast rebound. For a point mass m hitting at v_in,
m δ̈ = −k δ^n (1 + λ δ̇/k) with λ = 3/2 α k integrates exactly (Marhefka & Orin, IEEE T-SMC A 29,
1999): with c = 3/2 α,

    g(v_in) = g(−v_out),   g(v) = v − ln(1 + c v)/c,

independent of k, n and m, which fixes the coefficient of restitution e = v_out/v_in
(e ≈ 1 − α v_in for small α v_in, Hunt & Crossley's own result). :func:`hunt_crossley_alpha`
inverts it for the α that gives a preset's restitution at its reference speed.

Stiffness. The presets (``mauv/data/worlds/materials.toml``) give the physical stiffness
(:func:`physical_stiffness`: Reissner's thin-shell point load for the PLA shell, Hertz for the
urethane sleeve). Both are far too stiff for the plant's 1 kHz RK4: R1's smallest effective mass
at a contact sphere (the fin tips, 0.198 kg) on the PLA shell's 2.5e6 N/m gives ω·dt = 3.6, beyond
RK4's stability limit (2.83 for an undamped oscillator). :func:`stable_stiffness` lowers k so the
linearised contact frequency at the reference impact speed stays at ω·dt ≤ ``max_omega_dt``
(0.5: ≥ 12 steps per period). The softer spring gives deeper penetrations (a broadside hit of the
whole PLA hull at 0.3 m/s, m_eff ≈ 2.1 kg: ≈ 2 mm instead of ≈ 0.3 mm) and lower peak impact accelerations: for an elastic impact the peak force
scales as k^{1/(n+1)}, so ``impact_scale`` = (k_phys/k)^{1/(n+1)} converts the simulated peak
acceleration into an estimate for the real wall (reported by :func:`contact_events`).

Friction. v_ε,i = √(v_ε² + (μ F_n,i dt/m_i)²): the smoothed friction is a damper of rate
μF_n/(v_ε m) on the slip; the second term keeps that rate ≤ 1/dt (stable and non-oscillating in
RK4) at large normal forces, at the cost of a softer stick below the slip speed μ F_n dt/m.

Events. The plant logs at 50 Hz, far slower than contacts last, so the contact monitor runs in
the plant block at its own rate (1 kHz) and keeps, for the current or latest event, the onset
count, start and end time, peak penetration and peak acceleration and where it happened.
:func:`contact_events` reads those logged signals back into records.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from mauv.core import quaternion as quat
from mauv.core.pytree import pytree_dataclass
from mauv.core.xp import cross, namespace
from mauv.io.config import StrictModel, load_toml, raise_problems

Array = Any
MM = 1e-3
MPA = 1e6

PosFloat = Annotated[float, Field(gt=0.0)]
NonNegFloat = Annotated[float, Field(ge=0.0)]


# ------------------------------------------------------------------------------ presets file


class WallMaterial(StrictModel):
    """``[wall]``: the pipe wall's material (counterface of every contact)."""

    name: Annotated[str, Field(min_length=1)]
    youngs_modulus_mpa: PosFloat
    poisson_ratio: Annotated[float, Field(gt=-1.0, lt=0.5)]


class Material(StrictModel):
    """``[material.<name>]``: the vehicle's outer material (see the file's header)."""

    description: str = ""
    model: Literal["shell", "hertz"]
    youngs_modulus_mpa: PosFloat
    poisson_ratio: Annotated[float, Field(gt=-1.0, lt=0.5)]
    thickness_mm: PosFloat
    curvature_radius_mm: PosFloat
    friction_coefficient: NonNegFloat
    restitution: Annotated[float, Field(gt=0.0, le=1.0)]
    restitution_speed_m_s: PosFloat


class Numerics(StrictModel):
    """``[numerics]``: the integration-driven choices (contact.py docstring)."""

    max_omega_dt: Annotated[float, Field(gt=0.0, le=2.0)] = 0.5
    reference_impact_speed_m_s: PosFloat = 0.5
    friction_velocity_m_s: PosFloat = 0.01
    tunnel_fraction: Annotated[float, Field(gt=0.0, le=1.0)] = 0.8


class MaterialsFile(StrictModel):
    """The whole ``materials.toml``."""

    wall: WallMaterial
    material: Annotated[dict[str, Material], Field(min_length=1)]
    numerics: Numerics = Numerics()


def materials_path():
    """The shipped presets file ``mauv/data/worlds/materials.toml``."""
    return importlib.resources.files("mauv").joinpath("data", "worlds", "materials.toml")


def load_materials(path: str | Path | None = None) -> MaterialsFile:
    """Load and validate a contact-presets file (default: the shipped one); ConfigError on problems."""
    return load_toml(materials_path() if path is None else path, MaterialsFile)


def material_preset(name: str, materials: MaterialsFile | None = None, source: str | None = None) -> Material:
    """The preset ``material.<name>``; a clear ConfigError naming the allowed names otherwise."""
    materials = load_materials() if materials is None else materials
    if name not in materials.material:
        raise_problems(
            source or str(materials_path()),
            [(("material", name), name, "unknown material; allowed: " + ", ".join(sorted(materials.material)))],
        )
    return materials.material[name]


# ------------------------------------------------------------------------------ stiffness


def effective_modulus(e1: float, nu1: float, e2: float, nu2: float) -> float:
    """Hertz contact modulus E* with 1/E* = (1 − ν₁²)/E₁ + (1 − ν₂²)/E₂ (Johnson, Contact Mechanics eq. 4.22)."""
    return 1.0 / ((1.0 - nu1 * nu1) / e1 + (1.0 - nu2 * nu2) / e2)


def physical_stiffness(material: Material, wall: WallMaterial) -> tuple[float, float]:
    """(k, n) of the real contact, F = k δ^n (SI: N/m^n).

    ``shell``: Reissner's point load on a shallow spherical shell, w = √(3(1−ν²)) F R/(4 E t²), so
    n = 1 and k = 4 E t²/(√(3(1−ν²)) R). ``hertz``: sphere on a plane, k = 4/3 E* √R, n = 3/2.
    """
    e = material.youngs_modulus_mpa * MPA
    nu = material.poisson_ratio
    radius = material.curvature_radius_mm * MM
    if material.model == "shell":
        t = material.thickness_mm * MM
        return 4.0 * e * t * t / (math.sqrt(3.0 * (1.0 - nu * nu)) * radius), 1.0
    e_star = effective_modulus(e, nu, wall.youngs_modulus_mpa * MPA, wall.poisson_ratio)
    return 4.0 / 3.0 * e_star * math.sqrt(radius), 1.5


def impact_max_penetration(k: float, n: float, mass: float, speed: float) -> float:
    """δ_max of an undamped impact: ½ m v² = k δ^{n+1}/(n+1)."""
    return ((n + 1.0) * mass * speed * speed / (2.0 * k)) ** (1.0 / (n + 1.0))


def linearised_frequency(k: float, n: float, mass: float, speed: float) -> float:
    """ω = √(dF/dδ / m) at the undamped impact's deepest point (rad/s)."""
    delta = impact_max_penetration(k, n, mass, speed)
    return math.sqrt(n * k * delta ** (n - 1.0) / mass)


def stable_stiffness(k: float, n: float, mass: float, speed: float, dt: float, max_omega_dt: float) -> float:
    """The largest k' ≤ k whose impact at ``speed`` on ``mass`` has ω·dt ≤ ``max_omega_dt``.

    With δ_max ∝ k^{−1/(n+1)} the linearised stiffness n k δ_max^{n−1} scales as k^{2/(n+1)}, so
    ω² ∝ k^{2/(n+1)} and k' = k (ω_max/ω)^{n+1}.
    """
    omega = linearised_frequency(k, n, mass, speed)
    omega_max = max_omega_dt / dt
    if omega <= omega_max:
        return k
    return k * (omega_max / omega) ** (n + 1.0)


# ------------------------------------------------------------------------------ restitution


def _g(v, c):
    return v - np.log1p(c * v) / c


def restitution_from_alpha(alpha: float, v_in: float) -> float:
    """e = v_out/v_in of a Hunt–Crossley impact: the root of g(v_in) = g(−v_out), c = 3/2 α (bisection)."""
    if alpha <= 0.0:
        return 1.0
    c = 1.5 * alpha
    target = _g(v_in, c)
    lo, hi = 0.0, min(v_in, (1.0 - 1e-15) / c)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _g(-mid, c) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi) / v_in


def hunt_crossley_alpha(restitution: float, speed: float) -> float:
    """α (s/m) for which a Hunt–Crossley impact at ``speed`` rebounds with ``restitution`` (bisection).

    e decreases monotonically from 1 (α = 0) towards 0 (α → ∞); solved on log α.
    """
    if not 0.0 < restitution <= 1.0:
        raise ValueError(f"restitution must be in (0, 1], got {restitution!r}")
    if restitution == 1.0:
        return 0.0
    lo, hi = math.log(1e-8 / speed), math.log(1e8 / speed)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if restitution_from_alpha(math.exp(mid), speed) > restitution:
            lo = mid
        else:
            hi = mid
    return math.exp(0.5 * (lo + hi))


# ------------------------------------------------------------------------------ parameters


def effective_masses(mass_matrix, centres) -> np.ndarray:
    """Smallest effective mass of the free body at each point c_i (kg), over all push directions.

    A unit force along n at c acts through J = [n; c × n] = G n, G = [I; S(c)], and the point's
    acceleration along n is nᵀ Gᵀ M⁻¹ G n per newton, so m_eff = 1/λ_max(Gᵀ M⁻¹ G).
    """
    m_inv = np.linalg.inv(np.asarray(mass_matrix, float))
    out = []
    for c in np.asarray(centres, float):
        g = np.vstack([np.eye(3), np.asarray(quat.skew(c))])
        out.append(1.0 / np.max(np.linalg.eigvalsh(g.T @ m_inv @ g)))
    return np.asarray(out)


@pytree_dataclass
class ContactParams:
    """Contact parameters of one vehicle against the wall (SI). Per-sphere fields are (S,).

    ``stiffness`` k (N/m^n) as used, ``exponent`` n, ``alpha`` α (s/m), ``friction`` μ,
    ``friction_velocity`` v_ε (m/s), ``dt`` the plant step (s, for the friction regularisation),
    ``sphere_mass`` (S,) smallest effective mass at each sphere (kg), ``tunnel_depth`` (S,) the
    penetration (m) above which the block reports a tunnelling fault, ``physical_stiffness`` the
    material's real k and ``impact_scale`` = (k_phys/k)^{1/(n+1)} (module docstring).
    """

    stiffness: Array
    exponent: Array
    alpha: Array
    friction: Array
    friction_velocity: Array
    dt: Array
    sphere_mass: Array
    tunnel_depth: Array
    physical_stiffness: Array
    impact_scale: Array


def contact_params(
    material: str | Material,
    mass_matrix,
    centres,
    radii,
    *,
    dt: float = 1e-3,
    materials: MaterialsFile | None = None,
) -> ContactParams:
    """ContactParams for a preset (name in materials.toml, or a :class:`Material`) and the hull spheres."""
    materials = load_materials() if materials is None else materials
    mat = material_preset(material, materials) if isinstance(material, str) else material
    num = materials.numerics
    k_phys, n = physical_stiffness(mat, materials.wall)
    m_eff = effective_masses(mass_matrix, centres)
    k = stable_stiffness(k_phys, n, float(np.min(m_eff)), num.reference_impact_speed_m_s, dt, num.max_omega_dt)
    alpha = hunt_crossley_alpha(mat.restitution, mat.restitution_speed_m_s)
    f64 = lambda v: np.asarray(v, dtype=float)  # noqa: E731
    return ContactParams(
        stiffness=f64(k),
        exponent=f64(n),
        alpha=f64(alpha),
        friction=f64(mat.friction_coefficient),
        friction_velocity=f64(num.friction_velocity_m_s),
        dt=f64(dt),
        sphere_mass=f64(m_eff),
        tunnel_depth=f64(num.tunnel_fraction * np.asarray(radii, float)),
        physical_stiffness=f64(k_phys),
        impact_scale=f64((k_phys / k) ** (1.0 / (n + 1.0))),
    )


# ------------------------------------------------------------------------------ forces


def normal_force(cp: ContactParams, delta, delta_dot):
    """Hunt–Crossley F_n = max(0, k δ^n (1 + 3/2 α δ̇)) for δ > 0, else 0 (N)."""
    xp = namespace(cp, delta, delta_dot)
    d = xp.maximum(delta, 0.0)
    f = cp.stiffness * d**cp.exponent * (1.0 + 1.5 * cp.alpha * delta_dot)
    return xp.where(delta > 0.0, xp.maximum(f, 0.0), 0.0)


def friction_force(cp: ContactParams, fn, v_slip, mass):
    """Smoothed Coulomb friction −μ F_n tanh(|v_t|/v_ε) v_t/|v_t| (NED, N) for slip v_t (..., 3).

    v_ε = √(v_ε0² + (μ F_n dt/m)²) (stability regularisation, module docstring). |F_t| < μ F_n.
    """
    xp = namespace(cp, fn, v_slip, mass)
    speed2 = xp.sum(v_slip * v_slip, -1)
    speed = xp.sqrt(speed2 + 1e-30)
    v_eps = xp.sqrt(cp.friction_velocity**2 + (cp.friction * fn * cp.dt / mass) ** 2)
    scale = cp.friction * fn * xp.tanh(speed / v_eps) / speed
    return -scale[..., None] * v_slip


def contact_wrench(cp: ContactParams, attitude, nu, centres, radii, clearance, normal):
    """Body-frame contact wrench (6,) of all spheres and the per-sphere details.

    ``attitude`` q (4), ``nu`` (6) body velocity, ``centres`` (S, 3) body, ``radii`` (S,),
    ``clearance`` (S,) and ``normal`` (S, 3, NED) of the wall query at the sphere centres.
    Returns ``(wrench (6,), info)`` with ``info``: ``penetration`` (S,), ``normal_force`` (S,),
    ``force`` (S, 3) NED force on the hull per sphere, ``point`` (S, 3) body contact points.
    """
    xp = namespace(cp, attitude, nu, clearance, normal)
    q = attitude[None, :]
    v, w = nu[:3], nu[3:]
    delta = radii - clearance
    n_body = quat.rotate_inverse(q, normal)
    point = centres + radii[:, None] * n_body
    v_centre = quat.rotate(q, v + cross(xp.broadcast_to(w, centres.shape), centres))
    delta_dot = xp.sum(normal * v_centre, -1)
    fn = normal_force(cp, delta, delta_dot)
    v_point = quat.rotate(q, v + cross(xp.broadcast_to(w, point.shape), point))
    v_slip = v_point - xp.sum(v_point * normal, -1)[:, None] * normal
    force = -fn[:, None] * normal + friction_force(cp, fn, v_slip, cp.sphere_mass)
    f_body = quat.rotate_inverse(q, force)
    wrench = xp.concatenate([xp.sum(f_body, 0), xp.sum(cross(point, f_body), 0)])
    info = {"penetration": xp.maximum(delta, 0.0), "normal_force": fn, "force": force, "point": point}
    return wrench, info


# ------------------------------------------------------------------------------ events


@dataclasses.dataclass(frozen=True)
class ContactEvent:
    """One wall contact (Table 3.3 item 8). Times s, location NED m, penetration m, accelerations m/s².

    ``peak_acceleration`` is the simulated peak of |ν̇₁ + ω × ν₁| (the body origin's inertial
    acceleration) during the event; ``peak_acceleration_physical`` scales its contact part to the
    real wall stiffness (``impact_scale``, module docstring). ``merged`` > 0 when several onsets fell
    between two log samples (their peaks are merged into this record).
    """

    index: int
    t_start: float
    t_end: float
    location: tuple[float, float, float]
    primitive: int
    pipe: str | None
    node: str | None
    max_penetration: float
    peak_acceleration: float
    peak_acceleration_physical: float
    merged: int = 0

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def contact_events(time, signals, network=None, *, prefix: str = "plant.", impact_scale: float | None = None):
    """Contact events from a run's logged signals (see :class:`ContactEvent`).

    Reads the monitor outputs of :class:`mauv.world.plant.WorldPlantBlock`: ``contact_count``
    (cumulative number of onsets), ``event_start``, ``event_end``, ``event_penetration``,
    ``event_acceleration``, ``event_location`` (3), ``event_primitive``, ``impact_scale``. An event
    is read from the last sample before the next onset (the monitor holds its values), so its peaks
    are those of the 1 kHz plant, whatever the log rate. ``network`` (optional) names the pipe or
    node of the primitive. Works on a single run's (T, …) arrays.
    """
    time = np.asarray(time)
    count = np.rint(np.asarray(signals[prefix + "contact_count"])).astype(np.int64)
    if count.ndim != 1:
        raise ValueError(f"contact_events expects one run's (T,) signals, got {prefix}contact_count of shape {count.shape}")
    if impact_scale is None:
        key = prefix + "impact_scale"
        impact_scale = float(np.asarray(signals[key]).reshape(-1)[-1]) if key in signals else 1.0
    prims = getattr(network, "primitives", None)
    events: list[ContactEvent] = []
    values = np.unique(count[count > 0])
    previous = 0
    for value in values:
        j = int(np.nonzero(count == value)[0][-1])
        prim = int(round(float(np.asarray(signals[prefix + "event_primitive"])[j])))
        pipe = node = None
        if prims is not None and 0 <= prim < len(prims):
            pipe, node = prims[prim].pipe, prims[prim].node
        acc = float(np.asarray(signals[prefix + "event_acceleration"])[j])
        base = float(np.asarray(signals[prefix + "event_base_acceleration"])[j]) if (prefix + "event_base_acceleration") in signals else 0.0
        events.append(
            ContactEvent(
                index=int(value),
                t_start=float(np.asarray(signals[prefix + "event_start"])[j]),
                t_end=float(np.asarray(signals[prefix + "event_end"])[j]),
                location=tuple(float(v) for v in np.asarray(signals[prefix + "event_location"])[j]),
                primitive=prim,
                pipe=pipe,
                node=node,
                max_penetration=float(np.asarray(signals[prefix + "event_penetration"])[j]),
                peak_acceleration=acc,
                peak_acceleration_physical=base + max(acc - base, 0.0) * impact_scale,
                merged=int(value - previous - 1),
            )
        )
        previous = int(value)
    del time
    return events
