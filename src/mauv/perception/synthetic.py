"""Ground-truth light curves: where a projector's light cone meets a wall, exactly.

These are the oracles of the pose tests and of the perception benchmarks. Everything is in one
frame of the caller's choice (for the pose solvers: the CAMERA frame, OpenCV axes, m), and runs on
NumPy or ``jax.numpy`` (``mauv.core.xp``).

A projector is a right circular light cone: apex ``v`` (3), unit axis ``a`` (3), half-angle β
(rad). Its generators are ``g(φ) = cos β · a + sin β (cos φ e₁ + sin φ e₂)`` with the fixed basis
``(e₁, e₂) = perpendicular_basis(a)`` (``rays.cone_generators``). The light ring on a wall is the
set of first crossings of the generator rays ``x(t) = v + t g(φ)``, ``t > 0``, with the wall:

- plane ``n·x = s``: ``t = (s − n·v)/(n·g)`` (``rays.ray_plane``), a conic section;
- cylinder (point ``c`` on the axis, unit axis ``â``, radius R): the smaller positive root of the
  quadratic of ``rays.ray_cylinder`` — from inside the pipe the only one (the exit), a quartic
  space curve (thesis §8.1.2).

A generator that never reaches the wall (parallel to it, pointing away) is returned invalid with a
NaN point. Visibility from a camera (field of view, occlusion by the hull) is not decided here.
"""

from __future__ import annotations

from typing import Any

from mauv.core.xp import namespace
from mauv.perception import rays


def _azimuths(xp, n_pts: int, phi0: float = 0.0):
    return phi0 + 2.0 * xp.pi * xp.arange(n_pts) / n_pts


def ring_on_plane(apex: Any, axis: Any, half_angle: Any, normal: Any, offset: Any, n_pts: int,
                  phi0: float = 0.0):
    """Light ring of the cone (apex, axis, β) on the plane ``normal·x = offset``.

    ``n_pts`` generators at equally spaced azimuths ``φ_k = φ₀ + 2πk/n`` (rad, around the cone axis
    from ``perpendicular_basis(axis)[0]``). Returns ``(points (n, 3) m, valid (n,) bool)``; invalid
    points (generator parallel to or pointing away from the plane) are NaN.
    """
    xp = namespace(apex, axis, normal)
    apex = xp.asarray(apex, dtype=float)
    axis = xp.asarray(axis, dtype=float)
    normal = xp.asarray(normal, dtype=float)
    phi = _azimuths(xp, n_pts, phi0)
    g = rays.cone_generators(apex, axis, half_angle, phi)
    t, valid = rays.ray_plane(apex, g, normal, offset)
    pts = apex + xp.where(valid, t, 0.0)[..., None] * g
    return xp.where(valid[..., None], pts, xp.nan), valid


def ring_on_cylinder(apex: Any, axis: Any, half_angle: Any, centre: Any, pipe_axis: Any,
                     radius: Any, n_pts: int, phi0: float = 0.0):
    """Light ring of the cone (apex, axis, β) on the cylinder through ``centre`` along the unit
    ``pipe_axis`` with ``radius`` (m): the first crossing of each generator ray with the wall.

    Same azimuths and return convention as :func:`ring_on_plane`.
    """
    xp = namespace(apex, axis, centre, pipe_axis)
    apex = xp.asarray(apex, dtype=float)
    axis = xp.asarray(axis, dtype=float)
    phi = _azimuths(xp, n_pts, phi0)
    g = rays.cone_generators(apex, axis, half_angle, phi)
    t_near, t_far, v_near, v_far = rays.ray_cylinder(apex, g, centre, pipe_axis, radius)
    t = xp.where(v_near, t_near, t_far)
    valid = v_near | v_far
    pts = apex + xp.where(valid, t, 0.0)[..., None] * g
    return xp.where(valid[..., None], pts, xp.nan), valid


def bearings_from_points(points_c: Any):
    """Unit bearing vectors ``x/|x|`` of points in the camera frame (origin = optical centre)."""
    xp = namespace(points_c)
    return points_c / xp.linalg.norm(points_c, axis=-1, keepdims=True)


def perturb_bearings(key: Any, bearings: Any, sigma_rad: Any):
    """Bearings rotated by an isotropic Gaussian angular error of ``sigma_rad`` per tangent axis.

    Each bearing b moves along ``δ = σ (z₁ e₁ + z₂ e₂)`` in its tangent plane (``e₁, e₂ ⟂ b``,
    z ~ N(0, 1)) and is mapped back to the sphere by the exponential map
    ``b' = cos|δ| b + sin|δ| δ/|δ|``, so the angle between b and b' is |δ| (Rayleigh, RMS √2 σ).
    ``sigma_rad`` broadcasts against the leading shape (per-point σ allowed). JAX only (PRNG).
    """
    import jax
    import jax.numpy as jnp

    bearings = jnp.asarray(bearings, dtype=float)
    z = jax.random.normal(key, bearings.shape[:-1] + (2,), dtype=bearings.dtype)
    e1, e2 = rays.perpendicular_basis(bearings)
    sig = jnp.asarray(sigma_rad, dtype=bearings.dtype)[..., None]
    delta = sig * (z[..., 0:1] * e1 + z[..., 1:2] * e2)
    ang = jnp.linalg.norm(delta, axis=-1, keepdims=True)
    safe = jnp.where(ang > 0.0, ang, 1.0)
    return jnp.cos(ang) * bearings + jnp.where(ang > 0.0, jnp.sin(ang) / safe, 1.0) * delta
