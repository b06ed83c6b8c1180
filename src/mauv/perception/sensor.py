"""Structured-light localisation block for the SITL loop (thesis §8.1.2 cone–cylinder, §8.1.4).

:class:`StructuredLightFix` replaces the generic :class:`~mauv.sensors.position.PositionSensor`
("position" in the SITL) with an in-pipe fix made by the perception chain: it synthesises what the
camera sees of the projector rings on the pipe wall, solves the cone–cylinder pose
(:func:`mauv.perception.pose_pipe.pipe_pose`) and turns the measured radial offset into a NED
position fix, and — where a ring reaches the end of the straight — the along-pipe position from
the landmark (:mod:`mauv.perception.landmarks`). Same outputs as the position sensor (``position``
(3, NED, m), ``attitude`` (4, zeros: no attitude fix), ``count``, ``stamp`` (s)), plus
``reliable`` (0/1: the radial part is measured), ``reason`` (bit mask, :func:`describe_reason`),
``offset_measured`` (3, NED, m), ``map_axis`` (3, NED), ``along_valid`` (0/1), ``along_std`` (m),
``along_reason`` and ``points``: the estimator fuses the radial part, the along part only when
``along_valid`` (with 1σ ``along_std``).

Inputs: ``position`` (3) and ``attitude`` (4) — the TRUE plant pose (body origin in NED, body→NED
quaternion), used ONLY to synthesise the image; ``estimate_position`` (3, nav.position),
``estimate_attitude`` (4, ekf.attitude), ``estimate_velocity`` and ``estimate_velocity_std`` (3,
body, nav.velocity/velocity_std), ``estimate_attitude_std`` (3, rad: ekf.attitude_std, roll,
pitch, yaw 1σ) — the ESTIMATES, the only state the matching and the NED conversion use.

One camera frame (every 1/rate_hz s)
------------------------------------
1. *Truth → wall.* The true camera pose (:func:`~mauv.perception.camera.camera_pose_world`:
   ``R_wc = R(q) R_bc``, centre ``c = p + R(q) t_bc``). The local wall is the winning primitive of
   :func:`mauv.world.geometry.query` at the true CAMERA CENTRE (the optical centre, not the body
   origin: it is the point the light is seen from). A ``straight`` round pipe is a cylinder
   (origin o, unit axis e₁, radius r₀, length L), an ``arc`` (bend) a torus tube
   (:mod:`mauv.perception.pose_bend`); a ``cone`` (reducer) or ``box`` (chamber/channel)
   primitive, or a camera centre out of the water (clearance ≤ 0), gives no image
   (:data:`NOT_STRAIGHT`, :data:`OUT_OF_WATER`).
2. *Rings.* Each projector (apex, axis, half-angle in the body frame, precomputed in the camera
   frame ``apex_c = R_bcᵀ(apex_b − t_bc)``, ``axis_c = R_bcᵀ axis_b``) lights ``n_pts`` generators
   at equal azimuths; :func:`~mauv.perception.synthetic.ring_on_cylinder` gives their exact
   crossings with the (infinite) cylinder, in the camera frame — in a bend
   :func:`~mauv.perception.pose_bend.ring_on_tube` their first exits from the (full) torus tube,
   kept where the camera's ray leaves the tube at that point (the inner wall can hide light).
   A point is kept when (a) the
   network's wall there lies within τ = ``consistency_m`` of that cylinder, |clearance| ≤ τ
   (:func:`mauv.world.geometry.clearance`, the union of all primitives: the detector keeps light
   that fits the pipe's cylinder — past a bend's joint it stays on the tangent torus for a while,
   on a collinear continuation for ever; into a tee's branch opening, a cone or past the end dome
   it leaves), and (b) inside the lens' field and on the image. These are the ridge centres a
   perfect detector would report; then N(0, σ_px²) pixel noise on u and v (project → perturb →
   unproject, :func:`mauv.perception.pose_study.pixel_noise`), so the angular noise has the
   fisheye's local, anisotropic scale. Cropped rings give partial arcs that the solver flags
   (PARTIAL_ARC, TOO_FEW_POINTS).
3. *Pose.* The solver assumes the bore r₀ of the map's straight the ESTIMATED camera centre
   ``p̂ + R(q̂) t_bc`` is in; where it is in none (a cone, a bend, past an end), the bore of the
   last reliable pose (the nearest straight there may be the next bore's).
   :func:`~mauv.perception.pose_pipe.pipe_pose` (fixed iteration counts), initial axis the
   previous frame's axis when that frame was reliable (else the mean projector axis) →
   camera-frame pipe axis, radial offset, ``reliable``/``reason``.
   :func:`~mauv.perception.pose_pipe.pipe_pose_body` gives the BODY ORIGIN's radial offset from the
   measured axis in body axes, ``offset_b`` (its UNOBSERVABLE bit — roll in a vertical pipe — does
   not concern the offset and is ignored). A frame is lost with probability
   ``dropout_probability`` (:data:`DROPPED`; glare, bubbles).
3b. *In a bend.* When the ESTIMATED camera centre's nearest primitive is an arc, the cone–torus
   pose :func:`~mauv.perception.pose_bend.bend_pose` runs instead (started from the estimate; the
   heading about the bend's normal e₃ and the roll are the estimate's): the camera's position in
   the bend's cross-section, its angle φ along the bend and its tilt out of the bend plane. The
   body origin ``p = c − R_wc R_bcᵀ t_bc`` is the fix, free along the bend's tangent at it (the
   ``map_axis``), and it measures along that tangent too (``along_valid``, :func:`_bend_fix`):
   1σ = ρ·√(σ_φ² + n σ_ε²), σ_ε the attitude estimate's 1σ about e₃ (input
   ``estimate_attitude_std``: a heading error ε turns the solution rigidly by ε about the bend's
   axis), n = ``attitude_error_frames`` (the frames over which that error is correlated, so that
   it is not averaged away). The fit is checked against the map: the torus is the wall only
   inside the bend's sector, so where more than :data:`MAX_OFF_MAP_FRACTION` of its points lie
   more than τ + :data:`MAP_TOLERANCE_M` from the network's wall it is rejected
   (``INCONSISTENT``: the rings lie on the next straight — the camera has left the bend or not
   entered it yet; such fits are otherwise "good", 4.6 against 3.85 mrad RMS, and hold the
   estimate 43 mm or more back). A bend fit that fails falls back to the straight's steps 3–5
   (the estimate may lag into a bend the camera has left).
4. *Radial fix in NED (estimates only).* Map matching: among the map's straights of that bore,
   those parallel (within :data:`MAX_AXIS_MISMATCH_RAD`) to the measured axis turned to NED with
   q̂, the one whose wall is nearest the estimated camera centre — it may lie up to
   :data:`MATCH_DISTANCE_M` outside it, e.g. still in a bend while the camera sees the next
   straight (else :data:`ESTIMATE_NOT_STRAIGHT`). With its origin o and axis e₁::

       foot   = o + ((p̂ − o)·e₁) e₁                     (the estimate's foot point on the map axis)
       δ_ned  = (I − e₁e₁ᵀ) R(q̂) offset_b               (measured radial offset, NED, ⟂ map axis)
       fix    = foot + δ_ned

   Its along-axis component carries no information (it is the estimate's own): the estimator
   must take the fix as free along ``map_axis`` (``VelocityEstimator(position_free_axis=True)``),
   or it reads its own prediction as a measurement. Before the first fix has been delivered the
   reference position p̂ is ``start_position`` when ``use_start`` is 1 (the estimator has no
   position yet), so the first fix is anchored at the launch point.
5. *Along the pipe (landmarks, estimates only).* :mod:`mauv.perception.landmarks`: from this
   frame's pose if reliable, else the last reliable one (≤ ``landmarks.MAX_POSE_AGE_S`` old), the
   rings' generators are predicted on the measured cylinder; those the camera should see but the
   detector lost, matched against where the MAP (end of the estimate's straight ahead, in the
   direction of the measured axis through q̂) loses them, bracket the camera's position along the
   straight, with the previous frame's generators shifted by the ESTIMATED travel when that frame
   measured nothing. A consistent bracket no wider than ``landmarks.MAX_BRACKET_M``, putting the
   body origin within ``landmarks.MAX_OFFSET_M`` of the estimate along the straight, gives
   ``along_valid`` and ``along_std``; then the fix's along component is the landmark's
   ``o + s_body e₁`` (body origin). A frame with an along fix but no reliable radial pose gives a
   fix whose radial part is the estimate's own (``reliable`` 0: the estimator must not fuse it).
   Where no landmark is measured but the ESTIMATED camera is past the point where the light that
   is still on the wall would leave the map, the fix's along component is that point instead — a
   one-sided bound (``along_bound`` its 1σ, ``map_axis`` pointing ahead; landmarks, step 6).
6. *Latency.* The fix of frame k (stamped with its frame time t_k) is delivered at frame
   k + ``latency_steps`` (default one frame), exactly as the position sensor delivers (a queue in
   the state); the estimator compensates the delay with its ``stamp``. ``count`` advances when the
   delivered frame has a radial or an along fix (a landmark or a bound); ``reliable``, ``reason``,
   ``along_valid``, ``along_std``, ``along_reason`` describe the frame that reached the output at this update;
   ``position``, ``stamp``, ``map_axis`` hold the last delivered fix, ``offset_measured`` the last
   radial one.

Every step is NaN-free: invalid ring points are replaced by a dummy bearing before the solver,
every solver output is selected with ``where`` before it enters the state, and non-finite inputs
(truth or estimate) give a flagged frame (:data:`BAD_INPUT`). Rate: :data:`FRAME_RATE_HZ`, the
camera frame rate nearest to 30 Hz that divides the SITL's 1 kHz base tick (1000/33 Hz; 30 Hz
itself is not a whole number of 1 ms ticks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from mauv.core import quaternion as quat
from mauv.core.pytree import pytree_dataclass, replace, static_field
from mauv.perception import camera as cam_mod
from mauv.perception import pose_common as pc
from mauv.perception import landmarks as lm
from mauv.perception import pose_bend, pose_pipe, pose_study, synthetic
from mauv.sensors.base import SensorBlock, split
from mauv.world import geometry as geo

Array = Any

FRAME_RATE_HZ = 1000.0 / 33.0
"""Default camera frame rate (Hz): the rate nearest 30 fps that is the 1 kHz base rate / an integer."""
DEFAULT_POINTS_PER_RING = 150
DEFAULT_SIGMA_PX = 0.5
MAX_AXIS_MISMATCH_RAD = math.radians(10.0)
"""The measured pipe axis (through the estimated attitude) must lie within this of the map straight's
axis for it to match (rad)."""
MATCH_DISTANCE_M = 0.3
"""The estimated camera centre may lie this far outside the matched straight's wall (m: its round-capped
cylinder), e.g. still in a bend while the camera already sees the next straight."""
ATTITUDE_ERROR_CORRELATION_S = 1.0
"""Assumed correlation time (s) of the attitude estimate's heading error: a bend's along fixes
(:func:`_bend_fix`) carry that error, so each frame's share is inflated by √(frames in this time)
— an assumption (the attitude EKF's heading error wanders over seconds), not a measured value."""
DEFAULT_ATTITUDE_STD_RAD = math.radians(1.0)
"""The attitude estimate's 1σ per Euler angle (rad) when :func:`measure` is not given one."""
MAX_BEND_ALONG_STD_M = 0.05
"""A bend's along fix is delivered only when its 1σ (m) is below this."""
MAP_TOLERANCE_M = 0.0005
"""A bend fit's wall point is off the map when the network's wall lies more than τ + this (m: the
fit's own error, ≤ 0.1 mm at σ = 0.5 px, with margin) from it."""
MAX_OFF_MAP_FRACTION = 0.03
"""A bend fit with more of its points off the map than this fraction is rejected (INCONSISTENT)."""

R1_PIPE_RIG: pose_study.Rig = pose_study.r1_pipe_rig()
"""The contract's "r1_pipe" rig (fisheye 640×480 at t_bc = (0.085, 0, 0) looking forward, rings
"near" 50° from (0.030, 0, 0) and "far" 35° from (0.045, 0, 0)). Its numbers live in ONE place,
the shipped rig file ``mauv/data/perception/r1_pipe.toml`` (via
:func:`mauv.perception.pose_study.r1_pipe_rig`); pass another rig to
:func:`structured_light_params` to fly a different one."""

# --- reason bits of the sensor (above the pose solver's bits, pose_common) -----------------------
NOT_STRAIGHT = 1 << 12
OUT_OF_WATER = 1 << 13
ESTIMATE_NOT_STRAIGHT = 1 << 14
DROPPED = 1 << 15
BAD_INPUT = 1 << 16
NO_FRAME = 1 << 17
_SENSOR_REASONS = {
    NOT_STRAIGHT: "the camera is not in a round pipe (straight or bend) but in a reducer or a box: no ring model",
    OUT_OF_WATER: "the camera centre is not in the water (clearance <= 0)",
    ESTIMATE_NOT_STRAIGHT: "no straight of the map parallel to the measured axis near the estimated camera position",
    DROPPED: "frame lost (random dropout)",
    BAD_INPUT: "non-finite true pose or estimate input",
    NO_FRAME: "no frame has reached the output yet (latency)",
}


def describe_reason(code: int) -> str:
    """Words for a :class:`StructuredLightFix` reason bit mask ('reliable' for 0): the sensor's own
    bits (:data:`NOT_STRAIGHT` …) and the pose solver's (:func:`mauv.perception.pose_common.describe_reason`)."""
    return pc.describe_bits(code, _SENSOR_REASONS, rest=pc.describe_reason)


@pytree_dataclass
class StructuredLightParams:
    """Parameters of :class:`StructuredLightFix` (build with :func:`structured_light_params`).

    ``camera`` (:class:`~mauv.perception.camera.Camera`, with its mount R_bc, t_bc); projectors in
    the BODY frame ``apex_b`` (K, 3) m, ``axis_b`` (K, 3) unit, ``half_angle`` (K,) rad, and the same
    in the CAMERA frame ``apex_c``, ``axis_c`` (derived once); ``geometry`` the world's
    :class:`~mauv.world.geometry.WorldGeometry`; ``sigma_px`` pixel noise (px, 1σ on u and v);
    ``dropout_probability``; ``start_position`` (3, NED, m) and ``use_start`` (0/1): the along-axis
    reference before the first delivered fix; ``consistency_m`` τ (m): the detector reports light
    whose wall lies within τ of the pipe's cylinder (:mod:`mauv.perception.landmarks`);
    ``attitude_error_frames`` the frames over which the attitude estimate's error is correlated
    (:data:`ATTITUDE_ERROR_CORRELATION_S` × frame rate; a bend's along σ). Static: ``n_pts`` generators per ring and the
    solver's :class:`~mauv.perception.pose_common.PoseLimits`.
    """

    camera: Any
    apex_b: Any
    axis_b: Any
    half_angle: Any
    apex_c: Any
    axis_c: Any
    geometry: Any
    sigma_px: Any
    dropout_probability: Any
    start_position: Any
    use_start: Any
    consistency_m: Any = lm.DEFAULT_CONSISTENCY_M
    attitude_error_frames: Any = FRAME_RATE_HZ * ATTITUDE_ERROR_CORRELATION_S
    n_pts: int = static_field(default=DEFAULT_POINTS_PER_RING)
    limits: pc.PoseLimits = static_field(default=pc.DEFAULT_LIMITS)


def _ring_visibility(cam, apex_c, axis_c, beta, radius, n=720):
    """Fraction of each ring's generators visible (field and image) with the camera centred and
    aligned in a straight pipe of ``radius`` (pipe axis = body x)."""
    R_bc, t_bc = np.asarray(cam.R_bc), np.asarray(cam.t_bc)
    pipe_axis_c = R_bc.T @ np.array([1.0, 0.0, 0.0])
    centre_c = R_bc.T @ (-t_bc)
    out = []
    for k in range(len(beta)):
        pts, ok = synthetic.ring_on_cylinder(apex_c[k], axis_c[k], beta[k], centre_c, pipe_axis_c, radius, n)
        b = synthetic.bearings_from_points(np.where(ok[:, None], pts, 1.0))
        vis, _ = pose_study.visible(b, cam)
        out.append(float(np.mean(np.asarray(ok) & np.asarray(vis))))
    return np.array(out)


def sight_inset(rig, network, node: str, clearance: float, n: int = 72) -> float:
    """How far (m) inside open end ``node`` of ``network`` the body origin of a hull centred and
    aligned on the end's pipe axis must stop for every generator of every ring of ``rig`` (a
    :class:`mauv.perception.rig.Rig`) to still light the pipe's wall, with ``clearance`` (m) of
    travel to spare (negative: the far ring's light has left the pipe that much before the stop —
    the end's landmark comes just before it): the rings' farthest reach ahead of the body origin at
    the pipe's radius (:func:`mauv.perception.synthetic.ring_on_cylinder`, every cone of the rig),
    less how far past the node the MAP still keeps the first generator's light
    (:func:`mauv.perception.landmarks.departure`: the end dome's √(2rτ + τ²)), plus ``clearance``.
    A stop nearer the end leaves the camera nothing to see — in the lab's 300 mm chamber the rings
    reach 0.26 m ahead of the body origin, past the mission's 0.115 m target inset, and its stop
    was dead-reckoned (docs/perception.md)."""
    graph = network.graph
    if node not in graph.nodes or graph.degree(node) != 1:
        raise ValueError(f"sight_inset: {node!r} is not an open end of world {network.name!r}")
    if not np.isfinite(clearance):
        raise ValueError(f"sight_inset: clearance = {clearance}: must be a finite number (m)")
    (other,) = graph.neighbors(node)
    index, forward = network.route_primitives([other, node])[-1]
    prim = network.primitives[index]
    radius = prim.r1 if forward else prim.r0
    reach = 0.0
    for k in range(len(rig.half_angle)):
        pts, ok = synthetic.ring_on_cylinder(np.asarray(rig.apex_b[k], float), np.asarray(rig.axis_b[k], float),
                                             float(rig.half_angle[k]), np.zeros(3), np.array([1.0, 0.0, 0.0]),
                                             radius, n)
        if np.any(np.asarray(ok)):
            reach = max(reach, float(np.max(np.asarray(pts)[np.asarray(ok), 0])))
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    radial = radius * (np.cos(phi)[:, None] * prim.e2 + np.sin(phi)[:, None] * prim.e3)
    f_star = lm.departure(network.geometry, jnp.asarray(prim.origin), jnp.asarray(prim.e1),
                          prim.length if forward else 0.0, 1.0 if forward else -1.0, jnp.asarray(radial),
                          lm.DEFAULT_CONSISTENCY_M)
    return reach - float(jnp.min(f_star)) + clearance


def structured_light_params(
    rig: pose_study.Rig | None = None,
    geometry: geo.WorldGeometry | None = None,
    *,
    n_pts: int = DEFAULT_POINTS_PER_RING,
    sigma_px: float = DEFAULT_SIGMA_PX,
    dropout_probability: float = 0.0,
    start_position: Any = None,
    nominal_radius_m: float | None = None,
    consistency_m: float = lm.DEFAULT_CONSISTENCY_M,
    attitude_error_correlation_s: float = ATTITUDE_ERROR_CORRELATION_S,
    frame_rate_hz: float = FRAME_RATE_HZ,
    limits: pc.PoseLimits = pc.DEFAULT_LIMITS,
) -> StructuredLightParams:
    """Validated :class:`StructuredLightParams` for ``rig`` (default :data:`R1_PIPE_RIG`) in the
    world ``geometry`` (required: e.g. ``load_world("straight").geometry``).

    ``start_position`` (3, NED, m; e.g. the mission's launch point): the along-axis reference
    until the first fix is delivered (None: the estimate from the start); ``consistency_m`` the
    detector's τ (m); ``attitude_error_correlation_s`` and ``frame_rate_hz`` (the block's rate)
    give ``attitude_error_frames``. Load-time checks, each a
    ``ValueError`` naming the key, the value and what is allowed: K ≥ limits.min_rings projectors
    with unit axes and half-angles in (0°, 90°); ``n_pts`` ≥ limits.min_points; σ_px ≥ 0;
    dropout in [0, 1); a world with at least one straight round pipe; and that the camera sees its
    own light — τ in (0, 5 mm]; every ring ≥ 99 % visible (field of view and image) with the vehicle centred in
    the pipe of ``nominal_radius_m`` if given, and in at least one of the world's straight pipes.
    """
    rig = R1_PIPE_RIG if rig is None else rig
    if geometry is None:
        raise ValueError("geometry: required (the world's WorldGeometry, e.g. load_world('straight').geometry)")
    cam = rig.camera
    problems = []
    apex_b = np.asarray(rig.apex_b, dtype=float)
    axis_b = np.asarray(rig.axis_b, dtype=float)
    beta = np.asarray(rig.half_angle, dtype=float).reshape(-1)
    K = beta.shape[0]
    if apex_b.shape != (K, 3) or axis_b.shape != (K, 3):
        raise ValueError(f"projectors: apex_b {apex_b.shape}, axis_b {axis_b.shape}, half_angle {beta.shape}: "
                         "must be (K, 3), (K, 3), (K,)")
    if K < limits.min_rings:
        problems.append(f"projectors: got {K}: the cone–cylinder pose needs at least {limits.min_rings} rings")
    norms = np.linalg.norm(axis_b, axis=1)
    for k in np.flatnonzero(~(np.abs(norms - 1.0) < 1e-6)):
        problems.append(f"axis_b[{k}]: got {axis_b[k].tolist()} (norm {norms[k]:.6g}): must be a unit vector")
    for k in np.flatnonzero(~((beta > 0.0) & (beta < 0.5 * math.pi))):
        problems.append(f"half_angle[{k}]: got {beta[k]:.6g} rad: allowed (0, π/2)")
    if not (isinstance(n_pts, int) and n_pts >= limits.min_points):
        problems.append(f"n_pts: got {n_pts!r}: must be an integer >= {limits.min_points} (limits.min_points)")
    if not (math.isfinite(sigma_px) and sigma_px >= 0.0):
        problems.append(f"sigma_px: got {sigma_px!r}: must be a finite number >= 0 (px)")
    if not (0.0 <= dropout_probability < 1.0):
        problems.append(f"dropout_probability: got {dropout_probability!r}: allowed [0, 1)")
    if not (isinstance(consistency_m, (int, float)) and math.isfinite(consistency_m) and 0.0 < consistency_m <= 0.005):
        problems.append(f"consistency_m: got {consistency_m!r}: allowed (0, 0.005] m (the detector's cylinder-consistency τ)")
    if not (math.isfinite(attitude_error_correlation_s) and attitude_error_correlation_s >= 0.0):
        problems.append(f"attitude_error_correlation_s: got {attitude_error_correlation_s!r}: must be a finite number >= 0 (s)")
    if not (math.isfinite(frame_rate_hz) and frame_rate_hz > 0.0):
        problems.append(f"frame_rate_hz: got {frame_rate_hz!r}: must be a finite number > 0 (Hz)")
    rows = geometry.rows
    kinds = np.asarray(rows.kind).astype(int)
    straight_radii = sorted({float(r) for r, k in zip(np.asarray(rows.r0), kinds) if k == geo.STRAIGHT})
    if not straight_radii:
        problems.append("geometry: has no straight round pipe: the structured-light fix can never measure")
    if start_position is not None:
        sp = np.asarray(start_position, dtype=float)
        if sp.shape != (3,) or not np.all(np.isfinite(sp)):
            problems.append(f"start_position: got {start_position!r}: must be 3 finite numbers (NED, m)")
    if problems:
        raise ValueError("invalid structured-light sensor: " + "; ".join(problems))

    R_bc, t_bc = np.asarray(cam.R_bc), np.asarray(cam.t_bc)
    apex_c = (apex_b - t_bc) @ R_bc  # R_bcᵀ (apex_b − t_bc)
    axis_c = axis_b @ R_bc
    names = tuple(rig.names) if rig.names else tuple(str(k) for k in range(K))
    if nominal_radius_m is not None:
        vis = _ring_visibility(cam, apex_c, axis_c, beta, nominal_radius_m)
        bad = [f"{names[k]}: {100 * v:.0f} % visible" for k, v in enumerate(vis) if v < 0.99]
        if bad:
            raise ValueError(f"nominal_radius_m: got {nominal_radius_m:g} m: the camera cannot see its own light "
                             f"there ({', '.join(bad)}; allowed: every ring >= 99 % in the field of view and image)")
    seen = {r: _ring_visibility(cam, apex_c, axis_c, beta, r) for r in straight_radii}
    if not any(np.all(v >= 0.99) for v in seen.values()):
        detail = "; ".join(f"r = {1e3 * r:g} mm: " + ", ".join(f"{names[k]} {100 * v[k]:.0f} %" for k in range(K))
                           for r, v in seen.items())
        raise ValueError(f"rig: the camera cannot see its own light in any straight pipe of this world ({detail}); "
                         "allowed: every ring >= 99 % in the field of view and image in at least one pipe")
    f = np.float64
    return StructuredLightParams(
        camera=cam, apex_b=apex_b, axis_b=axis_b / norms[:, None], half_angle=beta, apex_c=apex_c,
        axis_c=axis_c / np.linalg.norm(axis_c, axis=1, keepdims=True), geometry=geometry,
        sigma_px=f(sigma_px), dropout_probability=f(dropout_probability),
        start_position=np.zeros(3) if start_position is None else np.asarray(start_position, dtype=float),
        use_start=f(0.0 if start_position is None else 1.0), consistency_m=f(consistency_m),
        attitude_error_frames=f(max(1.0, attitude_error_correlation_s * frame_rate_hz)), n_pts=int(n_pts),
        limits=limits,
    )


# --- the measurement -------------------------------------------------------------------------------


def _jax_geometry(geometry):
    """The geometry with JAX leaves (a closure over NumPy params must index with traced points)."""
    return jax.tree.map(jnp.asarray, geometry)


def _straight(geometry, point):
    """Winning primitive at ``point`` (NED): ``(is_straight, in_water, origin, e1, length, r0, index)``."""
    geometry = _jax_geometry(geometry)
    q = geo.query(geometry, point)
    rows = geometry.rows
    i = q.primitive
    return (rows.kind[i] == geo.STRAIGHT, q.clearance > 0.0, rows.origin[i], rows.e1[i], rows.length[i],
            rows.r0[i], i)


def ring_points(camera, apex_c, axis_c, half_angle, geometry, n_pts: int, p_true, q_true,
                consistency_m=lm.DEFAULT_CONSISTENCY_M, bends: bool = False):
    """The exact ridge points of one frame seen from the TRUE pose (steps 1–2 of the module
    docstring, before the pixel noise): a reusable ring synthesis for any rig.

    ``camera`` (:class:`~mauv.perception.camera.Camera` with its mount: gives the camera pose and
    decides visibility — field of view and image); ``apex_c`` (K, 3) m, ``axis_c`` (K, 3) unit,
    ``half_angle`` (K,) rad: the cones in the CAMERA frame; ``geometry`` the world's
    :class:`~mauv.world.geometry.WorldGeometry`; ``n_pts`` (static) generators per ring at equal
    azimuths; ``p_true`` (3, NED m) body origin, ``q_true`` (4, body→NED); ``consistency_m`` τ: a
    point is reported when the network's wall there is within τ of the pipe's cylinder
    (:mod:`mauv.perception.landmarks`); ``bends`` (static): also synthesise the rings in a bend —
    each generator ray to its first exit from the bend's torus tube, kept where the camera's own
    ray leaves the tube there (:mod:`mauv.perception.pose_bend`) and the network's wall lies within
    τ of the torus — else a bend is :data:`NOT_STRAIGHT` like a reducer or a box. Pure JAX.

    Returns ``(bearings (K·n, 3) exact unit camera-frame bearings, ring (K·n,) int, mask (K·n,),
    reason (int32: NOT_STRAIGHT | OUT_OF_WATER or 0), radius r₀ of the local pipe)``. Masked-out
    entries carry a finite dummy bearing (the optical axis).
    """
    R_wc, c = cam_mod.camera_pose_world(camera, p_true, q_true)
    straight, wet, o, e1, length, r0, index = _straight(geometry, c)
    rows = _jax_geometry(geometry).rows
    n = n_pts
    K = jnp.shape(half_angle)[0]
    apex_c, axis_c, half_angle = jnp.asarray(apex_c), jnp.asarray(axis_c), jnp.asarray(half_angle)

    def on_cylinder(_):
        centre_c = R_wc.T @ (o - c)
        pipe_c = R_wc.T @ e1

        def ring(apex, axis, beta):
            return synthetic.ring_on_cylinder(apex, axis, beta, centre_c, pipe_c, r0, n)

        pts, ok = jax.vmap(ring)(apex_c, axis_c, half_angle)
        return pts.reshape(K * n, 3), ok.reshape(K * n)

    def on_torus(_):
        tube = pose_bend.tube_of(rows, index)
        apex_w, gen_w = pose_bend.generators_world(apex_c, axis_c, half_angle, R_wc, c, n)
        x_w, ok = jax.vmap(lambda a, g: pose_bend.ring_on_tube(a, g, tube))(apex_w, gen_w)
        x_w, ok = x_w.reshape(K * n, 3), ok.reshape(K * n)
        ok = ok & pose_bend.visible_from(tube, c, x_w)
        return (x_w - c) @ R_wc, ok

    if bends:
        in_bend = rows.kind[index] == geo.ARC
        pts, ok = jax.lax.cond(in_bend, on_torus, on_cylinder, None)
        round_pipe = straight | in_bend
    else:
        pts, ok = on_cylinder(None)
        round_pipe = straight
    pts = jnp.where(ok[:, None], pts, jnp.array([0.0, 0.0, 1.0]))
    world = c + pts @ R_wc.T
    on_wall = jnp.abs(geo.clearance(_jax_geometry(geometry), world)) <= consistency_m
    b = synthetic.bearings_from_points(pts)
    vis, _ = pose_study.visible(b, camera)
    mask = ok & on_wall & vis & round_pipe & wet
    b = jnp.where(mask[:, None], b, jnp.array([0.0, 0.0, 1.0]))
    ring_id = jnp.repeat(jnp.arange(K, dtype=jnp.int32), n)
    reason = jnp.where(round_pipe, 0, NOT_STRAIGHT) | jnp.where(wet, 0, OUT_OF_WATER)
    return b, ring_id, mask, reason.astype(jnp.int32), r0


def synthesise_rings(params: StructuredLightParams, p_true, q_true, key):
    """The ridge points of one frame from the TRUE pose (steps 1–2 of the module docstring):
    :func:`ring_points` plus N(0, σ_px²) pixel noise (project → perturb → unproject).

    Returns ``(bearings (K·n, 3) noisy unit camera-frame bearings, ring (K·n,) int, mask (K·n,),
    reason (int32: NOT_STRAIGHT | OUT_OF_WATER or 0), radius r₀)``. Masked-out entries carry a
    finite dummy bearing (the optical axis).
    """
    cam = params.camera
    b, ring_id, mask, reason, r0 = ring_points(cam, params.apex_c, params.axis_c, params.half_angle,
                                               params.geometry, params.n_pts, p_true, q_true, params.consistency_m,
                                               bends=True)
    bn = pose_study.pixel_noise(key, b, cam, params.sigma_px)
    good = jnp.all(jnp.isfinite(bn), axis=-1)
    mask = mask & good
    bn = jnp.where(mask[:, None], bn, jnp.array([0.0, 0.0, 1.0]))
    return bn, ring_id, mask, reason, r0


@pytree_dataclass
class LandmarkMemory:
    """What the landmark measurement keeps between frames (:mod:`mauv.perception.landmarks`): the
    last reliable pipe pose (``pose_axis``, ``pose_centre`` camera frame, ``pose_cov`` 4×4, its
    time ``pose_t`` s, ``pose_valid``, and ``pose_radius`` m, the bore it was solved on) and the
    previous frame's generators (``visible``, ``seen`` (K, n), time ``t``, ``ok``: usable — it had
    a pose and made no along-pipe measurement)."""

    pose_axis: Array
    pose_centre: Array
    pose_cov: Array
    pose_t: Array
    pose_valid: Array
    pose_radius: Array
    visible: Array
    seen: Array
    t: Array
    ok: Array


def fresh_memory(params: StructuredLightParams) -> LandmarkMemory:
    """A :class:`LandmarkMemory` that knows nothing (no pose, no previous frame)."""
    K = int(np.shape(params.half_angle)[0])
    n = params.n_pts
    return LandmarkMemory(pose_axis=jnp.array([0.0, 0.0, 1.0]), pose_centre=jnp.zeros(3), pose_cov=jnp.zeros((4, 4)),
                          pose_t=jnp.zeros(()), pose_valid=jnp.asarray(False), pose_radius=jnp.zeros(()),
                          visible=jnp.zeros((K, n), bool),
                          seen=jnp.zeros((K, n), bool), t=jnp.zeros(()), ok=jnp.asarray(False))


def _not_solved(solve):
    """A flagged, all-zero result of the pose solver ``solve`` (for the branch that does not run)."""
    zeros = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(solve, None))
    return replace(zeros, reason=jnp.asarray(pc.DEGENERATE, zeros.reason.dtype), reliable=jnp.asarray(False))


