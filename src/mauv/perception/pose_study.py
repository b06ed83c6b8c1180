"""Accuracy and speed study of the structured-light pose solvers on the default r1 rigs.

``python -m mauv.perception.pose_study [--poses N] [--sigma-px S] [--seed K] [--json PATH]``

Ground truth from :mod:`mauv.perception.synthetic` (exact ring ∩ wall), seen through the r1 fisheye
(Kannala–Brandt, the rig numbers of the perception contract, :mod:`mauv.perception.camera`), with
pixel noise added IN THE IMAGE: each ring point is projected to pixels, gets N(0, σ²) on u and v,
and is unprojected again — so the angular noise has the fisheye's local, anisotropic scale
(radial 1/(f dθ_d/dθ), tangential sin θ/(f θ_d)). Points outside the 640×480 image or beyond
θ_max = 100° are dropped. Ridge points per ring: one per pixel of the ring's length in the image
(what a ridge detector gives at best).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

import mauv  # noqa: F401  (float64)
from mauv.perception import camera
from mauv.perception import pose_common as pc
from mauv.perception import pose_pipe, pose_plane, synthetic

R_BC = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # camera → body


def r1_fisheye(R_bc=R_BC, t_bc=(0.085, 0.0, 0.0)) -> camera.Camera:
    """The r1 fisheye of the shipped ``r1_pipe`` rig (``mauv/data/perception/r1_pipe.toml``:
    640×480, fx = fy = 130 px, field 200°), mounted at ``R_bc``, ``t_bc``."""
    from mauv.core.pytree import replace
    from mauv.perception.rig import load_rig

    cam = load_rig("r1_pipe").camera
    return replace(cam, R_bc=np.asarray(R_bc, float), t_bc=np.asarray(t_bc, float))


@dataclass(frozen=True)
class Rig:
    camera: camera.Camera
    R_bc: np.ndarray
    t_bc: np.ndarray
    apex_b: np.ndarray  # (K, 3)
    axis_b: np.ndarray  # (K, 3)
    half_angle: np.ndarray  # (K,)
    names: tuple = field(default=())

    def in_camera(self):
        apex_c = (self.apex_b - self.t_bc) @ self.R_bc  # R_bcᵀ (apex_b − t_bc)
        axis_c = self.axis_b @ self.R_bc
        return apex_c, axis_c, self.half_angle


def r1_pipe_rig() -> Rig:
    """The shipped ``r1_pipe`` rig (two coaxial ring projectors on the body x axis) as a study
    :class:`Rig` (whose fields the studies vary)."""
    from mauv.perception.rig import load_rig

    r = load_rig("r1_pipe")
    return Rig(camera=r.camera, R_bc=r.R_bc, t_bc=r.t_bc, apex_b=r.apex_b, axis_b=r.axis_b,
               half_angle=r.half_angle, names=r.names)


def r1_channel_rig(apex_x=0.070, apex_offset=0.034 * math.cos(math.radians(45.0)), tilt_deg=50.0,
                   half_angle_deg=15.0) -> Rig:
    """An "r1_channel" rig as the contract sketches it (the lead fixes the exact numbers): four
    cones with apexes at x = ``apex_x``, ``apex_offset`` off the body axis towards +y, −y, +z, −z
    (default 24 mm = 34 mm · cos 45°), axes tilted ``tilt_deg`` from body x towards the same side,
    half-angle ``half_angle_deg``. The keyword arguments let the study try other geometries."""
    off = apex_offset
    c, s = math.cos(math.radians(tilt_deg)), math.sin(math.radians(tilt_deg))
    apex = np.array([[apex_x, off, 0.0], [apex_x, -off, 0.0], [apex_x, 0.0, off], [apex_x, 0.0, -off]])
    axis = np.array([[c, s, 0.0], [c, -s, 0.0], [c, 0.0, s], [c, 0.0, -s]])
    return Rig(
        camera=r1_fisheye(), R_bc=R_BC, t_bc=np.array([0.085, 0.0, 0.0]), apex_b=apex, axis_b=axis,
        half_angle=np.radians([half_angle_deg] * 4), names=("right", "left", "bottom", "top"),
    )


# --- camera helpers ---------------------------------------------------------------------------------


def visible(bearings, cam: camera.Camera):
    """``(visible, uv)``: inside the lens' field and on the image."""
    uv, ok = camera.project(cam, bearings, in_image=True)
    return ok, uv


