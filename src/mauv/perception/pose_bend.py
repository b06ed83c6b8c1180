"""Cone–torus pose (pipe bends, thesis §8.1.2 and §8.1.4 carried into the bend): the camera's
position in the bend's cross-section, its position along the bend and its tilt out of the bend
plane, from two or more light rings on the bend's wall.

A round bend of the network (``mauv.world.geometry``, kind ``arc``) is a piece of a torus: the
centerline ``c(φ) = O + R u(φ)``, ``u(φ) = cos φ e₁ + sin φ e₂``, bend plane normal ``e₃``, tube
radius r; its wall is ``g(x) = r`` with ``g(x) = √((ρ − R)² + ζ²)`` the distance to the core
circle (ρ the distance of x from the bend's axis O + t e₃, ζ = (x − O)·e₃). Frames: NED for the
bend and the camera centre, the CAMERA frame (OpenCV axes) for bearings and projectors; m, rad.

Unknowns and what fixes the rest
--------------------------------
The camera pose has 6 degrees of freedom. A torus is symmetric about its axis, so rotating the
camera and its position together about ``e₃`` changes nothing the rings show: the position along
the bend φ and the camera's heading about ``e₃`` cannot both be measured. Unlike a straight pipe
(where the position along the axis is not observable at all), a bend couples them: the rings
measure the heading RELATIVE to the local tangent ``t(φ)``. With the heading about ``e₃`` taken
from the attitude estimate, the rings therefore measure φ. The roll about ``t(φ)`` is also taken
from the estimate (gravity), as in the straight pipe (:func:`mauv.perception.pose_pipe.pipe_pose_body`).
Fitted (4): ``θ = (ρ, ζ, φ, α)`` — the camera centre ``c = O + ρ u(φ) + ζ e₃`` and a rotation α
of the camera about ``u₀ = u(φ̂)`` (its tilt out of the bend plane; the axis fixed at the
estimate's φ̂, so that the parameters are absolute and the rotations about ``e₃`` and the
tangent stay exactly the estimate's): ``R_wc = Exp(α u₀) R̂_wc``.

An error ε of the estimated heading about ``e₃`` moves the fitted solution rigidly by ε about the
bend's axis: ρ, ζ, α stay exact, and φ is off by ε. So the arc length along the bend is measured
to ``R·√(σ_φ² + σ_ε²)``, σ_ε the attitude estimate's 1σ about ``e₃``.

Method
------
- *Wall hit.* Each camera ray ``c + s d`` (``d = R_wc b``) leaves the tube (the camera is inside
  it) at the smallest s with ``g = r``: sphere tracing (``s ← s + r − g``: g is the exact
  distance to the core circle, so ``r − g`` is the exact distance to the wall from inside and a
  step never passes the wall; Hart 1996) and Newton on ``g(c + s d) − r``. The first exit is the
  visible wall point (occlusion by the bend's own inner wall included).
- *Residual.* The Sampson angular distance of each bearing from its light cone at that wall point
  (:func:`mauv.perception.pose_common.cone_residual_on_wall`, the straight pipe's residual with the
  torus' wall gradient), so every ring point is weighted by how much it constrains the pose.
- *Derivatives.* ``s`` enters the residual through one Newton step from the converged, gradient-
  stopped trace, ``s = s₀ − (g(c + s₀d) − r)/(∇g·d)``, whose derivative at convergence is the
  implicit-function derivative ``∂s/∂θ = −(∂g/∂θ)/(∇g·d)``; the Jacobian in θ is forward-mode
  autodiff of the whole chain.
- *Fit.* The robust Levenberg–Marquardt of :func:`mauv.perception.pose_common.levenberg_marquardt`
  (Huber then Tukey, fixed iteration count), started from the estimate.

The light rings on a torus for the synthesis and the tests: :func:`ring_on_tube` (each generator
ray from the projector's apex to its first exit from the tube).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from mauv.core import linalg
from mauv.core import quaternion as quat
from mauv.core.pytree import pytree_dataclass
from mauv.perception import pose_common as pc
from mauv.perception import rays

TRACE_STEPS = 48
"""Sphere-tracing steps of :func:`tube_exit` (a ray at 35° to the wall converges by ≈ 0.43 per step)."""
NEWTON_STEPS = 3
GAUSS_NEWTON_STEPS = 3
"""Plain Gauss–Newton steps before the robust fit (:func:`_gauss_newton`)."""
PHI_MARGIN_M = 0.03
"""How far (m of arc at the centerline) beyond a bend's ends the fitted camera may lie and still
count as in the bend (:data:`pose_common.NONPHYSICAL` beyond)."""


@pytree_dataclass
class Tube:
    """A bend's torus (NED): centre ``centre`` O of the bend circle, ``e1`` (O → arc start),
    ``e2`` (travel direction at the start), ``e3 = e1 × e2``; ``bend_radius`` R, ``radius`` r (m),
    ``angle`` θ (rad, the arc's extent: φ ∈ [0, θ])."""

    centre: Any
    e1: Any
    e2: Any
    e3: Any
    bend_radius: Any
    radius: Any
    angle: Any


def tube_of(rows, index) -> Tube:
    """The :class:`Tube` of row ``index`` of a :class:`mauv.world.geometry.WorldGeometry`'s rows
    (an ``arc`` primitive; JAX-indexable)."""
    return Tube(centre=rows.origin[index], e1=rows.e1[index], e2=rows.e2[index], e3=rows.e3[index],
                bend_radius=rows.bend_radius[index], radius=rows.r0[index], angle=rows.length[index] / rows.bend_radius[index])


def core_distance(tube: Tube, x):
    """``(g, n)``: distance of the points x (..., 3, NED) from the core circle and its gradient
    ``n = ∇g`` (unit, the outward wall normal through x)."""
    d = x - tube.centre
    zeta = d @ tube.e3
    h = d - zeta[..., None] * tube.e3
    rho2 = jnp.sum(h * h, axis=-1)
    rho = jnp.sqrt(jnp.where(rho2 > 1e-24, rho2, 1e-24))
    u = h / rho[..., None]
    dr = rho - tube.bend_radius
    g2 = dr * dr + zeta * zeta
    g = jnp.sqrt(jnp.where(g2 > 1e-24, g2, 1e-24))
    n = (dr[..., None] * u + zeta[..., None] * tube.e3) / g[..., None]
    return g, n


def tube_exit(tube: Tube, origin, directions):
    """First exit of the rays ``origin + s d`` (origin (3,) or (N, 3) inside the tube, unit
    directions (N, 3), NED) from the full torus tube: ``(s (N,), valid (N,))`` (module docstring:
    sphere tracing, then Newton). ``valid``: the origin is inside and the trace met the wall."""
    origin = jnp.broadcast_to(origin, directions.shape)
    r = tube.radius

    def trace(_, s):
        g, _ = core_distance(tube, origin + s[:, None] * directions)
        return s + jnp.maximum(r - g, 0.0)

    s = jax.lax.fori_loop(0, TRACE_STEPS, trace, jnp.zeros(directions.shape[0]))

    def newton(_, s):
        g, n = core_distance(tube, origin + s[:, None] * directions)
        slope = jnp.sum(n * directions, axis=-1)
        ok = slope > 1e-9
        return jnp.where(ok, s - (g - r) / jnp.where(ok, slope, 1.0), s)

    s = jax.lax.fori_loop(0, NEWTON_STEPS, newton, s)
    g0, _ = core_distance(tube, origin)
    g, n = core_distance(tube, origin + s[:, None] * directions)
    valid = (g0 < r) & (jnp.abs(g - r) <= 1e-9 + 1e-9 * r) & (s > 0.0) & (jnp.sum(n * directions, axis=-1) > 0.0)
    return jnp.where(valid, s, 0.0), valid


def ring_on_tube(apex_w, generators_w, tube: Tube):
    """Wall points (N, 3, NED) where the generator rays (unit, (N, 3)) from ``apex_w`` first meet
    the tube's wall, and whether they do."""
    s, ok = tube_exit(tube, apex_w, generators_w)
    return apex_w + s[:, None] * generators_w, ok


def visible_from(tube: Tube, centre_w, points_w, tol: float = 1e-7):
    """Whether the camera at ``centre_w`` sees each wall point (N, 3): its ray leaves the tube at
    that point, not before (the bend's inner wall can hide light behind it)."""
    v = points_w - centre_w
    dist = jnp.linalg.norm(v, axis=-1)
    s, ok = tube_exit(tube, centre_w, v / jnp.where(dist > 0.0, dist, 1.0)[:, None])
    return ok & (s >= dist - tol)


def _u(tube: Tube, phi):
    return jnp.cos(phi) * tube.e1 + jnp.sin(phi) * tube.e2


def camera_centre(tube: Tube, rzp):
    """Camera centre (NED) of the bend coordinates ``rzp = (ρ, ζ, φ)``."""
    return tube.centre + rzp[0] * _u(tube, rzp[2]) + rzp[1] * tube.e3


def bend_coordinates(tube: Tube, x):
    """``(ρ, ζ, φ)`` of a point x (3, NED): distance from the bend's axis, height along e₃, angle
    from e₁ towards e₂ (rad, in (−π, π])."""
    d = x - tube.centre
    zeta = d @ tube.e3
    return jnp.stack([jnp.linalg.norm(d - zeta * tube.e3), zeta, jnp.arctan2(d @ tube.e2, d @ tube.e1)])


def tangent(tube: Tube, phi):
    """Unit centerline tangent at angle φ (direction of increasing φ)."""
    return -jnp.sin(phi) * tube.e1 + jnp.cos(phi) * tube.e2


def _rotation(theta, u0, R_wc0):
    """Camera → NED rotation of the parameters: the estimate turned by α about the fixed axis u₀."""
    return quat.rotation_matrix(quat.exp(theta[3] * u0)) @ R_wc0


def _residuals(tube: Tube, theta, u0, R_wc0, b, m, v_i, a_i, beta_i):
    """Angular residuals (N,) and their mask for the parameters ``theta = (ρ, ζ, φ, α)``."""
    rzp = theta[:3]
    R_wc = _rotation(theta, u0, R_wc0)
    c = camera_centre(tube, rzp)
    d = b @ R_wc.T
    s0, hit = tube_exit(tube, jax.lax.stop_gradient(c), jax.lax.stop_gradient(d))
    s0 = jax.lax.stop_gradient(s0)
    g, n = core_distance(tube, c + s0[:, None] * d)
    slope = jnp.sum(n * d, axis=-1)
    s = s0 - (g - tube.radius) / jnp.where(slope > 1e-9, slope, 1.0)
    _, n = core_distance(tube, c + s[:, None] * d)
    n_c = n @ R_wc  # R_wcᵀ n: the wall gradient in the camera frame
    r, fwd, _, _ = pc.cone_residual_on_wall(b, s, n_c, v_i, a_i, beta_i)
    ok = m & hit & fwd
    return jnp.where(ok, r, 0.0), ok


def _gauss_newton(linearise, retract, theta, steps: int, penalty: float = 0.1):
    """``steps`` plain (least-squares) Gauss–Newton steps, each kept only if Σr² (+ penalty² per
    point lost from the mask) falls: from an estimate centimetres off they converge quadratically,
    where the robust LM's first IRLS weights (scale from the residuals of a far-off start) crawl."""

    def cost(r, m):
        return jnp.sum(jnp.where(m, r * r, penalty * penalty))

    def body(_, carry):
        th, lin = carry
        r, J, m = lin
        J = jnp.where(m[:, None], J, 0.0)
        r = jnp.where(m, r, 0.0)
        H = J.T @ J
        H = H + 1e-9 * (jnp.trace(H) / H.shape[0] + 1e-300) * jnp.eye(H.shape[0])
        delta = -linalg.ldl_solve(H, J.T @ r)
        delta = jnp.where(jnp.all(jnp.isfinite(delta)), delta, 0.0)
        th_new = retract(th, delta)
        lin_new = linearise(th_new)
        better = cost(lin_new[0], lin_new[2]) <= cost(r, m)
        return jax.tree.map(lambda a, b: jnp.where(better, a, b), (th_new, lin_new), (th, lin))

    theta, _ = jax.lax.fori_loop(0, steps, body, (theta, linearise(theta)))
    return theta


@pytree_dataclass
class BendPose:
    """Camera pose in a bend (:func:`bend_pose`): NED camera centre ``centre`` and rotation ``R_wc``
    (the fitted tilt applied to the estimate), the bend coordinates ``coords`` (ρ, ζ, φ), the
    covariance (4, 4) of the local step (ρ, ζ in m, φ, α in rad), ``phi_std_rad``,
    ``offset_std_m`` (RMS of the cross-section position error), residual RMS (rad), points used
    (total and per ring), ring coverage (deg), ``converged``, ``reliable`` and ``reason``
    (:mod:`mauv.perception.pose_common` bits); ``wall_points`` (N, 3, NED) where the solution puts
    each bearing's light on the torus, and ``used`` (N,) the points the fit kept — for a check
    against the map (the torus is the wall only inside the bend's sector)."""

    centre: Any
    R_wc: Any
    coords: Any
    covariance: Any
    phi_std_rad: Any
    offset_std_m: Any
    residual_rms_rad: Any
    n_points: Any
    ring_points: Any
    ring_coverage_deg: Any
    converged: Any
    reliable: Any
    reason: Any
    wall_points: Any
    used: Any


def bend_pose(bearings, ring, mask, apexes, axes, half_angles, tube: Tube, centre0, R_wc0,
              limits: pc.PoseLimits = pc.DEFAULT_LIMITS) -> BendPose:
    """Camera pose in the bend ``tube`` from K light rings (module docstring). Pure JAX.

    ``bearings`` (N, 3) unit, ``ring`` (N,) projector index, ``mask`` (N,) — camera frame, as for
    :func:`mauv.perception.pose_pipe.pipe_pose`; ``apexes`` (K, 3), ``axes`` (K, 3), ``half_angles``
    (K,) the projectors in the camera frame; ``centre0`` (3, NED) and ``R_wc0`` (3, 3, camera →
    NED) the estimated camera pose: the start of the fit, and the heading about e₃ and the roll
    the fit keeps.
    """
    rings = pc.ring_inputs(bearings, ring, mask, apexes, axes, half_angles)
    b, m, v_i, a_i, beta_i = rings.b, rings.mask, rings.v, rings.a, rings.beta
    R_wc0 = jnp.asarray(R_wc0, dtype=float)
    rzp0 = bend_coordinates(tube, jnp.asarray(centre0, dtype=float))
    u0 = _u(tube, rzp0[2])
    theta0 = jnp.concatenate([rzp0, jnp.zeros(1)])

    def residual_fn(theta):
        return _residuals(tube, theta, u0, R_wc0, b, m, v_i, a_i, beta_i)

    def linearise(theta):
        r, ok = residual_fn(theta)
        J = jax.jacfwd(lambda th: residual_fn(th)[0])(theta)
        return r, J, ok

    def retract(theta, delta):
        return theta + delta

    r_tube, R = tube.radius, tube.bend_radius
    theta0 = _gauss_newton(linearise, retract, theta0, GAUSS_NEWTON_STEPS)
    lm = pc.levenberg_marquardt(
        linearise, residual_fn, retract, theta0, 4, limits.iterations, limits.huber_k,
        limits.sigma_floor_rad, limits.step_tol, step_sigma_tol=limits.step_sigma_tol,
        step_scale=jnp.array([r_tube, r_tube, r_tube / R, 1.0]), relinearise=True,
    )
    rzp = lm.theta[:3]
    R_wc = _rotation(lm.theta, u0, R_wc0)
    centre = camera_centre(tube, rzp)

    rms, cov, cov_chk = pc.fit_covariances(lm, 4, limits)
    offset_std = jnp.sqrt(jnp.maximum(cov[0, 0] + cov[1, 1], 0.0))
    offset_chk = jnp.sqrt(jnp.maximum(cov_chk[0, 0] + cov_chk[1, 1], 0.0))
    tilt_chk = jnp.sqrt(jnp.maximum(cov_chk[3, 3], 0.0))

    # wall points of the solution: per-ring counts and azimuthal coverage around each projector
    d = b @ R_wc.T
    s, _ = tube_exit(tube, centre, d)
    y = s[:, None] * b
    ring_points, coverage, support = pc.ring_support(y, rings, lm, limits)

    tilt = jnp.abs(lm.theta[3])
    in_tube = jnp.hypot(rzp[0] - R, rzp[1]) < r_tube
    margin = PHI_MARGIN_M / R
    in_arc = (rzp[2] >= -margin) & (rzp[2] <= tube.angle + margin)
    finite = jnp.all(jnp.isfinite(rzp)) & jnp.all(jnp.isfinite(R_wc))
    reason = (
        support
        | jnp.where(~lm.converged, pc.NOT_CONVERGED, 0)
        | jnp.where(~(rms <= limits.max_residual_rad), pc.HIGH_RESIDUAL, 0)
        | jnp.where(~(in_tube & in_arc & (tilt <= limits.max_tilt_rad)), pc.NONPHYSICAL, 0)
        | jnp.where(~finite, pc.DEGENERATE, 0)
        | jnp.where(~((tilt_chk <= limits.max_angle_std_rad) & (offset_chk <= limits.max_position_std_m)),
                    pc.UNCERTAIN, 0)
    ).astype(jnp.int32)
    return BendPose(
        centre=centre, R_wc=R_wc, coords=rzp, covariance=cov, phi_std_rad=jnp.sqrt(jnp.maximum(cov[2, 2], 0.0)),
        offset_std_m=offset_std, residual_rms_rad=rms, n_points=jnp.sum(lm.mask), ring_points=ring_points,
        ring_coverage_deg=coverage, converged=lm.converged, reliable=reason == 0, reason=reason,
        wall_points=centre + y @ R_wc.T, used=lm.mask,
    )


def generators_world(apex_c, axis_c, half_angle, R_wc, centre_w, n_pts: int):
    """The K projectors' generator rays in NED: apexes (K, 3) and unit directions (K, n, 3) at
    ``n_pts`` equal azimuths (those of :func:`mauv.perception.synthetic.ring_on_cylinder`)."""
    phi = 2.0 * jnp.pi * jnp.arange(n_pts) / n_pts
    g_c = jax.vmap(lambda a, ax, be: rays.cone_generators(a, ax, be, phi))(apex_c, axis_c, half_angle)
    return centre_w + apex_c @ R_wc.T, g_c @ R_wc.T


def pose_in_bend(prim, frac: float, radial: float, height: float, yaw: float = 0.0, pitch: float = 0.0,
                 t_bc=(0.085, 0.0, 0.0)):
    """A body pose (NumPy: origin (3,) NED, quaternion (4,) body→NED) with the CAMERA CENTRE (body
    point ``t_bc``) in the bend ``prim`` (a :class:`mauv.world.geometry.Primitive` of kind arc) at
    ``frac`` of its arc length, ``radial`` m outward (along u(φ)) and ``height`` m along e₃ off the
    centerline, body x along the tangent turned by ``yaw`` about e₃ and ``pitch`` about u(φ), body z
    as near down as that allows. For studies and tests."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    s = frac * prim.length
    phi = s / prim.bend_radius
    u = np.cos(phi) * prim.e1 + np.sin(phi) * prim.e2
    c = prim.point_at(s) + radial * u + height * prim.e3
    x = prim.tangent_at(s)
    z = np.array([0.0, 0.0, 1.0]) - x[2] * x
    z /= np.linalg.norm(z)
    R = Rotation.from_rotvec(yaw * prim.e3 + pitch * u).as_matrix() @ np.stack([x, np.cross(z, x), z], 1)
    qx, qy, qz, qw = Rotation.from_matrix(R).as_quat()
    return c - R @ np.asarray(t_bc, dtype=float), np.array([qw, qx, qy, qz])
