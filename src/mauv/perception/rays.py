"""Ray–quadric intersections shared by the renderer, the feature simulator and the pose solvers.

A ray is ``x(t) = o + t d`` with origin ``o`` (..., 3) and unit direction ``d`` (..., 3) in any one
frame (m); every function broadcasts over the leading dimensions and runs on NumPy and on
``jax.numpy`` (``mauv.core.xp``). Each returns the ray parameters of the surface crossings (m along
``d``) and a validity mask; ``t`` of an invalid crossing is ``+inf`` so that ``min`` over several
surfaces picks the nearest valid one.

Surfaces (all closed-form, from substituting x(t) into the implicit equation):

- plane ``n·x = s`` (unit normal n, offset s): ``t = (s − n·o)/(n·d)``;
- infinite circular cylinder, axis through ``c`` along unit ``a``, radius R:
  ``|P(o − c) + t P d|² = R²`` with the projector ``P = I − a aᵀ`` — a quadratic
  ``A t² + B t + C = 0`` with ``A = |P d|²``, ``B = 2 (P w)·(P d)``, ``C = |P w|² − R²``, w = o − c;
- one nappe of a right circular cone, apex ``v``, unit axis ``a``, half-angle β (the nappe the
  axis points into): ``((x − v)·a)² = cos²β |x − v|²`` with ``(x − v)·a ≥ 0`` — a quadratic with
  ``A = (d·a)² − cos²β``, ``B = 2((d·a)(w·a) − cos²β d·w)``, ``C = (w·a)² − cos²β |w|²``,
  w = o − v (e.g. D. Eberly, "Intersection of a line and a cone", Geometric Tools, 2000).

The quadratic's roots are computed in the cancellation-free form ``q = −(B + sign(B)√Δ)/2``,
``t = q/A`` and ``C/q`` (Press et al., Numerical Recipes §5.6).
"""

from __future__ import annotations

from typing import Any

from mauv.core.xp import namespace

INF = float("inf")


def _dot(xp, a, b):
    # written out: XLA on CPU runs this several times faster than a reduction over the last axis
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def solve_quadratic(A: Any, B: Any, C: Any):
    """Real roots ``(t_lo, t_hi, real)`` of ``A t² + B t + C = 0`` (broadcast), ``t_lo ≤ t_hi``.

    Where the discriminant is negative ``real`` is False and both roots are ``+inf``. A (near-)
    zero ``A`` degrades to the linear root ``−C/B`` in both slots.
    """
    xp = namespace(A, B, C)
    A, B, C = xp.asarray(A), xp.asarray(B), xp.asarray(C)
    if not xp.issubdtype(xp.result_type(A, B, C), xp.floating):  # keep float32 as float32
        A, B, C = A.astype(float), B.astype(float), C.astype(float)
    disc = B * B - 4.0 * A * C
    real = disc >= 0.0
    sq = xp.sqrt(xp.where(real, disc, 0.0))
    sign_b = xp.where(B >= 0.0, 1.0, -1.0)
    q = -0.5 * (B + sign_b * sq)
    tiny = 1e-300
    q_safe = xp.where(xp.abs(q) > tiny, q, tiny)
    scale = xp.maximum(xp.maximum(xp.abs(A), xp.abs(B)), xp.abs(C))
    linear = xp.abs(A) <= 1e-14 * xp.where(scale > 0.0, scale, 1.0)
    A_safe = xp.where(linear, 1.0, A)
    r1 = q / A_safe
    r2 = C / q_safe
    b_safe = xp.where(xp.abs(B) > tiny, B, tiny)
    lin = -C / b_safe
    r1 = xp.where(linear, lin, r1)
    r2 = xp.where(linear, lin, r2)
    real = real & xp.isfinite(r1) & xp.isfinite(r2)
    lo = xp.where(real, xp.minimum(r1, r2), INF)
    hi = xp.where(real, xp.maximum(r1, r2), INF)
    return lo, hi, real


def ray_plane(o: Any, d: Any, normal: Any, offset: Any, t_min: float = 0.0):
    """Crossing of the ray with the plane ``normal·x = offset``: ``(t, valid)``.

    ``valid`` where the ray is not parallel to the plane and ``t > t_min``.
    """
    xp = namespace(o, d, normal, offset)
    nd = _dot(xp, normal, d)
    no = _dot(xp, normal, o)
    ok = xp.abs(nd) > 1e-15
    t = (offset - no) / xp.where(ok, nd, 1.0)
    valid = ok & (t > t_min)
    return xp.where(valid, t, INF), valid


