"""Cone–plane pose (thesis §8.1.1, channel walls): the wall's plane from one light ring, closed
form, IMU choice of the two solutions, refinement, and the full pose in a rectangular channel
(thesis eq. 8.14).

Frames and units: CAMERA frame (OpenCV axes: x right, y down, z optical axis; origin at the
optical centre), m, rad. Inputs are unit bearings of ridge points (camera frame) and the projector
in the camera frame (apex v, unit axis a, half-angle β). A plane is ``n·x = d`` with the unit
normal n pointing from the camera towards the wall and d > 0 its distance from the camera centre;
internally ``p = n/d`` (the plane ``pᵀx = 1``).

Closed form (derivation; it replaces the thesis' "hybrid approach", see ERRATA eq. 8.11)
----------------------------------------------------------------------------------------------
Light cone ``L``: ``(x − v)ᵀ M (x − v) = 0`` with ``M = a aᵀ − cos²β I`` (forward nappe
``(x − v)·a ≥ 0``). Camera rays ``x = t b``. On the plane ``pᵀx = 1`` a ray has ``t = 1/(pᵀb)``;
substituting into L and multiplying by ``(pᵀb)²``::

    bᵀ K(p) b = 0,   K(p) = M − u pᵀ − p uᵀ + c p pᵀ,   u = M v,  c = vᵀ M v.           (D1)

K(p) is the viewing cone of the ring (apex at the camera centre). Completing the square,

    c K(p) = S + w wᵀ,   S = c M − u uᵀ,   w = u − c p.                                  (D2)

S depends on the projector only: it is the apparent contour of L seen from the camera centre
(the Schur complement of L's 4×4 form), a pair of planes through the camera–apex line
(``S v = c u − u c = 0``, so det S = 0 exactly). The camera measures the image conic
``bᵀ Q b = 0`` up to scale, ``κ Q = S + w wᵀ``: the pencil member ``κQ − S`` must be the rank-1
form ``w wᵀ`` (geometrically: the ring touches the contour lines of L at two points and ``w`` is
their chord of contact, Boutteau et al. 2018 reach the same plane pair through the 4×4 pencil
V − λL). So ``det(κQ − S)`` has the root κ = 0 (det S = 0) and a double root κ*:

    det(κQ − S) = κ (det Q κ² − tr(adj(Q) S) κ + tr(adj(S) Q))
    ⇒ κ* = tr(adj(Q) S) / (2 det Q)                                                     (D3)

(with noisy Q the double root splits; κ* is then the vertex of the quadratic, the least-squares
double root). With (σ, e) the dominant eigenpair of ``κ*Q − S`` (σ > 0 for a consistent
conic), ``w = ±√σ e`` and the two planes

    p± = (u ∓ w)/c,    n± = p±/|p±|,   d± = 1/|p±|,    p₊ + p₋ = 2u/c.                   (D4)

Both satisfy (D1) with the same image conic: ``V ∩ L = (π₊ ∩ L) ∪ (π₋ ∩ L)``. A solution is
*physical* when ``d`` is in range, the apex is on the camera's side of the plane, the whole cone
reaches it (closed ellipse: ``n·a > sin β``), and the observed rays meet it in front of the camera
on the forward nappe. ``c = 0`` (camera centre on the light cone) is degenerate and rejected.

Refinement: Levenberg–Marquardt on p with the angular (Sampson) residual of every bearing against
the predicted ring (``pose_common.cone_residual_on_wall`` with the wall ``pᵀy = 1``): the ray ∩
plane is unique, so unlike a ray ∩ light-cone triangulation it does not degenerate where the ray
grazes the cone (for a camera outside the cone that happens twice on every ring).

Thesis errors found here (for docs/errata.md): eq. 8.8 reads ``GᵀEG = λA``; with ``X = G x_E``
mapping ellipse-plane points to camera rays the image conic is ``A ∝ G⁻ᵀ E G⁻¹``, i.e.
``GᵀAG = λE`` (8.12 inherits the swap). Eq. 8.11 ``b² = tan(α/2)‖T‖²``: the minor semi-axis of a
cone section is ``b² = sin²β · |VP₀| |VP₁|`` (VP₀, VP₁ the apex distances to the major-axis
vertices), which only for a plane normal to the axis becomes ``b = ‖T‖ tan β`` (β = α/2; tan,
not tan², and b, not b²). Eq. 8.13 is only a proportionality; exactly
``a/b = cos β / √(cos²θ − sin²β)`` with θ the angle between the cone axis and the plane normal.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mauv.core.pytree import pytree_dataclass
from mauv.perception import pose_common as pc
from mauv.perception.rays import perpendicular_basis

WALL_VERTICAL = 0
WALL_HORIZONTAL = 1
WALL_UNKNOWN = 2
_WALL_KINDS = {"vertical": WALL_VERTICAL, "horizontal": WALL_HORIZONTAL, "unknown": WALL_UNKNOWN}

# rectangular channel: wall ids and their outward unit normals in the channel frame
# (x along the channel, y to the right, z down — the body convention)
WALL_IDS = {"left": 0, "right": 1, "top": 2, "bottom": 3}
_CHANNEL_NORMALS = np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])


@pytree_dataclass
class ConicFit:
    """Image conic ``bᵀ Q b = 0`` of a ring (Q symmetric, ‖Q‖_F = 1, sign arbitrary)."""

    conic: Any  # (3, 3)
    rms_rad: Any  # Sampson angular RMS of the fit
    n_points: Any
    degenerate: Any  # bool: points do not fix a non-degenerate conic


@pytree_dataclass
class PlaneSolutions:
    """The two closed-form planes (D4) of one ring, both returned."""

    normal: Any  # (2, 3) unit, camera → wall
    distance: Any  # (2,) m
    physical: Any  # (2,) bool
    front_fraction: Any  # (2,) share of rays that meet the plane in front, on the forward nappe
    rank1_ratio: Any  # |2nd| / |1st| eigenvalue of κ*Q − S: 0 for exact data
    conic: ConicFit


@pytree_dataclass
class PlaneChoice:
    index: Any  # int: which of the two solutions
    normal: Any  # (3,)
    distance: Any
    deviation: Any  # (2,) rad: each solution's angle from the wall kind's ideal normal
    ambiguous: Any  # bool
    valid: Any  # bool: a physical solution matches the wall kind


@pytree_dataclass
class PlanePose:
    """Refined wall plane ``n·x = d`` in the camera frame with its quality."""

    normal: Any  # (3,)
    distance: Any  # m
    residual_rms_rad: Any
    n_points: Any  # points used
    coverage_deg: Any  # azimuthal coverage of the ring around the cone axis
    normal_std_rad: Any  # predicted RMS angular error of n (both tilt axes together)
    distance_std_m: Any
    covariance: Any  # (3, 3) of p = n/d (1/m²), for the estimated bearing noise
    converged: Any
    reliable: Any
    reason: Any  # pose_common reason bits
    choice: PlaneChoice
    solutions: PlaneSolutions


@pytree_dataclass
class ChannelPose:
    """Camera pose in the channel frame (x along the channel, y right, z down; origin on the
    channel's centre line in the camera's cross-section — the thesis' quasi-inertial frame W)."""

    rotation: Any  # (3, 3) R_cw: channel-frame vectors → camera frame (columns = channel axes)
    position: Any  # (3,) camera centre in the channel frame (x = 0: along-axis from odometry)
    origin_c: Any  # (3,) channel-frame origin in the camera frame (ᴼT_W of eq. 8.14)
    transform: Any  # (4, 4) ᴼH_W of eq. 8.14
    observable: Any  # (3,) bool: [rotation, y, z]
    wall_residual_rad: Any  # (K,) angle between each measured normal and the fitted one
    reliable: Any
    reason: Any


def _sym(q):
    """Symmetric 3×3 from q = [Q11, Q22, Q33, √2 Q12, √2 Q13, √2 Q23] (|q| = ‖Q‖_F)."""
    r = 1.0 / np.sqrt(2.0)
    return jnp.array(
        [[q[0], r * q[3], r * q[4]], [r * q[3], q[1], r * q[5]], [r * q[4], r * q[5], q[2]]]
    )


def _conic_rows(b):
    s = np.sqrt(2.0)
    x, y, z = b[..., 0], b[..., 1], b[..., 2]
    return jnp.stack([x * x, y * y, z * z, s * x * y, s * x * z, s * y * z], axis=-1)


def conic_sampson(Q, b):
    """Angular Sampson residual of unit bearings against ``bᵀQb = 0``: ``bᵀQb / ‖2 P_b Q b‖``."""
    Qb = b @ Q
    f = pc.dot(b, Qb)
    g = 2.0 * (Qb - f[..., None] * b)
    n = jnp.linalg.norm(g, axis=-1)
    return f / jnp.where(n > 1e-300, n, 1e-300)


def fit_viewing_cone(bearings, mask, limits: pc.PoseLimits = pc.DEFAULT_LIMITS) -> ConicFit:
    """Fit the viewing cone ``bᵀQb = 0`` to unit bearings (N, 3) on ``mask`` (N,).

    Hartley-style normalisation on the sphere: rotate the mean bearing to +z and scale the two
    tangential coordinates by their spread (T = diag(1/s, 1/s, 1) R), algebraic fit of the
    normalised conic (smallest eigenvector of the 6×6 scatter matrix, Frobenius-normalised
    parametrisation), de-normalise ``Q = Tᵀ Q' T``, then ``limits.conic_iterations`` robust
    Levenberg–Marquardt steps on the angular Sampson residual (geometric refinement: the
    algebraic fit is biased on short arcs).
    """
    b = jnp.asarray(bearings, dtype=float)
    m = jnp.asarray(mask, dtype=bool)
    n = jnp.sum(m)
    mean = pc.normalize(jnp.sum(jnp.where(m[:, None], b, 0.0), axis=0) + jnp.array([0.0, 0.0, 1e-300]))
    e1, e2 = perpendicular_basis(mean)
    R = jnp.stack([e1, e2, mean])
    bp = b @ R.T
    tang = jnp.sum(jnp.where(m, bp[:, 0] ** 2 + bp[:, 1] ** 2, 0.0))
    axial = jnp.sum(jnp.where(m, bp[:, 2] ** 2, 0.0))
    spread = jnp.maximum(jnp.sqrt(tang / jnp.maximum(axial, 1e-300)), 1e-6)
    T = jnp.diag(jnp.array([1.0 / spread, 1.0 / spread, 1.0])) @ R
    bn = pc.normalize(b @ T.T)
    D = jnp.where(m[:, None], _conic_rows(bn), 0.0)
    w, V = jnp.linalg.eigh(D.T @ D)
    q0 = V[:, 0]
    degenerate = (n < 5) | (w[1] <= 1e-10 * jnp.maximum(w[5], 1e-300))

    rows = _conic_rows(b @ T.T)  # bᵀ(TᵀQ'T)b = rows(Tb)·q

    def linearise(q):
        Q = T.T @ _sym(q) @ T
        Qb = b @ Q
        f = pc.dot(b, Qb)
        g = jnp.linalg.norm(2.0 * (Qb - f[:, None] * b), axis=-1)
        g = jnp.where(g > 1e-300, g, 1e-300)
        J = (rows - jnp.outer(rows @ q, q)) / g[:, None]  # through normalise(q + δ), |q| = 1
        return f / g, J, m

    lm = pc.levenberg_marquardt(
        linearise,
        lambda q: (conic_sampson(T.T @ _sym(q) @ T, b), m),
        lambda q, d: pc.normalize(q + d),
        q0,
        6,
        limits.conic_iterations,
        limits.huber_k,
        limits.sigma_floor_rad,
        limits.step_tol, step_sigma_tol=limits.step_sigma_tol,
    )
    Q = T.T @ _sym(lm.theta) @ T
    Q = Q / jnp.linalg.norm(Q)
    rms = pc.weighted_rms(conic_sampson(Q, b), m.astype(float))
    degenerate = degenerate | (jnp.abs(jnp.linalg.det(Q)) < 1e-12) | ~jnp.all(jnp.isfinite(Q))
    return ConicFit(conic=Q, rms_rad=rms, n_points=n, degenerate=degenerate)


def solve_plane_pair(conic, apex, axis, half_angle):
    """Both planes (D4) from the image conic Q of a ring and the projector (camera frame).

    Returns ``(normals (2, 3), distances (2,), rank1_ratio, degenerate)``; the solution order is
    arbitrary. Exact for an exact conic.
    """
    Q = jnp.asarray(conic, dtype=float)
    v = jnp.asarray(apex, dtype=float)
    M = pc.cone_matrix(jnp.asarray(axis, dtype=float), jnp.asarray(half_angle, dtype=float))
    u = M @ v
    c = v @ u
    S = c * M - jnp.outer(u, u)
    detQ = jnp.linalg.det(Q)
    detQ_safe = jnp.where(jnp.abs(detQ) > 1e-300, detQ, 1e-300)
    kappa = jnp.trace(pc.adjugate3(Q) @ S) / (2.0 * detQ_safe)
    ev, V = jnp.linalg.eigh(kappa * Q - S)
    order = jnp.argsort(jnp.abs(ev))
    sigma = ev[order[2]]
    e = V[:, order[2]]
    rank1 = jnp.abs(ev[order[1]]) / jnp.maximum(jnp.abs(sigma), 1e-300)
    w = jnp.sqrt(jnp.maximum(sigma, 0.0)) * e
    vv = v @ v
    tiny = 1e-9 * vv
    c_safe = jnp.where(jnp.abs(c) > tiny, c, tiny)
    p = jnp.stack([(u - w) / c_safe, (u + w) / c_safe])
    norm_p = jnp.linalg.norm(p, axis=-1)
    normals = p / norm_p[:, None]
    distances = 1.0 / norm_p
    degenerate = (sigma <= 0.0) | (jnp.abs(c) <= tiny) | (vv < 1e-12) | ~jnp.all(jnp.isfinite(p))
    return normals, distances, rank1, degenerate


def _plane_physical(normal, distance, b, m, apex, axis, half_angle, limits):
    nb = b @ normal
    front = nb > 1e-12
    s = jnp.where(front, distance / jnp.where(front, nb, 1.0), 0.0)
    y = s[:, None] * b
    fwd = (y - apex) @ axis > 0.0
    ok = m & front & fwd
    frac = jnp.sum(ok) / jnp.maximum(jnp.sum(m), 1)
    d_ok = (distance >= limits.min_distance_m) & (distance <= limits.max_distance_m)
    apex_side = normal @ apex < distance
    ellipse = normal @ axis > jnp.sin(half_angle)
    physical = d_ok & apex_side & ellipse & (frac >= limits.physical_fraction)
    return physical & jnp.isfinite(distance), frac


def cone_plane_solutions(
    bearings, mask, apex, axis, half_angle, limits: pc.PoseLimits = pc.DEFAULT_LIMITS
) -> PlaneSolutions:
    """Fit the ring's image conic and return both closed-form planes with their physical check."""
    b = jnp.asarray(bearings, dtype=float)
    m = jnp.asarray(mask, dtype=bool)
    apex = jnp.asarray(apex, dtype=float)
    axis = jnp.asarray(axis, dtype=float)
    half_angle = jnp.asarray(half_angle, dtype=float)
    fit = fit_viewing_cone(b, m, limits)
    normals, distances, rank1, degenerate = solve_plane_pair(fit.conic, apex, axis, half_angle)
    physical, frac = jax.vmap(
        lambda n, d: _plane_physical(n, d, b, m, apex, axis, half_angle, limits)
    )(normals, distances)
    degenerate = degenerate | fit.degenerate
    physical = physical & ~degenerate
    fit = ConicFit(conic=fit.conic, rms_rad=fit.rms_rad, n_points=fit.n_points, degenerate=degenerate)
    return PlaneSolutions(
        normal=normals, distance=distances, physical=physical, front_fraction=frac,
        rank1_ratio=rank1, conic=fit,
    )


def wall_kind_code(wall_kind) -> Any:
    """``'vertical'`` (normal ⟂ gravity) → 0, ``'horizontal'`` (normal ∥ gravity) → 1,
    ``'unknown'`` → 2; integer codes (or arrays of them) pass through."""
    if isinstance(wall_kind, str):
        try:
            return _WALL_KINDS[wall_kind]
        except KeyError:
            raise ValueError(
                f"wall_kind: got {wall_kind!r}: allowed {sorted(_WALL_KINDS)}"
            ) from None
    return wall_kind


def choose_plane(
    solutions: PlaneSolutions, gravity_c, wall_kind, limits: pc.PoseLimits = pc.DEFAULT_LIMITS
) -> PlaneChoice:
    """Pick the solution whose normal fits the wall kind given the IMU's gravity direction.

    ``gravity_c``: gravity (down) in the camera frame (any length). Vertical walls have
    ``n ⟂ g``: deviation ``asin|n·ĝ|``; horizontal walls (floor, ceiling) ``n ∥ g``: deviation
    ``acos|n·ĝ|``; unknown: 0. Among the physical solutions the smaller deviation wins;
    ``ambiguous`` when the other one is physical and within ``ambiguity_margin_rad``; ``valid``
    when the winner is physical and deviates less than ``max_wall_deviation_rad``.
    """
    kind = jnp.asarray(wall_kind_code(wall_kind))
    g = pc.normalize(jnp.asarray(gravity_c, dtype=float))
    cos_ng = jnp.clip(jnp.abs(solutions.normal @ g), 0.0, 1.0)
    dev = jnp.where(
        kind == WALL_HORIZONTAL,
        jnp.arccos(cos_ng),
        jnp.where(kind == WALL_VERTICAL, jnp.arcsin(cos_ng), 0.0),
    )
    score = jnp.where(solutions.physical, dev, jnp.inf)
    idx = jnp.argmin(jnp.where(jnp.isfinite(score), score, dev + 10.0))
    best = score[idx]
    other = score[1 - idx]
    ambiguous = jnp.isfinite(other) & ((other - best) < limits.ambiguity_margin_rad)
    valid = jnp.isfinite(best) & (best < limits.max_wall_deviation_rad)
    return PlaneChoice(
        index=idx, normal=solutions.normal[idx], distance=solutions.distance[idx], deviation=dev,
        ambiguous=ambiguous, valid=valid,
    )


def _plane_linearise(p, b, m, apex, axis, half_angle):
    """Angular residuals against the ring on ``pᵀy = 1`` and their Jacobian w.r.t. p:
    s = 1/(pᵀb) ⇒ ∂s/∂p = −s² b; the wall gradient n_w = p ⇒ ∂n_w/∂p = I."""
    pb = b @ p
    front = pb > 1e-12
    s = jnp.where(front, 1.0 / jnp.where(front, pb, 1.0), 0.0)
    r, fwd, dr_ds, dr_dn = pc.cone_residual_on_wall(b, s, p, apex, axis, half_angle)
    ok = m & front & fwd
    J = (-dr_ds * s * s)[:, None] * b + dr_dn  # n_w = p
    return jnp.where(ok, r, 0.0), J, ok


def refine_plane(
    bearings, mask, apex, axis, half_angle, normal0, distance0,
    limits: pc.PoseLimits = pc.DEFAULT_LIMITS,
):
    """Levenberg–Marquardt refinement of the plane ``p = n/d`` on the angular residuals.

    Returns ``(normal, distance, LMResult)``.
    """
    b = jnp.asarray(bearings, dtype=float)
    m = jnp.asarray(mask, dtype=bool)
    p0 = jnp.asarray(normal0, dtype=float) / distance0
    lin = lambda p: _plane_linearise(p, b, m, apex, axis, half_angle)  # noqa: E731
    lm = pc.levenberg_marquardt(
        lin,
        lambda p: (lin(p)[0], lin(p)[2]),
        lambda p, d: p + d,
        p0,
        3,
        limits.iterations,
        limits.huber_k,
        limits.sigma_floor_rad,
        limits.step_tol, step_sigma_tol=limits.step_sigma_tol,
        step_scale=jnp.linalg.norm(p0),
    )
    norm_p = jnp.linalg.norm(lm.theta)
    return lm.theta / norm_p, 1.0 / norm_p, lm


def _plane_std(p, cov):
    norm_p = jnp.linalg.norm(p)
    n = p / norm_p
    Jn = (jnp.eye(3) - jnp.outer(n, n)) / norm_p
    Jd = -p / norm_p**3
    normal_std = jnp.sqrt(jnp.maximum(jnp.trace(Jn @ cov @ Jn.T), 0.0))
    distance_std = jnp.sqrt(jnp.maximum(Jd @ cov @ Jd, 0.0))
    return normal_std, distance_std


def plane_pose(
    bearings, mask, apex, axis, half_angle, gravity_c, wall_kind,
    limits: pc.PoseLimits = pc.DEFAULT_LIMITS,
) -> PlanePose:
    """Whole cone–plane pipeline for one ring: conic fit → both planes (D4) → IMU choice →
    refinement → flags. Pure JAX (jit with ``limits`` static, vmap over frames).

    ``bearings`` (N, 3) unit, camera frame; ``mask`` (N,) the detected points; projector
    ``apex`` (3,), ``axis`` (3,) unit, ``half_angle`` (rad) in the camera frame; ``gravity_c``
    (3,) gravity in the camera frame; ``wall_kind`` see :func:`choose_plane`.
    """
    b = jnp.asarray(bearings, dtype=float)
    m = jnp.asarray(mask, dtype=bool)
    apex = jnp.asarray(apex, dtype=float)
    axis = jnp.asarray(axis, dtype=float)
    half_angle = jnp.asarray(half_angle, dtype=float)
    n_pts = jnp.sum(m)
    sols = cone_plane_solutions(b, m, apex, axis, half_angle, limits)
    choice = choose_plane(sols, gravity_c, wall_kind, limits)
    normal, distance, lm = refine_plane(b, m, apex, axis, half_angle, choice.normal, choice.distance, limits)
    physical, _ = _plane_physical(normal, distance, b, m, apex, axis, half_angle, limits)

    used = lm.mask
    n_used = jnp.sum(used)
    dof = jnp.maximum(n_used - 3, 1)
    rms = pc.weighted_rms(lm.residuals, used.astype(float))
    sigma_hat = rms * jnp.sqrt(n_used / dof)
    cov = pc.covariance(lm.info, sigma_hat)
    normal_std, distance_std = _plane_std(lm.theta, cov)
    sigma_chk = jnp.maximum(sigma_hat, limits.sigma_nominal_rad)
    n_std_chk, d_std_chk = _plane_std(lm.theta, pc.covariance(lm.info, sigma_chk))

    good = used & (jnp.abs(lm.residuals) <= 4.0 * jnp.maximum(lm.scale, limits.sigma_nominal_rad))
    s = distance / jnp.where(used, b @ normal, 1.0)
    phi = pc.azimuth_about(s[:, None] * b, apex, axis)
    coverage = pc.arc_coverage_deg(phi, good)

    finite = jnp.all(jnp.isfinite(normal)) & jnp.isfinite(distance)
    reason = (
        jnp.where(n_pts < limits.min_points, pc.TOO_FEW_POINTS, 0)
        | jnp.where(sols.conic.degenerate | ~finite, pc.DEGENERATE, 0)
        | jnp.where(~choice.valid | ~physical, pc.NONPHYSICAL, 0)
        | jnp.where(choice.ambiguous, pc.AMBIGUOUS, 0)
        | jnp.where(~lm.converged, pc.NOT_CONVERGED, 0)
        | jnp.where(~(rms <= limits.max_residual_rad), pc.HIGH_RESIDUAL, 0)
        | jnp.where(~(coverage >= limits.min_coverage_deg), pc.PARTIAL_ARC, 0)
        | jnp.where(
            ~((n_std_chk <= limits.max_angle_std_rad) & (d_std_chk <= limits.max_position_std_m)),
            pc.UNCERTAIN, 0,
        )
    ).astype(jnp.int32)
    return PlanePose(
        normal=normal, distance=distance, residual_rms_rad=rms, n_points=n_used,
        coverage_deg=coverage, normal_std_rad=normal_std, distance_std_m=distance_std,
        covariance=cov, converged=lm.converged, reliable=reason == 0, reason=reason,
        choice=choice, solutions=sols,
    )


def wall_id_code(wall_id) -> Any:
    """``'left' | 'right' | 'top' | 'bottom'`` → 0..3 (integer codes and arrays pass through)."""
    if isinstance(wall_id, str):
        try:
            return WALL_IDS[wall_id]
        except KeyError:
            raise ValueError(f"wall_id: got {wall_id!r}: allowed {list(WALL_IDS)}") from None
    if isinstance(wall_id, (list, tuple)):
        return np.array([wall_id_code(w) for w in wall_id])
    return wall_id


def channel_pose(
    planes, wall_ids, gravity_c, width, height, valid=None,
    normal_std_rad=None, distance_std_m=None, limits: pc.PoseLimits = pc.DEFAULT_LIMITS,
) -> ChannelPose:
    """Camera pose in a rectangular channel of known ``width`` (y) and ``height`` (z), m, from
    K ≥ 1 wall planes (thesis eq. 8.14, done as a weighted Wahba problem).

    ``planes``: a :class:`PlanePose` stacked over the K walls (e.g. ``jax.vmap`` of
    :func:`plane_pose`; then ``valid`` defaults to its ``reliable`` and the weights to its
    predicted standard deviations), or a tuple ``(normals (K, 3), distances (K,))`` of camera →
    wall unit normals and distances (m, camera frame). ``wall_ids`` (K,)
    ``'left'/'right'/'top'/'bottom'`` or 0..3 (codes under jit, :func:`wall_id_code`);
    ``gravity_c`` (3,) gravity in the camera frame (the channel is level: gravity is the channel's
    +z). ``valid`` (K,) masks walls out; per-wall ``normal_std_rad`` / ``distance_std_m`` weight
    them (defaults from ``limits``).

    Rotation: ``R_cw`` maximises ``Σ wᵢ nᵢᵀ R eᵢ + w_g ĝᵀ R ẑ`` (eᵢ the wall's outward normal in
    the channel frame, wᵢ = 1/σᵢ², w_g = 1/σ_g²) — Markley's SVD solution ``R = U diag(1, 1,
    det UV) Vᵀ`` of ``B = Σ wᵢ nᵢ eᵢᵀ + w_g ĝ ẑᵀ`` (F. L. Markley, J. Astronaut. Sci. 36, 1988).
    With one pair of parallel vertical walls, roll comes from gravity; with horizontal walls
    only, the heading about the channel's z axis is unobservable. Position: each wall gives
    ``eᵢ·p = hᵢ − dᵢ`` (hᵢ = W/2 or H/2, rotation-independent), solved per axis by weighted least
    squares; x (along the channel) is unobservable and set to 0.
    """
    if isinstance(planes, PlanePose):
        normals, distances = planes.normal, planes.distance
        valid = planes.reliable if valid is None else valid
        if normal_std_rad is None:
            normal_std_rad = jnp.maximum(planes.normal_std_rad, 1e-6)
        if distance_std_m is None:
            distance_std_m = jnp.maximum(planes.distance_std_m, 1e-7)
    else:
        normals, distances = planes
    n = jnp.asarray(normals, dtype=float).reshape(-1, 3)
    d = jnp.asarray(distances, dtype=float).reshape(-1)
    K = n.shape[0]
    ids = jnp.asarray(wall_id_code(wall_ids)).reshape(-1)
    ok = jnp.ones((K,), bool) if valid is None else jnp.asarray(valid, dtype=bool).reshape(-1)
    ok = ok & jnp.all(jnp.isfinite(n), axis=-1) & jnp.isfinite(d)
    sn = jnp.full((K,), limits.wall_normal_std_rad) if normal_std_rad is None else jnp.asarray(normal_std_rad)
    sd = jnp.full((K,), limits.wall_distance_std_m) if distance_std_m is None else jnp.asarray(distance_std_m)
    e = jnp.asarray(_CHANNEL_NORMALS)[ids]
    half = jnp.where(ids < 2, 0.5 * width, 0.5 * height)
    g = pc.normalize(jnp.asarray(gravity_c, dtype=float))
    z = jnp.array([0.0, 0.0, 1.0])

    wn = jnp.where(ok, 1.0 / sn**2, 0.0)
    wg = 1.0 / limits.gravity_std_rad**2
    B = jnp.einsum("k,ki,kj->ij", wn, jnp.where(ok[:, None], n, 0.0), e) + wg * jnp.outer(g, z)
    U, S, Vt = jnp.linalg.svd(B)
    sign = jnp.linalg.det(U) * jnp.linalg.det(Vt)
    R = U @ jnp.diag(jnp.array([1.0, 1.0, 1.0]).at[2].set(sign)) @ Vt
    rot_obs = S[1] > 1e-3 * S[0]

    wd = jnp.where(ok, 1.0 / sd**2, 0.0)
    comp = half - d  # eᵢ·p
    num = jnp.einsum("k,kj,k->j", wd, e, comp)
    den = jnp.einsum("k,kj->j", wd, e * e)
    pos = jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), 0.0)
    pos = pos.at[0].set(0.0)
    obs_y = den[1] > 0
    obs_z = den[2] > 0

    pred = (R @ e.T).T
    wall_res = jnp.arccos(jnp.clip(jnp.sum(pred * n, -1), -1.0, 1.0))
    wall_res = jnp.where(ok, wall_res, 0.0)
    grav_res = jnp.arccos(jnp.clip(g @ (R @ z), -1.0, 1.0))
    size_res = jnp.where(ok, jnp.abs(comp - e @ pos), 0.0)  # per-wall disagreement of eᵢ·p
    inconsistent = (
        jnp.any(wall_res > limits.max_wall_disagreement_rad)
        | (grav_res > limits.max_wall_disagreement_rad + 3.0 * limits.gravity_std_rad)
        | jnp.any(size_res > limits.max_size_error_m)
        | jnp.any(ok & ((d <= 0) | (d > jnp.where(ids < 2, width, height))))
    )
    none = jnp.sum(ok) == 0
    reason = (
        jnp.where(none, pc.TOO_FEW_POINTS, 0)
        | jnp.where(~rot_obs | ~(obs_y | obs_z), pc.UNOBSERVABLE, 0)
        | jnp.where(inconsistent, pc.INCONSISTENT, 0)
        | jnp.where(~jnp.all(jnp.isfinite(R)), pc.DEGENERATE, 0)
    ).astype(jnp.int32)
    origin_c = -R @ pos
    H = jnp.eye(4).at[:3, :3].set(R).at[:3, 3].set(origin_c)
    return ChannelPose(
        rotation=R, position=pos, origin_c=origin_c, transform=H,
        observable=jnp.stack([rot_obs, obs_y, obs_z]), wall_residual_rad=wall_res,
        reliable=reason == 0, reason=reason,
    )