def pixel_noise(key, bearings, cam: camera.Camera, sigma_px):
    """Bearings after N(0, σ²) pixel noise on u and v (project, perturb, unproject)."""
    uv, _ = camera.project(cam, bearings)
    return camera.unproject(cam, uv + sigma_px * jax.random.normal(key, uv.shape))[0]


def ring_pixel_length(bearings, ok, cam: camera.Camera):
    """Length (px) of the visible part of a closed ring sampled densely and in order."""
    _, uv = visible(bearings, cam)
    seg = jnp.linalg.norm(jnp.roll(uv, -1, axis=0) - uv, axis=-1)
    both = ok & jnp.roll(ok, -1)
    return jnp.sum(jnp.where(both, seg, 0.0))


# --- random poses ------------------------------------------------------------------------------


def _rotation(axis_angle):
    """Rodrigues: rotation matrix of a rotation vector (rad)."""
    th = jnp.linalg.norm(axis_angle)
    k = axis_angle / jnp.where(th > 0, th, 1.0)
    K = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return jnp.eye(3) + jnp.sin(th) * K + (1 - jnp.cos(th)) * K @ K


def _random_tilt(key, max_angle):
    """Rotation by an angle uniform in [0, max] about a random axis."""
    k1, k2 = jax.random.split(key)
    ax = jax.random.normal(k1, (3,))
    ax = ax / jnp.linalg.norm(ax)
    return _rotation(ax * max_angle * jax.random.uniform(k2))


# --- the pipe study ------------------------------------------------------------------------------


