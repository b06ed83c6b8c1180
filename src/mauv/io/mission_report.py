"""Self-contained HTML report of one mission run (``mauv mission``): plotly, inlined, no network.

:func:`write_mission_report` writes one HTML file holding plotly.js inline (it opens offline) with

* a summary and the Table 3.3 specification sheet measured on the run
  (:func:`mauv.mission.metrics.spec_sheet`), the route and the full metric list;
* the 3D network: every centerline primitive drawn as a tube of its wall radius (a box channel as
  its rectangular section), semi-transparent, with the nodes labelled, the launch and target
  nodes marked, the travelled path coloured by speed and the contact events as red dots. The
  view is East–North–Up (x = E, y = N, z = −D), a right-handed frame, so the NED world is not
  mirrored on screen; hover texts give NED coordinates;
* time plots: wall clearance (hull minimum and per sphere, contacts shaded), tracking errors
  (axial, radial, offset azimuth θ — definitions in :mod:`mauv.mission.metrics`), speed against
  the set-point and the limit, guidance progress and phase, attitude set-point against actual
  (ZYX Euler, deg) and the per-axis error, thruster throttles and motor currents, battery voltage,
  current and state of charge;
* a table of contact events (folded when longer than :data:`CONTACT_ROWS_OPEN` rows).

Time series are thinned for the browser to at most ``max_points`` points per trace by keeping
each bucket's minimum and maximum sample (the envelope, so a short spike such as a contact or a
clearance minimum is never dropped). A small script at the top records any JavaScript error and
fills the status line (``#report-status``: "N/N plots rendered" or the errors), which a headless
browser check reads.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import plotly.graph_objects as go
import plotly.io as pio
from plotly.offline import get_plotlyjs
from plotly.subplots import make_subplots

from mauv import __version__
from mauv.core import quaternion as quat
from mauv.mission.metrics import attitude_error_euler, event_fields, offset_azimuth, spec_sheet, travel_tangent

MAX_POINTS = 2500
"""Default cap on the points of one time-series trace (min/max envelope thinning)."""
CONTACT_ROWS_OPEN = 12
"""A longer contact-event table is folded (HTML <details>) so the plots stay near the top."""
TUBE_SIDES = 18
ARC_STEP_RAD = np.radians(7.5)
PLOT_CONFIG = {"displaylogo": False, "responsive": True}
_TEMPLATE = "plotly_white"
_AXES = ("roll", "pitch", "yaw")


# --------------------------------------------------------------------------- geometry meshes


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def transport_frames(tangents) -> tuple[np.ndarray, np.ndarray]:
    """Rotation-minimising frames (u, w) ⟂ ``tangents`` (N, 3) by parallel transport: u₀ is the
    axis least aligned with t₀ made ⟂, then u_{k+1} = u_k made ⟂ t_{k+1}; w = t × u."""
    t = _unit(np.asarray(tangents, float))
    u = np.empty_like(t)
    seed = np.eye(3)[int(np.argmin(np.abs(t[0])))]
    u_prev = seed - np.dot(seed, t[0]) * t[0]
    for k in range(len(t)):
        cand = u_prev - np.dot(u_prev, t[k]) * t[k]
        if np.linalg.norm(cand) < 1e-9:  # tangent turned by 90° between samples: restart
            seed = np.eye(3)[int(np.argmin(np.abs(t[k])))]
            cand = seed - np.dot(seed, t[k]) * t[k]
        u_prev = cand / np.linalg.norm(cand)
        u[k] = u_prev
    return u, np.cross(t, u)


def tube_mesh(points, tangents, radii, sides: int = TUBE_SIDES) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of a round tube: a ring of ``sides`` vertices of radius r_k around each
    centerline sample p_k in the plane ⟂ t_k. Returns (vertices (N·sides, 3), faces (M, 3) int)."""
    p = np.asarray(points, float)
    r = np.broadcast_to(np.asarray(radii, float), (len(p),))
    u, w = transport_frames(tangents)
    ang = 2 * np.pi * np.arange(sides) / sides
    ring = np.cos(ang)[None, :, None] * u[:, None, :] + np.sin(ang)[None, :, None] * w[:, None, :]
    verts = (p[:, None, :] + r[:, None, None] * ring).reshape(-1, 3)
    return verts, _ring_faces(len(p), sides)


