"""``mauv perceive render``: one camera frame of the projected light at a pose, and the pose read
back from it (run folder: ``frame.png``, ``overlay.png``, ``summary.json``)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from mauv.io.run_folder import new_run_folder
from mauv.sim.log import write_summary_json

_COLOURS = [(255, 80, 80), (80, 200, 255), (120, 255, 120), (255, 200, 60), (220, 120, 255), (255, 255, 255)]
"""Overlay colours (BGR) per projector."""


class CameraOutOfWater(ValueError):
    """The camera centre of the requested pose is not in the world's water."""


def default_pose(network, along: float | None = None):
    """A pose on the first primitive's centerline, ``along`` m from its start (default: the middle,
    at most 1 m in), heading along it, level: ``(position (3,), attitude (4,))``."""
    from mauv.core import quaternion as quat

    prim = network.primitives[0]
    s = min(1.0, 0.5 * prim.length) if along is None else along
    if not 0.0 <= s <= prim.length:
        raise ValueError(f"--along {s} m: allowed 0 … {prim.length:.3g} m (the first pipe of the world)")
    p = prim.point_at(s)
    t = prim.tangent_at(s)
    yaw = math.atan2(t[1], t[0])
    pitch = -math.asin(max(-1.0, min(1.0, t[2])))
    return p, np.asarray(quat.from_euler(0.0, pitch, yaw))


def overlay(image: np.ndarray, uv: np.ndarray, label: np.ndarray) -> np.ndarray:
    """The frame in colour with the detected ridge points drawn in their projector's colour."""
    import cv2

    img = image.astype(np.float64)
    img = (255.0 * img / max(float(img.max()), 1.0)).astype(np.uint8)
    out = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    for (u, v), k in zip(np.round(uv).astype(int), label):
        if 0 <= v < out.shape[0] and 0 <= u < out.shape[1]:
            cv2.circle(out, (int(u), int(v)), 1, _COLOURS[int(k) % len(_COLOURS)], -1)
    return out


def read_frame(network, rig, p, q, seed: int = 0, capacity=None, bearings=None) -> tuple[np.ndarray, object, dict]:
    """Render the rig's frame at body pose (p, q) in ``network`` and read the pose back from it.

    Returns ``(image, detections, summary)``; the summary holds the true camera pose, the image
    statistics, the estimate, its errors against the true wall and the timings."""
    import jax
    import jax.numpy as jnp

    from mauv.core import quaternion as quat
    from mauv.perception import camera, pipeline, render
    from mauv.perception.pose import describe_reason
    from mauv.world.geometry import query

    R_wc, c = (np.asarray(x) for x in camera.camera_pose_world(rig.camera, jnp.asarray(p), jnp.asarray(q)))
    geom = network.geometry
    wq = query(geom, c)
    if float(wq.clearance) <= 0.0:
        raise CameraOutOfWater(f"the camera centre {np.round(c, 4).tolist()} (NED m) is not in the water of world "
                         f"{network.name!r}")
    cap = render.scene_capacity(geom, 0.6) if capacity is None else capacity
    scene = render.select_scene(geom, c, 0.6, cap)
    t0 = time.perf_counter()
    frame = render.render_camera(rig.camera, scene, p, q, rig.projectors(), rig.optics, jax.random.PRNGKey(seed),
                                 bearings=bearings, ground_truth=False)
    image = np.asarray(frame.image)
    summary = {"body_position_ned_m": np.asarray(p), "body_euler_deg": np.degrees(np.asarray(quat.to_euler(jnp.asarray(q)))),
               "camera_centre_ned_m": c, "camera_clearance_m": float(wq.clearance),
               "image": {"width": image.shape[1], "height": image.shape[0], "bits": rig.optics.bits,
                         "max_dn": int(image.max()), "lit_pixels": int(np.sum(image > 0.5 * max(int(image.max()), 1)))},
               "render_s": time.perf_counter() - t0}
    t0 = time.perf_counter()
    if rig.wall == "pipe":
        radius = float(wq.radius)
        est, det = pipeline.pipe_pose_from_image(image, rig, radius)
        a_true = R_wc.T @ np.asarray(wq.tangent)
        off_true = R_wc.T @ (c - np.asarray(wq.centerline))
        axis = np.asarray(est.axis) * np.sign(float(np.asarray(est.axis) @ a_true))
        ok = bool(est.reliable)
        summary["pose"] = {
            "solver": "cone–cylinder", "pipe_radius_m": radius, "reliable": ok,
            "reason": describe_reason(int(est.reason)),
            "camera_offset_c_m": np.asarray(est.offset), "camera_offset_true_c_m": off_true,
            "offset_error_mm": 1e3 * float(np.linalg.norm(np.asarray(est.offset) - off_true)) if ok else None,
            "axis_error_deg": math.degrees(math.acos(min(1.0, float(axis @ a_true)))) if ok else None,
        }
    else:
        g_c = R_wc.T @ np.array([0.0, 0.0, 1.0])
        planes, det = pipeline.plane_poses_from_image(image, rig, g_c, pipeline.wall_kinds(rig, q))
        summary["pose"] = {"solver": "cone–plane", "walls": [
            {"projector": name, "reliable": bool(pl.reliable), "reason": describe_reason(int(pl.reason)),
             "normal_c": np.asarray(pl.normal), "distance_m": float(pl.distance)}
            for name, pl in zip(rig.names, planes)]}
    summary["features_pose_s"] = time.perf_counter() - t0
    summary["detections"] = {"ridge_points": det.n_ridges, "outlier_points": det.n_outliers,
                             "points_per_projector": dict(zip(rig.names, det.counts.tolist()))}
    return image, det, summary


