"""``mauv bench mission``: the default pipe-network mission, its acceptance figures and its speed.

1. **Single mission** (issue 5 acceptance): the default world's mission (``lab``: base → target →
   base) with design r1, seed 0. Reported: the Table 3.3 metrics of the run, the acceptance
   verdicts of :data:`mauv.mission.metrics.ACCEPTANCE` (zero wall contacts, radial tracking error
   RMS ≤ 5 mm and max ≤ 15 mm, attitude RMS ≤ 2° per axis, target reached and returned).
2. **Speed**: the real-time factor of the whole closed loop (plant with world forces, sensors,
   estimators, guidance, control) — simulated seconds per wall second of a second run with a new
   seed (the compiled scan is reused, so compilation is not counted; it is reported separately).
   The runs end early, :data:`~mauv.mission.runner.HOLD_AFTER_DONE_S` after the mission
   (``simulated_s``; ``scan_s`` is the longest they could have lasted).
   The benchmark runs in this process as the machine gives it; on a 2-core VM with other work the
   figure is a lower bound.
3. **Batch** (``batch`` > 0): that many missions in one ``vmap`` with different seeds and ±10 %
   damping / added-mass errors in the plant: success rate, no-contact rate, spread of every metric,
   and the wall time of the batch.
4. **Localisation** (``localisation``, default "in-pipe": the 3 mm / 25 Hz position fix): with
   "perception" (the structured-light fix, issue 6) the same seed is also flown with the in-pipe
   fix, and the ratio of the radial tracking RMS to it is reported (issue 6: ≤ 1.5).
"""

from __future__ import annotations

import time

import numpy as np

from mauv.bench import machine_info


def mission_benchmark(world: str = "lab", design: str = "r1", *, seed: int = 0, batch: int = 0, spread: float = 0.1,
                      controller: str = "segmented", localisation: str = "in-pipe") -> dict:
    """Run the benchmark (module docstring); returns a JSON-able dict."""
    from mauv.mission.metrics import acceptance
    from mauv.mission.runner import prepare_mission, run_mission, run_mission_batch

    if batch < 0 or not 0.0 <= spread < 1.0:
        raise ValueError(f"batch = {batch} (allowed ≥ 0), spread = {spread} (allowed 0 ≤ spread < 1)")
    t0 = time.perf_counter()
    mission = prepare_mission(world, design, controller=controller, localisation=localisation)
    prepare_s = time.perf_counter() - t0
    first = run_mission(mission, seed=seed)
    second = run_mission(mission, seed=seed + 1)
    out = {
        "benchmark": "mission", "machine": machine_info(), "date": time.strftime("%Y-%m-%d"),
        "world": world, "design": design, "controller": controller, "localisation": localisation,
        "target": mission.target,
        "route_length_m": mission.route_length_m, "scan_s": mission.duration_s,
        "simulated_s": second.metrics["simulated_s"], "prepare_s": prepare_s,
        "first_run_wall_s": first.wall_s,
        "compile_s_estimate": max(0.0, first.wall_s - second.wall_s * first.metrics["simulated_s"]
                                  / second.metrics["simulated_s"]),
        "real_time_factor": second.metrics["simulated_s"] / second.wall_s,
        "metrics": first.metrics, "acceptance": acceptance(first.metrics),
        "metrics_seed_plus_1": second.metrics, "acceptance_seed_plus_1": acceptance(second.metrics),
    }
    if localisation != "in-pipe":
        reference = run_mission(prepare_mission(world, design, controller=controller), seed=seed)
        rms, ref = first.metrics["radial_error_rms_mm"], reference.metrics["radial_error_rms_mm"]
        out["in_pipe_metrics"] = reference.metrics
        out["radial_rms_ratio_to_in_pipe"] = rms / ref if ref > 0 else None
    if batch:
        b = run_mission_batch(mission, batch, seed=seed, spread=spread)
        s = b["summary"]
        out["batch"] = {"n": batch, "spread": spread, "wall_s": b["wall_s"],
                        "success_rate": s["success_rate"], "no_contact_rate": s["no_contact_rate"],
                        "simulated_s_per_run": b["simulated_s_per_run"],
                        "real_time_factor_batch": batch * b["simulated_s_per_run"] / b["wall_s"],
                        "metrics": s["metrics"], "diverged": int(np.sum([r.get("diverged", False) for r in b["runs"]]))}
    return out
