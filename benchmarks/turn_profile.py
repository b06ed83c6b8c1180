#!/usr/bin/env python
"""The guidance's set-point trajectories on the lab mission: turn-in-place profile and roll spread.

Usage: .venv/bin/python benchmarks/turn_profile.py [--members 8] [--duration S] VARIANT ...

VARIANT is ``old`` (the set-point stepped to the next heading at a turn in place — a profile of
3600 °/s and 10⁶ °/s² — and a vertical pipe's roll axis taken at once, ``roll_axes`` without
progress, and the surge loop closed while turning: the guidance before 2026-12-24) or
``RATE,ACCEL[,HOLD]`` (°/s, °/s²: the turn profile's limits, with the roll spread over the
vertical run; HOLD 1 (default, as shipped) or 0: the surge loop's feedback held while turning,
``turn_surge_hold``). Every variant flies the same
``--members`` plants (±10 % damping and added mass, `perturbed_plant_params`) with the same
sensor-noise keys (common random numbers), all variants in ONE vmapped batch: the guidance's
parameters are per member. ``--duration`` (s, default the mission's scan length) cuts the run
short, e.g. 160 s ends after the turn at the target. Per variant one JSON line: per member the
mission metrics (radial RMS / max, attitude RMS per axis, contacts; over what was flown), the
radial maximum in the 35 s after the target's turn began (which includes the next bend), the
hull's true speed across the exit heading at the turn's release and the radial maximum in the
3 s after it (still in the chamber: what the turn itself leaves); and their medians.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import mauv  # noqa: F401  (float64, one CPU device per core)
from mauv.bench import machine_info
from mauv.core import quaternion as quat
from mauv.core.pytree import replace
from mauv.mission import runner
from mauv.mission.reference import roll_axes

KEYS = ("radial_error_rms_mm", "radial_error_max_mm", "radial_path_error_rms_mm", "radial_path_error_max_mm",
        "attitude_roll_error_rms_deg", "attitude_pitch_error_rms_deg",
        "attitude_yaw_error_rms_deg", "contact_count")


def variant_params(guidance, spec: str):
    """The mission's guidance parameters for one VARIANT (module docstring)."""
    if spec == "old":
        ref = guidance.reference
        heading = np.asarray(ref.tangent) * np.asarray(ref.heading_sign)[:, None]
        return replace(guidance, turn_rate=np.asarray(np.radians(3600.0)), turn_accel=np.asarray(np.radians(1e6)),
                       turn_surge_hold=np.asarray(0.0),
                       reference=replace(ref, roll_axis=roll_axes(heading, np.asarray(ref.leg))))
    rate, accel, *hold = (float(x) for x in spec.split(","))
    if len(hold) > 1 or (hold and hold[0] not in (0.0, 1.0)):
        raise SystemExit(f"turn_profile: variant {spec!r}: HOLD must be 0 or 1 (RATE,ACCEL[,HOLD])")
    return replace(guidance, turn_rate=np.asarray(np.radians(rate)), turn_accel=np.asarray(np.radians(accel)),
                   turn_surge_hold=np.asarray(hold[0] if hold else 1.0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", nargs="+")
    ap.add_argument("--members", type=int, default=8)
    ap.add_argument("--duration", type=float, default=None)
    args = ap.parse_args()
    mission = runner.prepare_mission("lab")
    per, variants = args.members, args.variants
    duration = mission.duration_s if args.duration is None else args.duration
    guidance = [variant_params(mission.params["guidance"], v) for v in variants]
    result = runner.fly_variants(mission, per, "guidance", guidance, duration=duration)
    for v, spec in enumerate(variants):
        rows = []
        for j in range(per):
            run = runner.evaluate_run(mission, result.member(v * per + j), 0.0)
            t = np.asarray(run.time)
            turning = np.asarray(run.signals["guidance.turning"]) > 0.5
            radial = np.asarray(run.signals["plant.radial_offset"]) * 1e3
            row = {k: run.metrics[k] for k in KEYS}
            if turning.any():
                i0 = int(np.argmax(turning))
                t0 = t[i0]
                row["radial_max_after_turn_mm"] = float(np.max(radial[(t >= t0) & (t < t0 + 35.0)]))
                i1 = i0 + int(np.argmax(~turning[i0:]))  # the release
                # the hull's sideslip as it leaves the turn: its true velocity across the exit heading
                q = np.array(run.signals["plant.attitude"][i1])
                v_ned = np.asarray(quat.rotate(q, np.array(run.signals["plant.velocity"][i1, :3])))
                tan = np.asarray(run.signals["guidance.reference_tangent"][i1])
                tan = tan / np.linalg.norm(tan)
                row["lateral_speed_at_release_mm_s"] = float(np.linalg.norm(v_ned - (v_ned @ tan) * tan) * 1e3)
                row["radial_max_3s_after_release_mm"] = float(np.max(radial[(t >= t[i1]) & (t < t[i1] + 3.0)]))
            rows.append(row)
        medians = {k: float(np.median([r[k] for r in rows if k in r])) for k in rows[0]}
        print(json.dumps({"benchmark": "turn_profile", "variant": spec, "members": per, "duration_s": duration,
                          "runs": rows, "median": medians, "machine": machine_info()}), flush=True)


if __name__ == "__main__":
    main()
