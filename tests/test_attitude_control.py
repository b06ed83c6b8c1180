"""Attitude control (§9.2–9.3): errors against scipy's Rotation, the segmented geometry against
rotation matrices, the PX4 e_R against its closed form, the 180° latch under noise, and a
closed-loop step of the wired blocks on the true plant."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mauv.control import attitude as att
from mauv.control.config import load_controller
from mauv.control.modes import controller_system
from mauv.core import quaternion as quat
from mauv.core.block import Block
from mauv.core.pytree import replace
from mauv.sim.runner import simulate
from mauv.sim.system import System
from mauv.vehicle.block import PlantBlock


def to_scipy(q):
    q = np.asarray(q)
    return Rotation.from_quat(np.r_[q[1:], q[0]])


def from_scipy(r):
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


@pytest.fixture(scope="module")
def ctrl():
    return load_controller("r1")


@pytest.fixture(scope="module")
def rotations():
    return Rotation.random(200, random_state=np.random.default_rng(1))


def test_quaternion_error_is_the_geodesic_angle(rotations):
    r, r_d = rotations[:100], rotations[100:]
    for a, b in zip(r, r_d):
        q_err = att.quaternion_error(from_scipy(a), from_scipy(b))
        geodesic = (a.inv() * b).magnitude()
        assert float(att.error_angle(q_err)) == pytest.approx(geodesic, abs=1e-9)
        # q̃ rotates desired-frame vectors into the body frame: R(q̃) = R(q)ᵀ R(q_d)
        np.testing.assert_allclose(np.asarray(quat.rotation_matrix(q_err)), (a.inv() * b).as_matrix(), atol=1e-12)


def test_full_setpoint_small_angle_is_k_times_rotation_vector_and_sign_invariant():
    k = np.array([3.0, 5.0, 7.0])
    q = from_scipy(Rotation.from_euler("ZYX", [0.3, -0.2, 0.5]))
    delta = np.array([1e-4, -2e-4, 3e-4])
    q_d = np.asarray(quat.multiply(q, quat.exp(delta)))
    np.testing.assert_allclose(np.asarray(att.full_rate_setpoint(q, q_d, k)), k * delta, rtol=1e-6)
    # q_d and −q_d are the same attitude: same command (shortest path, eq. 9.13)
    big = from_scipy(Rotation.from_rotvec([0.0, 2.5, 1.0]))
    np.testing.assert_allclose(np.asarray(att.full_rate_setpoint(q, big, k)), np.asarray(att.full_rate_setpoint(q, -big, k)), atol=1e-15)
    # and the commanded axis is the shorter rotation: positive dot with the geodesic rotation vector
    rv = (to_scipy(q).inv() * to_scipy(big)).as_rotvec()
    assert np.dot(np.asarray(att.full_rate_setpoint(q, big, np.ones(3))), rv) > 0


def test_segmented_geometry_against_rotation_matrices(rotations, ctrl):
    p = replace(ctrl.attitude, max_rate=np.full(3, 1e9))
    for a, b in zip(rotations[:60], rotations[60:120]):
        q, q_d = from_scipy(a), from_scipy(b)
        x, x_d = a.as_matrix()[:, 0], b.as_matrix()[:, 0]
        alpha_true = np.arccos(np.clip(x @ x_d, -1, 1))
        e_r, alpha, _ = att.thrust_axis_error(q, q_d)
        e_r = np.asarray(e_r)
        assert float(alpha) == pytest.approx(alpha_true, abs=1e-7)
        assert abs(e_r[0]) < 1e-12 and np.linalg.norm(e_r) == pytest.approx(1.0)
        if alpha_true < np.radians(160):
            # rotating about e_r (body) by α takes x onto x_d; the twist φ then completes q_d
            q_py = np.r_[np.cos(alpha / 2), np.sin(alpha / 2) * e_r]
            q_int = np.asarray(quat.multiply(q, q_py))
            np.testing.assert_allclose(np.asarray(quat.rotation_matrix(q_int))[:, 0], x_d, atol=1e-9)
            s, omega, info = att.segmented_step(p, att.attitude_init(), q, q_d, np.zeros(3))
            phi = float(info["roll_error"])
            q_full = np.asarray(quat.multiply(q_int, np.r_[np.cos(phi / 2), np.sin(phi / 2), 0, 0]))
            assert abs(abs(q_full @ q_d) - 1.0) < 1e-9
            assert float(s.latched) == 0.0


def test_segmented_prioritises_the_thrust_axis(ctrl):
    """Pure pitch–yaw error: command ⟂ x. Pure roll error: command along x."""
    p = replace(ctrl.attitude, max_rate=np.full(3, 1e9), gains=np.ones(3))
    q = np.array([1.0, 0, 0, 0])
    swing = np.asarray(quat.exp(np.array([0.0, 0.4, 0.8])))  # rotation about an axis ⟂ x: no twist
    _, w, info = att.segmented_step(p, att.attitude_init(), q, swing, np.zeros(3))
    assert abs(float(w[0])) < 1e-12 and abs(float(info["roll_error"])) < 1e-12
    _, w, _ = att.segmented_step(p, att.attitude_init(), q, from_scipy(Rotation.from_euler("x", 0.7)), np.zeros(3))
    np.testing.assert_allclose(np.asarray(w), [2 * np.sin(0.35), 0, 0], atol=1e-12)


def test_px4_error_matches_closed_form(rotations):
    for b, rv in zip(rotations[:50], np.random.default_rng(2).normal(0, 1, (50, 3))):
        rv = rv / np.linalg.norm(rv) * np.random.default_rng(3).uniform(0.0, 3.0)
        a = b * Rotation.from_rotvec(rv)  # R = R_d exp(θ̂)
        e = np.asarray(att.so3_error(from_scipy(a), from_scipy(b)))
        np.testing.assert_allclose(e, np.sin(np.linalg.norm(rv)) * rv / np.linalg.norm(rv), atol=1e-12)
    tau = att.px4_torque(np.ones(3), np.ones(3), np.full(3, 0.1), from_scipy(a), from_scipy(b), np.array([10.0, 0, 0]), np.zeros(3))
    assert np.all(np.abs(np.asarray(tau)) <= 0.1)


def _noisy_near_180(law, p, n=400, seed=0):
    """Desired yaw 180° from a vehicle jittering around level (σ = 1°), rates noisy and small."""
    rng = np.random.default_rng(seed)
    q_d = from_scipy(Rotation.from_euler("z", np.pi - 1e-3))
    step = jax.jit(att.segmented_step if law == "segmented" else att.full_step)
    s = att.attitude_init()
    axes = []
    for _ in range(n):
        q = from_scipy(Rotation.from_rotvec(rng.normal(0, np.radians(1.0), 3)))
        s, w, _ = step(p, s, q, q_d, rng.normal(0, np.radians(2.0), 3))
        axes.append(np.asarray(w))
    axes = np.array(axes)
    dots = np.sum(axes[1:] * axes[:-1], axis=1)
    return int(np.sum(dots < 0)), axes


@pytest.mark.parametrize("law", ["segmented", "full"])
def test_latch_stops_chatter_near_180_deg(ctrl, law):
    latched, axes = _noisy_near_180(law, ctrl.attitude)
    unlatched_p = replace(ctrl.attitude, latch_on=np.asarray(10.0), latch_off=np.asarray(9.0))  # band never reached
    chatter, _ = _noisy_near_180(law, unlatched_p)
    assert latched == 0
    assert chatter > 50  # without the latch the commanded axis flips on a large share of the samples
    assert np.all(np.linalg.norm(axes, axis=1) > 1.0)  # still commanding a real turn


def test_latch_follows_the_present_rotation(ctrl):
    """At 179° with the vehicle already yawing negative, the long way (negative) is kept."""
    q_d = from_scipy(Rotation.from_euler("z", np.radians(179.0)))
    q = np.array([1.0, 0, 0, 0])
    for step in (att.segmented_step, att.full_step):
        _, w, info = step(ctrl.attitude, att.attitude_init(), q, q_d, np.array([0.0, 0.0, -1.0]))
        assert float(w[2]) < 0 and float(info["latched"]) == 1.0
        _, w, _ = step(ctrl.attitude, att.attitude_init(), q, q_d, np.array([0.0, 0.0, 0.0]))
        assert float(w[2]) > 0  # at rest: the geometric (shorter) way


@dataclass(frozen=True)
class Truth(Block):
    """Stand-in estimator for this test only: passes the plant's attitude, rates and velocity."""

    inputs: ClassVar[tuple[str, ...]] = ("attitude", "velocity")

    def init(self, params, key):
        return jnp.zeros(())

    def step(self, params, state, inputs, t):
        return state, {"attitude": inputs["attitude"], "rates": inputs["velocity"][3:], "velocity": inputs["velocity"][:3]}


