"""IBVS centring (mauv.perception.ibvs): the interaction matrix against an independent ring model,
s* = 0 under calibration errors, the linearised closed loop, input checks and one SITL run."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

from mauv.core import quaternion as quat
from mauv.perception import ibvs
from mauv.perception.rig import load_rig

R0 = 0.08


@pytest.fixture(scope="module")
def rig():
    return load_rig("r1_pipe")


@pytest.fixture(scope="module")
def geometry():
    from mauv.world.network import load_world

    return load_world("straight").geometry


@pytest.fixture(scope="module")
def L_hat(rig):
    return ibvs.interaction_matrix(ibvs.ring_rig(rig), R0)


# ------------------------------------------------------------------ independent ring model (NumPy)


def _independent_features(rig, xi, radius=R0, n=720):
    """Features of the pose ξ from scratch: each generator's wall crossing by bracketing root
    finding on the radial distance (not the quadratic of rays.ray_cylinder), ϑ(φ) resampled on a
    uniform azimuth grid and its first Fourier coefficients by the trapezoidal rule."""
    y, z, th, ps = xi
    R_pb = np.asarray(quat.rotation_matrix(quat.from_euler(0.0, th, ps)))
    p = np.array([0.0, y, z])
    R_bc, t_bc = rig.R_bc, rig.t_bc
    c_p = p + R_pb @ t_bc  # camera centre in the pipe frame
    R_pc = R_pb @ R_bc
    out = []
    for cone in rig.cones:
        a = np.asarray(cone.axis_b, float)
        beta = float(cone.half_angle)
        e1 = np.cross(a, [0.0, 0.0, 1.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(a, e1)
        apex_p = p + R_pb @ np.asarray(cone.apex_b, float)
        bear = []
        for phi in 2 * np.pi * np.arange(n) / n:
            g = R_pb @ (math.cos(beta) * a + math.sin(beta) * (math.cos(phi) * e1 + math.sin(phi) * e2))

            def radial(t):
                x = apex_p + t * g
                return math.hypot(x[1], x[2]) - radius

            t = brentq(radial, 0.0, 1.0, xtol=1e-15, rtol=1e-15)
            b = R_pc.T @ (apex_p + t * g - c_p)
            bear.append(b / np.linalg.norm(b))
        b = np.array(bear)
        theta = np.arctan2(np.hypot(b[:, 0], b[:, 1]), b[:, 2])
        az = np.unwrap(np.arctan2(b[:, 1], b[:, 0]))
        order = np.argsort(az)
        az, theta = az[order], theta[order]
        grid = az[0] + 2 * np.pi * np.arange(4096) / 4096
        th_g = np.interp(grid, np.concatenate([az, az[:1] + 2 * np.pi]), np.concatenate([theta, theta[:1]]))
        out += [2 * np.mean(th_g * np.cos(grid)), 2 * np.mean(th_g * np.sin(grid))]
    return np.array(out)


def test_interaction_matrix_matches_finite_differences_of_an_independent_ring_model(rig, L_hat):
    h = 2e-5
    fd = np.zeros((4, 4))
    for j in range(4):
        d = np.zeros(4)
        d[j] = h
        fd[:, j] = (_independent_features(rig, d) - _independent_features(rig, -d)) / (2 * h)
    scale = np.abs(L_hat).max()
    np.testing.assert_allclose(L_hat, fd, atol=2e-3 * scale)
    # the symmetric structure: two copies of one 2x2 block, (y, yaw) and (z, -pitch)
    np.testing.assert_allclose(L_hat[[0, 2]][:, [0, 3]], L_hat[[1, 3]][:, [1, 2]] * np.array([1, -1]), atol=1e-9)
    cond = ibvs.condition_numbers(L_hat, R0)
    assert 5 < cond["radius_rad"] < 20 and np.linalg.matrix_rank(L_hat) == 4


_synth = jax.jit(ibvs.synthesise_features)


def test_desired_features_vanish_under_random_calibration_errors(rig, geometry):
    rng = np.random.default_rng(1)
    p = jnp.array([1.0, 0.0, 1.0])  # on the straight pipe's axis, level, heading along it
    q = jnp.array([1.0, 0.0, 0.0, 0.0])
    for _ in range(4):
        err = ibvs.CalibrationError({k: float(rng.uniform(-0.1, 0.1)) for k in ibvs.CALIBRATION_KEYS})
        truth = ibvs.true_rig(rig, err)
        s_model = ibvs.feature_model(truth, R0, jnp.zeros(4), unproject_camera=rig.camera)
        assert np.max(np.abs(np.asarray(s_model))) < 1e-12
        params = ibvs.ibvs_params(rig, geometry, error=err, sigma_px=0.0)
        s, counts, reason = _synth(params, p, q, jax.random.PRNGKey(0))
        assert int(reason) == 0 and np.all(np.asarray(counts) == ibvs.DEFAULT_POINTS_PER_RING)
        assert np.max(np.abs(np.asarray(s))) < 1e-12
    # the symmetry breakers do bias s*: the test above can fail
    for err in (ibvs.CalibrationError(mount_rotation_deg=(0.0, 0.0, 0.5)),
                ibvs.CalibrationError(principal_point_px=(1.0, 0.0))):
        s = ibvs.feature_model(ibvs.true_rig(rig, err), R0, jnp.zeros(4), unproject_camera=rig.camera)
        assert np.max(np.abs(np.asarray(s))) > 1e-4


def test_linearised_closed_loop_poles(rig, geometry, L_hat):
    K = 1.0 / 0.18  # r1 pitch/yaw attitude loop (docs/control.md)
    # ideal attitude loop + feed-forward: poles exactly -λ and -K (module docstring)
    for lam in (1.0, 4.5):
        p = ibvs.ibvs_params(rig, geometry, gain=lam, feedforward=1.0, integral_gain=0.0)
        A = ibvs.loop_matrix(p, L_hat, u=0.2, K=K, T_rate=0.06, ideal=True)
        np.testing.assert_allclose(np.sort(np.linalg.eigvals(A).real), [-max(lam, K), -min(lam, K)], atol=1e-6)
    # without it: s² + Ks + Kλ
    p = ibvs.ibvs_params(rig, geometry, gain=4.5, feedforward=0.0, integral_gain=0.0)
    A = ibvs.loop_matrix(p, L_hat, u=0.2, K=K, T_rate=0.06, ideal=True)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A)), np.sort_complex(np.roots([1, K, K * 4.5])),
                               atol=1e-6)
    # sampled loop (rate loop, 30 Hz hold, one frame latency), default gains, nominal and ±10 %
    # corners, without and with the hull's sway in the pipe (negative stiffness: open-loop unstable)
    from mauv.vehicle.design import build_params, load_design

    sway = ibvs.sway_model(build_params(load_design("r1")), 0.2, R0, 0.085, 0.06)
    assert sway.unstable_pole > 0.3  # the pipe's eccentricity force pushes an off-centre hull away
    p = ibvs.ibvs_params(rig, geometry)
    worst = 0.0
    for i, err in enumerate(ibvs.corners(0.1)):
        if i % 127:
            continue
        L_true = ibvs.interaction_matrix(ibvs.true_rig(rig, err), R0, unproject_camera=rig.camera)
        pe = ibvs.ibvs_params(rig, geometry, error=err)
        for model in (None, sway):
            A = ibvs.loop_matrix(pe, L_true, u=0.2, K=K, T_rate=0.06, sway=model)
            worst = max(worst, np.abs(np.linalg.eigvals(A)).max())
    nominal = np.abs(np.linalg.eigvals(ibvs.loop_matrix(p, L_hat, u=0.2, K=K, T_rate=0.06, sway=sway))).max()
    assert nominal < 0.99 and worst < 1.0
    # a wrong sign of the law is caught
    from mauv.core.pytree import replace

    bad = replace(p, gain=np.asarray(-2.5))
    assert np.abs(np.linalg.eigvals(ibvs.loop_matrix(bad, L_hat, u=0.2, K=K, T_rate=0.06, sway=sway))).max() > 1.0


def test_bad_parameters_name_key_value_and_range(rig, geometry):
    with pytest.raises(ValueError, match=r"gain: got -1.*> 0"):
        ibvs.ibvs_params(rig, geometry, gain=-1.0)
    with pytest.raises(ValueError, match=r"max_angle_deg: got 60.*\(0, 45\)"):
        ibvs.ibvs_params(rig, geometry, max_angle_deg=60.0)
    with pytest.raises(ValueError, match=r"feedforward: got 2.0: allowed \[0, 1\]"):
        ibvs.ibvs_params(rig, geometry, feedforward=2.0)
    with pytest.raises(ValueError, match=r"unknown keys \['focal'\]"):
        ibvs.CalibrationError({"focal": 0.1})
    with pytest.raises(ValueError, match=r"fx = 0.7.*\(−0.5, 0.5\)"):
        ibvs.CalibrationError({"fx": 0.7})


@pytest.mark.slow
def test_sitl_run_with_10_percent_calibration_error_centres_within_the_bounds():
    from mauv.sim.runner import simulate

    run = ibvs.centring_run(ibvs.random_calibration_error(0))
    assert ibvs.plant_readers(run.system) == []
    res = simulate(run.system, run.params, 12.0, jax.random.PRNGKey(0), log_every=10)
    m = ibvs.evaluate(run, res, settle_from_s=8.0)
    assert m["within"], m
    assert m["offset_mm"]["max"] <= 1.0 and m["yaw_deg"]["max"] <= 0.5 and m["pitch_deg"]["max"] <= 0.5
    # it started 8 mm off and 3° away: the run really converged
    rel = ibvs.relative_pose(run, res.signals["plant.position"][:1], res.signals["plant.attitude"][:1])
    assert abs(1e3 * rel["offset"][0] - 8.0) < 0.1 and abs(math.degrees(rel["yaw"][0]) - 3.0) < 0.05
