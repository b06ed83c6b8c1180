"""Image features of structured light: sub-pixel ridge points, curves, and ellipses.

Host-side NumPy + OpenCV: runs on real camera frames, outside ``jit``. Images are 2-D arrays
``(H, W)`` (uint8, uint16 or float), indexed ``[row v, column u]``; pixel centres sit at integer
``(u, v)`` (OpenCV convention), and every coordinate returned here is ``(u, v)`` in px.

Ridges (a thin bright ring is a ridge, not an edge)
--------------------------------------------------
C. Steger, "An unbiased detector of curvilinear structures", IEEE TPAMI 20(2), 1998, §3:

1. ``L = G_σ * I`` (``cv2.sepFilter2D`` with ``cv2.getGaussianKernel``, ±3σ; σ matched to the
   line's half-width: a bar of half-width ``w`` needs ``σ ≥ w/√3``); first and second
   derivatives of L by central differences at the candidate pixels (``g = ∇L``, Hessian ``H``)
   — the derivative-of-Gaussian responses on the pixel grid, computed only where needed.
2. The direction ``n`` across the line is the eigenvector of H of the most negative eigenvalue
   ``λ = nᵀHn`` (bright line; Steger's "maximum absolute second directional derivative", which must
   be negative); ridge strength ``−λ`` (intensity/px²).
3. The second-order Taylor model along n puts the line centre at ``p = x + t n``,
   ``t = −(n·g)/(nᵀHn)``; the pixel is a line point when the centre falls inside
   it, ``|t nₓ| ≤ ½`` and ``|t n_y| ≤ ½``, and ``−λ`` exceeds the threshold.
4. Non-maximum suppression of the strength along n removes the rare double claims of two
   neighbouring pixels.

Only pixels whose Laplacian ``tr H`` is below ``−0.7 threshold`` are examined (a line point has
``λ_max ≈ 0``, so ``tr H ≈ λ``): one cheap full-image pass selects the few percent that matter.
The full-image passes write into per-thread buffers reused frame to frame, and the medians of the
noise estimate first try the frame's constant background (exact; two counts instead of a
partition on a dark structured-light frame).
Besides Steger's test we require ``|t| ≤ ½``: the square test alone admits ``|t|`` up to 1/√2
on diagonal lines, where the Taylor step's error (∝ |t|³) is almost three times larger, and the
naive digital line (``|t| ≤ ½ max(|nₓ|, |n_y|)``) is still inside, so no gaps open. Without an
explicit threshold it is ``k_sigma`` times the noise of the second-derivative response
(``L_uu``, ``L_vv`` on a sparse grid of pixels, 1.4826 × median absolute deviation — robust to
the few line pixels), so that it adapts to the sensor and exposure.

Accuracy. For a straight line with a symmetric profile the estimate is unbiased: the Taylor
step's error is odd in the pixel's offset δ from the centre (for a Gaussian profile of smoothed
width ``s² = σ² + w²`` it is ``≈ δ³/s²``, at most ``1/(8 s²)`` with ``|δ| ≤ ½``) and averages out
along the line. On a curve of radius ρ the smoothing moves the ridge towards the centre of
curvature by ``≈ σ_e²/(2ρ)``, ``σ_e² = σ² + ⅓`` (the Gaussian plus the central difference's box of
variance ⅓; the maximum of a blurred ring ∝ exp(−(r − ρ)²/2σ_e²)/√r) — e.g. 0.013 px for
σ = 1.5 px, ρ = 100 px. Both are tested.

Curves
------
:func:`group_curves` links 8-neighbouring ridge pixels whose line directions agree (connected
components of that graph by vectorised hooking and pointer jumping, :func:`_components` — plain
connected components of the pixel mask would fuse curves where they cross), finds fragment ends (points whose linked neighbours
lie on one side along the tangent), and merges fragments whose ends are close and
tangent-continuous (union–find over the few joins).
:func:`assign_to_predictions` instead assigns each ridge point to the nearest of K predicted
curves (polylines projected from the expected pose), exactly, through a k-d tree of segment
midpoints (``scipy.spatial.cKDTree``); points farther than the gate are outliers.

Ellipses: :mod:`mauv.perception.ellipse` (re-exported here).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from scipy.spatial import cKDTree

from mauv.perception.ellipse import (
    FIT_METHODS,
    RELIABLE_ARC_DEG,
    Ellipse,
    EllipseFit,
    EllipseFitError,
    arc_coverage_deg,
    ellipse_foot_points,
    fit_conic,
    fit_ellipse,
    normalize_points,
)

__all__ = [
    "FIT_METHODS",
    "RELIABLE_ARC_DEG",
    "CurveAssignment",
    "Ellipse",
    "EllipseFit",
    "EllipseFitError",
    "RidgePoints",
    "arc_coverage_deg",
    "assign_to_predictions",
    "ellipse_foot_points",
    "extract_ridges",
    "fit_conic",
    "fit_ellipse",
    "group_curves",
    "normalize_points",
]

#: Default multiple of the second-derivative noise for the automatic ridge-strength threshold.
#: On white noise −λ_min exceeds 4.2 σ at 10⁻⁴ of the pixels and 5 σ almost never (measured
#: for σ_px = 0.8…4), so 5 σ keeps false line points out of noise-only frames.
DEFAULT_K_SIGMA = 5.0

#: Pre-selection: only pixels with ``tr H < −_PRESELECT × threshold`` are examined. At a line
#: point ``λ_max ≈ 0`` so ``tr H ≈ λ_min``; the margin admits a noise ``λ_max`` up to 0.3 threshold.
_PRESELECT = 0.7

_MAD_TO_SIGMA = 1.482602218505602  # 1/Φ⁻¹(3/4)


@dataclass(frozen=True)
class RidgePoints:
    """Sub-pixel line points of one image (Steger 1998).

    - ``uv`` (N, 2): line centres (u, v) in px;
    - ``normal`` (N, 2): unit direction across the line (sign arbitrary); the tangent is
      ``(−n_y, n_x)``;
    - ``strength`` (N,): ``−λ``, the second directional derivative across the line of the smoothed
      image (intensity units/px²);
    - ``width`` (N,): the line profile's Gaussian σ (px) with the smoothing removed,
      ``√(s² − σ²)``, from the peak height above the image's background and the second derivative
      (assumes a Gaussian profile on a flat background; NaN where that gives nothing sensible);
    - ``sigma`` (N,): predicted 1-σ error (px) of each centre across the line, propagated from
      the image noise through ``t = −(n·g)/λ`` (0 for a noise-free image) — a per-point weight
      for the pose step and a basis for fit thresholds (plus Steger's deterministic ≲ 1/(8 s²));
    - ``pixel`` (N, 2) int: the pixel (u, v) each point belongs to;
    - ``shape`` (H, W), ``sigma_px`` (smoothing), ``threshold`` (strength threshold used),
      ``noise`` (robust σ of the second-derivative response ``L_uu``, intensity/px²),
      ``background`` (median of the smoothed image).
    """

    uv: np.ndarray
    normal: np.ndarray
    strength: np.ndarray
    width: np.ndarray
    sigma: np.ndarray
    pixel: np.ndarray
    shape: tuple[int, int]
    sigma_px: float
    threshold: float
    noise: float
    background: float

    def __len__(self) -> int:
        return int(self.uv.shape[0])

    @property
    def tangent(self) -> np.ndarray:
        """Unit tangent along the line, ``(−n_y, n_x)``."""
        return np.stack([-self.normal[:, 1], self.normal[:, 0]], axis=1)

    def subset(self, index) -> RidgePoints:
        """The points selected by ``index`` (indices or a boolean mask)."""
        return RidgePoints(
            self.uv[index],
            self.normal[index],
            self.strength[index],
            self.width[index],
            self.sigma[index],
            self.pixel[index],
            self.shape,
            self.sigma_px,
            self.threshold,
            self.noise,
            self.background,
        )


def _median(x: np.ndarray, guess: float | None = None) -> float:
    """Median (upper median for an even count: one partition, no averaging).

    ``guess``: a likely value (a dark frame's constant background): it is the median exactly
    when fewer than k + 1 values lie below it and at least k + 1 at or below it (k = n // 2),
    two counts instead of the partition."""
    k = x.size // 2
    if guess is not None:
        below = np.count_nonzero(x < guess)
        if below <= k < below + np.count_nonzero(x == guess):
            return float(guess)
    return float(np.partition(x, k)[k])


def _stencil_offsets(W: int) -> np.ndarray:
    """Flat-index offsets of the 3×3 stencil: centre, right, left, down, up, the four diagonals."""
    return np.array([0, 1, -1, W, -W, W + 1, W - 1, -W + 1, -W - 1], dtype=np.int64)


class _Workspace(threading.local):
    """Per-thread full-image buffers of :func:`extract_ridges` (smoothed image, Laplacian,
    candidate mask), reused frame to frame: a fresh 1.2 MB output per pass costs its page faults
    and cache misses on every frame (measured on 640×480 with cold caches: Gaussian 0.67 → 0.35 ms,
    Laplacian 0.53 → 0.35 ms). Nothing of them outlives a call (the results are fresh arrays)."""

    shape: tuple[int, int] | None = None

    def get(self, H: int, W: int) -> _Workspace:
        if self.shape != (H, W):
            self.L = np.empty((H, W), np.float32)
            self.lap = np.empty((H, W), np.float32)
            self.cand = np.empty((H, W), bool)
            self.shape = (H, W)
        return self


_WORKSPACE = _Workspace()


def _workspace(H: int, W: int) -> _Workspace:
    return _WORKSPACE.get(H, W)


@lru_cache(maxsize=32)
def _gaussian_kernel(ksize: int, sigma: float) -> np.ndarray:
    """The float32 Gaussian smoothing kernel (ksize, 1), ``cv2.getGaussianKernel``."""
    g = cv2.getGaussianKernel(ksize, sigma, cv2.CV_32F)
    g.flags.writeable = False
    return g


@lru_cache(maxsize=32)
def _noise_gain(ksize: int, sigma: float) -> float:
    """``‖k_g‖/‖k_h‖``: localisation σ_t per unit L_uu noise per unit strength (see extract_ridges)."""
    g64 = cv2.getGaussianKernel(ksize, sigma, cv2.CV_64F).ravel()
    z = np.zeros(1)
    k_g = 0.5 * (np.r_[g64, z, z] - np.r_[z, z, g64])
    k_h = np.r_[z, z, g64] - 2.0 * np.r_[z, g64, z] + np.r_[g64, z, z]
    return math.sqrt(float(k_g @ k_g)) / math.sqrt(float(k_h @ k_h))


def _check_image(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 2 or img.shape[0] < 3 or img.shape[1] < 3:
        raise ValueError(f"image: got an array of shape {img.shape}: a 2-D (H, W) image, H, W ≥ 3")
    if img.dtype == bool or not (np.issubdtype(img.dtype, np.integer) or np.issubdtype(img.dtype, np.floating)):
        raise ValueError(f"image: got dtype {img.dtype}: uint8, uint16 or float")
    if np.issubdtype(img.dtype, np.floating) and not np.all(np.isfinite(img)):
        raise ValueError("image: got non-finite pixel values: finite intensities")
    return img


def extract_ridges(
    image,
    sigma_px: float,
    threshold: float | None = None,
    mask=None,
    *,
    k_sigma: float = DEFAULT_K_SIGMA,
) -> RidgePoints:
    """Sub-pixel centres of bright lines (Steger 1998; see the module docstring).

    Parameters
    ----------
    image: (H, W) uint8/uint16/float intensities.
    sigma_px: Gaussian smoothing σ (px), matched to the line half-width (σ ≥ w/√3 for a bar of
        half-width w); between 0.5 and min(H, W)/8.
    threshold: minimum ridge strength ``−λ`` (intensity/px² of the smoothed image). None:
        ``k_sigma`` × the robust noise of the second-derivative response (never below 10⁻³ of the smoothed
        image's range/σ², so a noise-free image still has a threshold).
    mask: optional (H, W) bool/uint8; only pixels where it is true are examined.
    k_sigma: multiple of the noise for the automatic threshold (> 0).
    """
    img = _check_image(image)
    H, W = img.shape
    sigma = float(sigma_px)
    if not (math.isfinite(sigma) and 0.5 <= sigma <= min(H, W) / 8.0):
        raise ValueError(
            f"extract_ridges: sigma_px: got {sigma_px!r}: between 0.5 and min(H, W)/8 = {min(H, W) / 8.0:g}"
        )
    if threshold is not None and not (math.isfinite(float(threshold)) and float(threshold) >= 0.0):
        raise ValueError(f"extract_ridges: threshold: got {threshold!r}: finite, ≥ 0, or None")
    if not (math.isfinite(float(k_sigma)) and float(k_sigma) > 0):
        raise ValueError(f"extract_ridges: k_sigma: got {k_sigma!r}: finite and > 0")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != img.shape:
            raise ValueError(f"extract_ridges: mask: got shape {mask.shape}: the image's shape {img.shape}")
        mask = mask.astype(bool, copy=False)

    src = img if img.dtype in (np.uint8, np.uint16, np.float32) else img.astype(np.float32)
    ksize = 2 * math.ceil(3.0 * sigma) + 1  # ±3σ (OpenCV's own choice for 8-bit images)
    g = _gaussian_kernel(ksize, sigma)
    work = _workspace(H, W)
    L = cv2.sepFilter2D(src, cv2.CV_32F, g, g, dst=work.L, borderType=cv2.BORDER_REFLECT)

    # robust noise of the second-derivative response (L_uu and L_vv pooled) and the background
    # level, on a sparse grid of pixels
    step = 8 if min(H, W) >= 160 else 2
    core = (slice(2, H - 2, step), slice(2, W - 2, step))
    Lc = L[core]
    huu = L[2 : H - 2 : step, 3 : W - 1 : step][: Lc.shape[0], : Lc.shape[1]]
    huu = huu + L[2 : H - 2 : step, 1 : W - 3 : step][: Lc.shape[0], : Lc.shape[1]] - 2.0 * Lc
    hvv = L[3 : H - 1 : step, 2 : W - 2 : step][: Lc.shape[0], : Lc.shape[1]]
    hvv = hvv + L[1 : H - 3 : step, 2 : W - 2 : step][: Lc.shape[0], : Lc.shape[1]] - 2.0 * Lc
    if mask is not None:
        sub_mask = mask[core]
        huu, hvv, Lc = huu[sub_mask], hvv[sub_mask], Lc[sub_mask]
    resp = np.concatenate([huu.ravel(), hvv.ravel()])
    if resp.size < 16:
        raise ValueError("extract_ridges: mask: selects too few pixels to estimate the noise (< 8)")
    lo, hi, _, _ = cv2.minMaxLoc(L)
    med = _median(resp, 0.0)
    resp -= med
    noise = _MAD_TO_SIGMA * _median(np.abs(resp, out=resp), 0.0)
    background = _median(Lc.ravel(), lo)
    if threshold is None:
        thr = max(float(k_sigma) * noise, 1e-3 * (hi - lo) / (sigma * sigma), 1e-12)
    else:
        thr = float(threshold)

    lap = cv2.Laplacian(L, cv2.CV_32F, dst=work.lap, ksize=1)  # [[0,1,0],[1,−4,1],[0,1,0]] = tr H below
    cand = np.less(lap, -_PRESELECT * thr, out=work.cand)
    cand[0, :] = cand[-1, :] = False
    cand[:, 0] = cand[:, -1] = False
    if mask is not None:
        cand &= mask
    idx = np.flatnonzero(cand)
    Lf = L.ravel()

    # stage 1 (float32, every candidate): Hessian by central differences, its smallest
    # eigenvalue, keep the strong ones
    nb = Lf[idx[None, :] + _stencil_offsets(W)[:, None]]  # (9, N): c, r, l, d, u, dr, dl, ur, ul
    c = nb[0]
    hxx = nb[1] + nb[2] - 2.0 * c
    hyy = nb[3] + nb[4] - 2.0 * c
    hxy = 0.25 * ((nb[5] - nb[6]) - (nb[7] - nb[8]))
    dh = 0.5 * (hxx - hyy)
    rad = np.sqrt(dh * dh + hxy * hxy)
    lam = 0.5 * (hxx + hyy) - rad  # most negative eigenvalue; |λ_min| ≥ |λ_max| since tr H < 0 here
    # an isotropic blob (λ_max ≈ λ_min) has no line direction
    strong = np.flatnonzero((lam < -thr) & (rad >= -0.1 * lam))
    idx = idx[strong]
    c = c[strong].astype(np.float64)
    gx = 0.5 * (nb[1, strong] - nb[2, strong]).astype(np.float64)
    gy = 0.5 * (nb[3, strong] - nb[4, strong]).astype(np.float64)
    hxx, hyy, lam = hxx[strong].astype(np.float64), hyy[strong].astype(np.float64), lam[strong].astype(np.float64)
    hxy = hxy[strong].astype(np.float64)

    # stage 2 (float64, the strong ones): direction n (eigenvector of λ: the better conditioned of
    # (hxy, λ − hxx) and (λ − hyy, hxy)), sub-pixel offset t along n
    v1x, v1y = hxy, lam - hxx
    v2x, v2y = lam - hyy, hxy
    use1 = v1x * v1x + v1y * v1y >= v2x * v2x + v2y * v2y
    nx = np.where(use1, v1x, v2x)
    ny = np.where(use1, v1y, v2y)
    nn = np.sqrt(nx * nx + ny * ny)
    ok = nn > 0
    nn = np.where(ok, nn, 1.0)
    nx, ny = nx / nn, ny / nn
    gn = nx * gx + ny * gy
    t = -gn / lam
    accept = ok & (np.abs(t * nx) <= 0.5) & (np.abs(t * ny) <= 0.5) & (np.abs(t) <= 0.5)
    sel = np.flatnonzero(accept)
    idx, nx, ny, t, lam, gn, c = idx[sel], nx[sel], ny[sel], t[sel], lam[sel], gn[sel], c[sel]
    strength = -lam
    peak = c - 0.5 * gn * gn / lam  # L at the centre from the Taylor model

    # non-maximum suppression of the strength along the (8-neighbour rounded) normal
    if idx.size:
        cut = math.sin(math.pi / 8.0)
        du = (nx > cut).astype(np.int64) - (nx < -cut)
        dv = (ny > cut).astype(np.int64) - (ny < -cut)
        off = dv * W + du

        def strength_at(j):  # strength of the accepted pixel j (idx is sorted), 0 if none
            pos = np.minimum(np.searchsorted(idx, j), idx.size - 1)
            return np.where(idx[pos] == j, strength[pos], 0.0)

        keep = (strength >= strength_at(idx + off)) & (strength > strength_at(idx - off))
        sel = np.flatnonzero(keep)
        idx, nx, ny, t, strength, peak = idx[sel], nx[sel], ny[sel], t[sel], strength[sel], peak[sel]

    # predicted localisation noise: t = −(n·g)/λ and n·g is a linear filter of the image, so
    # σ_t = σ_pixel ‖k_g‖/|λ| with k_g = ½(G(x−1) − G(x+1)) ⊗ G(y) (the same for any direction
    # n); the pixel noise follows from the measured L_uu noise, σ_pixel = noise/‖k_h‖ with
    # k_h = (G(x+1) − 2G(x) + G(x−1)) ⊗ G(y)
    loc_sigma = (noise * _noise_gain(ksize, sigma)) / strength

    v_pix, u_pix = np.divmod(idx, W)
    uv = np.stack([u_pix + t * nx, v_pix + t * ny], axis=1)
    normal = np.stack([nx, ny], axis=1)
    # width: a Gaussian profile of std s, height A above the background, sampled by the
    # [1, −2, 1] stencil at its centre gives −λ = 2A(1 − exp(−1/(2s²)))
    amp = peak - background
    rho = strength / np.where(amp > 0, amp, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        s2 = -0.5 / np.log1p(-0.5 * rho)
        width = np.sqrt(np.maximum(s2 - sigma * sigma, 0.0))
    width = np.where((rho > 0) & (rho < 2.0), width, np.nan)
    return RidgePoints(
        uv=uv,
        normal=normal,
        strength=strength,
        width=width,
        sigma=loc_sigma,
        pixel=np.stack([u_pix, v_pix], axis=1).astype(np.int32),
        shape=(H, W),
        sigma_px=sigma,
        threshold=thr,
        noise=noise,
        background=background,
    )


# --------------------------------------------------------------------------------------------
# Curves
# --------------------------------------------------------------------------------------------


_HALF_NEIGHBOURS = [(1, 0), (1, 1), (0, 1), (-1, 1)]  # each 8-neighbour pair once
_HALF_OFFSET_U = np.array([du for du, _ in _HALF_NEIGHBOURS], dtype=np.int64)
_HALF_OFFSET_V = np.array([dv for _, dv in _HALF_NEIGHBOURS], dtype=np.int64)


def group_curves(
    ridges: RidgePoints,
    min_points: int = 20,
    max_gap_px: float = 8.0,
    *,
    max_angle_deg: float = 30.0,
    link_angle_deg: float = 45.0,
    min_fragment: int = 3,
) -> list[np.ndarray]:
    """Link ridge points into curves; returns index arrays into ``ridges``, largest first.

    1. Fragments: ridge pixels that are 8-neighbours AND whose line directions agree within
       ``link_angle_deg`` are linked (connected components of that graph): crossing curves are
       not fused at the crossing, unlike plain connected components of the pixel mask.
       Fragments of fewer than ``min_fragment`` points are dropped (noise).
    2. Ends: a point whose linked neighbours all lie on one side along its tangent (projection
       > ½ px); its outward direction points away from them.
    3. Two ends of different fragments are joined when they are at most ``max_gap_px`` apart,
       their outward directions are anti-parallel within ``max_angle_deg`` and (for gaps over
       1.5 px) each looks at the other within ``max_angle_deg``; joined fragments form a curve.
    4. Curves with fewer than ``min_points`` points are dropped.
    """
    if not isinstance(ridges, RidgePoints):
        raise ValueError(f"group_curves: ridges: got {type(ridges).__name__}: a RidgePoints")
    if int(min_points) < 1:
        raise ValueError(f"group_curves: min_points: got {min_points!r}: ≥ 1")
    if not (math.isfinite(float(max_gap_px)) and float(max_gap_px) >= 0):
        raise ValueError(f"group_curves: max_gap_px: got {max_gap_px!r}: finite, ≥ 0")
    for name, val in (("max_angle_deg", max_angle_deg), ("link_angle_deg", link_angle_deg)):
        if not (0.0 < float(val) <= 90.0):
            raise ValueError(f"group_curves: {name}: got {val!r}: in (0, 90]")
    n = len(ridges)
    if n == 0:
        return []
    H, W = ridges.shape
    u, v = ridges.pixel[:, 0], ridges.pixel[:, 1]
    nx, ny = ridges.normal[:, 0], ridges.normal[:, 1]
    tx, ty = -ny, nx
    # point index of each ridge pixel through a sorted flat index (padded by 1 px each side)
    flat = (v.astype(np.int64) + 1) * (W + 2) + (u + 1)
    order = np.argsort(flat, kind="stable")
    flat_sorted = flat[order]
    cos_link = math.cos(math.radians(float(link_angle_deg)))
    # all four half-neighbourhood directions at once (direction-major edge order)
    target = (flat[None, :] + _HALF_OFFSET_V[:, None] * (W + 2) + _HALF_OFFSET_U[:, None]).ravel()
    pos = np.minimum(np.searchsorted(flat_sorted, target), n - 1)
    hit = np.flatnonzero(flat_sorted[pos] == target)
    d, ei = np.divmod(hit, n)
    ej = order[pos[hit]]
    ok = np.abs(nx[ei] * nx[ej] + ny[ei] * ny[ej]) >= cos_link
    d, ei, ej = d[ok], ei[ok], ej[ok]
    du, dv = _HALF_OFFSET_U[d], _HALF_OFFSET_V[d]
    epi = du * tx[ei] + dv * ty[ei]  # where j lies along i's tangent
    epj = -(du * tx[ej] + dv * ty[ej])  # where i lies along j's tangent
    # fragments: connected components of the link graph (:func:`_components`)
    frag = _components(n, ei, ej)
    counts = np.bincount(frag)
    kept = np.flatnonzero(counts[frag] >= max(int(min_fragment), 1))
    if kept.size == 0:
        return []

    # fragment ends: linked neighbours on one side only
    has_pos = (np.bincount(ei[epi > 0.5], minlength=n) + np.bincount(ej[epj > 0.5], minlength=n)) > 0
    has_neg = (np.bincount(ei[epi < -0.5], minlength=n) + np.bincount(ej[epj < -0.5], minlength=n)) > 0
    is_end = np.zeros(n, dtype=bool)
    is_end[kept] = has_pos[kept] ^ has_neg[kept]
    ends = np.flatnonzero(is_end)
    out_sign = np.where(has_pos[ends], -1.0, 1.0)
    out = np.stack([tx[ends] * out_sign, ty[ends] * out_sign], axis=1)
    efrag = frag[ends]

    labels_f = np.unique(frag[kept])
    remap = np.full(counts.size, -1, dtype=np.int64)
    remap[labels_f] = np.arange(labels_f.size)
    nf = labels_f.size
    rows = cols = np.zeros(0, dtype=np.int64)
    if ends.size >= 2 and max_gap_px > 0:
        cos_max = math.cos(math.radians(float(max_angle_deg)))
        P = ridges.uv[ends]
        pairs = cKDTree(P).query_pairs(float(max_gap_px), output_type="ndarray")
        if pairs.size:
            i, j = pairs[:, 0], pairs[:, 1]
            diff = efrag[i] != efrag[j]
            i, j = i[diff], j[diff]
            gap = P[j] - P[i]
            dist = np.hypot(gap[:, 0], gap[:, 1])
            gdir = gap / np.maximum(dist, 1e-12)[:, None]
            anti = -(out[i] * out[j]).sum(axis=1) >= cos_max
            facing = ((out[i] * gdir).sum(axis=1) >= cos_max) & ((-out[j] * gdir).sum(axis=1) >= cos_max)
            join = anti & ((dist <= 1.5) | facing)
            rows, cols = remap[efrag[i[join]]], remap[efrag[j[join]]]
    comp = _union_find(nf, rows, cols) if rows.size else np.arange(nf)
    curve_of_point = comp[remap[frag[kept]]]
    order = np.argsort(curve_of_point, kind="stable")
    sizes = np.bincount(curve_of_point, minlength=int(comp.max()) + 1)
    groups = np.split(kept[order], np.cumsum(sizes)[:-1])
    groups = [g for g in groups if g.size >= int(min_points)]
    groups.sort(key=lambda g: -g.size)
    return groups


def _components(n: int, ei: np.ndarray, ej: np.ndarray) -> np.ndarray:
    """Connected components of the undirected graph on n nodes with edges ei–ej: each node's
    label is the smallest node index of its component (so labels order components as a scan of
    the nodes meets them).

    Vectorised hooking and pointer jumping (Shiloach & Vishkin, J. Algorithms 3, 1982): every
    edge between two trees hooks the larger root under the smaller (the smallest offer wins),
    then every node jumps to its root; the roots left after a round are local minima of the
    contracted graph, so each round at least halves their number (≤ log₂ n rounds; 2 on a
    structured-light frame). Whole-array NumPy steps, against ``scipy.sparse.csgraph``'s
    per-call graph validation and conversions (measured on a fresh 640×480 frame after the
    renderer: 0.13 ms against 0.46 ms)."""
    lab = np.arange(n)
    while True:
        a, b = lab[ei], lab[ej]
        if np.array_equal(a, b):
            return lab
        np.minimum.at(lab, np.maximum(a, b), np.minimum(a, b))
        while True:
            up = lab[lab]
            if np.array_equal(up, lab):
                break
            lab = up


def _union_find(n: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Component label (0…k−1) of each of n nodes joined by the (few) edges rows–cols."""
    parent = list(range(n))

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in zip(rows.tolist(), cols.tolist()):
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([root(a) for a in range(n)], dtype=np.int64)
    return np.unique(roots, return_inverse=True)[1]


@dataclass(frozen=True)
class CurveAssignment:
    """Ridge points assigned to K predicted curves.

    ``labels`` (N,): index of the curve (0…K−1) or −1 (outlier: none within the gate);
    ``distance`` (N,): distance (px) to the nearest predicted curve within the gate, ``inf``
    where there is none; ``groups``: K index arrays, the points of each curve.
    """

    labels: np.ndarray
    distance: np.ndarray
    groups: list[np.ndarray]


_K_NEAREST = 8


def _point_segment_distance(p, a, b):
    ab = b - a
    ap = p - a
    den = np.maximum((ab * ab).sum(axis=1), 1e-300)
    s = np.clip((ap * ab).sum(axis=1) / den, 0.0, 1.0)
    diff = ap - s[:, None] * ab
    return np.hypot(diff[:, 0], diff[:, 1])


def assign_to_predictions(
    ridges,
    predicted_curves: Sequence,
    max_distance_px: float,
    *,
    closed: bool | Sequence[bool] = False,
    max_angle_deg: float | None = None,
) -> CurveAssignment:
    """Assign each ridge point to the nearest of K predicted curves (polylines in px).

    The distance is the exact point-to-polyline distance: the polylines' segments are cut into
    pieces at most ``max_distance_px/2`` long whose midpoints go into a k-d tree; every piece
    that can be within the gate has its midpoint within ``1.031 max_distance_px`` of the point,
    and all of those are measured exactly (the nearest k ≥ 8 from the tree, k sized for one
    curve crossing that disc; where all k are that close, every midpoint in the disc). Points
    with no curve within ``max_distance_px`` are outliers (−1).

    Parameters
    ----------
    ridges: a :class:`RidgePoints`, or an (N, 2) array of points (u, v).
    predicted_curves: K polylines, each (M_k, 2) with M_k ≥ 2 (a single point: M_k = 1 allowed).
    max_distance_px: gate (px, > 0).
    closed: whether each polyline closes on itself (one bool for all, or one per curve).
    max_angle_deg: if given (needs RidgePoints), a point is assigned only where its line
        direction is within this angle of the predicted curve's.
    """
    if isinstance(ridges, RidgePoints):
        P, normals = ridges.uv, ridges.normal
    else:
        P = np.asarray(ridges, dtype=float)
        normals = None
        if P.ndim != 2 or P.shape[1] != 2 or not np.all(np.isfinite(P)):
            raise ValueError(
                f"assign_to_predictions: ridges: got shape {P.shape}: RidgePoints or finite (N, 2) points"
            )
    gate = float(max_distance_px)
    if not (math.isfinite(gate) and gate > 0):
        raise ValueError(f"assign_to_predictions: max_distance_px: got {max_distance_px!r}: finite, > 0")
    if max_angle_deg is not None:
        if normals is None:
            raise ValueError("assign_to_predictions: max_angle_deg: needs RidgePoints (line directions)")
        if not (0.0 < float(max_angle_deg) <= 90.0):
            raise ValueError(f"assign_to_predictions: max_angle_deg: got {max_angle_deg!r}: in (0, 90]")
    curves = list(predicted_curves)
    K = len(curves)
    closed_list = [bool(closed)] * K if isinstance(closed, (bool, np.bool_)) else [bool(c) for c in closed]
    if len(closed_list) != K:
        raise ValueError(f"assign_to_predictions: closed: got {len(closed_list)} values: one per curve ({K})")
    seg_a, seg_b, seg_curve = [], [], []
    for k, (curve, cl) in enumerate(zip(curves, closed_list)):
        C = np.asarray(curve, dtype=float)
        if C.ndim != 2 or C.shape[1] != 2 or len(C) < 1 or not np.all(np.isfinite(C)):
            raise ValueError(
                f"assign_to_predictions: predicted_curves[{k}]: got shape {C.shape}: finite (M, 2), M ≥ 1"
            )
        if len(C) == 1:
            A, B = C, C
        else:
            if cl:
                C = np.vstack([C, C[:1]])
            A, B = C[:-1], C[1:]
        # cut long segments so that every piece is at most gate/2 long
        length = np.hypot(*(B - A).T)
        pieces = np.maximum(np.ceil(2.0 * length / gate).astype(int), 1)
        rep = np.repeat(np.arange(len(A)), pieces)
        start = np.arange(rep.size) - (np.cumsum(pieces) - pieces)[rep]  # piece number in its segment
        f0 = (start / pieces[rep])[:, None]
        f1 = ((start + 1) / pieces[rep])[:, None]
        seg_a.append(A[rep] + f0 * (B[rep] - A[rep]))
        seg_b.append(A[rep] + f1 * (B[rep] - A[rep]))
        seg_curve.append(np.full(rep.size, k))
    n = len(P)
    labels = np.full(n, -1, dtype=np.int64)
    dist = np.full(n, np.inf)
    if K and n:
        SA, SB, SC = np.vstack(seg_a), np.vstack(seg_b), np.concatenate(seg_curve)
        n_seg = len(SA)
        mid_tree = cKDTree(0.5 * (SA + SB))
        # a piece (≤ gate/2 long) within the gate has its midpoint within gate·√(1 + 1/16)
        bound = gate * math.sqrt(1.0 + 1.0 / 16.0) * (1.0 + 1e-9)
        # enough neighbours for one curve crossing the disc of that radius (densely sampled
        # polylines have short pieces), so that the all-in-the-disc fallback stays rare
        piece = float(np.median(np.hypot(*(SB - SA).T)))
        kq = min(n_seg, int(np.clip(math.ceil(2.1 * bound / max(piece, 1e-12)) + 2, _K_NEAREST, 64)))
        dq, jq = mid_tree.query(P, k=kq, distance_upper_bound=bound)
        dq, jq = dq.reshape(n, kq), jq.reshape(n, kq)
        sin_max = None if max_angle_deg is None else math.sin(math.radians(float(max_angle_deg)))

        def measure(i, j):
            """Exact distances of points i to pieces j, inf where outside the gates."""
            d = _point_segment_distance(P[i], SA[j], SB[j])
            ok = d <= gate
            if sin_max is not None:
                seg = SB[j] - SA[j]
                sl = np.maximum(np.hypot(seg[:, 0], seg[:, 1]), 1e-300)
                # the line's normal must be perpendicular to the predicted curve within the angle
                along = np.abs((normals[i] * seg).sum(axis=1)) / sl
                ok &= (along <= sin_max) | (sl <= 1e-12)
            return np.where(ok, d, np.inf)

        ii, kk = np.nonzero(np.isfinite(dq))
        Dm = np.full((n, kq), np.inf)
        if ii.size:
            Dm[ii, kk] = measure(ii, jq[ii, kk])
        best = np.argmin(Dm, axis=1)
        rows = np.arange(n)
        dist = Dm[rows, best]
        hit = np.isfinite(dist)
        labels[hit] = SC[jq[rows[hit], best[hit]]]
        # where all kq nearest midpoints are inside the bound there may be more: take them all
        crowded = np.flatnonzero(np.isfinite(dq[:, -1])) if kq < n_seg else np.zeros(0, np.int64)
        if crowded.size:
            extra = cKDTree(P[crowded]).sparse_distance_matrix(mid_tree, bound, output_type="ndarray")
            i, j = crowded[extra["i"]], extra["j"].astype(np.int64)
            d = measure(i, j)
            order = np.lexsort((d, i))  # by point, nearest first
            i, j, d = i[order], j[order], d[order]
            first = np.r_[True, i[1:] != i[:-1]]
            i, j, d = i[first], j[first], d[first]
            labels[i] = np.where(np.isfinite(d), SC[j], -1)
            dist[i] = d
    groups = [np.flatnonzero(labels == k) for k in range(K)]
    return CurveAssignment(labels=labels, distance=dist, groups=groups)
