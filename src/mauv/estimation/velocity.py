"""Body-velocity (surge) estimator: vehicle-model prediction corrected by the accelerometer and by
depth and position fixes (the velocity estimate the thesis' model-based controllers assume, §9.2).

SITL: inputs are sensor outputs (IMU, ESC telemetry, depth, position fix) and the attitude EKF's
outputs (which are themselves computed from sensors only); never the plant's state.

State (12): x = [ν₁ (3, body linear velocity u, v, w, m/s), d (3, body, m/s², acceleration the
model misses), b (3, accelerometer bias in body axes, m/s²), p (3, NED position, m)].
Covariance P (12×12). The error-state names are :data:`ERROR_STATES`.

Process model (one IMU period Δt; ω̂, q̂ from the attitude EKF; rotor speeds ω_r from telemetry):

    ν̇₁ = a_m(ν₁) + d,   a_m = [M⁻¹(τ_thr(ω_r, ν) + τ_lift(ν) − C(ν)ν − D(ν)ν − g(q̂))]₁…₃,  ν = [ν₁, ω̂]
    ḋ = −d/τ_d + w_d     (first-order Gauss–Markov, stationary 1σ σ_d)
    ḃ = w_b              (random walk, the suite's accelerometer bias walk)
    ṗ = R(q̂) ν₁

plus a white process noise w on ν̇₁ (``model_noise``, m/s²/√Hz per body axis). The
accelerometer's h below does not contain w, so w is a velocity random walk only the fixes see;
a real acceleration the model misses reaches the accelerometer and belongs in d. Across the hull
(v, w) it is small, 0.01 (about twice the accelerometer update's own white-noise density): at 0.05
it set the lab mission's lateral velocity error (1σ ≈ 20 mm/s, the fix-limited steady state of a
0.05 random walk against 3 mm fixes at 25 Hz; 10 mm/s RMS measured), the estimate followed each
fix, and the line-of-sight commands carried that noise (docs/estimation.md, "Process noise").
A perception mission keeps 0.05 on every axis (:data:`mauv.mission.runner.PERCEPTION_MODEL_NOISE`).
On surge it stays 0.05: the model's thrust–drag balance is its least certain part (a hull sliding
on a bend's wall is slower than the model), and with 0.01 there the along fixes of a dead-reckoned
(structured-light) estimate corrected the surge too little — the elbow test's odometry error after
the bend doubled.

a_m is evaluated with the plant's own functions (:func:`mauv.vehicle.plant.plant_derivative`;
thesis eq. 5.40, Fossen 2011 eq. 7.190), so the estimator's model is the plant model, not a copy.
Its Jacobian J = ∂a_m/∂ν₁ comes from ``jax.jacfwd``. Discretisation: x ← x + f(x)Δt,
Φ = I + AΔt (A the Jacobian of f) except the exact decay e^{−Δt/τ_d}.

Measurements (Joseph-form updates, :func:`mauv.estimation.attitude._kalman`, or
:func:`_kalman_consider` with ``position_free_axis``):

- accelerometer, every IMU sample: z = R_m f̃ + g R(q̂)ᵀe_z − ω̂×(ω̂×r) = ν̇₁ + ω×ν₁ + b + n
  (specific force, ERRATA eq. 6.20, with gravity and the centripetal lever-arm term removed);
  h = a_m(ν₁) + d + ω̂×ν₁ + b, H = [J + S(ω̂), I, I, 0]. Noise σ_a²/Δt + (g·σ_tilt)² + σ_floor²
  with σ_tilt the attitude EKF's roll/pitch 1σ (the gravity leak of a tilt error);
- depth (when its count changes): z = depth, h = p_z + (R(q̂) r_d)_z;
- position fix (when its count changes): the fix was measured at ``stamp``, t − stamp earlier
  (latency), so h = p − R(q̂) ν₁ (t − stamp), H = [−R(q̂)(t − stamp), 0, 0, I]. A fix that carries
  no information along one direction (``position_free_axis``: the structured-light pipe fix
  measures the radial offset, not the position along the pipe, and names that axis a) gets the
  covariance σ²(I − aaᵀ) + σ_free² aaᵀ with σ_free = :data:`FREE_AXIS_STD_M`; a zero axis means
  a full fix. With ``along_fix`` a delivery may also measure along a (input
  ``position_axis_std`` > 0: a landmark of that 1σ) or not measure across it
  (``position_radial`` 0): R = σ_r²(I − aaᵀ) + σ_a² aaᵀ, σ_free for what it does not measure.

Free-axis fixes (``position_free_axis``). Between landmarks nothing measures the position along a
or the surge, and two couplings of the full filter dominate (docs/estimation.md, measured):
(1) every update that does not measure the position still moves it through the cross-covariance
P_pν that ṗ = R(q̂)ν₁ builds (≈ 3 s × P_uu): each accelerometer, depth and radial-fix update moved
the along-pipe position by ≈ 3 s × its velocity correction — the 21 % along-pipe lag of the
perception mission; (2) the accelerometer update infers the surge through the model's damping
slope ∂a_m/∂u, turning the accelerometer's residual bias into a surge error δa/|∂a_m/∂u| (8 %) and
a measured deceleration at a wall contact into a *faster* surge. So in this mode the gain of an
update is K' = M K (:func:`_kalman_consider`), M removing what the update does not measure: the
accelerometer moves neither p nor u, the depth not p_n, p_e, the radial fix not p along a, an
along-only fix not p across a; the Joseph form keeps P the exact covariance of that gain. The
position along a is then exactly the integral of R(q̂)ν₁ until a landmark.

Landmarks (``along_fix``): an along-axis fix whose innovation a·y exceeds
:data:`LANDMARK_GATE_SIGMA` (4) σ of aᵀSa is rejected (the along part only; counted): a wrong map
match lies a pipe end (≥ 1 m in the lab) away, a right one outside 4σ with probability 6·10⁻⁵.

One-sided bounds (``along_bound``; input ``position_axis_bound`` > 0, its 1σ): the delivery says
only that the position along a (which then points "ahead") is at most the fix's, a·p ≤ a·z —
light still on the pipe's wall ahead of the camera says the end is still ahead
(:mod:`mauv.perception.landmarks`, step 6). Where the delayed estimate a·(p − R(q̂)ν₁(t − stamp))
is beyond it, the mean is moved back onto it with the along-only gain of a fix of that 1σ
(K' = M P hᵀ/(h P hᵀ + σ²), M keeping p across a; ν, d and b follow through their correlations)
and the covariance is left as it is: the estimate projection for an active inequality constraint
(D. Simon, "Kalman filtering with state constraints: a survey of linear and nonlinear algorithms",
IET Control Theory Appl. 4(8), 2010, §2.4), with P kept conservatively — a bound is not a landmark:
it is neither counted as one nor lets the guidance confirm an arrival. Where the estimate
satisfies the bound nothing changes.

Accelerometer gate (``accel_gate_nis``, a χ²(3) threshold; None: off): a sample whose innovation
NIS exceeds it is skipped — an impulse the model cannot know, a wall contact — at most
``accel_gate_max_rejects`` in a row, then every sample is taken until one passes again.

Observability. Position fixes make ν₁ observable (p integrates R ν₁) and, with them, b and d.
Without fixes the accelerometer only sees ν̇₁ + ω×ν₁ + b: a constant velocity error is invisible
to it, so the *mean* surge speed is model-driven (thrust from the measured rotor speeds balanced
by the damping), with the accelerometer adding the fast part of the acceleration the model
misses (d) and the bias b absorbing the persistent offset; ``velocity_std`` grows accordingly.
Depth makes the heave component (through R(q̂)) partly observable.

Outputs: ``velocity`` (3, body, surge first), ``velocity_std`` (3), ``position`` (3, NED),
``position_std`` (3), ``position_std_max`` (m, √λ_max of the position covariance: the largest 1σ
in any direction), ``accel_bias`` (3), ``disturbance`` (3, d), and for velocity-aided attitude
estimation ``kinematic_accel`` = a_m(ν̂₁) + ω̂×ν̂₁ (3, body, m/s², the *model* part only, so a tilt
error in the accelerometer cannot feed back through it) with ``kinematic_accel_std`` (3);
``landmarks_accepted``, ``landmarks_rejected``, ``landmark_nis`` (the gate of ``along_fix``) and
``accel_rejects`` (samples skipped in a row by the accelerometer gate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mauv.core import quaternion as quat
from mauv.core.block import Block
from mauv.core.linalg import ldl_pivots, ldl_solve, symmetric3_max_eigenvalue
from mauv.core.pytree import pytree_dataclass
from mauv.estimation.attitude import _kalman, covariance_fault, describe_covariance_fault
from mauv.vehicle.params import VehicleParams
from mauv.vehicle.plant import PlantState, plant_derivative
from mauv.world.hydro import aligned_drag_wrench

Array = Any

ERROR_STATES = (
    "u (surge velocity, m/s)", "v (sway velocity, m/s)", "w (heave velocity, m/s)",
    "d_x (unmodelled acceleration, body x, m/s^2)", "d_y (unmodelled acceleration, body y, m/s^2)",
    "d_z (unmodelled acceleration, body z, m/s^2)",
    "b_x (accelerometer bias, body x, m/s^2)", "b_y (accelerometer bias, body y, m/s^2)",
    "b_z (accelerometer bias, body z, m/s^2)",
    "p_n (north position, m)", "p_e (east position, m)", "p_d (down position, m)",
)
_INPUT_NAMES = ("accel", "rotor_speed", "depth", "position", "attitude")
#: 1σ (m) given to a position fix along the axis it does not measure (``position_free_axis``).
FREE_AXIS_STD_M = 1e3
#: Gate (σ) of an along-axis fix (``along_fix``): rejected when its innovation exceeds this many σ
#: of its predicted spread (module docstring, "Landmarks").
LANDMARK_GATE_SIGMA = 4.0
_V, _D, _B, _P = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)


@pytree_dataclass
class VelocityEstimatorParams:
    """Parameters (array leaves). ``vehicle``: :class:`VehicleParams` (``build_params(design)``).

    Sensor facts: ``imu_mount`` (4), ``lever_arm`` (3, m), ``gravity`` (m/s²), ``imu_dt`` (s),
    ``accel_noise`` (m/s²/√Hz), ``accel_bias_walk`` (m/s²/√s), ``accel_bias_std0`` (m/s², the suite's
    turn-on 1σ), ``depth_lever_arm`` (3, m), ``depth_noise`` (m, 1σ), ``position_noise`` (m, 1σ).
    Tuning: ``model_noise`` (3, m/s²/√Hz, white error of ν̇₁ per body axis), ``disturbance_std``
    (m/s², σ_d; a scalar or one per body axis — the perception mission's is 0.03 on surge,
    :data:`mauv.mission.runner.PERCEPTION_DISTURBANCE_STD`), ``disturbance_tau`` (s, τ_d),
    ``accel_floor`` (m/s²), initial 1σ ``velocity_std0`` (m/s) and ``position_std0`` (m).
    ``pipe``: an optional :class:`PipeDragModel` — the vehicle flies in a pipe, whose blockage drag
    the model then includes (None: open water).
    """

    vehicle: VehicleParams
    imu_mount: Array
    lever_arm: Array
    gravity: Array
    imu_dt: Array
    accel_noise: Array
    accel_bias_walk: Array
    accel_bias_std0: Array
    depth_lever_arm: Array
    depth_noise: Array
    position_noise: Array
    model_noise: Array
    disturbance_std: Array
    disturbance_tau: Array
    accel_floor: Array
    velocity_std0: Array
    position_std0: Array
    pipe: Any = None


@pytree_dataclass
class PipeDragModel:
    """The pipe an estimator knows it flies in: ``hydro`` the world's
    :class:`~mauv.world.hydro.HydroParams` and ``radius`` (m) the pipe's inner radius. The model's
    acceleration then includes :func:`mauv.world.hydro.aligned_drag_wrench` (the hull centred and
    aligned: the estimator does not know its pose in the pipe well enough for the lateral terms)."""

    hydro: Any
    radius: Array


def local_pipe_model(pipe: PipeDragModel, radius) -> PipeDragModel:
    """``pipe`` at the map's local wall ``radius`` (m) — a chamber's blockage drag is not its pipe's;
    a non-finite or non-positive ``radius`` (no map sample yet) keeps ``pipe.radius``."""
    ok = jnp.isfinite(radius) & (radius > 0)
    return PipeDragModel(hydro=pipe.hydro, radius=jnp.where(ok, radius, pipe.radius))


@dataclass(frozen=True)
class VelocityTuning:
    """Tuning of :class:`VelocityEstimator` (see :class:`VelocityEstimatorParams`)."""

    #: white noise on ν̇₁ per body axis (u, v, w), m/s²/√Hz (module docstring); a number sets all three
    model_noise: float | tuple[float, float, float] = (0.05, 0.01, 0.01)
    disturbance_std_m_s2: float = 0.3
    disturbance_tau_s: float = 0.5
    accel_floor_m_s2: float = 0.05
    velocity_std0_m_s: float = 0.2
    position_std0_m: float = 10.0

    def __post_init__(self) -> None:
        positive = lambda v: isinstance(v, (int, float)) and math.isfinite(v) and v > 0  # noqa: E731
        bad = [f"{k}={v!r} must be a positive finite number" for k, v in vars(self).items()
               if k != "model_noise" and not positive(v)]
        noise = self.model_noise
        triple = isinstance(noise, (tuple, list)) and len(noise) == 3 and all(map(positive, noise))
        if not (positive(noise) or triple):
            bad.insert(0, f"model_noise={noise!r} must be a positive finite number or three of them (u, v, w)")
        if bad:
            raise ValueError("VelocityTuning: " + "; ".join(bad))


def velocity_params(
    vehicle: VehicleParams,
    *,
    imu_rate_hz: float,
    accel_noise: float,
    accel_bias_walk: float = 0.0,
    accel_bias_std0: float = 0.05,
    gravity: float = 9.80665,
    imu_mount=(1.0, 0.0, 0.0, 0.0),
    lever_arm=(0.0, 0.0, 0.0),
    depth_lever_arm=(0.0, 0.0, 0.0),
    depth_noise: float = 0.01,
    position_noise: float = 0.05,
    tuning: VelocityTuning | None = None,
) -> VelocityEstimatorParams:
    """Parameters from sensor facts (SI) and the vehicle model."""
    tuning = tuning or VelocityTuning()
    checks = {"imu_rate_hz": imu_rate_hz, "accel_noise": accel_noise, "gravity": gravity,
              "depth_noise": depth_noise, "position_noise": position_noise}
    bad = [f"{k}={v!r} must be positive" for k, v in checks.items() if not (math.isfinite(v) and v > 0)]
    bad += [f"{k}={v!r} must be ≥ 0" for k, v in {"accel_bias_walk": accel_bias_walk, "accel_bias_std0": accel_bias_std0}.items()
            if not (math.isfinite(v) and v >= 0)]
    if bad:
        raise ValueError("velocity_params: " + "; ".join(bad))
    f = lambda x: np.asarray(x, dtype=float)  # noqa: E731
    return VelocityEstimatorParams(
        vehicle=jax.tree.map(f, vehicle),
        imu_mount=f(quat.normalize(f(imu_mount))),
        lever_arm=f(lever_arm),
        gravity=f(gravity),
        imu_dt=f(1.0 / imu_rate_hz),
        accel_noise=f(accel_noise),
        accel_bias_walk=f(accel_bias_walk),
        accel_bias_std0=f(max(accel_bias_std0, 1e-4)),
        depth_lever_arm=f(depth_lever_arm),
        depth_noise=f(depth_noise),
        position_noise=f(position_noise),
        model_noise=f(np.broadcast_to(np.asarray(tuning.model_noise, dtype=float), (3,))),
        disturbance_std=f(tuning.disturbance_std_m_s2),
        disturbance_tau=f(tuning.disturbance_tau_s),
        accel_floor=f(tuning.accel_floor_m_s2),
        velocity_std0=f(tuning.velocity_std0_m_s),
        position_std0=f(tuning.position_std0_m),
    )


def suite_velocity_params(suite, vehicle: VehicleParams, tuning: VelocityTuning | None = None) -> VelocityEstimatorParams:
    """:class:`VelocityEstimatorParams` from a sensor suite's calibration facts and the vehicle model.

    Depth noise is the pressure noise (with the quantisation variance LSB²/12) over ρg; position
    noise is the fix's 1σ.
    """
    imu, depth, pos = suite.imu, suite.depth, suite.position
    rho_g = depth.density() * depth.gravity_m_s2
    dp = depth.params()
    depth_noise = math.sqrt(float(dp.noise_std) ** 2 + float(dp.lsb) ** 2 / 12.0) / rho_g
    return velocity_params(
        vehicle,
        imu_rate_hz=imu.rate_hz,
        accel_noise=imu.accel.noise_density,
        accel_bias_walk=imu.accel.bias_walk,
        accel_bias_std0=imu.accel.turn_on_bias,
        gravity=imu.gravity_m_s2,
        imu_mount=imu.mount_quaternion(),
        lever_arm=imu.lever_arm_m,
        depth_lever_arm=depth.lever_arm_m,
        depth_noise=max(depth_noise, 1e-4),
        position_noise=max(pos.noise_m, 1e-4),
        tuning=tuning,
    )


def model_acceleration(vp: VehicleParams, velocity, rates, attitude, rotor_speed, pipe: PipeDragModel | None = None):
    """Linear rows of ν̇ = M⁻¹(τ_thr + τ_lift − Cν − Dν − g(q) + τ_pipe) at ν = [velocity, rates]
    (body, m/s²), from :func:`mauv.vehicle.plant.plant_derivative` with the measured rotor speeds
    (thesis eq. 5.40); τ_pipe the blockage drag of ``pipe`` (:class:`PipeDragModel`; None: 0)."""
    x = PlantState(
        position=jnp.zeros(3),
        attitude=attitude,
        velocity=jnp.concatenate([velocity, rates]),
        rotor_speed=rotor_speed,
        charge=jnp.zeros(()),
    )
    wrench = jnp.zeros(6) if pipe is None else aligned_drag_wrench(pipe.hydro, vp, velocity, pipe.radius)
    deriv, _ = plant_derivative(vp, x, jnp.zeros_like(rotor_speed), wrench)
    return deriv.velocity[:3]


@pytree_dataclass
class VelocityEstimatorState:
    """x (12) = [ν₁, d, b, p], cov (12×12), the counts last seen, ``started`` (first position fix
    seen: p is then initialised from it), ``fault`` (latched input fault), and for ``along_fix``
    the along-axis fixes accepted and rejected by the gate and the last one's NIS."""

    x: Array
    cov: Array
    imu_count: Array
    depth_count: Array
    position_count: Array
    started: Array
    fault: Array
    landmarks_accepted: Array
    landmarks_rejected: Array
    landmark_nis: Array
    accel_rejects: Array


