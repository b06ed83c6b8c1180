"""Along-pipe landmarks from the structured-light rings (thesis §8.1.4): where a straight ends.

The rings of the r1_pipe rig fall a fixed distance ahead of the camera (12 and 74 mm, centred in
the 160 mm pipe). Where the straight ends — a bend starts, a reducer or expander cone begins, the
pipe closes in its end dome, a tee's branch opens — the light there no longer lands on the
straight's cylinder, and the detector (which keeps the ridge points that fit the pipe's cylinder)
loses it: first part of a ring, then all of it. Where along the axis the light is lost, measured
from the camera, is matched against the map of the network, which gives the camera's position
along the straight.

Frames and units: CAMERA frame (OpenCV axes, origin at the optical centre, m) unless a name says
``_ned``; the map straight has origin o, unit axis e₁, arc length s ∈ [0, L]. Pure JAX and
jittable (no Python branching on values).

The detector model: cylinder-consistent light
---------------------------------------------
Generator i of a ring (azimuth φ_i = 2πi/n about the projector axis) lights the point X_i where
it meets the pipe's infinite cylinder. The detector reports the point when the network's wall
there is within τ of that cylinder, |clearance(X_i)| ≤ τ (the world's exact signed distance,
:func:`mauv.world.geometry.clearance`): the robust cylinder fit of the pose solver keeps such points
and rejects light that lands elsewhere. τ (:data:`DEFAULT_CONSISTENCY_M`) is an assumption about
the detector, shared by the image synthesis (:mod:`mauv.perception.sensor`, true pose) and the
prediction here (map, measured pose, estimated attitude). The transition shapes that follow, for
a light point a distance t beyond the joint (exact distances, R the bend radius, r the pipe
radius):

- bend (the torus is tangent to the cylinder): the departure is t²/(2(R ∓ r)) on the inner/outer
  side and ≈ (t²/2R)²/(2r) (fourth order) at the sides ⟂ the bend plane — with τ = 0.5 mm the
  light is lost 13 / 18 mm beyond the joint inside/outside but ≈ 65 mm beyond it at the top and
  bottom: not a plane cut, a tongue;
- reducer or expander cone (a kink of slope k): k·t/√(1+k²), sharp;
- end dome (a sphere of radius r, tangent): t²/(2r) to first order;
- tee: a hole in the ring where the branch opens (the two cylinders' intersection curve);
- collinear continuation of the same bore: nothing (the light stays on the same cylinder).

The measurement (one frame)
---------------------------
1. *Rings from the pose.* The measured pipe (:func:`mauv.perception.pose_pipe.pipe_pose`: unit
   axis â oriented forward, the camera centre's foot c, the map radius r₀) gives every generator's
   point X_i on the cylinder, its axial level λ_i = X_i·â ahead of the camera (c ⟂ â), whether the
   camera sees it, and its radial vector ρ_i = X_i − c − λ_i â; the radial vectors go to NED with
   the ESTIMATED attitude (:func:`radial_ned`).
2. *Which generators are seen.* Each ridge point is triangulated as camera ray ∩ light cone
   (:func:`~mauv.perception.pose_pipe.triangulate_cone`, no pose needed) and named by its azimuth
   about the projector axis (nearest φ_i). At σ = 0.5 px a triangulated point moves 1.5 mm RMS but
   its azimuth only 3.8 mrad RMS (largest of 6000: 20 mrad) against half the generator spacing,
   π/150 = 21 mrad (measured, camera 0.5 m before the lab's first bend). A point given to the
   neighbouring generator makes one generator look lost where the map keeps it: the frame is
   inconsistent and flagged, not a wrong fix.
3. *Where the map loses each generator.* Let f be the forward distance past the map end ahead
   (s_end = L when â points along +e₁, else 0; sgn = ±1 accordingly). Generator i at forward
   distance f lies at W_i(f) = o + (s_end + sgn f) e₁ + ρ_i; f*_i is the first f in the window
   [−:data:`WINDOW_BEFORE_M`, +:data:`WINDOW_AFTER_M`] where |clearance(W_i(f))| > τ (grid, then
   bisection: :func:`departure`). With the camera at forward position σ (negative before the end),
   generator i is at f = σ + λ_i, so it is seen iff σ ≤ θ_i = f*_i − λ_i. Where the same
   cylinder continues behind the straight's start (a tee on the main line),
   :func:`mauv.perception.sensor.measure` also tries s_start = L − s_end in place of s_end when
   the end ahead measures nothing: an estimate that ran past the node sits in the next straight
   (docs/perception.md, "The joint behind").
4. *Bracket.* Seen generators give σ ≤ θ_i, lost ones σ > θ_i: σ ∈ (lo, hi], lo = max of lost θ,
   hi = min of seen θ. When the previous frame made no measurement its constraints count too,
   shifted by the camera's travel Δ between the frames (from the ESTIMATED velocity): at 0.3 m/s
   a ring's 3–8 mm of axial spread passes the end within one 33 ms frame, so most losses are
   all at once and only the previous frame bounds them; at the 0.05 m/s of a bend approach they
   take several frames. lo > hi beyond the constraints' own uncertainty (3σ + 0.2 mm) means the
   pattern is not the one the map predicts (a tee's hole once the ring reaches its far half — its
   generators come back) and is flagged (:data:`NOT_A_CUT`), never a fix.
5. *Estimate and noise.* σ̂ = (lo + hi)/2. Within the bracket the camera is anywhere (its phase
   against the azimuth sampling and the frame instants is arbitrary): a uniform error, variance
   w²/12 with w = hi − lo. Pixel noise enters through the pose: the levels' 1σ at the bracketing
   generators, σ_λ² = J C Jᵀ with J = ∂λ/∂δ (``jax.jacfwd`` through the solver's chart
   δ = (tilt₁, tilt₂, shift₁, shift₂), :func:`mauv.perception.pose_pipe._retract`) and C the
   solver's Gauss–Newton covariance; the travel through the estimator's velocity 1σ
   (σ_Δ = σ_v Δt) when the previous frame's constraints were used. σ_σ² = w²/12 + σ_λ² + σ_Δ².
   Then s_cam = s_end + sgn σ̂ and the body origin s_body = s_cam − sgn (t_bc·axis_b).
6. *One-sided bound: the end is still ahead.* A frame whose light is all on the wall, or whose
   bracket is too wide for a landmark, still says σ ≤ hi: the camera has not reached the point
   where its first seen generator would leave the map. When the ESTIMATED camera is past that point
   by more than :data:`CUT_SIGMA` σ_hi + :data:`CUT_TOL_M` (:func:`bound_violated`; σ_hi the
   level's 1σ, and the travel's when hi came from the previous frame), the frame delivers the
   bound s_body(hi), whose direction "ahead" is sgn e₁. It is one-sided: the estimator moves its
   mean back onto it and leaves its covariance as it is (:mod:`mauv.estimation.velocity`,
   "One-sided bounds") — a bound is not a landmark, it neither counts as one nor makes the
   estimate surer. (In the lab's perception mission an estimate running 0.02–0.04 m/s ahead of a
   creeping hull went past the home end's opening; from 0.3 m past it no frame matched the map,
   so the end the hull then reached gave no landmark.)

Why the levels come from the fitted cylinder, not from each triangulated point: a triangulated
point's axial coordinate carries 1.2 mm (RMS) of noise at σ = 0.5 px (the camera ray and the far
ring's generator cross at ≈ 12°), and the largest of many noisy coordinates is biased upwards; the
cylinder fitted to all ≈ 300 points predicts a generator's level to 0.2 mm (RMS, both measured by
tests/test_perception_landmarks.py, camera 0.5 m before the lab's first bend).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from mauv.core.pytree import pytree_dataclass
from mauv.perception import pose_common as pc
from mauv.perception import pose_pipe, pose_study, synthetic
from mauv.world import geometry as geo

Array = Any

DEFAULT_CONSISTENCY_M = 5e-4
"""τ (m): the detector keeps light whose wall lies within τ of the pipe's cylinder (assumed: the
order of the radial wall deviation that moves a far-ring point by 4σ of its bearing noise at
σ = 0.03–0.5 px is 0.3–5 mm; 0.5 mm is a tight detector)."""
WINDOW_BEFORE_M = 0.2
"""How far before the map end (m, forward distance) :func:`departure` starts looking: covers a
tee's branch opening (which starts r = 80 mm before the node) and the rings' 12–74 mm reach."""
WINDOW_AFTER_M = 0.15
"""How far past the map end (m) it looks: the tongue of a bend (≈ 65 mm at τ = 0.5 mm)."""
GRID_POINTS = 36
BISECTIONS = 16
MAX_BRACKET_M = 0.03
"""Widest bracket (m) turned into a measurement (σ = w/√12 ≤ 8.7 mm)."""
CUT_TOL_M = 2e-4
CUT_SIGMA = 3.0
MAX_POSE_AGE_S = 0.1
"""A frame without a reliable pose of its own predicts its rings from the last reliable pose if that
is at most this old (s; three frames at 30 Hz): tilt and offset change little in 0.1 s."""
MAX_MEMORY_GAP_S = 0.11
"""The previous frame's constraints count only if that frame is at most this old (s)."""
MAX_OFFSET_M = 1.0
"""A landmark more than this (m) from the estimate along the straight is not used: the map end it
was matched to is then not necessarily the feature that took the light (the lab, seed 1: the
estimate 0.27 m past the tee in main_2 matched the light lost into the tee's branch to main_2's
far end, 4.7 m away, and the estimator's along σ of ≈ 1.5 m let the 4.7 m jump through its gate).
Dead reckoning along the lab's straights (≤ 5.8 m) drifts ≤ 0.8 m (measured)."""
_BIG = 1e3

