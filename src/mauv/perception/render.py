"""Ray-cast images of the projected light on the world's walls (thesis ch. 8, §4.3; issue 6).

Frames and units: NED world, m, rad, SI (W, W/sr, W/m², W/(m² sr)); the camera frame is OpenCV's
(z along the optical axis, x right, y down), bearings are unit camera-frame vectors (H, W, 3) and a
pose is ``(R_wc, centre)``: R_wc (3×3) camera → NED, the optical centre in NED
(``mauv.perception.camera.camera_pose_world``). Images are ``[row v, column u]``.

Geometry: the visible wall point of every pixel
-----------------------------------------------
The free water is the union of the world's primitive interiors (``mauv.world.geometry``, contract B:
straight capsules, arc swept tubes, reducer frusta, channel boxes; round / open / flat end caps).
A camera ray ``x(t) = c + t d`` starts in the water; the wall it sees is where it **leaves the
union**. For each candidate primitive the ray's inside-interval(s) are computed in closed form in
the primitive's own frame (origin O, axes e1 e2 e3; x = e1·(p − O) etc.), then chained from t = 0:
t ← max{hi_j : lo_j ≤ t + ε, hi_j > t} until no interval extends it (ε = 1e-9 m in float64, 2e-6 m
in float32, bridges the rounding gap where two primitives meet on a common end plane). The last interval's primitive is
the one hit. Intervals (empty ones are (+∞, −∞)):

* **straight**, radius r, length L: the cylinder y² + z² < r² — the quadratic
  ``(d_y² + d_z²) t² + 2(o_y d_y + o_z d_z) t + o_y² + o_z² − r² = 0`` (the coefficients of
  ``rays.ray_cylinder`` with the axis along e1, solved in ``rays.solve_quadratic``'s cancellation-free
  form by :func:`_quadratic`, which keeps the input dtype) — ∩ the slab 0 ≤ x ≤ L, united
  with the end balls |p − (0|L) e1| < r of its round caps (t² + 2 b t + c = 0, b = (o − k)·d,
  c = |o − k|² − r², |d| = 1). A capsule is convex, so the union of the three pieces is one
  interval (min of the entries, max of the exits).
* **cone** (reducer; r(x) = r0 + k x, k = (r1 − r0)/L, both caps open): the nappe
  ρ² < (r0 + k x)² with its apex at x = −r0/k (the cone's own apex, Eberly's line–cone quadratic
  ``(d_y² + d_z² − k² d_x²) t² + 2(o_y d_y + o_z d_z − k g d_x) t + o_y² + o_z² − g² = 0``, g = r0 + k o_x,
  the coefficients of ``rays.ray_cone``) ∩ the slab. The slab holds the true nappe only (r0 + k x > 0 there), and
  the frustum is convex: one interval.
* **box** (channel): the slab method on the three axes |y| < w/2, |z| < h/2, 0 < x < L (open and
  flat ends both bound the box at its end planes; an open end continues into the next box).
* **arc** (bend radius R, tube radius r, angle θ < π; origin at the bend centre, bend plane x–y):
  the swept tube {dist(p, arc) < r} = (torus ∩ wedge) ∪ (end balls). Torus interior
  (ρ − R)² + z² < r², ρ = √(x² + y²), ⟺ g(t) = (|p|² + R² − r²)² − 4R²ρ² < 0 (the second factor
  (ρ + R)² + z² − r² of the factorisation is > 0 for R > r). With the ray origin moved to its point of
  closest approach to the bend centre, o' = o + t₀ d, t₀ = −o·d, and t = t₀ + s, g is the *depressed*
  quartic ``s⁴ + p s² + q s + ρ₀`` with p = 2K − 4R² f, q = −8R² (o'_x d_x + o'_y d_y),
  ρ₀ = K² − 4R²(o'_x² + o'_y²), K = |o'|² + R² − r², f = d_x² + d_y² (lengths scaled by 1/R). It is
  solved in closed form by Descartes' factorisation g = (s² + u s + α)(s² − u s + β), u² = y a
  positive root of the resolvent ``y³ + 2p y² + (p² − 4ρ₀) y − q² = 0`` (Cardano's formula, with the
  cube root by a bit-level first guess and three Halley steps, and in the three-real-root case
  Viète's 2√(−P/3) cos(φ/3) with cos(arccos(x)/3) evaluated as a Chebyshev series in √((1 + x)/2),
  fitted once at import to 1e-9 — XLA's scalar ``cbrt``/``arccos``/``cos`` would cost ~10 ms per
  frame — then two Newton steps on the undepressed resolvent, which also undo the cancellation of
  y = w − a/3 when y ≪ |a|), α, β = (p + y ∓ q/u)/2, a biquadratic when u → 0; each root of g gets
  one Newton step.
  g < 0 on (s₁, s₂) ∪ (s₃, s₄) of the sorted real roots (each factor is a monic quadratic, negative
  only between its roots, and g < 0 where exactly one is). The wedge between the start and end radials
  is y ≥ 0 ∩ x sin θ − y cos θ ≥ 0 (convex for θ ≤ π, the sector test of geometry.py); the end balls
  are the round caps every arc has.
  Why not sphere tracing: from inside a tube the sphere-tracing step shrinks by (1 − sin γ) per step
  at grazing angle γ, and the pipe walls are seen at grazing angles of a few degrees (hundreds of
  steps); the closed-form quartic costs a fixed ~40 operations and is exact. Its conditioning is
  that of the geometry: a ray tangent to the tube has a double root (a vanishing interval).

The candidate primitives are chosen on the host per frame (:func:`select_scene`): every primitive
whose region comes within ``view_range`` of the camera centre (−clearance ≤ view_range; the
clearance is exact outside convex pieces and a lower bound of the distance otherwise, so no needed
primitive is left out), grouped by kind and padded to a static :class:`SceneCapacity` (one compile per
capacity and image size, none across poses). A hit farther than ``view_range`` may be missing a
primitive beyond the selection; it is reported as no hit (``primitive = −1``, NaN point, no light).
Speed (XLA on one CPU core). The kernel is written on component arrays in each primitive's frame:
the same algebra on (..., 3) vectors (``rays.ray_cylinder``) costs 8 ms per frame (reductions over a
length-3 axis), 15× the component form. The frame is processed in tiles of a few rows
(``lax.map``) so that the buffers XLA materialises — every ``sqrt``/``divide`` with two consumers
becomes one — stay in cache; stage boundaries are forced with a conditional (:func:`_materialise`,
XLA drops ``optimization_barrier`` before fusion and would otherwise re-evaluate cheap producers in
every consumer); padding slots and slots no ray ends on are skipped with ``lax.cond``; the chain is a
``while_loop`` that stops when no ray moves. The float dtype follows the bearings: float64 (default,
exact) or float32 (about twice as fast; the geometry is kept relative to the camera and to each
primitive's origin, and the resolvent root is refined, so hits stay within 3e-7 m of float64's).

Radiometry (per pixel, at the visible wall point x with outward unit normal n)
--------------------------------------------------------------------------------
For every projector (apex v, unit axis a, half-angle β, radiant intensity I₀ at the profile's peak,
profile P from ``mauv.perception.projector``), with r_p = |x − v|, ŵ = (x − v)/r_p:

* irradiance (inverse-square law and Lambert's cosine law; e.g. W. R. McCluney, *Introduction to
  Radiometry and Photometry*, Artech House, 1994):
  ``E = I₀ P(θ) cos i / r_p² · exp(−c (r_p − r_exit))``, cos θ = ŵ·a, cos i = max(ŵ·n, 0);
* water attenuation (Beer–Lambert) with the beam attenuation coefficient c = a_w + c_turbidity:
  pure water a_w = 0.0092 m⁻¹ at 450 nm (R. M. Pope, E. S. Fry, "Absorption spectrum (380–700 nm) of
  pure water. II. Integrating cavity measurements", Appl. Opt. 36(33), 8710–8723, 1997: 0.00922 m⁻¹
  at 450 nm), plus ``turbidity_per_m`` (scattering + particulate absorption; typically ~0.05 m⁻¹ in
  clear water, ~1 m⁻¹ in turbid harbour water). Scattered light is counted as lost (no in-scatter,
  no veiling glare); r_exit = ``exit_distance`` (the path inside the optics is not water);
* optional shadows (``Optics.shadows``): the ray v → x is cast through the same union; x is lit only
  if that ray leaves the water no earlier than r_p − 1 µm;
* Lambertian wall radiance (J. H. Lambert, *Photometria*, 1760; McCluney): ``L = ρ E / π``
  [W/(m² sr)], reflectance ρ
  (``wall_reflectance``), summed over the projectors;
* at the camera, attenuated along the line of sight t: ``L_c = L exp(−c t)`` (radiance is invariant
  along a ray in a lossless medium, so a pixel's signal does not fall with 1/t² itself);
* camera (signal electrons of a pixel looking at radiance L_c through a filter of transmission
  τ_f): ``e_s = k_sensor · τ_f · g_pix · L_c`` with ``k_sensor = t_exp · QE · A_pupil · Ω_pix / (h c/λ)``
  (e⁻ per W/(m² sr), the étendue A_pupil Ω_pix of the pixel times the photons per joule times the
  quantum efficiency: :func:`sensor_gain`) and the optional relative per-pixel gain map g_pix (H, W)
  (vignetting / cos⁴ / fisheye pixel-solid-angle variation; default 1);
* optical blur: a separable Gaussian PSF of std σ_px (truncated at ``blur_radius_px``, normalised,
  edge pixels replicated) applied to e_s (the optical image) before the photons are counted;
* expected electrons ``ē = blur(e_s) + e_ambient + e_dark``; photon shot noise: Poisson(ē)
  (``shot_noise = "poisson"``, exact, ``jax.random.poisson``, ~80 ms per frame) or its Gaussian
  approximation N(ē, ē) (``"gaussian"``, default: exact mean and variance; the Poisson skewness
  1/√ē is lost, < 10 % above 100 e⁻), clipped to [0, full well]; read noise N(0, σ_r²) e⁻;
  ADC: DN = round(e · gain + black level), clipped to [0, 2^bits − 1], 8 or 16 bit. The normal
  deviates come from the counter-based :func:`hash_normals` keyed by the ``jax.random`` key
  (``Optics.rng = "hash"``, default; 1.2 ms per frame) or from ``jax.random`` itself (``"threefry"``,
  4.8 ms).

Returned with the image (:class:`Frame`): the noise-free expected electrons, the wall irradiance
(W/m², before blur), the hit points (H, W, 3 NED), outward normals, ray distances and the world
primitive index of every pixel (−1: no hit / invalid bearing), so tests and the perception bench can
compare against truth.

Not modelled: the vehicle's own hull as an occluder of the camera or of the light (a fisheye beyond
90° at the nose sees the hull), inter-reflections between walls, refraction at windows (the lens
and projector optics are in contact with water, thesis §4.3), in-scatter and the volume glow of the
beams, lens flare, the sensor's pixel response non-uniformity.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mauv.core.pytree import pytree_dataclass, static_field
from mauv.perception import rays
from mauv.perception.projector import (
    LightCone,
    Projectors,
    WorldLight,
    cone_deviation,
    grid_profile_local,
    line_exponent,
    profile_from_cos,
    projectors_in_world,
)
from mauv.world import geometry as wg

PURE_WATER_ABSORPTION_450NM = 0.0092
"""m⁻¹: absorption of pure water at 450 nm (Pope & Fry 1997, Table 3: 0.00922 m⁻¹)."""
PLANCK = 6.62607015e-34  # J s (exact, SI 2019)
LIGHT_SPEED = 299_792_458.0  # m/s (exact)
CHAIN_EPS = 1e-9
"""m: gap bridged when chaining inside-intervals (two primitives meeting on a common end plane)."""
SHADOW_TOL = 1e-6
"""m: a wall point is lit when the light ray leaves the water no earlier than r_p − SHADOW_TOL."""
NO_HIT = -1


# ------------------------------------------------------------------------------ optics


@pytree_dataclass
class Optics:
    """Water, wall and camera radiometry of the renderer (module docstring for every equation).

    Leaves: ``water_absorption_per_m`` (a_w, m⁻¹), ``turbidity_per_m`` (m⁻¹), ``wall_reflectance`` ρ,
    ``filter_gain`` τ_f (band-pass transmission at the projector wavelength), ``k_sensor`` (e⁻ per
    W/(m² sr), :func:`sensor_gain`), ``ambient_e`` and ``dark_e`` (e⁻ per pixel and exposure),
    ``read_noise_e`` (e⁻ rms), ``full_well_e`` (e⁻), ``gain_dn_per_e`` (DN/e⁻), ``black_level_dn``
    (DN), ``blur_sigma_px`` (px). Static: ``bits`` (8 or 16), ``blur_radius_px`` (PSF half-width),
    ``shot_noise`` ("gaussian" | "poisson"), ``shadows`` (cast shadow rays), ``rng`` ("hash" |
    "threefry": the generator of the normal deviates, :func:`hash_normals` or ``jax.random``).
    """

    water_absorption_per_m: Any
    turbidity_per_m: Any
    wall_reflectance: Any
    filter_gain: Any
    k_sensor: Any
    ambient_e: Any
    dark_e: Any
    read_noise_e: Any
    full_well_e: Any
    gain_dn_per_e: Any
    black_level_dn: Any
    blur_sigma_px: Any
    bits: int = static_field(default=8)
    blur_radius_px: int = static_field(default=3)
    shot_noise: str = static_field(default="gaussian")
    shadows: bool = static_field(default=False)
    rng: str = static_field(default="hash")

    @property
    def attenuation_per_m(self):
        """Beam attenuation c = a_w + turbidity (m⁻¹)."""
        return self.water_absorption_per_m + self.turbidity_per_m


def sensor_gain(exposure_s: float, quantum_efficiency: float, pupil_diameter_m: float,
                pixel_solid_angle_sr: float, wavelength_nm: float) -> float:
    """k_sensor (e⁻ per W/(m² sr)) = t_exp · QE · A_pupil · Ω_pix / (h c / λ), A_pupil = π D²/4.

    The power a pixel collects from a surface of radiance L is L · A_pupil · Ω_pix (étendue, for a
    small pupil on the axis of the pixel's ray); each photon carries h c/λ."""
    for name, v in (("exposure_s", exposure_s), ("quantum_efficiency", quantum_efficiency), ("pupil_diameter_m", pupil_diameter_m),
                    ("pixel_solid_angle_sr", pixel_solid_angle_sr), ("wavelength_nm", wavelength_nm)):
        if not (math.isfinite(float(v)) and float(v) > 0.0):
            raise ValueError(f"sensor_gain: {name} = {v!r}: must be > 0")
    if quantum_efficiency > 1.0:
        raise ValueError(f"sensor_gain: quantum_efficiency = {quantum_efficiency!r}: allowed (0, 1]")
    photon = PLANCK * LIGHT_SPEED / (wavelength_nm * 1e-9)
    return exposure_s * quantum_efficiency * math.pi * pupil_diameter_m**2 / 4.0 * pixel_solid_angle_sr / photon


def make_optics(
    *,
    k_sensor: float,
    water_absorption_per_m: float = PURE_WATER_ABSORPTION_450NM,
    turbidity_per_m: float = 0.0,
    wall_reflectance: float = 0.5,
    filter_gain: float = 0.9,
    ambient_e: float = 0.0,
    dark_e: float = 0.0,
    read_noise_e: float = 3.0,
    full_well_e: float = 10_000.0,
    gain_dn_per_e: float | None = None,
    black_level_dn: float = 0.0,
    blur_sigma_px: float = 0.7,
    bits: int = 8,
    blur_radius_px: int | None = None,
    shot_noise: str = "gaussian",
    shadows: bool = False,
    rng: str = "hash",
) -> Optics:
    """A validated :class:`Optics`. ``gain_dn_per_e`` defaults to full scale at the full well
    ((2^bits − 1)/full_well); ``blur_radius_px`` to ⌈3σ⌉. ``ValueError`` names the field, value and
    the allowed range. Defaults (assumed, typical of a small CMOS sensor behind a 450 nm band-pass):
    ρ = 0.5 (grey PVC), τ_f = 0.9, read noise 3 e⁻, full well 10 000 e⁻, PSF σ 0.7 px."""
    def check(name, v, lo, hi, lo_open=False):
        v = float(v)
        ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
        if not ok:
            raise ValueError(f"optics: {name} = {v!r}: allowed {'(' if lo_open else '['}{lo:g}, {hi:g}]")
        return np.float64(v)

    if bits not in (8, 16):
        raise ValueError(f"optics: bits = {bits!r}: allowed 8 or 16")
    if shot_noise not in ("gaussian", "poisson"):
        raise ValueError(f"optics: shot_noise = {shot_noise!r}: allowed 'gaussian' or 'poisson'")
    if rng not in ("hash", "threefry"):
        raise ValueError(f"optics: rng = {rng!r}: allowed 'hash' or 'threefry'")
    sigma = check("blur_sigma_px", blur_sigma_px, 0.0, 20.0)
    radius = int(math.ceil(3.0 * float(sigma))) if blur_radius_px is None else int(blur_radius_px)
    if not 0 <= radius <= 60:
        raise ValueError(f"optics: blur_radius_px = {blur_radius_px!r}: allowed 0..60")
    full = check("full_well_e", full_well_e, 0.0, 1e9, lo_open=True)
    gain = (2**bits - 1) / float(full) if gain_dn_per_e is None else gain_dn_per_e
    return Optics(
        water_absorption_per_m=check("water_absorption_per_m", water_absorption_per_m, 0.0, 100.0),
        turbidity_per_m=check("turbidity_per_m", turbidity_per_m, 0.0, 100.0),
        wall_reflectance=check("wall_reflectance", wall_reflectance, 0.0, 1.0),
        filter_gain=check("filter_gain", filter_gain, 0.0, 1.0),
        k_sensor=check("k_sensor", k_sensor, 0.0, 1e30),
        ambient_e=check("ambient_e", ambient_e, 0.0, 1e9),
        dark_e=check("dark_e", dark_e, 0.0, 1e9),
        read_noise_e=check("read_noise_e", read_noise_e, 0.0, 1e6),
        full_well_e=full,
        gain_dn_per_e=check("gain_dn_per_e", gain, 0.0, 1e6, lo_open=True),
        black_level_dn=check("black_level_dn", black_level_dn, 0.0, 2**bits - 1),
        blur_sigma_px=sigma,
        bits=int(bits), blur_radius_px=radius, shot_noise=shot_noise, shadows=bool(shadows), rng=rng,
    )


# ------------------------------------------------------------------------------ scene


@dataclasses.dataclass(frozen=True)
class SceneCapacity:
    """Static number of candidate slots per primitive kind (the compiled kernel's shape)."""

    straight: int = 0
    arc: int = 0
    cone: int = 0
    box: int = 0

    def __post_init__(self):
        for k in wg.KINDS:
            v = getattr(self, k)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"scene capacity: {k} = {v!r}: must be an integer >= 0")
        if self.total == 0:
            raise ValueError("scene capacity: at least one slot is needed")

    @property
    def total(self) -> int:
        return self.straight + self.arc + self.cone + self.box