@dataclass(frozen=True)
class Hold(Block):
    """Constant guidance set-point (params: attitude (4), surge (m/s))."""

    inputs: ClassVar[tuple[str, ...]] = ()

    def init(self, params, key):
        return jnp.zeros(())

    def step(self, params, state, inputs, t):
        return state, {"attitude_setpoint": params["attitude"], "surge_setpoint": params["surge"],
                       "rate_feedforward": jnp.zeros(3), "surge_hold": jnp.zeros(()), "surge_crawl": jnp.zeros(())}


def test_wired_cascade_turns_the_plant_to_the_setpoint(ctrl):
    """external mode: set-point → attitude (100 Hz) + surge → rate (250 Hz) → plant (1 kHz)."""
    blocks, params, conn = controller_system(ctrl, "external", sources={
        "attitude": "truth.attitude", "rates": "truth.rates", "velocity": "truth.velocity",
        "battery_voltage": "plant.battery_voltage", "guidance_attitude": "guidance.attitude_setpoint",
        "guidance_surge": "guidance.surge_setpoint"})
    target = quat.from_euler(0.0, np.radians(30.0), np.radians(90.0))
    zero = _Zero("zero")
    system = System([PlantBlock("plant"), Truth("truth"), Hold("guidance"), zero, *blocks],
                    {"truth.attitude": "plant.attitude", "truth.velocity": "plant.velocity", "plant.wrench": "zero.wrench",
                     **conn}, base_dt=1e-3)
    all_params = {"plant": ctrl.vehicle, "truth": None, "guidance": {"attitude": np.asarray(target), "surge": np.asarray(0.0)},
                  "zero": None, **params}
    res = simulate(system, all_params, 2.0, jax.random.PRNGKey(0), log_every=10)
    q = res.signals["plant.attitude"]
    err = np.degrees([(to_scipy(a).inv() * to_scipy(target)).magnitude() for a in q])
    th = res.signals["plant.throttle"]
    assert np.all(np.isfinite(th)) and np.all(np.abs(th) <= 1.0)
    assert err[-1] < 2.0 and np.all(err[-50:] < 3.0)
    assert "rate.wrench_request" in res.signals and "rate.wrench_achieved" in res.signals


