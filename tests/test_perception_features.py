"""Image features: Steger ridges, curve grouping, prediction gating, ellipses.

Oracles: exact geometry of synthetic images (lines, circles, ellipses with a Gaussian profile),
the analytic accuracy bounds of Steger's Taylor step and of the curvature shift of a blurred ring,
brute-force point-to-curve distances (dense sampling + scalar minimisation), OpenCV's own
RotatedRect geometry (``cv2.boxPoints``, ``cv2.ellipse2Poly``, ``cv2.fitEllipse*``),
``scipy.optimize.least_squares`` for the orthogonal fit, and Monte-Carlo statistics (bias with
confidence intervals, covariance against scatter, false-alarm rates).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy.optimize import least_squares, minimize_scalar

from mauv.perception import ellipse as E
from mauv.perception.features import (
    RELIABLE_ARC_DEG,
    Ellipse,
    EllipseFitError,
    RidgePoints,
    arc_coverage_deg,
    assign_to_predictions,
    ellipse_foot_points,
    extract_ridges,
    fit_conic,
    fit_ellipse,
    group_curves,
)

H, W = 240, 320
_VV, _UU = np.mgrid[0:H, 0:W].astype(float)


def _render(distance: np.ndarray, width=1.5, amplitude=150.0, background=10.0) -> np.ndarray:
    """Gaussian line profile ``A exp(−d²/2w²)`` on a flat background from a distance map."""
    return background + amplitude * np.exp(-(distance**2) / (2.0 * width**2))


def _ellipse_image(ellipses, width=1.5, amplitude=150.0, background=10.0, shape=(H, W)):
    vv, uu = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    pix = np.stack([uu.ravel(), vv.ravel()], axis=1)
    img = np.full(pix.shape[0], background)
    for e in ellipses:
        img += amplitude * np.exp(-(e.distance(pix) ** 2) / (2.0 * width**2))
    return img.reshape(shape)


# ============================================================================================
# Ellipse geometry
# ============================================================================================


def test_ellipse_canonical_form_and_conic():
    e = Ellipse(np.array([3.0, -2.0]), 2.0, 5.0, 0.3)  # b > a: the major axis turns by 90°
    assert (e.a, e.b) == (5.0, 2.0)
    assert e.angle == pytest.approx(0.3 + math.pi / 2)
    e2 = Ellipse(np.array([3.0, -2.0]), 5.0, 2.0, 0.3 + math.pi / 2 + 3 * math.pi)
    assert e2.angle == pytest.approx(e.angle)
    # major axis direction: the point at t = 0 lies a along (cos angle, sin angle)
    np.testing.assert_allclose(e.sample(0.0), e.center + 5.0 * np.array([math.cos(e.angle), math.sin(e.angle)]))
    C = e.conic
    assert np.linalg.norm(C) == pytest.approx(1.0)
    pts = e.sample(np.linspace(0, 2 * np.pi, 50))
    ph = np.c_[pts, np.ones(len(pts))]
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", ph, C, ph), 0.0, atol=1e-14)
    c = np.r_[e.center, 1.0]
    assert c @ C @ c < 0  # negative inside
    far = np.array([100.0, 100.0, 1.0])
    assert far @ C @ far > 0
    with pytest.raises(ValueError, match="semi-axes"):
        Ellipse(np.zeros(2), 0.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="center"):
        Ellipse(np.array([np.nan, 0.0]), 1.0, 1.0, 0.0)


@pytest.mark.parametrize("seed", range(5))
def test_conic_round_trip_any_scale_and_sign(seed):
    rng = np.random.default_rng(seed)
    a, b = sorted(rng.uniform(0.5, 200.0, 2), reverse=True)
    e = Ellipse(rng.uniform(-300, 300, 2), a, b, rng.uniform(-4, 4))
    for k in (1.0, -3.7, 1e-6, 1e5):
        r = Ellipse.from_conic(k * e.conic)
        np.testing.assert_allclose(r.center, e.center, rtol=1e-9, atol=1e-9 * a)
        assert r.a == pytest.approx(e.a, rel=1e-9) and r.b == pytest.approx(e.b, rel=1e-9)
        if e.a - e.b > 1e-6 * e.a:
            assert abs(math.remainder(r.angle - e.angle, math.pi)) < 1e-7


def test_from_conic_rejects_non_ellipses():
    hyperbola = np.diag([1.0, -1.0, -1.0])
    imaginary = np.diag([1.0, 1.0, 1.0])
    parabola = np.array([[1.0, 0, 0], [0, 0, -0.5], [0, -0.5, 0]])
    for C in (hyperbola, imaginary, parabola):
        with pytest.raises(EllipseFitError):
            Ellipse.from_conic(C)


def _brute_distance(e: Ellipse, p: np.ndarray) -> float:
    """Independent point–ellipse distance: dense parameter sampling, then bounded minimisation."""
    t = np.linspace(0, 2 * np.pi, 20001)
    d2 = np.sum((e.sample(t) - p) ** 2, axis=1)
    t0 = t[np.argmin(d2)]
    res = minimize_scalar(
        lambda s: float(np.sum((e.sample(s) - p) ** 2)),
        bounds=(t0 - 1e-3, t0 + 1e-3),
        method="bounded",
        options={"xatol": 1e-13},
    )
    return math.sqrt(res.fun)


@pytest.mark.parametrize(
    "ell",
    [
        Ellipse(np.array([10.0, -5.0]), 120.0, 70.0, 0.6),
        Ellipse(np.array([0.0, 0.0]), 3.0, 0.2, 0.0),  # very eccentric: a wide evolute
        Ellipse(np.array([1.0, 2.0]), 50.0, 50.0, 0.0),  # circle
    ],
)
def test_foot_points_exact(ell):
    rng = np.random.default_rng(3)
    s = ell.a
    pts = ell.center + rng.uniform(-2.5 * s, 2.5 * s, (150, 2))
    near = ell.sample(rng.uniform(0, 2 * np.pi, 50)) + rng.normal(0, 1e-3 * s, (50, 2))
    # exactly on the axes (the closed-form branches), inside and outside, and the centre
    R = ell.rotation
    axes_local = np.array([[0, 0], [0.3, 0], [0.9, 0], [1.5, 0], [0, 0.1], [0, 0.5], [0, 2.0], [-0.7, 0], [0, -0.4]])
    on_axes = ell.center + (axes_local * [ell.a, ell.b]) @ R.T
    P = np.vstack([pts, near, on_axes])
    foot, d = ellipse_foot_points(P, ell)
    brute = np.array([_brute_distance(ell, p) for p in P])
    np.testing.assert_allclose(np.abs(d), brute, rtol=1e-7, atol=1e-9 * s)
    # the foot point is on the ellipse and the offset is along its normal
    q = ell.to_local(foot)
    np.testing.assert_allclose((q[:, 0] / ell.a) ** 2 + (q[:, 1] / ell.b) ** 2, 1.0, atol=1e-9)
    normal = np.stack([q[:, 0] / ell.a**2, q[:, 1] / ell.b**2], 1) @ R.T
    off = P - foot
    cross = normal[:, 0] * off[:, 1] - normal[:, 1] * off[:, 0]
    big = np.linalg.norm(off, axis=1) > 1e-6 * s
    sine = cross / (np.linalg.norm(normal, axis=1) * np.maximum(np.linalg.norm(off, axis=1), 1e-300))
    np.testing.assert_allclose(sine[big], 0, atol=1e-6)
    # sign: negative inside
    inside = (ell.to_local(P) ** 2 / np.array([ell.a, ell.b]) ** 2).sum(1) < 1
    assert np.all((d < 0) == inside)


def test_arc_coverage():
    e = Ellipse(np.array([5.0, 5.0]), 40.0, 20.0, 0.4)
    t = np.linspace(np.radians(10), np.radians(130), 200)
    assert arc_coverage_deg(e.sample(t), e) == pytest.approx(120.0, abs=1e-6)
    wrap = np.radians(np.r_[np.linspace(300, 359.9, 100), np.linspace(0, 60, 100)])
    assert arc_coverage_deg(e.sample(wrap), e) == pytest.approx(120.0, abs=1e-6)
    full = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    assert arc_coverage_deg(e.sample(full), e) == pytest.approx(359.0, abs=1e-6)
    two_arcs = np.radians(np.r_[np.linspace(0, 90, 50), np.linspace(180, 270, 50)])
    # 360° minus the LARGEST gap: two opposite 90° arcs span 270° (they constrain the ellipse
    # like a long arc would)
    assert arc_coverage_deg(e.sample(two_arcs), e) == pytest.approx(270.0, abs=1e-6)
    assert arc_coverage_deg(e.sample([0.3]), e) == 0.0
    assert arc_coverage_deg(np.zeros((0, 2)), e) == 0.0


# ============================================================================================
# OpenCV conventions
# ============================================================================================


def _angle_diff(a, b):
    return abs(math.remainder(a - b, math.pi))


@pytest.mark.parametrize("deg", [0.0, 17.0, 45.0, 89.0, 90.0, 101.0, 135.0, 179.0])
def test_opencv_rotated_rect_conversion(deg):
    e = Ellipse(np.array([160.25, 120.75]), 70.0, 30.0, math.radians(deg))
    rect = e.to_cv()
    # OpenCV's own geometry of the rotated rectangle: corners c ± (w/2) u ± (h/2) v
    corners = cv2.boxPoints(rect)
    u = np.array([math.cos(e.angle), math.sin(e.angle)])
    v = np.array([-u[1], u[0]])
    expect = np.array([e.center + sa * e.a * u + sb * e.b * v for sa in (-1, 1) for sb in (-1, 1)])
    dist = np.linalg.norm(corners[:, None, :] - expect[None, :, :], axis=2)
    assert np.all(dist.min(axis=1) < 1e-3)
    # OpenCV's fits on exact samples, converted back, give the ellipse (its RotatedRect may have
    # width < height and any angle; the conversion must not care)
    # (a convention slip would be gross: 90° turns, factors of 2 in the axes; OpenCV's AMS itself
    # is only good to ~1e-3 of the size for near axis-aligned ellipses, hence its tolerance)
    pts = e.sample(np.linspace(0, 2 * np.pi, 400, endpoint=False)).astype(np.float32)
    for fn, tol in ((cv2.fitEllipse, 2e-3), (cv2.fitEllipseAMS, 0.1), (cv2.fitEllipseDirect, 2e-3)):
        r = Ellipse.from_cv(fn(pts))
        np.testing.assert_allclose(r.center, e.center, atol=tol)
        assert r.a == pytest.approx(e.a, abs=tol) and r.b == pytest.approx(e.b, abs=tol)
        assert _angle_diff(r.angle, e.angle) < tol / 10
        # and the converted ellipse passes through the points
        assert np.abs(r.distance(pts)).max() < 2 * tol
    # drawing API: cv2.ellipse2Poly takes SEMI-axes and degrees (integers) — the same ellipse
    poly = cv2.ellipse2Poly((160, 121), (70, 30), int(deg), 0, 360, 1).astype(float)
    e_int = Ellipse(np.array([160.0, 121.0]), 70.0, 30.0, math.radians(int(deg)))
    assert np.abs(e_int.distance(poly)).max() < 0.75  # integer rounding of the polygon


def test_opencv_fit_with_swapped_axes_lengths():
    # a near-vertical ellipse: OpenCV reports width < height or an angle near 90°; both are fine
    e = Ellipse(np.array([50.0, 60.0]), 40.0, 12.0, math.radians(92.0))
    pts = e.sample(np.linspace(0, 2 * np.pi, 300, endpoint=False)).astype(np.float32)
    (cx, cy), (w, h), ang = cv2.fitEllipse(pts)
    r = Ellipse.from_cv(((cx, cy), (w, h), ang))
    assert r.a == pytest.approx(40.0, abs=1e-3) and r.b == pytest.approx(12.0, abs=1e-3)
    assert _angle_diff(r.angle, e.angle) < 1e-4
    # swapping OpenCV's width/height and adding 90° is the same ellipse
    r2 = Ellipse.from_cv(((cx, cy), (h, w), ang + 90.0))
    assert r2.a == pytest.approx(r.a) and _angle_diff(r2.angle, r.angle) < 1e-12


# ============================================================================================
# Ellipse fitting
# ============================================================================================

TRUE = Ellipse(np.array([320.0, 240.0]), 120.0, 70.0, 0.6)


def _params(e):
    return np.array([e.center[0], e.center[1], e.a, e.b, e.angle])


@pytest.mark.parametrize("method", ["taubin", "fitzgibbon", "ams", "direct"])
@pytest.mark.parametrize("ransac", [False, True])
def test_fit_noise_free_exact(method, ransac):
    pts = TRUE.sample(np.linspace(0, 2 * np.pi, 300, endpoint=False))
    f = fit_ellipse(pts, method=method, ransac=ransac)
    assert f.refined
    np.testing.assert_allclose(_params(f), _params(TRUE), rtol=0, atol=1e-7)
    assert f.n_inliers == f.n_points == 300 and f.inliers.all()
    assert f.rms_residual < 1e-7  # (refinement stops at steps below 1e-8 of the size)
    assert f.arc_coverage_deg == pytest.approx(360 - 1.2, abs=1e-6) and f.reliable
    np.testing.assert_allclose(f.conic, TRUE.conic, atol=1e-10)
    # the algebraic building blocks alone: ours (float64) exact, OpenCV's (float32) close
    g = fit_ellipse(pts, method=method, ransac=False, refine=False)
    tol = {"taubin": 1e-8, "fitzgibbon": 1e-8, "direct": 2e-3, "ams": 0.2}[method]  # AMS: see below
    np.testing.assert_allclose(_params(g)[:4], _params(TRUE)[:4], atol=tol)


def test_opencv_ams_loses_accuracy_with_many_points():
    """Why "taubin" is the default: cv2.fitEllipseAMS degrades as the point count grows."""
    errs = {}
    for n in (40, 1000):
        pts = TRUE.sample(np.linspace(0, 2 * np.pi, n, endpoint=False))
        ams = Ellipse.from_cv(cv2.fitEllipseAMS(pts.astype(np.float32)))
        taubin = fit_ellipse(pts, method="taubin", ransac=False, refine=False)
        errs[n] = (np.abs(ams.distance(pts)).max(), np.abs(taubin.distance(pts)).max())
        assert errs[n][1] < 1e-9
    assert errs[40][0] < 1e-3 and errs[1000][0] > 1e-2


def test_own_direct_fit_equals_opencv_direct():
    rng = np.random.default_rng(7)
    t = rng.uniform(0, 2 * np.pi, 400)
    pts = TRUE.sample(t) + rng.normal(0, 1.0, (400, 2))
    mine = fit_ellipse(pts, method="fitzgibbon", ransac=False, refine=False)
    cv = Ellipse.from_cv(cv2.fitEllipseDirect(pts.astype(np.float32)))
    np.testing.assert_allclose(mine.center, cv.center, atol=0.01)
    assert mine.a == pytest.approx(cv.a, abs=0.01) and mine.b == pytest.approx(cv.b, abs=0.01)
    assert _angle_diff(mine.angle, cv.angle) < 1e-4


def test_refinement_is_the_orthogonal_least_squares_solution():
    rng = np.random.default_rng(11)
    t = rng.uniform(-1.2, 1.6, 250)
    pts = TRUE.sample(t) + rng.normal(0, 0.7, (250, 2))
    f = fit_ellipse(pts, ransac=False)
    # independent optimiser on the (separately verified) exact distances
    sol = least_squares(
        lambda th: E.Ellipse(th[:2], th[2], th[3], th[4]).distance(pts, signed=True),
        _params(fit_ellipse(pts, ransac=False, refine=False)),
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
    )
    best = E.Ellipse(sol.x[:2], sol.x[2], sol.x[3], sol.x[4])
    np.testing.assert_allclose(_params(f)[:4], _params(best)[:4], atol=1e-6)
    assert _angle_diff(f.angle, best.angle) < 1e-8
    assert f.rms_residual == pytest.approx(math.sqrt(np.mean(sol.fun**2)), rel=1e-9)


def test_fit_is_scale_free():
    """The same data in px, in normalised image coordinates and ×1000 give the same fit."""
    rng = np.random.default_rng(5)
    t = rng.uniform(0, 2 * np.pi, 300)
    base = TRUE.sample(t) + rng.normal(0, 0.5, (300, 2))
    base[:60] = rng.uniform(150, 490, (60, 2))  # 20 % outliers
    ref = fit_ellipse(base, rng=1)
    for scale, shift in ((1 / 130.0, -319.5 / 130.0), (1000.0, 5.0)):
        f = fit_ellipse(base * scale + shift, rng=1)
        np.testing.assert_allclose((f.center - shift) / scale, ref.center, atol=1e-6)
        assert f.a / scale == pytest.approx(ref.a, abs=1e-6) and f.b / scale == pytest.approx(ref.b, abs=1e-6)
        assert np.array_equal(f.inliers, ref.inliers)
        assert f.threshold / scale == pytest.approx(ref.threshold, rel=1e-6)
        # an explicit threshold is in the points' own units
        g = fit_ellipse(base * scale + shift, inlier_threshold=2.0 * scale, rng=1)
        assert g.threshold == pytest.approx(2.0 * scale)
        assert np.array_equal(g.inliers, fit_ellipse(base, inlier_threshold=2.0, rng=1).inliers)


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("threshold", [None, 1.5])
def test_ransac_survives_30_percent_outliers(seed, threshold):
    rng = np.random.default_rng(100 + seed)
    n_in, n_out = 350, 150  # 30 % outliers
    pts_in = TRUE.sample(rng.uniform(0, 2 * np.pi, n_in)) + rng.normal(0, 0.5, (n_in, 2))
    pts_out = rng.uniform([150, 120], [490, 360], (n_out, 2))
    P = np.vstack([pts_in, pts_out])
    f = fit_ellipse(P, inlier_threshold=threshold, rng=seed)
    np.testing.assert_allclose(f.center, TRUE.center, atol=0.2)
    assert abs(f.a - TRUE.a) < 0.2 and abs(f.b - TRUE.b) < 0.2
    assert _angle_diff(f.angle, TRUE.angle) < 0.005
    assert f.inliers[:n_in].mean() >= 0.97
    # only the outliers that happen to fall within the threshold band of the curve are kept
    d_out = TRUE.distance(pts_out)
    assert np.all(f.inliers[n_in:] <= (d_out < f.threshold + 0.3))
    if threshold is None:
        assert 1.0 < f.threshold < 2.0  # ≈ 3 σ for σ = 0.5 px
    plain = fit_ellipse(P, ransac=False)
    assert abs(plain.a - TRUE.a) > 2.0  # without RANSAC the outliers ruin the fit


def test_ransac_rejects_structured_outliers():
    """A bright bar's points (40 % of all, on one line) do not pull the ring fit."""
    rng = np.random.default_rng(9)
    ring = TRUE.sample(rng.uniform(0, 2 * np.pi, 300)) + rng.normal(0, 0.4, (300, 2))
    bar = np.c_[np.linspace(150, 490, 200), np.full(200, 250.0)] + rng.normal(0, 0.4, (200, 2))
    f = fit_ellipse(np.vstack([ring, bar]))
    np.testing.assert_allclose(f.center, TRUE.center, atol=0.15)
    assert abs(f.a - TRUE.a) < 0.15 and abs(f.b - TRUE.b) < 0.15
    assert f.inliers[:300].mean() > 0.97 and f.inliers[300:].mean() < 0.05
    # and a set that is a line only is refused, not turned into an ellipse
    with pytest.raises(EllipseFitError):
        fit_ellipse(bar[:, :] * [1, 0] + [0, 250.0])


