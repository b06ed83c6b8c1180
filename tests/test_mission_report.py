"""HTML mission report: wall meshes against the geometry's own wall (SDF), thinning, the page's
content, and (where Chromium is installed) that the page renders with no JavaScript error."""

from __future__ import annotations

import html
import re
import shutil
import subprocess
import textwrap

import numpy as np
import plotly.graph_objects as go
import pytest
from plotly.offline import get_plotlyjs

from mauv.core import quaternion as quat
from mauv.io.mission_report import (
    box_mesh,
    contact_rows,
    display_euler,
    envelope_indices,
    mission_figures,
    primitive_mesh,
    transport_frames,
    tube_mesh,
    write_mission_report,
)
from mauv.mission.metrics import mission_metrics, spec_sheet
from mauv.mission.planner import plan_route
from mauv.world.contact import ContactEvent
from mauv.world.geometry import clearance
from mauv.world.network import load_world

TINY = """
[world]
name = "tiny"
description = "a bend, a tee and a reducer to a 4 in branch"
[[node]]
name = "base"
position_m = [0.0, 0.0, 0.5]
[[node]]
name = "b1"
position_m = [3.0, 0.0, 0.5]
[[node]]
name = "tee"
position_m = [3.0, 3.0, 0.5]
[[node]]
name = "end1"
position_m = [3.0, 5.0, 1.0]
[[node]]
name = "red"
position_m = [4.5, 3.0, 0.5]
[[node]]
name = "end4"
position_m = [6.0, 3.0, 0.5]
[[pipe]]
name = "p1"
from = "base"
to = "b1"
inner_diameter_mm = 160.0
[[pipe]]
name = "p2"
from = "b1"
to = "tee"
inner_diameter_mm = 160.0
[[pipe]]
name = "p3"
from = "tee"
to = "end1"
inner_diameter_mm = 160.0
[[pipe]]
name = "p4"
from = "tee"
to = "red"
inner_diameter_mm = 160.0
[[pipe]]
name = "p5"
from = "red"
to = "end4"
inner_diameter_mm = 100.0
"""

CHANNEL = """
[world]
name = "channel"
[[node]]
name = "a"
position_m = [0.0, 0.0, 0.3]
[[node]]
name = "b"
position_m = [2.0, 1.0, 0.4]
[[pipe]]
name = "c1"
from = "a"
to = "b"
section = "rectangular"
width_mm = 300.0
height_mm = 200.0
up = [0.0, 0.0, -1.0]
"""

DT = 0.02
SPEED = 0.3


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("worlds") / "tiny.toml"
    path.write_text(TINY)
    return load_world(path)


@pytest.fixture(scope="module")
def route(tiny):
    return plan_route(tiny, "base", "end1", hull_diameter=0.12, hull_length=0.17)


def centerline_walk(network, nodes, speed=SPEED):
    """Points, tangents, primitive ids of a walk at ``speed`` along the route's centerline."""
    pts, tans = [], []
    for idx, forward in network.route_primitives(nodes):
        prim = network.primitives[idx]
        s = np.arange(0.0, prim.length, speed * DT)
        s = s if forward else prim.length - s
        pts.append(prim.point_at(s))
        tans.append(prim.tangent_at(s) * (1 if forward else -1))
    return np.concatenate(pts), np.concatenate(tans)


@pytest.fixture(scope="module")
def mission(tiny, route):
    return synthetic_mission(tiny, route)


