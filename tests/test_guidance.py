"""Pipe guidance (mauv.control.guidance): LOS geometry, slow-down, stops, monotone progress, closed loop.

Independent truths: the analytic line-of-sight angle atan(e/Δ) on a straight line (references built
by hand here, not by mauv.mission.reference), the stated slow-down law, and a closed loop with a
kinematic vehicle written in this file (first-order surge and attitude lags, position integrated
from the body-x velocity) whose true hull clearance is measured with the world's own wall query.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mauv  # noqa: F401  (float64)
from mauv.control.guidance import GuidanceBlock, guidance_params, level_attitude, quaternion_from_axes
from mauv.core import quaternion as quat
from mauv.core.block import Block
from mauv.core.pytree import pytree_dataclass, replace
from mauv.mission import planner as pl
from mauv.mission.reference import Reference, start_pose
from mauv.sim.runner import simulate, simulate_batch
from mauv.sim.system import System
from mauv.world.geometry import query
from mauv.world.network import load_world

EX = np.array([1.0, 0.0, 0.0])
BLOCK = GuidanceBlock("guidance", window=64)


def _reference(points, tangents, heading, speed, stop, leg, radius=0.08, pad=0):
    points, tangents = np.asarray(points, float), np.asarray(tangents, float)
    n = len(points)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    stop = np.asarray(stop, float)
    nxt = np.empty(n, np.int32)
    j = n - 1
    for i in range(n - 1, -1, -1):
        j = i if stop[i] else j
        nxt[i] = j

    def padded(a, value=None):
        a = np.asarray(a)
        tail = np.repeat(a[-1:], pad, 0) if value is None else np.full((pad,) + a.shape[1:], value, a.dtype)
        return np.concatenate([a, tail])

    return Reference(s=padded(s), position=padded(points), tangent=padded(tangents),
                     heading_sign=padded(np.asarray(heading, float)), speed=padded(np.asarray(speed, float), 0.0),
                     radius=padded(np.full(n, radius)), stop=padded(stop, 1.0), leg=padded(np.asarray(leg, float)),
                     curvature=padded(np.zeros(n)), next_stop=np.concatenate([nxt, n + np.arange(pad, dtype=np.int32)]),
                     n=np.asarray(n, np.int32), target_index=np.asarray(int(np.argmax(stop > 0)), np.int32),
                     cruise_speed=np.asarray(0.3))


def _out_and_back(length=2.0, spacing=0.01, v=0.3):
    """North along x from 0 to ``length`` and back in reverse (stop at the target and at the end)."""
    m = int(round(length / spacing)) + 1
    x = np.linspace(0.0, length, m)
    out = np.stack([x, np.zeros(m), np.zeros(m)], 1)
    pts = np.concatenate([out, out[::-1]])
    tans = np.concatenate([np.tile(EX, (m, 1)), np.tile(-EX, (m, 1))])
    stop = np.zeros(2 * m)
    stop[m - 1] = stop[-1] = 1
    speed = np.full(2 * m, v)
    speed[stop > 0] = 0
    return _reference(pts, tans, np.r_[np.ones(m), -np.ones(m)], speed, stop, np.r_[np.zeros(m), np.ones(m)]), m


def _params(ref, **kw):
    base = dict(hull_radius=0.06, lookahead=0.2, integral_gain=0.0, attitude_lead=0.0, speed_lead=0.0,
                los_filter=0.0, slowdown_filter=0.0)
    base.update(kw)
    return guidance_params(ref, **base)


@pytest.fixture(scope="module")
def step_fn():
    return jax.jit(lambda p, s, pos, q, vel: BLOCK.step(p, s, {"position": pos, "attitude": q, "velocity": vel}, 0.0))


def _heading_q(x):
    q, _ = level_attitude(jnp.asarray(x, float), jnp.asarray([0.0, 1.0, 0.0]))
    return q


# ------------------------------------------------------------------------------ LOS geometry


@pytest.mark.parametrize("offset", [(0.0, 0.01, 0.0), (0.0, -0.02, 0.0), (0.0, 0.0, 0.015), (0.0, 0.012, -0.009)])
def test_los_direction_equals_analytic_angle(step_fn, offset):
    ref, m = _out_and_back()
    params = _params(ref)
    state = BLOCK.init(params, None)
    e = np.asarray(offset)
    p = np.array([0.5, 0.0, 0.0]) + e
    state, out = step_fn(params, state, p, _heading_q(EX), jnp.array([0.2, 0.0, 0.0]))
    x_d = np.asarray(quat.rotate(out["attitude_setpoint"], jnp.asarray(EX)))
    expected = np.array([0.2, -e[1], -e[2]]) / math.hypot(0.2, math.hypot(e[1], e[2]))
    assert np.allclose(x_d, expected, atol=1e-12)
    roll, pitch, yaw = np.asarray(quat.to_euler(out["attitude_setpoint"]))
    assert roll == pytest.approx(0.0, abs=1e-12)
    assert yaw == pytest.approx(math.atan2(-e[1], 0.2), abs=1e-12)  # ZYX: atan2(x_E, x_N)
    assert pitch == pytest.approx(math.asin(e[2] / math.hypot(0.2, math.hypot(e[1], e[2]))), abs=1e-12)
    assert np.allclose(out["cross_track"], [0.0, e[1], e[2]], atol=1e-12)
    assert float(out["progress"]) == pytest.approx(0.5, abs=1e-12)
    assert float(out["surge_setpoint"]) > 0


@pytest.mark.parametrize("heading", [1.0, -1.0])
def test_rate_feedforward_is_speed_over_bend_radius(step_fn, heading):
    """On a horizontal arc of radius R travelled at v, the set-point turns at v/R about the bend's
    normal (NED down for a right turn seen from above), for forward and reverse travel alike."""
    R, v = 0.24, 0.05
    phi = np.linspace(0.0, np.pi / 2, 400)
    pts = np.stack([R * np.sin(phi), R * (1 - np.cos(phi)), np.zeros_like(phi)], 1)  # north then east
    tans = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], 1)
    stop = np.zeros(len(phi))
    stop[-1] = 1
    ref = _reference(pts, tans, np.full(len(phi), heading), np.full(len(phi), v), stop, np.zeros(len(phi)))
    params = _params(ref, rate_feedforward=1.0, min_speed_factor=1.0)
    i = 150
    state = replace(BLOCK.init(params, None), k=jnp.asarray(i - 5, jnp.int32))  # progress already there
    x_body = heading * tans[i]
    q = _heading_q(x_body)
    _, out = step_fn(params, state, pts[i], q, jnp.array([heading * v, 0.0, 0.0]))
    omega_ned = np.asarray(quat.rotate(q, out["rate_feedforward"]))
    speed = abs(float(out["surge_setpoint"]))
    np.testing.assert_allclose(omega_ned, [0.0, 0.0, speed / R], rtol=2e-3, atol=1e-9)
    assert speed == pytest.approx(v, rel=1e-6)
    # off by default
    _, out0 = step_fn(_params(ref, min_speed_factor=1.0), state, pts[i], q, jnp.array([heading * v, 0.0, 0.0]))
    assert np.all(np.asarray(out0["rate_feedforward"]) == 0.0)


def test_roll_about_a_vertical_pipe_is_fed_forward(step_fn):
    """Down a vertical pipe whose roll axis turns about the vertical at k rad/m (the reference's
    ``roll_axis``), travelled at v, the set-point rolls at v·k about the body x (= the vertical);
    the set-point's y is that axis. The bend gain (``rate_feedforward``) is off: this is the
    set-point's own rate."""
    k, v = 1.2, 0.08
    z = np.linspace(0.0, 1.0, 201)
    pts = np.stack([np.zeros_like(z), np.zeros_like(z), z], 1)
    tans = np.tile([0.0, 0.0, 1.0], (len(z), 1))
    stop = np.zeros(len(z))
    stop[-1] = 1
    ref = _reference(pts, tans, np.ones(len(z)), np.full(len(z), v), stop, np.zeros(len(z)))
    ref = replace(ref, roll_axis=np.stack([np.cos(k * z), np.sin(k * z), np.zeros_like(z)], 1))
    params = _params(ref, min_speed_factor=1.0)
    i = 100
    state = replace(BLOCK.init(params, None), k=jnp.asarray(i - 5, jnp.int32))
    y_i = np.array([math.cos(k * z[i]), math.sin(k * z[i]), 0.0])
    q = quaternion_from_axes(jnp.asarray(tans[i]), jnp.asarray(y_i), jnp.cross(jnp.asarray(tans[i]), jnp.asarray(y_i)))
    _, out = step_fn(params, state, pts[i], q, jnp.array([v, 0.0, 0.0]))
    np.testing.assert_allclose(quat.rotate(out["attitude_setpoint"], jnp.asarray([0.0, 1.0, 0.0])), y_i, atol=1e-9)
    np.testing.assert_allclose(out["rate_feedforward"], [v * k, 0.0, 0.0], rtol=1e-3, atol=1e-9)


