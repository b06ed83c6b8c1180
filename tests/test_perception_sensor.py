"""Structured-light localisation block (perception/sensor.py) against independent truth.

Oracles: the analytic pipe geometry of the shipped worlds (a body origin at (s, y, 1 + z) in the
straight world is y, z off the axis), scipy's rotations for the predicted effect of a wrong
estimated attitude, the analytic intersection of the light ring with a tee's branch opening, the
accuracy the perception contract requires of the pose solver, and hand-counted frame ticks for the
block inside the runner.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import mauv  # noqa: F401  (float64)
from mauv.core import quaternion as quat
from mauv.core.block import Block
from mauv.perception import camera, landmarks as lm, pose_common as pc, pose_study, sensor, synthetic
from mauv.sim import runner
from mauv.sim.system import System
from mauv.world.geometry import WorldGeometry
from mauv.world.network import load_world

T_BC = np.array([0.085, 0.0, 0.0])
B = 48  # frames per batched call (one compiled shape per geometry)


def _euler_q(roll, pitch, yaw):
    return np.asarray(quat.from_euler(roll, pitch, yaw))


def _rot(q):
    """Body→NED matrix of q = [w, x, y, z] by scipy (scalar-last), the independent oracle."""
    q = np.asarray(q, float)
    return Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()


@pytest.fixture(scope="module")
def straight():
    return load_world("straight").geometry


@pytest.fixture(scope="module")
def measure_batch():
    """measure() vmapped over frames (params and initial axis shared): one compile per geometry."""
    return jax.jit(jax.vmap(sensor.measure, in_axes=(None, 0, 0, 0, 0, None, 0, None)))


def _run(f, params, p, q, p_est, q_est, seed=0):
    n = len(p)
    pad = B - n if n < B else 0
    cat = lambda a: np.concatenate([np.asarray(a, float), np.repeat(np.asarray(a, float)[:1], pad, 0)])  # noqa: E731
    keys = jax.random.split(jax.random.key(seed), n + pad)
    axis0 = sensor.StructuredLightFix("position")._nominal_axis(params)
    out = f(params, cat(p), cat(q), cat(p_est), cat(q_est), axis0, keys, jnp.asarray(True))
    return {k: np.asarray(v)[:n] for k, v in out.items() if k != "memory"}


def _straight_poses(rng, n, max_off=0.015, max_tilt=math.radians(8.0)):
    """Body origins in the straight world (axis: north through (·, 0, 1)) with known radial offsets."""
    r = max_off * np.sqrt(rng.uniform(size=n))
    a = rng.uniform(0, 2 * np.pi, n)
    s = rng.uniform(0.5, 4.5, n)
    p = np.stack([s, r * np.cos(a), 1.0 + r * np.sin(a)], -1)
    tilt = max_tilt * np.sqrt(rng.uniform(size=n))
    b = rng.uniform(0, 2 * np.pi, n)
    q = np.stack([_euler_q(r_, t * math.sin(b_), t * math.cos(b_))
                  for r_, t, b_ in zip(rng.uniform(-np.pi, np.pi, n), tilt, b)])
    return p, q


# --- load-time validation ------------------------------------------------------------------------


def test_params_reject_bad_rigs_and_worlds(straight):
    with pytest.raises(ValueError, match="no straight round pipe"):
        sensor.structured_light_params(geometry=load_world("channel").geometry)
    with pytest.raises(ValueError, match="geometry: required"):
        sensor.structured_light_params()
    with pytest.raises(ValueError, match=r"n_pts: got 5"):
        sensor.structured_light_params(geometry=straight, n_pts=5)
    with pytest.raises(ValueError, match=r"sigma_px: got -1"):
        sensor.structured_light_params(geometry=straight, sigma_px=-1.0)
    with pytest.raises(ValueError, match=r"dropout_probability: got 1.0"):
        sensor.structured_light_params(geometry=straight, dropout_probability=1.0)
    with pytest.raises(ValueError, match=r"attitude_error_correlation_s: got -0.5.*>= 0 \(s\)"):
        sensor.structured_light_params(geometry=straight, attitude_error_correlation_s=-0.5)
    with pytest.raises(ValueError, match=r"frame_rate_hz: got nan"):
        sensor.structured_light_params(geometry=straight, frame_rate_hz=float("nan"))
    rig = sensor.R1_PIPE_RIG
    bad_axis = dataclasses.replace(rig, axis_b=np.array([[1.0, 0.1, 0.0], [1.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"axis_b\[0\].*unit vector"):
        sensor.structured_light_params(bad_axis, straight)
    one_ring = dataclasses.replace(rig, apex_b=rig.apex_b[:1], axis_b=rig.axis_b[:1], half_angle=rig.half_angle[:1])
    with pytest.raises(ValueError, match="at least 2 rings"):
        sensor.structured_light_params(one_ring, straight)
    # a camera at the tail looking backwards cannot see rings thrown forwards
    R_back = camera.mount_rotation((-1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    back = dataclasses.replace(rig, camera=pose_study.r1_fisheye(R_bc=R_back, t_bc=(-0.085, 0.0, 0.0)),
                               R_bc=R_back, t_bc=np.array([-0.085, 0.0, 0.0]))
    with pytest.raises(ValueError, match="cannot see its own light in any straight pipe"):
        sensor.structured_light_params(back, straight)
    # in a 4 in pipe the near ring lands 12 mm behind the lens, 103° off axis (> θ_max = 100°)
    with pytest.raises(ValueError, match=r"nominal_radius_m.*near: 0 % visible"):
        sensor.structured_light_params(geometry=straight, nominal_radius_m=0.0511)
    ok = sensor.structured_light_params(geometry=straight, nominal_radius_m=0.08, start_position=[0.0, 0.0, 1.0])
    assert ok.n_pts == sensor.DEFAULT_POINTS_PER_RING and float(ok.use_start) == 1.0
    np.testing.assert_allclose(ok.apex_c, (rig.apex_b - T_BC) @ rig.R_bc)


def test_describe_reason_names_sensor_and_solver_bits():
    text = sensor.describe_reason(sensor.NOT_STRAIGHT | pc.PARTIAL_ARC | sensor.DROPPED)
    assert "straight" in text and "arc" in text and "dropout" in text
    assert sensor.describe_reason(0) == "reliable"


# --- accuracy in the straight pipe ---------------------------------------------------------------


def test_noise_free_fix_is_exact_radially_and_keeps_the_estimate_along_the_axis(straight, measure_batch):
    params = sensor.structured_light_params(geometry=straight, sigma_px=0.0)
    rng = np.random.default_rng(1)
    p, q = _straight_poses(rng, B)
    along = rng.uniform(-0.5, 0.5, B)
    radial_est_err = 0.01 * rng.normal(size=(B, 2))  # the estimate's radial error must not leak in
    p_est = p + np.column_stack([along, radial_est_err])
    m = _run(measure_batch, params, p, q, p_est, q)
    assert m["reliable"].all(), [sensor.describe_reason(c) for c in m["reason"][~m["reliable"]]]
    fix = m["fix"]
    # radial: the true offset of the body origin from the axis (0, y, z − 1), analytically
    np.testing.assert_allclose(fix[:, 1:], p[:, 1:], atol=2e-6)
    # along the axis: exactly the estimate's value (no information from the rings)
    np.testing.assert_allclose(fix[:, 0], p_est[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(m["offset"][:, 1:], p[:, 1:] - np.array([0.0, 1.0]), atol=2e-6)
    assert np.all(np.isclose(m["offset"][:, 0], 0.0, atol=1e-15))
    assert np.all(m["points"] == 2 * params.n_pts)


def test_radial_error_statistics_match_the_pose_solver_accuracy(straight, measure_batch):
    """σ = 0.5 px: the contract's solver accuracy (camera offset ≤ 0.3 mm, axis ≤ 0.3°, so the
    body origin 85 mm behind the lens ≤ √(0.3² + (85 · 0.3° in rad)²) ≈ 0.54 mm) holds for the fix."""
    params = sensor.structured_light_params(geometry=straight, sigma_px=0.5)
    errs, reliable = [], []
    for seed, (y, z, roll, pitch, yaw) in enumerate([(0.008, -0.004, 0.4, 0.03, -0.05), (-0.012, 0.006, -1.2, -0.06, 0.02)]):
        p = np.tile([2.0, y, 1.0 + z], (B, 1))
        q = np.tile(_euler_q(roll, pitch, yaw), (B, 1))
        m = _run(measure_batch, params, p, q, p + np.array([0.1, 0.0, 0.0]), q, seed=10 + seed)
        reliable.append(m["reliable"])
        errs.append((m["fix"] - p)[m["reliable"]])
    reliable = np.concatenate(reliable)
    err = np.concatenate(errs)
    assert reliable.mean() >= 0.95
    np.testing.assert_allclose(err[:, 0], 0.1, atol=1e-12)  # the estimate's along-axis error, kept
    radial = err[:, 1:]
    rms = float(np.sqrt(np.mean(np.sum(radial**2, axis=1))))
    assert 0.05e-3 < rms < 0.6e-3, rms  # sub-mm, and not suspiciously noise-free
    n = len(radial)
    assert np.all(np.abs(radial.mean(0)) < 4.0 * radial.std(0) / math.sqrt(n) + 2e-5)  # unbiased


def test_conversion_uses_the_estimated_attitude_not_the_truth(straight, measure_batch):
    params = sensor.structured_light_params(geometry=straight, sigma_px=0.0)
    p = np.array([[2.0, 0.012, 1.0 - 0.005], [3.0, -0.010, 1.0 + 0.009]])
    q = np.stack([_euler_q(0.3, 0.04, -0.03), _euler_q(-2.0, -0.02, 0.05)])
    # a roll error turns the measured offset about the axis (first order); pitch/yaw errors turn it
    # mostly into the axial direction, which the projection ⟂ the map axis removes (second order)
    errors = [np.array([math.radians(5.0), 0.0, 0.0]), np.radians([-4.0, 3.0, -4.0])]
    q_est = np.stack([np.asarray(quat.normalize(quat.multiply(q[i], quat.exp(errors[i])))) for i in range(2)])
    p_est = p + np.array([0.2, 0.0, 0.0])
    m = _run(measure_batch, params, p, q, p_est, q_est)
    assert m["reliable"].all()
    for i in range(2):
        delta_true = p[i] - np.array([p[i, 0], 0.0, 1.0])  # radial offset, NED
        offset_b = _rot(q[i]).T @ delta_true  # what the rings measure (body frame)
        off = _rot(q_est[i]) @ offset_b
        off[0] = 0.0  # ⟂ the map axis (north)
        predicted = np.array([p_est[i, 0], 0.0, 1.0]) + off
        np.testing.assert_allclose(m["fix"][i], predicted, atol=2e-6)
        # and the fix is wrong by that amount: had the truth been used, it would be p[i] radially
        wrong = np.linalg.norm(predicted[1:] - p[i, 1:])
        assert wrong > 4e-4
        assert abs(np.linalg.norm(m["fix"][i, 1:] - p[i, 1:]) - wrong) < 2e-6


# --- no fix where the cylinder model does not hold ---------------------------------------------


@pytest.fixture(scope="module")
def lab_with_box():
    """The lab network plus the channel world's two boxes moved 3 m west (a box primitive)."""
    lab = load_world("lab")
    boxes = [dataclasses.replace(p, origin=p.origin + np.array([0.0, -3.0, 0.0])) for p in load_world("channel").primitives]
    prims = list(lab.primitives) + boxes
    return prims, WorldGeometry.from_primitives(prims)


