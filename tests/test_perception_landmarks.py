"""Along-pipe landmarks (perception/landmarks.py and their use in perception/sensor.py) against
independent truth.

Oracles: closed-form distances of the world's primitives (where the light on a straight's cylinder
leaves the wall by τ past a bend's joint — inner, outer and out-of-plane sides of the torus —, a
dome, an expander cone and a tee's branch opening), the known arc length of a camera placed on a
straight of the shipped worlds (exact synthetic frames), the uniform-bracket bound |error| ≤ w/2,
and the statistics of the error over pixel-noise draws against the predicted σ.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import mauv  # noqa: F401  (float64)
from mauv.core import quaternion as quat
from mauv.perception import landmarks as lm
from mauv.perception import pose_pipe, sensor
from mauv.world.network import load_world

T_BC = np.array([0.085, 0.0, 0.0])
TAU = lm.DEFAULT_CONSISTENCY_M


@pytest.fixture(scope="module")
def lab():
    return load_world("lab")


@pytest.fixture(scope="module")
def straight():
    return load_world("straight")


def _prim(net, name):
    i = next(k for k, p in enumerate(net.primitives) if (p.pipe or p.node) == name)
    return i, net.primitives[i]


# --- the map: where light leaves the cylinder ------------------------------------------------------


def test_departure_matches_the_closed_form_distances_of_each_transition(lab, straight):
    """f* (the forward distance past a straight's end where its cylinder's light is more than τ
    off the wall) against exact geometry, for the lab's first bend (R = 240 mm, r = 80 mm: inner
    side √(2(R−r)τ + τ²), outer √(2(R+r)τ + τ²), out of the bend plane √((R+w)² − R²) with
    w = √(2rτ + τ²)), the straight world's end dome (√(2rτ + τ²)), the expander cone into the lab's
    chamber (τ√(1+k²)/k, k = 0.2) and the tee's branch opening (the generator facing the branch
    leaves the wall r − τ BEFORE the node). The tolerance is the bisection's resolution."""
    r, R = 0.08, 0.24
    i, pr = _prim(lab, "main_1")
    bend = lab.primitives[_prim(lab, "elbow_n_e")[0]]
    inward = -bend.e1  # from the arc's start towards the bend centre
    out_of_plane = bend.e3
    radial = jnp.asarray(np.stack([inward * r, -inward * r, out_of_plane * r, -out_of_plane * r]))
    f = lm.departure(lab.geometry, jnp.asarray(pr.origin), jnp.asarray(pr.e1), pr.length, 1.0, radial, TAU)
    w = math.sqrt(2 * r * TAU + TAU**2)
    expected = [math.sqrt(2 * (R - r) * TAU + TAU**2), math.sqrt(2 * (R + r) * TAU + TAU**2),
                math.sqrt((R + w) ** 2 - R**2), math.sqrt((R + w) ** 2 - R**2)]
    np.testing.assert_allclose(np.asarray(f), expected, atol=2e-5)
    assert expected[2] > 3 * expected[1]  # the bend's light is lost as a tongue, not at a plane

    # the dome of the straight world, at both ends (sgn = ±1) and any azimuth
    _, sp = _prim(straight, "test_pipe")
    phi = np.linspace(0, 2 * np.pi, 7)[:-1]
    rad = jnp.asarray(r * (np.cos(phi)[:, None] * sp.e2 + np.sin(phi)[:, None] * sp.e3))
    for s_end, sgn in ((sp.length, 1.0), (0.0, -1.0)):
        f = lm.departure(straight.geometry, jnp.asarray(sp.origin), jnp.asarray(sp.e1), s_end, sgn, rad, TAU)
        np.testing.assert_allclose(np.asarray(f), math.sqrt(2 * r * TAU + TAU**2), atol=2e-5)

    # the expander cone 160 → 300 mm (0.35 m long) at the end of main_5
    _, p5 = _prim(lab, "main_5")
    k = (0.15 - 0.08) / 0.35
    rad = jnp.asarray(r * (np.cos(phi)[:, None] * p5.e2 + np.sin(phi)[:, None] * p5.e3))
    f = lm.departure(lab.geometry, jnp.asarray(p5.origin), jnp.asarray(p5.e1), p5.length, 1.0, rad, TAU)
    np.testing.assert_allclose(np.asarray(f), TAU * math.sqrt(1 + k * k) / k, atol=2e-5)

    # the tee: main_2 ends at the node; the branch leaves north (+x)
    _, p2 = _prim(lab, "main_2")
    rad = jnp.asarray(np.array([[r, 0.0, 0.0], [-r, 0.0, 0.0]]))  # facing the branch / the far side
    f = lm.departure(lab.geometry, jnp.asarray(p2.origin), jnp.asarray(p2.e1), p2.length, 1.0, rad, TAU)
    np.testing.assert_allclose(float(f[0]), -(r - TAU), atol=2e-5)
    assert float(f[1]) == lm.WINDOW_AFTER_M  # the far side stays on main_3's wall: never lost


