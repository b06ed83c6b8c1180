"""Route planning and the reference (mauv.mission.planner, mauv.mission.reference).

Independent truths: networkx shortest paths on the graph with the too-narrow pipes removed (the
planner searches a turn-aware state graph of its own), a brute-force search over rigid-cylinder
poses inside a torus (the bend rule), the world's own wall query (mauv.world.geometry, a separate
implementation of the free space) for the hull swept along the junction fillets and for the
reference samples lying on the centerline, and the kinematic limits v² − v₀² ≤ 2aΔs.
"""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest

import mauv  # noqa: F401  (float64)
from mauv.mission import planner as pl
from mauv.mission.planner import MissionPlanningError, plan_route
from mauv.mission.reference import build_reference, speed_profile, start_pose
from mauv.world.geometry import query
from mauv.world.network import load_world

R1_D, R1_L = 0.120, 0.170  # r1 hull: spheroid 170 mm × 120 mm (designs/r1.toml [hull])


@pytest.fixture(scope="module")
def lab():
    return load_world("lab")


@pytest.fixture(scope="module")
def lab_route(lab):
    return plan_route(lab, "base", "target", hull_diameter=R1_D, hull_length=R1_L)


@pytest.fixture(scope="module")
def tee_route(lab):
    return plan_route(lab, "base", "reducer", hull_diameter=R1_D, hull_length=R1_L)


def _world(tmp_path, name, nodes, pipes):
    lines = [f'[world]\nname = "{name}"\ndescription = "test"\n']
    for node, pos, *extra in nodes:
        lines.append(f'[[node]]\nname = "{node}"\nposition_m = {list(map(float, pos))}\n')
        if extra:
            lines.append(f"bend_radius_mm = {extra[0]}\n")
    for pipe, a, b, d_mm in pipes:
        lines.append(f'[[pipe]]\nname = "{pipe}"\nfrom = "{a}"\nto = "{b}"\ninner_diameter_mm = {d_mm}\n')
    path = tmp_path / f"{name}.toml"
    path.write_text("\n".join(lines))
    return load_world(path)


def _loop(tmp_path, upper_mm=160.0, lower_mm=160.0):
    """base → tee j1 → (upper 12 m | lower 14 m, node to node) → tee j2 → target."""
    nodes = [("base", (0, 0, 1)), ("j1", (2, 0, 1)), ("u1", (2, 2, 1)), ("u2", (6, 2, 1)), ("j2", (6, 0, 1)),
             ("l1", (2, -3, 1)), ("l2", (6, -3, 1)), ("target", (8, 0, 1))]
    pipes = [("p_base", "base", "j1", 160.0), ("p_u1", "j1", "u1", upper_mm), ("p_u2", "u1", "u2", upper_mm),
             ("p_u3", "u2", "j2", upper_mm), ("p_l1", "j1", "l1", lower_mm), ("p_l2", "l1", "l2", lower_mm),
             ("p_l3", "l2", "j2", lower_mm), ("p_target", "j2", "target", 160.0)]
    return _world(tmp_path, f"loop_{upper_mm:.0f}_{lower_mm:.0f}", nodes, pipes)


def _oracle_path(network, start, target, need):
    g = nx.Graph()
    for u, v, data in network.graph.edges(data=True):
        if network.free_diameter((u, v)) >= need:
            g.add_edge(u, v, weight=data["length"])
    return nx.shortest_path(g, start, target, weight="weight"), nx.shortest_path_length(g, start, target, weight="weight")


# ------------------------------------------------------------------------------ planner


def test_shortest_path_matches_networkx_oracle(tmp_path):
    need = R1_D + 0.02
    for upper, lower in ((160.0, 160.0), (125.0, 160.0)):
        net = _loop(tmp_path, upper, lower)
        route = plan_route(net, "base", "target", hull_diameter=R1_D, hull_length=R1_L)
        path, length = _oracle_path(net, "base", "target", need)
        assert list(route.nodes_out) == path
        assert route.nodes_back == tuple(reversed(path))
        node_to_node = sum(net.graph.edges[a, b]["length"] for a, b in zip(path[:-1], path[1:]))
        assert node_to_node == pytest.approx(length)
        # Route.length is the centerline (arcs at the bends) of both legs
        assert route.length == pytest.approx(2 * net.route_length(path))
    assert list(plan_route(_loop(tmp_path), "base", "target", hull_diameter=R1_D,
                           hull_length=R1_L).nodes_out) == ["base", "j1", "u1", "u2", "j2", "target"]  # 12 m < 14 m


