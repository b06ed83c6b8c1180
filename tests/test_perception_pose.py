"""Pose from projected light cones (cone–plane closed form, channel pose, cone–cylinder pipe pose).

Independent truth: the implicit equations of the cone, plane and cylinder; exact synthetic geometry
(noise-free → pose to 1e-9); the 4×4 quadric pencil of Boutteau et al. (a different derivation of
the closed form); OpenCV's ellipse fit for the thesis' ellipse relations; automatic differentiation
for the hand-derived Jacobians; Monte-Carlo statistics against the predicted covariance; the
acceptance numbers of the perception issue on the contract's default rigs.
"""

from __future__ import annotations

import math

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mauv  # noqa: F401  (float64)
from mauv.perception import pose as P
from mauv.perception import pose_common as pc
from mauv.perception import pose_pipe, pose_plane, pose_study, rays, synthetic

RNG = np.random.default_rng(20240607)
PIPE = pose_study.r1_pipe_rig()
CHAN = pose_study.r1_channel_rig()
P_APEX, P_AXIS, P_BETA = PIPE.in_camera()
C_APEX, C_AXIS, C_BETA = CHAN.in_camera()
R_PIPE = 0.08
N_PLANE = 256
N_RING = (300, 300)
GRAVITY_C = PIPE.R_bc.T @ np.array([0.0, 0.0, 1.0])  # level vehicle: body z down

plane_jit = P.plane_pose_jit
pipe_jit = P.pipe_pose_jit
fit_jit = jax.jit(pose_plane.fit_viewing_cone)
pair_jit = jax.jit(pose_plane.solve_plane_pair)
coverage_jit = jax.jit(pc.arc_coverage_deg)
median_jit = jax.jit(pc.masked_median)
body_jit = jax.jit(P.pipe_pose_body)
choose_jit = jax.jit(P.choose_plane)


def channel(planes, ids, *args, **kw):
    """channel_pose, jitted, with the wall names turned into codes first."""
    return P.channel_pose_jit(planes, P.wall_id_code(list(ids)), *args, **kw)


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def angle_deg(a, b):
    return math.degrees(math.acos(float(np.clip(np.dot(unit(a), unit(b)), -1.0, 1.0))))


def random_rotation(rng, max_angle):
    ax = unit(rng.normal(size=3))
    th = max_angle * rng.uniform()
    K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def channel_wall(w, R_wb, d):
    """Camera-frame plane of wall w (projector w of the channel rig) for body attitude R_wb."""
    e = np.array([[0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]])[w]
    return CHAN.R_bc.T @ (R_wb.T @ e), d


def ring_bearings_plane(w, n_c, d, n=N_PLANE):
    pts, ok = synthetic.ring_on_plane(C_APEX[w], C_AXIS[w], C_BETA[w], n_c, d, n)
    return synthetic.bearings_from_points(np.where(ok[:, None], pts, 1.0)), ok


def pipe_bearings(axis_c, foot_c, counts=N_RING):
    bs, ms, rs = [], [], []
    for k, n in enumerate(counts):
        pts, ok = synthetic.ring_on_cylinder(P_APEX[k], P_AXIS[k], P_BETA[k], foot_c, axis_c, R_PIPE, n)
        bs.append(synthetic.bearings_from_points(np.where(ok[:, None], pts, 1.0)))
        ms.append(ok)
        rs.append(np.full(n, k))
    return np.concatenate(bs), np.concatenate(rs), np.concatenate(ms)


def pipe_in_camera(axis_b, offset_b):
    """Pipe axis and the foot of the perpendicular from the camera centre, camera frame, for a
    pipe whose axis passes at ``offset_b`` (body frame, ⟂ axis) from the body origin."""
    axis_c = PIPE.R_bc.T @ unit(axis_b)
    foot_c = PIPE.R_bc.T @ (-np.asarray(offset_b) - PIPE.t_bc)
    return axis_c, foot_c - (foot_c @ axis_c) * axis_c


# --- synthetic ground truth ----------------------------------------------------------------------


def test_ring_on_plane_lies_on_plane_and_cone():
    v, a, beta = np.array([0.01, -0.02, 0.005]), unit([0.2, -0.1, 1.0]), math.radians(25.0)
    n, s = unit([0.1, 0.3, 1.0]), 0.12
    pts, ok = synthetic.ring_on_plane(v, a, beta, n, s, 64)
    assert ok.all()
    np.testing.assert_allclose(pts @ n, s, atol=1e-14)
    w = pts - v
    np.testing.assert_allclose(w @ a, math.cos(beta) * np.linalg.norm(w, axis=1), atol=1e-14)
    assert np.all(w @ a > 0)
    # the k-th point is on the generator at azimuth 2πk/n
    gen = rays.cone_generators(v, a, beta, 2 * np.pi * np.arange(64) / 64)
    np.testing.assert_allclose(w / np.linalg.norm(w, axis=1)[:, None], gen, atol=1e-13)
    # a plane behind the apex is never lit: all invalid, NaN
    pts, ok = synthetic.ring_on_plane(v, a, beta, n, -0.5, 16)
    assert not ok.any() and np.isnan(pts).all()


