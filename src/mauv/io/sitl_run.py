"""``mauv sim attitude-step`` and the other closed-loop scenarios: one SITL run → a run folder.

The scenarios are the set-point schedules of :mod:`mauv.sim.sitl` (thesis Figs. 9.8–9.10) flown
by the SITL loop (noisy sensors → attitude EKF + velocity estimator → controller → plant). The run
folder holds ``summary.json`` (the metrics of :mod:`mauv.bench.control`: settling, overshoot,
attitude RMS, energy, motor reversals — or rate-tracking RMS for the joystick scenarios), the
Parquet log and PNG figures: set-point vs true vs estimated attitude, attitude error, rate
set-point vs true rates, throttles and the plant figures of :mod:`mauv.io.figures`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mauv import __version__
from mauv.core import quaternion as quat
from mauv.io.figures import PANELS, write_figures
from mauv.io.run_folder import UNITS, new_run_folder, variant_summary
from mauv.sim import sitl
from mauv.sim.log import write_parquet, write_summary_json
from mauv.sim.runner import SimResult

#: ``mauv sim`` scenario name → :mod:`mauv.sim.sitl` schedule.
SITL_SCENARIOS = {
    "attitude-step": "ramp_step",
    "attitude-mixed": "mixed",
    "joystick-yaw": "joystick_yaw",
    "joystick-mixed": "joystick_mixed",
}
#: Controllers of the attitude scenarios (the joystick scenarios fly the manual mode).
ATTITUDE_CONTROLLERS = sitl.ATTITUDE_CONTROLLERS


def _deg(x) -> np.ndarray:
    return np.degrees(np.asarray(x))


def _unwrapped_euler_deg(q) -> np.ndarray:
    e = np.array(quat.to_euler(np.asarray(q)))
    e[:, 2] = np.unwrap(e[:, 2])
    return _deg(e)


def display_signals(result: SimResult, sched, manual: bool) -> dict[str, np.ndarray]:
    """Derived signals in display units (deg, deg/s) for the SITL figures."""
    t, s = result.time, result.signals
    out = {"view.euler_true": _unwrapped_euler_deg(s["plant.attitude"]),
           "view.euler_estimate": _unwrapped_euler_deg(s["ekf.attitude"]),
           "view.rates_true": _deg(s["plant.velocity"][:, 3:]),
           "view.rates_estimate": _deg(s["ekf.rates"])}
    if not manual:
        q_ref = sitl.setpoint_quaternion(sched, t)
        out["view.euler_setpoint"] = _deg(sitl.setpoint_euler(sched, t))
        out["view.attitude_error"] = sitl.attitude_error_deg(s["plant.attitude"], q_ref)
        out["view.estimate_error"] = sitl.attitude_error_deg(s["plant.attitude"], s["ekf.attitude"])
    rate_sp = "manual.rate_setpoint" if manual else "attitude.rate_setpoint"
    out["view.rates_setpoint"] = _deg(s[rate_sp])
    return out


def sitl_panels(manual: bool) -> dict:
    """Figure name → panels (the :data:`mauv.io.figures.PANELS` format) of a SITL run."""
    axes = ("roll", "pitch", "yaw")
    attitude = [(f"{a.capitalize()} (ZYX Euler)", "deg",
                 ([] if manual else [("view.euler_setpoint", i, "set-point")])
                 + [("view.euler_true", i, "true"), ("view.euler_estimate", i, "EKF")]) for i, a in enumerate(axes)]
    if not manual:
        attitude.append(("Attitude error", "deg", [("view.attitude_error", None, "to set-point"),
                                                   ("view.estimate_error", None, "EKF to true")]))
    rates = [(f"{a.capitalize()} rate", "deg/s", [("view.rates_setpoint", i, "set-point"), ("view.rates_true", i, "true"),
                                                   ("view.rates_estimate", i, "EKF")]) for i, a in enumerate(axes)]
    return {"attitude": attitude, "rates": rates, "rotors": PANELS["rotors"], "battery": PANELS["battery"]}


def sitl_schedule(scenario: str):
    """The :class:`~mauv.sim.sitl.SetpointSchedule` of a :data:`SITL_SCENARIOS` scenario."""
    return sitl.schedule(SITL_SCENARIOS[scenario])[0]


def run_sitl_scenario(scenario: str, *, design: str = "r1", suite: str = "consumer", controller: str = "segmented",
                      seed: int = 0, imu_calibrated: bool = False):
    """Fly a :data:`SITL_SCENARIOS` scenario; returns (result, schedule, metrics, controller flown).

    Raises :class:`~mauv.sim.runner.SimulationDiverged` (carrying the log so far) if the loop diverges.
    """
    import jax

    from mauv.bench.control import LOG_EVERY, attitude_metrics, rate_metrics
    from mauv.bench.estimation import calibrated_suite
    from mauv.control.config import load_controller
    from mauv.sensors.suite import load_suite
    from mauv.sim.runner import simulate
    from mauv.vehicle.design import build_params, load_design
    from mauv.vehicle.plant import rest_state

    if scenario not in SITL_SCENARIOS:
        raise ValueError(f"SITL scenario {scenario!r}: allowed {', '.join(SITL_SCENARIOS)}")
    name = SITL_SCENARIOS[scenario]
    manual = sitl.is_manual(name)
    if manual:
        controller = "manual"
    elif controller not in ATTITUDE_CONTROLLERS:
        raise ValueError(f"controller {controller!r} for {scenario}: allowed {', '.join(ATTITUDE_CONTROLLERS)}")
    vp = build_params(load_design(design))
    ctrl = load_controller(design, vp)
    spec = load_suite(suite)
    if imu_calibrated:
        spec = calibrated_suite(spec)
    sched, changes = sitl.schedule(name)
    system, params = sitl.sitl_system(vp, spec, ctrl, controller, sched)
    result = simulate(system, params, sitl.DURATION_S, jax.random.PRNGKey(seed), log_every=LOG_EVERY,
                      initial_states={"plant": rest_state(vp)})
    metrics = rate_metrics(result, changes) if manual else attitude_metrics(result, sched, changes)
    return result, sched, metrics, controller


def write_sitl_run(scenario: str, result: SimResult, sched, metrics: dict, out: Path, *, design: str, suite: str,
                   controller: str, seed: int, wall_s: float) -> Path:
    """Write the run folder of a SITL scenario and return its path."""
    manual = sitl.is_manual(SITL_SCENARIOS[scenario])
    folder = new_run_folder(out, f"{scenario}-{controller}")
    units = {k: v for k, v in UNITS.items() if k in result.signals}
    write_parquet(result, folder / "log.parquet", units=units,
                  metadata={"scenario": scenario, "controller": controller, "design": design, "suite": suite})
    view = dataclasses.replace(result, signals={**result.signals, **display_signals(result, sched, manual)})
    figures = [] if len(result.time) < 2 else write_figures({controller: view}, folder / "figures", f"{scenario}, {controller} ({design}, {suite})",
                            panels=sitl_panels(manual))
    write_summary_json(folder / "summary.json", {
        "mauv_version": __version__, "command": "sim", "scenario": scenario, "controller": controller,
        "design": design, "suite": suite, "seed": seed, "wall_time_s": wall_s, "logs": {controller: "log.parquet"},
        "figures": [str(p.relative_to(folder)) for p in figures], "metrics": metrics,
        "plant": variant_summary(result)})
    return folder