def synthetic_mission(tiny, route):
    """A synthetic out-and-back log along the tiny world's centerline (no dynamics: a kinematic
    walk with a 3 mm radial wobble, yawing along the tangent), two contact events."""
    p_out, t_out = centerline_walk(tiny, route.nodes_out)
    p_back, t_back = centerline_walk(tiny, route.nodes_back)
    centre = np.concatenate([p_out, p_back])
    tangent = np.concatenate([t_out, -t_back])  # the vehicle reverses: its x keeps the outbound direction
    n = len(centre)
    time = np.arange(n) * DT
    e1 = np.cross(tangent, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True) + 1e-12
    wobble = 0.003 * np.sin(2 * np.pi * time / 3.0)
    pos = centre + wobble[:, None] * e1
    yaw = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    pitch = -np.arcsin(np.clip(tangent[:, 2], -1, 1))
    q_sp = quat.from_euler(np.zeros(n), pitch, yaw)
    q = quat.multiply(q_sp, quat.from_euler(np.radians(0.5) * np.sin(time), np.zeros(n), np.radians(0.8) * np.cos(time)))
    vel = np.zeros((n, 6))
    vel[:, 0] = np.r_[np.full(len(p_out), SPEED), np.full(len(p_back), -SPEED)]
    phase = np.r_[np.zeros(len(p_out)), np.ones(len(p_back))]
    phase[-30:] = 2
    done = (phase == 2).astype(float)
    current = 1.5 + 0.2 * np.sin(time)
    sig = {
        "plant.position": pos, "plant.attitude": q, "plant.euler": np.asarray(quat.to_euler(q)), "plant.velocity": vel,
        "plant.acceleration": np.zeros((n, 6)), "plant.throttle": 0.3 + 0.05 * np.sin(time[:, None] + np.arange(4)),
        "plant.motor_current": np.tile(current[:, None] / 4, (1, 4)), "plant.battery_voltage": 11.1 - 0.001 * time,
        "plant.battery_current": current, "plant.battery_charge": np.cumsum(current) * DT,
        "plant.battery_soc": 1 - np.cumsum(current) * DT / 5400, "plant.electrical_power": np.zeros((n, 4)),
        "plant.clearance": 0.02 - np.abs(wobble), "plant.wall_clearance": 0.02 + np.zeros((n, 5)) - np.abs(wobble)[:, None],
        "plant.penetration": np.zeros(n), "plant.contact": np.zeros(n), "plant.radial_offset": np.abs(wobble),
        "plant.centerline": centre, "plant.tangent": np.concatenate([t_out, t_back]), "plant.s": np.zeros(n),
        "plant.primitive": np.zeros(n), "guidance.attitude_setpoint": q_sp,
        "guidance.surge_setpoint": vel[:, 0], "guidance.speed_limit": np.full(n, SPEED),
        "guidance.progress": np.arange(n) * SPEED * DT, "guidance.reference_position": centre,
        "guidance.reference_tangent": np.concatenate([t_out, t_back]), "guidance.cross_track": wobble[:, None] * e1,
        "guidance.phase": phase, "guidance.done": done, "nav.position": pos, "nav.velocity": vel[:, :3], "ekf.attitude": q,
    }
    events = [
        {"t_start": 4.0, "t_end": 4.06, "location": pos[200], "pipe": "p1", "primitive": 0,
         "max_penetration": 0.0007, "peak_acceleration": 12.5},
        {"t_start": 20.0, "t_end": 20.1, "location": pos[1000], "pipe": None, "primitive": 5,
         "max_penetration": 0.0002, "peak_acceleration": 4.0},
    ]
    metrics = mission_metrics(time, sig, route_length=route.length,
                              reference_speed_nominal=SPEED, events=events)
    return time, sig, events, metrics


def test_tube_rings_lie_on_the_round_wall_of_radius_r_perpendicular_to_the_axis():
    s = np.linspace(0, np.pi / 2, 20)
    points = np.stack([0.24 * np.sin(s), 0.24 * (1 - np.cos(s)), np.full_like(s, 0.5)], 1)
    tangents = np.stack([np.cos(s), np.sin(s), np.zeros_like(s)], 1)
    radii = np.linspace(0.08, 0.05, 20)
    verts, faces = tube_mesh(points, tangents, radii, sides=12)
    ring = verts.reshape(20, 12, 3) - points[:, None, :]
    assert np.allclose(np.linalg.norm(ring, axis=2), radii[:, None], rtol=1e-12)
    assert np.allclose(np.einsum("kjc,kc->kj", ring, tangents), 0.0, atol=1e-12)
    assert faces.shape == (2 * 19 * 12, 3) and faces.min() == 0 and faces.max() == verts.shape[0] - 1
    u, w = transport_frames(tangents)
    assert np.allclose(np.cross(u, w), tangents, atol=1e-12)  # right-handed (u, w, t)
    # rotation-minimising: the frame does not twist about the axis of a planar bend
    assert np.allclose(np.abs(u[:, 2]), np.abs(u[0, 2]), atol=1e-12)


def test_network_wall_meshes_lie_on_the_geometry_wall(tiny, tmp_path):
    for prim in tiny.primitives:
        verts, faces = primitive_mesh(prim)
        c = np.asarray(clearance(tiny.geometry, verts))
        # every vertex is on the free space's boundary, or inside a neighbour's water where a
        # pipe opens into a tee (> 0): never inside the wall material
        assert c.min() > -1e-9, (prim.kind, prim.pipe, prim.node, c.min())
        assert np.median(np.abs(c)) < 1e-9, (prim.kind, prim.pipe, prim.node)
    path = tmp_path / "channel.toml"
    path.write_text(CHANNEL)
    channel = load_world(path)
    (box,) = channel.primitives
    verts, _ = primitive_mesh(box)
    assert np.allclose(np.asarray(clearance(channel.geometry, verts)), 0.0, atol=1e-9)  # the box's edges
    v2, _ = box_mesh(np.zeros((2, 3)), [0, 1, 0], [0, 0, 1], 0.15, 0.1)
    assert np.allclose(np.abs(v2[:4]), [0, 0.15, 0.1])


