"""Timing of the image-feature chain on a synthetic two-ring frame (``python -m`` runnable).

The frame stands in for the r1_pipe rig centred in its 160 mm pipe: a 640×480 Kannala–Brandt
fisheye (fx = fy = 130 px, k = [0.02, −0.005, 0.001, 0]) sees the near ring at θ ≈ 81° and the
far ring at θ ≈ 47° off its axis, i.e. at image radii r = f θ (1 + k₁θ² + k₂θ⁴ + k₃θ⁶ + k₄θ⁸)
≈ 189 px and 107 px; a small offset of the vehicle makes them slightly eccentric ellipses. The rings have
a Gaussian profile (σ = 1 px: the 0.5° ring width plus optics), 120 DN on an 8 DN background,
2 DN of noise, 8-bit. Timed (see :func:`run`): the search chain :func:`extract_ridges` +
:func:`group_curves` + one :func:`fit_ellipse` (RANSAC + refinement) per ring, and the tracking
chain with :func:`assign_to_predictions` in place of the grouping and no RANSAC; the median of
``runs`` repetitions with OpenCV on one thread. Run pinned to one core: ``taskset -c 0 python -m
mauv.perception.features_bench``.
"""

from __future__ import annotations

import json
import math
import time

import cv2
import numpy as np

from mauv.perception.ellipse import Ellipse, fit_ellipse
from mauv.perception.features import assign_to_predictions, extract_ridges, group_curves

_F_PX = 130.0
_K = (0.02, -0.005, 0.001, 0.0)


def _kb_radius(theta: float) -> float:
    """Kannala–Brandt image radius (px) of a ray θ (rad) off the optical axis."""
    t2 = theta * theta
    return _F_PX * theta * (1 + _K[0] * t2 + _K[1] * t2**2 + _K[2] * t2**3 + _K[3] * t2**4)


def synthetic_ring_frame(seed: int = 0, shape=(480, 640)) -> tuple[np.ndarray, list[Ellipse]]:
    """The two-ring 8-bit test frame and its true ring ellipses (near ring first)."""
    H, W = shape
    c = np.array([(W - 1) / 2.0, (H - 1) / 2.0])
    r_near, r_far = _kb_radius(math.radians(81.0)), _kb_radius(math.radians(47.0))
    rings = [
        Ellipse(c + [2.5, -3.5], r_near, 0.955 * r_near, 0.3),
        Ellipse(c + [1.5, -1.5], r_far, 0.955 * r_far, 0.5),
    ]
    vv, uu = np.mgrid[0:H, 0:W].astype(float)
    pix = np.stack([uu.ravel(), vv.ravel()], axis=1)
    img = np.full(H * W, 8.0)
    for e in rings:
        img += 120.0 * np.exp(-(e.distance(pix) ** 2) / 2.0)
    rng = np.random.default_rng(seed)
    img = img.reshape(H, W) + rng.normal(0.0, 2.0, (H, W))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), rings


def run(runs: int = 50, sigma_px: float = 1.2) -> dict:
    """Median (and minimum) wall times in ms of each stage and of the whole chain.

    Search chain (no prior): ridges → grouping → RANSAC + refined fit per ring (``total``).
    Tracking chain (rings predicted from the last pose, here 1 px off): ridges →
    :func:`assign_to_predictions` (4 px gate) → refined fit without RANSAC (``tracking_total``).
    """
    cv2.setNumThreads(1)
    img, rings = synthetic_ring_frame()
    t_pred = np.linspace(0.0, 2.0 * np.pi, 200, endpoint=False)
    predicted = [e.sample(t_pred) + [1.0, -0.5] for e in rings]
    stages = {k: [] for k in ("ridges", "grouping", "fits", "total", "assign", "fits_gated", "tracking_total")}
    for _ in range(runs + 3):  # 3 warm-up runs
        t0 = time.perf_counter()
        R = extract_ridges(img, sigma_px)
        t1 = time.perf_counter()
        G = group_curves(R)
        t2 = time.perf_counter()
        fits = [fit_ellipse(R.uv[g]) for g in G[:2]]
        t3 = time.perf_counter()
        A = assign_to_predictions(R, predicted, 4.0, closed=True)
        t4 = time.perf_counter()
        for g in A.groups:
            fit_ellipse(R.uv[g], ransac=False)
        t5 = time.perf_counter()
        dts = (t1 - t0, t2 - t1, t3 - t2, t3 - t0, t4 - t3, t5 - t4, (t1 - t0) + (t5 - t3))
        for key, dt in zip(stages, dts):
            stages[key].append(dt)
    fits.sort(key=lambda f: -f.a)
    err = [float(np.max(np.abs(np.r_[f.center - e.center, f.a - e.a, f.b - e.b]))) for f, e in zip(fits, rings)]
    return {
        "runs": runs,
        "points": len(R),
        "curves": [int(g.size) for g in G],
        "median_ms": {k: 1e3 * float(np.median(v[3:])) for k, v in stages.items()},
        "min_ms": {k: 1e3 * float(np.min(v[3:])) for k, v in stages.items()},
        "max_param_error_px": err,
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