# --- exact synthetic frames ------------------------------------------------------------------------


@jax.jit
def _scan_measure(params, p, q, p_est, v_body, t, keys):
    """sensor.measure over a sequence of frames with the landmark memory chained (one compile per
    world geometry)."""
    axis0 = sensor.StructuredLightFix("position")._nominal_axis(params)

    def step(mem, x):
        p_k, pe_k, t_k, key = x
        out = sensor.measure(params, p_k, q, pe_k, q, axis0, key, jnp.asarray(True), mem, v_body, jnp.full(3, 0.01), t_k)
        return out["memory"], {k_: v for k_, v in out.items() if k_ != "memory"}

    return jax.lax.scan(step, sensor.fresh_memory(params), (p, p_est, t, keys))[1]


def _pose(pr, direction, tilt=(1.0, -1.2)):
    e1 = pr.e1 * direction
    q = np.asarray(quat.from_euler(0.4, -math.asin(e1[2]) + math.radians(tilt[0]),
                                   math.atan2(e1[1], e1[0]) + math.radians(tilt[1])))
    return e1, q, Rotation.from_quat(np.roll(q, -1)).as_matrix()


def _frames(net, name, direction, speed, s0, n, sigma_px=0.0, est_shift=-0.3, seed=1, offset=0.004):
    """n frames 33 ms apart of a camera moving along straight ``name`` (direction ±1 along its
    e₁) with a small offset and tilt; the estimate is the truth shifted by ``est_shift`` m along
    the pipe (same straight). Returns (true body arc length (n,), outputs)."""
    _, pr = _prim(net, name)
    params = sensor.structured_light_params(geometry=net.geometry, sigma_px=sigma_px)
    e1, q, R = _pose(pr, direction)
    perp = np.cross(e1, [0.3, 0.5, 0.8])
    perp /= np.linalg.norm(perp)
    t = np.arange(n) * 0.033
    c = pr.origin + (s0 + direction * speed * t)[:, None] * pr.e1 + offset * perp
    p = c - R @ T_BC
    out = _scan_measure(params, jnp.asarray(p), jnp.asarray(q), jnp.asarray(p + est_shift * e1),
                        jnp.asarray(R.T @ (speed * e1)), jnp.asarray(t), jax.random.split(jax.random.key(seed), n))
    return (p - pr.origin) @ pr.e1, {k: np.asarray(v) for k, v in out.items()}


@pytest.mark.parametrize("world, name, direction, speed, s0, n, min_fixes, kind", [
    ("lab", "main_1", 1, 0.05, 5.60, 96, 20, "bend, slow approach"),
    ("lab", "main_1", 1, 0.3, 5.50, 32, 4, "bend at cruise"),
    ("straight", "test_pipe", 1, 0.3, 4.75, 32, 2, "end dome at cruise"),
    ("lab", "main_5", -1, 0.2, 0.30, 40, 3, "bend behind, travelling towards s = 0"),
    ("lab", "main_5", 1, 0.2, 3.60, 30, 2, "expander cone"),
])
def test_noise_free_frames_put_the_camera_inside_its_bracket(lab, straight, world, name, direction, speed, s0, n,
                                                             min_fixes, kind):
    """Noise-free frames of a camera approaching each kind of end: every along-pipe fix is within
    half its bracket of the known arc length (|error| ≤ √3 σ, the uniform error's bound, plus the
    bisection's resolution), several frames measure (the bend's tongue spreads the loss over
    ≈ 65 mm of travel, the dome's and the cone's over a few mm: at speed only one or two frames
    fall in it), and the fix does not depend on where along
    the straight the estimate is (0.3 m and 0.1 m behind the truth give the same values)."""
    net = lab if world == "lab" else straight
    s_true, out = _frames(net, name, direction, speed, s0, n)
    ok = out["along_valid"]
    assert ok.sum() >= min_fixes, (kind, ok.sum())
    err = out["along_s"][ok] - s_true[ok]
    assert np.all(np.abs(err) <= math.sqrt(3.0) * out["along_std"][ok] + 5e-6), (kind, err, out["along_std"][ok])
    assert np.median(np.abs(err)) < 5e-4
    # frames without a measurement say why, never silently
    assert np.all(out["along_reason"][~ok] != 0)
    _, other = _frames(net, name, direction, speed, s0, n, est_shift=-0.1)
    np.testing.assert_array_equal(other["along_valid"], ok)
    np.testing.assert_allclose(other["along_s"], out["along_s"], atol=1e-12)