def test_envelope_thinning_keeps_extremes_and_caps_points():
    rng = np.random.default_rng(0)
    y = rng.normal(size=200_000)
    y[123_457] = -40.0  # a contact-like spike
    y[4] = 33.0
    idx = envelope_indices(y, 2000)
    assert len(idx) <= 2000
    assert 123_457 in idx and 4 in idx and idx[0] == 0 and idx[-1] == len(y) - 1
    assert np.all(np.diff(idx) > 0)
    assert np.array_equal(envelope_indices(y[:500], 2000), np.arange(500))


def test_display_euler_is_continuous_and_gaps_the_gimbal_lock():
    n = 900
    yaw = np.radians(np.linspace(0.0, 400.0, n))  # through ±180° and past 360°
    pitch = np.zeros(n)
    pitch[400:500] = np.radians(90.0)  # a vertical drop
    q_sp = quat.from_euler(np.zeros(n), pitch, yaw)
    q = quat.multiply(q_sp, quat.from_euler(np.full(n, np.radians(0.5)), np.zeros(n), np.full(n, np.radians(0.8))))
    actual, setp = display_euler(q, q_sp)
    free = np.ones(n, bool)
    free[400:500] = False
    assert np.all(np.isnan(actual[~free][:, [0, 2]])) and np.all(np.isnan(setp[~free][:, [0, 2]]))
    assert np.all(np.isfinite(actual[:, 1])) and np.all(np.isfinite(setp[:, 1]))
    assert np.allclose(actual[free, 2] - setp[free, 2], 0.8, atol=1e-9)  # the yaw error, no 360° jumps
    assert np.allclose(actual[free, 0] - setp[free, 0], 0.5, atol=1e-9)
    assert np.max(np.abs(np.diff(actual[:400, 2]))) < 1.0 and np.max(np.abs(np.diff(actual[500:, 2]))) < 1.0
    assert setp[0, 2] == pytest.approx(0.0, abs=1e-9) and setp[-1, 2] % 360.0 == pytest.approx(40.0, abs=1e-6)


def test_figures_show_the_network_path_and_signals(tiny, mission, route):
    time, sig, events, metrics = mission
    figs = mission_figures(network=tiny, result_signals=sig, time=time, events=events, route=route)
    assert list(figs) == ["network", "clearance", "tracking", "speed", "attitude", "thrusters", "battery"]
    net = figs["network"]
    meshes = [t for t in net.data if isinstance(t, go.Mesh3d)]
    assert {m.name for m in meshes} == {"p1", "p2", "p3", "p4", "p5", "arc at b1", "cone at red"}
    path = next(t for t in net.data if t.name == "travelled path")
    # ENU display of NED positions: x = E, y = N, z = −D; colour = speed
    p = sig["plant.position"]
    n_path = len(path.x)
    assert n_path <= 2500 + 1
    pts = np.c_[np.asarray(path.y), np.asarray(path.x), -np.asarray(path.z)]
    d = np.linalg.norm(pts[:, None, :] - p[None, ::7, :], axis=2).min(axis=1)
    assert d.max() < SPEED * DT * 7  # every drawn point is on the logged path
    assert np.allclose(np.asarray(path.line.color), SPEED)
    contacts = next(t for t in net.data if t.name == "contacts")
    assert np.allclose(np.c_[contacts.y, contacts.x, -np.asarray(contacts.z)], [e["location"] for e in events])
    launch = next(t for t in net.data if t.name == "launch: base")
    assert np.allclose([launch.y[0], launch.x[0], -launch.z[0]], tiny.node_position("base"))
    assert net.layout.scene.aspectmode == "data"
    # attitude: set-point and actual traces per axis, errors (0.5° roll, 0.8° yaw amplitudes)
    att = figs["attitude"]
    yaw_err = next(t for t in att.data if t.name == "yaw error")
    assert np.max(np.abs(yaw_err.y)) == pytest.approx(0.8, rel=1e-3)
    roll_err = next(t for t in att.data if t.name == "roll error")
    assert np.max(np.abs(roll_err.y)) == pytest.approx(0.5, rel=1e-2)
    radial = next(t for t in figs["tracking"].data if t.name == "radial")
    assert np.max(radial.y) == pytest.approx(3.0, rel=1e-3)
    assert len([t for t in figs["thrusters"].data if t.name.startswith("thruster")]) == 4
    soc = next(t for t in figs["battery"].data if t.name == "state of charge")
    assert soc.y[0] == pytest.approx(100 * sig["plant.battery_soc"][0])