def _bend_fix(params: StructuredLightParams, tube, bend, t_bc, R_bc, att_std):
    """The body origin's fix from a cone–torus pose (module docstring, step 4 in a bend): ``fix``
    (3, NED), ``tangent`` (the bend's centerline tangent at the body origin: the fix's axis),
    ``offset`` (3, NED: from the centerline, ⟂ the tangent), ``along_std`` (m), ``s`` (m: arc
    length of the body origin's foot on the bend's centerline), ``axis_c`` (the tangent at the
    camera, camera frame), ``finite``."""
    R_wb = bend.R_wc @ R_bc.T
    p_body = bend.centre - R_wb @ t_bc
    rho, _, phi = pose_bend.bend_coordinates(tube, p_body)
    tangent = pose_bend.tangent(tube, phi)
    centreline = tube.centre + tube.bend_radius * (jnp.cos(phi) * tube.e1 + jnp.sin(phi) * tube.e2)
    # the heading error about the bend's normal e₃ shifts φ one to one (pose_bend docstring); the
    # attitude estimate's error is correlated over ATTITUDE_ERROR_CORRELATION_S: inflated so that
    # the fixes fused in that time carry it once
    z = tube.e3[2]
    sig_e3_sq = z * z * att_std[2] ** 2 + (1.0 - z * z) * jnp.maximum(att_std[0], att_std[1]) ** 2
    along_std = rho * jnp.sqrt(bend.phi_std_rad**2 + params.attitude_error_frames * sig_e3_sq)
    axis_c = bend.R_wc.T @ pose_bend.tangent(tube, bend.coords[2])
    finite = jnp.all(jnp.isfinite(p_body)) & jnp.isfinite(along_std) & jnp.all(jnp.isfinite(axis_c))
    return {"fix": p_body, "tangent": tangent, "offset": p_body - centreline, "along_std": along_std,
            "s": tube.bend_radius * phi, "axis_c": axis_c, "finite": finite}


