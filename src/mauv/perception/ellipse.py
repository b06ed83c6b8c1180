"""Ellipses in the image (or any 2-D frame): conics, exact distances, robust and geometric fits.

Host-side NumPy + OpenCV (runs on real camera frames, outside ``jit``). Points are ``(N, 2)``
arrays in one 2-D frame — image pixels ``(u, v)`` (OpenCV: ``u`` column, ``v`` row, pixel centres
at integers) or normalised image coordinates ``(x/z, y/z)`` after undistortion; nothing here
assumes a pixel scale (algebraic fits run on Hartley-normalised points, tolerances are relative to
the ellipse size, the RANSAC threshold is given in the points' units or estimated from them).

Conventions
-----------
- An :class:`Ellipse` is ``center`` (2,), semi-axes ``a ≥ b > 0`` and ``angle`` ∈ [0, π): the
  major axis points along ``(cos angle, sin angle)`` — measured from the first coordinate axis
  towards the second (from +u towards +v, i.e. clockwise on screen for image coordinates). Its
  points are ``x(t) = center + R(angle) (a cos t, b sin t)`` with the eccentric (parametric)
  angle ``t``.
- Conic (thesis eq. 8.6–8.7): ``a x² + 2h xy + b y² + 2g x + 2f y + c = 0`` ⇔ ``x̃ᵀ C x̃ = 0`` with
  ``C = [[a, h, g], [h, b, f], [g, f, c]]`` and ``x̃ = (x, y, 1)``. :attr:`Ellipse.conic` is
  normalised to unit Frobenius norm with the sign that makes ``x̃ᵀ C x̃ < 0`` inside.
- OpenCV's ``RotatedRect`` (``cv2.fitEllipse*``) is ``((cx, cy), (width, height), angle_deg)``
  with FULL axis lengths: ``width`` along ``(cos angle, sin angle)``, ``height`` perpendicular,
  either may be the larger; :meth:`Ellipse.from_cv` / :meth:`Ellipse.to_cv` convert.

Algorithms
----------
- Distance to an ellipse: D. Eberly, "Distance from a point to an ellipse, an ellipsoid, or a
  hyperellipsoid", Geometric Tools (2013): reflect into the first quadrant, the foot point is
  ``x_i = r_i y_i / (s̄ + r_i)`` with ``s̄`` the unique root of the strictly decreasing convex
  ``G(s) = Σ (r_i z_i / (s + r_i))² − 1`` in Eberly's bracket, found here by a Newton iteration
  from the bracket's left end (monotone for a convex decreasing function) interleaved with
  bisection of the remaining bracket; the axis cases are closed form.
- Algebraic fits, all on points normalised as in R. Hartley, "In defense of the eight-point
  algorithm", IEEE TPAMI 19(6), 1997 (centroid to the origin, mean distance √2):
  ``"taubin"`` — G. Taubin's approximate mean square conic (IEEE TPAMI 13(11), 1991), float64,
  the least biased algebraic fit, falling back to the direct fit when the conic is no ellipse;
  ``"fitzgibbon"`` — A. Fitzgibbon, M. Pilu, R. Fisher, "Direct least square fitting of
  ellipses", IEEE TPAMI 21(5), 1999, in the stable form of R. Halíř, J. Flusser (WSCG 1998),
  float64, batched for RANSAC; ``"direct"`` = ``cv2.fitEllipseDirect`` (the same estimator,
  float32 input) and ``"ams"`` = ``cv2.fitEllipseAMS``. Caution: OpenCV 4.x's AMS scales the
  points by 100/Σ|p − c| (so the scale shrinks with the number of points) and then tests its
  5×5 matrix against an absolute determinant of 10⁻¹⁰; for a few hundred points that test
  fails, and it refits shifted points or falls back to ``fitEllipse`` — on 1000 exact points
  of a 120 px ellipse it is off by 0.04 px (measured, tested). Hence the float64 Taubin default.
  :func:`fit_conic` returns Taubin's general conic (any type).
- RANSAC (M. Fischler, R. Bolles, CACM 24(6), 1981): the algebraic fit of all points is scored
  first; then minimal samples of 6 points fitted with the direct method (batched); hypotheses
  ranked by the truncated (MSAC) Sampson distance — the first-order orthogonal distance
  ``f/|∇f|`` (Hartley & Zisserman, Multiple View Geometry, 2nd ed., §4.2.6) — or, without a
  threshold, by the least median of squares (Rousseeuw & Leroy, Robust Regression and Outlier
  Detection, 1987, with their scale estimate); adaptive iteration count
  ``log(1 − p)/log(1 − w⁶)``, and an early end once a hypothesis explains 97.5 % of the points
  (so clean data skip most of the sampling); without a given threshold only the all-points fit
  may end the search early (97.5 % within 3 σ̂, after out-scoring 32 random hypotheses), and
  otherwise the count for 50 % outliers is drawn (the LMedS scale of a poor hypothesis is
  inflated by itself). Inliers are
  decided by the exact orthogonal distance; without a given threshold at 3 σ̂, σ̂ the
  re-weighted scale of the current fit (Rousseeuw & Leroy), re-estimated after each fit stage
  (LO-RANSAC re-fit of the inliers, geometric refinement).
- Geometric refinement: orthogonal-distance least squares over (centre, a, b, angle), S. J. Ahn,
  W. Rauh, H.-J. Warnecke, "Least-squares orthogonal distances fitting of circle, sphere,
  ellipse, hyperbola, and parabola", Pattern Recognition 34 (2001): each iteration finds the foot
  points, the residual is the signed orthogonal distance ``dᵢ = nᵢ·(pᵢ − x(tᵢ))`` and its
  Jacobian is ``∂dᵢ/∂θ = −nᵢ·∂x(tᵢ; θ)/∂θ`` at the fixed foot parameter (the foot point is a
  stationary point of the distance), solved by Levenberg–Marquardt. Algebraic fits are biased on
  short arcs (they shrink the ellipse); the orthogonal fit is the maximum-likelihood estimate for
  isotropic Gaussian point noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = [
    "RELIABLE_ARC_DEG",
    "Ellipse",
    "EllipseFit",
    "EllipseFitError",
    "FIT_METHODS",
    "arc_coverage_deg",
    "ellipse_foot_points",
    "fit_conic",
    "fit_ellipse",
    "normalize_points",
]

#: Frames whose fitted ring covers less than this arc (eccentric angle, degrees) are unreliable.
RELIABLE_ARC_DEG = 180.0

#: Algebraic estimators accepted by :func:`fit_ellipse`.
FIT_METHODS = ("taubin", "fitzgibbon", "ams", "direct")

_RANSAC_SAMPLE = 6

#: RMS of a unit Gaussian truncated at ±2.5: √(1 − 2·2.5·φ(2.5)/(2Φ(2.5) − 1)).
_TRUNC_RMS = 0.9546


class EllipseFitError(ValueError):
    """No ellipse can be fitted (too few points, degenerate configuration, not an ellipse)."""


# --------------------------------------------------------------------------------------------
# The ellipse
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Ellipse:
    """A geometric ellipse: ``center`` (2,), semi-axes ``a ≥ b > 0``, ``angle`` ∈ [0, π) (rad).

    The major axis points along ``(cos angle, sin angle)`` (from the first coordinate axis towards
    the second). Units are those of the 2-D frame (px, or normalised image coordinates).
    """

    center: np.ndarray
    a: float
    b: float
    angle: float

    def __post_init__(self) -> None:
        c = np.asarray(self.center, dtype=float).reshape(-1)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValueError(f"Ellipse.center: got {self.center!r}: two finite numbers")
        a, b, ang = float(self.a), float(self.b), float(self.angle)
        if not (math.isfinite(a) and math.isfinite(b) and a > 0 and b > 0):
            raise ValueError(f"Ellipse semi-axes: got a={self.a!r}, b={self.b!r}: finite and > 0")
        if not math.isfinite(ang):
            raise ValueError(f"Ellipse.angle: got {self.angle!r}: a finite angle in rad")
        if b > a:  # keep a ≥ b: the major axis turns by 90°
            a, b, ang = b, a, ang + 0.5 * math.pi
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        ang = float(np.mod(ang, math.pi))
        object.__setattr__(self, "angle", 0.0 if ang >= math.pi else ang)  # (−1e-17 mod π rounds to π)

    # -- derived quantities ---------------------------------------------------------------
    @property
    def axes(self) -> tuple[float, float]:
        """Semi-axes ``(a, b)``, ``a ≥ b``."""
        return (self.a, self.b)

    @property
    def rotation(self) -> np.ndarray:
        """``R(angle)``: columns are the major and minor axis directions."""
        c, s = math.cos(self.angle), math.sin(self.angle)
        return np.array([[c, -s], [s, c]])

    @property
    def conic(self) -> np.ndarray:
        """Conic matrix of eq. 8.7, unit Frobenius norm, ``x̃ᵀ C x̃ < 0`` inside.

        From ``(x − c)ᵀ M (x − c) = 1`` with ``M = R diag(a⁻², b⁻²) Rᵀ``:
        ``C ∝ [[M, −M c], [−cᵀ M, cᵀ M c − 1]]``.
        """
        R = self.rotation
        M = R @ np.diag([self.a**-2, self.b**-2]) @ R.T
        Mc = M @ self.center
        C = np.empty((3, 3))
        C[:2, :2] = M
        C[:2, 2] = C[2, :2] = -Mc
        C[2, 2] = self.center @ Mc - 1.0
        return C / np.linalg.norm(C)

    def sample(self, t) -> np.ndarray:
        """Points ``x(t)`` (…, 2) at eccentric angles ``t`` (rad)."""
        t = np.asarray(t, dtype=float)
        local = np.stack([self.a * np.cos(t), self.b * np.sin(t)], axis=-1)
        return self.center + local @ self.rotation.T

    def to_local(self, points) -> np.ndarray:
        """Coordinates (…, 2) along the major and minor axes, origin at the centre."""
        return (np.asarray(points, dtype=float) - self.center) @ self.rotation

    def eccentric_angle(self, points) -> np.ndarray:
        """Eccentric angle of each point's position, ``atan2(y/b, x/a)`` in the axis frame (rad).

        For points on the ellipse this is their parameter ``t``; off the curve it is the angle of
        the point radially scaled onto the ellipse (the foot point's angle, which
        :func:`arc_coverage_deg` uses, needs :func:`ellipse_foot_points`).
        """
        q = self.to_local(points)
        return np.arctan2(q[..., 1] / self.b, q[..., 0] / self.a)

    def distance(self, points, signed: bool = False) -> np.ndarray:
        """Exact orthogonal distance of each point to the ellipse (Eberly 2013); see
        :func:`ellipse_foot_points`. ``signed``: negative inside."""
        _, d = ellipse_foot_points(points, self)
        return d if signed else np.abs(d)

    # -- OpenCV ---------------------------------------------------------------------------
    @classmethod
    def from_cv(cls, rect) -> Ellipse:
        """From OpenCV's ``RotatedRect`` ``((cx, cy), (width, height), angle_deg)``.

        ``width`` and ``height`` are FULL axis lengths; ``width`` lies along
        ``(cos angle, sin angle)``. Either may be the larger; the result has ``a ≥ b``.
        """
        (cx, cy), (w, h), deg = rect
        if not (w > 0 and h > 0):
            raise EllipseFitError(f"OpenCV ellipse: got axis lengths ({w}, {h}): both > 0")
        return cls(np.array([cx, cy], dtype=float), 0.5 * w, 0.5 * h, math.radians(deg))

    def to_cv(self) -> tuple[tuple[float, float], tuple[float, float], float]:
        """As OpenCV's ``RotatedRect``: ``((cx, cy), (2a, 2b), angle_deg)``."""
        return (
            (float(self.center[0]), float(self.center[1])),
            (2.0 * self.a, 2.0 * self.b),
            math.degrees(self.angle),
        )

    # -- conics ---------------------------------------------------------------------------
    @classmethod
    def from_conic(cls, C) -> Ellipse:
        """From a conic matrix (eq. 8.7, any scale and sign); raises if it is not a real ellipse.

        Centre ``c = −M⁻¹ m`` for ``C = [[M, m], [mᵀ, f]]``; with ``f₀ = f + mᵀ c`` the ellipse is
        ``(x − c)ᵀ (M / −f₀) (x − c) = 1``; the semi-axes are ``1/√μ`` for the eigenvalues μ of
        ``M/−f₀`` and the major axis is the eigenvector of the smaller one.
        """
        C = np.asarray(C, dtype=float)
        if C.shape != (3, 3) or not np.all(np.isfinite(C)):
            raise EllipseFitError(f"conic: got shape {C.shape}: a finite 3×3 matrix")
        C = 0.5 * (C + C.T)
        coef = np.array([C[0, 0], 2 * C[0, 1], C[1, 1], 2 * C[0, 2], 2 * C[1, 2], C[2, 2]])
        e = _ellipse_from_coef(coef)
        if e is None:
            raise EllipseFitError("conic: not a real, non-degenerate ellipse")
        return cls(e.center, e.a, e.b, e.angle)


