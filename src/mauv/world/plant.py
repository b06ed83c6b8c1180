"""The vehicle plant inside a pipe network: wall contact, in-pipe hydrodynamics and flow in the RK4.

``WorldPlantBlock`` is the vehicle plant (:class:`mauv.vehicle.block.PlantBlock`, same inputs
``throttle`` (n) and ``wrench`` (6, body), all its outputs) with the world wrench evaluated inside
every RK4 stage:

    ẋ = plant_derivative(vp, x, throttle, τ_ext + τ_contact(x) + τ_hydro(x))

τ_contact: :func:`mauv.world.contact.contact_wrench` of the hull spheres (:mod:`mauv.world.hull`);
τ_hydro: :func:`mauv.world.hydro.hydro_wrench` (flow-relative damping, blockage drag, lateral
forces). Both need the wall query (:func:`mauv.world.geometry.query`) at the body origin and at
the S sphere centres.

Query cache and linearisation. ``exact_query=True`` queries the geometry in each of the four
stages. The default keeps the latest query of the S + 1 points in the state and linearises it: a
point that moved by Δ from where it was queried has clearance d₀ − n₀·Δ, centerline c₀ + t₀(t₀·Δ)
and arc length s₀ + t₀·Δ, with the normal, tangent, radius and primitive held. The query is taken
again when a point has moved more than ``refresh_distance`` or when a sphere may be within reach
of the wall (then every tick). The neglected curvature of a round pipe's clearance R − ρ is
≤ |Δ|²/(2ρ), ρ the point's distance from the axis: with the 2 mm default < 0.04 mm for sphere
centres that can touch the 160 mm pipe's wall (ρ > 60 mm), up to 0.1 mm for the big hull sphere's
centre in the logged clearance far from the wall; in contact (refresh every tick, |Δ| < 1 mm) it is
< 0.01 mm. The contact forces are evaluated (``lax.cond``) only in ticks where a sphere is within
reach of the wall; elsewhere they are exactly zero and the RK4 stages need the origin's query only
(see :func:`world_plant_step`).

State: :class:`WorldPlantState` = the vehicle's :class:`~mauv.vehicle.plant.PlantState`, a
:class:`ContactMonitor` that records contact events at the plant's own rate (the log is 50 Hz;
:func:`mauv.world.contact.contact_events` reads them back) and the :class:`QueryCache`. Build an
initial state with ``world_state(rest_state(vp, position=…, attitude=…), params)``;
:meth:`WorldPlantBlock.init` uses ``params.world.start_position``/``start_attitude``. Extra outputs (state at the start of
the tick, contract D): ``clearance`` (min over spheres of clearance − radius, m),
``wall_clearance`` (S,), ``penetration`` (max, m), ``contact_force`` (3, NED, N, on the hull),
``contact`` (0/1), ``radial_offset`` (m), ``centerline`` (3), ``tangent`` (3), ``primitive``
(index as float), ``s`` (m), ``flow_velocity`` (3, NED), ``drag_factor``; and ``lateral_force``
(3, NED), ``world_wrench`` (6, body), ``contact_point`` (3, NED, deepest sphere), the monitor's
``contact_count``, ``event_start``, ``event_end``, ``event_penetration``, ``event_acceleration``,
``event_base_acceleration``, ``event_location`` (3), ``event_primitive`` and ``impact_scale``.

Health: :data:`TUNNELLING` when a sphere was deeper than ``tunnel_depth`` (a fraction of its
radius) into the wall at the start of the last tick — beyond its radius the sphere's centre
crosses the wall, the normal flips and the body would pass through.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import jax.numpy as jnp
import numpy as np

from mauv.core import quaternion as quat
from mauv.core.integrators import rk4_step
from mauv.core.pytree import pytree_dataclass, replace
from mauv.core.xp import cross, namespace
from mauv.vehicle.block import ENERGY_BLOW_UP, PlantBlock
from mauv.vehicle.params import VehicleParams
from mauv.vehicle.plant import OUTPUT_LABELS, PlantState, mass_matrix, plant_derivative, rest_state
from mauv.vehicle.rigid_body import kinetic_energy
from mauv.world.contact import ContactParams, contact_params, contact_wrench
from mauv.world.hull import MM, vehicle_spheres
from mauv.world.hydro import HydroParams, hydro_params, hydro_wrench

Array = Any

#: Health code of :class:`WorldPlantBlock`: a hull sphere went through the wall.
TUNNELLING = 2
_FAR = 1e6  # m, stand-in position of an empty query cache


@pytree_dataclass
class WorldPhysicsParams:
    """The world as the plant sees it (SI, NED).

    ``geometry`` the :class:`~mauv.world.geometry.WorldGeometry`; ``sphere_centres`` (S, 3, body)
    and ``sphere_radii`` (S,) the hull spheres; ``contact`` :class:`ContactParams`; ``hydro``
    :class:`HydroParams` (in-pipe calibration and the flow switch); ``contact_on`` 1.0/0.0;
    ``start_position`` (3) and ``start_attitude`` (4) the pose :meth:`WorldPlantBlock.init` uses.
    """

    geometry: Any
    sphere_centres: Array
    sphere_radii: Array
    contact: ContactParams
    hydro: HydroParams
    contact_on: Array
    start_position: Array
    start_attitude: Array


@pytree_dataclass
class WorldPlantParams:
    """Params of :class:`WorldPlantBlock`: the vehicle and its world."""

    vehicle: VehicleParams
    world: WorldPhysicsParams


@pytree_dataclass
class ContactMonitor:
    """Contact-event memory (module docstring). Times s, lengths m, accelerations m/s².

    ``count`` onsets so far; ``in_contact`` 0/1 at the last tick; ``start``/``end`` of the current or
    latest event (``end`` = last tick in contact + dt); ``penetration``/``acceleration`` its peaks;
    ``base_acceleration`` the acceleration at the last tick before it; ``free_acceleration`` the
    latest out-of-contact acceleration; ``location`` (3, NED) and ``primitive`` where it was deepest;
    ``depth_ratio`` max over spheres of penetration/tunnel_depth at the last tick (for health).
    """

    count: Array
    in_contact: Array
    start: Array
    end: Array
    penetration: Array
    acceleration: Array
    base_acceleration: Array
    free_acceleration: Array
    location: Array
    primitive: Array
    depth_ratio: Array


@pytree_dataclass
class QueryCache:
    """The latest wall query: ``points`` (S + 1, 3, NED) where it was taken, ``walls`` the WallQuery."""

    points: Array
    walls: Any


@pytree_dataclass
class WorldPlantState:
    """State of :class:`WorldPlantBlock`: the vehicle's plant state, the contact monitor, the query cache."""

    plant: PlantState
    monitor: ContactMonitor
    cache: QueryCache


