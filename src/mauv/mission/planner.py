"""Route planning on a pipe network (issue 5; thesis Table 3.2 requirements 1, 4, 9).

:func:`plan_route` finds the shortest way (by centerline length, networkx Dijkstra) from an open
end (the launch point) to a target node and back, over the pipes the hull fits into and through the
bends and junction turns it can pass. Every check happens here, on the graph, before any
simulation; a failure raises :class:`MissionPlanningError` naming the node or the pipe.

Frames and units: NED positions in m (the network's node attribute ``position``), lengths and
diameters in m, angles in rad.

**Search.** Dijkstra (networkx) on a turn-aware state graph: a state is a directed pipe (u → v),
a transition (u → v) → (v → w) is a passage through node v, weighted by the length of (v, w).
Passages are checked lazily (only those Dijkstra relaxes), so a junction turn that is
impossible hides only that passage, not the straight run through the same junction. Weights are
node-to-node pipe lengths (the contract's graph ``length``).

**Fit in a pipe.** A pipe is usable iff its free diameter (round: D; rectangular: the smaller
side, ``Network.free_diameter``) is ≥ d + 2·margin, d the hull diameter.

**Bend check (chord/sagitta rule, derived here).** Model the vehicle by the cylinder of length L
and diameter d that envelopes it (any body of revolution of that length and diameter lies inside
it, so the rule is safe for the spheroid hull and for a hull with appendages inside the envelope).
A bend of centerline radius R in a pipe of radius ρ (less the margin) is the torus
{(√(x²+y²) − R)² + z² ≤ ρ²}. By symmetry the cylinder's best pose lies in the bend plane with its
axis a chord at distance h from the bend centre: the middle of its inner side must clear the inner
wall, h − d/2 ≥ R − ρ, and its outer end corners must stay inside the outer wall,
(L/2)² + (h + d/2)² ≤ (R + ρ)². Taking the smallest h = R − ρ + d/2 gives the condition

    (L/2)² ≤ (R + ρ)² − (R − ρ + d)²,

i.e. the **sagitta of the chord of length L on the outer wall circle, s = (R+ρ) − √((R+ρ)² − L²/4),
must not exceed the diametral clearance 2ρ − d** (plus d ≤ 2ρ). Off the bend plane the end rims
move inwards faster than they rise (the rim point at angle α has (r − R)² + z² decreasing when
d/2 < ρ·cos β, β the corner's angle from the radial, which holds whenever the in-plane condition
does for d < 2ρ), so the in-plane corners are the binding points; ``tests/test_mission_planner.py``
checks the rule against a brute-force search over cylinder poses (in-plane offset, out-of-plane
offset and tilt) sampled on the surface, inside the torus. The rule is exact for a full torus and
sufficient for a finite bend between straights (when the arc subtends less than the chord, the
body's ends lie in the straights where the outer wall is a tangent line outside the circle).

**Junction turns (derived numerically).** At a junction (tee, cross) the pipes meet at the node
point without an arc. A turn of angle θ between the arriving and leaving pipes is flown on a
*fillet*: a circular arc of radius r_t in the plane of the two pipe axes, tangent to both
(trimmed r_t·tan(θ/2) from the node), with the hull's axis along the arc's tangent; r_t = 0 is a
turn in place about the node point (the vehicle stops there and rotates; attitude control works
at zero speed). The local free space is the union of the junction's pipes, each the set of points
within its radius of the segment from the node to its neighbour (a capsule: the same union the
world geometry uses, round caps at junctions). The hull is the spheroid with semi-axes L/2, d/2,
d/2 (the shipped designs' hulls), sampled on its surface; a candidate r_t is feasible when every
sampled surface point along the sweep has clearance ≥ margin. A turn in place is used when
feasible; otherwise the fillet radius with the largest worst-case clearance. A turn in place
rotates the tail into the pipe opposite the branch: it needs L/2 ≤ ρ − margin there (r1 in a
160 mm tee: 85 mm > 80 mm, refused), while the fillet with r_t ≈ 40 mm keeps ≈ 18 mm of clearance.

**Return.** The hull (r1: 170 mm long) cannot turn round in its own pipe (160 mm), so the vehicle
returns **in reverse** along the same path: the back route is the outbound node sequence reversed
and every pose of the return is a pose of the outbound leg (the spheroid is fore–aft symmetric),
so the collision checks of the outbound leg cover the return. Reverse thrust is weaker (K_T,rev ≈
0.8 K_T), which the reference accounts for with a slower return cruise speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np

COLLINEAR_RAD = math.radians(1.0)
"""Direction changes below this count as straight (no turn)."""


class MissionPlanningError(ValueError):
    """A route cannot be planned; the message names the node or pipe and what is allowed."""


@dataclass(frozen=True)
class TurnPlan:
    """How the hull passes one route node where the centerline changes direction.

    ``node``: node name; ``angle``: direction change (rad, 0 … π); ``kind``: 'bend' (arc of the
    network), 'junction' (fillet or in place, flown by the reference), 'reverse' (the target: stop
    and travel back in reverse); ``radius``: bend radius, fillet radius r_t (0 = in place) (m);
    ``clearance``: the worst hull clearance of the check (m; the bend rule's spare diametral
    clearance 2ρ − d − s for bends).
    """

    node: str
    angle: float
    kind: str
    radius: float
    clearance: float


@dataclass(frozen=True)
class Route:
    """A planned out-and-back route.

    ``nodes_out`` / ``nodes_back``: node names start → target and target → start; ``length``: the
    centerline length of both legs (m, ``network.route_length``: straights and bend arcs; the
    reference's junction fillets and open-end insets shorten the flown path slightly); ``segments``: ``(network.route_primitives(nodes_out), network.route_primitives(nodes_back))``;
    ``turns``: ``(node, angle_rad)`` of every direction change along the out-and-back route, in
    order (the target appears once with angle π: the reversal); ``plans``: the :class:`TurnPlan`
    of each node of ``turns`` by name; the hull's ``hull_length``, ``hull_diameter`` and the
    ``margin`` it was planned with (m).
    """

    start: str
    target: str
    nodes_out: tuple[str, ...]
    nodes_back: tuple[str, ...]
    length: float
    segments: tuple[Any, Any]
    turns: tuple[tuple[str, float], ...]
    plans: dict[str, TurnPlan] = field(default_factory=dict)
    hull_length: float = 0.0
    hull_diameter: float = 0.0
    margin: float = 0.0


# ------------------------------------------------------------------------------ bend rule


def bend_sagitta(bend_radius: float, pipe_radius: float, body_length: float) -> float:
    """Sagitta (m) of the chord of length ``body_length`` on the outer wall circle R + ρ (inf if longer)."""
    outer = bend_radius + pipe_radius
    half = 0.5 * body_length
    if half >= outer:
        return math.inf
    return outer - math.sqrt(outer * outer - half * half)


def bend_spare_clearance(bend_radius: float, pipe_diameter: float, body_length: float, body_diameter: float,
                         margin: float = 0.0) -> float:
    """2ρ − d − s (m): > 0 iff a cylinder L × d passes the bend (module docstring), ρ = D/2 − margin."""
    rho = 0.5 * pipe_diameter - margin
    return 2.0 * rho - body_diameter - bend_sagitta(bend_radius, rho, body_length)


def bend_passes(bend_radius: float, pipe_diameter: float, body_length: float, body_diameter: float,
                margin: float = 0.0) -> bool:
    """Chord/sagitta rule: does a rigid cylinder L × d pass a bend of radius R in a pipe of diameter D?"""
    return bend_spare_clearance(bend_radius, pipe_diameter, body_length, body_diameter, margin) >= 0.0


# ------------------------------------------------------------------------ junction turns


def spheroid_surface(length: float, diameter: float, n_axial: int = 25, n_around: int = 24) -> np.ndarray:
    """Points (N, 3) on the surface of the spheroid with semi-axes L/2, d/2, d/2 (body frame, m)."""
    a, b = 0.5 * length, 0.5 * diameter
    u = np.linspace(0.0, np.pi, n_axial)
    v = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    pts = np.stack([a * np.cos(uu), b * np.sin(uu) * np.cos(vv), b * np.sin(uu) * np.sin(vv)], -1).reshape(-1, 3)
    return np.unique(np.round(pts, 12), axis=0)


def capsule_union_clearance(points: np.ndarray, starts: np.ndarray, ends: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Clearance (m) of ``points`` (N, 3) in the union of capsules (segments start→end, radius r).

    max over capsules of r_i − dist(p, segment_i): the exact signed distance inside one capsule,
    the union rule of :mod:`mauv.world.geometry` over several.
    """
    d = ends - starts  # (P, 3)
    rel = points[:, None, :] - starts[None, :, :]  # (N, P, 3)
    lam = np.clip(np.einsum("npk,pk->np", rel, d) / np.maximum(np.einsum("pk,pk->p", d, d), 1e-30), 0.0, 1.0)
    dist = np.linalg.norm(rel - lam[..., None] * d[None], axis=-1)
    return np.max(radii[None, :] - dist, axis=1)


def fillet(node: np.ndarray, t_in: np.ndarray, t_out: np.ndarray, radius: float, phi: np.ndarray):
    """Points and unit tangents of the fillet arc of radius r_t from direction t_in to t_out at ``node``.

    The arc is tangent to the arriving axis (node − T t_in) and the leaving axis (node + T t_out),
    T = r_t tan(θ/2), θ = ∠(t_in, t_out); ``phi`` ∈ [0, θ] is the turned angle. r_t = 0: the node.
    Returns (points (M, 3), tangents (M, 3)).
    """
    t_in, t_out = np.asarray(t_in, float), np.asarray(t_out, float)
    theta = math.acos(float(np.clip(t_in @ t_out, -1.0, 1.0)))
    perp = t_out - (t_out @ t_in) * t_in
    nrm = perp / max(np.linalg.norm(perp), 1e-300)
    start = np.asarray(node, float) - radius * math.tan(0.5 * theta) * t_in
    centre = start + radius * nrm
    phi = np.asarray(phi, float)[:, None]
    points = centre - radius * np.cos(phi) * nrm + radius * np.sin(phi) * t_in
    tangents = np.cos(phi) * t_in + np.sin(phi) * nrm
    return points, tangents


def _frames(x_axes: np.ndarray) -> np.ndarray:
    """Rotation matrices (M, 3, 3) with first column x (any roll: the spheroid is axisymmetric)."""
    helper = np.where(np.abs(x_axes[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    y = np.cross(helper, x_axes)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    z = np.cross(x_axes, y)
    return np.stack([x_axes, y, z], axis=2)


def turn_sweep_clearance(node, t_in, t_out, radius, hull_points, starts, ends, radii, n_steps: int = 46) -> float:
    """Worst clearance (m) of the hull surface swept along the fillet of radius r_t (0: rotation in place)."""
    theta = math.acos(float(np.clip(np.dot(t_in, t_out), -1.0, 1.0)))
    centres, tangents = fillet(node, t_in, t_out, radius, np.linspace(0.0, theta, n_steps))
    rot = _frames(tangents)
    pts = centres[:, None, :] + np.einsum("mij,nj->mni", rot, hull_points)
    return float(capsule_union_clearance(pts.reshape(-1, 3), starts, ends, radii).min())


def junction_turn(graph: nx.Graph, node: str, came_from: str, going_to: str, free_radius, hull_length: float,
                  hull_diameter: float, margin: float) -> TurnPlan | None:
    """The :class:`TurnPlan` of a turn at junction ``node`` from pipe (came_from, node) into (node, going_to).

    ``free_radius(u, v)``: the usable radius of a pipe (m). Returns None when no candidate fillet
    radius (0, and 24 radii up to the pipe diameter, each trimmed less than 90 % of the shorter
    adjoining pipe) keeps the swept hull ≥ ``margin`` from the wall. The candidates are scanned
    upwards and the scan stops 2 mm past a feasible maximum of the worst clearance (it rises from
    the in-place turn, where the tail hits the far wall, and falls once the fillet cuts into the
    inner corner).
    """
    pos = {n: np.asarray(graph.nodes[n]["position"], float) for n in graph.nodes}
    p = pos[node]
    t_in = p - pos[came_from]
    t_in /= np.linalg.norm(t_in)
    t_out = pos[going_to] - p
    t_out /= np.linalg.norm(t_out)
    theta = math.acos(float(np.clip(t_in @ t_out, -1.0, 1.0)))
    nbrs = list(graph.neighbors(node))
    starts = np.repeat(p[None], len(nbrs), 0)
    ends = np.stack([pos[n] for n in nbrs])
    radii = np.array([free_radius(node, n) for n in nbrs])
    hull = spheroid_surface(hull_length, hull_diameter, 19, 20)
    span = min(graph.edges[node, came_from]["length"], graph.edges[node, going_to]["length"])
    rho = min(free_radius(node, came_from), free_radius(node, going_to))
    best = None
    for r_t in np.concatenate([[0.0], np.linspace(2 * rho / 24, 2 * rho, 24)]):
        if r_t * math.tan(0.5 * theta) > 0.9 * span:
            break
        c = turn_sweep_clearance(p, t_in, t_out, r_t, hull, starts, ends, radii)
        if r_t == 0.0 and c >= margin:
            return TurnPlan(node, theta, "junction", 0.0, c)
        if best is None or c > best[1]:
            best = (float(r_t), c)
        elif best[1] >= margin and c < best[1] - 0.002:
            break  # past the (single) maximum of the clearance over r_t
    if best is None or best[1] < margin:
        return None
    return TurnPlan(node, theta, "junction", best[0], best[1])


# ------------------------------------------------------------------------------ planner


def _bend_radius(network, node: str) -> float:
    attrs = network.graph.nodes[node]
    for key in ("bend_radius", "bend_radius_m"):
        if attrs.get(key) is not None:
            return float(attrs[key])
    for prim in network.primitives:
        if getattr(prim, "node", None) == node and prim.kind == "arc":
            if getattr(prim, "bend_radius", None) is not None:
                return float(prim.bend_radius)
            # arc length R·θ with θ the angle between the two pipes
            a, b = list(network.graph.neighbors(node))
            pos = {n: np.asarray(network.graph.nodes[n]["position"], float) for n in (a, b, node)}
            u, w = pos[node] - pos[a], pos[b] - pos[node]
            theta = math.acos(float(np.clip(u @ w / (np.linalg.norm(u) * np.linalg.norm(w)), -1, 1)))
            return prim.length / theta
    raise MissionPlanningError(f"world {network.name!r}: node {node!r}: a bend without a bend radius or arc primitive")


def _angle(graph, a, b, c) -> float:
    pa, pb, pc = (np.asarray(graph.nodes[n]["position"], float) for n in (a, b, c))
    u, w = pb - pa, pc - pb
    return math.acos(float(np.clip(u @ w / (np.linalg.norm(u) * np.linalg.norm(w)), -1.0, 1.0)))


def _pipe_name(graph, u, v) -> str:
    return str(graph.edges[u, v].get("pipe", f"{u}-{v}"))


def can_turn_in_place(network, node: str, reach: float, margin: float) -> bool:
    """Whether a hull whose points lie within ``reach`` (m) of its rotation centre can turn in place
    at ``node`` (the centre on the node's pipe axis): every pipe at the node has a free radius of at
    least ``reach + margin``. (At an open end the stop is inset from the end by at least that much,
    so the closing dome does not matter.)"""
    graph = network.graph
    return all(0.5 * network.free_diameter((node, other)) >= reach + margin for other in graph.neighbors(node))


def plan_route(network, start: str, target: str, *, hull_diameter: float, hull_length: float,
               margin: float = 0.01) -> Route:
    """Shortest out-and-back route from open end ``start`` to node ``target`` (module docstring).

    ``network``: a :class:`mauv.world.network.Network` (``.graph`` with node ``position``/``kind``
    and edge ``pipe``/``length`` attributes, ``.free_diameter(edge)``, ``.route_primitives``,
    ``.primitives``); ``hull_diameter`` d and ``hull_length`` L (m); ``margin`` (m) the clearance
    kept to every wall. Raises :class:`MissionPlanningError` (unknown node, start not an open end,
    start = target, unreachable target, target reachable only through pipes, bends or turns the
    hull does not pass — naming the first such pipe or node on the shortest geometric path).
    """
    graph = network.graph
    label = f"world {getattr(network, 'name', '?')!r}"
    for role, name in (("start", start), ("target", target)):
        if name not in graph.nodes:
            raise MissionPlanningError(f"{label}: {role} node {name!r} is unknown: allowed "
                                       f"{', '.join(sorted(map(str, graph.nodes)))}")
    if graph.degree(start) != 1:
        ends = sorted(str(n) for n in graph.nodes if graph.degree(n) == 1)
        raise MissionPlanningError(f"{label}: start node {start!r} is a {graph.nodes[start].get('kind', '?')}, "
                                   f"not an open end: allowed {', '.join(ends)}")
    if start == target:
        raise MissionPlanningError(f"{label}: target node {target!r} is the start node: choose another target")
    if not (hull_diameter > 0 and hull_length > 0 and margin >= 0):
        raise MissionPlanningError(f"hull_diameter = {hull_diameter}, hull_length = {hull_length}, margin = {margin}:"
                                   " need d > 0, L > 0, margin ≥ 0 (m)")
    need = hull_diameter + 2 * margin

    def free_radius(u, v):
        return 0.5 * float(network.free_diameter((u, v)))

    def pipe_ok(u, v):
        return 2 * free_radius(u, v) >= need

    plans: dict[tuple[str, str, str], TurnPlan | None] = {}

    def transition(a, b, c):
        """Plan (or None) for passing node b from pipe (a, b) into (b, c); cached."""
        key = (a, b, c)
        if key not in plans:
            kind = graph.nodes[b].get("kind")
            deg = graph.degree(b)
            angle = _angle(graph, a, b, c)
            if deg == 2 and angle > COLLINEAR_RAD:  # bend
                radius = _bend_radius(network, b)
                d_pipe = min(2 * free_radius(a, b), 2 * free_radius(b, c))
                spare = bend_spare_clearance(radius, d_pipe, hull_length, hull_diameter, margin)
                plans[key] = TurnPlan(b, angle, "bend", radius, spare) if spare >= 0 else None
            elif deg >= 3 and angle > COLLINEAR_RAD:
                plans[key] = junction_turn(graph, b, a, c, free_radius, hull_length, hull_diameter, margin)
            else:  # straight joint, reducer, straight through a junction
                plans[key] = TurnPlan(b, angle, kind or "straight", 0.0, math.inf)
            plans[(c, b, a)] = plans[key]  # the reverse passage sweeps the same poses
        return plans[key]

    def search(check: bool):
        h = nx.DiGraph()
        src, dst = ("<start>",), ("<target>",)
        for u, v in graph.edges:
            for a, b in ((u, v), (v, u)):
                if check and not pipe_ok(a, b):
                    continue
                w = float(graph.edges[a, b]["length"])
                if a == start:
                    h.add_edge(src, (a, b), weight=w)
                if b == target:
                    h.add_edge((a, b), dst, weight=0.0)
                    continue
                for c in graph.neighbors(b):
                    if c == a or (check and not pipe_ok(b, c)):
                        continue
                    h.add_edge((a, b), (b, c), weight=float(graph.edges[b, c]["length"]))

        def weight(x, y, data):
            # a passage through node b is checked only when Dijkstra relaxes it (None hides it)
            if check and len(x) == 2 and len(y) == 2 and transition(x[0], x[1], y[1]) is None:
                return None
            return data["weight"]

        try:
            states = nx.shortest_path(h, src, dst, weight=weight)
        except (nx.NetworkXNoPath, nx.NodeNotFound):
            return None
        edges = states[1:-1]
        return [edges[0][0]] + [e[1] for e in edges]

    path = search(check=True)
    if path is None:
        geometric = search(check=False)
        if geometric is None:
            raise MissionPlanningError(f"{label}: target node {target!r} is not reachable from {start!r}")
        raise MissionPlanningError(f"{label}: target node {target!r} is reachable only through "
                                   + _first_blocker(geometric, graph, pipe_ok, transition, free_radius, need,
                                                    hull_length, hull_diameter, margin))
    out = tuple(str(n) for n in path)
    back = tuple(reversed(out))
    turns, named = [], {}
    for leg in (out, back):
        for a, b, c in zip(leg[:-2], leg[1:-1], leg[2:]):
            plan = transition(a, b, c)
            if plan.angle > COLLINEAR_RAD:
                turns.append((b, plan.angle))
                named[b] = plan
        if leg is out:
            turns.append((target, math.pi))
            named[target] = TurnPlan(target, math.pi, "reverse", 0.0, math.inf)
    if hasattr(network, "route_length"):
        length = float(network.route_length(list(out)) + network.route_length(list(back)))
    else:
        length = 2.0 * sum(float(graph.edges[a, b]["length"]) for a, b in zip(out[:-1], out[1:]))
    segments = (network.route_primitives(list(out)), network.route_primitives(list(back)))
    return Route(start=start, target=target, nodes_out=out, nodes_back=back, length=length, segments=segments,
                 turns=tuple(turns), plans=named, hull_length=float(hull_length), hull_diameter=float(hull_diameter),
                 margin=float(margin))


def _first_blocker(path, graph, pipe_ok, transition, free_radius, need, hull_length, hull_diameter, margin) -> str:
    """Words for the first pipe, bend or junction turn on ``path`` that the hull cannot pass."""
    for i, (u, v) in enumerate(zip(path[:-1], path[1:])):
        if not pipe_ok(u, v):
            return (f"pipe {_pipe_name(graph, u, v)!r} (free diameter {2e3 * free_radius(u, v):.1f} mm), "
                    f"which the hull does not fit: need ≥ {1e3 * need:.1f} mm (hull {1e3 * hull_diameter:.1f} mm + 2 × "
                    f"{1e3 * margin:.1f} mm margin)")
        if i + 2 < len(path) and pipe_ok(v, path[i + 2]) and transition(u, v, path[i + 2]) is None:
            kind = graph.nodes[v].get("kind", "node")
            angle = math.degrees(_angle(graph, u, v, path[i + 2]))
            return (f"{kind} node {v!r} ({angle:.0f}° turn from pipe {_pipe_name(graph, u, v)!r} into "
                    f"{_pipe_name(graph, v, path[i + 2])!r}), which a hull of {1e3 * hull_length:.0f} mm × "
                    f"{1e3 * hull_diameter:.0f} mm cannot pass with {1e3 * margin:.1f} mm margin")
    return "an element the hull cannot pass"
