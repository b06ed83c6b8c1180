"""Structured-light rigs: a camera, its light projectors and the optics, loaded from TOML (issue 6).

A rig file (shipped: ``mauv/data/perception/r1_pipe.toml``, ``r1_channel.toml``) has the tables

- ``[rig]``: ``name``, ``description``, ``design`` (the vehicle it is mounted on: its hull is
  needed for the checks below), ``wall`` ("pipe": the cone–cylinder solver, or "channel": the
  cone–plane solver) and the geometry of the load-time visibility check: ``check_pipe_diameter``
  (m, pipe rigs) or ``check_wall_distance`` (m, channel rigs);
- ``[camera]``: a :class:`mauv.perception.camera.CameraSpec`;
- ``[[projector]]``: light cones (:func:`mauv.perception.projector.make_cone`): ``name``, ``apex``
  (m, body), ``axis`` (body), ``half_angle_deg``, ``ring_width_deg`` (0 = a filled disc),
  ``edge_softness_deg``, ``intensity_w_sr``, ``wavelength_nm``, ``exit_distance`` (m along the
  generators from the apex to where the light leaves the optics: > 0 for a virtual apex);
- ``[optics]``: the renderer's radiometry (:func:`mauv.perception.render.make_optics`), with the
  camera's sensor gain from ``exposure_s``, ``quantum_efficiency`` and ``pupil_diameter`` (m)
  (:func:`mauv.perception.render.sensor_gain`, pixel solid angle 1/(f_x f_y) of the image centre).

Load-time checks (issue 6, "bad input"): a rig that cannot see its own light is rejected with the
file, the key and the reason —

1. **the light must leave the hull**: the exit ring of every cone (apex + exit_distance ·
   generators) may lie at most :data:`HULL_TOLERANCE` inside the design's spheroid
   x²/a² + (y² + z²)/b² = 1 (exact distance, :func:`mauv.perception.render.spheroid_depth`; a
   lens sits in the shell; an apex deeper inside with no exit distance is light the hull
   blocks); the camera centre likewise;
2. **the camera must see the light**: on the rig's check geometry — a centred, aligned round pipe
   of ``check_pipe_diameter`` or, for each cone, a plane ``check_wall_distance`` from the camera
   centre normal to the cone's axis direction projected away from the body x axis — the cone's
   light curve must be in the camera's field and on the image over at least
   :data:`MIN_VISIBLE_FRACTION` of its generators (a cone outside the field of view, or one that
   the camera sees only in part, is a design error);
3. **the solver must be able to use it**: the camera centre may not lie on a light cone (the ring's
   image degenerates to a line; :func:`mauv.perception.pose_plane.projector_problems`).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from mauv.io.config import StrictModel, load_toml, raise_problems
from mauv.perception import camera as cam_mod
from mauv.perception import projector as proj_mod
from mauv.perception import render
from mauv.perception import synthetic
from mauv.perception.pose_plane import projector_problems

HULL_TOLERANCE = 0.002
"""m: how deep inside the hull surface a projector's exit ring or the camera centre may sit."""
MIN_VISIBLE_FRACTION = 0.99
"""Fraction of a cone's generators whose light must be visible on the check geometry."""
_CHECK_GENERATORS = 360

Vec3 = list[float]


class RigInfo(StrictModel):
    name: str
    description: str = ""
    design: str = "r1"
    wall: Literal["pipe", "channel"]
    check_pipe_diameter: float | None = Field(None, gt=0.0, le=10.0)
    check_wall_distance: float | None = Field(None, gt=0.0, le=10.0)


class ProjectorSpec(StrictModel):
    name: str
    apex: Vec3 = Field(min_length=3, max_length=3)
    axis: Vec3 = Field(min_length=3, max_length=3)
    half_angle_deg: float = Field(gt=0.0, lt=90.0)
    ring_width_deg: float = Field(0.5, ge=0.0)
    edge_softness_deg: float = Field(0.0, ge=0.0, le=45.0)
    intensity_w_sr: float = Field(0.001, ge=0.0)
    wavelength_nm: float = Field(450.0, ge=200.0, le=2000.0)
    exit_distance: float = Field(0.0, ge=0.0, le=1.0)