def test_ring_on_cylinder_lies_on_wall_and_cone():
    axis_c, foot_c = pipe_in_camera([1.0, 0.05, -0.03], [0.0, 0.01, 0.006])
    for k in range(2):
        pts, ok = synthetic.ring_on_cylinder(P_APEX[k], P_AXIS[k], P_BETA[k], foot_c, axis_c, R_PIPE, 90)
        assert ok.all()
        w = pts - foot_c
        rho = np.linalg.norm(w - (w @ axis_c)[:, None] * axis_c, axis=1)
        np.testing.assert_allclose(rho, R_PIPE, atol=1e-14)
        wl = pts - P_APEX[k]
        np.testing.assert_allclose(wl @ P_AXIS[k], math.cos(P_BETA[k]) * np.linalg.norm(wl, axis=1), atol=1e-14)
    # centred in the pipe the rings hit the wall ~12 mm and ~74 mm ahead of the lens (contract)
    axis_c, foot_c = pipe_in_camera([1.0, 0, 0], [0, 0, 0])
    ahead = [
        float(np.mean(synthetic.ring_on_cylinder(P_APEX[k], P_AXIS[k], P_BETA[k], foot_c, axis_c, R_PIPE, 8)[0] @ axis_c))
        for k in range(2)
    ]
    assert ahead[0] == pytest.approx(0.030 + 0.08 / math.tan(math.radians(50)) - 0.085, abs=1e-12)
    assert ahead == pytest.approx([0.012, 0.074], abs=0.002)


def test_perturb_bearings_has_the_stated_angular_statistics():
    b = synthetic.bearings_from_points(RNG.normal(size=(20000, 3)))
    sigma = 0.003
    bn = np.asarray(synthetic.perturb_bearings(jax.random.key(1), jnp.asarray(b), sigma))
    np.testing.assert_allclose(np.linalg.norm(bn, axis=1), 1.0, atol=1e-14)
    ang = np.arccos(np.clip(np.sum(b * bn, 1), -1, 1))
    # θ²/σ² is χ² with 2 dof: mean 2, std of the mean 2/√N
    assert np.mean(ang**2) / sigma**2 == pytest.approx(2.0, abs=4 * 2 / math.sqrt(20000))


# --- cone–plane closed form ---------------------------------------------------------------------


def _random_plane_case(rng):
    """A projector, a plane it lights fully as an ellipse, camera at the origin (in or out of the
    light cone)."""
    while True:
        a = unit(rng.normal(size=3) * [0.4, 0.4, 1.0] + [0, 0, 1.5])
        beta = rng.uniform(math.radians(8), math.radians(40))
        v = rng.normal(size=3) * 0.03
        n = unit(a + rng.normal(size=3) * 0.3)
        d = n @ v + rng.uniform(0.04, 0.2)
        if n @ a > math.sin(beta) + 0.1 and d > 0.02:
            pts, ok = synthetic.ring_on_plane(v, a, beta, n, d, 120)
            c = (v @ a) ** 2 - math.cos(beta) ** 2 * (v @ v)
            if ok.all() and abs(c) > 1e-5 * (v @ v):
                return v, a, beta, n, d, synthetic.bearings_from_points(pts)


@pytest.mark.parametrize("seed", range(6))
def test_closed_form_returns_the_true_plane_and_the_spurious_one(seed):
    rng = np.random.default_rng(seed)
    v, a, beta, n, d, b = _random_plane_case(rng)
    fit = fit_jit(jnp.asarray(b), jnp.ones(len(b), bool))
    np.testing.assert_allclose(np.asarray(pose_plane.conic_sampson(fit.conic, b)), 0.0, atol=1e-12)
    normals, dists, rank1, degenerate = pair_jit(fit.conic, v, a, beta)
    normals, dists = np.asarray(normals), np.asarray(dists)
    assert not degenerate and rank1 < 1e-9
    i = int(np.argmin([angle_deg(m, n) for m in normals]))
    np.testing.assert_allclose(normals[i], n, atol=1e-9)
    assert dists[i] == pytest.approx(d, abs=1e-10)
    j = 1 - i
    assert angle_deg(normals[j], n) > 1.0 or abs(dists[j] - d) > 1e-3  # it differs
    # (D4): p₊ + p₋ = 2u/c
    M = np.outer(a, a) - math.cos(beta) ** 2 * np.eye(3)
    u, c = M @ v, v @ M @ v
    p = normals / dists[:, None]
    np.testing.assert_allclose(p[0] + p[1], 2 * u / c, rtol=1e-8, atol=1e-8 * np.linalg.norm(u / c))
    # the spurious plane explains the same image: every bearing's ray meets it on the (double) cone
    y = (dists[j] / (b @ normals[j]))[:, None] * b
    w = y - v
    F = (w @ a) ** 2 - math.cos(beta) ** 2 * np.sum(w * w, 1)
    np.testing.assert_allclose(F / np.sum(w * w, 1), 0.0, atol=1e-9)
    # Boutteau et al.'s 4×4 pencil: L₄ − diag(K, 0) is the rank-2 plane pair {π₊, π₋}
    K = M - np.outer(u, p[i]) - np.outer(p[i], u) + c * np.outer(p[i], p[i])
    L4 = np.block([[M, -u[:, None]], [-u[None, :], np.array([[c]])]])
    pair = L4 - np.block([[K, np.zeros((3, 1))], [np.zeros((1, 3)), np.zeros((1, 1))]])
    sv = np.linalg.svd(pair, compute_uv=False)
    assert sv[2] < 1e-10 * sv[0]
    for q in p:
        # points spanning each plane q·x = 1 lie on the quadric pair
        e1, e2 = rays.perpendicular_basis(unit(q))
        for s1, s2 in [(0, 0), (0.1, 0), (0, 0.1), (0.07, -0.05)]:
            x = q / (q @ q) + s1 * e1 + s2 * e2
            xh = np.append(x, 1.0)
            assert abs(xh @ pair @ xh) < 1e-9 * np.linalg.norm(pair) * (xh @ xh)