def test_lab_route_and_turns(lab, lab_route):
    assert lab_route.nodes_out == ("base", "elbow_n_e", "tee", "drop_top", "drop_bottom", "elbow_n_w", "chamber_in", "target")
    # straight through the tee; four 90° bends each way and the reversal at the target
    names = [n for n, _ in lab_route.turns]
    assert names == ["elbow_n_e", "drop_top", "drop_bottom", "elbow_n_w", "target",
                     "elbow_n_w", "drop_bottom", "drop_top", "elbow_n_e"]
    assert all(a == pytest.approx(math.pi / 2) for n, a in lab_route.turns if n != "target")
    assert lab_route.plans["elbow_n_e"].kind == "bend" and lab_route.plans["elbow_n_e"].radius == pytest.approx(0.24)
    assert lab_route.segments == (lab.route_primitives(list(lab_route.nodes_out)),
                                  lab.route_primitives(list(lab_route.nodes_back)))


def test_4in_branch_rejected_naming_the_pipe(lab):
    with pytest.raises(MissionPlanningError, match=r"'dead_end_4in'.*pipe 'branch_4in'.*102\.3 mm.*140\.0 mm"):
        plan_route(lab, "base", "dead_end_4in", hull_diameter=R1_D, hull_length=R1_L)
    # a hull that fits the 4 in pipe with the margin gets there
    small = plan_route(lab, "base", "dead_end_4in", hull_diameter=0.08, hull_length=0.15)
    assert small.nodes_out[-3:] == ("tee", "reducer", "dead_end_4in")


def test_narrow_pipes_reroute_or_error(tmp_path):
    net = _loop(tmp_path, 125.0, 125.0)
    with pytest.raises(MissionPlanningError, match=r"reachable only through pipe 'p_u1' \(free diameter 125\.0 mm\)"):
        plan_route(net, "base", "target", hull_diameter=R1_D, hull_length=R1_L)


@pytest.mark.parametrize("start,target,pattern", [
    ("nowhere", "target", r"start node 'nowhere' is unknown: allowed base, "),
    ("base", "nowhere", r"target node 'nowhere' is unknown"),
    ("tee", "target", r"start node 'tee' is a junction, not an open end: allowed base, dead_end_4in, target"),
    ("base", "base", r"target node 'base' is the start node"),
])
def test_bad_endpoints(lab, start, target, pattern):
    with pytest.raises(MissionPlanningError, match=pattern):
        plan_route(lab, start, target, hull_diameter=R1_D, hull_length=R1_L)


def test_bend_too_tight_for_a_long_hull_names_the_node(tmp_path):
    net = _world(tmp_path, "tight", [("a", (0, 0, 1)), ("b", (2, 0, 1), 160.0), ("c", (2, 2, 1))],
                 [("p1", "a", "b", 160.0), ("p2", "b", "c", 160.0)])
    assert plan_route(net, "a", "c", hull_diameter=R1_D, hull_length=R1_L).plans["b"].kind == "bend"
    with pytest.raises(MissionPlanningError, match=r"bend node 'b' \(90° turn from pipe 'p1' into 'p2'\)"):
        plan_route(net, "a", "c", hull_diameter=R1_D, hull_length=0.30)


# ------------------------------------------------------------------------------ bend rule


def _cylinder_surface(length, diameter, n_len=41, n_around=36):
    x = np.linspace(-length / 2, length / 2, n_len)
    a = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    rim = np.stack([np.cos(a), np.sin(a)], -1) * diameter / 2
    side = np.concatenate([np.full((n_len * n_around, 1), 0.0) + np.repeat(x, n_around)[:, None],
                           np.tile(rim, (n_len, 1))], 1)
    disk = []
    for r in np.linspace(0, diameter / 2, 6):
        for xe in (-length / 2, length / 2):
            disk.append(np.stack([np.full(n_around, xe), r * np.cos(a), r * np.sin(a)], -1))
    return np.concatenate([side] + disk)


