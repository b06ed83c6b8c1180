"""Rate loop (§9.1): tuning against its own characteristic polynomial and the discrete check,
step responses on the TRUE plant against the designed time constants, compensation against the
plant's thruster model and scipy's LP, and bad input (unstable gains, saturation, NaN)."""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import linprog

from _control_loop import closed_loop, to_jax
from mauv.control import mixer, tuning
from mauv.control.config import GainsOverride, build_controller, load_config, load_controller
from mauv.control.rate import compensate, pid_init, rate_init, rate_step, wrench_limits
from mauv.control.rate import pid_step as _pid_step
from mauv.control.rate import reference_step as _reference_step
from mauv.core.pytree import replace
from mauv.io.config import ConfigError
from mauv.vehicle import battery, thrusters

AXES = ("roll", "pitch", "yaw")


@pytest.fixture(scope="module")
def ctrl():
    return load_controller("r1")


@pytest.fixture(scope="module")
def comp(ctrl):
    """compensate() at rest, compiled once for the module: (request, battery voltage) → (throttle, mix)."""
    tp = to_jax(ctrl.vehicle.thrusters)
    def run(r, v):
        c = compensate(tp, r, v, jnp.zeros(4))
        return c.throttle, c
    return jax.jit(run)


@pytest.fixture(scope="module")
def step_responses(ctrl):
    """Rate steps of 0.5 rad/s on each axis (batched), 1 s on the true plant, of the LINEAR loop the
    tuning designs: the rotors' reversal band (a deliberate nonlinearity, tested on its own below)
    is off here."""
    vp, rp = to_jax(ctrl.vehicle), to_jax(replace(ctrl.rate, reversal_band=np.asarray(0.0)))

    def one(sp):
        def control(s, m):
            s, o = rate_step(rp, s, sp, 0.0, m["rates"], m["velocity"], m["attitude"], m["battery_voltage"])
            return s, o["throttle"], {"request": o["wrench_request"], "achieved": o["wrench_achieved"]}
        return closed_loop(vp, control, rate_init(rp), steps=250)

    sps = 0.5 * jnp.eye(3)
    return jax.jit(jax.vmap(one))(sps)


def test_pid_gains_place_the_designed_poles(ctrl):
    """numpy.roots of τ_m J s³ + (J + τ_m d + K_d) s² + (d + τ_m k + K_p) s + K_i are −1/T, −1/T_i, −1/τ_m."""
    models = tuning.axis_models(ctrl.vehicle)
    for i, axis in enumerate(AXES):
        m = models[axis]
        t, ti = ctrl.config.rate.time_constant_s[i], ctrl.config.rate.integral_time_constant_s[i]
        g = tuning.place_pid(m, t, ti)
        tm, j, d = m.rotor_time_constant, m.inertia, m.damping
        roots = np.sort(np.roots([tm * j, j + tm * d + g.kd, d + g.kp, g.ki]).real)
        np.testing.assert_allclose(roots, np.sort([-1 / t, -1 / ti, -1 / tm]), rtol=1e-8)
        assert m.open_loop_time_constant == np.inf  # hover: no linear rotational damping


def test_damped_axis_model_includes_lift_at_cruise(r1_params):
    """At u₀ the pitch damping is |u₀|·L_qq (lift) + 2 d_quad|q₀|: open loop J/d finite."""
    m = tuning.axis_models(r1_params, trim_surge=0.5, trim_rates=(0.0, 1.0, 0.0))["pitch"]
    expected = 0.5 * r1_params.lift_matrix[4, 4] + 2 * r1_params.d_quad[4] * 1.0
    assert m.damping == pytest.approx(expected, rel=1e-12)
    assert m.open_loop_time_constant == pytest.approx(m.inertia / expected)


def test_gain_margin_agrees_with_the_eigenvalue_boundary(ctrl):
    """Frequency-response gain margin vs the state-space stability boundary (two independent routes)."""
    m = tuning.axis_models(ctrl.vehicle)["yaw"]
    g = tuning.place_pid(m, 0.06, 0.24)
    dt = 1 / 250
    gm = tuning.loop_margins(m, g, dt, 40.0)["gain_margin"]
    assert 2.0 < gm < 1e3
    rho = lambda s: np.max(np.abs(np.linalg.eigvals(tuning.rate_loop_matrix(m, g, dt, 40.0, gain_scale=s))))
    assert rho(0.97 * gm) < 1.0 < rho(1.03 * gm)