def test_algebraic_fit_biased_on_short_arc_refined_unbiased():
    """120° arc, σ = 0.5 px, 100 seeds: mean error ± its standard error."""
    e = Ellipse(np.array([0.0, 0.0]), 100.0, 60.0, 0.3)
    errs = {"fitzgibbon": [], "direct": [], "refined": []}
    sds = []
    for seed in range(100):
        rng = np.random.default_rng(seed)
        pts = e.sample(rng.uniform(-np.pi / 3, np.pi / 3, 200)) + rng.normal(0, 0.5, (200, 2))
        for key, kw in (
            ("fitzgibbon", dict(method="fitzgibbon", refine=False)),
            ("direct", dict(method="direct", refine=False)),
            ("refined", dict(method="taubin")),
        ):
            f = fit_ellipse(pts, ransac=False, **kw)
            errs[key].append(_params(f)[:4] - _params(e)[:4])
            if key == "refined":
                assert f.arc_coverage_deg < RELIABLE_ARC_DEG and not f.reliable
                sds.append(np.sqrt(np.diag(f.covariance))[:4])
    for key, v in errs.items():
        v = np.asarray(v)
        mean, se = v.mean(axis=0), v.std(axis=0, ddof=1) / math.sqrt(len(v))
        if key == "refined":
            assert np.all(np.abs(mean) < 3.0 * se), (mean, se)  # unbiased: 0 inside the 3 SE interval
            # reported covariance agrees with the Monte-Carlo scatter
            np.testing.assert_allclose(np.mean(sds, axis=0), v.std(axis=0, ddof=1), rtol=0.2)
        else:
            assert abs(mean[2]) > 10.0 * se[2] and mean[2] < -5.0, (key, mean, se)  # a shrinks by > 5 px
            assert abs(mean[3]) > 10.0 * se[3]


