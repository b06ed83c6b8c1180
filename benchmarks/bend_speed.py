#!/usr/bin/env python
"""The lab mission's bend speed: the reference's lateral-acceleration rule, v ≤ √(a_lat R) in bends.

Usage: .venv/bin/python benchmarks/bend_speed.py [--members 8] A_LAT ...

Every A_LAT (m/s²; the mission ships ``REFERENCE_TUNING["lateral_accel"]``) builds its own
reference, so its own guidance parameters; all variants fly the same ``--members`` plants (±10 %
damping and added mass) with the same sensor-noise keys (common random numbers) in ONE vmapped
batch, for the longest variant's scan length. Per variant one JSON line: per member the mission
metrics below, and their medians (docs/mission.md, "Bend speed").
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

import mauv  # noqa: F401  (float64, one CPU device per core)
from mauv.bench import machine_info
from mauv.mission import runner

KEYS = ("contact_count", "radial_error_rms_mm", "radial_error_max_mm", "radial_path_error_rms_mm",
        "attitude_roll_error_rms_deg", "attitude_pitch_error_rms_deg", "attitude_yaw_error_rms_deg",
        "energy_used_j", "mission_time_s", "success")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("lateral_accel", nargs="+", type=float)
    ap.add_argument("--members", type=int, default=8)
    args = ap.parse_args()
    bad = [a for a in args.lateral_accel if not (math.isfinite(a) and a > 0)]
    if bad or args.members < 1:
        raise SystemExit(f"bend_speed: A_LAT must be positive m/s² (got {bad}) and --members ≥ 1 (got {args.members})")
    missions = [runner.prepare_mission("lab", reference_options={"lateral_accel": a}) for a in args.lateral_accel]
    longest = max(missions, key=lambda m: m.duration_s)
    per = args.members
    result = runner.fly_variants(longest, per, "guidance", [m.params["guidance"] for m in missions])
    for v, (a_lat, mission) in enumerate(zip(args.lateral_accel, missions)):
        rows = [{k: runner.evaluate_run(mission, result.member(v * per + j), 0.0).metrics[k] for k in KEYS}
                for j in range(per)]
        medians = {k: float(np.median([float(r[k]) for r in rows])) for k in KEYS}
        print(json.dumps({"benchmark": "bend_speed", "lateral_accel_m_s2": a_lat, "members": per,
                          "duration_s": longest.duration_s, "runs": rows, "median": medians,
                          "machine": machine_info()}, default=float), flush=True)


if __name__ == "__main__":
    main()