# --- reason bits of the along-pipe measurement (0: a landmark measured) -----------------------------
NO_CUT = 1 << 0
NO_POSE = 1 << 1
NOT_A_CUT = 1 << 2
TOO_WIDE = 1 << 3
AXIS_MISMATCH = 1 << 4
NO_MAP = 1 << 5
FAR_FROM_ESTIMATE = 1 << 6
_REASONS = {
    NO_CUT: "no ring light is lost (no landmark in view)",
    NO_POSE: "no reliable pipe pose within MAX_POSE_AGE_S to predict the rings from",
    NOT_A_CUT: "light is lost where the map does not predict it (or comes back): no consistent position",
    TOO_WIDE: "the position is too uncertain (bracket wider than MAX_BRACKET_M; in a bend, σ over sensor.MAX_BEND_ALONG_STD_M)",
    AXIS_MISMATCH: "the measured pipe axis is not along the map straight of the estimate",
    NO_MAP: "the estimated camera position is not in a straight round pipe of the map",
    FAR_FROM_ESTIMATE: "the landmark lies more than MAX_OFFSET_M from the estimate along the straight",
}


def describe_reason(code: int) -> str:
    """Words for a landmark reason bit mask ('landmark measured' for 0)."""
    return pc.describe_bits(code, _REASONS, ok="landmark measured")