def empty_monitor(xp=jnp) -> ContactMonitor:
    z = xp.asarray(0.0)
    return ContactMonitor(
        count=z, in_contact=z, start=z, end=z, penetration=z, acceleration=z, base_acceleration=z,
        free_acceleration=z, location=xp.zeros(3), primitive=z, depth_ratio=z,
    )


def _empty_cache(n_points: int, xp=jnp) -> QueryCache:
    from mauv.world.geometry import WallQuery

    z = xp.zeros(n_points)
    z3 = xp.zeros((n_points, 3))
    return QueryCache(
        points=xp.full((n_points, 3), _FAR),  # far away: the first tick always queries
        walls=WallQuery(clearance=z, normal=z3, centerline=z3, tangent=z3, radius=z + 1.0, offset=z,
                        primitive=xp.zeros(n_points, dtype=np.int32), s=z, flow=z),
    )


def world_state(plant_state: PlantState, params: WorldPlantParams) -> WorldPlantState:
    """The block's state for a vehicle :class:`PlantState` (e.g. from ``rest_state``) and its params."""
    xp = namespace(plant_state)
    n = int(np.shape(params.world.sphere_radii)[-1]) + 1
    return WorldPlantState(plant=plant_state, monitor=empty_monitor(xp), cache=_empty_cache(n, xp))