def test_error_statistics_over_pixel_noise_match_the_predicted_sigma(lab):
    """σ = 0.5 px on every ridge point, the slow approach to the lab's first bend, four noise seeds
    and random phases of the camera against the azimuth sampling: the normalised errors
    z = (s_meas − s_true)/σ_pred have an RMS within [0.5, 1.2] (1 for an honest σ; measured 0.79
    over 6 seeds, 1.01 without pixel noise, where the error is the uniform bracket error alone),
    99 % of |z| ≤ 3, no bias beyond 3 standard errors (measured mean z 0.01); and the fitted
    cylinder predicts the generators' levels ≈ 6× better than the triangulated points' own axial
    coordinates (the docstring's reason to use it)."""
    z, n = [], 0
    phase = np.random.default_rng(0).uniform(0.0, 0.01, 4)  # the camera's phase against the sampling
    for seed in range(4):
        s_true, out = _frames(lab, "main_1", 1, 0.05, 5.60 + phase[seed], 96, sigma_px=0.5, seed=seed)
        ok = out["along_valid"]
        n += int(ok.sum())
        z.append((out["along_s"][ok] - s_true[ok]) / out["along_std"][ok])
    z = np.concatenate(z)
    assert n >= 60
    rms = float(np.sqrt(np.mean(z**2)))
    assert 0.5 <= rms <= 1.2, rms
    assert np.mean(np.abs(z) <= 3.0) >= 0.99
    assert abs(np.mean(z)) <= 3.0 * np.std(z) / math.sqrt(len(z)) + 0.1

    # levels: fitted cylinder vs triangulated points, same noisy frame (camera 0.5 m before the end)
    _, pr = _prim(lab, "main_1")
    params = sensor.structured_light_params(geometry=lab.geometry, sigma_px=0.5)
    e1, q, R = _pose(pr, 1)
    p = pr.origin + 5.0 * pr.e1 - R @ T_BC + 0.004 * np.array([0.0, 0.6, 0.8])
    exact_b, ring, mask, _, r0 = sensor.ring_points(params.camera, params.apex_c, params.axis_c, params.half_angle,
                                                    params.geometry, params.n_pts, jnp.asarray(p), jnp.asarray(q))
    pts_true, _ = pose_pipe.triangulate_cone(exact_b, params.apex_c[ring], params.axis_c[ring], params.half_angle[ring])
    R_bc = np.asarray(params.camera.R_bc)
    a_true = jnp.asarray(R_bc.T @ R.T @ pr.e1)  # the pipe axis in the camera frame
    c = p + R @ T_BC
    foot_true = jnp.asarray(R_bc.T @ R.T @ (pr.origin + ((c - pr.origin) @ pr.e1) * pr.e1 - c))
    level_true, _, _ = lm.ring_geometry(params.camera, params.apex_c, params.axis_c, params.half_angle, a_true,
                                        foot_true, r0, params.n_pts)
    tri_err, fit_err = [], []
    for seed in range(8):
        b, ring, mask, _, r0 = sensor.synthesise_rings(params, jnp.asarray(p), jnp.asarray(q), jax.random.key(seed))
        pose = pose_pipe.pipe_pose(b, ring, mask, params.apex_c, params.axis_c, params.half_angle, r0)
        pts, _ = pose_pipe.triangulate_cone(b, params.apex_c[ring], params.axis_c[ring], params.half_angle[ring])
        tri_err.append(np.asarray((pts - pts_true) @ a_true)[np.asarray(mask)])
        level, _, _ = lm.ring_geometry(params.camera, params.apex_c, params.axis_c, params.half_angle, pose.axis,
                                       pose.centre, r0, params.n_pts)
        fit_err.append(np.asarray(level - level_true).reshape(-1))
    tri, fit = np.std(np.concatenate(tri_err)), np.std(np.concatenate(fit_err))
    assert tri > 4 * fit, (tri, fit)  # measured 1.18 mm and 0.21 mm
    assert fit < 3e-4