@dataclass(frozen=True)
class EllipseFit(Ellipse):
    """Result of :func:`fit_ellipse`: the ellipse plus how it was obtained and how well it fits.

    - ``inliers`` (N,) bool over the input points;
    - ``rms_residual``: RMS orthogonal distance of the inliers (units of the points: px for pixel
      coordinates);
    - ``n_points`` / ``n_inliers``;
    - ``arc_coverage_deg``: arc the inliers cover in eccentric angle, 360° minus the largest gap
      (:func:`arc_coverage_deg`); fits below :data:`RELIABLE_ARC_DEG` are ``reliable = False``;
    - ``method`` (algebraic estimator), ``refined`` (the geometric refinement converged and was
      used), ``ransac_iterations`` (hypotheses drawn; 0 without RANSAC), ``threshold`` (inlier
      distance used, units of the points; ``inf`` without RANSAC);
    - ``covariance``: 5×5 covariance of ``(cx, cy, a, b, angle)`` from the refinement's Jacobian,
      ``σ̂² (JᵀJ)⁺`` with ``σ̂² = Σd²/(n − 5)`` (``None`` when not refined; for a circle the
      unobservable angle gets zero variance).
    """

    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    rms_residual: float = float("nan")
    n_points: int = 0
    n_inliers: int = 0
    arc_coverage_deg: float = 0.0
    method: str = "taubin"
    refined: bool = False
    ransac_iterations: int = 0
    threshold: float = float("inf")
    covariance: np.ndarray | None = None

    @property
    def reliable(self) -> bool:
        """Whether the inliers cover at least :data:`RELIABLE_ARC_DEG` of the ellipse."""
        return self.arc_coverage_deg >= RELIABLE_ARC_DEG

    @property
    def ellipse(self) -> Ellipse:
        """The bare geometric ellipse."""
        return Ellipse(self.center, self.a, self.b, self.angle)