def test_step_response_matches_designed_time_constant(ctrl, step_responses):
    """First moment ∫(1 − ω/ω_sp)dt of the true-plant step equals the design (within 10 %), small overshoot."""
    _, plant = step_responses
    dt = 1 / 250
    for i, axis in enumerate(AXES):
        y = np.asarray(plant["velocity"][i, :, 3 + i]) / 0.5
        t_eff = np.sum(1.0 - y) * dt
        # first moments add: the designed T plus h/2 of the set-point ramp (first-order hold over h)
        t_design = ctrl.config.rate.time_constant_s[i] + 0.5 * float(ctrl.rate.setpoint_hold)
        assert t_eff == pytest.approx(t_design, rel=0.10), axis
        assert y.max() < 1.05 and abs(y[-1] - 1.0) < 0.01, axis
        print(f"{axis}: first-moment time constant {t_eff:.4f} s, design {t_design:.4f} s, overshoot {100 * (y.max() - 1):.1f} %")
        others = [3 + k for k in range(3) if k != i]
        assert np.max(np.abs(np.asarray(plant["velocity"][i, :, others]))) < 0.05 * 0.5


def test_requested_and_achieved_wrench_reported_and_throttles_bounded(step_responses):
    log, plant = step_responses
    th = np.asarray(plant["throttle"])
    assert np.all(np.isfinite(th)) and np.all(np.abs(th) <= 1.0)
    req, ach = np.asarray(log["request"]), np.asarray(log["achieved"])
    np.testing.assert_allclose(ach, req, atol=1e-9)  # small steps: nothing saturates


def _steady_wrench(tp, bp, throttle, soc=1.0):
    """Plant steady state at fixed throttles: ω = ω_sp(θ·V_bus(ω)) by fixed-point iteration, V_a = 0."""
    ocv = battery.open_circuit_voltage(bp, soc)
    omega = np.zeros_like(throttle)
    for _ in range(60):
        v = battery.bus_voltage(bp, tp, soc, ocv, throttle, omega)
        omega = np.asarray(thrusters.speed_setpoint(tp, throttle * v))
    t, q = thrusters.thrust_torque(tp, omega, np.zeros_like(omega))
    b_hat = thrusters.allocation_matrix(tp.position, tp.direction, tp.spin)
    return np.asarray(thrusters.thruster_wrench(b_hat, t, q))[[0, 3, 4, 5]], float(v)


def test_compensation_produces_the_achieved_wrench_on_the_plant(ctrl, comp):
    """Algorithm 4 (corrected) inverted through the plant's own forward model: steady wrench = achieved."""
    tp = jax.tree_util.tree_map(np.asarray, ctrl.vehicle.thrusters)
    bp = ctrl.vehicle.battery
    request = np.array([3.0, 0.01, 0.08, -0.05])
    _, v_bus = _steady_wrench(tp, bp, np.full(4, 0.3))
    for _ in range(3):  # the bus sags with the load: iterate measured voltage ↔ throttles
        throttle, mix = comp(request, v_bus)
        wrench, v_bus = _steady_wrench(tp, bp, np.asarray(throttle))
    np.testing.assert_allclose(np.asarray(mix.achieved), request, rtol=1e-9)
    np.testing.assert_allclose(wrench, request, rtol=2e-3, atol=1e-5)


def test_voltage_superposition_of_the_thesis_is_wrong(ctrl, comp):
    """Summing per-axis voltages (Algorithm 4 as printed) misses the wrench; superposing thrust does not."""
    tp = jax.tree_util.tree_map(np.asarray, ctrl.vehicle.thrusters)
    v = 7.4
    parts = [np.array([3.0, 0, 0, 0]), np.array([0, 0, 0.1, 0])]
    summed = sum(np.asarray(comp(p, v)[0]) for p in parts)
    omega = np.asarray(thrusters.speed_setpoint(tp, summed * v))
    t, q = thrusters.thrust_torque(tp, omega, np.zeros(4))
    wrench = np.asarray(thrusters.thruster_wrench(thrusters.allocation_matrix(tp.position, tp.direction, tp.spin), t, q))
    assert abs(wrench[4] - 0.1) > 0.01  # > 10 % pitch error from voltage superposition


def test_wrench_limits_match_linprog(ctrl):
    tp = jax.tree_util.tree_map(np.asarray, ctrl.vehicle.thrusters)
    lo_t, hi_t = (np.asarray(x) for x in mixer.thrust_limits(tp, 7.0, np.zeros(4)))
    lower, upper = (np.asarray(x) for x in wrench_limits(tp, lo_t, hi_t))
    for k in range(4):
        for sign, bound in ((1, upper[k]), (-1, -lower[k])):
            best = 0.0
            for pattern in range(16):  # κ per rotor direction: enumerate the sign patterns
                rev = np.array([(pattern >> i) & 1 for i in range(4)], bool)
                a = np.asarray(mixer.axis_allocation(tp, rev))
                bounds = [(lo_t[i], 0.0) if rev[i] else (0.0, hi_t[i]) for i in range(4)]
                others = [r for r in range(4) if r != k]
                res = linprog(-sign * a[k], A_eq=a[others], b_eq=np.zeros(3), bounds=bounds, method="highs")
                if res.status == 0:
                    best = max(best, -res.fun)
            assert bound == pytest.approx(best, rel=1e-6), (k, sign)