class OpticsSpec(StrictModel):
    exposure_s: float = Field(0.005, gt=0.0, le=10.0)
    quantum_efficiency: float = Field(0.6, gt=0.0, le=1.0)
    pupil_diameter: float = Field(0.0015, gt=0.0, le=0.1)
    wall_reflectance: float = Field(0.5, ge=0.0, le=1.0)
    filter_gain: float = Field(0.9, ge=0.0, le=1.0)
    turbidity_per_m: float = Field(0.0, ge=0.0, le=100.0)
    ambient_e: float = Field(0.0, ge=0.0)
    dark_e: float = Field(0.0, ge=0.0)
    read_noise_e: float = Field(3.0, ge=0.0)
    full_well_e: float = Field(10_000.0, gt=0.0)
    blur_sigma_px: float = Field(0.7, ge=0.0, le=20.0)
    bits: Literal[8, 16] = 8
    shot_noise: Literal["gaussian", "poisson"] = "gaussian"
    shadows: bool = False


class RigFile(StrictModel):
    rig: RigInfo
    camera: cam_mod.CameraSpec
    projector: list[ProjectorSpec] = Field(min_length=1)
    optics: OpticsSpec = Field(default_factory=OpticsSpec)


@dataclasses.dataclass(frozen=True)
class Rig:
    """A loaded rig. ``camera`` (:class:`~mauv.perception.camera.Camera`, with its mount), the cones
    (``cones``: :class:`~mauv.perception.projector.LightCone` each, body frame; stacked as
    ``apex_b`` (K, 3), ``axis_b`` (K, 3), ``half_angle`` (K,) rad), ``names``, ``optics``
    (:class:`~mauv.perception.render.Optics`), ``wall`` ("pipe" | "channel"), ``design`` and
    ``source`` (the file)."""

    name: str
    description: str
    design: str
    wall: str
    camera: cam_mod.Camera
    cones: tuple
    optics: render.Optics
    source: str
    check_pipe_diameter: float | None = None
    check_wall_distance: float | None = None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cones)

    @property
    def R_bc(self) -> np.ndarray:
        return np.asarray(self.camera.R_bc)

    @property
    def t_bc(self) -> np.ndarray:
        return np.asarray(self.camera.t_bc)

    @property
    def apex_b(self) -> np.ndarray:
        return np.stack([np.asarray(c.apex_b) for c in self.cones])

    @property
    def axis_b(self) -> np.ndarray:
        return np.stack([np.asarray(c.axis_b) for c in self.cones])

    @property
    def half_angle(self) -> np.ndarray:
        return np.asarray([float(c.half_angle) for c in self.cones])

    def in_camera(self):
        """(apex_c (K, 3), axis_c (K, 3), half_angle (K,)): the cones in the camera frame,
        apex_c = R_bcᵀ (apex_b − t_bc), axis_c = R_bcᵀ axis_b (what the pose solvers take)."""
        return (self.apex_b - self.t_bc) @ self.R_bc, self.axis_b @ self.R_bc, self.half_angle

    def projectors(self) -> proj_mod.Projectors:
        """The cones stacked for the renderer."""
        return proj_mod.Projectors.stack(list(self.cones))


def _data_dir() -> Path:
    return Path(__file__).resolve().parent.parent / "data" / "perception"


def list_rigs() -> list[str]:
    """Names of the shipped rigs."""
    return sorted(p.stem for p in _data_dir().glob("*.toml"))


def _resolve(name_or_path) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    shipped = _data_dir() / f"{name_or_path}.toml"
    if not shipped.exists():
        raise ValueError(f"unknown perception rig {str(name_or_path)!r}: shipped rigs are {', '.join(list_rigs())}; "
                         "or give a .toml file")
    return shipped