# --------------------------------------------------------------------------------------------
# Input checks and normalisation
# --------------------------------------------------------------------------------------------


def _as_points(points, name: str = "points", min_count: int = 0) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name}: got an array of shape {p.shape}: shape (N, 2)")
    if not np.all(np.isfinite(p)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(p), axis=1))[0])
        raise ValueError(f"{name}[{bad}]: got {p[bad].tolist()}: finite coordinates")
    if len(p) < min_count:
        raise EllipseFitError(f"{name}: got {len(p)} points: at least {min_count}")
    return p


def normalize_points(points) -> tuple[np.ndarray, np.ndarray, float]:
    """Hartley normalisation: ``(p − m)·s`` with centroid ``m`` and mean distance √2 (Hartley 1997).

    Returns ``(normalised points, m, s)``. Raises :class:`EllipseFitError` if all points coincide.
    """
    p = _as_points(points)
    m = p.mean(axis=0)
    mean_dist = float(np.mean(np.hypot(p[:, 0] - m[0], p[:, 1] - m[1])))
    if not mean_dist > 0:
        raise EllipseFitError("points: all coincide; no conic can be fitted")
    s = math.sqrt(2.0) / mean_dist
    return (p - m) * s, m, s


def _denormalize(e_n: Ellipse, m: np.ndarray, s: float) -> Ellipse:
    return Ellipse(e_n.center / s + m, e_n.a / s, e_n.b / s, e_n.angle)


# --------------------------------------------------------------------------------------------
# Conic coefficients  (A x² + B xy + C y² + D x + E y + F; B = 2h, D = 2g, E = 2f of eq. 8.6)
# --------------------------------------------------------------------------------------------


def _conic_to_params(coef: np.ndarray):
    """Batched conic coefficients (K, 6) → ``(xc, yc, a, b, angle, valid)`` (each (K,))."""
    coef = np.asarray(coef, dtype=float)
    flip = (coef[:, 0] + coef[:, 2]) < 0
    coef = np.where(flip[:, None], -coef, coef)
    A, B, C, D, E, F = coef.T
    det = A * C - 0.25 * B * B  # det M, M = [[A, B/2], [B/2, C]]
    scale = np.maximum(np.abs(A) + np.abs(C), 1e-300)
    ok = det > 1e-12 * scale * scale
    det_s = np.where(ok, det, 1.0)
    xc = (0.25 * B * E - 0.5 * C * D) / det_s
    yc = (0.25 * B * D - 0.5 * A * E) / det_s
    f0 = F + 0.5 * (D * xc + E * yc)  # value at the centre
    root = np.sqrt(0.25 * (A - C) ** 2 + 0.25 * B * B)
    mu_small = 0.5 * (A + C) - root
    mu_big = 0.5 * (A + C) + root
    ok &= (f0 < 0) & (mu_small > 0)
    f0_s = np.where(ok, f0, -1.0)
    a = np.sqrt(-f0_s / np.where(ok, mu_small, 1.0))
    b = np.sqrt(-f0_s / np.where(ok, mu_big, 1.0))
    angle = np.mod(0.5 * np.arctan2(B, A - C) + 0.5 * np.pi, np.pi)
    ok &= np.isfinite(a) & np.isfinite(b) & np.isfinite(xc) & np.isfinite(yc)
    return xc, yc, a, b, angle, ok


_C1_INV = np.array([[0.0, 0.0, 0.5], [0.0, -1.0, 0.0], [0.5, 0.0, 0.0]])


def _direct_fit_batch(P: np.ndarray):
    """Fitzgibbon's direct ellipse fit (Halíř–Flusser form) on point sets P (K, n, 2), n ≥ 5.

    Returns conic coefficients (K, 6) and a validity mask (K,). Scatter ``S = Dᵀ D`` split into
    quadratic/linear blocks; the linear part is eliminated, ``T = −S₃⁻¹ S₂ᵀ``,
    ``M = C₁⁻¹ (S₁ + S₂ T)``; the ellipse is the eigenvector of M with ``4AC − B² > 0``.
    """
    x, y = P[..., 0], P[..., 1]
    D1 = np.stack([x * x, x * y, y * y], axis=-1)
    D2 = np.stack([x, y, np.ones_like(x)], axis=-1)
    S1 = np.einsum("kni,knj->kij", D1, D1)
    S2 = np.einsum("kni,knj->kij", D1, D2)
    S3 = np.einsum("kni,knj->kij", D2, D2)
    K = P.shape[0]
    valid = np.abs(np.linalg.det(S3)) > 1e-12 * np.einsum("kii->k", S3) ** 3
    S3 = np.where(valid[:, None, None], S3, np.eye(3))
    T = -np.linalg.solve(S3, np.swapaxes(S2, 1, 2))
    M = _C1_INV @ (S1 + S2 @ T)
    if not np.all(np.isfinite(M)):
        fin = np.all(np.isfinite(M), axis=(1, 2))
        valid &= fin
        M = np.where(fin[:, None, None], M, np.eye(3))
    w, V = np.linalg.eig(M)
    V = V.real
    cond = 4.0 * V[:, 0, :] * V[:, 2, :] - V[:, 1, :] ** 2  # (K, 3) per eigenvector
    cond = np.where(np.abs(w.imag) > 1e-9 * (1.0 + np.abs(w.real)), -np.inf, cond)
    pick = np.argmax(cond, axis=1)
    valid &= cond[np.arange(K), pick] > 0
    a1 = V[np.arange(K), :, pick]  # (K, 3)
    a2 = np.einsum("kij,kj->ki", T, a1)
    return np.concatenate([a1, a2], axis=1), valid


def _ellipse_from_coef(coef) -> Ellipse | None:
    """The ellipse of one conic (A, B, C, D, E, F), or None if it is not a real ellipse."""
    xc, yc, a, b, ang, ok = _conic_to_params(np.asarray(coef, dtype=float)[None, :])
    return Ellipse(np.array([xc[0], yc[0]]), a[0], b[0], ang[0]) if ok[0] else None


def _params_from_coef(coef: np.ndarray) -> Ellipse:
    e = _ellipse_from_coef(coef)
    if e is None:
        raise EllipseFitError("points: the algebraic fit is not a real ellipse (degenerate data?)")
    return e