def test_thesis_ellipse_relations_against_opencv():
    """Errata: eq. 8.11 and 8.13 against OpenCV's ellipse fit of an exact cone section."""
    beta, theta, D = math.radians(20.0), math.radians(25.0), 0.1
    # apex at the origin, cone axis z, plane normal tilted by θ in the xz-plane, distance D
    n = np.array([math.sin(theta), 0.0, math.cos(theta)])
    pts, ok = synthetic.ring_on_plane(np.zeros(3), np.array([0.0, 0.0, 1.0]), beta, n, D, 2000)
    ex = unit(np.cross([0.0, 1.0, 0.0], n))
    ey = np.cross(n, ex)
    xy = np.stack([pts @ ex, pts @ ey], 1) * 1e4  # 0.1 mm units for OpenCV's float32
    (_, _), (w, h), _ = cv2.fitEllipseDirect(xy.astype(np.float32))
    a_cv, b_cv = max(w, h) / 2e4, min(w, h) / 2e4
    q = math.cos(theta) ** 2 - math.sin(beta) ** 2
    a_th = D * math.sin(beta) * math.cos(beta) / q
    b_th = D * math.sin(beta) / math.sqrt(q)
    assert a_cv == pytest.approx(a_th, rel=2e-4) and b_cv == pytest.approx(b_th, rel=2e-4)
    # correct form of 8.11: b² = sin²β |VP₀| |VP₁| (apex distances to the major-axis vertices)
    t0, t1 = D / math.cos(beta - theta), D / math.cos(beta + theta)
    assert b_th**2 == pytest.approx(math.sin(beta) ** 2 * t0 * t1, rel=1e-12)
    # exact 8.13: a/b = cos β / √(cos²θ − sin²β)
    assert a_th / b_th == pytest.approx(math.cos(beta) / math.sqrt(q), rel=1e-12)
    # the printed 8.11, b² = tan(α/2) ‖T‖² (α = 2β, T the apex → ellipse centre), is far off;
    # even untilted it needs tan², not tan
    P0, P1 = pts[np.argmax(pts @ ex)], pts[np.argmin(pts @ ex)]
    T = np.linalg.norm(0.5 * (P0 + P1))
    assert abs(math.tan(beta) * T**2 - b_th**2) > 0.5 * b_th**2


def test_thesis_eq_8_8_has_the_conics_swapped():
    """A ∝ G⁻ᵀ E G⁻¹ (G = [x_E y_E T_E]) is the image conic; the printed GᵀEG = λA is not."""
    v, a, beta, n, d, b = _random_plane_case(np.random.default_rng(3))
    pts, _ = synthetic.ring_on_plane(v, a, beta, n, d, 400)
    ctr = pts.mean(0)  # not the centre; use the exact 2-D ellipse of the points instead
    ex = unit(np.cross(n, np.cross(a, n)))
    ey = np.cross(n, ex)
    xy = np.stack([(pts - ctr) @ ex, (pts - ctr) @ ey], 1)
    # exact ellipse (principal axes) from the algebraic conic through the in-plane points
    Dm = np.stack([xy[:, 0] ** 2, xy[:, 0] * xy[:, 1], xy[:, 1] ** 2, xy[:, 0], xy[:, 1], np.ones(len(xy))], 1)
    A_, B_, C_, D_, E_, F_ = np.linalg.svd(Dm)[2][-1]
    C2 = np.array([[A_, B_ / 2, D_ / 2], [B_ / 2, C_, E_ / 2], [D_ / 2, E_ / 2, F_]])
    centre2 = np.linalg.solve(C2[:2, :2], -C2[:2, 2])
    evals, evecs = np.linalg.eigh(C2[:2, :2])
    k = -(centre2 @ C2[:2, :2] @ centre2 + 2 * C2[:2, 2] @ centre2 + C2[2, 2])
    semi = np.sqrt(k / evals)
    xE = evecs[0, 0] * ex + evecs[1, 0] * ey
    yE = np.cross(n, xE)
    TE = ctr + centre2[0] * ex + centre2[1] * ey
    G = np.stack([xE, yE, TE], 1)
    E = np.diag([1 / semi[0] ** 2, 1 / semi[1] ** 2, -1.0])
    Ginv = np.linalg.inv(G)
    A_right = Ginv.T @ E @ Ginv
    bb = synthetic.bearings_from_points(pts)
    f_right = np.einsum("ni,ij,nj->n", bb, A_right, bb) / np.linalg.norm(A_right)
    A_thesis = G.T @ E @ G
    f_thesis = np.einsum("ni,ij,nj->n", bb, A_thesis, bb) / np.linalg.norm(A_thesis)
    assert np.max(np.abs(f_right)) < 1e-9
    assert np.max(np.abs(f_thesis)) > 1e-3


def test_plane_pose_noise_free_is_exact_on_every_channel_wall():
    R_wb = random_rotation(np.random.default_rng(7), math.radians(20))
    for w in range(4):
        for d in (0.05, 0.15):
            n_c, _ = channel_wall(w, R_wb, d)
            b, ok = ring_bearings_plane(w, n_c, d)
            kind = P.WALL_VERTICAL if w < 2 else P.WALL_HORIZONTAL
            g_c = CHAN.R_bc.T @ (R_wb.T @ np.array([0, 0, 1.0]))
            res = plane_jit(jnp.asarray(b), ok, C_APEX[w], C_AXIS[w], C_BETA[w], g_c, kind)
            assert bool(res.reliable), P.describe_reason(int(res.reason))
            np.testing.assert_allclose(np.asarray(res.normal), n_c, atol=1e-9)
            assert float(res.distance) == pytest.approx(d, abs=1e-11)
            assert float(res.coverage_deg) >= 358.0  # 0.5° bins, 256 points
            assert float(res.residual_rms_rad) < 1e-12