def _kalman_consider(cov, h, r, y, keep):
    """Joseph-form update whose gain leaves some state directions unchanged: K' = M K with
    K = P Hᵀ S⁻¹ and ``keep`` M (12×12, the identity minus the projector on the directions kept
    out), P⁺ = (I − K'H) P (I − K'H)ᵀ + K' R K'ᵀ — the Joseph form is the exact covariance of any
    gain, so P stays consistent (the untouched directions are treated like the "consider" states of
    S. F. Schmidt's filter, Advances in Control Systems 3, 1966); P⁺ is symmetrised. Returns
    (δx, P⁺, NIS yᵀS⁻¹y, ok); ``ok`` is False if S is not positive-definite."""
    s = h @ cov @ h.T + r
    ok = jnp.all(ldl_pivots(s) > 0)
    s = jnp.where(ok, s, jnp.eye(s.shape[0]))
    solved = ldl_solve(s, jnp.concatenate([h @ cov, y[:, None]], axis=1))
    k = keep @ solved[:, :-1].T
    ikh = jnp.eye(cov.shape[0]) - k @ h
    cov_new = ikh @ cov @ ikh.T + k @ r @ k.T
    return k @ y, 0.5 * (cov_new + cov_new.T), y @ solved[:, -1], ok


def _frame_of(axis):
    """Rows (a, b₁, b₂): an orthonormal frame whose first row is the unit ``axis`` (b₁ ⟂ a built from
    the world axis least aligned with a, b₂ = a × b₁)."""
    k = jnp.argmin(jnp.abs(axis))
    b1 = jnp.cross(axis, jnp.eye(3)[k])
    b1 = b1 / jnp.maximum(jnp.linalg.norm(b1), 1e-12)
    return jnp.stack([axis, b1, jnp.cross(axis, b1)])