def load_rig(name_or_path="r1_pipe") -> Rig:
    """Load and check a rig (module docstring); raises :class:`mauv.io.config.ConfigError`."""
    path = _resolve(name_or_path)
    spec = load_toml(path, RigFile)
    source = str(path)
    camera = cam_mod.camera_from_spec(spec.camera, source, ("camera",))
    cones = []
    for i, p in enumerate(spec.projector):
        try:
            cones.append(proj_mod.make_cone(
                p.name, p.apex, p.axis, math.radians(p.half_angle_deg), ring_width=math.radians(p.ring_width_deg),
                edge_softness=math.radians(p.edge_softness_deg), intensity_w_sr=p.intensity_w_sr,
                wavelength_nm=p.wavelength_nm, exit_distance=p.exit_distance))
        except ValueError as exc:
            raise_problems(source, [(("projector", i), p.name, str(exc))])
    names = [p.name for p in spec.projector]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise_problems(source, [(("projector",), dup, "projector names must be unique")])
    o = spec.optics
    wavelength = float(np.mean([p.wavelength_nm for p in spec.projector]))
    k_sensor = render.sensor_gain(o.exposure_s, o.quantum_efficiency, o.pupil_diameter,
                                  1.0 / (float(camera.fx) * float(camera.fy)), wavelength)
    optics = render.make_optics(
        k_sensor=k_sensor, turbidity_per_m=o.turbidity_per_m, wall_reflectance=o.wall_reflectance,
        filter_gain=o.filter_gain, ambient_e=o.ambient_e, dark_e=o.dark_e, read_noise_e=o.read_noise_e,
        full_well_e=o.full_well_e, blur_sigma_px=o.blur_sigma_px, bits=o.bits, shot_noise=o.shot_noise,
        shadows=o.shadows)
    rig = Rig(name=spec.rig.name, description=spec.rig.description, design=spec.rig.design, wall=spec.rig.wall,
              camera=camera, cones=tuple(cones), optics=optics, source=source,
              check_pipe_diameter=spec.rig.check_pipe_diameter, check_wall_distance=spec.rig.check_wall_distance)
    raise_problems(source, rig_problems(rig, spec))
    return rig


# ------------------------------------------------------------------------------ checks


def _hull_axes(design: str) -> tuple[float, float]:
    from mauv.vehicle.design import load_design

    d = load_design(design, warn=False)
    return d.hull.semi_axis_a_mm * 1e-3, d.hull.semi_axis_b_mm * 1e-3


def _visible_fraction(rig: Rig, points_b, ok) -> float:
    pts_c = (np.asarray(points_b) - rig.t_bc) @ rig.R_bc
    _, vis = cam_mod.project_points(rig.camera, pts_c, in_image=True)
    return float(np.mean(np.asarray(ok) & np.asarray(vis)))