def test_choose_plane_uses_gravity_and_flags_ambiguity():
    g = np.array([0.0, 1.0, 0.0])
    vert = unit([1.0, 0.0, 0.3])  # ⟂ g
    tilt = unit([0.0, 0.8, 0.6])  # 53° from g
    sols = pose_plane.PlaneSolutions(
        normal=jnp.asarray([tilt, vert]), distance=jnp.asarray([0.02, 0.1]),
        physical=jnp.asarray([True, True]), front_fraction=jnp.ones(2), rank1_ratio=jnp.asarray(0.0),
        conic=None,
    )
    c = choose_jit(sols, g, P.wall_kind_code("vertical"))
    assert int(c.index) == 1 and bool(c.valid) and not bool(c.ambiguous)
    c = choose_jit(sols, g, P.wall_kind_code("horizontal"))  # neither is near ∥ g: the closer one but invalid
    assert int(c.index) == 0 and not bool(c.valid)
    floor = unit([0.05, 1.0, 0.0])
    sols2 = pose_plane.PlaneSolutions(
        normal=jnp.asarray([vert, floor]), distance=jnp.asarray([0.1, 0.1]),
        physical=jnp.asarray([True, True]), front_fraction=jnp.ones(2), rank1_ratio=jnp.asarray(0.0),
        conic=None,
    )
    assert int(choose_jit(sols2, g, P.WALL_HORIZONTAL).index) == 1
    assert bool(choose_jit(sols2, g, P.WALL_UNKNOWN).ambiguous)
    # a non-physical solution is never chosen over a physical one
    sols3 = pose_plane.PlaneSolutions(
        normal=jnp.asarray([vert, tilt]), distance=jnp.asarray([0.1, 0.1]),
        physical=jnp.asarray([False, True]), front_fraction=jnp.ones(2), rank1_ratio=jnp.asarray(0.0),
        conic=None,
    )
    c = P.choose_plane(sols3, g, "vertical")  # eager, with the kind's name
    assert int(c.index) == 1 and not bool(c.valid)
    with pytest.raises(ValueError, match="wall_kind: got 'sideways'"):
        P.choose_plane(sols, g, "sideways")


def test_imu_choice_is_right_in_1000_random_channel_poses():
    res = pose_study.channel_study(n_poses=1000, seed=11)
    assert res["feasible_poses"] == 1000
    assert res["imu_choice_right_all"] >= 0.99
    assert res["imu_choice_right_reliable"] >= 0.99
    assert res["reliable_fraction"] > 0.85
    # the accuracy of the default channel rig (reported; the targets 0.3°/0.2 mm need a longer
    # baseline, see the study), and the predicted standard deviations match the Monte Carlo
    assert res["normal_rms_deg"] == pytest.approx(res["normal_pred_deg"], rel=0.15)
    assert res["distance_rms_mm"] == pytest.approx(res["distance_pred_mm"], rel=0.15)
    assert res["by_distance_mm"]["50-75"]["distance_rms_mm"] < 0.2


@pytest.fixture(scope="module")
def plane_monte_carlo():
    w, d = 0, 0.09
    R_wb = random_rotation(np.random.default_rng(5), math.radians(10))
    n_c, _ = channel_wall(w, R_wb, d)
    b, ok = ring_bearings_plane(w, n_c, d)
    g_c = CHAN.R_bc.T @ (R_wb.T @ np.array([0, 0, 1.0]))
    sigma = 0.004

    def one(key):
        bn = synthetic.perturb_bearings(key, jnp.asarray(b), sigma)
        return P.plane_pose(bn, ok, C_APEX[w], C_AXIS[w], C_BETA[w], g_c, P.WALL_VERTICAL)

    out = jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(3), 200))
    return jax.tree_util.tree_map(np.asarray, out), n_c, d, sigma


def test_plane_noise_statistics_match_the_predicted_covariance(plane_monte_carlo):
    out, n_c, d, sigma = plane_monte_carlo
    assert out.reliable.mean() > 0.99
    ang = np.arccos(np.clip(out.normal @ n_c, -1, 1))
    rms_ang = np.sqrt(np.mean(ang**2))
    rms_d = np.sqrt(np.mean((out.distance - d) ** 2))
    # the Sampson residual is the noise component across the curve: RMS ≈ σ (σ per tangent axis)
    assert np.median(out.residual_rms_rad) == pytest.approx(sigma, rel=0.05)
    assert rms_ang == pytest.approx(np.sqrt(np.mean(out.normal_std_rad**2)), rel=0.2)
    assert rms_d == pytest.approx(np.sqrt(np.mean(out.distance_std_m**2)), rel=0.2)
    assert abs(np.mean(out.distance - d)) < 3 * rms_d / math.sqrt(len(ang))  # unbiased


