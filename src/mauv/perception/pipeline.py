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
   outliers. Curves shorter than ``min_points`` are dropped. The labels read the curves' bearings
   from the camera's per-pixel table at the points' pixels (made once per rig; a pixel centre is
   ≤ 0.71 px from its sub-pixel ridge centre, ≈ 5 mrad on the r1 fisheye, against signatures
   that lie ≥ 1.07 apart in score on the shipped rigs and the 0.6 threshold), not from a per-frame
   unprojection of every ridge point; points on pixels next to the camera's field limit are
   unprojected exactly, so which points are valid is the camera model's answer.
4. **Bearings**: the labelled ridge points' sub-pixel centres unprojected by the camera model
   (bearings, so a fisheye beyond 180° works), at most ``max_points`` per projector (an even
   stride along the detection order: the pose's cost grows with the point count, its accuracy
   saturates — pose study).
5. **Pose**: :func:`mauv.perception.pose.pipe_pose` (two or more rings, pipe of known radius) or
   :func:`mauv.perception.pose.plane_pose` per cone (channel walls). Steps 4 and 5 are ONE
   compiled call per frame, compiled once for the padded point count (no recompiles frame to
   frame), with one array in and one out and the rig's constants kept on the device.

The frame's result always carries the pose solver's ``reliable`` flag and reason: no ring, a ring
seen over less than 180° (partial arc), a failed refinement → flagged, never a confident pose.
"""

from __future__ import annotations

import dataclasses

import cv2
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
    det = _detect(image, rig, sigma_px, min_points, max_points, signature)
    if len(det.label):
        rays = _rays(rig, det.uv)
        det = dataclasses.replace(det, bearings=rays[:, :3], label=np.where(rays[:, 3] > 0.5, det.label, -1))
        det = _drop_invalid(det, len(rig.cones))
    return det


def _drop_invalid(det: RingDetections, K: int) -> RingDetections:
    """The detections without the points labelled −1 (a point whose unprojection failed in the
    compiled call although the labels found it valid: a safety net, as the labels unproject the
    points near the field limit exactly)."""
    keep = det.label >= 0
    if keep.all():
        return det
    return dataclasses.replace(det, uv=det.uv[keep], bearings=det.bearings[keep], label=det.label[keep],
                               counts=np.bincount(det.label[keep], minlength=K), n_outliers=det.n_outliers + int((~keep).sum()))


def _detect(image, rig: Rig, sigma_px: float, min_points: int, max_points: int, signature) -> RingDetections:
    """Steps 1–4 with the labels from the camera's per-pixel table (:func:`_pixel_table`) and
    ``bearings`` those of the points' PIXELS (float32): the exact bearings of the sub-pixel centres
    come from one compiled call afterwards (:func:`detect`, or fused with the solver)."""
    ridges = features.extract_ridges(image, sigma_px)
    K = len(rig.cones)
    if len(ridges) == 0:
        return RingDetections(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, int), np.zeros(K, int), 0, 0)
    groups = features.group_curves(ridges, min_points=min_points)
    theta, mean = signatures(rig) if signature is None else signature
    theta, mean = np.asarray(theta, float), np.asarray(mean, float)
    # bearing, validity and angle from each projector axis of the points of all curves: the
    # camera's per-pixel table at their pixels (≤ 0.71 px from the sub-pixel centres: ≈ 5 mrad on
    # the r1 fisheye; module docstring, step 3)
    members = np.concatenate(groups) if groups else np.zeros(0, np.int64)
    pix = ridges.pixel[members]
    table, edge = _pixel_tables(rig)
    flat = pix[:, 1].astype(np.int64) * ridges.shape[1] + pix[:, 0]
    rays = table[flat].astype(float)
    near = np.flatnonzero(edge[flat])
    if near.size:  # near the field limit: the sub-pixel centres' own unprojection (exact validity)
        rays[near] = _rays(rig, ridges.uv[members[near]])
    kept, med, avg = [], [], []
    outliers, start = 0, 0
    for g in groups:
        seg = rays[start:start + len(g)]
        valid = seg[:, 3] > 0.5
        if valid.all():
            pos = np.arange(start, start + len(g))
        else:
            pos = start + np.flatnonzero(valid)
            seg = seg[valid]
        start += len(g)
        if len(pos) < min_points:
            outliers += len(pos)
            continue
        kept.append(pos)
        med.append(np.median(seg[:, 4:], axis=0))  # median angle of the curve from each projector's axis
        avg.append(seg[:, :3].mean(axis=0))  # mean bearing
    picked = [[] for _ in range(K)]
    if kept:
        # every curve against every projector at once (G, K)
        score = np.abs(np.stack(med) - theta) + np.linalg.norm(np.stack(avg)[:, None, :] - mean[None], axis=2)
        order = np.argsort(score, axis=1)
        rows = np.arange(len(kept))
        best = score[rows, order[:, 0]]
        ambiguous = best >= LABEL_MARGIN * score[rows, order[:, 1]] if K > 1 else np.zeros(len(kept), bool)
        for pos, k, bad in zip(kept, order[:, 0].tolist(), ((best > MAX_LABEL_SCORE) | ambiguous).tolist()):
            if bad:
                outliers += len(pos)
            else:
                picked[k].append(pos)
    sel, lab = [], []
    for k in range(K):
        if not picked[k]:
            continue
        g = np.concatenate(picked[k]) if len(picked[k]) > 1 else picked[k][0]
        if len(g) > max_points:
            g = g[np.linspace(0, len(g) - 1, max_points).round().astype(int)]
        sel.append(g)
        lab.append(np.full(len(g), k))
    if not sel:
        return RingDetections(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, int), np.zeros(K, int), len(ridges), outliers)
    sel, lab = np.concatenate(sel), np.concatenate(lab)
    idx = members[sel]
    return RingDetections(uv=ridges.uv[idx], bearings=rays[sel, :3], label=lab, sigma_px=float(np.median(ridges.sigma[idx])),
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


# ------------------------------------------------------------------------- compiled calls
# A frame makes ONE compiled call: the unprojection of its labelled points and the solver together
# (the labels read the camera's per-pixel table, :func:`_pixel_table`, instead of a separate
# unprojection of every ridge point). It takes one float64 array in and gives one back (the
# result pytree packed into a vector and unpacked here, :func:`_packed`), and the rig's constants
# (the camera, the cones in the camera frame) stay on the device between frames
# (:func:`_rig_constants`): a jit call pays a host→device copy per argument leaf and a
# device→host copy per result leaf — measured on one core, the 13 leaves of a Camera and the 15
# of a PipePose cost 0.65 ms on top of the solver's 0.87 ms — and, on a frame after other work
# (the renderer), each extra call costs ≈ 0.3 ms more than its arithmetic.


@dataclasses.dataclass(frozen=True)
class _RigConstants:
    """A rig's per-frame constants: ``camera`` (device-resident pytree), ``cones`` (K, 7) device
    array [apex_c, axis_c, half-angle], ``axes`` (K, 3) device array axis_c, the host copies
    ``apex_c``, ``axis_c``, ``beta``, and the lazily made per-pixel ``table``."""

    rig: Rig
    camera: object
    cones: object
    axes: object
    apex_c: np.ndarray
    axis_c: np.ndarray
    beta: np.ndarray
    table: list = dataclasses.field(default_factory=list)
    """[(H·W, 4 + K) float32, (H·W,) bool]: :func:`_pixel_tables`, made at first use."""


_RIG_CONSTANTS: dict[int, _RigConstants] = {}


def _rig_constants(rig: Rig) -> _RigConstants:
    """The rig's :class:`_RigConstants`, made once per rig object (keyed by identity; the entry
    holds the rig, so its id stays unique while cached)."""
    hit = _RIG_CONSTANTS.get(id(rig))
    if hit is not None and hit.rig is rig:
        return hit
    apex_c, axis_c, beta = (np.asarray(a, float) for a in rig.in_camera())
    cones = np.concatenate([apex_c, axis_c, beta[:, None]], axis=1)
    if len(_RIG_CONSTANTS) >= 16:
        _RIG_CONSTANTS.clear()
    hit = _RigConstants(rig, jax.device_put(rig.camera), jax.device_put(cones), jax.device_put(axis_c), apex_c,
                         axis_c, beta)
    _RIG_CONSTANTS[id(rig)] = hit
    return hit


def _packed(fn, n_args: int, n_static: int = 0):
    """``fn`` (returning a pytree; ``n_args`` positional arguments, the last ``n_static`` static) as
    one compiled call returning ONE float64 vector, and the host-side unpacking: ``(compiled, unpack)`` with
    ``unpack(vector, *args) -> pytree`` of NumPy leaves of the original shapes and dtypes (ints and
    bools pass exactly through float64)."""
    def flat(*args):
        leaves = jax.tree_util.tree_leaves(fn(*args))
        return jnp.concatenate([jnp.ravel(x).astype(jnp.float64) for x in leaves])

    layouts = {}

    def unpack(vector, *args):
        dynamic, static = args[: len(args) - n_static], args[len(args) - n_static:]
        key = (tuple((np.shape(a), np.asarray(a).dtype.str if not hasattr(a, "dtype") else np.dtype(a.dtype).str)
                     for a in jax.tree_util.tree_leaves(dynamic)), static)
        if key not in layouts:
            out = jax.eval_shape(lambda *d: fn(*d, *static), *dynamic)
            leaves, tree = jax.tree_util.tree_flatten(out)
            layouts[key] = tree, [(x.shape, x.dtype, int(np.prod(x.shape))) for x in leaves]
        tree, shapes = layouts[key]
        parts, o = [], 0
        for shape, dtype, size in shapes:
            parts.append(vector[o:o + size].reshape(shape).astype(dtype))
            o += size
        return jax.tree_util.tree_unflatten(tree, parts)

    return jax.jit(flat, static_argnums=tuple(range(n_args - n_static, n_args))), unpack


def _rays_flat(camera, axes, uv):
    """(n, 4 + K): unit bearing, validity (1/0) and angle (rad) from each of the K axes of pixel
    points (camera.unproject)."""
    b, ok = cam_mod.unproject(camera, uv)
    ang = jnp.arccos(jnp.clip(b @ axes.T, -1.0, 1.0))
    return jnp.concatenate([b, ok[:, None].astype(b.dtype), ang], axis=1)


_rays_compiled = jax.jit(_rays_flat)

_BUCKET = 512


def _pixel_table(rig: Rig) -> np.ndarray:
    """(H·W, 4 + K) float32, row v·W + u: :func:`_rays_flat` of the pixel centre (u, v) — bearing,
    validity, angle from each projector axis — computed once per rig (a camera constant, like
    :func:`mauv.perception.camera.pixel_bearings`)."""
    return _pixel_tables(rig)[0]


def _pixel_tables(rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """(:func:`_pixel_table`, ``edge`` (H·W,) bool): the table and where the validity of a point
    within ±½ px of the pixel centre may differ from the centre's (the 3×3 neighbourhood of the
    pixel has both valid and invalid centres: a locally straight field boundary through the
    pixel's square separates the corners of the ±1 px square around it)."""
    consts = _rig_constants(rig)
    if not consts.table:
        grid = cam_mod.pixel_grid(rig.camera).reshape(-1, 2).astype(float)
        table = np.asarray(_rays_compiled(consts.camera, consts.axes, grid), np.float32)
        valid = (table[:, 3] > 0.5).reshape(rig.camera.height, rig.camera.width).astype(np.uint8)
        box = np.ones((3, 3), np.uint8)
        mixed = cv2.dilate(valid, box, borderType=cv2.BORDER_REPLICATE) != cv2.erode(valid, box, borderType=cv2.BORDER_REPLICATE)
        consts.table.extend([table, mixed.ravel()])
    return consts.table[0], consts.table[1]