def test_cross_track_clamped_to_the_clearance_and_wild_estimates_ignored(step_fn):
    ref, _ = _out_and_back()
    params = _params(ref)
    state = BLOCK.init(params, None)
    # 50 mm east is beyond the 20 mm centred clearance: steer as for 20 mm
    _, out = step_fn(params, state, np.array([0.5, 0.05, 0.0]), _heading_q(EX), jnp.array([0.2, 0.0, 0.0]))
    assert float(quat.to_euler(out["attitude_setpoint"])[2]) == pytest.approx(-math.atan(0.02 / 0.2), abs=1e-12)
    # an estimate 1 m off the pipe (no fix yet): progress held, no surge, heading along the tangent
    s1, out = step_fn(params, state, np.array([0.5, 0.0, 1.0]), _heading_q(EX), jnp.array([0.0, 0.0, 0.0]))
    assert float(out["progress"]) == 0.0 and float(out["surge_setpoint"]) == 0.0
    assert np.allclose(quat.rotate(out["attitude_setpoint"], jnp.asarray(EX)), EX, atol=1e-12)
    assert int(s1.k) == 0


def test_cross_track_damping_steers_on_the_lateral_velocity(step_fn):
    # on the centerline, drifting east at 1 cm/s: with T_d = 0.5 s the LOS sees e + T_d ė = 5 mm east
    ref, _ = _out_and_back()
    params = _params(ref, cross_track_damping=0.5)
    state = BLOCK.init(params, None)
    _, out = step_fn(params, state, np.array([0.5, 0.0, 0.0]), _heading_q(EX), jnp.array([0.2, 0.01, 0.0]))
    assert float(quat.to_euler(out["attitude_setpoint"])[2]) == pytest.approx(-math.atan(0.005 / 0.2), abs=1e-12)


def test_quaternion_from_axes_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        r = np.asarray(quat.rotation_matrix(q))
        q2 = np.asarray(quaternion_from_axes(jnp.asarray(r[:, 0]), jnp.asarray(r[:, 1]), jnp.asarray(r[:, 2])))
        assert np.allclose(q2 * np.sign(q2[0]), q * np.sign(q[0]), atol=1e-12)


def test_level_attitude_vertical_pipe_keeps_roll_defined():
    # going from north to straight down (a vertical drop): y stays east (parallel transport)
    y = jnp.asarray([0.0, 1.0, 0.0])
    for pitch in np.radians(np.linspace(0, -90, 31)):
        x = jnp.asarray([math.cos(pitch), 0.0, -math.sin(pitch)])
        q, y = level_attitude(x, y)
        assert np.allclose(quat.rotate(q, jnp.asarray(EX)), x, atol=1e-12)
        assert np.allclose(y, [0.0, 1.0, 0.0], atol=1e-12)


# ------------------------------------------------------------------------------ speed law


@pytest.mark.parametrize("r", [0.0, 0.005, 0.01, 0.019, 0.03])
def test_speed_slows_down_off_centre(step_fn, r):
    ref, _ = _out_and_back()
    params = _params(ref, min_speed_factor=0.2)
    state = BLOCK.init(params, None)
    p = np.array([1.0, r, 0.0])
    _, first = step_fn(params, state, p, _heading_q(EX), jnp.array([0.3, 0.0, 0.0]))
    # now aligned with the LOS direction: the only slow-down left is the radial one
    _, out = step_fn(params, state, p, first["attitude_setpoint"], jnp.array([0.3, 0.0, 0.0]))
    clearance = 0.08 - 0.06
    expected = 0.3 * (0.2 + 0.8 * max(0.0, 1.0 - (r / clearance) ** 2))
    assert float(out["speed_limit"]) == pytest.approx(expected, rel=1e-9)
    assert float(out["surge_setpoint"]) == pytest.approx(expected, rel=1e-9)