def test_plane_degenerate_inputs_are_flagged():
    n_c, d = channel_wall(0, np.eye(3), 0.09)
    b, ok = ring_bearings_plane(0, n_c, d)
    args = (C_APEX[0], C_AXIS[0], C_BETA[0], GRAVITY_C, P.WALL_VERTICAL)
    phi = np.arange(N_PLANE) / N_PLANE * 360.0

    def run(bb, m):
        return plane_jit(jnp.asarray(bb), jnp.asarray(m), *args)

    none = run(b, np.zeros(N_PLANE, bool))
    assert not bool(none.reliable) and int(none.reason) & pc.TOO_FEW_POINTS
    few = run(b, phi < 10)
    assert not bool(few.reliable) and int(few.reason) & pc.TOO_FEW_POINTS
    arc = run(b, phi < 150)  # exact points, but an arc shorter than 180°
    assert not bool(arc.reliable) and int(arc.reason) & pc.PARTIAL_ARC
    assert bool(run(b, phi < 260).reliable)
    garbage = run(synthetic.bearings_from_points(RNG.normal(size=(N_PLANE, 3))), ok)
    assert not bool(garbage.reliable)
    t = np.linspace(0.0, 1.0, N_PLANE)
    line = run(np.stack([np.cos(t), np.sin(t), 0 * t], 1), ok)  # a great circle: no conic
    assert not bool(line.reliable) and int(line.reason) & pc.DEGENERATE
    # a ring from another projector (wrong geometry) does not fit
    b2, ok2 = ring_bearings_plane(2, channel_wall(2, np.eye(3), 0.09)[0], 0.09)
    wrong = run(b2, ok2)
    assert not bool(wrong.reliable)
    assert "too few" in P.describe_reason(int(none.reason))


def test_plane_pose_is_robust_to_gross_outliers():
    n_c, d = channel_wall(0, np.eye(3), 0.09)
    b, ok = ring_bearings_plane(0, n_c, d)
    bn = np.array(synthetic.perturb_bearings(jax.random.key(8), jnp.asarray(b), 0.004))
    idx = RNG.choice(N_PLANE, N_PLANE // 10, replace=False)
    bn[idx] = np.asarray(synthetic.perturb_bearings(jax.random.key(9), jnp.asarray(b[idx]), 0.05))
    res = plane_jit(jnp.asarray(bn), ok, C_APEX[0], C_AXIS[0], C_BETA[0], GRAVITY_C, P.WALL_VERTICAL)
    assert bool(res.reliable)
    assert angle_deg(res.normal, n_c) < 4 * math.degrees(float(res.normal_std_rad))
    assert abs(float(res.distance) - d) < 4 * float(res.distance_std_m)
    assert int(res.n_points) < N_PLANE - N_PLANE // 20  # the biweight dropped the outliers


def test_projector_problems_name_what_is_wrong():
    assert P.projector_problems(C_APEX[0], C_AXIS[0], C_BETA[0]) == []
    assert "unit vector" in P.projector_problems(C_APEX[0], 2 * C_AXIS[0], C_BETA[0])[0]
    assert "half_angle: got 1.6" in P.projector_problems(C_APEX[0], C_AXIS[0], 1.6)[0]
    assert "camera centre" in P.projector_problems(np.zeros(3), C_AXIS[0], C_BETA[0])[0]
    # camera centre on the light cone
    a = np.array([0.0, 0.0, 1.0])
    beta = 0.3
    apex = -0.05 * np.array([math.sin(beta), 0.0, math.cos(beta)])
    assert "lies on the light cone" in P.projector_problems(apex, a, beta, name="near")[0]


def test_plane_jacobian_matches_autodiff():
    n_c, d = channel_wall(1, random_rotation(np.random.default_rng(2), 0.3), 0.07)
    b, ok = ring_bearings_plane(1, n_c, d)
    b = synthetic.perturb_bearings(jax.random.key(0), jnp.asarray(b), 0.004)
    p = jnp.asarray(n_c / d) * 1.02 + 0.3
    lin = jax.jit(lambda q: pose_plane._plane_linearise(q, b, jnp.asarray(ok), C_APEX[1], C_AXIS[1], C_BETA[1]))
    J = lin(p)[1]
    J_ad = jax.jit(jax.jacfwd(lambda q: lin(q)[0]))(p)
    np.testing.assert_allclose(np.asarray(J), np.asarray(J_ad), rtol=1e-9, atol=1e-12 * float(jnp.max(jnp.abs(J_ad))))


# --- channel pose (eq. 8.14) -----------------------------------------------------------------------


def _channel_truth(rng):
    R_wb = random_rotation(rng, math.radians(25))
    W, H = 0.26, 0.2
    body = np.array([0.0, rng.uniform(-0.03, 0.03), rng.uniform(-0.02, 0.02)])
    R_wc = R_wb @ CHAN.R_bc
    p_cam = body + R_wb @ CHAN.t_bc
    walls = [("left", [0, -1.0, 0], W / 2), ("right", [0, 1.0, 0], W / 2),
             ("top", [0, 0, -1.0], H / 2), ("bottom", [0, 0, 1.0], H / 2)]
    N = np.array([R_wc.T @ np.array(e) for _, e, _ in walls])
    D = np.array([h - np.array(e) @ p_cam for _, e, h in walls])
    return R_wb, R_wc, p_cam, body, [w for w, _, _ in walls], N, D, W, H, R_wc.T @ np.array([0, 0, 1.0])


def test_channel_pose_from_four_walls_is_exact():
    R_wb, R_wc, p_cam, body, ids, N, D, W, H, g = _channel_truth(np.random.default_rng(4))
    cp = channel((N, D), ids, g, W, H)
    assert bool(cp.reliable) and np.asarray(cp.observable).all()
    np.testing.assert_allclose(np.asarray(cp.rotation), R_wc.T, atol=1e-12)
    np.testing.assert_allclose(np.asarray(cp.position)[1:], p_cam[1:], atol=1e-12)
    # ᴼH_W maps channel-frame points to the camera frame: wall points satisfy the camera planes
    Hm = np.asarray(cp.transform)
    for (wid, n, d) in zip(ids, N, D):
        e = np.asarray(pose_plane._CHANNEL_NORMALS[P.WALL_IDS[wid]])
        h = W / 2 if wid in ("left", "right") else H / 2
        for s in (-0.3, 0.0, 0.2):
            Xw = np.array([s, 0.0, 0.0]) + h * e + 0.01 * np.cross(e, [1.0, 0, 0])
            Xc = Hm @ np.append(Xw, 1.0)
            assert n @ Xc[:3] == pytest.approx(d, abs=1e-12)
    R_est, origin_w, rpy = P.channel_pose_body(cp, CHAN.R_bc, CHAN.t_bc)
    np.testing.assert_allclose(np.asarray(R_est), R_wb, atol=1e-12)
    np.testing.assert_allclose(np.asarray(origin_w)[1:], body[1:], atol=1e-12)
    ref = np.array([math.atan2(R_wb[2, 1], R_wb[2, 2]), -math.asin(R_wb[2, 0]), math.atan2(R_wb[1, 0], R_wb[0, 0])])
    np.testing.assert_allclose(np.asarray(rpy), ref, atol=1e-12)


def test_channel_pose_observability_and_consistency():
    R_wb, R_wc, p_cam, body, ids, N, D, W, H, g = _channel_truth(np.random.default_rng(6))
    # one pair of vertical walls: roll from gravity, heave unobservable
    cp = channel((N[:2], D[:2]), ids[:2], g, W, H)
    np.testing.assert_allclose(np.asarray(cp.rotation), R_wc.T, atol=1e-12)
    assert np.asarray(cp.observable).tolist() == [True, True, False]
    assert float(cp.position[1]) == pytest.approx(p_cam[1], abs=1e-12) and bool(cp.reliable)
    # floor and ceiling only: the heading about the channel's z is unobservable
    cp = channel((N[2:], D[2:]), ids[2:], g, W, H)
    assert not bool(cp.reliable) and int(cp.reason) & pc.UNOBSERVABLE
    # a wrong channel width: the opposite walls disagree
    cp = channel((N, D), ids, g, W + 0.01, H)
    assert int(cp.reason) & pc.INCONSISTENT
    # walls labelled wrongly (left ↔ top); swapping left ↔ right instead is undetectable: it is
    # the same walls seen by a camera turned 180° about the channel's z
    cp = channel((N, D), ["top", "right", "left", "bottom"], g, W, H)
    assert int(cp.reason) & pc.INCONSISTENT
    # a masked wall drops out
    cp = channel((N, D), ids, g, W, H, valid=np.array([True, True, False, True]))
    assert bool(cp.reliable) and np.asarray(cp.observable).all()
    with pytest.raises(ValueError, match="wall_id: got 'front'"):
        P.channel_pose((N[:1], D[:1]), ["front"], g, W, H)


def test_channel_pose_from_rings_end_to_end():
    R_wb, R_wc, p_cam, body, ids, N, D, W, H, g = _channel_truth(np.random.default_rng(12))
    order = {"right": 0, "left": 1, "bottom": 2, "top": 3}  # projector of each wall
    poses = []
    for wid, n_c, d in zip(ids, N, D):
        w = order[wid]
        b, ok = ring_bearings_plane(w, n_c, d)
        b = synthetic.perturb_bearings(jax.random.key(w), jnp.asarray(b), 0.004)
        kind = P.WALL_VERTICAL if w < 2 else P.WALL_HORIZONTAL
        res = plane_jit(b, ok, C_APEX[w], C_AXIS[w], C_BETA[w], g, kind)
        assert bool(res.reliable)
        poses.append(res)
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *poses)
    cp = channel(stacked, ids, g, W, H)  # weights from each wall's predicted uncertainty
    assert bool(cp.reliable), P.describe_reason(int(cp.reason))
    R_err = np.asarray(cp.rotation).T @ R_wc.T
    assert math.degrees(math.acos(np.clip((np.trace(R_err) - 1) / 2, -1, 1))) < 1.0
    assert np.abs(np.asarray(cp.position)[1:] - p_cam[1:]).max() < 1e-3


