"""Controller blocks and operating modes (thesis §9.1–9.3, §6.4 manual mode).

Blocks (each a :class:`mauv.core.block.Block`, pure ``step``; inputs are estimator / telemetry /
guidance signals by name, never plant state — wire them with ``System`` connections):

| block | inputs | outputs |
|---|---|---|
| :class:`RateController` (250 Hz) | ``rate_setpoint`` (3), ``thrust_setpoint`` (N), ``rates`` (3), ``velocity`` (3), ``attitude`` (4), ``battery_voltage`` | ``throttle`` (n), ``wrench_request`` (4), ``wrench_achieved`` (4), ``torque_limit_low/high`` (3), ``pitch_yaw_scale``, ``rate_reference`` (3) |
| :class:`AttitudeController` (100 Hz) | ``attitude`` (4), ``rates`` (3), ``attitude_setpoint`` (4) | ``rate_setpoint`` (3), ``error_angle``, ``latched`` |
| :class:`SurgeController` (250 Hz) | ``surge_setpoint`` (m/s), ``surge_hold`` (0/1: feed-forward only, integrator frozen), ``surge_crawl`` (0/1: the crawl floor, feedback never against the feed-forward), ``velocity``, ``rates``, ``attitude``, ``battery_voltage`` | ``thrust_setpoint`` (N), ``surge_reference`` |
| :class:`ModelBasedController` (250 Hz) | ``attitude_setpoint``, ``surge_setpoint``, ``attitude``, ``rates``, ``velocity``, ``battery_voltage`` | ``throttle``, ``wrench_request``, ``wrench_achieved``, ``velocity_reference`` (4), ``pitch_yaw_scale``, ``error_angle`` |
| :class:`Px4AttitudeController` (250 Hz) | ``attitude_setpoint``, ``thrust_setpoint``, ``attitude``, ``rates``, ``velocity``, ``battery_voltage`` | same as :class:`RateController` |
| :class:`ManualRates` | ``stick`` (4: surge, roll, pitch, yaw ∈ [−1, 1]) | ``rate_setpoint``, ``thrust_setpoint``, ``surge_setpoint`` |
| :class:`Stabilised` | ``stick``, ``attitude`` | ``attitude_setpoint`` (roll/pitch from the sticks, heading integrated from the yaw stick), ``thrust_setpoint``, ``surge_setpoint`` |
| :class:`ExternalSetpoint` | ``attitude_setpoint``, ``surge_setpoint``, ``rate_feedforward``, ``surge_hold``, ``surge_crawl`` (from guidance) | the same, sanitised (normalised; a non-finite sample holds the last good one; a non-finite feed-forward, hold or crawl flag is 0) |

Modes: *manual* = ManualRates → RateController (thrust + rates from the sticks, rates scaled by
``[manual] max_rate_deg_s``, 2π rad/s in yaw as in the thesis); *stabilised* = Stabilised →
AttitudeController → RateController (thrust + attitude); *external* = ExternalSetpoint →
AttitudeController + SurgeController → RateController, or → ModelBasedController.
:func:`controller_system` returns the blocks, parameters and connections of a mode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import jax.numpy as jnp

from mauv.control import attitude as att
from mauv.control.config import ControllerSet
from mauv.control.mixer import thrust_limits
from mauv.control.model_based import model_based_init, model_based_step
from mauv.control.rate import advance_speeds, compensate, rate_init, rate_step, wrench_limits
from mauv.control.surge import surge_init, surge_step
from mauv.core import quaternion as quat
from mauv.core.block import Block
from mauv.core.pytree import pytree_dataclass, replace

Array = Any


#: Shapes of the signals the controller blocks read. Inputs are broadcast to them, so a block
#: traces with the scalar placeholders the runner uses while it resolves a feedback loop's shapes.
SHAPES = {"rate_setpoint": (3,), "thrust_setpoint": (), "rates": (3,), "velocity": (3,), "attitude": (4,),
          "battery_voltage": (), "attitude_setpoint": (4,), "surge_setpoint": (), "stick": (4,),
          "rate_feedforward": (3,), "surge_hold": (), "surge_crawl": ()}


def _shaped(inputs):
    return {k: jnp.broadcast_to(jnp.asarray(v, dtype=float), SHAPES[k]) for k, v in inputs.items()}


def _unit_quaternion(q, fallback):
    n = jnp.linalg.norm(q)
    ok = jnp.all(jnp.isfinite(q)) & (n > 1e-9)
    return jnp.where(ok, q / jnp.where(ok, n, 1.0), fallback)


@dataclass(frozen=True)
class RateController(Block):
    """Rate loop of :mod:`mauv.control.rate`. Params: :class:`~mauv.control.rate.RateParams`."""

    rate_hz: float | None = 250.0
    inputs: ClassVar[tuple[str, ...]] = ("rate_setpoint", "thrust_setpoint", "rates", "velocity", "attitude",
                                         "battery_voltage")

    def init(self, params, key):
        return rate_init(params)

    def step(self, params, state, inputs, t):
        inputs = _shaped(inputs)
        q = _unit_quaternion(inputs["attitude"], jnp.asarray([1.0, 0.0, 0.0, 0.0]))
        return rate_step(params, state, inputs["rate_setpoint"], inputs["thrust_setpoint"], inputs["rates"],
                         inputs["velocity"], q, inputs["battery_voltage"])


@dataclass(frozen=True)
class AttitudeController(Block):
    """Full or segmented attitude controller (``law``). Params: :class:`~mauv.control.attitude.AttitudeParams`."""

    rate_hz: float | None = 100.0
    law: str = "segmented"
    inputs: ClassVar[tuple[str, ...]] = ("attitude", "rates", "attitude_setpoint", "rate_feedforward")

    def __post_init__(self):
        if self.law not in ("segmented", "full"):
            raise ValueError(f"AttitudeController {self.name!r}: law must be 'segmented' or 'full', got {self.law!r}")

    def init(self, params, key):
        return att.attitude_init()

    def step(self, params, state, inputs, t):
        inputs = _shaped(inputs)
        q = _unit_quaternion(inputs["attitude"], jnp.asarray([1.0, 0.0, 0.0, 0.0]))
        q_d = _unit_quaternion(inputs["attitude_setpoint"], q)
        rates = jnp.where(jnp.isfinite(inputs["rates"]), inputs["rates"], 0.0)
        fn = att.segmented_step if self.law == "segmented" else att.full_step
        state, omega_sp, info = fn(params, state, q, q_d, rates)
        # feed-forward of the set-point's own rotation (body rad/s, e.g. a reference turning through
        # a bend): the feedback term then only corrects the error instead of lagging behind the
        # turn by ω_ff/K (docs/control.md)
        ff = jnp.where(jnp.isfinite(inputs["rate_feedforward"]), inputs["rate_feedforward"], 0.0)
        omega_sp = att.limit_rates(omega_sp + ff, params.max_rate)
        return state, {"rate_setpoint": omega_sp, "error_angle": info["error_angle"], "latched": info["latched"]}


@dataclass(frozen=True)
class SurgeController(Block):
    """Surge-velocity loop of :mod:`mauv.control.surge`. Params: :class:`~mauv.control.surge.SurgeParams`."""

    rate_hz: float | None = 250.0
    inputs: ClassVar[tuple[str, ...]] = ("surge_setpoint", "surge_hold", "surge_crawl", "velocity", "rates", "attitude",
                                         "battery_voltage")

    def init(self, params, key):
        return surge_init(params)

    def step(self, params, state, inputs, t):
        inputs = _shaped(inputs)
        q = _unit_quaternion(inputs["attitude"], jnp.asarray([1.0, 0.0, 0.0, 0.0]))
        state, force, ref = surge_step(params, state, inputs["surge_setpoint"], inputs["velocity"], inputs["rates"], q,
                                       inputs["battery_voltage"], inputs["surge_hold"], inputs["surge_crawl"])
        return state, {"thrust_setpoint": force, "surge_reference": ref}


@dataclass(frozen=True)
class ModelBasedController(Block):
    """Eq. 9.6 controller of :mod:`mauv.control.model_based`. Params: :class:`~mauv.control.model_based.ModelBasedParams`."""

    rate_hz: float | None = 250.0
    inputs: ClassVar[tuple[str, ...]] = ("attitude_setpoint", "surge_setpoint", "attitude", "rates", "velocity",
                                         "battery_voltage")

    def init(self, params, key):
        return model_based_init(params)

    def step(self, params, state, inputs, t):
        inputs = _shaped(inputs)
        q = _unit_quaternion(inputs["attitude"], jnp.asarray([1.0, 0.0, 0.0, 0.0]))
        return model_based_step(params, state, inputs["attitude_setpoint"], inputs["surge_setpoint"], q,
                                inputs["rates"], inputs["velocity"], inputs["battery_voltage"])


@pytree_dataclass
class Px4Params:
    """PX4 baseline gains K_p, K_d (3), per-axis torque clamp (3, N·m), the vehicle model for compensation
    and the same rotor reversal band as the cascade (N)."""

    kp: Array
    kd: Array
    torque_max: Array
    model: Any
    reversal_band: Array


@dataclass(frozen=True)
class Px4AttitudeController(Block):
    """PX4 ``uuv_att_control`` SO(3) PD law (baseline) → the same compensation as the rate loop."""

    rate_hz: float | None = 250.0
    inputs: ClassVar[tuple[str, ...]] = ("attitude_setpoint", "thrust_setpoint", "attitude", "rates", "velocity",
                                         "battery_voltage")

    def init(self, params, key):
        return jnp.zeros(params.model.thrusters.spin.shape, dtype=float)   # the rotors' latched spin directions

    def step(self, params, state, inputs, t):
        inputs = _shaped(inputs)
        q = _unit_quaternion(inputs["attitude"], jnp.asarray([1.0, 0.0, 0.0, 0.0]))
        q_d = _unit_quaternion(inputs["attitude_setpoint"], q)
        rates = jnp.where(jnp.isfinite(inputs["rates"]), inputs["rates"], 0.0)
        velocity = jnp.where(jnp.isfinite(inputs["velocity"]), inputs["velocity"], 0.0)
        tau = att.px4_torque(params.kp, params.kd, params.torque_max, q, q_d, rates, jnp.zeros(3))
        tp = params.model.thrusters
        v_batt = inputs["battery_voltage"]
        v_a = advance_speeds(tp, velocity, rates)
        lower, upper = wrench_limits(tp, *thrust_limits(tp, v_batt, v_a))
        surge = jnp.clip(jnp.where(jnp.isfinite(inputs["thrust_setpoint"]), inputs["thrust_setpoint"], 0.0),
                         lower[0], upper[0])
        request = jnp.clip(jnp.concatenate([jnp.reshape(surge, (1,)), tau]), lower, upper)
        mix = compensate(tp, request, v_batt, v_a, state, params.reversal_band)
        return mix.direction, {"throttle": mix.throttle, "wrench_request": request, "wrench_achieved": mix.achieved,
                       "torque_limit_low": lower[1:], "torque_limit_high": upper[1:],
                       "pitch_yaw_scale": mix.pitch_yaw_scale, "rate_reference": jnp.zeros(3)}


@pytree_dataclass
class ManualParams:
    """Stick scaling: ``max_rate`` (3, rad/s), ``max_angle`` (2, rad: roll, pitch), ``max_thrust`` (N),
    ``max_speed`` (m/s), ``dt`` (s, the block period, for the stabilised heading)."""

    max_rate: Array
    max_angle: Array
    max_thrust: Array
    max_speed: Array
    dt: Array


def _stick(s):
    return jnp.clip(jnp.where(jnp.isfinite(s), s, 0.0), -1.0, 1.0)


@dataclass(frozen=True)
class ManualRates(Block):
    """Manual mode: thrust + rates from joystick-style inputs (§9.1, Fig. 9.2)."""

    inputs: ClassVar[tuple[str, ...]] = ("stick",)

    def init(self, params, key):
        return jnp.zeros(())

    def step(self, params, state, inputs, t):
        inputs = _shaped(inputs)
        s = _stick(inputs["stick"])
        return state, {"rate_setpoint": s[1:] * params.max_rate, "thrust_setpoint": s[0] * params.max_thrust,
                       "surge_setpoint": s[0] * params.max_speed}


@dataclass(frozen=True)
class Stabilised(Block):
    """Stabilised mode: roll and pitch angles from the sticks, heading integrated from the yaw stick.

    State: (heading ψ (rad), started); ψ starts at the estimated heading.
    """

    inputs: ClassVar[tuple[str, ...]] = ("stick", "attitude")

    def init(self, params, key):
        return (jnp.zeros(()), jnp.zeros(()))

    def step(self, params, state, inputs, t):
        inputs = _shaped(inputs)
        s = _stick(inputs["stick"])
        q = _unit_quaternion(inputs["attitude"], jnp.asarray([1.0, 0.0, 0.0, 0.0]))
        heading, started = state
        heading = jnp.where(started > 0, heading, quat.to_euler(q)[2])
        heading = jnp.mod(heading + s[3] * params.max_rate[2] * params.dt + jnp.pi, 2 * jnp.pi) - jnp.pi
        q_d = quat.from_euler(s[1] * params.max_angle[0], s[2] * params.max_angle[1], heading)
        return (heading, jnp.ones(())), {"attitude_setpoint": q_d, "thrust_setpoint": s[0] * params.max_thrust,
                                          "surge_setpoint": s[0] * params.max_speed, "rate_feedforward": jnp.zeros(3)}


@dataclass(frozen=True)
class ExternalSetpoint(Block):
    """External set-points (guidance): attitude (4), surge speed (m/s), rate feed-forward (3), the
    surge hold and the crawl floor (0/1 each, :mod:`mauv.control.surge`), sanitised; state: last
    good sample."""

    inputs: ClassVar[tuple[str, ...]] = ("attitude_setpoint", "surge_setpoint", "rate_feedforward", "surge_hold",
                                         "surge_crawl")

    def init(self, params, key):
        return (jnp.asarray([1.0, 0.0, 0.0, 0.0]), jnp.zeros(()))

    def step(self, params, state, inputs, t):
        inputs = _shaped(inputs)
        last_q, last_u = state
        q = _unit_quaternion(inputs["attitude_setpoint"], last_q)
        u = jnp.where(jnp.isfinite(inputs["surge_setpoint"]), inputs["surge_setpoint"], last_u)
        ff = jnp.where(jnp.isfinite(inputs["rate_feedforward"]), inputs["rate_feedforward"], 0.0)
        hold = jnp.where(jnp.isfinite(inputs["surge_hold"]), inputs["surge_hold"], 0.0)
        crawl = jnp.where(jnp.isfinite(inputs["surge_crawl"]), inputs["surge_crawl"], 0.0)
        return (q, u), {"attitude_setpoint": q, "surge_setpoint": u, "rate_feedforward": ff, "surge_hold": hold,
                        "surge_crawl": crawl}


def manual_params(ctrl: ControllerSet, dt: float) -> ManualParams:
    """Stick scaling from a controller's ``[manual]`` table; max thrust = full forward surge at mid charge."""
    import numpy as np

    from mauv.control.config import _nominal_limits

    m = ctrl.manual
    return ManualParams(max_rate=np.radians(np.asarray(m.max_rate_deg_s)), max_angle=np.radians(np.asarray(m.max_angle_deg)),
                        max_thrust=np.asarray(m.max_thrust_fraction * _nominal_limits(ctrl.vehicle)[0]),
                        max_speed=np.asarray(ctrl.config.surge.max_speed_m_s), dt=np.asarray(dt))


