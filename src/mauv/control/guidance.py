"""Guidance along a pipe-network reference: line-of-sight attitude and surge set-points (issue 5).

:class:`GuidanceBlock` (named ``guidance`` in the mission system) reads the ESTIMATED pose only —
``position`` (3, NED m: ``nav.position``), ``attitude`` (4, body→NED: ``ekf.attitude``),
``velocity`` (3, body m/s: ``nav.velocity``) — and follows a :class:`~mauv.mission.reference.Reference`.
It feeds the controllers' external mode (``guidance.attitude_setpoint``, ``guidance.surge_setpoint``,
see :mod:`mauv.control.modes`). The vehicle is underactuated (surge + roll/pitch/yaw torques, no
sway or heave force), so cross-track errors are corrected by pointing the hull: pitch and yaw.

Law, per update (period h = 1/rate_hz):

1. **Projection** (monotone, windowed). The estimate p is projected on the reference polyline
   segments [j, j+1] for j in a window of W samples starting at the current segment k; the
   projection may not move backwards (j ≥ k, and on segment k not below the current fraction)
   and not beyond the next **stop** sample that has not been released. Out and back legs run
   along the same pipe, but the return samples lie beyond the target stop, so progress never
   jumps to the other leg. When no segment of that window lies within ``reject_distance`` of
   the estimate, the W segments BEHIND k (not before the last released stop) are tried: an
   estimate corrected back along the pipe (a landmark after dead reckoning ran ahead) otherwise
   lies behind the progress, off every segment of the window, and the vehicle waited there for
   ever (the lab perception mission, seed 1). An estimate farther than ``reject_distance`` across
   the reference in both windows (e.g. before the first position fix) is ignored: progress held,
   surge 0, heading along the tangent. The cross-track error is clamped to the centred radial clearance (wall radius − hull
   radius): the hull cannot be farther off-centre, so a larger estimate is estimation error and
   must not command a steep dive or turn.
2. **Line of sight** (Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*, 2011,
   §10.3.2, lookahead-based LOS, here in 3-D): with p_r, t the reference point and tangent, the
   cross-track error e = (p − p_r) − ((p − p_r)·t) t ⟂ t (optionally low-passed, ``los_filter``)
   and an optional integral σ (ILOS, Børhaug et al. 2008; σ̇ = (|v|/Δ) e, projected ⟂ t, clamped), the
   desired direction of motion is m = (Δ t − e − k_i σ)/‖·‖: it aims at the centerline point Δ
   ahead, at the angle atan(‖e‖/Δ) from the tangent (t read ``attitude_lead`` seconds of travel
   ahead, so the lagging attitude loop turns into a bend on time). The desired body x axis is
   ``heading_sign``·m (reverse travel points the stern along m). The attitude set-point has
   that x axis and zero roll (body y horizontal: y ∝ ẑ_NED × x); within 30° of the vertical the
   y axis blends continuously into the reference's ``roll_axis`` (weight 1 − w, w = ‖ẑ × x‖ /
   sin 30°: :func:`level_weight`), which turns from the level axis of the pipe before the
   vertical one to that of the pipe after it (:func:`mauv.mission.reference.roll_axes`; the
   previous set-point's y for a reference without one), so vertical pipes have a defined roll
   and the vehicle leaves them already rolled for the next pipe.
3. **Speed** (thesis §5.3.1: "prioritise the concentric path and penalise surge motion when out of
   alignment … motion speed reduction as the vehicle deviates away from the concentric centre"):
   v = v_ref(s) · [f_min + (1 − f_min) · f_r · f_α] with f_r = max(0, 1 − (‖e_slow‖/c)²), e_slow
   the cross-track error low-passed with ``slowdown_filter`` (the eccentricity changes slowly,
   estimation noise does not), c the centred radial clearance (local wall radius − hull radius),
   and f_α = max(0, 1 − (α/α_max)²),
   α the angle between the estimated body x axis and the desired one. Near a stop the along-track
   distance d to it sets a floor min(v_creep, k_hold d) (so the vehicle arrives instead of
   approaching asymptotically) and, past it, a hold k_hold d < 0 (backs up onto the stop point).
   ``surge_setpoint`` = heading_sign · v.
4. **Stops**: when the projection sits at a stop with |d| < ``stop_tolerance`` and the estimated
   surge speed below ``stop_speed``, the block turns in place: the attitude set-point's x axis
   slews from where it was to the heading after the stop along a rate- and
   acceleration-limited profile (``turn_rate``, ``turn_accel``: trapezoidal in the slewed angle,
   ẇ = ±a, w ≤ ω_max, braking at w ≈ √(2aΦ) with Φ the angle still to go), heading ψ and elevation θ
   moving together in proportion so that a reversal turns about the vertical (yaw), never over
   the top; its angular velocity ψ̇ ẑ + θ̇ ŷ_level is the rate feed-forward while turning
   (a step of the set-point asked the attitude loop for a 180° error at once: 0.8 s of saturated
   yaw and most of a mission's yaw tracking error). The stop is released once the profile has
   arrived and the attitude error is below ``stop_attitude_tol``; surge 0 meanwhile, and with
   ``turn_surge_hold`` the output ``surge_hold`` = 1 asks the surge loop for its feed-forward
   alone (:mod:`mauv.control.surge`): its feedback on the noisy velocity estimate pushed the
   hull sideways as its nose swept across the pipe, 7 mm/s of sideslip after the lab's 180°
   turn. With
   ``stop_dwell`` > 0 it first holds the stop point (surge k_hold d) that long, so it turns at
   rest. The last sample's stop ends the mission (``done`` = 1, ``phase`` = 2). A
   reference sample's own ``lookahead`` (> 0, e.g. on a bend's chords) replaces Δ there.
   **Confirmed arrival** (a block built with ``confirm_arrival``; input ``position_std_max``, the
   estimator's largest position 1σ, √λ_max of its 3×3 position covariance): the last stop counts
   as reached only while that σ is at most ``arrival_std``. Until then the vehicle creeps on at
   ``creep_speed`` along the last tangent, past the stop point, looking for what will fix its
   position (the end's landmark, for a dead-reckoned estimate), for at most ``arrival_search``
   metres of estimated travel past the stop; once the σ is small again the stop is approached
   as usual (an estimate now behind the stop drives on to it, one ahead backs up onto it).
   Without it the mission ends where the estimate says home, however far dead reckoning has
   run ahead. A search that exhausts ``arrival_search`` ends the mission where it is
   (``arrival_confirmed`` 0). Output ``searching``: 1 while creeping on.
   **Dead-reckoning budget** (a block built with ``drift_budget``; input ``landmarks``, the
   estimator's count of accepted along-pipe landmarks): the progress s_fix where that count last
   changed is kept, and over the last B = ``approach_drift`` · (s − s_fix) before the final stop
   the speed is capped at ``creep_speed`` (and, until the arrival is confirmed, held at it: the
   hold law's slow-down would trust the estimate's distance to the stop) — the estimate may be
   that far behind the truth, and a
   vehicle that reaches the end's landmark at cruise speed crosses it in a few frames (the lab
   perception mission: one landmark accepted at 0.27 m/s, σ 3 cm after it, above
   ``arrival_std``, and no light left on the pipe for another) instead of the ≈ 60 of a creep.
   B is a budget assumed for the surge model's error, not the filter's σ: that one grows as a
   random walk of the model noise and was 2.95 m where the estimate was 0.18 m off, and 5 cm a
   second after the end's landmark had put the estimate within 3 mm. So the arrival also counts
   as confirmed while B ≤ ``arrival_std`` (a landmark within ``arrival_std``/``approach_drift``
   of travel; ``approach_drift`` > 0). Output ``approach_budget`` (m).
   **Crawl floor** (``crawl_floor``): while creeping onto a last stop not yet confirmed (inside
   the budget, or searching past it) the output ``surge_crawl`` = 1 asks the surge loop not to
   let its feedback oppose the creep's feed-forward (:mod:`mauv.control.surge`): there the
   velocity estimate is dead reckoned at a speed where the model hardly pins it, and a loop closed
   on it drove the hull backwards, away from the end it was looking for.
5. **Rate feed-forward** (``rate_feedforward`` gain, 0 = off): the set-point's x axis follows the
   lead tangent t(s) while the reference point moves along +s at the commanded speed v, so it
   turns at ω = v · t × dt/ds (NED; the same for both heading signs, since x = ±t), output in the
   body frame (``rate_feedforward``, rad/s) and added to the attitude loop's rate set-point
   (:class:`mauv.control.modes.AttitudeController`). Without it a proportional attitude loop of
   gain K lags a bend of radius R by ≈ v/(R K) (a few degrees at R1's bend speeds), and the hull
   drifts outward in every bend. dt/ds is a forward difference over 2 cm of the reference. The
   turn in place (item 4) and the roll about a vertical pipe (the reference's ``roll_axis``
   turning along s, weighted by 1 − w of the zero-roll blend, ω = v · y × dy/ds) feed their own
   rates forward whatever this gain: they are set-point trajectories, not path corrections.

All in ``jax.numpy``, no Python control flow on traced values (jit/vmap safe).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mauv.core import quaternion as quat
from mauv.core.block import Block
from mauv.core.pytree import pytree_dataclass

Array = Any

_DOWN = jnp.asarray([0.0, 0.0, 1.0])
_SHAPES = {"position": (3,), "attitude": (4,), "velocity": (3,), "position_std_max": (), "landmarks": ()}


@pytree_dataclass
class GuidanceParams:
    """Reference and gains of :class:`GuidanceBlock` (SI units).

    ``reference``: :class:`~mauv.mission.reference.Reference`; ``lookahead`` Δ (m) and
    ``reverse_lookahead`` (m, on reverse legs; default: the same);
    ``integral_gain`` k_i (dimensionless: σ̇ = (|v|/Δ) e, so the integral acts at k_i times the
    LOS loop's bandwidth |v|/Δ) and ``integral_limit`` (m, clamp of k_i σ); ``hull_radius`` (m);
    ``min_speed_factor`` f_min; ``align_angle`` α_max (rad); ``creep_speed`` (m/s); ``hold_gain``
    k_hold (1/s); ``stop_tolerance`` (m); ``stop_speed`` (m/s); ``stop_attitude_tol`` (rad);
    ``attitude_lead`` / ``speed_lead`` (s: the tangent and the speed profile are read this many
    seconds of travel ahead, ≈ the attitude and surge loops' time constants, so the lagging loops
    turn into a bend and slow for a stop on time); ``reject_distance`` (m: an estimate farther
    across the reference is ignored); ``los_filter`` / ``slowdown_filter`` (s: time constants of
    first-order low-passes of the cross-track error fed to the LOS law and to the off-centre
    slow-down; the eccentricity that the slow-down penalises changes slowly, the estimate's noise
    does not); ``cross_track_damping`` T_d (s: the LOS law steers on e + T_d ė_⟂, ė_⟂ the
    estimated lateral velocity R(q̂)v̂ ⟂ t — damping for a hull whose course lags its heading and
    which the pipe pushes off-centre); ``stop_dwell`` (s: after arriving at a stop the vehicle
    holds the stop point this long before it turns, so that it turns at rest — a hull that turns
    while it still moves slides sideways, it has no sway force to stop that); ``arrival_std`` /
    ``arrival_search`` (m: the confirmed arrival of a ``confirm_arrival`` block, module docstring,
    item 4); ``approach_drift`` (dimensionless, the dead-reckoning budget of a ``drift_budget``
    block per metre travelled since the last landmark, item 4); ``turn_rate`` (rad/s) /
    ``turn_accel`` (rad/s²): the turn in place's slew limits (item 4); ``turn_surge_hold`` (1 / 0: hold the surge loop's feedback while turning in place, or
    not; item 4); ``crawl_floor`` (1 / 0: ask the surge loop for its crawl floor while creeping
    onto an unconfirmed last stop, item 4); ``dt`` (s, the block period).
    """

    reference: Any
    lookahead: Array
    reverse_lookahead: Array
    integral_gain: Array
    integral_limit: Array
    hull_radius: Array
    min_speed_factor: Array
    align_angle: Array
    creep_speed: Array
    hold_gain: Array
    stop_tolerance: Array
    stop_speed: Array
    stop_attitude_tol: Array
    attitude_lead: Array
    speed_lead: Array
    reject_distance: Array
    los_filter: Array
    slowdown_filter: Array
    cross_track_damping: Array
    rate_feedforward: Array
    dt: Array
    stop_dwell: Array = 0.0
    arrival_std: Array = 0.02
    arrival_search: Array = 1.0
    approach_drift: Array = 0.0
    turn_rate: Array = math.radians(120.0)
    turn_accel: Array = math.radians(240.0)
    turn_surge_hold: Array = 1.0
    crawl_floor: Array = 0.0


def guidance_params(reference, *, hull_radius: float, rate_hz: float = 50.0, lookahead: float = 0.1,
                    reverse_lookahead: float | None = None,
                    integral_gain: float = 0.2, integral_limit: float = 0.01, min_speed_factor: float = 0.5,
                    align_angle_deg: float = 30.0, creep_speed: float = 0.03, hold_gain: float = 1.0,
                    stop_tolerance: float = 0.01, stop_speed: float = 0.01,
                    stop_attitude_tol_deg: float = 2.0, attitude_lead: float = 0.18,
                    speed_lead: float = 0.5, reject_distance: float = 0.15, los_filter: float = 0.0,
                    slowdown_filter: float = 1.0, cross_track_damping: float = 0.0,
                    rate_feedforward: float = 0.0, stop_dwell: float = 0.0, arrival_std: float = 0.02,
                    arrival_search: float = 1.0, approach_drift: float = 0.0, turn_rate_deg_s: float = 120.0,
                    turn_accel_deg_s2: float = 240.0, turn_surge_hold: bool = True,
                    crawl_floor: bool = False) -> GuidanceParams:
    """:class:`GuidanceParams` with the documented defaults; every value checked (ValueError names it)."""
    reverse_lookahead = lookahead if reverse_lookahead is None else reverse_lookahead
    values = dict(hull_radius=hull_radius, rate_hz=rate_hz, lookahead=lookahead, reverse_lookahead=reverse_lookahead,
                  integral_limit=integral_limit,
                  align_angle_deg=align_angle_deg, creep_speed=creep_speed, hold_gain=hold_gain,
                  stop_tolerance=stop_tolerance, stop_speed=stop_speed, stop_attitude_tol_deg=stop_attitude_tol_deg,
                  reject_distance=reject_distance, arrival_std=arrival_std, turn_rate_deg_s=turn_rate_deg_s,
                  turn_accel_deg_s2=turn_accel_deg_s2)
    for key, value in values.items():
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"guidance: {key} = {value}: must be a finite number > 0")
    for key, value in (("integral_gain", integral_gain), ("attitude_lead", attitude_lead), ("speed_lead", speed_lead),
                       ("los_filter", los_filter), ("slowdown_filter", slowdown_filter),
                       ("cross_track_damping", cross_track_damping), ("rate_feedforward", rate_feedforward),
                       ("stop_dwell", stop_dwell), ("arrival_search", arrival_search),
                       ("approach_drift", approach_drift)):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"guidance: {key} = {value}: must be a finite number ≥ 0")
    if not 0.0 <= min_speed_factor <= 1.0:
        raise ValueError(f"guidance: min_speed_factor = {min_speed_factor}: allowed 0 … 1")
    for key, flag in (("turn_surge_hold", turn_surge_hold), ("crawl_floor", crawl_floor)):
        if not isinstance(flag, (bool, np.bool_)):
            raise ValueError(f"guidance: {key} = {flag!r}: allowed True or False")
    f = lambda x: np.asarray(float(x))  # noqa: E731
    return GuidanceParams(reference=reference, lookahead=f(lookahead), reverse_lookahead=f(reverse_lookahead),
                          integral_gain=f(integral_gain),
                          integral_limit=f(integral_limit), hull_radius=f(hull_radius),
                          min_speed_factor=f(min_speed_factor), align_angle=f(np.radians(align_angle_deg)),
                          creep_speed=f(creep_speed), hold_gain=f(hold_gain), stop_tolerance=f(stop_tolerance),
                          stop_speed=f(stop_speed), stop_attitude_tol=f(np.radians(stop_attitude_tol_deg)),
                          attitude_lead=f(attitude_lead), speed_lead=f(speed_lead),
                          reject_distance=f(reject_distance), los_filter=f(los_filter),
                          slowdown_filter=f(slowdown_filter), cross_track_damping=f(cross_track_damping),
                          rate_feedforward=f(rate_feedforward), dt=f(1.0 / rate_hz), stop_dwell=f(stop_dwell),
                          arrival_std=f(arrival_std), arrival_search=f(arrival_search),
                          approach_drift=f(approach_drift),
                          turn_rate=f(np.radians(turn_rate_deg_s)), turn_accel=f(np.radians(turn_accel_deg_s2)),
                          turn_surge_hold=f(1.0 if turn_surge_hold else 0.0),
                          crawl_floor=f(1.0 if crawl_floor else 0.0))


@pytree_dataclass
class GuidanceState:
    """``k`` segment index, ``frac`` position in it (0…1), ``released`` last released stop (−1: none),
    ``turning`` (0/1), ``done`` (0/1), ``y_prev`` (3) last set-point's body y axis, ``sigma`` (3) LOS integral (m·s),
    ``e_los`` / ``e_slow`` (3) the cross-track error low-passed for the LOS law and for the slow-down (m),
    ``dwell`` (s) time held at the present stop since arriving (0 away from a stop), ``x_sp`` (3) the
    last set-point's body x axis (zeros before the first update: the estimated heading is taken),
    ``slew`` (rad/s) the turn in place's present slew rate (0 when not turning), ``fixes`` the
    estimator's landmark count last seen and ``s_fix`` (m) the estimated progress where it changed
    (the launch point before the first; the dead-reckoning budget, module docstring item 4)."""

    k: Array
    frac: Array
    released: Array
    turning: Array
    done: Array
    y_prev: Array
    sigma: Array
    e_los: Array
    e_slow: Array
    dwell: Array = 0.0
    x_sp: Array = (0.0, 0.0, 0.0)
    slew: Array = 0.0
    fixes: Array = 0.0
    s_fix: Array = 0.0


def _normalize(v, fallback):
    n = jnp.linalg.norm(v)
    return jnp.where(n > 1e-12, v / jnp.where(n > 1e-12, n, 1.0), fallback)


def quaternion_from_axes(x, y, z):
    """Unit quaternion [w, x, y, z] of the body→NED matrix with columns x, y, z (Shepperd's method)."""
    m = jnp.stack([x, y, z], axis=1)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    cands = jnp.stack([
        jnp.stack([1 + tr, m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]),
        jnp.stack([m[2, 1] - m[1, 2], 1 + m[0, 0] - m[1, 1] - m[2, 2], m[0, 1] + m[1, 0], m[0, 2] + m[2, 0]]),
        jnp.stack([m[0, 2] - m[2, 0], m[0, 1] + m[1, 0], 1 - m[0, 0] + m[1, 1] - m[2, 2], m[1, 2] + m[2, 1]]),
        jnp.stack([m[1, 0] - m[0, 1], m[0, 2] + m[2, 0], m[1, 2] + m[2, 1], 1 - m[0, 0] - m[1, 1] + m[2, 2]]),
    ])
    i = jnp.argmax(jnp.stack([tr, m[0, 0], m[1, 1], m[2, 2]]))
    q = cands[i]
    q = q / jnp.linalg.norm(q)
    return q * jnp.where(q[0] < 0, -1.0, 1.0)


def level_weight(x_d):
    """Weight of the zero-roll axis in :func:`level_attitude`: min(1, ‖ẑ × x‖ / sin 30°)."""
    return _weight_of(jnp.linalg.norm(jnp.cross(_DOWN, x_d)))


def _weight_of(sin_from_vertical):
    return jnp.clip(sin_from_vertical / 0.5, 0.0, 1.0)


def level_attitude(x_d, y_prev):
    """Set-point with body x = ``x_d`` and zero roll (y horizontal), blended to ``y_prev`` near vertical.

    Returns (q (4,), y (3,)). Weight of the zero-roll axis w = min(1, ‖ẑ × x‖ / sin 30°).
    """
    y_level = jnp.cross(_DOWN, x_d)
    s = jnp.linalg.norm(y_level)
    w = _weight_of(s)
    y_level = y_level / jnp.where(s > 1e-12, s, 1.0)
    y_tr = y_prev - jnp.dot(y_prev, x_d) * x_d
    y_tr = _normalize(y_tr, _normalize(jnp.cross(x_d, jnp.asarray([1.0, 0.0, 0.0])), jnp.asarray([0.0, 1.0, 0.0])))
    y = _normalize(w * y_level + (1.0 - w) * y_tr, y_tr)
    z = jnp.cross(x_d, y)
    return quaternion_from_axes(x_d, y, z), y


def _lerp(a, b, t):
    return a + t * (b - a)


def _heading_elevation(x):
    """(ψ, θ) of a body x axis in NED: heading about the vertical and elevation, nose up > 0."""
    return jnp.arctan2(x[1], x[0]), jnp.arctan2(-x[2], jnp.hypot(x[0], x[1]))


def _slew(x_from, x_to, rate, params: GuidanceParams):
    """One period of the turn in place (module docstring, item 4): the set-point's x axis moved from
    ``x_from`` towards ``x_to`` with ψ and θ in proportion, the slewed angle Φ = √(Δψ² + Δθ²) at the
    rate w = min(rate + a·h, ω_max, w_b), w_b (w_b + a h) / 2a = Φ the discrete form of √(2aΦ).
    Returns (x (3,), w (rad/s), ω (3, NED rad/s: the set-point's angular velocity over the
    period)); x is ``x_to`` exactly once it has arrived."""
    psi0, th0 = _heading_elevation(x_from)
    psi1, th1 = _heading_elevation(x_to)
    d_psi = jnp.remainder(psi1 - psi0 + jnp.pi, 2.0 * jnp.pi) - jnp.pi
    d_th = th1 - th0
    phi = jnp.hypot(d_psi, d_th)
    a, h = params.turn_accel, params.dt
    # the discrete braking bound: from w, steps of w h, (w − a h) h, … cover w (w + a h) / 2a ≤ Φ
    w_brake = 0.5 * (jnp.sqrt((a * h) ** 2 + 8.0 * a * phi) - a * h)
    w = jnp.minimum(jnp.minimum(rate + a * h, params.turn_rate), w_brake)
    frac = jnp.clip(w * h / jnp.maximum(phi, 1e-12), 0.0, 1.0)
    arrived = (frac >= 1.0) | (phi <= 1e-9)
    psi, th = psi0 + frac * d_psi, th0 + frac * d_th
    x = jnp.stack([jnp.cos(th) * jnp.cos(psi), jnp.cos(th) * jnp.sin(psi), -jnp.sin(th)])
    x = jnp.where(arrived, x_to, x)
    y_level = jnp.stack([-jnp.sin(psi), jnp.cos(psi), 0.0])
    omega = (frac / h) * (d_psi * _DOWN + d_th * y_level)
    return x, jnp.where(arrived, 0.0, w), omega


def guidance_step(params: GuidanceParams, state: GuidanceState, position, attitude, velocity, window: int,
                  position_std_max=np.inf, landmarks=None):
    """One guidance update (module docstring). ``position_std_max`` (m): the estimate's largest
    position 1σ, for the confirmed arrival (∞: never confirmed; a block without
    ``confirm_arrival`` passes 0); ``landmarks``: the estimator's count of accepted landmarks, for
    the dead-reckoning budget (None: no budget). Returns (state, outputs dict)."""
    ref = jax.tree_util.tree_map(jnp.asarray, params.reference)
    rows = ref.s.shape[0]
    n_last = ref.n - 1
    p = jnp.where(jnp.isfinite(position), position, ref.position[state.k])
    qn = jnp.linalg.norm(attitude)
    q = jnp.where(jnp.all(jnp.isfinite(attitude)) & (qn > 1e-9), attitude / jnp.where(qn > 1e-9, qn, 1.0),
                  jnp.asarray([1.0, 0.0, 0.0, 0.0]))
    u = jnp.where(jnp.isfinite(velocity[0]), velocity[0], 0.0)

    # 1. windowed monotone projection, gated at the next unreleased stop
    stop_lim = ref.next_stop[jnp.clip(state.released + 1, 0, rows - 1)]

    def project(idx, monotone):
        j = jnp.minimum(idx, stop_lim)
        j1 = jnp.minimum(j + 1, rows - 1)
        p0, p1 = ref.position[j], ref.position[j1]
        d = p1 - p0
        l2 = jnp.sum(d * d, axis=1)
        lam = jnp.clip(jnp.sum((p - p0) * d, axis=1) / jnp.where(l2 > 1e-18, l2, 1.0), 0.0, 1.0)
        lam = jnp.where(l2 > 1e-18, lam, 0.0)
        if monotone:
            lam = jnp.where(idx == state.k, jnp.maximum(lam, state.frac), lam)
        lam = jnp.where(j == stop_lim, 0.0, lam)
        dist2 = jnp.sum((p0 + lam[:, None] * d - p) ** 2, axis=1)
        best = jnp.argmin(dist2)
        jb, lb = j[best], lam[best]
        # an estimate farther than ``reject_distance`` across the reference cannot be inside the pipe
        t_c = _normalize(_lerp(ref.tangent[jb], ref.tangent[j1[best]], lb), ref.tangent[jb])
        e_c = p - (p0[best] + lb * d[best])
        lateral = e_c - jnp.dot(e_c, t_c) * t_c
        return jb, lb, jnp.sum(lateral * lateral) <= params.reject_distance ** 2

    jb, lb, valid = project(state.k + jnp.arange(window), True)
    # an estimate corrected BACK along the pipe (a landmark after dead reckoning that ran ahead)
    # lies behind the progress: look back over the same window, not past the last released stop
    # (so an out leg is never taken for its return leg); only when the forward projection fails
    back = jnp.maximum(state.k - window + 1 + jnp.arange(window), jnp.maximum(state.released, 0))
    jb_b, lb_b, valid_b = project(back, False)
    use_back = ~valid & valid_b
    jb, lb, valid = jnp.where(use_back, jb_b, jb), jnp.where(use_back, lb_b, lb), valid | valid_b
    # else (e.g. before the first position fix): hold the progress, steer along the tangent, no surge
    jb, lb = jnp.where(valid, jb, state.k), jnp.where(valid, lb, state.frac)
    j = jnp.minimum(jnp.where(use_back, jb, state.k) + jnp.arange(window), stop_lim)  # the read-ahead window
    # the end of segment j is the start of j + 1 (so a stop is reached when the projection gets there)
    step_on = (lb >= 1.0) & (jb < stop_lim)
    jb, lb = jnp.where(step_on, jb + 1, jb), jnp.where(step_on, 0.0, lb)
    jb1 = jnp.minimum(jb + 1, rows - 1)
    p_r = _lerp(ref.position[jb], ref.position[jb1], lb)
    t_r = _normalize(_lerp(ref.tangent[jb], ref.tangent[jb1], lb), ref.tangent[jb])
    s_r = _lerp(ref.s[jb], ref.s[jb1], lb)
    v_ref = _lerp(ref.speed[jb], ref.speed[jb1], lb)
    radius = _lerp(ref.radius[jb], ref.radius[jb1], lb)
    sign = ref.heading_sign[jb]
    e = p - p_r
    along = jnp.dot(e, t_r)
    e_perp = e - along * t_r
    # the hull cannot be farther off the centre than its centred clearance: a larger estimated
    # offset is estimation error, clamped so that it cannot command a steep dive or turn
    clearance = jnp.maximum(radius - params.hull_radius, 1e-3)
    e_norm = jnp.linalg.norm(e_perp)
    e_perp = jnp.where(valid, e_perp * jnp.minimum(1.0, clearance / jnp.maximum(e_norm, 1e-12)), 0.0)
    along = jnp.where(valid, along, 0.0)

    # lag compensation: the tangent and the speed profile read ahead along the reference (not past
    # the gating stop) by the distance covered in the attitude / surge loops' time constants
    # (interpolated over the window's samples, which end at the gating stop: a duplicate sample
    # after a stop (corner, reversal) carries the NEXT direction and must not be read early)
    s_win = ref.s[j]
    s_att = s_r + v_ref * params.attitude_lead
    t_ff = _normalize(jnp.stack([jnp.interp(s_att, s_win, ref.tangent[j, i]) for i in range(3)]), t_r)
    v_ref = jnp.minimum(v_ref, jnp.interp(s_r + v_ref * params.speed_lead, s_win, ref.speed[j]))

    # 2. line of sight (+ integral), desired body x
    def perp(v):
        return v - jnp.dot(v, t_r) * t_r

    def lowpass(prev, value, tau):  # first order, backward Euler α = h/(τ + h); kept ⟂ t as t turns
        prev = perp(prev)
        return prev + (params.dt / (tau + params.dt)) * (value - prev)

    # lateral velocity (NED, ⟂ t) from the estimated body velocity: damping of the LOS loop
    v_ned = quat.rotate(q, jnp.where(jnp.isfinite(velocity), velocity, 0.0))
    e_cmd = e_perp + params.cross_track_damping * perp(v_ned)
    e_los = jnp.where(valid, lowpass(state.e_los, e_cmd, params.los_filter), perp(state.e_los))
    e_slow = jnp.where(valid, lowpass(state.e_slow, e_perp, params.slowdown_filter), perp(state.e_slow))
    sigma = perp(state.sigma)
    lookahead = jnp.where(sign < 0, params.reverse_lookahead, params.lookahead)
    if ref.lookahead is not None:  # a per-sample lookahead (e.g. a bend's chords)
        lookahead = jnp.where(ref.lookahead[jb] > 0, ref.lookahead[jb], lookahead)
    m_dir = _normalize(lookahead * t_ff - e_los - params.integral_gain * sigma, t_r)
    x_los = sign * m_dir
    x_body = quat.rotate(q, jnp.asarray([1.0, 0.0, 0.0]))

    # 4. stops: arrive, turn in place, release
    at_stop = jb == stop_lim
    d_stop = ref.s[stop_lim] - s_r - along
    final = stop_lim >= n_last
    # the dead-reckoning budget since the last landmark (module docstring, item 4)
    s_est = s_r + along
    if landmarks is None:
        fixes, s_fix, budget = state.fixes, state.s_fix, jnp.asarray(0.0)
    else:
        count = jnp.where(jnp.isfinite(landmarks), landmarks, state.fixes)
        s_fix = jnp.where(valid & (count != state.fixes), s_est, state.s_fix)
        fixes = count
        budget = params.approach_drift * jnp.maximum(s_est - s_fix, 0.0)
    # the last stop only once the estimate is sure of it (its σ, or the budget; module docstring,
    # item 4): creep on past it until then, at most arrival_search metres of estimated travel
    std_max = jnp.where(jnp.isnan(position_std_max), jnp.inf, position_std_max)
    confirmed = (std_max <= params.arrival_std) | ((params.approach_drift > 0) & (budget <= params.arrival_std))
    past = -d_stop
    searching = final & at_stop & valid & ~confirmed & (past < params.arrival_search)
    exhausted = final & at_stop & valid & ~confirmed & ~searching
    arrived = at_stop & (jnp.abs(d_stop) < params.stop_tolerance) & (jnp.abs(u) < params.stop_speed)
    arrived = arrived & valid & (confirmed | ~final)
    # once arrived, hold the stop point for stop_dwell before turning (latched until released)
    holding = (state.turning <= 0) & (arrived | (state.dwell > 0))
    dwell = jnp.where(holding, state.dwell + params.dt, 0.0)
    turning = (state.turning > 0) | (holding & (dwell >= params.stop_dwell))
    done = (state.done > 0) | (turning & final) | exhausted
    # heading after the stop: the next sample's when it is a duplicate of the stop point (a corner
    # turned in place, the reversal at the target), else the stop's own (e.g. a fillet's start)
    nxt = jnp.minimum(stop_lim + 1, rows - 1)
    corner = (~final) & (jnp.sum((ref.position[nxt] - ref.position[stop_lim]) ** 2) < 1e-18)
    nxt = jnp.where(corner, nxt, stop_lim)
    x_turn = ref.heading_sign[nxt] * ref.tangent[nxt]
    x_prev = _normalize(jnp.asarray(state.x_sp, float), x_body)
    x_slew, slew, omega_turn = _slew(x_prev, x_turn, jnp.where(turning, state.slew, 0.0), params)
    x_d = jnp.where(turning, x_slew, x_los)
    alpha = jnp.arccos(jnp.clip(jnp.dot(x_body, x_d), -1.0, 1.0))
    alpha_turn = jnp.arccos(jnp.clip(jnp.dot(x_body, x_turn), -1.0, 1.0))
    slewed = jnp.all(x_slew == x_turn)
    release = turning & ~final & slewed & (alpha_turn < params.stop_attitude_tol)

    # 3. speed with the off-centre and misalignment slow-down
    f_r = jnp.clip(1.0 - (jnp.linalg.norm(e_slow) / clearance) ** 2, 0.0, 1.0)
    f_a = jnp.clip(1.0 - (alpha / params.align_angle) ** 2, 0.0, 1.0)
    factor = params.min_speed_factor + (1.0 - params.min_speed_factor) * f_r * f_a
    v = v_ref * factor
    hold = params.hold_gain * d_stop
    v = jnp.where(d_stop > 0, jnp.maximum(v, jnp.minimum(params.creep_speed, hold)),
                  jnp.maximum(hold, -params.creep_speed))
    wary = final & (d_stop > 0) & (d_stop < budget)
    # the blind creep onto the last stop (inside the budget or past it, unconfirmed): the stop's
    # distance is the estimate's, so creep at the creep speed rather than slow down by the hold law
    # (a bounded estimate waits just before the end's landmark); the surge loop's crawl floor too
    blind = final & ~confirmed & (wary | searching)
    v = jnp.where(wary, jnp.minimum(v, params.creep_speed), v)
    v = jnp.where(blind, params.creep_speed, v)
    v = jnp.where(turning | done | ~valid, 0.0, v)
    surge = sign * v

    # 5. rate feed-forward: the set-point's x axis turns with the (lead) tangent, ω = v t × dt/ds
    # (the direction of travel along +s is the same for both heading signs), in the body frame
    # (a forward difference: the window starts at the current sample, it cannot look back)
    ds = _FF_STEP
    t_plus = jnp.stack([jnp.interp(s_att + ds, s_win, ref.tangent[j, i]) for i in range(3)])
    omega_ned = v * jnp.cross(t_ff, (t_plus - t_ff) / ds)
    omega_ned = params.rate_feedforward * omega_ned

    # near the vertical the roll follows the reference's roll axis (the exit pipe's level axis,
    # turning along the vertical run), whose own rate is fed forward with the blend's weight
    if ref.roll_axis is not None:
        hint = _lerp(ref.roll_axis[jb], ref.roll_axis[jb1], lb)
        y_plus = jnp.stack([jnp.interp(s_r + ds, s_win, ref.roll_axis[j, i]) for i in range(3)])
        omega_ned = omega_ned + (1.0 - level_weight(x_d)) * v * jnp.cross(hint, y_plus) / ds
    else:
        hint = state.y_prev
    omega_ned = jnp.where(turning, omega_turn, omega_ned)
    omega_ff = jnp.where(done | ~valid, 0.0, quat.rotate_inverse(q, omega_ned))
    q_sp, y_new = level_attitude(x_d, hint)

    # ILOS integral at the LOS loop's own rate |v|/Δ (so k_i is a fraction of the loop bandwidth
    # at every speed; a fixed-rate integral sits at the crossover of a slow reverse leg)
    moving = (~turning) & (v_ref > params.creep_speed)
    sigma_new = sigma + jnp.where(moving, params.dt * v / lookahead, 0.0) * e_perp
    lim = params.integral_limit / jnp.maximum(params.integral_gain, 1e-12)
    sn = jnp.linalg.norm(sigma_new)
    sigma_new = sigma_new * jnp.minimum(1.0, lim / jnp.maximum(sn, 1e-12))

    new_state = GuidanceState(
        k=jnp.where(release, stop_lim + 1, jb).astype(jnp.int32),
        frac=jnp.where(release, 0.0, lb),
        released=jnp.where(release, stop_lim, state.released).astype(jnp.int32),
        turning=jnp.where(turning & ~release, 1.0, 0.0),
        done=jnp.where(done, 1.0, 0.0),
        y_prev=y_new,
        sigma=sigma_new,
        e_los=e_los,
        e_slow=e_slow,
        dwell=jnp.where(turning, 0.0, dwell),
        x_sp=x_d,
        slew=jnp.where(turning & ~release, slew, 0.0),
        fixes=fixes,
        s_fix=s_fix,
    )
    outputs = {
        "attitude_setpoint": q_sp,
        "surge_setpoint": surge,
        "stick": jnp.zeros(4),
        "wrench": jnp.zeros(6),
        "progress": s_r,
        "reference_position": p_r,
        "reference_tangent": t_r,
        "cross_track": e_perp,
        "speed_limit": v,
        "phase": jnp.where(done, 2.0, ref.leg[jb]),
        "done": jnp.where(done, 1.0, 0.0),
        "turning": jnp.where(turning & ~release, 1.0, 0.0),
        "surge_hold": jnp.where(turning & ~release & ~done, params.turn_surge_hold, 0.0),
        # creeping onto the last stop on dead reckoning (item 4): the surge loop's crawl floor
        "surge_crawl": jnp.where(blind & ~turning & ~done, params.crawl_floor, 0.0),
        "heading_error": alpha,
        "rate_feedforward": omega_ff,
        "searching": jnp.where(searching & ~done, 1.0, 0.0),
        "arrival_confirmed": jnp.where(confirmed, 1.0, 0.0),
        "approach_budget": budget,
        "pipe_radius": radius,
    }
    return new_state, outputs


_XYZ = ("n", "e", "d")
_FF_STEP = 0.02  # m, forward difference of the reference tangent for the rate feed-forward
OUTPUT_LABELS = {
    "attitude_setpoint": ("w", "x", "y", "z"),
    "stick": ("surge", "roll", "pitch", "yaw"),
    "wrench": ("X", "Y", "Z", "K", "M", "N"),
    "reference_position": _XYZ,
    "reference_tangent": _XYZ,
    "cross_track": _XYZ,
    "rate_feedforward": ("p", "q", "r"),
}


@dataclass(frozen=True)
class GuidanceBlock(Block):
    """Pipe-network guidance (module docstring). Params: :class:`GuidanceParams`.

    Outputs: ``attitude_setpoint`` (4, body→NED), ``surge_setpoint`` (m/s, signed), ``stick`` (4,
    zeros), ``wrench`` (6, zeros: the world forces are the plant's), ``progress`` (m),
    ``reference_position`` (3), ``reference_tangent`` (3), ``cross_track`` (3, NED m),
    ``speed_limit`` (m/s, the commanded speed magnitude), ``phase`` (0 out, 1 return, 2 done),
    ``done`` (0/1), ``turning`` (0/1, turning in place at a stop), ``surge_hold`` (0/1: the surge
    loop's feedback held while turning, ``turn_surge_hold``), ``surge_crawl`` (0/1: the surge
    loop's crawl floor while creeping onto an unconfirmed last stop, ``crawl_floor``, item 4),
    ``heading_error`` (rad, body x to
    the desired direction), ``pipe_radius`` (m, the map's wall radius at the reference point the
    estimate projects to: what a model of the local pipe needs, e.g. the velocity estimator's
    blockage drag); with ``confirm_arrival`` also ``searching`` (0/1, creeping on to
    confirm the arrival) and ``arrival_confirmed`` (0/1, the estimate's largest position σ within
    ``arrival_std``, or the dead-reckoning budget, item 4); with ``drift_budget`` also ``approach_budget`` (m, module docstring item 4).
    ``window``: samples searched per update (must cover the distance travelled in one period at
    the reference spacing; 64 = 0.64 m at 1 cm). ``confirm_arrival``: read ``position_std_max``
    and confirm the last stop with it (module docstring, item 4); without it every arrival is
    taken as confirmed. ``drift_budget``: read ``landmarks`` and creep over the dead-reckoning
    budget before the final stop (item 4).
    """

    rate_hz: float | None = 50.0
    window: int = 64
    confirm_arrival: bool = False
    drift_budget: bool = False
    output_labels: dict = field(default_factory=lambda: dict(OUTPUT_LABELS), compare=False, hash=False)

    @property
    def inputs(self) -> tuple[str, ...]:
        return (("position", "attitude", "velocity") + (("position_std_max",) if self.confirm_arrival else ())
                + (("landmarks",) if self.drift_budget else ()))

    def init(self, params: GuidanceParams, key):
        return GuidanceState(k=jnp.asarray(0, jnp.int32), frac=jnp.asarray(0.0), released=jnp.asarray(-1, jnp.int32),
                             turning=jnp.asarray(0.0), done=jnp.asarray(0.0), y_prev=jnp.asarray([0.0, 1.0, 0.0]),
                             sigma=jnp.zeros(3), e_los=jnp.zeros(3), e_slow=jnp.zeros(3), dwell=jnp.asarray(0.0),
                             x_sp=jnp.zeros(3), slew=jnp.asarray(0.0), fixes=jnp.asarray(0.0), s_fix=jnp.asarray(0.0))

    def step(self, params: GuidanceParams, state: GuidanceState, inputs, t):
        x = {k: jnp.broadcast_to(jnp.asarray(v, dtype=float), _SHAPES[k]) for k, v in inputs.items()}
        state, out = guidance_step(params, state, x["position"], x["attitude"], x["velocity"], self.window,
                                   x["position_std_max"] if self.confirm_arrival else 0.0, x.get("landmarks"))
        # what a block without the option does not read it does not report
        hidden = (() if self.confirm_arrival else ("searching", "arrival_confirmed")) + (
            () if self.drift_budget else ("approach_budget",))
        return state, {k: v for k, v in out.items() if k not in hidden}
