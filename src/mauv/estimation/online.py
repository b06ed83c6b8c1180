"""On-line parameter estimation in the loop (thesis §5.6): estimator block, monitor, runs.

:class:`ParameterEstimator` is a :class:`~mauv.core.block.Block` that runs the hybrid EKF of
:mod:`mauv.estimation.hybrid_ekf` on the parameter-augmented vehicle model of
:mod:`mauv.estimation.parameters`. It sits in the system beside the plant and the sensor blocks
and reads only sensor outputs (the SITL rule): IMU, magnetometer, depth, position fixes and the
ESC telemetry (rotor speeds, bus voltage), plus the actuator command that the vehicle's own
controller (here the excitation source) sends to the ESCs — the autopilot knows its commands.
A new sample is detected by its ``count`` changing.

Every update (default 250 Hz, the IMU rate): (1) propagate (x̂, P) from the previous update with
the throttle command read at the previous update held (the ESCs hold it: zero-order hold) and the
last telemetry bus voltage (RK4, Ṗ = AP + PAᵀ + LQLᵀ; the rotor speeds are states driven by the
plant's rotor model); (2) one stacked Joseph update with every sensor that delivered a new sample
(IMU, magnetometer, depth, position fix, telemetry rotor speeds); (3) check the covariance
(:func:`covariance_fault`); (4) keep the new command and telemetry voltage for the next interval. On a
fault the block keeps its last healthy estimate and reports the fault code, which the runner turns
into :class:`~mauv.sim.runner.SimulationDiverged` naming the time, the block and the state.

:class:`EstimationMonitor` (an evaluation block, not part of the estimator: it reads the plant's
true state) computes the estimation error against the truth and the NEES at the same ticks as the
estimator.

:func:`run_single` and :func:`run_batch` build plant + excitation + sensors + estimator +
monitor and run them (:func:`mauv.sim.runner.simulate` / ``simulate_batch``: the Monte-Carlo
batch is one vmapped scan over PRNG keys — sensor noise realisations — and initial errors).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mauv.core import linalg
from mauv.core.block import Block
from mauv.core.pytree import pytree_dataclass, replace
from mauv.estimation import hybrid_ekf as ekf
from mauv.estimation.excitation import excitation_schedule
from mauv.estimation.parameters import (
    N_IMU_ERROR, VehicleFilter, open_circuit_voltage_from_bus, prior_std, true_parameters,
)
from mauv.sensors.suite import SensorSuite, sensor_blocks
from mauv.sim.disturbance import ProcessDisturbance, disturbance_params
from mauv.sim.runner import SimResult, simulate, simulate_batch
from mauv.sim.scenario import ScheduleBlock
from mauv.sim.system import System
from mauv.vehicle.block import DisturbedPlantBlock, PlantBlock
from mauv.vehicle.params import VehicleParams
from mauv.vehicle.plant import rest_state

Array = Any

#: sensor block name → (estimator input prefix, signals read)
SENSOR_INPUTS = {
    "imu": ("gyro", "accel", "imu_count"),
    "mag": ("mag", "mag_count"),
    "depth": ("depth", "depth_count"),
    "position": ("fix", "fix_count", "fix_stamp"),
}
_SOURCES = {
    "gyro": "imu.gyro", "accel": "imu.accel", "imu_count": "imu.count", "mag": "mag.mag", "mag_count": "mag.count",
    "depth": "depth.depth", "depth_count": "depth.count", "fix": "position.position", "fix_count": "position.count",
    "fix_stamp": "position.stamp",
    "rotor_speed": "telemetry.rotor_speed", "battery_voltage": "telemetry.battery_voltage",
    "telemetry_count": "telemetry.count",
}
NIS_LABELS = ("imu", "mag", "depth", "fix", "telemetry")
"""Order of the estimator's ``nis_mean`` output (χ² dof 6, 3, 1, 3, n_thrusters when consistent)."""