@dataclass(frozen=True)
class VelocityEstimator(Block):
    """Body-velocity EKF block (module docstring). Params: :class:`VelocityEstimatorParams`.

    Inputs: from the attitude EKF ``attitude`` (4), ``rates`` (3), ``attitude_std`` (3); from the IMU
    ``accel`` (3, sensor frame), ``imu_count``; from telemetry ``rotor_speed`` (n); and, if the
    static flags ``use_depth`` / ``use_position`` are set, ``depth``, ``depth_count`` and
    ``position`` (3), ``position_count``, ``position_stamp``; with ``position_free_axis`` also
    ``position_axis`` (3, NED: the direction the fix does not measure, module docstring), and with
    ``along_fix`` ``position_axis_std`` (m: > 0 when this fix measures along the axis too, a
    landmark) and ``position_radial`` (0/1: its radial part is measured), with ``along_bound`` also
    ``position_axis_bound`` (m: > 0 when the fix's along part is a one-sided bound of that 1σ, the
    axis pointing the way it bounds; module docstring); with ``local_pipe``
    ``pipe_radius`` (m, the map's wall radius where the estimate is, e.g. ``guidance.pipe_radius``):
    the blockage drag of ``pipe`` then uses it instead of ``pipe.radius`` (a non-finite or
    non-positive sample falls back to ``pipe.radius``). Static tuning:
    ``accel_gate_nis`` (χ²(3) threshold of the accelerometer gate, None: off) and
    ``accel_gate_max_rejects`` (samples).
    """

    rate_hz: float | None = 250.0
    use_depth: bool = True
    use_position: bool = True
    position_free_axis: bool = False
    along_fix: bool = False
    along_bound: bool = False
    local_pipe: bool = False
    accel_gate_nis: float | None = None
    accel_gate_max_rejects: int = 25
    output_labels: dict = field(
        default_factory=lambda: {
            "velocity": ("u", "v", "w"), "velocity_std": ("u", "v", "w"),
            "position": ("n", "e", "d"), "position_std": ("n", "e", "d"),
            "accel_bias": ("x", "y", "z"), "disturbance": ("x", "y", "z"),
            "kinematic_accel": ("x", "y", "z"), "kinematic_accel_std": ("x", "y", "z"),
        },
        compare=False,
        hash=False,
    )

    def __post_init__(self) -> None:
        gate = self.accel_gate_nis
        if gate is not None and not (isinstance(gate, (int, float)) and math.isfinite(gate) and gate > 0):
            raise ValueError(f"velocity estimator {self.name!r}: accel_gate_nis = {gate!r}: must be None or a "
                             "positive number (a χ²(3) threshold, e.g. 16.27 for 99.9 %)")
        if not (isinstance(self.accel_gate_max_rejects, int) and self.accel_gate_max_rejects >= 0):
            raise ValueError(f"velocity estimator {self.name!r}: accel_gate_max_rejects = "
                             f"{self.accel_gate_max_rejects!r}: must be an integer >= 0")
        if self.along_fix and not (self.use_position and self.position_free_axis):
            raise ValueError(f"velocity estimator {self.name!r}: along_fix needs use_position and position_free_axis "
                             "(an along-axis fix is a free-axis fix that sometimes measures along its axis)")
        if self.along_bound and not self.along_fix:
            raise ValueError(f"velocity estimator {self.name!r}: along_bound needs along_fix "
                             "(a one-sided bound is delivered in place of a landmark)")

    @property
    def inputs(self) -> tuple[str, ...]:  # type: ignore[override]
        names = ("attitude", "rates", "attitude_std", "accel", "imu_count", "rotor_speed")
        if self.use_depth:
            names += ("depth", "depth_count")
        if self.use_position:
            names += ("position", "position_count", "position_stamp")
            if self.position_free_axis:
                names += ("position_axis",)
                if self.along_fix:
                    names += ("position_axis_std", "position_radial")
                    if self.along_bound:
                        names += ("position_axis_bound",)
        if self.local_pipe:
            names += ("pipe_radius",)
        return names

    def init(self, params: VelocityEstimatorParams, key) -> VelocityEstimatorState:
        p = params
        if self.local_pipe and p.pipe is None:
            raise ValueError(f"velocity estimator {self.name!r}: local_pipe needs params.pipe (a PipeDragModel: "
                             "the pipe whose radius the map's pipe_radius replaces); got None (open water)")
        var = jnp.concatenate([
            jnp.full(3, p.velocity_std0**2),
            jnp.full(3, p.disturbance_std**2),
            jnp.full(3, p.accel_bias_std0**2),
            jnp.full(3, p.position_std0**2),
        ])
        return VelocityEstimatorState(
            x=jnp.zeros(12),
            cov=jnp.diag(var),
            imu_count=jnp.zeros(()),
            depth_count=jnp.zeros(()),
            position_count=jnp.zeros(()),
            started=jnp.asarray(False),
            fault=jnp.int32(0),
            landmarks_accepted=jnp.zeros(()),
            landmarks_rejected=jnp.zeros(()),
            landmark_nis=jnp.zeros(()),
            accel_rejects=jnp.zeros((), jnp.int32),
        )

    def step(self, p: VelocityEstimatorParams, s: VelocityEstimatorState, inputs, t):
        dt = p.imu_dt
        q = inputs["attitude"]
        q_ok = jnp.all(jnp.isfinite(q)) & (jnp.linalg.norm(q) > 0.5)
        q = jnp.where(q_ok, quat.normalize(jnp.where(q_ok, q, jnp.array([1.0, 0.0, 0.0, 0.0]))), jnp.array([1.0, 0.0, 0.0, 0.0]))
        omega = jnp.where(jnp.all(jnp.isfinite(inputs["rates"])), inputs["rates"], 0.0)
        rotor = inputs["rotor_speed"]
        rotor_ok = jnp.all(jnp.isfinite(rotor))
        rotor = jnp.where(rotor_ok, rotor, 0.0)
        accel_ok = jnp.all(jnp.isfinite(inputs["accel"]))
        imu_count = inputs["imu_count"]
        new_imu = (imu_count != s.imu_count) & (imu_count > 0)
        run = new_imu & accel_ok & q_ok

        x, cov = s.x, s.cov
        nu = x[_V]
        rot = quat.rotation_matrix(q)

        # --- prediction over one IMU period
        pipe = local_pipe_model(p.pipe, inputs["pipe_radius"]) if self.local_pipe else p.pipe
        a_fn = lambda v: model_acceleration(p.vehicle, v, omega, q, rotor, pipe)  # noqa: E731
        jac, a_m = jax.jacfwd(lambda v: (a_fn(v), a_fn(v)), has_aux=True)(nu)
        decay = jnp.exp(-dt / p.disturbance_tau)
        x_pred = jnp.concatenate([
            nu + (a_m + x[_D]) * dt,
            x[_D] * decay,
            x[_B],
            x[_P] + rot @ nu * dt,
        ])
        eye3, z3 = jnp.eye(3), jnp.zeros((3, 3))
        phi = jnp.block([
            [eye3 + jac * dt, eye3 * dt, z3, z3],
            [z3, eye3 * decay, z3, z3],
            [z3, z3, eye3, z3],
            [rot * dt, z3, z3, eye3],
        ])
        qn = jnp.concatenate([
            jnp.broadcast_to(p.model_noise**2 * dt, (3,)),
            jnp.full(3, p.disturbance_std**2 * (1.0 - decay**2)),
            jnp.full(3, p.accel_bias_walk**2 * dt),
            jnp.full(3, 1e-12),
        ])
        cov_pred = phi @ cov @ phi.T + jnp.diag(qn)

        # --- accelerometer update
        f_b = quat.rotate(p.imu_mount, jnp.where(accel_ok, inputs["accel"], 0.0))
        z_acc = f_b + p.gravity * quat.inertial_z_in_body(q) - jnp.cross(omega, jnp.cross(omega, p.lever_arm))
        # a_m and J are evaluated once per step, at the prior ν₁; within the step a_m is used in its
        # linearisation a_m(ν) ≈ a_m(ν₁) + J(ν − ν₁) (ν moves by ~a·Δt, a few mm/s, in a step)
        nu_p = x_pred[_V]
        a_p = a_m + jac @ (nu_p - nu)
        h_acc = a_p + x_pred[_D] + jnp.cross(omega, nu_p) + x_pred[_B]
        big_h = jnp.concatenate([jac + quat.skew(omega), eye3, eye3, z3], axis=1)
        tilt = jnp.linalg.norm(jnp.where(jnp.all(jnp.isfinite(inputs["attitude_std"])), inputs["attitude_std"][:2], 0.0))
        var = p.accel_noise**2 / dt + (p.gravity * tilt) ** 2 + p.accel_floor**2
        if self.position_free_axis:
            keep_acc = jnp.diag(jnp.ones(12).at[_P].set(0.0).at[0].set(0.0))
            dx, cov_u, nis_acc, ok = _kalman_consider(cov_pred, big_h, var * eye3, z_acc - h_acc, keep_acc)
        else:
            dx, cov_u, nis_acc, ok = _kalman(cov_pred, big_h, var * eye3, z_acc - h_acc)
        accel_rejects = s.accel_rejects
        if self.accel_gate_nis is not None:
            # innovation gate (module docstring, "Accelerometer gate"): an impulse the model cannot
            # know (a wall contact) is skipped, at most accel_gate_max_rejects samples in a row;
            # then every sample is taken until one passes the gate again
            large = nis_acc > self.accel_gate_nis
            outlier = large & (s.accel_rejects < self.accel_gate_max_rejects)
            ok = ok & ~outlier
            count = jnp.where(large, jnp.minimum(s.accel_rejects + 1, self.accel_gate_max_rejects), 0)
            accel_rejects = jnp.where(run, count, s.accel_rejects)
        x_upd = jnp.where(ok, x_pred + dx, x_pred)
        cov_upd = jnp.where(ok, cov_u, cov_pred)
        x = jnp.where(run, x_upd, x)
        cov = jnp.where(run, cov_upd, cov)

        faults = [~accel_ok & new_imu, ~rotor_ok, jnp.asarray(False), jnp.asarray(False), ~q_ok & new_imu]
        depth_count, position_count, started = s.depth_count, s.position_count, s.started
        accepted, rejected, landmark_nis = s.landmarks_accepted, s.landmarks_rejected, s.landmark_nis

        # --- depth fix
        if self.use_depth:
            depth_count = inputs["depth_count"]
            depth_ok = jnp.isfinite(inputs["depth"])
            new_depth = (depth_count != s.depth_count) & (depth_count > 0)
            offset = (rot @ p.depth_lever_arm)[2]
            h_row = jnp.zeros((1, 12)).at[0, 11].set(1.0)
            y = jnp.where(depth_ok, inputs["depth"], 0.0) - (x[11] + offset)
            if self.position_free_axis:
                keep_d = jnp.diag(jnp.ones(12).at[9:11].set(0.0))
                dx, cov_u, _, ok = _kalman_consider(cov, h_row, jnp.eye(1) * p.depth_noise**2, y[None], keep_d)
            else:
                dx, cov_u, _, ok = _kalman(cov, h_row, jnp.eye(1) * p.depth_noise**2, y[None])
            use = new_depth & depth_ok & ok
            x = jnp.where(use, x + dx, x)
            cov = jnp.where(use, cov_u, cov)
            faults[2] = new_depth & ~depth_ok

        # --- position fix (delayed by t − stamp)
        if self.use_position:
            position_count = inputs["position_count"]
            fix = inputs["position"]
            fix_ok = jnp.all(jnp.isfinite(fix)) & jnp.isfinite(inputs["position_stamp"])
            new_fix = (position_count != s.position_count) & (position_count > 0)
            lag = jnp.clip(t - inputs["position_stamp"], 0.0, 10.0)
            fix = jnp.where(fix_ok, fix, 0.0)
            # the first fix initialises the position (the prior on p is uninformative)
            first = new_fix & fix_ok & ~s.started
            x = jnp.where(first, x.at[_P].set(fix + rot @ x[_V] * lag), x)
            h_pos = jnp.concatenate([-rot * lag, z3, z3, eye3], axis=1)
            y = fix - (x[_P] - rot @ x[_V] * lag)
            r_pos = eye3 * p.position_noise**2
            if self.position_free_axis:
                axis = jnp.where(jnp.all(jnp.isfinite(inputs["position_axis"])), inputs["position_axis"], 0.0)
                norm = jnp.linalg.norm(axis)
                axis = jnp.where(norm > 0.5, axis / jnp.where(norm > 0.5, norm, 1.0), 0.0)
                free_axis = norm > 0.5
                if self.along_fix:
                    along_std = inputs["position_axis_std"]
                    along = free_axis & jnp.isfinite(along_std) & (along_std > 0.0) & (along_std < FREE_AXIS_STD_M)
                    along_std = jnp.where(along, along_std, FREE_AXIS_STD_M)
                    radial = (inputs["position_radial"] > 0.5) | ~free_axis
                else:
                    along, along_std, radial = jnp.asarray(False), jnp.asarray(FREE_AXIS_STD_M), jnp.asarray(True)
                # landmark gate: the along-axis innovation against its predicted 1σ (module docstring)
                y_a = axis @ y
                s_a = axis @ (h_pos @ cov @ h_pos.T) @ axis + along_std**2
                nis_a = y_a**2 / s_a
                accept = along & (nis_a <= LANDMARK_GATE_SIGMA**2)
                # in the basis (a, b₁, b₂) the fix measures along a (a landmark) and/or across it
                # (the radial fix); a direction it does not measure is left out of the update (its
                # row of H is zero, its noise 1: no 10⁶ m² in S) and out of the gain on p (module
                # docstring, "Free-axis fixes"): what the fix does not measure it must not move
                basis = jnp.where(free_axis, _frame_of(axis), eye3)
                measured = jnp.where(free_axis, jnp.stack([accept, radial, radial]), jnp.ones(3, bool))
                h_b = jnp.where(measured[:, None], basis @ h_pos, 0.0)
                y_b = jnp.where(measured, basis @ y, 0.0)
                sig_b = jnp.where(free_axis, jnp.stack([along_std, p.position_noise, p.position_noise]), p.position_noise)
                r_b = jnp.diag(jnp.where(measured, sig_b**2, 1.0))
                keep_p = basis.T @ jnp.diag(measured.astype(float)) @ basis
                keep = jnp.eye(12).at[_P, _P].set(keep_p)
                dx, cov_u, _, ok = _kalman_consider(cov, h_b, r_b, y_b, keep)
                ok = ok & (radial | accept)
                landmark = new_fix & fix_ok & along
                accepted = s.landmarks_accepted + jnp.where(landmark & accept & ok, 1.0, 0.0)
                rejected = s.landmarks_rejected + jnp.where(landmark & ~accept, 1.0, 0.0)
                landmark_nis = jnp.where(landmark, nis_a, s.landmark_nis)
            else:
                dx, cov_u, _, ok = _kalman(cov, h_pos, r_pos, y)
            use = new_fix & fix_ok & ok
            x = jnp.where(use, x + dx, x)
            cov = jnp.where(use, cov_u, cov)
            if self.along_bound:
                # one-sided bound a·p ≤ a·z (module docstring): the mean onto it, the covariance kept
                bound_std = inputs["position_axis_bound"]
                bounded = new_fix & fix_ok & free_axis & jnp.isfinite(bound_std) & (bound_std > 0.0)
                h_a = axis @ h_pos
                y_a = axis @ (fix - (x[_P] - rot @ x[_V] * lag))
                s_a = h_a @ cov @ h_a + jnp.where(bounded, bound_std, 1.0) ** 2
                keep_a = jnp.eye(12).at[_P, _P].set(jnp.outer(axis, axis))
                x = jnp.where(bounded & (y_a < 0.0), x + keep_a @ (cov @ h_a) * (y_a / s_a), x)
            started = s.started | (new_fix & fix_ok)
            faults[3] = new_fix & ~fix_ok

        bad = jnp.stack(faults)
        index = jnp.argmax(bad)
        fault = jnp.where((s.fault == 0) & jnp.any(bad), 3 * 16 + index, s.fault).astype(jnp.int32)

        new = VelocityEstimatorState(
            x=x, cov=cov,
            imu_count=imu_count.astype(s.imu_count.dtype),
            depth_count=jnp.asarray(depth_count, s.depth_count.dtype),
            position_count=jnp.asarray(position_count, s.position_count.dtype),
            started=started, fault=fault,
            landmarks_accepted=accepted, landmarks_rejected=rejected, landmark_nis=landmark_nis,
            accel_rejects=jnp.asarray(accel_rejects, jnp.int32),
        )
        std = jnp.sqrt(jnp.maximum(jnp.diagonal(cov), 0.0))
        nu_new = x[_V]
        a_k = a_m + jac @ (nu_new - nu) + jnp.cross(omega, nu_new)
        j_k = jac + quat.skew(omega)
        nu = nu_new
        a_k_std = jnp.sqrt(jnp.maximum(jnp.diagonal(j_k @ cov[_V, _V] @ j_k.T), 0.0) + p.disturbance_std**2)
        outputs = {
            "velocity": nu,
            "velocity_std": std[_V],
            "position": x[_P],
            "position_std": std[_P],
            # the largest 1σ over all directions, √λ_max of the position covariance (an upper bound
            # on the σ along any axis, e.g. along a pipe whose axis is not a NED axis)
            "position_std_max": jnp.sqrt(jnp.maximum(symmetric3_max_eigenvalue(cov[_P, _P]), 0.0)),
            "accel_bias": x[_B],
            "disturbance": x[_D],
            "kinematic_accel": a_k,
            "kinematic_accel_std": a_k_std,
            "landmarks_accepted": accepted,
            "landmarks_rejected": rejected,
            "landmark_nis": landmark_nis,
            "accel_rejects": accel_rejects.astype(float),
        }
        return new, outputs

    def health(self, params: VelocityEstimatorParams, state: VelocityEstimatorState):
        return jnp.where(state.fault > 0, state.fault, covariance_fault(state.cov)).astype(jnp.int32)

    def describe_fault(self, code: int) -> str:
        return describe_covariance_fault(code, ERROR_STATES, _INPUT_NAMES)