def test_slowdown_filter_is_a_first_order_lag(step_fn):
    # constant 10 mm offset, τ = 0.5 s at h = 0.02 s: e_k = e (1 − (1 − α)^k), α = h/(τ + h)
    ref, _ = _out_and_back()
    params = _params(ref, slowdown_filter=0.5, min_speed_factor=0.2)
    state = BLOCK.init(params, None)
    alpha = 0.02 / 0.52
    p = np.array([0.3, 0.01, 0.0])
    _, first = step_fn(params, state, p, _heading_q(EX), jnp.array([0.3, 0.0, 0.0]))
    for k in range(1, 41):
        state, out = step_fn(params, state, p, first["attitude_setpoint"], jnp.array([0.3, 0.0, 0.0]))
        e_k = 0.01 * (1 - (1 - alpha) ** k)
        assert np.allclose(state.e_slow, [0.0, e_k, 0.0], atol=1e-15)
        v_ref = float(np.interp(float(out["progress"]), ref.s, ref.speed))
        assert float(out["speed_limit"]) == pytest.approx(v_ref * (0.2 + 0.8 * (1 - (e_k / 0.02) ** 2)), rel=1e-9)


def test_speed_slows_down_when_misaligned(step_fn):
    ref, _ = _out_and_back()
    params = _params(ref, min_speed_factor=0.2)
    state = BLOCK.init(params, None)
    for deg, factor in ((0.0, 1.0), (15.0, 0.2 + 0.8 * 0.75), (40.0, 0.2)):
        q = quat.from_euler(0.0, 0.0, math.radians(deg))
        _, out = step_fn(params, state, np.array([1.0, 0.0, 0.0]), q, jnp.array([0.3, 0.0, 0.0]))
        assert float(out["speed_limit"]) == pytest.approx(0.3 * factor, rel=1e-9)


# --------------------------------------------------------------- stops, legs, monotone progress


def test_progress_monotone_and_never_jumps_legs(step_fn):
    ref, m = _out_and_back(length=2.0)
    params = _params(ref)
    state = BLOCK.init(params, None)
    rng = np.random.default_rng(1)
    s_target = 2.0
    progress, phases = [], []

    q_north = _heading_q(EX)

    def feed(p, u):
        nonlocal state
        state, out = step_fn(params, state, np.asarray(p, float), q_north, np.array([u, 0.0, 0.0]))
        progress.append(float(out["progress"]))
        phases.append(float(out["phase"]))
        return out

    # outbound with noise (±2 cm along, ±1.5 cm across), overshooting the target while still moving
    for x in np.linspace(0.0, 2.3, 120):
        feed([x + rng.uniform(-0.02, 0.02), rng.uniform(-0.015, 0.015), rng.uniform(-0.015, 0.015)], 0.2)
    assert max(progress) <= s_target + 1e-12 and set(phases) == {0.0}
    # wandering back over the outbound samples while not stopped: still the outbound leg, at the target
    for x in np.linspace(2.3, 1.2, 60):
        out = feed([x, 0.0, 0.0], -0.1)
    assert progress[-1] == pytest.approx(s_target) and phases[-1] == 0.0
    assert float(out["surge_setpoint"]) > 0  # drives forward to the stop point
    # stop at the target: the reversal keeps the heading, so the stop releases at once
    out = feed([2.0, 0.0, 0.0], 0.0)
    out = feed([1.99, 0.0, 0.0], 0.0)
    assert phases[-1] == 1.0
    assert float(out["surge_setpoint"]) < 0  # reverse
    # the return leg: progress = s_target + distance back
    for x in np.linspace(1.95, 0.3, 80):
        feed([x + rng.uniform(-0.02, 0.02), rng.uniform(-0.01, 0.01), 0.0], -0.2)
        assert progress[-1] == pytest.approx(s_target + (2.0 - x), abs=0.03)
    for _ in range(3):
        out = feed([0.0, 0.0, 0.0], 0.0)
    assert float(out["done"]) == 1.0 and phases[-1] == 2.0 and float(out["surge_setpoint"]) == 0.0
    assert np.all(np.diff(progress) >= -1e-12)


def _corner_reference():
    """North 1 m to a corner at (1, 0, 0), then east 1 m; the corner is two samples (in, out) and a stop."""
    a = np.stack([np.linspace(0, 1, 101), np.zeros(101), np.zeros(101)], 1)
    b = np.stack([np.ones(101), np.linspace(0, 1, 101), np.zeros(101)], 1)
    ey = np.array([0.0, 1.0, 0.0])
    pts = np.concatenate([a, b])
    tans = np.concatenate([np.tile(EX, (101, 1)), np.tile(ey, (101, 1))])
    stop = np.zeros(202)
    stop[100] = stop[-1] = 1
    speed = np.where(stop > 0, 0.0, 0.2)
    return _reference(pts, tans, np.ones(202), speed, stop, np.zeros(202), pad=10), ey


def _trapezoid(t, angle, rate, accel):
    """Angle (rad) of the continuous rest-to-rest trapezoidal profile at time t (independent truth)."""
    t_a = min(rate / accel, math.sqrt(angle / accel))  # triangular when the cruise rate is not reached
    w = accel * t_a
    t_c = (angle - accel * t_a ** 2) / w
    t_end = 2 * t_a + t_c
    if t <= t_a:
        return 0.5 * accel * t * t
    if t <= t_a + t_c:
        return 0.5 * accel * t_a ** 2 + w * (t - t_a)
    if t <= t_end:
        return angle - 0.5 * accel * (t_end - t) ** 2
    return angle


def _turn_at_corner(step_fn, params, lag=1):
    """Arrive at the corner of :func:`_corner_reference` and turn there with a vehicle whose
    attitude is the set-point of ``lag`` updates before. Returns the rows per update (set-point
    quaternion, rate feed-forward, turning flag, the vehicle's attitude, surge set-point, surge
    hold) and the block's state after the release."""
    state = BLOCK.init(params, None)
    corner = np.array([1.0, 0.0, 0.0])
    state, out = step_fn(params, state, corner - [0.3, 0, 0], _heading_q(EX), jnp.array([0.2, 0, 0]))
    history = [_heading_q(EX)] * (lag + 1)
    rows = []
    for _ in range(200):
        q = history[-1 - lag]
        state, out = step_fn(params, state, corner, q, jnp.array([0.0, 0, 0]))
        history.append(out["attitude_setpoint"])
        rows.append((np.asarray(out["attitude_setpoint"]), np.asarray(out["rate_feedforward"]),
                     float(out["turning"]), np.asarray(q), float(out["surge_setpoint"]), float(out["surge_hold"])))
        if not rows[-1][2]:
            break
    return rows, state