def pipe_study(n_poses=500, sigma_px=0.5, seed=0, max_offset=0.015, max_tilt=math.radians(10.0),
               radius=0.08, rig: Rig | None = None, limits: pc.PoseLimits = pc.DEFAULT_LIMITS,
               points_per_ring=None):
    """Random body poses in a pipe of ``radius``: body-origin offset uniform in the disc of
    ``max_offset`` (m), body x tilted from the pipe axis by up to ``max_tilt`` about a random
    perpendicular axis, random roll. ``points_per_ring`` overrides the one-per-pixel counts
    (e.g. a subsampled ridge). Returns a dict of the errors (RMS) and flags."""
    rig = rig or r1_pipe_rig()
    cam = rig.camera
    apex_c, proj_axis, beta = (jnp.asarray(a) for a in rig.in_camera())
    R_bc, t_bc = jnp.asarray(rig.R_bc), jnp.asarray(rig.t_bc)
    K = apex_c.shape[0]

    # points per ring: pixel length of each ring for the centred pose
    pipe_c_axis = jnp.asarray(rig.R_bc.T @ np.array([1.0, 0.0, 0.0]))
    centre_c = jnp.asarray(rig.R_bc.T @ (-rig.t_bc))
    counts = []
    for k in range(K):
        pts, ok = synthetic.ring_on_cylinder(apex_c[k], proj_axis[k], beta[k], centre_c, pipe_c_axis, radius, 4096)
        bb = synthetic.bearings_from_points(jnp.where(ok[:, None], pts, 1.0))
        vis, _ = visible(bb, cam)
        counts.append(int(round(float(ring_pixel_length(bb, ok & vis, cam)))))
    if points_per_ring is not None:
        counts = [int(n) for n in points_per_ring]
    ring = jnp.concatenate([jnp.full((n,), k) for k, n in enumerate(counts)])

    def one(key):
        k_tilt, k_roll, k_off, k_r, k_noise, k_g = jax.random.split(key, 6)
        # pipe frame p → body: rotate by roll about x, then tilt ⟂ x
        tilt_axis = jnp.array([0.0, jnp.cos(2 * jnp.pi * jax.random.uniform(k_tilt)),
                               jnp.sin(2 * jnp.pi * jax.random.uniform(k_tilt))])
        tilt = max_tilt * jax.random.uniform(jax.random.fold_in(k_tilt, 1))
        roll = jax.random.uniform(k_roll, minval=-jnp.pi, maxval=jnp.pi)
        R_pb = _rotation(jnp.array([roll, 0.0, 0.0])) @ _rotation(tilt_axis * tilt)  # body → pipe
        axis_b = R_pb.T @ jnp.array([1.0, 0.0, 0.0])
        r_off = max_offset * jnp.sqrt(jax.random.uniform(k_r))
        ang = 2 * jnp.pi * jax.random.uniform(k_off)
        off_p = jnp.array([0.0, r_off * jnp.cos(ang), r_off * jnp.sin(ang)])  # body origin from axis
        foot_b = -(R_pb.T @ off_p)  # a point on the pipe axis, body frame
        axis_c = R_bc.T @ axis_b
        foot_c = R_bc.T @ (foot_b - t_bc)
        foot_c = foot_c - (foot_c @ axis_c) * axis_c
        bs, ms = [], []
        for k, n in enumerate(counts):
            pts, ok = synthetic.ring_on_cylinder(apex_c[k], proj_axis[k], beta[k], foot_c, axis_c, radius, n)
            bb = synthetic.bearings_from_points(jnp.where(ok[:, None], pts, 1.0))
            vis, _ = visible(bb, cam)
            bs.append(bb)
            ms.append(ok & vis)
        b = jnp.concatenate(bs)
        m = jnp.concatenate(ms)
        bn = pixel_noise(k_noise, b, cam, sigma_px)
        pose = pose_pipe.pipe_pose(bn, ring, m, apex_c, proj_axis, beta, radius, limits=limits)
        g_b = R_pb.T @ jnp.array([0.0, 0.0, 1.0])  # pipe frame z = gravity (level pipe)
        body = pose_pipe.pipe_pose_body(pose, R_bc, t_bc, g_b)
        true_offset_c = -foot_c
        err_off = pose.offset - true_offset_c
        err_axis = jnp.arccos(jnp.clip(pose.axis @ axis_c, -1.0, 1.0))
        true_rpy = pc.zyx_from_matrix(R_pb)
        return dict(
            offset_err=jnp.linalg.norm(err_off - (err_off @ axis_c) * axis_c),
            axis_err=err_axis,
            rpy_err=body.rpy - true_rpy,
            body_offset_err=body.offset_pipe - off_p[1:],
            offset_std=pose.offset_std_m, tilt_std=pose.tilt_std_rad,
            reliable=pose.reliable, reason=pose.reason, n=pose.n_points,
            coverage=pose.ring_coverage_deg, rms=pose.residual_rms_rad,
        )

    keys = jax.random.split(jax.random.key(seed), n_poses)
    out = jax.jit(jax.vmap(one))(keys)
    out = jax.tree_util.tree_map(np.asarray, out)
    rel = out["reliable"]
    wrap = (out["rpy_err"] + np.pi) % (2 * np.pi) - np.pi
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    return {
        "poses": n_poses, "sigma_px": sigma_px, "points_per_ring": counts,
        "reliable_fraction": float(np.mean(rel)),
        "reasons": {pc.describe_reason(c): int(np.sum(out["reason"] == c)) for c in np.unique(out["reason"])},
        "radial_offset_rms_mm": rms(out["offset_err"][rel]) * 1e3,
        "radial_offset_pred_mm": rms(out["offset_std"][rel]) * 1e3,
        "axis_angle_rms_deg": math.degrees(rms(out["axis_err"][rel])),
        "axis_angle_pred_deg": math.degrees(rms(out["tilt_std"][rel])),
        "pitch_rms_deg": math.degrees(rms(wrap[rel, 1])),
        "yaw_rms_deg": math.degrees(rms(wrap[rel, 2])),
        "body_offset_rms_mm": rms(np.linalg.norm(out["body_offset_err"][rel], axis=-1)) * 1e3,
        "residual_rms_rad": float(np.median(out["rms"])),
        "min_coverage_deg": float(np.min(out["coverage"])),
    }


# --- the channel study -----------------------------------------------------------------------------