def _fits_torus_brute_force(bend_radius, rho, length, diameter):
    """Any pose of the cylinder inside the torus? Search: in-plane offset h, out-of-plane offset, tilts."""
    body = _cylinder_surface(length, diameter)
    for tilt in np.radians([0.0, 2.0, 5.0]):
        ct, st = math.cos(tilt), math.sin(tilt)
        tilted = body @ np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]]).T  # pitch out of the bend plane
        for yaw in np.radians([-3.0, 0.0, 3.0]):
            cy, sy = math.cos(yaw), math.sin(yaw)
            pts0 = tilted @ np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]).T
            for z0 in (0.0, 0.1 * (rho - diameter / 2)):
                h = np.linspace(bend_radius - rho, bend_radius + rho, 601)[:, None]
                r_xy = np.hypot(pts0[None, :, 0], pts0[None, :, 1] + h)
                if np.any(np.all((r_xy - bend_radius) ** 2 + (pts0[None, :, 2] + z0) ** 2 <= rho ** 2, axis=1)):
                    return True
    return False


def test_bend_rule_matches_brute_force_torus_search():
    rng = np.random.default_rng(3)
    checked, outcomes = 0, []
    while checked < 16:
        rho = rng.uniform(0.04, 0.1)
        bend_radius = rho * rng.uniform(1.1, 4.0)
        diameter = 2 * rho * rng.uniform(0.5, 0.95)
        length = rng.uniform(diameter, 6 * rho)
        spare = pl.bend_spare_clearance(bend_radius, 2 * rho, length, diameter)
        if abs(spare) < 0.03 * (2 * rho - diameter) or abs(spare) < 5e-4:
            continue  # too close to the boundary for the sampled search
        assert _fits_torus_brute_force(bend_radius, rho, length, diameter) == (spare >= 0), (
            bend_radius, rho, length, diameter, spare)
        checked += 1
        outcomes.append(spare >= 0)
    assert 4 <= sum(outcomes) <= 12  # both answers are exercised


def test_bend_rule_sagitta_form():
    # sagitta of chord L on circle R+ρ, against the right-triangle construction
    R, rho, L, d = 0.24, 0.08, 0.17, 0.12
    s = pl.bend_sagitta(R, rho, L)
    assert (R + rho - s) ** 2 + (L / 2) ** 2 == pytest.approx((R + rho) ** 2)
    assert pl.bend_passes(R, 2 * rho, L, d) == ((L / 2) ** 2 <= (R + rho) ** 2 - (R - rho + d) ** 2)
    assert pl.bend_passes(0.24, 0.16, 0.17, 0.12, margin=0.01)
    assert not pl.bend_passes(0.24, 0.16, 0.17, 0.145, margin=0.01)  # does not even fit the straight


# --------------------------------------------------------------------------- junction turns


def test_tee_turn_in_place_iff_half_length_fits(lab):
    """A tee turn in place swings the tail into the through pipe opposite the branch: L/2 + margin ≤ ρ."""
    g = lab.graph

    def free_radius(u, v):
        return 0.5 * lab.free_diameter((u, v))

    for half_length, in_place in ((0.065, True), (0.069, True), (0.071, False), (0.085, False)):
        plan = pl.junction_turn(g, "tee", "elbow_n_e", "reducer", free_radius, 2 * half_length, 0.10, 0.01)
        assert plan is not None
        assert (plan.radius == 0.0) == in_place, (half_length, plan)


def test_tee_fillet_clearance_checked_with_world_query(lab, tee_route):
    plan = tee_route.plans["tee"]
    assert plan.kind == "junction" and plan.radius > 0 and plan.clearance >= 0.01
    pos = {n: lab.node_position(n) for n in ("elbow_n_e", "tee", "reducer")}
    t_in = (pos["tee"] - pos["elbow_n_e"]) / np.linalg.norm(pos["tee"] - pos["elbow_n_e"])
    t_out = (pos["reducer"] - pos["tee"]) / np.linalg.norm(pos["reducer"] - pos["tee"])
    hull = pl.spheroid_surface(R1_L, R1_D, 27, 30)
    worst = []
    for radius in (0.0, plan.radius):
        centres, tangents = pl.fillet(pos["tee"], t_in, t_out, radius, np.linspace(0, math.pi / 2, 46))
        pts = (centres[:, None, :] + np.einsum("mij,nj->mni", pl._frames(tangents), hull)).reshape(-1, 3)
        worst.append(float(np.min(query(lab.geometry, pts).clearance)))
    assert worst[0] < 0.0  # turning in place at the node hits the wall (tail 85 mm > 80 mm)
    assert worst[1] >= 0.01  # the planned fillet keeps the margin in the world's own geometry
    assert worst[1] == pytest.approx(plan.clearance, abs=1.5e-3)