def test_turn_in_place_follows_a_rate_and_acceleration_limited_profile(step_fn):
    """At a 90° corner the set-point's heading slews along the trapezoid of ω_max = 120 °/s and
    a = 240 °/s² (closed form: 0.5 s up, 0.25 s at 120 °/s, 0.5 s down) — not a step —, level,
    surge 0 and the surge loop held, with the rate feed-forward equal to the set-point's own angular
    velocity (the rotation between consecutive set-points over the period); the stop is released only after
    the profile has arrived and the heading is within 2°, and the block then follows the next leg."""
    ref, ey = _corner_reference()
    params = _params(ref)
    rows, state = _turn_at_corner(step_fn, params)
    h = 0.02
    x_sp = np.array([np.asarray(quat.rotate(jnp.asarray(r[0]), jnp.asarray(EX))) for r in rows])
    psi = np.arctan2(x_sp[:, 1], x_sp[:, 0])
    np.testing.assert_allclose(x_sp[:, 2], 0.0, atol=1e-12)
    turning = np.array([r[2] for r in rows])
    assert turning[:-1].all() and not turning[-1]
    assert all(r[4] == 0.0 and r[5] == 1.0 for r in rows[:-1]) and rows[-1][5] == 0.0
    # the discrete profile against the continuous trapezoid (update k ends at t = (k + 1) h)
    truth = np.array([_trapezoid((k + 1) * h, math.pi / 2, math.radians(120), math.radians(240)) for k in range(len(psi))])
    assert np.max(np.abs(psi - truth)) < math.radians(1.5)
    rate = np.diff(np.r_[0.0, psi]) / h
    assert rate.max() <= math.radians(120) + 1e-9 and rate.min() >= 0.0
    accel = np.abs(np.diff(np.r_[0.0, rate])) / h
    assert np.max(accel[:-1]) <= math.radians(240) * (1 + 1e-9)
    assert accel[-1] <= math.radians(240) * 1.15  # the last step covers what is left of the angle
    assert 1.2 < len(rows) * h < 1.35  # 1.25 s of profile, released as it arrives (the hull 0.05° behind)
    np.testing.assert_allclose(x_sp[-1], ey, atol=1e-12)
    assert x_sp[-2] @ ey < 1.0 - 1e-9
    # feed-forward = rotation vector of q_{k-1}* ⊗ q_k over h, in the body (= previous set-point) frame
    for k in range(1, len(rows) - 1):
        q_rel = np.asarray(quat.multiply(quat.conjugate(jnp.asarray(rows[k - 1][0])), jnp.asarray(rows[k][0])))
        angle = 2 * math.atan2(np.linalg.norm(q_rel[1:]), q_rel[0])
        axis = q_rel[1:] / max(np.linalg.norm(q_rel[1:]), 1e-300)
        np.testing.assert_allclose(rows[k][1], axis * angle / h, atol=1e-9)
    # a vehicle that lags the set-point by 0.3 s is still turning when the profile has arrived
    rows_lag, _ = _turn_at_corner(step_fn, params, lag=15)
    assert len(rows_lag) > len(rows)
    for _, _, turning_flag, q, _, _ in rows_lag[len(rows) - 1:-1]:  # from the profile's arrival on
        heading = np.asarray(quat.rotate(jnp.asarray(q), jnp.asarray(EX)))
        assert turning_flag == 1.0 and np.degrees(np.arccos(np.clip(heading @ ey, -1, 1))) >= 2.0 - 1e-9
    assert rows_lag[-1][2] == 0.0
    # released: on along the next leg
    corner = np.array([1.0, 0.0, 0.0])
    _, out = step_fn(params, state, corner + [0, 0.05, 0], _heading_q(ey), jnp.array([0.05, 0, 0]))
    assert float(out["progress"]) == pytest.approx(1.05, abs=1e-9)
    assert np.allclose(out["reference_tangent"], ey) and float(out["surge_setpoint"]) > 0.0
    # without turn_surge_hold the surge loop stays closed while turning
    rows_closed, _ = _turn_at_corner(step_fn, _params(ref, turn_surge_hold=False))
    assert len(rows_closed) == len(rows) and all(r[5] == 0.0 for r in rows_closed)
    # nonsense limits are named
    for key, value in (("turn_rate_deg_s", 0.0), ("turn_rate_deg_s", np.nan), ("turn_accel_deg_s2", -60.0),
                       ("turn_accel_deg_s2", np.inf)):
        with pytest.raises(ValueError, match=f"{key} = {value}: must be a finite number > 0"):
            _params(ref, **{key: value})
    with pytest.raises(ValueError, match="turn_surge_hold = 'no': allowed True or False"):
        _params(ref, turn_surge_hold="no")


def test_a_reversal_turns_about_the_vertical():
    """A 180° turn in place from a hull pitched 0.6° nose up turns in heading (yaw) and brings the
    elevation to the target's linearly with the heading: never over the top. (The geodesic between
    nearly opposite axes would pitch through the vertical.)"""
    from mauv.control.guidance import _slew

    ref, _ = _corner_reference()
    params = _params(ref)
    x = jnp.asarray([1.0, 0.0, -0.01]) / math.sqrt(1.0001)
    x_to = jnp.asarray([-1.0, 0.0, 0.0])
    w = jnp.asarray(0.0)
    xs = []
    for _ in range(400):
        x, w, _ = _slew(x, x_to, w, params)
        xs.append(np.asarray(x))
        if np.all(xs[-1] == np.asarray(x_to)):
            break
    xs = np.array(xs)
    assert np.all(xs[-1] == np.asarray(x_to))
    assert np.max(np.abs(xs[:, 2])) <= 0.01 / math.sqrt(1.0001) + 1e-12
    psi = np.unwrap(np.arctan2(xs[:, 1], xs[:, 0]))
    assert np.all(np.diff(psi) * np.sign(psi[-1]) >= -1e-12) and abs(abs(psi[-1]) - math.pi) < 1e-9
    # 180° at 120 °/s, 240 °/s²: 0.5 s + 1 s + 0.5 s
    assert 1.95 < len(xs) * 0.02 < 2.1