def _camera_at(prims, i, s, yaw_extra=0.0, roll=0.0):
    """Body pose with the CAMERA CENTRE on primitive i's centerline at arc length s, body x along
    the tangent (rotated by yaw_extra)."""
    pr = prims[i]
    c, t = pr.point_at(s), pr.tangent_at(s)
    q = _euler_q(roll, -math.asin(t[2]), math.atan2(t[1], t[0]) + yaw_extra)
    return c - _rot(q) @ T_BC, q


def test_never_a_fix_in_a_reducer_box_or_beyond_a_pipe_end(lab_with_box, measure_batch):
    """(Bends have their own cone–torus fix: tests/test_perception_bend.py.)"""
    prims, geom = lab_with_box
    params = sensor.structured_light_params(geometry=geom, sigma_px=0.5)
    kinds = [p.kind for p in prims]
    cases = []  # (name, prim, s, expected bit)
    for i, k in enumerate(kinds):
        if k in ("cone", "box"):
            for frac in (0.2, 0.5, 0.8):
                cases.append((f"{k}{i}@{frac}", i, frac * prims[i].length, sensor.NOT_STRAIGHT))
    # camera in main_1 just before the bend: the far ring (≈ 74 mm ahead) falls beyond s = L, past
    # even the tongue of light that stays on the torus (≈ 65 mm at the sides ⟂ the bend plane,
    # mauv.perception.landmarks) — 30–60 mm before the end that tongue still makes a reliable pose
    L0 = prims[0].length
    for ds in (0.004, 0.006, 0.008):
        cases.append((f"end-{ds}", 0, L0 - ds, pc.TOO_FEW_POINTS | pc.PARTIAL_ARC))
    p, q = zip(*[_camera_at(prims, i, s) for _, i, s, _ in cases])
    p, q = np.array(p), np.array(q)
    m = _run(measure_batch, params, p, q, p, q)
    assert not m["reliable"].any()
    for j, (name, _, _, bits) in enumerate(cases):
        assert m["reason"][j] & bits, (name, sensor.describe_reason(m["reason"][j]))
        if bits != sensor.NOT_STRAIGHT:
            assert not m["reason"][j] & sensor.NOT_STRAIGHT, name
    assert np.all(np.isfinite(m["fix"])) and np.all(m["fix"] == 0.0)

    # positive controls in the same world: a horizontal pipe, the vertical drop (roll unobservable
    # there, the offset is not), the 300 mm chamber — exact with σ = 0
    exact = sensor.structured_light_params(geometry=geom, sigma_px=0.0)
    ctrl = [(1, 2.0, 0.0), (3, 0.5, 0.0), (8, 0.3, 0.0)]
    p, q = zip(*[_camera_at(prims, i, s) for i, s, _ in ctrl])
    p, q = np.array(p), np.array(q)
    shift = np.array([[0.0, 0.0, 0.01], [0.008, -0.006, 0.0], [0.0, 0.0, 0.03]])  # ⟂ each axis
    p = p + shift
    m = _run(measure_batch, exact, p, q, p, q)
    assert m["reliable"].all(), [sensor.describe_reason(c) for c in m["reason"]]
    np.testing.assert_allclose(m["fix"], p, atol=2e-6)

    # the truth in a straight pipe 3 m away but the ESTIMATE in the bend: the cone–torus fit of
    # the cylinder's rings fails, and no straight matches: no fix either
    p_t, q_t = _camera_at(prims, 0, 3.0)
    p_e, q_e = _camera_at(prims, 9, 0.2)
    m = _run(measure_batch, exact, p_t[None], q_t[None], p_e[None], q_e[None])
    assert m["in_bend"][0] and not m["reliable"][0] and not m["along_valid"][0]
    assert m["bend_reason"][0] & (pc.HIGH_RESIDUAL | pc.NONPHYSICAL | pc.NOT_CONVERGED), \
        sensor.describe_reason(m["bend_reason"][0])
    assert m["reason"][0] == sensor.ESTIMATE_NOT_STRAIGHT
    # ... unless a straight parallel to the measured axis lies within MATCH_DISTANCE_M of the
    # estimate: 0.1 m into the bend, with the right heading, the estimate matches main_1 and the
    # radial fix is exact; 0.5 m off the network it does not. Its along component is the one-sided
    # bound of the light still all on main_1's wall (landmarks, step 6): the hull is at most where
    # the far ring (0.045 + r/tan 35° ahead of the body origin, centred) would first leave the
    # wall, on the bend's inner side √(2(R − r)τ + τ²) past the joint
    p_e = prims[0].end + np.array([0.1, 0.0, 0.0]) - _rot(q_t) @ T_BC
    far = p_e + np.array([0.0, 0.5, 0.0])
    m = _run(measure_batch, exact, np.stack([p_t, p_t]), np.stack([q_t, q_t]), np.stack([p_e, far]), np.stack([q_t, q_t]))
    assert m["reliable"][0] and m["primitive"][0] == 0
    np.testing.assert_allclose(m["fix"][0][1:], p_t[1:], atol=2e-6)
    r, R, tau = 0.08, 0.24, lm.DEFAULT_CONSISTENCY_M
    reach = 0.045 + r / math.tan(math.radians(35.0)) - math.sqrt(2 * (R - r) * tau + tau**2)
    bound = prims[0].origin + (prims[0].length - reach) * prims[0].e1
    assert m["along_bound"][0] > 0 and not m["along_valid"][0]
    np.testing.assert_allclose(m["fix"][0][0], bound[0], atol=5e-4)
    np.testing.assert_allclose(m["map_axis"][0], prims[0].e1, atol=1e-12)  # pointing ahead
    assert not m["reliable"][1] and m["reason"][1] == sensor.ESTIMATE_NOT_STRAIGHT