@dataclass(frozen=True)
class Tuning:
    """Filter tuning that the sensor datasheets do not give (SI units).

    ``accel_psd`` / ``angular_psd``: white acceleration noise on ν̇ (model error), (m/s²)²/Hz and
    (rad/s²)²/Hz. ``accel_extra_std``: added to the accelerometer's per-sample σ for the
    model-error acceleration (m/s²).
    ``voltage_hold_std``: 1σ per telemetry period of the OCV held between telemetry samples (V),
    beyond the telemetry voltage noise (the OCV itself drifts only with the charge drawn); enters
    ω̇ through ∂ω_sp/∂OCV as a white voltage noise of PSD σ²/f_tel. (Holding the bus voltage
    instead of the OCV would be off by 0.02 V rms and 0.27 V at most over a 20 ms period on the
    excitation manoeuvre — the load sag — and biased Φ.) ``rotor_psd``: white rotor-model error on
    ω̇, (rad/s²)²/Hz, COMMON to all rotors (fully correlated: its sources, the pack OCV held
    between telemetry samples, the shared bus and the command held between estimator updates,
    are the same for every ESC); ``rotor_psd_independent``: the per-rotor part. Measured with independent
    rotor noise (8 × 60 s batch): the rotor-speed errors were 0.9995 correlated across the four
    rotors, differential part 0.009 rad/s rms against 0.37 rad/s common — an independent model
    claims a differential thrust/torque (moment) error that does not exist.
    ``parameter_walk``: random walk of Φ per √s as a fraction of its prior σ (0, default: Φ are
    constants; 2e-3 was needed only while the IMU triad errors were white noise, to mask the
    over-confidence they caused). ``scale_walk``: random walk of the accelerometer scale factors
    (1/√s). ``triad_errors``: the gyro scale and both cross-axis couplings ``"estimate"``d
    (default), as Schmidt ``"consider"`` states, or estimated but for the accelerometer's m_xz,
    m_yz, which level gravity confounds with the x, y biases (``"consider_tilt"``;
    :class:`~mauv.estimation.parameters.VehicleFilter`).

    Defaults of the model-error terms: the estimator's model IS the plant (same code, same
    parameters apart from Φ), so the true ν̇ model error is only the integration step and the
    command held over 4 ms; ``accel_psd`` = ``angular_psd`` = 1e-8 are a numerical floor, not a
    disturbance model. A real vehicle (currents, unmodelled hydrodynamics) needs them raised to its
    disturbance level; with a noise-free truth the earlier 1e-4 / 1e-2 made every velocity and rate
    over-conservative (mean z² 0.2–0.8). The Monte-Carlo truth now carries these PSDs (and
    ``rotor_psd_independent``) itself (``build_setup(disturbance="matched")``), so whatever values
    are chosen here are what the NEES test checks; the accelerometer's direct view of that noise
    is part of its measurement noise (:func:`estimator_params`), which keeps the filter consistent
    at realistic levels (1e-4 / 1e-2: docs/hybrid_ekf.md). ``accel_extra_std`` = 0:
    it stood for the accelerometer's cross-axis errors, now states (IMU NIS 2.7 → 6.0 of 6).
    ``attitude_std`` (rad), ``velocity_std`` (m/s, rad/s), ``position_std`` (m), ``rotor_std``
    (rad/s; the rotors start stopped and the first telemetry sample pins them): initial 1σ.
    ``accel_psd`` may be one value or one per body axis (x, y, z).
    """

    accel_psd: float = 1e-8
    angular_psd: float = 1e-8
    accel_extra_std: float = 0.0
    voltage_hold_std: float = 0.0
    rotor_psd: float = 1.0
    rotor_psd_independent: float = 1e-3
    parameter_walk: float = 0.0
    scale_walk: float = 1e-5
    triad_errors: str = "estimate"
    attitude_std: float = 0.03
    velocity_std: float = 0.005
    position_std: float = 0.05
    rotor_std: float = 2.0