def measure(params: StructuredLightParams, p_true, q_true, p_est, q_est, axis0, key, started,
            memory: LandmarkMemory | None = None, v_est=None, v_std=None, t=0.0, att_std=None):
    """One frame: synthesise, solve and convert (module docstring, steps 1–5). Pure JAX.

    ``axis0`` (3,) camera-frame initial pipe axis; ``started``: a fix has been delivered already;
    ``memory`` the :class:`LandmarkMemory` of the previous frames (None: :func:`fresh_memory`);
    ``v_est``, ``v_std`` (3, body, m/s) the ESTIMATED velocity and its 1σ (None: zero; they give
    the camera's travel between frames); ``t`` (s) the frame time.
    Returns a dict: ``fix`` (3, NED), ``map_axis`` (3, NED: e₁ of the map pipe), ``offset`` (3, NED radial offset of the body origin), ``axis`` (3,
    camera frame), ``reliable`` (bool: radial fix — pose reliable, matched to a map straight),
    ``reason`` (int32), ``points`` (ridge points used), ``along_valid`` (bool: along-pipe fix from
    a landmark), ``along_std`` (m), ``along_reason`` (int32,
    :func:`mauv.perception.landmarks.describe_reason`), ``along_s`` (m, the body origin's arc
    length on the map straight of a landmark fix), ``along_bound`` (m: the 1σ of a one-sided
    bound, > 0 when the along part of ``fix`` is one — :mod:`mauv.perception.landmarks`, step 6 —
    and ``map_axis`` then points ahead), ``primitive`` (the matched
    straight's index), ``memory`` (the updated :class:`LandmarkMemory`, as if the frame is not
    dropped). Values of invalid outputs are finite (zeros).
    """
    memory = fresh_memory(params) if memory is None else memory
    v_est = jnp.zeros(3) if v_est is None else jnp.broadcast_to(jnp.asarray(v_est, float), (3,))
    v_std = jnp.zeros(3) if v_std is None else jnp.broadcast_to(jnp.asarray(v_std, float), (3,))
    t = jnp.asarray(t, float)
    finite_in = (jnp.all(jnp.isfinite(p_true)) & jnp.all(jnp.isfinite(q_true)) & jnp.all(jnp.isfinite(p_est))
                 & jnp.all(jnp.isfinite(q_est)) & (jnp.linalg.norm(q_est) > 0.5) & (jnp.linalg.norm(q_true) > 0.5))
    unit_q = jnp.array([1.0, 0.0, 0.0, 0.0])
    p_true = jnp.where(finite_in, p_true, 0.0)
    q_true = quat.normalize(jnp.where(finite_in, q_true, unit_q))
    q_est = quat.normalize(jnp.where(finite_in, q_est, unit_q))
    p_ref = jnp.where((params.use_start > 0.5) & ~started, params.start_position, p_est)
    p_ref = jnp.where(finite_in, p_ref, 0.0)
    v_ok = jnp.all(jnp.isfinite(v_est)) & jnp.all(jnp.isfinite(v_std))
    v_est, v_std = jnp.where(v_ok, v_est, 0.0), jnp.where(v_ok, v_std, 0.0)
    att_std = (jnp.full(3, DEFAULT_ATTITUDE_STD_RAD) if att_std is None
               else jnp.broadcast_to(jnp.asarray(att_std, float), (3,)))
    att_std = jnp.where(jnp.all(jnp.isfinite(att_std)), att_std, jnp.inf)  # unknown: no along fix in a bend

    cam = params.camera
    R_bc, t_bc = jnp.asarray(cam.R_bc), jnp.asarray(cam.t_bc)
    R_wc = quat.rotation_matrix(q_est) @ R_bc
    # the map near the ESTIMATED camera centre: every primitive's clearance there
    c_est = p_ref + quat.rotate(q_est, t_bc)
    geom = _jax_geometry(params.geometry)
    rows = geom.rows
    clr_all = geo.primitive_clearances(geom, c_est)["clearance"]
    is_straight = rows.kind == geo.STRAIGHT
    # the bore the rings are solved on (module docstring, step 3): an estimate 0.25 m ahead into the
    # lab's expander cone is nearer the chamber than main_5, and the rings on main_5 solved on the
    # chamber's 150 mm bore matched the chamber's far end (a 0.67 m false landmark in a mission)
    clr_straight = jnp.where(is_straight, clr_all, -jnp.inf)
    r_near = rows.r0[jnp.argmax(clr_straight)]
    r_map = jnp.where((jnp.max(clr_straight) >= 0.0) | ~memory.pose_valid, r_near, memory.pose_radius)

    b, ring, mask, reason_w, _ = synthesise_rings(params, p_true, q_true, key)
    # in a bend (the estimated camera centre's nearest primitive is an arc) the cone–torus pose,
    # in a straight the cone–cylinder pose; the other solver is not run (its result is flagged)
    i_here = geo.query(geom, c_est).primitive
    in_bend = rows.kind[i_here] == geo.ARC
    tube = pose_bend.tube_of(rows, i_here)

    def solve_pipe(_):
        return pose_pipe.pipe_pose(b, ring, mask, params.apex_c, params.axis_c, params.half_angle, r_map, axis0,
                                   limits=params.limits)

    def solve_bend(_):
        bend = pose_bend.bend_pose(b, ring, mask, params.apex_c, params.axis_c, params.half_angle, tube, c_est,
                                   R_wc, limits=params.limits)
        # the torus is the wall only inside the bend's sector: where the solution puts light the map
        # must have wall within the detector's τ (else the rings lie on the next straight: the camera
        # has left the bend, or not yet entered it, and the torus fit would hold the estimate back)
        off_map = jnp.abs(geo.clearance(geom, bend.wall_points)) > params.consistency_m + MAP_TOLERANCE_M
        inconsistent = jnp.sum(bend.used & off_map) > MAX_OFF_MAP_FRACTION * jnp.maximum(jnp.sum(bend.used), 1)
        reason = (bend.reason | jnp.where(inconsistent, pc.INCONSISTENT, 0)).astype(bend.reason.dtype)
        return replace(bend, reason=reason, reliable=reason == 0)

    bend = jax.lax.cond(in_bend, solve_bend, lambda _: _not_solved(solve_bend), None)
    bf = _bend_fix(params, tube, bend, t_bc, R_bc, att_std)
    reason_bend = (reason_w | bend.reason | jnp.where(finite_in, 0, BAD_INPUT)
                   | jnp.where(bf["finite"], 0, pc.DEGENERATE)).astype(jnp.int32)
    use_bend = in_bend & (reason_bend == 0)
    # a failed bend fit falls back to the straight's (the truth may have left the bend already,
    # e.g. the estimate lags into it: MATCH_DISTANCE_M)
    pose = jax.lax.cond(use_bend, lambda _: _not_solved(solve_pipe), solve_pipe, None)
    gravity_b = quat.inertial_z_in_body(q_est)
    body = pose_pipe.pipe_pose_body(pose, R_bc, t_bc, gravity_b)

    # the pose to predict the rings from: this frame's if reliable, else the last reliable one
    pose_now = ((pose.reason == 0) & finite_in & (reason_w == 0) & jnp.all(jnp.isfinite(pose.axis))
                & jnp.all(jnp.isfinite(pose.centre)) & jnp.all(jnp.isfinite(pose.covariance)))
    recent = memory.pose_valid & (t - memory.pose_t <= lm.MAX_POSE_AGE_S)
    have_pose = pose_now | recent
    axis_p = jnp.where(pose_now, pose.axis, memory.pose_axis)
    centre_p = jnp.where(pose_now, pose.centre, memory.pose_centre)
    cov_p = jnp.where(pose_now, pose.covariance, memory.pose_cov)

    # map matching: the straight of that bore whose axis is parallel to the measured one (through
    # the estimated attitude) and nearest the estimate, within MATCH_DISTANCE_M of its wall
    fwd = pc.normalize(R_wc @ axis_p)
    parallel = is_straight & (jnp.abs(rows.e1 @ fwd) >= math.cos(MAX_AXIS_MISMATCH_RAD)) & (rows.r0 == r_map)
    score = jnp.where(parallel, clr_all, -jnp.inf)
    i_est = jnp.argmax(score)
    straight_est = score[i_est] >= -MATCH_DISTANCE_M
    o, e1, length = rows.origin[i_est], rows.e1[i_est], rows.length[i_est]

    foot = o + ((p_ref - o) @ e1) * e1
    off = quat.rotate(q_est, body.offset_b)
    off = off - (off @ e1) * e1

    finite_out = jnp.all(jnp.isfinite(foot + off)) & jnp.all(jnp.isfinite(pose.axis))
    reason = (reason_w | pose.reason | jnp.where(straight_est, 0, ESTIMATE_NOT_STRAIGHT)
              | jnp.where(finite_in, 0, BAD_INPUT) | jnp.where(finite_out, 0, pc.DEGENERATE)).astype(jnp.int32)
    reliable = reason == 0

    # --- along the pipe: the landmark of the map end ahead (mauv.perception.landmarks)
    n = params.n_pts
    level, visible, radial = lm.ring_geometry(cam, params.apex_c, params.axis_c, params.half_angle, axis_p, centre_p,
                                              r_map, n)
    visible = visible & have_pose
    seen = lm.occupancy(b, ring, mask, params.apex_c, params.axis_c, params.half_angle, n)
    sgn = jnp.where(fwd @ e1 >= 0.0, 1.0, -1.0)
    aligned = jnp.abs(fwd @ e1) >= math.cos(MAX_AXIS_MISMATCH_RAD)
    s_end = jnp.where(sgn > 0.0, length, 0.0)
    dt_mem = t - memory.t
    prev_ok = memory.ok & (dt_mem > 0.0) & (dt_mem <= lm.MAX_MEMORY_GAP_S)
    v_fwd = quat.rotate(q_est, v_est) @ (sgn * e1)
    shift = v_fwd * dt_mem
    shift_std = jnp.linalg.norm(v_std) * dt_mem
    usable = have_pose & straight_est & aligned & finite_in & (reason_w == 0)
    lost = jnp.any(visible & ~seen) | (prev_ok & jnp.any(memory.visible & ~memory.seen))
    # the estimated camera's forward position past the end ahead (step 6's bound needs the
    # thresholds also where no light is lost, once the estimate puts a ring inside the window)
    axis_b = R_bc @ axis_p
    s_est = (p_ref - o) @ e1
    forward_est = sgn * (s_est - s_end) + t_bc @ axis_b
    reach = forward_est + jnp.max(jnp.where(visible, level, 0.0)) > -lm.WINDOW_BEFORE_M
    rad_ned = lm.radial_ned(radial, axis_p, R_wc, e1, sgn)

    # the joint BEHIND the estimate too, where the same cylinder continues behind the straight's
    # start (a tee on the main line): an estimate that ran past the node is in the next straight,
    # whose end ahead is metres away, while the light is lost into the branch just ahead of the
    # true camera (mauv.perception.landmarks, step 3)
    s_start = length - s_end
    behind_axis = o + (s_start - sgn * lm.WINDOW_BEFORE_M) * e1
    collinear = jnp.abs(geo.clearance(geom, behind_axis) - r_map) <= params.consistency_m

    zeros = jnp.zeros_like(level)

    def departure_at(s_joint):
        return lm.departure(params.geometry, o, e1, s_joint, sgn, rad_ned, params.consistency_m) - level

    def thresholds(_):
        # the joint behind only where it is the same cylinder (its bisection is wasted elsewhere)
        theta_behind = jax.lax.cond(collinear, lambda _: departure_at(s_start), lambda _: zeros, None)
        std = lm.level_sigma(params.apex_c, params.axis_c, params.half_angle, axis_p, centre_p, r_map, cov_p, n)
        return departure_at(s_end), theta_behind, std

    theta, theta_behind, theta_std = jax.lax.cond(usable & (lost | reach), thresholds,
                                                  lambda _: (zeros, zeros, zeros), None)
    br = lm.bracket(theta, theta_std, visible, seen, memory.visible, memory.seen, prev_ok, shift, shift_std)
    # step 6: light still on the wall ahead of an estimate that is past it — the end is still ahead
    violated, bound_std = lm.bound_violated(br, forward_est)
    s_bound = s_end + sgn * br.hi - sgn * (t_bc @ axis_b)
    bound = (violated & usable & ((br.reason & lm.NOT_A_CUT) == 0) & jnp.isfinite(s_bound)
             & (jnp.abs(s_bound - s_est) <= lm.MAX_OFFSET_M))
    br_behind = lm.bracket(theta_behind, theta_std, visible, seen, memory.visible, memory.seen, prev_ok, shift,
                           shift_std)
    use_behind = collinear & ~br.ok & br_behind.ok
    br = jax.tree.map(lambda ahead, behind: jnp.where(use_behind, behind, ahead), br, br_behind)
    s_body = jnp.where(use_behind, s_start, s_end) + sgn * br.value - sgn * (t_bc @ axis_b)
    near = jnp.abs(s_body - s_est) <= lm.MAX_OFFSET_M
    along = br.ok & usable & jnp.isfinite(s_body) & near
    bound = bound & ~along
    along_reason = (jnp.where(usable, br.reason, 0) | jnp.where(have_pose, 0, lm.NO_POSE)
                    | jnp.where(br.ok & usable & ~near, lm.FAR_FROM_ESTIMATE, 0)
                    | jnp.where(aligned | ~have_pose, 0, lm.AXIS_MISMATCH) | jnp.where(straight_est, 0, lm.NO_MAP)
                    | jnp.where((reason_w == 0) & finite_in, 0, lm.NO_CUT)).astype(jnp.int32)
    along_reason = jnp.where(along, 0, jnp.where(along_reason == 0, lm.NO_CUT, along_reason))

    radial_part = jnp.where(reliable, off, (p_ref - o) - ((p_ref - o) @ e1) * e1)
    along_part = jnp.where(along, s_body, jnp.where(bound, s_bound, s_est))
    fix = o + along_part * e1 + radial_part
    along_std = jnp.where(along, br.sigma, 0.0)
    e1 = jnp.where(bound, sgn * e1, e1)  # a bound's map axis points "ahead": the side it bounds
    axis_out = pose.axis
    n_points = pose.n_points
    primitive = i_est

    # --- in a bend: radial and along fix of the body origin from the cone–torus pose
    along_bend = use_bend & (bf["along_std"] <= MAX_BEND_ALONG_STD_M)
    reason = jnp.where(use_bend, 0, reason).astype(jnp.int32)
    reliable = use_bend | reliable
    along = jnp.where(use_bend, along_bend, along)
    bound = bound & ~use_bend
    along_reason = jnp.where(use_bend, jnp.where(along_bend, 0, lm.TOO_WIDE), along_reason).astype(jnp.int32)
    fix = jnp.where(use_bend, bf["fix"], fix)
    e1 = jnp.where(use_bend, bf["tangent"], e1)
    off = jnp.where(use_bend, bf["offset"], off)
    along_std = jnp.where(use_bend, jnp.where(along_bend, bf["along_std"], 0.0), along_std)
    s_body = jnp.where(use_bend, bf["s"], s_body)
    axis_out = jnp.where(use_bend, bf["axis_c"], axis_out)
    n_points = jnp.where(use_bend, bend.n_points, n_points)
    primitive = jnp.where(use_bend, i_here, primitive)

    any_fix = reliable | along | bound
    new_memory = LandmarkMemory(
        pose_axis=axis_p, pose_centre=centre_p, pose_cov=jnp.where(have_pose, cov_p, 0.0),
        pose_t=jnp.where(pose_now, t, memory.pose_t), pose_valid=pose_now | memory.pose_valid,
        pose_radius=jnp.where(pose_now, r_map, memory.pose_radius),
        visible=visible, seen=seen, t=t, ok=usable & ~along,
    )
    return {
        "fix": jnp.where(any_fix, fix, 0.0),
        "map_axis": jnp.where(any_fix, e1, 0.0),
        "offset": jnp.where(reliable, off, 0.0),
        "axis": jnp.where(reliable, axis_out, axis0),
        "reliable": reliable,
        "reason": reason,
        "points": jnp.where(jnp.isfinite(n_points), n_points, 0),
        "along_valid": along,
        "along_std": along_std,
        "along_reason": along_reason,
        "along_s": jnp.where(along, s_body, 0.0),
        "along_bound": jnp.where(bound, bound_std, 0.0),
        "primitive": primitive,
        "in_bend": in_bend,
        "bend_reason": jnp.where(in_bend, reason_bend, 0),
        "memory": new_memory,
    }


