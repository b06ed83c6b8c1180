"""Cone–torus pose in pipe bends (perception/pose_bend.py) and the structured-light fix in bends.

Oracles: SciPy's bracketed root finding (brentq) for where a ray leaves the torus tube, the
torus' implicit equation and the light cone's own equation for the synthesised rings, the exact
geometry of the lab's bends (``mauv.world.geometry.Primitive``), SciPy's rotations for the
predicted effect of a heading error (the solution turns rigidly about the bend's axis), and the
χ²-type statistics of the fit's own error prediction under pixel noise.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

import mauv  # noqa: F401  (float64)
from mauv.core import quaternion as quat
from mauv.perception import camera, pose_bend as pb, pose_common as pc, sensor
from mauv.world.network import load_world

T_BC = np.array([0.085, 0.0, 0.0])


def _rot(q):
    q = np.asarray(q, float)
    return Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()


@pytest.fixture(scope="module")
def lab():
    world = load_world("lab")
    return list(world.primitives), world.geometry


def _tube(prim) -> pb.Tube:
    return pb.Tube(centre=jnp.asarray(prim.origin), e1=jnp.asarray(prim.e1), e2=jnp.asarray(prim.e2),
                   e3=jnp.asarray(prim.e3), bend_radius=jnp.asarray(prim.bend_radius), radius=jnp.asarray(prim.r0),
                   angle=jnp.asarray(prim.angle))


def _g(prim, x):
    """Distance of x from the bend's core circle (NumPy, from the primitive's own frame)."""
    d = x - prim.origin
    z = d @ prim.e3
    rho = np.linalg.norm(d - z * prim.e3)
    return math.hypot(rho - prim.bend_radius, z)


def _arcs(prims):
    return [i for i, p in enumerate(prims) if p.kind == "arc"]


def test_tube_exit_against_brentq(lab):
    prims, _ = lab
    rng = np.random.default_rng(3)
    for i in _arcs(prims)[:2]:
        prim = prims[i]
        tube = _tube(prim)
        phi = rng.uniform(0.1, 0.9 * prim.angle, 40)
        u = np.cos(phi)[:, None] * prim.e1 + np.sin(phi)[:, None] * prim.e2
        origins = prim.origin + (prim.bend_radius + rng.uniform(-0.05, 0.05, 40))[:, None] * u \
            + rng.uniform(-0.05, 0.05, 40)[:, None] * prim.e3
        d = rng.normal(size=(40, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        s, ok = jax.vmap(lambda o, v: pb.tube_exit(tube, o, v[None]))(jnp.asarray(origins), jnp.asarray(d))
        s, ok = np.asarray(s)[:, 0], np.asarray(ok)[:, 0]
        assert ok.all()
        for k in range(40):
            f = lambda t: _g(prim, origins[k] + t * d[k]) - prim.r0  # noqa: E731
            grid = np.linspace(0.0, 1.0, 4001)
            vals = np.array([f(t) for t in grid])
            j = int(np.argmax(vals > 0.0))  # the FIRST exit: the first sign change on a fine grid
            assert j > 0
            truth = brentq(f, grid[j - 1], grid[j], xtol=1e-14)
            assert abs(s[k] - truth) < 1e-9, (k, s[k], truth)


def test_rings_on_the_torus_lie_on_the_wall_and_on_their_cones(lab):
    prims, geom = lab
    params = sensor.structured_light_params(geometry=geom, sigma_px=0.0)
    cam = params.camera
    prim = prims[_arcs(prims)[0]]
    tube = _tube(prim)
    c = prim.point_at(0.5 * prim.length) + 0.01 * prim.e3
    t = prim.tangent_at(0.5 * prim.length)
    q = np.asarray(quat.from_euler(0.1, -math.asin(t[2]), math.atan2(t[1], t[0]) + 0.05))
    R_wc, c_cam = camera.camera_pose_world(cam, jnp.asarray(c - _rot(q) @ T_BC), jnp.asarray(q))
    apex_w, gen_w = pb.generators_world(params.apex_c, params.axis_c, params.half_angle, R_wc, c_cam, params.n_pts)
    for k in range(2):
        x, ok = pb.ring_on_tube(apex_w[k], gen_w[k], tube)
        x, ok = np.asarray(x), np.asarray(ok)
        assert ok.sum() >= 0.95 * params.n_pts
        for xi in x[ok]:
            assert abs(_g(prim, xi) - prim.r0) < 1e-10
        # on the light cone: the angle from the projector axis is the half-angle
        axis_w = np.asarray(R_wc) @ np.asarray(params.axis_c[k])
        w = x[ok] - np.asarray(apex_w[k])
        ang = np.arccos(w @ axis_w / np.linalg.norm(w, axis=1))
        np.testing.assert_allclose(ang, params.half_angle[k], atol=1e-10)


def _pose_in_bend(prim, frac, radial, height, yaw=0.0, pitch=0.0):
    return pb.pose_in_bend(prim, frac, radial, height, yaw, pitch, T_BC)


@pytest.fixture(scope="module")
def measure_batch():
    return jax.jit(jax.vmap(sensor.measure, in_axes=(None, 0, 0, 0, 0, None, 0, None, None, None, None, None, None)))


def _measure(f, params, p, q, p_est, q_est, att_std, seed=0):
    axis0 = sensor.StructuredLightFix("position")._nominal_axis(params)
    keys = jax.random.split(jax.random.key(seed), len(p))
    out = f(params, jnp.asarray(p), jnp.asarray(q), jnp.asarray(p_est), jnp.asarray(q_est), axis0, keys,
            jnp.asarray(True), None, None, None, 0.0, jnp.asarray(att_std))
    return {k: np.asarray(v) for k, v in out.items() if k != "memory"}


def test_bend_fix_is_exact_and_a_heading_error_turns_it_about_the_bend_axis(lab, measure_batch):
    prims, geom = lab
    exact = sensor.structured_light_params(geometry=geom, sigma_px=0.0)
    rng = np.random.default_rng(7)
    cases, truth, est_q, eps = [], [], [], []
    for i in _arcs(prims):
        for frac in (0.15, 0.5, 0.75):
            prim = prims[i]
            p, q = _pose_in_bend(prim, frac, rng.uniform(-0.012, 0.012), rng.uniform(-0.012, 0.012),
                                 yaw=rng.uniform(-0.05, 0.05), pitch=rng.uniform(-0.05, 0.05))
            e = rng.uniform(-0.01, 0.01)  # heading error of the estimate about the bend's normal
            qe = Rotation.from_rotvec(e * prim.e3) * Rotation.from_quat([q[1], q[2], q[3], q[0]])
            qx, qy, qz, qw = qe.as_quat()
            cases.append(i)
            truth.append((p, q))
            est_q.append(np.array([qw, qx, qy, qz]))
            eps.append(e)
    p = np.array([t[0] for t in truth])
    q = np.array([t[1] for t in truth])
    # estimate = truth: the fix is the body origin, free along the tangent at it
    m = _measure(measure_batch, exact, p, q, p, q, np.full(3, math.radians(0.5)))
    assert m["in_bend"].all() and m["reliable"].all(), [sensor.describe_reason(c) for c in m["reason"]]
    assert m["along_valid"].all()
    np.testing.assert_allclose(m["fix"], p, atol=2e-6)
    for j, i in enumerate(cases):
        prim = prims[i]
        phi = math.atan2((p[j] - prim.origin) @ prim.e2, (p[j] - prim.origin) @ prim.e1)
        np.testing.assert_allclose(m["map_axis"][j], -math.sin(phi) * prim.e1 + math.cos(phi) * prim.e2, atol=1e-9)
        # the along 1σ: ρ_b · √(σ_φ² + frames · σ_ε²), σ_φ = 0 without pixel noise
        rho = np.linalg.norm((p[j] - prim.origin) - ((p[j] - prim.origin) @ prim.e3) * prim.e3)
        sig_e = math.radians(0.5)
        assert m["along_std"][j] == pytest.approx(rho * math.sqrt(exact.attitude_error_frames) * sig_e, rel=1e-6)
    # a heading error ε about e3 (position estimate off too): the fix is the truth turned by ε
    # about the bend's axis — exact radially, off by ρ ε along the bend
    p_est = p + rng.uniform(-0.02, 0.02, p.shape)
    m = _measure(measure_batch, exact, p, q, p_est, np.array(est_q), np.full(3, math.radians(0.5)))
    assert m["reliable"].all(), [sensor.describe_reason(c) for c in m["reason"]]
    for j, i in enumerate(cases):
        prim = prims[i]
        predicted = prim.origin + Rotation.from_rotvec(eps[j] * prim.e3).apply(p[j] - prim.origin)
        np.testing.assert_allclose(m["fix"][j], predicted, atol=3e-6)


def test_bend_fix_accuracy_and_its_error_prediction_under_pixel_noise(lab, measure_batch):
    """σ = 0.5 px, random poses in the four bends (offsets ≤ 12 mm, turns ≤ 3°): the camera centre's
    cross-section position within the contract's 0.3 mm RMS (the pipe's figure) and its tilt out of
    the bend plane within 0.3°; the body origin's radial fix (85 mm behind the camera: the tilt's
    lever arm adds to it) within 0.45 mm, the straight pipe's 0.3–0.55 mm (mission/runner.py
    PERCEPTION_FIX_NOISE_M); the along error over the fit's own σ (no heading error, σ_ε = 0)
    has z RMS ≈ 1."""
    prims, geom = lab
    params = sensor.structured_light_params(geometry=geom, sigma_px=0.5)
    rng = np.random.default_rng(11)
    poses, arcs = [], []
    for i in _arcs(prims):
        for _ in range(12):
            prim = prims[i]
            poses.append(_pose_in_bend(prim, rng.uniform(0.1, 0.7), rng.uniform(-0.012, 0.012),
                                       rng.uniform(-0.012, 0.012), yaw=rng.uniform(-0.05, 0.05),
                                       pitch=rng.uniform(-0.05, 0.05)))
            arcs.append(i)
    p = np.array([a for a, _ in poses])
    q = np.array([b for _, b in poses])
    m = _measure(measure_batch, params, p, q, p, q, np.zeros(3), seed=5)
    ok = m["reliable"]
    assert ok.mean() >= 0.95, [sensor.describe_reason(c) for c in m["reason"][~ok]]
    err = m["fix"] - p
    along = np.sum(err * m["map_axis"], axis=1)
    radial = err - along[:, None] * m["map_axis"]
    rad_rms = math.sqrt(np.mean(np.sum(radial[ok] ** 2, axis=1)))
    assert rad_rms <= 0.00045, rad_rms
    z = along[ok] / m["along_std"][ok]
    assert 0.6 <= math.sqrt(np.mean(z**2)) <= 1.5, math.sqrt(np.mean(z**2))
    assert np.all(np.abs(z) < 4.5)


def test_bend_pose_camera_accuracy_under_pixel_noise(lab):
    prims, geom = lab
    params = sensor.structured_light_params(geometry=geom, sigma_px=0.5)
    cam = params.camera
    rng = np.random.default_rng(2)
    ring = jnp.repeat(jnp.arange(2), params.n_pts)

    @jax.jit
    def solve(p, q, key, tube):
        b, _, mask, _, _ = sensor.synthesise_rings(params, p, q, key)
        R_wc, c = camera.camera_pose_world(cam, p, q)
        pose = pb.bend_pose(b, ring, mask, params.apex_c, params.axis_c, params.half_angle, tube, c, R_wc)
        return pose, R_wc, c

    errs, tilts = [], []
    for k in range(24):
        prim = prims[_arcs(prims)[k % 4]]
        p, q = _pose_in_bend(prim, rng.uniform(0.1, 0.7), rng.uniform(-0.012, 0.012), rng.uniform(-0.012, 0.012),
                             yaw=rng.uniform(-0.05, 0.05), pitch=rng.uniform(-0.05, 0.05))
        pose, R_wc, c = solve(jnp.asarray(p), jnp.asarray(q), jax.random.key(k), _tube(prim))
        assert bool(pose.reliable), pc.describe_reason(int(pose.reason))
        true = np.asarray(pb.bend_coordinates(_tube(prim), c))
        errs.append(np.asarray(pose.coords[:2]) - true[:2])
        # the fit started at the true attitude: its tilt is the error
        tilts.append(Rotation.from_matrix(np.asarray(pose.R_wc) @ np.asarray(R_wc).T).magnitude())
    assert math.sqrt(np.mean(np.sum(np.array(errs) ** 2, axis=1))) <= 0.0003
    assert math.degrees(math.sqrt(np.mean(np.square(tilts)))) <= 0.3


_ELBOW_WORLD = """
[world]
name = "elbow"
description = "test: 1.2 m of 160 mm pipe, a long-radius 90° bend, 1.2 m more"
start = "base"
target = "far_end"

