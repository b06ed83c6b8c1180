"""Controller configuration files (``mauv/data/controllers/<name>.toml``) and the gains derived from them.

A controller file holds the *design targets* — closed-loop time constants, limits, loop rates,
latch band — never hand-picked gains (unless a ``[rate.gains_override]`` table asks for them, which
is meant for experiments and is checked like everything else). :func:`build_controller` derives
every gain with :mod:`mauv.control.tuning` from the targets and the vehicle design the file names,
then checks the linearised closed loops: an unstable loop gives an
:class:`~mauv.control.tuning.UnstableLoopWarning` naming the offending poles. Targets that no PID
can reach, or time constants below the rotor lag, are :class:`~mauv.io.config.ConfigError` s naming
the file, the key, the value and what is allowed.

Axis order in every 3-vector: roll, pitch, yaw (body x, y, z).
"""

from __future__ import annotations

import importlib.resources
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import jax
import numpy as np
from pydantic import Field

from mauv.control import tuning
from mauv.control.attitude import AttitudeParams
from mauv.control.mixer import thrust_limits
from mauv.control.model_based import ModelBasedParams
from mauv.control.rate import PIDParams, RateParams, wrench_limits
from mauv.control.surge import SurgeParams
from mauv.io.config import StrictModel, load_toml, raise_problems
from mauv.vehicle import battery
from mauv.vehicle.design import build_params, load_design
from mauv.vehicle.params import VehicleParams

PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
PosVec3 = Annotated[list[PosFloat], Field(min_length=3, max_length=3)]
NonNegVec3 = Annotated[list[NonNegFloat], Field(min_length=3, max_length=3)]


class LoopRates(StrictModel):
    rate_hz: float = Field(250.0, gt=0)
    attitude_hz: float = Field(100.0, gt=0)


class Trim(StrictModel):
    """Linearisation point of the axis models (tuning step 1)."""

    surge_m_s: float = Field(0.0, ge=0)
    rates_rad_s: NonNegVec3 = [0.0, 0.0, 0.0]


class GainsOverride(StrictModel):
    kp: Vec3
    ki: Vec3
    kd: Vec3


class RateConfig(StrictModel):
    time_constant_s: PosVec3
    integral_time_constant_s: PosVec3
    derivative_cutoff_hz: float = Field(40.0, gt=0)
    integrator_limit_fraction: float = Field(0.3, ge=0, le=1)
    setpoint_deadband_rad_s: float = Field(0.01, ge=0)
    gate_on_setpoint: bool = True
    restoring_compensation: bool = True
    interpolate_setpoint: bool = True
    reversal_band_n: float = Field(0.0, ge=0)
    gains_override: GainsOverride | None = None


class AttitudeConfig(StrictModel):
    law: Literal["segmented", "full"] = "segmented"
    time_constant_s: PosVec3
    max_rate_deg_s: PosVec3
    latch_on_deg: float = Field(170.0, gt=90, lt=180)
    latch_off_deg: float = Field(150.0, gt=0, lt=180)
    rate_threshold_deg_s: float = Field(10.0, ge=0)
    roll_weight: float = Field(1.0, ge=0, le=1)


class SurgeConfig(StrictModel):
    time_constant_s: float = Field(gt=0)
    integral_time_constant_s: float = Field(gt=0)
    max_speed_m_s: float = Field(gt=0)
    derivative_cutoff_hz: float = Field(10.0, gt=0)
    integrator_limit_fraction: float = Field(0.3, ge=0, le=1)
    setpoint_deadband_m_s: float = Field(0.01, ge=0)


class ManualConfig(StrictModel):
    """Joystick scaling: sticks in [−1, 1] → rates, angles, thrust (the thesis uses 2π rad/s in yaw)."""

    max_rate_deg_s: PosVec3 = [180.0, 180.0, 360.0]
    max_angle_deg: Annotated[list[Annotated[float, Field(gt=0, le=90)]], Field(min_length=2, max_length=2)] = [45.0, 60.0]
    max_thrust_fraction: float = Field(1.0, gt=0, le=1)


class ControllerConfig(StrictModel):
    design: str
    loop: LoopRates = LoopRates()
    trim: Trim = Trim()
    rate: RateConfig
    attitude: AttitudeConfig
    surge: SurgeConfig
    manual: ManualConfig = ManualConfig()


@dataclass(frozen=True)
class ControllerSet:
    """Everything derived from one controller file: parameter pytrees and the design record.

    ``report`` (plain dict): axis models, gains, discrete poles and margins per loop.
    """

    config: ControllerConfig
    vehicle: VehicleParams
    rate: RateParams
    attitude: AttitudeParams
    surge: SurgeParams
    model_based: ModelBasedParams
    px4_kp: np.ndarray
    px4_kd: np.ndarray
    px4_torque_max: np.ndarray
    manual: ManualConfig
    report: dict[str, Any]


def controllers_dir():
    return importlib.resources.files("mauv").joinpath("data", "controllers")


