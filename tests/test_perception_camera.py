"""Camera models against OpenCV (projectPoints, fisheye.projectPoints, undistortPointsIter,
fisheye.undistortPoints), closed forms (equidistant r = fθ, Snell's law, paraxial flat-port
magnification n), root finding by SciPy, and jit/vmap against NumPy."""

from __future__ import annotations

import math

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydantic import Field
from scipy.optimize import brentq

from mauv.core import quaternion as quat
from mauv.io.config import ConfigError, StrictModel, load_toml
from mauv.perception import camera as C

DEG = math.pi / 180.0
R_FORWARD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""Contract mount: camera looks along body x, image right = body y, image down = body z."""
OPENCV_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-16)
FISHEYE_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-15)
"""cv::fisheye::undistortPoints marks points it did not converge on with -1e6; 1e-16 is below its
reach on some points, 1e-15 is met everywhere."""


def rig_fisheye(**kw):
    """The lead's r1_pipe camera (perception contract)."""
    args = dict(
        model="fisheye", width=640, height=480, fx=130.0, fy=130.0, cx=319.5, cy=239.5,
        dist=[0.02, -0.005, 0.001, 0.0], max_field_angle=100 * DEG, R_bc=R_FORWARD, t_bc=[0.085, 0.0, 0.0],
    )
    args.update(kw)
    return C.make_camera(**args)


def pinhole(**kw):
    """A typical wide pinhole calibration with all five Brown–Conrady coefficients (anisotropic)."""
    args = dict(
        model="pinhole", width=640, height=480, fx=500.0, fy=505.0, cx=322.3, cy=236.8,
        dist=[-0.28, 0.07, 1.2e-3, -7e-4, -0.01], max_field_angle=50 * DEG,
    )
    args.update(kw)
    return C.make_camera(**args)


FISH = rig_fisheye()
PIN = pinhole()


def bearings_at(theta, phi):
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)


def random_bearings(rng, n, theta_max):
    # uniform in solid angle on the cap θ ≤ θ_max
    cos_t = rng.uniform(math.cos(theta_max), 1.0, n)
    return bearings_at(np.arccos(cos_t), rng.uniform(-math.pi, math.pi, n))


def theta_of(b):
    return np.arctan2(np.hypot(b[..., 0], b[..., 1]), b[..., 2])


# ------------------------------------------------------------------------------- OpenCV: forward


@settings(max_examples=15, deadline=None)
@given(
    k1=st.floats(-0.35, 0.1), k2=st.floats(-0.05, 0.15), p1=st.floats(-2e-3, 2e-3),
    p2=st.floats(-2e-3, 2e-3), k3=st.floats(-0.05, 0.05), seed=st.integers(0, 2**31),
)
def test_pinhole_projection_matches_opencv(k1, k2, p1, p2, k3, seed):
    try:
        cam = pinhole(dist=[k1, k2, p1, p2, k3], max_field_angle=40 * DEG)
    except ValueError:
        assume(False)
    rng = np.random.default_rng(seed)
    pts = random_bearings(rng, 500, 40 * DEG) * rng.uniform(0.05, 5.0, (500, 1))
    uv, valid = C.project_points(cam, pts)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), C.intrinsic_matrix(cam), cam.dist)
    assert valid.all()
    assert np.max(np.abs(uv - ref[:, 0])) < 1e-6


@settings(max_examples=15, deadline=None)
@given(
    k=st.tuples(st.floats(-0.05, 0.05), st.floats(-0.01, 0.01), st.floats(-2e-3, 2e-3), st.floats(-2e-4, 2e-4)),
    seed=st.integers(0, 2**31),
)
def test_fisheye_projection_matches_opencv_below_90_deg(k, seed):
    try:
        cam = rig_fisheye(dist=list(k), fx=131.0, fy=129.0, cx=318.0, cy=241.0)
    except ValueError:
        assume(False)
    rng = np.random.default_rng(seed)
    pts = random_bearings(rng, 500, 89.9 * DEG) * rng.uniform(0.05, 5.0, (500, 1))
    uv, valid = C.project_points(cam, pts)
    ref, _ = cv2.fisheye.projectPoints(pts[:, None, :], np.zeros(3), np.zeros(3), C.intrinsic_matrix(cam), cam.dist)
    assert valid.all()
    assert np.max(np.abs(uv - ref[:, 0])) < 1e-6