@pytree_dataclass
class Slots:
    """Candidate primitives of one kind (K slots): the fields of their rows of the world table
    (``mauv.world.geometry``), ``valid`` (False for padding) and ``index`` (world primitive index)."""

    origin: Any
    e1: Any
    e2: Any
    e3: Any
    length: Any
    r0: Any
    slope: Any
    half_width: Any
    half_height: Any
    bend_radius: Any
    cos_angle: Any
    sin_angle: Any
    cap0: Any
    cap1: Any
    valid: Any
    index: Any

    @property
    def n(self) -> int:
        return int(np.shape(self.length)[0])


_SLOT_FIELDS = ("origin", "e1", "e2", "e3", "length", "r0", "slope", "half_width", "half_height",
                "bend_radius", "cos_angle", "sin_angle", "cap0", "cap1")


@pytree_dataclass
class Scene:
    """The candidate primitives of one frame, grouped by kind (static capacity) + ``view_range`` (m)."""

    straight: Slots
    arc: Slots
    cone: Slots
    box: Slots
    view_range: Any

    def slots(self):
        return (("straight", self.straight), ("arc", self.arc), ("cone", self.cone), ("box", self.box))


def _slots(geom: wg.WorldGeometry, chosen: list[int], capacity: int, kind_code: int) -> Slots:
    rows = geom.rows
    kinds = np.asarray(rows.kind).astype(int)
    pad = chosen[0] if chosen else (int(np.flatnonzero(kinds == kind_code)[0]) if np.any(kinds == kind_code) else 0)
    idx = list(chosen) + [pad] * (capacity - len(chosen))
    sel = np.asarray(idx, dtype=int)
    fields = {f: np.asarray(getattr(rows, f))[sel].astype(float) for f in _SLOT_FIELDS}
    return Slots(
        **fields,
        valid=np.arange(capacity) < len(chosen),
        index=np.where(np.arange(capacity) < len(chosen), sel, NO_HIT).astype(np.int32),
    )


