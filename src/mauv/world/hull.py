"""The vehicle's outer surface as a set of spheres, for wall-clearance and contact queries.

Why spheres: the clearance of a sphere (centre c, radius r) to any wall is exactly
``clearance(c) − r`` where ``clearance`` is the signed distance of the centre to the wall, so a
wall query per sphere centre gives the clearance of the whole body as min_i (clearance(c_i) − r_i).

Hull (``hull_spheres``). The hull is the prolate spheroid x²/a² + (y² + z²)/b² ≤ 1 (body frame,
origin at its centre, a along x, b = c; ERRATA §5.1). The n spheres are centred on the x axis,
evenly spaced between ±(a − b²/a), each *inscribed and tangent* to the spheroid: the largest
sphere centred at (x_c, 0, 0) inside the spheroid has radius

    r(x_c) = b·√(1 − x_c²/(a² − b²))       for |x_c| ≤ (a² − b²)/a

(minimise |(a cos t, b sin t) − (x_c, 0)|² over t: the minimum is at cos t = a x_c/(a² − b²)). The
end spheres, at ±(a − b²/a) with radius b²/a, are the osculating spheres of the two tips.

Error bound. For a wall that is locally a plane with outward normal n (body frame), the true
clearance of the hull is d(origin) − h(n) with the support function h(n) = √(a² n_x² + b² n_⊥²),
and the sphere set gives d(origin) − max_i (c_i·n + r_i). Since every sphere lies inside the hull
the spheres over-estimate the clearance, by

    ε(φ) = h(φ) − max_i (x_i cos φ + r_i) ≥ 0,   φ = angle between n and the body x axis,

zero at each sphere's tangency direction (φ = 90°, the purely radial direction of a level vehicle
in a straight pipe, is exact). For a round pipe the farthest hull point from the pipe axis is also
given by the support function in the directions normal to that axis, so the same ε bounds the
error there. R1 (a = 85 mm, b = 60 mm) with n = 5: max ε = 1.61 mm at φ ≈ 50° (a vehicle tilted
40° to the wall); ε = 0, 0.23, 0.90, 0.03 mm for tilts of 0°, 5°, 10°, 20°. :func:`support_gap` evaluates ε; tests compare
against dense sampling of the surface in a pipe.

Appendages (``appendage_spheres``). R1's four thruster ducts (outer diameter 34 mm, 30 mm long,
on a 40 mm ring at x = −100 mm) and the tips of its stabiliser fins reach 57–60 mm from the body
axis *behind the hull's tail* (x = −85 mm): for wall contact they, not the spheroid, touch first
once the vehicle pitches or yaws more than ≈ 12° in a 160 mm pipe. Each duct (a cylinder of
radius r_d, length L along its thruster direction) is covered by two spheres of radius r_d at
±L/4 from its centre: exact in the directions normal to the duct axis, short of the duct's corner
by :func:`duct_support_gap` in between (1.0 mm at 10° from the normal for R1's ducts), and reaching
r_d − L/4 beyond the duct's end faces along its axis. Each fin's outer edge (the fin's span
reaching ``span/2`` beyond its centre of pressure, chord = area/span) is covered by two spheres of
radius ``fin_edge_radius`` at ±chord/4, placed so their outer surface reaches the fin tip.
"""

from __future__ import annotations

import numpy as np

MM = 1e-3


def hull_spheres(hull_a: float, hull_b: float, n: int = 5):
    """Spheres inscribed in and tangent to the prolate spheroid of semi-axes (a, b, b) (m).

    Returns ``(centres_body (n, 3) m, radii (n,) m)``; centres on the body x axis, evenly spaced in
    [−(a − b²/a), a − b²/a]. ``n = 1`` gives the inscribed sphere of radius b at the origin; a
    sphere (a = b) gives that one sphere for every n. See the module docstring for the error bound.
    """
    a, b = float(hull_a), float(hull_b)
    if not (a > 0.0 and b > 0.0):
        raise ValueError(f"hull semi-axes must be > 0, got a = {a!r}, b = {b!r}")
    if b > a:
        raise ValueError(f"prolate spheroid needs b <= a, got a = {a!r}, b = {b!r}")
    if int(n) < 1:
        raise ValueError(f"n must be >= 1, got {n!r}")
    n = int(n)
    x_end = a - b * b / a
    if n == 1 or x_end <= 0.0:
        xc = np.zeros(1)
    else:
        xc = np.linspace(-x_end, x_end, n)
    focal2 = a * a - b * b
    if focal2 > 0.0:
        radii = b * np.sqrt(np.clip(1.0 - xc**2 / focal2, 0.0, None))
    else:
        radii = np.full_like(xc, b)
    centres = np.zeros((xc.size, 3))
    centres[:, 0] = xc
    return centres, radii


def spheres_support(centres, radii, n_body):
    """Support function of a sphere set, max_i (c_i·n + r_i), for unit directions n (..., 3)."""
    n_body = np.asarray(n_body, float)
    return np.max(n_body @ np.asarray(centres).T + np.asarray(radii), axis=-1)


def spheroid_support(hull_a: float, hull_b: float, n_body):
    """Support function of the spheroid, h(n) = √(a² n_x² + b² (n_y² + n_z²)), for unit n."""
    n_body = np.asarray(n_body, float)
    return np.sqrt(hull_a**2 * n_body[..., 0] ** 2 + hull_b**2 * (n_body[..., 1] ** 2 + n_body[..., 2] ** 2))


