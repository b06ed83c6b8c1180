"""Image-based visual servoing (IBVS) for centring in a straight pipe (issue 6), an alternative to
the pose-based guidance: v = −λ L̂⁺ (s − s*) (Chaumette & Hutchinson, "Visual servo control, Part
I: basic approaches", IEEE RAM 13(4), 2006, eqs. 1–5; constant L̂ = L(s*), their §IV-A case 2).

Frames and units (DESIGN.md, docs/perception.md): body x fwd / y stbd / z down, q = [w, x, y, z]
body→NED; camera frame = OpenCV (r1_pipe: camera z = body x, camera x = body y, camera y = body z);
m, rad, s.

Pose error ξ
------------
The pipe frame P: origin on the pipe axis at the foot of the body origin, x along the axis, its
roll about the axis that of the body (the rig is axisymmetric, so roll does not change the
image at the centred pose; the law leaves roll to the attitude loop, which holds it level).
ξ = (y, z, θ, ψ): the body origin's offset from the axis along P's y and z (m) and the body's
attitude relative to P as R_PB = R_z(ψ) R_y(θ) (pitch θ, yaw ψ relative to the axis, rad). For
the level `straight` pipe and zero roll: the NED east/down offset and the pitch/yaw relative to
the axis. Small-angle kinematics at surge speed u (no sway, no heave: r1 has 4 thrusters along
body x): ẏ = u ψ, ż = −u θ, θ̇ = q, ψ̇ = r.

Features s
----------
Per ring k, the ridge points' bearings b (unit, camera frame) give the angle from the optical
axis ϑ = atan2(√(b_x² + b_y²), b_z) and the image azimuth φ = atan2(b_y, b_x). A weighted least-
squares fit ϑ(φ) ≈ a₀ + a₁ cos φ + b₁ sin φ + a₂ cos 2φ + b₂ sin 2φ per ring (weights = the
detection mask) gives the first harmonic (a₁, b₁): s = (a₁, b₁ of the near ring, a₁, b₁ of the
far ring) (rad). Why these:

* **s* = 0 whatever the calibration.** At the centred, aligned pose the rig is axisymmetric: each
  ring is a circle about the optical axis, its pixels a curve with the point symmetry
  (u − c_x, v − c_y) → −(u − c_x, v − c_y) whatever the focal lengths (f_x ≠ f_y gives an
  ellipse), the Kannala–Brandt coefficients, the cone angles, apex distances and pipe radius; the
  NOMINAL unprojection keeps that symmetry, so ϑ(φ) = ϑ(φ + π) and the odd harmonics of the fit
  vanish exactly (the generators come in opposite pairs, so the sample set is point-symmetric and
  the odd columns are orthogonal to the even ones). A calibration error then only changes the
  gain of L (which IBVS tolerates); a principal-point error or a mount rotation breaks the
  symmetry and biases s* (reported in docs/perception.md).
* **All the first-order information.** A small lateral offset or tilt is an m = 1 perturbation of
  an axisymmetric scene, so the linear change of each ring's ϑ(φ) is purely first harmonic. The
  zeroth and second harmonics only carry the calibration (they are fitted so that an elliptic
  image does not leak into (a₁, b₁) where the samples are uneven); the motion of a point ALONG
  the curve is not observable (a detector gives the curve, not its generators).
* **Conditioning.** By the mirror symmetries L = ∂s/∂ξ at s* is two copies of one 2×2 block
  ((a₁, a₁') ← (y, ψ) and (b₁, b₁') ← (z, θ)); for r1_pipe in the 160 mm pipe
  L = [[8.40, 0, 0, 0.816], [0, 8.40, −0.816, 0], [3.36, 0, 0, 0.535], [0, 3.36, −0.535, 0]]
  (rad/m, rad/rad), condition number 47 in (m, rad) and 10.4 with the offsets in pipe radii
  (:func:`condition_numbers`). One ring alone would be rank 2: each ring measures the axis' offset at its own station (the
  near ring 12 mm ahead of the lens, 81° off the optical axis, the far one 74 mm ahead, 47° off),
  and the tilt is their difference over 62 mm.

Interaction matrix L̂ = ∂s/∂ξ at ξ = 0 by ``jax.jacfwd`` through the exact ring model
(:func:`feature_model`: the cones ∩ the cylinder, :func:`mauv.perception.synthetic.ring_on_cylinder`)
with the NOMINAL rig and the pipe radius the controller assumes, once. ξ̂ = L̂⁻¹ s (L̂ is square
and regular, so L̂⁺ = L̂⁻¹) is the linear pose-error estimate and v = −λ ξ̂ = (v_y, v_z, q*, r*)
the classical IBVS velocity (sway, heave, pitch rate, yaw rate, body axes).

Set-point law (r1 cannot sway or heave)
---------------------------------------
The lateral velocities are realised through the heading while cruising at u (ẏ = u ψ,
ż = −u θ): the heading and pitch that give v_y, v_z are

    ψ_d = sat(v_y / ū),   θ_d = sat(−v_z / ū),      ū = max(û, u_min)

(û the ESTIMATED surge speed, sat = clip to ±``max_angle``). The attitude set-point is the
estimated attitude at the exposure, q̂_k, turned in the body frame by Δψ = ψ_d − ψ̂, Δθ = θ_d − θ̂
(the image measures ψ̂, θ̂ relative to the axis; q̂_k only carries them into NED, so a slowly
drifting EKF heading does not matter), with zero roll (:func:`mauv.control.guidance.level_attitude`).
The set-point's own rate is ψ̇_d = −λ ẏ/u = −λ ψ, θ̇_d = −λ θ: exactly IBVS's angular velocity,
which goes to the attitude loop as the rate feed-forward ω_ff = (0, q*, r*) = (0, −λθ̂, −λψ̂)
(body). Surge set-point: the cruise speed.

Stability. With the attitude loop ψ̇ = K(ψ_d − ψ) + r_ff (K = 1/T_att, eq. 9.10: T_att = 0.18 s
for r1 pitch/yaw) and ẏ = uψ the yaw plane is

    d/dt [y, ψ] = [[0, u], [−Kλ/u, −(K + λ)]] [y, ψ]  →  s² + (K + λ)s + Kλ = (s + K)(s + λ),

poles −λ (the IBVS decay of the offset, as in the holonomic case ṡ = −λ s) and −K (the attitude
loop), for any u > 0 and λ > 0 (the pitch plane is the same with z, −θ). Without the feed-forward
the poles are the roots of s² + Ks + Kλ (ζ = ½√(K/λ)).

Gains. Two effects the kinematics above leave out set λ (:func:`loop_matrix` builds the sampled
loop with them: the rate loop (T = 0.06 s) as a first-order lag, the 30 Hz frame hold, one frame
of latency, the law's actual gains from ``jax.jacfwd`` of :func:`setpoint_law`, the true rig's
L through the miscalibration, and optionally the hull's sway :class:`SwayModel`):

* the pipe's eccentricity force (``mauv.world.hydro``, C_e = 0.15) is a negative stiffness
  k_e = 1.69 N/m at 0.2 m/s against a sway damping d_v = 1.48 N·s/m (linear damping × blockage +
  fin/duct lift) with m22 = 2.14 kg: at a fixed heading an off-centre hull drifts off with the
  pole +0.61 s⁻¹, and its course lags its heading (zero at −d_v/m22 = −0.69 s⁻¹). λ must beat
  k_e/d_v = 1.14 s⁻¹ by a margin (at λ = 1.39 s⁻¹ the SITL offset decayed at ≈ 0.2 s⁻¹);
* the miscalibration: ξ̂ = G ξ, G = L̂⁺ L_true. The two rings measure the axis' offset at two
  stations 62 mm apart, 97 and 159 mm ahead of the body origin, so the tilt is a small difference
  and G is far from I at ±10 % (cone half-angles, apex distances and the radius dominate; f_x,
  f_y, k₁…k₄ change G by < 7 %): ψ̂ picks up 2–15 rad/m of the offset, and in 13.5 % of the 1024
  sign corners the offset estimate even has the wrong sign (G₀₀ < 0).

λ = 2.5 s⁻¹ (≈ 0.45 K) with the feed-forward on and no integral keeps the sampled loop with sway
stable in all 1024 ±10 % corners (largest |z| = 0.9957, the slowest mode ≈ −0.13 s⁻¹ in the worst
corner) and converges in ≈ 5 s in the SITL; larger λ (3.5–6) destabilises corners (|z| up to
1.09–1.29), and the integral (k_i = 0.1–0.3 s⁻¹) makes the slow mode unstable in some corners
(the SITL showed growing oscillations). A miscalibration never moves the equilibrium ξ = 0
(s* = 0): it only changes these loop gains.

Optional integral (``integral_gain`` k_i, 1/s, default 0): v_y = −λ(ŷ + k_i ∫ŷ dt) would remove
the steady offset of a constant lateral disturbance (a vehicle not exactly neutral sinks at w_s:
the proportional law then holds z = w_s/λ, and — unavoidably, for any law — θ = w_s/u).

Camera: ridge points of the TRUE pose through the TRUE (miscalibrated) rig: exact ring points
(:func:`mauv.perception.sensor.ring_points`: cones ∩ the local straight pipe of the world, kept
when on the wall, within the pipe, in the field and on the image), projected by the TRUE camera,
N(0, σ_px²) on u and v, unprojected by the NOMINAL camera (what the controller believes). The
block never reads the true state except for that synthesis.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from mauv.core import linalg
from mauv.core import quaternion as quat
from mauv.core.block import Block
from mauv.core.pytree import pytree_dataclass, replace, static_field
from mauv.perception import camera as cam_mod
from mauv.perception import sensor, synthetic

Array = Any

FRAME_RATE_HZ = sensor.FRAME_RATE_HZ
DEFAULT_POINTS_PER_RING = sensor.DEFAULT_POINTS_PER_RING
DEFAULT_SIGMA_PX = sensor.DEFAULT_SIGMA_PX
N_HARMONICS = 2
"""Harmonics of the per-ring fit ϑ(φ) (0…2: 5 columns; only the first is a feature)."""
MIN_POINTS_PER_RING = 30
"""A frame is used only when every ring has at least this many ridge points."""
XI_NAMES = ("y", "z", "pitch", "yaw")
FEATURE_NAMES = ("near_a1", "near_b1", "far_a1", "far_b1")

# reason bits of the block (the sensor's world bits NOT_STRAIGHT, OUT_OF_WATER are reused)
TOO_FEW_POINTS = 1 << 20
NO_FRAME = 1 << 21
BAD_INPUT = 1 << 22


# ----------------------------------------------------------------------------- rig and calibration


@pytree_dataclass
class RingRig:
    """A ring rig as the image synthesis needs it: ``camera`` (:class:`~mauv.perception.camera.Camera`
    with its mount R_bc, t_bc) and the cones in the CAMERA frame ``apex_c`` (K, 3) m, ``axis_c``
    (K, 3) unit, ``half_angle`` (K,) rad."""

    camera: Any
    apex_c: Any
    axis_c: Any
    half_angle: Any


def ring_rig(rig) -> RingRig:
    """:class:`RingRig` of a loaded rig (:func:`mauv.perception.rig.load_rig`) or a study rig."""
    apex_c, axis_c, beta = rig.in_camera()
    return RingRig(camera=rig.camera, apex_c=np.asarray(apex_c, float), axis_c=np.asarray(axis_c, float),
                   half_angle=np.asarray(beta, float))


CALIBRATION_KEYS = ("fx", "fy", "k1", "k2", "k3", "k4", "half_angle_near", "half_angle_far",
                    "apex_near", "apex_far", "radius")
"""Relative calibration errors of :class:`CalibrationError` (true = nominal · (1 + e))."""


@dataclasses.dataclass(frozen=True)
class CalibrationError:
    """How the TRUE rig and pipe differ from what the controller believes (relative errors).

    ``relative``: {key of :data:`CALIBRATION_KEYS`: e}: true fx = (1 + e) fx̂, fy, the fisheye
    coefficients k1…k4 likewise, the cone HALF-ANGLES β (the angles, not their tangents), the
    apexes' axial distance behind the lens (|x_apex − x_lens|, 55 and 40 mm for r1_pipe), and
    ``radius``: the pipe radius the controller ASSUMES is (1 + e) × the true one. Symmetry-breaking
    extras (not part of the ±10 % acceptance): ``mount_rotation_deg`` (3, a rotation vector of
    the true camera mount about the nominal one, body axes, deg) and ``principal_point_px``
    (2, true (c_x, c_y) − nominal, px).
    """

    relative: dict = field(default_factory=dict)
    mount_rotation_deg: tuple = (0.0, 0.0, 0.0)
    principal_point_px: tuple = (0.0, 0.0)

    def __post_init__(self):
        bad = [k for k in self.relative if k not in CALIBRATION_KEYS]
        if bad:
            raise ValueError(f"calibration error: unknown keys {bad}: allowed {', '.join(CALIBRATION_KEYS)}")
        for k, v in self.relative.items():
            if not (math.isfinite(v) and -0.5 < v < 0.5):
                raise ValueError(f"calibration error: {k} = {v!r}: allowed a finite relative error in (−0.5, 0.5)")
        if len(self.mount_rotation_deg) != 3 or len(self.principal_point_px) != 2:
            raise ValueError("calibration error: mount_rotation_deg must have 3 and principal_point_px 2 numbers")

    def get(self, key: str) -> float:
        return float(self.relative.get(key, 0.0))


def random_calibration_error(seed: int, fraction: float = 0.1) -> CalibrationError:
    """Every key of :data:`CALIBRATION_KEYS` at ±``fraction`` with random signs (``seed``)."""
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=len(CALIBRATION_KEYS))
    return CalibrationError({k: float(s * fraction) for k, s in zip(CALIBRATION_KEYS, signs)})


def _rotation_matrix(rotvec):
    rotvec = np.asarray(rotvec, float)
    th = np.linalg.norm(rotvec)
    if th == 0.0:
        return np.eye(3)
    k = rotvec / th
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * K @ K


def true_rig(rig, error: CalibrationError) -> RingRig:
    """The TRUE :class:`RingRig` when the nominal (believed) rig is ``rig`` and its calibration is
    off by ``error`` (see :class:`CalibrationError`). The nominal rig itself for a zero error."""
    cam = rig.camera
    dist = np.asarray(cam.dist, float).copy()
    for i in range(min(4, dist.shape[0])):
        dist[i] *= 1.0 + error.get(f"k{i + 1}")
    R_bc = _rotation_matrix(np.radians(error.mount_rotation_deg)) @ np.asarray(cam.R_bc, float)
    cam_t = replace(cam, fx=np.float64(float(cam.fx) * (1.0 + error.get("fx"))),
                    fy=np.float64(float(cam.fy) * (1.0 + error.get("fy"))),
                    cx=np.float64(float(cam.cx) + error.principal_point_px[0]),
                    cy=np.float64(float(cam.cy) + error.principal_point_px[1]), dist=dist, R_bc=R_bc)
    t_bc = np.asarray(cam.t_bc, float)
    apex_b = np.asarray(rig.apex_b, float).copy()
    axis_b = np.asarray(rig.axis_b, float)
    beta = np.asarray(rig.half_angle, float).copy()
    names = tuple(rig.names) if rig.names else tuple(str(k) for k in range(len(beta)))
    for k, name in enumerate(names):
        key = f"apex_{name}" if f"apex_{name}" in CALIBRATION_KEYS else None
        if key:  # scale the apex's offset from the lens along the projector axis
            along = float((apex_b[k] - t_bc) @ axis_b[k])
            apex_b[k] = apex_b[k] + error.get(key) * along * axis_b[k]
        key = f"half_angle_{name}"
        if key in CALIBRATION_KEYS:
            beta[k] *= 1.0 + error.get(key)
    apex_c = (apex_b - t_bc) @ R_bc
    axis_c = axis_b @ R_bc
    return RingRig(camera=cam_t, apex_c=apex_c, axis_c=axis_c, half_angle=beta)


# ----------------------------------------------------------------------------------- features


def harmonic_features(bearings, mask, n_rings: int):
    """First harmonics of each ring's ϑ(φ) (module docstring): ``(s (2K,) rad, counts (K,))``.

    ``bearings`` (K·n, 3) unit camera-frame bearings ordered by ring (n per ring), ``mask`` (K·n,)
    the usable points. Weighted least squares on [1, cos φ, sin φ, cos 2φ, sin 2φ] per ring (a tiny
    ridge 1e-12 keeps an empty ring finite; such a frame is rejected by its count).
    """
    b = jnp.reshape(bearings, (n_rings, -1, 3))
    w = jnp.reshape(mask, (n_rings, -1)).astype(b.dtype)
    theta = jnp.arctan2(jnp.hypot(b[..., 0], b[..., 1]), b[..., 2])
    phi = jnp.arctan2(b[..., 1], b[..., 0])
    cols = [jnp.ones_like(phi)]
    for m in range(1, N_HARMONICS + 1):
        cols += [jnp.cos(m * phi), jnp.sin(m * phi)]
    A = jnp.stack(cols, axis=-1)  # (K, n, 5)
    AtA = jnp.einsum("kni,kn,knj->kij", A, w, A) + 1e-12 * jnp.eye(A.shape[-1])
    Atb = jnp.einsum("kni,kn,kn->ki", A, w, theta)
    coef = jax.vmap(linalg.ldl_solve)(AtA, Atb)  # SPD normal equations; no LAPACK in the loop
    return coef[:, 1:3].reshape(-1), jnp.sum(w, axis=1)


def pose_in_pipe(xi):
    """Body pose in the pipe frame P for ξ = (y, z, θ, ψ): (p (3), q (4)), p = (0, y, z),
    q = the ZYX attitude (roll 0, pitch θ, yaw ψ)."""
    xi = jnp.asarray(xi, dtype=float)
    return jnp.stack([0.0 * xi[0], xi[0], xi[1]]), quat.from_euler(0.0 * xi[2], xi[2], xi[3])


def feature_model(rig: RingRig, radius, xi, n_pts: int = DEFAULT_POINTS_PER_RING, unproject_camera=None):
    """Noise-free features s(ξ) of the rig in an infinite straight pipe of ``radius`` (m).

    Exact ring points (cones ∩ cylinder) for the body pose :func:`pose_in_pipe` (ξ), their
    bearings; with ``unproject_camera`` the pixels of ``rig.camera`` unprojected by that camera
    (a miscalibrated view), else the bearings themselves. All generators are used (no
    visibility test: the model is for small ξ, where r1_pipe sees every ring whole). Pure JAX
    (``jax.jacfwd`` gives L)."""
    p, q = pose_in_pipe(xi)
    cam = rig.camera
    R_wc, c = cam_mod.camera_pose_world(cam, p, q)
    centre_c = R_wc.T @ (-c)
    pipe_c = R_wc.T @ jnp.array([1.0, 0.0, 0.0])
    K = np.shape(rig.half_angle)[0]

    def ring(apex, axis, beta):
        return synthetic.ring_on_cylinder(apex, axis, beta, centre_c, pipe_c, radius, n_pts)[0]

    pts = jax.vmap(ring)(jnp.asarray(rig.apex_c), jnp.asarray(rig.axis_c), jnp.asarray(rig.half_angle))
    b = synthetic.bearings_from_points(pts.reshape(-1, 3))
    if unproject_camera is not None:
        uv, _ = cam_mod.project(cam, b)
        b, _ = cam_mod.unproject(unproject_camera, uv)
    s, _ = harmonic_features(b, jnp.ones(b.shape[0], bool), K)
    return s


@jax.jit
def _jacobian(rig, radius, unproject_camera):
    n_pts = DEFAULT_POINTS_PER_RING
    return jax.jacfwd(lambda xi: feature_model(rig, radius, xi, n_pts, unproject_camera))(jnp.zeros(4))


def interaction_matrix(rig: RingRig, radius: float, n_pts: int = DEFAULT_POINTS_PER_RING,
                       unproject_camera=None) -> np.ndarray:
    """L = ∂s/∂ξ at ξ = 0 (2K × 4), ``jax.jacfwd`` through :func:`feature_model` (compiled once
    per rig structure; the rig's numbers are traced, so a sweep over calibrations reuses it)."""
    if n_pts == DEFAULT_POINTS_PER_RING:
        return np.asarray(_jacobian(rig, jnp.asarray(radius, float), unproject_camera))
    f = lambda xi: feature_model(rig, radius, xi, n_pts, unproject_camera)  # noqa: E731
    return np.asarray(jax.jacfwd(f)(jnp.zeros(4)))


def gain_matrix(rig, error: "CalibrationError", nominal_radius_m: float = 0.08) -> np.ndarray:
    """G = L̂⁺ L_true (4 × 4): how the linear estimate ξ̂ = L̂⁺ s reads the true ξ under ``error``
    (I for a perfect calibration). L_true: the TRUE rig in the true pipe, unprojected by the
    nominal camera; L̂: the nominal rig at the assumed radius."""
    L_hat = interaction_matrix(ring_rig(rig), nominal_radius_m * (1.0 + error.get("radius")))
    L_true = interaction_matrix(true_rig(rig, error), nominal_radius_m, unproject_camera=rig.camera)
    return np.linalg.pinv(L_hat) @ L_true


def condition_numbers(L, radius: float) -> dict:
    """2-norm condition numbers of L (2K × 4): ξ in (m, rad) and with the offsets in pipe radii."""
    L = np.asarray(L, float)
    return {"m_rad": float(np.linalg.cond(L)), "radius_rad": float(np.linalg.cond(L @ np.diag([radius, radius, 1, 1])))}


# ----------------------------------------------------------------------------------- the law


@pytree_dataclass
class IBVSParams:
    """Parameters of :class:`IBVSGuidance` (build with :func:`ibvs_params`).

    Camera side: ``truth`` (:class:`RingRig`, the TRUE rig that makes the images), ``camera``
    (the NOMINAL camera: unprojection), ``geometry`` (the world's WorldGeometry), ``sigma_px``.
    Law: ``l_pinv`` (4 × 2K, L̂⁺), ``gain`` λ (1/s), ``integral_gain`` k_i (1/s), ``integral_limit``
    (m), ``cruise_speed`` (m/s), ``min_speed`` u_min (m/s), ``max_angle`` (rad), ``hold_time``
    (s: surge continues this long on held set-points when frames are unusable), ``dt`` (s, frame
    period). Static: ``n_pts``.
    """

    truth: Any
    camera: Any
    geometry: Any
    sigma_px: Any
    l_pinv: Any
    gain: Any
    integral_gain: Any
    integral_limit: Any
    cruise_speed: Any
    min_speed: Any
    max_angle: Any
    hold_time: Any
    feedforward: Any
    dt: Any
    n_pts: int = static_field(default=DEFAULT_POINTS_PER_RING)


def attitude_gain(ctrl) -> float:
    """K = 1/T_att of the pitch/yaw attitude loop of a :class:`~mauv.control.config.ControllerSet`."""
    g = np.asarray(ctrl.attitude.gains, float)
    return float(min(g[1], g[2]))


def ibvs_params(rig, geometry, *, error: CalibrationError | None = None, nominal_radius_m: float = 0.08,
                gain: float = 2.5, integral_gain: float = 0.0, integral_limit: float = 0.002,
                cruise_speed: float = 0.2, min_speed: float = 0.05, max_angle_deg: float = 5.0,
                hold_time: float = 0.5, feedforward: float = 1.0, sigma_px: float = DEFAULT_SIGMA_PX,
                n_pts: int = DEFAULT_POINTS_PER_RING, rate_hz: float = FRAME_RATE_HZ) -> IBVSParams:
    """Validated :class:`IBVSParams`. ``rig``: the NOMINAL rig (what the controller believes);
    ``error``: its calibration error (the TRUE rig that makes the images, and the pipe radius the
    controller assumes = ``nominal_radius_m`` (m, the map's) × (1 + error.radius)). L̂ comes from
    the nominal rig at the assumed radius. Defaults (module docstring, "Gains"): λ = 2.5 s⁻¹,
    feed-forward on (``feedforward`` ∈ [0, 1] scales it), no integral (k_i ≥ 0 optional,
    |k_i ∫ŷ| ≤ ``integral_limit``), |ψ_d|, |θ_d| ≤ 5°. Raises ``ValueError`` naming the key, the
    value and what is allowed.
    """
    error = error or CalibrationError()
    problems = []
    for key, value in (("gain", gain), ("cruise_speed", cruise_speed), ("min_speed", min_speed),
                       ("max_angle_deg", max_angle_deg), ("hold_time", hold_time), ("rate_hz", rate_hz),
                       ("nominal_radius_m", nominal_radius_m), ("integral_limit", integral_limit)):
        if not (math.isfinite(value) and value > 0):
            problems.append(f"{key}: got {value!r}: must be a finite number > 0")
    if not (math.isfinite(feedforward) and 0.0 <= feedforward <= 1.0):
        problems.append(f"feedforward: got {feedforward!r}: allowed [0, 1]")
    for key, value in (("integral_gain", integral_gain), ("sigma_px", sigma_px)):
        if not (math.isfinite(value) and value >= 0):
            problems.append(f"{key}: got {value!r}: must be a finite number >= 0")
    if math.isfinite(max_angle_deg) and not max_angle_deg < 45.0:
        problems.append(f"max_angle_deg: got {max_angle_deg!r}: allowed (0, 45) deg (small-angle law)")
    if not (isinstance(n_pts, int) and n_pts >= 2 * MIN_POINTS_PER_RING and n_pts % 2 == 0):
        problems.append(f"n_pts: got {n_pts!r}: must be an even integer >= {2 * MIN_POINTS_PER_RING}")
    K = len(np.asarray(rig.half_angle).reshape(-1))
    if K < 2:
        problems.append(f"projectors: got {K}: IBVS needs two rings (one ring's features are rank 2)")
    if problems:
        raise ValueError("invalid IBVS guidance: " + "; ".join(problems))
    nominal = ring_rig(rig)
    radius_assumed = nominal_radius_m * (1.0 + error.get("radius"))
    L = interaction_matrix(nominal, radius_assumed, n_pts)
    if np.linalg.matrix_rank(L, tol=1e-9 * np.abs(L).max()) < 4:
        raise ValueError(f"rig: the interaction matrix has rank {np.linalg.matrix_rank(L)} < 4: the rings cannot "
                         "tell the offset from the tilt")
    f = lambda x: np.asarray(float(x))  # noqa: E731
    return IBVSParams(truth=true_rig(rig, error), camera=rig.camera, geometry=geometry, sigma_px=f(sigma_px),
                      l_pinv=np.linalg.pinv(L), gain=f(gain), integral_gain=f(integral_gain),
                      integral_limit=f(integral_limit), cruise_speed=f(cruise_speed), min_speed=f(min_speed),
                      max_angle=f(math.radians(max_angle_deg)), hold_time=f(hold_time),
                      feedforward=f(feedforward), dt=f(1.0 / rate_hz),
                      n_pts=int(n_pts))


def synthesise_features(params: IBVSParams, p_true, q_true, key):
    """One camera frame from the TRUE pose: ``(s (2K,), counts (K,), reason int32)`` (module
    docstring, "Camera"). Pure JAX."""
    truth = params.truth
    b, _, mask, reason, _ = sensor.ring_points(truth.camera, truth.apex_c, truth.axis_c, truth.half_angle,
                                               params.geometry, params.n_pts, p_true, q_true)
    uv, ok = cam_mod.project(truth.camera, b)
    uv = uv + params.sigma_px * jax.random.normal(key, uv.shape, dtype=uv.dtype)
    bn, ok_u = cam_mod.unproject(params.camera, uv)
    mask = mask & ok & ok_u & jnp.all(jnp.isfinite(bn), axis=-1)
    bn = jnp.where(mask[:, None], bn, jnp.array([0.0, 0.0, 1.0]))
    K = np.shape(truth.half_angle)[0]
    s, counts = harmonic_features(bn, mask, K)
    few = jnp.any(counts < MIN_POINTS_PER_RING)
    reason = reason | jnp.where(few, TOO_FEW_POINTS, 0)
    return jnp.where(jnp.isfinite(s), s, 0.0), counts, reason.astype(jnp.int32)


def setpoint_law(params: IBVSParams, s, sigma, q_frame, u_est):
    """The set-point law of the module docstring for one frame.

    ``s`` (2K,) features, ``sigma`` (2,) the offset integral ∫(ŷ, ẑ) dt (m·s), ``q_frame`` (4) the
    ESTIMATED attitude at the exposure, ``u_est`` the estimated surge speed (m/s). Returns a dict:
    ``xi`` (4, ξ̂ = L̂⁺ s), ``v`` (4, IBVS velocity −λ(ξ̂ + k_i [σ, 0])), ``delta`` (2: Δθ, Δψ body-frame
    set-point turn, rad), ``x_d`` (3, desired body x in NED), ``rate_feedforward`` (3, body),
    ``saturated`` (2, bool).
    """
    xi = params.l_pinv @ s
    lam = params.gain
    v = -lam * (xi + jnp.concatenate([params.integral_gain * sigma, jnp.zeros(2)]))
    u = jnp.maximum(jnp.where(jnp.isfinite(u_est), u_est, 0.0), params.min_speed)
    psi_raw, theta_raw = v[0] / u, -v[1] / u
    psi_d = jnp.clip(psi_raw, -params.max_angle, params.max_angle)
    theta_d = jnp.clip(theta_raw, -params.max_angle, params.max_angle)
    d_theta, d_psi = theta_d - xi[2], psi_d - xi[3]
    x_b = jnp.stack([jnp.cos(d_theta) * jnp.cos(d_psi), jnp.cos(d_theta) * jnp.sin(d_psi), -jnp.sin(d_theta)])
    x_d = quat.rotate(q_frame, x_b)
    sat = jnp.stack([theta_d != theta_raw, psi_d != psi_raw])
    ff = params.feedforward * jnp.stack([0.0 * v[2], jnp.where(sat[0], 0.0, v[2]), jnp.where(sat[1], 0.0, v[3])])
    return {"xi": xi, "v": v, "delta": jnp.stack([d_theta, d_psi]), "x_d": x_d, "rate_feedforward": ff,
            "saturated": sat}


# ----------------------------------------------------------------------------------- the block


@pytree_dataclass
class IBVSState:
    """PRNG key; frames in flight (features, estimated attitude at the exposure, reason, stamp);
    the held set-points; ``y_prev`` (the set-point's body y axis, for the roll near the vertical);
    ``sigma`` (2) offset integral; ``count`` frames used; ``last_ok`` (s) time of the last used frame."""

    key: Array
    queue_s: Array
    queue_q: Array
    queue_reason: Array
    queue_stamp: Array
    q_sp: Array
    ff: Array
    surge: Array
    y_prev: Array
    sigma: Array
    count: Array
    last_ok: Array
    xi: Array
    v: Array
    s: Array
    reason: Array


_OUTPUT_LABELS = {"attitude_setpoint": ("w", "x", "y", "z"), "stick": ("surge", "roll", "pitch", "yaw"),
                  "wrench": ("X", "Y", "Z", "K", "M", "N"), "rate_feedforward": ("p", "q", "r"),
                  "pose_estimate": XI_NAMES, "velocity_command": ("v", "w", "q", "r"), "features": FEATURE_NAMES}


@dataclass(frozen=True)
class IBVSGuidance(Block):
    """IBVS centring guidance (module docstring): a drop-in for the SITL's ``guidance`` block.

    Inputs: ``true_position`` (3, NED), ``true_attitude`` (4) — the plant's pose, used ONLY to
    synthesise the camera frame; ``attitude`` (4, ekf.attitude), ``velocity`` (3, nav.velocity) —
    the estimates the law uses. Outputs (what :func:`mauv.control.modes.controller_system` reads
    from a guidance block, plus diagnostics): ``attitude_setpoint`` (4), ``surge_setpoint`` (m/s),
    ``rate_feedforward`` (3, body rad/s), ``surge_hold`` (0), ``surge_crawl`` (0), ``stick`` (4,
    zeros), ``wrench`` (6, zeros), ``features`` (2K), ``pose_estimate`` (4, ξ̂), ``velocity_command``
    (4, v), ``reliable`` (0/1), ``reason``, ``count``, ``stamp`` (s, exposure of the frame in use). ``latency_steps`` (static): frames
    between exposure and use (default 1).
    """

    rate_hz: float | None = FRAME_RATE_HZ
    latency_steps: int = 1
    inputs: ClassVar[tuple[str, ...]] = ("true_position", "true_attitude", "attitude", "velocity")
    output_labels: dict = field(default_factory=lambda: dict(_OUTPUT_LABELS), compare=False, hash=False)

    def __post_init__(self) -> None:
        if not (isinstance(self.latency_steps, int) and self.latency_steps >= 0):
            raise ValueError(f"IBVSGuidance {self.name!r}: latency_steps must be an integer >= 0, got "
                             f"{self.latency_steps!r}")

    def init(self, params: IBVSParams, key) -> IBVSState:
        n = self.latency_steps + 1
        m = np.shape(params.l_pinv)[1]
        unit = jnp.array([1.0, 0.0, 0.0, 0.0])
        return IBVSState(key=key, queue_s=jnp.zeros((n, m)), queue_q=jnp.tile(unit, (n, 1)),
                         queue_reason=jnp.full(n, NO_FRAME, jnp.int32), queue_stamp=jnp.zeros(n),
                         q_sp=unit, ff=jnp.zeros(3), surge=jnp.zeros(()), y_prev=jnp.array([0.0, 1.0, 0.0]),
                         sigma=jnp.zeros(2), count=jnp.zeros(()), last_ok=jnp.asarray(-1e9), xi=jnp.zeros(4),
                         v=jnp.zeros(4), s=jnp.zeros(m), reason=jnp.asarray(NO_FRAME, jnp.int32))

    def step(self, params: IBVSParams, state: IBVSState, inputs, t):
        from mauv.control.guidance import level_attitude

        shapes = {"true_position": (3,), "true_attitude": (4,), "attitude": (4,), "velocity": (3,)}
        x = {k: jnp.broadcast_to(jnp.asarray(v, dtype=float), shapes[k]) for k, v in inputs.items()}
        unit = jnp.array([1.0, 0.0, 0.0, 0.0])
        finite = (jnp.all(jnp.isfinite(x["true_position"])) & jnp.all(jnp.isfinite(x["true_attitude"]))
                  & jnp.all(jnp.isfinite(x["attitude"])) & (jnp.linalg.norm(x["attitude"]) > 0.5)
                  & (jnp.linalg.norm(x["true_attitude"]) > 0.5))
        p_true = jnp.where(finite, x["true_position"], 0.0)
        q_true = quat.normalize(jnp.where(finite, x["true_attitude"], unit))
        q_est = quat.normalize(jnp.where(finite, x["attitude"], unit))
        key, k_noise = jax.random.split(state.key)
        s_new, _, reason = synthesise_features(params, p_true, q_true, k_noise)
        reason = (reason | jnp.where(finite, 0, BAD_INPUT)).astype(jnp.int32)

        def push(queue, item):
            return jnp.concatenate([queue[1:], jnp.asarray(item, queue.dtype)[None]], 0)

        qs, qq = push(state.queue_s, s_new), push(state.queue_q, q_est)
        qr, qt = push(state.queue_reason, reason), push(state.queue_stamp, jnp.asarray(t, float))
        s, q_frame, ok = qs[0], qq[0], qr[0] == 0
        u_est = x["velocity"][0]
        law = setpoint_law(params, s, state.sigma, q_frame, u_est)
        q_sp, y_new = level_attitude(law["x_d"], state.y_prev)
        moving = jnp.maximum(jnp.where(jnp.isfinite(u_est), u_est, 0.0), 0.0) > params.min_speed
        sigma = state.sigma + jnp.where(ok & moving, params.dt, 0.0) * law["xi"][:2]
        lim = params.integral_limit / jnp.maximum(params.integral_gain, 1e-12)
        sigma = jnp.clip(sigma, -lim, lim)
        last_ok = jnp.where(ok, qt[0], state.last_ok)
        cruising = (state.count + jnp.where(ok, 1.0, 0.0) > 0) & (t - last_ok <= params.hold_time)
        new = IBVSState(
            key=key, queue_s=qs, queue_q=qq, queue_reason=qr, queue_stamp=qt,
            q_sp=jnp.where(ok, q_sp, state.q_sp), ff=jnp.where(ok, law["rate_feedforward"], 0.0),
            surge=jnp.where(cruising, params.cruise_speed, 0.0), y_prev=jnp.where(ok, y_new, state.y_prev),
            sigma=sigma, count=state.count + jnp.where(ok, 1.0, 0.0), last_ok=last_ok,
            xi=jnp.where(ok, law["xi"], state.xi), v=jnp.where(ok, law["v"], state.v), s=jnp.where(ok, s, state.s),
            reason=qr[0],
        )
        # before the first usable frame: hold the estimated attitude level, no surge
        q_hold = level_attitude(quat.rotate(q_est, jnp.array([1.0, 0.0, 0.0])), state.y_prev)[0]
        q_out = jnp.where(new.count > 0, new.q_sp, q_hold)
        outputs = {
            "attitude_setpoint": q_out, "surge_setpoint": new.surge, "rate_feedforward": new.ff,
            "surge_hold": jnp.zeros(()), "surge_crawl": jnp.zeros(()), "stick": jnp.zeros(4), "wrench": jnp.zeros(6),
            "features": new.s,
            "pose_estimate": new.xi,
            "velocity_command": new.v, "reliable": jnp.where(ok, 1.0, 0.0), "reason": qr[0].astype(float),
            "count": new.count, "stamp": last_ok,
        }
        return new, outputs


# ----------------------------------------------------------------------------- SITL wiring


def ibvs_sitl_system(system, params, ibvs: IBVSParams, block: IBVSGuidance | None = None):
    """A SITL system (:func:`mauv.sim.sitl.sitl_system`) with its ``guidance`` block replaced by
    :class:`IBVSGuidance`: the true pose (``plant.position``, ``plant.attitude``) feeds the image
    synthesis only, ``ekf.attitude`` and ``nav.velocity`` the law. Returns (system, params)."""
    from mauv.sim.system import System

    block = block or IBVSGuidance("guidance")
    if block.name != "guidance":
        raise ValueError(f"the IBVS block must be named 'guidance', got {block.name!r}")
    blocks = [block if b.name == "guidance" else b for b in system.blocks]
    connections = {k: v for k, v in system.connections.items() if not k.startswith("guidance.")}
    connections.update({"guidance.true_position": "plant.position", "guidance.true_attitude": "plant.attitude",
                        "guidance.attitude": "ekf.attitude", "guidance.velocity": "nav.velocity"})
    return System(blocks, connections, system.base_dt), {**params, "guidance": ibvs}


def plant_readers(system) -> list[str]:
    """Connections that read a ``plant.*`` signal outside the sensors and the image synthesis."""
    from mauv.sim.sitl import controller_inputs_from_plant

    allowed = {"guidance.true_position", "guidance.true_attitude"}
    return [k for k in controller_inputs_from_plant(system) if k not in allowed]


# ----------------------------------------------------------------------- linearised closed loop


@jax.jit
def _law_jacobian(params, L_true, u):
    """d(Δψ, r_ff)/d(y, ψ, σ_y) of :func:`setpoint_law` at the centred pose (level frame attitude)."""
    q0 = jnp.array([1.0, 0.0, 0.0, 0.0])

    def law(x):
        xi = jnp.stack([x[0], 0.0 * x[0], 0.0 * x[0], x[1]])
        out = setpoint_law(params, L_true @ xi, jnp.stack([x[2], 0.0 * x[2]]), q0, u)
        xd = out["x_d"]  # heading of the set-point's x axis = Δψ (the frame attitude is ψ = 0 here)
        return jnp.stack([jnp.arctan2(xd[1], xd[0]), out["rate_feedforward"][2]])

    return jax.jacfwd(law)(jnp.zeros(3))


@dataclasses.dataclass(frozen=True)
class SwayModel:
    """Linear sway of the hull in the pipe (yaw plane, small angles, surge u):
    m22 v̇ = −d_v v + k_e y + c_ψ ψ − m11 u r (v body sway; Fossen 2011 eq. 6.6 rigid body + added
    mass Coriolis term m11 u r; ``mauv.world.hydro`` lateral forces linearised: eccentricity
    k_e = C_e ½ρu² A₀/g₀ (negative stiffness), misalignment c_ψ = C_ψ ½ρu² A₀; d_v = the linear
    sway damping (× the blockage factor f) + the fin/duct lift |u| L₂₂). The fins' yaw moment from
    sway is left out (the rate loop's integral holds it)."""

    m11: float
    m22: float
    d_v: float
    k_e: float
    c_psi: float

    @property
    def unstable_pole(self) -> float:
        """The open-loop pole of the offset at fixed heading (1/s): m22 s² + d_v s − k_e = 0."""
        return float(max(np.roots([self.m22, self.d_v, -self.k_e]).real))


def sway_model(vp, u: float, pipe_radius: float, hull_a: float, hull_b: float, rho: float = 998.2) -> SwayModel:
    """:class:`SwayModel` of VehicleParams ``vp`` at surge ``u`` (m/s) in a round pipe of
    ``pipe_radius`` for a spheroid hull (``hull_a``, ``hull_b``, m): the blockage factor and the
    lateral-force coefficients are those of :mod:`mauv.world.hydro` (its own helpers)."""
    from mauv.world import hydro

    hp = hydro.hydro_params(hull_a, hull_b)
    M = np.asarray(vp.m_rb) + np.asarray(vp.m_a)
    q_a = 0.5 * rho * u * u * math.pi * hull_b ** 2
    f = float(hydro.drag_factor(hp, hydro.blockage_ratio(hull_a, hull_b, 1.0, pipe_radius), u))
    d_v = f * float(np.asarray(vp.d_lin)[1]) + abs(u) * float(np.asarray(vp.lift_matrix)[1, 1])
    return SwayModel(m11=float(M[0, 0]), m22=float(M[1, 1]), d_v=d_v,
                     k_e=float(hp.eccentricity) * q_a / (pipe_radius - hull_b), c_psi=float(hp.misalignment) * q_a)


def loop_matrix(params: IBVSParams, L_true, *, u: float, K: float, T_rate: float, latency_steps: int = 1,
                dt: float | None = None, ideal: bool = False, sway: SwayModel | None = None):
    """Linearised closed loop of one plane (yaw: y, ψ; pitch is its mirror) with the set-point law.

    The law's gains are ``jax.jacfwd`` of :func:`setpoint_law` at s = 0 (level attitude, speed u),
    the image is s = L_true ξ (the TRUE rig's interaction, so a miscalibration enters through
    L̂⁺ L_true). ``ideal``: the continuous model of the module docstring (attitude loop
    ψ̇ = K(ψ_d − ψ) + r_ff, instant camera, no integral) → returns A (2 × 2, states y, ψ).
    Otherwise the sampled loop at the camera period ``dt``: states (y, ψ, r[, v]) with the rate
    loop ṙ = (r_sp − r)/T_rate, r_sp = K(ψ_sp − ψ) + r_ff, with ``sway`` the hull's sway
    (:class:`SwayModel`, ẏ = uψ + v) else pure kinematics ẏ = uψ; set-points held over the frame
    (ZOH), the features ``latency_steps`` frames old, the offset integral σ_{k+1} = σ_k + h ŷ
    (a state only when ``integral_gain`` > 0) → returns the discrete transition matrix Φ_cl.
    """
    from scipy.linalg import expm

    L_true = np.asarray(L_true, float)
    G = np.asarray(_law_jacobian(params, jnp.asarray(L_true), jnp.asarray(float(u))))  # (2, 3)
    # ψ_sp (absolute) = ψ_frame + Δψ: the Jacobian above is of Δψ; add the frame heading
    G_abs = G + np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    if ideal:  # ẏ = uψ, ψ̇ = K(ψ_sp − ψ) + r_ff
        return np.array([[0.0, u], [0.0, -K]]) + np.vstack([np.zeros(2), K * G_abs[0, :2] + G_abs[1, :2]])
    dt = float(params.dt) if dt is None else dt
    if sway is None:
        Ac = np.array([[0.0, u, 0.0], [0.0, 0.0, 1.0], [0.0, -K / T_rate, -1.0 / T_rate]])
        Bc = np.array([[0.0, 0.0], [0.0, 0.0], [K / T_rate, 1.0 / T_rate]])
    else:
        m = sway
        Ac = np.array([[0.0, u, 0.0, 1.0], [0.0, 0.0, 1.0, 0.0], [0.0, -K / T_rate, -1.0 / T_rate, 0.0],
                       [m.k_e / m.m22, m.c_psi / m.m22, -m.m11 * u / m.m22, -m.d_v / m.m22]])
        Bc = np.array([[0.0, 0.0], [0.0, 0.0], [K / T_rate, 1.0 / T_rate], [0.0, 0.0]])
    nx = Ac.shape[0]
    M = expm(np.block([[Ac, Bc], [np.zeros((2, nx + 2))]]) * dt)
    Phi, Gam = M[:nx, :nx], M[:nx, nx:]
    d = int(latency_steps)
    n = nx * (d + 1) + 1  # delayed copies + the integral σ (last)
    A = np.zeros((n, n))
    C = np.zeros((3, nx))
    C[0, 0], C[1, 1] = 1.0, 1.0  # (y, ψ) of the exposure; σ below
    A[:nx, :nx] = Phi
    old = slice(nx * d, nx * d + nx)
    A[:nx, old] += Gam @ G_abs[:, :2] @ C[:2]
    A[:nx, n - 1] += Gam @ G_abs[:, 2]
    for i in range(1, d + 1):
        A[nx * i:nx * i + nx, nx * (i - 1):nx * i] = np.eye(nx)
    # σ integrates the (delayed) ŷ = row 0 of G_est = L̂⁺ L_true applied to the exposure's (y, ψ)
    g_est = (np.asarray(params.l_pinv) @ L_true)[0, [0, 3]]
    A[n - 1, old] += dt * g_est @ C[:2]
    A[n - 1, n - 1] = 1.0
    # without the integral σ is not fed back: its eigenvalue 1 is not a mode of the loop
    return A if float(params.integral_gain) > 0.0 else A[:-1, :-1]


def corners(fraction: float = 0.1):
    """Every sign pattern of ±``fraction`` on :data:`CALIBRATION_KEYS` that matters for r1_pipe
    (k4 is 0 in the rig: its sign is fixed) as :class:`CalibrationError` objects."""
    keys = [k for k in CALIBRATION_KEYS if k != "k4"]
    for signs in itertools.product((-1.0, 1.0), repeat=len(keys)):
        yield CalibrationError({k: s * fraction for k, s in zip(keys, signs)})


# ------------------------------------------------------------------- the straight-pipe scenario


@dataclasses.dataclass(frozen=True)
class CentringRun:
    """A prepared IBVS centring run: the SITL ``system`` and ``params``, the world, the start pose
    and what the run evaluates against (the world pipe's axis ``axis_origin``, ``axis_dir``)."""

    system: Any
    params: dict
    world: Any
    start_position: np.ndarray
    start_attitude: np.ndarray
    axis_origin: np.ndarray
    axis_dir: np.ndarray
    error: CalibrationError


def centring_run(error: CalibrationError | None = None, *, world: str = "straight", offset_m=(0.008, 45.0),
                 yaw_deg: float = 3.0, pitch_deg: float = -3.0, start_along_m: float = 0.3,
                 cruise_speed: float = 0.2, controller: str = "segmented", suite: str = "consumer",
                 **law) -> CentringRun:
    """r1 in the first straight pipe of ``world`` in the SITL loop (world plant, the calibrated
    consumer suite with the in-pipe position fix, attitude EKF, velocity estimator, the external-mode
    cascade) with :class:`IBVSGuidance` as its guidance. Start ``start_along_m`` into the pipe,
    ``offset_m`` = (radius m, direction deg from the pipe's +y towards +z) off the axis, yawed
    ``yaw_deg`` and pitched ``pitch_deg`` relative to the axis (defaults: 8 mm towards +y/+z,
    yawed towards +y and pitched down, i.e. heading away from the centre). ``law``: keywords of
    :func:`ibvs_params`."""
    from mauv.bench.estimation import calibrated_suite
    from mauv.control.config import load_controller
    from mauv.control.guidance import quaternion_from_axes
    from mauv.mission.runner import in_pipe_suite
    from mauv.perception.rig import load_rig
    from mauv.sensors.suite import load_suite
    from mauv.sim import sitl
    from mauv.vehicle.design import build_params, load_design
    from mauv.world import geometry as geo
    from mauv.world.network import load_world
    from mauv.world.plant import WorldPlantBlock, world_plant_params

    error = error or CalibrationError()
    net = load_world(world)
    rows = net.geometry.rows
    kinds = np.asarray(rows.kind).astype(int)
    i = int(np.flatnonzero(kinds == geo.STRAIGHT)[0])
    o, e1 = np.asarray(rows.origin[i], float), np.asarray(rows.e1[i], float)
    r0 = float(np.asarray(rows.r0[i]))
    e2 = np.cross([0.0, 0.0, 1.0], e1)
    e2 = e2 / np.linalg.norm(e2) if np.linalg.norm(e2) > 1e-9 else np.array([0.0, 1.0, 0.0])
    e3 = np.cross(e1, e2)
    radius, direction = float(offset_m[0]), math.radians(float(offset_m[1]))
    p0 = o + start_along_m * e1 + radius * (math.cos(direction) * e2 + math.sin(direction) * e3)
    R_pipe = np.stack([e1, e2, e3], axis=1)
    xb, yb, zb = (R_pipe @ np.asarray(quat.rotation_matrix(quat.from_euler(0.0, math.radians(pitch_deg),
                                                                          math.radians(yaw_deg))))).T
    q0 = np.asarray(quaternion_from_axes(jnp.asarray(xb), jnp.asarray(yb), jnp.asarray(zb)), float)
    spec = load_design("r1")
    vp = build_params(spec)
    sensors = in_pipe_suite(calibrated_suite(load_suite(suite)))
    ctrl = load_controller("r1", vp)
    plant = WorldPlantBlock("plant", rate_hz=sitl.PLANT_RATE_HZ)
    plant_params = world_plant_params(vp, net, spec, dt=1.0 / sitl.PLANT_RATE_HZ, start_position=p0,
                                      start_attitude=q0)
    system, params = sitl.sitl_system(vp, sensors, ctrl, controller, plant=plant, plant_params=plant_params)
    rig = load_rig("r1_pipe")
    law = {"cruise_speed": cruise_speed, **law}
    ibvs = ibvs_params(rig, net.geometry, error=error, nominal_radius_m=r0, **law)
    system, params = ibvs_sitl_system(system, params, ibvs)
    bad = plant_readers(system)
    if bad:
        raise AssertionError(f"blocks read the plant's state: {bad}")
    return CentringRun(system=system, params=params, world=net, start_position=p0, start_attitude=q0,
                       axis_origin=o, axis_dir=e1, error=error)


def relative_pose(run: CentringRun, position, attitude):
    """TRUE radial offset (m, body origin from the axis) and pitch / yaw of the body x axis
    relative to the axis (rad) from logged plant poses (T, 3), (T, 4). NumPy."""
    e1 = run.axis_dir
    e2 = np.cross([0.0, 0.0, 1.0], e1)
    e2 = e2 / np.linalg.norm(e2) if np.linalg.norm(e2) > 1e-9 else np.array([0.0, 1.0, 0.0])
    e3 = np.cross(e1, e2)
    d = np.asarray(position) - run.axis_origin
    lateral = np.stack([d @ e2, d @ e3], -1)
    R = np.asarray(jax.vmap(quat.rotation_matrix)(jnp.asarray(attitude)))
    x = R[:, :, 0]
    a, b, c = x @ e1, x @ e2, x @ e3
    return {"offset": np.hypot(lateral[:, 0], lateral[:, 1]), "lateral": lateral,
            "yaw": np.arctan2(b, a), "pitch": np.arctan2(-c, np.hypot(a, b))}


def evaluate(run: CentringRun, result, *, settle_from_s: float, offset_tol_m: float = 1e-3,
             angle_tol_deg: float = 0.5) -> dict:
    """Metrics of a flown run: max |·| and RMS of the true offset, pitch and yaw after
    ``settle_from_s``, and the convergence time (the last time any of them is outside its band;
    0 if never). mm and deg."""
    t = np.asarray(result.time)
    rel = relative_pose(run, result.signals["plant.position"], result.signals["plant.attitude"])
    off_mm, pitch, yaw = 1e3 * rel["offset"], np.degrees(rel["pitch"]), np.degrees(rel["yaw"])
    out_band = (off_mm > 1e3 * offset_tol_m) | (np.abs(pitch) > angle_tol_deg) | (np.abs(yaw) > angle_tol_deg)
    conv = float(t[np.flatnonzero(out_band)[-1] + 1]) if out_band.any() and np.flatnonzero(out_band)[-1] + 1 < len(t) \
        else (float("inf") if out_band.any() else 0.0)
    w = t >= settle_from_s

    def stats(x):
        return {"max": float(np.max(np.abs(x[w]))), "rms": float(np.sqrt(np.mean(x[w] ** 2)))}

    return {"offset_mm": stats(off_mm), "pitch_deg": stats(pitch), "yaw_deg": stats(yaw),
            "convergence_s": conv, "window_s": [float(settle_from_s), float(t[-1])],
            "within": bool(np.max(off_mm[w]) <= 1e3 * offset_tol_m and np.max(np.abs(pitch[w])) <= angle_tol_deg
                           and np.max(np.abs(yaw[w])) <= angle_tol_deg)}