# ------------------------------------------------------------------------------ OpenCV: inverse


def test_pinhole_unprojection_matches_opencv_undistort_points_iter():
    rng = np.random.default_rng(1)
    uv = rng.uniform([-0.5, -0.5], [639.5, 479.5], (3000, 2))
    b, valid = C.unproject(PIN, uv)
    assert valid.all()
    ref = cv2.undistortPointsIter(uv[:, None, :], C.intrinsic_matrix(PIN), PIN.dist, None, None, OPENCV_CRITERIA)[:, 0]
    np.testing.assert_allclose(b[:, :2] / b[:, 2:], ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.linalg.norm(b, axis=-1), 1.0, atol=1e-15)
    # the Newton solution is converged: OpenCV's forward map gives the pixel back to 1e-9 px
    # (1e-9 px / f ≈ 2e-12 in normalised coordinates)
    back, _ = cv2.projectPoints(b, np.zeros(3), np.zeros(3), C.intrinsic_matrix(PIN), PIN.dist)
    assert np.max(np.abs(back[:, 0] - uv)) < 1e-9
    # ... and in normalised coordinates (K = I) the Newton residual is below 1e-12
    normalised, _ = cv2.projectPoints(b, np.zeros(3), np.zeros(3), np.eye(3), PIN.dist)
    target = (uv - [PIN.cx, PIN.cy]) / [PIN.fx, PIN.fy]
    assert np.max(np.abs(normalised[:, 0] - target)) < 1e-12


def test_fisheye_unprojection_matches_opencv_where_it_is_valid():
    """cv::fisheye::undistortPoints clamps θ_d to π/2 and returns x/z, so it is only usable below
    θ_d = π/2 (θ ≈ 87° for this lens); there we agree with it."""
    rng = np.random.default_rng(2)
    b_true = random_bearings(rng, 3000, 86 * DEG)
    uv, _ = C.project(FISH, b_true)
    b, valid = C.unproject(FISH, uv)
    assert valid.all()
    ref = cv2.fisheye.undistortPoints(uv[:, None, :], C.intrinsic_matrix(FISH), FISH.dist, criteria=FISHEYE_CRITERIA)[:, 0]
    np.testing.assert_allclose(b[:, :2] / b[:, 2:], ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b, b_true, atol=1e-13)


# ----------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("cam", [FISH, PIN, pinhole(medium="flat_port"), rig_fisheye(medium="flat_port")],
                         ids=["fisheye", "pinhole", "pinhole-flat", "fisheye-flat"])
def test_every_pixel_round_trips(cam):
    b, valid = C.pixel_bearings(cam)
    assert b.shape == (cam.height, cam.width, 3) and valid.shape == (cam.height, cam.width)
    assert valid.mean() > 0.3
    uv, ok = C.project(cam, b[valid])
    assert ok.all()
    grid = C.pixel_grid(cam)[valid]
    err = np.max(np.abs(uv - grid), axis=-1)
    if cam.medium == "flat_port":
        # the port is ill-conditioned near grazing incidence inside the camera (dθ_a/dθ_w ∝ 1/cos θ_a);
        # the 1e-9 px round trip holds to θ_a = 89°, and the rest stays well below 1e-6 px
        b_air, _ = C.refract_water_to_air(b[valid], cam.n_water)
        well = theta_of(b_air) <= 89 * DEG
        assert well.mean() > 0.9
        assert np.max(err[~well], initial=0.0) < 1e-6
        err = err[well]
    assert np.max(err) < 1e-9
    np.testing.assert_allclose(np.linalg.norm(b, axis=-1), 1.0, atol=1e-14)