def test_fit_conic_general():
    # a hyperbola, a parabola and an ellipse, in very different coordinate scales
    th = np.linspace(-1.5, 1.5, 60)
    hyper = np.stack([2.0 * np.cosh(th), 1.0 * np.sinh(th)], axis=1)  # x²/4 − y² = 1
    parab = np.stack([th, 0.5 * th**2], axis=1)  # y = x²/2
    ell = TRUE.sample(np.linspace(0, 2, 40)) * 1e-3
    for pts in (hyper, parab, ell, hyper * 1e4 + 7.0):
        C = fit_conic(pts)
        ph = np.c_[pts, np.ones(len(pts))]
        scale = np.abs(ph).max() ** 2
        assert np.abs(np.einsum("ni,ij,nj->n", ph, C, ph)).max() < 1e-9 * scale
    Ch = fit_conic(hyper)
    np.testing.assert_allclose(Ch / Ch[0, 0], np.diag([1.0, -4.0, -4.0]), atol=1e-9)
    Ce = fit_conic(ell)
    np.testing.assert_allclose(Ce * np.sign(Ce[0, 0]), Ellipse(TRUE.center * 1e-3, 0.12, 0.07, 0.6).conic, atol=1e-8)


def test_fit_bad_input():
    pts = TRUE.sample(np.linspace(0, 6, 50))
    with pytest.raises(ValueError, match="method: got 'lsq'"):
        fit_ellipse(pts, method="lsq")
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        fit_ellipse(pts.T)
    bad = pts.copy()
    bad[7, 1] = np.nan
    with pytest.raises(ValueError, match=r"points\[7\]"):
        fit_ellipse(bad)
    with pytest.raises(EllipseFitError, match="at least 6"):
        fit_ellipse(pts[:5])
    with pytest.raises(EllipseFitError, match="at least 5"):
        fit_ellipse(pts[:4], ransac=False)
    with pytest.raises(ValueError, match="inlier_threshold"):
        fit_ellipse(pts, inlier_threshold=-1.0)
    with pytest.raises(ValueError, match="confidence"):
        fit_ellipse(pts, confidence=1.0)
    with pytest.raises(EllipseFitError):
        fit_ellipse(np.c_[np.arange(20.0), 2.0 * np.arange(20.0)], ransac=False)  # collinear
    with pytest.raises(EllipseFitError, match="coincide"):
        fit_ellipse(np.ones((10, 2)))