def test_stop_dwell_holds_the_stop_point_before_turning(step_fn):
    """With stop_dwell = 0.5 s (25 periods at 50 Hz) the block arrives, holds the stop point with
    surge k_hold·d (no turn, attitude set-point still along the incoming direction) for 25 updates,
    then turns; an overshoot past the stop is backed up onto it meanwhile."""
    ref, ey = _corner_reference()
    params = _params(ref, stop_dwell=0.5, hold_gain=1.0)
    state = BLOCK.init(params, None)
    corner = np.array([1.0, 0.0, 0.0])
    state, out = step_fn(params, state, corner - [0.3, 0, 0], _heading_q(EX), jnp.array([0.2, 0, 0]))
    turning = []
    for k in range(30):
        p = corner + [0.004, 0, 0]  # 4 mm past the stop, at rest
        state, out = step_fn(params, state, p, _heading_q(EX), jnp.array([0.0, 0, 0]))
        turning.append(float(out["turning"]))
        if not turning[-1]:
            assert float(out["surge_setpoint"]) == pytest.approx(-1.0 * 0.004, abs=1e-12)
            assert np.allclose(quat.rotate(out["attitude_setpoint"], jnp.asarray(EX)), EX, atol=1e-9)
    assert turning.index(1.0) == 24 and all(turning[24:])
    # six updates into the turn the set-point has slewed (a·(6h)²/2 ≈ 1.7°) towards the next leg
    x_sp = np.asarray(quat.rotate(out["attitude_setpoint"], jnp.asarray(EX)))
    assert 0.0 < x_sp @ ey < math.sin(math.radians(3.0))


def test_a_samples_own_lookahead_replaces_the_guidances(step_fn):
    """A reference sample with ``lookahead`` 0.5 m steers at atan(e / 0.5 m) there, the others at
    the guidance's 0.2 m (the analytic LOS angle)."""
    ref, m = _out_and_back()
    la = np.zeros(len(np.asarray(ref.s)))
    la[30:80] = 0.5
    ref = replace(ref, lookahead=la)
    params = _params(ref)
    e = 0.01
    for x, delta in ((0.5, 0.5), (0.1, 0.2), (1.0, 0.2)):
        state = BLOCK.init(params, None)
        state = replace(state, k=jnp.asarray(int(round(x / 0.01)), jnp.int32))
        state, out = step_fn(params, state, np.array([x, e, 0.0]), _heading_q(EX), jnp.array([0.2, 0.0, 0.0]))
        _, _, yaw = np.asarray(quat.to_euler(out["attitude_setpoint"]))
        assert yaw == pytest.approx(math.atan2(-e, delta), abs=1e-12), x


# ------------------------------------------------------------------------ closed loop (kinematic)


@pytree_dataclass
class KinParams:
    p0: jnp.ndarray
    q0: jnp.ndarray
    tau_u: jnp.ndarray
    tau_q: jnp.ndarray
    dt: jnp.ndarray


@dataclass(frozen=True)
class Kinematic(Block):
    """Point vehicle moving along its body x: u̇ = (u_sp − u)/τ_u, ω = 2 q̃_v/τ_q (q̃ = q* ⊗ q_sp)."""

    inputs: ClassVar[tuple[str, ...]] = ("attitude_setpoint", "surge_setpoint")

    def init(self, params, key):
        return (jnp.asarray(params.p0), jnp.asarray(params.q0), jnp.zeros(()))

    def step(self, params, state, inputs, t):
        p, q, u = state
        q_sp = jnp.broadcast_to(jnp.asarray(inputs["attitude_setpoint"], float), (4,))
        u_sp = jnp.asarray(inputs["surge_setpoint"], float)
        out = {"position": p, "attitude": q, "velocity": jnp.stack([u, 0.0, 0.0])}
        u = u + params.dt / params.tau_u * (u_sp - u)
        qe = quat.multiply(quat.conjugate(q), q_sp)
        qe = qe * jnp.where(qe[0] < 0, -1.0, 1.0)
        q = quat.normalize(quat.integrate(q, 2.0 * qe[1:] / params.tau_q, params.dt))
        p = p + quat.rotate(q, jnp.stack([u, 0.0, 0.0])) * params.dt
        return (p, q, u), out


@pytest.fixture(scope="module")
def lab():
    return load_world("lab")


def _closed_loop(lab, target, offsets, duration=250.0):
    from mauv.mission.planner import plan_route
    from mauv.mission.reference import build_reference

    route = plan_route(lab, "base", target, hull_diameter=0.12, hull_length=0.17)
    ref = build_reference(lab, route, pad_to=6000)
    dt = 0.02
    system = System([GuidanceBlock("guidance", rate_hz=50.0), Kinematic("vehicle")],
                    {"guidance.position": "vehicle.position", "guidance.attitude": "vehicle.attitude",
                     "guidance.velocity": "vehicle.velocity", "vehicle.attitude_setpoint": "guidance.attitude_setpoint",
                     "vehicle.surge_setpoint": "guidance.surge_setpoint"}, dt)
    p0, q0 = start_pose(ref)
    b = len(offsets)
    kin = KinParams(p0=p0 + np.asarray(offsets), q0=np.tile(q0, (b, 1)), tau_u=np.full(b, 0.5),
                    tau_q=np.full(b, 0.15), dt=np.full(b, dt))
    gp = guidance_params(ref, hull_radius=0.06, rate_hz=50.0)
    result = simulate_batch(system, {"guidance": gp, "vehicle": kin}, duration, jax.random.split(jax.random.key(0), b),
                            log_every=5, shared=["guidance"])
    return route, ref, result


@pytest.fixture(scope="module")
def lab_loop(lab):
    return _closed_loop(lab, "target", [[0.0, 0.01, 0.0], [0.0, 0.0, -0.008]])


