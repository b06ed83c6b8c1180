"""Mission metrics: the thesis' Table 3.3 specification sheet measured on one logged run.

:func:`mission_metrics` reads the mission log (the ``SimResult`` signals of
``docs/mission.md`` / world contract section G, record times in s) and returns a flat, JSON-able
dict. Units are in the key names (``_s``, ``_m``, ``_mm``, ``_m_s``, ``_deg``, ``_j``, ``_mah``,
``_a``, ``_m_s2``); a figure that cannot be measured on the run (no idle sample, no contact, …) is
``None``. :func:`batch_summary` condenses many runs, :func:`spec_sheet` lays the dict out as the
Table 3.3 rows, :func:`acceptance` applies the issue-5 acceptance thresholds.

Definitions (all on the TRUE state ``plant.*`` against what the guidance asked for):

* **Mission time** (s): from the first record to the first record with ``guidance.done`` = 1, or
  the whole log when the mission never finished (``log_duration_s`` is always the whole log).
* **Distance travelled** (m): path length Σ‖p_{k+1} − p_k‖ of ``plant.position`` (NED). It
  under-estimates ∫‖v‖dt by O(Δt²) per sample of curvature; at the 50 Hz log rate that is far below
  a millimetre per metre for the paths flown here.
* **Speed** (m/s): ‖v‖ with v = ``plant.velocity[:3]`` (body frame; the norm is frame-free), i.e.
  over ground, not through the water. **Maximum speed**: its maximum. **Nominal speed** (Table 3.3
  item 2): its median over the *cruise samples*, where the guidance's commanded speed
  ``speed_limit`` is at least :data:`NOMINAL_FRACTION` × the largest ``speed_limit`` of the same
  leg (``guidance.phase`` 0 out, 1 back: the return may have its own, lower cap, e.g. reverse
  travel). These are the straights, where the guidance is not slowing for a bend, a stop, the end
  or an off-centre/misaligned hull; ``nominal_speed_out_m_s`` / ``nominal_speed_back_m_s`` per
  leg; ``None`` where a leg never moves. ``reference_speed_nominal`` is reported beside it.
* **Travel range** (item 1): the run's distance per state of charge used, extrapolated linearly
  to a full charge, d / (SoC₀ − SoC_end). Stops and turns are included, so it is a mission range.
* **Axial tracking error** (item 4, m): e_a = (p − p_ref) · t_ref with p = ``plant.position``,
  p_ref = ``guidance.reference_position`` and t_ref = ``guidance.reference_tangent``: how far the
  vehicle truly is ahead (+) of the centerline station the guidance believes it is at. On a
  straight this is exactly s_true − ``guidance.progress``; in a bend of radius R it is that
  difference to first order in e_a/R. It is measured this way rather than from ``plant.s``
  because ``plant.s`` is an arc length along one geometry primitive, not along the route.
* **Radial tracking error** (item 5, ⟨±r, ±θ⟩): r = ``plant.radial_offset`` (distance from the
  vehicle origin to the nearest centerline point) and its azimuth θ around the local pipe axis
  t = ``plant.tangent`` oriented along the direction of travel (flipped where it opposes
  ``guidance.reference_tangent``, :func:`travel_tangent`): d = p − ``plant.centerline`` projected on the plane ⟂ t, θ =
  atan2(d·e₂, d·e₁) with e₁ the NED "up" (−z) projected on that plane (the pipe crown, θ = 0) and
  e₂ = t × e₁ (θ = +90° on the right-hand side looking along t, ±180° the invert). Where the
  pipe is within :data:`VERTICAL_PIPE_SIN` (sin of the angle to the vertical) of vertical, e₁ is
  north projected instead. ``radial_bias_mm`` and ``radial_bias_azimuth_deg`` are the length and
  azimuth of the mean offset vector (a systematic offset, e.g. buoyancy), and
  ``radial_error_azimuth_at_max_deg`` the azimuth at the largest offset.
* **Radial error from the reference path** (m): ‖(p − p_ref) − ((p − p_ref)·t_ref) t_ref‖, the
  true origin's distance from the guidance's reference line (``guidance.reference_position``,
  ``guidance.reference_tangent``), an along-track difference left out. It equals the radial
  tracking error above where the reference is the centerline; in the lab's bends the reference
  is the bend line, shifted inward on purpose (``mauv.mission.reference.shift_bends``,
  docs/mission.md), and this figure shows how well that line is tracked, while the one above —
  the acceptance figure — includes the shift.
* **Attitude tracking error** (item 6, per axis): the ZYX Euler angles (roll, pitch, yaw) of
  q_e = q_sp* ⊗ q with q = ``plant.attitude`` and q_sp = ``guidance.attitude_setpoint`` (both
  body→NED, Hamilton, scalar first), sign chosen so that w_e ≥ 0; q_e is the true attitude seen
  from the set-point frame. ``attitude_error_angle_*`` is its rotation angle 2·atan2(‖q_v‖, w).
* **All-run and cruise-only**: every tracking error is given over the whole run and, with
  ``_cruise`` in the key, over the samples where the guidance commands motion,
  |``guidance.surge_setpoint``| > :data:`MOVING_SETPOINT_M_S` (turn-in-place and hovering left out).
* **Energy used** (J): ∫ V·I dt of ``plant.battery_voltage`` · ``plant.battery_current``
  (trapezoid rule). **Charge used** (mAh): the increase of ``plant.battery_charge`` (C) / 3.6.
* **Maximum current** (item 15, A): max of ``plant.battery_current``; ``max_motor_current_a`` the
  largest single ESC/motor current. **Idle current** (item 16, A): median battery current over the
  samples where the vehicle is stopped and hovering: |surge set-point| ≤ :data:`MOVING_SETPOINT_M_S`,
  speed < :data:`IDLE_SPEED_M_S` and body rate ‖ω‖ < :data:`IDLE_RATE_RAD_S` (holding attitude and
  position: hotel load plus the thrust that trims buoyancy), kept only in stretches that last at
  least :data:`IDLE_MIN_S` (the instants at the start and end of a turn in place pass the speed and
  rate tests while the rotors work hard), in the mission and in the optional ``hold`` log (the
  station keeping after the mission, which the runner passes); ``None`` when neither idles.
* **Contacts** (item 8, impact strength): from the events of ``mauv.world.contact.contact_events``
  (``ContactEvent`` objects or dicts with the same fields): their number, the peak acceleration
  (m/s², the largest of the events' simulated peaks of the body origin's inertial acceleration),
  ``contact_peak_acceleration_physical_m_s2`` the same scaled to the real wall stiffness (the
  events' ``peak_acceleration_physical``, where given), the largest penetration and the total time
  in contact. ``contact_logged_samples`` counts the
  records with ``plant.contact`` = 1 as a cross-check.
* **Wall clearance**: the minimum of ``plant.clearance`` (min over the hull spheres) in mm.
* **Success flags**: ``reached_target`` — the guidance entered its return phase
  (``guidance.phase`` ≥ 1) and, when ``target_position`` is given, the true position came within
  ``arrival_tolerance_m`` of it; ``returned`` — phase 2 reached and, when ``home_position`` is
  given, the final true position is within the tolerance of it; ``done`` — ``guidance.done`` = 1
  at the end of the log; ``success`` — all three. With a guidance that confirms its arrival
  (``guidance.searching`` logged, :mod:`mauv.control.guidance` item 4): ``arrival_search_time_s``
  the time spent creeping on past the end point until the estimate was sure of it, and
  ``arrival_confirmed`` whether it was at the end (False: the search ran out).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mauv.core import quaternion as quat

NOMINAL_FRACTION = 0.95
"""A sample is *cruise* for the nominal speed when speed_limit ≥ this × the reference cruise speed."""
MOVING_SETPOINT_M_S = 1e-6
"""|guidance.surge_setpoint| above this counts as commanded motion (cruise-only figures)."""
IDLE_SPEED_M_S = 0.02
IDLE_RATE_RAD_S = 0.05
#: Shortest stretch of idle samples that counts as idling (s).
IDLE_MIN_S = 1.0
VERTICAL_PIPE_SIN = 0.1
"""Below this sin(angle between the pipe axis and the vertical) the azimuth reference is north."""

ACCEPTANCE = {
    "contact_count": ("==", 0),
    "radial_error_rms_mm": ("<=", 5.0),
    "radial_error_max_mm": ("<=", 15.0),
    "attitude_roll_error_rms_deg": ("<=", 2.0),
    "attitude_pitch_error_rms_deg": ("<=", 2.0),
    "attitude_yaw_error_rms_deg": ("<=", 2.0),
}
"""Issue-5 acceptance of the default lab mission (all-run figures): key → (relation, bound)."""

REQUIRED = {
    "plant.position": (3,), "plant.attitude": (4,), "plant.velocity": (6,),
    "plant.battery_voltage": (), "plant.battery_current": (), "plant.battery_charge": (),
    "plant.battery_soc": (), "plant.motor_current": (None,), "plant.clearance": (),
    "plant.contact": (), "plant.radial_offset": (), "plant.centerline": (3,), "plant.tangent": (3,),
    "guidance.attitude_setpoint": (4,), "guidance.surge_setpoint": (), "guidance.speed_limit": (),
    "guidance.reference_position": (3,), "guidance.reference_tangent": (3,), "guidance.phase": (),
    "guidance.done": (),
}
"""Signals :func:`mission_metrics` reads, with their per-record shape (None: any length)."""

_AXES = ("roll", "pitch", "yaw")


def _check(time, signals: Mapping[str, Any]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    t = np.asarray(time, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"mission_metrics: time must be 1-D with at least 2 records, got shape {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("mission_metrics: time must be finite and strictly increasing")
    missing = [name for name in REQUIRED if name not in signals]
    if missing:
        raise ValueError(f"mission_metrics: the log lacks signals {missing} (mission log, docs/mission.md)")
    out = {}
    for name, shape in REQUIRED.items():
        v = np.asarray(signals[name], dtype=float)
        ok = v.ndim == 1 + len(shape) and v.shape[0] == t.size and all(
            want is None or got == want for got, want in zip(v.shape[1:], shape)
        )
        if not ok:
            want = "(" + ", ".join(["T", *("n" if s is None else str(s) for s in shape)]) + ")"
            raise ValueError(f"mission_metrics: signal {name!r} has shape {v.shape}, expected {want} with T = {t.size}")
        if not np.all(np.isfinite(v)):
            k = int(np.argmax(~np.isfinite(v).reshape(t.size, -1).all(axis=1)))
            raise ValueError(f"mission_metrics: signal {name!r} is not finite at t = {t[k]:.6g} s (record {k})")
        out[name] = v
    return t, out


def _rms(x: np.ndarray, mask: np.ndarray | None = None) -> float | None:
    x = x if mask is None else x[mask]
    return float(np.sqrt(np.mean(x * x))) if x.size else None


def _amax(x: np.ndarray, mask: np.ndarray | None = None) -> float | None:
    x = x if mask is None else x[mask]
    return float(np.max(np.abs(x))) if x.size else None


def _scale(value: float | None, factor: float) -> float | None:
    return None if value is None else value * factor


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def cross_section_frame(tangent) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth axes (e₁, e₂) ⟂ the pipe axis (NED, unit): e₁ the crown ("up", −z, or north for a
    near-vertical pipe) projected ⟂ t, e₂ = t × e₁ (θ = +90°). ``tangent`` (..., 3)."""
    t = _unit(np.asarray(tangent, dtype=float))
    up = np.broadcast_to([0.0, 0.0, -1.0], t.shape)
    north = np.broadcast_to([1.0, 0.0, 0.0], t.shape)
    e_up = up - np.sum(up * t, -1, keepdims=True) * t
    e_north = north - np.sum(north * t, -1, keepdims=True) * t
    vertical = np.linalg.norm(e_up, axis=-1, keepdims=True) < VERTICAL_PIPE_SIN
    e1 = _unit(np.where(vertical, e_north, e_up))
    return e1, np.cross(t, e1)


