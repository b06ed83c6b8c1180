"""Parameter-augmented vehicle model and sensor models of the on-line estimator (thesis §5.6).

The estimator model is the plant itself: :func:`vehicle_derivative` calls
:func:`mauv.vehicle.plant.plant_derivative` with a :class:`~mauv.vehicle.params.VehicleParams`
whose selected fields are replaced by the parameter states Φ (:func:`params_with`), and the
measurement models call the sensor room's own error-free sensor functions
(:func:`mauv.sensors.imu.true_imu`, :func:`mauv.sensors.magnetometer.true_field_sensor`, …).
There is no second copy of any equation, so the "truth" of every Φ element is the value in the
plant's ``VehicleParams`` (:func:`true_parameters`).

Parameters Φ (eq. 5.44), any subset, each in physical SI units (``PARAMETERS``):

============================  ========================================  =====================
name                          maps to (``VehicleParams`` field)         unit
============================  ========================================  =====================
``d_lin_<dof>``               ``d_lin[i]``                              N·s/m, N·m·s/rad
``d_quad_<dof>``              ``d_quad[i]``                             N·s²/m², N·m·s²/rad²
``m_a_<dof>``                 ``m_a[i, i]`` (``m_inv`` recomputed)      kg, kg·m²
``r_bg_<x|y|z>``              ``r_b = r_g + r_bg`` (r_g kept)           m
``kt_quad_fwd``/``_rev``      ``thrusters.kt_quad_fwd/_rev`` (all n)    N/(rad/s)²
``kq_quad_fwd``/``_rev``      ``thrusters.kq_quad_fwd/_rev`` (all n)    N·m/(rad/s)²
============================  ========================================  =====================

``<dof>`` ∈ u, v, w, p, q, r (i = 0…5). The thrust/torque coefficients are the dimensional
quadratic coefficients of the plant's propeller law T = k_T ω|ω| (the thesis' K_T of eq. 5.44 in
"a simple quadratic relationship"), one value shared by all thrusters (the design's thrusters are
identical; :func:`true_parameters` refuses a design where they differ).

Filter state (ambient nominal x, n = 37 + n_rot + k numbers; error state δx, 36 + n_rot + k):

    x  = [p (3, m NED) | q (4, body→NED) | ν (6, body) | imu (24) | ω (n_rot) | Φ (k)]
    δx = [δp (3)       | δθ (3, rad)     | δν (6)      | δimu     | δω        | δΦ (k)]
    imu = [b_g (3) | b_a (3) | s_a (3) | s_g (3) | m_g (6) | m_a (6)]

with q = q̂ ⊗ exp(δθ) (a body-frame attitude error; the multiplicative EKF) and every other part
additive. The IMU part is the sensor room's whole triad error model (:mod:`mauv.sensors.noise`,
measured = (I + S)(I + M)·truth + b + n per triad, all in the SENSOR frame): b_g (rad/s), b_a
(m/s²) the biases, s_a, s_g the scale-factor errors (the diagonal S, dimensionless) and m_g, m_a
the cross-axis couplings (the off-diagonal M, row-major (xy, xz, yx, yz, zx, zy), dimensionless).
Each starts at 0 with its datasheet 1σ as prior (the same 1σ the sensor blocks draw from).

* b_g, b_a, s_a are **estimated**. With a consumer IMU (3 % scale tolerance) an unestimated
  accelerometer scale error biases k_T and d_q together by the same factor, since both are
  inferred from the measured acceleration; the position fixes make s_a observable (they
  integrate the true acceleration).
* s_g, m_g, m_a are constants over a run, so their effect on the attitude is coherent, not white
  (a 3 % scale error on the 0.6 rad pitch-up of a brake is an 18 mrad pitch error before the
  magnetometer pulls it back). Modelled as white measurement noise σ·|ω| (the earlier design) it
  averaged out over the 250 Hz samples and the filter was over-confident in pitch (mean z² 3–4,
  docs/hybrid_ekf.md). By default (``triad_errors="estimate"``) they are estimated as well: the
  pitch-ups of the brakes rotate gravity through the accelerometer axes and the magnetometer and
  fixes pin the attitude, which makes them observable enough (8 × 60 s batch: pitch z² 0.9, Φ
  errors halved). ``triad_errors="consider"`` carries them as Schmidt consider states instead
  (:attr:`VehicleFilter.consider_mask`; in P, never corrected, :func:`mauv.estimation.hybrid_ekf.update`):
  safe against the bilinear-EKF drift that had an estimated gyro scale wander by several σ at
  rest (∂h/∂s_g = ω̂ is then pure estimation noise), but the never-learnt accelerometer cross-axis
  terms kept Φ's σ about 35 % wider than its errors (Φ z² 0.3–0.4). ``"consider_tilt"``
  estimates all of them but the two accelerometer couplings m_xz, m_yz (:data:`TILT_PAIR_NAMES`),
  which are consider states: at level they add g·m to the x, y biases, so only the pitch-ups tell
  them apart, and estimated the pair ends over-confident (z² ≈ 11 for b_x and m_xz over 10 × 60 s;
  as consider states 1.1 and 1.2) — but over 50 × 60 s the Φ NEES was then inside its band for
  90 % of the samples instead of 99 %, so it is not the default (docs/hybrid_ekf.md).

Rotor speeds ω (rad/s, one per thruster) are states driven by the input u = [throttle command
(n_rot, the controller's own output, −1…1) | pack open-circuit voltage OCV (V)] through the
plant's own electrical and rotor model: bus voltage V(OCV, θ, ω) of
:func:`mauv.vehicle.battery.bus_voltage` (the sag under the present load), set-point
:func:`mauv.vehicle.thrusters.speed_setpoint` of the motor voltage θ·V (eq. 5.25 inverted) and the
first-order lag :func:`~mauv.vehicle.thrusters.rotor_acceleration` (eq. 5.27). The OCV is not
measured: :func:`open_circuit_voltage_from_bus` solves the bus equation for it at every telemetry
sample (measured bus voltage, the command and ω̂ at that instant); it changes only with the charge
drawn, so it is held between samples, while V follows the load. The telemetry rotor speeds are a
MEASUREMENT (:meth:`VehicleFilter.telemetry_measurement`).
Earlier the telemetry samples were the input, held or extrapolated between the 50 Hz samples; either
reconstruction biased k_T and d_q,u by a deterministic fraction of a percent (docs/hybrid_ekf.md).

Process noise w = [w_V (1) | w_ω (n_rot) | a_ν (6) | w_bg (3) | w_ba (3) | w_s (3) | w_Φ (k)]: w_V is
a white error of the OCV reconstructed from the noisy telemetry voltage (V·√s), entering ω̇
through ∂ω_sp/∂OCV (so only where the throttle is non-zero, by autodiff of the plant's model);
w_ω a small rotor-model error on ω̇; a_ν an acceleration noise on ν̇ (model error); the others are
random walks.

Dynamics ẋ = f(x, u, w): [R(q)ν₁ ; ½q⊗[0,ν₂] ; ν̇(Φ, ω) + a_ν ; w_bg ; w_ba ; w_s ;
(ω_sp(θ·V(OCV + w_V, θ, ω)) − ω)/τ + w_ω ; w_Φ] (s_g, m_g, m_a constant) with ν̇ from eq. 5.40 evaluated by the plant code
(kinematics as corrected by ERRATA eq. 5.41).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
import numpy as np

from mauv.core import linalg
from mauv.core import quaternion as quat
from mauv.core.pytree import replace
from mauv.estimation.hybrid_ekf import HybridModel
from mauv.sensors.depth import pressure_to_depth, true_pressure
from mauv.sensors.imu import true_imu
from mauv.sensors.magnetometer import distort, true_field_sensor
from mauv.vehicle.params import VehicleParams
from mauv.vehicle import battery, thrusters
from mauv.vehicle.plant import PlantState, plant_derivative

Array = Any
DOFS = ("u", "v", "w", "p", "q", "r")
AXES = ("x", "y", "z")

#: name → (group, index, unit) of every parameter the estimator can carry (eq. 5.44, 25 of them).
PARAMETERS: dict[str, tuple[str, int, str]] = {
    **{f"m_a_{d}": ("m_a", i, "kg" if i < 3 else "kg·m²") for i, d in enumerate(DOFS)},
    **{f"d_quad_{d}": ("d_quad", i, "N·s²/m²" if i < 3 else "N·m·s²/rad²") for i, d in enumerate(DOFS)},
    **{f"d_lin_{d}": ("d_lin", i, "N·s/m" if i < 3 else "N·m·s/rad") for i, d in enumerate(DOFS)},
    **{f"r_bg_{a}": ("r_bg", i, "m") for i, a in enumerate(AXES)},
    "kt_quad_fwd": ("kt_quad_fwd", 0, "N·s²/rad²"),
    "kq_quad_fwd": ("kq_quad_fwd", 0, "N·m·s²/rad²"),
    "kt_quad_rev": ("kt_quad_rev", 0, "N·s²/rad²"),
    "kq_quad_rev": ("kq_quad_rev", 0, "N·m·s²/rad²"),
}

#: Absolute prior standard deviation used where a parameter's nominal value is zero.
ZERO_PRIOR_STD = {
    "m_a": (0.2, 0.2, 0.2, 2e-4, 2e-4, 2e-4),
    "d_quad": (0.5, 0.5, 0.5, 1e-4, 1e-4, 1e-4),
    "d_lin": (0.1, 0.1, 0.1, 1e-4, 1e-4, 1e-4),
    "r_bg": (2e-3, 2e-3, 2e-3),
    "kt_quad_fwd": (1e-6,), "kq_quad_fwd": (1e-8,), "kt_quad_rev": (1e-6,), "kq_quad_rev": (1e-8,),
}

OFF_DIAGONAL = (np.array([0, 0, 1, 1, 2, 2]), np.array([1, 2, 0, 2, 0, 1]))
"""(row, column) of the six cross-axis terms m_ij, in the order of the m_g, m_a states."""

KINEMATIC_NAMES = (
    "north", "east", "down", "roll_err", "pitch_err", "yaw_err", *(f"nu_{d}" for d in DOFS),
    *(f"gyro_bias_{a}" for a in AXES), *(f"accel_bias_{a}" for a in AXES),
    *(f"accel_scale_{a}" for a in AXES), *(f"gyro_scale_{a}" for a in AXES),
    *(f"gyro_cross_{AXES[i]}{AXES[j]}" for i, j in zip(*OFF_DIAGONAL)),
    *(f"accel_cross_{AXES[i]}{AXES[j]}" for i, j in zip(*OFF_DIAGONAL)),
)
N_BASE_ERROR = len(KINEMATIC_NAMES)  # 36: kinematics and IMU errors (rotor speeds and Φ follow)
N_BASE_STATE = N_BASE_ERROR + 1  # 37 (4-quaternion)
N_IMU_ERROR = 24  # gyro/accel bias, accel and gyro scale factors, gyro and accel cross-axis couplings
N_IMU_WALK = 9  # of which random walks with process noise: the biases and the accelerometer scale
IMU_ERROR_SLICE = slice(12, 12 + N_IMU_ERROR)
CONSIDER_SLICE = slice(12 + N_IMU_WALK, 12 + N_IMU_ERROR)
"""Error-state components of s_g, m_g, m_a (the consider states with ``triad_errors="consider"``)."""
TILT_PAIR_NAMES = ("accel_cross_xz", "accel_cross_yz")
"""The accelerometer couplings that a level vehicle cannot tell from the x, y biases (sensor z reads
±g at level, so m_xz·g and m_yz·g add to b_x, b_y): Schmidt consider states with
``triad_errors="consider_tilt"``."""
TRIAD_ERRORS = ("consider", "consider_tilt", "estimate")
TRUTH_SLICE = slice(0, 12)
"""Error-state components whose truth the plant logs: position, attitude, velocity (not biases);
the rotor speeds (:attr:`VehicleFilter.rotor_error_slice`) are logged too."""


def cross_axis(m):
    """The 3×3 cross-axis matrix M (zero diagonal) of the six couplings ``m`` (order :data:`OFF_DIAGONAL`)."""
    return jnp.zeros((3, 3), jnp.result_type(m)).at[OFF_DIAGONAL].set(m)


def check_parameter_names(names) -> tuple[str, ...]:
    """The names as a tuple, or ValueError naming the unknown/duplicated ones and the allowed set."""
    names = tuple(names)
    unknown = [n for n in names if n not in PARAMETERS]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if unknown or dupes or not names:
        raise ValueError(
            f"parameters {list(names)}: unknown {unknown}, duplicated {dupes}"
            + (", none given" if not names else "")
            + f"; allowed: {', '.join(PARAMETERS)}"
        )
    return names


def _shared_thruster_value(values, name: str) -> float:
    values = np.asarray(values, dtype=float)
    if not np.allclose(values, values.flat[0], rtol=1e-12, atol=0.0):
        raise ValueError(f"parameter {name}: the design's thrusters differ ({values.tolist()}); one shared value is estimated")
    return float(values.flat[0])


def true_parameters(vp: VehicleParams, names) -> np.ndarray:
    """Φ of the plant's ``VehicleParams`` (the truth the estimate is scored against)."""
    out = []
    for name in check_parameter_names(names):
        group, i, _ = PARAMETERS[name]
        if group == "m_a":
            out.append(float(np.asarray(vp.m_a)[i, i]))
        elif group in ("d_quad", "d_lin"):
            out.append(float(np.asarray(getattr(vp, group))[i]))
        elif group == "r_bg":
            out.append(float(np.asarray(vp.r_b)[i] - np.asarray(vp.r_g)[i]))
        else:
            out.append(_shared_thruster_value(getattr(vp.thrusters, group), name))
    return np.asarray(out)