def test_closed_loop_converges_and_finishes(lab, lab_loop):
    route, ref, res = lab_loop
    sig = res.signals
    for b in range(2):
        done = np.asarray(sig["guidance.done"][b])
        phase = np.asarray(sig["guidance.phase"][b])
        prog = np.asarray(sig["guidance.progress"][b])
        assert done[-1] == 1.0
        assert np.all(np.diff(phase) >= 0) and set(np.unique(phase)) == {0.0, 1.0, 2.0}
        assert np.all(np.diff(prog) >= -1e-12)
        assert prog[-1] == pytest.approx(ref.s[int(ref.n) - 1], abs=1e-9)
        # onto the centerline: the true distance to the network's centerline (world query)
        pos = np.asarray(sig["vehicle.position"][b])
        offset = np.asarray(query(lab.geometry, pos).offset)
        t = np.asarray(res.time)
        settled = t > 10.0
        assert offset[0] > 0.007
        assert offset[settled].max() < 0.006
        assert np.sqrt(np.mean(offset[settled] ** 2)) < 0.002
        # ends at rest at the start point
        assert np.linalg.norm(pos[-1] - ref.position[int(ref.n) - 1]) < 0.02


def test_closed_loop_hull_never_touches_the_wall(lab, lab_loop):
    _, _, res = lab_loop
    hull = pl.spheroid_surface(0.17, 0.12, 13, 16)
    for b in range(2):
        pos = np.asarray(res.signals["vehicle.position"][b])[::4]
        att = np.asarray(res.signals["vehicle.attitude"][b])[::4]
        pts = (pos[:, None, :] + np.einsum("mij,nj->mni", np.asarray(quat.rotation_matrix(att)), hull)).reshape(-1, 3)
        assert float(np.min(query(lab.geometry, pts).clearance)) > 0.008


def test_closed_loop_through_a_tee_fillet(lab):
    # same batch size and duration as lab_loop: one compiled scan
    route, ref, res = _closed_loop(lab, "reducer", [[0.0, 0.005, 0.0], [0.0, 0.0, 0.005]])
    assert route.plans["tee"].radius > 0
    sig = res.signals
    assert float(sig["guidance.done"][0][-1]) == 1.0
    pos = np.asarray(sig["vehicle.position"][0])
    att = np.asarray(sig["vehicle.attitude"][0])
    hull = pl.spheroid_surface(0.17, 0.12, 13, 16)
    near = np.linalg.norm(pos - lab.node_position("tee"), axis=1) < 0.5
    pts = (pos[near][:, None, :] + np.einsum("mij,nj->mni", np.asarray(quat.rotation_matrix(att[near])), hull))
    assert near.sum() > 20
    assert float(np.min(query(lab.geometry, pts.reshape(-1, 3)).clearance)) > 0.005
    # it went into the branch and came back out
    assert np.max(pos[:, 0]) > lab.node_position("reducer")[0] - 0.2


def test_an_estimate_corrected_back_behind_the_progress_is_followed(step_fn):
    """An L-shaped leg (1 m north, a 0.3 m-radius quarter circle, 1 m east): dead reckoning ran the
    estimate 0.5 m into the bend, then a landmark puts it back 0.4 m before the bend, 0.3 m off
    every segment of the forward window. Without the backward window the progress holds and the
    surge is 0 (the vehicle waited for ever); with it the progress follows the estimate back and
    the vehicle drives on (surge > 0). The projection still never crosses the last released stop."""
    sp = 0.01
    a = np.stack([np.arange(0.0, 1.0, sp), np.zeros(100), np.zeros(100)], 1)
    th = np.linspace(0.0, np.pi / 2, 48)[1:]
    arc = np.stack([1.0 + 0.3 * np.sin(th), 0.3 - 0.3 * np.cos(th), np.zeros_like(th)], 1)
    b = np.stack([np.full(100, 1.3), 0.3 + np.arange(1, 101) * sp, np.zeros(100)], 1)
    pts = np.concatenate([a, arc, b])
    tans = np.gradient(pts, axis=0)
    tans /= np.linalg.norm(tans, axis=1, keepdims=True)
    n = len(pts)
    stop = np.zeros(n)
    stop[-1] = 1
    speed = np.full(n, 0.2)
    speed[-1] = 0.0
    ref = _reference(pts, tans, np.ones(n), speed, stop, np.zeros(n))
    params = _params(ref)
    state = BLOCK.init(params, None)
    q = _heading_q(EX)
    for x in np.linspace(0.0, 0.95, 40):
        state, out = step_fn(params, state, np.array([x, 0.0, 0.0]), q, np.array([0.2, 0.0, 0.0]))
    # the estimate runs 0.5 m ahead, along the bend
    for k in range(1, 20):
        state, out = step_fn(params, state, arc[k], q, np.array([0.2, 0.0, 0.0]))
    ahead = float(out["progress"])
    assert ahead > 1.1
    state, out = step_fn(params, state, np.array([0.6, 0.0, 0.0]), q, np.array([0.05, 0.0, 0.0]))
    assert float(out["progress"]) == pytest.approx(0.6, abs=0.02)
    assert float(out["surge_setpoint"]) > 0.0


# ------------------------------------------------------------------- confirmed arrival at the end

CONFIRMING = GuidanceBlock("guidance", window=64, confirm_arrival=True)


def _straight_to_an_end(length=1.0, spacing=0.01):
    m = int(round(length / spacing)) + 1
    pts = np.stack([np.linspace(0.0, length, m), np.zeros(m), np.zeros(m)], 1)
    stop = np.zeros(m)
    stop[-1] = 1
    return _reference(pts, np.tile(EX, (m, 1)), np.ones(m), np.where(stop > 0, 0.0, 0.2), stop, np.zeros(m), pad=10)


@pytest.fixture(scope="module")
def confirming_step():
    return jax.jit(lambda p, s, pos, q, vel, sd: CONFIRMING.step(
        p, s, {"position": pos, "attitude": q, "velocity": vel, "position_std_max": sd}, 0.0))


