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
            "route_length_m": mission.route_length_m, "scan_duration_s": mission.duration_s,
            "suite": str(mission.suite.source), **mission.options}


def _event_dict(event) -> dict:
    return dataclasses.asdict(event) if dataclasses.is_dataclass(event) else dict(event)


CAMERA_RIG = "r1_pipe"
"""The rig whose camera frames the mission report shows."""


def write_mission_run(mission, run, out: Path, *, seed: int, diverged: str | None = None,
                      camera_every_s: float = 0.0) -> Path:
    """Write the run folder of one mission and return its path. ``camera_every_s`` > 0 also renders
    the :data:`CAMERA_RIG` camera's frames at the logged true poses every that many seconds
    (``frames/t<time>.png`` and ``frames/t<time>-overlay.png``; shown in the report)."""
    from mauv.io.mission_report import write_mission_report
    from mauv.mission.metrics import acceptance

    folder = new_run_folder(out, f"mission-{mission.world.name}-{mission.target}")
    frames = []
    if camera_every_s > 0:
        from mauv.io.perceive_run import frames_along
        from mauv.perception.rig import load_rig

        sig = run.signals
        frames = frames_along(mission.world, load_rig(CAMERA_RIG), run.time, sig["plant.position"],
                              sig["plant.attitude"], camera_every_s, seed=seed)
        (folder / "frames").mkdir()
        for f in frames:
            (folder / "frames" / f"t{f['t']:07.1f}.png").write_bytes(f["frame_png"])
            (folder / "frames" / f"t{f['t']:07.1f}-overlay.png").write_bytes(f["png"])
    units = {k: v for k, v in UNITS.items() if k in run.result.signals}
    write_parquet(run.result, folder / "log.parquet", units=units,
                  metadata={"command": "mission", "world": mission.world.name, "design": mission.design_name,
                            "target": mission.target, "seed": seed})
    verdict = acceptance(run.metrics) if diverged is None else None
    title = (f"mauv mission — {mission.world.name}: {mission.start} → {mission.target} → {mission.start}, "
             f"{mission.design_name}, seed {seed}")
    write_mission_report(folder / "report.html", network=mission.world, result_signals=run.signals, time=run.time,
                         metrics=run.metrics, events=run.events, route=mission.route, title=title,
                         camera_frames=frames, camera_rig=CAMERA_RIG)
    write_summary_json(folder / "summary.json", {
        "mauv_version": __version__, "command": "mission", "seed": seed, "setup": mission_setup(mission),
        "diverged": diverged, "metrics": run.metrics, "acceptance": verdict,
        "contact_events": [_event_dict(e) for e in run.events], "log": "log.parquet", "report": "report.html",
        "camera_frames": [{"t_s": f["t"], **f["summary"]} for f in frames]})
    return folder


def write_batch_run(mission, batch: dict, out: Path) -> Path:
    """Write the run folder of a mission batch (summary.json only) and return its path."""
    folder = new_run_folder(out, f"mission-batch-{mission.world.name}-{mission.target}")
    write_summary_json(folder / "summary.json", {
        "mauv_version": __version__, "command": "mission --batch", "setup": mission_setup(mission), **batch})
    return folder