def support_gap(hull_a: float, hull_b: float, centres, radii, phi):
    """ε(φ) = h(n) − max_i(c_i·n + r_i) for n at angle φ (rad) from body x in the x–z plane.

    The amount by which the sphere set over-estimates the hull's clearance to a plane wall whose
    outward normal makes the angle φ with the body x axis (module docstring).
    """
    phi = np.asarray(phi, float)
    n = np.stack([np.cos(phi), np.zeros_like(phi), np.sin(phi)], -1)
    return spheroid_support(hull_a, hull_b, n) - spheres_support(centres, radii, n)


def max_support_gap(hull_a: float, hull_b: float, centres, radii, samples: int = 20001) -> float:
    """max over φ ∈ [0, π] of :func:`support_gap` (the error bound of the hull spheres, m)."""
    return float(np.max(support_gap(hull_a, hull_b, centres, radii, np.linspace(0.0, np.pi, samples))))


def spheroid_surface_points(hull_a: float, hull_b: float, n_theta: int = 121, n_phi: int = 121):
    """Points on the spheroid surface (body frame, m), a (n_theta·n_phi, 3) grid for dense checks."""
    t = np.linspace(0.0, np.pi, n_theta)
    p = np.linspace(0.0, 2.0 * np.pi, n_phi, endpoint=False)
    tt, pp = np.meshgrid(t, p, indexing="ij")
    return np.stack(
        [hull_a * np.cos(tt), hull_b * np.sin(tt) * np.cos(pp), hull_b * np.sin(tt) * np.sin(pp)], -1
    ).reshape(-1, 3)


def duct_spheres(position, direction, outer_diameter: float, length: float):
    """Two spheres of radius D/2 at ±L/4 along ``direction`` from each duct centre (m).

    ``position`` (k, 3) and ``direction`` (k, 3) in the body frame. Returns (centres (2k, 3), radii (2k,)).
    """
    position = np.atleast_2d(np.asarray(position, float))
    direction = np.atleast_2d(np.asarray(direction, float))
    direction = direction / np.linalg.norm(direction, axis=-1, keepdims=True)
    offs = 0.25 * float(length)
    centres = np.concatenate([position - offs * direction, position + offs * direction], 0)
    radii = np.full(centres.shape[0], 0.5 * float(outer_diameter))
    return centres, radii


def duct_support_gap(outer_diameter: float, length: float, phi):
    """Support of the duct cylinder minus that of its two spheres, for a direction at φ from the duct axis.

    Cylinder: h = (L/2)|cos φ| + r_d sin φ; spheres: (L/4)|cos φ| + r_d. Negative values mean the
    spheres reach beyond the duct (near the axis, the end faces).
    """
    r, L = 0.5 * outer_diameter, length
    phi = np.asarray(phi, float)
    return 0.5 * L * np.abs(np.cos(phi)) + r * np.abs(np.sin(phi)) - (0.25 * L * np.abs(np.cos(phi)) + r)


def fin_edge_spheres(fins, fin_edge_radius: float = 5e-3):
    """Two spheres per fin covering its outer edge.

    ``fins``: iterable of (position (3,) m at the centre of pressure, radial unit vector or None,
    span m, chord m). The outer edge is at position + (span/2)·radial; the spheres of radius
    ``fin_edge_radius`` sit at edge − radius·radial ± (chord/4)·x̂, so they reach the fin tip.
    """
    centres, radii = [], []
    for position, radial, span, chord in fins:
        position = np.asarray(position, float)
        if radial is None:
            rad = position.copy()
            rad[0] = 0.0
            norm = np.linalg.norm(rad)
            if norm == 0.0:
                continue
            radial = rad / norm
        radial = np.asarray(radial, float)
        tip = position + 0.5 * span * radial - fin_edge_radius * radial
        for sgn in (-1.0, 1.0):
            centres.append(tip + sgn * 0.25 * chord * np.array([1.0, 0.0, 0.0]))
            radii.append(fin_edge_radius)
    if not centres:
        return np.zeros((0, 3)), np.zeros(0)
    return np.asarray(centres), np.asarray(radii)


def appendage_spheres(design, fin_edge_radius: float = 5e-3):
    """Spheres covering a design's thruster ducts (or propeller discs) and fin edges (body frame, m).

    Ducts: ``[duct]`` outer diameter and length (without ``[duct]`` the propeller disc, one
    propeller diameter long). Fins: every ``[[fin]]``, chord = area / span, radial direction from
    the body axis to the fin's centre of pressure.
    """
    from mauv.vehicle.design import thruster_layout

    position, direction, _ = thruster_layout(design)
    if design.duct is not None:
        d_out, length = design.duct.outer_diameter_mm * MM, design.duct.length_mm * MM
    else:
        d_out = design.propeller.resolved().diameter_mm * MM
        length = d_out
    c_d, r_d = duct_spheres(position, direction, d_out, length)
    fins = []
    for f in design.fin:
        span = f.span_mm * MM
        chord = f.area_cm2 * 1e-4 / span
        fins.append((np.asarray(f.position_mm) * MM, None, span, chord))
    c_f, r_f = fin_edge_spheres(fins, fin_edge_radius)
    return np.concatenate([c_d, c_f], 0), np.concatenate([r_d, r_f], 0)


def vehicle_spheres(design, n_hull: int = 5, appendages: bool = True):
    """Hull spheres (:func:`hull_spheres`) plus, optionally, :func:`appendage_spheres` of a design."""
    a, b = design.hull.semi_axis_a_mm * MM, design.hull.semi_axis_b_mm * MM
    c, r = hull_spheres(a, b, n_hull)
    if appendages:
        c2, r2 = appendage_spheres(design)
        c, r = np.concatenate([c, c2], 0), np.concatenate([r, r2], 0)
    return c, r