# ============================================================================================
# Ridges
# ============================================================================================


def _line_distance(angle, offset, centre=(W / 2, H / 2)):
    n = np.array([-math.sin(angle), math.cos(angle)])
    return (_UU - centre[0]) * n[0] + (_VV - centre[1]) * n[1] - offset, n


@pytest.mark.parametrize("deg", [0.0, 13.0, 30.0, 45.0, 62.0, 90.0, 133.0])
@pytest.mark.parametrize("offset", [0.0, 0.31])
def test_ridges_on_straight_lines_noise_free(deg, offset):
    w, sigma = 1.5, 1.5
    d, n = _line_distance(math.radians(deg), offset)
    R = extract_ridges(_render(d, width=w), sigma)
    uv = R.uv
    inner = (np.abs(uv[:, 0] - W / 2) < W / 2 - 10) & (np.abs(uv[:, 1] - H / 2) < H / 2 - 10)
    err = (uv[:, 0] - W / 2) * n[0] + (uv[:, 1] - H / 2) * n[1] - offset
    # Steger's Taylor step on a Gaussian profile: |error| ≲ |δ|³/s² ≤ 1/(8 s²), s² = σ² + w²
    assert np.abs(err[inner]).max() <= 1.0 / (8.0 * (sigma**2 + w**2)) + 0.005
    assert np.abs(err[inner]).max() < 0.05
    # normals across the line; no pixel step of the digital line missing along its whole length
    # (consecutive line pixels differ by (1, 0) or (1, 1) in the line's octant: the spacing along
    # the line is at most |cos α| + |sin α|)
    assert np.all(np.abs(np.abs(R.normal[inner] @ n) - 1.0) < 2e-3)
    tang = np.array([n[1], -n[0]])
    s = np.sort(uv[inner] @ tang)
    assert np.diff(s).max() < abs(tang[0]) + abs(tang[1]) + 0.02
    # width estimate of the Gaussian profile
    assert np.nanmedian(R.width) == pytest.approx(w, rel=0.1)