def test_light_into_a_tee_branch_is_dropped(lab_with_box, measure_batch):
    """Heading west in main_3 towards the tee, the far ring lands over the branch opening: exactly
    the ring points more than τ inside the branch's water (analytic: x > 6, distance to the branch
    axis < r − τ) are missing, the radial fix from the rest is still exact, and the opening's edge
    is a landmark: the along component is within its bracket of the truth."""
    prims, geom = lab_with_box
    params = sensor.structured_light_params(geometry=geom, sigma_px=0.0)
    rig = sensor.R1_PIPE_RIG
    p, q = zip(*[_camera_at(prims, 2, s, yaw_extra=math.pi) for s in (0.10, 0.12)])
    p, q = np.array(p), np.array(q)
    m = _run(measure_batch, params, p, q, p, q)
    assert m["reliable"].all()
    np.testing.assert_allclose(m["fix"][:, [0, 2]], p[:, [0, 2]], atol=2e-6)  # main_3 runs along y
    along = m["along_valid"]
    assert np.all(np.abs(m["fix"][:, 1] - p[:, 1]) <= np.where(along, math.sqrt(3.0) * m["along_std"] + 5e-6, 2e-6))
    for j in range(2):
        R = _rot(q[j])
        in_branch = 0
        for k in range(2):
            pts, ok = synthetic.ring_on_cylinder(p[j] + R @ rig.apex_b[k], R @ rig.axis_b[k], rig.half_angle[k],
                                                 np.array([6.0, 5.0, 1.0]), np.array([0.0, 1.0, 0.0]), 0.08,
                                                 params.n_pts)
            assert ok.all()
            d_branch = np.hypot(pts[:, 1] - 5.0, pts[:, 2] - 1.0)
            in_branch += int(np.sum((pts[:, 0] > 6.0) & (d_branch < 0.08 - params.consistency_m)))
        assert in_branch > 20
        assert m["points"][j] == 2 * params.n_pts - in_branch