# --- step 1: the rings of the measured pipe ----------------------------------------------------------


def _ring_points(apex_c, axis_c, half_angle, pipe_axis, pipe_centre, radius, n_pts):
    def ring(apex, axis, beta):
        return synthetic.ring_on_cylinder(apex, axis, beta, pipe_centre, pipe_axis, radius, n_pts)

    return jax.vmap(ring)(jnp.asarray(apex_c), jnp.asarray(axis_c), jnp.asarray(half_angle))


def ring_geometry(camera, apex_c, axis_c, half_angle, pipe_axis, pipe_centre, radius, n_pts: int):
    """The rings on the measured cylinder (step 1). Returns ``(level (K, n) m, visible (K, n) bool,
    radial (K, n, 3) m)``: axial level λ ahead of the camera, seen by ``camera`` (field and image),
    and the radial vector from the axis (camera frame). A generator that does not reach the
    cylinder is not visible (level 0, radial 0). ``n_pts`` static."""
    pts, ok = _ring_points(apex_c, axis_c, half_angle, pipe_axis, pipe_centre, radius, n_pts)
    pts = jnp.where(ok[..., None], pts, jnp.array([0.0, 0.0, 1.0]))
    vis, _ = pose_study.visible(synthetic.bearings_from_points(pts), camera)
    visible = ok & vis
    level = pts @ pipe_axis
    radial = pts - pipe_centre - level[..., None] * pipe_axis
    return jnp.where(visible, level, 0.0), visible, jnp.where(visible[..., None], radial, 0.0)


def level_sigma(apex_c, axis_c, half_angle, pipe_axis, pipe_centre, radius, covariance, n_pts: int):
    """(K, n) 1σ (m) of the levels from the pose covariance ``covariance`` (4×4, the chart of
    :func:`mauv.perception.pose_pipe._retract`): σ² = J C Jᵀ, J by ``jax.jacfwd``."""
    def levels(delta):
        a, c = pose_pipe._retract((pipe_axis, pipe_centre), delta)
        pts, ok = _ring_points(apex_c, axis_c, half_angle, a, c, radius, n_pts)
        return jnp.where(ok, jnp.where(ok[..., None], pts, 0.0) @ a, 0.0)

    jac = jax.jacfwd(levels)(jnp.zeros(4))  # (K, n, 4)
    var = jnp.einsum("kni,ij,knj->kn", jac, covariance, jac)
    return jnp.sqrt(jnp.maximum(var, 0.0))