# --- cone–cylinder (pipes) -------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(3))
def test_pipe_pose_noise_free_is_exact(seed):
    rng = np.random.default_rng(100 + seed)
    tilt = math.radians(10) * rng.uniform()
    phi = rng.uniform(0, 2 * math.pi)
    axis_b = np.array([math.cos(tilt), math.sin(tilt) * math.cos(phi), math.sin(tilt) * math.sin(phi)])
    off = rng.normal(size=3)
    off -= (off @ axis_b) * axis_b
    off *= 0.015 * rng.uniform() / np.linalg.norm(off)
    axis_c, foot_c = pipe_in_camera(axis_b, off)
    b, ring, m = pipe_bearings(axis_c, foot_c)
    res = pipe_jit(jnp.asarray(b), ring, m, P_APEX, P_AXIS, P_BETA, R_PIPE)
    assert bool(res.reliable), P.describe_reason(int(res.reason))
    np.testing.assert_allclose(np.asarray(res.axis), axis_c, atol=1e-9)
    np.testing.assert_allclose(np.asarray(res.offset), -foot_c, atol=1e-11)
    ex = unit(np.array([1.0, 0, 0]) - axis_c[0] * axis_c)
    ey = np.cross(axis_c, ex)
    np.testing.assert_allclose(np.asarray(res.offset_2), [-foot_c @ ex, -foot_c @ ey], atol=1e-11)
    assert np.asarray(res.ring_coverage_deg).min() >= 358.0  # 0.5° bins
    assert float(res.residual_rms_m) < 1e-12
    # the body-frame version: roll from gravity
    roll = rng.uniform(-1, 1)
    x_p = unit(axis_b)
    z0 = unit(np.array([0, 0, 1.0]) - x_p[2] * x_p)
    y0 = np.cross(z0, x_p)
    z_p = math.cos(roll) * z0 + math.sin(roll) * y0  # gravity (pipe frame z) in the body frame
    body = body_jit(res, PIPE.R_bc, PIPE.t_bc, 9.81 * z_p)
    y_p = np.cross(z_p, x_p)
    R_pb = np.stack([x_p, y_p, z_p])
    ref = np.array([math.atan2(R_pb[2, 1], R_pb[2, 2]), -math.asin(R_pb[2, 0]), math.atan2(R_pb[1, 0], R_pb[0, 0])])
    np.testing.assert_allclose(np.asarray(body.rpy), ref, atol=1e-9)
    np.testing.assert_allclose(np.asarray(body.offset_b), off, atol=1e-10)
    np.testing.assert_allclose(np.asarray(body.offset_pipe), [off @ y_p, off @ z_p], atol=1e-10)
    assert bool(body.reliable)


