"""Mission runner: world → route → reference → the SITL closed loop in the pipe → metrics.

:func:`prepare_mission` does everything that can fail on bad input *before* any simulation: load
the world (:func:`mauv.world.network.load_world`), the design, the sensor suite and the
controller; plan the out-and-back route (:func:`mauv.mission.planner.plan_route`, which rejects
unknown, unreachable or too-narrow targets naming the node or pipe); build the reference
(:func:`mauv.mission.reference.build_reference`) and wire the closed loop
(:func:`mauv.sim.sitl.sitl_system` with the world-aware plant
:class:`~mauv.world.plant.WorldPlantBlock` and the guidance block
:class:`~mauv.control.guidance.GuidanceBlock`). The loop is the SITL one: noisy sensors →
attitude EKF + velocity/position estimator → guidance (estimated pose only) → controller →
plant; nothing but the sensors reads the plant's state.

:func:`run_mission` flies one mission; :func:`run_mission_batch` flies ``n`` of them in one
``vmap`` with different noise seeds and each plant's damping and added mass scaled by
U(1 − spread, 1 + spread) per axis (the controllers and estimators keep the nominal model).

Duration. The scan length is static: at most :attr:`Mission.duration_s`, the reference's travel
time (∫ ds / max(v, v_min)) plus an allowance per stop (a fixed part and one in proportion to the
angle turned there), times a margin, rounded up to whole :data:`STOP_CHECK_S`. The run ends early
(:attr:`Mission.stop`, :class:`mauv.sim.runner.StopRule`): checked every :data:`STOP_CHECK_S` of
simulated time, it ends :data:`HOLD_AFTER_DONE_S` after ``guidance.done`` was first seen — a batch
when every member is there. After ``guidance.done`` the vehicle holds its end point; the metrics
use the log up to that moment, the idle current the hold too.
"""

from __future__ import annotations

import dataclasses
import math
import time as _time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np