@settings(max_examples=30, deadline=None)
@given(theta=st.floats(0.0, 100 * DEG), phi=st.floats(-math.pi, math.pi))
def test_fisheye_bearing_round_trip_property(theta, phi):
    b = bearings_at(np.array(theta), np.array(phi))
    uv, ok = C.project(FISH, b)
    b2, ok2 = C.unproject(FISH, uv)
    assert ok and ok2
    np.testing.assert_allclose(b2, b, atol=1e-12)
    uv2, _ = C.project(FISH, b2)
    assert np.max(np.abs(uv2 - uv)) < 1e-9


@settings(max_examples=12, deadline=None)
@given(
    k=st.tuples(st.floats(-0.08, 0.08), st.floats(-0.03, 0.03), st.floats(-5e-3, 5e-3), st.floats(-5e-4, 5e-4)),
    fov=st.floats(60.0, 179.0),
)
def test_fisheye_unprojection_is_right_or_flagged(k, fov):
    """For any lens accepted at construction, every pixel unprojects to a bearing that reprojects to
    it (< 1e-9 px) or is flagged invalid; inside the image circle of the field limit all are valid."""
    try:
        cam = rig_fisheye(dist=list(k), max_field_angle=fov * DEG, fx=90.0, fy=90.0)
    except ValueError:
        assume(False)
    rng = np.random.default_rng(7)
    uv = rng.uniform([-0.5, -0.5], [639.5, 479.5], (4000, 2))
    b, valid = C.unproject(cam, uv)
    back, ok = C.project(cam, b[valid])
    assert ok.all()
    assert np.max(np.abs(back - uv[valid]), initial=0.0) < 1e-9
    kk = np.asarray(k)
    th = fov * DEG
    r_limit = 90.0 * th * (1 + kk[0] * th**2 + kk[1] * th**4 + kk[2] * th**6 + kk[3] * th**8)
    r = np.hypot(uv[:, 0] - 319.5, uv[:, 1] - 239.5)
    assert valid[r < r_limit * (1 - 1e-9)].all() and not valid[r > r_limit * (1 + 1e-9)].any()


def test_nearly_singular_lens_is_right_or_flagged():
    """θ_d = θ(1 − 0.05 θ⁴) is flat at θ* = 2^½ rad (dθ_d/dθ = 1 − 0.25 θ⁴); with the limit 1e-6 rad
    below θ*, Newton alone converges only linearly at the rim. Every pixel inside the limit circle
    r = f θ*(1 − 0.05 θ*⁴) still comes out valid and exact; none beyond it is valid."""
    th_star = math.sqrt(2.0)
    cam = rig_fisheye(dist=[0.0, -0.05, 0.0, 0.0], max_field_angle=th_star - 1e-6, fx=150.0, fy=150.0)
    b, valid = C.pixel_bearings(cam)
    back, ok = C.project(cam, b[valid])
    assert ok.all() and np.max(np.abs(back - C.pixel_grid(cam)[valid])) < 1e-9
    r = np.hypot(*(C.pixel_grid(cam) - [319.5, 239.5]).transpose(2, 0, 1))
    r_limit = 150.0 * th_star * (1 - 0.05 * th_star**4)
    assert valid[r < r_limit - 1e-6].all() and not valid[r > r_limit + 1e-6].any()