def test_saturated_and_bad_commands_never_give_nan_or_out_of_range(ctrl, comp):
    rng = np.random.default_rng(0)
    req = rng.normal(0, 1, (24, 4)) * np.array([100.0, 5.0, 20.0, 20.0])
    req[0] = np.nan
    req[1] = [np.inf, -np.inf, 1e30, -1e30]
    volts = rng.uniform(-1.0, 12.0, 24)
    volts[2] = 0.0
    volts[3] = np.nan
    th = np.array([np.asarray(comp(r, v)[0]) for r, v in zip(req, volts)])
    assert np.all(np.isfinite(th)) and np.all(np.abs(th) <= 1.0)
    assert np.all(th[2] == 0.0) and np.all(th[3] == 0.0)
    # the full rate step with absurd set-points and a NaN gyro stays finite too
    rp = to_jax(ctrl.rate)
    s, o = jax.jit(rate_step)(rp, rate_init(rp), jnp.array([1e6, -1e6, jnp.nan]), 1e9, jnp.array([jnp.nan, 0.0, 0.0]),
                     jnp.zeros(3), jnp.array([1.0, 0, 0, 0]), 7.4)
    assert np.all(np.isfinite(np.asarray(o["throttle"]))) and np.all(np.abs(np.asarray(o["throttle"])) <= 1.0)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(s))


def test_integrator_gating_and_hard_limit(ctrl):
    p = ctrl.rate.pid
    pid_step = jax.jit(_pid_step)
    reference_step = jax.jit(_reference_step)
    s = pid_init(ctrl.rate.pid)
    lo, hi = -np.ones(3), np.ones(3)
    # zero set-point: no integration even with an error
    for _ in range(10):
        refs = reference_step(p, s, np.zeros(3))
        s, _, _ = pid_step(p, s, np.zeros(3), refs, np.array([0.3, 0.3, 0.3]), np.zeros(3), lo, hi)
    assert np.all(np.asarray(s.integral) == 0.0)
    # commanded, unsaturated: integrates; then clamped at |K_i I| = limit
    s = pid_init(ctrl.rate.pid)
    for _ in range(1500):
        refs = reference_step(p, s, np.ones(3))
        s, _, _ = pid_step(p, s, np.ones(3), refs, np.zeros(3), np.zeros(3), -10 * hi, 10 * hi)
    np.testing.assert_allclose(np.asarray(p.ki * s.integral), np.asarray(p.integrator_limit), rtol=1e-12)
    # saturated output (tight limits): the integrator freezes
    frozen = np.asarray(s.integral)
    refs = reference_step(p, s, np.ones(3))
    s2, out, _ = pid_step(p, s, np.ones(3), refs, -np.ones(3), np.zeros(3), -1e-4 * hi, 1e-4 * hi)
    np.testing.assert_array_equal(np.asarray(s2.integral), frozen)
    assert np.all(np.asarray(out) == 1e-4)


def test_unstable_gains_warn_naming_the_poles():
    cfg, source = load_config("r1")
    override = GainsOverride(kp=[0.02, 5.0, 0.09], ki=[0.03, 0.3, 0.28], kd=[0.0005, 0.0028, 0.0026])
    cfg = cfg.model_copy(update={"rate": cfg.rate.model_copy(update={"gains_override": override})})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        build_controller(cfg, source="bad.toml")
    msgs = [str(w.message) for w in caught if issubclass(w.category, tuning.UnstableLoopWarning)]
    assert len(msgs) == 1 and "pitch rate loop" in msgs[0] and "|z|=" in msgs[0] and "bad.toml" in msgs[0]


def test_shipped_configs_load_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error", tuning.UnstableLoopWarning)
        for name in ("r1", "r2"):
            c = load_controller(name)
            assert all(v["rate_poles_max_abs"] < 1 for v in c.report["axes"].values())