def _algebraic_fit(Pn: np.ndarray, method: str) -> Ellipse:
    """One algebraic ellipse fit on Hartley-normalised points (result in the same coordinates)."""
    if method == "taubin":
        e = _ellipse_from_coef(_taubin_coef(Pn))
        if e is not None:
            return e
        method = "fitzgibbon"  # Taubin's conic is no ellipse (short noisy arc): ellipse-specific fit
    if method == "fitzgibbon":
        coef, ok = _direct_fit_batch(Pn[None])
        if not ok[0]:
            raise EllipseFitError("points: degenerate for the direct ellipse fit (collinear?)")
        return _params_from_coef(coef[0])
    pts = np.ascontiguousarray(Pn, dtype=np.float32)
    fn = cv2.fitEllipseAMS if method == "ams" else cv2.fitEllipseDirect
    try:
        rect = fn(pts)
    except cv2.error as exc:  # pragma: no cover - OpenCV refuses degenerate input
        raise EllipseFitError(f"points: OpenCV {fn.__name__} failed: {exc}") from exc
    (cx, cy), (w, h), _ = rect
    if not (np.isfinite([cx, cy, w, h]).all() and w > 0 and h > 0):
        raise EllipseFitError(f"points: OpenCV {fn.__name__} returned no ellipse ({rect})")
    return Ellipse.from_cv(rect)


def _taubin_coef(Pn: np.ndarray) -> np.ndarray:
    """Taubin's conic fit (Taubin 1991) on normalised points: coefficients (A, B, C, D, E, F).

    Minimises the algebraic error normalised by the mean squared gradient,
    ``θᵀ S θ / θᵀ N θ`` (``S = Σ ξξᵀ``, ``N = Σ ∇ξ∇ξᵀ``; smallest generalised eigenvalue). N is
    singular in the constant term, so F is eliminated from S first.
    """
    x, y = Pn[:, 0], Pn[:, 1]
    n = len(x)
    xi = np.empty((n, 6))
    xi[:, 0], xi[:, 1], xi[:, 2], xi[:, 3], xi[:, 4], xi[:, 5] = x * x, x * y, y * y, x, y, 1.0
    S = xi.T @ xi
    # N = Σ ∇ξ ∇ξᵀ for ∇ξ = (2x, y, 0, 1, 0, 0) and (0, x, 2y, 0, 1, 0): from the moments in S
    sxx, sxy, syy, sx, sy = S[3, 3], S[3, 4], S[4, 4], S[3, 5], S[4, 5]
    N = np.array(
        [
            [4 * sxx, 2 * sxy, 0.0, 2 * sx, 0.0],
            [2 * sxy, sxx + syy, 2 * sxy, sy, sx],
            [0.0, 2 * sxy, 4 * syy, 0.0, 2 * sy],
            [2 * sx, sy, 0.0, n, 0.0],
            [0.0, sx, 2 * sy, 0.0, n],
        ]
    )
    S12, S22 = S[:5, 5], S[5, 5]
    Sr = S[:5, :5] - np.outer(S12, S12) / S22
    try:
        w, V = np.linalg.eig(np.linalg.solve(N, Sr))
    except np.linalg.LinAlgError as exc:  # e.g. all points on one axis-parallel line
        raise EllipseFitError("points: degenerate for a conic fit (collinear?)") from exc
    real = np.abs(w.imag) <= 1e-9 * (1.0 + np.abs(w.real))
    k = int(np.argmin(np.where(real, np.abs(w.real), np.inf)))
    t5 = V[:, k].real
    return np.append(t5, -S12 @ t5 / S22)


def fit_conic(points) -> np.ndarray:
    """General conic through the points by Taubin's method (Taubin 1991), any conic type.

    Fitted on Hartley-normalised points and returned as the 3×3 conic matrix of eq. 8.7 in the
    input coordinates (unit Frobenius norm; the sign is arbitrary for a non-ellipse). At least 5
    points.
    """
    p = _as_points(points, min_count=5)
    Pn, m, s = normalize_points(p)
    coef = _taubin_coef(Pn)
    Cn = np.array(
        [
            [coef[0], 0.5 * coef[1], 0.5 * coef[3]],
            [0.5 * coef[1], coef[2], 0.5 * coef[4]],
            [0.5 * coef[3], 0.5 * coef[4], coef[5]],
        ]
    )
    Tm = np.array([[s, 0.0, -s * m[0]], [0.0, s, -s * m[1]], [0.0, 0.0, 1.0]])
    C = Tm.T @ Cn @ Tm
    return C / np.linalg.norm(C)


# --------------------------------------------------------------------------------------------
# Exact orthogonal distance (Eberly 2013)
# --------------------------------------------------------------------------------------------


def _foot_first_quadrant(y0, y1, e0: float, e1: float, max_iter: int = 60):
    """Closest point ``(x0, x1)`` on ``(x0/e0)² + (x1/e1)² = 1`` to ``(y0, y1)``, y ≥ 0, e0 ≥ e1.

    Eberly (2013) §2: for ``y0, y1 > 0`` the foot is ``x_i = r_i y_i/(s̄ + r_i)`` (r0 = (e0/e1)²,
    r1 = 1), ``s̄`` the root of ``G(s) = (r0 z0/(s + r0))² + (z1/(s + 1))² − 1`` (z = y/e) in
    ``[z1 − 1, 0]`` inside or ``[z1 − 1, |(r0 z0, z1)| − 1]`` outside (solved here for
    ``u = s + 1`` so that a tiny ``z1`` does not cancel). G is strictly decreasing and convex
    there, so its tangent at ``s = 0`` meets zero left of the root: that (or the bracket's left
    end) starts Newton steps which then stay left of the root and converge monotonically. Three
    plain steps settle points near the curve to rounding; the few others (e.g. near the pole at
    ``s = −1`` close to the major axis) continue with Newton steps each followed by a bisection
    of the remaining bracket ``[s_N, hi]`` (at least halving it) until converged. The axis cases
    ``y1 = 0`` / ``y0 = 0`` are closed form (Eberly's cusp test ``e0 y0 < e0² − e1²`` on the
    major axis).
    """
    y0 = np.asarray(y0, dtype=float)
    y1 = np.asarray(y1, dtype=float)
    z0, z1 = y0 / e0, y1 / e1
    r0 = (e0 / e1) ** 2
    c0 = r0 - 1.0  # ≥ 0
    n0 = r0 * z0
    g = z0 * z0 + z1 * z1 - 1.0
    hi = np.where(g < 0, 1.0, np.hypot(n0, z1))
    axis = (y0 <= 0) | (y1 <= 0)
    # tangent of G(u) at u = 1 (s = 0): u₁ = 1 − G(1)/G′(1) ≤ root by convexity
    dG1 = np.minimum(-2.0 * (z0 * z0 / r0 + z1 * z1), -1e-300)
    u = np.minimum(np.maximum(1.0 - g / dG1, z1), hi)
    u[axis] = 1.0  # the axis cases use the closed form below
    for _ in range(3):  # plain Newton from the left (monotone, never past the root)
        a0 = n0 / (u + c0)
        a1 = z1 / u
        dG = np.minimum(-2.0 * (a0 * a0 / (u + c0) + a1 * a1 / u), -1e-300)
        u = np.minimum(u - (a0 * a0 + a1 * a1 - 1.0) / dG, hi)
    # the few that have not settled: Newton steps interleaved with bisection of [u, hi]
    a0 = n0 / (u + c0)
    a1 = z1 / u
    Gu = a0 * a0 + a1 * a1 - 1.0
    dG = np.minimum(-2.0 * (a0 * a0 / (u + c0) + a1 * a1 / u), -1e-300)
    active = np.flatnonzero(~axis & (-Gu / dG > 1e-12 * u))
    if active.size:
        ua, ha, na, za = u[active], hi[active], n0[active], z1[active]
        done = np.zeros(active.size, dtype=bool)
        for _ in range(max_iter):
            a0 = na / (ua + c0)
            a1 = za / ua
            Gu = a0 * a0 + a1 * a1 - 1.0
            dG = np.minimum(-2.0 * (a0 * a0 / (ua + c0) + a1 * a1 / ua), -1e-300)
            un = np.minimum(ua + np.maximum(-Gu / dG, 0.0), ha)
            conv = (un - ua) <= 4e-16 * un
            mid = 0.5 * (un + ha)
            b0 = na / (mid + c0)
            b1 = za / mid
            right = b0 * b0 + b1 * b1 >= 1.0
            u_next = np.where(right, mid, un)
            ha = np.where(right, ha, mid)
            ua = np.where(done, ua, np.where(conv, un, u_next))
            done |= conv
            if done.all():
                break
        u[active] = ua
    x0 = r0 * y0 / (u + c0)
    x1 = y1 / u
    if axis.any():
        # y0 = 0 (y1 > 0): the end of the minor axis
        x0 = np.where(y0 > 0, x0, 0.0)
        x1 = np.where(y0 > 0, x1, e1)
        # y1 = 0: off the axis inside the evolute's cusp, else the end of the major axis
        denom0 = e0 * e0 - e1 * e1
        numer0 = e0 * y0
        cusp = numer0 < denom0
        xde0 = np.where(cusp, numer0 / (denom0 if denom0 > 0 else 1.0), 1.0)
        on_major = ~(y1 > 0)
        x0 = np.where(on_major, e0 * xde0, x0)
        x1 = np.where(on_major, e1 * np.sqrt(np.maximum(1.0 - xde0 * xde0, 0.0)), x1)
    return x0, x1