# ------------------------------------------------------------------------------ reference


@pytest.fixture(scope="module")
def lab_ref(lab, lab_route):
    return build_reference(lab, lab_route, cruise_speed=0.3, bend_speed=0.2, accel=0.1, lateral_accel=0.05,
                           pad_to=6000)


def test_reference_lies_on_the_centerline(lab, lab_route, lab_ref):
    n = int(lab_ref.n)
    q = query(lab.geometry, lab_ref.position[:n])
    assert np.max(np.asarray(q.offset)) < 1e-9
    # tangents agree with the polyline direction (finite differences), spacing ≤ 1 cm
    ds = np.diff(lab_ref.s[:n])
    assert np.all(ds >= 0) and ds.max() <= 0.01 + 1e-12
    chord = np.diff(lab_ref.position[:n], axis=0)
    moving = ds > 1e-9
    fd = chord[moving] / ds[moving, None]
    mid = 0.5 * (lab_ref.tangent[:n - 1][moving] + lab_ref.tangent[1:n][moving])
    assert np.max(np.linalg.norm(fd - mid / np.linalg.norm(mid, axis=1, keepdims=True), axis=1)) < 1e-4
    # the route ends are L/2 + margin inside the open ends, the whole hull in the pipe
    inset = R1_L / 2 + 0.01
    assert np.linalg.norm(lab_ref.position[0] - lab.node_position("base")) == pytest.approx(inset)
    assert np.linalg.norm(lab_ref.position[n - 1] - lab.node_position("base")) == pytest.approx(inset)
    i_target = int(np.argmax(lab_ref.leg[:n] > 0)) - 1
    assert int(lab_ref.target_index) == i_target and lab_ref.stop[i_target] == 1
    assert np.linalg.norm(lab_ref.position[i_target] - lab.node_position("target")) == pytest.approx(inset)
    # s sums 1 cm chords: in the 8 bend passes (R = 0.24 m) each chord is short of its arc by
    # Δs³/(24 R²) ≈ 7e-7 m, 38 chords per bend: 0.2 mm in all
    assert lab_ref.s[n - 1] == pytest.approx(lab_route.length - 4 * inset, abs=3e-4)


def test_speed_profile_limits(lab_ref):
    n = int(lab_ref.n)
    s, v, stop = lab_ref.s[:n], lab_ref.speed[:n], lab_ref.stop[:n]
    a, a_lat = 0.1, 0.05
    dv2 = np.diff(v ** 2)
    assert np.all(np.abs(dv2) <= 2 * a * np.diff(s) + 1e-12)
    assert v[0] == 0.0 and v[-1] == 0.0 and np.all(v[stop > 0] == 0.0)
    curved = lab_ref.curvature[:n] > 0
    assert np.all(v[curved] <= np.sqrt(a_lat / lab_ref.curvature[:n][curved]) + 1e-12)
    assert np.all(v[curved] <= 0.2 + 1e-12)
    out, back = lab_ref.leg[:n] == 0, lab_ref.leg[:n] == 1
    assert v[out].max() == pytest.approx(0.3) and v[back].max() == pytest.approx(0.3 * math.sqrt(0.8))
    assert np.all(lab_ref.heading_sign[:n][out] == 1) and np.all(lab_ref.heading_sign[:n][back] == -1)
    # the stops: the reversal at the target and the end (the lab route has no junction turn)
    assert int(stop.sum()) == 2
    # padding repeats the end at rest
    assert lab_ref.s.shape == (6000,) and np.all(lab_ref.stop[n:] == 1) and np.all(lab_ref.speed[n:] == 0)
    assert np.all(lab_ref.position[n:] == lab_ref.position[n - 1])