def test_fisheye_beyond_90_deg_round_trips_where_opencv_folds():
    rng = np.random.default_rng(3)
    theta = rng.uniform(90.0001 * DEG, 100 * DEG, 500)
    b = bearings_at(theta, rng.uniform(-math.pi, math.pi, 500))
    uv, valid = C.project(FISH, b)
    assert valid.all() and (b[:, 2] < 0).all()
    b2, ok = C.unproject(FISH, uv)
    assert ok.all()
    np.testing.assert_allclose(b2, b, atol=1e-12)
    # the image radius keeps growing with θ (Kannala–Brandt, checked by direct evaluation)
    k = FISH.dist
    td = theta * (1 + k[0] * theta**2 + k[1] * theta**4 + k[2] * theta**6 + k[3] * theta**8)
    np.testing.assert_allclose(np.hypot(uv[:, 0] - 319.5, uv[:, 1] - 239.5), 130.0 * td, rtol=1e-13)
    # OpenCV's atan(r) on (x/z, y/z) folds θ onto 180° − θ and flips the azimuth: its answer is our
    # projection of −b, tens of pixels away from the right one — why the bearing form is needed
    cv_uv, _ = cv2.fisheye.projectPoints(b[:, None, :], np.zeros(3), np.zeros(3), C.intrinsic_matrix(FISH), FISH.dist)
    assert np.min(np.linalg.norm(cv_uv[:, 0] - uv, axis=-1)) > 100.0
    mirrored, _ = C.project(FISH, -b)
    np.testing.assert_allclose(mirrored, cv_uv[:, 0], atol=1e-6)


def test_field_limit_and_rig_edges():
    """r1 rig: θ = 100° lands at r = 130·θ_d(100°) ≈ 236.6 px; the image's top edge (r = 239.5 px)
    is θ ≈ 101.1° (SciPy root of θ_d(θ) = 239.5/130), beyond the field limit → invalid."""
    k = FISH.dist

    def th_of_td(td):
        return brentq(lambda t: t * (1 + k[0] * t**2 + k[1] * t**4 + k[2] * t**6 + k[3] * t**8) - td, 0, 3, xtol=1e-15)

    b, valid = C.unproject(FISH, np.array([[319.5, 0.0], [319.5, 239.5 - 236.0], [319.5 + 200.0, 239.5]]))
    assert list(valid) == [False, True, True]
    assert theta_of(b[1]) == pytest.approx(th_of_td(236.0 / 130.0), abs=1e-12)
    assert theta_of(b[2]) == pytest.approx(th_of_td(200.0 / 130.0), abs=1e-12)
    assert math.degrees(th_of_td(239.5 / 130.0)) == pytest.approx(101.1, abs=0.05)
    # bearings beyond the limit are invalid
    _, v = C.project(FISH, bearings_at(np.array([99.99, 100.01]) * DEG, np.zeros(2)))
    assert list(v) == [True, False]


def test_in_image_bounds():
    cam = pinhole(dist=[0.0] * 5, max_field_angle=60 * DEG)
    uv = np.array([[-0.5, -0.5], [639.5, 479.5], [-0.5001, 10.0], [10.0, 479.5001], [700.0, 240.0]])
    assert list(C.inside_image(cam, uv)) == [True, True, False, False, False]
    b, ok = C.unproject(cam, uv)
    assert ok.all()  # unproject has no bounds test
    _, v = C.project(cam, b, in_image=True)
    assert list(v) == [True, True, False, False, False]
    _, v = C.project(cam, b)
    assert v.all()


def test_pinhole_rejects_rays_behind_and_outside_field():
    b = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [math.sin(51 * DEG), 0.0, math.cos(51 * DEG)], [1.0, 0.0, 0.0]])
    _, v = C.project(PIN, b)
    assert list(v) == [True, False, False, False]
    _, v = C.project_points(PIN, np.zeros((1, 3)))
    assert not v[0]


# ------------------------------------------------------------------------------- closed forms


def test_equidistant_fisheye_is_r_equals_f_theta():
    cam = C.make_camera(model="fisheye", width=800, height=800, fx=150.0, fy=140.0, cx=400.0, cy=399.0,
                        max_field_angle=175 * DEG)
    theta = np.linspace(0.0, 175 * DEG, 351)
    phi = np.linspace(-math.pi, math.pi, 351)
    uv, valid = C.project(cam, bearings_at(theta, phi))
    assert valid.all()
    np.testing.assert_allclose(uv[:, 0] - 400.0, 150.0 * theta * np.cos(phi), rtol=0, atol=1e-11)
    np.testing.assert_allclose(uv[:, 1] - 399.0, 140.0 * theta * np.sin(phi), rtol=0, atol=1e-11)
    b, ok = C.unproject(cam, uv)
    assert ok.all()
    np.testing.assert_allclose(theta_of(b), theta, atol=1e-12)