def test_pipe_pose_from_four_radial_cones():
    """3–4 radial cones (the channel rig's, camera outside each cone) also fix the pipe pose."""
    axis_b = random_rotation(np.random.default_rng(8), math.radians(8)) @ np.array([1.0, 0, 0])
    off = np.array([0.0, 0.006, -0.004])
    off -= (off @ axis_b) * axis_b
    axis_c, foot_c = pipe_in_camera(axis_b, off)
    bs, rs, ms = [], [], []
    for k in range(4):
        pts, ok = synthetic.ring_on_cylinder(C_APEX[k], C_AXIS[k], C_BETA[k], foot_c, axis_c, R_PIPE, 150)
        bs.append(synthetic.bearings_from_points(np.where(ok[:, None], pts, 1.0)))
        rs.append(np.full(150, k))
        ms.append(ok)
    b, ring, m = np.concatenate(bs), np.concatenate(rs), np.concatenate(ms)
    res = pipe_jit(jnp.asarray(b), ring, m, C_APEX, C_AXIS, C_BETA, R_PIPE)
    assert bool(res.reliable)
    assert angle_deg(res.axis, axis_c) < 1e-5
    np.testing.assert_allclose(np.asarray(res.offset), -foot_c, atol=1e-9)
    bn = synthetic.perturb_bearings(jax.random.key(3), jnp.asarray(b), 0.004)
    res = pipe_jit(bn, ring, m, C_APEX, C_AXIS, C_BETA, R_PIPE)
    assert bool(res.reliable)
    assert angle_deg(res.axis, axis_c) < 4 * math.degrees(float(res.tilt_std_rad))


def test_pipe_pose_body_flags_a_vertical_pipe():
    axis_c, foot_c = pipe_in_camera([1.0, 0, 0], [0, 0.004, 0])
    b, ring, m = pipe_bearings(axis_c, foot_c)
    res = pipe_jit(jnp.asarray(b), ring, m, P_APEX, P_AXIS, P_BETA, R_PIPE)
    body = body_jit(res, PIPE.R_bc, PIPE.t_bc, np.array([9.81, 0.0, 0.05]))  # nose down
    assert not bool(body.roll_observable) and not bool(body.reliable)
    assert int(body.reason) & pc.UNOBSERVABLE


def test_pipe_acceptance_on_the_default_rig():
    """Issue 6: 160 mm pipe, fisheye, σ = 0.5 px in the image, two rings (one ridge point per
    pixel of ring length), offsets ≤ 15 mm, tilts ≤ 10°: radial offset RMS ≤ 0.3 mm,
    pitch/yaw RMS ≤ 0.3°."""
    res = pose_study.pipe_study(n_poses=120, seed=3)
    assert res["reliable_fraction"] >= 0.99
    assert res["radial_offset_rms_mm"] <= 0.3 and res["body_offset_rms_mm"] <= 0.3
    assert res["pitch_rms_deg"] <= 0.3 and res["yaw_rms_deg"] <= 0.3
    assert res["radial_offset_rms_mm"] == pytest.approx(res["radial_offset_pred_mm"], rel=0.2)
    assert res["axis_angle_rms_deg"] == pytest.approx(res["axis_angle_pred_deg"], rel=0.2)
    assert res["min_coverage_deg"] >= 180.0


def test_pipe_degenerate_inputs_are_flagged():
    axis_c, foot_c = pipe_in_camera([1.0, 0.02, 0], [0, 0.005, -0.003])
    b, ring, m = pipe_bearings(axis_c, foot_c)
    bn = synthetic.perturb_bearings(jax.random.key(4), jnp.asarray(b), 0.004)
    args = (P_APEX, P_AXIS, P_BETA, R_PIPE)
    assert bool(pipe_jit(bn, ring, m, *args).reliable)
    phi = np.concatenate([np.arange(n) / n * 360 for n in N_RING])
    half = m & ~((ring == 1) & (phi > 170))  # the far ring seen on 170° only
    res = pipe_jit(bn, ring, half, *args)
    assert not bool(res.reliable) and int(res.reason) & pc.PARTIAL_ARC
    one = pipe_jit(bn, ring, m & (ring == 0), *args)  # one ring: too few rings
    assert not bool(one.reliable) and int(one.reason) & pc.TOO_FEW_POINTS
    none = pipe_jit(bn, ring, np.zeros_like(m), *args)
    assert not bool(none.reliable) and int(none.reason) & pc.TOO_FEW_POINTS
    garbage = pipe_jit(synthetic.bearings_from_points(RNG.normal(size=b.shape)), ring, m, *args)
    assert not bool(garbage.reliable)
    wrong_radius = pipe_jit(bn, ring, m, P_APEX, P_AXIS, P_BETA, 0.05)  # a 100 mm pipe assumed
    assert not bool(wrong_radius.reliable)