[[node]]
name = "base"
position_m = [0.0, 0.0, 1.0]
[[node]]
name = "elbow"
position_m = [1.2, 0.0, 1.0]
[[node]]
name = "far_end"
position_m = [1.2, 1.2, 1.0]

[[pipe]]
name = "first"
from = "base"
to = "elbow"
section = "round"
inner_diameter_mm = 160.0
flow_m_s = 0.0
[[pipe]]
name = "second"
from = "elbow"
to = "far_end"
section = "round"
inner_diameter_mm = 160.0
flow_m_s = 0.0
"""


def test_closed_loop_through_a_bend_on_the_structured_light_fix(tmp_path):
    """SITL (world plant, calibrated consumer suite, EKF, velocity estimator with the structured-light
    fix, guidance, segmented control) from the launch point through a 90° bend: inside the bend the
    fix keeps delivering, radially and along the bend, and the estimate stays within millimetres
    of the truth — before the cone–torus pose the estimate walked off the network there
    (docs/perception.md). Oracle: the true plant state and the world's exact geometry."""
    from mauv.mission.runner import prepare_mission
    from mauv.sim.runner import simulate
    from mauv.world import geometry as geo

    path = tmp_path / "elbow.toml"
    path.write_text(_ELBOW_WORLD)
    mission = prepare_mission(path, "r1", localisation="perception")
    res = simulate(mission.system, mission.params, 17.0, jax.random.PRNGKey(0), log_every=20)
    sig = res.signals
    p_true, p_est = np.asarray(sig["plant.position"]), np.asarray(sig["nav.position"])
    geom = mission.world.geometry
    q = geo.query(geom, p_true)
    kinds = np.asarray(geom.rows.kind).astype(int)[np.asarray(q.primitive)]
    in_arc = kinds == geo.ARC
    assert in_arc.sum() * 0.02 >= 1.0, "the vehicle did not fly through the bend"
    assert p_true[-1, 1] > 0.35, "the vehicle did not come out of the bend"
    err = np.linalg.norm(p_est - p_true, axis=1)
    along_in_arc = np.asarray(sig["position.along_valid"])[in_arc] > 0.5
    # millimetres while the bend fix measures along the bend (the rings on the torus): measured
    # 3.1 mm at most, 2.2 mm median (2026-12-24)
    assert np.median(err[in_arc]) < 0.005, np.median(err[in_arc])
    assert err[in_arc][along_in_arc].max() < 0.005, err[in_arc][along_in_arc].max()
    # then, over the bend's last quarter, the far ring's light has left the torus (no along fix:
    # 73 % of the bend's samples have one) and the estimate runs on odometry while the hull slides
    # on the outer wall, slower than the model says (surge ≈ 25 % high there): the error grows to
    # 20.8 mm at the exit — centimetres, against metres before the bend fix (docs/perception.md)
    assert along_in_arc.mean() > 0.6
    assert err[in_arc].max() < 0.03, err[in_arc].max()
    after = np.flatnonzero(in_arc)[-1] + 1
    assert err[after:].max() < 0.04, err[after:].max()  # 26 mm: odometry along the next straight


