"""The mission reference: dense centerline samples of an out-and-back route with a speed profile.

:func:`build_reference` samples the route of :func:`mauv.mission.planner.plan_route` every
``spacing`` (1 cm) along the network's centerline primitives (straights, bend arcs, reducer cones;
NED, m) and returns a :class:`Reference` of fixed-size arrays (padded to ``pad_to`` so every
mission of one route length shares one compiled scan). Arc length ``s`` runs over both legs.

Geometry at the route's nodes (planner module docstring):

- **bends**: the network's arc primitive (radius R);
- **junction turns**: the planner's fillet of radius r_t replaces the corner of the two straights
  (trimmed r_t·tan(θ/2) from the node); with r_t = 0 the corner is kept as two samples at the node
  (incoming and outgoing tangent) and the first is a **stop**: the vehicle stops at the node and
  turns in place. With ``junction_stop`` (default) the vehicle also stops at the start of a fillet,
  so it enters every junction turn from rest, aligned;
- **the target**: a stop; the return leg starts with a duplicate sample of opposite tangent and
  ``heading_sign`` −1: the vehicle travels back **in reverse** along the same centerline (it cannot
  turn round in its pipe; see :mod:`mauv.mission.planner`).

**Speed profile** (m/s, along the tangent, ≥ 0): the cap per sample is ``cruise_speed`` on the
outbound leg and ``return_speed`` (default √0.8 × cruise: reverse thrust ≈ 0.8 × forward with the
same quadratic drag gives √0.8 of the speed at equal throttle) on the return; in curves the
lateral-acceleration rule v ≤ √(a_lat R) (R the bend or fillet radius; the centripetal
acceleration v²/R is what the vehicle must generate by yawing/pitching into the curve, and what
pushes a lagging hull to the outer wall) and v ≤ ``bend_speed``; cones at ``bend_speed``; 0 at the
first sample, at stops and at the end. The cap is made feasible for the acceleration limit by a
forward and a backward pass, v_i² ≤ v_{i−1}² + 2 a Δs_i and v_i² ≤ v_{i+1}² + 2 a Δs_{i+1}, so the
vehicle starts from rest, decelerates to 0 before every stop and reaches each curve's speed before
the curve starts.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mauv.core.pytree import pytree_dataclass
from mauv.mission.planner import COLLINEAR_RAD, MissionPlanningError, fillet

Array = Any


@pytree_dataclass
class Reference:
    """Dense reference samples (K rows; the first ``n`` are the route, the rest repeat the end).

    ``s`` (K,) m arc length; ``position`` (K, 3) NED m; ``tangent`` (K, 3) unit, direction of
    travel (increasing s); ``heading_sign`` (K,) +1 when body x points along the tangent, −1 in
    reverse; ``speed`` (K,) m/s profile; ``radius`` (K,) m local wall radius; ``stop`` (K,) 1 where
    the vehicle must stop (and turn in place); ``leg`` (K,) 0 outbound, 1 return; ``curvature``
    (K,) 1/m; ``next_stop`` (K,) int32 index of the first stop at or after each sample; ``n``
    int32 number of route samples; ``target_index`` int32 the sample where the vehicle stops at the
    target (the last outbound sample: ``position[target_index]`` is the arrival point, inset from an
    open-end target); ``cruise_speed`` m/s (the outbound cap); ``roll_axis`` (K, 3) the body y
    axis the attitude set-point turns to where the hull points within 30° of the vertical, from
    the entry pipe's level axis to the exit pipe's along a vertical run (see :func:`roll_axes`);
    ``lookahead`` (K,) m the line-of-sight lookahead on that sample (0: the guidance's own; None:
    0 everywhere).
    """

    s: Array
    position: Array
    tangent: Array
    heading_sign: Array
    speed: Array
    radius: Array
    stop: Array
    leg: Array
    curvature: Array
    next_stop: Array
    n: Array
    target_index: Array
    cruise_speed: Array
    roll_axis: Array = None
    lookahead: Array = None


class _Piece:
    """Samples of one centerline piece: points (M, 3), tangents (M, 3), radius (M,), curvature, kind."""

    def __init__(self, points, tangents, radius, curvature, kind):
        self.points = np.asarray(points, float)
        self.tangents = np.asarray(tangents, float)
        self.radius = np.broadcast_to(np.asarray(radius, float), (len(self.points),)).copy()
        self.curvature = float(curvature)
        self.kind = kind

    def trim(self, head: float = 0.0, tail: float = 0.0, where: str = "") -> _Piece:
        """The piece without its first ``head`` and last ``tail`` metres (a straight: exact end points)."""
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        length = s[-1]
        if head + tail >= length - 1e-9:
            raise MissionPlanningError(f"{where}: the junction fillet needs {1e3 * (head + tail):.0f} mm of straight "
                                       f"pipe, only {1e3 * length:.0f} mm there")
        keep = (s > head + 1e-9) & (s < length - tail - 1e-9)
        t0, t1 = self.tangents[0], self.tangents[-1]
        pts = [self.points[0] + head * t0] + list(self.points[keep]) + [self.points[-1] - tail * t1]
        tans = [t0] + list(self.tangents[keep]) + [t1]
        return _Piece(pts, tans, self.radius[0], self.curvature, self.kind)


def bend_shift(bend_radius: float, pipe_radius: float, hull_spheres, crab: float = 0.0) -> float:
    """Inward offset δ (m) of the reference in a bend that maximises a rigid hull's worst wall
    clearance. The hull (``hull_spheres`` = (centres (S, 3) body m, radii (S,))) is tangent to the
    arc at its origin, moved δ towards the bend centre; a sphere at axial position x and lateral
    reach ℓ = √(y² + z²) (any roll: its worst side w = ±ℓ in the bend plane) sits
    √((R − δ − w)² + x²) − R from the centerline circle, so its clearance is ρ − |that| − r.
    ``crab`` (rad): the hull's nose turned that much towards the bend centre (the sphere's in-plane
    position rotated: inward x sin c + w cos c, axial x cos c − w sin c). δ is the best of a 0.1 mm
    grid on [0, ρ). None: no shift."""
    if hull_spheres is None:
        return 0.0
    centres, radii = (np.asarray(a, float) for a in hull_spheres)
    lateral = np.hypot(centres[:, 1], centres[:, 2])
    delta = np.arange(0.0, pipe_radius, 1e-4)[:, None]
    worst = np.full(delta.shape[0], np.inf)
    for side in (1.0, -1.0):
        w = side * lateral
        inward = centres[:, 0] * math.sin(crab) + w * math.cos(crab)
        axial = centres[:, 0] * math.cos(crab) - w * math.sin(crab)
        dist = np.hypot(bend_radius - delta - inward, axial) - bend_radius
        worst = np.minimum(worst, np.min(pipe_radius - np.abs(dist) - radii, axis=1))
    return float(delta[np.argmax(worst), 0])


def _bend_plane_distance(points, bend_radius: float, bend_angle: float):
    """Distance (m) of in-plane points (..., 2) from a bend's centerline: the arc of radius R about
    the origin from angle 0 to θ (counter-clockwise, starting at (R, 0) heading +y), continued by
    its incoming straight (x = R, y ≤ 0) and its outgoing straight (from the arc's end along its
    tangent). Where a point lies beyond a piece's end that piece does not count."""
    pts = np.asarray(points, float)
    angle = np.arctan2(pts[..., 1], pts[..., 0])
    on_arc = (angle >= 0.0) & (angle <= bend_angle)
    d_arc = np.where(on_arc, np.abs(np.hypot(pts[..., 0], pts[..., 1]) - bend_radius), np.inf)
    d_in = np.where(pts[..., 1] <= 0.0, np.abs(pts[..., 0] - bend_radius), np.inf)
    radial = np.array([math.cos(bend_angle), math.sin(bend_angle)])
    along_out = np.array([-math.sin(bend_angle), math.cos(bend_angle)])
    rel = pts - bend_radius * radial
    d_out = np.where(rel @ along_out >= 0.0, np.abs(rel @ radial), np.inf)
    return np.minimum(d_arc, np.minimum(d_in, d_out))


