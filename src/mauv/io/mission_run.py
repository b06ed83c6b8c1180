"""Run folders of ``mauv mission``: summary.json, the Parquet log and the HTML report.

One mission: ``<out>/<timestamp>-mission-<world>-<target>/`` with ``summary.json`` (the mission
as set up, the Table 3.3 specification sheet measured on the run, the acceptance verdicts, the
contact events), ``log.parquet`` (every logged signal, ``block.signal.component`` columns) and
``report.html`` (self-contained: :func:`mauv.io.mission_report.write_mission_report`).
A batch: ``summary.json`` with every run's metrics and the batch summary (success rate, spread of
every metric).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from mauv import __version__
from mauv.io.run_folder import UNITS, new_run_folder
from mauv.sim.log import write_parquet, write_summary_json


def mission_setup(mission) -> dict:
    """The JSON-able description of a prepared :class:`~mauv.mission.runner.Mission`."""
    route = mission.route
    return {"world": mission.world.name, "world_source": str(mission.world.source), "design": mission.design_name,
            "start": mission.start, "target": mission.target, "controller": mission.controller,
            "route_out": list(route.nodes_out), "route_back": list(route.nodes_back),
            "route_length_m": mission.route_length_m, "simulated_duration_s": mission.duration_s,
            "suite": str(mission.suite.source), **mission.options}


def _event_dict(event) -> dict:
    return dataclasses.asdict(event) if dataclasses.is_dataclass(event) else dict(event)


def write_mission_run(mission, run, out: Path, *, seed: int, diverged: str | None = None) -> Path:
    """Write the run folder of one mission and return its path."""
    from mauv.io.mission_report import write_mission_report
    from mauv.mission.metrics import acceptance

    folder = new_run_folder(out, f"mission-{mission.world.name}-{mission.target}")
    units = {k: v for k, v in UNITS.items() if k in run.result.signals}
    write_parquet(run.result, folder / "log.parquet", units=units,
                  metadata={"command": "mission", "world": mission.world.name, "design": mission.design_name,
                            "target": mission.target, "seed": seed})
    verdict = acceptance(run.metrics) if diverged is None else None
    title = (f"mauv mission — {mission.world.name}: {mission.start} → {mission.target} → {mission.start}, "
             f"{mission.design_name}, seed {seed}")
    write_mission_report(folder / "report.html", network=mission.world, result_signals=run.signals, time=run.time,
                         metrics=run.metrics, events=run.events, route=mission.route, title=title)
    write_summary_json(folder / "summary.json", {
        "mauv_version": __version__, "command": "mission", "seed": seed, "setup": mission_setup(mission),
        "diverged": diverged, "metrics": run.metrics, "acceptance": verdict,
        "contact_events": [_event_dict(e) for e in run.events], "log": "log.parquet", "report": "report.html"})
    return folder


def write_batch_run(mission, batch: dict, out: Path) -> Path:
    """Write the run folder of a mission batch (summary.json only) and return its path."""
    folder = new_run_folder(out, f"mission-batch-{mission.world.name}-{mission.target}")
    write_summary_json(folder / "summary.json", {
        "mauv_version": __version__, "command": "mission --batch", "setup": mission_setup(mission), **batch})
    return folder
