"""``mauv bench perception``: structured-light pose accuracy and speed (issue 6 acceptance).

1. **Feature noise** (:mod:`mauv.perception.pose_study`): exact light curves of the shipped rigs
   (``r1_pipe``: two rings in a 160 mm pipe; ``r1_channel``: one cone per wall at 50–150 mm),
   projected by the fisheye, σ = 0.5 px Gaussian noise on u and v, one ridge point per pixel of
   curve; pipe: radial offset, pitch/yaw RMS over random poses (offset ≤ 15 mm, tilt ≤ 10°);
   channel: wall normal / distance RMS and how often the IMU picks the right one of the two
   closed-form planes (1000 random poses, tilt ≤ 30°, 1° IMU noise).
2. **Partial arcs**: pipe frames in which each ring is visible only over a random sector shorter
   than 180° must all be flagged unreliable (and frames with ≥ 200° sectors must not be).
3. **End to end** on rendered images (:mod:`mauv.perception.render` → :mod:`mauv.perception.pipeline`):
   frames of the ``straight`` world (160 mm pipe) and the ``channel`` world (160 × 160 mm) at random
   poses, with the renderer's shot and read noise and PSF blur; the same errors against the true
   pose, and how many frames are reliable.
4. **Speed**: wall time per frame of features + pose (ridges, curves, labels, bearings, solver) and
   of the renderer (float32 rays), median over the rendered frames after warm-up. For the one-core figures run it
   as ``benchmarks/perception.sh`` does (``taskset -c 0`` and single-threaded XLA / OpenCV).
"""

from __future__ import annotations

import math
import time

import numpy as np

from mauv.bench import machine_info

PIPE_RADIUS = 0.08


def _rms(x) -> float:
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")


def _random_attitude(rng, max_tilt_rad: float, roll_max_rad: float = math.pi):
    """A body attitude within ``max_tilt`` of level-north (random pitch/yaw split) and a roll."""
    from mauv.core import quaternion as quat

    tilt = max_tilt_rad * math.sqrt(rng.uniform())
    phi = rng.uniform(0, 2 * math.pi)
    return quat.from_euler(rng.uniform(-roll_max_rad, roll_max_rad), tilt * math.sin(phi), tilt * math.cos(phi))


def partial_arc_flags(rig, n: int = 200, seed: int = 0, sigma_px: float = 0.5) -> dict:
    """Section 2 of the module docstring: fraction of short-sector frames flagged, and of wide-sector
    frames reliable."""
    import jax
    import jax.numpy as jnp

    from mauv.perception import camera, synthetic
    from mauv.perception.pose import pipe_pose
    from mauv.perception.pose_study import pixel_noise
    from mauv.perception.rays import perpendicular_basis

    apex_c, axis_c, beta = (jnp.asarray(a) for a in rig.in_camera())
    K, m = len(rig.cones), 360
    solve = jax.jit(pipe_pose)
    rng = np.random.default_rng(seed)
    flagged_short, reliable_wide = [], []
    for i in range(n):
        short = i % 2 == 0
        width = rng.uniform(60.0, 175.0) if short else rng.uniform(200.0, 300.0)
        start = rng.uniform(0.0, 360.0)
        # a pipe of radius R around an axis a little off the camera's z, through an offset point
        a = np.array([rng.normal(0, 0.05), rng.normal(0, 0.05), 1.0])
        a /= np.linalg.norm(a)
        c = np.array([rng.uniform(-0.008, 0.008), rng.uniform(-0.008, 0.008), 0.0])
        bs, labs, oks = [], [], []
        for k in range(K):
            pts, ok = synthetic.ring_on_cylinder(apex_c[k], axis_c[k], beta[k], jnp.asarray(c), jnp.asarray(a), PIPE_RADIUS, m)
            e1, e2 = (np.asarray(v) for v in perpendicular_basis(np.asarray(axis_c[k])))
            rel = np.asarray(pts) - np.asarray(apex_c[k])
            az = (np.degrees(np.arctan2(rel @ e2, rel @ e1)) - start) % 360.0
            b = synthetic.bearings_from_points(pts)
            _, vis = camera.project(rig.camera, b, in_image=True)
            keep = np.asarray(ok) & np.asarray(vis) & (az < width)
            bs.append(np.asarray(pixel_noise(jax.random.key(seed * 7919 + i * K + k), b, rig.camera, sigma_px)))
            labs.append(np.full(m, k))
            oks.append(keep)
        b = np.nan_to_num(np.concatenate(bs), nan=0.0)
        pose = solve(jnp.asarray(b), jnp.asarray(np.concatenate(labs)), jnp.asarray(np.concatenate(oks)),
                     apex_c, axis_c, beta, PIPE_RADIUS)
        (flagged_short if short else reliable_wide).append(bool(pose.reliable) if not short else not bool(pose.reliable))
    return {"frames": n, "sigma_px": sigma_px,
            "short_arcs_flagged_fraction": float(np.mean(flagged_short)),
            "wide_arcs_reliable_fraction": float(np.mean(reliable_wide))}


