"""Software-in-the-loop (SITL) closed loop: plant → sensors → estimators → controller → plant.

The controller reads only estimator and telemetry outputs (thesis §6.4 SITL, ch. 9 figures 9.8–9.10).
Block order (one base tick of 1 ms): ``guidance`` (set-point source) → ``plant`` (RK4, 1 kHz) →
sensors (:func:`mauv.sensors.suite.sensor_blocks`: ``imu``, ``mag``, ``depth``, ``position``,
``telemetry``) → ``ekf`` (:class:`~mauv.estimation.attitude.AttitudeEKF`, velocity-aided) →
``nav`` (:class:`~mauv.estimation.velocity.VelocityEstimator`) → the controller blocks of
:func:`mauv.control.modes.controller_system`. The controller's throttles reach the plant one base
tick later (the plant precedes the controller in the list, so it reads the held value): a 1 ms
transport delay on top of the loop periods. Nothing reads a ``plant.*`` signal except the sensors;
the runner's log of the plant outputs is the evaluation tap.

Set-points are data here, not a scenario TOML: :mod:`mauv.sim.scenario` rows carry throttles or
open-loop commands only. A :class:`SetpointSchedule` holds breakpoints ``times`` (K,), Euler
angles (K, 3: roll, pitch, yaw, rad, ZYX), surge speed (K,) and sticks (K, 4: surge, roll, pitch,
yaw ∈ [−1, 1]), linearly interpolated in time (a ramp-step is two breakpoints); the attitude
set-point is ``quat.from_euler`` of the interpolated angles, so a yaw ramp from 0 to π moves the
set-point continuously along the commanded direction. Shipped schedules (:data:`SCENARIOS`, all
6 s so every scenario of one controller reuses one compiled scan):

- ``ramp_step`` (Fig. 9.8): yaw 180° + pitch 45°, ramped over 0.2 s from t = 0.5 s, zero surge;
- ``mixed`` (Fig. 9.10, "mixed attitude set-points"): roll/pitch/yaw 20°/−30°/90° at 0.5 s,
  −15°/20°/−45° at 2.5 s, level at 4.5 s, each ramped over 0.2 s;
- ``joystick_yaw`` (Fig. 9.9): manual-mode yaw stick 0.5 (180 °/s at the r1 2π rad/s scale) from
  0.5 s, −0.5 from 2.5 s, 0 from 4.5 s, 0.1 s stick ramps (the thesis figure is not readable in the
  source text; the amplitudes are this module's choice);
- ``joystick_mixed``: manual-mode roll 0.3 / pitch 0.4 / yaw 0.3 sticks, sign changes every 2 s.

The thesis figures' exact set-point values are not recoverable from the dissertation text (the
figures are images); only the 180° + 45° ramp-step is stated in §9.3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import jax.numpy as jnp
import numpy as np

from mauv.core import quaternion as quat
from mauv.core.block import Block
from mauv.core.pytree import pytree_dataclass

PLANT_RATE_HZ = 1000.0
DURATION_S = 6.0
#: Breakpoints per schedule: every schedule is padded to this many rows (one compiled shape).
ROWS = 8

#: (t_s, roll_deg, pitch_deg, yaw_deg) rows of the attitude scenarios; the first row is t = 0.
_ATTITUDE_ROWS = {
    "ramp_step": ((0.0, 0, 0, 0), (0.5, 0, 0, 0), (0.7, 0, 45, 180)),
    "mixed": ((0.0, 0, 0, 0), (0.5, 0, 0, 0), (0.7, 20, -30, 90), (2.5, 20, -30, 90), (2.7, -15, 20, -45),
              (4.5, -15, 20, -45), (4.7, 0, 0, 0)),
}
#: (t_s, surge, roll, pitch, yaw) stick rows of the manual-mode scenarios.
_STICK_ROWS = {
    "joystick_yaw": ((0.0, 0, 0, 0, 0), (0.5, 0, 0, 0, 0), (0.6, 0, 0, 0, 0.5), (2.5, 0, 0, 0, 0.5),
                     (2.6, 0, 0, 0, -0.5), (4.5, 0, 0, 0, -0.5), (4.6, 0, 0, 0, 0)),
    "joystick_mixed": ((0.0, 0, 0, 0, 0), (0.5, 0, 0, 0, 0), (0.6, 0, 0.3, 0.4, 0.3), (2.5, 0, 0.3, 0.4, 0.3),
                       (2.6, 0, -0.3, -0.4, 0.3), (4.5, 0, -0.3, -0.4, 0.3), (4.6, 0, 0, 0, 0)),
}
SCENARIOS = tuple(_ATTITUDE_ROWS) + tuple(_STICK_ROWS)
#: Controllers the SITL can fly: name → (controller_system mode, law).
CONTROLLERS = {
    "segmented": ("external", "segmented"),
    "full": ("external", "full"),
    "model_based": ("model_based", None),
    "px4": ("px4", None),
    "manual": ("manual", None),
}
#: The controllers that fly attitude set-points (all but the manual mode).
ATTITUDE_CONTROLLERS = tuple(name for name in CONTROLLERS if name != "manual")


@pytree_dataclass
class SetpointSchedule:
    """Breakpoints ``times`` (K,) s; ``euler`` (K, 3) rad; ``surge`` (K,) m/s; ``stick`` (K, 4)."""

    times: Any
    euler: Any
    surge: Any
    stick: Any


@dataclass(frozen=True)
class SetpointSource(Block):
    """Guidance / joystick source: linearly interpolated set-points of a :class:`SetpointSchedule`.

    Outputs ``attitude_setpoint`` (4, body→NED), ``surge_setpoint`` (m/s), ``stick`` (4), the
    plant's external ``wrench`` (6, zero: open water), ``rate_feedforward`` (3, zero) and
    ``surge_hold`` and ``surge_crawl`` (0: the surge loop always closed, no crawl floor).
    """

    inputs: ClassVar[tuple[str, ...]] = ()

    def init(self, params, key):
        return ()

    def step(self, params: SetpointSchedule, state, inputs, t):
        def interp(column):
            return jnp.interp(t, params.times, column)

        euler = jnp.stack([interp(params.euler[:, i]) for i in range(3)])
        stick = jnp.stack([interp(params.stick[:, i]) for i in range(4)])
        return state, {"attitude_setpoint": quat.from_euler(euler[0], euler[1], euler[2]),
                       "surge_setpoint": interp(params.surge), "stick": stick, "wrench": jnp.zeros(6),
                       "rate_feedforward": jnp.zeros(3), "surge_hold": jnp.zeros(()), "surge_crawl": jnp.zeros(())}


def schedule(name: str) -> tuple[SetpointSchedule, np.ndarray]:
    """The :class:`SetpointSchedule` of a shipped scenario and its set-point change times (s).

    A change time is the start of a ramp (a row whose values differ from the next row's).
    """
    if name in _ATTITUDE_ROWS:
        rows = np.array(_ATTITUDE_ROWS[name], float)
        values = rows[:, 1:]
        euler, stick = np.radians(values), np.zeros((len(rows), 4))
    elif name in _STICK_ROWS:
        rows = np.array(_STICK_ROWS[name], float)
        values = rows[:, 1:]
        euler, stick = np.zeros((len(rows), 3)), values
    else:
        raise ValueError(f"unknown SITL scenario {name!r}: allowed {', '.join(SCENARIOS)}")
    times = rows[:, 0]
    changes = np.array([times[i] for i in range(len(rows) - 1) if np.any(values[i + 1] != values[i])])
    pad = ROWS - len(rows)
    if pad < 0:
        raise ValueError(f"scenario {name!r} has {len(rows)} rows, more than ROWS = {ROWS}")
    # pad with rows past the end of the run (held values; keeps every schedule the same shape)
    times = np.concatenate([times, DURATION_S + 1.0 + np.arange(pad)])
    euler = np.concatenate([euler, np.repeat(euler[-1:], pad, 0)])
    stick = np.concatenate([stick, np.repeat(stick[-1:], pad, 0)])
    return SetpointSchedule(times=times, euler=euler, surge=np.zeros(ROWS), stick=stick), changes


def is_manual(scenario: str) -> bool:
    return scenario in _STICK_ROWS


#: Signal names of the estimator outputs the controller reads (see the module docstring); the
#: guidance's set-points keep the names of :data:`mauv.control.modes.DEFAULT_SOURCES`.
SITL_SOURCES = {
    "attitude": "ekf.attitude",
    "rates": "ekf.rates",
    "velocity": "nav.velocity",
    "battery_voltage": "telemetry.battery_voltage",
    "stick": "guidance.stick",
}


#: Estimator outputs a guidance block may read (its inputs by name; never the plant's state).
GUIDANCE_SOURCES = {
    "position": "nav.position",
    "position_std": "nav.position_std",
    "position_std_max": "nav.position_std_max",
    "landmarks": "nav.landmarks_accepted",
    "velocity": "nav.velocity",
    "attitude": "ekf.attitude",
    "rates": "ekf.rates",
}


def sitl_system(vehicle, suite, ctrl, controller: str = "segmented", setpoints: SetpointSchedule | None = None, *,
                plant: Block | None = None, plant_params: Any = None, guidance: Block | None = None,
                guidance_params: Any = None):
    """The SITL :class:`~mauv.sim.system.System` and its parameters (all blocks, plant included).

    ``vehicle``: the PLANT's :class:`~mauv.vehicle.params.VehicleParams` (may differ from the
    controller's model ``ctrl.vehicle``, as in the Monte-Carlo batch); ``suite``: a
    :class:`~mauv.sensors.suite.SensorSuite`; ``ctrl``: a
    :class:`~mauv.control.config.ControllerSet`; ``controller``: a key of :data:`CONTROLLERS`;
    ``setpoints``: the guidance schedule (default: hold level, zero sticks). The estimators use
    the controller's nominal vehicle model (``ctrl.vehicle``), never the plant's.

    Missions swap two blocks: ``plant`` (a block named "plant" with the :class:`PlantBlock`
    inputs and outputs, e.g. the world-aware plant, with its ``plant_params``; default the
    open-water plant with ``vehicle``) and ``guidance`` (a block named "guidance" with the
    :class:`SetpointSource` outputs, with ``guidance_params``; default the ``setpoints`` schedule).
    Its ``wrench`` output feeds the plant's external wrench.
    """
    from mauv.control.modes import controller_system
    from mauv.estimation.attitude import AttitudeEKF, attitude_connections, suite_attitude_params
    from mauv.estimation.velocity import VelocityEstimator, VelocityTuning, suite_velocity_params, velocity_connections
    from mauv.sensors.suite import sensor_blocks
    from mauv.sim.system import System
    from mauv.vehicle.block import PlantBlock

    if controller not in CONTROLLERS:
        raise ValueError(f"controller {controller!r}: allowed {', '.join(CONTROLLERS)}")
    mode, law = CONTROLLERS[controller]
    n = len(np.asarray(vehicle.thrusters.spin))
    sensors, params, connections = sensor_blocks(suite, n, PLANT_RATE_HZ)
    names = {b.name for b in sensors}
    use_depth, use_position = "depth" in names, "position" in names
    imu_rate = suite.imu.rate_hz
    ekf = AttitudeEKF("ekf", rate_hz=imu_rate, aided=True)
    nav = VelocityEstimator("nav", rate_hz=imu_rate, use_depth=use_depth, use_position=use_position)
    ctrl_blocks, ctrl_params, ctrl_conn = controller_system(ctrl, mode, law=law, sources=SITL_SOURCES)
    connections = {
        "plant.wrench": "guidance.wrench",
        **connections,
        **attitude_connections("ekf", velocity="nav"),
        **velocity_connections("nav", attitude="ekf", depth="depth" if use_depth else None,
                               position="position" if use_position else None),
        **ctrl_conn,
    }
    if plant is None:
        plant, plant_params = PlantBlock("plant", rate_hz=PLANT_RATE_HZ), vehicle
    if guidance is None:
        guidance = SetpointSource("guidance")
        guidance_params = setpoints if setpoints is not None else SetpointSchedule(
            times=np.array([0.0, 1.0]), euler=np.zeros((2, 3)), surge=np.zeros(2), stick=np.zeros((2, 4)))
    if (plant.name, guidance.name) != ("plant", "guidance"):
        raise ValueError(f"the plant and guidance blocks must be named 'plant' and 'guidance', got "
                         f"{plant.name!r} and {guidance.name!r}")
    unknown = [name for name in guidance.inputs if name not in GUIDANCE_SOURCES]
    if unknown:
        raise ValueError(f"guidance inputs {unknown}: the SITL offers {', '.join(GUIDANCE_SOURCES)}")
    connections.update({f"guidance.{name}": GUIDANCE_SOURCES[name] for name in guidance.inputs})
    system = System([guidance, plant, *sensors, ekf, nav, *ctrl_blocks], connections, 1.0 / PLANT_RATE_HZ)
    params = {"guidance": guidance_params, "plant": plant_params, **params,
              "ekf": suite_attitude_params(suite),
              "nav": suite_velocity_params(suite, ctrl.vehicle, VelocityTuning()),
              **ctrl_params}
    return system, params


def controller_inputs_from_plant(system) -> list[str]:
    """Connections of non-sensor blocks that read a ``plant.*`` signal (must be empty in SITL)."""
    sensor_names = {"imu", "mag", "depth", "position", "telemetry"}
    return [k for k, v in system.connections.items()
            if v.startswith("plant.") and k.split(".")[0] not in sensor_names]


def attitude_error_deg(q_true, q_ref) -> np.ndarray:
    """Rotation angle between body→NED quaternions (deg): 2·acos|⟨q, q_d⟩| (NumPy, broadcasts)."""
    dot = np.abs(np.sum(np.asarray(q_true) * np.asarray(q_ref), axis=-1))
    return np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))


def setpoint_euler(sched: SetpointSchedule, t) -> np.ndarray:
    """Interpolated set-point Euler angles (…, 3) rad at times ``t`` (NumPy mirror of the block)."""
    return np.stack([np.interp(t, np.asarray(sched.times), np.asarray(sched.euler)[:, i]) for i in range(3)], -1)


def setpoint_quaternion(sched: SetpointSchedule, t) -> np.ndarray:
    e = setpoint_euler(sched, t)
    return np.asarray(quat.from_euler(e[..., 0], e[..., 1], e[..., 2]))


def wrap(angle):
    return (np.asarray(angle) + math.pi) % (2 * math.pi) - math.pi