def test_the_last_stop_waits_for_a_sure_estimate(confirming_step, step_fn):
    """At the end point, at rest, with the estimate's σ 0.5 m: not done, creeping on forward at the
    creep speed (also 0.3 m past the end and for a NaN σ); σ 5 mm with the estimate corrected
    back 5 cm before the end: it drives on to the end and is done there; σ still 0.5 m at 1 m of
    estimated travel past the end: the search ends (done, not confirmed, surge 0). The block
    without ``confirm_arrival`` is done at the end whatever the σ."""
    ref = _straight_to_an_end()
    params = _params(ref, creep_speed=0.03, arrival_std=0.02, arrival_search=1.0)
    q, rest, moving = _heading_q(EX), jnp.zeros(3), jnp.array([0.03, 0.0, 0.0])
    state = CONFIRMING.init(params, None)
    state, out = confirming_step(params, state, np.array([0.7, 0, 0]), q, jnp.array([0.2, 0, 0]), 0.5)
    for x, sd in ((1.0, 0.5), (1.0, np.nan), (1.3, 0.5)):
        for _ in range(3):
            state, out = confirming_step(params, state, np.array([x, 0, 0]), q, rest if x == 1.0 else moving, sd)
        assert float(out["done"]) == 0.0 and float(out["searching"]) == 1.0, (x, sd)
        assert float(out["surge_setpoint"]) == pytest.approx(0.03, abs=1e-12), (x, sd)
        assert float(out["arrival_confirmed"]) == 0.0
    # a landmark: the estimate jumps back 5 cm before the end, σ 5 mm
    state, out = confirming_step(params, state, np.array([0.95, 0, 0]), q, moving, 0.005)
    assert float(out["done"]) == 0.0 and float(out["searching"]) == 0.0
    assert float(out["arrival_confirmed"]) == 1.0 and float(out["surge_setpoint"]) > 0.0
    state, out = confirming_step(params, state, np.array([1.0, 0, 0]), q, rest, 0.005)
    assert float(out["done"]) == 1.0
    # a search that finds nothing: 1 m past the end it stops there
    state = CONFIRMING.init(params, None)
    state, out = confirming_step(params, state, np.array([0.7, 0, 0]), q, jnp.array([0.2, 0, 0]), 0.5)
    state, out = confirming_step(params, state, np.array([1.99, 0, 0]), q, moving, 0.5)
    assert float(out["done"]) == 0.0 and float(out["searching"]) == 1.0
    state, out = confirming_step(params, state, np.array([2.01, 0, 0]), q, moving, 0.5)
    assert float(out["done"]) == 1.0 and float(out["surge_setpoint"]) == 0.0
    assert float(out["arrival_confirmed"]) == 0.0
    # without confirm_arrival the end point is the end
    state = BLOCK.init(params, None)
    state, out = step_fn(params, state, np.array([0.7, 0, 0]), q, jnp.array([0.2, 0, 0]))
    state, out = step_fn(params, state, np.array([1.0, 0, 0]), q, rest)
    assert float(out["done"]) == 1.0
    # nonsense is named
    for key, value in (("arrival_std", 0.0), ("arrival_std", np.inf), ("arrival_search", -0.1),
                       ("arrival_search", np.nan)):
        with pytest.raises(ValueError, match=key):
            _params(ref, **{key: value})


BUDGETED = GuidanceBlock("guidance", window=64, confirm_arrival=True, drift_budget=True)


def test_the_final_approach_creeps_over_the_dead_reckoning_budget():
    """1 m straight to its end at 0.2 m/s, approach_drift 0.3, no landmark since the launch: at 0.6 m
    travelled the budget is 0.18 m and the end 0.4 m away, the reference speed holds; at 0.8 m
    (budget 0.24 m, 0.2 m to go) the speed is capped at the creep speed; a landmark there (the
    count changes) resets the budget to 0 and the reference speed is back. approach_drift 0 (the
    default) never caps; the block without ``drift_budget`` neither reads nor reports it. A budget
    within ``arrival_std`` confirms the arrival whatever the σ."""
    ref = _straight_to_an_end()
    step = jax.jit(lambda p, s, pos, n: BUDGETED.step(
        p, s, {"position": pos, "attitude": _heading_q(EX), "velocity": jnp.array([0.2, 0.0, 0.0]),
               "position_std_max": 1.0, "landmarks": n}, 0.0))

    def speeds(drift):
        params = _params(ref, creep_speed=0.03, approach_drift=drift)
        state, out = BUDGETED.init(params, None), None
        seen = []
        for x, n in ((0.3, 0.0), (0.6, 0.0), (0.7, 0.0), (0.8, 0.0), (0.8, 1.0), (0.85, 1.0)):
            state, out = step(params, state, jnp.array([x, 0.0, 0.0]), n)
            seen.append((float(out["surge_setpoint"]), float(out["approach_budget"])))
        return seen

    seen = speeds(0.3)
    np.testing.assert_allclose([b for _, b in seen], [0.09, 0.18, 0.21, 0.24, 0.0, 0.015], atol=1e-9)
    assert seen[1][0] == pytest.approx(0.2) and seen[2][0] == pytest.approx(0.2)  # 0.3 m to go, budget 0.21
    assert seen[3][0] == pytest.approx(0.03)                                      # 0.2 m to go, budget 0.24
    assert seen[4][0] == pytest.approx(0.2) and seen[5][0] == pytest.approx(0.2)  # after the landmark
    assert all(v == pytest.approx(0.2) for v, _ in speeds(0.0)[:4])
    # 0.5 mm before the end, unconfirmed (σ 1 m, budget 0.3 m): the creep speed, not the reference's
    # deceleration to the stop (0.01 m/s there) — the distance is the estimate's (one held
    # by a bound waits just before the end)
    params = _params(ref, creep_speed=0.03, approach_drift=0.3)
    state = BUDGETED.init(params, None)
    for x in (0.6, 0.9995):
        state, out = step(params, state, jnp.array([x, 0.0, 0.0]), 0.0)
    assert float(out["surge_setpoint"]) == pytest.approx(0.03)
    # the arrival: σ 1 m throughout; with the last landmark 0.2 m back (budget 0.06 m > arrival_std
    # 0.02 m) the vehicle creeps on past the end, with one 5 cm back (0.015 m) it is done there
    params = _params(ref, creep_speed=0.03, approach_drift=0.3, arrival_std=0.02)
    rest = jnp.zeros(3)
    for landmark_at, done in ((0.8, 0.0), (0.95, 1.0)):
        state = BUDGETED.init(params, None)
        for x, n, vel in ((0.7, 0.0, 0.2), (landmark_at, 1.0, 0.03), (1.0, 1.0, 0.0), (1.0, 1.0, 0.0)):
            state, out = BUDGETED.step(params, state, {"position": jnp.array([x, 0.0, 0.0]), "attitude": _heading_q(EX),
                                                       "velocity": jnp.array([vel, 0.0, 0.0]), "position_std_max": 1.0,
                                                       "landmarks": n}, 0.0)
        assert float(out["done"]) == done and float(out["arrival_confirmed"]) == done, landmark_at
        assert float(out["searching"]) == 1.0 - done
    assert "landmarks" in BUDGETED.inputs and "landmarks" not in CONFIRMING.inputs
    with pytest.raises(ValueError, match="approach_drift"):
        _params(ref, approach_drift=-0.1)