#: Default sensor suite of a mission: the consumer preset with a calibrated IMU (a vehicle is
#: calibrated before it is sent into a pipe: gyro bias at rest, six-position accelerometer,
#: hard/soft-iron magnetometer), see :data:`mauv.bench.estimation.CALIBRATED_RESIDUALS`.
DEFAULT_SUITE = "consumer"
#: The in-pipe localisation fix that stands in for the structured-light pose of thesis ch. 8 (issue
#: 6) until perception lands: the suite's generic position sensor re-parameterised. assumed: 3 mm
#: 1σ per axis at 25 Hz — the light cones on the wall fix the radial position to the millimetre
#: level at camera rate (25 fps, one frame of latency); 2 % of frames lost (glare, bubbles).
IN_PIPE_FIX = {"rate_hz": 25.0, "noise_m": 0.003, "latency_s": 0.04, "dropout_probability": 0.02}
#: The structured-light localisation (issue 6, ``localisation="perception"``): the camera frames
#: of the r1_pipe rig at 30 Hz (one frame of latency) become radial fixes
#: (:class:`mauv.perception.sensor.StructuredLightFix`); the estimator weighs them with this
#: 1σ (m) — the fix's measured radial scatter at σ = 0.5 px is ≈ 0.3–0.55 mm (the solver's
#: accuracy carried to the body origin, 85 mm behind the camera).
PERCEPTION_FIX_NOISE_M = 0.0006
#: The velocity estimator's white noise on ν̇₁ (u, v, w; m/s²/√Hz) in a perception mission: 0.05 on
#: every axis, not the default's 0.01 across the hull (docs/estimation.md, "Process noise"). With
#: the default the lab perception mission did worse (common random numbers, four plants: contacts
#: 601 against 253.5, radial RMS 13.6 against 9.5 mm, home missed by 11.6 against 4.3 m; 0/4
#: complete either way) — between the rings' fixes the estimate trusted a lateral model that the
#: wall contacts break.
PERCEPTION_MODEL_NOISE = (0.05, 0.05, 0.05)
#: The velocity estimator's σ_d (m/s², the unmodelled acceleration d's stationary 1σ per body
#: axis) in a perception mission: 0.03 on surge instead of 0.3, so that an unmodelled force of
#: 0.1 N is a 2–3σ event, not a free explanation of a wrong surge at crawl speed (docs/estimation.md,
#: "Open: the surge through d_x"). Common random numbers on six plants (docs/perception.md, "σ_d on
#: surge"): 3/6 complete against 1/6, contacts median 166 against 710 (radial maximum median 65
#: against 33 mm; in the one run read, seed 1, the maximum is in the 300 mm chamber).
PERCEPTION_DISTURBANCE_STD = (0.03, 0.3, 0.3)
#: Guidance options of a perception mission (keys of :func:`mauv.control.guidance.guidance_params`):
#: the final approach creeps over the last 10 % of the distance dead-reckoned since the last
#: landmark, and a budget within 2 cm confirms the arrival (the dead-reckoning budget,
#: :mod:`mauv.control.guidance` item 4). assumed: the surge model's error ≤ 10 % of the distance —
#: the lab mission's estimate was 3 % off at the end of the 5.8 m main_1 without a stall (0.18 m),
#: 15–35 % where the hull slid on the wall. Flown on three plants (docs/perception.md, "The final
#: approach"): 1/3 complete against 0/3 without; 0.2 did the same. crawl_floor: on that creep the
#: surge feedback may not oppose the creep's feed-forward (mauv.control.surge, "Crawl floor"):
#: closed on the dead-reckoned estimate the loop had driven the hull backwards, away from the end;
#: six plants with common random numbers (docs/perception.md, "The crawl floor"): 5/6 complete
#: against 4/6, home missed by at most 0.066 m against 1.85 m (with the benchmark's two seeds 5/8
#: either way, but no run ends more than 7 cm from home).
PERCEPTION_GUIDANCE: dict = {"approach_drift": 0.1, "crawl_floor": True}
PERCEPTION_RIG = "r1_pipe"
#: Travel (m) a perception mission's target stop leaves before the first of the rig's light would
#: leave the target's pipe (:func:`mauv.perception.sensor.sight_inset`), where the target is an open
#: end: at the lab's chamber end the default inset (the hull inside the pipe, 0.115 m) put every
#: ring past the end — no fix at all while the vehicle stopped and turned (seed 1: the estimate
#: drifted 0.17 m sideways in 25 s, out of the chamber's bore). The camera's far ring then leaves
#: the chamber 2 cm past the stop.
PERCEPTION_TARGET_SIGHT_M = 0.02
#: Travel (m) between the home end's landmark and a perception mission's final stop: the stop is
#: inset from the launch end to where the far ring's light has left the pipe this much before it
#: (``sight_inset`` with a negative clearance). At the default inset (0.115 m) the landmark came
#: 3.5 cm before the stop, and those centimetres at crawl speed were dead-reckoned on a surge
#: estimate 50–100 % off (home missed by 5–7 cm, docs/perception.md). The launch point moves with
#: it (the same node).
PERCEPTION_HOME_LANDMARK_LEAD_M = 0.01
LOCALISATION = ("in-pipe", "suite", "perception")
LOG_RATE_HZ = 50.0
#: Guidance gains of a mission (keys of :func:`mauv.control.guidance.guidance_params`): the tangent
#: is read 0.3 s of travel ahead — the attitude loop lags a bend's yaw rate by ≈ 0.27 s in SITL
#: (5–8° at 26 °/s in the lab's bends at 0.11 m/s), more than its nominal 3T = 0.18 s.
GUIDANCE_TUNING: dict = {"attitude_lead": 0.3}
#: Reference options of a mission (keys of :func:`mauv.mission.reference.build_reference`): bends
#: at a_lat = 0.02 m/s², i.e. 0.069 m/s (yaw rate 16.5 °/s) in the 240 mm bends. Measured with common
#: random numbers on eight plants (docs/mission.md, "Bend speed"): 0.01 / 0.02 / 0.05 m/s² gave
#: 99.5 / 99.5 / 141.5 contacts and 5.42 / 4.67 / 3.82 mm radial RMS (medians) — the hull grazes
#: the outer wall at every bend speed; a faster bend spends less time there.
REFERENCE_TUNING: dict = {"lateral_accel": 0.02}
GUIDANCE_RATE_HZ = 50.0
#: Travel-time allowances of the duration estimate (module docstring).
MIN_SPEED_M_S = 0.05
STOP_ALLOWANCE_S = 3.0
TURN_ALLOWANCE_S_PER_RAD = 12.0 / math.pi
DURATION_MARGIN = 1.3
START_ALLOWANCE_S = 5.0
#: The early stop (module docstring, "Duration"): how often the run checks ``guidance.done`` (s of
#: simulated time) and how long the vehicle keeps station after it (s; the idle current is measured
#: there as well as in the mission's own stops).
STOP_CHECK_S = 1.0
HOLD_AFTER_DONE_S = 10.0


