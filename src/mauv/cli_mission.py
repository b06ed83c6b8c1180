"""``mauv mission``: fly a pipe-network mission to a target and back (the main job).

Everything that can be wrong with the input (world file, design, target, vehicle too big for a
pipe) is reported before any simulation starts (exit code 2); a diverged run exits 3 with its log
written so far.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from mauv.cli_common import console, err, fail
from mauv.core.config import enable_compilation_cache
from mauv.io.config import ConfigError


def _progress() -> Progress:
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f} %"),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=True)


def mission(
    world: Annotated[str, typer.Option(help="Shipped world (lab, straight, channel) or a world .toml file.")] = "lab",
    design: Annotated[str, typer.Option(help="Design name or .toml file.")] = "r1",
    target: Annotated[Optional[str], typer.Option(help="Target node (default: the target named in the world file).")] = None,
    start: Annotated[Optional[str], typer.Option(help="Launch/recovery node, an open end (default: the start named in the world file).")] = None,
    controller: Annotated[str, typer.Option(help="Attitude controller: segmented, full, model_based or px4.")] = "segmented",
    suite: Annotated[str, typer.Option(help="Sensor suite preset or .toml file.")] = "consumer",
    imu_calibrated: Annotated[bool, typer.Option("--imu-calibrated/--imu-as-shipped", help="Fly the calibrated IMU (default) or the datasheet's turn-on errors.")] = True,
    localisation: Annotated[str, typer.Option("--localisation", "--localization", help="'in-pipe' (3 mm, 25 Hz fix standing in for the structured-light pose), 'perception' (the structured-light fix of the r1_pipe camera at 30 Hz: radial position from the light rings in straight pipes and bends, along the pipe from odometry, landmarks where straights end and the cone–torus pose in bends) or 'suite' (the suite's position sensor).")] = "in-pipe",
    material: Annotated[str, typer.Option(help="Hull contact material: pla (bare shell) or urethane (sleeve).")] = "pla",
    flow: Annotated[bool, typer.Option("--flow/--no-flow", help="Apply the world's bulk water flow.")] = True,
    cruise_speed: Annotated[float, typer.Option(min=0.05, max=1.5, help="Cruise speed in straights, m/s.")] = 0.3,
    seed: Annotated[int, typer.Option(help="PRNG seed (sensor noise; same seed, bit-identical run).")] = 0,
    batch: Annotated[int, typer.Option(min=0, help="Fly this many missions in one vmapped batch (different seeds, ±spread parameter errors).")] = 0,
    spread: Annotated[float, typer.Option(min=0.0, max=0.5, help="Batch: plant damping and added mass scaled by U(1 ± spread) per axis.")] = 0.1,
    camera_every: Annotated[float, typer.Option(min=0.0, help="Render the r1_pipe camera's frames at the true poses every this many seconds for the report (0: none).")] = 20.0,
    out: Annotated[Path, typer.Option(help="Folder under which the run folder is created.")] = Path("runs"),
) -> None:
    """Fly the vehicle from its launch point to a target node and back, through the pipe network,
    in the software-in-the-loop simulation (noisy sensors → estimators → guidance → control →
    plant with wall contact and in-pipe hydrodynamics). Writes summary.json, log.parquet and a
    self-contained report.html (3D network and path, clearance, tracking errors, attitude,
    thrusters, battery, contact events, the thesis Table 3.3 specification sheet)."""
    from mauv.io.mission_run import write_batch_run, write_mission_run
    from mauv.mission.planner import MissionPlanningError
    from mauv.mission.runner import prepare_mission, run_mission, run_mission_batch
    from mauv.sim.runner import SimulationDiverged

    enable_compilation_cache()
    try:
        m = prepare_mission(world, design, target, start=start, suite=suite, imu_calibrated=imu_calibrated,
                            controller=controller, material=material, flow=flow, cruise_speed=cruise_speed,
                            localisation=localisation)
    except (ConfigError, MissionPlanningError, ValueError) as exc:
        fail(str(exc))
    console.print(f"[bold]mauv mission[/] {m.world.name}: {m.start} → {m.target} → {m.start} "
                  f"({m.route_length_m:.1f} m via {', '.join(m.route.nodes_out[1:-1]) or 'no nodes'}), design "
                  f"{m.design_name}, {m.controller} control, at most {m.duration_s:.0f} s simulated")
    start_wall = time.perf_counter()
    if batch:
        with _progress() as bar:
            task = bar.add_task(f"{batch} missions (vmapped)", total=m.duration_s)
            result = run_mission_batch(m, batch, seed=seed, spread=spread,
                                       progress=lambda t_s: bar.update(task, completed=t_s))
            done_s = result["simulated_s_per_run"]
            bar.update(task, total=done_s, completed=done_s)  # the batch ended once every mission was done
        folder = write_batch_run(m, result, out)
        s = result["summary"]
        table = Table(title=f"{batch} missions, ±{spread:.0%} damping/added mass — {folder}")
        table.add_column("metric")
        for col in ("min", "median", "p95", "max"):
            table.add_column(col, justify="right")
        for key in ("mission_time_s", "radial_error_rms_mm", "radial_error_max_mm", "attitude_error_angle_rms_deg",
                    "contact_count", "min_wall_clearance_mm", "energy_used_j"):
            st = s.get("metrics", {}).get(key)
            if st:
                table.add_row(key, *(f"{st[c]:.3g}" if st.get(c) is not None else "—" for c in ("min", "median", "p95", "max")))
        console.print(table)
        console.print(f"success {s['success_rate']:.0%}, no contact {s['no_contact_rate']:.0%}; "
                      f"wall time {time.perf_counter() - start_wall:.1f} s")
        return
    diverged = None
    try:
        with _progress() as bar:
            task = bar.add_task("simulating", total=m.duration_s)
            run = run_mission(m, seed=seed, progress=lambda t_s: bar.update(task, completed=t_s))
            done_s = run.metrics["simulated_s"]
            bar.update(task, total=done_s, completed=done_s)  # the run ended after the mission
    except SimulationDiverged as exc:
        from mauv.mission.runner import evaluate_run

        diverged = str(exc)
        run = evaluate_run(m, exc.result, time.perf_counter() - start_wall)
    folder = write_mission_run(m, run, out, seed=seed, diverged=diverged, camera_every_s=camera_every)
    if diverged:
        err.print(f"[bold red]diverged[/]: {diverged}\nlog so far written to {folder}", highlight=False)
        raise typer.Exit(3)
    from mauv.mission.metrics import spec_sheet

    table = Table(title=f"specification sheet (thesis Table 3.3) — {folder}")
    for col in ("item", "specification", "measured", "unit"):
        table.add_column(col, justify="right" if col == "measured" else "left")
    for row in spec_sheet(run.metrics):
        table.add_row(row["item"], row["specification"], row["measured"], row["unit"])
    console.print(table)
    verdict = "[green]reached the target and returned[/]" if run.metrics.get("success") else "[red]mission not completed[/]"
    console.print(f"{verdict}; {run.metrics.get('contact_count', 0)} wall contacts; wall time "
                  f"{time.perf_counter() - start_wall:.1f} s; report: {folder / 'report.html'}")