def channel_pose_body(pose: ChannelPose, R_bc, t_bc):
    """Body pose in the channel frame from the camera's: ``(R_wb, body_origin_w, rpy)``.

    ``R_bc`` camera → body, ``t_bc`` camera centre in the body frame (m). ``R_wb = R_cwᵀ R_bcᵀ``
    maps body vectors into the channel frame; ``rpy`` its ZYX (roll, pitch, yaw) relative to the
    channel; the body origin's x is relative to the camera's cross-section.
    """
    R_bc = jnp.asarray(R_bc, dtype=float)
    t_bc = jnp.asarray(t_bc, dtype=float)
    R_wb = pose.rotation.T @ R_bc.T
    origin_w = pose.position - R_wb @ t_bc
    return R_wb, origin_w, pc.zyx_from_matrix(R_wb)


def projector_problems(apex_c, axis_c, half_angle, name: str = "projector") -> list[str]:
    """Host-side check of one projector (camera frame) for the cone–plane closed form: the
    messages say what is wrong (empty list = fine). For the lead's load-time validation."""
    apex = np.asarray(apex_c, dtype=float)
    axis = np.asarray(axis_c, dtype=float)
    out = []
    if apex.shape != (3,) or axis.shape != (3,):
        return [f"{name}: apex and axis must be 3-vectors: got shapes {apex.shape}, {axis.shape}"]
    if not abs(np.linalg.norm(axis) - 1.0) < 1e-6:
        out.append(f"{name}.axis: got norm {np.linalg.norm(axis):.6g}: must be a unit vector")
    if not 0.0 < float(half_angle) < np.pi / 2:
        out.append(f"{name}.half_angle: got {float(half_angle):.6g} rad: allowed (0, π/2)")
    vv = apex @ apex
    if vv < 1e-8:
        out.append(f"{name}.apex: got {apex.tolist()}: the apex must not be at the camera centre (≥ 0.1 mm)")
    elif not out:
        cos_gamma = (-apex @ axis) / np.sqrt(vv)
        if abs(cos_gamma**2 - np.cos(half_angle) ** 2) < 1e-4:
            out.append(
                f"{name}: the camera centre lies on the light cone (angle to the axis "
                f"{np.degrees(np.arccos(np.clip(cos_gamma, -1, 1))):.3f}° = half-angle): the ring's "
                "image degenerates to a line"
            )
    return out