@dataclasses.dataclass(frozen=True)
class Mission:
    """A prepared mission: everything needed to fly it (no simulation has run yet)."""

    world: Any            # mauv.world.network.Network
    design_name: str
    design: Any           # mauv.vehicle.design.Design
    vehicle: Any          # VehicleParams of the plant (nominal)
    suite: Any            # SensorSuite
    ctrl: Any             # ControllerSet
    route: Any            # mauv.mission.planner.Route
    reference: Any        # mauv.mission.reference.Reference
    system: Any           # mauv.sim.system.System
    params: dict
    start: str
    target: str
    controller: str
    duration_s: float
    options: dict

    @property
    def route_length_m(self) -> float:
        return float(self.route.length)

    @property
    def stop(self):
        """The early stop of the run (:class:`mauv.sim.runner.StopRule`, module docstring)."""
        from mauv.sim.runner import StopRule

        return StopRule("guidance.done", after_s=HOLD_AFTER_DONE_S, check_every=round(STOP_CHECK_S * LOG_RATE_HZ))


def in_pipe_suite(suite, fix: dict | None = None):
    """``suite`` with its position sensor set to ``fix`` (default :data:`IN_PIPE_FIX`; enabled,
    position only)."""
    from mauv.sensors.suite import suite_from_dict

    fix = IN_PIPE_FIX if fix is None else fix
    data = suite.model_dump()
    data["position"].update(enabled=True, attitude=False, attitude_noise_deg=0.0, **fix)
    return suite_from_dict(data, f"{suite.source} (in-pipe localisation fix: {fix})")


#: 1σ (m) of the launch point along the pipe the estimator starts from in a perception mission: the
#: vehicle is put in at a surveyed open end (assumed ±5 cm); along the pipe nothing else tells it
#: where it is until the first landmark.
PERCEPTION_LAUNCH_STD_M = 0.05
#: The velocity estimator's accelerometer gate in a perception mission (χ²(3), 99.9 %): with no fix in
#: a bend a wall contact's impulse, read through the model, corrupts the velocity for good (measured
#: in the lab's first bend, docs/estimation.md "Accelerometer gate"); the gate skips such samples (at
#: most 0.1 s in a row).
PERCEPTION_ACCEL_GATE_NIS = 16.27


