#!/usr/bin/env python
"""The rotors' reversal band on the lab mission, with common random numbers.

Usage: .venv/bin/python benchmarks/reversal_band.py [--members 8] [--duration S] BAND ...

BAND is the spin-direction hysteresis of :func:`mauv.control.rate.reversal_hysteresis` in N
(the controller file's ``rate.reversal_band_n``; r1 ships 0.1). Every band flies the same
``--members`` plants (±10 % damping and added mass, ``perturbed_plant_params``) with the same
sensor-noise keys, all bands in ONE vmapped batch (the rate block's parameters are per member);
``--duration`` (s, default the mission's scan length) cuts the run short.
Per band one JSON line: per member the mission metrics below and the throttle reversals per second
(sign changes of each rotor's logged throttle beyond ±0.02, summed over the rotors: the 50 Hz log,
so a lower bound on the 250 Hz commands), and their medians.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import mauv  # noqa: F401  (float64, one CPU device per core)
from mauv.bench import machine_info
from mauv.core.pytree import replace
from mauv.mission import runner

KEYS = ("contact_count", "radial_error_rms_mm", "radial_error_max_mm", "radial_path_error_rms_mm",
        "attitude_roll_error_rms_deg", "attitude_pitch_error_rms_deg", "attitude_yaw_error_rms_deg", "energy_used_j")
#: |throttle| a reversal must cross on each side (the control bench's REVERSAL_DEADBAND).
DEADBAND = 0.02


def reversals(throttle) -> int:
    """Sign changes beyond ±DEADBAND, summed over the rotors (columns)."""
    total = 0
    for column in np.asarray(throttle).T:
        sign = np.where(column >= DEADBAND, 1, np.where(column <= -DEADBAND, -1, 0))
        sign = sign[sign != 0]
        total += int(np.count_nonzero(sign[1:] != sign[:-1]))
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bands", nargs="+", type=float)
    ap.add_argument("--members", type=int, default=8)
    ap.add_argument("--duration", type=float, default=None)
    args = ap.parse_args()
    mission = runner.prepare_mission("lab")
    per, bands = args.members, args.bands
    rate = [replace(mission.params["rate"], reversal_band=np.asarray(b)) for b in bands]
    result = runner.fly_variants(mission, per, "rate", rate, duration=args.duration)
    for v, band in enumerate(bands):
        rows = []
        for j in range(per):
            run = runner.evaluate_run(mission, result.member(v * per + j), 0.0)
            row = {k: run.metrics[k] for k in KEYS}
            row["reversals_per_s"] = reversals(run.signals["plant.throttle"]) / run.metrics["mission_time_s"]
            rows.append(row)
        medians = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
        print(json.dumps({"benchmark": "reversal_band", "band_n": band, "members": per, "runs": rows,
                          "median": medians, "machine": machine_info()}), flush=True)


if __name__ == "__main__":
    main()