# --- the block --------------------------------------------------------------------------------------


@pytree_dataclass
class StructuredLightState:
    """PRNG key; the frames in flight (oldest first, ``latency_steps + 1``); the last delivered fix;
    the initial axis for the next frame (camera frame) and whether the last frame was reliable; the
    landmark memory."""

    key: Array
    queue_fix: Array
    queue_offset: Array
    queue_stamp: Array
    queue_reason: Array
    queue_points: Array
    queue_axis: Array
    queue_along: Array
    queue_along_std: Array
    queue_along_reason: Array
    queue_bound: Array
    position: Array
    offset: Array
    map_axis: Array
    stamp: Array
    count: Array
    reliable: Array
    reason: Array
    along_valid: Array
    along_std: Array
    along_reason: Array
    along_bound: Array
    axis: Array
    last_reliable: Array
    memory: LandmarkMemory


@dataclass(frozen=True)
class StructuredLightFix(SensorBlock):
    """Structured-light in-pipe position fix (module docstring): a drop-in for the "position" block.

    Inputs ``position``, ``attitude`` (true plant pose: image synthesis only), ``estimate_position``
    (nav.position), ``estimate_attitude`` (ekf.attitude), ``estimate_velocity`` and
    ``estimate_velocity_std`` (nav.velocity, nav.velocity_std: the camera's travel between frames
    for the landmarks). Outputs ``position`` (3, NED, m), ``attitude`` (4, zeros), ``count``,
    ``stamp`` (s), ``reliable`` (0/1: the delivered fix measures the radial position), ``reason``
    (bit mask as a float, :func:`describe_reason`), ``offset_measured`` (3, NED, m), ``map_axis``
    (3, NED unit axis e₁ of the map pipe of the delivered fix), ``along_valid`` (0/1: it measures
    the position along e₁ too, from a landmark), ``along_std`` (m, its 1σ; 0 when not),
    ``along_reason`` (:func:`mauv.perception.landmarks.describe_reason`), ``along_bound`` (m: > 0
    when the delivered fix's along part is a one-sided bound of that 1σ, not a landmark — the
    estimate was ahead of the light; ``map_axis`` then points ahead, the side it bounds;
    :mod:`mauv.perception.landmarks`, step 6), ``points`` (ridge points used). ``count`` advances
    for every delivered fix, radial or along (landmark or bound) or both.
    ``latency_steps`` (static): delivery delay in frames (default 1).
    """

    rate_hz: float | None = FRAME_RATE_HZ
    latency_steps: int = 1
    inputs: ClassVar[tuple[str, ...]] = ("position", "attitude", "estimate_position", "estimate_attitude",
                                         "estimate_velocity", "estimate_velocity_std", "estimate_attitude_std")
    output_labels: dict = field(
        default_factory=lambda: {"position": ("n", "e", "d"), "attitude": ("w", "x", "y", "z"),
                                 "offset_measured": ("n", "e", "d"), "map_axis": ("n", "e", "d")},
        compare=False, hash=False,
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (isinstance(self.latency_steps, int) and self.latency_steps >= 0):
            raise ValueError(f"sensor block {self.name!r}: latency_steps must be an integer >= 0, got {self.latency_steps!r}")

    def _nominal_axis(self, params: StructuredLightParams):
        return pc.normalize(jnp.sum(jnp.asarray(params.axis_c), axis=0))

    def init(self, params: StructuredLightParams, key) -> StructuredLightState:
        n = self.latency_steps + 1
        return StructuredLightState(
            key=key, queue_fix=jnp.zeros((n, 3)), queue_offset=jnp.zeros((n, 3)), queue_stamp=jnp.zeros(n),
            queue_reason=jnp.full(n, NO_FRAME, dtype=jnp.int32), queue_points=jnp.zeros(n), queue_axis=jnp.zeros((n, 3)),
            queue_along=jnp.zeros(n, bool), queue_along_std=jnp.zeros(n),
            queue_along_reason=jnp.full(n, lm.NO_CUT, dtype=jnp.int32), queue_bound=jnp.zeros(n),
            position=jnp.zeros(3), offset=jnp.zeros(3), map_axis=jnp.zeros(3),
            stamp=jnp.zeros(()), count=jnp.zeros(()), reliable=jnp.zeros(()), reason=jnp.zeros((), jnp.int32),
            along_valid=jnp.zeros(()), along_std=jnp.zeros(()), along_reason=jnp.zeros((), jnp.int32),
            along_bound=jnp.zeros(()), axis=self._nominal_axis(params), last_reliable=jnp.asarray(False),
            memory=fresh_memory(params),
        )

    def step(self, params: StructuredLightParams, state: StructuredLightState, inputs, t):
        key, k_noise, k_drop = split(state.key, 2)
        axis0 = jnp.where(state.last_reliable, state.axis, self._nominal_axis(params))
        m = measure(params, inputs["position"], inputs["attitude"], inputs["estimate_position"],
                    inputs["estimate_attitude"], axis0, k_noise, state.count > 0, state.memory,
                    inputs["estimate_velocity"], inputs["estimate_velocity_std"], t, inputs["estimate_attitude_std"])
        dropped = jax.random.bernoulli(k_drop, params.dropout_probability)
        reason = (m["reason"] | jnp.where(dropped, DROPPED, 0)).astype(jnp.int32)
        along = m["along_valid"] & ~dropped
        along_reason = jnp.where(dropped, m["along_reason"] | lm.NO_CUT, m["along_reason"]).astype(jnp.int32)
        along_reason = jnp.where(along, 0, along_reason)
        bound = jnp.where(dropped, 0.0, m["along_bound"])
        # a lost frame leaves no trace: the landmark memory keeps what it knew (its pose ages)
        memory = jax.tree.map(lambda new, old: jnp.where(dropped, old, new), m["memory"], state.memory)

        def push(queue, item):
            return jnp.concatenate([queue[1:], jnp.asarray(item, queue.dtype)[None]], 0)

        qf = push(state.queue_fix, m["fix"])
        qo = push(state.queue_offset, m["offset"])
        qs = push(state.queue_stamp, jnp.asarray(t, float))
        qr = push(state.queue_reason, reason)
        qn = push(state.queue_points, m["points"])
        qa = push(state.queue_axis, m["map_axis"])
        ql = push(state.queue_along, along)
        qls = push(state.queue_along_std, m["along_std"])
        qlr = push(state.queue_along_reason, along_reason)
        qb = push(state.queue_bound, bound)
        radial_ok = qr[0] == 0
        deliver = radial_ok | ql[0] | (qb[0] > 0)
        new = StructuredLightState(
            key=key, queue_fix=qf, queue_offset=qo, queue_stamp=qs, queue_reason=qr, queue_points=qn, queue_axis=qa,
            queue_along=ql, queue_along_std=qls, queue_along_reason=qlr, queue_bound=qb,
            position=jnp.where(deliver, qf[0], state.position),
            offset=jnp.where(radial_ok, qo[0], state.offset),
            map_axis=jnp.where(deliver, qa[0], state.map_axis),
            stamp=jnp.where(deliver, qs[0], state.stamp),
            count=state.count + jnp.where(deliver, 1.0, 0.0),
            reliable=jnp.where(radial_ok, 1.0, 0.0), reason=qr[0],
            along_valid=jnp.where(ql[0], 1.0, 0.0), along_std=jnp.where(ql[0], qls[0], 0.0), along_reason=qlr[0],
            along_bound=qb[0], axis=jnp.where(m["reliable"], m["axis"], state.axis), last_reliable=m["reliable"],
            memory=memory,
        )
        outputs = {
            "position": new.position, "attitude": jnp.zeros(4), "count": new.count, "stamp": new.stamp,
            "reliable": new.reliable, "reason": new.reason.astype(float), "offset_measured": new.offset,
            "map_axis": new.map_axis, "along_valid": new.along_valid, "along_std": new.along_std,
            "along_reason": new.along_reason.astype(float), "along_bound": new.along_bound,
            "points": qn[0],
        }
        return new, outputs