def prior_std(vp: VehicleParams, names, relative: float = 0.5) -> np.ndarray:
    """Prior 1σ of Φ: ``relative``·|truth|, or :data:`ZERO_PRIOR_STD` where the truth is ~0."""
    truth = true_parameters(vp, names)
    out = []
    for name, value in zip(names, truth):
        group, i, _ = PARAMETERS[name]
        floor = ZERO_PRIOR_STD[group][i]
        out.append(relative * abs(value) if abs(value) > 1e-3 * floor else floor)
    return np.asarray(out)


def params_with(vp: VehicleParams, names, phi) -> VehicleParams:
    """``vp`` with the fields named by ``names`` replaced from the vector Φ (see module table).

    Differentiable in Φ (JAX); M⁻¹ is recomputed when an added-mass element is replaced.
    """
    names = tuple(names)
    m_a, d_quad, d_lin = vp.m_a, vp.d_quad, vp.d_lin
    r_b = vp.r_b
    tp = vp.thrusters
    thr = {}
    for j, name in enumerate(names):
        group, i, _ = PARAMETERS[name]
        value = phi[j]
        if group == "m_a":
            m_a = jnp.asarray(m_a).at[i, i].set(value)
        elif group == "d_quad":
            d_quad = jnp.asarray(d_quad).at[i].set(value)
        elif group == "d_lin":
            d_lin = jnp.asarray(d_lin).at[i].set(value)
        elif group == "r_bg":
            r_b = jnp.asarray(r_b).at[i].set(jnp.asarray(vp.r_g)[i] + value)
        else:
            thr[group] = value * jnp.ones_like(jnp.asarray(getattr(tp, group)))
    changes = dict(m_a=m_a, d_quad=d_quad, d_lin=d_lin, r_b=r_b)
    if any(PARAMETERS[n][0] == "m_a" for n in names):
        changes["m_inv"] = linalg.inv(jnp.asarray(vp.m_rb) + m_a)  # no LAPACK call in the per-tick filter (core/linalg.py)
    if thr:
        changes["thrusters"] = replace(tp, **thr)
    return replace(vp, **changes)


