#!/usr/bin/env python
"""SITL closed-loop speed: real-time factor of one run and of a vmapped batch (issue 5).

The loop is :func:`mauv.sim.sitl.sitl_system` for design ``r1``: plant (RK4, 1 kHz) → consumer
sensor suite (IMU 250 Hz, magnetometer and depth 50 Hz, position fix 10 Hz, ESC telemetry 50 Hz)
→ velocity-aided attitude EKF + velocity estimator (250 Hz) → controller (rate loop 250 Hz,
attitude loop 100 Hz) → plant, flying the ``ramp_step`` set-points, logged every ``--log-every``
base ticks. Timings exclude compilation: each compiled run is called once first, then the best
of ``--repeat`` calls counts.

- ``single_rtf``: simulated seconds per wall-clock second of one run (``simulate``);
- ``batch_rtf``: simulated vehicle-seconds per wall-clock second of a ``--batch``-member
  ``simulate_batch`` (one key and one plant per member, the other blocks' parameters shared).

One JSON line on stdout (with :func:`mauv.bench.machine_info`). Pin to one core for A/B
comparisons on a shared machine: ``taskset -c 1 .venv/bin/python benchmarks/sitl_speed.py``.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

import mauv  # noqa: F401  (float64)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=6.0, help="simulated seconds per run (default 6)")
    ap.add_argument("--batch", type=int, default=16, help="members of the vmapped batch (0: skip; default 16)")
    ap.add_argument("--controller", default="segmented", help="a key of mauv.sim.sitl.CONTROLLERS")
    ap.add_argument("--suite", default="consumer", help="sensor suite preset (default consumer)")
    ap.add_argument("--log-every", type=int, default=10, help="base ticks per logged record (default 10)")
    ap.add_argument("--repeat", type=int, default=3, help="timed calls after the first; best counts")
    ap.add_argument("--no-cache", action="store_true", help="do not use the persistent compilation cache")
    args = ap.parse_args(argv)

    if not args.no_cache:
        from mauv.core.config import enable_compilation_cache

        enable_compilation_cache()
    from mauv.bench import machine_info
    from mauv.control.config import load_controller
    from mauv.sensors.suite import load_suite
    from mauv.sim import sitl
    from mauv.sim.runner import simulate, simulate_batch
    from mauv.vehicle.design import build_params, load_design
    from mauv.vehicle.plant import rest_state

    vp = build_params(load_design("r1"))
    ctrl = load_controller("r1", vp)
    spec = load_suite(args.suite)
    sched, _ = sitl.schedule("ramp_step")
    system, params = sitl.sitl_system(vp, spec, ctrl, args.controller, sched)
    x0 = {"plant": rest_state(vp)}

    def timed(fn):
        start = time.perf_counter()
        out = fn()
        first = time.perf_counter() - start
        best = np.inf
        for _ in range(args.repeat):
            start = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - start)
        return out, first, best

    single = lambda: simulate(system, params, args.duration, jax.random.PRNGKey(0),  # noqa: E731
                              log_every=args.log_every, initial_states=x0)
    result, first, best = timed(single)
    report = {
        "benchmark": "sitl_speed",
        "controller": args.controller,
        "suite": args.suite,
        "blocks": list(system.names),
        "duration_s": args.duration,
        "log_every": args.log_every,
        "single_first_call_s": first,
        "single_s": best,
        "single_rtf": args.duration / best,
        "final_attitude": np.asarray(result.final_states["plant"].attitude).tolist(),
    }
    if args.batch > 0:
        n = args.batch
        stack = lambda tree: jax.tree.map(lambda x: np.broadcast_to(np.asarray(x), (n, *np.shape(x))).copy(), tree)  # noqa: E731
        bparams = dict(params, plant=stack(params["plant"]))
        keys = jax.random.split(jax.random.PRNGKey(0), n)
        shared = [name for name in system.names if name != "plant"]
        batch = lambda: simulate_batch(system, bparams, args.duration, keys, log_every=args.log_every,  # noqa: E731
                                       initial_states={"plant": stack(x0["plant"])}, shared=shared)
        bres, bfirst, bbest = timed(batch)
        report |= {
            "batch": n,
            "batch_first_call_s": bfirst,
            "batch_s": bbest,
            "batch_rtf": n * args.duration / bbest,
            "batch_failed": int(np.sum(bres.status.failed)),
        }
    report["machine"] = machine_info()
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