def travel_tangent(tangent, reference_tangent) -> np.ndarray:
    """``tangent`` (..., 3) turned to point along the route's direction of travel: the wall
    primitive's +s direction (``plant.tangent``) flipped where it opposes the guidance's
    reference tangent (a primitive traversed backwards)."""
    t = np.asarray(tangent, float)
    sign = np.where(np.sum(t * np.asarray(reference_tangent, float), -1, keepdims=True) < 0, -1.0, 1.0)
    return sign * t


def offset_azimuth(position, centerline, tangent) -> tuple[np.ndarray, np.ndarray]:
    """Offset of ``position`` from ``centerline`` in the cross-section frame: (a₁, a₂) components
    (m) on (e₁, e₂) of :func:`cross_section_frame`; the azimuth is atan2(a₂, a₁)."""
    d = np.asarray(position, float) - np.asarray(centerline, float)
    e1, e2 = cross_section_frame(tangent)
    return np.sum(d * e1, -1), np.sum(d * e2, -1)


def attitude_error_euler(attitude, setpoint) -> np.ndarray:
    """(euler, q_e): q_e = q_sp* ⊗ q with w_e ≥ 0 (..., 4) and its ZYX Euler angles (rad, (..., 3)
    roll, pitch, yaw)."""
    q_e = quat.multiply(quat.conjugate(np.asarray(setpoint, float)), np.asarray(attitude, float))
    q_e = np.where(q_e[..., :1] < 0, -q_e, q_e)
    return np.asarray(quat.to_euler(quat.normalize(q_e))), q_e