def world_plant_params(
    vehicle_params: VehicleParams,
    network,
    design,
    *,
    material: str = "pla",
    flow: bool = True,
    in_pipe: bool = True,
    contact: bool = True,
    dt: float = 1e-3,
    n_hull: int = 5,
    appendages: bool = True,
    start_position=None,
    start_attitude=None,
) -> WorldPlantParams:
    """Params of :class:`WorldPlantBlock` for a design in a network.

    ``network``: a :class:`mauv.world.network.Network` (its ``.geometry`` is used) or a
    :class:`~mauv.world.geometry.WorldGeometry`. ``design``: the :class:`mauv.vehicle.design.Design`
    (hull axes, ducts, fins). ``material``: a preset of ``materials.toml`` ("pla", "urethane").
    ``dt`` must be the plant block's step (the contact stiffness is capped for it).
    ``start_position``/``start_attitude``: the initial pose (default: the origin, level).
    """
    geometry = getattr(network, "geometry", network)
    centres, radii = vehicle_spheres(design, n_hull=n_hull, appendages=appendages)
    cp = contact_params(material, mass_matrix(vehicle_params), centres, radii, dt=dt)
    # the flow terms are compiled in only where some pipe carries flow
    has_flow = bool(np.any(np.asarray(geometry.rows.flow) != 0.0)) if hasattr(geometry, "rows") else True
    hp = hydro_params(design.hull.semi_axis_a_mm * MM, design.hull.semi_axis_b_mm * MM, in_pipe=in_pipe,
                      flow=flow and has_flow)
    f = lambda v: np.asarray(v, dtype=float)  # noqa: E731
    world = WorldPhysicsParams(
        geometry=geometry,
        sphere_centres=f(centres),
        sphere_radii=f(radii),
        contact=cp,
        hydro=hp,
        contact_on=f(1.0 if contact else 0.0),
        start_position=f(np.zeros(3) if start_position is None else start_position),
        start_attitude=f([1.0, 0.0, 0.0, 0.0] if start_attitude is None else start_attitude),
    )
    return WorldPlantParams(vehicle=vehicle_params, world=world)


# ------------------------------------------------------------------------------ the physics


def query_points(wp: WorldPhysicsParams, x: PlantState):
    """NED points to query: the body origin, then the S sphere centres ((S + 1, 3), m)."""
    xp = namespace(x, wp.sphere_centres)
    centres = x.position[None, :] + quat.rotate(x.attitude[None, :], wp.sphere_centres)
    return xp.concatenate([x.position[None, :], centres], 0)


def relinearise(q0, p0, p):
    """The tick's wall query q0 (taken at points p0) moved to the points p (module docstring)."""
    xp = namespace(p0, p)
    dp = p - p0
    along = xp.sum(dp * q0.tangent, -1)
    return replace(
        q0,
        clearance=q0.clearance - xp.sum(q0.normal * dp, -1),
        centerline=q0.centerline + along[..., None] * q0.tangent,
        s=q0.s + along,
    )


def world_wrench(wp: WorldPhysicsParams, vp: VehicleParams, x: PlantState, walls, points, with_contact: bool = True):
    """τ_world (6, body) = contact + hydro for the state x, given the wall query ``walls`` at ``points``.

    ``walls``: a WallQuery over the :func:`query_points` (origin first; with ``with_contact=False``
    the origin alone is enough). Returns ``(wrench, hydro_info, contact_info)``
    (:func:`mauv.world.hydro.hydro_wrench`, :func:`mauv.world.contact.contact_wrench`; zeros for
    the contact without it).
    """
    if with_contact:
        w_contact, cinfo = contact_wrench(
            wp.contact, x.attitude, x.velocity, wp.sphere_centres, wp.sphere_radii,
            walls.clearance[1:], walls.normal[1:],
        )
        w_contact = wp.contact_on * w_contact
    else:
        w_contact, cinfo = _zero_contact(wp, x)
    offset_vector = points[0] - walls.centerline[0]
    w_hydro, hinfo = hydro_wrench(
        wp.hydro, vp, x.attitude, x.velocity, walls.tangent[0], walls.radius[0], offset_vector, walls.flow[0]
    )
    return w_contact + w_hydro, hinfo, cinfo