@pytest.mark.parametrize("radius", [40.0, 80.0])
def test_ridges_on_circles_follow_the_blur_shift(radius):
    sigma, w = 1.5, 1.2
    c = np.array([W / 2 + 0.3, H / 2 - 0.45])
    d = np.hypot(_UU - c[0], _VV - c[1]) - radius
    R = extract_ridges(_render(d, width=w), sigma)
    G = group_curves(R)
    # one point per step of the digital circle: on average (4/π) sin(π/4) = 0.90 per px of arc
    assert len(G) == 1 and G[0].size > 0.88 * 2 * math.pi * radius
    r = np.hypot(*(R.uv[G[0]] - c).T) - radius
    # the blurred ring's maximum moves inwards by σ_e²/(2ρ), σ_e² = σ² + 1/3 (central differences)
    shift = -(sigma**2 + 1.0 / 3.0) / (2.0 * radius)
    assert r.mean() == pytest.approx(shift, rel=0.15)
    assert np.abs(r - shift).max() < 1.0 / (8.0 * (sigma**2 + w**2)) + 0.01


def test_ridges_unbiased_under_noise():
    """Mean offset over many line points is 0 within its standard error (Steger 1998), and the
    scatter is the propagated pixel noise: t = −g/λ with g = ½(L(x+1) − L(x−1)) a linear filter
    of the image, so σ_t = σ_n ‖k‖ / |λ| with k = ½(G(x−1) − G(x+1)) ⊗ G(y)."""
    sigma, w, amp, noise = 1.6, 1.3, 60.0, 3.0
    rng = np.random.default_rng(0)
    offsets, sigmas = [], []
    for k in range(6):
        ang = math.radians(7.0 + 23.0 * k)
        d, n = _line_distance(ang, 0.17 * k)
        img = _render(d, width=w, amplitude=amp) + rng.normal(0, noise, d.shape)
        R = extract_ridges(img, sigma)
        uv = R.uv
        inner = (np.abs(uv[:, 0] - W / 2) < W / 2 - 8) & (np.abs(uv[:, 1] - H / 2) < H / 2 - 8)
        e = (uv[inner, 0] - W / 2) * n[0] + (uv[inner, 1] - H / 2) * n[1] - 0.17 * k
        assert np.abs(e).max() < 1.0  # no false points away from the line
        assert e.size > 200  # the line is found along its length (≥ 224 px inside the box)
        offsets.append(e)
        sigmas.append(R.sigma[inner])
    e = np.concatenate(offsets)
    se = e.std(ddof=1) / math.sqrt(e.size)
    # neighbouring points share noise through the smoothing: allow for a correlation length of
    # ~2σ ≈ 3 points, i.e. √3 × the naive standard error
    assert abs(e.mean()) < 3.0 * math.sqrt(3.0) * se
    # predicted scatter from the noise-free strength at the line centre
    g = cv2.getGaussianKernel(2 * math.ceil(3 * sigma) + 1, sigma, cv2.CV_64F).ravel()
    k_norm = math.sqrt(np.sum((0.5 * (np.r_[g, 0, 0] - np.r_[0, 0, g])) ** 2) * np.sum(g**2))
    lam = np.median(extract_ridges(_render(_UU - 160.0, width=w, amplitude=amp), sigma).strength)
    predicted = noise * k_norm / lam
    # (plus Steger's deterministic ≲ 0.01 px pattern in quadrature)
    assert predicted < e.std() < 1.2 * math.hypot(predicted, 0.01)
    # each point's own prediction, from the estimated noise and its strength, agrees
    assert np.median(np.concatenate(sigmas)) == pytest.approx(predicted, rel=0.15)