def render_run(world: str, rig_name: str, out: Path, *, position=None, euler_deg=None, along=None,
               seed: int = 0) -> tuple[Path, dict]:
    """Render a frame, read the pose back, write the run folder; returns (folder, summary)."""
    import cv2

    from mauv.core import quaternion as quat
    from mauv.perception.rig import load_rig
    from mauv.world.network import load_world

    rig = load_rig(rig_name)
    network = load_world(world)
    p0, q0 = default_pose(network, along)
    p = p0 if position is None else np.asarray(position, float)
    q = q0 if euler_deg is None else np.asarray(quat.from_euler(*np.radians(np.asarray(euler_deg, float))))
    image, det, frame = read_frame(network, rig, p, q, seed)
    summary = {"world": world, "rig": rig.name, "rig_file": rig.source, "seed": seed, **frame}
    folder = new_run_folder(out, f"perceive-{world}-{rig.name}")
    cv2.imwrite(str(folder / "frame.png"), image)
    cv2.imwrite(str(folder / "overlay.png"), overlay(image, det.uv, det.label))
    write_summary_json(folder / "summary.json", summary)
    return folder, summary


def frames_along(network, rig, time_s, positions, attitudes, every_s: float, seed: int = 0) -> list[dict]:
    """Camera frames of a logged trajectory (a mission's TRUE poses) every ``every_s`` seconds:
    each ``{"t", "png" (overlay, bytes), "frame_png" (bytes), "summary"}``. Frames whose camera is
    not in the water are skipped."""
    import cv2

    from mauv.perception import camera, render

    if not every_s > 0:
        raise ValueError(f"camera frame interval {every_s!r} s: must be > 0")
    time_s = np.asarray(time_s)
    cap = render.scene_capacity(network.geometry, 0.6)
    bearings = camera.pixel_bearings(rig.camera)
    out = []
    for k, t in enumerate(np.arange(time_s[0], time_s[-1] + 1e-9, every_s)):
        i = int(np.searchsorted(time_s, t))
        i = min(i, len(time_s) - 1)
        try:
            image, det, summary = read_frame(network, rig, positions[i], attitudes[i], seed + k, cap, bearings)
        except CameraOutOfWater:
            continue
        ok_png, png = cv2.imencode(".png", overlay(image, det.uv, det.label))
        ok_raw, raw = cv2.imencode(".png", image)
        out.append({"t": float(time_s[i]), "png": png.tobytes(), "frame_png": raw.tobytes(), "summary": summary})
    return out