def _event_value(event: Any, *names: str) -> Any:
    for name in names:
        if isinstance(event, Mapping) and name in event:
            return event[name]
        if hasattr(event, name):
            return getattr(event, name)
    raise ValueError(f"contact event {event!r} has none of the fields {names}")


def event_fields(event: Any) -> dict[str, Any]:
    """The fields of one contact event (dict or object) that metrics and reports use."""
    t0 = float(_event_value(event, "t_start", "t_start_s"))
    t1 = float(_event_value(event, "t_end", "t_end_s"))
    out = {
        "t_start_s": t0,
        "t_end_s": t1,
        "duration_s": t1 - t0,
        "location_m": [float(x) for x in np.asarray(_event_value(event, "location", "location_m", "location_ned"), float).reshape(3)],
        "max_penetration_m": float(_event_value(event, "max_penetration", "max_penetration_m", "penetration")),
        "peak_acceleration_m_s2": float(_event_value(event, "peak_acceleration", "peak_acceleration_m_s2")),
    }
    for key in ("pipe", "primitive", "node", "peak_acceleration_physical", "merged"):
        try:
            value = _event_value(event, key)
        except ValueError:
            continue
        if key in ("primitive", "merged") and value is not None:
            value = int(value)
        if key == "peak_acceleration_physical":
            key, value = "peak_acceleration_physical_m_s2", float(value)
        out[key] = value
    return out


