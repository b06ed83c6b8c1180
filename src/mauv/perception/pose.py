"""Pose from projected light cones (thesis ch. 8): the public face of the pose solvers.

- cone–plane (channel walls, §8.1.1): :func:`plane_pose` (one ring → the wall's normal and
  distance in the camera frame: closed form with both solutions, IMU choice, refinement, flags),
  its pieces :func:`fit_viewing_cone`, :func:`solve_plane_pair`, :func:`cone_plane_solutions`,
  :func:`choose_plane`, :func:`refine_plane`, and :func:`channel_pose` (2–4 walls' planes —
  a stacked :class:`PlanePose` or ``(normals, distances)`` — → the camera pose in the channel
  frame, eq. 8.14) with :func:`channel_pose_body`;
- cone–cylinder (pipes, §8.1.2): :func:`pipe_pose` (two or more rings → pipe axis and radial
  offset) and :func:`pipe_pose_body` (body frame, roll from gravity).

Conventions: inputs are unit BEARINGS of ridge points in the CAMERA frame (OpenCV axes) and the
projectors in the camera frame (``apex_c = R_bcᵀ(apex_b − t_bc)``, ``axis_c = R_bcᵀ axis_b``);
m, rad. Every solver is pure JAX with fixed iteration counts: jit it (the ``*_jit`` versions here
take ``limits`` as a static argument) and vmap it over frames. Each result carries ``reliable``
and a ``reason`` bit mask (:func:`describe_reason`): a frame with no or partial detections, an
arc shorter than 180°, a failed refinement, a solution outside the physical range, a high
residual or a too-uncertain pose is flagged, never turned into a confident pose.

Derivations: :mod:`mauv.perception.pose_plane` (closed form D1–D4), :mod:`mauv.perception.pose_pipe`,
:mod:`mauv.perception.pose_common` (the angular residual); accuracy and speed study:
``python -m mauv.perception.pose_study``.
"""

from __future__ import annotations

import jax

from mauv.perception.pose_common import (
    AMBIGUOUS,
    DEFAULT_LIMITS,
    DEGENERATE,
    HIGH_RESIDUAL,
    INCONSISTENT,
    NONPHYSICAL,
    NOT_CONVERGED,
    OK,
    PARTIAL_ARC,
    TOO_FEW_POINTS,
    UNCERTAIN,
    UNOBSERVABLE,
    PoseLimits,
    describe_reason,
)
from mauv.perception.pose_pipe import PipeBodyPose, PipePose, pipe_pose, pipe_pose_body, triangulate_cone
from mauv.perception.pose_plane import (
    WALL_HORIZONTAL,
    WALL_IDS,
    WALL_UNKNOWN,
    WALL_VERTICAL,
    ChannelPose,
    ConicFit,
    PlaneChoice,
    PlanePose,
    PlaneSolutions,
    channel_pose,
    channel_pose_body,
    choose_plane,
    cone_plane_solutions,
    fit_viewing_cone,
    projector_problems,
    refine_plane,
    solve_plane_pair,
    wall_id_code,
    wall_kind_code,
    plane_pose,
)

plane_pose_jit = jax.jit(plane_pose, static_argnames=("limits",))
pipe_pose_jit = jax.jit(pipe_pose, static_argnames=("limits",))
channel_pose_jit = jax.jit(channel_pose, static_argnames=("limits",))

__all__ = [
    "AMBIGUOUS", "DEFAULT_LIMITS", "DEGENERATE", "HIGH_RESIDUAL", "INCONSISTENT", "NONPHYSICAL",
    "NOT_CONVERGED", "OK", "PARTIAL_ARC", "TOO_FEW_POINTS", "UNCERTAIN", "UNOBSERVABLE",
    "PoseLimits", "describe_reason",
    "PipeBodyPose", "PipePose", "pipe_pose", "pipe_pose_body", "triangulate_cone",
    "WALL_HORIZONTAL", "WALL_IDS", "WALL_UNKNOWN", "WALL_VERTICAL", "ChannelPose", "ConicFit",
    "PlaneChoice", "PlanePose", "PlaneSolutions", "channel_pose", "channel_pose_body",
    "choose_plane", "cone_plane_solutions", "fit_viewing_cone", "projector_problems",
    "refine_plane", "solve_plane_pair", "wall_id_code", "wall_kind_code", "plane_pose",
    "plane_pose_jit", "pipe_pose_jit", "channel_pose_jit",
]
