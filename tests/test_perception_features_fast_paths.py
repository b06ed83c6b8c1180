"""Fast paths of the ridge detector must not change its answers.

Oracles: ``np.sort`` for the median with a guessed value; for the reused per-thread buffers, the
same detector run on a fresh thread (fresh buffers) and on interleaved images of other shapes;
for the candidate pre-selection and the link graph's components, a brute-force evaluation of
Steger's acceptance test at every interior pixel, and plain-Python connected components (BFS) of
the 8-neighbour direction-gated link graph and of random graphs.
"""

from __future__ import annotations

import math
import threading
from collections import deque

import cv2
import numpy as np
import pytest

from mauv.perception import features as F


@pytest.mark.parametrize("seed", range(6))
def test_median_with_guess_equals_sorted_median(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400))
    # many exact ties at 0 (a dark frame's background), sometimes fewer than half
    x = np.where(rng.uniform(size=n) < rng.uniform(0.2, 0.95), 0.0, rng.normal(size=n)).astype(np.float32)
    truth = float(np.sort(x)[n // 2])
    for guess in (None, 0.0, float(x[0]), 1e9, -1e9):
        assert F._median(x.copy(), guess) == truth


def _rings_frame(noise_sigma=0.0, seed=0, shape=(240, 320)):
    """Two bright rings (Gaussian profile, σ 1.2 px) on a black or noisy background, uint8."""
    H, W = shape
    vv, uu = np.mgrid[0:H, 0:W].astype(float)
    img = np.zeros(shape)
    for (cu, cv, r) in ((0.5 * W + 3.3, 0.5 * H - 2.1, 0.3 * H), (0.5 * W - 7.9, 0.5 * H + 4.4, 0.42 * H)):
        d = np.hypot(uu - cu, vv - cv) - r
        img += 140.0 * np.exp(-0.5 * (d / 1.2) ** 2)
    img += np.random.default_rng(seed).normal(0.0, noise_sigma, shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _same(a: F.RidgePoints, b: F.RidgePoints):
    assert len(a) == len(b)
    for f in ("uv", "normal", "strength", "sigma", "pixel"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    np.testing.assert_array_equal(a.width, b.width)
    assert (a.threshold, a.noise, a.background) == (b.threshold, b.noise, b.background)


def test_reused_buffers_change_nothing():
    dark, noisy = _rings_frame(), _rings_frame(noise_sigma=4.0, seed=1)
    small = _rings_frame(shape=(120, 160))
    first = F.extract_ridges(dark, 1.0), F.extract_ridges(noisy, 1.0)
    F.extract_ridges(small, 1.0)  # another shape: new buffers
    F.extract_ridges(noisy, 1.5, mask=np.ones(noisy.shape, bool))
    again = F.extract_ridges(dark, 1.0), F.extract_ridges(noisy, 1.0)
    out = {}

    def run():  # a fresh thread has its own, fresh buffers
        out["t"] = F.extract_ridges(dark, 1.0), F.extract_ridges(noisy, 1.0)

    th = threading.Thread(target=run)
    th.start()
    th.join()
    for a, b, c in zip(first, again, out["t"]):
        assert len(a) > 500
        _same(a, b)
        _same(a, c)


@pytest.mark.parametrize("noise", [0.0, 4.0])
def test_candidates_equal_brute_force_steger_test(noise):
    """Every accepted pixel passes Steger's test evaluated at EVERY interior pixel (no
    pre-selection), and every pixel that passes it is found unless the pre-selection or the
    non-maximum suppression explains why not."""
    img = _rings_frame(noise_sigma=noise, seed=2)
    r = F.extract_ridges(img, 1.0)
    g = cv2.getGaussianKernel(7, 1.0, cv2.CV_32F)
    L = cv2.sepFilter2D(img, cv2.CV_32F, g, g, borderType=cv2.BORDER_REFLECT).astype(np.float64)
    c = L[1:-1, 1:-1]
    hxx = L[1:-1, 2:] + L[1:-1, :-2] - 2 * c
    hyy = L[2:, 1:-1] + L[:-2, 1:-1] - 2 * c
    hxy = 0.25 * ((L[2:, 2:] - L[2:, :-2]) - (L[:-2, 2:] - L[:-2, :-2]))
    gx, gy = 0.5 * (L[1:-1, 2:] - L[1:-1, :-2]), 0.5 * (L[2:, 1:-1] - L[:-2, 1:-1])
    rad = np.hypot(0.5 * (hxx - hyy), hxy)
    lam = 0.5 * (hxx + hyy) - rad
    ang = 0.5 * np.arctan2(2 * hxy, hxx - hyy) + 0.5 * math.pi  # eigenvector of the smaller eigenvalue
    nx, ny = np.cos(ang), np.sin(ang)
    t = -(nx * gx + ny * gy) / np.where(lam < 0, lam, -1.0)
    thr = r.threshold
    # margins keep float32-vs-float64 rounding out of the comparison
    sure = (lam < -1.01 * thr) & (rad >= -0.11 * lam) & (np.abs(t) <= 0.49)
    found = np.zeros_like(sure)
    found[r.pixel[:, 1] - 1, r.pixel[:, 0] - 1] = True
    maybe = (lam < -0.99 * thr) & (rad >= -0.09 * lam) & (np.abs(t) <= 0.51)
    assert found.sum() > 500
    assert np.all(maybe[found])  # nothing outside the test
    # every sure pixel that was not found is outside the documented pre-selection (tr H) or was
    # suppressed by a found 8-neighbour at least as strong
    S = np.zeros((L.shape[0] + 2, L.shape[1] + 2))
    S[r.pixel[:, 1], r.pixel[:, 0]] = r.strength
    near = np.max([S[1 + dv : S.shape[0] - 3 + dv, 1 + du : S.shape[1] - 3 + du]
                   for du in (-1, 0, 1) for dv in (-1, 0, 1) if du or dv], axis=0)
    missed = sure & ~found
    explained = (hxx + hyy >= -0.71 * thr) | (near >= -lam * (1 - 1e-4))
    assert np.all(explained[missed])


def test_fragments_equal_bfs_components():
    """group_curves' fragments (no joins: max_gap 0) equal BFS components of the link graph."""
    img = _rings_frame(noise_sigma=3.0, seed=3)
    r = F.extract_ridges(img, 1.0)
    groups = F.group_curves(r, min_points=1, max_gap_px=0.0, min_fragment=1)
    n = len(r)
    where = {(int(u), int(v)): i for i, (u, v) in enumerate(r.pixel)}
    cos_link = math.cos(math.radians(45.0))
    # the link graph by brute force: 8-neighbours whose ridge normals agree within 45°
    ei, ej = [], []
    for i, (u, v) in enumerate(r.pixel):
        for du in (-1, 0, 1):
            for dv in (-1, 0, 1):
                j = where.get((int(u) + du, int(v) + dv))
                if j is not None and j != i and abs(float(r.normal[i] @ r.normal[j])) >= cos_link:
                    ei.append(i)
                    ej.append(j)
    comp = _bfs_labels(n, np.asarray(ei, int), np.asarray(ej, int))
    truth = sorted((np.flatnonzero(comp == c) for c in np.unique(comp)), key=lambda g: (-g.size, g[0]))
    got = sorted((np.sort(g) for g in groups), key=lambda g: (-g.size, g[0]))
    assert len(got) == len(truth) > 2
    for a, b in zip(got, truth):
        np.testing.assert_array_equal(a, b)


def _bfs_labels(n, ei, ej):
    """Smallest node index of each node's component, by breadth-first search (the oracle)."""
    adj = [[] for _ in range(n)]
    for a, b in zip(ei.tolist(), ej.tolist()):
        adj[a].append(b)
        adj[b].append(a)
    lab = -np.ones(n, int)
    for s in range(n):
        if lab[s] >= 0:
            continue
        lab[s] = s
        q = deque([s])
        while q:
            for j in adj[q.popleft()]:
                if lab[j] < 0:
                    lab[j] = s
                    q.append(j)
    return lab


@pytest.mark.parametrize("case", ["random", "zigzag_path", "star", "empty"])
def test_components_equal_bfs(case):
    """Hooking + pointer jumping against BFS: random sparse graphs, a long path whose node
    numbers zig-zag (many local minima: the worst case for the hooking rounds), a star, no edges."""
    rng = np.random.default_rng(7)
    if case == "random":
        n = 3000
        ei, ej = rng.integers(0, n, 2500), rng.integers(0, n, 2500)
    elif case == "zigzag_path":
        n = 4096
        perm = np.argsort(np.sin(np.arange(n) * 1.7) + 1e-9 * np.arange(n))  # scrambled node order
        ei, ej = perm[:-1], perm[1:]
    elif case == "star":
        n = 500
        ei, ej = np.full(n - 1, 250), np.delete(np.arange(n), 250)
    else:
        n = 50
        ei = ej = np.zeros(0, np.int64)
    got = F._components(n, ei.astype(np.int64), ej.astype(np.int64))
    np.testing.assert_array_equal(got, _bfs_labels(n, ei, ej))