def test_report_is_self_contained_with_tables(tiny, mission, route, tmp_path):
    time, sig, events, metrics = mission
    out = write_mission_report(tmp_path / "r" / "report.html", network=tiny, result_signals=sig, time=time,
                               metrics=metrics, events=events, route=route, title="tiny <test> mission")
    text = out.read_text()
    assert get_plotlyjs()[:2000] in text  # plotly.js inline
    assert not re.search(r"<script[^>]+src=", text) and "<link" not in text and "<iframe" not in text
    assert "<title>tiny &lt;test&gt; mission</title>" in text
    assert len(re.findall(r'class="plotly-graph-div"', text)) == 7
    sheet = text[text.index("id='spec-sheet'"):text.index("</table>", text.index("id='spec-sheet'"))]
    for row in spec_sheet(metrics):
        assert html.escape(row["measured"]) in sheet
    table = text[text.index("id='contact-events'"):text.index("</table>", text.index("id='contact-events'"))]
    assert table.count("<tr>") == 1 + len(events)
    assert contact_rows(events)[0][-2:] == ["12.5", "—"] and "12.5" in table
    assert "base → b1 → tee → end1" in text and "end1 → tee → b1 → base" in text
    assert f"{route.length:.2f} m" in text and "b1 90°" in text and "end1 180°" in text


def test_report_without_contacts_says_so_and_folds_a_long_table(tiny, mission, tmp_path):
    time, sig, _, metrics = mission
    text = write_mission_report(tmp_path / "r.html", network=tiny, result_signals=sig, time=time,
                                metrics=metrics, events=[], route=None).read_text()
    assert "No wall contact in this run." in text
    many = [ContactEvent(index=i + 1, t_start=1.0 + i, t_end=1.01 + i, location=tuple(sig["plant.position"][50 * i]),
                         primitive=0, pipe="p1", node=None, max_penetration=1e-4, peak_acceleration=2.0,
                         peak_acceleration_physical=15.0) for i in range(20)]
    text = write_mission_report(tmp_path / "r2.html", network=tiny, result_signals=sig, time=time,
                                metrics=metrics, events=many, route=None).read_text()
    assert "<details><summary>20 contact events" in text
    table = text[text.index("id='contact-events'"):text.index("</table>", text.index("id='contact-events'"))]
    assert table.count("<tr>") == 21 and table.count("<td class=num>15</td></tr>") == 20


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="needs Chromium (Debian package chromium)")
def test_report_renders_in_headless_chromium_without_errors(tiny, mission, route, tmp_path):
    time, sig, events, metrics = mission
    out = write_mission_report(tmp_path / "report.html", network=tiny, result_signals=sig, time=time,
                               metrics=metrics, events=events, route=route, title="tiny mission")
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=20000", "--dump-dom", out.as_uri()]
    dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120).stdout
    status = re.search(r'<span id="report-status"[^>]*>', dom)
    assert status, textwrap.shorten(dom, 500)
    tag = status.group(0)
    assert 'data-errors="0"' in tag, tag
    assert 'data-plots="7"' in tag and 'data-rendered="7"' in tag, tag


def test_contact_spans_are_plotlys_vrects_set_at_once():
    """The contact shading equals plotly's own ``add_vrect`` (the oracle) shape for shape — same
    axes, x span, full row height — and is built in one assignment: 400 contacts × 3 rows would
    otherwise re-validate the growing shape list 1200 times."""
    from mauv.io.mission_report import _contact_spans, _stack

    events = [dict(t_start_s=float(i), t_end_s=i + 0.25) for i in range(4)] + [dict(t_start_s=9.0, t_end_s=9.0)]
    ours, ref = _stack(["a", "b", "c"], ["", "", ""]), _stack(["a", "b", "c"], ["", "", ""])
    _contact_spans(ours, events, 3)
    for e in events:
        for r in (1, 2, 3):
            ref.add_vrect(x0=e["t_start_s"], x1=max(e["t_end_s"], e["t_start_s"] + 1e-3), fillcolor="#e74c3c",
                          opacity=0.2, line_width=0, row=r, col=1)
    assert len(ours.layout.shapes) == len(ref.layout.shapes) == 15
    for a, b in zip(ours.layout.shapes, ref.layout.shapes):
        assert (a.xref, a.yref, a.fillcolor, a.opacity, a.line.width) == (b.xref, b.yref, b.fillcolor, b.opacity, b.line.width)
        assert (a.x0, a.x1, a.y0, a.y1) == pytest.approx((b.x0, b.x1, b.y0, b.y1))