#: Default names of the signals the controllers read (estimator and telemetry blocks).
DEFAULT_SOURCES = {
    "attitude": "estimator.attitude",
    "rates": "estimator.rates",
    "velocity": "estimator.velocity",
    "battery_voltage": "telemetry.battery_voltage",
    "stick": "joystick.stick",
    "guidance_attitude": "guidance.attitude_setpoint",
    "guidance_surge": "guidance.surge_setpoint",
    "guidance_rate_feedforward": "guidance.rate_feedforward",
    "guidance_surge_hold": "guidance.surge_hold",
    "guidance_surge_crawl": "guidance.surge_crawl",
}


def controller_system(ctrl: ControllerSet, mode: str, law: str | None = None, sources: dict[str, str] | None = None,
                      plant: str = "plant"):
    """Blocks, params and connections of one mode, feeding ``<plant>.throttle``.

    ``mode``: 'manual' (thrust + rates), 'stabilised' (thrust + attitude from the sticks),
    'external' (attitude + surge from guidance, cascade), 'model_based' (external set-points into
    the eq. 9.6 controller) or 'px4' (external set-points into the PX4 baseline). ``law``:
    'segmented' or 'full' (default: the file's ``attitude.law``). ``sources`` overrides
    :data:`DEFAULT_SOURCES`.
    """
    src = dict(DEFAULT_SOURCES, **(sources or {}))
    law = law or ctrl.config.attitude.law
    rate_hz, att_hz = ctrl.config.loop.rate_hz, ctrl.config.loop.attitude_hz
    est = {k: src[k] for k in ("attitude", "rates", "velocity", "battery_voltage")}
    blocks: list[Block] = []
    params: dict[str, Any] = {}
    conn: dict[str, str] = {}

    def wire(block, names):
        for name in names:
            conn[f"{block}.{name}"] = est[name]

    if mode in ("manual", "stabilised"):
        if mode == "manual":
            blocks.append(ManualRates("manual", rate_hz=att_hz))
            params["manual"] = manual_params(ctrl, 1.0 / att_hz)
            conn["manual.stick"] = src["stick"]
            conn["rate.rate_setpoint"] = "manual.rate_setpoint"
        else:
            blocks.append(Stabilised("manual", rate_hz=att_hz))
            params["manual"] = manual_params(ctrl, 1.0 / att_hz)
            conn["manual.stick"] = src["stick"]
            conn["manual.attitude"] = src["attitude"]
            blocks.append(AttitudeController("attitude", rate_hz=att_hz, law=law))
            params["attitude"] = ctrl.attitude
            wire("attitude", ("attitude", "rates"))
            conn["attitude.attitude_setpoint"] = "manual.attitude_setpoint"
            conn["attitude.rate_feedforward"] = "manual.rate_feedforward"
            conn["rate.rate_setpoint"] = "attitude.rate_setpoint"
        conn["rate.thrust_setpoint"] = "manual.thrust_setpoint"
    elif mode in ("external", "model_based", "px4"):
        blocks.append(ExternalSetpoint("setpoint", rate_hz=att_hz))
        params["setpoint"] = None
        conn["setpoint.attitude_setpoint"] = src["guidance_attitude"]
        conn["setpoint.surge_setpoint"] = src["guidance_surge"]
        conn["setpoint.rate_feedforward"] = src["guidance_rate_feedforward"]
        conn["setpoint.surge_hold"] = src["guidance_surge_hold"]
        conn["setpoint.surge_crawl"] = src["guidance_surge_crawl"]
        if mode == "model_based":
            blocks.append(ModelBasedController("model_based", rate_hz=rate_hz))
            mb = ctrl.model_based
            params["model_based"] = mb if mb.law == law else replace(mb, law=law)
            wire("model_based", ("attitude", "rates", "velocity", "battery_voltage"))
            conn["model_based.attitude_setpoint"] = "setpoint.attitude_setpoint"
            conn["model_based.surge_setpoint"] = "setpoint.surge_setpoint"
            conn[f"{plant}.throttle"] = "model_based.throttle"
            return blocks, params, conn
        blocks.append(SurgeController("surge", rate_hz=rate_hz))
        params["surge"] = ctrl.surge
        wire("surge", ("velocity", "rates", "attitude", "battery_voltage"))
        conn["surge.surge_setpoint"] = "setpoint.surge_setpoint"
        conn["surge.surge_hold"] = "setpoint.surge_hold"
        conn["surge.surge_crawl"] = "setpoint.surge_crawl"
        if mode == "px4":
            blocks.append(Px4AttitudeController("rate", rate_hz=rate_hz))
            params["rate"] = Px4Params(kp=ctrl.px4_kp, kd=ctrl.px4_kd, torque_max=ctrl.px4_torque_max, model=ctrl.vehicle,
                                       reversal_band=ctrl.rate.reversal_band)
            wire("rate", ("attitude", "rates", "velocity", "battery_voltage"))
            conn["rate.attitude_setpoint"] = "setpoint.attitude_setpoint"
            conn["rate.thrust_setpoint"] = "surge.thrust_setpoint"
            conn[f"{plant}.throttle"] = "rate.throttle"
            return blocks, params, conn
        blocks.append(AttitudeController("attitude", rate_hz=att_hz, law=law))
        params["attitude"] = ctrl.attitude
        wire("attitude", ("attitude", "rates"))
        conn["attitude.attitude_setpoint"] = "setpoint.attitude_setpoint"
        conn["attitude.rate_feedforward"] = "setpoint.rate_feedforward"
        conn["rate.rate_setpoint"] = "attitude.rate_setpoint"
        conn["rate.thrust_setpoint"] = "surge.thrust_setpoint"
    else:
        raise ValueError(f"mode must be one of manual, stabilised, external, model_based, px4; got {mode!r}")
    blocks.append(RateController("rate", rate_hz=rate_hz))
    params["rate"] = ctrl.rate
    wire("rate", ("rates", "velocity", "attitude", "battery_voltage"))
    conn[f"{plant}.throttle"] = "rate.throttle"
    return blocks, params, conn