def test_pipe_pose_is_robust_to_gross_outliers():
    axis_c, foot_c = pipe_in_camera([1.0, -0.03, 0.05], [0, -0.008, 0.01])
    b, ring, m = pipe_bearings(axis_c, foot_c)
    bn = np.array(synthetic.perturb_bearings(jax.random.key(5), jnp.asarray(b), 0.004))
    idx = RNG.choice(len(b), len(b) // 10, replace=False)
    bn[idx] = np.asarray(synthetic.perturb_bearings(jax.random.key(6), jnp.asarray(b[idx]), 0.05))
    res = pipe_jit(jnp.asarray(bn), ring, m, P_APEX, P_AXIS, P_BETA, R_PIPE)
    assert bool(res.reliable)
    assert angle_deg(res.axis, axis_c) < 4 * math.degrees(float(res.tilt_std_rad))
    assert np.linalg.norm(np.asarray(res.offset) + foot_c) < 4 * float(res.offset_std_m)


def test_pipe_jacobian_matches_autodiff():
    axis_c, foot_c = pipe_in_camera([1.0, 0.05, -0.02], [0, 0.01, 0.004])
    b, ring, m = pipe_bearings(axis_c, foot_c)
    b = synthetic.perturb_bearings(jax.random.key(7), jnp.asarray(b), 0.004)
    theta = (jnp.asarray(unit(axis_c + [0.01, -0.02, 0.0])), jnp.asarray(foot_c + [0.002, 0.001, 0.0]))
    v_i, a_i, be = jnp.asarray(P_APEX)[ring], jnp.asarray(P_AXIS)[ring], jnp.asarray(P_BETA)[ring]

    def residual(th):
        s, y, grad, ok = pose_pipe._wall_hit(b, th[0], th[1], R_PIPE)
        return pc.cone_residual_on_wall(b, s, grad, v_i, a_i, be)[0]

    J_ad = jax.jit(jax.jacfwd(lambda d: residual(pose_pipe._retract(theta, d))))(jnp.zeros(4))
    J = jax.jit(pose_pipe._linearise)(theta, b, jnp.asarray(m), v_i, a_i, be, R_PIPE)[1]
    np.testing.assert_allclose(np.asarray(J), np.asarray(J_ad), rtol=1e-8, atol=1e-10 * float(jnp.max(jnp.abs(J_ad))))


def test_pipe_pose_is_differentiable_and_vmaps():
    axis_c, foot_c = pipe_in_camera([1.0, 0.03, 0.0], [0, 0.006, -0.004])
    b, ring, m = pipe_bearings(axis_c, foot_c)
    bn = synthetic.perturb_bearings(jax.random.key(2), jnp.asarray(b), 0.004)

    def f(dapex):
        return P.pipe_pose(bn, ring, m, P_APEX + dapex, P_AXIS, P_BETA, R_PIPE).offset_2[0]

    g = np.asarray(jax.jit(jax.grad(f))(jnp.zeros((2, 3))))
    fj = jax.jit(f)
    h = 1e-6
    fd = np.zeros((2, 3))
    for i in range(2):
        for j in range(3):
            e = np.zeros((2, 3))
            e[i, j] = h
            fd[i, j] = (float(fj(e)) - float(fj(-e))) / (2 * h)
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, fd, atol=0.02 * np.abs(fd).max())
    # and vmap over frames gives the frame-by-frame results
    keys = jax.random.split(jax.random.key(9), 3)
    batch = jax.jit(jax.vmap(lambda k: P.pipe_pose(synthetic.perturb_bearings(k, jnp.asarray(b), 0.004), ring, m,
                                                   P_APEX, P_AXIS, P_BETA, R_PIPE).offset))(keys)
    single = pipe_jit(synthetic.perturb_bearings(keys[1], jnp.asarray(b), 0.004), ring, m, P_APEX, P_AXIS, P_BETA, R_PIPE)
    np.testing.assert_allclose(np.asarray(batch[1]), np.asarray(single.offset), atol=1e-12)


# --- helpers ------------------------------------------------------------------------------------------


def test_arc_coverage_and_masked_median_against_numpy():
    for trial in range(20):
        n = RNG.integers(2, 300)
        phi = RNG.uniform(-np.pi, np.pi, size=300)
        if trial % 3 == 0:
            phi = RNG.uniform(0.2, 0.2 + RNG.uniform(0.1, 6.0), size=300)
        mask = np.arange(300) < n
        s = np.sort(np.mod(phi[mask], 2 * np.pi))
        gaps = np.append(np.diff(s), s[0] + 2 * np.pi - s[-1])
        ref = 360.0 - np.degrees(gaps.max())
        got = float(coverage_jit(jnp.asarray(phi), jnp.asarray(mask)))
        assert got == pytest.approx(ref, abs=2 * 0.5)  # bin width 0.5°
        x = np.abs(RNG.normal(size=300))
        med = float(median_jit(jnp.asarray(x), jnp.asarray(mask)))
        srt = np.sort(x[mask])
        assert srt[(n + 1) // 2 - 1] - 1e-6 <= med <= srt[(n + 1) // 2 - 1] + 1e-6 * x.max()