@pytree_dataclass
class EstimatorParams:
    """Everything the estimator knows: nominal vehicle, sensor calibration, prior, noise.

    ``vehicle``: the nominal :class:`VehicleParams` (non-estimated fields taken as known);
    ``sensors``: ``{"imu": ImuParams, "mag": …, "depth": …}`` of the suite (datasheet/calibration
    values, never the random realisation); ``x0`` (n_state) and ``p0`` (n_error²): prior;
    ``q`` (n_noise²) process-noise PSD; ``r_*`` measurement covariances.
    """

    vehicle: Any
    sensors: Any
    x0: Array
    p0: Array
    q: Array
    r_imu: Array
    r_mag: Array
    r_depth: Array
    r_fix: Array
    r_telemetry: Array


@pytree_dataclass
class EstimatorState:
    x: Array
    p: Array
    u: Array  # input of the next interval: [throttle command read at this update (n) | pack OCV from telemetry]
    counts: Array  # last seen count per input source (imu, mag, depth, fix, telemetry)
    started: Array
    fault: Array
    nis_sum: Array  # running sums of the NIS per sensor (imu, mag, depth, fix)
    nis_n: Array  # and the number of updates


COUNT_ORDER = ("imu_count", "mag_count", "depth_count", "fix_count", "telemetry_count")