def _idle_samples(t, s) -> np.ndarray:
    """Samples of stretches ≥ :data:`IDLE_MIN_S` long where the vehicle is stopped and hovering
    (module docstring, item 16)."""
    nu = s["plant.velocity"]
    idle = ((np.abs(s["guidance.surge_setpoint"]) <= MOVING_SETPOINT_M_S) & (np.linalg.norm(nu[:, :3], axis=1) < IDLE_SPEED_M_S)
            & (np.linalg.norm(nu[:, 3:], axis=1) < IDLE_RATE_RAD_S))
    if not idle.any():
        return idle
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    edges = np.diff(np.concatenate([[0], idle.astype(np.int8), [0]]))
    kept = np.zeros_like(idle)
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        if t[b - 1] - t[a] + dt >= IDLE_MIN_S - 1e-9:
            kept[a:b] = True
    return kept


def mission_metrics(
    time,
    signals: Mapping[str, Any],
    *,
    route_length: float,
    reference_speed_nominal: float,
    events: Sequence[Any] = (),
    target_position=None,
    home_position=None,
    arrival_tolerance_m: float = 0.05,
    hold=None,
) -> dict[str, Any]:
    """Table 3.3 specification sheet of one mission run (definitions in the module docstring).

    ``time`` (T,) s and ``signals`` (each (T, …)) of a single, non-diverged run (use
    ``SimResult.truncated()``/``member(i)``); ``route_length`` m of the planned out-and-back
    route; ``reference_speed_nominal`` the reference's cruise speed (m/s); ``events`` the contact
    events; ``hold`` an optional ``(time, signals)`` of the station keeping after the mission (the
    idle current only). Returns a flat dict of Python floats, ints, bools and ``None``.
    """
    if not (np.isfinite(route_length) and route_length > 0):
        raise ValueError(f"mission_metrics: route_length must be > 0 m, got {route_length!r}")
    if not (np.isfinite(reference_speed_nominal) and reference_speed_nominal > 0):
        raise ValueError(f"mission_metrics: reference_speed_nominal must be > 0 m/s, got {reference_speed_nominal!r}")
    t, s = _check(time, signals)
    p = s["plant.position"]
    nu = s["plant.velocity"]
    speed = np.linalg.norm(nu[:, :3], axis=1)
    rate = np.linalg.norm(nu[:, 3:], axis=1)
    surge_sp = s["guidance.surge_setpoint"]
    phase = s["guidance.phase"]
    moving = np.abs(surge_sp) > MOVING_SETPOINT_M_S
    limit = s["guidance.speed_limit"]
    leg = np.rint(phase).astype(int)
    legs = {name: (leg == k) & (limit > MOVING_SETPOINT_M_S) for k, name in ((0, "out"), (1, "back"))}
    cruise = np.zeros(t.size, bool)
    for mask in legs.values():
        if mask.any():
            cruise |= mask & (limit >= NOMINAL_FRACTION * np.max(limit[mask]))
    idle = _idle_samples(t, s)
    done_flag = s["guidance.done"] > 0.5

    m: dict[str, Any] = {"records": int(t.size), "log_duration_s": float(t[-1] - t[0])}
    m["mission_time_s"] = float(t[int(np.argmax(done_flag))] - t[0]) if done_flag.any() else m["log_duration_s"]
    m["route_length_m"] = float(route_length)
    distance = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    m["distance_travelled_m"] = distance
    m["distance_over_route"] = distance / float(route_length)
    d_soc = float(s["plant.battery_soc"][0] - s["plant.battery_soc"][-1])
    m["travel_range_estimate_m"] = distance / d_soc if d_soc > 1e-12 else None

    m["reference_speed_nominal_m_s"] = float(reference_speed_nominal)
    m["nominal_speed_m_s"] = float(np.median(speed[cruise])) if cruise.any() else None
    for name, mask in legs.items():
        m[f"nominal_speed_{name}_m_s"] = float(np.median(speed[cruise & mask])) if (cruise & mask).any() else None
    m["max_speed_m_s"] = float(np.max(speed))
    m["cruise_time_fraction"] = float(np.mean(cruise))

    # axial (along-track) error: true position against the guidance's reference station
    t_ref = _unit(s["guidance.reference_tangent"])
    axial = np.sum((p - s["guidance.reference_position"]) * t_ref, axis=1)
    radial = s["plant.radial_offset"]
    d_ref = p - s["guidance.reference_position"]
    path = np.linalg.norm(d_ref - np.sum(d_ref * t_ref, axis=1)[:, None] * t_ref, axis=1)
    a1, a2 = offset_azimuth(p, s["plant.centerline"], travel_tangent(s["plant.tangent"], t_ref))
    for suffix, mask in (("", None), ("_cruise", moving)):
        m[f"axial_error_rms{suffix}_mm"] = _scale(_rms(axial, mask), 1e3)
        m[f"axial_error_max{suffix}_mm"] = _scale(_amax(axial, mask), 1e3)
        m[f"radial_error_rms{suffix}_mm"] = _scale(_rms(radial, mask), 1e3)
        m[f"radial_error_max{suffix}_mm"] = _scale(_amax(radial, mask), 1e3)
        m[f"radial_path_error_rms{suffix}_mm"] = _scale(_rms(path, mask), 1e3)
        m[f"radial_path_error_max{suffix}_mm"] = _scale(_amax(path, mask), 1e3)
    m["axial_error_mean_mm"] = float(np.mean(axial)) * 1e3
    k = int(np.argmax(radial))
    m["radial_error_azimuth_at_max_deg"] = float(np.degrees(np.arctan2(a2[k], a1[k])))
    b1, b2 = float(np.mean(a1)), float(np.mean(a2))
    m["radial_bias_mm"] = math.hypot(b1, b2) * 1e3
    m["radial_bias_azimuth_deg"] = math.degrees(math.atan2(b2, b1))

    euler, q_e = attitude_error_euler(s["plant.attitude"], s["guidance.attitude_setpoint"])
    angle = 2.0 * np.arctan2(np.linalg.norm(q_e[:, 1:], axis=1), q_e[:, 0])
    euler_deg = np.degrees(euler)
    for suffix, mask in (("", None), ("_cruise", moving)):
        for j, axis in enumerate(_AXES):
            m[f"attitude_{axis}_error_rms{suffix}_deg"] = _rms(euler_deg[:, j], mask)
            m[f"attitude_{axis}_error_max{suffix}_deg"] = _amax(euler_deg[:, j], mask)
        m[f"attitude_error_angle_rms{suffix}_deg"] = _scale(_rms(angle, mask), 180.0 / math.pi)
        m[f"attitude_error_angle_max{suffix}_deg"] = _scale(_amax(angle, mask), 180.0 / math.pi)

    power = s["plant.battery_voltage"] * s["plant.battery_current"]
    m["energy_used_j"] = float(np.trapezoid(power, t))
    m["charge_used_mah"] = float(s["plant.battery_charge"][-1] - s["plant.battery_charge"][0]) / 3.6
    m["max_current_a"] = float(np.max(s["plant.battery_current"]))
    m["max_motor_current_a"] = float(np.max(np.abs(s["plant.motor_current"])))
    idle_current = [s["plant.battery_current"][idle]]
    m["idle_time_s"] = float(np.sum(np.diff(t)[idle[:-1]]))
    if hold is not None and len(hold[0]) > 1:
        t_h, s_h = np.asarray(hold[0], float), {k: np.asarray(v) for k, v in hold[1].items()}
        idle_h = _idle_samples(t_h, s_h)
        idle_current.append(s_h["plant.battery_current"][idle_h])
        m["idle_time_s"] += float(np.sum(np.diff(t_h)[idle_h[:-1]]))
    idle_current = np.concatenate(idle_current)
    m["idle_current_a"] = float(np.median(idle_current)) if idle_current.size else None
    m["min_battery_voltage_v"] = float(np.min(s["plant.battery_voltage"]))

    ev = [event_fields(e) for e in events]
    m["contact_count"] = len(ev)
    m["contact_peak_acceleration_m_s2"] = max((e["peak_acceleration_m_s2"] for e in ev), default=None)
    phys = [e["peak_acceleration_physical_m_s2"] for e in ev if "peak_acceleration_physical_m_s2" in e]
    m["contact_peak_acceleration_physical_m_s2"] = max(phys) if phys else None
    m["contact_max_penetration_mm"] = _scale(max((e["max_penetration_m"] for e in ev), default=None), 1e3)
    m["contact_time_s"] = float(sum(e["duration_s"] for e in ev))
    m["contact_logged_samples"] = int(np.sum(s["plant.contact"] > 0.5))
    clearance = s["plant.clearance"]
    m["min_wall_clearance_mm"] = float(np.min(clearance)) * 1e3
    m["min_wall_clearance_time_s"] = float(t[int(np.argmin(clearance))])

    reached = bool(np.any(phase >= 0.5))
    if target_position is not None:
        gap = np.linalg.norm(p - np.asarray(target_position, float).reshape(1, 3), axis=1)
        m["target_miss_distance_m"] = float(np.min(gap))
        reached = reached and m["target_miss_distance_m"] <= arrival_tolerance_m
    returned = bool(np.any(phase >= 1.5))
    if home_position is not None:
        m["home_miss_distance_m"] = float(np.linalg.norm(p[-1] - np.asarray(home_position, float).reshape(3)))
        returned = returned and m["home_miss_distance_m"] <= arrival_tolerance_m
    m["target_time_s"] = float(t[int(np.argmax(phase >= 0.5))] - t[0]) if np.any(phase >= 0.5) else None
    m["reached_target"] = reached
    m["returned"] = returned
    m["done"] = bool(done_flag[-1])
    if "guidance.searching" in signals:  # a guidance that confirms its arrival (mauv.control.guidance item 4)
        searching = np.asarray(signals["guidance.searching"], float) > 0.5
        m["arrival_search_time_s"] = float(np.sum(np.diff(t)[searching[:-1]]))
        m["arrival_confirmed"] = bool(np.asarray(signals["guidance.arrival_confirmed"], float)[-1] > 0.5)
    m["success"] = bool(reached and returned and m["done"])
    return m