def rendered_pipe(rig, n: int = 40, seed: int = 0, max_offset: float = 0.012, max_tilt_deg: float = 8.0) -> dict:
    """Section 3 (pipe) and 4: rendered frames in the ``straight`` world through the pipeline."""
    import jax
    import jax.numpy as jnp

    from mauv.perception import camera, pipeline, render
    from mauv.world.network import load_world

    net = load_world("straight")
    prim = net.primitives[0]
    geom = net.geometry
    cap = render.scene_capacity(geom, 0.6)
    # float32 rays: ≈ 2.5× faster, hit points to ~1e-5 m (the image is the same to the noise)
    bear, valid = camera.pixel_bearings(rig.camera)
    bear = (jnp.asarray(bear, jnp.float32), valid)
    projs = rig.projectors()
    sig = pipeline.signatures(rig)
    rng = np.random.default_rng(seed)
    rows, t_render, t_pose = [], [], []
    for i in range(n + 1):  # frame 0 warms up (compilation), not counted
        r, phi = max_offset * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
        s = rng.uniform(1.0, 4.0)
        p = prim.origin + s * prim.e1 + r * (math.cos(phi) * prim.e2 + math.sin(phi) * prim.e3)
        q = _random_attitude(rng, math.radians(max_tilt_deg))
        R_wc, c = (np.asarray(x) for x in camera.camera_pose_world(rig.camera, jnp.asarray(p), jnp.asarray(q)))
        scene = render.select_scene(geom, c, 0.6, cap)
        t0 = time.perf_counter()
        frame = render.render_camera(rig.camera, scene, p, q, projs, rig.optics, jax.random.PRNGKey(seed * 1000 + i),
                                     bearings=bear, ground_truth=False)
        image = np.asarray(frame.image)
        t1 = time.perf_counter()
        pose, det = pipeline.pipe_pose_from_image(image, rig, PIPE_RADIUS, signature=sig)
        t2 = time.perf_counter()
        if i == 0:
            continue
        t_render.append(t1 - t0)
        t_pose.append(t2 - t1)
        # truth in the camera frame: the pipe axis and the camera centre's offset from it
        a_c = R_wc.T @ prim.e1
        foot = prim.origin + ((c - prim.origin) @ prim.e1) * prim.e1
        off_c = R_wc.T @ (c - foot)
        axis = np.asarray(pose.axis) * np.sign(np.asarray(pose.axis) @ a_c)
        # pitch / yaw of the pipe axis seen from the camera: its x and y tilt components
        rows.append({"reliable": bool(pose.reliable), "offset_err": np.asarray(pose.offset) - off_c,
                     "tilt_err": np.degrees(np.arctan2(axis[:2], axis[2]) - np.arctan2(a_c[:2], a_c[2])),
                     "counts": det.counts.tolist()})
    rel = np.array([r_["reliable"] for r_ in rows])
    off = np.array([np.linalg.norm(r_["offset_err"]) for r_ in rows])
    tilt = np.array([r_["tilt_err"] for r_ in rows])
    return {"frames": n, "world": "straight", "max_offset_mm": 1e3 * max_offset, "max_tilt_deg": max_tilt_deg,
            "reliable_fraction": float(np.mean(rel)),
            "radial_offset_rms_mm": 1e3 * _rms(off[rel]),
            "pitch_rms_deg": _rms(tilt[rel, 1]), "yaw_rms_deg": _rms(tilt[rel, 0]),
            "points_per_ring_median": np.median([r_["counts"] for r_ in rows], axis=0).tolist(),
            "render_ms_median": 1e3 * float(np.median(t_render)), "render_dtype": "float32",
            "features_pose_ms_median": 1e3 * float(np.median(t_pose)),
            "features_pose_ms_p90": 1e3 * float(np.percentile(t_pose, 90))}