# --- the block in the runner ---------------------------------------------------------------------


@dataclass(frozen=True)
class TruthSource(Block):
    """Trivial plant + estimator stand-in: the vehicle glides north at ``v`` with a fixed radial
    offset; the 'estimate' is the truth plus ``est_err`` with attitude ``q_est``."""

    def init(self, params, key):
        return ()

    def step(self, params, state, inputs, t):
        p = params["p0"] + params["v"] * t
        return (), {"position": p, "attitude": params["q"], "est_position": p + params["est_err"],
                    "est_attitude": params["q_est"], "est_velocity": params["q"][1:] * 0 + params["v"],
                    "est_velocity_std": jnp.full(3, 0.01), "est_attitude_std": jnp.full(3, 0.01)}


def test_block_in_the_runner_latency_counts_stamps_and_no_recompile(straight):
    block = sensor.StructuredLightFix("position")
    divisor = 33
    assert block.rate_hz == pytest.approx(1000.0 / divisor)
    system = System([TruthSource("truth"), block],
                    {"position.position": "truth.position", "position.attitude": "truth.attitude",
                     "position.estimate_position": "truth.est_position",
                     "position.estimate_attitude": "truth.est_attitude",
                     "position.estimate_velocity": "truth.est_velocity",
                     "position.estimate_velocity_std": "truth.est_velocity_std",
                     "position.estimate_attitude_std": "truth.est_attitude_std"}, 1e-3)
    q = _euler_q(0.5, 0.02, -0.03)
    src = {"p0": np.array([1.0, 0.007, 1.0 - 0.005]), "v": np.array([0.1, 0.0, 0.0]), "q": q,
           "est_err": np.array([0.05, 0.004, -0.003]), "q_est": q}
    sl = sensor.structured_light_params(geometry=straight, sigma_px=0.5)
    duration, n_ticks = 2.0, 2000
    res = runner.simulate(system, {"truth": src, "position": sl}, duration, jax.random.key(3))
    sig = res.signals
    ticks = np.arange(n_ticks)
    frame = ticks // divisor  # frames are measured at ticks 0, 33, 66, ...
    # one frame of latency: at tick k the output is the fix measured at the previous frame
    expected_count = np.maximum(frame, 0).astype(float)
    np.testing.assert_array_equal(sig["position.count"], expected_count)
    delivered = expected_count > 0
    stamp = (frame - 1) * divisor * 1e-3
    np.testing.assert_allclose(sig["position.stamp"][delivered], stamp[delivered], atol=1e-12)
    assert np.all(sig["position.reason"][~delivered] == sensor.NO_FRAME)
    assert np.all(sig["position.reliable"][delivered] == 1.0)
    np.testing.assert_array_equal(sig["position.attitude"], 0.0)
    np.testing.assert_allclose(sig["position.map_axis"][delivered], np.tile([1.0, 0.0, 0.0], (delivered.sum(), 1)),
                               atol=1e-15)  # the straight world's axis runs north
    # along the axis: the estimate at the measurement time; radially: the truth (σ = 0.5 px)
    fix = sig["position.position"][delivered]
    t_meas = stamp[delivered]
    np.testing.assert_allclose(fix[:, 0], 1.0 + 0.1 * t_meas + 0.05, atol=1e-12)
    radial = fix[:, 1:] - np.array([0.007, 1.0 - 0.005])
    assert float(np.sqrt(np.mean(np.sum(radial**2, 1)))) < 0.6e-3
    assert np.all(sig["position.points"][delivered] == 2 * sl.n_pts)

    # out of the water (camera sees nothing) and non-finite estimates: no fix, nothing non-finite,
    # and the same compiled scan (params are leaves: no recompilation)
    away = {**src, "p0": np.array([1.0, 0.5, 1.0])}
    res2 = runner.simulate(system, {"truth": away, "position": sl}, duration, jax.random.key(4))
    nan_est = {**src, "q_est": np.full(4, np.nan)}
    res3 = runner.simulate(system, {"truth": nan_est, "position": sensor.structured_light_params(
        geometry=straight, sigma_px=1.0, dropout_probability=0.1)}, duration, jax.random.key(5))
    for r, bit in ((res2, sensor.OUT_OF_WATER), (res3, sensor.BAD_INPUT)):
        assert np.all(r.signals["position.count"] == 0.0)
        assert np.all(r.signals["position.position"] == 0.0)
        reason = r.signals["position.reason"].astype(int)
        assert np.all(reason[divisor:] & bit)
        for leaf in jax.tree.leaves(r.final_states["position"]):
            if not jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
                assert np.all(np.isfinite(np.asarray(leaf, float)))
    assert runner._compiled(system, n_ticks, 1, None, None)._cache_size() == 1