def test_flat_port_snell_on_hand_computed_rays():
    """n = 1.333, pinhole f = 500 px, no distortion. θ_w = 30°: sin θ_a = 1.333 × 0.5 = 0.6665,
    cos θ_a = √(1 − 0.44422225) = 0.745505..., r = 500 × 0.6665/0.745505 = 447.01 px (by hand).
    θ_w = 10°: sin θ_a = 1.333 × 0.173648 = 0.231473, r = 500 × 0.231473/0.972841 = 118.97 px."""
    cam = C.make_camera(model="pinhole", width=1200, height=1200, fx=500.0, fy=500.0, cx=599.5, cy=599.5,
                        max_field_angle=85 * DEG, medium="flat_port", n_water=1.333)
    for theta_w, r_hand, phi in ((30 * DEG, 447.01, 0.7), (10 * DEG, 118.97, -2.0)):
        b = bearings_at(np.array(theta_w), np.array(phi))
        uv, ok = C.project(cam, b)
        assert ok
        s = 1.333 * math.sin(theta_w)
        r_exact = 500.0 * s / math.sqrt(1.0 - s * s)
        assert r_exact == pytest.approx(r_hand, abs=0.01)
        d = uv - 599.5
        assert np.hypot(*d) == pytest.approx(r_exact, rel=1e-13)
        assert math.atan2(d[1], d[0]) == pytest.approx(phi, abs=1e-13)  # azimuth kept
        b2, ok2 = C.unproject(cam, uv)
        assert ok2 and theta_of(b2) == pytest.approx(theta_w, abs=1e-13)


def test_flat_port_paraxial_focal_length_is_n_times_air():
    """Near the axis tan θ_a ≈ n θ_w: the flat-port camera acts as an in-water camera with f_w = n f_a.
    Series of tan(asin(n sin θ))/tan θ = n (1 + (n² − 1) θ²/2 + O(θ⁴)) gives the approach rate."""
    n = 1.34
    air = pinhole(dist=[0.0] * 5, medium="flat_port", n_water=n)
    water = pinhole(dist=[0.0] * 5, fx=500.0 * n, fy=505.0 * n)
    for theta in (1e-3, 1e-2, 3e-2):
        b = bearings_at(np.array([theta, theta]), np.array([0.0, math.pi / 2]))
        uv_a, ok = C.project(air, b)
        assert ok.all()
        mag = np.array([(uv_a[0, 0] - air.cx) / 500.0, (uv_a[1, 1] - air.cy) / 505.0]) / math.tan(theta)
        np.testing.assert_allclose((mag - n) / (n * (n * n - 1) * theta**2 / 2), 1.0, rtol=0.02)
        uv_w, _ = C.project(water, b)
        np.testing.assert_allclose([uv_w[0, 0] - air.cx, uv_w[1, 1] - air.cy],
                                   [500.0 * n * math.tan(theta), 505.0 * n * math.tan(theta)], rtol=1e-12)


def test_flat_port_critical_angle_is_invalid():
    n = 1.333
    crit = math.asin(1.0 / n)
    assert math.degrees(crit) == pytest.approx(48.6, abs=0.05)
    cam = rig_fisheye(medium="flat_port", n_water=n)
    _, v = C.project(cam, bearings_at(np.array([crit - 1e-6, crit + 1e-6, 60 * DEG, 120 * DEG]), np.zeros(4)))
    assert list(v) == [True, False, False, False]
    # every valid pixel of the flat-port fisheye lies inside the critical cone
    b, valid = C.pixel_bearings(cam)
    assert np.max(theta_of(b[valid])) < crit


def test_dome_port_and_in_water_use_the_intrinsics_unchanged():
    rng = np.random.default_rng(4)
    b = random_bearings(rng, 200, 95 * DEG)
    uv_w, _ = C.project(FISH, b)
    uv_d, _ = C.project(rig_fisheye(medium="dome_port"), b)
    np.testing.assert_array_equal(uv_w, uv_d)