@dataclass(frozen=True)
class ParameterEstimator(Block):
    """Hybrid-EKF parameter estimator block (see the module docstring).

    Static: ``filt`` (:class:`VehicleFilter` layout) and ``sensors`` (the sensor blocks present,
    a subset of ``imu, mag, depth, position``; ``telemetry`` is required). ``rate_hz`` the
    estimator rate (default 250 Hz). Outputs: ``state`` (ambient x̂), ``covariance`` (P),
    ``params`` (Φ̂), ``params_std`` (√diag P of Φ), ``std`` (√diag P), ``nis_mean`` (5: running mean of the
    normalised innovation squared of imu, mag, depth, fix, telemetry (:data:`NIS_LABELS`); χ² dof
    6, 3, 1, 3, n when consistent). ``command_source``: the ``block.output`` of the throttle
    command the ESCs receive (the vehicle's controller; here the excitation schedule).
    """

    rate_hz: float | None = 250.0
    filt: VehicleFilter = None
    sensors: tuple[str, ...] = ("imu", "mag", "depth", "position")
    command_source: str = "excitation.throttle"
    output_labels: dict = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self):
        unknown = set(self.sensors) - set(SENSOR_INPUTS)
        if unknown or "imu" not in self.sensors or self.filt is None:
            raise ValueError(
                f"estimator {self.name!r}: sensors {self.sensors} must include 'imu' and be a subset of "
                f"{tuple(SENSOR_INPUTS)}; filt must be a VehicleFilter"
            )
        self.output_labels.update({"params": self.filt.names, "params_std": self.filt.names, "std": self.filt.error_names})

    @property
    def inputs(self) -> tuple[str, ...]:  # type: ignore[override]
        names = [s for sensor in self.sensors for s in SENSOR_INPUTS[sensor]]
        return (*names, "rotor_speed", "battery_voltage", "telemetry_count", "throttle")

    def connections(self) -> dict[str, str]:
        """``{"<name>.<input>": "<sensor>.<output>"}`` for the standard sensor block names and the command."""
        sources = {**_SOURCES, "throttle": self.command_source}
        return {f"{self.name}.{i}": sources[i] for i in self.inputs}

    def init(self, params: EstimatorParams, key):
        return EstimatorState(
            x=jnp.asarray(params.x0), p=jnp.asarray(params.p0), u=jnp.zeros(self.filt.n_input),
            counts=jnp.zeros(len(COUNT_ORDER)), started=jnp.asarray(False), fault=jnp.int32(0),
            nis_sum=jnp.zeros(len(NIS_LABELS)), nis_n=jnp.zeros(len(NIS_LABELS)),
        )

    def step(self, params: EstimatorParams, state: EstimatorState, inputs, t):
        filt, vp = self.filt, params.vehicle
        model = filt.hybrid_model(vp)
        n = filt.n_thrusters
        dt = jnp.where(state.started, 1.0 / self.rate_hz, 0.0)
        # over (t − dt, t] the ESCs held the command read at the previous update (state.u)
        x, p = ekf.propagate(model, state.x, state.p, state.u, params.q, t, dt)

        counts = jnp.stack([jnp.asarray(inputs.get(c, 0.0), float) for c in COUNT_ORDER])
        new = counts != state.counts
        fresh = new[4]
        throttle = jnp.asarray(inputs["throttle"], float)
        u = jnp.concatenate([throttle, state.u[n:]])  # measurement models do not use u (ν̇ needs ω only)
        # one stacked Joseph update with every sensor; a sensor without a new sample is masked
        # out (equal to sequential updates with the new ones only: the noises are independent)
        sens = params.sensors
        parts = [  # (label, h, y, R, new?)
            ("imu", lambda x_, u_, m: filt.imu_measurement(vp, sens["imu"], x_, u_, m),
             jnp.concatenate([inputs["gyro"], inputs["accel"]]), params.r_imu, new[0], 6),
        ]
        if "mag" in self.sensors:
            parts.append(("mag", lambda x_, u_, m: filt.mag_measurement(sens["mag"], x_, u_, m), inputs["mag"],
                          params.r_mag, new[1], 3))
        if "depth" in self.sensors:
            parts.append(("depth", lambda x_, u_, m: filt.depth_measurement(sens["depth"], x_, u_, m),
                          jnp.atleast_1d(inputs["depth"]), params.r_depth, new[2], 1))
        if "position" in self.sensors:
            age = t - inputs["fix_stamp"]
            parts.append(("fix", lambda x_, u_, m: filt.position_measurement(vp, x_, u_, m, age), inputs["fix"],
                          params.r_fix, new[3], 3))
        parts.append(("telemetry", lambda x_, u_, m: filt.telemetry_measurement(x_, u_, m), inputs["rotor_speed"],
                      params.r_telemetry, fresh, n))
        noise_sizes = [jnp.shape(part[3])[0] for part in parts]
        noise_at = np.cumsum([0, *noise_sizes])

        def h_all(x_, u_, m):
            return jnp.concatenate([part[1](x_, u_, m[noise_at[j] : noise_at[j + 1]]) for j, part in enumerate(parts)])

        y_all = jnp.concatenate([part[2] for part in parts])
        r_all = jax.scipy.linalg.block_diag(*[part[3] for part in parts])
        mask = jnp.concatenate([jnp.full(part[5], part[4]) for part in parts])
        any_new = jnp.any(jnp.stack([part[4] for part in parts]))
        x, p, info = ekf.update(model, h_all, x, p, y_all, r_all, u, valid=any_new, mask=mask,
                                consider=filt.consider_mask)
        # per-sensor NIS from the marginal blocks of the joint innovation covariance
        y_at = np.cumsum([0, *[part[5] for part in parts]])
        nis = {}
        for j, part in enumerate(parts):
            sl = slice(y_at[j], y_at[j + 1])
            nu_j, s_j = info["nu"][sl], info["s"][sl, sl]
            nis[part[0]] = (nu_j @ linalg.cho_solve(linalg.cholesky(s_j), nu_j), part[4])

        code = ekf.covariance_fault(p)
        bad_x = ~jnp.all(jnp.isfinite(x))
        x_index = jnp.argmin(jnp.isfinite(filt.local(state.x, x))).astype(jnp.int32)
        code = jnp.where((code == 0) & bad_x, ekf.FAULT_NONFINITE * ekf.FAULT_BASE + x_index, code)
        ok = code == 0
        x = jnp.where(ok, x, state.x)
        p = jnp.where(ok, p, state.p)
        # the OCV behind this telemetry sample (bus voltage, the command now on the ESCs, ω̂⁺)
        ocv = open_circuit_voltage_from_bus(vp, jnp.asarray(inputs["battery_voltage"], float), throttle, filt.split(x)[4])
        u = jnp.concatenate([throttle, jnp.where(fresh, ocv, state.u[n])[None]])
        u = jnp.where(ok, u, state.u)
        labels = NIS_LABELS
        nis_now = jnp.stack([nis.get(s, (jnp.zeros(()), False))[0] for s in labels])
        nis_new = jnp.stack([jnp.asarray(nis.get(s, (0.0, False))[1]) for s in labels])
        nis_sum = state.nis_sum + jnp.where(ok & nis_new, nis_now, 0.0)
        nis_n = state.nis_n + jnp.where(ok & nis_new, 1.0, 0.0)
        new_state = EstimatorState(
            x=x, p=p, u=u, counts=jnp.where(ok, counts, state.counts),
            started=jnp.asarray(True), fault=jnp.asarray(code, jnp.int32), nis_sum=nis_sum, nis_n=nis_n,
        )
        std = jnp.sqrt(jnp.abs(jnp.diag(p)))
        k = filt.k
        outputs = {
            "state": x, "covariance": p, "params": x[-k:], "params_std": std[-k:], "std": std,
            # mean NIS per sensor since the start (0 where the sensor is absent); dof 6, 3, 1, 3, n
            "nis_mean": nis_sum / jnp.maximum(nis_n, 1.0),
        }
        return new_state, outputs

    def health(self, params, state):
        return state.fault

    def describe_fault(self, code: int) -> str:
        return ekf.describe_covariance_fault(code, self.filt.error_names)


