#!/usr/bin/env python
"""Accuracy and speed of the cone–torus pose in pipe bends (issue 6, docs/perception.md "Cone–torus").

Random camera poses in the lab's four 90° bends (R = 240 mm, r = 80 mm): 10–70 % of the arc, the
camera centre up to 12 mm off the centerline in each direction, turned up to ±0.05 rad about the
bend normal and the radial; the r1_pipe rings synthesised from the true pose with σ = 0.5 px
(:func:`mauv.perception.sensor.synthesise_rings`), the fit started at the true pose (the errors are
the fit's own). Reported: the reliable fraction, the camera centre's cross-section position RMS
(mm), the tilt RMS (deg: the rotation between the fitted and the true camera), the z RMS of the
along-bend angle against its predicted σ_φ, and the time of synthesis + fit per frame (one call,
warm; ms). One JSON line.

Usage: ``taskset -c 1 .venv/bin/python benchmarks/bend_pose.py [--poses 200]``
"""

from __future__ import annotations

import argparse
import json
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

import mauv  # noqa: F401  (float64)
from mauv.bench import machine_info
from mauv.perception import camera, pose_bend as pb, sensor
from mauv.world.network import load_world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=200)
    ap.add_argument("--seed", type=int, default=2)
    args = ap.parse_args()
    world = load_world("lab")
    prims = list(world.primitives)
    rows = jax.tree.map(jnp.asarray, world.geometry).rows
    arcs = [i for i, p in enumerate(prims) if p.kind == "arc"]
    params = sensor.structured_light_params(geometry=world.geometry, sigma_px=0.5)
    ring = jnp.repeat(jnp.arange(len(params.half_angle)), params.n_pts)

    @jax.jit
    def solve(p, q, key, tube):
        b, _, mask, _, _ = sensor.synthesise_rings(params, p, q, key)
        R_wc, c = camera.camera_pose_world(params.camera, p, q)
        pose = pb.bend_pose(b, ring, mask, params.apex_c, params.axis_c, params.half_angle, tube, c, R_wc)
        return pose, R_wc, c

    rng = np.random.default_rng(args.seed)
    errs, tilts, zs, times = [], [], [], []
    for k in range(args.poses):
        i = arcs[k % len(arcs)]
        p, q = pb.pose_in_bend(prims[i], rng.uniform(0.1, 0.7), rng.uniform(-0.012, 0.012), rng.uniform(-0.012, 0.012),
                               yaw=rng.uniform(-0.05, 0.05), pitch=rng.uniform(-0.05, 0.05))
        tube = pb.tube_of(rows, i)
        t0 = time.perf_counter()
        pose, R_wc, c = jax.block_until_ready(solve(jnp.asarray(p), jnp.asarray(q), jax.random.key(k), tube))
        if k > 0:
            times.append(time.perf_counter() - t0)
        if not bool(pose.reliable):
            continue
        true = np.asarray(pb.bend_coordinates(tube, c))
        errs.append(np.asarray(pose.coords[:2]) - true[:2])
        tilts.append(Rotation.from_matrix(np.asarray(pose.R_wc) @ np.asarray(R_wc).T).magnitude())
        zs.append(float((pose.coords[2] - true[2]) / pose.phi_std_rad))
    errs = np.array(errs)
    out = {"benchmark": "bend_pose", "machine": machine_info(), "date": time.strftime("%Y-%m-%d"),
           "poses": args.poses, "reliable_fraction": len(errs) / args.poses,
           "cross_section_rms_mm": 1e3 * math.sqrt(np.mean(np.sum(errs**2, axis=1))),
           "tilt_rms_deg": math.degrees(math.sqrt(np.mean(np.square(tilts)))),
           "phi_z_rms": math.sqrt(np.mean(np.square(zs))),
           "frame_ms_median": 1e3 * float(np.median(times))}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
