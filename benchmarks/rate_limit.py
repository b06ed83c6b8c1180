#!/usr/bin/env python
"""What the attitude loop's yaw-rate limit costs and buys (issue 4: energy against agility).

The attitude controllers (full, segmented, and the model-based law's reference) clip their rate
set-point per axis to ``[attitude] max_rate_deg_s`` of the controller file. A large rest-to-rest
turn runs at that limit for most of its duration, so the limit sets the turn's rate, and with it
the thrust impulse that starts and stops the turn, bought in saturation where the propellers'
shaft power grows like T^{3/2} and the windings' copper loss like I² (the rotational drag itself
is negligible: r1's yaw damping takes 0.04 W at 360 °/s). Lower limits cost settling time and
attitude RMS. This script flies the SITL loop of ``mauv bench control``
(:mod:`mauv.sim.sitl`: calibrated consumer sensors → EKF + velocity estimator → controller →
plant) on the ``ramp_step`` and ``mixed`` scenarios for every yaw limit given, with the roll and
pitch limits as shipped, and reports the benchmark's own metrics (:mod:`mauv.bench.control`,
median of the seeds; settling: worst seed). The PX4-style baseline has no rate limit: it is flown
once as the reference row.

Usage: ``.venv/bin/python benchmarks/rate_limit.py [--yaw 180 240 300 360] [--seeds 3]
[--controllers full segmented model_based model_based_full] [--scenarios ramp_step mixed] [--json]``.
Prints one JSON line per (controller, yaw limit, scenario) with ``--json``, else a Markdown table.
≈ 4 min for the default grid on the idle 2-core VM (239 s on 2026-12-25).
"""

from __future__ import annotations

import argparse
import json
import time

import jax

import mauv  # noqa: F401  (float64)
from mauv.bench import control as bc
from mauv.bench import machine_info
from mauv.sim import sitl

TRACKING = ("full", "segmented", "model_based", "model_based_full")


def fly(system, params, scenario: str, seeds, vp) -> dict:
    """Seed-summarised metrics of one controller on one scenario."""
    from mauv.sim.runner import simulate
    from mauv.vehicle.plant import rest_state

    sched, changes = sitl.schedule(scenario)
    runs = []
    for seed in seeds:
        r = simulate(system, dict(params, guidance=sched), sitl.DURATION_S, jax.random.PRNGKey(seed),
                     log_every=bc.LOG_EVERY, initial_states={"plant": rest_state(vp)})
        m = bc.attitude_metrics(r, sched, changes)
        m.pop("windows")
        runs.append(m)
    return {**bc.summarise_seeds(runs), "per_seed": runs}


def sweep(yaw_limits, controllers, scenarios, seeds, design: str = "r1"):
    from mauv.bench.estimation import calibrated_suite
    from mauv.control.config import load_controller
    from mauv.sensors.suite import load_suite
    from mauv.vehicle.design import build_params, load_design

    bad = [c for c in controllers if c not in TRACKING]
    if bad:
        raise SystemExit(f"rate_limit: controllers {bad}: allowed {', '.join(TRACKING)}")
    if not all(y > 0 for y in yaw_limits):
        raise SystemExit(f"rate_limit: --yaw {yaw_limits}: every limit must be > 0 deg/s")
    vp = build_params(load_design(design))
    shipped = load_controller(design, vp)
    spec = calibrated_suite(load_suite("consumer"))
    rows = []
    system, params = sitl.sitl_system(vp, spec, shipped, "px4")
    for scenario in scenarios:
        rows.append({"controller": "px4", "yaw_limit_deg_s": None, "scenario": scenario,
                     **fly(system, params, scenario, seeds, vp)})
    for name in controllers:
        for yaw in yaw_limits:
            limits = [*shipped.config.attitude.max_rate_deg_s[:2], float(yaw)]
            key, ctrl = bc.table_controller(bc.with_attitude(shipped, max_rate_deg_s=limits), name)
            system, params = sitl.sitl_system(vp, spec, ctrl, key)
            for scenario in scenarios:
                rows.append({"controller": name, "yaw_limit_deg_s": float(yaw), "scenario": scenario,
                             **fly(system, params, scenario, seeds, vp)})
    return rows


def _fmt(x, f="{:.2f}"):
    return "not settled" if x is None else f.format(x)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--yaw", nargs="+", type=float, default=[180.0, 210.0, 240.0, 270.0, 300.0, 360.0],
                    help="yaw rate limits to fly (deg/s)")
    ap.add_argument("--controllers", nargs="+", default=list(TRACKING), help=f"any of {', '.join(TRACKING)}")
    ap.add_argument("--scenarios", nargs="+", default=list(bc.ATTITUDE_SCENARIOS), choices=bc.ATTITUDE_SCENARIOS)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        raise SystemExit(f"rate_limit: --seeds {args.seeds}: give at least 1")
    from mauv.core.config import enable_compilation_cache

    enable_compilation_cache()
    start = time.perf_counter()
    rows = sweep(args.yaw, args.controllers, args.scenarios, tuple(range(args.seeds)))
    if args.json:
        info = {"machine": machine_info(), "wall_s": time.perf_counter() - start}
        for r in rows:
            print(json.dumps({"benchmark": "rate_limit", **r, **info}))
        return rows
    print("| controller | yaw limit (°/s) | scenario | settle (s, worst) | overshoot (%) | attitude RMS (°) "
          "| energy (J) | reversals/s | chatter (max) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        yaw = "—" if r["yaw_limit_deg_s"] is None else f"{r['yaw_limit_deg_s']:.0f}"
        print(f"| {r['controller']} | {yaw} | {r['scenario']} | {_fmt(r['settle_s_worst'])} | "
              f"{r['overshoot_pct']:.2f} | {r['attitude_rms_deg']:.1f} | {r['energy_j']:.1f} | "
              f"{r['reversals_per_s']:.1f} | {r['chatter_events_max']} |")
    return rows


if __name__ == "__main__":
    main()