def _rays(rig: Rig, uv):
    """:func:`_rays_flat` of the points ``uv`` (n, 2) on the rig's camera and projector axes (as
    a NumPy array), through one compiled call per :data:`_BUCKET`-sized point count (a frame's
    ridge count varies; padding keeps it compiled)."""
    consts = _rig_constants(rig)
    n = len(uv)
    if n == 0:
        return np.zeros((0, 4 + len(consts.beta)))
    size = _BUCKET * max(1, -(-n // _BUCKET))
    padded = np.empty((size, 2))
    padded[:n] = uv
    padded[n:] = (float(rig.camera.cx), float(rig.camera.cy))
    return np.asarray(_rays_compiled(consts.camera, consts.axes, padded))[:n]


def _pipe_points(det: RingDetections, n: int, cx: float, cy: float):
    """(n, 4) solver input, one array (one transfer): pixel (u, v), ring index, mask (1/0); the
    detections padded (the principal point, mask 0) or cut to n points (one compiled shape)."""
    m = min(len(det.label), n)
    points = np.zeros((n, 4))
    points[:, 0], points[:, 1] = cx, cy
    points[:m, :2], points[:m, 2], points[:m, 3] = det.uv[:m], det.label[:m], 1.0
    return points


def _pipe_solve(points, camera, cones, extra, limits, has_axis0):
    """Unprojection of the points and :func:`pose.pipe_pose` in one call: ``points`` (n, 4) of
    :func:`_pipe_points`, ``cones`` (K, 7), ``extra`` = [radius, axis0 (3)]; returns (PipePose,
    bearings (n, 3), valid (n,)) — a point whose unprojection fails is left out of the fit."""
    b, ok = cam_mod.unproject(camera, points[:, :2])
    b = jnp.where(ok[:, None], b, jnp.array([0.0, 0.0, 1.0]))
    axis0 = extra[1:4] if has_axis0 else None
    pose = pose_mod.pipe_pose(b, points[:, 2].astype(jnp.int32), (points[:, 3] > 0.5) & ok, cones[:, 0:3],
                              cones[:, 3:6], cones[:, 6], extra[0], axis0, limits=limits)
    return pose, b, ok


_pipe_solver_flat, _pipe_unpack = _packed(_pipe_solve, 6, n_static=2)


def _plane_solve(points, camera, cones, gravity_c, wall_kinds, limits):
    """Unprojection and :func:`pose.plane_pose` of every cone in one call: ``points`` (K, n, 3)
    pixel (u, v) and mask (1/0) per cone, ``cones`` (K, 7), ``wall_kinds`` a tuple (static);
    returns ([K PlanePose], bearings (K, n, 3), valid (K, n))."""
    b, ok = cam_mod.unproject(camera, points[..., :2])
    b = jnp.where(ok[..., None], b, jnp.array([0.0, 0.0, 1.0]))
    mask = (points[..., 2] > 0.5) & ok
    poses = [pose_mod.plane_pose(b[k], mask[k], cones[k, 0:3], cones[k, 3:6], cones[k, 6], gravity_c, wall_kind=kind,
                                 limits=limits) for k, kind in enumerate(wall_kinds)]
    return poses, b, ok


_plane_solver_flat, _plane_unpack = _packed(_plane_solve, 6, n_static=2)


def pipe_pose_from_image(image, rig: Rig, radius: float, *, axis0=None, sigma_px: float = 1.0,
                         max_points: int = 200, signature=None, limits=pose_mod.DEFAULT_LIMITS):
    """(PipePose, RingDetections) of one frame in a round pipe of ``radius`` (m)."""
    det = _detect(image, rig, sigma_px, 30, max_points, signature)
    consts = _rig_constants(rig)
    extra = np.zeros(4)
    extra[0] = radius
    if axis0 is not None:
        extra[1:4] = np.asarray(axis0, float)
    n = max_points * len(rig.cones)
    points = _pipe_points(det, n, float(rig.camera.cx), float(rig.camera.cy))
    args = (points, consts.camera, consts.cones, extra, limits, axis0 is not None)
    pose, b, ok = _pipe_unpack(np.asarray(_pipe_solver_flat(*args)), *args)
    m = len(det.label)
    det = _drop_invalid(dataclasses.replace(det, bearings=b[:m], label=np.where(ok[:m], det.label, -1)), len(rig.cones))
    return residual_check(pose, det, rig), det


def plane_poses_from_image(image, rig: Rig, gravity_c, wall_kinds, *, sigma_px: float = 1.0,
                           max_points: int = 200, signature=None, limits=IMAGE_PLANE_LIMITS):
    """([PlanePose per cone], RingDetections): each cone's wall (normal, distance, camera frame);
    ``wall_kinds`` per cone: "vertical" | "horizontal" | "unknown" (the IMU choice of the two
    closed-form solutions, :func:`mauv.perception.pose.choose_plane`)."""
    det = _detect(image, rig, sigma_px, 30, max_points, signature)
    consts = _rig_constants(rig)
    K = len(rig.cones)
    points = np.zeros((K, max_points, 3))
    points[..., 0], points[..., 1] = float(rig.camera.cx), float(rig.camera.cy)
    rows = [np.flatnonzero(det.label == k)[:max_points] for k in range(K)]
    for k, sel in enumerate(rows):
        points[k, : sel.size, :2] = det.uv[sel]
        points[k, : sel.size, 2] = 1.0
    args = (points, consts.camera, consts.cones, np.asarray(gravity_c, float), tuple(wall_kinds), limits)
    out, b, ok = _plane_unpack(np.asarray(_plane_solver_flat(*args)), *args)
    bearings, label = det.bearings.copy(), det.label.copy()
    for k, sel in enumerate(rows):
        bearings[sel] = b[k, : sel.size]
        label[sel] = np.where(ok[k, : sel.size], k, -1)
    det = _drop_invalid(dataclasses.replace(det, bearings=bearings, label=label), K)
    out = [residual_check(pl, det, rig) for pl in out]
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