@dataclass(frozen=True)
class _Zero(Block):
    inputs: ClassVar[tuple[str, ...]] = ()

    def init(self, params, key):
        return jnp.zeros(())

    def step(self, params, state, inputs, t):
        return state, {"wrench": jnp.zeros(6)}


def test_segmented_equals_full_when_unsaturated_and_prioritises_when_saturated(ctrl):
    """Swing–twist: unsaturated, Algorithm 5 commands exactly eq. 9.13; rate-saturated, pitch–yaw keeps
    its full share and roll gets what is left, while the full controller shrinks both."""
    q = np.array([1.0, 0, 0, 0])
    q_d = from_scipy(Rotation.from_euler("ZYX", [0.4, 0.3, 0.5]))
    free = replace(ctrl.attitude, max_rate=np.full(3, 1e9))
    _, w_seg, _ = att.segmented_step(free, att.attitude_init(), q, q_d, np.zeros(3))
    _, w_full, _ = att.full_step(free, att.attitude_init(), q, q_d, np.zeros(3))
    np.testing.assert_allclose(np.asarray(w_seg), np.asarray(w_full), atol=1e-12)
    tight = replace(ctrl.attitude, max_rate=np.full(3, 1.0))
    _, w_seg, _ = att.segmented_step(tight, att.attitude_init(), q, q_d, np.zeros(3))
    _, w_full, _ = att.full_step(tight, att.attitude_init(), q, q_d, np.zeros(3))
    e_r, alpha, _ = att.thrust_axis_error(q, q_d)
    py = 2 * np.asarray(tight.gains) * np.sin(float(alpha) / 2) * np.asarray(e_r)
    py_limited = py / max(np.max(np.abs(py)), 1.0)
    assert np.all(np.abs(np.asarray(w_seg)) <= 1.0 + 1e-12)
    total = 2 * np.asarray(tight.gains) * np.asarray(att.full_rate_setpoint(q, q_d, np.ones(3))) / 2
    roll = total - py
    share = float((np.asarray(w_seg) - py_limited) @ roll / (roll @ roll))
    np.testing.assert_allclose(np.asarray(w_seg), py_limited + share * roll, atol=1e-12)
    assert 0.0 <= share < 1.0
    assert np.max(np.abs(py_limited)) == pytest.approx(1.0)  # pitch–yaw uses the whole limit first
    # full: everything shrinks by one factor (direction of the whole error kept)
    np.testing.assert_allclose(np.asarray(w_full), total / np.max(np.abs(total)), atol=1e-12)