@pytest.mark.parametrize("sigma", [0.8, 1.5, 3.0])
def test_no_ridges_in_pure_noise(sigma):
    rng = np.random.default_rng(int(sigma * 10))
    img = np.clip(np.rint(20 + rng.normal(0, 3.0, (H, W))), 0, 255).astype(np.uint8)
    R = extract_ridges(img, sigma)
    assert len(R) <= 3  # ~ 0 false line points per frame at the default 5 σ
    assert group_curves(R, min_points=10) == []
    # the noise estimate tracks the image noise: it halves when the noise halves
    R2 = extract_ridges(np.clip(np.rint(20 + rng.normal(0, 1.5, (H, W))), 0, 255).astype(np.float64), sigma)
    assert R2.noise == pytest.approx(R.noise / 2, rel=0.15)


def test_ridges_threshold_mask_and_dtypes():
    d = np.hypot(_UU - 160, _VV - 120) - 60
    img = _render(d, width=1.2, amplitude=100.0)
    R = extract_ridges(img, 1.5)
    assert len(R) > 300
    # 8-bit and 16-bit versions of the same frame give the same points (to quantisation)
    R8 = extract_ridges(np.rint(img).astype(np.uint8), 1.5)
    R16 = extract_ridges(np.rint(img * 200).astype(np.uint16), 1.5)
    assert abs(len(R8) - len(R)) < 10 and abs(len(R16) - len(R)) < 10
    # an absolute threshold above the ring's strength removes it
    assert len(extract_ridges(img, 1.5, threshold=2.0 * R.strength.max())) == 0
    # the mask keeps the left half only
    mask = np.zeros(img.shape, bool)
    mask[:, :160] = True
    Rm = extract_ridges(img, 1.5, mask=mask)
    assert len(Rm) > 100 and np.all(Rm.pixel[:, 0] < 160)
    # subset keeps all fields aligned
    sub = R.subset(np.arange(0, len(R), 2))
    assert isinstance(sub, RidgePoints) and len(sub) == (len(R) + 1) // 2
    np.testing.assert_array_equal(sub.uv, R.uv[::2])