def acceptance(metrics: Mapping[str, Any], bounds: Mapping[str, tuple[str, float]] = ACCEPTANCE) -> dict[str, Any]:
    """Check ``metrics`` against ``bounds`` (default :data:`ACCEPTANCE`): per key the value, the
    bound and ``passed``; ``passed`` overall also needs ``success``. A ``None`` value fails."""
    ops = {"==": lambda a, b: a == b, "<=": lambda a, b: a <= b, ">=": lambda a, b: a >= b}
    checks = {}
    for key, (op, bound) in bounds.items():
        value = metrics.get(key)
        checks[key] = {"value": value, "bound": f"{op} {bound}", "passed": value is not None and bool(ops[op](value, bound))}
    return {"checks": checks, "passed": bool(metrics.get("success")) and all(c["passed"] for c in checks.values())}


def batch_summary(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Spread of the metrics of many runs (``mauv mission --batch``).

    Returns ``runs`` (count), ``success_rate`` (fraction with ``success``), ``no_contact_rate``
    (fraction with ``contact_count`` = 0), ``rates`` (fraction true of every boolean metric) and
    ``metrics``: for every numeric metric its ``min``, ``median``, ``p95`` (linear-interpolated
    95th percentile), ``max``, ``mean`` and ``count`` over the runs where it is defined (None and
    non-finite values are left out; a metric defined in no run has ``count`` 0 and None figures).
    """
    runs = list(runs)
    if not runs:
        raise ValueError("batch_summary: no runs")
    keys: list[str] = []
    for r in runs:
        keys += [k for k in r if k not in keys]
    rates, stats = {}, {}
    for key in keys:
        values = [r.get(key) for r in runs]
        present = [v for v in values if v is not None]
        if present and all(isinstance(v, (bool, np.bool_)) for v in present):
            rates[key] = float(np.mean([bool(v) for v in present]))
            continue
        if not all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_)) for v in present):
            continue
        x = np.asarray([float(v) for v in present], float)
        x = x[np.isfinite(x)]
        if x.size:
            stats[key] = {"min": float(x.min()), "median": float(np.median(x)), "p95": float(np.percentile(x, 95)),
                          "max": float(x.max()), "mean": float(x.mean()), "count": int(x.size)}
        else:
            stats[key] = {"min": None, "median": None, "p95": None, "max": None, "mean": None, "count": 0}
    return {
        "runs": len(runs),
        "success_rate": float(np.mean([bool(r.get("success")) for r in runs])),
        "no_contact_rate": float(np.mean([r.get("contact_count") == 0 for r in runs])),
        "rates": rates,
        "metrics": stats,
    }


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if abs(value) < 1e-9:
        return "0"
    return f"{value:.{digits}g}" if abs(value) < 10 ** digits else f"{value:.0f}"


def spec_sheet(metrics: Mapping[str, Any]) -> list[dict[str, str]]:
    """Rows of the Table 3.3 specification sheet measured on a run: ``item`` (Table 3.3 number or
    "—" for mission figures), ``specification``, ``measured`` (text) and ``unit``. Items 7 and 9–14
    are properties of the design (``mauv design show``), not of a run, and are not listed."""
    g = metrics.get
    axes = "/".join(_AXES)

    def triple(kind: str, suffix: str = "") -> str:
        return " / ".join(_fmt(g(f"attitude_{a}_error_{kind}{suffix}_deg")) for a in _AXES)

    rows = [
        ("1", "Travel range (extrapolated to a full charge)", _fmt(g("travel_range_estimate_m")), "m"),
        ("—", "Distance travelled / planned route", f"{_fmt(g('distance_travelled_m'))} / {_fmt(g('route_length_m'))}", "m"),
        ("—", "Mission time", _fmt(g("mission_time_s")), "s"),
        ("2", "Nominal travel speed, median while cruising (out / back; reference)", f"{_fmt(g('nominal_speed_m_s'))} ({_fmt(g('nominal_speed_out_m_s'))} / {_fmt(g('nominal_speed_back_m_s'))}; {_fmt(g('reference_speed_nominal_m_s'))})", "m/s"),
        ("3", "Maximum speed", _fmt(g("max_speed_m_s")), "m/s"),
        ("4", "Axial positional tracking error, RMS / max (cruise)", f"{_fmt(g('axial_error_rms_mm'))} / {_fmt(g('axial_error_max_mm'))} ({_fmt(g('axial_error_rms_cruise_mm'))} / {_fmt(g('axial_error_max_cruise_mm'))})", "± mm"),
        ("5", "Radial positional tracking error ±r, RMS / max (cruise)", f"{_fmt(g('radial_error_rms_mm'))} / {_fmt(g('radial_error_max_mm'))} ({_fmt(g('radial_error_rms_cruise_mm'))} / {_fmt(g('radial_error_max_cruise_mm'))})", "± mm"),
        ("5", "Radial error from the reference path (bend line in bends), RMS / max (cruise)", f"{_fmt(g('radial_path_error_rms_mm'))} / {_fmt(g('radial_path_error_max_mm'))} ({_fmt(g('radial_path_error_rms_cruise_mm'))} / {_fmt(g('radial_path_error_max_cruise_mm'))})", "± mm"),
        ("5", "Radial error ±θ: azimuth at max; mean offset and its azimuth", f"{_fmt(g('radial_error_azimuth_at_max_deg'))}°; {_fmt(g('radial_bias_mm'))} mm at {_fmt(g('radial_bias_azimuth_deg'))}°", "deg (0 crown, 90 right)"),
        ("6", f"Attitude tracking error RMS ({axes})", triple("rms"), "± deg"),
        ("6", f"Attitude tracking error max ({axes})", triple("max"), "± deg"),
        ("6", f"Attitude tracking error RMS, cruise only ({axes})", triple("rms", "_cruise"), "± deg"),
        ("6", f"Attitude tracking error max, cruise only ({axes})", triple("max", "_cruise"), "± deg"),
        ("8", "Impact: wall contacts; peak acceleration simulated (real wall estimate)", f"{_fmt(g('contact_count'))}; {_fmt(g('contact_peak_acceleration_m_s2'))} ({_fmt(g('contact_peak_acceleration_physical_m_s2'))})", "—; m/s²"),
        ("—", "Minimum wall clearance", _fmt(g("min_wall_clearance_mm")), "mm"),
        ("—", "Energy used / charge used", f"{_fmt(g('energy_used_j'))} / {_fmt(g('charge_used_mah'))}", "J / mAh"),
        ("15", "Maximum current draw (battery; single motor)", f"{_fmt(g('max_current_a'))}; {_fmt(g('max_motor_current_a'))}", "A"),
        ("16", "Idle current draw (stopped, hovering)", _fmt(g("idle_current_a")), "A"),
        ("—", "Reached target / returned / done", f"{_fmt(g('reached_target'))} / {_fmt(g('returned'))} / {_fmt(g('done'))}", "—"),
    ]
    return [{"item": i, "specification": sp, "measured": v, "unit": u} for i, sp, v, u in rows]