@pytree_dataclass
class MonitorParams:
    phi_true: Array


@dataclass(frozen=True)
class EstimationMonitor(Block):
    """Evaluation block (reads the truth): error = truth ⊟ x̂ on [p, θ, ν, ω, Φ] and its NEES.

    Runs at the estimator's rate, after it, so both describe the same instant. Outputs ``error``
    (12 + n + k: every error-state component except the IMU errors, whose truth lives inside the
    sensor blocks), ``nees`` (εᵀ P⁻¹ ε on those components, the marginal block of P) and
    ``nees_params`` (the k parameters only).
    """

    rate_hz: float | None = 250.0
    filt: VehicleFilter = None
    inputs = ("position", "attitude", "velocity", "rotor_speed", "state", "covariance")

    def init(self, params, key):
        return ()

    def step(self, params: MonitorParams, state, inputs, t):
        filt = self.filt
        x_hat = inputs["state"]
        _, _, _, imu, _, _ = filt.split(x_hat)
        truth = filt.join(inputs["position"], inputs["attitude"], inputs["velocity"], imu, inputs["rotor_speed"],
                          params.phi_true)
        err = filt.local(x_hat, truth)
        sel = filt.truth_indices
        e = err[sel]
        cov = inputs["covariance"][np.ix_(sel, sel)]
        k = filt.k
        return state, {
            "error": e,
            "nees": ekf.nees(e, cov),
            "nees_params": ekf.nees(e[-k:], cov[-k:, -k:]),
        }


# ------------------------------------------------------------------------------ configuration


def _quantisation_var(lsb):
    return np.asarray(lsb, float) ** 2 / 12.0