def test_the_crawl_floor_is_asked_for_only_on_the_blind_final_creep():
    """``surge_crawl`` (the surge loop's crawl floor) is 1 exactly while creeping onto the
    unconfirmed last stop — inside the dead-reckoning budget (0.2 m to go, budget 0.24 m) and
    searching past the end — and 0 at cruise, once a landmark has confirmed the estimate, once
    done, and always with ``crawl_floor`` off (the default); a non-boolean flag is named."""
    ref = _straight_to_an_end()
    step = jax.jit(lambda p, s, pos, vel, n: BUDGETED.step(
        p, s, {"position": pos, "attitude": _heading_q(EX), "velocity": vel, "position_std_max": 1.0,
               "landmarks": n}, 0.0))
    fast, creep, rest = jnp.array([0.2, 0.0, 0.0]), jnp.array([0.03, 0.0, 0.0]), jnp.zeros(3)

    def flags(floor, path):
        params = _params(ref, creep_speed=0.03, approach_drift=0.3, arrival_std=0.02, crawl_floor=floor)
        state, seen = BUDGETED.init(params, None), []
        for x, vel, n in path:
            state, out = step(params, state, jnp.array([x, 0.0, 0.0]), vel, n)
            seen.append((float(out["surge_crawl"]), float(out["searching"]), float(out["done"])))
        return seen

    blind = ((0.6, fast, 0.0), (0.8, creep, 0.0), (1.0, rest, 0.0), (1.2, creep, 0.0), (2.05, creep, 0.0))
    seen = flags(True, blind)
    assert [c for c, _, _ in seen] == [0.0, 1.0, 1.0, 1.0, 0.0]
    assert seen[2][1] == 1.0 and seen[3][1] == 1.0 and seen[4][2] == 1.0  # searching, then the search ends
    landmark = ((0.6, fast, 0.0), (0.8, creep, 0.0), (0.95, creep, 1.0), (1.0, rest, 1.0))  # 5 cm before the end
    seen = flags(True, landmark)
    assert [c for c, _, _ in seen] == [0.0, 1.0, 0.0, 0.0] and seen[-1][2] == 1.0
    assert all(c == 0.0 for c, _, _ in flags(False, blind))
    with pytest.raises(ValueError, match="crawl_floor"):
        _params(ref, crawl_floor=1.0)


@pytree_dataclass
class DeadReckoningParams:
    lead: jnp.ndarray        # m the estimate runs ahead along +x until the end is in sight
    sight: jnp.ndarray       # x (m) from which the end's landmark is seen


@dataclass(frozen=True)
class DeadReckoning(Block):
    """A dead-reckoned estimate of the kinematic vehicle: ``lead`` metres ahead along +x with a
    1 m σ until the vehicle reaches x = ``sight`` (the end's landmark), exact (σ 3 mm) from then on."""

    inputs: ClassVar[tuple[str, ...]] = ("position", "attitude", "velocity")

    def init(self, params, key):
        return jnp.zeros(())

    def step(self, params, state, inputs, t):
        p = jnp.asarray(inputs["position"], float)
        seen = (state > 0) | (p[0] >= params.sight)
        est = jnp.where(seen, p, p + jnp.stack([params.lead, 0.0, 0.0]))
        return jnp.where(seen, 1.0, 0.0), {"position": est, "attitude": inputs["attitude"], "velocity": inputs["velocity"],
                                           "position_std_max": jnp.where(seen, 0.003, 1.0)}


@pytest.mark.parametrize("confirm", [True, False])
def test_closed_loop_a_dead_reckoning_lead_is_flown_out_at_the_end(confirm):
    """Kinematic vehicle along a 2 m straight to its end point; the estimate leads the truth by
    0.3 m until the true vehicle is 5 cm from the end (where a real end's landmark comes into
    sight). With the confirmed arrival the mission ends with the TRUE vehicle within the stop
    tolerance of the end; without it, 0.3 m short — where the estimate said it was."""
    ref = _straight_to_an_end(2.0)
    block = GuidanceBlock("guidance", rate_hz=50.0, confirm_arrival=confirm)
    connections = {"guidance.position": "est.position", "guidance.attitude": "est.attitude",
                   "guidance.velocity": "est.velocity", "est.position": "vehicle.position",
                   "est.attitude": "vehicle.attitude", "est.velocity": "vehicle.velocity",
                   "vehicle.attitude_setpoint": "guidance.attitude_setpoint",
                   "vehicle.surge_setpoint": "guidance.surge_setpoint"}
    if confirm:
        connections["guidance.position_std_max"] = "est.position_std_max"
    dt = 0.02
    system = System([block, DeadReckoning("est"), Kinematic("vehicle")], connections, dt)
    kin = KinParams(p0=jnp.zeros(3), q0=_heading_q(EX), tau_u=jnp.asarray(0.5), tau_q=jnp.asarray(0.15), dt=jnp.asarray(dt))
    gp = _params(ref, creep_speed=0.03, arrival_std=0.02, arrival_search=1.0)
    result = simulate(system, {"guidance": gp, "est": DeadReckoningParams(lead=jnp.asarray(0.3), sight=jnp.asarray(1.95)),
                               "vehicle": kin}, 60.0, jax.random.key(0), log_every=1)
    done = np.flatnonzero(result.signals["guidance.done"] > 0.5)
    assert done.size, "the mission never ended"
    x_end = float(result.signals["vehicle.position"][done[0], 0])
    if confirm:
        assert x_end == pytest.approx(2.0, abs=0.012)
        assert result.signals["guidance.searching"].max() == 1.0
    else:
        assert x_end == pytest.approx(1.7, abs=0.012)


def test_only_a_confirming_block_reports_its_search(step_fn, confirming_step):
    ref = _straight_to_an_end()
    params = _params(ref)
    _, plain = step_fn(params, BLOCK.init(params, None), np.array([0.5, 0, 0]), _heading_q(EX), jnp.zeros(3))
    _, conf = confirming_step(params, CONFIRMING.init(params, None), np.array([0.5, 0, 0]), _heading_q(EX), jnp.zeros(3), 0.01)
    assert "searching" not in plain and "arrival_confirmed" not in plain
    assert set(conf) - set(plain) == {"searching", "arrival_confirmed"}
    assert "position_std_max" in CONFIRMING.inputs and "position_std_max" not in BLOCK.inputs