def _with_structured_light(system, params, network, p0):
    """The SITL system with its position sensor replaced by the structured-light fix of
    :data:`PERCEPTION_RIG` (same block name; the velocity estimator's radial weight was set by the
    suite above). The fix reads the true pose to synthesise its camera frame (like every sensor)
    and the ESTIMATES (``nav.position``, ``nav.velocity``, ``nav.velocity_std``, ``ekf.attitude``)
    to match its landmarks to the map and turn it into a NED fix; the velocity estimator takes it
    as a fix free along the pipe (``position_free_axis``, the fix's ``map_axis``) that measures
    along it only at landmarks (``along_fix``: ``along_std``, radial part only when ``reliable``)
    and is held behind the light still seen ahead (``along_bound``: the fix's one-sided bounds,
    mauv.perception.landmarks step 6), starting from the launch point known to
    :data:`PERCEPTION_LAUNCH_STD_M`. Its model's blockage drag follows the map's wall radius where
    the estimate is (``local_pipe``, ``guidance.pipe_radius``): dead-reckoned into the 300 mm
    chamber with the 160 mm pipe's drag, the estimate braked about twice as fast as the hull and
    stopped short of the target while the hull ran on."""
    from mauv.core.pytree import replace
    from mauv.perception.rig import load_rig
    from mauv.perception.sensor import StructuredLightFix, structured_light_params
    from mauv.sim.system import System

    fix = StructuredLightFix("position")
    blocks = [fix if b.name == "position" else
              dataclasses.replace(b, position_free_axis=True, along_fix=True, along_bound=True, local_pipe=True,
                                  accel_gate_nis=PERCEPTION_ACCEL_GATE_NIS) if b.name == "nav" else b
              for b in system.blocks]
    connections = {k: v for k, v in system.connections.items() if not k.startswith("position.")}
    connections.update({"position.position": "plant.position", "position.attitude": "plant.attitude",
                        "position.estimate_position": "nav.position", "position.estimate_attitude": "ekf.attitude",
                        "position.estimate_velocity": "nav.velocity",
                        "position.estimate_velocity_std": "nav.velocity_std",
                        "position.estimate_attitude_std": "ekf.attitude_std",
                        "nav.position_axis": "position.map_axis", "nav.position_axis_std": "position.along_std",
                        "nav.position_radial": "position.reliable", "nav.position_axis_bound": "position.along_bound",
                        "nav.pipe_radius": "guidance.pipe_radius"})
    params = {**params, "position": structured_light_params(load_rig(PERCEPTION_RIG), network.geometry,
                                                            start_position=p0),
              "nav": replace(params["nav"], position_std0=np.asarray(PERCEPTION_LAUNCH_STD_M))}
    return System(blocks, connections, system.base_dt), params


def hull_envelope(design) -> tuple[float, float]:
    """(length, diameter) in m of the rigid body the planner must fit through the network: the
    axial extent and twice the largest radial reach of the contact spheres (hull, thruster ducts,
    fins: :func:`mauv.world.hull.vehicle_spheres`), not just the spheroid's 2a × 2b."""
    from mauv.world.hull import vehicle_spheres

    centres, radii = (np.asarray(a) for a in vehicle_spheres(design))
    length = float(np.max(centres[:, 0] + radii) - np.min(centres[:, 0] - radii))
    diameter = 2.0 * float(np.max(np.hypot(centres[:, 1], centres[:, 2]) + radii))
    return length, diameter


def turning_reach(design) -> float:
    """Largest distance (m) of a contact-sphere surface point from the body origin: the radius the
    hull sweeps when it turns in place about any axis through the origin."""
    from mauv.world.hull import vehicle_spheres

    centres, radii = (np.asarray(a) for a in vehicle_spheres(design))
    return float(np.max(np.linalg.norm(centres, axis=1) + radii))