def velocity_connections(
    name: str = "velocity",
    attitude: str = "attitude",
    imu: str = "imu",
    telemetry: str = "telemetry",
    depth: str | None = "depth",
    position: str | None = "position",
) -> dict[str, str]:
    """Connections of a :class:`VelocityEstimator` named ``name`` (``depth``/``position`` None: not
    used; build the block with ``use_depth``/``use_position`` to match; a block built with
    ``position_free_axis`` also needs its ``position_axis`` connected, one with ``along_fix`` also
    ``position_axis_std`` and ``position_radial``: see mauv.mission.runner._with_structured_light)."""
    c = {
        f"{name}.attitude": f"{attitude}.attitude",
        f"{name}.rates": f"{attitude}.rates",
        f"{name}.attitude_std": f"{attitude}.attitude_std",
        f"{name}.accel": f"{imu}.accel",
        f"{name}.imu_count": f"{imu}.count",
        f"{name}.rotor_speed": f"{telemetry}.rotor_speed",
    }
    if depth is not None:
        c |= {f"{name}.depth": f"{depth}.depth", f"{name}.depth_count": f"{depth}.count"}
    if position is not None:
        c |= {
            f"{name}.position": f"{position}.position",
            f"{name}.position_count": f"{position}.count",
            f"{name}.position_stamp": f"{position}.stamp",
        }
    return c