def estimator_params(
    filt: VehicleFilter,
    vp: VehicleParams,
    suite: SensorSuite,
    sensor_params: dict,
    phi0,
    phi_std,
    *,
    rate_hz: float = 250.0,
    tuning: Tuning = Tuning(),
    initial_pose=None,
    disturbance_rate_hz: float = 1000.0,
) -> EstimatorParams:
    """Prior, process and measurement noise from the suite's datasheet values and ``tuning``.

    Q (PSD): OCV hold error (``tuning.voltage_hold_std``)²/f_tel + telemetry voltage
    noise σ²/f_tel; rotor-model noise ``tuning.rotor_psd``; ν̇ model noise; bias random walks σ_b² (eq. 6.21); Φ walk. R (per sample): white noise
    σ_w²·f (eq. 6.22) + LSB²/12 for each sensor (accelerometer + ``accel_extra_std``²); the triad's
    scale and cross-axis errors are states, not noise. The accelerometer also sees the ν̇ model
    noise itself at its sampling instant: six more IMU noise components of variance
    PSD·``disturbance_rate_hz`` (the rate at which that noise is independent — the simulated
    truth's plant tick; :meth:`~mauv.estimation.parameters.VehicleFilter.imu_measurement`).
    Prior: pose and velocity from ``tuning``, biases from the turn-on σ, scale factors and
    cross-axis couplings from their datasheet 1σ, Φ from ``phi_std``. ``initial_pose`` = (position, attitude) of x̂₀.
    """
    n = filt.n_thrusters
    imu = suite.imu
    gyro, acc = imu.gyro.si(), imu.accel.si()
    tel = suite.telemetry
    f_tel = float(tel.rate_hz)
    rotor_std = float(tel.params().rotor_speed_std)
    rotor_lsb = float(tel.params().rotor_speed_lsb)
    tp_tel = tel.params()
    volt_var = float(tp_tel.voltage_std) ** 2 + float(tp_tel.voltage_lsb) ** 2 / 12.0
    voltage_psd = (volt_var + tuning.voltage_hold_std**2) / f_tel
    phi_std = np.asarray(phi_std, float)
    q_diag = np.concatenate(
        [
            [voltage_psd], np.full(n, tuning.rotor_psd_independent),
            np.broadcast_to(np.asarray(tuning.accel_psd, float), 3), np.full(3, tuning.angular_psd),
            np.full(3, float(gyro.bias_walk) ** 2 + 1e-14), np.full(3, float(acc.bias_walk) ** 2 + 1e-12),
            np.full(3, tuning.scale_walk**2),
            (tuning.parameter_walk * phi_std) ** 2,
        ]
    )
    q = np.diag(q_diag)
    q[1 : 1 + n, 1 : 1 + n] += tuning.rotor_psd  # the common rotor-model error (all rotors alike)
    f_imu = float(imu.rate_hz)
    r_gyro = float(gyro.noise_density) ** 2 * f_imu + _quantisation_var(gyro.lsb)
    r_acc = float(acc.noise_density) ** 2 * f_imu + _quantisation_var(acc.lsb) + tuning.accel_extra_std**2
    w_var = np.r_[np.broadcast_to(np.asarray(tuning.accel_psd, float), 3), np.full(3, tuning.angular_psd)] * disturbance_rate_hz
    r_imu = np.diag(np.r_[np.full(3, r_gyro), np.full(3, r_acc), w_var])
    mag = suite.magnetometer.params()
    r_mag = np.eye(3) * (float(mag.noise_std) ** 2 + _quantisation_var(mag.lsb) + (1e-9) ** 2)
    dp = suite.depth.params()
    rho_g = float(dp.density) * float(dp.gravity)
    r_depth = np.eye(1) * ((float(dp.noise_std) ** 2 + _quantisation_var(dp.lsb)) / rho_g**2 + 1e-8)
    r_fix = np.eye(3) * (float(suite.position.noise_m) ** 2 + 1e-8)
    r_telemetry = np.eye(n) * (rotor_std**2 + rotor_lsb**2 / 12.0 + 1e-6)

    bg0 = float(gyro.turn_on_bias) ** 2 + 1e-8
    ba0 = float(acc.turn_on_bias) ** 2 + 1e-6
    # the triad errors' datasheet 1σ (the sensor blocks draw each power-up from the same σ)
    p0 = np.diag(
        np.concatenate(
            [
                np.full(3, tuning.position_std**2), np.full(3, tuning.attitude_std**2),
                np.full(6, tuning.velocity_std**2), np.full(3, bg0), np.full(3, ba0),
                np.full(3, float(acc.scale_factor) ** 2 + 1e-8), np.full(3, float(gyro.scale_factor) ** 2 + 1e-8),
                np.full(6, float(gyro.misalignment) ** 2 + 1e-8), np.full(6, float(acc.misalignment) ** 2 + 1e-8),
                np.full(n, tuning.rotor_std**2),
                phi_std**2,
            ]
        )
    )
    position, attitude = (np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])) if initial_pose is None else initial_pose
    x0 = np.concatenate([position, attitude, np.zeros(6 + N_IMU_ERROR + n), np.asarray(phi0, float)])
    sensors = {k: v for k, v in sensor_params.items() if k in ("imu", "mag", "depth")}
    return EstimatorParams(
        vehicle=vp, sensors=sensors, x0=x0, p0=p0, q=q,
        r_imu=r_imu, r_mag=r_mag, r_depth=r_depth, r_fix=r_fix, r_telemetry=r_telemetry,
    )