def test_a_bend_fit_to_the_next_straights_rings_is_rejected_by_the_map(lab, measure_batch):
    """The camera has left the bend (0–0.4 m into the next straight) while the estimate lags 2–10 cm
    inside the arc: the torus fit of the cylinder's rings converges to a plausible residual (it
    would hold the estimate 43 mm or more back), but it puts light where the map has no wall
    within τ — rejected (INCONSISTENT) — and the frame falls back to the straight's radial fix,
    exact radially. With the estimate right, a frame 85 % of the way through the bend stays good."""
    prims, geom = lab
    params = sensor.structured_light_params(geometry=geom, sigma_px=0.5)
    arc, nxt = prims[_arcs(prims)[0]], prims[1]
    assert np.allclose(arc.end, nxt.start)
    p, q, p_e = [], [], []
    for s_true in (0.0, 0.05, 0.2, 0.4):
        for lag in (0.02, 0.1):
            x = nxt.tangent_at(s_true)
            qq = np.asarray(quat.from_euler(0.0, 0.0, math.atan2(x[1], x[0])))
            p.append(nxt.point_at(s_true) + 0.003 * nxt.e2 - _rot(qq) @ T_BC)
            q.append(qq)
            pe, _ = _pose_in_bend(arc, 1.0 - lag / arc.length, 0.0, 0.0)
            p_e.append(pe)
    p, q, p_e = np.array(p), np.array(q), np.array(p_e)
    m = _measure(measure_batch, params, p, q, p_e, q, np.full(3, math.radians(0.3)))
    assert m["in_bend"].all()
    assert np.all(m["bend_reason"] & pc.INCONSISTENT), [pc.describe_reason(c) for c in m["bend_reason"]]
    assert m["reliable"].all() and not m["along_valid"].any()
    np.testing.assert_allclose(m["map_axis"], np.broadcast_to(nxt.e1, p.shape), atol=1e-12)
    radial = (m["fix"] - p) - ((m["fix"] - p) @ nxt.e1)[:, None] * nxt.e1
    assert np.max(np.linalg.norm(radial, axis=1)) < 0.0015
    p_in, q_in = _pose_in_bend(arc, 0.85, 0.004, -0.002)
    m = _measure(measure_batch, params, p_in[None], q_in[None], p_in[None], q_in[None], np.full(3, math.radians(0.3)))
    assert m["reliable"][0] and m["bend_reason"][0] == 0 and m["along_valid"][0]