def _foot_local(q0: np.ndarray, q1: np.ndarray, a: float, b: float):
    """Foot points ``(f0, f1)`` in the axis frame and signed distances for axis-frame points."""
    x0, x1 = _foot_first_quadrant(np.abs(q0), np.abs(q1), a, b)
    f0 = np.copysign(x0, q0)
    f1 = np.copysign(x1, q1)
    d = np.hypot(q0 - f0, q1 - f1)
    inside = (q0 / a) ** 2 + (q1 / b) ** 2 < 1.0
    return f0, f1, np.where(inside, -d, d)


def ellipse_foot_points(points, ellipse: Ellipse) -> tuple[np.ndarray, np.ndarray]:
    """Closest points on the ellipse and signed orthogonal distances (Eberly 2013).

    Returns ``(foot (N, 2), distance (N,))``; the distance is negative inside the ellipse. Exact to
    rounding (a Newton–bisection root of Eberly's ``G(s)``), valid everywhere including the axes
    and the centre.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    q0, q1 = _axis_frame(p, ellipse)
    f0, f1, d = _foot_local(q0, q1, ellipse.a, ellipse.b)
    c, s = math.cos(ellipse.angle), math.sin(ellipse.angle)
    foot = np.stack([ellipse.center[0] + c * f0 - s * f1, ellipse.center[1] + s * f0 + c * f1], axis=1)
    return foot, d


def _signed_distance(P: np.ndarray, e: Ellipse) -> np.ndarray:
    q0, q1 = _axis_frame(P, e)
    return _foot_local(q0, q1, e.a, e.b)[2]


def _distance_and_param(P: np.ndarray, e: Ellipse) -> tuple[np.ndarray, np.ndarray]:
    """Signed distances and the eccentric angles of the foot points."""
    q0, q1 = _axis_frame(P, e)
    f0, f1, d = _foot_local(q0, q1, e.a, e.b)
    return d, np.arctan2(f1 / e.b, f0 / e.a)


def _axis_frame(P: np.ndarray, e):
    """Points in an ellipse's axis frame, ``q = R(angle)ᵀ (p − c)``; ``e`` an :class:`Ellipse` or
    θ = (cx, cy, a, b, angle)."""
    if isinstance(e, Ellipse):
        cx, cy, ang = e.center[0], e.center[1], e.angle
    else:
        cx, cy, ang = e[0], e[1], e[4]
    c, s = math.cos(ang), math.sin(ang)
    px, py = P[:, 0] - cx, P[:, 1] - cy
    return c * px + s * py, -s * px + c * py


# --------------------------------------------------------------------------------------------
# Arc coverage
# --------------------------------------------------------------------------------------------


def arc_coverage_deg(points, ellipse: Ellipse) -> float:
    """Angular extent (deg) the points cover around the ellipse: 360° minus the largest gap.

    Angles are the eccentric angles of the points' foot points on the ellipse, sorted on the
    circle; the wrap-around gap counts. No point → 0°, one point → 0°.
    """
    p = _as_points(points)
    if len(p) < 2:
        return 0.0
    return _coverage_deg(_distance_and_param(p, ellipse)[1])


def _coverage_deg(t: np.ndarray) -> float:
    """360° minus the largest gap between the angles t (rad) on the circle."""
    if t.size < 2:
        return 0.0
    t = np.sort(np.mod(t, 2.0 * np.pi))
    gaps = np.diff(t, append=t[0] + 2.0 * np.pi)
    return float(np.degrees(2.0 * np.pi - gaps.max()))


# --------------------------------------------------------------------------------------------
# RANSAC
# --------------------------------------------------------------------------------------------


def _sampson_batch(coef: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Sampson distance ``|f|/|∇f|`` of points P (n, 2) to conics coef (K, 6) → (K, n)."""
    x, y = P[:, 0][None, :], P[:, 1][None, :]
    A, B, C, D, E, F = (coef[:, i : i + 1] for i in range(6))
    f = A * x * x + B * x * y + C * y * y + D * x + E * y + F
    gx = 2 * A * x + B * y + D
    gy = B * x + 2 * C * y + E
    return np.abs(f) / np.sqrt(gx * gx + gy * gy + 1e-300)


def _lmeds_scale(d2_median: float, n: int) -> float:
    """Rousseeuw & Leroy (1987) LMedS scale: 1.4826 (1 + 5/(n − p)) √med(r²), p = 5."""
    return 1.4826 * (1.0 + 5.0 / max(n - 5, 1)) * math.sqrt(max(d2_median, 0.0))


def _coef_of(e: Ellipse) -> np.ndarray:
    """Conic coefficients ``(A, B, C, D, E, F)`` of an ellipse (B = 2h, D = 2g, E = 2f)."""
    C = e.conic
    return np.array([C[0, 0], 2 * C[0, 1], C[1, 1], 2 * C[0, 2], 2 * C[1, 2], C[2, 2]])


#: Without a given threshold the all-points fit must out-score this many random hypotheses
#: before it may end the search: if 30 % of the points are outliers, one of 32 six-point samples
#: is outlier-free with probability 98 % (and then scores far better than the contaminated fit).
_SEED_CHALLENGE = 32

