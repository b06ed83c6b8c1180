"""Cone–cylinder pose (thesis §8.1.2, pipes): radial offset and pitch/yaw relative to the pipe axis
from two or more light rings (coaxial ring projectors, or 3–4 radial cones).

Frames and units: CAMERA frame (OpenCV axes, origin at the optical centre), m, rad. The pipe wall
is the cylinder of KNOWN radius R through the point c along the unit axis â. Inputs: unit bearings
(N, 3) of ridge points, the index of the projector (ring) each point belongs to, a detection mask,
and the K projectors in the camera frame (apexes (K, 3), unit axes (K, 3), half-angles (K,)).

Method
------
1. Initial guess (pose-free): each bearing is triangulated as its ray ∩ the forward nappe of its
   light cone (``rays.ray_cone``; for a camera inside the cone — the r1 pipe rig — the crossing is
   unique). The points are projected on the plane ⟂ the initial axis (the previous estimate, or the
   mean projector axis) and a Kåsa circle fit (linear least squares of
   ``ξ² + η² = 2c₁ξ + 2c₂η + k``; I. Kåsa, IEEE Trans. Instrum. Meas. 25, 1976) gives the axis
   position.
2. Refinement of the 4 DOF (axis direction 2, axis position 2) by robust Levenberg–Marquardt on
   the angular residuals (``pose_common.cone_residual_on_wall``): for the hypothesised cylinder,
   each camera ray meets the wall at y = s b (unique: the camera is inside the pipe), and the
   residual is the Sampson angular distance of b from the predicted light curve
   ``F_cone(y(b)) = 0``. This is the image-space residual — the depth of a triangulated point is
   much less certain than its bearing (the ray and the light generator cross at ~30° for the far
   ring), so 3-D point-to-cylinder distances would weight the rings wrongly; the angular residual
   weights every point by how much it actually constrains the pose. The local chart: axis
   ``â' = normalise(â + δ₁e₁ + δ₂e₂)``, point ``c' = c + δ₃e₁ + δ₄e₂`` re-footed ⟂ â' through the
   camera centre, (e₁, e₂) = ``perpendicular_basis(â)``.

Outputs: the axis (oriented along the mean projector axis), the camera centre's radial offset
(3-vector ⟂ â from the axis to the camera centre, and its two components in the basis
``e_x = normalise(P x̂_c)``, ``e_y = â × e_x`` — camera x and y projected ⟂ the axis), residual RMS,
per-ring point counts and azimuthal coverage (around each projector axis), the Gauss–Newton
covariance and the reliability flags. :func:`pipe_pose_body` turns it into the body frame with
roll from gravity.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from mauv.core import linalg
from mauv.core.pytree import pytree_dataclass
from mauv.perception import pose_common as pc
from mauv.perception import rays


@pytree_dataclass
class PipePose:
    """Pose of the camera relative to a pipe of known radius (camera frame)."""

    axis: Any  # (3,) unit pipe-axis direction, camera frame
    centre: Any  # (3,) foot of the perpendicular from the camera centre onto the axis
    offset: Any  # (3,) radial offset of the camera centre from the axis (⟂ axis), m
    offset_2: Any  # (2,) offset components along e_x, e_y (module docstring), m
    residual_rms_rad: Any
    residual_rms_m: Any  # RMS of (distance of the triangulated point to the axis − R)
    n_points: Any  # points used
    ring_points: Any  # (K,) points used per ring
    ring_coverage_deg: Any  # (K,) azimuthal coverage per ring
    covariance: Any  # (4, 4) of the local step [tilt₁, tilt₂ (rad), shift₁, shift₂ (m)]
    tilt_std_rad: Any  # predicted RMS angular error of the axis (both tilts together)
    offset_std_m: Any  # predicted RMS error of the 2-D offset
    converged: Any
    reliable: Any
    reason: Any


@pytree_dataclass
class PipeBodyPose:
    """Body pose relative to the pipe: pipe frame x = axis (forward), z = gravity ⟂ axis (down)."""

    axis_b: Any  # (3,) pipe axis in the body frame
    offset_b: Any  # (3,) body origin's radial offset from the axis, body frame, m
    offset_pipe: Any  # (2,) that offset along the pipe frame's y (right) and z (down), m
    rpy: Any  # (3,) roll, pitch, yaw of the body relative to the pipe frame (ZYX), rad
    rotation: Any  # (3, 3) R_pb: body vectors → pipe frame
    roll_observable: Any  # False when the pipe is (near) vertical
    reliable: Any
    reason: Any


def triangulate_cone(bearings, apex, axis, half_angle):
    """Camera ray ∩ forward nappe of the light cone (camera frame): ``(points (N, 3), valid)``.

    The first crossing in front of the camera; from inside the cone it is the only one.
    """
    b = jnp.asarray(bearings, dtype=float)
    t_near, _, v_near, _ = rays.ray_cone(jnp.zeros(3), b, apex, axis, half_angle)
    return jnp.where(v_near[:, None], t_near[:, None] * b, 0.0), v_near


def _wall_hit(b, axis, centre, radius):
    t_near, t_far, v_near, v_far = rays.ray_cylinder(jnp.zeros(3), b, centre, axis, radius)
    s = jnp.where(v_near, t_near, t_far)
    ok = v_near | v_far
    s = jnp.where(ok, s, 0.0)
    y = s[:, None] * b
    w = y - centre
    grad = w - (w @ axis)[:, None] * axis
    return s, y, grad, ok


def _retract(theta, delta):
    axis, centre = theta
    e1, e2 = rays.perpendicular_basis(axis)
    a = pc.normalize(axis + delta[0] * e1 + delta[1] * e2)
    c = centre + delta[2] * e1 + delta[3] * e2
    c = c - (c @ a) * a
    return a, c


def _linearise(theta, b, m, v_i, a_i, beta_i, radius):
    """Angular residuals of the bearings for the cylinder ``theta = (axis, centre)`` and their
    exact Jacobian w.r.t. the local step δ of :func:`_retract`."""
    axis, centre = theta
    s, y, grad, ok = _wall_hit(b, axis, centre, radius)
    r, fwd, dr_ds, dr_dn = pc.cone_residual_on_wall(b, s, grad, v_i, a_i, beta_i)
    ok = m & ok & fwd
    # local step δ = (axis tilt along e₁, e₂; axis shift along e₁, e₂):
    # ∂s/∂δ from G(s b; â, c) = |P_â(y − c)|² − R² = 0, w = y − c, n_w = P_â w:
    #   ∂s/∂δ = [(w·â)(w·e₁), (w·â)(w·e₂), w·e₁, w·e₂] / (n_w·b)
    #   ∂n_w/∂δⱼ = P_â(∂s_j b − dcⱼ) − (w·daⱼ) â − (w·â) daⱼ
    e1, e2 = rays.perpendicular_basis(axis)
    w = y - centre
    wa = w @ axis
    gb = pc.dot(grad, b)
    gb = jnp.where(jnp.abs(gb) > 1e-300, gb, 1e-300)
    we1, we2 = w @ e1, w @ e2
    ds = jnp.stack([wa * we1, wa * we2, we1, we2], axis=-1) / gb[:, None]
    rn_a = dr_dn @ axis
    rn_pb = pc.dot(dr_dn, b) - rn_a * (b @ axis)  # ∇r·P_â b
    rn_e1, rn_e2 = dr_dn @ e1, dr_dn @ e2
    dn = jnp.stack(
        [
            -we1 * rn_a - wa * rn_e1,
            -we2 * rn_a - wa * rn_e2,
            -rn_e1,
            -rn_e2,
        ],
        axis=-1,
    ) + ds * rn_pb[:, None]
    J = dr_ds[:, None] * ds + dn
    return jnp.where(ok, r, 0.0), J, ok


def _residual(theta, b, m, v_i, a_i, beta_i, radius):
    axis, centre = theta
    s, _, grad, ok = _wall_hit(b, axis, centre, radius)
    r, fwd, _, _ = pc.cone_residual_on_wall(b, s, grad, v_i, a_i, beta_i)
    ok = m & ok & fwd
    return jnp.where(ok, r, 0.0), ok


def _kasa_centre(points, mask, axis):
    e1, e2 = rays.perpendicular_basis(axis)
    xi, eta = points @ e1, points @ e2
    A = jnp.stack([2.0 * xi, 2.0 * eta, jnp.ones_like(xi)], -1)
    A = jnp.where(mask[:, None], A, 0.0)
    rhs = jnp.where(mask, xi * xi + eta * eta, 0.0)
    N = A.T @ A
    sol = linalg.ldl_solve(N + 1e-15 * (jnp.trace(N) + 1e-300) * jnp.eye(3), A.T @ rhs)
    ok = (jnp.sum(mask) >= 3) & jnp.all(jnp.isfinite(sol))
    return jnp.where(ok, sol[0] * e1 + sol[1] * e2, 0.0)


def pipe_pose(
    bearings, ring, mask, apexes, axes, half_angles, radius, axis0=None,
    limits: pc.PoseLimits = pc.DEFAULT_LIMITS,
) -> PipePose:
    """Pipe pose from K light rings (module docstring). Pure JAX: jit with ``limits`` static.

    ``bearings`` (N, 3) unit, ``ring`` (N,) int projector index in [0, K), ``mask`` (N,) bool;
    ``apexes`` (K, 3), ``axes`` (K, 3) unit, ``half_angles`` (K,) rad — camera frame; ``radius``
    the pipe radius (m); ``axis0`` (3,) the initial axis (previous estimate), default the mean
    projector axis.
    """
    rings = pc.ring_inputs(bearings, ring, mask, apexes, axes, half_angles)
    b, m, axes = rings.b, rings.mask, rings.axes
    v_i, a_i, beta_i = rings.v, rings.a, rings.beta
    mean_axis = pc.normalize(jnp.sum(axes, axis=0))
    a0 = mean_axis if axis0 is None else pc.normalize(jnp.asarray(axis0, dtype=float))

    pts, tri_ok = triangulate_cone(b, v_i, a_i, beta_i)
    c0 = _kasa_centre(pts, m & tri_ok, a0)
    c0 = c0 - (c0 @ a0) * a0

    def linearise(theta):
        return _linearise(theta, b, m, v_i, a_i, beta_i, radius)

    lm = pc.levenberg_marquardt(
        linearise, lambda th: _residual(th, b, m, v_i, a_i, beta_i, radius), _retract, (a0, c0), 4, limits.iterations, limits.huber_k,
        limits.sigma_floor_rad, limits.step_tol, step_sigma_tol=limits.step_sigma_tol, step_scale=jnp.array([1.0, 1.0, radius, radius]),
        relinearise=True,  # _linearise's residuals and mask are _residual's
    )
    axis, centre = lm.theta
    flip = jnp.where(axis @ mean_axis < 0.0, -1.0, 1.0)
    axis = flip * axis
    offset = -(centre - (centre @ axis) * axis)
    ex = jnp.array([1.0, 0.0, 0.0])
    ex = pc.normalize(ex - (ex @ axis) * axis)
    ey = jnp.cross(axis, ex)
    offset_2 = jnp.stack([offset @ ex, offset @ ey])

    used = lm.mask
    n_used = jnp.sum(used)
    rms, cov, cov_chk = pc.fit_covariances(lm, 4, limits)
    tilt_std = jnp.sqrt(jnp.maximum(cov[0, 0] + cov[1, 1], 0.0))
    offset_std = jnp.sqrt(jnp.maximum(cov[2, 2] + cov[3, 3], 0.0))
    tilt_chk = jnp.sqrt(jnp.maximum(cov_chk[0, 0] + cov_chk[1, 1], 0.0))
    offset_chk = jnp.sqrt(jnp.maximum(cov_chk[2, 2] + cov_chk[3, 3], 0.0))

    # wall points of the solution: metric residual, coverage per ring
    _, y, grad, _ = _wall_hit(b, axis, centre, radius)
    dist_tri = jnp.linalg.norm(pts - centre - ((pts - centre) @ axis)[:, None] * axis, axis=-1)
    rms_m = pc.weighted_rms(dist_tri - radius, (used & tri_ok).astype(float))
    ring_points, coverage, support = pc.ring_support(y, rings, lm, limits)

    tilt = jnp.arccos(jnp.clip(axis @ mean_axis, -1.0, 1.0))
    finite = jnp.all(jnp.isfinite(axis)) & jnp.all(jnp.isfinite(offset))
    reason = (
        support
        | jnp.where(~lm.converged, pc.NOT_CONVERGED, 0)
        | jnp.where(~(rms <= limits.max_residual_rad), pc.HIGH_RESIDUAL, 0)
        | jnp.where(~((jnp.linalg.norm(offset) < radius) & (tilt <= limits.max_tilt_rad)), pc.NONPHYSICAL, 0)
        | jnp.where(~finite, pc.DEGENERATE, 0)
        | jnp.where(
            ~((tilt_chk <= limits.max_angle_std_rad) & (offset_chk <= limits.max_position_std_m)),
            pc.UNCERTAIN, 0,
        )
    ).astype(jnp.int32)
    return PipePose(
        axis=axis, centre=centre, offset=offset, offset_2=offset_2, residual_rms_rad=rms,
        residual_rms_m=rms_m, n_points=n_used, ring_points=ring_points,
        ring_coverage_deg=coverage, covariance=cov, tilt_std_rad=tilt_std, offset_std_m=offset_std,
        converged=lm.converged, reliable=reason == 0, reason=reason,
    )


def pipe_pose_body(pose: PipePose, R_bc, t_bc, gravity_b, min_roll_angle_rad: float = 0.17) -> PipeBodyPose:
    """Body-frame pose relative to the pipe from a camera-frame :class:`PipePose`.

    ``R_bc`` camera → body (3×3), ``t_bc`` camera centre in the body frame (m), ``gravity_b``
    gravity in the body frame (from the IMU, any length). Pipe frame: x_p = the axis oriented
    forward (x_p·x_b ≥ 0), z_p = gravity's component ⟂ the axis (down), y_p = z_p × x_p. ``rpy``
    are the ZYX angles of R_pb (body → pipe): pitch and yaw are the body's angles relative to the
    pipe axis, roll is relative to the gravity-levelled pipe frame. When the pipe is within
    ``min_roll_angle_rad`` of vertical, roll is unobservable: z_p falls back to the body z
    projected ⟂ the axis (roll reads 0) and the pose is flagged UNOBSERVABLE.
    """
    R_bc = jnp.asarray(R_bc, dtype=float)
    t_bc = jnp.asarray(t_bc, dtype=float)
    g = pc.normalize(jnp.asarray(gravity_b, dtype=float))
    xp = R_bc @ pose.axis
    xp = jnp.where(xp[0] < 0.0, -xp, xp)
    c_b = R_bc @ pose.centre + t_bc
    offset_b = -(c_b - (c_b @ xp) * xp)
    g_perp = g - (g @ xp) * xp
    observable = jnp.linalg.norm(g_perp) > jnp.sin(min_roll_angle_rad)
    zb = jnp.array([0.0, 0.0, 1.0])
    zb_perp = zb - (zb @ xp) * xp
    zp = pc.normalize(jnp.where(observable, g_perp, zb_perp))
    yp = jnp.cross(zp, xp)
    R_pb = jnp.stack([xp, yp, zp])
    rpy = pc.zyx_from_matrix(R_pb)
    reason = (pose.reason | jnp.where(observable, 0, pc.UNOBSERVABLE)).astype(jnp.int32)
    return PipeBodyPose(
        axis_b=xp, offset_b=offset_b, offset_pipe=jnp.stack([offset_b @ yp, offset_b @ zp]),
        rpy=rpy, rotation=R_pb, roll_observable=observable, reliable=reason == 0, reason=reason,
    )