def travel_time_estimate(reference) -> float:
    """Seconds to fly ``reference`` at its speed profile (floored at :data:`MIN_SPEED_M_S`) plus, per
    stop, :data:`STOP_ALLOWANCE_S` and :data:`TURN_ALLOWANCE_S_PER_RAD` times the angle the body x
    axis turns there (12 s for a half turn), and :data:`START_ALLOWANCE_S`."""
    from mauv.mission.reference import travel_times

    n = int(reference.n)
    travel = float(travel_times(np.asarray(reference.s)[:n], np.asarray(reference.speed)[:n], MIN_SPEED_M_S)[-1])
    stops = np.flatnonzero(np.asarray(reference.stop)[:n - 1] > 0.5)
    body_x = np.asarray(reference.heading_sign)[:n, None] * np.asarray(reference.tangent)[:n]
    turn = np.arccos(np.clip(np.sum(body_x[stops] * body_x[stops + 1], axis=1), -1.0, 1.0))
    return (travel + STOP_ALLOWANCE_S * (len(stops) + 1) + TURN_ALLOWANCE_S_PER_RAD * float(np.sum(turn))
            + START_ALLOWANCE_S)


def prepare_mission(
    world: str | Path = "lab",
    design: str | Path = "r1",
    target: str | None = None,
    *,
    start: str | None = None,
    suite: str | Path = DEFAULT_SUITE,
    imu_calibrated: bool = True,
    controller: str = "segmented",
    material: str = "pla",
    flow: bool = True,
    cruise_speed: float = 0.3,
    margin_m: float = 0.01,
    localisation: str = "in-pipe",
    guidance_options: dict | None = None,
    reference_options: dict | None = None,
) -> Mission:
    """Load, plan and wire a mission (module docstring); raises before any simulation on bad input.

    Errors: :class:`mauv.io.config.ConfigError` (world, design, suite or controller files),
    :class:`mauv.mission.planner.MissionPlanningError` (start/target unknown, unreachable, or only
    reachable through pipes, bends or turns the hull does not pass), ``ValueError`` (options).
    ``localisation``: "in-pipe" replaces the suite's position sensor by :data:`IN_PIPE_FIX`;
    "suite" flies the suite's own position fix; "perception" replaces it by the structured-light
    fix of the :data:`PERCEPTION_RIG` camera (radial position from the light rings in straight
    pipes and bends, along-pipe position from odometry, landmarks at the ends of straights and the
    cone–torus pose in bends; no fix in reducers).
    ``guidance_options`` / ``reference_options`` override :data:`GUIDANCE_TUNING` /
    :data:`REFERENCE_TUNING` (keys of ``guidance_params`` / ``build_reference``).
    """
    from mauv.bench.estimation import calibrated_suite
    from mauv.control.config import load_controller
    from mauv.control.guidance import GuidanceBlock, guidance_params
    from mauv.core.pytree import replace
    from mauv.estimation.velocity import PipeDragModel
    from mauv.mission.planner import MissionPlanningError, can_turn_in_place, plan_route
    from mauv.mission.reference import build_reference, start_pose
    from mauv.sensors.suite import load_suite
    from mauv.sim import sitl
    from mauv.vehicle.design import build_params, load_design
    from mauv.world.network import load_world
    from mauv.world.hull import vehicle_spheres
    from mauv.world.plant import WorldPlantBlock, world_plant_params

    if localisation not in LOCALISATION:
        raise ValueError(f"localisation {localisation!r}: allowed {', '.join(LOCALISATION)}")
    if controller not in sitl.ATTITUDE_CONTROLLERS:
        raise ValueError(f"controller {controller!r}: allowed {', '.join(sitl.ATTITUDE_CONTROLLERS)}")
    network = load_world(world)
    start = start or network.start
    target = target or network.target
    if start is None or target is None:
        raise MissionPlanningError(f"world {network.name!r} names no default {'start' if start is None else 'target'}:"
                                   f" give one of its nodes ({', '.join(sorted(map(str, network.graph.nodes)))})")
    spec = load_design(design)
    vp = build_params(spec)
    length, diameter = hull_envelope(spec)
    route = plan_route(network, start, target, hull_diameter=diameter, hull_length=length, margin=margin_m)
    turn = can_turn_in_place(network, target, turning_reach(spec), margin_m)
    insets = {}
    if localisation == "perception":
        from mauv.perception.rig import load_rig
        from mauv.perception.sensor import sight_inset

        rig, hull_in = load_rig(PERCEPTION_RIG), 0.5 * route.hull_length + route.margin
        # the home stop just past the end's landmark (PERCEPTION_HOME_LANDMARK_LEAD_M), the target stop
        # where the camera still sees the wall (PERCEPTION_TARGET_SIGHT_M)
        insets[start] = max(hull_in, sight_inset(rig, network, start, -PERCEPTION_HOME_LANDMARK_LEAD_M))
        if network.graph.degree(target) == 1:
            insets[target] = max(hull_in, sight_inset(rig, network, target, PERCEPTION_TARGET_SIGHT_M))
    reference = build_reference(network, route, cruise_speed=cruise_speed, turn_at_target=turn,
                                hull_spheres=vehicle_spheres(spec), end_insets=insets,
                                **{**REFERENCE_TUNING, **(reference_options or {})})
    sensors = load_suite(suite)
    if imu_calibrated:
        sensors = calibrated_suite(sensors)
    if localisation == "in-pipe":
        sensors = in_pipe_suite(sensors)
    elif localisation == "perception":
        from mauv.perception.sensor import FRAME_RATE_HZ

        sensors = in_pipe_suite(sensors, {"rate_hz": FRAME_RATE_HZ, "noise_m": PERCEPTION_FIX_NOISE_M,
                                          "latency_s": 1.0 / FRAME_RATE_HZ, "dropout_probability": 0.0})
    ctrl = load_controller(spec.design.name, vp)
    p0, q0 = start_pose(reference)
    plant = WorldPlantBlock("plant", rate_hz=sitl.PLANT_RATE_HZ)
    plant_params = world_plant_params(vp, network, spec, material=material, flow=flow,
                                      dt=1.0 / sitl.PLANT_RATE_HZ, start_position=p0, start_attitude=q0)
    # with the structured-light fix the along-pipe position is dead reckoned between landmarks: the
    # mission's end is declared only once the estimate is sure of it (the home end's landmark),
    # mauv.control.guidance item 4
    perception = localisation == "perception"
    guidance = GuidanceBlock("guidance", rate_hz=GUIDANCE_RATE_HZ, confirm_arrival=perception, drift_budget=perception)
    gparams = guidance_params(reference, hull_radius=0.5 * diameter, rate_hz=GUIDANCE_RATE_HZ,
                              **{**GUIDANCE_TUNING, **(PERCEPTION_GUIDANCE if perception else {}),
                                 **(guidance_options or {})})
    system, params = sitl.sitl_system(vp, sensors, ctrl, controller, plant=plant, plant_params=plant_params,
                                      guidance=guidance, guidance_params=gparams)
    # the velocity estimator knows it flies in a pipe: its model gets the blockage drag of the
    # route's (median) pipe radius for a centred, aligned hull (chambers and branches differ; a
    # perception mission's estimator takes the local radius from the map, _with_structured_light)
    route_radius = float(np.median(np.asarray(reference.radius)[:int(reference.n)]))
    pipe = PipeDragModel(hydro=plant_params.world.hydro, radius=np.asarray(route_radius))
    params = {**params, "nav": replace(params["nav"], pipe=pipe)}
    if localisation == "perception":
        params["nav"] = replace(params["nav"], model_noise=np.asarray(PERCEPTION_MODEL_NOISE, dtype=float),
                                disturbance_std=np.asarray(PERCEPTION_DISTURBANCE_STD, dtype=float))
        system, params = _with_structured_light(system, params, network, p0)
    assert not sitl.controller_inputs_from_plant(system), "a controller or estimator reads the plant's state"
    duration = math.ceil(DURATION_MARGIN * travel_time_estimate(reference) / STOP_CHECK_S) * STOP_CHECK_S
    return Mission(world=network, design_name=str(design), design=spec, vehicle=vp, suite=sensors, ctrl=ctrl,
                   route=route, reference=reference, system=system, params=params, start=start, target=target,
                   controller=controller, duration_s=duration,
                   options={"suite": str(suite), "imu_calibrated": imu_calibrated, "material": material, "flow": flow,
                            "cruise_speed_m_s": cruise_speed, "margin_m": margin_m,
                            "localisation": localisation,
                            "return": "nose first after a turn at the target" if turn else "in reverse"})