def open_circuit_voltage_from_bus(vp: VehicleParams, v_bus, throttle, omega):
    """Pack OCV (V) that gives the bus voltage ``v_bus`` under the load (θ, ω): the bus equation of
    :mod:`mauv.vehicle.battery`, (1 + R_b Σθ²/R_m)V² − (OCV + R_b Σθ k_e ω/R_m)V + R_b P_h = 0,
    solved for OCV: OCV = (1 + R_b Σθ²/R_m)V + R_b P_h/V − R_b Σθ k_e ω/R_m (exact inverse of
    :func:`~mauv.vehicle.battery.bus_voltage` while the pack is alive; ``v_bus`` ≤ 0 gives 0)."""
    tp, bp = vp.thrusters, vp.battery
    throttle = jnp.clip(throttle, -1.0, 1.0)
    a = (throttle * throttle) @ (1.0 / tp.resistance)
    b = (throttle * omega) @ (tp.ke / tp.resistance)
    alive = v_bus > 0.0
    v = jnp.where(alive, v_bus, 1.0)
    return jnp.where(alive, (1.0 + bp.esr * a) * v + bp.esr * bp.hotel_power / v - bp.esr * b, 0.0)


@dataclass(frozen=True)
class VehicleFilter:
    """Static layout of the augmented filter for ``names`` (Φ) and ``n_thrusters``.

    ``vp`` (the nominal vehicle: every non-estimated parameter is taken as known) and the sensor
    calibration are passed to the functions at call time, so one layout serves a batch.
    """

    names: tuple[str, ...]
    n_thrusters: int
    triad_errors: str = "estimate"

    def __post_init__(self):
        object.__setattr__(self, "names", check_parameter_names(self.names))
        if self.triad_errors not in TRIAD_ERRORS:
            raise ValueError(f"triad_errors: got {self.triad_errors!r}: allowed {', '.join(TRIAD_ERRORS)}")

    @property
    def k(self) -> int:
        return len(self.names)

    @property
    def n_state(self) -> int:
        return N_BASE_STATE + self.n_thrusters + self.k

    @property
    def n_error(self) -> int:
        return N_BASE_ERROR + self.n_thrusters + self.k

    @property
    def n_noise(self) -> int:
        return 1 + self.n_thrusters + 6 + N_IMU_WALK + self.k

    @property
    def n_input(self) -> int:
        """u = [throttle command (n) | pack open-circuit voltage (1)]."""
        return self.n_thrusters + 1

    @property
    def rotor_error_slice(self) -> slice:
        return slice(N_BASE_ERROR, N_BASE_ERROR + self.n_thrusters)

    @property
    def phi_error_slice(self) -> slice:
        return slice(N_BASE_ERROR + self.n_thrusters, self.n_error)

    @property
    def consider_mask(self) -> np.ndarray:
        """Bool per error component: the Schmidt consider states (s_g, m_g, m_a with
        ``triad_errors="consider"``, m_a,xz and m_a,yz with ``"consider_tilt"``, none with ``"estimate"``)."""
        mask = np.zeros(self.n_error, bool)
        if self.triad_errors == "consider":
            mask[CONSIDER_SLICE] = True
        elif self.triad_errors == "consider_tilt":
            mask[[KINEMATIC_NAMES.index(name) for name in TILT_PAIR_NAMES]] = True
        return mask

    @property
    def dynamic_indices(self) -> tuple[int, ...]:
        """Error components the dynamics f depend on: everything but the IMU errors (they enter
        only the IMU measurement; :attr:`mauv.estimation.hybrid_ekf.HybridModel.active`)."""
        imu = np.arange(self.n_error)[IMU_ERROR_SLICE]
        return tuple(int(i) for i in np.setdiff1d(np.arange(self.n_error), imu))

    @property
    def truth_indices(self) -> np.ndarray:
        """Error-state components scored by the NEES (their truth is a plant output): position,
        attitude, velocity, rotor speeds, Φ — everything except the IMU errors."""
        return np.r_[np.arange(TRUTH_SLICE.start, TRUTH_SLICE.stop), np.arange(N_BASE_ERROR, self.n_error)]

    @property
    def error_names(self) -> tuple[str, ...]:
        return KINEMATIC_NAMES + tuple(f"rotor_speed_{i}" for i in range(self.n_thrusters)) + self.names

    # ---------------------------------------------------------------- state (un)packing
    def split(self, x):
        """(p, q, ν, imu, ω, Φ) of an ambient state vector; imu = [b_g, b_a, s_a, s_g, m_g, m_a] (24),
        ω rotor speeds."""
        r = N_BASE_STATE + self.n_thrusters
        return x[0:3], x[3:7], x[7:13], x[13:N_BASE_STATE], x[N_BASE_STATE:r], x[r:]

    def join(self, p, q, nu, imu, omega, phi):
        return jnp.concatenate([p, q, nu, imu, omega, phi])

    def retract(self, x, dx):
        """x ⊞ δx: q ⊗ exp(δθ), everything else additive."""
        return jnp.concatenate([x[0:3] + dx[0:3], quat.multiply(x[3:7], quat.exp(dx[3:6])), x[7:] + dx[6:]])

    def local(self, x, y):
        """y ⊟ x: δθ = 2·sign(w)·vec(q̂⁻¹ ⊗ q) (both normalised; exact to first order), rest y − x."""
        d = quat.multiply(quat.conjugate(quat.normalize(x[3:7])), quat.normalize(y[3:7]))
        dtheta = 2.0 * jnp.where(d[0] < 0.0, -1.0, 1.0) * d[1:]
        return jnp.concatenate([y[0:3] - x[0:3], dtheta, y[7:] - x[7:]])

    def project(self, x):
        return jnp.concatenate([x[0:3], quat.normalize(x[3:7]), x[7:]])

    # ---------------------------------------------------------------- dynamics
    def vehicle_derivative(self, vp: VehicleParams, x):
        """(ṗ, q̇, ν̇) of the plant (eq. 5.40, ERRATA 5.41) with Φ and the rotor speeds from the state."""
        p, q, nu, _, omega, phi = self.split(x)
        state = PlantState(position=p, attitude=q, velocity=nu, rotor_speed=omega, charge=jnp.zeros(()))
        zeros_n = jnp.zeros(self.n_thrusters, x.dtype)
        deriv, _ = plant_derivative(params_with(vp, self.names, phi), state, zeros_n, jnp.zeros(6, x.dtype))
        return deriv.position, deriv.attitude, deriv.velocity

    def rotor_derivative(self, vp: VehicleParams, omega, u, voltage_noise=0.0):
        """ω̇ of the plant's model: (ω_sp(θ·V(OCV, θ, ω)) − ω)/τ (eqs. 5.25, 5.27, §5.5 bus), u = [θ | OCV]."""
        n = self.n_thrusters
        throttle = jnp.clip(u[:n], -1.0, 1.0)
        v_bus = battery.bus_voltage(vp.battery, vp.thrusters, 1.0, u[n] + voltage_noise, throttle, omega)
        omega_sp = thrusters.speed_setpoint(vp.thrusters, throttle * v_bus)
        return thrusters.rotor_acceleration(vp.thrusters, omega_sp, omega)

    def dynamics(self, vp: VehicleParams, x, u, w):
        """ẋ = f(x, u, w) of the module docstring; ``u`` = [throttle command (n) | pack OCV (V)]."""
        n = self.n_thrusters
        w_volt, w_rotor = w[0], w[1 : 1 + n]
        a_nu, w_imu, w_phi = w[1 + n : 7 + n], w[7 + n : 7 + n + N_IMU_WALK], w[7 + n + N_IMU_WALK :]
        p_dot, q_dot, nu_dot = self.vehicle_derivative(vp, x)
        omega_dot = self.rotor_derivative(vp, self.split(x)[4], u, w_volt) + w_rotor
        constants = jnp.zeros(N_IMU_ERROR - N_IMU_WALK, x.dtype)  # s_g, m_g, m_a: fixed at power-up
        return jnp.concatenate([p_dot, q_dot, nu_dot + a_nu, w_imu, constants, omega_dot, w_phi])

    def hybrid_model(self, vp: VehicleParams) -> HybridModel:
        """The :class:`HybridModel` of this filter for vehicle ``vp`` (a closure; not hashable-stable)."""
        return HybridModel(
            f=lambda x, u, w, t: self.dynamics(vp, x, u, w),
            n_state=self.n_state, n_error=self.n_error, n_noise=self.n_noise,
            retract=self.retract, local=self.local, project=self.project, active=self.dynamic_indices,
        )

    # ---------------------------------------------------------------- measurements
    def imu_measurement(self, vp: VehicleParams, imu_params, x, u, m):
        """[gyro; accel] (6, sensor frame) = (I + S)(I + M)·true_imu(ν, ν̇(x, u), q) + b + m (eqs. 6.19–6.20).

        The sensor room's triad error model (:func:`mauv.sensors.noise.triad_measure`) with the
        filter's b, S = diag(s), M (off-diagonal m) per triad; ``m`` (6) the white noise. ν̇ comes
        from the model, so the accelerometer depends on the rotor speeds and on Φ (thrust/drag);
        this is what makes the accelerometer informative about the parameters.

        ``m`` may also be 12 long: then m[6:] is the model-error acceleration w (body ν̇, the
        process noise of :attr:`~mauv.estimation.online.Tuning.accel_psd` / ``angular_psd``) at the
        sampling instant, which the accelerometer sees directly (ν̇ + w, through the lever arm and
        the mount: M = ∂h/∂m by autodiff). Without it a filter whose process noise is large
        trusts the accelerometer as if ν̇ were known exactly.
        """
        _, q, nu, imu, _, _ = self.split(x)
        bg, ba, sa, sg = imu[0:3], imu[3:6], imu[6:9], imu[9:12]
        mg, ma = imu[12:18], imu[18:24]
        _, _, nu_dot = self.vehicle_derivative(vp, x)
        if m.shape[0] == 12:
            nu_dot, m = nu_dot + m[6:], m[:6]
        gyro, accel = true_imu(imu_params, nu, nu_dot, q)
        gyro = (1.0 + sg) * (gyro + cross_axis(mg) @ gyro) + bg
        accel = (1.0 + sa) * (accel + cross_axis(ma) @ accel) + ba
        return jnp.concatenate([gyro, accel]) + m

    def telemetry_measurement(self, x, u, m):
        """ESC telemetry rotor speeds (rad/s): ω + m (the sensor's white noise and quantisation)."""
        return self.split(x)[4] + m

    def mag_measurement(self, mag_params, x, u, m):
        """Magnetometer (T, sensor frame): A·R(q_m)ᵀR(q)ᵀ m_n + h + m (eq. 6.23 corrected), A, h known."""
        return distort(mag_params, true_field_sensor(mag_params, x[3:7])) + m

    def depth_measurement(self, depth_params, x, u, m):
        """Depth (m) of the pressure port: z + (R(q) r)_z, through the sensor's own p ↔ depth maps."""
        depth = pressure_to_depth(depth_params, true_pressure(depth_params, x[0:3], x[3:7]))
        return jnp.atleast_1d(depth) + m

    def position_measurement(self, vp: VehicleParams, x, u, m, age=0.0):
        """Position fix (m, NED) of the body origin, measured ``age`` s before the estimate's time.

        Latency compensation by back-extrapolation along the model trajectory:
        p(t − Δ) ≈ p − Δ·ṗ + ½Δ²·p̈ with ṗ = R(q)ν₁ and p̈ = R(q)(ν̇₁ + ω × ν₁) (ν̇ from the model),
        error O(Δ³·dp⃛/dt³) — millimetres for Δ = 0.1 s on this vehicle.
        """
        _, q, nu, _, _, _ = self.split(x)
        _, _, nu_dot = self.vehicle_derivative(vp, x)
        velocity = quat.rotate(q, nu[:3])
        accel = quat.rotate(q, nu_dot[:3] + jnp.cross(nu[3:], nu[:3]))
        return x[0:3] - age * velocity + 0.5 * age * age * accel + m
