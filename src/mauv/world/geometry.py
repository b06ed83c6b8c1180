"""Pipe-network geometry: centerline primitives and the jittable wall query.

A network's free water space is described by a few **primitives** along the pipe centerlines
(``docs/world.md``):

========  ==========================================================================
kind      region (NED, m)
========  ==========================================================================
straight  round pipe: points within radius ``r`` of a segment (a cylinder)
arc       round bend: points within ``r`` of a circular arc of radius ``R`` (a torus piece)
cone      reducer: a conical frustum, radius ``r0`` at s = 0 to ``r1`` at s = L
box       rectangular channel: a box of half sides ``half_width`` × ``half_height``
========  ==========================================================================

Each primitive carries an orthonormal frame (``e1``, ``e2``, ``e3``) and an ``origin``: for the
axial kinds (straight, cone, box) the origin is the start of the axis and ``e1`` the axis
(direction of increasing arc length s); for an arc the origin is the centre of the bend circle,
``e1`` points from it to the arc start, ``e2`` is the travel direction at the start and
``e3 = e1 × e2`` the bend plane's normal, so the centerline is
``c(s) = O + R (cos(s/R) e1 + sin(s/R) e2)``, s ∈ [0, R θ].

**Clearance of one primitive** (signed distance, > 0 in water, m):

- straight: ``r − ρ`` with ρ the distance to the axis (exact cylinder SDF);
- arc: ``r − |p − c*|`` with c* = R·(x, y)/|(x, y)| when p's in-plane direction lies between the
  arc's start and end radials, else the nearer end point (the exact distance to a torus tube,
  e.g. I. Quilez, "distance functions", sdTorus/sdCappedTorus);
- cone: ``(r0 + k t − ρ)/√(1 + k²)`` with k = (r1 − r0)/L, the exact distance to the cone's
  generating line in the meridional (t, ρ) half-plane;
- box: ``−sdf_box`` with the exact box SDF ``|max(q, 0)| + min(max_i q_i, 0)``,
  q = (|y| − w/2, |z| − h/2[, axial excess at flat ends]).

**End caps** decide what a primitive says beyond its ends (s < 0 or s > L):

- ``round``: the value of the sphere of radius r at the end point (capsule). Used at open ends
  (the pipe is closed by a hemispherical dome of radius r there), bends and junctions (a sphere
  centred on a neighbour's centerline of radius ≤ the neighbour's lies inside it, so the union is
  the exact swept tube / the exact tee of two cylinders);
- ``open``: ``min(value, −overshoot)``: the primitive ends at its end plane without a wall there
  and leaves the space beyond to its neighbour (reducers, collinear joints, rectangular junctions);
- ``flat``: a plane wall at the end (the box's closed end, part of the box SDF).

**Union rule** (contract B): the free space is the union of the primitives' interiors and the
query returns the primitive with the LARGEST clearance. Outside the water (in the wall) the max of
exact exterior distances is the exact distance to the union. Inside, it is a lower bound of the
true distance to the union's boundary: near the rim of a tee's branch opening, at the kink between
a cone and a straight, and at the corner of a junction the true clearance is larger (the query is
conservative there, never optimistic). Open ends are closed by the round caps (domes).

``normal`` is the outward wall normal ``−∇ clearance`` (unit, NED): for a point in the water it
points from the point towards the nearest wall point (radially outward in a round pipe); for a
point in the wall it still points outward, away from the water (the nearest wall point is then
behind it), so a contact force on the vehicle acts along ``−normal``. The functions below run on NumPy and on ``jax.numpy`` (``mauv.core.xp``);
``query`` takes one point (3,) or a stack (..., 3) and broadcasts.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from mauv.core.pytree import pytree_dataclass, static_field
from mauv.core.xp import namespace

KINDS = ("straight", "arc", "cone", "box")
"""Primitive kinds; the index is the ``kind`` code stored in :class:`WorldGeometry`."""
STRAIGHT, ARC, CONE, BOX = 0, 1, 2, 3
CAPS = ("round", "open", "flat")
"""End-cap kinds; the index is the code stored in ``cap0``/``cap1``."""
ROUND, OPEN, FLAT = 0, 1, 2

_TINY2 = 1e-24  # m², below this a distance is treated as zero (safe sqrt / atan2 gradients)
_FAR = 1e3  # m, "no flat end" stand-in for the box SDF's axial component


# ------------------------------------------------------------------------ primitive records


@dataclasses.dataclass(frozen=True, eq=False)
class Primitive:
    """One centerline primitive (plain NumPy; the record behind a row of :class:`WorldGeometry`).

    ``kind`` in :data:`KINDS`; ``length`` m (centerline arc length); ``origin``/``e1``/``e2``/
    ``e3`` the frame described in the module docstring; ``r0``/``r1`` the wall radius at s = 0 and
    s = L (m; box: half of the smaller side); ``half_width``/``half_height`` (m; round kinds: r0);
    ``bend_radius`` R and ``angle`` θ (arc only, m and rad); ``cap0``/``cap1`` end caps in
    :data:`CAPS`; ``flow`` the bulk mean flow speed at s = 0 along +s (m/s); ``pipe`` the pipe it
    belongs to (straight/box) or None; ``node`` the bend/reducer node (arc/cone) or None;
    ``joins`` the two pipe names at s = 0 and s = L (arc/cone), else ``(pipe, pipe)``.
    """

    kind: str
    length: float
    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    e3: np.ndarray
    r0: float
    r1: float
    half_width: float
    half_height: float
    bend_radius: float
    angle: float
    cap0: str
    cap1: str
    flow: float
    pipe: str | None
    node: str | None
    joins: tuple[str, str]

    def _s(self, s: Any) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        tol = 1e-9 + 1e-12 * self.length
        if np.any(s < -tol) or np.any(s > self.length + tol) or not np.all(np.isfinite(s)):
            raise ValueError(
                f"{self.kind} primitive ({self.pipe or self.node}): s = {s} is outside [0, {self.length:.6g}] m"
            )
        return np.clip(s, 0.0, self.length)

    def point_at(self, s: Any) -> np.ndarray:
        """Centerline point(s) (NED, m) at arc length s (scalar → (3,), (N,) → (N, 3))."""
        s = self._s(s)[..., None]
        if self.kind == "arc":
            phi = s / self.bend_radius
            return self.origin + self.bend_radius * (np.cos(phi) * self.e1 + np.sin(phi) * self.e2)
        return self.origin + s * self.e1

    def tangent_at(self, s: Any) -> np.ndarray:
        """Unit centerline tangent(s) in the direction of increasing s (NED)."""
        s = self._s(s)[..., None]
        if self.kind == "arc":
            phi = s / self.bend_radius
            return -np.sin(phi) * self.e1 + np.cos(phi) * self.e2
        return np.broadcast_to(self.e1, s.shape[:-1] + (3,)).copy()

    def radius_at(self, s: Any) -> np.ndarray:
        """Local wall radius (m) at s; a box gives half of its smaller side."""
        s = self._s(s)
        if self.kind == "cone":
            return self.r0 + (self.r1 - self.r0) * s / self.length
        return np.full(s.shape, self.r0) if s.ndim else np.asarray(self.r0)

    def area_at(self, s: Any) -> np.ndarray:
        """Free cross-section area (m²) at s."""
        if self.kind == "box":
            s = self._s(s)
            return np.full(s.shape, 4.0 * self.half_width * self.half_height) if s.ndim else np.asarray(
                4.0 * self.half_width * self.half_height
            )
        return np.pi * self.radius_at(s) ** 2

    @property
    def start(self) -> np.ndarray:
        return self.point_at(0.0)

    @property
    def end(self) -> np.ndarray:
        return self.point_at(self.length)


# ------------------------------------------------------------------------ the pytree arrays

_COLUMNS = (
    ("kind", 1), ("cap0", 1), ("cap1", 1), ("origin", 3), ("e1", 3), ("e2", 3), ("e3", 3),
    ("length", 1), ("r0", 1), ("r1", 1), ("half_width", 1), ("half_height", 1),
    ("bend_radius", 1), ("angle", 1), ("flow", 1), ("slope", 1), ("inv_sec", 1),
    ("cos_angle", 1), ("sin_angle", 1),
)
_SLICES = {}
_col = 0
for _name, _width in _COLUMNS:
    _SLICES[_name] = (_col, _width)
    _col += _width
N_COLUMNS = _col
"""Columns of the packed primitive table (one row per primitive)."""


class _Rows:
    """Named read-only views of packed primitive rows (..., N_COLUMNS): ``rows.origin`` etc."""

    __slots__ = ("table",)

    def __init__(self, table):
        self.table = table

    def __getattr__(self, name):
        try:
            start, width = _SLICES[name]
        except KeyError:
            raise AttributeError(name) from None
        table = object.__getattribute__(self, "table")
        if width == 1:
            return table[..., start]
        return table[..., start : start + width]


@pytree_dataclass
class WorldGeometry:
    """The primitives as fixed-size arrays, jittable and vmappable (contract B).

    ``table`` (P, N_COLUMNS): one packed row per primitive (:data:`_COLUMNS`; read them as
    ``geom.rows.origin``, ``geom.rows.r0``, ...; ``kind``/``cap0``/``cap1`` are the codes of
    :data:`KINDS`/:data:`CAPS` stored as floats; derived columns ``slope`` k = (r1 − r0)/L,
    ``inv_sec`` 1/√(1 + k²), ``cos_angle``/``sin_angle`` of the arc angle θ).

    Candidate grid (a broad phase, so that a query evaluates K ≪ P primitives): the box
    ``grid_lo`` + [0, shape) · ``grid_cell`` (m) covering the network plus ``GRID_MARGIN`` is cut
    into cubic cells; ``grid`` (n_cells, K) lists for each cell every primitive whose clearance at
    the cell centre is ≥ −(``GRID_MARGIN`` + half the cell diagonal). Clearances are 1-Lipschitz,
    so for every point whose clearance is ≥ −``GRID_MARGIN`` (in the water, or up to 0.25 m into
    the wall) the winning primitive is among its cell's candidates and the query is the same as
    the brute-force max over all P. Points outside the box use the nearest boundary cell (their
    clearance is then a lower bound). ``grid_shape`` and ``kinds_present`` are static.
    """

    table: Any
    grid: Any
    grid_lo: Any
    grid_cell: Any
    grid_shape: tuple = static_field(default=(1, 1, 1))
    kinds_present: tuple = static_field(default=KINDS)

    @property
    def rows(self) -> _Rows:
        return _Rows(self.table)

    @property
    def n_primitives(self) -> int:
        return int(np.shape(self.table)[0])

    @property
    def n_candidates(self) -> int:
        """K: primitives evaluated per query (the widest cell of the candidate grid)."""
        return int(np.shape(self.grid)[-1])

    @classmethod
    def from_primitives(cls, primitives, *, grid_cell: float | None = None, max_cells: int = 100_000) -> WorldGeometry:
        """Pack the primitives and build the candidate grid.

        ``grid_cell`` (m): cell size; default the smallest multiple of 0.05 m ≥ 0.2 m that keeps
        the grid within ``max_cells`` cells. ``grid_cell=0`` disables the grid (every query
        evaluates all P primitives).
        """
        prims = list(primitives)
        if not prims:
            raise ValueError("a world geometry needs at least one primitive")
        P = len(prims)
        table = np.zeros((P, N_COLUMNS))

        def put(name, values):
            start, width = _SLICES[name]
            table[:, start : start + width] = np.asarray(values, dtype=float).reshape(P, width)

        put("kind", [KINDS.index(p.kind) for p in prims])
        put("cap0", [CAPS.index(p.cap0) for p in prims])
        put("cap1", [CAPS.index(p.cap1) for p in prims])
        for name in ("origin", "e1", "e2", "e3"):
            put(name, np.stack([getattr(p, name) for p in prims]))
        for name in ("length", "r0", "r1", "half_width", "half_height", "bend_radius", "angle", "flow"):
            put(name, [getattr(p, name) for p in prims])
        length = table[:, _SLICES["length"][0]]
        slope = (table[:, _SLICES["r1"][0]] - table[:, _SLICES["r0"][0]]) / length
        put("slope", slope)
        put("inv_sec", 1.0 / np.sqrt(1.0 + slope**2))
        put("cos_angle", np.cos(table[:, _SLICES["angle"][0]]))
        put("sin_angle", np.sin(table[:, _SLICES["angle"][0]]))
        kinds_present = tuple(k for k in KINDS if any(p.kind == k for p in prims))
        brute = cls(
            table=table, grid=np.arange(P, dtype=np.int32)[None, :], grid_lo=np.zeros(3),
            grid_cell=np.asarray(1e9), grid_shape=(1, 1, 1), kinds_present=kinds_present,
        )
        if grid_cell == 0:
            return brute
        return _with_grid(brute, prims, grid_cell, max_cells)


GRID_MARGIN = 0.25
"""m: the candidate grid is exact for points whose clearance is ≥ −GRID_MARGIN."""


def _with_grid(brute: WorldGeometry, prims, grid_cell, max_cells) -> WorldGeometry:
    # bounding box of the primitives' regions (sampled centerlines ± radius) plus the margin
    pts, rad = [], []
    for p in prims:
        s = np.linspace(0.0, p.length, max(2, int(np.ceil(p.length / 0.05)) + 1))
        pts.append(p.point_at(s))
        rad.append(np.full(len(s), max(p.r0, p.r1, math.hypot(p.half_width, p.half_height))))
    pts, rad = np.concatenate(pts), np.concatenate(rad)
    lo = (pts - rad[:, None]).min(0) - GRID_MARGIN
    hi = (pts + rad[:, None]).max(0) + GRID_MARGIN
    extent = hi - lo
    if grid_cell is None:
        grid_cell = 0.2
        while np.prod(np.ceil(extent / grid_cell)) > max_cells:
            grid_cell += 0.05
    shape = tuple(int(n) for n in np.maximum(np.ceil(extent / grid_cell), 1))
    ix, iy, iz = np.meshgrid(*(np.arange(n) for n in shape), indexing="ij")
    centres = lo + (np.stack([ix, iy, iz], -1).reshape(-1, 3) + 0.5) * grid_cell
    reach = GRID_MARGIN + 0.5 * math.sqrt(3.0) * grid_cell
    cand_lists = []
    for chunk in np.array_split(centres, max(1, len(centres) // 20_000)):
        clr = _clearance_all(brute, chunk)  # (n, P)
        for row in clr:
            ok = np.flatnonzero(row >= -reach)
            if ok.size == 0:  # far from everything: the best one
                ok = np.array([int(np.argmax(row))])
            cand_lists.append(ok[np.argsort(-row[ok])])
    K = max(len(c) for c in cand_lists)
    grid = np.empty((len(cand_lists), K), dtype=np.int32)
    for i, c in enumerate(cand_lists):
        grid[i, : len(c)] = c
        grid[i, len(c) :] = c[0]  # padding repeats a candidate (harmless for the max)
    return WorldGeometry(
        table=brute.table, grid=grid, grid_lo=lo, grid_cell=np.asarray(float(grid_cell)),
        grid_shape=shape, kinds_present=brute.kinds_present,
    )


def _candidates(geom: WorldGeometry, p):
    """Candidate primitive indices (..., K) of the grid cell holding p (..., 3)."""
    xp = namespace(geom, p)
    nx, ny, nz = geom.grid_shape
    if nx * ny * nz == 1:
        return xp.broadcast_to(geom.grid[0].astype(np.int32), p.shape[:-1] + (geom.grid.shape[-1],))
    cell = xp.floor((p - geom.grid_lo) / geom.grid_cell).astype(np.int32)
    ix = xp.clip(cell[..., 0], 0, nx - 1)
    iy = xp.clip(cell[..., 1], 0, ny - 1)
    iz = xp.clip(cell[..., 2], 0, nz - 1)
    return geom.grid[(ix * ny + iy) * nz + iz].astype(np.int32)  # (astype: a float32 copy of the tree)


@pytree_dataclass
class WallQuery:
    """Result of :func:`query` for a point p (NED, m); leading dims follow p's.

    ``clearance`` m (signed distance to the wall, > 0 in water); ``normal`` (3,) outward wall
    normal −∇clearance (from p towards the nearest wall point when in water); ``centerline`` (3,)
    nearest centerline point of the winning primitive; ``tangent`` (3,) unit tangent there;
    ``radius`` m local wall radius (box: the half side along the normal); ``offset`` m
    |p − centerline|; ``primitive`` int32 winner index; ``s`` m arc length on it; ``flow`` m/s
    bulk mean flow along ``tangent`` (scaled by the area ratio in a cone: continuity).
    """

    clearance: Any
    normal: Any
    centerline: Any
    tangent: Any
    radius: Any
    offset: Any
    primitive: Any
    s: Any
    flow: Any


def _safe_sqrt(xp, sq):
    """√sq and a flag sq > 0, with a zero (not NaN) gradient at sq = 0."""
    ok = sq > _TINY2
    return xp.where(ok, xp.sqrt(xp.where(ok, sq, 1.0)), 0.0), ok


def _full(rows, kinds_present, p):
    """Per-primitive wall query for points p (..., 3), in each primitive's local frame.

    Returns a dict of (..., P) arrays: ``clearance`` (m), the outward normal ``nx``, ``ny``,
    ``nz`` and the nearest centerline point ``cx``, ``cy`` (cz = 0) in (e1, e2, e3) coordinates
    relative to ``origin``, the tangent ``tx``, ``ty`` (same frame), ``radius``, ``offset`` (m)
    and ``flow`` (m/s). :func:`query` keeps the winner and rotates it into NED; only scalars are
    carried per primitive, and no transcendental function is evaluated per primitive (the arc's
    sector test uses cross products), which keeps the query cheap inside the plant's RK4.
    """
    xp = namespace(rows.table, p)
    present = kinds_present
    geom = rows
    d = p[..., None, :] - geom.origin  # (..., P, 3)
    e1, e2, e3 = geom.e1, geom.e2, geom.e3
    x = d[..., 0] * e1[..., 0] + d[..., 1] * e1[..., 1] + d[..., 2] * e1[..., 2]
    y = d[..., 0] * e2[..., 0] + d[..., 1] * e2[..., 1] + d[..., 2] * e2[..., 2]
    z = d[..., 0] * e3[..., 0] + d[..., 1] * e3[..., 1] + d[..., 2] * e3[..., 2]
    length = geom.length
    zero = xp.zeros_like(x)
    one = xp.ones_like(x)
    tc = xp.clip(x, 0.0, length)

    # nearest centerline point (local) and the in-plane tangent; arcs without trigonometry
    cx, cy, tx, ty = tc, zero, one, zero
    if "arc" in present:
        R = geom.bend_radius
        rxy, ok_xy = _safe_sqrt(xp, x * x + y * y)
        inv_rxy = 1.0 / xp.where(ok_xy, rxy, 1.0)
        ux = xp.where(ok_xy, x * inv_rxy, 1.0)
        uy = xp.where(ok_xy, y * inv_rxy, 0.0)
        ca, sa = geom.cos_angle, geom.sin_angle
        in_sector = (uy >= 0.0) & (ux * sa - uy * ca >= 0.0)  # between the start and end radials (θ ≤ π)
        to_start = ux >= ux * ca + uy * sa  # nearer end: the larger cosine
        ax = xp.where(in_sector, ux, xp.where(to_start, 1.0, ca))
        ay = xp.where(in_sector, uy, xp.where(to_start, 0.0, sa))
        is_arc = geom.kind == ARC
        cx = xp.where(is_arc, R * ax, cx)
        cy = xp.where(is_arc, R * ay, cy)
        tx = xp.where(is_arc, -ay, tx)
        ty = xp.where(is_arc, ax, ty)
    gx, gy, gz = x - cx, y - cy, z
    dist, ok = _safe_sqrt(xp, gx * gx + gy * gy + gz * gz)
    inv = 1.0 / xp.where(ok, dist, 1.0)
    # round kinds (straight, arc, cone): (r(tc) − dist)/√(1 + k²); normal (e_ρ − k e1)/√(1 + k²)
    k, isec = geom.slope, geom.inv_sec
    radius = geom.r0 + k * tc
    clr = (radius - dist) * isec
    # on the centerline the normal is undefined: take e2 (axial) / the bend's outward radial (arc)
    nx = xp.where(ok, gx * inv, xp.where(geom.kind == ARC, cx / xp.where(geom.kind == ARC, geom.bend_radius, 1.0), 0.0))
    ny = xp.where(ok, gy * inv, xp.where(geom.kind == ARC, cy / xp.where(geom.kind == ARC, geom.bend_radius, 1.0), 1.0))
    nz = xp.where(ok, gz * inv, 0.0)
    in_slab = (x >= 0.0) & (x <= length)
    cone_slab = in_slab & (geom.kind == CONE)
    nx = xp.where(cone_slab, (nx - k) * isec, nx)
    ny = xp.where(cone_slab, ny * isec, ny)
    nz = xp.where(cone_slab, nz * isec, nz)

    if "box" in present:
        ay_, az_ = xp.abs(y), xp.abs(z)
        qy = ay_ - geom.half_width
        qz = az_ - geom.half_height
        flat0, flat1 = geom.cap0 == FLAT, geom.cap1 == FLAT
        qx = xp.maximum(xp.where(flat0, -x, -_FAR), xp.where(flat1, x - length, -_FAR))
        sx = xp.where(flat1, xp.where(flat0, xp.where(x > 0.5 * length, 1.0, -1.0), 1.0), -1.0)
        sy = xp.where(y >= 0.0, 1.0, -1.0)
        sz = xp.where(z >= 0.0, 1.0, -1.0)
        px, py, pz = xp.maximum(qx, 0.0), xp.maximum(qy, 0.0), xp.maximum(qz, 0.0)
        out_len, out_ok = _safe_sqrt(xp, px * px + py * py + pz * pz)
        qmax = xp.maximum(qx, xp.maximum(qy, qz))
        clr_box = -(out_len + xp.minimum(qmax, 0.0))
        inv_out = 1.0 / xp.where(out_ok, out_len, 1.0)
        face_y = (qy >= qz) & (qy >= qx)
        face_z = (qz > qy) & (qz >= qx)
        bnx = xp.where(out_ok, sx * px * inv_out, xp.where(face_y | face_z, 0.0, sx))
        bny = xp.where(out_ok, sy * py * inv_out, xp.where(face_y, sy, 0.0))
        bnz = xp.where(out_ok, sz * pz * inv_out, xp.where(face_z, sz, 0.0))
        is_box = geom.kind == BOX
        clr = xp.where(is_box, clr_box, clr)
        nx = xp.where(is_box, bnx, nx)
        ny = xp.where(is_box, bny, ny)
        nz = xp.where(is_box, bnz, nz)
        radius = xp.where(is_box, xp.where(xp.abs(bny) >= xp.abs(bnz), geom.half_width, geom.half_height), radius)

    # open ends: the primitive stops at its end plane and leaves the space beyond to its neighbour
    cut0 = (x < 0.0) & (geom.cap0 == OPEN) & (x < clr)
    cut1 = (x > length) & (geom.cap1 == OPEN) & (length - x < clr)
    if "arc" in present:  # arcs always have round caps; x is not their arc length
        cut0 = cut0 & (geom.kind != ARC)
        cut1 = cut1 & (geom.kind != ARC)
    clr = xp.where(cut0, x, xp.where(cut1, length - x, clr))
    nx = xp.where(cut0, -1.0, xp.where(cut1, 1.0, nx))
    ny = xp.where(cut0 | cut1, 0.0, ny)
    nz = xp.where(cut0 | cut1, 0.0, nz)
    flow = geom.flow * (geom.r0 / radius) ** 2 if "cone" in present else geom.flow + zero
    if "box" in present and "cone" in present:
        flow = xp.where(geom.kind == BOX, geom.flow, flow)
    return {
        "clearance": clr,
        "nx": nx, "ny": ny, "nz": nz,
        "cx": cx, "cy": cy,
        "tx": tx, "ty": ty,
        "radius": radius,
        "offset": dist,
        "flow": flow,
    }


def primitive_clearances(geom: WorldGeometry, p):
    """The full per-primitive query of p (..., 3) against all P primitives (no grid), see :func:`_full`."""
    xp = namespace(geom, p)
    return _full(geom.rows, geom.kinds_present, xp.asarray(p))


def _clearance_rows(rows, kinds_present, p):
    """Clearance of p (..., 3) to each primitive row (..., K): the lean first stage of :func:`query`.

    The same values as :func:`_full`'s ``clearance`` with fewer operations: no normals, one
    square root per primitive (plus the in-plane radius for arcs), no divisions. Arc: inside the
    sector (between the start and end radials, cross-product tests) dist² = (ρ_xy − R)² + z²,
    outside it the nearer end point.
    """
    xp = namespace(rows.table, p)
    present = kinds_present
    origin, e1, e2, e3 = rows.origin, rows.e1, rows.e2, rows.e3
    d = p[..., None, :] - origin
    x = d[..., 0] * e1[..., 0] + d[..., 1] * e1[..., 1] + d[..., 2] * e1[..., 2]
    y = d[..., 0] * e2[..., 0] + d[..., 1] * e2[..., 1] + d[..., 2] * e2[..., 2]
    z = d[..., 0] * e3[..., 0] + d[..., 1] * e3[..., 1] + d[..., 2] * e3[..., 2]
    length, kind = rows.length, rows.kind
    tc = xp.clip(x, 0.0, length)
    yz2 = y * y + z * z
    dist2 = (x - tc) ** 2 + yz2
    if "arc" in present:
        R, ca, sa = rows.bend_radius, rows.cos_angle, rows.sin_angle
        rxy, _ = _safe_sqrt(xp, x * x + y * y)
        in_sector = (y >= 0.0) & (x * sa - y * ca >= 0.0)
        d_in = (rxy - R) ** 2 + z * z
        d_start = (x - R) ** 2 + yz2
        d_end = (x - R * ca) ** 2 + (y - R * sa) ** 2 + z * z
        d_arc = xp.where(in_sector, d_in, xp.minimum(d_start, d_end))
        dist2 = xp.where(kind == ARC, d_arc, dist2)
    dist, _ = _safe_sqrt(xp, dist2)
    clr = (rows.r0 + rows.slope * tc - dist) * rows.inv_sec
    cap0, cap1 = rows.cap0, rows.cap1
    if "box" in present:
        qy = xp.abs(y) - rows.half_width
        qz = xp.abs(z) - rows.half_height
        qx = xp.maximum(xp.where(cap0 == FLAT, -x, -_FAR), xp.where(cap1 == FLAT, x - length, -_FAR))
        px, py, pz = xp.maximum(qx, 0.0), xp.maximum(qy, 0.0), xp.maximum(qz, 0.0)
        out_len, _ = _safe_sqrt(xp, px * px + py * py + pz * pz)
        clr_box = -(out_len + xp.minimum(xp.maximum(qx, xp.maximum(qy, qz)), 0.0))
        clr = xp.where(kind == BOX, clr_box, clr)
    not_arc = kind != ARC
    clr = xp.where((x < 0.0) & (cap0 == OPEN) & not_arc, xp.minimum(clr, x), clr)
    clr = xp.where((x > length) & (cap1 == OPEN) & not_arc, xp.minimum(clr, length - x), clr)
    return clr


def query(geom: WorldGeometry, p) -> WallQuery:
    """Wall query for a point p (NED, m; (3,) or (..., 3)): the primitive with the largest clearance.

    Jittable and vmappable (no Python branching on values; kinds are selected with ``where``).
    See the module docstring for the formulas, the union rule and where it is conservative.
    Three steps, each cheap under XLA on CPU (which re-evaluates shared element-wise producers in
    every consumer, so few outputs per stage matter): the grid cell's K candidate rows are
    gathered, their clearances (:func:`_clearance_rows`) pick the winner, and the full query
    (normal, centerline, tangent, ...) is evaluated for that one primitive only.
    """
    xp = namespace(geom, p)
    p = xp.asarray(p)
    table = geom.table
    cand = _candidates(geom, p)  # (..., K)
    clr = _clearance_rows(_Rows(table[cand]), geom.kinds_present, p)
    best = xp.argmax(clr, axis=-1)
    idx = xp.take_along_axis(cand, best[..., None], axis=-1)[..., 0].astype(np.int32)
    row_table = table[idx][..., None, :]  # (..., 1, N_COLUMNS)
    row = _Rows(row_table)
    per = {k: v[..., 0] for k, v in _full(row, geom.kinds_present, p).items()}
    e1, e2, e3 = row.e1[..., 0, :], row.e2[..., 0, :], row.e3[..., 0, :]
    nx, ny, nz = per["nx"][..., None], per["ny"][..., None], per["nz"][..., None]
    cx, cy = per["cx"], per["cy"]
    is_arc = row.kind[..., 0] == ARC
    # arc length: along the axis, or R·φ on an arc (one atan2 per point, for the winner only)
    s_arc = row.bend_radius[..., 0] * xp.arctan2(xp.where(is_arc, cy, 0.0), xp.where(is_arc, cx, 1.0))
    return WallQuery(
        clearance=per["clearance"],
        normal=nx * e1 + ny * e2 + nz * e3,
        centerline=row.origin[..., 0, :] + cx[..., None] * e1 + cy[..., None] * e2,
        tangent=per["tx"][..., None] * e1 + per["ty"][..., None] * e2,
        radius=per["radius"],
        offset=per["offset"],
        primitive=idx,
        s=xp.where(is_arc, xp.maximum(s_arc, 0.0), cx),
        flow=per["flow"],
    )


def clearance(geom: WorldGeometry, p):
    """Only the signed wall clearance (m) of p (..., 3): max over the candidate primitives (union rule)."""
    xp = namespace(geom, p)
    p = xp.asarray(p)
    return xp.max(_clearance_rows(_Rows(geom.table[_candidates(geom, p)]), geom.kinds_present, p), axis=-1)


def _clearance_all(geom: WorldGeometry, p):
    """Clearance of p (..., 3) to every one of the P primitives, (..., P) (no grid)."""
    xp = namespace(geom, p)
    return _clearance_rows(geom.rows, geom.kinds_present, xp.asarray(p))