def _log_every(mission: Mission) -> int:
    return int(round(mission.system.base_dt ** -1 / LOG_RATE_HZ))


@dataclasses.dataclass
class MissionRun:
    """One flown mission: the (truncated-at-done) log, contact events and the spec-sheet metrics."""

    result: Any           # SimResult (the whole run)
    time: np.ndarray      # (T,) up to the end of the mission
    signals: dict         # the log up to the end of the mission
    events: list
    metrics: dict
    wall_s: float


def evaluate_run(mission: Mission, result, wall_s: float) -> MissionRun:
    """The :class:`MissionRun` of a run's log (a whole run, or a diverged run up to its failure)."""
    from mauv.mission.metrics import mission_metrics
    from mauv.world.contact import contact_events

    t = np.asarray(result.time)
    signals = {k: np.asarray(v) for k, v in result.signals.items()}
    done = np.flatnonzero(signals["guidance.done"] > 0.5)
    end = int(done[0]) + 1 if done.size else len(t)
    # after the mission the vehicle keeps station at its end point: where the idle current is measured
    hold = (t[end:], {k: v[end:] for k, v in signals.items()}) if done.size else None
    t, signals = t[:end], {k: v[:end] for k, v in signals.items()}
    events = contact_events(t, signals, mission.world)
    ref = mission.reference
    n = int(ref.n)
    target_index = int(ref.target_index)
    metrics = mission_metrics(t, signals, route_length=mission.route_length_m,
                              reference_speed_nominal=float(ref.cruise_speed), events=events,
                              target_position=np.asarray(ref.position)[target_index],
                              home_position=np.asarray(ref.position)[n - 1], hold=hold)
    metrics["simulated_s"] = simulated_s(result)
    metrics["wall_s"] = wall_s
    return MissionRun(result=result, time=t, signals=signals, events=list(events), metrics=metrics, wall_s=wall_s)