# ----------------------------------------------------------------------------- construction


@pytest.mark.parametrize(
    ("change", "name"),
    [
        (dict(fx=-130.0), "fx"),
        (dict(fy=0.0), "fy"),
        (dict(cx=640.0), "cx"),
        (dict(cy=-1.0), "cy"),
        (dict(width=0), "width"),
        (dict(max_field_angle=math.pi), "max_field_angle"),
        (dict(dist=[0.02, -0.005, 0.001]), "dist"),
        (dict(dist=[0.0, -0.1, 0.0, 0.0]), "dist"),
        (dict(R_bc=R_FORWARD + 1e-7), "R_bc"),
        (dict(R_bc=-R_FORWARD), "R_bc"),
        (dict(t_bc=[0.0, 0.0]), "t_bc"),
        (dict(n_water=0.99), "n_water"),
        (dict(model="orthographic"), "model"),
        (dict(medium="glass"), "medium"),
    ],
)
def test_invalid_camera_is_rejected_naming_the_field(change, name):
    with pytest.raises(ValueError, match=rf"\b{name} = "):
        rig_fisheye(**change)


def test_pinhole_field_limit_and_distortion_checks():
    with pytest.raises(ValueError, match="max_field_angle = .*pinhole"):
        pinhole(max_field_angle=90 * DEG)
    # r(1 + k1 r²) with k1 = -0.3 turns over at r = 1/√(3·0.3) = 1.054 (θ = 46.5°)
    pinhole(dist=[-0.3, 0, 0, 0, 0], max_field_angle=46 * DEG)
    with pytest.raises(ValueError, match=r"dist = .*\(k1, k2, k3\) = \(-0\.3, 0, 0\) is not monotone.*at r = 1\.0540"):
        pinhole(dist=[-0.3, 0, 0, 0, 0], max_field_angle=47 * DEG)
    with pytest.raises(ValueError, match="dist = .*folds over"):
        pinhole(dist=[0, 0, 0.4, 0, 0], max_field_angle=45 * DEG)


def test_fisheye_monotonicity_limit_is_exact():
    """θ_d = θ(1 + k2 θ⁴) has dθ_d/dθ = 1 + 5 k2 θ⁴ = 0 at θ* = (−1/(5 k2))^¼ (k2 < 0)."""
    k2 = -0.05
    th_star = (-1.0 / (5.0 * k2)) ** 0.25  # 1.4142 rad = 81.03°
    rig_fisheye(dist=[0, k2, 0, 0], max_field_angle=th_star - 1e-6)
    with pytest.raises(ValueError, match=r"\[k1, k2, k3, k4\] = \[0, -0\.05, 0, 0\] is not monotone") as err:
        rig_fisheye(dist=[0, k2, 0, 0], max_field_angle=th_star + 1e-6)
    assert f"{th_star:.6g} rad" in str(err.value)


# --------------------------------------------------------------------------------- JAX


@pytest.fixture(scope="module")
def jitted():
    return jax.jit(C.project), jax.jit(C.unproject), jax.jit(C.pixel_bearings)