# ------------------------------------------------------------------------------ the system


@dataclass(frozen=True)
class EstimationSetup:
    """A wired system and its parameters (one member; :func:`run_batch` stacks members)."""

    system: System
    params: dict
    filt: VehicleFilter
    phi_true: np.ndarray
    phi_std: np.ndarray
    estimator: ParameterEstimator
    initial_states: dict


def build_setup(
    vp: VehicleParams,
    suite: SensorSuite,
    names,
    *,
    duration_s: float,
    rate_hz: float = 250.0,
    plant_rate_hz: float = 1000.0,
    initial_error: float | np.ndarray = 0.5,
    tuning: Tuning = Tuning(),
    start_depth_m: float = 1.0,
    disturbance: str = "matched",
) -> EstimationSetup:
    """Plant (truth ``vp``) + excitation + the suite's sensors + estimator + monitor.

    ``disturbance``: ``"matched"`` (default) puts on the truth the white noise the filter assumes —
    a random wrench with the PSDs ``tuning.accel_psd`` / ``angular_psd`` and an independent rotor
    acceleration with ``tuning.rotor_psd_independent`` (:mod:`mauv.sim.disturbance`) — so the
    simulated truth is a sample of the filter's own model, as a consistency (NEES) test requires.
    (The common rotor noise ``rotor_psd`` is not added: it stands for effects the truth already has —
    the OCV held between telemetry samples, the command held between updates.) ``"none"``: a
    noise-free truth (the filter's process noise is then pure over-statement).
    ``initial_error``: Φ̂₀ = Φ_true·(1 + initial_error) for a scalar or per-parameter array
    (zero truths: Φ̂₀ = initial_error·σ₀). The prior σ₀ is 50 % of |Φ_true| (see
    :func:`mauv.estimation.parameters.prior_std`).
    """
    n = vp.n_thrusters
    filt = VehicleFilter(tuple(names), n, triad_errors=tuning.triad_errors)
    blocks, sparams, conns = sensor_blocks(suite, n, plant_rate_hz=plant_rate_hz)
    present = {b.name for b in blocks}
    if "telemetry" not in present or "imu" not in present:
        raise ValueError(f"sensor suite {suite.source}: the estimator needs the imu and telemetry sections enabled")
    used = tuple(s for s in ("imu", "mag", "depth", "position") if s in present)
    phi_true = true_parameters(vp, filt.names)
    phi_std = prior_std(vp, filt.names)
    err = np.broadcast_to(np.asarray(initial_error, float), phi_true.shape)
    phi0 = np.where(np.abs(phi_true) > 0, phi_true * (1.0 + err), err * phi_std)
    start = np.array([0.0, 0.0, start_depth_m])
    est = ParameterEstimator("estimator", rate_hz=rate_hz, filt=filt, sensors=used)
    eparams = estimator_params(
        filt, vp, suite, sparams, phi0, phi_std, rate_hz=rate_hz, tuning=tuning,
        initial_pose=(start, np.array([1.0, 0.0, 0.0, 0.0])), disturbance_rate_hz=plant_rate_hz,
    )
    monitor = EstimationMonitor("monitor", rate_hz=rate_hz, filt=filt)
    schedule = excitation_schedule(vp, duration_s, filt.names)
    if disturbance not in ("matched", "none"):
        raise ValueError(f"disturbance must be 'matched' or 'none', got {disturbance!r}")
    sources: tuple[Block, ...] = (ScheduleBlock("excitation"),)
    extra_params: dict = {}
    wrench_source = "excitation.wrench"
    plant: PlantBlock = PlantBlock("plant", rate_hz=plant_rate_hz)
    truth_noise: dict = {}
    if disturbance == "matched":
        sources += (ProcessDisturbance("disturbance"),)
        extra_params["disturbance"] = disturbance_params(
            vp, tuning.accel_psd, tuning.angular_psd, plant_rate_hz, rotor_psd=tuning.rotor_psd_independent
        )
        wrench_source = "disturbance.wrench"
        plant = DisturbedPlantBlock("plant", rate_hz=plant_rate_hz)
        truth_noise = {"disturbance.wrench": "excitation.wrench", "plant.rotor_accel": "disturbance.rotor_accel"}
    system = System(
        blocks=(*sources, plant, *blocks, est, monitor),
        connections={
            "plant.throttle": "excitation.throttle", "plant.wrench": wrench_source, **truth_noise, **conns,
            **est.connections(),
            "monitor.position": "plant.position", "monitor.attitude": "plant.attitude",
            "monitor.velocity": "plant.velocity", "monitor.rotor_speed": "plant.rotor_speed", "monitor.state": "estimator.state",
            "monitor.covariance": "estimator.covariance",
        },
        base_dt=1.0 / plant_rate_hz,
    )
    params = {"excitation": schedule, **extra_params, "plant": vp, **sparams, "estimator": eparams, "monitor": MonitorParams(phi_true)}
    return EstimationSetup(
        system=system, params=params, filt=filt, phi_true=phi_true, phi_std=phi_std, estimator=est,
        initial_states={"plant": rest_state(vp, position=start)},
    )