def simulated_s(result) -> float:
    """Seconds a run simulated (its records × their period: shorter than the scan after an early
    stop, :attr:`Mission.stop`)."""
    return len(result.time) * result.log_every * result.system.base_dt


def run_mission(mission: Mission, seed: int = 0, progress: Callable[[float], None] | None = None) -> MissionRun:
    """Fly ``mission`` once; raises :class:`~mauv.sim.runner.SimulationDiverged` (with the log so far).

    ``progress(t_s)`` is called with the simulated time as the compiled run advances.
    """
    from mauv.sim.runner import simulate

    start = _time.perf_counter()
    result = simulate(mission.system, mission.params, mission.duration_s, jax.random.PRNGKey(seed),
                      log_every=_log_every(mission), progress=progress, stop=mission.stop)
    return evaluate_run(mission, result, _time.perf_counter() - start)


def perturbed_plant_params(mission: Mission, n: int, spread: float, seed: int):
    """``n`` world-plant parameter sets (leading batch axis) with the plant's damping and added
    mass scaled per axis by U(1 − spread, 1 + spread) (:func:`mauv.bench.control.perturbed_plants`),
    and the factors (n, 2, 6)."""
    from mauv.bench.control import perturbed_plants
    from mauv.core.pytree import replace

    plants, factors = perturbed_plants(mission.vehicle, n, spread, seed)
    base = mission.params["plant"]
    world = jax.tree_util.tree_map(lambda x: np.broadcast_to(np.asarray(x), (n, *np.shape(x))).copy(), base.world)
    return replace(base, vehicle=plants, world=world), factors