def rig_problems(rig: Rig, spec: RigFile | None = None) -> list[tuple[tuple, object, str]]:
    """The load-time problems of a rig as ``(key path, value, reason)`` (empty: fine)."""
    out = []
    a, b = _hull_axes(rig.design)
    depth_cam = float(render.spheroid_depth(rig.t_bc, a, b)[0])
    if depth_cam > HULL_TOLERANCE:
        out.append((("camera", "position"), rig.t_bc.tolist(),
                    f"the camera centre is {1e3 * depth_cam:.1f} mm inside the hull of design {rig.design!r} "
                    f"(a = {1e3 * a:.0f} mm, b = {1e3 * b:.0f} mm; allowed ≤ {1e3 * HULL_TOLERANCE:.0f} mm): it sees the shell"))
    phi = np.linspace(0.0, 2 * np.pi, _CHECK_GENERATORS, endpoint=False)
    apex_c, axis_c, beta = rig.in_camera()
    for k, cone in enumerate(rig.cones):
        key = ("projector", k)
        gens = np.asarray(_generators(cone, phi))
        exit_pts = np.asarray(cone.apex_b) + float(cone.exit_distance) * gens
        depth = float(np.max(render.spheroid_depth(exit_pts, a, b)))
        if depth > HULL_TOLERANCE:
            where = "apex" if float(cone.exit_distance) == 0.0 else f"exit ring ({float(cone.exit_distance):.4g} m from the apex)"
            out.append((key + ("apex",), np.asarray(cone.apex_b).tolist(),
                        f"projector {cone.name!r}: its {where} lies {1e3 * depth:.1f} mm inside the hull of design "
                        f"{rig.design!r} (allowed ≤ {1e3 * HULL_TOLERANCE:.0f} mm): the hull blocks the light; move it "
                        "onto the shell or give the exit_distance where the light leaves it"))
        for msg in projector_problems(apex_c[k], axis_c[k], beta[k], name=f"projector {cone.name!r}"):
            out.append((key, cone.name, msg))
        frac, what = _check_visibility(rig, cone)
        if frac is not None and frac < MIN_VISIBLE_FRACTION:
            out.append((key, cone.name,
                        f"projector {cone.name!r}: the camera sees only {100 * frac:.0f} % of its light on {what} "
                        f"(need ≥ {100 * MIN_VISIBLE_FRACTION:.0f} %): the cone is outside the camera's field of view"))
    if rig.wall == "pipe" and rig.check_pipe_diameter is None:
        out.append((("rig", "check_pipe_diameter"), None, "a pipe rig needs the bore of its visibility check (m)"))
    if rig.wall == "channel" and rig.check_wall_distance is None:
        out.append((("rig", "check_wall_distance"), None, "a channel rig needs the wall distance of its visibility check (m)"))
    return out


def _generators(cone, phi):
    """Unit generator directions (body frame) of a cone at azimuths phi."""
    from mauv.perception.rays import cone_generators

    return cone_generators(np.asarray(cone.apex_b), np.asarray(cone.axis_b), float(cone.half_angle), phi)


def nominal_light(rig: Rig, cone, n: int = _CHECK_GENERATORS):
    """The cone's light curve at the rig's nominal pose (body frame): on a centred, aligned round
    pipe of ``check_pipe_diameter`` (pipe rigs) or, for a channel rig, on the plane
    ``check_wall_distance`` from the camera centre whose normal is the cone axis's direction away
    from body x. Returns ``(points (n, 3), valid (n,), description)``; the load-time visibility
    check and the pipeline's projector signatures both use it."""
    apex, axis, beta = np.asarray(cone.apex_b), np.asarray(cone.axis_b), float(cone.half_angle)
    if rig.wall == "pipe":
        pts, ok = synthetic.ring_on_cylinder(apex, axis, beta, np.zeros(3), np.array([1.0, 0.0, 0.0]),
                                             0.5 * rig.check_pipe_diameter, n)
        return np.asarray(pts), np.asarray(ok), f"a centred {1e3 * rig.check_pipe_diameter:.0f} mm pipe"
    lateral = axis - axis[0] * np.array([1.0, 0.0, 0.0])
    normal = lateral / np.linalg.norm(lateral) if np.linalg.norm(lateral) > 1e-9 else axis
    offset = float(normal @ rig.t_bc) + rig.check_wall_distance
    pts, ok = synthetic.ring_on_plane(apex, axis, beta, normal, offset, n)
    return np.asarray(pts), np.asarray(ok), f"a wall {1e3 * rig.check_wall_distance:.0f} mm from the camera"


def _check_visibility(rig: Rig, cone):
    check = rig.check_pipe_diameter if rig.wall == "pipe" else rig.check_wall_distance
    if check is None:  # reported as a missing key by rig_problems
        return None, ""
    pts, ok, what = nominal_light(rig, cone)
    return _visible_fraction(rig, pts, ok), what
