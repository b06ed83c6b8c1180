"""On-line parameter estimation: model mapping, excitation, acceptance, consistency, fault report."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import chi2

from mauv.core import quaternion as quat
from mauv.estimation import hybrid_ekf as ekf
from mauv.estimation.excitation import excitation_schedule, needs_doublets
from mauv.estimation.online import batch_inputs, build_setup, run_batch, run_single
from mauv.estimation.parameters import (
    N_BASE_ERROR, N_IMU_ERROR, OFF_DIAGONAL, PARAMETERS, VehicleFilter, params_with, true_parameters,
)
from mauv.sensors.suite import load_suite
from mauv.sim.runner import SimulationDiverged, lower_batch, simulate
from mauv.sim.scenario import ScheduleBlock
from mauv.sim.system import System
from mauv.vehicle.block import PlantBlock
from mauv.vehicle.plant import plant_derivative, rest_state

ACCEPT = ("d_quad_u", "kt_quad_fwd")


def test_parameter_catalogue_is_eq_5_44():
    """12 damping diagonals, 6 added-mass diagonals, r_B/G (3), K_T and K_Q forward/reverse: 25."""
    assert len(PARAMETERS) == 25


def test_params_with_round_trips_and_reuses_the_plant(r1_params):
    names = tuple(PARAMETERS)
    phi = true_parameters(r1_params, names) * 1.3 + 1e-3
    vp = params_with(r1_params, names, jnp.asarray(phi))
    np.testing.assert_allclose(true_parameters(jax.tree.map(np.asarray, vp), names), phi, rtol=1e-12)
    np.testing.assert_allclose(vp.m_inv, np.linalg.inv(np.asarray(vp.m_rb) + np.asarray(vp.m_a)), rtol=1e-10)


def test_filter_model_at_the_truth_is_the_plant(r1_params):
    """Same physics: the filter's ν̇ at the true Φ equals the plant's for the same state and rotors."""
    filt = VehicleFilter(ACCEPT, r1_params.n_thrusters)
    q = quat.from_euler(0.1, -0.2, 0.7)
    nu = jnp.array([0.8, 0.05, -0.03, 0.1, -0.2, 0.3])
    omega = jnp.array([600.0, 550.0, -300.0, 700.0])
    x = filt.join(jnp.array([1.0, 2.0, 3.0]), q, nu, jnp.zeros(N_IMU_ERROR), omega, jnp.asarray(true_parameters(r1_params, ACCEPT)))
    _, _, nu_dot = filt.vehicle_derivative(r1_params, x)
    throttle = jnp.array([0.6, -0.2, 0.0, 0.9])
    state = dataclasses.replace(rest_state(r1_params, attitude=q, velocity=nu), rotor_speed=omega)
    deriv, out = plant_derivative(r1_params, state, throttle, jnp.zeros(6))
    np.testing.assert_allclose(nu_dot, deriv.velocity, rtol=1e-12, atol=1e-12)
    # the rotor states follow the plant's bus + rotor model given the command and the pack OCV
    u = jnp.concatenate([throttle, jnp.atleast_1d(out["battery_ocv"])])
    f = filt.dynamics(r1_params, x, u, jnp.zeros(filt.n_noise))
    np.testing.assert_allclose(filt.split(f)[4], deriv.rotor_speed, rtol=1e-12, atol=1e-9)


def test_error_state_jacobian_matches_finite_differences(r1_params):
    """A from autodiff vs central differences of the error dynamics d/dt[(x̂ ⊞ δx) ⊟ x̂]."""
    filt = VehicleFilter(("d_quad_u", "kt_quad_fwd", "m_a_u", "r_bg_z"), r1_params.n_thrusters)
    model = filt.hybrid_model(r1_params)
    phi = jnp.asarray(true_parameters(r1_params, filt.names))
    x = filt.join(jnp.zeros(3), quat.from_euler(0.2, 0.1, -0.4), jnp.array([0.9, 0.02, 0.01, 0.05, 0.1, -0.2]),
                  jnp.zeros(N_IMU_ERROR), jnp.full(4, 650.0), phi)
    u = jnp.array([0.7, 0.7, 0.6, 0.8, 8.2])  # throttles, bus voltage
    a, _ = ekf.error_jacobians(model, x, u, 0.0)
    h = 1e-6

    def rate(dx):  # d/dt of the error by a small step of both trajectories
        f = lambda z: model.f(z, u, jnp.zeros(filt.n_noise), 0.0)  # noqa: E731
        xt = filt.retract(x, dx)
        return (filt.local(x + h * f(x), xt + h * f(xt)) - filt.local(x, xt)) / h

    scale = jnp.asarray(np.r_[np.full(N_BASE_ERROR, 1e-5), np.full(4, 1e-3), 1e-5 * np.abs(np.asarray(phi)) + 1e-9])
    fd = np.stack([(rate(s * e) - rate(-s * e)) / (2 * s) for s, e in zip(scale, jnp.eye(filt.n_error))], 1)
    row_scale = np.abs(np.asarray(a)).max(axis=1, keepdims=True) + 1e-12
    assert np.max(np.abs(np.asarray(a) - fd) / row_scale) < 2e-3
    # the IMU error states do not enter the dynamics: A differentiated along the others only is
    # the full Jacobian (checked against the finite differences over every direction above)
    assert np.all(fd[:, 12:N_BASE_ERROR] == 0.0) and filt.dynamic_indices == tuple(
        i for i in range(filt.n_error) if not 12 <= i < N_BASE_ERROR)


def test_imu_model_is_the_sensor_triad_model(r1_params, consumer):
    """The filter's IMU measurement with biases b, scale s and cross-axis m equals the sensor room's
    own noise-free sample (I + S)(I + M)·truth + b (:func:`mauv.sensors.noise.triad_measure`)."""
    from mauv.sensors.imu import true_imu
    from mauv.sensors.noise import TriadState, triad_measure

    imu = consumer.imu.params()
    quiet = {name: dataclasses.replace(getattr(imu, name), noise_density=0.0, bias_walk=0.0, lsb=0.0, full_scale=0.0)
             for name in ("gyro", "accel")}
    rng = np.random.default_rng(4)
    filt = VehicleFilter(ACCEPT, r1_params.n_thrusters)
    q = quat.from_euler(0.2, -0.3, 1.1)
    nu = jnp.array([0.9, 0.05, -0.02, 0.2, -0.4, 0.3])
    omega = jnp.array([700.0, 650.0, 600.0, 720.0])
    err = {k: rng.normal(0.0, 0.03, 3) for k in ("bg", "ba", "sa", "sg")}
    mg, ma = rng.normal(0.0, 0.02, 6), rng.normal(0.0, 0.02, 6)
    imu_state = np.r_[err["bg"], err["ba"], err["sa"], err["sg"], mg, ma]
    x = filt.join(jnp.zeros(3), q, nu, jnp.asarray(imu_state), omega, jnp.asarray(true_parameters(r1_params, ACCEPT)))
    h = filt.imu_measurement(r1_params, imu, x, None, jnp.zeros(6))
    _, _, nu_dot = filt.vehicle_derivative(r1_params, x)
    g_true, a_true = true_imu(imu, nu, nu_dot, q)

    def matrix(s, m):
        off = np.zeros((3, 3))
        off[OFF_DIAGONAL] = m
        return (np.eye(3) + np.diag(s)) @ (np.eye(3) + off)

    key = jax.random.PRNGKey(0)
    _, gyro = triad_measure(quiet["gyro"], TriadState(bias=err["bg"], matrix=matrix(err["sg"], mg)), key, g_true, 250.0)
    _, accel = triad_measure(quiet["accel"], TriadState(bias=err["ba"], matrix=matrix(err["sa"], ma)), key, a_true, 250.0)
    np.testing.assert_allclose(h, np.r_[gyro, accel], rtol=1e-12, atol=1e-12)
    # as Schmidt consider states (the alternative to estimating them): the gyro scale and both
    # cross-axis parts
    schmidt = VehicleFilter(ACCEPT, r1_params.n_thrusters, triad_errors="consider")
    assert [schmidt.error_names[i] for i in np.flatnonzero(schmidt.consider_mask)][::5] == [
        "gyro_scale_x", "gyro_cross_yx", "accel_cross_xz"]
    assert not VehicleFilter(ACCEPT, r1_params.n_thrusters, triad_errors="estimate").consider_mask.any()
    tilt = VehicleFilter(ACCEPT, r1_params.n_thrusters, triad_errors="consider_tilt")  # the level-degenerate pair
    assert [tilt.error_names[i] for i in np.flatnonzero(tilt.consider_mask)] == ["accel_cross_xz", "accel_cross_yz"]
    with pytest.raises(ValueError, match="triad_errors: got 'white': allowed consider, consider_tilt, estimate"):
        VehicleFilter(ACCEPT, r1_params.n_thrusters, triad_errors="white")


def test_accelerometer_sees_the_model_error_acceleration(r1_params, consumer):
    """With the 12-component IMU noise the accelerometer rows of M = ∂h/∂m for the model-error
    acceleration w are those of the specific force f = ν̇₁ + ω̇ × r (+ terms without ν̇) in the
    sensor frame: ∂f/∂w₁ = R(q_m)ᵀ, ∂f/∂w₂ = −R(q_m)ᵀ [r]× (triad errors zero); the gyro rows are
    zero (it measures ω, not ω̇)."""
    imu = consumer.imu.params()
    filt = VehicleFilter(ACCEPT, r1_params.n_thrusters)
    x = filt.join(jnp.zeros(3), quat.from_euler(0.2, -0.3, 1.1), jnp.array([0.9, 0.05, -0.02, 0.2, -0.4, 0.3]),
                  jnp.zeros(24), jnp.array([700.0, 650.0, 600.0, 720.0]), jnp.asarray(true_parameters(r1_params, ACCEPT)))
    jac = np.asarray(jax.jacfwd(lambda m: filt.imu_measurement(r1_params, imu, x, None, m))(jnp.zeros(12)))
    np.testing.assert_array_equal(jac[:, :6], np.eye(6))
    r_m = np.asarray(quat.rotation_matrix(jnp.asarray(imu.mount)))
    lever = np.asarray(imu.lever_arm)
    skew = np.array([[0, -lever[2], lever[1]], [lever[2], 0, -lever[0]], [-lever[1], lever[0], 0]])
    np.testing.assert_allclose(jac[3:, 6:9], r_m.T, atol=1e-12)
    np.testing.assert_allclose(jac[3:, 9:12], -r_m.T @ skew, atol=1e-12)
    np.testing.assert_array_equal(jac[:3, 6:], 0.0)
    np.testing.assert_allclose(filt.imu_measurement(r1_params, imu, x, None, jnp.zeros(12)),
                               filt.imu_measurement(r1_params, imu, x, None, jnp.zeros(6)), rtol=0, atol=0)


def test_excitation_keeps_r1_stable(r1_params):
    """The full manoeuvre (with doublets) in open loop: no tumbling, bounded speeds."""
    schedule = excitation_schedule(r1_params, 60.0, names=tuple(PARAMETERS))
    system = System([ScheduleBlock("excitation"), PlantBlock("plant")],
                    {"plant.throttle": "excitation.throttle", "plant.wrench": "excitation.wrench"}, 1e-3)
    result = simulate(system, {"excitation": schedule, "plant": r1_params}, 60.0, jax.random.PRNGKey(0),
                      log_every=50, initial_states={"plant": rest_state(r1_params, position=[0, 0, 1.0])})
    euler = np.degrees(result.signals["plant.euler"])
    # no tumbling: roll within 30°, pitch within 45° (the hard brake from 2.5 m/s pitches up ≈ 34°)
    assert np.max(np.abs(euler[:, 0])) < 30 and np.max(np.abs(euler[:, 1])) < 45
    assert np.max(np.abs(euler[-100:, :2])) < 10  # and it ends near level
    u = result.signals["plant.velocity"][:, 0]
    assert u.max() > 2.0 and u.min() > -0.3  # fast forward legs, braking never reverses much
    assert needs_doublets(["d_quad_r"]) and not needs_doublets(ACCEPT)


@pytest.fixture(scope="module")
def consumer():
    return load_suite("consumer")  # includes the position fixes (10 Hz, 2 cm, 0.1 s latency, 5 % dropouts)


@pytest.fixture(scope="module")
def accept_setup(r1_params, consumer):
    return build_setup(r1_params, consumer, ACCEPT, duration_s=60.0, initial_error=0.5)


@pytest.fixture(scope="module")
def accept_result(accept_setup):
    return run_single(accept_setup, 60.0, seed=0, log_rate_hz=2.0)


@pytest.mark.slow
def test_acceptance_surge_drag_and_thrust_within_5_percent(accept_setup, accept_result):
    """Consumer suite + position fixes, 60 s of excitation, Φ̂₀ 50 % wrong: both within 5 %."""
    result = accept_result
    final = result.signals["estimator.params"][-1]
    std = result.signals["estimator.params_std"][-1]
    rel = final / accept_setup.phi_true - 1.0
    assert np.all(np.abs(rel) < 0.05), rel
    assert np.all(np.abs(final - accept_setup.phi_true) < 3 * std), (final, std)
    start = result.signals["estimator.params"][0] / accept_setup.phi_true - 1.0
    np.testing.assert_allclose(start, 0.5, atol=0.05)  # it really started 50 % wrong


@pytest.mark.slow
def test_rotor_speed_states_beat_the_telemetry(accept_setup, accept_result):
    """Rotor states (command + OCV through the plant's rotor model, telemetry as measurement) track
    the true rotor speeds better than one telemetry sample (σ = 30 rpm) over the whole manoeuvre."""
    filt = accept_setup.filt
    omega_hat = accept_result.signals["estimator.state"][:, filt.n_state - filt.k - filt.n_thrusters : filt.n_state - filt.k]
    omega = accept_result.signals["plant.rotor_speed"]
    assert np.abs(omega).max() > 500.0  # the rotors really spun
    sigma_tel = 30.0 * 2 * np.pi / 60
    assert np.sqrt(np.mean((omega_hat - omega) ** 2)) < 0.5 * sigma_tel


def test_open_circuit_voltage_inverts_the_plant_bus(r1_params):
    """OCV back-solved from the bus voltage under load equals the OCV the plant's bus model was fed."""
    from mauv.vehicle import battery

    from mauv.estimation.parameters import open_circuit_voltage_from_bus

    throttle = jnp.array([0.8, -0.3, 0.0, 1.0])
    omega = jnp.array([700.0, -200.0, 50.0, 900.0])
    ocv = 8.1
    v_bus = battery.bus_voltage(r1_params.battery, r1_params.thrusters, 0.9, ocv, throttle, omega)
    assert float(v_bus) < ocv - 0.05  # a real sag under that load
    np.testing.assert_allclose(open_circuit_voltage_from_bus(r1_params, v_bus, throttle, omega), ocv, rtol=1e-12)


@pytest.mark.slow
def test_covariance_fault_names_state_and_time(accept_setup):
    """A corrupted prior (negative variance of kt_quad_fwd) stops the run with a diagnosis, no NaN."""
    est = accept_setup.params["estimator"]
    p0 = np.array(est.p0)
    i = accept_setup.filt.error_names.index("kt_quad_fwd")
    p0[i, i] = -abs(p0[i, i])
    params = {**accept_setup.params, "estimator": dataclasses.replace(est, p0=p0)}
    bad = dataclasses.replace(accept_setup, params=params)
    with pytest.raises(SimulationDiverged) as info:
        run_single(bad, 60.0, seed=0, log_rate_hz=2.0)
    message = str(info.value)
    assert "kt_quad_fwd" in message and "not positive definite" in message and "t = 0 s" in message
    assert np.all(np.isfinite(info.value.result.final_states["estimator"].p))


@pytest.mark.slow
def test_parameters_unbiased_and_not_over_confident_over_a_batch(r1_params, consumer):
    """Vmapped batch (8 runs × 20 s, initial estimates drawn from the prior): Φ unbiased and not
    over-confident.

    * final Φ errors unbiased: |mean z| < 3/√B per parameter (z = error/σ; the earlier design,
      telemetry rotor speeds as the input held/extrapolated between samples, gave z of one sign
      in every member — the cause of the NEES failure);
    * batch-average NEES of Φ (dof 2) at or below the upper two-sided 95 % χ² bound for ≥ 90 % of
      the samples after 10 s (the first thrust phase, 3–10 s, is the EKF transient from draws up to
      ~100 % wrong), and its time average inside the two-sided band.

    * the full NEES (position, attitude, velocity, rotors, Φ: dof 18), time-averaged after 10 s,
      inside the per-sample two-sided 95 % band: the truth carries the filter's process noise
      (``disturbance="matched"``); with a noise-free truth the unexcited axes made it ≈ 8.

    The full two-sided criterion (full error state and Φ, 50 × 60 s) is benchmarks/estimate_nees.sh;
    with 8 members the lower bound (0.86) is crossed for a few samples in the coasts, where Φ
    gains no information (docs/hybrid_ekf.md).
    """
    members, duration = 8, 20.0
    setup = build_setup(r1_params, consumer, ACCEPT, duration_s=duration)
    batch = run_batch(setup, duration, members, seed=3, log_rate_hz=2.0)
    assert not batch.status.failed.any()
    k = len(ACCEPT)
    lo, hi = chi2.ppf([0.025, 0.975], members * k) / members
    avg = batch.signals["monitor.nees_params"].mean(0)[batch.time >= 10.0]
    assert np.mean(avg <= hi) >= 0.9, (avg, hi)
    assert lo <= avg.mean() <= hi, (avg.mean(), lo, hi)
    z = (batch.signals["estimator.params"][:, -1] - setup.phi_true) / batch.signals["estimator.params_std"][:, -1]
    assert np.all(np.abs(z.mean(0)) < 3.0 / np.sqrt(members)), z
    dof = len(setup.filt.truth_indices)
    lo_full, hi_full = chi2.ppf([0.025, 0.975], members * dof) / members
    full = batch.signals["monitor.nees"].mean(0)[batch.time >= 10.0]
    assert lo_full <= full.mean() <= hi_full, (full.mean(), lo_full, hi_full)


def test_batched_estimation_has_no_lapack_call(r1_params, consumer):
    """The vmapped Monte-Carlo program has no LAPACK custom call: batched LAPACK kernels split over
    XLA's thread pool and deadlocked 10-member batches on the 2-core machine (core/linalg.py)."""
    setup = build_setup(r1_params, consumer, ACCEPT, duration_s=0.1)
    params, keys, init, shared = batch_inputs(setup, 4)
    text = lower_batch(setup.system, params, 0.1, keys, log_every=4, initial_states=init, shared=shared).as_text()
    assert "lapack" not in text
    assert "disturbance" in setup.system.names  # the truth carries the filter's process noise