def channel_study(n_poses=1000, sigma_px=0.5, seed=0, d_range=(0.05, 0.15), max_tilt=math.radians(30.0),
                  gravity_std=math.radians(1.0), n_max=512, rig: Rig | None = None,
                  limits: pc.PoseLimits = pc.DEFAULT_LIMITS):
    """Random single-wall frames: wall (= projector) at random, camera-to-wall distance uniform
    in ``d_range``, body attitude tilted from the channel frame by up to ``max_tilt`` about a
    random axis, gravity from an IMU with ``gravity_std`` noise per rotation axis. Ridge points: one per pixel
    of the visible ring (a random subset of ``n_max`` generators)."""
    rig = rig or r1_channel_rig()
    cam = rig.camera
    apex_c, axis_c, beta = (jnp.asarray(a) for a in rig.in_camera())
    R_bc = jnp.asarray(rig.R_bc)
    # wall of each projector (channel frame outward normal) and its kind
    wall_n = jnp.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    kinds = jnp.array([pose_plane.WALL_VERTICAL] * 2 + [pose_plane.WALL_HORIZONTAL] * 2)

    def one(key):
        kw, kd, kt, kn, ks, kg = jax.random.split(key, 6)
        w = jax.random.randint(kw, (), 0, 4)
        d = jax.random.uniform(kd, minval=d_range[0], maxval=d_range[1])
        R_wb = _random_tilt(kt, max_tilt)  # body → channel
        n_c = R_bc.T @ (R_wb.T @ wall_n[w])
        g_c = R_bc.T @ (R_wb.T @ jnp.array([0.0, 0.0, 1.0]))
        g_meas = _rotation(gravity_std * jax.random.normal(kg, (3,))) @ g_c
        pts, ok = synthetic.ring_on_plane(apex_c[w], axis_c[w], beta[w], n_c, d, n_max)
        b = synthetic.bearings_from_points(jnp.where(ok[:, None], pts, 1.0))
        vis, _ = visible(b, cam)
        ok = ok & vis
        length = ring_pixel_length(b, ok, cam)
        keep = jax.random.uniform(ks, (n_max,)) < length / n_max
        m = ok & keep
        bn = pixel_noise(kn, b, cam, sigma_px)
        pose = pose_plane.plane_pose(bn, m, apex_c[w], axis_c[w], beta[w], g_meas, kinds[w], limits=limits)
        sols_err = jnp.arccos(jnp.clip(pose.solutions.normal @ n_c, -1.0, 1.0))
        return dict(
            feasible=d - n_c @ apex_c[w] >= 0.005,  # the apex ≥ 5 mm inside the channel
            d=d, imu_only_right=jnp.argmin(pose.choice.deviation) == jnp.argmin(sols_err),
            normal_err=jnp.arccos(jnp.clip(pose.normal @ n_c, -1.0, 1.0)),
            dist_err=pose.distance - d,
            choice_right=pose.choice.index == jnp.argmin(sols_err),
            true_in_solutions=jnp.min(sols_err),
            n=jnp.sum(m), reliable=pose.reliable, reason=pose.reason,
            both_physical=jnp.all(pose.solutions.physical), full=jnp.mean(ok) > 0.999,
            normal_std=pose.normal_std_rad, dist_std=pose.distance_std_m,
        )

    keys = jax.random.split(jax.random.key(seed), n_poses)
    out = jax.tree_util.tree_map(np.asarray, jax.jit(jax.vmap(one))(keys))
    feasible = out["feasible"]
    out = {k: v[feasible] for k, v in out.items()}
    rel = out["reliable"]
    full = out["full"]
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    return {
        "poses": n_poses, "feasible_poses": int(np.sum(feasible)), "sigma_px": sigma_px,
        "fully_visible_fraction": float(np.mean(full)),
        "reliable_fraction": float(np.mean(rel)),
        "reasons": {pc.describe_reason(c): int(np.sum(out["reason"] == c)) for c in np.unique(out["reason"])},
        "imu_choice_right_all": float(np.mean(out["choice_right"])),
        "imu_choice_right_fully_visible": float(np.mean(out["choice_right"][full])),
        "imu_choice_right_reliable": float(np.mean(out["choice_right"][rel])),
        "both_solutions_physical_fraction": float(np.mean(out["both_physical"])),
        "imu_only_choice_right": float(np.mean(out["imu_only_right"])),
        "normal_rms_deg": math.degrees(rms(out["normal_err"][rel])),
        "normal_pred_deg": math.degrees(rms(out["normal_std"][rel])),
        "distance_rms_mm": rms(out["dist_err"][rel]) * 1e3,
        "distance_pred_mm": rms(out["dist_std"][rel]) * 1e3,
        "by_distance_mm": {
            f"{1e3 * lo:.0f}-{1e3 * hi:.0f}": {
                "normal_rms_deg": math.degrees(rms(out["normal_err"][rel & (out["d"] >= lo) & (out["d"] < hi)])),
                "distance_rms_mm": 1e3 * rms(out["dist_err"][rel & (out["d"] >= lo) & (out["d"] < hi)]),
            }
            for lo, hi in zip(np.linspace(*d_range, 5)[:-1], np.linspace(*d_range, 5)[1:])
        },
        "points_median": float(np.median(out["n"][rel])) if np.any(rel) else 0.0,
        "points_range": [int(np.min(out["n"])), int(np.max(out["n"]))],
    }