def hull_bend_clearance(origins, headings, bend_radius: float, pipe_radius: float, bend_angle: float,
                        hull_spheres) -> float:
    """Worst wall clearance (m) of a rigid hull over in-plane poses in a bend (geometry of
    :func:`_bend_plane_distance`): body origin ``origins`` (M, 2) m, body x at angle ``headings``
    (M,) rad in the bend plane. Each sphere's lateral reach ℓ = √(y² + z²) is put on both sides in
    the plane (any roll, as :func:`bend_shift`); clearance = ρ − distance − radius."""
    centres, radii = (np.asarray(a, float) for a in hull_spheres)
    lateral = np.hypot(centres[:, 1], centres[:, 2])
    heading = np.stack([np.cos(headings), np.sin(headings)], -1)[:, None, :]
    normal = np.stack([-np.sin(headings), np.cos(headings)], -1)[:, None, :]
    origins = np.asarray(origins, float)[:, None, :]
    worst = np.inf
    for side in (1.0, -1.0):
        spheres = origins + centres[None, :, 0, None] * heading + side * lateral[None, :, None] * normal
        dist = _bend_plane_distance(spheres, bend_radius, bend_angle)
        worst = min(worst, float(np.min(pipe_radius - dist - radii[None, :])))
    return worst


def chord_poses(bend_radius: float, bend_angle: float, n_chords: int, delta: float, samples: int = 24):
    """In-plane hull poses (origins (M, 2), headings (M,)) of a bend flown as ``n_chords`` straight
    chords between N + 1 vertices on the arc of radius R − δ (equal angles, the first and last at
    the arc's ends), turning in place at every vertex: along each chord with body x along it, and
    at each vertex the heading swept from the previous direction (the incoming straight's at the
    first) to the next (the outgoing straight's at the last)."""
    angles = np.linspace(0.0, bend_angle, n_chords + 1)
    vertices = (bend_radius - delta) * np.stack([np.cos(angles), np.sin(angles)], -1)
    chords = np.diff(vertices, axis=0)
    directions = np.arctan2(chords[:, 1], chords[:, 0])
    sweep = np.concatenate([[0.5 * math.pi], directions, [0.5 * math.pi + bend_angle]])
    f = np.linspace(0.0, 1.0, samples)[:, None]
    origins = [vertices[k] + f * chords[k] for k in range(n_chords)]
    headings = [np.full(samples, directions[k]) for k in range(n_chords)]
    origins += [np.repeat(vertices[k][None], samples, 0) for k in range(n_chords + 1)]
    headings += [np.linspace(sweep[k], sweep[k + 1], samples) for k in range(n_chords + 1)]
    return np.concatenate(origins), np.concatenate(headings)