@pytest.mark.parametrize("mode", ["manual", "stabilised", "external", "model_based", "px4"])
def test_every_mode_wires_into_a_system(ctrl, mode):
    """Each mode's blocks connect to the named estimator/telemetry/guidance sources and feed the plant."""
    blocks, params, conn = controller_system(ctrl, mode, sources={
        "attitude": "truth.attitude", "rates": "truth.rates", "velocity": "truth.velocity",
        "battery_voltage": "plant.battery_voltage", "stick": "guidance.stick",
        "guidance_attitude": "guidance.attitude_setpoint", "guidance_surge": "guidance.surge_setpoint"})
    system = System([PlantBlock("plant"), Truth("truth"), Hold("guidance"), _Zero("zero"), *blocks],
                    {"truth.attitude": "plant.attitude", "truth.velocity": "plant.velocity", "plant.wrench": "zero.wrench",
                     **conn}, base_dt=1e-3)
    assert conn["plant.throttle"].endswith(".throttle")
    assert set(params) == {b.name for b in blocks}
    assert system.divisors[-1] == 4  # the last block (rate/model-based/PX4) runs at 250 Hz


def test_attitude_block_adds_the_rate_feedforward(ctrl):
    """With the attitude on its set-point the rate set-point is the feed-forward itself (then limited)."""
    from mauv.control.modes import AttitudeController

    block = AttitudeController("attitude", rate_hz=100.0, law="segmented")
    q = quat.from_euler(0.1, -0.2, 0.7)
    ff = jnp.asarray([0.0, 0.05, -0.2])
    state = block.init(ctrl.attitude, None)
    _, out = block.step(ctrl.attitude, state, {"attitude": q, "rates": jnp.zeros(3), "attitude_setpoint": q,
                                               "rate_feedforward": ff}, 0.0)
    np.testing.assert_allclose(np.asarray(out["rate_setpoint"]), np.asarray(ff), atol=1e-12)
    big = 100.0 * jnp.asarray(ctrl.attitude.max_rate)
    _, out = block.step(ctrl.attitude, state, {"attitude": q, "rates": jnp.zeros(3), "attitude_setpoint": q,
                                               "rate_feedforward": big}, 0.0)
    assert np.all(np.abs(np.asarray(out["rate_setpoint"])) <= np.asarray(ctrl.attitude.max_rate) + 1e-12)