def test_bad_time_constant_is_a_config_error(tmp_path):
    text = load_config("r1")[1]
    body = open(text).read().replace("time_constant_s = [0.10, 0.06, 0.06]", "time_constant_s = [0.02, 0.06, 0.06]")
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(ConfigError) as err:
        load_controller(path)
    assert "bad.toml: rate.time_constant_s[0]: got 0.02: must exceed the rotor time constant" in str(err.value)


def test_negative_reversal_band_is_a_config_error(tmp_path):
    body = open(load_config("r1")[1]).read()
    assert "reversal_band_n = 0.1" in body
    path = tmp_path / "bad.toml"
    path.write_text(body.replace("reversal_band_n = 0.1", "reversal_band_n = -0.1"))
    with pytest.raises(ConfigError) as err:
        load_controller(path)
    assert "bad.toml" in str(err.value) and "rate.reversal_band_n" in str(err.value) and "-0.1" in str(err.value)


def test_reversal_hysteresis_reverses_once_per_real_crossing(ctrl):
    """A pitch torque that crosses zero twice (a slow sine) plus request noise of the size measured in
    SITL holds (σ ≈ 2 mN·m): without the band the throttles reverse on most noisy samples around each
    crossing; with the shipped band each rotor reverses exactly as often as the NOISELESS allocation
    changes sign (counted independently from the noiseless request through the pseudo-inverse)."""
    from mauv.bench.control import REVERSAL_DEADBAND, reversal_times
    from mauv.control.rate import reversal_hysteresis

    tp = to_jax(ctrl.vehicle.thrusters)
    band = float(ctrl.rate.reversal_band)
    assert band > 0.0
    t = np.arange(0.0, 4.0, 0.004)
    clean = np.zeros((t.size, 4))
    clean[:, 2] = 0.03 * np.sin(2 * np.pi * t / 4.0 + 0.3)              # pitch torque, two zero crossings
    noisy = clean + np.random.default_rng(0).normal(0.0, [0.0, 0.0, 2e-3, 2e-3], clean.shape)

    def run(requests, b):
        def step(direction, r):
            c = compensate(tp, r, 7.4, jnp.zeros(4), direction, b)
            return c.direction, (c.throttle, c.thrust, c.achieved)
        _, out = jax.lax.scan(step, jnp.zeros(4), jnp.asarray(requests))
        return [np.asarray(o) for o in out]

    a_pinv = np.linalg.pinv(np.asarray(mixer.axis_allocation(tp, np.zeros(4, bool))))
    expected = [int(np.count_nonzero(np.diff(np.sign(col)) != 0)) for col in (clean @ a_pinv.T).T]
    assert expected == [2, 2, 2, 2]
    plain, _, plain_achieved = run(noisy, 0.0)
    np.testing.assert_allclose(plain_achieved, noisy, atol=1e-12)
    held, thrust, achieved = run(noisy, band)
    n_plain = [len(x) for x in reversal_times(plain, t)]
    n_held = [len(x) for x in reversal_times(held, t)]
    assert n_held == expected
    assert min(n_plain) > 5 * max(expected)
    # a held rotor is commanded zero thrust (its throttle is the motor's dead-band voltage, inside
    # the reversal counter's band), and the pitch torque then misses the request by at most the
    # band on each of the four rotors times their moment arm
    assert np.count_nonzero(thrust == 0.0) > 0
    assert np.max(np.abs(held[thrust == 0.0])) < REVERSAL_DEADBAND
    arm = np.max(np.linalg.norm(np.asarray(tp.position)[:, 1:], axis=1))
    assert 0.0 < np.max(np.abs(achieved[:, 2] - noisy[:, 2])) <= 4 * band * arm


def test_reversal_hysteresis_rules():
    """Band 0 follows the sign; a latched rotor idles (0 thrust) inside the band and flips beyond it."""
    from mauv.control.rate import reversal_hysteresis

    d, t = reversal_hysteresis(jnp.zeros(3), jnp.array([0.2, -0.05, 0.0]), 0.1)
    np.testing.assert_array_equal(d, [1.0, 0.0, 0.0])          # not started: only beyond the band
    np.testing.assert_array_equal(t, [0.2, 0.0, 0.0])
    d, t = reversal_hysteresis(jnp.array([1.0, 1.0, -1.0]), jnp.array([-0.09, -0.11, 0.05]), 0.1)
    np.testing.assert_array_equal(d, [1.0, -1.0, -1.0])
    np.testing.assert_allclose(t, [0.0, -0.11, 0.0])
    x = jnp.array([0.3, -0.2, 1e-4])
    d, t = reversal_hysteresis(jnp.array([-1.0, 1.0, -1.0]), x, 0.0)
    np.testing.assert_array_equal(d, [1.0, -1.0, 1.0])
    np.testing.assert_allclose(t, x)