#: A hypothesis explaining this fraction of the scoring points ends RANSAC at once (a 2.5 σ
#: threshold keeps 98.8 % of Gaussian inliers, 3 σ 99.7 %, so an outlier-free set reaches it).
_CONSENSUS_DONE = 0.975


def _ransac(Pn, thr_n, rng, confidence, max_iterations, score_points, seed: Ellipse | None = None):
    """Best hypothesis on normalised points; returns (Ellipse in normalised coords, threshold in
    normalised units, number of random hypotheses drawn, whether the seed won).

    ``seed`` (the algebraic fit of all points) is scored first like any hypothesis; when it — or,
    with a given threshold, any later one — explains at least 97.5 % of the scoring points
    within the threshold, no random sample can raise the consensus noticeably and the search
    ends (without a given threshold: 97.5 % within 3 σ̂, and only after the seed has out-scored
    32 random hypotheses) (for clean data this
    skips the random sampling). Otherwise 6-point direct fits are drawn in growing batches until
    the adaptive count ``log(1 − p)/log(1 − w⁶)`` for the best inlier ratio w is reached. Without
    a given threshold (LMedS), w is not trusted above 0.5 (a poor hypothesis inflates its own
    scale), so at least the count for 50 % outliers is drawn (293 for p = 0.99).
    """
    n = len(Pn)
    S = Pn if n <= score_points else Pn[:: -(-n // score_points)]  # an even spread of ≤ score_points
    S_pre = S[:: max(1, len(S) // 32)]
    best = {"score": np.inf, "coef": None, "scale": np.inf, "needed": max_iterations, "seed": False}
    best["seed_consensus"] = False
    drawn = 0
    batch = 8 if thr_n is not None else _SEED_CHALLENGE
    log_fail = math.log(max(1.0 - confidence, 1e-12))

    def scores(coef: np.ndarray, pts: np.ndarray):
        d = _sampson_batch(coef, pts)
        if thr_n is None:
            return d, np.partition(d * d, pts.shape[0] // 2, axis=1)[:, pts.shape[0] // 2]
        return d, np.minimum(d * d, thr_n * thr_n).sum(axis=1)

    def consider(coef: np.ndarray, is_seed: bool = False) -> None:
        if len(coef) > 16 and len(S_pre) < len(S):
            # preemptive scoring (Nistér 2003): a quarter of the batch, the best on a few
            # points, goes on to the full scoring
            _, pre = scores(coef, S_pre)
            coef = coef[np.argsort(pre)[: max(8, len(coef) // 4)]]
        d, score = scores(coef, S)
        j = int(np.argmin(score))
        if score[j] < best["score"]:
            best["score"], best["coef"], best["seed"] = float(score[j]), coef[j], is_seed
            if thr_n is None:
                best["scale"] = _lmeds_scale(best["score"], len(S))
                thr = max(2.5 * best["scale"], 1e-9)
            else:
                thr = thr_n
            w = float(np.mean(d[j] <= thr))
            # With the threshold derived from the hypothesis itself (LMedS) a poor hypothesis
            # inflates its own scale and "explains" everything, the all-points fit of
            # contaminated data included. There the consensus (judged at 3 σ̂: ridge points'
            # residuals have somewhat heavier tails than a Gaussian) only counts for the seed,
            # and only once the seed has also out-scored a first batch of random hypotheses;
            # otherwise the count never drops below the one for 50 % outliers.
            if thr_n is None:
                best["seed_consensus"] = is_seed and float(np.mean(d[j] <= 3.0 * best["scale"])) >= _CONSENSUS_DONE
            elif w >= _CONSENSUS_DONE:
                best["needed"] = 0
            if best["needed"] > 0:
                w_eff = w if thr_n is not None else min(w, 0.5)
                if w_eff > 0:
                    need = math.ceil(log_fail / math.log1p(-(w_eff**_RANSAC_SAMPLE)))
                    best["needed"] = min(max_iterations, int(need))

    if seed is not None:
        consider(_coef_of(seed)[None, :], is_seed=True)
    while drawn < best["needed"]:
        k = min(batch, max_iterations - drawn)
        if n <= 64:
            idx = np.argsort(rng.random((k, n)), axis=1)[:, :_RANSAC_SAMPLE]
        else:
            idx = rng.integers(0, n, size=(k, _RANSAC_SAMPLE))
            srt = np.sort(idx, axis=1)
            dup = np.any(srt[:, 1:] == srt[:, :-1], axis=1)
            if dup.any():
                idx[dup] = np.argsort(rng.random((int(dup.sum()), n)), axis=1)[:, :_RANSAC_SAMPLE]
        drawn += k
        batch = min(2 * batch, 64)
        coef, ok = _direct_fit_batch(Pn[idx])
        _, _, a, b, _, ok_e = _conic_to_params(coef)
        ok &= ok_e & (a < 50.0)  # normalised points spread over ~√2: reject absurd hypotheses
        if ok.any():
            consider(coef[ok])
        if best["seed"] and best["seed_consensus"]:
            break  # the seed beat the random challengers and explains the points
    if best["coef"] is None:
        raise EllipseFitError("points: RANSAC found no ellipse hypothesis (degenerate data?)")
    e = seed if best["seed"] else _params_from_coef(best["coef"])
    thr = thr_n if thr_n is not None else max(2.5 * best["scale"], 1e-9)
    return e, thr, drawn, best["seed"]


# --------------------------------------------------------------------------------------------
# Geometric (orthogonal-distance) refinement, Ahn et al. 2001
# --------------------------------------------------------------------------------------------


def _feet_newton(q0, q1, a: float, b: float, t: np.ndarray, steps: int):
    """Newton steps on the foot condition ``f(t) = (q − e(t))·e′(t) = 0``, ``e = (a cos t, b sin t)``
    (axis-frame points q). ``f′(t) = −|e′|² − (q − e)·e``; a step is taken only where ``f′ < 0``
    (a distance minimum). Returns ``(t, |last step|)``."""
    step = np.full_like(t, np.inf)
    for _ in range(steps):
        ct, st = np.cos(t), np.sin(t)
        rx, ry = q0 - a * ct, q1 - b * st
        f = ry * b * ct - rx * a * st
        fp = -(a * a * st * st + b * b * ct * ct) - (rx * a * ct + ry * b * st)
        step = np.where(fp < 0, f / np.minimum(fp, -1e-300), np.inf)
        t = np.where(fp < 0, t - step, t)
        if np.max(np.abs(step)) <= 1e-7:  # quadratic convergence: the error left is ~1e-14 rad
            break
    return t, np.abs(step)


def _settle_feet(P, th, t, steps: int):
    """Foot parameters for θ = (cx, cy, a, b, angle): Newton from ``t``, Eberly where it fails."""
    a, b = th[2], th[3]
    q0, q1 = _axis_frame(P, th)
    t, last = _feet_newton(q0, q1, a, b, t, steps)
    bad = ~(last <= 1e-7)
    if bad.any():
        # exact foot points (Eberly), their parameter in θ's own axis frame (a < b allowed)
        if a >= b:
            f0, f1, _ = _foot_local(q0[bad], q1[bad], a, b)
        else:  # Eberly wants the major axis first: swap the roles of the two axes
            f1, f0, _ = _foot_local(q1[bad], q0[bad], b, a)
        t = t.copy()
        t[bad] = np.arctan2(f1 / b, f0 / a)
    return t, q0, q1


def _refine(P: np.ndarray, e0: Ellipse, t0: np.ndarray | None = None, max_iter: int = 30, tol: float = 1e-8):
    """Levenberg–Marquardt on the signed orthogonal distances over θ = (cx, cy, a, b, angle).

    Residual ``dᵢ = nᵢ·(pᵢ − x(tᵢ; θ))`` (outward unit normal nᵢ at the foot point x(tᵢ)), Jacobian
    ``∂dᵢ/∂θ = −nᵢ·∂x(tᵢ; θ)/∂θ`` with ``∂x/∂c = I``, ``∂x/∂a = R (cos t, 0)``,
    ``∂x/∂b = R (0, sin t)``, ``∂x/∂angle = R J (a cos t, b sin t)`` (J the 90° rotation) — Ahn et
    al. (2001); the foot parameters are held fixed in the derivative because the foot point is a
    stationary point of the distance. Foot points are found anew at every trial θ: Newton on the
    orthogonality condition, warm-started from the previous ones (``t0``, or Eberly's exact foot
    points of ``e0``, at the start), exact Eberly wherever Newton does not settle. Returns
    ``(Ellipse, signed residuals at the solution, covariance 5×5, initial cost, converged)``.
    """
    n = len(P)
    theta = np.array([e0.center[0], e0.center[1], e0.a, e0.b, e0.angle])
    scale = float(theta[2])

    def residuals_and_jacobian(th, t, q0, q1):
        a, b = th[2], th[3]
        c, s = math.cos(th[4]), math.sin(th[4])
        ct, st = np.cos(t), np.sin(t)
        # outward normal in the axis frame ∝ ∇(x²/a² + y²/b²) ∝ (b cos t, a sin t)
        nl0, nl1 = b * ct, a * st
        nn = np.hypot(nl0, nl1)
        nl0, nl1 = nl0 / nn, nl1 / nn
        r = nl0 * (q0 - a * ct) + nl1 * (q1 - b * st)
        J = np.empty((n, 5))
        J[:, 0] = s * nl1 - c * nl0
        J[:, 1] = -(s * nl0 + c * nl1)
        J[:, 2] = -nl0 * ct
        J[:, 3] = -nl1 * st
        J[:, 4] = nl0 * b * st - nl1 * a * ct
        return r, J

    if t0 is None:
        t0 = _distance_and_param(P, e0)[1]
    t, q0, q1 = _settle_feet(P, theta, t0, steps=2)
    r, J = residuals_and_jacobian(theta, t, q0, q1)
    cost0 = cost = float(r @ r)
    converged = False
    lam = 1e-4
    for it in range(max_iter):
        JtJ = J.T @ J
        g = J.T @ r
        diag = np.maximum(np.diag(JtJ), 1e-12 * max(float(np.max(np.diag(JtJ))), 1e-300))
        if it > 0:
            # converged when the next Gauss–Newton step is negligible against the parameters'
            # own noise (1e-3 of their standard deviations) — no need to take it
            try:
                gn = -np.linalg.solve(JtJ + 1e-12 * np.diag(diag), g)
                sd = np.sqrt(cost / max(n - 5, 1) / diag)  # ≤ the marginal standard deviations
                if np.all(np.abs(gn) <= np.maximum(1e-3 * sd, np.r_[tol * scale * np.ones(4), tol])):
                    converged = True
                    break
            except np.linalg.LinAlgError:
                pass
        accepted = False
        for _ in range(10):
            try:
                delta = -np.linalg.solve(JtJ + lam * np.diag(diag), g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            th_new = theta + delta
            if not (th_new[2] > 0 and th_new[3] > 0 and np.all(np.isfinite(th_new))):
                lam *= 10.0
                continue
            t_new, q0, q1 = _settle_feet(P, th_new, t, steps=4)
            r_new, J_new = residuals_and_jacobian(th_new, t_new, q0, q1)
            cost_new = float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new <= cost:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            converged = True  # no descent direction left: a (numerical) minimum
            break
        small = bool(np.all(np.abs(delta[:4]) <= tol * scale) and abs(delta[4]) <= tol)
        decrease = cost - cost_new
        theta, t, r, J, cost = th_new, t_new, r_new, J_new, cost_new
        lam = max(lam * 0.1, 1e-12)
        if small or decrease <= 1e-9 * cost or cost <= 1e-30 * scale * scale * n:
            converged = True
            break
    e = Ellipse(theta[:2], theta[2], theta[3], theta[4])
    sigma2 = cost / max(n - 5, 1)
    # pseudo-inverse of JᵀJ through its eigen-decomposition (a circle leaves the angle
    # unobservable: that direction gets zero variance instead of infinity)
    lam_j, V = np.linalg.eigh(J.T @ J)
    keep = lam_j > 1e-12 * max(float(lam_j[-1]), 1e-300)
    cov = sigma2 * (V[:, keep] / lam_j[keep]) @ V[:, keep].T
    if e.a != theta[2]:  # a and b swapped by the constructor: permute the covariance
        perm = [0, 1, 3, 2, 4]
        cov = cov[np.ix_(perm, perm)]
        # and express the foot parameters in the returned ellipse's own axis frame
        c, s = math.cos(theta[4]), math.sin(theta[4])
        f0, f1 = theta[2] * np.cos(t), theta[3] * np.sin(t)
        foot = np.stack([theta[0] + c * f0 - s * f1, theta[1] + s * f0 + c * f1], axis=1)
        t = e.eccentric_angle(foot)
    elif e.angle != theta[4]:  # angle wrapped by π: x(t) = x'(t + π)
        t = t + math.pi * round((theta[4] - e.angle) / math.pi)
    return e, r, t, cov, cost0, converged


# --------------------------------------------------------------------------------------------
# The fit
# --------------------------------------------------------------------------------------------


def _reweighted_scale(d: np.ndarray, sigma: float, floor: float) -> float:
    """Re-weighted scale (Rousseeuw & Leroy 1987): σ ← RMS of the distances within 2.5 σ, made
    consistent for the truncation (÷ 0.9546), iterated from ``sigma`` to its fixed point (an
    outlier-inflated start shrinks onto the inliers' noise)."""
    for _ in range(8):
        w_in = d <= 2.5 * sigma
        k = int(w_in.sum())
        if k <= 5:
            break
        dd = d[w_in]
        new = max(math.sqrt(float(dd @ dd) / (k - 5)) / _TRUNC_RMS, floor)
        done = abs(new - sigma) <= 1e-2 * sigma
        sigma = new
        if done:
            break
    return sigma


class _LazyRng:
    """``numpy.random.Generator`` from a seed / Generator / None (seed 0), made on first use
    (clean data never draws a random sample)."""

    def __init__(self, rng) -> None:
        self._src, self._gen = rng, None

    def __getattr__(self, name):
        if self._gen is None:
            src = self._src
            if isinstance(src, np.random.Generator):
                self._gen = src
            else:
                self._gen = np.random.default_rng(0 if src is None else src)
        return getattr(self._gen, name)


def fit_ellipse(
    points,
    method: str = "taubin",
    ransac: bool = True,
    refine: bool = True,
    rng=None,
    *,
    inlier_threshold: float | None = None,
    confidence: float = 0.99,
    max_iterations: int = 500,
    score_points: int = 256,
) -> EllipseFit:
    """Robust ellipse fit to 2-D points (px or any other unit).

    Pipeline: Hartley normalisation → the algebraic fit ``method`` of all points → RANSAC (that
    fit scored first, then 6-point direct fits, ranked by MSAC/LMedS on the Sampson distance;
    inliers decided by the exact orthogonal distance) → ``method`` on the inliers, which
    re-classifies the points → geometric orthogonal-distance refinement (Ahn et al. 2001) of the
    inliers → inliers re-classified with the refined ellipse (refined once more if many changed).
    ``method``: ``"taubin"`` (float64 Taubin, default), ``"fitzgibbon"`` (float64 direct fit),
    ``"direct"`` (``cv2.fitEllipseDirect``), ``"ams"`` (``cv2.fitEllipseAMS``, see the module
    notes on its accuracy).

    Parameters
    ----------
    points: (N, 2) finite coordinates; N ≥ 6 with RANSAC, N ≥ 5 without.
    method: algebraic estimator, one of :data:`FIT_METHODS`.
    ransac: reject outliers by RANSAC; otherwise every point is an inlier.
    refine: run the orthogonal-distance refinement (unbiased on short arcs, unlike the algebraic
        fits); if it does not improve on the algebraic fit, that is kept and ``refined`` is False.
    rng: ``numpy.random.Generator``, seed, or None (seed 0: the same points give the same fit).
    inlier_threshold: orthogonal distance (units of the points) below which a point is an inlier.
        None: estimated from the data — starting from the LMedS scale σ̂ of the best hypothesis,
        σ̂ ← RMS distance of the points within 2.5 σ̂, made consistent for the truncation, to its
        fixed point (Rousseeuw & Leroy's re-weighting); inliers within 3 σ̂. Scale-free, valid
        below 50 % outliers, but it costs at least 32 random hypotheses (see :func:`_ransac`).
        For ridge points, ``3·hypot(median(RidgePoints.sigma), 1/(8 s²))`` (s² = σ_px² + w²,
        smoothing and line width) is a good explicit
        value (noise plus Steger's deterministic error) and lets clean data skip the sampling.
    confidence: RANSAC success probability for the adaptive iteration count.
    max_iterations: upper bound on RANSAC hypotheses.
    score_points: at most this many points (an even spread) score each hypothesis.

    Raises
    ------
    ValueError for malformed arguments; :class:`EllipseFitError` when no ellipse can be fitted.
    """
    if method not in FIT_METHODS:
        raise ValueError(f"fit_ellipse: method: got {method!r}: one of {', '.join(FIT_METHODS)}")
    if inlier_threshold is not None and not (
        math.isfinite(float(inlier_threshold)) and float(inlier_threshold) > 0
    ):
        raise ValueError(f"fit_ellipse: inlier_threshold: got {inlier_threshold!r}: finite, > 0 or None")
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"fit_ellipse: confidence: got {confidence!r}: in (0, 1)")
    if int(max_iterations) < 1:
        raise ValueError(f"fit_ellipse: max_iterations: got {max_iterations!r}: ≥ 1")
    if int(score_points) < _RANSAC_SAMPLE:
        raise ValueError(f"fit_ellipse: score_points: got {score_points!r}: ≥ {_RANSAC_SAMPLE}")
    P = _as_points(points, min_count=_RANSAC_SAMPLE if ransac else 5)
    n = len(P)
    Pn, m, s = normalize_points(P)
    try:
        e_all_n = _algebraic_fit(Pn, method)
    except EllipseFitError:
        if not ransac:
            raise
        e_all_n = None  # all points together are no ellipse; RANSAC may still find one

    auto = inlier_threshold is None
    floor = 1e-9 / s  # keeps noise-free data from a zero threshold
    t_start = d_all = t_all = None
    if ransac:
        gen = _LazyRng(rng)
        thr_n = None if auto else float(inlier_threshold) * s
        e_n, thr_n_used, drawn, seed_won = _ransac(
            Pn, thr_n, gen, confidence, int(max_iterations), int(score_points), seed=e_all_n
        )
        thr = thr_n_used / s
        e = _denormalize(e_n, m, s)
        d_all, t_all = _distance_and_param(P, e)
        if auto:
            thr = 3.0 * _reweighted_scale(np.abs(d_all), thr / 2.5, floor)
        inl = np.abs(d_all) <= thr
        if inl.sum() < 5:
            raise EllipseFitError(f"points: only {int(inl.sum())} RANSAC inliers of {n}: at least 5")
        if not (seed_won and inl.mean() >= _CONSENSUS_DONE):
            # local optimisation (LO-RANSAC): the inliers' algebraic fit re-classifies the points
            e_lo = _denormalize(_algebraic_fit(Pn[inl], method), m, s)
            d_lo, t_lo = _distance_and_param(P, e_lo)
            thr_lo = 3.0 * _reweighted_scale(np.abs(d_lo), thr / 3.0, floor) if auto else thr
            inl_lo = np.abs(d_lo) <= thr_lo
            if inl_lo.sum() >= inl.sum():
                e, d_all, t_all, thr, inl = e_lo, d_lo, t_lo, thr_lo, inl_lo
        t_start = t_all[inl]
    else:
        drawn, thr = 0, float("inf")
        inl = np.ones(n, dtype=bool)
        e = _denormalize(e_all_n, m, s)

    refined, cov = False, None
    if refine:
        for _ in range(2):
            try:
                e_r, r_r, t_r, cov_r, _, ok = _refine(P[inl], e, t_start)
            except (np.linalg.LinAlgError, EllipseFitError):
                break
            if not ok:
                break
            e, cov, refined = e_r, cov_r, True
            d_all, t_all = np.empty(n), np.empty(n)
            d_all[inl], t_all[inl] = r_r, t_r  # exact foot points of the refined ellipse
            if not ransac:
                break
            out = ~inl
            if out.any():
                d_all[out], t_all[out] = _distance_and_param(P[out], e)
            if auto:
                thr = 3.0 * _reweighted_scale(np.abs(d_all), thr / 3.0, floor)
            inl_new = np.abs(d_all) <= thr
            if inl_new.sum() < 5:
                break
            changed = int(np.count_nonzero(inl_new != inl))
            inl = inl_new
            # points flipping at the threshold have little weight: refine again only when the
            # inlier set really changed
            if changed <= max(2, int(inl.sum()) // 100):
                break
            t_start = t_all[inl]
    if d_all is None:
        d_all, t_all = _distance_and_param(P, e)
    d_in, t_in = d_all[inl], t_all[inl]
    rms = float(np.sqrt(np.mean(d_in * d_in)))
    cover = _coverage_deg(t_in)
    return EllipseFit(
        center=e.center,
        a=e.a,
        b=e.b,
        angle=e.angle,
        inliers=inl,
        rms_residual=rms,
        n_points=n,
        n_inliers=int(inl.sum()),
        arc_coverage_deg=cover,
        method=method,
        refined=refined,
        ransac_iterations=int(drawn),
        threshold=float(thr),
        covariance=cov,
    )