def test_speed_profile_is_the_largest_feasible():
    # analytic: from rest over a long straight with a = 0.5: v = min(cap, √(2 a s), √(2 a (L − s)))
    s = np.linspace(0.0, 2.0, 201)
    cap = np.full_like(s, 0.6)
    cap[0] = cap[-1] = 0.0
    v = speed_profile(s, cap, 0.5)
    assert np.allclose(v, np.minimum(0.6, np.sqrt(np.minimum(2 * 0.5 * s, 2 * 0.5 * (2.0 - s)))), atol=1e-12)


def test_junction_fillet_reference(lab, tee_route):
    ref = build_reference(lab, tee_route, pad_to=None)
    n = int(ref.n)
    plan = tee_route.plans["tee"]
    fil = np.isclose(ref.curvature[:n], 1.0 / plan.radius)
    assert fil.sum() >= 2 * int(plan.radius * math.pi / 2 / 0.01)  # out and back
    # continuous tangent through the fillet (no corner), a stop at each fillet start
    dt = np.linalg.norm(np.diff(ref.tangent[:n], axis=0), axis=1)
    same_point = np.linalg.norm(np.diff(ref.position[:n], axis=0), axis=1) < 1e-12
    assert dt[~same_point].max() < 0.3  # ≤ one 1 cm step of a 40 mm fillet (0.25 rad)
    starts = np.where(np.diff(fil.astype(int)) == 1)[0]
    assert np.all(ref.stop[starts] == 1)
    assert np.all(ref.speed[fil] <= math.sqrt(0.05 * plan.radius) + 1e-12)
    # the hull swept through the tee along the reference (heading along the tangent) keeps the margin
    hull = pl.spheroid_surface(R1_L, R1_D, 17, 24)
    near_tee = np.linalg.norm(ref.position[:n] - lab.node_position("tee"), axis=1) < 0.4
    rows = np.where(near_tee)[0]
    frames = pl._frames(ref.tangent[rows])
    pts = (ref.position[rows][:, None, :] + np.einsum("mij,nj->mni", frames, hull)).reshape(-1, 3)
    assert float(np.min(query(lab.geometry, pts).clearance)) >= 0.0099


def test_reference_bad_values(lab, lab_route):
    with pytest.raises(ValueError, match=r"cruise_speed = -1"):
        build_reference(lab, lab_route, cruise_speed=-1)
    with pytest.raises(ValueError, match=r"pad_to = 10 is smaller"):
        build_reference(lab, lab_route, pad_to=10)


def test_a_larger_inset_at_one_open_end_moves_that_stop_alone(lab, lab_route):
    """``end_insets`` puts the target stop 0.29 m inside the chamber's open end, the base ends stay at
    L/2 + margin; an inset smaller than that, or one at a node that is not an open end, is refused by
    name."""
    ref = build_reference(lab, lab_route, end_insets={"target": 0.29}, pad_to=None)
    n, i_target = int(ref.n), int(ref.target_index)
    assert np.linalg.norm(ref.position[i_target] - lab.node_position("target")) == pytest.approx(0.29)
    assert np.linalg.norm(ref.position[i_target + 1] - lab.node_position("target")) == pytest.approx(0.29)
    for i in (0, n - 1):
        assert np.linalg.norm(ref.position[i] - lab.node_position("base")) == pytest.approx(R1_L / 2 + 0.01)
    with pytest.raises(ValueError, match=r"end_insets\['target'\] = 0.05: must be .* ≥ the end inset"):
        build_reference(lab, lab_route, end_insets={"target": 0.05})
    with pytest.raises(ValueError, match=r"end_insets\['tee'\]: not an open end"):
        build_reference(lab, lab_route, end_insets={"tee": 0.3})


def test_start_pose(lab_ref):
    from mauv.core import quaternion as quat

    p, q = start_pose(lab_ref)
    assert np.allclose(p, lab_ref.position[0])
    assert np.allclose(quat.rotate(q, np.array([1.0, 0.0, 0.0])), lab_ref.tangent[0], atol=1e-12)
    assert quat.to_euler(q)[0] == pytest.approx(0.0, abs=1e-12)
