"""Fast paths of the frame → pose front end must not change its answers.

Oracles: ``jax.device_get`` of the plain compiled function for the packed single-vector calls;
:func:`mauv.perception.camera.unproject` on NumPy (no jit) for the per-pixel label table and the
bearings unprojected inside the fused solver call; the plain (non-fused) solvers
:func:`mauv.perception.pose.pipe_pose` / :func:`~mauv.perception.pose.plane_pose` fed those
bearings; and, for the relinearising Levenberg–Marquardt loop, the loop that re-evaluates each
trial point with the residual function.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mauv.core import quaternion as quat
from mauv.perception import camera, pipeline, render
from mauv.perception import pose as pose_mod
from mauv.perception import pose_common as pc
from mauv.perception.rig import load_rig
from mauv.world.network import load_world


@pytest.fixture(scope="module")
def pipe_frame():
    rig = load_rig("r1_pipe")
    p = np.array([2.0, -0.007, 1.0 + 0.004])  # straight world: axis y = 0, z = 1 m, along north
    q = quat.from_euler(-0.4, math.radians(-3.0), math.radians(5.0))
    net = load_world("straight")
    _, c = (np.asarray(x) for x in camera.camera_pose_world(rig.camera, jnp.asarray(p), jnp.asarray(q)))
    scene = render.select_scene(net.geometry, c, 0.6, render.scene_capacity(net.geometry, 0.6))
    image = np.asarray(render.render_camera(rig.camera, scene, p, q, rig.projectors(), rig.optics,
                                            jax.random.PRNGKey(3), ground_truth=False).image)
    return rig, image


def _leaves_equal(a, b, rtol=0.0, atol=0.0):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape and x.dtype == y.dtype
        np.testing.assert_allclose(x.astype(float), y.astype(float), rtol=rtol, atol=atol, equal_nan=True)


def test_packed_call_round_trips_shapes_dtypes_and_values():
    def fn(x, k, flag):
        return {"f": jnp.sin(x) * k, "i": jnp.arange(3, dtype=jnp.int32) + k, "b": x > 0.5,
                "s": jnp.sum(x), "n": jnp.argmax(x), "m": jnp.outer(x, x)[:2] if flag else x}

    compiled, unpack = pipeline._packed(fn, 3, n_static=1)
    x = np.linspace(0.0, 1.0, 7)
    for flag in (True, False):
        got = unpack(np.asarray(compiled(x, 3, flag)), x, 3, flag)
        truth = jax.device_get(jax.jit(fn, static_argnums=2)(x, 3, flag))
        assert got.keys() == truth.keys()
        for key in truth:
            assert np.asarray(got[key]).dtype == np.asarray(truth[key]).dtype
            np.testing.assert_array_equal(got[key], truth[key])


def test_pixel_table_is_the_unprojection_of_every_pixel_centre():
    rig = load_rig("r1_channel")
    table = pipeline._pixel_table(rig)
    H, W = rig.camera.height, rig.camera.width
    assert table.shape == (H * W, 4 + len(rig.cones)) and table.dtype == np.float32
    rng = np.random.default_rng(0)
    u, v = rng.integers(0, W, 400), rng.integers(0, H, 400)
    b, ok = camera.unproject(rig.camera, np.stack([u, v], axis=1).astype(float))  # NumPy, no jit
    row = table[v * W + u]
    np.testing.assert_array_equal(row[:, 3] > 0.5, ok)
    np.testing.assert_allclose(row[ok, :3], b[ok], atol=1e-6)
    _, axis_c, _ = rig.in_camera()
    np.testing.assert_allclose(row[ok, 4:], np.arccos(np.clip(b[ok] @ axis_c.T, -1, 1)), atol=2e-6)
    assert pipeline._pixel_table(rig) is table  # once per rig


def test_fused_pipe_call_equals_plain_unprojection_and_solver(pipe_frame):
    rig, image = pipe_frame
    pose, det = pipeline.pipe_pose_from_image(image, rig, 0.08)
    assert bool(pose.reliable) and det.counts.tolist() == [200, 200]
    b, ok = camera.unproject(rig.camera, det.uv)
    assert ok.all()
    np.testing.assert_allclose(det.bearings, b, rtol=0, atol=1e-13)
    apex_c, axis_c, beta = rig.in_camera()
    truth = jax.device_get(pose_mod.pipe_pose_jit(b, det.label, np.ones(len(b), bool), apex_c, axis_c, beta, 0.08))
    truth = pipeline.residual_check(truth, det, rig)
    _leaves_equal(pose, truth, atol=1e-12)
    # the public detect() gives the same detections
    det2 = pipeline.detect(image, rig)
    for f in dataclasses.fields(det):
        np.testing.assert_allclose(getattr(det2, f.name), getattr(det, f.name), rtol=0, atol=1e-13)


def test_fused_plane_call_equals_plain_solvers():
    rig = load_rig("r1_channel")
    net = load_world("channel")
    prim = net.primitives[0]
    p = prim.origin + np.array([1.5, 0.01, -0.006])
    q = quat.from_euler(math.radians(2.0), math.radians(3.0), math.radians(-4.0))
    R_wc, c = (np.asarray(x) for x in camera.camera_pose_world(rig.camera, jnp.asarray(p), jnp.asarray(q)))
    scene = render.select_scene(net.geometry, c, 0.6, render.scene_capacity(net.geometry, 0.6))
    image = np.asarray(render.render_camera(rig.camera, scene, p, q, rig.projectors(), rig.optics,
                                            jax.random.PRNGKey(5), ground_truth=False).image)
    g_c = R_wc.T @ np.array([0.0, 0.0, 1.0])
    kinds = pipeline.wall_kinds(rig, q)
    planes, det = pipeline.plane_poses_from_image(image, rig, g_c, kinds)
    assert sum(bool(pl.reliable) for pl in planes) >= 2
    b, ok = camera.unproject(rig.camera, det.uv)
    np.testing.assert_allclose(det.bearings, b, rtol=0, atol=1e-13)
    apex_c, axis_c, beta = rig.in_camera()
    for k, pl in enumerate(planes):
        sel = det.label == k
        bk = np.tile([0.0, 0.0, 1.0], (200, 1))
        mk = np.zeros(200, bool)
        bk[: sel.sum()], mk[: sel.sum()] = b[sel], True
        truth = jax.device_get(pose_mod.plane_pose(jnp.asarray(bk), jnp.asarray(mk), apex_c[k], axis_c[k], beta[k],
                                                   jnp.asarray(g_c), wall_kind=kinds[k],
                                                   limits=pipeline.IMAGE_PLANE_LIMITS))
        _leaves_equal(pl, pipeline.residual_check(truth, det, rig), atol=1e-9)


def test_points_whose_subpixel_unprojection_fails_are_dropped_and_counted():
    det = pipeline.RingDetections(uv=np.zeros((5, 2)), bearings=np.zeros((5, 3)), label=np.array([0, -1, 1, 1, -1]),
                                  counts=np.array([1, 4]), n_ridges=9, n_outliers=2)
    out = pipeline._drop_invalid(det, 2)
    assert out.label.tolist() == [0, 1, 1] and out.counts.tolist() == [1, 2] and out.n_outliers == 4
    assert out.uv.shape == (3, 2) and out.bearings.shape == (3, 3)
    assert pipeline._drop_invalid(out, 2) is out


def test_relinearised_levenberg_marquardt_takes_the_same_steps(pipe_frame):
    """The pipe solver's loop (each trial point linearised, its Jacobian carried) against the loop
    that evaluates each trial with the residual function and relinearises at the next step."""
    from mauv.perception import pose_pipe

    rig, image = pipe_frame
    _, det = pipeline.pipe_pose_from_image(image, rig, 0.08)
    apex_c, axis_c, beta = (jnp.asarray(a) for a in rig.in_camera())
    b = jnp.asarray(det.bearings)
    ring = jnp.asarray(det.label, jnp.int32)
    m = jnp.ones(len(b), bool)
    v_i, a_i, beta_i = apex_c[ring], axis_c[ring], beta[ring]
    a0 = pc.normalize(jnp.sum(axis_c, axis=0))
    # start 2 mm and 1.5° off so that some steps are rejected too
    e1, e2 = (np.asarray(x) for x in pose_pipe.rays.perpendicular_basis(a0))
    a_start = pc.normalize(a0 + math.radians(1.5) * jnp.asarray(e1))
    c_start = jnp.asarray(0.002 * e2)
    lim = pc.DEFAULT_LIMITS

    def run(relinearise):
        return jax.jit(lambda: pc.levenberg_marquardt(
            lambda th: pose_pipe._linearise(th, b, m, v_i, a_i, beta_i, 0.08),
            lambda th: pose_pipe._residual(th, b, m, v_i, a_i, beta_i, 0.08),
            pose_pipe._retract, (a_start, c_start), 4, lim.iterations, lim.huber_k, lim.sigma_floor_rad,
            lim.step_tol, step_sigma_tol=lim.step_sigma_tol, step_scale=jnp.array([1.0, 1.0, 0.08, 0.08]),
            relinearise=relinearise))()

    fast, plain = run(True), run(False)
    _leaves_equal(fast.theta, plain.theta, atol=1e-14)
    np.testing.assert_allclose(fast.residuals, plain.residuals, atol=1e-14)
    np.testing.assert_array_equal(fast.mask, plain.mask)
    np.testing.assert_allclose(fast.info, plain.info, rtol=1e-10)
    assert bool(fast.converged) == bool(plain.converged)
    assert float(jnp.linalg.norm(fast.theta[1] - c_start)) > 1e-3  # it did move


def test_validity_can_differ_from_the_pixel_centre_only_on_flagged_edge_pixels():
    """Sub-pixel points (within ±½ px of a pixel centre) all over the image: wherever the camera
    model's validity of the point differs from its pixel centre's, the pixel is flagged as next
    to the field limit (and such points exist: the r1 fisheye's field circle lies in the image)."""
    rig = load_rig("r1_pipe")
    table, edge = pipeline._pixel_tables(rig)
    H, W = rig.camera.height, rig.camera.width
    rng = np.random.default_rng(1)
    u, v = rng.integers(1, W - 1, 200_000), rng.integers(1, H - 1, 200_000)
    uv = np.stack([u, v], axis=1) + rng.uniform(-0.5, 0.5, (200_000, 2))
    _, ok = camera.unproject(rig.camera, uv)
    centre_ok = table[v * W + u, 3] > 0.5
    differs = ok != centre_ok
    assert differs.sum() > 10
    assert np.all(edge[(v * W + u)[differs]])
    assert 0 < edge.mean() < 0.02  # a thin ring of pixels, not the image