def world_outputs(wp: WorldPhysicsParams, x: PlantState, walls, points, hinfo, cinfo):
    """The block's world signals for the state x (wall query ``walls`` at its exact ``points``)."""
    xp = namespace(x, points)
    sph_clear = walls.clearance[1:]
    pen = cinfo["penetration"] * wp.contact_on
    deepest = xp.argmax(wp.sphere_radii - sph_clear)
    offset_vector = points[0] - walls.centerline[0]
    return {
        "clearance": xp.min(sph_clear - wp.sphere_radii),
        "wall_clearance": sph_clear - wp.sphere_radii,
        "penetration": xp.max(pen),
        "contact_force": wp.contact_on * xp.sum(cinfo["force"], 0),
        "contact": (xp.max(pen) > 0.0).astype(x.position.dtype),
        "radial_offset": xp.sqrt(xp.sum(offset_vector * offset_vector)),
        "centerline": walls.centerline[0],
        "tangent": walls.tangent[0],
        "primitive": walls.primitive[0].astype(x.position.dtype),
        "s": walls.s[0],
        "flow_velocity": hinfo["flow_velocity"],
        "drag_factor": hinfo["drag_factor"],
        "lateral_force": hinfo["lateral_force"],
        "contact_point": points[1:][deepest] + (wp.sphere_radii[deepest] * walls.normal[1:][deepest]),
        "contact_primitive": walls.primitive[1:][deepest].astype(x.position.dtype),
        "depth_ratio": xp.max(pen / wp.contact.tunnel_depth),
    }


def _update_monitor(m: ContactMonitor, aux, outputs, t, dt) -> ContactMonitor:
    nu = outputs["velocity"]
    acc = outputs["acceleration"]
    a_lin = acc[:3] + cross(nu[3:], nu[:3])
    a = jnp.sqrt(jnp.sum(a_lin * a_lin))
    pen = aux["penetration"]
    c = pen > 0.0
    onset = c & (m.in_contact < 0.5)
    deeper = c & (onset | (pen >= m.penetration))
    return ContactMonitor(
        count=m.count + onset.astype(m.count.dtype),
        in_contact=c.astype(m.in_contact.dtype),
        start=jnp.where(onset, t, m.start),
        end=jnp.where(c, t + dt, m.end),
        penetration=jnp.where(onset, pen, jnp.where(c, jnp.maximum(m.penetration, pen), m.penetration)),
        acceleration=jnp.where(onset, a, jnp.where(c, jnp.maximum(m.acceleration, a), m.acceleration)),
        base_acceleration=jnp.where(onset, m.free_acceleration, m.base_acceleration),
        free_acceleration=jnp.where(c, m.free_acceleration, a),
        location=jnp.where(deeper, aux["contact_point"], m.location),
        primitive=jnp.where(deeper, aux["contact_primitive"], m.primitive),
        depth_ratio=aux["depth_ratio"],
    )


def _zero_contact(wp: WorldPhysicsParams, x: PlantState):
    s = wp.sphere_radii.shape[0]
    z3 = jnp.zeros((s, 3), x.position.dtype)
    return jnp.zeros(6, x.position.dtype), {
        "penetration": jnp.zeros(s, x.position.dtype), "normal_force": jnp.zeros(s, x.position.dtype),
        "force": z3, "point": wp.sphere_centres + 0.0 * z3,
    }