@pytest.mark.parametrize("cam", [FISH, PIN, pinhole(medium="flat_port")], ids=["fisheye", "pinhole", "flat"])
def test_jit_and_vmap_equal_numpy(cam, jitted):
    proj, unproj, pix = jitted
    rng = np.random.default_rng(5)
    b = random_bearings(rng, 400, 40 * DEG if cam.model == "pinhole" else 100 * DEG)
    uv_np, v_np = C.project(cam, b)
    uv_j, v_j = proj(cam, jnp.asarray(b))
    np.testing.assert_allclose(np.asarray(uv_j), uv_np, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(np.asarray(v_j), v_np)
    b_np, ok_np = C.unproject(cam, uv_np)
    b_j, ok_j = unproj(cam, jnp.asarray(uv_np))
    np.testing.assert_allclose(np.asarray(b_j), b_np, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(np.asarray(ok_j), ok_np)
    pb_np, pv_np = C.pixel_bearings(cam)
    pb_j, pv_j = pix(cam)
    np.testing.assert_allclose(np.asarray(pb_j), pb_np, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(np.asarray(pv_j), pv_np)
    # vmap over a batch of cameras (same static model) equals the cameras one by one
    cams = [rig_fisheye(fx=f) if cam.model == "fisheye" else pinhole(fx=f, medium=cam.medium) for f in (120.0, 140.0)]
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *cams)
    uv_b, _ = jax.vmap(C.project, in_axes=(0, None))(stacked, jnp.asarray(b))
    for i, c in enumerate(cams):
        np.testing.assert_allclose(np.asarray(uv_b[i]), C.project(c, b)[0], rtol=0, atol=1e-10)


def test_gradient_is_finite_and_right_on_the_axis():
    """At the axis the fisheye is u = cx + fx·x/z + O(|x|³): ∂u/∂x = fx, ∂u/∂y = 0."""
    du = jax.jit(jax.jacfwd(lambda b: C.project(FISH, b)[0]))(jnp.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(np.asarray(du), [[130.0, 0.0, 0.0], [0.0, 130.0, 0.0]], atol=1e-12)
    for jac in (jax.jacfwd, jax.jacrev):  # forward and reverse mode through the fixed-count solver
        J = jax.jit(jac(lambda uv: C.unproject(FISH, uv)[0]))
        db = J(jnp.array([319.5, 239.5]))
        np.testing.assert_allclose(np.asarray(db), [[1 / 130.0, 0.0], [0.0, 1 / 130.0], [0.0, 0.0]], atol=1e-12)
    # off the axis the reverse-mode Jacobian of unproject inverts that of project (chain rule)
    uv0 = jnp.array([400.0, 300.0])
    J_u = J(uv0)
    J_p = jax.jit(jax.jacfwd(lambda b: C.project(FISH, b)[0]))(C.unproject(FISH, uv0)[0])
    np.testing.assert_allclose(np.asarray(J_p @ J_u), np.eye(2), atol=1e-10)


# --------------------------------------------------------------------------------- frames


def test_body_and_world_transforms():
    cam = FISH
    # a point straight ahead of the lens along body x is on the optical axis
    p_c = C.points_body_to_camera(cam, np.array([0.085 + 0.5, 0.0, 0.0]))
    np.testing.assert_allclose(p_c, [0.0, 0.0, 0.5], atol=1e-15)
    np.testing.assert_allclose(C.camera_to_body(cam, np.eye(3)), R_FORWARD.T)  # rows: images of x_c, y_c, z_c
    np.testing.assert_allclose(C.body_to_camera(cam, C.camera_to_body(cam, [0.3, -0.2, 0.9])), [0.3, -0.2, 0.9])
    # vehicle at (10, 5, 2) NED, yawed 90° (nose east): the camera is 0.085 m east of the body origin,
    # looks east, image right = body starboard = south, image down = down
    q = quat.from_euler(0.0, 0.0, math.pi / 2)
    R_wc, centre = C.camera_pose_world(cam, np.array([10.0, 5.0, 2.0]), q)
    np.testing.assert_allclose(centre, [10.0, 5.085, 2.0], atol=1e-15)
    # columns x_c = south, y_c = down, z_c = east
    np.testing.assert_allclose(R_wc, [[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]], atol=1e-15)
    ahead = np.array([10.0, 6.085, 2.0])
    uv, ok = C.project_points(cam, C.points_world_to_camera(cam, [10.0, 5.0, 2.0], q, ahead))
    assert ok and np.allclose(uv, [319.5, 239.5], atol=1e-12)
    south_low = np.array([[9.9, 6.085, 2.1]])  # 0.1 m south and 0.1 m deeper than that point
    uv, ok = C.project_points(cam, C.points_world_to_camera(cam, [10.0, 5.0, 2.0], q, south_low))
    th = math.atan(math.sqrt(2) * 0.1)
    assert ok[0] and uv[0, 0] > 319.5 and uv[0, 1] > 239.5
    k = cam.dist
    r = 130.0 * th * (1 + k[0] * th**2 + k[1] * th**4 + k[2] * th**6)
    np.testing.assert_allclose(uv[0] - [319.5, 239.5], [r / math.sqrt(2)] * 2, rtol=1e-12)


# ------------------------------------------------------------------------------- TOML spec

RIG_TOML = """
model = "fisheye"
width_px = 640
height_px = 480
fx_px = 130
fy_px = 130.0
cx_px = 319.5
cy_px = 239.5
distortion = [0.02, -0.005, 0.001, 0.0]
max_field_angle_deg = 100
position = [0.085, 0, 0]
look = [2, 0, 0]
down = [0.1, 0, 1]
"""


def test_spec_builds_the_contract_camera(tmp_path):
    path = tmp_path / "cam.toml"
    path.write_text(RIG_TOML)
    cam = C.camera_from_spec(load_toml(path, C.CameraSpec), str(path))
    ref = rig_fisheye()
    for name in ("fx", "fy", "cx", "cy", "dist", "max_field_angle", "R_bc", "t_bc", "n_water"):
        np.testing.assert_allclose(getattr(cam, name), getattr(ref, name), atol=1e-15, err_msg=name)
    assert (cam.model, cam.width, cam.height, cam.medium) == ("fisheye", 640, 480, "in_water")


class _Rig(StrictModel):
    camera: C.CameraSpec
    name: str = Field("rig")


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (("fx_px = 130", "fx_px = -130"), "camera.fx_px: got -130: must be > 0"),
        (("distortion = [0.02, -0.005, 0.001, 0.0]", "distortion = [0.02, -0.005, 0.001]"),
         "camera.distortion: got [0.02, -0.005, 0.001]: fisheye: must have 4 items"),
        (("distortion = [0.02, -0.005, 0.001, 0.0]", "distortion = [0.0, -0.1, 0.0, 0.0]"),
         "camera.distortion: got [0.0, -0.1, 0.0, 0.0]: fisheye distortion [k1, k2, k3, k4] = [0, -0.1, 0, 0] is not monotone"),
        (("down = [0.1, 0, 1]", "down = [-3, 0, 0]"), "camera.down: got [-3.0, 0.0, 0.0]: must be a nonzero vector not parallel"),
        (("cx_px = 319.5", "cx_px = 700"), "camera.cx_px: got 700.0: principal point must lie inside the image"),
        (("max_field_angle_deg = 100", "max_field_angle_deg = 190"), "camera.max_field_angle_deg: got 190"),
        (('model = "fisheye"', 'model = "fish"'), "camera.model: got 'fish': must be one of"),
        (("fy_px = 130.0", "fy_px = 130.0\nfocal = 3"), "camera.focal: got 3: unknown key"),
    ],
)
def test_spec_errors_name_file_key_value_and_allowed(tmp_path, edit, expected):
    old, new = edit
    text = RIG_TOML.replace(old, new)
    assert text != RIG_TOML
    path = tmp_path / "rig.toml"
    path.write_text("[camera]\n" + text)
    with pytest.raises(ConfigError) as err:
        load_toml(path, _Rig)
    assert f"{path}: {expected}" in str(err.value)


def test_spec_pinhole_accepts_four_coefficients_and_flat_port(tmp_path):
    text = (RIG_TOML.replace('"fisheye"', '"pinhole"').replace("[0.02, -0.005, 0.001, 0.0]", "[-0.1, 0.01, 0.001, 0.0]")
            .replace("max_field_angle_deg = 100", "max_field_angle_deg = 60") + 'medium = "flat_port"\nn_water = 1.34\n')
    path = tmp_path / "pin.toml"
    path.write_text(text)
    cam = C.camera_from_spec(load_toml(path, C.CameraSpec), str(path))
    np.testing.assert_array_equal(cam.dist, [-0.1, 0.01, 0.001, 0.0, 0.0])
    assert cam.medium == "flat_port" and float(cam.n_water) == 1.34