def rendered_channel(rig, n: int = 40, seed: int = 0, max_offset: float = 0.02, max_tilt_deg: float = 8.0,
                     imu_noise_deg: float = 1.0) -> dict:
    """Section 3 (channel): rendered frames in the ``channel`` world; each cone's wall plane."""
    import jax
    import jax.numpy as jnp

    from mauv.core import quaternion as quat
    from mauv.perception import camera, pipeline, render
    from mauv.world.network import load_world

    net = load_world("channel")
    prim = net.primitives[0]
    geom = net.geometry
    cap = render.scene_capacity(geom, 0.6)
    bear = camera.pixel_bearings(rig.camera)
    projs = rig.projectors()
    sig = pipeline.signatures(rig)
    # walls of the channel (NED): the cone tilted towards body +y meets the east wall, and so on
    hw, hh = float(prim.half_width), float(prim.half_height)
    centre_line = prim.origin
    walls = {  # (outward normal, offset n·x = s of the wall)
        "starboard": (np.array([0.0, 1.0, 0.0]), centre_line[1] + hw),
        "port": (np.array([0.0, -1.0, 0.0]), -(centre_line[1] - hw)),
        "floor": (np.array([0.0, 0.0, 1.0]), centre_line[2] + hh),
        "ceiling": (np.array([0.0, 0.0, -1.0]), -(centre_line[2] - hh)),
    }
    rng = np.random.default_rng(seed)
    n_err, d_err, dist, rel, t_pose = [], [], [], [], []
    for i in range(n + 1):
        p = centre_line + np.array([rng.uniform(0.8, 3.2), rng.uniform(-max_offset, max_offset),
                                    rng.uniform(-max_offset, max_offset)])
        q = _random_attitude(rng, math.radians(max_tilt_deg), roll_max_rad=math.radians(5.0))
        R_wc, c = (np.asarray(x) for x in camera.camera_pose_world(rig.camera, jnp.asarray(p), jnp.asarray(q)))
        scene = render.select_scene(geom, c, 0.6, cap)
        image = np.asarray(render.render_camera(rig.camera, scene, p, q, projs, rig.optics,
                                                jax.random.PRNGKey(seed * 1000 + i), bearings=bear,
                                                ground_truth=False).image)
        tilt = np.radians(imu_noise_deg) * rng.normal(size=3)
        g_c = R_wc.T @ np.asarray(quat.rotate(quat.exp(jnp.asarray(tilt)), jnp.array([0.0, 0.0, 1.0])))
        t1 = time.perf_counter()
        planes, _ = pipeline.plane_poses_from_image(image, rig, g_c, pipeline.wall_kinds(rig, q), signature=sig)
        t2 = time.perf_counter()
        if i == 0:
            continue
        t_pose.append(t2 - t1)
        for name, pl in zip(rig.names, planes):
            n_w, s_w = walls[name]
            n_true = R_wc.T @ n_w
            d_true = s_w - n_w @ c
            ok = bool(pl.reliable)
            rel.append(ok)
            if ok:
                n_err.append(math.degrees(math.acos(min(1.0, abs(float(np.asarray(pl.normal) @ n_true))))))
                d_err.append(float(pl.distance) - d_true)
                dist.append(d_true)
    return {"frames": n, "world": "channel", "walls_per_frame": len(rig.cones),
            "wall_distance_range_mm": [1e3 * min(dist), 1e3 * max(dist)] if dist else None,
            "reliable_fraction": float(np.mean(rel)),
            "normal_rms_deg": _rms(n_err), "distance_rms_mm": 1e3 * _rms(d_err),
            "features_pose_ms_median_4_walls": 1e3 * float(np.median(t_pose))}


def perception_benchmark(n_pipe: int = 500, n_channel: int = 1000, n_rendered: int = 40, seed: int = 0) -> dict:
    """Run the benchmark (module docstring); returns a JSON-able dict."""
    import cv2

    from mauv.perception import pose_study
    from mauv.perception.rig import load_rig

    cv2.setNumThreads(1)
    pipe_rig, channel_rig = load_rig("r1_pipe"), load_rig("r1_channel")
    t0 = time.perf_counter()
    out = {"benchmark": "perception", "machine": machine_info(), "date": time.strftime("%Y-%m-%d"),
           "rigs": [pipe_rig.source, channel_rig.source]}
    out["feature_noise_pipe"] = pose_study.pipe_study(n_pipe, 0.5, seed, rig=pipe_rig)
    out["feature_noise_channel"] = pose_study.channel_study(n_channel, 0.5, seed, rig=channel_rig)
    out["partial_arcs"] = partial_arc_flags(pipe_rig, 200, seed)
    out["rendered_pipe"] = rendered_pipe(pipe_rig, n_rendered, seed)
    out["rendered_channel"] = rendered_channel(channel_rig, n_rendered, seed)
    out["wall_s"] = time.perf_counter() - t0
    return out
