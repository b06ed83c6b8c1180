"""Structured-light projectors: collimated light cones (rings, discs) and a grid pattern (ch. 8, §4.3).

Frames and units (perception contract): a projector's geometry is given in the BODY frame (x
forward, y starboard, z down; m, rad); :func:`projectors_in_world` moves it into NED for the
renderer with the vehicle pose (body origin ``p_ned``, attitude q = [w, x, y, z] body → NED).

Light cone (thesis §4.3, Figs. 4.11, 8.1; §8.1.1)
-------------------------------------------------
A collimated LED behind a lens whose focus does not coincide with the source gives a cone of light
(Fig. 4.11, "non-ideal collimation"); an annular mask gives a thin ring, an open aperture a filled
disc. :class:`LightCone` holds the (virtual) apex ``apex_b``, the unit axis ``axis_b`` and the
half-angle β. For a direction at angle θ from the axis the **angular profile** P(θ) ∈ [0, 1] scales
the radiant intensity, I(θ) = I₀ · P(θ) (W/sr, I₀ = ``intensity_w_sr``, the profile's peak):

* ring (``ring_width`` w > 0, the full width at half maximum):
  ``P = exp(−ln 2 · sin²(θ − β) / sin²(w/2))`` — a Gaussian in sin(θ − β): its exponent equals the
  Gaussian's −4 ln 2 (θ − β)²/w² to within a relative |δ² − (w/2)²|/3, δ = θ − β (2·10⁻⁵ at δ = w for a
  0.5° ring), with its peak exactly on the cone θ = β and its FWHM exactly w;
* disc (``ring_width`` = 0): ``P = Φ(−sin(θ − β)/sin σ)``, Φ the standard normal CDF — the hard disc
  θ < β blurred by a Gaussian of angular std σ = ``edge_softness`` across its edge (P = ½ exactly on
  the cone θ = β, the lit spot's edge); σ = 0 is the hard edge (P = 1 inside, 0 outside).

Both vanish for directions more than 90° from the cone surface (cos(θ − β) ≤ 0, backwards).
Working with sin(θ − β) = sin θ cos β − cos θ sin β needs no inverse trigonometric function per
pixel (the renderer evaluates it from cos θ = v̂·a only; see ``mauv.perception.render``).

``exit_distance`` (m): the light leaves the optics at ``apex + exit_distance · ĝ`` along each
generator ĝ (> 0: a virtual apex inside the hull, the light leaving through a window in the shell).
The inverse-square law is about the (virtual) apex; water attenuation acts on the path beyond the
exit point only. ``wavelength_nm`` is carried for information (the attenuation coefficient and the
filter gain of ``render.Optics`` belong to that wavelength).

Grid pattern (thesis §8.1.3, Figs. 4.13, 8.6)
---------------------------------------------
A grid slide (a Ronchi-type pair of line gratings) in the focal plane of the projection lens: each
line of the slide becomes a **sheet of light through the apex**. In the grid frame (e_x, e_y, e_z =
axis; e_y = ``up_b`` made ⟂ to the axis, e_x = e_y × e_z) a direction d = (d_x, d_y, d_z) has slide
coordinates X = d_x/d_z, Y = d_y/d_z, and the sheets are X = i·T and Y = j·T (i, j integers) with
T = tan(``pitch``): ``pitch`` is the angle between the axis and the first sheet (the angular line
pitch at the axis; further out the sheets are equally spaced on the slide, as on a real grid
slide). The angular distance δ of d from sheet i obeys sin δ = |d_x − i T d_z|/√(1 + i²T²) (the sheet's
unit normal (1, 0, −iT)/√(1 + i²T²)); the line profile is the same Gaussian in sin δ as the ring with
FWHM ``line_width``, taken for the nearest sheet (i = round(X/T); exact for line_width ≤ pitch/3,
which :func:`make_grid` enforces). The field is the pyramid |X| ≤ tan h_x, |Y| ≤ tan h_y
(``half_angle_x``/``half_angle_y``), with edges softened like the disc's (σ = ``edge_softness``, sine
of the angle to the edge sheet). P = max(line_x, line_y) · field_x · field_y, zero for d_z ≤ 0.

Projector sets
--------------
:class:`Projectors` stacks N light cones (N and the cones' names and profile kinds are static;
leaves have a leading axis N) plus an optional grid; :func:`projectors_in_world` returns the same set
in NED (:class:`WorldLight`). Build cones and grids with :func:`make_cone` / :func:`make_grid`, which
validate every field (``ValueError`` naming the projector, field, value and allowed range). The
check that a projector can leave the hull and be seen by the camera is
``mauv.perception.render.check_projector_visibility``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

from mauv.core import quaternion as quat
from mauv.core.pytree import pytree_dataclass, replace, static_field
from mauv.core.xp import namespace

LN2 = math.log(2.0)
PROFILE_KINDS = ("ring", "disc")


# ------------------------------------------------------------------------------ records


@pytree_dataclass
class LightCone:
    """One collimated light cone in the BODY frame (see the module docstring for the profile).

    ``apex_b`` (3,) m, ``axis_b`` (3,) unit, ``half_angle`` β rad (0, π/2), ``ring_width`` rad (FWHM
    of the ring; 0 → filled disc of half-angle β), ``edge_softness`` rad (disc edge / grid field
    edge blur, std), ``intensity_w_sr`` W/sr (radiant intensity at the profile's peak),
    ``wavelength_nm`` nm, ``exit_distance`` m (where the light leaves the optics along each
    generator). ``name`` (static) names it in messages.
    """

    apex_b: Any
    axis_b: Any
    half_angle: Any
    ring_width: Any
    edge_softness: Any
    intensity_w_sr: Any
    wavelength_nm: Any
    exit_distance: Any
    name: str = static_field(default="cone")

    @property
    def kind(self) -> str:
        """"ring" or "disc" (from the host value of ``ring_width``)."""
        return "ring" if float(np.asarray(self.ring_width)) > 0.0 else "disc"


@pytree_dataclass
class GridPattern:
    """A grid-slide projector in the BODY frame (§8.1.3; module docstring).

    ``apex_b`` (3,) m, ``axis_b`` (3,) unit, ``up_b`` (3,) unit ⟂ axis (the slide's Y direction),
    ``pitch`` rad (angle of the first sheet from the axis; sheets at tan = i·tan(pitch)),
    ``line_width`` rad (FWHM of each line), ``half_angle_x``/``half_angle_y`` rad (field of the
    slide), ``edge_softness`` rad, ``intensity_w_sr`` W/sr (on a line), ``wavelength_nm``,
    ``exit_distance`` m. ``name`` static.
    """

    apex_b: Any
    axis_b: Any
    up_b: Any
    pitch: Any
    line_width: Any
    half_angle_x: Any
    half_angle_y: Any
    edge_softness: Any
    intensity_w_sr: Any
    wavelength_nm: Any
    exit_distance: Any
    name: str = static_field(default="grid")


@pytree_dataclass
class Projectors:
    """N light cones (leaves stacked on a leading axis N) and an optional grid, BODY frame.

    ``cones`` is a :class:`LightCone` whose leaves have shape (N, ...) (its own ``name`` is unused);
    ``names`` and ``kinds`` ("ring"/"disc" per cone) are static. Build it with :meth:`stack`.
    """

    cones: LightCone
    grid: GridPattern | None = None
    names: tuple = static_field(default=())
    kinds: tuple = static_field(default=())

    @property
    def n_cones(self) -> int:
        return len(self.names)

    def cone(self, i: int) -> LightCone:
        """The i-th cone as a :class:`LightCone` (leaves indexed)."""
        c = jax.tree_util.tree_map(lambda leaf: leaf[i], replace(self.cones, name=self.names[i]))
        return c

    @classmethod
    def stack(cls, cones: Sequence[LightCone], grid: GridPattern | None = None) -> Projectors:
        """Stack cones (NumPy leaves) into one set; names must be unique."""
        cones = list(cones)
        names = tuple(c.name for c in cones)
        if len(set(names)) != len(names):
            raise ValueError(f"projector names must be unique, got {list(names)}")
        if grid is not None and grid.name in names:
            raise ValueError(f"projector names must be unique: the grid and a cone are both called {grid.name!r}")
        if not cones and grid is None:
            raise ValueError("a projector set needs at least one cone or a grid")
        if cones:
            stacked = jax.tree_util.tree_map(
                lambda *xs: np.stack([np.asarray(x, dtype=float) for x in xs]), *[replace(c, name="") for c in cones]
            )
        else:
            z = np.zeros((0,))
            stacked = LightCone(
                apex_b=np.zeros((0, 3)), axis_b=np.zeros((0, 3)), half_angle=z, ring_width=z, edge_softness=z,
                intensity_w_sr=z, wavelength_nm=z, exit_distance=z, name="",
            )
        return cls(cones=stacked, grid=grid, names=names, kinds=tuple(c.kind for c in cones))


@pytree_dataclass
class WorldGrid:
    """A :class:`GridPattern` in NED: ``apex`` (3,) m, unit ``ex``, ``ey``, ``ez`` (= axis) (3,)
    of the grid frame, and the pattern parameters (as in :class:`GridPattern`)."""

    apex: Any
    ex: Any
    ey: Any
    ez: Any
    pitch: Any
    line_width: Any
    half_angle_x: Any
    half_angle_y: Any
    edge_softness: Any
    intensity_w_sr: Any
    exit_distance: Any


@pytree_dataclass
class WorldLight:
    """The projector set in NED (output of :func:`projectors_in_world`, input of the renderer).

    ``apex`` (N, 3) m and unit ``axis`` (N, 3) NED; ``half_angle``, ``ring_width``,
    ``edge_softness``, ``intensity_w_sr``, ``exit_distance`` (N,) as in :class:`LightCone`;
    ``grid`` a :class:`WorldGrid` or None; static ``names``, ``kinds``.
    """

    apex: Any
    axis: Any
    half_angle: Any
    ring_width: Any
    edge_softness: Any
    intensity_w_sr: Any
    exit_distance: Any
    grid: WorldGrid | None = None
    names: tuple = static_field(default=())
    kinds: tuple = static_field(default=())

    @property
    def n_cones(self) -> int:
        return len(self.names)


# ------------------------------------------------------------------------------ construction


def _vec3(name: str, field: str, value) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"projector {name!r}: {field} = {value!r}: must be 3 finite numbers")
    return v


def _unit(name: str, field: str, value) -> np.ndarray:
    v = _vec3(name, field, value)
    n = float(np.linalg.norm(v))
    if not n > 1e-12:
        raise ValueError(f"projector {name!r}: {field} = {value!r}: must be a nonzero vector")
    return v / n


def _scalar(name: str, field: str, value, lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False,
            unit: str = "") -> np.ndarray:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"projector {name!r}: {field} = {value!r}: must be a number") from None
    ok = math.isfinite(x) and (x > lo if lo_open else x >= lo) and (x < hi if hi_open else x <= hi)
    if not ok:
        lb, hb = ("(" if lo_open else "["), (")" if hi_open else "]")
        raise ValueError(f"projector {name!r}: {field} = {value!r}: allowed {lb}{lo:g}, {hi:g}{hb}{(' ' + unit) if unit else ''}")
    return np.float64(x)


def make_cone(
    name: str,
    apex_b,
    axis_b,
    half_angle: float,
    *,
    ring_width: float = 0.0,
    edge_softness: float = 0.0,
    intensity_w_sr: float = 1.0,
    wavelength_nm: float = 450.0,
    exit_distance: float = 0.0,
) -> LightCone:
    """A validated :class:`LightCone` (float64 NumPy leaves; angles in rad, lengths in m).

    Allowed: half_angle ∈ (0, π/2); ring_width ∈ [0, half_angle] (0 → disc); edge_softness ∈
    [0, π/4]; intensity_w_sr ≥ 0; wavelength_nm ∈ [200, 2000]; exit_distance ∈ [0, 1] m; axis
    nonzero (normalised here). ``ValueError`` names the projector, the field, the value and the range.
    """
    half = _scalar(name, "half_angle", half_angle, 0.0, math.pi / 2, lo_open=True, hi_open=True, unit="rad")
    return LightCone(
        apex_b=_vec3(name, "apex_b", apex_b),
        axis_b=_unit(name, "axis_b", axis_b),
        half_angle=half,
        ring_width=_scalar(name, "ring_width", ring_width, 0.0, float(half), unit="rad (0 = filled disc; at most half_angle)"),
        edge_softness=_scalar(name, "edge_softness", edge_softness, 0.0, math.pi / 4, unit="rad"),
        intensity_w_sr=_scalar(name, "intensity_w_sr", intensity_w_sr, 0.0, math.inf, hi_open=True, unit="W/sr"),
        wavelength_nm=_scalar(name, "wavelength_nm", wavelength_nm, 200.0, 2000.0, unit="nm"),
        exit_distance=_scalar(name, "exit_distance", exit_distance, 0.0, 1.0, unit="m"),
        name=str(name),
    )


def make_grid(
    name: str,
    apex_b,
    axis_b,
    up_b,
    *,
    pitch: float,
    line_width: float,
    half_angle_x: float,
    half_angle_y: float,
    edge_softness: float = 0.0,
    intensity_w_sr: float = 1.0,
    wavelength_nm: float = 450.0,
    exit_distance: float = 0.0,
) -> GridPattern:
    """A validated :class:`GridPattern` (BODY frame; ``up_b`` is made ⟂ to the axis here).

    Allowed: pitch ∈ (0, π/4]; line_width ∈ (0, pitch/3] (the nearest-sheet rule is exact there);
    half_angle_x, half_angle_y ∈ (0, 80°]; edge_softness ∈ [0, π/4]; intensity_w_sr ≥ 0;
    wavelength_nm ∈ [200, 2000]; exit_distance ∈ [0, 1] m; up not parallel to the axis.
    """
    axis = _unit(name, "axis_b", axis_b)
    up = _vec3(name, "up_b", up_b)
    up_perp = up - (up @ axis) * axis
    if not np.linalg.norm(up_perp) > 1e-6 * max(np.linalg.norm(up), 1e-300):
        raise ValueError(f"projector {name!r}: up_b = {list(up)}: must be a nonzero vector not parallel to axis_b = {list(axis)}")
    p = _scalar(name, "pitch", pitch, 0.0, math.pi / 4, lo_open=True, unit="rad")
    return GridPattern(
        apex_b=_vec3(name, "apex_b", apex_b),
        axis_b=axis,
        up_b=up_perp / np.linalg.norm(up_perp),
        pitch=p,
        line_width=_scalar(name, "line_width", line_width, 0.0, float(p) / 3.0, lo_open=True, unit="rad (at most pitch/3)"),
        half_angle_x=_scalar(name, "half_angle_x", half_angle_x, 0.0, math.radians(80.0), lo_open=True, unit="rad"),
        half_angle_y=_scalar(name, "half_angle_y", half_angle_y, 0.0, math.radians(80.0), lo_open=True, unit="rad"),
        edge_softness=_scalar(name, "edge_softness", edge_softness, 0.0, math.pi / 4, unit="rad"),
        intensity_w_sr=_scalar(name, "intensity_w_sr", intensity_w_sr, 0.0, math.inf, hi_open=True, unit="W/sr"),
        wavelength_nm=_scalar(name, "wavelength_nm", wavelength_nm, 200.0, 2000.0, unit="nm"),
        exit_distance=_scalar(name, "exit_distance", exit_distance, 0.0, 1.0, unit="m"),
        name=str(name),
    )


# ------------------------------------------------------------------------------ profiles


def _erfc(xp, x):
    if xp is np:
        from scipy.special import erfc

        return erfc(x)
    from jax.scipy.special import erfc

    return erfc(x)


def line_exponent(sin_dev, width):
    """−ln 2 · sin²δ / sin²(w/2): the exponent of the line/ring profile (δ the angular offset)."""
    xp = namespace(sin_dev, width)
    s = xp.sin(0.5 * width)
    return -LN2 * sin_dev * sin_dev / (s * s)


def gaussian_line(xp, sin_dev, width):
    """exp(−ln 2 · sin²δ / sin²(w/2)): the line/ring profile in the sine of the angular offset δ
    (peak 1 at δ = 0, exactly ½ at δ = ±w/2)."""
    return xp.exp(line_exponent(sin_dev, width))


def soft_edge(xp, sin_inside, softness):
    """Φ(sin δ / sin σ): the Gaussian-blurred step, δ the signed angle inside the edge (> 0 inside);
    σ = 0 gives the hard step (1 inside, 0 outside, ½ for sin δ = 0 exactly)."""
    s = xp.sin(softness)
    hard = xp.where(sin_inside > 0.0, 1.0, xp.where(sin_inside < 0.0, 0.0, 0.5))
    soft = 0.5 * _erfc(xp, -sin_inside / (math.sqrt(2.0) * xp.where(s > 0.0, s, 1.0)))
    return xp.where(s > 0.0, soft, hard)


def cone_deviation(xp, cos_theta, half_angle):
    """(sin(θ − β), cos(θ − β) > 0) from cos θ: sin θ = √(1 − cos²θ), sin(θ − β) = sin θ cos β −
    cos θ sin β, cos(θ − β) = cos θ cos β + sin θ sin β (the direction within 90° of the cone)."""
    sin_theta = xp.sqrt(xp.maximum(1.0 - cos_theta * cos_theta, 0.0))
    cb, sb = xp.cos(half_angle), xp.sin(half_angle)
    return sin_theta * cb - cos_theta * sb, cos_theta * cb + sin_theta * sb > 0.0


def profile_from_cos(xp, cos_theta, half_angle, ring_width, edge_softness, kind: str | None = None):
    """The cone profile P from cos θ (θ the angle from the axis), no inverse trigonometry.

    sin θ = √(1 − cos²θ) (θ ∈ [0, π]); sin(θ − β) = sin θ cos β − cos θ sin β, cos(θ − β) = cos θ cos β +
    sin θ sin β. ``kind`` "ring"/"disc" evaluates one branch only (the renderer; static); None picks
    by ring_width > 0 (element-wise).
    """
    sin_dev, front = cone_deviation(xp, cos_theta, half_angle)
    if kind == "ring":
        p = gaussian_line(xp, sin_dev, ring_width)
    elif kind == "disc":
        p = soft_edge(xp, -sin_dev, edge_softness)
    else:
        ring = gaussian_line(xp, sin_dev, xp.where(ring_width > 0.0, ring_width, 1.0))
        p = xp.where(ring_width > 0.0, ring, soft_edge(xp, -sin_dev, edge_softness))
    return xp.where(front, p, 0.0)


def cone_profile(cone, angle_from_axis):
    """Angular profile P(θ) ∈ [0, 1] of a light cone (ring or disc; module docstring) at angle(s)
    θ (rad) from its axis. ``cone``: a :class:`LightCone` or the stacked fields of a set (broadcast)."""
    xp = namespace(cone, angle_from_axis)
    theta = xp.asarray(angle_from_axis, dtype=float)
    return profile_from_cos(xp, xp.cos(theta), cone.half_angle, cone.ring_width, cone.edge_softness)


def grid_frame(axis, up):
    """Orthonormal grid frame (e_x, e_y, e_z): e_z = axis, e_y = up ⟂ axis (normalised), e_x = e_y × e_z."""
    xp = namespace(axis, up)
    ez = axis / xp.linalg.norm(axis, axis=-1, keepdims=True)
    ey = up - xp.sum(up * ez, axis=-1, keepdims=True) * ez
    ey = ey / xp.linalg.norm(ey, axis=-1, keepdims=True)
    ex = xp.cross(ey, ez)
    return ex, ey, ez


def grid_profile_local(xp, dx, dy, dz, pitch, line_width, half_angle_x, half_angle_y, edge_softness):
    """Grid profile for a unit direction with components (d_x, d_y, d_z) in the grid frame (module
    docstring): max of the two line families times the soft field, 0 for d_z ≤ 0."""
    T = xp.tan(pitch)
    front = dz > 0.0
    dz_safe = xp.where(front, dz, 1.0)

    def line(dc):
        i = xp.round(dc / (dz_safe * T))
        s = (dc - i * T * dz) / xp.sqrt(1.0 + (i * T) ** 2)
        return gaussian_line(xp, s, line_width)

    def field(dc, h):
        # signed sine of the angle inside the edge sheet X = tan h (normal (cos h, 0, −sin h))
        return soft_edge(xp, xp.sin(h) * dz - xp.cos(h) * xp.abs(dc), edge_softness)

    p = xp.maximum(line(dx), line(dy)) * field(dx, half_angle_x) * field(dy, half_angle_y)
    return xp.where(front, p, 0.0)


def grid_profile(grid, direction):
    """Profile P ∈ [0, 1] of a grid projector for unit direction(s) (..., 3) in the grid's own frame of
    reference (BODY for a :class:`GridPattern`, NED for a :class:`WorldGrid`)."""
    xp = namespace(grid, direction)
    d = xp.asarray(direction, dtype=float)
    if isinstance(grid, WorldGrid):
        ex, ey, ez = grid.ex, grid.ey, grid.ez
    else:
        ex, ey, ez = grid_frame(xp.asarray(grid.axis_b), xp.asarray(grid.up_b))
    dx, dy, dz = (xp.sum(d * e, axis=-1) for e in (ex, ey, ez))
    return grid_profile_local(xp, dx, dy, dz, grid.pitch, grid.line_width, grid.half_angle_x, grid.half_angle_y, grid.edge_softness)


# ------------------------------------------------------------------------------ to NED


def projectors_in_world(proj: Projectors, p_ned, q) -> WorldLight:
    """The projector set in NED for the vehicle pose: apex = p + R(q) apex_b, axis = R(q) axis_b
    (R(q) body → NED, ``mauv.core.quaternion.rotation_matrix``). Jittable (unbatched pose)."""
    xp = namespace(proj, p_ned, q)
    R = quat.rotation_matrix(xp.asarray(q, dtype=float))
    p = xp.asarray(p_ned, dtype=float)
    c = proj.cones
    apex = p + xp.asarray(c.apex_b) @ R.T
    axis = xp.asarray(c.axis_b) @ R.T
    grid = None
    if proj.grid is not None:
        g = proj.grid
        ex, ey, ez = grid_frame(xp.asarray(g.axis_b), xp.asarray(g.up_b))
        grid = WorldGrid(
            apex=p + R @ xp.asarray(g.apex_b), ex=R @ ex, ey=R @ ey, ez=R @ ez, pitch=g.pitch,
            line_width=g.line_width, half_angle_x=g.half_angle_x, half_angle_y=g.half_angle_y,
            edge_softness=g.edge_softness, intensity_w_sr=g.intensity_w_sr, exit_distance=g.exit_distance,
        )
    return WorldLight(
        apex=apex, axis=axis, half_angle=c.half_angle, ring_width=c.ring_width, edge_softness=c.edge_softness,
        intensity_w_sr=c.intensity_w_sr, exit_distance=c.exit_distance, grid=grid, names=proj.names, kinds=proj.kinds,
    )
