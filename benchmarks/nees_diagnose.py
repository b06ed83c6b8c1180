"""Hybrid-EKF consistency diagnostics: per-component z² and NEES over a vmapped Monte-Carlo batch.

Runs :func:`mauv.estimation.online.run_batch` (R1, consumer suite with its position fixes, Φ =
d_quad_u, kt_quad_fwd, initial estimates drawn from the prior) and reports, after ``--after`` s:

* the per-component mean z² = ε_i²/P_ii over members and samples (1 when consistent; > 1
  over-confident, < 1 over-conservative), for every NEES component (position, attitude, velocity,
  rotor speeds, Φ);
* the batch-average NEES (full, dof 12 + n + k, and Φ only, dof k) against the two-sided 95 %
  χ² band χ²_{B·dof}(0.025, 0.975)/B: mean and the fractions inside/below/above;
* the mean NIS per sensor (dof 6, 3, 1, 3, n);
* the final Φ relative errors and z.

``--tuning '{"accel_extra_std": 0.01}'`` overrides :class:`~mauv.estimation.online.Tuning` fields;
``--json PATH`` appends the result as one JSON line. Several batches (``--seeds 100 101 …``) are
pooled, as docs/hybrid_ekf.md does for the 50-run check on the shared machine.

Usage: .venv/bin/python benchmarks/nees_diagnose.py --members 8 --duration 60 --seeds 1
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=8)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--after", type=float, default=5.0)
    ap.add_argument("--tuning", default="{}", help="JSON object of Tuning overrides")
    ap.add_argument("--disturbance", choices=("matched", "none"), default="matched",
                    help="truth process noise: the filter's own PSDs (default) or none (build_setup)")
    ap.add_argument("--label", default="")
    ap.add_argument("--json", default=None, help="append the result as a JSON line to this file")
    ap.add_argument("--npz", default=None, help="save time, errors, σ and NEES of every member here")
    ap.add_argument("--pool", nargs="*", default=[], help="pool these --npz files instead of simulating")
    ap.add_argument("--windows", type=float, nargs="*", default=[5, 10, 20, 30, 40, 50, 60],
                    help="window edges (s) for the time-resolved z² of the attitude")
    args = ap.parse_args()

    from scipy.stats import chi2

    from mauv.core.config import enable_compilation_cache
    from mauv.estimation.online import NIS_LABELS, Tuning, build_setup, run_batch
    from mauv.sensors.suite import load_suite
    from mauv.vehicle.design import build_params, load_design

    enable_compilation_cache()
    tuning = dataclasses.replace(Tuning(), **json.loads(args.tuning))
    vp = build_params(load_design("r1"))
    suite = load_suite("consumer")
    names = ("d_quad_u", "kt_quad_fwd")
    setup = build_setup(vp, suite, names, duration_s=args.duration, tuning=tuning, disturbance=args.disturbance)
    filt = setup.filt
    labels = [filt.error_names[i] for i in filt.truth_indices]

    from mauv.estimation.parameters import IMU_ERROR_SLICE, OFF_DIAGONAL

    def imu_truth(final):
        """[b_g, b_a, s_a, s_g, m_g, m_a] of the sensor block's own draw (members, 24) at the end."""
        out = []
        for tri in (final.gyro, final.accel):
            c = np.asarray(tri.matrix)
            scale = np.diagonal(c, axis1=-2, axis2=-1) - 1.0
            cross = c[:, OFF_DIAGONAL[0], OFF_DIAGONAL[1]] / (1.0 + scale[:, OFF_DIAGONAL[0]])
            out.append((np.asarray(tri.bias), scale, cross))
        (bg, sg, mg), (ba, sa, ma) = out
        return np.concatenate([bg, ba, sa, sg, mg, ma], axis=1)

    imu_z2 = []
    errs, stds, nees, nees_p, nis, par = [], [], [], [], [], []
    wall = 0.0
    failed = 0
    for path in args.pool:  # earlier batches saved with --npz: pool them, simulate nothing
        d = np.load(path)
        t = d["time"]
        errs.append(d["error"]); stds.append(d["std"]); nees.append(d["nees"]); nees_p.append(d["nees_params"])
        k = len(names)  # final Φ from the logged error (ε = Φ_true − Φ̂) and σ
        par.append((setup.phi_true - d["error"][:, -1, -k:], d["std"][:, -1, -k:]))
        if "nis" in d:  # files written before these were saved lack them
            nis.append(d["nis"]); imu_z2.append(d["imu_z2"])
    for seed in ([] if args.pool else args.seeds):
        t0 = time.perf_counter()
        batch = run_batch(setup, args.duration, args.members, seed=seed, log_rate_hz=10.0)
        wall += time.perf_counter() - t0
        ok = ~batch.status.failed
        failed += int((~ok).sum())
        t = batch.time
        errs.append(batch.signals["monitor.error"][ok])
        stds.append(batch.signals["estimator.std"][ok][..., filt.truth_indices])
        nees.append(batch.signals["monitor.nees"][ok])
        nees_p.append(batch.signals["monitor.nees_params"][ok])
        nis.append(batch.signals["estimator.nis_mean"][ok][:, -1])
        par.append((batch.signals["estimator.params"][ok][:, -1], batch.signals["estimator.params_std"][ok][:, -1]))
        est_final = batch.final_states["estimator"]
        x_imu = np.asarray(est_final.x)[:, 13 : 13 + 24]
        p_imu = np.diagonal(np.asarray(est_final.p), axis1=1, axis2=2)[:, IMU_ERROR_SLICE]
        imu_z2.append(((x_imu - imu_truth(batch.final_states["imu"])) ** 2 / p_imu)[ok])
    err, std = np.concatenate(errs), np.concatenate(stds)
    nees, nees_p, nis = np.concatenate(nees), np.concatenate(nees_p), np.concatenate(nis)
    est = np.concatenate([p[0] for p in par])
    est_std = np.concatenate([p[1] for p in par])
    members = err.shape[0]
    keep = t >= args.after
    z2 = (err / std) ** 2
    z2_mean = z2[:, keep].mean(axis=(0, 1))

    def band(series, dof):
        lo, hi = chi2.ppf([0.025, 0.975], members * dof) / members
        v = series.mean(0)[keep]
        return {"dof": dof, "lower_95": float(lo), "upper_95": float(hi), "mean": float(v.mean()),
                "inside": float(((v >= lo) & (v <= hi)).mean()), "below": float((v < lo).mean()),
                "above": float((v > hi).mean())}

    full = band(nees, len(labels))
    phi = band(nees_p, len(names))
    rel = est / setup.phi_true - 1.0
    z_final = (est - setup.phi_true) / est_std
    edges = [e for e in args.windows if e <= args.duration]
    windows = {}
    for lo_t, hi_t in zip(edges[:-1], edges[1:]):
        sel = (t >= lo_t) & (t < hi_t)
        windows[f"{lo_t:g}-{hi_t:g}"] = {labels[i]: float(z2[:, sel, i].mean()) for i in range(3, 6)}
    imu_z2_members = np.concatenate(imu_z2)
    imu_z2 = imu_z2_members.mean(0)  # (only the members whose files carry them when pooling)
    imu_names = filt.error_names[IMU_ERROR_SLICE]
    out = {
        "z2_imu_final": dict(zip(imu_names, map(float, imu_z2))),
        "benchmark": "estimation-nees-diagnose", "date": time.strftime("%Y-%m-%d"), "host": platform.node(),
        "label": args.label, "machine": "2-core VM, shared", "members": members, "failed": failed,
        "duration_s": args.duration, "seeds": args.seeds, "pooled": args.pool, "after_s": args.after,
        "tuning": dataclasses.asdict(tuning), "disturbance": args.disturbance, "wall_s": wall,
        "z2_mean": dict(zip(labels, map(float, z2_mean))),
        "z2_attitude_windows": windows,
        "nees_full": full, "nees_params": phi,
        "nis_mean": dict(zip(NIS_LABELS, map(float, nis.mean(0)))),
        "final_rel_error_mean": dict(zip(names, map(float, rel.mean(0)))),
        "final_rel_error_rms": dict(zip(names, map(float, np.sqrt((rel**2).mean(0))))),
        "final_z_mean": dict(zip(names, map(float, z_final.mean(0)))),
        "final_z_rms": dict(zip(names, map(float, np.sqrt((z_final**2).mean(0))))),
    }
    print(f"{args.label}: {members} members × {args.duration:g} s, seeds {args.seeds}, wall {wall:.0f} s, failed {failed}")
    print("z² mean after", args.after, "s:")
    print("  " + "  ".join(f"{k}={v:.2f}" for k, v in out["z2_mean"].items()))
    print("  attitude z² by window:", {k: {kk[:5]: round(vv, 2) for kk, vv in v.items()} for k, v in windows.items()})
    print("  IMU states z² at the end:", " ".join(f"{k}={v:.2f}" for k, v in out["z2_imu_final"].items()))
    for name, b in (("full", full), ("phi", phi)):
        print(f"  NEES {name}: mean {b['mean']:.2f} band [{b['lower_95']:.2f}, {b['upper_95']:.2f}] "
              f"inside {b['inside']:.2f} below {b['below']:.2f} above {b['above']:.2f}")
    print("  NIS:", {k: round(v, 2) for k, v in out["nis_mean"].items()})
    print("  final rel err mean", out["final_rel_error_mean"], "rms", out["final_rel_error_rms"])
    print("  final z mean", out["final_z_mean"], "rms", out["final_z_rms"])
    if args.npz:
        np.savez_compressed(args.npz, time=t, error=err, std=std, nees=nees, nees_params=nees_p, labels=labels,
                            nis=nis, est=est, est_std=est_std, imu_z2=imu_z2_members)
    if args.json:
        with open(args.json, "a") as fh:
            fh.write(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