def chord_shift(bend_radius: float, pipe_radius: float, bend_angle: float, hull_spheres, n_chords: int):
    """(δ, clearance): the inward shift of the chord vertices (best of a 0.5 mm grid on [0, ρ)) that
    maximises the worst clearance of the hull over :func:`chord_poses`, and that clearance (m)."""
    best = (-np.inf, 0.0)
    for delta in np.arange(0.0, pipe_radius, 5e-4):
        clearance = hull_bend_clearance(*chord_poses(bend_radius, bend_angle, n_chords, delta),
                                        bend_radius, pipe_radius, bend_angle, hull_spheres)
        best = max(best, (clearance, float(delta)))
    return best[1], best[0]


#: Length (m) over which the bend shift is blended in and out along the straights either side of
#: an arc (the rigid hull reaches the arc's walls before its origin enters the arc).
BEND_SHIFT_RAMP = 0.25


def _arc_runs(kinds):
    """(a, b) index pairs of the runs of consecutive "arc" samples (a … b − 1)."""
    arc = np.array([k == "arc" for k in kinds])
    edges = np.flatnonzero(np.diff(np.concatenate([[0], arc.astype(int), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def _run_angle(tangents, a: int, b: int) -> float:
    """Turn angle (rad) of the arc run a … b − 1: from the tangent before it to its last one."""
    t0, t1 = tangents[max(a - 1, 0)], tangents[b - 1]
    return math.acos(float(np.clip(t0 @ t1 / (np.linalg.norm(t0) * np.linalg.norm(t1)), -1.0, 1.0)))


def shift_bends(points, tangents, curvature, radius, kinds, hull_spheres, ramp: float = BEND_SHIFT_RAMP,
                crab: float = 0.0, n_chords: int = 0):
    """``points`` with every bend's samples moved towards its centre by :func:`bend_shift` (for a
    hull turned ``crab`` rad nose-in; with ``n_chords`` > 0 by :func:`chord_shift`, for the bend
    flown as that many chords), blended
    in and out over ``ramp`` metres of the adjoining samples (sin² weight). Arc runs are the
    consecutive samples of kind "arc"; the inward normal is the direction of dt/ds."""
    pts = np.array(points, float)
    arc = np.array([k == "arc" for k in kinds])
    if hull_spheres is None or not arc.any():
        return pts
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    offset = np.zeros_like(pts)
    for a, b in _arc_runs(kinds):  # samples a … b−1 are one arc
        run = slice(a, b)
        inward = np.gradient(tangents[run], axis=0) if b - a > 2 else np.zeros((b - a, 3))
        inward = inward / np.maximum(np.linalg.norm(inward, axis=1, keepdims=True), 1e-12)
        if n_chords > 0:
            delta, _ = chord_shift(1.0 / curvature[a], float(np.min(radius[run])), _run_angle(tangents, a, b),
                                   hull_spheres, n_chords)
        else:
            delta = bend_shift(1.0 / curvature[a], float(np.min(radius[run])), hull_spheres, crab)
        offset[run] += delta * inward
        for end, n_end in ((a, inward[0]), (b - 1, inward[-1])):
            d = np.abs(s - s[end])
            near = (~arc) & (d < ramp)
            side = (np.arange(len(s)) < a) if end == a else (np.arange(len(s)) >= b)
            w = np.where(near & side, np.cos(0.5 * math.pi * d / ramp) ** 2, 0.0)
            offset += (delta * w)[:, None] * n_end
    return pts + offset


def chord_bends(points, tangents, radius, curvature, kinds, stops, n_chords: int, spacing: float):
    """One leg's samples with every bend (arc run) replaced by ``n_chords`` straight chords that the
    vehicle flies stop-to-stop, turning in place at each vertex (docs/mission.md "Bends flown as
    chords"). The vertices sit at equal arc-length fractions of the (already shifted) arc samples,
    from the sample before the run (the arc's start) to its last sample (the arc's end); every
    vertex is a corner in the reference's convention — the incoming sample is a stop and a
    duplicate sample carries the outgoing direction. Chord samples: kind "chord", curvature 0,
    radius the run's smallest. Returns the six arrays of :func:`_leg`."""
    pts, tans, rad = (np.asarray(a, float) for a in (points, tangents, radius))
    curv, stop, kinds = np.asarray(curvature, float), np.asarray(stops, float), list(kinds)
    runs = _arc_runs(kinds)
    if n_chords <= 0 or not runs:
        return pts, tans, rad, curv, kinds, stop
    out = [[] for _ in range(6)]

    def emit(p, t, r, c, k, st):
        for lst, value in zip(out, (p, t, r, c, k, st)):
            lst.append(value)

    done = 0
    for a, b in runs:
        first = max(a - 1, 0)  # the arc's start point (the previous piece's last sample)
        for i in range(done, first + 1):
            emit(pts[i], tans[i], rad[i], curv[i], kinds[i], stop[i])
        out[5][-1] = 1.0  # stop at the arc's start and turn onto the first chord
        poly = pts[first:b]
        arc_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
        targets = np.linspace(0.0, arc_s[-1], n_chords + 1)
        vertices = np.stack([np.interp(targets, arc_s, poly[:, j]) for j in range(3)], axis=1)
        r_run = float(np.min(rad[first:b]))
        for k in range(n_chords):
            chord = vertices[k + 1] - vertices[k]
            length = float(np.linalg.norm(chord))
            direction = chord / length
            m = max(1, int(math.ceil(length / spacing - 1e-9)))
            for f in np.linspace(0.0, 1.0, m + 1):  # from the vertex (duplicate, new direction) on
                emit(vertices[k] + f * chord, direction, r_run, 0.0, "chord", 0.0)
            out[5][-1] = 1.0  # stop at the next vertex
        # leave the last vertex along the outgoing direction (the arc's end tangent)
        emit(vertices[-1], tans[b - 1], rad[b - 1], 0.0, "chord", 0.0)
        done = b
    for i in range(done, len(pts)):
        emit(pts[i], tans[i], rad[i], curv[i], kinds[i], stop[i])
    return (np.array(out[0]), np.array(out[1]), np.array(out[2]), np.array(out[3]), out[4], np.array(out[5]))


def _sample_primitive(prim, forward: bool, spacing: float) -> _Piece:
    n = max(1, int(math.ceil(prim.length / spacing - 1e-9)))
    s = np.linspace(0.0, prim.length, n + 1)
    if not forward:
        s = s[::-1]
    pts = np.asarray(prim.point_at(s), float)
    tans = np.asarray(prim.tangent_at(s), float) * (1.0 if forward else -1.0)
    rad = np.asarray(prim.radius_at(s), float)
    curvature = 1.0 / prim.bend_radius if prim.kind == "arc" else 0.0
    return _Piece(pts, tans, rad, curvature, prim.kind)


def _nearest_node(network, point, nodes) -> str:
    best = min(nodes, key=lambda n: float(np.linalg.norm(np.asarray(network.graph.nodes[n]["position"]) - point)))
    return best


def _leg(network, route, segments, nodes, spacing: float, junction_stop: bool, head: float, tail: float):
    """Points, tangents, radius, curvature, kind codes and stop flags of one leg (before s and speeds).

    ``head``/``tail``: metres left out at the leg's first/last node (open ends: the hull stays inside).
    """
    pieces = [_sample_primitive(network.primitives[i], fwd, spacing) for i, fwd in segments]
    where = f"world {network.name!r}: open end"
    if head > 0:
        pieces[0] = pieces[0].trim(head=head, where=f"{where} {nodes[0]!r}")
    if tail > 0:
        pieces[-1] = pieces[-1].trim(tail=tail, where=f"{where} {nodes[-1]!r}")
    # corners between consecutive pieces: junction turns (fillet or in place)
    out: list[tuple[_Piece, bool]] = []  # (piece, stop at its first sample)
    for k, piece in enumerate(pieces):
        stop_here = False
        if k > 0:
            prev, prev_stop = out[-1]
            t_in, t_out = prev.tangents[-1], piece.tangents[0]
            angle = math.acos(float(np.clip(t_in @ t_out, -1.0, 1.0)))
            if angle > COLLINEAR_RAD:
                node = _nearest_node(network, prev.points[-1], nodes)
                plan = route.plans.get(node)
                r_t = 0.0 if plan is None else plan.radius
                if r_t > 0.0:
                    where = f"world {network.name!r}: junction {node!r}"
                    trim = r_t * math.tan(0.5 * angle)
                    out[-1] = (prev.trim(tail=trim, where=where), prev_stop)
                    piece = piece.trim(head=trim, where=where)
                    m = max(2, int(math.ceil(r_t * angle / spacing)) + 1)
                    pts, tans = fillet(prev.points[-1], t_in, t_out, r_t, np.linspace(0.0, angle, m))
                    rad = min(prev.radius[-1], piece.radius[0])
                    out.append((_Piece(pts, tans, rad, 1.0 / r_t, "fillet"), junction_stop))
        out.append((piece, stop_here))
    pts, tans, rad, curv, kinds, stops = [], [], [], [], [], []
    for piece, stop_here in out:
        start = 0
        if pts and np.linalg.norm(piece.points[0] - pts[-1]) < 1e-9:
            if float(piece.tangents[0] @ tans[-1]) > math.cos(COLLINEAR_RAD):
                start = 1  # continuous joint: one sample
                if stop_here:
                    stops[-1] = 1.0  # e.g. the start of a junction fillet
            else:
                stops[-1] = 1.0  # a corner turned in place: stop at the incoming sample
        m = len(piece.points) - start
        pts.extend(piece.points[start:])
        tans.extend(piece.tangents[start:])
        rad.extend(piece.radius[start:])
        curv.extend([piece.curvature] * m)
        kinds.extend([piece.kind] * m)
        stops.extend([0.0] * m)
    return (np.array(pts), np.array(tans), np.array(rad), np.array(curv), kinds, np.array(stops))


def travel_times(s, speed, min_speed: float) -> np.ndarray:
    """Cumulative time (s) to fly the samples at arc lengths ``s`` (m) at the profile ``speed``
    (m/s, floored at ``min_speed``): t_k = Σ Δs_i / v̄_i with v̄_i the mean of the floored speeds
    at both ends of segment i (trapezoidal in speed); t_0 = 0."""
    v = np.maximum(np.asarray(speed, float), min_speed)
    return np.concatenate([[0.0], np.cumsum(np.diff(np.asarray(s, float)) / (0.5 * (v[1:] + v[:-1])))])


#: |x · down| above which a heading counts as near-vertical (30° from the vertical).
NEAR_VERTICAL = math.cos(math.radians(30.0))


def roll_axes(headings, leg, progress=None, rolling=None) -> np.ndarray:
    """Body y axis of the zero-roll set-point per sample, for headings x (K, 3, body x in NED).

    Away from the vertical it is the level axis ŷ = ẑ_NED × x / ‖·‖. A near-vertical heading
    (|x·ẑ| > cos 30°) has no level axis; there the set-point rolls from the level axis of the
    previous non-vertical heading on the same leg to that of the next one, so the vehicle comes out
    of a vertical pipe already rolled for the pipe it enters: the roll happens where it is free
    (about the vertical, no restoring moment), not in the exit bend. With ``progress`` (K,), a
    coordinate that grows along the route (:func:`build_reference` passes the reference's travel
    time ∫ ds / v), the roll is spread over the whole near-vertical run, the horizontal angle of
    the axis following a smoothstep 3f² − 2f³ of the run's fraction f of that coordinate: zero
    roll rate where the roll begins and ends, and in time a peak of 1.5 × the mean. Without
    ``progress`` every near-vertical sample takes the next axis at once. ``rolling`` (K,) bool,
    optional: the samples where the roll may happen (e.g. the straight ones, so that the hull
    does not roll in a bend); within a run the roll is then spread over those samples only, the
    entry axis held before them and the exit axis after (over the whole run when it has none). A
    run at the start of a leg takes the next axis, one at its end holds the previous."""
    x = np.asarray(headings, float)
    down = np.array([0.0, 0.0, 1.0])
    y = np.cross(down, x)
    norm = np.linalg.norm(y, axis=1)
    level = np.abs(x @ down) <= NEAR_VERTICAL
    y = np.where(norm[:, None] > 1e-12, y / np.where(norm > 1e-12, norm, 1.0)[:, None], np.array([0.0, 1.0, 0.0]))
    out = y.copy()
    leg = np.asarray(leg)
    progress = None if progress is None else np.asarray(progress, float)
    rolling = None if rolling is None else np.asarray(rolling, bool)
    for value in np.unique(leg):
        idx = np.flatnonzero(leg == value)
        # maximal runs of near-vertical samples within the leg: [a, b] positions in idx
        vertical = ~level[idx]
        edges = np.flatnonzero(np.diff(np.r_[0, vertical.astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2] - 1):
            before = idx[a - 1] if a > 0 else None
            after = idx[b + 1] if b + 1 < idx.size else None
            run = idx[a:b + 1]
            if after is None and before is None:  # a leg with no level heading: nothing to roll to
                continue
            if before is None or after is None or progress is None:
                out[run] = y[after if after is not None else before]
                continue
            s_run = progress[np.r_[before, run, after]]
            lo, hi = s_run[0], s_run[-1]
            if rolling is not None and np.any(rolling[run]):
                free = run[rolling[run]]
                lo, hi = progress[free[0]], progress[free[-1]]
            f = np.clip((s_run[1:-1] - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
            f = f * f * (3.0 - 2.0 * f)
            phi0 = math.atan2(y[before, 1], y[before, 0])
            dphi = math.remainder(math.atan2(y[after, 1], y[after, 0]) - phi0, 2.0 * math.pi)
            phi = phi0 + f * dphi
            out[run] = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=1)
    return out


def speed_profile(s: np.ndarray, cap: np.ndarray, accel: float) -> np.ndarray:
    """Largest speeds v ≤ cap with |v_i² − v_{i−1}²| ≤ 2 a (s_i − s_{i−1}) (forward + backward pass)."""
    v = np.array(cap, float)
    ds = np.diff(s)
    for i in range(1, len(v)):
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * accel * ds[i - 1]))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * accel * ds[i]))
    return v


def build_reference(network, route, *, cruise_speed: float = 0.3, bend_speed: float = 0.2, accel: float = 0.1,
                    lateral_accel: float = 0.05, return_speed: float | None = None, junction_stop: bool = True,
                    spacing: float = 0.01, end_inset: float | None = None, end_insets: dict | None = None,
                    pad_to: int | None = None,
                    turn_at_target: bool = False, hull_spheres=None, bend_crab_deg: float = 0.0,
                    bend_chords: int = 0, chord_lookahead: float = 0.4) -> Reference:
    """Dense out-and-back reference of ``route`` on ``network`` (module docstring).

    Speeds in m/s, ``accel`` and ``lateral_accel`` in m/s², ``spacing`` in m (≤ 1 cm by default).
    ``end_inset`` (m): the reference starts and ends this far inside the pipe at open ends (the
    launch point and an open-end target), default L/2 + margin of the route's hull: the whole hull
    stays inside the pipe (the world closes open ends with domes); ``end_insets`` ({open-end node:
    m}, each ≥ that default): a larger inset at those ends (e.g. where a camera must still see the
    wall, :func:`mauv.perception.sensor.sight_inset`). The vehicle is launched at
    ``position[0]`` heading along ``tangent[0]``. ``pad_to``: total rows K (≥ the route's samples;
    None: no padding). ``turn_at_target``: the vehicle turns 180° in place at the target and
    returns nose first (only where the target's pipe is wide enough, see
    :func:`mauv.mission.planner.can_turn_in_place`); otherwise the return leg is flown in reverse.
    ``hull_spheres`` = (centres (S, 3) body m, radii (S,)), the hull's contact spheres: in bends the
    reference moves inward by :func:`bend_shift`, where the rigid hull has its largest clearance;
    ``bend_crab_deg``: for a hull turned that much nose-in (0: tangent), see docs/mission.md.
    ``bend_chords``: fly every bend as that many straight chords, stopping and turning in place at
    each vertex (:func:`chord_bends`; the bend line shifted by :func:`chord_shift`); 0: follow the
    arc. ``chord_lookahead`` (m): the line-of-sight lookahead on the chords (long: a chord is too
    short to correct an offset by pointing the hull, and the pointing itself swings the ducts
    towards the wall, docs/mission.md "Bends flown as chords").
    """
    for key, value in (("cruise_speed", cruise_speed), ("bend_speed", bend_speed), ("accel", accel),
                       ("lateral_accel", lateral_accel), ("spacing", spacing), ("chord_lookahead", chord_lookahead)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"build_reference: {key} = {value}: must be a finite number > 0")
    if return_speed is None:
        return_speed = math.sqrt(0.8) * cruise_speed
    if not (np.isfinite(return_speed) and return_speed > 0):
        raise ValueError(f"build_reference: return_speed = {return_speed}: must be a finite number > 0")
    if end_inset is None:
        end_inset = 0.5 * route.hull_length + route.margin
    if not (np.isfinite(end_inset) and end_inset >= 0):
        raise ValueError(f"build_reference: end_inset = {end_inset}: must be a finite number ≥ 0")

    for node, value in (end_insets or {}).items():
        if node not in network.graph.nodes or network.graph.degree(node) != 1:
            raise ValueError(f"build_reference: end_insets[{node!r}]: not an open end of world {network.name!r}")
        if not (np.isfinite(value) and value >= end_inset):
            raise ValueError(f"build_reference: end_insets[{node!r}] = {value}: must be a finite number ≥ the "
                             f"end inset {end_inset:.4f} m (the whole hull inside the pipe)")

    def inset(node):
        return (end_insets or {}).get(node, end_inset) if network.graph.degree(node) == 1 else 0.0

    legs = []
    for segments, nodes in zip(route.segments, (route.nodes_out, route.nodes_back)):
        legs.append(_leg(network, route, segments, nodes, spacing, junction_stop, inset(nodes[0]), inset(nodes[-1])))
    if not (np.isfinite(bend_crab_deg) and 0.0 <= bend_crab_deg < 30.0):
        raise ValueError(f"build_reference: bend_crab_deg = {bend_crab_deg}: must be in [0, 30) degrees")
    crab = math.radians(bend_crab_deg)
    if not (isinstance(bend_chords, (int, np.integer)) and 0 <= bend_chords <= 64):
        raise ValueError(f"build_reference: bend_chords = {bend_chords!r}: must be an integer in 0 … 64 (0: follow the arc)")
    if bend_chords and bend_crab_deg:
        raise ValueError("build_reference: bend_chords and bend_crab_deg exclude each other (a hull flying chords does "
                         "not crab)")
    legs = [(shift_bends(leg[0], leg[1], leg[3], leg[2], leg[4], hull_spheres, crab=crab, n_chords=bend_chords),)
            + tuple(leg[1:]) for leg in legs]
    legs = [chord_bends(*leg, n_chords=bend_chords, spacing=spacing) for leg in legs]
    pts = np.concatenate([legs[0][0], legs[1][0]])
    tans = np.concatenate([legs[0][1], legs[1][1]])
    tans = tans / np.linalg.norm(tans, axis=1, keepdims=True)
    rad = np.concatenate([legs[0][2], legs[1][2]])
    curv = np.concatenate([legs[0][3], legs[1][3]])
    kinds = legs[0][4] + legs[1][4]
    stop = np.concatenate([legs[0][5], legs[1][5]])
    n_out = len(legs[0][0])
    stop[n_out - 1] = 1.0  # the target: stop, then back in reverse
    stop[-1] = 1.0
    leg = np.concatenate([np.zeros(n_out), np.ones(len(pts) - n_out)])
    # return in reverse, or — where the target's pipe lets the hull turn in place — nose first
    # after a 180° turn at the target stop (the guidance turns to the next sample's heading)
    heading = np.where((leg > 0) & (not turn_at_target), -1.0, 1.0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    cap = np.where(leg > 0, return_speed, cruise_speed)
    curve = curv > 0
    cap = np.where(curve, np.minimum(bend_speed, np.sqrt(lateral_accel / np.where(curve, curv, 1.0))), cap)
    cap = np.where(np.array([k in ("cone", "chord") for k in kinds]), np.minimum(cap, bend_speed), cap)
    cap = np.where(stop > 0, 0.0, cap)
    cap[0] = 0.0
    speed = speed_profile(s, cap, accel)
    n = len(pts)
    next_stop = np.empty(n, np.int32)
    nxt = n - 1
    for i in range(n - 1, -1, -1):
        if stop[i] > 0:
            nxt = i
        next_stop[i] = nxt
    k_rows = n if pad_to is None else int(pad_to)
    if k_rows < n:
        raise ValueError(f"build_reference: pad_to = {pad_to} is smaller than the route's {n} samples")
    pad = k_rows - n

    def padded(a, value=None):
        tail = np.repeat(a[-1:], pad, axis=0) if value is None else np.full((pad,) + a.shape[1:], value, a.dtype)
        return np.concatenate([a, tail])

    # the roll about a vertical pipe spread over its travel time (speeds floored at 1 cm/s) in
    # the straight vertical pipe, not in the bends into and out of it (the lab's drop: 90° over
    # 1.01 m and 4.9–5.1 s, peak 27 °/s; spread over the bends' near-vertical parts too, the A/B of
    # docs/mission.md had more contacts)
    roll_axis = roll_axes(heading[:, None] * tans, leg, travel_times(s, speed, 0.01), rolling=curv <= 0)
    lookahead = np.where(np.array([k == "chord" for k in kinds]), float(chord_lookahead), 0.0)
    return Reference(s=padded(s), position=padded(pts), tangent=padded(tans), heading_sign=padded(heading),
                     roll_axis=padded(roll_axis), lookahead=padded(lookahead),
                     speed=padded(speed, 0.0), radius=padded(rad), stop=padded(stop, 1.0), leg=padded(leg),
                     curvature=padded(curv), next_stop=np.concatenate([next_stop, n + np.arange(pad, dtype=np.int32)]),
                     n=np.asarray(n, np.int32), target_index=np.asarray(n_out - 1, np.int32),
                     cruise_speed=np.asarray(float(cruise_speed)))


def start_pose(reference: Reference):
    """Launch pose on the reference: (position (3,) NED m, attitude (4,) body→NED) at sample 0.

    Body x along the first tangent times its heading sign, zero roll (the guidance's set-point
    construction, :func:`mauv.control.guidance.level_attitude`).
    """
    from mauv.control.guidance import level_attitude

    x = np.asarray(reference.heading_sign[0]) * np.asarray(reference.tangent[0], float)
    q, _ = level_attitude(x, np.array([0.0, 1.0, 0.0]))
    return np.asarray(reference.position[0], float).copy(), np.asarray(q, float)