def _log_every(setup: EstimationSetup, log_rate_hz: float) -> int:
    return max(1, round(setup.system.base_rate_hz / log_rate_hz))


def run_single(setup: EstimationSetup, duration_s: float, seed: int = 0, log_rate_hz: float = 10.0) -> SimResult:
    """One run; raises :class:`~mauv.sim.runner.SimulationDiverged` on a filter fault."""
    return simulate(
        setup.system, setup.params, duration_s, jax.random.PRNGKey(seed),
        log_every=_log_every(setup, log_rate_hz), initial_states=setup.initial_states,
    )


def run_batch(
    setup: EstimationSetup, duration_s: float, members: int, seed: int = 0, log_rate_hz: float = 10.0
) -> SimResult:
    """Monte-Carlo batch: ``members`` runs vmapped (one compiled scan; inputs of :func:`batch_inputs`)."""
    params, keys, init, shared = batch_inputs(setup, members, seed)
    return simulate_batch(
        setup.system, params, duration_s, keys, log_every=_log_every(setup, log_rate_hz),
        initial_states=init, shared=shared,
    )


def batch_inputs(setup: EstimationSetup, members: int, seed: int = 0):
    """``(params, keys, initial_states, shared)`` of a ``members``-run Monte-Carlo batch.

    Each member has its own PRNG key (sensor noise, turn-on biases, scale errors, the truth's
    disturbance) and its own initial estimate drawn from the prior: x̂₀ = x_true,0 ⊞ δx₀,
    δx₀ ~ N(0, P₀) on position, attitude, velocity, rotor speeds and Φ (biases start at 0, their
    truth is the sensors' own draw). That makes the initial error consistent with P₀, as the NEES
    test requires. Every block but the estimator shares one set of parameters.
    """
    rng = np.random.default_rng(seed)
    filt = setup.filt
    ep: EstimatorParams = setup.params["estimator"]
    p0 = np.asarray(ep.p0)
    x_true0 = np.asarray(ep.x0).copy()
    x_true0[filt.n_state - filt.k :] = setup.phi_true
    sel = filt.truth_indices
    x0s = []
    for _ in range(members):
        dx = np.zeros(filt.n_error)
        dx[sel] = rng.multivariate_normal(np.zeros(sel.size), p0[np.ix_(sel, sel)])
        x0s.append(np.asarray(filt.project(filt.retract(jnp.asarray(x_true0), jnp.asarray(dx)))))
    x0s = np.stack(x0s)
    stacked = jax.tree.map(lambda leaf: np.broadcast_to(np.asarray(leaf), (members, *np.shape(leaf))), ep)

    params = dict(setup.params)
    params["estimator"] = replace(stacked, x0=x0s)
    shared = tuple(name for name in setup.system.names if name != "estimator")
    init = jax.tree.map(lambda leaf: np.broadcast_to(np.asarray(leaf), (members, *np.shape(leaf))), setup.initial_states)
    keys = jax.random.split(jax.random.PRNGKey(seed), members)
    return params, keys, init, shared
