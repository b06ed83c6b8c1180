"""From a camera frame to a pose: ridges → curves → which light made them → bearings → pose (ch. 8).

This is the front end a vehicle runs on every frame (and what ``mauv bench perception`` measures end
to end on rendered images):

1. **Ridges** (:func:`mauv.perception.features.extract_ridges`): sub-pixel centres across the thin
   bright curves (Steger).
2. **Curves** (:func:`mauv.perception.features.group_curves`): ridge points linked into curves.
3. **Labels**: each curve is given to the projector whose predicted light curve it matches. A
   projector's *signature* is computed once per rig at a nominal pose (a centred, aligned pipe of
   the check bore, or each cone's wall at the check distance): the median angle of its bearings
   from its own axis (θ_k) and the mean of its unit bearings (m_k, a vector shorter than 1). A
   curve with bearings b_i scores ``|median_i ∠(b_i, axis_k) − θ_k| + |mean_i b_i − m_k|``
   against projector k (coaxial rings differ in θ, tilted cones in m; the mean VECTOR, not its
   direction, because a wide ring's mean is short and its direction swings with the vehicle's
   offset) and takes the best one if it scores below :data:`MAX_LABEL_SCORE` and below
   :data:`LABEL_MARGIN` × the second best (an ambiguous curve is an outlier); others are
   outliers. Curves shorter than ``min_points`` are dropped.
4. **Bearings**: the labelled ridge points unprojected by the camera model (bearings, so a fisheye
   beyond 180° works), at most ``max_points`` per projector (an even stride along the detection
   order: the pose's cost grows with the point count, its accuracy saturates — pose study).
5. **Pose**: :func:`mauv.perception.pose.pipe_pose` (two or more rings, pipe of known radius) or
   :func:`mauv.perception.pose.plane_pose` per cone (channel walls), compiled once for the padded
   point count (no recompiles frame to frame).

The frame's result always carries the pose solver's ``reliable`` flag and reason: no ring, a ring
seen over less than 180° (partial arc), a failed refinement → flagged, never a confident pose.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from mauv.perception import camera as cam_mod
from mauv.perception import features, synthetic
from mauv.perception import pose as pose_mod
from mauv.perception.rig import Rig, nominal_light

MAX_LABEL_SCORE = 0.6
"""A curve farther than this (signature score, ≈ rad) from every projector's light is an outlier."""
IMAGE_PLANE_LIMITS = dataclasses.replace(pose_mod.DEFAULT_LIMITS, iterations=16)
"""Solver limits for planes from real/rendered ridges: 16 refinement iterations instead of 8 (the
robust IRLS converges linearly, and ridge errors correlated along the curve — Steger's curvature
shift, the PSF — need more steps to meet the convergence test than independent pixel noise)."""
RESIDUAL_FACTOR = 4.0
"""A pose whose angular residual RMS exceeds this many times the ridge points' own predicted noise
is not confident (:func:`residual_check`)."""
MIN_RIDGE_SIGMA_PX = 0.02
"""Floor (px) of the ridge noise the residual test assumes (a noise-free frame still has the
detector's sub-pixel bias of ≈ 0.01–0.03 px)."""
LABEL_MARGIN = 0.5
"""A curve whose best score is not below this fraction of its second best is ambiguous (outlier)."""


@dataclasses.dataclass(frozen=True)
class RingDetections:
    """Labelled ridge points of one frame: ``uv`` (N, 2) px, ``bearings`` (N, 3), ``label`` (N,)
    projector index, ``counts`` (K,) points per projector, ``n_ridges`` all ridge points found,
    ``n_outliers`` ridge points in curves given to no projector."""

    uv: np.ndarray
    bearings: np.ndarray
    label: np.ndarray
    counts: np.ndarray
    n_ridges: int
    n_outliers: int
    sigma_px: float = float("nan")
    """Median predicted 1-σ error (px) of the labelled ridge centres (features.RidgePoints.sigma)."""


def _angle(a, b):
    return np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


