"""Attitude and gyro-bias estimation: a quaternion multiplicative error-state EKF (MEKF).

The filter consumes sensor outputs only (the IMU's ``gyro``/``accel``/``count`` and the
magnetometer's ``mag``/``count``, signal contract of ``mauv.sensors``) and calibration facts of the
sensor suite (mount quaternions, lever arm, noise densities, local field model). It never reads
the plant.

Frames and conventions (DESIGN.md): NED inertial frame, body x fwd / y stbd / z down; q = [w,x,y,z]
Hamilton, scalar first, body→NED. Sensor vectors are brought into the body frame with the mount
quaternion, v_b = q_mount ⊗ v_s ⊗ q_mount*.

State. Nominal attitude q̂ and gyro bias b̂ (rad/s, *body* frame, b̂ = R_mount·b_sensor). Error
state δx = [δθ, δb] (6), with the true attitude q = q̂ ⊗ Exp(δθ) (δθ a *body-frame* rotation
vector, the "local"/right perturbation) and b = b̂ + δb. Covariance P = E[δx δxᵀ] (6×6).
References: F. L. Markley and J. L. Crassidis, *Fundamentals of Spacecraft Attitude
Determination and Control*, Springer 2014, §6.2.4 (the MEKF); J. Solà, *Quaternion kinematics
for the error-state Kalman filter*, arXiv:1711.02508, 2017, §§5–7 (local perturbations, the
error reset).

Propagation (one IMU period Δt, bias-corrected mean rate ω̄ = ½(ω̃ₖ₋₁ + ω̃ₖ) − b̂, ω̃ the gyro in
body axes; the trapezoidal mean makes the attitude integration second-order accurate):

    q̂ ← q̂ ⊗ Exp(ω̄ Δt)                                          (thesis eq. 6.15–6.16)
    Φ = [[Exp(−ω̄Δt) as a matrix, −I Δt], [0, I]]            (δθ̇ = −ω̄×δθ − δb − n_g; δḃ = n_b)
    Q = [[σ_g²Δt + σ_b²Δt³/3, −σ_b²Δt²/2], [−σ_b²Δt²/2, σ_b²Δt]] ⊗ I₃  (Markley & Crassidis eq. 6.83)
    P ← Φ P Φᵀ + Q

with σ_g the gyro white-noise density (rad/s/√Hz, angle random walk, thesis eq. 6.22) and σ_b the
bias random walk (rad/s/√s, eq. 6.21) of the suite, plus the gyro scale/cross-axis error as a
correlated rate error (correlation time ``scale_corr_s``, 0 = off) and, on a saturated gyro
sample, the rate uncertainty up to full scale (see :func:`_process`).

Accelerometer update (gravity as a tilt reference). The specific force at the IMU (ERRATA eq.
6.20) is f = ν̇₁ + ω×ν₁ + ω̇×r + ω×(ω×r) − R(q)ᵀ[0,0,g]. The lever-arm terms ω×(ω×r) + ω̇×r are
removed with the estimated rates (ω̇ the backward difference of consecutive gyro samples); the
vehicle's own acceleration ν̇₁ + ω×ν₁ is unknown to a stand-alone filter (``aided=False``), or
predicted by the velocity estimator's model (``aided=True``: subtracted, its variance added to the
noise, see :mod:`mauv.estimation.velocity`); so the
measurement model is h(q) = −g_ref R(q)ᵀ e_z with H = [S(h), 0] (R(q̂⊗Exp(δθ))ᵀv ≈ (I − S(δθ))R(q̂)ᵀv).
The noise is σ² = σ_a²/Δt + σ_floor² + (k·|‖f‖ − g_ref|)²: white noise, an always-present floor
for unmodelled acceleration, and inflation by the norm deviation from g_ref, the norm the
accelerometer reads at rest (learned: the first sample's norm, then a low-pass of the accepted
samples with time constant ``norm_tau_s``, so an uncalibrated scale/bias error of a few % does not gate the sensor out
forever). The update is *rejected* when |‖f‖ − g_ref| exceeds ``accel_norm_gate`` (strong manoeuvre acceleration) or when the normalised
innovation squared exceeds the χ²(3) gate ``accel_chi2`` (unless no accelerometer update has been
accepted for ``accel_relock_s`` seconds, so a filter that has drifted can re-lock; the norm gate
always applies).

Magnetometer update: heading only. The measured field (hard/soft-iron calibration applied, mount
removed) is levelled with the current estimate, m̃_n = R(q̂) m̃_b, and its azimuth compared with
the field model's declination D: y = wrap(D − atan2(m̃_n,y, m̃_n,x)), a measurement of the heading
error δψ = e_zᵀ R(q̂) δθ, so H = [(R(q̂)ᵀ e_z)ᵀ, 0]. *Why heading-only and not the full 3-vector*:
the vehicle works in pipes, next to steel and its own motor currents, where the field is
distorted; a 3-vector update would turn every distortion of the dip into a roll/pitch error,
whereas here a disturbance can only move the heading (Markley & Crassidis §5.4 discuss the same
decoupling for TRIAD; PX4's EKF2 fuses magnetic heading the same way). Disturbed samples are
also rejected outright when the field norm or dip angle departs from the model by more than
``mag_norm_gate`` (fraction) / ``mag_dip_gate`` (rad), and by a χ²(1) gate ``mag_chi2`` (which
opens after ``mag_relock_s`` without an accepted heading update). The
noise is σ_ψ² = (σ_m/B_h)² + σ_ψ,floor² + h_tilt P_θθ h_tiltᵀ with B_h the horizontal field
strength and h_tilt = H_full − H the part of the full azimuth Jacobian H_full = −∇az·R(q̂)S(m̃_b)
that belongs to tilt: the tilt uncertainty enters the heading measurement as noise (its
correlation with the heading error is neglected) instead of being corrected by it.

All updates use the Joseph form P ← (I−KH)P(I−KH)ᵀ + KRKᵀ, then the error reset q̂ ← q̂⊗Exp(δθ),
b̂ ← b̂ + δb, P ← G P Gᵀ with G = diag(I − S(½δθ), I) (Solà 2017 §7.2).

Initial alignment (two-vector, TRIAD-like): from the first accelerometer and magnetometer
samples, roll = atan2(d_y, d_z), pitch = −asin(d_x) with d = −f/‖f‖ the down direction in body
axes, then yaw = D − azimuth of the field levelled by that roll and pitch; b̂ = 0; P =
diag(σ_tilt², σ_tilt², σ_yaw², σ_bias² I). Singular only at ±90° pitch.

Health (block ``health``/``describe_fault``): after every update P must be symmetric (max
|P−Pᵀ| ≤ 1e-9·max|diag P|) and positive-definite (all pivots of its LDLᵀ factorisation > 0). A
failure returns a code naming the kind and the offending error state (the first failing pivot,
or the row of the largest asymmetry), and the runner's SimulationDiverged message gives the time.
Non-finite sensor samples are not fused: they latch a fault naming the input, so the state never
becomes NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import jax.numpy as jnp
import numpy as np

from mauv.core import quaternion as quat
from mauv.core.block import Block
from mauv.core.linalg import ldl_pivots, ldl_solve
from mauv.core.pytree import pytree_dataclass

Array = Any

#: Error-state names, index order of P.
ERROR_STATES = (
    "dtheta_x (attitude error about body x, rad)",
    "dtheta_y (attitude error about body y, rad)",
    "dtheta_z (attitude error about body z, rad)",
    "dbias_x (gyro-bias error about body x, rad/s)",
    "dbias_y (gyro-bias error about body y, rad/s)",
    "dbias_z (gyro-bias error about body z, rad/s)",
)

#: Fault kinds; the health code is ``kind * FAULT_STRIDE + index``.
FAULT_STRIDE = 16
FAULT_NOT_SYMMETRIC = 1
FAULT_NOT_POSITIVE_DEFINITE = 2
FAULT_NONFINITE_INPUT = 3
_INPUT_NAMES = ("gyro", "accel", "mag")

#: χ² quantiles (scipy.stats.chi2.ppf(0.999, k)) used as default innovation gates.
CHI2_999 = {1: 10.827566170662733, 3: 16.26623619623813}


@pytree_dataclass
class AttitudeEKFParams:
    """Parameters (array leaves) of :class:`AttitudeEKF`; build them with :func:`attitude_params`.

    Calibration (from the sensor suite): ``imu_mount``/``mag_mount`` (4) sensor→body quaternions;
    ``lever_arm`` (3, m, body) IMU position; ``gravity`` (m/s²); ``field_ned`` (3, T) Earth field
    model; ``mag_offset`` (3, T, sensor frame) and ``mag_matrix_inv`` (3×3) the known hard/soft-iron
    calibration (zeros/identity if none), applied as m̃ = M⁻¹(m − o).
    Noise: ``imu_dt`` (s) IMU sample period; ``gyro_noise`` (rad/s/√Hz); ``gyro_walk`` (rad/s/√s);
    ``accel_noise`` (m/s²/√Hz); ``mag_noise`` (T, per-sample 1σ).
    Tuning: ``accel_floor`` (m/s²), ``accel_inflation`` (–), ``accel_norm_gate`` (m/s²),
    ``accel_chi2`` (–), ``accel_relock_s`` (s), ``heading_floor`` (rad), ``mag_chi2`` (–),
    ``mag_norm_gate`` (fraction), ``mag_dip_gate`` (rad); initial 1σ ``tilt_std0``, ``yaw_std0``
    (rad), ``bias_std0`` (rad/s).
    Gyro triad errors (suite 1σ): ``gyro_scale_std`` = √(σ_scale² + σ_cross²) (fraction) with its
    correlation time ``scale_corr_s`` (s); ``gyro_full_scale`` (rad/s, 0 = unlimited).
    Magnetometer re-lock ``mag_relock_s`` (s). ``norm_tau_s`` (s): time constant of the learned
    specific-force norm the norm gate compares with.
    """

    imu_mount: Array
    mag_mount: Array
    lever_arm: Array
    gravity: Array
    field_ned: Array
    mag_offset: Array
    mag_matrix_inv: Array
    imu_dt: Array
    gyro_noise: Array
    gyro_walk: Array
    accel_noise: Array
    mag_noise: Array
    accel_floor: Array
    accel_inflation: Array
    accel_norm_gate: Array
    accel_chi2: Array
    accel_relock_s: Array
    heading_floor: Array
    mag_chi2: Array
    mag_norm_gate: Array
    mag_dip_gate: Array
    tilt_std0: Array
    yaw_std0: Array
    bias_std0: Array
    gyro_scale_std: Array
    norm_tau_s: Array
    scale_corr_s: Array
    gyro_full_scale: Array
    mag_relock_s: Array


@dataclass(frozen=True)
class AttitudeTuning:
    """Filter tuning (not sensor facts). Defaults are what ``mauv bench estimation`` uses.

    ``accel_floor_m_s2``: 1σ of unmodelled vehicle acceleration always added to the accelerometer
    noise; ``accel_inflation``: gain on |‖f‖ − g|; ``accel_norm_gate_m_s2``: reject above it;
    ``accel_chi2``/``mag_chi2``: innovation gates (χ² 99.9 % for 3 and 1 dof); ``accel_relock_s``:
    after this long without an accepted accelerometer update the χ² gate opens;
    ``heading_floor_deg``: 1σ floor of a heading measurement; ``mag_norm_gate``/``mag_dip_gate_deg``:
    magnetic-disturbance rejection; ``tilt_std0_deg``/``yaw_std0_deg``/``bias_std0_deg_s``: initial 1σ
    (``bias_std0_deg_s=None``: the suite's turn-on gyro bias, at least 0.01 °/s);
    ``scale_corr_s``: correlation time of the gyro scale/cross-axis rate error (process noise
    2σ²‖ω‖²τ_c); ``mag_relock_s``: after this long without an accepted heading update the χ² gate
    opens; ``norm_tau_s``: time constant of the learned at-rest norm of the specific force (an
    uncalibrated accelerometer reads g with a few % of scale and bias error, which a gate around
    the nominal g would reject forever).
    """

    accel_floor_m_s2: float = 0.05
    accel_inflation: float = 2.0
    accel_norm_gate_m_s2: float = 0.5
    accel_chi2: float = CHI2_999[3]
    accel_relock_s: float = 2.0
    heading_floor_deg: float = 0.5
    mag_chi2: float = CHI2_999[1]
    mag_norm_gate: float = 0.15
    mag_dip_gate_deg: float = 8.0
    tilt_std0_deg: float = 2.0
    yaw_std0_deg: float = 5.0
    bias_std0_deg_s: float | None = None
    scale_corr_s: float = 0.1
    mag_relock_s: float = 1.0
    norm_tau_s: float = 30.0

    def __post_init__(self) -> None:
        bad = [
            f"{name}={getattr(self, name)!r} must be a positive finite number"
            for name in (
                "accel_floor_m_s2", "accel_norm_gate_m_s2", "accel_chi2", "accel_relock_s",
                "heading_floor_deg", "mag_chi2", "mag_norm_gate", "mag_dip_gate_deg",
                "tilt_std0_deg", "yaw_std0_deg", "mag_relock_s", "norm_tau_s",
            )
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0)
        ]
        for name in ("accel_inflation", "scale_corr_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                bad.append(f"{name}={getattr(self, name)!r} must be ≥ 0")
        if self.bias_std0_deg_s is not None and not (math.isfinite(self.bias_std0_deg_s) and self.bias_std0_deg_s > 0):
            bad.append(f"bias_std0_deg_s={self.bias_std0_deg_s!r} must be positive (or None)")
        if bad:
            raise ValueError("AttitudeTuning: " + "; ".join(bad))


def earth_field_ned(total_t: float, inclination_rad: float, declination_rad: float) -> np.ndarray:
    """m_n = B·[cos I cos D, cos I sin D, sin I] (T, NED; I positive down, D positive east; ERRATA eq. 6.23)."""
    ci = math.cos(inclination_rad)
    return total_t * np.array(
        [ci * math.cos(declination_rad), ci * math.sin(declination_rad), math.sin(inclination_rad)]
    )


def attitude_params(
    *,
    imu_rate_hz: float,
    gyro_noise: float,
    gyro_walk: float,
    accel_noise: float,
    mag_noise: float,
    field_ned,
    gravity: float = 9.80665,
    imu_mount=(1.0, 0.0, 0.0, 0.0),
    mag_mount=(1.0, 0.0, 0.0, 0.0),
    lever_arm=(0.0, 0.0, 0.0),
    mag_offset=(0.0, 0.0, 0.0),
    mag_matrix=None,
    gyro_turn_on_bias: float = 0.0,
    gyro_scale_std: float = 0.0,
    gyro_full_scale: float = 0.0,
    tuning: AttitudeTuning | None = None,
) -> AttitudeEKFParams:
    """Parameters from sensor facts in SI units (see :class:`AttitudeEKFParams`) and the tuning.

    ``gyro_noise`` rad/s/√Hz, ``gyro_walk`` rad/s/√s, ``accel_noise`` m/s²/√Hz, ``mag_noise`` T per
    sample (1σ), ``field_ned`` T, ``mag_matrix`` the soft-iron matrix (inverted here),
    ``gyro_scale_std`` the combined 1σ scale/cross-axis error (fraction), ``gyro_full_scale`` rad/s
    (0 = unlimited).
    """
    tuning = tuning or AttitudeTuning()
    checks = {
        "imu_rate_hz": imu_rate_hz, "gyro_noise": gyro_noise, "accel_noise": accel_noise,
        "mag_noise": mag_noise, "gravity": gravity,
    }
    bad = [f"{k}={v!r} must be positive" for k, v in checks.items() if not (math.isfinite(v) and v > 0)]
    if not (math.isfinite(gyro_walk) and gyro_walk >= 0):
        bad.append(f"gyro_walk={gyro_walk!r} must be ≥ 0")
    field_ned = np.asarray(field_ned, dtype=float)
    if field_ned.shape != (3,) or not np.linalg.norm(field_ned[:2]) > 0:
        bad.append(f"field_ned={field_ned.tolist()!r} must be a 3-vector with a horizontal component")
    if bad:
        raise ValueError("attitude_params: " + "; ".join(bad))
    bias0 = tuning.bias_std0_deg_s
    bias0 = max(math.radians(bias0), 0.0) if bias0 is not None else max(gyro_turn_on_bias, math.radians(0.01))
    mag_matrix = np.eye(3) if mag_matrix is None else np.asarray(mag_matrix, dtype=float)
    f = lambda x: np.asarray(x, dtype=float)  # noqa: E731
    return AttitudeEKFParams(
        imu_mount=f(quat.normalize(f(imu_mount))),
        mag_mount=f(quat.normalize(f(mag_mount))),
        lever_arm=f(lever_arm),
        gravity=f(gravity),
        field_ned=field_ned,
        mag_offset=f(mag_offset),
        mag_matrix_inv=np.linalg.inv(mag_matrix),
        imu_dt=f(1.0 / imu_rate_hz),
        gyro_noise=f(gyro_noise),
        gyro_walk=f(gyro_walk),
        accel_noise=f(accel_noise),
        mag_noise=f(mag_noise),
        accel_floor=f(tuning.accel_floor_m_s2),
        accel_inflation=f(tuning.accel_inflation),
        accel_norm_gate=f(tuning.accel_norm_gate_m_s2),
        accel_chi2=f(tuning.accel_chi2),
        accel_relock_s=f(tuning.accel_relock_s),
        heading_floor=f(math.radians(tuning.heading_floor_deg)),
        mag_chi2=f(tuning.mag_chi2),
        mag_norm_gate=f(tuning.mag_norm_gate),
        mag_dip_gate=f(math.radians(tuning.mag_dip_gate_deg)),
        tilt_std0=f(math.radians(tuning.tilt_std0_deg)),
        yaw_std0=f(math.radians(tuning.yaw_std0_deg)),
        bias_std0=f(bias0),
        gyro_scale_std=f(gyro_scale_std),
        norm_tau_s=f(tuning.norm_tau_s),
        scale_corr_s=f(tuning.scale_corr_s),
        gyro_full_scale=f(gyro_full_scale),
        mag_relock_s=f(tuning.mag_relock_s),
    )


@pytree_dataclass
class AttitudeEKFState:
    """q (4) body→NED, bias (3, rad/s, body), cov (6×6), the last gyro sample in body axes
    ``gyro_prev`` (3), the sensor counts last seen, ``aligned`` (bool), ``since_accel`` / ``since_mag``
    (s since the last accepted accelerometer / heading update), ``g_ref`` (m/s², the learned norm of
    the measured specific force at rest), ``fault`` (int32 latched input
    fault, 0 if none)."""

    q: Array
    bias: Array
    cov: Array
    gyro_prev: Array
    imu_count: Array
    mag_count: Array
    aligned: Array
    since_accel: Array
    since_mag: Array
    g_ref: Array
    fault: Array


# --- pure filter pieces -------------------------------------------------------------------------


def _wrap(angle):
    return jnp.arctan2(jnp.sin(angle), jnp.cos(angle))


def _safe_unit(v):
    n = jnp.linalg.norm(v)
    return v / jnp.where(n > 0, n, 1.0), n


def covariance_fault(cov) -> Array:
    """0 if ``cov`` is symmetric and positive-definite, else ``kind * FAULT_STRIDE + state index``."""
    asym = jnp.abs(cov - cov.T)
    scale = jnp.max(jnp.abs(jnp.diagonal(cov)))
    not_sym = jnp.max(asym) > 1e-9 * scale
    sym_row = jnp.argmax(jnp.max(asym, axis=1))
    pivots = ldl_pivots(0.5 * (cov + cov.T))
    bad = ~(pivots > 0)  # also catches NaN
    pd_row = jnp.argmax(bad)
    code = jnp.where(
        not_sym,
        FAULT_NOT_SYMMETRIC * FAULT_STRIDE + sym_row,
        jnp.where(jnp.any(bad), FAULT_NOT_POSITIVE_DEFINITE * FAULT_STRIDE + pd_row, 0),
    )
    return code.astype(jnp.int32)


def initial_alignment(p: AttitudeEKFParams, f_b, m_b):
    """Two-vector (TRIAD-like) alignment from specific force ``f_b`` and calibrated field ``m_b``
    (body axes). Returns the body→NED quaternion (see module docstring)."""
    down, _ = _safe_unit(-f_b)
    roll = jnp.arctan2(down[1], down[2])
    pitch = jnp.arcsin(jnp.clip(-down[0], -1.0, 1.0))
    level = quat.rotate(quat.from_euler(roll, pitch, 0.0), m_b)
    declination = jnp.arctan2(p.field_ned[1], p.field_ned[0])
    yaw = _wrap(declination - jnp.arctan2(level[1], level[0]))
    return quat.from_euler(roll, pitch, yaw)


def _process(p: AttitudeEKFParams, omega, dt, saturated=False):
    """Transition Φ and process noise Q of the error state over ``dt`` at rate ``omega`` (body).

    Beyond the white noise and bias walk (Markley & Crassidis eq. 6.83): the gyro's scale and
    cross-axis errors make a rate error of 1σ ≈ σ_sf‖ω‖, constant over a manoeuvre; modelled as a
    first-order Gauss–Markov rate error with correlation time τ_c, which at time scales beyond τ_c
    acts as white noise of PSD 2σ_sf²‖ω‖²τ_c. A saturated gyro sample (any axis at full scale) leaves
    the rate unknown up to the full scale: (full scale·Δt)² is added to the attitude variance."""
    eye = jnp.eye(3)
    phi_tt = quat.rotation_matrix(quat.exp(-omega * dt))
    phi = jnp.block([[phi_tt, -dt * eye], [jnp.zeros((3, 3)), eye]])
    sg2, sb2 = p.gyro_noise**2, p.gyro_walk**2
    sg2 = sg2 + 2.0 * p.gyro_scale_std**2 * jnp.sum(omega**2) * p.scale_corr_s
    sg2 = sg2 + jnp.where(saturated, (p.gyro_full_scale * dt) ** 2 / dt, 0.0)
    q_tt = (sg2 * dt + sb2 * dt**3 / 3.0) * eye
    q_tb = (-sb2 * dt**2 / 2.0) * eye
    q_bb = (sb2 * dt) * eye
    q = jnp.block([[q_tt, q_tb], [q_tb, q_bb]])
    return phi, q


def propagate(p: AttitudeEKFParams, q, bias, cov, gyro_prev, gyro_now, saturated=False):
    """Time update over one IMU period with the trapezoidal mean rate (module docstring)."""
    dt = p.imu_dt
    omega = 0.5 * (gyro_prev + gyro_now) - bias
    q_new = quat.normalize(quat.integrate(q, omega, dt))
    phi, q_noise = _process(p, omega, dt, saturated)
    # not re-symmetrised: ΦPΦᵀ and the Joseph form keep P symmetric to rounding, so the health
    # check's symmetry test catches a genuinely corrupted P instead of hiding it
    return q_new, phi @ cov @ phi.T + q_noise


def _kalman(cov, h, r, y):
    """Joseph-form update: returns (δx, P⁺, NIS, ok) for innovation ``y``, Jacobian ``h`` (m×6),
    noise ``r`` (m×m). ``ok`` is False if S = HPHᵀ + R is not positive-definite (update unusable)."""
    s = h @ cov @ h.T + r
    ok = jnp.all(ldl_pivots(s) > 0)
    s = jnp.where(ok, s, jnp.eye(s.shape[0]))
    # one LDLᵀ solve for S⁻¹[HP | y]: K = P Hᵀ S⁻¹ (S, P symmetric) and S⁻¹y for the NIS
    solved = ldl_solve(s, jnp.concatenate([h @ cov, y[:, None]], axis=1))
    k = solved[:, :-1].T
    dx = k @ y
    nis = y @ solved[:, -1]
    ikh = jnp.eye(cov.shape[0]) - k @ h
    cov_new = ikh @ cov @ ikh.T + k @ r @ k.T
    return dx, cov_new, nis, ok


def _reset(q, bias, cov, dx):
    """Inject δx into the nominal state and reset the error (Solà 2017 §7.2, G = I − S(½δθ))."""
    dtheta = dx[:3]
    q_new = quat.normalize(quat.multiply(q, quat.exp(dtheta)))
    g = jnp.eye(6).at[:3, :3].add(-quat.skew(0.5 * dtheta))
    return q_new, bias + dx[3:], g @ cov @ g.T


def accel_update(
    p: AttitudeEKFParams, q, bias, cov, f_b, omega, omega_dot, since_accel, aid=None, aid_std=None, g_ref=None
):
    """Gated gravity update. ``f_b`` specific force in body axes, ``omega`` bias-corrected rates,
    ``omega_dot`` their rate of change (rad/s², for the lever-arm term ω̇×r);
    optional velocity aiding: ``aid`` = ν̇₁ + ω×ν₁ (3, body, m/s²) predicted by a velocity
    estimator and its 1σ ``aid_std`` (3), subtracted from f and added to the noise per axis;
    ``g_ref`` the norm the gate compares ‖f‖ with (default: gravity).

    Returns (q, bias, cov, accepted, nis)."""
    f_c = f_b - jnp.cross(omega, jnp.cross(omega, p.lever_arm)) - jnp.cross(omega_dot, p.lever_arm)
    extra = jnp.zeros(3)
    if aid is not None:
        f_c = f_c - aid
        extra = aid_std**2
    g_norm = p.gravity if g_ref is None else g_ref
    # h uses the learned norm: a scale error of the sensor then leaves no innovation along h, which
    # cannot move the state (S(h)ᵀh = 0) but would inflate the NIS and trip the χ² gate
    h_pred = -g_norm * quat.inertial_z_in_body(q)
    y = f_c - h_pred
    deviation = jnp.abs(jnp.linalg.norm(f_c) - g_norm)
    var = p.accel_noise**2 / p.imu_dt + p.accel_floor**2 + (p.accel_inflation * deviation) ** 2
    h = jnp.concatenate([quat.skew(h_pred), jnp.zeros((3, 3))], axis=1)
    dx, cov_new, nis, ok = _kalman(cov, h, jnp.diag(var + extra), y)
    accept = ok & (deviation <= p.accel_norm_gate) & ((nis <= p.accel_chi2) | (since_accel >= p.accel_relock_s))
    q_new, b_new, cov_new = _reset(q, bias, cov_new, dx)
    pick = lambda a, b: jnp.where(accept, a, b)  # noqa: E731
    return pick(q_new, q), pick(b_new, bias), pick(cov_new, cov), accept, nis


def heading_update(p: AttitudeEKFParams, q, bias, cov, m_b, since_mag=0.0):
    """Gated magnetic-heading update with calibrated field ``m_b`` (body axes); the χ² gate opens
    after ``mag_relock_s`` without an accepted update (``since_mag``).

    Returns (q, bias, cov, accepted, nis)."""
    m_n = quat.rotate(q, m_b)
    horizontal = jnp.sqrt(m_n[0] ** 2 + m_n[1] ** 2)
    declination = jnp.arctan2(p.field_ned[1], p.field_ned[0])
    y = _wrap(declination - jnp.arctan2(m_n[1], m_n[0]))
    h2 = jnp.maximum(horizontal, 1e-12) ** 2
    # full Jacobian of the levelled azimuth: y = −∇az · R(q̂) S(m̃_b) δθ; its yaw part is exactly
    # uᵀ = (R(q̂)ᵀ e_z)ᵀ, the rest is how a tilt error leaks into the levelled azimuth
    grad = jnp.stack([-m_n[1], m_n[0], 0.0]) / h2
    h_full = -grad @ quat.rotation_matrix(q) @ quat.skew(m_b)
    u = quat.inertial_z_in_body(q)
    h_tilt = h_full - u
    var = p.mag_noise**2 / h2 + p.heading_floor**2 + h_tilt @ cov[:3, :3] @ h_tilt
    h = jnp.concatenate([u, jnp.zeros(3)])[None, :]
    dx, cov_new, nis, ok = _kalman(cov, h, var * jnp.eye(1), y[None])
    b_ref = jnp.linalg.norm(p.field_ned)
    norm = jnp.linalg.norm(m_b)
    dip = jnp.arctan2(m_n[2], horizontal)
    dip_ref = jnp.arctan2(p.field_ned[2], jnp.linalg.norm(p.field_ned[:2]))
    undisturbed = (jnp.abs(norm - b_ref) <= p.mag_norm_gate * b_ref) & (jnp.abs(dip - dip_ref) <= p.mag_dip_gate)
    accept = ok & undisturbed & ((nis <= p.mag_chi2) | (since_mag >= p.mag_relock_s))
    q_new, b_new, cov_new = _reset(q, bias, cov_new, dx)
    pick = lambda a, b: jnp.where(accept, a, b)  # noqa: E731
    return pick(q_new, q), pick(b_new, bias), pick(cov_new, cov), accept, nis


def euler_std(q, cov):
    """1σ of (roll, pitch, yaw) from the attitude block of P: δΘ ≈ T(Θ) δθ with Fossen's
    Euler-rate matrix T(Θ) (Handbook eq. 2.28), since δθ is a body-frame rotation."""
    roll, pitch, _ = quat.to_euler(q)
    sr, cr = jnp.sin(roll), jnp.cos(roll)
    cp = jnp.maximum(jnp.cos(pitch), 1e-6)
    tp = jnp.sin(pitch) / cp
    t = jnp.array([[1.0, sr * tp, cr * tp], [0.0, cr, -sr], [0.0, sr / cp, cr / cp]])
    return jnp.sqrt(jnp.maximum(jnp.diagonal(t @ cov[:3, :3] @ t.T), 0.0))


def _canonical(q):
    """The representative of ±q with w ≥ 0 (both rotate identically; for logs and plots)."""
    return jnp.where(q[0] < 0, -q, q)


def attitude_error(q_true, q_est):
    """Rotation vector δθ (body, rad) with q_true = q_est ⊗ Exp(δθ); sign-of-q independent (NumPy/JAX)."""
    xp = np if isinstance(q_true, np.ndarray) and isinstance(q_est, np.ndarray) else jnp
    dq = quat.multiply(quat.conjugate(q_est), q_true)
    dq = dq * xp.where(dq[..., :1] < 0, -1.0, 1.0)
    v = dq[..., 1:]
    s = xp.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * xp.arctan2(s, dq[..., :1])
    return v * xp.where(s > 1e-15, angle / xp.where(s > 1e-15, s, 1.0), 2.0)


# --- the block ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AttitudeEKF(Block):
    """Quaternion MEKF block (module docstring). Params: :class:`AttitudeEKFParams`.

    Inputs (sensor outputs only): ``gyro`` (3, rad/s, IMU sensor frame), ``accel`` (3, m/s²,
    sensor frame), ``imu_count``, ``mag`` (3, T, magnetometer sensor frame), ``mag_count``. Run it
    at the IMU rate or faster: it fuses a sample only when its count changes.

    Outputs: ``attitude`` (4, body→NED, w ≥ 0), ``euler`` (3, rad, ZYX roll/pitch/yaw), ``rates``
    (3, rad/s, body, bias-corrected), ``gyro_bias`` (3, rad/s, body), ``attitude_std`` (3, rad,
    1σ of roll/pitch/yaw from P), ``accel_accepted`` / ``mag_accepted`` (1.0 if the sample of this
    update was fused, else 0.0), ``accel_nis`` (NIS of the last accelerometer innovation),
    ``aligned`` (1.0 once initialised).
    """

    rate_hz: float | None = 250.0
    aided: bool = False
    output_labels: dict = field(
        default_factory=lambda: {
            "attitude": ("w", "x", "y", "z"),
            "euler": ("roll", "pitch", "yaw"),
            "rates": ("p", "q", "r"),
            "gyro_bias": ("x", "y", "z"),
            "attitude_std": ("roll", "pitch", "yaw"),
        },
        compare=False,
        hash=False,
    )

    @property
    def inputs(self) -> tuple[str, ...]:  # type: ignore[override]
        names = ("gyro", "accel", "imu_count", "mag", "mag_count")
        return names + (("kinematic_accel", "kinematic_accel_std") if self.aided else ())

    def init(self, params: AttitudeEKFParams, key) -> AttitudeEKFState:
        z3 = jnp.zeros(3)
        return AttitudeEKFState(
            q=jnp.array([1.0, 0.0, 0.0, 0.0]),
            bias=z3,
            cov=jnp.diag(
                jnp.concatenate([
                    jnp.stack([params.tilt_std0, params.tilt_std0, params.yaw_std0]) ** 2,
                    jnp.full(3, params.bias_std0**2),
                ])
            ),
            gyro_prev=z3,
            imu_count=jnp.zeros(()),
            mag_count=jnp.zeros(()),
            aligned=jnp.asarray(False),
            since_accel=jnp.zeros(()),
            since_mag=jnp.zeros(()),
            g_ref=jnp.asarray(params.gravity, dtype=float),
            fault=jnp.int32(0),
        )

    def step(self, p: AttitudeEKFParams, s: AttitudeEKFState, inputs, t):
        imu_count, mag_count = inputs["imu_count"], inputs["mag_count"]
        gyro_finite = jnp.all(jnp.isfinite(inputs["gyro"]))
        accel_finite = jnp.all(jnp.isfinite(inputs["accel"]))
        mag_finite = jnp.all(jnp.isfinite(inputs["mag"]))
        new_imu = (imu_count != s.imu_count) & (imu_count > 0)
        new_mag = (mag_count != s.mag_count) & (mag_count > 0)
        clean = lambda v, ok: jnp.where(ok, v, 0.0)  # noqa: E731
        w_b = quat.rotate(p.imu_mount, clean(inputs["gyro"], gyro_finite))
        f_b = quat.rotate(p.imu_mount, clean(inputs["accel"], accel_finite))
        m_b = quat.rotate(p.mag_mount, p.mag_matrix_inv @ (clean(inputs["mag"], mag_finite) - p.mag_offset))
        imu_ok = new_imu & gyro_finite & accel_finite
        mag_ok = new_mag & mag_finite

        # initial alignment on the first IMU sample with a magnetometer sample available
        align = ~s.aligned & imu_ok & (mag_count > 0) & mag_finite
        q0 = initial_alignment(p, f_b, m_b)
        cov0 = self.init(p, None).cov

        # time update (from the previous IMU sample to this one) and accelerometer update
        run = s.aligned & imu_ok
        saturated = (p.gyro_full_scale > 0) & jnp.any(jnp.abs(inputs["gyro"]) >= 0.999 * p.gyro_full_scale)
        q1, cov1 = propagate(p, s.q, s.bias, s.cov, s.gyro_prev, w_b, saturated)
        omega = w_b - s.bias
        aid = aid_std = None
        if self.aided:  # velocity aiding (a feedback wire: the value of the previous update)
            aid_ok = jnp.all(jnp.isfinite(inputs["kinematic_accel"])) & jnp.all(jnp.isfinite(inputs["kinematic_accel_std"]))
            # (broadcast: while the runner resolves the feedback loop's shapes it may pass scalars)
            aid = jnp.broadcast_to(jnp.where(aid_ok, inputs["kinematic_accel"], 0.0), (3,))
            aid_std = jnp.broadcast_to(jnp.where(aid_ok, inputs["kinematic_accel_std"], 0.0), (3,))
        q2, b2, cov2, acc_ok, nis = accel_update(
            p, q1, s.bias, cov1, f_b, omega, (w_b - s.gyro_prev) / p.imu_dt, s.since_accel, aid, aid_std, s.g_ref
        )
        q = jnp.where(run, q2, s.q)
        bias = jnp.where(run, b2, s.bias)
        cov = jnp.where(run, cov2, s.cov)
        accel_accepted = run & acc_ok

        # magnetometer heading update (when a new sample arrived)
        do_mag = s.aligned & mag_ok
        q3, b3, cov3, mag_acc, _ = heading_update(p, q, bias, cov, m_b, s.since_mag)
        mag_accepted = do_mag & mag_acc
        q = jnp.where(mag_accepted, q3, q)
        bias = jnp.where(mag_accepted, b3, bias)
        cov = jnp.where(mag_accepted, cov3, cov)

        q = jnp.where(align, q0, q)
        cov = jnp.where(align, cov0, cov)
        bias = jnp.where(align, jnp.zeros(3), bias)
        since = jnp.where(accel_accepted | align, 0.0, s.since_accel + jnp.where(run, p.imu_dt, 0.0))
        since_mag = jnp.where(mag_accepted | align, 0.0, s.since_mag + jnp.where(run, p.imu_dt, 0.0))
        # learned specific-force norm: the first sample's norm, then a slow low-pass of the accepted
        # samples (clipped to ±20 % g)
        f_norm = jnp.linalg.norm(f_b)
        g_ref = jnp.where(accel_accepted, s.g_ref + (p.imu_dt / p.norm_tau_s) * (f_norm - s.g_ref), s.g_ref)
        g_ref = jnp.clip(jnp.where(align, f_norm, g_ref), 0.8 * p.gravity, 1.2 * p.gravity)

        bad_input = jnp.where(
            new_imu & ~gyro_finite, 0, jnp.where(new_imu & ~accel_finite, 1, jnp.where(new_mag & ~mag_finite, 2, -1))
        )
        fault = jnp.where(
            (s.fault == 0) & (bad_input >= 0), FAULT_NONFINITE_INPUT * FAULT_STRIDE + bad_input, s.fault
        ).astype(jnp.int32)

        new = AttitudeEKFState(
            q=q,
            bias=bias,
            cov=cov,
            gyro_prev=jnp.where(imu_ok, w_b, s.gyro_prev),
            imu_count=imu_count.astype(s.imu_count.dtype),
            mag_count=mag_count.astype(s.mag_count.dtype),
            aligned=s.aligned | align,
            since_accel=since,
            since_mag=since_mag,
            g_ref=g_ref,
            fault=fault,
        )
        rates = jnp.where(new.aligned, w_b - bias, w_b)
        outputs = {
            "attitude": _canonical(q),
            "euler": quat.to_euler(q),
            "rates": rates,
            "gyro_bias": bias,
            "attitude_std": euler_std(q, cov),
            "accel_accepted": accel_accepted.astype(float),
            "mag_accepted": mag_accepted.astype(float),
            "accel_nis": jnp.where(run, nis, 0.0),
            "aligned": new.aligned.astype(float),
        }
        return new, outputs

    def health(self, params: AttitudeEKFParams, state: AttitudeEKFState):
        return jnp.where(state.fault > 0, state.fault, covariance_fault(state.cov)).astype(jnp.int32)

    def describe_fault(self, code: int) -> str:
        return describe_covariance_fault(code, ERROR_STATES, _INPUT_NAMES)


def describe_covariance_fault(code: int, states: tuple[str, ...], input_names: tuple[str, ...]) -> str:
    """Words for a health code of :func:`covariance_fault` (shared with the velocity estimator)."""
    kind, index = divmod(int(code), FAULT_STRIDE)
    if kind == FAULT_NOT_SYMMETRIC and index < len(states):
        return f"covariance P is not symmetric (largest asymmetry in the row of error state {states[index]})"
    if kind == FAULT_NOT_POSITIVE_DEFINITE and index < len(states):
        return (
            f"covariance P is not positive-definite: its LDLᵀ factorisation fails first at error state "
            f"{states[index]} (a non-positive variance or an impossible correlation)"
        )
    if kind == FAULT_NONFINITE_INPUT and index < len(input_names):
        return f"non-finite {input_names[index]!r} sample received (not fused; the estimate is frozen)"
    return f"fault code {code}"


def attitude_connections(
    name: str = "attitude", imu: str = "imu", mag: str = "mag", velocity: str | None = None
) -> dict[str, str]:
    """Connections of an :class:`AttitudeEKF` named ``name`` to the sensor blocks ``imu`` and ``mag``
    and, for an ``aided`` filter, to the velocity estimator ``velocity``."""
    c = {
        f"{name}.gyro": f"{imu}.gyro",
        f"{name}.accel": f"{imu}.accel",
        f"{name}.imu_count": f"{imu}.count",
        f"{name}.mag": f"{mag}.mag",
        f"{name}.mag_count": f"{mag}.count",
    }
    if velocity is not None:
        c |= {f"{name}.kinematic_accel": f"{velocity}.kinematic_accel",
              f"{name}.kinematic_accel_std": f"{velocity}.kinematic_accel_std"}
    return c


def suite_attitude_params(suite, tuning: AttitudeTuning | None = None) -> AttitudeEKFParams:
    """:class:`AttitudeEKFParams` from a :class:`mauv.sensors.suite.SensorSuite`'s calibration facts.

    Uses the IMU's and magnetometer's mount quaternions, the IMU lever arm and gravity, the gyro
    noise density, bias random walk and turn-on-bias 1σ (initial bias uncertainty), its scale-factor
    and cross-axis 1σ and full-scale range, the accelerometer
    noise density, the magnetometer's per-sample noise (with the quantisation variance LSB²/12
    added), the field model and the vehicle's known hard/soft-iron calibration. Never a random
    realisation of the sensor errors.
    """
    imu, mag = suite.imu, suite.magnetometer
    if not (imu.enabled and mag.enabled):
        raise ValueError(
            f"{suite.source}: the attitude EKF needs [imu] and [magnetometer] enabled "
            f"(imu.enabled={imu.enabled}, magnetometer.enabled={mag.enabled})"
        )
    mag_p = mag.params()
    gyro = imu.gyro.si()
    mag_noise = math.sqrt(float(mag_p.noise_std) ** 2 + float(mag_p.lsb) ** 2 / 12.0)
    return attitude_params(
        imu_rate_hz=imu.rate_hz,
        gyro_noise=imu.gyro.noise_density,
        gyro_walk=imu.gyro.bias_walk,
        accel_noise=imu.accel.noise_density,
        mag_noise=mag_noise,
        field_ned=mag.field_ned(),
        gravity=imu.gravity_m_s2,
        imu_mount=imu.mount_quaternion(),
        mag_mount=mag.mount_quaternion(),
        lever_arm=imu.lever_arm_m,
        mag_offset=np.asarray(mag_p.hard_iron),
        mag_matrix=np.asarray(mag_p.soft_iron),
        gyro_turn_on_bias=imu.gyro.turn_on_bias,
        gyro_scale_std=math.hypot(float(gyro.scale_factor), float(gyro.misalignment)),
        gyro_full_scale=float(gyro.full_scale),
        tuning=tuning,
    )