def load_config(name_or_path: str | Path) -> tuple[ControllerConfig, str]:
    """Read and validate a controller file: a shipped name ('r1', 'r2') or a path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = Path(str(controllers_dir().joinpath(f"{name_or_path}.toml")))
    return load_toml(path, ControllerConfig), str(path)


def load_controller(name_or_path: str | Path, vehicle: VehicleParams | None = None) -> ControllerSet:
    """Load a controller file and derive its gains for ``vehicle`` (default: the design it names)."""
    cfg, source = load_config(name_or_path)
    return build_controller(cfg, vehicle, source)


def _nominal_limits(vp: VehicleParams):
    """Per-axis wrench limits [X, K, M, N] at the pack's mid-charge open-circuit voltage, at rest."""
    tp = jax.tree_util.tree_map(np.asarray, vp.thrusters)
    v = float(battery.open_circuit_voltage(vp.battery, 0.5))
    lo, hi = wrench_limits(tp, *thrust_limits(tp, v, np.zeros(tp.spin.shape[-1])))
    return np.minimum(np.abs(np.asarray(lo)), np.asarray(hi))


def build_controller(cfg: ControllerConfig, vehicle: VehicleParams | None = None, source: str = "<controller>") -> ControllerSet:
    """Derive all controller parameters from the design targets (see the module docstring)."""
    vp = vehicle if vehicle is not None else build_params(load_design(cfg.design))
    vp = jax.tree_util.tree_map(np.asarray, vp)
    models = tuning.axis_models(vp, cfg.trim.surge_m_s, cfg.trim.rates_rad_s)
    tau_m = models["roll"].rotor_time_constant
    problems = []
    for key, values in (("rate.time_constant_s", cfg.rate.time_constant_s),
                        ("surge.time_constant_s", (cfg.surge.time_constant_s,))):
        for i, t in enumerate(values):
            if not t > tau_m:
                problems.append((f"{key}[{i}]" if len(values) > 1 else key, t,
                                 f"must exceed the rotor time constant {tau_m:g} s (closed loop = reference model + rotor lag)"))
    for i, (ta, t) in enumerate(zip(cfg.attitude.time_constant_s, cfg.rate.time_constant_s)):
        if not ta >= 2.0 * t:
            problems.append((f"attitude.time_constant_s[{i}]", ta,
                             f">= 2 x rate.time_constant_s[{i}] = {2 * t:g} s (cascade damping >= 0.71)"))
    if not cfg.attitude.latch_off_deg < cfg.attitude.latch_on_deg:
        problems.append(("attitude.latch_off_deg", cfg.attitude.latch_off_deg,
                         f"< attitude.latch_on_deg = {cfg.attitude.latch_on_deg} (hysteresis band)"))
    raise_problems(source, problems)

    dt_rate, dt_att = 1.0 / cfg.loop.rate_hz, 1.0 / cfg.loop.attitude_hz
    limits = _nominal_limits(vp)
    report: dict[str, Any] = {"source": source, "design": cfg.design, "axes": {}}
    gains = []
    for i, axis in enumerate(("roll", "pitch", "yaw")):
        t, ti = cfg.rate.time_constant_s[i], cfg.rate.integral_time_constant_s[i]
        try:
            g = tuning.place_pid(models[axis], t, ti)
        except ValueError as exc:
            raise_problems(source, [(f"rate.time_constant_s[{i}]", t, str(exc))])
        gains.append(g)
    if cfg.rate.gains_override is not None:
        o = cfg.rate.gains_override
        gains = [tuning.AxisGains(o.kp[i], o.ki[i], o.kd[i]) for i in range(3)]
    for i, axis in enumerate(("roll", "pitch", "yaw")):
        g, m = gains[i], models[axis]
        poles = tuning.check_rate_loop(m, g, dt_rate, cfg.rate.derivative_cutoff_hz, source=f"{source}: ")
        k_att = 1.0 / cfg.attitude.time_constant_s[i]
        att_poles = tuning.check_attitude_loop(axis, k_att, cfg.rate.time_constant_s[i], tau_m, dt_att, source=f"{source}: ")
        report["axes"][axis] = {
            "inertia": m.inertia, "damping": m.damping, "stiffness": m.stiffness,
            "open_loop_time_constant_s": m.open_loop_time_constant,
            "time_constant_s": cfg.rate.time_constant_s[i], "kp": g.kp, "ki": g.ki, "kd": g.kd,
            "rate_poles_max_abs": float(np.max(np.abs(poles))),
            "margins": tuning.loop_margins(m, g, dt_rate, cfg.rate.derivative_cutoff_hz),
            "attitude_gain": k_att, "attitude_poles_max_abs": float(np.max(np.abs(att_poles))),
        }
    surge_model = models["surge"]
    try:
        gs = tuning.place_pid(surge_model, cfg.surge.time_constant_s, cfg.surge.integral_time_constant_s)
    except ValueError as exc:
        raise_problems(source, [("surge.time_constant_s", cfg.surge.time_constant_s, str(exc))])
    sp = tuning.check_rate_loop(surge_model, gs, dt_rate, cfg.surge.derivative_cutoff_hz, source=f"{source}: ")
    report["axes"]["surge"] = {"inertia": surge_model.inertia, "damping": surge_model.damping,
                               "time_constant_s": cfg.surge.time_constant_s, "kp": gs.kp, "ki": gs.ki, "kd": gs.kd,
                               "rate_poles_max_abs": float(np.max(np.abs(sp))),
                               "margins": tuning.loop_margins(surge_model, gs, dt_rate, cfg.surge.derivative_cutoff_hz)}

    t_rate = np.asarray(cfg.rate.time_constant_s)
    inertia = np.array([models[a].inertia for a in ("roll", "pitch", "yaw")])
    rate_pid = PIDParams(
        kp=np.array([g.kp for g in gains]), ki=np.array([g.ki for g in gains]), kd=np.array([g.kd for g in gains]),
        ref_time_constant=t_rate - tau_m, lag_time_constant=np.full(3, tau_m), inertia=inertia,
        integrator_limit=cfg.rate.integrator_limit_fraction * limits[1:],
        derivative_coefficient=np.full(3, tuning.derivative_filter_coefficient(cfg.rate.derivative_cutoff_hz, dt_rate)),
        setpoint_deadband=np.full(3, cfg.rate.setpoint_deadband_rad_s),
        gate_on_setpoint=np.full(3, float(cfg.rate.gate_on_setpoint)), dt=np.asarray(dt_rate),
    )
    rate = RateParams(pid=rate_pid, model=vp, restoring_compensation=np.asarray(float(cfg.rate.restoring_compensation)),
                      setpoint_hold=np.asarray(dt_att if cfg.rate.interpolate_setpoint else 0.0),
                      reversal_band=np.asarray(cfg.rate.reversal_band_n))
    surge_pid = PIDParams(
        kp=np.array([gs.kp]), ki=np.array([gs.ki]), kd=np.array([gs.kd]),
        ref_time_constant=np.array([cfg.surge.time_constant_s - tau_m]), lag_time_constant=np.array([tau_m]), inertia=np.array([surge_model.inertia]),
        integrator_limit=np.array([cfg.surge.integrator_limit_fraction * limits[0]]),
        derivative_coefficient=np.array([tuning.derivative_filter_coefficient(cfg.surge.derivative_cutoff_hz, dt_rate)]),
        setpoint_deadband=np.array([cfg.surge.setpoint_deadband_m_s]), gate_on_setpoint=np.array([1.0]),
        dt=np.asarray(dt_rate),
    )
    surge = SurgeParams(pid=surge_pid, model=vp, max_speed=np.asarray(cfg.surge.max_speed_m_s))
    k_att = 1.0 / np.asarray(cfg.attitude.time_constant_s)
    attitude = AttitudeParams(
        gains=k_att, max_rate=np.radians(np.asarray(cfg.attitude.max_rate_deg_s)),
        latch_on=np.asarray(np.radians(cfg.attitude.latch_on_deg)), latch_off=np.asarray(np.radians(cfg.attitude.latch_off_deg)),
        rate_threshold=np.asarray(np.radians(cfg.attitude.rate_threshold_deg_s)), roll_weight=np.asarray(cfg.attitude.roll_weight),
    )
    # model-based: K_s = M_jj / T_j, checked as a P rate loop (ṡ dynamics with the rotor lag)
    t_mb = np.concatenate([[cfg.surge.time_constant_s], t_rate])
    m_diag = np.array([surge_model.inertia, *inertia])
    ks = m_diag / t_mb
    for j, axis in enumerate(("surge", "roll", "pitch", "yaw")):
        tuning.check_rate_loop(models[axis], tuning.AxisGains(float(ks[j]), 0.0, 0.0), dt_rate,
                               cfg.rate.derivative_cutoff_hz, source=f"{source}: model-based ")
    model_based = ModelBasedParams(model=vp, attitude=attitude, sliding_gain=ks, ref_time_constant=t_mb - tau_m,
                                   max_speed=np.asarray(cfg.surge.max_speed_m_s), dt=np.asarray(dt_rate),
                                   reversal_band=np.asarray(cfg.rate.reversal_band_n), law=cfg.attitude.law)
    # PX4 baseline with the same linear poles as the cascade: J s² + (J/T) s + J/(T T_att)
    d = np.array([models[a].damping for a in ("roll", "pitch", "yaw")])
    px4_kd = np.maximum(inertia / t_rate - d, 0.0)
    px4_kp = inertia / (t_rate * np.asarray(cfg.attitude.time_constant_s))
    report["model_based_sliding_gain"] = ks.tolist()
    report["px4"] = {"kp": px4_kp.tolist(), "kd": px4_kd.tolist()}
    return ControllerSet(config=cfg, vehicle=vp, rate=rate, attitude=attitude, surge=surge, model_based=model_based,
                         px4_kp=px4_kp, px4_kd=px4_kd, px4_torque_max=limits[1:], manual=cfg.manual, report=report)
