"""World files: the shipped worlds, the graph, the centerline primitives (checked against analytic
geometry and numerical differentiation/integration) and one clear error per bad-input class."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mauv.io.config import ConfigError
from mauv.world.network import list_worlds, load_world

MAIN = ["base", "elbow_n_e", "tee", "drop_top", "drop_bottom", "elbow_n_w", "chamber_in", "target"]


@pytest.fixture(scope="module")
def lab():
    return load_world("lab")


# ------------------------------------------------------------------ shipped worlds


def test_shipped_worlds_are_listed_and_load():
    assert {"straight", "channel", "lab"} <= set(list_worlds())
    for name in ("straight", "channel", "lab"):
        net = load_world(name)
        assert net.name == name and net.description and net.source.endswith(f"{name}.toml")
        assert net.start in net.open_ends and net.target in net.graph


def test_straight_world():
    net = load_world("straight")
    (edge,) = net.graph.edges(data=True)
    assert edge[2]["diameter"] == pytest.approx(0.160) and edge[2]["length"] == pytest.approx(5.0)
    assert [net.graph.nodes[n]["kind"] for n in net.graph] == ["open_end", "open_end"]
    assert len(net.primitives) == 1 and net.primitives[0].kind == "straight"


def test_channel_world_is_rectangular():
    net = load_world("channel")
    for _, _, e in net.graph.edges(data=True):
        assert e["section"] == "rectangular" and e["width"] == pytest.approx(0.16) and e["height"] == pytest.approx(0.16)
    assert net.graph.nodes["mid"]["kind"] == "straight"
    box = net.primitives[0]
    assert box.kind == "box" and box.cap0 == "flat" and box.cap1 == "open"
    # height axis vertical (up = [0, 0, -1] NED), width axis horizontal
    assert abs(box.e3[2]) == pytest.approx(1.0) and box.e2[2] == pytest.approx(0.0)


def test_lab_meets_the_brief(lab):
    """≈ 30 m of 160 mm pipe, horizontal and vertical 90° bends, a tee, a 4 in branch r1 cannot enter."""
    from mauv.vehicle.design import load_design

    g = lab.graph
    kinds = dict(g.nodes(data="kind"))
    assert kinds["tee"] == "junction" and kinds["reducer"] == "reducer" and kinds["base"] == "open_end"
    six = sum(e["length"] for *_, e in g.edges(data=True) if e["diameter"] == pytest.approx(0.160))
    assert 28.0 <= six <= 33.0
    planes = []
    for node in (n for n, k in kinds.items() if k == "bend"):
        arc = lab.primitives[lab.node_primitive[node]]
        assert g.nodes[node]["bend_angle"] == pytest.approx(math.pi / 2)
        assert g.nodes[node]["bend_radius"] == pytest.approx(1.5 * 0.160)  # long-radius default
        planes.append("horizontal" if abs(arc.e3[2]) > 0.99 else "vertical" if abs(arc.e3[2]) < 1e-9 else "oblique")
    assert {"horizontal", "vertical"} <= set(planes)
    hull_d = 2 * load_design("r1").hull.semi_axis_b_mm * 1e-3
    assert lab.free_diameter(("reducer", "dead_end_4in")) < hull_d < lab.free_diameter("main_1")
    # every wall point ≥ 0.5 m below the surface (NED z down)
    for prim in lab.primitives:
        z = prim.point_at(np.linspace(0, prim.length, 50))[:, 2]
        assert z.min() - prim.r0 >= 0.5
    # the default target is reachable through pipes r1 fits
    import networkx as nx

    fits = nx.subgraph_view(g, filter_edge=lambda u, v: g.edges[u, v]["diameter"] > hull_d)
    assert nx.has_path(fits, lab.start, lab.target)


def test_graph_attributes(lab):
    e = lab.graph.edges["tee", "reducer"]
    assert e["pipe"] == "branch_6in" and e["section"] == "round" and e["from_node"] == "tee"
    assert e["length"] == pytest.approx(3.0) and e["flow"] == 0.0
    np.testing.assert_allclose(lab.graph.nodes["tee"]["position"], [6.0, 5.0, 1.0])
    np.testing.assert_allclose(lab.node_position("target"), [12.0, 5.0, 2.5])
    assert lab.pipe_between("reducer", "tee").name == "branch_6in"
    assert lab.free_diameter(("tee", "reducer")) == pytest.approx(0.160)
    with pytest.raises(KeyError, match="nope"):
        lab.pipe_of("nope")


# ------------------------------------------------------------------ primitives


def test_primitive_tangent_is_the_derivative_and_length_the_arc_length(lab):
    for prim in lab.primitives:
        s = np.linspace(0, prim.length, 2001)
        pts = prim.point_at(s)
        # arc length by summing chords (independent of the stored length)
        assert np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)) == pytest.approx(prim.length, rel=1e-6)
        h = 1e-6
        s_in = s[1:-1]
        fd = (prim.point_at(s_in + h) - prim.point_at(s_in - h)) / (2 * h)
        np.testing.assert_allclose(fd, prim.tangent_at(s_in), atol=1e-8)
        np.testing.assert_allclose(np.linalg.norm(prim.tangent_at(s), axis=1), 1.0, atol=1e-12)
    with pytest.raises(ValueError, match="outside"):
        lab.primitives[0].point_at(lab.primitives[0].length + 0.01)


def test_bends_are_tangent_arcs_trimmed_by_r_tan_half_theta(lab):
    for node in ("elbow_n_e", "drop_top", "drop_bottom", "elbow_n_w"):
        arc = lab.primitives[lab.node_primitive[node]]
        n = lab.node_position(node)
        pa, pb = (lab.pipe_of(name) for name in arc.joins)
        a_in = pa.direction if pa.to_node == node else -pa.direction  # arriving direction
        b_out = pb.direction if pb.from_node == node else -pb.direction
        R, theta = arc.bend_radius, math.acos(a_in @ b_out)
        trim = R * math.tan(theta / 2)
        np.testing.assert_allclose(arc.point_at(0.0), n - trim * a_in, atol=1e-12)
        np.testing.assert_allclose(arc.point_at(arc.length), n + trim * b_out, atol=1e-12)
        np.testing.assert_allclose(arc.tangent_at(0.0), a_in, atol=1e-12)
        np.testing.assert_allclose(arc.tangent_at(arc.length), b_out, atol=1e-12)
        assert arc.length == pytest.approx(R * theta)
        # every arc point is R from the centre and lies in the plane of the two pipes
        pts = arc.point_at(np.linspace(0, arc.length, 50))
        centre = n - trim * a_in + R * b_out  # 90°: centre offset along the outgoing direction
        np.testing.assert_allclose(np.linalg.norm(pts - centre, axis=1), R, atol=1e-12)
        np.testing.assert_allclose((pts - n) @ np.cross(a_in, b_out), 0.0, atol=1e-12)


def test_route_primitives_are_continuous_out_and_back(lab):
    for path in (MAIN, MAIN[::-1], ["tee", "reducer", "dead_end_4in"], ["dead_end_4in", "reducer", "tee"]):
        segs = lab.route_primitives(path)
        ends = []
        for idx, fwd in segs:
            prim = lab.primitives[idx]
            a, b = (0.0, prim.length) if fwd else (prim.length, 0.0)
            ends.append((prim.point_at(a), prim.point_at(b), prim.tangent_at(a) * (1 if fwd else -1), prim.tangent_at(b) * (1 if fwd else -1)))
        np.testing.assert_allclose(ends[0][0], lab.node_position(path[0]), atol=1e-12)
        np.testing.assert_allclose(ends[-1][1], lab.node_position(path[-1]), atol=1e-12)
        for (_, end, _, t_end), (start, _, t_start, _) in zip(ends[:-1], ends[1:]):
            np.testing.assert_allclose(end, start, atol=1e-12)  # C0
            np.testing.assert_allclose(t_end, t_start, atol=1e-12)  # C1 (no corner on these routes)
    kinds = [lab.primitives[i].kind for i, _ in lab.route_primitives(MAIN)]
    assert kinds == ["straight", "arc", "straight", "straight"] + ["arc", "straight"] * 3 + ["cone", "straight"]  # no arc at the tee; the chamber expander
    assert [lab.primitives[i].kind for i, _ in lab.route_primitives(["tee", "reducer", "dead_end_4in"])] == ["straight", "cone", "straight"]
    # analytic route length: pipes node to node minus (2 R − R π/2) at each of the four 90° bends
    R = 0.24
    straight = sum(lab.graph.edges[a, b]["length"] for a, b in zip(MAIN[:-1], MAIN[1:]))
    assert lab.route_length(MAIN) == pytest.approx(straight - 4 * (2 * R - R * math.pi / 2), abs=1e-12)


def test_route_with_a_junction_turn_has_a_corner(lab):
    segs = lab.route_primitives(["elbow_n_e", "tee", "reducer"])
    assert [lab.primitives[i].pipe for i, _ in segs] == ["main_2", "branch_6in"]
    a, b = (lab.primitives[i] for i, _ in segs)
    np.testing.assert_allclose(a.end, b.start)  # both at the tee's node point
    assert a.tangent_at(a.length) @ b.tangent_at(0.0) == pytest.approx(0.0)  # the 90° corner


def test_route_errors(lab):
    with pytest.raises(ValueError, match="reverses at node 'tee'"):
        lab.route_primitives(["elbow_n_e", "tee", "elbow_n_e"])
    with pytest.raises(ValueError, match="'base' → 'tee' is not a pipe"):
        lab.route_primitives(["base", "tee"])
    with pytest.raises(KeyError, match="'atlantis'"):
        lab.route_primitives(["base", "atlantis"])


# ------------------------------------------------------------------ bad input

HEAD = '[world]\nname = "t"\n'


def node(name, pos, **extra):
    lines = [f'[[node]]\nname = "{name}"\nposition_m = [{", ".join(repr(float(v)) for v in pos)}]']
    lines += [f"{k} = {v!r}" for k, v in extra.items()]
    return "\n".join(lines) + "\n"


def pipe(name, a, b, d=160.0, **extra):
    lines = [f'[[pipe]]\nname = "{name}"\nfrom = "{a}"\nto = "{b}"']
    if d is not None:
        lines.append(f"inner_diameter_mm = {d!r}")
    for k, v in extra.items():
        lines.append(f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"')
    return "\n".join(lines) + "\n"


def load_text(tmp_path, text, name="bad.toml"):
    path = tmp_path / name
    path.write_text(text)
    return load_world(path), str(path)


def problem(tmp_path, text):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_world(path)
    message = str(info.value)
    assert message.startswith(str(path)), message  # every error names the file
    return message


L_SHAPE = node("a", [0, 0, 1]) + node("b", [2, 0, 1]) + node("c", [2, 2, 1])


def test_good_minimal_file_loads(tmp_path):
    net, _ = load_text(tmp_path, HEAD + L_SHAPE + pipe("p1", "a", "b") + pipe("p2", "b", "c"))
    assert net.graph.nodes["b"]["kind"] == "bend" and len(net.primitives) == 3


@pytest.mark.parametrize(
    "text, expected",
    [
        (HEAD + L_SHAPE + pipe("p1", "a", "b") + pipe("p2", "b", "x"), ["pipe[1].to", "'x'", "pipe 'p2'", "unknown node"]),
        (HEAD + L_SHAPE + node("a", [5, 5, 1]) + pipe("p1", "a", "b") + pipe("p2", "b", "c"), ["node[3].name", "duplicate node name", "'a'"]),
        (HEAD + L_SHAPE + pipe("p1", "a", "b") + pipe("p1", "b", "c"), ["pipe[1].name", "duplicate pipe name", "'p1'"]),
        (HEAD + L_SHAPE + node("d", [9, 9, 1]) + node("e", [9, 12, 1]) + pipe("p1", "a", "b") + pipe("p2", "b", "c") + pipe("p3", "d", "e"),
         ["disconnected", "d, e", "node[3]"]),
        (HEAD + L_SHAPE + node("d", [9, 9, 1]) + pipe("p1", "a", "b") + pipe("p2", "b", "c"), ["disconnected", "node(s) d"]),
        (HEAD + node("a", [0, 0, 1]) + node("b", [0, 0, 1]) + pipe("p1", "a", "b"), ["pipe[0]", "zero-length pipe", "'p1'"]),
        (HEAD + node("a", [0, 0, 1]) + node("b", [1, 0, 1]) + pipe("p1", "a", "a"), ["pipe[0].to", "'p1'", "two different nodes"]),
        (HEAD + node("a", [0, 0, 1]) + node("b", [2, 0, 1], bend_radius_mm=100.0) + node("c", [2, 2, 1]) + pipe("p1", "a", "b") + pipe("p2", "b", "c"),
         ["node[1].bend_radius_mm", "100.0", "bend too tight", "'b'", ">= 1 × D = 160 mm"]),
        (HEAD + node("a", [0, 0, 1]) + node("b", [0.3, 0, 1], bend_radius_mm=400.0) + node("c", [0.3, 2, 1]) + pipe("p1", "a", "b") + pipe("p2", "b", "c"),
         ["pipe[0]", "pipe 'p1' is 300 mm long", "bend 'b' takes 400 mm", "bend too tight or pipe too short"]),
        (HEAD + node("a", [0, 0, 1]) + node("b", [4, 0, 1]) + node("c", [2, -2, 1]) + node("d", [2, 2, 1]) + pipe("p1", "a", "b") + pipe("p2", "c", "d") + pipe("p3", "b", "d"),
         ["pipe[1]", "pipe 'p2' overlaps/crosses pipe 'p1'", "0 mm apart"]),
        (HEAD + L_SHAPE + pipe("p1", "a", "b") + pipe("p2", "b", "c", d=100.0), ["node[1]", "'b'", "differ in diameter", "reducer must sit between collinear pipes"]),
        (HEAD + L_SHAPE + pipe("p1", "a", "b", d=None, section="rectangular", width_mm=160.0, height_mm=160.0)
         + pipe("p2", "b", "c", d=None, section="rectangular", width_mm=160.0, height_mm=160.0), ["node[1]", "'b'", "rectangular pipe at a bend"]),
        (HEAD + node("a", [0, 0, 1]) + node("b", [2, 0, 1], bend_radius_mm=300.0) + node("c", [4, 0, 1]) + pipe("p1", "a", "b") + pipe("p2", "b", "c"),
         ["node[1].bend_radius_mm", "only for a bend", "this node is a straight"]),
        (HEAD + node("a", [0, 0, 1]) + node("b", [2, 0, 1], reducer_length_mm=100.0) + node("c", [2, 2, 1]) + pipe("p1", "a", "b") + pipe("p2", "b", "c"),
         ["node[1].reducer_length_mm", "only for a reducer", "this node is a bend"]),
        (HEAD + L_SHAPE + pipe("p1", "a", "b") + pipe("p2", "b", "a"), ["pipe[1]", "pipe 'p2': overlaps pipe 'p1'", "at most one pipe per node pair"]),
        (HEAD + node("a", [0, 0, 1]) + node("b", [2, 0, 1]) + node("c", [1, 0, 1]) + pipe("p1", "a", "b") + pipe("p2", "b", "c"),
         ["node[1]", "'b'", "run back along each other", "overlap"]),
        (HEAD + node("j", [0, 0, 1]) + node("a", [2, 0, 1]) + node("b", [2, 0.4, 1]) + node("c", [-2, 0, 1]) + pipe("p1", "j", "a") + pipe("p2", "j", "b") + pipe("p3", "j", "c"),
         ["node[0]", "pipes 'p1' and 'p2' leave the junction", "overlap"]),
        (HEAD + node("a", [0, 0, 1]) + node("b", [2, 0, 1]) + node("c", [4, 0, 1]) + pipe("p1", "a", "b", flow_m_s=0.5) + pipe("p2", "b", "c"),
         ["node[1]", "'b'", "do not balance", "L/s"]),
        (HEAD + node("a", [0, 0, 1]) + node("b", [2, 0, 1]) + node("c", [4, 0, 1]) + pipe("p1", "a", "b") + pipe("p2", "b", "c", d=None, section="rectangular", width_mm=160.0, height_mm=160.0),
         ["node[1]", "a round and a rectangular pipe"]),
        (HEAD + L_SHAPE + pipe("p1", "a", "b", d=None) + pipe("p2", "b", "c"), ["pipe[0].inner_diameter_mm", "missing required key", "pipe 'p1'"]),
        (HEAD + L_SHAPE + pipe("p1", "a", "b", d=-5.0) + pipe("p2", "b", "c"), ["pipe[0].inner_diameter_mm", "got -5.0", "must be > 0"]),
        (HEAD + L_SHAPE + pipe("p1", "a", "b", colour="red") + pipe("p2", "b", "c"), ["pipe[0].colour", "unknown key", "from, to"]),
        (HEAD + L_SHAPE + pipe("p1", "a", "b", d=None, section="oval") + pipe("p2", "b", "c"), ["pipe[0].section", "'oval'", "'round' or 'rectangular'"]),
        (HEAD + L_SHAPE + pipe("p1", "a", "b", width_mm=100.0) + pipe("p2", "b", "c"), ["pipe[0].width_mm", "only for section"]),
        (HEAD + node("a", [0, 0, 1]) + node("b", [0, 0, 3]) + pipe("p1", "a", "b", d=None, section="rectangular", width_mm=160.0, height_mm=160.0),
         ["pipe[0].up", "'p1'", "must not be parallel to the pipe axis"]),
        ('[world]\nname = "t"\nstart = "b"\n' + L_SHAPE + pipe("p1", "a", "b") + pipe("p2", "b", "c"), ["world.start", "'b'", "must be an open end", "open ends: a, c"]),
        ('[world]\nname = "t"\ntarget = "zz"\n' + L_SHAPE + pipe("p1", "a", "b") + pipe("p2", "b", "c"), ["world.target", "'zz'", "unknown node"]),
        (HEAD + node("a", [0, 0]) + node("b", [1, 0, 1]) + pipe("p1", "a", "b"), ["node[0].position_m", "exactly 3 items"]),
        (HEAD + "[[node]\n", ["TOML syntax error"]),
    ],
    ids=[
        "unknown-node", "duplicate-node", "duplicate-pipe", "disconnected", "isolated-node", "zero-length",
        "self-loop", "bend-radius-too-small", "trim-longer-than-pipe", "crossing-pipes", "reducer-at-bend",
        "rectangular-bend", "bend-radius-on-straight", "reducer-length-on-bend", "parallel-pipes", "fold-back",
        "junction-angle", "flow-imbalance", "section-change", "missing-diameter", "negative-diameter",
        "unknown-key", "bad-section", "width-on-round", "up-parallel", "start-not-open-end", "unknown-target",
        "position-length", "toml-syntax",
    ],
)
def test_bad_world_files_give_one_clear_error(tmp_path, text, expected):
    message = problem(tmp_path, text)
    for fragment in expected:
        assert fragment in message, f"{fragment!r} not in:\n{message}"


def test_unknown_world_name_lists_the_shipped_ones():
    with pytest.raises(ConfigError, match="unknown world name; available: .*lab"):
        load_world("atlantis")


def test_reducer_default_and_explicit_length(tmp_path):
    text = HEAD + node("a", [0, 0, 1]) + node("b", [2, 0, 1]) + node("c", [4, 0, 1]) + pipe("p1", "a", "b") + pipe("p2", "b", "c", d=100.0)
    net, _ = load_text(tmp_path, text)
    cone = net.primitives[net.node_primitive["b"]]
    assert cone.kind == "cone" and cone.length == pytest.approx(2.5 * 0.060)
    assert cone.r0 == pytest.approx(0.08) and cone.r1 == pytest.approx(0.05)
    np.testing.assert_allclose(cone.point_at(cone.length / 2), [2, 0, 1])  # centred on the node
    assert net.primitives[0].length + cone.length + net.primitives[1].length == pytest.approx(4.0)
    text2 = text.replace('name = "b"\nposition_m = [2.0, 0.0, 1.0]', 'name = "b"\nposition_m = [2.0, 0.0, 1.0]\nreducer_length_mm = 300.0')
    net2, _ = load_text(tmp_path, text2, "b.toml")
    assert net2.primitives[net2.node_primitive["b"]].length == pytest.approx(0.3)


def test_flow_signs_follow_the_pipe_direction(tmp_path):
    # a → b → c with b a bend; p2 is written from c to b, so its flow is negative to carry the same water
    text = HEAD + L_SHAPE + pipe("p1", "a", "b", flow_m_s=0.3) + pipe("p2", "c", "b", flow_m_s=-0.3)
    net, _ = load_text(tmp_path, text)
    arc = net.primitives[net.node_primitive["b"]]
    assert arc.flow == pytest.approx(0.3)  # along +s of the arc, from p1 into p2
    assert net.graph.edges["b", "c"]["flow"] == pytest.approx(-0.3) and net.graph.edges["b", "c"]["from_node"] == "c"