def test_ridges_bad_input():
    img = np.zeros((H, W))
    with pytest.raises(ValueError, match="sigma_px"):
        extract_ridges(img, 0.1)
    with pytest.raises(ValueError, match="2-D"):
        extract_ridges(np.zeros((4, 5, 3)), 1.0)
    with pytest.raises(ValueError, match="dtype"):
        extract_ridges(np.zeros((H, W), bool), 1.0)
    bad = img.copy()
    bad[3, 4] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        extract_ridges(bad, 1.0)
    with pytest.raises(ValueError, match="mask"):
        extract_ridges(img, 1.0, mask=np.ones((3, 3), bool))
    with pytest.raises(ValueError, match="threshold"):
        extract_ridges(img, 1.0, threshold=-1.0)
    assert len(extract_ridges(img, 1.0)) == 0  # a blank frame has no lines


# ============================================================================================
# Curves and predictions
# ============================================================================================


def _gapped_ring(radius, gaps_deg, gap_width_deg, centre=(160.0, 120.0)):
    d = np.hypot(_UU - centre[0], _VV - centre[1]) - radius
    img = _render(d, width=1.2, amplitude=120.0)
    phi = np.degrees(np.arctan2(_VV - centre[1], _UU - centre[0])) % 360
    for g in gaps_deg:
        img[np.abs((phi - g + 180) % 360 - 180) < gap_width_deg / 2] = 10.0
    return img


def test_group_curves_bridges_small_gaps_only():
    img = _gapped_ring(80.0, [10, 100, 190, 280], gap_width_deg=3.0)  # 4 gaps of ≈ 4 px
    R = extract_ridges(img, 1.5)
    G = group_curves(R, max_gap_px=8.0)
    assert len(G) == 1 and G[0].size > 450
    G_tight = group_curves(R, max_gap_px=1.0)
    assert len(G_tight) == 4


def test_group_curves_keeps_distinct_curves_apart():
    d1 = np.hypot(_UU - 160, _VV - 120) - 90
    d2 = np.hypot(_UU - 161, _VV - 119) - 50
    # a radial spoke that crosses the inner ring and stops 4 px short of the outer ring
    # (perpendicular to both)
    spoke = np.where((_UU > 180) & (_UU < 246), np.abs(_VV - 120.0), np.inf)
    img = 10 + 120 * (np.exp(-(d1**2) / 2.88) + np.exp(-(d2**2) / 2.88) + np.exp(-(spoke**2) / 2.88))
    R = extract_ridges(np.minimum(img, 255), 1.5)
    G = group_curves(R, max_gap_px=8.0, min_points=20)
    assert len(G) == 3
    radii = sorted(np.median(np.hypot(R.uv[g, 0] - 160, R.uv[g, 1] - 120)) for g in G)
    assert radii[0] < 50 + 1 and abs(radii[-1] - 90) < 1
    # the spoke's points stay off the rings (its abrupt ends fan out over ±2 px, Steger's
    # response to a line end)
    spoke_group = min(G, key=lambda g: np.ptp(R.uv[g, 1]))
    su = R.uv[spoke_group]
    mid = (su[:, 0] > 184) & (su[:, 0] < 242)
    assert np.ptp(su[mid, 1]) < 0.2 and np.ptp(su[:, 1]) < 5  # (0.1 px pull at the crossing)
    assert su[:, 0].min() > 178 and su[:, 0].max() < 247
    assert mid.sum() > 50  # both sides of the crossing, joined across it


def _brute_polyline_distance(P, curves, closed):
    out = np.full((len(P), len(curves)), np.inf)
    for k, C in enumerate(curves):
        C = np.vstack([C, C[:1]]) if closed else C
        A, B = C[:-1], C[1:]
        ab = B - A
        s = np.clip(((P[:, None, :] - A) * ab).sum(-1) / (ab * ab).sum(-1), 0, 1)
        foot = A + s[..., None] * ab
        out[:, k] = np.linalg.norm(P[:, None, :] - foot, axis=2).min(axis=1)
    return out


