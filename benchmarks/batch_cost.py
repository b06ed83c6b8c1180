#!/usr/bin/env python
"""Where a vmapped mission batch spends its time: µs per vehicle-tick, whole loop or block by block.

Usage: .venv/bin/python benchmarks/batch_cost.py [--members 32] [--duration 20] [MODE ...]

MODE is ``full`` (the mission loop as `mauv mission --batch` flies it), ``plant`` (every block but
the plant slowed to 1 Hz: the plant and the runner), ``keep:a,b`` (the plant and blocks a, b at
their rates, every other block at 1 Hz) or ``slow:a,b`` (blocks a, b at 1 Hz). A block's cost is
the difference between two modes; the slowed blocks still run once a second, and slowing a block
regroups the runner's runs of equal-rate blocks, so differences below ≈ 1 µs mean little. Each
mode flies the first ``--duration`` s of the default lab mission with ``--members`` members
(`run_mission_batch`: seeds, ±10 % plant spread), compiled once, then timed on a second batch.
One JSON line per mode. Pin with ``taskset -c 1`` (one core, one CPU device) for block costs;
unpinned the batch is split over the cores (docs/architecture.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import mauv  # noqa: F401  (float64, one CPU device per core)
from mauv.bench import machine_info
from mauv.mission import runner
from mauv.sim.system import System


def _system(system: System, mode: str) -> System:
    names = {b.name for b in system.blocks}
    if mode == "full":
        slow = set()
    elif mode == "plant":
        slow = names - {"plant"}
    elif mode.startswith("keep:"):
        slow = names - {"plant", *mode[5:].split(",")}
    elif mode.startswith("slow:"):
        slow = set(mode[5:].split(","))
    else:
        raise SystemExit(f"unknown mode {mode!r} (full, plant, keep:a,b, slow:a,b)")
    unknown = slow - names
    if unknown:
        raise SystemExit(f"unknown blocks {sorted(unknown)} (blocks: {', '.join(sorted(names))})")
    blocks = [dataclasses.replace(b, rate_hz=1.0) if b.name in slow else b for b in system.blocks]
    return System(blocks, system.connections, system.base_dt)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("modes", nargs="*", default=["full"])
    ap.add_argument("--members", type=int, default=32)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated s (a multiple of the 20 ms log period)")
    args = ap.parse_args(argv)
    mission = runner.prepare_mission()
    for mode in args.modes:
        m = dataclasses.replace(mission, duration_s=args.duration, system=_system(mission.system, mode))
        runner.run_mission_batch(m, args.members, seed=0)  # compiles
        start = time.perf_counter()
        b = runner.run_mission_batch(m, args.members, seed=100)
        total = time.perf_counter() - start
        ticks = args.members * args.duration / mission.system.base_dt
        print(json.dumps({"benchmark": "batch_cost", "mode": mode, "members": args.members,
                          "duration_s": args.duration, "batch_wall_s": b["wall_s"], "with_metrics_s": total,
                          "vehicle_s_per_s": args.members * args.duration / b["wall_s"],
                          "us_per_vehicle_tick": b["wall_s"] / ticks * 1e6, "machine": machine_info()}), flush=True)


if __name__ == "__main__":
    main()