def radial_ned(radial_c, pipe_axis_c, R_wc, e1, sgn):
    """Radial vectors (K, n, 3) from the camera frame to NED, ⟂ the map axis: R_wc = R(q̂) R_bc (the
    ESTIMATED attitude) turned by the smallest rotation that takes R_wc â onto sgn·e₁ (the measured
    axis and the map axis then agree; roll about the axis stays the estimate's)."""
    a = pc.normalize(R_wc @ pipe_axis_c)
    b = sgn * e1
    v = jnp.cross(a, b)
    c = a @ b
    vx = jnp.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    align = jnp.eye(3) + vx + vx @ vx / (1.0 + jnp.maximum(c, -0.999999))  # Rodrigues, a → b
    out = radial_c @ (align @ R_wc).T
    return out - (out @ e1)[..., None] * e1


# --- step 2: which generators are seen ---------------------------------------------------------------


MISBIN_WINDOW = 2
"""Half-width (generators) of the window in which :func:`occupancy` counts a generator's point as
misbinned rather than lost."""


def occupancy(bearings, ring, mask, apex_c, axis_c, half_angle, n_pts: int):
    """(K, n) bool: generator i of ring k has a detected ridge point (step 2). ``bearings`` (N, 3)
    unit camera-frame, ``ring`` (N,) projector index, ``mask`` (N,) detections.

    A point goes to the generator nearest its azimuth about the projector axis. That azimuth
    scatters by up to ≈ 20 mrad under 0.5 px of noise, against half the generators' spacing (21 mrad
    for 150 per ring), so now and then a point lands in its neighbour's slot and leaves its own
    empty — a single "lost" generator in the middle of a ring, which the bracket could read as the
    first light to leave a straight (a false landmark). A slot counts as occupied when it has a
    point, or when the window of ±:data:`MISBIN_WINDOW` slots around it holds at least as many
    points as it has slots (every generator there has its point, one is merely misbinned); where
    light is really lost the window is short of points."""
    apex_c, axis_c, half_angle = jnp.asarray(apex_c), jnp.asarray(axis_c), jnp.asarray(half_angle)
    K = half_angle.shape[0]
    ring = jnp.asarray(ring, jnp.int32)
    pts, ok = pose_pipe.triangulate_cone(bearings, apex_c[ring], axis_c[ring], half_angle[ring])
    phi = pc.azimuth_about(pts, apex_c[ring], axis_c[ring])
    gen = jnp.mod(jnp.round(phi * n_pts / (2.0 * jnp.pi)).astype(jnp.int32), n_pts)
    counts = jnp.zeros((K, n_pts), jnp.int32).at[ring, gen].add((mask & ok).astype(jnp.int32))
    window = sum(jnp.roll(counts, j, axis=1) for j in range(-MISBIN_WINDOW, MISBIN_WINDOW + 1))
    return (counts > 0) | (window >= 2 * MISBIN_WINDOW + 1)


# --- step 3: where the map loses each generator ------------------------------------------------------


def departure(geometry, origin, e1, s_end, sgn, radial, tau):
    """f*_i (…, m): the first forward distance past the map end in [−WINDOW_BEFORE_M,
    WINDOW_AFTER_M] where the wall at W(f) = o + (s_end + sgn f) e₁ + ρ is more than ``tau`` from
    the cylinder (|clearance| > τ); +WINDOW_AFTER_M where it never is. ``radial`` (…, 3) NED ρ.
    A grid of GRID_POINTS samples, then BISECTIONS halvings of the first off-wall cell (≈ 0.15 µm)."""
    geometry = jax.tree.map(jnp.asarray, geometry)
    f_grid = jnp.linspace(-WINDOW_BEFORE_M, WINDOW_AFTER_M, GRID_POINTS)

    def off(f):  # f (…,) → bool (…,)
        w = origin + (s_end + sgn * f)[..., None] * e1 + radial
        return jnp.abs(geo.clearance(geometry, w)) > tau

    offs = jax.vmap(lambda f: off(jnp.broadcast_to(f, radial.shape[:-1])))(f_grid)  # (G, …)
    first = jnp.argmax(offs, axis=0)
    never = ~jnp.any(offs, axis=0)
    hi = f_grid[first]
    lo = jnp.where(first > 0, f_grid[jnp.maximum(first - 1, 0)], f_grid[0] - (f_grid[1] - f_grid[0]))

    def bisect(_, lh):
        lo, hi = lh
        mid = 0.5 * (lo + hi)
        o = off(mid)
        return jnp.where(o, lo, mid), jnp.where(o, mid, hi)

    lo, hi = jax.lax.fori_loop(0, BISECTIONS, bisect, (lo, hi))
    return jnp.where(never, WINDOW_AFTER_M, hi)