def _sphere_reach(wp: WorldPhysicsParams, nu, dt):
    """How far any sphere surface can move in one tick, doubled, plus 1 mm (m)."""
    rho_max = jnp.max(jnp.sqrt(jnp.sum(wp.sphere_centres**2, -1)) + wp.sphere_radii)
    speed = jnp.sqrt(jnp.sum(nu[:3] ** 2)) + jnp.sqrt(jnp.sum(nu[3:] ** 2)) * rho_max
    return 2.0 * dt * speed + 1e-3


def world_plant_step(
    params: WorldPlantParams,
    state: WorldPlantState,
    throttle,
    wrench_ext,
    t,
    dt: float,
    query: Callable,
    exact_query: bool = False,
    refresh_distance: float = 2e-3,
    branch_free: bool = False,
):
    """One RK4 step of the plant with the world wrench in every stage; returns (state, outputs).

    Query cache. The wall query of the S + 1 points is kept in the state and taken again only
    when a point has moved more than ``refresh_distance`` since, or when a sphere may be within
    reach of the wall: the signed clearance is 1-Lipschitz, so a sphere whose cached gap minus the
    distance its centre has moved exceeds the tick's reach (:func:`_sphere_reach`) cannot touch
    the wall in this tick. Between queries the cached one is linearised (:func:`relinearise`).
    Contact forces are evaluated (``lax.cond``) only in ticks where a freshly queried sphere is
    within reach; elsewhere they are exactly zero. Under ``vmap`` the conditions become selects
    and every branch runs. ``exact_query=True`` queries the whole geometry in every RK4 stage.

    ``branch_free=True`` (for vmapped batches) takes the query fresh on every tick and always
    integrates with the contact forces: what the selects of a batch compute anyway, without the
    second RK4 of the contact-free branch. The result is that of the cached step up to the
    cache's linearisation (the contact forces are exactly zero away from the wall).
    """
    import jax

    vp, wp = params.vehicle, params.world
    x0 = state.plant
    p0 = query_points(wp, x0)
    reach = _sphere_reach(wp, x0.velocity, dt)
    cache = state.cache

    def fresh():
        walls = query(wp.geometry, p0)
        return QueryCache(points=p0, walls=replace(walls, primitive=walls.primitive.astype(jnp.int32)))

    if exact_query or branch_free:
        cache = fresh()
    else:
        moved = jnp.sqrt(jnp.sum((p0 - cache.points) ** 2, -1))
        lower = cache.walls.clearance[1:] - moved[1:] - wp.sphere_radii
        need = (jnp.max(moved) > refresh_distance) | (jnp.min(lower) < reach)
        cache = jax.lax.cond(need, fresh, lambda: cache)
    q0 = relinearise(cache.walls, cache.points, p0)
    near = jnp.min(q0.clearance[1:] - wp.sphere_radii) < reach

    origin0 = jax.tree_util.tree_map(lambda a: a[:1], q0)

    def integrate(with_contact: bool):
        def derivative(s):
            if exact_query:
                pts = query_points(wp, s)
                walls = query(wp.geometry, pts)
            elif with_contact:
                pts = query_points(wp, s)
                walls = relinearise(q0, p0, pts)
            else:  # the hydrodynamics need the origin only
                pts = s.position[None, :]
                walls = relinearise(origin0, p0[:1], pts)
            w_world, hinfo, cinfo = world_wrench(wp, vp, s, walls, pts, with_contact)
            deriv, out = plant_derivative(vp, s, throttle, wrench_ext + w_world)
            return deriv, (out, hinfo, cinfo, w_world)

        return rk4_step(derivative, x0, dt)

    if exact_query or branch_free:
        new, (outputs, hinfo, cinfo, w_world) = integrate(True)
    else:
        new, (outputs, hinfo, cinfo, w_world) = jax.lax.cond(near, lambda: integrate(True), lambda: integrate(False))
    new = replace(new, attitude=quat.normalize(new.attitude))
    aux = world_outputs(wp, x0, q0, p0, hinfo, cinfo)
    aux["world_wrench"] = w_world
    monitor = _update_monitor(state.monitor, aux, outputs, t, dt)
    out = dict(outputs)
    for key in (
        "clearance", "wall_clearance", "penetration", "contact_force", "contact", "radial_offset",
        "centerline", "tangent", "primitive", "s", "flow_velocity", "drag_factor", "lateral_force",
        "world_wrench", "contact_point",
    ):
        out[key] = aux[key]
    out.update(
        contact_count=monitor.count,
        event_start=monitor.start,
        event_end=monitor.end,
        event_penetration=monitor.penetration,
        event_acceleration=monitor.acceleration,
        event_base_acceleration=monitor.base_acceleration,
        event_location=monitor.location,
        event_primitive=monitor.primitive,
        impact_scale=wp.contact.impact_scale * jnp.ones_like(monitor.count),
    )
    return WorldPlantState(plant=new, monitor=monitor, cache=cache), out