# --- speed -----------------------------------------------------------------------------------------


def speed(n_points=600, repeats=300, seed=0):
    """Median wall time (ms) of one jitted pipe pose (two rings, ``n_points`` in all) and one plane
    pose (``n_points // 2`` points), after compilation."""
    rig = r1_pipe_rig()
    apex_c, axis_c, beta = (jnp.asarray(a) for a in rig.in_camera())
    centre = jnp.asarray(rig.R_bc.T @ (-rig.t_bc)) + jnp.array([0.004, -0.003, 0.0])
    pax = pc.normalize(jnp.array([0.05, 0.02, 1.0]))
    centre = centre - (centre @ pax) * pax
    n0 = n_points // 2
    bs, ms = [], []
    for k, n in enumerate((n0, n_points - n0)):
        pts, ok = synthetic.ring_on_cylinder(apex_c[k], axis_c[k], beta[k], centre, pax, 0.08, n)
        bs.append(synthetic.bearings_from_points(pts))
        ms.append(ok)
    b = synthetic.perturb_bearings(jax.random.key(seed), jnp.concatenate(bs), 0.004)
    m = jnp.concatenate(ms)
    ring = jnp.concatenate([jnp.zeros(n0, int), jnp.ones(n_points - n0, int)])
    f = jax.jit(pose_pipe.pipe_pose)
    jax.block_until_ready(f(b, ring, m, apex_c, axis_c, beta, 0.08))
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(f(b, ring, m, apex_c, axis_c, beta, 0.08))
        ts.append(time.perf_counter() - t)
    pipe_ms = 1e3 * float(np.median(ts))

    crig = r1_channel_rig()
    capex, caxis, cbeta = (jnp.asarray(a) for a in crig.in_camera())
    n_c = jnp.asarray(crig.R_bc.T @ np.array([0.0, 1.0, 0.0]))
    pts, ok = synthetic.ring_on_plane(capex[0], caxis[0], cbeta[0], n_c, 0.08, n0)
    bp = synthetic.perturb_bearings(jax.random.key(seed + 1), synthetic.bearings_from_points(pts), 0.004)
    g_c = jnp.asarray(crig.R_bc.T @ np.array([0.0, 0.0, 1.0]))
    fp = jax.jit(pose_plane.plane_pose)
    args = (bp, ok, capex[0], caxis[0], cbeta[0], g_c, pose_plane.WALL_VERTICAL)
    jax.block_until_ready(fp(*args))
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fp(*args))
        ts.append(time.perf_counter() - t)
    return {"pipe_pose_ms": pipe_ms, "pipe_points": n_points, "plane_pose_ms": 1e3 * float(np.median(ts)),
            "plane_points": n0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=500)
    ap.add_argument("--channel-poses", type=int, default=1000)
    ap.add_argument("--sigma-px", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=str, default=None)
    ap.add_argument("--skip-speed", action="store_true")
    a = ap.parse_args(argv)
    res = {
        "pipe": pipe_study(a.poses, a.sigma_px, a.seed),
        "channel": channel_study(a.channel_poses, a.sigma_px, a.seed),
    }
    if not a.skip_speed:
        res["speed"] = speed()
    text = json.dumps(res, indent=2)
    print(text)
    if a.json:
        with open(a.json, "w") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