def signatures(rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """(θ_k (K,) rad, m_k (K, 3) mean unit bearing): each projector's predicted light at the rig's nominal pose
    (module docstring, step 3), camera frame."""
    apex_c, axis_c, beta = rig.in_camera()
    theta, mean = [], []
    for k, cone in enumerate(rig.cones):
        pts, ok, _ = nominal_light(rig, cone)
        pts = pts[ok]
        b = np.asarray(synthetic.bearings_from_points((pts - rig.t_bc) @ rig.R_bc))
        theta.append(float(np.median(_angle(b, axis_c[k]))))
        mean.append(b.mean(axis=0))
    return np.asarray(theta), np.asarray(mean)


def detect(image, rig: Rig, *, sigma_px: float = 1.0, min_points: int = 30,
           max_points: int = 200, signature=None) -> RingDetections:
    """Steps 1–4 of the module docstring on one frame (H, W) of the rig's camera."""
    ridges = features.extract_ridges(image, sigma_px)
    K = len(rig.cones)
    if len(ridges) == 0:
        return RingDetections(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, int), np.zeros(K, int), 0, 0)
    groups = features.group_curves(ridges, min_points=min_points)
    theta, mean = signatures(rig) if signature is None else signature
    theta, mean = np.asarray(theta, float), np.asarray(mean, float)
    _, axis_c, _ = rig.in_camera()
    b_all, ok_all = _bearings(rig, ridges.uv)
    picked = [[] for _ in range(K)]
    outliers = 0
    for g in groups:
        g = g[ok_all[g]]
        if len(g) < min_points:
            outliers += len(g)
            continue
        b = b_all[g]
        # all K projectors at once: median angle from each axis, distance of the mean bearing
        ang = np.arccos(np.clip(b @ axis_c.T, -1.0, 1.0))  # (n, K)
        score = np.abs(np.median(ang, axis=0) - theta) + np.linalg.norm(b.mean(axis=0) - mean, axis=1)
        order = np.argsort(score)
        k = int(order[0])
        ambiguous = K > 1 and score[k] >= LABEL_MARGIN * score[int(order[1])]
        if score[k] > MAX_LABEL_SCORE or ambiguous:
            outliers += len(g)
            continue
        picked[k].append(g)
    idx, lab = [], []
    for k in range(K):
        if not picked[k]:
            continue
        g = np.concatenate(picked[k])
        if len(g) > max_points:
            g = g[np.linspace(0, len(g) - 1, max_points).round().astype(int)]
        idx.append(g)
        lab.append(np.full(len(g), k))
    if not idx:
        return RingDetections(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, int), np.zeros(K, int), len(ridges), outliers)
    idx, lab = np.concatenate(idx), np.concatenate(lab)
    return RingDetections(uv=ridges.uv[idx], bearings=b_all[idx], label=lab, sigma_px=float(np.median(ridges.sigma[idx])),
                          counts=np.bincount(lab, minlength=K), n_ridges=len(ridges), n_outliers=outliers)


def residual_check(pose, det: RingDetections, rig: Rig, mask=None):
    """The pose with ``reliable`` cleared (and the HIGH_RESIDUAL reason bit set) when its angular
    residual RMS exceeds :data:`RESIDUAL_FACTOR` × the ridge points' predicted noise, converted to
    an angle with the camera's focal length (σ_θ ≈ σ_px/f at the image centre; the fisheye's
    radial scale changes it by < 10 % over the rings). This is the χ²-type test a fixed residual
    limit cannot be: ridge centres of a sharp frame are good to ≈ 0.03 px, so light falling
    partly on a tee opening, a bend, a pipe end or the next channel wall (not on the one surface
    the solver fits) shows as a residual ten times that — measured: such poses were 2–10° off
    while the solver's own 20 mrad limit (meant for σ = 0.5 px features) still passed them."""
    from mauv.core.pytree import replace

    sigma = max(det.sigma_px if np.isfinite(det.sigma_px) else MIN_RIDGE_SIGMA_PX, MIN_RIDGE_SIGMA_PX)
    limit = RESIDUAL_FACTOR * sigma / float(rig.camera.fx)
    if not float(pose.residual_rms_rad) > limit:
        return pose
    return replace(pose, reliable=np.asarray(False), reason=np.asarray(int(pose.reason) | pose_mod.HIGH_RESIDUAL))


def _padded(det: RingDetections, n: int):
    """Bearings, labels and mask padded (or cut) to n points (one compiled shape)."""
    m = min(len(det.label), n)
    b = np.tile(np.array([0.0, 0.0, 1.0]), (n, 1))
    lab = np.zeros(n, np.int32)
    mask = np.zeros(n, bool)
    b[:m], lab[:m], mask[:m] = det.bearings[:m], det.label[:m], True
    return b, lab, mask


