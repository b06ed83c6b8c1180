"""The ``mauv`` command: one entry point, one subcommand per job."""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape
from rich.table import Table

from mauv.cli_common import console, err, fail
from mauv.cli_identify import identify_app
from mauv.cli_mission import mission
from mauv.cli_perception import perceive_app
from mauv.core.config import enable_compilation_cache
from mauv.io.config import ConfigError

app = typer.Typer(
    help="mauv — simulate, design and benchmark micro autonomous underwater vehicles.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
design_app = typer.Typer(help="Inspect the vehicle designs (mauv/data/designs/*.toml).", no_args_is_help=True)
bench_app = typer.Typer(help="Benchmarks; figures for docs/benchmarks.md.", no_args_is_help=True)
app.add_typer(design_app, name="design")
app.add_typer(bench_app, name="bench")
app.add_typer(identify_app, name="identify")
app.add_typer(perceive_app, name="perceive")
app.command("mission")(mission)



@app.command()
def sim(
    scenario: Annotated[str, typer.Argument(help="Shipped scenario (step, bangbang, excitation), a scenario .toml file or a throttle .csv table.")] = "step",
    design: Annotated[Optional[str], typer.Option(help="Design name or .toml file; overrides the scenario's.")] = None,
    out: Annotated[Path, typer.Option(help="Folder under which the run folder is created.")] = Path("runs"),
    seed: Annotated[int, typer.Option(help="PRNG seed (same seed, bit-identical run).")] = 0,
    controller: Annotated[str, typer.Option(help="Closed-loop scenarios: segmented, full, model_based or px4 (joystick scenarios fly the manual mode).")] = "segmented",
    suite: Annotated[str, typer.Option(help="Closed-loop scenarios: sensor preset (consumer, tactical) or .toml file.")] = "consumer",
    imu_calibrated: Annotated[bool, typer.Option("--imu-calibrated", help="Closed-loop scenarios: IMU turn-on errors reduced to post-calibration residuals.")] = False,
) -> None:
    """Run a scenario and write a run folder: summary.json, log Parquet, PNG figures.

    Open-water throttle scenarios: 'step' — throttle step in surge with and without the
    advance-velocity effect (thesis Fig. 6.3); 'bangbang' — bang-bang commands in surge, roll, pitch
    and yaw (Fig. 6.6); or your own TOML scenario / CSV table (columns t_s and throttle_0… or surge,
    roll, pitch, yaw). Closed-loop (SITL: noisy sensors → estimators → controller → plant):
    'attitude-step' — 180° yaw + 45° pitch ramp-step (Fig. 9.8); 'attitude-mixed' (Fig. 9.10);
    'joystick-yaw' (Fig. 9.9) and 'joystick-mixed' in the manual mode.
    """
    from mauv.io.run_folder import write_sim_run
    from mauv.io.sitl_run import SITL_SCENARIOS
    from mauv.sim import scenario as scenarios
    from mauv.sim.runner import SimulationDiverged

    enable_compilation_cache()
    if scenario in SITL_SCENARIOS:
        _sim_closed_loop(scenario, design or "r1", suite, controller, imu_calibrated, out, seed)
        return
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            loaded = scenarios.load_scenario(scenario, design=design)
        for w in caught:
            err.print(f"[yellow]warning:[/] {escape(str(w.message))}")
    except ConfigError as exc:
        fail(str(exc))
    spec = loaded.spec
    console.print(f"[bold]mauv sim[/] {spec.name}: design {spec.design}, {spec.duration_s:g} s at {spec.plant_rate_hz:g} Hz, variants {', '.join(loaded.variants)}")
    start = time.perf_counter()
    diverged = None
    with console.status("compiling and running the scan…"):
        try:
            results = scenarios.run(loaded, seed=seed)
        except SimulationDiverged as exc:
            results, diverged = {loaded.variants[0]: exc.result}, str(exc)
    wall = time.perf_counter() - start
    folder = write_sim_run(loaded, results, out, wall_s=wall, seed=seed, diverged=diverged)
    failed = [v for v, r in results.items() if r.status.failed]
    for variant in failed:
        diverged = results[variant].failure_message()
        err.print(f"[bold red]diverged[/] ({variant}): {escape(diverged)}", highlight=False)
    summary = json.loads((folder / "summary.json").read_text())
    table = Table(title=f"{spec.name} — {folder}")
    table.add_column("variant")
    for col in ("max surge m/s", "final surge m/s", "max |rate| rad/s", "charge mAh", "min battery V"):
        table.add_column(col, justify="right")
    for variant, s in summary["variants"].items():
        table.add_row(variant, f"{s['max_surge_m_s']:.3f}", f"{s['final_velocity'][0]:.3f}", f"{s['max_rate_rad_s']:.3f}", f"{s['charge_drawn_mah']:.2f}", f"{s['min_battery_voltage_v']:.3f}")
    console.print(table)
    console.print(f"wall time {wall:.2f} s (incl. compilation); written to {folder}")
    if diverged:
        raise typer.Exit(3)


def _sim_closed_loop(scenario: str, design: str, suite: str, controller: str, imu_calibrated: bool, out: Path,
                     seed: int) -> None:
    from mauv.io.sitl_run import run_sitl_scenario, sitl_schedule, write_sitl_run
    from mauv.sim.runner import SimulationDiverged

    console.print(f"[bold]mauv sim[/] {scenario}: design {design}, suite {suite}"
                  f"{' (calibrated IMU)' if imu_calibrated else ''}, controller {controller}")
    start = time.perf_counter()
    try:
        with console.status("compiling and running the SITL loop…"):
            result, sched, metrics, flown = run_sitl_scenario(scenario, design=design, suite=suite, controller=controller,
                                                               seed=seed, imu_calibrated=imu_calibrated)
    except (ValueError, ConfigError) as exc:
        fail(str(exc))
    except SimulationDiverged as exc:
        folder = write_sitl_run(scenario, exc.result, sitl_schedule(scenario), {"diverged": str(exc)}, out,
                                design=design, suite=suite, controller=controller, seed=seed,
                                wall_s=time.perf_counter() - start)
        err.print(f"[bold red]diverged[/]: {escape(str(exc))}\nlog so far written to {folder}", highlight=False)
        raise typer.Exit(3)
    wall = time.perf_counter() - start
    folder = write_sitl_run(scenario, result, sched, metrics, out, design=design, suite=suite, controller=flown,
                            seed=seed, wall_s=wall)
    table = Table(title=f"{scenario}, {flown} — {folder}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    if "rate_rms_norm_deg_s" in metrics:
        table.add_row("rate tracking RMS (deg/s)", f"{metrics['rate_rms_norm_deg_s']:.1f}")
        for axis, v in metrics["rate_rms_deg_s"].items():
            table.add_row(f"  {axis}", f"{v:.1f}")
    else:
        settle = metrics["settle_s"]
        table.add_row("settling to 2° (s, worst step)", "not settled" if settle is None else f"{settle:.2f}")
        table.add_row("overshoot (%)", f"{metrics['overshoot_pct']:.1f}")
        table.add_row("attitude RMS (deg)", f"{metrics['attitude_rms_deg']:.1f}")
        table.add_row("energy (J)", f"{metrics['energy_j']:.1f}")
        table.add_row("motor reversals per s", f"{metrics['reversals_per_s']:.1f}")
    console.print(table)
    console.print(f"wall time {wall:.2f} s (incl. compilation); figures in {folder / 'figures'}")


@design_app.command("list")
def design_list() -> None:
    """List the shipped designs."""
    from mauv.vehicle.design import list_designs, load_design

    table = Table()
    table.add_column("name")
    table.add_column("description")
    for name in list_designs():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            table.add_row(name, load_design(name).design.description)
    console.print(table)


def _print_pairs(data: dict, title: str) -> None:
    table = Table(title=title, show_header=False)
    table.add_column("key", style="bold")
    table.add_column("value")
    for key, value in data.items():
        table.add_row(key, f"{value:,.6g}" if isinstance(value, float) else str(value))
    console.print(table)


@design_app.command("show")
def design_show(
    name: Annotated[str, typer.Argument(help="Design name (see 'mauv design list') or a design .toml file.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the derived parameters as JSON.")] = False,
) -> None:
    """Print the model parameters derived from a design: mass, volume, CoG/CoB, M_RB, M_A, damping,
    thruster constants, battery."""
    from mauv.io.design_report import render_design
    from mauv.vehicle.design import build_params, derived_summary, load_design

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            design = load_design(name)
            params = build_params(design)
    except ConfigError as exc:
        fail(str(exc))
    summary = derived_summary(design, params)
    if as_json:
        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
        return
    render_design(summary, console)


@bench_app.command("plant")
def bench_plant(
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON line.")] = False,
    design: Annotated[str, typer.Option(help="Design to step.")] = "r1",
    batch: Annotated[int, typer.Option(min=1, help="Vehicles in the vmapped batch.")] = 4096,
    batch_steps: Annotated[int, typer.Option(min=1, help="RK4 steps of the batch.")] = 2000,
    single_steps: Annotated[int, typer.Option(min=1, help="RK4 steps of the single vehicle.")] = 200_000,
    dtype: Annotated[str, typer.Option(help="float64 or float32.")] = "float64",
) -> None:
    """Plant steps per second: one vehicle (jit + scan), a vmapped batch, and a plain NumPy loop."""
    from mauv.bench.plant import plant_benchmark, use_all_cpu_cores

    if dtype not in ("float64", "float32"):
        fail(f"--dtype: got {dtype!r}: allowed float64 or float32")
    use_all_cpu_cores()
    enable_compilation_cache()
    result = plant_benchmark(design, batch=batch, batch_steps=batch_steps, single_steps=single_steps, dtype=dtype)
    if as_json:
        sys.stdout.write(json.dumps(result) + "\n")
        return
    _print_pairs(result, "plant benchmark")


@bench_app.command("estimation")
def bench_estimation(
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON line.")] = False,
    suite: Annotated[str, typer.Option(help="Sensor suite preset (consumer, tactical) or a suite .toml file.")] = "consumer",
    design: Annotated[str, typer.Option(help="Design flown in the scenarios.")] = "r1",
    seeds: Annotated[int, typer.Option(min=1, help="Noise realisations per scenario (seeds 0…N−1); 8 give stable medians.")] = 3,
    scenario: Annotated[Optional[list[str]], typer.Option(help="static, slow or bangbang (repeat); default all three.")] = None,
    imu_calibrated: Annotated[bool, typer.Option("--imu-calibrated", help="Reduce the IMU's turn-on bias, scale and cross-axis errors to post-calibration residuals.")] = False,
    unaided: Annotated[bool, typer.Option("--unaided", help="Attitude EKF without the velocity estimator's acceleration aiding.")] = False,
    settle_s: Annotated[float, typer.Option(min=0.0, help="Seconds left out of the RMS at the start (filter convergence).")] = 1.0,
) -> None:
    """Attitude EKF vs VQF on identical simulated IMU data: RMS tilt and heading per scenario."""
    from mauv.bench.estimation import SCENARIOS, estimation_benchmark

    enable_compilation_cache()
    try:
        result = estimation_benchmark(
            suite, design, tuple(range(seeds)), scenarios=tuple(scenario or SCENARIOS), imu_calibrated=imu_calibrated,
            aided=not unaided, settle_s=settle_s,
        )
    except (ConfigError, ValueError) as exc:  # the benchmark validates its arguments
        fail(str(exc))
    if as_json:
        sys.stdout.write(json.dumps(result) + "\n")
        return
    table = Table(title=f"attitude RMS error (deg), {suite}{' calibrated' if imu_calibrated else ''}, median / worst of {seeds} seeds")
    for col in ("scenario", "tilt EKF", "tilt VQF", "heading EKF", "heading VQF"):
        table.add_column(col, justify="right")
    for row in result["scenarios"]:
        cell = lambda f, q: f"{row[f][q]['median_deg']:.2f} / {row[f][q]['worst_deg']:.2f}"
        table.add_row(row["scenario"], cell("ekf", "tilt"), cell("vqf", "tilt"), cell("ekf", "heading"), cell("vqf", "heading"))
    console.print(table)


@bench_app.command("control")
def bench_control(
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON line.")] = False,
    design: Annotated[str, typer.Option(help="Design flown.")] = "r1",
    suite: Annotated[str, typer.Option(help="Sensor suite preset or .toml file.")] = "consumer",
    imu_calibrated: Annotated[bool, typer.Option("--imu-calibrated", help="IMU turn-on errors reduced to post-calibration residuals (as in bench estimation).")] = False,
    seeds: Annotated[int, typer.Option(min=1, help="Noise realisations per scenario (seeds 0…N−1).")] = 3,
    monte_carlo: Annotated[int, typer.Option(min=0, help="Runs of the ±spread damping/added-mass batch of the model-based controller (0: none).")] = 100,
    mc_duration: Annotated[float, typer.Option(min=2.0, help="Seconds of each Monte-Carlo run (the ramp-step; a run counts as stable when it settled within 2° and stays there).")] = 3.0,
    spread: Annotated[float, typer.Option(help="Relative spread of the plant's damping and added mass in the batch.")] = 0.2,
    controller: Annotated[Optional[list[str]], typer.Option(help="segmented, full, model_based, px4, model_based_full or model_based_full_yaw240 (repeat); default all.")] = None,
) -> None:
    """SITL closed-loop control: noisy sensors → attitude EKF + velocity estimator → controller →
    plant; the controllers compared on the ramp-step (Fig. 9.8) and mixed (Fig. 9.10) set-points,
    rate tracking in manual mode, and the Monte-Carlo robustness batch."""
    from mauv.bench.control import TABLE_ROWS, control_benchmark

    enable_compilation_cache()
    try:
        result = control_benchmark(
            design, suite, imu_calibrated=imu_calibrated, seeds=tuple(range(seeds)),
            controllers=tuple(controller or TABLE_ROWS), monte_carlo=monte_carlo,
            monte_carlo_duration_s=mc_duration, spread=spread,
        )
    except (ConfigError, ValueError) as exc:  # the benchmark validates its arguments
        fail(str(exc))
    if as_json:
        sys.stdout.write(json.dumps(result) + "\n")
        return
    table = Table(title=f"SITL control, {design}, {suite}{' calibrated' if imu_calibrated else ''}, median of {seeds} seeds")
    columns = {"settle_s_worst": "settle 2° (s)", "overshoot_pct": "overshoot %", "attitude_rms_deg": "att. RMS °",
               "energy_j": "energy J", "reversals_per_s": "reversals/s", "chatter_events_max": "chatter (max)",
               "hold_reversals_max": "hold rev. (max)"}
    for col in ("controller", "scenario", *columns.values()):
        table.add_column(col, justify="right")
    for row in result["table"]:
        table.add_row(row["controller"], row["scenario"], *("—" if row[k] is None else f"{row[k]:.3g}" for k in columns))
    console.print(table)
    mc = result.get("monte_carlo")
    if mc:
        console.print(f"Monte-Carlo ({mc['controller']}, ±{mc['spread']:.0%} damping/added mass): {mc['stable_runs']}/{mc['runs']} stable")


@bench_app.command("mission")
def bench_mission(
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON line.")] = False,
    world: Annotated[str, typer.Option(help="World flown (default: the lab network).")] = "lab",
    design: Annotated[str, typer.Option(help="Design flown.")] = "r1",
    controller: Annotated[str, typer.Option(help="Attitude controller.")] = "segmented",
    seed: Annotated[int, typer.Option(help="Seed of the headline mission (the speed run uses seed + 1).")] = 0,
    batch: Annotated[int, typer.Option(min=0, help="Also fly a vmapped batch of this many missions (issue 5: 100).")] = 0,
    spread: Annotated[float, typer.Option(help="Batch: relative spread of the plant's damping and added mass.")] = 0.1,
    localisation: Annotated[str, typer.Option("--localisation", "--localization", help="'in-pipe' (3 mm, 25 Hz fix) or 'perception' (the structured-light fix; then the same seed is flown with the in-pipe fix too and the radial-RMS ratio reported) or 'suite'.")] = "in-pipe",
) -> None:
    """The default mission (issue 5 acceptance): metrics and verdicts, real-time factor of the whole
    closed loop, and optionally the batch's success and no-contact rates."""
    from mauv.bench.mission import mission_benchmark
    from mauv.mission.planner import MissionPlanningError

    enable_compilation_cache()
    try:
        result = mission_benchmark(world, design, seed=seed, batch=batch, spread=spread, controller=controller,
                                   localisation=localisation)
    except (ConfigError, MissionPlanningError, ValueError) as exc:
        fail(str(exc))
    if as_json:
        sys.stdout.write(json.dumps(result, default=float) + "\n")
        return
    table = Table(title=f"mission {world} ({result['target']}), {design}, {controller}, {localisation} localisation")
    table.add_column("check")
    table.add_column("value", justify="right")
    table.add_column("bound")
    table.add_column("passed")
    for key, c in result["acceptance"]["checks"].items():
        table.add_row(key, "—" if c["value"] is None else f"{c['value']:.4g}", c["bound"], "yes" if c["passed"] else "[red]no[/]")
    console.print(table)
    if result.get("radial_rms_ratio_to_in_pipe") is not None:
        console.print(f"radial tracking RMS {result['metrics']['radial_error_rms_mm']:.2f} mm = "
                      f"{result['radial_rms_ratio_to_in_pipe']:.2f}× the in-pipe fix's "
                      f"{result['in_pipe_metrics']['radial_error_rms_mm']:.2f} mm (issue 6: ≤ 1.5×)")
    console.print(f"real-time factor {result['real_time_factor']:.1f}× ({result['simulated_s']:.0f} s simulated), "
                  f"compilation ≈ {result['compile_s_estimate']:.0f} s")
    if "batch" in result:
        b = result["batch"]
        console.print(f"batch of {b['n']}: success {b['success_rate']:.0%}, no contact {b['no_contact_rate']:.0%}, "
                      f"wall {b['wall_s']:.0f} s ({b['real_time_factor_batch']:.1f}× real time)")


@bench_app.command("perception")
def bench_perception(
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON line.")] = False,
    pipe_poses: Annotated[int, typer.Option(min=10, help="Random poses of the feature-noise pipe study.")] = 500,
    channel_poses: Annotated[int, typer.Option(min=10, help="Random poses of the feature-noise channel study (issue 6: 1000).")] = 1000,
    rendered: Annotated[int, typer.Option(min=2, help="Rendered frames per world of the end-to-end check.")] = 40,
    seed: Annotated[int, typer.Option(help="PRNG seed.")] = 0,
) -> None:
    """Structured-light pose (issue 6 acceptance): accuracy at σ = 0.5 px feature noise in a 160 mm
    pipe and on channel walls, the IMU-aided plane choice, partial-arc flags, the same errors end
    to end from rendered images, and the time per frame of features + pose and of the renderer."""
    from mauv.bench.perception import perception_benchmark

    enable_compilation_cache()
    r = perception_benchmark(pipe_poses, channel_poses, rendered, seed)
    if as_json:
        sys.stdout.write(json.dumps(r, default=float) + "\n")
        return
    fp, fc, pa, rp, rc = (r[k] for k in ("feature_noise_pipe", "feature_noise_channel", "partial_arcs", "rendered_pipe", "rendered_channel"))
    table = Table(title="structured-light pose (r1_pipe, r1_channel; fisheye 640×480)")
    for col in ("check", "value", "bound"):
        table.add_column(col)
    rows = [
        ("pipe, σ 0.5 px: radial offset RMS", f"{fp['radial_offset_rms_mm']:.3f} mm", "≤ 0.3 mm"),
        ("pipe, σ 0.5 px: pitch / yaw RMS", f"{fp['pitch_rms_deg']:.3f}° / {fp['yaw_rms_deg']:.3f}°", "≤ 0.3°"),
        ("channel, σ 0.5 px: normal / distance RMS", f"{fc['normal_rms_deg']:.3f}° / {fc['distance_rms_mm']:.3f} mm", "≤ 0.3° / ≤ 0.2 mm"),
        ("channel: IMU picks the right plane", f"{100 * fc['imu_choice_right_all']:.1f} %", "≥ 99 %"),
        ("arcs < 180° flagged", f"{100 * pa['short_arcs_flagged_fraction']:.0f} %", "100 %"),
        ("rendered pipe: radial offset RMS", f"{rp['radial_offset_rms_mm']:.3f} mm", "≤ 0.3 mm"),
        ("rendered pipe: pitch / yaw RMS", f"{rp['pitch_rms_deg']:.3f}° / {rp['yaw_rms_deg']:.3f}°", "≤ 0.3°"),
        ("rendered channel: normal / distance RMS", f"{rc['normal_rms_deg']:.3f}° / {rc['distance_rms_mm']:.3f} mm", "≤ 0.3° / ≤ 0.2 mm"),
        ("features + pose per frame (pipe)", f"{rp['features_pose_ms_median']:.1f} ms", "≤ 5 ms (one core)"),
        ("render per frame", f"{rp['render_ms_median']:.1f} ms", "≤ 20 ms (one core)"),
    ]
    for row in rows:
        table.add_row(*row)
    console.print(table)


@app.command()
def estimate(
    design: Annotated[str, typer.Option(help="Design name or .toml file.")] = "r1",
    suite: Annotated[str, typer.Option(help="Sensor suite preset or .toml file.")] = "consumer",
    parameters: Annotated[str, typer.Option(help="Comma-separated parameters of eq. 5.44 to estimate (see docs/hybrid_ekf.md).")] = "d_quad_u,kt_quad_fwd",
    duration_s: Annotated[float, typer.Option("--duration", min=1.0, help="Seconds of simulated excitation.")] = 60.0,
    seed: Annotated[int, typer.Option(help="PRNG seed (sensor noise).")] = 0,
    monte_carlo: Annotated[int, typer.Option(min=0, help="Also run a vmapped Monte-Carlo batch of this many runs (0: none; ≥ 2) for NEES.")] = 0,
    initial_error: Annotated[float, typer.Option(help="Relative error of the initial parameter guesses (0.5: start 50 % wrong).")] = 0.5,
    truth_noise: Annotated[str, typer.Option(help="Process noise on the simulated truth: 'matched' (the filter's own model noise, as a NEES test needs) or 'none'.")] = "matched",
    out: Annotated[Path, typer.Option(help="Folder under which the run folder is created.")] = Path("runs"),
) -> None:
    """Online parameter estimation (thesis §5.6): an excitation manoeuvre with sensor noise, the
    hybrid EKF on the parameter-augmented model; parameter trajectories with 3σ bounds, final
    errors, identifiability and (with --monte-carlo) NEES consistency."""
    from mauv.io.estimate_report import run_estimate
    from mauv.sim.runner import SimulationDiverged

    enable_compilation_cache()
    names = tuple(p.strip() for p in parameters.split(",") if p.strip())
    try:
        folder = run_estimate(design, suite, names, duration_s, seed, monte_carlo, out, initial_error=initial_error,
                              truth_noise=truth_noise, progress=console.print)
    except (ConfigError, ValueError) as exc:
        fail(str(exc))
    except SimulationDiverged as exc:
        fail(f"estimator stopped: {exc}", code=3)
    console.print(f"written to {folder}")


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
