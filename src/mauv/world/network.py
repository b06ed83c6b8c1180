"""Pipe networks: the world TOML format, its checks, the graph and the centerline primitives.

A world file (``src/mauv/data/worlds/<name>.toml``; format in ``docs/world.md``)::

    [world]
    name = "lab"
    description = "..."
    [[node]]
    name = "base"
    position_m = [0.0, 0.0, 1.0]        # NED, m
    bend_radius_mm = 240.0              # optional, bends only (default 1.5 × D)
    reducer_length_mm = 150.0           # optional, reducers only (default 2.5 × (D1 − D2))
    [[pipe]]
    name = "p1"
    from = "base"
    to = "n1"
    section = "round"                   # or "rectangular"
    inner_diameter_mm = 160.0           # round
    # width_mm, height_mm, up = [0, 0, -1]   (rectangular)
    flow_m_s = 0.0                      # optional bulk mean flow, + from `from` to `to`

Node kinds are inferred from the graph (contract A): degree 1 ``open_end``; degree 2 collinear
same section ``straight``; collinear different diameter ``reducer`` (a cone of
``reducer_length_mm`` centred on the node, trimming both pipes by half of it); non-collinear
``bend`` (a circular arc of ``bend_radius_mm`` tangent to both pipes, trimming them by R·tan(θ/2),
θ the deflection angle); degree ≥ 3 ``junction`` (the pipes meet at the node point).

Every problem is reported before any simulation as one :class:`~mauv.io.config.ConfigError` line
``<file>: <key path>: got <value>: <what is allowed>`` naming the node or pipe.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import itertools
import math
import tomllib
from pathlib import Path
from typing import Annotated, Literal

import networkx as nx
import numpy as np
from pydantic import Field, model_validator

from mauv.io.config import MISSING, ConfigError, ConfigProblem, StrictModel, load_toml, raise_problems
from mauv.world.geometry import Primitive, WorldGeometry

# ------------------------------------------------------------------------------ constants

DEFAULT_BEND_RADIUS_D = 1.5
"""Default bend radius in pipe diameters: the long-radius elbow (ASME B16.9: R = 1.5 D)."""
MIN_BEND_RADIUS_D = 1.0
"""Smallest bend radius accepted, in diameters: the short-radius elbow (ASME B16.9: R = 1.0 D).
The geometric limit is R > D/2 (below it the torus intersects itself)."""
DEFAULT_REDUCER_LENGTH_PER_DIAMETER_STEP = 2.5
"""Default reducer length per mm of diameter change: ASME B16.9 gives 140 mm for a 6 × 4 in
concentric reducer with 54 mm OD difference (ratio 2.6); 2.5 is the rounded ratio (a cone
half-angle of atan(1/5) = 11.3°)."""
COLLINEAR_TOL_RAD = 1e-4
"""Two pipes at a node are collinear if the deflection angle is below this (0.006°)."""
MIN_JUNCTION_ANGLE_DEG = 30.0
"""Pipes meeting at a junction must be at least this far apart in angle (else they overlap)."""
MIN_PIPE_LENGTH_M = 1e-3
"""A pipe shorter than this (node to node) is an error (zero-length pipe)."""
FLOW_BALANCE_TOL = 1e-6
"""Volume flow imbalance allowed at an inner node, m³/s (continuity, incompressible water)."""

NODE_KINDS = ("open_end", "straight", "reducer", "bend", "junction")


# ------------------------------------------------------------------------------ file schema


Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class WorldInfo(StrictModel):
    name: Annotated[str, Field(min_length=1)]
    description: str = ""
    start: str | None = None  # default launch node (an open end) for missions
    target: str | None = None  # default mission target node


class NodeSpec(StrictModel):
    name: Annotated[str, Field(min_length=1)]
    position_m: Vec3
    bend_radius_mm: Annotated[float, Field(gt=0)] | None = None
    reducer_length_mm: Annotated[float, Field(gt=0)] | None = None


class PipeSpec(StrictModel):
    name: Annotated[str, Field(min_length=1)]
    from_: Annotated[str, Field(alias="from", min_length=1)]
    to: Annotated[str, Field(min_length=1)]
    section: Literal["round", "rectangular"] = "round"
    inner_diameter_mm: Annotated[float, Field(gt=0)] | None = None
    width_mm: Annotated[float, Field(gt=0)] | None = None
    height_mm: Annotated[float, Field(gt=0)] | None = None
    up: Vec3 | None = None
    flow_m_s: float = 0.0

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data):
        # the generic "unknown key" message would list the Python name ``from_``; list the TOML keys
        if isinstance(data, dict):
            allowed = [f.alias or name for name, f in cls.model_fields.items()]
            unknown = [k for k in data if k not in allowed]
            if unknown:
                raise ConfigProblem([((k,), data[k], "unknown key; allowed keys here: " + ", ".join(allowed)) for k in unknown])
        return data

    @model_validator(mode="after")
    def _section_keys(self) -> PipeSpec:
        problems = []
        if self.section == "round":
            if self.inner_diameter_mm is None:
                problems.append((("inner_diameter_mm",), MISSING, f"pipe {self.name!r}: a round pipe needs inner_diameter_mm (> 0)"))
            for key in ("width_mm", "height_mm", "up"):
                if getattr(self, key) is not None:
                    problems.append(((key,), getattr(self, key), f"pipe {self.name!r}: only for section = \"rectangular\""))
        else:
            if self.inner_diameter_mm is not None:
                problems.append((("inner_diameter_mm",), self.inner_diameter_mm, f"pipe {self.name!r}: a rectangular pipe takes width_mm and height_mm, not inner_diameter_mm"))
            for key in ("width_mm", "height_mm"):
                if getattr(self, key) is None:
                    problems.append(((key,), MISSING, f"pipe {self.name!r}: a rectangular pipe needs width_mm and height_mm (> 0)"))
            if self.up is not None and not np.linalg.norm(self.up) > 0:
                problems.append((("up",), self.up, f"pipe {self.name!r}: must be a nonzero vector (NED)"))
        if problems:
            raise ConfigProblem(problems)
        return self


class WorldFile(StrictModel):
    world: WorldInfo
    node: Annotated[list[NodeSpec], Field(min_length=2)]
    pipe: Annotated[list[PipeSpec], Field(min_length=1)]


# ------------------------------------------------------------------------------ records


@dataclasses.dataclass(frozen=True, eq=False)
class Pipe:
    """One pipe of the network (SI units).

    ``diameter`` m (round: inner diameter; rectangular: min(width, height)), ``width``/``height``
    m (rectangular; round: the diameter), ``up`` (3,) NED (rectangular cross-section axis),
    ``length`` m node to node, ``flow`` m/s signed from ``from_node`` to ``to_node``,
    ``direction`` (3,) unit from ``from_node`` to ``to_node``, ``primitive`` the index of its
    straight/box primitive (None if the bends at both ends use it up entirely).
    """

    name: str
    index: int
    from_node: str
    to_node: str
    section: str
    diameter: float
    width: float
    height: float
    up: np.ndarray | None
    flow: float
    length: float
    direction: np.ndarray
    primitive: int | None

    @property
    def area(self) -> float:
        """Free cross-section area, m²."""
        if self.section == "round":
            return math.pi * self.diameter**2 / 4.0
        return self.width * self.height

    @property
    def radius(self) -> float:
        """Wall radius, m (rectangular: half of the smaller side)."""
        return 0.5 * self.diameter


@dataclasses.dataclass(frozen=True, eq=False)
class Network:
    """A validated pipe network (plain Python/NumPy; contract A).

    ``graph``: :class:`networkx.Graph`; node attributes ``position`` (3,) NED m and ``kind``
    (:data:`NODE_KINDS`), plus ``bend_radius``/``bend_angle`` (m, rad) at bends and
    ``reducer_length`` (m) at reducers; edge attributes ``pipe``, ``section``, ``diameter``,
    ``width``, ``height`` (m), ``length`` (m, straight node-to-node distance), ``flow`` (m/s,
    signed from ``from_node``) and ``from_node``. ``primitives``: the centerline primitives;
    ``geometry``: the same as a :class:`~mauv.world.geometry.WorldGeometry`. ``start`` and
    ``target``: the file's default launch node and mission target (``[world]`` keys; or None).
    """

    name: str
    description: str
    source: str
    start: str | None
    target: str | None
    graph: nx.Graph
    primitives: tuple[Primitive, ...]
    geometry: WorldGeometry
    pipes: tuple[Pipe, ...]
    node_primitive: dict  # node name → primitive index (arc at a bend, cone at a reducer)

    def pipe_of(self, name: str) -> Pipe:
        """The :class:`Pipe` called ``name`` (KeyError naming the known pipes otherwise)."""
        for pipe in self.pipes:
            if pipe.name == name:
                return pipe
        raise KeyError(f"world {self.name!r}: no pipe {name!r}; pipes: {', '.join(p.name for p in self.pipes)}")

    def node_position(self, name: str) -> np.ndarray:
        """Position (3,) NED m of node ``name``."""
        if name not in self.graph:
            raise KeyError(f"world {self.name!r}: no node {name!r}; nodes: {', '.join(self.graph.nodes)}")
        return self.graph.nodes[name]["position"].copy()

    def node_kind(self, name: str) -> str:
        self.node_position(name)
        return self.graph.nodes[name]["kind"]

    def pipe_between(self, u: str, v: str) -> Pipe:
        """The :class:`Pipe` joining nodes ``u`` and ``v`` (either order)."""
        return self._pipe_for_edge((u, v))

    def _pipe_for_edge(self, edge) -> Pipe:
        if isinstance(edge, str):
            return self.pipe_of(edge)
        u, v = edge[0], edge[1]
        if not self.graph.has_edge(u, v):
            raise KeyError(f"world {self.name!r}: no pipe between {u!r} and {v!r}")
        return self.pipe_of(self.graph.edges[u, v]["pipe"])

    def free_diameter(self, edge) -> float:
        """Free diameter (m) of a pipe — an edge ``(u, v)`` or a pipe name: round D, rectangular min side."""
        return self._pipe_for_edge(edge).diameter

    def route_primitives(self, node_path) -> list[tuple[int, bool]]:
        """The centerline through consecutive nodes: ``[(primitive_index, forward), ...]``.

        Straights (or boxes) of each pipe, the arc at every bend node and the cone at every
        reducer node passed through; at a junction or straight node the two straights meet at the
        node point (a corner at a junction). ``forward`` is True when the route runs in the
        primitive's +s direction. A route may not reverse on itself at a node.
        """
        path = list(node_path)
        if len(path) < 2:
            raise ValueError(f"world {self.name!r}: a route needs at least two nodes, got {path}")
        for name in path:
            if name not in self.graph:
                raise KeyError(f"world {self.name!r}: route node {name!r} is not in the network; nodes: {', '.join(self.graph.nodes)}")
        out: list[tuple[int, bool]] = []
        prev_pipe: Pipe | None = None
        for i, (a, b) in enumerate(zip(path[:-1], path[1:])):
            if not self.graph.has_edge(a, b):
                raise ValueError(f"world {self.name!r}: route step {a!r} → {b!r} is not a pipe")
            pipe = self.pipe_of(self.graph.edges[a, b]["pipe"])
            if prev_pipe is not None:
                if pipe is prev_pipe:
                    raise ValueError(f"world {self.name!r}: route reverses at node {a!r} (back along pipe {pipe.name!r}); split it into legs")
                idx = self.node_primitive.get(a)
                if idx is not None:
                    prim = self.primitives[idx]
                    out.append((idx, prim.joins[0] == prev_pipe.name))
            if pipe.primitive is not None:
                out.append((pipe.primitive, pipe.from_node == a))
            prev_pipe = pipe
        return out

    def route_length(self, node_path) -> float:
        """Centerline length (m) of a route (the sum of its primitives' lengths)."""
        return float(sum(self.primitives[i].length for i, _ in self.route_primitives(node_path)))

    @property
    def open_ends(self) -> list[str]:
        return [n for n, kind in self.graph.nodes(data="kind") if kind == "open_end"]

    @property
    def total_length(self) -> float:
        """Centerline length of all primitives, m."""
        return float(sum(p.length for p in self.primitives))


# ------------------------------------------------------------------------------ loading


def _worlds_dir():
    return importlib.resources.files("mauv").joinpath("data", "worlds")


def list_worlds() -> list[str]:
    """Names of the shipped worlds (``mauv/data/worlds/<name>.toml`` with a ``[world]`` table), sorted."""
    names = []
    for entry in _worlds_dir().iterdir():
        if entry.name.endswith(".toml"):
            try:
                is_world = "world" in tomllib.loads(entry.read_text(encoding="utf-8"))
            except (OSError, tomllib.TOMLDecodeError):
                is_world = False
            if is_world:
                names.append(entry.name[: -len(".toml")])
    return sorted(names)


def _resolve_world(name_or_path):
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or text.endswith(".toml") or "/" in text or "\\" in text:
        return Path(name_or_path)
    names = list_worlds()
    if text not in names:
        raise ConfigError(
            [f"world {text!r}: got {text!r}: unknown world name; available: {', '.join(names)} (or give the path of a .toml file)"],
            text,
        )
    return _worlds_dir().joinpath(f"{text}.toml")


def load_world(name_or_path) -> Network:
    """Read, validate and build a world: a shipped name (``"lab"``) or the path of a TOML file.

    Raises :class:`~mauv.io.config.ConfigError` (one line per problem, naming the file, the key
    path, the value and the node or pipe) for malformed files and inconsistent networks.
    """
    path = _resolve_world(name_or_path)
    spec = load_toml(path, WorldFile)
    return build_network(spec, str(path))


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _perpendicular(u):
    """A unit vector ⟂ u (deterministic: the cross product with the least aligned axis)."""
    axis = np.eye(3)[int(np.argmin(np.abs(u)))]
    return _unit(np.cross(u, axis))


def _segment_distance(p0, p1, q0, q1) -> float:
    """Minimum distance between segments p0–p1 and q0–q1 (clamped closest points; Ericson §5.1.9)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    c = d1 @ r
    b = d1 @ d2
    denom = a * e - b * b
    s = np.clip((b * f - c * e) / denom, 0.0, 1.0) if denom > 1e-12 * a * e else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        t, s = 0.0, np.clip(-c / a, 0.0, 1.0)
    elif t > 1.0:
        t, s = 1.0, np.clip((b - c) / a, 0.0, 1.0)
    return float(np.linalg.norm((p0 + s * d1) - (q0 + t * d2)))


def build_network(spec: WorldFile, source: str) -> Network:
    """Check a validated :class:`WorldFile` for network consistency and build the :class:`Network`."""
    problems: list[tuple] = []

    # ---- names
    node_index: dict[str, int] = {}
    for i, node in enumerate(spec.node):
        if node.name in node_index:
            problems.append((("node", i, "name"), node.name, f"duplicate node name (also node[{node_index[node.name]}])"))
        else:
            node_index[node.name] = i
    pipe_index: dict[str, int] = {}
    for j, pipe in enumerate(spec.pipe):
        if pipe.name in pipe_index:
            problems.append((("pipe", j, "name"), pipe.name, f"duplicate pipe name (also pipe[{pipe_index[pipe.name]}])"))
        else:
            pipe_index[pipe.name] = j
    known = ", ".join(node_index)
    for j, pipe in enumerate(spec.pipe):
        for key, value in (("from", pipe.from_), ("to", pipe.to)):
            if value not in node_index:
                problems.append((("pipe", j, key), value, f"pipe {pipe.name!r}: unknown node; nodes: {known}"))
    for key in ("start", "target"):
        value = getattr(spec.world, key)
        if value is not None and value not in node_index:
            problems.append((("world", key), value, f"unknown node; nodes: {known}"))
    raise_problems(source, problems)

    pos = {n.name: np.asarray(n.position_m, dtype=float) for n in spec.node}
    seen_pairs: dict[frozenset, int] = {}
    for j, pipe in enumerate(spec.pipe):
        if pipe.from_ == pipe.to:
            problems.append((("pipe", j, "to"), pipe.to, f"pipe {pipe.name!r}: a pipe must join two different nodes"))
            continue
        length = float(np.linalg.norm(pos[pipe.to] - pos[pipe.from_]))
        if length < MIN_PIPE_LENGTH_M:
            problems.append(
                (("pipe", j), pipe.name, f"pipe {pipe.name!r}: zero-length pipe ({length * 1e3:.3g} mm between nodes {pipe.from_!r} and {pipe.to!r}); must be >= {MIN_PIPE_LENGTH_M * 1e3:g} mm")
            )
        pair = frozenset((pipe.from_, pipe.to))
        if pair in seen_pairs:
            other = spec.pipe[seen_pairs[pair]].name
            problems.append((("pipe", j), pipe.name, f"pipe {pipe.name!r}: overlaps pipe {other!r} (both join {pipe.from_!r} and {pipe.to!r}); at most one pipe per node pair"))
        else:
            seen_pairs[pair] = j
    raise_problems(source, problems)

    # ---- graph and connectivity
    graph = nx.Graph()
    for n in spec.node:
        graph.add_node(n.name, position=pos[n.name].copy())
    for j, pipe in enumerate(spec.pipe):
        graph.add_edge(pipe.from_, pipe.to, index=j)
    components = sorted(nx.connected_components(graph), key=lambda c: min(node_index[n] for n in c))
    if len(components) > 1:
        main = components[0]
        for comp in components[1:]:
            first = min(comp, key=lambda n: node_index[n])
            problems.append(
                (("node", node_index[first], "name"), first,
                 f"disconnected network: node(s) {', '.join(sorted(comp, key=node_index.get))} are not connected to node {spec.node[0].name!r}"
                 f" ({len(main)} node(s)); every node must be reachable through pipes")
            )
    raise_problems(source, problems)

    # ---- pipe records (directions, section)
    section = {}
    for j, p in enumerate(spec.pipe):
        if p.section == "round":
            d = p.inner_diameter_mm * 1e-3
            section[j] = ("round", d, d, d, None)
        else:
            w, h = p.width_mm * 1e-3, p.height_mm * 1e-3
            up = _unit(p.up if p.up is not None else [0.0, 0.0, -1.0])
            section[j] = ("rectangular", min(w, h), w, h, up)
    direction = {j: _unit(pos[p.to] - pos[p.from_]) for j, p in enumerate(spec.pipe)}
    plen = {j: float(np.linalg.norm(pos[p.to] - pos[p.from_])) for j, p in enumerate(spec.pipe)}
    for j, p in enumerate(spec.pipe):
        if section[j][0] == "rectangular":
            up = section[j][4]
            if abs(up @ direction[j]) > 1.0 - 1e-9:
                problems.append((("pipe", j, "up"), p.up if p.up is not None else [0.0, 0.0, -1.0], f"pipe {p.name!r}: 'up' must not be parallel to the pipe axis"))
    raise_problems(source, problems)

    # ---- node kinds and per-node geometry
    def away(j, node):
        """Unit direction from ``node`` along pipe j."""
        return direction[j] if spec.pipe[j].from_ == node else -direction[j]

    kind: dict[str, str] = {}
    trim: dict[tuple[int, str], float] = {}  # (pipe, node) → length cut off at that end, m
    node_info: dict[str, dict] = {}
    for i, n in enumerate(spec.node):
        incident = sorted(graph.edges[n.name, nb]["index"] for nb in graph.neighbors(n.name))
        deg = len(incident)
        where = ("node", i)
        if deg == 1:
            kind[n.name] = "open_end"
        elif deg == 2:
            ja, jb = incident
            t_in, t_out = -away(ja, n.name), away(jb, n.name)
            cosang = float(np.clip(t_in @ t_out, -1.0, 1.0))
            theta = math.acos(cosang)
            sa, sb = section[ja], section[jb]
            names = f"pipes {spec.pipe[ja].name!r} and {spec.pipe[jb].name!r}"
            if theta < COLLINEAR_TOL_RAD:
                if sa[0] != sb[0]:
                    problems.append((where, n.name, f"node {n.name!r}: joins a round and a rectangular pipe ({names}); a section change is not supported"))
                    kind[n.name] = "straight"
                elif sa[0] == "rectangular" and (abs(sa[2] - sb[2]) > 1e-9 or abs(sa[3] - sb[3]) > 1e-9 or abs(sa[4] @ sb[4]) < 1 - 1e-9):
                    problems.append((where, n.name, f"node {n.name!r}: rectangular {names} differ in size or orientation; rectangular reducers are not supported"))
                    kind[n.name] = "straight"
                elif abs(sa[1] - sb[1]) > 1e-9:
                    kind[n.name] = "reducer"
                    length = (n.reducer_length_mm * 1e-3 if n.reducer_length_mm is not None
                              else DEFAULT_REDUCER_LENGTH_PER_DIAMETER_STEP * abs(sa[1] - sb[1]))
                    node_info[n.name] = {"reducer_length": length}
                    trim[(ja, n.name)] = trim[(jb, n.name)] = 0.5 * length
                else:
                    kind[n.name] = "straight"
            else:
                kind[n.name] = "bend"
                if sa[0] != "round" or sb[0] != "round":
                    problems.append((where, n.name, f"node {n.name!r}: a bend between {names}; bends are only supported for round pipes (rectangular pipe at a bend)"))
                elif abs(sa[1] - sb[1]) > 1e-9:
                    problems.append((where, n.name, f"node {n.name!r}: {names} differ in diameter ({sa[1] * 1e3:g} and {sb[1] * 1e3:g} mm) at a non-collinear node; a reducer must sit between collinear pipes"))
                elif math.pi - theta < 1e-6:
                    problems.append((where, n.name, f"node {n.name!r}: {names} run back along each other (180° turn); they overlap"))
                else:
                    diameter = sa[1]
                    radius = n.bend_radius_mm * 1e-3 if n.bend_radius_mm is not None else DEFAULT_BEND_RADIUS_D * diameter
                    if radius < MIN_BEND_RADIUS_D * diameter - 1e-12:
                        problems.append(
                            ((*where, "bend_radius_mm"), n.bend_radius_mm,
                             f"node {n.name!r}: bend too tight for the {diameter * 1e3:g} mm pipes: the bend radius must be >= {MIN_BEND_RADIUS_D:g} × D = {MIN_BEND_RADIUS_D * diameter * 1e3:g} mm")
                        )
                    t = radius * math.tan(0.5 * theta)
                    node_info[n.name] = {"bend_radius": radius, "bend_angle": theta, "trim": t, "pipes": (ja, jb)}
                    trim[(ja, n.name)] = trim[(jb, n.name)] = t
        else:
            kind[n.name] = "junction"
            for ja, jb in itertools.combinations(incident, 2):
                ang = math.degrees(math.acos(float(np.clip(away(ja, n.name) @ away(jb, n.name), -1.0, 1.0))))
                if ang < MIN_JUNCTION_ANGLE_DEG:
                    problems.append((where, n.name, f"node {n.name!r}: pipes {spec.pipe[ja].name!r} and {spec.pipe[jb].name!r} leave the junction {ang:.3g}° apart; they overlap (must be >= {MIN_JUNCTION_ANGLE_DEG:g}°)"))
        if n.bend_radius_mm is not None and kind[n.name] != "bend":
            problems.append(((*where, "bend_radius_mm"), n.bend_radius_mm, f"node {n.name!r}: bend_radius_mm is only for a bend (a two-pipe non-collinear node); this node is a {kind[n.name]}"))
        if n.reducer_length_mm is not None and kind[n.name] != "reducer":
            problems.append(((*where, "reducer_length_mm"), n.reducer_length_mm, f"node {n.name!r}: reducer_length_mm is only for a reducer (two collinear pipes of different diameter); this node is a {kind[n.name]}"))
    start = spec.world.start
    if start is not None and kind[start] != "open_end":
        problems.append((("world", "start"), start, f"the start node must be an open end (a launch/recovery point); {start!r} is a {kind[start]}; open ends: {', '.join(n for n in kind if kind[n] == 'open_end')}"))
    raise_problems(source, problems)

    # ---- trims must fit in the pipes
    for j, p in enumerate(spec.pipe):
        t0, t1 = trim.get((j, p.from_), 0.0), trim.get((j, p.to), 0.0)
        if t0 + t1 > plen[j] + 1e-9:
            ends = [f"{k} {n!r} takes {t * 1e3:.4g} mm" for n, t, k in ((p.from_, t0, kind[p.from_]), (p.to, t1, kind[p.to])) if t > 0]
            problems.append(
                (("pipe", j), p.name,
                 f"pipe {p.name!r} is {plen[j] * 1e3:.4g} mm long but its fittings need {(t0 + t1) * 1e3:.4g} mm ({'; '.join(ends)}): bend too tight or pipe too short")
            )
    raise_problems(source, problems)

    # ---- overlapping / crossing pipes (non-adjacent pairs)
    for ja, jb in itertools.combinations(range(len(spec.pipe)), 2):
        pa, pb = spec.pipe[ja], spec.pipe[jb]
        if {pa.from_, pa.to} & {pb.from_, pb.to}:
            continue
        ra = 0.5 * math.hypot(section[ja][2], section[ja][3]) if section[ja][0] == "rectangular" else 0.5 * section[ja][1]
        rb = 0.5 * math.hypot(section[jb][2], section[jb][3]) if section[jb][0] == "rectangular" else 0.5 * section[jb][1]
        dist = _segment_distance(pos[pa.from_], pos[pa.to], pos[pb.from_], pos[pb.to])
        if dist < ra + rb:
            problems.append(
                (("pipe", jb), pb.name,
                 f"pipe {pb.name!r} overlaps/crosses pipe {pa.name!r}: centerlines {dist * 1e3:.4g} mm apart, need >= {(ra + rb) * 1e3:.4g} mm (sum of their radii)")
            )
    raise_problems(source, problems)

    # ---- flow continuity at inner nodes (incompressible: Σ Q_in = Σ Q_out)
    areas = {j: (math.pi * section[j][1] ** 2 / 4.0 if section[j][0] == "round" else section[j][2] * section[j][3]) for j in section}
    for i, n in enumerate(spec.node):
        if kind[n.name] == "open_end":
            continue
        net = 0.0
        for nb in graph.neighbors(n.name):
            j = graph.edges[n.name, nb]["index"]
            q = spec.pipe[j].flow_m_s * areas[j]
            net += q if spec.pipe[j].to == n.name else -q
        if abs(net) > FLOW_BALANCE_TOL:
            problems.append(
                (("node", i), n.name, f"node {n.name!r}: the pipes' flow_m_s do not balance (net inflow {net * 1e3:.4g} L/s); volume flow must be conserved at a {kind[n.name]}")
            )
    raise_problems(source, problems)

    # ---- primitives
    primitives: list[Primitive] = []
    pipes: list[Pipe] = []
    node_primitive: dict[str, int] = {}

    def cap_for(j, node):
        k = kind[node]
        if section[j][0] == "rectangular":
            return "flat" if k == "open_end" else "open"
        return "round" if k in ("open_end", "bend", "junction") else "open"

    for j, p in enumerate(spec.pipe):
        sec, diameter, w, h, up = section[j]
        t0, t1 = trim.get((j, p.from_), 0.0), trim.get((j, p.to), 0.0)
        u = direction[j]
        remaining = plen[j] - t0 - t1
        prim_index = None
        if remaining > 1e-9:
            if sec == "round":
                e2 = _perpendicular(u)
                hw = hh = 0.5 * diameter
            else:
                e3 = _unit(up - (up @ u) * u)  # height axis (towards `up`)
                e2 = np.cross(e3, u)  # width axis ⟂ axis and up
                hw, hh = 0.5 * w, 0.5 * h
            e3 = np.cross(u, e2)
            prim_index = len(primitives)
            primitives.append(
                Primitive(
                    kind="straight" if sec == "round" else "box",
                    length=remaining,
                    origin=pos[p.from_] + t0 * u,
                    e1=u.copy(), e2=e2, e3=e3,
                    r0=0.5 * diameter, r1=0.5 * diameter,
                    half_width=hw, half_height=hh,
                    bend_radius=0.0, angle=0.0,
                    cap0=cap_for(j, p.from_), cap1=cap_for(j, p.to),
                    flow=p.flow_m_s, pipe=p.name, node=None, joins=(p.name, p.name),
                )
            )
        pipes.append(
            Pipe(
                name=p.name, index=j, from_node=p.from_, to_node=p.to, section=sec,
                diameter=diameter, width=w, height=h, up=None if up is None else up.copy(),
                flow=p.flow_m_s, length=plen[j], direction=u.copy(), primitive=prim_index,
            )
        )

    for i, n in enumerate(spec.node):
        info = node_info.get(n.name)
        if info is None:
            continue
        incident = sorted(graph.edges[n.name, nb]["index"] for nb in graph.neighbors(n.name))
        ja, jb = incident
        t_in, t_out = -away(ja, n.name), away(jb, n.name)
        # flow along +s (from pipe ja into pipe jb) at the primitive's start (pipe ja's end)
        flow_in = spec.pipe[ja].flow_m_s * (1.0 if spec.pipe[ja].to == n.name else -1.0)
        node_pos = pos[n.name]
        if kind[n.name] == "bend":
            R, theta, t = info["bend_radius"], info["bend_angle"], info["trim"]
            start = node_pos - t * t_in
            inward = _unit(t_out - (t_out @ t_in) * t_in)
            centre = start + R * inward
            e1, e2 = -inward, t_in.copy()
            prim = Primitive(
                kind="arc", length=R * theta, origin=centre, e1=e1, e2=e2, e3=np.cross(e1, e2),
                r0=section[ja][1] / 2, r1=section[ja][1] / 2,
                half_width=section[ja][1] / 2, half_height=section[ja][1] / 2,
                bend_radius=R, angle=theta, cap0="round", cap1="round", flow=flow_in,
                pipe=None, node=n.name, joins=(spec.pipe[ja].name, spec.pipe[jb].name),
            )
        else:  # reducer
            L = info["reducer_length"]
            e1 = t_in.copy()
            e2 = _perpendicular(e1)
            prim = Primitive(
                kind="cone", length=L, origin=node_pos - 0.5 * L * e1, e1=e1, e2=e2, e3=np.cross(e1, e2),
                r0=section[ja][1] / 2, r1=section[jb][1] / 2,
                half_width=section[ja][1] / 2, half_height=section[ja][1] / 2,
                bend_radius=0.0, angle=0.0, cap0="open", cap1="open", flow=flow_in,
                pipe=None, node=n.name, joins=(spec.pipe[ja].name, spec.pipe[jb].name),
            )
        node_primitive[n.name] = len(primitives)
        primitives.append(prim)

    # ---- graph attributes (contract A)
    for n in spec.node:
        graph.nodes[n.name]["kind"] = kind[n.name]
        for key, value in node_info.get(n.name, {}).items():
            if key in ("bend_radius", "bend_angle", "reducer_length"):
                graph.nodes[n.name][key] = value
    for pipe in pipes:
        attrs = graph.edges[pipe.from_node, pipe.to_node]
        attrs.update(
            pipe=pipe.name, section=pipe.section, diameter=pipe.diameter, length=pipe.length,
            flow=pipe.flow, from_node=pipe.from_node,
        )
        if pipe.section == "rectangular":
            attrs.update(width=pipe.width, height=pipe.height)
    return Network(
        name=spec.world.name,
        description=spec.world.description,
        source=source,
        start=spec.world.start,
        target=spec.world.target,
        graph=graph,
        primitives=tuple(primitives),
        geometry=WorldGeometry.from_primitives(primitives),
        pipes=tuple(pipes),
        node_primitive=node_primitive,
    )