def box_mesh(points, e2, e3, half_width: float, half_height: float) -> tuple[np.ndarray, np.ndarray]:
    """Mesh of a rectangular channel: the four walls (±half_width along e2, ±half_height along e3)
    around the centerline samples ``points`` (N, 3)."""
    p = np.asarray(points, float)
    corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], float)
    off = corners[:, :1] * half_width * np.asarray(e2, float) + corners[:, 1:] * half_height * np.asarray(e3, float)
    verts = (p[:, None, :] + off[None, :, :]).reshape(-1, 3)
    return verts, _ring_faces(len(p), 4)


def _ring_faces(n_rings: int, sides: int) -> np.ndarray:
    i = np.arange(n_rings - 1)[:, None]
    j = np.arange(sides)[None, :]
    a = i * sides + j
    b = i * sides + (j + 1) % sides
    c = a + sides
    d = b + sides
    return np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])


def primitive_samples(prim) -> np.ndarray:
    """Arc lengths at which a primitive is drawn: its ends for axial kinds, every
    :data:`ARC_STEP_RAD` of bend angle (or 2 cm without a bend radius) for arcs."""
    length = float(prim.length)
    if prim.kind in ("straight", "cone", "box"):
        return np.array([0.0, length])
    bend = getattr(prim, "bend_radius", None)
    step = ARC_STEP_RAD * float(bend) if bend else 0.02
    return np.linspace(0.0, length, max(3, int(np.ceil(length / step)) + 1))


def primitive_mesh(prim) -> tuple[np.ndarray, np.ndarray]:
    """Wall mesh (NED vertices, faces) of one network primitive."""
    s = primitive_samples(prim)
    pts = np.asarray(prim.point_at(s), float).reshape(len(s), 3)
    if prim.kind == "box":
        return box_mesh(pts, prim.e2, prim.e3, float(prim.half_width), float(prim.half_height))
    tan = np.asarray(prim.tangent_at(s), float).reshape(len(s), 3)
    rad = np.asarray(prim.radius_at(s), float).reshape(len(s))
    return tube_mesh(pts, tan, rad)


def enu(p) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """NED (..., 3) → display coordinates (x = East, y = North, z = Up = −Down)."""
    p = np.asarray(p, float)
    return p[..., 1], p[..., 0], -p[..., 2]


# --------------------------------------------------------------------------- thinning