def test_dropout_rate_and_held_outputs(straight):
    """Dropped frames (Bernoulli p) do not count and the outputs hold; the delivered fraction is
    1 − p within a binomial 4σ band."""
    block = sensor.StructuredLightFix("position", latency_steps=0)
    params = sensor.structured_light_params(geometry=straight, sigma_px=0.5, dropout_probability=0.3)
    n = 64
    p = jnp.array([2.0, 0.005, 1.0])
    q = jnp.asarray(_euler_q(0.2, 0.0, 0.0))
    inputs = {"position": p, "attitude": q, "estimate_position": p, "estimate_attitude": q,
              "estimate_velocity": jnp.zeros(3), "estimate_velocity_std": jnp.zeros(3),
              "estimate_attitude_std": jnp.full(3, 0.01)}

    def frame(state, k):
        state, out = block.step(params, state, inputs, k * block.dt)
        return state, (out["count"], out["position"], out["reason"])

    _, (count, pos, reason) = jax.jit(lambda s: jax.lax.scan(frame, s, jnp.arange(n)))(block.init(params, jax.random.key(7)))
    count, pos, reason = np.asarray(count), np.asarray(pos), np.asarray(reason).astype(int)
    new = np.diff(np.concatenate([[0.0], count])) > 0
    assert np.all(new == (reason == 0))
    assert np.all((reason[~new] & sensor.DROPPED) > 0)
    frac = new.mean()
    assert abs(frac - 0.7) < 4 * math.sqrt(0.7 * 0.3 / n)
    held = ~new & (count > 0)
    prev = np.maximum.accumulate(np.where(new, np.arange(n), -1))
    np.testing.assert_array_equal(pos[held], pos[prev[held]])