WORLD_OUTPUT_LABELS = dict(
    OUTPUT_LABELS,
    contact_force=("n", "e", "d"),
    centerline=("n", "e", "d"),
    tangent=("n", "e", "d"),
    flow_velocity=("n", "e", "d"),
    lateral_force=("n", "e", "d"),
    contact_point=("n", "e", "d"),
    event_location=("n", "e", "d"),
    world_wrench=("x", "y", "z", "k", "m", "n"),
)


@dataclass(frozen=True)
class WorldPlantBlock(PlantBlock):
    """The plant in a pipe network. Params: :class:`WorldPlantParams`. Inputs ``throttle``, ``wrench``.

    ``query``: the wall query ``query(geometry, points) -> WallQuery`` (default
    :func:`mauv.world.geometry.query`); ``exact_query``: query in every RK4 stage instead of once per
    tick (module docstring); ``refresh_distance`` (m): how far a hull point may move before the
    cached wall query is taken again (:func:`world_plant_step`); ``branch_free``: no per-vehicle
    branches, for a vmapped batch, where a branch becomes a select that runs both sides
    (:func:`world_plant_step`; :func:`mauv.mission.runner.run_mission_batch` sets it). State:
    :class:`WorldPlantState`.
    """

    query: Callable | None = field(default=None, compare=True)
    exact_query: bool = False
    refresh_distance: float = 2e-3
    branch_free: bool = False
    output_labels: dict = field(default_factory=lambda: dict(WORLD_OUTPUT_LABELS), compare=False, hash=False)

    def init(self, params: WorldPlantParams, key):
        w = params.world
        return world_state(rest_state(params.vehicle, position=w.start_position, attitude=w.start_attitude), params)

    def step(self, params: WorldPlantParams, state: WorldPlantState, inputs, t):
        if self.query is None:
            from mauv.world.geometry import query
        else:
            query = self.query
        return world_plant_step(
            params, state, inputs["throttle"], inputs["wrench"], t, 1.0 / self.rate_hz, query,
            self.exact_query, self.refresh_distance, self.branch_free,
        )

    def health(self, params: WorldPlantParams, state: WorldPlantState):
        vp = params.vehicle
        energy = kinetic_energy(vp.m_rb + vp.m_a, state.plant.velocity)
        return jnp.where(
            state.monitor.depth_ratio > 1.0,
            jnp.int32(TUNNELLING),
            jnp.where(energy > vp.energy_limit, jnp.int32(ENERGY_BLOW_UP), jnp.int32(0)),
        )

    def describe_fault(self, code: int) -> str:
        if code == TUNNELLING:
            return (
                "a hull sphere went deeper into the wall than its tunnel_depth (materials.toml "
                "numerics.tunnel_fraction × its radius): the vehicle is passing through the wall "
                "(impact too fast for the contact stiffness, or a start pose outside the water)"
            )
        return super().describe_fault(code)