def test_assign_to_predictions_matches_brute_force():
    rng = np.random.default_rng(2)
    c1 = Ellipse(np.array([160.0, 120.0]), 90.0, 85.0, 0.2).sample(np.linspace(0, 2 * np.pi, 25, endpoint=False))
    c2 = Ellipse(np.array([162.0, 121.0]), 50.0, 46.0, 1.0).sample(np.linspace(0, 2 * np.pi, 400, endpoint=False))
    P = rng.uniform([40, 10], [280, 230], (3000, 2))
    gate = 4.0
    A = assign_to_predictions(P, [c1, c2], gate, closed=True)
    brute = _brute_polyline_distance(P, [c1, c2], closed=True)
    best = brute.min(axis=1)
    expect = np.where(best <= gate, brute.argmin(axis=1), -1)
    np.testing.assert_array_equal(A.labels, expect)
    within = best <= gate
    np.testing.assert_allclose(A.distance[within], best[within], atol=1e-9)
    assert np.all(np.isinf(A.distance[~within]))
    assert [g.size for g in A.groups] == [int((expect == 0).sum()), int((expect == 1).sum())]
    # a star of 6 open lines through one point: near it more midpoints crowd into the search
    # disc than the k nearest (the exhaustive fallback)
    star = [
        np.outer(np.linspace(-30, 30, 61), [math.cos(a), math.sin(a)]) + [160, 120]
        for a in np.arange(6) * math.pi / 6
    ]
    Q = rng.uniform([150, 110], [170, 130], (400, 2))
    A_star = assign_to_predictions(Q, star, gate)
    b_star = _brute_polyline_distance(Q, star, closed=False)
    np.testing.assert_allclose(A_star.distance, b_star.min(axis=1), atol=1e-9)
    ties = np.sort(b_star, axis=1)[:, 1] - b_star.min(axis=1) < 1e-9
    np.testing.assert_array_equal(A_star.labels[~ties], b_star.argmin(axis=1)[~ties])
    # open polylines: the closing segment does not count
    A_open = assign_to_predictions(P, [c1], gate)
    b_open = _brute_polyline_distance(P, [c1], closed=False)[:, 0]
    np.testing.assert_array_equal(A_open.labels, np.where(b_open <= gate, 0, -1))


def test_assign_ring_points_to_predicted_rings_with_direction_gate():
    e1 = Ellipse(np.array([161.0, 119.0]), 95.0, 90.0, 0.3)
    e2 = Ellipse(np.array([160.0, 121.0]), 52.0, 49.0, 0.9)
    img = _ellipse_image([e1, e2], width=1.2, amplitude=120.0)
    img[100:140, 20:300] += 120.0 * np.exp(-((np.arange(100, 140)[:, None] - 120.0) ** 2) / 2.88)  # a bar across
    R = extract_ridges(img, 1.5)
    # predictions from a slightly wrong pose: shifted by 1.5 px
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    pred = [e1.sample(t) + [1.5, -1.0], e2.sample(t) + [1.5, -1.0]]
    A = assign_to_predictions(R, pred, 5.0, closed=True, max_angle_deg=30.0)
    for k, e in enumerate((e1, e2)):
        pts = R.uv[A.groups[k]]
        assert len(pts) > 0.8 * 2 * math.pi * e.a
        assert np.abs(e.distance(pts)).max() < 0.5  # ring points only (0.2 px pull at the bar)
    # without the direction gate the bar's points where it crosses the rings come in too
    A_loose = assign_to_predictions(R, pred, 5.0, closed=True)
    worst = max(np.abs(e.distance(R.uv[A_loose.groups[k]])).max() for k, e in enumerate((e1, e2)))
    assert worst > 1.0
    with pytest.raises(ValueError, match="max_distance_px"):
        assign_to_predictions(R, pred, 0.0)
    with pytest.raises(ValueError, match=r"predicted_curves\[1\]"):
        assign_to_predictions(R, [pred[0], np.zeros((3, 3))], 5.0)
    with pytest.raises(ValueError, match="needs RidgePoints"):
        assign_to_predictions(R.uv, pred, 5.0, max_angle_deg=10.0)


# ============================================================================================
# End to end: rendered rings → ridges → curves → ellipses
# ============================================================================================


@pytest.mark.parametrize("noise", [0.0, 2.0])
def test_rings_end_to_end(noise):
    e1 = Ellipse(np.array([161.3, 118.6]), 96.0, 88.0, 0.35)
    e2 = Ellipse(np.array([160.4, 120.2]), 54.0, 50.0, 1.1)
    img = _ellipse_image([e1, e2], width=1.2, amplitude=120.0, background=8.0)
    rng = np.random.default_rng(4)
    img = np.clip(np.rint(img + rng.normal(0, noise, img.shape)), 0, 255).astype(np.uint8)
    R = extract_ridges(img, 1.5)
    G = group_curves(R)
    assert len(G) == 2
    fits = sorted((fit_ellipse(R.uv[g]) for g in G), key=lambda f: -f.a)
    tol = 0.05 if noise == 0 else 0.1
    for f, e in zip(fits, (e1, e2)):
        np.testing.assert_allclose(f.center, e.center, atol=tol)
        assert abs(f.a - e.a) < tol + 0.03 and abs(f.b - e.b) < tol + 0.03
        assert _angle_diff(f.angle, e.angle) < 0.01
        assert f.reliable and f.arc_coverage_deg > 355
        # (noise-free, the residuals are Steger's deterministic ±0.03 px pattern, not Gaussian,
        # and a 3 σ̂ gate trims its extremes; with noise almost every point is kept)
        assert f.n_inliers > (0.97 if noise else 0.9) * f.n_points
        if noise:
            assert 0.005 < f.rms_residual < 0.1


def test_features_bench_frame_and_report():
    from mauv.perception import features_bench

    out = features_bench.run(runs=1)
    assert out["curves"][:2] == sorted(out["curves"][:2], reverse=True) and len(out["curves"]) == 2
    # the r1_pipe-like rings (≈ 189 px and 107 px radius, σ = 1 px, 2 DN noise) are recovered
    assert max(out["max_param_error_px"]) < 0.05
    assert {"ridges", "grouping", "fits", "total", "assign", "tracking_total"} <= set(out["median_ms"])
