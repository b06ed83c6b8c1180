"""Shared pieces of the structured-light pose solvers: reason codes, limits, the angular residual
of a bearing against a predicted light curve, a robust Levenberg–Marquardt kernel, arc coverage.

Frames: everything here is in the CAMERA frame (OpenCV axes: x right, y down, z along the optical
axis; origin at the optical centre), lengths in m, angles in rad unless a name says ``_deg``.

The angular residual (used by both the cone–plane and the cone–cylinder solvers)
--------------------------------------------------------------------------------
A ridge point is observed as a unit bearing ``b``. For a hypothesised wall W (implicit
``G(y) = 0``) the camera ray ``y = s b`` meets the wall at ``s(b)`` (unique from inside a pipe, and
in front of a plane). The light cone of the projector (apex v, unit axis a, half-angle β) is the
quadric ``F(y) = ((y − v)·a)² − cos²β |y − v|² = 0`` (forward nappe ``(y − v)·a > 0``). The
predicted light curve in the image is the set of bearings with ``f(b) = F(y(b)) = 0``; the
first-order (Sampson) angular distance of an observed bearing from that curve on the unit sphere is

    r = f(b) / ‖P_b ∇_b f‖,        P_b = I − b bᵀ,

with, by implicit differentiation of ``G(s(b) b) = 0`` (``ds = −s ∇G·db / ∇G·b``),

    ∇_b f = s (∇F − ∇G (b·∇F)/(∇G·b)),     ∇F = 2((y − v)·a) a − 2 cos²β (y − v).

``r`` is in radians of bearing, so minimising Σ r² is (to first order) the maximum-likelihood fit
under isotropic angular noise — the image-space residual the brief asks for — and it stays
regular where the camera ray grazes the light cone (a triangulation ``ray ∩ cone`` degenerates
there). See Hartley & Zisserman, *Multiple View Geometry* (2nd ed.) §4.2.6 for the Sampson
approximation.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp

from mauv.core import linalg

# --- reason codes (bit mask; 0 = reliable) -----------------------------------------------------

OK = 0
TOO_FEW_POINTS = 1 << 0
PARTIAL_ARC = 1 << 1
NOT_CONVERGED = 1 << 2
HIGH_RESIDUAL = 1 << 3
NONPHYSICAL = 1 << 4
DEGENERATE = 1 << 5
AMBIGUOUS = 1 << 6
UNOBSERVABLE = 1 << 7
UNCERTAIN = 1 << 8
INCONSISTENT = 1 << 9

_REASONS = {
    TOO_FEW_POINTS: "too few ridge points (no or partial detection)",
    PARTIAL_ARC: "visible arc shorter than the minimum coverage (algebraic fits are biased on short arcs)",
    NOT_CONVERGED: "the iterative refinement did not converge",
    HIGH_RESIDUAL: "angular residual RMS above the limit (the points do not fit the model)",
    NONPHYSICAL: "solution outside the physical range (behind the camera or apex, outside the pipe, ...)",
    DEGENERATE: "degenerate geometry or conic fit (collinear points, camera on the light cone, ...)",
    AMBIGUOUS: "the gravity direction cannot tell the two plane solutions apart",
    UNOBSERVABLE: "part of the pose is not observable from these walls and gravity",
    UNCERTAIN: "predicted standard deviation of the pose above the limit",
    INCONSISTENT: "walls disagree with each other or with the channel size",
}


def describe_bits(code: int, table: dict, ok: str = "reliable", rest=None) -> str:
    """Words for the bits of a reason mask: ``ok`` for 0, else the ``table`` texts of the bits set
    ("; "-joined) and, for bits the table does not name, ``rest(bits)`` (default
    "unknown bits 0x…"). The reason masks of the pose solvers, the structured-light sensor and
    the landmarks all read through this."""
    code = int(code)
    if code == 0:
        return ok
    parts = [text for bit, text in table.items() if code & bit]
    unknown = code & ~sum(table)
    if unknown:
        parts.append(rest(unknown) if rest is not None else f"unknown bits {unknown:#x}")
    return "; ".join(parts)


def describe_reason(code: int) -> str:
    """Human-readable list of the reasons set in a reason bit mask (``'reliable'`` for 0)."""
    return describe_bits(code, _REASONS)


@dataclasses.dataclass(frozen=True)
class PoseLimits:
    """Thresholds and iteration counts of the pose solvers (static: a change recompiles).

    Angles in rad, lengths in m. ``sigma_nominal_rad`` is the bearing noise the predicted standard
    deviations assume at least (0.5 px at 130 px/rad ≈ 3.8 mrad for the r1 fisheye).
    """

    min_points: int = 12
    min_rings: int = 2
    min_coverage_deg: float = 180.0
    max_residual_rad: float = 0.02
    sigma_nominal_rad: float = 0.004
    sigma_floor_rad: float = 1e-5
    huber_k: float = 2.5
    conic_iterations: int = 3
    iterations: int = 8
    step_tol: float = 1e-7
    step_sigma_tol: float = 0.05
    physical_fraction: float = 0.9
    min_distance_m: float = 0.005
    max_distance_m: float = 2.0
    max_tilt_rad: float = math.radians(45.0)
    max_wall_deviation_rad: float = math.radians(15.0)
    ambiguity_margin_rad: float = math.radians(5.0)
    max_angle_std_rad: float = math.radians(1.0)
    max_position_std_m: float = 0.002
    gravity_std_rad: float = math.radians(1.0)
    wall_normal_std_rad: float = math.radians(0.3)
    wall_distance_std_m: float = 0.0005
    max_wall_disagreement_rad: float = math.radians(3.0)
    max_size_error_m: float = 0.003


DEFAULT_LIMITS = PoseLimits()


# --- small linear algebra ----------------------------------------------------------------------


def dot(a, b):
    return jnp.sum(a * b, axis=-1)


def normalize(v):
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def adjugate3(m):
    """Adjugate (transposed cofactor matrix) of 3×3 matrices: ``adj(m) m = det(m) I``."""
    c0 = jnp.cross(m[..., 1, :], m[..., 2, :])
    c1 = jnp.cross(m[..., 2, :], m[..., 0, :])
    c2 = jnp.cross(m[..., 0, :], m[..., 1, :])
    return jnp.stack([c0, c1, c2], axis=-1)


def cone_matrix(axis, half_angle):
    """``M = a aᵀ − cos²β I``: the light cone is ``(x − v)ᵀ M (x − v) = 0`` (thesis eq. 8.3–8.4 in
    a general pose; the thesis' C = tan β)."""
    return axis[..., :, None] * axis[..., None, :] - jnp.cos(half_angle)[..., None, None] ** 2 * jnp.eye(3)


# --- the angular residual --------------------------------------------------------------------


def cone_residual_on_wall(b, s, grad_wall, apex, axis, half_angle):
    """Sampson angular residual (rad) of bearings ``b`` (..., 3) whose rays meet the wall at
    ``y = s b`` with wall gradient ``n_w = grad_wall`` there, against the light cone (apex, axis,
    β), and its partial derivatives.

    Returns ``(r, forward, dr_ds, dr_dn)``: the residual (module docstring), whether ``y`` lies on
    the cone's forward nappe side, ∂r/∂s (...,) and ∂r/∂n_w (..., 3). The residual depends on the
    wall only through s and n_w, so a solver's exact Jacobian is
    ``dr/dθ = ∂r/∂s · ∂s/∂θ + ∂r/∂n_w · ∂n_w/∂θ`` — the normaliser's derivative included, which
    keeps the minimiser that of the Sampson error (freezing it, Sampson's 1982 reweighting, biases
    the fit by a fraction of σ). With ``q = ∇F − n_w (b·∇F)/(n_w·b)``, ``t = P_b s q``,
    ``g = |t|``, ``h = d∇F/ds = 2(b·a) a − 2cos²β b``:
    ``∂g/∂s = g/s + s (t·h − (t·n_w)(b·h)/(n_w·b))/g``,
    ``∇_{n_w} g = −s (b·∇F)/((n_w·b) g) · (t − b (t·n_w)/(n_w·b))``, ``∂r/∂· = (∂F/∂· − r ∂g/∂·)/g``
    with ``∂F/∂s = b·∇F``. Scale of ``grad_wall`` is irrelevant.
    """
    y = s[..., None] * b
    w = y - apex
    wa = dot(w, axis)
    cos2 = jnp.asarray(jnp.cos(half_angle) ** 2)
    F = wa * wa - cos2 * dot(w, w)
    dF = 2.0 * wa[..., None] * axis - 2.0 * cos2[..., None] * w
    gb = dot(grad_wall, b)
    gb = jnp.where(jnp.abs(gb) > 1e-300, gb, 1e-300)
    dFb = dot(b, dF)
    grad_b = s[..., None] * (dF - grad_wall * (dFb / gb)[..., None])
    t = grad_b - dot(grad_b, b)[..., None] * b
    g = jnp.linalg.norm(t, axis=-1)
    g = jnp.where(g > 1e-300, g, 1e-300)
    r = F / g
    h = 2.0 * dot(b, axis)[..., None] * axis - 2.0 * cos2[..., None] * b
    tn = dot(t, grad_wall)
    s_safe = jnp.where(jnp.abs(s) > 1e-300, s, 1e-300)
    dg_ds = g / s_safe + s * (dot(t, h) - tn * dot(b, h) / gb) / g
    dg_dn = (-s * dFb / (gb * g))[..., None] * (t - b * (tn / gb)[..., None])
    dr_ds = (dFb - r * dg_ds) / g
    dr_dn = -(r / g)[..., None] * dg_dn
    return r, wa > 0.0, dr_ds, dr_dn


# --- robust weights and Levenberg–Marquardt ------------------------------------------------------


def masked_median(x, mask, iterations: int = 24):
    """Median of the non-negative ``x`` over ``mask`` by bisection on the value (``iterations``
    halvings of [0, max]; relative precision 2⁻ⁱᵗᵉʳᵃᵗⁱᵒⁿˢ of the range). XLA's CPU sort costs
    ~0.1 ms for 700 values, this ~15 µs."""
    n = jnp.sum(mask)
    need = (n + 1) // 2
    hi0 = jnp.max(jnp.where(mask, x, 0.0))

    def body(_, c):
        lo, hi = c
        mid = 0.5 * (lo + hi)
        enough = jnp.sum(mask & (x <= mid)) >= need
        return jnp.where(enough, lo, mid), jnp.where(enough, mid, hi)

    _, hi = jax.lax.fori_loop(0, iterations, body, (jnp.zeros_like(hi0), hi0))
    return hi


def robust_scale(r, mask, floor):
    """1.4826 · median |r| over the mask (the MAD estimate of σ for Gaussian residuals), ≥ floor."""
    med = masked_median(jnp.abs(r), mask)
    med = jnp.where(jnp.isfinite(med), med, floor)
    return jnp.maximum(1.4826 * med, floor)


def huber_weights(r, mask, tau):
    """IRLS weights of the Huber loss with threshold τ: 1 inside, τ/|r| outside; 0 off the mask."""
    a = jnp.abs(r)
    return jnp.where(mask, jnp.where(a <= tau, 1.0, tau / jnp.where(a > 0, a, 1.0)), 0.0)


def tukey_weights(r, mask, c):
    """IRLS weights of Tukey's biweight with cut-off c: (1 − (r/c)²)² inside, 0 outside (a
    redescending estimator: gross outliers get no weight at all)."""
    u = jnp.clip(r / c, -1.0, 1.0)
    return jnp.where(mask & (jnp.abs(r) < c), (1.0 - u * u) ** 2, 0.0)


def robust_cost(r, mask, tau, penalty, redescend):
    """Σ ρ(r) over the mask plus ρ(penalty) for every point off the mask (so that a step that loses
    points is not rewarded); ρ is Huber's with threshold τ, or Tukey's biweight with cut-off τ
    when ``redescend``."""

    def rho(x):
        a = jnp.abs(x)
        huber = jnp.where(a <= tau, 0.5 * x * x, tau * a - 0.5 * tau * tau)
        u2 = jnp.minimum((x / tau) ** 2, 1.0)
        tukey = tau * tau / 6.0 * (1.0 - (1.0 - u2) ** 3)
        return jnp.where(redescend, tukey, huber)

    return jnp.sum(jnp.where(mask, rho(r), rho(penalty)))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LMResult:
    theta: Any
    residuals: Any  # (N,) rad at the solution
    mask: Any  # (N,) points that took part (inside the robust cut-off)
    weights: Any  # (N,) final Huber weights
    info: Any  # (k, k) JᵀWJ at the solution (per rad² of bearing noise)
    scale: Any  # robust σ estimate of the residuals
    converged: Any  # bool
    last_step: Any  # last step over its tolerance (min of the two criteria; < 1: converged)


def levenberg_marquardt(
    linearise: Callable[[Any], tuple[Any, Any, Any]],
    residual_fn: Callable[[Any], tuple[Any, Any]],
    retract: Callable[[Any, Any], Any],
    theta0: Any,
    n_params: int,
    iterations: int,
    huber_k: float,
    sigma_floor: float,
    step_tol: float,
    step_scale: Any = 1.0,
    penalty: float = 0.1,
    tukey_c: float = 4.685,
    step_sigma_tol: float = 0.05,
    relinearise: bool = False,
) -> LMResult:
    """Robust Levenberg–Marquardt with a fixed iteration count (jit/vmap friendly).

    ``linearise(theta) -> (r (N,), J (N, k), mask (N,))`` gives the residuals and their Jacobian
    w.r.t. the local step δ at 0; ``residual_fn(theta) -> (r, mask)``; ``retract(theta, δ)`` the
    new parameters. Each iteration: IRLS weights from the robust scale σ̂ (MAD) — Huber (threshold
    ``huber_k`` σ̂) for the first half of the iterations, which converges from afar, then Tukey's
    biweight (cut-off ``tukey_c`` σ̂, 95 % Gaussian efficiency) with σ̂ frozen (an MM-estimate,
    Yohai 1987), which gives gross outliers zero weight; damped normal equations ``(JᵀWJ + λ diag(JᵀWJ)) δ = −JᵀWr`` (Marquardt 1963); the step
    kept if the robust cost falls (λ/3) else rejected (λ·4). Converged when the last proposed step
    is below ``step_sigma_tol`` standard deviations of the estimate (``√(δᵀJᵀWJδ)/σ̂``: the
    iteration error left is negligible against the noise — the biweight IRLS converges only
    linearly) or, divided by ``step_scale``, below ``step_tol``. ``info`` is JᵀWJ with the final
    weights.

    ``relinearise``: evaluate each trial point with ``linearise`` instead of ``residual_fn`` and
    carry its Jacobian into the next iteration when the step is kept — the same iterates (when
    ``linearise``'s residuals and mask are ``residual_fn``'s), one residual evaluation fewer per
    iteration where steps are mostly accepted (the pipe solver: ≈ 20 % of its time, measured).
    """
    zero = jnp.zeros((n_params,))
    switch = iterations // 2

    def lin(theta):
        r, J, m = linearise(theta)
        return jnp.where(m, r, 0.0), jnp.where(m[:, None], J, 0.0), m

    def weights(r, m, i, sigma_kept):
        redescend = i >= switch
        # the scale follows the residuals while Huber converges, then stays fixed (an MM-estimate:
        # with a fixed scale the biweight IRLS settles quickly)
        # (a cond, not a where: the frozen iterations skip the median)
        sigma = jax.lax.cond(i > switch, lambda: jnp.asarray(sigma_kept, r.dtype),
                             lambda: robust_scale(r, m, sigma_floor))
        tau = jnp.where(redescend, tukey_c, huber_k) * sigma
        w = jnp.where(redescend, tukey_weights(r, m, tau), huber_weights(r, m, tau))
        return w, tau, redescend, sigma

    def iterate(i, theta, lam, sigma_kept, r, J, m):
        """One damped step from ``theta`` (linearised as r, J, m): ``(trial point, τ, redescend,
        scale, cost at theta, step size over its tolerance)`` — the caller keeps the trial or not."""
        w, tau, redescend, sigma_kept = weights(r, m, i, sigma_kept)
        H = J.T @ (w[:, None] * J)
        g = J.T @ (w * r)
        A = H + lam * jnp.diag(jnp.diag(H)) + 1e-12 * (jnp.trace(H) / n_params + 1e-300) * jnp.eye(n_params)
        delta = -linalg.ldl_solve(A, g)  # A SPD (damped normal equations); no LAPACK in the loop
        delta = jnp.where(jnp.all(jnp.isfinite(delta)), delta, zero)
        theta_new = retract(theta, delta)
        cost_old = robust_cost(r, m, tau, penalty, redescend)
        rel = jnp.linalg.norm(delta / step_scale)
        mahal = jnp.sqrt(jnp.maximum(delta @ H @ delta, 0.0)) / sigma_kept
        step = jnp.minimum(rel / step_tol, mahal / step_sigma_tol)  # < 1: converged
        return theta_new, tau, redescend, sigma_kept, cost_old, step

    def accept(cost_new, cost_old, lam):
        better = jnp.isfinite(cost_new) & (cost_new <= cost_old)
        return better, jnp.where(better, jnp.maximum(lam / 3.0, 1e-9), jnp.minimum(lam * 4.0, 1e6))

    def keep(better, new, old):
        return jax.tree_util.tree_map(lambda a, b: jnp.where(better, a, b), new, old)

    def body(i, carry):
        theta, lam, _, sigma_kept = carry
        r, J, m = lin(theta)
        theta_new, tau, redescend, sigma_kept, cost_old, step = iterate(i, theta, lam, sigma_kept, r, J, m)
        r_new, m_new = residual_fn(theta_new)
        cost_new = robust_cost(jnp.where(m_new, r_new, 0.0), m_new, tau, penalty, redescend)
        better, lam = accept(cost_new, cost_old, lam)
        return keep(better, theta_new, theta), lam, step, sigma_kept

    def body_relinearised(i, carry):
        theta, lam, _, sigma_kept, lin_theta = carry
        theta_new, tau, redescend, sigma_kept, cost_old, step = iterate(i, theta, lam, sigma_kept, *lin_theta)
        lin_new = lin(theta_new)
        cost_new = robust_cost(lin_new[0], lin_new[2], tau, penalty, redescend)
        better, lam = accept(cost_new, cost_old, lam)
        return keep(better, theta_new, theta), lam, step, sigma_kept, keep(better, lin_new, lin_theta)

    start = (theta0, jnp.asarray(1e-3), jnp.asarray(jnp.inf), jnp.asarray(sigma_floor))
    if relinearise:
        theta, _, step, sigma_kept, (r, J, m) = jax.lax.fori_loop(0, iterations, body_relinearised,
                                                                  start + (lin(theta0),))
    else:
        theta, _, step, sigma_kept = jax.lax.fori_loop(0, iterations, body, start)
        r, J, m = lin(theta)
    w, _, _, sigma = weights(r, m, iterations, sigma_kept)
    H = J.T @ (w[:, None] * J)
    return LMResult(
        theta=theta,
        residuals=r,
        mask=m & (w > 0),
        weights=w,
        info=H,
        scale=sigma,
        converged=step < 1.0,
        last_step=step,
    )


def weighted_rms(r, w):
    return jnp.sqrt(jnp.sum(w * r * r) / jnp.maximum(jnp.sum(w), 1e-300))


def covariance(info, sigma):
    """σ² (JᵀWJ)⁻¹ (Gauss–Newton covariance of the parameters for bearing noise σ rad)."""
    k = info.shape[-1]
    scale = jnp.trace(info) / k
    inv = linalg.inv(info + 1e-14 * (scale + 1e-300) * jnp.eye(k))
    return sigma**2 * inv


# --- shared steps of the ring solvers (pose_pipe, pose_bend) -----------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RingInputs:
    """The ridge points and projectors of a ring solver as arrays: bearings ``b`` (N, 3), ``ring``
    (N,) int32, ``mask`` (N,) bool, projectors ``apexes`` (K, 3), ``axes`` (K, 3), ``half_angles``
    (K,) and each point's own projector ``v``, ``a``, ``beta`` (camera frame)."""

    b: Any
    ring: Any
    mask: Any
    apexes: Any
    axes: Any
    half_angles: Any
    v: Any
    a: Any
    beta: Any

    @property
    def K(self) -> int:
        return self.apexes.shape[0]


def ring_inputs(bearings, ring, mask, apexes, axes, half_angles) -> RingInputs:
    """:class:`RingInputs` from the arguments of :func:`mauv.perception.pose_pipe.pipe_pose`."""
    ring = jnp.asarray(ring, dtype=jnp.int32)
    apexes = jnp.asarray(apexes, dtype=float).reshape(-1, 3)
    axes = jnp.asarray(axes, dtype=float).reshape(-1, 3)
    half_angles = jnp.asarray(half_angles, dtype=float).reshape(-1)
    return RingInputs(b=jnp.asarray(bearings, dtype=float), ring=ring, mask=jnp.asarray(mask, dtype=bool),
                      apexes=apexes, axes=axes, half_angles=half_angles, v=apexes[ring], a=axes[ring],
                      beta=half_angles[ring])


def fit_covariances(lm: LMResult, n_params: int, limits: PoseLimits):
    """``(rms, cov, cov_check)`` of a ring fit: the residual RMS (rad) over the points used, the
    Gauss–Newton covariance for the residuals' own σ̂ (RMS corrected for the ``n_params`` fitted)
    and the one for max(σ̂, ``limits.sigma_nominal_rad``) that the UNCERTAIN check uses."""
    used = lm.mask
    n_used = jnp.sum(used)
    rms = weighted_rms(lm.residuals, used.astype(float))
    sigma_hat = rms * jnp.sqrt(n_used / jnp.maximum(n_used - n_params, 1))
    return rms, covariance(lm.info, sigma_hat), covariance(lm.info, jnp.maximum(sigma_hat, limits.sigma_nominal_rad))


def ring_support(wall_points, rings: RingInputs, lm: LMResult, limits: PoseLimits):
    """``(ring_points (K,), coverage_deg (K,), reason)`` of a ring fit: the points each ring keeps
    (inside 4 robust σ), their azimuthal coverage about the projector axis, and the TOO_FEW_POINTS /
    PARTIAL_ARC bits (fewer than ``limits.min_rings`` rings with ``limits.min_points``; a used ring
    seen over less than ``limits.min_coverage_deg``)."""
    K = rings.K
    good = lm.mask & (jnp.abs(lm.residuals) <= 4.0 * jnp.maximum(lm.scale, limits.sigma_nominal_rad))
    phi = azimuth_about(wall_points, rings.v, rings.a)
    in_ring = (rings.ring[None, :] == jnp.arange(K)[:, None]) & good[None, :]
    ring_points = jnp.sum(in_ring, axis=1)
    coverage = jax.vmap(lambda mk: arc_coverage_deg(phi, mk))(in_ring)
    rings_used = ring_points >= limits.min_points
    reason = (jnp.where(jnp.sum(rings_used) < jnp.minimum(limits.min_rings, K), TOO_FEW_POINTS, 0)
              | jnp.where(jnp.any(rings_used & ~(coverage >= limits.min_coverage_deg)), PARTIAL_ARC, 0))
    return ring_points, coverage, reason


# --- arc coverage --------------------------------------------------------------------------------


def arc_coverage_deg(phi, mask, bins: int = 720):
    """Azimuthal coverage (deg) of the angles ``phi`` (rad) on the mask: 360° minus the largest
    circular run of empty bins (``bins`` bins over 360°, 0.5° by default); 0 for no points.

    Binning instead of sorting keeps it cheap under XLA (a sort of 700 values costs ~0.1 ms on
    one core); the result is exact to one bin width.
    """
    two_pi = 2.0 * jnp.pi
    k = jnp.clip(jnp.floor(jnp.mod(phi, two_pi) / two_pi * bins).astype(jnp.int32), 0, bins - 1)
    occ = jnp.zeros((bins,), bool).at[k].max(mask)
    occ2 = jnp.concatenate([occ, occ])
    idx = jnp.arange(2 * bins)
    last = jax.lax.cummax(jnp.where(occ2, idx, -1), axis=0)
    run = jnp.where(last >= 0, idx - last, 0)  # empty bins since the last occupied one
    gap = jnp.max(run[bins:])
    n = jnp.sum(mask)
    return jnp.where(n >= 1, 360.0 * (1.0 - gap / bins), 0.0)


def azimuth_about(points, apex, axis):
    """Azimuth (rad) of points around the axis through ``apex`` (from ``perpendicular_basis``)."""
    from mauv.perception.rays import perpendicular_basis

    e1, e2 = perpendicular_basis(axis)
    w = points - apex
    return jnp.arctan2(dot(w, e2), dot(w, e1))


def zyx_from_matrix(R):
    """ZYX Euler angles (roll, pitch, yaw) of a rotation matrix R = R_z(ψ) R_y(θ) R_x(φ) that maps
    vectors of the rotated frame into the reference frame (same convention as
    ``mauv.core.quaternion.to_euler``); stacked on the last axis."""
    roll = jnp.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = -jnp.arcsin(jnp.clip(R[..., 2, 0], -1.0, 1.0))
    yaw = jnp.arctan2(R[..., 1, 0], R[..., 0, 0])
    return jnp.stack([roll, pitch, yaw], axis=-1)
