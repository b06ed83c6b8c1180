"""The body-velocity estimator (mauv.estimation.velocity) against independent truth.

Truth is the plant itself (RK4 at 1 kHz, mauv.vehicle.plant) under a constant surge throttle; the
steady surge speed is also solved independently with scipy's brentq from the thrust/drag balance.
The estimator sees synthetic sensor samples made from that truth with the documented formulas
(specific force ν̇₁ + ω×ν₁ − R(q)ᵀg e_z plus bias and white noise, noisy rotor speeds at 50 Hz,
depth at 50 Hz, position fixes at 10 Hz with 0.1 s latency and dropouts).
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

import mauv  # noqa: F401  (float64)
from mauv.core import quaternion as quat
from mauv.core.pytree import replace
from mauv.estimation.velocity import VelocityEstimator, VelocityTuning, velocity_connections, velocity_params
from mauv.vehicle import thrusters
from mauv.vehicle.plant import plant_step, rest_state

PLANT_DT = 1e-3
RATE = 250.0
DURATION = 20.0
N = int(DURATION * RATE)
G = 9.80665
THROTTLE = 0.35
ACCEL_NOISE = 300e-6 * G
ACCEL_BIAS = np.array([0.03, -0.02, 0.04])  # m/s², body axes (identity mount here)
FIX_NOISE = 0.02
LATENCY_STEPS = 1  # position fix: 10 Hz, delivered one period (0.1 s) after it was measured


@partial(jax.jit, static_argnames=("steps", "every"))
def _truth(vp, throttle, steps, every):
    x0 = rest_state(vp)
    x0 = jax.tree.map(jnp.asarray, x0)
    wrench = jnp.zeros(6)

    def chunk(x, _):
        _, out = plant_step(vp, x, throttle, wrench, PLANT_DT)  # outputs describe x at the chunk start
        x = jax.lax.fori_loop(0, every, lambda _, x: plant_step(vp, x, throttle, wrench, PLANT_DT)[0], x)
        return x, {k: out[k] for k in ("position", "attitude", "velocity", "acceleration", "rotor_speed")}

    return jax.lax.scan(chunk, x0, None, length=steps)[1]


@pytest.fixture(scope="module")
def truth(r1_params):
    n = len(r1_params.thrusters.spin)
    out = _truth(r1_params, jnp.full(n, THROTTLE), N, int(round(1 / (RATE * PLANT_DT))))
    return {k: np.asarray(v) for k, v in out.items()}


def _sensor_inputs(truth, seed):
    """Samples at 250 Hz from the truth (held between the slower sensors' updates)."""
    rng = np.random.default_rng(seed)
    t = np.arange(N) / RATE
    q, nu, nu_dot = truth["attitude"], truth["velocity"], truth["acceleration"]
    f_b = nu_dot[:, :3] + np.cross(nu[:, 3:], nu[:, :3]) - G * quat.inertial_z_in_body(q)
    accel = f_b + ACCEL_BIAS + ACCEL_NOISE * math.sqrt(RATE) * rng.standard_normal(f_b.shape)
    rates = nu[:, 3:] + math.radians(0.01) * math.sqrt(RATE) * rng.standard_normal((N, 3))
    every_50 = (np.arange(N) // 5) * 5
    rotor = truth["rotor_speed"][every_50] + 30 * 2 * math.pi / 60 * rng.standard_normal(truth["rotor_speed"].shape)[every_50]
    depth = truth["position"][every_50, 2] + 0.002 * rng.standard_normal(N)[every_50]
    # position: measured every 25 IMU samples (10 Hz), delivered LATENCY_STEPS fixes later, 5 % lost
    k_fix = np.arange(N) // 25
    measured = truth["position"][np.arange(0, N, 25)] + FIX_NOISE * rng.standard_normal((len(range(0, N, 25)), 3))
    lost = rng.random(len(measured)) < 0.05
    delivered_idx = k_fix - LATENCY_STEPS  # the fix delivered at each sample (if any)
    pos, stamp, count = np.zeros((N, 3)), np.zeros(N), np.zeros(N)
    last, c = (np.zeros(3), 0.0), 0.0
    for i in range(N):
        j = delivered_idx[i]
        if i % 25 == 0 and j >= 0 and not lost[j]:
            c += 1.0
            last = (measured[j], j * 25 / RATE)
        pos[i], stamp[i], count[i] = last[0], last[1], c
    att = np.asarray([quat.normalize(quat.multiply(qi, quat.exp(np.radians(0.1) * rng.standard_normal(3)))) for qi in q[::50]])
    att = np.repeat(att, 50, axis=0)[:N]  # an attitude estimate with 0.1° errors, slowly varying
    return t, {
        "attitude": att, "rates": rates, "attitude_std": np.full((N, 3), math.radians(0.1)),
        "accel": accel, "imu_count": np.arange(1, N + 1, dtype=float),
        "rotor_speed": rotor, "depth": depth, "depth_count": every_50 / 5 + 1.0,
        "position": pos, "position_count": count, "position_stamp": stamp,
    }


def _params(vp):
    return velocity_params(
        vp, imu_rate_hz=RATE, accel_noise=ACCEL_NOISE, accel_bias_walk=1e-5, accel_bias_std0=0.06,
        gravity=G, depth_noise=0.002, position_noise=FIX_NOISE, tuning=VelocityTuning(),
    )


def _run(block, p, inputs, t):
    @jax.jit
    def go(p, inputs, t):
        def tick(state, x):
            inp, ti = x
            state, out = block.step(p, state, inp, ti)
            return state, (out, block.health(p, state))

        return jax.lax.scan(tick, block.init(p, None), (inputs, t))[1]

    names = block.inputs
    out, health = go(p, {k: jnp.asarray(v) for k, v in inputs.items() if k in names}, jnp.asarray(t))
    assert np.all(np.asarray(health) == 0)
    return {k: np.asarray(v) for k, v in out.items()}


WITH_FIXES = VelocityEstimator("velocity", use_position=True)
MODEL_ONLY = VelocityEstimator("velocity", use_position=False)


def steady_surge(vp, rotor_speed):
    """Independent steady state: Σ T_i(ω_i, V_a = u) = X_u u + X_uu u|u| (brentq)."""
    tp = vp.thrusters

    def balance(u):
        thrust, _ = thrusters.thrust_torque(tp, rotor_speed, np.full(len(rotor_speed), u) * tp.direction[:, 0])
        return float(np.sum(thrust * tp.direction[:, 0]) - vp.d_lin[0] * u - vp.d_quad[0] * u * abs(u))

    return brentq(balance, 1e-3, 5.0)


def test_truth_reaches_the_independent_steady_state(truth, r1_params):
    u_ss = steady_surge(r1_params, truth["rotor_speed"][-1])
    assert truth["velocity"][-1, 0] == pytest.approx(u_ss, rel=2e-3)


def test_position_fixes_make_surge_converge_even_with_a_wrong_model(truth, r1_params):
    """With fixes the surge converges to the truth (RMS < 3 cm/s at ≈ 1 m/s after 8 s, inside 3σ), also when
    the estimator's damping model is 30 % too high (the fixes and the d, b states correct it)."""
    t, inputs = _sensor_inputs(truth, seed=1)
    late = t > 8.0
    for vp in (r1_params, replace(r1_params, d_quad=r1_params.d_quad * 1.3)):
        out = _run(WITH_FIXES, _params(vp), inputs, t)
        err = out["velocity"][:, 0] - truth["velocity"][:, 0]
        assert np.sqrt(np.mean(err[late] ** 2)) < 0.03
        assert np.mean(np.abs(err[late]) < 3 * out["velocity_std"][late, 0]) > 0.95
        assert np.all(np.abs(out["position"][-1] - truth["position"][-1]) < 0.05)


def test_without_fixes_surge_follows_the_model(truth, r1_params):
    """No position fixes: the surge is model-driven. With the right model it reaches the true
    (brentq) steady speed within 3 %; with damping 30 % too high it settles at *that model's*
    steady speed, not the truth — the unobservability the docs describe — and its σ says so."""
    t, inputs = _sensor_inputs(truth, seed=2)
    rotor = truth["rotor_speed"][-1]
    late = t > 15.0
    right = _run(MODEL_ONLY, _params(r1_params), inputs, t)
    # 3 %: without fixes part of the unknown accelerometer bias (0.03 m/s² here) is read as a
    # velocity error through the damping slope ∂a/∂u ≈ −1.2 /s (the filter cannot separate them)
    assert np.mean(right["velocity"][late, 0]) == pytest.approx(steady_surge(r1_params, rotor), rel=0.03)
    wrong_vp = replace(r1_params, d_quad=r1_params.d_quad * 1.3)
    wrong = _run(MODEL_ONLY, _params(wrong_vp), inputs, t)
    u_model = steady_surge(wrong_vp, rotor)
    u_true = truth["velocity"][-1, 0]
    assert abs(u_model - u_true) > 0.05  # the two steady states really differ
    u_right, u_wrong = np.mean(right["velocity"][late, 0]), np.mean(wrong["velocity"][late, 0])
    # the estimate moves with the model, by the model's own steady-state change (same samples, so
    # the same bias leak), and ends nearer the model's steady state than the truth
    assert u_wrong - u_right == pytest.approx(u_model - steady_surge(r1_params, rotor), abs=0.01)
    assert abs(u_wrong - u_model) < 0.5 * abs(u_wrong - u_true)
    fixed = _run(WITH_FIXES, _params(r1_params), inputs, t)
    assert np.mean(right["velocity_std"][late, 0]) > 2 * np.mean(fixed["velocity_std"][late, 0])


def test_connections_reference_sensor_and_attitude_blocks_only():
    sources = {s.split(".")[0] for s in velocity_connections().values()}
    assert sources == {"attitude", "imu", "telemetry", "depth", "position"}
    assert set(velocity_connections(position=None)) == {f"velocity.{n}" for n in MODEL_ONLY.inputs}
    assert set(velocity_connections()) == {f"velocity.{n}" for n in WITH_FIXES.inputs}


def test_pipe_drag_model_matches_the_world_plants_steady_in_pipe_speed(truth, r1_params):
    """In a 160 mm pipe the world plant (mauv.world.hydro.hydro_wrench, centred and aligned, still
    water) settles at a slower surge speed than open water at the same rotor speeds; the estimator's
    model with the PipeDragModel of that pipe has zero surge acceleration at exactly that speed
    (brentq on the world's wrench), the open-water model does not."""
    from mauv.estimation.velocity import PipeDragModel, model_acceleration
    from mauv.vehicle.plant import PlantState, plant_derivative
    from mauv.world.hydro import hydro_params, hydro_wrench

    vp = r1_params
    hp = hydro_params(0.12, 0.06, flow=False)
    radius, q = 0.08, jnp.array([1.0, 0.0, 0.0, 0.0])
    rotor = jnp.asarray(truth["rotor_speed"][-1])  # the rotors at THROTTLE, settled

    def world_surge_accel(u):
        nu = jnp.array([u, 0.0, 0.0, 0.0, 0.0, 0.0])
        wrench, _ = hydro_wrench(hp, vp, q, nu, jnp.array([1.0, 0.0, 0.0]), radius, jnp.zeros(3), 0.0)
        x = PlantState(position=jnp.zeros(3), attitude=q, velocity=nu, rotor_speed=rotor, charge=jnp.zeros(()))
        deriv, _ = plant_derivative(vp, x, jnp.zeros_like(rotor), wrench)
        return float(deriv.velocity[0])

    u_pipe = brentq(world_surge_accel, 1e-3, 3.0, xtol=1e-12)
    pipe = PipeDragModel(hydro=hp, radius=jnp.asarray(radius))
    a_pipe = model_acceleration(vp, jnp.array([u_pipe, 0.0, 0.0]), jnp.zeros(3), q, rotor, pipe)
    a_open = model_acceleration(vp, jnp.array([u_pipe, 0.0, 0.0]), jnp.zeros(3), q, rotor)
    assert abs(float(a_pipe[0])) < 1e-9
    assert float(a_open[0]) > 0.05  # open water: the same rotors would still accelerate the hull


def test_the_local_pipe_model_is_the_chambers_where_the_map_says_chamber(truth, r1_params):
    """In the lab's 300 mm chamber the world plant settles at a faster surge than in the 160 mm pipe
    (less blockage); the estimator's model at the map's local radius (``local_pipe_model``) has zero
    surge acceleration at the chamber's speed (brentq on the world's wrench), the pipe's model
    brakes there. A missing or non-positive map radius keeps the pipe's."""
    from mauv.estimation.velocity import PipeDragModel, local_pipe_model, model_acceleration
    from mauv.vehicle.plant import PlantState, plant_derivative
    from mauv.world.hydro import hydro_params, hydro_wrench

    vp = r1_params
    hp = hydro_params(0.12, 0.06, flow=False)
    q = jnp.array([1.0, 0.0, 0.0, 0.0])
    rotor = jnp.asarray(truth["rotor_speed"][-1])

    def world_surge_accel(u, radius):
        nu = jnp.array([u, 0.0, 0.0, 0.0, 0.0, 0.0])
        wrench, _ = hydro_wrench(hp, vp, q, nu, jnp.array([1.0, 0.0, 0.0]), radius, jnp.zeros(3), 0.0)
        x = PlantState(position=jnp.zeros(3), attitude=q, velocity=nu, rotor_speed=rotor, charge=jnp.zeros(()))
        deriv, _ = plant_derivative(vp, x, jnp.zeros_like(rotor), wrench)
        return float(deriv.velocity[0])

    u_chamber = brentq(world_surge_accel, 1e-3, 3.0, args=(0.15,), xtol=1e-12)
    assert u_chamber > 1.05 * brentq(world_surge_accel, 1e-3, 3.0, args=(0.08,), xtol=1e-12)
    pipe = PipeDragModel(hydro=hp, radius=jnp.asarray(0.08))
    nu = jnp.array([u_chamber, 0.0, 0.0])
    local = local_pipe_model(pipe, jnp.asarray(0.15))
    assert abs(float(model_acceleration(vp, nu, jnp.zeros(3), q, rotor, local)[0])) < 1e-9
    assert float(model_acceleration(vp, nu, jnp.zeros(3), q, rotor, pipe)[0]) < -0.01
    for missing in (jnp.nan, 0.0, -1.0):
        assert float(local_pipe_model(pipe, jnp.asarray(missing)).radius) == 0.08
    assert "pipe_radius" in VelocityEstimator("velocity", local_pipe=True).inputs
    assert "pipe_radius" not in VelocityEstimator("velocity").inputs


def test_a_local_pipe_block_flies_the_radius_it_is_given(truth, r1_params):
    """``local_pipe`` wired: fed 0.15 m, the block with a 0.08 m ``pipe`` gives exactly the outputs of
    a block whose pipe IS 0.15 m (and a faster surge than the 0.08 m one: less blockage drag); fed
    NaN it gives the 0.08 m block's. Without a pipe it refuses to start, naming the field."""
    from mauv.estimation.velocity import PipeDragModel
    from mauv.world.hydro import hydro_params

    t, inputs = _sensor_inputs(truth, seed=4)
    n = 1000
    t, inputs = t[:n], {k: v[:n] for k, v in inputs.items()}
    hp = hydro_params(0.12, 0.06, flow=False)
    p = _params(r1_params)
    narrow, wide = (replace(p, pipe=PipeDragModel(hydro=hp, radius=jnp.asarray(r))) for r in (0.08, 0.15))
    local = VelocityEstimator("velocity", use_position=False, local_pipe=True)
    fed_wide = _run(local, narrow, dict(inputs, pipe_radius=np.full(n, 0.15)), t)
    fed_nan = _run(local, narrow, dict(inputs, pipe_radius=np.full(n, np.nan)), t)
    ref_wide, ref_narrow = _run(MODEL_ONLY, wide, inputs, t), _run(MODEL_ONLY, narrow, inputs, t)
    np.testing.assert_array_equal(fed_wide["velocity"], ref_wide["velocity"])
    np.testing.assert_array_equal(fed_nan["velocity"], ref_narrow["velocity"])
    assert np.mean(ref_wide["velocity"][n // 2:, 0]) > np.mean(ref_narrow["velocity"][n // 2:, 0]) + 0.01
    with pytest.raises(ValueError, match="local_pipe needs params.pipe"):
        local.init(p, None)


def test_a_fix_free_along_its_axis_does_not_pull_the_estimate_along_it(truth, r1_params):
    """Fixes whose component along x (the direction of travel) is 0.5 m wrong after the first 2 s,
    and that name x as their free axis: the estimator ignores that component — the x position and
    the surge follow the model and the accelerometer (dead reckoning, helped by the y/z fixes: it
    drifts less than with no fixes at all) — while y and z still follow the fixes. The same fixes
    taken as full fixes drag the x estimate onto the wrong 0.5 m."""
    t, inputs = _sensor_inputs(truth, seed=3)
    inputs = dict(inputs, position=inputs["position"] + np.where(t[:, None] > 2.0, [0.5, 0.0, 0.0], 0.0),
                  position_axis=np.tile([1.0, 0.0, 0.0], (N, 1)))
    p = _params(r1_params)
    free = _run(VelocityEstimator("velocity", use_position=True, position_free_axis=True), p, inputs, t)
    full = _run(WITH_FIXES, p, inputs, t)
    none = _run(MODEL_ONLY, p, inputs, t)
    late = slice(N // 2, None)
    x_true = truth["position"][late, 0]
    free_err = np.max(np.abs(free["position"][late, 0] - x_true))
    assert free_err < 0.4 and free_err < 0.5 * np.max(np.abs(none["position"][late, 0] - x_true))
    assert np.mean(full["position"][late, 0] - x_true) > 0.45
    assert np.max(np.abs(free["position"][late, 1:] - truth["position"][late, 1:])) < 2.5 * FIX_NOISE
    assert np.sqrt(np.mean((free["velocity"][late, 0] - truth["velocity"][late, 0]) ** 2)) < 0.07


FREE_X = VelocityEstimator("velocity", use_position=True, position_free_axis=True)


def test_free_axis_fixes_leave_the_along_position_to_dead_reckoning(truth, r1_params):
    """With fixes free along x, nothing but the prediction moves the x position: after the first
    fix, x_k = x_{k−1} + (R(q̂_k) ν̂_{k−1})_x Δt at every IMU step, to rounding (the accelerometer,
    depth and radial-fix updates would otherwise move it through their cross-covariances with the
    velocity — the 21 % along-pipe lag of the perception mission, docs/perception.md). The same
    fixes taken as full fixes (or free along x through the covariance alone, as before) break the
    identity by centimetres."""
    t, inputs = _sensor_inputs(truth, seed=4)
    inputs = dict(inputs, position_axis=np.tile([1.0, 0.0, 0.0], (N, 1)))
    p = _params(r1_params)
    out = _run(FREE_X, p, inputs, t)
    rot = np.asarray(jax.vmap(quat.rotation_matrix)(jnp.asarray(inputs["attitude"])))
    pred = out["position"][:-1, 0] + np.einsum("kj,kj->k", rot[1:, 0], out["velocity"][:-1]) / RATE
    k0 = int(np.argmax(inputs["position_count"] > 0)) + 1
    np.testing.assert_allclose(out["position"][k0 + 1:, 0], pred[k0:], rtol=0, atol=1e-9)
    sx = out["position_std"][k0:, 0]  # no information along x: σ only grows (to 1e-3 of itself: the
    assert np.all(sx >= 0.999 * np.maximum.accumulate(sx))  # prediction's u–x correlation can trim it)
    full = _run(WITH_FIXES, p, inputs, t)
    pred_full = full["position"][:-1, 0] + np.einsum("kj,kj->k", rot[1:, 0], full["velocity"][:-1]) / RATE
    assert np.max(np.abs(full["position"][k0 + 1:, 0] - pred_full[k0:])) > 1e-3


def test_along_fixes_are_fused_with_their_sigma_and_gated(truth, r1_params):
    """Fixes free along x except every fifth one, which also measures x with σ_a = 5 mm (the
    landmark of a perception fix; the noise drawn with that σ): right after each landmark the x
    error over the filter's σ has an RMS within [0.6, 1.4] (an honest σ); one landmark 0.3 m off
    (60σ_a) is rejected by the 4σ gate — counted, the x estimate does not jump — and every other
    one is accepted. A landmark fix whose radial part is not measured (``position_radial`` 0)
    leaves the radial position alone."""
    t, inputs = _sensor_inputs(truth, seed=5)
    rng = np.random.default_rng(5)
    count, stamp = inputs["position_count"], inputs["position_stamp"]
    new = np.flatnonzero(np.diff(np.concatenate([[0.0], count])) > 0)
    sigma_a = 0.005
    landmark = np.zeros(N, bool)
    pos = inputs["position"].copy()
    along_std, radial = np.zeros(N), np.ones(N)
    outlier_at = None
    for j, i in enumerate(new):
        end = new[j + 1] if j + 1 < len(new) else N
        if j % 5 == 4:
            k = int(round(stamp[i] * RATE))
            pos[i:end, 0] = truth["position"][k, 0] + sigma_a * rng.standard_normal()
            along_std[i:end] = sigma_a
            landmark[i] = True
            if j == 5 * 30 - 1:  # one far-off landmark late in the run
                pos[i:end, 0] += 0.3
                outlier_at = i
            if j % 10 == 9:  # half of them without a radial measurement: radial part garbage
                pos[i:end, 1:] += 0.5
                radial[i:end] = 0.0
    assert outlier_at is not None
    inputs = dict(inputs, position=pos, position_axis=np.tile([1.0, 0.0, 0.0], (N, 1)), position_axis_std=along_std,
                  position_radial=radial)
    block = VelocityEstimator("velocity", use_position=True, position_free_axis=True, along_fix=True)
    out = _run(block, _params(r1_params), inputs, t)
    assert out["landmarks_rejected"][-1] == 1.0
    assert out["landmarks_accepted"][-1] == landmark.sum() - 1
    assert abs(out["position"][outlier_at, 0] - out["position"][outlier_at - 1, 0]) < 0.01
    after = np.flatnonzero(landmark)
    after = after[(after != outlier_at) & (t[after] > 4.0)]
    z = (out["position"][after, 0] - truth["position"][after, 0]) / out["position_std"][after, 0]
    assert 0.6 <= np.sqrt(np.mean(z**2)) <= 1.4, z
    assert np.max(np.abs(out["position"][N // 4:, 1:] - truth["position"][N // 4:, 1:])) < 3 * FIX_NOISE
    with pytest.raises(ValueError, match="along_fix needs"):
        VelocityEstimator("velocity", use_position=True, along_fix=True)


def test_accelerometer_gate_skips_an_impulse_but_not_a_lasting_change(truth, r1_params):
    """A wall-contact impulse the model cannot know (+3 m/s² on x for 3 IMU samples at 10 s, the
    vehicle's true motion unchanged) moves the surge of the ungated estimator by the impulse's
    3·3/250 = 36 mm/s through d and the model slope; with the χ²(3) 99.9 % gate the samples are
    skipped (surge change < 5 mm/s) and counted. An offset that lasts longer than
    accel_gate_max_rejects samples is accepted again after them (the gate cannot lock out a real
    change): then every sample is taken until one passes the gate again."""
    t, inputs = _sensor_inputs(truth, seed=6)
    inputs = dict(inputs, position_axis=np.tile([1.0, 0.0, 0.0], (N, 1)))
    k = int(10.0 * RATE)
    spike = inputs["accel"].copy()
    spike[k:k + 3, 0] += 3.0
    p = _params(r1_params)
    gated = VelocityEstimator("velocity", use_position=True, position_free_axis=True, accel_gate_nis=16.27)
    plain = _run(FREE_X, p, dict(inputs, accel=spike), t)
    ref = _run(gated, p, inputs, t)
    out = _run(gated, p, dict(inputs, accel=spike), t)
    win = slice(k + 3, k + 10)
    assert np.max(np.abs(plain["velocity"][win, 0] - ref["velocity"][win, 0])) > 0.015
    assert np.max(np.abs(out["velocity"][win, 0] - ref["velocity"][win, 0])) < 0.005
    assert np.max(out["accel_rejects"][k:k + 3]) >= 3
    step = inputs["accel"].copy()
    step[k:, 0] += 3.0  # a lasting offset
    held = _run(gated, p, dict(inputs, accel=step), t)
    m = gated.accel_gate_max_rejects
    np.testing.assert_array_equal(held["accel_rejects"][k + m - 1:k + m + 50], m)  # then it takes them all
    assert abs(held["velocity"][k + m + 50, 0] - ref["velocity"][k + m + 50, 0]) > 0.02
    with pytest.raises(ValueError, match="accel_gate_nis"):
        VelocityEstimator("velocity", accel_gate_nis=-1.0)


def test_model_noise_is_per_body_axis_and_rejects_nonsense_by_name(r1_params):
    # a number sets all three axes, three numbers set u, v, w in turn
    assert np.allclose(velocity_params(r1_params, imu_rate_hz=RATE, accel_noise=ACCEL_NOISE,
                                       tuning=VelocityTuning(model_noise=0.02)).model_noise, [0.02] * 3)
    p = velocity_params(r1_params, imu_rate_hz=RATE, accel_noise=ACCEL_NOISE, tuning=VelocityTuning())
    assert np.allclose(p.model_noise, VelocityTuning().model_noise) and np.shape(p.model_noise) == (3,)
    for bad in (0.0, -0.01, math.nan, (0.05, 0.01), (0.05, 0.01, -1.0), "0.01"):
        with pytest.raises(ValueError, match="model_noise="):
            VelocityTuning(model_noise=bad)


def test_one_sided_bounds_hold_the_estimate_behind_them_and_leave_its_sigma(truth, r1_params):
    """An estimator whose model has 30 % too little damping dead-reckons ahead of the hull along x
    (fixes free along x). Every fix also bounds x from above, 2 cm ahead of the true position
    (``position_axis_bound`` = 1 mm, axis +x: a·p ≤ a·z): after each bound the estimate is no more
    than 2 cm + 3 mm ahead of the truth (delay-compensated at the fix's stamp), where without them it
    runs ≥ 0.1 m ahead; the bound is no landmark (none counted) and leaves the covariance as it is
    (σ_x grows as without bounds, within 2 %). Bounds 3 m ahead, which the estimate satisfies (it
    leads by up to 1.3 m without bounds), change nothing at all."""
    t, inputs = _sensor_inputs(truth, seed=6)
    vp = replace(r1_params, d_lin=0.7 * np.asarray(r1_params.d_lin), d_quad=0.7 * np.asarray(r1_params.d_quad))
    p = _params(vp)
    stamp_k = np.clip(np.round(inputs["position_stamp"] * RATE).astype(int), 0, N - 1)
    x_at_stamp = truth["position"][stamp_k, 0]
    base = dict(inputs, position_axis=np.tile([1.0, 0.0, 0.0], (N, 1)), position_axis_std=np.zeros(N),
                position_radial=np.ones(N))
    block = VelocityEstimator("velocity", use_position=True, position_free_axis=True, along_fix=True, along_bound=True)
    on = (inputs["position_count"] > 0).astype(float)

    def fixes(margin):  # x of every fix `margin` ahead of the truth at its stamp, the first one (which
        pos = inputs["position"].copy()  # initialises the position) on it
        pos[:, 0] = x_at_stamp + np.where(inputs["position_count"] > 1, margin, 0.0)
        return pos

    def bounded(margin):
        return _run(block, p, dict(base, position=fixes(margin), position_axis_bound=1e-3 * on), t)

    free = _run(VelocityEstimator("velocity", use_position=True, position_free_axis=True, along_fix=True), p,
                dict(base, position=fixes(1.0)), t)
    out, loose = bounded(0.02), bounded(3.0)
    late = slice(N // 4, None)
    lead_free = free["position"][late, 0] - truth["position"][late, 0]
    assert lead_free.max() > 0.1
    new = np.flatnonzero(np.diff(inputs["position_count"], prepend=0.0) > 0)
    new = new[new > N // 4]
    rot = np.asarray(jax.vmap(quat.rotation_matrix)(jnp.asarray(inputs["attitude"][new])))
    lag = t[new] - inputs["position_stamp"][new]
    x_back = out["position"][new, 0] - np.einsum("kj,kj->k", rot[:, 0], out["velocity"][new]) * lag
    assert np.all(x_back - x_at_stamp[new] <= 0.02 + 0.003), (x_back - x_at_stamp[new]).max()
    assert np.all(out["landmarks_accepted"] == 0)
    np.testing.assert_allclose(out["position_std"][late, 0], free["position_std"][late, 0], rtol=0.02)
    for key in ("position", "velocity", "position_std"):
        np.testing.assert_array_equal(loose[key], free[key])
    with pytest.raises(ValueError, match="along_bound needs"):
        VelocityEstimator("velocity", use_position=True, position_free_axis=True, along_bound=True)