def test_a_tee_opening_measures_on_its_near_half_and_is_flagged_beyond(lab):
    """Through the lab's tee (main_2 eastwards, the branch opens north): while the far ring enters
    the branch opening, the map predicts which generators are lost (the opening's edge) and the
    position is measured within its bracket; once a ring reaches the far half of the opening its
    light comes back where the map says it is lost — flagged (NOT_A_CUT), never a fix."""
    _, p2 = _prim(lab, "main_2")
    s_true, out = _frames(lab, "main_2", 1, 0.05, p2.length - 0.2, 120, est_shift=-0.2)
    ok = out["along_valid"]
    assert ok.sum() >= 5
    err = out["along_s"][ok] - s_true[ok]
    assert np.all(np.abs(err) <= math.sqrt(3.0) * out["along_std"][ok] + 5e-6)
    flagged = (out["along_reason"] & lm.NOT_A_CUT) > 0
    assert flagged.sum() >= 10
    s_cam = s_true + T_BC[0]
    assert not np.any(ok & (s_cam > p2.length))  # past the node the near ring is in the far half


def test_occupancy_reads_a_misbinned_point_as_seen_and_real_losses_as_lost():
    """One ring's exact points on a cylinder (synthetic.ring_on_cylinder, the camera centred in a
    160 mm pipe): every generator occupied. A point displaced 0.6 of the spacing in azimuth (it
    bins into its neighbour's slot: 21 mrad is half the spacing, the noise reaches ≈ 20 mrad) is
    not a lost generator; a missing point, or three in a row, are."""
    from mauv.perception import synthetic

    rig = sensor.R1_PIPE_RIG
    cam = rig.camera
    R_bc, t_bc = np.asarray(cam.R_bc), np.asarray(cam.t_bc)
    apex_c = (np.asarray(rig.apex_b) - t_bc) @ R_bc
    axis_c = np.asarray(rig.axis_b) @ R_bc
    beta = np.asarray(rig.half_angle)
    n = 150
    pipe_c = R_bc.T @ np.array([1.0, 0.0, 0.0])
    centre_c = R_bc.T @ (-t_bc)
    pts, ok = synthetic.ring_on_cylinder(apex_c[0], axis_c[0], beta[0], centre_c, pipe_c, 0.08, n)
    shifted, _ = synthetic.ring_on_cylinder(apex_c[0], axis_c[0], beta[0], centre_c, pipe_c, 0.08, n,
                                            phi0=0.6 * 2.0 * np.pi / n)
    assert ok.all()
    ring = np.zeros(n, np.int32)

    def occ(points, mask):
        b = points / np.linalg.norm(points, axis=1, keepdims=True)
        return np.asarray(lm.occupancy(b, ring, mask, apex_c[:1], axis_c[:1], beta[:1], n))[0]

    full = np.ones(n, bool)
    assert occ(pts, full).all()
    moved = pts.copy()
    moved[40] = shifted[40]  # bins into slot 41
    assert occ(moved, full).all()
    one_missing = full.copy()
    one_missing[40] = False
    assert np.flatnonzero(~occ(pts, one_missing)).tolist() == [40]
    three = full.copy()
    three[[40, 41, 42]] = False
    # at the edge of a real loss a misbinned point is indistinguishable from its neighbour's: the
    # edge moves by one generator (41, 42 lost, 40's point in 41's slot: 40 and 42 read as lost)
    assert np.flatnonzero(~occ(moved, three | (np.arange(n) == 40))).tolist() == [40, 42]
    assert np.flatnonzero(~occ(pts, three)).tolist() == [40, 41, 42]


def test_a_landmark_far_from_the_estimate_is_not_used(lab):
    """The slow approach to the lab's first bend with the estimate 1.5 m behind the truth: the light
    is lost exactly as before, but a position more than MAX_OFFSET_M (1 m) from the estimate is not
    delivered (FAR_FROM_ESTIMATE) — the feature that took the light need not be the map end it was
    matched to (a tee's branch opening matched to the next straight's far end jumped the estimate
    4.7 m in a lab mission). With the estimate 0.9 m behind, the fixes come through."""
    _, out = _frames(lab, "main_1", 1, 0.05, 5.60, 96, est_shift=-1.5)
    assert not out["along_valid"].any()
    assert np.sum(out["along_reason"] & lm.FAR_FROM_ESTIMATE) >= 20
    _, near = _frames(lab, "main_1", 1, 0.05, 5.60, 96, est_shift=-0.9)
    assert near["along_valid"].sum() >= 20