def test_sight_inset_is_the_far_rings_reach_less_the_end_domes_light():
    """Against the closed form for the shipped rig (cones along body x, apexes on the axis, at
    body x = 0.030 and 0.045 m, half-angles 50° and 35°): a centred hull's far ring lights the wall
    x = 0.045 + r/tan 35° ahead of its body origin, and the world's end dome keeps that light on
    the wall (within τ) until √(2rτ + τ²) past the node; the lab's base (r = 80 mm) and its
    chamber's target end (150 mm), plus the clearance asked for (either sign). And against the
    image synthesis (the true world's wall, not the map's bisection): a centred, aligned hull 1 mm
    inside that point at the base still lights every generator, 1 mm past it some are lost. A node
    that is not an open end is refused by name."""
    from mauv.mission.runner import PERCEPTION_RIG
    from mauv.perception.landmarks import DEFAULT_CONSISTENCY_M as tau
    from mauv.perception.rig import load_rig

    rig = load_rig(PERCEPTION_RIG)
    lab = load_world("lab")
    assert np.allclose(rig.apex_b[:, 1:], 0.0) and np.allclose(rig.axis_b, [1.0, 0.0, 0.0])
    for node, r in (("base", 0.08), ("target", 0.15)):
        for clearance in (0.02, -0.01):
            expected = 0.045 + r / math.tan(math.radians(35.0)) - math.sqrt(2 * r * tau + tau**2) + clearance
            assert sensor.sight_inset(rig, lab, node, clearance) == pytest.approx(expected, abs=2e-5), node
    # the synthesis (the true world's wall within τ, not the map's bisection) agrees
    params = sensor.structured_light_params(rig, lab.geometry, sigma_px=0.0)
    q = jnp.asarray(quat.from_euler(0.0, 0.0, math.pi))  # nose towards the base (−n)

    def lit(inset):
        p = jnp.asarray(lab.node_position("base") + np.array([inset, 0.0, 0.0]))
        return int(np.sum(np.asarray(sensor.synthesise_rings(params, p, q, jax.random.key(0))[2])))

    edge = sensor.sight_inset(rig, lab, "base", 0.0)
    assert lit(edge + 1e-3) == lit(0.3) > lit(edge - 1e-3)
    with pytest.raises(ValueError, match="'tee' is not an open end"):
        sensor.sight_inset(rig, lab, "tee", 0.02)