def fly_variants(mission: Mission, members: int, block: str, variants, *, duration: float | None = None,
                 spread: float = 0.1, seed: int = 0):
    """Fly every parameter set in ``variants`` (for the block named ``block``, e.g. "guidance" or
    "rate") on the same ``members`` plants (:func:`perturbed_plant_params`) with the same
    sensor-noise keys — common random numbers, so that the variants differ by their parameters
    alone — all in one vmapped batch. Returns the ``SimResult``: member v·members + j is variant v
    on plant j. ``duration`` (s) defaults to the mission's scan length; the batch ends early when
    every member is done (:attr:`Mission.stop`)."""
    from mauv.sim.runner import simulate_batch

    if block == "plant" or block not in mission.params:
        raise ValueError(f"fly_variants: block {block!r}: allowed {', '.join(k for k in mission.params if k != 'plant')}")
    if members < 1 or not variants:
        raise ValueError(f"fly_variants: members = {members} (allowed ≥ 1) and {len(variants)} variants (allowed ≥ 1)")
    n = len(variants)
    params = dict(mission.params)
    plants, _ = perturbed_plant_params(mission, members, spread, seed)
    params["plant"] = jax.tree_util.tree_map(lambda a: np.concatenate([np.asarray(a)] * n), plants)
    params[block] = jax.tree_util.tree_map(lambda *a: np.stack([np.asarray(x) for x in a for _ in range(members)]),
                                           *variants)
    shared = [b.name for b in mission.system.blocks if b.name not in ("plant", block)]
    keys = jnp.concatenate([jax.random.split(jax.random.PRNGKey(seed), members)] * n)
    return simulate_batch(_branch_free(mission.system), params, mission.duration_s if duration is None else duration,
                          keys, log_every=_log_every(mission), shared=shared, stop=mission.stop)


def _branch_free(system):
    """``system`` with its world plant in branch-free mode (:func:`mauv.world.plant.world_plant_step`):
    under ``vmap`` the plant's per-vehicle branches would run both sides."""
    from mauv.sim.system import System
    from mauv.world.plant import WorldPlantBlock

    blocks = [dataclasses.replace(b, branch_free=True) if isinstance(b, WorldPlantBlock) else b for b in system.blocks]
    return System(blocks, system.connections, system.base_dt)


def run_mission_batch(mission: Mission, n: int, *, seed: int = 0, spread: float = 0.1,
                      progress: Callable[[float], None] | None = None) -> dict:
    """Fly ``n`` missions in one vmapped run (module docstring); returns per-run metrics + summary."""
    from mauv.mission.metrics import batch_summary
    from mauv.sim.runner import simulate_batch

    if n < 1 or not 0.0 <= spread < 1.0:
        raise ValueError(f"batch: n = {n} (allowed ≥ 1), spread = {spread} (allowed 0 ≤ spread < 1)")
    params = dict(mission.params)
    params["plant"], factors = perturbed_plant_params(mission, n, spread, seed)
    shared = [b.name for b in mission.system.blocks if b.name != "plant"]
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    start = _time.perf_counter()
    result = simulate_batch(_branch_free(mission.system), params, mission.duration_s, keys,
                            log_every=_log_every(mission), shared=shared, progress=progress, stop=mission.stop)
    wall = _time.perf_counter() - start
    runs = []
    failed = np.asarray(result.status.failed)
    for i in range(n):
        member = result.member(i)
        if bool(failed[i]):
            runs.append({"diverged": True, "failure": member.failure_message(), "success": False,
                         "factors": factors[i].tolist()})
        else:
            run = evaluate_run(mission, member, wall / n)
            runs.append({**run.metrics, "diverged": False, "factors": factors[i].tolist()})
    return {"runs": runs, "summary": batch_summary(runs), "wall_s": wall, "n": n, "spread": spread, "seed": seed,
            "simulated_s_per_run": simulated_s(result)}