def envelope_indices(values, max_points: int = MAX_POINTS) -> np.ndarray:
    """Indices keeping, per bucket of consecutive samples, the minimum and the maximum of
    ``values`` (T,) (first and last sample always kept); all indices when T ≤ max_points."""
    y = np.asarray(values, float)
    n = len(y)
    if n <= max_points:
        return np.arange(n)
    buckets = max(1, max_points // 2 - 1)
    edges = np.linspace(0, n, buckets + 1).astype(int)
    keep = [0, n - 1]
    for a, b in zip(edges[:-1], edges[1:]):
        if b > a:
            seg = y[a:b]
            keep += [a + int(np.nanargmin(seg)), a + int(np.nanargmax(seg))] if np.isfinite(seg).any() else [a]
    return np.unique(keep)


def _line(t, y, name, max_points, **kw) -> go.Scatter:
    idx = envelope_indices(y, max_points)
    return go.Scatter(x=np.asarray(t)[idx], y=np.asarray(y)[idx], name=name, mode="lines", **kw)


# --------------------------------------------------------------------------- figures

GIMBAL_LOCK_DEG = 80.0
"""Roll and yaw are not drawn where either pitch exceeds this (ZYX Euler singularity at ±90°)."""


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def display_euler(attitude, setpoint) -> tuple[np.ndarray, np.ndarray]:
    """ZYX Euler angles (deg, (T, 3)) of the actual and set-point attitudes for plotting.

    The actual roll and yaw are unwrapped within each stretch away from gimbal lock and the
    set-point's are put on the same branch (actual + wrapped difference), so the two curves are
    comparable; roll and yaw are NaN (a gap) where |pitch| > :data:`GIMBAL_LOCK_DEG` for either,
    where ZYX angles are ill-conditioned (a vertical pipe)."""
    a = np.asarray(quat.to_euler(np.asarray(attitude, float)), float)
    sp = np.asarray(quat.to_euler(np.asarray(setpoint, float)), float)
    lock = (np.abs(a[:, 1]) > np.radians(GIMBAL_LOCK_DEG)) | (np.abs(sp[:, 1]) > np.radians(GIMBAL_LOCK_DEG))
    out_a, out_s = a.copy(), sp.copy()
    edges = np.flatnonzero(np.diff(np.r_[0, (~lock).astype(int), 0]))
    for j in (0, 2):
        for start, stop in zip(edges[::2], edges[1::2]):
            out_a[start:stop, j] = np.unwrap(a[start:stop, j])
        out_s[:, j] = out_a[:, j] + _wrap(sp[:, j] - a[:, j])
        out_a[lock, j] = np.nan
        out_s[lock, j] = np.nan
    return np.degrees(out_a), np.degrees(out_s)


def network_figure(network, *, signals: Mapping[str, Any] | None = None, events: Sequence[Any] = (), route=None,
                   max_points: int = MAX_POINTS) -> go.Figure:
    """3D view of the network's walls, nodes, the route's end nodes, the path coloured by speed
    and the contact locations (ENU display, see the module docstring)."""
    fig = go.Figure()
    groups: dict[str, list] = {}
    for k, prim in enumerate(network.primitives):
        label = prim.pipe or (f"{prim.kind} at {prim.node}" if prim.node else f"{prim.kind} #{k}")
        groups.setdefault(label, []).append((k, prim))
    edges = {data.get("pipe"): data for _, _, data in network.graph.edges(data=True)}
    for label, items in groups.items():
        verts, faces, n0 = [], [], 0
        for _, prim in items:
            v, f = primitive_mesh(prim)
            verts.append(v)
            faces.append(f + n0)
            n0 += len(v)
        v = np.concatenate(verts)
        f = np.concatenate(faces)
        x, y, z = enu(v)
        edge = edges.get(label, {})
        box = any(prim.kind == "box" for _, prim in items)
        if box:
            size = f"{1e3 * float(edge.get('width', 2 * items[0][1].half_width)):.0f} × {1e3 * float(edge.get('height', 2 * items[0][1].half_height)):.0f} mm channel"
        else:
            radius = float(np.max(items[0][1].radius_at(np.array([0.0, float(items[0][1].length)]))))
            size = f"{2e3 * radius:.0f} mm ID" if "diameter" not in edge else f"{1e3 * float(edge['diameter']):.0f} mm ID"
        length = sum(float(prim.length) for _, prim in items)
        fig.add_trace(go.Mesh3d(
            x=x, y=y, z=z, i=f[:, 0], j=f[:, 1], k=f[:, 2], name=label, legendgroup="walls",
            color="#8c8c8c" if box else "#3a7bd5", opacity=0.22, flatshading=True, showlegend=False,
            hovertemplate=f"{html.escape(label)}: {size}, {length:.2f} m<extra></extra>",
        ))
        for _, prim in items:
            s = primitive_samples(prim)
            cx, cy, cz = enu(np.asarray(prim.point_at(s), float).reshape(len(s), 3))
            fig.add_trace(go.Scatter3d(x=cx, y=cy, z=cz, mode="lines", line=dict(color="#9aa5b1", width=2, dash="dot"),
                                       hoverinfo="skip", showlegend=False))
    nodes = list(network.graph.nodes(data=True))
    if nodes:
        pos = np.array([np.asarray(d["position"], float) for _, d in nodes])
        nx_, ny_, nz_ = enu(pos)
        fig.add_trace(go.Scatter3d(
            x=nx_, y=ny_, z=nz_, mode="markers+text", name="nodes", text=[n for n, _ in nodes],
            textposition="top center", marker=dict(size=3, color="#34495e"),
            hovertext=[f"{n} ({d.get('kind', '?')}) NED {np.round(np.asarray(d['position'], float), 3).tolist()} m" for n, d in nodes],
            hoverinfo="text",
        ))
    if route is not None and getattr(route, "nodes_out", None):
        ends = [("launch", route.nodes_out[0], "#27ae60", "diamond"), ("target", route.nodes_out[-1], "#e67e22", "square")]
        for what, node, color, symbol in ends:
            x, y, z = enu(np.asarray(network.graph.nodes[node]["position"], float))
            fig.add_trace(go.Scatter3d(x=[x], y=[y], z=[z], mode="markers", name=f"{what}: {node}",
                                       marker=dict(size=8, color=color, symbol=symbol)))
    if signals is not None and "plant.position" in signals:
        p = np.asarray(signals["plant.position"], float)
        speed = np.linalg.norm(np.asarray(signals["plant.velocity"], float)[:, :3], axis=1)
        stride = max(1, int(np.ceil(len(p) / max_points)))
        idx = np.unique(np.r_[np.arange(0, len(p), stride), len(p) - 1])
        x, y, z = enu(p[idx])
        fig.add_trace(go.Scatter3d(
            x=x, y=y, z=z, mode="lines", name="travelled path",
            line=dict(color=speed[idx], colorscale="Viridis", width=6, cmin=0.0, cmax=max(float(speed.max()), 1e-3),
                      colorbar=dict(title=dict(text="speed (m/s)"), x=1.0, len=0.6)),
            customdata=np.c_[p[idx], speed[idx]],
            hovertemplate="NED %{customdata[0]:.3f}, %{customdata[1]:.3f}, %{customdata[2]:.3f} m<br>%{customdata[3]:.3f} m/s<extra>path</extra>",
        ))
    ev = [event_fields(e) for e in events]
    if ev:
        loc = np.array([e["location_m"] for e in ev])
        x, y, z = enu(loc)
        fig.add_trace(go.Scatter3d(
            x=x, y=y, z=z, mode="markers", name="contacts", marker=dict(size=5, color="#e74c3c", symbol="circle", line=dict(color="#7b1e14", width=1)),
            hovertext=[f"contact {i + 1}: t = {e['t_start_s']:.2f} s, {1e3 * e['max_penetration_m']:.2f} mm, "
                       f"{e['peak_acceleration_m_s2']:.3g} m/s²" for i, e in enumerate(ev)],
            hoverinfo="text",
        ))
    fig.update_layout(
        template=_TEMPLATE, height=720, margin=dict(l=0, r=0, t=30, b=0),
        legend=dict(x=0.0, y=1.0, bgcolor="rgba(255,255,255,0.7)"),
        scene=dict(aspectmode="data", xaxis_title="East (m)", yaxis_title="North (m)", zaxis_title="Up = −Down (m)",
                   camera=dict(eye=dict(x=1.5, y=-1.5, z=1.4), projection=dict(type="orthographic"))),
        title=dict(text=f"{html.escape(str(getattr(network, 'name', 'network')))}: pipes to scale (tube = wall radius)", x=0.5),
    )
    return fig


def _contact_spans(fig: go.Figure, events: Sequence[dict], rows: int) -> None:
    """Shade every contact's time span over the full height of rows 1 … ``rows`` (column 1). The
    shapes are built as one list and set once: ``add_vrect`` re-validates every shape already on
    the figure, quadratic in their number (a mission with 400 contacts spent 20 min in it)."""
    axes = [(fig.get_subplot(r, 1).xaxis.plotly_name, fig.get_subplot(r, 1).yaxis.plotly_name) for r in range(1, rows + 1)]
    spans = [dict(type="rect", xref=xa.replace("axis", ""), yref=ya.replace("axis", "") + " domain",
                  x0=e["t_start_s"], x1=max(e["t_end_s"], e["t_start_s"] + 1e-3), y0=0.0, y1=1.0,
                  fillcolor="#e74c3c", opacity=0.2, line=dict(width=0))
             for e in events for xa, ya in axes]
    fig.update_layout(shapes=list(fig.layout.shapes) + spans)


def _stack(titles: Sequence[str], y_titles: Sequence[str], height_per_row: int = 230) -> go.Figure:
    fig = make_subplots(rows=len(titles), cols=1, shared_xaxes=True, subplot_titles=list(titles), vertical_spacing=0.07)
    for r, yt in enumerate(y_titles, start=1):
        fig.update_yaxes(title_text=yt, row=r, col=1)
    fig.update_xaxes(title_text="time (s)", row=len(titles), col=1)
    fig.update_layout(template=_TEMPLATE, height=height_per_row * len(titles) + 80, margin=dict(l=60, r=20, t=40, b=40),
                      hovermode="x unified", legend=dict(x=1.01, y=1.0, xanchor="left", yanchor="top"))
    return fig


def time_figures(time, signals: Mapping[str, Any], *, events: Sequence[Any] = (), max_points: int = MAX_POINTS) -> dict[str, go.Figure]:
    """The time plots of the report, keyed ``clearance``, ``tracking``, ``speed``, ``attitude``,
    ``thrusters``, ``battery`` (a figure whose signals are missing from the log is left out)."""
    t = np.asarray(time, float)
    s = {k: np.asarray(v, float) for k, v in signals.items()}
    ev = [event_fields(e) for e in events]
    figs: dict[str, go.Figure] = {}
    L = lambda y, name, **kw: _line(t, y, name, max_points, **kw)  # noqa: E731

    if "plant.clearance" in s:
        fig = _stack(["Wall clearance of the hull (min over spheres; < 0 is penetration)"], ["mm"], 320)
        if "plant.wall_clearance" in s:
            wc = s["plant.wall_clearance"].reshape(len(t), -1)
            for j in range(wc.shape[1]):
                fig.add_trace(L(1e3 * wc[:, j], f"sphere {j}", line=dict(width=1), opacity=0.5), 1, 1)
        fig.add_trace(L(1e3 * s["plant.clearance"], "hull minimum", line=dict(color="black", width=2)), 1, 1)
        fig.add_hline(y=0.0, line=dict(color="#e74c3c", dash="dash"), row=1, col=1)
        _contact_spans(fig, ev, 1)
        figs["clearance"] = fig

    need = ("plant.position", "plant.centerline", "plant.tangent", "plant.radial_offset",
            "guidance.reference_position", "guidance.reference_tangent")
    if all(k in s for k in need):
        p = s["plant.position"]
        axial = np.sum((p - s["guidance.reference_position"]) * _unit(s["guidance.reference_tangent"]), 1)
        a1, a2 = offset_azimuth(p, s["plant.centerline"], travel_tangent(s["plant.tangent"], s["guidance.reference_tangent"]))
        theta = np.degrees(np.arctan2(a2, a1))
        fig = _stack(["Axial tracking error (true position vs the guidance's reference station)",
                      "Radial offset from the centerline (true)", "Azimuth θ of the offset (0 crown, +90 right of the travel direction, ±180 invert)"],
                     ["mm", "mm", "deg"])
        fig.add_trace(L(1e3 * axial, "axial"), 1, 1)
        fig.add_trace(L(1e3 * s["plant.radial_offset"], "radial"), 2, 1)
        if "guidance.cross_track" in s:
            fig.add_trace(L(1e3 * np.linalg.norm(s["guidance.cross_track"], axis=1), "radial (estimated)", line=dict(dash="dot")), 2, 1)
        idx = envelope_indices(s["plant.radial_offset"], max_points)
        fig.add_trace(go.Scatter(x=t[idx], y=theta[idx], mode="markers", marker=dict(size=3), name="θ"), 3, 1)
        fig.update_yaxes(range=[-180, 180], tickvals=[-180, -90, 0, 90, 180], row=3, col=1)
        _contact_spans(fig, ev, 3)
        figs["tracking"] = fig

    if "plant.velocity" in s:
        rows = [("Speed (true, over ground) and the guidance's set-point", "m/s", None)]
        if "guidance.progress" in s:
            rows.append(("Guidance progress along the reference", "m", "guidance.progress"))
        if "guidance.phase" in s:
            rows.append(("Guidance phase (0 out, 1 back, 2 done) and done flag", "-", "guidance.phase"))
        fig = _stack([r[0] for r in rows], [r[1] for r in rows], 200)
        fig.add_trace(L(np.linalg.norm(s["plant.velocity"][:, :3], axis=1), "speed |v|"), 1, 1)
        fig.add_trace(L(s["plant.velocity"][:, 0], "surge u", line=dict(width=1)), 1, 1)
        if "guidance.surge_setpoint" in s:
            fig.add_trace(L(s["guidance.surge_setpoint"], "surge set-point", line=dict(dash="dash")), 1, 1)
        if "guidance.speed_limit" in s:
            fig.add_trace(L(s["guidance.speed_limit"], "speed limit", line=dict(dash="dot")), 1, 1)
        for r, (_, _, key) in enumerate(rows[1:], start=2):
            fig.add_trace(L(s[key], key.split(".")[1]), r, 1)
            if key == "guidance.phase" and "guidance.done" in s:
                fig.add_trace(L(s["guidance.done"], "done", line=dict(dash="dot")), r, 1)
        figs["speed"] = fig

    if "plant.attitude" in s and "guidance.attitude_setpoint" in s:
        actual, setp = display_euler(s["plant.attitude"], s["guidance.attitude_setpoint"])
        err, _ = attitude_error_euler(s["plant.attitude"], s["guidance.attitude_setpoint"])
        err = np.degrees(err)
        lock = f" (not drawn within {90 - GIMBAL_LOCK_DEG:.0f}° of ±90° pitch: gimbal lock; the error below is exact)"
        fig = _stack([f"Roll: set-point vs actual{lock}", "Pitch: set-point vs actual", f"Yaw: set-point vs actual{lock}",
                      "Attitude error (ZYX Euler angles of q_sp* ⊗ q)"], ["deg"] * 4, 200)
        for j, (a, color) in enumerate(zip(_AXES, ("#1f77b4", "#2ca02c", "#9467bd"))):
            fig.add_trace(L(actual[:, j], f"{a}", line=dict(color=color)), j + 1, 1)
            fig.add_trace(L(setp[:, j], f"{a} set-point", line=dict(color="#444444", dash="dash")), j + 1, 1)
            fig.add_trace(L(err[:, j], f"{a} error", line=dict(color=color, width=1)), 4, 1)
        figs["attitude"] = fig

    if "plant.throttle" in s:
        rows = ["Thruster commands (throttle)"] + (["Motor currents"] if "plant.motor_current" in s else [])
        fig = _stack(rows, ["-", "A"][: len(rows)])
        thr = s["plant.throttle"].reshape(len(t), -1)
        for j in range(thr.shape[1]):
            fig.add_trace(L(thr[:, j], f"thruster {j + 1}"), 1, 1)
        if "plant.motor_current" in s:
            cur = s["plant.motor_current"].reshape(len(t), -1)
            for j in range(cur.shape[1]):
                fig.add_trace(L(cur[:, j], f"motor {j + 1} current", line=dict(width=1)), 2, 1)
        figs["thrusters"] = fig

    battery = [("plant.battery_voltage", "Battery voltage", "V", 1.0), ("plant.battery_current", "Battery current", "A", 1.0),
               ("plant.battery_soc", "State of charge", "%", 100.0)]
    battery = [b for b in battery if b[0] in s]
    if battery:
        fig = _stack([b[1] for b in battery], [b[2] for b in battery], 200)
        for r, (key, title, unit, scale) in enumerate(battery, start=1):
            fig.add_trace(L(scale * s[key], title.lower()), r, 1)
        figs["battery"] = fig
    return figs


def mission_figures(*, network, result_signals: Mapping[str, Any], time, events: Sequence[Any] = (), route=None,
                    max_points: int = MAX_POINTS) -> dict[str, go.Figure]:
    """Every figure of the report: ``network`` (3D) then the :func:`time_figures`."""
    return {"network": network_figure(network, signals=result_signals, events=events, route=route, max_points=max_points),
            **time_figures(time, result_signals, events=events, max_points=max_points)}


# --------------------------------------------------------------------------- HTML

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0 auto;max-width:1280px;padding:0 18px;color:#222}
h1{margin:18px 0 4px} h2{margin-top:28px;border-bottom:1px solid #ddd;padding-bottom:4px}
table{border-collapse:collapse;margin:8px 0;font-size:14px} th,td{border:1px solid #ddd;padding:4px 8px;text-align:left}
th{background:#f3f5f7} td.num{text-align:right;font-variant-numeric:tabular-nums}
.badge{display:inline-block;padding:3px 10px;border-radius:12px;color:#fff;font-weight:600}
.ok{background:#27ae60}.bad{background:#c0392b}.muted{color:#777;font-size:13px}
#report-status{font-size:13px;color:#777} #report-status.error{color:#c0392b;font-weight:600}
details{margin:8px 0} .plot{margin:6px 0 18px}
.frames{display:flex;flex-wrap:wrap;gap:10px} figure.frame{margin:0;width:320px}
figure.frame img{width:320px;height:240px;background:#000;display:block}
figure.frame figcaption{font-size:12px;color:#555;margin-top:3px}
"""

_STATUS_JS = """
window.__reportErrors = [];
window.addEventListener('error', function (e) { window.__reportErrors.push(String(e.message || e)); });
window.addEventListener('load', function () {
  var el = document.getElementById('report-status');
  var divs = document.querySelectorAll('.plotly-graph-div');
  var done = 0;
  divs.forEach(function (d) { if (d._fullLayout && d.querySelector('.main-svg')) { done += 1; } });
  if (typeof Plotly === 'undefined') { window.__reportErrors.push('plotly.js did not load'); }
  if (window.__reportErrors.length) {
    el.className = 'error';
    el.textContent = 'report errors: ' + window.__reportErrors.join('; ');
  } else {
    el.textContent = done + '/' + divs.length + ' plots rendered';
  }
  el.setAttribute('data-rendered', String(done));
  el.setAttribute('data-plots', String(divs.length));
  el.setAttribute('data-errors', String(window.__reportErrors.length));
});
"""


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]], numeric: Sequence[bool] | None = None, table_id: str = "") -> str:
    numeric = numeric or [False] * len(header)
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td{' class=num' if num else ''}>{html.escape(str(c))}</td>" for c, num in zip(row, numeric)) + "</tr>"
        for row in rows
    )
    return f"<table id='{table_id}'><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def contact_rows(events: Sequence[Any]) -> list[list[str]]:
    """Rows of the contact-event table (one per event, in the order given)."""
    rows = []
    for i, e in enumerate(event_fields(e) for e in events):
        rows.append([
            str(i + 1), f"{e['t_start_s']:.3f}", f"{e['t_end_s']:.3f}", f"{1e3 * e['duration_s']:.1f}",
            ", ".join(f"{x:.3f}" for x in e["location_m"]), str(e.get("pipe") or e.get("node") or "—"),
            "—" if e.get("primitive") is None else str(e["primitive"]),
            f"{1e3 * e['max_penetration_m']:.2f}", f"{e['peak_acceleration_m_s2']:.3g}",
            f"{e['peak_acceleration_physical_m_s2']:.3g}" if "peak_acceleration_physical_m_s2" in e else "—",
        ])
    return rows


def _route_html(route) -> str:
    if route is None:
        return "<p class=muted>no route given</p>"
    parts = []
    out = getattr(route, "nodes_out", None)
    back = getattr(route, "nodes_back", None)
    if out:
        parts.append(f"<b>out:</b> {html.escape(' → '.join(map(str, out)))}")
    if back:
        parts.append(f"<b>back:</b> {html.escape(' → '.join(map(str, back)))}")
    length = getattr(route, "length", None)
    if length is not None:
        parts.append(f"<b>length:</b> {float(length):.2f} m (out and back)")
    turns = getattr(route, "turns", None)
    if turns:
        parts.append("<b>turns:</b> " + html.escape(", ".join(f"{n} {np.degrees(float(a)):.0f}°" for n, a in turns)))
    return "<p>" + "<br>".join(parts) + "</p>"


def _frame_caption(frame: dict) -> str:
    pose = frame["summary"].get("pose", {})
    head = f"t = {frame['t']:.1f} s"
    if pose.get("solver") == "cone–cylinder":
        if pose.get("reliable"):
            return (f"{head} · pipe pose: offset error {pose['offset_error_mm']:.3f} mm, "
                    f"axis error {pose['axis_error_deg']:.3f}°")
        return f"{head} · no confident pose: {pose.get('reason', '')}"
    walls = pose.get("walls", [])
    return f"{head} · {sum(w['reliable'] for w in walls)} of {len(walls)} walls reliable"


def _camera_html(frames: Sequence[dict], rig: str) -> str:
    """The "Camera frames" section: overlay PNGs (base64) with captions, or nothing."""
    if not frames:
        return ""
    cells = "".join(
        f"<figure class=frame><img alt='camera frame at t = {f['t']:.1f} s' src='data:image/png;base64,"
        f"{base64.b64encode(f['png']).decode('ascii')}'><figcaption>{html.escape(_frame_caption(f))}</figcaption></figure>"
        for f in frames)
    return (f"<h2 id='camera'>Camera frames ({html.escape(rig)} rig)</h2>"
            "<p class=muted>Rendered at the vehicle's true pose every few seconds of the run (mauv.perception.render: "
            "ray-cast light on the walls, shot and read noise, blur); the ridge points the perception front end "
            "detected are drawn in their projector's colour, and the caption gives the pose read back from the "
            "frame against the true wall (docs/perception.md). In bends, tees and chambers the pipe solver "
            f"rightly gives no confident pose.</p><div class=frames>{cells}</div>")


def write_mission_report(
    path,
    *,
    network,
    result_signals: Mapping[str, Any],
    time,
    metrics: Mapping[str, Any],
    events: Sequence[Any] = (),
    route=None,
    title: str = "mauv mission",
    max_points: int = MAX_POINTS,
    camera_frames: Sequence[dict] = (),
    camera_rig: str = "",
) -> Path:
    """Write the self-contained HTML mission report to ``path`` and return the path.

    ``result_signals`` and ``time``: the mission log (``SimResult.signals``/``.time`` of one run);
    ``metrics``: :func:`mauv.mission.metrics.mission_metrics` of it; ``events``: the contact events;
    ``route``: the planned route (``nodes_out``, ``nodes_back``, ``length``, ``turns``) or None;
    ``camera_frames``: :func:`mauv.io.perceive_run.frames_along` of the run (overlay PNGs with the
    pose read from each), shown in a "Camera frames" section; ``camera_rig`` names their rig.
    """
    figs = mission_figures(network=network, result_signals=result_signals, time=time, events=events, route=route,
                           max_points=max_points)
    titles = {
        "network": "Network and travelled path (3D)", "clearance": "Wall clearance", "tracking": "Tracking errors",
        "speed": "Speed and progress", "attitude": "Attitude", "thrusters": "Thruster commands", "battery": "Battery",
    }
    plots = []
    for name, fig in figs.items():
        div = pio.to_html(fig, include_plotlyjs=False, full_html=False, config=PLOT_CONFIG, div_id=f"fig-{name}",
                          default_height=f"{fig.layout.height}px")
        plots.append(f"<h2 id='{name}'>{titles.get(name, name)}</h2><div class=plot>{div}</div>")
    success = bool(metrics.get("success"))
    badge = f"<span class='badge {'ok' if success else 'bad'}'>{'mission completed' if success else 'mission NOT completed'}</span>"
    contacts = int(metrics.get("contact_count") or 0)
    cbadge = f"<span class='badge {'ok' if contacts == 0 else 'bad'}'>{contacts} wall contact{'s' if contacts != 1 else ''}</span>"
    sheet = spec_sheet(metrics)
    sheet_html = _table(["Table 3.3 item", "specification", "measured", "unit"],
                        [[r["item"], r["specification"], r["measured"], r["unit"]] for r in sheet],
                        [False, False, True, False], "spec-sheet")
    crow = contact_rows(events)
    contacts_html = _table(["#", "t start (s)", "t end (s)", "duration (ms)", "location NED (m)", "pipe", "primitive",
                            "max penetration (mm)", "peak acceleration (m/s²)", "real wall estimate (m/s²)"], crow,
                           [True, True, True, True, False, False, True, True, True, True], "contact-events") if crow else \
        "<p id='contact-events'>No wall contact in this run.</p>"
    if len(crow) > CONTACT_ROWS_OPEN:
        contacts_html = f"<details><summary>{len(crow)} contact events (click to show the table)</summary>{contacts_html}</details>"
    all_rows = [[k, json.dumps(v) if not isinstance(v, float) else f"{v:.6g}"] for k, v in metrics.items()]
    world = html.escape(f"{getattr(network, 'name', '')}: {getattr(network, 'description', '')}")
    camera_html = _camera_html(camera_frames, camera_rig)
    doc = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<script>{_STATUS_JS}</script>
<style>{_CSS}</style>
<script type="text/javascript">{get_plotlyjs()}</script>
</head><body>
<h1>{html.escape(title)}</h1>
<p>{badge} {cbadge} <span id="report-status">rendering…</span></p>
<p class=muted>world {world} · mauv {html.escape(__version__)} · the figures below are interactive (drag to rotate/zoom, double-click to reset)</p>
<h2 id="spec">Specification sheet (thesis Table 3.3, measured on this run)</h2>
{sheet_html}
<p class=muted>Items 7 and 9–14 of Table 3.3 (seal, geometry, mass, inertia, communication) are properties of the design: see <code>mauv design show</code>. Definitions: docs/mission.md, mauv.mission.metrics.</p>
<h2 id="route">Route</h2>
{_route_html(route)}
{''.join(plots[:1])}
<h2 id="contacts">Contact events</h2>
{contacts_html}
{''.join(plots[1:])}
{camera_html}
<h2 id="metrics">All metrics</h2>
<details><summary>{len(all_rows)} values (units in the names)</summary>{_table(["metric", "value"], all_rows, [False, True], "all-metrics")}</details>
</body></html>
"""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(doc, encoding="utf-8")
    return path
