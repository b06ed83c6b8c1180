"""IBVS centring in a straight pipe (issue 6): r1 in the `straight` world in the SITL loop (noisy
sensors → estimators → IBVS guidance → controller → world plant), started 8 mm off-centre and 3°
yawed and pitched away from the centre, cruising at 0.2 m/s; features from the TRUE pose through a
MISCALIBRATED r1_pipe rig with 0.5 px noise (mauv.perception.ibvs).

Usage: .venv/bin/python benchmarks/ibvs.py [--duration 16] [--settle 8] [--seeds 3] [--random 8]
       [--fraction 0.1] [--json PATH]
Prints one JSON line per case: max |·| and RMS of the TRUE radial offset (mm) and pitch / yaw
relative to the axis (deg) over [settle, duration], the convergence time (last exit from the
±1 mm / ±0.5° band) and the feature-gain matrix G = L̂⁺ L_true of the case.
Cases: nominal calibration (seeds), ±10 % with random signs (one draw per seed), the worst ±10 %
corner (the least stable linearised loop of all 1024 sign patterns), and the symmetry breakers (0.5° mount
rotation about body z, 1 px principal-point error in u) that the acceptance does not cover.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import numpy as np

from mauv.core.config import enable_compilation_cache
from mauv.core.pytree import replace


def worst_corner(rig, geometry, fraction=0.1):
    """The ±``fraction`` sign pattern whose linearised loop (sampled, rate loop, latency, the hull's sway
    with the pipe's negative stiffness: ``ibvs.loop_matrix(..., sway=...)``) has the largest
    spectral radius for the default gains, that radius, the share of stable corners and of
    corners whose offset estimate has the wrong sign (G₀₀ < 0)."""
    from mauv.perception import ibvs
    from mauv.vehicle.design import build_params, load_design

    from mauv.control.config import load_controller

    vp = build_params(load_design("r1"))
    sway = ibvs.sway_model(vp, 0.2, 0.08, 0.085, 0.06)
    K = ibvs.attitude_gain(load_controller("r1", vp))  # 1/T_att of the pitch/yaw attitude loop
    cache, rows = {}, []
    for err in ibvs.corners(fraction):
        r = err.get("radius")
        if r not in cache:
            cache[r] = ibvs.ibvs_params(rig, geometry, error=err)
        L_true = ibvs.interaction_matrix(ibvs.true_rig(rig, err), 0.08, unproject_camera=rig.camera)
        A = ibvs.loop_matrix(cache[r], L_true, u=0.2, K=K, T_rate=0.06, sway=sway)
        g00 = float((np.asarray(cache[r].l_pinv) @ L_true)[0, 0])
        rows.append((float(np.abs(np.linalg.eigvals(A)).max()), g00, err))
    rho = np.array([r[0] for r in rows])
    worst = rows[int(np.argmax(rho))]
    return worst[2], {"spectral_radius_max": float(rho.max()), "stable_share": float(np.mean(rho < 1.0)),
                      "wrong_sign_offset_share": float(np.mean(np.array([r[1] for r in rows]) < 0.0)),
                      "slowest_pole_per_s": float(np.log(rho.max()) * 1000.0 / 33.0)}


def main(argv=None) -> None:
    from mauv.perception import ibvs
    from mauv.perception.rig import load_rig
    from mauv.sim.runner import simulate

    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=16.0)
    ap.add_argument("--settle", type=float, default=8.0)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--random", type=int, default=8, help="random ±10 %% sign draws (seeds 0…N-1)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--fraction", type=float, default=0.1, help="relative calibration error (0.1 = ±10 %%)")
    a = ap.parse_args(argv)
    enable_compilation_cache()
    rig = load_rig("r1_pipe")
    t0 = time.perf_counter()
    from mauv.world.network import load_world

    worst, info = worst_corner(rig, load_world("straight").geometry, a.fraction)
    pct = f"{100 * a.fraction:g}%"
    cases = [(f"nominal/seed{s}", ibvs.CalibrationError(), s) for s in range(a.seeds)]
    cases += [(f"random{pct}/seed{s}", ibvs.random_calibration_error(s, a.fraction), s) for s in range(a.random)]
    cases += [(f"worst{pct}/seed{s}", worst, s) for s in range(a.seeds)]
    cases += [("mount0.5deg/seed0", ibvs.CalibrationError(mount_rotation_deg=(0.0, 0.0, 0.5)), 0),
              ("principal1px/seed0", ibvs.CalibrationError(principal_point_px=(1.0, 0.0)), 0)]
    print(json.dumps({"worst_corner": worst.relative, **info, "search_s": time.perf_counter() - t0}), flush=True)
    run = ibvs.centring_run()
    out = []
    for name, err, seed in cases:
        # the rig's numbers are leaves: a new calibration reuses the compiled scan
        g = ibvs.ibvs_params(rig, run.world.geometry, error=err, nominal_radius_m=0.08, cruise_speed=0.2)
        params = {**run.params, "guidance": replace(g)}
        t1 = time.perf_counter()
        res = simulate(run.system, params, a.duration, jax.random.PRNGKey(seed), log_every=10)
        m = ibvs.evaluate(run, res, settle_from_s=a.settle)
        row = {"case": name, **m, "G": np.round(ibvs.gain_matrix(rig, err), 4).tolist(),
               "calibration": {"relative": err.relative, "mount_rotation_deg": err.mount_rotation_deg,
                               "principal_point_px": err.principal_point_px},
               "wall_s": time.perf_counter() - t1}
        out.append(row)
        print(json.dumps(row), flush=True)
    if a.json:
        with open(a.json, "a") as f:
            for row in out:
                f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
