"""Wall query checks against independent truth: analytic distances (cylinder, torus, cone, box),
a brute-force KD-tree over a densely sampled centerline built from the raw world file, and JAX's
own autodiff for the normal."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

from mauv.world import geometry as G
from mauv.world.geometry import WorldGeometry, primitive_clearances, query
from mauv.world.network import load_world

LAB_FILE = Path(__file__).resolve().parents[1] / "src" / "mauv" / "data" / "worlds" / "lab.toml"


@pytest.fixture(scope="module")
def lab():
    return load_world("lab")


@pytest.fixture(scope="module")
def jquery():
    """One compiled single-point query, vmapped over a batch of points."""
    return jax.jit(jax.vmap(query, in_axes=(None, 0)))


def to_jax(tree):
    return jax.tree_util.tree_map(jnp.asarray, tree)


def raw_lab():
    data = tomllib.loads(LAB_FILE.read_text())
    pos = {n["name"]: np.array(n["position_m"], float) for n in data["node"]}
    return data, pos


def lab_truth_centerline(h=1e-4):
    """Dense samples of the lab's 160 mm centerline (main line + 6 in branch up to the reducer),
    built from the raw TOML node positions: straight segments trimmed by R = 1.5 D at the four 90°
    bends (tan 45° = 1) and quarter circles of radius R — independent of mauv.world.network."""
    data, pos = raw_lab()
    R = 1.5 * 0.160
    main = ["base", "elbow_n_e", "tee", "drop_top", "drop_bottom", "elbow_n_w", "chamber_in"]
    bends = {"elbow_n_e", "drop_top", "drop_bottom", "elbow_n_w"}
    # the main line stops before the 160 → 300 mm expander cone at chamber_in (length 2.5 × ΔD)
    expander = 2.5 * (0.300 - 0.160)
    pts = []
    for a, b in zip(main[:-1], main[1:]):
        u = (pos[b] - pos[a]) / np.linalg.norm(pos[b] - pos[a])
        start = pos[a] + (R * u if a in bends else 0.0)
        end = pos[b] - (R * u if b in bends else 0.5 * expander * u if b == "chamber_in" else 0.0)
        n = int(np.ceil(np.linalg.norm(end - start) / h)) + 1
        pts.append(start + np.linspace(0, 1, n)[:, None] * (end - start))
    for i, node in enumerate(main[1:-1], start=1):
        if node not in bends:
            continue
        a_dir = (pos[node] - pos[main[i - 1]]) / np.linalg.norm(pos[node] - pos[main[i - 1]])
        b_dir = (pos[main[i + 1]] - pos[node]) / np.linalg.norm(pos[main[i + 1]] - pos[node])
        centre = pos[node] - R * a_dir + R * b_dir
        phi = np.linspace(0, np.pi / 2, int(np.ceil(R * np.pi / 2 / h)) + 1)[:, None]
        pts.append(centre + R * (np.cos(phi) * (-b_dir) + np.sin(phi) * a_dir))
    # the 6 in branch: tee → reducer, stopping before the reducer's cone (length 2.5 × ΔD)
    cone = 2.5 * (0.160 - 0.1023)
    u = (pos["reducer"] - pos["tee"]) / np.linalg.norm(pos["reducer"] - pos["tee"])
    end = pos["reducer"] - 0.5 * cone * u
    n = int(np.ceil(np.linalg.norm(end - pos["tee"]) / h)) + 1
    pts.append(pos["tee"] + np.linspace(0, 1, n)[:, None] * (end - pos["tee"]))
    return np.concatenate(pts), pos


# ------------------------------------------------------------------ analytic single primitives


def single(prim_kwargs):
    defaults = dict(
        length=1.0, origin=np.zeros(3), e1=np.array([1.0, 0, 0]), e2=np.array([0, 1.0, 0]),
        e3=np.array([0, 0, 1.0]), r0=0.08, r1=0.08, half_width=0.08, half_height=0.08,
        bend_radius=0.0, angle=0.0, cap0="round", cap1="round", flow=0.0, pipe="p", node=None,
        joins=("p", "p"),
    )
    defaults.update(prim_kwargs)
    return G.Primitive(**defaults)


def test_straight_pipe_radial_offsets_and_capsule_caps():
    g = WorldGeometry.from_primitives([single(dict(kind="straight", length=2.0))])
    rng = np.random.default_rng(0)
    t = rng.uniform(0, 2, 200)
    rho = rng.uniform(0, 0.12, 200)
    ang = rng.uniform(-np.pi, np.pi, 200)
    p = np.stack([t, rho * np.cos(ang), rho * np.sin(ang)], -1)
    q = query(g, p)
    np.testing.assert_allclose(q.clearance, 0.08 - rho, atol=1e-12)
    np.testing.assert_allclose(q.offset, rho, atol=1e-12)
    np.testing.assert_allclose(q.s, t, atol=1e-12)
    radial = np.stack([np.zeros(200), np.cos(ang), np.sin(ang)], -1)
    np.testing.assert_allclose(q.normal, radial, atol=1e-9)
    # beyond a round (open-end) cap: the dome of radius r at the end point
    p_out = np.array([2.05, 0.03, 0.0])
    assert float(query(g, p_out).clearance) == pytest.approx(0.08 - math.hypot(0.05, 0.03), abs=1e-12)


def test_torus_axis_and_known_offsets_in_a_bend():
    R, r, theta = 0.24, 0.08, np.pi / 2
    g = WorldGeometry.from_primitives(
        [single(dict(kind="arc", length=R * theta, bend_radius=R, angle=theta, pipe=None, node="b"))]
    )
    # on the torus axis (through the bend centre ⟂ the bend plane) every arc point is √(R² + h²) away
    for h in (0.0, 0.05, -0.3):
        assert float(query(g, np.array([0, 0, h])).clearance) == pytest.approx(r - math.hypot(R, h), abs=1e-12)
    # points at a polar angle φ in the sector, offset (δr in plane, δz out of plane) from the centerline
    rng = np.random.default_rng(1)
    phi = rng.uniform(0, theta, 300)
    dr, dz = rng.uniform(-0.07, 0.07, 300), rng.uniform(-0.07, 0.07, 300)
    p = np.stack([(R + dr) * np.cos(phi), (R + dr) * np.sin(phi), dz], -1)
    q = query(g, p)
    np.testing.assert_allclose(q.clearance, r - np.hypot(dr, dz), atol=1e-12)
    np.testing.assert_allclose(q.s, R * phi, atol=1e-12)
    np.testing.assert_allclose(q.tangent, np.stack([-np.sin(phi), np.cos(phi), 0 * phi], -1), atol=1e-12)
    np.testing.assert_allclose(q.centerline, np.stack([R * np.cos(phi), R * np.sin(phi), 0 * phi], -1), atol=1e-12)
    # behind the start (φ < 0) the arc's round cap: distance to the start point (R, 0, 0)
    p_back = np.array([R + 0.01, -0.02, 0.01])
    assert float(query(g, p_back).clearance) == pytest.approx(r - np.linalg.norm(p_back - [R, 0, 0]), abs=1e-12)


def test_cone_matches_the_distance_to_its_generating_line():
    L, r0, r1 = 0.15, 0.08, 0.05
    g = WorldGeometry.from_primitives([single(dict(kind="cone", length=L, r0=r0, r1=r1, cap0="open", cap1="open"))])
    # brute force: distance to a dense sampling of the wall generator (t, r(t)) in the meridional plane
    tt = np.linspace(-1.0, 1.0 + L, 400_001)
    wall = np.stack([tt, r0 + (r1 - r0) / L * tt], -1)  # the infinite cone line, densely sampled
    rng = np.random.default_rng(2)
    t = rng.uniform(0.01, L - 0.01, 100)
    rho = rng.uniform(0.0, 0.045, 100)
    p = np.stack([t, rho, 0 * t], -1)
    d_true = cKDTree(wall).query(np.stack([t, rho], -1))[0]
    q = query(g, p)
    np.testing.assert_allclose(q.clearance, d_true, atol=1e-7)
    np.testing.assert_allclose(q.radius, r0 + (r1 - r0) * t / L, atol=1e-12)
    # the wall point the normal points to lies on the cone line
    foot = p + q.clearance[:, None] * q.normal
    np.testing.assert_allclose(np.hypot(foot[:, 1], foot[:, 2]), r0 + (r1 - r0) / L * foot[:, 0], atol=1e-12)
    # continuity: the flow speed scales with the area ratio (Q constant)
    g2 = WorldGeometry.from_primitives([single(dict(kind="cone", length=L, r0=r0, r1=r1, cap0="open", cap1="open", flow=0.5))])
    q2 = query(g2, np.array([L * 0.999, 0, 0]))
    assert float(q2.flow) * np.pi * float(q2.radius) ** 2 == pytest.approx(0.5 * np.pi * r0**2, rel=1e-12)


def test_box_channel_exact_sdf_and_flat_end():
    hw, hh, L = 0.10, 0.06, 2.0
    g = WorldGeometry.from_primitives(
        [single(dict(kind="box", length=L, r0=hh, r1=hh, half_width=hw, half_height=hh, cap0="flat", cap1="open"))]
    )
    rng = np.random.default_rng(3)
    n = 400
    p = np.stack([rng.uniform(0.3, 1.7, n), rng.uniform(-0.15, 0.15, n), rng.uniform(-0.1, 0.1, n)], -1)
    dy, dz = np.abs(p[:, 1]) - hw, np.abs(p[:, 2]) - hh
    inside = (dy <= 0) & (dz <= 0)
    truth = np.where(inside, np.minimum(-dy, -dz), -np.hypot(np.maximum(dy, 0), np.maximum(dz, 0)))
    q = query(g, p)
    np.testing.assert_allclose(q.clearance, truth, atol=1e-12)
    # the normal is along the nearest face inside, radius = that face's half size
    face_y = inside & (-dy < -dz)
    np.testing.assert_allclose(np.abs(q.normal[face_y, 1]), 1.0)
    np.testing.assert_allclose(q.radius[face_y], hw)
    np.testing.assert_allclose(q.radius[inside & ~face_y], hh)
    # the flat end wall at s = 0: clearance is the distance to the plane x = 0 near it
    assert float(query(g, np.array([0.01, 0.0, 0.0])).clearance) == pytest.approx(0.01, abs=1e-12)
    assert float(query(g, np.array([-0.02, 0.0, 0.0])).clearance) == pytest.approx(-0.02, abs=1e-12)
    # the open end at s = L leaves the space beyond to a neighbour: a wall at the end plane
    assert float(query(g, np.array([L + 0.03, 0.0, 0.0])).clearance) == pytest.approx(-0.03, abs=1e-12)


# ------------------------------------------------------------------ the lab network


def test_lab_matches_brute_force_swept_tube(lab):
    """r − distance to a densely sampled centerline (KD-tree) = the query, all over the 160 mm pipe."""
    truth_pts, pos = lab_truth_centerline()
    tree = cKDTree(truth_pts)
    rng = np.random.default_rng(4)
    # points near random centerline samples, up to 130 mm off (in water and in the wall)
    base = truth_pts[rng.integers(0, len(truth_pts), 3000)]
    off = rng.normal(size=(3000, 3))
    off *= (rng.uniform(0.002, 0.13, 3000) / np.linalg.norm(off, axis=1))[:, None]
    p = base + off
    # stay away from the reducer's and the expander's cones (their far sides are not part of the truth tube)
    keep = (np.linalg.norm(p - pos["reducer"], axis=1) > 0.35) & (np.linalg.norm(p - pos["chamber_in"], axis=1) > 0.35)
    p = p[keep]
    d_true = tree.query(p)[0]
    q = query(lab.geometry, p)
    # sampling error of the KD-tree ≤ h²/(8 d) = 1e-8/(8 · 2e-3) < 1e-6 m
    np.testing.assert_allclose(q.clearance, 0.080 - d_true, atol=2e-6)
    assert q.clearance.min() < -0.04 and q.clearance.max() > 0.07  # both sides of the wall were probed


def test_tee_branch_opening_is_water(lab):
    tee = lab.node_position("tee")
    branch = lab.pipe_of("branch_6in").direction
    main_axis = lab.pipe_of("main_3").direction
    # on the branch axis, at and beyond the main pipe's wall radius: water (branch's clearance r)
    for d in (0.079, 0.080, 0.10, 0.2):
        q = query(lab.geometry, tee + d * branch)
        assert float(q.clearance) == pytest.approx(0.080, abs=1e-12)
        assert lab.primitives[int(q.primitive)].pipe == "branch_6in"
    # the opposite side of the main pipe (no branch there) is wall
    assert float(query(lab.geometry, tee - 0.10 * branch).clearance) == pytest.approx(-0.02, abs=1e-12)
    # a point 10 mm beyond the main pipe's wall inside the mouth of the branch but off its axis by 40 mm
    p = tee + 0.09 * branch + 0.04 * main_axis
    assert float(query(lab.geometry, p).clearance) == pytest.approx(0.04, abs=1e-12)


def test_reducer_interior_and_its_small_side(lab):
    red = lab.node_position("reducer")
    u = lab.pipe_of("branch_4in").direction
    cone = lab.primitives[lab.node_primitive["reducer"]]
    r_small = 0.5 * 0.1023
    # inside the 4 in pipe past the cone: r_small − ρ
    p = red + 0.5 * u + np.array([0, 0.02, 0.0])
    assert float(query(lab.geometry, p).clearance) == pytest.approx(r_small - 0.02, abs=1e-12)
    # on the axis in the cone's middle: (r(t) − 0)·cos α
    k = (cone.r1 - cone.r0) / cone.length
    q = query(lab.geometry, red)
    assert float(q.clearance) == pytest.approx((0.5 * (0.080 + r_small)) / math.sqrt(1 + k * k), abs=1e-12)
    assert int(q.primitive) == lab.node_primitive["reducer"]


def test_jit_equals_numpy_and_vmap_over_1000_points(lab, jquery):
    rng = np.random.default_rng(5)
    prim = lab.primitives
    idx = rng.integers(0, len(prim), 1000)
    p = np.stack([prim[i].point_at(rng.uniform(0, prim[i].length)) for i in idx]) + rng.normal(scale=0.04, size=(1000, 3))
    q_np = query(lab.geometry, p)
    q_j = jquery(to_jax(lab.geometry), jnp.asarray(p))
    for name in ("clearance", "normal", "centerline", "tangent", "radius", "offset", "s", "flow"):
        np.testing.assert_allclose(np.asarray(getattr(q_j, name)), getattr(q_np, name), atol=1e-12, err_msg=name)
    np.testing.assert_array_equal(np.asarray(q_j.primitive), q_np.primitive)
    assert q_j.clearance.shape == (1000,) and q_j.normal.shape == (1000, 3)
    # unit vectors, and the centerline point + offset reproduce p's distance
    np.testing.assert_allclose(np.linalg.norm(q_np.normal, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q_np.tangent, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(p - q_np.centerline, axis=1), q_np.offset, atol=1e-12)


def test_clearance_gradient_is_minus_normal_away_from_ridges(lab):
    rng = np.random.default_rng(6)
    prim = lab.primitives
    idx = rng.integers(0, len(prim), 400)
    p = np.stack([prim[i].point_at(rng.uniform(0, prim[i].length)) for i in idx]) + rng.normal(scale=0.04, size=(400, 3))
    per = primitive_clearances(lab.geometry, p)["clearance"]
    top2 = np.sort(per, axis=1)[:, -2:]
    q = query(lab.geometry, p)
    away = (top2[:, 1] - top2[:, 0] > 1e-3) & (q.offset > 1e-3)
    grad = jax.jit(jax.vmap(jax.grad(lambda x: query(to_jax(lab.geometry), x).clearance)))(jnp.asarray(p[away]))
    assert away.sum() > 200
    np.testing.assert_allclose(np.asarray(grad), -q.normal[away], atol=1e-9)
    # and a finite-difference check of the value itself along the normal
    eps = 1e-6
    q_step = query(lab.geometry, p[away] + eps * q.normal[away])
    np.testing.assert_allclose((q_step.clearance - q.clearance[away]) / eps, -1.0, atol=1e-5)


def test_candidate_grid_gives_the_brute_force_answer(lab):
    """The broad phase changes nothing for points with clearance ≥ −GRID_MARGIN (and K ≪ P)."""
    brute = WorldGeometry.from_primitives(lab.primitives, grid_cell=0)
    assert lab.geometry.n_candidates < brute.n_primitives == len(lab.primitives)
    rng = np.random.default_rng(7)
    prim = lab.primitives
    idx = rng.integers(0, len(prim), 4000)
    p = np.stack([prim[i].point_at(rng.uniform(0, prim[i].length)) for i in idx]) + rng.uniform(-0.3, 0.3, size=(4000, 3))
    qb, qg = query(brute, p), query(lab.geometry, p)
    near = qb.clearance >= -G.GRID_MARGIN
    assert near.sum() > 3000 and (~near).sum() > 50
    np.testing.assert_array_equal(qg.primitive[near], qb.primitive[near])
    for name in ("clearance", "normal", "centerline", "tangent", "s"):
        np.testing.assert_allclose(getattr(qg, name)[near], getattr(qb, name)[near], atol=1e-15, err_msg=name)
    assert np.all(qg.clearance <= qb.clearance + 1e-15)  # further out: a lower bound
    # the lean clearance-only path agrees with the full per-primitive evaluation
    np.testing.assert_allclose(G.clearance(lab.geometry, p)[near], qb.clearance[near], atol=1e-15)
    np.testing.assert_allclose(G._clearance_all(brute, p), primitive_clearances(brute, p)["clearance"], atol=1e-14)


def test_centerline_points_are_safe_for_autodiff(lab):
    """On the centerline (ρ = 0, the vehicle's start) value, normal and gradient stay finite."""
    p = jnp.asarray(lab.primitives[0].point_at(1.0))
    q = jax.jit(query)(to_jax(lab.geometry), p)
    g = jax.grad(lambda x: query(to_jax(lab.geometry), x).clearance)(p)
    assert float(q.clearance) == pytest.approx(0.08, abs=1e-12)
    assert np.all(np.isfinite(np.asarray(g))) and np.linalg.norm(np.asarray(q.normal)) == pytest.approx(1.0)


def test_float32_geometry_runs(lab):
    from mauv.core.pytree import astype

    g32 = astype(lab.geometry, jnp.float32)
    main_4 = next(i for i, prim in enumerate(lab.primitives) if prim.pipe == "main_4" and prim.kind == "straight")
    p = jnp.asarray(lab.primitives[main_4].point_at(0.1), dtype=jnp.float32) + jnp.array([0.0, 0.0, 0.03], jnp.float32)
    q = jax.jit(query)(g32, p)
    assert q.clearance.dtype == jnp.float32
    assert float(q.clearance) == pytest.approx(0.05, abs=1e-5)