@lru_cache(maxsize=None)
def _unproject():
    return jax.jit(cam_mod.unproject)


_BUCKET = 512


def _bearings(rig: Rig, uv):
    """Unit bearings and validity of pixel points, through one compiled unprojection per
    :data:`_BUCKET`-sized point count (a frame's ridge count varies; padding keeps it compiled)."""
    n = len(uv)
    size = _BUCKET * max(1, -(-n // _BUCKET))
    padded = np.empty((size, 2))
    padded[:n] = uv
    padded[n:] = (float(rig.camera.cx), float(rig.camera.cy))
    b, ok = jax.device_get(_unproject()(rig.camera, padded))
    return b[:n], ok[:n]


@lru_cache(maxsize=None)
def _pipe_solver():
    return jax.jit(pose_mod.pipe_pose, static_argnames=("limits",))


@lru_cache(maxsize=None)
def _plane_solver():
    return jax.jit(pose_mod.plane_pose, static_argnames=("wall_kind", "limits"))


def pipe_pose_from_image(image, rig: Rig, radius: float, *, axis0=None, sigma_px: float = 1.0,
                         max_points: int = 200, signature=None, limits=pose_mod.DEFAULT_LIMITS):
    """(PipePose, RingDetections) of one frame in a round pipe of ``radius`` (m)."""
    det = detect(image, rig, sigma_px=sigma_px, max_points=max_points, signature=signature)
    b, lab, mask = _padded(det, max_points * len(rig.cones))
    apex_c, axis_c, beta = rig.in_camera()
    # NumPy arguments straight into the compiled solver (cheaper than one jnp.asarray per argument)
    args = (b, lab, mask, apex_c, axis_c, beta, np.float64(radius))
    axis0 = None if axis0 is None else np.asarray(axis0, float)
    pose = _pipe_solver()(*args, axis0, limits=limits)
    return residual_check(jax.device_get(pose), det, rig), det


def plane_poses_from_image(image, rig: Rig, gravity_c, wall_kinds, *, sigma_px: float = 1.0,
                           max_points: int = 200, signature=None, limits=IMAGE_PLANE_LIMITS):
    """([PlanePose per cone], RingDetections): each cone's wall (normal, distance, camera frame);
    ``wall_kinds`` per cone: "vertical" | "horizontal" | "unknown" (the IMU choice of the two
    closed-form solutions, :func:`mauv.perception.pose.choose_plane`)."""
    det = detect(image, rig, sigma_px=sigma_px, max_points=max_points, signature=signature)
    apex_c, axis_c, beta = rig.in_camera()
    out = []
    for k in range(len(rig.cones)):
        sel = det.label == k
        sub = RingDetections(det.uv[sel], det.bearings[sel], det.label[sel], det.counts, det.n_ridges, det.n_outliers,
                             det.sigma_px)
        b, _, mask = _padded(sub, max_points)
        pose = _plane_solver()(jnp.asarray(b), jnp.asarray(mask), jnp.asarray(apex_c[k]), jnp.asarray(axis_c[k]),
                               jnp.asarray(beta[k]), jnp.asarray(gravity_c), wall_kind=wall_kinds[k], limits=limits)
        out.append(pose)
    out = [residual_check(pl, det, rig) for pl in jax.device_get(out)]
    return out, det


def wall_kinds(rig: Rig, attitude) -> list[str]:
    """Per cone of a channel rig, the kind of wall it faces at a vehicle attitude (body → NED):
    "horizontal" (floor/ceiling) where the cone's axis leans, away from body x, mostly along the
    vertical, else "vertical" — the prior the IMU choice of :func:`choose_plane` needs."""
    from mauv.core import quaternion as quat

    kinds = []
    for cone in rig.cones:
        a = np.asarray(cone.axis_b, float)
        lateral = a - a[0] * np.array([1.0, 0.0, 0.0])
        lateral_w = np.asarray(quat.rotate(jnp.asarray(attitude, float), jnp.asarray(lateral)))
        kinds.append("horizontal" if abs(lateral_w[2]) > 0.7 * np.linalg.norm(lateral_w) else "vertical")
    return kinds