def ray_cylinder(o: Any, d: Any, centre: Any, axis: Any, radius: Any, t_min: float = 0.0):
    """Crossings of the ray with the infinite cylinder (point ``centre`` on the axis, unit ``axis``,
    radius R): ``(t_near, t_far, valid_near, valid_far)``, each crossing valid when real and
    ``> t_min``. From inside the cylinder only ``t_far`` is valid (the exit)."""
    xp = namespace(o, d, centre, axis, radius)
    w = o - centre
    pw = w - _dot(xp, w, axis)[..., None] * axis
    pd = d - _dot(xp, d, axis)[..., None] * axis
    A = _dot(xp, pd, pd)
    B = 2.0 * _dot(xp, pw, pd)
    C = _dot(xp, pw, pw) - radius * radius
    # a ray along the axis never meets the wall
    along = A <= 1e-24
    lo, hi, real = solve_quadratic(xp.where(along, 1.0, A), B, xp.where(along, 1.0, C))
    real = real & ~along
    v_lo = real & (lo > t_min)
    v_hi = real & (hi > t_min)
    return xp.where(v_lo, lo, INF), xp.where(v_hi, hi, INF), v_lo, v_hi


def ray_cone(o: Any, d: Any, apex: Any, axis: Any, half_angle: Any, t_min: float = 0.0):
    """Crossings of the ray with the forward nappe of a right circular cone (apex, unit axis,
    half-angle β in (0, π/2)): ``(t_near, t_far, valid_near, valid_far)``.

    A crossing is valid when real, ``> t_min`` and on the nappe the axis points into
    (``(x − apex)·axis ≥ 0``). ``d`` must be a unit vector.
    """
    xp = namespace(o, d, apex, axis, half_angle)
    w = o - apex
    cos2 = xp.cos(half_angle) ** 2
    da = _dot(xp, d, axis)
    wa = _dot(xp, w, axis)
    A = da * da - cos2
    B = 2.0 * (da * wa - cos2 * _dot(xp, d, w))
    C = wa * wa - cos2 * _dot(xp, w, w)
    lo, hi, real = solve_quadratic(A, B, C)

    def on_nappe(t):
        return (wa + xp.where(xp.isfinite(t), t, 0.0) * da) >= 0.0

    v_lo = real & (lo > t_min) & on_nappe(lo)
    v_hi = real & (hi > t_min) & on_nappe(hi)
    t_lo = xp.where(v_lo, lo, INF)
    t_hi = xp.where(v_hi, hi, INF)
    # keep the order near/far among the valid ones
    near = xp.minimum(t_lo, t_hi)
    far = xp.where(v_lo & v_hi, xp.maximum(t_lo, t_hi), INF)
    v_near = v_lo | v_hi
    v_far = v_lo & v_hi
    return near, far, v_near, v_far


def cone_generators(apex: Any, axis: Any, half_angle: Any, phi: Any):
    """Unit generator directions of the cone at azimuths ``phi`` (rad) around its axis.

    The azimuth is measured from an arbitrary but fixed reference direction ⟂ axis (the one of
    :func:`perpendicular_basis`); returns (..., n, 3) for phi (n,). ``apex`` is accepted for
    symmetry with the other functions and only fixes the namespace.
    """
    xp = namespace(apex, axis, half_angle, phi)
    e1, e2 = perpendicular_basis(axis)
    phi = xp.asarray(phi, dtype=float)
    c, s = xp.cos(phi)[..., None], xp.sin(phi)[..., None]
    radial = c * e1[..., None, :] + s * e2[..., None, :]
    sb = xp.sin(half_angle)
    cb = xp.cos(half_angle)
    sb = xp.asarray(sb)[..., None, None]
    cb = xp.asarray(cb)[..., None, None]
    return cb * axis[..., None, :] + sb * radial


def perpendicular_basis(axis: Any):
    """Two unit vectors ``(e1, e2)`` completing the unit ``axis`` to a right-handed orthonormal frame
    ``(e1, e2, axis)`` (Frisvad's branch-free construction, J. Graphics Tools 16(2), 2012, with the
    Duff et al. 2017 sign fix)."""
    xp = namespace(axis)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    sign = xp.where(z >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    e1 = xp.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=-1)
    e2 = xp.stack([b, sign + y * y * a, -y], axis=-1)
    return e1, e2
