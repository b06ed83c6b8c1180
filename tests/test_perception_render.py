"""Projectors and the ray-cast renderer against independent truth.

Oracles: the world's own signed distance (``mauv.world.geometry.clearance``, marched and bisected
along each ray — a different code path from the renderer's closed-form intervals), analytic
irradiance of a disc on a plane and of a ring in a pipe (inverse-square and Lambert laws), ratios of
renders (inverse square, Beer–Lambert), NumPy's polynomial roots, OpenCV-free ideal camera models,
and the statistics of photon and read noise (χ², Kolmogorov–Smirnov, Poisson counts).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import optimize, stats

from mauv.core import quaternion as quat
from mauv.perception import projector as P
from mauv.perception import rays
from mauv.perception import render as R
from mauv.world import geometry as wg
from mauv.world.network import load_world

IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])


@functools.lru_cache(maxsize=None)
def world(name):
    return load_world(name).geometry


@functools.lru_cache(maxsize=None)
def capacity(name, view):
    return R.scene_capacity(world(name), view)


def scene_at(name, centre, view=0.6):
    return R.select_scene(world(name), centre, view, capacity(name, view))


def look(z, down):
    """R_wc with the optical axis z and the image-down direction ``down`` (NED)."""
    z = np.asarray(z, float) / np.linalg.norm(z)
    y = np.asarray(down, float) - (np.asarray(down, float) @ z) * z
    y /= np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z], axis=1)


def pinhole_bearings(W, H, f):
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    b = np.stack([(u - (W - 1) / 2) / f, (v - (H - 1) / 2) / f, np.ones((H, W))], -1)
    return b / np.linalg.norm(b, axis=-1, keepdims=True), np.ones((H, W), bool)


def equidistant_bearings(W, H, f, max_angle):
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    x, y = (u - (W - 1) / 2) / f, (v - (H - 1) / 2) / f
    th, ph = np.hypot(x, y), np.arctan2(y, x)
    b = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    return b, th <= max_angle


def optics(**kw):
    base = dict(k_sensor=1.0, water_absorption_per_m=0.0, blur_sigma_px=0.0, read_noise_e=0.0, full_well_e=1e9)
    base.update(kw)
    return R.make_optics(**base)


def light_of(*cones, grid=None):
    return P.projectors_in_world(P.Projectors.stack(list(cones), grid=grid), np.zeros(3), IDENTITY_Q)


def frame(scene, bearings, R_wc, centre, light, opt, key=0, **kw):
    b, valid = bearings
    return R.render(scene, jnp.asarray(b), jnp.asarray(R_wc), jnp.asarray(centre, float), light, opt,
                    jax.random.key(key), valid=jnp.asarray(valid), **kw)


# ------------------------------------------------------------------------------ profiles


def test_ring_and_disc_profiles_are_exact_at_their_defining_angles():
    beta, w, s = math.radians(35.0), math.radians(0.5), math.radians(1.0)
    ring = P.make_cone("ring", [0, 0, 0], [1, 0, 0], beta, ring_width=w)
    disc = P.make_cone("disc", [0, 0, 0], [0, 0, 2], beta)
    soft = P.make_cone("soft", [0, 0, 0], [0, 0, 1], beta, edge_softness=s)
    np.testing.assert_allclose(P.cone_profile(ring, np.array([beta, beta - w / 2, beta + w / 2])), [1.0, 0.5, 0.5], atol=1e-14)
    # a Gaussian of FWHM w in the angle: the exponents agree to a relative |δ² − (w/2)²|/3, δ = θ − β
    delta = np.linspace(-3 * w, 3 * w, 61)
    expo = -4 * math.log(2) * delta**2 / w**2
    got = np.log(P.cone_profile(ring, beta + delta))
    bound = 1.01 * np.abs(expo) * (np.abs(delta**2 - w**2 / 4) / 3 + delta**4 / 10) + 1e-12  # + the δ⁴ term
    assert np.all(np.abs(got - expo) <= bound)
    assert P.cone_profile(ring, np.pi - 0.1) == 0.0  # backwards
    np.testing.assert_allclose(P.cone_profile(disc, np.array([0.0, beta - 1e-9, beta + 1e-9, 2.0])), [1, 1, 0, 0])
    assert np.allclose(disc.axis_b, [0, 0, 1])
    # soft edge: the hard disc blurred by a Gaussian of std σ across the edge (Φ of the offset)
    np.testing.assert_allclose(P.cone_profile(soft, beta + np.array([-2 * s, 0.0, s])), stats.norm.cdf([2.0, 0.0, -1.0]), atol=2e-4)


def test_grid_profile_lines_are_sheets_through_the_apex():
    pitch, width = math.radians(5.0), math.radians(0.4)
    g = P.make_grid("grid", [0.1, 0, 0], [1, 0, 0], [0, 0, -1], pitch=pitch, line_width=width,
                    half_angle_x=math.radians(30), half_angle_y=math.radians(20))
    ex, ey, ez = P.grid_frame(g.axis_b, g.up_b)
    np.testing.assert_allclose(np.stack([ex, ey, ez]) @ np.stack([ex, ey, ez]).T, np.eye(3), atol=1e-15)
    T = math.tan(pitch)
    # on the sheets X = i T (any Y inside the field): peak 1; FWHM: half a line width off a sheet, ½
    for i, Y in ((0, 0.1), (2, -0.2), (-3, 0.05)):
        d = i * T * ex + Y * ey + ez
        d /= np.linalg.norm(d)
        assert P.grid_profile(g, d) == pytest.approx(1.0, abs=1e-12)
        n_sheet = (ex - i * T * ez) / math.hypot(1.0, i * T)
        off = math.cos(width / 2) * d + math.sin(width / 2) * n_sheet  # rotate d off the sheet by w/2
        # (the Y-family sheet contributes nothing here)
        assert P.grid_profile(g, off) == pytest.approx(0.5, abs=1e-9)
    mid = 0.5 * T * ex + 0.37 * T * ey + ez
    assert P.grid_profile(g, mid / np.linalg.norm(mid)) < 1e-20
    outside = math.tan(math.radians(31)) * ex + ez
    assert P.grid_profile(g, outside / np.linalg.norm(outside)) == 0.0
    assert P.grid_profile(g, -ez) == 0.0


def test_projectors_in_world_rotates_apexes_and_axes():
    cones = [P.make_cone("a", [0.03, 0, 0], [1, 0, 0], 0.5, ring_width=0.01),
             P.make_cone("b", [0.07, 0.02, -0.01], [0.6, 0.8, 0], 0.3)]
    proj = P.Projectors.stack(cones)
    assert proj.names == ("a", "b") and proj.kinds == ("ring", "disc")
    q = quat.from_euler(0.3, -0.2, 1.1)
    p = np.array([1.0, 2.0, 3.0])
    w = P.projectors_in_world(proj, p, q)
    Rm = np.asarray(quat.rotation_matrix(q))
    for i, c in enumerate(cones):
        np.testing.assert_allclose(w.apex[i], p + Rm @ c.apex_b, atol=1e-15)
        np.testing.assert_allclose(w.axis[i], Rm @ c.axis_b, atol=1e-15)
    assert proj.cone(1).name == "b" and np.allclose(proj.cone(1).apex_b, cones[1].apex_b)
    with pytest.raises(ValueError, match="unique"):
        P.Projectors.stack([cones[0], cones[0]])


@pytest.mark.parametrize(
    ("kw", "match"),
    [(dict(half_angle=0.0), "half_angle"), (dict(half_angle=2.0), "half_angle"), (dict(ring_width=-0.1), "ring_width"),
     (dict(axis_b=[0, 0, 0]), "axis_b"), (dict(intensity_w_sr=-1.0), "intensity_w_sr"), (dict(exit_distance=2.0), "exit_distance")],
)
def test_bad_cone_fields_are_rejected_with_the_projector_name(kw, match):
    args = dict(apex_b=[0.03, 0, 0], axis_b=[1, 0, 0], half_angle=0.5)
    args.update(kw)
    with pytest.raises(ValueError, match=f"'near'.*{match}"):
        P.make_cone("near", args.pop("apex_b"), args.pop("axis_b"), args.pop("half_angle"), **args)


# ------------------------------------------------------------------------------ math helpers


def test_closed_form_quartic_matches_numpy_roots():
    rng = np.random.default_rng(3)
    p, q, r = rng.normal(0, 1.5, (3, 4000))
    q[:200] = 0.0  # biquadratics
    (l1, h1), (l2, h2) = R._quartic_negative(jnp.asarray(p), jnp.asarray(q), jnp.asarray(r))
    l1, h1, l2, h2 = map(np.asarray, (l1, h1, l2, h2))
    for i in range(len(p)):
        roots = np.roots([1.0, 0.0, p[i], q[i], r[i]])
        real = np.sort(roots[np.abs(roots.imag) < 1e-7].real)
        got = [(a, b) for a, b in ((l1[i], h1[i]), (l2[i], h2[i])) if a < b]
        want = [(real[0], real[1]), (real[2], real[3])] if len(real) == 4 else [(real[0], real[1])] if len(real) == 2 else []
        assert len(got) == len(want), (p[i], q[i], r[i], got, want)
        for (a, b), (c, d) in zip(got, want):
            assert abs(a - c) < 1e-9 * (1 + abs(c)) and abs(b - d) < 1e-9 * (1 + abs(d))


def test_cube_root_and_cos_third_series_accuracy():
    x = np.concatenate([np.logspace(-300, 300, 2001), [0.0, 1.0, 8.0]])
    np.testing.assert_allclose(np.asarray(R._cbrt_pos(jnp.asarray(x))), np.cbrt(x), rtol=5e-16)  # ≤ 2 ulp
    x32 = np.logspace(-30, 30, 501).astype(np.float32)
    np.testing.assert_allclose(np.asarray(R._cbrt_pos(jnp.asarray(x32))), np.cbrt(x32.astype(float)), rtol=2e-7)
    c = np.linspace(-1.0, 1.0, 20001)
    xi = np.sqrt(0.5 * (1.0 + c))
    np.testing.assert_allclose(np.asarray(R._cos_third(jnp.asarray(xi))), np.cos(np.arccos(c) / 3.0), atol=2e-9)


# ------------------------------------------------------------------------------ geometry


def sdf_exit(geom, origin, dirs, t_max, min_step=2e-5, n_bisect=64):
    """First t where the world's clearance turns negative along origin + t d: marched with the
    clearance (a lower bound of the distance in the water, so no wall is stepped over; the floor
    ``min_step`` passes the zero-clearance end planes of open joints) and bisected on the sign."""
    o, d = np.asarray(origin, float), np.asarray(dirs, float)
    t = np.zeros(len(d))
    lo, hi = np.zeros(len(d)), np.full(len(d), np.nan)
    active = np.ones(len(d), bool)
    while active.any():
        idx = np.flatnonzero(active)
        c = np.asarray(wg.clearance(geom, o + t[idx, None] * d[idx]))
        out = c < 0
        hi[idx[out]] = t[idx[out]]
        active[idx[out]] = False
        go = idx[~out]
        lo[go] = t[go]
        t[go] += np.maximum(c[~out], min_step)
        active &= t <= t_max
    ok = np.isfinite(hi)
    a, b = lo, np.where(ok, hi, 0.0)
    for _ in range(n_bisect):
        m = 0.5 * (a + b)
        inside = np.asarray(wg.clearance(geom, o + m[:, None] * d)) >= 0
        a, b = np.where(inside, m, a), np.where(inside, b, m)
    return np.where(ok, 0.5 * (a + b), np.nan)


_trace = jax.jit(lambda scene, o, d: R.trace(scene, o, tuple(d[:, i] for i in range(3))))


@jax.jit
def _trace_normals(scene, o, d):
    dw = tuple(d[:, i] for i in range(3))
    tr = R.trace(scene, o, dw)
    return tr, jnp.stack(R._normals(scene, o, dw, tr), axis=-1)

PLACES = [
    ("straight", (1.0, 0.02, 1.01)),
    ("straight", (0.03, 0.02, 1.01)),  # in front of the open end's dome
    ("channel", (1.98, 0.03, 0.97)),  # at the joint of the two boxes
    ("channel", (0.05, -0.02, 1.03)),  # at the flat end
    ("lab", (5.9, 0.02, 1.0)),  # entering the first (horizontal) bend
    ("lab", (6.05, 5.02, 1.01)),  # in the tee
    ("lab", (8.9, 5.01, 1.0)),  # in front of the 6 → 4 in reducer
    ("lab", (6.0, 10.0, 1.75)),  # between the two vertical bends of the drop
    ("lab", (12.0, 5.85, 2.5)),  # in the 160 → 300 mm expander
]


@pytest.mark.parametrize(("name", "centre"), PLACES)
def test_first_wall_hit_matches_marching_the_world_sdf(name, centre):
    geom, view = world(name), 0.6
    centre = np.asarray(centre)
    rng = np.random.default_rng(abs(hash((name, centre.tobytes()))) % 2**32)
    d = rng.normal(size=(150, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tr, normal = _trace_normals(scene_at(name, centre, view), jnp.asarray(centre), jnp.asarray(d))
    t, prim = np.asarray(tr.t), np.asarray(tr.primitive)
    assert np.all(np.asarray(tr.inside))
    t_sdf = sdf_exit(geom, centre, d, view + 0.05)
    near = t < view
    assert near.sum() > 130
    assert np.all(np.isfinite(t_sdf[near]))
    np.testing.assert_allclose(t[near], t_sdf[near], rtol=0, atol=1e-9)
    hits = centre + t[near, None] * d[near]
    q = wg.query(geom, hits)
    assert np.max(np.abs(np.asarray(q.clearance))) < 1e-12
    # the primitive reported is one whose own wall passes through the hit
    own = np.asarray(wg.primitive_clearances(geom, hits)["clearance"])[np.arange(len(hits)), prim[near]]
    assert np.max(np.abs(own)) < 1e-12
    # outward normals = the world query's −∇clearance where its winner is the primitive hit (away from
    # the box's edges, where the normal jumps)
    same = np.asarray(q.primitive) == prim[near]
    assert same.mean() > 0.5
    np.testing.assert_allclose(np.asarray(normal)[near][same], np.asarray(q.normal)[same], atol=1e-9)


def test_float32_trace_agrees_with_float64_to_a_micrometre():
    centre = np.array([5.9, 0.02, 1.0])
    scene = scene_at("lab", centre)
    rng = np.random.default_rng(7)
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t64 = np.asarray(_trace(scene, jnp.asarray(centre), jnp.asarray(d)).t)
    t32 = np.asarray(_trace(scene, jnp.asarray(centre), jnp.asarray(d, jnp.float32)).t, float)
    near = t64 < 0.6
    err = np.abs(t32[near] - t64[near])
    assert np.median(err) < 1e-7 and err.max() < 2e-6


def test_ring_in_straight_pipe_matches_ray_cylinder_and_the_cone():
    """Coaxial ring: hits equal rays.ray_cylinder's exit (a different code path), the ring sits at
    axial distance R/tan β from the apex, and E = I₀ P(θ) sin³θ / R² (cos i = sin θ, r = R / sin θ)."""
    centre = np.array([1.0, 0.0, 1.0])
    R_wc = look([1, 0, 0], [0, 0, 1])
    beta, width, I0 = math.radians(35.0), math.radians(0.5), 2.0
    apex = centre - np.array([0.02, 0, 0])
    cone = P.make_cone("far", apex, [1, 0, 0], beta, ring_width=width, intensity_w_sr=I0)
    bear = equidistant_bearings(121, 121, 45.0, math.radians(85))
    fr = frame(scene_at("straight", centre), bear, R_wc, centre, light_of(cone), optics())
    ok = np.asarray(fr.primitive) >= 0
    b = bear[0][ok] @ R_wc.T
    _, t_cyl, _, v = rays.ray_cylinder(centre, b, np.array([0, 0, 1.0]), np.array([1.0, 0, 0]), 0.08)
    assert np.all(v)
    np.testing.assert_allclose(np.asarray(fr.distance)[ok], t_cyl, rtol=0, atol=1e-12)
    hit = np.asarray(fr.hit)[ok]
    w = hit - apex
    r = np.linalg.norm(w, axis=1)
    theta = np.arccos(w[:, 0] / r)
    sin_dev = np.sin(theta - beta)
    prof = np.exp(-math.log(2) * sin_dev**2 / math.sin(width / 2) ** 2)
    E = np.asarray(fr.irradiance)[ok]
    np.testing.assert_allclose(E, I0 * prof * np.sin(theta) ** 3 / 0.08**2, rtol=1e-10, atol=1e-12 * E.max())
    on_ring = np.abs(theta - beta) < width / 4
    assert on_ring.sum() > 30
    np.testing.assert_allclose(w[on_ring, 0], 0.08 / np.tan(theta[on_ring]), rtol=1e-10)
    brightest = np.argsort(-E)[:30]
    assert np.all(np.abs(w[brightest, 0] - 0.08 / math.tan(beta)) < 0.08 / math.sin(beta) ** 2 * width / 2)


def test_disc_on_a_plane_lights_a_circle_with_cos_cubed_falloff():
    """A disc at normal incidence on a channel wall: spot radius d tan β, centre E = I₀/d²,
    E = I₀ cos³θ / d² inside, 0 outside (pinhole camera at the apex looking at the wall)."""
    centre = np.array([1.0, 0.0, 1.0])  # on the channel axis; the east wall is at y = 0.08
    R_wc = look([0, 1, 0], [0, 0, 1])
    beta, I0, d = math.radians(15.0), 0.7, 0.08
    cone = P.make_cone("disc", centre, [0, 1, 0], beta, intensity_w_sr=I0)
    fr = frame(scene_at("channel", centre), pinhole_bearings(97, 97, 120.0), R_wc, centre, light_of(cone), optics())
    hit, E = np.asarray(fr.hit), np.asarray(fr.irradiance)
    assert np.all(np.asarray(fr.primitive) >= 0)
    np.testing.assert_allclose(hit[..., 1], 0.08, atol=1e-15)
    np.testing.assert_allclose(np.asarray(fr.normal)[..., 1], 1.0, atol=1e-15)
    rho = np.hypot(hit[..., 0] - 1.0, hit[..., 2] - 1.0)
    assert E[48, 48] == pytest.approx(I0 / d**2, rel=1e-12)  # the central pixel looks at the spot centre
    edge = d * math.tan(beta)
    lit = E > 0
    assert rho[lit].max() < edge < rho[~lit].min()
    assert edge - rho[lit].max() < 1e-3 and rho[~lit].min() - edge < 1e-3  # within a pixel footprint
    cos_t = d / np.hypot(d, rho)
    np.testing.assert_allclose(E[lit], I0 * cos_t[lit] ** 3 / d**2, rtol=1e-12)


def test_grid_lines_on_a_plane_are_straight_and_equally_spaced():
    """A grid slide at normal incidence on a channel wall at d: its sheets X = i tan(pitch) meet the
    plane in the straight lines Δx = i tan(pitch) d (and likewise up the wall); E = I₀ P cos i / r²
    with P the grid profile (NumPy path, body-frame grid)."""
    centre = np.array([1.0, 0.0, 1.0])
    R_wc = look([0, 1, 0], [0, 0, 1])
    pitch, width, d, I0 = math.radians(4.0), math.radians(0.6), 0.08, 0.3
    grid = P.make_grid("grid", centre, [0, 1, 0], [0, 0, -1], pitch=pitch, line_width=width,
                       half_angle_x=math.radians(18), half_angle_y=math.radians(12), intensity_w_sr=I0)
    light = P.projectors_in_world(P.Projectors.stack([], grid=grid), np.zeros(3), IDENTITY_Q)
    fr = frame(scene_at("channel", centre), pinhole_bearings(97, 97, 120.0), R_wc, centre, light, optics())
    hit, E = np.asarray(fr.hit).reshape(-1, 3), np.asarray(fr.irradiance).ravel()
    w = hit - centre
    r = np.linalg.norm(w, axis=1)
    w /= r[:, None]
    prof = P.grid_profile(grid, w)
    np.testing.assert_allclose(E, I0 * prof * w[:, 1] / r**2, rtol=1e-10, atol=1e-12 * E.max())
    T = math.tan(pitch)
    X, Y = (hit[:, 0] - 1.0) / d, -(hit[:, 2] - 1.0) / d  # slide coordinates on the wall plane
    peak = prof > 0.3  # within 1.3 half-widths of a sheet: on the wall, |X − iT| < 1.3 (w/2) (1 + X² + Y²)
    off_x = np.abs(X - T * np.round(X / T))
    off_y = np.abs(Y - T * np.round(Y / T))
    assert np.all(np.minimum(off_x, off_y)[peak] < 1.3 * 0.5 * width * (1 + X[peak] ** 2 + Y[peak] ** 2))
    lines_x = set(np.round(X[peak & (off_x < off_y)] / T).astype(int))
    assert lines_x >= set(range(-4, 5))  # tan(18°)/tan(4°) = 4.6 sheets each side inside the field
    assert np.all(prof[(np.abs(X) > math.tan(math.radians(19))) | (np.abs(Y) > math.tan(math.radians(13)))] < 1e-6)


def test_inverse_square_and_beer_lambert_by_ratios_of_renders():
    R_wc = look([0, 1, 0], [0, 0, 1])
    bear = pinhole_bearings(97, 97, 120.0)
    beta = math.radians(15.0)
    # inverse square: the same disc at 80 mm and at 50 mm from the wall, spot centres
    E = []
    for y in (0.0, 0.03):
        c = np.array([1.0, y, 1.0])
        fr = frame(scene_at("channel", c), bear, R_wc, c, light_of(P.make_cone("disc", c, [0, 1, 0], beta)), optics())
        E.append(float(fr.irradiance[48, 48]))
    assert E[0] / E[1] == pytest.approx((0.05 / 0.08) ** 2, rel=1e-12)
    # Beer–Lambert on both legs: projector → wall (beyond the exit) and wall → camera
    c = np.array([1.0, 0.0, 1.0])
    apex = c + np.array([0.0, -0.01, 0.004])
    cone = P.make_cone("disc", apex, [0, 1, 0.1], math.radians(25.0), exit_distance=0.015)
    sig = []
    for turb in (0.0, 3.0):
        fr = frame(scene_at("channel", c), bear, R_wc, c, light_of(cone), optics(turbidity_per_m=turb, water_absorption_per_m=0.0092))
        sig.append(np.asarray(fr.signal))
    lit = sig[0] > 0
    assert lit.sum() > 500
    hit = np.asarray(fr.hit)[lit]
    path = (np.linalg.norm(hit - apex, axis=1) - 0.015) + np.asarray(fr.distance)[lit]
    np.testing.assert_allclose(sig[1][lit] / sig[0][lit], np.exp(-3.0 * path), rtol=1e-11)


def test_lambertian_radiance_and_sensor_gain_scale_the_signal():
    centre = np.array([1.0, 0.0, 1.0])
    R_wc = look([0, 1, 0], [0, 0, 1])
    cone = P.make_cone("disc", centre, [0, 1, 0], math.radians(15.0), intensity_w_sr=0.7)
    k = R.sensor_gain(2e-3, 0.6, 1.5e-3, 1e-4, 450.0)
    photon = 6.62607015e-34 * 299792458.0 / 450e-9
    assert k == pytest.approx(2e-3 * 0.6 * math.pi * 1.5e-3**2 / 4 * 1e-4 / photon, rel=1e-12)
    opt = optics(k_sensor=k, wall_reflectance=0.3, filter_gain=0.8, ambient_e=5.0, dark_e=2.0, water_absorption_per_m=0.0092)
    fr = frame(scene_at("channel", centre), pinhole_bearings(97, 97, 120.0), R_wc, centre, light_of(cone), opt)
    E, t = np.asarray(fr.irradiance), np.asarray(fr.distance)
    expect = k * 0.8 * 0.3 / math.pi * E * np.exp(-0.0092 * t) + 7.0
    np.testing.assert_allclose(np.asarray(fr.signal), expect, rtol=1e-12)


def test_camera_model_and_render_camera_in_the_pipe():
    from mauv.perception import camera as cam_mod

    cam = cam_mod.make_camera(model="fisheye", width=80, height=60, fx=16.25, fy=16.25, cx=39.5, cy=29.5,
                              max_field_angle=math.radians(100), dist=[0.02, -0.005, 0.001, 0.0],
                              R_bc=[[0, 0, 1], [1, 0, 0], [0, 1, 0]], t_bc=[0.085, 0, 0])
    p, q = np.array([1.0, 0.01, 1.005]), quat.from_euler(0.1, 0.05, -0.03)
    proj = P.Projectors.stack([P.make_cone("near", [0.03, 0, 0], [1, 0, 0], math.radians(50), ring_width=math.radians(0.5))])
    R_wc, c = cam_mod.camera_pose_world(cam, p, q)
    scene = scene_at("straight", np.asarray(c))
    fr = R.render_camera(cam, scene, p, q, proj, optics(), jax.random.key(0))
    bear, valid = cam_mod.pixel_bearings(cam)
    ok = np.asarray(fr.primitive) >= 0
    assert ok.sum() > 0.5 * np.asarray(valid).sum() and not np.any(ok & ~np.asarray(valid))
    d = np.asarray(bear)[ok] @ np.asarray(R_wc).T
    _, t_cyl, _, v = rays.ray_cylinder(np.asarray(c), d, np.array([0, 0, 1.0]), np.array([1.0, 0, 0]), 0.08)
    np.testing.assert_allclose(np.asarray(fr.distance)[ok], t_cyl, atol=1e-12)
    assert float(fr.irradiance.max()) > 0.0


# ------------------------------------------------------------------------------ shadows


def test_shadows_darken_exactly_the_points_the_light_cannot_reach():
    """Camera in the lab's tee looking west down the main line, projector 0.2 m up the branch: the
    branch's rim hides part of the main pipe from it. A wall point is lit iff the segment apex → point
    stays in the water (the world SDF sampled along it)."""
    geom = world("lab")
    centre = np.array([6.0, 5.0, 1.0])
    R_wc = look([0, -1, 0], [0, 0, 1])
    apex = np.array([6.2, 5.0, 1.0])
    cone = P.make_cone("wide", apex, [-1, -1, 0], math.radians(70.0))
    bear = pinhole_bearings(64, 48, 30.0)
    scene = scene_at("lab", centre)
    lit_all = np.asarray(frame(scene, bear, R_wc, centre, light_of(cone), optics()).irradiance) > 0
    fr = frame(scene, bear, R_wc, centre, light_of(cone), optics(shadows=True))
    lit = np.asarray(fr.irradiance) > 0
    assert not np.any(lit & ~lit_all)
    shadowed = lit_all & ~lit
    assert shadowed.sum() > 200 and lit.sum() > 200
    hit = np.asarray(fr.hit)
    s = np.linspace(0.0, 1.0, 400)[1:-1]

    def min_clearance(points):
        seg = apex + s[None, :, None] * (points[:, None, :] - apex)
        return np.asarray(wg.clearance(geom, seg)).min(axis=1)

    assert np.all(min_clearance(hit[lit]) > -1e-9)
    assert np.all(min_clearance(hit[shadowed]) < 0)


# ------------------------------------------------------------------------------ sensor


_sensor = jax.jit(R.sensor)


def flat_image(opt, mean, key=1, shape=(480, 640)):
    return np.asarray(_sensor(opt, jnp.full(shape, mean), jax.random.key(key))).astype(float)


@pytest.mark.parametrize("rng_kind", ["hash", "threefry"])
@pytest.mark.parametrize("shot", ["gaussian", "poisson"])
def test_flat_field_noise_has_shot_plus_read_variance(rng_kind, shot):
    lam, sig_r, g, black = 400.0, 6.0, 0.25, 100.0
    opt = R.make_optics(k_sensor=1.0, read_noise_e=sig_r, full_well_e=1e6, gain_dn_per_e=g, black_level_dn=black,
                        bits=16, shot_noise=shot, rng=rng_kind)
    x = flat_image(opt, lam).ravel()
    N = x.size
    var = g * g * (lam + sig_r**2) + 1.0 / 12.0  # shot + read noise, plus rounding to DN
    assert abs(x.mean() - (g * lam + black)) < 5.0 * math.sqrt(var / N)
    chi = (N - 1) * x.var(ddof=1) / var
    assert stats.chi2.ppf(1e-5, N - 1) < chi < stats.chi2.ppf(1 - 1e-5, N - 1)
    a = x.reshape(480, 640) - x.mean()
    for lag in (a[:, 1:] * a[:, :-1], a[1:, :] * a[:-1, :]):  # neighbouring pixels are independent
        assert abs(lag.mean() / a.var()) < 5.0 / math.sqrt(lag.size)


def test_hash_normals_are_standard_normal_and_key_dependent():
    z0, z1 = (np.asarray(z, float).ravel() for z in R.hash_normals(jax.random.key(5), (480, 640)))
    for z in (z0, z1):
        assert stats.kstest(z, "norm").pvalue > 1e-4
    assert abs(np.corrcoef(z0, z1)[0, 1]) < 5.0 / math.sqrt(z0.size)
    other = np.asarray(R.hash_normals(jax.random.key(6), (480, 640))[0], float).ravel()
    assert abs(np.corrcoef(z0, other)[0, 1]) < 5.0 / math.sqrt(z0.size)


def test_poisson_shot_noise_has_poisson_counts_at_low_light():
    lam = 2.5
    opt = R.make_optics(k_sensor=1.0, read_noise_e=0.0, full_well_e=1e6, gain_dn_per_e=1.0, bits=8, shot_noise="poisson")
    x = flat_image(opt, lam).ravel().astype(int)
    k = np.arange(9)
    observed = np.array([np.sum(x == i) for i in k] + [np.sum(x > k[-1])])
    expected = x.size * np.append(stats.poisson.pmf(k, lam), stats.poisson.sf(k[-1], lam))
    chi = np.sum((observed - expected) ** 2 / expected)
    assert chi < stats.chi2.ppf(1 - 1e-5, len(observed) - 1)


@pytest.mark.parametrize("bits", [8, 16])
def test_saturation_and_clipping_of_8_and_16_bit_output(bits):
    top = 2**bits - 1
    # the ADC clips: a gain that maps the full well beyond the top code
    adc = R.make_optics(k_sensor=1.0, read_noise_e=20.0, full_well_e=5000.0, bits=bits, gain_dn_per_e=1.5 * top / 5000.0)
    img = _sensor(adc, jnp.full((64, 64), 1e7), jax.random.key(0))
    assert img.dtype == (np.uint8 if bits == 8 else np.uint16)
    assert np.all(np.asarray(img) == top)
    # the pixel clips: the default gain maps the full well to the top code; read noise acts after the
    # full-well clip, so a saturated pixel reads FW·g ± σ_r·g
    fw = R.make_optics(k_sensor=1.0, read_noise_e=20.0, full_well_e=5000.0, bits=bits)
    assert float(fw.gain_dn_per_e) * 5000.0 == pytest.approx(top)
    sat = np.asarray(_sensor(fw, jnp.full((256, 256), 1e7), jax.random.key(1)), float)
    g = float(fw.gain_dn_per_e)
    assert sat.max() == top and np.all(sat >= top - 6 * 20 * g - 1)
    assert abs(sat.mean() - (top - 20 * g / math.sqrt(2 * math.pi))) < 0.05 * top / 255 + 0.05  # E[min(FW·g + σz, top)]
    dark = np.asarray(_sensor(fw, jnp.zeros((64, 64)), jax.random.key(0)))
    assert dark.min() == 0 and dark.max() < top // 2  # negative read-noise values clip at 0, never wrap


def test_flat_field_end_to_end_and_bright_ring_saturates():
    centre = np.array([1.0, 0.0, 1.0])
    R_wc = look([1, 0, 0], [0, 0, 1])
    bear = equidistant_bearings(121, 121, 45.0, math.radians(85))
    scene = scene_at("straight", centre)
    dark_cone = P.make_cone("off", centre - [0.02, 0, 0], [1, 0, 0], math.radians(35.0), ring_width=0.01, intensity_w_sr=0.0)
    opt = R.make_optics(k_sensor=1.0, ambient_e=150.0, dark_e=50.0, read_noise_e=4.0, full_well_e=1e5,
                        gain_dn_per_e=0.5, bits=16)
    x = np.asarray(frame(scene, bear, R_wc, centre, light_of(dark_cone), opt).image, float).ravel()
    var = 0.25 * (200.0 + 16.0) + 1 / 12
    assert abs(x.mean() - 100.0) < 5 * math.sqrt(var / x.size)
    assert stats.chi2.ppf(1e-5, x.size - 1) < (x.size - 1) * x.var(ddof=1) / var < stats.chi2.ppf(1 - 1e-5, x.size - 1)
    bright = P.make_cone("on", centre - [0.02, 0, 0], [1, 0, 0], math.radians(35.0), ring_width=0.01, intensity_w_sr=1.0)
    fr = frame(scene, bear, R_wc, centre, light_of(bright), R.make_optics(k_sensor=1e5, full_well_e=1e4, read_noise_e=0.0))
    img = np.asarray(fr.image)
    assert img.dtype == np.uint8 and img.max() == 255
    assert np.all(img[np.asarray(fr.signal) > 2e4] == 255)


# ------------------------------------------------------------------------------ jit, vmap


def test_one_compile_across_poses_and_vmap_equals_single_frames():
    geom = world("straight")
    cap = capacity("straight", 0.6)
    proj = P.Projectors.stack([P.make_cone("near", [0.03, 0, 0], [1, 0, 0], math.radians(50), ring_width=math.radians(0.5)),
                               P.make_cone("far", [0.045, 0, 0], [1, 0, 0], math.radians(35), ring_width=math.radians(0.5))])
    R_bc, t_bc = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0.0]]), np.array([0.085, 0, 0])
    bear = equidistant_bearings(48, 36, 12.0, math.radians(100))
    opt = R.make_optics(k_sensor=1e3, full_well_e=1e4, ambient_e=10.0)
    frames, args = [], []
    for i, (x, yaw) in enumerate(((1.0, 0.0), (1.5, 0.05), (2.2, -0.04))):
        p, q = np.array([x, 0.01 * i, 1.0]), quat.from_euler(0.0, 0.02 * i, yaw)
        Rb = np.asarray(quat.rotation_matrix(q))
        R_wc, c = Rb @ R_bc, p + Rb @ t_bc
        light = P.projectors_in_world(proj, p, q)
        scene = R.select_scene(geom, c, 0.6, cap)
        frames.append(frame(scene, bear, R_wc, c, light, opt, key=i))
        args.append((scene, jnp.asarray(R_wc), jnp.asarray(c), light, jax.random.key(i)))
        if i == 0:
            size = R.compiled_render()._cache_size()
    assert R.compiled_render()._cache_size() == size
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *args)
    batch = jax.vmap(lambda s, Rw, c, l, k: R.render(s, jnp.asarray(bear[0]), Rw, c, l, opt, k, valid=jnp.asarray(bear[1])))(*stacked)
    for i, fr in enumerate(frames):
        np.testing.assert_array_equal(np.asarray(batch.image[i]), np.asarray(fr.image))
        np.testing.assert_allclose(np.asarray(batch.signal[i]), np.asarray(fr.signal), rtol=1e-12)
        np.testing.assert_array_equal(np.asarray(batch.primitive[i]), np.asarray(fr.primitive))


def test_scene_selection_and_capacity():
    geom = world("lab")
    cap = R.scene_capacity(geom, 0.6)
    assert cap.arc >= 2 and cap.cone == 1 and cap.box == 0  # the drop: two bends within 0.6 m
    scene = R.select_scene(geom, np.array([5.9, 0.0, 1.0]), 0.6, cap)
    assert int(np.sum(scene.arc.valid)) == 1 and int(np.sum(scene.cone.valid)) == 0
    with pytest.raises(ValueError, match="capacity.arc = 0"):
        R.select_scene(geom, np.array([5.9, 0.0, 1.0]), 0.6, R.SceneCapacity(straight=3))
    with pytest.raises(ValueError, match="view_range"):
        R.select_scene(geom, np.zeros(3), -1.0, cap)


# ------------------------------------------------------------------------------ validation

A_HULL, B_HULL = 0.085, 0.060
R_FWD = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0.0]])
T_CAM = np.array([0.085, 0, 0])


def shell_distance(apex, axis, beta):
    """Distance along a generator from the apex to the hull spheroid (the apex inside it)."""
    g = np.cos(beta) * np.asarray(axis) + np.sin(beta) * np.array([0, 1.0, 0])
    a, b = A_HULL, B_HULL
    A = (g[0] / a) ** 2 + (g[1] ** 2 + g[2] ** 2) / b**2
    B = 2 * apex[0] * g[0] / a**2
    C = (apex[0] / a) ** 2 - 1
    return (-B + math.sqrt(B * B - 4 * A * C)) / (2 * A)


def test_spheroid_depth_against_dense_sampling():
    rng = np.random.default_rng(0)
    pts2 = np.vstack([rng.uniform([-0.12, 0], [0.12, 0.09], (400, 2)), [[0.03, 0.0], [0.0, 0.0], [0.1, 0.0], [0.0, 0.02]]])
    th = np.linspace(0, np.pi, 20_001)
    curve = np.stack([A_HULL * np.cos(th), B_HULL * np.sin(th)], 1)
    dist = np.hypot(pts2[:, :1] - curve[:, 0], pts2[:, 1:] - curve[:, 1])
    brute = []
    for (x, y), i in zip(pts2, np.argmin(dist, axis=1)):  # refine the nearest sample by a 1-D minimisation
        f = lambda t, x=x, y=y: math.hypot(x - A_HULL * math.cos(t), y - B_HULL * math.sin(t))
        res = optimize.minimize_scalar(f, bounds=(th[max(i - 2, 0)], th[min(i + 2, len(th) - 1)]), method="bounded",
                                       options={"xatol": 1e-13})
        brute.append(min(res.fun, dist[len(brute), i]))
    brute = np.array(brute)
    pts = np.c_[pts2[:, 0], 0.6 * pts2[:, 1], -0.8 * pts2[:, 1]]
    depth = R.spheroid_depth(pts, A_HULL, B_HULL)
    np.testing.assert_allclose(np.abs(depth), brute, atol=1e-9)
    assert np.all((depth > 0) == ((pts2[:, 0] / A_HULL) ** 2 + (pts2[:, 1] / B_HULL) ** 2 < 1))


def test_projector_visibility_accepts_the_pipe_rig_and_rejects_bad_geometry():
    for name, x, beta in (("near", 0.030, 50.0), ("far", 0.045, 35.0)):
        beta = math.radians(beta)
        s = shell_distance(np.array([x, 0, 0]), [1, 0, 0], beta)
        cone = P.make_cone(name, [x, 0, 0], [1, 0, 0], beta, ring_width=math.radians(0.5), exit_distance=s)
        R.check_projector_visibility(cone, R_bc=R_FWD, t_bc=T_CAM, hull_a=A_HULL, hull_b=B_HULL, max_field_angle=math.radians(100))
        buried = P.make_cone(name, [x, 0, 0], [1, 0, 0], beta, ring_width=math.radians(0.5))
        with pytest.raises(ValueError, match=f"'{name}'.*cannot leave the hull"):
            R.check_projector_visibility(buried, R_bc=R_FWD, t_bc=T_CAM, hull_a=A_HULL, hull_b=B_HULL, max_field_angle=math.radians(100))
    back = P.make_cone("back", [-0.07, 0, 0], [-1, 0, 0], math.radians(30), exit_distance=0.02)
    with pytest.raises(ValueError, match="'back'.*camera cannot see"):
        R.check_projector_visibility(back, R_bc=R_FWD, t_bc=T_CAM, hull_a=A_HULL, hull_b=B_HULL, max_field_angle=math.radians(100))
    s = shell_distance(np.array([0.03, 0, 0]), [1, 0, 0], math.radians(50))
    near = P.make_cone("near", [0.03, 0, 0], [1, 0, 0], math.radians(50), exit_distance=s)
    with pytest.raises(ValueError, match="camera cannot see"):  # a narrow camera misses the 50° ring close by
        R.check_projector_visibility(near, R_bc=R_FWD, t_bc=T_CAM, hull_a=A_HULL, hull_b=B_HULL,
                                     in_view=lambda b: b[:, 2] > math.cos(math.radians(10)), max_range=0.1)
