"""Camera models: pinhole (Brown–Conrady) and fisheye (Kannala–Brandt), body mount, media (§4.3).

Frames and units (perception contract)
--------------------------------------
* CAMERA frame = OpenCV convention: origin at the optical centre (entrance pupil), z along the
  optical axis (out of the lens), x to the right in the image (increasing u), y down (increasing v).
* Pixels ``(u, v)``: u = column, v = row, pixel CENTRES at integer coordinates; an image array is
  ``[v, u]`` of shape ``(H, W)``; the image covers ``[-0.5, W-0.5] × [-0.5, H-0.5]``.
* Bearings are unit 3-vectors in the camera frame, *in the water* (the direction of the incoming ray
  outside the housing). A fisheye bearing may have z < 0 (field of view beyond 180°).
* Mount: ``R_bc`` (3×3) maps camera-frame vectors to body-frame vectors (its columns are the camera
  axes in body coordinates), ``t_bc`` is the optical centre in the body frame (m). Body: x forward,
  y starboard, z down; the vehicle attitude q = [w, x, y, z] rotates body → NED (DESIGN.md).

Lens models (normalised image coordinates ``(x'', y'')``, ``u = f_x x'' + c_x``, ``v = f_y y'' + c_y``)
--------------------------------------------------------------------------------------------------
* ``"pinhole"`` — Brown–Conrady radial-tangential distortion in OpenCV's order
  ``dist = [k1, k2, p1, p2, k3]`` (D. C. Brown, "Decentering distortion of lenses", Photogramm. Eng.
  32(3), 1966; OpenCV ``calib3d`` camera model). With ``a = x/z``, ``b = y/z``, ``r² = a² + b²``::

      L   = 1 + k1 r² + k2 r⁴ + k3 r⁶
      x'' = a L + 2 p1 a b + p2 (r² + 2 a²)
      y'' = b L + p1 (r² + 2 b²) + 2 p2 a b

  valid for z > 0 only (field angle θ = atan(r) < 90°).
* ``"fisheye"`` — Kannala–Brandt / OpenCV-fisheye ``dist = [k1, k2, k3, k4]`` (J. Kannala, S. S.
  Brandt, "A generic camera model and calibration method for conventional, wide-angle, and fish-eye
  lenses", IEEE TPAMI 28(8), 2006, eq. 6 truncated to 4 terms; OpenCV ``cv::fisheye``)::

      θ   = atan2(√(x² + y²), z)                      (field angle, valid on [0, π))
      θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)
      x'' = θ_d cos φ,   y'' = θ_d sin φ,   φ = atan2(y, x)

  OpenCV evaluates θ = atan(√(a² + b²)) on a = x/z, b = y/z, which folds a ray at θ > 90° onto
  180° − θ and flips its azimuth; the bearing form above is the same function on θ < 90° and
  stays right beyond it. cos φ, sin φ are computed as x/ρ, y/ρ with the ratio ``atan2(ρ, z)/ρ``
  replaced by its series ``1/z − ρ²/(3 z³)`` at the axis, so values and JAX gradients stay finite
  there. With k = 0 the model is the equidistant projection r = f θ.

The inverse maps are fixed-iteration (jittable) solvers: for the fisheye a bracketed (safeguarded)
Newton iteration on θ_d(θ) = t over [0, max_field_angle]; for the pinhole Newton's method on the
2-D distortion map with its analytic Jacobian. Both need the map to be one-to-one on the valid
field, which :func:`make_camera` checks (monotone radial function, positive Jacobian determinant).

Media (thesis §4.3)
-------------------
* ``"in_water"`` — the lens is calibrated in water (the thesis' fisheye with its front element in
  contact with water): intrinsics used as they are, bearings are water bearings.
* ``"dome_port"`` — air calibration behind a dome port concentric with the entrance pupil: every
  chief ray crosses the dome along its normal and is not refracted, so the air intrinsics hold.
* ``"flat_port"`` — air calibration behind a thin flat port at the entrance pupil, perpendicular to
  the optical axis. Snell's law at the port (n_air = 1): a water ray at field angle θ_w enters at
  θ_a with ``sin θ_a = n_water sin θ_w``, azimuth unchanged; water rays beyond
  ``θ_w = asin(1/n_water)`` (≈ 48.6° for n = 1.333) cannot be imaged (the reverse of total internal
  reflection). Paraxially ``tan θ_a ≈ n θ_w``, so the in-water focal length is ``f_w ≈ n f_a``
  (the familiar 1.33× magnification / narrower field of a flat port), and the port adds a radial
  distortion of its own (pincushion: r = f tan(asin(n sin θ_w)) grows faster than f n tan θ_w).

``max_field_angle`` is the lens' own field limit *inside the camera* (the angle at which its
calibration holds); for a flat port the water-side limit is further cut by the refraction. Near the
critical angle the flat port is ill-conditioned by nature (dθ_a/dθ_w = n cos θ_w / cos θ_a → ∞): a
water bearing rounded to float64 reprojects to ~1e-16/cos θ_a rad inside the camera.

Every function takes NumPy or JAX arrays (``mauv.core.xp``), broadcasts over leading dimensions and
runs under ``jax.jit`` / ``jax.vmap`` (the :class:`Camera` is a pytree; its model, size and medium are
static). Entries flagged invalid carry finite but meaningless values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from mauv.core import quaternion as quat
from mauv.core.pytree import pytree_dataclass, static_field
from mauv.core.xp import namespace
from mauv.io.config import ConfigError, ConfigProblem, StrictModel, raise_problems

MODELS = ("pinhole", "fisheye")
MEDIA = ("in_water", "flat_port", "dome_port")
N_WATER = 1.333
"""Refractive index of water in the visible (≈ 1.333 at 20 °C, 589 nm; ≈ 1.337 at 450 nm)."""
DIST_LEN = {"pinhole": (5, "[k1, k2, p1, p2, k3]"), "fisheye": (4, "[k1, k2, k3, k4]")}
ORTHONORMAL_TOL = 1e-9
FISHEYE_ITERATIONS = 12
PINHOLE_ITERATIONS = 12
"""Fixed solver steps of :func:`unproject` (4–8 reach machine precision on realistic lenses; a pixel
whose solve has not converged is flagged invalid, never returned as a confident bearing)."""
PINHOLE_RESIDUAL_TOL = 1e-9
"""Largest accepted residual (normalised image units) of the pinhole undistortion in float64
(scaled by √(eps/eps_64) in lower precision: ≈ 2e-5 in float32)."""
FIELD_TOL = 1e-12
"""Relative slack on max_field_angle so that a bearing exactly on the limit survives rounding."""
_AXIS_RHO = 1e-8  # below this lateral bearing component the series of atan2(ρ, z)/ρ is exact


@pytree_dataclass
class Camera:
    """A calibrated camera on the vehicle (build it with :func:`make_camera` or :func:`camera_from_spec`).

    Static: ``model`` ("pinhole" | "fisheye"), ``width``, ``height`` (px), ``medium``
    ("in_water" | "flat_port" | "dome_port"). Leaves: ``fx``, ``fy``, ``cx``, ``cy`` (px); ``dist``
    (pinhole [k1, k2, p1, p2, k3], fisheye [k1, k2, k3, k4]); ``max_field_angle`` (rad, half-angle
    from the optical axis inside the camera); ``R_bc`` (3×3 camera→body); ``t_bc`` (optical centre in
    body axes, m); ``n_water`` (refractive index of the water, used by ``"flat_port"``).
    """

    model: str = static_field()
    width: int = static_field()
    height: int = static_field()
    medium: str = static_field()
    fx: Any
    fy: Any
    cx: Any
    cy: Any
    dist: Any
    max_field_angle: Any
    R_bc: Any
    t_bc: Any
    n_water: Any


def _dot(a, b):
    return (a * b).sum(axis=-1)


def _floating(xp, a):
    """``a`` as an array of its own floating dtype (float32 stays float32; integers become float)."""
    a = xp.asarray(a)
    return a if xp.issubdtype(a.dtype, xp.floating) else a.astype(float)


def intrinsic_matrix(cam: Camera):
    """The 3×3 camera matrix K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (OpenCV, zero skew)."""
    xp = namespace(cam)
    z = xp.zeros_like(xp.asarray(cam.fx, dtype=float))
    o = xp.ones_like(z)
    return xp.stack([xp.stack([cam.fx, z, cam.cx]), xp.stack([z, cam.fy, cam.cy]), xp.stack([z, z, o])])


# ------------------------------------------------------------------------------ lens polynomials


def _fisheye_poly(k, s):
    """θ_d/θ = 1 + k1 s + k2 s² + k3 s³ + k4 s⁴ with s = θ² (Kannala–Brandt, Horner form)."""
    return 1.0 + s * (k[..., 0] + s * (k[..., 1] + s * (k[..., 2] + s * k[..., 3])))


def _fisheye_dpoly(k, s):
    """dθ_d/dθ = 1 + 3 k1 s + 5 k2 s² + 7 k3 s³ + 9 k4 s⁴ (s = θ²)."""
    return 1.0 + s * (3.0 * k[..., 0] + s * (5.0 * k[..., 1] + s * (7.0 * k[..., 2] + s * 9.0 * k[..., 3])))


def _pinhole_distort(k, a, b):
    """Brown–Conrady map (a, b) → (x'', y'') and its Jacobian entries (j_aa, j_ab, j_bb); j_ba = j_ab."""
    k1, k2, p1, p2, k3 = k[..., 0], k[..., 1], k[..., 2], k[..., 3], k[..., 4]
    r2 = a * a + b * b
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3)  # dL/d(r²)
    xd = a * radial + 2.0 * p1 * a * b + p2 * (r2 + 2.0 * a * a)
    yd = b * radial + p1 * (r2 + 2.0 * b * b) + 2.0 * p2 * a * b
    j_aa = radial + 2.0 * a * a * dradial + 2.0 * p1 * b + 6.0 * p2 * a
    j_ab = 2.0 * a * b * dradial + 2.0 * p1 * a + 2.0 * p2 * b
    j_bb = radial + 2.0 * b * b * dradial + 6.0 * p1 * b + 2.0 * p2 * a
    return xd, yd, j_aa, j_ab, j_bb


# --------------------------------------------------------------------------------- refraction


def refract_water_to_air(d_w, n_water):
    """Flat port at the entrance pupil, normal = optical axis: water bearing → bearing inside the camera.

    Snell (n_air = 1): sin θ_a = n sin θ_w with the azimuth kept, i.e. the lateral components scale
    by n: ``d_a = (n x_w, n y_w, √(1 − n² ρ_w²))`` for the unit ``d_w`` with ρ_w² = x_w² + y_w².
    Returns ``(d_a, valid)``; invalid where the water ray points backwards (z_w ≤ 0) or lies beyond
    the critical angle asin(1/n).
    """
    xp = namespace(d_w, n_water)
    d_w = d_w / xp.linalg.norm(d_w, axis=-1, keepdims=True)
    n = _floating(xp, n_water)[..., None]
    lateral = n * d_w[..., :2]
    s2 = _dot(lateral, lateral)
    valid = (d_w[..., 2] > 0.0) & (s2 < 1.0)
    z = xp.sqrt(xp.where(valid, 1.0 - s2, 1.0))
    return xp.concatenate([lateral, z[..., None]], axis=-1), valid


def refract_air_to_water(d_a, n_water):
    """Inverse of :func:`refract_water_to_air`: ``d_w = (x_a/n, y_a/n, √(1 − ρ_a²/n²))``.

    Valid for rays inside the camera with z_a > 0 (a flat port passes nothing at or beyond 90°).
    """
    xp = namespace(d_a, n_water)
    d_a = d_a / xp.linalg.norm(d_a, axis=-1, keepdims=True)
    n = _floating(xp, n_water)[..., None]
    lateral = d_a[..., :2] / n
    s2 = _dot(lateral, lateral)
    valid = d_a[..., 2] > 0.0
    z = xp.sqrt(xp.maximum(1.0 - s2, 0.0))
    return xp.concatenate([lateral, z[..., None]], axis=-1), valid


# --------------------------------------------------------------------------------- projection


def _lens_project(cam: Camera, d):
    """Lens model only (bearing inside the camera → pixel): ``(u, v, theta, ok)``."""
    xp = namespace(cam, d)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    rho2 = x * x + y * y
    if cam.model == "fisheye":
        near_axis = (rho2 < _AXIS_RHO**2) & (z > 0.0)
        rho = xp.sqrt(xp.where(near_axis, 1.0, rho2))
        z_safe = xp.where(near_axis, z, 1.0)
        # g = θ/ρ: the factor that turns (x, y) into θ·(cos φ, sin φ)
        g = xp.where(near_axis, 1.0 / z_safe - rho2 / (3.0 * z_safe**3), xp.arctan2(rho, z) / rho)
        theta2 = rho2 * g * g
        scale = g * _fisheye_poly(cam.dist, theta2)  # θ_d/ρ
        xn, yn = x * scale, y * scale
        theta = xp.sqrt(theta2)
        ok = xp.isfinite(theta)
    else:
        ok = z > 0.0
        zs = xp.where(ok, z, 1.0)
        a, b = x / zs, y / zs
        xn, yn, *_ = _pinhole_distort(cam.dist, a, b)
        theta = xp.arctan2(xp.sqrt(rho2), z)
    u = cam.fx * xn + cam.cx
    v = cam.fy * yn + cam.cy
    ok = ok & (theta <= cam.max_field_angle * (1.0 + FIELD_TOL)) & xp.isfinite(u) & xp.isfinite(v)
    return u, v, theta, ok


def inside_image(cam: Camera, uv):
    """True where the pixel coordinate lies on the image, ``[-0.5, W-0.5] × [-0.5, H-0.5]``."""
    u, v = uv[..., 0], uv[..., 1]
    return (u >= -0.5) & (u <= cam.width - 0.5) & (v >= -0.5) & (v <= cam.height - 0.5)


def project(cam: Camera, bearing, in_image: bool = False):
    """Unit bearings (..., 3) in the camera frame (in water) → ``(uv (..., 2), valid (...))``.

    Applies the medium (flat port: Snell, see :func:`refract_water_to_air`), then the lens model of
    the module docstring (pinhole: Brown–Conrady as OpenCV ``projectPoints``; fisheye:
    Kannala–Brandt as ``cv::fisheye::projectPoints``, extended to θ ≥ 90°). ``valid``: finite, inside
    ``max_field_angle`` (measured inside the camera), in front for the pinhole, below the critical
    angle for a flat port and, with ``in_image=True``, on the image (a Python bool: static under
    ``jax.jit``, e.g. ``jax.jit(project, static_argnames="in_image")``).
    """
    xp = namespace(cam, bearing)
    bearing = _floating(xp, bearing)
    ok_medium = True
    if cam.medium == "flat_port":
        bearing, ok_medium = refract_water_to_air(bearing, cam.n_water)
    u, v, _, ok = _lens_project(cam, bearing)
    uv = xp.stack([u, v], axis=-1)
    valid = ok & ok_medium & xp.all(xp.isfinite(bearing), axis=-1)
    if in_image:
        valid = valid & inside_image(cam, uv)
    return uv, valid


def project_points(cam: Camera, points_c, in_image: bool = False):
    """3-D points (..., 3) in the camera frame (m, any length) → ``(uv, valid)``; the origin is invalid."""
    xp = namespace(cam, points_c)
    points_c = _floating(xp, points_c)
    norm = xp.linalg.norm(points_c, axis=-1, keepdims=True)
    nonzero = norm[..., 0] > 0.0
    bearing = points_c / xp.where(norm > 0.0, norm, 1.0)
    uv, valid = project(cam, bearing, in_image=in_image)
    return uv, valid & nonzero


# ------------------------------------------------------------------------------- unprojection


def _fisheye_theta(k, t, theta_max, iterations: int = FISHEYE_ITERATIONS):
    """Solve θ (1 + k1 θ² + … + k4 θ⁸) = t for θ ∈ [0, θ_max] (safeguarded Newton, fixed count).

    The bracket [lo, hi] ∋ root shrinks with the sign of each residual. A Newton step that leaves
    the bracket is clamped onto the violated end (this finishes a root on the end itself, where a
    convex θ_d makes Newton overshoot from inside); two such steps in a row fall back to bisection.
    So the iteration converges for every monotone θ_d (checked when the camera is built), and
    quadratically once close: 4–6 steps reach 1 ulp for realistic lenses.
    """
    xp = namespace(k, t, theta_max)
    theta_max = _floating(xp, theta_max)
    lo = xp.zeros_like(t)
    hi = xp.zeros_like(t) + theta_max * (1.0 + 1e-9)
    th = xp.clip(t, 0.0, theta_max)
    was_out = xp.zeros(xp.shape(t), dtype=bool)

    def body(_, carry):
        th, lo, hi, was_out = carry
        s = th * th
        f = th * _fisheye_poly(k, s) - t
        fp = _fisheye_dpoly(k, s)
        lo = xp.where(f <= 0.0, th, lo)
        hi = xp.where(f >= 0.0, th, hi)
        step = th - f / xp.where(fp > 0.0, fp, 1.0)
        inside = (fp > 0.0) & (step >= lo) & (step <= hi)
        clamped = xp.where(step > hi, hi, lo)
        th = xp.where(inside, step, xp.where(was_out, 0.5 * (lo + hi), clamped))
        return th, lo, hi, ~inside

    return _fixed_loop(xp, iterations, body, (th, lo, hi, was_out))[0]


def _fixed_loop(xp, n: int, body, carry):
    """``n`` steps of ``carry = body(i, carry)``: a Python loop on NumPy, ``lax.fori_loop`` on JAX.

    The loop keeps XLA from fusing the whole unrolled solver into each consumer of its result
    (it would recompute it per output component: ~10× slower on CPU); a static trip count keeps
    it reverse-differentiable.
    """
    if xp is np:
        for i in range(n):
            carry = body(i, carry)
        return carry
    import jax

    return jax.lax.fori_loop(0, n, body, carry)


def _residual_tol(xp, x, scale):
    """Accepted solver residual: 64 ulp of ``max(1, scale)`` in the working precision."""
    return 64.0 * xp.finfo(xp.asarray(x).dtype).eps * xp.maximum(1.0, scale)


def _lens_unproject(cam: Camera, uv):
    """Pixel → bearing inside the camera (lens model only): ``(bearing, ok)``."""
    xp = namespace(cam, uv)
    uv = _floating(xp, uv)
    xn = (uv[..., 0] - cam.cx) / cam.fx
    yn = (uv[..., 1] - cam.cy) / cam.fy
    if cam.model == "fisheye":
        td2 = xn * xn + yn * yn
        centre = td2 <= 1e-30
        td = xp.where(centre, 0.0, xp.sqrt(xp.where(centre, 1.0, td2)))  # gradient-safe at the centre
        theta = _fisheye_theta(cam.dist, td, cam.max_field_angle)
        td_max = cam.max_field_angle * _fisheye_poly(cam.dist, cam.max_field_angle**2)
        off_axis = td > 1e-12
        ratio = xp.where(off_axis, xp.sin(theta) / xp.where(off_axis, td, 1.0), 1.0)  # sin θ / θ_d
        bearing = xp.stack([ratio * xn, ratio * yn, xp.cos(theta)], axis=-1)
        residual = xp.abs(theta * _fisheye_poly(cam.dist, theta * theta) - td)
        converged = residual <= _residual_tol(xp, td, td)
        ok = (td <= td_max * (1.0 + FIELD_TOL)) & converged & xp.isfinite(td)
        return bearing, ok
    def newton(_, ab):
        a, b = ab
        fx_, fy_, j_aa, j_ab, j_bb = _pinhole_distort(cam.dist, a, b)
        ex, ey = fx_ - xn, fy_ - yn
        det = j_aa * j_bb - j_ab * j_ab
        det = xp.where(det != 0.0, det, 1.0)  # a singular map is caught by the residual test
        return a - (j_bb * ex - j_ab * ey) / det, b - (j_aa * ey - j_ab * ex) / det

    a, b = _fixed_loop(xp, PINHOLE_ITERATIONS, newton, (xn, yn))
    fx_, fy_, *_ = _pinhole_distort(cam.dist, a, b)
    residual = xp.sqrt((fx_ - xn) ** 2 + (fy_ - yn) ** 2)
    r = xp.sqrt(a * a + b * b)
    tol = PINHOLE_RESIDUAL_TOL * xp.sqrt(xp.finfo(residual.dtype).eps / np.finfo(np.float64).eps)
    ok = (residual < tol) & (xp.arctan(r) <= cam.max_field_angle * (1.0 + FIELD_TOL)) & xp.isfinite(r)
    one = xp.ones_like(a)
    ray = xp.stack([xp.where(ok, a, 0.0), xp.where(ok, b, 0.0), one], axis=-1)
    bearing = ray / xp.linalg.norm(ray, axis=-1, keepdims=True)
    return bearing, ok


def unproject(cam: Camera, uv):
    """Pixels (..., 2) → ``(bearing (..., 3) unit, in water, camera frame; valid (...))``.

    Fisheye: θ from θ_d = √(x''² + y''²) by :func:`_fisheye_theta` (12 safeguarded Newton steps,
    ``valid`` requires |θ_d(θ) − θ_d| ≤ 64 ulp), bearing = (sin θ x''/θ_d, sin θ y''/θ_d, cos θ);
    pinhole: Newton on the Brown–Conrady map with its analytic Jacobian (12 steps, residual
    < 1e-12 for realistic distortion; ``valid`` requires < 1e-9). Then the medium (flat port:
    :func:`refract_air_to_water`). ``valid``: inside ``max_field_angle``, solver converged, finite.
    Pixels off the image are unprojected too (no image-bounds test).
    """
    bearing, ok = _lens_unproject(cam, uv)
    if cam.medium == "flat_port":
        bearing, ok_medium = refract_air_to_water(bearing, cam.n_water)
        ok = ok & ok_medium
    return bearing, ok


def pixel_grid(cam: Camera, xp=np):
    """Pixel-centre coordinates (H, W, 2): ``[..., 0] = u`` (column), ``[..., 1] = v`` (row)."""
    dtype = _floating(xp, cam.fx).dtype  # float32 cameras get a float32 grid
    u = xp.arange(cam.width, dtype=dtype)
    v = xp.arange(cam.height, dtype=dtype)
    uu, vv = xp.meshgrid(u, v)
    return xp.stack([uu, vv], axis=-1)


def pixel_bearings(cam: Camera):
    """Water bearings of every pixel centre: ``(bearings (H, W, 3), valid (H, W))``.

    Depends on the camera only: compute it once per camera (outside the per-frame function) and
    pass the result to the renderer for every frame.
    """
    xp = namespace(cam)
    return unproject(cam, pixel_grid(cam, xp))


# ---------------------------------------------------------------------------- body and world


def camera_to_body(cam: Camera, v_c):
    """Direction(s) from camera to body axes: v_b = R_bc v_c."""
    xp = namespace(cam, v_c)
    return xp.einsum("ij,...j->...i", xp.asarray(cam.R_bc), _floating(xp, v_c))


def body_to_camera(cam: Camera, v_b):
    """Direction(s) from body to camera axes: v_c = R_bcᵀ v_b."""
    xp = namespace(cam, v_b)
    return xp.einsum("ji,...j->...i", xp.asarray(cam.R_bc), _floating(xp, v_b))


def points_body_to_camera(cam: Camera, p_b):
    """Point(s) from the body frame to the camera frame (m): p_c = R_bcᵀ (p_b − t_bc)."""
    xp = namespace(cam, p_b)
    return body_to_camera(cam, _floating(xp, p_b) - cam.t_bc)


def camera_pose_world(cam: Camera, p_ned, q):
    """Camera pose in NED for the vehicle pose (body origin ``p_ned`` (m), attitude q body→NED).

    Returns ``(R_wc, centre)``: R_wc = R(q) R_bc (camera→NED, 3×3) and the optical centre
    p_ned + R(q) t_bc (NED, m). Broadcasts over leading dimensions of p_ned and q.
    """
    xp = namespace(cam, p_ned, q)
    R_wb = quat.rotation_matrix(_floating(xp, q))
    R_wc = R_wb @ cam.R_bc
    centre = _floating(xp, p_ned) + xp.einsum("...ij,j->...i", R_wb, xp.asarray(cam.t_bc))
    return R_wc, centre


def points_world_to_camera(cam: Camera, p_ned, q, points_ned):
    """NED point(s) (..., 3) into the camera frame for the vehicle pose (p_ned, q):
    p_c = R_wcᵀ (X − centre), with (R_wc, centre) from :func:`camera_pose_world` (unbatched pose)."""
    xp = namespace(cam, p_ned, q, points_ned)
    R_wc, centre = camera_pose_world(cam, p_ned, q)
    return xp.einsum("ji,...j->...i", R_wc, _floating(xp, points_ned) - centre)


# ------------------------------------------------------------------------------- construction


Problem = tuple[str, Any, str]


def _float_array(value) -> np.ndarray | None:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None


def _finite_scalar(value) -> bool:
    try:
        return bool(np.ndim(value) == 0 and not isinstance(value, bool) and np.isfinite(float(value)))
    except (TypeError, ValueError):
        return False


def _fmt(values) -> str:
    return "[" + ", ".join(f"{float(v):.6g}" for v in np.ravel(values)) + "]"


def _first_nonpositive(coeffs_low_first: Sequence[float], s_max: float) -> float | None:
    """Smallest s ∈ [0, s_max] where the polynomial Σ c_i sⁱ is ≤ 0 (None if positive throughout).

    Exact: the candidates are the polynomial's real roots in the interval and its end points.
    """
    c = np.asarray(coeffs_low_first, dtype=float)
    poly = np.polynomial.Polynomial(c)
    cand = [0.0, s_max]
    with np.errstate(all="ignore"):  # a negligible leading coefficient gives huge (irrelevant) roots
        roots = poly.roots()
    for r in roots[np.isfinite(roots)]:
        if abs(r.imag) <= 1e-9 * max(1.0, abs(r.real)) and 0.0 <= r.real <= s_max:
            cand.append(float(r.real))
    bad = [s for s in sorted(cand) if poly(s) <= 1e-12]
    if bad:
        return bad[0]
    # a double root touching zero between samples is caught by the roots; sample as a backstop
    grid = np.linspace(0.0, s_max, 2001)
    vals = poly(grid)
    if np.any(vals <= 1e-12):
        return float(grid[np.argmax(vals <= 1e-12)])
    return None


def _distortion_problems(model: str, dist: np.ndarray, max_field_angle: float) -> list[Problem]:
    if model == "fisheye":
        k1, k2, k3, k4 = dist
        s_bad = _first_nonpositive([1.0, 3 * k1, 5 * k2, 7 * k3, 9 * k4], max_field_angle**2)
        if s_bad is not None:
            th = math.sqrt(s_bad)
            return [(
                "dist", dist.tolist(),
                f"fisheye distortion [k1, k2, k3, k4] = {_fmt(dist)} is not monotone on [0, max_field_angle = "
                f"{max_field_angle:.6g} rad ({math.degrees(max_field_angle):.4g}°)]: dθ_d/dθ <= 0 at θ = "
                f"{th:.6g} rad ({math.degrees(th):.4g}°); the lens model must be one-to-one on its field "
                f"(reduce max_field_angle or fix the coefficients)",
            )]
        return []
    k1, k2, p1, p2, k3 = dist
    r_max = math.tan(max_field_angle)
    s_bad = _first_nonpositive([1.0, 3 * k1, 5 * k2, 7 * k3], r_max**2)
    if s_bad is not None:
        r = math.sqrt(s_bad)
        return [(
            "dist", dist.tolist(),
            f"pinhole radial distortion (k1, k2, k3) = ({k1:.6g}, {k2:.6g}, {k3:.6g}) is not monotone on "
            f"r = tan θ ∈ [0, {r_max:.6g}] (max_field_angle = {math.degrees(max_field_angle):.4g}°): "
            f"d(r L)/dr <= 0 at r = {r:.6g} (θ = {math.degrees(math.atan(r)):.4g}°); reduce max_field_angle "
            f"or fix the coefficients",
        )]
    # the full map (with tangential terms) must keep a positive Jacobian determinant on the field disc
    rr = np.linspace(0.0, r_max, 129)[:, None]
    ph = np.linspace(0.0, 2.0 * np.pi, 145)[None, :]
    a, b = rr * np.cos(ph), rr * np.sin(ph)
    _, _, j_aa, j_ab, j_bb = _pinhole_distort(np.asarray(dist, dtype=float), a, b)
    det = j_aa * j_bb - j_ab * j_ab
    if np.any(det <= 0.0):
        i = np.unravel_index(np.argmin(det), det.shape)
        return [(
            "dist", dist.tolist(),
            f"pinhole distortion [k1, k2, p1, p2, k3] = {_fmt(dist)} folds over inside max_field_angle = "
            f"{math.degrees(max_field_angle):.4g}°: Jacobian determinant {det[i]:.3g} <= 0 at normalised "
            f"(x, y) = ({a[i]:.4g}, {b[i]:.4g}); reduce max_field_angle or fix the coefficients",
        )]
    return []


def camera_problems(
    *, model, width, height, fx, fy, cx, cy, dist, max_field_angle, R_bc, t_bc, medium, n_water,
) -> list[Problem]:
    """Every problem with a camera definition as ``(name, value, allowed)`` (names = :class:`Camera`
    fields); empty when the camera is valid. Used by :func:`make_camera` and :class:`CameraSpec`."""
    out: list[Problem] = []
    if model not in MODELS:
        out.append(("model", model, f"must be one of {list(MODELS)}"))
    if medium not in MEDIA:
        out.append(("medium", medium, f"must be one of {list(MEDIA)}"))
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
            out.append((name, value, "must be a positive integer (pixels)"))
    for name, value in (("fx", fx), ("fy", fy)):
        if not (_finite_scalar(value) and value > 0):
            out.append((name, value, "focal length must be a finite number > 0 (px)"))
    size_ok = not any(p[0] in ("width", "height") for p in out)
    for name, value, size in (("cx", cx, width), ("cy", cy, height)):
        if not _finite_scalar(value):
            out.append((name, value, "must be a finite number (px)"))
        elif size_ok and not (-0.5 <= value <= size - 0.5):
            out.append((name, value, f"principal point must lie inside the image: [-0.5, {size - 0.5:g}] px"))
    mfa_ok = False
    if not _finite_scalar(max_field_angle):
        out.append(("max_field_angle", max_field_angle, "must be a finite number (rad)"))
    elif model == "fisheye" and not (0.0 < max_field_angle < math.pi):
        out.append(("max_field_angle", max_field_angle, "fisheye: must be in (0, π) rad, i.e. (0°, 180°)"))
    elif model == "pinhole" and not (0.0 < max_field_angle < math.pi / 2):
        out.append(("max_field_angle", max_field_angle, "pinhole: must be in (0, π/2) rad, i.e. (0°, 90°)"))
    else:
        mfa_ok = True
    if model in MODELS:
        n, names = DIST_LEN[model]
        d = _float_array(dist) if dist is not None else np.zeros(n)
        if d is None or d.shape != (n,) or not np.all(np.isfinite(d)):
            out.append(("dist", dist, f"{model}: must be {n} finite numbers {names}"))
        elif mfa_ok:
            out.extend(_distortion_problems(model, d, float(max_field_angle)))
    R = _float_array(R_bc)
    if R is None or R.shape != (3, 3) or not np.all(np.isfinite(R)):
        out.append(("R_bc", R_bc, "must be a finite 3x3 rotation matrix (camera→body)"))
    else:
        orth = float(np.max(np.abs(R.T @ R - np.eye(3))))
        det = float(np.linalg.det(R))
        if orth > ORTHONORMAL_TOL or abs(det - 1.0) > ORTHONORMAL_TOL:
            out.append((
                "R_bc", R.tolist(),
                f"must be a rotation matrix: max|RᵀR − I| = {orth:.3g}, det = {det:.12g} "
                f"(allowed: both within {ORTHONORMAL_TOL:g} of I and +1)",
            ))
    t = _float_array(t_bc)
    if t is None or t.shape != (3,) or not np.all(np.isfinite(t)):
        out.append(("t_bc", t_bc, "must be 3 finite numbers (m, body frame)"))
    if not (_finite_scalar(n_water) and n_water >= 1.0):
        out.append(("n_water", n_water, "refractive index must be a finite number >= 1"))
    return out


def make_camera(
    *,
    model: str,
    width: int,
    height: int,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    max_field_angle: float,
    dist: Sequence[float] | None = None,
    R_bc: Any = None,
    t_bc: Sequence[float] = (0.0, 0.0, 0.0),
    medium: str = "in_water",
    n_water: float = N_WATER,
) -> Camera:
    """Validated :class:`Camera` with float64 NumPy leaves (see the module docstring for the models).

    ``dist`` defaults to zeros (pinhole 5, fisheye 4 coefficients); ``R_bc`` to the identity (camera
    axes = body axes); ``max_field_angle`` (rad) is required: (0, π) for a fisheye, (0, π/2) for a
    pinhole. Raises ``ValueError`` naming every offending field, its value and what is allowed:
    non-positive focal length, principal point off the image, R_bc not a rotation (1e-9), distortion
    of the wrong length or not one-to-one on [0, max_field_angle], n_water < 1, unknown model/medium.
    """
    if R_bc is None:
        R_bc = np.eye(3)
    problems = camera_problems(
        model=model, width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy, dist=dist,
        max_field_angle=max_field_angle, R_bc=R_bc, t_bc=t_bc, medium=medium, n_water=n_water,
    )
    if problems:
        raise ValueError("invalid camera: " + "; ".join(f"{n} = {v!r}: {a}" for n, v, a in problems))
    n = DIST_LEN[model][0]
    f = np.float64
    return Camera(
        fx=f(fx), fy=f(fy), cx=f(cx), cy=f(cy),
        dist=np.zeros(n) if dist is None else np.asarray(dist, dtype=float).copy(),
        max_field_angle=f(max_field_angle), R_bc=np.asarray(R_bc, dtype=float).copy(),
        t_bc=np.asarray(t_bc, dtype=float).copy(), n_water=f(n_water),
        model=model, width=int(width), height=int(height), medium=medium,
    )


def mount_rotation(look, down):
    """R_bc (camera→body) from the optical axis ``look`` and the image-down direction ``down`` (body).

    z_c = look/|look|; y_c = down with its component along z_c removed, normalised; x_c = y_c × z_c
    (right-handed, x_c to the image's right). Columns of R_bc are (x_c, y_c, z_c) in body axes.
    Raises ``ValueError`` for a zero ``look`` or a ``down`` (nearly) parallel to it.
    """
    look = np.asarray(look, dtype=float)
    down = np.asarray(down, dtype=float)
    nl = np.linalg.norm(look)
    if not nl > 0:
        raise ValueError(f"look = {look.tolist()}: must be a nonzero vector")
    z = look / nl
    y = down - (down @ z) * z
    ny = np.linalg.norm(y)
    if not ny > 1e-6 * max(np.linalg.norm(down), 1e-300):
        raise ValueError(f"down = {down.tolist()}: must be a nonzero vector not parallel to look = {look.tolist()}")
    y = y / ny
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


# ---------------------------------------------------------------------------------- TOML spec

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]

SPEC_KEYS = {
    "model": "model", "width": "width_px", "height": "height_px", "fx": "fx_px", "fy": "fy_px",
    "cx": "cx_px", "cy": "cy_px", "dist": "distortion", "max_field_angle": "max_field_angle_deg",
    "t_bc": "position", "R_bc": "look", "medium": "medium", "n_water": "n_water",
}
"""Camera field → TOML key of :class:`CameraSpec`."""


class CameraSpec(StrictModel):
    """A camera in a TOML file (e.g. a ``[camera]`` table of a perception rig).

    Keys: ``model`` ("pinhole" | "fisheye"), ``width_px``, ``height_px``, ``fx_px``, ``fy_px``,
    ``cx_px``, ``cy_px``, ``distortion`` (pinhole [k1, k2, p1, p2, k3] or [k1, k2, p1, p2];
    fisheye [k1, k2, k3, k4]; empty = none), ``max_field_angle_deg`` (half-angle from the optical
    axis), ``position`` (optical centre in body axes, m), ``look`` (optical axis in body axes, any
    length), ``down`` (image-down direction in body axes, orthogonalised against ``look``),
    ``medium`` ("in_water" | "flat_port" | "dome_port"), ``n_water`` (≥ 1). All checks of
    :func:`make_camera` run at validation, with the TOML key names in the messages.
    """

    model: Literal["pinhole", "fisheye"]
    width_px: int = Field(gt=0)
    height_px: int = Field(gt=0)
    fx_px: float = Field(gt=0.0)
    fy_px: float = Field(gt=0.0)
    cx_px: float
    cy_px: float
    distortion: list[float] = Field(default_factory=list)
    max_field_angle_deg: float = Field(gt=0.0)
    position: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    look: Vec3 = Field(default_factory=lambda: [1.0, 0.0, 0.0])
    down: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 1.0])
    medium: Literal["in_water", "flat_port", "dome_port"] = "in_water"
    n_water: float = Field(N_WATER, ge=1.0)

    def distortion_coefficients(self) -> list[float] | None:
        """The distortion in :class:`Camera` order (pinhole 4 → 5 with k3 = 0); None if empty."""
        d = list(self.distortion)
        if not d:
            return None
        if self.model == "pinhole" and len(d) == 4:
            d.append(0.0)
        return d

    @model_validator(mode="after")
    def _camera_checks(self) -> CameraSpec:
        problems: list[tuple[tuple[str, ...], Any, str]] = []
        allowed_len = {"pinhole": (0, 4, 5), "fisheye": (0, 4)}[self.model]
        if len(self.distortion) not in allowed_len:
            problems.append((
                ("distortion",), self.distortion,
                f"{self.model}: must have " + " or ".join(str(n) for n in allowed_len if n)
                + " items (" + DIST_LEN[self.model][1] + ") or be empty",
            ))
        try:
            R_bc = mount_rotation(self.look, self.down)
        except ValueError:
            if not np.linalg.norm(self.look) > 0:
                problems.append((("look",), self.look, "must be a nonzero vector (optical axis, body frame)"))
            else:
                problems.append((("down",), self.down, "must be a nonzero vector not parallel to look (image down, body frame)"))
            R_bc = np.eye(3)
        if problems:
            raise ConfigProblem(problems)
        found = camera_problems(**self._camera_kwargs(R_bc))
        if found:
            raise ConfigProblem([((SPEC_KEYS[n],), self._spec_value(n, v), a) for n, v, a in found])
        return self

    def _spec_value(self, name: str, value: Any) -> Any:
        key = SPEC_KEYS[name]
        if name in ("R_bc",):
            return {"look": self.look, "down": self.down}
        return getattr(self, key) if hasattr(self, key) else value

    def _camera_kwargs(self, R_bc) -> dict[str, Any]:
        return dict(
            model=self.model, width=self.width_px, height=self.height_px, fx=self.fx_px, fy=self.fy_px,
            cx=self.cx_px, cy=self.cy_px, dist=self.distortion_coefficients(),
            max_field_angle=math.radians(self.max_field_angle_deg), R_bc=R_bc, t_bc=self.position,
            medium=self.medium, n_water=self.n_water,
        )

    def rotation(self) -> np.ndarray:
        """R_bc (camera→body) from ``look`` and ``down`` (:func:`mount_rotation`)."""
        return mount_rotation(self.look, self.down)


def camera_from_spec(spec: CameraSpec, source: str = "<camera>", path: Sequence[str | int] = ()) -> Camera:
    """Build the :class:`Camera` of a validated :class:`CameraSpec`.

    The spec's own validation already ran every check; a spec built without validation
    (``model_construct``) is checked again here and fails with a :class:`mauv.io.config.ConfigError`
    ``<source>: <path>.<key>: got <value>: <allowed>`` (``path`` = where the table sits in its file).
    """
    prefix = tuple(path)
    try:
        R_bc = spec.rotation()
    except ValueError as exc:
        key = "look" if not np.linalg.norm(spec.look) > 0 else "down"
        raise_problems(source, [(prefix + (key,), getattr(spec, key), str(exc))])
        raise AssertionError("unreachable") from exc
    kwargs = spec._camera_kwargs(R_bc)
    found = camera_problems(**kwargs)
    if found:
        raise_problems(source, [(prefix + (SPEC_KEYS[n],), spec._spec_value(n, v), a) for n, v, a in found])
    try:
        return make_camera(**kwargs)
    except ValueError as exc:  # pragma: no cover - camera_problems above is the same check
        raise ConfigError([f"{source}: {exc}"], source) from None