def _exterior_distance(geom: wg.WorldGeometry, points) -> np.ndarray:
    """−clearance of every point (N, 3) to every primitive (N, P) (a lower bound of the distance)."""
    return -np.asarray(wg.primitive_clearances(geom, np.asarray(points, dtype=float))["clearance"])


def scene_capacity(geom: wg.WorldGeometry, view_range: float, spacing: float = 0.05) -> SceneCapacity:
    """The smallest :class:`SceneCapacity` that holds, for every camera position in the water, all
    primitives within ``view_range`` (m) of it.

    Sampled along every centerline every ``spacing`` m; a camera is within the local radius r of a
    centerline sample and within spacing/2 of one along it, and distances are 1-Lipschitz, so counting
    the primitives within view_range + r_max + spacing of the samples is conservative.
    """
    if not (math.isfinite(view_range) and view_range > 0.0):
        raise ValueError(f"scene_capacity: view_range = {view_range!r}: must be > 0 (m)")
    rows = geom.rows
    kinds = np.asarray(rows.kind).astype(int)
    pts = []
    r_max = 0.0
    for i in range(geom.n_primitives):
        L = float(rows.length[i])
        s = np.linspace(0.0, L, max(2, int(math.ceil(L / spacing)) + 1))
        o, e1, e2 = np.asarray(rows.origin[i]), np.asarray(rows.e1[i]), np.asarray(rows.e2[i])
        if kinds[i] == wg.ARC:
            R = float(rows.bend_radius[i])
            phi = s / R
            pts.append(o + R * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2))
        else:
            pts.append(o + s[:, None] * e1)
        r_max = max(r_max, float(rows.r0[i]), float(rows.r0[i] + rows.slope[i] * L),
                    float(math.hypot(rows.half_width[i], rows.half_height[i])))
    pts = np.concatenate(pts)
    reach = view_range + r_max + spacing
    counts = {k: 0 for k in wg.KINDS}
    for chunk in np.array_split(pts, max(1, len(pts) // 4000)):
        near = _exterior_distance(geom, chunk) <= reach  # (n, P)
        for code, k in enumerate(wg.KINDS):
            counts[k] = max(counts[k], int(near[:, kinds == code].sum(axis=1).max(initial=0)))
    return SceneCapacity(**counts)


def select_scene(geom: wg.WorldGeometry, centre, view_range: float, capacity: SceneCapacity) -> Scene:
    """Candidate primitives for a camera at ``centre`` (NED, m): those within ``view_range`` (m),
    grouped by kind and padded to ``capacity`` (host-side, NumPy). ``ValueError`` if a kind needs more
    slots than the capacity gives (raise the capacity, see :func:`scene_capacity`, or lower view_range)."""
    centre = np.asarray(centre, dtype=float).reshape(3)
    if not np.all(np.isfinite(centre)):
        raise ValueError(f"select_scene: centre = {centre.tolist()}: must be finite")
    if not (math.isfinite(view_range) and view_range > 0.0):
        raise ValueError(f"select_scene: view_range = {view_range!r}: must be > 0 (m)")
    dist = _exterior_distance(geom, centre[None])[0]
    kinds = np.asarray(geom.rows.kind).astype(int)
    out = {}
    for code, k in enumerate(wg.KINDS):
        chosen = [int(i) for i in np.flatnonzero((kinds == code) & (dist <= view_range))]
        chosen.sort(key=lambda i: dist[i])
        cap = getattr(capacity, k)
        if len(chosen) > cap:
            raise ValueError(
                f"select_scene: {len(chosen)} {k} primitives lie within view_range = {view_range:g} m of the camera at "
                f"{np.round(centre, 4).tolist()}, capacity.{k} = {cap}; raise the capacity (scene_capacity) or lower view_range"
            )
        out[k] = _slots(geom, chosen, cap, code)
    return Scene(**out, view_range=np.float64(view_range))


# ------------------------------------------------------------------------------ math helpers

_EMPTY_LO = math.inf
_EMPTY_HI = -math.inf


def _chain_eps(dt):
    """Gap bridged when chaining (m): CHAIN_EPS in float64, 2e-6 m in float32 (≈ 30 ulp at 1 m)."""
    return CHAIN_EPS if dt == jnp.float64 else 2e-6


def _normalise(lo, hi):
    """(lo, hi) with empty intervals (lo ≥ hi) as (+∞, −∞)."""
    ok = lo < hi
    return jnp.where(ok, lo, _EMPTY_LO), jnp.where(ok, hi, _EMPTY_HI)


def _intersect(a, b):
    return _normalise(jnp.maximum(a[0], b[0]), jnp.minimum(a[1], b[1]))


def _union_convex(*parts):
    """Union of overlapping/touching intervals of one convex region: (min lo, max hi)."""
    lo = functools.reduce(jnp.minimum, [p[0] for p in parts])
    hi = functools.reduce(jnp.maximum, [p[1] for p in parts])
    return lo, hi


def _safe_inv(x):
    tiny = jnp.finfo(x.dtype).tiny
    return 1.0 / jnp.where(jnp.abs(x) > tiny, x, jnp.where(x >= 0.0, tiny, -tiny))


def _slab(lo_rel, hi_rel, d):
    """Ray parameters inside a slab along one local axis: lo_rel = lo − o, hi_rel = hi − o (scalars,
    already relative to the origin), d the direction component (array)."""
    inv = _safe_inv(d)
    a, b = lo_rel * inv, hi_rel * inv
    return jnp.minimum(a, b), jnp.maximum(a, b)


def _quadratic(A, Bh, C):
    """Real roots ``(lo, hi, real)`` of A t² + 2 Bh t + C = 0 in the cancellation-free form
    q = −(Bh + sign(Bh)√(Bh² − AC)), t = q/A and C/q (Press et al., Numerical Recipes §5.6; the same
    form as ``rays.solve_quadratic``, leaner for the per-pixel kernel: half-B, no linear fallback
    (its callers keep A away from 0), and the EMPTY interval (+∞, −∞) for non-real roots that the
    union chain needs, where ``solve_quadratic`` returns (+∞, +∞)). Non-real: (+∞, −∞, False)."""
    disc = Bh * Bh - A * C
    real = disc >= 0.0
    q = -(Bh + jnp.where(Bh >= 0.0, 1.0, -1.0) * jnp.sqrt(jnp.where(real, disc, 0.0)))
    r1 = q / A
    r2 = C / jnp.where(q != 0.0, q, 1.0)
    r2 = jnp.where(q != 0.0, r2, r1)
    return jnp.where(real, jnp.minimum(r1, r2), _EMPTY_LO), jnp.where(real, jnp.maximum(r1, r2), _EMPTY_HI), real


def _ball(b, c):
    """t² + 2 b t + c < 0 (unit direction): the inside of a ball, b = (o − k)·d, c = |o − k|² − r²."""
    disc = b * b - c
    ok = disc > 0.0
    sq = jnp.sqrt(jnp.where(ok, disc, 0.0))
    return jnp.where(ok, -b - sq, _EMPTY_LO), jnp.where(ok, -b + sq, _EMPTY_HI)


def _halfspace(no, nd):
    """Ray parameters with n·(o + t d) ≥ 0, given n·o (scalar) and n·d (array)."""
    t = -no * _safe_inv(nd)
    lo = jnp.where(nd > 0.0, t, jnp.where((nd < 0.0) | (no >= 0.0), -math.inf, math.inf))
    hi = jnp.where(nd < 0.0, t, jnp.where((nd > 0.0) | (no >= 0.0), math.inf, -math.inf))
    return lo, hi


def _cheb_fit_cos_third():
    """Chebyshev coefficients (on ξ ∈ [0, 1]) of cos(⅔ arccos ξ) = cos(arccos(x)/3), ξ = √((1 + x)/2).

    Analytic on [0, 1] (its nearest singularity is the branch point ξ = −1), so the series converges
    like (3 + √8)^−n: degree 12 gives 1e-9, and the two Newton steps on the resolvent that follow
    (quadratic convergence) take the root to the rounding level (tested)."""
    cheb = np.polynomial.chebyshev.Chebyshev.interpolate(
        lambda xi: np.cos(2.0 / 3.0 * np.arccos(np.clip(xi, -1.0, 1.0))), 12, domain=[0.0, 1.0]
    )
    return tuple(float(c) for c in cheb.coef)


_COS_THIRD = _cheb_fit_cos_third()


def _cos_third(xi):
    """cos(⅔ arccos ξ) for ξ ∈ [0, 1] by Clenshaw's recurrence on the fitted series."""
    z = 2.0 * xi - 1.0
    b1 = jnp.zeros_like(z)
    b2 = jnp.zeros_like(z)
    for c in _COS_THIRD[:0:-1]:
        b1, b2 = 2.0 * z * b1 - b2 + c, b1
    return z * b1 - b2 + _COS_THIRD[0]


def _cbrt_pos(x):
    """Cube root of x ≥ 0 without libm: the bits of x (IEEE 754: ≈ 2^52 (log2 x + 1023) for float64)
    divided by 3 plus ⅔ of the exponent bias give a first guess within 6 %, then three Halley steps
    y ← y (y³ + 2x)/(2y³ + x) (cubic convergence) reach the rounding level."""
    dt = x.dtype
    if dt == jnp.float64:
        ib, bias = jnp.int64, np.int64(1023 * (1 << 52) * 2 // 3)
    else:
        ib, bias = jnp.int32, np.int32(127 * (1 << 23) * 2 // 3)
    xs = jnp.maximum(x, jnp.finfo(dt).tiny)
    y = jax.lax.bitcast_convert_type(jax.lax.bitcast_convert_type(xs, ib) // 3 + bias, dt)
    for _ in range(3):
        y3 = y * y * y
        y = y * ((y3 + 2.0 * xs) / (2.0 * y3 + xs))
    return jnp.where(x > 0.0, y, 0.0)


def _quartic_negative(p, q, r):
    """Intervals where s⁴ + p s² + q s + r < 0: ((lo1, hi1), (lo2, hi2)) (module docstring)."""
    p, q, r = _materialise((p, q, r))
    a = 2.0 * p
    b = p * p - 4.0 * r
    c = -q * q
    P = b - a * a / 3.0
    Q = 2.0 * a * a * a / 27.0 - a * b / 3.0 + c
    disc = 0.25 * Q * Q + P * P * P / 27.0
    # one real root (Cardano, cancellation-free): w = u − P/(3u)
    sgn = jnp.where(Q >= 0.0, -1.0, 1.0)
    u = sgn * _cbrt_pos(0.5 * jnp.abs(Q) + jnp.sqrt(jnp.maximum(disc, 0.0)))
    w1 = u - P / (3.0 * jnp.where(u != 0.0, u, 1.0))
    # three real roots (Viète): the largest, 2 m cos(φ/3), cos φ = (−Q/2)/m³, m = √(−P/3)
    m = jnp.sqrt(jnp.maximum(-P / 3.0, 0.0))
    m3 = m * m * m
    x = jnp.clip(-0.5 * Q / jnp.where(m3 > 0.0, m3, 1.0), -1.0, 1.0)
    w3 = 2.0 * m * _cos_third(jnp.sqrt(0.5 * (1.0 + x)))
    y = jnp.maximum(jnp.where(disc > 0.0, w1, w3) - a / 3.0, 0.0)
    # y = w − a/3 cancels when y ≪ |a| (a ray whose real roots nearly sum to zero); two Newton steps
    # on the undepressed resolvent h(y) = ((y + a) y + b) y + c restore its relative precision
    for _ in range(2):
        h = ((y + a) * y + b) * y + c
        dh = (3.0 * y + 2.0 * a) * y + b
        y = jnp.where(dh > 0.0, jnp.maximum(y - h / jnp.where(dh > 0.0, dh, 1.0), 0.0), y)
    y = _materialise(y)
    # Descartes: (s² + u s + α)(s² − u s + β), α, β = (p + y ∓ q/u)/2
    uu = jnp.sqrt(y)
    small = y < (1e-12 if y.dtype == jnp.float64 else 1e-6)
    q_u = q / jnp.where(small, 1.0, uu)
    alpha = 0.5 * (p + y - q_u)
    beta = 0.5 * (p + y + q_u)
    d1 = 0.25 * y - alpha
    d2 = 0.25 * y - beta
    # biquadratic (q → 0, y → 0): (s² − z2)(s² − z1), z = (−p ± √(p² − 4r))/2
    db = p * p - 4.0 * r
    sqb = jnp.sqrt(jnp.maximum(db, 0.0))
    z2 = 0.5 * (-p + sqb)
    z1 = 0.5 * (-p - sqb)
    sq1 = jnp.sqrt(jnp.maximum(jnp.where(small, z2, d1), 0.0))
    sq2 = jnp.sqrt(jnp.maximum(jnp.where(small, z1, d2), 0.0))
    c1 = jnp.where(small, 0.0, -0.5 * uu)
    c2 = jnp.where(small, 0.0, 0.5 * uu)
    real1 = jnp.where(small, (db >= 0.0) & (z2 >= 0.0), d1 >= 0.0)
    real2 = jnp.where(small, (db >= 0.0) & (z1 >= 0.0), d2 >= 0.0)

    def polish(s):
        g = ((s * s + p) * s + q) * s + r
        dg = (4.0 * s * s + 2.0 * p) * s + q
        step = g / jnp.where(dg != 0.0, dg, 1.0)
        return jnp.where((dg != 0.0) & (jnp.abs(step) < 1e-3), s - step, s)

    a1, a2 = polish(c1 - sq1), polish(c1 + sq1)
    b1, b2 = polish(c2 - sq2), polish(c2 + sq2)
    a1, a2, b1, b2, real1, real2 = _materialise((a1, a2, b1, b2, real1, real2))
    a1, a2 = jnp.minimum(a1, a2), jnp.maximum(a1, a2)
    b1, b2 = jnp.minimum(b1, b2), jnp.maximum(b1, b2)
    # both real: the sorted roots pair up (symmetric difference of the two factors' intervals)
    s1, s4 = jnp.minimum(a1, b1), jnp.maximum(a2, b2)
    m1, m2 = jnp.maximum(a1, b1), jnp.minimum(a2, b2)
    s2, s3 = jnp.minimum(m1, m2), jnp.maximum(m1, m2)
    both = real1 & real2
    lo1 = jnp.where(both, s1, jnp.where(real1, a1, jnp.where(real2, b1, _EMPTY_LO)))
    hi1 = jnp.where(both, s2, jnp.where(real1, a2, jnp.where(real2, b2, _EMPTY_HI)))
    lo2 = jnp.where(both, s3, _EMPTY_LO)
    hi2 = jnp.where(both, s4, _EMPTY_HI)
    return (lo1, hi1), (lo2, hi2)


def _materialise(tree):
    """Force XLA to store the arrays of ``tree`` before their consumers are computed.

    XLA on CPU fuses element-wise producers into every consumer kernel (re-evaluating them) and drops
    ``optimization_barrier`` before fusion; a conditional on a run-time predicate cannot be removed,
    and its outputs are buffers. The predicate ``x == x`` of one element (false only for NaN) cannot
    be folded; both branches return the same values.
    """
    first = jnp.ravel(jax.tree_util.tree_leaves(tree)[0])[0]
    return jax.lax.cond(first == first, lambda t: t, lambda t: jax.tree_util.tree_map(lambda a: a + jnp.zeros((), a.dtype), t), tree)


# ------------------------------------------------------------------------------ intervals


def _local(s: Slots, k: int, o, dw):
    """Ray origin (float64 scalars) and direction (arrays, their dtype) of slot k in its frame."""
    dt = dw[0].dtype
    rel = jnp.asarray(o, jnp.float64) - s.origin[k]
    E = (s.e1[k], s.e2[k], s.e3[k])
    ol = tuple(rel[0] * e[0] + rel[1] * e[1] + rel[2] * e[2] for e in E)
    dl = tuple(e[0].astype(dt) * dw[0] + e[1].astype(dt) * dw[1] + e[2].astype(dt) * dw[2] for e in E)
    return ol, dl


def _straight_interval(s: Slots, k, ol, dl):
    dt = dl[0].dtype
    ox, oy, oz = ol
    dx, dy, dz = dl
    r, L = s.r0[k], s.length[k]
    cy, cz = oy.astype(dt), oz.astype(dt)
    A = dy * dy + dz * dz
    Bh = cy * dy + cz * dz
    C = (oy * oy + oz * oz - r * r).astype(dt)
    along = A <= (1e-24 if dt == jnp.float64 else 1e-12)
    lo, hi, _ = _quadratic(jnp.where(along, 1.0, A), Bh, C)
    inside_axis = C < 0.0
    cyl = (jnp.where(along, jnp.where(inside_axis, -math.inf, _EMPTY_LO), lo),
           jnp.where(along, jnp.where(inside_axis, math.inf, _EMPTY_HI), hi))
    body = _intersect(cyl, _slab((-ox).astype(dt), (L - ox).astype(dt), dx))
    b0 = ox.astype(dt) * dx + cy * dy + cz * dz
    ball0 = _ball(b0, (ox * ox + oy * oy + oz * oz - r * r).astype(dt))
    ball1 = _ball((ox - L).astype(dt) * dx + cy * dy + cz * dz, ((ox - L) ** 2 + oy * oy + oz * oz - r * r).astype(dt))
    round0, round1 = s.cap0[k] == wg.ROUND, s.cap1[k] == wg.ROUND
    ball0 = (jnp.where(round0, ball0[0], _EMPTY_LO), jnp.where(round0, ball0[1], _EMPTY_HI))
    ball1 = (jnp.where(round1, ball1[0], _EMPTY_LO), jnp.where(round1, ball1[1], _EMPTY_HI))
    return [_union_convex(body, ball0, ball1)]


def _box_interval(s: Slots, k, ol, dl):
    dt = dl[0].dtype
    ox, oy, oz = ol
    dx, dy, dz = dl
    hw, hh, L = s.half_width[k], s.half_height[k], s.length[k]
    iv = _intersect(_slab((-ox).astype(dt), (L - ox).astype(dt), dx), _slab((-hw - oy).astype(dt), (hw - oy).astype(dt), dy))
    return [_intersect(iv, _slab((-hh - oz).astype(dt), (hh - oz).astype(dt), dz))]


def _cone_interval(s: Slots, k, ol, dl):
    dt = dl[0].dtype
    ox, oy, oz = ol
    dx, dy, dz = dl
    kk, r0 = s.slope[k], s.r0[k]
    g = r0 + kk * ox
    kc = kk.astype(dt)
    A = dy * dy + dz * dz - kc * kc * dx * dx
    Bh = oy.astype(dt) * dy + oz.astype(dt) * dz - (kk * g).astype(dt) * dx
    C = (oy * oy + oz * oz - g * g).astype(dt)
    linear = jnp.abs(A) <= (1e-12 if dt == jnp.float64 else 1e-6)
    lo, hi, real = _quadratic(jnp.where(linear, 1.0, A), Bh, C)
    pos = A > 0.0
    # A > 0: between the roots; A < 0: outside them (the two nappes), or everywhere if no real root
    p1 = (jnp.where(pos, lo, -math.inf), jnp.where(pos, hi, jnp.where(real, lo, math.inf)))
    p2 = (jnp.where(pos | ~real, _EMPTY_LO, hi), jnp.where(pos | ~real, _EMPTY_HI, math.inf))
    # (near-)linear: 2 Bh t + C < 0, a half-line
    t_lin = -C * _safe_inv(2.0 * Bh)
    l_lo = jnp.where(Bh > 0.0, -math.inf, jnp.where(Bh < 0.0, t_lin, jnp.where(C < 0.0, -math.inf, _EMPTY_LO)))
    l_hi = jnp.where(Bh > 0.0, t_lin, jnp.where(Bh < 0.0, math.inf, jnp.where(C < 0.0, math.inf, _EMPTY_HI)))
    p1 = (jnp.where(linear, l_lo, p1[0]), jnp.where(linear, l_hi, p1[1]))
    p2 = (jnp.where(linear, _EMPTY_LO, p2[0]), jnp.where(linear, _EMPTY_HI, p2[1]))
    slab = _slab((-ox).astype(dt), (s.length[k] - ox).astype(dt), dx)
    return [_union_convex(_intersect(p1, slab), _intersect(p2, slab))]


def _arc_intervals(s: Slots, k, ol, dl):
    dt = dl[0].dtype
    ox, oy, oz = ol
    dx, dy, dz = dl
    R, r = s.bend_radius[k], s.r0[k]
    ca, sa = s.cos_angle[k], s.sin_angle[k]
    # torus, lengths scaled by 1/R, origin moved to the closest approach to the bend centre
    sx, sy, sz = (ox / R).astype(dt), (oy / R).astype(dt), (oz / R).astype(dt)
    rs2 = ((r / R) ** 2).astype(dt)
    b = sx * dx + sy * dy + sz * dz
    t0 = -b
    px, py, pz = sx + t0 * dx, sy + t0 * dy, sz + t0 * dz
    K = px * px + py * py + pz * pz + 1.0 - rs2
    f = dx * dx + dy * dy
    e = px * dx + py * dy
    rho2 = px * px + py * py
    (l1, h1), (l2, h2) = _quartic_negative(2.0 * K - 4.0 * f, -8.0 * e, K * K - 4.0 * rho2)
    Rc = R.astype(dt)
    tor1 = _normalise(Rc * (t0 + l1), Rc * (t0 + h1))
    tor2 = _normalise(Rc * (t0 + l2), Rc * (t0 + h2))
    wedge = _intersect(_halfspace(oy.astype(dt), dy),
                       _halfspace((ox * sa - oy * ca).astype(dt), sa.astype(dt) * dx - ca.astype(dt) * dy))
    bs = ox.astype(dt) * dx + oy.astype(dt) * dy + oz.astype(dt) * dz
    ball0 = _ball(bs - Rc * dx, ((ox - R) ** 2 + oy * oy + oz * oz - r * r).astype(dt))
    ball1 = _ball(bs - Rc * (ca.astype(dt) * dx + sa.astype(dt) * dy),
                  ((ox - R * ca) ** 2 + (oy - R * sa) ** 2 + oz * oz - r * r).astype(dt))
    return [_intersect(tor1, wedge), _intersect(tor2, wedge), ball0, ball1]


_INTERVALS = {"straight": _straight_interval, "arc": _arc_intervals, "cone": _cone_interval, "box": _box_interval}
_N_INTERVALS = {"straight": 1, "arc": 4, "cone": 1, "box": 1}


def _normal_local(kind: str, s: Slots, k, x, y, z):
    """Outward unit wall normal (local frame) of slot k at the local point (x, y, z) on its surface
    (−∇ of the primitive's clearance, as in ``mauv.world.geometry``)."""
    dt = x.dtype
    if kind == "straight":
        gx, gy, gz = x - jnp.clip(x, 0.0, s.length[k].astype(dt)), y, z
    elif kind == "cone":
        rho = jnp.sqrt(y * y + z * z)
        inv = 1.0 / jnp.where(rho > 0.0, rho, 1.0)
        gx, gy, gz = jnp.full_like(x, -s.slope[k].astype(dt)), y * inv, z * inv  # ∝ (−k, ρ̂)
    elif kind == "box":
        hw, hh, L = (v.astype(dt) for v in (s.half_width[k], s.half_height[k], s.length[k]))
        qy, qz = jnp.abs(y) - hw, jnp.abs(z) - hh
        qx0 = jnp.where(s.cap0[k] == wg.FLAT, -x, -math.inf)
        qx1 = jnp.where(s.cap1[k] == wg.FLAT, x - L, -math.inf)
        best = jnp.maximum(jnp.maximum(qy, qz), jnp.maximum(qx0, qx1))
        on_y = qy >= best
        on_z = (qz >= best) & ~on_y
        on_x0 = (qx0 >= best) & ~on_y & ~on_z
        on_x1 = ~on_y & ~on_z & ~on_x0
        gx = jnp.where(on_x0, -1.0, jnp.where(on_x1, 1.0, 0.0)).astype(dt)
        gy = jnp.where(on_y, jnp.where(y >= 0.0, 1.0, -1.0), 0.0).astype(dt)
        gz = jnp.where(on_z, jnp.where(z >= 0.0, 1.0, -1.0), 0.0).astype(dt)
    else:  # arc: from the nearest centerline point
        R, ca, sa = (v.astype(dt) for v in (s.bend_radius[k], s.cos_angle[k], s.sin_angle[k]))
        rxy = jnp.sqrt(x * x + y * y)
        inv = 1.0 / jnp.where(rxy > 0.0, rxy, 1.0)
        in_sector = (y >= 0.0) & (x * sa - y * ca >= 0.0)
        to_start = x >= x * ca + y * sa
        cx = jnp.where(in_sector, R * x * inv, jnp.where(to_start, R, R * ca))
        cy = jnp.where(in_sector, R * y * inv, jnp.where(to_start, 0.0, R * sa))
        gx, gy, gz = x - cx, y - cy, z
    n = jnp.sqrt(gx * gx + gy * gy + gz * gz)
    inv = 1.0 / jnp.where(n > 0.0, n, 1.0)
    return gx * inv, gy * inv, gz * inv


@pytree_dataclass
class Trace:
    """First wall hit along rays: ``t`` (m; 0 where the origin is not in the water), ``slot`` (the
    scene slot hit, −1 none), ``primitive`` (world index, −1 none), ``inside`` (origin in the water)."""

    t: Any
    slot: Any
    primitive: Any
    inside: Any


def _intervals(scene: Scene, origin, dw):
    """All inside-intervals of the rays (lists of lo, hi arrays and their slot ids) and the world index
    of every slot. A padding slot costs nothing at run time (``lax.cond`` runs one branch)."""
    los, his, sids, index = [], [], [], []
    slot_id = 0
    for kind, s in scene.slots():
        fn, n_out = _INTERVALS[kind], _N_INTERVALS[kind]
        for k in range(s.n):

            def compute(k=k, s=s, fn=fn):
                ol, dl = _local(s, k, origin, dw)
                return fn(s, k, ol, dl)

            def empty():
                return [(jnp.full_like(dw[0], _EMPTY_LO), jnp.full_like(dw[0], _EMPTY_HI))] * n_out

            for lo, hi in jax.lax.cond(s.valid[k], compute, empty):
                los.append(lo)
                his.append(hi)
                sids.append(slot_id)
            index.append(s.index[k])
            slot_id += 1
    return los, his, sids, index


def trace(scene: Scene, origin, directions, max_chain: int | None = None) -> Trace:
    """Where rays from one ``origin`` (3,) NED leave the water, for unit ``directions`` — a tuple of
    three equally shaped arrays (NED components; their dtype is the compute dtype). Jittable.

    The chain (module docstring) runs in a ``lax.while_loop`` until no ray is extended — at most J
    steps for J intervals, which is exact; ``max_chain`` caps it lower (a ray still inside then keeps
    the last ``t`` and is counted as a hit there).
    """
    dw = tuple(jnp.asarray(c) for c in directions)
    los, his, sids, index = _intervals(scene, origin, dw)
    n_chain = len(los) if max_chain is None else min(int(max_chain), len(los))
    eps = _chain_eps(dw[0].dtype)
    t0 = jnp.zeros_like(dw[0])
    slot0 = jnp.full(dw[0].shape, -1, dtype=jnp.int32)

    def body(state):
        t, slot, _, it = state
        best, best_slot = t, slot
        for lo, hi, sid in zip(los, his, sids):
            ext = (lo <= t + eps) & (hi > best)
            best = jnp.where(ext, hi, best)
            best_slot = jnp.where(ext, sid, best_slot)
        return best, best_slot, jnp.any(best > t), it + 1

    def cond(state):
        return state[2] & (state[3] < n_chain)

    t, slot, _, _ = jax.lax.while_loop(cond, body, (t0, slot0, jnp.asarray(n_chain > 0), jnp.asarray(0)))
    primitive = jnp.full(dw[0].shape, NO_HIT, dtype=jnp.int32)
    for sid, idx in enumerate(index):
        primitive = jnp.where(slot == sid, idx, primitive)
    return Trace(t=t, slot=slot, primitive=primitive, inside=slot >= 0)


def _normals(scene: Scene, origin, dw, tr: Trace):
    """Outward unit normals (NED components) at the hit points of :func:`trace`; slots no ray ends on
    (padding, primitives out of sight) are skipped at run time."""
    dt = dw[0].dtype
    n = (jnp.zeros_like(tr.t),) * 3
    sid = 0
    for kind, s in scene.slots():
        for k in range(s.n):
            hit = tr.slot == sid

            def update(n, k=k, s=s, kind=kind, hit=hit):
                ol, dl = _local(s, k, origin, dw)
                x, y, z = (ol[i].astype(dt) + tr.t * dl[i] for i in range(3))
                g = _normal_local(kind, s, k, x, y, z)
                E = [e.astype(dt) for e in (s.e1[k], s.e2[k], s.e3[k])]
                return tuple(jnp.where(hit, g[0] * E[0][i] + g[1] * E[1][i] + g[2] * E[2][i], n[i]) for i in range(3))

            n = jax.lax.cond(jnp.any(hit), update, lambda n: n, n)
            sid += 1
    return n


# ------------------------------------------------------------------------------ render


@pytree_dataclass
class Frame:
    """One rendered frame. ``image`` (H, W) uint8/uint16 DN; ``signal`` (H, W) expected electrons
    (noise-free, blurred, incl. ambient and dark); ``irradiance`` (H, W) W/m² of the projectors on the
    visible wall point (before blur); ``hit`` (H, W, 3) NED m and ``normal`` (H, W, 3) outward unit
    wall normal (NaN where there is no hit); ``distance`` (H, W) m along the ray (NaN: no hit);
    ``primitive`` (H, W) int32 world primitive index (−1: no hit, invalid bearing, or beyond
    view_range). With ``ground_truth=False`` only ``image`` and ``signal`` are filled (others None)."""

    image: Any
    signal: Any
    irradiance: Any = None
    hit: Any = None
    normal: Any = None
    distance: Any = None
    primitive: Any = None


def _light_at(scene, light: WorldLight, optics: Optics, centre, rel, n, max_chain):
    """Σ over projectors of the wall irradiance E (W/m², module docstring) at the points
    centre + rel (rel: arrays relative to the camera centre, compute dtype) with unit normals n.

    A ring's Gaussian profile and the Beer–Lambert factor share one exponential, and 1/r is one
    ``rsqrt`` (the light costs ~1.5 ms per projector and frame in float64 on one core)."""
    dt = rel[0].dtype
    c = optics.attenuation_per_m.astype(dt)
    total = jnp.zeros_like(rel[0])
    centre = jnp.asarray(centre, jnp.float64)

    def one(apex, intensity, exit_distance, profile_fn):
        off = (centre - apex).astype(dt)  # camera centre relative to the apex (float64 difference)
        vx, vy, vz = rel[0] + off[0], rel[1] + off[1], rel[2] + off[2]
        r2 = vx * vx + vy * vy + vz * vz
        inv_r = jax.lax.rsqrt(jnp.where(r2 > 0.0, r2, 1.0))
        r = r2 * inv_r
        w = (vx * inv_r, vy * inv_r, vz * inv_r)
        cos_i = jnp.maximum(w[0] * n[0] + w[1] * n[1] + w[2] * n[2], 0.0)
        prof, log_prof = profile_fn(w)
        beer = -c * jnp.maximum(r - exit_distance.astype(dt), 0.0)
        E = intensity.astype(dt) * cos_i * inv_r * inv_r * (prof * jnp.exp(beer) if log_prof is None else jnp.exp(log_prof + beer))
        if optics.shadows:
            tr = trace(scene, apex, w, max_chain)
            E = jnp.where(tr.t >= r - SHADOW_TOL, E, 0.0)
        return E

    for i, kind in enumerate(light.kinds):
        a = light.axis[i].astype(dt)

        def cone_fn(w, a=a, i=i, kind=kind):
            cos_t = w[0] * a[0] + w[1] * a[1] + w[2] * a[2]
            half, width, soft = (v[i].astype(dt) for v in (light.half_angle, light.ring_width, light.edge_softness))
            if kind == "ring":  # the exponent, to share one exp with the attenuation
                sin_dev, front = cone_deviation(jnp, cos_t, half)
                return None, jnp.where(front, line_exponent(sin_dev, width), -jnp.inf)
            return profile_from_cos(jnp, cos_t, half, width, soft, kind), None

        total = total + one(light.apex[i], light.intensity_w_sr[i], light.exit_distance[i], cone_fn)
    g = light.grid
    if g is not None:
        def grid_fn(w):
            comps = [w[0] * e[0] + w[1] * e[1] + w[2] * e[2] for e in (g.ex.astype(dt), g.ey.astype(dt), g.ez.astype(dt))]
            return grid_profile_local(jnp, *comps, *(v.astype(dt) for v in (g.pitch, g.line_width, g.half_angle_x,
                                                                              g.half_angle_y, g.edge_softness))), None

        total = total + one(g.apex, g.intensity_w_sr, g.exit_distance, grid_fn)
    return total


def _blur(img, sigma, radius: int):
    """Separable Gaussian blur (std ``sigma`` px, taps ±radius, normalised, edges replicated)."""
    if radius == 0:
        return img
    k = jnp.arange(-radius, radius + 1, dtype=img.dtype)
    s = jnp.maximum(jnp.asarray(sigma, img.dtype), 1e-6)
    w = jnp.exp(-0.5 * (k / s) ** 2)
    w = w / jnp.sum(w)
    H, W = img.shape
    p = jnp.pad(_materialise(img), ((0, 0), (radius, radius)), mode="edge")
    out = _materialise(sum(w[j] * p[:, j : j + W] for j in range(2 * radius + 1)))
    p = jnp.pad(out, ((radius, radius), (0, 0)), mode="edge")
    return sum(w[j] * p[j : j + H, :] for j in range(2 * radius + 1))


def _fmix32(h):
    """MurmurHash3's 32-bit finaliser (A. Appleby, public domain): a bijection of uint32 with full
    avalanche (every input bit flips every output bit with probability ≈ ½)."""
    h = h ^ (h >> 16)
    h = h * jnp.uint32(0x85EBCA6B)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(0xC2B2AE35)
    return h ^ (h >> 16)


def hash_normals(key, shape, n_streams: int = 2):
    """``n_streams`` arrays of standard normal deviates (float32) from a counter-based generator.

    Two 32-bit key words are drawn from the ``jax.random`` key; every deviate is
    fmix32(fmix32(c ⊕ k0) ⊕ k1) of its counter c (stream-interleaved pixel index), mapped to a uniform
    u = (top 24 bits + ½)/2²⁴ ∈ (0, 1) and to N(0, 1) by z = √2 erf⁻¹(2u − 1) (so |z| ≤ 5.4).
    Stateless and jittable like jax.random, ~4× cheaper than threefry on CPU (1.2 vs 4.8 ms for the
    two deviates per pixel of a 640 × 480 frame); its moments, histogram and the correlation of
    neighbouring pixels are tested in ``tests/test_perception_render.py``.
    """
    k = jax.random.bits(key, (2,), jnp.uint32)
    n = int(np.prod(shape))
    if n * n_streams >= 2**32:
        raise ValueError(f"hash_normals: {n} × {n_streams} deviates exceed the 32-bit counter")
    c = jax.lax.iota(jnp.uint32, n * n_streams).reshape((n_streams,) + tuple(shape))
    h = _fmix32(_fmix32(c ^ k[0]) ^ k[1])
    u = ((h >> 8).astype(jnp.float32) + 0.5) * (1.0 / 16777216.0)
    z = math.sqrt(2.0) * jax.lax.erf_inv(2.0 * u - 1.0)
    return tuple(z[i] for i in range(n_streams))


def sensor(optics: Optics, mean_e, key):
    """Noisy digital image from expected electrons ``mean_e`` (module docstring: shot noise, full
    well, read noise, ADC). Returns uint8 or uint16 DN. Normal deviates are float32, from
    :func:`hash_normals` (``Optics.rng = "hash"``) or ``jax.random`` (``"threefry"``)."""
    dt = mean_e.dtype
    full = optics.full_well_e.astype(dt)
    mean_e = jnp.maximum(mean_e, 0.0)
    if optics.rng == "hash":
        z_shot, z_read = hash_normals(key, mean_e.shape)
        k_shot = key
    else:
        k_shot, k_read = jax.random.split(key)
        z_read = jax.random.normal(k_read, mean_e.shape, dtype=jnp.float32)
        z_shot = None if optics.shot_noise == "poisson" else jax.random.normal(k_shot, mean_e.shape, dtype=jnp.float32)
    if optics.shot_noise == "poisson":
        e = jax.random.poisson(k_shot, mean_e, dtype=jnp.int32 if dt == jnp.float32 else jnp.int64).astype(dt)
    else:
        e = mean_e + jnp.sqrt(mean_e) * z_shot.astype(dt)
    e = jnp.clip(e, 0.0, full)
    e = e + optics.read_noise_e.astype(dt) * z_read.astype(dt)
    top = 2**optics.bits - 1
    dn = jnp.clip(jnp.round(e * optics.gain_dn_per_e.astype(dt) + optics.black_level_dn.astype(dt)), 0, top)
    return dn.astype(jnp.uint8 if optics.bits == 8 else jnp.uint16)


def _tile(scene, bearings, valid, pixel_gain, R_wc, centre, light, optics, max_chain, ground_truth):
    """Geometry and radiometry of one tile of rows (compute dtype = the bearings' dtype)."""
    dt = bearings.dtype
    R = jnp.asarray(R_wc).astype(dt)
    b = tuple(bearings[..., i] for i in range(3))
    dw = _materialise(tuple(R[i, 0] * b[0] + R[i, 1] * b[1] + R[i, 2] * b[2] for i in range(3)))
    tr = trace(scene, centre, dw, max_chain)
    ok = tr.inside & (tr.t < scene.view_range.astype(dt)) & valid
    n = _normals(scene, centre, dw, tr)
    rel = tuple(tr.t * d for d in dw)
    rel, n = _materialise((rel, n))
    E = jnp.where(ok, _light_at(scene, light, optics, centre, rel, n, max_chain), 0.0)
    c = optics.attenuation_per_m.astype(dt)
    L_cam = (optics.wall_reflectance / math.pi).astype(dt) * E * jnp.exp(-c * tr.t)
    signal = (optics.k_sensor * optics.filter_gain).astype(dt) * L_cam * pixel_gain
    if not ground_truth:
        return _materialise((signal,))
    c64 = jnp.asarray(centre, jnp.float64)
    hit = jnp.stack([jnp.where(ok, c64[i] + rel[i].astype(jnp.float64), jnp.nan) for i in range(3)], axis=-1)
    normal = jnp.stack([jnp.where(ok, v, jnp.nan) for v in n], axis=-1)
    return _materialise((signal, E, hit, normal, jnp.where(ok, tr.t, jnp.nan), jnp.where(ok, tr.primitive, NO_HIT)))


def _render(scene: Scene, bearings, R_wc, centre, light: WorldLight, optics: Optics, key, valid=None,
            pixel_gain=None, max_chain=None, tile_rows: int = 4, ground_truth: bool = True):
    bearings = jnp.asarray(bearings)
    if not jnp.issubdtype(bearings.dtype, jnp.floating):
        bearings = bearings.astype(float)
    dt = bearings.dtype
    H, W, _ = bearings.shape
    valid = jnp.ones((H, W), bool) if valid is None else jnp.asarray(valid, bool)
    gain = jnp.ones((H, W), dt) if pixel_gain is None else jnp.asarray(pixel_gain, dt)
    rows = max(1, min(int(tile_rows), H))
    n_tiles = -(-H // rows)
    pad = n_tiles * rows - H
    if pad:
        bearings = jnp.pad(bearings, ((0, pad), (0, 0), (0, 0)), mode="edge")
        valid = jnp.pad(valid, ((0, pad), (0, 0)))
        gain = jnp.pad(gain, ((0, pad), (0, 0)))
    tiles = (bearings.reshape(n_tiles, rows, W, 3), valid.reshape(n_tiles, rows, W), gain.reshape(n_tiles, rows, W))
    out = jax.lax.map(lambda x: _tile(scene, *x, R_wc, centre, light, optics, max_chain, ground_truth), tiles)
    out = jax.tree_util.tree_map(lambda a: a.reshape((n_tiles * rows,) + a.shape[2:])[:H], out)
    mean_e = _blur(out[0], optics.blur_sigma_px, optics.blur_radius_px) + (optics.ambient_e + optics.dark_e).astype(dt)
    image = sensor(optics, mean_e, key)
    if not ground_truth:
        return Frame(image=image, signal=mean_e)
    _, E, hit, normal, distance, prim = out
    return Frame(image=image, signal=mean_e, irradiance=E, hit=hit, normal=normal, distance=distance, primitive=prim)


@functools.cache
def compiled_render():
    """The jitted :func:`_render` (built on first use). On CPU it is compiled with
    ``xla_cpu_prefer_vector_width = 512`` (AVX-512 where the CPU has it; ~10 % faster here, and the
    option is only a preference for machines without)."""
    options = {"xla_cpu_prefer_vector_width": 512} if jax.default_backend() == "cpu" else {}
    return jax.jit(_render, static_argnames=("max_chain", "tile_rows", "ground_truth"), compiler_options=options)


def render(scene: Scene, bearings, R_wc, centre, light: WorldLight, optics: Optics, key, valid=None, pixel_gain=None,
           max_chain=None, tile_rows: int = 4, ground_truth: bool = True) -> Frame:
    """Render one frame (jitted, :func:`compiled_render`; module docstring for the model).

    ``scene`` from :func:`select_scene`; ``bearings`` (H, W, 3) unit camera-frame directions and
    ``valid`` (H, W) bool (``camera.pixel_bearings``) — float64 bearings render in float64, float32
    bearings in float32 (about twice as fast; hit points within 3e-7 m of float64's, which match the
    world SDF to 1e-11 m); ``R_wc`` (3×3) camera → NED and ``centre`` (3,) NED m
    (``camera.camera_pose_world``); ``light`` from ``projector.projectors_in_world``; ``optics``
    :class:`Optics`; ``key`` a ``jax.random`` key; ``pixel_gain`` an optional (H, W) relative gain map.
    The image is processed in tiles of ``tile_rows`` rows (``lax.map``) so that XLA's intermediate
    buffers stay in cache; ``ground_truth=False`` returns only the image and the expected electrons
    (~5 ms less per 640 × 480 frame). Compiled once per scene capacity, image size, dtype, projector
    set and static optics settings; no recompiles across poses. ``max_chain``: see :func:`trace`.
    """
    return compiled_render()(scene, bearings, R_wc, centre, light, optics, key, valid=valid, pixel_gain=pixel_gain,
                             max_chain=max_chain, tile_rows=tile_rows, ground_truth=ground_truth)


def render_camera(cam, scene: Scene, p_ned, q, projectors: Projectors, optics: Optics, key, bearings=None,
                  pixel_gain=None, max_chain=None, tile_rows: int = 4, ground_truth: bool = True, dtype=None) -> Frame:
    """Render for a ``mauv.perception.camera.Camera`` at the vehicle pose (body origin ``p_ned`` NED m,
    attitude q body → NED). ``bearings`` = ``camera.pixel_bearings(cam)`` (compute it once per camera
    and pass it in; computed here if None); ``dtype`` (e.g. ``jnp.float32``) casts them, which selects
    the compute precision (:func:`render`). Not jitted itself (the pose transforms are tiny); the
    frame is :func:`render`."""
    from mauv.perception import camera as camera_mod

    if bearings is None:
        bearings = camera_mod.pixel_bearings(cam)
    bear, valid = bearings
    if dtype is not None:
        bear = jnp.asarray(bear, dtype)
    p = jnp.asarray(p_ned, dtype=jnp.float64)
    qq = jnp.asarray(q, dtype=jnp.float64)
    R_wc, centre = camera_mod.camera_pose_world(cam, p, qq)
    light = projectors_in_world(projectors, p, qq)
    return render(scene, jnp.asarray(bear), R_wc, centre, light, optics, key, valid=jnp.asarray(valid),
                  pixel_gain=pixel_gain, max_chain=max_chain, tile_rows=tile_rows, ground_truth=ground_truth)


# ------------------------------------------------------------------------------ validation


def _ellipse_distance(e0, e1, y0, y1):
    """Distance from points (y0, y1) ≥ 0 to the ellipse (x0/e0)² + (x1/e1)² = 1, e0 ≥ e1 (arrays).

    D. Eberly, "Distance from a point to an ellipse, an ellipsoid, or a hyperellipsoid" (Geometric
    Tools, 2013): the nearest point is (e0² y0/(t + e0²), e1² y1/(t + e1²)) with t the root of the
    decreasing F(t) = (e0 y0/(t + e0²))² + (e1 y1/(t + e1²))² − 1 in [−e1² + e1 y1, −e1² + √(e0² y0² + e1² y1²)]
    (found by bisection); on the axes the closed forms of that paper."""
    y0 = np.asarray(y0, dtype=float)
    y1 = np.asarray(y1, dtype=float)
    lo = -e1 * e1 + e1 * y1
    hi = -e1 * e1 + np.sqrt((e0 * y0) ** 2 + (e1 * y1) ** 2)
    for _ in range(120):
        mid = 0.5 * (lo + hi)
        F = (e0 * y0 / (mid + e0 * e0)) ** 2 + (e1 * y1 / np.where(mid + e1 * e1 > 0, mid + e1 * e1, 1e-300)) ** 2 - 1.0
        lo = np.where(F > 0.0, mid, lo)
        hi = np.where(F > 0.0, hi, mid)
    t = 0.5 * (lo + hi)
    general = np.hypot(y0 - e0 * e0 * y0 / (t + e0 * e0), y1 - e1 * e1 * y1 / np.where(t + e1 * e1 > 0, t + e1 * e1, 1e-300))
    # y1 = 0 (on the major axis): the nearest point leaves the axis when y0 < (e0² − e1²)/e0
    denom = e0 * e0 - e1 * e1
    x0 = e0 * e0 * y0 / denom if denom > 0 else np.full_like(y0, np.inf)
    off_axis = (y0 < denom / e0) if denom > 0 else np.zeros_like(y0, dtype=bool)
    x1 = e1 * np.sqrt(np.maximum(1.0 - (np.minimum(x0, e0) / e0) ** 2, 0.0))
    on_major = np.where(off_axis, np.hypot(np.minimum(x0, e0) - y0, x1), np.abs(y0 - e0))
    d = np.where(y1 > 0.0, np.where(y0 > 0.0, general, np.abs(y1 - e1)), on_major)
    return d


def spheroid_depth(points_b, hull_a: float, hull_b: float) -> np.ndarray:
    """Signed depth (m) of body-frame points in the spheroid x²/a² + (y² + z²)/b² ≤ 1: the distance to
    its surface, > 0 inside, < 0 outside (exact: the point–ellipse distance in the meridional plane,
    :func:`_ellipse_distance`)."""
    p = np.atleast_2d(np.asarray(points_b, dtype=float))
    a, b = float(hull_a), float(hull_b)
    if not (a > 0.0 and b > 0.0):
        raise ValueError(f"hull semi-axes must be > 0, got a = {a!r}, b = {b!r}")
    x = np.abs(p[:, 0])
    rho = np.hypot(p[:, 1], p[:, 2])
    d = _ellipse_distance(a, b, x, rho) if a >= b else _ellipse_distance(b, a, rho, x)
    inside = (x / a) ** 2 + (rho / b) ** 2 < 1.0
    return np.where(inside, d, -d)


def check_projector_visibility(
    cone: LightCone,
    *,
    R_bc,
    t_bc,
    hull_a: float,
    hull_b: float,
    max_field_angle: float | None = None,
    in_view=None,
    max_range: float = 0.5,
    tolerance: float = 1e-3,
    n_azimuth: int = 72,
    n_range: int = 50,
) -> None:
    """Reject a light cone the camera cannot see or whose light cannot leave the hull (ValueError).

    * **hull**: the exit ring (apex + exit_distance · generators at β and β ± ring_width/2; a disc's
      rim at β, the edge of its window) must not lie more than ``tolerance`` (m) inside the hull
      spheroid x²/a² + (y² + z²)/b² < 1 (body frame, centred at the body origin; :func:`spheroid_depth`).
    * **camera**: some point of the light cone between the exit and ``max_range`` (m) beyond it must lie
      in the camera's field: within ``max_field_angle`` (rad) of the optical axis, or, with
      ``in_view`` (a function of camera-frame unit bearings (n, 3) → bool (n,), e.g. a camera's
      projection validity), where it says so. The camera is at ``t_bc`` (body, m) with ``R_bc``
      (camera → body).
    """
    name = cone.name
    if (max_field_angle is None) == (in_view is None):
        raise ValueError(f"projector {name!r}: give exactly one of max_field_angle or in_view")
    apex = np.asarray(cone.apex_b, dtype=float)
    axis = np.asarray(cone.axis_b, dtype=float)
    axis = axis / np.linalg.norm(axis)
    beta, width = float(cone.half_angle), float(cone.ring_width)
    exit_d = float(cone.exit_distance)
    phi = 2.0 * np.pi * np.arange(n_azimuth) / n_azimuth
    angles = [beta] if width == 0.0 else [beta - 0.5 * width, beta, beta + 0.5 * width]
    gens = np.concatenate([np.asarray(rays.cone_generators(apex, axis, ang, phi)) for ang in angles])
    exit_pts = apex + exit_d * gens
    depth = spheroid_depth(exit_pts, hull_a, hull_b)
    worst = int(np.argmax(depth))
    if depth[worst] > tolerance:
        raise ValueError(
            f"projector {name!r}: its light cannot leave the hull: the exit point {np.round(exit_pts[worst], 4).tolist()} m "
            f"(apex + exit_distance {exit_d:g} m along a generator) lies {depth[worst] * 1e3:.3g} mm inside the hull spheroid "
            f"a = {hull_a:g} m, b = {hull_b:g} m (tolerance {tolerance * 1e3:g} mm); move the apex or raise exit_distance"
        )
    ring = rays.cone_generators(apex, axis, beta, phi)
    s = exit_d + np.linspace(0.0, max_range, n_range + 1)[1:]
    pts = apex + s[:, None, None] * np.asarray(ring)[None]  # (n_range, n_az, 3)
    R_bc = np.asarray(R_bc, dtype=float)
    v = (pts - np.asarray(t_bc, dtype=float)) @ R_bc  # camera frame: R_bcᵀ (p − t_bc)
    v = v.reshape(-1, 3)
    norm = np.linalg.norm(v, axis=-1)
    v = v[norm > 1e-9] / norm[norm > 1e-9, None]
    if in_view is not None:
        seen = np.asarray(in_view(v), dtype=bool)
    else:
        seen = np.arccos(np.clip(v[:, 2], -1.0, 1.0)) <= float(max_field_angle)
    if not np.any(seen):
        fov = f"{math.degrees(max_field_angle):.4g}° field (half-angle)" if max_field_angle is not None else "field (in_view)"
        raise ValueError(
            f"projector {name!r}: the camera cannot see its light: no point of the cone (half-angle {math.degrees(beta):.4g}°) "
            f"within {max_range:g} m beyond its exit lies in the camera's {fov}"
        )


__all__ = [
    "Frame", "Optics", "PURE_WATER_ABSORPTION_450NM", "Scene", "SceneCapacity", "Slots", "Trace",
    "check_projector_visibility", "compiled_render", "hash_normals", "make_optics", "render", "render_camera",
    "scene_capacity", "select_scene", "sensor", "sensor_gain", "spheroid_depth", "trace",
]