def test_an_estimate_ahead_into_the_expander_cone_keeps_the_straights_bore(lab):
    """The slow approach (0.05 m/s, σ = 0.5 px) to main_5's end at the lab's expander cone (80 →
    150 mm over 0.35 m) with the estimate 0.25 / 0.35 m AHEAD of the truth: the estimated camera
    centre is then in the cone, nearer the chamber's straight than main_5's. Every fix is main_5's
    end, within its bracket of the true arc length, and the end is measured as often as with an
    estimate 0.15 m ahead. (Before, the rings were solved on the nearest straight's bore — the
    chamber's 150 mm: with the estimate 0.25 m ahead a frame matched the chamber's far end (a
    0.67 m false landmark in a lab perception mission), and from 0.3 m ahead the end was never
    measured.)"""
    i5, _ = _prim(lab, "main_5")
    counts = []
    for shift in (0.15, 0.25, 0.35):
        s_true, out = _frames(lab, "main_5", 1, 0.05, 3.55, 150, sigma_px=0.5, est_shift=shift)
        ok = out["along_valid"]
        assert np.all(out["primitive"][ok] == i5), shift
        err = out["along_s"][ok] - s_true[ok]
        assert np.all(np.abs(err) <= math.sqrt(3.0) * out["along_std"][ok] + 1e-3), (shift, err)
        counts.append(int(ok.sum()))
    assert counts[0] >= 5 and counts[1] == counts[0] and counts[2] == counts[0], counts


def test_an_estimate_past_the_tee_still_measures_the_branch_opening(lab):
    """The slow approach to the lab's tee (main_2 → main_3 on one axis, σ = 0.5 px) with the
    estimate 0.2 / 0.4 m AHEAD of the truth — past the node, in main_3, whose end ahead is 4.8 m
    away. The branch opening just ahead of the true camera is measured as the joint BEHIND main_3's
    start: as many fixes as with the estimate 0.2 m behind, each within its bracket of the truth (in
    NED along the pipe, whichever straight names it). Before, nothing was measured from 0.2 m ahead
    (the light lost into the branch was NOT_A_CUT for main_3's far end), and a perception mission
    dead-reckoned on through the tee (0.41 m ahead, its σ 2.5 → 4.3 m)."""
    _, p2 = _prim(lab, "main_2")
    counts = []
    for shift in (-0.2, 0.2, 0.4):
        s_true, out = _frames(lab, "main_2", 1, 0.05, p2.length - 0.2, 120, sigma_px=0.5, est_shift=shift)
        ok = out["along_valid"]
        p_true = p2.origin + s_true[:, None] * p2.e1  # the body origin on the axis (its offset is radial)
        err = (out["fix"][ok] - p_true[ok]) @ p2.e1
        assert np.all(np.abs(err) <= math.sqrt(3.0) * out["along_std"][ok] + 1e-3), (shift, err)
        counts.append(int(ok.sum()))
    assert counts[0] >= 5 and counts[1] == counts[0] and counts[2] == counts[0], counts


def test_an_estimate_past_the_light_still_seen_ahead_gets_a_one_sided_bound(lab):
    """The creep onto the lab's home end (main_1 towards its open end at s = 0, 0.03 m/s, σ = 0.5 px)
    with the estimate 0.1 / 0.3 m AHEAD of the truth, where the estimated rings would already have
    left the pipe: while all the light is still on the wall every frame delivers a one-sided bound
    (landmarks, step 6) — never a landmark (``along_valid`` 0), its ``map_axis`` pointing ahead —
    that the truth satisfies (a·p ≤ a·z within 3σ), and that is tight: in the last frame before the
    light is lost the truth is within 1 mm of it (the camera then stands where its far ring leaves
    the pipe). Once the light is lost the landmarks take over, the same frames as with the estimate
    at or behind the truth; an estimate at or behind the truth is never bounded."""
    _, pr = _prim(lab, "main_1")
    ahead = -pr.e1
    reference = None
    for shift in (0.1, 0.3, 0.0, -0.3):
        s_true, out = _frames(lab, "main_1", -1, 0.03, 0.15, 120, sigma_px=0.5, est_shift=shift)
        bound, landmark = out["along_bound"] > 0, out["along_valid"]
        first = int(np.argmax(landmark))
        assert landmark.sum() >= 5 and not np.any(bound & landmark)
        reference = landmark if reference is None else reference
        np.testing.assert_array_equal(landmark, reference)
        if shift <= 0.0:
            assert not bound.any(), shift
            continue
        assert bound[:first].all() and not bound[first:].any(), shift
        np.testing.assert_allclose(out["map_axis"][bound], np.broadcast_to(ahead, (bound.sum(), 3)), atol=1e-12)
        assert np.all(out["along_std"][bound] == 0.0)
        p_true = pr.origin + s_true[:, None] * pr.e1
        slack = (out["fix"][bound] - p_true[bound]) @ ahead  # ≥ 0: the truth behind its bound
        assert np.all(slack >= -3.0 * out["along_bound"][bound] - lm.CUT_TOL_M), (shift, slack.min())
        assert abs(slack[-1]) < 1e-3, slack[-1]