# --- steps 4–5: the bracket ---------------------------------------------------------------------------


@pytree_dataclass
class Bracket:
    """The camera's forward position σ past the map end (steps 4–5): ``lo``, ``hi`` (m), ``value``
    σ̂ (m), ``sigma`` (m), ``ok`` (a landmark measured), ``candidate`` (some light lost now, or in
    the previous frame), ``reason`` (bits), ``hi_sigma`` (m: the 1σ of ``hi`` alone, the level's of
    the generator that sets it and the travel's when it came from the previous frame — the
    one-sided bound of step 6)."""

    lo: Array
    hi: Array
    value: Array
    sigma: Array
    ok: Array
    candidate: Array
    reason: Array
    hi_sigma: Array


def bound_violated(br: Bracket, forward_est):
    """Step 6: the estimated camera's forward position past the map end, ``forward_est`` (m), lies
    beyond the bracket's upper bound ``hi`` by more than CUT_SIGMA σ_hi + CUT_TOL_M (and ``hi`` is
    finite: some generator is seen). Returns (bool, the bound's 1σ (m))."""
    margin = CUT_SIGMA * br.hi_sigma + CUT_TOL_M
    violated = (br.hi < 0.5 * _BIG) & jnp.isfinite(forward_est) & (forward_est > br.hi + margin)
    return violated, jnp.maximum(br.hi_sigma, CUT_TOL_M)


def bracket(theta, theta_std, visible, seen, prev_visible, prev_seen, prev_ok, shift, shift_std) -> Bracket:
    """σ ∈ (lo, hi] from the thresholds θ = f* − λ (K, n) and their 1σ ``theta_std`` (the levels'):
    seen generators (``visible & seen``) give σ ≤ θ, lost ones (``visible & ~seen``) σ > θ; with
    ``prev_ok`` the previous frame's (``prev_visible``, ``prev_seen``) do too, shifted by the travel
    ``shift`` Δ (m) with 1σ ``shift_std``."""
    pres = visible & seen
    lost = visible & ~seen
    p_pres = prev_ok & prev_visible & prev_seen
    p_lost = prev_ok & prev_visible & ~prev_seen
    d = jnp.where(prev_ok & jnp.isfinite(shift), shift, 0.0)
    hi_now = jnp.where(pres, theta, _BIG)
    lo_now = jnp.where(lost, theta, -_BIG)
    hi_all = jnp.minimum(hi_now, jnp.where(p_pres, theta + d, _BIG))
    lo_all = jnp.maximum(lo_now, jnp.where(p_lost, theta + d, -_BIG))
    i_hi, i_lo = jnp.argmin(hi_all), jnp.argmax(lo_all)
    hi, lo = hi_all.reshape(-1)[i_hi], lo_all.reshape(-1)[i_lo]
    std = theta_std.reshape(-1)
    via_prev_hi = hi_now.reshape(-1)[i_hi] > hi
    via_prev_lo = lo_now.reshape(-1)[i_lo] < lo
    s_lvl = jnp.maximum(std[i_hi], std[i_lo])
    s_d = jnp.where(via_prev_hi | via_prev_lo, shift_std, 0.0)
    hi_sigma = jnp.sqrt(std[i_hi] ** 2 + jnp.where(via_prev_hi, shift_std, 0.0) ** 2)
    candidate = jnp.any(lost) | jnp.any(p_lost)
    tol = CUT_SIGMA * jnp.sqrt(2.0 * s_lvl**2 + s_d**2) + CUT_TOL_M
    finite = (hi < 0.5 * _BIG) & (lo > -0.5 * _BIG)
    clean = lo <= hi + tol
    width = jnp.maximum(hi - lo, 0.0)
    sigma = jnp.sqrt(width**2 / 12.0 + s_lvl**2 + s_d**2)
    ok = candidate & finite & clean & (width <= MAX_BRACKET_M)
    reason = (jnp.where(candidate, 0, NO_CUT) | jnp.where(candidate & ~clean, NOT_A_CUT, 0)
              | jnp.where(candidate & clean & ~(finite & (width <= MAX_BRACKET_M)), TOO_WIDE, 0)).astype(jnp.int32)
    return Bracket(lo=lo, hi=hi, value=jnp.where(ok, 0.5 * (lo + hi), 0.0), sigma=jnp.where(ok, sigma, 0.0),
                   ok=ok, candidate=candidate, reason=jnp.where(ok, 0, reason), hi_sigma=hi_sigma)
